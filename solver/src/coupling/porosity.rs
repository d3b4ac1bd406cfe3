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

use std::borrow::Borrow;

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

/// Gaussian smoothing of the cell solids fraction (case
/// `numerics.porosity_smoothing` = σ, m): the divided-volume field is
/// convolved with exp(−r²/2σ²), one axis after the other (the 2D Gaussian
/// is separable), the weights sampled at the cell spacing out to 4σ and
/// normalised to 1. The field is extended beyond the box by mirroring at
/// every face (half-cell symmetric: the wall is a mirror, as for a
/// zero-flux diffusion filter, whose result is a Gaussian kernel: Sun &
/// Xiao 2015, *Int. J. Multiphase Flow* 72, 233), so the total solid volume
/// is kept exactly. (The Lethe project's rectangular spouted-bed example
/// smooths its void fraction over 7.5 mm with a filter of its own.) For
/// σ ≳ Δ the discrete kernel's variance is σ² (to within the 4σ
/// truncation, 0.1%). What it did to a spout:
/// docs/validation/yue2020-sensitivity (fourth round).
#[derive(Debug, Clone)]
pub struct Smoothing {
    nx: usize,
    ny: usize,
    /// Half kernels along x and y, w₀ … w_K (w₀ + 2 Σ w_k = 1).
    wx: Vec<f64>,
    wy: Vec<f64>,
    scratch: Vec<f64>,
}

/// The half kernel w₀ … w_K of a Gaussian of standard deviation `sigma`
/// sampled at spacing `h` (both m) out to 4σ, normalised so that
/// w₀ + 2 Σ_{k≥1} w_k = 1.
fn half_kernel(sigma: f64, h: f64) -> Vec<f64> {
    let reach = (4.0 * sigma / h).ceil().max(1.0) as usize;
    let mut w: Vec<f64> = (0..=reach)
        .map(|k| (-0.5 * (k as f64 * h / sigma).powi(2)).exp())
        .collect();
    let total = w[0] + 2.0 * w[1..].iter().sum::<f64>();
    for x in &mut w {
        *x /= total;
    }
    w
}

/// Index `m` (any integer) of the field mirrored at both ends of `0..n`:
/// −1 ↦ 0, −2 ↦ 1, n ↦ n − 1, … (the half-cell symmetric extension, of period 2n).
#[inline]
fn mirror(m: isize, n: usize) -> usize {
    let period = 2 * n as isize;
    let r = m.rem_euclid(period) as usize;
    if r < n { r } else { 2 * n - 1 - r }
}

/// One axis of the convolution: `out[line, i] = Σ_k w_|k| input[line, mirror(i + k)]`
/// where element (line, i) sits at `line * line_stride + i * stride`.
fn convolve(
    input: &[f64],
    out: &mut [f64],
    w: &[f64],
    (n, stride): (usize, usize),
    (lines, line_stride): (usize, usize),
) {
    let reach = w.len() as isize - 1;
    for line in 0..lines {
        let base = line * line_stride;
        for i in 0..n {
            let mut sum = w[0] * input[base + i * stride];
            for k in 1..=reach {
                let lo = mirror(i as isize - k, n);
                let hi = mirror(i as isize + k, n);
                sum += w[k as usize] * (input[base + lo * stride] + input[base + hi * stride]);
            }
            out[base + i * stride] = sum;
        }
    }
}

impl Smoothing {
    /// The smoothing of length `sigma` (m) on `grid`; `None` for σ = 0 (off).
    pub fn new(grid: &Grid, sigma: f64) -> Option<Smoothing> {
        (sigma > 0.0).then(|| Smoothing {
            nx: grid.nx,
            ny: grid.ny,
            wx: half_kernel(sigma, grid.dx),
            wy: half_kernel(sigma, grid.dy),
            scratch: vec![0.0; grid.n_cells()],
        })
    }

    /// Smooths a cell field (cell index `i + nx·j`, as [`Grid::cell`]) in place.
    pub fn apply(&mut self, field: &mut [f64]) {
        let (nx, ny) = (self.nx, self.ny);
        convolve(field, &mut self.scratch, &self.wx, (nx, 1), (ny, nx));
        convolve(&self.scratch, field, &self.wy, (ny, nx), (nx, 1));
    }
}

/// A particle's (up to) four cells and their shares of its volume
/// ([`cell_stencil`]).
pub type CellStencil = [(usize, f64); 4];

/// Writes the cell porosity of `particles` into `porosity` (one value per
/// cell, clamped to [[`MIN_POROSITY`], 1]), the solids fraction first
/// smoothed by `smoothing` if given; `solid` is scratch of the same length.
/// (Builds the particles' cell stencils on the way; the coupling, which
/// keeps them for the fluid forces, calls [`accumulate`].)
pub fn compute(
    particles: &Particles,
    grid: &Grid,
    dimension: Dimension,
    smoothing: Option<&mut Smoothing>,
    solid: &mut [f64],
    porosity: &mut [f64],
) -> PorosityReport {
    let stencils = particles
        .position
        .iter()
        .zip(&particles.radius)
        .map(|(x, r)| cell_stencil(grid, x.x, x.y, *r));
    accumulate(
        stencils,
        &particles.radius,
        grid,
        dimension,
        smoothing,
        solid,
        porosity,
    )
}

