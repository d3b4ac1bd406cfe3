//! Checkpoint and resume (issue 7): a run stopped, written to bytes, read
//! back and continued must be the run that never stopped, bit for bit.
//!
//! The case has everything that carries state from step to step: two
//! species (Lacey series), coupled gas with k–ε and both lift forces, the
//! inlet ramp (read from the gas clock), time averaging (accumulator and
//! its half-window chunks), pair and wall springs and the neighbour list
//! (the bed is spouting, so contacts open and close and the list is
//! rebuilt). Positions are compared by particle id, exactly (`==` on f64),
//! as are the series, the averages and the gas fields.

mod common;

use serde_json::json;
use spout_solver::checkpoint::{Checkpoint, CheckpointError};
use spout_solver::simulation::NoObserver;
use spout_solver::{Control, Observer, RunResult, Sample, Scene, Simulation};

fn case(duration: f64) -> serde_json::Value {
    json!({
        "name": "checkpoint",
        "bed": {"width": 0.03, "height": 0.12, "depth": 0.008,
                "inlet": {"kind": "jet", "width": 0.006, "ramp": 0.02}},
        "species": [{"name": "light", "diameter": 0.002, "density": 1500.0, "count": 200},
                    {"name": "heavy", "diameter": 0.002, "density": 2500.0, "count": 200}],
        "initial": "segregated",
        "physics": {"gas": true, "turbulence": "k-epsilon", "saffman": true, "magnus": true},
        "gas": {"u_over_umf": 1.6},
        "mixing": {"cells": [2, 2], "min_particles": 5},
        "averaging": {"start": 0.0, "cells": [6, 12]},
        "run": {"duration": duration, "sample_interval": 0.005, "seed": 3}
    })
}

const DURATION: f64 = 0.06;

/// Samples fall on the DEM step nearest their time, up to half a step
/// before it (`Simulation::run`); a sample "at or after" `at` is one at or
/// after `at − SAMPLE_SLACK`, s (more than half a step, much less than the
/// 0.005 s between samples).
const SAMPLE_SLACK: f64 = 1e-4;

/// Takes a checkpoint (as bytes) at the first sample at or after `at`.
struct TakeAt {
    at: f64,
    bytes: Option<Vec<u8>>,
}

impl Observer for TakeAt {
    fn sample(&mut self, sim: &Simulation, sample: &Sample) -> Control {
        if self.bytes.is_none() && sample.t >= self.at - SAMPLE_SLACK {
            let cp = Checkpoint::of(sim).expect("state");
            self.bytes = Some(cp.to_bytes().expect("encodes"));
        }
        Control::Continue
    }
}

/// Cancels the run (as Ctrl-C would) at the second cancel poll after a
/// sample at or after `at`: the first may fall on the sample's own step
/// (the polls follow the exchange grid), the second is between samples.
struct CancelAt {
    at: f64,
    raised: bool,
    polls_since: u32,
}

impl Observer for CancelAt {
    fn sample(&mut self, _sim: &Simulation, sample: &Sample) -> Control {
        self.raised |= sample.t >= self.at - SAMPLE_SLACK;
        Control::Continue
    }
    fn cancelled(&mut self) -> bool {
        if self.raised {
            self.polls_since += 1;
        }
        self.polls_since >= 2
    }
}

fn round_trip(sim: &Simulation, scene: &Scene) -> Simulation {
    let bytes = Checkpoint::of(sim)
        .expect("state")
        .to_bytes()
        .expect("encodes");
    Checkpoint::from_bytes(&bytes)
        .expect("decodes")
        .resume(scene.clone())
        .expect("resumes")
}

/// Positions and velocities by particle id.
fn by_id(sim: &Simulation) -> Vec<[f64; 6]> {
    let p = sim.particles();
    let mut out = vec![[0.0; 6]; p.len()];
    for k in 0..p.len() {
        let (x, v) = (p.position[k], p.velocity[k]);
        out[p.id[k] as usize] = [x.x, x.y, x.z, v.x, v.y, v.z];
    }
    out
}

