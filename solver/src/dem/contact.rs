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
}
