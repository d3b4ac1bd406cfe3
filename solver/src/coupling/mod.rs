//! CFD–DEM coupling: what the particles and the gas tell each other once per
//! gas step (issue 3).
//!
//! [`Coupling::exchange`] is the pipeline, in order:
//!
//! 1. [`porosity`] — cell porosity from the particles (divided volume,
//!    optionally smoothed by a Gaussian of `numerics.porosity_smoothing`), clamped
//!    to [`porosity::MIN_POROSITY`], guarded by [`porosity::POROSITY_FLOOR`];
//! 2. `fluid_forces` — per particle: gas velocity, porosity and pressure
//!    gradient interpolated to its centre; drag ([`drag`]), the
//!    pressure-gradient force −V_p∇p and the lift forces ([`lift`]) written
//!    to `Particles::external_force`, and their reaction spread back onto the
//!    gas faces with the same weights (momentum is exchanged exactly);
//! 3. the gas step ([`crate::gas::GasSolver::step`]) with that porosity and
//!    the reaction applied semi-implicitly (β on the gas velocity implicit).
//!
//! The particles then take `substeps` DEM steps holding those forces. The
//! drag is integrated over the coupling interval Δt_g: with τ_p = m/K the
//! particle's relaxation time, the force held is K_eff (**u** − **v**_p) with
//! K_eff = (m/Δt_g)(1 − e^(−Δt_g/τ_p)), the interval mean of an exponential
//! relaxation. K_eff → K when Δt_g ≪ τ_p and never overshoots when
//! Δt_g ≳ τ_p, so the explicit hold cannot go unstable; the gas receives the
//! same K_eff, so the exchange stays conservative.

pub mod drag;
pub mod fluidization;
pub mod lift;
pub mod porosity;
pub mod state;

use std::time::{Duration, Instant};

use nalgebra::Vector3;
use rayon::prelude::*;

use crate::case::Dimension;
use crate::dem::particles::Particles;
use crate::gas::{GasConfig, GasError, GasSolver, Grid, StepStats, Top};
use drag::{DragInput, DragLaw};
use porosity::{CellStencil, PorosityReport, bracket, cell_stencil};

/// Resolved coupling settings of a scene.
#[derive(Debug, Clone, PartialEq)]
pub struct CouplingSettings {
    /// The gas solver's configuration; `dt` is the coupling interval Δt_g, s.
    pub gas: GasConfig,
    /// DEM steps per gas step.
    pub substeps: u32,
    /// Drag law name (one of [`drag::NAMES`]).
    pub drag: String,
    /// Saffman–Mei lift on.
    pub saffman: bool,
    /// Magnus lift on.
    pub magnus: bool,
    /// Magnus lift law name (one of [`lift::MAGNUS_NAMES`]).
    pub magnus_law: String,
    /// The gas feels the particles (two-way coupling); `false` is one-way.
    pub two_way: bool,
    /// The inlet velocity rises linearly from 0 to its value over this
    /// time, s (0: full flow from the first step).
    pub inlet_ramp: f64,
    /// Gaussian smoothing length of the solids fraction, m (0: off; see
    /// [`porosity::Smoothing`]).
    pub porosity_smoothing: f64,
}

/// Wall time of the coupling stages.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct CouplingTimers {
    /// Porosity from the particles.
    pub porosity: Duration,
    /// Fluid forces on the particles and their reaction on the gas.
    pub forces: Duration,
    /// The gas step (momentum, pressure, turbulence).
    pub gas: Duration,
}

/// Largest gas Courant number `max(|u|Δt/Δx + |v|Δt/Δy)` a coupled step may
/// reach, −. The gas solver is implicit and stays stable well beyond it,
/// but its mass fluxes are lagged one step and the particles hold their
/// fluid forces over the step: past a few cells per step the gas and the
/// exchange lag the flow (in a trial, Δp of a small spouted bed rose by 50%
/// at Courant 7). Validation applies it to the inlet velocity; at run time
/// it applies to the fastest gas anywhere.
pub const MAX_COURANT: f64 = 5.0;

