//! The unit's logic against embedded-hal-mock: every pin write, PWM duty
//! and I²C transaction a control step makes is the expected one, in order.
//! Sessions, the watchdog and an encoder that stops answering, seen from
//! the wires.

use dissector_protocol::{Command, MotorTarget, Report, StreamDecoder, UnitState, encode_command, fault};
use dissector_unit::as5048b::As5048b;
use dissector_unit::hal::{AnalogInput, CurrentSense, Io, QuadratureCounter};
use dissector_unit::{Unit, UnitConfig};
use embedded_hal::i2c::ErrorKind;
use embedded_hal_mock::eh1::digital::{Mock as Pin, State, Transaction as PinT};
use embedded_hal_mock::eh1::i2c::{Mock as I2c, Transaction as I2cT};
use embedded_hal_mock::eh1::pwm::{Mock as Pwm, Transaction as PwmT};

/// A counter, an ADC input and a current sense that read a fixed value.
#[derive(Clone, Copy)]
struct Fixed(u16);
impl QuadratureCounter for Fixed {
    fn count(&mut self) -> u16 {
        self.0
    }
}
impl AnalogInput for Fixed {
    fn read_raw(&mut self) -> u16 {
        self.0
    }
}
impl CurrentSense for Fixed {
    fn current_ma(&mut self) -> i16 {
        self.0 as i16
    }
}

const MAX_DUTY: u16 = 1000;
const ANGLE: [u8; 6] = [0x80, 0x01, 0x3E, 0x20, 0x10, 0x00]; // AGC, OCF, magnitude, angle 0x400

/// What one step does to the wires, motor by motor: the encoder read (an
/// answer or an error), then each motor's direction and duty.
struct Step {
    encoder_fails: Option<usize>,
    duty: [(State, u16); 6],
}

type MockIo = Io<Pwm, Pin, Fixed, I2c, Fixed, Fixed>;

fn io_for(steps: &[Step]) -> MockIo {
    let pwm = std::array::from_fn(|m| {
        let t: Vec<PwmT> = steps
            .iter()
            .flat_map(|s| [PwmT::max_duty_cycle(MAX_DUTY), PwmT::set_duty_cycle(s.duty[m].1)])
            .collect();
        Pwm::new(&t)
    });
    let dir = std::array::from_fn(|m| Pin::new(&steps.iter().map(|s| PinT::set(s.duty[m].0)).collect::<Vec<_>>()));
    let bus = std::array::from_fn(|m| {
        let t: Vec<I2cT> = steps
            .iter()
            .map(|s| {
                let t = I2cT::write_read(0x40 + (m as u8 % 2), vec![0xFA], ANGLE.to_vec());
                if s.encoder_fails == Some(m) {
                    t.with_error(ErrorKind::Other)
                } else {
                    t
                }
            })
            .collect();
        I2c::new(&t)
    });
    Io {
        pwm,
        dir,
        qei: [Fixed(0); 6],
        bus,
        encoders: std::array::from_fn(|m| As5048b::new(0x40 + (m as u8 % 2))),
        hall: [Fixed(2048); 2],
        current: [Fixed(0); 6],
    }
}

fn done(io: &mut MockIo) {
    io.pwm.iter_mut().for_each(Pwm::done);
    io.dir.iter_mut().for_each(Pin::done);
    io.bus.iter_mut().for_each(I2c::done);
}

const OFF: (State, u16) = (State::High, 0);

