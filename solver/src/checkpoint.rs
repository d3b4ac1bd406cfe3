//! Checkpoints: a run's complete state as bytes, so that a long run can stop
//! (killed, interrupted, out of session) and continue later **bit for bit**
//! as if it had never stopped.
//!
//! [`Checkpoint`] holds the case (its JSON text, to check that a resume uses
//! the same case) and [`SimulationState`]: the particles (struct-of-arrays),
//! the neighbour list with every pair's tangential spring and the touching
//! lists, the gas fields (velocities, pressure, porosities, k–ε), the
//! coupling arrays and counters, the time-average accumulators, the
//! series (bed height, mixing index, pressure drop), the sample clock and
//! the step counter. The random generator only places the particles, so
//! there is no generator state to keep. The encoding is postcard (serde,
//! little-endian, floats as their exact bits) behind an 8-byte magic and a
//! format version. No I/O here: the caller writes the bytes (atomically:
//! temporary file + rename).
//!
//! Older formats are read by upgrading their bytes (postcard is positional:
//! a record is its fields one after the other, `None` is one 0 byte):
//! * format 4 lacks only the stage times, the last field of the last
//!   record ([`crate::simulation::RunProgress::stage_time`]): one 0 byte
//!   appended makes it format 5 (the resumed run counts its stage times,
//!   and reports its stage shares, from the resume on);
//! * format 3 also lacks the wall-layer averages, the field before
//!   ([`crate::simulation::RunProgress::wall_layer`]): a second 0 byte (the
//!   resumed run averages the wall layer from the resume on);
//! * format 2 also lacks `SimulationState::settle_check_speed`, right
//!   after `settling`: a 0 byte is spliced in there. (This is the format-2
//!   layout of every build that wrote format 2 except 2a80a1a–87b460e,
//!   which also stored the neighbour grid's stride: those are refused,
//!   because the body must end exactly where the state ends.)
//!
//! Format 6 has the layout of format 5; it marks the change of the default
//! contact law (`contact.law`, linear spring–dashpot before, kick-window
//! since 2026-12-24), which the builds writing formats 2–5 left out of a
//! case's JSON when it was their default. Reading one of those, a case text
//! that names no law is given the linear law it ran with
//! ([`with_the_old_default_law`]), so that a resume or a settled start
//! compares the law the checkpoint really ran with.

use serde::{Deserialize, Serialize};

use crate::case::Case;
use crate::scene::Scene;
use crate::simulation::{Simulation, SimulationState};

/// First bytes of every checkpoint.
pub const MAGIC: &[u8; 8] = b"SPOUTCKP";
/// Version of the layout; a checkpoint of another version is refused.
pub const FORMAT_VERSION: u32 = 6;
/// The oldest format that [`Checkpoint::from_bytes`] upgrades.
pub const OLDEST_READABLE: u32 = 2;

/// Why a checkpoint could not be made or read.
#[derive(Debug, thiserror::Error)]
pub enum CheckpointError {
    #[error("not a Spout checkpoint (bad magic bytes)")]
    Magic,
    #[error("checkpoint format {found}, this build reads {OLDEST_READABLE} to {expected}")]
    Version { found: u32, expected: u32 },
    #[error("checkpoint encoding: {0}")]
    Encoding(String),
    #[error("the case differs from the checkpoint's case: {0}")]
    CaseMismatch(String),
    #[error("not a settled bed: {0}")]
    NotSettled(String),
    #[error(transparent)]
    State(#[from] crate::SimError),
}

/// A run's complete state plus the case it belongs to.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Checkpoint {
    /// The case (defaults resolved) as JSON (`serde_json::to_string` of the
    /// scene's [`Case`]), for a person to read.
    pub case_json: String,
    /// The same with `run.duration` set to 0: what a resume compares, as
    /// text written from the in-memory values on both sides (parsing JSON
    /// back may move a float's last bit).
    pub comparable_json: String,
    /// Simulated time of the state, s.
    pub time: f64,
    /// The state.
    pub state: SimulationState,
}

/// The canonical text of a case for comparison, with `run.duration` left
/// out (a resumed run may be extended).
fn comparable(case: &Case) -> Result<String, CheckpointError> {
    let mut c = case.clone();
    c.run.duration = 0.0;
    serde_json::to_string(&c).map_err(|e| CheckpointError::Encoding(e.to_string()))
}

/// The contact law of the builds that wrote checkpoint formats 2–5 when a
/// case named none: their default, the linear spring–dashpot.
const OLD_DEFAULT_LAW: &str = r#""law":"linear_spring_dashpot""#;

