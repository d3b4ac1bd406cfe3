//! The porosity part of `spout study stability`: gas cell size over particle
//! diameter × gas velocity, on a coupled fluidized bed (docs/stability.md §3).
//!
//! The check that can fail is a momentum balance: a fluidized bed's
//! pressure drop carries its buoyant weight, Δp = N (ρ_p − ρ_g) V_p g / (W D)
//! (e.g. Kunii & Levenspiel 1991, ch. 3). When the porosity averaging onto
//! the cells breaks down (cells of one or two particle diameters), the drag
//! a cell sees swings with single particles and the balance is lost while
//! the run goes on: a silent failure unless a guard stops it.

use anyhow::Result;
use spout_solver::simulation::NoObserver;
use spout_solver::{Case, Simulation};

use crate::stability::{MapChart, MapPoint, Outcome, map_svg};

/// Spheres of 2 mm glass in a 0.03 × 0.015 m slab (the bed of the
/// fluidized-bed coupling test), 0.45 m tall so that its slugs stay in.
const DIAMETER: f64 = 0.002;
const DENSITY: f64 = 2500.0;
const WIDTH: f64 = 0.03;
const DEPTH: f64 = 0.015;
const HEIGHT: f64 = 0.45;
const GAS_DENSITY: f64 = 1.205;
/// Largest |Δp / buoyant weight − 1| of a stable point, −. The coupling
/// test of a bed like this one meets 5% at the default cells
/// (solver/tests/coupling_beds.rs); 10% leaves room for the bubbling
/// scatter of a shorter, smaller run.
pub const WEIGHT_TOLERANCE: f64 = 0.10;

/// The grid of the porosity map.
#[derive(Debug, Clone)]
pub struct PorosityGrid {
    /// Requested cell size / particle diameter (the cell counts are rounded).
    pub cell_over_diameter: Vec<f64>,
    /// Superficial gas velocity / u_mf (Wen–Yu).
    pub u_over_umf: Vec<f64>,
    pub particles: usize,
    /// Simulated time per point, s (Δp is averaged over its second half).
    pub duration: f64,
}

impl PorosityGrid {
    pub fn full() -> PorosityGrid {
        PorosityGrid {
            cell_over_diameter: vec![1.0, 1.25, 1.5, 2.0, 3.0, 5.0],
            u_over_umf: vec![1.5, 2.0],
            particles: 1500,
            duration: 0.8,
        }
    }

    pub fn quick() -> PorosityGrid {
        PorosityGrid {
            cell_over_diameter: vec![1.5, 3.0],
            u_over_umf: vec![2.0],
            particles: 1500,
            duration: 0.5,
        }
    }
}

/// One point of the porosity map.
#[derive(Debug, Clone)]
pub struct PorosityPoint {
    pub requested: f64,
    /// Smaller cell side / particle diameter after rounding the counts (what
    /// validation checks).
    pub cell_over_diameter: f64,
    pub cells: [usize; 2],
    pub u_over_umf: f64,
    /// Whether case validation accepts these cells (it refuses < 1.5 d).
    pub accepted: bool,
    pub outcome: Outcome,
    /// Mean Δp over the second half / buoyant weight per area, −.
    pub weight_ratio: f64,
    /// Lowest raw cell porosity and cell-steps clamped to the minimum.
    pub min_porosity: f64,
    pub clamped_cell_steps: u64,
    pub max_continuity_residual: f64,
    pub reason: String,
}

fn case(grid: &PorosityGrid, u_star: f64, cells: Option<[usize; 2]>) -> Result<Case> {
    let json = serde_json::json!({
        "name": "stability-porosity",
        "bed": {"width": WIDTH, "height": HEIGHT, "depth": DEPTH,
                "inlet": {"kind": "uniform", "ramp": 0.05}},
        "species": [{"name": "glass", "diameter": DIAMETER, "density": DENSITY,
                     "count": grid.particles}],
        "gas": {"u_over_umf": u_star, "density": GAS_DENSITY},
        "physics": {"gas": true, "turbulence": "laminar", "saffman": false, "magnus": false},
        "numerics": {"cells": cells},
        "run": {"duration": grid.duration, "sample_interval": 0.005, "seed": 1}
    });
    Case::from_value(json).map_err(|e| anyhow::anyhow!("porosity map case: {e}"))
}

