//! Service integration test 4 and the SIGTERM path: the real `spout-server`
//! binary (target/<profile>/spout-server, built by `cargo test --workspace`)
//! on 127.0.0.1:0 with a temp database, killed and restarted.

mod common;

use std::time::Duration;

use common::*;

fn check_ids(events: &[Sse]) {
    let ids: Vec<i64> = events.iter().map(|e| e.id).collect();
    assert_eq!(
        ids,
        (1..=events.len() as i64).collect::<Vec<_>>(),
        "no gap, no duplicate"
    );
}

/// Test 4: SIGKILL while a job runs; the restarted server re-queues and
/// reruns it; an SSE client resuming with Last-Event-ID sees every event
/// exactly once.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn sigkill_while_running_then_restart_requeues_and_resumes_events() {
    let _serial = SERIAL.lock().await;
    let dir = TempDir::new("kill");
    let db = dir.path().join("spout.db");
    let data = dir.path().join("data");
    let http = reqwest::Client::new();
    let mut first = Process::start(&db, &data, &["--threads-per-job", "1"]).await;
    let id = submit(&http, &first.url, &tiny_case(200, 0.6, 0.01, 21)).await;

    // Follow the job until a few samples are stored, then kill the server.
    let (before, closed) =
        read_events(&http, &first.url, &id, None, Duration::from_secs(60), |e| {
            e.iter().filter(|e| e.event == "progress").count() >= 3
        })
        .await;
    assert!(!closed);
    first.child.kill().await.expect("SIGKILL");
    let status = first.child.wait().await.expect("wait");
    assert!(!status.success(), "killed, not exited: {status:?}");
    let last_seen = before.last().map(|e| e.id).expect("events");

    let second = Process::start(&db, &data, &["--threads-per-job", "1"]).await;
    let (after, closed) = read_events(
        &http,
        &second.url,
        &id,
        Some(last_seen),
        Duration::from_secs(120),
        |_| false,
    )
    .await;
    assert!(closed, "the resumed stream ends with the terminal status");
    let all: Vec<Sse> = before.iter().chain(after.iter()).cloned().collect();
    check_ids(&all);
    let statuses: Vec<(String, i64)> = all
        .iter()
        .filter(|e| e.event == "status")
        .map(|e| {
            (
                e.data["status"].as_str().unwrap_or("?").to_string(),
                e.data["attempt"].as_i64().unwrap_or(-1),
            )
        })
        .collect();
    let expected: Vec<(String, i64)> = [
        ("queued", 0),
        ("running", 1),
        ("queued", 1),
        ("running", 2),
        ("succeeded", 2),
    ]
    .iter()
    .map(|(s, a)| (s.to_string(), *a))
    .collect();
    assert_eq!(statuses, expected);
    let requeued = all
        .iter()
        .find(|e| e.event == "status" && e.data["status"] == "queued" && e.data["attempt"] == 1)
        .expect("re-queue event");
    assert!(requeued.data["reason"].is_string());
    // The second attempt ran the whole case again.
    let rerun: Vec<&Sse> = all
        .iter()
        .filter(|e| e.event == "progress" && e.data["attempt"] == 2)
        .collect();
    assert!(rerun.len() >= 61, "{} samples", rerun.len());
    assert_eq!(rerun[0].data["t"], 0.0);

    let (status, job) = get(&http, &format!("{}/v1/jobs/{id}", second.url)).await;
    assert_eq!(status, 200);
    assert_eq!(job["status"], "succeeded");
    assert_eq!(job["attempts"], 2);
    let (status, result) = get(&http, &format!("{}/v1/jobs/{id}/result", second.url)).await;
    assert_eq!(status, 200);
    assert_eq!(result["seed"], 21);
    assert_eq!(result["status"], "completed");

    // A late client on the new server gets the whole history.
    let (history, closed) = read_events(
        &http,
        &second.url,
        &id,
        None,
        Duration::from_secs(10),
        |_| false,
    )
    .await;
    assert!(closed);
    assert_eq!(history, all);
    drop(second);
}

