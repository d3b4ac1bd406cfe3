//! `spout study yue2020`: the rectangular spouted bed of Yue et al. (2020)
//! against its PIV particle velocities (issue 7).
//!
//! Two parts:
//!
//! 1. **the run** (`examples/yue2020.json`, hours on 2 cores): resumable —
//!    the complete solver state is written to `RUN_DIR/checkpoint.bin`
//!    every `--checkpoint-every` wall seconds, after settling, at the end
//!    and on Ctrl-C / SIGTERM (temporary file + rename, so a kill never
//!    leaves a torn file); `--resume` continues it bit for bit
//!    ([`spout_solver::checkpoint`]). The finished run writes
//!    `RUN_DIR/result.json` (with the time averages) and the usual artifacts.
//!    The bed as settling left it is kept in `RUN_DIR/settled.bin`: a
//!    variant of the case (drag law, grid, turbulence, …) starts from it
//!    with `--settled-from` instead of settling again, from the same packing.
//! 2. **the comparison** (`--compare-only` reads an existing result.json):
//!    the time-averaged particle speed across x at H/H0 = 0.15 … 0.80 against
//!    the measured profiles — one overlay chart per height, a CSV, and a
//!    markdown table of peak spout speed, spout half-width at half peak,
//!    RMS difference, annulus speed (|x| > 40 mm) and the convergence check
//!    (the two halves of the averaging window), with a second table of each
//!    half's own peak and half-width against the measurement (could a
//!    window half as long change a verdict?); from the running averages
//!    the run writes (`RUN_DIR/running_profiles.csv`), the peak spout speed
//!    of each growing window against the whole window's (`running_peak.*`).
//!
//! Definitions (applied identically to the measured and the simulated
//! profile; x from the bed's centre line):
//!
//! - **peak**: the largest speed within the spout region |x| ≤
//!   [`SPOUT_REGION_MM`];
//! - **half-width at half peak**: from the peak's position outwards on
//!   each side to the first point below half the peak (linear
//!   interpolation between the bracketing points), half the distance
//!   between the two crossings, mm;
//! - **RMS difference**: √(mean over the measured points of (simulated −
//!   measured)²), the simulated profile interpolated linearly in x to the
//!   measured positions;
//! - **annulus speed**: mean speed over the points with |x| > 40 mm;
//! - **simulated profile at height y**: the averaging grid's particle speed
//!   interpolated linearly in y between the two rows whose centres bracket
//!   y (depth-averaged over the slab; PIV sees the front wall), leaving out
//!   cells whose time-averaged solids fraction is below
//!   [`MIN_SOLIDS_FRACTION`].

use std::fmt::Write as _;
use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use crate::profile_blur;
use crate::spout_centre::{self, SPOUT_CENTRE};
use anyhow::{Context, Result, bail};
use clap::Args;
use spout_server::artifacts::{self, ChartSeries, Guide, chart_svg, chart_svg_with_guides};
use spout_solver::averaging::{Averages, FieldAverages, HalfAverages};
use spout_solver::checkpoint::Checkpoint;
use spout_solver::result::RunStatus;
use spout_solver::simulation::MAX_SETTLE_SPEED;
use spout_solver::{Case, Control, Observer, Sample, Simulation};

/// Heights of the measured profiles, H/H0.
pub const HEIGHTS: [f64; 6] = [0.15, 0.30, 0.45, 0.60, 0.75, 0.80];
/// Static bed height of the experiment, m (README of the reference data).
pub const H0: f64 = 0.2;
/// The annulus: |x| beyond this, mm (issue 7).
pub const ANNULUS_MM: f64 = 40.0;
/// Where the spout peak is looked for: |x| up to this, mm.
pub const SPOUT_REGION_MM: f64 = 40.0;
/// Targets of issue 7: peak speed within 20 % (heights ≥ 0.30), half-width
/// within 25 %, annulus speed below 0.1 m/s, halves within 10 %.
pub const PEAK_TOLERANCE: f64 = 0.20;
pub const HALF_WIDTH_TOLERANCE: f64 = 0.25;
pub const ANNULUS_LIMIT: f64 = 0.1;
pub const HALVES_TOLERANCE: f64 = 0.10;
/// The peak target applies at heights H/H0 ≥ this (issue 7).
pub const LOWEST_TARGET_HEIGHT: f64 = 0.30;
/// A cell enters a simulated profile only if its time-averaged solids
/// fraction is at least this, −. Below it the cell's mean speed comes from a
/// handful of beads: a 5 × 5 mm cell of the 20 mm slab at 1e-3 holds a bead
/// in about 6% of the samples (0.061 beads per sample), some 55 bead-samples
/// in a half of 900 samples, while the jet core at H/H0 = 0.15 held less
/// than 1e-4 (a few beads in 9 s) and set that height's peak; PIV, too, has
/// no velocity where it sees no particles. The spout's peak cells at
/// H/H0 ≥ 0.30 hold 0.02 and more, so the bar leaves them alone.
pub const MIN_SOLIDS_FRACTION: f64 = 1e-3;

/// Whether the peak target applies at H/H0 = `ratio`.
pub fn is_target_height(ratio: f64) -> bool {
    ratio >= LOWEST_TARGET_HEIGHT - 1e-9
}

/// `--stop-when-converged`: how much the window must grow (a share of its
/// samples when the halves first agreed) with the halves agreeing at every
/// check before the run ends, −.
pub const HOLD_FOR: f64 = 0.10;

/// Whether the run may end now ([`Yue2020Args::stop_when_converged`]):
/// `agree` whether the halves agree at every height at this check,
/// `samples` the window's samples; `held_from` the samples when they began
/// to agree without a break (kept between checks, cleared by a break).
pub fn converged_for_long_enough(held_from: &mut Option<u64>, samples: u64, agree: bool) -> bool {
    if !agree {
        *held_from = None;
        return false;
    }
    let from = *held_from.get_or_insert(samples);
    samples as f64 >= from as f64 * (1.0 + HOLD_FOR)
}

/// Heights of `rows` whose halves agree within 10 % ([`HeightComparison::converged`]).
pub fn heights_converged(rows: &[HeightComparison]) -> usize {
    rows.iter().filter(|r| r.converged() == Some(true)).count()
}

/// File in RUN_DIR holding the bed as settling left it (a checkpoint).
pub const SETTLED_BED: &str = "settled.bin";

#[derive(Args)]
pub struct Yue2020Args {
    /// The case (the experiment's set-up; see docs/validation.md).
    #[arg(long, default_value = "examples/yue2020.json")]
    pub case: PathBuf,
    /// Simulated time after settling, s (overrides `run.duration`; a
    /// resumed run may be given a longer one).
    #[arg(long)]
    pub duration: Option<f64>,
    /// Start of the averaging window, s (overrides `averaging.start`).
    #[arg(long)]
    pub average_from: Option<f64>,
    /// Settling ends once every particle is slower than this, m/s (default:
    /// the solver's 1e-3; at most 0.098, half the damped fall speed). The
    /// 175,800-bead bed's bulk is at rest after about 0.75 s of settling,
    /// but single beads keep rolling down the uneven surface at 3–4 cm/s
    /// (the contact law has no rolling resistance); the spout that starts
    /// next moves them anyway.
    #[arg(long)]
    pub settle_speed: Option<f64>,
    /// Solver threads (default: all cores).
    #[arg(long)]
    pub threads: Option<usize>,
    /// Where the comparison goes (CSV, SVG per height, comparison.md).
    #[arg(long, default_value = "docs/validation/yue2020")]
    pub out: PathBuf,
    /// Where the run keeps checkpoint.bin, result.json and its artifacts
    /// (large: keep it out of the repository).
    #[arg(long, default_value = "out/yue2020")]
    pub run_dir: PathBuf,
    /// Continue from RUN_DIR/checkpoint.bin (starts afresh if there is none).
    #[arg(long)]
    pub resume: bool,
    /// Wall seconds between checkpoints (at least 1). At each checkpoint,
    /// and at the end, the log also shows how far the two halves of the
    /// averaging window differ at each height (the convergence check of
    /// issue 7).
    #[arg(long, default_value_t = 300.0)]
    pub checkpoint_every: f64,
    /// End the run before `--duration` once the two halves of the window
    /// agree within 10 % at all six heights (peak and profile) and have
    /// gone on agreeing at every checkpoint while the window grew by
    /// another 10 % of its samples (so a chance crossing of the threshold
    /// does not end it). Checked at checkpoints; a resumed run
    /// counts the growth afresh. The result is that of a shorter run
    /// (status `stopped`); `--resume --duration` can extend it.
    #[arg(long)]
    pub stop_when_converged: bool,
    /// Start from the settled bed of another run instead of settling: its
    /// RUN_DIR/settled.bin (written when its settling ended). The cases
    /// must settle alike (box, species, initial layout, contact law,
    /// dimension, DEM step, seed); they may differ in gas, drag, grid,
    /// turbulence, lift, averaging and duration. Give the same
    /// --settle-speed for a run that is bit for bit the one that settles
    /// itself.
    #[arg(long, conflicts_with = "resume")]
    pub settled_from: Option<PathBuf>,
    /// Only compare: read RUN_DIR/result.json (or --result) and write the comparison.
    #[arg(long)]
    pub compare_only: bool,
    /// The result to compare (default RUN_DIR/result.json); any JSON object
    /// with an `averages` member.
    #[arg(long)]
    pub result: Option<PathBuf>,
    /// Folder of the measured profiles (velocity_hNNN.csv).
    #[arg(long, default_value = "../shared/reference/yue2020_spouted_bed")]
    pub reference: PathBuf,
    /// Compare several runs side by side instead (no run): NAME=RESULT,
    /// RESULT a result.json; repeat for each variant, the first is the
    /// base. Writes OUT/variants.csv, variants.md and charts of the peak
    /// spout speed and half-width against height (variants_peak.svg,
    /// variants_half_width.svg).
    #[arg(long = "variant", value_name = "NAME=RESULT")]
    pub variants: Vec<String>,
}

pub fn run(args: &Yue2020Args) -> Result<()> {
    if !args.variants.is_empty() {
        return compare_variants(args);
    }
    if !args.compare_only {
        let finished = simulate(args)?;
        if !finished {
            return Ok(());
        }
    }
    let result_path = args
        .result
        .clone()
        .unwrap_or_else(|| args.run_dir.join("result.json"));
    let (value, averages) = read_result(&result_path)?;
    let measured = read_reference(&args.reference)?;
    let comparison = compare(&averages, &measured);
    // The wall layer (slab runs of this build): what the PIV camera saw.
    let wall_layer = layer_averages(&value, Layer::Wall)?.map(|a| compare(&a, &measured));
    // The spout's centre per sample, if the run recorded it (this build on).
    let centre_path = result_path.with_file_name(SPOUT_CENTRE);
    let swings = if centre_path.exists() {
        let text = std::fs::read_to_string(&centre_path)
            .with_context(|| format!("reading {}", centre_path.display()))?;
        Some(spout_centre::swings(&spout_centre::parse(&text)?))
    } else {
        None
    };
    let swing_table = swings.as_deref().map(spout_centre::swing_markdown);
    write_comparison(
        &args.out,
        &comparison,
        wall_layer.as_deref(),
        &value,
        swing_table.as_deref(),
    )?;
    if let Some(swings) = &swings {
        std::fs::write(
            args.out.join("spout_swing.csv"),
            spout_centre::swing_csv(swings),
        )?;
    }
    if let Some(table) = &swing_table {
        eprintln!("{table}");
    }
    // The running averages the run wrote next to its result (this build on).
    let running_path = result_path.with_file_name(RUNNING_PROFILES);
    if running_path.exists() {
        let text = std::fs::read_to_string(&running_path)
            .with_context(|| format!("reading {}", running_path.display()))?;
        let peaks = running_peaks(&parse_running_profiles(&text)?);
        std::fs::write(args.out.join("running_peak.csv"), running_peaks_csv(&peaks))?;
        std::fs::write(
            args.out.join("running_peak.svg"),
            running_peak_svg(&peaks, Layer::Depth),
        )?;
        eprintln!("{}", running_summary(&peaks));
    }
    eprintln!("{}", comparison_markdown(&comparison, Layer::Depth, &value));
    if let Some(d) = diagnose(&comparison) {
        eprintln!("{}", diagnosis_markdown(&d));
    }
    if let Some(rows) = &wall_layer {
        eprintln!("{}", comparison_markdown(rows, Layer::Wall, &value));
    }
    eprintln!("wrote {}", args.out.display());
    Ok(())
}

