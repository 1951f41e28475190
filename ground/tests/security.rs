//! A secured link with real parts: `ground certs` writes the CA, certificates, credentials and
//! configurations; a `ground router` with TLS, a user/password dictionary and access control;
//! an onboard and a recorder as clients; independent Python eclipse-zenoh clients as the
//! outsider (plain TCP, no credentials), the viewer (reads, cannot write) and another vehicle
//! (writes only under its own keys).
#![allow(clippy::unwrap_used, clippy::expect_used)] // tests: a failed expectation is the failure

mod common;

use common::*;
use serde_json::Value;
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::Duration;

fn client(endpoint: &str, config: Option<&Path>, args: &[&str]) -> Value {
    let mut c = Command::new(python());
    c.arg(workspace().join("scripts/py/zenoh_inject.py"))
        .args(["--connect", endpoint]);
    if let Some(cfg) = config {
        c.arg("--config").arg(cfg);
    }
    c.args(args);
    serde_json::from_slice(&run_ok(c).stdout).unwrap()
}

fn event(seq: u64, text: &str) -> String {
    format!(
        r#"{{"stamp_ns":1000,"seq":{seq},"run_id":1,"kind":"finished","severity":"info","text":"{text}"}}"#
    )
}

#[test]
fn tls_credentials_and_access_control_keep_outsiders_out_and_forgeries_off_the_record() {
    let dir = tmp_dir("security");
    let certs = dir.join("certs");
    let out = ground()
        .args(["certs", "--out"])
        .arg(&certs)
        .args([
            "--host",
            "localhost",
            "--host",
            "127.0.0.1",
            "--vehicle",
            "car1",
            "--vehicle",
            "car2",
        ])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    for f in [
        "ca.pem",
        "router.pem",
        "router-key.pem",
        "users.txt",
        "router.json5",
        "vehicle-car1.json5",
        "vehicle-car2.json5",
        "ground.json5",
        "viewer.json5",
    ] {
        assert!(certs.join(f).exists(), "{f}");
    }
    let port = free_port();
    let tls = format!("tls/localhost:{port}");
    let mut router = ground()
        .args(["router", "--zenoh-config"])
        .arg(certs.join("router.json5"))
        .args([
            "--listen",
            &format!("tls/0.0.0.0:{port}"),
            "--duration-s",
            "60",
        ])
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    std::thread::sleep(Duration::from_millis(1000));
    let mcap = dir.join("secure.mcap");
    let rec = ground()
        .args(["record", "--vehicle", "all", "--zenoh-config"])
        .arg(certs.join("ground.json5"))
        .args(["--connect", &tls, "--json", "--out"])
        .arg(&mcap)
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    // The recorder's TLS session and subscription reach the router before the vehicle starts
    // (a first sample published before they match is left to zenoh-ext's late-publisher
    // history, which once lost the first two under load: not what this test is about).
    std::thread::sleep(Duration::from_millis(3000));
    let run = onboard()
        .args([
            "run",
            "--source",
            "sim:high-dynamic:2",
            "--vehicle",
            "car1",
            "--speed",
            "2",
            "--max-seconds",
            "30",
            "--zenoh-config",
        ])
        .arg(certs.join("vehicle-car1.json5"))
        .args(["--connect", &tls, "--json"])
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    std::thread::sleep(Duration::from_millis(2000));
    // The outsider: plain TCP to the TLS port, and TLS without credentials.
    let plain = client(
        &format!("tcp/localhost:{port}"),
        None,
        &["--read", "spinatt/**", "--seconds", "1"],
    );
    assert!(plain["open_error"].is_string(), "plain TCP got in: {plain}");
    let anon_cfg = dir.join("anonymous.json5");
    std::fs::write(
        &anon_cfg,
        format!(
            r#"{{"transport": {{"link": {{"tls": {{"root_ca_certificate": "{}"}}}}}}}}"#,
            certs.join("ca.pem").display()
        ),
    )
    .unwrap();
    let anon = client(
        &tls,
        Some(&anon_cfg),
        &["--read", "spinatt/**", "--seconds", "1"],
    );
    assert!(
        anon["open_error"].is_string(),
        "no credentials got in: {anon}"
    );
    // The viewer reads everything the vehicle sends, and cannot write.
    let forged = event(0, "forged by the viewer");
    let viewer = client(
        &tls,
        Some(&certs.join("viewer.json5")),
        &[
            "--read",
            "spinatt/**",
            "--seconds",
            "2",
            "--put",
            "spinatt/car1/event",
            &forged,
        ],
    );
    assert!(viewer["open_error"].is_null(), "{viewer}");
    assert!(
        viewer["received"].as_u64().unwrap() > 50,
        "the viewer reads: {viewer}"
    );
    assert!(
        viewer["received_keys"]
            .as_array()
            .unwrap()
            .iter()
            .any(|k| k == "spinatt/car1/state")
    );
    // Another vehicle cannot write under car1's keys, nor read; under its own it may write.
    let as_car2 = event(0, "forged by car2");
    let car2 = client(
        &tls,
        Some(&certs.join("vehicle-car2.json5")),
        &[
            "--read",
            "spinatt/**",
            "--seconds",
            "1",
            "--put",
            "spinatt/car1/event",
            &as_car2,
            "--put",
            "spinatt/car2/event",
            &event(0, "car2's own"),
        ],
    );
    assert!(car2["open_error"].is_null(), "{car2}");
    assert_eq!(car2["received"], 0, "a vehicle reads nothing: {car2}");
    // Live parameters: the viewer's change never reaches the vehicle; the ground's is applied.
    let set_as = |who: &str, value: &str| {
        ground()
            .args(["param", "car1", "set", "low_dynamic.window_s", value])
            .args(["--timeout-s", "2", "--json", "--zenoh-config"])
            .arg(certs.join(format!("{who}.json5")))
            .args(["--connect", &tls])
            .output()
            .unwrap()
    };
    let by_viewer = set_as("viewer", "0.6");
    assert!(
        !by_viewer.status.success(),
        "the viewer set a parameter: {}",
        String::from_utf8_lossy(&by_viewer.stdout)
    );
    let by_ground = set_as("ground", "0.8");
    assert!(
        by_ground.status.success(),
        "{}",
        String::from_utf8_lossy(&by_ground.stderr)
    );
    let ack: Value = serde_json::from_slice(&by_ground.stdout).unwrap();
    assert_eq!(ack["value"], 0.8, "{ack}");
    assert_eq!(ack["previous"], 1.0, "{ack}");
    let published: Value = serde_json::from_slice(&run.wait_with_output().unwrap().stdout).unwrap();
    std::thread::sleep(Duration::from_millis(800));
    let _ = Command::new("kill")
        .args(["-TERM", &rec.id().to_string()])
        .status();
    let recorded = rec.wait_with_output().unwrap();
    assert!(recorded.status.success());
    let _ = router.kill();
    let _ = router.wait();
    let v = check_mcap(&mcap, false);
    for topic in ["state", "imu", "gps", "event", "config"] {
        assert_eq!(
            v["channels"][format!("spinatt/car1/{topic}")],
            published["published"][topic],
            "{topic}: everything the vehicle sent over TLS is recorded: {v}"
        );
    }
    let l = shared::recording::load(&mcap).unwrap();
    let texts: Vec<&str> = l
        .vehicles
        .values()
        .flat_map(|d| d.events.iter().map(|e| e.msg.text.as_str()))
        .collect();
    assert!(
        !texts.iter().any(|t| t.contains("forged")),
        "a forgery reached the recording: {texts:?}"
    );
    assert!(
        texts.contains(&"car2's own"),
        "car2 writes under its own keys: {texts:?}"
    );
    let changes: Vec<&&str> = texts
        .iter()
        .filter(|t| t.starts_with("parameter "))
        .collect();
    assert_eq!(changes.len(), 1, "{changes:?}");
    assert!(
        changes[0].starts_with("parameter low_dynamic.window_s = 0.8 (was 1.0), set by "),
        "{changes:?}"
    );
    assert!(l.vehicles["car1"].rejected.is_empty());
}

#[test]
fn the_router_refuses_to_listen_in_the_open_without_tls_and_authentication() {
    let port = free_port();
    let out = ground()
        .args([
            "router",
            "--listen",
            &format!("tcp/0.0.0.0:{port}"),
            "--duration-s",
            "1",
        ])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let said = String::from_utf8_lossy(&out.stderr);
    assert!(
        said.contains("refusing to listen")
            && said.contains("not TLS")
            && said.contains("no user/password"),
        "{said}"
    );
    // On loopback, or with --insecure (said loudly), it runs.
    for args in [
        vec!["--listen".to_string(), format!("tcp/127.0.0.1:{port}")],
        vec![
            "--listen".to_string(),
            format!("tcp/0.0.0.0:{port}"),
            "--insecure".into(),
        ],
    ] {
        let out = ground()
            .arg("router")
            .args(&args)
            .args(["--duration-s", "1"])
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{args:?}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        if args.contains(&"--insecure".to_string()) {
            assert!(String::from_utf8_lossy(&out.stderr).contains("warning: --insecure"));
        }
    }
}
