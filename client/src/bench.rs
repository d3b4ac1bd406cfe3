//! `spout bench`: throughput benchmarks (not timed tests).

use std::hash::{Hash, Hasher};
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result};
use clap::Subcommand;
use serde::Serialize;
use spout_solver::checkpoint::Checkpoint;
use spout_solver::result::SettleReport;
use spout_solver::simulation::{StageTimers, StepMode};
use spout_solver::{Case, Scene, Simulation};

use crate::alloc;

#[derive(Subcommand)]
pub enum BenchCommand {
    /// DEM only: a settled bed (default 24,500 spheres of 2.5 mm, the particle
    /// load of the Link et al. 2005 spout-fluid bed), timed over S steps.
    Dem {
        /// Number of particles.
        #[arg(long, default_value_t = 24_500)]
        particles: usize,
        /// Timed steps (after settling).
        #[arg(long, default_value_t = 2000)]
        steps: u64,
        /// Solver threads.
        #[arg(long, default_value_t = 1)]
        threads: usize,
        /// Print one JSON line instead of text.
        #[arg(long)]
        json: bool,
        /// Time the steps this many times in a row (one settling) and report
        /// the median repeat.
        #[arg(long, default_value_t = 1)]
        repeats: usize,
        /// Reuse the settled bed from `target/bench-cache/` (written by the
        /// first run with this flag) instead of settling again. The cache is
        /// a checkpoint of the bed as settling left it (particles, wall and
        /// pair springs, neighbour list), so the timed steps are bit for
        /// bit those of a run that settled the bed itself.
        #[arg(long)]
        settled_cache: bool,
        /// How the step visits the particles (all give the same bits).
        #[arg(long, value_enum, default_value_t = StepModeArg::Swept)]
        step_mode: StepModeArg,
    },
    /// Neighbour-list rebuilds alone on the settled DEM bed (the bed of `bench
    /// dem`, from the same cache): before each timed build every particle
    /// is put at its settled place moved at random by up to a quarter skin,
    /// so by up to half a skin from one build to the next, as far as a
    /// particle may move between two rebuilds.
    Neighbours(crate::bench_neighbours::NeighbourArgs),
    /// CFD–DEM: a coupled case (default examples/spouted-bed.json) timed
    /// coupled and then DEM-only on the same particles.
    Coupled(crate::bench_coupled::CoupledArgs),
    /// Every benchmark above in turn, and the table of figures against the
    /// targets (OUT/report.md, raw JSON in OUT/report.jsonl).
    Report(crate::perf_report::ReportArgs),
    /// DEM cost per particle-step and memory per particle at several sizes:
    /// one settled block of 5,000 copied side by side (the bed widens, its
    /// height stays that of the 24,500 bed), the sizes timed in turn in
    /// rounds (so they meet the same host states).
    Scaling {
        /// Sizes, multiples of 5,000 (comma-separated).
        #[arg(long, value_delimiter = ',', default_value = "5000,20000,80000,320000")]
        particles: Vec<usize>,
        /// Rounds: in each, every size runs one timed window, the sizes in
        /// turn (each size's figure is the median of its rounds).
        #[arg(long, default_value_t = 10)]
        rounds: usize,
        /// Particle-steps per size per round (rounded up to whole steps).
        #[arg(long, default_value_t = 5_000_000)]
        window: u64,
        /// Solver threads.
        #[arg(long, default_value_t = 1)]
        threads: usize,
        /// How the step visits the particles (all give the same bits).
        #[arg(long, value_enum, default_value_t = StepModeArg::Swept)]
        step_mode: StepModeArg,
        /// Also time every size with the staged step forced (each round runs
        /// both, back to back) and report the ratio.
        #[arg(long)]
        compare_staged: bool,
        /// Print one JSON line instead of text.
        #[arg(long)]
        json: bool,
    },
}

