//! `spout study yue2020` through the binary: the comparison on synthetic
//! averages with a known peak, half-width and convergence, a tiny run
//! that is checkpointed, refused without `--resume`, then extended, and
//! the halves check of `--stop-when-converged`.

mod common;

use common::{num, read_csv, spout, temp_dir};

use std::path::{Path, PathBuf};
use std::process::Output;

use serde_json::json;

const HEIGHTS: [f64; 6] = [0.15, 0.30, 0.45, 0.60, 0.75, 0.80];

/// The tiny coupled case of the run tests: 150 beads of 2 mm in a 3-cm bed
/// with a jet, averaged from the start.
fn tiny_case() -> serde_json::Value {
    json!({
        "name": "tiny yue",
        "bed": {"width": 0.03, "height": 0.2, "depth": 0.008,
                "inlet": {"kind": "jet", "width": 0.006, "ramp": 0.01}},
        "species": [{"name": "glass", "diameter": 0.002, "density": 2500.0, "count": 150}],
        "physics": {"gas": true},
        "gas": {"u_over_umf": 1.5},
        "averaging": {"start": 0.0, "cells": [6, 20]},
        "run": {"duration": 0.01, "sample_interval": 0.002, "seed": 2}
    })
}

/// The measured profiles in shared/reference.
fn reference() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../shared/reference/yue2020_spouted_bed")
}

/// `spout study yue2020` of the case file `case` into `run_dir` and `out`
/// against `reference`, on one thread, with `extra` arguments.
fn study(case: &Path, run_dir: &Path, out: &Path, reference: &Path, extra: &[&str]) -> Output {
    let path = |p: &Path| p.to_str().expect("utf-8").to_string();
    let mut args: Vec<String> = vec![
        "study".into(),
        "yue2020".into(),
        "--case".into(),
        path(case),
        "--run-dir".into(),
        path(run_dir),
        "--out".into(),
        path(out),
        "--reference".into(),
        path(reference),
        "--threads".into(),
        "1".into(),
    ];
    args.extend(extra.iter().map(|s| s.to_string()));
    spout(&args.iter().map(String::as_str).collect::<Vec<_>>())
}

fn gauss(x: f64, peak: f64, sigma: f64) -> f64 {
    peak * (-0.5 * (x / sigma).powi(2)).exp()
}

