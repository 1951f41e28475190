//! Link drops with real parts: a `ground router` killed and restarted between an onboard and a
//! recorder (zenoh clients over loopback TCP). A drop the publishers' caches cover is recovered
//! whole by the recorder; a longer one is filled from the onboard black box by `ground merge`.
//! Read back with the independent Python `mcap` reader.
#![allow(clippy::unwrap_used, clippy::expect_used)] // tests: a failed expectation is the failure

mod common;

use common::*;
use serde_json::Value;
use std::path::Path;
use std::process::Stdio;
use std::time::{Duration, Instant};

const ONBOARD_TOPICS: [&str; 6] = ["state", "imu", "gps", "reference", "event", "config"];

/// Every message the onboard published is in `v` (check_mcap's view), each channel in order.
fn assert_complete(v: &Value, published: &Value, what: &str) {
    for topic in ONBOARD_TOPICS {
        assert_eq!(
            v["channels"][format!("spinatt/car1/{topic}")],
            published["published"][topic],
            "{what}, {topic}: {}",
            v["channels"]
        );
    }
    assert!(
        v["gaps"].as_object().unwrap().is_empty(),
        "{what}: gaps {}",
        v["gaps"]
    );
}

/// `ground merge INPUTS… --out OUT --json`: its summary.
fn merge<P: AsRef<std::ffi::OsStr>>(inputs: &[P], out: &Path) -> Value {
    let mut c = ground();
    c.arg("merge")
        .args(inputs)
        .arg("--out")
        .arg(out)
        .arg("--json");
    serde_json::from_slice(&run_ok(c).stdout).unwrap()
}

struct Run {
    published: Value,
    recorded: Value,
    mcap: std::path::PathBuf,
}

/// A run of `seconds` at `imu_hz` (state at a tenth of it) with the router down from `down_at`
/// for `down_for` seconds (wall time).
fn run_with_outage(
    name: &str,
    imu_hz: &str,
    seconds: &str,
    down_at: f64,
    down_for: f64,
    black_box: &Path,
    extra: &[&str],
) -> Run {
    let Recording {
        port,
        endpoint,
        mcap,
        router: r,
        recorder: rec,
        ..
    } = start_recording(name);
    let t0 = Instant::now();
    let run = onboard()
        .args([
            "run",
            "--source",
            "sim:high-dynamic:4",
            "--imu-rate-hz",
            imu_hz,
            "--state-decimation",
            "10",
            "--vehicle",
            "car1",
        ])
        .args([
            "--max-seconds",
            seconds,
            "--mode",
            "client",
            "--connect",
            &endpoint,
            "--json",
            "--log",
        ])
        .arg(black_box)
        .args(extra)
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    std::thread::sleep(Duration::from_secs_f64(down_at));
    let mut r = r;
    r.kill().unwrap();
    r.wait().unwrap();
    std::thread::sleep(Duration::from_secs_f64(down_for));
    let r2 = spawn_router(port);
    let out = run.wait_with_output().unwrap();
    assert!(out.status.success());
    eprintln!("{name}: onboard ran {:.1} s", t0.elapsed().as_secs_f64());
    let published: Value = serde_json::from_slice(&out.stdout).unwrap();
    std::thread::sleep(Duration::from_millis(1000));
    let rec_out = stop_term(rec);
    assert!(rec_out.status.success());
    let recorded: Value = serde_json::from_slice(&rec_out.stdout).unwrap();
    let _ = stop_term(r2);
    Run {
        published,
        recorded,
        mcap,
    }
}

fn link_windows(v: &Value) -> Vec<String> {
    v["annotations"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|a| a["kind"] == "link-loss")
        .map(|a| a["label"].as_str().unwrap().to_string())
        .collect()
}

