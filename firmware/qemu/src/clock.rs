//! A monotonic clock from SysTick (the Cortex-M4's 24-bit down-counter on
//! the processor clock, 25 MHz on the MPS2 board), extended to 64 bits by
//! noticing its wraps; read often enough (every 0.6 s at least), which the
//! main loop does.

use core::cell::Cell;
use cortex_m::peripheral::SYST;
use cortex_m::peripheral::syst::SystClkSource;

/// The processor clock of the MPS2 board.
pub const CLOCK_HZ: u64 = 25_000_000;
const RELOAD: u32 = 0x00FF_FFFF;

pub struct Clock {
    last: Cell<u32>,
    wraps: Cell<u64>,
}

impl Clock {
    pub fn start(syst: &mut SYST) -> Self {
        syst.set_clock_source(SystClkSource::Core);
        syst.set_reload(RELOAD);
        syst.clear_current();
        syst.enable_counter();
        Self {
            last: Cell::new(RELOAD),
            wraps: Cell::new(0),
        }
    }

    /// Ticks (1 / [`CLOCK_HZ`] s) since the clock started.
    pub fn ticks(&self) -> u64 {
        let v = SYST::get_current();
        if v > self.last.get() {
            self.wraps.set(self.wraps.get() + 1);
        }
        self.last.set(v);
        self.wraps.get() * (u64::from(RELOAD) + 1) + u64::from(RELOAD - v)
    }

    pub fn now_us(&self) -> u64 {
        self.ticks() * 1_000_000 / CLOCK_HZ
    }
}

impl dissector_unit::hal::Monotonic for &Clock {
    fn now_us(&mut self) -> u64 {
        Clock::now_us(self)
    }
}
