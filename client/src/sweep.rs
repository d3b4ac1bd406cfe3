//! Mixing studies that run many cases: `spout sweep` (a parameter sweep of a
//! binary base case over ρ*, d*, u*, AR and seeds) and `spout compare-beds`
//! (the same mixture in a spouted and a fluidized bed). See docs/mixing.md,
//! "Sweeps and bed comparison".

use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result, bail};
use serde::Deserialize;
use serde_json::Value;
use spout_server::artifacts::{self, ChartSeries, chart_svg};
use spout_solver::case::{Dimension, Inlet, InletKind};
use spout_solver::mixing::MixingFit;
use spout_solver::simulation::NoObserver;
use spout_solver::{Case, RunResult, Simulation};

use crate::remote::{Api, str_of};

/// Packing porosity assumed for the static bed of spheres (slab mode) when
/// AR sets the solid volume, −.
pub const STATIC_POROSITY: f64 = 0.4;
/// Area porosity assumed for the static bed of disks (disk mode), −: the
/// settled disk beds of docs/mixing.md's study fill 0.82–0.85 of the area
/// under their top particle.
pub const STATIC_POROSITY_DISK: f64 = 0.15;

/// The `seeds` of a sweep: a count (seeds 1..=n) or the list itself.
#[derive(Debug, Clone, Deserialize)]
#[serde(untagged)]
pub enum Seeds {
    Count(u64),
    List(Vec<u64>),
}

/// How the points of a sweep are laid out.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Design {
    /// The Cartesian product of every list.
    #[default]
    Grid,
    /// From the first value of every list, vary one list at a time.
    OneAtATime,
}

/// What stays fixed when d* changes the jetsam's diameter.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Keep {
    /// Each species' solid volume (counts follow from the diameters).
    #[default]
    Volume,
    /// Each species' particle count.
    Count,
}

/// SWEEP.json.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SweepSpec {
    /// The binary base case: a case object, or the path of a case file
    /// (relative to the SWEEP.json's folder).
    pub base: Value,
    #[serde(default)]
    pub rho_star: Option<Vec<f64>>,
    #[serde(default)]
    pub d_star: Option<Vec<f64>>,
    #[serde(default)]
    pub u_star: Option<Vec<f64>>,
    #[serde(default)]
    pub ar: Option<Vec<f64>>,
    #[serde(default)]
    pub seeds: Option<Seeds>,
    #[serde(default)]
    pub design: Design,
    #[serde(default)]
    pub keep: Keep,
    /// Which estimate of Me the `me` column (and the summary) holds.
    #[serde(default)]
    pub me_from: MeFrom,
}

/// The estimate of the equilibrium index a sweep reports as `me`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum MeFrom {
    /// Me of the first-order fit of M(t) (empty when the fit did not converge).
    #[default]
    Fit,
    /// The mean of M over the last quarter of the run ([`late_mixing`]): also
    /// defined for curves the first-order form cannot follow (a bed that
    /// mixes, then segregates again).
    LateMean,
}

/// Share of the run (in time, at its end) over which [`late_mixing`] averages, −.
pub const LATE_FRACTION: f64 = 0.25;

/// Mean and sample standard deviation of M over the samples of the last
/// [`LATE_FRACTION`] of the series' time span (t ≥ t_first + 0.75·(t_last −
/// t_first)); `None` with fewer than 2 such samples. The deviation is that of
/// the samples (the bed's fluctuation), not a standard error: successive
/// samples are correlated.
pub fn late_mixing(series: &[[f64; 2]]) -> Option<(f64, f64)> {
    let (first, last) = (series.first()?[0], series.last()?[0]);
    let from = first + (1.0 - LATE_FRACTION) * (last - first);
    let m: Vec<f64> = series
        .iter()
        .filter(|p| p[0] >= from)
        .map(|p| p[1])
        .collect();
    crate::stats::mean_and_sd(&m)
}

/// One point of the sweep (before seeds).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Point {
    pub rho_star: f64,
    pub d_star: f64,
    /// `None` only when the base case gives no gas velocity and u* is not swept.
    pub u_star: Option<f64>,
    pub ar: f64,
}

/// One derived case of the sweep.
#[derive(Debug, Clone)]
pub struct PlannedCase {
    /// Case number (file name NNN).
    pub index: usize,
    /// Index of its point (cases of one point differ only in the seed).
    pub point_index: usize,
    pub point: Point,
    pub seed: u64,
    pub case: Case,
}

/// The binary base case and what the sweep derives from it.
#[derive(Debug, Clone)]
pub struct Base {
    pub case: Case,
    /// Index of the flotsam species in `case.species`.
    pub flotsam: usize,
    /// Index of the jetsam species (the heavier particle, `scene.jetsam`).
    pub jetsam: usize,
    /// The base's own ρ*, d*, u* (if it gives a gas velocity) and AR.
    pub point: Point,
    /// Solid amount per species ([`solid_amount`]: m³ in slab mode, m² in
    /// disk mode).
    pub volumes: Vec<f64>,
}

/// The solid one particle of diameter `d` (m) brings to the bed of `case`:
/// its sphere volume πd³/6 (m³) in slab mode, its disk area πd²/4 (m²) in
/// disk mode (one layer: the bed height follows the area).
fn solid_amount(case: &Case, d: f64) -> f64 {
    match case.physics.dimension {
        Dimension::Slab => std::f64::consts::PI * d * d * d / 6.0,
        Dimension::Disk => std::f64::consts::PI * d * d / 4.0,
    }
}

/// The solid amount of a static bed of aspect ratio `ar` in `case`:
/// AR·W·W·D·(1 − 0.4) m³ (slab), AR·W·W·(1 − 0.15) m² (disk).
fn static_amount(case: &Case, ar: f64) -> f64 {
    let w = case.bed.width;
    match case.physics.dimension {
        Dimension::Slab => ar * w * w * case.bed.depth * (1.0 - STATIC_POROSITY),
        Dimension::Disk => ar * w * w * (1.0 - STATIC_POROSITY_DISK),
    }
}

/// The static bed aspect ratio of a solid amount `v` ([`solid_amount`]) in
/// the bed of `case`.
fn aspect_ratio(case: &Case, v: f64) -> f64 {
    v / static_amount(case, 1.0)
}

/// The total solid amount of the particles of `case`.
fn total_amount(case: &Case) -> f64 {
    case.species
        .iter()
        .map(|s| s.count as f64 * solid_amount(case, s.diameter))
        .sum()
}

