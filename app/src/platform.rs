//! What the console asks of the operating system for its real-time thread:
//! processor affinity, real-time priority, the thread's processor time and
//! page faults, whether this is a virtual machine, and the allocator
//! settings the process restarts itself with. Imports nothing of the crate.

/// The calling thread to real-time (FIFO) scheduling at priority 50.
///
/// # Errors
/// The system refused (no privilege), in its words.
pub fn raise_priority() -> Result<(), String> {
    use thread_priority::{
        RealtimeThreadSchedulePolicy, ThreadPriority, ThreadSchedulePolicy, set_thread_priority_and_policy, thread_native_id,
    };
    let prio = ThreadPriority::Crossplatform(50u8.try_into().map_err(|e| format!("{e:?}"))?);
    set_thread_priority_and_policy(
        thread_native_id(),
        prio,
        ThreadSchedulePolicy::Realtime(RealtimeThreadSchedulePolicy::Fifo),
    )
    .map_err(|e| format!("{e:?}"))
}

/// The calling thread's processor time, µs.
#[must_use]
pub fn thread_cpu_us() -> f64 {
    let t = rustix::time::clock_gettime(rustix::time::ClockId::ThreadCPUTime);
    t.tv_sec as f64 * 1e6 + t.tv_nsec as f64 * 1e-3
}

/// The calling thread's id, as `/proc` names it.
#[must_use]
pub fn thread_id() -> i32 {
    rustix::thread::gettid().as_raw_pid()
}

/// The processor kept for the control thread on a machine with two or
/// more: the last one. The screen's thread is kept off it
/// ([`keep_off_control_cpu`]).
#[must_use]
pub fn control_cpu() -> Option<usize> {
    let n = std::thread::available_parallelism().map_or(1, std::num::NonZero::get);
    (n >= 2).then(|| n - 1)
}

/// Lets the calling thread run on `cpus` only.
fn run_on(cpus: impl IntoIterator<Item = usize>) -> Result<(), String> {
    let mut set = rustix::thread::CpuSet::new();
    for c in cpus {
        set.set(c);
    }
    rustix::thread::sched_setaffinity(None, &set).map_err(|e| e.to_string())
}

/// Pins the calling thread to the control thread's processor.
///
/// # Errors
/// The system refused, in its words.
pub fn pin_to_control_cpu() -> Result<(), String> {
    control_cpu().map_or(Ok(()), |cpu| run_on([cpu]))
}

/// Keeps the calling thread (the screen's) off the control thread's
/// processor. The kernel here may not preempt a thread inside a system call
/// (`CONFIG_PREEMPT_NONE`), and the screen's thread hands each frame to the X
/// server in one large socket write (Mesa's software present): up to ~18 ms
/// in which a real-time thread waiting for that processor cannot run.
/// Threads created before the call (the rasteriser's) keep every processor.
pub fn keep_off_control_cpu() {
    if let Some(cpu) = control_cpu() {
        let _ = run_on(0..cpu);
    }
}

/// Page faults (minor and major) thread `tid` of this process has taken so
/// far, from `/proc`; `None` where that cannot be read.
#[must_use]
pub fn thread_page_faults(tid: i32) -> Option<u64> {
    let stat = std::fs::read_to_string(format!("/proc/self/task/{tid}/stat")).ok()?;
    // after the command's name (in parentheses, may hold spaces): field 3
    // on; minflt is field 10, majflt field 12
    let fields: Vec<&str> = stat.rsplit_once(')')?.1.split_whitespace().collect();
    let minor: u64 = fields.get(7)?.parse().ok()?;
    let major: u64 = fields.get(9)?.parse().ok()?;
    Some(minor + major)
}

/// A word for the operator when this computer is a virtual machine (the
/// processor's `hypervisor` flag): its host can take a processor away for
/// milliseconds, and an iteration caught by that overruns.
#[must_use]
pub fn virtual_machine_note() -> Option<String> {
    let cpuinfo = std::fs::read_to_string("/proc/cpuinfo").ok()?;
    let flags = cpuinfo.lines().find(|l| l.starts_with("flags"))?;
    flags.split_whitespace().any(|f| f == "hypervisor").then(|| {
        "This computer is a virtual machine: its host can take the processor away from the control loop for \
         milliseconds, and an iteration it catches overruns. `make rtcheck` measures how often; drive the robot \
         from dedicated cores or real hardware."
            .to_owned()
    })
}

