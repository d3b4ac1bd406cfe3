//! `spout bench report`: every benchmark of docs/performance.md in one
//! command, and the table of figures against the targets.
//!
//! Runs this same binary's `bench dem` (1 and 2 threads, on the cached
//! settled bed, seven processes each, alternating: the median process is
//! each rate, and the median of the seven back-to-back pairs' ratios the
//! speed-up), `bench coupled` (1 and 2 threads) and `bench scaling` (1
//! thread), and `bench coupled` on the paper-scale case
//! (examples/paper-scale.json, 2 threads) with `--json`, one after the
//! other, keeps their JSON lines in `OUT/report.jsonl` and writes
//! `OUT/report.md`: machine load before and after, the commit, and one row
//! per target (DEM ≥ 10 M particle-steps/s on one thread and ≥ 1.8× that on
//! two, coupled ≥ 60% of DEM-only, cost per particle-step within 25% over
//! the sizes, the paper-scale case under 30 minutes), each marked met or
//! not. The paper-scale verdict is extrapolated from a 0.05 s window of
//! the case unless `--paper-scale-run` runs the case whole (about half an
//! hour on 2 cores): then its wall time is the verdict. The prose of
//! docs/performance.md (what the figures mean, what was tried) stays
//! written by hand.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::process::Command;

use anyhow::{Context, Result, bail};
use clap::Args;
use serde_json::Value;

/// DEM throughput target on one thread, particle-steps/s.
const DEM_TARGET: f64 = 10e6;
/// Two-thread speed-up target.
const SPEEDUP_TARGET: f64 = 1.8;
/// Coupled / DEM-only throughput target.
const COUPLED_RATIO_TARGET: f64 = 0.6;
/// Processes per DEM figure (alternating 1 and 2 threads: as many
/// back-to-back pairs).
const DEM_PROCESSES: usize = 7;
/// Paper-scale case: particles and simulated seconds, and the wall-time
/// target, s.
const PAPER_PARTICLES: f64 = 20_000.0;
const PAPER_DURATION: f64 = 10.0;
const PAPER_TARGET_S: f64 = 1800.0;
/// The paper-scale case (20,000 particles, 10 s), timed on two threads.
const PAPER_CASE: &str = "examples/paper-scale.json";

/// Arguments of `spout bench report`.
#[derive(Args)]
pub struct ReportArgs {
    /// Output folder (report.md, report.jsonl).
    #[arg(long, default_value = "docs/performance")]
    pub out: PathBuf,
    /// Tiny sizes and few steps: the whole command in seconds (what the
    /// tests run); the figures mean nothing.
    #[arg(long)]
    pub quick: bool,
    /// Coupled case (default examples/spouted-bed.json, or
    /// examples/fidelity-quick.json with --quick).
    #[arg(long)]
    pub case: Option<PathBuf>,
    /// Also run the paper-scale case whole (`spout run
    /// examples/paper-scale.json --threads 2`, its progress lines on
    /// stderr, its result files kept in OUT/paper-scale-run; the coupled
    /// case with --quick) and judge the target from its wall time rather
    /// than from the window.
    #[arg(long)]
    pub paper_scale_run: bool,
}

/// One benchmark: a label and its `spout bench …` arguments.
struct Bench {
    label: &'static str,
    args: Vec<String>,
}

/// The coupled case of the report (examples/spouted-bed.json, or
/// examples/fidelity-quick.json with --quick, or --case).
fn coupled_case(args: &ReportArgs) -> String {
    args.case
        .clone()
        .unwrap_or_else(|| {
            PathBuf::from(if args.quick {
                "examples/fidelity-quick.json"
            } else {
                "examples/spouted-bed.json"
            })
        })
        .display()
        .to_string()
}

/// The paper-scale case (the coupled case with --quick).
fn paper_case(args: &ReportArgs) -> String {
    match args.quick {
        true => coupled_case(args),
        false => PAPER_CASE.to_string(),
    }
}