fn assert_same(a: &Simulation, ra: &RunResult, b: &Simulation, rb: &RunResult, what: &str) {
    assert_eq!(a.steps(), b.steps(), "{what}: steps");
    let (pa, pb) = (by_id(a), by_id(b));
    let differ = pa.iter().zip(&pb).filter(|(x, y)| x != y).count();
    assert_eq!(differ, 0, "{what}: {differ} particles differ");
    let (ga, gb) = (a.coupling().expect("gas"), b.coupling().expect("gas"));
    let (sa, sb) = (ga.gas().state(), gb.gas().state());
    let names = spout_solver::gas::GasState::NAMES;
    let differing: Vec<String> = names
        .iter()
        .zip(sa.fields.iter().zip(&sb.fields))
        // Bitwise: NaN marks unused cells of `wall_diss`.
        .filter(|(_, (x, y))| {
            x.len() != y.len()
                || x.iter()
                    .zip(y.iter())
                    .any(|(a, b)| a.to_bits() != b.to_bits())
        })
        .map(|(n, (x, y))| {
            let d = x
                .iter()
                .zip(y)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0, f64::max);
            format!("{n} (max |diff| {d:.3e})")
        })
        .collect();
    assert!(
        differing.is_empty(),
        "{what}: gas fields differ: {differing:?}"
    );
    assert_eq!(
        (sa.step, sa.time, sa.particle_speed),
        (sb.step, sb.time, sb.particle_speed),
        "{what}: gas counters"
    );
    assert_eq!(ra.bed_height, rb.bed_height, "{what}: bed height series");
    assert_eq!(
        ra.pressure_drop, rb.pressure_drop,
        "{what}: pressure series"
    );
    assert_eq!(
        ra.mixing.as_ref().map(|m| &m.series),
        rb.mixing.as_ref().map(|m| &m.series),
        "{what}: mixing series"
    );
    assert_eq!(ra.averages, rb.averages, "{what}: averages");
    assert_eq!(
        ra.wall_layer_averages, rb.wall_layer_averages,
        "{what}: wall-layer averages"
    );
    assert_eq!(ra.timing.particle_steps, rb.timing.particle_steps, "{what}");
    assert_eq!(ra.status, rb.status, "{what}: status");
}

