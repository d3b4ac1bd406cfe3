//! The gas phase: 2D volume-averaged Navier–Stokes over the slab on a
//! staggered (MAC) grid (issue 3). The solver takes its parameters through
//! [`GasConfig`]; [`crate::coupling`] builds one from the case and couples
//! it to the particles.
//!
//! One [`GasSolver::step`] is a fixed pipeline (see docs/gas.md):
//!
//! 1. `mass_fluxes` — lag the face mass fluxes ερu of step n;
//! 2. `predict_u`, `predict_v` — implicit momentum predictor
//!    ([`momentum`]), BiCGSTAB (sparse LU fallback);
//! 3. `project` — pressure correction ([`pressure`]), sparse Cholesky;
//! 4. `solve_turbulence` — k and ε_d, then μ_t ([`turbulence`]; skipped
//!    when laminar), BiCGSTAB (sparse LU fallback);
//! 5. `check` — finiteness guard and [`StepStats`] (continuity residual,
//!    steadiness, flow rates).
//!
//! Units: SI throughout — m, s, kg/m³, Pa·s, Pa, m/s.

pub mod boundary;
pub mod grid;
mod linsys;
pub mod momentum;
pub mod pressure;
pub mod state;
pub mod turbulence;

pub use boundary::{Inlet, Top};
pub use grid::Grid;
pub use state::GasState;
pub use turbulence::Turbulence;

use linsys::{LltSolver, Stencil, TransportSolver};

/// Parameters of a stand-alone gas solve.
#[derive(Debug, Clone, PartialEq)]
pub struct GasConfig {
    /// Domain width (x), m.
    pub width: f64,
    /// Domain height (y), m.
    pub height: f64,
    /// Slab depth (z), m; scales flow rates only.
    pub depth: f64,
    /// Cells along x (≥ 2).
    pub nx: usize,
    /// Cells along y (≥ 2).
    pub ny: usize,
    /// Gas density ρ_g, kg/m³ (constant).
    pub density: f64,
    /// Gas dynamic viscosity μ_g, Pa·s.
    pub viscosity: f64,
    /// Gravity (x, y), m/s².
    pub gravity: [f64; 2],
    /// Bottom inlet.
    pub inlet: Inlet,
    /// Top boundary: pressure outlet or lid.
    pub top: Top,
    /// Time step Δt, s.
    pub dt: f64,
    /// Laminar or standard k–ε.
    pub turbulence: Turbulence,
}

/// Why the gas solver refused a configuration or stopped.
///
/// Fields, wherever they occur: `max_speed` and `limit` gas speeds, m/s;
/// `courant` dimensionless, −; `dt` the gas step, s; `step` the gas step
/// count.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum GasError {
    /// The configuration is unusable.
    #[error("gas config: {field}: {message}")]
    Config {
        field: &'static str,
        message: String,
    },
    /// A porosity outside (0, 1] or a field of the wrong length.
    #[error("gas coupling input: {0}")]
    Input(String),
    /// The sparse direct solver failed (e.g. a singular matrix).
    #[error("gas {stage} solve failed: {message}")]
    Solve {
        stage: &'static str,
        message: String,
    },
    /// The gas sped up far beyond every boundary speed: the step is unstable
    /// (or the flow unresolved for a laminar model, see docs/gas.md).
    #[error(
        "gas step {step} unstable: speed {max_speed:.3} m/s exceeds {limit:.3} m/s \
         ({SPEED_LIMIT_FACTOR} × the reference speed) at Courant number {courant:.2}, \
         time step {dt} s"
    )]
    Unstable {
        max_speed: f64,
        limit: f64,
        courant: f64,
        step: u64,
        dt: f64,
    },
    /// The velocity or pressure became non-finite.
    #[error("gas field {field} became non-finite at step {step} (time step {dt} s)")]
    NonFinite {
        field: &'static str,
        step: u64,
        dt: f64,
    },
}

/// A step whose largest face speed exceeds this multiple of the reference
/// speed — the largest boundary speed (inlet or lid) plus the mean speed of
/// the gas displaced by the step's porosity change plus the largest particle
/// speed the coupling reports — stops with
/// [`GasError::Unstable`].
pub const SPEED_LIMIT_FACTOR: f64 = 10.0;

