//! DEM against conservation laws: energy, static equilibrium, determinism,
//! and the runtime guards.

mod common;

use common::{base_case, pools, scene};
use nalgebra::Vector3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use spout_solver::simulation::StepMode;
use spout_solver::{SimError, Simulation};

/// 1000 elastic (e = 1), frictionless particles with random velocities in a
/// closed box under gravity: kinetic + potential + spring energy is conserved
/// by the symplectic integrator (within 0.5% over 10,000 steps).
#[test]
fn elastic_frictionless_gas_conserves_energy() {
    let mut case = base_case();
    case["species"][0]["count"] = 1000.into();
    case["bed"]["width"] = 0.06.into();
    case["bed"]["height"] = 0.08.into();
    case["contact"] = serde_json::json!({"stiffness": 1000.0, "restitution": 1.0, "friction": 0.0,
        "wall_restitution": 1.0, "wall_friction": 0.0});
    let mut scene = scene(case);
    scene.closed_top = true;
    let mut sim = Simulation::new(scene);
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    for v in sim.particles_mut().velocity.iter_mut() {
        *v = Vector3::new(
            rng.gen_range(-0.3..0.3),
            rng.gen_range(-0.3..0.3),
            rng.gen_range(-0.3..0.3),
        );
    }
    sim.refresh_forces(false);
    let e0 = sim.energy();
    let mut worst: f64 = 0.0;
    for step in 1..=10_000 {
        sim.step().expect("elastic step");
        if step % 500 == 0 {
            let e = sim.energy().total();
            worst = worst.max((e / e0.total() - 1.0).abs());
        }
    }
    // The test means something only if kinetic energy is a fair share of the total.
    let kinetic = e0.translational / e0.total();
    assert!(kinetic > 0.05, "kinetic share {kinetic}");
    assert!(worst < 0.005, "energy drifted by {:.3}%", 100.0 * worst);
}

/// A settled bed of 2000 particles: the walls carry the whole weight
/// (within 0.5%) and nothing moves faster than 1e-3 m/s.
#[test]
fn settled_bed_rests_on_the_walls() {
    let mut case = base_case();
    case["species"][0]["count"] = 2000.into();
    let scene = scene(case);
    let weight: f64 = scene
        .species
        .iter()
        .map(|s| s.mass * s.count as f64 * 9.81)
        .sum();
    let mut sim = Simulation::new(scene);
    let report = sim.settle().expect("settles");
    assert!(report.at_rest, "did not come to rest: {report:?}");
    for _ in 0..100 {
        sim.step().expect("step");
    }
    let lift = sim.total_wall_force().y;
    assert!(
        (lift / weight - 1.0).abs() < 0.005,
        "walls carry {lift:.6} N of {weight:.6} N"
    );
    assert!(sim.max_speed() < 1e-3, "max speed {}", sim.max_speed());
}

/// One falling, colliding bed run with 1 and with 2 threads: bit-identical.
#[test]
fn one_and_two_threads_give_identical_states() {
    let mut case = base_case();
    case["species"] = serde_json::json!([
        {"name": "flotsam", "diameter": 0.0015, "density": 1000.0, "count": 2500},
        {"name": "jetsam", "diameter": 0.002, "density": 2500.0, "count": 1500}
    ]);
    case["initial"] = "mixed".into();
    case["bed"]["height"] = 0.2.into();
    let scene = scene(case);
    let (one, two) = pools();
    let run = |pool: &rayon::ThreadPool| {
        pool.install(|| {
            let mut sim = Simulation::new(scene.clone());
            // Stir the bed so that contacts, rebuilds and reorders all happen.
            let mut rng = ChaCha8Rng::seed_from_u64(11);
            for v in sim.particles_mut().velocity.iter_mut() {
                *v = Vector3::new(
                    rng.gen_range(-1.0..1.0),
                    rng.gen_range(-1.0..1.0),
                    rng.gen_range(-1.0..1.0),
                );
            }
            sim.refresh_forces(false);
            for _ in 0..2000 {
                sim.step().expect("step");
            }
            let p = sim.particles();
            let mut state: Vec<(u32, [u64; 6])> = (0..p.len())
                .map(|i| {
                    let (x, v) = (p.position[i], p.velocity[i]);
                    (p.id[i], [x.x, x.y, x.z, v.x, v.y, v.z].map(|c| c.to_bits()))
                })
                .collect();
            state.sort_unstable_by_key(|s| s.0);
            (state, sim.neighbours().builds, sim.max_speed())
        })
    };
    let (a, builds_a, speed_a) = run(&one);
    let (b, builds_b, _) = run(&two);
    // The bed really moved (and the lists were rebuilt) during the 2000 steps.
    assert!(
        speed_a > 0.05 && builds_a > 2,
        "speed {speed_a}, builds {builds_a}"
    );
    assert_eq!(builds_a, builds_b);
    assert!(a == b, "states differ between 1 and 2 threads");
}

