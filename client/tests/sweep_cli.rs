//! `spout sweep` and `spout compare-beds` end to end through the binary, on
//! tiny beds (tens of particles, 0.02 s) so the whole file runs in seconds.

mod common;

use common::{read, spout, temp_dir, text, tiny_case};

use std::path::Path;
use std::process::{Command, Output};

use serde_json::{Value, json};

/// `spout sweep SWEEP --out OUT --server URL` on a blocking thread, so a
/// server in this test's runtime keeps answering it.
fn spout_sweep_on(sweep: &str, out: &Path, url: &str) -> tokio::task::JoinHandle<Output> {
    let args: Vec<String> = vec![
        "sweep".into(),
        sweep.into(),
        "--out".into(),
        out.display().to_string(),
        "--server".into(),
        url.into(),
    ];
    tokio::task::spawn_blocking(move || {
        Command::new(env!("CARGO_BIN_EXE_spout"))
            .args(&args)
            .output()
            .expect("spout runs")
    })
}

/// GET `url` and its JSON body.
async fn get_json(http: &reqwest::Client, url: String) -> Value {
    http.get(&url)
        .send()
        .await
        .unwrap_or_else(|e| panic!("GET {url}: {e}"))
        .json()
        .await
        .unwrap_or_else(|e| panic!("JSON of {url}: {e}"))
}

/// A DEM-only binary bed of 60 particles, 0.02 s sampled every 0.002 s.
fn tiny_base() -> Value {
    tiny_case(0.002)
}

fn write(dir: &Path, name: &str, value: &Value) -> String {
    let path = dir.join(name);
    std::fs::write(&path, value.to_string()).expect("write");
    path.display().to_string()
}

