//! Momentum predictor: the u and v equations, implicit in time.
//!
//! Each MAC face carries a control volume `dx × dy` (per unit depth)
//! centred on it. The volume-averaged momentum balance (issue 3; Anderson &
//! Jackson 1967, model B of Gidaspow 1994, ch. 2)
//!
//! ∂(ερu)/∂t + ∇·(ερuu) = −ε∇p + ∇·(εμ∇u) − S_p − βu + ερg
//!
//! is integrated over it with backward Euler:
//!
//! * time: `ρ(ε^{n+1}u^{n+1} − ε^n u^n)/Δt`;
//! * convection: mass fluxes lagged from step n (Picard linearisation),
//!   implicit first-order upwind plus a deferred correction to central
//!   differences evaluated at step n (Khosla & Rubin 1974; Ferziger & Perić,
//!   *Computational Methods for Fluid Dynamics*, 3rd ed., §5.6). At a steady
//!   state the result is the second-order central scheme, while the matrix
//!   stays an M-matrix for any cell Péclet number;
//! * diffusion: central, fully implicit, conductance `εμ_eff A/δ` with
//!   μ_eff = μ + μ_t ([`super::turbulence`]), δ halved at walls (the wall
//!   value sits on the boundary); with k–ε the side walls use the wall
//!   function of [`GasSolver::wall_coefficient`];
//! * pressure: `−ε_f (p_E − p_W)·A` with p from step n (incremental
//!   projection, see [`super::pressure`]);
//! * the particle reaction: `−S_p` explicit, `−βu` implicit (drag
//!   `β(v_p − u)` is `S_p = −βv_p` plus the implicit part).
//!
//! Each component is a five-point system solved by Jacobi-preconditioned
//! BiCGSTAB warm-started from the last step's field, with faer's sparse LU
//! (symbolic factorisation reused) as the fallback when it does not converge.

use super::GasSolver;
use super::boundary::Top;
use super::linsys::{E, N, P, S, W};

/// One interior face of a control volume with outward mass flow `fo`
/// (kg/(m·s), per unit depth) and diffusive conductance `d` (kg/(m·s)):
/// upwind implicit, central–upwind difference deferred to the right side.
#[inline]
fn interior(fo: f64, d: f64, up: f64, un: f64, a: &mut [f64; 5], slot: usize, b: &mut f64) {
    a[P] += d + fo.max(0.0);
    a[slot] = d + (-fo).max(0.0);
    let upwind = if fo > 0.0 { up } else { un };
    *b -= fo * (0.5 * (up + un) - upwind);
}

/// A boundary face with a known velocity `ub` (m/s).
#[inline]
fn dirichlet(fo: f64, d: f64, ub: f64, a: &mut [f64; 5], b: &mut f64) {
    a[P] += d + fo.max(0.0);
    *b += (d + (-fo).max(0.0)) * ub;
}

/// An outlet face: zero normal gradient, the face value is the node value;
/// backflow (fo < 0) is lagged so the diagonal stays dominant.
#[inline]
fn zero_gradient(fo: f64, up: f64, a: &mut [f64; 5], b: &mut f64) {
    a[P] += fo.max(0.0);
    *b -= fo.min(0.0) * up;
}

impl GasSolver {
    /// Lagged face mass fluxes `ερu`, `ερv` (kg/(m²·s)) from step n.
    pub(super) fn mass_fluxes(&mut self) {
        let rho = self.rho;
        for (g, (e, u)) in self.gu.iter_mut().zip(self.eps_u.iter().zip(&self.u)) {
            *g = rho * e * u;
        }
        for (g, (e, v)) in self.gv.iter_mut().zip(self.eps_v.iter().zip(&self.v)) {
            *g = rho * e * v;
        }
    }

