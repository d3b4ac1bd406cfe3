//! Gas–particle drag laws, one small piece each behind [`DragLaw`].
//!
//! A law returns the particle's drag coefficient K (kg/s): the drag on the
//! particle is **F**_d = K (**u** − **v**_p), with **u** the gas velocity
//! interpolated to the particle and **v**_p its velocity. In the two-fluid
//! notation K = β V_p / (1 − ε), with β (kg/(m³·s)) the interphase momentum
//! exchange coefficient per unit volume and V_p the particle volume. The gas
//! momentum equation carries −ε∇p, so the particle also feels −V_p∇p (the
//! "model A" split; Zhou, Kuang, Chu & Yu 2010, *J. Fluid Mech.* 661, 482).
//!
//! Reynolds-number convention (every law here): the particle Reynolds number
//! is built with the superficial slip, Re_p = ε ρ_g |**u** − **v**_p| d / μ
//! (Gidaspow 1994, eq. 5.55).
//!
//! Adding a law: implement [`DragLaw`] below and add it to [`by_name`] and
//! [`NAMES`]; the case names it in `physics.drag`.

/// What a drag law sees of one particle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DragInput {
    /// Porosity (gas volume fraction) at the particle, −.
    pub porosity: f64,
    /// Slip speed |**u** − **v**_p|, m/s.
    pub slip: f64,
    /// Particle diameter, m.
    pub diameter: f64,
    /// Gas density ρ_g, kg/m³.
    pub gas_density: f64,
    /// Gas dynamic viscosity μ, Pa·s.
    pub gas_viscosity: f64,
}

impl DragInput {
    /// Particle Reynolds number Re_p = ε ρ_g |u − v| d / μ, −.
    pub fn reynolds(&self) -> f64 {
        self.porosity * self.gas_density * self.slip * self.diameter / self.gas_viscosity
    }

    /// Particle volume π d³/6, m³.
    pub fn volume(&self) -> f64 {
        std::f64::consts::PI * self.diameter.powi(3) / 6.0
    }
}

/// A drag law: the drag coefficient K (kg/s) of one particle.
pub trait DragLaw: Send + Sync + std::fmt::Debug {
    /// The name the case uses (`physics.drag`).
    fn name(&self) -> &'static str;
    /// K such that the drag force is K (**u** − **v**_p), kg/s.
    fn coefficient(&self, input: &DragInput) -> f64;
}

/// Names of the drag laws a case may choose.
pub const NAMES: &[&str] = &["gidaspow", "di_felice"];

/// The drag law named `name` (see [`NAMES`]).
pub fn by_name(name: &str) -> Option<Box<dyn DragLaw>> {
    match name {
        "gidaspow" => Some(Box::new(Gidaspow)),
        "di_felice" => Some(Box::new(DiFelice)),
        _ => None,
    }
}

/// Single-sphere drag coefficient of Schiller & Naumann (1933), the one
/// Wen & Yu (1966) use: C_d = 24/Re (1 + 0.15 Re^0.687) for Re < 1000,
/// 0.44 above, −.
pub fn schiller_naumann(re: f64) -> f64 {
    if re < 1000.0 {
        24.0 / re.max(1e-12) * (1.0 + 0.15 * re.powf(0.687))
    } else {
        0.44
    }
}

/// Gidaspow (1994), *Multiphase Flow and Fluidization*, eqs. 5.52–5.56:
/// Ergun (1952) for ε < 0.8,
/// β = 150 (1 − ε)² μ / (ε d²) + 1.75 (1 − ε) ρ_g |u − v| / d,
/// and Wen & Yu (1966) for ε ≥ 0.8,
/// β = ¾ C_d ε (1 − ε) ρ_g |u − v| / d · ε^−2.65, C_d from
/// [`schiller_naumann`] at Re_p = ε ρ_g |u − v| d / μ.
/// K = β V_p / (1 − ε), written without the division so ε → 1 is exact.
/// The switch at ε = 0.8 is discontinuous (by about 10–30% at Re_p ~ 10–1000);
/// docs/coupling.md shows the jump.
#[derive(Debug, Clone, Copy, Default)]
pub struct Gidaspow;

/// Porosity at which Gidaspow's law switches from Ergun to Wen–Yu, −.
pub const GIDASPOW_SWITCH: f64 = 0.8;

