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
/// (10-17 in a release run, 17-32 in a debug one, 3 s after homing). With
/// mimalloc purging freed memory after 10 ms, as it does by default, many
/// more.
#[cfg(target_os = "linux")]
#[test]
fn the_control_thread_takes_almost_no_page_faults_once_running() {
    let doc = headless("3", &[]);
    let faults = doc["control_thread_page_faults"]
        .as_u64()
        .expect("the loop's page faults are reported");
    eprintln!("control thread page faults in 3 s: {faults}");
    assert!(faults <= 50, "{faults} page faults on the control thread in 3 s");
    // the same with mimalloc's default purging: the figure sees it (over
    // the whole run, homing included: 52-54 kept, 200-240 purging in a
    // debug run; after homing alone the difference, 17-32 against 39-47,
    // is too close to tell two runs apart)
    let total = |d: &serde_json::Value| {
        d["control_thread_page_faults"].as_u64().unwrap() + d["control_thread_page_faults_while_homing"].as_u64().unwrap()
    };
    let purging = headless("3", &[("MIMALLOC_PURGE_DELAY", "10")]);
    let (kept, with_purging) = (total(&doc), total(&purging));
    eprintln!("whole run: {kept} kept, {with_purging} with mimalloc's purging");
    assert!(with_purging >= 2 * kept, "purging: {with_purging}, kept: {kept}");
}
