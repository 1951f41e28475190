//! A fleet, with real parts: a router on loopback, two `onboard run`s of different lengths
//! (car1 9 s, car2 4 s) and one `ground record --vehicle all` writing an MCAP and an `.rrd`
//! (checked and printed by the Rerun CLI): each vehicle a tab of the default layout, the fleet
//! status panel following who is alive, `ground info` listing the runs per vehicle.
#![allow(clippy::unwrap_used, clippy::expect_used)] // tests: a failed expectation is the failure

mod common;

use common::*;
use std::process::Stdio;
use std::time::Duration;

#[test]
fn a_fleet_gets_a_tab_per_vehicle_and_a_status_panel_that_follows_it() {
    let dir = tmp_dir("fleet");
    let port = free_port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let mut router = spawn_router(port);
    std::thread::sleep(Duration::from_millis(800));
    let mcap = dir.join("fleet.mcap");
    let rrd = dir.join("fleet.rrd");
    let recorder = ground()
        .args([
            "record",
            "--vehicle",
            "all",
            "--mode",
            "client",
            "--connect",
        ])
        .arg(&endpoint)
        .args(["--viewer", "none", "--json", "--rrd"])
        .arg(&rrd)
        .arg("--out")
        .arg(&mcap)
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    std::thread::sleep(Duration::from_millis(1500));
    let car = |vehicle: &str, source: &str, seconds: &str| {
        onboard()
            .args(["run", "--source", source, "--vehicle", vehicle])
            .args(["--max-seconds", seconds])
            .args(["--mode", "client", "--connect", &endpoint, "--json"])
            .stdout(Stdio::piped())
            .stderr(Stdio::null())
            .spawn()
            .unwrap()
    };
    let car1 = car("car1", "sim:high-dynamic:3", "9");
    let car2 = car("car2", "sim:low-dynamic:2", "4");
    assert!(car2.wait_with_output().unwrap().status.success());
    assert!(car1.wait_with_output().unwrap().status.success());
    // The panel is rebuilt every second: let it see both ended.
    std::thread::sleep(Duration::from_millis(2500));
    let out = stop_term(recorder);
    let _ = router.kill();
    let _ = router.wait();
    assert!(out.status.success());
    let summary: serde_json::Value = serde_json::from_slice(
        out.stdout
            .split(|b| *b == b'\n')
            .rfind(|l| !l.is_empty())
            .unwrap(),
    )
    .unwrap();
    assert_eq!(
        summary["runs"],
        serde_json::json!({"car1": ["car1"], "car2": ["car2"]})
    );

    rerun_verify(&rrd);
    let printed = rerun_print(&rrd);
    // The headings of the status panel, in the order they were logged: both alive while both
    // ran, one after car2's 4 s, none after car1's 9 s; never a third run.
    let mut headings: Vec<String> = printed
        .match_indices("fleet: ")
        .filter_map(|(i, _)| {
            let rest = &printed[i..];
            rest.find(" runs alive").map(|e| rest[..e].to_string())
        })
        .collect();
    headings.dedup();
    let both = headings
        .iter()
        .rposition(|h| h == "fleet: 2 of 2")
        .unwrap_or_else(|| panic!("never both alive: {headings:?}"));
    assert_eq!(
        headings[both..],
        ["fleet: 2 of 2", "fleet: 1 of 2", "fleet: 0 of 2"],
        "{headings:?}"
    );
    // The layout: a tab container "vehicles" whose tabs are named after the vehicles, and the
    // status panel's view.
    assert!(printed.contains("fleet status"), "no status view");
    for name in ["[vehicles]", "[car1]", "[car2]"] {
        assert!(printed.contains(name), "no container {name}");
    }

    // `ground info` lists the runs per vehicle.
    let info = ground_json(&["info", "--json"], &mcap);
    let runs: Vec<(String, Vec<String>)> = info["runs"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| {
            (
                v["vehicle"].as_str().unwrap().to_string(),
                v["runs"]
                    .as_array()
                    .unwrap()
                    .iter()
                    .map(|r| r.as_str().unwrap().to_string())
                    .collect(),
            )
        })
        .collect();
    assert_eq!(
        runs,
        [
            ("car1".to_string(), vec!["car1".to_string()]),
            ("car2".to_string(), vec!["car2".to_string()])
        ]
    );
    let mut c = ground();
    c.arg("info").arg(&mcap);
    let text = String::from_utf8(run_ok(c).stdout).unwrap();
    assert!(
        text.contains("  runs per vehicle:\n    car1: 1 run — car1 (run "),
        "{text}"
    );
    assert!(text.contains("    car2: 1 run — car2 (run "), "{text}");
}
