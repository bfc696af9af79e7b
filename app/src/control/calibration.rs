//! The calibration in force, as the loop keeps it: the unit's file taken
//! when the unit first answers (built in for the simulated unit of demo
//! mode), refused, with the file, field and value, if it is another unit's,
//! made with another protocol or major firmware, for a simulated unit where
//! hardware is connected, or implausible against the unit's description;
//! the drives stay off for teleoperation until one is in force (and the
//! unit is homed: `control::homing`). And the calibration wizard while it
//! is open: it drives the unit instead of teleoperation, after the tube of a
//! calibrated, enabled unit has been parked (straight, at its origins).

use crate::control::contract::{CalibrationIntent, CalibrationState, Severity};
use crate::control::journal::Journal;
use crate::unit::calibrations::CalibrationSource;
use dissector_core::calibration::{CalibrationFile, Reference};
use dissector_core::{Joints, Robot};
use dissector_device::calibration::{Action, Wizard, WizardConfig, WizardView};
use dissector_device::crosscheck::{SensorCheck, outside_ranges};
use dissector_device::link::UnitInfo;
use dissector_device::supervisor::{Device, DeviceSnapshot};

/// A unit's calibration and where it came from, or why there is none.
type Lookup = Result<(CalibrationFile, String), String>;

/// Within this (mm, rad) of zero on every joint the tube counts as parked.
const PARKED: f64 = 0.02;

pub struct CalibrationKeeper {
    source: CalibrationSource,
    state: CalibrationState,
    /// The robot as described, before any calibration.
    base_robot: Robot,
    /// The calibration in force, and where it came from.
    file: Option<(CalibrationFile, String)>,
    /// Counts the calibrations put in force (homing holds for one).
    generation: u64,
    /// The zeros the wizard found, when its calibration is put in force:
    /// no homing is needed in that power-up.
    wizard_reference: Option<Reference>,
    wizard: Option<Wizard>,
    /// Before the wizard opens on a calibrated unit with drives on: the
    /// tube is straightened and brought to its origins first (the wizard
    /// starts from the parked pose); the stamp for the wizard.
    parking: Option<String>,
    /// A unit's file being read off the control thread.
    loading: Option<(String, std::thread::JoinHandle<Lookup>)>,
}

impl CalibrationKeeper {
    #[must_use]
    pub fn new(source: CalibrationSource, base_robot: Robot) -> Self {
        Self {
            source,
            state: CalibrationState::Waiting,
            base_robot,
            file: None,
            generation: 0,
            wizard_reference: None,
            wizard: None,
            parking: None,
            loading: None,
        }
    }

    /// The calibration in force, and where it came from.
    #[must_use]
    pub fn file(&self) -> Option<&(CalibrationFile, String)> {
        self.file.as_ref()
    }

    /// Changes each time another calibration is put in force.
    #[must_use]
    pub fn generation(&self) -> u64 {
        self.generation
    }

    #[must_use]
    pub fn source(&self) -> &CalibrationSource {
        &self.source
    }

    #[must_use]
    pub fn base_robot(&self) -> &Robot {
        &self.base_robot
    }

    /// The zeros the wizard found with the calibration just put in force.
    pub fn take_wizard_reference(&mut self) -> Option<Reference> {
        self.wizard_reference.take()
    }

    pub fn set_source(&mut self, source: CalibrationSource) {
        self.source = source;
        self.loading = None;
    }

    #[must_use]
    pub fn state(&self) -> &CalibrationState {
        &self.state
    }

    #[must_use]
    pub fn calibrated(&self) -> bool {
        matches!(self.state, CalibrationState::Loaded { .. })
    }

    /// Why the drives may not come on for teleoperation, if they may not.
    #[must_use]
    pub fn refusal(&self) -> Option<String> {
        match &self.state {
            CalibrationState::Loaded { .. } => None,
            CalibrationState::Missing(why) => Some(why.clone()),
            CalibrationState::Waiting => Some("the unit has not answered yet".into()),
        }
    }

    #[must_use]
    pub fn wizard_open(&self) -> bool {
        self.wizard.is_some()
    }

    pub fn wizard_mut(&mut self) -> Option<&mut Wizard> {
        self.wizard.as_mut()
    }

    #[must_use]
    pub fn wizard_view(&self) -> Option<WizardView> {
        self.wizard.as_ref().map(Wizard::view)
    }

