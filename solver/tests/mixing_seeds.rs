//! Density segregation against seed noise in a coupled spouted bed
//! (issue 4, test 5).
//!
//! The bed: one layer of 300 disks of 3 mm (`physics.dimension: "disk"`,
//! the cheap screening model), 150 flotsam of 1000 kg/m³ loaded on top of
//! 150 jetsam, in a 0.06 m wide bed with a 0.012 m central jet (a spouted
//! bed, AR ≈ 0.6), gas at u/u_mf = 2.5 of the mixture, k–ε, Gidaspow drag,
//! 1.5 s after settling. Why this case: at 2.5 u_mf the jet carries
//! particles from the bottom through the fountain onto the annulus, so equal
//! species (a tracer pair) mix fully within the run (late M 0.93–0.99 at
//! every seed); a heavy jetsam (ρ* = 3) is thrown up by the spout at first
//! too but sinks back through the annulus and settles at a late M of
//! 0.44–0.76 (seeds 1–5, default gas grid 8 × 60 that resolves the jet):
//! density segregation visible within the run. ρ* = 1.5 lies between
//! (0.85–0.99). The freeboard is tall (0.45 m for a 0.04 m bed): in a
//! 0.3 m box a bead of the fountain once left through the open top after
//! a change of round-off (the run then ends with an error), and five seeds
//! rather than three keep the spreads from resting on two degrees of
//! freedom (with seeds 1–3 in the 0.3 m box, ρ* = 3 gave 0.56–0.63, here
//! 0.44–0.76: the seed noise is larger than three seeds showed).
//! (On the older 3 d grid of 6 × 33, which spread the jet over two faces
//! at 60% of its speed, the figures were 0.35–0.66 and 0.63–0.75 when last
//! measured, at 0bca500: the weaker spout mixed less.) Disk mode and the
//! 3 mm size keep a run near 8 s of CPU (dt_dem = t_c/20, given in
//! `numerics.dt_dem`; t_c = 2.6e-4 s for the 1000 kg/m³ pair).
//!
//! The M(t) curve of a bed that mixes and then segregates again is not the
//! first-order form the fit assumes (the fit does not converge for ρ* = 3),
//! so the test reads the late-time mean: the mean of M over the last
//! quarter of the run (t ≥ 1.125 s, 38 samples at 0.01 s; the same window
//! as `spout sweep`'s `m_late`). Seed spread = the sample standard deviation
//! of the late M over the seeds of one ρ* (the definition of `me_spread` in
//! `spout sweep`'s summary); the gap between the seed means of ρ* = 1.5 and
//! 3 must exceed the larger of their two spreads, and twice the standard
//! error of the difference of the means. (With three seeds the
//! range max − min is a noisier estimate: one seed of ρ* = 3 mixing better
//! than the other two made it exceed the gap after the gas solver's change
//! from LU to BiCGSTAB moved every run's round-off.)
//!
//! The test can fail: the numbers come from the coupled run, and the same
//! bed below fluidization (u/u_mf = 0.9, seed 1, tried with `spout run`)
//! stays segregated at Me = 0.24, far below the 0.8 asked of equal species;
//! a drag too weak to spout the bed fails the same way, and a drag or
//! jetsam choice that lifted the heavy species as readily as the light one
//! would remove the gap between ρ* = 1.5 and 3.

mod common;

use rayon::prelude::*;
use serde_json::json;
use spout_solver::Simulation;
use spout_solver::simulation::NoObserver;

/// Seeds per density ratio.
const SEEDS: [u64; 5] = [1, 2, 3, 4, 5];

/// The disk spouted bed with jetsam density `rho_star` × 1000 kg/m³.
fn bed(rho_star: f64, seed: u64) -> serde_json::Value {
    json!({
        "name": format!("rho* {rho_star} seed {seed}"),
        "bed": {"width": 0.06, "height": 0.45, "depth": 0.003,
                "inlet": {"kind": "jet", "width": 0.012, "ramp": 0.05}},
        "species": [{"name": "flotsam", "diameter": 0.003, "density": 1000.0, "count": 150},
                    {"name": "jetsam", "diameter": 0.003, "density": 1000.0 * rho_star, "count": 150}],
        "initial": "segregated",
        "physics": {"gas": true, "dimension": "disk"},
        "gas": {"u_over_umf": 2.5},
        "numerics": {"dt_dem": 1.3e-5},
        "mixing": {"cells": [4, 4], "min_particles": 8},
        "run": {"duration": 1.5, "sample_interval": 0.01, "seed": seed}
    })
}

/// Mean of M over the last quarter of the series' time span.
fn late_mean(series: &[[f64; 2]]) -> f64 {
    let (first, last) = (series[0][0], series[series.len() - 1][0]);
    let from = first + 0.75 * (last - first);
    let m: Vec<f64> = series
        .iter()
        .filter(|p| p[0] >= from)
        .map(|p| p[1])
        .collect();
    assert!(m.len() >= 10, "too few late samples: {}", m.len());
    m.iter().sum::<f64>() / m.len() as f64
}

fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len() as f64
}

/// Sample standard deviation (n − 1).
fn spread(v: &[f64]) -> f64 {
    let m = mean(v);
    (v.iter().map(|x| (x - m) * (x - m)).sum::<f64>() / (v.len() - 1) as f64).sqrt()
}

/// Test 5: equal species mix to M > 0.8 at every seed; ρ* = 3 settles at a
/// lower late-time M than ρ* = 1.5, by more than either one's seed spread.
#[test]
fn heavier_jetsam_settles_less_mixed_than_the_seed_noise() {
    let ratios = [1.0, 1.5, 3.0];
    let runs: Vec<(f64, u64)> = ratios
        .iter()
        .flat_map(|&r| SEEDS.iter().map(move |&s| (r, s)))
        .collect();
    let late: Vec<f64> = runs
        .par_iter()
        .map(|&(r, s)| {
            let mut sim = Simulation::new(common::scene(bed(r, s)));
            let result = sim.run(&mut NoObserver).expect("the bed spouts");
            late_mean(&result.mixing.expect("binary mixture").series)
        })
        .collect();
    let of = |r: f64| -> Vec<f64> {
        runs.iter()
            .zip(&late)
            .filter(|((x, _), _)| *x == r)
            .map(|(_, m)| *m)
            .collect()
    };
    let (equal, mid, heavy) = (of(1.0), of(1.5), of(3.0));
    for (r, m) in [(1.0, &equal), (1.5, &mid), (3.0, &heavy)] {
        println!(
            "rho* = {r}: late M per seed {m:.3?}, mean {:.3}, spread (sd) {:.3}",
            mean(m),
            spread(m)
        );
    }
    for (s, m) in SEEDS.iter().zip(&equal) {
        assert!(*m > 0.8, "equal species, seed {s}: late M = {m:.3}");
    }
    let gap = mean(&mid) - mean(&heavy);
    // Also twice the standard error of the difference of the two means
    // (√(s₁²/n + s₂²/n)): the gap is not seed noise at about the 95% level.
    let n = SEEDS.len() as f64;
    let std_err = (spread(&mid).powi(2) / n + spread(&heavy).powi(2) / n).sqrt();
    assert!(
        gap > 2.0 * std_err,
        "rho* = 3 vs 1.5: gap {gap:.3} is within twice its standard error {std_err:.3}"
    );
    let spread = spread(&mid).max(spread(&heavy));
    assert!(
        gap > spread,
        "rho* = 3 is not below rho* = 1.5 by more than the seed spread: \
         means {:.3} vs {:.3}, gap {gap:.3}, spread {spread:.3}",
        mean(&heavy),
        mean(&mid)
    );
}
