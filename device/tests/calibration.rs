//! The calibration wizard against the simulated unit with hidden, seeded
//! offsets, on a simulated clock: it recovers the translation origins (hall
//! peaks), the rotation zeros the simulated operator aligns, and the gear
//! trains' directions it measures; its verification refuses a misjudged
//! mark; each injected fault fails the step that must catch it, with its
//! reason.

use dissector_core::Robot;
use dissector_core::calibration::{CalibrationFile, MAGNET_CPT, angle_between};
use dissector_device::calibration::{Action, OperatorEye, Status, StepId, Wizard, WizardConfig, simulated_operator};
use dissector_device::link::{Link, LinkTiming, SimTransport};
use dissector_device::sim::{SimUnit, UnitFault};
use dissector_device::supervisor::{Device, SupervisorConfig};

struct Run {
    wizard: Wizard,
    dev: Device<SimTransport>,
    now_us: u64,
    /// Largest excursion of each lead motor from where it powered up before
    /// the verification, mm of translation.
    lead_excursion_mm: [f64; 2],
}

impl Run {
    fn new(seed: u64, fault: Option<UnitFault>) -> Self {
        let mut unit = SimUnit::numbered(seed);
        if let Some(f) = fault {
            unit.inject(f);
        }
        let dev = Device::new(
            Link::new(SimTransport::new(unit), LinkTiming::default()),
            Robot::default(),
            SupervisorConfig::default(),
        );
        let mut wizard = Wizard::new(WizardConfig::default(), Robot::default(), "2026-12-13T05:00:00Z".into());
        wizard.act(Action::Start);
        Self {
            wizard,
            dev,
            now_us: 0,
            lead_excursion_mm: [0.0; 2],
        }
    }

    fn unit(&self) -> &SimUnit {
        &self.dev.link().transport().unit
    }

    /// Until done or failed (or 200 s of simulated time), the simulated
    /// operator aligning with the misjudgement given.
    fn run(&mut self, eye: OperatorEye) -> Status {
        for _ in 0..200_000 {
            self.now_us += 1000;
            self.wizard.tick(self.now_us, &mut self.dev);
            if let Some(a) = simulated_operator(&self.wizard, self.unit(), &eye) {
                self.wizard.act(a);
            }
            if self.wizard.view().step < StepId::Verify {
                for (k, m) in [2, 5].into_iter().enumerate() {
                    // motor counts from power-up -> mm (gear 4, lead 1 mm)
                    let mm = self.unit().motor_position_counts(m).abs() / 4.0 / 16384.0;
                    self.lead_excursion_mm[k] = self.lead_excursion_mm[k].max(mm);
                }
            }
            if matches!(self.wizard.status(), Status::Done | Status::Failed { .. }) {
                break;
            }
        }
        self.wizard.status().clone()
    }
}

/// (translation origin error mm per axis, rotation zero error deg per
/// segment, pull zero error mm per segment) of a calibration against the
/// simulator's truth: each magnet's raw angle at the joint's zero.
fn errors(c: &CalibrationFile, unit: &SimUnit) -> ([f64; 2], [f64; 2], [f64; 2]) {
    let r = Robot::default();
    let out_err = |m: usize| angle_between(c.motors[m].zero_angle_counts, unit.truth().magnet_zero_angle[m]) / MAGNET_CPT;
    (
        [
            out_err(2) * r.transmission.proximal.lead_pitch_mm,
            out_err(5) * r.transmission.distal.lead_pitch_mm,
        ],
        [out_err(0) * 360.0, out_err(3) * 360.0],
        [
            (out_err(1) - out_err(0)) * r.transmission.proximal.thread_pitch_mm,
            (out_err(4) - out_err(3)) * r.transmission.distal.thread_pitch_mm,
        ],
    )
}