#[test]
fn a_tiny_density_sweep_writes_cases_runs_and_tables() {
    let dir = temp_dir("e2e");
    // The base as a path, relative to the sweep file.
    write(&dir, "base.json", &tiny_base());
    let sweep = write(
        &dir,
        "sweep.json",
        &json!({"base": "base.json", "rho_star": [1.5, 3.0], "seeds": 2}),
    );
    let out_dir = dir.join("out");
    let out = spout(&[
        "sweep",
        &sweep,
        "--out",
        out_dir.to_str().expect("utf-8"),
        "--threads",
        "1",
    ]);
    let stderr = text(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    // One progress line per finished case.
    assert_eq!(stderr.matches("] case ").count(), 4, "{stderr}");

    let csv = read(&out_dir.join("sweep.csv"));
    let lines: Vec<&str> = csv.lines().collect();
    assert_eq!(
        lines[0],
        "case,rho_star,d_star,u_star,ar,seed,status,me,me_std_err,decay_rate,r2,pressure_drop,wall_s,\
         me_fit,m_late,m_late_std"
    );
    assert_eq!(lines.len(), 5, "{csv}");
    let rows: Vec<Vec<&str>> = lines[1..].iter().map(|l| l.split(',').collect()).collect();
    let col = |name: &str| lines[0].split(',').position(|c| c == name).expect(name);
    let (rho, seed, status) = (col("rho_star"), col("seed"), col("status"));
    let got: Vec<(&str, &str, &str)> = rows.iter().map(|r| (r[rho], r[seed], r[status])).collect();
    assert_eq!(
        got,
        [
            ("1.5", "1", "completed"),
            ("1.5", "2", "completed"),
            ("3", "1", "completed"),
            ("3", "2", "completed")
        ]
    );
    // Without gas the bed barely moves: the fit does not converge and the
    // cells stay empty rather than invented.
    assert!(rows.iter().all(|r| r[col("me")].is_empty()), "{csv}");
    assert!(rows.iter().all(|r| r[col("pressure_drop")].is_empty()));

    let summary = read(&out_dir.join("sweep_summary.csv"));
    let summary_lines: Vec<&str> = summary.lines().collect();
    assert_eq!(summary_lines.len(), 3, "{summary}");
    assert!(summary_lines[0].starts_with("rho_star,d_star,u_star,ar,"));
    for name in ["n", "me_mean", "me_spread", "me_min", "me_max"] {
        assert!(summary_lines[0].split(',').any(|c| c == name), "{name}");
    }
    assert!(summary_lines[1].starts_with("1.5,1,,"), "{summary}");
    assert!(out_dir.join("sweep.svg").exists(), "one parameter varies");

    // The derived cases and their runs.
    for k in 0..4 {
        let case: Value =
            serde_json::from_str(&read(&out_dir.join(format!("cases/00{k}.json")))).expect("case");
        let result: Value =
            serde_json::from_str(&read(&out_dir.join(format!("runs/00{k}/result.json"))))
                .expect("result");
        assert_eq!(case["run"]["seed"], json!(k % 2 + 1));
        assert_eq!(result["seed"], case["run"]["seed"]);
        let rho = if k < 2 { 1500.0 } else { 3000.0 };
        assert_eq!(case["species"][1]["density"], json!(rho));
        assert_eq!(case["species"][0]["density"], json!(1000.0));
    }

    // `spout correlate` reads the header (and skips the rows without Me).
    let out = spout(&[
        "correlate",
        out_dir.join("sweep.csv").to_str().expect("utf-8"),
        "--out",
        out_dir.join("fit").to_str().expect("utf-8"),
    ]);
    let stderr = text(&out.stderr);
    assert!(stderr.contains("skipped 4 rows"), "{stderr}");
    assert!(!stderr.contains("has no column"), "{stderr}");
}

#[test]
fn an_invalid_derived_case_refuses_the_whole_sweep() {
    let dir = temp_dir("invalid");
    let sweep = write(
        &dir,
        "sweep.json",
        &json!({"base": tiny_base(), "d_star": [1.0, 5.0]}),
    );
    let out_dir = dir.join("out");
    let out = spout(&["sweep", &sweep, "--out", out_dir.to_str().expect("utf-8")]);
    assert!(!out.status.success());
    let stderr = text(&out.stderr);
    assert!(stderr.contains("case 001"), "{stderr}");
    assert!(stderr.contains("species[1].diameter"), "{stderr}");
    assert!(!out_dir.join("runs").exists(), "nothing ran");

    let bad = write(&dir, "bad.json", &json!({"base": tiny_base(), "rho": [2]}));
    let out = spout(&["sweep", &bad, "--out", out_dir.to_str().expect("utf-8")]);
    assert!(!out.status.success());
    assert!(text(&out.stderr).contains("rho"), "{}", text(&out.stderr));
}

#[test]
fn compare_beds_runs_a_spouted_and_a_fluidized_bed() {
    let dir = temp_dir("compare");
    let case = write(
        &dir,
        "case.json",
        &json!({
            "name": "cmp",
            "bed": {"width": 0.04, "height": 0.12, "depth": 0.008,
                    "inlet": {"kind": "jet", "width": 0.008}},
            "species": [
                {"name": "flotsam", "diameter": 0.002, "density": 1000.0, "count": 50},
                {"name": "jetsam", "diameter": 0.002, "density": 2000.0, "count": 50}
            ],
            "gas": {"superficial_velocity": 1.5},
            "physics": {"gas": true},
            "numerics": {"cells": [4, 10]},
            "mixing": {"cells": [2, 3], "min_particles": 5},
            "run": {"duration": 0.02, "sample_interval": 0.002}
        }),
    );
    let out_dir = dir.join("out");
    let out = spout(&[
        "compare-beds",
        &case,
        "--out",
        out_dir.to_str().expect("utf-8"),
        "--threads",
        "1",
    ]);
    assert!(out.status.success(), "{}", text(&out.stderr));
    let table = text(&out.stdout);
    assert!(
        table.contains("spouted") && table.contains("fluidized"),
        "{table}"
    );
    let csv = read(&out_dir.join("compare.csv"));
    let lines: Vec<&str> = csv.lines().collect();
    assert_eq!(lines[0], "bed,me,decay_rate,pressure_drop,status");
    assert!(lines[1].starts_with("spouted,"), "{csv}");
    assert!(lines[2].starts_with("fluidized,"), "{csv}");
    assert_eq!(lines.len(), 3);
    for line in &lines[1..] {
        assert!(line.ends_with(",completed"), "{csv}");
        let dp = line.split(',').nth(3).expect("pressure_drop");
        dp.parse::<f64>().expect("a gas run has a pressure drop");
    }
    let svg = read(&out_dir.join("compare_mixing.svg"));
    assert_eq!(svg.matches("<polyline").count(), 2, "two M(t) curves");
    // Both beds ran at the same u* (the superficial velocity converted once).
    let spouted: Value =
        serde_json::from_str(&read(&out_dir.join("spouted/result.json"))).expect("result");
    let fluidized: Value =
        serde_json::from_str(&read(&out_dir.join("fluidized/result.json"))).expect("result");
    let u = |r: &Value| r["superficial_velocity"].as_f64().expect("u");
    assert!((u(&spouted) - 1.5).abs() < 1e-9, "{}", u(&spouted));
    assert!((u(&fluidized) - 1.5).abs() < 1e-9);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_sweep_can_run_on_a_server() {
    let dir = temp_dir("server");
    let mut config = spout_server::Config::local(dir.join("spout.db"), dir.join("data"));
    config.threads_per_job = Some(1);
    let server = spout_server::start(config).await.expect("server");
    let url = server.url();
    let sweep = write(
        &dir,
        "sweep.json",
        &json!({"base": tiny_base(), "seeds": [3, 4]}),
    );
    let out_dir = dir.join("out");
    let out = spout_sweep_on(&sweep, &out_dir, &url).await.expect("join");
    server.shutdown().await;
    assert!(out.status.success(), "{}", text(&out.stderr));
    let csv = read(&out_dir.join("sweep.csv"));
    assert_eq!(csv.lines().count(), 3, "{csv}");
    assert!(
        csv.lines().nth(2).expect("row").contains(",4,completed,"),
        "{csv}"
    );
    assert!(out_dir.join("runs/001/result.json").exists());
    assert!(out_dir.join("runs/001/mixing_index.csv").exists());
    assert!(
        !out_dir.join("sweep.svg").exists(),
        "nothing varies but the seed"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_refused_submit_cancels_the_jobs_already_submitted() {
    let dir = temp_dir("refused");
    let mut config = spout_server::Config::local(dir.join("spout.db"), dir.join("data"));
    config.threads_per_job = Some(1);
    // The first run (AR 0.1, about 100 particles) is accepted, the second
    // (AR 0.4, about 400) is over the server's particle limit.
    config.max_particles = 250;
    let server = spout_server::start(config).await.expect("server");
    let url = server.url();
    let mut base = tiny_base();
    // Long enough that the first job is still running when the second is refused.
    base["run"]["duration"] = json!(50.0);
    base["run"]["sample_interval"] = json!(0.01);
    let sweep = write(&dir, "sweep.json", &json!({"base": base, "ar": [0.1, 0.4]}));
    let out = spout_sweep_on(&sweep, &dir.join("out"), &url)
        .await
        .expect("join");
    let stderr = text(&out.stderr);
    assert!(!out.status.success(), "{stderr}");
    assert!(
        stderr.contains("submitting run 2 of 2") && stderr.contains("cancelled the 1 job"),
        "{stderr}"
    );
    // The one accepted job ends cancelled, not left running.
    let http = reqwest::Client::new();
    let mut statuses = Vec::new();
    for _ in 0..300 {
        let list: Value = get_json(&http, format!("{url}/v1/jobs")).await;
        statuses = list["jobs"]
            .as_array()
            .expect("jobs")
            .iter()
            .map(|j| j["status"].as_str().unwrap_or("").to_string())
            .collect();
        if statuses.iter().all(|s| s == "cancelled") {
            break;
        }
        tokio::time::sleep(std::time::Duration::from_millis(100)).await;
    }
    server.shutdown().await;
    assert_eq!(statuses, vec!["cancelled".to_string()], "{stderr}");
}

/// The server restarts while a sweep waits on it: the sweep asks again
/// until the new server (same address, same database) answers, the
/// interrupted job is re-run, and the sweep completes. Before the retry in
/// `Api::wait`, the first refused connection ended the sweep.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_sweep_on_a_server_survives_a_server_restart() {
    let dir = temp_dir("restart");
    let mut config = spout_server::Config::local(dir.join("spout.db"), dir.join("data"));
    config.threads_per_job = Some(1);
    let server = spout_server::start(config.clone()).await.expect("server");
    let url = server.url();
    config.addr = server.addr();
    let mut base = tiny_base();
    // Long enough to be running when the server stops (seconds of wall
    // time), so the restart re-runs it.
    base["run"]["duration"] = json!(3.0);
    base["run"]["sample_interval"] = json!(0.01);
    let sweep = write(&dir, "sweep.json", &json!({"base": base, "seeds": [3]}));
    let out_dir = dir.join("out");
    let sweep_run = spout_sweep_on(&sweep, &out_dir, &url);
    // Stop the server once the sweep's job runs.
    let http = reqwest::Client::new();
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(60);
    let id = loop {
        assert!(std::time::Instant::now() < deadline, "the job never ran");
        let jobs: Value = get_json(&http, format!("{url}/v1/jobs")).await;
        let running = jobs["jobs"]
            .as_array()
            .and_then(|a| a.iter().find(|j| j["status"] == "running"))
            .and_then(|j| j["id"].as_str())
            .map(str::to_string);
        if let Some(id) = running {
            break id;
        }
        tokio::time::sleep(std::time::Duration::from_millis(20)).await;
    };
    server.shutdown().await;
    // Down for a few of the sweep's polls.
    tokio::time::sleep(std::time::Duration::from_millis(1500)).await;
    let server = spout_server::start(config)
        .await
        .expect("restart on the same address");
    let out = tokio::time::timeout(std::time::Duration::from_secs(120), sweep_run)
        .await
        .expect("the sweep ends")
        .expect("join");
    let job: Value = get_json(&http, format!("{url}/v1/jobs/{id}")).await;
    server.shutdown().await;
    assert!(out.status.success(), "{}", text(&out.stderr));
    assert!(
        text(&out.stderr).contains("does not answer"),
        "{}",
        text(&out.stderr)
    );
    assert_eq!(job["attempts"], 2, "the restart re-ran the job: {job}");
    let csv = read(&out_dir.join("sweep.csv"));
    assert!(
        csv.lines().nth(1).expect("row").contains(",completed,"),
        "{csv}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// A collection that fails for good (here the server at the sweep's
/// address came back with another, empty database, so it answers 404 for
/// the second job) ends the sweep with an error that names the jobs not
/// collected, and keeps the rows already collected in sweep.csv.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_failed_collection_keeps_the_rows_collected_before() {
    let dir = temp_dir("partial");
    let mut config = spout_server::Config::local(dir.join("spout.db"), dir.join("data"));
    config.threads_per_job = Some(1);
    // One worker: the second job starts when the first has ended.
    config.workers = 1;
    let server = spout_server::start(config.clone()).await.expect("server");
    let url = server.url();
    let mut base = tiny_base();
    // Each run takes seconds of wall time: the second is still running
    // well after the first has been collected.
    base["run"]["duration"] = json!(6.0);
    base["run"]["sample_interval"] = json!(0.01);
    let sweep = write(&dir, "sweep.json", &json!({"base": base, "seeds": [3, 4]}));
    let out_dir = dir.join("out");
    let sweep_run = spout_sweep_on(&sweep, &out_dir, &url);
    let http = reqwest::Client::new();
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(120);
    // Until the sweep has downloaded every file of the first job while the
    // second runs.
    let first_run = out_dir.join("runs/000");
    loop {
        assert!(
            std::time::Instant::now() < deadline,
            "the first job was never collected"
        );
        let jobs: Value = get_json(&http, format!("{url}/v1/jobs")).await;
        let done = jobs["jobs"].as_array().and_then(|a| {
            a.iter()
                .find(|j| j["status"] == "succeeded")
                .and_then(|j| j["id"].as_str())
                .map(str::to_string)
        });
        if let Some(id) = done {
            let listing: Value = get_json(&http, format!("{url}/v1/jobs/{id}/artifacts")).await;
            let names: Vec<&str> = listing["artifacts"]
                .as_array()
                .map(|a| a.iter().filter_map(|f| f["name"].as_str()).collect())
                .unwrap_or_default();
            if !names.is_empty() && names.iter().all(|n| first_run.join(n).exists()) {
                // The last file may still be being written: a moment more.
                tokio::time::sleep(std::time::Duration::from_millis(300)).await;
                break;
            }
        }
        tokio::time::sleep(std::time::Duration::from_millis(20)).await;
    }
    let jobs: Value = get_json(&http, format!("{url}/v1/jobs")).await;
    assert!(
        jobs["jobs"]
            .as_array()
            .is_some_and(|a| a.iter().any(|j| j["status"] == "running")),
        "the second job must still run when the server goes: {jobs}"
    );
    config.addr = server.addr();
    server.shutdown().await;
    config.db = dir.join("other.db");
    config.data_dir = dir.join("other-data");
    let other = spout_server::start(config)
        .await
        .expect("same address, new store");
    let out = tokio::time::timeout(std::time::Duration::from_secs(120), sweep_run)
        .await
        .expect("the sweep ends")
        .expect("join");
    other.shutdown().await;
    let stderr = text(&out.stderr);
    assert!(!out.status.success(), "{stderr}");
    assert!(
        stderr.contains("collecting run 2 of 2") && stderr.contains("1 run(s) collected before"),
        "{stderr}"
    );
    let csv = read(&out_dir.join("sweep.csv"));
    assert_eq!(csv.lines().count(), 2, "header and the first run: {csv}");
    assert!(
        csv.lines().nth(1).expect("row").contains(",3,completed,"),
        "{csv}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// A local sweep stopped part-way (here killed after its first case)
/// keeps the rows of the runs it finished: sweep.csv is rewritten after each.
#[test]
fn a_local_sweep_stopped_part_way_keeps_its_rows() {
    use std::io::{BufRead, BufReader};
    let dir = temp_dir("stopped");
    let mut base = tiny_base();
    base["run"]["duration"] = json!(0.5);
    write(&dir, "base.json", &base);
    let sweep = write(
        &dir,
        "sweep.json",
        &json!({"base": "base.json", "rho_star": [1.5, 2.0, 2.5, 3.0]}),
    );
    let out_dir = dir.join("out");
    let mut child = std::process::Command::new(env!("CARGO_BIN_EXE_spout"))
        .args([
            "sweep",
            &sweep,
            "--out",
            out_dir.to_str().expect("utf-8"),
            "--threads",
            "1",
        ])
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("spout sweep starts");
    let stderr = child.stderr.take().expect("stderr");
    let mut finished = 0;
    for line in BufReader::new(stderr).lines() {
        if line.expect("stderr line").contains("] case ") {
            finished += 1;
            break;
        }
    }
    assert_eq!(finished, 1, "the first case finished");
    child.kill().expect("kill");
    let _ = child.wait();
    let csv = read(&out_dir.join("sweep.csv"));
    let rows = csv.lines().count() - 1;
    assert!((1..4).contains(&rows), "{csv}");
    let _ = std::fs::remove_dir_all(&dir);
}