    /// While parking for the wizard: the pose to drive to (every joint zero).
    #[must_use]
    pub fn parking_goal(&self) -> Option<Joints> {
        self.parking.as_ref().map(|_| Joints::default())
    }

    /// Takes the unit's calibration the first time it answers. A file is
    /// read, parsed and its seal checked on a thread of its own (that takes
    /// a millisecond or more, a tick of the loop); until it is back the
    /// state stays [`CalibrationState::Waiting`].
    pub fn on_unit(&mut self, now_us: u64, unit: &UnitInfo, device: &mut Device, journal: &mut Journal) {
        if self.state != CalibrationState::Waiting {
            return;
        }
        let found = match (&self.source, &mut self.loading) {
            (CalibrationSource::BuiltIn, _) => self.source.lookup(&self.base_robot, unit),
            (CalibrationSource::Dir(_), Some((serial, h))) if *serial == unit.serial => {
                if !h.is_finished() {
                    return;
                }
                let Some((_, h)) = self.loading.take() else { return };
                h.join().unwrap_or_else(|_| Err("reading the calibration failed".into()))
            }
            (CalibrationSource::Dir(_), _) => {
                let (source, robot, info) = (self.source.clone(), self.base_robot.clone(), unit.clone());
                let spawned = std::thread::Builder::new()
                    .name("calibration load".into())
                    .spawn(move || source.lookup(&robot, &info));
                match spawned {
                    Ok(h) => {
                        self.loading = Some((unit.serial.clone(), h));
                        return;
                    }
                    Err(_) => self.source.lookup(&self.base_robot, unit),
                }
            }
        };
        match found {
            Ok((c, from)) => {
                if let Err(why) = self.use_file(now_us, c, from, device, journal) {
                    self.state = CalibrationState::Missing(why);
                }
            }
            Err(why) => {
                journal.say(
                    now_us,
                    Severity::Warning,
                    format!(
                        "No usable calibration for unit {}: {why}. Drives stay off: run the calibration wizard (Calibration…).",
                        unit.serial
                    ),
                );
                self.state = CalibrationState::Missing(why);
            }
        }
    }

    /// Puts `c` in force: refused if it is not the connected unit's or is
    /// not plausible (the reason, in words, said and returned). Its zeros
    /// are not known until the unit is homed: until then the transmission
    /// has its signs only.
    ///
    /// # Errors
    /// Why it was refused.
    pub fn use_file(
        &mut self,
        now_us: u64,
        c: CalibrationFile,
        from: String,
        device: &mut Device,
        journal: &mut Journal,
    ) -> Result<(), String> {
        if let Some(u) = device.link().unit() {
            let checked = c
                .check_identity(&from, &u.serial, u.protocol_version, u.firmware, u.simulated)
                .and_then(|()| c.validate(&from))
                .and_then(|()| c.check_plausible(&from, &self.base_robot));
            if let Err(e) = checked {
                journal.say(now_us, Severity::Error, format!("Calibration refused, drives stay off: {e}."));
                return Err(e.to_string());
            }
        }
        device.set_robot(c.apply_signs(&self.base_robot));
        let text = if c.created_utc == "built in" {
            format!("Unit {}: the simulated unit's built-in calibration is in force.", c.unit_serial)
        } else {
            format!(
                "Calibration of unit {} made {} in force, from {from}.",
                c.unit_serial, c.created_utc
            )
        };
        journal.say(now_us, Severity::Info, text);
        self.state = CalibrationState::Loaded {
            serial: c.unit_serial.clone(),
            created_utc: c.created_utc.clone(),
            simulated: c.simulated,
            from: from.clone(),
        };
        self.file = Some((c, from));
        self.generation += 1;
        Ok(())
    }

    /// The calibration's checks again, before the drives come on for
    /// teleoperation: the file in force is unaltered (its seal), still the
    /// connected unit's and plausible, and the joints measured through it (and the homing
    /// reference) lie inside their ranges plus the cross-check's margins.
    ///
    /// # Errors
    /// Why the drives must stay off, naming the file, field and value or
    /// the joint.
    pub fn check_before_enable(&self, device: &Device) -> Result<(), String> {
        let Some((c, from)) = &self.file else {
            return Err("no calibration is in force".into());
        };
        let Some(u) = device.link().unit() else {
            return Err("the unit has not answered".into());
        };
        c.verify_seal(from)
            .and_then(|()| c.check_identity(from, &u.serial, u.protocol_version, u.firmware, u.simulated))
            .and_then(|()| c.validate(from))
            .and_then(|()| c.check_plausible(from, &self.base_robot))
            .map_err(|e| e.to_string())?;
        let Some(j) = device.measured() else {
            return Err("the encoders have not been read".into());
        };
        let margins = SensorCheck::homed(c);
        if let Some(o) = outside_ranges(device.robot(), &j, margins.range_margin_mm, margins.range_margin_deg) {
            return Err(format!(
                "the measured {o} (by more than {} mm or {}°): an encoder or the reference is wrong; home the unit again",
                margins.range_margin_mm, margins.range_margin_deg
            ));
        }
        Ok(())
    }

