//! The `spout` commands that talk to a Spout server (see docs/service.md):
//! submit, watch, status, list, cancel, result, and demo (which starts a
//! local server in-process first).

use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::{Context, Result, bail};
use clap::{Args, Subcommand};
use futures_util::StreamExt;
use indicatif::{ProgressBar, ProgressStyle};
use serde_json::Value;

/// The demo case, compiled in so `spout demo` works from any folder.
const DEMO_CASE: &str = include_str!("../../examples/demo.json");

/// Which server to talk to.
#[derive(Debug, Clone, Args)]
pub struct ServerArg {
    /// Base URL of the Spout server.
    #[arg(
        long = "server",
        env = "SPOUT_SERVER",
        default_value = "http://127.0.0.1:8080"
    )]
    pub url: String,
}

#[derive(Debug, Subcommand)]
pub enum RemoteCommand {
    /// Submit a case to the server; prints the job id (and follows it with --watch).
    Submit {
        /// Case file (JSON, case format v1).
        case: PathBuf,
        /// Follow the job's progress until it ends.
        #[arg(long)]
        watch: bool,
        #[command(flatten)]
        server: ServerArg,
    },
    /// Follow a job's progress live (SSE; reconnects where it left off).
    Watch {
        /// Job id.
        id: String,
        #[command(flatten)]
        server: ServerArg,
    },
    /// Show a job: status, times, latest progress, error.
    Status {
        /// Job id.
        id: String,
        /// Print the server's JSON instead.
        #[arg(long)]
        json: bool,
        #[command(flatten)]
        server: ServerArg,
    },
    /// List jobs, newest first.
    List {
        /// Only jobs of this status (queued, running, succeeded, failed, cancelled).
        #[arg(long)]
        status: Option<String>,
        /// At most this many jobs.
        #[arg(long, default_value_t = 50)]
        limit: u32,
        /// Print the server's JSON instead.
        #[arg(long)]
        json: bool,
        #[command(flatten)]
        server: ServerArg,
    },
    /// Cancel a queued or running job.
    Cancel {
        /// Job id.
        id: String,
        #[command(flatten)]
        server: ServerArg,
    },
    /// Download a finished job's result.json, CSVs, VTK snapshot and charts.
    Result {
        /// Job id.
        id: String,
        /// Output folder (created if missing).
        #[arg(long, default_value = "out")]
        out: PathBuf,
        #[command(flatten)]
        server: ServerArg,
    },
    /// The main job end to end: start a local server, submit examples/demo.json,
    /// show live progress and write the results and charts.
    Demo {
        /// SQLite database of the local server.
        #[arg(long, default_value = "spout.db")]
        db: PathBuf,
        /// Artifact folder of the local server.
        #[arg(long, default_value = "spout-data")]
        data_dir: PathBuf,
        /// Where the results and charts go.
        #[arg(long, default_value = "demo-out")]
        out: PathBuf,
        /// Another case instead of the built-in demo.
        #[arg(long)]
        case: Option<PathBuf>,
    },
}

/// Runs a server command on its own async runtime.
pub fn run(command: RemoteCommand) -> Result<()> {
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .context("starting the async runtime")?;
    runtime.block_on(dispatch(command))
}

