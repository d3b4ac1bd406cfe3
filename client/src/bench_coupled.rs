//! `spout bench coupled`: CFD–DEM throughput of a case against DEM alone on
//! the same particles (issue 3's target: the coupled run keeps at least 60%
//! of the DEM-only particle-steps/s).

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, Result, bail};
use serde::Serialize;
use spout_solver::{Case, Simulation};

/// Arguments of `spout bench coupled`.
#[derive(clap::Args)]
pub struct CoupledArgs {
    /// Case to time (must have `physics.gas: true`).
    #[arg(long, default_value = "examples/spouted-bed.json")]
    case: PathBuf,
    /// Simulated time run (untimed) after settling so the jet is established, s.
    #[arg(long, default_value_t = 0.05)]
    spin_up: f64,
    /// Simulated time timed, coupled and then DEM-only, s.
    #[arg(long, default_value_t = 0.05)]
    duration: f64,
    /// Solver threads.
    #[arg(long, default_value_t = 1)]
    threads: usize,
    /// Print one JSON line instead of text.
    #[arg(long)]
    json: bool,
    /// After the timed steps, this many rounds of 0.01 s windows with the
    /// gas steps beside the DEM steps and before them (wall ratio per round).
    #[arg(long, default_value_t = 0)]
    compare_gas_beside: usize,
}

#[derive(Serialize)]
struct CoupledBench {
    case: String,
    particles: usize,
    threads: usize,
    cells: [usize; 2],
    dt_dem: f64,
    dt_gas: f64,
    substeps: u32,
    simulated_s: f64,
    coupled_wall_s: f64,
    coupled_cpu_s: f64,
    /// Simulated seconds per wall hour, coupled.
    simulated_s_per_wall_hour: f64,
    coupled_particle_steps_per_s: f64,
    dem_only_wall_s: f64,
    dem_only_particle_steps_per_s: f64,
    /// coupled / DEM-only particle-steps per second (target ≥ 0.6).
    throughput_ratio: f64,
    /// Shares of the coupled run's wall time.
    share_dem: f64,
    share_gas: f64,
    share_coupling: f64,
    share_neighbours: f64,
    share_contacts: f64,
    share_integration: f64,
    share_porosity: f64,
    share_fluid_forces: f64,
    share_gas_momentum: f64,
    share_gas_pressure: f64,
    share_gas_turbulence: f64,
    settle_wall_s: f64,
    /// Gas steps timed, and wall ms per gas step (gas stage only).
    gas_steps: u64,
    ms_per_gas_step: f64,
    /// Neighbour-list rebuilds during the timed coupled steps, and DEM
    /// steps per rebuild.
    neighbour_builds: u64,
    steps_per_build: f64,
    /// Mean BiCGSTAB iterations per transport solve (u, v, k, ε) and the
    /// solves that fell back to sparse LU, over the timed steps.
    transport_iterations_per_solve: f64,
    transport_direct_fallbacks: u64,
    /// Heap allocations per DEM step during the timed coupled steps.
    allocations_per_step: f64,
    /// Heap allocations per neighbour rebuild in the DEM-only steps (the
    /// only ones they make), and per gas step the coupled steps made
    /// beyond their rebuilds' (the gas and the exchange; may be slightly
    /// negative when rebuilds differ in what they allocate).
    allocations_per_build: f64,
    allocations_per_gas_step: f64,
    /// Per round of `--compare-gas-beside`, wall time with the gas steps
    /// beside the DEM steps over that with them before (median below).
    beside_over_before_rounds: Vec<f64>,
    beside_over_before: Option<f64>,
}

