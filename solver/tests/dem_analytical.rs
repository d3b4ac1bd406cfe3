//! DEM against analytical values: restitution, contact duration, rolling.

mod common;

use common::{base_case, particles, scene, slot};
use nalgebra::Vector3;
use spout_solver::Simulation;
use spout_solver::case::{Contact, ContactLaw};
use spout_solver::dem::contact::contact_time;
use spout_solver::scene::DEFAULT_DT_FRACTION;

/// Result of one isolated collision.
struct Collision {
    restitution: f64,
    duration: f64,
    expected_duration: f64,
}

/// Head-on collision of two equal spheres (or one sphere with the bottom
/// wall), gravity off, friction irrelevant (no tangential motion). The
/// contact start and end are interpolated linearly between steps.
///
/// The step is t_c/200 of the particle pair. The dashpot force jumps at the
/// start and end of a contact, so the rebound carries an O(dt) error that
/// depends on where in a step the contact begins: about ±0.6% for e = 0.5 at
/// t_c/100 and up to ±1.2% at t_c/50 (measured with a replica of the
/// integrator); at t_c/200 it is below 0.3%. (The default step, t_c/15, is
/// checked in `restitution_at_the_default_step`.) `law` is the case's
/// `contact.law`.
fn collide(e: f64, wall: bool, law: &str) -> Collision {
    collide_at(e, wall, Some(200.0), 0.0, law)
}

/// [`collide`] at a step of t_c/`steps_per_contact` of the particle pair
/// (`None`: the default step), the bodies `phase` (0–1) of a step's travel
/// closer, so that the contact begins at another point within a step.
fn collide_at(
    e: f64,
    wall: bool,
    steps_per_contact: Option<f64>,
    phase: f64,
    law: &str,
) -> Collision {
    let mut case = base_case();
    case["contact"]["law"] = law.into();
    case["contact"]["restitution"] = e.into();
    case["contact"]["wall_restitution"] = e.into();
    let probe = scene(case.clone());
    let s = &probe.species[0];
    let t_pair = contact_time(probe.case.contact.stiffness, 0.5 * s.mass, e);
    if let Some(n) = steps_per_contact {
        case["numerics"] = serde_json::json!({"dt_dem": t_pair / n});
    }
    let mut scene = scene(case);
    scene.gravity = Vector3::zeros();
    let s = scene.species[0].clone();
    let r = 0.5 * s.diameter;
    let v0 = 0.3;
    let z = 0.5 * scene.depth;
    let shift = phase * v0 * scene.dt;
    let bodies = if wall {
        vec![(
            Vector3::new(0.025, r + 0.0005 - shift, z),
            Vector3::new(0.0, -v0, 0.0),
        )]
    } else {
        vec![
            (Vector3::new(0.02, 0.05, z), Vector3::new(v0, 0.0, 0.0)),
            (
                Vector3::new(0.02 + 2.0 * r + 0.001 - 2.0 * shift, 0.05, z),
                Vector3::new(-v0, 0.0, 0.0),
            ),
        ]
    };
    let p = particles(&scene, &bodies);
    let dt = scene.dt;
    let m_eff = if wall { s.mass } else { 0.5 * s.mass };
    let expected_duration = contact_time(scene.case.contact.stiffness, m_eff, e);
    let mut sim = Simulation::with_particles(scene, p);
    let gap = |sim: &Simulation| -> f64 {
        let p = sim.particles();
        if wall {
            p.position[slot(p, 0)].y - r
        } else {
            (p.position[slot(p, 1)] - p.position[slot(p, 0)]).norm() - 2.0 * r
        }
    };
    let approach = |sim: &Simulation| -> f64 {
        let p = sim.particles();
        if wall {
            -p.velocity[slot(p, 0)].y
        } else {
            p.velocity[slot(p, 0)].x - p.velocity[slot(p, 1)].x
        }
    };
    let before = approach(&sim);
    let (mut t_in, mut t_out) = (None, None);
    let mut prev = gap(&sim);
    for step in 1..200_000u64 {
        sim.step().expect("collision step");
        let g = gap(&sim);
        let t = step as f64 * dt;
        if t_in.is_none() && g < 0.0 {
            t_in = Some(t - dt * g / (g - prev));
        }
        if t_in.is_some() && g >= 0.0 {
            t_out = Some(t - dt * g / (g - prev));
            // A few steps more so the velocity is taken after separation.
            sim.step().expect("step");
            break;
        }
        prev = g;
    }
    let after = approach(&sim);
    Collision {
        restitution: -after / before,
        duration: t_out.expect("bodies separate") - t_in.expect("bodies touch"),
        expected_duration,
    }
}

