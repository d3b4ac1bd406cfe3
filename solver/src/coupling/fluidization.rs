//! Minimum fluidization velocity.

/// Archimedes number Ar = ρ_g (ρ_p − ρ_g) g d³ / μ², −.
pub fn archimedes(diameter: f64, particle_density: f64, gas_density: f64, viscosity: f64) -> f64 {
    gas_density * (particle_density - gas_density) * crate::scene::GRAVITY * diameter.powi(3)
        / (viscosity * viscosity)
}

/// Wen & Yu (1966, *AIChE J.* 12, 610): Re_mf = √(33.7² + 0.0408 Ar) − 33.7,
/// u_mf = Re_mf μ / (ρ_g d). Returns m/s.
pub fn wen_yu_umf(diameter: f64, particle_density: f64, gas_density: f64, viscosity: f64) -> f64 {
    let ar = archimedes(diameter, particle_density, gas_density, viscosity);
    let re_mf = (33.7f64 * 33.7 + 0.0408 * ar).sqrt() - 33.7;
    re_mf * viscosity / (gas_density * diameter)
}

/// The mixture's u_mf (m/s): Wen–Yu for the mixture's Sauter mean diameter
/// d_m = 1 / Σ (x_i / d_i) and volume-mean density ρ_m = Σ x_i ρ_i, with x_i
/// the solid volume fraction of species i (the "mean particle" rule of
/// Goossens, Dumont & Spaepen 1971, *Chem. Eng. Prog. Symp. Ser.* 67, 38).
/// `species`: (diameter m, density kg/m³, count).
pub fn mixture_umf(species: &[(f64, f64, usize)], gas_density: f64, viscosity: f64) -> f64 {
    let volumes: Vec<f64> = species
        .iter()
        .map(|&(d, _, n)| n as f64 * d.powi(3))
        .collect();
    let total: f64 = volumes.iter().sum();
    let inv_d: f64 = species
        .iter()
        .zip(&volumes)
        .map(|(&(d, _, _), v)| v / total / d)
        .sum();
    let rho: f64 = species
        .iter()
        .zip(&volumes)
        .map(|(&(_, r, _), v)| v / total * r)
        .sum();
    wen_yu_umf(1.0 / inv_d, rho, gas_density, viscosity)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Glass beads of 2.5 mm in air: Ar ≈ 1.42e6 (hand calculation) and
    /// u_mf ≈ 1.26 m/s.
    #[test]
    fn glass_beads_in_air() {
        let ar = archimedes(2.5e-3, 2500.0, 1.205, 1.8e-5);
        let by_hand = 1.205 * (2500.0 - 1.205) * 9.81 * 2.5e-3f64.powi(3) / (1.8e-5f64 * 1.8e-5);
        assert!((ar / by_hand - 1.0).abs() < 1e-12);
        let re = (33.7f64.powi(2) + 0.0408 * ar).sqrt() - 33.7;
        let u = wen_yu_umf(2.5e-3, 2500.0, 1.205, 1.8e-5);
        assert!((u - re * 1.8e-5 / (1.205 * 2.5e-3)).abs() < 1e-12);
        assert!(u > 1.0 && u < 1.5, "{u}");
    }

    #[test]
    fn mixture_of_one_species_is_that_species() {
        let one = wen_yu_umf(2e-3, 2500.0, 1.205, 1.8e-5);
        let mix = mixture_umf(&[(2e-3, 2500.0, 100), (2e-3, 2500.0, 300)], 1.205, 1.8e-5);
        assert!((one / mix - 1.0).abs() < 1e-12);
        // Equal volumes of 1 and 3 mm: Sauter mean 1.5 mm.
        let n3 = 1000usize;
        let n1 = 27 * n3;
        let mix = mixture_umf(&[(1e-3, 2500.0, n1), (3e-3, 2500.0, n3)], 1.205, 1.8e-5);
        let expected = wen_yu_umf(1.5e-3, 2500.0, 1.205, 1.8e-5);
        assert!((mix / expected - 1.0).abs() < 1e-12);
    }
}
