//! The job store: SQLite (WAL) holding the jobs, their FIFO queue and every
//! event of their SSE streams.
//!
//! Writes go through a single connection, so write transactions never race
//! each other inside the process; reads use a small pool of their own, which
//! WAL lets proceed while a write is in progress. Each state change is one
//! transaction that updates the job row and appends its event; after the
//! commit, subscribers (the SSE streams) are woken.

use std::path::Path;
use std::str::FromStr;
use std::time::Duration;

use serde::Serialize;
use serde_json::{Value, json};
use sqlx::sqlite::{
    SqliteConnectOptions, SqliteJournalMode, SqlitePool, SqlitePoolOptions, SqliteRow,
    SqliteSynchronous,
};
use sqlx::{Row, Sqlite, Transaction};
use tokio::sync::broadcast;

/// A store failure (database or migration).
#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    #[error("database: {0}")]
    Database(#[from] sqlx::Error),
    #[error("migrating the database: {0}")]
    Migrate(#[from] sqlx::migrate::MigrateError),
    #[error("corrupt row: {0}")]
    Corrupt(String),
}

pub type StoreResult<T> = Result<T, StoreError>;

impl StoreError {
    /// Whether the failure is a row that cannot be used as stored (a value
    /// of the wrong type, or an event counter out of step with the job's
    /// events), rather than the database failing.
    pub fn is_row_corruption(&self) -> bool {
        match self {
            StoreError::Corrupt(_) => true,
            StoreError::Database(sqlx::Error::Database(e)) => e.is_unique_violation(),
            _ => false,
        }
    }
}

/// Where a job is in its life.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum JobStatus {
    Queued,
    Running,
    Succeeded,
    Failed,
    Cancelled,
}

impl JobStatus {
    pub const ALL: [JobStatus; 5] = [
        JobStatus::Queued,
        JobStatus::Running,
        JobStatus::Succeeded,
        JobStatus::Failed,
        JobStatus::Cancelled,
    ];

    pub fn as_str(self) -> &'static str {
        match self {
            JobStatus::Queued => "queued",
            JobStatus::Running => "running",
            JobStatus::Succeeded => "succeeded",
            JobStatus::Failed => "failed",
            JobStatus::Cancelled => "cancelled",
        }
    }

    /// Succeeded, failed or cancelled: the job will never change again.
    pub fn is_terminal(self) -> bool {
        matches!(
            self,
            JobStatus::Succeeded | JobStatus::Failed | JobStatus::Cancelled
        )
    }
}

impl FromStr for JobStatus {
    type Err = String;
    fn from_str(s: &str) -> Result<JobStatus, String> {
        JobStatus::ALL
            .into_iter()
            .find(|status| status.as_str() == s)
            .ok_or_else(|| format!("unknown status {s:?}"))
    }
}

impl std::fmt::Display for JobStatus {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// Why a job failed.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct JobError {
    pub code: String,
    pub message: String,
}

/// One job as stored.
#[derive(Debug, Clone)]
pub struct Job {
    pub id: String,
    pub name: String,
    pub status: JobStatus,
    pub case_json: String,
    pub particles: i64,
    pub duration: f64,
    pub sample_interval: f64,
    pub created_at: String,
    pub started_at: Option<String>,
    pub finished_at: Option<String>,
    /// How many times a worker has started the job (more than 1 after a restart).
    pub attempts: i64,
    pub cancel_requested: bool,
    pub progress: Option<Value>,
    pub error: Option<JobError>,
    /// Id of the job's latest event.
    pub last_event: i64,
}

/// A page of jobs.
#[derive(Debug, Clone, Default)]
pub struct Listing {
    /// The readable jobs, newest first.
    pub jobs: Vec<Job>,
    /// Rows in the page that could not be read (written from outside the service).
    pub unreadable: Vec<Unreadable>,
}

/// A job row that could not be read.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Unreadable {
    /// The job's id (empty if the id itself cannot be read).
    pub id: String,
    /// Which column failed, and why.
    pub error: String,
}