/// Asserts the rebound restitution within `restitution_tol` of `e` and the
/// contact duration within `duration_tol` of the formula (both relative).
fn assert_collision(c: &Collision, e: f64, restitution_tol: f64, duration_tol: f64, what: &str) {
    assert!(
        (c.restitution - e).abs() <= restitution_tol * e,
        "{what}: measured {:.5}",
        c.restitution
    );
    assert!(
        (c.duration / c.expected_duration - 1.0).abs() <= duration_tol,
        "{what}: contact lasted {:.4e} s, formula {:.4e} s",
        c.duration,
        c.expected_duration
    );
}

/// The linear law within 0.5% of e; the kick-window law (the default)
/// within 0.1%
/// (its error is second order in the step: 0.01% at t_c/200 over 64
/// contact phases, see `kick_window_restitution_at_t_c_over_20`).
#[test]
fn head_on_restitution_and_contact_duration() {
    for (law, tol) in [
        ("linear_spring_dashpot", 0.005),
        ("kick_window_spring_dashpot", 0.001),
    ] {
        for wall in [false, true] {
            for e in [0.5, 0.9, 1.0] {
                let c = collide(e, wall, law);
                let what = if wall {
                    "particle-wall"
                } else {
                    "particle-particle"
                };
                assert_collision(&c, e, tol, 0.01, &format!("{law}: {what} e = {e}"));
            }
        }
    }
}

/// The worst relative restitution error over 64 contact phases within a
/// step (particle–particle and particle–wall, e = 0.5 and 0.9) with the
/// contact law `law` at a step of t_c/`steps_per_contact` (`None`: the
/// default step), each collision also checked against `restitution_tol`
/// and its duration within 2% of the formula.
fn worst_restitution(law: &str, steps_per_contact: Option<f64>, restitution_tol: f64) -> f64 {
    const PHASES: u32 = 64;
    let mut worst: f64 = 0.0;
    for wall in [false, true] {
        for e in [0.5, 0.9] {
            for k in 0..PHASES {
                let phase = k as f64 / PHASES as f64;
                let c = collide_at(e, wall, steps_per_contact, phase, law);
                worst = worst.max((c.restitution / e - 1.0).abs());
                let what = format!(
                    "{law}, t_c/{steps_per_contact:?}, wall {wall}, e = {e}, phase {k}/{PHASES}"
                );
                assert_collision(&c, e, restitution_tol, 0.02, &what);
            }
        }
    }
    worst
}

/// At the default step (t_c/15 of the stiffest pair since 2026-12-24,
/// chosen by the fidelity study, docs/fidelity.md) with the default law
/// (the kick-window law, `contact.law = "kick_window_spring_dashpot"`,
/// [`spout_solver::dem::contact::KickWindowSpringDashpot`]): the law
/// weights the dashpot by the share of each step's kick window the bodies
/// touch, so that the step a contact ends in no longer pulls the
/// separating bodies for the whole step. Sixty-four contact phases within
/// a step, so that the unlucky ones are met: worst 1.66% (6.0% with the
/// linear law, docs/dem.md). Bound 2%; the duration stays within 2% of the
/// formula.
#[test]
fn restitution_at_the_default_step() {
    assert_eq!(
        Contact::default().law,
        ContactLaw::KickWindowSpringDashpot,
        "the default law"
    );
    assert_eq!(DEFAULT_DT_FRACTION, 1.0 / 15.0, "the default step");
    let worst = worst_restitution("kick_window_spring_dashpot", None, 0.02);
    println!(
        "worst restitution error at the default step: {:.2}%",
        100.0 * worst
    );
}

