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
//! On one thread the contact records go to a small ring of blocks' slots
//! instead of the particles' contact view ([`SweepPlan`]): only the blocks
//! drifted and not yet assembled are live, so the ring stays in cache and
//! the records (96 bytes per particle) are not written back to memory.
//!
//! On several threads the blocks are handed out in order, a run of
//! [`RUN_BLOCKS`] at a time, to whichever thread is free (a wavefront, so a
//! thread slowed by a busy core takes fewer): for each of its blocks a
//! thread drifts the blocks the pairs reach that nobody has drifted yet
//! (waiting for one another thread is drifting), computes the pairs, and
//! counts down the blocks these pairs feed; the thread that counts a block
//! to zero assembles it. The atomics order every write before its readers
//! (release when a block is drifted or its pairs are counted, acquire
//! before reading).

//! A step can run this way only when no neighbour rebuild can fall due
//! after its drift (a rebuild comes between the drift and the pairs): the
//! caller checks that first, with the bound
//! [`crate::dem::forces::AssemblyReport::next_speed`]. The drift here does
//! not measure how far the particles have moved since the list was built
//! (that would read the centres at the build, 24 bytes per particle): the
//! caller carries the bound on from step to step instead, and the next
//! staged step measures again.

use std::ops::Range;
use std::sync::atomic::{AtomicU8, AtomicU32, AtomicUsize, Ordering};
use std::time::{Duration, Instant};

use nalgebra::Vector3;
use rayon::prelude::*;

use crate::dem::contact::ContactModel;
use crate::dem::forces::{
    self, AssembleRows, Assembly, AssemblyReport, Bodies, NearWalls, OverlapViolation, PairInput,
    RingBodies, SliceBodies,
};
use crate::dem::integrate::{self, BadState, Domain, DriftExtras, DriftRows};
use crate::dem::neighbours::{Accumulator, NeighbourList, ROW_BLOCK, RowBlock};
use crate::dem::particles::{ContactBody, Particles, WALLS};

/// Blocks a thread takes at a time in a parallel sweep (consecutive, so
/// that the records it drifts for one block's pairs serve the next).
const RUN_BLOCKS: usize = 2;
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

/// One thread's findings (merged in any order: every merge is a max or a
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

/// The arrays one step writes, as raw pointers, so that the threads can
/// each take the rows the wavefront gives them (see the module doc).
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
    radius: &'a [f64],
    mass: &'a [f64],
    inv_mass: &'a [f64],
    inv_inertia: &'a [f64],
    external_force: &'a [Vector3<f64>],
    position: *mut Vector3<f64>,
    velocity: *mut Vector3<f64>,
    angular_velocity: *mut Vector3<f64>,
    contact_view: *mut ContactBody,
    /// The ring the records go to ([`SweepPlan`]; `ring_mask + 1` slots),
    /// or null: they go to `contact_view`.
    ring: *mut ContactBody,
    ring_mask: usize,
    /// The accumulators lent to the blocks in turn ([`SweepPlan`];
    /// `acc_slots` of them), or null.
    acc_ring: *mut Vec<Accumulator>,
    acc_slots: usize,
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
// rows the wavefront gives one thread at a time (module doc).
unsafe impl<M: ContactModel + Sync> Sync for Shared<'_, M> {}

