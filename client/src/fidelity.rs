//! `spout study fidelity`: what each modelling and numerical choice costs in
//! CPU time and buys in accuracy (issue 6). A reference scene
//! (`examples/fidelity-base.json`, the finest setting) is rerun with one knob
//! coarsened at a time, plus a few combined "fast" presets, for several seeds.
//! For every setting the study records the cost (process-thread CPU time and
//! wall time of the run after settling, particle-steps per second) and the
//! relative error against the finest setting in the mixing index Me (the
//! mean Lacey index over the second half of the run), the fitted mixing rate λ and the mean bed pressure drop Δp, next to the
//! seed-to-seed noise of the finest setting (see docs/fidelity.md).
//!
//! The noise band of a quantity q is 2·s·√(2/n)/|q̄_ref|, with s the sample
//! standard deviation of q over the n seeds of the finest setting: the 95%
//! range of the difference between two n-seed means drawn from that noise
//! (normal approximation). An error inside it is "no measurable effect".

use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};

use anyhow::{Context, Result, bail};
use clap::Args;
use spout_server::artifacts::{escape, svg_open};
use spout_solver::case::{Dimension, Turbulence};
use spout_solver::mixing::MixingFit;
use spout_solver::simulation::NoObserver;
use spout_solver::{Case, Simulation};

/// Arguments of `spout study fidelity`.
#[derive(Args)]
pub struct FidelityArgs {
    /// Output folder (created if missing; default docs/fidelity, or out/fidelity-quick
    /// with --quick, so that a quick try never overwrites the committed study).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Reference case, the finest setting (default
    /// examples/fidelity-base.json, or examples/fidelity-quick.json with --quick).
    #[arg(long)]
    pub case: Option<PathBuf>,
    /// Seeds per setting (the case's seed, seed + 1, ...; default 3, 1 with --quick).
    #[arg(long)]
    pub seeds: Option<u64>,
    /// A tiny bed, few settings, one seed: the whole command in seconds (what the tests run).
    #[arg(long)]
    pub quick: bool,
    /// Runs at the same time, each on one solver thread (default 1).
    #[arg(long, default_value_t = 1)]
    pub jobs: usize,
    /// Run nothing: rebuild fidelity.csv and fidelity.svg from the runs in
    /// OUT/fidelity_runs.csv (same case and ladder).
    #[arg(long)]
    pub replot: bool,
    /// Only this setting (its name as printed or as in fidelity.csv, e.g.
    /// `defaults` or `fast: t_c/20; dt_gas=2e-4; laminar`; repeat for more),
    /// plus the reference the errors are measured against. OUT's CSVs and
    /// chart then hold just these settings.
    #[arg(long)]
    pub only: Vec<String>,
}

/// Cells per largest particle diameter of the coarser gas grids.
const GRID_DIAMETERS: [f64; 2] = [3.0, 5.0];
/// Settling ends once every particle is slower than this, m/s (the solver's
/// own default is 1e-3; the study settles less strictly to spend its time on
/// the runs, the same for every setting).
const SETTLE_SPEED: f64 = 1e-2;

/// One setting of the ladder: a name, the knob it turns and the case it runs.
pub struct Setting {
    pub name: String,
    /// The knob group: `reference`, `stiffness`, `dt_dem`, `grid`, `dimension`,
    /// `turbulence`, `lift`, `dt_gas`, `defaults` or `preset`.
    pub knob: &'static str,
    pub case: Case,
}

/// The reference's DEM step (and the softened rungs'), as a fraction of t_c,
/// when the case leaves `dt_dem` null.
const REFERENCE_DT_FRACTION: f64 = 1.0 / 50.0;

/// Gas cells of `c` largest diameters for the case's bed.
fn grid_of(case: &Case, c: f64) -> [usize; 2] {
    let d = case.species.iter().map(|s| s.diameter).fold(0.0, f64::max);
    [
        ((case.bed.width / (c * d)).floor() as usize).max(2),
        ((case.bed.height / (c * d)).floor() as usize).max(2),
    ]
}