impl Base {
    /// Checks the base case (valid, exactly two species) and reads its own
    /// ρ*, d*, u*, AR.
    pub fn new(case: Case) -> Result<Base> {
        let scene = case
            .validate()
            .map_err(|e| crate::case_error(Path::new("the base case"), e))?;
        if case.species.len() != 2 {
            bail!(
                "the base case must be a binary mixture (2 species), it has {}",
                case.species.len()
            );
        }
        let jetsam = scene
            .jetsam
            .context("the base case has no jetsam species")? as usize;
        let flotsam = 1 - jetsam;
        let (f, j) = (&case.species[flotsam], &case.species[jetsam]);
        let volumes: Vec<f64> = case
            .species
            .iter()
            .map(|s| s.count as f64 * solid_amount(&case, s.diameter))
            .collect();
        let u_star = match (case.gas.u_over_umf, case.gas.superficial_velocity) {
            (Some(r), _) => Some(r),
            (None, Some(u)) => Some(u / scene.mixture_umf),
            (None, None) => None,
        };
        let point = Point {
            rho_star: j.density / f.density,
            d_star: j.diameter / f.diameter,
            u_star,
            ar: aspect_ratio(&case, volumes.iter().sum()),
        };
        Ok(Base {
            case,
            flotsam,
            jetsam,
            point,
            volumes,
        })
    }

    /// The case of `point` with `seed` (not validated here).
    pub fn derive(&self, point: &Point, seed: u64, keep: Keep, ar_given: bool) -> Case {
        let mut case = self.case.clone();
        let f = self.flotsam;
        let j = self.jetsam;
        let (rho_f, d_f) = (case.species[f].density, case.species[f].diameter);
        case.species[j].density = point.rho_star * rho_f;
        case.species[j].diameter = point.d_star * d_f;
        let base_total: f64 = self.volumes.iter().sum();
        // The solid volume each species should hold: AR's, split in the base
        // shares, or the base's own (keep: volume); keep: count keeps counts.
        let volumes: Option<Vec<f64>> = if ar_given {
            let total = static_amount(&case, point.ar);
            Some(
                self.volumes
                    .iter()
                    .map(|v| total * v / base_total)
                    .collect(),
            )
        } else if keep == Keep::Volume {
            Some(self.volumes.clone())
        } else {
            None
        };
        if let Some(volumes) = volumes {
            for (k, v) in volumes.into_iter().enumerate() {
                let per = solid_amount(&case, case.species[k].diameter);
                case.species[k].count = (v / per).round() as usize;
            }
        }
        if let Some(u) = point.u_star {
            case.gas.u_over_umf = Some(u);
            case.gas.superficial_velocity = None;
        }
        case.run.seed = seed;
        case
    }
}

/// The values of one swept parameter, checked positive and finite.
fn values(name: &str, list: &Option<Vec<f64>>, base: f64) -> Result<Vec<f64>> {
    match list {
        None => Ok(vec![base]),
        Some(list) if list.is_empty() => {
            bail!("{name}: an empty list (omit it to keep the base case's value)")
        }
        Some(list) => {
            for (i, v) in list.iter().enumerate() {
                if !(v.is_finite() && *v > 0.0) {
                    bail!("{name}[{i}]: must be a positive number, got {v}");
                }
            }
            Ok(list.clone())
        }
    }
}

/// The seeds of a sweep.
fn seed_list(seeds: &Option<Seeds>, base: u64) -> Result<Vec<u64>> {
    match seeds {
        None => Ok(vec![base]),
        Some(Seeds::Count(0)) => bail!("seeds: give at least 1 seed"),
        Some(Seeds::Count(n)) => Ok((1..=*n).collect()),
        Some(Seeds::List(list)) if list.is_empty() => bail!("seeds: an empty list"),
        Some(Seeds::List(list)) => Ok(list.clone()),
    }
}

/// The points of the sweep in order (ρ* slowest, AR fastest).
pub fn points(spec: &SweepSpec, base: &Point) -> Result<Vec<Point>> {
    let rho = values("rho_star", &spec.rho_star, base.rho_star)?;
    let d = values("d_star", &spec.d_star, base.d_star)?;
    let u: Vec<Option<f64>> = match (&spec.u_star, base.u_star) {
        (None, u0) => vec![u0],
        (Some(_), u0) => values("u_star", &spec.u_star, u0.unwrap_or(1.0))?
            .into_iter()
            .map(Some)
            .collect(),
    };
    let ar = values("ar", &spec.ar, base.ar)?;
    let mut out = Vec::new();
    match spec.design {
        Design::Grid => {
            for &rho_star in &rho {
                for &d_star in &d {
                    for &u_star in &u {
                        for &ar in &ar {
                            out.push(Point {
                                rho_star,
                                d_star,
                                u_star,
                                ar,
                            });
                        }
                    }
                }
            }
        }
        Design::OneAtATime => {
            let first = Point {
                rho_star: rho[0],
                d_star: d[0],
                u_star: u[0],
                ar: ar[0],
            };
            out.push(first);
            out.extend(rho[1..].iter().map(|&rho_star| Point { rho_star, ..first }));
            out.extend(d[1..].iter().map(|&d_star| Point { d_star, ..first }));
            out.extend(u[1..].iter().map(|&u_star| Point { u_star, ..first }));
            out.extend(ar[1..].iter().map(|&ar| Point { ar, ..first }));
        }
    }
    Ok(out)
}

/// Reads SWEEP.json: the spec and its base case (a path is relative to the
/// file's folder).
pub fn read_spec(path: &Path) -> Result<(SweepSpec, Base)> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let spec: SweepSpec = serde_json::from_str(&text)
        .with_context(|| format!("{} is not a sweep file", path.display()))?;
    let case = match &spec.base {
        Value::String(file) => {
            let file = path.parent().unwrap_or(Path::new(".")).join(file);
            crate::read_case(&file)?
        }
        value @ Value::Object(_) => {
            Case::from_value(value.clone()).map_err(|e| crate::case_error(path, e))?
        }
        _ => bail!(
            "{}: base must be a case object or the path of a case file",
            path.display()
        ),
    };
    let base = Base::new(case).with_context(|| format!("{}: base", path.display()))?;
    Ok((spec, base))
}

/// Every derived case, validated: the first invalid case refuses the sweep,
/// naming the case and its fields.
pub fn plan(spec: &SweepSpec, base: &Base) -> Result<Vec<PlannedCase>> {
    if spec.keep == Keep::Count && spec.ar.is_some() {
        bail!(
            "keep: \"count\" keeps the particle counts, so ar cannot set the solid volume: \
             drop ar or use keep: \"volume\""
        );
    }
    let seeds = seed_list(&spec.seeds, base.case.run.seed)?;
    let points = points(spec, &base.point)?;
    let mut planned = Vec::new();
    for (point_index, point) in points.iter().enumerate() {
        for &seed in &seeds {
            let index = planned.len();
            let mut case = base.derive(point, seed, spec.keep, spec.ar.is_some());
            case.name = format!("{}-{index:03}", base.case.name);
            // With keep: count (or a kept volume), the row's AR is that of the
            // solids asked for.
            let mut point = *point;
            if spec.ar.is_none() {
                point.ar = if spec.keep == Keep::Count {
                    aspect_ratio(&case, total_amount(&case))
                } else {
                    base.point.ar
                };
            }
            planned.push(PlannedCase {
                index,
                point_index,
                point,
                seed,
                case,
            });
        }
    }
    let mut problems = Vec::new();
    for p in &planned {
        if let Err(err) = p.case.validate() {
            let label = format!("case {:03} ({})", p.index, describe(&p.point, p.seed));
            problems.push(format!("{:#}", crate::case_error(Path::new(&label), err)));
        }
    }
    if !problems.is_empty() {
        bail!(
            "the sweep is refused: {} of {} derived cases are invalid\n{}",
            problems.len(),
            planned.len(),
            problems.join("\n")
        );
    }
    Ok(planned)
}

