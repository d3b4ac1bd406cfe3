//! `spout`: run, validate and benchmark spouted-bed cases.

mod alloc;
mod bench;
mod bench_coupled;
mod bench_neighbours;
mod fidelity;
mod perf_report;
mod porosity_map;
mod profile_blur;
mod remote;
mod scaling;
mod spout_centre;
mod stability;
mod stats;
mod study;
mod sweep;
mod yue2020;

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use clap::{Parser, Subcommand};
use indicatif::{ProgressBar, ProgressStyle};
use spout_server::artifacts;
use spout_solver::mixing::MixingFit;
use spout_solver::result::SettleReport;
use spout_solver::{Case, CaseError, Control, Observer, Sample, Simulation};

#[global_allocator]
static ALLOC: alloc::CountingAlloc = alloc::CountingAlloc;

#[derive(Parser)]
#[command(
    name = "spout",
    version,
    about = "Spouted-bed CFD-DEM: run, validate, benchmark"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Validate a case and run it in-process; writes DIR/result.json, DIR/particles_final.{csv,vtk}, DIR/bed_height.{csv,svg}.
    Run {
        /// Case file (JSON, case format v1).
        case: PathBuf,
        /// Output folder (created if missing; its other files are kept, an
        /// earlier result.json and error.json are removed when the run
        /// starts; a failed run writes error.json).
        #[arg(long, default_value = "out")]
        out: PathBuf,
        /// Solver threads (default: all cores).
        #[arg(long)]
        threads: Option<usize>,
        /// No progress bar (nor the progress lines a run without a terminal prints instead).
        #[arg(long)]
        quiet: bool,
    },
    /// Print the validated case with every default filled in (stdout), or the
    /// errors; then which physics terms are on and the cost share of each,
    /// from a short probe run (stderr).
    Validate {
        /// Case file (JSON, case format v1).
        case: PathBuf,
        /// DEM steps of the cost probe, from the initial (unsettled) packing
        /// on one thread (0: no probe).
        #[arg(long, default_value_t = 200)]
        probe_steps: u64,
    },
    /// Benchmarks (see docs/performance.md).
    Bench {
        #[command(subcommand)]
        which: bench::BenchCommand,
    },
    /// Fit the mixing correlation to a sweep table (columns rho_star,d_star,u_star,ar,me);
    /// writes DIR/correlation.json and DIR/parity.svg (see docs/mixing.md).
    Correlate {
        /// Sweep table (CSV with a header).
        table: PathBuf,
        /// Output folder (created if missing).
        #[arg(long, default_value = ".")]
        out: PathBuf,
        /// Correlation form (see docs/mixing.md).
        #[arg(long, value_enum, default_value_t)]
        form: study::CorrelationForm,
    },
    /// Run a parameter sweep of a binary base case over rho*, d*, u*, AR and
    /// seeds; writes DIR/cases, DIR/runs, DIR/sweep.csv, DIR/sweep_summary.csv
    /// and DIR/sweep.svg (see docs/mixing.md).
    Sweep {
        /// Sweep file (JSON: base, rho_star, d_star, u_star, ar, seeds, design, keep).
        sweep: PathBuf,
        /// Output folder (created if missing).
        #[arg(long, default_value = "sweep-out")]
        out: PathBuf,
        /// Submit the cases to this Spout server instead of running them here.
        #[arg(long)]
        server: Option<String>,
        /// Solver threads per in-process run (default: all cores).
        #[arg(long)]
        threads: Option<usize>,
    },
    /// Run the case's mixture at the same u/u_mf in a spouted and a fluidized
    /// bed; writes DIR/compare.csv and DIR/compare_mixing.svg.
    CompareBeds {
        /// Case file (JSON, case format v1) with physics.gas: true.
        case: PathBuf,
        /// Output folder (created if missing).
        #[arg(long, default_value = "compare-out")]
        out: PathBuf,
        /// Solver threads (default: all cores).
        #[arg(long)]
        threads: Option<usize>,
    },
    /// Inverse use of a correlation: the largest density ratio (and the range
    /// of aspect ratios) that still reaches a target Me.
    Design(study::DesignArgs),
    /// Studies of the methods (see docs/stability.md).
    Study {
        #[command(subcommand)]
        which: stability::StudyCommand,
    },
    /// Server commands: submit, watch, status, list, cancel, result, demo.
    #[command(flatten)]
    Remote(remote::RemoteCommand),
}

