//! Narrow phase and force assembly.
//!
//! 1. [`pair_forces`]: every listed pair once, in fixed blocks of
//!    [`ROW_BLOCK`] rows (parallel over blocks). Each block first sorts out
//!    the touching pairs (a branch-free distance test), then runs the
//!    contact law on them [`LANES`] at a time and adds each pair's force and
//!    torque to both members, in pair order, in the block's own
//!    accumulators (Newton's third law inside the block: no per-pair record
//!    is written for a second pass).
//! 2. [`assemble`]: per particle (parallel over the same blocks), the
//!    accumulators of its own block, then those of the earlier blocks that
//!    reach it (fixed order), wall contacts, gravity and the external (gas)
//!    force.
//!
//! The blocks depend on the particle count only and every sum runs in an
//! order fixed by the list, never by the thread schedule, so results are
//! bit-identical for any thread count.

use nalgebra::Vector3;
use rayon::prelude::*;

use crate::dem::contact::{ContactLanes, ContactModel, LANES, LaneParams, Lanes};
use crate::dem::neighbours::{Accumulator, NeighbourList, ROW_BLOCK, RowBlock};
use crate::dem::particles::{ContactBody, Particles, WALLS};
use crate::scene::ContactTable;

/// Largest overlap accepted, as a fraction of the smaller diameter, −.
pub const MAX_OVERLAP: f64 = 0.1;
/// Marks a wall as the "other body" of an overlap.
pub const WALL: u32 = u32::MAX;
/// Entries of the touching lists compared at once when looking for the
/// contacts that opened.
const RUN: usize = 8;

/// The deepest overlap beyond [`MAX_OVERLAP`], if any: (slot, other slot or
/// [`WALL`], overlap over the smaller diameter, −).
pub type OverlapViolation = Option<(u32, u32, f64)>;

pub(crate) fn worst(a: OverlapViolation, b: OverlapViolation) -> OverlapViolation {
    match (a, b) {
        (Some(x), Some(y)) => Some(if (y.0, y.1) < (x.0, x.1) { y } else { x }),
        (x, None) => x,
        (None, y) => y,
    }
}

/// Where the pair loop finds the contact record of a slot.
pub(crate) trait Bodies: Copy {
    /// The record of slot `j`.
    ///
    /// # Safety
    /// `j` is one of the rows the block being computed reaches (its own or
    /// a listed partner's), all of which the records hold.
    unsafe fn at(&self, j: usize) -> &ContactBody;
}

/// The records of slots `first..first + rows.len()`, in order.
#[derive(Clone, Copy)]
pub(crate) struct SliceBodies<'a> {
    pub rows: &'a [ContactBody],
    pub first: usize,
}

impl Bodies for SliceBodies<'_> {
    #[inline(always)]
    unsafe fn at(&self, j: usize) -> &ContactBody {
        debug_assert!(j >= self.first && j - self.first < self.rows.len());
        // SAFETY: by the caller's promise, j − first is in bounds.
        unsafe { self.rows.get_unchecked(j - self.first) }
    }
}

/// The records in a ring of a power of two of slots: slot `j` at `j & mask`
/// (the one-sweep step's, [`crate::dem::sweep`]).
#[derive(Clone, Copy)]
pub(crate) struct RingBodies<'a> {
    pub ring: &'a [ContactBody],
    pub mask: usize,
}

impl Bodies for RingBodies<'_> {
    #[inline(always)]
    unsafe fn at(&self, j: usize) -> &ContactBody {
        debug_assert!(self.ring.len() == self.mask + 1);
        // SAFETY: j & mask < ring.len() = mask + 1.
        unsafe { self.ring.get_unchecked(j & self.mask) }
    }
}

/// Read-only state the pair loop needs.
pub(crate) struct PairInput<'a, M: ContactModel, B: Bodies> {
    pub model: &'a M,
    pub table: &'a ContactTable,
    /// The contact records.
    pub body: B,
    pub start: &'a [u32],
    pub neighbour: &'a [u32],
    pub dt: f64,
}

/// Computes every listed pair's contact force into the blocks'
/// accumulators of `list` (read by [`assemble`], which must follow); pairs
/// within the law's [`ContactModel::LOOK_AHEAD`] of touching go to it too.
pub fn pair_forces<M: ContactModel>(
    model: &M,
    table: &ContactTable,
    particles: &mut Particles,
    list: &mut NeighbourList,
    dt: f64,
) -> OverlapViolation {
    let input = PairInput {
        model,
        table,
        body: SliceBodies {
            rows: &particles.contact_view,
            first: 0,
        },
        start: &list.start,
        neighbour: &list.neighbour,
        dt,
    };
    blocks(&input, &mut list.blocks, &mut list.spring)
}

/// Splits the blocks (and their springs) in halves down to one block per task.
fn blocks<M: ContactModel>(
    input: &PairInput<'_, M, SliceBodies<'_>>,
    blocks_: &mut [RowBlock],
    spring: &mut [Vector3<f64>],
) -> OverlapViolation {
    match blocks_.len() {
        0 => None,
        1 => block(input, &mut blocks_[0], spring),
        len => {
            let (a, b) = blocks_.split_at_mut(len / 2);
            let pairs = (input.start[b[0].r0 as usize] - input.start[a[0].r0 as usize]) as usize;
            let (sa, sb) = spring.split_at_mut(pairs);
            let (va, vb) = rayon::join(|| blocks(input, a, sa), || blocks(input, b, sb));
            worst(va, vb)
        }
    }
}

