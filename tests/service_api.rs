//! Service integration tests (issue 5, tests 1, 2, 3, 5 and 6, plus the
//! OpenAPI document): a real server in-process on 127.0.0.1:0 with a temp
//! database, driven over HTTP. Test 4 (SIGKILL, restart) is in
//! `service_restart.rs` because it needs a real process.

mod common;

use std::time::{Duration, Instant};

use common::*;
use serde_json::{Value, json};
use spout_solver::result::particles_csv;
use spout_solver::simulation::NoObserver;
use spout_solver::{Case, Simulation};

/// `spout run`'s computation of result.json and particles_final.csv, in-process.
fn reference_run(case: &Value) -> (Value, String) {
    let case = Case::from_json(&case.to_string()).expect("case parses");
    let scene = case.validate().expect("case is valid");
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .expect("pool");
    pool.install(|| {
        let mut sim = Simulation::new(scene);
        let result = sim.run(&mut NoObserver).expect("reference run");
        let json = serde_json::to_string_pretty(&result).expect("serialize");
        (
            serde_json::from_str(&json).expect("reparse"),
            particles_csv(&sim),
        )
    })
}

/// A result record without its wall-clock figures.
fn without_timing(mut result: Value) -> Value {
    if let Some(obj) = result.as_object_mut() {
        obj.remove("timing");
    }
    if let Some(settling) = result.get_mut("settling").and_then(Value::as_object_mut) {
        settling.remove("wall_s");
    }
    result
}

fn statuses(events: &[Sse]) -> Vec<String> {
    events
        .iter()
        .filter(|e| e.event == "status")
        .map(|e| e.data["status"].as_str().unwrap_or("?").to_string())
        .collect()
}

