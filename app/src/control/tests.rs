//! The controller's tick end to end, over the simulated unit of demo mode:
//! the stages together, as the loop runs them.

use crate::control::contract::{CalibrationIntent, CalibrationState, InputSample, InputSource, Intent, Mode, SegmentSel, Severity};
use crate::control::controller::{ControlConfig, Controller};
use crate::unit::calibrations::CalibrationSource;
use crate::unit::open::demo_device;
use dissector_core::Robot;
use nalgebra::Vector3;

fn until_homed(c: &mut Controller, t: &mut u64, limit_s: u64) -> bool {
    crate::control::stepped::tick_until_homed(c, t, limit_s * 1_000_000)
}

fn ready() -> (Controller, u64) {
    let cfg = ControlConfig {
        tour_after_idle_us: None,
        ..ControlConfig::default()
    };
    let mut c = Controller::new(demo_device(Robot::default(), 5), cfg, true);
    let mut t = 0;
    assert!(until_homed(&mut c, &mut t, 30), "{:?}", c.snapshot(t).log);
    (c, t)
}

fn stick(t_us: u64, x: f64, y: f64) -> InputSample {
    InputSample {
        x,
        y,
        deadman: true,
        ..InputSample::idle(t_us, InputSource::Gamepad)
    }
}

fn run(c: &mut Controller, t: &mut u64, ms: u64, x: f64, y: f64) {
    for _ in 0..ms {
        *t += 1000;
        c.set_external_input(Some(stick(*t, x, y)));
        c.tick(*t);
    }
}

#[test]
fn the_wizard_opens_on_a_parked_tube_and_teleoperation_waits_for_it() {
    let (mut c, mut t) = ready();
    run(&mut c, &mut t, 1500, 0.8, 0.3); // bend the distal segment
    let bent = c.snapshot(t).device.measured.unwrap();
    assert!(bent.d_d_mm > 0.3, "{bent:?}");
    c.handle(
        t,
        Intent::Calibration(CalibrationIntent::Open {
            created_utc: "2026-12-13T00:00:00Z".into(),
        }),
    );
    // the stick is ignored meanwhile: the tube goes straight, to its origins
    run(&mut c, &mut t, 4000, 0.8, 0.3);
    let s = c.snapshot(t);
    assert!(s.wizard.is_some(), "the wizard is open");
    assert!(!s.device.enabled, "drives off until the wizard's Start");
    let m = s.device.measured.unwrap();
    assert!(m.to_vector().amax() < 0.03, "parked: {m:?}");
    // no teleoperation while it is open
    c.handle(t, Intent::Enable);
    assert!(!c.snapshot(t).device.enabled);
    assert!(
        c.snapshot(t)
            .log
            .iter()
            .any(|l| l.text.contains("while the calibration wizard is open"))
    );
    c.handle(t, Intent::Calibration(CalibrationIntent::Close));
    c.handle(t, Intent::Enable);
    run(&mut c, &mut t, 20, 0.0, 0.0);
    assert!(c.snapshot(t).device.enabled, "teleoperation again once it is closed");
}

