//! The simulation: one [`Simulation::step`] runs the stages in order,
//! coupling (every `substeps` DEM steps: porosity → fluid forces → gas step,
//! see [`crate::coupling`]) → integration (kick–drift) → neighbours →
//! contacts (pairs, then walls and body forces including the fluid forces,
//! with the second half kick fused into that sweep).

use std::time::{Duration, Instant};

use nalgebra::Vector3;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::case::{ContactLaw, Dimension};
use crate::coupling::porosity::PorosityReport;
use crate::coupling::{Coupling, CouplingFailure, CouplingTimers};
use crate::dem::contact::{ContactModel, KickWindowSpringDashpot, LinearSpringDashpot};
use crate::dem::forces::{self, Assembly, NearWalls, WALL, Wall};
use crate::dem::integrate::{self, BadState, Domain};
use crate::dem::neighbours::NeighbourList;
use crate::dem::particles::Particles;
use crate::dem::placement;
use crate::dem::sweep;
use crate::error::SimError;
use crate::mixing::{self, LaceyIndex, MixingReport, Region};
use crate::result::{
    CouplingSummary, PhaseShares, RunResult, RunStatus, Series, SettleReport, StageSeconds,
    StageShares, StageTime, Timing,
};
use crate::scene::{ContactTable, Scene};

/// Settling uses a step of t_c/25 (or the run's step if larger): accuracy of
/// the transient does not matter there, only the state it comes to rest in.
/// (t_c/10 was tried: a deep bed of 24,500 spheres then never came to rest.)
pub(crate) const SETTLE_DT_FRACTION: f64 = 1.0 / 25.0;
/// Time constant of the background damping while settling, s: particles fall
/// at up to g·τ ≈ 0.2 m/s and any rolling dies out within a few τ.
const SETTLE_DAMPING_TIME: f64 = 0.02;
/// Largest `Scene::settle_speed` that still tells a settled bed from a
/// falling one, m/s: half the damped fall speed g·τ (g = 9.81 m/s²), so
/// that a bed still falling at full speed is never taken for one at rest.
pub const MAX_SETTLE_SPEED: f64 = 0.5 * 9.81 * SETTLE_DAMPING_TIME;
/// Steps between checks of the settling criterion.
const SETTLE_CHECK_EVERY: u64 = 200;
/// Steps between polls of the observer's cancel flag.
const CANCEL_POLL_EVERY: u64 = 64;
/// Rounding of one drift, as a fraction of the largest box size: a centre
/// |x| ≤ box size moved by d lands within ε·|x| of x + d per component, so
/// within √3·ε·|x| in all (2ε bounds it with room to spare).
const DRIFT_ROUNDING: f64 = 2.0 * f64::EPSILON;

/// What the observer sees at every sample.
#[derive(Debug, Clone, PartialEq)]
pub struct Sample {
    /// Simulated time since the end of settling, s.
    pub t: f64,
    /// Fraction of the run's DEM steps done (of `run.duration`), −.
    pub fraction: f64,
    /// DEM steps since the end of settling.
    pub step: u64,
    /// Bed height (twice the mean centre height above the bottom), m.
    pub bed_height: f64,
    /// Largest particle speed, m/s.
    pub max_speed: f64,
    /// Lacey mixing index M, − (`None` unless the mixture is binary and at
    /// least one sampling cell holds `mixing.min_particles` particles).
    pub mixing_index: Option<f64>,
    /// Bed pressure drop, Pa (`None` without gas or before its first step).
    pub pressure_drop: Option<f64>,
    /// Sampling cells counted for `mixing_index`.
    pub mixing_cells_used: usize,
    /// Wall time since the run began (settling included), s.
    pub wall_s: f64,
}

/// The observer's answer to a sample.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Control {
    Continue,
    Stop,
}

/// Receives samples at `run.sample_interval` and may cancel the run.
pub trait Observer {
    /// Called once before the run starts, after settling.
    fn settled(&mut self, _report: &SettleReport) {}
    /// Called at t = 0 and then every sample interval.
    fn sample(&mut self, sim: &Simulation, sample: &Sample) -> Control;
    /// Polled every few steps; `true` cancels the run (between samples too).
    fn cancelled(&mut self) -> bool {
        false
    }
}

/// An observer that only records.
#[derive(Debug, Default)]
pub struct NoObserver;

impl Observer for NoObserver {
    fn sample(&mut self, _sim: &Simulation, _sample: &Sample) -> Control {
        Control::Continue
    }
}

/// Where a session of [`Simulation::run`] started counting stage times.
struct SessionClock {
    dem: StageTimers,
    coupling: CouplingTimers,
    gas: crate::gas::GasTimers,
    steps: u64,
    /// The run's stage times before this session.
    before: StageTime,
}

/// Wall time spent in each stage.
#[derive(Debug, Clone, Copy, Default)]
pub struct StageTimers {
    /// Half kick and drift (the second half kick runs inside `contacts`), s.
    pub integration: Duration,
    /// Verlet list rebuilds, s.
    pub neighbours: Duration,
    /// Pair forces plus force assembly (walls, body forces, second half kick), s.
    pub contacts: Duration,
    /// The pair-force part of `contacts`, s.
    pub pair_forces: Duration,
}

/// Energy of the particle system, J.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Energy {
    /// Translational kinetic energy ½mv², J.
    pub translational: f64,
    /// Rotational kinetic energy ½Iω², J.
    pub rotational: f64,
    /// Gravitational potential energy −m g·x, J.
    pub gravitational: f64,
    /// Energy stored in the normal and tangential springs, J.
    pub elastic: f64,
}

impl Energy {
    /// Sum of all parts, J.
    pub fn total(&self) -> f64 {
        self.translational + self.rotational + self.gravitational + self.elastic
    }
}

/// A DEM (later CFD–DEM) simulation of one scene.
pub struct Simulation {
    scene: Scene,
    particles: Particles,
    neighbours: NeighbourList,
    walls: Vec<Wall>,
    /// The wall contacts that can occur before the next list rebuild.
    near_walls: NearWalls,
    domain: Domain,
    settled: bool,
    /// Settling so far, over every call of
    /// [`Simulation::settle_until_cancelled`] (a bed may settle in chunks).
    settling: Option<SettleReport>,
    /// Largest particle speed at the last rest check while settling (at
    /// the start of settling before the first check), m/s; `None` before
    /// settling began. Kept across chunks and checkpoints so that settling
    /// in chunks ends where settling in one go does.
    settle_check_speed: Option<f64>,
    steps: u64,
    timers: StageTimers,
    /// The gas and its coupling, built at the first run step (after settling).
    coupling: Option<Coupling>,
    /// The run loop's state while (and after) [`Simulation::run`] runs.
    progress: Option<RunProgress>,
    /// What the last step left for deciding whether the next can run in one
    /// sweep ([`crate::dem::sweep`]); `None` after the particles were
    /// edited or read back.
    drift_bound: Option<DriftBound>,
    /// What the swept step keeps between steps (its ring or wavefront).
    sweep_plan: sweep::SweepPlan,
    step_mode: StepMode,
    /// Steps that ran in one sweep (not stored in checkpoints).
    swept_steps: u64,
    /// The particles' external forces may be nonzero: the case has a gas,
    /// the particles came with such forces, or they were handed out by
    /// [`Simulation::particles_mut`] (see [`Assembly::external`]).
    external_forces: bool,
    /// Gas steps run beside the DEM steps that follow them (see
    /// [`Simulation::step_many`]); off only to measure what that saves.
    gas_beside_dem: bool,
    /// Gas steps that ran beside fewer DEM steps than they cover (their
    /// `step_many` call ended before the next exchange); not checkpointed.
    gas_steps_cut_short: u64,
}

