//! Turbulence: laminar, or the standard k–ε model with wall functions.
//!
//! Standard k–ε (Launder & Spalding 1974, *Comput. Methods Appl. Mech. Eng.*
//! 3, 269–289), volume-averaged as in the two-fluid models of MFiX:
//!
//! ∂(ερk)/∂t + ∇·(ερuk) = ∇·(ε(μ + μ_t/σ_k)∇k) + ε(P_k − ρε_d)
//! ∂(ερε_d)/∂t + ∇·(ερuε_d) = ∇·(ε(μ + μ_t/σ_ε)∇ε_d) + ε(ε_d/k)(C₁P_k − C₂ρε_d)
//!
//! with μ_t = ρC_μk²/ε_d (Pa·s), P_k = μ_t[2(∂u/∂x)² + 2(∂v/∂y)² +
//! (∂u/∂y + ∂v/∂x)²] (W/m³), C_μ = 0.09, C₁ = 1.44, C₂ = 1.92, σ_k = 1.0,
//! σ_ε = 1.3. k in m²/s², ε_d (the dissipation rate) in m²/s³.
//!
//! Wall functions (Launder & Spalding 1974) on the side walls: with
//! u* = C_μ^{1/4}k_P^{1/2} and y* = ρu*y_P/μ, the wall shear is
//! τ_w = ρu*κU_P/ln(Ey*) (κ = 0.41, E = 9.793) when y* > 11.225 and μU_P/y_P
//! below; in the wall-adjacent cells P_k = τ_w u*/(κy_P) and ε_d is fixed to
//! u*³/(κy_P). The bottom wall and a lid keep the laminar wall stress (they
//! are short or absent in a bed; documented in docs/gas.md).
//!
//! Both equations: implicit upwind convection with the step's mass fluxes,
//! implicit diffusion, destruction linearised implicitly (so k, ε_d stay
//! positive), BiCGSTAB (sparse LU fallback). The inlet carries k = 1.5(I·v_in)² and
//! ε_d = C_μ^{3/4}k^{3/2}/ℓ; outlets have zero gradient; walls zero flux.

use super::GasSolver;
use super::boundary::Top;
use super::linsys::{E, N, P, S, W};

// C_MU … Y_STAR_LAM: the standard k–ε and wall-function constants of
// Launder & Spalding (1974), dimensionless (−).

/// C_μ of the standard k–ε model, −.
pub const C_MU: f64 = 0.09;
/// C₁ (C_ε1), −.
pub const C1: f64 = 1.44;
/// C₂ (C_ε2), −.
pub const C2: f64 = 1.92;
/// Turbulent Prandtl number of k, −.
pub const SIGMA_K: f64 = 1.0;
/// Turbulent Prandtl number of ε, −.
pub const SIGMA_E: f64 = 1.3;
/// Von Kármán constant of the wall function, −.
pub const KAPPA: f64 = 0.41;
/// Wall-function roughness constant E (smooth wall), −.
pub const E_WALL: f64 = 9.793;
/// y* above which the log law applies, −.
pub const Y_STAR_LAM: f64 = 11.225;
/// Upper bound of μ_t/μ, − (guards the first steps of a k–ε start).
pub const MAX_VISCOSITY_RATIO: f64 = 1.0e5;
const FLOOR: f64 = 1e-14;
/// Under-relaxation of the k and ε_d updates, − (damps the two-step cycle of
/// the wall-function feedback k → τ_w → U_P → P_k; steady states unchanged).
pub const RELAX: f64 = 0.5;

/// The turbulence model.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Turbulence {
    /// No model: μ_eff = μ.
    Laminar,
    /// Standard k–ε with wall functions; inlet turbulence intensity
    /// `intensity` (dimensionless, e.g. 0.05) and length scale
    /// `length_scale` (m, e.g. 0.07 × hydraulic diameter). The initial field
    /// uses the same values with the largest inlet (or lid) speed.
    KEpsilon { intensity: f64, length_scale: f64 },
}

#[derive(Clone, Copy, PartialEq)]
enum Field {
    K,
    Dissipation,
}

