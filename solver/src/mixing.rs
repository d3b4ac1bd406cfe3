//! Mixing analysis: the Lacey index of a binary bed ([`lacey_index`]), the
//! fit of its approach to equilibrium ([`fit_mixing_curve`]), the
//! equilibrium stop rule ([`equilibrium_reached`]) and the mixing
//! correlation with its inverse use ([`fit_correlation`], [`Correlation::design`]).
//!
//! Every fit is a nonlinear least-squares problem solved by the
//! Levenberg–Marquardt algorithm of the `levenberg-marquardt` crate
//! (Moré 1978, "The Levenberg–Marquardt algorithm: implementation and
//! theory", MINPACK); standard errors come from the Jacobian at the optimum,
//! cov = s²(JᵀJ)⁻¹ with s² = SSR/(n − p) (e.g. Bates & Watts 1988,
//! "Nonlinear Regression Analysis and Its Applications", ch. 2).

use levenberg_marquardt::{LeastSquaresProblem, LevenbergMarquardt};
use nalgebra_lm::storage::Owned;
use nalgebra_lm::{DMatrix, DVector, Dyn};
use serde::{Deserialize, Serialize};

use crate::case::MixingFraction;
use crate::scene::SpeciesProps;

/// Why a mixing computation could not start (malformed input, not a physics outcome).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MixingError {
    /// Per-particle slices of different lengths.
    #[error("{what} has {got} entries but there are {expected} particles")]
    Length {
        what: &'static str,
        got: usize,
        expected: usize,
    },
    /// A sampling grid with no cells or a region of no extent.
    #[error("invalid sampling grid: {0}")]
    Grid(String),
    /// Input data a fit cannot use.
    #[error("invalid data: {0}")]
    Data(String),
}

/// The rectangle of the x–y plane the sampling grid covers, m.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Region {
    /// Left edge, m.
    pub x_min: f64,
    /// Right edge, m.
    pub x_max: f64,
    /// Bottom edge, m.
    pub y_min: f64,
    /// Top edge, m.
    pub y_max: f64,
}

impl Region {
    /// The region a bed's particles occupy: x over the bed width `[0, width]`
    /// and y from the bottom (0) to the top of the bed, taken as the highest
    /// particle centre plus that particle's radius (m). Returns `None` for no
    /// particles.
    pub fn of_bed(width: f64, positions_y: &[f64], radii: &[f64]) -> Option<Region> {
        let top = positions_y
            .iter()
            .zip(radii)
            .map(|(y, r)| y + r)
            .fold(f64::NEG_INFINITY, f64::max);
        (top.is_finite() && top > 0.0).then_some(Region {
            x_min: 0.0,
            x_max: width,
            y_min: 0.0,
            y_max: top,
        })
    }
}

/// The Lacey index of one particle layout.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LaceyIndex {
    /// M = (σ0² − σ²)/(σ0² − σr²), −: 0 fully segregated, 1 random mixture.
    /// `None` when it is undefined (no counted cell, only one species in the
    /// counted cells, or fewer than two particles per cell on average).
    pub value: Option<f64>,
    /// Cells holding at least `min_particles` particles (the ones counted).
    pub cells_used: usize,
    /// Cells of the grid, nx·ny.
    pub cells_total: usize,
    /// Particles in the counted cells.
    pub particles_used: usize,
    /// p: jetsam fraction (number or volume) over the counted cells, −.
    pub jetsam_fraction: f64,
    /// n̄: mean number of particles per counted cell, −.
    pub mean_per_cell: f64,
    /// σ²: count-weighted variance of the cells' jetsam fraction, −.
    pub variance: f64,
    /// σ0² = p(1 − p): variance of the fully segregated state, −.
    pub variance_segregated: f64,
    /// σr² = p(1 − p)/n̄: variance of a random mixture, −.
    pub variance_random: f64,
}

