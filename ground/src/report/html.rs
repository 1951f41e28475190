//! The self-contained HTML page.

use super::analysis::*;
use onboard::eval::WindowStats;
use std::fmt::Write as _;

pub(super) fn base64(data: &[u8]) -> String {
    const T: &[u8; 64] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
    let mut out = String::with_capacity(data.len().div_ceil(3) * 4);
    for c in data.chunks(3) {
        let b = [c[0], *c.get(1).unwrap_or(&0), *c.get(2).unwrap_or(&0)];
        let n = (u32::from(b[0]) << 16) | (u32::from(b[1]) << 8) | u32::from(b[2]);
        for (i, shift) in [18, 12, 6, 0].into_iter().enumerate() {
            if i <= c.len() {
                out.push(T[((n >> shift) & 63) as usize] as char);
            } else {
                out.push('=');
            }
        }
    }
    out
}

pub(super) fn esc(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

pub(super) fn cells(w: &Option<WindowStats>) -> String {
    match w {
        Some(w) => format!(
            "<td>{:.3}</td><td>{:.3}</td><td>{:.3}</td><td>{:.2}</td><td>{:.2}</td><td>{:.2}</td><td>{}</td>",
            w.roll_rms_deg,
            w.pitch_rms_deg,
            w.yaw_rms_deg,
            w.roll_max_deg,
            w.pitch_max_deg,
            w.yaw_max_deg,
            w.samples
        ),
        None => "<td colspan=7 class=na>no samples with a reference</td>".into(),
    }
}

pub(super) fn html(runs: &[RunReport], figures: &[(String, String, Vec<u8>)]) -> String {
    let mut h = String::new();
    let title = if runs.len() > 1 {
        format!("{} vs {}", runs[0].estimator, runs[1].estimator)
    } else {
        format!("{} on {}", runs[0].estimator, runs[0].vehicle)
    };
    let _ = write!(
        h,
        "<!doctype html><html><head><meta charset=utf-8><title>spinatt report: {}</title>\
<style>body{{font-family:DejaVu Sans,Helvetica,Arial,sans-serif;margin:24px;max-width:1260px;color:#222}}\
table{{border-collapse:collapse;margin:8px 0 18px}}td,th{{border:1px solid #ccc;padding:3px 8px;text-align:right}}\
th{{background:#f0f0f0}}td.l,th.l{{text-align:left}}td.na{{color:#888;text-align:center}}\
.runs{{display:flex;gap:24px}}.run{{flex:1}}figure{{margin:14px 0}}figcaption{{color:#555;font-size:90%}}\
img{{max-width:100%;border:1px solid #ddd}}pre{{background:#f7f7f7;padding:6px}}.warn{{color:#b00}}</style></head><body>",
        esc(&title)
    );
    let _ = write!(h, "<h1>Attitude estimation report: {}</h1>", esc(&title));
    h.push_str("<div class=runs>");
    for (i, r) in runs.iter().enumerate() {
        let _ = write!(
            h,
            "<div class=run><h2>{}{}</h2><table>\
<tr><th class=l>recording</th><td class=l>{}</td></tr>\
<tr><th class=l>vehicle</th><td class=l>{}</td></tr>\
<tr><th class=l>estimator</th><td class=l>{}</td></tr>\
<tr><th class=l>source</th><td class=l>{}</td></tr>\
<tr><th class=l>file</th><td class=l{}>{}</td></tr>\
<tr><th class=l>duration</th><td class=l>{:.2} s, {} states</td></tr>\
<tr><th class=l>NIS</th><td class=l>mean NIS/dof {:.2} (1 when consistent), {:.1} % of updates inside the χ²(dof) 95 % bounds</td></tr>\
<tr><th class=l>μ</th><td class=l>min {:.3}, mean {:.3}, below 1 in {:.1} % of updates</td></tr>\
</table><p>Windows (s from the recording start):</p><pre>{}</pre></div>",
            if runs.len() > 1 {
                format!("Run {}: ", ["A", "B"][i.min(1)])
            } else {
                String::new()
            },
            esc(&r.estimator),
            esc(&r.path),
            esc(&r.vehicle),
            esc(&r.estimator),
            esc(&r.source),
            if r.file_state != "closed cleanly" {
                " style='color:#b00'"
            } else {
                ""
            },
            esc(&r.file_state),
            r.duration_s,
            r.states,
            r.nis.mean,
            100.0 * r.nis.inside_95,
            r.mu.min,
            r.mu.mean,
            100.0 * r.mu.below_one,
            esc(&crate::review::format_windows(&r.windows))
        );
    }
    h.push_str("</div>");
    h.push_str("<h2>Error against the reference (the shape of the paper's Tables 2 and 3)</h2>");
    if !runs.iter().any(|r| r.has_reference) {
        h.push_str("<p class=warn>The recording holds no reference attitude: no errors.</p>");
    }
    h.push_str(
        "<table><tr><th class=l>run</th><th class=l>window</th><th class=l>span (s)</th>\
<th>roll RMS °</th><th>pitch RMS °</th><th>yaw RMS °</th><th>roll max °</th><th>pitch max °</th><th>yaw max °</th><th>samples</th></tr>",
    );
    for (i, r) in runs.iter().enumerate() {
        for row in &r.table {
            let span = match (row.from_s, row.to_s) {
                (Some(a), Some(b)) => format!("{a:.2} – {b:.2}"),
                _ => String::new(),
            };
            let _ = write!(
                h,
                "<tr><td class=l>{}</td><td class=l>{}</td><td class=l>{}</td>{}</tr>",
                if runs.len() > 1 {
                    format!("{} {}", ["A", "B"][i.min(1)], esc(&r.estimator))
                } else {
                    esc(&r.estimator)
                },
                esc(&row.name),
                span,
                cells(&row.stats)
            );
        }
    }
    h.push_str("</table>");
    if runs.iter().any(|r| !r.outages.is_empty()) {
        h.push_str(
            "<h2>GPS outages: error growth and the jump when GPS returns</h2><table>\
<tr><th class=l>run</th><th class=l>window</th><th>duration s</th><th class=l>error at start r/p/y °</th>\
<th class=l>error at end r/p/y °</th><th class=l>growth r/p/y °/s</th><th class=l>max |error| r/p/y °</th>\
<th class=l>jump within 3 s of return r/p/y °</th></tr>",
        );
        let f3 =
            |v: [f64; 3], p: usize| format!("{:.p$} / {:.p$} / {:.p$}", v[0], v[1], v[2], p = p);
        for (i, r) in runs.iter().enumerate() {
            for o in &r.outages {
                let _ = write!(
                    h,
                    "<tr><td class=l>{}</td><td class=l>#{} {} ({:.2} – {:.2} s)</td><td>{:.2}</td>\
<td class=l>{}</td><td class=l>{}</td><td class=l>{}</td><td class=l>{}</td><td class=l>{}</td></tr>",
                    if runs.len() > 1 {
                        format!("{} {}", ["A", "B"][i.min(1)], esc(&r.estimator))
                    } else {
                        esc(&r.estimator)
                    },
                    o.id,
                    esc(&o.label),
                    o.start_s,
                    o.end_s,
                    o.duration_s,
                    f3(o.error_start_deg, 3),
                    f3(o.error_end_deg, 3),
                    f3(o.growth_deg_s, 4),
                    f3(o.max_abs_error_deg, 3),
                    f3(o.jump_after_return_deg, 3)
                );
            }
        }
        h.push_str("</table>");
    }
    for (name, caption, png) in figures {
        let _ = write!(
            h,
            "<figure><img alt='{}' src='data:image/png;base64,{}'><figcaption>{} ({})</figcaption></figure>",
            esc(name),
            base64(png),
            esc(caption),
            esc(name)
        );
    }
    let _ = write!(
        h,
        "<p style='color:#888'>spinatt ground {} — {}</p></body></html>",
        env!("CARGO_PKG_VERSION"),
        shared::time::format_utc(onboard::telemetry::unix_ns() as i64)
    );
    h
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn base64_known_answers() {
        assert_eq!(base64(b""), "");
        assert_eq!(base64(b"f"), "Zg==");
        assert_eq!(base64(b"fo"), "Zm8=");
        assert_eq!(base64(b"foo"), "Zm9v");
        assert_eq!(base64(b"foobar"), "Zm9vYmFy");
    }
}
