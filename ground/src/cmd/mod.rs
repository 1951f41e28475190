//! One file per subcommand, each with its `Args` and `run`; what several share is here
//! (value parsers are `shared::cli`).

use anyhow::Result;

pub mod annotate;
pub mod certs;
pub mod demo;
pub mod info;
pub mod mark;
pub mod merge;
pub mod param;
pub mod record;
pub mod replay;
pub mod report;
pub mod router;
pub mod view;

/// `YYYYMMDD-HHMMSS` (UTC) for file names.
pub fn time_tag() -> String {
    let utc = shared::time::format_utc(onboard::telemetry::unix_ns() as i64);
    // 2026-12-14T18:42:23.123Z → 20261214-184223
    let digits: String = utc.chars().filter(char::is_ascii_digit).collect();
    format!("{}-{}", &digits[..8], &digits[8..14])
}

pub async fn shutdown_signal() {
    #[cfg(unix)]
    {
        let mut term =
            match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
                Ok(t) => t,
                Err(_) => {
                    let _ = tokio::signal::ctrl_c().await;
                    return;
                }
            };
        tokio::select! {
            _ = tokio::signal::ctrl_c() => {}
            _ = term.recv() => {}
        }
    }
    #[cfg(not(unix))]
    {
        let _ = tokio::signal::ctrl_c().await;
    }
}

pub fn print_summary(
    s: &ground::record::RecordSummary,
    mcap: &std::path::Path,
    rrd: Option<&std::path::Path>,
) {
    eprintln!("recorded {} ({:.1} s)", mcap.display(), s.duration_s);
    if let Some(r) = rrd {
        eprintln!("rerun recording {}", r.display());
    }
    for (k, n) in &s.messages {
        eprintln!("  {k:<32} {n:>8} messages");
    }
    eprintln!(
        "  latency p50 {} ms, p99 {} ms; sequence gaps {}; dropped onboard {}; recovered after link loss {}, unrecoverable {}",
        s.latency_p50_ms.map_or("-".into(), |v| format!("{v:.2}")),
        s.latency_p99_ms.map_or("-".into(), |v| format!("{v:.2}")),
        s.sequence_gaps,
        s.onboard_dropped,
        s.recovered,
        s.unrecovered
    );
    for a in &s.annotations {
        eprintln!(
            "  window {:?} {:.2}–{:.2} s: {}",
            a.kind,
            a.start_ns as f64 * 1e-9,
            a.end_ns as f64 * 1e-9,
            a.label
        );
    }
}

pub fn load(path: &std::path::Path) -> Result<shared::recording::Loaded> {
    let l = shared::recording::load(path)?;
    if !l.facts.closed_cleanly || l.facts.repaired.is_some() {
        eprintln!(
            "warning: {}: {}",
            path.display(),
            ground::review::file_state(&l)
        );
    }
    if l.problems.count > 0 {
        eprintln!(
            "warning: {}: {} messages could not be decoded and are skipped; first: {} #{}: {}",
            path.display(),
            l.problems.count,
            l.problems.first[0].key,
            l.problems.first[0].index,
            l.problems.first[0].message
        );
    }
    Ok(l)
}
