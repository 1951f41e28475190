//! Reviewing saved recordings, with real parts: recordings made by `ground demo` / `ground
//! record` over loopback TCP, read back by the Python `mcap` reader, `.rrd` files checked and
//! printed by the Rerun CLI, `onboard eval` as the oracle of the report's table.
#![allow(clippy::unwrap_used, clippy::expect_used)] // tests: a failed expectation is the failure

mod common;

use common::*;
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::Stdio;
use std::sync::OnceLock;
use std::time::{Duration, Instant};

/// One recording of the paper scenario (seed 1, 100 s at 25× real time: at 50× a loaded
/// machine made the recorder fall behind and lose messages), made once per run.
fn paper_recording() -> &'static Path {
    static REC: OnceLock<PathBuf> = OnceLock::new();
    REC.get_or_init(|| {
        let dir = tmp_dir("review-fixture");
        let out = ground()
            .args(["demo", "--speed", "25", "--viewer", "none", "--out-dir"])
            .arg(&dir)
            .output()
            .expect("ground demo");
        assert!(
            out.status.success(),
            "demo: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        let mcap = std::fs::read_dir(&dir)
            .unwrap()
            .map(|e| e.unwrap().path())
            .find(|p| p.extension().is_some_and(|x| x == "mcap"))
            .expect("an .mcap");
        let fixed = dir.join("paper.mcap");
        std::fs::rename(&mcap, &fixed).unwrap();
        fixed
    })
}

fn copy_of(src: &Path, name: &str) -> PathBuf {
    let dir = tmp_dir(name);
    let dst = dir.join(format!("{name}.mcap"));
    std::fs::copy(src, &dst).unwrap();
    dst
}

fn windows_of(info: &Value, vehicle: &str) -> Vec<(u64, String, String, f64, f64)> {
    let v = info["vehicles"]
        .as_array()
        .unwrap()
        .iter()
        .find(|v| v["id"] == vehicle)
        .unwrap();
    v["windows"]
        .as_array()
        .unwrap()
        .iter()
        .map(|w| {
            (
                w["id"].as_u64().unwrap(),
                w["kind"].as_str().unwrap().to_string(),
                w["label"].as_str().unwrap().to_string(),
                w["start_s"].as_f64().unwrap(),
                w["end_s"].as_f64().unwrap(),
            )
        })
        .collect()
}

