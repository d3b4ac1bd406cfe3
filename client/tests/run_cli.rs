//! `spout run` end to end through the binary on a tiny bed: the result files,
//! and the plain progress lines a run logged to a file gets instead of the
//! bar (stderr is a pipe here, not a terminal).

mod common;

use common::{spout, temp_dir, tiny_case};

use std::path::Path;

use serde_json::Value;

/// A DEM-only binary bed of 60 particles, 0.02 s sampled every 0.001 s.
fn write_case(dir: &Path) -> String {
    let case = tiny_case(0.001);
    let path = dir.join("case.json");
    std::fs::write(&path, case.to_string()).expect("case written");
    path.display().to_string()
}

/// The fraction done in a progress line, %.
fn percent(line: &str) -> f64 {
    let open = line.find('(').unwrap_or_else(|| panic!("{line}"));
    let close = line[open..].find("%)").unwrap_or_else(|| panic!("{line}")) + open;
    line[open + 1..close]
        .parse()
        .unwrap_or_else(|e| panic!("{line}: {e}"))
}

#[test]
fn a_run_without_a_terminal_logs_its_progress_by_tenths() {
    let dir = temp_dir("lines");
    let case = write_case(&dir);
    let out = dir.join("out");
    let run = spout(&[
        "run",
        &case,
        "--out",
        &out.display().to_string(),
        "--threads",
        "1",
    ]);
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert!(run.status.success(), "{stderr}");

    let result: Value = serde_json::from_str(
        &std::fs::read_to_string(out.join("result.json")).expect("result.json"),
    )
    .expect("result.json parses");
    let simulated = result["simulated_time"].as_f64().expect("simulated_time");
    // Whole DEM steps: within one step (microseconds) of the duration.
    assert!((simulated - 0.02).abs() < 2e-5, "{simulated}");
    for file in [
        "particles_final.csv",
        "particles_final.vtk",
        "bed_height.csv",
        "bed_height.svg",
    ] {
        assert!(out.join(file).is_file(), "{file} missing");
    }

    assert!(
        stderr
            .lines()
            .next()
            .is_some_and(|l| l == "progress: placing 60 particles and settling the bed"),
        "the first line says settling began:\n{stderr}"
    );
    assert!(
        stderr
            .lines()
            .any(|l| l.starts_with("progress: settled in")),
        "no settling line:\n{stderr}"
    );
    let lines: Vec<&str> = stderr
        .lines()
        .filter(|l| l.starts_with("progress: t = "))
        .collect();
    // One line at the first sample in each tenth of the run, 0% to 100%
    // (the run is far shorter than the minute that would add lines).
    assert_eq!(lines.len(), 11, "{stderr}");
    let done: Vec<f64> = lines.iter().map(|l| percent(l)).collect();
    for (k, p) in done.iter().enumerate() {
        let tenth = (p / 10.0 + 1e-9).floor() as usize;
        assert_eq!(tenth, k, "line {k} at {p}%:\n{stderr}");
    }
    assert!(
        lines[1..]
            .iter()
            .all(|l| l.contains("simulated s per wall hour")
                && l.contains("min to go")
                && l.contains("M = "))
    );
    assert!(stderr.contains("done: 0.020 s simulated"), "{stderr}");

    // --quiet: neither bar nor lines.
    let quiet = spout(&["run", &case, "--out", &out.display().to_string(), "--quiet"]);
    let stderr = String::from_utf8_lossy(&quiet.stderr);
    assert!(quiet.status.success(), "{stderr}");
    assert!(!stderr.contains("progress:"), "{stderr}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// `--out` may be a folder that holds other files (the case itself): the
/// run adds or overwrites only its own files, leaves no temporary file, and
/// a run that fails leaves no result.json of an earlier run behind.
#[test]
fn a_run_into_a_folder_keeps_its_other_files() {
    let dir = temp_dir("keep");
    let case = write_case(&dir);
    let notes = dir.join("notes.txt");
    std::fs::write(&notes, "mine").expect("notes");
    let out = dir.display().to_string();
    let run = spout(&["run", &case, "--out", &out, "--quiet"]);
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    assert_eq!(
        std::fs::read_to_string(&notes).ok().as_deref(),
        Some("mine")
    );
    assert!(Path::new(&case).is_file(), "the case file is still there");
    assert!(dir.join("result.json").is_file() && dir.join("bed_height.svg").is_file());
    let hidden: Vec<String> = std::fs::read_dir(&dir)
        .expect("dir")
        .filter_map(|e| e.ok()?.file_name().into_string().ok())
        .filter(|n| n.starts_with('.'))
        .collect();
    assert!(hidden.is_empty(), "{hidden:?}");
    // A run that stops in the solver (gas at 20 m/s blows a particle out
    // through the open top) leaves no result.json: the earlier run's is gone.
    let mut blown: Value =
        serde_json::from_str(&std::fs::read_to_string(&case).expect("case")).expect("json");
    blown["physics"]["gas"] = serde_json::json!(true);
    blown["gas"] = serde_json::json!({"superficial_velocity": 20.0});
    blown["run"]["duration"] = serde_json::json!(0.5);
    let blown_case = dir.join("blown.json");
    std::fs::write(&blown_case, blown.to_string()).expect("blown case");
    let failed = spout(&[
        "run",
        &blown_case.display().to_string(),
        "--out",
        &out,
        "--quiet",
    ]);
    let stderr = String::from_utf8_lossy(&failed.stderr);
    assert!(!failed.status.success(), "{stderr}");
    assert!(stderr.contains("open top"), "{stderr}");
    assert!(!dir.join("result.json").exists(), "no stale result.json");
    assert_eq!(
        std::fs::read_to_string(&notes).ok().as_deref(),
        Some("mine")
    );
    // Its error.json keeps the error and what was sampled before it.
    let error: Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("error.json")).expect("error.json"))
            .expect("error.json parses");
    assert_eq!(error["error"]["code"], "escaped_top", "{error}");
    let stopped = error["stopped_at"].as_f64().expect("stopped_at");
    let heights = error["bed_height"].as_array().expect("bed_height");
    assert!(heights.len() >= 2, "{error}");
    assert!(
        heights
            .iter()
            .all(|p| p[0].as_f64().is_some_and(|t| t <= stopped)),
        "{error}"
    );
    // The next run that succeeds leaves no error.json of the failed one.
    let again = spout(&["run", &case, "--out", &out, "--quiet"]);
    assert!(again.status.success());
    assert!(dir.join("result.json").is_file() && !dir.join("error.json").exists());
    let _ = std::fs::remove_dir_all(&dir);
}
