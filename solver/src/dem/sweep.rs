//! The whole DEM step in one sweep over the particles, block by block.
//!
//! The staged step ([`crate::dem::integrate::kick_drift`], then
//! [`crate::dem::forces::pair_forces`], then [`crate::dem::forces::assemble`])
//! visits every particle three times, so a bed larger than the caches is
//! read from memory three times per step. Here each block of [`ROW_BLOCK`]
//! rows is drifted, its pairs computed and its forces assembled and kicked
//! while its records are still in cache: a block's pairs read the rows up to
//! their farthest partner (drifted first, a block or so ahead), and its
//! assembly reads the accumulators of its own and earlier blocks (computed
//! by then). Every block goes through exactly what the staged step does to
//! it, in the same order for each particle, so the results are the same
//! bits for any number of threads.
//!
//! In parallel the blocks are cut into contiguous chunks, one sweep each,
//! in three phases: (1) every chunk's head, the blocks the chunk before
//! reaches with its pairs, is drifted; (2) every chunk sweeps its blocks,
//! except that it leaves the assembly of the blocks whose accumulators
//! come partly from the chunk before (the deferred blocks); (3) the
//! deferred blocks are assembled. Within a phase the chunks touch disjoint
//! rows, apart from the heads' contact records, which nobody writes after
//! phase 1.
//!
//! A step can run this way only when no neighbour rebuild can fall due
//! after its drift (a rebuild comes between the drift and the pairs): the
//! caller checks that first, with the bound
//! [`crate::dem::forces::AssemblyReport::next_speed`]. The drift here does
//! not measure how far the particles have moved since the list was built
//! (that would read the centres at the build, 24 bytes per particle): the
//! caller carries the bound on from step to step instead, and the next
//! staged step measures again.

use std::ops::Range;
use std::time::{Duration, Instant};

use nalgebra::Vector3;
use rayon::prelude::*;

use crate::dem::contact::ContactModel;
use crate::dem::forces::{
    self, AssembleRows, Assembly, AssemblyReport, NearWalls, OverlapViolation, PairInput,
};
use crate::dem::integrate::{self, BadState, Domain, DriftRows};
use crate::dem::neighbours::{NeighbourList, ROW_BLOCK, RowBlock};
use crate::dem::particles::{ContactBody, Particles, WALLS};

/// Fewest blocks per chunk when sweeping in parallel.
const MIN_CHUNK_BLOCKS: usize = 4;
/// Chunks per thread when sweeping in parallel: more than one lets a thread
/// that finishes early take another chunk (the second core of a shared
/// machine is often not free).
const CHUNKS_PER_THREAD: usize = 2;
/// Fewest blocks for which the sweep pays on more than one thread. On this
/// project's 2-core machine (32 MiB L3), measured in one process against
/// the staged step on 2 threads: 20k–60k particles 0.97–1.04 (no gain, as
/// the staged step's three passes still hit the L3), 80k 0.82, 320k 0.75;
/// on one thread it pays from 20k (0.85) up and costs nothing at 5k.
pub const PARALLEL_MIN_BLOCKS: usize = 64;

/// True if a step of a bed of `blocks` blocks on `threads` threads runs
/// faster in one sweep than staged (see [`PARALLEL_MIN_BLOCKS`]).
pub fn pays(blocks: usize, threads: usize) -> bool {
    threads <= 1 || blocks >= PARALLEL_MIN_BLOCKS
}

/// What one swept step found, as the staged step's stages report it.
pub struct SweepReport {
    /// The first particle the drift's guards stopped.
    pub bad: Option<BadState>,
    /// The deepest pair overlap beyond the limit.
    pub pair: OverlapViolation,
    pub assembly: AssemblyReport,
    /// Wall time of the step shared out over the drift, the pair loop and
    /// the assembly in proportion to the time the threads spent in each, s.
    pub drift_time: Duration,
    pub pair_time: Duration,
    pub assembly_time: Duration,
}

