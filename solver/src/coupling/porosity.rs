//! Porosity (gas volume fraction) of the gas cells from the particles.
//!
//! Divided scheme: each particle's volume is split between the cells its
//! bounding box [x − r, x + r] × [y − r, y + r] overlaps, in proportion to
//! the overlap along each axis (a "divided particle volume" method; e.g.
//! Link, Cuypers, Deen & Kuipers 2005, *Chem. Eng. Sci.* 60, 3425, and the
//! comparison of Peng et al. 2014, *Powder Technol.* 254, 119). Cells are at
//! least 1.5 diameters wide (case validation), so a particle touches at most
//! two cells per axis. A particle crossing a face hands its volume over
//! linearly as its box slides across — the porosity never jumps — and, unlike
//! a cell-wide kernel, a sharp bed surface stays sharp to within one particle
//! diameter. Σ weights = 1: the solid volume is conserved exactly.
//!
//! Slab mode: solid volume fraction = Σ w π d³/6 / (Δx Δy D). Disk mode: the
//! disks' area fraction 1 − ε₂D = Σ w π d²/4 / (Δx Δy) is converted to a 3D
//! porosity by Hoomans, Kuipers, Briels & van Swaaij (1996, *Chem. Eng. Sci.*
//! 51, 99), ε₃D = 1 − (2/√(π√3)) (1 − ε₂D)^(3/2), which maps hexagonal disk
//! packing onto close-packed spheres.

use crate::case::Dimension;
use crate::dem::particles::Particles;
use crate::gas::Grid;

/// Cells are clamped to at least this porosity, −; every clamp is counted.
pub const MIN_POROSITY: f64 = 0.25;
/// A raw porosity at or below this stops the run (`SimError::PorosityFloor`):
/// no packing of spheres gets there, so the cells are too small for the
/// particles or the particles overlap far too much, −.
pub const POROSITY_FLOOR: f64 = 0.1;

/// Position of a coordinate between lattice nodes `lo..=hi` (in node units):
/// the lower node and the weight of the upper one; outside the range the
/// nearest end node takes everything.
#[inline]
pub(crate) fn bracket(f: f64, lo: usize, hi: usize) -> (usize, f64) {
    let f = f.clamp(lo as f64, hi as f64);
    let i0 = (f.floor() as usize).min(hi.saturating_sub(1)).max(lo);
    (i0, (f - i0 as f64).clamp(0.0, 1.0))
}

/// Along one axis of `n` cells of size `h`: the first cell the segment
/// [c − r, c + r] overlaps and the share of the segment in the next cell.
#[inline]
fn divide(c: f64, r: f64, h: f64, n: usize) -> (usize, f64) {
    let lo = (c - r) / h;
    let hi = (c + r) / h;
    let first = lo.floor().clamp(0.0, (n - 2) as f64);
    let split = first + 1.0;
    let share = if hi <= split {
        0.0
    } else if lo >= split {
        1.0
    } else {
        (hi - split) / (hi - lo)
    };
    (first as usize, share)
}

/// The (up to) four cells the particle at `(x, y)` (m) of radius `r` (m)
/// overlaps, and their shares of its volume.
#[inline]
pub(crate) fn cell_stencil(grid: &Grid, x: f64, y: f64, r: f64) -> [(usize, f64); 4] {
    let (i, tx) = divide(x, r, grid.dx, grid.nx);
    let (j, ty) = divide(y, r, grid.dy, grid.ny);
    [
        (grid.cell(i, j), (1.0 - tx) * (1.0 - ty)),
        (grid.cell(i + 1, j), tx * (1.0 - ty)),
        (grid.cell(i, j + 1), (1.0 - tx) * ty),
        (grid.cell(i + 1, j + 1), tx * ty),
    ]
}

/// What one porosity update found.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct PorosityReport {
    /// Lowest raw (unclamped) cell porosity, −.
    pub min_raw: f64,
    /// Cells clamped up to [`MIN_POROSITY`].
    pub clamped: usize,
    /// The cell with the lowest raw porosity.
    pub min_cell: usize,
}

/// Writes the cell porosity of `particles` into `porosity` (one value per
/// cell, clamped to [[`MIN_POROSITY`], 1]); `solid` is scratch of the same
/// length.
pub fn compute(
    particles: &Particles,
    grid: &Grid,
    dimension: Dimension,
    solid: &mut [f64],
    porosity: &mut [f64],
) -> PorosityReport {
    solid.fill(0.0);
    let area = grid.dx * grid.dy;
    let (norm, power) = match dimension {
        Dimension::Slab => (1.0 / (area * grid.depth), 3),
        Dimension::Disk => (1.0 / area, 2),
    };
    let shape = match dimension {
        Dimension::Slab => std::f64::consts::PI / 6.0,
        Dimension::Disk => std::f64::consts::PI / 4.0,
    };
    for (x, r) in particles.position.iter().zip(&particles.radius) {
        let amount = shape * (2.0 * r).powi(power) * norm;
        for (c, w) in cell_stencil(grid, x.x, x.y, *r) {
            solid[c] += w * amount;
        }
    }
    let mut report = PorosityReport {
        min_raw: f64::INFINITY,
        clamped: 0,
        min_cell: 0,
    };
    for (c, (e, s)) in porosity.iter_mut().zip(solid.iter()).enumerate() {
        let raw = match dimension {
            Dimension::Slab => 1.0 - s,
            Dimension::Disk => hoomans_3d(1.0 - s),
        };
        if raw < report.min_raw {
            report.min_raw = raw;
            report.min_cell = c;
        }
        if raw < MIN_POROSITY {
            report.clamped += 1;
        }
        *e = raw.clamp(MIN_POROSITY, 1.0);
    }
    report
}

