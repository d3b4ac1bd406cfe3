//! Time integration: velocity Verlet (kick–drift–kick), second order.
//!
//! v(t+½dt) = v(t) + F(t)/m · dt/2;  x(t+dt) = x(t) + v(t+½dt) dt;
//! F(t+dt) from x(t+dt) and, for the velocity-dependent (dashpot, slip) terms,
//! the explicit prediction ṽ = v(t+½dt) + F(t)/m · dt/2 of v(t+dt) (using
//! v(t+½dt) itself, as LAMMPS does, lags the dashpot by dt/2 and shifts the
//! restitution by ~1% at t_c/50; the prediction makes that error O(dt²));
//! v(t+dt) = v(t+½dt) + F(t+dt)/m · dt/2 (this second half kick runs inside
//! the force-assembly sweep, [`crate::dem::forces::assemble`]).
//! Angular velocity follows the same scheme with T/I. It is symplectic and
//! second order for the conservative (spring) forces (Verlet 1967; Swope et al. 1982).

use nalgebra::Vector3;
use rayon::prelude::*;

use crate::dem::particles::{ContactBody, Particles};

/// A particle the drift found in a bad state: (slot, kind).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum BadState {
    NonFinite(u32, &'static str),
    Outside(u32),
    EscapedTop(u32),
}

impl BadState {
    fn slot(&self) -> u32 {
        match *self {
            BadState::NonFinite(s, _) | BadState::Outside(s) | BadState::EscapedTop(s) => s,
        }
    }
}

pub(crate) fn first(a: Option<BadState>, b: Option<BadState>) -> Option<BadState> {
    match (a, b) {
        (Some(x), Some(y)) => Some(if y.slot() < x.slot() { y } else { x }),
        (x, None) => x,
        (None, y) => y,
    }
}

/// Domain the centres must stay in, m.
#[derive(Debug, Clone, Copy)]
pub struct Domain {
    pub width: f64,
    pub height: f64,
    pub depth: f64,
    /// Check z against [0, depth] (slab mode).
    pub slab: bool,
    /// The top is closed: leaving through it is "outside", not "escaped".
    pub closed_top: bool,
}

/// The guards on one particle's new state: non-finite values, outside the
/// domain, escaped through the open top.
#[inline(always)]
fn check(
    i: usize,
    x: &Vector3<f64>,
    v: &Vector3<f64>,
    w: &Vector3<f64>,
    f: &Vector3<f64>,
    domain: &Domain,
) -> Option<BadState> {
    // One sum per particle: NaN or ±inf anywhere makes it non-finite.
    let probe = x.sum() + v.sum() + w.sum();
    if !probe.is_finite() {
        let what = if !f.iter().all(|c| c.is_finite()) {
            "force"
        } else if !v.iter().all(|c| c.is_finite()) {
            "velocity"
        } else if !w.iter().all(|c| c.is_finite()) {
            "angular velocity"
        } else {
            "position"
        };
        Some(BadState::NonFinite(i as u32, what))
    } else if x.x < 0.0
        || x.x > domain.width
        || x.y < 0.0
        || (domain.slab && (x.z < 0.0 || x.z > domain.depth))
        || (domain.closed_top && x.y > domain.height)
    {
        Some(BadState::Outside(i as u32))
    } else if x.y > domain.height {
        Some(BadState::EscapedTop(i as u32))
    } else {
        None
    }
}

/// Half kick with the current forces, then drift. Returns the largest
/// displacement since `position_at_build` (m) and the first bad particle.
/// `write_speed`: also write each contact record's speed (read only by a
/// contact law that looks ahead, [`crate::dem::contact::ContactModel::LOOK_AHEAD`]).
pub fn kick_drift(
    particles: &mut Particles,
    position_at_build: &[Vector3<f64>],
    domain: &Domain,
    dt: f64,
    write_speed: bool,
) -> (f64, Option<BadState>) {
    let Particles {
        inv_mass,
        inv_inertia,
        position,
        velocity,
        angular_velocity,
        contact_view,
        force,
        torque,
        ..
    } = particles;
    // Chunks of a fixed size (the result does not depend on the thread
    // count) zipped with every array the drift reads, so the loop body
    // indexes nothing.
    const CHUNK: usize = 1024;
    let (max2, bad) = (
        position.par_chunks_mut(CHUNK),
        velocity.par_chunks_mut(CHUNK),
        angular_velocity.par_chunks_mut(CHUNK),
        contact_view.par_chunks_mut(CHUNK),
        (
            force.par_chunks(CHUNK),
            torque.par_chunks(CHUNK),
            inv_mass.par_chunks(CHUNK),
            inv_inertia.par_chunks(CHUNK),
            position_at_build.par_chunks(CHUNK),
        ),
    )
        .into_par_iter()
        .enumerate()
        .map(|(c, (x, v, w, body, (f, t, im, ii, x0)))| {
            drift_rows(
                c * CHUNK,
                DriftRows {
                    position: x,
                    velocity: v,
                    angular_velocity: w,
                    contact_view: body,
                    force: f,
                    torque: t,
                    inv_mass: im,
                    inv_inertia: ii,
                    write_speed,
                    extras: DriftExtras::Measure(x0),
                },
                domain,
                dt,
            )
        })
        .reduce(|| (0.0, None), |a, b| (a.0.max(b.0), first(a.1, b.1)));
    (max2.sqrt(), bad)
}

