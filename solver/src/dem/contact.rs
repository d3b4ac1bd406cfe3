//! Contact laws: the force one contact exerts, given overlap, normal and
//! relative velocity. A law is one small piece behind [`ContactModel`].

use nalgebra::Vector3;
use wide::f64x4;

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

/// One quantity of [`LANES`] contacts (one AVX register on x86-64-v3).
pub type Lanes = f64x4;

/// The pair parameters of [`LANES`] contacts (see [`PairParams`]).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct LaneParams {
    /// k_n, N/m.
    pub kn: Lanes,
    /// η_n, kg/s.
    pub eta_n: Lanes,
    /// k_t, N/m.
    pub kt: Lanes,
    /// η_t, kg/s.
    pub eta_t: Lanes,
    /// μ, −.
    pub mu: Lanes,
}

impl LaneParams {
    /// Every lane with the parameters `p`.
    #[inline(always)]
    pub fn uniform(p: &PairParams) -> LaneParams {
        LaneParams {
            kn: Lanes::splat(p.kn),
            eta_n: Lanes::splat(p.eta_n),
            kt: Lanes::splat(p.kt),
            eta_t: Lanes::splat(p.eta_t),
            mu: Lanes::splat(p.mu),
        }
    }

    /// Lane `l` with the parameters `p[l]`.
    #[inline(always)]
    pub fn per_lane(p: [&PairParams; LANES]) -> LaneParams {
        let lanes = |f: fn(&PairParams) -> f64| Lanes::new(std::array::from_fn(|l| f(p[l])));
        LaneParams {
            kn: lanes(|p| p.kn),
            eta_n: lanes(|p| p.eta_n),
            kt: lanes(|p| p.kt),
            eta_t: lanes(|p| p.eta_t),
            mu: lanes(|p| p.mu),
        }
    }
}