/// What the force assembly needs of the scene: the settling contact table
/// and background damping while `settling`, the run's otherwise.
fn assembly<'a, M: ContactModel>(
    scene: &'a Scene,
    model: &'a M,
    walls: &'a [Wall],
    settling: bool,
    dt: f64,
    external: bool,
) -> Assembly<'a, M> {
    Assembly {
        model,
        table: if settling {
            &scene.settle_contact
        } else {
            &scene.contact
        },
        walls,
        gravity: scene.gravity,
        dt,
        damping: if settling {
            1.0 / SETTLE_DAMPING_TIME
        } else {
            0.0
        },
        external,
    }
}

/// A bound on where the next drift can take the particles: no particle is
/// farther than `moved` from its place at the last list build, and a step
/// of `dt` drifts none farther than `speed · dt`.
#[derive(Debug, Clone, Copy)]
struct DriftBound {
    /// m.
    moved: f64,
    /// m/s.
    speed: f64,
    /// s.
    dt: f64,
}

/// How a DEM step visits the particles. Both ways give the same bits; they
/// differ in speed only.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum StepMode {
    /// One sweep ([`crate::dem::sweep`]) whenever no rebuild can fall due,
    /// the staged step otherwise. It paid at every bed size measured, on 1
    /// and 2 threads (docs/performance.md).
    #[default]
    Swept,
    /// Always the staged step: drift, pairs, assembly, each over all
    /// particles.
    Staged,
}

impl Simulation {
    /// Places the particles of `scene` (seeded) and prepares the first step.
    /// Settling happens in [`Simulation::settle`] (or at the start of `run`).
    pub fn new(scene: Scene) -> Simulation {
        let mut rng = ChaCha8Rng::seed_from_u64(scene.seed);
        let particles = placement::place(
            &scene.species,
            scene.initial,
            scene.dimension,
            scene.width,
            scene.depth,
            &mut rng,
        );
        let mut sim = Simulation::assemble(scene, particles);
        sim.settled = false;
        sim.refresh_forces(true);
        sim
    }

    /// Starts from given particles (already at rest or moving), without settling.
    pub fn with_particles(scene: Scene, particles: Particles) -> Simulation {
        let mut sim = Simulation::assemble(scene, particles);
        sim.settled = true;
        sim.refresh_forces(false);
        sim
    }

    fn assemble(scene: Scene, particles: Particles) -> Simulation {
        let slab = scene.dimension == Dimension::Slab;
        let walls = forces::box_walls(
            scene.width,
            scene.height,
            scene.depth,
            slab,
            scene.closed_top,
        );
        let domain = Domain {
            width: scene.width,
            height: scene.height,
            depth: scene.depth,
            slab,
            closed_top: scene.closed_top,
        };
        let external_forces = scene.coupling.is_some()
            || particles
                .external_force
                .iter()
                .any(|f| *f != Vector3::zeros());
        Simulation {
            external_forces,
            gas_beside_dem: true,
            gas_steps_cut_short: 0,
            neighbours: NeighbourList::new(scene.skin.skin(0.0, scene.dt)),
            scene,
            particles,
            walls,
            near_walls: NearWalls::default(),
            domain,
            settled: false,
            settling: None,
            settle_check_speed: None,
            steps: 0,
            timers: StageTimers::default(),
            coupling: None,
            progress: None,
            drift_bound: None,
            sweep_plan: sweep::SweepPlan::default(),
            step_mode: StepMode::Swept,
            swept_steps: 0,
        }
    }

    /// Rebuilds the neighbour list with the skin that
    /// [`crate::dem::neighbours::SkinRule`] gives for the fastest particle
    /// now and the step `dt` (s).
    fn rebuild_neighbours(&mut self, dt: f64) {
        self.neighbours.skin = self.scene.skin.skin(self.max_speed(), dt);
        let extent = self.extent();
        self.neighbours
            .build(&mut self.particles, extent, self.scene.dimension);
    }

    fn extent(&self) -> [f64; 3] {
        [self.scene.width, self.scene.height, self.scene.depth]
    }

    /// Rebuilds the neighbour list and recomputes forces at the current state
    /// (after the particles were edited through [`Simulation::particles_mut`]).
    pub fn refresh_forces(&mut self, settling: bool) {
        match self.scene.case.contact.law {
            ContactLaw::LinearSpringDashpot => {
                self.refresh_forces_with(&LinearSpringDashpot {}, settling)
            }
            ContactLaw::KickWindowSpringDashpot => {
                self.refresh_forces_with(&KickWindowSpringDashpot {}, settling)
            }
        }
    }

    /// [`Simulation::refresh_forces`] with the contact law `model`.
    fn refresh_forces_with<M: ContactModel>(&mut self, model: &M, settling: bool) {
        self.drift_bound = None;
        self.particles.refresh_contact_view();
        let dt = self.dt_for(settling);
        self.rebuild_neighbours(dt);
        let table = if settling {
            &self.scene.settle_contact
        } else {
            &self.scene.contact
        };
        forces::pair_forces(model, table, &mut self.particles, &mut self.neighbours, dt);
        let assembly = assembly(
            &self.scene,
            model,
            &self.walls,
            settling,
            dt,
            self.external_forces,
        );
        forces::assemble(
            &assembly,
            &mut self.particles,
            &self.neighbours,
            &mut self.near_walls,
            false,
        );
    }

    fn dt_for(&self, settling: bool) -> f64 {
        if settling {
            self.scene
                .dt
                .max(SETTLE_DT_FRACTION * self.scene.contact_time)
        } else {
            self.scene.dt
        }
    }

    /// The scene being run.
    pub fn scene(&self) -> &Scene {
        &self.scene
    }

    /// Particle state (slots are reordered at neighbour rebuilds; use `id`).
    pub fn particles(&self) -> &Particles {
        &self.particles
    }

    /// Chooses how the DEM step visits the particles (default
    /// [`StepMode::Swept`]); every mode gives the same bits.
    pub fn set_step_mode(&mut self, mode: StepMode) {
        self.step_mode = mode;
    }

    /// Whether [`Simulation::step_many`] runs each gas step beside the DEM
    /// steps that follow it (default) or before them; both give the same
    /// bits (the switch is there to measure the difference).
    pub fn set_gas_beside_dem(&mut self, beside: bool) {
        self.gas_beside_dem = beside;
    }

    /// Gas steps since this simulation was built (or restored) that ran
    /// beside only some of the DEM steps they cover, because a
    /// [`Simulation::step_many`] call ended between two exchanges (in a
    /// run: a sample or the end off the exchange grid).
    pub fn gas_steps_cut_short(&self) -> u64 {
        self.gas_steps_cut_short
    }

