//! The result record of a run (`result.json`), and the final-state table.

use std::fmt::Write as _;

use serde::{Deserialize, Serialize};

use crate::simulation::Simulation;

/// How a run ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RunStatus {
    /// Ran the whole `run.duration`.
    Completed,
    /// The observer asked to stop at a sample.
    Stopped,
    /// `run.stop_at_equilibrium`: the mixing index reached its equilibrium
    /// before `run.duration` (a successful, shorter run).
    Equilibrium,
    /// The observer's cancel flag was raised.
    Cancelled,
}

/// A time series with the mean over its second half.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Series {
    /// `[t, value]` pairs, t in s, the value in the unit of the quantity
    /// (the field's doc where the series is kept).
    pub series: Vec<[f64; 2]>,
    /// Mean of the values with t ≥ duration/2, in the values' unit.
    pub mean: f64,
}

impl Series {
    /// Builds the series and its mean over the second half of `duration` (s):
    /// the samples with t ≥ duration/2 − `slack` (s; the time step, so a
    /// sample taken within a step of the midpoint counts).
    pub fn with_second_half_mean(series: Vec<[f64; 2]>, duration: f64, slack: f64) -> Series {
        let half: Vec<f64> = series
            .iter()
            .filter(|p| p[0] >= 0.5 * duration - slack)
            .map(|p| p[1])
            .collect();
        let mean = if half.is_empty() {
            series.last().map(|p| p[1]).unwrap_or(0.0)
        } else {
            half.iter().sum::<f64>() / half.len() as f64
        };
        Series { series, mean }
    }
}

/// Wall time spent in each stage, s (summed over a run's sessions).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct StageSeconds {
    /// DEM kick and drift, s.
    pub integration: f64,
    /// DEM neighbour-list rebuilds, s.
    pub neighbours: f64,
    /// DEM contact forces (with the fused second kick), s.
    pub contacts: f64,
    /// Coupling: porosity, s.
    pub porosity: f64,
    /// Coupling: fluid forces and their reaction, s.
    pub fluid_forces: f64,
    /// Gas: the whole gas step (its stages below plus its guards), s.
    pub gas: f64,
    /// Gas: mass fluxes and momentum predictors, s.
    pub gas_momentum: f64,
    /// Gas: pressure correction, s.
    pub gas_pressure: f64,
    /// Gas: k–ε transport, s.
    pub gas_turbulence: f64,
}

impl std::ops::Add for StageSeconds {
    type Output = StageSeconds;
    fn add(self, o: StageSeconds) -> StageSeconds {
        StageSeconds {
            integration: self.integration + o.integration,
            neighbours: self.neighbours + o.neighbours,
            contacts: self.contacts + o.contacts,
            porosity: self.porosity + o.porosity,
            fluid_forces: self.fluid_forces + o.fluid_forces,
            gas: self.gas + o.gas,
            gas_momentum: self.gas_momentum + o.gas_momentum,
            gas_pressure: self.gas_pressure + o.gas_pressure,
            gas_turbulence: self.gas_turbulence + o.gas_turbulence,
        }
    }
}

/// Stage times of a run so far and the steps they cover (kept in
/// checkpoints, so a resumed run reports its shares over all its steps).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct StageTime {
    /// Wall time per stage, s.
    pub seconds: StageSeconds,
    /// DEM steps covered.
    pub steps: u64,
}

/// Share of the run's stage time per stage, − (they add up to 1).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct StageShares {
    /// DEM: kick and drift.
    pub integration: f64,
    /// DEM: neighbour-list rebuilds.
    pub neighbours: f64,
    /// DEM: contact forces (with the fused second kick).
    pub contacts: f64,
    /// Coupling: porosity from the particles.
    #[serde(default)]
    pub porosity: f64,
    /// Coupling: drag, pressure-gradient and lift forces and their reaction.
    #[serde(default)]
    pub fluid_forces: f64,
    /// Gas: mass fluxes and momentum predictors.
    #[serde(default)]
    pub gas_momentum: f64,
    /// Gas: pressure correction.
    #[serde(default)]
    pub gas_pressure: f64,
    /// Gas: k–ε transport.
    #[serde(default)]
    pub gas_turbulence: f64,
}

/// Share of the run's stage time in the particles, the gas and the coupling, −.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct PhaseShares {
    /// Integration, neighbours and contacts.
    pub dem: f64,
    /// The gas step.
    pub gas: f64,
    /// Porosity and fluid forces.
    pub coupling: f64,
}

/// Wall-clock figures of a run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Timing {
    /// Wall time of the whole run including settling, s.
    pub wall_s: f64,
    /// Wall time of the run after settling, s.
    pub run_wall_s: f64,
    /// Wall time of settling, s.
    pub settle_wall_s: f64,
    /// Particles × steps after settling.
    pub particle_steps: u64,
    /// `particle_steps / run_wall_s`, 1/s.
    pub particle_steps_per_s: f64,
    /// DEM steps after settling.
    pub steps: u64,
    /// DEM time step, s.
    pub dt: f64,
    /// Threads of the pool the run used.
    pub threads: usize,
    /// Share of stage time per stage, over the last `stage_steps` steps.
    pub stages: StageShares,
    /// Steps the stage shares cover: all `steps` of the run, or fewer for a
    /// run resumed from a checkpoint that did not keep its stage times
    /// (format ≤ 4), whose shares cover the steps since that resume. 0 in a
    /// result written before this field existed (its shares cover the
    /// steps of its last session).
    #[serde(default)]
    pub stage_steps: u64,
    /// Share of stage time in DEM, gas and coupling.
    #[serde(default)]
    pub shares: PhaseShares,
    /// Wall time spent accumulating the time-averaged fields, s (0 without
    /// `averaging`).
    #[serde(default)]
    pub averaging_wall_s: f64,
}

