//! Typed errors: case validation ([`CaseError`]) and runtime guards ([`SimError`]).

use serde::Serialize;

/// One violated rule of a case: which field, what value, which limit.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FieldError {
    /// Path of the offending field, e.g. `species[1].diameter`.
    pub field: String,
    /// Human-readable explanation, including what to change.
    pub message: String,
    /// The offending value as written.
    pub value: String,
    /// The limit it breaks.
    pub limit: String,
}

impl FieldError {
    pub fn new(
        field: &str,
        message: impl Into<String>,
        value: impl Into<String>,
        limit: impl ToString,
    ) -> Self {
        FieldError {
            field: field.to_string(),
            message: message.into(),
            value: value.into(),
            limit: limit.to_string(),
        }
    }
}

impl std::fmt::Display for FieldError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}: {}", self.field, self.message)
    }
}

/// Why a case was refused.
#[derive(Debug, Clone, thiserror::Error)]
pub enum CaseError {
    /// The text is not JSON at all.
    #[error("not valid JSON: {message}")]
    Syntax { message: String },
    /// JSON, but not the case schema (wrong type, missing or unknown field).
    #[error("{field}: {message}")]
    Schema { field: String, message: String },
    /// Schema-valid, but physically impossible or numerically unsafe.
    #[error("{}", join_errors(.0))]
    Invalid(Vec<FieldError>),
}

fn join_errors(errors: &[FieldError]) -> String {
    errors
        .iter()
        .map(|e| e.to_string())
        .collect::<Vec<_>>()
        .join("; ")
}

impl CaseError {
    /// The first field the error names (`None` for a syntax error).
    pub fn field(&self) -> Option<&str> {
        match self {
            CaseError::Syntax { .. } => None,
            CaseError::Schema { field, .. } => Some(field),
            CaseError::Invalid(errors) => errors.first().map(|e| e.field.as_str()),
        }
    }

    /// Every field error (a schema error counts as one).
    pub fn field_errors(&self) -> Vec<FieldError> {
        match self {
            CaseError::Syntax { .. } => Vec::new(),
            CaseError::Schema { field, message } => {
                vec![FieldError::new(field, message.clone(), "", "")]
            }
            CaseError::Invalid(errors) => errors.clone(),
        }
    }
}

/// A run stopped by a runtime guard. Every variant says which particle, when
/// and what to change; the state is never continued past a NaN.
///
/// Fields, wherever they occur: `particle` and `other` the particles'
/// stable ids; `t` the simulated time, s; `step` the DEM step count; `x`,
/// `y`, `z` a position, m; `dt_gas` the gas step, s; `cell` the gas cell's
/// row-major index; `overlap_ratio` (of the smaller diameter), `courant`,
/// `limit`, `porosity` and `floor` dimensionless, −.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SimError {
    /// A position, velocity or force became NaN or infinite.
    #[error(
        "particle {particle}: {quantity} is not finite at t = {t:.6} s (step {step}); \
         the time step is too large for the contact stiffness or an external force blew up: \
         lower numerics.dt_dem or contact.stiffness"
    )]
    NonFinite {
        particle: u32,
        quantity: &'static str,
        t: f64,
        step: u64,
    },
    /// Two particles (or a particle and a wall) overlap by more than 10% of the smaller diameter.
    #[error(
        "particles {particle} and {other}: overlap {overlap_ratio:.3} of the smaller diameter \
         exceeds 0.1 at t = {t:.6} s (step {step}); raise contact.stiffness or lower numerics.dt_dem"
    )]
    ExcessiveOverlap {
        particle: u32,
        /// The other particle's id, or `u32::MAX` for a wall.
        other: u32,
        overlap_ratio: f64,
        t: f64,
        step: u64,
    },
    /// A particle centre left the domain through a wall.
    #[error(
        "particle {particle} left the domain through a wall at t = {t:.6} s (step {step}), \
         position ({x:.5}, {y:.5}, {z:.5}) m; the walls are too soft for the impact speed: \
         raise contact.stiffness or lower numerics.dt_dem"
    )]
    OutsideDomain {
        particle: u32,
        x: f64,
        y: f64,
        z: f64,
        t: f64,
        step: u64,
    },
    /// A particle left through the open top.
    #[error(
        "particle {particle} left the bed through the open top (y = {y:.4} m > bed.height) at \
         t = {t:.6} s (step {step}); make bed.height larger or lower the gas velocity"
    )]
    EscapedTop {
        particle: u32,
        y: f64,
        t: f64,
        step: u64,
    },
    /// The averaging grid could not be set up (validation rejects this first).
    #[error("averaging: {0}")]
    Averaging(String),
    /// A checkpoint's state does not fit the case it is resumed with.
    #[error("checkpoint: {0}")]
    Checkpoint(String),
    /// The gas solver stopped (unstable step, non-finite field, failed solve).
    #[error("at t = {t:.6} s: {source}; lower numerics.dt_gas or the gas velocity")]
    Gas {
        source: crate::gas::GasError,
        t: f64,
    },
    /// The gas moved more cells per step than the coupling follows.
    #[error(
        "at t = {t:.6} s the gas Courant number reached {courant:.2} (limit {limit}) with \
         dt_gas = {dt_gas:.3e} s: the gas step is too long for the flow; lower numerics.dt_gas"
    )]
    GasStepTooLong {
        courant: f64,
        limit: f64,
        dt_gas: f64,
        t: f64,
    },
    /// A gas cell's porosity fell to the floor: more particle volume than
    /// any packing holds.
    #[error(
        "gas cell {cell} at ({x:.4}, {y:.4}) m: porosity {porosity:.3} at t = {t:.6} s is at \
         or below the floor {floor}; the particles overlap far too much or the cells are too \
         small for them: use coarser numerics.cells or stiffer contacts"
    )]
    PorosityFloor {
        cell: usize,
        x: f64,
        y: f64,
        porosity: f64,
        floor: f64,
        t: f64,
    },
}

impl SimError {
    /// A short machine-readable code for this error.
    pub fn code(&self) -> &'static str {
        match self {
            SimError::Gas { .. } => "gas_solver",
            SimError::Averaging(_) => "averaging",
            SimError::Checkpoint(_) => "checkpoint",
            SimError::GasStepTooLong { .. } => "gas_step_too_long",
            SimError::PorosityFloor { .. } => "porosity_floor",
            SimError::NonFinite { .. } => "non_finite_state",
            SimError::ExcessiveOverlap { .. } => "excessive_overlap",
            SimError::OutsideDomain { .. } => "outside_domain",
            SimError::EscapedTop { .. } => "escaped_top",
        }
    }
}
