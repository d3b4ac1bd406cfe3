//! A job's files: the result record, CSV series, the final particle state
//! (CSV and a legacy-VTK snapshot for ParaView) and SVG charts.
//!
//! Everything here is plain text generation plus writes into the job's own
//! folder; names served back are checked by [`check_name`] so that no request
//! reaches outside that folder.

use std::fmt::Write as _;
use std::io;
use std::path::Path;

use serde::Serialize;
use spout_solver::mixing::{MixingFit, MixingReport};
use spout_solver::result::particles_csv;
use spout_solver::{RunResult, Simulation};

/// The result record.
pub const RESULT_JSON: &str = "result.json";
/// The final particle state as CSV (`id,x,y,z,diameter,species`).
pub const PARTICLES_CSV: &str = "particles_final.csv";
/// The final particle state as legacy ASCII VTK POLYDATA.
pub const PARTICLES_VTK: &str = "particles_final.vtk";
/// Bed height over time, `t,h`.
pub const BED_HEIGHT_CSV: &str = "bed_height.csv";
/// Chart of bed height over time.
pub const BED_HEIGHT_SVG: &str = "bed_height.svg";
/// Lacey index over time, `t,mixing_index` (binary mixtures only).
pub const MIXING_INDEX_CSV: &str = "mixing_index.csv";
/// Chart of the Lacey index over time with its fit (binary mixtures only).
pub const MIXING_INDEX_SVG: &str = "mixing_index.svg";

/// What the solver thread captures of the final state before the
/// simulation is dropped.
#[derive(Debug, Clone)]
pub struct FinalState {
    pub particles_csv: String,
    pub particles_vtk: String,
}

impl FinalState {
    pub fn capture(sim: &Simulation) -> FinalState {
        FinalState {
            particles_csv: particles_csv(sim),
            particles_vtk: particles_vtk(sim),
        }
    }
}

/// One file of a job, as listed by `GET /v1/jobs/{id}/artifacts`.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct Artifact {
    pub name: String,
    pub size: u64,
    pub content_type: &'static str,
}

/// Writes every artifact of a finished run into `dir` (created if missing).
pub fn write_all(
    dir: &Path,
    result_json: &str,
    result: &RunResult,
    state: &FinalState,
) -> io::Result<()> {
    std::fs::create_dir_all(dir)?;
    std::fs::write(dir.join(RESULT_JSON), result_json)?;
    std::fs::write(dir.join(PARTICLES_CSV), &state.particles_csv)?;
    std::fs::write(dir.join(PARTICLES_VTK), &state.particles_vtk)?;
    std::fs::write(dir.join(BED_HEIGHT_CSV), bed_height_csv(result))?;
    std::fs::write(dir.join(BED_HEIGHT_SVG), bed_height_svg(result))?;
    if let Some(mixing) = &result.mixing {
        std::fs::write(dir.join(MIXING_INDEX_CSV), mixing_index_csv(mixing))?;
        std::fs::write(
            dir.join(MIXING_INDEX_SVG),
            mixing_index_svg(&result.name, mixing),
        )?;
    }
    Ok(())
}

/// Checks an artifact name: one plain file name of letters, digits, `.`,
/// `_` and `-`, not starting with a dot (so no `..`, no `/`, no hidden files).
pub fn check_name(name: &str) -> Result<(), String> {
    let plain = !name.is_empty()
        && name.len() <= 128
        && !name.starts_with('.')
        && !name.contains("..")
        && name
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || matches!(c, '.' | '_' | '-'));
    if plain {
        Ok(())
    } else {
        Err(format!(
            "artifact name {name:?} is not a plain file name (letters, digits, '.', '_', '-')"
        ))
    }
}

/// The MIME type served for an artifact name.
pub fn content_type(name: &str) -> &'static str {
    match name.rsplit('.').next() {
        Some("json") => "application/json",
        Some("csv") => "text/csv; charset=utf-8",
        Some("svg") => "image/svg+xml",
        Some("vtk") => "text/plain; charset=utf-8",
        _ => "application/octet-stream",
    }
}