/// The ladder: the reference (the case as given, the finest setting), each
/// knob coarsened alone, the current defaults, and combined fast presets.
/// `dt_dem` fractions are of the reference contact time t_c.
pub fn ladder(base: &Case, quick: bool) -> Result<Vec<Setting>> {
    let scene = base
        .validate()
        .map_err(|e| anyhow::anyhow!("the reference case is not valid: {e}"))?;
    let t_c = scene.contact_time;
    // The reference is the finest step: t_c/50 unless the case gives one
    // (the solver's default, t_c/15, is the `defaults` rung's).
    let mut base = base.clone();
    base.numerics.dt_dem = base.numerics.dt_dem.or(Some(t_c * REFERENCE_DT_FRACTION));
    let base = &base;
    let k = base.contact.stiffness;
    let mut out = Vec::new();
    let mut add = |name: String, knob: &'static str, f: &dyn Fn(&mut Case)| {
        let mut case = base.clone();
        f(&mut case);
        case.name = format!("fidelity {name}");
        out.push(Setting { name, knob, case });
    };
    add("reference".into(), "reference", &|_| {});
    // Softer springs keep dt = t_c/50 of the softer contact.
    let stiffness: &[f64] = if quick { &[10.0] } else { &[10.0, 100.0] };
    // The gas step stays, unless it would be shorter than the longer DEM
    // step: then one DEM step per gas step.
    let dt_gas = base.numerics.dt_gas;
    let soften = move |c: &mut Case, div: f64| {
        c.contact.stiffness = k / div;
        let dt = scaled_tc(t_c, div) * REFERENCE_DT_FRACTION;
        c.numerics.dt_dem = Some(dt);
        c.numerics.dt_gas = dt_gas.map(|g| g.max(dt));
    };
    for &div in stiffness {
        add(format!("k/{div}"), "stiffness", &|c| soften(c, div));
    }
    let fractions: &[f64] = if quick {
        &[10.0]
    } else {
        &[30.0, 20.0, 15.0, 10.0, 5.0]
    };
    for &f in fractions {
        add(format!("dt=t_c/{f}"), "dt_dem", &|c| {
            c.numerics.dt_dem = Some(t_c / f)
        });
    }
    let grids: &[f64] = if quick {
        &GRID_DIAMETERS[1..]
    } else {
        &GRID_DIAMETERS
    };
    for &g in grids {
        let cells = grid_of(base, g);
        add(
            format!("grid {}x{} ({g}d)", cells[0], cells[1]),
            "grid",
            &|c| c.numerics.cells = Some(cells),
        );
    }
    if !quick {
        add("disk".into(), "dimension", &|c| {
            c.physics.dimension = Dimension::Disk
        });
    }
    add("laminar".into(), "turbulence", &|c| {
        c.physics.turbulence = Turbulence::Laminar
    });
    if !quick {
        add("no lift".into(), "lift", &|c| {
            c.physics.saffman = false;
            c.physics.magnus = false;
        });
        // The Magnus law the Yue bed called for (docs/coupling.md): the
        // default's fit is extrapolated above Re_p = 140.
        add("Magnus law loth".into(), "lift", &|c| {
            c.physics.magnus_law = "loth".into();
        });
        for dt_gas in [5e-5, 1e-4, 2e-4, 5e-4] {
            add(format!("dt_gas={dt_gas:e}"), "dt_gas", &|c| {
                c.numerics.dt_gas = Some(dt_gas)
            });
        }
        add("defaults".into(), "defaults", &|c| {
            c.numerics = Default::default();
        });
        // The default step before 2026-12-24 (docs/fidelity.md, "The
        // six-seed check"): the defaults with t_c/20 instead of t_c/15,
        // written as the solver wrote its default (fraction × t_c).
        add("defaults, dt=t_c/20".into(), "defaults", &|c| {
            c.numerics = Default::default();
            c.numerics.dt_dem = Some((1.0 / 20.0) * t_c);
        });
        add("fast: k/10, t_c/20".into(), "preset", &|c| {
            soften(c, 10.0);
            c.numerics.dt_dem = Some(scaled_tc(t_c, 10.0) / 20.0);
            c.numerics.dt_gas = dt_gas.map(|g| g.max(scaled_tc(t_c, 10.0) / 20.0));
        });
        let grid_3d = grid_of(base, GRID_DIAMETERS[0]);
        add(
            "fast: t_c/20, 3d grid, dt_gas=1e-4, no lift".into(),
            "preset",
            &|c| {
                c.numerics.dt_dem = Some(t_c / 20.0);
                c.numerics.cells = Some(grid_3d);
                c.numerics.dt_gas = Some(1e-4);
                c.physics.saffman = false;
                c.physics.magnus = false;
            },
        );
        let coarse = grid_of(base, GRID_DIAMETERS[1]);
        add(
            "fast: t_c/10, 5d grid, dt_gas=2e-4, laminar, no lift".into(),
            "preset",
            &|c| {
                c.numerics.dt_dem = Some(t_c / 10.0);
                c.numerics.cells = Some(coarse);
                c.numerics.dt_gas = Some(2e-4);
                c.physics.turbulence = Turbulence::Laminar;
                c.physics.saffman = false;
                c.physics.magnus = false;
            },
        );
        add(
            "fast: t_c/20, dt_gas=2e-4, laminar".into(),
            "preset",
            &|c| {
                c.numerics.dt_dem = Some(t_c / 20.0);
                c.numerics.dt_gas = Some(2e-4);
                c.physics.turbulence = Turbulence::Laminar;
            },
        );
        add("fast: disk, t_c/20, laminar".into(), "preset", &|c| {
            c.physics.dimension = Dimension::Disk;
            c.numerics.dt_dem = Some(t_c / 20.0);
            c.physics.turbulence = Turbulence::Laminar;
        });
    }
    Ok(out)
}