async fn dispatch(command: RemoteCommand) -> Result<()> {
    match command {
        RemoteCommand::Submit {
            case,
            watch,
            server,
        } => {
            let api = Api::new(&server.url)?;
            let text = std::fs::read_to_string(&case)
                .with_context(|| format!("reading {}", case.display()))?;
            let job = api.submit(text).await?;
            let id = str_of(&job, "id").to_string();
            println!("{id}");
            eprintln!(
                "submitted {} as job {id} ({}/v1/jobs/{id})",
                case.display(),
                api.base
            );
            if watch {
                let status = api.watch(&id).await?;
                finish_line(&id, &status)?;
            }
            Ok(())
        }
        RemoteCommand::Watch { id, server } => {
            let api = Api::new(&server.url)?;
            let status = api.watch(&id).await?;
            finish_line(&id, &status)
        }
        RemoteCommand::Status { id, json, server } => {
            let api = Api::new(&server.url)?;
            let job = api.get_json(&format!("/v1/jobs/{id}")).await?;
            if json {
                println!("{}", serde_json::to_string_pretty(&job)?);
            } else {
                print_job(&job);
            }
            Ok(())
        }
        RemoteCommand::List {
            status,
            limit,
            json,
            server,
        } => {
            let api = Api::new(&server.url)?;
            let mut path = format!("/v1/jobs?limit={limit}");
            if let Some(status) = status {
                path.push_str(&format!("&status={status}"));
            }
            let listing = api.get_json(&path).await?;
            if json {
                println!("{}", serde_json::to_string_pretty(&listing)?);
                return Ok(());
            }
            let jobs = listing["jobs"].as_array().cloned().unwrap_or_default();
            println!(
                "{:<36}  {:<9}  {:>9}  {:>7}  {:<24}  name",
                "id", "status", "particles", "done", "created"
            );
            for job in &jobs {
                let done = job["progress"]["fraction"]
                    .as_f64()
                    .map(|f| format!("{:.0}%", 100.0 * f))
                    .unwrap_or_else(|| "-".into());
                println!(
                    "{:<36}  {:<9}  {:>9}  {:>7}  {:<24}  {}",
                    str_of(job, "id"),
                    str_of(job, "status"),
                    job["particles"].to_string(),
                    done,
                    str_of(job, "created_at"),
                    str_of(job, "name")
                );
            }
            let unreadable = listing["unreadable"]
                .as_array()
                .cloned()
                .unwrap_or_default();
            for row in &unreadable {
                eprintln!(
                    "job {}: its stored row cannot be read ({})",
                    str_of(row, "id"),
                    str_of(row, "error")
                );
            }
            if jobs.is_empty() && unreadable.is_empty() {
                eprintln!("no jobs");
            }
            Ok(())
        }
        RemoteCommand::Cancel { id, server } => {
            let api = Api::new(&server.url)?;
            let job = api.cancel(&id).await?;
            if str_of(&job, "status") == "cancelled" {
                println!("job {id} cancelled");
            } else {
                println!("job {id}: cancel requested; it stops at the solver's next check");
            }
            Ok(())
        }
        RemoteCommand::Result { id, out, server } => {
            let api = Api::new(&server.url)?;
            let written = api.download(&id, &out).await?;
            for path in written {
                println!("{}", path.display());
            }
            Ok(())
        }
        RemoteCommand::Demo {
            db,
            data_dir,
            out,
            case,
        } => demo(db, data_dir, out, case).await,
    }
}

fn finish_line(id: &str, status: &str) -> Result<()> {
    match status {
        "succeeded" => {
            eprintln!("job {id} succeeded: `spout result {id} --out DIR` downloads it");
            Ok(())
        }
        other => bail!("job {id} ended {other}"),
    }
}

pub(crate) fn str_of<'a>(value: &'a Value, key: &str) -> &'a str {
    value.get(key).and_then(Value::as_str).unwrap_or("-")
}

fn print_job(job: &Value) {
    println!("job       {}", str_of(job, "id"));
    println!("name      {}", str_of(job, "name"));
    println!("status    {}", str_of(job, "status"));
    println!("particles {}", job["particles"]);
    println!("created   {}", str_of(job, "created_at"));
    println!("started   {}", str_of(job, "started_at"));
    println!("finished  {}", str_of(job, "finished_at"));
    println!("attempts  {}", job["attempts"]);
    if job["progress"].is_object() {
        println!("progress  {}", progress_text(&job["progress"]));
    }
    if job["error"].is_object() {
        println!(
            "error     {}: {}",
            str_of(&job["error"], "code"),
            str_of(&job["error"], "message")
        );
    }
}

/// One line of progress: sim time, mixing index, pressure drop, bed height.
fn progress_text(p: &Value) -> String {
    let number = |key: &str, digits: usize| {
        p[key]
            .as_f64()
            .map(|v| format!("{v:.digits$}"))
            .unwrap_or_else(|| "n/a".into())
    };
    format!(
        "t = {} s  M = {}  Δp = {} Pa  bed {} m",
        number("t", 3),
        number("mixing_index", 3),
        number("pressure_drop", 1),
        number("bed_height", 4)
    )
}

/// A client of one server.
pub(crate) struct Api {
    pub(crate) base: String,
    http: reqwest::Client,
    /// For [`Api::get_patiently`]: a stall limit instead of a total one.
    patient: reqwest::Client,
    /// Whether the server has answered this client at all: until it has,
    /// an unreachable server is more likely a wrong `--server` than a
    /// restart, and [`Api::get_patiently`] gives up after
    /// [`FIRST_CONTACT_FOR`] instead of [`UNREACHABLE_FOR`].
    answered: std::sync::atomic::AtomicBool,
    /// How [`Api::watch`] reconnects.
    watch_patience: WatchPatience,
}

impl Api {
    pub(crate) fn new(url: &str) -> Result<Api> {
        let base = url.trim_end_matches('/').to_string();
        if !base.starts_with("http://") {
            bail!("--server must be an http:// URL (this client speaks plain HTTP), got {url:?}");
        }
        let http = reqwest::Client::builder()
            .connect_timeout(Duration::from_secs(5))
            .build()
            .context("building the HTTP client")?;
        // No limit on a whole download (a large VTK file over a slow link
        // takes its time), only on a stall between reads.
        let patient = reqwest::Client::builder()
            .connect_timeout(Duration::from_secs(5))
            .read_timeout(STALL_TIMEOUT)
            .build()
            .context("building the HTTP client")?;
        Ok(Api {
            base,
            http,
            patient,
            answered: std::sync::atomic::AtomicBool::new(false),
            watch_patience: WATCH_PATIENCE,
        })
    }