/// What one step did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepStats {
    /// Simulated time after the step, s.
    pub time: f64,
    /// Continuity residual after the projection, dimensionless:
    /// `max_cells |∇·(εu) + ∂ε/∂t| · min(Δx, Δy) / U_ref`, with `U_ref` the
    /// largest face speed (1 m/s if the gas is at rest).
    pub continuity_residual: f64,
    /// Largest change of a face velocity over the step, relative to `U_ref`
    /// (dimensionless); a steady state drives it to zero.
    pub relative_change: f64,
    /// Largest face speed, m/s.
    pub max_speed: f64,
    /// Courant number `max(|u|Δt/Δx + |v|Δt/Δy)` (dimensionless).
    pub courant: f64,
    /// Volumetric inflow through the bottom, `Σ ε v Δx · D`, m³/s.
    pub inflow: f64,
    /// Volumetric outflow through the top, m³/s.
    pub outflow: f64,
    /// Whether the pressure matrix had to be refactored.
    pub pressure_refactored: bool,
}

/// Wall time spent in the stages of [`GasSolver::step`] so far.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct GasTimers {
    /// Mass fluxes and the u, v momentum predictors.
    pub momentum: std::time::Duration,
    /// The pressure correction (projection).
    pub pressure: std::time::Duration,
    /// k–ε transport (zero when laminar).
    pub turbulence: std::time::Duration,
}

/// Counts of the transport solves (see `linsys::TransportSolver`).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct TransportSolves {
    /// Linear solves of u, v, k and ε.
    pub solves: u64,
    /// BiCGSTAB iterations over all converged solves.
    pub iterations: u64,
    /// Solves that fell back to the sparse LU (no convergence).
    pub direct_fallbacks: u64,
}

/// The gas state on the MAC grid and the solver machinery.
pub struct GasSolver {
    timers: GasTimers,
    /// The configured inlet velocity per bottom face, m/s.
    inlet_base: Vec<f64>,
    grid: Grid,
    rho: f64,
    mu: f64,
    gravity: [f64; 2],
    dt: f64,
    top: Top,
    turbulence: Turbulence,
    /// Largest boundary speed (inlet or lid), m/s.
    speed_ref: f64,
    /// Largest particle speed, set by the coupling, m/s (part of the
    /// reference speed of the stability guard: moving particles drag gas).
    particle_speed: f64,
    step: u64,
    time: f64,
    // State (see grid.rs for the layout).
    u: Vec<f64>,
    v: Vec<f64>,
    p: Vec<f64>,
    u_old: Vec<f64>,
    v_old: Vec<f64>,
    eps: Vec<f64>,
    eps_old: Vec<f64>,
    eps_u: Vec<f64>,
    eps_v: Vec<f64>,
    eps_u_old: Vec<f64>,
    eps_v_old: Vec<f64>,
    // Particle reaction on the faces.
    src_u: Vec<f64>,
    src_v: Vec<f64>,
    beta_u: Vec<f64>,
    beta_v: Vec<f64>,
    // Turbulence (cells): k (m²/s²), ε_d (m²/s³), μ_t (Pa·s), ε·μ_eff.
    k: Vec<f64>,
    diss: Vec<f64>,
    mu_t: Vec<f64>,
    emu: Vec<f64>,
    gamma: Vec<f64>,
    prod: Vec<f64>,
    wall_diss: Vec<f64>,
    k_in: Vec<f64>,
    diss_in: Vec<f64>,
    // Work arrays.
    gu: Vec<f64>,
    gv: Vec<f64>,
    wu: Vec<f64>,
    wv: Vec<f64>,
    phi: Vec<f64>,
    rhs_u: Vec<f64>,
    rhs_v: Vec<f64>,
    rhs_c: Vec<f64>,
    st_u: Stencil,
    st_v: Stencil,
    st_p: Stencil,
    st_c: Stencil,
    solve_u: TransportSolver,
    solve_v: TransportSolver,
    llt_p: LltSolver,
    solve_c: TransportSolver,
}

fn config_error(field: &'static str, message: impl Into<String>) -> GasError {
    GasError::Config {
        field,
        message: message.into(),
    }
}

fn setup_error(message: String) -> GasError {
    GasError::Solve {
        stage: "setup",
        message,
    }
}

