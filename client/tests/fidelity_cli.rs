//! `spout study fidelity --quick` end to end through the binary: the tiny
//! bed of examples/fidelity-quick.json, one seed, a few settings; checks the
//! CSV columns, one row per setting, the Pareto flags and the chart.

mod common;

use common::{num, read, read_csv, spout, temp_dir, text};

use std::collections::HashMap;
use std::path::Path;

#[test]
fn the_quick_fidelity_study_writes_one_row_per_setting_and_a_true_pareto_front() {
    let dir = temp_dir("fidelity");
    let case = Path::new(env!("CARGO_MANIFEST_DIR")).join("../examples/fidelity-quick.json");
    let (case_arg, out_arg) = (case.to_str().expect("path"), dir.to_str().expect("path"));
    let out = spout(&[
        "study", "fidelity", "--quick", "--case", case_arg, "--out", out_arg,
    ]);
    let stderr = text(&out.stderr);
    assert!(out.status.success(), "{stderr}");

    let (header, rows) = read_csv(&dir.join("fidelity.csv"));
    for col in [
        "setting",
        "knob",
        "cpu_s",
        "wall_s",
        "particle_steps_per_cpu_s",
        "particle_steps_per_wall_s",
        "err_me",
        "err_lambda",
        "err_dp",
        "noise_me",
        "noise_lambda",
        "noise_dp",
        "pareto_me",
        "pareto_lambda",
        "pareto_dp",
        "status",
    ] {
        assert!(header.iter().any(|h| h == col), "column {col} missing");
    }
    // The quick ladder: reference, k/10, dt = t_c/10, the 5d grid, laminar.
    let names: Vec<&str> = rows.iter().map(|r| r["setting"].as_str()).collect();
    assert_eq!(names.len(), 5, "{names:?}");
    assert_eq!(names[0], "reference");
    let mut unique = names.clone();
    unique.sort_unstable();
    unique.dedup();
    assert_eq!(unique.len(), names.len(), "one row per setting: {names:?}");
    assert!(stderr.contains("5 settings x 1 seeds"), "{stderr}");

    // The reference is its own zero error; the coarsened knobs cost less
    // (the softer springs and the longer DEM step take fewer steps).
    let reference = &rows[0];
    assert_eq!(num(reference, "err_dp"), 0.0);
    assert!(num(reference, "dp_pa") > 0.0, "{reference:?}");
    let by_name: HashMap<&str, &HashMap<String, String>> =
        rows.iter().map(|r| (r["setting"].as_str(), r)).collect();
    for cheap in ["k/10", "dt=t_c/10"] {
        let r = by_name[cheap];
        assert_eq!(r["status"], "ok", "{r:?}");
        assert!(
            num(r, "dt_dem_s") > 2.0 * num(reference, "dt_dem_s"),
            "{cheap}: {r:?}"
        );
    }

    // Every Pareto flag is true exactly when no other setting is at most as
    // costly and at most as wrong (and better in one).
    let mut fronts = 0;
    for q in ["me", "lambda", "dp"] {
        let pts: Vec<(usize, f64, f64)> = rows
            .iter()
            .enumerate()
            .filter(|(_, r)| r["seeds_ok"] != "0")
            .map(|(i, r)| (i, num(r, "cpu_s"), num(r, &format!("err_{q}"))))
            .filter(|p| p.1.is_finite() && p.2.is_finite())
            .collect();
        for (i, r) in rows.iter().enumerate() {
            let flag: bool = r[&format!("pareto_{q}")].parse().expect("bool");
            let Some(&(_, c, e)) = pts.iter().find(|p| p.0 == i) else {
                assert!(!flag, "{q}: a setting without a value is on the front");
                continue;
            };
            // The CSV rounds the figures the tool compared at full
            // precision: a domination that rests on a tie after rounding
            // is undecidable here, every other one is checked.
            let dominated = pts
                .iter()
                .any(|&(_, c2, e2)| c2 <= c && e2 <= e && (c2 < c || e2 < e));
            let strictly = pts.iter().any(|&(_, c2, e2)| c2 < c && e2 < e);
            if strictly || !dominated {
                assert_eq!(flag, !dominated, "{q}: {}", r["setting"]);
            }
            fronts += usize::from(flag);
        }
    }
    assert!(fronts > 0, "no Pareto point at all");

    let svg = read(&dir.join("fidelity.svg"));
    assert!(svg.starts_with("<svg") && svg.trim_end().ends_with("</svg>"));
    assert_eq!(
        svg.matches("class=\"noise-band\"").count(),
        3,
        "one band per panel"
    );
    for name in &names {
        assert!(
            svg.contains(&format!(">{name}</text>")),
            "label {name} missing"
        );
    }
    let runs = read(&dir.join("fidelity_runs.csv"));
    assert_eq!(runs.lines().count(), 1 + names.len(), "{runs}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// `--only` keeps the named settings and the reference; an unknown name is
/// refused with the ladder's names; `--replot` rebuilds that folder's CSV
/// and chart from its runs file alone.
#[test]
fn only_runs_the_named_settings_and_the_reference() {
    let dir = temp_dir("fidelity-only");
    let case = Path::new(env!("CARGO_MANIFEST_DIR")).join("../examples/fidelity-quick.json");
    let (case_arg, out_arg) = (case.to_str().expect("path"), dir.to_str().expect("path"));
    let run = |only: &str| {
        spout(&[
            "study", "fidelity", "--quick", "--only", only, "--case", case_arg, "--out", out_arg,
        ])
    };
    let out = run("laminar");
    let stderr = text(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    let (_, rows) = read_csv(&dir.join("fidelity.csv"));
    let names: Vec<&str> = rows.iter().map(|r| r["setting"].as_str()).collect();
    assert_eq!(names, ["reference", "laminar"]);
    // `--replot` (the whole quick ladder, nothing run) rebuilds the CSV and
    // the chart from fidelity_runs.csv alone: the rungs without runs are
    // left out, the figures are the run's (to the runs file's digits).
    let (_, ran) = read_csv(&dir.join("fidelity.csv"));
    std::fs::remove_file(dir.join("fidelity.csv")).expect("remove fidelity.csv");
    std::fs::remove_file(dir.join("fidelity.svg")).expect("remove fidelity.svg");
    let out = spout(&[
        "study", "fidelity", "--quick", "--replot", "--case", case_arg, "--out", out_arg,
    ]);
    let stderr = text(&out.stderr);
    assert!(
        out.status.success() && stderr.contains("replotted 2 settings"),
        "{stderr}"
    );
    let (_, replotted) = read_csv(&dir.join("fidelity.csv"));
    assert_eq!(replotted.len(), ran.len());
    for (a, b) in ran.iter().zip(&replotted) {
        assert_eq!(a["setting"], b["setting"]);
        for col in ["cpu_s", "me", "lambda_per_s", "dp_pa", "err_me", "err_dp"] {
            let (x, y) = (num(a, col), num(b, col));
            assert!(
                (x - y).abs() <= 1e-3 * x.abs().max(1e-3) || (x.is_nan() && y.is_nan()),
                "{col} of {}: {x} ran, {y} replotted",
                a["setting"]
            );
        }
    }
    assert!(read(&dir.join("fidelity.svg")).contains(">laminar</text>"));
    // A runs file naming a setting the ladder does not have is refused.
    let runs = read(&dir.join("fidelity_runs.csv"));
    let bad = runs.replacen("\nlaminar,", "\nno-such-rung,", 1);
    assert_ne!(bad, runs, "{runs}");
    std::fs::write(dir.join("fidelity_runs.csv"), bad).expect("write runs");
    let out = spout(&[
        "study", "fidelity", "--quick", "--replot", "--case", case_arg, "--out", out_arg,
    ]);
    let stderr = text(&out.stderr);
    assert!(
        !out.status.success() && stderr.contains("no setting \"no-such-rung\" in the ladder"),
        "{stderr}"
    );
    let out = run("no such setting");
    assert!(!out.status.success());
    let stderr = text(&out.stderr);
    assert!(
        stderr.contains("no setting named \"no such setting\"") && stderr.contains("laminar"),
        "{stderr}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// Without `--out`, `--quick` writes to out/fidelity-quick (under the
/// working folder), never over the committed docs/fidelity; the full study
/// still defaults to docs/fidelity. (`--replot` of an empty folder names the
/// file it looked for, without running anything.)
#[test]
fn a_quick_study_without_out_never_writes_to_docs() {
    let dir = temp_dir("fidelity-default-out");
    let case = Path::new(env!("CARGO_MANIFEST_DIR")).join("../examples/fidelity-quick.json");
    let replot = |quick: bool| {
        let mut args = vec!["study", "fidelity", "--replot", "--case"];
        args.push(case.to_str().expect("path"));
        if quick {
            args.push("--quick");
        }
        let out = std::process::Command::new(env!("CARGO_BIN_EXE_spout"))
            .args(&args)
            .current_dir(&dir)
            .output()
            .expect("spout runs");
        assert!(!out.status.success());
        text(&out.stderr)
    };
    let quick = replot(true);
    assert!(
        quick.contains("out/fidelity-quick/fidelity_runs.csv"),
        "{quick}"
    );
    let full = replot(false);
    assert!(full.contains("docs/fidelity/fidelity_runs.csv"), "{full}");
    let _ = std::fs::remove_dir_all(&dir);
}