/// Lacey (1954), "Developments in the theory of particle mixing",
/// J. Appl. Chem. 4, 257–268: M = (σ0² − σ²)/(σ0² − σr²).
///
/// The grid of `cells = [nx, ny]` equal cells covers `region`; a particle
/// belongs to the cell holding its centre (centres outside the region are
/// clamped into the edge cells). Only cells holding at least `min_particles`
/// particles count. In each counted cell i with n_i particles, x_i is the
/// jetsam fraction — by number, or by particle volume (∝ d³) for
/// [`MixingFraction::Volume`]; p is the same fraction over all counted
/// particles; σ² = Σ n_i (x_i − p)² / Σ n_i is the particle-count weighted
/// variance (the usual generalisation of Lacey's equal-sized samples to cells
/// of unequal occupancy: for a random mixture its expectation is exactly
/// p(1 − p)/n̄ by number); σ0² = p(1 − p), σr² = p(1 − p)/n̄ with n̄ the mean
/// particles per counted cell.
///
/// `positions` are particle centres (x, y) in m, `is_jetsam` marks the
/// jetsam, `diameters` are in m (used for the volume fraction).
pub fn lacey_index(
    positions: &[[f64; 2]],
    is_jetsam: &[bool],
    diameters: &[f64],
    region: Region,
    cells: [usize; 2],
    min_particles: usize,
    fraction: MixingFraction,
) -> Result<LaceyIndex, MixingError> {
    let n = positions.len();
    if is_jetsam.len() != n {
        return Err(MixingError::Length {
            what: "is_jetsam",
            got: is_jetsam.len(),
            expected: n,
        });
    }
    if diameters.len() != n {
        return Err(MixingError::Length {
            what: "diameters",
            got: diameters.len(),
            expected: n,
        });
    }
    let [nx, ny] = cells;
    if nx == 0 || ny == 0 {
        return Err(MixingError::Grid(format!("cells {cells:?} must be >= 1")));
    }
    let (w, h) = (region.x_max - region.x_min, region.y_max - region.y_min);
    if !(w.is_finite() && h.is_finite() && w > 0.0 && h > 0.0) {
        return Err(MixingError::Grid(format!(
            "the region {region:?} has no extent"
        )));
    }
    // Per cell: particle count, jetsam weight, total weight.
    let mut count = vec![0usize; nx * ny];
    let mut jet = vec![0.0f64; nx * ny];
    let mut all = vec![0.0f64; nx * ny];
    for i in 0..n {
        let [x, y] = positions[i];
        let cx = (((x - region.x_min) / w * nx as f64).floor().max(0.0) as usize).min(nx - 1);
        let cy = (((y - region.y_min) / h * ny as f64).floor().max(0.0) as usize).min(ny - 1);
        let c = cy * nx + cx;
        let weight = match fraction {
            MixingFraction::Number => 1.0,
            MixingFraction::Volume => diameters[i].powi(3),
        };
        count[c] += 1;
        all[c] += weight;
        if is_jetsam[i] {
            jet[c] += weight;
        }
    }
    let min = min_particles.max(1);
    let used: Vec<usize> = (0..nx * ny).filter(|&c| count[c] >= min).collect();
    let particles_used: usize = used.iter().map(|&c| count[c]).sum();
    let jet_sum: f64 = used.iter().map(|&c| jet[c]).sum();
    let all_sum: f64 = used.iter().map(|&c| all[c]).sum();
    let p = if all_sum > 0.0 {
        jet_sum / all_sum
    } else {
        0.0
    };
    let mean_per_cell = if used.is_empty() {
        0.0
    } else {
        particles_used as f64 / used.len() as f64
    };
    let variance = if particles_used > 0 {
        used.iter()
            .map(|&c| {
                let x = if all[c] > 0.0 { jet[c] / all[c] } else { 0.0 };
                count[c] as f64 * (x - p) * (x - p)
            })
            .sum::<f64>()
            / particles_used as f64
    } else {
        0.0
    };
    let s0 = p * (1.0 - p);
    let sr = if mean_per_cell > 0.0 {
        s0 / mean_per_cell
    } else {
        s0
    };
    let value = (!used.is_empty() && s0 > 0.0 && mean_per_cell > 1.0)
        .then(|| (s0 - variance) / (s0 - sr))
        .filter(|m| m.is_finite());
    Ok(LaceyIndex {
        value,
        cells_used: used.len(),
        cells_total: nx * ny,
        particles_used,
        jetsam_fraction: p,
        mean_per_cell,
        variance,
        variance_segregated: s0,
        variance_random: sr,
    })
}

/// The jetsam of a mixture: the species with the largest particle mass, the
/// one a segregated initial bed holds at the bottom (on a tie, the first of
/// them, as the placement orders them). `None` unless there are exactly two
/// species: the Lacey index here is defined for binary mixtures only.
pub fn jetsam_species(species: &[SpeciesProps]) -> Option<u8> {
    if species.len() != 2 {
        return None;
    }
    Some(if species[1].mass > species[0].mass {
        1
    } else {
        0
    })
}

// ---------------------------------------------------------------------------
// Nonlinear least squares (shared by the mixing-curve and correlation fits).

/// A model y_i ≈ f(θ; i) of data points i with its gradient in θ.
trait Model {
    /// Number of data points.
    fn points(&self) -> usize;
    /// Observed value of point `i`.
    fn observed(&self, i: usize) -> f64;
    /// f(θ; i); writes ∂f/∂θ into `grad`.
    fn predict(&self, theta: &[f64], i: usize, grad: &mut [f64]) -> f64;
}

struct Problem<'a, M: Model> {
    model: &'a M,
    theta: DVector<f64>,
}

