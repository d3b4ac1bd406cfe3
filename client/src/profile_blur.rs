//! A diagnosis for a simulated velocity profile that is too fast and too
//! narrow against a measured one: is it the same motion, only concentrated?
//!
//! Two measures, both for profiles `[x (mm), speed (m/s)]` sorted by x:
//!
//! - the **speed integral** ∫ v dx over |x| ≤ a half-range, m²/s
//!   (trapezoids, the profile interpolated linearly at the ends of the
//!   range). A Gaussian blur of the profile leaves it unchanged (the kernel
//!   integrates to one) as long as the profile is near zero at the ends.
//! - the **blur** that best explains the difference: the simulated profile
//!   convolved with a normalised Gaussian of standard deviation σ (mm),
//!   v_σ(x) = ∫ v(x′) exp(−(x − x′)²/2σ²) dx′ / (σ √2π), the σ chosen by
//!   least squares against the measured points (one σ for all the heights
//!   given). A time-averaged profile of a spout that swings sideways with
//!   a Gaussian spread of positions is such a convolution of the steady
//!   profile, and so is a measurement averaging over windows of finite
//!   size; a Gaussian of HWHM h blurred by σ has HWHM √(h² + 2 ln 2 · σ²)
//!   and its peak drops by h / √(h² + 2 ln 2 · σ²).
//!
//! The blurred comparison is a diagnosis, never the validation itself:
//! σ is fitted to the measurement.

/// A profile: `[x (mm), speed (m/s)]` points sorted by x.
pub type Profile = [[f64; 2]];
/// A simulated profile and the measured one it is compared with.
pub type ProfilePair<'a> = (&'a Profile, &'a Profile);

/// Grid step of the blurred profile, mm.
pub const BLUR_STEP_MM: f64 = 0.5;
/// The σ searched, mm: 0 to this in steps of [`SIGMA_STEP_MM`].
pub const MAX_SIGMA_MM: f64 = 20.0;
pub const SIGMA_STEP_MM: f64 = 0.25;

/// Linear interpolation of sorted `[x, v]` points at `x` (`None` outside them).
pub fn interpolate_within(points: &[[f64; 2]], x: f64) -> Option<f64> {
    let k = points
        .windows(2)
        .position(|w| w[0][0] <= x && x <= w[1][0])?;
    let (a, b) = (points[k], points[k + 1]);
    if b[0] == a[0] {
        return Some(a[1]);
    }
    Some(a[1] + (b[1] - a[1]) * (x - a[0]) / (b[0] - a[0]))
}

/// The same, held at the end values beyond the points.
fn interpolate(points: &[[f64; 2]], x: f64) -> f64 {
    let (first, last) = (points[0], points[points.len() - 1]);
    if x <= first[0] {
        return first[1];
    }
    if x >= last[0] {
        return last[1];
    }
    interpolate_within(points, x).unwrap_or(last[1])
}

/// ∫ v dx over |x| ≤ `half_range` (mm), m²/s; `None` for fewer than two points.
pub fn speed_integral(points: &[[f64; 2]], half_range: f64) -> Option<f64> {
    if points.len() < 2 {
        return None;
    }
    let mut xs = vec![-half_range];
    xs.extend(points.iter().map(|p| p[0]).filter(|x| x.abs() < half_range));
    xs.push(half_range);
    let mm = xs
        .windows(2)
        .map(|w| 0.5 * (w[1] - w[0]) * (interpolate(points, w[0]) + interpolate(points, w[1])))
        .sum::<f64>();
    Some(mm * 1e-3)
}

/// `points` blurred by a Gaussian of σ = `sigma` (mm), on a grid of
/// [`BLUR_STEP_MM`] over the points' range (the profile held at its end
/// values beyond it). σ = 0 gives the linear interpolant on that grid.
pub fn gaussian_blur(points: &[[f64; 2]], sigma: f64) -> Vec<[f64; 2]> {
    if points.len() < 2 {
        return points.to_vec();
    }
    let (x0, x1) = (points[0][0], points[points.len() - 1][0]);
    let n = ((x1 - x0) / BLUR_STEP_MM).floor() as usize + 1;
    let grid: Vec<f64> = (0..n).map(|i| x0 + i as f64 * BLUR_STEP_MM).collect();
    let raw: Vec<f64> = grid.iter().map(|&x| interpolate(points, x)).collect();
    if sigma <= 0.0 {
        return grid.iter().zip(&raw).map(|(&x, &v)| [x, v]).collect();
    }
    let reach = (4.0 * sigma / BLUR_STEP_MM).ceil() as isize;
    let kernel: Vec<f64> = (-reach..=reach)
        .map(|k| {
            let d = k as f64 * BLUR_STEP_MM / sigma;
            (-0.5 * d * d).exp()
        })
        .collect();
    let total: f64 = kernel.iter().sum();
    let last = n as isize - 1;
    grid.iter()
        .enumerate()
        .map(|(i, &x)| {
            let v = kernel
                .iter()
                .enumerate()
                .map(|(k, w)| w * raw[(i as isize + k as isize - reach).clamp(0, last) as usize])
                .sum::<f64>()
                / total;
            [x, v]
        })
        .collect()
}