impl GasConfig {
    /// Checks every field; the first violation is returned.
    pub fn validate(&self) -> Result<(), GasError> {
        let positive = [
            ("width", self.width),
            ("height", self.height),
            ("depth", self.depth),
            ("density", self.density),
            ("viscosity", self.viscosity),
            ("dt", self.dt),
        ];
        for (field, value) in positive {
            if !(value.is_finite() && value > 0.0) {
                return Err(config_error(
                    field,
                    format!("must be finite and > 0, got {value}"),
                ));
            }
        }
        if self.nx < 2 || self.ny < 2 {
            return Err(config_error("nx/ny", "at least 2 cells in each direction"));
        }
        if !self.gravity.iter().all(|g| g.is_finite()) {
            return Err(config_error("gravity", "must be finite"));
        }
        match &self.inlet {
            Inlet::Jet { width, velocity } => {
                if !(width.is_finite() && *width > 0.0 && *width <= self.width) {
                    return Err(config_error("inlet.width", "must be in (0, width]"));
                }
                if !velocity.is_finite() {
                    return Err(config_error("inlet.velocity", "must be finite"));
                }
            }
            Inlet::Uniform { velocity } if !velocity.is_finite() => {
                return Err(config_error("inlet.velocity", "must be finite"));
            }
            Inlet::Profile(values)
                if values.len() != self.nx || !values.iter().all(|v| v.is_finite()) =>
            {
                return Err(config_error("inlet", "profile needs nx finite values"));
            }
            _ => {}
        }
        let top_value = match self.top {
            Top::Outlet { pressure } => pressure,
            Top::Lid { velocity } => velocity,
        };
        if let Turbulence::KEpsilon {
            intensity,
            length_scale,
        } = self.turbulence
            && !(intensity.is_finite()
                && intensity > 0.0
                && length_scale.is_finite()
                && length_scale > 0.0)
        {
            return Err(config_error(
                "turbulence",
                "intensity and length_scale must be finite and > 0",
            ));
        }
        if !top_value.is_finite() {
            return Err(config_error("top", "must be finite"));
        }
        if matches!(self.top, Top::Lid { .. })
            && boundary::inlet_velocities(
                &self.inlet,
                &Grid::new(self.width, self.height, self.depth, self.nx, self.ny),
            )
            .iter()
            .any(|v| *v != 0.0)
        {
            return Err(config_error(
                "inlet",
                "a closed (lid) domain cannot have inflow",
            ));
        }
        Ok(())
    }
}