/// A result.json and its depth averages (an error if it has none).
fn read_result(path: &Path) -> Result<(serde_json::Value, Averages)> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let value: serde_json::Value =
        serde_json::from_str(&text).with_context(|| format!("parsing {}", path.display()))?;
    let averages = layer_averages(&value, Layer::Depth)?.with_context(|| {
        format!(
            "{} has no `averages` (was the case run with `averaging`?)",
            path.display()
        )
    })?;
    Ok((value, averages))
}

/// The averages of `layer` in a result JSON (`None` if absent or null).
fn layer_averages(result: &serde_json::Value, layer: Layer) -> Result<Option<Averages>> {
    match result.get(layer.member()) {
        Some(v) if !v.is_null() => serde_json::from_value(v.clone())
            .map(Some)
            .with_context(|| format!("reading `{}`", layer.member())),
        _ => Ok(None),
    }
}

/// File of the running profiles in the run directory.
pub const RUNNING_PROFILES: &str = "running_profiles.csv";

/// The simulated profile at one height of one running average (the window
/// from its start to `end`, [`FieldAverages::running`]).
#[derive(Debug, Clone, PartialEq)]
pub struct RunningProfile {
    /// Which particles were averaged.
    pub layer: Layer,
    /// First sample of the window, s.
    pub start: f64,
    /// Last sample of the window, s.
    pub end: f64,
    /// Samples in the window.
    pub samples: u64,
    /// H/H0 of the height.
    pub ratio: f64,
    /// `[x mm, speed m/s]`.
    pub points: Vec<[f64; 2]>,
}

/// The profiles at every height of every running average of `averages`
/// (`finished`: its [`FieldAverages::finish`], for the grid).
pub fn running_profiles(
    layer: Layer,
    averages: &FieldAverages,
    finished: &Averages,
) -> Vec<RunningProfile> {
    let a = finished;
    averages
        .running()
        .iter()
        .flat_map(|w| {
            HEIGHTS.iter().map(move |&ratio| RunningProfile {
                layer,
                start: w.time[0],
                end: w.time[1],
                samples: w.samples,
                ratio,
                points: half_profile(a, w, ratio * H0),
            })
        })
        .collect()
}

/// One row per point: `layer,window_start_s,window_end_s,samples,h_over_h0,x_mm,speed_m_per_s`
/// (a profile without points, a height no particle reached, is one row
/// with the last two fields empty).
pub fn running_profiles_csv(rows: &[RunningProfile]) -> String {
    let mut out =
        String::from("layer,window_start_s,window_end_s,samples,h_over_h0,x_mm,speed_m_per_s\n");
    for r in rows {
        let head = format!(
            "{},{},{},{},{}",
            r.layer.name(),
            r.start,
            r.end,
            r.samples,
            r.ratio
        );
        if r.points.is_empty() {
            let _ = writeln!(out, "{head},,");
        }
        for p in &r.points {
            let _ = writeln!(out, "{head},{},{}", p[0], p[1]);
        }
    }
    out
}

/// Reads [`running_profiles_csv`] back.
pub fn parse_running_profiles(text: &str) -> Result<Vec<RunningProfile>> {
    let mut rows: Vec<RunningProfile> = Vec::new();
    for (n, line) in text.lines().enumerate().skip(1) {
        let f: Vec<&str> = line.split(',').collect();
        let bad = || anyhow::anyhow!("{RUNNING_PROFILES} line {}: {line:?}", n + 1);
        if f.len() != 7 {
            return Err(bad());
        }
        let layer = [Layer::Depth, Layer::Wall]
            .into_iter()
            .find(|l| l.name() == f[0])
            .ok_or_else(bad)?;
        let num = |k: usize| f[k].parse::<f64>().map_err(|_| bad());
        let (start, end, ratio) = (num(1)?, num(2)?, num(4)?);
        let samples = f[3].parse::<u64>().map_err(|_| bad())?;
        let point = match (f[5], f[6]) {
            ("", "") => None,
            _ => Some([num(5)?, num(6)?]),
        };
        match rows.last_mut() {
            Some(r) if r.layer == layer && r.end == end && r.ratio == ratio => {
                r.points.extend(point)
            }
            _ => rows.push(RunningProfile {
                layer,
                start,
                end,
                samples,
                ratio,
                points: point.into_iter().collect(),
            }),
        }
    }
    Ok(rows)
}

/// The peak of one running profile, and relative to the whole window's.
#[derive(Debug, Clone, PartialEq)]
pub struct RunningPeak {
    /// Which particles were averaged.
    pub layer: Layer,
    /// Last sample of the window, s.
    pub end: f64,
    /// Samples in the window.
    pub samples: u64,
    /// H/H0 of the height, −.
    pub ratio: f64,
    /// Peak spout speed of the running average, m/s.
    pub peak: Option<f64>,
    /// `peak / (the whole window's peak) − 1`, −.
    pub relative: Option<f64>,
    /// The window's share of the whole window's samples, −.
    pub share: f64,
}

/// [`peak`] of every running profile, against the last (whole) window of
/// its layer and height.
pub fn running_peaks(rows: &[RunningProfile]) -> Vec<RunningPeak> {
    let whole = |r: &RunningProfile| {
        rows.iter()
            .filter(|q| q.layer == r.layer && q.ratio == r.ratio)
            .max_by_key(|q| q.samples)
    };
    rows.iter()
        .map(|r| {
            let last = whole(r);
            let value = peak(&r.points).map(|p| p[1]);
            let final_peak = last.and_then(|q| peak(&q.points)).map(|p| p[1]);
            RunningPeak {
                layer: r.layer,
                end: r.end,
                samples: r.samples,
                ratio: r.ratio,
                peak: value,
                relative: relative(value, final_peak),
                share: last.map_or(0.0, |q| r.samples as f64 / q.samples as f64),
            }
        })
        .collect()
}

/// `layer,window_end_s,samples,share,h_over_h0,peak_m_per_s,relative_to_whole_window`.
pub fn running_peaks_csv(peaks: &[RunningPeak]) -> String {
    let mut out = String::from(
        "layer,window_end_s,samples,share,h_over_h0,peak_m_per_s,relative_to_whole_window\n",
    );
    for p in peaks {
        let f = |v: Option<f64>| v.map_or(String::new(), |v| format!("{v}"));
        let _ = writeln!(
            out,
            "{},{},{},{},{},{},{}",
            p.layer.name(),
            p.end,
            p.samples,
            p.share,
            p.ratio,
            f(p.peak),
            f(p.relative)
        );
    }
    out
}

/// Largest |relative| change of the running peak over the windows that hold
/// at least half of the samples, per height of `layer`: how far the mean
/// still moved while the second half of the window came in.
pub fn running_drift(peaks: &[RunningPeak], layer: Layer) -> Vec<(f64, Option<f64>)> {
    HEIGHTS
        .iter()
        .map(|&ratio| {
            let changes: Option<Vec<f64>> = peaks
                .iter()
                .filter(|p| p.layer == layer && p.ratio == ratio && p.share >= 0.5)
                .map(|p| p.relative.map(f64::abs))
                .collect();
            // No windows (a layer not averaged), or one without a peak: unknown.
            let drift = changes
                .filter(|c| !c.is_empty())
                .map(|c| c.into_iter().fold(0.0, f64::max));
            (ratio, drift)
        })
        .collect()
}

fn running_summary(peaks: &[RunningPeak]) -> String {
    let mut out = String::from(
        "running averages: largest change of the peak spout speed over the windows holding at least half of the samples:",
    );
    for layer in [Layer::Depth, Layer::Wall] {
        let drift = running_drift(peaks, layer);
        if drift.iter().all(|d| d.1.is_none()) {
            continue;
        }
        let _ = write!(out, "\n  {}:", layer.name());
        for (ratio, d) in drift {
            let _ = write!(out, " H/H0 {ratio:.2} {}", pct(d));
        }
    }
    out
}

/// The running peak of each height against the window's end, as a share
/// of the whole window's peak, with the ±10% band of the halves check.
pub fn running_peak_svg(peaks: &[RunningPeak], layer: Layer) -> String {
    const COLOURS: [&str; 6] = [
        "#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b",
    ];
    let lines: Vec<Vec<[f64; 2]>> = HEIGHTS
        .iter()
        .map(|&ratio| {
            peaks
                .iter()
                .filter(|p| p.layer == layer && p.ratio == ratio)
                .filter_map(|p| p.relative.map(|r| [p.end, 1.0 + r]))
                .collect()
        })
        .collect();
    let series: Vec<ChartSeries<'_>> = lines
        .iter()
        .zip(COLOURS)
        .map(|(points, colour)| ChartSeries {
            points,
            colour,
            markers: false,
        })
        .collect();
    let guides = [
        Guide {
            y: 1.1,
            colour: "#7f7f7f",
            label: "+10%",
        },
        Guide {
            y: 0.9,
            colour: "#7f7f7f",
            label: "-10%",
        },
    ];
    chart_svg_with_guides(
        &format!(
            "Running average ({}): peak spout speed / whole-window peak; H/H0 0.15 blue, 0.30 orange, 0.45 green, 0.60 red, 0.75 purple, 0.80 brown",
            layer.name()
        ),
        "end of the averaging window (s)",
        "peak of the running average / final peak (-)",
        &series,
        &guides,
    )
}

/// Which simulated averages a comparison reads.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Layer {
    /// Every particle: the depth average (`averages`).
    Depth,
    /// The particles at the front and back faces (`wall_layer_averages`),
    /// the layer PIV through a glass face sees.
    Wall,
}

impl Layer {
    /// The member of result.json holding these averages.
    pub fn member(self) -> &'static str {
        match self {
            Layer::Depth => "averages",
            Layer::Wall => "wall_layer_averages",
        }
    }

    fn label(self) -> &'static str {
        match self {
            Layer::Depth => "depth average (every particle)",
            Layer::Wall => "wall layer (centres within one diameter of the front or back face)",
        }
    }

    /// Its name in CSV files.
    pub fn name(self) -> &'static str {
        match self {
            Layer::Depth => "depth",
            Layer::Wall => "wall_layer",
        }
    }

    /// Suffix of its output files.
    fn suffix(self) -> &'static str {
        match self {
            Layer::Depth => "",
            Layer::Wall => "_wall_layer",
        }
    }
}

// ------------------------------------------------------------------ the run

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

