//! `spout study stability`: a stability map of the numerical methods. Every
//! point of a map is a short real run, classified as
//!
//! - **stable**: the run finished and its balances hold (see the criteria
//!   below and docs/stability.md);
//! - **guarded**: a runtime guard stopped the run with a typed error
//!   (`SimError` for the DEM, `GasError` for the gas);
//! - **silent**: the run finished without an error but its results are wrong
//!   (NaN, particles lost, energy or speed blown up): the failure nobody sees.
//!
//! Grids: explicit DEM (dt/t_c × normal stiffness), gas alone (gas step ×
//! jet velocity, for k–ε and laminar), and a TODO row for the porosity-cell
//! grid that needs the gas–particle coupling.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use clap::{Args, Subcommand};
use nalgebra::Vector3;
use spout_server::artifacts::{escape, svg_open};
use spout_solver::gas::{GasConfig, GasError, GasSolver, Inlet, Top, Turbulence};
use spout_solver::scene::MAX_DT_FRACTION;
use spout_solver::{Case, Scene, SimError, Simulation};

#[derive(Subcommand)]
pub enum StudyCommand {
    /// Stability map of the methods: explicit DEM over dt/t_c × stiffness and
    /// the gas over time step × jet velocity; writes CSV and SVG per grid
    /// (see docs/stability.md).
    Stability(StabilityArgs),
    /// The rectangular spouted bed of Yue et al. (2020) against its PIV
    /// particle velocities: runs (resumably) or compares (see docs/validation.md).
    Yue2020(crate::yue2020::Yue2020Args),
    /// Cost against accuracy of the model and numerics choices, one knob at
    /// a time from the finest; writes fidelity.csv and fidelity.svg (see
    /// docs/fidelity.md).
    Fidelity(crate::fidelity::FidelityArgs),
}

#[derive(Args)]
pub struct StabilityArgs {
    /// Output folder (created if missing; default docs/stability, or out/stability-quick
    /// with --quick, so that a quick try never overwrites the committed study).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// A small, fast sample of each map with shorter runs (what the tests run).
    #[arg(long)]
    pub quick: bool,
    /// Which maps to run (comma-separated: dem, gas, porosity); the others'
    /// files are left as they are.
    #[arg(long, value_delimiter = ',', default_value = "dem,gas,porosity")]
    pub maps: Vec<String>,
}

pub fn run(which: StudyCommand) -> Result<()> {
    match which {
        StudyCommand::Stability(args) => stability(&args),
        StudyCommand::Yue2020(args) => crate::yue2020::run(&args),
        StudyCommand::Fidelity(args) => crate::fidelity::fidelity(&args),
    }
}

/// What became of one point of a map.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Outcome {
    Stable,
    Guarded,
    Silent,
}

impl Outcome {
    pub fn label(self) -> &'static str {
        match self {
            Outcome::Stable => "stable",
            Outcome::Guarded => "guarded",
            Outcome::Silent => "silent",
        }
    }

    fn colour(self) -> &'static str {
        match self {
            Outcome::Stable => "#2ca02c",
            Outcome::Guarded => "#f0a020",
            Outcome::Silent => "#d62728",
        }
    }
}

// ---------------------------------------------------------------- DEM map

/// Largest energy error of a stable DEM run, as a fraction of the
/// mechanical energy above the floor at the start (see [`DemPoint::energy_error`]).
pub const DEM_ENERGY_TOLERANCE: f64 = 0.02;
/// Energy checks per DEM run.
const DEM_CHECKS: u64 = 40;
/// The DEM bed: spheres of 2 mm glass.
const DEM_DIAMETER: f64 = 0.002;
const DEM_DENSITY: f64 = 2500.0;
const DEM_WIDTH: f64 = 0.04;
const DEM_HEIGHT: f64 = 0.05;
const DEM_DEPTH: f64 = 0.01;
/// Initial random velocity, uniform in ±this per component, m/s.
const DEM_STIR: f64 = 0.2;

/// The grid of the DEM map.
pub struct DemGrid {
    /// dt/t_c values.
    pub fractions: Vec<f64>,
    /// Normal stiffness values, N/m.
    pub stiffness: Vec<f64>,
    pub particles: usize,
    /// Simulated time per point, s.
    pub duration: f64,
}

