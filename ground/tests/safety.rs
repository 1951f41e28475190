//! No path that loses a recording, and bad input refused, counted and shown: recordings are
//! never overwritten, a file being recorded is not rewritten, a damaged file is repaired only
//! when asked (keeping every readable chunk, the original, and the evidence); payloads that are
//! not what their key says go to the `rejected` channel; two onboards with one vehicle id, and
//! a restarted onboard, are recorded apart.
#![allow(clippy::unwrap_used, clippy::expect_used)] // tests: a failed expectation is the failure

mod common;

use common::*;
use serde_json::Value;
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::Duration;

/// A recording with many chunks (one a second: 12 s of a run at 5× real time), made once.
fn recorded() -> &'static Path {
    static REC: std::sync::OnceLock<PathBuf> = std::sync::OnceLock::new();
    REC.get_or_init(|| {
        let dir = tmp_dir("safety-fixture");
        let mcap = dir.join("fixture.mcap");
        let endpoint = format!("tcp/127.0.0.1:{}", free_port());
        let rec = ground()
            .args(["record", "--vehicle", "c1", "--listen", &endpoint, "--out"])
            .arg(&mcap)
            .stderr(Stdio::null())
            .spawn()
            .unwrap();
        std::thread::sleep(Duration::from_millis(800));
        onboard_run_json(&[
            "--source",
            "sim:high-dynamic:6",
            "--vehicle",
            "c1",
            "--speed",
            "5",
            "--max-seconds",
            "60",
            "--connect",
            &endpoint,
        ]);
        std::thread::sleep(Duration::from_millis(500));
        let _ = Command::new("kill")
            .args(["-TERM", &rec.id().to_string()])
            .status();
        let mut rec = rec;
        assert!(rec.wait().unwrap().success());
        mcap
    })
}

fn sample_copy(name: &str) -> PathBuf {
    let dir = tmp_dir(name);
    let dst = dir.join(format!("{name}.mcap"));
    std::fs::copy(recorded(), &dst).unwrap();
    dst
}

/// Byte offsets and lengths of the top-level chunk records.
fn chunks(bytes: &[u8]) -> Vec<(usize, usize)> {
    let mut out = Vec::new();
    let mut pos = 8;
    while pos + 9 <= bytes.len() {
        let op = bytes[pos];
        let len = u64::from_le_bytes(bytes[pos + 1..pos + 9].try_into().unwrap()) as usize;
        if op == 0x06 {
            out.push((pos, len));
        }
        if op == 0x02 {
            break;
        }
        pos += 9 + len;
    }
    out
}

fn info(path: &Path) -> Value {
    ground_json(&["info", "--json"], path)
}

fn annotate(path: &Path, extra: &[&str]) -> std::process::Output {
    ground()
        .arg("annotate")
        .arg(path)
        .args(extra)
        .output()
        .expect("annotate")
}

#[test]
fn a_recording_is_never_overwritten_and_a_live_one_is_not_rewritten() {
    let dir = tmp_dir("safety-live");
    let mcap = dir.join("live.mcap");
    std::fs::write(&mcap, b"precious").unwrap();
    let port = free_port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let refused = ground()
        .args([
            "record",
            "--listen",
            &endpoint,
            "--duration-s",
            "1",
            "--out",
        ])
        .arg(&mcap)
        .output()
        .unwrap();
    assert!(!refused.status.success());
    assert!(
        String::from_utf8_lossy(&refused.stderr).contains("exists; give --force"),
        "{}",
        String::from_utf8_lossy(&refused.stderr)
    );
    assert_eq!(std::fs::read(&mcap).unwrap(), b"precious");
    // --force records; while it records, annotate refuses the file.
    let mut rec = ground()
        .args([
            "record",
            "--vehicle",
            "s1",
            "--listen",
            &endpoint,
            "--force",
            "--json",
            "--out",
        ])
        .arg(&mcap)
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    std::thread::sleep(Duration::from_millis(800));
    let run = onboard()
        .args([
            "run",
            "--source",
            "sim:high-dynamic:2",
            "--vehicle",
            "s1",
            "--speed",
            "5",
            "--max-seconds",
            "12",
            "--connect",
            &endpoint,
            "--json",
        ])
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    std::thread::sleep(Duration::from_millis(1200));
    let a = annotate(
        &mcap,
        &["add", "--from", "0.5", "--to", "1", "--label", "x"],
    );
    assert!(!a.status.success());
    let said = String::from_utf8_lossy(&a.stderr);
    assert!(said.contains("is being recorded"), "{said}");
    let out = run.wait_with_output().unwrap();
    let published: Value = serde_json::from_slice(&out.stdout).unwrap();
    std::thread::sleep(Duration::from_millis(500));
    let _ = Command::new("kill")
        .args(["-TERM", &rec.id().to_string()])
        .status();
    assert!(rec.wait().unwrap().success());
    let v = check_mcap(&mcap, false);
    assert_eq!(
        v["channels"]["spinatt/s1/state"], published["published"]["state"],
        "nothing the recorder wrote was lost to the refused annotate: {v}"
    );
    // Now it is closed: annotate works.
    let a = annotate(
        &mcap,
        &["add", "--from", "0.5", "--to", "1", "--label", "x"],
    );
    assert!(a.status.success(), "{}", String::from_utf8_lossy(&a.stderr));
}