/// Seeded units aligned by seeded people (`OperatorEye::seeded`: the mark
/// misjudged by about 1°, a bend of about 0.5° left). What the wizard
/// measures itself (the translation origins at the hall peaks, the gear
/// ratios, the directions) is checked against the simulator's truth; what
/// the operator sets (rotation and bend zeros) can only be where the
/// operator put it: the file holds the pose the operator confirmed, to the
/// jog's resolution, and the verification passes because each spline zero
/// lies within 3° of its magnet's keyed angle.
#[test]
fn the_wizard_recovers_hidden_origins_and_zeros_of_seeded_units() {
    let mut worst_turn: f64 = 0.0;
    for seed in 1..=4 {
        let eye = OperatorEye::seeded(seed);
        let mut run = Run::new(seed, None);
        let status = run.run(eye);
        assert_eq!(status, Status::Done, "seed {seed}, {eye:?}: {:?}", run.wizard.view().results);
        let cal = run.wizard.calibration().unwrap().clone();
        assert_eq!(cal.unit_serial, format!("SIM-{seed:04}"));
        cal.validate("wizard").unwrap();
        cal.verify_seal("wizard").unwrap();
        assert!(cal.motors.iter().all(|m| m.sign == 1), "every gear turns with its motor");
        let (origin_mm, rot_deg, pull_mm) = errors(&cal, run.unit());
        let bend_deg: Vec<f64> = pull_mm
            .iter()
            .zip([Robot::default().proximal, Robot::default().distal])
            .map(|(p, seg)| seg.theta_from_pull(*p).to_degrees())
            .collect();
        eprintln!("seed {seed}: eye {eye:?}; origins {origin_mm:?} mm, rotation zeros {rot_deg:?} deg, bend left {bend_deg:?} deg");
        for e in origin_mm {
            assert!(e.abs() < 0.01, "seed {seed}: translation origin off by {e} mm");
        }
        for s in 0..2 {
            assert!(
                (rot_deg[s] - eye.turn_deg[s]).abs() < 0.05,
                "seed {seed}: the rotation zero is {} deg off, the operator turned {} deg",
                rot_deg[s],
                eye.turn_deg[s]
            );
            assert!(
                (bend_deg[s] - eye.bend_deg[s]).abs() < 0.05,
                "seed {seed}: a bend of {} deg kept, the operator left {} deg",
                bend_deg[s],
                eye.bend_deg[s]
            );
            worst_turn = worst_turn.max(eye.turn_deg[s].abs());
        }
        // before the calibration is known, the sweeps stay within their window
        assert!(
            run.lead_excursion_mm.iter().all(|e| *e <= 1.5 + 0.01),
            "{:?}",
            run.lead_excursion_mm
        );
        assert!(run.lead_excursion_mm.iter().all(|e| *e > 1.4), "the sweeps span the window");
        // the hidden offsets are large: a calibration is needed at all
        let t = run.unit().truth().zero_counts;
        assert!(t.iter().any(|z| z.abs() > 10_000.0), "{t:?}");
        // the measurements behind it: each ratio the gear's, within 0.5 %
        for (m, d) in cal.motors.iter().zip(Robot::default().drives()) {
            assert!((m.gear_ratio_measured / d.gear_ratio - 1.0).abs() < 0.005, "{m:?}");
        }
        assert_eq!(cal.hall.len(), 2);
        assert!(
            cal.hall
                .iter()
                .all(|h| h.peaks_mm.len() == 4 && h.repeatability_mm < 0.01 && h.amplitude > 500.0)
        );
        assert_eq!(cal.verification.len(), 3);
        // and through the file's text again
        assert_eq!(CalibrationFile::from_toml_str("c.toml", &cal.to_toml()).unwrap(), cal);
    }
    assert!(worst_turn > 0.3, "the operators misjudged the mark: {worst_turn}");
}