#[test]
fn a_unit_without_calibration_keeps_its_drives_off_and_another_units_file_is_refused() {
    let cfg = ControlConfig {
        tour_after_idle_us: None,
        ..ControlConfig::default()
    };
    let dir = std::env::temp_dir().join(format!("dissector-ctl-cal-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    // SIM-DEMO's folder holds only another unit's file, under its name
    let other = dissector_core::calibration::CalibrationFile::identity(&Robot::default(), "DSX-0001", "1.0.0", 2);
    std::fs::write(dir.join("SIM-DEMO.toml"), other.to_toml()).unwrap();
    let mut c = Controller::new(demo_device(Robot::default(), 5), cfg, true);
    c.set_calibration_source(CalibrationSource::Dir(dir.clone()));
    let mut t = 0;
    for k in 0..2300 {
        t += 1000;
        c.tick(t);
        if k >= 300 && c.snapshot(t).calibration != CalibrationState::Waiting {
            break;
        }
        if k >= 300 {
            // the file is read on a thread of its own, in real time
            std::thread::sleep(std::time::Duration::from_millis(1));
        }
    }
    let s = c.snapshot(t);
    assert!(!s.device.enabled, "no auto-enable without a calibration");
    assert!(
        matches!(&s.calibration, CalibrationState::Missing(why) if why.contains("is the calibration of unit DSX-0001")),
        "{:?}",
        s.calibration
    );
    c.handle(t, Intent::Enable);
    assert!(!c.snapshot(t).device.enabled);
    // handed another unit's calibration: refused
    c.handle(
        t,
        Intent::Calibration(CalibrationIntent::Use {
            calibration: Box::new(other),
            from: "x.toml".into(),
        }),
    );
    assert!(c.snapshot(t).log.iter().any(|l| l.text.starts_with("Calibration refused")));
    // its own: in force, and the drives may come on
    let own = dissector_core::calibration::CalibrationFile::identity(&Robot::default(), "SIM-DEMO", "0.2.0", 2);
    c.handle(
        t,
        Intent::Calibration(CalibrationIntent::Use {
            calibration: Box::new(own),
            from: "y.toml".into(),
        }),
    );
    assert!(until_homed(&mut c, &mut t, 30), "auto-enabled once calibrated (and homed)");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn bending_into_the_phantom_wall_warns_of_contact_and_straightening_clears_it() {
    let (mut c, mut t) = ready();
    c.set_phantom(Some(dissector_core::phantom::Phantom::default()));
    run(&mut c, &mut t, 100, 0.0, 0.0);
    let s = c.snapshot(t);
    let gap = s.clearance.expect("measured against the phantom").gap_mm;
    assert!(gap > 10.0 && !s.clearance.unwrap().contact(), "straight on the axis: {gap}");
    assert!(s.clot_distance_mm.is_some_and(|d| d > 10.0));
    // proximal fully bent towards -y: the tube reaches the main branch's wall
    c.handle(t, Intent::SelectSegment(SegmentSel::Proximal));
    run(&mut c, &mut t, 3000, 0.0, -1.0);
    let s = c.snapshot(t);
    assert!(s.clearance.unwrap().contact(), "{:?}", s.clearance);
    assert!(
        s.log
            .iter()
            .any(|l| l.severity == Severity::Warning && l.text.starts_with("Contact:"))
    );
    run(&mut c, &mut t, 3000, 0.0, 0.0);
    let s = c.snapshot(t);
    assert!(!s.clearance.unwrap().contact());
    assert!(s.log.iter().any(|l| l.text == "Contact cleared."));
}

#[test]
fn segment_mode_maps_stick_angle_to_the_bending_plane() {
    let (mut c, mut t) = ready();
    c.handle(t, Intent::SelectSegment(SegmentSel::Distal));
    run(&mut c, &mut t, 3000, 0.0, 1.0);
    let j = c.snapshot(t).device.commanded.unwrap();
    assert!((j.phi_d_rad - std::f64::consts::FRAC_PI_2).abs() < 1e-6, "{j:?}");
    let full = c.robot().joints.d_d_mm.max;
    assert!((j.d_d_mm - full).abs() < 1e-6, "full deflection is theta_max: {j:?}");
    assert!(j.d_p_mm.abs() < 1e-3, "the other segment holds");
}

#[test]
fn tip_mode_moves_the_tip_up_in_the_image() {
    let (mut c, mut t) = ready();
    // bend a little first so the tip frame is well defined
    c.handle(t, Intent::SelectSegment(SegmentSel::Distal));
    run(&mut c, &mut t, 500, 0.5, 0.0);
    c.handle(t, Intent::SetMode(Mode::Tip));
    let j0 = c.snapshot(t).device.commanded.unwrap();
    let f0 = c.robot().forward(&j0);
    let up = f0.base_from_tip.rotation * Vector3::x();
    run(&mut c, &mut t, 400, 0.0, 1.0);
    let j1 = c.snapshot(t).device.commanded.unwrap();
    let d = c.robot().forward(&j1).tip_in_base() - f0.tip_in_base();
    assert!(d.norm() > 0.5, "the tip moved: {d}");
    assert!(d.normalize().dot(&up) > 0.9, "along the image's up: {d} vs {up}");
}

#[test]
fn stale_input_does_not_move_the_robot() {
    let (mut c, mut t) = ready();
    let before = c.snapshot(t).device.commanded.unwrap();
    let old = stick(t, 1.0, 0.0);
    for _ in 0..500 {
        t += 1000;
        c.set_external_input(Some(old)); // the same sample, ageing
        c.tick(t);
    }
    let after = c.snapshot(t).device.commanded.unwrap();
    // at most the first 100 ms of motion
    assert!((after.d_d_mm - before.d_d_mm).abs() < 3.0 * 0.11, "{before:?} -> {after:?}");
    assert!(!c.snapshot(t).deadman);
}

#[test]
fn a_device_estop_and_segment_switch_act() {
    let (mut c, mut t) = ready();
    t += 1000;
    let s = InputSample {
        segment: Some(SegmentSel::Proximal),
        ..InputSample::idle(t, InputSource::Joystick)
    };
    c.set_external_input(Some(s));
    c.tick(t);
    assert_eq!(c.snapshot(t).segment, SegmentSel::Proximal, "the switch selects, deadman or not");
    t += 1000;
    c.set_external_input(Some(InputSample {
        estop: true,
        ..InputSample::idle(t, InputSource::Joystick)
    }));
    c.tick(t);
    let snap = c.snapshot(t);
    assert!(snap.device.estop && !snap.device.enabled);
}

#[test]
fn another_unit_than_the_configured_one_is_refused() {
    let cfg = ControlConfig {
        tour_after_idle_us: None,
        ..ControlConfig::default()
    };
    let mut c = Controller::new(demo_device(Robot::default(), 5), cfg, true);
    c.expect_unit(Some("DSX-0007".into()));
    let mut t = 0;
    for _ in 0..300 {
        t += 1000;
        c.tick(t);
    }
    let s = c.snapshot(t);
    assert!(!s.device.enabled, "not enabled on the wrong unit");
    assert!(s.log.iter().any(|l| l.text.contains("SIM-DEMO") && l.text.contains("DSX-0007")));
}
