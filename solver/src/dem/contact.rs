//! Contact laws: the force one contact exerts, given overlap, normal and
//! relative velocity. A law is one small piece behind [`ContactModel`].

use nalgebra::Vector3;
use wide::f64x4;

/// Damping ratio ζ (−) of a linear spring–dashpot that rebounds with
/// restitution `e` (−): ζ = −ln e / √(π² + ln² e) (e.g. Tsuji et al. 1992; Schäfer et al. 1996).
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
/// velocity of *i*'s contact point relative to *j*'s, m/s; `overlap`, m, is
/// positive for bodies that touch and may be negative for a pair within
/// [`ContactModel::LOOK_AHEAD`] (the law gives such a gap what force it will);
/// `spring` is the pair's tangential displacement history, m, updated in place.
pub trait ContactModel: Send + Sync {
    /// The pair loop hands the law every pair whose gap is below this
    /// share of the two bodies' half-step travel, (|v_i| + |v_j|)·dt/2 (for
    /// a wall, |v|·dt/2), −: 0 for a law that acts on touching bodies only.
    const LOOK_AHEAD: f64 = 0.0;
    /// Whether the law looks ahead at all (`LOOK_AHEAD > 0`): the pair and
    /// wall loops then read the bodies' speeds and the drift writes them.
    const LOOKS_AHEAD: bool = Self::LOOK_AHEAD > 0.0;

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

/// Share of the kick window of a velocity-Verlet step in contact, −: the
/// force evaluated at time t acts on the velocity over [t − dt/2, t + dt/2],
/// and with the overlap linear in time across that window,
/// δ(t') = δ + v_n (t' − t), the contact holds for the fraction
/// w = clamp(½ + δ / (|v_n| dt), 0, 1) of it (1 for a lasting contact,
/// 0 for a gap wider than half a step's travel). `overlap` δ in m (negative:
/// a gap), `normal_speed` v_n in m/s, `dt` in s. Weighting the dashpot (and
/// the tangential slip) by w removes the O(dt) restitution error that a
/// contact beginning or ending inside a step otherwise carries
/// (docs/dem.md, "Restitution at coarse steps").
#[inline(always)]
// max then min, not clamp: a NaN maps to 0, as in the lanes' fast_max/fast_min
// on x86 (AVX maxpd/minpd return the second operand for a NaN).
#[allow(clippy::manual_clamp)]
pub fn kick_share(overlap: f64, normal_speed: f64, dt: f64) -> f64 {
    (0.5 + overlap / (normal_speed.abs() * dt).max(f64::MIN_POSITIVE))
        .max(0.0)
        .min(1.0)
}

/// Linear spring–dashpot normal force with a Cundall–Strack tangential spring
/// and Coulomb limit (Cundall & Strack 1979; Tsuji et al. 1992 with linear springs):
///
/// F_n = −(k_n δ + η_n v_n) n; δ_t ← δ_t + v_t dt projected on the tangent plane;
/// F_t = −k_t δ_t − η_t v_t, capped at μ|F_n| with the spring rescaled to the cap.
///
/// The normal force is not clipped at zero, so an isolated collision rebounds
/// with exactly the set restitution (the classical analytical result) as
/// dt → 0; at a finite step the dashpot acts for whole steps, which puts an
/// O(dt) error on the rebound that depends on where in a step the contact
/// begins and ends (4.1% at t_c/20, e = 0.5; see [`KickWindowSpringDashpot`]).
pub type LinearSpringDashpot = SpringDashpot<false>;

/// [`LinearSpringDashpot`] with the dashpot and the tangential slip weighted
/// by w, the [`kick_share`] of the step in contact (1 for every contact that
/// lasts across the step); the default law (`contact.law`):
///
/// F_n = −(k_n max(δ, 0) + w η_n v_n) n; δ_t ← δ_t + w v_t dt projected on
/// the tangent plane; F_t = −k_t δ_t − w η_t v_t, capped at μ max(F_n, 0).
///
/// The dashpot then acts for the part of the step the bodies touch, not for
/// whole steps, and a collision rebounds with the set restitution within
/// 0.93% at t_c/20 and 1.66% at t_c/15 (e = 0.5, any contact phase; 4.1%
/// and 6.0% without the weight), an error second order in the step
/// (docs/dem.md). Pairs up to half a step's travel apart are handed to it
/// ([`ContactModel::LOOK_AHEAD`]); one with a gap beyond that gets no force
/// and its spring is reset (the cap at μ·0).
pub type KickWindowSpringDashpot = SpringDashpot<true>;

/// The linear spring–dashpot laws: [`LinearSpringDashpot`]
/// (`KICK_WINDOW` false) and [`KickWindowSpringDashpot`] (true), one
/// compiled law each (write a value as `LinearSpringDashpot {}`).
#[derive(Debug, Clone, Copy, Default)]
pub struct SpringDashpot<const KICK_WINDOW: bool>;

impl<const KICK_WINDOW: bool> ContactModel for SpringDashpot<KICK_WINDOW> {
    /// With the kick window, every gap with a nonzero [`kick_share`]
    /// (|v_n| ≤ |v_i| + |v_j|); without it, touching pairs only.
    const LOOK_AHEAD: f64 = if KICK_WINDOW { 1.0 } else { 0.0 };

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
        // F_n, and the step and tangential damping the slip sees (w dt, w η_t).
        let (fn_mag, slip_dt, eta_t) = if KICK_WINDOW {
            let w = kick_share(overlap, vn, dt);
            (
                p.kn * overlap.max(0.0) + w * p.eta_n * vn,
                w * dt,
                w * p.eta_t,
            )
        } else {
            (p.kn * overlap + p.eta_n * vn, dt, p.eta_t)
        };
        let vt = v_rel - n * vn;
        // Rotate the history into the current tangent plane, then add this step's slip.
        let mut s = *spring - n * spring.dot(n);
        s += vt * slip_dt;
        let mut ft = -(s * p.kt) - vt * eta_t;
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

