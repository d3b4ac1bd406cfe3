//! Mixing studies: `spout correlate` (fit the mixing correlation to a sweep
//! table) and `spout design` (its inverse use). See docs/mixing.md.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use nalgebra::{DMatrix, DVector};
use serde::{Deserialize, Serialize};
use spout_server::artifacts::{ChartSeries, chart_svg};
use spout_solver::mixing::{
    Correlation, DataRanges, SeparableForm, SweepRow, design_separable, fit_correlation,
};

/// The correlation form `spout correlate` fits.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum CorrelationForm {
    /// Me = a·ρ*^b·d*^c·AR^e·(1 − exp(−g·(u* − 1))) by Levenberg–Marquardt
    /// (`correlation.json`, `parity.svg`; what `spout design` reads).
    #[default]
    Saturating,
    /// Me = a·ρ*^b·d*^c·AR^e·(u* − 1)^f by linear least squares in logs
    /// (`correlation_power.json`, `parity_power.svg`): the limit of the
    /// saturating form for small g·(u* − 1) generalised to any power, for
    /// data whose Me does not level off with u*.
    Power,
}

/// [`CorrelationForm::Power`] as written to `correlation_power.json`.
pub const POWER_FORM: &str = "Me = a * rho_star^b * d_star^c * ar^e * (u_star - 1)^f";

/// Parameters of [`POWER_FORM`] (all −).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PowerParams {
    pub a: f64,
    pub b: f64,
    pub c: f64,
    pub e: f64,
    pub f: f64,
}

impl PowerParams {
    /// Me predicted for (ρ*, d*, u*, AR), −.
    pub fn predict(&self, rho_star: f64, d_star: f64, u_star: f64, ar: f64) -> f64 {
        self.a
            * rho_star.powf(self.b)
            * d_star.powf(self.c)
            * ar.powf(self.e)
            * (u_star - 1.0).powf(self.f)
    }
}

/// A fitted [`POWER_FORM`] (`correlation_power.json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PowerCorrelation {
    pub form: String,
    pub parameters: PowerParams,
    /// Standard errors: of b, c, e, f from s²(XᵀX)⁻¹ of the log fit; of a
    /// by the delta method, a·se(ln a).
    pub std_err: PowerParams,
    /// R² of Me itself, 1 − Σ(Me − Me_pred)²/Σ(Me − mean)², −.
    pub r2: f64,
    /// R² of the fitted ln Me, −.
    pub r2_log: f64,
    /// Residual standard deviation of ln Me (≈ relative error of Me), −.
    pub residual_std_log: f64,
    pub rows: usize,
    /// The fitted rows' ranges (for `spout design`'s extrapolation warning;
    /// absent in files written before it was added).
    #[serde(default)]
    pub ranges: Option<DataRanges>,
}

/// [min, max] of the values.
fn span(values: impl Iterator<Item = f64>) -> [f64; 2] {
    values.fold([f64::INFINITY, f64::NEG_INFINITY], |[lo, hi], v| {
        [lo.min(v), hi.max(v)]
    })
}

/// Fits [`POWER_FORM`] by ordinary least squares of ln Me on
/// [1, ln ρ*, ln d*, ln AR, ln(u* − 1)] (the usual way to fit a power-law
/// correlation: it weights relative errors). Needs rows with ρ*, d*, AR,
/// Me > 0 and u* > 1, more than 5 of them, and each group varying.
pub fn fit_power(rows: &[SweepRow]) -> Result<PowerCorrelation> {
    for (i, r) in rows.iter().enumerate() {
        let ok = [r.rho_star, r.d_star, r.ar, r.me, r.u_star - 1.0]
            .iter()
            .all(|v| v.is_finite() && *v > 0.0);
        if !ok {
            bail!(
                "row {}: need rho_star, d_star, ar, me > 0 and u_star > 1, got {r:?}",
                i + 1
            );
        }
    }
    let n = rows.len();
    if n <= 5 {
        bail!("{n} rows cannot determine 5 parameters (need at least 6)");
    }
    let x = DMatrix::from_fn(n, 5, |i, k| {
        let r = &rows[i];
        match k {
            0 => 1.0,
            1 => r.rho_star.ln(),
            2 => r.d_star.ln(),
            3 => r.ar.ln(),
            _ => (r.u_star - 1.0).ln(),
        }
    });
    let y = DVector::from_fn(n, |i, _| rows[i].me.ln());
    let xtx = x.transpose() * &x;
    let inv = xtx.try_inverse().context(
        "the groups are not independent over the rows (a constant or collinear column): \
         vary each of rho_star, d_star, u_star, ar",
    )?;
    let beta = &inv * (x.transpose() * &y);
    let fitted = &x * &beta;
    let ssr_log: f64 = (&y - &fitted).iter().map(|v| v * v).sum();
    let mean_log = y.mean();
    let sst_log: f64 = y.iter().map(|v| (v - mean_log).powi(2)).sum();
    let s2 = ssr_log / (n - 5) as f64;
    let se: Vec<f64> = (0..5).map(|k| (s2 * inv[(k, k)]).sqrt()).collect();
    let a = beta[0].exp();
    let parameters = PowerParams {
        a,
        b: beta[1],
        c: beta[2],
        e: beta[3],
        f: beta[4],
    };
    let me_mean = rows.iter().map(|r| r.me).sum::<f64>() / n as f64;
    let (mut ssr, mut sst) = (0.0, 0.0);
    for r in rows {
        ssr += (parameters.predict(r.rho_star, r.d_star, r.u_star, r.ar) - r.me).powi(2);
        sst += (r.me - me_mean).powi(2);
    }
    Ok(PowerCorrelation {
        form: POWER_FORM.to_string(),
        parameters,
        std_err: PowerParams {
            a: a * se[0],
            b: se[1],
            c: se[2],
            e: se[3],
            f: se[4],
        },
        r2: 1.0 - ssr / sst,
        r2_log: 1.0 - ssr_log / sst_log,
        ranges: Some(DataRanges {
            rho_star: span(rows.iter().map(|r| r.rho_star)),
            d_star: span(rows.iter().map(|r| r.d_star)),
            u_star: span(rows.iter().map(|r| r.u_star)),
            ar: span(rows.iter().map(|r| r.ar)),
            me: span(rows.iter().map(|r| r.me)),
        }),
        residual_std_log: s2.sqrt(),
        rows: n,
    })
}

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
    parity_chart(&points, correlation.r2)
}