#[test]
fn a_resumed_run_is_the_run_that_never_stopped() {
    let scene = common::scene(case(DURATION));
    // Settle once; every run below starts from this state (itself a
    // round trip: a checkpoint taken before any run step).
    let mut settled = Simulation::new(scene.clone());
    let report = settled.settle().expect("settles");
    assert!(report.at_rest, "the test bed settles: {report:?}");

    // Straight through.
    let mut straight = round_trip(&settled, &scene);
    let r_straight = straight.run(&mut NoObserver).expect("runs");
    assert!(r_straight.averages.as_ref().is_some_and(|a| a.samples > 10));
    assert!(
        straight.neighbours().builds > 2,
        "the list was rebuilt during the run"
    );
    let moved = by_id(&straight)
        .iter()
        .zip(&by_id(&settled))
        .filter(|(a, b)| (a[1] - b[1]).abs() > 1e-4)
        .count();
    assert!(moved > 20, "the bed moved ({moved} particles > 0.1 mm)");

    // A checkpoint taken at a sample halfway, while the run goes on: the run
    // that took it is not disturbed, and its continuation is the same run.
    let mut taker = round_trip(&settled, &scene);
    let mut obs = TakeAt {
        at: 0.5 * DURATION,
        bytes: None,
    };
    let r_taker = taker.run(&mut obs).expect("runs");
    assert_same(
        &straight,
        &r_straight,
        &taker,
        &r_taker,
        "checkpointing run",
    );
    let bytes = obs.bytes.expect("a checkpoint was taken");
    let cp = Checkpoint::from_bytes(&bytes).expect("decodes");
    assert!(
        (cp.time - 0.5 * DURATION).abs() < 1e-3,
        "taken at {}",
        cp.time
    );
    // The checkpoint keeps the stage times of the steps before it, so the
    // resumed run's stage shares cover all its steps, like the straight run's.
    let at_checkpoint = cp
        .state
        .progress
        .as_ref()
        .and_then(|p| p.stage_time)
        .expect("stage times kept");
    assert!(at_checkpoint.steps > 0 && at_checkpoint.seconds.contacts > 0.0);
    assert_eq!(
        at_checkpoint.steps,
        cp.state.steps - cp.state.progress.as_ref().map_or(0, |p| p.steps_before)
    );
    let mut resumed = cp.resume(scene.clone()).expect("resumes");
    let r_resumed = resumed.run(&mut NoObserver).expect("runs on");
    assert_same(
        &straight,
        &r_straight,
        &resumed,
        &r_resumed,
        "resumed at a sample",
    );
    assert_eq!(r_straight.timing.stage_steps, r_straight.timing.steps);
    assert_eq!(r_resumed.timing.stage_steps, r_resumed.timing.steps);
    let total = resumed
        .progress()
        .and_then(|p| p.stage_time)
        .expect("stage times");
    assert_eq!(total.steps, r_resumed.timing.steps);
    assert!(total.seconds.contacts > at_checkpoint.seconds.contacts);
    assert!(total.seconds.gas > at_checkpoint.seconds.gas);

    // Cancelled between samples (the Ctrl-C path), checkpointed after
    // `run` returned, resumed.
    let mut first = round_trip(&settled, &scene);
    let r_first = first
        .run(&mut CancelAt {
            at: 0.4 * DURATION,
            raised: false,
            polls_since: 0,
        })
        .expect("runs");
    assert_eq!(r_first.status, spout_solver::result::RunStatus::Cancelled);
    // Cancelled between samples: the steps after the last sample count too.
    let last_sample = r_first.bed_height.series.last().expect("samples")[0];
    assert!(last_sample < first.time() - 0.5 * first.scene().dt);
    let kept = first
        .progress()
        .and_then(|p| p.stage_time)
        .expect("stage times");
    assert_eq!(kept.steps, r_first.timing.steps);
    assert_eq!(r_first.timing.stage_steps, r_first.timing.steps);
    assert!(first.time() < 0.5 * DURATION && first.time() > 0.3 * DURATION);
    let mut second = round_trip(&first, &scene);
    let r_second = second.run(&mut NoObserver).expect("runs on");
    assert_same(
        &straight,
        &r_straight,
        &second,
        &r_second,
        "resumed after cancel",
    );
    assert_eq!(r_second.timing.stage_steps, r_second.timing.steps);
}

/// The bytes an older build wrote for `cp`: the layout of checkpoint
/// format 4 (no stage times at the end of the run progress), 3 (also no
/// wall-layer averages) or 2 (also no `settle_check_speed`), written field
/// by field as tuples, so the test does not borrow the upgrade's own
/// splicing.
fn older_format(cp: &Checkpoint, format: u32) -> Vec<u8> {
    let s = &cp.state;
    // The run progress of format 3 (a nested tuple encodes as its fields
    // one after the other, so format 4 is this plus the wall layer).
    let progress = s.progress.as_ref().map(|p| {
        (
            &p.settle,
            p.steps_before,
            p.next_sample,
            &p.bed_height,
            &p.mixing,
            &p.pressure,
            &p.averages,
            p.averaging_wall_s,
            p.cells_used,
            p.wall_before_s,
            p.wall_s,
            p.run_wall_before_s,
            p.run_wall_s,
        )
    });
    let with_wall_layer = progress
        .zip(s.progress.as_ref())
        .map(|(p3, p)| (p3, &p.wall_layer));
    let head = (&cp.case_json, &cp.comparable_json, cp.time);
    let front = (&s.particles, &s.neighbours, s.settled, &s.settling);
    let (check, tail) = (s.settle_check_speed, (s.steps, &s.coupling));
    let body = match format {
        4 => postcard::to_allocvec(&(head, front, check, tail, with_wall_layer)),
        3 => postcard::to_allocvec(&(head, front, check, tail, progress)),
        _ => postcard::to_allocvec(&(head, front, tail, progress)),
    }
    .expect("encodes");
    let mut out = spout_solver::checkpoint::MAGIC.to_vec();
    out.extend_from_slice(&format.to_le_bytes());
    out.extend_from_slice(&body);
    out
}