/// The overlap guard of a group of lanes, one comparison for the group: the
/// first of the `valid` lanes whose overlap exceeds [`MAX_OVERLAP`] of the
/// smaller diameter (`2 × smaller_radius`), with that ratio.
#[inline(always)]
fn too_deep(overlap: Lanes, smaller_radius: Lanes, valid: usize) -> Option<(usize, f64)> {
    let deep = overlap.simd_gt(Lanes::splat(MAX_OVERLAP * 2.0) * smaller_radius);
    let deep = deep.to_bitmask() & ((1u32 << valid) - 1);
    (deep != 0).then(|| {
        let l = deep.trailing_zeros() as usize;
        (
            l,
            overlap.as_array()[l] / (2.0 * smaller_radius.as_array()[l]),
        )
    })
}

/// Four rows of four into four lanes of four: `out[c]` holds `rows[l][c]` in lane `l`.
#[inline(always)]
fn transpose(rows: [[f64; LANES]; LANES]) -> [Lanes; LANES] {
    Lanes::transpose(rows.map(Lanes::new))
}

/// One block of rows; `spring` holds the springs of its pairs.
pub(crate) fn block<M: ContactModel, B: Bodies>(
    input: &PairInput<'_, M, B>,
    blk: &mut RowBlock,
    spring: &mut [Vector3<f64>],
) -> OverlapViolation {
    let (r0, r1) = (blk.r0 as usize, blk.r1 as usize);
    let base = input.start[r0] as usize;
    let body = input.body;
    let ahead = M::LOOK_AHEAD * 0.5 * input.dt;

    // Pass 1: which listed pairs touch (or are within the law's look-ahead)?
    // About half do, so "touching?" is a coin toss for the branch
    // predictor: the test is branch-free and only compacts the touching
    // pairs (the springs are not touched here).
    std::mem::swap(&mut blk.touch_pair, &mut blk.touch_prev);
    let before = std::mem::replace(&mut blk.touching, 0);
    let mut count = 0;
    let (touch_pair, touch_row) = (&mut blk.touch_pair, &mut blk.touch_row);
    for i in r0..r1 {
        // SAFETY: the block's own row.
        let [xi, yi, zi, ri] = unsafe { body.at(i) }.rows()[0];
        // SAFETY: as above. (Read only by a law that looks ahead.)
        let si = unsafe { body.at(i) }.speed;
        let (k0, k1) = (input.start[i] as usize, input.start[i + 1] as usize);
        for (k, &j) in (k0..k1).zip(input.neighbour[k0..k1].iter()) {
            debug_assert!(count < touch_pair.len() - 1);
            // SAFETY: the list holds particle slots only, within the rows
            // the block reaches, and `count` ≤ the block's pairs < the
            // touch lists' length.
            let bj = unsafe { body.at(j as usize) };
            let [xj, yj, zj, rj] = bj.rows()[0];
            // A law that looks ahead also gets the gaps its bodies can
            // close in half a step (a compile-time choice: the others
            // compare with r_i + r_j exactly, without reading the speeds).
            let reach = if M::LOOKS_AHEAD {
                ri + rj + (si + bj.speed) * ahead
            } else {
                ri + rj
            };
            let (dx, dy, dz) = (xj - xi, yj - yi, zj - zi);
            let apart = dx * dx + dy * dy + dz * dz >= reach * reach;
            unsafe {
                *touch_pair.get_unchecked_mut(count) = k as u32;
                *touch_row.get_unchecked_mut(count) = i as u32;
            }
            count += (!apart) as usize;
        }
    }
    blk.touching = count;
    // A contact that has just opened forgets its spring: the pairs touching
    // in the last step but not now (both lists ascend; a sentinel ends the new one).
    // Most contacts last from one step to the next, so the two lists run
    // equal for long stretches: those are skipped eight entries at a time.
    blk.touch_pair[count] = u32::MAX;
    let (prev, now) = (&blk.touch_prev[..before], &blk.touch_pair[..=count]);
    let (mut p, mut q) = (0, 0);
    while p < before {
        if let (Some(a), Some(b)) = (
            prev[p..].first_chunk::<RUN>(),
            now[q..].first_chunk::<RUN>(),
        ) && a == b
        {
            p += RUN;
            q += RUN;
            continue;
        }
        let k = prev[p];
        while now[q] < k {
            q += 1;
        }
        if now[q] == k {
            q += 1;
        } else {
            spring[k as usize - base] = Vector3::zeros();
        }
        p += 1;
    }

    // Pass 2: the contact law, LANES touching pairs at a time (the last
    // group padded with copies of its first pair, whose results are dropped).
    for a in blk.acc.iter_mut() {
        *a = Accumulator::ZERO;
    }
    // One species: every lane has the same parameters (a loop of its own,
    // so the parameters stay in registers and no lane looks them up).
    if let [only] = input.table.pairs.as_slice() {
        let params = LaneParams::uniform(only);
        contacts(input, blk, spring, base, count, |_, _| params)
    } else {
        let table = input.table;
        contacts(input, blk, spring, base, count, |bi, bj| {
            LaneParams::per_lane(std::array::from_fn(|l| {
                table.pair(bi[l].species as u8, bj[l].species as u8)
            }))
        })
    }
}