/// Test 1: submit → SSE to the end → result equal to `spout run` of the
/// same case and seed; artifacts present; late clients get the history.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn submit_stream_to_end_and_result_matches_offline_run() {
    let _serial = SERIAL.lock().await;
    let local = Local::start(|c| c.threads_per_job = Some(2)).await;
    let http = &local.http;
    let base = &local.url;
    let case = tiny_case(200, 0.05, 0.005, 7);

    let response = http
        .post(format!("{base}/v1/jobs"))
        .json(&case)
        .send()
        .await
        .expect("submit");
    assert_eq!(response.status().as_u16(), 201);
    let location = response
        .headers()
        .get("location")
        .and_then(|v| v.to_str().ok())
        .expect("Location header")
        .to_string();
    let job: Value = response.json().await.expect("job JSON");
    let id = job["id"].as_str().expect("id").to_string();
    assert_eq!(job["status"], "queued");
    assert_eq!(location, format!("/v1/jobs/{id}"));

    let (events, closed) =
        read_events(http, base, &id, None, Duration::from_secs(60), |_| false).await;
    assert!(closed, "the stream closes after the terminal status");
    let ids: Vec<i64> = events.iter().map(|e| e.id).collect();
    assert_eq!(
        ids,
        (1..=events.len() as i64).collect::<Vec<_>>(),
        "ids 1..N"
    );
    assert_eq!(statuses(&events), ["queued", "running", "succeeded"]);
    let progress: Vec<&Sse> = events.iter().filter(|e| e.event == "progress").collect();
    // t = 0, every 0.005 s, and the last step: at least 11 samples.
    assert!(progress.len() >= 11, "{events:?}");
    for p in &progress {
        for key in ["t", "fraction", "wall_s", "bed_height"] {
            assert!(p.data[key].is_number(), "progress.{key}: {}", p.data);
        }
        // One species: no Lacey index (see the binary test below).
        assert!(p.data["mixing_index"].is_null());
        assert!(p.data["pressure_drop"].is_null());
    }
    let last = progress.last().expect("progress");
    assert!(
        last.data["fraction"].as_f64().unwrap_or(0.0) > 0.999,
        "{}",
        last.data
    );

    let (status, served) = get(http, &format!("{base}/v1/jobs/{id}/result")).await;
    assert_eq!(status, 200);
    let (expected, expected_csv) = reference_run(&case);
    assert_eq!(without_timing(served.clone()), without_timing(expected));
    assert_eq!(served["timing"]["threads"], 2);
    // One progress event per sample of the run, at the same times.
    let sample_times: Vec<&Value> = served["bed_height"]["series"]
        .as_array()
        .expect("series")
        .iter()
        .map(|p| &p[0])
        .collect();
    let progress_times: Vec<&Value> = progress.iter().map(|p| &p.data["t"]).collect();
    assert_eq!(progress_times, sample_times);

    let (status, job) = get(http, &format!("{base}/v1/jobs/{id}")).await;
    assert_eq!(status, 200);
    assert_eq!(job["status"], "succeeded");
    assert_eq!(job["attempts"], 1);
    assert!(job["started_at"].is_string() && job["finished_at"].is_string());
    assert_eq!(job["progress"]["t"], last.data["t"]);

    // Artifacts: the same final state as `spout run`, series, VTK and SVG.
    let (status, listing) = get(http, &format!("{base}/v1/jobs/{id}/artifacts")).await;
    assert_eq!(status, 200);
    let names: Vec<&str> = listing["artifacts"]
        .as_array()
        .expect("artifacts")
        .iter()
        .filter_map(|a| a["name"].as_str())
        .collect();
    assert_eq!(
        names,
        [
            "bed_height.csv",
            "bed_height.svg",
            "particles_final.csv",
            "particles_final.vtk",
            "result.json"
        ]
    );
    let fetch = |name: &str| {
        let url = format!("{base}/v1/jobs/{id}/artifacts/{name}");
        async move {
            let r = http.get(url).send().await.expect("artifact");
            assert_eq!(r.status().as_u16(), 200);
            r.text().await.expect("text")
        }
    };
    assert_eq!(fetch("particles_final.csv").await, expected_csv);
    let stored: Value = serde_json::from_str(&fetch("result.json").await).expect("json");
    assert_eq!(stored, served);
    let vtk = fetch("particles_final.vtk").await;
    assert!(vtk.starts_with("# vtk DataFile Version 3.0\n"));
    assert!(vtk.contains("DATASET POLYDATA\nPOINTS 200 double\n"));
    assert!(vtk.contains("SCALARS diameter double 1") && vtk.contains("SCALARS species int 1"));
    // Both vector fields: 200 rows of three finite numbers each.
    for name in ["velocity", "angular_velocity"] {
        let block = vtk
            .split(&format!("VECTORS {name} double\n"))
            .nth(1)
            .unwrap_or_else(|| panic!("no {name} in the VTK file"));
        let rows: Vec<&str> = block.lines().take(200).collect();
        assert_eq!(rows.len(), 200, "{name}");
        for row in rows {
            let v: Vec<f64> = row.split(' ').filter_map(|c| c.parse().ok()).collect();
            assert!(
                v.len() == 3 && v.iter().all(|c| c.is_finite()),
                "{name}: {row:?}"
            );
        }
    }
    let csv = fetch("bed_height.csv").await;
    assert_eq!(csv.lines().count(), 1 + progress.len());
    assert!(fetch("bed_height.svg").await.starts_with("<svg"));

    // A late client gets the whole history, then the end; one resuming
    // after event k gets k+1.. exactly.
    let (again, closed) =
        read_events(http, base, &id, None, Duration::from_secs(10), |_| false).await;
    assert!(closed);
    assert_eq!(again, events);
    let (tail, closed) =
        read_events(http, base, &id, Some(5), Duration::from_secs(10), |_| false).await;
    assert!(closed);
    assert_eq!(tail, events[5..].to_vec());
    let (none, closed) = read_events(
        http,
        base,
        &id,
        Some(events.len() as i64),
        Duration::from_secs(10),
        |_| false,
    )
    .await;
    assert!(closed && none.is_empty());
    local.stop().await;
}

