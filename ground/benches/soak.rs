//! `cargo bench -p ground --bench soak [-- MINUTES]` (30 by default; not in the test suite): a
//! long run of 2 kHz IMU + 200 Hz state from an `onboard run` with its black box, through a
//! `ground router` that is killed and restarted 3 times, into a `ground record` that is
//! restarted twice (each time a new file). At the end the recordings and the black box are
//! merged and checked against what the onboard published: nothing lost, nothing twice. Prints
//! each recorder's resident memory (one minute in, and at its end), its latency percentiles,
//! and the link windows.
#![allow(clippy::unwrap_used, clippy::expect_used)] // a bench: a failed expectation is the failure

use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

fn exe(name: &str) -> PathBuf {
    Path::new(env!("CARGO_BIN_EXE_ground")).with_file_name(name)
}

fn rss_kb(pid: u32) -> u64 {
    std::fs::read_to_string(format!("/proc/{pid}/status"))
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("VmRSS:"))
                .and_then(|l| l.split_whitespace().nth(1))
                .and_then(|v| v.parse().ok())
        })
        .unwrap_or(0)
}

fn router(port: u16) -> Child {
    Command::new(exe("ground"))
        .args([
            "router",
            "--listen",
            &format!("tcp/127.0.0.1:{port}"),
            "--duration-s",
            "100000",
        ])
        .stderr(Stdio::null())
        .spawn()
        .unwrap()
}

struct Segment {
    child: Child,
    started: Instant,
    rss_1min_kb: u64,
    rss_end_kb: u64,
    path: PathBuf,
}

fn recorder(endpoint: &str, path: &Path) -> Segment {
    let child = Command::new(exe("ground"))
        .args([
            "record",
            "--vehicle",
            "soak",
            "--mode",
            "client",
            "--connect",
            endpoint,
            "--viewer",
            "none",
            "--json",
            "--out",
        ])
        .arg(path)
        .env("RERUN_ANALYTICS", "0")
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    Segment {
        child,
        started: Instant::now(),
        rss_1min_kb: 0,
        rss_end_kb: 0,
        path: path.to_path_buf(),
    }
}

fn stop(child: Child) -> std::process::Output {
    let _ = Command::new("kill")
        .args(["-TERM", &child.id().to_string()])
        .status();
    child.wait_with_output().unwrap()
}

