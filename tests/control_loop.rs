//! The control loop run by the real binary (`demo --headless`): what it
//! reports, and that its thread runs on memory it touched before its
//! schedule started.

use std::process::Command;

fn headless(seconds: &str, env: &[(&str, &str)]) -> serde_json::Value {
    let out = Command::new(env!("CARGO_BIN_EXE_dissector-console"))
        .args(["demo", "--headless", "--seconds", seconds])
        .envs(env.iter().copied())
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    serde_json::from_slice(&out.stdout).unwrap()
}

/// A page fault on the control thread is time the iteration does not
/// control: on a virtual machine one first touch of a huge page took 6-8
/// ms. The loop's memory is touched before its schedule starts and the
/// allocator keeps it: what faults remain are the first runs of code
/// (10-17 in a release run, 17-32 in a debug one, 3 s after homing).
#[cfg(target_os = "linux")]
#[test]
fn the_control_thread_takes_almost_no_page_faults_once_running() {
    let doc = headless("3", &[]);
    let faults = doc["control_thread_page_faults"]
        .as_u64()
        .expect("the loop's page faults are reported");
    eprintln!("control thread page faults in 3 s: {faults}");
    // (the same run with mimalloc's purging takes several times more: the
    // ignored measurement below)
    assert!(faults <= 50, "{faults} page faults on the control thread in 3 s");
}

/// What the bound above defends against, measured: with mimalloc's default
/// purging (freed memory given back after 10 ms) the loop takes page
/// faults again and again. How many depends on the clock (the purge delay
/// against the loop's allocations), so this is a measurement that prints
/// its figures (`cargo test -p dissector-console --test it control_loop:: --
/// --ignored --nocapture`), not a check: on an AMD EPYC debug run, over the
/// whole run with homing, 52-54 kept against 200-240 purging.
#[cfg(target_os = "linux")]
#[test]
#[ignore = "a measurement: prints page faults kept against purging"]
fn page_faults_with_the_heap_kept_and_with_mimalloc_s_purging() {
    let total = |d: &serde_json::Value| {
        d["control_thread_page_faults"].as_u64().unwrap() + d["control_thread_page_faults_while_homing"].as_u64().unwrap()
    };
    let kept = total(&headless("3", &[]));
    let purging = total(&headless("3", &[("MIMALLOC_PURGE_DELAY", "10")]));
    println!("control thread page faults, whole 3 s run: {kept} with the heap kept, {purging} with mimalloc's purging");
}

/// The threads of process `pid` named `comm` and the processors each may
/// run on (`Cpus_allowed_list` in `/proc`).
#[cfg(target_os = "linux")]
fn cpus_of_threads(pid: u32, comm: &str) -> Vec<String> {
    let mut found = Vec::new();
    for task in std::fs::read_dir(format!("/proc/{pid}/task")).into_iter().flatten().flatten() {
        let name = std::fs::read_to_string(task.path().join("comm")).unwrap_or_default();
        if name.trim_end() != comm {
            continue;
        }
        let status = std::fs::read_to_string(task.path().join("status")).unwrap_or_default();
        if let Some(l) = status.lines().find_map(|l| l.strip_prefix("Cpus_allowed_list:")) {
            found.push(l.trim().to_owned());
        }
    }
    found
}

/// On two or more processors the control thread keeps the last one, and
/// the window's thread, which hands frames to the X server in long system
/// calls, stays off it (ARCHITECTURE.md, Cross-cutting). Read from `/proc`
/// while the console runs: headless, and the window under Xvfb.
#[cfg(target_os = "linux")]
#[test]
fn the_control_thread_keeps_the_last_processor_and_the_window_s_thread_stays_off_it() {
    let n = std::thread::available_parallelism().map_or(1, std::num::NonZero::get);
    if n < 2 {
        eprintln!("one processor: nothing to keep apart");
        return;
    }
    let last = (n - 1).to_string();
    let others = if n == 2 { "0".to_owned() } else { format!("0-{}", n - 2) };
    let wait_for = |pid: u32, comm: &str| {
        for _ in 0..200 {
            let c = cpus_of_threads(pid, comm);
            if !c.is_empty() {
                return c;
            }
            std::thread::sleep(std::time::Duration::from_millis(50));
        }
        panic!("no thread {comm:?} in process {pid}");
    };
    // headless: the control thread
    let mut child = Command::new(env!("CARGO_BIN_EXE_dissector-console"))
        .args(["demo", "--headless", "--seconds", "8"])
        .stdout(std::process::Stdio::null())
        .spawn()
        .unwrap();
    // the console starts itself again once (its heaps kept): the thread
    // is in the process that runs the loop, found by its name
    std::thread::sleep(std::time::Duration::from_secs(3));
    let pid = child.id();
    let control = wait_for(pid, "control");
    child.kill().unwrap();
    child.wait().unwrap();
    assert_eq!(control, vec![last.clone()], "the control thread on the last processor only");
    // the window under Xvfb: its main thread off that processor, the
    // control thread on it
    let dir = std::env::temp_dir().join(format!("dissector-affinity-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let report = dir.join("threads.txt");
    let script = format!(
        "'{}' --demo --no-record & P=$!; sleep 8; \
         for t in /proc/$P/task/*; do echo \"$(cat $t/comm) $(grep Cpus_allowed_list $t/status | cut -f2)\"; done > '{}'; \
         echo \"main $(grep Cpus_allowed_list /proc/$P/status | cut -f2)\" >> '{}'; kill $P; wait $P",
        env!("CARGO_BIN_EXE_dissector-console"),
        report.display(),
        report.display()
    );
    let out = Command::new("xvfb-run")
        .args(["-a", "-s", "-screen 0 1280x800x24 -nolisten tcp", "sh", "-c", &script])
        .env("XDG_RUNTIME_DIR", &dir)
        .output()
        .expect("xvfb-run (make test installs it)");
    let threads = std::fs::read_to_string(&report).unwrap_or_default();
    let _ = std::fs::remove_dir_all(&dir);
    let cpus = |name: &str| -> Vec<&str> {
        threads
            .lines()
            .filter_map(|l| l.rsplit_once(' '))
            .filter(|(comm, _)| *comm == name)
            .map(|(_, c)| c)
            .collect()
    };
    assert_eq!(
        cpus("control"),
        vec![last.as_str()],
        "{threads} {}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert_eq!(cpus("main"), vec![others.as_str()], "the window's thread: {threads}");
}
