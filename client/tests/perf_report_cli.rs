//! `spout bench report --quick` through the binary: every benchmark runs,
//! the JSON of each is kept, and the table has a row per target with a
//! met/not-met verdict computed from the figures.

mod common;

use common::{read, temp_dir, text};

use std::path::Path;
use std::process::Command;

#[test]
fn the_quick_report_runs_every_benchmark_and_judges_each_target() {
    let dir = temp_dir("perf-report");
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let out = Command::new(env!("CARGO_BIN_EXE_spout"))
        .current_dir(&root)
        .args(["bench", "report", "--quick", "--paper-scale-run", "--out"])
        .arg(&dir)
        .output()
        .expect("runs");
    let stderr = text(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    let jsonl = read(&dir.join("report.jsonl"));
    let benches: Vec<serde_json::Value> = jsonl
        .lines()
        .map(|l| serde_json::from_str(l).expect("one JSON object per line"))
        .collect();
    let labels: Vec<&str> = benches
        .iter()
        .map(|b| b["bench"].as_str().expect("label"))
        .collect();
    assert_eq!(
        labels,
        [
            "dem1",
            "dem2",
            "coupled1",
            "coupled2",
            "paper2",
            "scaling1",
            "paper_run"
        ]
    );
    for b in &benches {
        assert!(b["result"].is_object(), "{b}");
    }
    assert_eq!(benches[0]["result"]["threads"], 1);
    assert_eq!(benches[1]["result"]["threads"], 2);
    let md = read(&dir.join("report.md"));
    let rows: Vec<&str> = md.lines().filter(|l| l.starts_with("| ")).collect();
    // Header plus DEM 1 and 2 threads, memory, coupled 1 and 2, scaling,
    // the paper-scale estimate (no verdict once the case itself is timed),
    // the paper-scale window (no verdict once the case is run whole) and
    // the whole run.
    assert_eq!(rows.len(), 10, "{md}");
    // Every target row carries a verdict, and the DEM one follows its figure.
    let r1 = benches[0]["result"]["particle_steps_per_s"]
        .as_f64()
        .expect("rate");
    let dem_row = rows[1];
    assert!(
        dem_row.ends_with(if r1 >= 10e6 { "| yes |" } else { "| **no** |" }),
        "{dem_row}"
    );
    assert!(
        rows[7].contains("estimate") && rows[7].ends_with("| – |"),
        "{}",
        rows[7]
    );
    assert!(
        rows[8].contains("case itself") && rows[8].ends_with("| – |"),
        "{}",
        rows[8]
    );
    // The whole run: its wall time and answer, from a real run of the case.
    let whole = &benches[6]["result"];
    assert!(whole["wall_s"].as_f64().expect("wall") > 0.0, "{whole}");
    assert_eq!(whole["particles"], benches[4]["result"]["particles"]);
    assert!(rows[9].contains("run whole"), "{}", rows[9]);
    // Its bed pressure drop is recorded and its result files kept.
    let dp = whole["pressure_drop_pa"].as_f64().expect("pressure drop");
    assert!(dp > 0.0, "{whole}");
    assert!(rows[9].contains(&format!("Δp = {dp:.1} Pa")), "{}", rows[9]);
    assert!(dir.join("paper-scale-run/result.json").is_file());
    for row in rows
        .iter()
        .skip(1)
        .filter(|r| !r.contains("memory") && !r.contains("estimate") && !r.contains("case itself"))
    {
        assert!(
            row.ends_with("| yes |") || row.ends_with("| **no** |"),
            "{row}"
        );
        assert!(!row.contains("NaN"), "a figure is missing: {row}");
    }
    let _ = std::fs::remove_dir_all(&dir);
}
