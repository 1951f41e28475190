//! `ground param` during a live run, with real parts: a router, an onboard and a recorder over
//! loopback TCP. A change is validated by the estimator's rules, applied between two steps,
//! answered with the value in force, refused with the reason when it must be; the recording
//! (read back with the independent Python `mcap` reader) holds the change with who made it and
//! the configuration now in force.
#![allow(clippy::unwrap_used, clippy::expect_used)] // tests: a failed expectation is the failure

mod common;

use common::*;
use serde_json::Value;
use std::time::Duration;

fn param(endpoint: &str, args: &[&str]) -> std::process::Output {
    ground()
        .arg("param")
        .args(args)
        .args(["--mode", "client", "--connect", endpoint])
        .output()
        .unwrap()
}

fn param_json(endpoint: &str, args: &[&str]) -> Value {
    let out = param(endpoint, &[args, &["--json"]].concat());
    assert!(
        out.status.success(),
        "ground param {args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

fn refused(endpoint: &str, args: &[&str]) -> String {
    let out = param(endpoint, args);
    assert!(!out.status.success(), "ground param {args:?} was accepted");
    String::from_utf8_lossy(&out.stderr).into_owned()
}

#[test]
fn a_parameter_set_during_a_live_run_is_applied_acknowledged_and_recorded_with_who_set_it() {
    let LiveRun {
        endpoint,
        mcap,
        router,
        recorder: rec,
        onboard: run,
    } = start_live_run("param", "sim:high-dynamic:1", "12");
    std::thread::sleep(Duration::from_secs(3));
    let key = "low_dynamic.tilt_sigma_deg";
    let listed = param_json(&endpoint, &["car1", "list"]);
    assert_eq!(listed["params"][key], 0.5, "{listed}");
    assert!(listed["params"].as_object().unwrap().len() > 50);
    assert_eq!(param_json(&endpoint, &["car1", "get", key])["value"], 0.5);
    let ack = param_json(&endpoint, &["car1", "set", key, "0.7"]);
    assert_eq!(ack["value"], 0.7, "{ack}");
    assert_eq!(ack["previous"], 0.5, "{ack}");
    assert!(ack["by"].as_str().unwrap().contains('@'), "{ack}");
    let applied_ns = ack["stamp_ns"].as_u64().unwrap();
    assert!(applied_ns > 1_000_000_000, "{ack}");
    assert_eq!(param_json(&endpoint, &["car1", "get", key])["value"], 0.7);
    // Refused, with the reason: the section's rule, the type, a name, a restart.
    let e = refused(&endpoint, &["car1", "set", key, "-1"]);
    assert!(e.contains("expected a positive number, got -1"), "{e}");
    let e = refused(&endpoint, &["car1", "set", "switching.roll_axis", "x"]);
    assert!(e.contains("invalid type"), "{e}");
    let e = refused(&endpoint, &["car1", "set", "low_dynamic.tilt_sigma", "1"]);
    assert!(e.contains("low_dynamic.tilt_sigma_deg"), "{e}");
    let e = refused(&endpoint, &["car1", "set", "ukf.alpha", "0.5"]);
    assert!(e.contains("restart the run"), "{e}");
    // The refusals changed nothing.
    assert_eq!(param_json(&endpoint, &["car1", "get", key])["value"], 0.7);
    let e = refused(&endpoint, &["car9", "list", "--timeout-s", "1"]);
    assert!(e.contains("car9 did not answer"), "{e}");
    let out = run.wait_with_output().unwrap();
    assert!(out.status.success());
    std::thread::sleep(Duration::from_millis(800));
    assert!(stop_term(rec).status.success());
    let _ = stop_term(router);
    let v = check_mcap(&mcap, false);
    let events: Vec<&Value> = v["events"].as_array().unwrap().iter().collect();
    let set: Vec<&&Value> = events.iter().filter(|e| e["kind"] == "param-set").collect();
    assert_eq!(set.len(), 1, "{}", v["events"]);
    let text = set[0]["text"].as_str().unwrap();
    assert!(
        text.starts_with("parameter low_dynamic.tilt_sigma_deg = 0.7 (was 0.5), set by ")
            && text.contains('@'),
        "{text}"
    );
    assert_eq!(set[0]["stamp_ns"].as_u64().unwrap(), applied_ns);
    let refusals = events
        .iter()
        .filter(|e| e["kind"] == "param-refused")
        .count();
    assert_eq!(refusals, 4, "{}", v["events"]);
    // The configuration in force after the change is in the recording.
    let configs = v["configs"].as_array().unwrap();
    assert!(
        configs
            .first()
            .is_some_and(|c| c.as_str().unwrap().contains("tilt_sigma_deg = 0.5")),
        "{configs:?}"
    );
    assert!(
        configs
            .last()
            .is_some_and(|c| c.as_str().unwrap().contains("tilt_sigma_deg = 0.7")),
        "{configs:?}"
    );
}

/// A query that finds no vehicle yet (zenoh finishes it at once with no reply, as it does for
/// one the router has no route for) is asked again until the timeout: a `ground param` started
/// before the vehicle is up gets its answer once the vehicle comes up.
#[test]
fn a_parameter_asked_for_before_the_vehicle_is_up_is_answered_once_it_is() {
    let port = free_port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let router = spawn_router(port);
    std::thread::sleep(Duration::from_millis(800));
    let asked = ground()
        .args(["param", "car1", "get", "low_dynamic.tilt_sigma_deg"])
        .args(["--json", "--timeout-s", "20"])
        .args(["--mode", "client", "--connect", &endpoint])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    std::thread::sleep(Duration::from_millis(1500));
    let run = spawn_onboard(&endpoint, "sim:high-dynamic:1", "30");
    let out = asked.wait_with_output().unwrap();
    let _ = stop_term(run);
    let _ = stop_term(router);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["value"], 0.5, "{v}");
}