    /// A non-2xx answer as an error naming the server's code and field.
    async fn check(&self, response: reqwest::Response) -> Result<reqwest::Response> {
        self.answered
            .store(true, std::sync::atomic::Ordering::Relaxed);
        let status = response.status();
        if status.is_success() {
            return Ok(response);
        }
        let text = response.text().await.unwrap_or_default();
        let body: Value = serde_json::from_str(&text).unwrap_or(Value::Null);
        let error = &body["error"];
        if error.is_object() {
            let field = error["field"]
                .as_str()
                .map(|f| format!(" (field {f})"))
                .unwrap_or_default();
            let details = error["details"].as_array().filter(|d| d.len() > 1);
            let mut message = match details {
                Some(_) => format!("server answered {status}: {}:", str_of(error, "code")),
                None => format!(
                    "server answered {status}: {}{field}: {}",
                    str_of(error, "code"),
                    str_of(error, "message")
                ),
            };
            for d in details.into_iter().flatten() {
                message.push_str(&format!(
                    "\n  {}: {}",
                    str_of(d, "field"),
                    str_of(d, "message")
                ));
            }
            bail!(message)
        }
        bail!("server answered {status}: {text}")
    }

    async fn send(&self, request: reqwest::RequestBuilder) -> Result<reqwest::Response> {
        let response = request.send().await.with_context(|| {
            format!(
                "reaching the Spout server at {} (is it running?)",
                self.base
            )
        })?;
        self.check(response).await
    }

    pub(crate) async fn get_json(&self, path: &str) -> Result<Value> {
        let response = self
            .send(self.http.get(format!("{}{path}", self.base)))
            .await?;
        response.json().await.context("reading the server's JSON")
    }

    async fn post_empty(&self, path: &str) -> Result<Value> {
        let response = self
            .send(self.http.post(format!("{}{path}", self.base)))
            .await?;
        response.json().await.context("reading the server's JSON")
    }

    /// Asks the server to cancel job `id`; returns the job's JSON.
    pub(crate) async fn cancel(&self, id: &str) -> Result<Value> {
        self.post_empty(&format!("/v1/jobs/{id}/cancel")).await
    }

    pub(crate) async fn submit(&self, case_text: String) -> Result<Value> {
        let request = self
            .http
            .post(format!("{}/v1/jobs", self.base))
            .header("content-type", "application/json")
            .body(case_text);
        let response = self.send(request).await?;
        response.json().await.context("reading the server's JSON")
    }