impl DemGrid {
    pub fn full() -> DemGrid {
        DemGrid {
            fractions: vec![
                1.0 / 100.0,
                1.0 / 50.0,
                1.0 / 20.0,
                1.0 / 10.0,
                1.0 / 5.0,
                1.0 / 3.0,
                1.0 / 2.0,
                1.0,
            ],
            stiffness: vec![1e2, 1e3, 1e4, 1e5],
            particles: 400,
            duration: 0.03,
        }
    }

    pub fn quick() -> DemGrid {
        DemGrid {
            fractions: vec![1.0 / 50.0, 1.0 / 10.0, 1.0 / 5.0, 1.0 / 3.0, 1.0 / 2.0, 1.0],
            stiffness: vec![1e2, 1e3],
            particles: 300,
            duration: 0.01,
        }
    }
}

/// One point of the DEM map.
#[derive(Debug, Clone)]
pub struct DemPoint {
    /// Normal stiffness, N/m.
    pub stiffness: f64,
    /// dt/t_c, −.
    pub fraction: f64,
    /// DEM step, s.
    pub dt: f64,
    /// Shortest contact duration t_c, s.
    pub contact_time: f64,
    /// Whether case validation accepts this dt (dt ≤ t_c/5).
    pub accepted: bool,
    pub particles: usize,
    /// Steps asked for and steps done.
    pub steps: u64,
    pub steps_done: u64,
    pub outcome: Outcome,
    /// max |E(t) − E(0)| / E_ref over the checks, with E_ref the kinetic
    /// energy plus the potential energy above the floor at t = 0, −.
    pub energy_error: f64,
    /// Particles whose centre is outside the box at the end.
    pub lost: usize,
    /// Why it is not stable: the guard's code or the silent symptom.
    pub reason: String,
}

fn dem_case(grid: &DemGrid, stiffness: f64, dt: Option<f64>) -> Result<Case> {
    let json = serde_json::json!({
        "name": "stability-dem",
        "bed": {"width": DEM_WIDTH, "height": DEM_HEIGHT, "depth": DEM_DEPTH,
                "inlet": {"kind": "uniform"}},
        "species": [{"name": "glass", "diameter": DEM_DIAMETER, "density": DEM_DENSITY,
                     "count": grid.particles}],
        "contact": {"stiffness": stiffness, "restitution": 1.0, "friction": 0.0,
                    "wall_restitution": 1.0, "wall_friction": 0.0},
        "physics": {"gas": false},
        "numerics": {"dt_dem": dt},
        "run": {"duration": grid.duration, "sample_interval": grid.duration, "seed": 1}
    });
    Case::from_value(json).map_err(|e| anyhow::anyhow!("stability case: {e}"))
}

/// A small deterministic generator (SplitMix64) for the initial velocities.
struct SplitMix(u64);

impl SplitMix {
    fn next(&mut self) -> f64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^= z >> 31;
        (z >> 11) as f64 / (1u64 << 53) as f64
    }

    /// Uniform in [−a, a].
    fn symmetric(&mut self, a: f64) -> f64 {
        a * (2.0 * self.next() - 1.0)
    }
}

/// Mechanical energy above the floor: kinetic plus m g (y − r) per particle, J.
fn energy_above_floor(sim: &Simulation) -> f64 {
    let p = sim.particles();
    let g = -sim.scene().gravity.y;
    (0..p.len())
        .map(|i| {
            0.5 * p.mass[i] * p.velocity[i].norm_squared()
                + 0.5 * p.angular_velocity[i].norm_squared() / p.inv_inertia[i]
                + p.mass[i] * g * (p.position[i].y - p.radius[i])
        })
        .sum()
}

fn lost_particles(sim: &Simulation) -> usize {
    let s = sim.scene();
    sim.particles()
        .position
        .iter()
        .filter(|x| {
            !(x.x >= 0.0
                && x.x <= s.width
                && x.y >= 0.0
                && x.y <= s.height
                && x.z >= 0.0
                && x.z <= s.depth)
        })
        .count()
}