/// A binary mixture streams its Lacey index with every progress event, and
/// the job keeps the M(t) series and chart as artifacts.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_binary_job_streams_its_mixing_index() {
    let _serial = SERIAL.lock().await;
    let local = Local::start(|c| c.threads_per_job = Some(1)).await;
    let http = &local.http;
    let base = &local.url;
    let mut case = tiny_case(100, 0.02, 0.005, 11);
    case["species"] = json!([
        {"name": "flotsam", "diameter": 0.002, "density": 1000.0, "count": 100},
        {"name": "jetsam", "diameter": 0.002, "density": 2500.0, "count": 100}
    ]);
    case["mixing"] = json!({"cells": [2, 4]});
    let id = submit(http, base, &case).await;
    let (events, closed) =
        read_events(http, base, &id, None, Duration::from_secs(60), |_| false).await;
    assert!(closed);
    assert_eq!(statuses(&events), ["queued", "running", "succeeded"]);
    let progress: Vec<&Sse> = events.iter().filter(|e| e.event == "progress").collect();
    assert!(progress.len() >= 5, "{events:?}");
    for p in &progress {
        let m = p.data["mixing_index"]
            .as_f64()
            .expect("a number for a binary bed");
        assert!((-0.5..=1.5).contains(&m), "M = {m}");
    }
    let (status, served) = get(http, &format!("{base}/v1/jobs/{id}/result")).await;
    assert_eq!(status, 200);
    let series = served["mixing"]["series"]
        .as_array()
        .expect("mixing series");
    assert_eq!(series.len(), progress.len());
    assert!(served["mixing"]["fit"].is_string(), "{}", served["mixing"]);
    let (status, listing) = get(http, &format!("{base}/v1/jobs/{id}/artifacts")).await;
    assert_eq!(status, 200);
    let names: Vec<&str> = listing["artifacts"]
        .as_array()
        .expect("artifacts")
        .iter()
        .filter_map(|a| a["name"].as_str())
        .collect();
    assert!(names.contains(&"mixing_index.csv") && names.contains(&"mixing_index.svg"));
    local.stop().await;
}

/// Test 2: 20 submissions with --workers 2: all succeed, none lost or run
/// twice, claimed in submission order.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn twenty_jobs_on_two_workers_all_succeed_once() {
    let _serial = SERIAL.lock().await;
    let local = Local::start(|c| c.workers = 2).await;
    let http = &local.http;
    let base = &local.url;
    let mut ids = Vec::new();
    for seed in 0..20u64 {
        ids.push(submit(http, base, &tiny_case(150, 0.02, 0.01, 100 + seed)).await);
    }
    let mut started = Vec::new();
    for (k, id) in ids.iter().enumerate() {
        let job = wait_for(http, base, id, Duration::from_secs(120), |j| {
            j["status"] != "queued" && j["status"] != "running"
        })
        .await;
        assert_eq!(job["status"], "succeeded", "{job}");
        assert_eq!(job["attempts"], 1, "run once: {job}");
        started.push(job["started_at"].as_str().unwrap_or("").to_string());
        let (events, closed) =
            read_events(http, base, id, None, Duration::from_secs(10), |_| false).await;
        assert!(closed);
        assert_eq!(statuses(&events), ["queued", "running", "succeeded"]);
        let (status, result) = get(http, &format!("{base}/v1/jobs/{id}/result")).await;
        assert_eq!(status, 200);
        assert_eq!(result["seed"], 100 + k as u64, "each job ran its own case");
        assert_eq!(result["name"], format!("tiny-{}", 100 + k));
    }
    let mut sorted = started.clone();
    sorted.sort();
    assert_eq!(started, sorted, "FIFO: claimed in submission order");
    let (_, all) = get(http, &format!("{base}/v1/jobs?limit=1000")).await;
    assert_eq!(all["jobs"].as_array().map(Vec::len), Some(20));
    let (_, done) = get(http, &format!("{base}/v1/jobs?status=succeeded&limit=5")).await;
    assert_eq!(done["jobs"].as_array().map(Vec::len), Some(5));
    assert_eq!(
        done["jobs"][0]["id"].as_str(),
        ids.last().map(String::as_str)
    );
    local.stop().await;
}