    /// Steps so far that ran in one sweep ([`crate::dem::sweep`]) rather
    /// than staged (counted since this simulation was made or read back).
    pub fn swept_steps(&self) -> u64 {
        self.swept_steps
    }

    /// Threads the last swept step ran on (0 before the first swept step).
    pub fn sweep_threads(&self) -> usize {
        self.sweep_plan.threads()
    }

    /// Blocks of 1024 rows the one-thread sweep's ring of contact records
    /// holds (0 when the sweep writes the particles' contact view).
    pub fn sweep_ring_blocks(&self) -> usize {
        self.sweep_plan.ring_blocks()
    }

    /// Slots of accumulators the one-thread sweep lends the blocks in turn
    /// (0 when the blocks use their own).
    pub fn sweep_accumulator_slots(&self) -> usize {
        self.sweep_plan.accumulator_slots()
    }

    /// Mutable particle state: the coupling writes `external_force` here;
    /// tests use it to inject faults. Call [`Simulation::refresh_forces`]
    /// after moving particles by hand. (The next step is then staged: the
    /// bound a swept step needs no longer holds.)
    pub fn particles_mut(&mut self) -> &mut Particles {
        self.drift_bound = None;
        self.external_forces = true;
        &mut self.particles
    }

    /// The neighbour list and per-pair contact state.
    pub fn neighbours(&self) -> &NeighbourList {
        &self.neighbours
    }

    /// Simulated time since the end of settling, s.
    pub fn time(&self) -> f64 {
        self.steps as f64 * self.scene.dt
    }

    /// DEM steps since the end of settling.
    pub fn steps(&self) -> u64 {
        self.steps
    }

    /// Wall time spent per stage so far (run steps only).
    pub fn timers(&self) -> StageTimers {
        self.timers
    }

    /// Whether the initial bed has settled.
    pub fn is_settled(&self) -> bool {
        self.settled
    }

    /// The gas and its coupling (`None` without gas, or before the first run step).
    pub fn coupling(&self) -> Option<&Coupling> {
        self.coupling.as_ref()
    }

    /// Wall time per coupling stage so far (zero without gas).
    pub fn coupling_timers(&self) -> CouplingTimers {
        self.coupling
            .as_ref()
            .map(|c| c.timers())
            .unwrap_or_default()
    }

    /// Bed pressure drop, Pa (`None` without gas or before its first step).
    pub fn pressure_drop(&self) -> Option<f64> {
        self.coupling
            .as_ref()
            .filter(|c| c.exchanges() > 0)
            .map(|c| c.pressure_drop())
    }

    /// One DEM step of the run; every `substeps` steps it first exchanges
    /// with the gas and advances the gas by one gas step.
    pub fn step(&mut self) -> Result<(), SimError> {
        self.step_many(1)
    }

    /// `n` DEM steps (as `n` calls of [`Simulation::step`], to the bit).
    /// The gas step of each exchange runs beside the DEM steps that follow
    /// it up to the next exchange or the end of the `n` (`rayon::join`):
    /// the gas step reads only what the exchange left in the coupling and
    /// those DEM steps read nothing it writes, so on two threads the gas
    /// step no longer leaves a core idle. The gas is up to date when this
    /// returns. Should the gas step fail, its error is returned (at the
    /// exchange's time) after the DEM steps beside it.
    pub fn step_many(&mut self, n: u64) -> Result<(), SimError> {
        let mut left = n;
        while left > 0 {
            let exchanged = match self.scene.coupling.is_some() {
                true => self.prepare_exchange()?,
                false => None,
            };
            // DEM steps up to the next exchange (the gas's substeps).
            let span = match &self.coupling {
                Some(c) => {
                    let substeps = u64::from(c.substeps().max(1));
                    let span = (substeps - self.steps % substeps).min(left);
                    if exchanged.is_some() && span < substeps {
                        self.gas_steps_cut_short += 1;
                    }
                    span
                }
                None => left,
            };
            left -= span;
            let Some(porosity) = exchanged else {
                self.dem_steps(span)?;
                continue;
            };
            // The coupling is moved out for the join (the DEM steps do not
            // read it) and put back before any error is returned.
            let Some(mut coupling) = self.coupling.take() else {
                self.dem_steps(span)?;
                continue;
            };
            let t = self.time();
            let (dem, gas) = if self.gas_beside_dem {
                rayon::join(|| self.dem_steps(span), || coupling.advance_gas(porosity))
            } else {
                let gas = coupling.advance_gas(porosity);
                (self.dem_steps(span), gas)
            };
            self.coupling = Some(coupling);
            gas.map_err(|failure| Self::coupling_error(failure, t))?;
            dem?;
        }
        Ok(())
    }

    /// Steps between polls of the observer's cancel flag in a run: the
    /// first multiple of the gas's substeps from [`CANCEL_POLL_EVERY`] on
    /// (72 for 12 substeps), so that a span of the run loop ends at an
    /// exchange and each gas step runs beside all the DEM steps it covers.
    fn cancel_poll_every(&self) -> u64 {
        let substeps = self
            .scene
            .coupling
            .as_ref()
            .map_or(1, |c| u64::from(c.substeps.max(1)));
        CANCEL_POLL_EVERY.div_ceil(substeps) * substeps
    }

    /// `span` DEM steps without the gas.
    fn dem_steps(&mut self, span: u64) -> Result<(), SimError> {
        for _ in 0..span {
            if !(self.scene.frozen && self.settled) {
                self.advance(false)?;
            }
            self.steps += 1;
        }
        Ok(())
    }

    /// The particles' side of the coupling: builds the gas on first use;
    /// on every `substeps`-th DEM step computes the porosity and the fluid
    /// forces and returns what the gas step needs (`None` between
    /// exchanges).
    fn prepare_exchange(&mut self) -> Result<Option<PorosityReport>, SimError> {
        let t = self.time();
        if self.coupling.is_none()
            && let Some(settings) = &self.scene.coupling
        {
            let coupling = Coupling::new(settings, self.scene.dimension)
                .map_err(|source| SimError::Gas { source, t })?;
            self.coupling = Some(coupling);
        }
        let Some(coupling) = self.coupling.as_mut() else {
            return Ok(None);
        };
        if !self.steps.is_multiple_of(coupling.substeps() as u64) {
            return Ok(None);
        }
        coupling
            .prepare(&mut self.particles)
            .map(Some)
            .map_err(|failure| Self::coupling_error(failure, t))
    }

    /// The run's error for a coupling failure at time `t`, s.
    fn coupling_error(failure: CouplingFailure, t: f64) -> SimError {
        match failure {
            CouplingFailure::Gas(source) => SimError::Gas { source, t },
            CouplingFailure::GasStepTooLong { courant, dt_gas } => SimError::GasStepTooLong {
                courant,
                limit: crate::coupling::MAX_COURANT,
                dt_gas,
                t,
            },
            CouplingFailure::PorosityFloor {
                cell,
                x,
                y,
                porosity,
            } => SimError::PorosityFloor {
                cell,
                x,
                y,
                porosity,
                floor: crate::coupling::porosity::POROSITY_FLOOR,
                t,
            },
        }
    }

