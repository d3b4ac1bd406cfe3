//! Broad phase: a cell list feeding a Verlet half list with skin (O(N)).
//!
//! Cells are at least `2 r_max + skin` wide, so every pair that can touch
//! before the next rebuild lies in adjacent cells, whatever the diameter ratio.
//! The list holds each pair once (j > i) with cut-off `r_i + r_j + skin`; it is
//! rebuilt when any particle has moved more than `skin / 2` since the last
//! build (then no pair outside the list can touch). At every rebuild the
//! particles are reordered by cell, which keeps neighbours close in memory,
//! and the tangential spring of every surviving contact is carried over.

use std::time::{Duration, Instant};

use nalgebra::Vector3;
use rayon::prelude::*;

use crate::case::Dimension;
use crate::dem::particles::Particles;

/// Rows handled per parallel task when building the list.
const BUILD_GRAIN: usize = 512;

/// Rows per block of the pair loop and the force assembly. The blocks are
/// fixed by the particle count alone, never by the thread count, which keeps
/// every sum in the same order for any number of threads.
pub const ROW_BLOCK: usize = 1024;

/// How the skin is chosen at each build: from the fastest particle, so that
/// a bed at rest lists few pairs beyond its contacts and a spouting bed does
/// not rebuild every few steps.
///
/// Per particle-step, a rebuild every R steps costs about c_b/R and a skin s
/// costs c_p·ρ·s/d in listed pairs that do not touch (ρ more listed pairs
/// per particle per diameter d of skin); the fastest particle (speed v, m/s)
/// uses up half the skin in R = s/(2 v dt) steps, so the total
/// c_b·2 v dt/s + c_p·ρ·s/d is least at (s/d)² = K v dt/d with
/// K = 2 c_b/(c_p ρ). With the costs measured on this project's machine for
/// the bench bed (c_b ≈ 300 ns per particle per build, c_p ≈ 4 ns per listed
/// pair per step, ρ ≈ 19) K = 7.9; the skin is kept within
/// [`SkinRule::MIN`] and [`SkinRule::MAX`] diameters. Any skin keeps the
/// list exact (the rebuild rule does); the rule only sets the cost.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SkinRule {
    /// The largest particle diameter, m.
    pub diameter: f64,
}

impl SkinRule {
    /// The cost ratio K = 2 c_b/(c_p ρ) of the rule, −.
    pub const K: f64 = 7.9;
    /// Smallest skin, in diameters (a bed at rest), −.
    pub const MIN: f64 = 0.02;
    /// Largest skin, in diameters (past it the cells grow costly), −.
    pub const MAX: f64 = 0.5;

    /// The skin for a build when the fastest particle moves at `max_speed`
    /// (m/s) and the step is `dt` (s), m.
    pub fn skin(&self, max_speed: f64, dt: f64) -> f64 {
        let d = self.diameter;
        let ratio = (Self::K * max_speed * dt / d).sqrt();
        // NaN (a speed that is not finite) takes the largest skin; the
        // drift's guards stop such a run anyway.
        d * if ratio.is_nan() {
            Self::MAX
        } else {
            ratio.clamp(Self::MIN, Self::MAX)
        }
    }
}

/// Force and torque collected for one particle, N and N·m.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Accumulator {
    pub force: Vector3<f64>,
    pub torque: Vector3<f64>,
}

impl Accumulator {
    /// Nothing collected.
    pub const ZERO: Accumulator = Accumulator {
        force: Vector3::new(0.0, 0.0, 0.0),
        torque: Vector3::new(0.0, 0.0, 0.0),
    };

    /// Adds `[F_x, F_y, F_z, T_x]` and `[T_y, T_z]` (N, N·m), component by component.
    #[inline(always)]
    pub fn add(&mut self, force_tx: [f64; 4], tyz: [f64; 2]) {
        self.force.x += force_tx[0];
        self.force.y += force_tx[1];
        self.force.z += force_tx[2];
        self.torque.x += force_tx[3];
        self.torque.y += tyz[0];
        self.torque.z += tyz[1];
    }
}