/// Pass 2 of [`block`]: the contact law on its `count` touching pairs, with
/// `params` giving the pair parameters of a group of lanes.
#[inline(always)]
fn contacts<M: ContactModel, B: Bodies>(
    input: &PairInput<'_, M, B>,
    blk: &mut RowBlock,
    spring: &mut [Vector3<f64>],
    base: usize,
    count: usize,
    params: impl Fn(&[&ContactBody; LANES], &[&ContactBody; LANES]) -> LaneParams,
) -> OverlapViolation {
    let (r0, body, dt) = (blk.r0 as usize, input.body, input.dt);
    let mut violation = None;
    let mut g = 0;
    while g < count {
        let valid = (count - g).min(LANES);
        let mut pair = [0usize; LANES];
        let mut row = [0usize; LANES];
        let mut other = [0usize; LANES];
        for l in 0..LANES {
            let m = g + if l < valid { l } else { 0 };
            pair[l] = blk.touch_pair[m] as usize;
            row[l] = blk.touch_row[m] as usize;
            other[l] = input.neighbour[pair[l]] as usize;
        }
        debug_assert!(pair.iter().all(|&k| k >= base && k - base < spring.len()));
        // Gather the two bodies of every lane: each body row is one 4-wide
        // load, and a 4×4 transpose turns four rows into per-quantity lanes.
        // SAFETY: rows and partners are particle slots (< n), pairs are the block's own.
        let bi: [&ContactBody; LANES] = row.map(|i| unsafe { body.at(i) });
        let bj: [&ContactBody; LANES] = other.map(|j| unsafe { body.at(j) });
        let [xi, yi, zi, ri] = transpose(bi.map(|b| b.rows()[0]));
        let [xj, yj, zj, rj] = transpose(bj.map(|b| b.rows()[0]));
        let [vxi, vyi, vzi, _] = transpose(bi.map(|b| b.rows()[1]));
        let [vxj, vyj, vzj, _] = transpose(bj.map(|b| b.rows()[1]));
        let [wxi, wyi, wzi, _] = transpose(bi.map(|b| b.rows()[2]));
        let [wxj, wyj, wzj, _] = transpose(bj.map(|b| b.rows()[2]));
        let [sx, sy, sz, _] = transpose(pair.map(|k| {
            let s = unsafe { spring.get_unchecked(k - base) };
            [s.x, s.y, s.z, 0.0]
        }));
        // n = d/|d|, δ = r_i + r_j − |d|; v_rel = v_i − v_j + (ω_i r_i + ω_j r_j) × n.
        let (dx, dy, dz) = (xj - xi, yj - yi, zj - zi);
        let dist = (dx * dx + dy * dy + dz * dz).sqrt();
        let inv = Lanes::ONE / dist;
        let (nx, ny, nz) = (dx * inv, dy * inv, dz * inv);
        let (ox, oy, oz) = (
            wxi * ri + wxj * rj,
            wyi * ri + wyj * rj,
            wzi * ri + wzj * rj,
        );
        let params = params(&bi, &bj);
        let zero = [Lanes::ZERO; 3];
        let mut c = ContactLanes {
            params,
            overlap: ri + rj - dist,
            normal: [nx, ny, nz],
            v_rel: [
                vxi - vxj + (oy * nz - oz * ny),
                vyi - vyj + (oz * nx - ox * nz),
                vzi - vzj + (ox * ny - oy * nx),
            ],
            spring: [sx, sy, sz],
            force: zero,
            tangential: zero,
        };
        input.model.force_lanes(&mut c, dt);
        // Torque r (n × F_t) on both bodies (n × F_t as nalgebra's cross).
        let [fx, fy, fz] = c.force;
        let [tx, ty, tz] = c.tangential;
        let twist = [ny * tz - nz * ty, nz * tx - nx * tz, nx * ty - ny * tx];
        let (ti, tj) = (twist.map(|t| t * ri), twist.map(|t| t * rj));
        // Back to one row per lane: (F, T_i.x), (−F, T_j.x), (T_i.yz, T_j.yz), spring.
        let on_i = Lanes::transpose([fx, fy, fz, ti[0]]).map(Lanes::to_array);
        let on_j = Lanes::transpose([-fx, -fy, -fz, tj[0]]).map(Lanes::to_array);
        let yz = Lanes::transpose([ti[1], ti[2], tj[1], tj[2]]).map(Lanes::to_array);
        let new_spring = Lanes::transpose([c.spring[0], c.spring[1], c.spring[2], Lanes::ZERO])
            .map(Lanes::to_array);
        // Sums in pair order: +F on i, −F on j (a − b is a + (−b) exactly).
        debug_assert!(
            row.iter()
                .chain(&other)
                .all(|&j| j >= r0 && j - r0 < blk.acc.len())
        );
        for l in 0..valid {
            let [sx, sy, sz, _] = new_spring[l];
            // SAFETY: as for the gather; the accumulators reach every
            // partner of the block's pairs (built so in `NeighbourList::build`).
            unsafe {
                *spring.get_unchecked_mut(pair[l] - base) = Vector3::new(sx, sy, sz);
                let ai = blk.acc.get_unchecked_mut(row[l] - r0);
                ai.add(on_i[l], [yz[l][0], yz[l][1]]);
                let aj = blk.acc.get_unchecked_mut(other[l] - r0);
                aj.add(on_j[l], [yz[l][2], yz[l][3]]);
            }
        }
        if violation.is_none()
            && let Some((l, ratio)) = too_deep(c.overlap, ri.min(rj), valid)
        {
            violation = Some((row[l] as u32, other[l] as u32, ratio));
        }
        g += LANES;
    }
    violation
}

/// Plane walls of the box: a point on the plane (as an offset along its
/// axis) and the axis/sign of the inward normal.
#[derive(Debug, Clone, Copy)]
pub struct Wall {
    /// Axis of the normal (0 = x, 1 = y, 2 = z).
    pub axis: usize,
    /// Coordinate of the plane along `axis`, m.
    pub offset: f64,
    /// +1 if the inward normal points along +axis, −1 otherwise.
    pub sign: f64,
}

impl Wall {
    /// Distance of the point `x` from the wall along its inward normal, m
    /// (negative beyond the wall).
    #[inline(always)]
    pub fn distance(&self, x: &Vector3<f64>) -> f64 {
        (x[self.axis] - self.offset) * self.sign
    }
}

/// Everything [`assemble`] needs besides the particles and the list.
pub struct Assembly<'a, M: ContactModel> {
    pub model: &'a M,
    pub table: &'a ContactTable,
    pub walls: &'a [Wall],
    /// Gravitational acceleration, m/s².
    pub gravity: Vector3<f64>,
    /// DEM time step, s.
    pub dt: f64,
    /// Background viscous damping rate 1/τ, 1/s: adds −m v/τ and −I ω/τ
    /// (settling only; zero during a run).
    pub damping: f64,
    /// The particles' `external_force` may be nonzero (a gas coupling, or
    /// forces set by hand). When false the assembly does not read it: the
    /// sum it would add is all zeros, and adding +0.0 or −0.0 after the
    /// gravity term (which holds a +0.0 in every component gravity has not)
    /// changes no bit.
    pub external: bool,
}