/// Measured: Gaussian spouts of peak 0.6 m/s and σ = 10 mm (half-width at
/// half peak σ√(2 ln 2) = 11.77 mm) on a 0.01 m/s annulus, sampled every
/// 3.5 mm. Simulated: on a 56 × 40 grid (5 mm cells over 0.28 × 0.4 m), a
/// spout of peak 0.48 m/s (−20 %) and σ = 13 mm (+30 %), the same at every
/// height; the second half of the window is 1.2 × the first and 1.2 × as
/// wide (σ = 15.6 mm), so the halves' peaks differ by about 2·0.2/2.2 = 18 %,
/// their half-widths by 18 %, and the check must fail.
#[test]
fn the_comparison_recovers_a_known_peak_half_width_and_convergence() {
    let dir = temp_dir("compare");
    let reference = dir.join("reference");
    std::fs::create_dir_all(&reference).expect("dir");
    for h in HEIGHTS {
        let mut text = String::from("# synthetic\nx_mm,velocity_m_per_s\n");
        for k in -39..=39 {
            let x = k as f64 * 3.5;
            text += &format!("{x},{}\n", 0.01 + gauss(x, 0.59, 10.0));
        }
        let name = format!("velocity_h{:03}.csv", (h * 100.0).round() as u32);
        std::fs::write(reference.join(name), text).expect("write");
    }
    let (nx, ny, width, height) = (56usize, 40usize, 0.28, 0.4);
    let dx = width / nx as f64;
    let spout_at = |i: usize, sigma: f64| gauss((i as f64 + 0.5) * dx * 1e3 - 140.0, 0.48, sigma);
    let speed_at = |i: usize| spout_at(i, 13.0);
    let field_of = |scale: f64, sigma: f64| -> Vec<Option<f64>> {
        (0..ny)
            .flat_map(|_| (0..nx).map(move |i| Some(scale * spout_at(i, sigma))))
            .collect()
    };
    let field = |scale: f64| field_of(scale, 13.0);
    let cells = nx * ny;
    let averages_scaled = |scale: f64| {
        json!({
            "dimension": "slab", "nx": nx, "ny": ny, "width": width, "height": height,
            "depth": 0.04, "dx": dx, "dy": height / ny as f64,
            "x": (0..nx).map(|i| (i as f64 + 0.5) * dx).collect::<Vec<_>>(),
            "y": (0..ny).map(|j| (j as f64 + 0.5) * height / ny as f64).collect::<Vec<_>>(),
            "start": 0.0, "first": 0.0, "end": 1.0, "samples": 100, "gas_samples": 100, "outside": 0,
            "solids_fraction": vec![0.5; cells],
            "particle_vx": vec![0.0; cells], "particle_vy": field(scale), "particle_speed": field(scale),
            "gas_vx": null, "gas_vy": null,
            "halves": [
                {"samples": 50, "time": [0.0, 0.5], "solids_fraction": vec![0.5; cells], "particle_speed": field(scale / 1.1)},
                {"samples": 50, "time": [0.5, 1.0], "solids_fraction": vec![0.5; cells], "particle_speed": field_of(1.2 * scale / 1.1, 15.6)}
            ]
        })
    };
    // The wall layer: the same spout at 3/4 of the depth average's speed.
    let result = dir.join("result.json");
    std::fs::write(
        &result,
        json!({"simulated_time": 1.0, "averages": averages_scaled(1.0),
               "wall_layer_averages": averages_scaled(0.75)})
        .to_string(),
    )
    .expect("write");
    let out = dir.join("out");
    let o = spout(&[
        "study",
        "yue2020",
        "--compare-only",
        "--result",
        result.to_str().expect("utf-8"),
        "--reference",
        reference.to_str().expect("utf-8"),
        "--out",
        out.to_str().expect("utf-8"),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let rows = read_csv(&out.join("summary.csv")).1;
    assert_eq!(rows.len(), 6);
    let peak_sim = (0..nx).map(speed_at).fold(0.0, f64::max);
    let peak_halves = [
        peak_sim / 1.1,
        1.2 / 1.1 * (0..nx).map(|i| spout_at(i, 15.6)).fold(0.0, f64::max),
    ];
    let hwhm = |sigma: f64| sigma * (2.0 * 2f64.ln()).sqrt();
    for row in &rows {
        assert!(
            (num(row, "peak_measured_m_per_s") - 0.60).abs() < 1e-9,
            "{row:?}"
        );
        assert!(
            (num(row, "peak_simulated_m_per_s") - peak_sim).abs() < 1e-5,
            "{row:?}"
        );
        // Linear interpolation of the half-peak crossings on 3.5 mm and 5 mm
        // spacings: within 3 % of the exact half-widths.
        let near_hwhm = |column: &str, sigma: f64| {
            let got = num(row, column);
            assert!((got / hwhm(sigma) - 1.0).abs() < 0.03, "{column} {got}");
        };
        near_hwhm("half_width_measured_mm", 10.0);
        near_hwhm("half_width_simulated_mm", 13.0);
        assert!((num(row, "annulus_measured_m_per_s") - 0.01).abs() < 2e-3);
        assert!(num(row, "annulus_simulated_m_per_s") < 2e-3);
        let [p1, p2] = [
            num(row, "peak_first_half_m_per_s"),
            num(row, "peak_second_half_m_per_s"),
        ];
        assert!((p1 - peak_halves[0]).abs() < 1e-5, "{row:?}");
        assert!((p2 - peak_halves[1]).abs() < 1e-5, "{row:?}");
        let expected =
            (peak_halves[0] - peak_halves[1]) / (0.5 * (peak_halves[0] + peak_halves[1]));
        assert!((num(row, "halves_peak") - expected).abs() < 1e-5, "{row:?}");
        assert!((expected + 2.0 * 0.2 / 2.2).abs() < 0.01);
        // Each half's half-width, as the whole window's, within 3 %.
        near_hwhm("half_width_first_half_mm", 13.0);
        near_hwhm("half_width_second_half_mm", 15.6);
        let [w1, w2] = [
            num(row, "half_width_first_half_mm"),
            num(row, "half_width_second_half_mm"),
        ];
        assert!(
            (num(row, "halves_half_width") - (w1 - w2) / (0.5 * (w1 + w2))).abs() < 1e-5,
            "{row:?}"
        );
        assert_eq!(row["converged"], "false");
        // A symmetric spout: symmetrising changes nothing.
        assert!(
            (num(row, "halves_symmetrised") - num(row, "halves_profile")).abs() < 1e-9,
            "{row:?}"
        );
        assert!(num(row, "rms_m_per_s") > 0.01);
    }
    let table = std::fs::read_to_string(out.join("comparison.md")).expect("comparison.md");
    assert!(
        table.contains("(first half 0.000 to 0.500 s, second half 0.500 to 1.000 s)"),
        "{table}"
    );
    let wall = read_csv(&out.join("summary_wall_layer.csv")).1;
    assert_eq!(wall.len(), 6);
    for (row, depth) in wall.iter().zip(&rows) {
        assert!(
            (num(row, "peak_simulated_m_per_s") - 0.75 * peak_sim).abs() < 1e-5,
            "{row:?}"
        );
        assert!((num(row, "peak_error") - (0.75 * peak_sim / 0.60 - 1.0)).abs() < 1e-5);
        assert_eq!(
            row["half_width_simulated_mm"],
            depth["half_width_simulated_mm"]
        );
    }
    for h in ["015", "030", "045", "060", "075", "080"] {
        let svg = std::fs::read_to_string(out.join(format!("profile_h{h}.svg"))).expect("chart");
        assert!(
            svg.contains("<svg") && svg.contains("<circle"),
            "profile_h{h}.svg"
        );
        assert_eq!(
            svg.matches("<polyline").count(),
            3,
            "profile_h{h}.svg: depth average, wall layer and the blurred depth average"
        );
    }
    let table = std::fs::read_to_string(out.join("comparison.md")).expect("table");
    assert!(table.contains("| 0.30 |") && table.contains("**no**"));
    assert!(table.contains("depth average"));
    let table = std::fs::read_to_string(out.join("comparison_wall_layer.md")).expect("table");
    assert!(table.contains("wall layer"), "{table}");

    // Variants side by side: the same spout, and one at 3/4 of its speed.
    let slower = dir.join("slower.json");
    std::fs::write(
        &slower,
        json!({"simulated_time": 1.0, "averages": averages_scaled(0.75)}).to_string(),
    )
    .expect("write");
    let variants = dir.join("variants");
    let o = spout(&[
        "study",
        "yue2020",
        "--reference",
        reference.to_str().expect("utf-8"),
        "--out",
        variants.to_str().expect("utf-8"),
        "--variant",
        &format!("base={}", result.display()),
        "--variant",
        &format!("slower={}", slower.display()),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let rows = read_csv(&variants.join("variants.csv")).1;
    assert_eq!(rows.len(), 12);
    for row in &rows {
        let expected = if row["variant"] == "base" { 1.0 } else { 0.75 } * peak_sim;
        assert!(
            (num(row, "peak_simulated_m_per_s") - expected).abs() < 1e-5,
            "{row:?}"
        );
        assert!((num(row, "peak_error") - (expected / 0.60 - 1.0)).abs() < 1e-5);
    }
    let table = std::fs::read_to_string(variants.join("variants.md")).expect("table");
    let against_base = table.lines().last().expect("a row");
    assert_eq!(against_base.matches("-25%").count(), 6, "{table}");
    for chart in ["variants_peak.svg", "variants_half_width.svg"] {
        let svg = std::fs::read_to_string(variants.join(chart)).expect("chart");
        assert_eq!(svg.matches("<polyline").count(), 2, "{chart}");
        assert_eq!(
            svg.matches("<circle").count(),
            6,
            "{chart}: one point per height"
        );
    }
    let o = spout(&["study", "yue2020", "--variant", "no-equals-sign"]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("NAME=RESULT"));
    let _ = std::fs::remove_dir_all(&dir);
}

/// A tiny coupled case: checkpoint written, a second start without
/// `--resume` refused, `--resume --duration` extends the run, and the
/// comparison runs on its result with the real reference data.
#[test]
fn a_tiny_run_checkpoints_refuses_to_clobber_and_resumes() {
    let dir = temp_dir("run");
    let case = tiny_case();
    let case_path = dir.join("case.json");
    std::fs::write(&case_path, case.to_string()).expect("write");
    let run_dir = dir.join("run");
    let reference = reference();
    let call = |extra: &[&str]| study(&case_path, &run_dir, &dir.join("out"), &reference, extra);
    let o = call(&[]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(run_dir.join("checkpoint.bin").exists());
    assert!(
        !run_dir.join("checkpoint.bin.tmp").exists(),
        "no temporary left"
    );
    let first: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(run_dir.join("result.json")).expect("result"),
    )
    .expect("json");
    assert!((first["simulated_time"].as_f64().expect("t") - 0.01).abs() < 1e-4);

    let o = call(&[]);
    assert!(
        !o.status.success(),
        "a second start must not overwrite the checkpoint"
    );
    assert!(String::from_utf8_lossy(&o.stderr).contains("--resume"));

    let o = call(&["--resume", "--duration", "0.02"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let second: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(run_dir.join("result.json")).expect("result"),
    )
    .expect("json");
    assert!((second["simulated_time"].as_f64().expect("t") - 0.02).abs() < 1e-4);
    let samples = |v: &serde_json::Value| v["averages"]["samples"].as_u64().expect("samples");
    assert!(
        samples(&second) > samples(&first),
        "the averages went on accumulating"
    );
    assert_eq!(
        second["bed_height"]["series"][3], first["bed_height"]["series"][3],
        "the extended run kept its history"
    );
    assert!(
        second["wall_layer_averages"]["samples"].as_u64() == Some(samples(&second)),
        "the slab run averages its wall layer over the same samples"
    );
    assert!(dir.join("out/summary.csv").exists());
    assert!(dir.join("out/summary_wall_layer.csv").exists());
    // The spout's centre per sample: both sessions' samples (the first
    // session's were kept on resume), six heights each, every (t, height)
    // once after the reader drops the re-recorded ones; the swing table.
    let centres = std::fs::read_to_string(run_dir.join("spout_centre.csv")).expect("centres");
    let mut keys: Vec<(i64, String)> = centres
        .lines()
        .skip(1)
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            assert_eq!(f.len(), 3, "{l}");
            let t: f64 = f[0].parse().expect("time");
            ((t * 1e6).round() as i64, f[1].to_string())
        })
        .collect();
    keys.sort();
    keys.dedup();
    let times: std::collections::BTreeSet<i64> = keys.iter().map(|k| k.0).collect();
    assert_eq!(keys.len(), 6 * times.len(), "six heights per sample");
    assert_eq!(times.first(), Some(&0), "the first session's samples kept");
    let last = *times.last().expect("samples");
    assert!(
        (last - 20_000).abs() <= 100,
        "to the extended end: {last} µs"
    );
    assert_eq!(times.len(), 11, "samples every 2 ms over 0.02 s: {times:?}");
    assert!(dir.join("out/spout_swing.csv").exists());
    // The running averages: for both layers and every height, windows from
    // the start of averaging growing to the whole window (its last row per
    // height is the whole window, relative change 0).
    let running = std::fs::read_to_string(dir.join("out/running_peak.csv")).expect("running");
    let rows: Vec<Vec<&str>> = running
        .lines()
        .skip(1)
        .map(|l| l.split(',').collect())
        .collect();
    for layer in ["depth", "wall_layer"] {
        let of_layer: Vec<_> = rows.iter().filter(|r| r[0] == layer).collect();
        assert!(of_layer.len() >= 6 * 8, "{layer}: {} rows", of_layer.len());
        let whole = of_layer
            .iter()
            .filter(|r| r[2] == samples(&second).to_string())
            .count();
        assert_eq!(whole, 6, "{layer}: one whole-window row per height");
        assert!(
            of_layer
                .iter()
                .filter(|r| r[2] == samples(&second).to_string())
                .all(|r| r[6].is_empty() || r[6].parse::<f64>() == Ok(0.0)),
            "{layer}"
        );
    }
    assert!(run_dir.join("running_profiles.csv").exists());
    assert!(
        std::fs::read_to_string(dir.join("out/running_peak.svg"))
            .expect("chart")
            .contains("<polyline")
    );

    // A variant (another drag law) starts from the settled bed the first
    // run kept, without settling; a case that settles otherwise is refused.
    let settled = run_dir.join("settled.bin");
    assert!(settled.exists(), "the settled bed is kept");
    let variant_run = |case: &serde_json::Value, name: &str| {
        let path = dir.join(format!("{name}.json"));
        std::fs::write(&path, case.to_string()).expect("write");
        study(
            &path,
            &dir.join(name),
            &dir.join(format!("{name}-out")),
            &reference,
            &["--settled-from", settled.to_str().expect("utf-8")],
        )
    };
    let mut variant = case.clone();
    variant["physics"]["drag"] = json!("di_felice");
    let o = variant_run(&variant, "variant");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let log = String::from_utf8_lossy(&o.stderr);
    assert!(log.contains("settled bed of"), "{log}");
    let v: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(dir.join("variant/result.json")).expect("result"),
    )
    .expect("json");
    assert_eq!(v["settling"]["steps"], first["settling"]["steps"]);
    assert!((v["simulated_time"].as_f64().expect("t") - 0.01).abs() < 1e-4);
    assert_ne!(v["pressure_drop"], first["pressure_drop"], "another run");
    let mut reseeded = case.clone();
    reseeded["run"]["seed"] = json!(3);
    let o = variant_run(&reseeded, "reseeded");
    assert!(!o.status.success());
    let log = String::from_utf8_lossy(&o.stderr);
    assert!(log.contains("settle differently"), "{log}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// `--stop-when-converged` refuses, before writing anything, a case without
/// averaging and a reference folder it cannot read; with both, the halves
/// are logged (at checkpoints and at the end, over the whole window), and
/// a bed that never reaches the measured heights (no peak there: not
/// converged) runs its whole duration.
#[test]
fn stopping_at_convergence_needs_averaging_and_the_measured_heights() {
    let dir = temp_dir("converged");
    let mut case = tiny_case();
    case.as_object_mut().expect("object").remove("averaging");
    let reference = reference();
    let call = |case: &serde_json::Value, reference: &Path| {
        let path = dir.join("case.json");
        std::fs::write(&path, case.to_string()).expect("write");
        study(
            &path,
            &dir.join("run"),
            &dir.join("out"),
            reference,
            &["--stop-when-converged"],
        )
    };
    let o = call(&case, &reference);
    assert!(!o.status.success());
    let log = String::from_utf8_lossy(&o.stderr);
    assert!(log.contains("needs `averaging`"), "{log}");
    case["averaging"] = json!({"start": 0.0, "cells": [6, 20]});
    let o = call(&case, &dir.join("no-such-folder"));
    assert!(!o.status.success());
    let log = String::from_utf8_lossy(&o.stderr);
    assert!(log.contains("--stop-when-converged compares"), "{log}");
    assert!(!dir.join("run").exists(), "nothing written");

    case["run"]["duration"] = json!(0.05);
    let path = dir.join("case.json");
    std::fs::write(&path, case.to_string()).expect("write");
    let o = study(
        &path,
        &dir.join("run"),
        &dir.join("out"),
        &reference,
        &["--stop-when-converged"],
    );
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let log = String::from_utf8_lossy(&o.stderr);
    let checked: Vec<u64> = log
        .lines()
        .filter_map(|l| l.strip_prefix("halves over "))
        .map(|l| {
            assert!(l.ends_with("within 10% at 0 of 6 heights"), "{l}");
            l.split(' ')
                .next()
                .expect("count")
                .parse()
                .expect("samples")
        })
        .collect();
    let result: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(dir.join("run/result.json")).expect("result"),
    )
    .expect("json");
    assert_eq!(result["status"], "completed");
    assert!((result["simulated_time"].as_f64().expect("t") - 0.05).abs() < 1e-4);
    // Checked at checkpoints (how many depends on the wall time) and at
    // the end, over the whole window.
    assert_eq!(
        checked.last().copied(),
        result["averages"]["samples"].as_u64(),
        "{log}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}