/// A job to enqueue.
#[derive(Debug, Clone)]
pub struct NewJob {
    pub id: String,
    pub name: String,
    pub case_json: String,
    pub particles: i64,
    pub duration: f64,
    pub sample_interval: f64,
}

/// One stored SSE event of a job.
#[derive(Debug, Clone, PartialEq)]
pub struct JobEvent {
    /// Monotonic per job, from 1: the SSE `id:`.
    pub seq: i64,
    /// `status` or `progress`: the SSE `event:`.
    pub kind: String,
    /// JSON text: the SSE `data:`.
    pub data: String,
}

/// How a finished run ends its job.
#[derive(Debug, Clone)]
pub struct Outcome {
    pub status: JobStatus,
    pub error: Option<JobError>,
    pub result_json: Option<String>,
}

/// What a cancel request did.
#[derive(Debug, Clone, PartialEq)]
pub enum CancelOutcome {
    /// The job was queued and is now cancelled.
    Cancelled,
    /// The job is running; its worker stops it.
    Requested,
    /// The job had already ended with this status.
    AlreadyFinished(JobStatus),
    Unknown,
}

const JOB_COLUMNS: &str = "id, name, status, case_json, particles, duration, sample_interval, \
     created_at, started_at, finished_at, attempts, cancel_requested, progress_json, \
     error_code, error_message, last_event";

/// Now, as an RFC 3339 UTC timestamp with milliseconds.
pub fn now() -> String {
    let format = time::macros::format_description!(
        "[year]-[month]-[day]T[hour]:[minute]:[second].[subsecond digits:3]Z"
    );
    time::OffsetDateTime::now_utc()
        .format(&format)
        .unwrap_or_else(|_| "1970-01-01T00:00:00.000Z".to_string())
}

/// The job store (cheap to clone).
#[derive(Clone)]
pub struct Store {
    write: SqlitePool,
    read: SqlitePool,
    /// The id of every job that got an event, after the commit.
    events: broadcast::Sender<String>,
}

impl Store {
    /// Opens (creating if missing) the database at `path`, in WAL mode, and
    /// applies the migrations.
    pub async fn open(path: &Path) -> StoreResult<Store> {
        let options = SqliteConnectOptions::new()
            .filename(path)
            .create_if_missing(true)
            .journal_mode(SqliteJournalMode::Wal)
            .synchronous(SqliteSynchronous::Normal)
            .busy_timeout(Duration::from_secs(10))
            .foreign_keys(true);
        let write = SqlitePoolOptions::new()
            .max_connections(1)
            .connect_with(options.clone())
            .await?;
        sqlx::migrate!("../migrations").run(&write).await?;
        let read = SqlitePoolOptions::new()
            .max_connections(4)
            .connect_with(options.read_only(true))
            .await?;
        let (events, _) = broadcast::channel(1024);
        Ok(Store {
            write,
            read,
            events,
        })
    }

    /// Receives the job id of every committed event.
    pub fn subscribe(&self) -> broadcast::Receiver<String> {
        self.events.subscribe()
    }

    fn notify(&self, id: &str) {
        // No subscriber is fine: nobody is streaming.
        let _ = self.events.send(id.to_string());
    }

    pub async fn close(&self) {
        self.read.close().await;
        self.write.close().await;
    }

    /// Enqueues a job (status `queued`, event 1).
    pub async fn insert(&self, new: &NewJob) -> StoreResult<Job> {
        let mut tx = self.write.begin().await?;
        // Stamped inside the transaction: times follow the commit order.
        let at = now();
        sqlx::query(
            "INSERT INTO jobs (id, name, status, case_json, particles, duration, sample_interval, \
             created_at, last_event) VALUES (?, ?, 'queued', ?, ?, ?, ?, ?, 0)",
        )
        .bind(&new.id)
        .bind(&new.name)
        .bind(&new.case_json)
        .bind(new.particles)
        .bind(new.duration)
        .bind(new.sample_interval)
        .bind(&at)
        .execute(&mut *tx)
        .await?;
        let data = status_data(JobStatus::Queued, 0, None, &at, None);
        append_event(&mut tx, &new.id, "status", &data, &at).await?;
        let job = fetch_job(&mut *tx, &new.id)
            .await?
            .ok_or_else(|| StoreError::Corrupt(format!("job {} vanished", new.id)))?;
        tx.commit().await?;
        self.notify(&new.id);
        Ok(job)
    }

