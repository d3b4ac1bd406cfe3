//! Fit of the mixing curve M(t) = Me − (Me − M0)·exp(−λt) (issue 4, test 2)
//! and the equilibrium stop rule.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use spout_solver::mixing::{
    MixingFit, equilibrium_check_due, equilibrium_reached, fit_mixing_curve,
};

/// A standard normal deviate (Box–Muller).
fn normal(rng: &mut ChaCha8Rng) -> f64 {
    let u1: f64 = rng.gen_range(f64::MIN_POSITIVE..1.0);
    let u2: f64 = rng.r#gen();
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

/// `n` samples every `dt` s of the exponential with 2% relative noise.
fn synthetic(me: f64, m0: f64, rate: f64, n: usize, dt: f64, seed: u64) -> Vec<[f64; 2]> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..n)
        .map(|k| {
            let t = k as f64 * dt;
            let m = me - (me - m0) * (-rate * t).exp();
            [t, m * (1.0 + 0.02 * normal(&mut rng))]
        })
        .collect()
}

#[test]
fn the_fit_recovers_equilibrium_and_decay_rate_within_one_percent() {
    for (seed, me, m0, rate) in [
        (1, 0.85, 0.05, 1.5),
        (2, 0.7, 0.15, 4.0),
        (3, 0.92, 0.1, 0.8),
    ] {
        // 2500 samples over 6 decay times.
        let dt = (6.0 / rate) / 2500.0;
        let series = synthetic(me, m0, rate, 2500, dt, seed);
        match fit_mixing_curve(&series) {
            MixingFit::Converged {
                initial,
                equilibrium,
                decay_rate,
                equilibrium_std_err,
                decay_rate_std_err,
                r2,
                ..
            } => {
                assert!(
                    (equilibrium - me).abs() < 0.01 * me,
                    "Me {equilibrium} vs {me}"
                );
                assert!(
                    (decay_rate - rate).abs() < 0.01 * rate,
                    "λ {decay_rate} vs {rate}"
                );
                assert!((initial - m0).abs() < 0.1 * m0, "M0 {initial} vs {m0}");
                // The standard errors are honest (the truth within 4 of
                // them) and well inside the 1% tolerance.
                assert!((equilibrium - me).abs() < 4.0 * equilibrium_std_err);
                assert!((decay_rate - rate).abs() < 4.0 * decay_rate_std_err);
                assert!(equilibrium_std_err < 0.003 * me && decay_rate_std_err < 0.005 * rate);
                assert!(r2 > 0.95 && r2 <= 1.0, "r2 {r2}");
            }
            other => panic!("did not converge: {other:?}"),
        }
    }
}

#[test]
fn a_flat_series_is_reported_as_not_converged() {
    // Exactly constant.
    let flat: Vec<[f64; 2]> = (0..200).map(|k| [0.01 * k as f64, 0.3]).collect();
    assert!(matches!(
        fit_mixing_curve(&flat),
        MixingFit::NotConverged { .. }
    ));
    // Constant plus 2% noise, several seeds.
    for seed in 0..5 {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let noisy: Vec<[f64; 2]> = (0..200)
            .map(|k| [0.01 * k as f64, 0.3 * (1.0 + 0.02 * normal(&mut rng))])
            .collect();
        match fit_mixing_curve(&noisy) {
            MixingFit::NotConverged { reason } => assert!(!reason.is_empty()),
            other => panic!("a flat series was fitted: {other:?}"),
        }
    }
    // Too short.
    let short = synthetic(0.8, 0.1, 2.0, 5, 0.5, 9);
    match fit_mixing_curve(&short) {
        MixingFit::NotConverged { reason } => assert!(reason.contains("too short"), "{reason}"),
        other => panic!("{other:?}"),
    }
}

#[test]
fn a_series_stopped_before_equilibrium_is_not_fitted() {
    // Only 0.3 decay times observed: Me would be pure extrapolation.
    let early = synthetic(0.85, 0.05, 1.0, 100, 0.003, 4);
    match fit_mixing_curve(&early) {
        MixingFit::NotConverged { reason } => assert!(!reason.is_empty()),
        other => panic!("{other:?}"),
    }
}

#[test]
fn the_not_converged_fit_serialises_without_numbers() {
    let flat: Vec<[f64; 2]> = (0..50).map(|k| [0.01 * k as f64, 0.2]).collect();
    let json = serde_json::to_value(fit_mixing_curve(&flat)).expect("serialises");
    assert_eq!(json["fit"], "not converged");
    assert!(json["reason"].is_string());
    assert!(json.get("equilibrium").is_none() && json.get("decay_rate").is_none());
    let ok = serde_json::to_value(fit_mixing_curve(&synthetic(0.8, 0.1, 2.0, 300, 0.01, 5)))
        .expect("serialises");
    assert_eq!(ok["fit"], "converged");
    for key in [
        "initial",
        "equilibrium",
        "decay_rate",
        "equilibrium_std_err",
        "decay_rate_std_err",
        "r2",
    ] {
        assert!(ok[key].is_number(), "{key}: {ok}");
    }
}

#[test]
fn equilibrium_is_reached_only_once_the_curve_has_levelled_off() {
    // λ = 2/s sampled every 0.01 s: after 0.5 s (1 decay time) the curve is
    // still rising; after 3 s (6 decay times) it is flat.
    let series = synthetic(0.8, 0.1, 2.0, 301, 0.01, 6);
    assert!(!equilibrium_reached(&series[..51]), "at 0.5 s");
    assert!(!equilibrium_reached(&series[..10]), "too few samples");
    assert!(equilibrium_reached(&series), "at 3 s");
    // The first index at which the rule says yes lies between.
    let first = (20..=series.len())
        .find(|&n| equilibrium_reached(&series[..n]))
        .expect("reached");
    let t = series[first - 1][0];
    assert!((1.5 - 1e-9..3.0).contains(&t), "reached at {t} s");
    // A flat series never reaches a fitted equilibrium.
    let flat: Vec<[f64; 2]> = (0..300).map(|k| [0.01 * k as f64, 0.3]).collect();
    assert!(!equilibrium_reached(&flat));
    // The checks are spread out: about 20 per doubling.
    let checks = (1..=4000).filter(|&n| equilibrium_check_due(n)).count();
    assert!(checks < 200, "{checks} checks");
    assert!(equilibrium_check_due(20) && !equilibrium_check_due(19));
    let due: Vec<usize> = (1..=4000).filter(|&n| equilibrium_check_due(n)).collect();
    for w in due.windows(2) {
        assert!(w[1] - w[0] <= w[0] / 25 + 1, "gap {w:?}");
    }
    assert!(*due.last().expect("checks") > 3800);
}
