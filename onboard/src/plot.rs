//! PNG time-series plots for reports: stacked panels sharing the time axis, shaded windows
//! (GPS outages, user windows), horizontal bounds. Drawn with plotters into an RGB buffer and
//! encoded with `png`; the font is embedded (DejaVu Sans), so no system fonts are needed.

use plotters::prelude::*;
pub use plotters::style::RGBColor;
use std::sync::Once;

#[derive(Debug, thiserror::Error)]
pub enum PlotError {
    #[error("plotting: {0}")]
    Draw(String),
    #[error("encoding PNG: {0}")]
    Png(String),
}

fn draw<E: std::fmt::Display>(e: E) -> PlotError {
    PlotError::Draw(e.to_string())
}

static FONT: &[u8] = include_bytes!("../assets/DejaVuSans.ttf");
static REGISTER: Once = Once::new();

fn register_font() {
    REGISTER.call_once(|| {
        // The font is compiled in; failing to parse it is a build defect caught by the tests.
        let _ = plotters::style::register_font("sans-serif", FontStyle::Normal, FONT);
    });
}

/// One line on a panel.
#[derive(Debug, Clone)]
pub struct Series {
    pub name: String,
    pub color: RGBColor,
    /// (time s, value), in time order.
    pub points: Vec<(f64, f64)>,
    /// Draw thinner (a reference, a bound).
    pub thin: bool,
}

/// A shaded time window.
#[derive(Debug, Clone)]
pub struct Band {
    pub from_s: f64,
    pub to_s: f64,
    pub color: RGBColor,
}

/// One panel: lines over time.
#[derive(Debug, Clone, Default)]
pub struct Panel {
    pub title: String,
    pub y_label: String,
    pub series: Vec<Series>,
    /// Horizontal lines: (value, colour).
    pub hlines: Vec<(f64, RGBColor)>,
    /// Fixed y range; otherwise from the data (with a margin).
    pub y_range: Option<(f64, f64)>,
}

pub const BLUE: RGBColor = RGBColor(31, 119, 180);
pub const ORANGE: RGBColor = RGBColor(230, 120, 20);
pub const GREEN: RGBColor = RGBColor(44, 160, 44);
pub const RED: RGBColor = RGBColor(214, 39, 40);
pub const GREY: RGBColor = RGBColor(90, 90, 90);
pub const PURPLE: RGBColor = RGBColor(148, 103, 189);
pub const OUTAGE_SHADE: RGBColor = RGBColor(255, 215, 160);
pub const USER_SHADE: RGBColor = RGBColor(190, 215, 255);
pub const LINK_SHADE: RGBColor = RGBColor(255, 180, 180);

/// At most `max` points that keep each bucket's minimum and maximum (so spikes survive).
pub fn decimate(points: &[(f64, f64)], max: usize) -> Vec<(f64, f64)> {
    if points.len() <= max || max < 4 {
        return points.to_vec();
    }
    let buckets = max / 2;
    let per = points.len().div_ceil(buckets);
    let mut out = Vec::with_capacity(buckets * 2);
    for chunk in points.chunks(per) {
        let (mut lo, mut hi) = (chunk[0], chunk[0]);
        for p in chunk {
            if p.1 < lo.1 {
                lo = *p;
            }
            if p.1 > hi.1 {
                hi = *p;
            }
        }
        if lo.0 <= hi.0 {
            out.push(lo);
            out.push(hi);
        } else {
            out.push(hi);
            out.push(lo);
        }
    }
    out
}

fn y_range(p: &Panel) -> (f64, f64) {
    if let Some(r) = p.y_range {
        return r;
    }
    let mut lo = f64::INFINITY;
    let mut hi = f64::NEG_INFINITY;
    for s in &p.series {
        for &(_, y) in &s.points {
            if y.is_finite() {
                lo = lo.min(y);
                hi = hi.max(y);
            }
        }
    }
    for &(y, _) in &p.hlines {
        lo = lo.min(y);
        hi = hi.max(y);
    }
    if !lo.is_finite() || !hi.is_finite() {
        return (-1.0, 1.0);
    }
    if hi - lo < 1e-9 {
        return (lo - 1.0, hi + 1.0);
    }
    let m = 0.05 * (hi - lo);
    (lo - m, hi + m)
}

/// Renders panels stacked vertically over the time range `t` (s) into a PNG.
pub fn render_png(
    panels: &[Panel],
    bands: &[Band],
    t: (f64, f64),
    width: u32,
    panel_height: u32,
) -> Result<Vec<u8>, PlotError> {
    render_png_x(panels, bands, t, "time (s)", width, panel_height)
}

