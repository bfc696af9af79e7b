//! The actuation unit's firmware on QEMU's `mps2-an386` (a Cortex-M4 on
//! ARM's MPS2 board, AN386 image).
//!
//! The unit's logic is `dissector-unit`, the code the console's simulator
//! runs too; on this board there are no motors, so the plant
//! (`dissector-plant`) is simulated on the microcontroller behind the same
//! traits a real board implements with its timers, I²C buses and ADCs
//! (`docs/firmware.md`). UART0 is the serial link to the console.
//!
//! Two modes, chosen on QEMU's semihosting command line
//! (`-semihosting-config enable=on,target=native,arg=unit,arg=…`):
//! - real time (the default): control steps every 1 ms of the SysTick
//!   clock, frames in and out on UART0 as they come. `seed=N` seeds the
//!   plant's noise and the unit's session numbers.
//! - `script=PATH`: the commands of a script file (one per line:
//!   `unit-time-µs hex-bytes`) are given at their times on a simulated
//!   clock, as the console's simulator does with the same script, and the
//!   unit's output goes to UART0; then each step's cost is printed (in
//!   SysTick ticks: run QEMU with `-icount shift=0` so that they count
//!   instructions) and QEMU exits.

#![no_std]
#![no_main]

mod clock;
mod host;
mod uart;

use cortex_m_rt::entry;
use cortex_m_semihosting::{debug, hprintln};
use dissector_plant::{Mark, Plant, PlantConfig, Simulation, StepTimer, ideal_layout, unit_seed};
use dissector_unit::{Unit, UnitConfig};
use panic_semihosting as _;

/// The serial number this firmware reports.
const SERIAL: &str = "QEMU-0001";
/// Firmware version in the HelloReply.
const VERSION: [u8; 3] = [0, 3, 0];
/// The control step: 1 ms, as on the board. The plant's soft-float `f64`
/// costs about 110 µs a step under QEMU here (`script=` without `-icount`),
/// so the console simulator's 250 µs would leave QEMU no time to spare on a
/// loaded two-core machine; the unit's logic is the same at either.
pub const CONTROL_PERIOD_US: u32 = 1000;

/// Bytes waiting for UART0: whole frames only (a frame that does not fit is
/// dropped whole, so the console never sees half of one).
struct Tx {
    q: heapless::Deque<u8, 16384>,
    dropped: u32,
}

impl Tx {
    fn frame(&mut self, f: &[u8]) {
        if self.q.capacity() - self.q.len() < f.len() {
            self.dropped = self.dropped.wrapping_add(1);
            return;
        }
        for &b in f {
            let _ = self.q.push_back(b);
        }
    }
    fn drain(&mut self, uart: &mut uart::Uart) {
        while let Some(&b) = self.q.front() {
            if !uart.try_write(b) {
                break;
            }
            self.q.pop_front();
        }
    }
    fn flush(&mut self, uart: &mut uart::Uart) {
        while !self.q.is_empty() {
            self.drain(uart);
        }
    }
}

/// The cost of each phase of a step, in SysTick ticks.
#[derive(Default)]
struct Costs<'a> {
    clock: Option<&'a clock::Clock>,
    at: u64,
    plant_max: u64,
    unit_max: u64,
    unit_sum: u64,
    /// The unit's own work: its step less its I/O calls.
    logic_max: u64,
    logic_sum: u64,
    logic_max_at_step: u32,
    unit_max_at_step: u32,
    steps: u32,
}

impl StepTimer for Costs<'_> {
    fn mark(&mut self, m: Mark) {
        let Some(c) = self.clock else { return };
        let now = c.ticks();
        match m {
            Mark::Start => {}
            Mark::PlantDone => self.plant_max = self.plant_max.max(now - self.at),
            Mark::UnitDone { io_ticks } => {
                let d = now - self.at;
                if d > self.unit_max {
                    self.unit_max = d;
                    self.unit_max_at_step = self.steps;
                }
                let logic = d.saturating_sub(io_ticks);
                if logic > self.logic_max {
                    self.logic_max = logic;
                    self.logic_max_at_step = self.steps;
                }
                self.unit_sum += d;
                self.logic_sum += logic;
                self.steps += 1;
            }
        }
        // what the marks themselves cost is taken out of the next phase
        self.at = c.ticks();
    }
    fn ticks(&mut self) -> u64 {
        self.clock.map_or(0, clock::Clock::ticks)
    }
}

