//! The control loop's own thread: `control`, on its own processor, at
//! real-time priority where allowed, its memory touched before its
//! schedule starts, ticking the [`Controller`] at a fixed rate on an
//! absolute schedule. It takes intents from a bounded channel, polls the
//! input devices, and publishes a snapshot for the screen every 10 ms
//! without ever waiting for a reader.

use crate::control::contract::{ControlPort, InputPoller, Intent, Severity, Snapshot};
use crate::control::controller::Controller;
use crate::platform;
use std::sync::atomic::{AtomicBool, AtomicI32, AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, SyncSender, TrySendError};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// How far (in periods) the control loop catches up after a late wake-up
/// before it gives the missed ticks up.
const CATCH_UP_PERIODS: u32 = 10;
/// A snapshot for the screen this often: it draws at most 60 frames a
/// second, and each snapshot is work (and allocation) on this thread.
const PUBLISH_EVERY_US: u64 = 10_000;
/// Intents queued for the loop; a full queue drops the newest.
const INTENT_QUEUE: usize = 64;

/// The shared latest snapshot: the control thread swaps it, readers clone it.
pub type SharedSnapshot = Arc<Mutex<Option<Arc<Snapshot>>>>;

/// Handle of the running control thread.
pub struct ControlHandle {
    pub intents: SyncSender<(u64, Intent)>,
    pub snapshot: SharedSnapshot,
    pub start: Instant,
    stop: Arc<AtomicBool>,
    faults: Arc<LoopFaults>,
    ended: Arc<Ended>,
    thread: Option<std::thread::JoinHandle<()>>,
}

/// Set when the control thread has ended (its controller, and with it the
/// unit's connection, dropped).
#[derive(Default)]
struct Ended {
    done: Mutex<bool>,
    signal: std::sync::Condvar,
}

/// Stops the control loop from where its handle is out of reach: the
/// window's handler of a lost X connection, which runs inside the event
/// loop that owns the handle and never returns to it.
#[derive(Clone)]
pub struct LoopStopper {
    stop: Arc<AtomicBool>,
    ended: Arc<Ended>,
}

impl LoopStopper {
    /// Asks the loop to stop and waits for its thread to end (the unit's
    /// connection closed, as on any stop: its watchdog stops the drives), at
    /// most `timeout`. Whether it ended.
    #[must_use]
    pub fn stop_and_wait(&self, timeout: Duration) -> bool {
        self.stop.store(true, Ordering::Relaxed);
        let Ok(done) = self.ended.done.lock() else {
            return false;
        };
        self.ended.signal.wait_timeout_while(done, timeout, |d| !*d).is_ok_and(|(d, _)| *d)
    }
}

/// Where the control thread's page faults are counted: its thread id and
/// its count when the schedule started (0 until then).
#[derive(Default)]
struct LoopFaults {
    tid: AtomicI32,
    at_start: AtomicU64,
}

impl ControlHandle {
    #[must_use]
    pub fn now_us(&self) -> u64 {
        self.start.elapsed().as_micros() as u64
    }
    /// Sends an intent; never blocks (a full queue drops it and says so).
    pub fn send(&self, intent: Intent) -> bool {
        match self.intents.try_send((self.now_us(), intent)) {
            Ok(()) => true,
            Err(TrySendError::Full(_) | TrySendError::Disconnected(_)) => false,
        }
    }
    #[must_use]
    pub fn latest(&self) -> Option<Arc<Snapshot>> {
        self.snapshot.lock().ok().and_then(|s| s.clone())
    }
    /// Page faults the control thread has taken since its schedule started
    /// (after its memory was warmed up); read from `/proc` by the caller's
    /// thread, never by the loop. `None` before the loop runs or off Linux.
    #[must_use]
    pub fn page_faults_in_loop(&self) -> Option<u64> {
        let tid = self.faults.tid.load(Ordering::Acquire);
        if tid == 0 {
            return None;
        }
        Some(platform::thread_page_faults(tid)?.saturating_sub(self.faults.at_start.load(Ordering::Acquire)))
    }
    /// What stops this loop without its handle.
    #[must_use]
    pub fn stopper(&self) -> LoopStopper {
        LoopStopper {
            stop: self.stop.clone(),
            ended: self.ended.clone(),
        }
    }
}