fn benches(args: &ReportArgs) -> Vec<Bench> {
    let s = |v: &[&str]| v.iter().map(|x| x.to_string()).collect::<Vec<_>>();
    let case = coupled_case(args);
    let (dem, coupled, scaling): (Vec<&str>, Vec<&str>, Vec<&str>) = if args.quick {
        (
            vec!["--particles", "1000", "--steps", "20"],
            vec!["--spin-up", "0.005", "--duration", "0.005"],
            vec!["--particles", "5000", "--rounds", "2", "--window", "50000"],
        )
    } else {
        (vec![], vec![], vec![])
    };
    let mut out = Vec::new();
    for threads in ["1", "2"] {
        let mut a = s(&["dem", "--json", "--threads", threads, "--settled-cache"]);
        a.extend(s(&dem));
        out.push(Bench {
            label: if threads == "1" { "dem1" } else { "dem2" },
            args: a,
        });
    }
    for threads in ["1", "2"] {
        let mut a = s(&["coupled", "--json", "--threads", threads, "--case", &case]);
        a.extend(s(&coupled));
        out.push(Bench {
            label: if threads == "1" {
                "coupled1"
            } else {
                "coupled2"
            },
            args: a,
        });
    }
    // The paper-scale case itself (20,000 particles) on two threads.
    let paper = paper_case(args);
    let mut a = s(&["coupled", "--json", "--threads", "2", "--case", &paper]);
    a.extend(s(&coupled));
    out.push(Bench {
        label: "paper2",
        args: a,
    });
    let mut a = s(&["scaling", "--json", "--threads", "1"]);
    a.extend(s(&scaling));
    out.push(Bench {
        label: "scaling1",
        args: a,
    });
    out
}

/// Runs `spout bench ARGS` and returns its last JSON line.
fn run_bench(bench: &Bench) -> Result<Value> {
    let exe = std::env::current_exe().context("locating the spout binary")?;
    eprintln!("bench report: spout bench {}", bench.args.join(" "));
    let out = Command::new(exe)
        .arg("bench")
        .args(&bench.args)
        .output()
        .with_context(|| format!("running spout bench {}", bench.args.join(" ")))?;
    if !out.status.success() {
        bail!(
            "spout bench {} failed: {}",
            bench.args.join(" "),
            String::from_utf8_lossy(&out.stderr)
        );
    }
    let stdout = String::from_utf8_lossy(&out.stdout);
    let line = stdout
        .lines()
        .rev()
        .find(|l| l.trim_start().starts_with('{'))
        .with_context(|| format!("spout bench {} printed no JSON", bench.args.join(" ")))?;
    serde_json::from_str(line).with_context(|| format!("parsing {line}"))
}

/// Runs the paper-scale case whole with this binary's `spout run` on two
/// threads (its result files kept in `out`) and returns the wall time of
/// the whole process (settling included), s, with the answer from its
/// result.json (Me, λ and the mean bed pressure drop).
fn run_paper_case(case: &str, out: &Path) -> Result<Value> {
    let exe = std::env::current_exe().context("locating the spout binary")?;
    eprintln!(
        "bench report: spout run {case} --threads 2 --out {} (the whole case)",
        out.display()
    );
    let started = std::time::Instant::now();
    let status = Command::new(exe)
        .args(["run", case, "--threads", "2", "--out"])
        .arg(out)
        .stdout(std::process::Stdio::null())
        .status()
        .with_context(|| format!("running spout run {case}"))?;
    let wall_s = started.elapsed().as_secs_f64();
    if !status.success() {
        bail!("spout run {case} failed ({status})");
    }
    let path = out.join("result.json");
    let text =
        std::fs::read_to_string(&path).with_context(|| format!("reading {}", path.display()))?;
    let result: spout_solver::RunResult = serde_json::from_str(&text)
        .with_context(|| format!("{} is not a run result", path.display()))?;
    let fit = result.mixing.as_ref().map(|m| &m.fit);
    let me = fit.and_then(|f| f.equilibrium());
    let decay = fit.and_then(|f| f.decay_rate());
    Ok(serde_json::json!({
        "case": case,
        "threads": 2,
        "particles": result.particles,
        "simulated_s": result.simulated_time,
        "wall_s": wall_s,
        "particle_steps_per_s": result.timing.particle_steps_per_s,
        "equilibrium_mixing_index": me,
        "decay_rate": decay,
        "pressure_drop_pa": result.pressure_drop.as_ref().map(|p| p.mean),
        "result_dir": out.display().to_string(),
    }))
}