/// The report's table of the paper scenario equals `onboard eval` on the same run, within
/// 0.01°, in every window; the HTML embeds the plots and the PNGs are real images.
#[test]
fn report_table_matches_onboard_eval_on_the_same_run() {
    let rec = paper_recording();
    let dir = tmp_dir("report");
    let mut c = ground();
    c.arg("report").arg(rec).arg("--out").arg(&dir);
    run_ok(c);
    let report: Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("report.json")).unwrap()).unwrap();
    let table = report[0]["table"].as_array().unwrap();
    let row = |name: &str| {
        table
            .iter()
            .find(|r| r["name"] == name)
            .unwrap_or_else(|| panic!("no row {name}: {table:?}"))["stats"]
            .clone()
    };
    let mut c = onboard();
    c.args([
        "eval",
        "sim:high-dynamic:1",
        "--estimator",
        "aukf-rbf",
        "--json",
    ]);
    let eval: Value = serde_json::from_slice(&run_ok(c).stdout).unwrap();
    let windows = &eval["estimators"][0]["windows"];
    for (ours, theirs) in [
        ("whole run", "whole"),
        ("GPS normal", "gps_normal"),
        ("GPS outage", "gps_outage"),
    ] {
        let a = row(ours);
        let b = &windows[theirs];
        for k in [
            "roll_rms_deg",
            "pitch_rms_deg",
            "yaw_rms_deg",
            "roll_max_deg",
            "pitch_max_deg",
            "yaw_max_deg",
        ] {
            let (x, y) = (a[k].as_f64().unwrap(), b[k].as_f64().unwrap());
            assert!(
                (x - y).abs() < 0.01,
                "{ours} {k}: report {x} vs onboard eval {y}"
            );
        }
        assert_eq!(a["samples"], b["samples"], "{ours}");
    }
    // Every update is in the recording (a step with a specific force and a course carries
    // both): the report's NIS counts and averages what the filter's own tally does.
    let updates = eval["estimators"][0]["consistency"]["updates"]
        .as_array()
        .unwrap();
    let n: u64 = updates.iter().map(|u| u["updates"].as_u64().unwrap()).sum();
    let sum: f64 = updates
        .iter()
        .map(|u| u["updates"].as_f64().unwrap() * u["mean_nis_dof"].as_f64().unwrap())
        .sum();
    let nis = &report[0]["nis"];
    assert_eq!(nis["samples"].as_u64().unwrap(), n, "{nis} vs {updates:?}");
    let mean = nis["mean"].as_f64().unwrap();
    assert!(
        (mean - sum / n as f64).abs() < 1e-6 * mean,
        "{nis} vs {updates:?}"
    );
    // The annotated outage 40–50 s is its own row and equals the GPS-outage window here.
    let per = table
        .iter()
        .find(|r| r["name"].as_str().unwrap().starts_with("outage #"))
        .expect("a row per outage");
    assert!(
        (per["from_s"].as_f64().unwrap() - 40.0).abs() < 0.05,
        "{per}"
    );
    assert!((per["to_s"].as_f64().unwrap() - 50.0).abs() < 0.05, "{per}");
    let outages = report[0]["outages"].as_array().unwrap();
    assert_eq!(outages.len(), 1);
    let jump = outages[0]["jump_after_return_deg"].as_array().unwrap();
    assert!(jump.iter().all(|j| j.as_f64().unwrap().is_finite()));
    let html = std::fs::read_to_string(dir.join("report.html")).unwrap();
    for png in [
        "attitude.png",
        "error.png",
        "residuals.png",
        "mu_nis.png",
        "gps.png",
    ] {
        let bytes = std::fs::read(dir.join(png)).unwrap();
        assert_eq!(&bytes[1..4], b"PNG", "{png}");
        assert!(
            html.contains(&format!("alt='{png}'")),
            "{png} not in the HTML"
        );
    }
    assert_eq!(html.matches("data:image/png;base64,").count(), 5);
}