/// One chunk's findings (merged in any order: every merge is a max or a
/// least-slot choice).
#[derive(Default)]
struct Found {
    next2: f64,
    bad: Option<BadState>,
    pair: OverlapViolation,
    overlap: OverlapViolation,
    non_finite: Option<u32>,
    drift: Duration,
    pairs: Duration,
    assembly: Duration,
}

impl Found {
    fn merge(mut self, o: Found) -> Found {
        self.next2 = self.next2.max(o.next2);
        self.bad = integrate::first(self.bad, o.bad);
        self.pair = forces::worst(self.pair, o.pair);
        self.overlap = forces::worst(self.overlap, o.overlap);
        self.non_finite = match (self.non_finite, o.non_finite) {
            (Some(a), Some(b)) => Some(a.min(b)),
            (a, b) => a.or(b),
        };
        self.drift += o.drift;
        self.pairs += o.pairs;
        self.assembly += o.assembly;
        self
    }
}

/// A chunk of blocks: `blocks`, of which `blocks.start..head_end` are the
/// head (drifted in phase 1) and `blocks.start..deferred_end` the deferred
/// blocks (assembled in phase 3).
#[derive(Debug, Clone)]
struct Chunk {
    blocks: Range<usize>,
    head_end: usize,
    deferred_end: usize,
}

/// The blocks whose rows block `b`'s pairs reach: `b` up to its farthest
/// partner's block.
fn reach(blocks: &[RowBlock], b: usize) -> usize {
    reach_of(&blocks[b], b, blocks.len())
}

/// [`reach`] of block `b`, record `blk`, among `nb` blocks.
fn reach_of(blk: &RowBlock, b: usize, nb: usize) -> usize {
    (blk.r0 as usize + blk.acc.len())
        .div_ceil(ROW_BLOCK)
        .clamp(b + 1, nb)
}

/// Cuts the blocks into `count` chunks of about equal work, or `None` if a
/// chunk would be empty, some chunk's pairs would reach past the next
/// chunk's end, or the blocks of a chunk fed by earlier chunks' pairs
/// would not all come first in it (then the caller takes fewer chunks).
fn chunks(blocks: &[RowBlock], start: &[u32], count: usize) -> Option<Vec<Chunk>> {
    let nb = blocks.len();
    // Work of a block: its listed pairs plus two per row (a listed pair
    // costs about half what a particle's drift and assembly cost).
    let work = |b: &RowBlock| {
        (start[b.r1 as usize] - start[b.r0 as usize]) as u64 + 2 * (b.r1 - b.r0) as u64
    };
    let total: u64 = blocks.iter().map(work).sum();
    let mut cuts = Vec::with_capacity(count + 1);
    let mut sum = 0u64;
    cuts.push(0);
    for (b, blk) in blocks.iter().enumerate() {
        sum += work(blk);
        if cuts.len() < count && sum * count as u64 >= total * cuts.len() as u64 {
            cuts.push(b + 1);
        }
    }
    while cuts.len() <= count {
        cuts.push(nb);
    }
    let cut = |c: usize| cuts[c];
    let mut out: Vec<Chunk> = Vec::with_capacity(count);
    for c in 0..count {
        let range = cut(c)..cut(c + 1);
        let (s, e) = (range.start, range.end);
        let head_end = if c == 0 {
            s
        } else {
            (cut(c - 1)..s).map(|b| reach(blocks, b)).max().unwrap_or(s)
        };
        // Accumulators reach forward only, so the blocks fed from before
        // the chunk come first.
        let deferred_end = if c == 0 {
            s
        } else {
            (s..e)
                .take_while(|&b| (blocks[b].first_source as usize) < s)
                .last()
                .map_or(s, |b| b + 1)
        };
        if e <= s || head_end > e {
            return None;
        }
        if (deferred_end..e).any(|b| (blocks[b].first_source as usize) < s) {
            return None;
        }
        out.push(Chunk {
            blocks: range,
            head_end: head_end.max(s),
            deferred_end,
        });
    }
    Some(out)
}