/// Runs one DEM point: the lattice bed of the case in an elastic, frictionless
/// closed box under gravity, every particle given a random velocity, dropped
/// and run for `grid.duration` at dt = `fraction` × t_c.
pub fn dem_point(grid: &DemGrid, stiffness: f64, fraction: f64) -> Result<DemPoint> {
    let probe: Scene = dem_case(grid, stiffness, None)?
        .validate()
        .map_err(|e| anyhow::anyhow!("stability case: {e}"))?;
    let t_c = probe.contact_time;
    // The step as a case file carries it (the case is read from JSON text,
    // which may move the last bit), and what validation says about it; the
    // map runs it either way.
    let case = dem_case(grid, stiffness, Some(fraction * t_c))?;
    let dt = case.numerics.dt_dem.unwrap_or(fraction * t_c);
    let accepted = case.validate().is_ok();
    let mut scene = probe;
    scene.dt = dt;
    scene.closed_top = true;
    let mut sim = Simulation::new(scene);
    let mut rng = SplitMix(0x5702_7E11);
    for v in sim.particles_mut().velocity.iter_mut() {
        *v = Vector3::new(
            rng.symmetric(DEM_STIR),
            rng.symmetric(DEM_STIR),
            rng.symmetric(DEM_STIR),
        );
    }
    sim.refresh_forces(false);
    let e0 = sim.energy().total();
    let e_ref = energy_above_floor(&sim);
    let steps = (grid.duration / dt).round().max(1.0) as u64;
    let every = (steps / DEM_CHECKS).max(1);
    let mut worst = 0.0f64;
    let mut error: Option<SimError> = None;
    let mut done = 0;
    while done < steps {
        if let Err(e) = sim.step() {
            error = Some(e);
            break;
        }
        done += 1;
        if done % every == 0 || done == steps {
            let e = sim.energy().total();
            let rel = ((e - e0) / e_ref).abs();
            // NaN must not hide behind max(): record it as infinite.
            worst = if rel.is_nan() {
                f64::INFINITY
            } else {
                worst.max(rel)
            };
        }
    }
    let lost = lost_particles(&sim);
    let nan = sim
        .particles()
        .position
        .iter()
        .chain(sim.particles().velocity.iter())
        .any(|x| !x.iter().all(|c| c.is_finite()));
    let (outcome, reason) = match &error {
        Some(e) => (Outcome::Guarded, e.code().to_string()),
        None if nan => (Outcome::Silent, "NaN in the state".into()),
        None if sim.particles().len() != grid.particles || lost > 0 => {
            (Outcome::Silent, format!("{lost} particles lost"))
        }
        None if !within(worst, DEM_ENERGY_TOLERANCE) => {
            (Outcome::Silent, format!("energy error {worst:.3e}"))
        }
        None => (Outcome::Stable, String::new()),
    };
    Ok(DemPoint {
        stiffness,
        fraction,
        dt,
        contact_time: t_c,
        accepted,
        particles: grid.particles,
        steps,
        steps_done: done,
        outcome,
        energy_error: worst,
        lost,
        reason,
    })
}

pub const DEM_CSV_HEADER: &str = "stiffness_n_per_m,dt_over_tc,dt_s,tc_s,validation_accepts,\
particles,steps,steps_done,outcome,energy_error,lost,reason";

pub fn dem_csv(points: &[DemPoint]) -> String {
    let mut s = format!(
        "# DEM stability map: elastic (e = 1), frictionless closed box under gravity, \
         stable = |dE|/E_ref <= {DEM_ENERGY_TOLERANCE}, no NaN, no particle lost; \
         validation accepts dt <= t_c/5\n{DEM_CSV_HEADER}\n"
    );
    for p in points {
        let _ = writeln!(
            s,
            "{:e},{:.6},{:.6e},{:.6e},{},{},{},{},{},{:.6e},{},{}",
            p.stiffness,
            p.fraction,
            p.dt,
            p.contact_time,
            p.accepted,
            p.particles,
            p.steps,
            p.steps_done,
            p.outcome.label(),
            p.energy_error,
            p.lost,
            p.reason
        );
    }
    s
}

// ---------------------------------------------------------------- gas map

