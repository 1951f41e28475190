//! Live telemetry end to end, with real parts: zenoh sessions over loopback TCP, MCAP files read
//! back by the independent Python `mcap` reader, `.rrd` files checked by the Rerun CLI, a plain
//! Python zenoh subscriber. `bash scripts/test` provides the Python environment
//! (`SPINATT_PYTHON`) and puts `rerun` on PATH.
#![allow(clippy::unwrap_used, clippy::expect_used)] // tests: a failed expectation is the failure

mod common;

use common::*;
use serde_json::Value;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

#[test]
fn demo_writes_an_mcap_the_python_reader_decodes_and_an_rrd_rerun_verifies() {
    let dir = tmp_dir("demo");
    let mut c = ground();
    c.args(["demo", "--speed", "25", "--viewer", "none", "--out-dir"])
        .arg(&dir);
    let out = run_ok(c);
    let table = String::from_utf8_lossy(&out.stdout);
    assert!(
        table.contains("aukf-rbf") && table.contains("GPS outage"),
        "{table}"
    );
    let mcap = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .find(|p| p.extension().is_some_and(|x| x == "mcap"))
        .expect("an .mcap");
    let rrd = mcap.with_extension("rrd");
    let v = check_mcap(&mcap, false);
    assert_eq!(v["summary"], true, "{v}");
    assert_eq!(v["decode_failures"], 0, "{v}");
    for topic in [
        "state",
        "imu",
        "gps",
        "reference",
        "event",
        "config",
        "annotation",
    ] {
        let key = format!("spinatt/demo/{topic}");
        assert!(
            v["channels"][&key].as_u64().unwrap_or(0) > 0,
            "no {key} messages: {v}"
        );
        assert_eq!(v["schemas"][&key]["encoding"], "jsonschema", "{key}: {v}");
        assert_eq!(v["schemas"][&key]["has_properties"], true, "{key}: {v}");
    }
    assert_eq!(v["channels"]["spinatt/demo/state"], 10001, "{v}");
    assert!(
        v["gaps"].as_object().unwrap().is_empty(),
        "sequence gaps: {v}"
    );
    // The scenario's GPS outage is 40–50 s: one gps-outage window, no link loss.
    let windows: Vec<&Value> = v["annotations"].as_array().unwrap().iter().collect();
    let outages: Vec<&&Value> = windows
        .iter()
        .filter(|a| a["kind"] == "gps-outage")
        .collect();
    assert_eq!(outages.len(), 1, "{windows:?}");
    let (s, e) = (
        outages[0]["start_ns"].as_f64().unwrap() * 1e-9,
        outages[0]["end_ns"].as_f64().unwrap() * 1e-9,
    );
    assert!(
        (s - 40.0).abs() < 0.15 && (e - 50.0).abs() < 0.15,
        "window {s}–{e}"
    );
    assert!(
        windows.iter().all(|a| a["kind"] != "link-loss"),
        "{windows:?}"
    );
    assert!(
        v["metadata"]["vehicle/demo"]["estimator_config_toml"]
            .as_str()
            .unwrap_or("")
            .contains("[ukf]"),
        "{v}"
    );
    rerun_verify(&rrd);
}

#[test]
fn a_python_zenoh_subscriber_decodes_state_from_onboard_run() {
    let port = free_port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let mut sub = Command::new(python())
        .arg(workspace().join("scripts/py/zenoh_sub.py"))
        .args([&endpoint, "spinatt/py1/state", "200", "30"])
        .stdout(Stdio::piped())
        .spawn()
        .expect("python subscriber");
    wait_ready(&mut sub);
    onboard_run_json(&[
        "--source",
        "sim:high-dynamic:3",
        "--vehicle",
        "py1",
        "--speed",
        "10",
        "--max-seconds",
        "5",
        "--connect",
        &endpoint,
    ]);
    let out = sub.wait_with_output().expect("subscriber output");
    let text = String::from_utf8_lossy(&out.stdout);
    let summary: Value =
        serde_json::from_str(text.lines().last().unwrap_or("{}")).expect("summary JSON");
    assert_eq!(summary["count"], 200, "{summary}");
    assert_eq!(
        summary["estimators"],
        serde_json::json!(["aukf-rbf"]),
        "{summary}"
    );
    assert!(
        summary["encodings"]
            .to_string()
            .contains("application/json"),
        "{summary}"
    );
    for f in [
        "q_ned_from_body",
        "mu",
        "residual",
        "nis",
        "gps",
        "rbf",
        "stamp_ns",
        "seq",
    ] {
        assert!(
            summary["fields"].as_array().unwrap().iter().any(|x| x == f),
            "{f} missing: {summary}"
        );
    }
}

/// Records through a zenoh router: router, onboard and ground all separate processes.
#[test]
fn records_through_a_zenoh_router() {
    let dir = tmp_dir("router");
    let port = free_port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let mut router = ground()
        .args(["router", "--duration-s", "40", "--listen", &endpoint])
        .spawn()
        .expect("router");
    std::thread::sleep(Duration::from_millis(700));
    let mcap = dir.join("r.mcap");
    let mut rec = ground()
        .args([
            "record",
            "--vehicle",
            "r1",
            "--mode",
            "client",
            "--connect",
            &endpoint,
            "--duration-s",
            "12",
            "--out",
        ])
        .arg(&mcap)
        .stderr(Stdio::null())
        .spawn()
        .expect("recorder");
    std::thread::sleep(Duration::from_millis(1500));
    let published = onboard_run_json(&[
        "--source",
        "sim:high-dynamic:4",
        "--vehicle",
        "r1",
        "--speed",
        "20",
        "--max-seconds",
        "60",
        "--mode",
        "client",
        "--connect",
        &endpoint,
    ]);
    assert!(rec.wait().expect("recorder exit").success());
    let _ = router.kill();
    let _ = router.wait();
    let v = check_mcap(&mcap, false);
    assert_eq!(
        v["channels"]["spinatt/r1/state"], published["published"]["state"],
        "{v} vs {published}"
    );
    assert_eq!(v["decode_failures"], 0);
}