pub fn run(args: CoupledArgs) -> Result<()> {
    let text = std::fs::read_to_string(&args.case)
        .with_context(|| format!("reading {}", args.case.display()))?;
    let scene = Case::from_json(&text)
        .and_then(|c| c.validate())
        .map_err(|e| anyhow::anyhow!("{}: {e}", args.case.display()))?;
    let Some(settings) = scene.coupling.clone() else {
        bail!(
            "{}: physics.gas is off; nothing to couple",
            args.case.display()
        );
    };
    let dt = scene.dt;
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(args.threads.max(1))
        .build()
        .context("starting the solver threads")?;
    let mut sim = Simulation::new(scene.clone());
    let settle = rayon::ThreadPoolBuilder::new()
        .build()
        .context("starting the settling threads")?
        .install(|| sim.settle())
        .context("settling the bed")?;
    let spin_steps = (args.spin_up / dt).round() as u64;
    let steps = ((args.duration / dt).round() as u64).max(1);
    let report = pool.install(|| -> Result<CoupledBench> {
        sim.step_many(spin_steps).context("spin-up step")?;
        let (dem0, cpl0) = (sim.timers(), sim.coupling_timers());
        let gas0 = sim.coupling().map(|c| c.gas().timers()).unwrap_or_default();
        let solves0 = sim
            .coupling()
            .map(|c| c.gas().transport_solves())
            .unwrap_or_default();
        let gas_steps0 = sim.coupling().map_or(0, |c| c.gas().steps());
        let builds0 = sim.neighbours().builds;
        let cpu0 = crate::bench::process_cpu_seconds();
        let allocs0 = crate::alloc::allocations();
        let started = Instant::now();
        sim.step_many(steps).context("coupled step")?;
        let wall = started.elapsed().as_secs_f64();
        let allocations = (crate::alloc::allocations() - allocs0) as f64;
        let cpu = crate::bench::process_cpu_seconds() - cpu0;
        let (dem1, cpl1) = (sim.timers(), sim.coupling_timers());
        let gas1 = sim.coupling().map(|c| c.gas().timers()).unwrap_or_default();
        let solves1 = sim
            .coupling()
            .map(|c| c.gas().transport_solves())
            .unwrap_or_default();
        let gas_steps = sim.coupling().map_or(0, |c| c.gas().steps()) - gas_steps0;
        let neighbour_builds = sim.neighbours().builds - builds0;
        let transport_solves = (solves1.solves - solves0.solves).max(1);

        // Gas steps beside the DEM steps against before them, in the same
        // process: rounds of four 0.01 s windows (before, beside, beside,
        // before), so a slow spell of the host falls on both.
        let mut beside_over_before = Vec::new();
        let window = ((0.01 / dt).round() as u64).max(1);
        for _ in 0..args.compare_gas_beside {
            let mut wall = [0.0; 2];
            for beside in [false, true, true, false] {
                sim.set_gas_beside_dem(beside);
                let t0 = Instant::now();
                sim.step_many(window).context("comparison step")?;
                wall[usize::from(beside)] += t0.elapsed().as_secs_f64();
            }
            beside_over_before.push(wall[1] / wall[0]);
        }
        sim.set_gas_beside_dem(true);
        // The same particles, DEM only, holding the last fluid forces.
        let mut dem_scene = scene.clone();
        dem_scene.coupling = None;
        let mut dem = Simulation::with_particles(dem_scene, sim.particles().clone());
        let dem_builds0 = dem.neighbours().builds;
        let dem_allocs0 = crate::alloc::allocations();
        let dem_started = Instant::now();
        for _ in 0..steps {
            dem.step().with_context(|| {
                format!(
                    "DEM-only step (this half holds the last fluid forces fixed, so over a long \
                     --duration ({} s here) the bed leaves the state the coupled half timed; \
                     the default 0.05 s is short enough for the examples)",
                    args.duration
                )
            })?;
        }
        let dem_wall = dem_started.elapsed().as_secs_f64();
        let dem_allocations = (crate::alloc::allocations() - dem_allocs0) as f64;
        let allocations_per_build =
            dem_allocations / (dem.neighbours().builds - dem_builds0).max(1) as f64;

        let n = sim.particles().len();
        let ps = (n as u64 * steps) as f64;
        let s = |d: std::time::Duration| d.as_secs_f64() / wall;
        let share_neighbours = s(dem1.neighbours - dem0.neighbours);
        let share_contacts = s(dem1.contacts - dem0.contacts);
        let share_integration = s(dem1.integration - dem0.integration);
        let share_porosity = s(cpl1.porosity - cpl0.porosity);
        let share_fluid_forces = s(cpl1.forces - cpl0.forces);
        Ok(CoupledBench {
            case: args.case.display().to_string(),
            particles: n,
            threads: rayon::current_num_threads(),
            cells: [settings.gas.nx, settings.gas.ny],
            dt_dem: dt,
            dt_gas: settings.gas.dt,
            substeps: settings.substeps,
            simulated_s: steps as f64 * dt,
            coupled_wall_s: wall,
            coupled_cpu_s: cpu,
            simulated_s_per_wall_hour: steps as f64 * dt / wall * 3600.0,
            coupled_particle_steps_per_s: ps / wall,
            dem_only_wall_s: dem_wall,
            dem_only_particle_steps_per_s: ps / dem_wall,
            throughput_ratio: dem_wall / wall,
            share_dem: share_neighbours + share_contacts + share_integration,
            share_gas: s(cpl1.gas - cpl0.gas),
            share_coupling: share_porosity + share_fluid_forces,
            share_neighbours,
            share_contacts,
            share_integration,
            share_porosity,
            share_fluid_forces,
            share_gas_momentum: s(gas1.momentum - gas0.momentum),
            share_gas_pressure: s(gas1.pressure - gas0.pressure),
            share_gas_turbulence: s(gas1.turbulence - gas0.turbulence),
            settle_wall_s: settle.wall_s,
            gas_steps,
            ms_per_gas_step: (cpl1.gas - cpl0.gas).as_secs_f64() * 1e3 / gas_steps.max(1) as f64,
            neighbour_builds,
            steps_per_build: steps as f64 / neighbour_builds.max(1) as f64,
            transport_iterations_per_solve: (solves1.iterations - solves0.iterations) as f64
                / transport_solves as f64,
            transport_direct_fallbacks: solves1.direct_fallbacks - solves0.direct_fallbacks,
            allocations_per_step: allocations / steps as f64,
            allocations_per_build,
            allocations_per_gas_step: (allocations
                - allocations_per_build * neighbour_builds as f64)
                / gas_steps.max(1) as f64,
            beside_over_before: (!beside_over_before.is_empty())
                .then(|| crate::scaling::median(&beside_over_before)),
            beside_over_before_rounds: beside_over_before,
        })
    })?;
    if args.json {
        println!("{}", serde_json::to_string(&report)?);
    } else {
        println!(
            "coupled bench: {} ({} particles, {}x{} cells, {} DEM steps per gas step), {} \
             thread(s): {:.4} s simulated in {:.2} s wall = {:.1} simulated s per wall hour; \
             {:.3e} particle-steps/s coupled vs {:.3e} DEM only (ratio {:.2}); shares: DEM \
             {:.1}%, gas {:.1}% (momentum {:.1}%, pressure {:.1}%, turbulence {:.1}%), coupling \
             {:.1}% (porosity {:.1}%, fluid forces {:.1}%)",
            report.case,
            report.particles,
            report.cells[0],
            report.cells[1],
            report.substeps,
            report.threads,
            report.simulated_s,
            report.coupled_wall_s,
            report.simulated_s_per_wall_hour,
            report.coupled_particle_steps_per_s,
            report.dem_only_particle_steps_per_s,
            report.throughput_ratio,
            100.0 * report.share_dem,
            100.0 * report.share_gas,
            100.0 * report.share_gas_momentum,
            100.0 * report.share_gas_pressure,
            100.0 * report.share_gas_turbulence,
            100.0 * report.share_coupling,
            100.0 * report.share_porosity,
            100.0 * report.share_fluid_forces,
        );
        println!(
            "  {} gas steps, {:.2} ms each; {:.1} BiCGSTAB iterations per transport solve, {} LU fallbacks; \
             {} neighbour rebuilds (one per {:.1} DEM steps, {:.1}% of the wall time); \
             {:.2} heap allocations per DEM step ({:.0} per rebuild, DEM only; {:.1} per gas \
             step beyond the rebuilds')",
            report.gas_steps,
            report.ms_per_gas_step,
            report.transport_iterations_per_solve,
            report.transport_direct_fallbacks,
            report.neighbour_builds,
            report.steps_per_build,
            100.0 * report.share_neighbours,
            report.allocations_per_step,
            report.allocations_per_build,
            report.allocations_per_gas_step,
        );
        if let Some(ratio) = report.beside_over_before {
            println!(
                "  gas steps beside the DEM steps / before them: median {ratio:.3} over {} \
                 rounds ({})",
                report.beside_over_before_rounds.len(),
                report
                    .beside_over_before_rounds
                    .iter()
                    .map(|r| format!("{r:.3}"))
                    .collect::<Vec<_>>()
                    .join(", ")
            );
        }
    }
    Ok(())
}