    /// Follows a job's events with a progress bar until its terminal status;
    /// reconnects with Last-Event-ID when the connection drops, stalls (no
    /// byte, not even the server's keep-alive, for `silence`) or a gateway
    /// answers 502–504 (a restart behind a proxy), up to `attempts` times in
    /// a row without an event or a long-lived stream between. Returns the
    /// terminal status. Without a terminal on stderr, the notices are plain
    /// lines there.
    async fn watch(&self, id: &str) -> Result<String> {
        let patience = self.watch_patience;
        let tty = std::io::stderr().is_terminal();
        // Without a terminal: one line per tenth of the run instead of a bar.
        let mut printed_tenth = -1i64;
        let bar = if tty {
            ProgressBar::new(1000)
        } else {
            ProgressBar::hidden()
        };
        bar.set_style(
            ProgressStyle::with_template(
                "{spinner} [{elapsed_precise}] {bar:30} {percent:>3}% {msg}",
            )
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
        );
        bar.enable_steady_tick(Duration::from_millis(200));
        // A line that must be seen: above the bar, or on stderr (a hidden
        // bar prints nothing).
        let say = |line: String| {
            if tty {
                bar.println(line);
            } else {
                eprintln!("{line}");
            }
        };
        let started = std::time::Instant::now();
        let mut last_id: Option<String> = None;
        let mut failures = 0u32;
        let mut problem = String::new();
        let outcome = loop {
            if failures > 0 {
                if failures > patience.attempts {
                    break Err(anyhow::anyhow!(
                        "lost the job's event stream {} times in a row at {} (last: {problem})",
                        patience.attempts,
                        self.base
                    ));
                }
                if failures == 1 {
                    say(format!("connection lost ({problem}); reconnecting"));
                }
                bar.set_message(format!("reconnecting ({problem})"));
                tokio::time::sleep(patience.pause).await;
            }
            let mut request = self.http.get(format!("{}/v1/jobs/{id}/events", self.base));
            if let Some(last) = &last_id {
                request = request.header("Last-Event-ID", last.as_str());
            }
            let response = match request.send().await {
                // A gateway between us and a restarting server: ask again. Any
                // other error status (a 500 of the server itself) is final.
                Ok(response) if matches!(response.status().as_u16(), 502..=504) => {
                    self.answered
                        .store(true, std::sync::atomic::Ordering::Relaxed);
                    problem = format!("the server answered {}", response.status());
                    failures += 1;
                    continue;
                }
                Ok(response) => self.check(response).await?,
                Err(e) => {
                    let answered = self.answered.load(std::sync::atomic::Ordering::Relaxed);
                    if !answered && started.elapsed() >= FIRST_CONTACT_FOR {
                        break Err(anyhow::Error::new(e).context(format!(
                            "the Spout server at {} never answered (is it running, and is \
                             --server right?)",
                            self.base
                        )));
                    }
                    problem = e.to_string();
                    failures += 1;
                    continue;
                }
            };
            let connected = std::time::Instant::now();
            let body = stall_limited(Box::pin(response.bytes_stream()), patience.silence);
            let mut events = Box::pin(eventsource_stream::EventStream::new(body));
            let mut terminal = None;
            problem = "the stream ended before the job did".to_string();
            while let Some(event) = events.next().await {
                let event = match event {
                    Ok(event) => event,
                    Err(e) => {
                        problem = e.to_string();
                        break;
                    }
                };
                failures = 0;
                if !event.id.is_empty() {
                    last_id = Some(event.id.clone());
                }
                let data: Value = serde_json::from_str(&event.data).unwrap_or(Value::Null);
                match event.event.as_str() {
                    "progress" => {
                        let fraction = data["fraction"].as_f64().unwrap_or(0.0).clamp(0.0, 1.0);
                        bar.set_position((fraction * 1000.0).round() as u64);
                        bar.set_message(progress_text(&data));
                        let tenth = (fraction * 10.0).floor() as i64;
                        if !tty && tenth > printed_tenth {
                            printed_tenth = tenth;
                            eprintln!("{:>3.0}%  {}", 100.0 * fraction, progress_text(&data));
                        }
                    }
                    "status" => {
                        let status = str_of(&data, "status").to_string();
                        match status.as_str() {
                            "queued" => match data["reason"].as_str() {
                                Some(reason) => say(format!("re-queued: {reason}")),
                                None => bar.set_message("queued"),
                            },
                            "running" => {
                                printed_tenth = -1;
                                let line = format!(
                                    "running (attempt {}): placing and settling the bed",
                                    data["attempt"]
                                );
                                if !tty {
                                    eprintln!("{line}");
                                }
                                bar.set_position(0);
                                bar.set_message(line);
                            }
                            _ => {
                                if let Some(error) = data["error"].as_object() {
                                    say(format!(
                                        "error: {}: {}",
                                        error.get("code").and_then(Value::as_str).unwrap_or("-"),
                                        error.get("message").and_then(Value::as_str).unwrap_or("-")
                                    ));
                                }
                                terminal = Some(status);
                            }
                        }
                    }
                    _ => {}
                }
                if terminal.is_some() {
                    break;
                }
            }
            if let Some(status) = terminal {
                break Ok(status);
            }
            // A stream that stayed open a while (a quiet job: queued, or
            // settling a big bed) before a proxy or the server closed it is
            // not a failing server.
            if connected.elapsed() >= patience.lived {
                failures = 0;
            }
            failures += 1;
        };
        bar.finish_and_clear();
        outcome
    }

    /// GET `path` (e.g. `/v1/jobs/ID`), patiently: a server that cannot be
    /// reached, or drops a response or stalls it (no byte for
    /// `STALL_TIMEOUT`), is asked again every `RETRY` for up to `UNREACHABLE_FOR`
    /// after the first failure
    /// (a restart or a network blip must not end a long sweep or lose its
    /// results; one line on stderr says so); an answer with an error status
    /// ends at once. Returns the body.
    pub(crate) async fn get_patiently(&self, path: &str) -> Result<Vec<u8>> {
        let url = format!("{}{path}", self.base);
        let mut unreachable_since: Option<std::time::Instant> = None;
        loop {
            let answer = match self.patient.get(&url).send().await {
                Ok(response) => self.check(response).await?.bytes().await,
                Err(e) => Err(e),
            };
            let e = match answer {
                Ok(body) => return Ok(body.to_vec()),
                Err(e) => e,
            };
            let patience = if self.answered.load(std::sync::atomic::Ordering::Relaxed) {
                UNREACHABLE_FOR
            } else {
                FIRST_CONTACT_FOR
            };
            let since = *unreachable_since.get_or_insert_with(|| {
                eprintln!(
                    "the Spout server at {} does not answer ({e}); asking again for up to {} s",
                    self.base,
                    patience.as_secs()
                );
                std::time::Instant::now()
            });
            if since.elapsed() >= patience {
                let hint = if patience == FIRST_CONTACT_FOR {
                    " (it never answered: is it running, and is --server right?)"
                } else {
                    ""
                };
                return Err(anyhow::Error::new(e).context(format!(
                    "the Spout server at {} stayed unreachable for {} s (GET {path}){hint}",
                    self.base,
                    patience.as_secs()
                )));
            }
            tokio::time::sleep(RETRY).await;
        }
    }

