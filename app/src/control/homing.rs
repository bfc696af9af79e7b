//! Homing, as the loop keeps it: after every power-up of the unit its
//! zeros must be found again (its counts restart at zero wherever it wakes).
//! The unit reports a boot identifier and whether it is still referenced;
//! the loop homes whenever the boot is new to it (no reference kept for it)
//! or the unit lost its reference, and never otherwise. Until homed, only
//! homing moves the motors: teleoperation, tip mode and the tour are
//! refused. A power cycle or a lost reference noticed while homed stops the
//! drives and asks for homing again.
//!
//! In demo mode homing starts by itself and a simulated operator (looking
//! at the in-process simulated unit) answers its questions.

use crate::control::calibration::CalibrationKeeper;
use crate::control::contract::{HomingState, Severity};
use crate::control::journal::Journal;
use dissector_core::calibration::Reference;
use dissector_device::crosscheck::SensorCheck;
use dissector_device::homing::{Action, Homer, HomingConfig, HomingStatus, simulated_answer};
use dissector_device::protocol::flags;
use dissector_device::supervisor::{Device, DeviceSnapshot, Fault};
use std::sync::Arc;

pub struct HomingKeeper {
    /// Start by itself and let the simulated operator answer (demo mode).
    auto: bool,
    homer: Option<Homer>,
    /// The reference in force: its power-up, and the calibration it holds for.
    homed: Option<(Reference, u64)>,
    /// Why not homed, in words.
    why: String,
    /// The unit's telemetry has said "referenced" since homing.
    seen_referenced: bool,
    /// The calibration generation and boot last looked at.
    looked_at: Option<(u64, u32)>,
    /// A failure already said.
    failure_said: bool,
    /// The homing result being written to disk, off the control thread (a
    /// file written and flushed there would cost it milliseconds).
    storing: Option<std::thread::JoinHandle<Result<(), String>>>,
}

impl HomingKeeper {
    #[must_use]
    pub fn new(auto: bool) -> Self {
        Self {
            auto,
            homer: None,
            homed: None,
            why: "the unit has not answered yet".into(),
            seen_referenced: false,
            looked_at: None,
            failure_said: false,
            storing: None,
        }
    }

    /// Start homing by itself (and, with an in-process simulated unit, let
    /// the simulated operator answer).
    pub fn set_auto(&mut self, on: bool) {
        self.auto = on;
    }

    #[must_use]
    pub fn homed(&self) -> bool {
        self.homed.is_some()
    }

    /// True while homing moves or may move the motors (it drives the unit).
    #[must_use]
    pub fn active(&self) -> bool {
        self.homer.as_ref().is_some_and(Homer::active)
    }

    #[must_use]
    pub fn state(&self) -> HomingState {
        match (&self.homed, &self.homer) {
            (Some((r, _)), _) => HomingState::Homed { boot_id: r.boot_id },
            (None, Some(h)) if !matches!(h.status(), HomingStatus::Ready | HomingStatus::Cancelled) => {
                HomingState::Homing(Arc::new(h.view()))
            }
            (None, _) if self.looked_at.is_none() => HomingState::Unknown,
            (None, _) => HomingState::NotHomed(self.why.clone()),
        }
    }

    /// Why teleoperation must wait, if it must.
    #[must_use]
    pub fn refusal(&self) -> Option<String> {
        (!self.homed()).then(|| format!("the unit is not homed ({})", self.why))
    }

    /// What the operator asks of homing.
    pub fn intent(&mut self, now_us: u64, a: Action, calibration: &CalibrationKeeper, device: &mut Device, journal: &mut Journal) {
        match a {
            Action::Start => self.start(now_us, calibration, device, journal),
            a => {
                if let Some(h) = &mut self.homer {
                    if a == Action::Retry {
                        self.failure_said = false;
                    }
                    h.act(a);
                }
            }
        }
    }

