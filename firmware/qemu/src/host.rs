//! What the firmware asks of QEMU's host through semihosting: its command
//! line, a file to read, a message and an exit when something is wrong.
#![allow(unsafe_code)] // semihosting calls

use cortex_m_semihosting::{debug, hprintln, nr, syscall};

/// The command line given with `-semihosting-config …,arg=…`, or "".
pub fn cmdline(buf: &mut [u8; 512]) -> &str {
    let mut block = [buf.as_mut_ptr() as usize, buf.len()];
    // SAFETY: SYS_GET_CMDLINE writes at most `block[1]` bytes into the
    // buffer `block[0]` points at, and the length it wrote into `block[1]`.
    // (the block's own address goes in r1: `syscall!` with one argument would
    // wrap it in a block of its own)
    let r = unsafe { cortex_m_semihosting::syscall1(nr::GET_CMDLINE, block.as_mut_ptr() as usize) };
    if r != 0 {
        return "";
    }
    let n = block[1].min(buf.len());
    core::str::from_utf8(buf.get(..n).unwrap_or_default()).unwrap_or("")
}

/// The value of the word of `args` that starts with `key`.
pub fn arg<'a>(args: &'a str, key: &str) -> Option<&'a str> {
    args.split(' ').find_map(|w| w.strip_prefix(key))
}

pub fn number(s: &str) -> Option<u64> {
    s.trim().parse().ok()
}

/// Hex digits into bytes; the count.
pub fn unhex(hex: &[u8], out: &mut [u8]) -> Option<usize> {
    let digit = |c: u8| (c as char).to_digit(16);
    let hex = hex.strip_suffix(b"\r").unwrap_or(hex);
    if !hex.len().is_multiple_of(2) || hex.len() / 2 > out.len() {
        return None;
    }
    for (slot, pair) in out.iter_mut().zip(hex.chunks(2)) {
        let &[h, l] = pair.first_chunk::<2>()?;
        *slot = (digit(h)? * 16 + digit(l)?) as u8;
    }
    Some(hex.len() / 2)
}

/// Reads the host file `path` into `buf`; what it holds.
pub fn read_file<'a>(path: &str, buf: &'a mut [u8]) -> Option<&'a [u8]> {
    let mut name = [0u8; 256];
    let bytes = path.as_bytes();
    if bytes.len() >= name.len() {
        return None;
    }
    name.get_mut(..bytes.len())?.copy_from_slice(bytes);
    // SAFETY: SYS_OPEN reads a NUL-terminated name of the given length;
    // mode 0 is "r" (read, text).
    let fd = unsafe { syscall!(OPEN, name.as_ptr(), 0usize, bytes.len()) };
    if fd == usize::MAX {
        return None;
    }
    // SAFETY: SYS_READ writes at most `buf.len()` bytes into `buf`; it
    // answers how many it did not read.
    let left = unsafe { syscall!(READ, fd, buf.as_mut_ptr(), buf.len()) };
    // SAFETY: closes the handle SYS_OPEN gave.
    unsafe { syscall!(CLOSE, fd) };
    let n = buf.len().checked_sub(left)?;
    if n == buf.len() {
        return None; // it may not all have fitted: refuse rather than cut
    }
    buf.get(..n)
}

/// Says what is wrong and ends the run.
pub fn fail(why: &str) -> ! {
    hprintln!("firmware: {}", why);
    debug::exit(debug::EXIT_FAILURE);
    loop {
        cortex_m::asm::wfi();
    }
}
