//! Host package of the workspace-level integration tests in `tests/`.
//!
//! It has no code of its own: the physics lives in `spout-solver`, the
//! service in `spout-server` and the command line in `spout`.
