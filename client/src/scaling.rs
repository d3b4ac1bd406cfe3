//! `spout bench scaling`: cost per particle-step and memory per particle of
//! the DEM bench bed at several sizes (the O(N) check of issue 6).
//!
//! Every size is the same column: a block of [`BLOCK`] particles as wide as
//! the 24,500-particle bench bed scaled by 5,000/24,500 (so the bed is as
//! tall as that one), settled once, then copied side by side `N / BLOCK`
//! times into a bed `N / BLOCK` blocks wide. Settling is the slow part (the
//! bed falls for about 0.6 s of bed time, whatever N), so one settle of the
//! block serves every size; the copies meet at their former side walls,
//! where particles overlap by at most the (tiny) wall overlaps, so the tiled
//! bed is at rest up to those seams. Tangential spring history starts at
//! zero in the tiled bed (`Simulation::with_particles`), and a few untimed
//! steps let the seams and springs settle in before timing.

use std::time::Instant;

use anyhow::{Context, Result, bail};
use serde::Serialize;
use spout_solver::Simulation;
use spout_solver::dem::particles::Particles;

use crate::alloc;
use crate::bench::{StageSeconds, dem_case, process_cpu_seconds};

/// Particles per block.
pub const BLOCK: usize = 5_000;
/// Width of the 24,500-particle bench bed, m.
const BENCH_WIDTH: f64 = 0.154;
const BENCH_PARTICLES: f64 = 24_500.0;
/// Untimed steps after tiling.
const WARMUP_STEPS: u64 = 500;
/// Largest spread of ns per particle-step across sizes issue 6 accepts.
pub const SPREAD_TARGET: f64 = 0.25;

#[derive(Serialize)]
struct SizeRow {
    particles: usize,
    blocks: usize,
    width_m: f64,
    steps: u64,
    threads: usize,
    wall_s: f64,
    /// Process CPU seconds of the timed steps.
    cpu_s: f64,
    particle_steps_per_s: f64,
    ns_per_particle_step: f64,
    /// CPU ns per particle-step (all threads together).
    cpu_ns_per_particle_step: f64,
    bytes_per_particle: f64,
    neighbour_builds: u64,
    pairs_per_particle: f64,
    contacts_per_particle: f64,
    /// Largest particle speed after the timed steps, m/s (the bed should be at rest).
    max_speed_end: f64,
    /// ns per particle-step of every run (the row is the run of median wall time).
    runs_ns_per_particle_step: Vec<f64>,
    /// Wall seconds per stage of this run's timed steps (which stage grows with N).
    stage_s: StageSeconds,
}

#[derive(Serialize)]
struct Scaling {
    block_particles: usize,
    block_width_m: f64,
    settle_wall_s: f64,
    settle_time: f64,
    settle_at_rest: bool,
    sizes: Vec<SizeRow>,
    /// max/min − 1 of ns per particle-step over the sizes (wall time).
    ns_per_particle_step_spread: f64,
    /// Whether the spread is within 25%.
    within_target: bool,
}

/// The settled block's particles copied `blocks` times along x, `width` apart.
fn tile(block: &Particles, blocks: usize, width: f64) -> Particles {
    let mut p = Particles::default();
    for b in 0..blocks {
        let dx = b as f64 * width;
        for i in 0..block.len() {
            let mut x = block.position[i];
            x.x += dx;
            p.push(
                block.species[i],
                block.radius[i],
                block.mass[i],
                1.0 / block.inv_inertia[i],
                x,
            );
            let last = p.len() - 1;
            p.velocity[last] = block.velocity[i];
            p.angular_velocity[last] = block.angular_velocity[i];
        }
    }
    p
}

/// A tiled bed of `n` particles, warmed up, then `steps` timed steps.
fn time_size(
    block: &Simulation,
    block_scene: &spout_solver::Scene,
    n: usize,
    steps: u64,
) -> Result<SizeRow> {
    let blocks = n / BLOCK;
    let block_width = block_scene.width;
    let heap_before = alloc::live_bytes();
    let particles = tile(block.particles(), blocks, block_width);
    let mut scene = block_scene.clone();
    scene.width = block_width * blocks as f64;
    scene.species[0].count = n;
    let mut sim = Simulation::with_particles(scene, particles);
    for _ in 0..WARMUP_STEPS {
        sim.step().context("warm-up step")?;
    }
    let heap = alloc::live_bytes().saturating_sub(heap_before);
    let builds_before = sim.neighbours().builds;
    let timers_before = sim.timers();
    let cpu0 = process_cpu_seconds();
    let started = Instant::now();
    for _ in 0..steps {
        sim.step().context("benchmark step")?;
    }
    let wall = started.elapsed().as_secs_f64();
    let cpu = process_cpu_seconds() - cpu0;
    let count = sim.particles().len();
    let ps = (count as u64 * steps) as f64;
    Ok(SizeRow {
        particles: count,
        blocks,
        width_m: sim.scene().width,
        steps,
        threads: rayon::current_num_threads(),
        wall_s: wall,
        cpu_s: cpu,
        particle_steps_per_s: ps / wall,
        ns_per_particle_step: wall * 1e9 / ps,
        cpu_ns_per_particle_step: cpu * 1e9 / ps,
        bytes_per_particle: heap as f64 / count as f64,
        neighbour_builds: sim.neighbours().builds - builds_before,
        pairs_per_particle: sim.neighbours().pairs() as f64 / count as f64,
        contacts_per_particle: sim.neighbours().contacts() as f64 / count as f64,
        max_speed_end: sim.max_speed(),
        runs_ns_per_particle_step: Vec::new(),
        stage_s: StageSeconds::between(&timers_before, &sim.timers()),
    })
}

