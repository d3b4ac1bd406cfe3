//! Shared builders for the solver tests.
#![allow(dead_code)]

use nalgebra::Vector3;
use serde_json::{Value, json};
use spout_solver::dem::particles::Particles;
use spout_solver::{Case, Scene};

/// A small DEM-only case: one species of 2 mm glass in a 0.05 × 0.1 × 0.01 m slab.
pub fn base_case() -> Value {
    json!({
        "name": "test",
        "bed": {"width": 0.05, "height": 0.1, "depth": 0.01, "inlet": {"kind": "uniform"}},
        "species": [{"name": "glass", "diameter": 0.002, "density": 2500.0, "count": 100}],
        "contact": {"stiffness": 1000.0, "restitution": 0.9, "friction": 0.3,
                    "wall_restitution": 0.9, "wall_friction": 0.3},
        "physics": {"gas": false},
        "run": {"duration": 0.01, "sample_interval": 0.001, "seed": 7}
    })
}

/// Validates a case given as JSON.
pub fn scene(value: Value) -> Scene {
    Case::from_value(value)
        .expect("case parses")
        .validate()
        .expect("case is valid")
}

/// Slot of the particle with stable id `id`.
pub fn slot(p: &Particles, id: u32) -> usize {
    p.id.iter()
        .position(|&x| x == id)
        .expect("particle id exists")
}

/// Particles of species 0 of `scene` at the given positions and velocities.
pub fn particles(scene: &Scene, bodies: &[(Vector3<f64>, Vector3<f64>)]) -> Particles {
    let s = &scene.species[0];
    let mut p = Particles::default();
    for (x, v) in bodies {
        p.push(0, 0.5 * s.diameter, s.mass, s.inertia, *x);
        let last = p.len() - 1;
        p.velocity[last] = *v;
    }
    p
}

/// A one-thread and a two-thread rayon pool.
pub fn pools() -> (rayon::ThreadPool, rayon::ThreadPool) {
    let one = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .expect("pool");
    let two = rayon::ThreadPoolBuilder::new()
        .num_threads(2)
        .build()
        .expect("pool");
    (one, two)
}