/// The arrays one step writes, as raw pointers, so that the chunks can
/// each take the rows the schedule gives them (see the module doc).
struct Shared<'a, M: ContactModel> {
    a: &'a Assembly<'a, M>,
    domain: &'a Domain,
    n: usize,
    fresh: bool,
    skin: f64,
    start: &'a [u32],
    neighbour: &'a [u32],
    position_at_build: &'a [Vector3<f64>],
    species: &'a [u8],
    mass: &'a [f64],
    inv_mass: &'a [f64],
    inv_inertia: &'a [f64],
    external_force: &'a [Vector3<f64>],
    position: *mut Vector3<f64>,
    velocity: *mut Vector3<f64>,
    angular_velocity: *mut Vector3<f64>,
    contact_view: *mut ContactBody,
    force: *mut Vector3<f64>,
    torque: *mut Vector3<f64>,
    wall_force: *mut Vector3<f64>,
    wall_spring: *mut [Vector3<f64>; WALLS],
    wall_contacts: *mut u8,
    spring: *mut Vector3<f64>,
    blocks: *mut RowBlock,
    near: *mut Vec<u16>,
}

// SAFETY: the pointers are only dereferenced through the methods below, on
// rows the three-phase schedule gives one chunk at a time (module doc).
unsafe impl<M: ContactModel + Sync> Sync for Shared<'_, M> {}