/// [`compute`] from the particles' cell stencils (the i-th =
/// [`cell_stencil`] of particle i, of radius `radius[i]`, m): the volumes
/// are summed onto the cells in particle order.
pub fn accumulate(
    stencils: impl IntoIterator<Item = impl Borrow<CellStencil>>,
    radius: &[f64],
    grid: &Grid,
    dimension: Dimension,
    smoothing: Option<&mut Smoothing>,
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
    for (stencil, r) in stencils.into_iter().zip(radius) {
        let amount = shape * (2.0 * r).powi(power) * norm;
        for &(c, w) in stencil.borrow() {
            solid[c] += w * amount;
        }
    }
    if let Some(smoothing) = smoothing {
        smoothing.apply(solid);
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

    /// Σ (1 − ε) V_cell = Σ V_p for any positions (no clamping), with and
    /// without the smoothing (which spreads the volume over more cells).
    #[test]
    fn solid_volume_is_conserved() {
        let grid = Grid::new(0.06, 0.06, 0.015, 6, 6);
        let pts: Vec<(f64, f64)> = (0..50)
            .map(|k| (0.0005 + 0.0011 * k as f64, 0.001 + 0.00117 * k as f64))
            .collect();
        let p = particles(&pts, 1e-3);
        let mut filled = Vec::new();
        for sigma in [0.0, 0.01] {
            let (mut s, mut e) = (vec![0.0; 36], vec![0.0; 36]);
            let mut smoothing = Smoothing::new(&grid, sigma);
            let rep = compute(
                &p,
                &grid,
                Dimension::Slab,
                smoothing.as_mut(),
                &mut s,
                &mut e,
            );
            assert_eq!(rep.clamped, 0);
            let solid: f64 = e.iter().map(|e| (1.0 - e) * 0.01 * 0.01 * 0.015).sum();
            let expected = 50.0 * std::f64::consts::PI / 6.0 * 8e-9;
            assert!((solid / expected - 1.0).abs() < 1e-12, "σ {sigma}");
            filled.push(e.iter().filter(|&&x| x < 1.0 - 1e-9).count());
        }
        assert!(filled[1] > filled[0], "{filled:?}");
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
            None,
            &mut s,
            &mut a,
        );
        compute(
            &particles(&[(0.02 + 5e-7, 0.025)], 1e-3),
            &grid,
            Dimension::Slab,
            None,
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
            None,
            &mut s,
            &mut e,
        );
        let touched = e.iter().filter(|&&x| x < 1.0).count();
        assert_eq!(touched, 1);
    }

    /// A field of pseudo-random values on `grid` (a fixed LCG: no seed to manage).
    fn rough_field(n: usize) -> Vec<f64> {
        let mut state = 12345u64;
        (0..n)
            .map(|_| {
                state = state
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                (state >> 11) as f64 / (1u64 << 53) as f64
            })
            .collect()
    }

    /// The mirrored Gaussian keeps the total to round-off, also when the
    /// kernel reaches across the whole box (reflected more than once).
    #[test]
    fn smoothing_keeps_the_total() {
        for (sigma, nx, ny) in [(0.004, 35, 125), (0.02, 6, 9), (0.3, 5, 4)] {
            let grid = Grid::new(0.28, 1.0, 0.01, nx, ny);
            let mut field = rough_field(nx * ny);
            let before: f64 = field.iter().sum();
            let mut smoothing = Smoothing::new(&grid, sigma).expect("σ > 0");
            smoothing.apply(&mut field);
            let after: f64 = field.iter().sum();
            assert!(
                (after / before - 1.0).abs() < 1e-13,
                "σ {sigma}: {before} → {after}"
            );
        }
    }

    /// A uniform field stays uniform (the walls are mirrors, not sinks), and σ = 0 is off.
    #[test]
    fn smoothing_leaves_a_uniform_field_alone() {
        let grid = Grid::new(0.28, 1.0, 0.01, 35, 125);
        let mut field = vec![0.42; grid.n_cells()];
        Smoothing::new(&grid, 0.0075)
            .expect("σ > 0")
            .apply(&mut field);
        assert!(field.iter().all(|&x| (x - 0.42).abs() < 1e-14));
        assert!(Smoothing::new(&grid, 0.0).is_none());
    }

    /// One cell's content, smoothed, spreads with variance σ² along each
    /// axis (cells 8 × 4 mm, σ = 4 and 8 mm) and stays centred.
    #[test]
    fn smoothing_spreads_a_point_by_sigma() {
        let (nx, ny) = (61, 121);
        let grid = Grid::new(nx as f64 * 0.008, ny as f64 * 0.004, 0.01, nx, ny);
        for sigma in [0.008, 0.016] {
            let mut field = vec![0.0; grid.n_cells()];
            field[grid.cell(30, 60)] = 1.0;
            Smoothing::new(&grid, sigma)
                .expect("σ > 0")
                .apply(&mut field);
            let (mut mx, mut my, mut vx, mut vy) = (0.0, 0.0, 0.0, 0.0);
            for j in 0..ny {
                for i in 0..nx {
                    let w = field[grid.cell(i, j)];
                    let (dx, dy) = (grid.xc(i) - grid.xc(30), grid.yc(j) - grid.yc(60));
                    mx += w * dx;
                    my += w * dy;
                    vx += w * dx * dx;
                    vy += w * dy * dy;
                }
            }
            assert!(mx.abs() < 1e-15 && my.abs() < 1e-15);
            for v in [vx, vy] {
                assert!(
                    (v / (sigma * sigma) - 1.0).abs() < 2e-3,
                    "σ {sigma}: variance {v}"
                );
            }
        }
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
            None,
            &mut s,
            &mut e,
        );
        assert_eq!(rep.min_cell, 0);
        assert!(rep.min_raw < 0.0);
        assert_eq!(rep.clamped, 1);
        assert_eq!(e[0], MIN_POROSITY);
    }
}