fn main() {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("warn")),
        )
        .with_writer(std::io::stderr)
        .init();
    let cli = Cli::parse();
    let outcome = match cli.command {
        Command::Run {
            case,
            out,
            threads,
            quiet,
        } => run(&case, &out, threads, quiet),
        Command::Validate { case, probe_steps } => validate(&case, probe_steps),
        Command::Bench { which } => bench::run(which),
        Command::Correlate { table, out, form } => study::correlate(&table, &out, form),
        Command::Design(args) => study::design(&args),
        Command::Study { which } => stability::run(which),
        Command::Sweep {
            sweep,
            out,
            server,
            threads,
        } => sweep::sweep(&sweep, &out, server.as_deref(), threads),
        Command::CompareBeds { case, out, threads } => sweep::compare_beds(&case, &out, threads),
        Command::Remote(command) => remote::run(command),
    };
    if let Err(err) = outcome {
        eprintln!("error: {err:#}");
        std::process::exit(1);
    }
}

fn read_case(path: &Path) -> Result<Case> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    Case::from_json(&text).map_err(|e| case_error(path, e))
}

fn case_error(path: &Path, err: CaseError) -> anyhow::Error {
    let mut lines = vec![format!("{} is not a valid case:", path.display())];
    match &err {
        CaseError::Syntax { message } => lines.push(format!("  not JSON: {message}")),
        CaseError::Schema { field, message } => lines.push(format!("  {field}: {message}")),
        CaseError::Invalid(errors) => {
            for e in errors {
                lines.push(format!("  {}: {}", e.field, e.message));
            }
        }
    }
    anyhow::anyhow!(lines.join("\n"))
}

fn validate(path: &Path, probe_steps: u64) -> Result<()> {
    let case = read_case(path)?;
    let scene = case.validate().map_err(|e| case_error(path, e))?;
    println!("{}", serde_json::to_string_pretty(&scene.case)?);
    eprintln!(
        "ok: {} particles, dt_dem = {:.3e} s (t_c = {:.3e} s, t_c/dt = {:.1}), {} steps",
        scene.particle_count(),
        scene.dt,
        scene.contact_time,
        scene.contact_time / scene.dt,
        (scene.duration / scene.dt).round()
    );
    eprint!("{}", physics_terms(&scene));
    if probe_steps > 0 {
        eprint!("{}", cost_probe(scene, probe_steps)?);
    }
    Ok(())
}

/// Which physics terms a scene switches on, one line each.
fn physics_terms(scene: &spout_solver::Scene) -> String {
    use spout_solver::case::{ContactLaw, Dimension, Turbulence};
    let c = &scene.case;
    let on = |b: bool| if b { "on" } else { "off" };
    let mut lines = vec!["physics terms:".to_string()];
    let mut term = |name: &str, state: &str, detail: String| {
        lines.push(
            format!("  {name:<22} {state:<10} {detail}")
                .trim_end()
                .to_string(),
        );
    };
    term(
        "DEM contacts",
        "on",
        format!(
            "{}, k_n = {} N/m, e = {}, mu = {}; {}",
            match c.contact.law {
                ContactLaw::LinearSpringDashpot => "linear spring-dashpot",
                ContactLaw::KickWindowSpringDashpot => "linear spring-dashpot, kick-window dashpot",
            },
            c.contact.stiffness,
            c.contact.restitution,
            c.contact.friction,
            match scene.dimension {
                Dimension::Slab => "slab (spheres between front and back walls)",
                Dimension::Disk => "disk (one layer of disks)",
            }
        ),
    );
    term(
        "frozen particles",
        on(c.physics.frozen_particles),
        String::new(),
    );
    match &scene.coupling {
        Some(cs) => {
            term(
                "gas phase",
                "on",
                format!(
                    "{} x {} cells, dt_gas = {:.3e} s ({} DEM steps per gas step)",
                    cs.gas.nx, cs.gas.ny, cs.gas.dt, cs.substeps
                ),
            );
            term(
                "turbulence model",
                match c.physics.turbulence {
                    Turbulence::KEpsilon => "k-epsilon",
                    Turbulence::Laminar => "laminar",
                },
                String::new(),
            );
            term(
                "porosity smoothing",
                on(cs.porosity_smoothing > 0.0),
                if cs.porosity_smoothing > 0.0 {
                    format!("Gaussian, sigma = {} m", cs.porosity_smoothing)
                } else {
                    String::new()
                },
            );
            term("drag law", &cs.drag, String::new());
            term("Saffman lift", on(cs.saffman), String::new());
            term(
                "Magnus lift",
                on(cs.magnus),
                if cs.magnus {
                    format!("law {}", cs.magnus_law)
                } else {
                    String::new()
                },
            );
            term(
                "two-way coupling",
                on(cs.two_way),
                if cs.two_way {
                    String::new()
                } else {
                    "one-way: the gas ignores the particles' drag".into()
                },
            );
        }
        None => {
            term("gas phase", "off", "DEM only".into());
            for name in [
                "turbulence model",
                "porosity smoothing",
                "drag law",
                "Saffman lift",
                "Magnus lift",
                "two-way coupling",
            ] {
                term(name, "off", "(no gas)".into());
            }
        }
    }
    term(
        "mixing index",
        on(scene.jetsam.is_some()),
        if scene.jetsam.is_some() {
            format!("Lacey, {} x {} cells", c.mixing.cells[0], c.mixing.cells[1])
        } else {
            "(not a binary mixture)".into()
        },
    );
    term(
        "time averaging",
        on(scene.averaging.is_some()),
        scene.averaging.map_or(String::new(), |a| {
            format!(
                "from t = {} s on {} x {} cells",
                a.start, a.cells[0], a.cells[1]
            )
        }),
    );
    term(
        "stop at equilibrium",
        on(c.run.stop_at_equilibrium),
        String::new(),
    );
    lines.push(String::new());
    lines.join("\n")
}