/// Writes `bytes` to `path` atomically: a temporary file in the same
/// folder, flushed to disk, then renamed over the old one, and (on Unix)
/// the folder flushed so the rename itself survives a power cut.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    let tmp = path.with_extension("bin.tmp");
    {
        let mut f =
            std::fs::File::create(&tmp).with_context(|| format!("creating {}", tmp.display()))?;
        f.write_all(bytes)
            .with_context(|| format!("writing {}", tmp.display()))?;
        f.sync_all()
            .with_context(|| format!("syncing {}", tmp.display()))?;
    }
    std::fs::rename(&tmp, path).with_context(|| format!("renaming to {}", path.display()))?;
    // A folder can be opened and flushed on Unix only.
    #[cfg(unix)]
    {
        let folder = match path.parent() {
            Some(p) if !p.as_os_str().is_empty() => p,
            _ => Path::new("."),
        };
        std::fs::File::open(folder)
            .and_then(|d| d.sync_all())
            .with_context(|| format!("syncing the folder {}", folder.display()))?;
    }
    Ok(())
}

/// Raises the flag on Ctrl-C or SIGTERM (a thread with a small tokio runtime).
fn stop_flag() -> Arc<AtomicBool> {
    let flag = Arc::new(AtomicBool::new(false));
    let raised = flag.clone();
    std::thread::spawn(move || {
        let Ok(rt) = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
        else {
            return;
        };
        rt.block_on(async move {
            #[cfg(unix)]
            {
                use tokio::signal::unix::{SignalKind, signal};
                let Ok(mut term) = signal(SignalKind::terminate()) else {
                    return;
                };
                tokio::select! {
                    _ = tokio::signal::ctrl_c() => {}
                    _ = term.recv() => {}
                }
            }
            #[cfg(not(unix))]
            {
                let _ = tokio::signal::ctrl_c().await;
            }
            eprintln!("stop requested: finishing the step and writing a checkpoint");
            raised.store(true, Ordering::SeqCst);
        });
    });
    flag
}

/// Logs progress lines and writes checkpoints at samples.
struct RunObserver {
    checkpoint: PathBuf,
    every_s: f64,
    last_checkpoint: Option<Instant>,
    last_log: Option<Instant>,
    session: Instant,
    /// Wall instant and simulated time of this session's first sample.
    first_sample: Option<(Instant, f64)>,
    stop: Arc<AtomicBool>,
    error: Option<anyhow::Error>,
    /// The spout's centre at each sample of the averaging window, appended
    /// to RUN_DIR/spout_centre.csv.
    centre_log: Option<CentreLog>,
    /// The halves check at checkpoints (if the measured profiles were read).
    watch: Option<ConvergenceWatch>,
}

/// The convergence check at checkpoints: logs the halves at each height
/// and, with `--stop-when-converged`, says when the run may end.
struct ConvergenceWatch {
    measured: Vec<Profile>,
    stop_when_converged: bool,
    /// See [`converged_for_long_enough`].
    held_from: Option<u64>,
}

impl ConvergenceWatch {
    /// Logs the halves of the running averages; `true` when the run may
    /// end (`--stop-when-converged` only).
    fn check(&mut self, sim: &Simulation) -> bool {
        let Some(running) = sim.progress().and_then(|p| p.averages.as_ref()) else {
            return false;
        };
        let averages = running.finish();
        if averages.halves.is_none() {
            eprintln!(
                "halves: not yet ({} samples in the window)",
                averages.samples
            );
            return false;
        }
        let rows = compare(&averages, &self.measured);
        let mut line = format!("halves over {} samples:", averages.samples);
        for r in &rows {
            let _ = write!(
                line,
                " {:.2} peak {} profile {};",
                r.ratio,
                pct(r.halves_peak()),
                pct(r.halves_profile)
            );
        }
        let agree = heights_converged(&rows);
        let _ = write!(
            line,
            " within {:.0}% at {agree} of {} heights",
            100.0 * HALVES_TOLERANCE,
            rows.len()
        );
        eprintln!("{line}");
        let may_end =
            converged_for_long_enough(&mut self.held_from, averages.samples, agree == rows.len());
        if may_end && self.stop_when_converged {
            eprintln!(
                "converged: the halves have agreed at every height since {} samples (now {}); ending the run",
                self.held_from.unwrap_or(0),
                averages.samples
            );
        }
        may_end && self.stop_when_converged
    }
}

/// Where and from when [`RunObserver`] records the spout's centre.
struct CentreLog {
    file: std::io::BufWriter<std::fs::File>,
    /// Samples before this are not recorded, s (the averaging start).
    start: f64,
}

impl CentreLog {
    /// Opens RUN_DIR/spout_centre.csv for a case with averaging: appending
    /// when the run continues (`resumed`: the simulation has run steps
    /// since settling), else afresh.
    fn open(run_dir: &Path, start: f64, resumed: bool) -> Result<CentreLog> {
        let path = run_dir.join(SPOUT_CENTRE);
        let fresh = !resumed || !path.exists();
        let file = std::fs::OpenOptions::new()
            .create(true)
            .write(true)
            .append(!fresh)
            .truncate(fresh)
            .open(&path)
            .with_context(|| format!("opening {}", path.display()))?;
        let mut file = std::io::BufWriter::new(file);
        if fresh {
            writeln!(file, "{}", spout_centre::HEADER)?;
        }
        Ok(CentreLog { file, start })
    }

    fn record(&mut self, sim: &Simulation, t: f64) -> std::io::Result<()> {
        if t < self.start {
            return Ok(());
        }
        let p = sim.particles();
        let width = sim.scene().width;
        let centres: Vec<(f64, Option<f64>)> = HEIGHTS
            .iter()
            .map(|&ratio| {
                let c = spout_centre::centre(
                    &p.position,
                    &p.velocity,
                    width,
                    ratio * H0,
                    spout_centre::BAND_M,
                    SPOUT_REGION_MM,
                );
                (ratio, c)
            })
            .collect();
        self.file
            .write_all(spout_centre::lines(t, &centres).as_bytes())
    }
}

impl RunObserver {
    fn write(&mut self, sim: &Simulation) {
        // The centre log reaches at least as far as the checkpoint.
        if let Some(log) = self.centre_log.as_mut()
            && let Err(e) = log.file.flush()
        {
            eprintln!("spout centre log: {e}");
            self.error = Some(anyhow::Error::from(e).context("writing the spout centre log"));
        }
        let started = Instant::now();
        let written = Checkpoint::of(sim)
            .map_err(anyhow::Error::from)
            .and_then(|cp| cp.to_bytes().map_err(anyhow::Error::from))
            .and_then(|bytes| {
                write_atomic(&self.checkpoint, &bytes)?;
                Ok(bytes.len())
            });
        match written {
            Ok(bytes) => eprintln!(
                "checkpoint at t = {:.4} s ({:.1} MB, {:.1} s) -> {}",
                sim.time(),
                bytes as f64 / 1e6,
                started.elapsed().as_secs_f64(),
                self.checkpoint.display()
            ),
            Err(e) => {
                eprintln!("checkpoint failed: {e:#}");
                self.error = Some(e);
            }
        }
        self.last_checkpoint = Some(Instant::now());
    }
}

impl Observer for RunObserver {
    fn settled(&mut self, report: &spout_solver::result::SettleReport) {
        eprintln!(
            "settled in {:.3} s of bed time ({} steps, {:.0} s wall): bed height {:.4} m, at rest: {}",
            report.time, report.steps, report.wall_s, report.bed_height, report.at_rest
        );
    }

    fn sample(&mut self, sim: &Simulation, s: &Sample) -> Control {
        let (at0, t0) = *self.first_sample.get_or_insert((Instant::now(), s.t));
        if let Some(log) = self.centre_log.as_mut()
            && let Err(e) = log.record(sim, s.t)
        {
            self.error = Some(anyhow::Error::from(e).context("writing the spout centre log"));
            return Control::Stop;
        }
        let due = self
            .last_checkpoint
            .is_none_or(|at| at.elapsed().as_secs_f64() >= self.every_s);
        if due {
            self.write(sim);
            if let Some(watch) = self.watch.as_mut()
                && watch.check(sim)
            {
                return Control::Stop;
            }
        }
        if self
            .last_log
            .is_none_or(|at| at.elapsed().as_secs_f64() >= 60.0)
        {
            let wall = self.session.elapsed().as_secs_f64();
            // Over the run steps of this session (settling excluded).
            let stepping = at0.elapsed().as_secs_f64();
            let rate = if stepping > 0.0 {
                (s.t - t0) / stepping * 3600.0
            } else {
                0.0
            };
            eprintln!(
                "t = {:.4} s ({:.1}%), wall {:.0} s this session, {:.4} simulated s per wall hour, \
                 bed height {:.4} m, max speed {:.2} m/s, dp {}",
                s.t,
                100.0 * s.fraction,
                wall,
                rate,
                s.bed_height,
                s.max_speed,
                s.pressure_drop
                    .map_or("-".to_string(), |p| format!("{p:.1} Pa"))
            );
            self.last_log = Some(Instant::now());
        }
        Control::Continue
    }

    fn cancelled(&mut self) -> bool {
        self.stop.load(Ordering::SeqCst)
    }
}

