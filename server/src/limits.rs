//! The server's own limits on a case (`--max-particles`, `--max-duration`),
//! checked when a case is submitted and again when a worker starts it (the
//! limits may have been lowered by a restart since it was queued).

use spout_solver::{Case, Scene};

/// Limits a case must respect to be accepted and run.
#[derive(Debug, Clone, Copy)]
pub struct Limits {
    /// Largest total particle count of a case.
    pub max_particles: usize,
    /// Largest `run.duration`, s.
    pub max_duration: f64,
}

/// A case over one of the limits: the case field to blame and why.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{message}")]
pub struct OverLimit {
    /// The case field to blame (`species`, `run.duration`).
    pub field: &'static str,
    /// What is over which limit, for the user.
    pub message: String,
}

impl Limits {
    /// The particle limit, on the case's counts summed without overflow (so
    /// it can run before validation, which then only sees counts this server
    /// would run).
    pub fn check_particles(&self, case: &Case) -> Result<usize, OverLimit> {
        let particles = case.particle_count();
        if particles > self.max_particles {
            return Err(OverLimit {
                field: "species",
                message: format!(
                    "the case has {particles} particles; this server accepts at most {} \
                     (--max-particles): lower species[].count",
                    self.max_particles
                ),
            });
        }
        Ok(particles)
    }

    /// The duration limit, on the validated scene (s).
    pub fn check_duration(&self, scene: &Scene) -> Result<(), OverLimit> {
        if scene.duration > self.max_duration {
            return Err(OverLimit {
                field: "run.duration",
                message: format!(
                    "run.duration is {} s; this server accepts at most {} s (--max-duration)",
                    scene.duration, self.max_duration
                ),
            });
        }
        Ok(())
    }
}
