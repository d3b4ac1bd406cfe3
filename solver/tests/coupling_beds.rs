//! CFD–DEM coupling against numbers: Ergun's packed bed, a fluidized bed's
//! pressure drop and its minimum fluidization velocity (issue 3, tests 4–5).
//!
//! Tolerances are the issue's: 5% on Ergun and on the fluidized Δp, 15% on
//! the u_mf break.

mod common;

use nalgebra::Vector3;
use serde_json::{Value, json};
use spout_solver::coupling::fluidization;
use spout_solver::dem::particles::Particles;
use spout_solver::simulation::NoObserver;
use spout_solver::{RunResult, Scene, Simulation};

const D: f64 = 0.002;
const RHO_P: f64 = 2500.0;
const MU: f64 = 1.8e-5;
const RHO_G: f64 = 1.205;

struct Bed {
    width: f64,
    depth: f64,
    height: f64,
    count: usize,
    cells: Option<[usize; 2]>,
    stiffness: f64,
    friction: f64,
}

fn bed_case(bed: &Bed, superficial: f64, frozen: bool, duration: f64, ramp: f64) -> Value {
    json!({
        "name": "bed",
        "bed": {"width": bed.width, "height": bed.height, "depth": bed.depth,
                "inlet": {"kind": "uniform", "ramp": ramp}},
        "species": [{"name": "glass", "diameter": D, "density": RHO_P, "count": bed.count}],
        "contact": {"stiffness": bed.stiffness, "friction": bed.friction, "wall_friction": bed.friction},
        "physics": {"gas": true, "turbulence": "laminar", "saffman": false, "magnus": false,
                    "frozen_particles": frozen},
        "gas": {"superficial_velocity": superficial, "density": RHO_G, "viscosity": MU},
        "numerics": {"cells": bed.cells},
        "run": {"duration": duration, "sample_interval": 0.005, "seed": 3}
    })
}

/// Ergun (1952) pressure gradient at porosity ε and superficial velocity U, Pa/m.
fn ergun_gradient(eps: f64, u: f64) -> f64 {
    150.0 * (1.0 - eps).powi(2) * MU * u / (eps.powi(3) * D * D)
        + 1.75 * (1.0 - eps) * RHO_G * u * u / (eps.powi(3) * D)
}

fn run(scene: Scene, particles: Particles) -> (RunResult, Particles) {
    let mut sim = Simulation::with_particles(scene, particles);
    let result = sim.run(&mut NoObserver).expect("the run completes");
    (result, sim.particles().clone())
}

/// Test 4: a frozen simple-cubic packing of 2 mm spheres filling a
/// 0.04 × 0.012 m slab to 0.04 m (ε = 1 − π/6 exactly, no wall gaps), at 5
/// superficial velocities below u_mf: the bed pressure drop is Ergun's
/// within 5%. The bed top lies on a cell face, so the cells see the bed's
/// porosity everywhere but in the kernel's half cell at the top.
#[test]
fn frozen_packed_bed_follows_ergun() {
    let bed = Bed {
        width: 0.04,
        depth: 0.012,
        height: 0.24,
        count: 20 * 6 * 20,
        cells: Some([6, 36]),
        stiffness: 1000.0,
        friction: 0.3,
    };
    let umf = fluidization::wen_yu_umf(D, RHO_P, RHO_G, MU);
    let template = common::scene(bed_case(&bed, umf, true, 0.04, 0.0));
    let s = &template.species[0];
    let mut lattice = Particles::default();
    for j in 0..20 {
        for k in 0..6 {
            for i in 0..20 {
                let x = Vector3::new(
                    (i as f64 + 0.5) * D,
                    (j as f64 + 0.5) * D,
                    (k as f64 + 0.5) * D,
                );
                lattice.push(0, 0.5 * D, s.mass, s.inertia, x);
            }
        }
    }
    let eps = 1.0 - std::f64::consts::PI / 6.0;
    let height = 20.0 * D;
    for fraction in [0.1, 0.3, 0.5, 0.7, 0.9] {
        let u = fraction * umf;
        let scene = common::scene(bed_case(&bed, u, true, 0.04, 0.0));
        let (result, _) = run(scene, lattice.clone());
        let dp = result.pressure_drop.expect("pressure drop").mean;
        let ergun = ergun_gradient(eps, u) * height;
        println!(
            "U/umf {fraction}: dp {dp:.2} Pa, Ergun {ergun:.2} Pa, ratio {:.4}",
            dp / ergun
        );
        assert!(
            (dp / ergun - 1.0).abs() < 0.05,
            "U = {u} m/s: Δp {dp} Pa vs Ergun {ergun} Pa"
        );
    }
}

