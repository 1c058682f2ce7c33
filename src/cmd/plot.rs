//! `--plot FILE.svg`: the accumulated success rate against time to success (GenH2R's Figure 6),
//! one curve per planner or group, with the S / T / AS legend. SVG written directly: lines and
//! text need no font files, which a server may lack.

use std::fmt::Write as _;
use std::path::Path;

use anyhow::{Context, bail};

/// The episode limit (HandoverSim: 13 s), the x axis's end.
const T_MAX: f64 = 13.0;
const COLOURS: [&str; 6] = ["#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#17becf"];

/// One curve: accumulated success rate (0 to 1) at times to success (seconds), rising.
pub struct Curve {
    pub label: String,
    pub points: Vec<(f64, f64)>,
}

/// The legend's figures: S (success rate), T (mean time to success), AS (HandoverSim's average
/// success over `frames` frames of the limit, from S and T: it is linear in each success's
/// frame).
pub fn legend(name: &str, success_rate: f64, mean_time_s: Option<f64>) -> String {
    let frames = T_MAX * 1000.0;
    let t = mean_time_s.unwrap_or(0.0);
    let average = if success_rate > 0.0 { success_rate * (1.0 + 1.0 / frames - t / T_MAX) } else { 0.0 };
    format!("{name}: S {:.1} %, T {t:.2} s, AS {:.1} %", 100.0 * success_rate, 100.0 * average)
}

/// A curve from successes per whole second of time to success out of `episodes`.
pub fn from_histogram(label: String, histogram: &[u64], episodes: u64) -> Curve {
    let mut acc = 0;
    let mut points = vec![(0.0, 0.0)];
    for (i, n) in histogram.iter().enumerate() {
        acc += n;
        points.push(((i + 1) as f64, acc as f64 / episodes.max(1) as f64));
    }
    Curve { label, points }
}

/// A curve from each success's time out of `episodes`.
pub fn from_times(label: String, mut times: Vec<f64>, episodes: usize) -> Curve {
    times.sort_by(f64::total_cmp);
    let mut points = vec![(0.0, 0.0)];
    for (i, t) in times.iter().enumerate() {
        points.push((*t, (i + 1) as f64 / episodes.max(1) as f64));
    }
    points.push((T_MAX, times.len() as f64 / episodes.max(1) as f64));
    Curve { label, points }
}

fn svg(curves: &[Curve]) -> String {
    let (w, h, left, top, plot_w, plot_h) = (720.0, 460.0, 60.0, 20.0, 620.0, 320.0);
    let x = |t: f64| left + plot_w * t.clamp(0.0, T_MAX) / T_MAX;
    let y = |r: f64| top + plot_h * (1.0 - r.clamp(0.0, 1.0));
    let mut s = String::new();
    let _ = write!(
        s,
        r##"<svg xmlns="http://www.w3.org/2000/svg" width="{w}" height="{h}" font-family="sans-serif" font-size="12"><rect width="100%" height="100%" fill="white"/>"##
    );
    for k in 0..=10 {
        let r = k as f64 / 10.0;
        let (right, yr) = (left + plot_w, y(r));
        let _ = write!(s, r##"<line x1="{left}" x2="{right}" y1="{yr}" y2="{yr}" stroke="#ddd"/>"##);
        let _ = write!(
            s,
            r##"<text x="{}" y="{}" text-anchor="end">{}%</text>"##,
            left - 6.0,
            y(r) + 4.0,
            k * 10
        );
    }
    for t in 0..=13 {
        let _ = write!(
            s,
            r##"<text x="{}" y="{}" text-anchor="middle">{t}</text>"##,
            x(t as f64),
            top + plot_h + 16.0
        );
    }
    let _ = write!(
        s,
        r##"<rect x="{left}" y="{top}" width="{plot_w}" height="{plot_h}" fill="none" stroke="#444"/><text x="{}" y="{}" text-anchor="middle">time to success (s)</text><text x="14" y="{}" transform="rotate(-90 14 {})" text-anchor="middle">accumulated success rate</text>"##,
        left + plot_w / 2.0,
        top + plot_h + 34.0,
        top + plot_h / 2.0,
        top + plot_h / 2.0
    );
    for (i, c) in curves.iter().enumerate() {
        let colour = COLOURS[i % COLOURS.len()];
        let pts: Vec<String> = c.points.iter().map(|(t, r)| format!("{:.1},{:.1}", x(*t), y(*r))).collect();
        let _ = write!(
            s,
            r#"<polyline fill="none" stroke="{colour}" stroke-width="2" points="{}"/>"#,
            pts.join(" ")
        );
        let ly = top + plot_h + 56.0 + 18.0 * i as f64;
        let label = c.label.replace('&', "&amp;").replace('<', "&lt;");
        let _ = write!(
            s,
            r#"<line x1="{left}" x2="{}" y1="{ly}" y2="{ly}" stroke="{colour}" stroke-width="3"/><text x="{}" y="{}">{label}</text>"#,
            left + 24.0,
            left + 30.0,
            ly + 4.0
        );
    }
    s.push_str("</svg>\n");
    s
}

/// Refuses a `--plot` path that is not a `.svg` file in an existing directory, before the
/// work is done.
pub fn check(path: &Path) -> anyhow::Result<()> {
    if path.extension().and_then(|e| e.to_str()) != Some("svg") {
        bail!("--plot {}: expected a .svg file", path.display());
    }
    let dir = path.parent().filter(|d| !d.as_os_str().is_empty()).unwrap_or(Path::new("."));
    if !dir.is_dir() {
        bail!("--plot {}: no directory {}", path.display(), dir.display());
    }
    Ok(())
}

/// Writes the curves to `path` (`.svg`), whole or not at all.
pub fn write(path: &Path, curves: &[Curve]) -> anyhow::Result<()> {
    check(path)?;
    let name = path.file_name().and_then(|n| n.to_str()).unwrap_or("plot.svg");
    let tmp = path.with_file_name(format!(".{name}.partial"));
    std::fs::write(&tmp, svg(curves)).with_context(|| format!("--plot {}", path.display()))?;
    std::fs::rename(&tmp, path).with_context(|| format!("--plot {}", path.display()))
}