fn simulation(seed: u64) -> Simulation {
    let cfg = UnitConfig {
        serial: dissector_protocol::serial(SERIAL).unwrap_or_default(),
        firmware: VERSION,
        simulated: true,
        control_period_us: CONTROL_PERIOD_US,
        ..UnitConfig::default()
    };
    let mut plant = Plant::new(PlantConfig::default(), ideal_layout(), seed);
    plant.power_up(ideal_layout(), seed);
    Simulation::new(Unit::new(cfg, unit_seed(seed)), plant)
}

#[entry]
fn main() -> ! {
    let mut cp = cortex_m::Peripherals::take().unwrap_or_else(|| host::fail("peripherals taken twice"));
    let clock = clock::Clock::start(&mut cp.SYST);
    let mut uart = uart::Uart::take();
    let mut line = [0u8; 512];
    let args = host::cmdline(&mut line);
    let seed = host::arg(args, "seed=").and_then(host::number).unwrap_or(1);
    let mut sim = simulation(seed);
    let mut tx = Tx {
        q: heapless::Deque::new(),
        dropped: 0,
    };
    if let Some(path) = host::arg(args, "vectors=") {
        check_vectors(path);
    }
    if let Some(path) = host::arg(args, "script=") {
        run_script(&mut sim, path, &clock, &mut uart, &mut tx);
    }
    // real time: a control step every period of the clock, catching up if late
    let mut rx = [0u8; 64];
    loop {
        let now = clock.now_us();
        let n = uart.read_available(&mut rx);
        if n > 0 {
            sim.receive(now, rx.get(..n).unwrap_or_default(), &mut |f| tx.frame(f));
        }
        if now >= sim.next_step_us() {
            sim.advance_to(now, &mut |f| tx.frame(f));
        }
        tx.drain(&mut uart);
        if n == 0 {
            // Nothing came: wait a little before looking again. Not WFI: a
            // SysTick that wakes it every control period loses periods
            // whenever QEMU's host thread is held off for longer than one,
            // and the clock runs slow (seen: 10 %); a free-running SysTick
            // read here cannot.
            cortex_m::asm::delay(200);
        }
    }
}

/// The deepest the stack has been, in bytes: cortex-m-rt painted it with
/// [`cortex_m_rt::STACK_PAINT_VALUE`] at reset (feature `paint-stack`); the
/// first word from the bottom still painted marks how far it never went.
fn stack_used() -> usize {
    unsafe extern "C" {
        static _stack_start: u32;
        static _stack_end: u32;
    }
    #[allow(unsafe_code)]
    // SAFETY: the two symbols are the linker's bounds of the stack region;
    // every word between them is RAM, read, never written.
    unsafe {
        let top = core::ptr::addr_of!(_stack_start) as usize;
        let mut p = core::ptr::addr_of!(_stack_end) as usize;
        while p < top && core::ptr::read_volatile(p as *const u32) == cortex_m_rt::STACK_PAINT_VALUE {
            p += 4;
        }
        top - p
    }
}

