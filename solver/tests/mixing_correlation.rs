//! The mixing correlation and its inverse use (issue 4, test 3).

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use spout_solver::mixing::{CorrelationParams, SweepRow, fit_correlation};

const TRUTH: CorrelationParams = CorrelationParams {
    a: 0.95,
    b: -0.35,
    c: -0.2,
    e: -0.15,
    g: 1.8,
};

fn normal(rng: &mut ChaCha8Rng) -> f64 {
    let u1: f64 = rng.gen_range(f64::MIN_POSITIVE..1.0);
    let u2: f64 = rng.r#gen();
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

/// A full grid of ρ*, d*, u*, AR (240 beds) with 0.5% relative noise on Me.
fn sweep(seed: u64) -> Vec<SweepRow> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut rows = Vec::new();
    for rho_star in [1.2, 1.5, 2.0, 2.5, 3.0] {
        for d_star in [1.0, 1.5, 2.0] {
            for u_star in [1.2, 1.5, 2.0, 3.0] {
                for ar in [0.5, 1.0, 1.5, 2.0] {
                    let me = TRUTH.predict(rho_star, d_star, u_star, ar);
                    rows.push(SweepRow {
                        rho_star,
                        d_star,
                        u_star,
                        ar,
                        me: me * (1.0 + 0.005 * normal(&mut rng)),
                    });
                }
            }
        }
    }
    rows
}

#[test]
fn the_correlation_fit_recovers_known_parameters_within_two_percent() {
    for seed in [1, 2] {
        let fit = fit_correlation(&sweep(seed)).expect("fits");
        let p = fit.parameters;
        for (name, got, want, se) in [
            ("a", p.a, TRUTH.a, fit.std_err.a),
            ("b", p.b, TRUTH.b, fit.std_err.b),
            ("c", p.c, TRUTH.c, fit.std_err.c),
            ("e", p.e, TRUTH.e, fit.std_err.e),
            ("g", p.g, TRUTH.g, fit.std_err.g),
        ] {
            assert!(
                (got - want).abs() < 0.02 * want.abs(),
                "{name} = {got} ± {se}, truth {want}"
            );
            assert!(
                se > 0.0 && (got - want).abs() < 4.0 * se,
                "{name}: {got} ± {se}"
            );
        }
        assert!(fit.r2 > 0.99 && fit.r2 <= 1.0, "R² {}", fit.r2);
        assert_eq!(fit.rows, 240);
        assert_eq!(fit.ranges.rho_star, [1.2, 3.0]);
    }
}

#[test]
fn the_inverse_design_returns_a_density_ratio_that_reaches_the_target() {
    let fit = fit_correlation(&sweep(3)).expect("fits");
    for (target, d_star, u_star, ar) in [
        (0.8, 1.0, 2.0, 1.0),
        (0.6, 1.5, 1.5, 1.5),
        (0.7, 2.0, 3.0, 0.5),
    ] {
        let design = fit
            .design(target, d_star, u_star, ar, None)
            .expect("design");
        let rho = design.rho_star.max.expect("b < 0: a largest rho*");
        assert!(design.rho_star.min.is_none());
        let me = fit.predict(rho, d_star, u_star, ar);
        assert!((me - target).abs() < 0.005, "Me({rho}) = {me} vs {target}");
        assert!((design.predicted_me_at_rho_star_max.expect("some") - target).abs() < 0.005);
        // Just above the limit the target is missed, just below it is met.
        assert!(fit.predict(1.05 * rho, d_star, u_star, ar) < target);
        assert!(fit.predict(0.95 * rho, d_star, u_star, ar) > target);
        // e < 0: AR up to a largest value reaches the target at that ρ*;
        // at the bound, Me is the target.
        let ar_max = design.ar.max.expect("e < 0: a largest AR");
        assert!(design.ar.min.is_none());
        assert!((fit.predict(rho, d_star, u_star, ar_max) - target).abs() < 0.005);
    }
    // At a given ρ* the AR range is computed there.
    let d = fit.design(0.8, 1.0, 2.0, 1.0, Some(1.2)).expect("design");
    let ar_max = d.ar.max.expect("bounded");
    assert!((fit.predict(1.2, 1.0, 2.0, ar_max) - 0.8).abs() < 0.005);
    // Nonsense targets are refused.
    assert!(fit.design(1.2, 1.0, 2.0, 1.0, None).is_err());
    assert!(fit.design(0.8, 1.0, 0.9, 1.0, None).is_err());
}

#[test]
fn rows_that_cannot_be_fitted_are_refused() {
    let mut rows = sweep(4);
    rows[7].u_star = 1.0;
    assert!(fit_correlation(&rows).is_err());
    let same_d: Vec<SweepRow> = sweep(4).into_iter().filter(|r| r.d_star == 1.0).collect();
    let err = fit_correlation(&same_d).expect_err("d* does not vary");
    assert!(err.to_string().contains("d_star"), "{err}");
    assert!(fit_correlation(&sweep(4)[..5]).is_err());
}