    /// Polls a job (twice a second, quietly) until it ends; returns the
    /// job's JSON at its terminal status (`succeeded`, `failed` or
    /// `cancelled`). Each poll is [`Api::get_patiently`].
    pub(crate) async fn wait(&self, id: &str) -> Result<Value> {
        const POLL: Duration = Duration::from_millis(500);
        loop {
            let body = self.get_patiently(&format!("/v1/jobs/{id}")).await?;
            let job: Value = serde_json::from_slice(&body).context("reading the server's JSON")?;
            if matches!(str_of(&job, "status"), "succeeded" | "failed" | "cancelled") {
                return Ok(job);
            }
            tokio::time::sleep(POLL).await;
        }
    }

    /// Downloads result.json and every artifact into `out`, each request
    /// [`Api::get_patiently`]. Each file is written under a temporary name
    /// and renamed into place, and result.json comes last: a folder with a
    /// result.json holds the whole set, and no file is ever half-written
    /// under its own name.
    pub(crate) async fn download(&self, id: &str, out: &Path) -> Result<Vec<PathBuf>> {
        let result = self
            .get_patiently(&format!("/v1/jobs/{id}/result"))
            .await
            .context("reading the result")?;
        std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
        crate::clear_run_records(out)?;
        let listing: Value = serde_json::from_slice(
            &self
                .get_patiently(&format!("/v1/jobs/{id}/artifacts"))
                .await?,
        )
        .context("reading the server's JSON")?;
        let mut written = Vec::new();
        for artifact in listing["artifacts"].as_array().cloned().unwrap_or_default() {
            let Some(name) = artifact["name"].as_str() else {
                continue;
            };
            if name == "result.json" || name.contains(['/', '\\']) || name.starts_with('.') {
                continue;
            }
            let bytes = self
                .get_patiently(&format!("/v1/jobs/{id}/artifacts/{name}"))
                .await
                .with_context(|| format!("downloading {name}"))?;
            written.push(write_whole(&out.join(name), &bytes)?);
        }
        written.insert(0, write_whole(&out.join("result.json"), &result)?);
        Ok(written)
    }
}

/// Writes `bytes` to `path` whole ([`spout_server::artifacts::write_file`]:
/// a temporary file renamed into place); returns the path.
fn write_whole(path: &Path, bytes: &[u8]) -> Result<PathBuf> {
    spout_server::artifacts::write_file(path, bytes)
        .with_context(|| format!("writing {}", path.display()))?;
    Ok(path.to_path_buf())
}

/// Longest pause between two reads of one answer of [`Api::get_patiently`].
const STALL_TIMEOUT: Duration = Duration::from_secs(30);
/// How long [`Api::get_patiently`] keeps asking an unreachable server
/// that has answered this client before (a restart).
const UNREACHABLE_FOR: Duration = Duration::from_secs(60);
/// The same for a server that never answered (a wrong `--server`, or one
/// not started yet).
const FIRST_CONTACT_FOR: Duration = Duration::from_secs(5);
/// Pause between its attempts.
const RETRY: Duration = Duration::from_millis(500);

/// How [`Api::watch`] treats a failing event stream.
#[derive(Debug, Clone, Copy)]
pub(crate) struct WatchPatience {
    /// Longest silence on an open stream; the server sends a keep-alive
    /// comment every 15 s, so a longer one is a dead connection.
    pub(crate) silence: Duration,
    /// Pause before asking again.
    pub(crate) pause: Duration,
    /// Failed connections in a row (none of them delivering an event nor
    /// staying open for `lived`) before giving up.
    pub(crate) attempts: u32,
    /// How long an open stream must have lived to count as a working one.
    pub(crate) lived: Duration,
}

const WATCH_PATIENCE: WatchPatience = WatchPatience {
    silence: Duration::from_secs(45),
    pause: Duration::from_secs(1),
    attempts: 60,
    lived: Duration::from_secs(10),
};

/// The chunks of a response body, ending with an error once `silence`
/// passes without one.
fn stall_limited<S, B, E>(
    body: S,
    silence: Duration,
) -> impl futures_util::Stream<Item = Result<B, String>>
where
    S: futures_util::Stream<Item = Result<B, E>> + Unpin,
    E: std::fmt::Display,
{
    futures_util::stream::unfold(Some(body), move |body| async move {
        let mut body = body?;
        match tokio::time::timeout(silence, body.next()).await {
            Ok(Some(Ok(chunk))) => Some((Ok(chunk), Some(body))),
            Ok(Some(Err(e))) => Some((Err(e.to_string()), None)),
            Ok(None) => None,
            Err(_) => Some((
                Err(format!("no byte for {} s", silence.as_secs_f64())),
                None,
            )),
        }
    })
}