    /// The pipeline of one step; `settling` selects the settling contact
    /// table and step. The contact law is the case's (each law its own
    /// compiled pipeline: the choice costs one branch per step).
    fn advance(&mut self, settling: bool) -> Result<(), SimError> {
        match self.scene.case.contact.law {
            ContactLaw::LinearSpringDashpot => self.advance_with(&LinearSpringDashpot {}, settling),
            ContactLaw::KickWindowSpringDashpot => {
                self.advance_with(&KickWindowSpringDashpot {}, settling)
            }
        }
    }

    /// [`Simulation::advance`] with the contact law `model`.
    fn advance_with<M: ContactModel>(&mut self, model: &M, settling: bool) -> Result<(), SimError> {
        let dt = self.dt_for(settling);
        if let Some(moved) = self.swept_drift_bound(dt) {
            self.swept_steps += 1;
            return self.advance_in_one_sweep(model, settling, dt, moved);
        }

        // 1. Integration: half kick and drift; guards on the new state.
        let t0 = Instant::now();
        let (moved, bad) = integrate::kick_drift(
            &mut self.particles,
            &self.neighbours.position_at_build,
            &self.domain,
            dt,
            M::LOOKS_AHEAD,
        );
        if let Some(bad) = bad {
            return Err(self.bad_state_error(bad));
        }

        // 2. Neighbours: rebuild the Verlet list once the skin is used up.
        let t1 = Instant::now();
        let builds_before = self.neighbours.builds;
        if self.neighbours.needs_rebuild(moved) {
            self.rebuild_neighbours(dt);
        }

        // 3. Contacts: pair forces, then wall contacts, gravity and external forces.
        let t2 = Instant::now();
        let table: &ContactTable = if settling {
            &self.scene.settle_contact
        } else {
            &self.scene.contact
        };
        let pair = forces::pair_forces(model, table, &mut self.particles, &mut self.neighbours, dt);
        let t_pair = Instant::now();
        let assembly = assembly(
            &self.scene,
            model,
            &self.walls,
            settling,
            dt,
            self.external_forces,
        );
        // 4. Integration: the second half kick runs inside the assembly sweep
        //    (`kick = true`), so the particles are visited once.
        let report = forces::assemble(
            &assembly,
            &mut self.particles,
            &self.neighbours,
            &mut self.near_walls,
            true,
        );
        self.drift_bound = Some(DriftBound {
            moved: if self.neighbours.builds == builds_before {
                moved
            } else {
                0.0
            },
            speed: report.next_speed,
            dt,
        });
        if let Some(v) = pair.or(report.overlap) {
            return Err(self.overlap_error(v));
        }
        if let Some(slot) = report.non_finite {
            return Err(self.bad_state_error(BadState::NonFinite(slot, "force")));
        }
        let t3 = Instant::now();
        if !settling {
            self.timers.integration += t1 - t0;
            self.timers.neighbours += t2 - t1;
            self.timers.contacts += t3 - t2;
            self.timers.pair_forces += t_pair - t2;
        }
        Ok(())
    }

    /// If a step of `dt` is to run in one sweep, a bound on how far the
    /// particles will have moved since the list build after its drift, m:
    /// the step mode wants a sweep and the last step's bound (carried on
    /// through swept steps, measured anew by staged ones) shows that no
    /// particle can end the drift more than half a skin from where the
    /// list was built, so no rebuild falls due. The bound adds, per step,
    /// the rounding of a drift (at most ε·|x| per component,
    /// [`DRIFT_ROUNDING`] of the largest box size); the margin of 1e-9 of
    /// the skin is far above the rounding of the bound's own operations. A
    /// NaN anywhere in the bound fails the test, and the staged step's
    /// guards then stop the run.
    fn swept_drift_bound(&self, dt: f64) -> Option<f64> {
        let wanted = self.step_mode == StepMode::Swept;
        let b = self.drift_bound.filter(|b| wanted && b.dt == dt)?;
        let box_size = self
            .scene
            .width
            .max(self.scene.height)
            .max(self.scene.depth);
        let moved = b.moved + b.speed * dt + DRIFT_ROUNDING * box_size;
        (!self.neighbours.start.is_empty() && moved < 0.5 * self.neighbours.skin * (1.0 - 1e-9))
            .then_some(moved)
    }

    /// [`Simulation::advance`] when [`Simulation::swept_drift_bound`] allows: the same
    /// stages, block by block in one sweep ([`crate::dem::sweep`]).
    /// `moved` is [`Simulation::swept_drift_bound`]'s bound, m.
    fn advance_in_one_sweep<M: ContactModel>(
        &mut self,
        model: &M,
        settling: bool,
        dt: f64,
        moved: f64,
    ) -> Result<(), SimError> {
        let assembly = assembly(
            &self.scene,
            model,
            &self.walls,
            settling,
            dt,
            self.external_forces,
        );
        let r = sweep::step(
            &assembly,
            &mut self.particles,
            &mut self.neighbours,
            &mut self.near_walls,
            &mut self.sweep_plan,
            &self.domain,
        );
        self.drift_bound = Some(DriftBound {
            moved,
            speed: r.assembly.next_speed,
            dt,
        });
        if let Some(bad) = r.bad {
            return Err(self.bad_state_error(bad));
        }
        if let Some(v) = r.pair.or(r.assembly.overlap) {
            return Err(self.overlap_error(v));
        }
        if let Some(slot) = r.assembly.non_finite {
            return Err(self.bad_state_error(BadState::NonFinite(slot, "force")));
        }
        if !settling {
            self.timers.integration += r.drift_time;
            self.timers.contacts += r.pair_time + r.assembly_time;
            self.timers.pair_forces += r.pair_time;
        }
        Ok(())
    }

    fn gas_timers(&self) -> crate::gas::GasTimers {
        self.coupling
            .as_ref()
            .map(|c| c.gas().timers())
            .unwrap_or_default()
    }

    fn overlap_error(&self, (slot, other, ratio): (u32, u32, f64)) -> SimError {
        SimError::ExcessiveOverlap {
            particle: self.particles.id[slot as usize],
            other: if other == WALL {
                u32::MAX
            } else {
                self.particles.id[other as usize]
            },
            overlap_ratio: ratio,
            t: self.time(),
            step: self.steps,
        }
    }

    fn bad_state_error(&self, bad: BadState) -> SimError {
        let (t, step) = (self.time(), self.steps);
        match bad {
            BadState::NonFinite(slot, quantity) => SimError::NonFinite {
                particle: self.particles.id[slot as usize],
                quantity,
                t,
                step,
            },
            BadState::Outside(slot) => {
                let x = self.particles.position[slot as usize];
                SimError::OutsideDomain {
                    particle: self.particles.id[slot as usize],
                    x: x.x,
                    y: x.y,
                    z: x.z,
                    t,
                    step,
                }
            }
            BadState::EscapedTop(slot) => SimError::EscapedTop {
                particle: self.particles.id[slot as usize],
                y: self.particles.position[slot as usize].y,
                t,
                step,
            },
        }
    }

