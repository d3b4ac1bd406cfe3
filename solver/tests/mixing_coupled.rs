//! Mixing in a coupled spouted bed (issue 4, test 4).

mod common;

use serde_json::json;
use spout_solver::Simulation;
use spout_solver::simulation::NoObserver;

/// Test 4: a small coupled spouted bed (3000 spheres of 2 mm in a
/// 0.04 × 0.012 m slab, 0.008 m jet at 1.6 u_mf, k–ε) loaded segregated
/// with two species that differ only by name — tracer mixing, so the bed
/// must mix and M must rise: from below 0.2 at the start to above 0.5
/// (mean of the last 0.1 s) after 1.5 s. The 4 × 4 sampling grid puts the
/// layer interface on a cell face, so the segregated start reads M ≈ 0.
#[test]
fn segregated_spouted_bed_mixes() {
    let case = json!({
        "name": "tracer mixing",
        "bed": {"width": 0.04, "height": 0.3, "depth": 0.012,
                "inlet": {"kind": "jet", "width": 0.008, "ramp": 0.05}},
        "species": [{"name": "red", "diameter": 0.002, "density": 2500.0, "count": 1500},
                    {"name": "blue", "diameter": 0.002, "density": 2500.0, "count": 1500}],
        "initial": "segregated",
        "physics": {"gas": true},
        "gas": {"u_over_umf": 1.6},
        "mixing": {"cells": [4, 4]},
        "run": {"duration": 1.5, "sample_interval": 0.02, "seed": 1}
    });
    let mut sim = Simulation::new(common::scene(case));
    let result = sim.run(&mut NoObserver).expect("the bed spouts");
    let series = result.mixing.expect("binary mixture").series;
    let first = series.first().expect("samples")[1];
    let tail: Vec<f64> = series
        .iter()
        .filter(|p| p[0] >= 1.4)
        .map(|p| p[1])
        .collect();
    let last = tail.iter().sum::<f64>() / tail.len() as f64;
    println!("M from {first:.3} to {last:.3}");
    assert!(first < 0.2, "starts mixed: M0 = {first}");
    assert!(last > 0.5, "did not mix: M = {last}");
}
