//! The actuation unit's firmware on its own board: an STM32G474VE
//! (Cortex-M4F at 170 MHz) driving the six DC motors of the paper's
//! actuation unit (Moons DCU08017P12 with built-in encoders), reading six
//! AS5048B magnetic encoders on three I²C buses and the two DRV5055A4 hall
//! sensors, talking to the console over USART1.
//!
//! The unit's logic is `dissector-unit`, the code the console's simulator
//! and the QEMU firmware run; this file only wires the chip's peripherals
//! to its traits (`docs/firmware.md` has the pin map and why this chip):
//!
//! | what | peripheral | why |
//! |---|---|---|
//! | built-in encoders | TIM1, TIM2, TIM3, TIM4, TIM5, TIM8 in encoder mode | hardware quadrature counting: no count lost to interrupt latency |
//! | drive PWM | TIM20 CH1–CH4 (PE2, PE3, PF2, PE1), TIM15 CH1–CH2 (PB14, PB15), 20 kHz | one channel a motor, above hearing |
//! | drive direction | PD0–PD5 | the H-bridges' phase inputs |
//! | AS5048B | I2C1, I2C2, I2C3 at 1 MHz, two chips a bus (0x40, 0x41) | three buses read in parallel by a DMA version later |
//! | halls, currents | ADC1, eight channels | |
//! | console link | USART1 at 1 Mbaud, interrupt-driven buffers | the protocol's serial line |
//! | clock | the DWT cycle counter | a cycle-exact monotonic clock |
//!
//! Not run in the tests (no board in CI): it is built by `make firmware`
//! so that its wiring stays true to the crates it uses; the logic it runs is
//! what the QEMU build runs in the tests.

#![no_std]
#![no_main]

use core::cell::RefCell;
use core::convert::Infallible;
use cortex_m_rt::entry;
use dissector_unit::as5048b::{self, As5048b};
use dissector_unit::hal::{AnalogInput, CurrentSense, Io, QuadratureCounter};
use dissector_unit::{Unit, UnitConfig};
use embassy_stm32::adc::{Adc, AdcChannel, AnyAdcChannel, SampleTime};
use embassy_stm32::gpio::{Level, Output, OutputType, Speed};
use embassy_stm32::i2c::{self, I2c};
use embassy_stm32::mode::Blocking;
use embassy_stm32::peripherals::{ADC1, TIM15};
use embassy_stm32::time::Hertz;
use embassy_stm32::timer::GeneralInstance4Channel;
use embassy_stm32::timer::low_level::{CountingMode, Timer};
use embassy_stm32::timer::qei::{Config as QeiConfig, Qei};
use embassy_stm32::timer::simple_pwm::{PwmPin, SimplePwm};
use embassy_stm32::usart::{self, BufferedUart};
use embassy_stm32::{bind_interrupts, peripherals};
use embedded_hal::pwm::SetDutyCycle;
use embedded_hal_bus::i2c::RefCellDevice;
use panic_halt as _;

bind_interrupts!(struct Irqs {
    USART1 => usart::BufferedInterruptHandler<peripherals::USART1>;
});

/// This unit's serial number (each board's own: from the flash's
/// configuration sector in production; a constant here).
const SERIAL: &str = "DSX-0001";
const VERSION: [u8; 3] = [0, 3, 0];
const SYSCLK_HZ: u64 = 170_000_000;

/// A timer in encoder mode.
struct Encoder<'d, T: GeneralInstance4Channel>(Qei<'d, T>);
impl<T: GeneralInstance4Channel> QuadratureCounter for Encoder<'_, T> {
    fn count(&mut self) -> u16 {
        self.0.count()
    }
}

