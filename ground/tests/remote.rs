//! Following a run from elsewhere, with real parts:
//! - `ground demo --web`: the Rerun web viewer served by the ground station, opened by two
//!   headless Chromiums (Debian's `chromium`, installed by `scripts/deb`) at once — one while
//!   the run is live, one that comes late and is screenshotted after the run has ended, so all
//!   it shows is the history the station kept. Each screenshot must show the body of the 3D
//!   view (the red, green and blue axes the layout draws).
//! - `ground demo --foxglove-ws`: a Foxglove WebSocket client written from the protocol's
//!   specification (`scripts/py/foxglove_ws_client.py`) subscribes to every channel while the
//!   run is live; what it received is the recording's (same topics, schemas, log times and
//!   bytes, read back with the Python `mcap` reader) and the Foxglove messages validate
//!   against Foxglove's official JSON Schemas.
#![allow(clippy::unwrap_used, clippy::expect_used)] // tests: a failed expectation is the failure

mod common;

use common::*;
use std::io::{BufRead, BufReader, Read, Write};
use std::net::TcpListener;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::Mutex;
use std::sync::mpsc::{Receiver, channel};
use std::time::{Duration, Instant};

/// The two tests load the machine (two browsers rendering in software); one at a time.
static ONE_AT_A_TIME: Mutex<()> = Mutex::new(());

fn chromium() -> PathBuf {
    if let Some(p) = std::env::var_os("SPINATT_CHROMIUM") {
        return PathBuf::from(p);
    }
    ground::viz::find_on_path("chromium").expect(
        "no chromium on PATH: run the tests with `bash scripts/test` (scripts/deb installs it)",
    )
}

/// Starts `ground demo ARGS`, its standard error read line by line into a channel.
fn demo(args: &[&str], dir: &Path) -> (Child, Receiver<String>) {
    let mut child = ground()
        .arg("demo")
        .args(args)
        .args(["--viewer", "none", "--out-dir"])
        .arg(dir)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let (tx, rx) = channel();
    let err = child.stderr.take().unwrap();
    std::thread::spawn(move || {
        for line in BufReader::new(err).lines().map_while(Result::ok) {
            eprintln!("demo: {line}");
            let _ = tx.send(line);
        }
    });
    (child, rx)
}

/// The first line starting with `prefix` (its rest), within `timeout`.
fn wait_line(rx: &Receiver<String>, prefix: &str, timeout: Duration) -> String {
    let end = Instant::now() + timeout;
    loop {
        let left = end.saturating_duration_since(Instant::now());
        match rx.recv_timeout(left) {
            Ok(l) if l.starts_with(prefix) => return l[prefix.len()..].trim().to_string(),
            Ok(_) => {}
            Err(e) => panic!("no line {prefix:?} from the demo within {timeout:?}: {e}"),
        }
    }
}

/// A page showing `url` in a full-window frame whose load event waits `hold` (headless
/// Chromium screenshots at the load event; the viewer needs time to load its Wasm and the
/// stream). Returns the page's address.
fn holding_page(url: &str, hold: Duration) -> String {
    let listener = TcpListener::bind("127.0.0.1:0").unwrap();
    let port = listener.local_addr().unwrap().port();
    let html = format!(
        "<!doctype html><html><body style=\"margin:0;overflow:hidden\"><iframe src=\"{url}\" \
         style=\"border:0;width:100vw;height:100vh\"></iframe><img src=\"/hold\" \
         style=\"display:none\"></body></html>"
    );
    std::thread::spawn(move || {
        for stream in listener.incoming().map_while(Result::ok) {
            let html = html.clone();
            std::thread::spawn(move || {
                let mut s = stream;
                let mut buf = [0u8; 4096];
                let n = s.read(&mut buf).unwrap_or(0);
                let req = String::from_utf8_lossy(&buf[..n]).to_string();
                let path = req.split_whitespace().nth(1).unwrap_or("/").to_string();
                let (body, kind) = if path.starts_with("/hold") {
                    std::thread::sleep(hold);
                    (b"GIF89a".to_vec(), "image/gif")
                } else {
                    (html.into_bytes(), "text/html")
                };
                let _ = write!(
                    s,
                    "HTTP/1.1 200 OK\r\nContent-Type: {kind}\r\nContent-Length: {}\r\n\
                     Connection: close\r\n\r\n",
                    body.len()
                );
                let _ = s.write_all(&body);
            });
        }
    });
    format!("http://127.0.0.1:{port}/")
}