/// `text`, a case as compact JSON written by `serde_json::to_string` (the
/// contact block holds numbers and, since the field exists, the law's
/// name, never a brace), with [`OLD_DEFAULT_LAW`] appended to its contact
/// block if that names no law: the text the current build writes for the
/// case the checkpoint ran. A text that names a law is returned as it is.
fn with_the_old_default_law(text: &str) -> Result<String, CheckpointError> {
    const OPEN: &str = r#""contact":{"#;
    let missing = || CheckpointError::Encoding("the case's JSON has no contact block".into());
    let start = text.find(OPEN).ok_or_else(missing)? + OPEN.len();
    let end = start + text[start..].find('}').ok_or_else(missing)?;
    let block = &text[start..end];
    if block.contains(r#""law":"#) {
        return Ok(text.to_string());
    }
    let comma = if block.is_empty() { "" } else { "," };
    Ok(format!(
        "{}{comma}{OLD_DEFAULT_LAW}{}",
        &text[..end],
        &text[end..]
    ))
}

/// What settling depends on, picked from a case's JSON text: the box
/// (width, height, depth), the species, the initial layout, the contact
/// law, the dimension, the DEM time step (`null` is a default that follows
/// from the species and the contact law) and the seed. Gas, drag, grid,
/// turbulence, lift, averaging and the run's length act only after
/// settling (the bed settles under gravity alone). Both sides are read
/// from text written by the same serializer, so equal values compare
/// equal whatever the float parser does with their last bit.
fn settling_inputs(case_json: &str) -> Result<serde_json::Value, CheckpointError> {
    let c: serde_json::Value = serde_json::from_str(case_json)
        .map_err(|e| CheckpointError::Encoding(format!("the case's JSON: {e}")))?;
    Ok(serde_json::json!({
        "box": [c["bed"]["width"], c["bed"]["height"], c["bed"]["depth"]],
        "species": c["species"],
        "initial": c["initial"],
        "contact": c["contact"],
        "dimension": c["physics"]["dimension"],
        "dt_dem": c["numerics"]["dt_dem"],
        "seed": c["run"]["seed"],
    }))
}

/// Whether two comparable case texts are the same case once both are read
/// back as a [`Case`], which fills in the default of every field the text
/// lacks: a checkpoint written before a case field existed (e.g.
/// `physics.magnus_law`, 2026-12-17) then matches a case that leaves the
/// field at its default, which is the behaviour that build had. Both sides
/// go through the same parser and serializer, so equal values compare
/// equal.
fn same_after_defaults(a: &str, b: &str) -> Result<bool, CheckpointError> {
    let read = |text: &str| -> Result<String, CheckpointError> {
        let case: Case = serde_json::from_str(text)
            .map_err(|e| CheckpointError::Encoding(format!("the case's JSON: {e}")))?;
        comparable(&case)
    };
    Ok(read(a)? == read(b)?)
}

impl Checkpoint {
    /// The checkpoint of `sim` now.
    pub fn of(sim: &Simulation) -> Result<Checkpoint, CheckpointError> {
        Ok(Checkpoint {
            case_json: serde_json::to_string(&sim.scene().case)
                .map_err(|e| CheckpointError::Encoding(e.to_string()))?,
            comparable_json: comparable(&sim.scene().case)?,
            time: sim.time(),
            state: sim.state(),
        })
    }

    /// The bytes: magic, version (u32 little-endian), postcard body.
    pub fn to_bytes(&self) -> Result<Vec<u8>, CheckpointError> {
        let mut out = Vec::with_capacity(64);
        out.extend_from_slice(MAGIC);
        out.extend_from_slice(&FORMAT_VERSION.to_le_bytes());
        let body =
            postcard::to_allocvec(self).map_err(|e| CheckpointError::Encoding(e.to_string()))?;
        out.extend_from_slice(&body);
        Ok(out)
    }