/// Test 3: cancel a running job (stops within max(sample interval, 2 s) of
/// wall time) and a queued one (at once, never runs).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn cancel_running_and_queued_jobs() {
    let _serial = SERIAL.lock().await;
    let local = Local::start(|c| c.workers = 1).await;
    let http = &local.http;
    let base = &local.url;
    let long = tiny_case(200, 30.0, 0.01, 1);
    let running = submit(http, base, &long).await;
    let queued = submit(http, base, &long).await;

    wait_for(http, base, &running, Duration::from_secs(60), |j| {
        j["status"] == "running" && j["progress"].is_object()
    })
    .await;
    let (status, job) = get(http, &format!("{base}/v1/jobs/{queued}")).await;
    assert_eq!((status, job["status"].as_str()), (200, Some("queued")));

    // Queued: cancelled at once.
    let (status, job) =
        post_json(http, &format!("{base}/v1/jobs/{queued}/cancel"), &json!({})).await;
    assert_eq!(status, 202, "{job}");
    assert_eq!(job["status"], "cancelled");
    assert_eq!(job["attempts"], 0);
    let (events, closed) =
        read_events(http, base, &queued, None, Duration::from_secs(5), |_| false).await;
    assert!(closed);
    assert_eq!(statuses(&events), ["queued", "cancelled"]);
    let (status, body) =
        post_json(http, &format!("{base}/v1/jobs/{queued}/cancel"), &json!({})).await;
    assert_eq!(status, 409);
    assert_eq!(body["error"]["code"], "already_finished");
    let (status, body) = get(http, &format!("{base}/v1/jobs/{queued}/result")).await;
    assert_eq!(
        (status, body["error"]["code"].as_str()),
        (409, Some("no_result"))
    );

    // Running: stops within max(one sample interval of wall time, 2 s).
    let (status, body) = get(http, &format!("{base}/v1/jobs/{running}/result")).await;
    assert_eq!(
        (status, body["error"]["code"].as_str()),
        (409, Some("not_finished"))
    );
    let asked = Instant::now();
    let (status, job) = post_json(
        http,
        &format!("{base}/v1/jobs/{running}/cancel"),
        &json!({}),
    )
    .await;
    assert_eq!(status, 202, "{job}");
    assert_eq!(job["cancel_requested"], true);
    let job = wait_for(http, base, &running, Duration::from_secs(10), |j| {
        j["status"] != "running"
    })
    .await;
    let took = asked.elapsed();
    assert_eq!(job["status"], "cancelled", "{job}");
    assert!(took < Duration::from_secs(2), "cancel took {took:?}");
    let (events, closed) = read_events(http, base, &running, None, Duration::from_secs(5), |_| {
        false
    })
    .await;
    assert!(closed);
    assert_eq!(statuses(&events), ["queued", "running", "cancelled"]);
    assert!(events.iter().any(|e| e.event == "progress"));

    // The worker is free again: a new job runs.
    let next = submit(http, base, &tiny_case(150, 0.02, 0.01, 2)).await;
    let job = wait_for(http, base, &next, Duration::from_secs(60), |j| {
        j["status"] == "succeeded"
    })
    .await;
    assert_eq!(job["attempts"], 1);
    local.stop().await;
}