/// Runs or resumes the case; `true` once the run is complete and
/// RUN_DIR/result.json written.
fn simulate(args: &Yue2020Args) -> Result<bool> {
    let text = std::fs::read_to_string(&args.case)
        .with_context(|| format!("reading {}", args.case.display()))?;
    let mut case =
        Case::from_json(&text).map_err(|e| anyhow::anyhow!("{}: {e}", args.case.display()))?;
    if let Some(d) = args.duration {
        case.run.duration = d;
    }
    if let Some(start) = args.average_from {
        match case.averaging.as_mut() {
            Some(a) => a.start = start,
            None => bail!("--average-from needs `averaging` in the case"),
        }
    }
    if args.stop_when_converged && case.averaging.is_none() {
        bail!("--stop-when-converged needs `averaging` in the case (the halves of its window)");
    }
    let mut scene = case
        .validate()
        .map_err(|e| anyhow::anyhow!("{}: {e}", args.case.display()))?;
    if let Some(v) = args.settle_speed {
        scene.settle_speed = settle_speed(v)?;
    }
    // The halves check at checkpoints needs the measured profiles (for the
    // heights and the spout region only; optional unless it may end the run).
    let watch = match read_reference(&args.reference) {
        Ok(measured) => Some(ConvergenceWatch {
            measured,
            stop_when_converged: args.stop_when_converged,
            held_from: None,
        }),
        Err(e) if args.stop_when_converged => {
            return Err(
                e.context("--stop-when-converged compares the halves at the measured heights")
            );
        }
        Err(e) => {
            eprintln!("no halves check at checkpoints: {e:#}");
            None
        }
    };
    std::fs::create_dir_all(&args.run_dir)
        .with_context(|| format!("creating {}", args.run_dir.display()))?;
    let checkpoint = args.run_dir.join("checkpoint.bin");
    let pool = pool(args.threads)?;
    let mut sim = if checkpoint.exists() {
        if !args.resume {
            bail!(
                "{} exists: pass --resume to continue that run, or remove it to start afresh",
                checkpoint.display()
            );
        }
        let bytes = std::fs::read(&checkpoint)
            .with_context(|| format!("reading {}", checkpoint.display()))?;
        let cp = Checkpoint::from_bytes(&bytes)
            .with_context(|| format!("reading {}", checkpoint.display()))?;
        eprintln!(
            "resuming {} at t = {:.4} s of {:.4} s",
            checkpoint.display(),
            cp.time,
            scene.duration
        );
        cp.resume(scene)?
    } else if let Some(path) = &args.settled_from {
        let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
        let cp = Checkpoint::from_bytes(&bytes)
            .with_context(|| format!("reading {}", path.display()))?;
        eprintln!(
            "starting from the settled bed of {}; then {:.3} s of bed time",
            path.display(),
            scene.duration
        );
        cp.start_from_settled(scene)
            .with_context(|| format!("starting from {}", path.display()))?
    } else {
        if args.resume {
            eprintln!("no checkpoint at {}: starting afresh", checkpoint.display());
        }
        eprintln!(
            "placing {} particles; settling, then {:.3} s of bed time",
            scene.particle_count(),
            scene.duration
        );
        pool.install(|| Simulation::new(scene))
    };
    let mut observer = RunObserver {
        watch,
        checkpoint: checkpoint.clone(),
        every_s: args.checkpoint_every.max(1.0),
        last_checkpoint: None,
        last_log: None,
        session: Instant::now(),
        first_sample: None,
        stop: stop_flag(),
        error: None,
        centre_log: match &sim.scene().averaging {
            Some(a) => Some(CentreLog::open(
                &args.run_dir,
                a.start,
                sim.progress().is_some(),
            )?),
            None => None,
        },
    };
    // A resumed run's first sample comes a sample interval later: the
    // checkpoint it came from is fresh, so count from now.
    if args.resume && sim.progress().is_some() {
        observer.last_checkpoint = Some(Instant::now());
    }
    if !sim.is_settled() {
        if !settle_in_chunks(&mut sim, &mut observer, &pool)? {
            return Ok(false);
        }
        // The bed as settling left it, for other runs' --settled-from.
        let settled = args.run_dir.join(SETTLED_BED);
        // settle_in_chunks has just written this state to the checkpoint.
        let bytes = std::fs::read(&checkpoint)
            .with_context(|| format!("reading {}", checkpoint.display()))?;
        write_atomic(&settled, &bytes).with_context(|| format!("writing {}", settled.display()))?;
        eprintln!("settled bed kept in {}", settled.display());
    }
    let result = pool.install(|| sim.run(&mut observer));
    let result = match result {
        Ok(r) => r,
        Err(e) => {
            // The state after a guard fired is not worth resuming; the last
            // checkpoint (before it) is kept.
            return Err(anyhow::Error::from(e).context(format!(
                "the run stopped; the last checkpoint is {}",
                checkpoint.display()
            )));
        }
    };
    observer.write(&sim);
    if let Some(e) = observer.error.take() {
        return Err(e.context("writing the checkpoint"));
    }
    if let Some(watch) = observer.watch.as_mut()
        && result.status != RunStatus::Stopped
    {
        // The window as it ends (a run stopped at convergence logged it).
        watch.check(&sim);
    }
    if result.status == RunStatus::Cancelled {
        eprintln!(
            "stopped at t = {:.4} s; continue with --resume (checkpoint {})",
            sim.time(),
            checkpoint.display()
        );
        return Ok(false);
    }
    let json = serde_json::to_string_pretty(&result)?;
    let state = artifacts::FinalState::capture(&sim);
    artifacts::write_all(&args.run_dir, &json, &result, &state)
        .with_context(|| format!("writing results to {}", args.run_dir.display()))?;
    if let Some(progress) = sim.progress() {
        // The result holds each layer's finished averages (their grid).
        let layers = [
            progress
                .averages
                .as_ref()
                .zip(result.averages.as_ref())
                .map(|(a, f)| (Layer::Depth, a, f)),
            progress
                .wall_layer
                .as_ref()
                .zip(result.wall_layer_averages.as_ref())
                .map(|((_, a), f)| (Layer::Wall, a, f)),
        ];
        let rows: Vec<RunningProfile> = layers
            .into_iter()
            .flatten()
            .flat_map(|(layer, a, f)| running_profiles(layer, a, f))
            .collect();
        let path = args.run_dir.join(RUNNING_PROFILES);
        std::fs::write(&path, running_profiles_csv(&rows))
            .with_context(|| format!("writing {}", path.display()))?;
    }
    eprintln!(
        "done: {:.3} s simulated, {:.0} s wall over all sessions ({:.2e} particle-steps/s); wrote {}",
        result.simulated_time,
        result.timing.wall_s,
        result.timing.particle_steps_per_s,
        args.run_dir.display()
    );
    Ok(true)
}

/// Settles the bed in chunks of about `--checkpoint-every` wall seconds with
/// a checkpoint after each (settling 175,800 beads takes the better part of
/// an hour on 2 cores, and a kill must not lose it; the solver's settling
/// report and time budget count over all chunks). `false` when stopped
/// (Ctrl-C / SIGTERM) before the bed came to rest: the checkpoint then holds
/// the partly settled bed and `--resume` settles on from it.
fn settle_in_chunks(
    sim: &mut Simulation,
    observer: &mut RunObserver,
    pool: &rayon::ThreadPool,
) -> Result<bool> {
    loop {
        let chunk = Instant::now();
        let (stop, every) = (observer.stop.clone(), observer.every_s);
        let report = pool.install(|| {
            sim.settle_until_cancelled(&mut || {
                stop.load(Ordering::SeqCst) || chunk.elapsed().as_secs_f64() >= every
            })
        })?;
        // (Once settled, `run` prints the total settling report.)
        if !sim.is_settled() {
            eprintln!(
                "settling: {:.3} s of bed time so far, max speed {:.2e} m/s (at rest below {:.0e}), bed height {:.4} m",
                report.time,
                report.max_speed,
                sim.scene().settle_speed,
                report.bed_height
            );
        }
        observer.write(sim);
        if let Some(e) = observer.error.take() {
            return Err(e.context("writing the checkpoint"));
        }
        if sim.is_settled() {
            return Ok(true);
        }
        if observer.stop.load(Ordering::SeqCst) {
            eprintln!(
                "stopped while settling; continue with --resume (checkpoint {})",
                observer.checkpoint.display()
            );
            return Ok(false);
        }
    }
}

// ------------------------------------------------------------ the comparison

/// A measured profile: x (mm from the centre line) and speed (m/s).
#[derive(Debug, Clone, PartialEq)]
pub struct Profile {
    pub points: Vec<[f64; 2]>,
}

/// Reads `velocity_hNNN.csv` for every height of [`HEIGHTS`].
pub fn read_reference(dir: &Path) -> Result<Vec<Profile>> {
    HEIGHTS
        .iter()
        .map(|h| {
            let path = dir.join(format!("velocity_h{:03}.csv", (h * 100.0).round() as u32));
            let text = std::fs::read_to_string(&path)
                .with_context(|| format!("reading {}", path.display()))?;
            parse_profile(&text).with_context(|| format!("parsing {}", path.display()))
        })
        .collect()
}

/// `x_mm,velocity_m_per_s` rows after `#` comments and a header line.
pub fn parse_profile(text: &str) -> Result<Profile> {
    let mut points = Vec::new();
    for line in text.lines() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') || line.starts_with("x_mm") {
            continue;
        }
        let mut parts = line.split(',');
        let (Some(x), Some(v)) = (parts.next(), parts.next()) else {
            bail!("expected `x_mm,velocity`, got {line:?}");
        };
        let x: f64 = x.trim().parse().with_context(|| format!("x in {line:?}"))?;
        let v: f64 = v
            .trim()
            .parse()
            .with_context(|| format!("speed in {line:?}"))?;
        points.push([x, v]);
    }
    points.sort_by(|a, b| a[0].total_cmp(&b[0]));
    if points.len() < 3 {
        bail!("a profile needs at least 3 points");
    }
    Ok(Profile { points })
}

/// Peak (x, speed) within |x| ≤ [`SPOUT_REGION_MM`].
pub fn peak(points: &[[f64; 2]]) -> Option<[f64; 2]> {
    points
        .iter()
        .filter(|p| p[0].abs() <= SPOUT_REGION_MM && p[1].is_finite())
        .copied()
        .max_by(|a, b| a[1].total_cmp(&b[1]))
}

/// Half-width at half peak, mm (see the module doc); `None` if the profile
/// does not fall below half the peak on both sides.
pub fn half_width(points: &[[f64; 2]]) -> Option<f64> {
    let [xp, vp] = peak(points)?;
    let half = 0.5 * vp;
    let k = points.iter().position(|p| p[0] == xp && p[1] == vp)?;
    let crossing = |a: [f64; 2], b: [f64; 2]| a[0] + (half - a[1]) * (b[0] - a[0]) / (b[1] - a[1]);
    let right = (k + 1..points.len())
        .find(|&i| points[i][1] < half)
        .map(|i| crossing(points[i - 1], points[i]))?;
    let left = (0..k)
        .rev()
        .find(|&i| points[i][1] < half)
        .map(|i| crossing(points[i + 1], points[i]))?;
    Some(0.5 * (right - left))
}

/// Mean speed over |x| > [`ANNULUS_MM`].
pub fn annulus_speed(points: &[[f64; 2]]) -> Option<f64> {
    let v: Vec<f64> = points
        .iter()
        .filter(|p| p[0].abs() > ANNULUS_MM)
        .map(|p| p[1])
        .collect();
    (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64)
}

/// √(mean (sim − meas)²) over the measured points inside the simulated range.
pub fn rms_difference(simulated: &[[f64; 2]], measured: &[[f64; 2]]) -> Option<f64> {
    let d: Vec<f64> = measured
        .iter()
        .filter_map(|m| profile_blur::interpolate_within(simulated, m[0]).map(|s| s - m[1]))
        .collect();
    (!d.is_empty()).then(|| (d.iter().map(|x| x * x).sum::<f64>() / d.len() as f64).sqrt())
}

/// The simulated speed across x at height `y` (m): rows bracketing y by
/// their centres, linear in y; x in mm from the centre line. Cells without
/// particles, or with a solids fraction below [`MIN_SOLIDS_FRACTION`]
/// (`solids`, per cell like `speed`), are left out.
pub fn profile_from_cells(
    nx: usize,
    ny: usize,
    width: f64,
    height: f64,
    speed: &[Option<f64>],
    solids: &[f64],
    y: f64,
) -> Vec<[f64; 2]> {
    let dy = height / ny as f64;
    let f = (y / dy - 0.5).clamp(0.0, (ny - 1) as f64);
    let j0 = (f.floor() as usize).min(ny - 1);
    let j1 = (j0 + 1).min(ny - 1);
    let t = f - j0 as f64;
    let dx = width / nx as f64;
    (0..nx)
        .filter_map(|i| {
            let cell = |c: usize| {
                let populated = solids.get(c).is_some_and(|&f| f >= MIN_SOLIDS_FRACTION);
                speed.get(c).copied().flatten().filter(|_| populated)
            };
            let (a, b) = (cell(j0 * nx + i), cell(j1 * nx + i));
            let v = match (a, b) {
                (Some(a), Some(b)) => (1.0 - t) * a + t * b,
                (Some(a), None) => a,
                (None, Some(b)) => b,
                (None, None) => return None,
            };
            Some([((i as f64 + 0.5) * dx - 0.5 * width) * 1e3, v])
        })
        .collect()
}

/// [`profile_from_cells`] on the grid of `a`, for its whole window's or one
/// of its halves' cells.
fn grid_profile(a: &Averages, speed: &[Option<f64>], solids: &[f64], y: f64) -> Vec<[f64; 2]> {
    profile_from_cells(a.nx, a.ny, a.width, a.height, speed, solids, y)
}

fn half_profile(a: &Averages, half: &HalfAverages, y: f64) -> Vec<[f64; 2]> {
    grid_profile(a, &half.particle_speed, &half.solids_fraction, y)
}

