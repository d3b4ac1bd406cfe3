//! `GET /openapi.json`: the API description, written by hand. The
//! integration tests request every path and method listed here.

use serde_json::{Value, json};

fn error_response(description: &str) -> Value {
    json!({
        "description": description,
        "content": {"application/json": {"schema": {"$ref": "#/components/schemas/Error"}}}
    })
}

fn job_response(description: &str) -> Value {
    json!({
        "description": description,
        "content": {"application/json": {"schema": {"$ref": "#/components/schemas/Job"}}}
    })
}

fn id_param() -> Value {
    json!({
        "name": "id", "in": "path", "required": true,
        "description": "Job id (a UUID).",
        "schema": {"type": "string", "format": "uuid"}
    })
}

/// The OpenAPI 3.1 document of the service.
pub fn document() -> Value {
    json!({
        "openapi": "3.1.0",
        "info": {
            "title": "Spout",
            "version": env!("CARGO_PKG_VERSION"),
            "description": "CFD-DEM simulation jobs for binary-particle spouted beds. \
                Submit a case (case format v1), follow its progress over SSE, fetch the \
                result and artifacts. Errors are {\"error\": {\"code\", \"message\", \"field\"}}."
        },
        "paths": {
            "/healthz": {"get": {
                "summary": "Liveness and job count.",
                "responses": {"200": {"description": "The server is up.",
                    "content": {"application/json": {"schema": {"type": "object",
                        "properties": {"status": {"const": "ok"}, "version": {"type": "string"},
                            "jobs": {"type": "integer"}, "running_here": {"type": "integer"}}}}}}}
            }},
            "/openapi.json": {"get": {
                "summary": "This document.",
                "responses": {"200": {"description": "OpenAPI 3.1 JSON."}}
            }},
            "/v1/jobs": {
                "post": {
                    "summary": "Submit a case; it is queued (FIFO).",
                    "requestBody": {"required": true, "description": "A case, case format v1 (see docs/case-format.md). At most 1 MiB.",
                        "content": {"application/json": {"schema": {"type": "object"}}}},
                    "responses": {
                        "201": {"description": "Queued. `Location` names the job.",
                            "headers": {"Location": {"schema": {"type": "string"}}},
                            "content": {"application/json": {"schema": {"$ref": "#/components/schemas/Job"}}}},
                        "400": error_response("The body is not JSON (code invalid_json)."),
                        "413": error_response("The body exceeds 1 MiB (code body_too_large)."),
                        "422": error_response("Schema violation (schema_violation), physics violation (invalid_case) or a server limit (limit_exceeded); `field` names the field, `details` lists every violation.")
                    }
                },
                "get": {
                    "summary": "List jobs, newest first.",
                    "parameters": [
                        {"name": "status", "in": "query", "required": false,
                            "schema": {"$ref": "#/components/schemas/Status"}},
                        {"name": "limit", "in": "query", "required": false,
                            "schema": {"type": "integer", "minimum": 1, "maximum": 1000, "default": 100}}
                    ],
                    "responses": {
                        "200": {"description": "The jobs.", "content": {"application/json": {"schema": {
                            "type": "object", "properties": {"jobs": {"type": "array", "items": {"$ref": "#/components/schemas/Job"}},
                                "unreadable": {"type": "array", "description": "Rows in the page that cannot be read (edited from outside the service); normally empty.",
                                    "items": {"type": "object", "properties": {"id": {"type": "string"}, "error": {"type": "string", "description": "The column that failed, and why."}}}}}}}}},
                        "400": error_response("Unknown status, bad limit or unknown parameter.")
                    }
                }
            },
            "/v1/jobs/{id}": {"get": {
                "summary": "One job: status, times, latest progress, error.",
                "parameters": [id_param()],
                "responses": {"200": job_response("The job."), "404": error_response("Unknown job (code unknown_job)."),
                    "500": error_response("The job's stored row cannot be read (code corrupt_job; edited from outside the service).")}
            }},
            "/v1/jobs/{id}/cancel": {"post": {
                "summary": "Cancel a job. A queued job is cancelled at once; a running one stops within max(one sample interval of wall time, 2 s) once settling is over.",
                "parameters": [id_param()],
                "responses": {
                    "202": job_response("Cancelled (queued job) or cancel requested (running job: `cancel_requested` is true; follow the events)."),
                    "404": error_response("Unknown job."),
                    "409": error_response("The job already ended (code already_finished)."),
                    "500": error_response("The job's stored row cannot be read (code corrupt_job; edited from outside the service).")
                }
            }},
            "/v1/jobs/{id}/result": {"get": {
                "summary": "The result record, the same JSON as `spout run`'s result.json.",
                "parameters": [id_param()],
                "responses": {
                    "200": {"description": "RunResult.", "content": {"application/json": {"schema": {"type": "object"}}}},
                    "404": error_response("Unknown job."),
                    "409": error_response("Not finished (not_finished) or ended without a result (no_result)."),
                    "500": error_response("The job's stored row cannot be read (code corrupt_job; edited from outside the service).")
                }
            }},
            "/v1/jobs/{id}/artifacts": {"get": {
                "summary": "The job's files (empty unless it succeeded).",
                "parameters": [id_param()],
                "responses": {
                    "200": {"description": "The artifacts.", "content": {"application/json": {"schema": {
                        "type": "object", "properties": {
                            "job_id": {"type": "string"}, "status": {"$ref": "#/components/schemas/Status"},
                            "artifacts": {"type": "array", "items": {"$ref": "#/components/schemas/Artifact"}}}}}}},
                    "404": error_response("Unknown job."),
                    "500": error_response("The job's stored row cannot be read (code corrupt_job; edited from outside the service).")
                }
            }},
            "/v1/jobs/{id}/artifacts/{name}": {"get": {
                "summary": "One artifact: result.json, particles_final.csv, particles_final.vtk (legacy VTK POLYDATA for ParaView), bed_height.csv, bed_height.svg.",
                "parameters": [id_param(), {"name": "name", "in": "path", "required": true,
                    "description": "A plain file name: letters, digits, '.', '_', '-', not starting with '.', no '..'.",
                    "schema": {"type": "string"}}],
                "responses": {
                    "200": {"description": "The file (content type by extension)."},
                    "400": error_response("The name is not a plain file name (code invalid_artifact_name, field name)."),
                    "404": error_response("Unknown job or artifact (code unknown_artifact, field name)."),
                    "500": error_response("The job's stored row cannot be read (code corrupt_job; edited from outside the service).")
                }
            }},
            "/v1/jobs/{id}/events": {"get": {
                "summary": "Server-sent events: `status` at every transition, `progress` at every sample. Every event has an `id:` (monotonic per job, from 1). Send `Last-Event-ID` to resume after that event. The stream closes after the terminal status; a client that connects late gets the whole history first.",
                "parameters": [id_param(), {"name": "Last-Event-ID", "in": "header", "required": false,
                    "schema": {"type": "integer", "minimum": 0}}],
                "responses": {
                    "200": {"description": "text/event-stream. `event: status` data is StatusEvent, `event: progress` data is Progress.",
                        "content": {"text/event-stream": {"schema": {"type": "string"}}}},
                    "400": error_response("Bad Last-Event-ID (code invalid_last_event_id)."),
                    "404": error_response("Unknown job."),
                    "500": error_response("The job's stored row cannot be read (code corrupt_job; edited from outside the service).")
                }
            }}
        },
        "components": {"schemas": {
            "Status": {"type": "string", "enum": ["queued", "running", "succeeded", "failed", "cancelled"]},
            "Error": {"type": "object", "required": ["error"], "properties": {"error": {
                "type": "object", "required": ["code", "message", "field"], "properties": {
                    "code": {"type": "string"}, "message": {"type": "string"},
                    "field": {"type": ["string", "null"]},
                    "details": {"type": "array", "items": {"type": "object", "properties": {
                        "field": {"type": "string"}, "message": {"type": "string"},
                        "value": {"type": "string"}, "limit": {"type": "string"}}}}}}}},
            "Progress": {"type": "object", "properties": {
                "t": {"type": "number", "description": "Simulated time since settling, s."},
                "fraction": {"type": "number", "description": "Fraction of run.duration done."},
                "mixing_index": {"type": ["number", "null"], "description": "Lacey mixing index of the sample (binary cases); null for one species or more than two."},
                "pressure_drop": {"type": ["number", "null"], "description": "Bed pressure drop, Pa; null without gas (physics.gas false) or before the first gas step."},
                "wall_s": {"type": "number", "description": "Wall time of this attempt, s."},
                "bed_height": {"type": "number", "description": "Bed height, m."},
                "max_speed": {"type": "number", "description": "Largest particle speed, m/s."},
                "step": {"type": "integer"},
                "attempt": {"type": "integer"}}},
            "StatusEvent": {"type": "object", "properties": {
                "status": {"$ref": "#/components/schemas/Status"},
                "attempt": {"type": "integer"}, "at": {"type": "string", "format": "date-time"},
                "error": {"type": ["object", "null"]},
                "reason": {"type": "string", "description": "Why a running job went back to the queue."}}},
            "Artifact": {"type": "object", "properties": {
                "name": {"type": "string"}, "size": {"type": "integer"},
                "content_type": {"type": "string"}, "url": {"type": "string"}}},
            "Job": {"type": "object", "properties": {
                "id": {"type": "string", "format": "uuid"},
                "name": {"type": "string"},
                "status": {"$ref": "#/components/schemas/Status"},
                "created_at": {"type": "string", "format": "date-time"},
                "started_at": {"type": ["string", "null"], "format": "date-time"},
                "finished_at": {"type": ["string", "null"], "format": "date-time"},
                "attempts": {"type": "integer", "description": "Runs started; above 1 after a restart re-queued the job."},
                "particles": {"type": "integer"},
                "duration": {"type": "number"},
                "sample_interval": {"type": "number"},
                "cancel_requested": {"type": "boolean"},
                "progress": {"oneOf": [{"$ref": "#/components/schemas/Progress"}, {"type": "null"}]},
                "error": {"type": ["object", "null"], "properties": {"code": {"type": "string"}, "message": {"type": "string"}}},
                "last_event_id": {"type": "integer"},
                "links": {"type": "object"}}}
        }}
    })
}
