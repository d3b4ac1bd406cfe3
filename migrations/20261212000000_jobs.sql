-- Spout job store (see docs/service.md).
-- One row per job; `seq` orders the FIFO queue. `last_event` is the id of
-- the job's latest event, so event ids are monotonic per job.
CREATE TABLE jobs (
    seq              INTEGER PRIMARY KEY AUTOINCREMENT,
    id               TEXT    NOT NULL UNIQUE,
    name             TEXT    NOT NULL,
    status           TEXT    NOT NULL
                     CHECK (status IN ('queued', 'running', 'succeeded', 'failed', 'cancelled')),
    case_json        TEXT    NOT NULL,
    particles        INTEGER NOT NULL,
    duration         REAL    NOT NULL,
    sample_interval  REAL    NOT NULL,
    created_at       TEXT    NOT NULL,
    started_at       TEXT,
    finished_at      TEXT,
    attempts         INTEGER NOT NULL DEFAULT 0,
    cancel_requested INTEGER NOT NULL DEFAULT 0,
    progress_json    TEXT,
    error_code       TEXT,
    error_message    TEXT,
    result_json      TEXT,
    last_event       INTEGER NOT NULL DEFAULT 0
);

CREATE INDEX jobs_by_status ON jobs (status, seq);

-- Every event a job's SSE stream carries, stored so it can be replayed.
CREATE TABLE job_events (
    job_id     TEXT    NOT NULL REFERENCES jobs (id),
    seq        INTEGER NOT NULL,
    kind       TEXT    NOT NULL CHECK (kind IN ('status', 'progress')),
    data       TEXT    NOT NULL,
    created_at TEXT    NOT NULL,
    PRIMARY KEY (job_id, seq)
) WITHOUT ROWID;