/// The contact time of springs `div` times softer, s: t_c ∝ 1/√k at fixed
/// mass and restitution (linear spring–dashpot, t_c = π/√(k/m* − γ²)).
fn scaled_tc(t_c: f64, div: f64) -> f64 {
    t_c * div.sqrt()
}

/// What one run of one setting measured.
#[derive(Debug, Clone, Default)]
pub struct RunOutcome {
    pub seed: u64,
    /// `ok`, or the typed error's code (`invalid` when validation refused the case).
    pub status: String,
    pub message: String,
    /// CPU time of the solver thread after settling, s.
    pub cpu_s: f64,
    /// Wall time after settling, s.
    pub wall_s: f64,
    /// CPU time of settling, s.
    pub settle_cpu_s: f64,
    pub particle_steps: u64,
    pub simulated_s: f64,
    /// DEM and gas steps.
    pub dt_dem: f64,
    pub dt_gas: f64,
    pub substeps: u32,
    pub cells: [usize; 2],
    /// Me of the study: the mean Lacey index over the second half of the
    /// run (t ≥ T/2), −; defined whether or not the fit converged.
    pub me: Option<f64>,
    /// λ of the fit M(t) = Me − (Me − M0)·exp(−λt), 1/s, if it converged.
    pub lambda: Option<f64>,
    /// Me of that fit, −, if it converged.
    pub me_fit: Option<f64>,
    /// `converged`, or why the fit did not converge.
    pub fit: String,
    /// Mean bed pressure drop over the second half, Pa.
    pub dp: Option<f64>,
}

use crate::bench::thread_cpu_seconds;

/// Runs one setting with one seed on a one-thread pool, timing the settling
/// and the run separately.
pub fn run_one(case: &Case, seed: u64) -> RunOutcome {
    let mut case = case.clone();
    case.run.seed = seed;
    let mut out = RunOutcome {
        seed,
        ..Default::default()
    };
    let mut scene = match case.validate() {
        Ok(s) => s,
        Err(e) => {
            out.status = "invalid".into();
            out.message = e.to_string();
            return out;
        }
    };
    scene.settle_speed = SETTLE_SPEED;
    out.dt_dem = scene.dt;
    if let Some(c) = &scene.coupling {
        out.dt_gas = c.gas.dt;
        out.substeps = c.substeps;
        out.cells = [c.gas.nx, c.gas.ny];
    }
    let pool = match rayon::ThreadPoolBuilder::new().num_threads(1).build() {
        Ok(p) => p,
        Err(e) => {
            out.status = "no_thread".into();
            out.message = e.to_string();
            return out;
        }
    };
    pool.install(|| {
        let mut sim = Simulation::new(scene);
        let c0 = thread_cpu_seconds();
        if let Err(e) = sim.settle() {
            out.status = e.code().into();
            out.message = e.to_string();
            return;
        }
        let c1 = thread_cpu_seconds();
        out.settle_cpu_s = c1 - c0;
        let started = std::time::Instant::now();
        match sim.run(&mut NoObserver) {
            Ok(r) => {
                out.cpu_s = thread_cpu_seconds() - c1;
                out.status = "ok".into();
                out.wall_s = r.timing.run_wall_s;
                out.particle_steps = r.timing.particle_steps;
                out.simulated_s = r.simulated_time;
                if let Some(m) = &r.mixing {
                    let half: Vec<f64> = m
                        .series
                        .iter()
                        .filter(|p| p[0] >= 0.5 * r.simulated_time)
                        .map(|p| p[1])
                        .collect();
                    out.me =
                        (!half.is_empty()).then(|| half.iter().sum::<f64>() / half.len() as f64);
                    out.me_fit = m.fit.equilibrium();
                    out.lambda = m.fit.decay_rate();
                    out.fit = match &m.fit {
                        MixingFit::Converged { .. } => "converged".into(),
                        MixingFit::NotConverged { reason } => reason.clone(),
                    };
                }
                out.dp = r.pressure_drop.as_ref().map(|p| p.mean);
            }
            Err(e) => {
                out.cpu_s = thread_cpu_seconds() - c1;
                out.wall_s = started.elapsed().as_secs_f64();
                out.status = e.code().into();
                out.message = e.to_string();
            }
        }
    });
    out
}

/// Mean and sample standard deviation of the values present (NaN if none;
/// s = 0 for one value).
fn mean_std(values: impl Iterator<Item = Option<f64>>) -> (f64, f64, usize) {
    let v: Vec<f64> = values.flatten().filter(|x| x.is_finite()).collect();
    let n = v.len();
    if n == 0 {
        return (f64::NAN, f64::NAN, 0);
    }
    let (m, s) = crate::stats::mean_and_sd(&v).unwrap_or((v[0], 0.0));
    (m, s, n)
}