/// Share of each stage in a short probe of the case, measured with the run's
/// own stage timers: `steps` DEM steps from the initial packing (no settling)
/// on one thread.
fn cost_probe(scene: spout_solver::Scene, steps: u64) -> Result<String> {
    let pool = pool(Some(1))?;
    let gas_on = scene.coupling.is_some();
    let probe = pool.install(|| -> Result<_, spout_solver::SimError> {
        let placed = Simulation::new(scene.clone());
        let mut sim = Simulation::with_particles(scene, placed.particles().clone());
        let started = std::time::Instant::now();
        let mut done = 0;
        let mut stopped = None;
        while done < steps {
            if let Err(e) = sim.step() {
                stopped = Some(e);
                break;
            }
            done += 1;
        }
        let wall = started.elapsed().as_secs_f64();
        let gas = sim.coupling().map(|c| (c.gas().timers(), c.exchanges()));
        Ok((
            sim.timers(),
            sim.coupling_timers(),
            gas,
            done,
            wall,
            stopped,
        ))
    })?;
    let (dem, cpl, gas, done, wall, stopped) = probe;
    let secs = |d: std::time::Duration| d.as_secs_f64();
    let (gt, exchanges) = gas.unwrap_or_default();
    let gas_other =
        (secs(cpl.gas) - secs(gt.momentum) - secs(gt.pressure) - secs(gt.turbulence)).max(0.0);
    let stages = [
        ("DEM neighbour search", secs(dem.neighbours)),
        ("DEM contacts", secs(dem.contacts)),
        ("DEM integration", secs(dem.integration)),
        ("porosity", secs(cpl.porosity)),
        ("fluid forces", secs(cpl.forces)),
        ("gas momentum", secs(gt.momentum)),
        ("gas pressure", secs(gt.pressure)),
        ("gas turbulence (k-e)", secs(gt.turbulence)),
        ("gas other (guards)", gas_other),
    ];
    let total = stages
        .iter()
        .map(|s| s.1)
        .sum::<f64>()
        .max(f64::MIN_POSITIVE);
    let mut out = format!(
        "cost shares from a probe: {done} DEM steps ({exchanges} gas steps) from the initial \
         packing, before settling, on 1 thread, {wall:.2} s wall; a real run's shares differ \
         once the bed is settled and spouting:\n"
    );
    for (name, t) in stages {
        if !gas_on && t == 0.0 && !name.starts_with("DEM") {
            continue;
        }
        out.push_str(&format!("  {name:<22} {:>5.1}%\n", 100.0 * t / total));
    }
    if gas_on {
        out.push_str(
            "  (drag, pressure-gradient force and the Saffman and Magnus lifts are all in \
             \"fluid forces\")\n",
        );
    }
    if let Some(e) = stopped {
        out.push_str(&format!("probe stopped early: {e}\n"));
    }
    Ok(out)
}

