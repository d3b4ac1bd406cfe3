//! The HTTP routes. Handlers are thin: they check the request, call the
//! store or the worker pool, and shape the JSON.

use std::collections::HashMap;
use std::convert::Infallible;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use axum::Json;
use axum::Router;
use axum::body::Bytes;
use axum::extract::rejection::{BytesRejection, PathRejection, QueryRejection};
use axum::extract::{DefaultBodyLimit, Path, Query, Request, State};
use axum::http::{HeaderMap, HeaderValue, StatusCode, header};
use axum::middleware::{self, Next};
use axum::response::sse::{Event, KeepAlive, Sse};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use serde_json::{Value, json};
use spout_solver::Case;
use tokio::sync::broadcast::error::RecvError;
use tokio::sync::{mpsc, watch};
use tokio_stream::wrappers::ReceiverStream;
use tower_http::catch_panic::CatchPanicLayer;

use crate::artifacts;
use crate::error::ApiError;
use crate::limits::Limits;
use crate::store::{CancelOutcome, Job, JobStatus, NewJob, Store};
use crate::workers::{Workers, job_dir};

/// Largest accepted request body, bytes.
pub const MAX_BODY: usize = 1024 * 1024;
/// Largest `limit` of `GET /v1/jobs`.
pub const MAX_LIST: i64 = 1000;

/// Everything the handlers use.
#[derive(Clone)]
pub struct AppState {
    pub store: Store,
    pub workers: Workers,
    pub limits: Limits,
    pub data_dir: PathBuf,
    /// Becomes `true` when the server shuts down: open SSE streams end.
    pub stopping: watch::Receiver<bool>,
}

/// The service's router.
pub fn router(state: AppState) -> Router {
    Router::new()
        .route("/healthz", get(healthz))
        .route("/openapi.json", get(openapi))
        .route("/v1/jobs", post(submit).get(list))
        .route("/v1/jobs/{id}", get(show))
        .route("/v1/jobs/{id}/cancel", post(cancel))
        .route("/v1/jobs/{id}/result", get(result))
        .route("/v1/jobs/{id}/artifacts", get(list_artifacts))
        .route("/v1/jobs/{id}/artifacts/{name}", get(artifact))
        .route("/v1/jobs/{id}/events", get(events))
        .fallback(no_route)
        .method_not_allowed_fallback(wrong_method)
        .layer(DefaultBodyLimit::max(MAX_BODY))
        .layer(middleware::from_fn(log_request))
        .layer(CatchPanicLayer::custom(panic_response))
        .with_state(state)
}

/// A handler that panicked answers 500 in the API's error shape (and the
/// panic is logged), instead of a dropped connection.
fn panic_response(panic: Box<dyn std::any::Any + Send + 'static>) -> Response {
    let what = panic
        .downcast_ref::<String>()
        .map(String::as_str)
        .or_else(|| panic.downcast_ref::<&str>().copied())
        .unwrap_or("(no message)");
    tracing::error!(panic = what, "a request handler panicked");
    ApiError::new(
        StatusCode::INTERNAL_SERVER_ERROR,
        "internal",
        "the server failed on this request (a bug; logged)",
    )
    .into_response()
}

/// Logs every request: method, path, job id (if any), status and latency.
async fn log_request(request: Request, next: Next) -> Response {
    let method = request.method().clone();
    let path = request.uri().path().to_string();
    let job = path
        .strip_prefix("/v1/jobs/")
        .and_then(|rest| rest.split('/').next())
        .unwrap_or("")
        .to_string();
    let started = Instant::now();
    let response = next.run(request).await;
    let status = response.status().as_u16();
    let ms = started.elapsed().as_secs_f64() * 1e3;
    if job.is_empty() {
        tracing::info!(%method, %path, status, ms, "request");
    } else {
        tracing::info!(%method, %path, %job, status, ms, "request");
    }
    response
}

async fn no_route() -> ApiError {
    ApiError::new(
        StatusCode::NOT_FOUND,
        "no_route",
        "no such route; see /openapi.json",
    )
}