    /// Lets the initial bed fall and come to rest: with the settling contact
    /// table (restitution at most 0.3) and a background damping −m v/τ,
    /// −I ω/τ (τ = 0.02 s), until no particle moves faster than
    /// `scene.settle_speed` and the largest speed is no longer rising (so a
    /// bed let go from rest is not taken for a settled one; this holds for
    /// a `settle_speed` below the damped fall speed g·τ ≈ 0.2 m/s, and
    /// [`MAX_SETTLE_SPEED`] keeps a margin of 2 below it), or
    /// `scene.settle_max_time` has passed.
    pub fn settle(&mut self) -> Result<SettleReport, SimError> {
        self.settle_until_cancelled(&mut || false)
    }

    /// [`Simulation::settle`], polling `cancelled` every few steps; a raised
    /// flag ends settling early (the report then says `at_rest: false` and
    /// the bed is not marked settled). A later call goes on from there: the
    /// report and the `settle_max_time` budget count over all calls (and
    /// survive a checkpoint), so a long settling can be done in chunks.
    /// On a settled bed it settles no further and returns the report so far.
    pub fn settle_until_cancelled(
        &mut self,
        cancelled: &mut dyn FnMut() -> bool,
    ) -> Result<SettleReport, SimError> {
        if self.settled {
            return Ok(self
                .settling
                .clone()
                .unwrap_or_else(|| SettleReport::skipped(self.bed_height())));
        }
        let chunk = self.settle_chunk(cancelled)?;
        let total = match self.settling.take() {
            Some(before) => SettleReport {
                time: before.time + chunk.time,
                steps: before.steps + chunk.steps,
                wall_s: before.wall_s + chunk.wall_s,
                ..chunk
            },
            None => chunk,
        };
        self.settling = Some(total.clone());
        Ok(total)
    }

    /// One call's settling, within what is left of the budget.
    fn settle_chunk(
        &mut self,
        cancelled: &mut dyn FnMut() -> bool,
    ) -> Result<SettleReport, SimError> {
        let started = Instant::now();
        let dt = self.dt_for(true);
        let spent = self.settling.as_ref().map_or(0, |r| r.steps);
        let max_steps = ((self.scene.settle_max_time / dt).ceil() as u64).saturating_sub(spent);
        let mut steps = 0u64;
        let mut speed = self.max_speed();
        // A bed placed at rest is slow before it falls: it is at rest only
        // when the speed is below the limit and no longer rising since the
        // last check (or since settling began, at the first check).
        self.settle_check_speed.get_or_insert(speed);
        let mut interrupted = false;
        while steps < max_steps {
            if steps.is_multiple_of(CANCEL_POLL_EVERY) && cancelled() {
                interrupted = true;
                break;
            }
            self.advance(true)?;
            steps += 1;
            // Counted over all chunks, so that settling in chunks checks
            // at the same steps as settling in one go (and ends alike).
            if (spent + steps).is_multiple_of(SETTLE_CHECK_EVERY) {
                speed = self.max_speed();
                let rising = self.settle_check_speed.is_some_and(|last| speed > last);
                self.settle_check_speed = Some(speed);
                if speed < self.scene.settle_speed && !rising {
                    break;
                }
            }
        }
        speed = speed.min(self.max_speed());
        if interrupted {
            return Ok(SettleReport {
                time: steps as f64 * dt,
                steps,
                dt,
                max_speed: speed,
                at_rest: false,
                bed_height: self.bed_height(),
                wall_s: started.elapsed().as_secs_f64(),
            });
        }
        self.settled = true;
        // The arrays made while settling keep no spare room into the run.
        self.particles.shrink_to_fit();
        self.neighbours.shrink_to_fit();
        if self.scene.frozen {
            for v in self.particles.velocity.iter_mut() {
                *v = Vector3::zeros();
            }
            for w in self.particles.angular_velocity.iter_mut() {
                *w = Vector3::zeros();
            }
        }
        Ok(SettleReport {
            time: steps as f64 * dt,
            steps,
            dt,
            max_speed: speed,
            at_rest: speed < self.scene.settle_speed,
            bed_height: self.bed_height(),
            wall_s: started.elapsed().as_secs_f64(),
        })
    }

    /// Bed height: twice the mean height of the particle centres above the bottom, m.
    pub fn bed_height(&self) -> f64 {
        let n = self.particles.len().max(1) as f64;
        2.0 * self.particles.position.iter().map(|x| x.y).sum::<f64>() / n
    }

    /// Largest particle speed, m/s.
    pub fn max_speed(&self) -> f64 {
        self.particles
            .velocity
            .iter()
            .map(|v| v.norm_squared())
            .fold(0.0, f64::max)
            .sqrt()
    }

    /// Sum of the forces the walls exert on the particles in the last step, N.
    pub fn total_wall_force(&self) -> Vector3<f64> {
        self.particles
            .wall_force
            .iter()
            .fold(Vector3::zeros(), |a, f| a + f)
    }

    /// Energy of the particles (kinetic, potential, springs), J.
    pub fn energy(&self) -> Energy {
        let p = &self.particles;
        let mut e = Energy {
            translational: 0.0,
            rotational: 0.0,
            gravitational: 0.0,
            elastic: 0.0,
        };
        for i in 0..p.len() {
            e.translational += 0.5 * p.mass[i] * p.velocity[i].norm_squared();
            e.rotational += 0.5 * p.angular_velocity[i].norm_squared() / p.inv_inertia[i];
            e.gravitational -= p.mass[i] * self.scene.gravity.dot(&p.position[i]);
            let table = &self.scene.contact;
            let nl = &self.neighbours;
            for k in nl.start[i] as usize..nl.start[i + 1] as usize {
                let j = nl.neighbour[k] as usize;
                let overlap = p.radius[i] + p.radius[j] - (p.position[j] - p.position[i]).norm();
                if overlap > 0.0 {
                    let pp = table.pair(p.species[i], p.species[j]);
                    e.elastic +=
                        0.5 * pp.kn * overlap * overlap + 0.5 * pp.kt * nl.spring[k].norm_squared();
                }
            }
            let pw = &table.walls[p.species[i] as usize];
            for (w, wall) in self.walls.iter().enumerate() {
                let overlap = p.radius[i] - wall.distance(&p.position[i]);
                if overlap > 0.0 {
                    e.elastic += 0.5 * pw.kn * overlap * overlap
                        + 0.5 * pw.kt * p.wall_spring[i][w].norm_squared();
                }
            }
        }
        e
    }

    /// The Lacey index of the current state ([`mixing::lacey_index`] over
    /// the bed region of [`Region::of_bed`]: x over the bed width, y from the
    /// bottom to the highest particle centre plus its radius), with the
    /// case's `mixing` grid, threshold and fraction. `None` unless the
    /// mixture is binary.
    pub fn lacey_index(&self) -> Option<LaceyIndex> {
        let jetsam = self.scene.jetsam?;
        let p = &self.particles;
        let ys: Vec<f64> = p.position.iter().map(|x| x.y).collect();
        let region = Region::of_bed(self.scene.width, &ys, &p.radius)?;
        let positions: Vec<[f64; 2]> = p.position.iter().map(|x| [x.x, x.y]).collect();
        let is_jetsam: Vec<bool> = p.species.iter().map(|&s| s == jetsam).collect();
        let diameters: Vec<f64> = p.radius.iter().map(|r| 2.0 * r).collect();
        let m = &self.scene.mixing;
        mixing::lacey_index(
            &positions,
            &is_jetsam,
            &diameters,
            region,
            m.cells,
            m.min_particles,
            m.fraction,
        )
        .ok()
    }