/// What [`assemble`] found: the deepest overlap beyond the limit and the
/// first particle whose velocity is no longer finite after the kick.
pub struct AssemblyReport {
    pub overlap: OverlapViolation,
    pub non_finite: Option<u32>,
    /// The largest speed a next step of the same dt will drift a particle
    /// with, max |v + F/m·dt/2|, m/s: that drift moves no particle farther
    /// than `next_speed · dt`.
    pub next_speed: f64,
}

/// Sums the pair forces collected by [`pair_forces`], wall contacts, gravity
/// and external forces into each particle's force and torque, then (if
/// `kick`) applies the second half kick of the integrator, v += F/m·dt/2,
/// ω += T/I·dt/2, in the same pass over each block of rows (one sweep over
/// the particles instead of two). `near` is remade first if the list was
/// rebuilt since it was made.
pub fn assemble<M: ContactModel>(
    a: &Assembly<'_, M>,
    particles: &mut Particles,
    list: &NeighbourList,
    near: &mut NearWalls,
    kick: bool,
) -> AssemblyReport {
    let Particles {
        species,
        mass,
        inv_mass,
        inv_inertia,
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
    let blocks = &list.blocks;
    let half = kick.then_some(0.5 * a.dt);
    let fresh = near.built_for == Some(list.builds);
    near.blocks.resize_with(blocks.len(), Vec::new);
    near.built_for = Some(list.builds);
    let (at_build, skin) = (&list.position_at_build, list.skin);
    debug_assert_eq!(blocks.len(), force.len().div_ceil(ROW_BLOCK));
    let (overlap, non_finite, next2) = (
        force.par_chunks_mut(ROW_BLOCK),
        torque.par_chunks_mut(ROW_BLOCK),
        wall_force.par_chunks_mut(ROW_BLOCK),
        wall_spring.par_chunks_mut(ROW_BLOCK),
        wall_contacts.par_chunks_mut(ROW_BLOCK),
        velocity.par_chunks_mut(ROW_BLOCK),
        angular_velocity.par_chunks_mut(ROW_BLOCK),
        near.blocks.par_iter_mut(),
        (
            contact_view.par_chunks(ROW_BLOCK),
            species.par_chunks(ROW_BLOCK),
            mass.par_chunks(ROW_BLOCK),
            inv_mass.par_chunks(ROW_BLOCK),
            inv_inertia.par_chunks(ROW_BLOCK),
            external_force.par_chunks(ROW_BLOCK),
        ),
    )
        .into_par_iter()
        .enumerate()
        .map(
            |(b, (f, t, wf, springs, touching, v, w, candidates, inputs))| {
                let (body, species, mass, inv_mass, inv_inertia, external) = inputs;
                let own = &blocks[b];
                let r0 = b * ROW_BLOCK;
                assemble_rows(
                    a,
                    own,
                    &blocks[own.first_source as usize..b],
                    AssembleRows {
                        force: f,
                        torque: t,
                        wall_force: wf,
                        wall_spring: springs,
                        wall_contacts: touching,
                        velocity: v,
                        angular_velocity: w,
                        candidates,
                        contact_view: body,
                        species,
                        mass,
                        inv_mass,
                        inv_inertia,
                        external_force: a.external.then_some(external),
                        position_at_build: (!fresh).then(|| &at_build[r0..r0 + body.len()]),
                    },
                    skin,
                    half,
                )
            },
        )
        .reduce(
            || (None, None, 0.0),
            |a, b| (worst(a.0, b.0), a.1.min(b.1).or(a.1).or(b.1), a.2.max(b.2)),
        );
    AssemblyReport {
        overlap,
        non_finite,
        next_speed: next2.sqrt(),
    }
}

/// One block of rows as [`assemble_rows`] reads and writes it.
pub(crate) struct AssembleRows<'a> {
    pub force: &'a mut [Vector3<f64>],
    pub torque: &'a mut [Vector3<f64>],
    pub wall_force: &'a mut [Vector3<f64>],
    pub wall_spring: &'a mut [[Vector3<f64>; WALLS]],
    pub wall_contacts: &'a mut [u8],
    pub velocity: &'a mut [Vector3<f64>],
    pub angular_velocity: &'a mut [Vector3<f64>],
    /// The block's candidate wall contacts ([`NearWalls`]).
    pub candidates: &'a mut Vec<u16>,
    pub contact_view: &'a [ContactBody],
    pub species: &'a [u8],
    pub mass: &'a [f64],
    pub inv_mass: &'a [f64],
    pub inv_inertia: &'a [f64],
    /// The external force, if it may be nonzero ([`Assembly::external`]).
    pub external_force: Option<&'a [Vector3<f64>]>,
    /// The centres at the last list build, if the candidates must be remade.
    pub position_at_build: Option<&'a [Vector3<f64>]>,
}

