//! Lift forces on a particle in a sheared, rotating gas.
//!
//! Both act in the slab's x–y plane for a 2D gas: the gas vorticity is
//! **ω**_g = (0, 0, ∂v/∂x − ∂u/∂y) (1/s). **w** = **u** − **v**_p is the slip
//! velocity (m/s).

use nalgebra::Vector3;

/// Saffman (1965, *J. Fluid Mech.* 22, 385; corrigendum 1968) shear lift with
/// Mei's (1992, *Int. J. Multiphase Flow* 18, 145) correction for finite Re:
///
/// **F**_s = 1.61 d² (μ ρ_g)^½ |ω_g|^−½ f (**w** × **ω**_g),
///
/// f = (1 − 0.3314 α^½) e^(−Re_p/10) + 0.3314 α^½ for Re_p ≤ 40, and
/// f = 0.0524 (α Re_p)^½ above, with α = ½ Re_s/Re_p, Re_p = ρ_g d |w|/μ and
/// Re_s = ρ_g d² |ω_g|/μ. Returns N; zero without shear or slip.
pub fn saffman_mei(
    slip: Vector3<f64>,
    vorticity: Vector3<f64>,
    diameter: f64,
    gas_density: f64,
    gas_viscosity: f64,
) -> Vector3<f64> {
    let omega = vorticity.norm();
    let w = slip.norm();
    if omega <= 0.0 || w <= 0.0 {
        return Vector3::zeros();
    }
    let re_p = gas_density * diameter * w / gas_viscosity;
    let re_s = gas_density * diameter * diameter * omega / gas_viscosity;
    let f = mei_factor(re_p, re_s);
    slip.cross(&vorticity)
        * (1.61 * diameter * diameter * (gas_viscosity * gas_density).sqrt() / omega.sqrt() * f)
}

/// Mei's (1992) ratio of the finite-Re shear lift to Saffman's, −.
pub fn mei_factor(re_p: f64, re_s: f64) -> f64 {
    let alpha = 0.5 * re_s / re_p;
    if re_p <= 40.0 {
        (1.0 - 0.3314 * alpha.sqrt()) * (-re_p / 10.0).exp() + 0.3314 * alpha.sqrt()
    } else {
        0.0524 * (alpha * re_p).sqrt()
    }
}

/// Magnus (rotational) lift after Oesterlé & Bui Dinh (1998, *Exp. Fluids*
/// 25, 16):
///
/// **F**_m = (π/8) d³ ρ_g (Re_p/Re_r) C_L (**Ω** × **w**),
/// **Ω** = ½ **ω**_g − **ω**_p (the particle's rotation relative to the gas),
/// C_L = 0.45 + (Re_r/Re_p − 0.45) exp(−0.05684 Re_r^0.4 Re_p^0.3),
/// Re_r = ρ_g d² |Ω|/μ, Re_p = ρ_g d |w|/μ (fitted for Re_p < 140). At low Re,
/// C_L → Re_r/Re_p and **F**_m → (π/8) d³ ρ_g **Ω** × **w** (Rubinow & Keller
/// 1961). Returns N; zero without slip or relative rotation.
pub fn magnus_oesterle(
    slip: Vector3<f64>,
    gas_vorticity: Vector3<f64>,
    particle_spin: Vector3<f64>,
    diameter: f64,
    gas_density: f64,
    gas_viscosity: f64,
) -> Vector3<f64> {
    let rel = 0.5 * gas_vorticity - particle_spin;
    let omega = rel.norm();
    let w = slip.norm();
    if omega <= 0.0 || w <= 0.0 {
        return Vector3::zeros();
    }
    let re_p = gas_density * diameter * w / gas_viscosity;
    let re_r = gas_density * diameter * diameter * omega / gas_viscosity;
    let cl = 0.45 + (re_r / re_p - 0.45) * (-0.05684 * re_r.powf(0.4) * re_p.powf(0.3)).exp();
    // (π/8) d³ ρ (Re_p/Re_r) = (π/8) d² ρ |w|/|Ω|.
    rel.cross(&slip)
        * (std::f64::consts::PI / 8.0 * diameter * diameter * gas_density * w / omega * cl)
}

#[cfg(test)]
mod tests {
    use super::*;

    const RHO: f64 = 1.205;
    const MU: f64 = 1.8e-5;

    /// At vanishing Re Mei's factor → 1: Saffman's value 1.61 d² (μρ)^½ G^½ w,
    /// directed towards the faster gas for a lagging particle.
    #[test]
    fn saffman_low_reynolds_limit() {
        let (d, g, w) = (1e-4, 10.0, 1e-4);
        // Simple shear u = G y: ω_z = −G; the particle lags (w along +x).
        let f = saffman_mei(
            Vector3::new(w, 0.0, 0.0),
            Vector3::new(0.0, 0.0, -g),
            d,
            RHO,
            MU,
        );
        let saffman = 1.61 * d * d * (MU * RHO).sqrt() * g.sqrt() * w;
        assert!(f.x.abs() < 1e-30 && f.z.abs() < 1e-30);
        assert!(f.y > 0.0);
        let re_p = RHO * d * w / MU;
        let re_s = RHO * d * d * g / MU;
        // Mei's factor at this Re is within 1% of 1 here.
        assert!((mei_factor(re_p, re_s) - 1.0).abs() < 0.01);
        assert!((f.y / saffman - mei_factor(re_p, re_s)).abs() < 1e-12);
    }

    /// Mei's fit decays with Re_p below 40 towards its asymptote 0.3314 α^½
    /// (the shear lift weakens at finite Re; Dandy & Dwyer 1990). Note the
    /// two branches do not meet at Re_p = 40 (0.091 vs 0.074 at α = 0.05):
    /// a property of Mei's fit, documented in docs/coupling.md.
    #[test]
    fn mei_factor_decays_with_reynolds() {
        let alpha: f64 = 0.05;
        let mut last = f64::INFINITY;
        for re in [0.1, 1.0, 5.0, 10.0, 20.0, 40.0] {
            let f = mei_factor(re, 2.0 * alpha * re);
            assert!(f < last && f > 0.3314 * alpha.sqrt());
            last = f;
        }
    }

    /// Rubinow & Keller (1961) at low Re: F = (π/8) d³ ρ Ω × w.
    #[test]
    fn magnus_low_reynolds_limit() {
        let (d, w, spin) = (1e-4, 1e-3, 5.0);
        let f = magnus_oesterle(
            Vector3::new(0.0, w, 0.0),
            Vector3::zeros(),
            Vector3::new(0.0, 0.0, spin),
            d,
            RHO,
            MU,
        );
        // Ω = −ω_p = (0, 0, −spin); Ω × w = (spin·w, 0, 0).
        let expected = std::f64::consts::PI / 8.0 * d.powi(3) * RHO * spin * w;
        assert!((f.x / expected - 1.0).abs() < 0.01, "{} vs {expected}", f.x);
        assert!(f.y.abs() < 1e-30);
    }

    #[test]
    fn no_slip_no_lift() {
        let z = Vector3::zeros();
        let spin = Vector3::new(0.0, 0.0, 3.0);
        assert_eq!(saffman_mei(z, spin, 1e-3, RHO, MU), z);
        assert_eq!(magnus_oesterle(z, spin, spin, 1e-3, RHO, MU), z);
    }
}