/// Checkpoints of formats 2 and 3 (before the wall layer was averaged) and
/// 4 (before the stage times were kept) still resume, bit for bit: the
/// particles, the gas and the depth averages end as in the run that never
/// stopped; what the format lacked is counted from the resume on: the wall
/// layer (its first sample is the first after the resume) and the stage
/// times (the shares say how many steps they cover).
#[test]
fn older_checkpoints_resume_and_count_what_they_lacked_from_the_resume() {
    let scene = common::scene(case(DURATION));
    let mut settled = Simulation::new(scene.clone());
    settled.settle().expect("settles");
    let mut straight = round_trip(&settled, &scene);
    let r_straight = straight.run(&mut NoObserver).expect("runs");
    let wall = r_straight.wall_layer_averages.as_ref().expect("slab run");
    let all = r_straight.averages.as_ref().expect("averaging");
    assert_eq!(wall.samples, all.samples);
    assert_eq!(wall.depth, 2.0 * 0.002, "two layers of one diameter");
    assert!(r_straight.wall_layer_convergence.is_some());

    let mut taker = round_trip(&settled, &scene);
    let mut obs = TakeAt {
        at: 0.5 * DURATION,
        bytes: None,
    };
    taker.run(&mut obs).expect("runs");
    let cp = Checkpoint::from_bytes(&obs.bytes.expect("taken")).expect("decodes");
    let resumed_at = cp.time;
    let steps_at_checkpoint =
        cp.state.steps - cp.state.progress.as_ref().map_or(0, |p| p.steps_before);
    for format in [2, 3, 4] {
        let bytes = older_format(&cp, format);
        let old = Checkpoint::from_bytes(&bytes).unwrap_or_else(|e| panic!("format {format}: {e}"));
        let progress = old.state.progress.as_ref().expect("a run in progress");
        assert_eq!(progress.wall_layer.is_none(), format < 4);
        assert!(progress.stage_time.is_none());
        let mut resumed = old.resume(scene.clone()).expect("resumes");
        let mut r = resumed.run(&mut NoObserver).expect("runs on");
        assert_eq!(
            r.timing.stage_steps,
            r.timing.steps - steps_at_checkpoint,
            "format {format}: stage shares over the steps since the resume"
        );
        assert!(steps_at_checkpoint > 0);
        if format == 4 {
            assert_same(&straight, &r_straight, &resumed, &r, "format 4");
            continue;
        }
        let w = r
            .wall_layer_averages
            .take()
            .expect("averaged from the resume");
        let first = w.first.expect("samples");
        assert!(
            first > resumed_at && first < resumed_at + 0.0051,
            "format {format}: first wall-layer sample at {first}, resumed at {resumed_at}"
        );
        assert!(w.samples > 3 && w.samples < wall.samples, "{}", w.samples);
        r.wall_layer_averages = r_straight.wall_layer_averages.clone();
        assert_same(
            &straight,
            &r_straight,
            &resumed,
            &r,
            &format!("format {format}"),
        );
    }
    // A checkpoint without a run in progress (taken while settling, or
    // before the run, as `spout study yue2020` writes them) upgrades too.
    let before_run = Checkpoint::of(&settled).expect("state");
    assert!(before_run.state.progress.is_none());
    for format in [2, 3, 4] {
        let old = Checkpoint::from_bytes(&older_format(&before_run, format))
            .unwrap_or_else(|e| panic!("format {format} before the run: {e}"));
        let mut sim = old.resume(scene.clone()).expect("resumes");
        let r = sim.run(&mut NoObserver).expect("runs");
        assert_same(
            &straight,
            &r_straight,
            &sim,
            &r,
            &format!("format {format}, before the run"),
        );
        assert_eq!(r.wall_layer_averages, r_straight.wall_layer_averages);
        assert_eq!(r.timing.stage_steps, r.timing.steps, "format {format}");
    }
    // Bytes left over (a layout read at the wrong offsets) are refused.
    let mut longer = cp.to_bytes().expect("encodes");
    longer.extend_from_slice(&[7, 7]);
    assert!(matches!(
        Checkpoint::from_bytes(&longer),
        Err(CheckpointError::Encoding(m)) if m.contains("2 bytes left over")
    ));
    for format in [3, 4] {
        let mut longer = older_format(&cp, format);
        longer.extend_from_slice(&[7, 7]);
        assert!(
            matches!(
                Checkpoint::from_bytes(&longer),
                Err(CheckpointError::Encoding(_))
            ),
            "format {format}"
        );
    }
    // Other formats are refused with both numbers.
    let mut future = older_format(&cp, 3);
    future[8..12].copy_from_slice(&9u32.to_le_bytes());
    match Checkpoint::from_bytes(&future) {
        Err(e @ CheckpointError::Version { found: 9, .. }) => {
            assert!(e.to_string().contains("reads 2 to 6"), "{e}")
        }
        other => panic!("expected a version error, got {:?}", other.err()),
    }
}