/// Continuity residual a stable gas step stays below (round-off is ~1e-16).
pub const GAS_RESIDUAL_TOLERANCE: f64 = 1e-8;
/// |outflow − inflow| / inflow a stable gas step stays below.
pub const GAS_BALANCE_TOLERANCE: f64 = 1e-8;
/// A stable jet never exceeds this multiple of the inlet velocity (the guard,
/// `gas::SPEED_LIMIT_FACTOR`, stops at 10×).
pub const GAS_SPEED_BOUND: f64 = 2.0;
const GAS_WIDTH: f64 = 0.15;
const GAS_HEIGHT: f64 = 0.45;
const GAS_JET: f64 = 0.01;

/// The grid of a gas map.
pub struct GasGrid {
    pub steps_s: Vec<f64>,
    pub velocities: Vec<f64>,
    /// Steps per point: `duration / dt`, clamped to `min_steps..=max_steps`.
    pub duration: f64,
    pub min_steps: u64,
    pub max_steps: u64,
    /// Cells (nx, ny).
    pub cells: (usize, usize),
}

impl GasGrid {
    /// Steps of the point at gas step `dt`.
    pub fn steps_for(&self, dt: f64) -> u64 {
        ((self.duration / dt).round() as u64).clamp(self.min_steps, self.max_steps)
    }

    pub fn full() -> GasGrid {
        GasGrid {
            steps_s: vec![1e-5, 1e-4, 1e-3, 1e-2],
            velocities: vec![1.0, 5.0, 10.0, 20.0, 40.0],
            duration: 0.6,
            min_steps: 300,
            max_steps: 1000,
            cells: (30, 90),
        }
    }

    pub fn quick() -> GasGrid {
        GasGrid {
            steps_s: vec![1e-4, 1e-2],
            velocities: vec![1.0, 20.0],
            duration: 0.0,
            min_steps: 60,
            max_steps: 60,
            cells: (30, 90),
        }
    }
}

/// The turbulence models mapped.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum GasModel {
    KEpsilon,
    Laminar,
}

impl GasModel {
    pub fn name(self) -> &'static str {
        match self {
            GasModel::KEpsilon => "k_epsilon",
            GasModel::Laminar => "laminar",
        }
    }

    fn turbulence(self) -> Turbulence {
        match self {
            // I = 5%, length scale 0.07 × the jet width.
            GasModel::KEpsilon => Turbulence::KEpsilon {
                intensity: 0.05,
                length_scale: 0.07 * GAS_JET,
            },
            GasModel::Laminar => Turbulence::Laminar,
        }
    }
}

/// One point of a gas map.
#[derive(Debug, Clone)]
pub struct GasPoint {
    pub model: GasModel,
    /// Gas step, s.
    pub dt: f64,
    /// Jet velocity, m/s.
    pub inlet: f64,
    /// Nominal Courant number of the jet, U_in Δt / Δy, −.
    pub courant_nominal: f64,
    /// Largest Courant number the run reached (or the guard reported), −.
    pub courant_max: f64,
    pub steps: u64,
    pub steps_done: u64,
    pub outcome: Outcome,
    /// Largest continuity residual, −.
    pub residual: f64,
    /// Largest |outflow − inflow| / inflow, −.
    pub imbalance: f64,
    /// Largest face speed, m/s.
    pub max_speed: f64,
    pub reason: String,
}

pub fn gas_config(grid: &GasGrid, model: GasModel, dt: f64, inlet: f64) -> GasConfig {
    GasConfig {
        width: GAS_WIDTH,
        height: GAS_HEIGHT,
        depth: 0.015,
        nx: grid.cells.0,
        ny: grid.cells.1,
        density: 1.2,
        viscosity: 1.8e-5,
        gravity: [0.0, -9.81],
        inlet: Inlet::Jet {
            width: GAS_JET,
            velocity: inlet,
        },
        top: Top::Outlet { pressure: 0.0 },
        dt,
        turbulence: model.turbulence(),
    }
}