/// A setting's aggregate over its seeds.
#[derive(Debug, Clone)]
pub struct SettingSummary {
    pub name: String,
    pub knob: String,
    pub stiffness: f64,
    pub dt_over_tc: f64,
    pub dt_dem: f64,
    pub dt_gas: f64,
    pub substeps: u32,
    pub cells: [usize; 2],
    pub dimension: &'static str,
    pub turbulence: &'static str,
    pub lift: bool,
    pub seeds: usize,
    pub seeds_ok: usize,
    /// Mean over the successful seeds, s.
    pub cpu_s: f64,
    pub wall_s: f64,
    pub settle_cpu_s: f64,
    pub particle_steps_per_cpu_s: f64,
    pub particle_steps_per_wall_s: f64,
    /// Mean and standard deviation over seeds of Me, λ, Δp.
    pub mean: [f64; 3],
    pub std: [f64; 3],
    /// |mean − reference mean| / |reference mean|, −.
    pub error: [f64; 3],
    /// The noise band of the reference, relative, −.
    pub noise: [f64; 3],
    /// Whether this setting is on the Pareto front of (CPU time, error).
    pub pareto: [bool; 3],
    /// `ok`, or the failures (`code xN`).
    pub status: String,
}

impl SettingSummary {
    fn values(&self, q: usize) -> Option<(f64, f64)> {
        (self.seeds_ok > 0 && self.cpu_s.is_finite() && self.error[q].is_finite())
            .then_some((self.cpu_s, self.error[q]))
    }
}

/// Aggregates the runs of every setting against the first (the reference),
/// and marks each quantity's Pareto front.
pub fn summarise(
    settings: &[Setting],
    runs: &[Vec<RunOutcome>],
    ref_tc: f64,
) -> Vec<SettingSummary> {
    let mut out: Vec<SettingSummary> = settings
        .iter()
        .zip(runs)
        .map(|(s, r)| {
            let ok: Vec<&RunOutcome> = r.iter().filter(|o| o.status == "ok").collect();
            let avg = |f: &dyn Fn(&RunOutcome) -> f64| {
                if ok.is_empty() {
                    f64::NAN
                } else {
                    ok.iter().map(|o| f(o)).sum::<f64>() / ok.len() as f64
                }
            };
            let get = |q: usize, o: &RunOutcome| match q {
                0 => o.me,
                1 => o.lambda,
                _ => o.dp,
            };
            let mut mean = [f64::NAN; 3];
            let mut std = [f64::NAN; 3];
            for q in 0..3 {
                let (m, sd, _) = mean_std(ok.iter().map(|o| get(q, o)));
                mean[q] = m;
                std[q] = sd;
            }
            let mut failures: Vec<String> = Vec::new();
            for o in r.iter().filter(|o| o.status != "ok") {
                failures.push(format!("seed {}: {}", o.seed, o.status));
            }
            let first = r.first();
            let cpu = avg(&|o| o.cpu_s);
            let wall = avg(&|o| o.wall_s);
            let ps = avg(&|o| o.particle_steps as f64);
            SettingSummary {
                name: s.name.clone(),
                knob: s.knob.to_string(),
                stiffness: s.case.contact.stiffness,
                dt_over_tc: first.map_or(f64::NAN, |o| o.dt_dem / ref_tc),
                dt_dem: first.map_or(f64::NAN, |o| o.dt_dem),
                dt_gas: first.map_or(f64::NAN, |o| o.dt_gas),
                substeps: first.map_or(0, |o| o.substeps),
                cells: first.map_or([0, 0], |o| o.cells),
                dimension: match s.case.physics.dimension {
                    Dimension::Slab => "slab",
                    Dimension::Disk => "disk",
                },
                turbulence: match s.case.physics.turbulence {
                    Turbulence::KEpsilon => "k-epsilon",
                    Turbulence::Laminar => "laminar",
                },
                lift: s.case.physics.saffman || s.case.physics.magnus,
                seeds: r.len(),
                seeds_ok: ok.len(),
                cpu_s: cpu,
                wall_s: wall,
                settle_cpu_s: avg(&|o| o.settle_cpu_s),
                particle_steps_per_cpu_s: ps / cpu,
                particle_steps_per_wall_s: ps / wall,
                mean,
                std,
                error: [f64::NAN; 3],
                noise: [f64::NAN; 3],
                pareto: [false; 3],
                status: if failures.is_empty() {
                    "ok".into()
                } else {
                    failures.join("; ")
                },
            }
        })
        .collect();
    let Some(reference) = out.first().cloned() else {
        return out;
    };
    let n = reference.seeds_ok as f64;
    for s in &mut out {
        for q in 0..3 {
            let r = reference.mean[q];
            s.error[q] = (s.mean[q] - r).abs() / r.abs();
            s.noise[q] = 2.0 * reference.std[q] * (2.0 / n).sqrt() / r.abs();
        }
    }
    for q in 0..3 {
        let pts: Vec<Option<(f64, f64)>> = out.iter().map(|s| s.values(q)).collect();
        for (i, p) in pts.iter().enumerate() {
            if let Some(a) = p {
                out[i].pareto[q] = !pts.iter().flatten().any(|b| dominates(*b, *a));
            }
        }
    }
    out
}