/// SIGTERM: the server stops taking jobs, puts the running job back in the
/// queue and exits 0; the next start runs it to the end.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn sigterm_requeues_the_running_job_and_exits_cleanly() {
    let _serial = SERIAL.lock().await;
    let dir = TempDir::new("term");
    let db = dir.path().join("spout.db");
    let data = dir.path().join("data");
    let http = reqwest::Client::new();
    let mut first = Process::start(&db, &data, &["--threads-per-job", "1"]).await;
    let running = submit(&http, &first.url, &tiny_case(200, 0.3, 0.01, 31)).await;
    let queued = submit(&http, &first.url, &tiny_case(150, 0.02, 0.01, 32)).await;
    wait_for(&http, &first.url, &running, Duration::from_secs(60), |j| {
        j["status"] == "running" && j["progress"].is_object()
    })
    .await;
    let pid = first.child.id().expect("pid") as i32;
    // SAFETY: kill(2) on our own child process.
    let sent = unsafe { libc::kill(pid, libc::SIGTERM) };
    assert_eq!(sent, 0);
    let status = tokio::time::timeout(Duration::from_secs(15), first.child.wait())
        .await
        .expect("exits soon after SIGTERM")
        .expect("wait");
    assert!(status.success(), "clean exit: {status:?}");

    let second = Process::start(&db, &data, &["--threads-per-job", "1"]).await;
    for id in [&running, &queued] {
        let job = wait_for(&http, &second.url, id, Duration::from_secs(60), |j| {
            j["status"] == "succeeded"
        })
        .await;
        let (events, closed) = read_events(
            &http,
            &second.url,
            id,
            None,
            Duration::from_secs(10),
            |_| false,
        )
        .await;
        assert!(closed);
        check_ids(&events);
        if id == &running {
            assert_eq!(job["attempts"], 2);
            let requeue = events
                .iter()
                .find(|e| {
                    e.event == "status" && e.data["status"] == "queued" && e.data["attempt"] == 1
                })
                .expect("re-queued at shutdown");
            assert!(
                requeue.data["reason"]
                    .as_str()
                    .unwrap_or("")
                    .contains("shut down")
            );
        } else {
            assert_eq!(
                job["attempts"], 1,
                "the queued job ran once, after the restart"
            );
        }
    }
    drop(second);
}

/// Writes one column of one job row from outside the service (a hand edit,
/// another program): SQLite keeps a non-numeric text in an INTEGER or REAL
/// column as text, which the store cannot read back.
async fn corrupt(db: &std::path::Path, id: &str, column: &str, value: &str) {
    let pool = sqlx::SqlitePool::connect(&format!("sqlite://{}", db.display()))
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

/// Queues a case straight into a store (as an earlier server accepted it).
async fn queue(store: &spout_server::store::Store, id: &str, case: &serde_json::Value) {
    let new = spout_server::store::NewJob {
        id: id.to_string(),
        name: case["name"].as_str().unwrap_or("case").to_string(),
        case_json: case.to_string(),
        particles: case["species"][0]["count"].as_i64().unwrap_or(0),
        duration: case["run"]["duration"].as_f64().unwrap_or(0.0),
        sample_interval: case["run"]["sample_interval"].as_f64().unwrap_or(0.0),
    };
    store.insert(&new).await.expect("insert");
}

/// Jobs queued under higher limits, then a restart with lower ones: the
/// worker applies the present limits when it starts a job, so the jobs now
/// over them fail with `limit_exceeded` naming the field, and the rest run.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_restart_with_lower_limits_fails_the_queued_jobs_over_them() {
    let _serial = SERIAL.lock().await;
    let dir = TempDir::new("limits");
    let db = dir.path().join("spout.db");
    let data = dir.path().join("data");
    let store = spout_server::store::Store::open(&db).await.expect("store");
    let ids: Vec<String> = (0..3)
        .map(|n| format!("00000000-0000-4000-8000-{n:012}"))
        .collect();
    queue(&store, &ids[0], &tiny_case(60, 0.05, 0.01, 50)).await;
    queue(&store, &ids[1], &tiny_case(120, 0.05, 0.01, 51)).await;
    queue(&store, &ids[2], &tiny_case(60, 0.3, 0.01, 52)).await;
    store.close().await;
    let local = Local::start(|config| {
        config.db = db.clone();
        config.data_dir = data.clone();
        config.max_particles = 100;
        config.max_duration = 0.2;
    })
    .await;
    let (http, url) = (&local.http, local.url.clone());
    let terminal = |j: &serde_json::Value| {
        ["succeeded", "failed", "cancelled"].contains(&j["status"].as_str().unwrap_or(""))
    };
    let mut ends = Vec::new();
    for id in &ids {
        let job = wait_for(http, &url, id, Duration::from_secs(120), terminal).await;
        ends.push((
            job["status"].as_str().unwrap_or("").to_string(),
            job["error"]["code"].as_str().unwrap_or("").to_string(),
            job["error"]["message"].as_str().unwrap_or("").to_string(),
        ));
    }
    assert_eq!((ends[0].0.as_str(), ends[0].1.as_str()), ("succeeded", ""));
    for (end, field) in ends[1..].iter().zip(["species", "run.duration"]) {
        assert_eq!(
            (end.0.as_str(), end.1.as_str()),
            ("failed", "limit_exceeded")
        );
        assert!(end.2.starts_with(field), "{end:?}");
    }
    local.stop().await;
}