/// Hoomans et al. (1996): ε₃D = 1 − (2/√(π√3)) (1 − ε₂D)^(3/2), −.
pub fn hoomans_3d(porosity_2d: f64) -> f64 {
    let solid = (1.0 - porosity_2d).max(0.0);
    1.0 - 2.0 / (std::f64::consts::PI * 3f64.sqrt()).sqrt() * solid.powf(1.5)
}

/// The porosity a particle at `(x, y)` (m) of radius `r` (m) sees: the mean
/// over the cells it overlaps, with its volume shares as weights, −.
#[inline]
pub fn at(grid: &Grid, porosity: &[f64], x: f64, y: f64, r: f64) -> f64 {
    cell_stencil(grid, x, y, r)
        .iter()
        .map(|&(c, w)| w * porosity[c])
        .sum()
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;

    fn particles(points: &[(f64, f64)], r: f64) -> Particles {
        let mut p = Particles::default();
        for &(x, y) in points {
            p.push(0, r, 1.0, 1.0, Vector3::new(x, y, 0.0075));
        }
        p
    }

    /// Σ (1 − ε) V_cell = Σ V_p for any positions (no clamping).
    #[test]
    fn solid_volume_is_conserved() {
        let grid = Grid::new(0.06, 0.06, 0.015, 6, 6);
        let pts: Vec<(f64, f64)> = (0..50)
            .map(|k| (0.0005 + 0.0011 * k as f64, 0.001 + 0.00117 * k as f64))
            .collect();
        let p = particles(&pts, 1e-3);
        let (mut s, mut e) = (vec![0.0; 36], vec![0.0; 36]);
        let rep = compute(&p, &grid, Dimension::Slab, &mut s, &mut e);
        assert_eq!(rep.clamped, 0);
        let solid: f64 = e.iter().map(|e| (1.0 - e) * 0.01 * 0.01 * 0.015).sum();
        let expected = 50.0 * std::f64::consts::PI / 6.0 * 8e-9;
        assert!((solid / expected - 1.0).abs() < 1e-12);
    }

    /// Moving a particle across a cell face changes the porosity
    /// continuously: a step of 1 µm changes no cell by more than the
    /// kernel's slope allows.
    #[test]
    fn crossing_a_face_does_not_jump() {
        let grid = Grid::new(0.06, 0.06, 0.015, 6, 6);
        let (mut s, mut a, mut b) = (vec![0.0; 36], vec![0.0; 36], vec![0.0; 36]);
        // The face between cells 1 and 2 is at x = 0.02.
        compute(
            &particles(&[(0.02 - 5e-7, 0.025)], 1e-3),
            &grid,
            Dimension::Slab,
            &mut s,
            &mut a,
        );
        compute(
            &particles(&[(0.02 + 5e-7, 0.025)], 1e-3),
            &grid,
            Dimension::Slab,
            &mut s,
            &mut b,
        );
        let one = std::f64::consts::PI / 6.0 * 8e-9 / (1e-4 * 0.015);
        // The share moves linearly over the particle's diameter: 1 µm of 2 mm.
        let jump = a
            .iter()
            .zip(&b)
            .map(|(x, y)| (x - y).abs())
            .fold(0.0, f64::max);
        assert!(jump < one * 1e-6 / 2e-3 * 1.01, "jump {jump}");
        assert!(jump > 0.0);
    }

    /// A particle wholly inside one cell puts all its volume there.
    #[test]
    fn particle_inside_a_cell_stays_there() {
        let grid = Grid::new(0.06, 0.06, 0.015, 6, 6);
        let (mut s, mut e) = (vec![0.0; 36], vec![0.0; 36]);
        compute(
            &particles(&[(0.015, 0.025)], 1e-3),
            &grid,
            Dimension::Slab,
            &mut s,
            &mut e,
        );
        let touched = e.iter().filter(|&&x| x < 1.0).count();
        assert_eq!(touched, 1);
    }

    #[test]
    fn hoomans_maps_hexagonal_disks_to_close_packed_spheres() {
        let hex = 1.0 - std::f64::consts::PI / (2.0 * 3f64.sqrt());
        let fcc = 1.0 - std::f64::consts::PI / (3.0 * 2f64.sqrt());
        assert!((hoomans_3d(hex) - fcc).abs() < 1e-12);
        assert_eq!(hoomans_3d(1.0), 1.0);
    }

    #[test]
    fn overfull_cells_are_clamped_and_reported() {
        let grid = Grid::new(0.02, 0.02, 0.015, 2, 2);
        let pts = vec![(0.005, 0.005); 400];
        let (mut s, mut e) = (vec![0.0; 4], vec![0.0; 4]);
        let rep = compute(
            &particles(&pts, 1e-3),
            &grid,
            Dimension::Slab,
            &mut s,
            &mut e,
        );
        assert_eq!(rep.min_cell, 0);
        assert!(rep.min_raw < 0.0);
        assert_eq!(rep.clamped, 1);
        assert_eq!(e[0], MIN_POROSITY);
    }
}
