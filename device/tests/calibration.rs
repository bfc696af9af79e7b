//! The calibration wizard against the simulated unit with hidden, seeded
//! offsets, on a simulated clock: it recovers the translation origins (hall
//! peaks), the rotation zeros the simulated operator aligns, and the gear
//! trains' directions it measures; its verification refuses a misjudged
//! mark; each injected fault fails the step that must catch it, with its
//! reason.

use dissector_core::Robot;
use dissector_core::calibration::{CalibrationFile, MAGNET_CPT, angle_between};
use dissector_device::calibration::{Action, Status, StepId, Wizard, WizardConfig, simulated_operator};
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
    /// operator aligning with the eye errors given.
    fn run(&mut self, eye_deg: [f64; 2]) -> Status {
        for _ in 0..200_000 {
            self.now_us += 1000;
            self.wizard.tick(self.now_us, &mut self.dev);
            if let Some(a) = simulated_operator(&self.wizard, self.unit(), eye_deg) {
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

#[test]
fn the_wizard_recovers_hidden_origins_and_zeros_of_seeded_units() {
    for (seed, eye) in [(1, [0.02, -0.03]), (2, [-0.01, 0.0]), (3, [0.03, 0.025]), (4, [0.0, -0.02])] {
        let mut run = Run::new(seed, None);
        let status = run.run(eye);
        assert_eq!(status, Status::Done, "seed {seed}: {:?}", run.wizard.view().results);
        let cal = run.wizard.calibration().unwrap().clone();
        assert_eq!(cal.unit_serial, format!("SIM-{seed:04}"));
        cal.validate("wizard").unwrap();
        cal.verify_seal("wizard").unwrap();
        assert!(cal.motors.iter().all(|m| m.sign == 1), "every gear turns with its motor");
        let (origin_mm, rot_deg, pull_mm) = errors(&cal, run.unit());
        eprintln!("seed {seed}: origins {origin_mm:?} mm, rotation zeros {rot_deg:?} deg, pull zeros {pull_mm:?} mm");
        for e in origin_mm {
            assert!(e.abs() < 0.01, "seed {seed}: translation origin off by {e} mm");
        }
        for e in rot_deg {
            assert!(e.abs() < 0.1, "seed {seed}: rotation zero off by {e} deg");
        }
        for e in pull_mm {
            assert!(e.abs() < 0.005, "seed {seed}: pull zero off by {e} mm");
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
    ];
    for (fault, step, words) in cases {
        let mut run = Run::new(7, Some(fault));
        match run.run([0.0; 2]) {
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
    assert_eq!(run.run([0.0; 2]), Status::Done, "{:?}", run.wizard.view().results);
    let (origin_mm, _, _) = errors(run.wizard.calibration().unwrap(), run.unit());
    assert!(origin_mm.iter().all(|e| e.abs() < 0.01), "{origin_mm:?}");
}

#[test]
fn a_reversed_gear_train_is_measured_and_the_calibration_holds_with_it() {
    for motor in [1, 5] {
        let mut run = Run::new(11, Some(UnitFault::ReversedEncoder(motor)));
        let status = run.run([0.01, -0.01]);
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
    match run.run([30.0, 0.0]) {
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
    assert_eq!(run.run([0.2, -0.3]), Status::Done, "{:?}", run.wizard.view().results);
    // and a 5° misjudgement of the distal mark is refused too
    let mut run = Run::new(13, None);
    assert!(matches!(run.run([0.0, 5.0]), Status::Failed { step: StepId::Verify, .. }));
}
