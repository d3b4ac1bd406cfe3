//! The coupling's state as plain data, for checkpoints
//! ([`crate::checkpoint`]): the gas ([`GasState`]), the exchange arrays and
//! the running guard statistics. The drag law, grid and settings are
//! rebuilt from the scene. Not stored: the stage timers (wall time, not
//! physics) and the last exchange report (refilled by the next exchange).

use serde::{Deserialize, Serialize};

use super::Coupling;
use crate::gas::{GasError, GasState};

/// Everything of a [`Coupling`] that evolves.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CouplingState {
    /// The gas solver's fields and counters.
    pub gas: GasState,
    /// Exchange arrays, in [`CouplingState::NAMES`] order (cells or faces).
    pub fields: Vec<Vec<f64>>,
    /// Cell-steps whose porosity was clamped.
    pub clamped_cell_steps: u64,
    /// Lowest raw cell porosity so far, −.
    pub min_raw_porosity: f64,
    /// Largest continuity residual so far, −.
    pub max_continuity_residual: f64,
    /// Gas steps (exchanges) taken.
    pub exchanges: u64,
}

macro_rules! coupling_fields {
    ($m:ident) => {
        $m!(
            solid, porosity, grad_u, grad_v, solid_u, solid_v, vorticity, src_u, src_v, beta_u,
            beta_v
        )
    };
}

impl CouplingState {
    /// Names of the arrays in `fields`, in order.
    pub const NAMES: &'static [&'static str] = {
        macro_rules! names {
            ($($f:ident),*) => { &[$(stringify!($f)),*] };
        }
        coupling_fields!(names)
    };
}

impl Coupling {
    /// A copy of the evolving state.
    pub fn state(&self) -> CouplingState {
        macro_rules! collect {
            ($($f:ident),*) => { vec![$(self.$f.clone()),*] };
        }
        CouplingState {
            gas: self.gas.state(),
            fields: coupling_fields!(collect),
            clamped_cell_steps: self.clamped_cell_steps,
            min_raw_porosity: self.min_raw_porosity,
            max_continuity_residual: self.max_continuity_residual,
            exchanges: self.exchanges,
        }
    }

    /// Overwrites the evolving state with `state` (from [`Coupling::state`]
    /// of a coupling built from the same settings).
    pub fn restore(&mut self, state: CouplingState) -> Result<(), GasError> {
        if state.fields.len() != CouplingState::NAMES.len() {
            return Err(GasError::Input(format!(
                "coupling state has {} arrays, the coupling {}",
                state.fields.len(),
                CouplingState::NAMES.len()
            )));
        }
        self.gas.restore(state.gas)?;
        let mut fields = state.fields.into_iter();
        let mut names = CouplingState::NAMES.iter();
        macro_rules! put {
            ($($f:ident),*) => {
                $(
                    if let (Some(name), Some(values)) = (names.next(), fields.next()) {
                        crate::gas::state::put_array(
                            ("coupling", "coupling"),
                            name,
                            &mut self.$f,
                            values,
                        )?;
                    }
                )*
            };
        }
        coupling_fields!(put);
        self.clamped_cell_steps = state.clamped_cell_steps;
        self.min_raw_porosity = state.min_raw_porosity;
        self.max_continuity_residual = state.max_continuity_residual;
        self.exchanges = state.exchanges;
        Ok(())
    }
}
