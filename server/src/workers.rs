//! The worker pool: `workers` tasks, each claiming the oldest queued job from
//! the store and running it on a dedicated OS thread inside its own rayon
//! pool (`threads_per_job` threads), never on the async runtime.
//!
//! Samples travel from the solver thread over a channel to the worker task,
//! which stores each as a progress event. A user's cancel raises the job's
//! flag (polled by the solver every 64 steps); a shutdown raises every flag
//! and puts the interrupted jobs back in the queue.

use std::collections::HashMap;
use std::panic::AssertUnwindSafe;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use serde_json::{Value, json};
use spout_solver::result::{RunStatus, SettleReport};
use spout_solver::{Case, Control, Observer, RunResult, Sample, SimError, Simulation};
use tokio::sync::{Notify, mpsc, watch};
use tokio::task::JoinHandle;

use crate::artifacts::{self, FinalState};
use crate::limits::Limits;
use crate::store::{Job, JobError, JobStatus, Outcome, Store};

/// How the pool runs jobs.
#[derive(Debug, Clone)]
pub struct PoolConfig {
    /// Jobs run at once.
    pub workers: usize,
    /// Solver threads per job.
    pub threads_per_job: usize,
    /// Folder holding one sub-folder of artifacts per job.
    pub data_dir: PathBuf,
    /// The server's limits, applied again when a job starts (a restart may
    /// have lowered them since it was queued).
    pub limits: Limits,
}

/// The running pool (cheap to clone).
#[derive(Clone)]
pub struct Workers {
    inner: Arc<Inner>,
}

struct Inner {
    store: Store,
    config: PoolConfig,
    wake: Notify,
    /// Cancel flags of the jobs running in this process, by job id.
    running: Mutex<HashMap<String, Arc<AtomicBool>>>,
    /// Raised once, at shutdown: every solver stops at its next poll.
    stopping: Arc<AtomicBool>,
    stop: watch::Sender<bool>,
    tasks: Mutex<Vec<JoinHandle<()>>>,
}

/// The folder of a job's artifacts.
pub fn job_dir(data_dir: &std::path::Path, id: &str) -> PathBuf {
    data_dir.join("jobs").join(id)
}

impl Workers {
    /// Starts `config.workers` worker tasks on the current runtime.
    pub fn start(store: Store, config: PoolConfig) -> Workers {
        let (stop, _) = watch::channel(false);
        let inner = Arc::new(Inner {
            store,
            config,
            wake: Notify::new(),
            running: Mutex::new(HashMap::new()),
            stopping: Arc::new(AtomicBool::new(false)),
            stop,
            tasks: Mutex::new(Vec::new()),
        });
        let tasks: Vec<JoinHandle<()>> = (0..inner.config.workers.max(1))
            .map(|n| tokio::spawn(worker_loop(inner.clone(), n)))
            .collect();
        if let Ok(mut slot) = inner.tasks.lock() {
            *slot = tasks;
        }
        Workers { inner }
    }

    /// Tells an idle worker that a job was queued.
    pub fn wake(&self) {
        self.inner.wake.notify_one();
    }

    /// Raises the cancel flag of a job running in this process (if it is).
    pub fn cancel(&self, id: &str) -> bool {
        let running = self.inner.running.lock().ok();
        match running.as_ref().and_then(|r| r.get(id)) {
            Some(flag) => {
                flag.store(true, Ordering::SeqCst);
                true
            }
            None => false,
        }
    }

    /// Ids of the jobs running in this process.
    pub fn running(&self) -> Vec<String> {
        self.inner
            .running
            .lock()
            .map(|r| r.keys().cloned().collect())
            .unwrap_or_default()
    }

    /// Raises every running solver's stop flag and stops the workers from
    /// taking jobs, without waiting (what dropping the server does); the
    /// interrupted jobs are re-queued by their workers if the runtime still
    /// runs, else by the next start.
    pub fn raise_stop(&self) {
        self.inner.stopping.store(true, Ordering::SeqCst);
        self.inner.stop.send_replace(true);
        self.inner.wake.notify_waiters();
    }

