//! Where the spout is at each sample: its centre line at the comparison's
//! heights, and from that series how far the spout swings sideways.
//!
//! The centre at height y: the mean x of the particles whose centres lie
//! within ±[`BAND_M`] of y and within ±[`crate::yue2020::SPOUT_REGION_MM`]
//! of the bed's centre line, weighted by their upward velocity (particles
//! moving down or at rest weigh nothing: the annulus drops out), in mm
//! from the centre line; `None` when no particle there moves up. The swing
//! is the standard deviation of that centre over the samples, mm: a spout
//! whose position has a spread σ_c blurs its own time-averaged profile by a
//! Gaussian of about σ_c (profile_blur's diagnosis measures the blur the
//! measurement needs beyond the simulated one).
//!
//! How slowly the spout moves decides how long a window the halves check
//! needs: from the same series the integral time scale τ of the centre
//! line ([`integral_time_scale`]) gives the expected difference of the mean
//! centre lines of a window's two halves ([`halves_lean_sd`]) and the window
//! that brings it down to [`LEAN_BAR_MM`].
//!
//! The run appends one line per sample and height to
//! `RUN_DIR/spout_centre.csv` (`t_s,h_over_h0,centre_mm`, empty centre for
//! `None`); a resumed run re-records the samples after its checkpoint, so
//! the reader keeps the last line of each (t, height).

use std::collections::BTreeMap;
use std::fmt::Write as _;

use anyhow::{Context, Result, bail};
use nalgebra::Vector3;

/// Half-height of the band of particles at one height, m (one particle
/// diameter of the Yue bed, 2.5 mm, each side).
pub const BAND_M: f64 = 0.0025;
/// The difference of the two halves' mean centre lines the window is sized
/// for, mm. In the half-depth Yue bed a shift of 1 mm between the halves
/// parts their speed profiles by about 6–9% (relative L1; the 30-s run's
/// halves at H/H0 0.30–0.80: shifts of 2.0–2.8 mm for 12–21%), so a window
/// whose expected shift is 1 mm is about the shortest that passes the 10%
/// halves check by design rather than by luck.
pub const LEAN_BAR_MM: f64 = 1.0;
/// The file the run appends to, in RUN_DIR.
pub const SPOUT_CENTRE: &str = "spout_centre.csv";
/// Its header.
pub const HEADER: &str = "t_s,h_over_h0,centre_mm";

/// The upward-velocity-weighted mean x (mm from the centre line of a bed
/// `width` m wide) of the particles within ±`band` m of height `y` and
/// within ±`region_mm` of the centre line.
pub fn centre(
    position: &[Vector3<f64>],
    velocity: &[Vector3<f64>],
    width: f64,
    y: f64,
    band: f64,
    region_mm: f64,
) -> Option<f64> {
    let (mut sum_w, mut sum_wx) = (0.0, 0.0);
    for (p, v) in position.iter().zip(velocity) {
        let x_mm = (p.x - 0.5 * width) * 1e3;
        if (p.y - y).abs() <= band && x_mm.abs() <= region_mm && v.y > 0.0 {
            sum_w += v.y;
            sum_wx += v.y * x_mm;
        }
    }
    (sum_w > 0.0).then(|| sum_wx / sum_w)
}

/// The lines of one sample: `t_s,h_over_h0,centre_mm` per height.
pub fn lines(t: f64, centres: &[(f64, Option<f64>)]) -> String {
    let mut s = String::new();
    for (ratio, c) in centres {
        let _ = writeln!(
            s,
            "{t:.6},{ratio:.2},{}",
            c.map_or(String::new(), |c| format!("{c:.4}"))
        );
    }
    s
}

/// The recorded centres by height (H/H0 in hundredths) and time (µs): the
/// last line of each (t, height) wins.
pub type Record = BTreeMap<u32, BTreeMap<i64, Option<f64>>>;