/// Test 5: a settled bed of 2250 spheres of 2 mm in a 0.03 × 0.015 m slab
/// (the paper's depth) fluidized through a uniform inlet.
/// (a) At 2 u_mf the time-mean Δp is the buoyant weight per area within 5%.
/// (b) Stepping the velocity down through 9 values, 0.25 s each (the defluidization
/// curve, the way u_mf is measured), the break of the Δp–u curve — where
/// the packed branch, fitted by aU + bU² like Ergun, meets the fluidized
/// plateau — lies within 15% of the Wen–Yu u_mf.
#[test]
fn fluidized_bed_carries_its_weight_and_breaks_at_umf() {
    let bed = Bed {
        width: 0.03,
        depth: 0.015,
        height: 0.3,
        count: 2250,
        cells: None,
        stiffness: 1000.0,
        friction: 0.3,
    };
    let umf = fluidization::wen_yu_umf(D, RHO_P, RHO_G, MU);
    let mut sim = Simulation::new(common::scene(bed_case(&bed, 2.0 * umf, false, 1.0, 0.05)));
    let result = sim.run(&mut NoObserver).expect("fluidizes");
    let mut particles = sim.particles().clone();
    let weight = bed.count as f64 * (RHO_P - RHO_G) * std::f64::consts::PI / 6.0
        * D.powi(3)
        * spout_solver::scene::GRAVITY
        / (bed.width * bed.depth);
    let dp = result.pressure_drop.expect("pressure drop").mean;
    println!("2 umf: dp {dp:.1} Pa vs buoyant weight {weight:.1} Pa");
    assert!(
        (dp / weight - 1.0).abs() < 0.05,
        "Δp {dp} Pa vs weight {weight} Pa"
    );

    let mut curve = Vec::new();
    for fraction in [1.6, 1.3, 1.1, 0.95, 0.8, 0.65, 0.5, 0.35, 0.2] {
        let u = fraction * umf;
        let scene = common::scene(bed_case(&bed, u, false, 0.25, 0.0));
        let (result, state) = run(scene, particles);
        particles = state;
        let dp = result.pressure_drop.expect("pressure drop").mean;
        println!(
            "U/umf {fraction}: dp {dp:.1} Pa ({:.3} of weight)",
            dp / weight
        );
        curve.push((u, dp));
    }
    // Packed branch: points clearly below the plateau; least squares of
    // Δp = aU + bU² (normal equations).
    let packed: Vec<(f64, f64)> = curve
        .iter()
        .copied()
        .filter(|p| p.1 < 0.85 * weight)
        .collect();
    assert!(packed.len() >= 3, "too few packed points: {curve:?}");
    let (mut s22, mut s23, mut s33, mut s2p, mut s3p) = (0.0, 0.0, 0.0, 0.0, 0.0);
    for &(u, p) in &packed {
        s22 += u * u;
        s23 += u * u * u;
        s33 += u.powi(4);
        s2p += u * p;
        s3p += u * u * p;
    }
    let det = s22 * s33 - s23 * s23;
    let a = (s2p * s33 - s3p * s23) / det;
    let b = (s22 * s3p - s23 * s2p) / det;
    // The fluidized plateau is the buoyant weight (checked in (a)); the
    // points above u_mf scatter about it with the bubbles and slugs.
    let plateau = weight;
    let u_break = if b.abs() < 1e-12 {
        plateau / a
    } else {
        (-a + (a * a + 4.0 * b * plateau).sqrt()) / (2.0 * b)
    };
    println!("break {u_break:.3} m/s vs Wen-Yu {umf:.3} m/s (plateau {plateau:.1} Pa)");
    assert!(
        (u_break / umf - 1.0).abs() < 0.15,
        "break {u_break} vs Wen–Yu {umf}"
    );
}

/// Test 8: a small spouted bed (2000 spheres of 2 mm in a 0.06 × 0.012 m
/// slab, a 0.01 m central jet at 1.3 u_mf superficial, k–ε) forms a spout:
/// after 0.5 s the porosity of the column above the orifice, over the static
/// bed height, exceeds the annulus porosity (|x − W/2| > W/4) by at least 0.2.
#[test]
fn jet_opens_a_spout() {
    let (width, depth, jet) = (0.06, 0.012, 0.01);
    let case = json!({
        "name": "small spouted bed",
        "bed": {"width": width, "height": 0.3, "depth": depth,
                "inlet": {"kind": "jet", "width": jet, "ramp": 0.05}},
        "species": [{"name": "glass", "diameter": D, "density": RHO_P, "count": 2000}],
        "physics": {"gas": true, "turbulence": "k-epsilon"},
        "gas": {"u_over_umf": 1.3},
        "run": {"duration": 0.5, "sample_interval": 0.01, "seed": 2}
    });
    let mut sim = Simulation::new(common::scene(case));
    let result = sim.run(&mut NoObserver).expect("the bed spouts");
    let h0 = result.settling.bed_height;
    let p = sim.particles();
    let porosity = |inside: &dyn Fn(f64) -> bool, region_width: f64| {
        let solid: f64 = (0..p.len())
            .filter(|&i| inside(p.position[i].x) && p.position[i].y < h0)
            .map(|i| std::f64::consts::PI / 6.0 * (2.0 * p.radius[i]).powi(3))
            .sum();
        1.0 - solid / (region_width * h0 * depth)
    };
    let spout = porosity(&|x| (x - 0.5 * width).abs() < 0.5 * jet, jet);
    let annulus = porosity(&|x| (x - 0.5 * width).abs() > 0.25 * width, 0.5 * width);
    println!("static bed {h0:.4} m: spout porosity {spout:.3}, annulus {annulus:.3}");
    assert!(spout - annulus >= 0.2, "spout {spout} vs annulus {annulus}");
}