    /// Solves the x-momentum predictor for the interior u faces into `u`.
    pub(super) fn predict_u(&mut self) -> Result<(), String> {
        let g = self.grid;
        let (nx, ny, dx, dy) = (g.nx, g.ny, g.dx, g.dy);
        let (rho, dt, vol) = (self.rho, self.dt, dx * dy);
        let em = &self.emu;
        let (gu, gv, uo) = (&self.gu, &self.gv, &self.u_old);
        for j in 0..ny {
            for i in 1..nx {
                let f = g.uf(i, j);
                let k = j * (nx - 1) + (i - 1);
                let up = uo[f];
                let mut a = [0.0; 5];
                let mut b = 0.0;
                let (mw, me) = (em[g.cell(i - 1, j)], em[g.cell(i, j)]);
                let m_edge = 0.5 * (mw + me);
                // East face (centre of cell i).
                let fo = 0.5 * (gu[f] + gu[g.uf(i + 1, j)]) * dy;
                let d = me * dy / dx;
                if i + 1 < nx {
                    interior(fo, d, up, uo[g.uf(i + 1, j)], &mut a, E, &mut b);
                } else {
                    dirichlet(fo, d, 0.0, &mut a, &mut b);
                }
                // West face (centre of cell i − 1).
                let fo = -0.5 * (gu[g.uf(i - 1, j)] + gu[f]) * dy;
                let d = mw * dy / dx;
                if i > 1 {
                    interior(fo, d, up, uo[g.uf(i - 1, j)], &mut a, W, &mut b);
                } else {
                    dirichlet(fo, d, 0.0, &mut a, &mut b);
                }
                // North face (corner i, j + 1).
                let fo = 0.5 * (gv[g.vf(i - 1, j + 1)] + gv[g.vf(i, j + 1)]) * dx;
                if j + 1 < ny {
                    let mc = 0.25 * (mw + me + em[g.cell(i - 1, j + 1)] + em[g.cell(i, j + 1)]);
                    let d = mc * dx / dy;
                    interior(fo, d, up, uo[g.uf(i, j + 1)], &mut a, N, &mut b);
                } else {
                    match self.top {
                        Top::Lid { velocity } => {
                            let d = m_edge * dx / (0.5 * dy);
                            dirichlet(fo, d, velocity, &mut a, &mut b);
                        }
                        Top::Outlet { .. } => zero_gradient(fo, up, &mut a, &mut b),
                    }
                }
                // South face (corner i, j).
                let fo = -0.5 * (gv[g.vf(i - 1, j)] + gv[g.vf(i, j)]) * dx;
                if j > 0 {
                    let mc = 0.25 * (mw + me + em[g.cell(i - 1, j - 1)] + em[g.cell(i, j - 1)]);
                    let d = mc * dx / dy;
                    interior(fo, d, up, uo[g.uf(i, j - 1)], &mut a, S, &mut b);
                } else {
                    // Bottom wall or inlet: no tangential velocity.
                    let d = m_edge * dx / (0.5 * dy);
                    dirichlet(fo, d, 0.0, &mut a, &mut b);
                }
                let ef = self.eps_u[f];
                a[P] += rho * ef * vol / dt + self.beta_u[f] * vol;
                b += rho * self.eps_u_old[f] * up * vol / dt;
                b -= ef * (self.p[g.cell(i, j)] - self.p[g.cell(i - 1, j)]) * dy;
                b += (ef * rho * self.gravity[0] - self.src_u[f]) * vol;
                self.st_u.set_row(k, a);
                self.rhs_u[k] = b;
            }
        }
        let guess = self.solve_u.guess_mut();
        for j in 0..ny {
            for i in 1..nx {
                guess[j * (nx - 1) + (i - 1)] = self.u[g.uf(i, j)];
            }
        }
        self.solve_u.solve(&self.st_u, &mut self.rhs_u)?;
        for j in 0..ny {
            for i in 1..nx {
                self.u[g.uf(i, j)] = self.rhs_u[j * (nx - 1) + (i - 1)];
            }
        }
        Ok(())
    }