fn main() {
    let minutes: f64 = std::env::args()
        .skip(1)
        .find_map(|a| a.parse().ok())
        .unwrap_or(30.0);
    let total = Duration::from_secs_f64(minutes * 60.0);
    let dir = std::env::temp_dir().join(format!("spinatt-soak-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let scenario = dir.join("soak.toml");
    std::fs::write(
        &scenario,
        format!(
            "motion = \"table-on-car\"\nduration_s = {}\nimu_rate_hz = 2000.0\ngps_outages_s = [[120.0, 150.0]]\n",
            minutes * 60.0 + 30.0
        ),
    )
    .unwrap();
    let port = shared::net::free_loopback_port().unwrap();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let mut r = router(port);
    std::thread::sleep(Duration::from_secs(1));
    let mut segments = vec![recorder(&endpoint, &dir.join("rec-1.mcap"))];
    std::thread::sleep(Duration::from_secs(2));
    let bb = dir.join("bb.mcap");
    let onboard = Command::new(exe("onboard"))
        .args([
            "run",
            "--source",
            &format!("sim:{}:1", scenario.display()),
            "--state-decimation",
            "10",
            "--vehicle",
            "soak",
        ])
        .args([
            "--max-seconds",
            &format!("{}", minutes * 60.0),
            "--mode",
            "client",
            "--connect",
            &endpoint,
        ])
        .args(["--json", "--log-max-mb", "100", "--log"])
        .arg(&bb)
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let t0 = Instant::now();
    // Events as fractions of the run: router down 5 s at 1/6, 3/6 and 5/6 (the last one
    // 12 s), ground restarted at 2/6 and 4/6 (down 5 s).
    let mut events: Vec<(f64, &str)> = vec![
        (1.0 / 6.0, "router"),
        (2.0 / 6.0, "ground"),
        (3.0 / 6.0, "router"),
        (4.0 / 6.0, "ground"),
        (5.0 / 6.0, "router-long"),
    ];
    events.reverse();
    let pb = indicatif::ProgressBar::new(total.as_secs());
    pb.set_style(
        indicatif::ProgressStyle::with_template("soak {bar:40} {pos}/{len} s {msg}").unwrap(),
    );
    while t0.elapsed() < total {
        std::thread::sleep(Duration::from_millis(500));
        pb.set_position(t0.elapsed().as_secs());
        if let Some(s) = segments.last_mut()
            && s.rss_1min_kb == 0
            && s.started.elapsed() >= Duration::from_secs(60)
        {
            s.rss_1min_kb = rss_kb(s.child.id());
        }
        let f = t0.elapsed().as_secs_f64() / total.as_secs_f64();
        if let Some(&(at, what)) = events.last()
            && f >= at
        {
            events.pop();
            pb.set_message(what.to_string());
            match what {
                "router" | "router-long" => {
                    r.kill().unwrap();
                    r.wait().unwrap();
                    std::thread::sleep(Duration::from_secs(if what == "router" { 5 } else { 12 }));
                    r = router(port);
                }
                _ => {
                    let n = segments.len() + 1;
                    let s = segments.last_mut().unwrap();
                    s.rss_end_kb = rss_kb(s.child.id());
                    let _ = Command::new("kill")
                        .args(["-TERM", &s.child.id().to_string()])
                        .status();
                    std::thread::sleep(Duration::from_secs(5));
                    segments.push(recorder(&endpoint, &dir.join(format!("rec-{n}.mcap"))));
                }
            }
        }
    }
    let out = onboard.wait_with_output().unwrap();
    pb.finish_and_clear();
    let published: Value = serde_json::from_slice(&out.stdout).unwrap();
    std::thread::sleep(Duration::from_secs(2));
    println!("soak: {minutes} min, 2 kHz IMU + 200 Hz state, 3 router restarts, 2 ground restarts");
    let mut inputs = Vec::new();
    for (i, s) in segments.into_iter().enumerate() {
        let end_kb = if s.rss_end_kb > 0 {
            s.rss_end_kb
        } else {
            rss_kb(s.child.id())
        };
        let secs = s.started.elapsed().as_secs_f64();
        let out = stop(s.child);
        let v: Value = serde_json::from_slice(&out.stdout).unwrap_or(Value::Null);
        println!(
            "  recorder {} ({:.0} s): RSS {:.1} MB after 1 min, {:.1} MB at its end (growth {:+.1} MB); latency p50 {} ms, p99 {} ms; recovered {}, unrecoverable {}",
            i + 1,
            secs,
            s.rss_1min_kb as f64 / 1024.0,
            end_kb as f64 / 1024.0,
            (end_kb as f64 - s.rss_1min_kb as f64) / 1024.0,
            v["latency_p50_ms"],
            v["latency_p99_ms"],
            v["recovered"],
            v["unrecovered"]
        );
        for a in v["annotations"].as_array().into_iter().flatten() {
            if a["kind"] == "link-loss" {
                println!("    window: {}", a["label"].as_str().unwrap_or(""));
            }
        }
        inputs.push(s.path);
    }
    let _ = r.kill();
    let _ = r.wait();
    let merged = dir.join("merged.mcap");
    let mut c = Command::new(exe("ground"));
    c.arg("merge").arg(&inputs[0]).args(&inputs[1..]);
    for p in published["black_box"].as_array().unwrap() {
        c.arg(p.as_str().unwrap());
    }
    c.arg("--out").arg(&merged).arg("--json");
    let t_merge = Instant::now();
    let m = c.output().unwrap();
    assert!(m.status.success(), "{}", String::from_utf8_lossy(&m.stderr));
    let ms: Value = serde_json::from_slice(&m.stdout).unwrap();
    println!(
        "  merge: {:.1} s, backfilled {}",
        t_merge.elapsed().as_secs_f64(),
        ms["backfilled"]
    );
    let l = shared::recording::load(&merged).unwrap();
    let d = &l.vehicles["soak"];
    let mut ok = true;
    for (topic, n) in [
        ("state", d.states.len()),
        ("imu", d.imu.len()),
        ("gps", d.gps.len()),
        ("event", d.events.len()),
    ] {
        let want = published["published"][topic].as_u64().unwrap();
        let seqs: std::collections::BTreeSet<u64> = match topic {
            "state" => d.states.iter().map(|s| s.msg.seq).collect(),
            "imu" => d.imu.iter().map(|s| s.msg.seq).collect(),
            "gps" => d.gps.iter().map(|s| s.msg.seq).collect(),
            _ => d.events.iter().map(|s| s.msg.seq).collect(),
        };
        let complete =
            n as u64 == want && seqs.len() == n && seqs.last().copied() == want.checked_sub(1);
        ok &= complete;
        println!(
            "  {topic:<6} published {want:>8}, merged {n:>8} ({} distinct): {}",
            seqs.len(),
            if complete { "complete" } else { "INCOMPLETE" }
        );
    }
    println!(
        "  onboard: unmatched {}, dropped {}",
        published["unmatched"], published["dropped"]
    );
    assert!(ok, "the merged recording is not complete");
    let _ = std::fs::remove_dir_all(&dir);
}