#[derive(Serialize)]
struct DemBench {
    particles: usize,
    steps: u64,
    threads: usize,
    wall_s: f64,
    /// Process CPU seconds of the timed steps (robust to a busy machine for 1 thread).
    cpu_s: f64,
    particle_steps_per_s: f64,
    ns_per_particle_step: f64,
    /// Wall seconds of every repeat (the figures above are the median repeat).
    wall_s_repeats: Vec<f64>,
    /// Heap allocations during the timed steps, per step.
    allocations_per_step: f64,
    bytes_per_particle: f64,
    neighbour_builds: u64,
    pairs_per_particle: f64,
    contacts_per_particle: f64,
    settle_wall_s: f64,
    settle_time: f64,
    settle_at_rest: bool,
    settle_max_speed: f64,
    settle_cached: bool,
    /// Share of the timed steps that ran in one sweep (`dem::sweep`).
    swept_step_fraction: f64,
    /// Blocks of 1024 rows in the sweep's ring of contact records (0: none).
    sweep_ring_blocks: usize,
    /// Wall seconds per stage, summed over every repeat: half kick + drift,
    /// neighbour rebuilds, pair forces, force assembly (+ second half kick).
    /// Comparing 1 and 2 threads shows which stage scales.
    stage_s: StageSeconds,
}

/// `--step-mode`: how the DEM step visits the particles
/// (`spout_solver::simulation::StepMode`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum StepModeArg {
    /// One sweep whenever no rebuild falls due (staged otherwise).
    Swept,
    /// Drift, pairs and assembly each over all particles.
    Staged,
}

impl From<StepModeArg> for StepMode {
    fn from(m: StepModeArg) -> StepMode {
        match m {
            StepModeArg::Swept => StepMode::Swept,
            StepModeArg::Staged => StepMode::Staged,
        }
    }
}

/// Wall seconds per stage of the DEM step between two readings of the timers.
#[derive(Debug, Clone, Default, Serialize)]
pub struct StageSeconds {
    pub integration: f64,
    pub neighbours: f64,
    pub pair_forces: f64,
    pub assembly: f64,
}

impl StageSeconds {
    /// Adds `o`'s times to these.
    pub fn add(&mut self, o: &StageSeconds) {
        self.integration += o.integration;
        self.neighbours += o.neighbours;
        self.pair_forces += o.pair_forces;
        self.assembly += o.assembly;
    }

    /// Every stage's time multiplied by `factor`.
    pub fn scaled(&self, factor: f64) -> StageSeconds {
        StageSeconds {
            integration: self.integration * factor,
            neighbours: self.neighbours * factor,
            pair_forces: self.pair_forces * factor,
            assembly: self.assembly * factor,
        }
    }

    /// The time each stage took between the readings `t0` and `t1`.
    pub fn between(t0: &StageTimers, t1: &StageTimers) -> StageSeconds {
        let secs = |d: std::time::Duration| d.as_secs_f64();
        StageSeconds {
            integration: secs(t1.integration - t0.integration),
            neighbours: secs(t1.neighbours - t0.neighbours),
            pair_forces: secs(t1.pair_forces - t0.pair_forces),
            assembly: secs((t1.contacts - t0.contacts) - (t1.pair_forces - t0.pair_forces)),
        }
    }
}

/// The benchmark bed: W = 0.154 m, D = 0.014 m, d = 2.5 mm, ρ = 2505 kg/m³,
/// k = 5000 N/m, e = 0.9, μ = 0.3, dt = 1e-5 s, the linear spring–dashpot
/// with tangential history (the peer's `hooke` + `tangential_history`, so
/// the law stays that one whatever the case default is). The bed is as
/// tall as the loose initial lattice needs.
pub fn dem_case(particles: usize) -> Case {
    let (w, d, dp) = (0.154, 0.014, 0.0025);
    let per_layer = ((w / (1.05 * dp)) as usize) * ((d / (1.05 * dp)) as usize);
    let height = (particles.div_ceil(per_layer) as f64 * 1.05 * dp * 1.2).max(0.05);
    let json = serde_json::json!({
        "name": "bench-dem",
        "bed": {"width": w, "height": height, "depth": d, "inlet": {"kind": "uniform"}},
        "species": [{"name": "glass", "diameter": dp, "density": 2505.0, "count": particles}],
        "contact": {"stiffness": 5000.0, "restitution": 0.9, "friction": 0.3,
                    "wall_restitution": 0.9, "wall_friction": 0.3,
                    "law": "linear_spring_dashpot"},
        "physics": {"gas": false},
        "numerics": {"dt_dem": 1e-5},
        "run": {"duration": 1.0, "seed": 1}
    });
    Case::from_value(json).expect("the benchmark case is well-formed")
}