/// Relative L1 difference of two profiles on the same x points, −.
fn relative_difference(a: &[[f64; 2]], b: &[[f64; 2]]) -> Option<f64> {
    let (mut num, mut den) = (0.0, 0.0);
    for p in a {
        if let Some(q) = b.iter().find(|q| q[0] == p[0]) {
            num += (p[1] - q[1]).abs();
            den += 0.5 * (p[1] + q[1]);
        }
    }
    (den > 0.0).then_some(num / den)
}

/// The profile mirrored about the centre line and averaged with itself,
/// (v(x) + v(−x))/2, at the x that have a mirror point (within 1 µm): a
/// spout leaning to either side (it deflects and switches sides, the subject
/// of Yue et al. 2020) gives the same symmetrised profile.
pub fn symmetrised(points: &[[f64; 2]]) -> Vec<[f64; 2]> {
    points
        .iter()
        .filter_map(|p| {
            let mirror = points.iter().find(|q| (q[0] + p[0]).abs() < 1e-3)?;
            Some([p[0], 0.5 * (p[1] + mirror[1])])
        })
        .collect()
}

/// One height's comparison.
#[derive(Debug, Clone, PartialEq)]
pub struct HeightComparison {
    /// H/H0, −.
    pub ratio: f64,
    /// Height above the distributor, m.
    pub y: f64,
    pub measured: Vec<[f64; 2]>,
    pub simulated: Vec<[f64; 2]>,
    /// Peak speed, m/s.
    pub peak_measured: Option<f64>,
    pub peak_simulated: Option<f64>,
    /// Half-width at half peak, mm.
    pub half_width_measured: Option<f64>,
    pub half_width_simulated: Option<f64>,
    /// RMS difference, m/s.
    pub rms: Option<f64>,
    /// Mean speed over |x| > 40 mm, m/s.
    pub annulus_measured: Option<f64>,
    pub annulus_simulated: Option<f64>,
    /// Peak speed of the first and the second half of the window, m/s.
    pub peak_halves: [Option<f64>; 2],
    /// Half-width at half peak of the first and the second half, mm.
    pub half_width_halves: [Option<f64>; 2],
    /// Halves of the window: the relative L1 difference of the profiles, −.
    pub halves_profile: Option<f64>,
    /// The same for the [`symmetrised`] profiles of the halves, −: how much
    /// of `halves_profile` is the spout leaning to one side, then the other.
    pub halves_symmetrised: Option<f64>,
}

fn relative(a: Option<f64>, b: Option<f64>) -> Option<f64> {
    match (a, b) {
        (Some(a), Some(b)) if b != 0.0 => Some((a - b) / b),
        _ => None,
    }
}

/// (first − second) / their mean, −: how far two halves' figures differ.
fn halves_difference([a, b]: [Option<f64>; 2]) -> Option<f64> {
    match (a, b) {
        (Some(a), Some(b)) if a + b > 0.0 => Some((a - b) / (0.5 * (a + b))),
        _ => None,
    }
}

impl HeightComparison {
    /// (simulated − measured) / measured peak speed.
    pub fn peak_error(&self) -> Option<f64> {
        relative(self.peak_simulated, self.peak_measured)
    }
    /// (simulated − measured) / measured half-width.
    pub fn half_width_error(&self) -> Option<f64> {
        relative(self.half_width_simulated, self.half_width_measured)
    }
    /// Halves of the window: relative difference of the peak speeds, −.
    pub fn halves_peak(&self) -> Option<f64> {
        halves_difference(self.peak_halves)
    }
    /// Halves of the window: relative difference of the half-widths, −.
    pub fn halves_half_width(&self) -> Option<f64> {
        halves_difference(self.half_width_halves)
    }
    /// (half − measured) / measured peak speed of the first and the second
    /// half, −.
    pub fn peak_error_halves(&self) -> [Option<f64>; 2] {
        self.peak_halves.map(|p| relative(p, self.peak_measured))
    }
    /// (half − measured) / measured half-width of the two halves, −.
    pub fn half_width_error_halves(&self) -> [Option<f64>; 2] {
        self.half_width_halves
            .map(|w| relative(w, self.half_width_measured))
    }
    /// Whether the two halves of the window agree within 10 %.
    pub fn converged(&self) -> Option<bool> {
        Some(
            self.halves_peak()?.abs() <= HALVES_TOLERANCE
                && self.halves_profile? <= HALVES_TOLERANCE,
        )
    }
}

/// Compares the averages with the measured profiles of [`HEIGHTS`].
pub fn compare(averages: &Averages, measured: &[Profile]) -> Vec<HeightComparison> {
    HEIGHTS
        .iter()
        .zip(measured)
        .map(|(&ratio, m)| {
            let y = ratio * H0;
            let simulated = grid_profile(
                averages,
                &averages.particle_speed,
                &averages.solids_fraction,
                y,
            );
            let halves = averages
                .halves
                .as_ref()
                .map(|[a, b]| [half_profile(averages, a, y), half_profile(averages, b, y)]);
            let (peak_halves, half_width_halves, halves_profile, halves_symmetrised) = match &halves
            {
                Some([pa, pb]) => (
                    [pa, pb].map(|p| peak(p).map(|p| p[1])),
                    [pa, pb].map(|p| half_width(p)),
                    relative_difference(pa, pb),
                    relative_difference(&symmetrised(pa), &symmetrised(pb)),
                ),
                None => ([None; 2], [None; 2], None, None),
            };
            HeightComparison {
                ratio,
                y,
                peak_measured: peak(&m.points).map(|p| p[1]),
                peak_simulated: peak(&simulated).map(|p| p[1]),
                half_width_measured: half_width(&m.points),
                half_width_simulated: half_width(&simulated),
                rms: rms_difference(&simulated, &m.points),
                annulus_measured: annulus_speed(&m.points),
                annulus_simulated: annulus_speed(&simulated),
                peak_halves,
                half_width_halves,
                halves_profile,
                halves_symmetrised,
                measured: m.points.clone(),
                simulated,
            }
        })
        .collect()
}

fn opt(v: Option<f64>, digits: usize) -> String {
    v.map_or("-".to_string(), |v| format!("{v:.digits$}"))
}

fn pct(v: Option<f64>) -> String {
    v.map_or("-".to_string(), |v| format!("{:+.0}%", 100.0 * v))
}

fn verdict(ok: Option<bool>) -> &'static str {
    match ok {
        Some(true) => "yes",
        Some(false) => "**no**",
        None => "-",
    }
}

/// The table (markdown), with the run's facts from its result JSON.
pub fn comparison_markdown(
    rows: &[HeightComparison],
    layer: Layer,
    result: &serde_json::Value,
) -> String {
    let mut s = String::new();
    let member = layer.member();
    let num = |path: &[&str]| {
        let mut v = result;
        for p in path {
            v = v.get(p)?;
        }
        v.as_f64()
    };
    let _ = writeln!(
        s,
        "Simulated: {}. Simulated {} s (averaging window {} to {} s, {} samples), settled bed \
         height {} m; H0 = {H0} m (measured static bed).\n",
        layer.label(),
        opt(num(&["simulated_time"]), 3),
        opt(num(&[member, "first"]), 3),
        opt(num(&[member, "end"]), 3),
        opt(num(&[member, "samples"]), 0),
        opt(num(&["settling", "bed_height"]), 4),
    );
    let _ = writeln!(
        s,
        "| H/H0 | y (m) | peak meas. (m/s) | peak sim. (m/s) | peak error | within 20% | \
         half-width meas. (mm) | half-width sim. (mm) | error | within 25% | RMS diff. (m/s) | \
         annulus meas. (m/s) | annulus sim. (m/s) | annulus < 0.1 | halves: peak | halves: profile | \
         halves within 10% | halves: symmetrised profile |"
    );
    let _ = writeln!(s, "|{}", "---|".repeat(18));
    for r in rows {
        let peak_ok = if is_target_height(r.ratio) {
            r.peak_error().map(|e| e.abs() <= PEAK_TOLERANCE)
        } else {
            None
        };
        let _ = writeln!(
            s,
            "| {:.2} | {:.3} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} |",
            r.ratio,
            r.y,
            opt(r.peak_measured, 3),
            opt(r.peak_simulated, 3),
            pct(r.peak_error()),
            if !is_target_height(r.ratio) {
                "(not a target)"
            } else {
                verdict(peak_ok)
            },
            opt(r.half_width_measured, 1),
            opt(r.half_width_simulated, 1),
            pct(r.half_width_error()),
            verdict(
                r.half_width_error()
                    .map(|e| e.abs() <= HALF_WIDTH_TOLERANCE)
            ),
            opt(r.rms, 3),
            opt(r.annulus_measured, 3),
            opt(r.annulus_simulated, 3),
            verdict(r.annulus_simulated.map(|a| a < ANNULUS_LIMIT)),
            pct(r.halves_peak()),
            pct(r.halves_profile),
            verdict(r.converged()),
            pct(r.halves_symmetrised),
        );
    }
    s
}

/// The targets in each half of the window (markdown; empty without
/// halves): whether a window half as long, early or late, would change the
/// verdicts on the peak and the half-width.
pub fn halves_markdown(
    rows: &[HeightComparison],
    layer: Layer,
    result: &serde_json::Value,
) -> String {
    let mut s = String::new();
    if rows.iter().all(|r| r.peak_halves == [None; 2]) {
        return s;
    }
    let time = |k: usize, end: usize| {
        result
            .get(layer.member())
            .and_then(|a| a.get("halves")?.get(k)?.get("time")?.get(end)?.as_f64())
    };
    let _ = writeln!(
        s,
        "\nThe targets in each half of the window (first half {} to {} s, second half {} to {} s): \
         the errors against the measurement of each half's own peak and half-width, and how far \
         the halves' figures differ.\n",
        opt(time(0, 0), 3),
        opt(time(0, 1), 3),
        opt(time(1, 0), 3),
        opt(time(1, 1), 3),
    );
    let _ = writeln!(
        s,
        "| H/H0 | peak, first half (m/s) | error | peak, second half (m/s) | error | halves: peak | \
         half-width, first half (mm) | error | half-width, second half (mm) | error | \
         halves: half-width |"
    );
    let _ = writeln!(s, "|{}", "---|".repeat(11));
    for r in rows {
        let [pe1, pe2] = r.peak_error_halves();
        let [we1, we2] = r.half_width_error_halves();
        let _ = writeln!(
            s,
            "| {:.2} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} |",
            r.ratio,
            opt(r.peak_halves[0], 3),
            pct(pe1),
            opt(r.peak_halves[1], 3),
            pct(pe2),
            pct(r.halves_peak()),
            opt(r.half_width_halves[0], 1),
            pct(we1),
            opt(r.half_width_halves[1], 1),
            pct(we2),
            pct(r.halves_half_width()),
        );
    }
    s
}

/// The blur diagnosis of one layer's comparison ([`crate::profile_blur`]):
/// is the simulated spout the measured motion, only concentrated?
#[derive(Debug, Clone, PartialEq)]
pub struct BlurDiagnosis {
    /// The σ of the Gaussian blur that best fits the measured profiles at
    /// the target heights (H/H0 ≥ 0.30), mm.
    pub sigma_mm: f64,
    /// One row per height, in the comparison's order.
    pub rows: Vec<BlurRow>,
    /// The lowest and the highest σ of the search grid (mm) at which the
    /// blurred profiles meet both the peak and the half-width targets at
    /// every target height; `None` if no σ does.
    pub sigma_meeting_targets: Option<[f64; 2]>,
}