/// A run of consecutive particles' rows as the drift reads and writes them.
pub(crate) struct DriftRows<'a> {
    pub position: &'a mut [Vector3<f64>],
    pub velocity: &'a mut [Vector3<f64>],
    pub angular_velocity: &'a mut [Vector3<f64>],
    pub contact_view: &'a mut [ContactBody],
    pub force: &'a [Vector3<f64>],
    pub torque: &'a [Vector3<f64>],
    pub inv_mass: &'a [f64],
    pub inv_inertia: &'a [f64],
    /// Also write each record's speed, |v| (m/s), for a contact law that
    /// looks ahead; otherwise it is left as it was (no square root).
    pub write_speed: bool,
    pub extras: DriftExtras<'a>,
}

/// What the drift does besides the kick, the drift, the records' moving
/// fields (position, trial velocities) and the guards.
pub(crate) enum DriftExtras<'a> {
    /// Measures the displacement from the centres at the last list build
    /// (the staged step).
    Measure(&'a [Vector3<f64>]),
    /// Nothing (a swept step: the caller has a bound on the displacement).
    Bounded,
    /// As `Bounded`, and writes the records' constant fields too (radius,
    /// species): the records go to a ring of the swept step's own
    /// ([`crate::dem::sweep`]), whose slots held other particles before.
    BoundedFreshRecords {
        radius: &'a [f64],
        species: &'a [u8],
    },
}

/// Half kick and drift of the rows starting at slot `first_slot` (see
/// [`kick_drift`]): the largest squared displacement since the list build
/// (m²; 0 unless [`DriftExtras::Measure`]) and the first bad particle.
#[inline(always)]
pub(crate) fn drift_rows(
    first_slot: usize,
    rows: DriftRows<'_>,
    domain: &Domain,
    dt: f64,
) -> (f64, Option<BadState>) {
    let half = 0.5 * dt;
    let DriftRows {
        position: x,
        velocity: v,
        angular_velocity: w,
        contact_view: body,
        force: f,
        torque: t,
        inv_mass: im,
        inv_inertia: ii,
        write_speed,
        extras,
    } = rows;
    let mut max2 = 0.0f64;
    let mut bad = None;
    let rows = x.iter_mut().zip(v).zip(w).zip(body);
    let inputs = f.iter().zip(t).zip(im).zip(ii);
    // The same row in each loop (one loop per kind of extra, so that
    // none reads what it does not need).
    macro_rules! row {
        ($o:expr, $x:expr, $v:expr, $w:expr, $body:expr, $f:expr, $t:expr, $im:expr, $ii:expr) => {{
            let (x, v, w, body, f) = ($x, $v, $w, $body, $f);
            let dv = f * ($im * half);
            let dw = $t * ($ii * half);
            *v += dv;
            *w += dw;
            *x += *v * dt;
            body.position = *x;
            body.velocity = *v + dv;
            if write_speed {
                body.speed = body.velocity.norm();
            }
            body.angular_velocity = *w + dw;
            if bad.is_none() {
                bad = check(first_slot + $o, x, v, w, f, domain);
            }
            (x, body)
        }};
    }
    match extras {
        DriftExtras::Measure(x0) => {
            for (o, ((((x, v), w), body), ((((f, t), im), ii), x0))) in
                rows.zip(inputs.zip(x0)).enumerate()
            {
                let (x, _) = row!(o, x, v, w, body, f, t, im, ii);
                max2 = max2.max((*x - x0).norm_squared());
            }
        }
        DriftExtras::Bounded => {
            for (o, ((((x, v), w), body), (((f, t), im), ii))) in rows.zip(inputs).enumerate() {
                row!(o, x, v, w, body, f, t, im, ii);
            }
        }
        DriftExtras::BoundedFreshRecords { radius, species } => {
            let constants = radius.iter().zip(species);
            for (o, ((((x, v), w), body), ((((f, t), im), ii), (&r, &s)))) in
                rows.zip(inputs.zip(constants)).enumerate()
            {
                let (_, body) = row!(o, x, v, w, body, f, t, im, ii);
                body.set_constants(r, s);
            }
        }
    }
    (max2, bad)
}
