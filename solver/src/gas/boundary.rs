//! Boundary conditions of the gas domain.
//!
//! Left and right are always no-slip walls. The bottom is a wall with an
//! inlet prescribing the normal velocity per bottom face (tangential velocity
//! zero). The top is a pressure outlet (fixed pressure, zero normal gradient
//! of both velocity components) or a moving lid (a no-slip wall sliding in
//! +x, for the lid-driven cavity).

use super::grid::Grid;

/// Gas entering through the bottom (y = 0).
#[derive(Debug, Clone, PartialEq)]
pub enum Inlet {
    /// No inflow: the bottom is a wall.
    Closed,
    /// Uniform superficial velocity `velocity` (m/s, +y) over the whole
    /// bottom (fluidized bed).
    Uniform { velocity: f64 },
    /// A central jet of `width` (m) at `velocity` (m/s, +y); the rest of the
    /// bottom is a wall (spouted bed). A face partly covered by the jet gets
    /// the covered fraction of the velocity, so the inflow rate is exact.
    Jet { width: f64, velocity: f64 },
    /// Normal velocity per bottom face, m/s, `nx` values from left to right.
    Profile(Vec<f64>),
}

/// The top boundary (y = H).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Top {
    /// Pressure outlet at gauge pressure `pressure` (Pa); velocities have a
    /// zero normal gradient.
    Outlet { pressure: f64 },
    /// No-slip wall sliding in +x at `velocity` (m/s); 0 is a fixed wall.
    Lid { velocity: f64 },
}

/// The normal velocity (m/s) of each bottom face for `inlet` on `grid`.
pub fn inlet_velocities(inlet: &Inlet, grid: &Grid) -> Vec<f64> {
    let nx = grid.nx;
    match inlet {
        Inlet::Closed => vec![0.0; nx],
        Inlet::Uniform { velocity } => vec![*velocity; nx],
        Inlet::Jet { width, velocity } => {
            let centre = 0.5 * grid.width();
            let (a, b) = (centre - 0.5 * width, centre + 0.5 * width);
            (0..nx)
                .map(|i| {
                    let x0 = i as f64 * grid.dx;
                    let x1 = x0 + grid.dx;
                    let covered = (x1.min(b) - x0.max(a)).max(0.0);
                    velocity * covered / grid.dx
                })
                .collect()
        }
        Inlet::Profile(values) => values.clone(),
    }
}