impl<M: ContactModel + Sync> Shared<'_, M> {
    fn rows(&self, b: usize) -> Range<usize> {
        b * ROW_BLOCK..((b + 1) * ROW_BLOCK).min(self.n)
    }

    /// Where block `k`'s contact records are this step: its slot of the
    /// ring, or its rows of the particles' contact view.
    ///
    /// # Safety
    /// `k` is a block (in bounds).
    unsafe fn records(&self, k: usize) -> *mut ContactBody {
        // SAFETY: the ring has a power of two of whole blocks' slots, so
        // block k's rows start at (k·ROW_BLOCK) & mask and fit; the
        // contact view holds every row.
        unsafe {
            if self.ring.is_null() {
                self.contact_view.add(k * ROW_BLOCK)
            } else {
                self.ring.add((k * ROW_BLOCK) & self.ring_mask)
            }
        }
    }

    /// Lends block `b` the accumulators of its slot of the ring (taking
    /// back first those lent to block b − slots, whose last reader is
    /// assembled by then: the ring's size, [`SweepPlan`]).
    ///
    /// # Safety
    /// One thread, blocks in order; nothing else touches the blocks' records.
    unsafe fn lend_accumulators(&self, b: usize) {
        if self.acc_ring.is_null() {
            return;
        }
        // SAFETY: slots and blocks in bounds; exclusive by the caller's promise.
        unsafe {
            let slot = &mut *self.acc_ring.add(b % self.acc_slots);
            if b >= self.acc_slots {
                std::mem::swap(&mut (*self.blocks.add(b - self.acc_slots)).acc, slot);
            }
            let blk = &mut *self.blocks.add(b);
            std::mem::swap(&mut blk.acc, slot);
            // As long as the block's own (the pairs zero them all).
            blk.acc.resize(slot.len(), Accumulator::ZERO);
        }
    }

    /// Takes back the accumulators still lent at the end of the sweep.
    ///
    /// # Safety
    /// As for [`Shared::lend_accumulators`], after the last block.
    unsafe fn return_accumulators(&self) {
        if self.acc_ring.is_null() {
            return;
        }
        let nb = self.n.div_ceil(ROW_BLOCK);
        for b in nb.saturating_sub(self.acc_slots)..nb {
            // SAFETY: as above.
            let (blk, slot) = unsafe {
                (
                    &mut *self.blocks.add(b),
                    &mut *self.acc_ring.add(b % self.acc_slots),
                )
            };
            std::mem::swap(&mut blk.acc, slot);
        }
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
                    contact_view: std::slice::from_raw_parts_mut(self.records(k), len),
                    force: std::slice::from_raw_parts(self.force.add(s), len),
                    torque: std::slice::from_raw_parts(self.torque.add(s), len),
                    inv_mass: &self.inv_mass[r.clone()],
                    inv_inertia: &self.inv_inertia[r.clone()],
                    write_speed: M::LOOKS_AHEAD,
                    extras: if self.ring.is_null() {
                        DriftExtras::Bounded
                    } else {
                        DriftExtras::BoundedFreshRecords {
                            radius: &self.radius[r.clone()],
                            species: &self.species[r],
                        }
                    },
                },
                self.domain,
                self.a.dt,
            )
        };
        debug_assert_eq!(m2, 0.0);
        found.bad = integrate::first(found.bad, bad);
    }

    fn pair_input<B: Bodies>(&self, body: B) -> PairInput<'_, M, B> {
        PairInput {
            model: self.a.model,
            table: self.a.table,
            body,
            start: self.start,
            neighbour: self.neighbour,
            dt: self.a.dt,
        }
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
        // SAFETY: the block's own springs.
        let spring = unsafe {
            std::slice::from_raw_parts_mut(self.spring.add(springs.start), springs.len())
        };
        let worst = if self.ring.is_null() {
            // SAFETY: rows r0..end, drifted and only read meanwhile.
            let rows = unsafe { std::slice::from_raw_parts(self.contact_view.add(r0), end - r0) };
            forces::block(
                &self.pair_input(SliceBodies { rows, first: r0 }),
                blk,
                spring,
            )
        } else {
            // SAFETY: the whole ring, only read meanwhile; the rows the
            // block reaches are drifted into it and no later block's rows
            // have overwritten them (the ring's size, [`SweepPlan`]).
            let ring = unsafe { std::slice::from_raw_parts(self.ring, self.ring_mask + 1) };
            let mask = self.ring_mask;
            forces::block(&self.pair_input(RingBodies { ring, mask }), blk, spring)
        };
        found.pair = forces::worst(found.pair, worst);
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
                    contact_view: std::slice::from_raw_parts(self.records(b), len),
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

    /// The whole step on one thread, block by block: drift up to the
    /// farthest row the block's pairs reach, the pairs, the assembly.
    ///
    /// # Safety
    /// Nothing else runs meanwhile.
    unsafe fn sweep_alone(&self) -> Found {
        let mut found = Found::default();
        let mut drifted = 0;
        // SAFETY (all calls): one thread, blocks in order (module doc).
        for b in 0..self.n.div_ceil(ROW_BLOCK) {
            let t0 = Instant::now();
            let need = unsafe { self.reach(b) };
            while drifted < need {
                unsafe { self.drift(drifted, &mut found) };
                drifted += 1;
            }
            let t1 = Instant::now();
            unsafe { self.lend_accumulators(b) };
            unsafe { self.pairs(b, &mut found) };
            let t2 = Instant::now();
            unsafe { self.assemble(b, &mut found) };
            let t3 = Instant::now();
            found.drift += t1 - t0;
            found.pairs += t2 - t1;
            found.assembly += t3 - t2;
        }
        unsafe { self.return_accumulators() };
        found
    }

    /// One thread's share of a parallel sweep: runs of [`RUN_BLOCKS`]
    /// blocks taken in order from `w.next` until none is left; for each
    /// block, the drift of the rows its pairs reach (each block drifted
    /// once, by whoever needs it first; a block being drifted by another
    /// thread is waited for), its pairs, then the assembly of every block
    /// whose last feeding block this was (the counts in `w.pending`).
    ///
    /// # Safety
    /// `w` was [`Wavefront::reset`] for this step, and the other threads
    /// run only this function on the same `w`.
    unsafe fn sweep_share(&self, w: &Wavefront) -> Found {
        let mut found = Found::default();
        let nb = w.pending.len();
        loop {
            let first = w.next.fetch_add(RUN_BLOCKS, Ordering::Relaxed);
            if first >= nb {
                return found;
            }
            for b in first..(first + RUN_BLOCKS).min(nb) {
                let t0 = Instant::now();
                // SAFETY: only this thread writes block b's record (its pairs).
                let need = unsafe { self.reach(b) };
                for k in b..need {
                    // SAFETY: see `drift_once`.
                    unsafe { self.drift_once(k, w, &mut found) };
                }
                let t1 = Instant::now();
                // SAFETY: the rows block b reaches are drifted (above) and
                // are not written again this step; block b is this thread's.
                unsafe { self.pairs(b, &mut found) };
                let t2 = Instant::now();
                for &f in w.fed_by(b) {
                    // The thread that counts down a block's last feeder
                    // assembles it (AcqRel: every feeder's accumulators are
                    // visible to it).
                    if w.pending[f as usize].fetch_sub(1, Ordering::AcqRel) == 1 {
                        // SAFETY: every block feeding f is done; f's pairs
                        // (among them) needed f drifted; f is assembled once.
                        unsafe { self.assemble(f as usize, &mut found) };
                    }
                }
                let t3 = Instant::now();
                found.drift += t1 - t0;
                found.pairs += t2 - t1;
                found.assembly += t3 - t2;
            }
        }
    }

    /// Drifts block `k` unless it is drifted or being drifted; in the
    /// latter case waits until it is.
    ///
    /// # Safety
    /// As for [`Shared::sweep_share`].
    unsafe fn drift_once(&self, k: usize, w: &Wavefront, found: &mut Found) {
        let state = &w.drift[k];
        if state.load(Ordering::Acquire) == DRIFTED {
            return;
        }
        if state
            .compare_exchange(NOT_DRIFTED, DRIFTING, Ordering::Acquire, Ordering::Acquire)
            .is_ok()
        {
            // SAFETY: this thread won block k: nobody reads its records
            // or positions until DRIFTED is stored, and its forces were
            // written by the last step.
            unsafe { self.drift(k, found) };
            state.store(DRIFTED, Ordering::Release);
        } else {
            let mut spins = 0u32;
            while state.load(Ordering::Acquire) != DRIFTED {
                spins += 1;
                if spins < 256 {
                    std::hint::spin_loop();
                } else {
                    std::thread::yield_now();
                }
            }
        }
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

/// Progress of a drift in a parallel sweep ([`Wavefront::drift`]).
const NOT_DRIFTED: u8 = 0;
const DRIFTING: u8 = 1;
const DRIFTED: u8 = 2;

/// The bookkeeping of a parallel sweep: which blocks each block's pairs
/// feed, and per step the blocks handed out, drifted and still waiting for
/// feeders. Remade after each list build.
#[derive(Debug, Default)]
struct Wavefront {
    /// `fed[fed_start[s]..fed_start[s + 1]]`: the blocks whose assembly
    /// reads block s's accumulators (every b with first_source(b) ≤ s ≤ b).
    fed_start: Vec<u32>,
    fed: Vec<u32>,
    /// Per block, how many blocks feed it (b − first_source(b) + 1).
    feeders: Vec<u32>,
    /// Per block, feeders whose pairs are not done this step.
    pending: Vec<AtomicU32>,
    /// Per block, [`NOT_DRIFTED`], [`DRIFTING`] or [`DRIFTED`] this step.
    drift: Vec<AtomicU8>,
    /// The first block not yet handed out this step.
    next: AtomicUsize,
}

impl Wavefront {
    fn new(blocks: &[RowBlock]) -> Wavefront {
        let nb = blocks.len();
        let feeders: Vec<u32> = (0..nb)
            .map(|b| (b - blocks[b].first_source as usize + 1) as u32)
            .collect();
        let mut count = vec![0u32; nb + 1];
        for (b, blk) in blocks.iter().enumerate() {
            for s in blk.first_source as usize..=b {
                count[s + 1] += 1;
            }
        }
        let mut fed_start = count;
        for s in 0..nb {
            fed_start[s + 1] += fed_start[s];
        }
        let mut fill = fed_start.clone();
        let mut fed = vec![0u32; fed_start[nb] as usize];
        for (b, blk) in blocks.iter().enumerate() {
            for s in blk.first_source as usize..=b {
                fed[fill[s] as usize] = b as u32;
                fill[s] += 1;
            }
        }
        Wavefront {
            fed_start,
            fed,
            feeders,
            pending: (0..nb).map(|_| AtomicU32::new(0)).collect(),
            drift: (0..nb).map(|_| AtomicU8::new(NOT_DRIFTED)).collect(),
            next: AtomicUsize::new(0),
        }
    }

    /// The blocks block `s` feeds, in block order.
    fn fed_by(&self, s: usize) -> &[u32] {
        &self.fed[self.fed_start[s] as usize..self.fed_start[s + 1] as usize]
    }

    /// Ready for a step: nothing handed out, drifted or fed.
    fn reset(&mut self) {
        for (p, &f) in self.pending.iter_mut().zip(&self.feeders) {
            *p.get_mut() = f;
        }
        for d in self.drift.iter_mut() {
            *d.get_mut() = NOT_DRIFTED;
        }
        *self.next.get_mut() = 0;
    }
}

/// What the swept step keeps from step to step (remade after each list
/// build or a change of thread count).
#[derive(Debug, Default)]
pub struct SweepPlan {
    /// (list builds, threads) the plan was made for.
    made_for: Option<(u64, usize)>,
    /// Threads the last swept step ran on.
    threads: usize,
    /// On one thread, the contact records go to this ring of a power of two
    /// of blocks' slots (block k in slot k mod the slot count) instead of
    /// the particles' contact view: it holds the blocks drifted and not yet
    /// assembled, so it stays in cache, and the records of a bed larger
    /// than the caches are not written to memory every step. Empty when
    /// the ring would be no smaller than the bed, or on several threads.
    ring: Vec<ContactBody>,
    /// On one thread, accumulators lent to the blocks in turn (block b
    /// borrows slot b mod the slot count from its pairs until the last
    /// assembly that reads them, then the slot goes to a later block): the
    /// blocks' own accumulators (48 B per row and then some, zeroed by the
    /// pairs and read by the assembly) would stream from memory every step
    /// in a bed larger than the caches; these stay in cache. Empty when
    /// the slots would be no fewer than the blocks, or on several threads.
    acc_ring: Vec<Vec<Accumulator>>,
    /// On several threads, who does what.
    wavefront: Wavefront,
}

impl Clone for SweepPlan {
    /// A plan to be remade (its atomics are per step; nothing to keep).
    fn clone(&self) -> SweepPlan {
        SweepPlan::default()
    }
}

impl SweepPlan {
    /// Threads the last swept step ran on (0 before the first).
    pub fn threads(&self) -> usize {
        self.threads
    }

    /// Blocks' slots in the ring of contact records (0: no ring).
    pub fn ring_blocks(&self) -> usize {
        self.ring.len() / ROW_BLOCK
    }

    /// Slots of accumulators lent to the blocks in turn (0: none).
    pub fn accumulator_slots(&self) -> usize {
        self.acc_ring.len()
    }

    fn update(&mut self, list: &NeighbourList, threads: usize) {
        if self.made_for == Some((list.builds, threads)) {
            return;
        }
        let nb = list.blocks.len();
        self.threads = threads;
        // The ring: at block b the sweep has drifted up to the farthest
        // reach of blocks 0..=b, and blocks b.. are live.
        let slots = if threads <= 1 {
            let (mut drifted, mut live) = (0, 1);
            for b in 0..nb {
                drifted = drifted.max(reach(&list.blocks, b));
                live = live.max(drifted - b);
            }
            live.next_power_of_two()
        } else {
            nb
        };
        if slots < nb {
            let blank =
                ContactBody::new(Vector3::zeros(), 0.0, Vector3::zeros(), 0, Vector3::zeros());
            self.ring.clear();
            self.ring.resize(slots * ROW_BLOCK, blank);
        } else {
            self.ring = Vec::new();
        }
        // The accumulators: block s's are read by the assembly of every
        // block it feeds (first_source(f) ≤ s ≤ f), the last of which runs
        // at iteration last_fed(s).
        let slots = if threads <= 1 {
            let mut last_fed: Vec<usize> = (0..nb).collect();
            for (f, blk) in list.blocks.iter().enumerate() {
                for last in &mut last_fed[blk.first_source as usize..f] {
                    *last = (*last).max(f);
                }
            }
            last_fed
                .iter()
                .enumerate()
                .map(|(s, &f)| f - s + 1)
                .max()
                .unwrap_or(1)
        } else {
            nb
        };
        if slots < nb {
            let longest = list.blocks.iter().map(|b| b.acc.len()).max().unwrap_or(0);
            self.acc_ring.resize_with(slots, Vec::new);
            self.acc_ring.truncate(slots);
            for acc in self.acc_ring.iter_mut() {
                acc.clear();
                acc.reserve(longest);
            }
        } else {
            self.acc_ring = Vec::new();
        }
        self.wavefront = if threads > 1 {
            Wavefront::new(&list.blocks)
        } else {
            Wavefront::default()
        };
        self.made_for = Some((list.builds, threads));
    }
}

/// One step (drift, pairs, assembly with the second half kick) in one
/// sweep, on one thread with the ring of records or on several as a
/// wavefront; `plan` keeps what these need between steps.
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
    let threads = rayon::current_num_threads();
    plan.update(list, threads);
    let (ring, ring_mask) = match plan.ring.len() {
        0 => (std::ptr::null_mut(), 0),
        len => (plan.ring.as_mut_ptr(), len - 1),
    };
    let (acc_ring, acc_slots) = match plan.acc_ring.len() {
        0 => (std::ptr::null_mut(), 0),
        len => (plan.acc_ring.as_mut_ptr(), len),
    };
    let Particles {
        species,
        radius,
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
        radius,
        mass,
        inv_mass,
        inv_inertia,
        external_force,
        position: position.as_mut_ptr(),
        velocity: velocity.as_mut_ptr(),
        angular_velocity: angular_velocity.as_mut_ptr(),
        contact_view: contact_view.as_mut_ptr(),
        ring,
        ring_mask,
        acc_ring,
        acc_slots,
        force: force.as_mut_ptr(),
        torque: torque.as_mut_ptr(),
        wall_force: wall_force.as_mut_ptr(),
        wall_spring: wall_spring.as_mut_ptr(),
        wall_contacts: wall_contacts.as_mut_ptr(),
        spring: list.spring.as_mut_ptr(),
        blocks: list.blocks.as_mut_ptr(),
        near: near.blocks.as_mut_ptr(),
    };
    let found = if threads <= 1 {
        // SAFETY: one thread: nothing runs beside it.
        unsafe { shared.sweep_alone() }
    } else {
        let w = &mut plan.wavefront;
        w.reset();
        let w = &*w;
        // SAFETY: every thread runs its share on the same, reset wavefront.
        (0..threads)
            .into_par_iter()
            .map(|_| unsafe { shared.sweep_share(w) })
            .reduce(Found::default, Found::merge)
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
    fn the_wavefront_knows_which_blocks_each_block_feeds() {
        // Block 1 reaches three blocks ahead (blocks 2–4 are fed by it),
        // the others 300 rows into the next.
        let (b, _) = blocks(
            &[300, 3000, 300, 300, 300, 300, 300, 0],
            &[0, 0, 1, 1, 1, 4, 5, 6],
        );
        let mut w = Wavefront::new(&b);
        let fed: Vec<Vec<u32>> = (0..8).map(|s| w.fed_by(s).to_vec()).collect();
        assert_eq!(
            fed,
            [
                vec![0, 1],
                vec![1, 2, 3, 4],
                vec![2, 3, 4],
                vec![3, 4],
                vec![4, 5],
                vec![5, 6],
                vec![6, 7],
                vec![7],
            ]
        );
        assert_eq!(w.feeders, [1, 2, 2, 3, 4, 2, 2, 2]);
        // Every (feeder, fed) pair once: as many as the feeders' counts.
        assert_eq!(w.fed.len() as u32, w.feeders.iter().sum::<u32>());
        w.next.store(5, Ordering::Relaxed);
        w.drift[3].store(DRIFTED, Ordering::Relaxed);
        w.pending[4].store(0, Ordering::Relaxed);
        w.reset();
        assert_eq!(w.next.load(Ordering::Relaxed), 0);
        assert_eq!(w.drift[3].load(Ordering::Relaxed), NOT_DRIFTED);
        assert_eq!(w.pending[4].load(Ordering::Relaxed), 4);
    }

    #[test]
    fn the_rings_hold_what_is_live_in_one_sweep() {
        let list = |reach_rows: &[usize], first_source: &[u32]| {
            let (blocks, start) = blocks(reach_rows, first_source);
            let mut list = NeighbourList::new(1e-4);
            (list.blocks, list.start) = (blocks, start);
            list
        };
        let mut plan = SweepPlan::default();
        // Reaching 300 rows into the next block: blocks b and b + 1 live.
        plan.update(&list(&[300; 8], &[0, 0, 1, 2, 3, 4, 5, 6]), 1);
        assert_eq!((plan.ring_blocks(), plan.accumulator_slots()), (2, 2));
        // Block 1 reaches rows of block 4: blocks 1–4 live at block 1, and
        // 2–4 at block 2 (drifted already): four slots.
        let far = list(
            &[300, 3000, 300, 300, 300, 300, 300, 0],
            &[0, 0, 1, 1, 1, 4, 5, 6],
        );
        plan.made_for = None;
        plan.update(&far, 1);
        assert_eq!(plan.ring_blocks(), 4);
        // Block 1's accumulators are read up to block 4's assembly.
        assert_eq!(plan.accumulator_slots(), 4);
        let longest = ROW_BLOCK + 3000;
        assert!(plan.acc_ring.iter().all(|a| a.capacity() >= longest));
        // Several threads: no ring, a wavefront.
        plan.made_for = None;
        plan.update(&far, 2);
        assert_eq!(
            (
                plan.ring_blocks(),
                plan.accumulator_slots(),
                plan.wavefront.feeders.len()
            ),
            (0, 0, 8)
        );
        plan.made_for = None;
        plan.update(&list(&[300, 300, 0], &[0, 0, 1]), 1);
        assert_eq!(plan.ring_blocks(), 2);
        // A ring as large as the bed is no ring.
        plan.made_for = None;
        plan.update(&list(&[300, 0], &[0, 0]), 1);
        assert_eq!((plan.ring_blocks(), plan.accumulator_slots()), (0, 0));
    }
}