    fn open_wizard(&mut self, now_us: u64, created_utc: String, device: &mut Device, journal: &mut Journal) {
        self.parking = None;
        device.disable();
        // the wizard measures what the cross-check takes as known (signs,
        // ratios, backlash); homing arms it again when the wizard closes
        device.set_sensor_check(None);
        self.wizard = Some(Wizard::new(WizardConfig::default(), self.base_robot.clone(), created_utc));
        journal.say(now_us, Severity::Info, "Calibration wizard opened: teleoperation paused.".into());
    }

    /// What the screen asks of the wizard.
    pub fn intent(&mut self, now_us: u64, i: CalibrationIntent, device: &mut Device, journal: &mut Journal) {
        match i {
            CalibrationIntent::Open { created_utc } => {
                let opening = self.wizard.is_some() || self.parking.is_some();
                if !opening && self.calibrated() && device.is_enabled() {
                    self.parking = Some(created_utc);
                    journal.say(
                        now_us,
                        Severity::Info,
                        "Calibration: straightening the tube and bringing it to its origins first.".into(),
                    );
                } else if !opening {
                    self.open_wizard(now_us, created_utc, device, journal);
                }
            }
            CalibrationIntent::Act(a) => {
                if let Some(w) = &mut self.wizard {
                    w.act(a);
                }
            }
            CalibrationIntent::Close => {
                self.parking = None;
                if let Some(mut w) = self.wizard.take() {
                    if w.active() {
                        w.act(Action::Cancel);
                    }
                    device.disable();
                    journal.say(now_us, Severity::Info, "Calibration wizard closed.".into());
                }
            }
            CalibrationIntent::Use { calibration, from } => {
                let found = self.wizard.as_ref().and_then(Wizard::found_reference);
                let same = self.wizard.as_ref().and_then(Wizard::calibration) == Some(&*calibration);
                if self.use_file(now_us, *calibration, from, device, journal).is_ok() && same {
                    self.wizard_reference = found;
                }
            }
        }
    }