pub fn run(sizes: &[usize], steps: u64, threads: usize, runs: usize, json: bool) -> Result<()> {
    if sizes.is_empty() {
        bail!("--particles needs at least one size");
    }
    for &n in sizes {
        if n == 0 || !n.is_multiple_of(BLOCK) {
            bail!("--particles: {n} is not a positive multiple of the {BLOCK}-particle block");
        }
    }
    let block_width = BENCH_WIDTH * BLOCK as f64 / BENCH_PARTICLES;
    let mut block_case = dem_case(BLOCK);
    block_case.bed.width = block_width;
    // As tall as the loose initial lattice of the narrow block needs.
    let (dp, depth) = (block_case.species[0].diameter, block_case.bed.depth);
    let per_layer = ((block_width / (1.05 * dp)) as usize) * ((depth / (1.05 * dp)) as usize);
    block_case.bed.height = (BLOCK.div_ceil(per_layer) as f64 * 1.05 * dp * 1.2).max(0.05);
    let block_scene = block_case
        .validate()
        .map_err(|e| anyhow::anyhow!("scaling block case: {e}"))?;
    let mut block = Simulation::new(block_scene.clone());
    // Settling is not timed: it runs on every core whatever --threads says.
    let settle = rayon::ThreadPoolBuilder::new()
        .build()
        .context("starting the settling threads")?
        .install(|| block.settle())
        .context("settling the scaling block")?;
    if !json {
        eprintln!(
            "block of {BLOCK} settled in {:.3} s bed time ({:.1} s wall), at rest: {}",
            settle.time, settle.wall_s, settle.at_rest
        );
    }
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads.max(1))
        .build()
        .context("starting the solver threads")?;
    let mut rows = Vec::new();
    for &n in sizes {
        let mut timed: Vec<SizeRow> = Vec::new();
        for _ in 0..runs.max(1) {
            timed.push(pool.install(|| time_size(&block, &block_scene, n, steps))?);
        }
        // The run of median wall time stands for the size; all runs are listed.
        let walls: Vec<f64> = timed.iter().map(|r| r.ns_per_particle_step).collect();
        timed.sort_by(|a, b| a.wall_s.total_cmp(&b.wall_s));
        let mut row = timed.swap_remove(timed.len() / 2);
        row.runs_ns_per_particle_step = walls;
        if !json {
            println!(
                "DEM scaling: {:>7} particles ({:>2} blocks, W = {:.3} m), {} steps, {} thread(s): \
                 {:.3} s wall (cpu {:.3} s), {:.1} ns/particle-step, {:.0} B/particle, \
                 {} rebuilds, {:.2} listed pairs/particle, max speed {:.1e} m/s",
                row.particles,
                row.blocks,
                row.width_m,
                row.steps,
                row.threads,
                row.wall_s,
                row.cpu_s,
                row.ns_per_particle_step,
                row.bytes_per_particle,
                row.neighbour_builds,
                row.pairs_per_particle,
                row.max_speed_end
            );
        } else {
            // Progress on stderr: the JSON line comes at the end.
            eprintln!(
                "{} particles: {:.1} ns/particle-step (median of {})",
                row.particles,
                row.ns_per_particle_step,
                row.runs_ns_per_particle_step.len()
            );
        }
        rows.push(row);
    }
    let ns: Vec<f64> = rows.iter().map(|r| r.ns_per_particle_step).collect();
    let (lo, hi) = ns
        .iter()
        .fold((f64::INFINITY, 0.0f64), |(a, b), &x| (a.min(x), b.max(x)));
    let spread = hi / lo - 1.0;
    let report = Scaling {
        block_particles: BLOCK,
        block_width_m: block_width,
        settle_wall_s: settle.wall_s,
        settle_time: settle.time,
        settle_at_rest: settle.at_rest,
        sizes: rows,
        ns_per_particle_step_spread: spread,
        within_target: spread <= SPREAD_TARGET,
    };
    if json {
        println!("{}", serde_json::to_string(&report)?);
    } else {
        println!(
            "spread of ns/particle-step over the sizes: {:.1}% (target <= {:.0}%: {})",
            100.0 * spread,
            100.0 * SPREAD_TARGET,
            if report.within_target {
                "met"
            } else {
                "not met"
            }
        );
    }
    Ok(())
}
