//! Artifacts of the time-averaged fields ([`spout_solver::averaging`]): a
//! CSV table and SVG heat maps with a colour bar, hand-written like the
//! charts of the parent module.
//!
//! The [`Averages`] may come from a stored `result.json`, so nothing here
//! trusts its field lengths: a missing value is drawn and written as no data.

use std::fmt::Write as _;

use spout_solver::averaging::{Averages, Field, MAX_CELLS};

use super::{escape, tick_label, ticks};

/// The columns of [`averages_csv`] after `x,y`.
const CSV_FIELDS: [Field; 6] = [
    Field::SolidsFraction,
    Field::ParticleVx,
    Field::ParticleVy,
    Field::ParticleSpeed,
    Field::GasVx,
    Field::GasVy,
];

/// One row per cell, row-major with x fastest:
/// `x,y,solids_fraction,particle_vx,particle_vy,particle_speed,gas_vx,gas_vy`
/// (cell centre in m, solids fraction −, velocities m/s). A value that is
/// undefined (no particle ever in the cell, no gas) is an empty field.
pub fn averages_csv(averages: &Averages) -> String {
    let mut out = String::from("x,y");
    for field in CSV_FIELDS {
        out.push(',');
        out.push_str(field.name());
    }
    out.push('\n');
    let (nx, ny) = grid(averages);
    for j in 0..ny {
        for i in 0..nx {
            let x = (i as f64 + 0.5) * averages.dx;
            let y = (j as f64 + 0.5) * averages.dy;
            let _ = write!(out, "{x:.6e},{y:.6e}");
            for field in CSV_FIELDS {
                match averages.value(i, j, field) {
                    Some(v) => {
                        let _ = write!(out, ",{v:.6e}");
                    }
                    None => out.push(','),
                }
            }
            out.push('\n');
        }
    }
    out
}

/// The grid's (nx, ny), or (0, 0) for a size no accumulator makes (a
/// corrupt stored record must not exhaust memory).
fn grid(averages: &Averages) -> (usize, usize) {
    let (nx, ny) = (averages.nx, averages.ny);
    if nx > MAX_CELLS || ny > MAX_CELLS {
        (0, 0)
    } else {
        (nx, ny)
    }
}

/// Anchors of the colour map, low to high: dark indigo through blue, teal
/// and green to light yellow (monotonic in lightness, so it reads in grey).
const COLOUR_MAP: [[f64; 3]; 5] = [
    [33.0, 17.0, 81.0],
    [44.0, 90.0, 160.0],
    [33.0, 150.0, 140.0],
    [140.0, 195.0, 75.0],
    [250.0, 230.0, 90.0],
];

/// Fill of a cell with no value.
const NO_DATA: &str = "#d9d9d9";

/// The colour map at `t` in [0, 1] (clamped) as `#rrggbb`.
fn colour(t: f64) -> String {
    let t = if t.is_finite() {
        t.clamp(0.0, 1.0)
    } else {
        0.0
    };
    let f = t * (COLOUR_MAP.len() - 1) as f64;
    let k = (f.floor() as usize).min(COLOUR_MAP.len() - 2);
    let s = f - k as f64;
    let (a, b) = (COLOUR_MAP[k], COLOUR_MAP[k + 1]);
    let c = |n: usize| (a[n] + s * (b[n] - a[n])).round().clamp(0.0, 255.0) as u8;
    format!("#{:02x}{:02x}{:02x}", c(0), c(1), c(2))
}