fn describe(p: &Point, seed: u64) -> String {
    let u = p.u_star.map_or("-".to_string(), |u| format!("{u}"));
    format!(
        "rho*={} d*={} u*={u} AR={:.4} seed {seed}",
        p.rho_star, p.d_star, p.ar
    )
}

/// How one run ended.
#[derive(Debug, Clone)]
pub struct RunRecord {
    /// `completed`, `equilibrium`, … or `failed:<code>`.
    pub status: String,
    /// The error's message when the run failed.
    pub error: Option<String>,
    pub result: Option<RunResult>,
    pub wall_s: f64,
}

impl RunRecord {
    fn failed(code: &str, message: String, wall_s: f64) -> RunRecord {
        RunRecord {
            status: format!("failed:{code}"),
            error: Some(message),
            result: None,
            wall_s,
        }
    }

    fn fit(&self) -> Option<&MixingFit> {
        self.result.as_ref()?.mixing.as_ref().map(|m| &m.fit)
    }

    fn me(&self) -> Option<f64> {
        self.fit()?.equilibrium()
    }

    /// [`late_mixing`] of the run's M(t).
    fn late(&self) -> Option<(f64, f64)> {
        late_mixing(&self.result.as_ref()?.mixing.as_ref()?.series)
    }

    /// The Me estimate `from` asks for.
    fn me_as(&self, from: MeFrom) -> Option<f64> {
        match from {
            MeFrom::Fit => self.me(),
            MeFrom::LateMean => self.late().map(|(m, _)| m),
        }
    }

    fn decay_rate(&self) -> Option<f64> {
        self.fit()?.decay_rate()
    }

    fn pressure_drop(&self) -> Option<f64> {
        self.result.as_ref()?.pressure_drop.as_ref().map(|s| s.mean)
    }

    fn summary(&self) -> String {
        let fit = self.fit_summary();
        match self.late() {
            Some((m, sd)) => format!("{fit}, late M = {m:.4} (sd {sd:.4})"),
            None => fit,
        }
    }

    fn fit_summary(&self) -> String {
        match (&self.result, &self.error) {
            (_, Some(e)) => format!("{}: {e}", self.status),
            (Some(_), None) => match self.fit() {
                Some(MixingFit::Converged {
                    equilibrium,
                    equilibrium_std_err,
                    ..
                }) => format!(
                    "{}, Me = {equilibrium:.4} ± {equilibrium_std_err:.4}",
                    self.status
                ),
                Some(MixingFit::NotConverged { .. }) => {
                    format!("{}, M(t) not fitted", self.status)
                }
                None => format!("{}, no mixing index", self.status),
            },
            (None, None) => self.status.clone(),
        }
    }
}

/// Runs one case in-process on `pool`; writes its artifacts (or error.json) to `dir`.
fn run_local(case: &Case, pool: &rayon::ThreadPool, dir: &Path) -> Result<RunRecord> {
    let scene = case
        .validate()
        .map_err(|e| crate::case_error(Path::new(&case.name), e))?;
    let start = Instant::now();
    let (result, state, partial) = pool.install(|| {
        let mut sim = Simulation::new(scene);
        let result = sim.run(&mut NoObserver);
        let partial = result
            .as_ref()
            .err()
            .map(|e| crate::failure_record(e, &sim));
        (result, artifacts::FinalState::capture(&sim), partial)
    });
    let wall_s = start.elapsed().as_secs_f64();
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    crate::clear_run_records(dir)?;
    match result {
        Ok(result) => {
            let json = serde_json::to_string_pretty(&result)?;
            artifacts::write_all(dir, &json, &result, &state)
                .with_context(|| format!("writing results to {}", dir.display()))?;
            Ok(RunRecord {
                status: status_name(&result),
                error: None,
                wall_s: result.timing.wall_s,
                result: Some(result),
            })
        }
        Err(err) => {
            let record = RunRecord::failed(err.code(), err.to_string(), wall_s);
            // The error with the series sampled before it (as spout run).
            let body = partial.unwrap_or_else(
                || serde_json::json!({"error": {"code": err.code(), "message": err.to_string()}}),
            );
            write_error_json(dir, &body)?;
            Ok(record)
        }
    }
}

fn status_name(result: &RunResult) -> String {
    serde_json::to_value(result.status)
        .ok()
        .and_then(|v| v.as_str().map(str::to_string))
        .unwrap_or_else(|| format!("{:?}", result.status).to_lowercase())
}

fn write_error(dir: &Path, code: &str, message: &str) -> Result<()> {
    write_error_json(
        dir,
        &serde_json::json!({"error": {"code": code, "message": message}}),
    )
}

fn write_error_json(dir: &Path, body: &serde_json::Value) -> Result<()> {
    let path = dir.join("error.json");
    std::fs::write(&path, serde_json::to_string_pretty(body)? + "\n")
        .with_context(|| format!("writing {}", path.display()))
}

/// The record of a finished server job, its files downloaded into `dir`.
async fn collect_remote(api: &Api, id: &str, dir: &Path) -> Result<RunRecord> {
    let job = api.wait(id).await?;
    let status = str_of(&job, "status").to_string();
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    if status != "succeeded" {
        crate::clear_run_records(dir)?;
        let code = job["error"]["code"].as_str().unwrap_or(&status).to_string();
        let message = job["error"]["message"]
            .as_str()
            .unwrap_or("the job ended without a result")
            .to_string();
        write_error(dir, &code, &message)?;
        return Ok(RunRecord::failed(&code, message, 0.0));
    }
    api.download(id, dir).await?;
    let path = dir.join("result.json");
    let text =
        std::fs::read_to_string(&path).with_context(|| format!("reading {}", path.display()))?;
    let result: RunResult = serde_json::from_str(&text)
        .with_context(|| format!("{} is not a run result", path.display()))?;
    Ok(RunRecord {
        status: status_name(&result),
        error: None,
        wall_s: result.timing.wall_s,
        result: Some(result),
    })
}

fn cell(v: Option<f64>, digits: usize) -> String {
    v.map_or(String::new(), |v| format!("{v:.digits$}"))
}