/// k (m²/s²) and ε_d (m²/s³) of a stream of speed `speed` (m/s).
pub(super) fn inflow_turbulence(speed: f64, intensity: f64, length_scale: f64) -> (f64, f64) {
    let k = (1.5 * (intensity * speed).powi(2)).max(FLOOR);
    (k, (C_MU.powf(0.75) * k.powf(1.5) / length_scale).max(FLOOR))
}

impl GasSolver {
    /// Wall conductance per unit wall area, τ_w/U_P (kg/(m²·s)), at
    /// distance `yp` (m) from the wall with turbulent kinetic energy `k`
    /// (m²/s²) next to it: the log-law wall function for k–ε, μ/y_P otherwise.
    pub fn wall_coefficient(&self, k: f64, yp: f64) -> f64 {
        if self.turbulence == Turbulence::Laminar {
            return self.mu / yp;
        }
        let us = C_MU.powf(0.25) * k.max(0.0).sqrt();
        let ystar = self.rho * us * yp / self.mu;
        if ystar > Y_STAR_LAM {
            self.rho * us * KAPPA / (E_WALL * ystar).ln()
        } else {
            self.mu / yp
        }
    }

    /// ε·μ_eff per cell (Pa·s), used by the momentum diffusion.
    pub(super) fn update_viscosity(&mut self) {
        for c in 0..self.emu.len() {
            self.emu[c] = self.eps[c] * (self.mu + self.mu_t[c]);
        }
    }

    /// u at face (i, j) with ghost rows below/above the domain.
    fn u_ghost(&self, i: usize, j: isize) -> f64 {
        let g = self.grid;
        if j < 0 {
            -self.u[g.uf(i, 0)]
        } else if j as usize >= g.ny {
            let inside = self.u[g.uf(i, g.ny - 1)];
            match self.top {
                Top::Lid { velocity } => 2.0 * velocity - inside,
                Top::Outlet { .. } => inside,
            }
        } else {
            self.u[g.uf(i, j as usize)]
        }
    }

    /// v at face (i, j) with ghost columns beyond the side walls.
    fn v_ghost(&self, i: isize, j: usize) -> f64 {
        let g = self.grid;
        if i < 0 {
            -self.v[g.vf(0, j)]
        } else if i as usize >= g.nx {
            -self.v[g.vf(g.nx - 1, j)]
        } else {
            self.v[g.vf(i as usize, j)]
        }
    }

    /// Production P_k (W/m³) per cell and the fixed ε_d of wall cells.
    fn production(&mut self) {
        let g = self.grid;
        let (nx, ny, dx, dy) = (g.nx, g.ny, g.dx, g.dy);
        for j in 0..ny {
            for i in 0..nx {
                let c = g.cell(i, j);
                let dudx = (self.u[g.uf(i + 1, j)] - self.u[g.uf(i, j)]) / dx;
                let dvdy = (self.v[g.vf(i, j + 1)] - self.v[g.vf(i, j)]) / dy;
                let mut shear2 = 0.0;
                for (ci, cj) in [(i, j), (i + 1, j), (i, j + 1), (i + 1, j + 1)] {
                    let dudy =
                        (self.u_ghost(ci, cj as isize) - self.u_ghost(ci, cj as isize - 1)) / dy;
                    let dvdx =
                        (self.v_ghost(ci as isize, cj) - self.v_ghost(ci as isize - 1, cj)) / dx;
                    shear2 += 0.25 * (dudy + dvdx).powi(2);
                }
                self.prod[c] = self.mu_t[c] * (2.0 * dudx * dudx + 2.0 * dvdy * dvdy + shear2);
                self.wall_diss[c] = f64::NAN;
                if i == 0 || i + 1 == nx {
                    let yp = 0.5 * dx;
                    let k = self.k[c].max(FLOOR);
                    let us = C_MU.powf(0.25) * k.sqrt();
                    let up = 0.5 * (self.v[g.vf(i, j)] + self.v[g.vf(i, j + 1)]);
                    let tau = self.wall_coefficient(k, yp) * up.abs();
                    self.prod[c] = tau * us / (KAPPA * yp);
                    self.wall_diss[c] = us.powi(3) / (KAPPA * yp);
                }
            }
        }
    }