#[test]
fn a_checkpoint_refuses_another_case_and_foreign_bytes() {
    let scene = common::scene(case(0.01));
    let sim = Simulation::new(scene);
    let bytes = Checkpoint::of(&sim)
        .expect("state")
        .to_bytes()
        .expect("encodes");
    // A longer duration is allowed (a run may be extended)...
    let longer = common::scene(case(0.02));
    assert!(
        Checkpoint::from_bytes(&bytes)
            .expect("decodes")
            .resume(longer)
            .is_ok()
    );
    // ...another case is not.
    let mut other = case(0.01);
    other["run"]["seed"] = json!(4);
    match Checkpoint::from_bytes(&bytes)
        .expect("decodes")
        .resume(common::scene(other))
    {
        Err(CheckpointError::CaseMismatch(_)) => {}
        other => panic!("expected a case mismatch, got {:?}", other.err()),
    }
    // A checkpoint of a build that had no `physics.magnus_law` yet (its
    // case text lacks the field) resumes a case that leaves the field at
    // its default, the behaviour that build had; a case that sets another
    // law is refused.
    let mut older = Checkpoint::from_bytes(&bytes).expect("decodes");
    let field = "\"magnus_law\":\"oesterle_bui_dinh\",";
    assert!(
        older.comparable_json.contains(field),
        "{}",
        older.comparable_json
    );
    older.comparable_json = older.comparable_json.replace(field, "");
    assert!(older.clone().resume(common::scene(case(0.02))).is_ok());
    let mut loth = case(0.01);
    loth["physics"]["magnus_law"] = json!("loth");
    match older.resume(common::scene(loth)) {
        Err(CheckpointError::CaseMismatch(_)) => {}
        other => panic!("expected a case mismatch, got {:?}", other.err()),
    }
    assert!(matches!(
        Checkpoint::from_bytes(b"not a checkpoint at all"),
        Err(CheckpointError::Magic)
    ));
    let mut truncated = bytes.clone();
    truncated.truncate(bytes.len() / 2);
    assert!(matches!(
        Checkpoint::from_bytes(&truncated),
        Err(CheckpointError::Encoding(_))
    ));
}

/// `checkpoint` (of a case with the linear law) with the law left out of
/// its case texts, as the builds before format 6 wrote them when the law
/// was their default.
fn without_the_law(checkpoint: &Checkpoint) -> Checkpoint {
    let mut cp = checkpoint.clone();
    for text in [&mut cp.case_json, &mut cp.comparable_json] {
        assert!(text.contains(LINEAR_LAW), "{text}");
        *text = text.replace(LINEAR_LAW, "");
    }
    cp
}

/// [`without_the_law`] in format 5.
fn format_5_without_the_law(checkpoint: &Checkpoint) -> Vec<u8> {
    let mut bytes = without_the_law(checkpoint).to_bytes().expect("encodes");
    bytes[8..12].copy_from_slice(&5u32.to_le_bytes());
    bytes
}

/// The linear law as the case texts of a checkpoint name it.
const LINEAR_LAW: &str = ",\"law\":\"linear_spring_dashpot\"";