/// The pair-loop state of one block of rows `r0..r1` (the pairs whose first
/// member lies in the block).
#[derive(Debug, Clone, Default, serde::Serialize, serde::Deserialize)]
pub struct RowBlock {
    /// First row, the row after the last.
    pub r0: u32,
    pub r1: u32,
    /// First block whose accumulators reach into this block's rows.
    pub first_source: u32,
    /// Listed pairs of the block that touched in the last step: pair index
    /// and first member (the first `touching` entries are valid; one more
    /// slot than pairs, for a sentinel).
    pub touch_pair: Vec<u32>,
    pub touch_row: Vec<u32>,
    pub touching: usize,
    /// The touching pairs of the step before (swapped with `touch_pair`):
    /// the springs of pairs that left this list are reset.
    pub touch_prev: Vec<u32>,
    /// Force and torque the block's pairs put on particles `r0..r0 + acc.len()`
    /// (the block's own rows, then the second members beyond them).
    pub acc: Vec<Accumulator>,
}

/// Wall time spent in each phase of [`NeighbourList::build`], summed over
/// the builds (s). Read by the benchmarks; never stored in checkpoints.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct BuildTimers {
    /// Counting sort by cell and the permutation of the particle arrays.
    pub sort: Duration,
    /// The search for the pairs within the cut-off (the rows).
    pub rows: Duration,
    /// Joining the rows and carrying the tangential springs over from the old list.
    pub springs: Duration,
    /// The row blocks (touch lists and accumulators).
    pub blocks: Duration,
}

/// Uniform grid of cells over the bed.
#[derive(Debug, Clone, Default, serde::Serialize, serde::Deserialize)]
struct CellGrid {
    n: [usize; 3],
    inv_size: [f64; 3],
    /// Index step along each axis: the axis with the most cells varies
    /// slowest (see [`CellGrid::strides`]). Not stored in checkpoints (which
    /// keep their layout): the grid is only used inside
    /// [`NeighbourList::build`], which recreates it first.
    #[serde(skip)]
    stride: [usize; 3],
    /// Slowest, middle and fastest axis of the index (not stored, as `stride`).
    #[serde(skip)]
    axes: [usize; 3],
}

impl CellGrid {
    fn new(min_size: f64, extent: [f64; 3], dim: Dimension) -> CellGrid {
        let mut n = [1usize; 3];
        let mut inv_size = [0.0; 3];
        for a in 0..3 {
            if a == 2 && dim == Dimension::Disk {
                n[a] = 1;
                inv_size[a] = 0.0;
                continue;
            }
            n[a] = ((extent[a] / min_size).floor() as usize).clamp(1, 1 << 20);
            inv_size[a] = n[a] as f64 / extent[a];
        }
        CellGrid {
            n,
            inv_size,
            stride: CellGrid::strides(n),
            axes: CellGrid::axes(n),
        }
    }

    /// Cell-index steps for counts `n`. Particles are sorted by cell index,
    /// so a pair's two rows lie about one step of the slowest axis apart:
    /// that step, the product of the two other counts, sets how far the
    /// row blocks' force accumulators reach. The slowest axis is therefore
    /// the one with the most cells (height in a tall bed, width in a wide
    /// one; ties go to height), then the depth, then the remaining axis
    /// fastest. A bed taller than wide keeps the order (y, z, x).
    fn strides(n: [usize; 3]) -> [usize; 3] {
        let [slowest, middle, fastest] = CellGrid::axes(n);
        let mut stride = [0; 3];
        stride[fastest] = 1;
        stride[middle] = n[fastest];
        stride[slowest] = n[fastest] * n[middle];
        stride
    }

    /// The axes from slowest to fastest varying for counts `n` (the order
    /// [`CellGrid::strides`] gives the cell index).
    fn axes(n: [usize; 3]) -> [usize; 3] {
        let slowest = if n[0] > n[1] && n[0] >= n[2] {
            0
        } else if n[2] > n[1] {
            2
        } else {
            1
        };
        match slowest {
            0 => [0, 2, 1],
            1 => [1, 2, 0],
            _ => [2, 1, 0],
        }
    }