#[test]
fn a_router_down_for_10_s_loses_nothing_at_2_khz() {
    let dir = tmp_dir("link-10s");
    let bb = dir.join("bb.mcap");
    let r = run_with_outage("link-10s-run", "2000", "30", 6.0, 10.0, &bb, &[]);
    let v = check_mcap(&r.mcap, false);
    eprintln!("published {}\nrecorded {}", r.published, r.recorded);
    // The onboard knew nobody listened for about 10 s of 2200 messages/s.
    let unmatched = r.published["unmatched"]["imu"].as_u64().unwrap();
    assert!(
        unmatched > 18_000,
        "imu put with no subscriber: {unmatched}"
    );
    let missing: u64 = ONBOARD_TOPICS
        .iter()
        .map(|t| {
            let k = format!("spinatt/car1/{t}");
            r.published["published"][*t].as_u64().unwrap() - v["channels"][&k].as_u64().unwrap_or(0)
        })
        .sum();
    if missing > 0 {
        // zenoh's recovery (its queries of the caches, and the recorder's own again) lost
        // part of the outage (1 run in 29 here with the re-ask, 2 in 6 without) although the
        // caches held it: what is missing is annotated as lost, exactly, and the black box fills it.
        eprintln!("the recovery lost {missing} messages: checking the annotations and the merge");
        assert_eq!(r.recorded["sequence_gaps"], missing, "{}", r.recorded);
        let lost: u64 = link_windows(&v)
            .iter()
            .filter(|w| !w.starts_with("link down"))
            .map(|w| w.split(' ').next().unwrap().parse::<u64>().unwrap())
            .sum();
        assert_eq!(lost, missing, "{:?}", link_windows(&v));
        let merged = dir.join("merged.mcap");
        merge(&[r.mcap.as_path(), bb.as_path()], &merged);
        assert_complete(&check_mcap(&merged, false), &r.published, "merged");
        return;
    }
    assert_complete(&v, &r.published, "recorded");
    // One window: the link's down time, what was recovered, nothing lost.
    let windows = link_windows(&v);
    assert_eq!(windows.len(), 1, "{windows:?}");
    let w = &windows[0];
    let down: f64 = w
        .strip_prefix("link down ")
        .and_then(|s| s.split(' ').next())
        .and_then(|s| s.parse().ok())
        .unwrap_or_else(|| panic!("{w}"));
    assert!((9.5..16.0).contains(&down), "{w}");
    assert!(w.ends_with(", 0 lost"), "{w}");
    let recovered = r.recorded["recovered"].as_u64().unwrap();
    assert!(
        recovered as f64 > 0.9 * unmatched as f64,
        "recovered {recovered} of {unmatched} unmatched"
    );
    assert_eq!(r.recorded["unrecovered"], 0);
}

#[test]
fn a_60_s_cable_pull_ends_in_a_complete_merged_recording() {
    let dir = tmp_dir("link-60s");
    let bb = dir.join("bb.mcap");
    // 500 Hz IMU; the black box rotates every 1 MB.
    let r = run_with_outage(
        "link-60s-run",
        "500",
        "75",
        5.0,
        60.0,
        &bb,
        &["--log-max-mb", "1"],
    );
    let v = check_mcap(&r.mcap, false);
    let imu_recorded = v["channels"]["spinatt/car1/imu"].as_u64().unwrap();
    let imu_published = r.published["published"]["imu"].as_u64().unwrap();
    assert!(
        r.published["black_box"].as_array().unwrap().len() > 1,
        "rotated: {}",
        r.published["black_box"]
    );
    // The caches hold 15 s: the recorder alone cannot have it all.
    assert!(
        imu_recorded < imu_published - 10_000,
        "{imu_recorded} of {imu_published}"
    );
    let parts: Vec<String> = r.published["black_box"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| p.as_str().unwrap().to_string())
        .collect();
    assert_eq!(parts[0], bb.display().to_string());
    let merged = dir.join("merged.mcap");
    let inputs: Vec<&str> = std::iter::once(r.mcap.to_str().unwrap())
        .chain(parts.iter().map(String::as_str))
        .collect();
    let m = merge(&inputs, &merged);
    eprintln!("merge {m}");
    let v = check_mcap(&merged, false);
    assert_complete(&v, &r.published, "merged");
    assert!(m["windows_backfilled"].as_u64().unwrap() >= 1, "{m}");
    let windows: Vec<Value> = v["annotations"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|a| a["kind"] == "link-loss")
        .cloned()
        .collect();
    assert!(
        windows
            .iter()
            .any(|a| a["note"].as_str().unwrap().contains("backfilled")),
        "{windows:?}"
    );
    assert!(
        v["metadata"]["merge"]["backfilled"]
            .as_str()
            .unwrap()
            .parse::<u64>()
            .unwrap()
            > 10_000
    );
    // Merging again, with the black box given twice, adds nothing twice.
    let again = dir.join("again.mcap");
    let inputs: Vec<&str> = std::iter::once(merged.to_str().unwrap())
        .chain(parts.iter().map(String::as_str))
        .chain(parts.iter().map(String::as_str))
        .collect();
    let m2 = merge(&inputs, &again);
    assert_eq!(m2["backfilled"], serde_json::json!({}), "{m2}");
    assert_eq!(check_mcap(&again, false)["channels"], v["channels"]);
}