    /// DEM steps a run takes: `run.duration` in whole steps, the nearest.
    fn run_steps(&self) -> u64 {
        (self.scene.duration / self.scene.dt).round() as u64
    }

    fn sample_now(&self, wall: &Instant, pr: &RunProgress) -> Sample {
        let t = self.time();
        let lacey = self.lacey_index();
        // Counted in DEM steps, so that the last sample is 1 exactly (its
        // time can fall up to half a step short of `run.duration`).
        let done = self.steps.saturating_sub(pr.steps_before) as f64;
        Sample {
            t,
            fraction: (done / self.run_steps().max(1) as f64).min(1.0),
            step: self.steps,
            bed_height: self.bed_height(),
            max_speed: self.max_speed(),
            mixing_index: lacey.as_ref().and_then(|l| l.value),
            pressure_drop: self.pressure_drop(),
            mixing_cells_used: lacey.as_ref().map_or(0, |l| l.cells_used),
            wall_s: pr.wall_before_s + wall.elapsed().as_secs_f64(),
        }
    }

    /// Settles the bed (if not yet done), then runs `run.duration`, sampling
    /// every `run.sample_interval`. Returns the result record; a runtime guard
    /// stops the run with its typed error.
    ///
    /// The run's own state (series, averages, sample clock) lives in the
    /// simulation while it runs and stays there afterwards
    /// ([`Simulation::progress`]), so an observer can take a
    /// [`Simulation::state`] at any sample and a cancelled run can be
    /// checkpointed; after a runtime guard's error it holds the series up to
    /// the last sample. Called again on a simulation that holds a run's
    /// progress (a restored checkpoint, or a cancelled run), `run` continues
    /// that run up to `run.duration` instead of starting a new one.
    pub fn run(&mut self, observer: &mut dyn Observer) -> Result<RunResult, SimError> {
        let wall = Instant::now();
        let (mut pr, cancelled_while_settling, resumed) = match self.progress.take() {
            Some(mut pr) => {
                pr.wall_before_s = pr.wall_s;
                pr.run_wall_before_s = pr.run_wall_s;
                // A run checkpointed before the wall layer was averaged
                // (checkpoint format ≤ 3) averages it from here on.
                if pr.wall_layer.is_none() {
                    pr.wall_layer = self.wall_layer_accumulator()?;
                }
                (pr, false, true)
            }
            None => {
                // Settling done by earlier calls (chunks, or `settle`) counts
                // in the run's wall time like settling done here.
                let settled_before_s = self.settling.as_ref().map_or(0.0, |r| r.wall_s);
                let settle = if self.settled {
                    self.settling
                        .clone()
                        .unwrap_or_else(|| SettleReport::skipped(self.bed_height()))
                } else {
                    self.settle_until_cancelled(&mut || observer.cancelled())?
                };
                let cancelled_while_settling = !self.settled;
                if !cancelled_while_settling {
                    observer.settled(&settle);
                }
                let averages = match self.scene.averaging {
                    Some(spec) => Some(
                        crate::averaging::FieldAverages::for_scene(spec, &self.scene)
                            .map_err(|e| SimError::Averaging(e.to_string()))?,
                    ),
                    None => None,
                };
                let wall_layer = self.wall_layer_accumulator()?;
                let pr = RunProgress {
                    settle,
                    steps_before: self.steps,
                    next_sample: 1,
                    bed_height: Vec::new(),
                    mixing: Vec::new(),
                    pressure: Vec::new(),
                    averages,
                    averaging_wall_s: 0.0,
                    cells_used: 0,
                    wall_before_s: settled_before_s,
                    wall_s: 0.0,
                    run_wall_before_s: 0.0,
                    run_wall_s: 0.0,
                    wall_layer,
                    stage_time: Some(StageTime::default()),
                };
                (pr, cancelled_while_settling, false)
            }
        };
        let run_started = Instant::now();
        let clock = self.session_clock(pr.stage_time);
        let dt = self.scene.dt;
        let total_steps = self.run_steps();
        // Sample k is taken at the first step within dt/2 of k·interval, so
        // sample times never drift from the nominal grid.
        let interval = self.scene.sample_interval;
        let stop_at_equilibrium = self.scene.stop_at_equilibrium;
        let mut status = RunStatus::Completed;

        if cancelled_while_settling {
            status = RunStatus::Cancelled;
        } else if !resumed {
            let first = self.sample_now(&wall, &pr);
            pr.record(&first, self, None, stop_at_equilibrium);
            if self.offer(observer, &mut pr, &first, &wall, &run_started, &clock) == Control::Stop {
                status = RunStatus::Stopped;
            }
        }
        let mut done = self.steps - pr.steps_before;
        let poll_every = self.cancel_poll_every();
        while status == RunStatus::Completed && done < total_steps {
            // The steps up to the next sample, cancel poll or the end, in
            // one call (so the gas steps run beside the DEM steps; the
            // polls fall on exchanges, so only a sample or the end between
            // two exchanges cuts one short).
            let sample_due =
                |steps: u64| steps as f64 * dt >= pr.next_sample as f64 * interval - 0.5 * dt;
            let poll = poll_every - self.steps % poll_every;
            let mut span = 1;
            while span < poll.min(total_steps - done) && !sample_due(self.steps + span) {
                span += 1;
            }
            if let Err(e) = self.step_many(span) {
                // The series up to the last sample stay readable through
                // `progress()`: a failed run's caller can keep them.
                self.progress = Some(pr);
                return Err(e);
            }
            done += span;
            let t = self.time();
            if t >= pr.next_sample as f64 * interval - 0.5 * dt || done == total_steps {
                while pr.next_sample as f64 * interval - 0.5 * dt <= t {
                    pr.next_sample += 1;
                }
                let s = self.sample_now(&wall, &pr);
                let t0 = Instant::now();
                let at_equilibrium = pr.record(&s, self, Some(t0), stop_at_equilibrium);
                if self.offer(observer, &mut pr, &s, &wall, &run_started, &clock) == Control::Stop {
                    status = RunStatus::Stopped;
                } else if at_equilibrium {
                    status = RunStatus::Equilibrium;
                }
            }
            if self.steps.is_multiple_of(poll_every) && observer.cancelled() {
                status = RunStatus::Cancelled;
            }
        }
        pr.wall_s = pr.wall_before_s + wall.elapsed().as_secs_f64();
        pr.run_wall_s = pr.run_wall_before_s + run_started.elapsed().as_secs_f64();

        let mixing = self.scene.jetsam.map(|_| MixingReport {
            fit: mixing::fit_mixing_curve(&pr.mixing),
            series: pr.mixing.clone(),
            cells_used: pr.cells_used,
            cells_total: self.scene.mixing.cells[0] * self.scene.mixing.cells[1],
        });
        let run_wall = pr.run_wall_s;
        let particle_steps = (self.steps - pr.steps_before) * self.particles.len() as u64;
        // Stage shares over every step the stage times cover (all sessions).
        let stage_time = self.stage_time(&clock);
        pr.stage_time = Some(stage_time);
        let sec = stage_time.seconds;
        let dem = sec.integration + sec.neighbours + sec.contacts;
        let coupling_total = sec.porosity + sec.fluid_forces;
        let staged = (dem + sec.gas + coupling_total).max(f64::MIN_POSITIVE);
        // The gas solver's own stages add up to its step (the rest: guards).
        let simulated = self.time();
        let scene = &self.scene;
        let u_mf = scene.coupling.as_ref().map(|_| {
            let mut map: std::collections::BTreeMap<String, f64> = scene
                .species
                .iter()
                .zip(&scene.u_mf)
                .map(|(s, u)| (s.name.clone(), *u))
                .collect();
            map.insert("mixture".into(), scene.mixture_umf);
            map
        });
        let coupling = match (&self.coupling, &scene.coupling) {
            (Some(c), Some(settings)) => Some(CouplingSummary {
                cells: [settings.gas.nx, settings.gas.ny],
                dt_gas: settings.gas.dt,
                substeps: c.substeps(),
                gas_steps: c.exchanges(),
                drag: settings.drag.clone(),
                inlet_velocity: match settings.gas.inlet {
                    crate::gas::Inlet::Jet { velocity, .. }
                    | crate::gas::Inlet::Uniform { velocity } => velocity,
                    _ => 0.0,
                },
                min_porosity: c.min_raw_porosity(),
                clamped_cell_steps: c.clamped_cell_steps(),
                max_continuity_residual: c.max_continuity_residual(),
            }),
            _ => None,
        };
        let averages = pr.averages.as_ref().map(|a| a.finish());
        let wall_layer_averages = pr.wall_layer.as_ref().map(|(_, a)| a.finish());
        let pressure_drop = self
            .coupling
            .as_ref()
            .map(|_| Series::with_second_half_mean(pr.pressure.clone(), simulated, dt));
        let result = RunResult {
            name: self.scene.case.name.clone(),
            seed: self.scene.seed,
            status,
            particles: self.particles.len(),
            simulated_time: simulated,
            timing: Timing {
                wall_s: pr.wall_s,
                run_wall_s: run_wall,
                settle_wall_s: pr.settle.wall_s,
                particle_steps,
                particle_steps_per_s: particle_steps as f64 / run_wall.max(f64::MIN_POSITIVE),
                steps: self.steps - pr.steps_before,
                dt,
                threads: rayon::current_num_threads(),
                stages: StageShares {
                    integration: sec.integration / staged,
                    neighbours: sec.neighbours / staged,
                    contacts: sec.contacts / staged,
                    porosity: sec.porosity / staged,
                    fluid_forces: sec.fluid_forces / staged,
                    gas_momentum: sec.gas_momentum / staged,
                    gas_pressure: sec.gas_pressure / staged,
                    gas_turbulence: sec.gas_turbulence / staged,
                },
                stage_steps: stage_time.steps,
                averaging_wall_s: pr.averaging_wall_s,
                shares: PhaseShares {
                    dem: dem / staged,
                    gas: sec.gas / staged,
                    coupling: coupling_total / staged,
                },
            },
            bed_height: Series::with_second_half_mean(pr.bed_height.clone(), simulated, dt),
            mixing,
            settling: pr.settle.clone(),
            superficial_velocity: self.scene.superficial_velocity,
            u_mf,
            pressure_drop,
            coupling,
            averages_convergence: averages.as_ref().and_then(|a| a.convergence()),
            averages,
            wall_layer_convergence: wall_layer_averages.as_ref().and_then(|a| a.convergence()),
            wall_layer_averages,
        };
        // Cancelled while settling: no run has begun, the next `run` settles
        // on from the current state.
        self.progress = (!cancelled_while_settling).then_some(pr);
        Ok(result)
    }