/// The header of sweep.csv (readable by `spout correlate`).
pub const SWEEP_CSV_HEADER: &str = "case,rho_star,d_star,u_star,ar,seed,status,me,me_std_err,\
     decay_rate,r2,pressure_drop,wall_s,me_fit,m_late,m_late_std";

/// sweep.csv: one row per run; `me` is the estimate `from` asks for.
pub fn sweep_csv(cases: &[PlannedCase], records: &[RunRecord], from: MeFrom) -> String {
    let mut out = format!("{SWEEP_CSV_HEADER}\n");
    for (p, r) in cases.iter().zip(records) {
        let (me_err, r2) = match r.fit() {
            Some(MixingFit::Converged {
                equilibrium_std_err,
                r2,
                ..
            }) => (Some(*equilibrium_std_err), Some(*r2)),
            _ => (None, None),
        };
        let late = r.late();
        let me_err = if from == MeFrom::Fit { me_err } else { None };
        let _ = writeln!(
            out,
            "{:03},{},{},{},{},{},{},{},{},{},{},{},{:.3},{},{},{}",
            p.index,
            p.point.rho_star,
            p.point.d_star,
            p.point.u_star.map_or(String::new(), |u| u.to_string()),
            fmt_ar(p.point.ar),
            p.seed,
            r.status,
            cell(r.me_as(from), 6),
            cell(me_err, 6),
            cell(r.decay_rate(), 6),
            cell(r2, 6),
            cell(r.pressure_drop(), 3),
            r.wall_s,
            cell(r.me(), 6),
            cell(late.map(|l| l.0), 6),
            cell(late.map(|l| l.1), 6),
        );
    }
    out
}

/// AR to 6 significant digits (it is computed, not typed, when not swept).
fn fmt_ar(ar: f64) -> String {
    let s = format!("{ar:.6e}");
    s.parse::<f64>().map_or(s, |v| v.to_string())
}

/// One row of sweep_summary.csv.
#[derive(Debug, Clone, PartialEq)]
pub struct SummaryRow {
    pub point: Point,
    /// Runs of the point.
    pub runs: usize,
    /// Runs with a converged Me.
    pub n: usize,
    pub me_mean: Option<f64>,
    /// Sample standard deviation of Me over the seeds (n ≥ 2).
    pub me_spread: Option<f64>,
    pub me_min: Option<f64>,
    pub me_max: Option<f64>,
    pub decay_rate_mean: Option<f64>,
    pub pressure_drop_mean: Option<f64>,
}

fn mean(v: &[f64]) -> Option<f64> {
    (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64)
}

/// One row per point over its seeds.
pub fn summarize(cases: &[PlannedCase], records: &[RunRecord], from: MeFrom) -> Vec<SummaryRow> {
    let points = cases
        .iter()
        .map(|c| c.point_index)
        .max()
        .map_or(0, |m| m + 1);
    let mut rows = Vec::new();
    for k in 0..points {
        let group: Vec<(&PlannedCase, &RunRecord)> = cases
            .iter()
            .zip(records)
            .filter(|(c, _)| c.point_index == k)
            .collect();
        let Some((first, _)) = group.first() else {
            continue;
        };
        let me: Vec<f64> = group.iter().filter_map(|(_, r)| r.me_as(from)).collect();
        let rates: Vec<f64> = group.iter().filter_map(|(_, r)| r.decay_rate()).collect();
        let dp: Vec<f64> = group
            .iter()
            .filter_map(|(_, r)| r.pressure_drop())
            .collect();
        let me_mean = mean(&me);
        let me_spread = crate::stats::mean_and_sd(&me).map(|(_, sd)| sd);
        rows.push(SummaryRow {
            point: first.point,
            runs: group.len(),
            n: me.len(),
            me_mean,
            me_spread,
            me_min: me.iter().copied().reduce(f64::min),
            me_max: me.iter().copied().reduce(f64::max),
            decay_rate_mean: mean(&rates),
            pressure_drop_mean: mean(&dp),
        });
    }
    rows
}

/// sweep_summary.csv.
pub fn summary_csv(rows: &[SummaryRow]) -> String {
    let mut out = String::from(
        "rho_star,d_star,u_star,ar,runs,n,me_mean,me_spread,me_min,me_max,decay_rate_mean,\
         pressure_drop_mean\n",
    );
    for r in rows {
        let _ = writeln!(
            out,
            "{},{},{},{},{},{},{},{},{},{},{},{}",
            r.point.rho_star,
            r.point.d_star,
            r.point.u_star.map_or(String::new(), |u| u.to_string()),
            fmt_ar(r.point.ar),
            r.runs,
            r.n,
            cell(r.me_mean, 6),
            cell(r.me_spread, 6),
            cell(r.me_min, 6),
            cell(r.me_max, 6),
            cell(r.decay_rate_mean, 6),
            cell(r.pressure_drop_mean, 3),
        );
    }
    out
}

type Getter = fn(&Point) -> f64;

fn get_rho(p: &Point) -> f64 {
    p.rho_star
}
fn get_d(p: &Point) -> f64 {
    p.d_star
}
fn get_u(p: &Point) -> f64 {
    p.u_star.unwrap_or(f64::NAN)
}
fn get_ar(p: &Point) -> f64 {
    p.ar
}

/// The swept parameters: column name, axis label, value.
const PARAMS: [(&str, &str, Getter); 4] = [
    ("rho_star", "density ratio rho* (-)", get_rho),
    ("d_star", "diameter ratio d* (-)", get_d),
    ("u_star", "u/u_mf (-)", get_u),
    ("ar", "aspect ratio AR (-)", get_ar),
];

fn same(a: f64, b: f64) -> bool {
    a == b || a.is_nan() && b.is_nan()
}

/// Indices (into [`PARAMS`]) of the parameters that vary over `rows`.
fn varying(rows: &[SummaryRow]) -> Vec<usize> {
    (0..PARAMS.len())
        .filter(|&k| {
            let get = PARAMS[k].2;
            rows.iter()
                .any(|r| !same(get(&r.point), get(&rows[0].point)))
        })
        .collect()
}

/// Mean Me (markers) with min–max bars of `rows` against parameter `k`.
fn me_chart(rows: &[SummaryRow], k: usize, title: &str) -> String {
    let (_, label, get) = PARAMS[k];
    let means: Vec<[f64; 2]> = rows
        .iter()
        .filter_map(|r| r.me_mean.map(|m| [get(&r.point), m]))
        .collect();
    let bars: Vec<[[f64; 2]; 2]> = rows
        .iter()
        .filter_map(|r| Some([[get(&r.point), r.me_min?], [get(&r.point), r.me_max?]]))
        .collect();
    let mut series = vec![ChartSeries {
        points: &means,
        colour: "#1f77b4",
        markers: true,
    }];
    for bar in &bars {
        series.push(ChartSeries {
            points: bar,
            colour: "#1f77b4",
            markers: false,
        });
    }
    chart_svg(title, label, "Me (-)", &series)
}