/// The regular files in `dir` with valid names, sorted by name (empty if the
/// folder does not exist yet).
pub fn list(dir: &Path) -> io::Result<Vec<Artifact>> {
    let entries = match std::fs::read_dir(dir) {
        Ok(entries) => entries,
        Err(e) if e.kind() == io::ErrorKind::NotFound => return Ok(Vec::new()),
        Err(e) => return Err(e),
    };
    let mut out = Vec::new();
    for entry in entries {
        let entry = entry?;
        let meta = entry.metadata()?;
        let Some(name) = entry.file_name().to_str().map(str::to_string) else {
            continue;
        };
        if meta.is_file() && check_name(&name).is_ok() {
            out.push(Artifact {
                content_type: content_type(&name),
                name,
                size: meta.len(),
            });
        }
    }
    out.sort_by(|a, b| a.name.cmp(&b.name));
    Ok(out)
}

/// `t,h` rows of the bed height series (s, m).
pub fn bed_height_csv(result: &RunResult) -> String {
    let mut out = String::from("t,h\n");
    for [t, h] in &result.bed_height.series {
        let _ = writeln!(out, "{t:.6e},{h:.6e}");
    }
    out
}

/// SVG chart of bed height against time.
pub fn bed_height_svg(result: &RunResult) -> String {
    line_chart_svg(
        &format!("{}: bed height", result.name),
        "t (s)",
        "bed height (m)",
        &result.bed_height.series,
    )
}

/// The final particles as legacy ASCII VTK POLYDATA: one vertex per
/// particle, with `diameter` (m), `species` (index) and `id` point fields.
/// Open in ParaView and glyph with spheres scaled by `diameter`.
pub fn particles_vtk(sim: &Simulation) -> String {
    let p = sim.particles();
    let n = p.len();
    let mut order: Vec<usize> = (0..n).collect();
    order.sort_unstable_by_key(|&i| p.id[i]);
    let mut out = String::with_capacity(80 * n + 256);
    let _ = writeln!(out, "# vtk DataFile Version 3.0");
    let _ = writeln!(
        out,
        "spout final particles: {}",
        sim.scene().case.name.replace('\n', " ")
    );
    let _ = writeln!(out, "ASCII");
    let _ = writeln!(out, "DATASET POLYDATA");
    let _ = writeln!(out, "POINTS {n} double");
    for &i in &order {
        let x = p.position[i];
        let _ = writeln!(out, "{:.9e} {:.9e} {:.9e}", x.x, x.y, x.z);
    }
    let _ = writeln!(out, "VERTICES {n} {}", 2 * n);
    for k in 0..n {
        let _ = writeln!(out, "1 {k}");
    }
    let _ = writeln!(out, "POINT_DATA {n}");
    let _ = writeln!(out, "SCALARS diameter double 1");
    let _ = writeln!(out, "LOOKUP_TABLE default");
    for &i in &order {
        let _ = writeln!(out, "{:.9e}", 2.0 * p.radius[i]);
    }
    let _ = writeln!(out, "SCALARS species int 1");
    let _ = writeln!(out, "LOOKUP_TABLE default");
    for &i in &order {
        let _ = writeln!(out, "{}", p.species[i]);
    }
    let _ = writeln!(out, "SCALARS id int 1");
    let _ = writeln!(out, "LOOKUP_TABLE default");
    for &i in &order {
        let _ = writeln!(out, "{}", p.id[i]);
    }
    out
}

fn escape(text: &str) -> String {
    text.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

/// "Nice" tick values covering [lo, hi].
fn ticks(lo: f64, hi: f64) -> Vec<f64> {
    let span = (hi - lo).abs().max(1e-300);
    let raw = span / 5.0;
    let magnitude = 10f64.powf(raw.log10().floor());
    let step = [1.0, 2.0, 2.5, 5.0, 10.0]
        .iter()
        .map(|m| m * magnitude)
        .find(|s| *s >= raw)
        .unwrap_or(10.0 * magnitude);
    let first = (lo / step).ceil() * step;
    (0..=12)
        .map(|k| first + k as f64 * step)
        .take_while(|v| *v <= hi + 1e-9 * span)
        .collect()
}

fn tick_label(v: f64) -> String {
    if v == 0.0 {
        "0".to_string()
    } else if v.abs() >= 1e-3 && v.abs() < 1e4 {
        let s = format!("{v:.4}");
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    } else {
        format!("{v:.2e}")
    }
}

/// A self-contained SVG line chart of `[x, y]` points (hand-written: no fonts
/// or native libraries needed to produce it).
pub fn line_chart_svg(title: &str, x_label: &str, y_label: &str, points: &[[f64; 2]]) -> String {
    chart_svg(
        title,
        x_label,
        y_label,
        &[ChartSeries {
            points,
            colour: "#1f77b4",
            markers: false,
        }],
    )
}

/// One series of [`chart_svg`].
#[derive(Debug, Clone, Copy)]
pub struct ChartSeries<'a> {
    /// `[x, y]` points.
    pub points: &'a [[f64; 2]],
    /// SVG colour, e.g. `"#1f77b4"`.
    pub colour: &'a str,
    /// Circles at the points instead of a polyline.
    pub markers: bool,
}