    /// Stops taking jobs, stops the running ones and re-queues them. Waits up
    /// to `grace` for the solvers to stop; jobs still running after that are
    /// re-queued in the store all the same (their threads end with the process).
    pub async fn shutdown(&self, grace: Duration) {
        self.raise_stop();
        let tasks = self
            .inner
            .tasks
            .lock()
            .map(|mut t| std::mem::take(&mut *t))
            .unwrap_or_default();
        let all = futures_util::future::join_all(tasks);
        if tokio::time::timeout(grace, all).await.is_err() {
            tracing::warn!("solvers did not stop within {grace:?}; re-queueing their jobs anyway");
        }
        match self
            .inner
            .store
            .requeue_all_running("server shut down while the job ran")
            .await
        {
            Ok(ids) => {
                for id in ids {
                    tracing::info!(job = %id, "job re-queued at shutdown");
                }
            }
            Err(e) => tracing::error!(error = %e, "re-queueing running jobs at shutdown"),
        }
    }
}

async fn worker_loop(inner: Arc<Inner>, n: usize) {
    let mut stop = inner.stop.subscribe();
    tracing::debug!(worker = n, "worker started");
    loop {
        if *stop.borrow() {
            break;
        }
        match inner.store.claim_next().await {
            Ok(Some(job)) => run_job(&inner, job).await,
            Ok(None) => {
                tokio::select! {
                    _ = inner.wake.notified() => {}
                    _ = stop.changed() => {}
                    _ = tokio::time::sleep(Duration::from_secs(1)) => {}
                }
            }
            Err(e) => {
                tracing::error!(worker = n, error = %e, "claiming a job");
                tokio::time::sleep(Duration::from_secs(1)).await;
            }
        }
    }
    tracing::debug!(worker = n, "worker stopped");
}

/// What the solver thread reports.
enum Report {
    Progress(Value),
    Done(Finished),
}

enum Finished {
    Ran {
        result: Box<RunResult>,
        result_json: String,
    },
    Failed(SimError),
    Refused(JobError),
    Panicked(String),
}

/// Observer of a job's run: forwards samples and polls the cancel flags.
struct JobObserver {
    tx: mpsc::UnboundedSender<Report>,
    cancel: Arc<AtomicBool>,
    stopping: Arc<AtomicBool>,
    attempt: i64,
}

impl Observer for JobObserver {
    fn settled(&mut self, report: &SettleReport) {
        tracing::debug!(
            settle_s = report.time,
            wall_s = report.wall_s,
            bed_height = report.bed_height,
            "bed settled"
        );
    }

    fn sample(&mut self, _sim: &Simulation, s: &Sample) -> Control {
        // mixing_index is the Lacey index (null unless the mixture is
        // binary); pressure_drop is the bed Δp in Pa (null without gas).
        let progress = json!({
            "t": s.t,
            "fraction": s.fraction,
            "mixing_index": s.mixing_index,
            "pressure_drop": s.pressure_drop,
            "wall_s": s.wall_s,
            "bed_height": s.bed_height,
            "max_speed": s.max_speed,
            "step": s.step,
            "attempt": self.attempt,
        });
        let _ = self.tx.send(Report::Progress(progress));
        Control::Continue
    }

    fn cancelled(&mut self) -> bool {
        // A closed channel: the worker task is gone (its runtime ended), so
        // nobody would store this run's outcome.
        self.cancel.load(Ordering::Relaxed)
            || self.stopping.load(Ordering::Relaxed)
            || self.tx.is_closed()
    }
}