#[test]
fn each_step_reads_every_encoder_and_drives_every_motor_as_the_control_law_says() {
    let mut unit = Unit::new(UnitConfig::default(), 1);
    let mut out = Vec::new();
    let mut sink = |f: &[u8]| out.extend_from_slice(f);
    unit.receive(0, &encode_command(0, 0, &Command::Hello { nonce: 5 }), &mut sink);
    let session = unit.session_id().expect("a session");
    // drives off: every duty 0
    let mut io = io_for(&[Step {
        encoder_fails: None,
        duty: [OFF; 6],
    }]);
    unit.step(0, &mut io, &mut sink);
    done(&mut io);
    // enabled, motor 0 asked +800 counts, motor 1 -400 at a velocity limit
    unit.receive(100, &encode_command(1, session, &Command::Enable), &mut sink);
    let mut targets = [MotorTarget::default(); 6];
    targets[0] = MotorTarget {
        position_counts: 800,
        max_velocity_cps: 1_000_000,
    };
    targets[1] = MotorTarget {
        position_counts: -400,
        max_velocity_cps: 12_000,
    };
    unit.receive(200, &encode_command(2, session, &Command::MotorTargets(targets)), &mut sink);
    // 60/s * 800 counts = 48 000 counts/s of 2 457 600 at full duty: 19.5 of
    // 1000; motor 1 capped at 12 000 counts/s, backwards: 4.9 of 1000
    let mut duty = [OFF; 6];
    duty[0] = (State::High, 20);
    duty[1] = (State::Low, 5);
    let mut io = io_for(&[Step { encoder_fails: None, duty }]);
    unit.step(250, &mut io, &mut sink);
    done(&mut io);
    assert_eq!(unit.state(), UnitState::Enabled);
    // silence past the watchdog: the next step drives nothing
    let mut io = io_for(&[Step {
        encoder_fails: None,
        duty: [OFF; 6],
    }]);
    unit.step(200 + 100_001, &mut io, &mut sink);
    done(&mut io);
    assert_eq!(unit.state(), UnitState::Faulted);
    let reports: Vec<Report> = StreamDecoder::new().reports(&out).into_iter().map(|f| f.unwrap().message).collect();
    assert!(
        reports
            .iter()
            .any(|r| matches!(r, Report::Telemetry(t) if t.fault_bits & fault::WATCHDOG != 0))
    );
}

#[test]
fn an_encoder_that_stops_answering_on_its_bus_stops_every_drive() {
    let mut unit = Unit::new(UnitConfig::default(), 2);
    let mut out = Vec::new();
    let mut sink = |f: &[u8]| out.extend_from_slice(f);
    unit.receive(0, &encode_command(0, 0, &Command::Hello { nonce: 6 }), &mut sink);
    let session = unit.session_id().expect("a session");
    unit.receive(0, &encode_command(1, session, &Command::Enable), &mut sink);
    let mut targets = [MotorTarget::default(); 6];
    targets[3].position_counts = 1000;
    targets[3].max_velocity_cps = 1_000_000;
    unit.receive(0, &encode_command(2, session, &Command::MotorTargets(targets)), &mut sink);
    let mut duty = [OFF; 6];
    duty[3] = (State::High, 24);
    // step 1 fine; in step 2 motor 3's chip does not answer: the fault
    // latches in that step, before the drives are set, so every duty is 0
    // from that step on (step 4, 2 ms after the first, sends the telemetry
    // that says why)
    let mut io = io_for(&[
        Step { encoder_fails: None, duty },
        Step {
            encoder_fails: Some(3),
            duty: [OFF; 6],
        },
        Step {
            encoder_fails: None,
            duty: [OFF; 6],
        },
        Step {
            encoder_fails: None,
            duty: [OFF; 6],
        },
    ]);
    for t in [250, 500, 750, 2250] {
        unit.step(t, &mut io, &mut sink);
    }
    done(&mut io);
    assert_eq!(unit.state(), UnitState::Faulted);
    let t = StreamDecoder::new()
        .reports(&out)
        .into_iter()
        .filter_map(|f| match f.unwrap().message {
            Report::Telemetry(t) => Some(t),
            _ => None,
        })
        .next_back()
        .expect("telemetry");
    assert_ne!(t.fault_bits & fault::ENCODER_LOSS, 0);
    assert_eq!(t.reason, dissector_protocol::reason::ENCODER_LOST + 3);
}