/// `spout demo`: a local server on the default SQLite database, the demo
/// case, live progress, then the results and charts in `out`.
async fn demo(db: PathBuf, data_dir: PathBuf, out: PathBuf, case: Option<PathBuf>) -> Result<()> {
    let case_text = match &case {
        Some(path) => {
            std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?
        }
        None => DEMO_CASE.to_string(),
    };
    let config = spout_server::Config::local(db.clone(), data_dir.clone());
    let server = spout_server::start(config)
        .await
        .context("starting the local server")?;
    let url = server.url();
    eprintln!(
        "local Spout server at {url} (database {}, artifacts in {})",
        db.display(),
        data_dir.display()
    );
    // Ctrl-C is caught from here on (the handler is installed now, not at
    // the first poll), so one that comes during the submit is seen once the
    // job has its id.
    #[cfg(unix)]
    let mut sigint = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::interrupt())
        .context("catching Ctrl-C")?;
    let interrupted = async move {
        #[cfg(unix)]
        sigint.recv().await;
        #[cfg(not(unix))]
        let _ = tokio::signal::ctrl_c().await;
    };
    let api = Api::new(&url)?;
    let job = match api.submit(case_text).await {
        Ok(job) => job,
        Err(e) => {
            server.shutdown().await;
            return Err(e);
        }
    };
    let id = str_of(&job, "id").to_string();
    let outcome = async {
        eprintln!(
            "submitted {} ({} particles) as job {id}",
            case.as_ref()
                .map_or("examples/demo.json".into(), |p| p.display().to_string()),
            job["particles"]
        );
        eprintln!("  follow it elsewhere: curl -N {url}/v1/jobs/{id}/events");
        let status = api.watch(&id).await?;
        if status != "succeeded" {
            bail!("the demo job ended {status}");
        }
        let written = api.download(&id, &out).await?;
        let job = api.get_json(&format!("/v1/jobs/{id}")).await?;
        eprintln!("job {id} succeeded; {}", progress_text(&job["progress"]));
        eprintln!("wrote:");
        for path in &written {
            eprintln!("  {}", path.display());
        }
        // The charts are the SVG files the job wrote: the Lacey index (with
        // its fitted exponential when the fit converged), the bed height
        // and, for a coupled case, the bed pressure drop.
        let charts: Vec<String> = written
            .iter()
            .filter(|p| p.extension().is_some_and(|e| e == "svg"))
            .map(|p| p.display().to_string())
            .collect();
        if !charts.is_empty() {
            eprintln!("charts: {}", charts.join(", "));
        }
        Ok(())
    };
    // Ctrl-C cancels the demo's job before the server stops: otherwise the
    // stop would put it back in the queue, ahead of the next demo's job.
    let outcome = tokio::select! {
        outcome = outcome => outcome,
        () = interrupted => {
            eprintln!("interrupted: cancelling job {id} and stopping the local server");
            if let Err(e) = api.cancel(&id).await {
                eprintln!("cancelling job {id}: {e:#}");
            }
            Err(anyhow::anyhow!("interrupted"))
        }
    };
    server.shutdown().await;
    outcome
}

#[cfg(test)]
mod tests {
    use super::*;
    use tokio::io::{AsyncReadExt, AsyncWriteExt};

    /// Answers every connection on `listener` with `status` and `body`.
    async fn serve(listener: tokio::net::TcpListener, status: &'static str, body: &'static str) {
        loop {
            let Ok((mut socket, _)) = listener.accept().await else {
                return;
            };
            let mut request = [0u8; 4096];
            let _ = socket.read(&mut request).await;
            let answer = format!(
                "HTTP/1.1 {status}\r\ncontent-type: application/json\r\ncontent-length: {}\r\nconnection: close\r\n\r\n{body}",
                body.len()
            );
            let _ = socket.write_all(answer.as_bytes()).await;
        }
    }