    fn start(&mut self, now_us: u64, calibration: &CalibrationKeeper, device: &mut Device, journal: &mut Journal) {
        if self.active() {
            return;
        }
        let (Some((file, from)), Some(unit)) = (calibration.file(), device.link().unit()) else {
            journal.say(
                now_us,
                Severity::Warning,
                "Homing needs a calibration in force for the connected unit.".into(),
            );
            return;
        };
        let mut h = Homer::new(
            HomingConfig::default(),
            calibration.base_robot().clone(),
            file.clone(),
            from.clone(),
            unit.boot_id,
        );
        h.act(Action::Start);
        self.homer = Some(h);
        self.failure_said = false;
        journal.say(
            now_us,
            Severity::Info,
            format!(
                "Homing unit {} (power-up {:08x}): every axis moves; the tool must be out of the patient.",
                unit.serial, unit.boot_id
            ),
        );
    }

    fn lose(&mut self, now_us: u64, why: &str, calibration: &CalibrationKeeper, device: &mut Device, journal: &mut Journal) {
        self.homed = None;
        self.homer = None;
        self.why = why.to_owned();
        device.disable();
        device.set_sensor_check(None);
        if let Some((file, _)) = calibration.file() {
            device.set_robot(file.apply_signs(calibration.base_robot()));
        }
        journal.say(now_us, Severity::Error, format!("Drives stopped: {why}. Home the unit again."));
    }

    /// Drives the unit while homing runs (the simulated operator answering
    /// in demo mode); false when homing has nothing to drive.
    pub fn drive(&mut self, now_us: u64, device: &mut Device) -> bool {
        let Some(h) = &mut self.homer else { return false };
        if !h.active() {
            // homing failed or was cancelled: its drives off, nothing else on
            if device.is_enabled() && self.homed.is_none() {
                device.disable();
            }
            return false;
        }
        h.tick(now_us, device);
        if !h.active() && device.is_enabled() && self.homed.is_none() {
            // failed in this tick: drives off in this tick's snapshot too
            device.disable();
        }
        if self.auto
            && let Some(unit) = device.link().transport().simulated_unit()
            && let Some(a) = simulated_answer(h, unit)
        {
            h.act(a);
        }
        true
    }