/// [`assemble`] on the block `own` (its accumulators and those of
/// `sources`, the earlier blocks that reach it, in block order): the
/// deepest overlap beyond the limit, the first particle whose velocity is
/// not finite after the kick, and the largest squared speed a next step
/// of `a.dt` will drift a particle with, |v + F/m·dt/2|² (m²/s²).
#[inline(always)]
pub(crate) fn assemble_rows<M: ContactModel>(
    a: &Assembly<'_, M>,
    own: &RowBlock,
    sources: &[RowBlock],
    rows: AssembleRows<'_>,
    skin: f64,
    half: Option<f64>,
) -> (OverlapViolation, Option<u32>, f64) {
    let AssembleRows {
        force: f,
        torque: t,
        wall_force: wf,
        wall_spring: springs,
        wall_contacts: touching,
        velocity: v,
        angular_velocity: w,
        candidates,
        contact_view: body,
        species,
        mass,
        inv_mass,
        inv_inertia,
        external_force: external,
        position_at_build,
    } = rows;
    let r0 = own.r0 as usize;
    if let Some(at_build) = position_at_build {
        near_walls(a.walls, at_build, body, skin, touching, springs, candidates);
    }
    // 1. The pair sums of each particle.
    for (o, (f, t)) in f.iter_mut().zip(t.iter_mut()).enumerate() {
        (*f, *t) = collect(own, sources, r0 + o);
    }
    // 2. Wall contacts: force into `wf`, torque added to `t`.
    let overlap = walls(
        a,
        r0,
        WallRows {
            body,
            species,
            candidates,
            torque: t,
            wall_force: wf,
            springs,
            touching,
        },
    );
    // 3. Gravity, the external force, damping and the half kick; the speed
    //    of the next drift, v + F/m·dt/2.
    let (mut bad, mut next2, next_half) = (None, 0.0f64, 0.5 * a.dt);
    let rows = f.iter_mut().zip(t.iter_mut()).zip(wf.iter());
    let state = v.iter_mut().zip(w.iter_mut()).zip(body);
    let props = mass.iter().zip(inv_mass).zip(inv_inertia);
    for (o, (((f, t), fw), (((v, w), body), ((&m, &im), &ii)))) in
        rows.zip(state.zip(props)).enumerate()
    {
        *f = *f + fw + a.gravity * m;
        if let Some(external) = external {
            *f += external[o];
        }
        if a.damping > 0.0 {
            *f -= body.velocity * (m * a.damping);
            *t -= body.angular_velocity * (a.damping / ii);
        }
        if let Some(half) = half {
            *v += *f * (im * half);
            *w += *t * (ii * half);
            if bad.is_none() && !(v.sum() + w.sum()).is_finite() {
                bad = Some((r0 + o) as u32);
            }
        }
        next2 = next2.max((*v + *f * (im * next_half)).norm_squared());
    }
    (overlap, bad, next2)
}

/// The pair force and torque on particle `i`: its own block's accumulator,
/// then those of the earlier blocks that reach it, in block order.
#[inline(always)]
fn collect(own: &RowBlock, sources: &[RowBlock], i: usize) -> (Vector3<f64>, Vector3<f64>) {
    let Accumulator {
        force: mut fi,
        torque: mut ti,
    } = own.acc[i - own.r0 as usize];
    for s in sources {
        if let Some(acc) = s.acc.get(i - s.r0 as usize) {
            fi += acc.force;
            ti += acc.torque;
        }
    }
    (fi, ti)
}

/// A hint to bring the cache line holding `x` into the first-level cache
/// (no effect on results; nothing on other targets).
#[inline(always)]
fn prefetch<T>(x: &T) {
    #[cfg(target_arch = "x86_64")]
    // SAFETY: a prefetch never faults and `x` is a valid reference.
    unsafe {
        use std::arch::x86_64::{_MM_HINT_T0, _mm_prefetch};
        _mm_prefetch::<_MM_HINT_T0>((x as *const T).cast::<i8>());
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = x;
}

/// One value of each of [`LANES`] contacts.
#[inline(always)]
fn lanes(f: impl Fn(usize) -> f64) -> Lanes {
    Lanes::new([f(0), f(1), f(2), f(3)])
}

// `lanes` and the wall pass spell out their four lanes.
const _: () = assert!(LANES == 4);
// A wall contact of a block, `row × WALLS + wall`, fits a u16.
const _: () = assert!(ROW_BLOCK * WALLS <= 1 << 16);

/// One block of rows as [`walls`] reads and writes it.
struct WallRows<'a> {
    body: &'a [ContactBody],
    species: &'a [u8],
    /// The block's (particle, wall) pairs that can touch ([`NearWalls`]).
    candidates: &'a [u16],
    /// Torque so far (the pair torque), N·m: the wall torques are added.
    torque: &'a mut [Vector3<f64>],
    /// Result: the force of the walls, N.
    wall_force: &'a mut [Vector3<f64>],
    springs: &'a mut [[Vector3<f64>; WALLS]],
    touching: &'a mut [u8],
}