    /// The same law across lanes, operation for operation (so each lane
    /// is bit-identical to [`ContactModel::force`]), the Coulomb cap as a
    /// select instead of a branch (a scale of exactly 1 where the cap is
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
        let unweighted = || (p.kn * c.overlap + p.eta_n * vn, dt, p.eta_t);
        let (fn_mag, slip_dt, eta_t) = if !KICK_WINDOW {
            unweighted()
        } else {
            // w = clamp(½ + δ/(|v_n| dt), 0, 1) (kick_share); F_n = k_n max(δ, 0) + w η_n v_n.
            let travel = (vn.abs() * dt).fast_max(Lanes::splat(f64::MIN_POSITIVE));
            // Contacts that last across the step (δ ≥ |v_n| dt, so δ/(|v_n| dt)
            // ≥ 1 and w is exactly 1) are most of a dense bed's: for a group of
            // only those, the law without the weight, which is the weighted one
            // bit for bit (max(δ, 0) = δ, 1·x = x), and no division.
            if c.overlap.simd_ge(travel).all() {
                unweighted()
            } else {
                let w = (Lanes::splat(0.5) + c.overlap / travel)
                    .fast_max(Lanes::ZERO)
                    .fast_min(Lanes::ONE);
                (
                    p.kn * c.overlap.fast_max(Lanes::ZERO) + w * p.eta_n * vn,
                    w * dt,
                    w * p.eta_t,
                )
            }
        };
        // v_t = v_rel − v_n n.
        let t = [vx - nx * vn, vy - ny * vn, vz - nz * vn];
        // δ_t rotated into the tangent plane, plus v_t dt (w v_t dt).
        let sn = sx * nx + sy * ny + sz * nz;
        let mut s = [
            sx - nx * sn + t[0] * slip_dt,
            sy - ny * sn + t[1] * slip_dt,
            sz - nz * sn + t[2] * slip_dt,
        ];
        // F_t = −k_t δ_t − η_t v_t (w η_t).
        let mut ft: [Lanes; 3] = std::array::from_fn(|a| -(s[a] * p.kt) - t[a] * eta_t);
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

    /// A law that only has the scalar `force` of another (so the default
    /// lanes apply).
    struct Scalar<M>(M);

    impl<M: ContactModel> ContactModel for Scalar<M> {
        fn force(
            &self,
            p: &PairParams,
            overlap: f64,
            n: &Vector3<f64>,
            v_rel: &Vector3<f64>,
            spring: &mut Vector3<f64>,
            dt: f64,
        ) -> ContactForce {
            self.0.force(p, overlap, n, v_rel, spring, dt)
        }
    }

    /// The lane-wise law gives bit for bit what the scalar one gives, in
    /// the sliding (capped) and the sticking regime; for the kick-window
    /// law, for lasting contacts and for a contact and a gap within half a
    /// step's travel of touching.
    #[test]
    fn lanes_match_the_scalar_law() {
        lanes_match(LinearSpringDashpot {}, [1e-5, 2e-5, 3e-5, 4e-5]);
        // Two lasting contacts, one within half a step's travel of its end
        // and a gap within it (0 < w < 1).
        let overlaps = [1e-5, 2e-5, 4e-7, -3e-7];
        let share = |l: usize, c: &ContactLanes| {
            let vn = (0..3)
                .map(|a| c.v_rel[a].as_array()[l] * c.normal[a].as_array()[l])
                .sum();
            kick_share(c.overlap.as_array()[l], vn, 1e-5)
        };
        let c = lanes_match(KickWindowSpringDashpot {}, overlaps);
        assert_eq!((share(0, &c), share(1, &c)), (1.0, 1.0));
        assert!((2..LANES).all(|l| share(l, &c) > 0.0 && share(l, &c) < 1.0));
    }

    /// [`lanes_match_the_scalar_law`] for `law` with the lanes' overlaps
    /// `overlaps` (m); returns the contacts given.
    fn lanes_match<M: ContactModel + Copy>(law: M, overlaps: [f64; LANES]) -> ContactLanes {
        let p = PairParams::new(5000.0, 2.0 / 7.0, 0.9, 0.3, 1e-5);
        let mut c = ContactLanes {
            params: LaneParams::uniform(&p),
            ..ContactLanes::default()
        };
        let set = |x: &mut Lanes, l: usize, v: f64| x.as_mut_array()[l] = v;
        c.overlap = Lanes::new(overlaps);
        for l in 0..LANES {
            let t = l as f64;
            let n = Vector3::new(0.3 + 0.1 * t, -0.5, 0.7 - 0.2 * t).normalize();
            for a in 0..3 {
                set(&mut c.normal[a], l, n[a]);
                set(&mut c.v_rel[a], l, [0.01, -0.2 * t, 0.05][a]);
                set(&mut c.spring[a], l, [1e-6, 2e-6 * t, -3e-5 * (t - 1.5)][a]);
            }
        }
        let mut lanes = c;
        law.force_lanes(&mut lanes, 1e-5);
        let mut scalar = c;
        Scalar(law).force_lanes(&mut scalar, 1e-5);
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
        c
    }
}