/// A TCP proxy that can stop passing bytes (both ways, connections kept open): a cable pulled
/// with no reset, as a radio link that fades.
struct Cut {
    port: u16,
    paused: std::sync::Arc<std::sync::atomic::AtomicBool>,
}

fn pipe(
    mut from: std::net::TcpStream,
    mut to: std::net::TcpStream,
    paused: std::sync::Arc<std::sync::atomic::AtomicBool>,
) {
    use std::io::{Read, Write};
    use std::sync::atomic::Ordering;
    let mut buf = vec![0u8; 1 << 16];
    loop {
        while paused.load(Ordering::Relaxed) {
            std::thread::sleep(Duration::from_millis(5));
        }
        match from.read(&mut buf) {
            Ok(0) | Err(_) => break,
            Ok(n) => {
                while paused.load(Ordering::Relaxed) {
                    std::thread::sleep(Duration::from_millis(5));
                }
                if to.write_all(&buf[..n]).is_err() {
                    break;
                }
            }
        }
    }
    let _ = to.shutdown(std::net::Shutdown::Both);
    let _ = from.shutdown(std::net::Shutdown::Both);
}

impl Cut {
    fn to(target_port: u16) -> Self {
        let listener = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
        let port = listener.local_addr().unwrap().port();
        let paused = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
        let p = paused.clone();
        std::thread::spawn(move || {
            for client in listener.incoming().flatten() {
                let Ok(server) = std::net::TcpStream::connect(("127.0.0.1", target_port)) else {
                    continue;
                };
                let (c2, s2) = (client.try_clone().unwrap(), server.try_clone().unwrap());
                let (pa, pb) = (p.clone(), p.clone());
                std::thread::spawn(move || pipe(client, server, pa));
                std::thread::spawn(move || pipe(s2, c2, pb));
            }
        });
        Self { port, paused }
    }
    fn set(&self, cut: bool) {
        self.paused.store(cut, std::sync::atomic::Ordering::Relaxed);
    }
}

#[test]
/// 14 s: past zenoh's 10 s lease, so the transport really dies and is reopened (a cut that
/// ends as the lease runs out can leave the client's session dead: README, "Where this does not
/// help").
fn a_link_cut_of_14_s_with_no_reset_loses_nothing_after_merge() {
    let Recording {
        dir,
        port,
        mcap,
        router: r,
        recorder: rec,
        ..
    } = start_recording("link-cut");
    let cut = Cut::to(port);
    let run = onboard()
        .args([
            "run",
            "--source",
            "sim:high-dynamic:5",
            "--imu-rate-hz",
            "2000",
            "--state-decimation",
            "10",
            "--vehicle",
            "car1",
        ])
        .args([
            "--max-seconds",
            "35",
            "--mode",
            "client",
            "--connect",
            &format!("tcp/127.0.0.1:{}", cut.port),
            "--json",
            "--log",
        ])
        .arg(dir.join("bb.mcap"))
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    std::thread::sleep(Duration::from_secs(6));
    cut.set(true);
    std::thread::sleep(Duration::from_secs(14));
    cut.set(false);
    let out = run.wait_with_output().unwrap();
    assert!(out.status.success());
    let published: Value = serde_json::from_slice(&out.stdout).unwrap();
    std::thread::sleep(Duration::from_millis(1000));
    let recorded: Value = serde_json::from_slice(&stop_term(rec).stdout).unwrap();
    let _ = stop_term(r);
    eprintln!("published {published}\nrecorded {recorded}");
    // What the recorder got: everything, but zenoh was once seen to hand over one payload
    // garbled when its link closed in the cut (then refused into the rejected channel, with a
    // gap window, never into the typed channels).
    let v = check_mcap(&mcap, false);
    for topic in ONBOARD_TOPICS {
        let got = v["channels"][format!("spinatt/car1/{topic}")]
            .as_u64()
            .unwrap_or(0);
        let sent = published["published"][topic].as_u64().unwrap();
        assert!(
            got + 2 >= sent && got <= sent,
            "{topic}: {got} of {sent}: {}",
            v["channels"]
        );
    }
    assert!(v["gaps"].as_object().unwrap().len() <= 1, "{}", v["gaps"]);
    assert_eq!(published["dropped"], 0, "{published}");
    let windows = link_windows(&v);
    eprintln!("windows: {windows:?}");
    assert!(
        windows.iter().any(|w| w.starts_with("link down ")),
        "{windows:?}"
    );
    // With the black box: all of it, each once.
    let merged = dir.join("merged.mcap");
    merge(&[mcap.clone(), dir.join("bb.mcap")], &merged);
    assert_complete(&check_mcap(&merged, false), &published, "merged");
}