/// A self-contained SVG chart of several series on shared axes.
pub fn chart_svg(title: &str, x_label: &str, y_label: &str, series: &[ChartSeries<'_>]) -> String {
    const W: f64 = 640.0;
    const H: f64 = 400.0;
    const LEFT: f64 = 80.0;
    const RIGHT: f64 = 20.0;
    const TOP: f64 = 40.0;
    const BOTTOM: f64 = 50.0;
    let finite: Vec<Vec<[f64; 2]>> = series
        .iter()
        .map(|s| {
            s.points
                .iter()
                .copied()
                .filter(|p| p[0].is_finite() && p[1].is_finite())
                .collect()
        })
        .collect();
    let (mut x0, mut x1, mut y0, mut y1) = finite.iter().flatten().fold(
        (
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::INFINITY,
            f64::NEG_INFINITY,
        ),
        |(a, b, c, d), p| (a.min(p[0]), b.max(p[0]), c.min(p[1]), d.max(p[1])),
    );
    if finite.iter().all(|f| f.is_empty()) {
        (x0, x1, y0, y1) = (0.0, 1.0, 0.0, 1.0);
    }
    if x1 - x0 <= 0.0 {
        x1 = x0 + 1.0;
    }
    let pad = ((y1 - y0) * 0.05).max(y1.abs() * 0.01).max(1e-12);
    y0 -= pad;
    y1 += pad;
    let sx = |x: f64| LEFT + (x - x0) / (x1 - x0) * (W - LEFT - RIGHT);
    let sy = |y: f64| H - BOTTOM - (y - y0) / (y1 - y0) * (H - TOP - BOTTOM);
    let mut svg = String::new();
    let _ = writeln!(
        svg,
        r#"<svg xmlns="http://www.w3.org/2000/svg" width="{W}" height="{H}" viewBox="0 0 {W} {H}" font-family="sans-serif" font-size="12">"#
    );
    let _ = writeln!(svg, r#"<rect width="{W}" height="{H}" fill="white"/>"#);
    let _ = writeln!(
        svg,
        r#"<text x="{}" y="24" text-anchor="middle" font-size="15">{}</text>"#,
        W / 2.0,
        escape(title)
    );
    for x in ticks(x0, x1) {
        let px = sx(x);
        let _ = writeln!(
            svg,
            r##"<line x1="{px:.1}" y1="{TOP}" x2="{px:.1}" y2="{:.1}" stroke="#e5e5e5"/><text x="{px:.1}" y="{:.1}" text-anchor="middle">{}</text>"##,
            H - BOTTOM,
            H - BOTTOM + 16.0,
            tick_label(x)
        );
    }
    for y in ticks(y0, y1) {
        let py = sy(y);
        let _ = writeln!(
            svg,
            r##"<line x1="{LEFT}" y1="{py:.1}" x2="{:.1}" y2="{py:.1}" stroke="#e5e5e5"/><text x="{:.1}" y="{:.1}" text-anchor="end">{}</text>"##,
            W - RIGHT,
            LEFT - 6.0,
            py + 4.0,
            tick_label(y)
        );
    }
    let _ = writeln!(
        svg,
        r#"<rect x="{LEFT}" y="{TOP}" width="{}" height="{}" fill="none" stroke="black"/>"#,
        W - LEFT - RIGHT,
        H - TOP - BOTTOM
    );
    let _ = writeln!(
        svg,
        r#"<text x="{}" y="{}" text-anchor="middle">{}</text>"#,
        (LEFT + W - RIGHT) / 2.0,
        H - 12.0,
        escape(x_label)
    );
    let _ = writeln!(
        svg,
        r#"<text x="18" y="{}" text-anchor="middle" transform="rotate(-90 18 {})">{}</text>"#,
        (TOP + H - BOTTOM) / 2.0,
        (TOP + H - BOTTOM) / 2.0,
        escape(y_label)
    );
    for (s, points) in series.iter().zip(&finite) {
        let colour = escape(s.colour);
        if s.markers {
            for p in points {
                let _ = writeln!(
                    svg,
                    r#"<circle cx="{:.2}" cy="{:.2}" r="3" fill="{colour}"/>"#,
                    sx(p[0]),
                    sy(p[1])
                );
            }
        } else {
            let path: Vec<String> = points
                .iter()
                .map(|p| format!("{:.2},{:.2}", sx(p[0]), sy(p[1])))
                .collect();
            let _ = writeln!(
                svg,
                r#"<polyline fill="none" stroke="{colour}" stroke-width="2" points="{}"/>"#,
                path.join(" ")
            );
        }
    }
    svg.push_str("</svg>\n");
    svg
}

/// `t,M` rows of the mixing-index series (s, −).
pub fn mixing_index_csv(mixing: &MixingReport) -> String {
    let mut out = String::from("t,mixing_index\n");
    for [t, m] in &mixing.series {
        let _ = writeln!(out, "{t:.6e},{m:.6e}");
    }
    out
}

/// SVG chart of the Lacey index against time, with the fitted
/// M(t) = Me − (Me − M0)·exp(−λt) when the fit converged.
pub fn mixing_index_svg(name: &str, mixing: &MixingReport) -> String {
    let fitted: Vec<[f64; 2]> = match mixing.fit {
        MixingFit::Converged {
            initial,
            equilibrium,
            decay_rate,
            ..
        } => {
            let t0 = mixing.series.first().map_or(0.0, |p| p[0]);
            let t1 = mixing.series.last().map_or(0.0, |p| p[0]);
            (0..=100)
                .map(|k| {
                    let t = t0 + (t1 - t0) * k as f64 / 100.0;
                    let m = equilibrium - (equilibrium - initial) * (-decay_rate * (t - t0)).exp();
                    [t, m]
                })
                .collect()
        }
        MixingFit::NotConverged { .. } => Vec::new(),
    };
    let title = match &mixing.fit {
        MixingFit::Converged {
            equilibrium,
            decay_rate,
            ..
        } => format!("{name}: Lacey index (Me = {equilibrium:.3}, lambda = {decay_rate:.3} 1/s)"),
        MixingFit::NotConverged { .. } => format!("{name}: Lacey index (fit not converged)"),
    };
    chart_svg(
        &title,
        "t (s)",
        "mixing index M (-)",
        &[
            ChartSeries {
                points: &mixing.series,
                colour: "#1f77b4",
                markers: false,
            },
            ChartSeries {
                points: &fitted,
                colour: "#d62728",
                markers: false,
            },
        ],
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_that_escape_are_refused() {
        for bad in [
            "../spout.db",
            "..",
            ".",
            "",
            "a/b",
            "a\\b",
            ".hidden",
            "x..y",
            "ü.csv",
        ] {
            assert!(check_name(bad).is_err(), "{bad:?} must be refused");
        }
        for good in [
            "result.json",
            "bed_height.csv",
            "particles_final.vtk",
            "a-b.svg",
        ] {
            assert!(check_name(good).is_ok(), "{good:?} must be accepted");
        }
    }

    #[test]
    fn chart_has_one_point_per_sample() {
        let svg = line_chart_svg("t", "x", "y", &[[0.0, 1.0], [1.0, 2.0], [2.0, 1.5]]);
        assert!(svg.starts_with("<svg"));
        let points = svg.split("points=\"").nth(1).unwrap_or("");
        let points = points.split('"').next().unwrap_or("");
        assert_eq!(points.split(' ').count(), 3);
    }

    #[test]
    fn mixing_chart_draws_the_series_and_the_converged_fit() {
        let series: Vec<[f64; 2]> = (0..50)
            .map(|k| {
                let t = 0.02 * k as f64;
                [t, 0.8 - 0.7 * (-3.0 * t).exp()]
            })
            .collect();
        let fit = spout_solver::mixing::fit_mixing_curve(&series);
        assert!(matches!(fit, MixingFit::Converged { .. }), "{fit:?}");
        let report = MixingReport {
            series,
            cells_used: 60,
            cells_total: 60,
            fit,
        };
        let svg = mixing_index_svg("case", &report);
        assert_eq!(svg.matches("<polyline").count(), 2);
        assert!(svg.contains("Me = 0.800"), "{svg}");
        let csv = mixing_index_csv(&report);
        assert_eq!(csv.lines().count(), 51);
        assert!(csv.starts_with("t,mixing_index\n"));
    }

    #[test]
    fn ticks_cover_the_range() {
        let t = ticks(0.0, 0.1);
        assert!(t.len() >= 3 && t.len() <= 12, "{t:?}");
        assert!(t[0] >= 0.0 && *t.last().unwrap_or(&0.0) <= 0.1 + 1e-12);
    }
}
