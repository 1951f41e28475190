//! Helpers of the ground integration tests: the binaries, the Python environment, the
//! independent readers.
#![allow(dead_code, clippy::unwrap_used, clippy::expect_used)]

use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::{Child, Command};

pub fn workspace() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

pub fn python() -> PathBuf {
    std::env::var_os("SPINATT_PYTHON").map(PathBuf::from).unwrap_or_else(|| {
        let p = workspace().join(".venv/bin/python");
        assert!(p.exists(), "no Python environment: run the tests with `bash scripts/test` (it installs scripts/py/requirements.txt)");
        p
    })
}

pub fn rerun_cli() -> PathBuf {
    python().parent().expect("venv bin").join("rerun")
}

pub fn ground() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_ground"));
    c.env("RERUN_ANALYTICS", "0");
    c
}

pub fn onboard() -> Command {
    let exe = Path::new(env!("CARGO_BIN_EXE_ground")).with_file_name("onboard");
    assert!(
        exe.exists(),
        "onboard binary not built next to ground ({})",
        exe.display()
    );
    Command::new(exe)
}

/// `onboard run ARGS --json`: asserts it succeeded and returns its run summary.
pub fn onboard_run_json(args: &[&str]) -> Value {
    let mut c = onboard();
    c.arg("run").args(args).arg("--json");
    serde_json::from_slice(&run_ok(c).stdout).expect("run summary")
}

pub fn tmp_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("spinatt-live-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

pub fn check_mcap(path: &Path, truncated: bool) -> Value {
    let mut c = Command::new(python());
    c.arg(workspace().join("scripts/py/check_mcap.py"))
        .arg(path);
    if truncated {
        c.arg("--truncated");
    }
    let out = c.output().expect("run check_mcap.py");
    assert!(
        out.status.success(),
        "check_mcap.py failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("check_mcap.py prints JSON")
}

pub fn free_port() -> u16 {
    shared::net::free_loopback_port().unwrap()
}

pub fn wait_ready(child: &mut Child) {
    use std::io::BufRead;
    let stdout = child.stdout.as_mut().expect("piped stdout");
    let mut line = String::new();
    std::io::BufReader::new(stdout)
        .read_line(&mut line)
        .expect("read ready line");
    assert_eq!(line.trim(), "ready");
}

/// Runs `c`, asserts it succeeded (showing its stderr otherwise), returns its output.
pub fn run_ok(mut c: Command) -> std::process::Output {
    let out = c.output().expect("spawn");
    assert!(
        out.status.success(),
        "{:?}: {}",
        c,
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

/// `ground ARGS FILE` printing JSON on stdout.
pub fn ground_json(args: &[&str], file: &Path) -> Value {
    let mut c = ground();
    c.args(args).arg(file);
    serde_json::from_slice(&run_ok(c).stdout).expect("JSON on stdout")
}

/// `rerun rrd verify FILE` passes.
pub fn rerun_verify(rrd: &Path) {
    let out = Command::new(rerun_cli())
        .args(["rrd", "verify"])
        .arg(rrd)
        .env("RERUN_ANALYTICS", "0")
        .output()
        .expect("rerun rrd verify");
    assert!(
        out.status.success(),
        "rerun rrd verify {}: {}{}",
        rrd.display(),
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
}

/// `rerun rrd print --verbose FILE`: the text of every chunk.
pub fn rerun_print(rrd: &Path) -> String {
    let out = Command::new(rerun_cli())
        .args(["rrd", "print", "-vvv"])
        .arg(rrd)
        .env("RERUN_ANALYTICS", "0")
        .output()
        .expect("rerun rrd print");
    assert!(
        out.status.success(),
        "rerun rrd print: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// A `ground router` listening on loopback `port` (stderr discarded).
pub fn spawn_router(port: u16) -> Child {
    ground()
        .args([
            "router",
            "--listen",
            &format!("tcp/127.0.0.1:{port}"),
            "--duration-s",
            "600",
        ])
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap()
}

/// A `ground record --json` of `vehicle` as a client of `endpoint` into `mcap` (no viewer).
pub fn spawn_recorder(endpoint: &str, vehicle: &str, mcap: &Path) -> Child {
    ground()
        .args([
            "record",
            "--vehicle",
            vehicle,
            "--mode",
            "client",
            "--connect",
            endpoint,
            "--viewer",
            "none",
            "--json",
            "--out",
        ])
        .arg(mcap)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap()
}

/// SIGTERM, then its output.
pub fn stop_term(c: Child) -> std::process::Output {
    let _ = Command::new("kill")
        .args(["-TERM", &c.id().to_string()])
        .status();
    c.wait_with_output().unwrap()
}

/// A live run with real parts: a router on loopback, a recorder of `car1` into `DIR/rec.mcap`
/// and an onboard publishing `source` for `max_seconds` (its stdout piped: `--json`).
#[allow(dead_code)] // not every test binary uses it
pub struct LiveRun {
    pub endpoint: String,
    pub mcap: PathBuf,
    pub router: Child,
    pub recorder: Child,
    pub onboard: Child,
}

#[allow(dead_code)]
/// `onboard run` of `source` as vehicle `car1`, a zenoh client of `endpoint`, for
/// `max_seconds`; its JSON summary on stdout (piped).
pub fn spawn_onboard(endpoint: &str, source: &str, max_seconds: &str) -> Child {
    onboard()
        .args(["run", "--source", source, "--vehicle", "car1"])
        .args(["--max-seconds", max_seconds])
        .args(["--mode", "client", "--connect", endpoint, "--json"])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap()
}

/// A router on a free loopback port and a recorder of `car1` into `DIR/rec.mcap`, both up.
#[allow(dead_code)] // not every test binary uses it
pub struct Recording {
    pub dir: PathBuf,
    pub port: u16,
    pub endpoint: String,
    pub mcap: PathBuf,
    pub router: Child,
    pub recorder: Child,
}

#[allow(dead_code)]
pub fn start_recording(name: &str) -> Recording {
    let dir = tmp_dir(name);
    let port = free_port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let router = spawn_router(port);
    std::thread::sleep(std::time::Duration::from_millis(800));
    let mcap = dir.join("rec.mcap");
    let recorder = spawn_recorder(&endpoint, "car1", &mcap);
    std::thread::sleep(std::time::Duration::from_millis(1500));
    Recording {
        dir,
        port,
        endpoint,
        mcap,
        router,
        recorder,
    }
}

#[allow(dead_code)]
pub fn start_live_run(name: &str, source: &str, max_seconds: &str) -> LiveRun {
    let r = start_recording(name);
    let onboard = spawn_onboard(&r.endpoint, source, max_seconds);
    LiveRun {
        endpoint: r.endpoint,
        mcap: r.mcap,
        router: r.router,
        recorder: r.recorder,
        onboard,
    }
}
