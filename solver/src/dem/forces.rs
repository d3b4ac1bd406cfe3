//! Narrow phase and force assembly.
//!
//! 1. [`pair_forces`]: every listed pair once (parallel over rows); the row
//!    owner `i` sums its own share directly, the pair's force and `n × F_t`
//!    are stored for `j`.
//! 2. [`assemble`]: per particle (parallel), the stored shares of the pairs in
//!    which it is the second member (fixed order), wall contacts, gravity and
//!    the external (gas) force.
//!
//! Every sum runs in an order fixed by the list, never by the thread
//! schedule, so results are bit-identical for any thread count.

use nalgebra::Vector3;
use rayon::prelude::*;

use crate::dem::contact::ContactModel;
use crate::dem::neighbours::{NeighbourList, PairShare};
use crate::dem::particles::{ContactBody, Particles, WALLS};
use crate::scene::ContactTable;

/// Rows per parallel task in the pair loop.
const PAIR_GRAIN: usize = 1024;
/// Pairs per block of a row in the two-pass pair loop.
const ROW_BLOCK: usize = 32;
/// Largest overlap accepted, as a fraction of the smaller diameter.
pub const MAX_OVERLAP: f64 = 0.1;
/// Marks a wall as the "other body" of an overlap.
pub const WALL: u32 = u32::MAX;

/// The deepest overlap beyond [`MAX_OVERLAP`], if any: (slot, other slot or [`WALL`], ratio).
pub type OverlapViolation = Option<(u32, u32, f64)>;

fn worst(a: OverlapViolation, b: OverlapViolation) -> OverlapViolation {
    match (a, b) {
        (Some(x), Some(y)) => Some(if (y.0, y.1) < (x.0, x.1) { y } else { x }),
        (x, None) => x,
        (None, y) => y,
    }
}

/// Read-only particle state the pair loop needs.
struct PairInput<'a> {
    body: &'a [ContactBody],
    start: &'a [u32],
    neighbour: &'a [u32],
}

/// Mutable per-pair and per-row outputs of a range of rows.
struct PairOutput<'a> {
    spring: &'a mut [Vector3<f64>],
    share: &'a mut [PairShare],
    force: &'a mut [Vector3<f64>],
    torque: &'a mut [Vector3<f64>],
}

impl<'a> PairOutput<'a> {
    fn split(self, pairs: usize, rows: usize) -> (PairOutput<'a>, PairOutput<'a>) {
        let (s0, s1) = self.spring.split_at_mut(pairs);
        let (p0, p1) = self.share.split_at_mut(pairs);
        let (rf0, rf1) = self.force.split_at_mut(rows);
        let (rt0, rt1) = self.torque.split_at_mut(rows);
        (
            PairOutput {
                spring: s0,
                share: p0,
                force: rf0,
                torque: rt0,
            },
            PairOutput {
                spring: s1,
                share: p1,
                force: rf1,
                torque: rt1,
            },
        )
    }
}

/// Computes every listed pair's contact force; writes each row owner's share
/// into `particles.force` / `particles.torque` (overwriting them).
pub fn pair_forces<M: ContactModel>(
    model: &M,
    table: &ContactTable,
    particles: &mut Particles,
    list: &mut NeighbourList,
    dt: f64,
) -> OverlapViolation {
    let input = PairInput {
        body: &particles.contact_view,
        start: &list.start,
        neighbour: &list.neighbour,
    };
    let output = PairOutput {
        spring: &mut list.spring,
        share: &mut list.share,
        force: &mut particles.force,
        torque: &mut particles.torque,
    };
    let n = input.body.len();
    rows(model, table, &input, output, 0, n, dt)
}