impl<M: ContactModel + Sync> Shared<'_, M> {
    fn rows(&self, b: usize) -> Range<usize> {
        b * ROW_BLOCK..((b + 1) * ROW_BLOCK).min(self.n)
    }

    /// Half kick and drift of block `k`.
    ///
    /// # Safety
    /// Nothing else reads or writes block `k`'s positions, velocities and
    /// contact records, or writes its forces, meanwhile.
    unsafe fn drift(&self, k: usize, found: &mut Found) {
        let r = self.rows(k);
        let (s, len) = (r.start, r.len());
        // SAFETY: rows of `k` only (in bounds), exclusive by the caller's promise.
        let (m2, bad) = unsafe {
            integrate::drift_rows(
                s,
                DriftRows {
                    position: std::slice::from_raw_parts_mut(self.position.add(s), len),
                    velocity: std::slice::from_raw_parts_mut(self.velocity.add(s), len),
                    angular_velocity: std::slice::from_raw_parts_mut(
                        self.angular_velocity.add(s),
                        len,
                    ),
                    contact_view: std::slice::from_raw_parts_mut(self.contact_view.add(s), len),
                    force: std::slice::from_raw_parts(self.force.add(s), len),
                    torque: std::slice::from_raw_parts(self.torque.add(s), len),
                    inv_mass: &self.inv_mass[r.clone()],
                    inv_inertia: &self.inv_inertia[r.clone()],
                    position_at_build: None,
                },
                self.domain,
                self.a.dt,
            )
        };
        debug_assert_eq!(m2, 0.0);
        found.bad = integrate::first(found.bad, bad);
    }

    /// The pairs of block `b` into its accumulators.
    ///
    /// # Safety
    /// The rows block `b` reaches are drifted and nobody writes their
    /// contact records meanwhile; nobody else touches block `b`'s record
    /// or springs.
    unsafe fn pairs(&self, b: usize, found: &mut Found) {
        // SAFETY: block `b` is in bounds and exclusive by the caller's promise.
        let blk = unsafe { &mut *self.blocks.add(b) };
        let (r0, r1) = (blk.r0 as usize, blk.r1 as usize);
        let end = (r0 + blk.acc.len()).min(self.n);
        let springs = self.start[r0] as usize..self.start[r1] as usize;
        let input = PairInput {
            model: self.a.model,
            table: self.a.table,
            // SAFETY: rows r0..end, drifted and only read meanwhile.
            body: unsafe { std::slice::from_raw_parts(self.contact_view.add(r0), end - r0) },
            body_first: r0,
            start: self.start,
            neighbour: self.neighbour,
            dt: self.a.dt,
        };
        // SAFETY: the block's own springs.
        let spring = unsafe {
            std::slice::from_raw_parts_mut(self.spring.add(springs.start), springs.len())
        };
        found.pair = forces::worst(found.pair, forces::block(&input, blk, spring));
    }

    /// The assembly and second half kick of block `b`.
    ///
    /// # Safety
    /// The pairs of block `b` and of every block that reaches it are done
    /// and nobody writes those blocks' records meanwhile; block `b` is
    /// drifted; nobody else touches its rows.
    unsafe fn assemble(&self, b: usize, found: &mut Found) {
        let r = self.rows(b);
        let (s, len) = (r.start, r.len());
        // SAFETY: as promised by the caller; all rows of `b`, in bounds.
        let (overlap, bad, next2) = unsafe {
            let own = &*self.blocks.add(b);
            let first = own.first_source as usize;
            let sources = std::slice::from_raw_parts(self.blocks.add(first), b - first);
            forces::assemble_rows(
                self.a,
                own,
                sources,
                AssembleRows {
                    force: std::slice::from_raw_parts_mut(self.force.add(s), len),
                    torque: std::slice::from_raw_parts_mut(self.torque.add(s), len),
                    wall_force: std::slice::from_raw_parts_mut(self.wall_force.add(s), len),
                    wall_spring: std::slice::from_raw_parts_mut(self.wall_spring.add(s), len),
                    wall_contacts: std::slice::from_raw_parts_mut(self.wall_contacts.add(s), len),
                    velocity: std::slice::from_raw_parts_mut(self.velocity.add(s), len),
                    angular_velocity: std::slice::from_raw_parts_mut(
                        self.angular_velocity.add(s),
                        len,
                    ),
                    candidates: &mut *self.near.add(b),
                    contact_view: std::slice::from_raw_parts(self.contact_view.add(s), len),
                    species: &self.species[r.clone()],
                    mass: &self.mass[r.clone()],
                    inv_mass: &self.inv_mass[r.clone()],
                    inv_inertia: &self.inv_inertia[r.clone()],
                    external_force: self.a.external.then(|| &self.external_force[r.clone()]),
                    position_at_build: (!self.fresh).then(|| &self.position_at_build[r]),
                },
                self.skin,
                Some(0.5 * self.a.dt),
            )
        };
        found.overlap = forces::worst(found.overlap, overlap);
        found.non_finite = found.non_finite.or(bad);
        found.next2 = found.next2.max(next2);
    }

    /// Phase 2 of chunk `c`: drift (beyond the head), pairs, and the
    /// assembly of every block but the deferred ones, in block order.
    ///
    /// # Safety
    /// Phase 1 is done, and the other chunks run their own phase 2 only.
    unsafe fn sweep(&self, c: &Chunk, next_head: usize) -> Found {
        let mut found = Found::default();
        let mut drifted = c.head_end;
        // SAFETY (all calls): the schedule of the module doc.
        for b in c.blocks.clone() {
            let t0 = Instant::now();
            let need = unsafe { self.reach(b) }.min(next_head);
            while drifted < need {
                unsafe { self.drift(drifted, &mut found) };
                drifted += 1;
            }
            let t1 = Instant::now();
            unsafe { self.pairs(b, &mut found) };
            let t2 = Instant::now();
            if b >= c.deferred_end {
                unsafe { self.assemble(b, &mut found) };
            }
            let t3 = Instant::now();
            found.drift += t1 - t0;
            found.pairs += t2 - t1;
            found.assembly += t3 - t2;
        }
        found
    }

    /// [`reach`] of block `b`.
    ///
    /// # Safety
    /// Nobody writes block `b`'s record meanwhile.
    unsafe fn reach(&self, b: usize) -> usize {
        // SAFETY: `b` is a block (in bounds), only read here.
        let blk = unsafe { &*self.blocks.add(b) };
        reach_of(blk, b, self.n.div_ceil(ROW_BLOCK))
    }
}

/// How the blocks are cut into chunks, kept from step to step (remade after
/// each list build or a change of thread count).
#[derive(Debug, Clone, Default)]
pub struct SweepPlan {
    /// (list builds, threads) the chunks were cut for.
    made_for: Option<(u64, usize)>,
    chunks: Vec<Chunk>,
}

impl SweepPlan {
    /// Chunks the blocks were last cut into (0 before the first swept step).
    pub fn chunk_count(&self) -> usize {
        self.chunks.len()
    }

