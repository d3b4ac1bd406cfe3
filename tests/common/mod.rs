//! Helpers of the service integration tests (`tests/service_*.rs`): tiny
//! cases, a temp folder, an in-process server on 127.0.0.1:0, the real
//! `spout-server` binary, and an SSE reader.
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::Stdio;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::{Duration, Instant};

use futures_util::StreamExt;
use serde_json::{Value, json};
use tokio::io::{AsyncBufReadExt, BufReader};

/// Service tests share two cores: they run one at a time.
pub static SERIAL: tokio::sync::Mutex<()> = tokio::sync::Mutex::const_new(());

/// A tiny, fast case: one species of 2 mm glass in a 0.03 × 0.1 × 0.008 m bed.
pub fn tiny_case(particles: usize, duration: f64, sample_interval: f64, seed: u64) -> Value {
    json!({
        "name": format!("tiny-{seed}"),
        "bed": {"width": 0.03, "height": 0.1, "depth": 0.008},
        "species": [{"name": "glass", "diameter": 0.002, "density": 2500.0, "count": particles}],
        "physics": {"gas": false},
        "run": {"duration": duration, "sample_interval": sample_interval, "seed": seed}
    })
}

/// A folder under the system temp dir, removed on drop.
pub struct TempDir(pub PathBuf);