/// The run of median rate (`particle_steps_per_s`; the lower middle one
/// of an even count), with every run's rate, in run order, added as
/// `process_particle_steps_per_s`.
fn median_process(runs: &[Value]) -> Value {
    let rates: Vec<f64> = runs
        .iter()
        .map(|r| num(r, "particle_steps_per_s"))
        .collect();
    let mut order: Vec<usize> = (0..runs.len()).collect();
    order.sort_by(|&a, &b| rates[a].total_cmp(&rates[b]));
    let Some(&middle) = order.get(runs.len().saturating_sub(1) / 2) else {
        return Value::Null;
    };
    let mut out = runs[middle].clone();
    if let Value::Object(map) = &mut out {
        map.insert("process_particle_steps_per_s".into(), rates.into());
    }
    out
}

/// A number at `key` of a bench's JSON, or NaN.
fn num(v: &Value, key: &str) -> f64 {
    v.get(key).and_then(Value::as_f64).unwrap_or(f64::NAN)
}

/// First line of a command's output, or "unknown".
fn first_line(cmd: &str, args: &[&str]) -> String {
    Command::new(cmd)
        .args(args)
        .output()
        .ok()
        .filter(|o| o.status.success())
        .and_then(|o| {
            String::from_utf8_lossy(&o.stdout)
                .lines()
                .next()
                .map(|l| l.trim().to_string())
        })
        .unwrap_or_else(|| "unknown".into())
}

fn load_average() -> String {
    std::fs::read_to_string("/proc/loadavg")
        .ok()
        .and_then(|t| t.split_whitespace().next().map(String::from))
        .unwrap_or_else(|| "unknown".into())
}

/// The numbers of the array at `key` of a bench's JSON divided by `unit`,
/// to two decimals (none if it is missing).
fn listed(v: &Value, key: &str, unit: f64) -> Vec<String> {
    v.get(key)
        .and_then(Value::as_array)
        .map(|r| {
            r.iter()
                .filter_map(Value::as_f64)
                .map(|x| format!("{:.2}", x / unit))
                .collect()
        })
        .unwrap_or_default()
}

/// ": a / b / c M" — every process's rate of a DEM figure, if there were several.
fn processes(dem: &Value) -> String {
    let rates = listed(dem, "process_particle_steps_per_s", 1e6);
    if rates.len() > 1 {
        format!(" of {}: {} M", rates.len(), rates.join(" / "))
    } else {
        String::new()
    }
}

/// "; speed-up the median of n back-to-back pairs: a / b / c×" — the
/// pairs' ratios of the two-thread figure, if there were several.
fn pairs(dem2: &Value) -> String {
    let ratios = listed(dem2, "pair_speedups", 1.0);
    if ratios.len() > 1 {
        format!(
            "; speed-up the median of {} back-to-back pairs: {}×",
            ratios.len(),
            ratios.join(" / ")
        )
    } else {
        String::new()
    }
}

