//! The `spout` binary's server commands against an in-process spout-server
//! on 127.0.0.1:0 with a temp database.

mod common;

use common::{temp_dir, text};

use std::path::Path;
use std::process::{Command, Output};

use serde_json::{Value, json};

async fn spout(server: &str, args: &[&str]) -> Output {
    let server = server.to_string();
    let args: Vec<String> = args.iter().map(|s| s.to_string()).collect();
    tokio::task::spawn_blocking(move || {
        Command::new(env!("CARGO_BIN_EXE_spout"))
            .args(&args)
            .env("SPOUT_SERVER", server)
            .output()
            .expect("spout runs")
    })
    .await
    .expect("join")
}

fn write_case(dir: &Path, name: &str, case: &Value) -> String {
    let path = dir.join(name);
    std::fs::write(&path, case.to_string()).expect("write case");
    path.display().to_string()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn submit_watch_status_list_result_cancel_through_the_cli() {
    let dir = temp_dir("remote");
    let mut config = spout_server::Config::local(dir.join("spout.db"), dir.join("data"));
    config.threads_per_job = Some(1);
    let server = spout_server::start(config).await.expect("server");
    let url = server.url();
    let case = json!({
        "name": "cli",
        "bed": {"width": 0.03, "height": 0.1, "depth": 0.008},
        "species": [{"name": "glass", "diameter": 0.002, "density": 2500.0, "count": 150}],
        "physics": {"gas": false},
        "run": {"duration": 0.02, "sample_interval": 0.01, "seed": 9}
    });
    let good = write_case(&dir, "good.json", &case);

    let out = spout(&url, &["submit", &good, "--watch"]).await;
    assert!(out.status.success(), "{}", text(&out.stderr));
    let id = text(&out.stdout).trim().to_string();
    assert_eq!(id.len(), 36, "the id on stdout: {id:?}");
    assert!(text(&out.stderr).contains("succeeded"));

    let out = spout(&url, &["status", &id, "--json"]).await;
    assert!(out.status.success(), "{}", text(&out.stderr));
    let job: Value = serde_json::from_slice(&out.stdout).expect("status JSON");
    assert_eq!(job["status"], "succeeded");
    let out = spout(&url, &["status", &id]).await;
    assert!(text(&out.stdout).contains("succeeded"));

    let out = spout(&url, &["list"]).await;
    assert!(out.status.success());
    assert!(text(&out.stdout).contains(&id));
    let out = spout(&url, &["list", "--status", "running", "--json"]).await;
    let listing: Value = serde_json::from_slice(&out.stdout).expect("list JSON");
    assert_eq!(listing["jobs"], json!([]));

    let result_dir = dir.join("result");
    let out = spout(
        &url,
        &["result", &id, "--out", &result_dir.display().to_string()],
    )
    .await;
    assert!(out.status.success(), "{}", text(&out.stderr));
    for name in [
        "result.json",
        "particles_final.csv",
        "particles_final.vtk",
        "bed_height.csv",
        "bed_height.svg",
    ] {
        assert!(result_dir.join(name).is_file(), "{name} downloaded");
    }
    let served = reqwest::get(format!("{url}/v1/jobs/{id}/result"))
        .await
        .expect("GET result")
        .text()
        .await
        .expect("text");
    let written = std::fs::read_to_string(result_dir.join("result.json")).expect("read");
    assert_eq!(written, served);

    let out = spout(&url, &["cancel", &id]).await;
    assert!(!out.status.success());
    assert!(
        text(&out.stderr).contains("already_finished"),
        "{}",
        text(&out.stderr)
    );

    let mut bad = case.clone();
    bad["species"][0]["diameter"] = json!(-1.0);
    let bad = write_case(&dir, "bad.json", &bad);
    let out = spout(&url, &["submit", &bad]).await;
    assert!(!out.status.success());
    assert!(
        text(&out.stderr).contains("species[0].diameter"),
        "{}",
        text(&out.stderr)
    );

    let out = spout(&url, &["status", "no-such-job"]).await;
    assert!(!out.status.success());
    assert!(text(&out.stderr).contains("unknown_job"));

    let out = spout("http://127.0.0.1:9", &["list"]).await;
    assert!(!out.status.success());
    assert!(
        text(&out.stderr).contains("is it running?"),
        "{}",
        text(&out.stderr)
    );

    server.shutdown().await;
    let _ = std::fs::remove_dir_all(&dir);
}

/// `spout watch` survives a server restart: the stream drops, the job goes
/// back to the queue, the new server on the same address runs it again, and
/// the watcher reconnects (Last-Event-ID) and exits 0 on `succeeded`.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn watch_reconnects_across_a_server_restart() {
    let dir = temp_dir("watch");
    let mut config = spout_server::Config::local(dir.join("spout.db"), dir.join("data"));
    config.threads_per_job = Some(1);
    let server = spout_server::start(config.clone()).await.expect("server");
    let url = server.url();
    config.addr = server.addr();
    let case = json!({
        "name": "watch",
        "bed": {"width": 0.03, "height": 0.1, "depth": 0.008},
        "species": [{"name": "glass", "diameter": 0.002, "density": 2500.0, "count": 150}],
        "physics": {"gas": false},
        "run": {"duration": 0.3, "sample_interval": 0.01, "seed": 5}
    });
    let http = reqwest::Client::new();
    let job: Value = http
        .post(format!("{url}/v1/jobs"))
        .json(&case)
        .send()
        .await
        .expect("submit")
        .json()
        .await
        .expect("job");
    let id = job["id"].as_str().expect("id").to_string();
    let watcher = {
        let url = url.clone();
        let id = id.clone();
        tokio::spawn(async move { spout(&url, &["watch", &id]).await })
    };
    // Restart once the job runs and has progress.
    loop {
        let job: Value = http
            .get(format!("{url}/v1/jobs/{id}"))
            .send()
            .await
            .expect("get")
            .json()
            .await
            .expect("job");
        if job["progress"].is_object() {
            break;
        }
        tokio::time::sleep(std::time::Duration::from_millis(20)).await;
    }
    server.shutdown().await;
    tokio::time::sleep(std::time::Duration::from_millis(300)).await;
    let server = spout_server::start(config)
        .await
        .expect("restart on the same address");
    let out = tokio::time::timeout(std::time::Duration::from_secs(60), watcher)
        .await
        .expect("watch ends")
        .expect("join");
    assert!(out.status.success(), "{}", text(&out.stderr));
    assert!(
        text(&out.stderr).contains("succeeded"),
        "{}",
        text(&out.stderr)
    );
    let job: Value = http
        .get(format!("{url}/v1/jobs/{id}"))
        .send()
        .await
        .expect("get")
        .json()
        .await
        .expect("job");
    assert_eq!(job["status"], "succeeded");
    assert_eq!(job["attempts"], 2, "the restart re-ran the job");
    server.shutdown().await;
    let _ = std::fs::remove_dir_all(&dir);
}