impl TempDir {
    pub fn new(tag: &str) -> TempDir {
        static N: AtomicUsize = AtomicUsize::new(0);
        let nanos = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.subsec_nanos())
            .unwrap_or(0);
        let dir = std::env::temp_dir().join(format!(
            "spout-{tag}-{}-{}-{nanos}",
            std::process::id(),
            N.fetch_add(1, Ordering::SeqCst)
        ));
        std::fs::create_dir_all(&dir).expect("creating a temp dir");
        TempDir(dir)
    }

    pub fn path(&self) -> &Path {
        &self.0
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// An in-process server with its own temp database.
pub struct Local {
    pub server: Option<spout_server::Server>,
    pub url: String,
    pub dir: TempDir,
    pub http: reqwest::Client,
}

impl Local {
    pub async fn start(configure: impl FnOnce(&mut spout_server::Config)) -> Local {
        let dir = TempDir::new("svc");
        let mut config =
            spout_server::Config::local(dir.path().join("spout.db"), dir.path().join("data"));
        config.threads_per_job = Some(1);
        configure(&mut config);
        let server = spout_server::start(config).await.expect("server starts");
        let url = server.url();
        Local {
            server: Some(server),
            url,
            dir,
            http: reqwest::Client::new(),
        }
    }

    pub async fn stop(mut self) {
        if let Some(server) = self.server.take() {
            server.shutdown().await;
        }
    }
}

/// GET → (status, JSON body or Null).
pub async fn get(http: &reqwest::Client, url: &str) -> (u16, Value) {
    let response = http.get(url).send().await.expect("GET answers");
    let status = response.status().as_u16();
    let text = response.text().await.unwrap_or_default();
    (status, serde_json::from_str(&text).unwrap_or(Value::Null))
}

/// POST a JSON value → (status, JSON body).
pub async fn post_json(http: &reqwest::Client, url: &str, body: &Value) -> (u16, Value) {
    post_raw(http, url, body.to_string().into_bytes()).await
}

/// POST raw bytes as application/json → (status, JSON body).
pub async fn post_raw(http: &reqwest::Client, url: &str, body: Vec<u8>) -> (u16, Value) {
    let response = http
        .post(url)
        .header("content-type", "application/json")
        .body(body)
        .send()
        .await
        .expect("POST answers");
    let status = response.status().as_u16();
    let text = response.text().await.unwrap_or_default();
    (status, serde_json::from_str(&text).unwrap_or(Value::Null))
}

/// Submits a case; returns the job id (asserts 201).
pub async fn submit(http: &reqwest::Client, base: &str, case: &Value) -> String {
    let (status, body) = post_json(http, &format!("{base}/v1/jobs"), case).await;
    assert_eq!(status, 201, "submit: {body}");
    assert_eq!(body["status"], "queued");
    body["id"].as_str().expect("job id").to_string()
}

/// Polls the job until `done(job)` holds; returns the job.
pub async fn wait_for(
    http: &reqwest::Client,
    base: &str,
    id: &str,
    timeout: Duration,
    done: impl Fn(&Value) -> bool,
) -> Value {
    let started = Instant::now();
    loop {
        let (status, job) = get(http, &format!("{base}/v1/jobs/{id}")).await;
        assert_eq!(status, 200, "{job}");
        if done(&job) {
            return job;
        }
        assert!(
            started.elapsed() < timeout,
            "job {id} did not get there within {timeout:?}: {job}"
        );
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

/// One received SSE event.
#[derive(Debug, Clone, PartialEq)]
pub struct Sse {
    pub id: i64,
    pub event: String,
    pub data: Value,
}

/// Reads the job's SSE stream (after `last_event_id`) until it closes, or
/// until `stop_after(events so far)` is true. Panics after `timeout`.
pub async fn read_events(
    http: &reqwest::Client,
    base: &str,
    id: &str,
    last_event_id: Option<i64>,
    timeout: Duration,
    stop_after: impl Fn(&[Sse]) -> bool,
) -> (Vec<Sse>, bool) {
    let mut request = http.get(format!("{base}/v1/jobs/{id}/events"));
    if let Some(last) = last_event_id {
        request = request.header("Last-Event-ID", last.to_string());
    }
    let response = request.send().await.expect("events answers");
    assert_eq!(response.status().as_u16(), 200);
    let content_type = response
        .headers()
        .get("content-type")
        .and_then(|v| v.to_str().ok())
        .unwrap_or("")
        .to_string();
    assert!(
        content_type.starts_with("text/event-stream"),
        "{content_type}"
    );
    let mut stream = eventsource_stream::EventStream::new(response.bytes_stream());
    let mut out = Vec::new();
    let deadline = tokio::time::Instant::now() + timeout;
    loop {
        let next = tokio::time::timeout_at(deadline, stream.next())
            .await
            .unwrap_or_else(|_| panic!("SSE of {id} did not end within {timeout:?}: {out:?}"));
        match next {
            None => return (out, true),
            Some(Err(_)) => return (out, false),
            Some(Ok(event)) => {
                out.push(Sse {
                    id: event.id.parse().expect("numeric event id"),
                    event: event.event,
                    data: serde_json::from_str(&event.data).expect("JSON event data"),
                });
                if stop_after(&out) {
                    return (out, false);
                }
            }
        }
    }
}

/// The `spout-server` binary next to this test executable
/// (`target/<profile>/spout-server`; `cargo test --workspace` builds it).
pub fn server_binary() -> PathBuf {
    let exe = std::env::current_exe().expect("test executable path");
    let profile_dir = exe
        .parent()
        .and_then(Path::parent)
        .expect("target/<profile>/deps");
    let bin = profile_dir.join(format!("spout-server{}", std::env::consts::EXE_SUFFIX));
    assert!(
        bin.exists(),
        "{} not found: run `cargo test --workspace` (or `cargo build -p spout-server`) first",
        bin.display()
    );
    bin
}

/// A `spout-server` process.
pub struct Process {
    pub child: tokio::process::Child,
    pub url: String,
}

impl Process {
    /// Starts the binary on 127.0.0.1:0 with `db` and `data`; waits for its
    /// "listening on" line.
    pub async fn start(db: &Path, data: &Path, extra: &[&str]) -> Process {
        let mut child = tokio::process::Command::new(server_binary())
            .arg("--addr")
            .arg("127.0.0.1:0")
            .arg("--db")
            .arg(db)
            .arg("--data-dir")
            .arg(data)
            .args(extra)
            .env("RUST_LOG", "warn")
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .kill_on_drop(true)
            .spawn()
            .expect("spawning spout-server");
        let stdout = child.stdout.take().expect("stdout");
        let mut lines = BufReader::new(stdout).lines();
        let line = tokio::time::timeout(Duration::from_secs(30), lines.next_line())
            .await
            .expect("spout-server prints its address")
            .expect("reading stdout")
            .expect("a line");
        let url = line
            .rsplit(' ')
            .next()
            .expect("listening on URL")
            .to_string();
        assert!(url.starts_with("http://127.0.0.1:"), "{line}");
        Process { child, url }
    }
}