/// One bad request: what it is, its body or path, and the expected status,
/// error code and error field.
type Refusal<T> = (&'static str, T, u16, &'static str, Option<&'static str>);

/// Test 5: bad requests get the documented status, code and field, never
/// touch the job table, and the server keeps serving.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bad_requests_are_refused_with_their_field() {
    let _serial = SERIAL.lock().await;
    let local = Local::start(|c| {
        c.max_particles = 250;
        c.max_duration = 1.0;
    })
    .await;
    let http = &local.http;
    let base = &local.url;
    let good = tiny_case(150, 0.02, 0.01, 3);
    let id = submit(http, base, &good).await;
    wait_for(http, base, &id, Duration::from_secs(60), |j| {
        j["status"] == "succeeded"
    })
    .await;
    let count = || async {
        let (_, all) = get(http, &format!("{base}/v1/jobs?limit=1000")).await;
        all["jobs"].as_array().map(Vec::len).unwrap_or(0)
    };
    let before = count().await;
    assert_eq!(before, 1);

    let with = |edit: &dyn Fn(&mut Value)| {
        let mut case = good.clone();
        edit(&mut case);
        case.to_string().into_bytes()
    };
    let mut huge = good.clone();
    huge["name"] = json!("x".repeat(2 * 1024 * 1024));
    let submissions: Vec<Refusal<Vec<u8>>> = vec![
        (
            "not JSON",
            b"{this is not json".to_vec(),
            400,
            "invalid_json",
            None,
        ),
        ("empty body", Vec::new(), 400, "invalid_json", None),
        (
            "not UTF-8",
            vec![0xff, 0xfe, b'{'],
            400,
            "invalid_json",
            None,
        ),
        (
            "an array, not a case",
            b"[1, 2]".to_vec(),
            422,
            "schema_violation",
            None,
        ),
        ("JSON null", b"null".to_vec(), 422, "schema_violation", None),
        (
            "wrong type",
            with(&|c| c["bed"]["width"] = json!("wide")),
            422,
            "schema_violation",
            Some("bed.width"),
        ),
        (
            "missing field",
            with(&|c| {
                c.as_object_mut().map(|o| o.remove("run"));
            }),
            422,
            "schema_violation",
            Some("run"),
        ),
        (
            "unknown field",
            with(&|c| c["colour"] = json!("blue")),
            422,
            "schema_violation",
            Some("colour"),
        ),
        (
            "unknown nested field",
            with(&|c| c["species"][0]["colour"] = json!(1)),
            422,
            "schema_violation",
            Some("species[0].colour"),
        ),
        (
            "negative diameter",
            with(&|c| c["species"][0]["diameter"] = json!(-0.002)),
            422,
            "invalid_case",
            Some("species[0].diameter"),
        ),
        (
            "zero width",
            with(&|c| c["bed"]["width"] = json!(0.0)),
            422,
            "invalid_case",
            Some("bed.width"),
        ),
        (
            "zero sample interval",
            with(&|c| c["run"]["sample_interval"] = json!(0.0)),
            422,
            "invalid_case",
            Some("run.sample_interval"),
        ),
        (
            "more particles than fit",
            with(&|c| {
                c["species"][0]["count"] = json!(200);
                c["bed"]["height"] = json!(0.01);
            }),
            422,
            "invalid_case",
            Some("species"),
        ),
        (
            "unstable dt",
            with(&|c| c["numerics"] = json!({"dt_dem": 0.001})),
            422,
            "invalid_case",
            Some("numerics.dt_dem"),
        ),
        (
            "unknown inlet kind",
            with(&|c| c["bed"]["inlet"] = json!({"kind": "sideways"})),
            422,
            "schema_violation",
            Some("bed.inlet.kind"),
        ),
        (
            "gas on without a flow rate",
            with(&|c| c["physics"]["gas"] = json!(true)),
            422,
            "invalid_case",
            Some("gas.superficial_velocity"),
        ),
        (
            "particle limit",
            with(&|c| c["species"][0]["count"] = json!(300)),
            422,
            "limit_exceeded",
            Some("species"),
        ),
        (
            "a count no machine holds",
            with(&|c| c["species"][0]["count"] = json!(1_000_000_000_000u64)),
            422,
            "limit_exceeded",
            Some("species"),
        ),
        (
            "counts whose sum overflows",
            with(&|c| {
                let mut second = c["species"][0].clone();
                second["name"] = json!("second");
                c["species"][0]["count"] = json!(1u64 << 63);
                second["count"] = json!(1u64 << 63);
                if let Some(species) = c["species"].as_array_mut() {
                    species.push(second);
                }
            }),
            422,
            "limit_exceeded",
            Some("species"),
        ),
        (
            "a bed 10 km across",
            with(&|c| {
                c["bed"]["width"] = json!(1e4);
                c["bed"]["depth"] = json!(1e4);
            }),
            422,
            "invalid_case",
            Some("bed.width"),
        ),
        (
            "duration limit",
            with(&|c| c["run"]["duration"] = json!(2.0)),
            422,
            "limit_exceeded",
            Some("run.duration"),
        ),
        (
            "2 MiB body",
            huge.to_string().into_bytes(),
            413,
            "body_too_large",
            None,
        ),
    ];
    for (what, body, status, code, field) in submissions {
        let (got, error) = post_raw(http, &format!("{base}/v1/jobs"), body).await;
        assert_eq!(got, status, "{what}: {error}");
        assert_eq!(error["error"]["code"], code, "{what}: {error}");
        assert!(error["error"]["message"].is_string(), "{what}: {error}");
        assert_eq!(error["error"]["field"].as_str(), field, "{what}: {error}");
    }
    // The server reads no more of a body that is too large, so it closes
    // that connection and says so: a pooling client must not send its next
    // request into it (this test's GETs below used to meet a closed
    // connection now and then).
    let refused = http
        .post(format!("{base}/v1/jobs"))
        .header("content-type", "application/json")
        .body(huge.to_string().into_bytes())
        .send()
        .await
        .expect("POST answers");
    assert_eq!(refused.status().as_u16(), 413);
    assert_eq!(
        refused
            .headers()
            .get("connection")
            .and_then(|v| v.to_str().ok()),
        Some("close")
    );

    let gets: Vec<Refusal<String>> = vec![
        (
            "unknown job id",
            format!("/v1/jobs/{}", "0b4f6f0e-5d6c-4c7a-9d7e-3c1f2a9b8e70"),
            404,
            "unknown_job",
            Some("id"),
        ),
        (
            "id not a UUID",
            "/v1/jobs/nope".into(),
            404,
            "unknown_job",
            Some("id"),
        ),
        (
            "events of an unknown job",
            "/v1/jobs/nope/events".into(),
            404,
            "unknown_job",
            Some("id"),
        ),
        (
            "result of an unknown job",
            "/v1/jobs/0b4f6f0e-5d6c-4c7a-9d7e-3c1f2a9b8e70/result".into(),
            404,
            "unknown_job",
            Some("id"),
        ),
        (
            "artifact ../spout.db",
            format!("/v1/jobs/{id}/artifacts/..%2Fspout.db"),
            400,
            "invalid_artifact_name",
            Some("name"),
        ),
        (
            "artifact ../../spout.db",
            format!("/v1/jobs/{id}/artifacts/..%2F..%2Fspout.db"),
            400,
            "invalid_artifact_name",
            Some("name"),
        ),
        (
            "hidden artifact",
            format!("/v1/jobs/{id}/artifacts/.spout.db"),
            400,
            "invalid_artifact_name",
            Some("name"),
        ),
        (
            "artifact ..\\spout.db",
            format!("/v1/jobs/{id}/artifacts/..%5Cspout.db"),
            400,
            "invalid_artifact_name",
            Some("name"),
        ),
        (
            "absolute artifact path",
            format!("/v1/jobs/{id}/artifacts/%2Fetc%2Fpasswd"),
            400,
            "invalid_artifact_name",
            Some("name"),
        ),
        (
            "unknown artifact",
            format!("/v1/jobs/{id}/artifacts/nope.csv"),
            404,
            "unknown_artifact",
            Some("name"),
        ),
        (
            "unknown status filter",
            "/v1/jobs?status=done".into(),
            400,
            "invalid_parameter",
            Some("status"),
        ),
        (
            "zero limit",
            "/v1/jobs?limit=0".into(),
            400,
            "invalid_parameter",
            Some("limit"),
        ),
        ("unknown route", "/v2/jobs".into(), 404, "no_route", None),
    ];
    for (what, path, status, code, field) in gets {
        let (got, error) = get(http, &format!("{base}{path}")).await;
        assert_eq!(got, status, "{what}: {error}");
        assert_eq!(error["error"]["code"], code, "{what}: {error}");
        assert_eq!(error["error"]["field"].as_str(), field, "{what}: {error}");
    }
    // A path escape the URL itself normalises away never reaches a file.
    let (got, error) = get(
        http,
        &format!("{base}/v1/jobs/{id}/artifacts/../../../spout.db"),
    )
    .await;
    assert_eq!(got, 404, "{error}");
    assert!(error["error"]["code"].is_string());

    // Not an integer, or bytes that are not visible ASCII (refused too, not
    // read as "none").
    let not_ascii = reqwest::header::HeaderValue::from_bytes(&[0xC3, 0xA9]).expect("obs-text");
    for last_event_id in [
        reqwest::header::HeaderValue::from_static("seven"),
        not_ascii,
    ] {
        let response = http
            .get(format!("{base}/v1/jobs/{id}/events"))
            .header("Last-Event-ID", last_event_id.clone())
            .send()
            .await
            .expect("events");
        assert_eq!(response.status().as_u16(), 400, "{last_event_id:?}");
        let error: Value = response.json().await.expect("json");
        assert_eq!(error["error"]["code"], "invalid_last_event_id", "{error}");
        assert_eq!(error["error"]["field"], "Last-Event-ID", "{error}");
    }
    let response = http
        .delete(format!("{base}/v1/jobs"))
        .send()
        .await
        .expect("delete");
    assert_eq!(response.status().as_u16(), 405);
    let error: Value = response.json().await.expect("json");
    assert_eq!(error["error"]["code"], "method_not_allowed");
    let (status, error) = post_json(
        http,
        &format!("{base}/v1/jobs/0b4f6f0e-5d6c-4c7a-9d7e-3c1f2a9b8e70/cancel"),
        &json!({}),
    )
    .await;
    assert_eq!(
        (status, error["error"]["code"].as_str()),
        (404, Some("unknown_job"))
    );

    assert_eq!(
        count().await,
        before,
        "bad requests leave the job table unchanged"
    );
    let (status, health) = get(http, &format!("{base}/healthz")).await;
    assert_eq!((status, health["status"].as_str()), (200, Some("ok")));
    local.stop().await;
}