/// Runs one gas point: the jet into gas at rest, [`GasGrid::steps_for`] steps.
pub fn gas_point(grid: &GasGrid, model: GasModel, dt: f64, inlet: f64) -> GasPoint {
    let cfg = gas_config(grid, model, dt, inlet);
    let dy = GAS_HEIGHT / grid.cells.1 as f64;
    let mut point = GasPoint {
        model,
        dt,
        inlet,
        courant_nominal: inlet * dt / dy,
        courant_max: 0.0,
        steps: grid.steps_for(dt),
        steps_done: 0,
        outcome: Outcome::Stable,
        residual: 0.0,
        imbalance: 0.0,
        max_speed: 0.0,
        reason: String::new(),
    };
    let mut gas = match GasSolver::new(&cfg) {
        Ok(g) => g,
        Err(e) => {
            point.outcome = Outcome::Guarded;
            point.reason = gas_code(&e).into();
            return point;
        }
    };
    let mut silent: Vec<String> = Vec::new();
    for _ in 0..point.steps {
        match gas.step() {
            Ok(s) => {
                point.steps_done += 1;
                point.courant_max = nan_max(point.courant_max, s.courant);
                point.residual = nan_max(point.residual, s.continuity_residual);
                point.imbalance = nan_max(
                    point.imbalance,
                    (s.outflow - s.inflow).abs() / s.inflow.abs().max(f64::MIN_POSITIVE),
                );
                point.max_speed = nan_max(point.max_speed, s.max_speed);
            }
            Err(e) => {
                if let GasError::Unstable {
                    courant, max_speed, ..
                } = e
                {
                    point.courant_max = nan_max(point.courant_max, courant);
                    point.max_speed = nan_max(point.max_speed, max_speed);
                }
                point.outcome = Outcome::Guarded;
                point.reason = gas_code(&e).into();
                return point;
            }
        }
    }
    let fields_finite = gas
        .u()
        .iter()
        .chain(gas.v())
        .chain(gas.p())
        .all(|x| x.is_finite());
    if !fields_finite {
        silent.push("non-finite field".into());
    }
    if !within(point.residual, GAS_RESIDUAL_TOLERANCE) {
        silent.push(format!("continuity residual {:.2e}", point.residual));
    }
    if !within(point.imbalance, GAS_BALANCE_TOLERANCE) {
        silent.push(format!("mass imbalance {:.2e}", point.imbalance));
    }
    if !within(point.max_speed, GAS_SPEED_BOUND * inlet) {
        silent.push(format!(
            "speed {:.1} m/s > {GAS_SPEED_BOUND} x inlet",
            point.max_speed
        ));
    }
    if !silent.is_empty() {
        point.outcome = Outcome::Silent;
        point.reason = silent.join("; ");
    }
    point
}

/// `x <= limit`, false for NaN.
fn within(x: f64, limit: f64) -> bool {
    x <= limit
}

/// Largest of `a` and `b`, with NaN winning (so it is never lost).
fn nan_max(a: f64, b: f64) -> f64 {
    if a.is_nan() || b.is_nan() {
        f64::NAN
    } else {
        a.max(b)
    }
}

fn gas_code(e: &GasError) -> &'static str {
    match e {
        GasError::Config { .. } => "config",
        GasError::Input(_) => "input",
        GasError::Solve { .. } => "solve_failed",
        GasError::Unstable { .. } => "unstable",
        GasError::NonFinite { .. } => "non_finite",
    }
}

pub const GAS_CSV_HEADER: &str = "model,dt_s,inlet_m_per_s,courant_nominal,courant_max,steps,\
steps_done,outcome,continuity_residual,mass_imbalance,max_speed_m_per_s,reason";

pub fn gas_csv(points: &[GasPoint], grid: &GasGrid) -> String {
    let mut s = format!(
        "# gas stability map: {GAS_JET} m jet into a {GAS_WIDTH} x {GAS_HEIGHT} m domain, \
         {}x{} cells, {} s / dt steps per point (at least {}, at most {}); stable = finite, continuity residual <= \
         {GAS_RESIDUAL_TOLERANCE:e}, |out - in|/in <= {GAS_BALANCE_TOLERANCE:e}, \
         max speed <= {GAS_SPEED_BOUND} x inlet; courant_nominal = U_in dt/dy\n\
         {GAS_CSV_HEADER}\n",
        grid.cells.0, grid.cells.1, grid.duration, grid.min_steps, grid.max_steps
    );
    for p in points {
        let _ = writeln!(
            s,
            "{},{:e},{},{:.4},{:.4},{},{},{},{:.3e},{:.3e},{:.4},{}",
            p.model.name(),
            p.dt,
            p.inlet,
            p.courant_nominal,
            p.courant_max,
            p.steps,
            p.steps_done,
            p.outcome.label(),
            p.residual,
            p.imbalance,
            p.max_speed,
            p.reason
        );
    }
    s
}