/// Headless Chromium screenshotting `page` (1600×1000) into `out`.
fn browser(page: &str, out: &Path, profile: &Path) -> Child {
    Command::new(chromium())
        .args([
            "--headless=new",
            "--no-sandbox",
            "--use-angle=swiftshader",
            "--enable-unsafe-swiftshader",
            "--disable-background-networking",
            "--disable-component-update",
            "--disable-sync",
            "--no-first-run",
            "--window-size=1600,1000",
        ])
        .arg(format!("--user-data-dir={}", profile.display()))
        .arg(format!("--screenshot={}", out.display()))
        .arg(page)
        .env("XDG_RUNTIME_DIR", profile)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap()
}

/// Pixels within 40 (per channel) of each of the body's axis colours (red x, green y, blue z,
/// as `ground::viz` draws them), counted where the layout puts the 3D view (top of the left
/// column, right of Rerun's blueprint panel): there a viewer without our data has none of them
/// (measured: 0, 0, 0), while the whole window of one has ~4000 blue pixels of its own.
fn axis_pixels(png_path: &Path) -> [usize; 3] {
    let decoder = png::Decoder::new(BufReader::new(std::fs::File::open(png_path).unwrap()));
    let mut reader = decoder.read_info().unwrap();
    let mut buf = vec![0; reader.output_buffer_size().unwrap()];
    let info = reader.next_frame(&mut buf).unwrap();
    let channels = info.color_type.samples();
    let (w, h) = (info.width as usize, info.height as usize);
    let axes = [[230i32, 60, 60], [60, 200, 60], [60, 100, 230]];
    let mut counts = [0usize; 3];
    for y in h * 5 / 100..h * 39 / 100 {
        for x in w * 125 / 1000..w * 47 / 100 {
            let px = &buf[(y * w + x) * channels..][..3];
            for (k, c) in axes.iter().enumerate() {
                if (0..3).all(|i| (px[i] as i32 - c[i]).abs() <= 40) {
                    counts[k] += 1;
                }
            }
        }
    }
    counts
}

#[test]
fn browsers_follow_a_live_run_in_the_served_web_viewer() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tmp_dir("web");
    let (web, grpc) = (free_port(), free_port());
    let (child, rx) = demo(
        &[
            "--speed",
            "1",
            "--max-seconds",
            "40",
            "--web",
            "--web-port",
            &web.to_string(),
            "--grpc-port",
            &grpc.to_string(),
        ],
        &dir,
    );
    let mut child = Running(Some(child));
    let url = wait_line(&rx, "web viewer: open", Duration::from_secs(30));
    let url = url.split_whitespace().next().unwrap().to_string();
    assert!(
        url.starts_with(&format!(
            "http://127.0.0.1:{web}/?url=rerun%2Bhttp%3A%2F%2F127.0.0.1%3A{grpc}"
        )),
        "{url}"
    );
    // Browser 1 joins at the start and is screenshotted while the run is live; browser 2
    // joins 10 s late (both connected at once) and is screenshotted after the run has ended.
    let live_png = dir.join("live.png");
    let late_png = dir.join("late.png");
    let live = browser(
        &holding_page(&url, Duration::from_secs(34)),
        &live_png,
        &dir.join("chrome-live"),
    );
    std::thread::sleep(Duration::from_secs(10));
    let late = browser(
        &holding_page(&url, Duration::from_secs(45)),
        &late_png,
        &dir.join("chrome-late"),
    );
    let lingering = wait_line(&rx, "web viewer: still serving", Duration::from_secs(120));
    assert!(lingering.starts_with(&url), "{lingering}");
    for (b, png_path) in [(live, &live_png), (late, &late_png)] {
        let out = b.wait_with_output().unwrap();
        assert!(
            out.status.success(),
            "chromium failed for {}",
            png_path.display()
        );
        let counts = axis_pixels(png_path);
        eprintln!(
            "{}: axis pixels red/green/blue {counts:?}",
            png_path.display()
        );
        // At least two axes at length: one that points at the camera is drawn foreshortened,
        // down to nothing (measured 29 blue pixels against 158 green in one such frame, and 4
        // green in another; a viewer without our data counts 0 / 0 / 0).
        let mut sorted = counts;
        sorted.sort_unstable();
        assert!(
            sorted[1] >= 30,
            "{}: the 3D body's axes are not on the screenshot ({counts:?})",
            png_path.display()
        );
    }
    // The station serves until Ctrl-C / SIGTERM, then ends cleanly with the recording whole.
    let out = stop_term(child.0.take().unwrap());
    assert!(out.status.success(), "{:?}", out.status);
    let mcap = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .find(|p| p.extension().is_some_and(|e| e == "mcap"))
        .unwrap();
    let check = check_mcap(&mcap, false);
    assert_eq!(check["decode_failures"], 0, "{check}");
}