/// Both allocators of the console are told to keep the memory they have
/// touched instead of handing it back to the system after each free:
///
/// - Mesa and the X libraries allocate with glibc's malloc, which by default
///   hands the top of its heap back after each large free and takes it again
///   the next frame: ~55 000 page faults a second with the screen on, each
///   with TLB flushes that reach the control thread's processor too (and on
///   a virtual machine, exits to the host). With heap trimming off the
///   console saw ~150 a second, the screen ran at 54 fps instead of 40-48
///   and the control loop's jitter p99 halved.
/// - Our own code allocates with mimalloc, which gives freed pages back
///   after 10 ms and backs its segments with transparent huge pages: the
///   control thread touching such memory takes a page fault, and in this
///   virtual machine a huge page's first touch was traced taking 6-8 ms
///   (the host backing 2 MiB on demand): an overrun. Purging off, huge
///   pages off (a 4 KiB page's fault took ~9 µs) and the loop's memory
///   touched before it starts (`control::realtime::warm_up_memory`): 90
///   headless runs of 2 s had 2 overruns; before, 13 in 30.
///
/// Both read their settings only when a program starts, so the console
/// starts itself again, once, with them. Returns only when that is not
/// needed or the new start failed.
#[cfg(target_os = "linux")]
pub fn restart_with_heaps_kept() {
    use std::os::unix::process::CommandExt;
    const TUNABLES: &str = "glibc.malloc.trim_threshold=268435456:glibc.malloc.mmap_threshold=33554432";
    const MIMALLOC: [(&str, &str); 2] = [("MIMALLOC_PURGE_DELAY", "-1"), ("MIMALLOC_ALLOW_THP", "0")];
    let current = std::env::var("GLIBC_TUNABLES").unwrap_or_default();
    let glibc_set = current.contains("glibc.malloc.trim_threshold");
    let mimalloc_unset: Vec<_> = MIMALLOC.iter().filter(|(k, _)| std::env::var_os(k).is_none()).collect();
    if glibc_set && mimalloc_unset.is_empty() {
        return; // set already (by us, or by whoever started us)
    }
    let Ok(exe) = std::env::current_exe() else { return };
    let tunables = match (glibc_set, current.is_empty()) {
        (true, _) => current,
        (false, true) => TUNABLES.to_owned(),
        (false, false) => format!("{current}:{TUNABLES}"),
    };
    let mut command = std::process::Command::new(&exe);
    let mut args = std::env::args_os();
    let arg0 = args.next().unwrap_or_else(|| exe.clone().into_os_string());
    command.arg0(arg0).args(args).env("GLIBC_TUNABLES", tunables);
    for (k, v) in mimalloc_unset {
        command.env(k, v);
    }
    // returns only if the new start failed: then run on as we are
    let err = command.exec();
    eprintln!("dissector-console: could not restart with the heaps kept ({err}); running on");
}

#[cfg(not(target_os = "linux"))]
pub fn restart_with_heaps_kept() {}

#[cfg(test)]
mod tests {
    use super::*;

    #[cfg(target_os = "linux")]
    #[test]
    fn a_threads_page_faults_are_read_and_count_memory_touched_for_the_first_time() {
        const PAGE: usize = 4096;
        const PAGES: usize = 1024;
        const LEN: usize = PAGES * PAGE;
        use rustix::mm::{Advice, MapFlags, ProtFlags};
        // 4 MiB mapped fresh (not from the allocator, which may hand back
        // memory touched before) and kept from huge pages, so that each
        // 4 KiB page written is one first-touch fault whatever the
        // system's THP setting
        #[allow(unsafe_code)]
        // SAFETY: a new private anonymous mapping, used only below
        let block = unsafe { rustix::mm::mmap_anonymous(std::ptr::null_mut(), LEN, ProtFlags::READ | ProtFlags::WRITE, MapFlags::PRIVATE) }
            .expect("mmap")
            .cast::<u8>();
        #[allow(unsafe_code)]
        // SAFETY: the whole mapping; advice only
        unsafe { rustix::mm::madvise(block.cast(), LEN, Advice::LinuxNoHugepage) }.expect("madvise");
        let tid = thread_id();
        let before = thread_page_faults(tid).expect("read from /proc");
        for k in 0..PAGES {
            #[allow(unsafe_code)]
            // SAFETY: inside the mapping
            unsafe {
                block.add(k * PAGE).write_volatile(1);
            }
        }
        let after = thread_page_faults(tid).unwrap();
        #[allow(unsafe_code)]
        // SAFETY: the mapping made above, no longer used
        unsafe { rustix::mm::munmap(block.cast(), LEN) }.expect("munmap");
        eprintln!("page faults {before} -> {after} for {PAGES} pages touched");
        let taken = after - before;
        assert!(
            (PAGES as u64..=PAGES as u64 + 64).contains(&taken),
            "{taken} page faults for {PAGES} pages touched once"
        );
        assert_eq!(thread_page_faults(0), None, "no thread 0");
    }
}
