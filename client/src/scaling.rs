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
use spout_solver::simulation::StepMode;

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
    /// Timed steps per round (every round's window of this size).
    steps_per_round: u64,
    /// Timed steps over all rounds.
    steps: u64,
    threads: usize,
    /// Wall seconds of all timed steps.
    wall_s: f64,
    /// Process CPU seconds of all timed steps.
    cpu_s: f64,
    particle_steps_per_s: f64,
    /// Median over the rounds of wall ns per particle-step.
    ns_per_particle_step: f64,
    /// CPU ns per particle-step over all rounds (all threads together).
    cpu_ns_per_particle_step: f64,
    bytes_per_particle: f64,
    neighbour_builds: u64,
    pairs_per_particle: f64,
    contacts_per_particle: f64,
    /// Largest particle speed after the timed steps, m/s (the bed should be at rest).
    max_speed_end: f64,
    /// Wall ns per particle-step of each round, in round order.
    rounds_ns_per_particle_step: Vec<f64>,
    /// Wall seconds per stage over all timed steps (which stage grows with N).
    stage_s: StageSeconds,
    /// Stage times per particle-step, ns (from `stage_s`).
    stage_ns_per_particle_step: StageSeconds,
    /// Share of the timed steps that ran in one sweep (`dem::sweep`).
    swept_step_fraction: f64,
    /// Blocks of 1024 rows in the sweep's ring of contact records (0: none).
    sweep_ring_blocks: usize,
    /// With `--compare-staged`: the median ns per particle-step of the
    /// staged windows (the same bed, the same rounds, staged step forced).
    #[serde(skip_serializing_if = "Option::is_none")]
    staged_ns_per_particle_step: Option<f64>,
    /// With `--compare-staged`: the median over the rounds of (default
    /// window) / (staged window), the two windows run back to back.
    #[serde(skip_serializing_if = "Option::is_none")]
    over_staged: Option<f64>,
    #[serde(skip_serializing_if = "Vec::is_empty")]
    rounds_over_staged: Vec<f64>,
}

#[derive(Serialize)]
struct Scaling {
    block_particles: usize,
    block_width_m: f64,
    settle_wall_s: f64,
    settle_time: f64,
    settle_at_rest: bool,
    rounds: usize,
    /// Particle-steps each size runs per round.
    window_particle_steps: u64,
    sizes: Vec<SizeRow>,
    /// max/min − 1 of wall ns per particle-step over the sizes within each
    /// round, in round order.
    rounds_spread: Vec<f64>,
    /// The median of `rounds_spread`: the figure against the target (the
    /// sizes compared on the same host state).
    ns_per_particle_step_spread: f64,
    /// max/min − 1 of the sizes' medians (`ns_per_particle_step`).
    spread_of_medians: f64,
    /// Whether the spread is within 25%.
    within_target: bool,
}

/// The settled block's particles copied `blocks` times along x, `width`
/// apart, every second copy mirrored (x → width − x), so that at each seam
/// a side of the block that rested on a wall meets its own mirror image:
/// each particle there faces its twin, as it faced the wall, and the seam
/// stays at rest. (Plain copies put one packing's wall face against the
/// other's, whose particles sit at other heights and depths: the seams
/// then rearrange, and the tiled beds crept at up to 0.07 m/s while the
/// single block rested, which made the larger beds dearer for reasons
/// that have nothing to do with their size.)
fn tile(block: &Particles, blocks: usize, width: f64) -> Particles {
    let mut p = Particles::default();
    for b in 0..blocks {
        let (dx, mirrored) = (b as f64 * width, b % 2 == 1);
        for i in 0..block.len() {
            let (mut x, mut v, mut w) = (
                block.position[i],
                block.velocity[i],
                block.angular_velocity[i],
            );
            if mirrored {
                // A reflection in x: x and v_x change sign, and so do the
                // y and z components of the angular velocity (a pseudovector).
                x.x = width - x.x;
                v.x = -v.x;
                w.y = -w.y;
                w.z = -w.z;
            }
            x.x += dx;
            p.push(
                block.species[i],
                block.radius[i],
                block.mass[i],
                1.0 / block.inv_inertia[i],
                x,
            );
            let last = p.len() - 1;
            p.velocity[last] = v;
            p.angular_velocity[last] = w;
        }
    }
    p
}