/// A station killed if the test fails before stopping it (it would serve for ever).
struct Running(Option<Child>);

impl Drop for Running {
    fn drop(&mut self) {
        if let Some(c) = self.0.as_mut() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

#[test]
fn a_foxglove_websocket_client_gets_the_recorded_channels_live() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tmp_dir("foxglove-ws");
    let port = free_port();
    let (child, rx) = demo(
        &[
            "--speed",
            "4",
            "--max-seconds",
            "40",
            "--foxglove-ws",
            &port.to_string(),
        ],
        &dir,
    );
    let url = wait_line(&rx, "foxglove websocket:", Duration::from_secs(30));
    assert_eq!(url, format!("ws://127.0.0.1:{port}"));
    let got = dir.join("got.json");
    let client = Command::new(python())
        .arg(workspace().join("scripts/py/foxglove_ws_client.py"))
        .args(["collect", &url])
        .arg(&got)
        .args(["--seconds", "60"])
        .stderr(Stdio::inherit())
        .spawn()
        .unwrap();
    let out = child.wait_with_output().unwrap();
    assert!(out.status.success(), "{:?}", out.status);
    // The demo's end closes the connection: the client stops there.
    let client = client.wait_with_output().unwrap();
    assert!(client.status.success());
    let mcap = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .find(|p| p.extension().is_some_and(|e| e == "mcap"))
        .unwrap();
    let mut c = Command::new(python());
    c.arg(workspace().join("scripts/py/foxglove_ws_client.py"))
        .arg("compare")
        .arg(&got)
        .arg(&mcap)
        .arg(workspace().join("shared/foxglove-schemas"));
    let summary: serde_json::Value = serde_json::from_slice(&run_ok(c).stdout).unwrap();
    eprintln!("{summary}");
    assert_eq!(summary["server_name"], ground::WRITER, "{summary}");
    assert_eq!(
        summary["channels_not_recorded"],
        serde_json::json!([]),
        "{summary}"
    );
    assert_eq!(
        summary["channel_mismatches"],
        serde_json::json!([]),
        "{summary}"
    );
    assert_eq!(summary["not_in_recording"], 0, "{summary}");
    assert_eq!(summary["invalid"], 0, "{summary}");
    // tf (and log, once there is an event) come with the official schemas.
    let official = summary["official_schemas"].as_array().unwrap();
    assert!(
        official.contains(&serde_json::json!("spinatt/demo/foxglove/tf")),
        "{summary}"
    );
    let received = |t: &str| summary["received"][t].as_u64().unwrap_or(0);
    let recorded = |t: &str| summary["recorded"][t].as_u64().unwrap_or(0);
    // A vehicle's channels are advertised together at its first message: even a rare one
    // (the one annotated window, closed as the run ends) reaches the client.
    assert_eq!(
        received("spinatt/demo/annotation"),
        recorded("spinatt/demo/annotation")
    );
    assert_eq!(
        received("spinatt/demo/foxglove/log"),
        recorded("spinatt/demo/foxglove/log")
    );
    for topic in [
        "spinatt/demo/state",
        "spinatt/demo/foxglove/tf",
        "spinatt/demo/foxglove/consistency",
    ] {
        // Connected within the first second of a 10 s run (40 s of states at 100 Hz, played
        // at 4×): most of it came live.
        assert!(
            received(topic) * 2 > recorded(topic) && recorded(topic) > 1000,
            "{topic}: received {} of {} recorded",
            received(topic),
            recorded(topic)
        );
    }
}
