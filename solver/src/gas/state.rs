//! The gas solver's state as plain data, for checkpoints
//! ([`crate::checkpoint`]): every field that carries information from one
//! step to the next (velocities, pressure, porosities, the particle
//! reaction, k–ε fields and the work arrays), and the step counters. The
//! sparse-matrix machinery is not stored: it is rebuilt from the
//! configuration, its numeric factorisations are recomputed from the same
//! matrix values, and the iterative transport solves start from the stored
//! fields, so a restored solver continues bit for bit.

use serde::{Deserialize, Serialize};

use super::{GasError, GasSolver};

/// Everything of a [`GasSolver`] that evolves (SI units as in the solver).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GasState {
    /// Steps taken.
    pub step: u64,
    /// Simulated time, s.
    pub time: f64,
    /// Largest particle speed the coupling last set, m/s.
    pub particle_speed: f64,
    /// Every per-face / per-cell array, in [`GasState::NAMES`] order.
    pub fields: Vec<Vec<f64>>,
}

macro_rules! gas_fields {
    ($m:ident) => {
        $m!(
            inlet_base, u, v, p, u_old, v_old, eps, eps_old, eps_u, eps_v, eps_u_old, eps_v_old,
            src_u, src_v, beta_u, beta_v, k, diss, mu_t, emu, gamma, prod, wall_diss, k_in,
            diss_in, gu, gv, wu, wv, phi, rhs_u, rhs_v, rhs_c
        )
    };
}

impl GasState {
    /// Names of the arrays in `fields`, in order.
    pub const NAMES: &'static [&'static str] = {
        macro_rules! names {
            ($($f:ident),*) => { &[$(stringify!($f)),*] };
        }
        gas_fields!(names)
    };
}

impl GasSolver {
    /// A copy of the evolving state.
    pub fn state(&self) -> GasState {
        macro_rules! collect {
            ($($f:ident),*) => { vec![$(self.$f.clone()),*] };
        }
        GasState {
            step: self.step,
            time: self.time,
            particle_speed: self.particle_speed,
            fields: gas_fields!(collect),
        }
    }

    /// Overwrites the evolving state with `state` (from [`GasSolver::state`]
    /// of a solver with the same configuration); every array must have the
    /// length of this solver's.
    pub fn restore(&mut self, state: GasState) -> Result<(), GasError> {
        if state.fields.len() != GasState::NAMES.len() {
            return Err(GasError::Input(format!(
                "gas state has {} arrays, the solver {}",
                state.fields.len(),
                GasState::NAMES.len()
            )));
        }
        let mut fields = state.fields.into_iter();
        let mut names = GasState::NAMES.iter();
        macro_rules! put {
            ($($f:ident),*) => {
                $(
                    if let (Some(name), Some(values)) = (names.next(), fields.next()) {
                        put_array(("gas", "solver"), name, &mut self.$f, values)?;
                    }
                )*
            };
        }
        gas_fields!(put);
        self.step = state.step;
        self.time = state.time;
        self.particle_speed = state.particle_speed;
        Ok(())
    }
}

/// Restores one state array into `dst` if the lengths agree; `owner` names
/// the state and its holder in the error ("gas", "solver").
pub(crate) fn put_array(
    (state, holder): (&str, &str),
    name: &str,
    dst: &mut Vec<f64>,
    values: Vec<f64>,
) -> Result<(), GasError> {
    if values.len() != dst.len() {
        return Err(GasError::Input(format!(
            "{state} state array {name} has {} values, the {holder} {}",
            values.len(),
            dst.len()
        )));
    }
    *dst = values;
    Ok(())
}
