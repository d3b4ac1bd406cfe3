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
