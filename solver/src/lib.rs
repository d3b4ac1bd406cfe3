//! # spout-solver
//!
//! The physics of Spout: soft-sphere DEM of binary particle mixtures in a
//! pseudo-2D (slab) or 2D (disk) bed; the gas phase, coupling and mixing
//! analysis build on it. No I/O: callers read cases and write results.
//!
//! The path of a case: [`Case`] (parsed JSON) → [`Case::validate`] →
//! [`Scene`] (every default resolved) → [`Simulation::new`] →
//! [`Simulation::run`] with an [`Observer`] → [`RunResult`].

pub mod averaging;
pub mod case;
pub mod checkpoint;
pub mod coupling;
pub mod dem;
pub mod error;
pub mod gas;
pub mod mixing;
pub mod result;
pub mod scene;
pub mod simulation;

pub use case::Case;
pub use error::{CaseError, FieldError, SimError};
pub use result::RunResult;
pub use scene::Scene;
pub use simulation::{Control, Observer, Sample, Simulation};
