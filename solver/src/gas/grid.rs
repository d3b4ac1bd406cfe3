//! The staggered (MAC) grid over the slab's x–y plane.
//!
//! Cells are `nx × ny` rectangles of `dx × dy` (m). Pressure and porosity live
//! at cell centres; `u` (x-velocity) on the `(nx + 1) × ny` vertical faces,
//! `v` (y-velocity) on the `nx × (ny + 1)` horizontal faces (Harlow & Welch
//! 1965). Every field is a flat `Vec<f64>`, row-major with `i` (x) fastest.
//! The slab depth `depth` (m) only scales volumes and flow rates: the solve
//! itself is per unit depth.

/// Geometry and indexing of the MAC grid.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Grid {
    /// Cells along x.
    pub nx: usize,
    /// Cells along y.
    pub ny: usize,
    /// Cell width, m.
    pub dx: f64,
    /// Cell height, m.
    pub dy: f64,
    /// Slab depth (z), m.
    pub depth: f64,
}

impl Grid {
    /// A grid of `nx × ny` cells over a `width × height` (m) domain of
    /// depth `depth` (m).
    pub fn new(width: f64, height: f64, depth: f64, nx: usize, ny: usize) -> Self {
        Grid {
            nx,
            ny,
            dx: width / nx as f64,
            dy: height / ny as f64,
            depth,
        }
    }

    /// Domain width, m.
    pub fn width(&self) -> f64 {
        self.dx * self.nx as f64
    }

    /// Domain height, m.
    pub fn height(&self) -> f64 {
        self.dy * self.ny as f64
    }

    /// Number of cells.
    pub fn n_cells(&self) -> usize {
        self.nx * self.ny
    }

    /// Number of u faces, `(nx + 1) · ny`.
    pub fn n_u(&self) -> usize {
        (self.nx + 1) * self.ny
    }

    /// Number of v faces, `nx · (ny + 1)`.
    pub fn n_v(&self) -> usize {
        self.nx * (self.ny + 1)
    }

    /// Index of cell `(i, j)`, `i < nx`, `j < ny`.
    #[inline]
    pub fn cell(&self, i: usize, j: usize) -> usize {
        j * self.nx + i
    }

    /// Index of the u face `(i, j)` at `x = i·dx`, `i ≤ nx`, `j < ny`.
    #[inline]
    pub fn uf(&self, i: usize, j: usize) -> usize {
        j * (self.nx + 1) + i
    }

    /// Index of the v face `(i, j)` at `y = j·dy`, `i < nx`, `j ≤ ny`.
    #[inline]
    pub fn vf(&self, i: usize, j: usize) -> usize {
        j * self.nx + i
    }

    /// x of cell centres (and of v faces) in column `i`, m.
    #[inline]
    pub fn xc(&self, i: usize) -> f64 {
        (i as f64 + 0.5) * self.dx
    }

    /// y of cell centres (and of u faces) in row `j`, m.
    #[inline]
    pub fn yc(&self, j: usize) -> f64 {
        (j as f64 + 0.5) * self.dy
    }
}