/// The two-thread figure with the speed-up of each back-to-back pair of
/// processes (`one[i]`, `two[i]`: the same host minutes) added as
/// `pair_speedups`, in run order, and their median (the lower middle one
/// of an even count) as `paired_speedup`.
fn with_pair_speedups(mut dem2: Value, one: &[Value], two: &[Value]) -> Value {
    let ratios: Vec<f64> = one
        .iter()
        .zip(two)
        .map(|(a, b)| num(b, "particle_steps_per_s") / num(a, "particle_steps_per_s"))
        .collect();
    let mut sorted = ratios.clone();
    sorted.sort_by(f64::total_cmp);
    if let (Value::Object(map), Some(&median)) =
        (&mut dem2, sorted.get(sorted.len().saturating_sub(1) / 2))
    {
        map.insert("paired_speedup".into(), median.into());
        map.insert("pair_speedups".into(), ratios.into());
    }
    dem2
}

fn yes(met: bool) -> &'static str {
    if met { "yes" } else { "**no**" }
}

/// The markdown table of the results against the targets.
pub fn table(results: &[(&str, Value)]) -> String {
    let get = |label: &str| {
        results
            .iter()
            .find(|(l, _)| *l == label)
            .map(|(_, v)| v.clone())
            .unwrap_or(Value::Null)
    };
    let (dem1, dem2) = (get("dem1"), get("dem2"));
    let (c1, c2, sc) = (get("coupled1"), get("coupled2"), get("scaling1"));
    let r1 = num(&dem1, "particle_steps_per_s");
    let r2 = num(&dem2, "particle_steps_per_s");
    // The speed-up of the pairs run back to back, if the report has them
    // (a ratio of medians would compare processes minutes apart).
    let speedup = match num(&dem2, "paired_speedup") {
        s if s.is_finite() => s,
        _ => r2 / r1,
    };
    let mut t = String::from("| quantity | measured | target | met? |\n|---|---|---|---|\n");
    let _ = writeln!(
        t,
        "| DEM, {} spheres, 1 thread (median process{}) | {:.2} M particle-steps/s ({:.1} ns) | ≥ 10 M | {} |",
        num(&dem1, "particles"),
        processes(&dem1),
        r1 / 1e6,
        num(&dem1, "ns_per_particle_step"),
        yes(r1 >= DEM_TARGET)
    );
    let _ = writeln!(
        t,
        "| DEM, 2 threads (median process{}{}) | {:.2} M ({:.2}×) | ≥ 18 M and ≥ 1.8× | {} |",
        processes(&dem2),
        pairs(&dem2),
        r2 / 1e6,
        speedup,
        yes(r2 >= SPEEDUP_TARGET * DEM_TARGET && speedup >= SPEEDUP_TARGET)
    );
    let _ = writeln!(
        t,
        "| memory per particle (DEM bed) | {:.0} B | – | – |",
        num(&dem1, "bytes_per_particle")
    );
    for (threads, c) in [(1, &c1), (2, &c2)] {
        let ratio = num(c, "throughput_ratio");
        let _ = writeln!(
            t,
            "| coupled, {}, {threads} thread(s) | {:.2} M coupled vs {:.2} M DEM-only (ratio {:.2}), {:.1} simulated s per wall hour, {:.2} ms per gas step | ratio ≥ 0.6 | {} |",
            c.get("case").and_then(Value::as_str).unwrap_or("?"),
            num(c, "coupled_particle_steps_per_s") / 1e6,
            num(c, "dem_only_particle_steps_per_s") / 1e6,
            ratio,
            num(c, "simulated_s_per_wall_hour"),
            num(c, "ms_per_gas_step"),
            yes(ratio >= COUPLED_RATIO_TARGET)
        );
    }
    let sizes: Vec<String> = sc
        .get("sizes")
        .and_then(Value::as_array)
        .map(|rows| {
            rows.iter()
                .map(|r| {
                    format!(
                        "{}: {:.1} ns, {:.0} B",
                        num(r, "particles"),
                        num(r, "ns_per_particle_step"),
                        num(r, "bytes_per_particle")
                    )
                })
                .collect()
        })
        .unwrap_or_default();
    let spread = num(&sc, "ns_per_particle_step_spread");
    let _ = writeln!(
        t,
        "| scaling, 1 thread (ns per particle-step, bytes per particle) | {}; spread {:.0}% | within 25% | {} |",
        sizes.join("; "),
        100.0 * spread,
        yes(spread <= crate::scaling::SPREAD_TARGET)
    );
    // The paper-scale case, 20,000 particles × 10 s, up to three ways:
    // run whole (with --paper-scale-run), from its own 2-thread window,
    // and (as before) at the coupled case's DEM step and 2-thread coupled
    // rate; the first of these the report has is the verdict.
    let paper = get("paper2");
    let whole = get("paper_run");
    let timed = !paper.is_null();
    let dt = num(&c2, "dt_dem");
    let wall = PAPER_PARTICLES * PAPER_DURATION / dt / num(&c2, "coupled_particle_steps_per_s");
    let _ = writeln!(
        t,
        "| paper-scale case, 20,000 particles × 10 s (estimate at the coupled case's dt_dem = {:.2e} s and its 2-thread coupled rate) | {:.0} min | < 30 min | {} |",
        dt,
        wall / 60.0,
        if timed {
            "–"
        } else {
            yes(wall < PAPER_TARGET_S)
        }
    );
    if timed {
        let per_hour = num(&paper, "simulated_s_per_wall_hour");
        let wall = PAPER_DURATION / per_hour * 3600.0;
        let _ = writeln!(
            t,
            "| paper-scale case itself, {} ({} particles), 2 threads: {:.1} simulated s per wall hour over {:.3} s after a spin-up ({:.2} M particle-steps/s), extrapolated | 10 s in {:.0} min | < 30 min | {} |",
            paper.get("case").and_then(Value::as_str).unwrap_or("?"),
            num(&paper, "particles"),
            per_hour,
            num(&paper, "simulated_s"),
            num(&paper, "coupled_particle_steps_per_s") / 1e6,
            wall / 60.0,
            if whole.is_null() {
                yes(wall < PAPER_TARGET_S)
            } else {
                "–"
            }
        );
    }
    if !whole.is_null() {
        let wall = num(&whole, "wall_s");
        let simulated = num(&whole, "simulated_s");
        // A shorter case (--quick) is judged at its wall time per simulated
        // second; the paper-scale case itself simulates the 10 s.
        let wall_10s = wall * PAPER_DURATION / simulated;
        let (me, decay) = (
            num(&whole, "equilibrium_mixing_index"),
            num(&whole, "decay_rate"),
        );
        let mut answer = match me.is_finite() && decay.is_finite() {
            true => format!("Me = {me:.3}, λ = {decay:.2} 1/s"),
            false => "M(t) not fitted".to_string(),
        };
        let dp = num(&whole, "pressure_drop_pa");
        if dp.is_finite() {
            let _ = write!(answer, ", Δp = {dp:.1} Pa");
        }
        let _ = writeln!(
            t,
            "| paper-scale case run whole, {} ({} particles, 2 threads, settling included; {:.2} M particle-steps/s, {answer}) | {:.2} s in {:.0} min {:.0} s | < 30 min for 10 s | {} |",
            whole.get("case").and_then(Value::as_str).unwrap_or("?"),
            num(&whole, "particles"),
            num(&whole, "particle_steps_per_s") / 1e6,
            simulated,
            (wall.round() / 60.0).floor(),
            wall.round() % 60.0,
            yes(wall_10s < PAPER_TARGET_S)
        );
    }
    t
}