/// The verification's zero check is what the wizard can see of an
/// operator's misjudgement: each spline zero against its magnet's keyed
/// angle (the assembly's scatter of up to 1° around it), within 3°. Over
/// forty seeded operators and units, and misjudgements on either side of
/// the tolerance, the verification refuses exactly the calibrations whose
/// zero lies more than 3° from the keyed angle, naming the segment's motor,
/// and passes the others.
#[test]
fn the_verification_refuses_exactly_the_zeros_beyond_its_tolerance() {
    let nominal = f64::from(dissector_core::calibration::NOMINAL_SPLINE_ZERO_ANGLE);
    let (mut passed, mut refused) = (0, 0);
    for seed in 20..60u64 {
        // a person, or every few units one who misjudges by 2 to 5 degrees
        let mut eye = OperatorEye::seeded(seed);
        if seed % 4 == 0 {
            let big = 2.0 + (seed % 13) as f64 * 0.25;
            eye.turn_deg[(seed / 4 % 2) as usize] = if seed % 8 == 0 { big } else { -big };
        }
        let mut run = Run::new(seed, None);
        // where each spline zero lands against its key: the operator's turn
        // plus the magnet's assembly scatter (the simulator's truth, used
        // here only to know the right verdict)
        let off_deg: Vec<f64> = [0usize, 3]
            .iter()
            .enumerate()
            .map(|(s, &m)| angle_between(run.unit().truth().magnet_zero_angle[m], nominal) / MAGNET_CPT * 360.0 + eye.turn_deg[s])
            .collect();
        if off_deg.iter().any(|o| (o.abs() - 3.0).abs() < 0.05) {
            continue; // on the tolerance itself: either verdict is right
        }
        let beyond = off_deg.iter().position(|o| o.abs() > 3.0);
        match (run.run(eye), beyond) {
            (Status::Done, None) => passed += 1,
            (Status::Failed { step, reason }, Some(s)) => {
                assert_eq!(step, StepId::Verify, "seed {seed}: {reason}");
                let field = if s == 0 { "motors[0]" } else { "motors[3]" };
                // the first segment beyond is named
                assert!(
                    reason.contains(field) && reason.contains("not on the handle mark"),
                    "seed {seed}, {off_deg:?}: {reason}"
                );
                refused += 1;
            }
            (other, _) => panic!("seed {seed}: zeros {off_deg:?} deg off their keys, {eye:?}: {other:?}"),
        }
    }
    eprintln!("{passed} calibrations passed, {refused} refused");
    assert!(
        passed >= 20 && refused >= 4,
        "both verdicts were reached: {passed} passed, {refused} refused"
    );
}

#[test]
fn each_injected_fault_fails_its_step_with_its_reason() {
    let cases = [
        // the unit sees an unplugged hall input as soon as its drives are on
        (
            UnitFault::HallMissing(0),
            StepId::Encoders,
            "no hall signal on the proximal translation axis",
        ),
        (UnitFault::Slip(1), StepId::Encoders, "gear slips"),
        (
            UnitFault::WeakMagnet(5),
            StepId::Encoders,
            "distal lead magnetic encoder's field is too weak",
        ),
        (
            UnitFault::StrongMagnet(2),
            StepId::Encoders,
            "proximal lead magnetic encoder's field is too strong",
        ),
        (
            UnitFault::Stall(4),
            StepId::Encoders,
            "distal thread motor did not reach its target",
        ),
        // the sensor 4 mm from where the module stands: beyond the ±1.5 mm swept
        (
            UnitFault::HallMoved(1, 1.6),
            StepId::Hall,
            "hall peak lies outside the ±1.5 mm swept",
        ),
        // a hundred times the designed noise: the sweeps do not repeat
        (
            UnitFault::NoisyHall(0, 100.0),
            StepId::Hall,
            "hall peaks of one direction differ by",
        ),
        // forty times: within the sweeps' limit, but the origin is not
        // found again where it was (the verification's last check)
        (UnitFault::NoisyHall(1, 40.0), StepId::Verify, "hall origin was found again"),
    ];
    for (fault, step, words) in cases {
        let mut run = Run::new(7, Some(fault));
        match run.run(OperatorEye::EXACT) {
            Status::Failed { step: s, reason } => {
                eprintln!("{fault:?}: {reason}");
                assert_eq!(s, step, "{fault:?}: {reason}");
                assert!(reason.contains(words), "{fault:?}: {reason}");
            }
            other => panic!("{fault:?}: {other:?}"),
        }
        // failed means drives off and nothing to save
        for _ in 0..20 {
            run.now_us += 1000;
            run.wizard.tick(run.now_us, &mut run.dev);
        }
        assert!(!run.dev.is_enabled(), "{fault:?}");
        assert!(run.wizard.calibration().is_none());
    }
}