/// Test 6: while two jobs keep both cores busy, GET /v1/jobs answers in
/// under 100 ms (median of 20).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn listing_stays_fast_while_two_jobs_run() {
    let _serial = SERIAL.lock().await;
    let local = Local::start(|c| {
        c.workers = 2;
        c.threads_per_job = Some(1);
    })
    .await;
    let http = &local.http;
    let base = &local.url;
    let a = submit(http, base, &tiny_case(300, 30.0, 0.005, 11)).await;
    let b = submit(http, base, &tiny_case(300, 30.0, 0.005, 12)).await;
    for id in [&a, &b] {
        wait_for(http, base, id, Duration::from_secs(60), |j| {
            j["status"] == "running" && j["progress"].is_object()
        })
        .await;
    }
    let mut times = Vec::new();
    for _ in 0..20 {
        let started = Instant::now();
        let (status, body) = get(http, &format!("{base}/v1/jobs")).await;
        times.push(started.elapsed());
        assert_eq!(status, 200);
        assert_eq!(body["jobs"].as_array().map(Vec::len), Some(2));
    }
    let (_, listing) = get(http, &format!("{base}/v1/jobs?status=running")).await;
    assert_eq!(
        listing["jobs"].as_array().map(Vec::len),
        Some(2),
        "both still running"
    );
    times.sort();
    let median = (times[9] + times[10]) / 2;
    eprintln!(
        "GET /v1/jobs while two jobs run: median {median:?}, max {:?}",
        times[19]
    );
    assert!(median < Duration::from_millis(100), "median {median:?}");
    for id in [&a, &b] {
        let (status, _) = post_json(http, &format!("{base}/v1/jobs/{id}/cancel"), &json!({})).await;
        assert_eq!(status, 202);
    }
    for id in [&a, &b] {
        wait_for(http, base, id, Duration::from_secs(10), |j| {
            j["status"] == "cancelled"
        })
        .await;
    }
    local.stop().await;
}