/// A heat map of `field` over the bed: one `<rect class="cell">` per grid
/// cell (grey where the value is undefined), the bed drawn to scale with x
/// and y axes in m, and a colour bar over the values' range with labelled
/// ticks (`<text class="colour-tick">`) and the label `colour_label`.
pub fn heat_map_svg(title: &str, colour_label: &str, averages: &Averages, field: Field) -> String {
    const LEFT: f64 = 80.0;
    const TOP: f64 = 40.0;
    const BOTTOM: f64 = 50.0;
    const MAX_PLOT_W: f64 = 360.0;
    const MAX_PLOT_H: f64 = 480.0;
    const MIN_PLOT: f64 = 40.0;
    const BAR_GAP: f64 = 30.0;
    const BAR_W: f64 = 18.0;
    const MIN_W: f64 = 480.0;
    let (nx, ny) = grid(averages);
    let finite_positive = |v: f64| v.is_finite() && v > 0.0;
    let (width, height) = if finite_positive(averages.width) && finite_positive(averages.height) {
        (averages.width, averages.height)
    } else {
        (1.0, 1.0)
    };
    // The bed to scale, unless it is so slender that a side would vanish.
    let scale = (MAX_PLOT_W / width).min(MAX_PLOT_H / height);
    let (pw, ph) = (
        (width * scale).max(MIN_PLOT),
        (height * scale).max(MIN_PLOT),
    );
    let bar_x = LEFT + pw + BAR_GAP;
    let w = (bar_x + BAR_W + 80.0).max(MIN_W);
    let h = TOP + ph + BOTTOM;

    let values: Vec<Option<f64>> = (0..ny)
        .flat_map(|j| (0..nx).map(move |i| (i, j)))
        .map(|(i, j)| averages.value(i, j, field).filter(|v| v.is_finite()))
        .collect();
    let (mut lo, mut hi) = values
        .iter()
        .flatten()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
            (lo.min(*v), hi.max(*v))
        });
    if lo > hi {
        (lo, hi) = (0.0, 1.0);
    }
    if hi - lo <= 1e-12 * lo.abs().max(hi.abs()) {
        let pad = (0.01 * lo.abs()).max(1e-12);
        (lo, hi) = (lo - pad, hi + pad);
    }

    let mut svg = super::svg_open(w, h, w / 2.0, title);
    let _ = writeln!(
        svg,
        r#"<defs><linearGradient id="colour-bar" x1="0" y1="1" x2="0" y2="0">"#
    );
    for k in 0..COLOUR_MAP.len() {
        let t = k as f64 / (COLOUR_MAP.len() - 1) as f64;
        let _ = writeln!(svg, r#"<stop offset="{t}" stop-color="{}"/>"#, colour(t));
    }
    let _ = writeln!(svg, "</linearGradient></defs>");

    // Cells: (i, j) spans x in [i·cw, (i+1)·cw] from the left, y upwards.
    let (cw, ch) = (pw / nx.max(1) as f64, ph / ny.max(1) as f64);
    let _ = writeln!(svg, r#"<g shape-rendering="crispEdges">"#);
    for j in 0..ny {
        for i in 0..nx {
            let fill = match values[j * nx + i] {
                Some(v) => colour((v - lo) / (hi - lo)),
                None => NO_DATA.to_string(),
            };
            let _ = writeln!(
                svg,
                r#"<rect class="cell" x="{:.2}" y="{:.2}" width="{:.2}" height="{:.2}" fill="{fill}"/>"#,
                LEFT + i as f64 * cw,
                TOP + ph - (j + 1) as f64 * ch,
                cw,
                ch
            );
        }
    }
    let _ = writeln!(svg, "</g>");
    let _ = writeln!(
        svg,
        r#"<rect x="{LEFT}" y="{TOP}" width="{pw:.2}" height="{ph:.2}" fill="none" stroke="black"/>"#
    );

    // Axes in m.
    let sx = |x: f64| LEFT + x / width * pw;
    let sy = |y: f64| TOP + ph - y / height * ph;
    for x in ticks(0.0, width) {
        let px = sx(x);
        let _ = writeln!(
            svg,
            r#"<line x1="{px:.1}" y1="{:.1}" x2="{px:.1}" y2="{:.1}" stroke="black"/><text x="{px:.1}" y="{:.1}" text-anchor="middle">{}</text>"#,
            TOP + ph,
            TOP + ph + 5.0,
            TOP + ph + 18.0,
            tick_label(x)
        );
    }
    for y in ticks(0.0, height) {
        let py = sy(y);
        let _ = writeln!(
            svg,
            r#"<line x1="{:.1}" y1="{py:.1}" x2="{LEFT}" y2="{py:.1}" stroke="black"/><text x="{:.1}" y="{:.1}" text-anchor="end">{}</text>"#,
            LEFT - 5.0,
            LEFT - 8.0,
            py + 4.0,
            tick_label(y)
        );
    }
    let _ = writeln!(
        svg,
        r#"<text x="{:.1}" y="{}" text-anchor="middle">x (m)</text>"#,
        LEFT + pw / 2.0,
        h - 12.0
    );
    let mid = TOP + ph / 2.0;
    let _ = writeln!(
        svg,
        r#"<text x="18" y="{mid:.1}" text-anchor="middle" transform="rotate(-90 18 {mid:.1})">y (m)</text>"#
    );

    // Colour bar with its ticks and label.
    let _ = writeln!(
        svg,
        r#"<rect x="{bar_x:.1}" y="{TOP}" width="{BAR_W}" height="{ph:.2}" fill="url(#colour-bar)" stroke="black"/>"#
    );
    for v in ticks(lo, hi) {
        let py = TOP + ph - (v - lo) / (hi - lo) * ph;
        let _ = writeln!(
            svg,
            r#"<line x1="{:.1}" y1="{py:.1}" x2="{:.1}" y2="{py:.1}" stroke="black"/><text class="colour-tick" x="{:.1}" y="{:.1}">{}</text>"#,
            bar_x + BAR_W,
            bar_x + BAR_W + 4.0,
            bar_x + BAR_W + 7.0,
            py + 4.0,
            tick_label(v)
        );
    }
    let label_x = bar_x + BAR_W + 66.0;
    let _ = writeln!(
        svg,
        r#"<text x="{label_x:.1}" y="{mid:.1}" text-anchor="middle" transform="rotate(-90 {label_x:.1} {mid:.1})">{}</text>"#,
        escape(colour_label)
    );
    if values.iter().any(Option::is_none) {
        let _ = writeln!(
            svg,
            r#"<rect x="{bar_x:.1}" y="{:.1}" width="10" height="10" fill="{NO_DATA}" stroke="black"/><text x="{:.1}" y="{:.1}">no data</text>"#,
            TOP + ph + 8.0,
            bar_x + 14.0,
            TOP + ph + 17.0
        );
    }
    svg.push_str("</svg>\n");
    svg
}

/// "mean over t = a–b s (n samples)" for the titles.
fn window(averages: &Averages) -> String {
    match (averages.first, averages.end) {
        (Some(a), Some(b)) => format!(
            "mean over t = {}\u{2013}{} s ({} samples)",
            tick_label(a),
            tick_label(b),
            averages.samples
        ),
        _ => "no samples".to_string(),
    }
}

/// Heat map of the time-averaged porosity 1 − φ (−) of the run `name`.
pub fn porosity_svg(name: &str, averages: &Averages) -> String {
    heat_map_svg(
        &format!("{name}: porosity, {}", window(averages)),
        "porosity 1 \u{2212} \u{3c6} (-)",
        averages,
        Field::Porosity,
    )
}

/// Heat map of the time-averaged particle speed (m/s) of the run `name`.
pub fn particle_speed_svg(name: &str, averages: &Averages) -> String {
    heat_map_svg(
        &format!("{name}: particle speed, {}", window(averages)),
        "particle speed |v| (m/s)",
        averages,
        Field::ParticleSpeed,
    )
}

/// Heat map of the time-averaged particle speed (m/s) in the wall layer
/// (the particles at the front and back faces) of the run `name`.
pub fn wall_layer_speed_svg(name: &str, averages: &Averages) -> String {
    heat_map_svg(
        &format!(
            "{name}: particle speed at the front and back faces, {}",
            window(averages)
        ),
        "particle speed |v| (m/s)",
        averages,
        Field::ParticleSpeed,
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::artifacts::check_well_formed;
    use spout_solver::case::Dimension;

    /// A 3 × 4 average over a 0.15 × 0.4 × 0.02 m slab: φ = 0.1·(c + 1),
    /// speed 0.05·c m/s except in the empty cell 5, gas optional.
    fn averages(gas: bool) -> Averages {
        let (nx, ny, w, h) = (3, 4, 0.15, 0.4);
        let n = nx * ny;
        let (dx, dy) = (w / nx as f64, h / ny as f64);
        let speed: Vec<Option<f64>> = (0..n)
            .map(|c| (c != 5).then_some(0.05 * c as f64))
            .collect();
        Averages {
            dimension: Dimension::Slab,
            nx,
            ny,
            width: w,
            height: h,
            depth: 0.02,
            dx,
            dy,
            x: (0..nx).map(|i| (i as f64 + 0.5) * dx).collect(),
            y: (0..ny).map(|j| (j as f64 + 0.5) * dy).collect(),
            start: 0.5,
            first: Some(0.5),
            end: Some(2.0),
            samples: 151,
            gas_samples: if gas { 151 } else { 0 },
            outside: 0,
            solids_fraction: (0..n)
                .map(|c| if c == 5 { 0.0 } else { 0.05 * (c + 1) as f64 })
                .collect(),
            particle_vx: speed.iter().map(|s| s.map(|s| -s)).collect(),
            particle_vy: speed.clone(),
            particle_speed: speed,
            gas_vx: gas.then(|| vec![0.0; n]),
            gas_vy: gas.then(|| (0..n).map(|c| 0.1 * c as f64).collect()),
            halves: None,
        }
    }

    /// The numbers written by the colour-bar tick labels.
    fn colour_ticks(svg: &str) -> Vec<f64> {
        svg.split(r#"class="colour-tick""#)
            .skip(1)
            .filter_map(|rest| {
                let text = rest.split('>').nth(1)?.split('<').next()?;
                text.parse().ok()
            })
            .collect()
    }

    #[test]
    fn csv_has_a_header_and_one_row_per_cell() {
        let a = averages(true);
        let csv = averages_csv(&a);
        let lines: Vec<&str> = csv.lines().collect();
        assert_eq!(
            lines[0],
            "x,y,solids_fraction,particle_vx,particle_vy,particle_speed,gas_vx,gas_vy"
        );
        assert_eq!(lines.len(), 1 + a.nx * a.ny);
        for line in &lines[1..] {
            assert_eq!(line.split(',').count(), 8, "{line}");
        }
        // Row-major, x fastest: row 1 is cell (0, 0), row 2 cell (1, 0).
        let cell = |k: usize| -> Vec<&str> { lines[1 + k].split(',').collect() };
        let first: Vec<f64> = cell(0)[..2].iter().map(|v| v.parse().unwrap()).collect();
        assert!((first[0] - 0.025).abs() < 1e-9 && (first[1] - 0.05).abs() < 1e-9);
        let second: f64 = cell(1)[0].parse().unwrap();
        assert!((second - 0.075).abs() < 1e-9);
        // The empty cell has a solids fraction of 0 and no velocities.
        assert_eq!(cell(5)[2].parse::<f64>().unwrap(), 0.0);
        assert_eq!(&cell(5)[3..6], ["", "", ""]);
        assert!((cell(7)[7].parse::<f64>().unwrap() - 0.7).abs() < 1e-9);
        // Without gas the gas columns are empty.
        let dry = averages_csv(&averages(false));
        assert!(dry.lines().skip(1).all(|l| l.ends_with(",,")), "{dry}");
    }

    #[test]
    fn speed_heat_map_is_well_formed_with_a_rect_per_cell_and_a_ticked_colour_bar() {
        let a = averages(false);
        let svg = particle_speed_svg("spout <A&B>", &a);
        check_well_formed(&svg).unwrap_or_else(|e| panic!("{e}\n{svg}"));
        assert!(
            svg.contains(
                "spout &lt;A&amp;B&gt;: particle speed, mean over t = 0.5\u{2013}2 s (151 samples)"
            ),
            "{svg}"
        );
        assert_eq!(svg.matches(r#"class="cell""#).count(), 12);
        assert_eq!(
            svg.matches(&format!(r#"fill="{NO_DATA}""#)).count(),
            2,
            "the empty cell and the legend"
        );
        assert!(svg.contains("no data"));
        assert!(svg.contains("particle speed |v| (m/s)"));
        assert!(svg.contains(">x (m)<") && svg.contains(">y (m)<"));
        // Speeds span 0..0.55 m/s: ticks inside, several of them, increasing.
        let t = colour_ticks(&svg);
        assert!(t.len() >= 3, "{t:?}");
        assert!(t.windows(2).all(|w| w[0] < w[1]), "{t:?}");
        assert!(t[0] >= 0.0 && *t.last().unwrap() <= 0.55 + 1e-12, "{t:?}");
        // The lowest and highest speed get the ends of the colour map.
        assert!(svg.contains(&format!(r#"fill="{}""#, colour(0.0))));
        assert!(svg.contains(&format!(r#"fill="{}""#, colour(1.0))));
    }

    #[test]
    fn porosity_heat_map_shows_one_minus_the_solids_fraction() {
        let a = averages(true);
        let svg = porosity_svg("bed", &a);
        check_well_formed(&svg).unwrap_or_else(|e| panic!("{e}\n{svg}"));
        assert!(svg.contains("bed: porosity, mean over t"));
        assert_eq!(svg.matches(r#"class="cell""#).count(), 12);
        assert!(!svg.contains("no data"), "porosity is defined everywhere");
        // Porosity spans 1 − 0.6 = 0.4 .. 1 (the empty cell).
        let t = colour_ticks(&svg);
        assert!(t.len() >= 3, "{t:?}");
        assert!(
            t[0] >= 0.4 - 1e-12 && *t.last().unwrap() <= 1.0 + 1e-12,
            "{t:?}"
        );
    }

    #[test]
    fn heat_maps_survive_malformed_stored_averages() {
        let mut a = averages(true);
        a.particle_speed.truncate(4);
        a.solids_fraction.clear();
        a.width = f64::NAN;
        for svg in [
            particle_speed_svg("x", &a),
            porosity_svg("x", &a),
            wall_layer_speed_svg("x", &a),
        ] {
            check_well_formed(&svg).unwrap_or_else(|e| panic!("{e}\n{svg}"));
            assert_eq!(svg.matches(r#"class="cell""#).count(), 12);
        }
        assert_eq!(averages_csv(&a).lines().count(), 13);
        let uniform = Averages {
            particle_speed: vec![Some(0.2); 12],
            ..averages(false)
        };
        let svg = particle_speed_svg("u", &uniform);
        check_well_formed(&svg).unwrap_or_else(|e| panic!("{e}\n{svg}"));
        let empty = Averages {
            nx: 0,
            ..averages(false)
        };
        check_well_formed(&particle_speed_svg("e", &empty)).unwrap();
        assert_eq!(averages_csv(&empty).lines().count(), 1);
        let huge = Averages {
            nx: usize::MAX,
            ny: usize::MAX,
            ..averages(false)
        };
        assert_eq!(averages_csv(&huge).lines().count(), 1);
        let svg = porosity_svg("h", &huge);
        assert_eq!(svg.matches(r#"class="cell""#).count(), 0);
    }

    #[test]
    fn the_colour_map_runs_from_dark_to_light() {
        let lightness = |t: f64| {
            let c = colour(t);
            let v = |k: usize| u8::from_str_radix(&c[1 + 2 * k..3 + 2 * k], 16).unwrap() as f64;
            0.299 * v(0) + 0.587 * v(1) + 0.114 * v(2)
        };
        let l: Vec<f64> = (0..=20).map(|k| lightness(k as f64 / 20.0)).collect();
        assert!(l.windows(2).all(|w| w[0] < w[1]), "{l:?}");
        assert_eq!(colour(-1.0), colour(0.0));
        assert_eq!(colour(f64::NAN), colour(0.0));
        assert_eq!(colour(2.0), colour(1.0));
    }
}
