//! `ground mark` during a live run, with real parts: a router, an onboard and a recorder over
//! loopback TCP; the mark goes over zenoh to the recorder, which writes it into the recording
//! (read back with the independent Python `mcap` reader) with who made it.
#![allow(clippy::unwrap_used, clippy::expect_used)] // tests: a failed expectation is the failure

mod common;

use common::*;
use serde_json::Value;
use std::time::Duration;

/// The recording's only `user` window.
fn the_one_user_window(v: &Value) -> &Value {
    let marks: Vec<&Value> = v["annotations"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|a| a["kind"] == "user")
        .collect();
    assert_eq!(marks.len(), 1, "{}", v["annotations"]);
    marks[0]
}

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
    let m = the_one_user_window(&v);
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

/// The key in the recorder's terminal: Enter starts a window (its label typed first), Enter
/// again ends it; the window lands in the live recording in the vehicle's onboard time.
#[test]
fn enter_in_the_recorders_terminal_starts_and_ends_a_window() {
    use std::io::Write as _;
    let dir = tmp_dir("mark-keys");
    let port = free_port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let router = spawn_router(port);
    std::thread::sleep(Duration::from_millis(800));
    let mcap = dir.join("rec.mcap");
    let mut rec = ground()
        .args(["record", "--vehicle", "car1", "--mark-keys", "on"])
        .args(["--mode", "client", "--connect", &endpoint])
        .args(["--viewer", "none", "--json", "--out"])
        .arg(&mcap)
        .stdin(std::process::Stdio::piped())
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    std::thread::sleep(Duration::from_millis(1500));
    let run = onboard()
        .args(["run", "--source", "sim:high-dynamic:1", "--vehicle", "car1"])
        .args(["--max-seconds", "10"])
        .args(["--mode", "client", "--connect", &endpoint, "--json"])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    std::thread::sleep(Duration::from_secs(4));
    let mut keys = rec.stdin.take().unwrap();
    keys.write_all(b"spin-up wobble\n").unwrap();
    keys.flush().unwrap();
    std::thread::sleep(Duration::from_secs(2));
    keys.write_all(b"table at 600 rpm\n").unwrap();
    keys.flush().unwrap();
    drop(keys);
    let _ = run.wait_with_output().unwrap();
    std::thread::sleep(Duration::from_millis(800));
    let out = stop_term(rec);
    assert!(out.status.success());
    let _ = stop_term(router);
    let said = String::from_utf8_lossy(&out.stderr);
    assert!(
        said.contains("window \"spin-up wobble\" started at car1 "),
        "{said}"
    );
    let v = check_mcap(&mcap, false);
    let m = the_one_user_window(&v);
    assert_eq!(m["label"], "spin-up wobble");
    let note = m["note"].as_str().unwrap();
    assert!(
        note.starts_with("table at 600 rpm (marked in the recorder's terminal by ")
            && note.contains('@'),
        "{note}"
    );
    let (start, end) = (
        m["start_ns"].as_u64().unwrap() as f64 * 1e-9,
        m["end_ns"].as_u64().unwrap() as f64 * 1e-9,
    );
    // Two seconds of a real-time run, some 4 s in (start-up and scheduling slack).
    assert!((end - start - 2.0).abs() < 0.3, "{start}–{end}");
    assert!((2.0..7.0).contains(&start), "{start}–{end}");
}