/// /openapi.json lists every route, and every listed path and method is
/// served (no `no_route` or 405 answer).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn openapi_lists_the_routes_that_exist() {
    let _serial = SERIAL.lock().await;
    let local = Local::start(|_| {}).await;
    let http = &local.http;
    let base = &local.url;
    let id = submit(http, base, &tiny_case(150, 0.02, 0.01, 4)).await;
    wait_for(http, base, &id, Duration::from_secs(60), |j| {
        j["status"] == "succeeded"
    })
    .await;
    let (status, doc) = get(http, &format!("{base}/openapi.json")).await;
    assert_eq!(status, 200);
    assert_eq!(doc["openapi"], "3.1.0");
    let paths = doc["paths"].as_object().expect("paths");
    let mut listed: Vec<String> = paths.keys().cloned().collect();
    listed.sort();
    assert_eq!(
        listed,
        [
            "/healthz",
            "/openapi.json",
            "/v1/jobs",
            "/v1/jobs/{id}",
            "/v1/jobs/{id}/artifacts",
            "/v1/jobs/{id}/artifacts/{name}",
            "/v1/jobs/{id}/cancel",
            "/v1/jobs/{id}/events",
            "/v1/jobs/{id}/result",
        ]
    );
    for (path, item) in paths {
        let url = format!(
            "{base}{}",
            path.replace("{id}", &id).replace("{name}", "result.json")
        );
        for method in item.as_object().expect("path item").keys() {
            let request = match method.as_str() {
                "get" => http.get(&url),
                "post" if path == "/v1/jobs" => {
                    http.post(&url).json(&tiny_case(150, 0.02, 0.01, 5))
                }
                "post" => http.post(&url),
                other => panic!("unexpected method {other}"),
            };
            let response = request.send().await.expect("answers");
            let status = response.status().as_u16();
            let documented = item[method]["responses"]
                .as_object()
                .map(|r| r.contains_key(&status.to_string()))
                .unwrap_or(false);
            assert!(
                documented,
                "{method} {path} answered {status}, not documented"
            );
        }
    }
    local.stop().await;
}