    /// The stage timers now, to count this session's stage times from:
    /// on top of `before` (the run's earlier sessions; none for a new run
    /// or one resumed from a checkpoint that did not keep them).
    fn session_clock(&self, before: Option<StageTime>) -> SessionClock {
        SessionClock {
            dem: self.timers,
            coupling: self.coupling_timers(),
            gas: self.gas_timers(),
            steps: self.steps,
            before: before.unwrap_or_default(),
        }
    }

    /// The run's stage times so far: `clock.before` plus this session's.
    fn stage_time(&self, clock: &SessionClock) -> StageTime {
        let (ct, gt) = (self.coupling_timers(), self.gas_timers());
        let secs = |now: Duration, then: Duration| (now - then).as_secs_f64();
        let session = StageSeconds {
            integration: secs(self.timers.integration, clock.dem.integration),
            neighbours: secs(self.timers.neighbours, clock.dem.neighbours),
            contacts: secs(self.timers.contacts, clock.dem.contacts),
            porosity: secs(ct.porosity, clock.coupling.porosity),
            fluid_forces: secs(ct.forces, clock.coupling.forces),
            gas: secs(ct.gas, clock.coupling.gas),
            gas_momentum: secs(gt.momentum, clock.gas.momentum),
            gas_pressure: secs(gt.pressure, clock.gas.pressure),
            gas_turbulence: secs(gt.turbulence, clock.gas.turbulence),
        };
        StageTime {
            seconds: clock.before.seconds + session,
            steps: clock.before.steps + (self.steps - clock.steps),
        }
    }

    /// The wall-layer accumulator of a run with `averaging` in slab mode.
    fn wall_layer_accumulator(
        &self,
    ) -> Result<Option<(crate::averaging::WallLayer, crate::averaging::FieldAverages)>, SimError>
    {
        match self.scene.averaging {
            Some(spec) => crate::averaging::FieldAverages::for_wall_layer(spec, &self.scene)
                .map_err(|e| SimError::Averaging(e.to_string())),
            None => Ok(None),
        }
    }

    /// Hands a sample to the observer with the run's progress in place (so
    /// that [`Simulation::state`] is complete), then takes the progress back.
    fn offer(
        &mut self,
        observer: &mut dyn Observer,
        pr: &mut RunProgress,
        sample: &Sample,
        wall: &Instant,
        run_started: &Instant,
        clock: &SessionClock,
    ) -> Control {
        pr.wall_s = pr.wall_before_s + wall.elapsed().as_secs_f64();
        pr.run_wall_s = pr.run_wall_before_s + run_started.elapsed().as_secs_f64();
        pr.stage_time = Some(self.stage_time(clock));
        self.progress = Some(std::mem::replace(pr, RunProgress::placeholder()));
        let control = observer.sample(self, sample);
        if let Some(back) = self.progress.take() {
            *pr = back;
        }
        control
    }

    /// The state of the run in progress (`None` before [`Simulation::run`]).
    pub fn progress(&self) -> Option<&RunProgress> {
        self.progress.as_ref()
    }