fn solve(
    case_json: &str,
    limits: Limits,
    threads: usize,
    mut observer: JobObserver,
    dir: PathBuf,
) -> Finished {
    let refused = |code: &str, message: String| {
        Finished::Refused(JobError {
            code: code.to_string(),
            message,
        })
    };
    let over_limit = |e: crate::limits::OverLimit| {
        refused(
            "limit_exceeded",
            format!(
                "{}: {e} (the limit was lowered since the job was queued)",
                e.field
            ),
        )
    };
    let case = match Case::from_json(case_json) {
        Ok(case) => case,
        Err(e) => return refused("invalid_case", e.to_string()),
    };
    if let Err(e) = limits.check_particles(&case) {
        return over_limit(e);
    }
    let scene = match case.validate() {
        Ok(scene) => scene,
        Err(e) => return refused("invalid_case", e.to_string()),
    };
    if let Err(e) = limits.check_duration(&scene) {
        return over_limit(e);
    }
    let pool = match rayon::ThreadPoolBuilder::new()
        .num_threads(threads.max(1))
        .thread_name(|i| format!("spout-solver-{i}"))
        .build()
    {
        Ok(pool) => pool,
        Err(e) => return refused("thread_pool", e.to_string()),
    };
    let ran = std::panic::catch_unwind(AssertUnwindSafe(|| {
        pool.install(|| {
            let mut sim = Simulation::new(scene);
            let run = sim.run(&mut observer);
            run.map(|result| {
                let state = FinalState::capture(&sim);
                (result, state)
            })
        })
    }));
    match ran {
        Ok(Ok((result, state))) => {
            let result_json = match serde_json::to_string_pretty(&result) {
                Ok(text) => text,
                Err(e) => return refused("serialize", e.to_string()),
            };
            if matches!(result.status, RunStatus::Completed | RunStatus::Equilibrium)
                && let Err(e) = artifacts::publish_all(&dir, &result_json, &result, &state)
            {
                return refused(
                    "artifacts",
                    format!("writing artifacts to {}: {e}", dir.display()),
                );
            }
            Finished::Ran {
                result: Box::new(result),
                result_json,
            }
        }
        Ok(Err(e)) => Finished::Failed(e),
        Err(panic) => {
            let message = panic
                .downcast_ref::<&str>()
                .map(|s| s.to_string())
                .or_else(|| panic.downcast_ref::<String>().cloned())
                .unwrap_or_else(|| "the solver panicked".to_string());
            Finished::Panicked(message)
        }
    }
}

async fn run_job(inner: &Arc<Inner>, job: Job) {
    let id = job.id.clone();
    let attempt = job.attempts;
    tracing::info!(job = %id, attempt, particles = job.particles, "job running");
    let cancel = Arc::new(AtomicBool::new(false));
    if let Ok(mut running) = inner.running.lock() {
        running.insert(id.clone(), cancel.clone());
    }
    // A cancel that reached the store before the flag was registered.
    if let Ok(Some(current)) = inner.store.get(&id).await
        && current.cancel_requested
    {
        cancel.store(true, Ordering::SeqCst);
    }
    let (tx, mut rx) = mpsc::unbounded_channel();
    let observer = JobObserver {
        tx: tx.clone(),
        cancel: cancel.clone(),
        stopping: inner.stopping.clone(),
        attempt,
    };
    let case_json = job.case_json.clone();
    let threads = inner.config.threads_per_job;
    let limits = inner.config.limits;
    let dir = job_dir(&inner.config.data_dir, &id);
    let spawned = std::thread::Builder::new()
        .name(format!("spout-job-{}", id.get(..8).unwrap_or(&id)))
        .spawn(move || {
            let finished = solve(&case_json, limits, threads, observer, dir);
            let _ = tx.send(Report::Done(finished));
        });
    let finished = match spawned {
        Ok(_) => {
            let mut finished = None;
            while let Some(report) = rx.recv().await {
                match report {
                    Report::Progress(progress) => {
                        if let Err(e) = inner.store.add_progress(&id, attempt, &progress).await {
                            tracing::error!(job = %id, error = %e, "storing progress");
                        }
                    }
                    Report::Done(done) => {
                        finished = Some(done);
                        break;
                    }
                }
            }
            finished.unwrap_or_else(|| Finished::Panicked("the solver thread vanished".into()))
        }
        Err(e) => Finished::Refused(JobError {
            code: "thread".into(),
            message: format!("starting the solver thread: {e}"),
        }),
    };
    if let Ok(mut running) = inner.running.lock() {
        running.remove(&id);
    }
    let user_cancel = cancel.load(Ordering::SeqCst);
    let outcome = match finished {
        Finished::Ran {
            result,
            result_json,
        } => match result.status {
            RunStatus::Completed | RunStatus::Equilibrium => Outcome {
                status: JobStatus::Succeeded,
                error: None,
                result_json: Some(result_json),
            },
            _ if user_cancel => Outcome {
                status: JobStatus::Cancelled,
                error: None,
                result_json: None,
            },
            _ => {
                // Stopped by the shutdown: back in the queue.
                match inner
                    .store
                    .requeue(&id, Some(attempt), "server shut down while the job ran")
                    .await
                {
                    Ok(_) => tracing::info!(job = %id, attempt, "job re-queued (shutdown)"),
                    Err(e) => tracing::error!(job = %id, error = %e, "re-queueing"),
                }
                return;
            }
        },
        Finished::Failed(e) => Outcome {
            status: JobStatus::Failed,
            error: Some(JobError {
                code: e.code().to_string(),
                message: e.to_string(),
            }),
            result_json: None,
        },
        Finished::Refused(error) => Outcome {
            status: JobStatus::Failed,
            error: Some(error),
            result_json: None,
        },
        Finished::Panicked(message) => Outcome {
            status: JobStatus::Failed,
            error: Some(JobError {
                code: "solver_panic".into(),
                message,
            }),
            result_json: None,
        },
    };
    let stored = retry(FINISH_RETRY_PAUSES, || {
        inner.store.finish(&id, attempt, &outcome)
    })
    .await;
    match stored {
        Ok(true) => match &outcome.error {
            Some(error) => tracing::warn!(
                job = %id, attempt, status = %outcome.status, code = %error.code,
                message = %error.message, "job finished"
            ),
            None => tracing::info!(job = %id, attempt, status = %outcome.status, "job finished"),
        },
        Ok(false) => {
            tracing::warn!(job = %id, attempt, "job was no longer running; outcome dropped")
        }
        Err(e) => tracing::error!(
            job = %id, error = %e,
            "storing the outcome failed after every retry; the job stays running until the \
             server restarts, which re-queues it"
        ),
    }
}