/// A checkpoint of format 5 or older whose case names no contact law ran
/// with the linear law, the default of the builds that wrote it: it is
/// read as the linear law, so it resumes (bit for bit) and starts a
/// settled run of a case that sets that law, and is refused by a case
/// that takes today's default, the kick-window law. Formats 2–4 get the
/// same reading.
#[test]
fn a_checkpoint_of_format_5_without_a_law_is_the_linear_law() {
    let mut linear = case(DURATION);
    linear["contact"] = json!({"law": "linear_spring_dashpot"});
    let scene = common::scene(linear);
    let mut settled = Simulation::new(scene.clone());
    settled.settle().expect("settles");
    let cp = Checkpoint::of(&settled).expect("state");
    let mut straight = round_trip(&settled, &scene);
    let r_straight = straight.run(&mut NoObserver).expect("runs");

    let old = Checkpoint::from_bytes(&format_5_without_the_law(&cp)).expect("decodes");
    assert_eq!(old.comparable_json, cp.comparable_json, "the law put back");
    assert_eq!(old.case_json, cp.case_json);
    let mut resumed = old.clone().resume(scene.clone()).expect("resumes");
    let r = resumed.run(&mut NoObserver).expect("runs");
    assert_same(&straight, &r_straight, &resumed, &r, "format 5, linear law");
    assert!(old.clone().start_from_settled(scene.clone()).is_ok());
    let lawless = without_the_law(&cp);
    for format in [2, 3, 4] {
        let old = Checkpoint::from_bytes(&older_format(&lawless, format))
            .unwrap_or_else(|e| panic!("format {format}: {e}"));
        assert_eq!(old.comparable_json, cp.comparable_json, "format {format}");
    }

    let default_law = common::scene(case(DURATION));
    assert_eq!(
        default_law.case.contact.law,
        spout_solver::case::ContactLaw::KickWindowSpringDashpot
    );
    match old.clone().resume(default_law.clone()) {
        Err(CheckpointError::CaseMismatch(m)) => assert!(
            m.contains("linear_spring_dashpot") && m.contains("kick_window_spring_dashpot"),
            "{m}"
        ),
        other => panic!("expected a case mismatch, got {:?}", other.err()),
    }
    match old.start_from_settled(default_law) {
        Err(CheckpointError::CaseMismatch(m)) => assert!(
            m.contains("linear_spring_dashpot") && m.contains("kick_window_spring_dashpot"),
            "{m}"
        ),
        other => panic!("expected a case mismatch, got {:?}", other.err()),
    }
    // A checkpoint of this format names its law whatever it is; reading it
    // changes nothing.
    let new = Checkpoint::from_bytes(&cp.to_bytes().expect("encodes")).expect("decodes");
    assert_eq!(new.comparable_json, cp.comparable_json);
}

/// A variant of the case (another drag law, a finer gas grid, averaging
/// from elsewhere) started from the first case's settled bed is, bit for
/// bit, the variant that settled on its own: settling does not see what
/// changed. A case that settles differently (another seed), a checkpoint
/// taken during a run and one taken while settling are refused.
#[test]
fn a_variant_starts_from_the_settled_bed_of_another_case() {
    let scene = common::scene(case(DURATION));
    let mut settled = Simulation::new(scene.clone());
    settled.settle().expect("settles");
    let bytes = Checkpoint::of(&settled)
        .expect("state")
        .to_bytes()
        .expect("encodes");

    let mut variant = case(DURATION);
    variant["physics"]["drag"] = json!("di_felice");
    variant["numerics"] = json!({"cells": [6, 24]});
    variant["averaging"]["start"] = json!(0.02);
    let vscene = common::scene(variant);
    let mut own = Simulation::new(vscene.clone());
    let r_own = own.run(&mut NoObserver).expect("runs");
    let mut from = Checkpoint::from_bytes(&bytes)
        .expect("decodes")
        .start_from_settled(vscene.clone())
        .expect("the variant settles as the case does");
    let r_from = from.run(&mut NoObserver).expect("runs");
    assert_same(&own, &r_own, &from, &r_from, "variant from a settled bed");
    assert_eq!(
        (r_own.settling.steps, r_own.settling.time),
        (r_from.settling.steps, r_from.settling.time)
    );
    // The variant really is another run than the case's own.
    let r_case = round_trip(&settled, &scene)
        .run(&mut NoObserver)
        .expect("runs");
    assert_ne!(r_case.pressure_drop, r_from.pressure_drop);

    let mut reseeded = case(DURATION);
    reseeded["run"]["seed"] = json!(4);
    match Checkpoint::from_bytes(&bytes)
        .expect("decodes")
        .start_from_settled(common::scene(reseeded))
    {
        Err(CheckpointError::CaseMismatch(m)) => assert!(m.contains("seed"), "{m}"),
        other => panic!("expected a case mismatch, got {:?}", other.err()),
    }
    let mut taker = round_trip(&settled, &scene);
    let mut obs = TakeAt {
        at: 0.5 * DURATION,
        bytes: None,
    };
    let _ = taker.run(&mut obs).expect("runs");
    let during = Checkpoint::from_bytes(&obs.bytes.expect("taken")).expect("decodes");
    assert!(matches!(
        during.start_from_settled(vscene.clone()),
        Err(CheckpointError::NotSettled(_))
    ));
    let unsettled = Checkpoint::of(&Simulation::new(scene)).expect("state");
    assert!(matches!(
        unsettled.start_from_settled(vscene),
        Err(CheckpointError::NotSettled(_))
    ));
}

