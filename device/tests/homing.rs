//! Homing against the simulated unit woken at a random pose, on a simulated
//! clock: the operator simulated (it looks at the tube), the result
//! checked against the simulator's truth; and what must stop it does.

use dissector_core::Robot;
use dissector_core::calibration::{CalibrationFile, Reference};
use dissector_device::homing::{Action, Homer, HomingConfig, HomingStatus, simulated_answer};
use dissector_device::link::{Link, LinkTiming, SimTransport};
use dissector_device::sim::{PowerOn, SimConfig, SimUnit, UnitFault};
use dissector_device::supervisor::{Device, SupervisorConfig};

/// The calibration of `unit` as the wizard finds it (from the simulator's
/// truth: these tests are about homing, the wizard's own are elsewhere).
pub fn calibration_of(unit: &SimUnit) -> CalibrationFile {
    unit.true_calibration(&Robot::default())
}

pub struct Run {
    pub homer: Homer,
    pub dev: Device<SimTransport>,
    pub now_us: u64,
    pub calibration: CalibrationFile,
}

impl Run {
    pub fn new(unit: SimUnit, calibration: CalibrationFile) -> Self {
        let boot = unit.boot_id();
        let dev = Device::new(
            Link::with_nonce_seed(SimTransport::new(unit), LinkTiming::default(), 5),
            Robot::default(),
            SupervisorConfig::default(),
        );
        let mut homer = Homer::new(
            HomingConfig::default(),
            Robot::default(),
            calibration.clone(),
            "cal.toml".into(),
            boot,
        );
        homer.act(Action::Start);
        Self {
            homer,
            dev,
            now_us: 0,
            calibration,
        }
    }

    pub fn unit(&self) -> &SimUnit {
        &self.dev.link().transport().unit
    }

    /// Until done or failed (or 120 s of simulated time); the answers given.
    pub fn run(&mut self) -> (HomingStatus, Vec<Action>) {
        let mut answers = Vec::new();
        for _ in 0..120_000 {
            self.now_us += 1000;
            self.homer.tick(self.now_us, &mut self.dev);
            if let Some(a) = simulated_answer(&self.homer, self.unit()) {
                answers.push(a);
                self.homer.act(a);
            }
            if matches!(self.homer.status(), HomingStatus::Done(_) | HomingStatus::Failed(_)) {
                break;
            }
        }
        // a few more ticks: MarkReferenced reaches the unit
        for _ in 0..10 {
            self.now_us += 1000;
            self.homer.tick(self.now_us, &mut self.dev);
        }
        (self.homer.status().clone(), answers)
    }

    /// The joints measured through the calibration and `reference`, minus
    /// the true ones: (translations mm, rotations deg, bends deg).
    pub fn errors(&self, reference: &Reference) -> ([f64; 2], [f64; 2], [f64; 2]) {
        let base = Robot::default();
        let robot = self.calibration.apply(&base, reference);
        let t = self.dev.snapshot().telemetry.expect("telemetry");
        let counts: [i64; 6] = std::array::from_fn(|i| i64::from(t.motors[i].magnetic_counts));
        let m = robot.joints_from_magnetic_counts(&counts);
        let truth = self.unit().true_joints();
        let bend = |r: &dissector_core::config::Segment, a: f64, b: f64| (r.theta_from_pull(a) - r.theta_from_pull(b)).to_degrees();
        (
            [m.q_p_mm - truth.q_p_mm, m.q_d_mm - truth.q_d_mm],
            [
                (m.phi_p_rad - truth.phi_p_rad).to_degrees(),
                (m.phi_d_rad - truth.phi_d_rad).to_degrees(),
            ],
            [
                bend(&base.proximal, m.d_p_mm, truth.d_p_mm),
                bend(&base.distal, m.d_d_mm, truth.d_d_mm),
            ],
        )
    }
}

#[test]
fn homing_finds_every_zero_of_units_woken_at_random_poses() {
    let mut worst = ([0.0f64; 2], [0.0f64; 2], [0.0f64; 2]);
    let mut asked = 0;
    for seed in 0..100u64 {
        let cfg = SimConfig {
            serial: format!("SIM-{:04}", 100 + seed % 7),
            ..SimConfig::default()
        };
        let unit = SimUnit::powered_on(cfg, 1000 + seed, PowerOn::Random);
        let calibration = calibration_of(&unit);
        let woke = unit.true_joints();
        let mut run = Run::new(unit, calibration);
        let (status, answers) = run.run();
        let HomingStatus::Done(reference) = status else {
            panic!("seed {seed}, woke at {woke:?}: {status:?}\n{:#?}", run.homer.view().results);
        };
        asked += answers.len();
        assert_eq!(reference.boot_id, run.unit().boot_id());
        assert!(run.unit().referenced(), "seed {seed}: MarkReferenced reached the unit");
        let (tr, rot, bend) = run.errors(&reference);
        for k in 0..2 {
            assert!(
                tr[k].abs() < 0.01,
                "seed {seed}: translation {k} off by {} mm (woke at {woke:?})",
                tr[k]
            );
            assert!(
                rot[k].abs() < 0.1,
                "seed {seed}: rotation {k} off by {}° (woke at {woke:?})",
                rot[k]
            );
            assert!(bend[k].abs() < 0.1, "seed {seed}: bend {k} off by {}° (woke at {woke:?})", bend[k]);
            worst.0[k] = worst.0[k].max(tr[k].abs());
            worst.1[k] = worst.1[k].max(rot[k].abs());
            worst.2[k] = worst.2[k].max(bend[k].abs());
        }
    }
    eprintln!(
        "100 units homed: worst translation {:?} mm, rotation {:?}°, bend {:?}°; {asked} operator answers",
        worst.0, worst.1, worst.2
    );
}