/// Why a coupling step stopped.
#[derive(Debug, Clone, PartialEq)]
pub enum CouplingFailure {
    /// The gas solver failed.
    Gas(GasError),
    /// The gas step is too long for the flow: Courant number (−) above
    /// [`MAX_COURANT`] with the gas step `dt_gas`, s.
    GasStepTooLong { courant: f64, dt_gas: f64 },
    /// A cell's raw porosity (−) fell to the floor; `cell` its row-major
    /// index, `x`, `y` its centre, m.
    PorosityFloor {
        cell: usize,
        x: f64,
        y: f64,
        porosity: f64,
    },
}

/// What one exchange did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ExchangeReport {
    pub porosity: PorosityReport,
    pub gas: StepStats,
}

/// The gas and the coupling state.
pub struct Coupling {
    gas: GasSolver,
    grid: Grid,
    drag: Box<dyn DragLaw>,
    saffman: bool,
    /// The Magnus lift law, `None` when the Magnus lift is off.
    magnus: Option<Box<dyn lift::MagnusLaw>>,
    two_way: bool,
    inlet_ramp: f64,
    dimension: Dimension,
    substeps: u32,
    dt_gas: f64,
    outlet_pressure: f64,
    gas_density: f64,
    gas_viscosity: f64,
    gravity_y: f64,
    solid: Vec<f64>,
    smoothing: Option<porosity::Smoothing>,
    porosity: Vec<f64>,
    grad_u: Vec<f64>,
    grad_v: Vec<f64>,
    solid_u: Vec<f64>,
    solid_v: Vec<f64>,
    vorticity: Vec<f64>,
    src_u: Vec<f64>,
    src_v: Vec<f64>,
    beta_u: Vec<f64>,
    beta_v: Vec<f64>,
    /// Per particle, the reaction the gas takes from it per unit stencil
    /// weight: β before the face's ε_f, kg/(m³·s), and the explicit source
    /// (S_x, S_y), N/m³ (scratch of [`Coupling::fluid_forces`]).
    reaction: Vec<[f64; 3]>,
    /// Per particle, its cell, u-face and v-face stencils, built once per
    /// exchange (scratch of [`Coupling::prepare`]).
    stencils: Vec<ParticleStencils>,
    timers: CouplingTimers,
    clamped_cell_steps: u64,
    min_raw_porosity: f64,
    max_continuity_residual: f64,
    exchanges: u64,
    last: Option<ExchangeReport>,
}

/// A particle's stencils at one exchange: the cells it overlaps with its
/// volume shares ([`cell_stencil`]), and its u and v faces with their
/// interpolation weights ([`u_stencil`], [`v_stencil`]).
#[derive(Debug, Clone, Copy, Default)]
struct ParticleStencils {
    cell: CellStencil,
    u: [(usize, f64); 4],
    v: [(usize, f64); 4],
}

impl ParticleStencils {
    #[inline]
    fn at(g: &Grid, x: &Vector3<f64>, r: f64) -> ParticleStencils {
        ParticleStencils {
            cell: cell_stencil(g, x.x, x.y, r),
            u: u_stencil(g, x.x, x.y),
            v: v_stencil(g, x.x, x.y),
        }
    }
}

/// What the fluid force on one particle reads: the gas fields of the
/// exchange and the force laws.
struct ParticleFields<'a> {
    porosity: &'a [f64],
    vorticity: &'a [f64],
    grad_u: &'a [f64],
    grad_v: &'a [f64],
    u: &'a [f64],
    v: &'a [f64],
    eu: &'a [f64],
    ev: &'a [f64],
    drag: &'a dyn DragLaw,
    saffman: bool,
    magnus: Option<&'a dyn lift::MagnusLaw>,
    dimension: Dimension,
    /// Gas density, kg/m³, and viscosity, Pa·s.
    gas_density: f64,
    gas_viscosity: f64,
    /// Gas step, s.
    dt: f64,
    /// 1 / cell volume, 1/m³.
    inv_volume: f64,
}