/// Ctrl-C (SIGINT) during `spout demo`: the demo's job is cancelled and the
/// local server stopped cleanly, so the next demo does not first rerun it.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn ctrl_c_during_demo_cancels_its_job() {
    use std::io::{BufRead, BufReader};
    let dir = temp_dir("demo-int");
    let case = json!({
        "name": "long",
        "bed": {"width": 0.03, "height": 0.1, "depth": 0.008},
        "species": [{"name": "glass", "diameter": 0.002, "density": 2500.0, "count": 150}],
        "physics": {"gas": false},
        "run": {"duration": 50.0, "sample_interval": 0.05, "seed": 3}
    });
    let case = write_case(&dir, "long.json", &case);
    let db = dir.join("spout.db");
    let (db_arg, data, out) = (
        db.display().to_string(),
        dir.join("data").display().to_string(),
        dir.join("out").display().to_string(),
    );
    let mut child = Command::new(env!("CARGO_BIN_EXE_spout"))
        .args([
            "demo",
            "--db",
            &db_arg,
            "--data-dir",
            &data,
            "--out",
            &out,
            "--case",
            &case,
        ])
        .stderr(std::process::Stdio::piped())
        .stdout(std::process::Stdio::null())
        .spawn()
        .expect("spout demo starts");
    let stderr = child.stderr.take().expect("stderr");
    let (id, rest) = tokio::task::spawn_blocking(move || {
        let mut lines = BufReader::new(stderr).lines();
        let mut id = None;
        for line in lines.by_ref() {
            let line = line.expect("stderr line");
            if let Some((_, after)) = line.split_once(" as job ") {
                id = Some(after.trim().to_string());
            }
            if line.starts_with("running (attempt 1)") {
                break;
            }
        }
        (id, lines)
    })
    .await
    .expect("join");
    let id = id.expect("the demo names its job");
    let pid = child.id().to_string();
    let killed = Command::new("kill")
        .args(["-INT", &pid])
        .status()
        .expect("kill");
    assert!(killed.success());
    let (status, tail) = tokio::task::spawn_blocking(move || {
        let tail: Vec<String> = rest.map_while(Result::ok).collect();
        (child.wait().expect("wait"), tail.join("\n"))
    })
    .await
    .expect("join");
    assert!(!status.success(), "an interrupted demo exits non-zero");
    assert!(tail.contains(&format!("cancelling job {id}")), "{tail}");
    let store = spout_server::store::Store::open(&db).await.expect("store");
    let job = store.get(&id).await.expect("get").expect("the job");
    assert_eq!(
        job.status,
        spout_server::store::JobStatus::Cancelled,
        "{tail}"
    );
    store.close().await;
    let _ = std::fs::remove_dir_all(&dir);
}
