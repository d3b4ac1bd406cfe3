//! Soft-sphere DEM: the particle half of the solver, stage by stage.
//!
//! - [`particles`]: the struct-of-arrays particle set;
//! - [`placement`]: the initial non-overlapping bed;
//! - [`neighbours`]: cell list + Verlet half list (broad phase);
//! - [`contact`]: contact laws behind [`contact::ContactModel`];
//! - [`forces`]: pair and wall contacts, force assembly (narrow phase);
//! - [`integrate`]: velocity-Verlet time integration and state guards.

pub mod contact;
pub mod forces;
pub mod integrate;
pub mod neighbours;
pub mod particles;
pub mod placement;
pub mod sweep;