async fn wrong_method() -> ApiError {
    ApiError::new(
        StatusCode::METHOD_NOT_ALLOWED,
        "method_not_allowed",
        "this route does not take that method; see /openapi.json",
    )
}

async fn healthz(State(state): State<AppState>) -> Result<Json<Value>, ApiError> {
    let jobs = state.store.count().await?;
    Ok(Json(json!({
        "status": "ok",
        "version": env!("CARGO_PKG_VERSION"),
        "jobs": jobs,
        "running_here": state.workers.running().len(),
    })))
}

async fn openapi() -> Json<Value> {
    Json(crate::openapi::document())
}

/// The job as the API shows it.
pub fn job_view(job: &Job) -> Value {
    let base = format!("/v1/jobs/{}", job.id);
    json!({
        "id": job.id,
        "name": job.name,
        "status": job.status,
        "created_at": job.created_at,
        "started_at": job.started_at,
        "finished_at": job.finished_at,
        "attempts": job.attempts,
        "particles": job.particles,
        "duration": job.duration,
        "sample_interval": job.sample_interval,
        "cancel_requested": job.cancel_requested,
        "progress": job.progress,
        "error": job.error,
        "last_event_id": job.last_event,
        "links": {
            "self": base,
            "events": format!("{base}/events"),
            "result": format!("{base}/result"),
            "artifacts": format!("{base}/artifacts"),
            "cancel": format!("{base}/cancel"),
        },
    })
}

/// A job id from the path: unknown (404) unless it is a UUID.
fn job_id(path: Result<Path<String>, PathRejection>) -> Result<String, ApiError> {
    let Path(raw) = path.map_err(|e| ApiError::bad_request("invalid_path", e.body_text()))?;
    uuid::Uuid::parse_str(&raw)
        .map(|id| id.hyphenated().to_string())
        .map_err(|_| ApiError::unknown_job(&raw))
}

async fn load(state: &AppState, id: &str) -> Result<Job, ApiError> {
    state
        .store
        .get(id)
        .await?
        .ok_or_else(|| ApiError::unknown_job(id))
}

/// A case is a JSON object: anything else is refused before the schema
/// (whose errors would name no useful field).
fn check_is_object(text: &str) -> Result<(), ApiError> {
    let value: Value = serde_json::from_str(text)
        .map_err(|e| ApiError::bad_request("invalid_json", format!("the body is not JSON: {e}")))?;
    let kind = match value {
        Value::Object(_) => return Ok(()),
        Value::Null => "null",
        Value::Bool(_) => "a boolean",
        Value::Number(_) => "a number",
        Value::String(_) => "a string",
        Value::Array(_) => "an array",
    };
    Err(ApiError::new(
        StatusCode::UNPROCESSABLE_ENTITY,
        "schema_violation",
        format!("the body must be a JSON object (a case, format v1), got {kind}"),
    ))
}