    pub async fn get(&self, id: &str) -> StoreResult<Option<Job>> {
        let mut conn = self.read.acquire().await?;
        fetch_job(&mut *conn, id).await
    }

    /// Jobs, newest first, optionally of one status; rows that cannot be read
    /// are named apart instead of failing the whole listing.
    pub async fn list(&self, status: Option<JobStatus>, limit: i64) -> StoreResult<Listing> {
        let rows = match status {
            Some(status) => {
                sqlx::query(&format!(
                    "SELECT {JOB_COLUMNS} FROM jobs WHERE status = ? ORDER BY seq DESC LIMIT ?"
                ))
                .bind(status.as_str())
                .bind(limit)
                .fetch_all(&self.read)
                .await?
            }
            None => {
                sqlx::query(&format!(
                    "SELECT {JOB_COLUMNS} FROM jobs ORDER BY seq DESC LIMIT ?"
                ))
                .bind(limit)
                .fetch_all(&self.read)
                .await?
            }
        };
        let mut listing = Listing::default();
        for row in &rows {
            match job_from_row(row) {
                Ok(job) => listing.jobs.push(job),
                Err(StoreError::Corrupt(error)) => {
                    let id = row.try_get::<String, _>("id").unwrap_or_default();
                    tracing::error!(job = %id, %error, "unreadable job row left out of a listing");
                    listing.unreadable.push(Unreadable { id, error });
                }
                Err(e) => return Err(e),
            }
        }
        Ok(listing)
    }

    /// Number of jobs in the table.
    pub async fn count(&self) -> StoreResult<i64> {
        let row = sqlx::query("SELECT COUNT(*) AS n FROM jobs")
            .fetch_one(&self.read)
            .await?;
        Ok(row.try_get("n")?)
    }

    /// Events of a job with an id above `after`, in order.
    pub async fn events_after(&self, id: &str, after: i64) -> StoreResult<Vec<JobEvent>> {
        let rows = sqlx::query(
            "SELECT seq, kind, data FROM job_events WHERE job_id = ? AND seq > ? ORDER BY seq",
        )
        .bind(id)
        .bind(after)
        .fetch_all(&self.read)
        .await?;
        rows.iter()
            .map(|row| {
                Ok(JobEvent {
                    seq: row.try_get("seq")?,
                    kind: row.try_get("kind")?,
                    data: row.try_get("data")?,
                })
            })
            .collect()
    }

    /// Claims the oldest queued job atomically: it becomes `running` with one
    /// more attempt and no progress yet. `None` when the queue is empty.
    ///
    /// A claimed row that cannot be read (a column of the wrong type or an
    /// event counter out of step, written from outside the service) is
    /// failed with `corrupt_job` and the claim moves on to the next job, so
    /// one bad row never stalls the queue behind it.
    pub async fn claim_next(&self) -> StoreResult<Option<Job>> {
        loop {
            let mut tx = self.write.begin().await?;
            let at = now();
            let row = sqlx::query(
                "UPDATE jobs SET status = 'running', started_at = ?, attempts = attempts + 1, \
                 progress_json = NULL \
                 WHERE seq = (SELECT seq FROM jobs WHERE status = 'queued' ORDER BY seq LIMIT 1) \
                 AND status = 'queued' RETURNING seq, id, attempts",
            )
            .bind(&at)
            .fetch_optional(&mut *tx)
            .await?;
            let Some(row) = row else {
                return Ok(None);
            };
            // INTEGER PRIMARY KEY: always an integer.
            let seq: i64 = row.try_get("seq")?;
            let claimed = async {
                let id: String = column(&row, "id")?;
                let attempts: i64 = column(&row, "attempts")?;
                let data = status_data(JobStatus::Running, attempts, None, &at, None);
                append_event(&mut tx, &id, "status", &data, &at).await?;
                let job = fetch_job(&mut *tx, &id).await?;
                Ok::<_, StoreError>((id, job))
            }
            .await;
            match claimed {
                Ok((id, job)) => {
                    tx.commit().await?;
                    self.notify(&id);
                    return Ok(job);
                }
                Err(e) if e.is_row_corruption() => {
                    tx.rollback().await?;
                    self.fail_unreadable(seq, &e.to_string()).await?;
                }
                Err(e) => return Err(e),
            }
        }
    }