/// One channel of TIM15 as PWM (embassy's `SimplePwm` takes four-channel
/// timers only; TIM15 has two): its compare register through the timer's
/// register block.
struct Tim15Pwm<'a> {
    timer: &'a Timer<'static, TIM15>,
    channel: usize,
}
impl embedded_hal::pwm::ErrorType for Tim15Pwm<'_> {
    type Error = Infallible;
}
impl SetDutyCycle for Tim15Pwm<'_> {
    fn max_duty_cycle(&self) -> u16 {
        self.timer.get_max_compare_value().saturating_add(1)
    }
    fn set_duty_cycle(&mut self, duty: u16) -> Result<(), Infallible> {
        self.timer.regs_2ch_cmp().ccr(self.channel).write(|w| w.set_ccr(duty));
        Ok(())
    }
}

/// An input of ADC1, read when asked.
struct Analog<'a> {
    adc: &'a RefCell<Adc<'static, ADC1>>,
    channel: AnyAdcChannel<'static, ADC1>,
    /// mA per ADC count, and the count at 0 mA (current sense only).
    ma_per_count: f32,
    zero: u16,
}
impl AnalogInput for Analog<'_> {
    fn read_raw(&mut self) -> u16 {
        self.adc.borrow_mut().blocking_read(&mut self.channel, SampleTime::CYCLES12_5)
    }
}
impl CurrentSense for Analog<'_> {
    fn current_ma(&mut self) -> i16 {
        let raw = f32::from(self.read_raw()) - f32::from(self.zero);
        (raw * self.ma_per_count).clamp(-32768.0, 32767.0) as i16
    }
}

/// The DWT cycle counter, extended past its 32 bits by noticing wraps
/// (read every control step, far more often than its 25 s wrap).
struct Clock {
    last: u32,
    high: u64,
}
impl Clock {
    fn now_us(&mut self) -> u64 {
        let c = cortex_m::peripheral::DWT::cycle_count();
        if c < self.last {
            self.high += 1 << 32;
        }
        self.last = c;
        (self.high + u64::from(c)) * 1_000_000 / SYSCLK_HZ
    }
}