/// Reads a `spout_centre.csv`.
pub fn parse(text: &str) -> Result<Record> {
    let mut record = Record::new();
    for (n, line) in text.lines().enumerate() {
        if n == 0 || line.trim().is_empty() {
            continue;
        }
        let f: Vec<&str> = line.split(',').collect();
        if f.len() != 3 {
            bail!(
                "spout centre line {}: expected 3 fields, got {line:?}",
                n + 1
            );
        }
        let t: f64 = f[0]
            .parse()
            .with_context(|| format!("spout centre line {}: time", n + 1))?;
        let ratio: f64 = f[1]
            .parse()
            .with_context(|| format!("spout centre line {}: height", n + 1))?;
        let centre = if f[2].is_empty() {
            None
        } else {
            Some(
                f[2].parse::<f64>()
                    .with_context(|| format!("spout centre line {}: centre", n + 1))?,
            )
        };
        record
            .entry((ratio * 100.0).round() as u32)
            .or_default()
            .insert((t * 1e6).round() as i64, centre);
    }
    Ok(record)
}

/// The swing at one height.
#[derive(Debug, Clone, PartialEq)]
pub struct Swing {
    /// H/H0, −.
    pub ratio: f64,
    /// First and last sample time, s.
    pub first: f64,
    pub last: f64,
    /// Samples with a centre.
    pub samples: usize,
    /// Mean centre, mm from the centre line.
    pub mean_mm: f64,
    /// Sample standard deviation of the centre, mm.
    pub sd_mm: f64,
    /// Integral time scale of the centre line, s ([`integral_time_scale`];
    /// `None` for a series too short to tell).
    pub time_scale_s: Option<f64>,
    /// Expected (standard deviation of the) difference of the mean centre
    /// lines of the window's two halves, mm ([`halves_lean_sd`]).
    pub halves_lean_sd_mm: Option<f64>,
    /// The window whose halves' expected difference is [`LEAN_BAR_MM`], s.
    pub window_for_bar_s: Option<f64>,
}

/// Integral time scale of a sampled series, s: Taylor's (1922)
/// τ = ∫₀^∞ ρ(t) dt of the autocorrelation ρ, as the trapezoidal sum
/// Δt·(½ + Σ ρ_k) over the sample autocorrelations ρ_k at lags k ≥ 1 up to
/// the first lag where ρ_k ≤ 0 (the usual truncation of measured
/// correlations; at most a quarter of the series). `series` is in time
/// order with a constant interval `dt` (s); `None` entries are missing
/// samples (pairs with one count for nothing). For white noise τ = Δt/2;
/// for a first-order process with correlation time T, τ = T. `None` for
/// fewer than 8 values or no variance.
pub fn integral_time_scale(series: &[Option<f64>], dt: f64) -> Option<f64> {
    let present: Vec<f64> = series.iter().flatten().copied().collect();
    if present.len() < 8 || dt.is_nan() || dt <= 0.0 {
        return None;
    }
    let mean = present.iter().sum::<f64>() / present.len() as f64;
    let var = present.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / present.len() as f64;
    if var.is_nan() || var <= 0.0 {
        return None;
    }
    let d: Vec<Option<f64>> = series.iter().map(|c| c.map(|c| c - mean)).collect();
    let mut sum = 0.5;
    for lag in 1..=series.len() / 4 {
        let (mut s, mut n) = (0.0, 0usize);
        for (a, b) in d.iter().zip(&d[lag..]) {
            if let (Some(a), Some(b)) = (a, b) {
                s += a * b;
                n += 1;
            }
        }
        if n == 0 {
            break;
        }
        let rho = s / n as f64 / var;
        if rho <= 0.0 {
            break;
        }
        sum += rho;
    }
    Some(sum * dt)
}

/// Expected difference of the two halves' mean centre lines of a window of
/// `window_s` s, mm: the mean of a stationary series of standard deviation
/// σ (mm) and integral time scale τ (s) over a span D ≫ τ has the variance
/// σ²·2τ/D, so two halves of D = T/2 differ with a standard
/// deviation σ·√(8τ/T) (the averaging-time rule of Tennekes and Lumley,
/// 1972, §6.4). The window for a difference δ is [`window_for_shift`].
pub fn halves_lean_sd(sd_mm: f64, time_scale_s: f64, window_s: f64) -> Option<f64> {
    (window_s > 0.0).then(|| sd_mm * (8.0 * time_scale_s / window_s).sqrt())
}

/// The window whose halves' expected difference ([`halves_lean_sd`]) is
/// `shift_mm`, s: T = 8σ²τ/δ².
pub fn window_for_shift(sd_mm: f64, time_scale_s: f64, shift_mm: f64) -> f64 {
    8.0 * sd_mm * sd_mm * time_scale_s / shift_mm.powi(2)
}

