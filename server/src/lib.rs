//! # spout-server
//!
//! The Spout HTTP job service: an axum API over a SQLite job store, with a
//! worker pool running the real solver on its own threads. [`start`] runs a
//! server in the current tokio runtime (the binary and the tests use it).

pub mod api;
pub mod artifacts;
pub mod error;
pub mod limits;
pub mod openapi;
pub mod store;
pub mod workers;

use std::net::SocketAddr;
use std::path::PathBuf;
use std::time::Duration;

use tokio::sync::watch;
use tokio::task::JoinHandle;

use crate::api::AppState;
use crate::limits::Limits;
use crate::store::{Store, StoreError};
use crate::workers::{PoolConfig, Workers};

/// Server settings (flags of `spout-server`, each with an env equivalent).
#[derive(Debug, Clone, clap::Parser)]
#[command(name = "spout-server", version, about = "The Spout HTTP job service")]
pub struct Config {
    /// Address to listen on (loopback unless asked otherwise).
    #[arg(long, env = "SPOUT_ADDR", default_value = "127.0.0.1:8080")]
    pub addr: SocketAddr,
    /// SQLite database (created and migrated on start).
    #[arg(long, env = "SPOUT_DB", default_value = "spout.db")]
    pub db: PathBuf,
    /// Folder of the job artifacts (one sub-folder per job under jobs/).
    #[arg(long, env = "SPOUT_DATA_DIR", default_value = "spout-data")]
    pub data_dir: PathBuf,
    /// Jobs run at once.
    #[arg(long, env = "SPOUT_WORKERS", default_value_t = 1)]
    pub workers: usize,
    /// Solver threads per job (default: cores / workers, at least 1).
    #[arg(long, env = "SPOUT_THREADS_PER_JOB")]
    pub threads_per_job: Option<usize>,
    /// Largest particle count a case may have.
    #[arg(long, env = "SPOUT_MAX_PARTICLES", default_value_t = 200_000)]
    pub max_particles: usize,
    /// Largest run.duration a case may ask for, s.
    #[arg(long, env = "SPOUT_MAX_DURATION", default_value_t = 60.0)]
    pub max_duration: f64,
    /// Seconds a shutdown waits for running solvers to stop.
    #[arg(long, env = "SPOUT_SHUTDOWN_GRACE", default_value_t = 10.0)]
    pub shutdown_grace: f64,
}

impl Config {
    /// Defaults with the given database and data folder, on a random loopback port.
    pub fn local(db: PathBuf, data_dir: PathBuf) -> Config {
        Config {
            addr: SocketAddr::from(([127, 0, 0, 1], 0)),
            db,
            data_dir,
            workers: 1,
            threads_per_job: None,
            max_particles: 200_000,
            max_duration: 60.0,
            shutdown_grace: 10.0,
        }
    }

    fn threads(&self) -> usize {
        self.threads_per_job.unwrap_or_else(|| {
            let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
            (cores / self.workers.max(1)).max(1)
        })
    }
}