    /// Records a progress sample of attempt `attempt` (ignored if the job is
    /// no longer running that attempt). Returns the event id.
    pub async fn add_progress(
        &self,
        id: &str,
        attempt: i64,
        progress: &Value,
    ) -> StoreResult<Option<i64>> {
        let text = progress.to_string();
        let mut tx = self.write.begin().await?;
        let at = now();
        let updated = sqlx::query(
            "UPDATE jobs SET progress_json = ? WHERE id = ? AND status = 'running' AND attempts = ?",
        )
        .bind(&text)
        .bind(id)
        .bind(attempt)
        .execute(&mut *tx)
        .await?;
        if updated.rows_affected() == 0 {
            return Ok(None);
        }
        let seq = append_event(&mut tx, id, "progress", &text, &at).await?;
        tx.commit().await?;
        self.notify(id);
        Ok(Some(seq))
    }

    /// Ends attempt `attempt` of a running job. `false` if the job was not
    /// running that attempt (it was re-queued meanwhile).
    pub async fn finish(&self, id: &str, attempt: i64, outcome: &Outcome) -> StoreResult<bool> {
        let mut tx = self.write.begin().await?;
        let at = now();
        let updated = sqlx::query(
            "UPDATE jobs SET status = ?, finished_at = ?, error_code = ?, error_message = ?, \
             result_json = ? WHERE id = ? AND status = 'running' AND attempts = ?",
        )
        .bind(outcome.status.as_str())
        .bind(&at)
        .bind(outcome.error.as_ref().map(|e| e.code.as_str()))
        .bind(outcome.error.as_ref().map(|e| e.message.as_str()))
        .bind(outcome.result_json.as_deref())
        .bind(id)
        .bind(attempt)
        .execute(&mut *tx)
        .await?;
        if updated.rows_affected() == 0 {
            return Ok(false);
        }
        let data = status_data(outcome.status, attempt, outcome.error.as_ref(), &at, None);
        append_event(&mut tx, id, "status", &data, &at).await?;
        tx.commit().await?;
        self.notify(id);
        Ok(true)
    }

    /// Cancels a queued job at once, or flags a running one for its worker.
    pub async fn request_cancel(&self, id: &str) -> StoreResult<CancelOutcome> {
        let mut tx = self.write.begin().await?;
        let at = now();
        let Some(job) = fetch_job(&mut *tx, id).await? else {
            return Ok(CancelOutcome::Unknown);
        };
        let outcome = match job.status {
            JobStatus::Queued => {
                sqlx::query(
                    "UPDATE jobs SET status = 'cancelled', finished_at = ?, cancel_requested = 1 \
                     WHERE id = ?",
                )
                .bind(&at)
                .bind(id)
                .execute(&mut *tx)
                .await?;
                let data = status_data(JobStatus::Cancelled, job.attempts, None, &at, None);
                append_event(&mut tx, id, "status", &data, &at).await?;
                CancelOutcome::Cancelled
            }
            JobStatus::Running => {
                sqlx::query("UPDATE jobs SET cancel_requested = 1 WHERE id = ?")
                    .bind(id)
                    .execute(&mut *tx)
                    .await?;
                CancelOutcome::Requested
            }
            status => CancelOutcome::AlreadyFinished(status),
        };
        tx.commit().await?;
        if outcome == CancelOutcome::Cancelled {
            self.notify(id);
        }
        Ok(outcome)
    }