impl<M: Model> LeastSquaresProblem<f64, Dyn, Dyn> for Problem<'_, M> {
    type ResidualStorage = Owned<f64, Dyn>;
    type JacobianStorage = Owned<f64, Dyn, Dyn>;
    type ParameterStorage = Owned<f64, Dyn>;

    fn set_params(&mut self, x: &DVector<f64>) {
        self.theta.copy_from(x);
    }

    fn params(&self) -> DVector<f64> {
        self.theta.clone()
    }

    fn residuals(&self) -> Option<DVector<f64>> {
        let theta = self.theta.as_slice();
        let mut grad = vec![0.0; theta.len()];
        let n = self.model.points();
        let r = DVector::from_fn(n, |i, _| {
            self.model.predict(theta, i, &mut grad) - self.model.observed(i)
        });
        r.iter().all(|v| v.is_finite()).then_some(r)
    }

    fn jacobian(&self) -> Option<DMatrix<f64>> {
        jacobian(self.model, self.theta.as_slice())
    }
}

fn jacobian<M: Model>(model: &M, theta: &[f64]) -> Option<DMatrix<f64>> {
    let (n, p) = (model.points(), theta.len());
    let mut grad = vec![0.0; p];
    let mut j = DMatrix::zeros(n, p);
    for i in 0..n {
        model.predict(theta, i, &mut grad);
        for (k, g) in grad.iter().enumerate() {
            j[(i, k)] = *g;
        }
    }
    j.iter().all(|v| v.is_finite()).then_some(j)
}

/// The optimum of a least-squares fit with its uncertainties.
#[derive(Debug, Clone, PartialEq)]
struct LeastSquares {
    /// θ at the optimum.
    theta: Vec<f64>,
    /// Standard errors of θ, sqrt(diag(s²(JᵀJ)⁻¹)).
    std_err: Vec<f64>,
    /// Sum of squared residuals.
    ssr: f64,
    /// s = sqrt(SSR/(n − p)): residual standard deviation.
    residual_std: f64,
    /// r² = 1 − SSR/SST.
    r2: f64,
}

/// Levenberg–Marquardt from `start`; `Err` says why no optimum was found.
fn least_squares<M: Model>(model: &M, start: &[f64]) -> Result<LeastSquares, String> {
    let (n, p) = (model.points(), start.len());
    if n <= p {
        return Err(format!(
            "{n} data points cannot determine {p} parameters (need more than {p})"
        ));
    }
    let problem = Problem {
        model,
        theta: DVector::from_column_slice(start),
    };
    let (problem, report) = LevenbergMarquardt::new()
        .with_patience(200)
        .minimize(problem);
    if !report.termination.was_successful() {
        return Err(format!(
            "the Levenberg-Marquardt solver stopped without converging ({:?})",
            report.termination
        ));
    }
    let theta: Vec<f64> = problem.theta.iter().copied().collect();
    let residuals = problem
        .residuals()
        .ok_or_else(|| "the model is not finite at the optimum".to_string())?;
    let ssr = residuals.norm_squared();
    let j = jacobian(model, &theta)
        .ok_or_else(|| "the Jacobian is not finite at the optimum".to_string())?;
    let jtj = j.transpose() * &j;
    let s2 = ssr / (n - p) as f64;
    let inv = jtj.cholesky().map(|c| c.inverse()).ok_or_else(|| {
        "the parameters are not identifiable from these data (JᵀJ is singular)".to_string()
    })?;
    let std_err: Vec<f64> = (0..p).map(|k| (s2 * inv[(k, k)]).max(0.0).sqrt()).collect();
    let mean = (0..n).map(|i| model.observed(i)).sum::<f64>() / n as f64;
    let sst: f64 = (0..n).map(|i| (model.observed(i) - mean).powi(2)).sum();
    let r2 = if sst > 0.0 { 1.0 - ssr / sst } else { f64::NAN };
    Ok(LeastSquares {
        theta,
        std_err,
        ssr,
        residual_std: s2.sqrt(),
        r2,
    })
}

// ---------------------------------------------------------------------------
// The mixing curve M(t).

/// Fewest samples a mixing curve is fitted from.
pub const MIN_FIT_SAMPLES: usize = 10;
/// The fitted change |Me − M0| must exceed this many residual standard
/// deviations (−), else the series is "flat within its noise".
pub const MIN_CHANGE_OVER_NOISE: f64 = 3.0;
/// The series must span at least this many decay times, − (λ·T ≥ 1: at least
/// 63% of the change observed), else Me would be an extrapolation.
pub const MIN_DECAYS_OBSERVED: f64 = 1.0;
/// The decay rate's relative standard error, se(λ)/λ, must stay below this, −.
pub const MAX_RATE_REL_ERR: f64 = 0.5;

/// M(t) = Me − (Me − M0)·exp(−λt), θ = [Me, M0, λ].
struct MixingCurve<'a> {
    series: &'a [[f64; 2]],
}

