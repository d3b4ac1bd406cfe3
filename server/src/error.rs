//! The service's error type: every failure a handler can return, rendered
//! as `{"error": {"code", "message", "field"}}` with its HTTP status.

use axum::Json;
use axum::http::StatusCode;
use axum::response::{IntoResponse, Response};
use serde_json::json;
use spout_solver::{CaseError, FieldError};

/// A failed request: HTTP status, machine-readable code, message and the
/// offending field (if one is to blame).
#[derive(Debug, thiserror::Error)]
#[error("{code}: {message}")]
pub struct ApiError {
    pub status: StatusCode,
    pub code: &'static str,
    pub message: String,
    pub field: Option<String>,
    /// Every violated rule, for case validation errors.
    pub details: Vec<FieldError>,
}

impl ApiError {
    pub fn new(status: StatusCode, code: &'static str, message: impl Into<String>) -> ApiError {
        ApiError {
            status,
            code,
            message: message.into(),
            field: None,
            details: Vec::new(),
        }
    }

    pub fn with_field(mut self, field: impl Into<String>) -> ApiError {
        self.field = Some(field.into());
        self
    }

    pub fn bad_request(code: &'static str, message: impl Into<String>) -> ApiError {
        ApiError::new(StatusCode::BAD_REQUEST, code, message)
    }

    pub fn unknown_job(id: &str) -> ApiError {
        ApiError::new(
            StatusCode::NOT_FOUND,
            "unknown_job",
            format!("no job with id {id:?}"),
        )
        .with_field("id")
    }

    pub fn conflict(code: &'static str, message: impl Into<String>) -> ApiError {
        ApiError::new(StatusCode::CONFLICT, code, message)
    }

    pub fn internal(err: impl std::fmt::Display) -> ApiError {
        tracing::error!(error = %err, "internal error");
        ApiError::new(
            StatusCode::INTERNAL_SERVER_ERROR,
            "internal",
            format!("internal error: {err}"),
        )
    }

    /// A case over one of the server's limits: 422 `limit_exceeded`.
    pub fn over_limit(err: crate::limits::OverLimit) -> ApiError {
        ApiError::new(
            StatusCode::UNPROCESSABLE_ENTITY,
            "limit_exceeded",
            err.message,
        )
        .with_field(err.field)
    }

    /// A case the solver refused: syntax → 400, schema or physics → 422.
    pub fn from_case(err: CaseError) -> ApiError {
        match &err {
            CaseError::Syntax { message } => {
                ApiError::bad_request("invalid_json", format!("the body is not JSON: {message}"))
            }
            CaseError::Schema { field, message } => ApiError {
                status: StatusCode::UNPROCESSABLE_ENTITY,
                code: "schema_violation",
                message: format!("{field}: {message}"),
                field: Some(field.clone()),
                details: err.field_errors(),
            },
            CaseError::Invalid(_) => ApiError {
                status: StatusCode::UNPROCESSABLE_ENTITY,
                code: "invalid_case",
                message: err.to_string(),
                field: err.field().map(str::to_string),
                details: err.field_errors(),
            },
        }
    }
}

impl From<crate::store::StoreError> for ApiError {
    /// A row the store cannot read is a 500 `corrupt_job` (it names the
    /// column); every other store failure a 500 `internal`.
    fn from(err: crate::store::StoreError) -> ApiError {
        match err {
            crate::store::StoreError::Corrupt(_) => {
                tracing::error!(error = %err, "unreadable job row");
                ApiError::new(
                    StatusCode::INTERNAL_SERVER_ERROR,
                    "corrupt_job",
                    err.to_string(),
                )
            }
            err => ApiError::internal(err),
        }
    }
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        let mut error = json!({
            "code": self.code,
            "message": self.message,
            "field": self.field,
        });
        if !self.details.is_empty() {
            error["details"] = json!(self.details);
        }
        (self.status, Json(json!({ "error": error }))).into_response()
    }
}