#[test]
fn a_corrupt_chunk_is_repaired_only_when_asked_keeping_every_readable_chunk() {
    let path = sample_copy("safety-corrupt");
    let clean = info(&path);
    let total = clean["messages"].as_u64().unwrap();
    let mut bytes = std::fs::read(&path).unwrap();
    let cs = chunks(&bytes);
    assert!(cs.len() >= 6, "{} chunks", cs.len());
    // Damage the compressed data of a chunk in the middle.
    let (at, len) = cs[cs.len() / 2];
    for b in &mut bytes[at + 9 + len / 2..at + 9 + len / 2 + 16] {
        *b ^= 0xA5;
    }
    std::fs::write(&path, &bytes).unwrap();
    let damaged = info(&path);
    assert_eq!(damaged["closed_cleanly"], false, "{damaged}");
    let damage = damaged["damage"].as_str().unwrap().to_string();
    assert!(
        damage.contains(&format!("chunk at byte {at} is unreadable")),
        "{damage}"
    );
    let read = damaged["messages"].as_u64().unwrap();
    // The chunks after the damaged one are read too.
    assert!(read < total && read > total * 3 / 4, "{read} of {total}");
    let lost: u64 = damage
        .split(" messages lost")
        .next()
        .and_then(|s| s.rsplit('(').next())
        .and_then(|n| n.trim().parse().ok())
        .unwrap_or_else(|| panic!("how many were lost: {damage}"));
    assert_eq!(read + lost, total, "{damage}");
    // annotate refuses it, leaving it byte for byte as it was.
    let a = annotate(&path, &["add", "--from", "1", "--to", "2", "--label", "x"]);
    assert!(!a.status.success());
    assert!(
        String::from_utf8_lossy(&a.stderr).contains("is damaged"),
        "{}",
        String::from_utf8_lossy(&a.stderr)
    );
    assert_eq!(std::fs::read(&path).unwrap(), bytes);
    // --repair keeps every readable message, the original, and the evidence.
    let a = annotate(
        &path,
        &[
            "--repair", "add", "--from", "1", "--to", "2", "--label", "x",
        ],
    );
    assert!(a.status.success(), "{}", String::from_utf8_lossy(&a.stderr));
    let bak = PathBuf::from(format!("{}.bak", path.display()));
    assert_eq!(std::fs::read(&bak).unwrap(), bytes, "the original is kept");
    let repaired = info(&path);
    assert_eq!(repaired["closed_cleanly"], true, "{repaired}");
    // Our messages: every readable one and the new window. The Foxglove messages are derived
    // again from them (a derived message lost with the damaged chunk whose source survived in
    // the chunk before comes back; one whose source was lost goes).
    let ours = |i: &serde_json::Value| -> u64 {
        i["channels"]
            .as_array()
            .unwrap()
            .iter()
            .filter(|c| !c["key"].as_str().unwrap().contains("/foxglove/"))
            .map(|c| c["messages"].as_u64().unwrap())
            .sum()
    };
    let on = |i: &serde_json::Value, key: &str| -> u64 {
        i["channels"]
            .as_array()
            .unwrap()
            .iter()
            .find(|c| c["key"] == key)
            .map_or(0, |c| c["messages"].as_u64().unwrap())
    };
    assert_eq!(
        ours(&repaired),
        ours(&damaged) + 1,
        "every readable message and the new window"
    );
    assert_eq!(
        on(&repaired, "spinatt/c1/foxglove/tf"),
        on(&repaired, "spinatt/c1/state") + on(&repaired, "spinatt/c1/reference") + 1
    );
    let v = check_mcap(&path, false);
    assert!(
        v["metadata"]["repair"]["damage"]
            .as_str()
            .unwrap()
            .contains("unreadable"),
        "{v}"
    );
    let text = ground().arg("info").arg(&path).output().unwrap();
    assert!(String::from_utf8_lossy(&text.stdout).contains("REPAIRED"));
    // onboard's replay of it says so too, and why it cannot re-estimate it.
    let e = onboard()
        .args([
            "eval",
            &format!("mcap:{}", path.display()),
            "--estimator",
            "gyro",
        ])
        .output()
        .unwrap();
    let said = String::from_utf8_lossy(&e.stderr);
    assert!(
        said.contains("was repaired from a damaged recording"),
        "{said}"
    );
    assert!(
        !e.status.success() && said.contains("imu sequence numbers missing"),
        "{said}"
    );
}