#[test]
fn a_calibration_whose_sign_is_not_the_units_stops_homing_before_any_real_motion() {
    let unit = SimUnit::powered_on(SimConfig::default(), 7, PowerOn::Random);
    let mut calibration = calibration_of(&unit);
    calibration.motors[1].sign = -1;
    let calibration = calibration.sealed();
    let before = unit.true_joints();
    let mut run = Run::new(unit, calibration);
    let (status, _) = run.run();
    let HomingStatus::Failed(why) = status else { panic!("{status:?}") };
    assert!(
        why.contains("cal.toml: motors[1].sign = -1") && why.contains("proximal thread output turns with its motor"),
        "{why}"
    );
    let after = run.unit().true_joints();
    // the direction test's 3° of each output, no more
    assert!(
        (after.to_vector() - before.to_vector()).amax() < 3.5f64.to_radians(),
        "only the test moves: {before:?} -> {after:?}"
    );
    assert!(!run.dev.is_enabled());
}

#[test]
fn a_hall_sensor_moved_since_calibration_fails_with_its_drift() {
    let mut unit = SimUnit::powered_on(SimConfig::default(), 8, PowerOn::Random);
    let calibration = calibration_of(&unit);
    unit.inject(UnitFault::HallMoved(1, 0.2));
    let mut run = Run::new(unit, calibration);
    let (status, _) = run.run();
    let HomingStatus::Failed(why) = status else { panic!("{status:?}") };
    assert!(
        why.contains("distal translation's hall origin lies") && why.contains("+0.200 mm") || why.contains("-0.200 mm"),
        "{why}"
    );
}

/// A Home sweep stopped half-way (here the console stalls for 150 ms and
/// the unit's watchdog stops the drives) leaves the translation past its
/// hall bump; the operator's Retry searches from there and must still find
/// it (each search first moves back a little over the stretch behind it).
#[test]
fn a_retry_after_a_sweep_stopped_past_the_bump_finds_the_origin() {
    for lead_in_mm in [HomingConfig::default().lead_in_mm, 0.0] {
        let unit = SimUnit::powered_on(SimConfig::default(), 11, PowerOn::Random);
        let calibration = calibration_of(&unit);
        let mut run = Run::new(unit, calibration);
        run.homer = Homer::new(
            HomingConfig {
                lead_in_mm,
                ..HomingConfig::default()
            },
            Robot::default(),
            run.calibration.clone(),
            "cal.toml".into(),
            run.unit().boot_id(),
        );
        run.homer.act(Action::Start);
        // until the proximal sweep has carried the translation past its origin
        let mut past = false;
        for _ in 0..120_000 {
            run.now_us += 1000;
            run.homer.tick(run.now_us, &mut run.dev);
            if let Some(a) = simulated_answer(&run.homer, run.unit()) {
                run.homer.act(a);
            }
            let v = run.homer.view();
            if v.doing.starts_with("Sweeping the proximal") && run.unit().true_joints().q_p_mm < -0.3 {
                past = true;
                break;
            }
            assert!(!matches!(v.status, HomingStatus::Failed(_) | HomingStatus::Done(_)), "{v:?}");
        }
        assert!(past, "the sweep went past the origin");
        // the console stalls: the unit's watchdog stops the sweep
        run.now_us += 150_000;
        for _ in 0..50 {
            run.now_us += 1000;
            run.homer.tick(run.now_us, &mut run.dev);
        }
        let HomingStatus::Failed(why) = run.homer.status().clone() else {
            panic!("stopped: {:?}", run.homer.view())
        };
        assert!(why.starts_with("The unit stopped"), "{why}");
        let q_p = run.unit().true_joints().q_p_mm;
        assert!(q_p < -0.3, "left past the origin: {q_p} mm");
        run.homer.act(Action::Retry);
        let (status, _) = run.run();
        if lead_in_mm > 0.0 {
            let HomingStatus::Done(reference) = status else {
                panic!("after the retry: {status:?}")
            };
            let (tr, _, _) = run.errors(&reference);
            assert!(tr[0].abs() < 0.01 && tr[1].abs() < 0.01, "{tr:?}");
        } else {
            // without the lead-in the search runs away from the bump
            let HomingStatus::Failed(why) = status else {
                panic!("without a lead-in: {status:?}")
            };
            assert!(why.starts_with("No hall signal along the whole search"), "{why}");
        }
    }
}
