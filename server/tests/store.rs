//! The job store on its own: the FIFO claim is atomic even when two stores
//! (two connections, as two server processes would have) claim from one
//! database at once, and event ids stay dense per job.

use std::collections::HashSet;

use spout_server::store::{JobStatus, NewJob, Outcome, Store};

fn temp_db(tag: &str) -> std::path::PathBuf {
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.subsec_nanos())
        .unwrap_or(0);
    let dir =
        std::env::temp_dir().join(format!("spout-store-{tag}-{}-{nanos}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    dir.join("spout.db")
}

fn job(n: usize) -> NewJob {
    NewJob {
        id: format!("00000000-0000-4000-8000-{n:012}"),
        name: format!("job-{n}"),
        case_json: "{}".into(),
        particles: 1,
        duration: 1.0,
        sample_interval: 0.1,
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn concurrent_claims_hand_out_each_job_once_in_fifo_order() {
    let path = temp_db("claim");
    let a = Store::open(&path).await.expect("open a");
    let b = Store::open(&path).await.expect("open b");
    for n in 0..60 {
        a.insert(&job(n)).await.expect("insert");
    }
    let mut claimers = Vec::new();
    for store in [a.clone(), b.clone(), a.clone(), b.clone()] {
        claimers.push(tokio::spawn(async move {
            let mut mine = Vec::new();
            while let Some(job) = store.claim_next().await.expect("claim") {
                assert_eq!(job.status, JobStatus::Running);
                assert_eq!(job.attempts, 1);
                mine.push(job.id);
            }
            mine
        }));
    }
    let mut all = Vec::new();
    for claimer in claimers {
        let mine = claimer.await.expect("join");
        let mut sorted = mine.clone();
        sorted.sort();
        assert_eq!(mine, sorted, "each claimer sees the queue in FIFO order");
        all.extend(mine);
    }
    let unique: HashSet<&String> = all.iter().collect();
    assert_eq!(all.len(), 60, "every job claimed");
    assert_eq!(unique.len(), 60, "no job claimed twice");
    assert!(a.claim_next().await.expect("claim").is_none());
    let _ = std::fs::remove_dir_all(path.parent().expect("dir"));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn events_are_dense_and_stale_attempts_are_ignored() {
    let path = temp_db("events");
    let store = Store::open(&path).await.expect("open");
    store.insert(&job(1)).await.expect("insert");
    let id = job(1).id;
    let claimed = store.claim_next().await.expect("claim").expect("a job");
    assert_eq!(claimed.attempts, 1);
    for k in 0..5 {
        let seq = store
            .add_progress(&id, 1, &serde_json::json!({"t": k}))
            .await
            .expect("progress");
        assert_eq!(seq, Some(3 + k));
    }
    // A crash: the job goes back to the queue; the old attempt can no longer write.
    assert_eq!(
        store.requeue_all_running("test").await.expect("requeue"),
        vec![id.as_str()]
    );
    assert_eq!(
        store
            .add_progress(&id, 1, &serde_json::json!({}))
            .await
            .expect("progress"),
        None
    );
    let done = Outcome {
        status: JobStatus::Succeeded,
        error: None,
        result_json: Some("{}".into()),
    };
    assert!(!store.finish(&id, 1, &done).await.expect("finish"));
    let again = store
        .claim_next()
        .await
        .expect("claim")
        .expect("requeued job");
    assert_eq!(again.attempts, 2);
    assert!(store.finish(&id, 2, &done).await.expect("finish"));
    let events = store.events_after(&id, 0).await.expect("events");
    let seqs: Vec<i64> = events.iter().map(|e| e.seq).collect();
    assert_eq!(seqs, (1..=events.len() as i64).collect::<Vec<_>>());
    let kinds: Vec<&str> = events.iter().map(|e| e.kind.as_str()).collect();
    assert_eq!(
        kinds,
        [
            "status", "status", "progress", "progress", "progress", "progress", "progress",
            "status", "status", "status"
        ]
    );
    assert_eq!(store.events_after(&id, 8).await.expect("events").len(), 2);
    let job = store.get(&id).await.expect("get").expect("job");
    assert_eq!(job.status, JobStatus::Succeeded);
    assert_eq!(job.last_event, 10);
    let _ = std::fs::remove_dir_all(path.parent().expect("dir"));
}

/// Writes one column of one job row from outside the service, as a hand edit
/// or another program would (SQLite keeps a non-numeric text in an INTEGER
/// or REAL column as text).
async fn corrupt(path: &std::path::Path, id: &str, column: &str, value: &str) {
    let pool = sqlx::SqlitePool::connect(&format!("sqlite://{}", path.display()))
        .await
        .expect("raw connection");
    sqlx::query(&format!("UPDATE jobs SET {column} = ? WHERE id = ?"))
        .bind(value)
        .bind(id)
        .execute(&pool)
        .await
        .expect("raw update");
    pool.close().await;
}

fn status_events(events: &[spout_server::store::JobEvent]) -> Vec<String> {
    events
        .iter()
        .filter(|e| e.kind == "status")
        .map(|e| {
            let data: serde_json::Value = serde_json::from_str(&e.data).expect("event json");
            data["status"].as_str().unwrap_or("?").to_string()
        })
        .collect()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_unreadable_row_fails_its_own_job_and_no_other() {
    let path = temp_db("corrupt");
    let store = Store::open(&path).await.expect("open");
    for n in 0..6 {
        store.insert(&job(n)).await.expect("insert");
    }
    let id = |n: usize| job(n).id;

    // The listing names the unreadable row apart instead of failing.
    corrupt(&path, &id(0), "particles", "lots").await;
    let listing = store.list(None, 100).await.expect("list");
    assert_eq!(listing.jobs.len(), 5);
    assert_eq!(listing.unreadable.len(), 1);
    assert_eq!(listing.unreadable[0].id, id(0));
    assert!(
        listing.unreadable[0].error.starts_with("particles"),
        "{:?}",
        listing.unreadable[0]
    );
    assert!(
        store.get(&id(0)).await.is_err(),
        "one job's read still fails"
    );

    // The claim fails the unreadable job and hands out the next one; a
    // queued row's stale progress is cleared by its claim.
    corrupt(&path, &id(1), "progress_json", "{not json").await;
    let claimed = store.claim_next().await.expect("claim").expect("a job");
    assert_eq!(claimed.id, id(1));
    assert_eq!(claimed.progress, None);
    // The claim of the unreadable row was rolled back: queued, then failed.
    assert_eq!(
        status_events(&store.events_after(&id(0), 0).await.expect("events")),
        ["queued", "failed"]
    );
    let failed = store.list(Some(JobStatus::Failed), 10).await.expect("list");
    assert!(failed.jobs.is_empty(), "its row is still unreadable");
    assert_eq!(failed.unreadable.len(), 1);
    corrupt(&path, &id(0), "particles", "1").await;
    let job0 = store.get(&id(0)).await.expect("get").expect("job 0");
    assert_eq!(job0.status, JobStatus::Failed);
    assert_eq!(
        job0.error.as_ref().map(|e| e.code.as_str()),
        Some("corrupt_job")
    );

    // Left running by a crash: an unparsable progress is re-queued (and
    // cleared), an unreadable attempt count fails its job, and neither stops
    // the others from going back to the queue.
    for n in 2..5 {
        let claimed = store.claim_next().await.expect("claim").expect("a job");
        assert_eq!(claimed.id, id(n));
    }
    corrupt(&path, &id(1), "progress_json", "{not json").await;
    corrupt(&path, &id(3), "attempts", "many").await;
    let requeued = store.requeue_all_running("test").await.expect("requeue");
    assert_eq!(requeued, [id(1), id(2), id(4)]);
    let job1 = store.get(&id(1)).await.expect("get").expect("job 1");
    assert_eq!((job1.status, job1.progress), (JobStatus::Queued, None));
    assert_eq!(
        status_events(&store.events_after(&id(3), 0).await.expect("events")),
        ["queued", "running", "failed"]
    );
    let running = store
        .list(Some(JobStatus::Running), 10)
        .await
        .expect("list");
    assert!(running.jobs.is_empty() && running.unreadable.is_empty());
    let _ = std::fs::remove_dir_all(path.parent().expect("dir"));
}

/// A job's event counter edited out of step with its events (text, or a
/// fraction): the event a claim or a re-queue appends cannot be stored, so
/// the job fails with `corrupt_job` (its failure stored even without an
/// event) and the others go on.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_event_counter_out_of_step_fails_its_job_and_no_other() {
    let path = temp_db("counter");
    let store = Store::open(&path).await.expect("open");
    for n in 0..3 {
        store.insert(&job(n)).await.expect("insert");
    }
    let id = |n: usize| job(n).id;
    corrupt(&path, &id(0), "last_event", "x").await;
    let claimed = store.claim_next().await.expect("claim").expect("a job");
    assert_eq!(claimed.id, id(1));
    let claimed = store.claim_next().await.expect("claim").expect("a job");
    assert_eq!(claimed.id, id(2));
    corrupt(&path, &id(2), "last_event", "2.5").await;
    let requeued = store.requeue_all_running("test").await.expect("requeue");
    assert_eq!(requeued, [id(1)]);
    let failed = store.list(Some(JobStatus::Failed), 10).await.expect("list");
    let mut unreadable: Vec<&str> = failed.unreadable.iter().map(|u| u.id.as_str()).collect();
    unreadable.sort();
    assert_eq!(unreadable, [id(0).as_str(), id(2).as_str()]);
    assert!(failed.jobs.is_empty());
    let _ = std::fs::remove_dir_all(path.parent().expect("dir"));
}