#[test]
fn an_estop_fails_the_step_and_only_the_operators_reset_releases_it() {
    let mut run = Run::new(3, None);
    // into the hall sweeps
    for _ in 0..200_000 {
        run.now_us += 1000;
        run.wizard.tick(run.now_us, &mut run.dev);
        if run.wizard.view().step == StepId::Hall {
            break;
        }
    }
    for _ in 0..300 {
        run.now_us += 1000;
        run.wizard.tick(run.now_us, &mut run.dev);
    }
    run.dev.estop();
    run.now_us += 1000;
    run.wizard.tick(run.now_us, &mut run.dev);
    match run.wizard.status() {
        Status::Failed { step, reason } => {
            assert_eq!(*step, StepId::Hall);
            assert!(reason.contains("E-stop"), "{reason}");
        }
        s => panic!("{s:?}"),
    }
    // Retry does not release it
    run.wizard.act(Action::Retry);
    run.now_us += 1000;
    run.wizard.tick(run.now_us, &mut run.dev);
    assert!(run.dev.is_estopped());
    assert!(matches!(run.wizard.status(), Status::Failed { reason, .. } if reason.contains("press Reset")));
    // the operator's Reset, then Retry: the step runs again, to the end
    run.dev.reset();
    run.wizard.act(Action::Retry);
    assert_eq!(run.run(OperatorEye::EXACT), Status::Done, "{:?}", run.wizard.view().results);
    let (origin_mm, _, _) = errors(run.wizard.calibration().unwrap(), run.unit());
    assert!(origin_mm.iter().all(|e| e.abs() < 0.01), "{origin_mm:?}");
}

#[test]
fn a_reversed_gear_train_is_measured_and_the_calibration_holds_with_it() {
    for motor in [1, 5] {
        let mut run = Run::new(11, Some(UnitFault::ReversedEncoder(motor)));
        let status = run.run(OperatorEye::turned([0.01, -0.01]));
        assert_eq!(status, Status::Done, "motor {motor}: {:?}", run.wizard.view().results);
        let cal = run.wizard.calibration().unwrap().clone();
        for (m, c) in cal.motors.iter().enumerate() {
            assert_eq!(c.sign, if m == motor { -1 } else { 1 }, "motor {m}");
        }
        let (origin_mm, rot_deg, pull_mm) = errors(&cal, run.unit());
        assert!(origin_mm.iter().all(|e| e.abs() < 0.01), "{origin_mm:?}");
        assert!(rot_deg.iter().all(|e| e.abs() < 0.1), "{rot_deg:?}");
        assert!(pull_mm.iter().all(|e| e.abs() < 0.005), "{pull_mm:?}");
    }
}

#[test]
fn verification_refuses_a_misjudged_mark_and_retry_aligns_again() {
    let mut run = Run::new(12, None);
    match run.run(OperatorEye::turned([30.0, 0.0])) {
        Status::Failed { step, reason } => {
            assert_eq!(step, StepId::Verify);
            assert!(
                reason.contains("motors[0].zero_angle_counts") && reason.contains("not on the handle mark"),
                "{reason}"
            );
        }
        other => panic!("a 30° misjudgement passed: {other:?}"),
    }
    assert!(run.wizard.calibration().is_none(), "nothing to save");
    // the retry goes back to the alignment; a good eye this time
    run.wizard.act(Action::Retry);
    assert_eq!(run.wizard.view().step, StepId::Zero);
    assert_eq!(
        run.run(OperatorEye::turned([0.2, -0.3])),
        Status::Done,
        "{:?}",
        run.wizard.view().results
    );
    // and a 5° misjudgement of the distal mark is refused too
    let mut run = Run::new(13, None);
    assert!(matches!(
        run.run(OperatorEye::turned([0.0, 5.0])),
        Status::Failed { step: StepId::Verify, .. }
    ));
}
