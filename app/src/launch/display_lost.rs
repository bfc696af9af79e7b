//! The X server going away under the window, caught where Xlib catches it.
//!
//! winit unwraps its XCB requests, so most of the time a display that goes
//! away panics inside the event loop, and `window::run_window` catches that.
//! But winit also calls Xlib (its input method, its keyboard state), and an
//! Xlib call that finds the connection broken runs Xlib's I/O error handler,
//! whose default prints "X connection to :N broken" and calls `exit(1)`: the
//! control loop killed mid-tick, the recording left unfinished, no word of
//! ours. An I/O error handler may not return to Xlib, so the one installed
//! here ends the session itself: the registered ending (the loop stopped,
//! the recording finished and said), the same plain message as the panic's
//! path, then exit 1. Xlib is loaded the way winit loads it (`x11-dl`), so
//! the handler is the one of the process's single libX11.

use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, Ordering};

/// What ends the session when the display is lost: registered by the
/// console once its loop and recorder run, taken by the handler or, on a
/// normal end, by the console itself.
type Ending = Box<dyn FnOnce() + Send>;
static ENDING: Mutex<Option<Ending>> = Mutex::new(None);
/// The first handler call does the ending; any other thread's waits for the
/// exit.
static ENDING_STARTED: AtomicBool = AtomicBool::new(false);

/// Registers what ends the session if the display is lost (replacing any
/// ending registered before).
pub fn on_display_lost(ending: impl FnOnce() + Send + 'static) {
    if let Ok(mut slot) = ENDING.lock() {
        *slot = Some(Box::new(ending));
    }
}

/// Takes the registered ending back, so that the console runs it itself.
#[must_use]
pub fn take_ending() -> Option<Ending> {
    ENDING.lock().ok().and_then(|mut s| s.take())
}

/// The session's end for a lost display, in the console's words; the
/// message of the panic's path too.
#[must_use]
pub fn lost_display_message(details: &str) -> String {
    format!(
        "dissector-console: the window system failed under the console window (the display went away?); \
         the control loop was stopped. Details: {details}"
    )
}

/// Runs the registered ending, says what happened and exits with 1. Called
/// by the handler; never returns.
pub fn end_for_lost_display(details: &str) -> ! {
    if ENDING_STARTED.swap(true, Ordering::AcqRel) {
        // another thread is ending the session: it exits the process
        loop {
            std::thread::park();
        }
    }
    if let Some(ending) = take_ending() {
        ending();
    }
    eprintln!("{}", lost_display_message(details));
    std::process::exit(1)
}

// The console's only unsafe code: a C callback handed to libX11, which no
// safe crate wraps (winit keeps Xlib's default handler).
#[cfg(target_os = "linux")]
#[allow(unsafe_code)]
mod xlib {
    use std::sync::OnceLock;

    /// libX11, kept loaded for as long as its handler is installed.
    static XLIB: OnceLock<Option<x11_dl::xlib::Xlib>> = OnceLock::new();

    unsafe extern "C" fn io_error(_display: *mut x11_dl::xlib::Display) -> std::os::raw::c_int {
        super::end_for_lost_display("the connection to the X server was lost (Xlib I/O error)")
    }

    pub fn install() -> bool {
        let lib = XLIB.get_or_init(|| x11_dl::xlib::Xlib::open().ok());
        let Some(lib) = lib else { return false };
        // SAFETY: XSetIOErrorHandler only stores the pointer; `io_error`
        // never returns to Xlib (it exits the process), as Xlib requires.
        unsafe { (lib.XSetIOErrorHandler)(Some(io_error)) };
        true
    }
}

/// Installs the handler of a lost X connection, where libX11 is present
/// (on Wayland or another system it is not needed: winit's errors come back
/// as panics or errors). Whether it is installed.
pub fn guard_xlib() -> bool {
    #[cfg(target_os = "linux")]
    return xlib::install();
    #[cfg(not(target_os = "linux"))]
    false
}