    /// Solves the y-momentum predictor for the interior v faces into `v`,
    /// then extrapolates the outlet faces (zero normal gradient).
    pub(super) fn predict_v(&mut self) -> Result<(), String> {
        let g = self.grid;
        let (nx, ny, dx, dy) = (g.nx, g.ny, g.dx, g.dy);
        let (rho, dt, vol) = (self.rho, self.dt, dx * dy);
        let (eps, em) = (&self.eps, &self.emu);
        let (gu, gv, vo) = (&self.gu, &self.gv, &self.v_old);
        for j in 1..ny {
            for i in 0..nx {
                let f = g.vf(i, j);
                let k = (j - 1) * nx + i;
                let vp = vo[f];
                let mut a = [0.0; 5];
                let mut b = 0.0;
                let (ms, mn) = (em[g.cell(i, j - 1)], em[g.cell(i, j)]);
                let e_edge = 0.5 * (eps[g.cell(i, j - 1)] + eps[g.cell(i, j)]);
                // Side-wall conductance per unit area (wall function or μ/δ).
                let wall = |ii: usize| {
                    let kw = 0.5 * (self.k[g.cell(ii, j - 1)] + self.k[g.cell(ii, j)]);
                    e_edge * self.wall_coefficient(kw, 0.5 * dx)
                };
                // East face (corner i + 1, j).
                let fo = 0.5 * (gu[g.uf(i + 1, j - 1)] + gu[g.uf(i + 1, j)]) * dy;
                if i + 1 < nx {
                    let mc = 0.25 * (ms + mn + em[g.cell(i + 1, j - 1)] + em[g.cell(i + 1, j)]);
                    let d = mc * dy / dx;
                    interior(fo, d, vp, vo[g.vf(i + 1, j)], &mut a, E, &mut b);
                } else {
                    dirichlet(fo, wall(i) * dy, 0.0, &mut a, &mut b);
                }
                // West face (corner i, j).
                let fo = -0.5 * (gu[g.uf(i, j - 1)] + gu[g.uf(i, j)]) * dy;
                if i > 0 {
                    let mc = 0.25 * (ms + mn + em[g.cell(i - 1, j - 1)] + em[g.cell(i - 1, j)]);
                    let d = mc * dy / dx;
                    interior(fo, d, vp, vo[g.vf(i - 1, j)], &mut a, W, &mut b);
                } else {
                    dirichlet(fo, wall(i) * dy, 0.0, &mut a, &mut b);
                }
                // North face (centre of cell j).
                let fo = 0.5 * (gv[f] + gv[g.vf(i, j + 1)]) * dx;
                let d = mn * dx / dy;
                if j + 1 < ny {
                    interior(fo, d, vp, vo[g.vf(i, j + 1)], &mut a, N, &mut b);
                } else {
                    // Top face: lid (v = 0) or outlet (value from step n).
                    dirichlet(fo, d, vo[g.vf(i, ny)], &mut a, &mut b);
                }
                // South face (centre of cell j − 1).
                let fo = -0.5 * (gv[g.vf(i, j - 1)] + gv[f]) * dx;
                let d = ms * dx / dy;
                if j > 1 {
                    interior(fo, d, vp, vo[g.vf(i, j - 1)], &mut a, S, &mut b);
                } else {
                    // Bottom face: the inlet velocity (0 on walls).
                    dirichlet(fo, d, vo[g.vf(i, 0)], &mut a, &mut b);
                }
                let ef = self.eps_v[f];
                a[P] += rho * ef * vol / dt + self.beta_v[f] * vol;
                b += rho * self.eps_v_old[f] * vp * vol / dt;
                b -= ef * (self.p[g.cell(i, j)] - self.p[g.cell(i, j - 1)]) * dx;
                b += (ef * rho * self.gravity[1] - self.src_v[f]) * vol;
                self.st_v.set_row(k, a);
                self.rhs_v[k] = b;
            }
        }
        let guess = self.solve_v.guess_mut();
        for j in 1..ny {
            for i in 0..nx {
                guess[(j - 1) * nx + i] = self.v[g.vf(i, j)];
            }
        }
        self.solve_v.solve(&self.st_v, &mut self.rhs_v)?;
        for j in 1..ny {
            for i in 0..nx {
                self.v[g.vf(i, j)] = self.rhs_v[(j - 1) * nx + i];
            }
        }
        if let Top::Outlet { .. } = self.top {
            for i in 0..nx {
                self.v[g.vf(i, ny)] = self.v[g.vf(i, ny - 1)];
            }
        }
        Ok(())
    }
}