/// The swing per height of a record (heights with fewer than two centres
/// are left out).
pub fn swings(record: &Record) -> Vec<Swing> {
    record
        .iter()
        .filter_map(|(&hundredths, series)| {
            let c: Vec<f64> = series.values().flatten().copied().collect();
            let (mean, sd) = crate::stats::mean_and_sd(&c)?;
            let first = *series.keys().next()? as f64 * 1e-6;
            let last = *series.keys().next_back()? as f64 * 1e-6;
            // The samples are evenly spaced; a missing centre is a `None`.
            let dt = (last - first) / (series.len() - 1) as f64;
            let values: Vec<Option<f64>> = series.values().copied().collect();
            let time_scale_s = integral_time_scale(&values, dt);
            let halves_lean_sd_mm =
                time_scale_s.and_then(|tau| halves_lean_sd(sd, tau, last - first));
            let window_for_bar_s = time_scale_s.map(|tau| window_for_shift(sd, tau, LEAN_BAR_MM));
            Some(Swing {
                ratio: hundredths as f64 / 100.0,
                first,
                last,
                samples: c.len(),
                mean_mm: mean,
                sd_mm: sd,
                time_scale_s,
                halves_lean_sd_mm,
                window_for_bar_s,
            })
        })
        .collect()
}

/// The swing as a markdown section.
pub fn swing_markdown(swings: &[Swing]) -> String {
    let bar = LEAN_BAR_MM;
    let mut s = format!(
        "\nThe simulated spout's swing (from RUN_DIR/spout_centre.csv: the centre line at \
         each sample, the upward-velocity-weighted mean x of the particles within ±2.5 mm of \
         the height and ±40 mm of the centre line), its integral time scale τ, the difference \
         of the two halves' mean centre lines that a window this long leaves by chance \
         (standard deviation σ_c·√(8τ/T)) and the window that brings it down to {bar} mm \
         (8σ_c²τ/({bar} mm)²):\n\n\
         | H/H0 | samples | from (s) | to (s) | mean centre (mm) | swing σ_c (mm) | τ (s) | halves' expected shift (mm) | window for {bar} mm (s) |\n\
         |---|---|---|---|---|---|---|---|---|\n",
    );
    for w in swings {
        let _ = writeln!(s, "| {} |", swing_cells(w, false).join(" | "));
    }
    s
}

/// One height's swing as table cells: rounded for reading (markdown) or to
/// four or six decimals (`csv`, where a missing value is an empty cell).
fn swing_cells(w: &Swing, csv: bool) -> [String; 9] {
    let opt = |v: Option<f64>, digits: usize| match v {
        Some(v) => format!("{v:.digits$}"),
        None if csv => String::new(),
        None => "–".to_string(),
    };
    let (time, mm, window) = if csv { (6, 4, 4) } else { (3, 2, 0) };
    [
        format!("{:.2}", w.ratio),
        w.samples.to_string(),
        format!("{:.time$}", w.first),
        format!("{:.time$}", w.last),
        if csv {
            format!("{:.4}", w.mean_mm)
        } else {
            format!("{:+.2}", w.mean_mm)
        },
        format!("{:.mm$}", w.sd_mm),
        opt(w.time_scale_s, mm),
        opt(w.halves_lean_sd_mm, mm),
        opt(w.window_for_bar_s, window),
    ]
}