/// Whether `b` dominates `a` in (cost, error): no worse in both, better in one.
pub fn dominates(b: (f64, f64), a: (f64, f64)) -> bool {
    b.0 <= a.0 && b.1 <= a.1 && (b.0 < a.0 || b.1 < a.1)
}

/// Columns of fidelity.csv (one row per setting).
pub const CSV_HEADER: &str = "setting,knob,stiffness_n_per_m,dt_over_tc_ref,dt_dem_s,dt_gas_s,\
substeps,cells_nx,cells_ny,dimension,turbulence,lift,seeds,seeds_ok,cpu_s,wall_s,settle_cpu_s,\
particle_steps_per_cpu_s,particle_steps_per_wall_s,me,me_std,lambda_per_s,lambda_std,dp_pa,dp_std,\
err_me,err_lambda,err_dp,noise_me,noise_lambda,noise_dp,within_noise_me,within_noise_lambda,\
within_noise_dp,pareto_me,pareto_lambda,pareto_dp,status";

fn csv_cell(text: &str) -> String {
    text.replace([',', '\n'], ";")
}

pub fn summary_csv(rows: &[SettingSummary]) -> String {
    let mut out = String::from(CSV_HEADER);
    out.push('\n');
    for s in rows {
        let _ = write!(
            out,
            "{},{},{},{:.5},{:.4e},{:.4e},{},{},{},{},{},{},{},{},{:.3},{:.3},{:.3},{:.4e},{:.4e}",
            csv_cell(&s.name),
            s.knob,
            s.stiffness,
            s.dt_over_tc,
            s.dt_dem,
            s.dt_gas,
            s.substeps,
            s.cells[0],
            s.cells[1],
            s.dimension,
            s.turbulence,
            s.lift,
            s.seeds,
            s.seeds_ok,
            s.cpu_s,
            s.wall_s,
            s.settle_cpu_s,
            s.particle_steps_per_cpu_s,
            s.particle_steps_per_wall_s,
        );
        for q in 0..3 {
            let _ = write!(out, ",{:.5},{:.5}", s.mean[q], s.std[q]);
        }
        for q in 0..3 {
            let _ = write!(out, ",{:.5}", s.error[q]);
        }
        for q in 0..3 {
            let _ = write!(out, ",{:.5}", s.noise[q]);
        }
        for q in 0..3 {
            let within = s.error[q].is_finite() && s.error[q] <= s.noise[q];
            let _ = write!(out, ",{within}");
        }
        for q in 0..3 {
            let _ = write!(out, ",{}", s.pareto[q]);
        }
        let _ = writeln!(out, ",{}", csv_cell(&s.status));
    }
    out
}

/// Columns of fidelity_runs.csv (one row per run).
pub const RUNS_HEADER: &str = "setting,seed,status,cpu_s,wall_s,settle_cpu_s,simulated_s,\
particle_steps,dt_dem_s,dt_gas_s,substeps,me,lambda_per_s,dp_pa,me_fit,fit,message";

pub fn runs_csv(settings: &[Setting], runs: &[Vec<RunOutcome>]) -> String {
    let opt = |x: Option<f64>| x.map_or(String::new(), |v| format!("{v:.5}"));
    let mut out = String::from(RUNS_HEADER);
    out.push('\n');
    for (s, r) in settings.iter().zip(runs) {
        for o in r {
            let _ = writeln!(
                out,
                "{},{},{},{:.3},{:.3},{:.3},{:.4},{},{:.4e},{:.4e},{},{},{},{},{},{},{}",
                csv_cell(&s.name),
                o.seed,
                o.status,
                o.cpu_s,
                o.wall_s,
                o.settle_cpu_s,
                o.simulated_s,
                o.particle_steps,
                o.dt_dem,
                o.dt_gas,
                o.substeps,
                opt(o.me),
                opt(o.lambda),
                opt(o.dp),
                opt(o.me_fit),
                csv_cell(&o.fit),
                csv_cell(&o.message)
            );
        }
    }
    out
}

// ---------------------------------------------------------------- chart

const PANEL_W: f64 = 440.0;
const PANEL_H: f64 = 400.0;
const LEFT: f64 = 60.0;
const RIGHT: f64 = 14.0;
const TOP: f64 = 56.0;
const BOTTOM: f64 = 50.0;