    /// After the unit was driven: a parked tube (or drives gone off) opens
    /// the wizard that was waiting for it.
    pub fn after_drive(&mut self, now_us: u64, d: &DeviceSnapshot, device: &mut Device, journal: &mut Journal) {
        if self.parking.is_none() {
            return;
        }
        let parked = d.measured.is_some_and(|m| m.to_vector().amax() < PARKED);
        if parked || !d.enabled {
            let stamp = self.parking.take().unwrap_or_default();
            self.open_wizard(now_us, stamp, device, journal);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::unit::open::{DEMO_SERIAL, demo_device};

    /// The demo unit, ticked until it has answered and its encoders are read.
    fn answered() -> (Device, u64) {
        let mut device = demo_device(Robot::default(), 3);
        let mut t = 0;
        while device.link().unit().is_none() || device.joints().is_none() {
            t += 1000;
            device.tick(t, None);
            assert!(t < 2_000_000, "the simulated unit answers");
        }
        (device, t)
    }

    #[test]
    fn the_simulated_unit_takes_its_built_in_calibration_on_first_answer() {
        let (mut device, t) = answered();
        let mut journal = Journal::default();
        let mut k = CalibrationKeeper::new(CalibrationSource::BuiltIn, Robot::default());
        assert_eq!(k.refusal().as_deref(), Some("the unit has not answered yet"));
        let unit = device.link().unit().cloned().unwrap();
        k.on_unit(t, &unit, &mut device, &mut journal);
        assert!(matches!(k.state(), CalibrationState::Loaded { simulated: true, serial, .. } if serial == DEMO_SERIAL));
        assert_eq!(k.refusal(), None);
        // taken once: a second answer changes nothing
        let lines = journal.lines().len();
        k.on_unit(t, &unit, &mut device, &mut journal);
        assert_eq!(journal.lines().len(), lines);
    }

    #[test]
    fn no_file_keeps_the_drives_off_and_another_units_file_is_refused() {
        let (mut device, t) = answered();
        let mut journal = Journal::default();
        let dir = std::env::temp_dir().join(format!("dissector-keeper-{}", std::process::id()));
        let mut k = CalibrationKeeper::new(CalibrationSource::Dir(dir.clone()), Robot::default());
        let unit = device.link().unit().cloned().unwrap();
        // read off the control thread: waiting until it is back
        k.on_unit(t, &unit, &mut device, &mut journal);
        for _ in 0..2000 {
            if *k.state() != CalibrationState::Waiting {
                break;
            }
            std::thread::sleep(std::time::Duration::from_millis(1));
            k.on_unit(t, &unit, &mut device, &mut journal);
        }
        let why = k.refusal().expect("refused");
        assert!(why.contains("does not exist"), "{why}");
        assert!(
            journal
                .lines()
                .iter()
                .any(|l| l.severity == Severity::Warning && l.text.contains(DEMO_SERIAL))
        );
        let other = CalibrationFile::identity(&Robot::default(), "DSX-0001", "1.0.0", 1);
        assert!(k.use_file(t, other, "x.toml".into(), &mut device, &mut journal).is_err());
        assert!(!k.calibrated(), "another unit's file is not put in force");
        assert!(journal.lines().last().unwrap().text.starts_with("Calibration refused"));
    }

    #[test]
    fn before_enable_the_checks_run_again_and_name_a_joint_out_of_range() {
        let (mut device, t) = answered();
        let mut journal = Journal::default();
        let mut k = CalibrationKeeper::new(CalibrationSource::BuiltIn, Robot::default());
        assert!(k.check_before_enable(&device).unwrap_err().contains("no calibration"));
        let unit = device.link().unit().cloned().unwrap();
        k.on_unit(t, &unit, &mut device, &mut journal);
        assert_eq!(k.check_before_enable(&device), Ok(()));
        // a reference 20 mm off on the proximal lead: q_p reads -20 mm
        let (file, _) = k.file().unwrap().clone();
        let mut zeros = [0.0; 6];
        zeros[2] = 20.0 * 16384.0 * 4.0;
        let r = Reference {
            boot_id: unit.boot_id,
            zero_offset_counts: zeros,
        };
        device.set_robot(file.apply(&Robot::default(), &r));
        let why = k.check_before_enable(&device).unwrap_err();
        assert!(why.contains("q_p = -20.00 mm is outside its range"), "{why}");
        // a calibration altered in memory after load is refused again
        let mut altered = file.clone();
        altered.motors[0].zero_angle_counts += 100.0;
        k.file = Some((altered, "cal.toml".into()));
        let why = k.check_before_enable(&device).unwrap_err();
        assert!(why.contains("cal.toml") && why.contains("motors[0]"), "{why}");
    }

    #[test]
    fn the_wizard_opens_at_once_on_drives_off_and_after_parking_on_drives_on() {
        let (mut device, t) = answered();
        let mut journal = Journal::default();
        let mut k = CalibrationKeeper::new(CalibrationSource::BuiltIn, Robot::default());
        let open = || CalibrationIntent::Open {
            created_utc: "2026-12-16T00:00:00Z".into(),
        };
        // drives off: straight in
        k.intent(t, open(), &mut device, &mut journal);
        assert!(k.wizard_open() && k.parking_goal().is_none());
        k.intent(t, CalibrationIntent::Close, &mut device, &mut journal);
        assert!(!k.wizard_open());
        // calibrated with drives on: parked first, the wizard once the tube is straight
        let unit = device.link().unit().cloned().unwrap();
        k.on_unit(t, &unit, &mut device, &mut journal);
        assert!(device.enable());
        let mut t = t;
        while !device.is_enabled() {
            t += 1000;
            device.tick(t, None);
        }
        k.intent(t, open(), &mut device, &mut journal);
        assert_eq!(k.parking_goal(), Some(Joints::default()), "park before the wizard");
        assert!(!k.wizard_open());
        let d = device.tick(t + 1000, k.parking_goal().as_ref());
        k.after_drive(t + 1000, &d, &mut device, &mut journal);
        assert!(k.wizard_open(), "the demo unit starts straight: parked at once");
        assert!(!device.is_enabled(), "drives off for the wizard");
    }
}