impl DragLaw for Gidaspow {
    fn name(&self) -> &'static str {
        "gidaspow"
    }

    fn coefficient(&self, q: &DragInput) -> f64 {
        let eps = q.porosity;
        let d = q.diameter;
        let per_volume = if eps < GIDASPOW_SWITCH {
            // β/(1 − ε)
            150.0 * (1.0 - eps) * q.gas_viscosity / (eps * d * d)
                + 1.75 * q.gas_density * q.slip / d
        } else {
            let cd = schiller_naumann(q.reynolds());
            0.75 * cd * eps * q.gas_density * q.slip / d * eps.powf(-2.65)
        };
        per_volume * q.volume()
    }
}

/// Di Felice (1994), *Int. J. Multiphase Flow* 20, 153–159:
/// **F**_d = C_d (π d²/8) ρ_g ε² |u − v| (u − v) ε^−χ with
/// χ = 3.7 − 0.65 exp(−(1.5 − log₁₀ Re_p)²/2) and C_d = (0.63 + 4.8/√Re_p)²
/// (Dallavalle), so K = C_d (π d²/8) ρ_g |u − v| ε^(2 − χ).
#[derive(Debug, Clone, Copy, Default)]
pub struct DiFelice;

impl DragLaw for DiFelice {
    fn name(&self) -> &'static str {
        "di_felice"
    }

    fn coefficient(&self, q: &DragInput) -> f64 {
        let re = q.reynolds().max(1e-12);
        let cd = (0.63 + 4.8 / re.sqrt()).powi(2);
        let chi = 3.7 - 0.65 * (-(1.5 - re.log10()).powi(2) / 2.0).exp();
        cd * std::f64::consts::PI * q.diameter * q.diameter / 8.0
            * q.gas_density
            * q.slip
            * q.porosity.powf(2.0 - chi)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn input(porosity: f64, slip: f64) -> DragInput {
        DragInput {
            porosity,
            slip,
            diameter: 2e-3,
            gas_density: 1.205,
            gas_viscosity: 1.8e-5,
        }
    }

    /// In a fixed bed (v = 0) K·u/V_p/(1/(1−ε))… the pressure gradient the
    /// gas needs is −dp/dy = β u / ε with u = U/ε interstitial: Ergun (1952).
    #[test]
    fn gidaspow_dense_branch_is_ergun() {
        let (eps, superficial) = (0.42, 0.3);
        let q = input(eps, superficial / eps);
        let beta = Gidaspow.coefficient(&q) * (1.0 - eps) / q.volume();
        let gradient = beta * (superficial / eps) / eps;
        let (mu, rho, d) = (1.8e-5, 1.205, 2e-3);
        let ergun = 150.0 * (1.0 - eps).powi(2) * mu * superficial / (eps.powi(3) * d * d)
            + 1.75 * (1.0 - eps) * rho * superficial * superficial / (eps.powi(3) * d);
        assert!((gradient / ergun - 1.0).abs() < 1e-12);
    }

    /// A lone sphere (ε → 1): K|w| = C_d (π d²/8) ρ |w|², the standard drag.
    #[test]
    fn dilute_limit_is_single_sphere_drag() {
        let q = input(1.0, 1.5);
        let area = std::f64::consts::PI * 4e-6 / 4.0;
        let expected = schiller_naumann(q.reynolds()) * 0.5 * 1.205 * 1.5 * 1.5 * area;
        assert!((Gidaspow.coefficient(&q) * 1.5 / expected - 1.0).abs() < 1e-12);
        // Di Felice's χ does not matter at ε = 1; its C_d is Dallavalle's.
        let re = q.reynolds();
        let cd = (0.63 + 4.8 / re.sqrt()).powi(2);
        let expected = cd * 0.5 * 1.205 * 1.5 * 1.5 * area;
        assert!((DiFelice.coefficient(&q) * 1.5 / expected - 1.0).abs() < 1e-12);
    }

    #[test]
    fn stokes_limit() {
        // Re → 0: C_d → 24/Re, so K → 3πμd.
        let q = input(1.0, 1e-7);
        let k = Gidaspow.coefficient(&q);
        assert!((k / (3.0 * std::f64::consts::PI * 1.8e-5 * 2e-3) - 1.0).abs() < 1e-4);
    }

    #[test]
    fn names_resolve() {
        for name in NAMES {
            assert_eq!(by_name(name).map(|l| l.name()), Some(*name));
        }
        assert!(by_name("beetstra").is_none());
    }
}