/// The kick-window law's error is second order in the step: over 64
/// contact phases, worst 0.93% at t_c/20 (1.66% at the default t_c/15,
/// above; 0.01% at t_c/200, 0.15% at t_c/50, 3.8% at t_c/10, measured
/// with `worst_restitution`). Bound 2%.
#[test]
fn kick_window_restitution_at_t_c_over_20() {
    let worst = worst_restitution("kick_window_spring_dashpot", Some(20.0), 0.02);
    println!(
        "kick-window law, worst restitution error at t_c/20: {:.2}%",
        100.0 * worst
    );
}

/// The linear law (`contact.law = "linear_spring_dashpot"`, the default
/// before 2026-12-24) at t_c/20, its default step then: a single
/// collision's restitution carries the O(dt) error of the dashpot's jump,
/// which depends on where in a step the contact begins and ends
/// (docs/dem.md): in the phases where the contact lasts one step more,
/// that step's unclipped dashpot pulls the separating bodies for a whole
/// step. Worst 4.06% here (particle–wall, e = 0.5; eight phases found
/// 4.0%), 8.6–9.8% at t_c/18…/16 in a replica of the scheme (docs/dem.md;
/// at t_c/18 this test fails, particle–particle e = 0.5 at 0.457). The
/// bound is 5%.
#[test]
fn linear_law_restitution_at_t_c_over_20() {
    let worst = worst_restitution("linear_spring_dashpot", Some(20.0), 0.05);
    println!(
        "linear law, worst restitution error at t_c/20: {:.2}%",
        100.0 * worst
    );
}

/// A sphere (or disk) sliding on the bottom with v0 and no spin: Coulomb
/// friction decelerates it and spins it up until it rolls, at
/// v = v0 / (1 + I/(m r²)): 5/7 v0 for a sphere, 2/3 v0 for a disk.
fn rolling_speed(disk: bool) -> (f64, f64) {
    let mut case = base_case();
    if disk {
        case["physics"]["dimension"] = "disk".into();
    }
    let scene = scene(case);
    let s = scene.species[0].clone();
    let r = 0.5 * s.diameter;
    let v0 = 0.2;
    // Resting on the bottom at its static overlap m g / k.
    let sag = s.mass * 9.81 / scene.case.contact.stiffness;
    let z = if disk { 0.0 } else { 0.5 * scene.depth };
    let p = particles(
        &scene,
        &[(Vector3::new(0.01, r - sag, z), Vector3::new(v0, 0.0, 0.0))],
    );
    let dt = scene.dt;
    let mut sim = Simulation::with_particles(scene, p);
    // Sliding lasts v0 / ((1 + m r²/I) μ g) ≈ 20 ms here; run 100 ms.
    let steps = (0.1 / dt) as usize;
    for _ in 0..steps {
        sim.step().expect("rolling step");
    }
    let p = sim.particles();
    let v = p.velocity[0].x;
    let omega = -p.angular_velocity[0].z;
    assert!(
        (v - omega * r).abs() < 1e-3 * v0,
        "not rolling: v = {v}, ω r = {}",
        omega * r
    );
    (v / v0, if disk { 2.0 / 3.0 } else { 5.0 / 7.0 })
}

#[test]
fn sliding_sphere_rolls_at_five_sevenths() {
    let (ratio, expected) = rolling_speed(false);
    assert!(
        (ratio / expected - 1.0).abs() < 0.01,
        "v/v0 = {ratio:.5}, expected {expected:.5}"
    );
}

#[test]
fn sliding_disk_rolls_at_two_thirds() {
    let (ratio, expected) = rolling_speed(true);
    assert!(
        (ratio / expected - 1.0).abs() < 0.01,
        "v/v0 = {ratio:.5}, expected {expected:.5}"
    );
}
