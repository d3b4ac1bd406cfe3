//! Contact laws: the force one contact exerts, given overlap, normal and
//! relative velocity. A law is one small piece behind [`ContactModel`].

use nalgebra::Vector3;

/// Damping ratio ζ of a linear spring–dashpot that rebounds with restitution
/// `e` (−): ζ = −ln e / √(π² + ln² e) (e.g. Tsuji et al. 1992; Schäfer et al. 1996).
pub fn damping_ratio(e: f64) -> f64 {
    let ln_e = e.ln();
    -ln_e / (std::f64::consts::PI.powi(2) + ln_e * ln_e).sqrt()
}

/// Contact duration of the damped linear spring, s:
/// t_c = π / √(k/m_eff − (η/2m_eff)²) = π / (ω₀√(1−ζ²)), ω₀ = √(k/m_eff).
pub fn contact_time(k: f64, m_eff: f64, e: f64) -> f64 {
    let zeta = damping_ratio(e);
    std::f64::consts::PI / ((k / m_eff).sqrt() * (1.0 - zeta * zeta).sqrt())
}

/// Parameters of one kind of contact (a species pair or a species–wall pair).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PairParams {
    /// Normal stiffness k_n, N/m.
    pub kn: f64,
    /// Normal damping coefficient η_n = 2ζ√(m_eff k_n), kg/s.
    pub eta_n: f64,
    /// Tangential stiffness k_t, N/m.
    pub kt: f64,
    /// Tangential damping coefficient η_t = 2ζ√(m_eff k_t), kg/s.
    pub eta_t: f64,
    /// Coulomb friction coefficient μ, −.
    pub mu: f64,
    /// Contact duration of this pair, s.
    pub contact_time: f64,
}

impl PairParams {
    /// Parameters for normal stiffness `kn` (N/m), tangential ratio `kt/kn`,
    /// restitution `e`, friction `mu` and effective mass `m_eff` (kg).
    pub fn new(kn: f64, kt_ratio: f64, e: f64, mu: f64, m_eff: f64) -> PairParams {
        let zeta = damping_ratio(e);
        let kt = kt_ratio * kn;
        PairParams {
            kn,
            eta_n: 2.0 * zeta * (m_eff * kn).sqrt(),
            kt,
            eta_t: 2.0 * zeta * (m_eff * kt).sqrt(),
            mu,
            contact_time: contact_time(kn, m_eff, e),
        }
    }
}

/// The force of one contact on body *i*.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ContactForce {
    /// Total contact force on body *i*, N.
    pub force: Vector3<f64>,
    /// Its tangential part, N (the torque on *i* is `r_i n × tangential`).
    pub tangential: Vector3<f64>,
}

/// Contacts handled side by side by [`ContactModel::force_lanes`].
pub const LANES: usize = 4;

/// [`LANES`] contacts in struct-of-arrays form: lane `l` of every array is
/// one contact (the arguments and results of [`ContactModel::force`]).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct ContactLanes {
    /// Pair parameters of each lane (see [`PairParams`]).
    pub kn: [f64; LANES],
    pub eta_n: [f64; LANES],
    pub kt: [f64; LANES],
    pub eta_t: [f64; LANES],
    pub mu: [f64; LANES],
    /// Overlap, m.
    pub overlap: [f64; LANES],
    /// Unit normal from *i* to *j*, by component.
    pub normal: [[f64; LANES]; 3],
    /// Velocity of *i*'s contact point relative to *j*'s, m/s.
    pub v_rel: [[f64; LANES]; 3],
    /// Tangential spring, m: read, and updated in place.
    pub spring: [[f64; LANES]; 3],
    /// Result: total contact force on *i*, N.
    pub force: [[f64; LANES]; 3],
    /// Result: its tangential part, N.
    pub tangential: [[f64; LANES]; 3],
}

impl ContactLanes {
    /// Every lane with the parameters `p`, the rest zero.
    #[inline(always)]
    pub fn with_params(p: &PairParams) -> ContactLanes {
        ContactLanes {
            kn: [p.kn; LANES],
            eta_n: [p.eta_n; LANES],
            kt: [p.kt; LANES],
            eta_t: [p.eta_t; LANES],
            mu: [p.mu; LANES],
            ..ContactLanes::default()
        }
    }

    /// Sets the pair parameters of lane `l`.
    #[inline(always)]
    pub fn set_params(&mut self, l: usize, p: &PairParams) {
        self.kn[l] = p.kn;
        self.eta_n[l] = p.eta_n;
        self.kt[l] = p.kt;
        self.eta_t[l] = p.eta_t;
        self.mu[l] = p.mu;
    }
}