/// [`render_png`] with another x axis.
pub fn render_png_x(
    panels: &[Panel],
    bands: &[Band],
    t: (f64, f64),
    x_label: &str,
    width: u32,
    panel_height: u32,
) -> Result<Vec<u8>, PlotError> {
    register_font();
    let height = panel_height * panels.len().max(1) as u32;
    let mut rgb = vec![255u8; (width * height * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut rgb, (width, height)).into_drawing_area();
        root.fill(&WHITE).map_err(draw)?;
        let areas = root.split_evenly((panels.len().max(1), 1));
        let t1 = if t.1 > t.0 { t.1 } else { t.0 + 1.0 };
        for (i, (panel, area)) in panels.iter().zip(areas.iter()).enumerate() {
            let (ylo, yhi) = y_range(panel);
            let mut chart = ChartBuilder::on(area)
                .caption(&panel.title, ("sans-serif", 17))
                .margin(6)
                .margin_right(24)
                .x_label_area_size(if i + 1 == panels.len() { 34 } else { 22 })
                .y_label_area_size(62)
                .build_cartesian_2d(t.0..t1, ylo..yhi)
                .map_err(draw)?;
            chart
                .configure_mesh()
                .x_desc(if i + 1 == panels.len() { x_label } else { "" })
                .y_desc(panel.y_label.as_str())
                .label_style(("sans-serif", 13))
                .light_line_style(RGBColor(235, 235, 235))
                .draw()
                .map_err(draw)?;
            for b in bands {
                let (a, z) = (b.from_s.max(t.0), b.to_s.min(t1));
                if z > a {
                    chart
                        .draw_series(std::iter::once(Rectangle::new(
                            [(a, ylo), (z, yhi)],
                            b.color.mix(0.55).filled(),
                        )))
                        .map_err(draw)?;
                }
            }
            for &(y, c) in &panel.hlines {
                chart
                    .draw_series(LineSeries::new([(t.0, y), (t1, y)], c.stroke_width(1)))
                    .map_err(draw)?;
            }
            for s in &panel.series {
                let pts = decimate(&s.points, 3 * width as usize);
                // Width 1: plotters' wide polylines grow spikes at sharp reversals.
                let style = if s.thin {
                    s.color.mix(0.8).stroke_width(1)
                } else {
                    s.color.stroke_width(1)
                };
                chart
                    .draw_series(LineSeries::new(
                        pts.into_iter().filter(|p| p.1.is_finite()),
                        style,
                    ))
                    .map_err(draw)?
                    .label(s.name.as_str())
                    .legend(move |(x, y)| PathElement::new([(x, y), (x + 18, y)], style));
            }
            if panel.series.iter().any(|s| !s.name.is_empty()) {
                chart
                    .configure_series_labels()
                    .position(SeriesLabelPosition::UpperRight)
                    .background_style(WHITE.mix(0.85))
                    .border_style(RGBColor(200, 200, 200))
                    .label_font(("sans-serif", 13))
                    .draw()
                    .map_err(draw)?;
            }
        }
        root.present().map_err(draw)?;
    }
    let mut png_bytes = Vec::new();
    {
        let mut enc = png::Encoder::new(&mut png_bytes, width, height);
        enc.set_color(png::ColorType::Rgb);
        enc.set_depth(png::BitDepth::Eight);
        let mut w = enc
            .write_header()
            .map_err(|e| PlotError::Png(e.to_string()))?;
        w.write_image_data(&rgb)
            .map_err(|e| PlotError::Png(e.to_string()))?;
    }
    Ok(png_bytes)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn decimation_keeps_extremes() {
        let pts: Vec<(f64, f64)> = (0..10_000)
            .map(|i| (i as f64, if i == 5_000 { 99.0 } else { (i % 7) as f64 }))
            .collect();
        let d = decimate(&pts, 200);
        assert!(d.len() <= 200);
        assert!(d.iter().any(|p| p.1 == 99.0));
        assert!(d.windows(2).all(|w| w[0].0 <= w[1].0));
    }

    #[test]
    fn renders_a_png_with_ink_where_the_line_is() {
        let panel = Panel {
            title: "test".into(),
            y_label: "y".into(),
            series: vec![Series {
                name: "line".into(),
                color: RED,
                points: (0..100)
                    .map(|i| (i as f64 * 0.1, (i as f64 * 0.1).sin()))
                    .collect(),
                thin: false,
            }],
            hlines: vec![],
            y_range: None,
        };
        let png_bytes = render_png(
            &[panel],
            &[Band {
                from_s: 2.0,
                to_s: 4.0,
                color: OUTAGE_SHADE,
            }],
            (0.0, 10.0),
            400,
            200,
        )
        .unwrap();
        assert_eq!(&png_bytes[1..4], b"PNG");
        let dec = png::Decoder::new(std::io::Cursor::new(png_bytes));
        let mut r = dec.read_info().unwrap();
        let mut buf = vec![0; r.output_buffer_size().unwrap()];
        let info = r.next_frame(&mut buf).unwrap();
        assert_eq!((info.width, info.height), (400, 200));
        let red = buf
            .chunks(3)
            .filter(|p| p[0] > 180 && p[1] < 90 && p[2] < 90)
            .count();
        assert!(red > 200, "red pixels of the line: {red}");
    }
}