/// Progress bar on stderr, driven by the run's samples; without a terminal
/// (a run logged to a file, where the bar draws nothing) plain progress
/// lines instead.
struct ProgressObserver {
    bar: ProgressBar,
    lines: Option<ProgressLines>,
}

/// Plain progress lines: one at each tenth of the run and at least one a
/// minute, each with the rate since settling and the time left at it.
struct ProgressLines {
    /// `run.duration`, s.
    duration: f64,
    next_tenth: u32,
    last: std::time::Instant,
    /// When settling ended (the rate counts from there).
    run_started: std::time::Instant,
}

/// Wall time between two progress lines at most.
const PROGRESS_LINE_EVERY: std::time::Duration = std::time::Duration::from_secs(60);

impl ProgressLines {
    fn line(&mut self, s: &Sample) -> Option<String> {
        let tenth = (s.fraction * 10.0).floor().clamp(0.0, 10.0) as u32;
        if tenth < self.next_tenth && self.last.elapsed() < PROGRESS_LINE_EVERY {
            return None;
        }
        self.next_tenth = tenth + 1;
        self.last = std::time::Instant::now();
        let wall = self.run_started.elapsed().as_secs_f64();
        let per_hour = if wall > 0.0 { s.t / wall * 3600.0 } else { 0.0 };
        let left = if s.t > 0.0 {
            format!(
                ", about {:.1} min to go",
                (self.duration - s.t).max(0.0) / s.t * wall / 60.0
            )
        } else {
            String::new()
        };
        let mixing = s
            .mixing_index
            .map_or(String::new(), |m| format!(", M = {m:.3}"));
        let dp = s
            .pressure_drop
            .map_or(String::new(), |p| format!(", bed pressure drop {p:.0} Pa"));
        Some(format!(
            "progress: t = {:.3} of {:.3} s ({:.0}%), {:.1} min since settling, {:.1} simulated s \
             per wall hour{left}; bed height {:.4} m{mixing}{dp}",
            s.t,
            self.duration,
            100.0 * s.fraction,
            wall / 60.0,
            per_hour,
            s.bed_height
        ))
    }
}

impl Observer for ProgressObserver {
    fn settled(&mut self, report: &SettleReport) {
        let message = format!(
            "settled in {:.3} s sim ({:.1} s wall), bed {:.4} m",
            report.time, report.wall_s, report.bed_height
        );
        if let Some(lines) = &mut self.lines {
            lines.run_started = std::time::Instant::now();
            lines.last = lines.run_started;
            eprintln!("progress: {message}");
        }
        self.bar.set_message(message);
    }

    fn sample(&mut self, _sim: &Simulation, s: &Sample) -> Control {
        if let Some(line) = self.lines.as_mut().and_then(|l| l.line(s)) {
            eprintln!("{line}");
        }
        self.bar.set_position((s.fraction * 1000.0).round() as u64);
        let mixing = s
            .mixing_index
            .map_or(String::new(), |m| format!("  M = {m:.3}"));
        self.bar.set_message(format!(
            "t = {:.3} s  bed height {:.4} m  max speed {:.3e} m/s{mixing}",
            s.t, s.bed_height, s.max_speed
        ));
        Control::Continue
    }
}

fn pool(threads: Option<usize>) -> Result<rayon::ThreadPool> {
    let mut builder = rayon::ThreadPoolBuilder::new();
    if let Some(t) = threads {
        if t == 0 {
            bail!("--threads must be at least 1");
        }
        builder = builder.num_threads(t);
    }
    builder.build().context("starting the solver threads")
}

/// error.json of a run a runtime guard stopped: the error (code, message),
/// the time it stopped at (s) and the series sampled before it, each as
/// `[t, value]` pairs: `bed_height` (m), `mixing_index` (−), `pressure_drop`
/// (Pa).
pub(crate) fn failure_record(
    error: &spout_solver::SimError,
    sim: &Simulation,
) -> serde_json::Value {
    let progress = sim.progress();
    let series = |pick: fn(&spout_solver::simulation::RunProgress) -> &Vec<[f64; 2]>| {
        progress.map_or(serde_json::json!([]), |p| serde_json::json!(pick(p)))
    };
    serde_json::json!({
        "error": {"code": error.code(), "message": error.to_string()},
        "stopped_at": sim.time(),
        "bed_height": series(|p| &p.bed_height),
        "mixing_index": series(|p| &p.mixing),
        "pressure_drop": series(|p| &p.pressure),
    })
}