/// fidelity.svg: one panel per quantity (Me, λ, Δp); CPU time after settling
/// on a log x axis, relative error on y, one labelled point per setting, the
/// Pareto front as a line and the reference's noise band shaded.
pub fn fidelity_svg(rows: &[SettingSummary], title: &str) -> String {
    let width = 3.0 * PANEL_W;
    let failed: Vec<&SettingSummary> = rows.iter().filter(|s| s.seeds_ok == 0).collect();
    let height = PANEL_H + 30.0 + 14.0 * failed.len() as f64;
    let mut svg = svg_open(width, height, width / 2.0, title);
    let labels = [
        "Me (mean Lacey index, second half)",
        "λ (mixing rate, fitted)",
        "Δp (mean bed pressure drop)",
    ];
    for (q, label) in labels.iter().enumerate() {
        panel(&mut svg, rows, q, q as f64 * PANEL_W, label);
    }
    let mut y = PANEL_H + 16.0;
    let _ = writeln!(
        svg,
        r##"<text x="{LEFT}" y="{y}" font-size="11" fill="#555">x: CPU time of the run after settling (mean over seeds, one solver thread); shaded: the reference's seed-noise band; line: Pareto front; hollow: error outside the band.</text>"##
    );
    for s in failed {
        y += 14.0;
        let _ = writeln!(
            svg,
            r##"<text x="{LEFT}" y="{y}" font-size="11" fill="#d62728">failed: {} ({})</text>"##,
            escape(&s.name),
            escape(&s.status)
        );
    }
    svg.push_str("</svg>\n");
    svg
}

fn panel(svg: &mut String, rows: &[SettingSummary], q: usize, x_off: f64, label: &str) {
    let pts: Vec<(usize, f64, f64)> = rows
        .iter()
        .enumerate()
        .filter_map(|(i, s)| s.values(q).map(|(c, e)| (i, c, e)))
        .collect();
    let (x0, x1) = if pts.is_empty() {
        (0.0, 1.0)
    } else {
        let lo = pts
            .iter()
            .map(|p| p.1.max(1e-3).log10())
            .fold(f64::INFINITY, f64::min);
        let hi = pts
            .iter()
            .map(|p| p.1.max(1e-3).log10())
            .fold(f64::NEG_INFINITY, f64::max);
        let pad = ((hi - lo) * 0.08).max(0.1);
        ((lo - pad).floor(), (hi + pad).ceil())
    };
    let noise = rows.first().map_or(0.0, |r| r.noise[q]);
    let noise = if noise.is_finite() { noise } else { 0.0 };
    let y_max = pts.iter().map(|p| p.2).fold(noise, f64::max).max(0.01) * 1.15;
    let (l, r) = (x_off + LEFT, x_off + PANEL_W - RIGHT);
    let (t, b) = (TOP, PANEL_H - BOTTOM);
    let sx = |c: f64| l + (c.max(1e-3).log10() - x0) / (x1 - x0) * (r - l);
    let sy = |e: f64| b - e / y_max * (b - t);
    let _ = writeln!(
        svg,
        r##"<text x="{:.1}" y="{:.1}" text-anchor="middle" font-weight="bold">{}</text>"##,
        (l + r) / 2.0,
        t - 10.0,
        escape(label)
    );
    // The noise band.
    let _ = writeln!(
        svg,
        r##"<rect class="noise-band" x="{l:.1}" y="{:.1}" width="{:.1}" height="{:.1}" fill="#9ecae1" fill-opacity="0.45"/>"##,
        sy(noise),
        r - l,
        b - sy(noise)
    );
    // Decade ticks on x, five ticks on y.
    let mut d = x0;
    while d < x1 + 1e-9 {
        for m in [1.0, 2.0, 5.0] {
            let c = m * 10f64.powf(d);
            if c.log10() > x1 + 1e-9 {
                break;
            }
            let px = sx(c);
            let _ = writeln!(
                svg,
                r##"<line x1="{px:.1}" y1="{t}" x2="{px:.1}" y2="{b}" stroke="#e5e5e5"/><text x="{px:.1}" y="{:.1}" text-anchor="middle">{}</text>"##,
                b + 16.0,
                escape(&format!("{}", (c * 1e3).round() / 1e3))
            );
        }
        d += 1.0;
    }
    let digits = if y_max < 0.1 { 1 } else { 0 };
    for k in 0..=5 {
        let e = y_max * k as f64 / 5.0;
        let py = sy(e);
        let _ = writeln!(
            svg,
            r##"<line x1="{l:.1}" y1="{py:.1}" x2="{r:.1}" y2="{py:.1}" stroke="#e5e5e5"/><text x="{:.1}" y="{:.1}" text-anchor="end">{:.digits$}%</text>"##,
            l - 4.0,
            py + 4.0,
            100.0 * e
        );
    }
    let reference_missing = rows.first().is_none_or(|r| !r.mean[q].is_finite());
    if pts.is_empty() {
        let note = if reference_missing {
            "no error: the reference fit did not converge"
        } else {
            "no setting has a value"
        };
        let _ = writeln!(
            svg,
            r##"<text x="{:.1}" y="{:.1}" text-anchor="middle" fill="#555">{note}</text>"##,
            (l + r) / 2.0,
            (t + b) / 2.0
        );
    }
    let _ = writeln!(
        svg,
        r#"<rect x="{l:.1}" y="{t}" width="{:.1}" height="{:.1}" fill="none" stroke="black"/>"#,
        r - l,
        b - t
    );
    // The Pareto front, in order of cost.
    let mut front: Vec<&(usize, f64, f64)> = pts.iter().filter(|p| rows[p.0].pareto[q]).collect();
    front.sort_by(|a, b| a.1.total_cmp(&b.1));
    if front.len() > 1 {
        let path: Vec<String> = front
            .iter()
            .map(|p| format!("{:.1},{:.1}", sx(p.1), sy(p.2)))
            .collect();
        let _ = writeln!(
            svg,
            r##"<polyline class="pareto" points="{}" fill="none" stroke="#d62728" stroke-width="1.5"/>"##,
            path.join(" ")
        );
    }
    for (i, c, e) in &pts {
        let s = &rows[*i];
        let (px, py) = (sx(*c), sy(*e));
        let inside = *e <= noise;
        let colour = if s.pareto[q] { "#d62728" } else { "#1f77b4" };
        let fill = if inside { colour } else { "white" };
        let _ = writeln!(
            svg,
            r##"<circle cx="{px:.1}" cy="{py:.1}" r="4" fill="{fill}" stroke="{colour}" stroke-width="1.5"><title>{}: {:.2} s CPU, error {:.1}%</title></circle><text x="{:.1}" y="{:.1}" font-size="9">{}</text>"##,
            escape(&s.name),
            c,
            100.0 * e,
            px + 5.0,
            py - 4.0,
            escape(&s.name)
        );
    }
    let _ = writeln!(
        svg,
        r#"<text x="{:.1}" y="{:.1}" text-anchor="middle">CPU time after settling, s (log)</text>"#,
        (l + r) / 2.0,
        PANEL_H - 14.0
    );
    let _ = writeln!(
        svg,
        r#"<text transform="translate({:.1},{:.1}) rotate(-90)" text-anchor="middle">error against the reference</text>"#,
        x_off + 14.0,
        (t + b) / 2.0
    );
}