#[test]
fn a_cut_off_recording_keeps_its_evidence_through_a_repair() {
    let path = sample_copy("safety-cut");
    let bytes = std::fs::read(&path).unwrap();
    let cs = chunks(&bytes);
    let (at, len) = cs[cs.len() - 3];
    std::fs::write(&path, &bytes[..at + 9 + len / 3]).unwrap();
    let i = info(&path);
    assert_eq!(i["closed_cleanly"], false);
    assert!(i["damage"].as_str().unwrap().contains("cut off"), "{i}");
    let a = annotate(&path, &["auto"]);
    assert!(
        !a.status.success(),
        "a truncated file is not rewritten silently"
    );
    let a = annotate(&path, &["--repair", "auto"]);
    assert!(a.status.success(), "{}", String::from_utf8_lossy(&a.stderr));
    let r = info(&path);
    assert_eq!(r["closed_cleanly"], true);
    let v = check_mcap(&path, false);
    assert!(
        v["metadata"]["repair"]["damage"]
            .as_str()
            .unwrap()
            .contains("cut off"),
        "{v}"
    );
}

/// `onboard run` in the background, its run id read from its first line.
fn onboard_bg(args: &[&str]) -> (Child, String) {
    let mut c = onboard()
        .arg("run")
        .args(args)
        .arg("--json")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut line = String::new();
    BufReader::new(c.stderr.as_mut().unwrap())
        .read_line(&mut line)
        .unwrap();
    let run = line
        .split("(run ")
        .nth(1)
        .and_then(|r| r.split(')').next())
        .unwrap_or_else(|| panic!("no run id in {line:?}"))
        .to_string();
    (c, run)
}

fn inject(endpoint: &str, puts: &[(&str, String)]) -> Value {
    let mut c = Command::new(python());
    c.arg(workspace().join("scripts/py/zenoh_inject.py")).args([
        "--connect",
        endpoint,
        "--mode",
        "peer",
    ]);
    for (k, p) in puts {
        c.arg("--put").arg(k).arg(p);
    }
    serde_json::from_slice(&run_ok(c).stdout).unwrap()
}

