//! Mixing studies: `spout correlate` (fit the mixing correlation to a sweep
//! table) and `spout design` (its inverse use). See docs/mixing.md.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use spout_server::artifacts::{ChartSeries, chart_svg};
use spout_solver::mixing::{Correlation, SweepRow, fit_correlation};

/// The columns `spout correlate` reads (any order; other columns are ignored).
const COLUMNS: [&str; 5] = ["rho_star", "d_star", "u_star", "ar", "me"];

/// Parses a sweep table: a header naming at least [`COLUMNS`], then one row
/// per case. Blank lines and lines starting with `#` are skipped, and so
/// are rows whose `me` cell is empty (a run whose M(t) fit did not converge,
/// or that failed, as `spout sweep` writes them); their number is returned
/// with the rows.
pub fn read_sweep_csv(text: &str) -> Result<(Vec<SweepRow>, usize)> {
    let mut lines = text
        .lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty() && !l.trim_start().starts_with('#'));
    let (_, header) = lines.next().context("the table is empty: no header line")?;
    let names: Vec<&str> = header.split(',').map(str::trim).collect();
    let mut index = [0usize; 5];
    for (k, col) in COLUMNS.iter().enumerate() {
        index[k] = names
            .iter()
            .position(|n| n == col)
            .with_context(|| format!("the header has no column {col:?} (need {COLUMNS:?})"))?;
    }
    let mut rows = Vec::new();
    let mut skipped = 0;
    for (line_no, line) in lines {
        let cells: Vec<&str> = line.split(',').map(str::trim).collect();
        if cells.get(index[4]).is_some_and(|me| me.is_empty()) {
            skipped += 1;
            continue;
        }
        let mut v = [0.0f64; 5];
        for (k, &i) in index.iter().enumerate() {
            let cell = cells
                .get(i)
                .with_context(|| format!("line {}: no value for {}", line_no + 1, COLUMNS[k]))?;
            v[k] = cell.parse().with_context(|| {
                format!(
                    "line {}: {}: {cell:?} is not a number",
                    line_no + 1,
                    COLUMNS[k]
                )
            })?;
        }
        rows.push(SweepRow {
            rho_star: v[0],
            d_star: v[1],
            u_star: v[2],
            ar: v[3],
            me: v[4],
        });
    }
    Ok((rows, skipped))
}

/// Parity chart: predicted against observed Me, with the line y = x.
pub fn parity_svg(correlation: &Correlation, rows: &[SweepRow]) -> String {
    let points: Vec<[f64; 2]> = rows
        .iter()
        .map(|r| {
            [
                r.me,
                correlation.predict(r.rho_star, r.d_star, r.u_star, r.ar),
            ]
        })
        .collect();
    let lo = points
        .iter()
        .flatten()
        .copied()
        .fold(f64::INFINITY, f64::min);
    let hi = points
        .iter()
        .flatten()
        .copied()
        .fold(f64::NEG_INFINITY, f64::max);
    let diagonal = [[lo, lo], [hi, hi]];
    chart_svg(
        &format!("Mixing correlation: parity (R² = {:.4})", correlation.r2),
        "Me observed (-)",
        "Me predicted (-)",
        &[
            ChartSeries {
                points: &diagonal,
                colour: "#999999",
                markers: false,
            },
            ChartSeries {
                points: &points,
                colour: "#1f77b4",
                markers: true,
            },
        ],
    )
}

/// `spout correlate SWEEP.csv --out DIR`.
pub fn correlate(table: &Path, out: &Path) -> Result<()> {
    let text =
        std::fs::read_to_string(table).with_context(|| format!("reading {}", table.display()))?;
    let (rows, skipped) =
        read_sweep_csv(&text).with_context(|| format!("reading {}", table.display()))?;
    if skipped > 0 {
        eprintln!("skipped {skipped} rows without an Me (fit not converged or run failed)");
    }
    let fit = fit_correlation(&rows).context("fitting the correlation")?;
    let (p, se) = (fit.parameters, fit.std_err);
    println!("{}", fit.form);
    for (name, v, e) in [
        ("a", p.a, se.a),
        ("b", p.b, se.b),
        ("c", p.c, se.c),
        ("e", p.e, se.e),
        ("g", p.g, se.g),
    ] {
        println!("  {name} = {v:.5} ± {e:.5}");
    }
    println!(
        "  R² = {:.5}, residual std = {:.5}, {} rows",
        fit.r2, fit.residual_std, fit.rows
    );
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let json_path = out.join("correlation.json");
    std::fs::write(&json_path, serde_json::to_string_pretty(&fit)? + "\n")
        .with_context(|| format!("writing {}", json_path.display()))?;
    let svg_path = out.join("parity.svg");
    std::fs::write(&svg_path, parity_svg(&fit, &rows))
        .with_context(|| format!("writing {}", svg_path.display()))?;
    eprintln!("wrote {} and {}", json_path.display(), svg_path.display());
    Ok(())
}