/// Decodes each vector of a file (`name hex-wire-bytes` a line, the
/// protocol's documented vectors), prints what it decodes to and whether
/// encoding that gives the same bytes again; exits QEMU. The host test
/// compares the lines with what the host's decoder makes of the same bytes.
fn check_vectors(path: &str) -> ! {
    static mut TEXT: [u8; 16384] = [0; 16384];
    #[allow(unsafe_code)]
    // SAFETY: the one reference to TEXT, taken once.
    let buf: &'static mut [u8; 16384] = unsafe { &mut *core::ptr::addr_of_mut!(TEXT) };
    let Some(text) = host::read_file(path, buf) else {
        host::fail("cannot read the vectors file");
    };
    let mut bytes = [0u8; dissector_protocol::MAX_WIRE];
    for l in text.split(|&b| b == b'\n') {
        let mut parts = l.split(|&b| b == b' ').filter(|p| !p.is_empty());
        let (Some(name), Some(hex)) = (parts.next(), parts.next()) else {
            continue;
        };
        let name = core::str::from_utf8(name).unwrap_or("?");
        let n = host::unhex(hex, &mut bytes).unwrap_or_else(|| host::fail("a vector's bytes are not hex"));
        let wire = bytes.get(..n).unwrap_or_default();
        // the frame without its 0x00
        let frame = wire.strip_suffix(&[0]).unwrap_or(wire);
        if let Ok(f) = dissector_protocol::decode_command(frame) {
            let again = dissector_protocol::wire_command(f.seq, f.session, &f.message);
            hprintln!("{} {:?} same={}", name, f, again.as_slice() == wire);
        } else if let Ok(f) = dissector_protocol::decode_report(frame) {
            let again = dissector_protocol::wire_report(f.seq, f.session, &f.message);
            hprintln!("{} {:?} same={}", name, f, again.as_slice() == wire);
        } else {
            hprintln!("{} refused", name);
        }
    }
    debug::exit(debug::EXIT_SUCCESS);
    host::fail("QEMU did not exit")
}

/// Runs a script on the simulated clock; exits QEMU.
fn run_script(sim: &mut Simulation, path: &str, clock: &clock::Clock, uart: &mut uart::Uart, tx: &mut Tx) -> ! {
    static mut SCRIPT: [u8; 262_144] = [0; 262_144];
    // SAFETY: the one reference to SCRIPT, taken once, before any interrupt
    // could run (none is enabled).
    #[allow(unsafe_code)]
    let buf: &'static mut [u8; 262_144] = unsafe { &mut *core::ptr::addr_of_mut!(SCRIPT) };
    let Some(text) = host::read_file(path, buf) else {
        host::fail("cannot read the script file");
    };
    let mut costs = Costs {
        clock: Some(clock),
        ..Costs::default()
    };
    let mut last = 0u64;
    let mut bytes = [0u8; 600];
    for l in text.split(|&b| b == b'\n') {
        let mut parts = l.split(|&b| b == b' ').filter(|p| !p.is_empty());
        let (Some(t), hex) = (parts.next(), parts.next()) else { continue };
        let Some(t) = core::str::from_utf8(t).ok().and_then(host::number) else {
            host::fail("a script line's time is not a number");
        };
        costs.at = clock.ticks();
        sim.advance_timed(t, &mut |f| tx.frame(f), &mut costs);
        tx.flush(uart);
        if let Some(hex) = hex {
            let n = host::unhex(hex, &mut bytes).unwrap_or_else(|| host::fail("a script line's bytes are not hex"));
            sim.receive(t, bytes.get(..n).unwrap_or_default(), &mut |f| tx.frame(f));
            tx.flush(uart);
        }
        last = t;
    }
    let _ = last;
    tx.flush(uart);
    let steps = u64::from(costs.steps.max(1));
    hprintln!("stack: {} bytes at most", stack_used());
    hprintln!(
        "steps {} | unit logic: max {} ticks (step {}), mean {} | unit step with simulated I/O: max {} ticks (step {}), mean {} | plant step: max {} ticks | dropped frames {}",
        costs.steps,
        costs.logic_max,
        costs.logic_max_at_step,
        costs.logic_sum / steps,
        costs.unit_max,
        costs.unit_max_at_step,
        costs.unit_sum / steps,
        costs.plant_max,
        tx.dropped
    );
    debug::exit(debug::EXIT_SUCCESS);
    host::fail("QEMU did not exit")
}