#[entry]
fn main() -> ! {
    let mut config = embassy_stm32::Config::default();
    {
        use embassy_stm32::rcc::*;
        // HSI16 / 4 * 85 / 2 = 170 MHz
        config.rcc.pll = Some(Pll {
            source: PllSource::HSI,
            prediv: PllPreDiv::DIV4,
            mul: PllMul::MUL85,
            divp: None,
            divq: None,
            divr: Some(PllRDiv::DIV2),
        });
        config.rcc.sys = Sysclk::PLL1_R;
        config.rcc.boost = true;
        // the ADCs from the system clock (their driver divides it to 60 MHz
        // at most); the I²C buses and USART1 keep their default, the APB clocks
        config.rcc.mux.adc12sel = mux::Adcsel::SYS;
    }
    let p = embassy_stm32::init(config);
    // embassy's init has claimed the core peripherals (it steals them for
    // the NVIC and SysTick); the debug block and the cycle counter are ours
    #[allow(unsafe_code)]
    // SAFETY: DCB and DWT are used here only, and nowhere by embassy
    let mut cp = unsafe { cortex_m::Peripherals::steal() };
    cp.DCB.enable_trace();
    cp.DWT.enable_cycle_counter();

    // built-in encoders: six timers in encoder mode
    let qc = QeiConfig::default();
    let mut e0 = Encoder(Qei::new(p.TIM1, p.PE9, p.PE11, qc));
    let mut e1 = Encoder(Qei::new(p.TIM2, p.PA0, p.PA1, qc));
    let mut e2 = Encoder(Qei::new(p.TIM3, p.PA6, p.PA4, qc));
    let mut e3 = Encoder(Qei::new(p.TIM4, p.PB6, p.PB7, qc));
    let mut e4 = Encoder(Qei::new(p.TIM5, p.PB2, p.PC12, qc));
    let mut e5 = Encoder(Qei::new(p.TIM8, p.PC6, p.PC7, qc));

    // drive PWM at 20 kHz: TIM20's four channels, TIM15's two
    let pwm20 = SimplePwm::new(
        p.TIM20,
        Some(PwmPin::new(p.PE2, OutputType::PushPull)),
        Some(PwmPin::new(p.PE3, OutputType::PushPull)),
        Some(PwmPin::new(p.PF2, OutputType::PushPull)),
        Some(PwmPin::new(p.PE1, OutputType::PushPull)),
        Hertz(20_000),
        CountingMode::EdgeAlignedUp,
    );
    let ch = pwm20.split();
    let (mut p0, mut p1, mut p2, mut p3) = (ch.ch1, ch.ch2, ch.ch3, ch.ch4);
    for c in [&mut p0, &mut p1, &mut p2, &mut p3] {
        c.set_duty_cycle(0);
        c.enable();
    }
    let _tim15_pins = (
        PwmPin::<TIM15, embassy_stm32::timer::Ch1>::new(p.PB14, OutputType::PushPull),
        PwmPin::<TIM15, embassy_stm32::timer::Ch2>::new(p.PB15, OutputType::PushPull),
    );
    let tim15: Timer<'static, TIM15> = Timer::new(p.TIM15);
    tim15.set_frequency(Hertz(20_000), embassy_stm32::timer::low_level::RoundTo::Slower);
    {
        let r = tim15.regs_2ch_cmp();
        // TIM15_CCMR1 holds both channels' output modes (the register
        // model types it per channel): PWM mode 1 (OCxM = 0b110) with
        // preload (OCxPE), channel 1 in bits 6:3, channel 2 in bits 14:11
        r.ccmr_output(0)
            .modify(|w| w.0 = (w.0 & !0x0101_7878) | (0b110 << 4) | (1 << 3) | (0b110 << 12) | (1 << 11));
        for c in 0..2 {
            r.ccr(c).write(|w| w.set_ccr(0));
            r.ccer().modify(|w| w.set_cce(c, true));
        }
        tim15.set_moe(true);
        tim15.start();
    }
    let mut p4 = Tim15Pwm { timer: &tim15, channel: 0 };
    let mut p5 = Tim15Pwm { timer: &tim15, channel: 1 };

    // direction lines
    let out = |pin: embassy_stm32::Peri<'static, embassy_stm32::gpio::AnyPin>| Output::new(pin, Level::Low, Speed::Low);
    let mut dirs = [
        out(p.PD0.into()),
        out(p.PD1.into()),
        out(p.PD2.into()),
        out(p.PD3.into()),
        out(p.PD4.into()),
        out(p.PD5.into()),
    ];

    // the AS5048B: three buses at 1 MHz, two chips a bus
    let mut ic = i2c::Config::default();
    ic.frequency = Hertz(1_000_000);
    let bus1: RefCell<I2c<'static, Blocking, i2c::Master>> = RefCell::new(I2c::new_blocking(p.I2C1, p.PB8, p.PB9, ic));
    let bus2: RefCell<I2c<'static, Blocking, i2c::Master>> = RefCell::new(I2c::new_blocking(p.I2C2, p.PA9, p.PA8, ic));
    let bus3: RefCell<I2c<'static, Blocking, i2c::Master>> = RefCell::new(I2c::new_blocking(p.I2C3, p.PC8, p.PC9, ic));

    // halls and current sense on ADC1
    let adc = RefCell::new(Adc::new(p.ADC1, Default::default()));
    let analog = |channel: AnyAdcChannel<'static, ADC1>, ma_per_count: f32, zero: u16| Analog {
        adc: &adc,
        channel,
        ma_per_count,
        zero,
    };
    // DRV5055A4: 12.5 mV/mT around mid-supply, read raw; current sense
    // amplifiers: 1.5 V at 0 A, 0.5 mA a count
    let cur = |ch| analog(ch, 0.5, 1861);
    let mut halls = [analog(p.PC0.degrade_adc(), 1.0, 0), analog(p.PC1.degrade_adc(), 1.0, 0)];
    let mut currents = [
        cur(p.PC2.degrade_adc()),
        cur(p.PC3.degrade_adc()),
        cur(p.PB0.degrade_adc()),
        cur(p.PB1.degrade_adc()),
        cur(p.PB11.degrade_adc()),
        cur(p.PB12.degrade_adc()),
    ];

    // the console link
    static mut TX: [u8; 4096] = [0; 4096];
    static mut RX: [u8; 1024] = [0; 1024];
    let mut uc = usart::Config::default();
    uc.baudrate = 1_000_000;
    // SAFETY: the one use of each buffer, before anything else runs
    #[allow(unsafe_code)]
    let (tx_buf, rx_buf) = unsafe { (&mut *core::ptr::addr_of_mut!(TX), &mut *core::ptr::addr_of_mut!(RX)) };
    let Ok(mut link) = BufferedUart::new(p.USART1, p.PC5, p.PC4, tx_buf, rx_buf, Irqs, uc) else {
        panic!("USART1 refuses its configuration");
    };

    let pwm: [&mut dyn SetDutyCycle<Error = Infallible>; 6] = [&mut p0, &mut p1, &mut p2, &mut p3, &mut p4, &mut p5];
    let [d0, d1, d2, d3, d4, d5] = &mut dirs;
    let qei: [&mut dyn QuadratureCounter; 6] = [&mut e0, &mut e1, &mut e2, &mut e3, &mut e4, &mut e5];
    let [h0, h1] = &mut halls;
    let [c0, c1, c2, c3, c4, c5] = &mut currents;
    let mut io = Io {
        pwm,
        dir: [d0, d1, d2, d3, d4, d5],
        qei,
        bus: [
            RefCellDevice::new(&bus1),
            RefCellDevice::new(&bus1),
            RefCellDevice::new(&bus2),
            RefCellDevice::new(&bus2),
            RefCellDevice::new(&bus3),
            RefCellDevice::new(&bus3),
        ],
        encoders: [0x40, 0x41, 0x40, 0x41, 0x40, 0x41].map(As5048b::new),
        hall: [h0 as &mut dyn AnalogInput, h1],
        current: [c0 as &mut dyn CurrentSense, c1, c2, c3, c4, c5],
    };
    let _ = as5048b::REG_AGC;

    let cfg = UnitConfig {
        serial: dissector_protocol::serial(SERIAL).unwrap_or_default(),
        firmware: VERSION,
        simulated: false,
        // the six AS5048B are read one after the other, blocking: about
        // 83 µs each at 1 MHz, 0.5 ms a step, so steps every 1 ms here
        // (the simulated unit's 250 µs needs the buses read by DMA, in
        // parallel: docs/firmware.md)
        control_period_us: 1000,
        ..UnitConfig::default()
    };
    // the boot identifier and session numbers from the cycle counter's
    // state at this point and the chip's unique id (a TRNG-less part)
    #[allow(unsafe_code)]
    // SAFETY: the unique device id, read-only words at 0x1FFF_7590
    let uid = unsafe { core::ptr::read_volatile(0x1FFF_7590 as *const u32) };
    let seed = (u64::from(uid) << 32) | u64::from(cortex_m::peripheral::DWT::cycle_count());
    let mut unit = Unit::new(cfg, seed);
    let mut clock = Clock { last: 0, high: 0 };
    let period = u64::from(unit.config().control_period_us);
    let mut next = clock.now_us();
    let mut rx = [0u8; 64];
    loop {
        let now = clock.now_us();
        let mut n = 0;
        while n < rx.len() {
            match embedded_hal_nb::serial::Read::read(&mut link) {
                Ok(b) => {
                    rx[n] = b;
                    n += 1;
                }
                Err(_) => break,
            }
        }
        if n > 0 {
            unit.receive(now, &rx[..n], &mut |f| {
                let _ = embedded_io::Write::write_all(&mut link, f);
            });
        }
        if now >= next {
            unit.step(now, &mut io, &mut |f| {
                let _ = embedded_io::Write::write_all(&mut link, f);
            });
            next += period;
            if next + 10 * period < now {
                next = now; // far behind (a debugger's halt): do not race to catch up
            }
        }
    }
}