/// Arguments of `spout design`.
#[derive(clap::Args)]
pub struct DesignArgs {
    /// Target equilibrium Lacey index, in (0, 1].
    #[arg(long)]
    pub target_me: f64,
    /// correlation.json written by `spout correlate`.
    #[arg(long)]
    pub correlation: PathBuf,
    /// Diameter ratio d_jetsam/d_flotsam.
    #[arg(long)]
    pub d_star: f64,
    /// Gas velocity over minimum fluidization velocity (> 1).
    #[arg(long)]
    pub u_star: f64,
    /// Aspect ratio static bed height / bed width.
    #[arg(long)]
    pub ar: f64,
    /// Density ratio at which to give the AR range (default: the largest rho* found).
    #[arg(long)]
    pub rho_star: Option<f64>,
    /// Print the design as JSON.
    #[arg(long)]
    pub json: bool,
}

/// `spout design --target-me … --correlation FILE --d-star … --u-star … --ar …`.
pub fn design(args: &DesignArgs) -> Result<()> {
    let path = &args.correlation;
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let correlation: Correlation = serde_json::from_str(&text)
        .with_context(|| format!("{} is not a correlation.json", path.display()))?;
    let d = correlation
        .design(
            args.target_me,
            args.d_star,
            args.u_star,
            args.ar,
            args.rho_star,
        )
        .context("inverse design")?;
    if args.json {
        println!("{}", serde_json::to_string_pretty(&d)?);
        return Ok(());
    }
    let bound = |v: Option<f64>| v.map_or("unbounded".to_string(), |v| format!("{v:.4}"));
    let interval = |min: Option<f64>, max: Option<f64>| match (min, max) {
        (None, Some(hi)) => format!("AR <= {hi:.4}"),
        (Some(lo), None) => format!("AR >= {lo:.4}"),
        (Some(lo), Some(hi)) => format!("{lo:.4} <= AR <= {hi:.4}"),
        (None, None) => "every AR".to_string(),
    };
    println!(
        "target Me = {} at d* = {}, u* = {}, AR = {}",
        args.target_me, args.d_star, args.u_star, args.ar
    );
    if d.rho_star.none {
        bail!("no density ratio reaches Me = {} here", args.target_me);
    }
    match d.rho_star.max {
        Some(rho) => println!(
            "  largest rho* reaching the target: {rho:.4} (predicted Me {:.4})",
            d.predicted_me_at_rho_star_max.unwrap_or(f64::NAN)
        ),
        None => println!(
            "  Me rises with rho* in this correlation: every rho* >= {} reaches the target",
            bound(d.rho_star.min)
        ),
    }
    if d.ar.none {
        println!("  no aspect ratio reaches the target");
    } else {
        println!(
            "  at rho* = {:.4}, the aspect ratios reaching the target: {}",
            d.ar_at_rho_star,
            interval(d.ar.min, d.ar.max)
        );
    }
    if !d.within_data {
        println!("  warning: outside the range of the fitted sweep (an extrapolation)");
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_sweep_table_is_read_by_column_name() {
        let (rows, skipped) = read_sweep_csv(
            "# a sweep\nseed,me,ar,u_star,d_star,rho_star\n1,0.8,1,2,1.5,2.5\n\n2,,1,2,1.5,2.5\n",
        )
        .expect("reads");
        assert_eq!(skipped, 1);
        assert_eq!(
            rows,
            [SweepRow {
                rho_star: 2.5,
                d_star: 1.5,
                u_star: 2.0,
                ar: 1.0,
                me: 0.8
            }]
        );
        assert!(read_sweep_csv("rho_star,d_star,u_star,ar\n1,1,2,1\n").is_err());
        let err = read_sweep_csv("rho_star,d_star,u_star,ar,me\n1,1,x,1,0.5\n").expect_err("bad");
        assert!(format!("{err:#}").contains("u_star"), "{err:#}");
    }
}