// ---------------------------------------------------------------- charts

/// One coloured point of a map chart.
pub struct MapPoint {
    pub x: f64,
    pub y: f64,
    pub outcome: Outcome,
    /// Small text under the marker (e.g. the Courant number).
    pub note: String,
}

/// A map chart: points on log–log axes at the grid values, a legend, and
/// optionally a vertical dashed line (e.g. the validation limit).
pub struct MapChart<'a> {
    pub title: &'a str,
    pub x_label: &'a str,
    pub y_label: &'a str,
    pub x_ticks: &'a [(f64, String)],
    pub y_ticks: &'a [(f64, String)],
    pub points: &'a [MapPoint],
    pub limit: Option<(f64, &'a str)>,
}

/// A self-contained SVG of the map: log axes spanning the ticks, one marker per point.
pub fn map_svg(c: &MapChart<'_>) -> String {
    const W: f64 = 680.0;
    const H: f64 = 420.0;
    const LEFT: f64 = 90.0;
    const RIGHT: f64 = 150.0;
    const TOP: f64 = 44.0;
    const BOTTOM: f64 = 60.0;
    let span = |t: &[(f64, String)]| {
        let lo = t.iter().map(|t| t.0.log10()).fold(f64::INFINITY, f64::min);
        let hi = t
            .iter()
            .map(|t| t.0.log10())
            .fold(f64::NEG_INFINITY, f64::max);
        let pad = ((hi - lo) * 0.08).max(0.1);
        (lo - pad, hi + pad)
    };
    let (x0, x1) = span(c.x_ticks);
    let (y0, y1) = span(c.y_ticks);
    let sx = |x: f64| LEFT + (x.log10() - x0) / (x1 - x0) * (W - LEFT - RIGHT);
    let sy = |y: f64| H - BOTTOM - (y.log10() - y0) / (y1 - y0) * (H - TOP - BOTTOM);
    let mut svg = svg_open(W, H, (LEFT + W - RIGHT) / 2.0, c.title);
    for (x, label) in c.x_ticks {
        let px = sx(*x);
        let _ = writeln!(
            svg,
            r##"<line x1="{px:.1}" y1="{TOP}" x2="{px:.1}" y2="{:.1}" stroke="#e5e5e5"/><text x="{px:.1}" y="{:.1}" text-anchor="middle">{}</text>"##,
            H - BOTTOM,
            H - BOTTOM + 16.0,
            escape(label)
        );
    }
    for (y, label) in c.y_ticks {
        let py = sy(*y);
        let _ = writeln!(
            svg,
            r##"<line x1="{LEFT}" y1="{py:.1}" x2="{:.1}" y2="{py:.1}" stroke="#e5e5e5"/><text x="{:.1}" y="{:.1}" text-anchor="end">{}</text>"##,
            W - RIGHT,
            LEFT - 6.0,
            py + 4.0,
            escape(label)
        );
    }
    let _ = writeln!(
        svg,
        r#"<rect x="{LEFT}" y="{TOP}" width="{}" height="{}" fill="none" stroke="black"/>"#,
        W - LEFT - RIGHT,
        H - TOP - BOTTOM
    );
    if let Some((x, label)) = c.limit {
        let px = sx(x);
        let _ = writeln!(
            svg,
            r##"<line x1="{px:.1}" y1="{TOP}" x2="{px:.1}" y2="{:.1}" stroke="#555" stroke-dasharray="6 4"/><text x="{:.1}" y="{:.1}" font-size="11" fill="#555">{}</text>"##,
            H - BOTTOM,
            px + 4.0,
            TOP + 14.0,
            escape(label)
        );
    }
    for p in c.points {
        let (px, py) = (sx(p.x), sy(p.y));
        let _ = writeln!(
            svg,
            r##"<circle cx="{px:.1}" cy="{py:.1}" r="9" fill="{}" stroke="#333"><title>{}</title></circle>"##,
            p.outcome.colour(),
            p.outcome.label()
        );
        if !p.note.is_empty() {
            let _ = writeln!(
                svg,
                r#"<text x="{px:.1}" y="{:.1}" text-anchor="middle" font-size="9">{}</text>"#,
                py + 20.0,
                escape(&p.note)
            );
        }
    }
    let _ = writeln!(
        svg,
        r#"<text x="{}" y="{}" text-anchor="middle">{}</text>"#,
        (LEFT + W - RIGHT) / 2.0,
        H - 16.0,
        escape(c.x_label)
    );
    let _ = writeln!(
        svg,
        r#"<text transform="translate(20,{}) rotate(-90)" text-anchor="middle">{}</text>"#,
        (TOP + H - BOTTOM) / 2.0,
        escape(c.y_label)
    );
    let lx = W - RIGHT + 20.0;
    for (k, o) in [Outcome::Stable, Outcome::Guarded, Outcome::Silent]
        .iter()
        .enumerate()
    {
        let ly = TOP + 20.0 + 24.0 * k as f64;
        let _ = writeln!(
            svg,
            r##"<circle cx="{lx}" cy="{ly}" r="7" fill="{}" stroke="#333"/><text x="{}" y="{}">{}</text>"##,
            o.colour(),
            lx + 14.0,
            ly + 4.0,
            o.label()
        );
    }
    svg.push_str("</svg>\n");
    svg
}