/// A contact law. `normal` points from body *i* to body *j*; `v_rel` is the
/// velocity of *i*'s contact point relative to *j*'s, m/s; `overlap` > 0, m;
/// `spring` is the pair's tangential displacement history, m, updated in place.
pub trait ContactModel: Send + Sync {
    fn force(
        &self,
        p: &PairParams,
        overlap: f64,
        normal: &Vector3<f64>,
        v_rel: &Vector3<f64>,
        spring: &mut Vector3<f64>,
        dt: f64,
    ) -> ContactForce;

    /// [`ContactModel::force`] for [`LANES`] contacts at once (the pair loop
    /// calls this). The default runs `force` lane by lane; a law may
    /// override it with the same arithmetic written across lanes.
    #[inline(always)]
    fn force_lanes(&self, c: &mut ContactLanes, dt: f64) {
        for l in 0..LANES {
            let p = PairParams {
                kn: c.kn[l],
                eta_n: c.eta_n[l],
                kt: c.kt[l],
                eta_t: c.eta_t[l],
                mu: c.mu[l],
                contact_time: 0.0,
            };
            let v = |a: &[[f64; LANES]; 3]| Vector3::new(a[0][l], a[1][l], a[2][l]);
            let mut spring = v(&c.spring);
            let f = self.force(
                &p,
                c.overlap[l],
                &v(&c.normal),
                &v(&c.v_rel),
                &mut spring,
                dt,
            );
            for a in 0..3 {
                c.spring[a][l] = spring[a];
                c.force[a][l] = f.force[a];
                c.tangential[a][l] = f.tangential[a];
            }
        }
    }
}

/// Linear spring–dashpot normal force with a Cundall–Strack tangential spring
/// and Coulomb limit (Cundall & Strack 1979; Tsuji et al. 1992 with linear springs):
///
/// F_n = −(k_n δ + η_n v_n) n; δ_t ← δ_t + v_t dt projected on the tangent plane;
/// F_t = −k_t δ_t − η_t v_t, capped at μ|F_n| with the spring rescaled to the cap.
///
/// The normal force is not clipped at zero, so an isolated collision rebounds
/// with exactly the set restitution (the classical analytical result).
#[derive(Debug, Clone, Copy, Default)]
pub struct LinearSpringDashpot;

impl ContactModel for LinearSpringDashpot {
    #[inline(always)]
    fn force(
        &self,
        p: &PairParams,
        overlap: f64,
        n: &Vector3<f64>,
        v_rel: &Vector3<f64>,
        spring: &mut Vector3<f64>,
        dt: f64,
    ) -> ContactForce {
        let vn = v_rel.dot(n);
        let fn_mag = p.kn * overlap + p.eta_n * vn;
        let vt = v_rel - n * vn;
        // Rotate the history into the current tangent plane, then add this step's slip.
        let mut s = *spring - n * spring.dot(n);
        s += vt * dt;
        let mut ft = -(s * p.kt) - vt * p.eta_t;
        let limit = p.mu * fn_mag.max(0.0);
        let ft2 = ft.norm_squared();
        if ft2 > limit * limit {
            if ft2 > 0.0 {
                ft *= limit / ft2.sqrt();
            }
            if p.kt > 0.0 {
                s = -ft / p.kt;
            }
        }
        *spring = s;
        ContactForce {
            force: ft - n * fn_mag,
            tangential: ft,
        }
    }