impl ParticleFields<'_> {
    /// The fluid force (N) on a particle with `stencils` (where it is
    /// this exchange), with velocity `vp` (m/s), spin `spin` (rad/s), radius `r`
    /// (m) and mass `m` (kg), and its reaction on the gas per unit stencil
    /// weight: β before the face's ε_f, kg/(m³·s), and the explicit source,
    /// N/m³ (see [`Coupling::fluid_forces`]).
    #[inline]
    fn on_particle(
        &self,
        stencils: &ParticleStencils,
        vp: Vector3<f64>,
        spin: Vector3<f64>,
        r: f64,
        m: f64,
    ) -> (Vector3<f64>, [f64; 3]) {
        let (rho, mu) = (self.gas_density, self.gas_viscosity);
        let d = 2.0 * r;
        let volume = std::f64::consts::PI / 6.0 * d * d * d;
        let (sc, su, sv) = (&stencils.cell, &stencils.u, &stencils.v);
        let eps = gather(self.porosity, sc);
        // The superficial velocity εu is what is continuous across a bed
        // surface: interpolate it and divide by the particle's porosity.
        let flux_u = gather_product(self.u, self.eu, su);
        let flux_v = gather_product(self.v, self.ev, sv);
        let gas_velocity = Vector3::new(flux_u / eps, flux_v / eps, 0.0);
        let slip = gas_velocity - vp;
        let k = self.drag.coefficient(&DragInput {
            porosity: eps,
            slip: slip.norm(),
            diameter: d,
            gas_density: rho,
            gas_viscosity: mu,
        });
        // Interval-mean drag coefficient of an exponential relaxation.
        let k_eff = if k > 0.0 {
            -(m / self.dt) * (-k * self.dt / m).exp_m1()
        } else {
            0.0
        };
        let mut lift_force = Vector3::zeros();
        if self.saffman || self.magnus.is_some() {
            let omega = Vector3::new(0.0, 0.0, gather(self.vorticity, sc));
            if self.saffman {
                lift_force += lift::saffman_mei(slip, omega, d, rho, mu);
            }
            if let Some(law) = self.magnus {
                lift_force += lift::magnus(law, slip, omega, spin, d, rho, mu);
            }
        }
        let pressure = Vector3::new(
            -volume * gather(self.grad_u, su),
            -volume * gather(self.grad_v, sv),
            0.0,
        );
        let mut force = slip * k_eff + pressure + lift_force;
        if self.dimension == Dimension::Disk {
            force.z = 0.0;
        }
        let b = k_eff * self.inv_volume / eps;
        let sx = (lift_force.x - k_eff * vp.x) * self.inv_volume;
        let sy = (lift_force.y - k_eff * vp.y) * self.inv_volume;
        (force, [b, sx, sy])
    }
}

/// Particles per parallel chunk of the exchange's per-particle passes
/// (the stencils and the fluid forces).
const STENCIL_GRAIN: usize = 512;

/// The four u faces (interior only: the side walls hold u = 0) around
/// `(x, y)` and their weights.
#[inline]
fn u_stencil(g: &Grid, x: f64, y: f64) -> [(usize, f64); 4] {
    let (i, tx) = bracket(x / g.dx, 1, g.nx - 1);
    let (j, ty) = bracket(y / g.dy - 0.5, 0, g.ny - 1);
    let i1 = (i + 1).min(g.nx);
    [
        (g.uf(i, j), (1.0 - tx) * (1.0 - ty)),
        (g.uf(i1, j), tx * (1.0 - ty)),
        (g.uf(i, j + 1), (1.0 - tx) * ty),
        (g.uf(i1, j + 1), tx * ty),
    ]
}

/// The four interior v faces around `(x, y)` and their weights (the inlet
/// and outlet faces are boundary values, not unknowns).
#[inline]
fn v_stencil(g: &Grid, x: f64, y: f64) -> [(usize, f64); 4] {
    let (i, tx) = bracket(x / g.dx - 0.5, 0, g.nx - 1);
    let (j, ty) = bracket(y / g.dy, 1, g.ny - 1);
    let j1 = (j + 1).min(g.ny);
    [
        (g.vf(i, j), (1.0 - tx) * (1.0 - ty)),
        (g.vf(i + 1, j), tx * (1.0 - ty)),
        (g.vf(i, j1), (1.0 - tx) * ty),
        (g.vf(i + 1, j1), tx * ty),
    ]
}

#[inline]
fn gather_product(a: &[f64], b: &[f64], stencil: &[(usize, f64); 4]) -> f64 {
    stencil.iter().map(|&(f, w)| w * a[f] * b[f]).sum()
}