/// The step in one sweep (`dem::sweep`, here shared out block by block on
/// 2 threads, and on 1 thread with its rings of contact records and
/// accumulators) gives, bit for bit,
/// the staged step's states: a stirred binary bed of 12,000 particles (12
/// blocks of rows) with contacts, wall contacts, rebuilds and reorders.
#[test]
fn the_swept_step_gives_the_staged_steps_bits() {
    let mut case = base_case();
    case["species"] = serde_json::json!([
        {"name": "flotsam", "diameter": 0.0015, "density": 1000.0, "count": 8000},
        {"name": "jetsam", "diameter": 0.002, "density": 2500.0, "count": 4000}
    ]);
    case["initial"] = "mixed".into();
    case["bed"]["width"] = 0.1.into();
    case["bed"]["height"] = 0.3.into();
    let scene = scene(case);
    let (one, two) = pools();
    let run = |pool: &rayon::ThreadPool, mode: StepMode| {
        pool.install(|| {
            let mut sim = Simulation::new(scene.clone());
            sim.set_step_mode(mode);
            let mut rng = ChaCha8Rng::seed_from_u64(5);
            for v in sim.particles_mut().velocity.iter_mut() {
                *v = Vector3::new(
                    rng.gen_range(-0.5..0.5),
                    rng.gen_range(-0.5..0.5),
                    rng.gen_range(-0.5..0.5),
                );
            }
            sim.refresh_forces(false);
            for _ in 0..600 {
                sim.step().expect("step");
            }
            let p = sim.particles();
            let state: Vec<[u64; 10]> = (0..p.len())
                .map(|i| {
                    let (x, v, w) = (p.position[i], p.velocity[i], p.angular_velocity[i]);
                    [
                        p.id[i] as u64,
                        x.x.to_bits(),
                        x.y.to_bits(),
                        x.z.to_bits(),
                        v.x.to_bits(),
                        v.y.to_bits(),
                        v.z.to_bits(),
                        w.x.to_bits(),
                        w.y.to_bits(),
                        w.z.to_bits(),
                    ]
                })
                .collect();
            (
                state,
                sim.neighbours().builds,
                sim.swept_steps(),
                sim.sweep_threads(),
                (sim.sweep_ring_blocks(), sim.sweep_accumulator_slots()),
            )
        })
    };
    let (staged, builds, swept_none, _, _) = run(&two, StepMode::Staged);
    let (swept2, builds2, swept_two, threads_two, ring_two) = run(&two, StepMode::Swept);
    let (swept1, _, swept_one, threads_one, ring_one) = run(&one, StepMode::Swept);
    assert_eq!(swept_none, 0);
    // Most steps ran in one sweep, shared out on 2 threads, and on 1 thread
    // with the contact records in a ring; the lists were rebuilt several
    // times (those steps are staged).
    assert!(builds > 3, "builds {builds}");
    assert!(
        swept_two > 400 && swept_one > 400,
        "swept {swept_two}, {swept_one} of 600"
    );
    assert_eq!((threads_two, threads_one), (2, 1));
    assert!(
        ring_two == (0, 0)
            && ring_one.0 > 0
            && ring_one.0 < 12
            && ring_one.1 > 0
            && ring_one.1 < 12,
        "ring and accumulator slots {ring_two:?}, {ring_one:?}"
    );
    assert_eq!(builds, builds2);
    assert!(
        staged == swept2,
        "2 threads: swept and staged states differ"
    );
    assert!(staged == swept1, "1 thread: swept and staged states differ");
}