impl Model for MixingCurve<'_> {
    fn points(&self) -> usize {
        self.series.len()
    }
    fn observed(&self, i: usize) -> f64 {
        self.series[i][1]
    }
    fn predict(&self, theta: &[f64], i: usize, grad: &mut [f64]) -> f64 {
        let (me, m0, rate) = (theta[0], theta[1], theta[2]);
        let t = self.series[i][0];
        let e = (-rate * t).exp();
        grad[0] = 1.0 - e;
        grad[1] = e;
        grad[2] = (me - m0) * t * e;
        me - (me - m0) * e
    }
}

/// The fitted approach to equilibrium, M(t) = Me − (Me − M0)·exp(−λt).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "fit")]
pub enum MixingFit {
    /// The fit converged and every parameter is determined.
    #[serde(rename = "converged")]
    Converged {
        /// M0: fitted index at t = 0, −.
        initial: f64,
        /// Me: equilibrium mixing index, −.
        equilibrium: f64,
        /// λ: decay rate of the distance to equilibrium, 1/s.
        decay_rate: f64,
        /// Standard error of M0, −.
        initial_std_err: f64,
        /// Standard error of Me, −.
        equilibrium_std_err: f64,
        /// Standard error of λ, 1/s.
        decay_rate_std_err: f64,
        /// Coefficient of determination of the fit, −.
        r2: f64,
    },
    /// No fit: why (too short, flat, not converged, …); no numbers invented.
    #[serde(rename = "not converged")]
    NotConverged {
        /// What was wrong with the series or the fit.
        reason: String,
    },
}

impl MixingFit {
    /// Me if the fit converged, −.
    pub fn equilibrium(&self) -> Option<f64> {
        match self {
            MixingFit::Converged { equilibrium, .. } => Some(*equilibrium),
            MixingFit::NotConverged { .. } => None,
        }
    }

    /// λ if the fit converged, 1/s.
    pub fn decay_rate(&self) -> Option<f64> {
        match self {
            MixingFit::Converged { decay_rate, .. } => Some(*decay_rate),
            MixingFit::NotConverged { .. } => None,
        }
    }
}

/// Fits M(t) = Me − (Me − M0)·exp(−λt) to `series` (`[t, M]`, t in s) by
/// Levenberg–Marquardt: first-order mixing kinetics, the distance to the
/// equilibrium index decaying exponentially (the model of issue 4). Time is
/// counted from the first sample, so M0 is the index there (t = 0 in a run).
/// Start: M0 = the first value, Me = the mean of the last 20% of the
/// samples, λ = 1/(time to 63% of the change).
///
/// Not converged (with the reason) when: fewer than [`MIN_FIT_SAMPLES`]
/// samples; every value equal; the solver fails or JᵀJ is singular; λ ≤ 0;
/// |Me − M0| ≤ [`MIN_CHANGE_OVER_NOISE`]·s (flat within its noise); λ·T <
/// [`MIN_DECAYS_OBSERVED`] (equilibrium not reached); se(λ)/λ >
/// [`MAX_RATE_REL_ERR`] (rate not determined).
pub fn fit_mixing_curve(series: &[[f64; 2]]) -> MixingFit {
    let not = |reason: String| MixingFit::NotConverged { reason };
    let n = series.len();
    if n < MIN_FIT_SAMPLES {
        return not(format!(
            "the series is too short: {n} samples, at least {MIN_FIT_SAMPLES} are needed"
        ));
    }
    if series
        .iter()
        .any(|p| !(p[0].is_finite() && p[1].is_finite()))
    {
        return not("the series holds non-finite values".into());
    }
    let (lo, hi) = series
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), p| {
            (lo.min(p[1]), hi.max(p[1]))
        });
    if hi - lo <= 0.0 {
        return not(format!("the series is flat: every sample is {lo:.6}"));
    }
    let t0 = series[0][0];
    let span = series[n - 1][0] - t0;
    if span <= 0.0 {
        return not("the series spans no time".into());
    }
    // Time since the first sample.
    let shifted: Vec<[f64; 2]> = series.iter().map(|p| [p[0] - t0, p[1]]).collect();
    let m0 = shifted[0][1];
    let tail = (n / 5).max(1);
    let me = shifted[n - tail..].iter().map(|p| p[1]).sum::<f64>() / tail as f64;
    let target = m0 + 0.632 * (me - m0);
    let crossing = shifted
        .iter()
        .find(|p| (p[1] - m0).abs() >= (target - m0).abs() && p[0] > 0.0)
        .map(|p| p[0])
        .unwrap_or(span / 3.0);
    let rate0 = 1.0 / crossing.max(span / n as f64);
    let model = MixingCurve { series: &shifted };
    let fit = match least_squares(&model, &[me, m0, rate0]) {
        Ok(fit) => fit,
        Err(reason) => return not(reason),
    };
    let (me, m0, rate) = (fit.theta[0], fit.theta[1], fit.theta[2]);
    let (se_me, se_m0, se_rate) = (fit.std_err[0], fit.std_err[1], fit.std_err[2]);
    if !(rate.is_finite() && rate > 0.0) {
        return not(format!(
            "no decay towards an equilibrium: the fitted rate is {rate:.4e} 1/s"
        ));
    }
    let change = (me - m0).abs();
    if change <= MIN_CHANGE_OVER_NOISE * fit.residual_std {
        return not(format!(
            "the series is flat within its noise: fitted change |Me - M0| = {change:.4} is not \
             above {MIN_CHANGE_OVER_NOISE} x the residual std {:.4}",
            fit.residual_std
        ));
    }
    if rate * span < MIN_DECAYS_OBSERVED {
        return not(format!(
            "equilibrium not reached: the series spans {span:.4} s, only {:.2} decay times \
             (1/lambda = {:.4} s); run longer",
            rate * span,
            1.0 / rate
        ));
    }
    if se_rate > MAX_RATE_REL_ERR * rate {
        return not(format!(
            "the decay rate is not determined by the data: lambda = {rate:.4e} +- {se_rate:.4e} 1/s"
        ));
    }
    MixingFit::Converged {
        initial: m0,
        equilibrium: me,
        decay_rate: rate,
        initial_std_err: se_m0,
        equilibrium_std_err: se_me,
        decay_rate_std_err: se_rate,
        r2: fit.r2,
    }
}