async fn submit(
    State(state): State<AppState>,
    body: Result<Bytes, BytesRejection>,
) -> Result<Response, ApiError> {
    let body = match body {
        Ok(body) => body,
        Err(e) if e.status() == StatusCode::PAYLOAD_TOO_LARGE => {
            // The rest of the body is never read, so this connection cannot
            // carry another request: say so, or a client that pools
            // connections sends its next request into a closed one.
            let error = ApiError::new(
                StatusCode::PAYLOAD_TOO_LARGE,
                "body_too_large",
                format!("the body exceeds {MAX_BODY} bytes"),
            );
            return Ok(([(header::CONNECTION, "close")], error).into_response());
        }
        Err(e) => return Err(ApiError::bad_request("unreadable_body", e.body_text())),
    };
    let text = std::str::from_utf8(&body).map_err(|e| {
        ApiError::bad_request("invalid_json", format!("the body is not UTF-8: {e}"))
    })?;
    check_is_object(text)?;
    let case = Case::from_json(text).map_err(ApiError::from_case)?;
    // The server's own limit first (a sum that cannot overflow), so that
    // validation only ever sees counts this server would run.
    let particles = state
        .limits
        .check_particles(&case)
        .map_err(ApiError::over_limit)?;
    // Validation does arithmetic over the bed and its lattice: off the
    // async workers, so that one large case cannot stall the others.
    let (case, scene) = tokio::task::spawn_blocking(move || {
        let scene = case.validate();
        (case, scene)
    })
    .await
    .map_err(ApiError::internal)?;
    let scene = scene.map_err(ApiError::from_case)?;
    state
        .limits
        .check_duration(&scene)
        .map_err(ApiError::over_limit)?;
    let new = NewJob {
        id: uuid::Uuid::new_v4().hyphenated().to_string(),
        name: case.name.clone(),
        case_json: text.to_string(),
        particles: particles as i64,
        duration: scene.duration,
        sample_interval: scene.sample_interval,
    };
    let job = state.store.insert(&new).await?;
    tracing::info!(job = %job.id, name = %job.name, particles, "job queued");
    state.workers.wake();
    let location = format!("/v1/jobs/{}", job.id);
    let mut response = (StatusCode::CREATED, Json(job_view(&job))).into_response();
    if let Ok(value) = HeaderValue::from_str(&location) {
        response.headers_mut().insert(header::LOCATION, value);
    }
    Ok(response)
}

async fn list(
    State(state): State<AppState>,
    query: Result<Query<HashMap<String, String>>, QueryRejection>,
) -> Result<Json<Value>, ApiError> {
    let Query(query) =
        query.map_err(|e| ApiError::bad_request("invalid_parameter", e.body_text()))?;
    for key in query.keys() {
        if key != "status" && key != "limit" {
            return Err(ApiError::bad_request(
                "unknown_parameter",
                format!("unknown query parameter {key:?} (status, limit)"),
            )
            .with_field(key.clone()));
        }
    }
    let status = match query.get("status") {
        Some(s) => Some(s.parse::<JobStatus>().map_err(|message| {
            ApiError::bad_request(
                "invalid_parameter",
                format!("{message}: one of queued, running, succeeded, failed, cancelled"),
            )
            .with_field("status")
        })?),
        None => None,
    };
    let limit = match query.get("limit") {
        Some(s) => match s.parse::<i64>() {
            Ok(n) if (1..=MAX_LIST).contains(&n) => n,
            _ => {
                return Err(ApiError::bad_request(
                    "invalid_parameter",
                    format!("limit must be an integer in 1..={MAX_LIST}, got {s:?}"),
                )
                .with_field("limit"));
            }
        },
        None => 100,
    };
    let listing = state.store.list(status, limit).await?;
    Ok(Json(json!({
        "jobs": listing.jobs.iter().map(job_view).collect::<Vec<_>>(),
        "unreadable": listing.unreadable,
    })))
}

async fn show(
    State(state): State<AppState>,
    path: Result<Path<String>, PathRejection>,
) -> Result<Json<Value>, ApiError> {
    let id = job_id(path)?;
    Ok(Json(job_view(&load(&state, &id).await?)))
}

async fn cancel(
    State(state): State<AppState>,
    path: Result<Path<String>, PathRejection>,
) -> Result<Response, ApiError> {
    let id = job_id(path)?;
    match state.store.request_cancel(&id).await? {
        CancelOutcome::Unknown => Err(ApiError::unknown_job(&id)),
        CancelOutcome::AlreadyFinished(status) => Err(ApiError::conflict(
            "already_finished",
            format!("job {id} already ended: {status}"),
        )),
        outcome => {
            if outcome == CancelOutcome::Requested {
                state.workers.cancel(&id);
                tracing::info!(job = %id, "cancel requested");
            } else {
                tracing::info!(job = %id, "job cancelled while queued");
            }
            let job = load(&state, &id).await?;
            Ok((StatusCode::ACCEPTED, Json(job_view(&job))).into_response())
        }
    }
}