/// One size: its tiled, warmed-up simulation and what its timed windows added up.
struct Size {
    sim: Simulation,
    blocks: usize,
    steps_per_round: u64,
    bytes_per_particle: f64,
    builds_before: u64,
    wall_s: f64,
    cpu_s: f64,
    rounds_ns: Vec<f64>,
    /// Steps of the timed windows that ran in one sweep.
    swept: u64,
    stages: StageSeconds,
    /// With `--compare-staged`: ns per particle-step of the staged windows.
    staged_ns: Vec<f64>,
}

/// A tiled bed of `n` particles, warmed up (untimed).
fn prepare(
    block: &Simulation,
    block_scene: &spout_solver::Scene,
    n: usize,
    window: u64,
) -> Result<Size> {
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
    Ok(Size {
        blocks,
        steps_per_round: window.div_ceil(n as u64).max(1),
        bytes_per_particle: heap as f64 / n as f64,
        builds_before: sim.neighbours().builds,
        sim,
        wall_s: 0.0,
        cpu_s: 0.0,
        rounds_ns: Vec::new(),
        swept: 0,
        stages: StageSeconds::default(),
        staged_ns: Vec::new(),
    })
}

/// One timed window of `size`: its steps per round.
/// One timed window of `size`: its steps per round, counted as a window of
/// the staged step (`--compare-staged`) or of the default step.
fn time_window(size: &mut Size, staged: bool) -> Result<()> {
    let timers0 = size.sim.timers();
    let swept0 = size.sim.swept_steps();
    let cpu0 = process_cpu_seconds();
    let started = Instant::now();
    for _ in 0..size.steps_per_round {
        size.sim.step().context("benchmark step")?;
    }
    let wall = started.elapsed().as_secs_f64();
    let cpu = process_cpu_seconds() - cpu0;
    let ps = (size.sim.particles().len() as u64 * size.steps_per_round) as f64;
    if staged {
        size.staged_ns.push(wall * 1e9 / ps);
    } else {
        size.cpu_s += cpu;
        size.wall_s += wall;
        size.rounds_ns.push(wall * 1e9 / ps);
        size.swept += size.sim.swept_steps() - swept0;
        size.stages
            .add(&StageSeconds::between(&timers0, &size.sim.timers()));
    }
    Ok(())
}

pub(crate) fn median(v: &[f64]) -> f64 {
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    match s.len() {
        0 => f64::NAN,
        n if n % 2 == 1 => s[n / 2],
        n => 0.5 * (s[n / 2 - 1] + s[n / 2]),
    }
}

/// max/min − 1 of `v`.
fn spread(v: impl Iterator<Item = f64>) -> f64 {
    let (lo, hi) = v.fold((f64::INFINITY, 0.0f64), |(a, b), x| (a.min(x), b.max(x)));
    hi / lo - 1.0
}

fn row(size: &Size, threads: usize) -> SizeRow {
    let sim = &size.sim;
    let count = sim.particles().len();
    let rounds = size.rounds_ns.len() as u64;
    let steps = size.steps_per_round * rounds;
    let ps = (count as u64 * steps) as f64;
    let stage_s = size.stages.clone();
    let ratios: Vec<f64> = size
        .rounds_ns
        .iter()
        .zip(&size.staged_ns)
        .map(|(a, b)| a / b)
        .collect();
    SizeRow {
        particles: count,
        blocks: size.blocks,
        width_m: sim.scene().width,
        steps_per_round: size.steps_per_round,
        steps,
        threads,
        wall_s: size.wall_s,
        cpu_s: size.cpu_s,
        particle_steps_per_s: ps / size.wall_s,
        ns_per_particle_step: median(&size.rounds_ns),
        cpu_ns_per_particle_step: size.cpu_s * 1e9 / ps,
        bytes_per_particle: size.bytes_per_particle,
        neighbour_builds: sim.neighbours().builds - size.builds_before,
        pairs_per_particle: sim.neighbours().pairs() as f64 / count as f64,
        contacts_per_particle: sim.neighbours().contacts() as f64 / count as f64,
        max_speed_end: sim.max_speed(),
        rounds_ns_per_particle_step: size.rounds_ns.clone(),
        stage_ns_per_particle_step: stage_s.scaled(1e9 / ps),
        stage_s,
        swept_step_fraction: size.swept as f64 / steps as f64,
        sweep_ring_blocks: sim.sweep_ring_blocks(),
        staged_ns_per_particle_step: (!size.staged_ns.is_empty()).then(|| median(&size.staged_ns)),
        over_staged: (!ratios.is_empty()).then(|| median(&ratios)),
        rounds_over_staged: ratios,
    }
}