/// The swing as CSV.
pub fn swing_csv(swings: &[Swing]) -> String {
    let mut s = format!(
        "h_over_h0,samples,first_s,last_s,mean_centre_mm,swing_sd_mm,time_scale_s,\
         halves_lean_sd_mm,window_for_{LEAN_BAR_MM}mm_s\n",
    );
    for w in swings {
        let _ = writeln!(s, "{}", swing_cells(w, true).join(","));
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// A first-order (AR(1)) series x_{k+1} = φ x_k + √(1−φ²) e_k of unit
    /// variance, φ = exp(−Δt/T): its autocorrelation is exp(−t/T), so its
    /// integral time scale is T (white noise for T = 0). Box–Muller normals.
    fn first_order(n: usize, dt: f64, t: f64, seed: u64) -> Vec<f64> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut normal = || {
            let (u, v): (f64, f64) = (rng.gen_range(f64::EPSILON..1.0), rng.r#gen());
            (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos()
        };
        let phi = if t > 0.0 { (-dt / t).exp() } else { 0.0 };
        let kick = (1.0 - phi * phi).sqrt();
        let mut x = normal();
        (0..n)
            .map(|_| {
                let now = x;
                x = phi * x + kick * normal();
                now
            })
            .collect()
    }

    /// White noise has τ = Δt/2 (only the lag-0 half-term); a first-order
    /// process of correlation time 0.2 s sampled every 5 ms for 1000 s has
    /// τ = 0.2 s: the estimator's spread at this length is about 4% (1σ
    /// over seeds; the truncation at the first zero crossing biases it
    /// about 3% low), so 15% is a safe bar that a lost half-term, a wrong
    /// lag or a missed normalisation does not pass. Missing samples (every
    /// seventh) do not change it.
    #[test]
    fn integral_time_scale_of_white_noise_and_of_a_first_order_process() {
        let dt = 0.005;
        let white: Vec<Option<f64>> = first_order(20_000, dt, 0.0, 1)
            .into_iter()
            .map(Some)
            .collect();
        let tau = integral_time_scale(&white, dt).expect("a series");
        assert!(
            (tau / dt - 0.5).abs() < 0.05,
            "white noise: τ/Δt = {}",
            tau / dt
        );

        let x = first_order(200_000, dt, 0.2, 2);
        let full: Vec<Option<f64>> = x.iter().copied().map(Some).collect();
        let tau = integral_time_scale(&full, dt).expect("a series");
        assert!((tau / 0.2 - 1.0).abs() < 0.15, "first order: τ = {tau} s");
        let gappy: Vec<Option<f64>> = x
            .iter()
            .enumerate()
            .map(|(k, &v)| (k % 7 != 3).then_some(v))
            .collect();
        let tau_gappy = integral_time_scale(&gappy, dt).expect("a series");
        assert!((tau_gappy / tau - 1.0).abs() < 0.02, "{tau_gappy} vs {tau}");

        assert_eq!(
            integral_time_scale(&[Some(1.0); 100], dt),
            None,
            "no variance"
        );
        assert_eq!(integral_time_scale(&full[..5], dt), None, "too short");
    }

    /// A recorded first-order lean (σ = 3 mm, T = 0.2 s, 40 s at 5 ms):
    /// the swing carries its time scale, the halves' expected shift
    /// σ_c·√(8τ/T) for its own window and the window 8σ_c²τ for 1 mm.
    #[test]
    fn the_swing_reports_the_window_the_halves_need() {
        let dt = 0.005;
        let x = first_order(8001, dt, 0.2, 7);
        let mut text = format!("{HEADER}\n");
        for (k, v) in x.iter().enumerate() {
            text += &lines(0.6 + dt * k as f64, &[(0.45, Some(3.0 * v))]);
        }
        let s = swings(&parse(&text).expect("parses"));
        let w = &s[0];
        let tau = w.time_scale_s.expect("long enough");
        assert!(
            (tau / 0.2 - 1.0).abs() < 0.3,
            "τ = {tau} s over 200 time scales"
        );
        assert!((w.last - w.first - 40.0).abs() < 1e-6);
        let shift = w.halves_lean_sd_mm.expect("a window");
        assert!((shift - w.sd_mm * (8.0 * tau / 40.0).sqrt()).abs() < 1e-9);
        let window = w.window_for_bar_s.expect("a window");
        assert!((window - 8.0 * w.sd_mm.powi(2) * tau).abs() < 1e-9);
        // The expected shift at that window is the bar itself.
        let at_bar = halves_lean_sd(w.sd_mm, tau, window).expect("a window");
        assert!((at_bar - LEAN_BAR_MM).abs() < 1e-9);
        assert!(swing_markdown(&s).contains("| 0.45 | 8001 |"));
    }

    /// σ·√(8τ/T) against the spread of the halves' mean difference over
    /// 200 windows of 20 s of a first-order process (τ = 0.2 s, σ = 1):
    /// predicted 0.283; the sample standard deviation of 200 draws is within
    /// about 5% (1σ) of the truth and the finite-window correction is
    /// −2% (τ/D), so 15% is a bar that a missing factor 2 or √2 fails.
    #[test]
    fn the_halves_expected_shift_matches_simulated_windows() {
        let (dt, tau, window) = (0.005, 0.2, 20.0);
        let n = (window / dt) as usize;
        let diffs: Vec<f64> = (0..200)
            .map(|seed| {
                let x = first_order(n, dt, tau, 100 + seed);
                let (a, b) = x.split_at(n / 2);
                let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
                mean(a) - mean(b)
            })
            .collect();
        let (_, sd) = crate::stats::mean_and_sd(&diffs).expect("200 windows");
        let predicted = halves_lean_sd(1.0, tau, window).expect("a window");
        assert!((predicted - (8.0f64 * 0.2 / 20.0).sqrt()).abs() < 1e-12);
        assert!(
            (sd / predicted - 1.0).abs() < 0.15,
            "simulated {sd}, predicted {predicted}"
        );
        assert_eq!(halves_lean_sd(1.0, tau, 0.0), None);
    }

    /// A spout of upward particles around x = +5 mm and a sinking annulus
    /// around it: the centre is the spout's, and particles outside the band
    /// or the region do not count.
    #[test]
    fn the_centre_is_the_upward_particles_weighted_mean() {
        let width = 0.28;
        let at = |x_mm: f64, y: f64| Vector3::new(0.5 * width + x_mm * 1e-3, y, 0.01);
        let mut position = Vec::new();
        let mut velocity = Vec::new();
        // Spout: x = 3, 5, 7 mm at 1, 2, 1 m/s → weighted mean 5 mm.
        for (x, v) in [(3.0, 1.0), (5.0, 2.0), (7.0, 1.0)] {
            position.push(at(x, 0.06));
            velocity.push(Vector3::new(0.0, v, 0.0));
        }
        // Annulus sinking, a fast particle out of the band, one out of the region.
        position.push(at(-30.0, 0.06));
        velocity.push(Vector3::new(0.0, -0.05, 0.0));
        position.push(at(-20.0, 0.07));
        velocity.push(Vector3::new(0.0, 3.0, 0.0));
        position.push(at(60.0, 0.06));
        velocity.push(Vector3::new(0.0, 3.0, 0.0));
        let c = centre(&position, &velocity, width, 0.06, BAND_M, 40.0).expect("a spout");
        assert!((c - 5.0).abs() < 1e-9, "{c}");
        assert_eq!(
            centre(&position, &velocity, width, 0.12, BAND_M, 40.0),
            None
        );
    }

    /// Lines written, a resumed stretch written again (the same samples
    /// twice count once), a height without a spout: the swing is the
    /// sample standard deviation of the centres.
    #[test]
    fn the_swing_is_the_spread_of_the_recorded_centres() {
        let mut text = String::from(HEADER);
        text.push('\n');
        let centres = [-4.0, 2.0, 4.0, -2.0];
        for (k, c) in centres.iter().enumerate() {
            text += &lines(0.005 * k as f64, &[(0.30, Some(*c)), (0.80, None)]);
        }
        // Resumed from t = 0.005: the samples from there are re-recorded.
        text += &lines(0.005, &[(0.30, Some(2.0)), (0.80, None)]);
        text += &lines(0.010, &[(0.30, Some(4.0)), (0.80, None)]);
        let record = parse(&text).expect("parses");
        assert_eq!(record[&30].len(), 4);
        let s = swings(&record);
        assert_eq!(s.len(), 1, "0.80 has no centre");
        assert_eq!(s[0].samples, 4);
        assert!(s[0].mean_mm.abs() < 1e-12);
        // Sample variance (16 + 4 + 16 + 4) / 3.
        assert!((s[0].sd_mm - (40.0f64 / 3.0).sqrt()).abs() < 1e-9);
        assert!((s[0].last - 0.015).abs() < 1e-9);
        assert!(swing_markdown(&s).contains("| 0.30 | 4 |"));
        assert_eq!(s[0].time_scale_s, None, "four samples are too few");
        assert!(
            swing_csv(&s).starts_with("h_over_h0,") && swing_csv(&s).contains("window_for_1mm_s")
        );
        assert!(parse("h\n1,2").is_err());
    }
}