/// Two significant digits, plainly written (0.002, 0.4, 8, 80).
fn short(x: f64) -> String {
    if x >= 10.0 {
        format!("{x:.0}")
    } else if x >= 1.0 {
        format!("{x:.1}")
    } else if x > 0.0 {
        let digits = (1 - x.log10().floor() as i32).max(0) as usize;
        format!("{x:.digits$}")
    } else {
        "0".into()
    }
}

fn fraction_label(f: f64) -> String {
    if f >= 1.0 {
        format!("{f}")
    } else {
        format!("1/{}", (1.0 / f).round())
    }
}

pub fn dem_svg(grid: &DemGrid, points: &[DemPoint]) -> String {
    let x_ticks: Vec<(f64, String)> = grid
        .fractions
        .iter()
        .map(|&f| (f, fraction_label(f)))
        .collect();
    let y_ticks: Vec<(f64, String)> = grid
        .stiffness
        .iter()
        .map(|&k| (k, format!("{k:.0e}")))
        .collect();
    let map: Vec<MapPoint> = points
        .iter()
        .map(|p| MapPoint {
            x: p.fraction,
            y: p.stiffness,
            outcome: p.outcome,
            note: if p.energy_error.is_finite() && p.outcome != Outcome::Guarded {
                format!("{:.1e}", p.energy_error)
            } else {
                String::new()
            },
        })
        .collect();
    map_svg(&MapChart {
        title: &format!(
            "Explicit DEM: {} elastic spheres, {} s each (note: |dE|/E_ref)",
            grid.particles, grid.duration
        ),
        x_label: "dt / t_c (log)",
        y_label: "normal stiffness k, N/m (log)",
        x_ticks: &x_ticks,
        y_ticks: &y_ticks,
        points: &map,
        limit: Some((MAX_DT_FRACTION, "validation limit t_c/5")),
    })
}

pub fn gas_svg(grid: &GasGrid, model: GasModel, points: &[GasPoint]) -> String {
    let x_ticks: Vec<(f64, String)> = grid
        .steps_s
        .iter()
        .map(|&d| (d, format!("{d:.0e}")))
        .collect();
    let y_ticks: Vec<(f64, String)> = grid
        .velocities
        .iter()
        .map(|&u| (u, format!("{u}")))
        .collect();
    let map: Vec<MapPoint> = points
        .iter()
        .map(|p| MapPoint {
            x: p.dt,
            y: p.inlet,
            outcome: p.outcome,
            note: format!("Co {}", short(p.courant_nominal)),
        })
        .collect();
    map_svg(&MapChart {
        title: &format!(
            "Gas alone ({}): {} m jet, {}-{} steps each",
            model.name().replace('_', "-"),
            GAS_JET,
            grid.min_steps,
            grid.max_steps
        ),
        x_label: "gas time step, s (log); note: nominal Courant U_in dt/dy",
        y_label: "jet velocity, m/s (log)",
        x_ticks: &x_ticks,
        y_ticks: &y_ticks,
        points: &map,
        limit: None,
    })
}

