//! A job's files: the result record, CSV series, the final particle state
//! (CSV and a legacy-VTK snapshot for ParaView) and SVG charts.
//!
//! Everything here is plain text generation plus writes into the job's own
//! folder; names served back are checked by [`check_name`] so that no request
//! reaches outside that folder.

use std::fmt::Write as _;
use std::io;
use std::path::Path;

pub mod averages;

pub use averages::{
    averages_csv, heat_map_svg, particle_speed_svg, porosity_svg, wall_layer_speed_svg,
};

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
/// Time-averaged fields, one row per cell (see [`averages_csv`]).
pub const AVERAGES_CSV: &str = "averages.csv";
/// Heat map of the time-averaged porosity (see [`porosity_svg`]).
pub const POROSITY_SVG: &str = "porosity.svg";
/// Heat map of the time-averaged particle speed (see [`particle_speed_svg`]).
pub const PARTICLE_SPEED_SVG: &str = "particle_speed.svg";
/// The wall layer's time-averaged fields (slab runs), as [`AVERAGES_CSV`].
pub const WALL_LAYER_AVERAGES_CSV: &str = "averages_wall_layer.csv";
/// Heat map of the wall layer's particle speed (see [`wall_layer_speed_svg`]).
pub const WALL_LAYER_SPEED_SVG: &str = "particle_speed_wall_layer.svg";
/// Bed pressure drop over time, `t,dp` (see [`pressure_drop_csv`]).
pub const PRESSURE_DROP_CSV: &str = "pressure_drop.csv";
/// Chart of the bed pressure drop over time (see [`pressure_drop_svg`]).
pub const PRESSURE_DROP_SVG: &str = "pressure_drop.svg";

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

/// Writes every artifact of a finished run into `dir` (created if missing),
/// beside whatever else it holds: each file is written under a temporary
/// name and renamed into place, result.json last, so no file is ever
/// half-written under its own name. For a user's folder (`spout run --out`,
/// a sweep's or a study's run folder).
pub fn write_all(
    dir: &Path,
    result_json: &str,
    result: &RunResult,
    state: &FinalState,
) -> io::Result<()> {
    std::fs::create_dir_all(dir)?;
    write_files(dir, result_json, result, state)
}

/// Publishes every artifact of a finished run as the folder `dir`, all or
/// nothing: the files go into a staging folder beside it, which replaces
/// `dir` (and whatever an earlier attempt left in it) only once every file
/// is written. For a folder the caller owns whole: a job's folder of the
/// service.
pub fn publish_all(
    dir: &Path,
    result_json: &str,
    result: &RunResult,
    state: &FinalState,
) -> io::Result<()> {
    publish(dir, |staging| {
        write_files(staging, result_json, result, state)
    })
}

/// Runs `write` on a fresh staging folder beside `dir` (`.staging-<name>`),
/// then replaces `dir` (and whatever an earlier attempt left in it) by that
/// folder. When `write` fails, `dir` is left as it was and the staging
/// folder is removed.
fn publish(dir: &Path, write: impl FnOnce(&Path) -> io::Result<()>) -> io::Result<()> {
    let (Some(parent), Some(name)) = (dir.parent(), dir.file_name()) else {
        return Err(io::Error::new(
            io::ErrorKind::InvalidInput,
            format!("{} names no folder", dir.display()),
        ));
    };
    std::fs::create_dir_all(parent)?;
    let staging = parent.join(format!(".staging-{}", name.to_string_lossy()));
    remove_if_present(&staging)?;
    std::fs::create_dir(&staging)?;
    let published = write(&staging)
        .and_then(|()| remove_if_present(dir))
        .and_then(|()| std::fs::rename(&staging, dir));
    if published.is_err() {
        let _ = std::fs::remove_dir_all(&staging);
    }
    published
}

fn remove_if_present(dir: &Path) -> io::Result<()> {
    match std::fs::remove_dir_all(dir) {
        Err(e) if e.kind() != io::ErrorKind::NotFound => Err(e),
        _ => Ok(()),
    }
}