/// Makes `out` ready before a run, so that a folder the results cannot be
/// written to is found before the run, not after it: creates it, checks it
/// takes a file, and removes a result.json an earlier run left there (a
/// folder's result.json is always its latest run's; a run that fails
/// leaves none, and an error.json instead) and an earlier error.json.
/// Other files in it are left alone.
fn prepare_out(out: &Path) -> Result<()> {
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let probe = out.join(".spout-write-check");
    std::fs::write(&probe, b"")
        .and_then(|()| std::fs::remove_file(&probe))
        .with_context(|| format!("{} does not take files", out.display()))?;
    clear_run_records(out)
}

/// Removes the result.json and error.json an earlier run left in `dir`, so
/// that the ones there after this run are its own.
pub(crate) fn clear_run_records(dir: &Path) -> Result<()> {
    for name in ["result.json", "error.json"] {
        match std::fs::remove_file(dir.join(name)) {
            Err(e) if e.kind() != std::io::ErrorKind::NotFound => {
                return Err(e)
                    .with_context(|| format!("removing the earlier {name} in {}", dir.display()));
            }
            _ => {}
        }
    }
    Ok(())
}

fn run(path: &Path, out: &Path, threads: Option<usize>, quiet: bool) -> Result<()> {
    let case = read_case(path)?;
    let scene = case.validate().map_err(|e| case_error(path, e))?;
    let pool = pool(threads)?;
    prepare_out(out)?;
    let bar = if quiet {
        ProgressBar::hidden()
    } else {
        ProgressBar::new(1000)
    };
    bar.set_style(
        ProgressStyle::with_template("{spinner} [{elapsed_precise}] {bar:30} {percent:>3}% {msg}")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    let placing = format!(
        "placing {} particles and settling the bed",
        scene.particle_count()
    );
    if !quiet && !std::io::IsTerminal::is_terminal(&std::io::stderr()) {
        eprintln!("progress: {placing}");
    }
    bar.set_message(placing);
    bar.enable_steady_tick(std::time::Duration::from_millis(200));
    use std::io::IsTerminal;
    let lines = (!quiet && !std::io::stderr().is_terminal()).then(|| ProgressLines {
        duration: scene.duration,
        next_tenth: 0,
        last: std::time::Instant::now(),
        run_started: std::time::Instant::now(),
    });
    let mut observer = ProgressObserver {
        bar: bar.clone(),
        lines,
    };
    let (result, state, partial) = pool.install(|| {
        let mut sim = Simulation::new(scene);
        let result = sim.run(&mut observer);
        // A failed run keeps what it had sampled.
        let partial = result.as_ref().err().map(|e| failure_record(e, &sim));
        (result, artifacts::FinalState::capture(&sim), partial)
    });
    bar.finish_and_clear();
    if let Some(record) = partial {
        let path = out.join("error.json");
        std::fs::write(&path, serde_json::to_string_pretty(&record)? + "\n")
            .with_context(|| format!("writing {}", path.display()))?;
        eprintln!("the samples taken before the failure: {}", path.display());
    }
    let result = result.context("the run stopped")?;
    let json = serde_json::to_string_pretty(&result)?;
    // The same files the service keeps for a job: result.json, the final
    // state (CSV and VTK), the bed-height series (CSV) and its chart (SVG).
    artifacts::write_all(out, &json, &result, &state)
        .with_context(|| format!("writing results to {}", out.display()))?;
    if let Some(mixing) = &result.mixing {
        match &mixing.fit {
            MixingFit::Converged {
                equilibrium,
                equilibrium_std_err,
                decay_rate,
                decay_rate_std_err,
                ..
            } => eprintln!(
                "mixing: Me = {equilibrium:.4} ± {equilibrium_std_err:.4}, \
                 lambda = {decay_rate:.4} ± {decay_rate_std_err:.4} 1/s"
            ),
            MixingFit::NotConverged { reason } => {
                eprintln!("mixing: M(t) not fitted: {reason}")
            }
        }
    }
    eprintln!(
        "done: {:.3} s simulated in {:.1} s wall ({:.2e} particle-steps/s); bed height {:.4} m; \
         wrote {}",
        result.simulated_time,
        result.timing.wall_s,
        result.timing.particle_steps_per_s,
        result.bed_height.mean,
        out.display()
    );
    Ok(())
}