/// [`LANES`] contacts in struct-of-arrays form: lane `l` of every vector is
/// one contact (the arguments and results of [`ContactModel::force`]).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct ContactLanes {
    /// Pair parameters of each lane.
    pub params: LaneParams,
    /// Overlap, m.
    pub overlap: Lanes,
    /// Unit normal from *i* to *j*, by component.
    pub normal: [Lanes; 3],
    /// Velocity of *i*'s contact point relative to *j*'s, m/s.
    pub v_rel: [Lanes; 3],
    /// Tangential spring, m: read, and updated in place.
    pub spring: [Lanes; 3],
    /// Result: total contact force on *i*, N.
    pub force: [Lanes; 3],
    /// Result: its tangential part, N.
    pub tangential: [Lanes; 3],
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
        let at = |x: &Lanes, l: usize| x.as_array()[l];
        let v = |a: &[Lanes; 3], l: usize| Vector3::new(at(&a[0], l), at(&a[1], l), at(&a[2], l));
        for l in 0..LANES {
            let p = PairParams {
                kn: at(&c.params.kn, l),
                eta_n: at(&c.params.eta_n, l),
                kt: at(&c.params.kt, l),
                eta_t: at(&c.params.eta_t, l),
                mu: at(&c.params.mu, l),
                contact_time: 0.0,
            };
            let mut spring = v(&c.spring, l);
            let f = self.force(
                &p,
                at(&c.overlap, l),
                &v(&c.normal, l),
                &v(&c.v_rel, l),
                &mut spring,
                dt,
            );
            for a in 0..3 {
                c.spring[a].as_mut_array()[l] = spring[a];
                c.force[a].as_mut_array()[l] = f.force[a];
                c.tangential[a].as_mut_array()[l] = f.tangential[a];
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

    /// The same law across lanes, operation for operation (so each lane is
    /// bit-identical to [`LinearSpringDashpot::force`]), the Coulomb cap as
    /// a select instead of a branch (a scale of exactly 1 where the cap is
    /// not reached).
    #[inline(always)]
    fn force_lanes(&self, c: &mut ContactLanes, dt: f64) {
        let [nx, ny, nz] = c.normal;
        let [vx, vy, vz] = c.v_rel;
        let [sx, sy, sz] = c.spring;
        let p = &c.params;
        let dt = Lanes::splat(dt);
        // v_n = v_rel · n; F_n = k_n δ + η_n v_n (magnitude along −n).
        let vn = vx * nx + vy * ny + vz * nz;
        let fn_mag = p.kn * c.overlap + p.eta_n * vn;
        // v_t = v_rel − v_n n.
        let t = [vx - nx * vn, vy - ny * vn, vz - nz * vn];
        // δ_t rotated into the tangent plane, plus v_t dt.
        let sn = sx * nx + sy * ny + sz * nz;
        let mut s = [
            sx - nx * sn + t[0] * dt,
            sy - ny * sn + t[1] * dt,
            sz - nz * sn + t[2] * dt,
        ];
        // F_t = −k_t δ_t − η_t v_t.
        let mut ft: [Lanes; 3] = std::array::from_fn(|a| -(s[a] * p.kt) - t[a] * p.eta_t);
        let limit = p.mu * fn_mag.max(Lanes::ZERO);
        let ft2 = ft[0] * ft[0] + ft[1] * ft[1] + ft[2] * ft[2];
        // The Coulomb cap |F_t| ≤ μ max(F_n, 0), with the spring reset to
        // −F_t/k_t: sliding contacts are the exception in a dense bed, so
        // its division and square root run only for a group that has one.
        let capped = ft2.simd_gt(limit * limit);
        if capped.any() {
            let slides = capped & ft2.simd_gt(Lanes::ZERO);
            let scale = slides.select(limit / ft2.sqrt(), Lanes::ONE);
            let reset = capped & p.kt.simd_gt(Lanes::ZERO);
            for a in 0..3 {
                ft[a] *= scale;
                s[a] = reset.select(-ft[a] / p.kt, s[a]);
            }
        }
        c.force = std::array::from_fn(|a| ft[a] - c.normal[a] * fn_mag);
        c.spring = s;
        c.tangential = ft;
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

    /// The lane-wise law gives bit for bit what the scalar one gives, in
    /// the sliding (capped) and the sticking regime.
    #[test]
    fn lanes_match_the_scalar_law() {
        let p = PairParams::new(5000.0, 2.0 / 7.0, 0.9, 0.3, 1e-5);
        let mut c = ContactLanes {
            params: LaneParams::uniform(&p),
            ..ContactLanes::default()
        };
        let set = |x: &mut Lanes, l: usize, v: f64| x.as_mut_array()[l] = v;
        for l in 0..LANES {
            let t = l as f64;
            set(&mut c.overlap, l, 1e-5 * (1.0 + t));
            let n = Vector3::new(0.3 + 0.1 * t, -0.5, 0.7 - 0.2 * t).normalize();
            for a in 0..3 {
                set(&mut c.normal[a], l, n[a]);
                set(&mut c.v_rel[a], l, [0.01, -0.2 * t, 0.05][a]);
                set(&mut c.spring[a], l, [1e-6, 2e-6 * t, -3e-5 * (t - 1.5)][a]);
            }
        }
        let mut lanes = c;
        LinearSpringDashpot.force_lanes(&mut lanes, 1e-5);
        let mut scalar = c;
        Scalar.force_lanes(&mut scalar, 1e-5);
        let at = |x: &[Lanes; 3], l: usize| Vector3::from_fn(|a, _| x[a].as_array()[l]);
        // Both regimes occur among the lanes: |F_t| = μ F_n (sliding) and below.
        let sliding = (0..LANES)
            .filter(|&l| {
                let ft = at(&lanes.tangential, l);
                let fn_mag = -(at(&lanes.force, l) - ft).dot(&at(&c.normal, l));
                (ft.norm() - p.mu * fn_mag).abs() < 1e-9 * ft.norm()
            })
            .count();
        assert!(
            sliding > 0 && sliding < LANES,
            "{sliding} of {LANES} lanes slide"
        );
        let bits = |x: &[Lanes; 3]| x.map(|v| v.to_array().map(f64::to_bits));
        assert_eq!(bits(&lanes.force), bits(&scalar.force));
        assert_eq!(bits(&lanes.tangential), bits(&scalar.tangential));
        assert_eq!(bits(&lanes.spring), bits(&scalar.spring));
    }
}
