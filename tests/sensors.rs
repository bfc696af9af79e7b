//! The console's own cross-check of the unit's sensors, through the whole
//! console over a real pseudo-terminal: a magnet slipping silently on its
//! shaft (the unit's own mismatch detection does not see it) stops the
//! drives within a fraction of a second of motion, with a sentence naming
//! the motor; the reference is dropped, so motion waits for homing again.
//! And a tour of every joint on a sound unit raises nothing.

use crate::support::bench::{Bench, calibration_of, homed_and_on};
use dissector_console::control::contract::Intent;
use dissector_console::control::controller::ControlConfig;
use dissector_console::unit::calibrations::path_for;
use dissector_core::transmission::Motor;
use dissector_device::sim::{PowerOn, SimConfig, SimUnit, UnitFault};
use dissector_device::supervisor::Fault;

#[test]
fn a_magnet_slipping_silently_on_any_motor_stops_the_drives_naming_that_motor() {
    let dir = std::env::temp_dir().join(format!("dissector-sensors-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    for (m, motor) in Motor::ALL.into_iter().enumerate() {
        let cfg = SimConfig {
            serial: format!("SIM-05{m:02}"),
            ..SimConfig::default()
        };
        let unit = SimUnit::powered_on(cfg, 500 + m as u64, PowerOn::AtZero);
        std::fs::write(path_for(&dir, &unit.config().serial), calibration_of(&unit).to_toml()).unwrap();
        // the tour starts as soon as the drives are on
        let tour = ControlConfig {
            tour_after_idle_us: Some(0),
            ..ControlConfig::default()
        };
        let mut b = Bench::with_config(unit, &dir, tour);
        assert!(b.until(60_000, |s| s.homing.homed()), "{m}: homed: {:?}", b.snapshot().log);
        b.console.handle(b.t_us, Intent::Enable);
        assert!(b.until(2_000, homed_and_on), "{m}: drives on");
        // a sound unit touring every joint: armed, and nothing raised
        assert!(b.until(100, |s| s.tour.is_some()), "{m}: the tour runs");
        assert!(
            !b.until(3_000, |s| !s.device.faults.is_empty()),
            "{m}: {:?}",
            b.snapshot().device.faults
        );
        let s = b.snapshot();
        let figures = s.device.sensors.expect("the cross-check is armed once homed");
        assert!(figures.ranges);
        assert!(figures.worst_deg.iter().all(|&d| d < 0.5), "{m}: {figures:?}");
        // the magnet slips on its shaft; the unit says nothing
        b.unit.inject(UnitFault::SilentSlip(m));
        let t0 = b.t_us;
        assert!(
            b.until(20_000, |s| !s.device.faults.is_empty()),
            "{m}: the slip of the {} magnet is noticed",
            motor.name()
        );
        let took_ms = (b.t_us - t0) / 1000;
        let s = b.snapshot();
        assert!(
            s.device.faults.iter().all(|f| matches!(f, Fault::Sensors(_))),
            "{m}: the console's own check, not the unit's: {:?}",
            s.device.faults
        );
        let text = s.device.faults[0].to_string();
        assert!(
            text.contains(&format!("The {} motor's encoder and its magnetic encoder disagree", motor.name())),
            "{m}: {text}"
        );
        assert!(b.until(100, |s| !s.device.enabled), "{m}: drives off");
        assert!(b.until(100, |s| !s.homing.homed()), "{m}: the reference is dropped");
        // motion waits for homing again
        b.console.handle(b.t_us, Intent::Enable);
        b.step();
        let s = b.snapshot();
        assert!(!s.device.enabled, "{m}: enable refused");
        assert!(
            s.log.iter().any(|l| l.text.contains("not homed")),
            "{m}: said why: {:?}",
            s.log.iter().map(|l| &l.text).collect::<Vec<_>>()
        );
        eprintln!("{}: slip noticed {took_ms} ms after it began", motor.name());
    }
    let _ = std::fs::remove_dir_all(&dir);
}