    /// Assembles and solves one transport equation (k or ε_d).
    fn transport(&mut self, field: Field) -> Result<(), String> {
        let g = self.grid;
        let (nx, ny, dx, dy) = (g.nx, g.ny, g.dx, g.dy);
        let (rho, dt, vol) = (self.rho, self.dt, dx * dy);
        let sigma = if field == Field::K { SIGMA_K } else { SIGMA_E };
        for c in 0..g.n_cells() {
            self.gamma[c] = self.eps[c] * (self.mu + self.mu_t[c] / sigma);
        }
        let (old, inlet) = match field {
            Field::K => (&self.k, &self.k_in),
            Field::Dissipation => (&self.diss, &self.diss_in),
        };
        let gm = &self.gamma;
        for j in 0..ny {
            for i in 0..nx {
                let c = g.cell(i, j);
                let mut a = [0.0; 5];
                let mut b = 0.0;
                if field == Field::Dissipation && self.wall_diss[c].is_finite() {
                    a[P] = 1.0;
                    self.st_c.set_row(c, a);
                    self.rhs_c[c] = self.wall_diss[c];
                    continue;
                }
                let face = |fo: f64, d: f64, slot: usize, a: &mut [f64; 5]| {
                    a[P] += d + fo.max(0.0);
                    a[slot] = d + (-fo).max(0.0);
                };
                if i + 1 < nx {
                    let d = 0.5 * (gm[c] + gm[g.cell(i + 1, j)]) * dy / dx;
                    face(self.gu[g.uf(i + 1, j)] * dy, d, E, &mut a);
                }
                if i > 0 {
                    let d = 0.5 * (gm[c] + gm[g.cell(i - 1, j)]) * dy / dx;
                    face(-self.gu[g.uf(i, j)] * dy, d, W, &mut a);
                }
                if j + 1 < ny {
                    let d = 0.5 * (gm[c] + gm[g.cell(i, j + 1)]) * dx / dy;
                    face(self.gv[g.vf(i, j + 1)] * dx, d, N, &mut a);
                } else if let Top::Outlet { .. } = self.top {
                    let fo = self.gv[g.vf(i, ny)] * dx;
                    a[P] += fo.max(0.0);
                    b -= fo.min(0.0) * old[c];
                }
                if j > 0 {
                    let d = 0.5 * (gm[c] + gm[g.cell(i, j - 1)]) * dx / dy;
                    face(-self.gv[g.vf(i, j)] * dx, d, S, &mut a);
                } else if self.gv[g.vf(i, 0)] > 0.0 {
                    let fin = self.gv[g.vf(i, 0)] * dx;
                    let d = gm[c] * dx / (0.5 * dy);
                    a[P] += d;
                    b += (d + fin) * inlet[i];
                }
                let e = self.eps[c];
                let rate = self.diss[c] / self.k[c].max(FLOOR);
                a[P] += rho * e * vol / dt;
                b += rho * e * old[c] * vol / dt;
                match field {
                    Field::K => {
                        a[P] += rho * e * rate * vol;
                        b += e * self.prod[c] * vol;
                    }
                    Field::Dissipation => {
                        a[P] += C2 * rho * e * rate * vol;
                        b += C1 * e * self.prod[c] * rate * vol;
                    }
                }
                self.st_c.set_row(c, a);
                self.rhs_c[c] = b;
            }
        }
        let target = match field {
            Field::K => &mut self.k,
            Field::Dissipation => &mut self.diss,
        };
        self.solve_c.guess_mut().copy_from_slice(target);
        self.solve_c.solve(&self.st_c, &mut self.rhs_c)?;
        for (t, x) in target.iter_mut().zip(&self.rhs_c) {
            *t = (*t + RELAX * (x - *t)).max(FLOOR);
        }
        Ok(())
    }

    /// The turbulence stage of a step: production, k, ε_d, then μ_t and
    /// μ_eff for the next step. Does nothing for [`Turbulence::Laminar`].
    pub(super) fn solve_turbulence(&mut self) -> Result<(), String> {
        if self.turbulence == Turbulence::Laminar {
            return Ok(());
        }
        self.production();
        self.transport(Field::K)?;
        self.transport(Field::Dissipation)?;
        for c in 0..self.mu_t.len() {
            let mt = self.rho * C_MU * self.k[c] * self.k[c] / self.diss[c];
            self.mu_t[c] = mt.min(MAX_VISCOSITY_RATIO * self.mu);
        }
        self.update_viscosity();
        Ok(())
    }
}