async fn result(
    State(state): State<AppState>,
    path: Result<Path<String>, PathRejection>,
) -> Result<Response, ApiError> {
    let id = job_id(path)?;
    let job = load(&state, &id).await?;
    match job.status {
        JobStatus::Succeeded => {}
        JobStatus::Queued | JobStatus::Running => {
            return Err(ApiError::conflict(
                "not_finished",
                format!(
                    "job {id} is {}; the result exists once it succeeded",
                    job.status
                ),
            ));
        }
        status => {
            return Err(ApiError::conflict(
                "no_result",
                format!("job {id} ended {status}; it has no result"),
            ));
        }
    }
    let text = state
        .store
        .result_json(&id)
        .await?
        .ok_or_else(|| ApiError::internal(format!("job {id} succeeded without a result")))?;
    Ok(([(header::CONTENT_TYPE, "application/json")], text).into_response())
}

async fn list_artifacts(
    State(state): State<AppState>,
    path: Result<Path<String>, PathRejection>,
) -> Result<Json<Value>, ApiError> {
    let id = job_id(path)?;
    let job = load(&state, &id).await?;
    // Only a succeeded job has artifacts: its files were published whole
    // before its status was stored.
    let listed = if job.status == JobStatus::Succeeded {
        let dir = job_dir(&state.data_dir, &job.id);
        tokio::task::spawn_blocking(move || artifacts::list(&dir))
            .await
            .map_err(ApiError::internal)?
            .map_err(ApiError::internal)?
    } else {
        Vec::new()
    };
    let items: Vec<Value> = listed
        .iter()
        .map(|a| {
            json!({
                "name": a.name,
                "size": a.size,
                "content_type": a.content_type,
                "url": format!("/v1/jobs/{}/artifacts/{}", job.id, a.name),
            })
        })
        .collect();
    Ok(Json(
        json!({ "job_id": job.id, "status": job.status, "artifacts": items }),
    ))
}

async fn artifact(
    State(state): State<AppState>,
    path: Result<Path<(String, String)>, PathRejection>,
) -> Result<Response, ApiError> {
    let Path((raw_id, name)) =
        path.map_err(|e| ApiError::bad_request("invalid_path", e.body_text()))?;
    artifacts::check_name(&name).map_err(|message| {
        ApiError::bad_request("invalid_artifact_name", message).with_field("name")
    })?;
    let id = job_id(Ok(Path(raw_id)))?;
    let job = load(&state, &id).await?;
    let file = job_dir(&state.data_dir, &job.id).join(&name);
    let read = if job.status == JobStatus::Succeeded {
        tokio::fs::read(&file).await
    } else {
        Err(std::io::ErrorKind::NotFound.into())
    };
    match read {
        Ok(bytes) => Ok((
            [(header::CONTENT_TYPE, artifacts::content_type(&name))],
            bytes,
        )
            .into_response()),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Err(ApiError::new(
            StatusCode::NOT_FOUND,
            "unknown_artifact",
            format!("job {id} has no artifact {name:?}; see /v1/jobs/{id}/artifacts"),
        )
        .with_field("name")),
        Err(e) => Err(ApiError::internal(e)),
    }
}

/// The id of the last event a reconnecting client saw (0: none).
fn last_event_id(headers: &HeaderMap) -> Result<i64, ApiError> {
    let Some(value) = headers.get("last-event-id") else {
        return Ok(0);
    };
    let invalid = |got: String| {
        ApiError::bad_request(
            "invalid_last_event_id",
            format!("Last-Event-ID must be a non-negative integer, got {got}"),
        )
        .with_field("Last-Event-ID")
    };
    // Bytes outside visible ASCII are no id (not "none": replaying the
    // whole stream would hide the client's bug).
    let text = value
        .to_str()
        .map_err(|_| invalid(format!("the bytes {:?}", value.as_bytes())))?
        .trim();
    if text.is_empty() {
        return Ok(0);
    }
    match text.parse::<i64>() {
        Ok(n) if n >= 0 => Ok(n),
        _ => Err(invalid(format!("{text:?}"))),
    }
}