/// The mixing section of a run's result (`result.json` → `"mixing"`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MixingReport {
    /// `[t, M]` at every sample where the index is defined (t in s, M −).
    pub series: Vec<[f64; 2]>,
    /// Cells counted at the last sample.
    pub cells_used: usize,
    /// Cells of the sampling grid, nx·ny.
    pub cells_total: usize,
    /// The fit of M(t) (flattened: `"fit": "converged"` with its numbers,
    /// or `"fit": "not converged"` with `"reason"`).
    #[serde(flatten)]
    pub fit: MixingFit,
}

// ---------------------------------------------------------------------------
// Stopping at equilibrium.

/// Fewest samples before [`equilibrium_reached`] can say yes.
pub const EQUILIBRIUM_MIN_SAMPLES: usize = 20;
/// Largest change of the fitted Me over the last 20% of the samples, −.
pub const EQUILIBRIUM_TOLERANCE: f64 = 0.01;
/// Decay times the series must span, λ·T, − (3: 95% of the change done).
pub const EQUILIBRIUM_DECAYS: f64 = 3.0;

/// Whether the mixing curve `series` (`[t, M]`, t in s) has reached its
/// equilibrium: at least [`EQUILIBRIUM_MIN_SAMPLES`] samples, the fit over all
/// of them and the fit over the first 80% both converge, their Me differ by
/// less than [`EQUILIBRIUM_TOLERANCE`], and the series spans at least
/// [`EQUILIBRIUM_DECAYS`] decay times 1/λ.
pub fn equilibrium_reached(series: &[[f64; 2]]) -> bool {
    let n = series.len();
    if n < EQUILIBRIUM_MIN_SAMPLES {
        return false;
    }
    let full = fit_mixing_curve(series);
    let earlier = fit_mixing_curve(&series[..(4 * n) / 5]);
    match (&full, earlier.equilibrium()) {
        (
            MixingFit::Converged {
                equilibrium,
                decay_rate,
                ..
            },
            Some(me_earlier),
        ) => {
            let span = series[n - 1][0] - series[0][0];
            (equilibrium - me_earlier).abs() < EQUILIBRIUM_TOLERANCE
                && decay_rate * span >= EQUILIBRIUM_DECAYS
        }
        _ => false,
    }
}

/// Whether the run should test [`equilibrium_reached`] at its `n`-th sample:
/// at sample counts growing geometrically by 2^(1/20) (about 20 tests per
/// doubling of the series), so the tests cost O(n) fitted points over a run
/// in total rather than O(n²).
pub fn equilibrium_check_due(n: usize) -> bool {
    let bucket = |n: usize| ((n as f64 / EQUILIBRIUM_MIN_SAMPLES as f64).log2() * 20.0).floor();
    n == EQUILIBRIUM_MIN_SAMPLES || (n > EQUILIBRIUM_MIN_SAMPLES && bucket(n) != bucket(n - 1))
}

// ---------------------------------------------------------------------------
// The mixing correlation and its inverse use.

/// The correlation's form, as written to `correlation.json`.
pub const CORRELATION_FORM: &str =
    "Me = a * rho_star^b * d_star^c * ar^e * (1 - exp(-g * (u_star - 1)))";