/// Cancels after `polls` polls (during settling, for a fresh simulation).
struct CancelAfter {
    polls: u32,
}

impl Observer for CancelAfter {
    fn sample(&mut self, _sim: &Simulation, _sample: &Sample) -> Control {
        Control::Continue
    }
    fn cancelled(&mut self) -> bool {
        if self.polls == 0 {
            return true;
        }
        self.polls -= 1;
        false
    }
}

/// A run stopped while the bed is still settling resumes by settling on
/// (it must not start the run from an unsettled bed), the settling report
/// counts both parts, and the rest check counts steps over both parts, so
/// the bed settles exactly as it would have in one go: the same number of
/// steps and bit-identical particles.
#[test]
fn a_run_stopped_while_settling_settles_on_when_resumed() {
    let scene = common::scene(case(0.01));
    let mut straight = Simulation::new(scene.clone());
    let report = straight.settle().expect("settles");
    assert!(report.at_rest, "{report:?}");
    let mut sim = Simulation::new(scene.clone());
    let r = sim.run(&mut CancelAfter { polls: 20 }).expect("runs");
    assert_eq!(r.status, spout_solver::result::RunStatus::Cancelled);
    // The cancel flag is polled every 64 steps: the 21st poll stops it.
    assert_eq!(r.settling.steps, 20 * 64, "{:?}", r.settling);
    assert!(!sim.is_settled() && sim.progress().is_none());
    let mut resumed = round_trip(&sim, &scene);
    assert!(!resumed.is_settled());
    let total = resumed.settle().expect("settles on");
    assert!(total.at_rest, "{total:?}");
    assert_eq!(total.steps, report.steps, "two parts against one go");
    assert!((total.time - total.steps as f64 * total.dt).abs() < 1e-12);
    let differ = by_id(&resumed)
        .iter()
        .zip(&by_id(&straight))
        .filter(|(a, b)| a != b)
        .count();
    assert_eq!(differ, 0, "{differ} particles differ after settling");
    let r = resumed.run(&mut NoObserver).expect("runs");
    assert_eq!(r.status, spout_solver::result::RunStatus::Completed);
    assert_eq!(
        r.settling, total,
        "the run reports the settling of both parts"
    );
    assert!(
        r.timing.wall_s >= total.wall_s,
        "wall time includes settling"
    );
    assert!((r.simulated_time - 0.01).abs() < 1e-4);
}

/// Settling a bed that has settled changes nothing: no further step, the
/// same report, bit-identical particles.
#[test]
fn settling_a_settled_bed_changes_nothing() {
    let mut sim = Simulation::new(common::scene(case(0.01)));
    let first = sim.settle().expect("settles");
    let before = by_id(&sim);
    let again = sim.settle().expect("already settled");
    assert_eq!(again, first);
    assert_eq!(by_id(&sim), before);
}