/// A database with rows edited from outside: the server still starts, every
/// readable job is served and runs, each unreadable one fails on its own
/// (`corrupt_job`), and a job that did not succeed lists no artifacts even
/// when its folder holds files.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn unreadable_rows_fail_their_own_jobs_and_the_server_serves_the_rest() {
    use spout_server::store::Store;
    let _serial = SERIAL.lock().await;
    let dir = TempDir::new("corrupt");
    let db = dir.path().join("spout.db");
    let data = dir.path().join("data");
    let store = Store::open(&db).await.expect("store");
    let ids: Vec<String> = (0..4)
        .map(|n| format!("00000000-0000-4000-8000-{n:012}"))
        .collect();
    for (n, id) in ids.iter().enumerate() {
        queue(&store, id, &tiny_case(60, 0.05, 0.01, 40 + n as u64)).await;
    }
    // Jobs 0 and 1 left running by a crash, 2 and 3 queued.
    for _ in 0..2 {
        store.claim_next().await.expect("claim").expect("a job");
    }
    store.close().await;
    corrupt(&db, &ids[0], "progress_json", "{not json").await;
    corrupt(&db, &ids[1], "attempts", "many").await;
    corrupt(&db, &ids[2], "duration", "long").await;

    let local = Local::start(|config| {
        config.db = db.clone();
        config.data_dir = data.clone();
    })
    .await;
    let (http, url) = (&local.http, local.url.clone());
    // Job 0 (unparsable progress) was re-queued and runs; so does job 3.
    for id in [&ids[0], &ids[3]] {
        let job = wait_for(http, &url, id, Duration::from_secs(120), |j| {
            j["status"] == "succeeded"
        })
        .await;
        assert!(job["attempts"].as_i64() >= Some(1), "{job}");
    }
    // Jobs 1 and 2 failed on their own; their rows still cannot be read.
    for id in [&ids[1], &ids[2]] {
        let (status, body) = get(http, &format!("{url}/v1/jobs/{id}")).await;
        assert_eq!(status, 500, "{body}");
        assert_eq!(body["error"]["code"], "corrupt_job", "{body}");
    }
    let (status, listing) = get(http, &format!("{url}/v1/jobs")).await;
    assert_eq!(status, 200, "{listing}");
    let listed: Vec<&str> = listing["jobs"]
        .as_array()
        .map(|jobs| jobs.iter().filter_map(|j| j["id"].as_str()).collect())
        .unwrap_or_default();
    assert_eq!(listed, [ids[3].as_str(), ids[0].as_str()], "{listing}");
    let unreadable: Vec<&str> = listing["unreadable"]
        .as_array()
        .map(|rows| rows.iter().filter_map(|r| r["id"].as_str()).collect())
        .unwrap_or_default();
    assert_eq!(unreadable, [ids[2].as_str(), ids[1].as_str()], "{listing}");

    // Mended by hand, job 2 reads as failed with `corrupt_job`; files put in
    // its folder are not its artifacts.
    corrupt(&db, &ids[2], "duration", "0.05").await;
    let (status, job) = get(http, &format!("{url}/v1/jobs/{}", ids[2])).await;
    assert_eq!(status, 200, "{job}");
    assert_eq!(job["status"], "failed", "{job}");
    assert_eq!(job["error"]["code"], "corrupt_job", "{job}");
    let folder = data.join("jobs").join(&ids[2]);
    std::fs::create_dir_all(&folder).expect("folder");
    std::fs::write(folder.join("result.json"), "{}").expect("stray file");
    let (status, artifacts) = get(http, &format!("{url}/v1/jobs/{}/artifacts", ids[2])).await;
    assert_eq!(status, 200, "{artifacts}");
    assert_eq!(artifacts["artifacts"], serde_json::json!([]), "{artifacts}");
    let (status, body) = get(
        http,
        &format!("{url}/v1/jobs/{}/artifacts/result.json", ids[2]),
    )
    .await;
    assert_eq!(status, 404, "{body}");
    // The succeeded jobs' artifacts are all there, and no staging folder is left.
    let (_, artifacts) = get(http, &format!("{url}/v1/jobs/{}/artifacts", ids[3])).await;
    assert!(
        artifacts["artifacts"].as_array().map_or(0, Vec::len) >= 4,
        "{artifacts}"
    );
    let staging = std::fs::read_dir(data.join("jobs"))
        .expect("jobs folder")
        .filter_map(|e| e.ok()?.file_name().into_string().ok())
        .filter(|name| name.starts_with('.'))
        .count();
    assert_eq!(staging, 0);
    local.stop().await;
}

/// A server dropped without its shutdown (a panicking caller) stops its
/// solvers at their next poll: the running job goes back to the queue at
/// once instead of computing on for the rest of its 50 s.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_dropped_server_stops_its_solvers() {
    let _serial = SERIAL.lock().await;
    let mut local = Local::start(|_| {}).await;
    let id = submit(&local.http, &local.url, &tiny_case(150, 50.0, 0.05, 60)).await;
    wait_for(&local.http, &local.url, &id, Duration::from_secs(60), |j| {
        j["status"] == "running"
    })
    .await;
    drop(local.server.take());
    let store = spout_server::store::Store::open(&local.dir.path().join("spout.db"))
        .await
        .expect("store");
    let started = std::time::Instant::now();
    loop {
        let job = store.get(&id).await.expect("get").expect("job");
        if job.status == spout_server::store::JobStatus::Queued {
            break;
        }
        assert!(
            started.elapsed() < Duration::from_secs(20),
            "the dropped server's job still {:?}",
            job.status
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    store.close().await;
}