/// sweep.svg: mean Me against the one varied parameter, with min–max bars;
/// `None` unless exactly one parameter varies.
pub fn sweep_svg(rows: &[SummaryRow]) -> Option<String> {
    if rows.is_empty() {
        return None;
    }
    match varying(rows).as_slice() {
        [k] => Some(me_chart(
            rows,
            *k,
            "Equilibrium mixing index over seeds (mean, min-max)",
        )),
        _ => None,
    }
}

/// With two or more varied parameters, one chart per parameter:
/// `sweep_<param>.svg` (param = rho_star, d_star, u_star, ar) over the
/// summary rows where every other parameter has the first point's value —
/// a one-at-a-time design's lines through its first point, or a grid's
/// slices through its first point. A parameter with fewer than 2 such rows
/// gets no chart. Returns (file name, SVG).
pub fn line_svgs(rows: &[SummaryRow]) -> Vec<(String, String)> {
    let Some(first) = rows.first() else {
        return Vec::new();
    };
    let varied = varying(rows);
    if varied.len() < 2 {
        return Vec::new();
    }
    let mut out = Vec::new();
    for &k in &varied {
        let line: Vec<SummaryRow> = rows
            .iter()
            .filter(|r| {
                varied
                    .iter()
                    .filter(|&&o| o != k)
                    .all(|&o| same(PARAMS[o].2(&r.point), PARAMS[o].2(&first.point)))
            })
            .cloned()
            .collect();
        if line.len() < 2 {
            continue;
        }
        let others: Vec<String> = varied
            .iter()
            .filter(|&&o| o != k)
            .map(|&o| format!("{}={}", PARAMS[o].0, fmt_ar(PARAMS[o].2(&first.point))))
            .collect();
        let title = format!("Me over seeds (mean, min-max); {}", others.join(", "));
        out.push((
            format!("sweep_{}.svg", PARAMS[k].0),
            me_chart(&line, k, &title),
        ));
    }
    out
}

/// `spout sweep SWEEP.json --out DIR [--server URL] [--threads N]`.
pub fn sweep(path: &Path, out: &Path, server: Option<&str>, threads: Option<usize>) -> Result<()> {
    let (spec, base) = read_spec(path)?;
    let cases = plan(&spec, &base)?;
    let n = cases.len();
    eprintln!(
        "sweep of {n} cases ({} points x {} seeds), {}",
        cases.last().map_or(0, |c| c.point_index + 1),
        seed_list(&spec.seeds, base.case.run.seed)?.len(),
        server.map_or("in-process".to_string(), |s| format!("on {s}"))
    );
    let cases_dir = out.join("cases");
    std::fs::create_dir_all(&cases_dir)
        .with_context(|| format!("creating {}", cases_dir.display()))?;
    for p in &cases {
        let file = cases_dir.join(format!("{:03}.json", p.index));
        std::fs::write(&file, serde_json::to_string_pretty(&p.case)? + "\n")
            .with_context(|| format!("writing {}", file.display()))?;
    }
    let run_dir = |p: &PlannedCase| out.join("runs").join(format!("{:03}", p.index));
    let progress = |k: usize, p: &PlannedCase, r: &RunRecord| {
        eprintln!(
            "[{}/{n}] case {:03} ({}): {} ({:.1} s)",
            k + 1,
            p.index,
            describe(&p.point, p.seed),
            r.summary(),
            r.wall_s
        );
    };
    let write = |name: &str, text: String| -> Result<PathBuf> {
        let file = out.join(name);
        std::fs::write(&file, text).with_context(|| format!("writing {}", file.display()))?;
        Ok(file)
    };
    // sweep.csv holds the rows of the runs done so far, rewritten after each
    // (a sweep stopped part-way, by an error or Ctrl-C, keeps them); an
    // earlier sweep's table goes first.
    let rows_so_far = |records: &[RunRecord]| {
        write(
            "sweep.csv",
            sweep_csv(&cases[..records.len()], records, spec.me_from),
        )
    };
    let mut records = Vec::with_capacity(n);
    rows_so_far(&records)?;
    match server {
        None => {
            let pool = crate::pool(threads)?;
            for (k, p) in cases.iter().enumerate() {
                let record = match run_local(&p.case, &pool, &run_dir(p)) {
                    Ok(record) => record,
                    Err(e) if records.is_empty() => return Err(e),
                    Err(e) => {
                        return Err(e.context(format!(
                            "the {} run(s) done before are in {}",
                            records.len(),
                            out.join("sweep.csv").display()
                        )));
                    }
                };
                // Stored before it is reported: a line on stderr means its row is in.
                records.push(record);
                rows_so_far(&records)?;
                progress(k, p, &records[k]);
            }
        }
        Some(url) => {
            let runtime = tokio::runtime::Builder::new_multi_thread()
                .enable_all()
                .build()
                .context("starting the async runtime")?;
            let collected = runtime.block_on(async {
                let api = Api::new(url)?;
                let mut ids = Vec::with_capacity(n);
                for (k, p) in cases.iter().enumerate() {
                    let submitted = match serde_json::to_string(&p.case) {
                        Ok(text) => api.submit(text).await,
                        Err(e) => Err(e.into()),
                    };
                    match submitted {
                        Ok(job) => ids.push(str_of(&job, "id").to_string()),
                        Err(e) => {
                            // Leave nothing running that no one will collect.
                            let cancelled = cancel_all(&api, &ids).await;
                            return Err(e.context(format!(
                                "submitting run {} of {n} to {}; cancelled the {cancelled} \
                                 job(s) already submitted",
                                k + 1,
                                api.base
                            )));
                        }
                    }
                }
                eprintln!("submitted {n} jobs to {}", api.base);
                for (k, (p, id)) in cases.iter().zip(&ids).enumerate() {
                    match collect_remote(&api, id, &run_dir(p)).await {
                        Ok(record) => {
                            records.push(record);
                            rows_so_far(&records)?;
                            progress(k, p, &records[k]);
                        }
                        Err(e) => {
                            // The jobs keep running (their results are not
                            // lost): say which, for `spout result`.
                            return Err(e.context(format!(
                                "collecting run {} of {n}; the jobs not yet collected are \
                                 still on the server: {}",
                                k + 1,
                                ids[k..].join(", ")
                            )));
                        }
                    }
                }
                anyhow::Ok(())
            });
            if let Err(e) = collected {
                if records.is_empty() {
                    return Err(e);
                }
                // What was collected is kept: the rows so far are in
                // sweep.csv (the files of those runs are in runs/ already).
                let file = out.join("sweep.csv");
                return Err(e.context(format!(
                    "the {} run(s) collected before are in {}",
                    records.len(),
                    file.display()
                )));
            }
        }
    }
    write("sweep.csv", sweep_csv(&cases, &records, spec.me_from))?;
    let summary = summarize(&cases, &records, spec.me_from);
    write("sweep_summary.csv", summary_csv(&summary))?;
    let mut chart = match sweep_svg(&summary) {
        Some(svg) => format!(", {}", write("sweep.svg", svg)?.display()),
        None => String::new(),
    };
    for (name, svg) in line_svgs(&summary) {
        let _ = write!(chart, ", {}", write(&name, svg)?.display());
    }
    let failed = records.iter().filter(|r| r.error.is_some()).count();
    let fitted = records.iter().filter(|r| r.me().is_some()).count();
    eprintln!(
        "done: {n} runs, {failed} failed, {fitted} with a fitted Me; wrote {}, {}{chart}",
        out.join("sweep.csv").display(),
        out.join("sweep_summary.csv").display()
    );
    Ok(())
}