/// Writes every artifact file of a finished run into the existing folder
/// `dir`, each whole, result.json last.
fn write_files(
    dir: &Path,
    result_json: &str,
    result: &RunResult,
    state: &FinalState,
) -> io::Result<()> {
    write_file(dir.join(PARTICLES_CSV), &state.particles_csv)?;
    write_file(dir.join(PARTICLES_VTK), &state.particles_vtk)?;
    write_file(dir.join(BED_HEIGHT_CSV), bed_height_csv(result))?;
    write_file(dir.join(BED_HEIGHT_SVG), bed_height_svg(result))?;
    if let Some(dp) = &result.pressure_drop {
        write_file(dir.join(PRESSURE_DROP_CSV), pressure_drop_csv(&dp.series))?;
        write_file(
            dir.join(PRESSURE_DROP_SVG),
            pressure_drop_svg(&result.name, &dp.series, dp.mean),
        )?;
    }
    if let Some(averages) = &result.averages {
        write_file(dir.join(AVERAGES_CSV), averages_csv(averages))?;
        write_file(dir.join(POROSITY_SVG), porosity_svg(&result.name, averages))?;
        write_file(
            dir.join(PARTICLE_SPEED_SVG),
            particle_speed_svg(&result.name, averages),
        )?;
    }
    if let Some(wall) = &result.wall_layer_averages {
        write_file(dir.join(WALL_LAYER_AVERAGES_CSV), averages_csv(wall))?;
        write_file(
            dir.join(WALL_LAYER_SPEED_SVG),
            wall_layer_speed_svg(&result.name, wall),
        )?;
    }
    if let Some(mixing) = &result.mixing {
        write_file(dir.join(MIXING_INDEX_CSV), mixing_index_csv(mixing))?;
        write_file(
            dir.join(MIXING_INDEX_SVG),
            mixing_index_svg(&result.name, mixing),
        )?;
    }
    // Last: a folder with a result.json holds the whole set.
    write_file(dir.join(RESULT_JSON), result_json)
}

/// Writes `bytes` to `path` through a temporary file beside it
/// (`.<name>.partial`), renamed into place once complete: a file is never
/// half-written under its own name (the client's downloads use it too).
pub fn write_file(path: impl AsRef<Path>, bytes: impl AsRef<[u8]>) -> io::Result<()> {
    let path = path.as_ref();
    let name = path.file_name().map(|n| n.to_string_lossy().into_owned());
    let partial = path.with_file_name(format!(".{}.partial", name.unwrap_or_default()));
    let written = std::fs::write(&partial, bytes).and_then(|()| std::fs::rename(&partial, path));
    if written.is_err() {
        let _ = std::fs::remove_file(&partial);
    }
    written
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

/// `t,dp` rows of a pressure-drop series (s, Pa).
pub fn pressure_drop_csv(series: &[[f64; 2]]) -> String {
    let mut out = String::from("t,dp\n");
    for [t, dp] in series {
        let _ = writeln!(out, "{t:.6e},{dp:.6e}");
    }
    out
}

/// SVG chart of the bed pressure drop Δp (Pa) against time t (s) from
/// `[t, Δp]` points, with the `mean` (Pa) as a dashed horizontal line
/// (left out if it is not finite), in the style of [`bed_height_svg`].
pub fn pressure_drop_svg(name: &str, series: &[[f64; 2]], mean: f64) -> String {
    let label = format!("mean {} Pa", significant(mean, 4));
    let guides: &[Guide<'_>] = if mean.is_finite() {
        &[Guide {
            y: mean,
            colour: "#d62728",
            label: &label,
        }]
    } else {
        &[]
    };
    chart_svg_with_guides(
        &format!("{name}: pressure drop"),
        "t (s)",
        "pressure drop \u{394}p (Pa)",
        &[ChartSeries {
            points: series,
            colour: "#1f77b4",
            markers: false,
        }],
        guides,
    )
}

/// `v` with `digits` significant digits (at least none after the point).
fn significant(v: f64, digits: i32) -> String {
    if v == 0.0 || !v.is_finite() {
        return format!("{v}");
    }
    let decimals = (digits - 1 - v.abs().log10().floor() as i32).max(0) as usize;
    format!("{v:.decimals$}")
}

/// The final particles as legacy ASCII VTK POLYDATA: one vertex per
/// particle, with `diameter` (m), `species` (index) and `id` point fields
/// and the `velocity` (m/s) and `angular_velocity` (rad/s) vectors.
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
    // Velocity (m/s) and angular velocity (rad/s), for glyphs in ParaView.
    for (name, field) in [
        ("velocity", &p.velocity),
        ("angular_velocity", &p.angular_velocity),
    ] {
        let _ = writeln!(out, "VECTORS {name} double");
        for &i in &order {
            let v = field[i];
            let _ = writeln!(out, "{:.9e} {:.9e} {:.9e}", v.x, v.y, v.z);
        }
    }
    out
}

