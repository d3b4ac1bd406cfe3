//! `spout bench`: throughput benchmarks (not timed tests).

use std::time::Instant;

use anyhow::{Context, Result};
use clap::Subcommand;
use serde::Serialize;
use spout_solver::{Case, Simulation};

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
    },
    /// CFD–DEM: a coupled case (default examples/spouted-bed.json) timed
    /// coupled and then DEM-only on the same particles.
    Coupled(crate::bench_coupled::CoupledArgs),
    /// DEM cost per particle-step and memory per particle at several sizes:
    /// one settled block of 5,000 copied side by side (the bed widens, its
    /// height stays that of the 24,500 bed), timed over S steps per size.
    Scaling {
        /// Sizes, multiples of 5,000 (comma-separated).
        #[arg(long, value_delimiter = ',', default_value = "5000,20000,80000,320000")]
        particles: Vec<usize>,
        /// Timed steps per size.
        #[arg(long, default_value_t = 2000)]
        steps: u64,
        /// Solver threads.
        #[arg(long, default_value_t = 1)]
        threads: usize,
        /// Timed runs per size (the median is reported).
        #[arg(long, default_value_t = 1)]
        runs: usize,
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
    bytes_per_particle: f64,
    neighbour_builds: u64,
    pairs_per_particle: f64,
    contacts_per_particle: f64,
    settle_wall_s: f64,
    settle_time: f64,
    settle_at_rest: bool,
    settle_max_speed: f64,
}

/// The benchmark bed: W = 0.154 m, D = 0.014 m, d = 2.5 mm, ρ = 2505 kg/m³,
/// k = 5000 N/m, e = 0.9, μ = 0.3, dt = 1e-5 s. The bed is as tall as the
/// loose initial lattice needs.
pub fn dem_case(particles: usize) -> Case {
    let (w, d, dp) = (0.154, 0.014, 0.0025);
    let per_layer = ((w / (1.05 * dp)) as usize) * ((d / (1.05 * dp)) as usize);
    let height = (particles.div_ceil(per_layer) as f64 * 1.05 * dp * 1.2).max(0.05);
    let json = serde_json::json!({
        "name": "bench-dem",
        "bed": {"width": w, "height": height, "depth": d, "inlet": {"kind": "uniform"}},
        "species": [{"name": "glass", "diameter": dp, "density": 2505.0, "count": particles}],
        "contact": {"stiffness": 5000.0, "restitution": 0.9, "friction": 0.3,
                    "wall_restitution": 0.9, "wall_friction": 0.3},
        "physics": {"gas": false},
        "numerics": {"dt_dem": 1e-5},
        "run": {"duration": 1.0, "seed": 1}
    });
    Case::from_value(json).expect("the benchmark case is well-formed")
}

pub fn run(which: BenchCommand) -> Result<()> {
    match which {
        BenchCommand::Coupled(args) => crate::bench_coupled::run(args),
        BenchCommand::Dem {
            particles,
            steps,
            threads,
            json,
        } => {
            let scene = dem_case(particles)
                .validate()
                .map_err(|e| anyhow::anyhow!("benchmark case: {e}"))?;
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads.max(1))
                .build()
                .context("starting the solver threads")?;
            // Settling is not timed and is bit-identical for any thread count,
            // so it runs on every core whatever --threads says.
            let heap_before = alloc::live_bytes();
            let mut sim = Simulation::new(scene);
            let settle = rayon::ThreadPoolBuilder::new()
                .build()
                .context("starting the settling threads")?
                .install(|| sim.settle())
                .context("settling the benchmark bed")?;
            let heap = alloc::live_bytes().saturating_sub(heap_before);
            let report = pool.install(|| -> Result<DemBench> {
                let builds_before = sim.neighbours().builds;
                let cpu0 = process_cpu_seconds();
                let started = Instant::now();
                for _ in 0..steps {
                    sim.step().context("benchmark step")?;
                }
                let wall = started.elapsed().as_secs_f64();
                let cpu = process_cpu_seconds() - cpu0;
                let n = sim.particles().len();
                let ps = (n as u64 * steps) as f64;
                Ok(DemBench {
                    particles: n,
                    steps,
                    threads: rayon::current_num_threads(),
                    wall_s: wall,
                    cpu_s: cpu,
                    particle_steps_per_s: ps / wall,
                    ns_per_particle_step: wall * 1e9 / ps,
                    bytes_per_particle: heap as f64 / n as f64,
                    neighbour_builds: sim.neighbours().builds - builds_before,
                    pairs_per_particle: sim.neighbours().pairs() as f64 / n as f64,
                    contacts_per_particle: sim.neighbours().contacts() as f64 / n as f64,
                    settle_wall_s: settle.wall_s,
                    settle_time: settle.time,
                    settle_at_rest: settle.at_rest,
                    settle_max_speed: settle.max_speed,
                })
            })?;
            if json {
                println!("{}", serde_json::to_string(&report)?);
            } else {
                println!(
                    "DEM bench: {} particles, {} steps, {} thread(s): {:.3} s wall, {:.3e} \
                     particle-steps/s ({:.1} ns/particle-step), {:.0} B/particle, {} rebuilds, \
                     {:.2} listed pairs/particle (settling took {:.1} s)",
                    report.particles,
                    report.steps,
                    report.threads,
                    report.wall_s,
                    report.particle_steps_per_s,
                    report.ns_per_particle_step,
                    report.bytes_per_particle,
                    report.neighbour_builds,
                    report.pairs_per_particle,
                    report.settle_wall_s
                );
            }
            Ok(())
        }
        BenchCommand::Scaling {
            particles,
            steps,
            threads,
            runs,
            json,
        } => crate::scaling::run(&particles, steps, threads, runs, json),
    }
}

/// User + system CPU time of this process, s (from /proc/self/stat; 0 elsewhere).
pub(crate) fn process_cpu_seconds() -> f64 {
    let Ok(stat) = std::fs::read_to_string("/proc/self/stat") else {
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