#[inline]
fn gather(field: &[f64], stencil: &[(usize, f64); 4]) -> f64 {
    stencil.iter().map(|&(f, w)| w * field[f]).sum()
}

impl Coupling {
    /// Builds the gas solver (at rest, hydrostatic pressure) and the buffers.
    pub fn new(settings: &CouplingSettings, dimension: Dimension) -> Result<Coupling, GasError> {
        let gas = GasSolver::new(&settings.gas)?;
        let drag = drag::by_name(&settings.drag).ok_or_else(|| GasError::Config {
            field: "physics.drag",
            message: format!("unknown drag law {:?}", settings.drag),
        })?;
        let magnus = match settings.magnus {
            false => None,
            true => Some(lift::magnus_by_name(&settings.magnus_law).ok_or_else(|| {
                GasError::Config {
                    field: "physics.magnus_law",
                    message: format!("unknown Magnus lift law {:?}", settings.magnus_law),
                }
            })?),
        };
        let grid = *gas.grid();
        let (nu, nv, nc) = (grid.n_u(), grid.n_v(), grid.n_cells());
        let outlet_pressure = match settings.gas.top {
            Top::Outlet { pressure } => pressure,
            Top::Lid { .. } => 0.0,
        };
        Ok(Coupling {
            gas,
            grid,
            drag,
            saffman: settings.saffman,
            magnus,
            two_way: settings.two_way,
            inlet_ramp: settings.inlet_ramp,
            dimension,
            substeps: settings.substeps.max(1),
            dt_gas: settings.gas.dt,
            outlet_pressure,
            gas_density: settings.gas.density,
            gas_viscosity: settings.gas.viscosity,
            gravity_y: settings.gas.gravity[1],
            solid: vec![0.0; nc],
            smoothing: porosity::Smoothing::new(&grid, settings.porosity_smoothing),
            porosity: vec![1.0; nc],
            grad_u: vec![0.0; nu],
            grad_v: vec![0.0; nv],
            solid_u: vec![0.0; nu],
            solid_v: vec![0.0; nv],
            vorticity: vec![0.0; nc],
            src_u: vec![0.0; nu],
            src_v: vec![0.0; nv],
            beta_u: vec![0.0; nu],
            beta_v: vec![0.0; nv],
            reaction: Vec::new(),
            stencils: Vec::new(),
            timers: CouplingTimers::default(),
            clamped_cell_steps: 0,
            min_raw_porosity: f64::INFINITY,
            max_continuity_residual: 0.0,
            exchanges: 0,
            last: None,
        })
    }

    /// The gas solver (fields, grid).
    pub fn gas(&self) -> &GasSolver {
        &self.gas
    }

    /// DEM steps per gas step.
    pub fn substeps(&self) -> u32 {
        self.substeps
    }

    /// Coupling interval Δt_g, s.
    pub fn dt_gas(&self) -> f64 {
        self.dt_gas
    }

    /// Wall time per coupling stage so far.
    pub fn timers(&self) -> CouplingTimers {
        self.timers
    }

    /// Cell-steps whose porosity was clamped up to `MIN_POROSITY`.
    pub fn clamped_cell_steps(&self) -> u64 {
        self.clamped_cell_steps
    }

    /// Lowest raw cell porosity seen so far, − (∞ before the first exchange).
    pub fn min_raw_porosity(&self) -> f64 {
        self.min_raw_porosity
    }

    /// Largest continuity residual of any gas step so far (see
    /// [`StepStats::continuity_residual`]), −.
    pub fn max_continuity_residual(&self) -> f64 {
        self.max_continuity_residual
    }

    /// Gas steps (exchanges) taken.
    pub fn exchanges(&self) -> u64 {
        self.exchanges
    }

    /// The last exchange's report.
    pub fn last(&self) -> Option<&ExchangeReport> {
        self.last.as_ref()
    }

    /// Cell porosity the gas uses, −.
    pub fn porosity(&self) -> &[f64] {
        &self.porosity
    }