/// One case of a sweep: the bed's dimensionless groups and its equilibrium index.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SweepRow {
    /// ρ* = ρ_jetsam/ρ_flotsam, −.
    pub rho_star: f64,
    /// d* = d_jetsam/d_flotsam, −.
    pub d_star: f64,
    /// u* = u/u_mf, − (> 1: the bed must be fluidized).
    pub u_star: f64,
    /// AR = static bed height / bed width, −.
    pub ar: f64,
    /// Me: equilibrium Lacey index, −.
    pub me: f64,
}

/// The parameters of [`CORRELATION_FORM`] (all −).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CorrelationParams {
    /// Prefactor a: Me of ρ* = d* = AR = 1 far above u_mf.
    pub a: f64,
    /// Exponent b of ρ*.
    pub b: f64,
    /// Exponent c of d*.
    pub c: f64,
    /// Exponent e of AR.
    pub e: f64,
    /// Rate g of the approach to full agitation with u* − 1.
    pub g: f64,
}

impl CorrelationParams {
    fn from_slice(v: &[f64]) -> CorrelationParams {
        CorrelationParams {
            a: v[0],
            b: v[1],
            c: v[2],
            e: v[3],
            g: v[4],
        }
    }

    /// Me predicted for (ρ*, d*, u*, AR), −.
    pub fn predict(&self, rho_star: f64, d_star: f64, u_star: f64, ar: f64) -> f64 {
        self.a
            * rho_star.powf(self.b)
            * d_star.powf(self.c)
            * ar.powf(self.e)
            * (1.0 - (-self.g * (u_star - 1.0)).exp())
    }
}

/// Smallest and largest value of each group in the fitted data (the range
/// where the correlation is an interpolation), `[min, max]`; every group is
/// dimensionless, −: ρ* density ratio, d* diameter ratio, u* = u/u_mf,
/// `ar` the bed's aspect ratio, `me` the equilibrium Lacey index.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct DataRanges {
    pub rho_star: [f64; 2],
    pub d_star: [f64; 2],
    pub u_star: [f64; 2],
    pub ar: [f64; 2],
    pub me: [f64; 2],
}

/// A fitted mixing correlation (`correlation.json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Correlation {
    /// [`CORRELATION_FORM`].
    pub form: String,
    /// Fitted parameters.
    pub parameters: CorrelationParams,
    /// Their standard errors, sqrt(diag(s²(JᵀJ)⁻¹)).
    pub std_err: CorrelationParams,
    /// Coefficient of determination over the rows, −.
    pub r2: f64,
    /// Residual standard deviation s, −.
    pub residual_std: f64,
    /// Rows fitted.
    pub rows: usize,
    /// Range of each group in the data.
    pub ranges: DataRanges,
}

struct CorrelationModel<'a> {
    rows: &'a [SweepRow],
}

impl Model for CorrelationModel<'_> {
    fn points(&self) -> usize {
        self.rows.len()
    }
    fn observed(&self, i: usize) -> f64 {
        self.rows[i].me
    }
    fn predict(&self, theta: &[f64], i: usize, grad: &mut [f64]) -> f64 {
        let r = &self.rows[i];
        let (a, b, c, e, g) = (theta[0], theta[1], theta[2], theta[3], theta[4]);
        let power = r.rho_star.powf(b) * r.d_star.powf(c) * r.ar.powf(e);
        let decay = (-g * (r.u_star - 1.0)).exp();
        let f = a * power * (1.0 - decay);
        grad[0] = power * (1.0 - decay);
        grad[1] = f * r.rho_star.ln();
        grad[2] = f * r.d_star.ln();
        grad[3] = f * r.ar.ln();
        grad[4] = a * power * (r.u_star - 1.0) * decay;
        f
    }
}

fn range(values: impl Iterator<Item = f64>) -> [f64; 2] {
    values.fold([f64::INFINITY, f64::NEG_INFINITY], |[lo, hi], v| {
        [lo.min(v), hi.max(v)]
    })
}