#[test]
fn unstable_step_is_rejected_at_validation() {
    let probe = scene(base_case());
    let mut case = base_case();
    case["numerics"] = serde_json::json!({"dt_dem": probe.contact_time / 2.0});
    let err = spout_solver::Case::from_value(case)
        .expect("parses")
        .validate()
        .expect_err("t_c/2 must be rejected");
    assert_eq!(err.field(), Some("numerics.dt_dem"));
    let text = err.to_string();
    assert!(text.contains("t_c/5"), "{text}");
}

#[test]
fn a_nan_stops_the_run_with_a_typed_error() {
    let scene = scene(base_case());
    let mut sim = Simulation::new(scene);
    sim.settle().expect("settles");
    let slot = 17;
    let id = sim.particles().id[slot];
    sim.particles_mut().external_force[slot] = Vector3::new(f64::NAN, 0.0, 0.0);
    let mut outcome = Ok(());
    for _ in 0..3 {
        outcome = sim.step();
        if outcome.is_err() {
            break;
        }
    }
    match outcome {
        Err(SimError::NonFinite { particle, .. }) => assert_eq!(particle, id),
        other => panic!("expected NonFinite, got {other:?}"),
    }
    // Nothing in the state after the failed step may be used: the run refuses.
    assert!(sim.particles().position.iter().all(|x| x.y.is_finite()) || outcome.is_err());
}

/// A runtime blow-up (test hook: the step pushed beyond the validated limit)
/// is caught by the overlap or domain guard, never left to produce NaN.
#[test]
fn a_blow_up_is_caught_by_a_guard() {
    let mut sc = scene(base_case());
    sc.dt = sc.contact_time * 2.0;
    let mut sim = Simulation::new(sc);
    let mut caught = None;
    for _ in 0..200_000 {
        if let Err(e) = sim.step() {
            caught = Some(e);
            break;
        }
    }
    match caught {
        Some(
            SimError::ExcessiveOverlap { .. }
            | SimError::OutsideDomain { .. }
            | SimError::EscapedTop { .. },
        ) => {}
        other => panic!("expected a guard to stop the run, got {other:?}"),
    }
}

/// A particle thrown upwards leaves through the open top: typed error.
#[test]
fn escaping_through_the_top_is_an_error() {
    let mut sim = Simulation::new(scene(base_case()));
    sim.settle().expect("settles");
    sim.particles_mut().velocity[0] = Vector3::new(0.0, 50.0, 0.0);
    sim.particles_mut().refresh_contact_view();
    let mut err = None;
    for _ in 0..100_000 {
        if let Err(e) = sim.step() {
            err = Some(e);
            break;
        }
    }
    assert!(
        matches!(err, Some(SimError::EscapedTop { .. })),
        "got {err:?}"
    );
}

/// A bed let go from its lattice is slow at the first rest check (g·200·dt
/// ≈ 0.02 m/s at dt = 1e-5 s): with a loose rest speed of 0.05 m/s it must
/// still fall before it counts as settled (the bug: settling "ended" after
/// 200 steps with the lattice's bed height).
#[test]
fn a_loose_rest_speed_still_lets_the_bed_fall() {
    let mut case = base_case();
    case["species"][0]["count"] = serde_json::json!(600); // about 7 layers
    let mut scene = scene(case);
    scene.settle_speed = 0.05;
    let mut sim = Simulation::new(scene);
    let lattice_height = sim.bed_height();
    let report = sim.settle().expect("settles");
    assert!(report.at_rest, "{report:?}");
    assert!(
        report.steps > 200,
        "settling ended at the first check: {report:?}"
    );
    // The bed has fallen and packed: its height is clearly below the
    // lattice's (spacing 1.05 d, so at least a few % lower when packed).
    assert!(
        report.bed_height < 0.97 * lattice_height,
        "bed height {} m against {} m on the lattice",
        report.bed_height,
        lattice_height
    );
}