/// Why the server could not start.
#[derive(Debug, thiserror::Error)]
pub enum ServerError {
    #[error("invalid setting: {0}")]
    Config(String),
    #[error(transparent)]
    Store(#[from] StoreError),
    #[error("{what}: {source}")]
    Io {
        what: String,
        source: std::io::Error,
    },
}

/// A server running in this process.
pub struct Server {
    addr: SocketAddr,
    store: Store,
    workers: Workers,
    stop_http: watch::Sender<bool>,
    /// The HTTP task (taken by [`Server::shutdown`]).
    http: Option<JoinHandle<()>>,
    grace: Duration,
    _lock: DbLock,
}

/// A server dropped without [`Server::shutdown`] (a panicking test, a
/// caller's early return) still stops its solvers at their next poll and
/// stops serving, instead of leaving their threads computing on.
impl Drop for Server {
    fn drop(&mut self) {
        self.workers.raise_stop();
        self.stop_http.send_replace(true);
    }
}

/// An exclusive advisory lock on `<db>.lock`, held while the server runs:
/// a second server on the same database refuses to start (it would re-queue
/// the first one's running jobs). The kernel drops it when the process dies.
struct DbLock {
    _file: std::fs::File,
}

impl DbLock {
    fn acquire(db: &std::path::Path) -> Result<DbLock, ServerError> {
        let mut name = db.as_os_str().to_owned();
        name.push(".lock");
        let path = PathBuf::from(name);
        let file = std::fs::OpenOptions::new()
            .create(true)
            .truncate(false)
            .write(true)
            .open(&path)
            .map_err(|source| ServerError::Io {
                what: format!("opening {}", path.display()),
                source,
            })?;
        #[cfg(unix)]
        {
            use std::os::unix::io::AsRawFd;
            // SAFETY: flock on a descriptor this function owns.
            let locked = unsafe { libc::flock(file.as_raw_fd(), libc::LOCK_EX | libc::LOCK_NB) };
            if locked != 0 {
                return Err(ServerError::Config(format!(
                    "another spout-server is using {} (lock {} is held)",
                    db.display(),
                    path.display()
                )));
            }
        }
        Ok(DbLock { _file: file })
    }
}

/// Opens the store (re-queueing jobs a crash left running), starts the
/// workers and serves the API.
pub async fn start(config: Config) -> Result<Server, ServerError> {
    if config.workers == 0 {
        return Err(ServerError::Config("--workers must be at least 1".into()));
    }
    if config.threads_per_job == Some(0) {
        return Err(ServerError::Config(
            "--threads-per-job must be at least 1".into(),
        ));
    }
    if !(config.max_duration.is_finite() && config.max_duration > 0.0) {
        return Err(ServerError::Config(
            "--max-duration must be positive".into(),
        ));
    }
    if let Some(parent) = config.db.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(parent).map_err(|source| ServerError::Io {
            what: format!("creating {}", parent.display()),
            source,
        })?;
    }
    std::fs::create_dir_all(config.data_dir.join("jobs")).map_err(|source| ServerError::Io {
        what: format!("creating {}", config.data_dir.display()),
        source,
    })?;
    let lock = DbLock::acquire(&config.db)?;
    let store = Store::open(&config.db).await?;
    for id in store
        .requeue_all_running("the server stopped while the job ran; it runs again")
        .await?
    {
        tracing::warn!(job = %id, "job left running by the previous server: re-queued");
    }
    let threads = config.threads();
    let limits = Limits {
        max_particles: config.max_particles,
        max_duration: config.max_duration,
    };
    let workers = Workers::start(
        store.clone(),
        PoolConfig {
            workers: config.workers,
            threads_per_job: threads,
            data_dir: config.data_dir.clone(),
            limits,
        },
    );
    let listener = tokio::net::TcpListener::bind(config.addr)
        .await
        .map_err(|source| ServerError::Io {
            what: format!("listening on {}", config.addr),
            source,
        })?;
    let addr = listener.local_addr().map_err(|source| ServerError::Io {
        what: "reading the bound address".into(),
        source,
    })?;
    let (stop_http, stopping) = watch::channel(false);
    let state = AppState {
        store: store.clone(),
        workers: workers.clone(),
        limits,
        data_dir: config.data_dir.clone(),
        stopping: stopping.clone(),
    };
    let app = api::router(state);
    let mut until = stopping;
    let http = tokio::spawn(async move {
        let serve = axum::serve(listener, app).with_graceful_shutdown(async move {
            let _ = until.wait_for(|stop| *stop).await;
        });
        if let Err(e) = serve.await {
            tracing::error!(error = %e, "http server");
        }
    });
    tracing::info!(
        %addr,
        db = %config.db.display(),
        data_dir = %config.data_dir.display(),
        workers = config.workers,
        threads_per_job = threads,
        "spout-server listening"
    );
    Ok(Server {
        addr,
        store,
        workers,
        stop_http,
        http: Some(http),
        grace: Duration::from_secs_f64(config.shutdown_grace.max(0.0)),
        _lock: lock,
    })
}

impl Server {
    /// The address the server listens on.
    pub fn addr(&self) -> SocketAddr {
        self.addr
    }

    /// The base URL, e.g. `http://127.0.0.1:8080`.
    pub fn url(&self) -> String {
        format!("http://{}", self.addr)
    }

    /// The job store.
    pub fn store(&self) -> &Store {
        &self.store
    }

    /// Clean stop: take no more jobs, stop the running ones and re-queue
    /// them, close the event streams, stop serving, close the database.
    pub async fn shutdown(mut self) {
        tracing::info!("shutting down: no new jobs; running jobs go back to the queue");
        self.workers.shutdown(self.grace).await;
        self.stop_http.send_replace(true);
        if let Some(http) = self.http.take()
            && tokio::time::timeout(Duration::from_secs(5), http)
                .await
                .is_err()
        {
            tracing::warn!("open connections did not close within 5 s");
        }
        self.store.close().await;
        tracing::info!("stopped");
    }
}

/// Resolves on SIGTERM or Ctrl-C.
pub async fn shutdown_signal() {
    let ctrl_c = async {
        let _ = tokio::signal::ctrl_c().await;
    };
    #[cfg(unix)]
    let term = async {
        match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            Ok(mut s) => {
                s.recv().await;
            }
            Err(_) => std::future::pending::<()>().await,
        }
    };
    #[cfg(not(unix))]
    let term = std::future::pending::<()>();
    tokio::select! {
        _ = ctrl_c => {}
        _ = term => {}
    }
}