/// Fits [`CORRELATION_FORM`] to sweep rows by Levenberg–Marquardt (the same
/// machinery as [`fit_mixing_curve`]). Start values: for each of a few g
/// (0.5, 1, 2, 4, 8), a, b, c, e from the linear least-squares fit of
/// ln Me − ln(1 − e^(−g(u*−1))) on ln ρ*, ln d*, ln AR; the g with the
/// smallest residual starts the nonlinear fit.
///
/// Every row needs ρ*, d*, AR > 0, u* > 1 and Me > 0; each of ρ*, d*, AR and
/// u* must vary over the rows (else its parameter is not identifiable).
pub fn fit_correlation(rows: &[SweepRow]) -> Result<Correlation, MixingError> {
    for (i, r) in rows.iter().enumerate() {
        let ok = [r.rho_star, r.d_star, r.ar, r.me]
            .iter()
            .all(|v| v.is_finite() && *v > 0.0)
            && r.u_star.is_finite()
            && r.u_star > 1.0;
        if !ok {
            return Err(MixingError::Data(format!(
                "row {}: need rho_star, d_star, ar, me > 0 and u_star > 1, got {r:?}",
                i + 1
            )));
        }
    }
    if rows.len() <= 5 {
        return Err(MixingError::Data(format!(
            "{} rows cannot determine 5 parameters (need at least 6)",
            rows.len()
        )));
    }
    let ranges = DataRanges {
        rho_star: range(rows.iter().map(|r| r.rho_star)),
        d_star: range(rows.iter().map(|r| r.d_star)),
        u_star: range(rows.iter().map(|r| r.u_star)),
        ar: range(rows.iter().map(|r| r.ar)),
        me: range(rows.iter().map(|r| r.me)),
    };
    for (name, [lo, hi]) in [
        ("rho_star", ranges.rho_star),
        ("d_star", ranges.d_star),
        ("u_star", ranges.u_star),
        ("ar", ranges.ar),
    ] {
        if hi <= lo {
            return Err(MixingError::Data(format!(
                "{name} is {lo} in every row: its parameter cannot be fitted; vary it in the sweep"
            )));
        }
    }
    let mut best: Option<(f64, Vec<f64>)> = None;
    for g in [0.5, 1.0, 2.0, 4.0, 8.0] {
        if let Some((ssr, theta)) = log_linear_start(rows, g)
            && best.as_ref().is_none_or(|(s, _)| ssr < *s)
        {
            best = Some((ssr, theta));
        }
    }
    let start = best
        .map(|(_, theta)| theta)
        .ok_or_else(|| MixingError::Data("the rows give no starting point (singular)".into()))?;
    let model = CorrelationModel { rows };
    let fit = least_squares(&model, &start).map_err(MixingError::Data)?;
    Ok(Correlation {
        form: CORRELATION_FORM.to_string(),
        parameters: CorrelationParams::from_slice(&fit.theta),
        std_err: CorrelationParams::from_slice(&fit.std_err),
        r2: fit.r2,
        residual_std: fit.residual_std,
        rows: rows.len(),
        ranges,
    })
}

/// Linear least squares of ln Me − ln S(g) on [1, ln ρ*, ln d*, ln AR]:
/// returns (SSR in Me, [a, b, c, e, g]).
fn log_linear_start(rows: &[SweepRow], g: f64) -> Option<(f64, Vec<f64>)> {
    let n = rows.len();
    let x = DMatrix::from_fn(n, 4, |i, k| {
        let r = &rows[i];
        match k {
            0 => 1.0,
            1 => r.rho_star.ln(),
            2 => r.d_star.ln(),
            _ => r.ar.ln(),
        }
    });
    let y = DVector::from_fn(n, |i, _| {
        let r = &rows[i];
        r.me.ln() - (1.0 - (-g * (r.u_star - 1.0)).exp()).ln()
    });
    let beta = (x.transpose() * &x).cholesky()?.solve(&(x.transpose() * y));
    let theta = vec![beta[0].exp(), beta[1], beta[2], beta[3], g];
    let p = CorrelationParams::from_slice(&theta);
    let ssr = rows
        .iter()
        .map(|r| (p.predict(r.rho_star, r.d_star, r.u_star, r.ar) - r.me).powi(2))
        .sum::<f64>();
    ssr.is_finite().then_some((ssr, theta))
}

/// The values of one group for which the correlation reaches a target Me,
/// an interval [min, max] (`None` = unbounded on that side).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Reach {
    /// Smallest value that reaches the target, in the group's unit (−; `None`:
    /// any small value does).
    pub min: Option<f64>,
    /// Largest value that reaches the target (`None`: any large value does).
    pub max: Option<f64>,
    /// No positive value reaches the target.
    pub none: bool,
}

/// The inverse use of a correlation for one bed.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Design {
    /// Target equilibrium index, −.
    pub target_me: f64,
    /// The ρ* that reach the target at the given d*, u*, AR.
    pub rho_star: Reach,
    /// The correlation's Me at `rho_star.max` (the largest ρ*), −.
    pub predicted_me_at_rho_star_max: Option<f64>,
    /// The AR that reach the target at ρ* = `ar_at_rho_star`, d* and u*.
    pub ar: Reach,
    /// The ρ* of the AR range: the one asked for, else the largest (or
    /// smallest) ρ* found, else 1, −.
    pub ar_at_rho_star: f64,
    /// Whether the ρ* and AR bounds lie inside the fitted data's ranges
    /// (else they are extrapolations).
    pub within_data: bool,
}

impl Correlation {
    /// Me predicted for (ρ*, d*, u*, AR), −.
    pub fn predict(&self, rho_star: f64, d_star: f64, u_star: f64, ar: f64) -> f64 {
        self.parameters.predict(rho_star, d_star, u_star, ar)
    }