    /// Bed pressure drop, Pa: the mean pressure of the bottom row of cells
    /// minus the outlet pressure, minus the gas's own hydrostatic head
    /// ρ_g g (H − y₀) between them. The particles' reaction is carried by the
    /// interior faces only, so no drag acts below the bottom row's centres
    /// and its pressure is the pressure on the distributor.
    pub fn pressure_drop(&self) -> f64 {
        let g = self.grid;
        let p = self.gas.p();
        let bottom = (0..g.nx).map(|i| p[g.cell(i, 0)]).sum::<f64>() / g.nx as f64;
        bottom - self.outlet_pressure + self.gas_density * self.gravity_y * (g.height() - g.yc(0))
    }

    /// One coupling step: porosity, fluid forces (written to
    /// `particles.external_force`), their reaction, then one gas step
    /// ([`Coupling::prepare`] then [`Coupling::advance_gas`]).
    pub fn exchange(
        &mut self,
        particles: &mut Particles,
    ) -> Result<ExchangeReport, CouplingFailure> {
        let porosity = self.prepare(particles)?;
        self.advance_gas(porosity)
    }

    /// The particles' side of an exchange: porosity, fluid forces (written
    /// to `particles.external_force`) and their reaction on the gas. What
    /// it leaves for [`Coupling::advance_gas`] is in the coupling: the gas
    /// step reads no particle, and the particles' next steps read nothing
    /// the gas step writes, so the two may run side by side.
    pub fn prepare(
        &mut self,
        particles: &mut Particles,
    ) -> Result<PorosityReport, CouplingFailure> {
        let t0 = Instant::now();
        // Each particle's cell and face stencils, once per exchange (in
        // parallel; every sum over them below runs in particle order).
        let g = self.grid;
        self.stencils
            .resize(particles.len(), ParticleStencils::default());
        self.stencils
            .par_chunks_mut(STENCIL_GRAIN)
            .zip(particles.position.par_chunks(STENCIL_GRAIN))
            .zip(particles.radius.par_chunks(STENCIL_GRAIN))
            .for_each(|((st, xs), rs)| {
                for ((s, x), &r) in st.iter_mut().zip(xs).zip(rs) {
                    *s = ParticleStencils::at(&g, x, r);
                }
            });
        let report = porosity::accumulate(
            self.stencils.iter().map(|s| &s.cell),
            &particles.radius,
            &self.grid,
            self.dimension,
            self.smoothing.as_mut(),
            &mut self.solid,
            &mut self.porosity,
        );
        self.min_raw_porosity = self.min_raw_porosity.min(report.min_raw);
        self.clamped_cell_steps += report.clamped as u64;
        if report.min_raw <= porosity::POROSITY_FLOOR {
            let (i, j) = (
                report.min_cell % self.grid.nx,
                report.min_cell / self.grid.nx,
            );
            return Err(CouplingFailure::PorosityFloor {
                cell: report.min_cell,
                x: self.grid.xc(i),
                y: self.grid.yc(j),
                porosity: report.min_raw,
            });
        }
        if self.exchanges == 0 {
            self.gas.initialise_porosity(&self.porosity)
        } else {
            self.gas.set_porosity(&self.porosity)
        }
        .map_err(CouplingFailure::Gas)?;
        let t1 = Instant::now();
        let fastest = particles
            .velocity
            .iter()
            .map(|v| v.norm_squared())
            .fold(0.0, f64::max)
            .sqrt();
        self.gas.set_particle_speed(fastest);
        self.fluid_forces(particles);
        if self.two_way {
            self.gas
                .set_particle_reaction(&self.src_u, &self.src_v, &self.beta_u, &self.beta_v)
                .map_err(CouplingFailure::Gas)?;
        }
        if self.inlet_ramp > 0.0 {
            let t_end = self.gas.time() + self.dt_gas;
            self.gas.set_inlet_fraction(t_end / self.inlet_ramp);
        }
        self.timers.porosity += t1 - t0;
        self.timers.forces += t1.elapsed();
        Ok(report)
    }