/// Times every size in `rounds` rounds; in each round every size runs
/// `window` particle-steps (rounded up to whole steps), the sizes in turn
/// (the first size of round r is size r mod sizes). This host's speed
/// drifts by 30–40% over minutes, so sizes timed one after the other would
/// meet different host states; within a round they meet about the same.
pub fn run(
    sizes: &[usize],
    rounds: usize,
    window: u64,
    threads: usize,
    mode: StepMode,
    compare_staged: bool,
    json: bool,
) -> Result<()> {
    if sizes.is_empty() {
        bail!("--particles needs at least one size");
    }
    for &n in sizes {
        if n == 0 || !n.is_multiple_of(BLOCK) {
            bail!("--particles: {n} is not a positive multiple of the {BLOCK}-particle block");
        }
    }
    if rounds == 0 || window == 0 {
        bail!("--rounds and --window must be at least 1");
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
    let mut timed = Vec::new();
    for &n in sizes {
        eprintln!("{n} particles: tiling and {WARMUP_STEPS} warm-up steps");
        let mut size = pool.install(|| prepare(&block, &block_scene, n, window))?;
        size.sim.set_step_mode(mode);
        timed.push(size);
    }
    let k = timed.len();
    let mut rounds_spread = Vec::new();
    for r in 0..rounds {
        for s in 0..k {
            let size = &mut timed[(r + s) % k];
            if compare_staged {
                // Both modes in turn, the first alternating between rounds.
                let staged_first = r % 2 == 1;
                for staged in [staged_first, !staged_first] {
                    size.sim
                        .set_step_mode(if staged { StepMode::Staged } else { mode });
                    pool.install(|| time_window(size, staged))?;
                }
                size.sim.set_step_mode(mode);
            } else {
                pool.install(|| time_window(size, false))?;
            }
        }
        let spread_r = spread(timed.iter().filter_map(|t| t.rounds_ns.last().copied()));
        eprintln!("round {}/{rounds}: spread {:.1}%", r + 1, 100.0 * spread_r);
        rounds_spread.push(spread_r);
    }
    let threads = pool.current_num_threads();
    let rows: Vec<SizeRow> = timed.iter().map(|t| row(t, threads)).collect();
    if !json {
        for row in &rows {
            let st = &row.stage_ns_per_particle_step;
            println!(
                "DEM scaling: {:>7} particles ({:>2} blocks, W = {:.3} m), {} rounds of {} steps, {} thread(s): \
                 median {:.1} ns/particle-step (cpu {:.1}; pairs {:.1}, assembly {:.1}, integration {:.1}, \
                 neighbours {:.1}), {:.0} B/particle, {} rebuilds, {:.2} listed pairs/particle, max speed {:.1e} m/s",
                row.particles,
                row.blocks,
                row.width_m,
                rounds,
                row.steps_per_round,
                row.threads,
                row.ns_per_particle_step,
                row.cpu_ns_per_particle_step,
                st.pair_forces,
                st.assembly,
                st.integration,
                st.neighbours,
                row.bytes_per_particle,
                row.neighbour_builds,
                row.pairs_per_particle,
                row.max_speed_end
            );
            println!(
                "             {:.0}% of the steps in one sweep{}",
                100.0 * row.swept_step_fraction,
                match (row.staged_ns_per_particle_step, row.over_staged) {
                    (Some(st), Some(q)) => format!(
                        "; staged step {st:.1} ns/particle-step, this step / staged {q:.3} (median of the rounds)"
                    ),
                    _ => String::new(),
                }
            );
        }
    }
    let spread_rounds = median(&rounds_spread);
    let report = Scaling {
        block_particles: BLOCK,
        block_width_m: block_width,
        settle_wall_s: settle.wall_s,
        settle_time: settle.time,
        settle_at_rest: settle.at_rest,
        rounds,
        window_particle_steps: window,
        spread_of_medians: spread(rows.iter().map(|r| r.ns_per_particle_step)),
        sizes: rows,
        rounds_spread,
        ns_per_particle_step_spread: spread_rounds,
        within_target: spread_rounds <= SPREAD_TARGET,
    };
    if json {
        println!("{}", serde_json::to_string(&report)?);
    } else {
        println!(
            "spread of ns/particle-step over the sizes (median of the rounds): {:.1}% \
             (spread of the medians {:.1}%; target <= {:.0}%: {})",
            100.0 * spread_rounds,
            100.0 * report.spread_of_medians,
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