#[test]
fn forged_and_foreign_payloads_are_rejected_and_runs_are_kept_apart() {
    let dir = tmp_dir("safety-forged");
    let port = free_port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let mcap = dir.join("forged.mcap");
    let rec = ground()
        .args(["record", "--listen", &endpoint, "--json", "--out"])
        .arg(&mcap)
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    std::thread::sleep(Duration::from_millis(800));
    let common = [
        "--vehicle",
        "f1",
        "--speed",
        "4",
        "--max-seconds",
        "16",
        "--connect",
        &endpoint,
    ];
    let (a, run_a) = onboard_bg(&[&["--source", "sim:high-dynamic:3"], &common[..]].concat());
    std::thread::sleep(Duration::from_millis(1500));
    // A second onboard with the same vehicle id while the first runs.
    let (b, _) = onboard_bg(&[&["--source", "sim:high-dynamic:4"], &common[..]].concat());
    std::thread::sleep(Duration::from_millis(500));
    let run = u64::from_str_radix(&run_a, 16).unwrap();
    let state = |seq: u64, stamp: u64, q: &str| {
        format!(
            r#"{{"stamp_ns":{stamp},"seq":{seq},"run_id":{run},"acquired_unix_ns":0,"estimator":"x","q_ned_from_body":{q},"roll_deg":0,"pitch_deg":0,"yaw_deg":0,"gyro_bias_deg_s":[0,0,0],"p_diag":[0,0,0,0,0,0],"mode":"low","mu":1,"measurement":"none","residual":[0,0,0],"residual_var":[0,0,0],"nis":0,"gps":"none","rbf":{{"trained":false,"useful":false,"centres":0,"training_mse":0,"validation_mse":0,"window_len":0,"last_training_stamp_ns":0}},"dropped":0,"rejected":0}}"#
        )
    };
    let sent = inject(
        &endpoint,
        &[
            ("spinatt/f1/state", "not json at all".into()),
            ("spinatt/f1/state", r#"{"stamp_ns":1}"#.into()),
            ("spinatt/f1/state", state(5, 1_000_000, "[0,0,0,0]")),
            ("spinatt/f1/state", state(u64::MAX, 2_000_000, "[1,0,0,0]")),
            ("spinatt/f1/state", state(7, u64::MAX, "[1,0,0,0]")),
            (
                "spinatt/f1/gps",
                format!(
                    r#"{{"stamp_ns":18446744073709551615,"seq":3,"run_id":{run},"valid":false,"lat_deg":null,"lon_deg":null,"alt_m":null,"vel_ned_m_s":null}}"#
                ),
            ),
            ("spinatt/f1/rejected", "{}".into()),
            (
                "spinatt/f1/event",
                format!(
                    r#"{{"stamp_ns":3,"seq":2,"run_id":{run},"kind":"no-such-kind","severity":"info","text":"x"}}"#
                ),
            ),
        ],
    );
    assert_eq!(sent["puts"], 8, "{sent}");
    let out_a = a.wait_with_output().unwrap();
    let out_b = b.wait_with_output().unwrap();
    let pa: Value = serde_json::from_slice(&out_a.stdout).unwrap();
    let pb: Value = serde_json::from_slice(&out_b.stdout).unwrap();
    std::thread::sleep(Duration::from_millis(500));
    let _ = Command::new("kill")
        .args(["-TERM", &rec.id().to_string()])
        .status();
    let out = rec.wait_with_output().unwrap();
    assert!(out.status.success());
    let summary: Value = serde_json::from_slice(&out.stdout).unwrap();
    let v = check_mcap(&mcap, false);
    eprintln!("recorder summary {summary}");
    // Both runs are whole, each on its own channels, in order, without gaps.
    assert_eq!(
        v["channels"]["spinatt/f1/state"], pa["published"]["state"],
        "{v}"
    );
    assert_eq!(
        v["channels"]["spinatt/f1~2/state"], pb["published"]["state"],
        "{v}"
    );
    assert!(v["gaps"].as_object().unwrap().is_empty(), "{v}");
    assert_eq!(summary["rejected"], 8, "{summary}");
    assert_eq!(v["channels"]["spinatt/f1/rejected"], 8, "{v}");
    // No window came of any of it.
    let windows = v["annotations"].as_array().unwrap();
    assert!(
        windows.iter().all(|w| w["kind"] != "link-loss"),
        "{windows:?}"
    );
    let l = shared::recording::load(&mcap).unwrap();
    let reasons: Vec<String> = l.vehicles["f1"]
        .rejected
        .iter()
        .map(|r| r.msg.reason.clone())
        .collect();
    for want in [
        "does not decode",
        "missing field",
        "not a unit quaternion",
        "seq jumps",
        "stamp_ns",
        "only the ground station writes rejected",
        "unknown variant",
    ] {
        assert!(
            reasons.iter().any(|r| r.contains(want)),
            "{want}: {reasons:?}"
        );
    }
    let second = l.vehicles["f1"].recorder.iter().any(|e| {
        e.msg
            .text
            .contains("a second publisher of vehicle id \"f1\"")
    });
    assert!(second, "{:?}", l.vehicles["f1"].recorder);
    // The forged states are not in the state channel: it holds the onboard's only.
    assert!(
        l.vehicles["f1"]
            .states
            .iter()
            .all(|s| s.msg.estimator == "aukf-rbf")
    );
}

#[test]
fn a_restarted_onboard_is_a_new_run() {
    let dir = tmp_dir("safety-restart");
    let port = free_port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let mcap = dir.join("restart.mcap");
    let mut rec = ground()
        .args(["record", "--vehicle", "r2", "--listen", &endpoint, "--out"])
        .arg(&mcap)
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    std::thread::sleep(Duration::from_millis(800));
    for seed in ["1", "2"] {
        onboard_run_json(&[
            "--source",
            &format!("sim:high-dynamic:{seed}"),
            "--vehicle",
            "r2",
            "--speed",
            "20",
            "--max-seconds",
            "10",
            "--connect",
            &endpoint,
        ]);
    }
    std::thread::sleep(Duration::from_millis(500));
    let _ = Command::new("kill")
        .args(["-TERM", &rec.id().to_string()])
        .status();
    assert!(rec.wait().unwrap().success());
    let v = check_mcap(&mcap, false);
    assert_eq!(v["channels"]["spinatt/r2/state"], 1001, "{v}");
    assert_eq!(v["channels"]["spinatt/r2~2/state"], 1001, "{v}");
    assert!(
        v["gaps"].as_object().unwrap().is_empty(),
        "seq 0 of the new run is no gap: {v}"
    );
    let l = shared::recording::load(&mcap).unwrap();
    assert!(
        l.vehicles["r2~2"]
            .recorder
            .iter()
            .any(|e| e.msg.text.contains("started a new run"))
    );
    let i = ground_json(&["info", "--json"], &mcap);
    let ids: Vec<&str> = i["vehicles"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v["id"].as_str().unwrap())
        .collect();
    assert_eq!(ids, ["r2", "r2~2"]);
}