pub fn run(which: BenchCommand) -> Result<()> {
    match which {
        BenchCommand::Coupled(args) => crate::bench_coupled::run(args),
        BenchCommand::Report(args) => crate::perf_report::run(args),
        BenchCommand::Neighbours(args) => crate::bench_neighbours::run(args),
        BenchCommand::Dem {
            particles,
            steps,
            threads,
            json,
            repeats,
            settled_cache,
            step_mode,
        } => {
            let case = dem_case(particles);
            let cache = settled_cache.then(|| cache_path(&case)).flatten();
            let scene = case
                .validate()
                .map_err(|e| anyhow::anyhow!("benchmark case: {e}"))?;
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads.max(1))
                .build()
                .context("starting the solver threads")?;
            let heap_before = alloc::live_bytes();
            let (mut sim, settle, settle_cached) = settled_bed(scene, cache.as_deref())?;
            sim.set_step_mode(step_mode.into());
            let report = pool.install(|| -> Result<DemBench> {
                let builds_before = sim.neighbours().builds;
                let swept_before = sim.swept_steps();
                let timers_before = sim.timers();
                let mut allocs = 0;
                let mut runs = Vec::with_capacity(repeats.max(1));
                for _ in 0..repeats.max(1) {
                    let cpu0 = process_cpu_seconds();
                    let allocs_before = alloc::allocations();
                    let started = Instant::now();
                    for _ in 0..steps {
                        sim.step().context("benchmark step")?;
                    }
                    let wall = started.elapsed().as_secs_f64();
                    allocs += alloc::allocations() - allocs_before;
                    runs.push((wall, process_cpu_seconds() - cpu0));
                }
                let wall_s_repeats: Vec<f64> = runs.iter().map(|r| r.0).collect();
                let wall_s_repeats_len = wall_s_repeats.len();
                runs.sort_by(|a, b| a.0.total_cmp(&b.0));
                let (wall, cpu) = runs[runs.len() / 2];
                let n = sim.particles().len();
                let ps = (n as u64 * steps) as f64;
                let stage_s = StageSeconds::between(&timers_before, &sim.timers());
                // What the bed holds after its steps (the sweep's plan and
                // ring are made at the first swept step).
                let heap = alloc::live_bytes().saturating_sub(heap_before);
                Ok(DemBench {
                    particles: n,
                    steps,
                    threads: rayon::current_num_threads(),
                    wall_s: wall,
                    cpu_s: cpu,
                    particle_steps_per_s: ps / wall,
                    ns_per_particle_step: wall * 1e9 / ps,
                    allocations_per_step: allocs as f64
                        / (steps.max(1) as f64 * wall_s_repeats.len() as f64),
                    wall_s_repeats,
                    bytes_per_particle: heap as f64 / n as f64,
                    neighbour_builds: sim.neighbours().builds - builds_before,
                    pairs_per_particle: sim.neighbours().pairs() as f64 / n as f64,
                    contacts_per_particle: sim.neighbours().contacts() as f64 / n as f64,
                    settle_wall_s: settle.wall_s,
                    settle_time: settle.time,
                    settle_at_rest: settle.at_rest,
                    settle_max_speed: settle.max_speed,
                    settle_cached,
                    swept_step_fraction: (sim.swept_steps() - swept_before) as f64
                        / (steps.max(1) as f64 * wall_s_repeats_len as f64),
                    sweep_ring_blocks: sim.sweep_ring_blocks(),
                    stage_s,
                })
            })?;
            if json {
                println!("{}", serde_json::to_string(&report)?);
            } else {
                println!(
                    "DEM bench: {} particles, {} steps, {} thread(s): {:.3} s wall ({:.3} s cpu), \
                     {:.3e} particle-steps/s ({:.1} ns/particle-step), {:.0} B/particle, \
                     {} rebuilds, {:.2} listed pairs/particle, {:.2} contacts/particle, \
                     {:.1} allocations/step (settling took {:.1} s{})",
                    report.particles,
                    report.steps,
                    report.threads,
                    report.wall_s,
                    report.cpu_s,
                    report.particle_steps_per_s,
                    report.ns_per_particle_step,
                    report.bytes_per_particle,
                    report.neighbour_builds,
                    report.pairs_per_particle,
                    report.contacts_per_particle,
                    report.allocations_per_step,
                    report.settle_wall_s,
                    if report.settle_cached { ", cached" } else { "" }
                );
                let st = &report.stage_s;
                println!(
                    "  stage wall s (all repeats): drift {:.3}, neighbours {:.3}, pair forces {:.3}, assembly {:.3}",
                    st.integration, st.neighbours, st.pair_forces, st.assembly
                );
            }
            Ok(())
        }
        BenchCommand::Scaling {
            particles,
            rounds,
            window,
            threads,
            step_mode,
            compare_staged,
            json,
        } => crate::scaling::run(
            &particles,
            rounds,
            window,
            threads,
            step_mode.into(),
            compare_staged,
            json,
        ),
    }
}