/// Pauses between the attempts to store a job's outcome: a database that is
/// busy or briefly unwritable gets about half a minute (each attempt itself
/// waits up to the store's 10-s busy timeout).
const FINISH_RETRY_PAUSES: &[Duration] = &[
    Duration::from_millis(100),
    Duration::from_millis(300),
    Duration::from_secs(1),
    Duration::from_secs(3),
    Duration::from_secs(8),
    Duration::from_secs(16),
];

/// Runs `op` until it succeeds, pausing `pauses[k]` after its k-th failure
/// (each failure logged); the last failure is returned once the pauses are
/// used up.
async fn retry<T, E, F, Fut>(pauses: &[Duration], mut op: F) -> Result<T, E>
where
    E: std::fmt::Display,
    F: FnMut() -> Fut,
    Fut: std::future::Future<Output = Result<T, E>>,
{
    let mut pauses = pauses.iter();
    loop {
        match op().await {
            Ok(value) => return Ok(value),
            Err(e) => match pauses.next() {
                Some(pause) => {
                    tracing::warn!(error = %e, retry_in = ?pause, "storing failed; retrying");
                    tokio::time::sleep(*pause).await;
                }
                None => return Err(e),
            },
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::atomic::AtomicUsize;

    #[tokio::test]
    async fn a_failing_store_write_is_retried_until_it_succeeds_or_the_pauses_run_out() {
        let pauses = [Duration::from_millis(1); 3];
        let calls = AtomicUsize::new(0);
        let twice_then_ok = retry(&pauses, || async {
            match calls.fetch_add(1, Ordering::SeqCst) {
                0 | 1 => Err("busy"),
                n => Ok(n),
            }
        })
        .await;
        assert_eq!(twice_then_ok, Ok(2));
        assert_eq!(calls.load(Ordering::SeqCst), 3);
        calls.store(0, Ordering::SeqCst);
        let never = retry(&pauses, || async {
            let n = calls.fetch_add(1, Ordering::SeqCst);
            Err::<(), _>(format!("failure {n}"))
        })
        .await;
        assert_eq!(never, Err("failure 3".to_string()));
        assert_eq!(calls.load(Ordering::SeqCst), 4, "one try and one per pause");
    }
}
