//! `ground mark` during a live run, with real parts: a router, an onboard and a recorder over
//! loopback TCP; the mark goes over zenoh to the recorder, which writes it into the recording
//! (read back with the independent Python `mcap` reader) with who made it.
#![allow(clippy::unwrap_used, clippy::expect_used)] // tests: a failed expectation is the failure

mod common;

use common::*;
use serde_json::Value;
use std::time::Duration;

#[test]
fn a_window_marked_during_a_live_run_lands_in_the_recording_with_who_marked_it() {
    let LiveRun {
        endpoint,
        mcap,
        router,
        recorder: rec,
        onboard: run,
    } = start_live_run("mark", "sim:high-dynamic:1", "14");
    std::thread::sleep(Duration::from_secs(7));
    // The last 3 s, as an engineer who just saw something would mark it.
    let mut c = ground();
    c.args([
        "mark",
        "car1",
        "--label",
        "wobble at spin-up",
        "--from",
        "-3",
        "--to",
        "now",
        "--note",
        "table at 600 rpm",
    ])
    .args(["--mode", "client", "--connect", &endpoint]);
    run_ok(c);
    // A vehicle that is not there is an error that says so.
    let out = ground()
        .args([
            "mark",
            "car9",
            "--label",
            "x",
            "--mode",
            "client",
            "--connect",
            &endpoint,
        ])
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("car9 is not live"),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let published: Value = serde_json::from_slice(&run.wait_with_output().unwrap().stdout).unwrap();
    std::thread::sleep(Duration::from_millis(800));
    assert!(stop_term(rec).status.success());
    let _ = stop_term(router);
    let v = check_mcap(&mcap, false);
    assert_eq!(
        v["channels"]["spinatt/car1/state"],
        published["published"]["state"]
    );
    let marks: Vec<&Value> = v["annotations"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|a| a["kind"] == "user")
        .collect();
    assert_eq!(marks.len(), 1, "{}", v["annotations"]);
    let m = marks[0];
    assert_eq!(m["label"], "wobble at spin-up");
    let note = m["note"].as_str().unwrap();
    assert!(
        note.starts_with("table at 600 rpm (marked by ") && note.contains('@'),
        "{note}"
    );
    let (start, end) = (
        m["start_ns"].as_u64().unwrap() as f64 * 1e-9,
        m["end_ns"].as_u64().unwrap() as f64 * 1e-9,
    );
    eprintln!("marked {start:.3}–{end:.3} s onboard time: {m}");
    // Three seconds, ending about 7 s into a real-time run (scheduling and start-up slack).
    assert!((end - start - 3.0).abs() < 0.05, "{start}–{end}");
    assert!((4.0..9.0).contains(&end), "{start}–{end}");
    // The recorder gave it an id of this recording, distinct from its own windows' ids.
    let mut ids: Vec<u64> = v["annotations"]
        .as_array()
        .unwrap()
        .iter()
        .map(|a| a["id"].as_u64().unwrap())
        .collect();
    let n = ids.len();
    ids.sort_unstable();
    ids.dedup();
    assert_eq!(ids.len(), n, "{}", v["annotations"]);
    assert!(m["id"].as_u64().unwrap() > 0);
}