/// The wall contacts of one block of rows (first row `r0`), in two passes
/// like the pairs: a branch-free overlap test of the block's candidate
/// (particle, wall) pairs ([`NearWalls`], in particle then wall order) that
/// lists the touching ones, then the contact law on them [`LANES`] at a
/// time. Each particle's wall forces and torques are summed in wall order,
/// as a particle-by-particle loop would.
fn walls<M: ContactModel>(a: &Assembly<'_, M>, r0: usize, rows: WallRows<'_>) -> OverlapViolation {
    let WallRows {
        body,
        species,
        candidates,
        torque,
        wall_force,
        springs,
        touching,
    } = rows;
    debug_assert!(a.walls.len() <= WALLS && body.len() <= ROW_BLOCK);
    // Pass 1: contact k is particle k / WALLS of the block, wall k % WALLS.
    // (Left uninitialised: the first `count` entries are written before they are read.)
    let mut hits = [std::mem::MaybeUninit::<u16>::uninit(); ROW_BLOCK * WALLS];
    let mut count = 0;
    let ahead = M::LOOK_AHEAD * 0.5 * a.dt;
    for &k in candidates {
        let (o, w) = (k as usize / WALLS, k as usize % WALLS);
        debug_assert!(o < body.len() && w < a.walls.len() && count < hits.len());
        // SAFETY: candidates name the block's rows and the walls (`near_walls`),
        // and there are at most ROW_BLOCK × WALLS of them.
        let (b, wall) = unsafe { (body.get_unchecked(o), a.walls.get_unchecked(w)) };
        let reach = if M::LOOKS_AHEAD {
            b.radius + b.speed * ahead
        } else {
            b.radius
        };
        let touch = reach > wall.distance(&b.position);
        unsafe { hits.get_unchecked_mut(count) }.write(k);
        count += touch as usize;
        // The springs are read by pass 2 only, a few hundred scattered
        // over the block's: ask for this one now, so it is in cache then.
        prefetch(&springs[o][w]);
        // A contact that has just opened forgets its spring.
        let bit = 1u8 << w;
        let was = touching[o] & bit != 0;
        if was && !touch {
            springs[o][w] = Vector3::zeros();
        }
        touching[o] = (touching[o] & !bit) | ((touch as u8) << w);
    }
    for fw in wall_force.iter_mut() {
        *fw = Vector3::zeros();
    }

    // Pass 2: the contact law, LANES contacts at a time (the last group
    // padded with copies of its first contact, whose results are dropped).
    let mut violation = None;
    let table = &a.table.walls;
    let mut g = 0;
    while g < count {
        let valid = (count - g).min(LANES);
        // SAFETY: g + l < count for l < valid, and pass 1 wrote entries 0..count.
        let k =
            |l: usize| unsafe { hits[g + if l < valid { l } else { 0 }].assume_init() } as usize;
        let k = [k(0), k(1), k(2), k(3)];
        let o = [k[0] / WALLS, k[1] / WALLS, k[2] / WALLS, k[3] / WALLS];
        let w = [k[0] % WALLS, k[1] % WALLS, k[2] % WALLS, k[3] % WALLS];
        let b = [&body[o[0]], &body[o[1]], &body[o[2]], &body[o[3]]];
        let wall = [
            &a.walls[w[0]],
            &a.walls[w[1]],
            &a.walls[w[2]],
            &a.walls[w[3]],
        ];
        let s = [
            springs[o[0]][w[0]],
            springs[o[1]][w[1]],
            springs[o[2]][w[2]],
            springs[o[3]][w[3]],
        ];
        let r = lanes(|l| b[l].radius);
        // Overlap, and the normal from the particle towards the wall.
        let overlap = lanes(|l| b[l].radius - wall[l].distance(&b[l].position));
        let normal = |axis: usize| {
            lanes(|l| {
                if wall[l].axis == axis {
                    -wall[l].sign
                } else {
                    0.0
                }
            })
        };
        let n = [normal(0), normal(1), normal(2)];
        // v_rel = v + (ω r) × n (nalgebra's cross, term for term).
        let om = |c: usize| lanes(|l| b[l].angular_velocity[c]) * r;
        let om = [om(0), om(1), om(2)];
        let vel = |c: usize| lanes(|l| b[l].velocity[c]);
        let v_rel = [
            vel(0) + (om[1] * n[2] - om[2] * n[1]),
            vel(1) + (om[2] * n[0] - om[0] * n[2]),
            vel(2) + (om[0] * n[1] - om[1] * n[0]),
        ];
        let spring = [lanes(|l| s[l].x), lanes(|l| s[l].y), lanes(|l| s[l].z)];
        let params = if let [only] = table.as_slice() {
            LaneParams::uniform(only)
        } else {
            LaneParams::per_lane(std::array::from_fn(|l| &table[species[o[l]] as usize]))
        };
        let zero = [Lanes::ZERO; 3];
        let mut c = ContactLanes {
            params,
            overlap,
            normal: n,
            v_rel,
            spring,
            force: zero,
            tangential: zero,
        };
        a.model.force_lanes(&mut c, a.dt);
        // Torque r (n × F_t) (nalgebra's cross, term for term).
        let [tx, ty, tz] = c.tangential;
        let twist = [
            (n[1] * tz - n[2] * ty) * r,
            (n[2] * tx - n[0] * tz) * r,
            (n[0] * ty - n[1] * tx) * r,
        ];
        let at = |x: &[Lanes; 3], l: usize| {
            Vector3::new(x[0].as_array()[l], x[1].as_array()[l], x[2].as_array()[l])
        };
        for l in 0..valid {
            springs[o[l]][w[l]] = at(&c.spring, l);
            wall_force[o[l]] += at(&c.force, l);
            torque[o[l]] += at(&twist, l);
        }
        if violation.is_none()
            && let Some((l, ratio)) = too_deep(c.overlap, r, valid)
        {
            violation = Some(((r0 + o[l]) as u32, WALL, ratio));
        }
        g += LANES;
    }
    violation
}

/// The walls of a `width × height × depth` box: left, right, bottom, then back
/// and front (slab only), then the lid (closed boxes only).
pub fn box_walls(width: f64, height: f64, depth: f64, slab: bool, lid: bool) -> Vec<Wall> {
    let mut walls = vec![
        Wall {
            axis: 0,
            offset: 0.0,
            sign: 1.0,
        },
        Wall {
            axis: 0,
            offset: width,
            sign: -1.0,
        },
        Wall {
            axis: 1,
            offset: 0.0,
            sign: 1.0,
        },
    ];
    if slab {
        walls.push(Wall {
            axis: 2,
            offset: 0.0,
            sign: 1.0,
        });
        walls.push(Wall {
            axis: 2,
            offset: depth,
            sign: -1.0,
        });
    }
    if lid {
        walls.push(Wall {
            axis: 1,
            offset: height,
            sign: -1.0,
        });
    }
    debug_assert!(walls.len() <= WALLS);
    walls
}

/// The wall contacts that can occur before the next rebuild of the
/// neighbour list, per block of [`ROW_BLOCK`] rows: the (particle, wall)
/// pairs, as `row in the block × WALLS + wall`, whose centre was nearer the
/// wall than its radius plus the skin at the last build. A particle moves
/// at most half a skin between builds, so no other pair can touch, and the
/// wall pass tests only these (most particles are near no wall).
/// Remade by [`assemble`] after each build; not stored in checkpoints.
#[derive(Debug, Clone, Default)]
pub struct NearWalls {
    /// `NeighbourList::builds` when these were made.
    pub(crate) built_for: Option<u64>,
    pub(crate) blocks: Vec<Vec<u16>>,
}