impl GasSolver {
    /// A solver at rest (u = 0, ε = 1), the pressure hydrostatic below the
    /// outlet (or zero in a closed domain).
    pub fn new(cfg: &GasConfig) -> Result<Self, GasError> {
        cfg.validate()?;
        let grid = Grid::new(cfg.width, cfg.height, cfg.depth, cfg.nx, cfg.ny);
        let (nx, ny) = (grid.nx, grid.ny);
        let (nu, nv, nc) = (grid.n_u(), grid.n_v(), grid.n_cells());
        let st_u = Stencil::new(nx - 1, ny).map_err(setup_error)?;
        let st_v = Stencil::new(nx, ny - 1).map_err(setup_error)?;
        let st_p = Stencil::new(nx, ny).map_err(setup_error)?;
        let solve_u = TransportSolver::new(&st_u).map_err(setup_error)?;
        let solve_v = TransportSolver::new(&st_v).map_err(setup_error)?;
        let llt_p = LltSolver::new(&st_p).map_err(setup_error)?;
        let st_c = Stencil::new(nx, ny).map_err(setup_error)?;
        let solve_c = TransportSolver::new(&st_c).map_err(setup_error)?;
        let mut v = vec![0.0; nv];
        let v_in = boundary::inlet_velocities(&cfg.inlet, &grid);
        for (i, vin) in v_in.iter().enumerate() {
            v[grid.vf(i, 0)] = *vin;
        }
        let (mut k, mut diss) = (vec![0.0; nc], vec![1.0; nc]);
        let (mut k_in, mut diss_in) = (vec![0.0; nx], vec![0.0; nx]);
        let mut mu_t = vec![0.0; nc];
        if let Turbulence::KEpsilon {
            intensity,
            length_scale,
        } = cfg.turbulence
        {
            let lid = match cfg.top {
                Top::Lid { velocity } => velocity.abs(),
                Top::Outlet { .. } => 0.0,
            };
            let speed = v_in.iter().fold(lid, |m, x| m.max(x.abs()));
            let (k0, d0) = turbulence::inflow_turbulence(speed, intensity, length_scale);
            k.fill(k0);
            diss.fill(d0);
            for i in 0..nx {
                (k_in[i], diss_in[i]) =
                    turbulence::inflow_turbulence(v_in[i], intensity, length_scale);
            }
            let mt = (cfg.density * turbulence::C_MU * k0 * k0 / d0)
                .min(turbulence::MAX_VISCOSITY_RATIO * cfg.viscosity);
            mu_t.fill(mt);
        }
        let emu = mu_t.iter().map(|m| cfg.viscosity + m).collect();
        let mut p = vec![0.0; nc];
        if let Top::Outlet { pressure } = cfg.top {
            for j in 0..ny {
                for i in 0..nx {
                    p[grid.cell(i, j)] =
                        pressure - cfg.density * cfg.gravity[1] * (grid.height() - grid.yc(j));
                }
            }
        }
        Ok(GasSolver {
            timers: GasTimers::default(),
            inlet_base: v_in.clone(),
            grid,
            rho: cfg.density,
            mu: cfg.viscosity,
            gravity: cfg.gravity,
            dt: cfg.dt,
            top: cfg.top,
            turbulence: cfg.turbulence,
            speed_ref: v_in.iter().fold(
                match cfg.top {
                    Top::Lid { velocity } => velocity.abs(),
                    Top::Outlet { .. } => 0.0,
                },
                |m, x| m.max(x.abs()),
            ),
            particle_speed: 0.0,
            step: 0,
            time: 0.0,
            u: vec![0.0; nu],
            u_old: vec![0.0; nu],
            v_old: v.clone(),
            v,
            p,
            eps: vec![1.0; nc],
            eps_old: vec![1.0; nc],
            eps_u: vec![1.0; nu],
            eps_v: vec![1.0; nv],
            eps_u_old: vec![1.0; nu],
            eps_v_old: vec![1.0; nv],
            src_u: vec![0.0; nu],
            src_v: vec![0.0; nv],
            beta_u: vec![0.0; nu],
            beta_v: vec![0.0; nv],
            k,
            diss,
            mu_t,
            emu,
            gamma: vec![0.0; nc],
            prod: vec![0.0; nc],
            wall_diss: vec![f64::NAN; nc],
            k_in,
            diss_in,
            gu: vec![0.0; nu],
            gv: vec![0.0; nv],
            wu: vec![0.0; nu],
            wv: vec![0.0; nv],
            phi: vec![0.0; nc],
            rhs_u: vec![0.0; (nx - 1) * ny],
            rhs_v: vec![0.0; nx * (ny - 1)],
            rhs_c: vec![0.0; nc],
            st_u,
            st_v,
            st_p,
            st_c,
            solve_u,
            solve_v,
            llt_p,
            solve_c,
        })
    }

    /// Sets the inlet to `fraction` (clamped to [0, 1]) of its configured
    /// velocity from the next step on (a start-up ramp), −.
    pub fn set_inlet_fraction(&mut self, fraction: f64) {
        let f = if fraction.is_finite() {
            fraction.clamp(0.0, 1.0)
        } else {
            1.0
        };
        for i in 0..self.grid.nx {
            self.v[self.grid.vf(i, 0)] = f * self.inlet_base[i];
        }
    }

    /// Wall time per stage of [`GasSolver::step`] so far.
    pub fn timers(&self) -> GasTimers {
        self.timers
    }

    /// How the transport equations (u, v, k, ε) were solved so far.
    pub fn transport_solves(&self) -> TransportSolves {
        let mut t = TransportSolves::default();
        for s in [&self.solve_u, &self.solve_v, &self.solve_c] {
            t.solves += s.solves;
            t.iterations += s.iterations;
            t.direct_fallbacks += s.fallbacks;
        }
        t
    }

    /// The grid.
    pub fn grid(&self) -> &Grid {
        &self.grid
    }

    /// Simulated time, s.
    pub fn time(&self) -> f64 {
        self.time
    }

    /// Steps taken.
    pub fn steps(&self) -> u64 {
        self.step
    }

    /// x-velocity on the u faces, m/s (layout: [`Grid::uf`]).
    pub fn u(&self) -> &[f64] {
        &self.u
    }

    /// y-velocity on the v faces, m/s (layout: [`Grid::vf`]).
    pub fn v(&self) -> &[f64] {
        &self.v
    }

    /// Pressure at cell centres, Pa (gauge, the outlet at its set value).
    pub fn p(&self) -> &[f64] {
        &self.p
    }