/// Cancels the server jobs `ids` (best effort: a job that already ended, or
/// a server that no longer answers, is skipped); returns how many the
/// server accepted the cancel for. Used when a submit fails after some of
/// the sweep's jobs were submitted, so nothing is left running that no one
/// will collect.
async fn cancel_all(api: &Api, ids: &[String]) -> usize {
    let mut cancelled = 0;
    for id in ids {
        match api.cancel(id).await {
            Ok(_) => cancelled += 1,
            Err(e) => tracing::warn!(job = %id, error = %e, "could not cancel"),
        }
    }
    cancelled
}

/// The spouted and the fluidized bed of `case`, at the same u*.
pub fn compare_cases(case: &Case) -> Result<[(&'static str, Case); 2]> {
    let scene = case
        .validate()
        .map_err(|e| crate::case_error(Path::new("the case"), e))?;
    if !case.physics.gas {
        bail!("compare-beds compares gas inlets: the case needs physics.gas: true");
    }
    let u_star = match (case.gas.u_over_umf, case.gas.superficial_velocity) {
        (Some(r), _) => r,
        (None, Some(u)) => u / scene.mixture_umf,
        (None, None) => bail!("the case gives no gas velocity"),
    };
    let mut common = case.clone();
    common.gas.u_over_umf = Some(u_star);
    common.gas.superficial_velocity = None;
    let mut spouted = common.clone();
    spouted.name = format!("{}-spouted", case.name);
    if spouted.bed.inlet.kind != InletKind::Jet {
        spouted.bed.inlet = Inlet {
            kind: InletKind::Jet,
            width: Some(0.01),
            ramp: case.bed.inlet.ramp,
        };
    }
    let mut fluidized = common;
    fluidized.name = format!("{}-fluidized", case.name);
    fluidized.bed.inlet = Inlet {
        kind: InletKind::Uniform,
        width: None,
        ramp: case.bed.inlet.ramp,
    };
    for (bed, c) in [("spouted", &spouted), ("fluidized", &fluidized)] {
        c.validate()
            .map_err(|e| crate::case_error(Path::new(&format!("the {bed} bed")), e))?;
    }
    Ok([("spouted", spouted), ("fluidized", fluidized)])
}

/// `spout compare-beds CASE.json --out DIR [--threads N]`.
pub fn compare_beds(path: &Path, out: &Path, threads: Option<usize>) -> Result<()> {
    let case = crate::read_case(path)?;
    let beds = compare_cases(&case).with_context(|| format!("{}", path.display()))?;
    let pool = crate::pool(threads)?;
    let mut records = Vec::new();
    for (bed, c) in &beds {
        eprintln!("running the {bed} bed ({})", c.name);
        let record = run_local(c, &pool, &out.join(bed))?;
        eprintln!("{bed}: {} ({:.1} s)", record.summary(), record.wall_s);
        records.push(record);
    }
    let mut csv = String::from("bed,me,decay_rate,pressure_drop,status\n");
    for ((bed, _), r) in beds.iter().zip(&records) {
        let _ = writeln!(
            csv,
            "{bed},{},{},{},{}",
            cell(r.me(), 6),
            cell(r.decay_rate(), 6),
            cell(r.pressure_drop(), 3),
            r.status
        );
    }
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let csv_path = out.join("compare.csv");
    std::fs::write(&csv_path, csv).with_context(|| format!("writing {}", csv_path.display()))?;
    let curves: Vec<Vec<[f64; 2]>> = records
        .iter()
        .map(|r| {
            r.result
                .as_ref()
                .and_then(|res| res.mixing.as_ref())
                .map(|m| m.series.clone())
                .unwrap_or_default()
        })
        .collect();
    let svg = chart_svg(
        "Mixing index: spouted (blue) vs fluidized (orange) bed",
        "t (s)",
        "Lacey index M (-)",
        &[
            ChartSeries {
                points: &curves[0],
                colour: "#1f77b4",
                markers: false,
            },
            ChartSeries {
                points: &curves[1],
                colour: "#ff7f0e",
                markers: false,
            },
        ],
    );
    let svg_path = out.join("compare_mixing.svg");
    std::fs::write(&svg_path, svg).with_context(|| format!("writing {}", svg_path.display()))?;
    let show =
        |v: Option<f64>, digits: usize| v.map_or("-".to_string(), |v| format!("{v:.digits$}"));
    let (s, f) = (&records[0], &records[1]);
    println!("{:<22} {:>14} {:>14}", "", "spouted", "fluidized");
    let u_star = beds[0].1.gas.u_over_umf;
    println!(
        "{:<22} {:>14} {:>14}",
        "u/u_mf",
        show(u_star, 3),
        show(u_star, 3)
    );
    let sup = |r: &RunRecord| r.result.as_ref().and_then(|x| x.superficial_velocity);
    for (label, a, b) in [
        ("Me", show(s.me(), 4), show(f.me(), 4)),
        (
            "decay rate (1/s)",
            show(s.decay_rate(), 4),
            show(f.decay_rate(), 4),
        ),
        (
            "pressure drop (Pa)",
            show(s.pressure_drop(), 1),
            show(f.pressure_drop(), 1),
        ),
        ("u (m/s)", show(sup(s), 4), show(sup(f), 4)),
        (
            "wall (s)",
            format!("{:.1}", s.wall_s),
            format!("{:.1}", f.wall_s),
        ),
        ("status", s.status.clone(), f.status.clone()),
    ] {
        println!("{label:<22} {a:>14} {b:>14}");
    }
    for ((bed, _), r) in beds.iter().zip(&records) {
        if let Some(e) = &r.error {
            println!("{bed} bed failed: {e}");
        }
    }
    eprintln!("wrote {} and {}", csv_path.display(), svg_path.display());
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn base_case() -> Case {
        Case::from_value(serde_json::json!({
            "name": "b",
            "bed": {"width": 0.04, "height": 0.3, "depth": 0.015},
            "species": [
                {"name": "jet", "diameter": 0.002, "density": 2500.0, "count": 100},
                {"name": "flo", "diameter": 0.002, "density": 1000.0, "count": 100}
            ],
            "gas": {"superficial_velocity": 1.0},
            "run": {"duration": 0.02, "seed": 7}
        }))
        .expect("case")
    }

    fn spec(extra: Value) -> SweepSpec {
        let mut v = serde_json::json!({"base": {}});
        for (k, x) in extra.as_object().expect("object") {
            v[k] = x.clone();
        }
        serde_json::from_value(v).expect("spec")
    }

    #[test]
    fn the_base_point_is_read_from_the_base_case() {
        let base = Base::new(base_case()).expect("base");
        // The heavier species is the jetsam even when listed first.
        assert_eq!((base.jetsam, base.flotsam), (0, 1));
        assert_eq!(base.point.rho_star, 2.5);
        assert_eq!(base.point.d_star, 1.0);
        // 200 spheres of 2 mm: 200 * pi * 8e-9 / 6 = 8.37758e-7 m3;
        // / (0.04 * 0.04 * 0.015 * 0.6 = 1.44e-5 m3) = 0.0581776.
        assert!(
            (base.point.ar - 0.0581776).abs() < 1e-6,
            "{}",
            base.point.ar
        );
        let umf = base.case.validate().expect("valid").mixture_umf;
        assert!((base.point.u_star.expect("u*") - 1.0 / umf).abs() < 1e-12);
    }

    #[test]
    fn density_and_diameter_ratios_keep_volume_or_counts() {
        let base = Base::new(base_case()).expect("base");
        let p = Point {
            rho_star: 2.0,
            d_star: 1.5,
            u_star: Some(3.0),
            ar: base.point.ar,
        };
        let c = base.derive(&p, 4, Keep::Volume, false);
        assert_eq!(c.species[0].density, 2000.0);
        assert!((c.species[0].diameter - 0.003).abs() < 1e-15);
        // 100 * (2/3)^3 = 29.63 -> 30 jetsam; the flotsam keeps its 100.
        assert_eq!(c.species[0].count, 30);
        assert_eq!(c.species[1].count, 100);
        assert_eq!(c.species[1].density, 1000.0);
        assert_eq!(c.gas.u_over_umf, Some(3.0));
        assert_eq!(c.gas.superficial_velocity, None);
        assert_eq!(c.run.seed, 4);
        let c = base.derive(&p, 4, Keep::Count, false);
        assert_eq!((c.species[0].count, c.species[1].count), (100, 100));
    }

    #[test]
    fn the_aspect_ratio_sets_the_solid_volume() {
        let base = Base::new(base_case()).expect("base");
        let p = Point {
            rho_star: 2.5,
            d_star: 1.0,
            u_star: None,
            ar: 0.5,
        };
        // V = 0.5 * 0.04 * 0.04 * 0.015 * 0.6 = 7.2e-6 m3, half each;
        // 3.6e-6 / (pi * 0.002^3 / 6 = 4.18879e-9) = 859.4 -> 859.
        let c = base.derive(&p, 1, Keep::Volume, true);
        assert_eq!((c.species[0].count, c.species[1].count), (859, 859));
        // Unequal shares: d* = 2 halves the jetsam count of the volume share.
        let p = Point { d_star: 2.0, ..p };
        let c = base.derive(&p, 1, Keep::Volume, true);
        // 3.6e-6 / (pi * 0.004^3 / 6 = 3.35103e-8) = 107.4 -> 107.
        assert_eq!((c.species[0].count, c.species[1].count), (107, 859));
    }

    #[test]
    fn seeds_are_a_count_or_a_list() {
        assert_eq!(seed_list(&Some(Seeds::Count(3)), 7).expect("ok"), [1, 2, 3]);
        assert_eq!(
            seed_list(&Some(Seeds::List(vec![5, 9])), 7).expect("ok"),
            [5, 9]
        );
        assert_eq!(seed_list(&None, 7).expect("ok"), [7]);
        assert!(seed_list(&Some(Seeds::Count(0)), 7).is_err());
    }

    #[test]
    fn grid_and_one_at_a_time_designs() {
        let base = Base::new(base_case()).expect("base");
        let grid = spec(serde_json::json!({
            "rho_star": [1.5, 2.0, 3.0], "d_star": [1.0, 1.2], "ar": [0.5, 0.6, 0.7, 0.8]
        }));
        assert_eq!(points(&grid, &base.point).expect("points").len(), 24);
        let mut oat = grid.clone();
        oat.design = Design::OneAtATime;
        let pts = points(&oat, &base.point).expect("points");
        assert_eq!(pts.len(), 1 + 2 + 1 + 3);
        assert_eq!((pts[0].rho_star, pts[0].d_star, pts[0].ar), (1.5, 1.0, 0.5));
        assert_eq!((pts[2].rho_star, pts[2].d_star, pts[2].ar), (3.0, 1.0, 0.5));
        assert_eq!((pts[3].rho_star, pts[3].d_star, pts[3].ar), (1.5, 1.2, 0.5));
        // With seeds: rows = points x seeds.
        let mut seeded = grid;
        seeded.seeds = Some(Seeds::Count(2));
        assert_eq!(plan(&seeded, &base).expect("plan").len(), 48);
        let bad = spec(serde_json::json!({"rho_star": [1.0, -2.0]}));
        let err = points(&bad, &base.point).expect_err("negative");
        assert!(err.to_string().contains("rho_star[1]"), "{err}");
    }

    #[test]
    fn an_invalid_derived_case_refuses_the_sweep_naming_it() {
        let base = Base::new(base_case()).expect("base");
        // d* = 8 exceeds the diameter ratio limit of 4 (and the jet's width).
        let s = spec(serde_json::json!({"d_star": [1.0, 8.0]}));
        let err = format!("{:#}", plan(&s, &base).expect_err("refused"));
        assert!(err.contains("case 001"), "{err}");
        assert!(err.contains("species[0].diameter"), "{err}");
        assert!(!err.contains("case 000"), "{err}");
    }

    #[test]
    fn the_summary_takes_the_sample_spread_over_seeds() {
        let base = Base::new(base_case()).expect("base");
        let s = spec(serde_json::json!({"rho_star": [1.5, 2.0], "seeds": 3}));
        let cases = plan(&s, &base).expect("plan");
        let template = fake_result();
        let record = |me: Option<f64>| {
            let mut r = RunRecord::failed("x", "x".into(), 0.0);
            r.status = "completed".into();
            r.error = None;
            r.result = me.map(|me| {
                let mut result = template.clone();
                if let Some(m) = result.mixing.as_mut() {
                    m.fit = MixingFit::Converged {
                        initial: 0.1,
                        equilibrium: me,
                        decay_rate: 1.0,
                        initial_std_err: 0.0,
                        equilibrium_std_err: 0.01,
                        decay_rate_std_err: 0.1,
                        r2: 0.9,
                    };
                }
                result
            });
            r
        };
        let records: Vec<RunRecord> = [Some(0.5), Some(0.6), Some(0.7), Some(0.8), None, None]
            .into_iter()
            .map(record)
            .collect();
        let rows = summarize(&cases, &records, MeFrom::Fit);
        assert_eq!(rows.len(), 2);
        assert_eq!((rows[0].runs, rows[0].n), (3, 3));
        assert!((rows[0].me_mean.expect("mean") - 0.6).abs() < 1e-12);
        assert!((rows[0].me_spread.expect("spread") - 0.1).abs() < 1e-12);
        assert_eq!((rows[1].n, rows[1].me_spread), (1, None));
        assert_eq!(rows[1].me_max, Some(0.8));
        let svg = sweep_svg(&rows).expect("one parameter varies");
        assert!(svg.contains("rho*"));
        let csv = sweep_csv(&cases, &records, MeFrom::Fit);
        assert_eq!(csv.lines().count(), 7);
        let (read, skipped) = crate::study::read_sweep_csv(&csv).expect("correlate reads it");
        assert_eq!((read.len(), skipped), (4, 2));
    }

    #[test]
    fn disk_mode_counts_keep_the_disk_area() {
        let mut case = base_case();
        case.physics.dimension = Dimension::Disk;
        case.bed.depth = 0.002;
        let base = Base::new(case).expect("base");
        // 200 disks of 2 mm: 200 * pi * 4e-6 / 4 = 6.28319e-4 m2;
        // / (0.04 * 0.04 * 0.85 = 1.36e-3 m2) = 0.461999.
        assert!((base.point.ar - 0.461999).abs() < 1e-6, "{}", base.point.ar);
        let p = Point {
            d_star: 1.5,
            ..base.point
        };
        // Area kept: 100 / 1.5^2 = 44.4 -> 44 jetsam (by volume it would be 30).
        let c = base.derive(&p, 1, Keep::Volume, false);
        assert_eq!((c.species[0].count, c.species[1].count), (44, 100));
        // AR 1: 1.36e-3 m2, half each: 6.8e-4 / (pi * 4e-6 / 4) = 216.4 -> 216.
        let p = Point {
            ar: 1.0,
            ..base.point
        };
        let c = base.derive(&p, 1, Keep::Volume, true);
        assert_eq!((c.species[0].count, c.species[1].count), (216, 216));
    }

    #[test]
    fn the_late_mean_is_over_the_last_quarter_of_the_run() {
        // t = 0..=1 s by 0.01 (101 samples); M = 0 before t = 0.75, then 0.6
        // and 0.8 alternating: 26 late samples, mean 0.7 (13 of each).
        let series: Vec<[f64; 2]> = (0..=100)
            .map(|k| {
                let t = k as f64 * 0.01;
                let m = if k < 75 {
                    0.0
                } else if k % 2 == 0 {
                    0.6
                } else {
                    0.8
                };
                [t, m]
            })
            .collect();
        let (mean, std) = late_mixing(&series).expect("late samples");
        assert!((mean - 0.7).abs() < 1e-12, "{mean}");
        // 26 samples at +-0.1: variance 26 * 0.01 / 25.
        assert!((std - (0.26f64 / 25.0).sqrt()).abs() < 1e-12, "{std}");
        assert_eq!(late_mixing(&series[..1]), None);
    }

    #[test]
    fn one_at_a_time_sweeps_get_one_chart_per_parameter() {
        let row = |rho_star: f64, ar: f64, me: f64| SummaryRow {
            point: Point {
                rho_star,
                d_star: 1.0,
                u_star: Some(2.0),
                ar,
            },
            runs: 3,
            n: 3,
            me_mean: Some(me),
            me_spread: Some(0.01),
            me_min: Some(me - 0.02),
            me_max: Some(me + 0.02),
            decay_rate_mean: None,
            pressure_drop_mean: None,
        };
        let rows = [
            row(2.0, 0.7, 0.6),
            row(1.0, 0.7, 0.9),
            row(3.0, 0.7, 0.4),
            row(2.0, 0.4, 0.7),
        ];
        assert!(sweep_svg(&rows).is_none(), "two parameters vary");
        let charts = line_svgs(&rows);
        let names: Vec<&str> = charts.iter().map(|(n, _)| n.as_str()).collect();
        assert_eq!(names, ["sweep_rho_star.svg", "sweep_ar.svg"]);
        assert!(charts[0].1.contains("rho*") && charts[0].1.contains("ar=0.7"));
        assert!(line_svgs(&rows[..3]).is_empty(), "one parameter: sweep.svg");
    }

    /// A real (tiny, DEM-only) run's result to dress up.
    fn fake_result() -> RunResult {
        let mut case = base_case();
        case.physics.gas = false;
        let mut sim = Simulation::new(case.validate().expect("valid"));
        sim.run(&mut NoObserver).expect("runs")
    }
}

#[cfg(test)]
mod example {
    use super::*;

    #[test]
    fn the_density_sweep_example_parses_and_every_case_is_valid() {
        let path = Path::new(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../examples/sweep-density.json"
        ));
        let (spec, base) = read_spec(path).expect("the example parses");
        let cases = plan(&spec, &base).expect("every derived case is valid");
        assert_eq!(cases.len(), 12);
        let rho: Vec<f64> = cases.iter().map(|c| c.point.rho_star).collect();
        assert_eq!(
            rho,
            [1.0, 1.0, 1.0, 1.5, 1.5, 1.5, 2.0, 2.0, 2.0, 3.0, 3.0, 3.0]
        );
        assert!(cases.iter().all(|c| c.case.physics.gas));
        assert_eq!(cases[4].case.run.seed, 2);
        assert_eq!(cases[11].case.species[1].density, 3000.0);
    }

    #[test]
    fn the_mixing_study_example_plans_33_valid_disk_cases() {
        let path = Path::new(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../examples/mixing-study.json"
        ));
        let (spec, base) = read_spec(path).expect("the example parses");
        assert_eq!(spec.me_from, MeFrom::LateMean);
        let cases = plan(&spec, &base).expect("every derived case is valid");
        // One at a time: 1 + 3 + 2 + 3 + 2 points, 3 seeds each.
        assert_eq!(cases.len(), 33);
        assert!(
            cases
                .iter()
                .all(|c| c.case.physics.dimension == Dimension::Disk)
        );
        // The first point is the base bed: AR 0.7 of 3 mm disks in 0.06 m,
        // 0.7 * 0.06^2 * 0.85 / (pi * 0.003^2 / 4) = 303.03 disks, half
        // each: 151.5 -> 152 + 152.
        let first = &cases[0].case;
        assert_eq!((first.species[0].count, first.species[1].count), (152, 152));
    }
}