// ---------------------------------------------------------------- command

/// Reads the runs of `fidelity_runs.csv` back, in the ladder's order.
fn read_runs(path: &Path, settings: &[Setting]) -> Result<Vec<Vec<RunOutcome>>> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let mut runs = vec![Vec::new(); settings.len()];
    let width = RUNS_HEADER.split(',').count();
    for (n, line) in text.lines().enumerate().skip(1) {
        let f: Vec<&str> = line.splitn(width, ',').collect();
        if f.len() != width {
            bail!("{}:{}: expected {width} columns", path.display(), n + 1);
        }
        let Some(i) = settings.iter().position(|s| csv_cell(&s.name) == f[0]) else {
            bail!(
                "{}:{}: no setting {:?} in the ladder",
                path.display(),
                n + 1,
                f[0]
            );
        };
        let num = |k: usize| -> Result<f64> {
            f[k].parse()
                .with_context(|| format!("{}:{}: column {k}", path.display(), n + 1))
        };
        let opt = |k: usize| f[k].parse::<f64>().ok();
        let scene = settings[i].case.validate().ok();
        let cells = scene
            .as_ref()
            .and_then(|s| s.coupling.as_ref())
            .map_or([0, 0], |c| [c.gas.nx, c.gas.ny]);
        runs[i].push(RunOutcome {
            seed: num(1)? as u64,
            status: f[2].to_string(),
            cpu_s: num(3)?,
            wall_s: num(4)?,
            settle_cpu_s: num(5)?,
            simulated_s: num(6)?,
            particle_steps: num(7)? as u64,
            dt_dem: num(8)?,
            dt_gas: num(9)?,
            substeps: num(10)? as u32,
            cells,
            me: opt(11),
            lambda: opt(12),
            dp: opt(13),
            me_fit: opt(14),
            fit: f[15].to_string(),
            message: f[16].to_string(),
        });
    }
    Ok(runs)
}

fn write(path: &Path, text: &str) -> Result<()> {
    std::fs::write(path, text).with_context(|| format!("writing {}", path.display()))
}