    /// Turbulent kinetic energy k at cell centres, m²/s² (0 when laminar).
    pub fn k(&self) -> &[f64] {
        &self.k
    }

    /// Turbulent dissipation rate ε_d at cell centres, m²/s³.
    pub fn dissipation(&self) -> &[f64] {
        &self.diss
    }

    /// Turbulent viscosity μ_t at cell centres, Pa·s (0 when laminar).
    pub fn turbulent_viscosity(&self) -> &[f64] {
        &self.mu_t
    }

    /// Porosity on the u faces, − (layout: [`Grid::uf`]).
    pub fn face_porosity_u(&self) -> &[f64] {
        &self.eps_u
    }

    /// Porosity on the v faces, − (layout: [`Grid::vf`]).
    pub fn face_porosity_v(&self) -> &[f64] {
        &self.eps_v
    }

    /// Porosity at cell centres (dimensionless).
    pub fn porosity(&self) -> &[f64] {
        &self.eps
    }

    /// Sets the porosity for the next step (cell values in (0, 1]); the
    /// current field becomes the old one of ∂ε/∂t.
    pub fn set_porosity(&mut self, eps: &[f64]) -> Result<(), GasError> {
        if eps.len() != self.eps.len() {
            return Err(GasError::Input(format!(
                "porosity has {} values, grid has {} cells",
                eps.len(),
                self.eps.len()
            )));
        }
        if let Some((c, e)) = eps
            .iter()
            .enumerate()
            .find(|(_, e)| !(**e > 0.0 && **e <= 1.0))
        {
            return Err(GasError::Input(format!(
                "porosity {e} at cell {c} is outside (0, 1]"
            )));
        }
        self.eps_old.copy_from_slice(&self.eps);
        self.eps.copy_from_slice(eps);
        self.eps_u_old.copy_from_slice(&self.eps_u);
        self.eps_v_old.copy_from_slice(&self.eps_v);
        self.face_porosity();
        self.update_viscosity();
        Ok(())
    }

    /// Sets the porosity as the state the gas starts from: like
    /// [`GasSolver::set_porosity`], but the old field is set too, so no
    /// ∂ε/∂t (a bed appearing in one step) drives the first step.
    pub fn initialise_porosity(&mut self, eps: &[f64]) -> Result<(), GasError> {
        self.set_porosity(eps)?;
        self.eps_old.copy_from_slice(&self.eps);
        self.eps_u_old.copy_from_slice(&self.eps_u);
        self.eps_v_old.copy_from_slice(&self.eps_v);
        Ok(())
    }

    /// Sets the largest particle speed (m/s) for the stability guard's
    /// reference speed (see [`SPEED_LIMIT_FACTOR`]).
    pub fn set_particle_speed(&mut self, speed: f64) {
        self.particle_speed = if speed.is_finite() { speed.abs() } else { 0.0 };
    }

    /// Sets the particle reaction on the faces: explicit sources `S_p`
    /// (N/m³, x on u faces, y on v faces) and implicit drag coefficients β
    /// (kg/(m³·s)); the gas feels `−S_p − β u` per unit volume.
    pub fn set_particle_reaction(
        &mut self,
        src_u: &[f64],
        src_v: &[f64],
        beta_u: &[f64],
        beta_v: &[f64],
    ) -> Result<(), GasError> {
        let ok = src_u.len() == self.u.len()
            && beta_u.len() == self.u.len()
            && src_v.len() == self.v.len()
            && beta_v.len() == self.v.len();
        if !ok {
            return Err(GasError::Input(
                "particle reaction arrays must match the face counts".into(),
            ));
        }
        if !src_u.iter().chain(src_v).all(|s| s.is_finite())
            || !beta_u
                .iter()
                .chain(beta_v)
                .all(|b| b.is_finite() && *b >= 0.0)
        {
            return Err(GasError::Input(
                "particle reaction must be finite with β ≥ 0".into(),
            ));
        }
        self.src_u.copy_from_slice(src_u);
        self.src_v.copy_from_slice(src_v);
        self.beta_u.copy_from_slice(beta_u);
        self.beta_v.copy_from_slice(beta_v);
        Ok(())
    }