    /// The gas side of an exchange: one gas step with the porosity and the
    /// particle reaction [`Coupling::prepare`] left (`report` is what it
    /// returned).
    pub fn advance_gas(
        &mut self,
        report: PorosityReport,
    ) -> Result<ExchangeReport, CouplingFailure> {
        let t2 = Instant::now();
        let stats = self.gas.step().map_err(CouplingFailure::Gas)?;
        self.timers.gas += t2.elapsed();
        if stats.courant > MAX_COURANT {
            return Err(CouplingFailure::GasStepTooLong {
                courant: stats.courant,
                dt_gas: self.dt_gas,
            });
        }
        self.exchanges += 1;
        self.max_continuity_residual = self.max_continuity_residual.max(stats.continuity_residual);
        let out = ExchangeReport {
            porosity: report,
            gas: stats,
        };
        self.last = Some(out);
        Ok(out)
    }

    /// Pressure gradient on the interior faces, and the vorticity at the
    /// cell centres when a lift force needs it.
    fn gas_gradients(&mut self) {
        let g = self.grid;
        let p = self.gas.p();
        for j in 0..g.ny {
            for i in 1..g.nx {
                self.grad_u[g.uf(i, j)] = (p[g.cell(i, j)] - p[g.cell(i - 1, j)]) / g.dx;
            }
        }
        for j in 1..g.ny {
            for i in 0..g.nx {
                self.grad_v[g.vf(i, j)] = (p[g.cell(i, j)] - p[g.cell(i, j - 1)]) / g.dy;
            }
        }
        if !(self.saffman || self.magnus.is_some()) {
            return;
        }
        let (u, v) = (self.gas.u(), self.gas.v());
        let uc = |i: usize, j: usize| 0.5 * (u[g.uf(i, j)] + u[g.uf(i + 1, j)]);
        let vc = |i: usize, j: usize| 0.5 * (v[g.vf(i, j)] + v[g.vf(i, j + 1)]);
        for j in 0..g.ny {
            for i in 0..g.nx {
                // Central differences inside, one-sided next to the boundaries.
                let (il, ir) = (i.saturating_sub(1), (i + 1).min(g.nx - 1));
                let (jl, jr) = (j.saturating_sub(1), (j + 1).min(g.ny - 1));
                let dvdx = (vc(ir, j) - vc(il, j)) / ((ir - il) as f64 * g.dx);
                let dudy = (uc(i, jr) - uc(i, jl)) / ((jr - jl) as f64 * g.dy);
                self.vorticity[g.cell(i, j)] = dvdx - dudy;
            }
        }
    }