// ---------------------------------------------------------------- driver

fn write(path: &Path, text: &str) -> Result<()> {
    std::fs::write(path, text).with_context(|| format!("writing {}", path.display()))
}

fn stability(args: &StabilityArgs) -> Result<()> {
    let out = args.out.clone().unwrap_or_else(|| {
        PathBuf::from(if args.quick {
            "out/stability-quick"
        } else {
            "docs/stability"
        })
    });
    std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
    // One thread: the small bed runs serially anyway, and the map is deterministic.
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .context("starting the solver thread")?;
    let (dem, gas) = if args.quick {
        (DemGrid::quick(), GasGrid::quick())
    } else {
        (DemGrid::full(), GasGrid::full())
    };

    for m in &args.maps {
        if !["dem", "gas", "porosity"].contains(&m.as_str()) {
            anyhow::bail!("--maps: unknown map {m:?}; choose from dem, gas, porosity");
        }
    }
    let want = |m: &str| args.maps.iter().any(|x| x == m);
    if want("dem") {
        let mut dem_points = Vec::new();
        for &k in &dem.stiffness {
            for &f in &dem.fractions {
                let p = pool.install(|| dem_point(&dem, k, f))?;
                eprintln!(
                    "dem  k = {k:>7.0e} N/m  dt/t_c = {:>5}  {:<7}  validation {}  |dE|/E_ref = {:.2e}  {}",
                    fraction_label(f),
                    p.outcome.label(),
                    if p.accepted { "accepts" } else { "rejects" },
                    p.energy_error,
                    p.reason
                );
                dem_points.push(p);
            }
        }
        write(&out.join("dem.csv"), &dem_csv(&dem_points))?;
        write(&out.join("dem.svg"), &dem_svg(&dem, &dem_points))?;
    }

    if want("gas") {
        for model in [GasModel::KEpsilon, GasModel::Laminar] {
            let mut points = Vec::new();
            for &u in &gas.velocities {
                for &dt in &gas.steps_s {
                    let p = pool.install(|| gas_point(&gas, model, dt, u));
                    eprintln!(
                        "gas  {:<9}  u = {u:>4} m/s  dt = {dt:.0e} s  Co = {:>8.3}  {:<7}  \
                         max speed {:.2} m/s  {}",
                        model.name(),
                        p.courant_nominal,
                        p.outcome.label(),
                        p.max_speed,
                        p.reason
                    );
                    points.push(p);
                }
            }
            let name = format!("gas_{}", model.name());
            write(&out.join(format!("{name}.csv")), &gas_csv(&points, &gas))?;
            write(
                &out.join(format!("{name}.svg")),
                &gas_svg(&gas, model, &points),
            )?;
        }
    }
    if want("porosity") {
        let porosity = if args.quick {
            crate::porosity_map::PorosityGrid::quick()
        } else {
            crate::porosity_map::PorosityGrid::full()
        };
        let mut porosity_points = Vec::new();
        for &u in &porosity.u_over_umf {
            for &r in &porosity.cell_over_diameter {
                let p = pool.install(|| crate::porosity_map::porosity_point(&porosity, u, r))?;
                eprintln!(
                    "porosity  cell/d = {:>5.2}  u/u_mf = {u:>3}  {:<7}  validation {}  dp/W = {:.3}  \
                     min eps {:.3}  clamped {}  {}",
                    p.cell_over_diameter,
                    p.outcome.label(),
                    if p.accepted { "accepts" } else { "rejects" },
                    p.weight_ratio,
                    p.min_porosity,
                    p.clamped_cell_steps,
                    p.reason
                );
                porosity_points.push(p);
            }
        }
        write(
            &out.join("porosity.csv"),
            &crate::porosity_map::csv(&porosity, &porosity_points),
        )?;
        write(
            &out.join("porosity.svg"),
            &crate::porosity_map::svg(&porosity, &porosity_points),
        )?;
    }
    eprintln!("wrote the maps to {}", out.display());
    Ok(())
}