    /// Face porosities: mean of the two cells, the cell itself on the side
    /// walls and the outlet, 1 on the bottom (inlet) faces.
    fn face_porosity(&mut self) {
        let g = self.grid;
        for j in 0..g.ny {
            for i in 0..=g.nx {
                let l = self.eps[g.cell(i.saturating_sub(1), j)];
                let r = self.eps[g.cell(i.min(g.nx - 1), j)];
                self.eps_u[g.uf(i, j)] = 0.5 * (l + r);
            }
        }
        for j in 0..=g.ny {
            for i in 0..g.nx {
                let s = self.eps[g.cell(i, j.saturating_sub(1))];
                let n = self.eps[g.cell(i, j.min(g.ny - 1))];
                self.eps_v[g.vf(i, j)] = 0.5 * (s + n);
            }
        }
        // The bottom faces open onto the distributor (or are walls): porosity
        // 1, so an inlet velocity is the superficial velocity and the inflow
        // does not depend on the bed above it.
        for i in 0..g.nx {
            self.eps_v[g.vf(i, 0)] = 1.0;
        }
    }

    /// Advances the gas by one time step Δt.
    pub fn step(&mut self) -> Result<StepStats, GasError> {
        let t0 = std::time::Instant::now();
        self.u_old.copy_from_slice(&self.u);
        self.v_old.copy_from_slice(&self.v);
        self.mass_fluxes();
        self.predict_u().map_err(|message| GasError::Solve {
            stage: "x-momentum",
            message,
        })?;
        self.predict_v().map_err(|message| GasError::Solve {
            stage: "y-momentum",
            message,
        })?;
        let t1 = std::time::Instant::now();
        let refactored = self.project().map_err(|message| GasError::Solve {
            stage: "pressure",
            message,
        })?;
        let t2 = std::time::Instant::now();
        self.solve_turbulence().map_err(|message| GasError::Solve {
            stage: "turbulence",
            message,
        })?;
        let t3 = std::time::Instant::now();
        self.timers.momentum += t1 - t0;
        self.timers.pressure += t2 - t1;
        // A laminar gas solves no turbulence: its (empty) stage costs nothing.
        if self.turbulence != turbulence::Turbulence::Laminar {
            self.timers.turbulence += t3 - t2;
        }
        self.step += 1;
        self.time += self.dt;
        let stats = self.check(refactored)?;
        // From here on ε^n = ε^{n+1} until the coupling sets a new field.
        self.eps_old.copy_from_slice(&self.eps);
        self.eps_u_old.copy_from_slice(&self.eps_u);
        self.eps_v_old.copy_from_slice(&self.eps_v);
        Ok(stats)
    }

    /// Finiteness guard and statistics of the step just taken.
    fn check(&self, pressure_refactored: bool) -> Result<StepStats, GasError> {
        let nonfinite = |field| GasError::NonFinite {
            field,
            step: self.step,
            dt: self.dt,
        };
        if !self.u.iter().all(|x| x.is_finite()) {
            return Err(nonfinite("u"));
        }
        if !self.v.iter().all(|x| x.is_finite()) {
            return Err(nonfinite("v"));
        }
        if !self.p.iter().all(|x| x.is_finite()) {
            return Err(nonfinite("p"));
        }
        if !self.k.iter().chain(&self.diss).all(|x| x.is_finite()) {
            return Err(nonfinite("k/epsilon"));
        }
        let g = self.grid;
        let max_abs = |a: &[f64]| a.iter().fold(0.0f64, |m, x| m.max(x.abs()));
        let max_speed = max_abs(&self.u).max(max_abs(&self.v));
        let u_ref = if max_speed > 0.0 { max_speed } else { 1.0 };
        let change = self
            .u
            .iter()
            .zip(&self.u_old)
            .chain(self.v.iter().zip(&self.v_old))
            .fold(0.0f64, |m, (a, b)| m.max((a - b).abs()));
        let mut div_max = 0.0f64;
        let mut courant = 0.0f64;
        for j in 0..g.ny {
            for i in 0..g.nx {
                div_max = div_max.max(self.cell_outflow(i, j).abs());
                let uc = 0.5 * (self.u[g.uf(i, j)].abs() + self.u[g.uf(i + 1, j)].abs());
                let vc = 0.5 * (self.v[g.vf(i, j)].abs() + self.v[g.vf(i, j + 1)].abs());
                courant = courant.max(uc * self.dt / g.dx + vc * self.dt / g.dy);
            }
        }
        // Reference speed: the boundary speeds plus the mean speed at which a
        // porosity change of this step displaces gas across the width.
        let displaced: f64 = self
            .eps
            .iter()
            .zip(&self.eps_old)
            .map(|(a, b)| (a - b).abs())
            .sum::<f64>()
            * g.dx
            * g.dy
            / (self.dt * g.width());
        let reference = self.speed_ref + displaced + self.particle_speed;
        let limit = SPEED_LIMIT_FACTOR * reference;
        if reference > 0.0 && max_speed > limit {
            return Err(GasError::Unstable {
                max_speed,
                limit,
                courant,
                step: self.step,
                dt: self.dt,
            });
        }
        let h = g.dx.min(g.dy);
        let continuity_residual = div_max / (g.dx * g.dy) * h / u_ref;
        let (mut inflow, mut outflow) = (0.0, 0.0);
        for i in 0..g.nx {
            let (b, t) = (g.vf(i, 0), g.vf(i, g.ny));
            inflow += self.eps_v[b] * self.v[b] * g.dx * g.depth;
            outflow += self.eps_v[t] * self.v[t] * g.dx * g.depth;
        }
        Ok(StepStats {
            time: self.time,
            continuity_residual,
            relative_change: change / u_ref,
            max_speed,
            courant,
            inflow,
            outflow,
            pressure_refactored,
        })
    }