fn is_terminal_status(data: &str) -> bool {
    serde_json::from_str::<Value>(data)
        .ok()
        .and_then(|v| v.get("status").and_then(Value::as_str).map(str::to_string))
        .and_then(|s| s.parse::<JobStatus>().ok())
        .is_some_and(JobStatus::is_terminal)
}

async fn events(
    State(state): State<AppState>,
    path: Result<Path<String>, PathRejection>,
    headers: HeaderMap,
) -> Result<Response, ApiError> {
    let id = job_id(path)?;
    let after = last_event_id(&headers)?;
    load(&state, &id).await?;
    let (tx, rx) = mpsc::channel(64);
    tokio::spawn(stream_events(state, id, after, tx));
    Ok(Sse::new(ReceiverStream::new(rx))
        .keep_alive(KeepAlive::new().interval(Duration::from_secs(15)))
        .into_response())
}

/// Feeds one SSE client: every stored event after `after`, then the live
/// ones, until the terminal status (or the client leaves, or the server stops).
async fn stream_events(
    state: AppState,
    id: String,
    mut after: i64,
    tx: mpsc::Sender<Result<Event, Infallible>>,
) {
    let mut changed = state.store.subscribe();
    let mut stopping = state.stopping.clone();
    loop {
        let events = match state.store.events_after(&id, after).await {
            Ok(events) => events,
            Err(e) => {
                tracing::error!(job = %id, error = %e, "reading events");
                return;
            }
        };
        for event in events {
            after = event.seq;
            let terminal = event.kind == "status" && is_terminal_status(&event.data);
            let sse = Event::default()
                .id(event.seq.to_string())
                .event(event.kind)
                .data(event.data);
            if tx.send(Ok(sse)).await.is_err() {
                return;
            }
            if terminal {
                return;
            }
        }
        // A client that resumed after the terminal event: nothing more will come.
        match state.store.get(&id).await {
            Ok(Some(job)) if job.status.is_terminal() && after >= job.last_event => return,
            Ok(Some(_)) => {}
            Ok(None) => return,
            Err(e) => {
                tracing::error!(job = %id, error = %e, "reading the job");
                return;
            }
        }
        let this_job = async {
            loop {
                match changed.recv().await {
                    Ok(job) if job != id => continue,
                    Err(RecvError::Closed) => std::future::pending::<()>().await,
                    // This job, or missed notifications: read the store.
                    Ok(_) | Err(RecvError::Lagged(_)) => break,
                }
            }
        };
        tokio::select! {
            _ = this_job => {}
            _ = stopping.changed() => return,
            _ = tx.closed() => return,
            _ = tokio::time::sleep(Duration::from_secs(2)) => {}
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tower::ServiceExt;

    /// A handler that panics answers 500 with the API's JSON error body
    /// (the layer `router` installs), and the next request is served.
    #[tokio::test]
    async fn a_panicking_handler_answers_json_500() {
        let app = Router::new()
            .route(
                "/boom",
                get(|| async {
                    if std::hint::black_box(true) {
                        panic!("boom");
                    }
                    "unreachable"
                }),
            )
            .route("/fine", get(|| async { "fine" }))
            .layer(CatchPanicLayer::custom(panic_response));
        let boom = Request::builder()
            .uri("/boom")
            .body(axum::body::Body::empty())
            .expect("request");
        let response = app.clone().oneshot(boom).await.expect("a response");
        assert_eq!(response.status(), StatusCode::INTERNAL_SERVER_ERROR);
        let body = axum::body::to_bytes(response.into_body(), 1 << 16)
            .await
            .expect("body");
        let error: Value = serde_json::from_slice(&body).expect("JSON");
        assert_eq!(error["error"]["code"], "internal", "{error}");
        assert!(error["error"]["message"].is_string(), "{error}");
        let fine = Request::builder()
            .uri("/fine")
            .body(axum::body::Body::empty())
            .expect("request");
        let response = app.oneshot(fine).await.expect("a response");
        assert_eq!(response.status(), StatusCode::OK);
    }
}