/// Whether `simulated` blurred by `sigma` meets the peak and half-width
/// targets against the measured figures of `r`.
fn blurred_meets_targets(r: &HeightComparison, sigma: f64) -> bool {
    let blurred = profile_blur::gaussian_blur(&r.simulated, sigma);
    let peak_error = relative(peak(&blurred).map(|p| p[1]), r.peak_measured);
    let half_width_error = relative(half_width(&blurred), r.half_width_measured);
    matches!(
        (peak_error, half_width_error),
        (Some(p), Some(h)) if p.abs() <= PEAK_TOLERANCE && h.abs() <= HALF_WIDTH_TOLERANCE
    )
}

/// One height of a [`BlurDiagnosis`].
#[derive(Debug, Clone, PartialEq)]
pub struct BlurRow {
    /// H/H0, −.
    pub ratio: f64,
    /// ∫ v dx over |x| ≤ [`SPOUT_REGION_MM`], m²/s.
    pub integral_measured: Option<f64>,
    pub integral_simulated: Option<f64>,
    /// The simulated profile blurred by `sigma_mm`.
    pub blurred: Vec<[f64; 2]>,
    /// Its peak speed (m/s) and half-width at half peak (mm).
    pub peak_blurred: Option<f64>,
    pub half_width_blurred: Option<f64>,
    /// (blurred − measured) / measured, −.
    pub peak_error: Option<f64>,
    pub half_width_error: Option<f64>,
}

/// The speed integrals and the one blur that best explains the measured
/// profiles at the target heights; `None` without a target height to fit.
pub fn diagnose(rows: &[HeightComparison]) -> Option<BlurDiagnosis> {
    let targets: Vec<profile_blur::ProfilePair<'_>> = rows
        .iter()
        .filter(|r| is_target_height(r.ratio))
        .map(|r| (r.simulated.as_slice(), r.measured.as_slice()))
        .collect();
    let sigma_mm = profile_blur::fit_blur(&targets)?;
    let meeting: Vec<f64> = profile_blur::sigma_grid()
        .filter(|&sigma| {
            rows.iter()
                .filter(|r| is_target_height(r.ratio))
                .all(|r| blurred_meets_targets(r, sigma))
        })
        .collect();
    let sigma_meeting_targets = match (meeting.first(), meeting.last()) {
        (Some(&lo), Some(&hi)) => Some([lo, hi]),
        _ => None,
    };
    let rows = rows
        .iter()
        .map(|r| {
            let blurred = profile_blur::gaussian_blur(&r.simulated, sigma_mm);
            let peak_blurred = peak(&blurred).map(|p| p[1]);
            let half_width_blurred = half_width(&blurred);
            BlurRow {
                ratio: r.ratio,
                integral_measured: profile_blur::speed_integral(&r.measured, SPOUT_REGION_MM),
                integral_simulated: profile_blur::speed_integral(&r.simulated, SPOUT_REGION_MM),
                peak_error: relative(peak_blurred, r.peak_measured),
                half_width_error: relative(half_width_blurred, r.half_width_measured),
                blurred,
                peak_blurred,
                half_width_blurred,
            }
        })
        .collect();
    Some(BlurDiagnosis {
        sigma_mm,
        rows,
        sigma_meeting_targets,
    })
}

impl BlurRow {
    /// (simulated − measured) / measured speed integral, −.
    pub fn integral_error(&self) -> Option<f64> {
        relative(self.integral_simulated, self.integral_measured)
    }
}

/// The diagnosis as a markdown section (it follows the comparison table).
pub fn diagnosis_markdown(d: &BlurDiagnosis) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "\nDiagnosis (not a target): the speed integral ∫ v dx over |x| ≤ {SPOUT_REGION_MM} mm, \
         which a sideways swing of the spout or a finite measuring window leaves unchanged, and \
         the simulated profile blurred by the one Gaussian (σ = {:.2} mm) that fits the measured \
         profiles at H/H0 ≥ 0.30 best (least squares; docs/validation.md). {}\n",
        d.sigma_mm,
        match d.sigma_meeting_targets {
            Some([lo, hi]) => format!(
                "Blurs of σ = {lo:.2} to {hi:.2} mm put the peak and the half-width within \
                 target at every height ≥ 0.30."
            ),
            None => "No blur of σ ≤ 20 mm puts the peak and the half-width within target at \
                     every height ≥ 0.30."
                .to_string(),
        }
    );
    let _ = writeln!(
        s,
        "| H/H0 | speed integral meas. (m²/s) | sim. (m²/s) | error | blurred peak (m/s) | \
         peak error | within 20% | blurred half-width (mm) | error | within 25% |"
    );
    let _ = writeln!(s, "|{}", "---|".repeat(10));
    for r in &d.rows {
        let target = is_target_height(r.ratio);
        let _ = writeln!(
            s,
            "| {:.2} | {} | {} | {} | {} | {} | {} | {} | {} | {} |",
            r.ratio,
            opt(r.integral_measured, 4),
            opt(r.integral_simulated, 4),
            pct(r.integral_error()),
            opt(r.peak_blurred, 3),
            pct(r.peak_error),
            if target {
                verdict(r.peak_error.map(|e| e.abs() <= PEAK_TOLERANCE))
            } else {
                "(not a target)"
            },
            opt(r.half_width_blurred, 1),
            pct(r.half_width_error),
            verdict(r.half_width_error.map(|e| e.abs() <= HALF_WIDTH_TOLERANCE)),
        );
    }
    s
}

/// One row per height of the diagnosis (empty = undefined).
pub fn diagnosis_csv(d: &BlurDiagnosis) -> String {
    let f = |v: Option<f64>| v.map_or(String::new(), |v| format!("{v:.6}"));
    let mut s = String::from(
        "h_over_h0,integral_measured_m2_per_s,integral_simulated_m2_per_s,integral_error,\
         blur_sigma_mm,peak_blurred_m_per_s,peak_blurred_error,half_width_blurred_mm,\
         half_width_blurred_error,sigma_meeting_targets_low_mm,sigma_meeting_targets_high_mm\n",
    );
    for r in &d.rows {
        let _ = writeln!(
            s,
            "{:.2},{},{},{},{:.2},{},{},{},{},{},{}",
            r.ratio,
            f(r.integral_measured),
            f(r.integral_simulated),
            f(r.integral_error()),
            d.sigma_mm,
            f(r.peak_blurred),
            f(r.peak_error),
            f(r.half_width_blurred),
            f(r.half_width_error),
            f(d.sigma_meeting_targets.map(|r| r[0])),
            f(d.sigma_meeting_targets.map(|r| r[1])),
        );
    }
    s
}

/// `ratio,y_m,x_mm,kind,speed_m_per_s` rows: every measured and simulated point.
pub fn comparison_csv(rows: &[HeightComparison]) -> String {
    let mut s = String::from("h_over_h0,y_m,x_mm,source,speed_m_per_s\n");
    for r in rows {
        for (source, points) in [("measured", &r.measured), ("simulated", &r.simulated)] {
            for p in points.iter() {
                let _ = writeln!(
                    s,
                    "{:.2},{:.4},{:.3},{source},{:.5}",
                    r.ratio, r.y, p[0], p[1]
                );
            }
        }
    }
    s
}

/// One row per height with every figure of the table (empty = undefined).
pub fn summary_csv(rows: &[HeightComparison]) -> String {
    let f = |v: Option<f64>| v.map_or(String::new(), |v| format!("{v:.6}"));
    let mut s = String::from(
        "h_over_h0,y_m,peak_measured_m_per_s,peak_simulated_m_per_s,peak_error,\
         half_width_measured_mm,half_width_simulated_mm,half_width_error,rms_m_per_s,\
         annulus_measured_m_per_s,annulus_simulated_m_per_s,halves_peak,halves_profile,converged,halves_symmetrised,\
         peak_first_half_m_per_s,peak_second_half_m_per_s,half_width_first_half_mm,\
         half_width_second_half_mm,halves_half_width\n",
    );
    for r in rows {
        let _ = writeln!(
            s,
            "{:.2},{:.4},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{}",
            r.ratio,
            r.y,
            f(r.peak_measured),
            f(r.peak_simulated),
            f(r.peak_error()),
            f(r.half_width_measured),
            f(r.half_width_simulated),
            f(r.half_width_error()),
            f(r.rms),
            f(r.annulus_measured),
            f(r.annulus_simulated),
            f(r.halves_peak()),
            f(r.halves_profile),
            r.converged().map_or(String::new(), |c| c.to_string()),
            f(r.halves_symmetrised),
            f(r.peak_halves[0]),
            f(r.peak_halves[1]),
            f(r.half_width_halves[0]),
            f(r.half_width_halves[1]),
            f(r.halves_half_width()),
        );
    }
    s
}

/// Overlay chart of one height: measured points, the simulated depth
/// average (blue line) and, if given, the simulated wall layer (green).
/// `blurred`: the depth average blurred by the diagnosis' σ (mm), drawn
/// in orange.
pub fn height_svg(
    r: &HeightComparison,
    wall_layer: Option<&HeightComparison>,
    blurred: Option<(&[[f64; 2]], f64)>,
) -> String {
    let mut series = vec![
        ChartSeries {
            points: &r.measured,
            colour: "#d62728",
            markers: true,
        },
        ChartSeries {
            points: &r.simulated,
            colour: "#1f77b4",
            markers: false,
        },
    ];
    if let Some((points, _)) = blurred {
        series.push(ChartSeries {
            points,
            colour: "#ff7f0e",
            markers: false,
        });
    }
    let blur_note = blurred.map_or(String::new(), |(_, sigma)| {
        format!("; orange: depth average blurred by σ = {sigma:.2} mm")
    });
    let title = match wall_layer {
        Some(w) => {
            series.push(ChartSeries {
                points: &w.simulated,
                colour: "#2ca02c",
                markers: false,
            });
            format!(
                "H/H0 = {:.2}: particle speed (red points: Yue et al. 2020 PIV; Spout: blue depth average, green wall layer{blur_note})",
                r.ratio
            )
        }
        None => format!(
            "H/H0 = {:.2}: particle speed across the bed (points: Yue et al. 2020 PIV; line: Spout{blur_note})",
            r.ratio
        ),
    };
    chart_svg(
        &title,
        "x from the centre line (mm)",
        "time-averaged particle speed (m/s)",
        &series,
    )
}

/// `swing`: a section that ends the depth average's comparison.md.
fn write_comparison(
    out: &Path,
    rows: &[HeightComparison],
    wall_layer: Option<&[HeightComparison]>,
    result: &serde_json::Value,
    swing: Option<&str>,
) -> Result<()> {
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let layers = std::iter::once((Layer::Depth, rows)).chain(wall_layer.map(|w| (Layer::Wall, w)));
    let mut depth_diagnosis = None;
    for (layer, rows) in layers {
        let suffix = layer.suffix();
        let diagnosis = diagnose(rows);
        std::fs::write(
            out.join(format!("comparison{suffix}.csv")),
            comparison_csv(rows),
        )?;
        let mut table = comparison_markdown(rows, layer, result);
        table.push_str(&halves_markdown(rows, layer, result));
        if let Some(d) = &diagnosis {
            table.push_str(&diagnosis_markdown(d));
            std::fs::write(out.join(format!("diagnosis{suffix}.csv")), diagnosis_csv(d))?;
        }
        if let (Layer::Depth, Some(swing)) = (layer, swing) {
            table.push_str(swing);
        }
        std::fs::write(out.join(format!("comparison{suffix}.md")), table)?;
        std::fs::write(out.join(format!("summary{suffix}.csv")), summary_csv(rows))?;
        if layer == Layer::Depth {
            depth_diagnosis = diagnosis;
        }
    }
    for (k, r) in rows.iter().enumerate() {
        let name = format!("profile_h{:03}.svg", (r.ratio * 100.0).round() as u32);
        let blurred = depth_diagnosis
            .as_ref()
            .and_then(|d| d.rows.get(k).map(|b| (b.blurred.as_slice(), d.sigma_mm)));
        std::fs::write(
            out.join(name),
            height_svg(r, wall_layer.and_then(|w| w.get(k)), blurred),
        )?;
    }
    Ok(())
}