    #[inline]
    fn coords(&self, x: &Vector3<f64>) -> [usize; 3] {
        // Through i64 (one conversion instruction; f64 → usize takes a
        // dozen without AVX-512): the same cell for every value, NaN
        // included (0), as the counts are far below 2^63.
        std::array::from_fn(|a| {
            let v = (x[a] * self.inv_size[a]).floor() as i64;
            v.clamp(0, self.n[a] as i64 - 1) as usize
        })
    }

    #[inline]
    fn index(&self, c: [usize; 3]) -> usize {
        c[0] * self.stride[0] + c[1] * self.stride[1] + c[2] * self.stride[2]
    }

    fn count(&self) -> usize {
        self.n[0] * self.n[1] * self.n[2]
    }
}

/// The Verlet half list in compressed-row form, plus per-pair contact state.
#[derive(Debug, Clone, Default, serde::Serialize, serde::Deserialize)]
pub struct NeighbourList {
    /// Skin added to the contact distance, m (the owner sets it before
    /// each build, see [`SkinRule`]).
    pub skin: f64,
    /// Row starts: the pairs of particle `i` are `start[i]..start[i+1]`.
    pub start: Vec<u32>,
    /// Second particle `j > i` of each pair.
    pub neighbour: Vec<u32>,
    /// Tangential spring of each pair (displacement of i relative to j), m.
    pub spring: Vec<Vector3<f64>>,
    /// Blocks of [`ROW_BLOCK`] rows: touching pairs and force accumulators.
    pub blocks: Vec<RowBlock>,
    /// Positions at the last build, m.
    pub position_at_build: Vec<Vector3<f64>>,
    /// Number of builds so far.
    pub builds: u64,
    /// Time per build phase (not stored in checkpoints).
    #[serde(skip)]
    pub timers: BuildTimers,
    grid: CellGrid,
    /// First slot of each cell after the sort (one more entry than cells).
    cell_start: Vec<u32>,
    /// Scratch of the sort: the cell of each particle in its slot before the sort.
    cell_of: Vec<u32>,
}

impl NeighbourList {
    /// An empty list; call [`NeighbourList::build`] before use.
    pub fn new(skin: f64) -> NeighbourList {
        NeighbourList {
            skin,
            ..Default::default()
        }
    }

    /// Gives back the spare capacity of the list's arrays (see
    /// [`crate::dem::particles::Particles::shrink_to_fit`]); the touch
    /// lists keep theirs (they are refilled every step).
    pub fn shrink_to_fit(&mut self) {
        self.start.shrink_to_fit();
        self.neighbour.shrink_to_fit();
        self.spring.shrink_to_fit();
        self.position_at_build.shrink_to_fit();
        for block in &mut self.blocks {
            block.acc.shrink_to_fit();
        }
    }

    /// Number of pairs in the list.
    pub fn pairs(&self) -> usize {
        self.neighbour.len()
    }

    /// Number of listed pairs that touched in the last step (with a law that
    /// looks ahead, `ContactModel::LOOK_AHEAD`, also the gaps handed to it).
    pub fn contacts(&self) -> usize {
        self.blocks.iter().map(|b| b.touching).sum()
    }

    /// True if some particle moved more than skin/2 since the last build.
    pub fn needs_rebuild(&self, max_displacement: f64) -> bool {
        self.start.is_empty() || max_displacement > 0.5 * self.skin
    }