/// Runs one point: the bed at `u_star` × u_mf with cells of about `ratio`
/// particle diameters (validation bypassed below its 1.5 d limit: the point
/// is run on a valid scene whose gas grid is overwritten).
pub fn porosity_point(grid: &PorosityGrid, u_star: f64, ratio: f64) -> Result<PorosityPoint> {
    let nx = ((WIDTH / (ratio * DIAMETER)).round() as usize).max(2);
    let ny = ((HEIGHT / (ratio * DIAMETER)).round() as usize).max(2);
    let accepted = case(grid, u_star, Some([nx, ny]))?.validate().is_ok();
    let mut scene = case(grid, u_star, None)?
        .validate()
        .map_err(|e| anyhow::anyhow!("porosity map case: {e}"))?;
    if let Some(c) = scene.coupling.as_mut() {
        c.gas.nx = nx;
        c.gas.ny = ny;
    }
    scene.case.numerics.cells = Some([nx, ny]);
    let gas_density = scene.case.gas.density;
    let mut sim = Simulation::new(scene);
    let run = sim.run(&mut NoObserver);
    let weight = grid.particles as f64 * (DENSITY - gas_density) * std::f64::consts::PI / 6.0
        * DIAMETER.powi(3)
        * spout_solver::scene::GRAVITY
        / (WIDTH * DEPTH);
    let p = sim.particles();
    let nan = p
        .position
        .iter()
        .chain(p.velocity.iter())
        .any(|x| !x.iter().all(|c| c.is_finite()));
    let lost = p
        .position
        .iter()
        .filter(|x| !(x.x >= 0.0 && x.x <= WIDTH && x.y >= 0.0 && x.y <= HEIGHT))
        .count();
    let coupling = sim.coupling();
    let mut point = PorosityPoint {
        requested: ratio,
        cell_over_diameter: (WIDTH / nx as f64).min(HEIGHT / ny as f64) / DIAMETER,
        cells: [nx, ny],
        u_over_umf: u_star,
        accepted,
        outcome: Outcome::Stable,
        weight_ratio: f64::NAN,
        min_porosity: coupling.map_or(f64::NAN, |c| c.min_raw_porosity()),
        clamped_cell_steps: coupling.map_or(0, |c| c.clamped_cell_steps()),
        max_continuity_residual: coupling.map_or(f64::NAN, |c| c.max_continuity_residual()),
        reason: String::new(),
    };
    match run {
        Err(e) => {
            point.outcome = Outcome::Guarded;
            point.reason = e.code().to_string();
        }
        Ok(result) => {
            let dp = result.pressure_drop.map_or(f64::NAN, |s| s.mean);
            point.weight_ratio = dp / weight;
            let off = (point.weight_ratio - 1.0).abs();
            (point.outcome, point.reason) = if nan {
                (Outcome::Silent, "NaN in the state".into())
            } else if lost > 0 || p.len() != grid.particles {
                (Outcome::Silent, format!("{lost} particles lost"))
            } else if off.is_nan() || off > WEIGHT_TOLERANCE {
                (
                    Outcome::Silent,
                    format!("dp is {:.3} of the bed weight", point.weight_ratio),
                )
            } else {
                (Outcome::Stable, String::new())
            };
        }
    }
    Ok(point)
}

pub const CSV_HEADER: &str = "cell_over_diameter_requested,cell_over_diameter,nx,ny,u_over_umf,\
validation_accepts,outcome,dp_over_weight,min_raw_porosity,clamped_cell_steps,\
max_continuity_residual,reason";

pub fn csv(grid: &PorosityGrid, points: &[PorosityPoint]) -> String {
    let mut s = format!(
        "# porosity cell size / particle diameter map: {} spheres of {} m glass, fluidized \
         (uniform inlet, laminar gas), {} s per point; stable = finished, no NaN, no particle \
         lost, |dp/weight - 1| <= {}\n{CSV_HEADER}\n",
        grid.particles, DIAMETER, grid.duration, WEIGHT_TOLERANCE
    );
    for p in points {
        s += &format!(
            "{},{:.4},{},{},{},{},{},{:.4},{:.4},{},{:.3e},{}\n",
            p.requested,
            p.cell_over_diameter,
            p.cells[0],
            p.cells[1],
            p.u_over_umf,
            p.accepted,
            p.outcome.label(),
            p.weight_ratio,
            p.min_porosity,
            p.clamped_cell_steps,
            p.max_continuity_residual,
            p.reason
        );
    }
    s
}

pub fn svg(grid: &PorosityGrid, points: &[PorosityPoint]) -> String {
    let x_ticks: Vec<(f64, String)> = grid
        .cell_over_diameter
        .iter()
        .map(|&r| (r, format!("{r}")))
        .collect();
    let y_ticks: Vec<(f64, String)> = grid
        .u_over_umf
        .iter()
        .map(|&u| (u, format!("{u}")))
        .collect();
    let map: Vec<MapPoint> = points
        .iter()
        .map(|p| MapPoint {
            x: p.requested,
            y: p.u_over_umf,
            outcome: p.outcome,
            note: if p.weight_ratio.is_finite() {
                format!("dp/W {:.2}", p.weight_ratio)
            } else {
                String::new()
            },
        })
        .collect();
    map_svg(&MapChart {
        title: &format!(
            "Porosity cells: {} fluidized spheres, {} s each (note: dp / bed weight)",
            grid.particles, grid.duration
        ),
        x_label: "gas cell size / particle diameter (log)",
        y_label: "u / u_mf (log)",
        x_ticks: &x_ticks,
        y_ticks: &y_ticks,
        points: &map,
        limit: Some((
            spout_solver::scene::MIN_CELL_DIAMETERS,
            "validation limit 1.5 d",
        )),
    })
}