    /// The complete evolving state as plain data (see [`crate::checkpoint`]).
    /// Between steps — at a sample, or after [`Simulation::run`] returned —
    /// [`Simulation::from_state`] of it continues bit for bit.
    pub fn state(&self) -> SimulationState {
        // The contact records as of now, not as an earlier step left them
        // (the swept step writes its own ring): no step reads them before
        // its drift rewrites them, but the state is then one whatever the
        // step mode.
        let mut particles = self.particles.clone();
        particles.refresh_contact_view();
        // Likewise the blocks' accumulators (scratch of the pair loop,
        // refilled before they are read; the swept step lends the blocks
        // accumulators of its own).
        let mut neighbours = self.neighbours.clone();
        for block in neighbours.blocks.iter_mut() {
            block.acc.fill(crate::dem::neighbours::Accumulator::ZERO);
        }
        SimulationState {
            particles,
            neighbours,
            settled: self.settled,
            settling: self.settling.clone(),
            settle_check_speed: self.settle_check_speed,
            steps: self.steps,
            coupling: self.coupling.as_ref().map(|c| c.state()),
            progress: self.progress.clone(),
        }
    }

    /// A simulation of `scene` in the given state (from
    /// [`Simulation::state`] of a simulation of the same scene). Nothing is
    /// recomputed: the forces, contact springs and neighbour list are those
    /// of the state, so the next step is the step the original would take.
    pub fn from_state(scene: Scene, state: SimulationState) -> Result<Simulation, SimError> {
        let n = state.particles.len();
        let expected: usize = scene.species.iter().map(|s| s.count).sum();
        if n != expected {
            return Err(SimError::Checkpoint(format!(
                "the state holds {n} particles, the case {expected}"
            )));
        }
        let (mut particles, mut neighbours) = (state.particles, state.neighbours);
        particles.shrink_to_fit();
        neighbours.shrink_to_fit();
        let mut sim = Simulation::assemble(scene, particles);
        sim.neighbours = neighbours;
        sim.settled = state.settled;
        sim.settling = state.settling;
        sim.settle_check_speed = state.settle_check_speed;
        sim.steps = state.steps;
        // A state saved while settling has no run in progress (whatever an
        // older build recorded): the next `run` settles on from it.
        sim.progress = if state.settled { state.progress } else { None };
        if let Some(cs) = state.coupling {
            let Some(settings) = &sim.scene.coupling else {
                return Err(SimError::Checkpoint(
                    "the state has gas but the case has no gas".into(),
                ));
            };
            let mut coupling = Coupling::new(settings, sim.scene.dimension)
                .map_err(|source| SimError::Gas { source, t: 0.0 })?;
            coupling
                .restore(cs)
                .map_err(|e| SimError::Checkpoint(e.to_string()))?;
            sim.coupling = Some(coupling);
        }
        Ok(sim)
    }
}

/// The run loop's own state: what [`Simulation::run`] accumulates between
/// samples, kept in the simulation so that a checkpoint holds it.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct RunProgress {
    /// How the bed settled before the run.
    pub settle: SettleReport,
    /// The simulation's step counter when the run began.
    pub steps_before: u64,
    /// Index of the next sample on the nominal grid k·interval.
    pub next_sample: u64,
    /// Bed height series `[t, h]`, s and m.
    pub bed_height: Vec<[f64; 2]>,
    /// Lacey index series `[t, M]`, s and −.
    pub mixing: Vec<[f64; 2]>,
    /// Bed pressure drop series `[t, Δp]`, s and Pa.
    pub pressure: Vec<[f64; 2]>,
    /// The time-average accumulator (`None` without `averaging`).
    pub averages: Option<crate::averaging::FieldAverages>,
    /// Wall time spent accumulating averages, s.
    pub averaging_wall_s: f64,
    /// Sampling cells counted by the last Lacey index.
    pub cells_used: usize,
    /// Wall time of the sessions before this one (settling included), s.
    pub wall_before_s: f64,
    /// Wall time of the run so far, all sessions, s.
    pub wall_s: f64,
    /// Wall time of the run steps of earlier sessions, s.
    pub run_wall_before_s: f64,
    /// Wall time of the run steps so far, all sessions, s.
    pub run_wall_s: f64,
    /// The same averages over the particles at the front and back faces
    /// (slab runs with `averaging` only). Last in the record, so that a
    /// checkpoint of format ≤ 3 reads with it `None` (see
    /// [`crate::checkpoint`]).
    pub wall_layer: Option<(crate::averaging::WallLayer, crate::averaging::FieldAverages)>,
    /// Wall time per stage over the run's steps so far, all sessions (as of
    /// the last sample). `None` in a checkpoint of format ≤ 4, which did not
    /// keep it: the resumed run counts its stage times from the resume on.
    /// Last in the record, like `wall_layer`, for the same reason.
    pub stage_time: Option<StageTime>,
}

impl RunProgress {
    fn placeholder() -> RunProgress {
        RunProgress {
            settle: SettleReport::skipped(0.0),
            steps_before: 0,
            next_sample: 0,
            bed_height: Vec::new(),
            mixing: Vec::new(),
            pressure: Vec::new(),
            averages: None,
            averaging_wall_s: 0.0,
            cells_used: 0,
            wall_before_s: 0.0,
            wall_s: 0.0,
            run_wall_before_s: 0.0,
            run_wall_s: 0.0,
            wall_layer: None,
            stage_time: None,
        }
    }

    /// Records a sample in the series and the averages; `true` once the run
    /// may stop at equilibrium. `timed`: the instant the sample started, to
    /// charge the accumulation to `averaging_wall_s` (not for the first).
    fn record(
        &mut self,
        s: &Sample,
        sim: &Simulation,
        timed: Option<Instant>,
        stop_at_equilibrium: bool,
    ) -> bool {
        if let Some(acc) = self.averages.as_mut() {
            acc.add_sample(s.t, &sim.particles, sim.coupling.as_ref().map(|c| c.gas()));
            if let Some((layer, acc)) = self.wall_layer.as_mut() {
                acc.add_sample_in(s.t, &sim.particles, None, Some(layer));
            }
            if let Some(t0) = timed {
                self.averaging_wall_s += t0.elapsed().as_secs_f64();
            }
        }
        self.bed_height.push([s.t, s.bed_height]);
        if let Some(dp) = s.pressure_drop {
            self.pressure.push([s.t, dp]);
        }
        if let Some(m) = s.mixing_index {
            self.mixing.push([s.t, m]);
            self.cells_used = s.mixing_cells_used;
            return stop_at_equilibrium
                && mixing::equilibrium_check_due(self.mixing.len())
                && mixing::equilibrium_reached(&self.mixing);
        }
        false
    }
}

/// The complete evolving state of a [`Simulation`] as plain data (SI units
/// as in the parts): particles, neighbour list with the contact springs,
/// the gas and coupling, the run's progress and the step counter. The
/// random generator is used only to place the particles, so it has no
/// state after [`Simulation::new`].
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct SimulationState {
    pub particles: Particles,
    pub neighbours: NeighbourList,
    pub settled: bool,
    /// Settling so far (over all chunks), if any.
    pub settling: Option<SettleReport>,
    /// Largest particle speed at the last rest check while settling, m/s.
    pub settle_check_speed: Option<f64>,
    pub steps: u64,
    pub coupling: Option<crate::coupling::state::CouplingState>,
    pub progress: Option<RunProgress>,
}