    /// A server that drops every connection for 1.5 s (a restart) is asked
    /// again until it answers: the download arrives, and a wait
    /// on the same server sees the job's end.
    #[tokio::test]
    async fn a_get_outlasts_a_server_that_is_down_for_a_while() {
        let l = tokio::net::TcpListener::bind("127.0.0.1:0")
            .await
            .expect("bind");
        let port = l.local_addr().expect("addr").port();
        let api = Api::new(&format!("http://127.0.0.1:{port}")).expect("url");
        let started = std::time::Instant::now();
        tokio::spawn(async move {
            // For 1.5 s every connection is dropped unanswered (a server
            // going down), then the answers come.
            let up = std::time::Instant::now() + Duration::from_millis(1500);
            while std::time::Instant::now() < up {
                let accepted = tokio::time::timeout_at(up.into(), l.accept()).await;
                if let Ok(Ok((socket, _))) = accepted {
                    drop(socket);
                }
            }
            serve(l, "200 OK", r#"{"status":"succeeded"}"#).await;
        });
        let out = std::env::temp_dir().join(format!("spout-patient-{}", std::process::id()));
        let written = api.download("x", &out).await.expect("downloads");
        assert!(started.elapsed() >= Duration::from_millis(1500));
        assert_eq!(written, vec![out.join("result.json")]);
        let body = std::fs::read(&written[0]).expect("written");
        assert_eq!(body, br#"{"status":"succeeded"}"#);
        let _ = std::fs::remove_dir_all(&out);
        let job = api.wait("x").await.expect("waits");
        assert_eq!(job["status"], "succeeded");
    }

    /// Nothing listens at the port and never did: the GET gives up after
    /// the first-contact patience (5 s), not the minute a restart gets,
    /// and says what to check.
    #[tokio::test]
    async fn a_server_that_never_answered_is_given_up_on_soon() {
        let port = {
            let l = std::net::TcpListener::bind("127.0.0.1:0").expect("bind");
            l.local_addr().expect("addr").port()
        };
        let api = Api::new(&format!("http://127.0.0.1:{port}")).expect("url");
        let started = std::time::Instant::now();
        let e = api
            .get_patiently("/v1/jobs/x")
            .await
            .expect_err("nothing there");
        let waited = started.elapsed();
        assert!(waited >= FIRST_CONTACT_FOR, "{waited:?}");
        assert!(waited < UNREACHABLE_FOR / 2, "{waited:?}");
        assert!(format!("{e:#}").contains("--server"), "{e:#}");
    }

    /// An answer with an error status is final: no retry.
    #[tokio::test]
    async fn an_error_answer_ends_the_get_at_once() {
        let l = tokio::net::TcpListener::bind("127.0.0.1:0")
            .await
            .expect("bind");
        let port = l.local_addr().expect("addr").port();
        tokio::spawn(serve(
            l,
            "404 Not Found",
            r#"{"error":{"code":"not_found","message":"no job x","field":null}}"#,
        ));
        let api = Api::new(&format!("http://127.0.0.1:{port}")).expect("url");
        let started = std::time::Instant::now();
        let e = api.get_patiently("/v1/jobs/x").await.expect_err("404");
        assert!(e.to_string().contains("not_found"), "{e}");
        assert!(started.elapsed() < Duration::from_secs(10));
    }

    /// Answers the n-th connection on `listener` with `answer(n, request)`:
    /// the raw bytes to write, and whether to keep the connection open
    /// (silent) afterwards instead of closing it.
    async fn fake_server(
        listener: tokio::net::TcpListener,
        answer: impl Fn(usize, &str) -> (String, bool) + Send + 'static,
    ) {
        for n in 0.. {
            let Ok((mut socket, _)) = listener.accept().await else {
                return;
            };
            let mut request = [0u8; 4096];
            let read = socket.read(&mut request).await.unwrap_or(0);
            let text = String::from_utf8_lossy(&request[..read]).to_lowercase();
            let (bytes, hold) = answer(n, &text);
            let _ = socket.write_all(bytes.as_bytes()).await;
            if hold {
                tokio::spawn(async move {
                    tokio::time::sleep(Duration::from_secs(30)).await;
                    drop(socket);
                });
            }
        }
    }

    const SSE_HEAD: &str =
        "HTTP/1.1 200 OK\r\ncontent-type: text/event-stream\r\ncache-control: no-cache\r\n\r\n";

    fn quick_watch(api: &mut Api, attempts: u32) {
        api.watch_patience = WatchPatience {
            silence: Duration::from_millis(300),
            pause: Duration::from_millis(50),
            attempts,
            lived: Duration::from_secs(10),
        };
    }

    /// A stream that goes silent (no keep-alive) is given up and asked
    /// again with Last-Event-ID; a 503 on the way (a proxy while the server
    /// restarts) is one more reconnect, not the end.
    #[tokio::test]
    async fn watch_reconnects_after_a_silent_stream_and_a_5xx() {
        let l = tokio::net::TcpListener::bind("127.0.0.1:0")
            .await
            .expect("bind");
        let port = l.local_addr().expect("addr").port();
        let resumed = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
        let seen = resumed.clone();
        tokio::spawn(fake_server(l, move |n, request| {
            match n {
            0 => (
                format!(
                    "{SSE_HEAD}id: 1\nevent: status\ndata: {{\"status\":\"running\",\"attempt\":1}}\n\n"
                ),
                true,
            ),
            1 => (
                "HTTP/1.1 503 Service Unavailable\r\ncontent-length: 0\r\nconnection: close\r\n\r\n"
                    .to_string(),
                false,
            ),
            _ => {
                seen.store(
                    request.contains("last-event-id: 1\r\n"),
                    std::sync::atomic::Ordering::SeqCst,
                );
                (
                    format!(
                        "{SSE_HEAD}id: 2\nevent: status\ndata: {{\"status\":\"succeeded\",\"attempt\":1}}\n\n"
                    ),
                    false,
                )
            }
        }
        }));
        let mut api = Api::new(&format!("http://127.0.0.1:{port}")).expect("url");
        quick_watch(&mut api, 5);
        let status = tokio::time::timeout(Duration::from_secs(20), api.watch("x"))
            .await
            .expect("watch ends")
            .expect("watch succeeds");
        assert_eq!(status, "succeeded");
        assert!(
            resumed.load(std::sync::atomic::Ordering::SeqCst),
            "resumed after event 1"
        );
    }

    /// A server that keeps answering 200 and closing the stream at once
    /// (failing to read its store) is asked `attempts` times, then the
    /// watch ends with an error instead of looping forever.
    #[tokio::test]
    async fn watch_gives_up_on_streams_that_end_without_an_event() {
        let l = tokio::net::TcpListener::bind("127.0.0.1:0")
            .await
            .expect("bind");
        let port = l.local_addr().expect("addr").port();
        let connections = std::sync::Arc::new(std::sync::atomic::AtomicUsize::new(0));
        let count = connections.clone();
        tokio::spawn(fake_server(l, move |_, _| {
            count.fetch_add(1, std::sync::atomic::Ordering::SeqCst);
            (SSE_HEAD.to_string(), false)
        }));
        let mut api = Api::new(&format!("http://127.0.0.1:{port}")).expect("url");
        quick_watch(&mut api, 3);
        let e = tokio::time::timeout(Duration::from_secs(20), api.watch("x"))
            .await
            .expect("watch ends")
            .expect_err("gives up");
        assert!(e.to_string().contains("3 times in a row"), "{e}");
        assert_eq!(connections.load(std::sync::atomic::Ordering::SeqCst), 4);
    }

    /// A 500 of the server itself (a job whose row cannot be read) is final:
    /// the watch ends at once with the server's code, not after 60 retries.
    #[tokio::test]
    async fn watch_ends_at_once_on_a_500_of_the_server() {
        let l = tokio::net::TcpListener::bind("127.0.0.1:0")
            .await
            .expect("bind");
        let port = l.local_addr().expect("addr").port();
        tokio::spawn(serve(
            l,
            "500 Internal Server Error",
            r#"{"error":{"code":"corrupt_job","message":"the row cannot be read","field":null}}"#,
        ));
        let mut api = Api::new(&format!("http://127.0.0.1:{port}")).expect("url");
        quick_watch(&mut api, 60);
        let started = std::time::Instant::now();
        let e = api.watch("x").await.expect_err("a 500 ends it");
        assert!(e.to_string().contains("corrupt_job"), "{e}");
        assert!(started.elapsed() < Duration::from_secs(2));
    }

    /// An artifact that cannot be had ends the download before result.json
    /// is written (a folder with a result.json holds the whole set: another
    /// job's is removed first), and no temporary file is left behind.
    #[tokio::test]
    async fn a_download_that_fails_part_way_writes_no_result_json() {
        let l = tokio::net::TcpListener::bind("127.0.0.1:0")
            .await
            .expect("bind");
        let port = l.local_addr().expect("addr").port();
        tokio::spawn(fake_server(l, |_, request| {
            let json = |status: &str, body: &str| {
                format!(
                    "HTTP/1.1 {status}\r\ncontent-type: application/json\r\ncontent-length: {}\r\nconnection: close\r\n\r\n{body}",
                    body.len()
                )
            };
            let answer = if request.starts_with("get /v1/jobs/x/result ") {
                json("200 OK", "{}")
            } else if request.starts_with("get /v1/jobs/x/artifacts ") {
                json(
                    "200 OK",
                    r#"{"artifacts":[{"name":"a.csv"},{"name":"b.svg"}]}"#,
                )
            } else if request.starts_with("get /v1/jobs/x/artifacts/a.csv ") {
                json("200 OK", "t\n")
            } else {
                json(
                    "404 Not Found",
                    r#"{"error":{"code":"unknown_artifact","message":"gone","field":"name"}}"#,
                )
            };
            (answer, false)
        }));
        let api = Api::new(&format!("http://127.0.0.1:{port}")).expect("url");
        let out = std::env::temp_dir().join(format!("spout-partial-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&out);
        // Another job's result.json in the folder goes first.
        std::fs::create_dir_all(&out).expect("out");
        std::fs::write(out.join("result.json"), "{\"other\": 1}").expect("old result");
        let e = api.download("x", &out).await.expect_err("b.svg is missing");
        assert!(format!("{e:#}").contains("b.svg"), "{e:#}");
        let mut names: Vec<String> = std::fs::read_dir(&out)
            .expect("out")
            .filter_map(|e| e.ok()?.file_name().into_string().ok())
            .collect();
        names.sort();
        assert_eq!(names, ["a.csv"]);
        let _ = std::fs::remove_dir_all(&out);
    }
}
