//! A sequence gap that zenoh-ext's recovery leaves (its one query after a reconnection can come
//! back empty at once, zenoh issue #2767) is asked for again from the publisher's cache by the
//! recorder, with real parts: a `ground router`, a `ground record`, and this test's own zenoh
//! session over loopback TCP publishing a run's events with a gap and answering, under the
//! publisher-cache key zenoh-ext's `AdvancedCache` uses, with what it holds of the gap. Read
//! back with the independent Python `mcap` reader.
#![allow(clippy::unwrap_used, clippy::expect_used)] // tests: a failed expectation is the failure

mod common;

use common::*;
use serde_json::Value;
use std::time::Duration;
use zenoh::Wait as _;

fn event_of(run_id: u64, seq: u64) -> String {
    format!(
        r#"{{"stamp_ns":{},"seq":{seq},"run_id":{run_id},"kind":"source","severity":"info","text":"r{run_id}e{seq}"}}"#,
        1_000_000_000 + seq * 10_000_000
    )
}

fn event(seq: u64) -> String {
    event_of(7, seq)
}

#[test]
fn a_gap_the_cache_still_holds_is_asked_for_again_and_recorded_in_sequence() {
    let Recording {
        endpoint,
        mcap,
        router,
        recorder: rec,
        ..
    } = start_recording("refill");
    let mut config = zenoh::Config::default();
    config.insert_json5("mode", r#""client""#).unwrap();
    config
        .insert_json5("connect/endpoints", &format!(r#"["{endpoint}"]"#))
        .unwrap();
    config
        .insert_json5("scouting/multicast/enabled", "false")
        .unwrap();
    let session = zenoh::open(config).wait().unwrap();
    // The cache holds run 7's 10–29 (never sent live) and not 40–44, and run 8's first three
    // (the recorder sees that run begin at 3, as when zenoh-ext's history query comes back
    // empty).
    let asked = std::sync::Arc::new(std::sync::atomic::AtomicU64::new(0));
    let count = asked.clone();
    let _cache = session
        .declare_queryable("spinatt/car1/event/@adv/pub/test/1")
        .callback(move |q| {
            count.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
            for seq in 10..30 {
                q.reply("spinatt/car1/event", event(seq)).wait().unwrap();
            }
            for seq in 0..3 {
                q.reply("spinatt/car1/event", event_of(8, seq))
                    .wait()
                    .unwrap();
            }
        })
        .wait()
        .unwrap();
    let live = |seqs: std::ops::Range<u64>| {
        for seq in seqs {
            session
                .put("spinatt/car1/event", event(seq))
                .wait()
                .unwrap();
            std::thread::sleep(Duration::from_millis(20));
        }
    };
    live(0..10);
    live(30..40);
    live(45..50);
    for seq in 3..6 {
        session
            .put("spinatt/car1/event", event_of(8, seq))
            .wait()
            .unwrap();
    }
    // The holds end (6 s) and the lost part is annotated.
    std::thread::sleep(Duration::from_secs(8));
    let recorded = stop_term(rec);
    assert!(recorded.status.success());
    let summary: Value = serde_json::from_slice(&recorded.stdout).unwrap();
    let _ = session.close().wait();
    let _ = stop_term(router);
    assert!(asked.load(std::sync::atomic::Ordering::Relaxed) >= 1);
    assert_eq!(summary["refilled"], 23, "{summary}");
    assert_eq!(summary["sequence_gaps"], 5, "{summary}");
    let v = check_mcap(&mcap, false);
    // In log-time order (check_mcap's), the refilled events sit in sequence.
    let texts: Vec<String> = v["events"]
        .as_array()
        .unwrap()
        .iter()
        .map(|e| e["text"].as_str().unwrap().to_string())
        .collect();
    let of = |run: &str| -> Vec<String> {
        texts
            .iter()
            .filter(|t| t.starts_with(run))
            .cloned()
            .collect()
    };
    let want: Vec<String> = (0..40).chain(45..50).map(|s| format!("r7e{s}")).collect();
    assert_eq!(of("r7e"), want);
    let want: Vec<String> = (0..6).map(|s| format!("r8e{s}")).collect();
    assert_eq!(of("r8e"), want, "run 8 recorded from its beginning");
    assert_eq!(v["gaps"]["spinatt/car1/event"], 1, "{}", v["gaps"]);
    assert!(
        v["gaps"].get("spinatt/car1~2/event").is_none(),
        "{}",
        v["gaps"]
    );
    let lost: Vec<&str> = v["annotations"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|a| a["kind"] == "link-loss")
        .map(|a| a["label"].as_str().unwrap())
        .collect();
    assert_eq!(lost, ["5 event messages lost"], "{lost:?}");
}