/// Version of the settled-bed cache format (part of the file name); also
/// raised when settling gives another bed (3: the skin from the fastest
/// particle).
const CACHE_FORMAT: u32 = 3;

/// `target/bench-cache/dem-<hash of the case>.bin`, next to the binary's
/// profile folder (`target/release/spout` → `target/bench-cache`).
pub(crate) fn cache_path(case: &Case) -> Option<PathBuf> {
    let exe = std::env::current_exe().ok()?;
    let target = exe.parent()?.parent()?;
    let mut h = std::collections::hash_map::DefaultHasher::new();
    serde_json::to_string(case).ok()?.hash(&mut h);
    CACHE_FORMAT.hash(&mut h);
    Some(
        target
            .join("bench-cache")
            .join(format!("dem-{:016x}.bin", h.finish())),
    )
}

/// The settled bed of `scene`: read from `cache` if it holds it, else
/// settled here (on every core: settling is bit-identical for any thread
/// count) and written to `cache`. Also says whether it came from the cache.
pub(crate) fn settled_bed(
    scene: Scene,
    cache: Option<&Path>,
) -> Result<(Simulation, SettleReport, bool)> {
    if let Some((sim, settle)) = cache.and_then(|p| load_bed(p, &scene)) {
        return Ok((sim, settle, true));
    }
    let mut sim = Simulation::new(scene);
    let settle = rayon::ThreadPoolBuilder::new()
        .build()
        .context("starting the settling threads")?
        .install(|| sim.settle())
        .context("settling the benchmark bed")?;
    if let Some(path) = cache {
        save_bed(path, &sim).with_context(|| format!("writing {}", path.display()))?;
    }
    Ok((sim, settle, false))
}

/// Writes the settled bed as a checkpoint.
fn save_bed(path: &Path, sim: &Simulation) -> Result<()> {
    let bytes = Checkpoint::of(sim)?.to_bytes()?;
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir)?;
    }
    std::fs::write(path, bytes)?;
    Ok(())
}

/// The bed written by [`save_bed`] and its settling report (the settling
/// wall time set to 0: none was spent in this process); `None` if the file
/// is absent or unreadable or holds another case or an unsettled bed.
fn load_bed(path: &Path, scene: &Scene) -> Option<(Simulation, SettleReport)> {
    let bytes = std::fs::read(path).ok()?;
    let mut sim = Checkpoint::from_bytes(&bytes)
        .ok()?
        .start_from_settled(scene.clone())
        .ok()?;
    let settle = SettleReport {
        wall_s: 0.0,
        ..sim.settle().ok()?
    };
    Some((sim, settle))
}

/// User + system CPU time of this process, s (from /proc/self/stat; 0 elsewhere).
pub(crate) fn process_cpu_seconds() -> f64 {
    cpu_seconds_from_stat("/proc/self/stat")
}

/// User + system CPU time of the calling thread, s (from
/// /proc/thread-self/stat; 0 elsewhere).
pub(crate) fn thread_cpu_seconds() -> f64 {
    cpu_seconds_from_stat("/proc/thread-self/stat")
}

/// utime + stime of a /proc `stat` file, s (0 if it cannot be read).
fn cpu_seconds_from_stat(path: &str) -> f64 {
    let Ok(stat) = std::fs::read_to_string(path) else {
        return 0.0;
    };
    // Fields after the parenthesised command name; utime and stime are 14 and 15.
    let Some(rest) = stat.rsplit(')').next() else {
        return 0.0;
    };
    let fields: Vec<&str> = rest.split_whitespace().collect();
    let ticks = |i: usize| {
        fields
            .get(i)
            .and_then(|f| f.parse::<f64>().ok())
            .unwrap_or(0.0)
    };
    // Field 14 is index 11 after the state field (index 0 = field 3).
    (ticks(11) + ticks(12)) / 100.0
}