    /// The same law across lanes, the Coulomb cap as a select instead of a
    /// branch (a scale of exactly 1 where the cap is not reached), so the
    /// compiler keeps all lanes in one vector register per quantity.
    #[inline(always)]
    fn force_lanes(&self, c: &mut ContactLanes, dt: f64) {
        let [nx, ny, nz] = c.normal;
        let [vx, vy, vz] = c.v_rel;
        let [sx, sy, sz] = c.spring;
        let mut fn_mag = [0.0; LANES];
        let mut ft = [[0.0; LANES]; 3];
        let mut s = [[0.0; LANES]; 3];
        let mut ft2 = [0.0; LANES];
        let mut limit = [0.0; LANES];
        for l in 0..LANES {
            // v_n = v_rel · n; F_n = k_n δ + η_n v_n (magnitude along −n).
            let vn = vx[l] * nx[l] + vy[l] * ny[l] + vz[l] * nz[l];
            fn_mag[l] = c.kn[l] * c.overlap[l] + c.eta_n[l] * vn;
            // v_t = v_rel − v_n n.
            let t = [vx[l] - nx[l] * vn, vy[l] - ny[l] * vn, vz[l] - nz[l] * vn];
            // δ_t rotated into the tangent plane, plus v_t dt.
            let sn = sx[l] * nx[l] + sy[l] * ny[l] + sz[l] * nz[l];
            s[0][l] = sx[l] - nx[l] * sn + t[0] * dt;
            s[1][l] = sy[l] - ny[l] * sn + t[1] * dt;
            s[2][l] = sz[l] - nz[l] * sn + t[2] * dt;
            // F_t = −k_t δ_t − η_t v_t.
            for a in 0..3 {
                ft[a][l] = -(s[a][l] * c.kt[l]) - t[a] * c.eta_t[l];
            }
            limit[l] = c.mu[l] * fn_mag[l].max(0.0);
            ft2[l] = ft[0][l] * ft[0][l] + ft[1][l] * ft[1][l] + ft[2][l] * ft[2][l];
        }
        // The Coulomb cap |F_t| ≤ μ max(F_n, 0), with the spring reset to
        // −F_t/k_t: sliding contacts are the exception in a dense bed, so
        // its divisions run only for a group that has one.
        let capped: [bool; LANES] = std::array::from_fn(|l| ft2[l] > limit[l] * limit[l]);
        if capped.iter().any(|&x| x) {
            for l in 0..LANES {
                let scale = if capped[l] && ft2[l] > 0.0 {
                    limit[l] / ft2[l].sqrt()
                } else {
                    1.0
                };
                let reset = capped[l] && c.kt[l] > 0.0;
                for a in 0..3 {
                    ft[a][l] *= scale;
                    if reset {
                        s[a][l] = -ft[a][l] / c.kt[l];
                    }
                }
            }
        }
        for a in 0..3 {
            c.spring[a] = s[a];
            c.tangential[a] = ft[a];
            c.force[a] = std::array::from_fn(|l| ft[a][l] - c.normal[a][l] * fn_mag[l]);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A law that only has the scalar `force` (so the default lanes apply).
    struct Scalar;

    impl ContactModel for Scalar {
        fn force(
            &self,
            p: &PairParams,
            overlap: f64,
            n: &Vector3<f64>,
            v_rel: &Vector3<f64>,
            spring: &mut Vector3<f64>,
            dt: f64,
        ) -> ContactForce {
            LinearSpringDashpot.force(p, overlap, n, v_rel, spring, dt)
        }
    }

    /// The lane-wise law agrees with the scalar one to round-off, in the
    /// sliding (capped) and the sticking regime.
    #[test]
    fn lanes_match_the_scalar_law() {
        let p = PairParams::new(5000.0, 2.0 / 7.0, 0.9, 0.3, 1e-5);
        let mut c = ContactLanes::default();
        for l in 0..LANES {
            c.set_params(l, &p);
            let t = l as f64;
            c.overlap[l] = 1e-5 * (1.0 + t);
            let n = Vector3::new(0.3 + 0.1 * t, -0.5, 0.7 - 0.2 * t).normalize();
            for a in 0..3 {
                c.normal[a][l] = n[a];
                c.v_rel[a][l] = [0.01, -0.2 * t, 0.05][a];
                c.spring[a][l] = [1e-6, 2e-6 * t, -3e-5 * (t - 1.5)][a];
            }
        }
        let mut lanes = c;
        LinearSpringDashpot.force_lanes(&mut lanes, 1e-5);
        let mut scalar = c;
        Scalar.force_lanes(&mut scalar, 1e-5);
        let close = |a: &[[f64; LANES]; 3], b: &[[f64; LANES]; 3]| {
            for l in 0..LANES {
                for k in 0..3 {
                    let scale = a[0][l].abs() + a[1][l].abs() + a[2][l].abs();
                    assert!((a[k][l] - b[k][l]).abs() <= 1e-14 * scale, "{a:?} vs {b:?}");
                }
            }
        };
        // Both regimes occur among the lanes: |F_t| = μ F_n (sliding) and below.
        let sliding = (0..LANES)
            .filter(|&l| {
                let ft = Vector3::new(
                    lanes.tangential[0][l],
                    lanes.tangential[1][l],
                    lanes.tangential[2][l],
                );
                let fn_mag = -(0..3)
                    .map(|a| (lanes.force[a][l] - lanes.tangential[a][l]) * c.normal[a][l])
                    .sum::<f64>();
                (ft.norm() - p.mu * fn_mag).abs() < 1e-9 * ft.norm()
            })
            .count();
        assert!(
            sliding > 0 && sliding < LANES,
            "{sliding} of {LANES} lanes slide"
        );
        close(&lanes.force, &scalar.force);
        close(&lanes.tangential, &scalar.tangential);
        close(&lanes.spring, &scalar.spring);
    }
}