/// Fills `out` with the candidate wall contacts of one block of rows
/// ([`NearWalls`]) from the centres at the last build, and ends the
/// contacts with walls out of reach (their springs reset, as the wall pass
/// would on the step they open: by the skin they cannot touch now).
fn near_walls(
    walls: &[Wall],
    at_build: &[Vector3<f64>],
    body: &[ContactBody],
    skin: f64,
    touching: &mut [u8],
    springs: &mut [[Vector3<f64>; WALLS]],
    out: &mut Vec<u16>,
) {
    out.clear();
    let rows = at_build
        .iter()
        .zip(body)
        .zip(touching.iter_mut().zip(springs));
    for (o, ((x, b), (touching, springs))) in rows.enumerate() {
        let mut near = 0u8;
        for (w, wall) in walls.iter().enumerate() {
            if b.radius + skin > wall.distance(x) {
                near |= 1 << w;
                out.push((o * WALLS + w) as u16);
            }
        }
        let gone = *touching & !near;
        for (w, s) in springs.iter_mut().enumerate() {
            if gone & (1 << w) != 0 {
                *s = Vector3::zeros();
            }
        }
        *touching &= near;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dem::contact::{KickWindowSpringDashpot, LinearSpringDashpot, PairParams};

    /// The two-pass wall contacts of a block give, bit for bit, what the
    /// scalar law gives wall by wall in wall order (the order the sums of a
    /// particle-by-particle loop take): particles in a corner (three walls),
    /// on an edge (two), on one wall, one whose contact has just opened
    /// (its spring is reset), one a gap within half a step's travel of a
    /// wall (w = ¼: a contact for the kick-window law, none for the
    /// default) and two touching nothing, one of them near a wall (a
    /// candidate of [`NearWalls`] that does not touch); two species with
    /// their own wall parameters; nine or ten contacts, so the last group
    /// of four lanes is padded; one overlap beyond the limit, reported.
    #[test]
    fn wall_pass_matches_the_scalar_law_wall_by_wall() {
        wall_pass_matches(LinearSpringDashpot {}, 9);
        wall_pass_matches(KickWindowSpringDashpot {}, 10);
    }

    /// [`wall_pass_matches_the_scalar_law_wall_by_wall`] for `model`, which
    /// finds `contacts` wall contacts.
    fn wall_pass_matches<M: ContactModel>(model: M, contacts: u32) {
        let (width, height, depth) = (0.05, 0.1, 0.01);
        let walls = box_walls(width, height, depth, true, false);
        let params = [
            PairParams::new(1000.0, 2.0 / 7.0, 0.9, 0.3, 1e-5),
            PairParams::new(1000.0, 2.0 / 7.0, 0.5, 0.2, 3e-5),
        ];
        let table = ContactTable {
            species: 2,
            pairs: vec![params[0]; 4],
            walls: params.to_vec(),
        };
        let a = Assembly {
            model: &model,
            table: &table,
            walls: &walls,
            gravity: Vector3::zeros(),
            dt: 1e-5,
            damping: 0.0,
            external: false,
        };
        let r = 1e-3;
        // Walls: 0 left, 1 right, 2 bottom, 3 back, 4 front.
        let centres = [
            [0.9 * r, 0.85 * r, 0.95 * r],     // left, bottom, back
            [0.02, 0.05, depth - 0.9 * r],     // front
            [0.02, 0.05, 0.005],               // none (touched the back wall)
            [width - 0.97 * r, 0.03, 0.005],   // right
            [0.03, 0.9 * r, depth - 0.99 * r], // bottom, front
            [0.01, 0.02, r + 5e-8],            // back: a gap within the look-ahead
            [0.035, 0.02, 1.17 * r],           // none (near the back wall)
            [0.04, 0.05, 0.7 * r],             // back, overlap 0.3 r: too deep
            [0.03, 0.06, 0.95 * r],            // back
        ];
        let n = centres.len();
        let species: Vec<u8> = (0..n).map(|i| (i % 2) as u8).collect();
        let body: Vec<ContactBody> = (0..n)
            .map(|i| {
                let t = i as f64;
                ContactBody::new(
                    Vector3::from(centres[i]),
                    r,
                    Vector3::new(0.01 * t, -0.02, 0.03 - 0.01 * t),
                    species[i],
                    Vector3::new(1.0, t - 2.0, 0.5),
                )
            })
            .collect();
        let mut springs: Vec<[Vector3<f64>; WALLS]> = (0..n)
            .map(|i| {
                std::array::from_fn(|w| Vector3::new(1e-6 * (i + w) as f64, -2e-6, 3e-7 * w as f64))
            })
            .collect();
        let mut touching: Vec<u8> = vec![
            0b00111, 0b10000, 0b01000, 0, 0b10100, 0b01000, 0, 0b01000, 0,
        ];
        let pair_torque: Vec<Vector3<f64>> = (0..n)
            .map(|i| Vector3::new(1e-7, 2e-7 * i as f64, -3e-7))
            .collect();

        // Reference: particle by particle, wall by wall, the scalar law.
        let mut ref_springs = springs.clone();
        let mut ref_touching = touching.clone();
        let mut ref_force = vec![Vector3::zeros(); n];
        let mut ref_torque = pair_torque.clone();
        for i in 0..n {
            let b = &body[i];
            for (w, wall) in walls.iter().enumerate() {
                let h = (b.position[wall.axis] - wall.offset) * wall.sign;
                let bit = 1u8 << w;
                // The look-ahead: half a step's travel at the body's speed.
                if r + b.speed * (M::LOOK_AHEAD * 0.5 * a.dt) > h {
                    let mut normal = Vector3::zeros();
                    normal[wall.axis] = -wall.sign;
                    let v_rel = b.velocity + (b.angular_velocity * r).cross(&normal);
                    let c = model.force(
                        &params[species[i] as usize],
                        r - h,
                        &normal,
                        &v_rel,
                        &mut ref_springs[i][w],
                        a.dt,
                    );
                    ref_force[i] += c.force;
                    ref_torque[i] += normal.cross(&c.tangential) * r;
                    ref_touching[i] |= bit;
                } else {
                    if ref_touching[i] & bit != 0 {
                        ref_springs[i][w] = Vector3::zeros();
                    }
                    ref_touching[i] &= !bit;
                }
            }
        }

        let mut torque = pair_torque.clone();
        let mut force = vec![Vector3::repeat(9.0); n];
        let mut candidates = Vec::new();
        let at_build: Vec<Vector3<f64>> = centres.iter().map(|&c| Vector3::from(c)).collect();
        near_walls(
            &walls,
            &at_build,
            &body,
            0.2 * r,
            &mut touching,
            &mut springs,
            &mut candidates,
        );
        // Eleven candidates: the nine contacts, the particle 5e-8 m from the
        // back wall (within its half-step travel, 2.9e-7 m) and the one
        // 0.17 r from it (within r + skin, beyond the look-ahead); the one
        // that touched the back wall is now out of the skin, so its contact
        // ends here.
        assert_eq!(candidates.len(), 11);
        assert_eq!((touching[2], springs[2][3]), (0, Vector3::zeros()));
        let violation = super::walls(
            &a,
            0,
            WallRows {
                body: &body,
                species: &species,
                candidates: &candidates,
                torque: &mut torque,
                wall_force: &mut force,
                springs: &mut springs,
                touching: &mut touching,
            },
        );
        assert_eq!(touching, ref_touching);
        assert_eq!(
            touching.iter().map(|t| t.count_ones()).sum::<u32>(),
            contacts
        );
        assert_eq!(
            springs[2][3],
            Vector3::zeros(),
            "the opened contact's spring"
        );
        // The gap closing at 0.02 m/s, a quarter of the kick window in
        // contact: for the kick-window law a dashpot push.
        if M::LOOKS_AHEAD {
            assert!(force[5].z > 0.0, "the gap's force {:?}", force[5]);
        } else {
            assert_eq!(force[5], Vector3::zeros());
        }
        let bits = |v: &[Vector3<f64>]| -> Vec<[u64; 3]> {
            v.iter()
                .map(|x| [x.x, x.y, x.z].map(f64::to_bits))
                .collect()
        };
        assert_eq!(bits(&force), bits(&ref_force));
        assert_eq!(bits(&torque), bits(&ref_torque));
        let flat = |s: &[[Vector3<f64>; WALLS]]| -> Vec<Vector3<f64>> {
            s.iter().flatten().copied().collect()
        };
        assert_eq!(bits(&flat(&springs)), bits(&flat(&ref_springs)));
        let (slot, other, ratio) = violation.expect("the 0.3 r overlap is reported");
        assert_eq!((slot, other), (7, WALL));
        assert!((ratio - 0.15).abs() < 1e-9, "ratio {ratio}");
    }

    /// A pair contact that opens forgets its tangential spring, and only it:
    /// 24 touching pairs in a row along x (each well apart from the next),
    /// sliding, so every spring is loaded in the first step; then four pairs
    /// are pulled apart within the skin (still listed) — one inside the first
    /// run of eight touching entries, two next to each other, and the last —
    /// and the second step must zero exactly their springs.
    #[test]
    fn an_opened_pair_contact_forgets_its_spring() {
        let r = 1e-3;
        let mut p = Particles::default();
        for k in 0..24 {
            let x0 = 0.01 + k as f64 * 5.0 * r;
            p.push(0, r, 1e-5, 4e-12, Vector3::new(x0, 0.01, 0.005));
            p.push(0, r, 1e-5, 4e-12, Vector3::new(x0 + 1.99 * r, 0.01, 0.005));
            p.velocity[2 * k + 1] = Vector3::new(0.0, 0.01, 0.0);
        }
        p.refresh_contact_view();
        let params = PairParams::new(1000.0, 2.0 / 7.0, 0.9, 0.3, 0.5e-5);
        let table = ContactTable {
            species: 1,
            pairs: vec![params],
            walls: vec![params],
        };
        let mut list = NeighbourList::new(0.5 * r);
        list.build(&mut p, [0.2, 0.02, 0.01], crate::case::Dimension::Slab);
        assert_eq!(list.pairs(), 24);
        let model = LinearSpringDashpot {};
        assert!(pair_forces(&model, &table, &mut p, &mut list, 1e-6).is_none());
        assert_eq!(list.contacts(), 24);
        assert!(list.spring.iter().all(|s| s.norm() > 0.0));

        // Pull the second member of pairs 3, 12, 13 and 23 (by x) 0.2 r away.
        let pulled = [3, 12, 13, 23];
        let first_x = |k: usize| 0.01 + k as f64 * 5.0 * r + 1.99 * r;
        for x in p.position.iter_mut() {
            if pulled.iter().any(|&k| (x.x - first_x(k)).abs() < 1e-9) {
                x.x += 0.2 * r;
            }
        }
        p.refresh_contact_view();
        assert!(pair_forces(&model, &table, &mut p, &mut list, 1e-6).is_none());
        assert_eq!(list.contacts(), 20);
        let mut opened = 0;
        for i in 0..p.len() {
            for k in list.start[i] as usize..list.start[i + 1] as usize {
                let j = list.neighbour[k] as usize;
                let apart = (p.position[j] - p.position[i]).norm() > 2.0 * r;
                assert_eq!(list.spring[k].norm() == 0.0, apart, "pair {i}–{j}");
                opened += apart as usize;
            }
        }
        assert_eq!(opened, 4);
    }
}