/// How the gas was coupled, and what its guards saw.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CouplingSummary {
    /// Gas cells [nx, ny].
    pub cells: [usize; 2],
    /// Gas step (coupling interval), s.
    pub dt_gas: f64,
    /// DEM steps per gas step.
    pub substeps: u32,
    /// Gas steps taken.
    pub gas_steps: u64,
    /// Drag law.
    pub drag: String,
    /// Gas velocity through the inlet (the jet's, or the uniform one), m/s.
    pub inlet_velocity: f64,
    /// Lowest raw cell porosity seen, −.
    pub min_porosity: f64,
    /// Cell-steps clamped up to the porosity minimum (0.25).
    pub clamped_cell_steps: u64,
    /// Largest continuity residual of any gas step, −.
    pub max_continuity_residual: f64,
}

/// How the initial bed settled.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SettleReport {
    /// Simulated settling time, s.
    pub time: f64,
    /// Settling steps.
    pub steps: u64,
    /// Settling step, s.
    pub dt: f64,
    /// Largest particle speed at the end of settling, m/s.
    pub max_speed: f64,
    /// Whether the rest criterion was met (else the time limit ended settling).
    pub at_rest: bool,
    /// Bed height after settling, m.
    pub bed_height: f64,
    /// Wall time of settling, s.
    pub wall_s: f64,
}

impl SettleReport {
    /// The report of a run that started from given particles (no settling).
    pub fn skipped(bed_height: f64) -> SettleReport {
        SettleReport {
            time: 0.0,
            steps: 0,
            dt: 0.0,
            max_speed: 0.0,
            at_rest: false,
            bed_height,
            wall_s: 0.0,
        }
    }
}

/// What `spout run` writes to `result.json` and the service returns.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunResult {
    /// The case's name.
    pub name: String,
    /// The case's seed.
    pub seed: u64,
    /// How the run ended.
    pub status: RunStatus,
    /// Number of particles.
    pub particles: usize,
    /// Simulated time after settling, s.
    pub simulated_time: f64,
    /// Wall-clock figures.
    pub timing: Timing,
    /// Bed height over time, m (twice the mean centre height above the bottom).
    pub bed_height: Series,
    /// Lacey mixing index M(t) and its fit; `null` unless the mixture is
    /// binary (see [`crate::mixing`]).
    pub mixing: Option<crate::mixing::MixingReport>,
    /// How the initial bed settled.
    pub settling: SettleReport,
    /// Superficial gas velocity, m/s (`null` without gas).
    #[serde(default)]
    pub superficial_velocity: Option<f64>,
    /// Wen–Yu minimum fluidization velocity per species name and for the
    /// `"mixture"`, m/s.
    #[serde(default)]
    pub u_mf: Option<std::collections::BTreeMap<String, f64>>,
    /// Bed pressure drop Δp(t), Pa, and its mean over the second half
    /// (`null` without gas; see [`crate::coupling::Coupling::pressure_drop`]).
    #[serde(default)]
    pub pressure_drop: Option<Series>,
    /// The gas coupling's settings and guard figures (`null` without gas).
    #[serde(default)]
    pub coupling: Option<CouplingSummary>,
    /// Time-averaged fields (`null` unless the case asks for `averaging`).
    #[serde(default)]
    pub averages: Option<crate::averaging::Averages>,
    /// How far the two halves of the averaging window differ.
    #[serde(default)]
    pub averages_convergence: Option<crate::averaging::Convergence>,
    /// The same time averages over the particles at the front and back
    /// faces only (slab runs with `averaging`; see
    /// [`crate::averaging::WallLayer`]): what PIV through a transparent face
    /// sees. Its window may start later than `averages` in a run resumed
    /// from an older checkpoint (`first`).
    #[serde(default)]
    pub wall_layer_averages: Option<crate::averaging::Averages>,
    /// How far the two halves of the wall layer's window differ.
    #[serde(default)]
    pub wall_layer_convergence: Option<crate::averaging::Convergence>,
}

/// The final particle state as CSV, one row per particle in id order:
/// `id,x,y,z,diameter,species` (m; species by name).
pub fn particles_csv(sim: &Simulation) -> String {
    let p = sim.particles();
    let names: Vec<&str> = sim
        .scene()
        .species
        .iter()
        .map(|s| s.name.as_str())
        .collect();
    let mut order: Vec<usize> = (0..p.len()).collect();
    order.sort_unstable_by_key(|&i| p.id[i]);
    let mut out = String::with_capacity(64 * p.len() + 64);
    out.push_str("id,x,y,z,diameter,species\n");
    for i in order {
        let x = p.position[i];
        let _ = writeln!(
            out,
            "{},{:.9e},{:.9e},{:.9e},{:.9e},{}",
            p.id[i],
            x.x,
            x.y,
            x.z,
            2.0 * p.radius[i],
            names[p.species[i] as usize]
        );
    }
    out
}