/// `kill -9` of the recorder mid-run: the file it leaves still yields every message older than
/// one second before the kill, in order and without gaps.
#[test]
fn a_killed_recorder_leaves_a_readable_recording() {
    let dir = tmp_dir("kill");
    let port = free_port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let mcap = dir.join("killed.mcap");
    let mut rec = ground()
        .args(["record", "--vehicle", "k1", "--listen", &endpoint, "--out"])
        .arg(&mcap)
        .stderr(Stdio::null())
        .spawn()
        .expect("recorder");
    std::thread::sleep(Duration::from_millis(800));
    let mut run = onboard()
        .args([
            "run",
            "--source",
            "sim:high-dynamic:5",
            "--vehicle",
            "k1",
            "--speed",
            "1",
            "--connect",
            &endpoint,
        ])
        .stderr(Stdio::null())
        .spawn()
        .expect("onboard run");
    std::thread::sleep(Duration::from_secs(6));
    let kill_unix_ns = onboard::telemetry::unix_ns();
    rec.kill().expect("kill -9"); // SIGKILL on unix
    let _ = rec.wait();
    let _ = run.kill();
    let _ = run.wait();
    let v = check_mcap(&mcap, true);
    let states = v["channels"]["spinatt/k1/state"].as_u64().unwrap_or(0);
    assert!(states > 300, "too few states recovered: {v}");
    assert!(
        v["gaps"].as_object().unwrap().is_empty(),
        "gaps in the recovered messages: {v}"
    );
    let last = v["last_log_time"].as_u64().unwrap();
    assert!(
        last + 1_000_000_000 >= kill_unix_ns,
        "lost more than the last second: last message {} ms before the kill",
        (kill_unix_ns - last) / 1_000_000
    );
    // The review tools open it and say that it was cut short.
    let info = ground_json(&["info", "--json"], &mcap);
    assert_eq!(info["closed_cleanly"], false, "{info}");
    assert!(info["damage"].is_string(), "{info}");
    assert_eq!(
        info["channels"]
            .as_array()
            .unwrap()
            .iter()
            .find(|c| c["key"] == "spinatt/k1/state")
            .unwrap()["messages"]
            .as_u64(),
        Some(states),
        "info and the Python reader recover the same states"
    );
    let rrd = dir.join("killed.rrd");
    let mut c = ground();
    c.arg("view").arg(&mcap).arg("--rrd").arg(&rrd);
    let view = run_ok(c);
    let said = String::from_utf8_lossy(&view.stderr);
    assert!(
        said.contains("TRUNCATED"),
        "view must say the file was cut short: {said}"
    );
    assert!(said.contains(&format!("{states} states")), "{said}");
    rerun_verify(&rrd);
}

/// No loss at 2 kHz IMU and 200 Hz state for 60 s over loopback TCP: what the recorder wrote
/// equals what onboard published, per channel, and the sequence numbers have no gaps.
#[test]
fn no_loss_at_2_khz_imu_and_200_hz_state_for_60_s() {
    let dir = tmp_dir("noloss");
    let port = free_port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let mcap = dir.join("noloss.mcap");
    let rec = ground()
        .args([
            "record",
            "--vehicle",
            "n1",
            "--listen",
            &endpoint,
            "--duration-s",
            "66",
            "--json",
            "--out",
        ])
        .arg(&mcap)
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .expect("recorder");
    std::thread::sleep(Duration::from_millis(1000));
    let t0 = Instant::now();
    let published = onboard_run_json(&[
        "--source",
        "sim:high-dynamic:6",
        "--imu-rate-hz",
        "2000",
        "--state-decimation",
        "10",
        "--max-seconds",
        "60",
        "--vehicle",
        "n1",
        "--connect",
        &endpoint,
    ]);
    assert!(
        t0.elapsed() >= Duration::from_secs(59),
        "the run was not paced in real time"
    );
    let out = rec.wait_with_output().expect("recorder");
    assert!(out.status.success());
    let recorded: Value = serde_json::from_slice(&out.stdout).expect("record summary");
    assert_eq!(published["dropped"], 0, "{published}");
    for topic in ["state", "imu", "gps", "reference", "event", "config"] {
        let key = format!("spinatt/n1/{topic}");
        assert_eq!(
            recorded["messages"][&key], published["published"][topic],
            "{key}: recorded {recorded} published {published}"
        );
    }
    assert!(
        published["published"]["imu"].as_u64().unwrap() >= 119_999,
        "{published}"
    );
    assert_eq!(recorded["sequence_gaps"], 0);
    let v = check_mcap(&mcap, false);
    assert!(v["gaps"].as_object().unwrap().is_empty(), "{v}");
    eprintln!(
        "latency at 2 kHz: p50 {} ms, p99 {} ms",
        recorded["latency_p50_ms"], recorded["latency_p99_ms"]
    );
}