impl Drop for ControlHandle {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

impl ControlPort for ControlHandle {
    fn send(&self, intent: Intent) -> bool {
        ControlHandle::send(self, intent)
    }
    fn latest(&self) -> Option<Arc<Snapshot>> {
        ControlHandle::latest(self)
    }
    fn now_us(&self) -> u64 {
        ControlHandle::now_us(self)
    }
}

/// Heap touched and given back to this thread's allocator before the loop
/// starts, more than the loop holds at once (its snapshots, log lines and
/// records: well under 1 MiB).
const WARM_HEAP_BYTES: usize = 8 << 20;
/// Stack touched before the loop starts (of the thread's 2 MiB).
const WARM_STACK_BYTES: usize = 256 << 10;

/// Touches heap and stack the control loop will use, so that its iterations
/// do not take first-touch page faults. The heap blocks are freed to the
/// allocator, which keeps them for this thread: the console asks mimalloc
/// never to give freed memory back to the system and to use no huge pages
/// (`MIMALLOC_PURGE_DELAY`, `MIMALLOC_ALLOW_THP`: `platform::restart_with_heaps_kept`).
fn warm_up_memory() {
    let sizes = [64usize, 256, 1 << 10, 4 << 10, 16 << 10, 64 << 10, 256 << 10];
    let per_size = WARM_HEAP_BYTES / sizes.len();
    let mut blocks: Vec<Vec<u8>> = Vec::new();
    for size in sizes {
        // filled, not zeroed: zeroed memory may be handed out untouched
        blocks.extend((0..per_size / size).map(|_| vec![1u8; size]));
    }
    std::hint::black_box(&blocks);
    drop(blocks);
    touch_stack();
}

#[inline(never)]
fn touch_stack() {
    let mut stack = [0u8; WARM_STACK_BYTES];
    for i in (0..stack.len()).step_by(4096) {
        stack[i] = 1;
    }
    std::hint::black_box(&stack);
}

/// The control loop's next deadline after the one at `due`, at `now`.
/// It keeps to the schedule (as ros2_control's loop does): after a late
/// wake-up the next ticks are due at once, back to back, until the loop is on
/// time again, so it runs at its configured rate. Only a stall of more than
/// [`CATCH_UP_PERIODS`] is given up: the schedule restarts from `now`.
fn next_deadline<T>(due: T, now: T, period: Duration) -> T
where
    T: Copy + PartialOrd + std::ops::Add<Duration, Output = T>,
{
    let next = due + period;
    if now > next + period * CATCH_UP_PERIODS { now } else { next }
}

/// The thread's preparation before its schedule starts: its own processor
/// (clear of the screen's thread), real-time scheduling where the system
/// allows it (on a loaded machine a normal thread is woken late by
/// milliseconds), and its memory touched. Memory touched for the first time
/// costs a page fault, and in a virtual machine whose host hands out fresh
/// memory on demand one such fault took 6 ms (traced).
fn prepare(controller: &mut Controller) {
    if let Err(e) = platform::pin_to_control_cpu() {
        controller.say(0, Severity::Info, format!("Control thread not kept on its own processor ({e})."));
    }
    if let Err(e) = platform::raise_priority() {
        controller.say(
            0,
            Severity::Warning,
            format!("Control thread runs without real-time priority ({e}); expect jitter."),
        );
    }
    if let Some(note) = platform::virtual_machine_note() {
        controller.say(0, Severity::Info, note);
    }
    warm_up_memory();
    // the first snapshot's allocations, before the schedule
    drop(controller.snapshot(0));
}

/// The running loop's parts, on its thread.
struct Running {
    controller: Controller,
    pollers: Vec<Box<dyn InputPoller>>,
    intents: Receiver<(u64, Intent)>,
    shared: SharedSnapshot,
    start: Instant,
    period: Duration,
    last_publish_us: u64,
}

impl Running {
    /// One iteration: intents, inputs, the tick, the latency of a new
    /// input, a snapshot for the screen; its work timed.
    fn iteration(&mut self) {
        let began = Instant::now();
        let began_cpu = platform::thread_cpu_us();
        let now_us = self.start.elapsed().as_micros() as u64;
        let c = &mut self.controller;
        while let Ok((_, intent)) = self.intents.try_recv() {
            c.handle(now_us, intent);
        }
        let mut sample = None;
        for p in &mut self.pollers {
            let mut lines = Vec::new();
            if let Some(s) = p.poll(now_us, &mut |sev, text| lines.push((sev, text))) {
                sample = Some(s);
            }
            for (sev, text) in lines {
                c.say(now_us, sev, text);
            }
        }
        c.set_external_input(sample);
        let tick_began = Instant::now();
        c.tick(now_us);
        let tick_us = tick_began.elapsed().as_secs_f64() * 1e6;
        if let Some(inp) = c.take_new_input() {
            let handed_us = self.start.elapsed().as_micros() as u64;
            c.record_latency(handed_us.saturating_sub(inp.t_us) as f64);
        }
        // Never wait for the reader: if it holds the slot (it may have been
        // preempted meanwhile), publish next tick.
        let publish_began = Instant::now();
        if now_us.saturating_sub(self.last_publish_us) >= PUBLISH_EVERY_US {
            let snap = Arc::new(c.snapshot(now_us));
            if let Ok(mut slot) = self.shared.try_lock() {
                *slot = Some(snap);
                self.last_publish_us = now_us;
            }
        }
        let publish_us = publish_began.elapsed().as_secs_f64() * 1e6;
        let work_us = began.elapsed().as_secs_f64() * 1e6;
        if work_us > self.period.as_secs_f64() * 1e6 {
            // on the processor for how much of it: the rest the thread was
            // kept off it (by the system or the hypervisor)
            let cpu_us = platform::thread_cpu_us() - began_cpu;
            let text = format!(
                "Control iteration took {work_us:.0} µs, {cpu_us:.0} µs of it on the processor (tick {tick_us:.0} of which device {:.0}, snapshot {publish_us:.0}, inputs and intents {:.0}).",
                c.last_device_us(),
                work_us - tick_us - publish_us
            );
            c.say(now_us, Severity::Warning, text);
        }
        c.record_work(work_us);
    }
}

/// Runs `controller` on a named thread at its rate; `start` is the clock's
/// origin (shared with the UI, which stamps its key samples with it).
///
/// # Panics
/// The thread cannot be started (the system is out of threads).
pub fn spawn(mut controller: Controller, pollers: Vec<Box<dyn InputPoller>>, start: Instant) -> ControlHandle {
    let (tx, rx) = std::sync::mpsc::sync_channel::<(u64, Intent)>(INTENT_QUEUE);
    let shared: SharedSnapshot = Arc::new(Mutex::new(None));
    let stop = Arc::new(AtomicBool::new(false));
    let faults = Arc::new(LoopFaults::default());
    let ended = Arc::new(Ended::default());
    let (shared2, stop2, faults2, ended2) = (shared.clone(), stop.clone(), faults.clone(), ended.clone());
    let period = Duration::from_secs_f64(1.0 / controller.rate_hz().max(1.0));
    let thread = std::thread::Builder::new()
        .name("control".into())
        .spawn(move || {
            prepare(&mut controller);
            let tid = platform::thread_id();
            if let Some(n) = platform::thread_page_faults(tid) {
                faults2.at_start.store(n, Ordering::Release);
                faults2.tid.store(tid, Ordering::Release);
            }
            let mut running = Running {
                controller,
                pollers,
                intents: rx,
                shared: shared2,
                start,
                period,
                last_publish_us: 0,
            };
            let mut next = Instant::now();
            while !stop2.load(Ordering::Relaxed) {
                running.iteration();
                let now = Instant::now();
                next = next_deadline(next, now, period);
                if next > now {
                    std::thread::sleep(next - now);
                }
            }
            drop(running);
            if let Ok(mut done) = ended2.done.lock() {
                *done = true;
                ended2.signal.notify_all();
            }
        })
        .expect("spawn the control thread");
    ControlHandle {
        intents: tx,
        snapshot: shared,
        start,
        stop,
        faults,
        ended,
        thread: Some(thread),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_loop_catches_up_after_a_late_wake_up_and_gives_up_a_long_stall() {
        let ms = Duration::from_millis;
        let period = ms(1);
        // on time: the next period
        assert_eq!(next_deadline(ms(100), ms(100), period), ms(101));
        // woken 3 ms late: the next three deadlines are already due (back to back)
        let (mut due, now) = (ms(100), ms(103));
        let mut at_once = 0;
        loop {
            due = next_deadline(due, now, period);
            if due > now {
                break;
            }
            at_once += 1;
        }
        assert_eq!((at_once, due), (3, ms(104)), "three ticks caught up, then on schedule");
        // a stall of more than CATCH_UP_PERIODS: the schedule restarts from now
        let late = ms(100) + period * (CATCH_UP_PERIODS + 2);
        assert_eq!(next_deadline(ms(100), late, period), late);
    }
}