/// Opens an SVG document: the root element of `width` × `height` px, a
/// white background and `title` centred on `title_x` at y = 24.
pub fn svg_open(width: f64, height: f64, title_x: f64, title: &str) -> String {
    let mut svg = String::new();
    let _ = writeln!(
        svg,
        r#"<svg xmlns="http://www.w3.org/2000/svg" width="{width}" height="{height}" viewBox="0 0 {width} {height}" font-family="sans-serif" font-size="12">"#
    );
    let _ = writeln!(
        svg,
        r#"<rect width="{width}" height="{height}" fill="white"/>"#
    );
    let _ = writeln!(
        svg,
        r#"<text x="{title_x}" y="24" text-anchor="middle" font-size="15">{}</text>"#,
        escape(title)
    );
    svg
}

/// Escapes text for SVG content and attribute values.
pub fn escape(text: &str) -> String {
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

/// A dashed horizontal reference line of [`chart_svg_with_guides`].
#[derive(Debug, Clone, Copy)]
pub struct Guide<'a> {
    /// Its value on the y axis (always inside the plotted range).
    pub y: f64,
    /// SVG colour, e.g. `"#d62728"`.
    pub colour: &'a str,
    /// Text written above its right end.
    pub label: &'a str,
}

/// A self-contained SVG chart of several series on shared axes.
pub fn chart_svg(title: &str, x_label: &str, y_label: &str, series: &[ChartSeries<'_>]) -> String {
    chart_svg_with_guides(title, x_label, y_label, series, &[])
}

/// [`chart_svg`] with dashed horizontal reference lines.
pub fn chart_svg_with_guides(
    title: &str,
    x_label: &str,
    y_label: &str,
    series: &[ChartSeries<'_>],
    guides: &[Guide<'_>],
) -> String {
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
    let guides: Vec<&Guide<'_>> = guides.iter().filter(|g| g.y.is_finite()).collect();
    for g in &guides {
        (y0, y1) = (y0.min(g.y), y1.max(g.y));
    }
    if x1 - x0 <= 0.0 {
        x1 = x0 + 1.0;
    }
    let pad = ((y1 - y0) * 0.05).max(y1.abs() * 0.01).max(1e-12);
    y0 -= pad;
    y1 += pad;
    let sx = |x: f64| LEFT + (x - x0) / (x1 - x0) * (W - LEFT - RIGHT);
    let sy = |y: f64| H - BOTTOM - (y - y0) / (y1 - y0) * (H - TOP - BOTTOM);
    let mut svg = svg_open(W, H, W / 2.0, title);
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
    for g in &guides {
        let py = sy(g.y);
        let colour = escape(g.colour);
        let _ = writeln!(
            svg,
            r#"<line x1="{LEFT}" y1="{py:.2}" x2="{:.1}" y2="{py:.2}" stroke="{colour}" stroke-width="1.5" stroke-dasharray="6 4"/><text x="{:.1}" y="{:.2}" text-anchor="end" fill="{colour}">{}</text>"#,
            W - RIGHT,
            W - RIGHT - 4.0,
            py - 5.0,
            escape(g.label)
        );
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

/// Checks that `xml` is well-formed XML as the charts write it: one root
/// element, every tag closed in order, attributes quoted and unique, `<`
/// and `&` escaped in text and attribute values (no DTD or CDATA support).
#[cfg(test)]
pub(crate) fn check_well_formed(xml: &str) -> Result<(), String> {
    fn text(t: &str) -> Result<(), String> {
        if t.contains('<') {
            return Err(format!("unescaped < in {t:?}"));
        }
        for (k, _) in t.match_indices('&') {
            let rest = &t[k + 1..];
            let entity = ["amp;", "lt;", "gt;", "quot;", "apos;", "#"]
                .iter()
                .any(|e| rest.starts_with(e));
            if !entity {
                return Err(format!("unescaped & in {t:?}"));
            }
        }
        Ok(())
    }
    fn name_ok(n: &str) -> bool {
        !n.is_empty()
            && n.chars()
                .all(|c| c.is_ascii_alphanumeric() || matches!(c, '-' | '_' | ':' | '.'))
    }
    let mut stack: Vec<&str> = Vec::new();
    let mut roots = 0;
    let mut rest = xml;
    while let Some(lt) = rest.find('<') {
        let before = &rest[..lt];
        if stack.is_empty() && !before.trim().is_empty() {
            return Err(format!("text outside the root: {before:?}"));
        }
        text(before)?;
        rest = &rest[lt + 1..];
        if let Some(r) = rest.strip_prefix("!--") {
            let end = r.find("-->").ok_or("unclosed comment")?;
            rest = &r[end + 3..];
            continue;
        }
        // The tag ends at the first '>' outside quotes.
        let mut quoted = false;
        let gt = rest
            .char_indices()
            .find(|&(_, c)| {
                if c == '"' {
                    quoted = !quoted;
                }
                c == '>' && !quoted
            })
            .map(|(k, _)| k)
            .ok_or("unclosed tag")?;
        let tag = &rest[..gt];
        rest = &rest[gt + 1..];
        if let Some(name) = tag.strip_prefix('/') {
            match stack.pop() {
                Some(open) if open == name.trim() => continue,
                open => return Err(format!("</{name}> closes {open:?}")),
            }
        }
        let self_closing = tag.ends_with('/');
        let body = tag.trim_end_matches('/');
        let (name, mut attrs) = body.split_once(char::is_whitespace).unwrap_or((body, ""));
        if !name_ok(name) {
            return Err(format!("bad tag name {name:?}"));
        }
        let mut seen: Vec<&str> = Vec::new();
        loop {
            attrs = attrs.trim_start();
            if attrs.is_empty() {
                break;
            }
            let (key, after) = attrs
                .split_once("=\"")
                .ok_or(format!("attribute without a quoted value in <{tag}>"))?;
            let (value, after) = after.split_once('"').ok_or("unclosed attribute value")?;
            if !name_ok(key) || seen.contains(&key) {
                return Err(format!("bad or repeated attribute {key:?} in <{tag}>"));
            }
            text(value)?;
            seen.push(key);
            attrs = after;
        }
        if stack.is_empty() {
            roots += 1;
        }
        if !self_closing {
            stack.push(name);
        }
    }
    if !rest.trim().is_empty() {
        return Err(format!("text after the root: {rest:?}"));
    }
    match (stack.last(), roots) {
        (Some(open), _) => Err(format!("<{open}> never closed")),
        (None, 1) => Ok(()),
        (None, n) => Err(format!("{n} root elements")),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_well_formedness_check_catches_broken_svg() {
        assert!(
            check_well_formed(r#"<svg a="1"><g><rect x="0"/></g><text>a &amp; b</text></svg>"#)
                .is_ok()
        );
        for bad in [
            "<svg><g></svg>",
            "<svg></svg><svg></svg>",
            r#"<svg a="1" a="2"/>"#,
            "<svg a=1/>",
            "<svg><text>a & b</text></svg>",
            "<svg><text>",
            "x<svg/>",
        ] {
            assert!(check_well_formed(bad).is_err(), "{bad:?} passed");
        }
    }

    #[test]
    fn existing_charts_are_well_formed() {
        let svg = line_chart_svg(
            "a <b> & c",
            "t (s)",
            "h (m)",
            &[[0.0, 1.0], [1.0, f64::NAN]],
        );
        check_well_formed(&svg).unwrap_or_else(|e| panic!("{e}\n{svg}"));
    }

    #[test]
    fn pressure_drop_chart_has_the_series_and_a_dashed_mean() {
        let series: Vec<[f64; 2]> = (0..40)
            .map(|k| [0.05 * k as f64, 1200.0 + 30.0 * (k as f64).sin()])
            .collect();
        let svg = pressure_drop_svg("jet", &series, 1203.25);
        check_well_formed(&svg).unwrap_or_else(|e| panic!("{e}\n{svg}"));
        assert!(svg.contains(">jet: pressure drop<"), "{svg}");
        assert!(svg.contains("pressure drop \u{394}p (Pa)"));
        assert!(svg.contains(">t (s)<"));
        assert_eq!(svg.matches("<polyline").count(), 1);
        let points = svg.split("points=\"").nth(1).unwrap_or("");
        assert_eq!(
            points.split('"').next().unwrap_or("").split(' ').count(),
            40
        );
        assert_eq!(svg.matches("stroke-dasharray").count(), 1);
        assert!(svg.contains(">mean 1203 Pa<"), "{svg}");
        // The dashed line sits at the mean, between the curve's extremes.
        let dashed = svg.split("stroke-dasharray").next().unwrap_or("");
        let y: f64 = dashed
            .rsplit("y1=\"")
            .next()
            .and_then(|r| r.split('"').next())
            .and_then(|v| v.parse().ok())
            .unwrap_or(f64::NAN);
        assert!(y > 40.0 && y < 350.0, "dashed line at {y}");
        // A mean outside the data widens the axis to show it; a NaN mean is left out.
        let high = pressure_drop_svg("jet", &series, 5000.0);
        assert!(
            high.contains(">5000<") || high.contains(">5000 Pa<"),
            "{high}"
        );
        let none = pressure_drop_svg("jet", &series, f64::NAN);
        check_well_formed(&none).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(none.matches("stroke-dasharray").count(), 0);
        let empty = pressure_drop_svg("jet", &[], 0.0);
        check_well_formed(&empty).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(empty.matches("stroke-dasharray").count(), 1);
        let csv = pressure_drop_csv(&series);
        assert_eq!(csv.lines().count(), 41);
        assert!(csv.starts_with("t,dp\n"));
    }

    #[test]
    fn significant_digits() {
        assert_eq!(significant(1203.25, 4), "1203");
        assert_eq!(significant(0.012345, 3), "0.0123");
        assert_eq!(significant(-52.5, 4), "-52.50");
        assert_eq!(significant(0.0, 4), "0");
    }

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

    fn names(dir: &Path) -> Vec<String> {
        list(dir)
            .expect("list")
            .into_iter()
            .map(|a| a.name)
            .collect()
    }

    #[test]
    fn artifacts_are_published_whole_or_not_at_all() {
        let root = std::env::temp_dir().join(format!("spout-publish-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&root);
        let dir = root.join("jobs").join("a-job");
        // An earlier attempt's files.
        publish(&dir, |d| {
            std::fs::write(d.join("old.csv"), "t\n")?;
            std::fs::write(d.join("result.json"), "{}")
        })
        .expect("first publish");
        assert_eq!(names(&dir), ["old.csv", "result.json"]);
        // A write that fails part-way leaves the published folder as it was
        // and no staging folder behind.
        let failed = publish(&dir, |d| {
            std::fs::write(d.join("result.json"), "{\"new\": 1}")?;
            std::fs::write(d.join("particles.csv"), "x\n")?;
            Err(io::Error::other("disk full"))
        });
        assert!(failed.is_err());
        assert_eq!(names(&dir), ["old.csv", "result.json"]);
        assert_eq!(
            std::fs::read_to_string(dir.join("result.json"))
                .ok()
                .as_deref(),
            Some("{}")
        );
        let left: Vec<String> = std::fs::read_dir(root.join("jobs"))
            .expect("jobs")
            .filter_map(|e| e.ok()?.file_name().into_string().ok())
            .collect();
        assert_eq!(left, ["a-job"], "no staging folder left");
        // A write that succeeds replaces the earlier attempt's files entirely.
        publish(&dir, |d| {
            std::fs::write(d.join("result.json"), "{\"new\": 2}")
        })
        .expect("second publish");
        assert_eq!(names(&dir), ["result.json"]);
        assert_eq!(
            std::fs::read_to_string(dir.join("result.json"))
                .ok()
                .as_deref(),
            Some("{\"new\": 2}")
        );
        let _ = std::fs::remove_dir_all(&root);
    }
}
