//! The calibration wizard against the simulated unit with hidden, seeded
//! offsets, on a simulated clock: it recovers the translation origins (hall
//! peaks) and the rotation zeros the simulated operator aligns, and each
//! injected fault fails the step that must catch it, with its reason.

use dissector_core::Robot;
use dissector_core::calibration::CalibrationFile;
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
/// simulator's truth.
fn errors(c: &CalibrationFile, unit: &SimUnit) -> ([f64; 2], [f64; 2], [f64; 2]) {
    let r = Robot::default();
    let g = |m: usize| r.drives()[m].gear_ratio;
    let out_err = |m: usize| (c.motors[m].zero_offset_counts - unit.truth().zero_counts[m]) / g(m) / 16384.0;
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
        // the measurements behind it
        assert!(
            cal.motors
                .iter()
                .all(|m| (m.gear_ratio_measured / Robot::default().drives()[0].gear_ratio.abs()).is_finite())
        );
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
        (
            UnitFault::HallMissing(0),
            StepId::Hall,
            "proximal translation hall sensor shows no field",
        ),
        (
            UnitFault::ReversedEncoder(4),
            StepId::Encoders,
            "distal thread magnetic encoder counts against its motor",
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