    /// Puts a running job back in the queue (at its old place: the queue is
    /// ordered by submission). A job whose cancel was requested is cancelled
    /// instead. `attempt` restricts it to that attempt. Returns whether a
    /// job changed.
    pub async fn requeue(&self, id: &str, attempt: Option<i64>, reason: &str) -> StoreResult<bool> {
        let mut tx = self.write.begin().await?;
        let at = now();
        // Only the columns the decision needs: a running row whose progress
        // does not parse is still re-queued (and its progress cleared).
        let Some(row) =
            sqlx::query("SELECT status, attempts, cancel_requested FROM jobs WHERE id = ?")
                .bind(id)
                .fetch_optional(&mut *tx)
                .await?
        else {
            return Ok(false);
        };
        let attempts: i64 = column(&row, "attempts")?;
        let running = column::<String>(&row, "status")? == JobStatus::Running.as_str();
        if !running || attempt.is_some_and(|a| a != attempts) {
            return Ok(false);
        }
        let status = if column::<i64>(&row, "cancel_requested")? != 0 {
            JobStatus::Cancelled
        } else {
            JobStatus::Queued
        };
        let finished = status.is_terminal().then_some(at.as_str());
        sqlx::query(
            "UPDATE jobs SET status = ?, finished_at = ?, progress_json = NULL WHERE id = ?",
        )
        .bind(status.as_str())
        .bind(finished)
        .bind(id)
        .execute(&mut *tx)
        .await?;
        let data = status_data(status, attempts, None, &at, Some(reason));
        append_event(&mut tx, id, "status", &data, &at).await?;
        tx.commit().await?;
        self.notify(id);
        Ok(true)
    }

    /// Re-queues every job left `running` (by a crash or a shutdown). Returns
    /// their ids. A running row that cannot be read fails its job with
    /// `corrupt_job` instead of stopping the others' re-queue.
    pub async fn requeue_all_running(&self, reason: &str) -> StoreResult<Vec<String>> {
        let rows = sqlx::query(
            "SELECT seq, CAST(id AS TEXT) AS id FROM jobs WHERE status = 'running' ORDER BY seq",
        )
        .fetch_all(&self.write)
        .await?;
        let mut ids = Vec::new();
        for row in rows {
            let seq: i64 = row.try_get("seq")?;
            let id: String = row.try_get("id")?;
            match self.requeue(&id, None, reason).await {
                Ok(true) => ids.push(id),
                Ok(false) => {}
                Err(e) if e.is_row_corruption() => {
                    self.fail_unreadable(seq, &e.to_string()).await?
                }
                Err(e) => return Err(e),
            }
        }
        Ok(ids)
    }

    /// Fails the job of row `seq`, which cannot be read: status `failed`,
    /// code `corrupt_job`, its progress cleared, and a `status` event saying
    /// so when its event counter still works (the row's failure stands
    /// without it).
    async fn fail_unreadable(&self, seq: i64, message: &str) -> StoreResult<()> {
        let mut tx = self.write.begin().await?;
        let at = now();
        // CAST: an attempts value that is not a number reads as 0.
        let found = sqlx::query(
            "SELECT CAST(id AS TEXT) AS id, CAST(attempts AS INTEGER) AS attempt \
             FROM jobs WHERE seq = ?",
        )
        .bind(seq)
        .fetch_optional(&mut *tx)
        .await?;
        let Some(found) = found else {
            return Ok(());
        };
        let id: String = found.try_get("id")?;
        let attempt: i64 = found.try_get("attempt")?;
        let error = JobError {
            code: "corrupt_job".into(),
            message: format!("the job's stored row cannot be read ({message})"),
        };
        sqlx::query(
            "UPDATE jobs SET status = 'failed', finished_at = ?, progress_json = NULL, \
             error_code = ?, error_message = ? WHERE seq = ?",
        )
        .bind(&at)
        .bind(&error.code)
        .bind(&error.message)
        .bind(seq)
        .execute(&mut *tx)
        .await?;
        let data = status_data(JobStatus::Failed, attempt, Some(&error), &at, None);
        let mut event = sqlx::Acquire::begin(&mut *tx).await?;
        match append_event(&mut event, &id, "status", &data, &at).await {
            Ok(_) => event.commit().await?,
            Err(e) => {
                event.rollback().await?;
                tracing::warn!(job = %id, error = %e, "no event for the failed unreadable row");
            }
        }
        tx.commit().await?;
        self.notify(&id);
        tracing::error!(job = %id, error = %message, "unreadable job row: failed");
        Ok(())
    }