// ------------------------------------------------------------ variants

/// One run of a sensitivity study, compared at every height.
#[derive(Debug, Clone)]
pub struct Variant {
    pub name: String,
    /// The depth-averaged comparison, one row per height of [`HEIGHTS`].
    pub rows: Vec<HeightComparison>,
    /// First and last sample of the averaging window, s.
    pub window: [Option<f64>; 2],
    /// Wall time of the run (settling included), s.
    pub wall_s: Option<f64>,
}

/// Splits `NAME=PATH`.
fn variant_arg(arg: &str) -> Result<(String, PathBuf)> {
    match arg.split_once('=') {
        Some((name, path))
            if !name.is_empty() && !path.is_empty() && !name.contains([',', '\n', '|']) =>
        {
            Ok((name.to_string(), PathBuf::from(path)))
        }
        _ => bail!(
            "--variant takes NAME=RESULT (a result.json; NAME without commas or bars), got {arg:?}"
        ),
    }
}

fn compare_variants(args: &Yue2020Args) -> Result<()> {
    let named: Vec<(String, PathBuf)> = args
        .variants
        .iter()
        .map(|a| variant_arg(a))
        .collect::<Result<_>>()?;
    let measured = read_reference(&args.reference)?;
    let mut variants = Vec::new();
    for (name, path) in named {
        let (value, averages) = read_result(&path)?;
        variants.push(Variant {
            name,
            window: [averages.first, averages.end],
            wall_s: value["timing"]["wall_s"].as_f64(),
            rows: compare(&averages, &measured),
        });
    }
    let out = &args.out;
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    std::fs::write(out.join("variants.csv"), variants_csv(&variants))?;
    let table = variants_markdown(&variants);
    std::fs::write(out.join("variants.md"), &table)?;
    std::fs::write(
        out.join("variants_peak.svg"),
        variants_svg(&variants, Quantity::Peak),
    )?;
    std::fs::write(
        out.join("variants_half_width.svg"),
        variants_svg(&variants, Quantity::HalfWidth),
    )?;
    eprintln!("{table}");
    eprintln!("wrote {}", out.display());
    Ok(())
}

/// One row per variant and height: the variant's name, then the columns
/// of [`summary_csv`].
pub fn variants_csv(variants: &[Variant]) -> String {
    let mut s = String::new();
    for (k, v) in variants.iter().enumerate() {
        let table = summary_csv(&v.rows);
        let mut lines = table.lines();
        // Every table's header is taken off; the first one is written.
        if let (0, Some(header)) = (k, lines.next()) {
            let _ = writeln!(s, "variant,{header}");
        }
        for line in lines {
            let _ = writeln!(s, "{},{line}", v.name);
        }
    }
    s
}

/// Peak and half-width errors per variant (rows) and height (columns),
/// with each variant's change of the peak against the first (the base).
pub fn variants_markdown(variants: &[Variant]) -> String {
    let mut s = String::new();
    let heights: Vec<String> = HEIGHTS.iter().map(|h| format!("{h:.2}")).collect();
    let _ = writeln!(
        s,
        "Peak spout speed error against the measurement, per H/H0 (depth average):\n"
    );
    let _ = writeln!(
        s,
        "| variant | window (s) | wall (s) | {} |",
        heights.join(" | ")
    );
    let _ = writeln!(s, "|---|---|---|{}", "---|".repeat(HEIGHTS.len()));
    for v in variants {
        let cells: Vec<String> = v.rows.iter().map(|r| pct(r.peak_error())).collect();
        let _ = writeln!(
            s,
            "| {} | {}–{} | {} | {} |",
            v.name,
            opt(v.window[0], 2),
            opt(v.window[1], 2),
            opt(v.wall_s, 0),
            cells.join(" | ")
        );
    }
    let _ = writeln!(s, "\nSpout half-width error, per H/H0:\n");
    let _ = writeln!(s, "| variant | {} |", heights.join(" | "));
    let _ = writeln!(s, "|---|{}", "---|".repeat(HEIGHTS.len()));
    for v in variants {
        let cells: Vec<String> = v.rows.iter().map(|r| pct(r.half_width_error())).collect();
        let _ = writeln!(s, "| {} | {} |", v.name, cells.join(" | "));
    }
    let _ = writeln!(
        s,
        "\nDiagnosis (not a target): speed integral ∫ v dx over |x| ≤ {SPOUT_REGION_MM} mm \
         against the measurement, per H/H0, and the σ of the Gaussian blur that fits the \
         measured profiles at H/H0 ≥ 0.30 best, with the blurred profiles' peak and \
         half-width errors at those heights:\n"
    );
    let targets: Vec<String> = HEIGHTS
        .iter()
        .filter(|h| is_target_height(**h))
        .map(|h| format!("{h:.2}"))
        .collect();
    let _ = writeln!(
        s,
        "| variant | {} | σ (mm) | blurred peak {} | blurred half-width {} | σ meeting both targets (mm) |",
        heights.join(" | "),
        targets.join(" / "),
        targets.join(" / ")
    );
    let _ = writeln!(s, "|---|{}---|---|---|---|", "---|".repeat(HEIGHTS.len()));
    for v in variants {
        let Some(d) = diagnose(&v.rows) else {
            continue;
        };
        let integral: Vec<String> = d.rows.iter().map(|r| pct(r.integral_error())).collect();
        let at_targets = |f: fn(&BlurRow) -> Option<f64>| -> String {
            d.rows
                .iter()
                .filter(|r| is_target_height(r.ratio))
                .map(|r| pct(f(r)))
                .collect::<Vec<_>>()
                .join(" / ")
        };
        let _ = writeln!(
            s,
            "| {} | {} | {:.2} | {} | {} | {} |",
            v.name,
            integral.join(" | "),
            d.sigma_mm,
            at_targets(|r| r.peak_error),
            at_targets(|r| r.half_width_error),
            d.sigma_meeting_targets
                .map_or("none".to_string(), |[lo, hi]| format!("{lo:.2}–{hi:.2}"))
        );
    }
    if let Some(base) = variants.first() {
        let _ = writeln!(
            s,
            "\nPeak spout speed against the first variant ({}), per H/H0:\n",
            base.name
        );
        let _ = writeln!(s, "| variant | {} |", heights.join(" | "));
        let _ = writeln!(s, "|---|{}", "---|".repeat(HEIGHTS.len()));
        for v in &variants[1..] {
            let cells: Vec<String> = v
                .rows
                .iter()
                .zip(&base.rows)
                .map(|(r, b)| pct(relative(r.peak_simulated, b.peak_simulated)))
                .collect();
            let _ = writeln!(s, "| {} | {} |", v.name, cells.join(" | "));
        }
    }
    s
}

/// What a variants chart shows against height.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Quantity {
    /// Peak spout speed, m/s.
    Peak,
    /// Spout half-width at half peak, mm.
    HalfWidth,
}

/// Colours of the variants' lines, in order (the measurement is black).
const VARIANT_COLOURS: [&str; 6] = [
    "#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b",
];

/// The measured points (black) and one line per variant against H/H0.
pub fn variants_svg(variants: &[Variant], quantity: Quantity) -> String {
    // (measured, simulated) at one height.
    let pick = |r: &HeightComparison| match quantity {
        Quantity::Peak => (r.peak_measured, r.peak_simulated),
        Quantity::HalfWidth => (r.half_width_measured, r.half_width_simulated),
    };
    let reference: Vec<[f64; 2]> = variants
        .first()
        .map(|v| {
            v.rows
                .iter()
                .filter_map(|r| pick(r).0.map(|y| [r.ratio, y]))
                .collect()
        })
        .unwrap_or_default();
    let lines: Vec<Vec<[f64; 2]>> = variants
        .iter()
        .map(|v| {
            v.rows
                .iter()
                .filter_map(|r| pick(r).1.map(|y| [r.ratio, y]))
                .collect()
        })
        .collect();
    let mut series = vec![ChartSeries {
        points: &reference,
        colour: "#000000",
        markers: true,
    }];
    series.extend(
        lines
            .iter()
            .zip(VARIANT_COLOURS.iter().cycle())
            .map(|(points, colour)| ChartSeries {
                points,
                colour,
                markers: false,
            }),
    );
    let legend: Vec<String> = variants
        .iter()
        .zip(
            ["blue", "orange", "green", "red", "purple", "brown"]
                .iter()
                .cycle(),
        )
        .map(|(v, c)| format!("{c} {}", v.name))
        .collect();
    let (what, unit) = match quantity {
        Quantity::Peak => ("peak spout speed", "m/s"),
        Quantity::HalfWidth => ("spout half-width at half peak", "mm"),
    };
    chart_svg(
        &format!(
            "{what}: black points Yue et al. 2020; {}",
            legend.join(", ")
        ),
        "H/H0 (-)",
        &format!("{what} ({unit})"),
        &series,
    )
}

