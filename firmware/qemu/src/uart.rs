//! UART0 of the MPS2 board: ARM's CMSDK APB UART at 0x4000_4000.
//! Registers (CMSDK technical reference): DATA 0x00, STATE 0x04 (bit 0 TX
//! full, bit 1 RX full), CTRL 0x08 (bit 0 TX enable, bit 1 RX enable, bit 3
//! RX interrupt enable), INTSTATUS/INTCLEAR 0x0C (bit 1 RX), BAUDDIV 0x10
//! (at least 16). Its receive buffer holds one byte: the RX interrupt
//! (IRQ 0) moves each byte into a queue as it comes.
#![allow(unsafe_code)] // memory-mapped registers, the interrupt's queue

use core::cell::RefCell;
use cortex_m::interrupt::Mutex;
use cortex_m::peripheral::NVIC;

const BASE: usize = 0x4000_4000;
const DATA: *mut u32 = BASE as *mut u32;
const STATE: *mut u32 = (BASE + 0x04) as *mut u32;
const CTRL: *mut u32 = (BASE + 0x08) as *mut u32;
const INTCLEAR: *mut u32 = (BASE + 0x0C) as *mut u32;
const BAUDDIV: *mut u32 = (BASE + 0x10) as *mut u32;

/// Bytes received and not yet taken (4 KiB: 60 ms of commands at the
/// console's rate; a byte that finds it full is lost, as on a line).
static RX: Mutex<RefCell<heapless::Deque<u8, 4096>>> = Mutex::new(RefCell::new(heapless::Deque::new()));

#[derive(Clone, Copy)]
struct Irq(u16);
// SAFETY: 0 is UART0's RX line on this board, a valid interrupt number.
unsafe impl cortex_m::interrupt::InterruptNumber for Irq {
    fn number(self) -> u16 {
        self.0
    }
}
const UART0_RX_LINE: Irq = Irq(0);

/// The RX interrupt: every byte the UART holds into the queue.
#[unsafe(no_mangle)]
extern "C" fn UART0RX() {
    cortex_m::interrupt::free(|cs| {
        let mut q = RX.borrow(cs).borrow_mut();
        // SAFETY: UART0's registers, at their documented addresses.
        unsafe {
            // clear first, then empty: a byte landing in between raises
            // the interrupt again instead of waiting unseen in the buffer
            INTCLEAR.write_volatile(2);
            while STATE.read_volatile() & 2 != 0 {
                let b = DATA.read_volatile() as u8;
                let _ = q.push_back(b);
            }
        }
    });
}

/// The interrupts portion of the vector table: UART0 RX and TX, the rest
/// unused.
#[repr(C)]
pub union Vector {
    handler: unsafe extern "C" fn(),
    reserved: usize,
}
unsafe extern "C" {
    fn UART0TX();
}
#[unsafe(link_section = ".vector_table.interrupts")]
#[unsafe(no_mangle)]
pub static __INTERRUPTS: [Vector; 2] = [Vector { handler: UART0RX }, Vector { handler: UART0TX }];

pub struct Uart(());

impl Uart {
    /// Enables UART0's transmitter, receiver and receive interrupt (25 MHz
    /// / 217: 115 200 baud on a real board; QEMU moves bytes at its own
    /// pace).
    pub fn take() -> Self {
        // SAFETY: UART0's registers, at their documented addresses; this
        // is the only code that configures them.
        unsafe {
            BAUDDIV.write_volatile(217);
            CTRL.write_volatile(0b1011);
            NVIC::unmask(UART0_RX_LINE);
        }
        Uart(())
    }

    /// Writes `b` if the transmitter has room.
    pub fn try_write(&mut self, b: u8) -> bool {
        // SAFETY: as in `take`.
        unsafe {
            if STATE.read_volatile() & 1 != 0 {
                return false;
            }
            DATA.write_volatile(u32::from(b));
        }
        true
    }

    /// Takes what has arrived, up to `buf`'s length.
    pub fn read_available(&mut self, buf: &mut [u8]) -> usize {
        cortex_m::interrupt::free(|cs| {
            let mut q = RX.borrow(cs).borrow_mut();
            let mut n = 0;
            for slot in buf.iter_mut() {
                let Some(b) = q.pop_front() else { break };
                *slot = b;
                n += 1;
            }
            n
        })
    }
}