fn rows<M: ContactModel>(
    model: &M,
    table: &ContactTable,
    input: &PairInput<'_>,
    output: PairOutput<'_>,
    r0: usize,
    r1: usize,
    dt: f64,
) -> OverlapViolation {
    if r1 - r0 > PAIR_GRAIN {
        let mid = r0 + (r1 - r0) / 2;
        let pairs = (input.start[mid] - input.start[r0]) as usize;
        let (a, b) = output.split(pairs, mid - r0);
        let (va, vb) = rayon::join(
            || rows(model, table, input, a, r0, mid, dt),
            || rows(model, table, input, b, mid, r1, dt),
        );
        return worst(va, vb);
    }
    let mut violation = None;
    let base = input.start[r0] as usize;
    for i in r0..r1 {
        let bi = &input.body[i];
        let (xi, vi, wi, ri) = (bi.position, bi.velocity, bi.angular_velocity, bi.radius);
        let si = bi.species as u8;
        let mut fi = Vector3::zeros();
        let mut ti = Vector3::zeros();
        let (k0, k1) = (input.start[i] as usize, input.start[i + 1] as usize);
        // About half the listed pairs touch, so "touching?" is a coin toss for
        // the branch predictor. Each block of a row is therefore done in two
        // passes: a branch-free distance test that clears the pairs apart and
        // compacts the touching ones, then the contact law on those only.
        let mut touching = [0u32; ROW_BLOCK];
        for b0 in (k0..k1).step_by(ROW_BLOCK) {
            let b1 = (b0 + ROW_BLOCK).min(k1);
            let (l0, l1) = (b0 - base, b1 - base);
            let mut count = 0;
            let block = input.neighbour[b0..b1]
                .iter()
                .zip(output.spring[l0..l1].iter_mut())
                .zip(output.share[l0..l1].iter_mut());
            for (m, ((&j, spring), share)) in block.enumerate() {
                let bj = &input.body[j as usize];
                let reach = ri + bj.radius;
                let apart = (bj.position - xi).norm_squared() >= reach * reach;
                // Apart: the spring is forgotten; touching: it is kept.
                *spring *= (!apart) as u8 as f64;
                *share = PairShare::ZERO;
                touching[count] = m as u32;
                count += (!apart) as usize;
            }
            for &m in &touching[..count] {
                let m = m as usize;
                let j = input.neighbour[b0 + m];
                let bj = &input.body[j as usize];
                let d = bj.position - xi;
                let rj = bj.radius;
                let dist = d.norm();
                let n = d * (1.0 / dist);
                let overlap = ri + rj - dist;
                if overlap > MAX_OVERLAP * 2.0 * ri.min(rj) && violation.is_none() {
                    violation = Some((i as u32, j, overlap / (2.0 * ri.min(rj))));
                }
                let v_rel = vi - bj.velocity + (wi * ri + bj.angular_velocity * rj).cross(&n);
                let p = table.pair(si, bj.species as u8);
                let c = model.force(p, overlap, &n, &v_rel, &mut output.spring[l0 + m], dt);
                let twist = n.cross(&c.tangential);
                output.share[l0 + m] = PairShare {
                    force: c.force,
                    twist,
                };
                fi += c.force;
                ti += twist * ri;
            }
        }
        output.force[i - r0] = fi;
        output.torque[i - r0] = ti;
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

/// Everything [`assemble`] needs besides the particles and the list.
pub struct Assembly<'a, M: ContactModel> {
    pub model: &'a M,
    pub table: &'a ContactTable,
    pub walls: &'a [Wall],
    pub gravity: Vector3<f64>,
    pub dt: f64,
    /// Background viscous damping rate 1/τ, 1/s: adds −m v/τ and −I ω/τ
    /// (settling only; zero during a run).
    pub damping: f64,
}

/// What [`assemble`] found: the deepest overlap beyond the limit and the
/// first particle whose velocity is no longer finite after the kick.
pub struct AssemblyReport {
    pub overlap: OverlapViolation,
    pub non_finite: Option<u32>,
}

/// Adds the reverse-row shares, wall contacts, gravity and external forces to
/// each particle's force and torque, then (if `kick`) applies the second half
/// kick of the integrator, v += F/m·dt/2, ω += T/I·dt/2, in the same pass
/// (one sweep over the particles instead of two).
pub fn assemble<M: ContactModel>(
    a: &Assembly<'_, M>,
    particles: &mut Particles,
    list: &NeighbourList,
    kick: bool,
) -> AssemblyReport {
    let Particles {
        species,
        radius,
        mass,
        inv_mass,
        inv_inertia,
        velocity: full_velocity,
        angular_velocity: full_angular_velocity,
        contact_view,
        force,
        torque,
        external_force,
        wall_force,
        wall_spring,
        wall_contacts,
        ..
    } = particles;
    let share = &list.share;
    let reverse_start = &list.reverse_start;
    let reverse_pair = &list.reverse_pair;
    let half = 0.5 * a.dt;
    let (overlap, non_finite) = (
        force.par_iter_mut(),
        torque.par_iter_mut(),
        wall_force.par_iter_mut(),
        wall_spring.par_iter_mut(),
        wall_contacts.par_iter_mut(),
        full_velocity.par_iter_mut(),
        full_angular_velocity.par_iter_mut(),
    )
        .into_par_iter()
        .with_min_len(512)
        .enumerate()
        .map(|(i, (f, t, wf, springs, touching, v, w))| {
            let ri = radius[i];
            let mut fi = *f;
            let mut ti = *t;
            for &k in &reverse_pair[reverse_start[i] as usize..reverse_start[i + 1] as usize] {
                let s = &share[k as usize];
                fi -= s.force;
                ti += s.twist * ri;
            }
            let mut violation = None;
            let mut fw = Vector3::zeros();
            let body = &contact_view[i];
            let xi = body.position;
            let p = &a.table.walls[species[i] as usize];
            // Walls in two passes, like the pairs: a branch-free overlap test
            // that compacts the touching walls, then the contact law on those.
            let mut hits = [0u8; WALLS];
            let mut count = 0;
            for (w, wall) in a.walls.iter().enumerate() {
                // Distance of the centre from the wall, along the inward normal.
                let h = (xi[wall.axis] - wall.offset) * wall.sign;
                let touch = ri > h;
                let bit = 1u8 << w;
                if !touch && *touching & bit != 0 {
                    // The contact just opened: forget its spring.
                    springs[w] = Vector3::zeros();
                }
                *touching = (*touching & !bit) | ((touch as u8) << w);
                hits[count] = w as u8;
                count += touch as usize;
            }
            for &w in &hits[..count] {
                let wall = &a.walls[w as usize];
                let overlap = ri - (xi[wall.axis] - wall.offset) * wall.sign;
                if overlap > MAX_OVERLAP * 2.0 * ri && violation.is_none() {
                    violation = Some((i as u32, WALL, overlap / (2.0 * ri)));
                }
                // Contact normal from the particle towards the wall.
                let mut n = Vector3::zeros();
                n[wall.axis] = -wall.sign;
                let v_rel = body.velocity + (body.angular_velocity * ri).cross(&n);
                let c = a
                    .model
                    .force(p, overlap, &n, &v_rel, &mut springs[w as usize], a.dt);
                fw += c.force;
                ti += n.cross(&c.tangential) * ri;
            }
            *wf = fw;
            *f = fi + fw + a.gravity * mass[i] + external_force[i];
            *t = ti;
            if a.damping > 0.0 {
                *f -= body.velocity * (mass[i] * a.damping);
                *t -= body.angular_velocity * (a.damping / inv_inertia[i]);
            }
            let mut bad = None;
            if kick {
                *v += *f * (inv_mass[i] * half);
                *w += *t * (inv_inertia[i] * half);
                if !(v.sum() + w.sum()).is_finite() {
                    bad = Some(i as u32);
                }
            }
            (violation, bad)
        })
        .reduce(
            || (None, None),
            |a, b| (worst(a.0, b.0), a.1.min(b.1).or(a.1).or(b.1)),
        );
    AssemblyReport {
        overlap,
        non_finite,
    }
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