/// A 400-particle binary spouted bed with k–ε and both lifts, `duration` s
/// of run sampled every 0.01 s.
fn small_spouted_bed(duration: f64) -> Value {
    json!({
        "name": "small spouted bed",
        "bed": {"width": 0.03, "height": 0.12, "depth": 0.006,
                "inlet": {"kind": "jet", "width": 0.006, "ramp": 0.01}},
        "species": [{"name": "flotsam", "diameter": D, "density": 1200.0, "count": 200},
                    {"name": "jetsam", "diameter": D, "density": RHO_P, "count": 200}],
        "initial": "segregated",
        "physics": {"gas": true, "turbulence": "k-epsilon", "saffman": true, "magnus": true},
        "gas": {"u_over_umf": 1.5},
        "run": {"duration": duration, "sample_interval": 0.01, "seed": 3}
    })
}

/// `step_many(n)` runs each gas step beside the DEM steps that follow it
/// (on two threads, side by side): it must give, to the bit, what `n` calls
/// of `step` give on one thread, particles and gas alike, from a start
/// between exchanges (the first span is short) and over several exchanges.
#[test]
fn gas_steps_beside_dem_steps_give_the_same_bits() {
    let case = small_spouted_bed(0.05);
    let (one, two) = common::pools();
    let settled = |pool: &rayon::ThreadPool| {
        let mut sim = Simulation::new(common::scene(case.clone()));
        pool.install(|| sim.settle()).expect("the bed settles");
        sim
    };
    let (mut single, mut beside) = (settled(&one), settled(&two));
    let substeps = u64::from(
        common::scene(case.clone())
            .coupling
            .as_ref()
            .map(|c| c.substeps)
            .expect("the case has gas"),
    );
    assert!(substeps > 2, "the spans must be longer than one step");
    let first = substeps / 2 + 1;
    let rest = 5 * substeps + 3;
    one.install(|| {
        for _ in 0..first + rest {
            single.step().expect("single steps");
        }
    });
    two.install(|| {
        beside.step().expect("one step");
        beside.step_many(first - 1).expect("the first span");
        beside.step_many(rest).expect("the rest");
    });
    assert_eq!(single.steps(), beside.steps());
    let (a, b) = (single.particles(), beside.particles());
    // Compared in place (a failure would print every particle).
    assert!(a.position == b.position, "positions differ");
    assert!(a.velocity == b.velocity, "velocities differ");
    assert!(a.angular_velocity == b.angular_velocity, "spins differ");
    let gas = |sim: &Simulation| {
        let c = sim.coupling().expect("coupled");
        (
            c.exchanges(),
            c.gas().u().to_vec(),
            c.gas().v().to_vec(),
            c.gas().p().to_vec(),
        )
    };
    let (ga, gb) = (gas(&single), gas(&beside));
    assert!(ga.0 >= 6, "{} exchanges", ga.0);
    assert_eq!(ga.0, gb.0, "exchanges");
    assert!(ga == gb, "the gas fields differ");
}

/// A run's spans end on the exchange grid except at a sample or the end
/// (its cancel polls fall on exchanges): at most one gas step per sample
/// runs beside only some of the DEM steps it covers, where polls every 64
/// steps cut one exchange in five or six. The counter does count a
/// `step_many` that ends between two exchanges.
#[test]
fn a_run_keeps_each_gas_step_beside_all_its_dem_steps() {
    let (duration, interval) = (0.02, 0.01);
    let scene = common::scene(small_spouted_bed(duration));
    let substeps = u64::from(scene.coupling.as_ref().expect("gas").substeps);
    let mut sim = Simulation::new(scene);
    sim.run(&mut NoObserver).expect("runs");
    let exchanges = sim.coupling().expect("coupled").exchanges();
    assert!(
        exchanges * substeps > 20 * 64,
        "{exchanges} exchanges: many cancel polls"
    );
    let samples_and_end = (duration / interval).round() as u64 + 1;
    let cut = sim.gas_steps_cut_short();
    assert!(
        cut <= samples_and_end,
        "{cut} gas steps cut short in a run of {exchanges}"
    );
    let before = cut;
    let steps = sim.steps();
    sim.step_many(substeps - steps % substeps)
        .expect("up to the next exchange");
    sim.step_many(1).expect("one more step");
    assert_eq!(
        sim.gas_steps_cut_short(),
        before + 1,
        "a span of one step is short"
    );
}