    /// Reads [`Checkpoint::to_bytes`] back.
    pub fn from_bytes(bytes: &[u8]) -> Result<Checkpoint, CheckpointError> {
        if bytes.len() < 12 || &bytes[..8] != MAGIC {
            return Err(CheckpointError::Magic);
        }
        let mut v = [0u8; 4];
        v.copy_from_slice(&bytes[8..12]);
        let found = u32::from_le_bytes(v);
        let body = &bytes[12..];
        let encoding = |e: postcard::Error| CheckpointError::Encoding(e.to_string());
        // The whole body must be one checkpoint: a layout read at the wrong
        // offsets (another build's bytes under the same version) rarely
        // ends exactly at the end.
        // `spliced_tail`: the 0 bytes appended for the missing last fields of
        // the run progress, left over when there is no run in progress.
        let whole = |bytes: &[u8], spliced_tail: usize| -> Result<Checkpoint, CheckpointError> {
            let (cp, rest) = postcard::take_from_bytes::<Checkpoint>(bytes).map_err(encoding)?;
            let left_over = if cp.state.progress.is_none() {
                spliced_tail
            } else {
                0
            };
            if rest.len() != left_over || rest.iter().any(|&b| b != 0) {
                return Err(CheckpointError::Encoding(format!(
                    "{} bytes left over after the state: not a format-{found} layout",
                    rest.len()
                )));
            }
            Ok(cp)
        };
        let mut cp = match found {
            FORMAT_VERSION => return whole(body, 0),
            5..FORMAT_VERSION => whole(body, 0)?,
            2..=4 => {
                let mut upgraded = Vec::with_capacity(body.len() + 2);
                if found == 2 {
                    // Everything up to and including `state.settling`.
                    type Head = (
                        String,
                        String,
                        f64,
                        crate::dem::particles::Particles,
                        crate::dem::neighbours::NeighbourList,
                        bool,
                        Option<crate::result::SettleReport>,
                    );
                    let (_, rest) = postcard::take_from_bytes::<Head>(body).map_err(encoding)?;
                    let head = body.len() - rest.len();
                    upgraded.extend_from_slice(&body[..head]);
                    upgraded.push(0); // settle_check_speed: None
                    upgraded.extend_from_slice(rest);
                } else {
                    upgraded.extend_from_slice(body);
                }
                // progress.stage_time: None, and before it (format ≤ 3)
                // progress.wall_layer: None.
                let missing = if found <= 3 { 2 } else { 1 };
                upgraded.resize(upgraded.len() + missing, 0);
                whole(&upgraded, missing)?
            }
            _ => {
                return Err(CheckpointError::Version {
                    found,
                    expected: FORMAT_VERSION,
                });
            }
        };
        cp.case_json = with_the_old_default_law(&cp.case_json)?;
        cp.comparable_json = with_the_old_default_law(&cp.comparable_json)?;
        Ok(cp)
    }

    /// Rebuilds the simulation: `scene` must come from the same case as the
    /// checkpoint (compared as JSON, `run.duration` excepted, so that a
    /// resumed run can be given a longer duration).
    pub fn resume(self, scene: Scene) -> Result<Simulation, CheckpointError> {
        let (a, b) = (self.comparable_json.as_str(), comparable(&scene.case)?);
        if a != b && !same_after_defaults(a, &b)? {
            let at = a
                .bytes()
                .zip(b.bytes())
                .position(|(x, y)| x != y)
                .unwrap_or(a.len().min(b.len()));
            let lo = at.saturating_sub(40);
            return Err(CheckpointError::CaseMismatch(format!(
                "checkpoint …{}… vs case …{}…",
                a.get(lo..(at + 40).min(a.len())).unwrap_or(a),
                b.get(lo..(at + 40).min(b.len())).unwrap_or(&b)
            )));
        }
        Ok(Simulation::from_state(scene, self.state)?)
    }

    /// Starts a run of `scene` from this checkpoint's settled bed: the
    /// particles, their wall and pair springs and the neighbour list, as
    /// they were when settling ended. For variants of a case that differ
    /// only in what acts after settling (gas, drag law, grid, turbulence,
    /// lift, averaging, run length): each starts from the very packing the
    /// others start from, and the run is bit for bit the one the variant
    /// would have run after settling itself (settling depends only on the
    /// box, the species, the initial layout, the contact law, the
    /// dimension, the DEM step and the seed, which are compared, and on the
    /// scene's settle speed, which the caller keeps). Refused with
    /// [`CheckpointError::NotSettled`] unless the checkpoint was written
    /// after settling and before the run began, and with
    /// [`CheckpointError::CaseMismatch`] unless both cases settle alike.
    pub fn start_from_settled(self, scene: Scene) -> Result<Simulation, CheckpointError> {
        let s = &self.state;
        if !s.settled {
            return Err(CheckpointError::NotSettled(format!(
                "the checkpoint at t = {} s was written while the bed was still settling",
                self.time
            )));
        }
        if s.progress.is_some() || s.coupling.is_some() {
            return Err(CheckpointError::NotSettled(format!(
                "the checkpoint at t = {} s was written during a run, not when settling ended",
                self.time
            )));
        }
        let ours = serde_json::to_string(&scene.case)
            .map_err(|e| CheckpointError::Encoding(e.to_string()))?;
        let (a, b) = (settling_inputs(&self.case_json)?, settling_inputs(&ours)?);
        if a != b {
            return Err(CheckpointError::CaseMismatch(format!(
                "the cases settle differently: checkpoint {a} vs case {b}"
            )));
        }
        Ok(Simulation::from_state(scene, self.state)?)
    }
}