    /// Sorts the particles by cell and rebuilds the list, keeping the
    /// tangential springs of pairs that were already listed.
    pub fn build(&mut self, particles: &mut Particles, extent: [f64; 3], dim: Dimension) {
        let n = particles.len();
        let t0 = Instant::now();
        let r_max = particles.radius.iter().cloned().fold(0.0, f64::max);
        self.grid = CellGrid::new(2.0 * r_max + self.skin, extent, dim);
        let ncell = self.grid.count();

        // Counting sort of the particles by cell (stable: ties keep slot order).
        let grid = &self.grid;
        self.cell_of.clear();
        self.cell_of.par_extend(
            particles
                .position
                .par_iter()
                .map(|x| grid.index(grid.coords(x)) as u32),
        );
        self.cell_start.clear();
        self.cell_start.resize(ncell + 1, 0);
        for &c in &self.cell_of {
            self.cell_start[c as usize + 1] += 1;
        }
        for c in 0..ncell {
            self.cell_start[c + 1] += self.cell_start[c];
        }
        let mut fill = self.cell_start.clone();
        let mut order = vec![0u32; n];
        for (slot, &c) in self.cell_of.iter().enumerate() {
            order[fill[c as usize] as usize] = slot as u32;
            fill[c as usize] += 1;
        }
        particles.permute(&order);
        let t1 = Instant::now();

        // Rows, built in parallel chunks and concatenated in order.
        let grid = &self.grid;
        let cell_start = &self.cell_start;
        let skin = self.skin;
        let pos = &particles.position;
        let rad = &particles.radius;
        let chunks: Vec<(Vec<u32>, Vec<u32>)> = (0..n)
            .into_par_iter()
            .step_by(BUILD_GRAIN)
            .map(|i0| {
                let i1 = (i0 + BUILD_GRAIN).min(n);
                let mut counts = Vec::with_capacity(i1 - i0);
                let mut js = Vec::with_capacity((i1 - i0) * 8);
                for i in i0..i1 {
                    let before = js.len();
                    let c = grid.coords(&pos[i]);
                    let (xi, ri) = (pos[i], rad[i]);
                    // The cells after i's own among its 27 (i's cell is
                    // sorted before them): along the fastest axis the
                    // three cells of one line are consecutive, so are
                    // their particles, and the five lines below follow
                    // one another, which leaves each row ascending in j.
                    let [slow, mid, fast] = grid.axes;
                    let (f_lo, f_hi) = (
                        c[fast].saturating_sub(1),
                        (c[fast] + 1).min(grid.n[fast] - 1),
                    );
                    let line = |s: usize, m: usize| {
                        let mut a = c;
                        a[slow] = s;
                        a[mid] = m;
                        a[fast] = f_lo;
                        let lo = grid.index(a);
                        (
                            cell_start[lo] as usize,
                            cell_start[lo + (f_hi - f_lo) + 1] as usize,
                        )
                    };
                    let mut runs = [(0usize, 0usize); 5];
                    // This line: the rest of i's cell and the next cell.
                    runs[0] = (i + 1, line(c[slow], c[mid]).1);
                    // The next line of this layer, then the three lines of the next layer.
                    if c[mid] + 1 < grid.n[mid] {
                        runs[1] = line(c[slow], c[mid] + 1);
                    }
                    if c[slow] + 1 < grid.n[slow] {
                        let m_hi = (c[mid] + 1).min(grid.n[mid] - 1);
                        for (r, m) in (c[mid].saturating_sub(1)..=m_hi).enumerate() {
                            runs[2 + r] = line(c[slow] + 1, m);
                        }
                    }
                    // Branch-free: every candidate is written, and kept
                    // (the write position advances) only if within reach;
                    // about half are, a coin toss for a branch.
                    let candidates: usize = runs.iter().map(|&(j0, j1)| j1 - j0).sum();
                    js.reserve(candidates);
                    let free = &mut js.spare_capacity_mut()[..candidates];
                    let mut kept = 0;
                    for (j0, j1) in runs {
                        for (j, xj) in (j0..j1).zip(&pos[j0..j1]) {
                            let cut = ri + rad[j] + skin;
                            free[kept].write(j as u32);
                            kept += ((xj - xi).norm_squared() < cut * cut) as usize;
                        }
                    }
                    // SAFETY: the first `kept` (≤ candidates) spare slots were written.
                    unsafe { js.set_len(before + kept) };
                    debug_assert!(js[before..].windows(2).all(|w| w[0] < w[1]));
                    counts.push((js.len() - before) as u32);
                }
                (counts, js)
            })
            .collect();

        let t2 = Instant::now();
        let old_start = std::mem::take(&mut self.start);
        let old_neighbour = std::mem::take(&mut self.neighbour);
        let old_spring = std::mem::take(&mut self.spring);

        let mut start = Vec::with_capacity(n + 1);
        start.push(0u32);
        let mut neighbour = Vec::with_capacity(chunks.iter().map(|c| c.1.len()).sum());
        for (counts, js) in chunks {
            for c in counts {
                let last = *start.last().unwrap_or(&0);
                start.push(last + c);
            }
            neighbour.extend_from_slice(&js);
        }
        let npairs = neighbour.len();

        // Carry each pair's tangential spring over from the old list.
        let mut spring = vec![Vector3::zeros(); npairs];
        if !old_start.is_empty() {
            let find = |a: u32, b: u32| -> Option<usize> {
                let (s, e) = (
                    old_start[a as usize] as usize,
                    old_start[a as usize + 1] as usize,
                );
                old_neighbour[s..e]
                    .iter()
                    .position(|&x| x == b)
                    .map(|p| s + p)
            };
            spring
                .par_chunks_mut(BUILD_GRAIN)
                .enumerate()
                .for_each(|(chunk, out)| {
                    let k0 = chunk * BUILD_GRAIN;
                    // Row of the first pair of this chunk.
                    let mut i = start.partition_point(|&s| (s as usize) <= k0) - 1;
                    for (off, slot) in out.iter_mut().enumerate() {
                        let k = k0 + off;
                        while start[i + 1] as usize <= k {
                            i += 1;
                        }
                        let (a, b) = (order[i], order[neighbour[k] as usize]);
                        if let Some(p) = find(a, b) {
                            *slot = old_spring[p];
                        } else if let Some(p) = find(b, a) {
                            *slot = -old_spring[p];
                        }
                    }
                });
        }

        let t3 = Instant::now();
        // Row blocks: each accumulates forces for its own rows and for the
        // second members beyond them (j > i, so only forward).
        let nblocks = n.div_ceil(ROW_BLOCK);
        self.blocks.resize_with(nblocks, RowBlock::default);
        let (start_, neighbour_, spring_) = (&start, &neighbour, &spring);
        let reach: Vec<u32> = self
            .blocks
            .par_iter_mut()
            .enumerate()
            .map(|(b, block)| {
                let (start, neighbour, spring) = (start_, neighbour_, spring_);
                let (r0, r1) = (b * ROW_BLOCK, ((b + 1) * ROW_BLOCK).min(n));
                let pairs = &neighbour[start[r0] as usize..start[r1] as usize];
                let end = pairs.iter().map(|&j| j as usize + 1).fold(r1, usize::max);
                block.r0 = r0 as u32;
                block.r1 = r1 as u32;
                // The carried-over springs are those of touching pairs: they
                // make up the "touching" list the next step compares against.
                let first = start[r0] as usize;
                block.touch_pair.clear();
                block.touch_pair.extend(
                    (first..first + pairs.len())
                        .filter(|&k| spring[k] != Vector3::zeros())
                        .map(|k| k as u32),
                );
                block.touching = block.touch_pair.len();
                block.touch_pair.resize(pairs.len() + 1, 0);
                // Only the lengths matter: the pair loop writes these
                // before it reads them.
                block.touch_prev.resize(pairs.len() + 1, 0);
                block.touch_row.resize(pairs.len() + 1, 0);
                block.acc.clear();
                block.acc.resize(end - r0, Accumulator::ZERO);
                end as u32
            })
            .collect();
        for b in 0..nblocks {
            let r0 = self.blocks[b].r0;
            self.blocks[b].first_source = (0..b).find(|&s| reach[s] > r0).unwrap_or(b) as u32;
        }

        self.start = start;
        self.neighbour = neighbour;
        self.spring = spring;
        self.position_at_build.clone_from(&particles.position);
        self.builds += 1;
        let t4 = Instant::now();
        self.timers.sort += t1 - t0;
        self.timers.rows += t2 - t1;
        self.timers.springs += t3 - t2;
        self.timers.blocks += t4 - t3;
    }