    /// Drag, pressure-gradient and lift forces on every particle, and (two-way)
    /// their reaction on the gas faces.
    fn fluid_forces(&mut self, particles: &mut Particles) {
        self.gas_gradients();
        let g = self.grid;
        let cell_volume = g.dx * g.dy * g.depth;
        let inv_volume = 1.0 / cell_volume;
        if self.two_way {
            self.src_u.fill(0.0);
            self.src_v.fill(0.0);
            self.beta_u.fill(0.0);
            self.beta_v.fill(0.0);
        }
        // The stencils are those `prepare` built for this exchange.
        debug_assert_eq!(self.stencils.len(), particles.len());
        // The particles' pressure-gradient force, face by face, must add up
        // to what the gas momentum leaves out there, −(1 − ε_f)∇p_f V: the
        // faces' shares of particle volume (by the velocity stencils) scale
        // each face's gradient to that (at a bed's bottom and top the
        // stencils' volume differs from 1 − ε_f).
        // (The u and v faces side by side; each in particle order.)
        let volume = |r: f64| std::f64::consts::PI / 6.0 * (2.0 * r).powi(3) * inv_volume;
        let (stencils, radius) = (&self.stencils, &particles.radius);
        let (solid_u, solid_v) = (&mut self.solid_u, &mut self.solid_v);
        rayon::join(
            || {
                solid_u.fill(0.0);
                for (s, &r) in stencils.iter().zip(radius) {
                    let v = volume(r);
                    for &(f, w) in &s.u {
                        solid_u[f] += w * v;
                    }
                }
            },
            || {
                solid_v.fill(0.0);
                for (s, &r) in stencils.iter().zip(radius) {
                    let v = volume(r);
                    for &(f, w) in &s.v {
                        solid_v[f] += w * v;
                    }
                }
            },
        );
        {
            let (eu, ev) = (self.gas.face_porosity_u(), self.gas.face_porosity_v());
            for ((grad, solid), e) in self.grad_u.iter_mut().zip(&self.solid_u).zip(eu) {
                if *solid > 0.0 {
                    *grad *= (1.0 - e).max(0.0) / solid;
                }
            }
            for ((grad, solid), e) in self.grad_v.iter_mut().zip(&self.solid_v).zip(ev) {
                if *solid > 0.0 {
                    *grad *= (1.0 - e).max(0.0) / solid;
                }
            }
        }
        let (rho, mu, dt) = (self.gas_density, self.gas_viscosity, self.dt_gas);
        let (u, v) = (self.gas.u(), self.gas.v());
        let (eu, ev) = (self.gas.face_porosity_u(), self.gas.face_porosity_v());
        let field = ParticleFields {
            porosity: &self.porosity,
            vorticity: &self.vorticity,
            grad_u: &self.grad_u,
            grad_v: &self.grad_v,
            u,
            v,
            eu,
            ev,
            drag: self.drag.as_ref(),
            saffman: self.saffman,
            magnus: self.magnus.as_deref(),
            dimension: self.dimension,
            gas_density: rho,
            gas_viscosity: mu,
            dt,
            inv_volume,
        };
        // The force on each particle depends on that particle and the gas
        // alone: in parallel over fixed chunks. The reaction is then spread
        // onto the faces in particle order, so the sums do not depend on
        // the thread count.
        let n = particles.len();
        self.reaction.resize(n, [0.0; 3]);
        let Particles {
            velocity,
            angular_velocity,
            radius,
            mass,
            external_force,
            ..
        } = particles;
        let (velocity, angular_velocity) = (&*velocity, &*angular_velocity);
        let (radius, mass) = (&*radius, &*mass);
        let stencils = &self.stencils;
        external_force
            .par_chunks_mut(STENCIL_GRAIN)
            .zip(self.reaction.par_chunks_mut(STENCIL_GRAIN))
            .enumerate()
            .for_each(|(c, (forces, reactions))| {
                for (o, (force, reaction)) in forces.iter_mut().zip(reactions).enumerate() {
                    let i = c * STENCIL_GRAIN + o;
                    (*force, *reaction) = field.on_particle(
                        &stencils[i],
                        velocity[i],
                        angular_velocity[i],
                        radius[i],
                        mass[i],
                    );
                }
            });
        if self.two_way {
            // The gas feels −K_eff(u − v_p) − F_lift per particle: the
            // implicit part K_eff u as β, the rest as the source S_p.
            // The particle saw K_eff Σ w ε_f u_f / ε_p, so face f carries
            // β_f = w K_eff ε_f / (ε_p V): the exchange is exact.
            // (The u and v faces side by side; each in particle order.)
            let (stencils, reaction) = (&self.stencils, &self.reaction);
            let (beta_u, src_u) = (&mut self.beta_u, &mut self.src_u);
            let (beta_v, src_v) = (&mut self.beta_v, &mut self.src_v);
            rayon::join(
                || {
                    for (s, &[b, sx, _]) in stencils.iter().zip(reaction) {
                        for &(f, w) in &s.u {
                            beta_u[f] += w * b * eu[f];
                            src_u[f] += w * sx;
                        }
                    }
                },
                || {
                    for (s, &[b, _, sy]) in stencils.iter().zip(reaction) {
                        for &(f, w) in &s.v {
                            beta_v[f] += w * b * ev[f];
                            src_v[f] += w * sy;
                        }
                    }
                },
            );
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn face_stencils_sum_to_one_and_stay_interior() {
        let g = Grid::new(0.15, 0.3, 0.015, 10, 20);
        for &(x, y) in &[
            (0.0005, 0.0005),
            (0.075, 0.15),
            (0.1495, 0.2999),
            (0.0151, 0.0149),
        ] {
            for st in [u_stencil(&g, x, y), v_stencil(&g, x, y)] {
                let total: f64 = st.iter().map(|s| s.1).sum();
                assert!((total - 1.0).abs() < 1e-12);
            }
            for (f, w) in u_stencil(&g, x, y) {
                let i = f % (g.nx + 1);
                assert!(w == 0.0 || (1..g.nx).contains(&i));
            }
            for (f, w) in v_stencil(&g, x, y) {
                let j = f / g.nx;
                assert!(w == 0.0 || (1..g.ny).contains(&j));
            }
        }
    }
}
