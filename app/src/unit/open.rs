//! The device a configuration names, and the simulated unit of demo mode.

use crate::config::{DeviceConfig, SimPowerOn, SimSettings, Transport};
use dissector_core::Robot;
use dissector_device::link::{Link, LinkTiming, SerialTransport, SimTransport, Transport as LinkTransport, UdpTransport};
use dissector_device::sim::{PowerOn, SimConfig, SimUnit};
use dissector_device::supervisor::{Device, SupervisorConfig};

/// The serial number the simulated unit of demo mode reports.
pub const DEMO_SERIAL: &str = "SIM-DEMO";

/// The device of demo mode: a simulated unit that ships its calibration.
#[must_use]
pub fn demo_device(robot: Robot, seed: u64) -> Device {
    let unit = SimUnit::calibrated(
        SimConfig {
            serial: DEMO_SERIAL.into(),
            ..SimConfig::default()
        },
        seed,
    );
    let transport: Box<dyn LinkTransport> = Box::new(SimTransport::new(unit));
    Device::new(Link::new(transport, LinkTiming::default()), robot, SupervisorConfig::default())
}

/// The simulated unit a `[sim]` section sets up.
#[must_use]
pub fn sim_unit(s: &SimSettings) -> SimUnit {
    let cfg = SimConfig {
        serial: s.serial.clone(),
        reports_simulated: !s.as_hardware,
        ..SimConfig::default()
    };
    let power_on = match s.power_on {
        SimPowerOn::Zero => PowerOn::AtZero,
        SimPowerOn::Near => PowerOn::NearZero,
        SimPowerOn::Random => PowerOn::Random,
    };
    SimUnit::powered_on(cfg, s.seed, power_on)
}

/// The device a configuration names.
///
/// # Errors
/// The transport could not be opened, in words.
pub fn open_device(cfg: &DeviceConfig, robot: &Robot) -> Result<Device, String> {
    let transport: Box<dyn LinkTransport> = match &cfg.transport {
        Transport::Sim(s) if s.demo => return Ok(demo_device(robot.clone(), s.seed)),
        Transport::Sim(s) => Box::new(SimTransport::new(sim_unit(s))),
        Transport::Serial { path, baud } => Box::new(SerialTransport::open(path, *baud).map_err(|e| e.to_string())?),
        Transport::Udp { unit, local } => Box::new(UdpTransport::open(*local, *unit).map_err(|e| e.to_string())?),
    };
    Ok(Device::new(
        Link::new(transport, LinkTiming::default()),
        robot.clone(),
        SupervisorConfig::default(),
    ))
}