    /// Bytes held by the list (capacity).
    pub fn heap_bytes(&self) -> usize {
        use std::mem::size_of;
        let v3 = size_of::<Vector3<f64>>();
        let blocks: usize = self
            .blocks
            .iter()
            .map(|b| {
                (b.touch_pair.capacity() + b.touch_prev.capacity() + b.touch_row.capacity()) * 4
                    + b.acc.capacity() * size_of::<Accumulator>()
            })
            .sum();
        (self.start.capacity()
            + self.neighbour.capacity()
            + self.cell_start.capacity()
            + self.cell_of.capacity())
            * 4
            + (self.spring.capacity() + self.position_at_build.capacity()) * v3
            + self.blocks.capacity() * size_of::<RowBlock>()
            + blocks
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// The skin rule: the cost minimum s = d·√(K v dt/d) between its bounds.
    #[test]
    fn the_skin_follows_the_fastest_particle_between_its_bounds() {
        let rule = SkinRule { diameter: 2e-3 };
        let dt = 8e-6;
        // A jet particle at 1.25 m/s: v dt/d = 0.005, s/d = √(7.9 × 0.005) ≈ 0.199.
        let s = rule.skin(1.25, dt);
        assert!((s / 2e-3 - (7.9f64 * 0.005).sqrt()).abs() < 1e-12, "{s}");
        assert!((s / 2e-3 - 0.1987).abs() < 1e-3, "{s}");
        // Four times the speed, twice the skin (the square root).
        assert!((rule.skin(5.0, dt) / s - 2.0).abs() < 1e-12);
        // At rest: the smallest skin; very fast (and not finite): the largest.
        assert_eq!(rule.skin(0.0, dt), SkinRule::MIN * 2e-3);
        assert_eq!(rule.skin(1e3, dt), SkinRule::MAX * 2e-3);
        assert_eq!(rule.skin(f64::NAN, dt), SkinRule::MAX * 2e-3);
    }

    /// Particles of radius 0.5–2 mm (diameter ratio 4) at random in `extent`.
    fn random_bed(n: usize, extent: [f64; 3], seed: u64) -> Particles {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut p = Particles::default();
        for _ in 0..n {
            let r = rng.gen_range(0.5e-3..2.0e-3);
            let x = Vector3::new(
                rng.gen_range(0.0..extent[0]),
                rng.gen_range(0.0..extent[1]),
                if extent[2] > 0.0 {
                    rng.gen_range(0.0..extent[2])
                } else {
                    0.0
                },
            );
            p.push(0, r, 1.0, 1.0, x);
        }
        p
    }

    /// Every pair within `r_i + r_j + skin`, by position (the slots change
    /// at the build, so pairs are compared by coordinates).
    fn brute_force(p: &Particles, skin: f64) -> Vec<([u64; 3], [u64; 3])> {
        let key = |x: &Vector3<f64>| [x.x.to_bits(), x.y.to_bits(), x.z.to_bits()];
        let mut pairs = Vec::new();
        for i in 0..p.len() {
            for j in i + 1..p.len() {
                let cut = p.radius[i] + p.radius[j] + skin;
                if (p.position[j] - p.position[i]).norm_squared() < cut * cut {
                    let (a, b) = (key(&p.position[i]), key(&p.position[j]));
                    pairs.push(if a < b { (a, b) } else { (b, a) });
                }
            }
        }
        pairs.sort_unstable();
        pairs
    }

    fn listed(list: &NeighbourList, p: &Particles) -> Vec<([u64; 3], [u64; 3])> {
        let key = |x: &Vector3<f64>| [x.x.to_bits(), x.y.to_bits(), x.z.to_bits()];
        let mut pairs = Vec::new();
        for i in 0..p.len() {
            for k in list.start[i] as usize..list.start[i + 1] as usize {
                let j = list.neighbour[k] as usize;
                assert!(j > i, "a half list holds j > i only");
                let (a, b) = (key(&p.position[i]), key(&p.position[j]));
                pairs.push(if a < b { (a, b) } else { (b, a) });
            }
        }
        pairs.sort_unstable();
        pairs
    }

    #[test]
    fn the_list_holds_exactly_the_pairs_within_the_cut_off() {
        // A tall, a wide and a deep box: every axis order of the cell index.
        for (extent, dim) in [
            ([0.02, 0.08, 0.01], Dimension::Slab),
            ([0.10, 0.02, 0.01], Dimension::Slab),
            ([0.02, 0.02, 0.05], Dimension::Slab),
            ([0.10, 0.03, 0.0], Dimension::Disk),
        ] {
            let mut p = random_bed(3000, extent, 7);
            let skin = 2.5e-4;
            let expected = brute_force(&p, skin);
            let mut list = NeighbourList::new(skin);
            list.build(&mut p, extent, dim);
            assert_eq!(listed(&list, &p), expected, "extent {extent:?}");
            // Each row ascends in j: the pair loop's sums follow that order.
            for i in 0..p.len() {
                let row = &list.neighbour[list.start[i] as usize..list.start[i + 1] as usize];
                assert!(row.windows(2).all(|w| w[0] < w[1]), "row {i} of {extent:?}");
            }
            assert!(!expected.is_empty());
        }
    }

    #[test]
    fn the_axis_with_most_cells_varies_slowest() {
        // Tall bed: (y, z, x), the order before this rule.
        assert_eq!(CellGrid::strides([54, 218, 5]), [1, 54 * 5, 54]);
        // Wide bed: (x, z, y).
        assert_eq!(CellGrid::strides([731, 104, 5]), [104 * 5, 1, 104]);
        // Deep box: (z, y, x).
        assert_eq!(CellGrid::strides([4, 6, 20]), [1, 4, 24]);
        // A tie between width and height goes to height.
        assert_eq!(CellGrid::strides([10, 10, 3]), [1, 30, 10]);
    }

    #[test]
    fn a_wide_bed_keeps_pairs_within_one_row_block() {
        // 20,000 spheres of 2 mm, 3 layers deep in a 1.6 m wide, 2 cm deep
        // box: a cell layer across the width holds about 27 particles, so
        // no pair spans more than some 40 rows. Height-major order would
        // put the next layer up some 6,500 rows away.
        let extent = [1.6, 0.05, 0.02];
        let mut p = Particles::default();
        let (d, mut k) = (2.05e-3, 0usize);
        'fill: for iy in 0..20 {
            for iz in 0..9 {
                for ix in 0..727 {
                    if k == 20_000 {
                        break 'fill;
                    }
                    let x = Vector3::new(
                        (ix as f64 + 0.5) * d,
                        (iy as f64 + 0.5) * d,
                        (iz as f64 + 0.5) * d,
                    );
                    p.push(0, 1.0e-3, 1.0, 1.0, x);
                    k += 1;
                }
            }
        }
        let mut list = NeighbourList::new(1.0e-4);
        list.build(&mut p, extent, Dimension::Slab);
        let span = (0..p.len())
            .flat_map(|i| (list.start[i]..list.start[i + 1]).map(move |k| (i, k as usize)))
            .map(|(i, k)| list.neighbour[k] as usize - i)
            .max()
            .unwrap_or(0);
        assert!(list.pairs() > 2 * p.len(), "{} pairs", list.pairs());
        assert!(span < ROW_BLOCK / 2, "pairs span {span} rows");
        assert!(
            list.blocks
                .iter()
                .enumerate()
                .all(|(b, blk)| blk.first_source as usize + 1 >= b)
        );
    }
}