/// Runs every benchmark and writes OUT/report.md and OUT/report.jsonl.
pub fn run(args: ReportArgs) -> Result<()> {
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    let load_before = load_average();
    let started = std::time::Instant::now();
    let mut results = Vec::new();
    let (dem, others): (Vec<Bench>, Vec<Bench>) = benches(&args)
        .into_iter()
        .partition(|b| b.label.starts_with("dem"));
    // The DEM rates: one process per run, the thread counts alternating,
    // so that both meet the host in the same states (its speed changes by
    // 30–40% from one process, or one few minutes, to the next); each
    // rate is the median process, the speed-up the median of the
    // back-to-back pairs' ratios.
    let rounds = if args.quick { 1 } else { DEM_PROCESSES };
    let mut runs: Vec<Vec<Value>> = vec![Vec::new(); dem.len()];
    for _ in 0..rounds {
        for (bench, runs) in dem.iter().zip(runs.iter_mut()) {
            runs.push(run_bench(bench)?);
        }
    }
    let runs_of = |label: &str| -> &[Value] {
        dem.iter()
            .position(|b| b.label == label)
            .map_or(&[], |i| &runs[i])
    };
    let (one, two) = (runs_of("dem1"), runs_of("dem2"));
    for (bench, runs) in dem.iter().zip(&runs) {
        let figure = median_process(runs);
        let figure = match bench.label {
            "dem2" => with_pair_speedups(figure, one, two),
            _ => figure,
        };
        results.push((bench.label, figure));
    }
    for bench in others {
        results.push((bench.label, run_bench(&bench)?));
    }
    if args.paper_scale_run {
        let out = args.out.join("paper-scale-run");
        results.push(("paper_run", run_paper_case(&paper_case(&args), &out)?));
    }
    let wall = started.elapsed().as_secs_f64();
    let jsonl: String = results
        .iter()
        .map(|(label, v)| format!("{{\"bench\":\"{label}\",\"result\":{v}}}\n"))
        .collect();
    let jsonl_path = args.out.join("report.jsonl");
    std::fs::write(&jsonl_path, jsonl)
        .with_context(|| format!("writing {}", jsonl_path.display()))?;
    let mut md = String::from("# Performance figures (`spout bench report`)\n\n");
    let _ = writeln!(
        md,
        "Commit {}, {} UTC; {} cores; load average {} before, {} after; {:.0} s for the whole report{}.\n",
        first_line("git", &["rev-parse", "--short", "HEAD"]),
        first_line("date", &["-u", "+%Y-%m-%d %H:%M"]),
        std::thread::available_parallelism().map_or(0, |n| n.get()),
        load_before,
        load_average(),
        wall,
        if args.quick {
            " (--quick: tiny sizes, the figures mean nothing)"
        } else {
            ""
        }
    );
    md.push_str(&table(&results));
    md.push_str("\nRaw JSON of every benchmark: report.jsonl. What the figures mean and what was done about them: docs/performance.md.\n");
    let md_path = args.out.join("report.md");
    std::fs::write(&md_path, &md).with_context(|| format!("writing {}", md_path.display()))?;
    eprintln!(
        "wrote {} and {} in {wall:.0} s",
        md_path.display(),
        jsonl_path.display()
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::table;
    use serde_json::{Value, json};

    /// Benchmark JSON with the given DEM rates (1 and 2 threads), coupled
    /// ratio (both thread counts), scaling spread and coupled dt and rate.
    fn results(
        r1: f64,
        r2: f64,
        ratio: f64,
        spread: f64,
        rate2: f64,
    ) -> Vec<(&'static str, Value)> {
        let dem = |r: f64, t: u32| {
            json!({"particles": 24500, "threads": t, "particle_steps_per_s": r,
                   "ns_per_particle_step": 1e9 / r, "bytes_per_particle": 800.0})
        };
        let coupled = |t: u32, rate: f64| {
            json!({"case": "bed.json", "threads": t, "throughput_ratio": ratio,
                   "coupled_particle_steps_per_s": rate, "dem_only_particle_steps_per_s": rate / ratio,
                   "simulated_s_per_wall_hour": 10.0, "ms_per_gas_step": 1.0, "dt_dem": 1e-5})
        };
        // The paper-scale case: 20,000 particles at dt 1e-5 s.
        let paper = json!({"case": "paper.json", "particles": 20000, "simulated_s": 0.05,
                           "coupled_particle_steps_per_s": rate2,
                           "simulated_s_per_wall_hour": rate2 / 20000.0 * 1e-5 * 3600.0});
        vec![
            ("dem1", dem(r1, 1)),
            ("dem2", dem(r2, 2)),
            ("coupled1", coupled(1, rate2)),
            ("coupled2", coupled(2, rate2)),
            ("paper2", paper),
            (
                "scaling1",
                json!({"ns_per_particle_step_spread": spread,
                                "sizes": [{"particles": 5000, "ns_per_particle_step": 100.0, "bytes_per_particle": 700.0}]}),
            ),
        ]
    }

    /// The verdict column of each row of the table, in order.
    fn verdicts(t: &str) -> Vec<String> {
        t.lines()
            .skip(2)
            .map(|l| {
                l.trim_end_matches(" |")
                    .rsplit("| ")
                    .next()
                    .unwrap_or("")
                    .to_string()
            })
            .collect()
    }

    /// The DEM figure is the process of median rate, and keeps every rate.
    #[test]
    fn the_dem_figure_is_the_median_process() {
        let run = |r: f64, tag: u32| json!({"particle_steps_per_s": r, "tag": tag});
        let m = super::median_process(&[run(5e6, 0), run(9e6, 1), run(7e6, 2)]);
        assert_eq!(m["tag"], 2);
        assert_eq!(m["process_particle_steps_per_s"], json!([5e6, 9e6, 7e6]));
        let m = super::median_process(&[run(9e6, 0), run(5e6, 1)]);
        assert_eq!(m["tag"], 1, "lower middle of two");
        assert_eq!(super::median_process(&[]), Value::Null);
        let t = table(&[("dem1", m.clone()), ("dem2", m)]);
        assert!(
            t.contains("1 thread (median process of 2: 9.00 / 5.00 M)"),
            "{t}"
        );
    }

    /// The speed-up is the median of the back-to-back pairs' ratios, not
    /// the ratio of the median processes.
    #[test]
    fn the_speed_up_is_the_median_pair() {
        let run = |r: f64| json!({"particle_steps_per_s": r});
        // The host slows in the middle pair: medians 10 and 18 M (1.80×),
        // pairs 2.0, 1.0 (1T fast, 2T slow), 1.75.
        let one = [run(10e6), run(12e6), run(8e6)];
        let two = [run(20e6), run(12e6), run(14e6)];
        let dem2 = super::with_pair_speedups(super::median_process(&two), &one, &two);
        assert_eq!(dem2["pair_speedups"], json!([2.0, 1.0, 1.75]));
        assert_eq!(dem2["paired_speedup"], json!(1.75));
        let mut r = results(10e6, 18e6, 0.7, 0.2, 2e7);
        r[1].1 = dem2;
        r[1].1["particle_steps_per_s"] = json!(18e6);
        let t = table(&r);
        assert_eq!(verdicts(&t)[1], "**no**", "{t}");
        assert!(
            t.contains("speed-up the median of 3 back-to-back pairs: 2.00 / 1.00 / 1.75×) | 18.00 M (1.75×)"),
            "{t}"
        );
        // Pairs at 1.8× and above meet it.
        let two = [run(20e6), run(22e6), run(18e6)];
        let mut r = results(10e6, 18e6, 0.7, 0.2, 2e7);
        r[1].1 = super::with_pair_speedups(super::median_process(&two), &one, &two);
        assert_eq!(verdicts(&table(&r))[1], "yes");
    }

    #[test]
    fn each_target_is_judged_from_its_figures() {
        // 20,000 × 10 s / 1e-5 s = 2e10 particle-steps: at 2e7/s 1000 s (< 30 min).
        let all_met = table(&results(11e6, 20e6, 0.7, 0.2, 2e7));
        assert_eq!(
            verdicts(&all_met),
            ["yes", "yes", "–", "yes", "yes", "yes", "–", "yes"],
            "{all_met}"
        );
        // Without the paper-scale case's own run, the estimate is the verdict.
        let mut no_paper = results(11e6, 20e6, 0.7, 0.2, 1e7);
        no_paper.retain(|(label, _)| *label != "paper2");
        let t = table(&no_paper);
        assert_eq!(verdicts(&t)[6..], ["**no**"], "{t}");
        // Two threads: 19 M at 1.73× misses (the speed-up), 17 M at 1.89× misses (the rate).
        let t = table(&results(11e6, 19e6, 0.7, 0.2, 2e7));
        assert_eq!(verdicts(&t)[1], "**no**", "{t}");
        let t = table(&results(9e6, 17e6, 0.7, 0.2, 2e7));
        assert_eq!(verdicts(&t)[..2], ["**no**", "**no**"], "{t}");
        // Coupled ratio, scaling spread and the paper-scale time each on their own.
        let t = table(&results(11e6, 20e6, 0.5, 0.3, 1e7));
        assert_eq!(
            verdicts(&t)[3..],
            ["**no**", "**no**", "**no**", "–", "**no**"],
            "{t}"
        );
    }

    /// A whole run of the paper-scale case is the verdict, over the window.
    #[test]
    fn a_whole_run_of_the_paper_scale_case_is_the_verdict() {
        let whole = |wall_s: f64, simulated_s: f64| {
            json!({"case": "paper.json", "particles": 20000, "simulated_s": simulated_s,
                   "wall_s": wall_s, "particle_steps_per_s": 1.2e7,
                   "equilibrium_mixing_index": 0.62, "decay_rate": 0.6})
        };
        // The window says 1000 s (met); the whole run 2056 s (34 min 16 s): not met.
        let mut r = results(11e6, 20e6, 0.7, 0.2, 2e7);
        r.push(("paper_run", whole(2056.0, 10.0)));
        let t = table(&r);
        assert_eq!(verdicts(&t)[6..], ["–", "–", "**no**"], "{t}");
        assert!(t.contains("10.00 s in 34 min 16 s"), "{t}");
        assert!(t.contains("Me = 0.620, λ = 0.60 1/s"), "{t}");
        let mut with_dp = whole(2056.0, 10.0);
        with_dp["pressure_drop_pa"] = json!(148.74);
        let mut r = results(11e6, 20e6, 0.7, 0.2, 2e7);
        r.push(("paper_run", with_dp));
        assert!(table(&r).contains("Me = 0.620, λ = 0.60 1/s, Δp = 148.7 Pa"));
        // Minutes and seconds of the rounded wall time (not "29 min 60 s").
        let mut r = results(11e6, 20e6, 0.7, 0.2, 2e7);
        r.push(("paper_run", whole(1799.6, 10.0)));
        assert!(table(&r).contains("10.00 s in 30 min 0 s"));
        // The window says 2000 s (not met); the whole run 1750 s: met.
        let mut r = results(11e6, 20e6, 0.7, 0.2, 1e7);
        r.push(("paper_run", whole(1750.0, 10.0)));
        assert_eq!(verdicts(&table(&r))[6..], ["–", "–", "yes"]);
        // A shorter case is judged per simulated second: 100 s for 0.5 s
        // is 2000 s for 10 s.
        let mut r = results(11e6, 20e6, 0.7, 0.2, 2e7);
        r.push(("paper_run", whole(100.0, 0.5)));
        assert_eq!(verdicts(&table(&r))[8], "**no**");
        // A run whose M(t) was not fitted says so.
        let mut no_fit = whole(100.0, 10.0);
        no_fit["equilibrium_mixing_index"] = Value::Null;
        let mut r = results(11e6, 20e6, 0.7, 0.2, 2e7);
        r.push(("paper_run", no_fit));
        let t = table(&r);
        assert!(t.contains("M(t) not fitted") && !t.contains("NaN"), "{t}");
    }
}