/// Parity chart of (observed, predicted) Me points, with the line y = x.
fn parity_chart(points: &[[f64; 2]], r2: f64) -> String {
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
        &format!("Mixing correlation: parity (R² = {r2:.4})"),
        "Me observed (-)",
        "Me predicted (-)",
        &[
            ChartSeries {
                points: &diagonal,
                colour: "#999999",
                markers: false,
            },
            ChartSeries {
                points,
                colour: "#1f77b4",
                markers: true,
            },
        ],
    )
}

/// `spout correlate SWEEP.csv --out DIR [--form saturating|power]`.
pub fn correlate(table: &Path, out: &Path, form: CorrelationForm) -> Result<()> {
    let text =
        std::fs::read_to_string(table).with_context(|| format!("reading {}", table.display()))?;
    let (rows, skipped) =
        read_sweep_csv(&text).with_context(|| format!("reading {}", table.display()))?;
    if skipped > 0 {
        eprintln!("skipped {skipped} rows without an Me (fit not converged or run failed)");
    }
    if form == CorrelationForm::Power {
        return correlate_power(&rows, out);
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
    write_fit(
        out,
        ("correlation.json", &serde_json::to_string_pretty(&fit)?),
        ("parity.svg", &parity_svg(&fit, &rows)),
    )
}

/// Writes a fit's JSON and its parity chart into `out` (created if missing).
fn write_fit(
    out: &Path,
    (json_name, json): (&str, &str),
    (svg_name, svg): (&str, &str),
) -> Result<()> {
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let json_path = out.join(json_name);
    std::fs::write(&json_path, format!("{json}\n"))
        .with_context(|| format!("writing {}", json_path.display()))?;
    let svg_path = out.join(svg_name);
    std::fs::write(&svg_path, svg).with_context(|| format!("writing {}", svg_path.display()))?;
    eprintln!("wrote {} and {}", json_path.display(), svg_path.display());
    Ok(())
}

fn correlate_power(rows: &[SweepRow], out: &Path) -> Result<()> {
    let fit = fit_power(rows).context("fitting the power-law correlation")?;
    let (p, se) = (fit.parameters, fit.std_err);
    println!("{}", fit.form);
    for (name, v, e) in [
        ("a", p.a, se.a),
        ("b", p.b, se.b),
        ("c", p.c, se.c),
        ("e", p.e, se.e),
        ("f", p.f, se.f),
    ] {
        println!("  {name} = {v:.5} ± {e:.5}");
    }
    println!(
        "  R² = {:.5} (of ln Me: {:.5}), residual std of ln Me = {:.5}, {} rows",
        fit.r2, fit.r2_log, fit.residual_std_log, fit.rows
    );
    let points: Vec<[f64; 2]> = rows
        .iter()
        .map(|r| [r.me, p.predict(r.rho_star, r.d_star, r.u_star, r.ar)])
        .collect();
    write_fit(
        out,
        (
            "correlation_power.json",
            &serde_json::to_string_pretty(&fit)?,
        ),
        ("parity_power.svg", &parity_chart(&points, fit.r2)),
    )
}

/// Arguments of `spout design`.
#[derive(clap::Args)]
pub struct DesignArgs {
    /// Target equilibrium Lacey index, in (0, 1].
    #[arg(long)]
    pub target_me: f64,
    /// correlation.json or correlation_power.json written by `spout correlate`.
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

/// The inverse design of a power-law correlation (separable in ρ* and AR
/// like the saturating form, so the same closed-form roots apply).
pub fn power_design(
    power: &PowerCorrelation,
    args: &DesignArgs,
) -> Result<spout_solver::mixing::Design, spout_solver::mixing::MixingError> {
    let p = power.parameters;
    design_separable(
        &SeparableForm {
            predict: &|r, d, u, a| p.predict(r, d, u, a),
            rho_exponent: p.b,
            ar_exponent: p.e,
            ranges: power.ranges.as_ref(),
        },
        args.target_me,
        args.d_star,
        args.u_star,
        args.ar,
        args.rho_star,
    )
}

/// `spout design --target-me … --correlation FILE --d-star … --u-star … --ar …`.
pub fn design(args: &DesignArgs) -> Result<()> {
    let path = &args.correlation;
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    // Either form: correlation.json (saturating) or correlation_power.json.
    let d = match serde_json::from_str::<Correlation>(&text) {
        Ok(correlation) => correlation.design(
            args.target_me,
            args.d_star,
            args.u_star,
            args.ar,
            args.rho_star,
        ),
        Err(saturating) => {
            let power: PowerCorrelation = serde_json::from_str(&text).with_context(|| {
                format!(
                    "{} is neither a correlation.json ({saturating}) nor a \
                     correlation_power.json",
                    path.display()
                )
            })?;
            power_design(&power, args)
        }
    }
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

    #[test]
    fn the_power_law_fit_recovers_known_parameters() {
        let truth = PowerParams {
            a: 0.6,
            b: -0.7,
            c: -1.2,
            e: 0.4,
            f: 0.8,
        };
        // A 3 x 3 x 3 x 3 grid with a deterministic +-1% ripple (relative).
        let mut rows = Vec::new();
        let mut k = 0;
        for rho_star in [1.0, 1.5, 3.0] {
            for d_star in [0.8, 1.0, 1.5] {
                for u_star in [1.5, 2.0, 3.0] {
                    for ar in [0.4, 0.7, 1.0] {
                        let ripple = 1.0 + 0.01 * (k as f64 * 2.4).sin();
                        k += 1;
                        let me = truth.predict(rho_star, d_star, u_star, ar) * ripple;
                        rows.push(SweepRow {
                            rho_star,
                            d_star,
                            u_star,
                            ar,
                            me,
                        });
                    }
                }
            }
        }
        let fit = fit_power(&rows).expect("fits");
        let p = fit.parameters;
        for (got, want) in [
            (p.a, truth.a),
            (p.b, truth.b),
            (p.c, truth.c),
            (p.e, truth.e),
            (p.f, truth.f),
        ] {
            assert!((got - want).abs() < 0.02 * want.abs(), "{got} vs {want}");
        }
        assert!(fit.r2 > 0.99 && fit.r2_log > 0.99, "{fit:?}");
        // The ripple's std (about 0.7%) is what the log residual shows.
        assert!(fit.residual_std_log > 0.003 && fit.residual_std_log < 0.012);
        assert!(fit.std_err.b > 0.0 && fit.std_err.b < 0.02);
        // A constant column is refused.
        let flat: Vec<SweepRow> = rows.iter().map(|r| SweepRow { ar: 1.0, ..*r }).collect();
        assert!(fit_power(&flat).is_err());

        // The inverse design on the fitted power law (issue 4, test 3's
        // criterion): the largest rho* predicts the target within 0.005,
        // and the AR bound does too; the file round-trips through JSON.
        let text = serde_json::to_string(&fit).expect("serializes");
        let back: PowerCorrelation = serde_json::from_str(&text).expect("reads back");
        let args = DesignArgs {
            target_me: 0.5,
            correlation: PathBuf::new(),
            d_star: 1.0,
            u_star: 2.0,
            ar: 0.7,
            rho_star: None,
            json: true,
        };
        let d = power_design(&back, &args).expect("designs");
        let rho = d.rho_star.max.expect("b < 0: a largest rho*");
        let me = back.parameters.predict(rho, 1.0, 2.0, 0.7);
        assert!((me - 0.5).abs() < 0.005, "Me at rho* {rho} = {me}");
        let ar_min = d.ar.min.expect("e > 0: a smallest AR");
        let me = back.parameters.predict(d.ar_at_rho_star, 1.0, 2.0, ar_min);
        assert!((me - 0.5).abs() < 0.005, "Me at AR {ar_min} = {me}");
        assert!(d.within_data, "{d:?}");
    }
}
