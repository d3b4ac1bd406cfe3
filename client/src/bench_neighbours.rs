//! `spout bench neighbours`: the neighbour-list rebuild alone, on the settled
//! bed of `spout bench dem` (a benchmark, not a timed test).
//!
//! In a spouted bed the list is rebuilt every few steps (the fastest jet
//! particle uses up half the skin), so the rebuild is a fifth of a coupled
//! run's time; the settled bed of `bench dem` never rebuilds. Before each
//! timed build every particle is put at its settled position moved at
//! random by at most a quarter of the skin (each axis uniform in
//! ±skin/(4√3), seeded), so that from one build to the next it moves at most
//! half the skin, as far as any particle may have moved when a rebuild is
//! due: the sort and the spring carry-over see particles that changed cells
//! and pairs that opened, while the bed keeps its packing.

use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use spout_solver::case::Dimension;

use crate::bench::{cache_path, dem_case, settled_bed};

#[derive(clap::Args)]
pub struct NeighbourArgs {
    /// Number of particles of the settled bed (`bench dem`'s bed; settled
    /// once and kept in `target/bench-cache/`).
    #[arg(long, default_value_t = 24_500)]
    particles: usize,
    /// Timed builds.
    #[arg(long, default_value_t = 50)]
    builds: usize,
    /// Solver threads.
    #[arg(long, default_value_t = 1)]
    threads: usize,
    /// Print one JSON line instead of text.
    #[arg(long)]
    json: bool,
}

/// Nanoseconds per particle per build of each phase (mean over the builds).
#[derive(Serialize)]
struct PhaseNs {
    sort: f64,
    rows: f64,
    springs: f64,
    blocks: f64,
}

#[derive(Serialize)]
struct NeighbourBench {
    particles: usize,
    builds: usize,
    threads: usize,
    /// Wall time of the median build per particle, ns.
    ns_per_particle_build: f64,
    /// Fastest and slowest build per particle, ns.
    ns_per_particle_build_min: f64,
    ns_per_particle_build_max: f64,
    phase_ns_per_particle: PhaseNs,
    /// Listed pairs per particle after the last build.
    pairs_per_particle: f64,
    /// Pairs per particle whose tangential spring the last build carried
    /// over, and the same in the settled bed's list: every particle stays
    /// within a quarter skin of its settled place, so every pair touching
    /// there stays listed and the two are equal.
    springs_per_particle: f64,
    springs_per_particle_settled: f64,
    settle_cached: bool,
}

pub fn run(args: NeighbourArgs) -> Result<()> {
    let case = dem_case(args.particles);
    let cache = cache_path(&case);
    let scene = case
        .validate()
        .map_err(|e| anyhow::anyhow!("benchmark case: {e}"))?;
    let extent = [scene.width, scene.height, scene.depth];
    let dimension = scene.dimension;
    let (sim, _, settle_cached) = settled_bed(scene, cache.as_deref())?;
    let mut particles = sim.particles().clone();
    let mut list = sim.neighbours().clone();
    let n = particles.len();
    let springs = |list: &spout_solver::dem::neighbours::NeighbourList| {
        list.spring
            .iter()
            .filter(|s| s.norm_squared() > 0.0)
            .count() as f64
            / n as f64
    };
    let springs_settled = springs(&list);
    drop(sim);
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(args.threads.max(1))
        .build()
        .context("starting the solver threads")?;
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let half = list.skin / (4.0 * 3f64.sqrt());
    // Settled positions by particle id (the builds reorder the slots).
    let mut settled = vec![nalgebra::Vector3::zeros(); particles.len()];
    for (&id, x) in particles.id.iter().zip(&particles.position) {
        settled[id as usize] = *x;
    }
    let timers0 = list.timers;
    let mut build_times = Vec::with_capacity(args.builds);
    pool.install(|| {
        for _ in 0..args.builds.max(1) {
            let slots = particles.position.iter_mut().zip(&particles.radius);
            for ((x, &r), &id) in slots.zip(&particles.id) {
                let x0 = settled[id as usize];
                for a in 0..3 {
                    if a == 2 && dimension == Dimension::Disk {
                        continue;
                    }
                    x[a] = (x0[a] + rng.gen_range(-half..half)).clamp(r, extent[a] - r);
                }
            }
            let started = Instant::now();
            list.build(&mut particles, extent, dimension);
            build_times.push(started.elapsed());
        }
    });
    let builds = build_times.len();
    let per = |d: Duration| d.as_secs_f64() * 1e9 / n as f64;
    let phase = |d1: Duration, d0: Duration| per(d1 - d0) / builds as f64;
    build_times.sort();
    let t = list.timers;
    let report = NeighbourBench {
        particles: n,
        builds,
        threads: pool.current_num_threads(),
        ns_per_particle_build: per(build_times[builds / 2]),
        ns_per_particle_build_min: per(build_times[0]),
        ns_per_particle_build_max: per(build_times[builds - 1]),
        phase_ns_per_particle: PhaseNs {
            sort: phase(t.sort, timers0.sort),
            rows: phase(t.rows, timers0.rows),
            springs: phase(t.springs, timers0.springs),
            blocks: phase(t.blocks, timers0.blocks),
        },
        pairs_per_particle: list.pairs() as f64 / n as f64,
        springs_per_particle: springs(&list),
        springs_per_particle_settled: springs_settled,
        settle_cached,
    };
    if args.json {
        println!("{}", serde_json::to_string(&report)?);
    } else {
        let ph = &report.phase_ns_per_particle;
        println!(
            "neighbour bench: {} particles, {} builds, {} thread(s): {:.1} ns per particle per \
             build (median; {:.1}–{:.1}); phases: sort {:.1}, rows {:.1}, springs {:.1}, \
             blocks {:.1} ns; {:.2} listed pairs/particle, {:.2} springs carried/particle ({:.2} in the settled list){}",
            report.particles,
            report.builds,
            report.threads,
            report.ns_per_particle_build,
            report.ns_per_particle_build_min,
            report.ns_per_particle_build_max,
            ph.sort,
            ph.rows,
            ph.springs,
            ph.blocks,
            report.pairs_per_particle,
            report.springs_per_particle,
            report.springs_per_particle_settled,
            if report.settle_cached {
                " (settled bed cached)"
            } else {
                ""
            }
        );
    }
    Ok(())
}