/// The σ searched, mm: 0, [`SIGMA_STEP_MM`], … [`MAX_SIGMA_MM`].
pub fn sigma_grid() -> impl Iterator<Item = f64> {
    let steps = (MAX_SIGMA_MM / SIGMA_STEP_MM).round() as usize;
    (0..=steps).map(|k| k as f64 * SIGMA_STEP_MM)
}

/// Sum over the measured points of (blurred simulated − measured)², (m/s)².
fn squared_misfit(simulated: &[[f64; 2]], measured: &[[f64; 2]], sigma: f64) -> f64 {
    let blurred = gaussian_blur(simulated, sigma);
    measured
        .iter()
        .map(|m| {
            let d = interpolate(&blurred, m[0]) - m[1];
            d * d
        })
        .sum()
}

/// The σ (mm, on the search grid) that minimises the summed squared
/// misfit of all `(simulated, measured)` pairs; `None` if any is empty.
pub fn fit_blur(pairs: &[ProfilePair<'_>]) -> Option<f64> {
    if pairs.is_empty() || pairs.iter().any(|(s, m)| s.len() < 2 || m.is_empty()) {
        return None;
    }
    sigma_grid()
        .map(|sigma| {
            let misfit: f64 = pairs.iter().map(|(s, m)| squared_misfit(s, m, sigma)).sum();
            (sigma, misfit)
        })
        .min_by(|a, b| a.1.total_cmp(&b.1))
        .map(|(sigma, _)| sigma)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A Gaussian profile of peak `peak` (m/s) and standard deviation `s`
    /// (mm) at x = `x0`, on points `step` mm apart over ±140 mm.
    fn gaussian(peak: f64, s: f64, x0: f64, step: f64) -> Vec<[f64; 2]> {
        let n = (280.0 / step).round() as usize;
        (0..=n)
            .map(|i| {
                let x = -140.0 + i as f64 * step;
                [x, peak * (-0.5 * ((x - x0) / s).powi(2)).exp()]
            })
            .collect()
    }

    fn peak(points: &[[f64; 2]]) -> f64 {
        points.iter().map(|p| p[1]).fold(f64::MIN, f64::max)
    }

    /// Gaussian ⊛ Gaussian: σ² add, the peak falls by σ_p / σ_total.
    #[test]
    fn a_blurred_gaussian_widens_as_the_variances_add() {
        let (sp, sigma) = (6.0, 8.0);
        let blurred = gaussian_blur(&gaussian(1.0, sp, 0.0, 0.5), sigma);
        let total = (sp * sp + sigma * sigma).sqrt();
        let expected_peak = sp / total;
        assert!(
            (peak(&blurred) / expected_peak - 1.0).abs() < 0.002,
            "peak {} against {expected_peak}",
            peak(&blurred)
        );
        // Width from the second moment of the blurred profile.
        let (m0, m2) = blurred
            .iter()
            .fold((0.0, 0.0), |(a, b), p| (a + p[1], b + p[1] * p[0] * p[0]));
        let width = (m2 / m0).sqrt();
        assert!(
            (width / total - 1.0).abs() < 0.002,
            "σ {width} against {total}"
        );
    }

    /// The speed integral is the Gaussian's area and the blur keeps it.
    #[test]
    fn the_blur_keeps_the_speed_integral() {
        let profile = gaussian(0.9, 8.0, 3.0, 5.0);
        let area = 0.9 * 8.0 * (2.0 * std::f64::consts::PI).sqrt() * 1e-3;
        let raw = speed_integral(&profile, 40.0).unwrap();
        assert!((raw / area - 1.0).abs() < 0.003, "{raw} against {area}");
        let blurred = speed_integral(&gaussian_blur(&profile, 7.0), 40.0).unwrap();
        // 40 mm is 3.5 σ of the blurred profile (σ 10.6 mm): 0.05% outside.
        assert!(
            (blurred / raw - 1.0).abs() < 0.002,
            "{blurred} against {raw}"
        );
        // A different profile has a different integral: the check can fail.
        let wider = speed_integral(&gaussian(0.9, 12.0, 3.0, 5.0), 40.0).unwrap();
        assert!(wider / raw > 1.4);
    }

    /// A "measurement" made by blurring a simulated profile by 6 mm and
    /// sampling it every 7 mm gives back σ = 6 mm; the profile itself, 0.
    #[test]
    fn the_fit_recovers_a_known_blur() {
        let sims = [
            gaussian(0.93, 6.8, -2.5, 5.0),
            gaussian(1.15, 6.4, 0.0, 5.0),
        ];
        let measured: Vec<Vec<[f64; 2]>> = sims
            .iter()
            .map(|s| {
                let b = gaussian_blur(s, 6.0);
                (0..=40)
                    .map(|i| {
                        let x = -140.0 + 7.0 * i as f64;
                        [x, interpolate(&b, x)]
                    })
                    .collect()
            })
            .collect();
        let pairs: Vec<ProfilePair<'_>> = sims
            .iter()
            .zip(&measured)
            .map(|(s, m)| (s.as_slice(), m.as_slice()))
            .collect();
        let sigma = fit_blur(&pairs).unwrap();
        assert!((sigma - 6.0).abs() <= SIGMA_STEP_MM, "σ = {sigma}");
        let same: Vec<ProfilePair<'_>> =
            sims.iter().map(|s| (s.as_slice(), s.as_slice())).collect();
        assert_eq!(fit_blur(&same), Some(0.0));
        assert_eq!(fit_blur(&[]), None);
    }
}