/// add → list → remove → auto: `info`, the Python `mcap` reader and the `.rrd` (printed by the
/// Rerun CLI) show the same windows after every step.
#[test]
fn annotations_survive_round_trips() {
    let rec = copy_of(paper_recording(), "annotate");
    let annotate = |args: &[&str]| {
        let mut c = ground();
        c.arg("annotate").arg(&rec).args(args);
        run_ok(c)
    };
    annotate(&[
        "add",
        "--from",
        "20",
        "--to",
        "25.5",
        "--label",
        "spin-up to 720 deg/s",
        "--note",
        "pitch wobble",
    ]);
    annotate(&[
        "add",
        "--from",
        "60",
        "--to",
        "61",
        "--label",
        "to be removed",
    ]);
    let info = ground_json(&["info", "--json"], &rec);
    let ws = windows_of(&info, "demo");
    assert_eq!(ws.len(), 3, "{ws:?}");
    let removed = ws.iter().find(|w| w.2 == "to be removed").unwrap().0;
    annotate(&["remove", &removed.to_string()]);
    let info = ground_json(&["info", "--json"], &rec);
    assert_eq!(info["closed_cleanly"], true);
    let ws = windows_of(&info, "demo");
    let summary: Vec<(String, String, f64, f64)> = ws
        .iter()
        .map(|w| (w.1.clone(), w.2.clone(), w.3, w.4))
        .collect();
    assert_eq!(
        summary,
        vec![
            ("user".into(), "spin-up to 720 deg/s".into(), 20.0, 25.5),
            ("gps-outage".into(), "GPS outage".into(), 40.0, 50.0),
        ]
    );
    // `annotate list --json` says the same.
    let mut c = ground();
    c.arg("annotate").arg(&rec).args(["list", "--json"]);
    let list: Value = serde_json::from_slice(&run_ok(c).stdout).unwrap();
    let labels: Vec<&str> = list["demo"]
        .as_array()
        .unwrap()
        .iter()
        .map(|w| w["label"].as_str().unwrap())
        .collect();
    assert_eq!(labels, ["spin-up to 720 deg/s", "GPS outage"]);
    // The independent reader: the same windows, no sequence gaps, nothing lost.
    let py = check_mcap(&rec, false);
    let mut py_windows: Vec<(String, f64, f64)> = py["annotations"]
        .as_array()
        .unwrap()
        .iter()
        .map(|a| {
            (
                a["label"].as_str().unwrap().to_string(),
                a["start_ns"].as_f64().unwrap() * 1e-9,
                a["end_ns"].as_f64().unwrap() * 1e-9,
            )
        })
        .collect();
    py_windows.sort_by(|a, b| a.1.total_cmp(&b.1));
    assert_eq!(py_windows.len(), 2, "{py}");
    assert_eq!(py_windows[0].0, "spin-up to 720 deg/s");
    assert!((py_windows[0].1 - 20.0).abs() < 1e-6 && (py_windows[0].2 - 25.5).abs() < 1e-6);
    assert_eq!(py_windows[1].0, "GPS outage");
    assert!(py["gaps"].as_object().unwrap().is_empty(), "{py}");
    assert_eq!(py["decode_failures"], 0);
    assert_eq!(py["channels"]["spinatt/demo/state"], 10001);
    assert!(py["summary"].as_bool().unwrap());
    // The .rrd: the lanes and the log carry the windows that remain, not the removed one.
    let rrd = rec.with_extension("rrd");
    let mut c = ground();
    c.arg("view")
        .arg(&rec)
        .args(["--rrd"])
        .arg(&rrd)
        .args(["--from", "15", "--to", "55"]);
    run_ok(c);
    rerun_verify(&rrd);
    let printed = rerun_print(&rrd);
    assert!(
        printed.contains("user: spin-up to 720 deg/s"),
        "user lane missing"
    );
    assert!(
        printed.contains("gps-outage: GPS outage"),
        "outage lane missing"
    );
    assert!(printed.contains("pitch wobble"), "the note is in the log");
    // A GPS epoch's specific force, before its course in the same step, has its own series.
    assert!(
        printed.contains("/demo/consistency/earlier/specific_force"),
        "the step's earlier update is not in the .rrd"
    );
    assert!(
        printed.contains("/demo/acc_bias/z"),
        "the accelerometer's bias is not in the .rrd"
    );
    assert!(
        !printed.contains("to be removed"),
        "a removed window is in the .rrd"
    );
    // auto re-derives the outage from the GPS messages (and keeps the user window).
    annotate(&["auto"]);
    let ws = windows_of(&ground_json(&["info", "--json"], &rec), "demo");
    assert_eq!(ws.len(), 2, "{ws:?}");
    let outage = ws.iter().find(|w| w.1 == "gps-outage").unwrap();
    assert!((outage.3 - 40.0).abs() < 1e-6 && (outage.4 - 50.0).abs() < 1e-6);
    assert!(ws.iter().any(|w| w.2 == "spin-up to 720 deg/s"));
    // Bad input: a clear error, the file untouched.
    let before = std::fs::read(&rec).unwrap();
    let out = ground()
        .arg("annotate")
        .arg(&rec)
        .args(["add", "--from", "30", "--to", "20", "--label", "backwards"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("must be after --from"));
    let out = ground()
        .arg("annotate")
        .arg(&rec)
        .args(["remove", "999"])
        .output()
        .unwrap();
    assert!(String::from_utf8_lossy(&out.stderr).contains("no window #999"));
    assert_eq!(std::fs::read(&rec).unwrap(), before);
}

/// `ground record` on a fresh loopback endpoint for `seconds`, into `out`; returns the child and
/// the endpoint to connect to (after the subscriber had time to declare itself).
fn start_recorder(
    out: &Path,
    seconds: u32,
    vehicle: Option<&str>,
) -> (std::process::Child, String) {
    let port = shared::net::free_loopback_port().unwrap();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let mut c = ground();
    c.args([
        "record",
        "--listen",
        &endpoint,
        "--duration-s",
        &seconds.to_string(),
    ]);
    if let Some(v) = vehicle {
        c.args(["--vehicle", v]);
    }
    let child = c
        .arg("--out")
        .arg(out)
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    std::thread::sleep(Duration::from_millis(800));
    (child, endpoint)
}

/// A long 2 kHz recording, made by `onboard run` and `ground record` over loopback TCP.
fn long_recording(dir: &Path) -> PathBuf {
    let mcap = dir.join("long.mcap");
    let (mut rec, endpoint) = start_recorder(&mcap, 16, Some("long"));
    onboard_run_json(&[
        "--source",
        "sim:high-dynamic:2",
        "--imu-rate-hz",
        "2000",
        "--state-decimation",
        "10",
        "--vehicle",
        "long",
        "--speed",
        "10",
        "--connect",
        &endpoint,
    ]);
    assert!(rec.wait().unwrap().success());
    mcap
}

/// `kill -9` during `annotate` (while it writes the temporary file) leaves the original byte
/// for byte as it was; a later annotate works and cleans up.
#[test]
fn a_killed_annotate_leaves_the_recording_intact() {
    let dir = tmp_dir("annotate-kill");
    let rec = long_recording(&dir);
    let original = std::fs::read(&rec).unwrap();
    let tmp_exists = || {
        std::fs::read_dir(&dir).unwrap().any(|e| {
            e.unwrap()
                .file_name()
                .to_string_lossy()
                .contains("annotate")
        })
    };
    let mut child = ground()
        .arg("annotate")
        .arg(&rec)
        .args(["add", "--from", "10", "--to", "20", "--label", "killed"])
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let t0 = Instant::now();
    while !tmp_exists() {
        assert!(
            t0.elapsed() < Duration::from_secs(60),
            "annotate never started its temporary file"
        );
        assert!(
            child.try_wait().unwrap().is_none(),
            "annotate ended before it could be killed"
        );
        std::thread::sleep(Duration::from_millis(2));
    }
    child.kill().unwrap();
    let _ = child.wait();
    assert_eq!(
        std::fs::read(&rec).unwrap(),
        original,
        "the original changed under a killed annotate"
    );
    let info = ground_json(&["info", "--json"], &rec);
    assert_eq!(info["closed_cleanly"], true);
    assert!(windows_of(&info, "long").iter().all(|w| w.2 != "killed"));
    // Again, to the end: it works, and the dead process's temporary file is gone.
    let mut c = ground();
    c.arg("annotate")
        .arg(&rec)
        .args(["add", "--from", "10", "--to", "20", "--label", "kept"]);
    run_ok(c);
    assert!(!tmp_exists(), "a temporary file was left behind");
    let info = ground_json(&["info", "--json"], &rec);
    assert!(windows_of(&info, "long").iter().any(|w| w.2 == "kept"));
}

/// `replay` publishes the run again (a live `ground record` gets every message back), and
/// `onboard run --source mcap:` re-estimates it: with the same settings it reproduces the
/// recorded states exactly; with another estimator it differs, and `report --compare` puts the
/// two side by side.
#[test]
fn replay_and_re_estimation_reproduce_the_run() {
    let rec = paper_recording();
    let dir = tmp_dir("replay");
    let replayed = dir.join("replayed.mcap");
    let (mut recorder, endpoint) = start_recorder(&replayed, 9, None);
    let mut c = ground();
    c.arg("replay").arg(rec).args([
        "--rate",
        "1",
        "--from",
        "30",
        "--to",
        "34",
        "--connect",
        &endpoint,
    ]);
    let out = run_ok(c);
    let summary: Value = serde_json::from_slice(&out.stdout).unwrap();
    assert!(recorder.wait().unwrap().success());
    let py = check_mcap(&replayed, false);
    let sent = summary["published"]["spinatt/demo/state"].as_u64().unwrap();
    eprintln!(
        "replayed 30–34 s: {sent} states, {} recorded",
        py["channels"]["spinatt/demo/state"]
    );
    assert!((399..=402).contains(&sent), "4 s of 100 Hz state: {sent}");
    assert_eq!(py["channels"]["spinatt/demo/state"].as_u64(), Some(sent));
    assert_eq!(
        py["channels"]["spinatt/demo/imu"],
        summary["published"]["spinatt/demo/imu"]
    );
    // --loop: the window again, pass after pass.
    let alone = format!(
        "tcp/127.0.0.1:{}",
        shared::net::free_loopback_port().unwrap()
    );
    let mut c = ground();
    c.arg("replay").arg(rec).args([
        "--rate", "20", "--from", "30", "--to", "32", "--loop", "--passes", "3", "--listen", &alone,
    ]);
    let looped: Value = serde_json::from_slice(&run_ok(c).stdout).unwrap();
    assert_eq!(looped["passes"], 3);
    let per_pass = looped["published"]["spinatt/demo/state"].as_u64().unwrap();
    assert!(
        (600..=603).contains(&per_pass),
        "3 × 2 s of 100 Hz state: {per_pass}"
    );
    // Timing: 4 s of run replayed at rate 1 takes about 4 s of receive time.
    let info = ground_json(&["info", "--json"], &replayed);
    let v = &info["vehicles"][0];
    assert!(
        (v["duration_s"].as_f64().unwrap() - 4.0).abs() < 0.05,
        "onboard span {v}"
    );
    // Re-estimation, same settings: the same states.
    let same = dir.join("same.mcap");
    let (mut recorder, endpoint) = start_recorder(&same, 8, None);
    let source = format!("mcap:{}", rec.display());
    onboard_run_json(&[
        "--source",
        &source,
        "--vehicle",
        "again",
        "--speed",
        "50",
        "--connect",
        &endpoint,
    ]);
    onboard_run_json(&[
        "--source",
        &source,
        "--vehicle",
        "ekf",
        "--estimator",
        "ekf",
        "--speed",
        "50",
        "--connect",
        &endpoint,
    ]);
    assert!(recorder.wait().unwrap().success());
    let original = shared::recording::load(rec).unwrap();
    let again = shared::recording::load(&same).unwrap();
    let (o, a) = (
        &original.vehicles["demo"].states,
        &again.vehicles["again"].states,
    );
    assert_eq!(o.len(), a.len());
    for (x, y) in o.iter().zip(a) {
        assert_eq!(x.msg.stamp_ns, y.msg.stamp_ns);
        assert_eq!(
            x.msg.q_ned_from_body, y.msg.q_ned_from_body,
            "re-estimation with the same settings differs at {}",
            x.msg.stamp_ns
        );
    }
    let e = &again.vehicles["ekf"].states;
    assert_eq!(e.len(), o.len());
    assert!(e.iter().all(|s| s.msg.estimator == "ekf"));
    assert!(
        o.iter()
            .zip(e)
            .any(|(x, y)| x.msg.q_ned_from_body != y.msg.q_ned_from_body)
    );
    let out_dir = dir.join("compare");
    let mut c = ground();
    c.arg("report")
        .arg(rec)
        .arg("--compare")
        .arg(&same)
        .args(["--compare-vehicle", "ekf", "--out"])
        .arg(&out_dir);
    let text = String::from_utf8_lossy(&run_ok(c).stdout).into_owned();
    assert!(text.contains("aukf-rbf") && text.contains("ekf"), "{text}");
    let report: Value =
        serde_json::from_str(&std::fs::read_to_string(out_dir.join("report.json")).unwrap())
            .unwrap();
    assert_eq!(report.as_array().unwrap().len(), 2);
    assert_eq!(report[1]["estimator"], "ekf");
}

/// The committed sample: what recordings/README.md says it is.
#[test]
fn the_committed_sample_recording_opens() {
    let sample = workspace().join("recordings/sample.mcap");
    let info = ground_json(&["info", "--json"], &sample);
    assert_eq!(info["closed_cleanly"], true);
    assert!(info["bytes"].as_u64().unwrap() < 3_000_000);
    let ws = windows_of(&info, "demo");
    assert!(
        ws.iter()
            .any(|w| w.1 == "gps-outage" && (w.3 - 12.0).abs() < 0.05 && (w.4 - 17.0).abs() < 0.05),
        "{ws:?}"
    );
    assert!(ws.iter().any(|w| w.1 == "user"), "{ws:?}");
    let dir = tmp_dir("sample");
    let rrd = dir.join("sample.rrd");
    let mut c = ground();
    c.arg("view").arg(&sample).arg("--rrd").arg(&rrd);
    run_ok(c);
    rerun_verify(&rrd);
    let mut c = ground();
    c.arg("report")
        .arg(&sample)
        .arg("--out")
        .arg(dir.join("report"));
    run_ok(c);
    assert!(dir.join("report/report.html").exists());
}

fn check_foxglove(rec: &Path, layout: &Path) -> Value {
    let out = std::process::Command::new(python())
        .arg(workspace().join("scripts/py/check_foxglove.py"))
        .arg(rec)
        .arg(workspace().join("shared/foxglove-schemas"))
        .arg("--layout")
        .arg(layout)
        .output()
        .expect("run check_foxglove.py");
    assert!(
        out.status.success(),
        "check_foxglove.py: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("check_foxglove.py prints JSON")
}

/// The recording's Foxglove channels, read back with the Python `mcap` reader: every message
/// valid against Foxglove's official JSON Schemas (@foxglove/schemas 1.6.4) and the embedded
/// schemas those; the body transform the state's attitude and the error the state minus the
/// reference (recomputed in Python), one log line per event and window; every path, topic and
/// frame of `docs/foxglove-layout.json` present. An edit by `annotate` keeps all of it.
#[test]
fn foxglove_channels_follow_the_official_schemas_and_the_layout_resolves() {
    let layout = workspace().join("docs/foxglove-layout.json");
    let rec = copy_of(paper_recording(), "foxglove");
    let check = |rec: &Path| {
        let v = check_foxglove(rec, &layout);
        let ours = check_mcap(rec, false);
        for (suffix, schema) in [
            ("tf", "foxglove.FrameTransform"),
            ("log", "foxglove.Log"),
            ("consistency", "spinatt.Consistency"),
        ] {
            let c = &v["channels"][format!("spinatt/demo/foxglove/{suffix}")];
            assert_eq!(c["schema"], schema, "{v}");
            assert_eq!(c["invalid"], 0, "{suffix}: {}", c["first_error"]);
            assert_eq!(c["official_schema"], true, "{suffix}");
            assert!(c["messages"].as_u64().unwrap() > 0, "{suffix}");
        }
        let states = ours["channels"]["spinatt/demo/state"].as_u64().unwrap();
        let refs = ours["channels"]["spinatt/demo/reference"].as_u64().unwrap();
        assert!(states > 9000, "{states}");
        let ch = &v["channels"];
        assert_eq!(
            ch["spinatt/demo/foxglove/tf"]["messages"].as_u64().unwrap(),
            states + refs + 1
        );
        assert_eq!(v["body_transforms"].as_u64().unwrap(), states);
        assert_eq!(v["body_mismatches"], 0);
        assert_eq!(v["consistency"]["messages"].as_u64().unwrap(), states);
        assert_eq!(v["consistency"]["with_error"].as_u64().unwrap(), refs);
        assert_eq!(v["consistency"]["mismatches"], 0, "{}", v["consistency"]);
        let logs = ch["spinatt/demo/foxglove/log"]["messages"]
            .as_u64()
            .unwrap();
        let events = ours["events"].as_array().unwrap().len();
        let windows = ours["annotations"].as_array().unwrap().len();
        assert_eq!(logs as usize, events + windows);
        assert_eq!(
            v["frames"],
            serde_json::json!([
                ["enu", "ned"],
                ["ned", "demo/body"],
                ["ned", "demo/reference"]
            ])
        );
        // The outage's warning and the info lines.
        assert_eq!(v["log_levels"], serde_json::json!([2, 3]));
        assert!(v["layout"]["names"].as_u64().unwrap() >= 25);
        assert_eq!(v["layout"]["unresolved"], serde_json::json!([]));
        (logs, windows)
    };
    let (logs, windows) = check(&rec);
    let mut c = ground();
    c.arg("annotate")
        .arg(&rec)
        .args(["add", "--from", "30", "--to", "31", "--label", "wobble"]);
    run_ok(c);
    assert_eq!(check(&rec), (logs + 1, windows + 1));
    // The check can fail: a layout naming a field and a frame the recording lacks.
    let text = std::fs::read_to_string(&layout)
        .unwrap()
        .replace("error_deg.roll", "error_deg.rol")
        .replace("\"demo/body\"", "\"demo/bdy\"");
    let broken = tmp_dir("foxglove-layout").join("layout.json");
    std::fs::write(&broken, text).unwrap();
    let v = check_foxglove(&rec, &broken);
    let unresolved: Vec<&str> = v["layout"]["unresolved"]
        .as_array()
        .unwrap()
        .iter()
        .map(|u| u.as_str().unwrap())
        .collect();
    assert_eq!(
        unresolved,
        [
            "3D!body: frame demo/bdy",
            "Plot!error: spinatt/demo/foxglove/consistency.error_deg.rol"
        ],
        "{unresolved:?}"
    );
}