pub fn fidelity(args: &FidelityArgs) -> Result<()> {
    let out = args.out.clone().unwrap_or_else(|| {
        PathBuf::from(if args.quick {
            "out/fidelity-quick"
        } else {
            "docs/fidelity"
        })
    });
    let path = args.case.clone().unwrap_or_else(|| {
        PathBuf::from(if args.quick {
            "examples/fidelity-quick.json"
        } else {
            "examples/fidelity-base.json"
        })
    });
    let seeds = args.seeds.unwrap_or(if args.quick { 1 } else { 3 });
    if seeds == 0 {
        bail!("--seeds must be at least 1");
    }
    if args.jobs == 0 {
        bail!("--jobs must be at least 1");
    }
    let text =
        std::fs::read_to_string(&path).with_context(|| format!("reading {}", path.display()))?;
    let base = Case::from_json(&text).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
    if !base.physics.gas {
        bail!(
            "{}: the fidelity study needs physics.gas: true",
            path.display()
        );
    }
    let ref_tc = base
        .validate()
        .map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?
        .contact_time;
    let mut settings = ladder(&base, args.quick)?;
    if !args.only.is_empty() {
        // A setting is named by its name or by its CSV spelling.
        let is = |s: &Setting, n: &str| n == s.name || n == csv_cell(&s.name);
        if let Some(unknown) = args
            .only
            .iter()
            .find(|n| !settings.iter().any(|s| is(s, n)))
        {
            bail!(
                "--only: no setting named {unknown:?}; the ladder has {:?}",
                settings.iter().map(|s| s.name.as_str()).collect::<Vec<_>>()
            );
        }
        settings.retain(|s| s.knob == "reference" || args.only.iter().any(|n| is(s, n)));
    }
    std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
    let title = format!(
        "Fidelity: {} ({} particles, {} s, {seeds} seed(s))",
        base.name,
        base.species.iter().map(|s| s.count).sum::<usize>(),
        base.run.duration
    );
    if args.replot {
        let runs = read_runs(&out.join("fidelity_runs.csv"), &settings)?;
        // A rung the runs file does not hold (added to the ladder after
        // those runs) is left out rather than shown as a row of NaN.
        // The reference stays first, run or not (the errors are its).
        let (settings, runs): (Vec<Setting>, Vec<Vec<RunOutcome>>) = settings
            .into_iter()
            .zip(runs)
            .filter(|(s, r)| s.knob == "reference" || !r.is_empty())
            .unzip();
        let rows = summarise(&settings, &runs, ref_tc);
        write(&out.join("fidelity.csv"), &summary_csv(&rows))?;
        write(&out.join("fidelity.svg"), &fidelity_svg(&rows, &title))?;
        eprintln!("replotted {} settings", rows.len());
        return Ok(());
    }
    let jobs: Vec<(usize, u64)> = (0..settings.len())
        .flat_map(|i| (0..seeds).map(move |k| (i, base.run.seed + k)))
        .collect();
    eprintln!(
        "fidelity study: {} settings x {seeds} seeds = {} runs, {} at a time",
        settings.len(),
        jobs.len(),
        args.jobs
    );
    let results: Mutex<Vec<Vec<RunOutcome>>> = Mutex::new(vec![Vec::new(); settings.len()]);
    let next = AtomicUsize::new(0);
    let started = std::time::Instant::now();
    std::thread::scope(|scope| {
        for _ in 0..args.jobs.min(jobs.len()) {
            scope.spawn(|| {
                loop {
                    let j = next.fetch_add(1, Ordering::SeqCst);
                    let Some(&(i, seed)) = jobs.get(j) else { break };
                    let o = run_one(&settings[i].case, seed);
                    eprintln!(
                        "[{:>4.0} s] {} seed {seed}: {} ({:.1} s CPU, {:.1} s wall){}",
                        started.elapsed().as_secs_f64(),
                        settings[i].name,
                        o.status,
                        o.cpu_s,
                        o.wall_s,
                        o.me.map_or(String::new(), |m| format!(", Me = {m:.3}, fit: {}", o.fit))
                    );
                    if let Ok(mut r) = results.lock() {
                        r[i].push(o);
                    }
                }
            });
        }
    });
    let mut runs = results
        .into_inner()
        .map_err(|_| anyhow::anyhow!("a study worker panicked"))?;
    for r in &mut runs {
        r.sort_by_key(|o| o.seed);
    }
    let rows = summarise(&settings, &runs, ref_tc);
    write(&out.join("fidelity.csv"), &summary_csv(&rows))?;
    write(&out.join("fidelity_runs.csv"), &runs_csv(&settings, &runs))?;
    write(&out.join("fidelity.svg"), &fidelity_svg(&rows, &title))?;
    eprintln!(
        "wrote {} ({} settings) in {:.0} s wall",
        out.join("fidelity.csv").display(),
        rows.len(),
        started.elapsed().as_secs_f64()
    );
    Ok(())
}