    /// The inverse design: the largest ρ* that still reaches `target_me`
    /// for the given d*, u*, AR, and the range of AR that does (at `rho_star`
    /// if given, else at that largest ρ*).
    ///
    /// The form is a power law in ρ* (and in AR), so Me is monotonic in ρ*
    /// with the sign of b (in AR with the sign of e) and each bound is the
    /// unique root of Me(x) = target, solved in closed form:
    /// x = (target / (Me at x = 1))^(1/exponent). With b < 0 (heavier jetsam
    /// segregates more, the usual case) the ρ* that reach the target are
    /// (0, ρ*_max]; with b > 0 they are [ρ*_min, ∞) and there is no largest.
    pub fn design(
        &self,
        target_me: f64,
        d_star: f64,
        u_star: f64,
        ar: f64,
        rho_star: Option<f64>,
    ) -> Result<Design, MixingError> {
        let p = &self.parameters;
        design_separable(
            &SeparableForm {
                predict: &|r, d, u, a| p.predict(r, d, u, a),
                rho_exponent: p.b,
                ar_exponent: p.e,
                ranges: Some(&self.ranges),
            },
            target_me,
            d_star,
            u_star,
            ar,
            rho_star,
        )
    }
}

/// A correlation that is a power law in ρ* and in AR (Me = C·ρ*^b·AR^e with C
/// depending on d* and u* only): the saturating form above and
/// `spout correlate --form power`'s a·ρ*^b·d*^c·AR^e·(u* − 1)^f.
pub struct SeparableForm<'a> {
    /// Me predicted for (ρ*, d*, u*, AR), −.
    pub predict: &'a dyn Fn(f64, f64, f64, f64) -> f64,
    /// The exponents b of ρ* and e of AR, −.
    pub rho_exponent: f64,
    pub ar_exponent: f64,
    /// The fitted data's ranges (`None`: unknown, and the design then
    /// reports `within_data = false`: it cannot say it is not an extrapolation).
    pub ranges: Option<&'a DataRanges>,
}

/// The inverse design of a [`SeparableForm`] (see [`Correlation::design`]).
pub fn design_separable(
    form: &SeparableForm<'_>,
    target_me: f64,
    d_star: f64,
    u_star: f64,
    ar: f64,
    rho_star: Option<f64>,
) -> Result<Design, MixingError> {
    if !(target_me.is_finite() && target_me > 0.0 && target_me <= 1.0) {
        return Err(MixingError::Data(format!(
            "the target Me must lie in (0, 1], got {target_me}"
        )));
    }
    for (name, v) in [("d_star", d_star), ("ar", ar)] {
        if !(v.is_finite() && v > 0.0) {
            return Err(MixingError::Data(format!("{name} must be > 0, got {v}")));
        }
    }
    if !(u_star.is_finite() && u_star > 1.0) {
        return Err(MixingError::Data(format!(
            "u_star must be > 1 (a fluidized bed), got {u_star}"
        )));
    }
    if let Some(r) = rho_star
        && !(r.is_finite() && r > 0.0)
    {
        return Err(MixingError::Data(format!("rho_star must be > 0, got {r}")));
    }
    let predict = form.predict;
    let reach = |base: f64, exponent: f64| -> Reach {
        // Me(x) = base·x^exponent ≥ target.
        if !(base.is_finite() && base > 0.0) {
            return Reach {
                min: None,
                max: None,
                none: true,
            };
        }
        if exponent == 0.0 {
            let all = base >= target_me;
            return Reach {
                min: None,
                max: None,
                none: !all,
            };
        }
        let root = (target_me / base).powf(1.0 / exponent);
        if exponent < 0.0 {
            Reach {
                min: None,
                max: Some(root),
                none: false,
            }
        } else {
            Reach {
                min: Some(root),
                max: None,
                none: false,
            }
        }
    };
    let rho = reach(predict(1.0, d_star, u_star, ar), form.rho_exponent);
    let rho_for_ar = rho_star.or(rho.max).or(rho.min).unwrap_or(1.0);
    let ar_reach = reach(predict(rho_for_ar, d_star, u_star, 1.0), form.ar_exponent);
    let inside = |v: Option<f64>, [lo, hi]: [f64; 2]| v.is_none_or(|v| v >= lo && v <= hi);
    let within_data = form.ranges.is_some_and(|r| {
        inside(rho.max, r.rho_star)
            && inside(rho.min, r.rho_star)
            && inside(ar_reach.max, r.ar)
            && inside(ar_reach.min, r.ar)
    });
    Ok(Design {
        target_me,
        predicted_me_at_rho_star_max: rho.max.map(|r| predict(r, d_star, u_star, ar)),
        rho_star: rho,
        ar: ar_reach,
        ar_at_rho_star: rho_for_ar,
        within_data,
    })
}