    /// After the unit was driven: a homing that ended, a new power-up or a
    /// lost reference noticed, a reference kept from earlier taken again,
    /// homing started by itself in demo mode.
    pub fn after_drive(
        &mut self,
        now_us: u64,
        d: &DeviceSnapshot,
        calibration: &mut CalibrationKeeper,
        device: &mut Device,
        journal: &mut Journal,
    ) {
        if self.storing.as_ref().is_some_and(std::thread::JoinHandle::is_finished)
            && let Some(Ok(Err(e))) = self.storing.take().map(std::thread::JoinHandle::join)
        {
            journal.say(
                now_us,
                Severity::Warning,
                format!("The homing result is not kept for a console restart: {e}."),
            );
        }
        let (Some(unit), Some((file, _))) = (d.unit.as_ref(), calibration.file()) else {
            return;
        };
        let serial = file.unit_serial.clone();
        let homed_check = SensorCheck::homed(file);
        let generation = calibration.generation();
        let look = (generation, unit.boot_id);
        let referenced = d.telemetry.as_ref().map(|t| t.flags & flags::REFERENCED != 0);
        // the wizard's zeros come with its calibration: homed already
        if let Some(mut r) = calibration.take_wizard_reference()
            && r.boot_id == unit.boot_id
        {
            r.boot_id = unit.boot_id;
            self.take(
                now_us,
                r,
                generation,
                calibration,
                device,
                journal,
                "the calibration wizard found them",
            );
            return;
        }
        if let Some((r, gen_homed)) = self.homed {
            if r.boot_id != unit.boot_id {
                return self.lose(
                    now_us,
                    &format!(
                        "the unit restarted (power-up {:08x}, homed in {:08x}): its counts start again from zero",
                        unit.boot_id, r.boot_id
                    ),
                    calibration,
                    device,
                    journal,
                );
            }
            if gen_homed != generation {
                return self.lose(now_us, "another calibration was put in force", calibration, device, journal);
            }
            if d.faults.iter().any(|f| matches!(f, Fault::Sensors(_))) {
                return self.lose(
                    now_us,
                    "a sensor check failed, so the unit's zeros are in doubt",
                    calibration,
                    device,
                    journal,
                );
            }
            if device.sensor_check().is_none_or(|c| !c.ranges) {
                // armed when homed; again after the wizard had it off
                device.set_sensor_check(Some(homed_check));
            }
            match referenced {
                Some(true) => self.seen_referenced = true,
                Some(false) if self.seen_referenced => {
                    return self.lose(
                        now_us,
                        "the unit lost its reference (an encoder lost counts)",
                        calibration,
                        device,
                        journal,
                    );
                }
                _ => {}
            }
            return;
        }
        // not homed: is a reference kept for this very power-up?
        if self.looked_at != Some(look) {
            self.looked_at = Some(look);
            if referenced == Some(true)
                && let Some(r) = calibration.source().stored_reference(&serial)
                && r.boot_id == unit.boot_id
            {
                self.take(
                    now_us,
                    r,
                    generation,
                    calibration,
                    device,
                    journal,
                    "kept from earlier in this power-up",
                );
                return;
            }
            self.why = if referenced == Some(true) {
                "this console has not homed the unit in its present power-up".into()
            } else {
                "not homed since the unit's power-up".into()
            };
            if self.auto {
                journal.say(
                    now_us,
                    Severity::Info,
                    format!("Unit {serial}: not homed ({}); homing it.", self.why),
                );
            } else {
                journal.say(
                    now_us,
                    Severity::Warning,
                    format!("Unit {serial}: NOT HOMED ({}). Home it before teleoperation.", self.why),
                );
            }
        }
        // a homing that ended
        if let Some(h) = &self.homer {
            match h.status().clone() {
                HomingStatus::Done(r) => {
                    self.homer = None;
                    self.take(now_us, r, generation, calibration, device, journal, "homing found them");
                    let source = calibration.source().clone();
                    self.storing = std::thread::Builder::new()
                        .name("homing store".into())
                        .spawn(move || source.store_reference(&serial, &r))
                        .ok();
                    return;
                }
                HomingStatus::Failed(why) if !self.failure_said => {
                    self.failure_said = true;
                    self.why = format!("homing failed: {why}");
                    journal.say(now_us, Severity::Error, format!("Homing failed: {why}"));
                }
                HomingStatus::Cancelled => {
                    self.homer = None;
                    self.why = "homing was cancelled".into();
                    journal.say(now_us, Severity::Warning, "Homing cancelled: the unit is not homed.".into());
                }
                _ => {}
            }
        }
        if self.auto && self.homer.is_none() && !calibration.wizard_open() && d.faults.is_empty() && !d.estop && d.measured.is_some() {
            self.start(now_us, calibration, device, journal);
        }
    }

    #[allow(clippy::too_many_arguments)]
    fn take(
        &mut self,
        now_us: u64,
        r: Reference,
        generation: u64,
        calibration: &CalibrationKeeper,
        device: &mut Device,
        journal: &mut Journal,
        how: &str,
    ) {
        if let Some((file, _)) = calibration.file() {
            device.set_robot(file.apply(calibration.base_robot(), &r));
            device.set_sensor_check(Some(SensorCheck::homed(file)));
        }
        device.mark_referenced();
        self.homed = Some((r, generation));
        self.seen_referenced = false;
        self.homer = None;
        journal.say(
            now_us,
            Severity::Info,
            format!("HOMED (power-up {:08x}): every joint's zero is known ({how}).", r.boot_id),
        );
    }
}