    /// The stored result JSON of a job (succeeded jobs only have one).
    pub async fn result_json(&self, id: &str) -> StoreResult<Option<String>> {
        let row = sqlx::query("SELECT result_json FROM jobs WHERE id = ?")
            .bind(id)
            .fetch_optional(&self.read)
            .await?;
        match row {
            Some(row) => Ok(row.try_get("result_json")?),
            None => Ok(None),
        }
    }
}

/// The data of a `status` event.
fn status_data(
    status: JobStatus,
    attempt: i64,
    error: Option<&JobError>,
    at: &str,
    reason: Option<&str>,
) -> String {
    let mut data = json!({
        "status": status,
        "attempt": attempt,
        "at": at,
        "error": error,
    });
    if let Some(reason) = reason {
        data["reason"] = json!(reason);
    }
    data.to_string()
}

/// Appends the job's next event; returns its id.
async fn append_event(
    tx: &mut Transaction<'_, Sqlite>,
    id: &str,
    kind: &str,
    data: &str,
    at: &str,
) -> StoreResult<i64> {
    let row = sqlx::query(
        "UPDATE jobs SET last_event = last_event + 1 WHERE id = ? RETURNING last_event",
    )
    .bind(id)
    .fetch_one(&mut **tx)
    .await?;
    let seq: i64 = column(&row, "last_event")?;
    sqlx::query(
        "INSERT INTO job_events (job_id, seq, kind, data, created_at) VALUES (?, ?, ?, ?, ?)",
    )
    .bind(id)
    .bind(seq)
    .bind(kind)
    .bind(data)
    .bind(at)
    .execute(&mut **tx)
    .await?;
    Ok(seq)
}

/// A column of a job row; a value of the wrong type is a corrupt row.
fn column<'r, T>(row: &'r SqliteRow, name: &str) -> StoreResult<T>
where
    T: sqlx::Decode<'r, Sqlite> + sqlx::Type<Sqlite>,
{
    row.try_get(name).map_err(|e| match e {
        sqlx::Error::ColumnDecode { .. } => StoreError::Corrupt(format!("{name}: {e}")),
        e => StoreError::Database(e),
    })
}

async fn fetch_job<'e, E>(executor: E, id: &str) -> StoreResult<Option<Job>>
where
    E: sqlx::Executor<'e, Database = Sqlite>,
{
    let row = sqlx::query(&format!("SELECT {JOB_COLUMNS} FROM jobs WHERE id = ?"))
        .bind(id)
        .fetch_optional(executor)
        .await?;
    row.as_ref().map(job_from_row).transpose()
}

fn job_from_row(row: &SqliteRow) -> StoreResult<Job> {
    let status: String = column(row, "status")?;
    let status = status
        .parse()
        .map_err(|e| StoreError::Corrupt(format!("status: {e}")))?;
    let progress: Option<String> = column(row, "progress_json")?;
    let progress = progress
        .map(|text| serde_json::from_str(&text))
        .transpose()
        .map_err(|e| StoreError::Corrupt(format!("progress_json: {e}")))?;
    let error_code: Option<String> = column(row, "error_code")?;
    let error_message: Option<String> = column(row, "error_message")?;
    let error = error_code.map(|code| JobError {
        code,
        message: error_message.unwrap_or_default(),
    });
    Ok(Job {
        id: column(row, "id")?,
        name: column(row, "name")?,
        status,
        case_json: column(row, "case_json")?,
        particles: column(row, "particles")?,
        duration: column(row, "duration")?,
        sample_interval: column(row, "sample_interval")?,
        created_at: column(row, "created_at")?,
        started_at: column(row, "started_at")?,
        finished_at: column(row, "finished_at")?,
        attempts: column(row, "attempts")?,
        cancel_requested: column::<i64>(row, "cancel_requested")? != 0,
        progress,
        error,
        last_event: column(row, "last_event")?,
    })
}