/// Checks `--settle-speed`: a positive speed below the solver's
/// [`MAX_SETTLE_SPEED`] (above it, a bed still falling at the damped fall
/// speed could pass for a settled one).
fn settle_speed(v: f64) -> Result<f64> {
    if !(v.is_finite() && v > 0.0) {
        bail!("--settle-speed must be a positive speed in m/s, got {v}");
    }
    if v > MAX_SETTLE_SPEED {
        bail!(
            "--settle-speed {v} m/s is above {MAX_SETTLE_SPEED:.3} m/s, half the speed at which \
             the damped settling bed falls: a bed still falling could pass for one at rest"
        );
    }
    Ok(v)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_profile_leaves_out_cells_that_hardly_hold_a_bead() {
        // Four cells across 20 mm, two rows of 5 mm; y = 5 mm is halfway
        // between the rows' centres. The fast cell at x = -2.5 mm holds
        // almost no beads in the lower row and none in the upper one (the
        // jet core of the Yue bed at H/H0 = 0.15).
        let speed = [
            Some(0.2),
            Some(0.9),
            Some(0.4),
            Some(0.1),
            Some(0.2),
            None,
            Some(0.6),
            Some(0.1),
        ];
        let solids = [0.3, 5e-5, 0.02, 0.4, 0.3, 0.0, 0.04, 0.4];
        let profile = profile_from_cells(4, 2, 0.02, 0.01, &speed, &solids, 0.005);
        let near = |a: f64, b: f64| (a - b).abs() < 1e-9;
        assert_eq!(profile.len(), 3, "{profile:?}");
        for (p, x) in profile.iter().zip([-7.5, 2.5, 7.5]) {
            assert!(near(p[0], x), "{profile:?}");
        }
        assert!(near(profile[1][1], 0.5), "{profile:?}");
        // the peak is the populated cell's, not the near-empty one's 0.9
        assert_eq!(peak(&profile), Some(profile[1]));
        // at the bar the cell counts
        let solids = [0.3, MIN_SOLIDS_FRACTION, 0.02, 0.4, 0.3, 0.0, 0.04, 0.4];
        let profile = profile_from_cells(4, 2, 0.02, 0.01, &speed, &solids, 0.005);
        let [x, v] = peak(&profile).expect("a peak");
        assert!(near(x, -2.5) && near(v, 0.9), "{profile:?}");
    }

    #[test]
    fn running_peaks_measure_how_far_the_mean_still_moves() {
        // Depth layer, height 0.30: windows of 25/50/75/100 samples whose
        // peaks are 1.3, 1.15, 0.95 and 1.0 m/s; every other height steady.
        let peaks = [1.3, 1.15, 0.95, 1.0];
        let mut rows = Vec::new();
        for (k, p) in peaks.iter().enumerate() {
            for &ratio in &HEIGHTS {
                let value = if ratio == 0.30 { *p } else { 0.8 };
                rows.push(RunningProfile {
                    layer: Layer::Depth,
                    start: 0.6,
                    end: 0.6 + 0.5 * (k + 1) as f64,
                    samples: 25 * (k as u64 + 1),
                    ratio,
                    points: gaussian(value, 8.0),
                });
            }
        }
        // The CSV reads back to the same rows, a profile without points too.
        rows.push(RunningProfile {
            layer: Layer::Wall,
            start: 0.6,
            end: 2.6,
            samples: 100,
            ratio: 0.80,
            points: Vec::new(),
        });
        let back = parse_running_profiles(&running_profiles_csv(&rows)).expect("parses");
        assert_eq!(back, rows);
        assert!(parse_running_profiles("header\nbogus,1,2,3,4,5,6").is_err());
        let running = running_peaks(&back);
        let at = |ratio: f64| -> Vec<f64> {
            running
                .iter()
                .filter(|p| p.layer == Layer::Depth && p.ratio == ratio)
                .map(|p| p.relative.expect("a peak"))
                .collect()
        };
        let r = at(0.30);
        for (got, want) in r.iter().zip([0.3, 0.15, -0.05, 0.0]) {
            assert!((got - want).abs() < 1e-9, "{r:?}");
        }
        assert!(at(0.80).iter().all(|v| v.abs() < 1e-12));
        // Over the windows with at least half the samples (50, 75, 100):
        // the largest change is the 50-sample window's +15%.
        let drift = running_drift(&running, Layer::Depth);
        assert_eq!(drift.len(), HEIGHTS.len());
        assert!(
            (drift[1].1.expect("measured") - 0.15).abs() < 1e-9,
            "{drift:?}"
        );
        assert_eq!(drift[0].1, Some(0.0));
        assert!(
            running_drift(&running, Layer::Wall)
                .iter()
                .all(|d| d.1.is_none())
        );
        let svg = running_peak_svg(&running, Layer::Depth);
        assert!(svg.starts_with("<svg") && svg.contains("+10%"));
    }

    #[test]
    fn the_settle_speed_must_tell_a_settled_bed_from_a_falling_one() {
        // The study's own setting passes; the damped fall speed g·τ and
        // non-speeds are refused, naming the limit.
        assert_eq!(settle_speed(0.05).expect("below the limit"), 0.05);
        assert!((MAX_SETTLE_SPEED - 0.0981).abs() < 1e-9);
        let e = settle_speed(0.196).expect_err("the fall speed").to_string();
        assert!(e.contains("0.098 m/s"), "{e}");
        for bad in [0.0, -0.01, f64::NAN, f64::INFINITY] {
            assert!(settle_speed(bad).is_err(), "{bad}");
        }
    }

    fn gaussian(peak: f64, sigma: f64) -> Vec<[f64; 2]> {
        (-40..=40)
            .map(|k| {
                let x = k as f64 * 3.5;
                [x, peak * (-0.5 * (x / sigma).powi(2)).exp()]
            })
            .collect()
    }

    #[test]
    fn half_width_of_a_gaussian_is_its_hwhm() {
        let sigma = 10.0;
        let hw = half_width(&gaussian(0.8, sigma)).expect("falls below half");
        let exact = sigma * (2.0 * 2f64.ln()).sqrt();
        assert!((hw - exact).abs() < 0.05 * exact, "{hw} vs {exact}");
        assert_eq!(peak(&gaussian(0.8, sigma)), Some([0.0, 0.8]));
    }

    /// A spout leaning 5 mm to one side in one half and 5 mm to the other
    /// in the next: the raw profiles differ a lot, the symmetrised ones not
    /// at all; a spout that slows down differs in both.
    #[test]
    fn symmetrised_profiles_ignore_the_side_the_spout_leans_to() {
        let at = |shift: f64, peak: f64| -> Vec<[f64; 2]> {
            (-40..=40)
                .map(|k| {
                    let x = k as f64 * 2.5;
                    [x, peak * (-0.5 * ((x - shift) / 8.0).powi(2)).exp()]
                })
                .collect()
        };
        let (left, right) = (at(-5.0, 1.0), at(5.0, 1.0));
        let raw = relative_difference(&left, &right).expect("overlap");
        assert!(raw > 0.5, "{raw}");
        let sym = relative_difference(&symmetrised(&left), &symmetrised(&right)).expect("overlap");
        assert!(sym < 1e-12, "{sym}");
        assert_eq!(symmetrised(&left).len(), left.len());
        let slower =
            relative_difference(&symmetrised(&left), &symmetrised(&at(5.0, 0.8))).expect("overlap");
        assert!((slower - 0.2 / 0.9).abs() < 1e-9, "{slower}");
    }

    /// A comparison row of `simulated` against `measured` (the figures
    /// the diagnosis reads).
    fn row(ratio: f64, simulated: Vec<[f64; 2]>, measured: Vec<[f64; 2]>) -> HeightComparison {
        HeightComparison {
            ratio,
            y: ratio * H0,
            peak_measured: peak(&measured).map(|p| p[1]),
            peak_simulated: peak(&simulated).map(|p| p[1]),
            half_width_measured: half_width(&measured),
            half_width_simulated: half_width(&simulated),
            rms: None,
            annulus_measured: None,
            annulus_simulated: None,
            peak_halves: [None; 2],
            half_width_halves: [None; 2],
            halves_profile: None,
            halves_symmetrised: None,
            measured,
            simulated,
        }
    }

    /// A simulated spout 1.3–1.6× too fast and too narrow whose measurement is
    /// the same profile blurred by 6 mm: the diagnosis finds σ = 6 mm, the
    /// blurred peaks and half-widths within 3%, the speed integrals within
    /// 3%; a spout with half the motion keeps a −50% integral whatever the blur.
    #[test]
    fn the_diagnosis_tells_a_concentrated_spout_from_a_slow_one() {
        let on_cells = |peak: f64, s: f64| -> Vec<[f64; 2]> {
            (0..56)
                .map(|i| {
                    let x = -137.5 + 5.0 * i as f64;
                    [x, peak * (-0.5 * (x / s).powi(2)).exp()]
                })
                .collect()
        };
        let measure = |sim: &[[f64; 2]]| -> Vec<[f64; 2]> {
            let b = profile_blur::gaussian_blur(sim, 6.0);
            (0..=40)
                .map(|i| {
                    let x = -136.0 + 6.8 * i as f64;
                    let k = b.partition_point(|p| p[0] < x).min(b.len() - 1);
                    [x, b[k][1]]
                })
                .collect()
        };
        let sims: Vec<Vec<[f64; 2]>> = [(0.93, 5.5), (1.15, 5.0), (1.09, 6.0), (1.0, 7.0)]
            .iter()
            .map(|&(p, s)| on_cells(p, s))
            .collect();
        let rows: Vec<HeightComparison> = HEIGHTS[1..5]
            .iter()
            .zip(&sims)
            .map(|(&h, sim)| row(h, sim.clone(), measure(sim)))
            .collect();
        assert!(rows.iter().all(|r| r.peak_error().expect("peaks") > 0.25));
        let d = diagnose(&rows).expect("target heights");
        assert!((d.sigma_mm - 6.0).abs() <= 0.5, "σ = {}", d.sigma_mm);
        let [lo, hi] = d.sigma_meeting_targets.expect("σ = 6 mm meets them");
        assert!(lo < 6.0 && 6.0 < hi && lo > 0.0, "{lo}–{hi}");
        for r in &d.rows {
            for e in [r.peak_error, r.half_width_error, r.integral_error()] {
                assert!(e.expect("defined").abs() < 0.03, "{r:?}");
            }
        }
        let table = diagnosis_markdown(&d);
        assert!(
            table.contains("| 0.30 |") && table.contains("σ = "),
            "{table}"
        );
        let half: Vec<HeightComparison> = rows
            .iter()
            .map(|r| {
                let slow = r.simulated.iter().map(|p| [p[0], 0.5 * p[1]]).collect();
                row(r.ratio, slow, r.measured.clone())
            })
            .collect();
        let d = diagnose(&half).expect("target heights");
        assert_eq!(d.sigma_meeting_targets, None);
        for r in &d.rows {
            let e = r.integral_error().expect("defined");
            assert!((e + 0.5).abs() < 0.03, "{e}");
        }
        assert!(diagnose(&rows[..0]).is_none());
    }

    #[test]
    fn rms_of_a_shifted_profile_is_the_shift() {
        let a = gaussian(0.5, 8.0);
        let b: Vec<[f64; 2]> = a.iter().map(|p| [p[0], p[1] + 0.1]).collect();
        let rms = rms_difference(&b, &a).expect("overlap");
        assert!((rms - 0.1).abs() < 1e-12);
    }

    /// `--stop-when-converged`: the run may end only once the halves have
    /// agreed at every check while the window grew by a tenth; a check
    /// without agreement starts the count again.
    #[test]
    fn the_run_ends_only_after_the_halves_keep_agreeing() {
        let mut held = None;
        assert!(!converged_for_long_enough(&mut held, 1000, false));
        assert_eq!(held, None);
        // They agree from 1000 samples on: not yet at 1050 or 1099.
        assert!(!converged_for_long_enough(&mut held, 1000, true));
        assert!(!converged_for_long_enough(&mut held, 1050, true));
        assert!(!converged_for_long_enough(&mut held, 1099, true));
        assert_eq!(held, Some(1000));
        // A break at 1099: counted again from 1200, so 1300 is too early.
        assert!(!converged_for_long_enough(&mut held, 1099, false));
        assert!(!converged_for_long_enough(&mut held, 1200, true));
        assert!(!converged_for_long_enough(&mut held, 1300, true));
        assert!(converged_for_long_enough(&mut held, 1320, true));
        assert_eq!(held, Some(1200));
    }

    /// A height counts as converged only with both halves' figures within
    /// 10 %; a height without them (no peak in a half) does not.
    #[test]
    fn heights_converge_on_both_peak_and_profile() {
        let with = |peak: Option<f64>, profile: Option<f64>| HeightComparison {
            // Halves 1 ± d/2 differ by d relative to their mean.
            peak_halves: [peak.map(|d| 1.0 + 0.5 * d), peak.map(|d| 1.0 - 0.5 * d)],
            halves_profile: profile,
            ..row(0.3, gaussian(1.0, 8.0), gaussian(1.0, 8.0))
        };
        let rows = [
            with(Some(0.05), Some(0.08)),
            with(Some(-0.09), Some(0.02)),
            with(Some(0.11), Some(0.02)),
            with(Some(0.02), Some(0.12)),
            with(None, Some(0.02)),
            with(Some(0.02), None),
        ];
        assert_eq!(heights_converged(&rows), 2);
        assert_eq!(heights_converged(&rows[..2]), 2);
    }
}