/// The settling time budget (`settle_max_time`) counts over every call:
/// a bed settled in chunks stops at the budget, not at a budget per chunk.
#[test]
fn the_settling_budget_counts_over_chunks() {
    let mut scene = common::scene(case(0.01));
    let dt = Simulation::new(scene.clone()).settle().expect("settles").dt;
    // 1000 steps of budget: less than this bed needs to come to rest.
    scene.settle_max_time = 1000.0 * dt;
    let mut sim = Simulation::new(scene);
    let mut polls = 0;
    let mut chunks = 0;
    while !sim.is_settled() {
        // Stop every 4 polls (256 steps).
        sim.settle_until_cancelled(&mut || {
            polls += 1;
            polls % 5 == 0
        })
        .expect("settles");
        chunks += 1;
        assert!(chunks < 10, "the budget must end settling");
    }
    let total = sim.settle().expect("already settled");
    assert_eq!(chunks, 4, "256 + 256 + 256 + 232 steps");
    assert_eq!(total.steps, 1000, "{total:?}");
    assert!(!total.at_rest);
}

/// With a loose rest speed (0.05 m/s, which the lattice bed is below at its
/// first checks while it speeds up), settling in short chunks through
/// checkpoints — stopped every 3 cancel polls (192 steps), so the chunks
/// end before, between and after the 200-step rest checks — ends exactly
/// as settling in one go: the "speed no longer rising" rule compares with
/// the last check's speed, which the checkpoint keeps.
#[test]
fn loose_settling_in_chunks_ends_as_in_one_go() {
    let mut scene = common::scene(case(0.01));
    scene.settle_speed = 0.05;
    let mut straight = Simulation::new(scene.clone());
    let report = straight.settle().expect("settles");
    assert!(report.at_rest && report.steps > 400, "{report:?}");
    let mut sim = Simulation::new(scene.clone());
    let mut chunks = 0;
    let total = loop {
        let mut polls = 0;
        let r = sim
            .settle_until_cancelled(&mut || {
                polls += 1;
                polls > 3
            })
            .expect("settles");
        chunks += 1;
        sim = round_trip(&sim, &scene);
        if sim.is_settled() {
            break r;
        }
        assert!(chunks < 10_000, "never settled");
    };
    assert!(chunks > 2, "{chunks} chunks");
    assert_eq!(total.steps, report.steps, "chunks against one go");
    assert_eq!(total.at_rest, report.at_rest);
    let differ = by_id(&sim)
        .iter()
        .zip(&by_id(&straight))
        .filter(|(a, b)| a != b)
        .count();
    assert_eq!(differ, 0, "{differ} particles differ after settling");
}

/// A resumed state holds no spare capacity: the decoder grows each long
/// array by doubling (serde preallocates at most 1 MiB), which left a bed
/// read from a checkpoint with about 100 B per particle more heap than the
/// bed it was written from. 12,000 particles make the contact records
/// (96 B each) and the wall springs (144 B) longer than 1 MiB.
#[test]
fn a_resumed_state_keeps_no_spare_capacity() {
    let case = json!({
        "name": "capacity",
        "bed": {"width": 0.15, "height": 0.6, "depth": 0.015},
        "species": [{"name": "beads", "diameter": 0.002, "density": 2500.0, "count": 12000}],
        "run": {"duration": 0.01, "seed": 5}
    });
    let sim = Simulation::new(common::scene(case.clone()));
    let bytes = Checkpoint::of(&sim)
        .expect("state")
        .to_bytes()
        .expect("encodes");
    let resumed = Checkpoint::from_bytes(&bytes)
        .expect("decodes")
        .resume(common::scene(case))
        .expect("resumes");
    let p = resumed.particles();
    assert_eq!(p.len(), 12000);
    assert_eq!(p.contact_view.capacity(), p.len());
    assert_eq!(p.wall_spring.capacity(), p.len());
    assert_eq!(p.position.capacity(), p.len());
    let list = resumed.neighbours();
    assert!(list.pairs() > 0);
    assert_eq!(list.spring.capacity(), list.pairs());
    assert_eq!(list.neighbour.capacity(), list.pairs());
}