    /// Steps until `relative_change` falls below `tolerance` or `max_steps`
    /// is reached; returns the last step's statistics.
    pub fn run_to_steady(&mut self, max_steps: u64, tolerance: f64) -> Result<StepStats, GasError> {
        let mut stats = self.step()?;
        for _ in 1..max_steps {
            if stats.relative_change < tolerance {
                break;
            }
            stats = self.step()?;
        }
        Ok(stats)
    }

    /// x-velocity (m/s) at a point, bilinear between u faces; the wall and
    /// lid values are used on the boundaries.
    pub fn u_at(&self, x: f64, y: f64) -> f64 {
        let g = self.grid;
        let top = match self.top {
            Top::Lid { velocity } => Some(velocity),
            Top::Outlet { .. } => None,
        };
        // Rows: y_j = (j + 0.5)dy, plus y = 0 (value 0) and y = H.
        let fx = (x / g.dx).clamp(0.0, g.nx as f64);
        let i0 = (fx.floor() as usize).min(g.nx - 1);
        let tx = fx - i0 as f64;
        let row = |j: isize, i: usize| -> f64 {
            if j < 0 {
                0.0
            } else if j as usize >= g.ny {
                top.unwrap_or(self.u[g.uf(i, g.ny - 1)])
            } else {
                self.u[g.uf(i, j as usize)]
            }
        };
        let (j0, ty) = centre_bracket(y / g.dy, g.ny);
        let at = |j: isize| (1.0 - tx) * row(j, i0) + tx * row(j, i0 + 1);
        (1.0 - ty) * at(j0) + ty * at(j0 + 1)
    }

    /// y-velocity (m/s) at a point, bilinear between v faces; zero on the
    /// side walls.
    pub fn v_at(&self, x: f64, y: f64) -> f64 {
        let g = self.grid;
        let fy = (y / g.dy).clamp(0.0, g.ny as f64);
        let j0 = (fy.floor() as usize).min(g.ny - 1);
        let ty = fy - j0 as f64;
        let col = |i: isize, j: usize| -> f64 {
            if i < 0 || i as usize >= g.nx {
                0.0
            } else {
                self.v[g.vf(i as usize, j)]
            }
        };
        let (i0, tx) = centre_bracket(x / g.dx, g.nx);
        let at = |i: isize| (1.0 - ty) * col(i, j0) + ty * col(i, j0 + 1);
        (1.0 - tx) * at(i0) + tx * at(i0 + 1)
    }
}

/// Interpolation bracket across cell centres for a coordinate `f` in cell
/// units (0 at one wall, `n` at the other): the lower index (−1 = the wall
/// below the first centre, `n − 1` = the last centre) and the weight of the
/// upper one. The half cell between a wall and the nearest centre spans 0.5.
fn centre_bracket(f: f64, n: usize) -> (isize, f64) {
    let f = (f - 0.5).clamp(-0.5, n as f64 - 0.5);
    if f < 0.0 {
        (-1, (f + 0.5) / 0.5)
    } else if f >= (n - 1) as f64 {
        (n as isize - 1, (f - (n - 1) as f64) / 0.5)
    } else {
        (f.floor() as isize, f - f.floor())
    }
}
