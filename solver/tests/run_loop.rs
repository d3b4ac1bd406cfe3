//! The run loop: samples, result record, cancellation.

mod common;

use common::{base_case, scene};
use spout_solver::result::RunStatus;
use spout_solver::{Control, Observer, Sample, Simulation};

/// Records samples; raises the cancel flag after `cancel_after` polls.
struct Recorder {
    samples: Vec<Sample>,
    polls: usize,
    cancel_after: Option<usize>,
}

impl Recorder {
    fn new(cancel_after: Option<usize>) -> Recorder {
        Recorder {
            samples: Vec::new(),
            polls: 0,
            cancel_after,
        }
    }
}

impl Observer for Recorder {
    fn sample(&mut self, _sim: &Simulation, sample: &Sample) -> Control {
        self.samples.push(sample.clone());
        Control::Continue
    }
    fn cancelled(&mut self) -> bool {
        self.polls += 1;
        self.cancel_after.is_some_and(|n| self.polls > n)
    }
}

#[test]
fn a_run_samples_at_every_interval_and_reports_the_bed_height() {
    let mut case = base_case();
    case["run"] = serde_json::json!({"duration": 0.02, "sample_interval": 0.005, "seed": 3});
    let mut sim = Simulation::new(scene(case));
    let mut rec = Recorder::new(None);
    let result = sim.run(&mut rec).expect("runs");
    assert_eq!(result.status, RunStatus::Completed);
    // t = 0 and every 5 ms up to 20 ms.
    let times: Vec<f64> = rec.samples.iter().map(|s| s.t).collect();
    assert_eq!(times.len(), 5, "{times:?}");
    let dt = sim.scene().dt;
    for (k, t) in times.iter().enumerate() {
        assert!((t - 0.005 * k as f64).abs() <= 0.5 * dt, "{times:?}");
    }
    assert_eq!(result.bed_height.series.len(), 5);
    // A settled bed of 100 spheres of 2 mm: its height is positive and
    // below the 0.1 m box; the mean is over the second half.
    let mean = result.bed_height.mean;
    let second_half: Vec<f64> = result
        .bed_height
        .series
        .iter()
        .filter(|p| p[0] >= 0.01 - dt)
        .map(|p| p[1])
        .collect();
    let expected = second_half.iter().sum::<f64>() / second_half.len() as f64;
    assert!((mean - expected).abs() < 1e-15 && mean > 0.0 && mean < 0.1);
    assert!(result.settling.at_rest);
    assert_eq!(result.timing.particle_steps, result.timing.steps * 100);
}

#[test]
fn cancelling_while_settling_stops_before_the_run() {
    let mut case = base_case();
    case["species"][0]["count"] = 1500.into();
    case["run"]["duration"] = 1.0.into();
    let mut sim = Simulation::new(scene(case));
    let mut rec = Recorder::new(Some(3));
    let result = sim.run(&mut rec).expect("runs");
    assert_eq!(result.status, RunStatus::Cancelled);
    assert!(rec.samples.is_empty());
    assert!(!result.settling.at_rest);
    // Cancelled at the fourth poll, 64 settling steps apart.
    assert_eq!(result.settling.steps, 3 * 64);
    assert!(!sim.is_settled());
}

#[test]
fn cancelling_during_the_run_stops_it() {
    let mut case = base_case();
    case["run"]["duration"] = 1.0.into();
    let mut sim = Simulation::new(scene(case));
    sim.settle().expect("settles");
    let mut rec = Recorder::new(Some(5));
    let result = sim.run(&mut rec).expect("runs");
    assert_eq!(result.status, RunStatus::Cancelled);
    assert!(result.simulated_time < 1.0);
    assert_eq!(result.timing.steps, 6 * 64);
}

/// The last sample of a run is 100% done, even when its time falls short
/// of `run.duration` (the run takes the nearest whole number of DEM steps:
/// here 300 steps for a duration of 300.4 steps, so it ends 0.4 of a step
/// early).
#[test]
fn the_last_sample_is_the_whole_run() {
    let probe = scene(base_case());
    let dt = probe.dt;
    let mut case = base_case();
    case["run"] = serde_json::json!({
        "duration": 300.4 * dt,
        "sample_interval": 100.0 * dt,
        "seed": 3
    });
    let mut sim = Simulation::new(scene(case));
    let mut rec = Recorder::new(None);
    sim.run(&mut rec).expect("runs");
    let last = rec.samples.last().expect("samples");
    assert!(last.t < 300.4 * dt, "t = {} of {}", last.t, 300.4 * dt);
    assert_eq!(last.fraction, 1.0, "{:?}", rec.samples);
    let fractions: Vec<f64> = rec.samples.iter().map(|s| s.fraction).collect();
    assert!(fractions.windows(2).all(|w| w[0] < w[1]), "{fractions:?}");
    assert_eq!(fractions[0], 0.0);
}