    fn update(&mut self, list: &NeighbourList, threads: usize) {
        if self.made_for == Some((list.builds, threads)) {
            return;
        }
        let nb = list.blocks.len();
        let want = if threads > 1 {
            (nb / MIN_CHUNK_BLOCKS)
                .min(CHUNKS_PER_THREAD * threads)
                .max(1)
        } else {
            1
        };
        self.chunks = (1..=want)
            .rev()
            .find_map(|count| chunks(&list.blocks, &list.start, count))
            .unwrap_or_else(|| {
                vec![Chunk {
                    blocks: 0..nb,
                    head_end: 0,
                    deferred_end: 0,
                }]
            });
        self.made_for = Some((list.builds, threads));
    }
}

/// One step (drift, pairs, assembly with the second half kick) in one
/// sweep, in as many chunks as there are threads (fewer if the blocks are
/// few or their pairs reach far); `plan` keeps the cut between steps.
pub fn step<M: ContactModel + Sync>(
    a: &Assembly<'_, M>,
    particles: &mut Particles,
    list: &mut NeighbourList,
    near: &mut NearWalls,
    plan: &mut SweepPlan,
    domain: &Domain,
) -> SweepReport {
    let started = Instant::now();
    let n = particles.len();
    let nb = list.blocks.len();
    debug_assert_eq!(nb, n.div_ceil(ROW_BLOCK));
    let fresh = near.built_for == Some(list.builds);
    near.blocks.resize_with(nb, Vec::new);
    near.built_for = Some(list.builds);
    plan.update(list, rayon::current_num_threads());
    let plan = &plan.chunks;
    let Particles {
        species,
        mass,
        inv_mass,
        inv_inertia,
        position,
        velocity,
        angular_velocity,
        contact_view,
        force,
        torque,
        external_force,
        wall_force,
        wall_spring,
        wall_contacts,
        ..
    } = particles;
    let shared = Shared {
        a,
        domain,
        n,
        fresh,
        skin: list.skin,
        start: &list.start,
        neighbour: &list.neighbour,
        position_at_build: &list.position_at_build,
        species,
        mass,
        inv_mass,
        inv_inertia,
        external_force,
        position: position.as_mut_ptr(),
        velocity: velocity.as_mut_ptr(),
        angular_velocity: angular_velocity.as_mut_ptr(),
        contact_view: contact_view.as_mut_ptr(),
        force: force.as_mut_ptr(),
        torque: torque.as_mut_ptr(),
        wall_force: wall_force.as_mut_ptr(),
        wall_spring: wall_spring.as_mut_ptr(),
        wall_contacts: wall_contacts.as_mut_ptr(),
        spring: list.spring.as_mut_ptr(),
        blocks: list.blocks.as_mut_ptr(),
        near: near.blocks.as_mut_ptr(),
    };
    let found = if plan.len() == 1 {
        // SAFETY: one chunk, one thread: nothing runs beside it.
        unsafe { shared.sweep(&plan[0], nb) }
    } else {
        let next_head = |c: usize| plan.get(c + 1).map_or(nb, |n| n.blocks.start);
        // Phase 1: the heads. SAFETY: disjoint blocks, nothing else runs.
        let heads = plan
            .par_iter()
            .map(|c| {
                let mut found = Found::default();
                let t0 = Instant::now();
                for k in c.blocks.start..c.head_end {
                    unsafe { shared.drift(k, &mut found) };
                }
                found.drift += t0.elapsed();
                found
            })
            .reduce(Found::default, Found::merge);
        // Phase 2: the sweeps. SAFETY: the module doc's schedule.
        let sweeps = plan
            .par_iter()
            .enumerate()
            .map(|(i, c)| unsafe { shared.sweep(c, next_head(i)) })
            .reduce(Found::default, Found::merge);
        // Phase 3: the deferred blocks. SAFETY: every pair is done; each
        // block is assembled by one chunk.
        let deferred = plan
            .par_iter()
            .map(|c| {
                let mut found = Found::default();
                let t0 = Instant::now();
                for b in c.blocks.start..c.deferred_end {
                    unsafe { shared.assemble(b, &mut found) };
                }
                found.assembly += t0.elapsed();
                found
            })
            .reduce(Found::default, Found::merge);
        heads.merge(sweeps).merge(deferred)
    };
    let wall = started.elapsed();
    let busy = (found.drift + found.pairs + found.assembly).as_secs_f64();
    let share = |d: Duration| {
        if busy > 0.0 {
            wall.mul_f64(d.as_secs_f64() / busy)
        } else {
            Duration::ZERO
        }
    };
    SweepReport {
        bad: found.bad,
        pair: found.pair,
        assembly: AssemblyReport {
            overlap: found.overlap,
            non_finite: found.non_finite,
            next_speed: found.next2.sqrt(),
        },
        drift_time: share(found.drift),
        pair_time: share(found.pairs),
        assembly_time: share(found.assembly),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `nb` blocks of full rows, four listed pairs per row; block b's
    /// accumulators reach `reach_rows[b]` rows past its end and it is fed
    /// from block `first_source[b]` on.
    fn blocks(reach_rows: &[usize], first_source: &[u32]) -> (Vec<RowBlock>, Vec<u32>) {
        let nb = reach_rows.len();
        let blocks = (0..nb)
            .map(|b| RowBlock {
                r0: (b * ROW_BLOCK) as u32,
                r1: ((b + 1) * ROW_BLOCK) as u32,
                first_source: first_source[b],
                acc: vec![crate::dem::neighbours::Accumulator::ZERO; ROW_BLOCK + reach_rows[b]],
                ..Default::default()
            })
            .collect();
        let start = (0..=nb * ROW_BLOCK).map(|i| 4 * i as u32).collect();
        (blocks, start)
    }

    #[test]
    fn chunks_have_their_heads_and_deferred_blocks() {
        // Every block reaches 300 rows into the next (the last none).
        let reach_rows = [300, 300, 300, 300, 300, 300, 300, 0];
        let first_source = [0, 0, 1, 2, 3, 4, 5, 6];
        let (b, start) = blocks(&reach_rows, &first_source);
        let plan = chunks(&b, &start, 2).expect("two chunks");
        assert_eq!(plan.len(), 2);
        assert_eq!(
            (
                plan[0].blocks.clone(),
                plan[0].head_end,
                plan[0].deferred_end
            ),
            (0..4, 0, 0)
        );
        // Block 3 reaches into block 4 (the head); block 4 is fed by block 3.
        assert_eq!(
            (
                plan[1].blocks.clone(),
                plan[1].head_end,
                plan[1].deferred_end
            ),
            (4..8, 5, 5)
        );
        // Equal work: with 28 listed pairs per row in block 0 (4 elsewhere)
        // the first chunk is blocks 0 and 1 (30,720 + 6,144 of 73,728).
        let dense: Vec<u32> = (0..start.len())
            .map(|i| if i <= ROW_BLOCK { 28 * i } else { 4 * i + 24 * ROW_BLOCK } as u32)
            .collect();
        let plan = chunks(&b, &dense, 2).expect("two chunks");
        assert_eq!(
            (
                plan[0].blocks.clone(),
                plan[1].head_end,
                plan[1].deferred_end
            ),
            (0..2, 3, 3)
        );
    }

    #[test]
    fn chunks_that_cannot_be_swept_apart_are_refused() {
        // Block 1 reaches three blocks ahead: past the end of a two-block chunk.
        let (b, start) = blocks(
            &[300, 3000, 300, 300, 300, 300, 300, 0],
            &[0, 0, 1, 1, 1, 4, 5, 6],
        );
        assert!(chunks(&b, &start, 4).is_none());
        assert!(chunks(&b, &start, 2).is_some());
        // Block 6 is fed from the first chunk, after block 5, which is not.
        let (b, start) = blocks(
            &[300, 300, 300, 2500, 300, 300, 300, 0],
            &[0, 0, 1, 2, 3, 4, 3, 6],
        );
        assert!(chunks(&b, &start, 2).is_none());
        assert_eq!(chunks(&b, &start, 1).expect("one chunk").len(), 1);
    }
}
