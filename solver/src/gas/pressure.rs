//! Pressure correction: the projection step of the fractional-step method.
//!
//! With the predicted face velocities `u*` (solved with the pressure of
//! step n), the end-of-step velocities are
//!
//! u_f^{n+1} = u*_f − (ε_f / a_f) ∂φ/∂n,  a_f = ε_f ρ/Δt + β_f  (kg/(m³·s)),
//!
//! and `p^{n+1} = p^n + φ` (incremental pressure correction, van Kan 1986;
//! Guermond, Minev & Shen 2006). Requiring the volume-averaged continuity
//! equation ∂ε/∂t + ∇·(εu^{n+1}) = 0 cell by cell gives the variable-
//! coefficient Poisson equation
//!
//! Σ_f (ε_f² A_f / (a_f δ_f)) (φ_P − φ_nb) = −[Σ_f ε_f u*_f A_f + (ε^{n+1} − ε^n) V/Δt],
//!
//! a symmetric positive definite five-point system (Neumann on walls and the
//! inlet, φ = 0 on the outlet face). A closed domain (lid) is made definite
//! by a Dirichlet tie `φ = 0` on the first cell, which does not change the
//! solution because the system is compatible. It is solved by faer's sparse
//! Cholesky, refactored only when ε, β or Δt change (the pattern and its
//! symbolic factorisation are reused always). Putting β into `a_f` keeps the
//! correction consistent when the drag dominates (a SIMPLEC-like weight), so
//! the coupled solver can apply the particle reaction semi-implicitly.

use super::GasSolver;
use super::boundary::Top;
use super::linsys::{E, N, P, S, W};

impl GasSolver {
    /// Net volumetric outflow of cell `(i, j)` per unit depth (m²/s),
    /// including the porosity change `(ε^{n+1} − ε^n)·V/Δt`.
    pub(super) fn cell_outflow(&self, i: usize, j: usize) -> f64 {
        let g = self.grid;
        let (eu, ev, u, v) = (&self.eps_u, &self.eps_v, &self.u, &self.v);
        let c = g.cell(i, j);
        let (fe, fw) = (g.uf(i + 1, j), g.uf(i, j));
        let (fnn, fs) = (g.vf(i, j + 1), g.vf(i, j));
        (eu[fe] * u[fe] - eu[fw] * u[fw]) * g.dy
            + (ev[fnn] * v[fnn] - ev[fs] * v[fs]) * g.dx
            + (self.eps[c] - self.eps_old[c]) * g.dx * g.dy / self.dt
    }

    /// Assembles and solves the pressure correction, then corrects the face
    /// velocities and the pressure. Returns whether the Cholesky factor was
    /// recomputed.
    pub(super) fn project(&mut self) -> Result<bool, String> {
        let g = self.grid;
        let (nx, ny, dx, dy) = (g.nx, g.ny, g.dx, g.dy);
        let (rho, dt) = (self.rho, self.dt);
        let outlet = matches!(self.top, Top::Outlet { .. });
        // Correction weights ε_f/a_f (m³·s/kg) on every face.
        for (w, (e, b)) in self.wu.iter_mut().zip(self.eps_u.iter().zip(&self.beta_u)) {
            *w = e / (e * rho / dt + b);
        }
        for (w, (e, b)) in self.wv.iter_mut().zip(self.eps_v.iter().zip(&self.beta_v)) {
            *w = e / (e * rho / dt + b);
        }
        for j in 0..ny {
            for i in 0..nx {
                let k = g.cell(i, j);
                let mut a = [0.0; 5];
                if i > 0 {
                    let f = g.uf(i, j);
                    a[W] = self.eps_u[f] * self.wu[f] * dy / dx;
                }
                if i + 1 < nx {
                    let f = g.uf(i + 1, j);
                    a[E] = self.eps_u[f] * self.wu[f] * dy / dx;
                }
                if j > 0 {
                    let f = g.vf(i, j);
                    a[S] = self.eps_v[f] * self.wv[f] * dx / dy;
                }
                if j + 1 < ny {
                    let f = g.vf(i, j + 1);
                    a[N] = self.eps_v[f] * self.wv[f] * dx / dy;
                }
                a[P] = a[W] + a[E] + a[S] + a[N];
                if outlet && j + 1 == ny {
                    let f = g.vf(i, ny);
                    a[P] += self.eps_v[f] * self.wv[f] * dx / (0.5 * dy);
                }
                if !outlet && k == 0 {
                    // Closed domain: tie φ to zero in cell 0; the system is
                    // compatible, so the tie leaves every other row exact.
                    a[P] *= 2.0;
                }
                self.st_p.set_row(k, a);
                self.phi[k] = -self.cell_outflow(i, j);
            }
        }
        let before = self.llt_p.factorizations;
        self.llt_p.refactor_if_changed(&self.st_p)?;
        self.llt_p.solve(&mut self.phi);
        // Correct velocities and pressure.
        for j in 0..ny {
            for i in 1..nx {
                let f = g.uf(i, j);
                self.u[f] -=
                    self.wu[f] * (self.phi[g.cell(i, j)] - self.phi[g.cell(i - 1, j)]) / dx;
            }
        }
        for j in 1..ny {
            for i in 0..nx {
                let f = g.vf(i, j);
                self.v[f] -=
                    self.wv[f] * (self.phi[g.cell(i, j)] - self.phi[g.cell(i, j - 1)]) / dy;
            }
        }
        if outlet {
            for i in 0..nx {
                let f = g.vf(i, ny);
                self.v[f] -= self.wv[f] * (0.0 - self.phi[g.cell(i, ny - 1)]) / (0.5 * dy);
            }
        }
        for (p, phi) in self.p.iter_mut().zip(&self.phi) {
            *p += phi;
        }
        Ok(self.llt_p.factorizations != before)
    }
}