/// A run stopped by a solver guard ends `failed` with the guard's code and
/// message; it has no result and no artifacts.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_run_stopped_by_a_guard_ends_failed_with_its_code() {
    let _serial = SERIAL.lock().await;
    let local = Local::start(|_| {}).await;
    let http = &local.http;
    let base = &local.url;
    // Springs far too soft for the bed's weight: the overlap guard trips.
    let mut case = tiny_case(200, 0.05, 0.01, 8);
    case["contact"] = json!({"stiffness": 2.0});
    let (status, body) = post_json(http, &format!("{base}/v1/jobs"), &case).await;
    assert_eq!(
        status, 201,
        "this test needs a case that is valid but fails at run time: {body}"
    );
    let id = body["id"].as_str().expect("id").to_string();
    let (events, closed) =
        read_events(http, base, &id, None, Duration::from_secs(60), |_| false).await;
    assert!(closed);
    assert_eq!(statuses(&events), ["queued", "running", "failed"]);
    let last = events.last().expect("events");
    assert_eq!(
        last.data["error"]["code"], "excessive_overlap",
        "{}",
        last.data
    );
    let (_, job) = get(http, &format!("{base}/v1/jobs/{id}")).await;
    assert_eq!(job["status"], "failed");
    assert_eq!(job["error"]["code"], "excessive_overlap");
    assert!(
        job["error"]["message"]
            .as_str()
            .unwrap_or("")
            .contains("contact.stiffness")
    );
    let (status, body) = get(http, &format!("{base}/v1/jobs/{id}/result")).await;
    assert_eq!(
        (status, body["error"]["code"].as_str()),
        (409, Some("no_result"))
    );
    let (_, listing) = get(http, &format!("{base}/v1/jobs/{id}/artifacts")).await;
    assert_eq!(listing["artifacts"], json!([]));
    local.stop().await;
}

/// Cancel while the solver settles the initial bed (before the first
/// sample): the solver polls the cancel flag while settling too.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn cancel_during_settling_stops_within_two_seconds() {
    let _serial = SERIAL.lock().await;
    let local = Local::start(|c| c.threads_per_job = Some(2)).await;
    let http = &local.http;
    let base = &local.url;
    let case = json!({
        "name": "big-settle",
        "bed": {"width": 0.1, "height": 0.3, "depth": 0.01},
        "species": [{"name": "glass", "diameter": 0.002, "density": 2500.0, "count": 3000}],
        "physics": {"gas": false},
        "run": {"duration": 1.0, "sample_interval": 0.01, "seed": 1}
    });
    let id = submit(http, base, &case).await;
    wait_for(http, base, &id, Duration::from_secs(30), |j| {
        j["status"] == "running"
    })
    .await;
    tokio::time::sleep(Duration::from_millis(100)).await;
    let asked = Instant::now();
    let (status, job) = post_json(http, &format!("{base}/v1/jobs/{id}/cancel"), &json!({})).await;
    assert_eq!(status, 202);
    assert!(job["progress"].is_null(), "still settling: {job}");
    let job = wait_for(http, base, &id, Duration::from_secs(300), |j| {
        j["status"] != "running"
    })
    .await;
    assert_eq!(job["status"], "cancelled");
    let took = asked.elapsed();
    assert!(
        took < Duration::from_secs(2),
        "cancel during settling took {took:?}"
    );
    local.stop().await;
}
