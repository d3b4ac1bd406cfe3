//! The mixing index in a run: sampled, delivered to the observer, written to
//! the result; case fields validated.

mod common;

use serde_json::{Value, json};
use spout_solver::mixing::MixingFit;
use spout_solver::result::RunStatus;
use spout_solver::{Case, CaseError, Control, Observer, Sample, Simulation};

/// 300 spheres of two species (glass under plastic) in a small slab.
fn binary_case(initial: &str) -> Value {
    json!({
        "name": "binary",
        "bed": {"width": 0.05, "height": 0.1, "depth": 0.01, "inlet": {"kind": "uniform"}},
        "species": [{"name": "flotsam", "diameter": 0.002, "density": 1000.0, "count": 150},
                    {"name": "jetsam", "diameter": 0.002, "density": 2500.0, "count": 150}],
        "initial": initial,
        "physics": {"gas": false},
        "run": {"duration": 0.02, "sample_interval": 0.002, "seed": 3},
        "mixing": {"cells": [3, 4], "min_particles": 10}
    })
}

#[derive(Default)]
struct Recorder(Vec<Sample>);

impl Observer for Recorder {
    fn sample(&mut self, _sim: &Simulation, s: &Sample) -> Control {
        self.0.push(s.clone());
        Control::Continue
    }
}

fn run(case: Value) -> (Vec<Sample>, spout_solver::RunResult) {
    let mut sim = Simulation::new(common::scene(case));
    let mut rec = Recorder::default();
    let result = sim.run(&mut rec).expect("runs");
    (rec.0, result)
}

#[test]
fn a_segregated_bed_samples_a_low_index_and_a_mixed_bed_a_high_one() {
    let (samples, result) = run(binary_case("segregated"));
    assert_eq!(result.status, RunStatus::Completed);
    let mixing = result.mixing.expect("binary: mixing reported");
    assert_eq!(mixing.series.len(), samples.len());
    assert_eq!(mixing.cells_total, 12);
    assert!(mixing.cells_used > 0 && mixing.cells_used <= 12);
    for s in &samples {
        let m = s.mixing_index.expect("defined");
        assert!(m < 0.3, "segregated bed: M = {m}");
    }
    // Without gas nothing mixes: the series is flat, and the fit says so
    // rather than inventing an equilibrium.
    assert!(
        matches!(mixing.fit, MixingFit::NotConverged { .. }),
        "{:?}",
        mixing.fit
    );
    let json = serde_json::to_value(&mixing).expect("serialises");
    assert_eq!(json["fit"], "not converged");
    assert!(json["series"].is_array() && json["cells_used"].is_number());

    let (samples, _) = run(binary_case("mixed"));
    for s in &samples {
        let m = s.mixing_index.expect("defined");
        assert!(m > 0.6, "mixed bed: M = {m}");
    }
}

#[test]
fn a_single_species_bed_has_no_mixing_index() {
    let mut case = binary_case("mixed");
    case["species"] =
        json!([{"name": "glass", "diameter": 0.002, "density": 2500.0, "count": 200}]);
    let (samples, result) = run(case);
    assert!(samples.iter().all(|s| s.mixing_index.is_none()));
    assert!(result.mixing.is_none());
    let json = serde_json::to_value(&result).expect("serialises");
    assert!(json["mixing"].is_null());
}

#[test]
fn stop_at_equilibrium_does_not_stop_a_bed_that_does_not_mix() {
    let mut case = binary_case("segregated");
    case["run"]["stop_at_equilibrium"] = json!(true);
    let (samples, result) = run(case);
    assert_eq!(result.status, RunStatus::Completed);
    assert_eq!(samples.len(), 11);
}

fn field_of(err: CaseError) -> Vec<String> {
    match err {
        CaseError::Schema { field, .. } => vec![field],
        CaseError::Invalid(errors) => errors.into_iter().map(|e| e.field).collect(),
        CaseError::Syntax { message } => vec![message],
    }
}

#[test]
fn mixing_fields_have_defaults_and_are_validated() {
    let mut case = binary_case("mixed");
    case["mixing"] = json!({});
    let c = Case::from_value(case.clone()).expect("parses");
    assert_eq!(c.mixing.min_particles, 10);
    assert_eq!(
        c.mixing.fraction,
        spout_solver::case::MixingFraction::Number
    );
    assert!(!c.run.stop_at_equilibrium);

    case["mixing"] = json!({"min_particles": 1});
    let err = Case::from_value(case.clone())
        .expect("parses")
        .validate()
        .expect_err("rejected");
    assert_eq!(field_of(err), ["mixing.min_particles"]);
    case["mixing"] = json!({"min_particles": 301});
    let err = Case::from_value(case.clone())
        .expect("parses")
        .validate()
        .expect_err("rejected");
    assert_eq!(field_of(err), ["mixing.min_particles"]);
    case["mixing"] = json!({"fraction": "mass"});
    let err = Case::from_value(case.clone()).expect_err("rejected");
    assert_eq!(field_of(err), ["mixing.fraction"]);
    case["mixing"] = json!({"fraction": "volume"});
    let c = Case::from_value(case).expect("parses");
    assert_eq!(
        c.mixing.fraction,
        spout_solver::case::MixingFraction::Volume
    );
    c.validate().expect("valid");
}

/// A closed box of elastic, frictionless spheres shaken hard (random
/// velocities of up to 0.6 m/s, a granular gas): starting segregated, the
/// species mix for real, M rises from < 0.2 to above 0.6, and with
/// `run.stop_at_equilibrium` the run ends early once Me is stable.
#[test]
fn a_shaken_segregated_box_mixes_and_stops_at_equilibrium() {
    use nalgebra::Vector3;
    use rand::{Rng, SeedableRng};
    let mut case = binary_case("segregated");
    case["bed"]["height"] = json!(0.06);
    case["contact"] = json!({"stiffness": 1000.0, "restitution": 1.0, "friction": 0.0,
        "wall_restitution": 1.0, "wall_friction": 0.0});
    case["run"] = json!({"duration": 3.0, "sample_interval": 0.01, "seed": 5,
        "stop_at_equilibrium": true});
    let mut scene = common::scene(case);
    scene.closed_top = true;
    let mut particles = Simulation::new(scene.clone()).particles().clone();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(9);
    for v in particles.velocity.iter_mut() {
        *v = Vector3::new(
            rng.gen_range(-0.6..0.6),
            rng.gen_range(-0.6..0.6),
            rng.gen_range(-0.6..0.6),
        );
    }
    let mut sim = Simulation::with_particles(scene, particles);
    let mut rec = Recorder::default();
    let result = sim.run(&mut rec).expect("runs");
    let mixing = result.mixing.expect("binary");
    let first = mixing.series[0][1];
    assert!(first < 0.2, "starts segregated: M0 = {first}");
    assert_eq!(result.status, RunStatus::Equilibrium, "{:?}", mixing.fit);
    assert!(
        result.simulated_time < 3.0 - 0.1,
        "stopped early: {}",
        result.simulated_time
    );
    match mixing.fit {
        MixingFit::Converged {
            equilibrium,
            decay_rate,
            ..
        } => {
            // Heavier jetsam sinks in the gravitating gas: mixed, not fully.
            assert!(equilibrium > 0.6 && equilibrium < 1.1, "Me = {equilibrium}");
            assert!(decay_rate * result.simulated_time >= 3.0);
        }
        other => panic!("{other:?}"),
    }
}
