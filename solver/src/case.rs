//! Case format v1: the JSON a user writes (SI units throughout).
//!
//! Parsing is strict (unknown fields, wrong types and missing required
//! fields are errors that name the field); [`Case::validate`] then checks the
//! physics and turns the case into a [`Scene`](crate::scene::Scene) with every
//! default resolved. The CLI and the server share this code.

use serde::{Deserialize, Serialize};

use crate::error::{CaseError, FieldError};

/// A simulation case, as submitted.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Case {
    /// Free-form label of the case (default `"case"`).
    #[serde(default = "default_name")]
    pub name: String,
    /// Bed geometry.
    pub bed: Bed,
    /// Particle species, 1 to 8.
    pub species: Vec<Species>,
    /// Initial arrangement of the species (default `"segregated"`).
    #[serde(default)]
    pub initial: InitialLayout,
    /// Gas properties and flow rate.
    #[serde(default)]
    pub gas: Gas,
    /// Contact-model parameters.
    #[serde(default)]
    pub contact: Contact,
    /// Which physics terms are on.
    #[serde(default)]
    pub physics: Physics,
    /// Numerical choices; `null` means "choose for me".
    #[serde(default)]
    pub numerics: Numerics,
    /// Run length, sampling and seed.
    pub run: Run,
    /// Mixing-index sampling grid.
    #[serde(default)]
    pub mixing: Mixing,
    /// Time-averaged fields from `start` to the end of the run, on a grid of
    /// `cells` over the bed (default `null`: none); see docs/averaging.md.
    #[serde(default)]
    pub averaging: Option<crate::averaging::AveragingSpec>,
}

fn default_name() -> String {
    "case".to_string()
}

/// Bed geometry: a box `width` (x) × `height` (y) × `depth` (z), gravity along −y.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Bed {
    /// Bed width along x, m.
    pub width: f64,
    /// Bed height along y (the top is open), m.
    pub height: f64,
    /// Slab depth along z between front and back walls, m (default 0.015).
    #[serde(default = "default_depth")]
    pub depth: f64,
    /// Gas inlet at the bottom (default: central jet 0.01 m wide).
    #[serde(default)]
    pub inlet: Inlet,
}

fn default_depth() -> f64 {
    0.015
}

/// Gas inlet at the bed bottom.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Inlet {
    /// `"jet"`: central orifice (spouted bed); `"uniform"`: whole bottom
    /// (fluidized bed). Default `"jet"`.
    #[serde(default)]
    pub kind: InletKind,
    /// Orifice width along x, m (jet only; default 0.01, filled in by
    /// validation).
    #[serde(default)]
    pub width: Option<f64>,
    /// Start-up ramp: the gas flow rises linearly from 0 to its value over
    /// this time after settling, s (default 0: full flow at once).
    #[serde(default)]
    pub ramp: f64,
}

impl Default for Inlet {
    fn default() -> Self {
        Inlet {
            kind: InletKind::Jet,
            width: Some(0.01),
            ramp: 0.0,
        }
    }
}

/// Kind of gas inlet.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum InletKind {
    /// Central orifice of `inlet.width`: a spouted bed.
    #[default]
    Jet,
    /// Gas over the whole bottom: a conventional fluidized bed.
    Uniform,
}

/// One particle species.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Species {
    /// Name used in results (e.g. `"flotsam"`, `"jetsam"`).
    pub name: String,
    /// Particle diameter, m.
    pub diameter: f64,
    /// Particle density, kg/m³.
    pub density: f64,
    /// Number of particles.
    pub count: usize,
}

/// Initial arrangement of the species.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum InitialLayout {
    /// Layered by particle mass, heaviest species (the jetsam) at the bottom.
    #[default]
    Segregated,
    /// Species drawn at random for every site.
    Mixed,
}

/// Gas properties. Give at most one of `superficial_velocity`, `u_over_umf`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Gas {
    /// Gas density, kg/m³ (default 1.205, air at 20 °C).
    #[serde(default = "default_gas_density")]
    pub density: f64,
    /// Dynamic viscosity, Pa·s (default 1.8e-5, air at 20 °C).
    #[serde(default = "default_gas_viscosity")]
    pub viscosity: f64,
    /// Volumetric gas flow / (width·depth), m/s.
    #[serde(default)]
    pub superficial_velocity: Option<f64>,
    /// Superficial velocity as a multiple of the mixture's minimum fluidization velocity, −.
    #[serde(default)]
    pub u_over_umf: Option<f64>,
}

fn default_gas_density() -> f64 {
    1.205
}
fn default_gas_viscosity() -> f64 {
    1.8e-5
}

impl Default for Gas {
    fn default() -> Self {
        Gas {
            density: default_gas_density(),
            viscosity: default_gas_viscosity(),
            superficial_velocity: None,
            u_over_umf: None,
        }
    }
}

/// Contact parameters of the linear spring–dashpot model.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Contact {
    /// Normal spring stiffness k_n, N/m (default 1000).
    #[serde(default = "default_stiffness")]
    pub stiffness: f64,
    /// Particle–particle coefficient of restitution, − (default 0.9).
    #[serde(default = "default_restitution")]
    pub restitution: f64,
    /// Particle–particle Coulomb friction coefficient, − (default 0.3).
    #[serde(default = "default_friction")]
    pub friction: f64,
    /// Particle–wall coefficient of restitution, − (default 0.9).
    #[serde(default = "default_restitution")]
    pub wall_restitution: f64,
    /// Particle–wall Coulomb friction coefficient, − (default 0.3).
    #[serde(default = "default_friction")]
    pub wall_friction: f64,
    /// Tangential stiffness as a fraction of the normal stiffness, − (default 2/7,
    /// which gives equal normal and tangential oscillation periods for spheres).
    #[serde(default = "default_tangential_ratio")]
    pub tangential_stiffness_ratio: f64,
    /// The contact law (default `kick_window_spring_dashpot` since
    /// 2026-12-24, `linear_spring_dashpot` before; docs/dem.md). Always
    /// written, so that a checkpoint's copy of the case says which law it
    /// ran with (a checkpoint of an older format, written when the default
    /// was the linear law and left out, is read as the linear law:
    /// [`crate::checkpoint`]).
    #[serde(default)]
    pub law: ContactLaw,
}

/// Contact law of [`Contact`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub enum ContactLaw {
    /// Linear spring–dashpot with a Coulomb-capped tangential spring
    /// ([`crate::dem::contact::LinearSpringDashpot`]; the default before
    /// 2026-12-24, with t_c/20 as the default step).
    #[serde(rename = "linear_spring_dashpot")]
    LinearSpringDashpot,
    /// The same with the dashpot and the tangential slip weighted by the
    /// share of each step's kick window in contact
    /// ([`crate::dem::contact::KickWindowSpringDashpot`]): a collision's
    /// restitution within 0.93% at t_c/20 and 1.66% at t_c/15 (tested at
    /// e = 0.5 and 0.9), for about 8% more DEM time per step in a spouted
    /// bed (docs/dem.md). The default, with t_c/15 as the default step.
    #[default]
    #[serde(rename = "kick_window_spring_dashpot")]
    KickWindowSpringDashpot,
}

fn default_stiffness() -> f64 {
    1000.0
}
fn default_restitution() -> f64 {
    0.9
}
fn default_friction() -> f64 {
    0.3
}
fn default_tangential_ratio() -> f64 {
    2.0 / 7.0
}

impl Default for Contact {
    fn default() -> Self {
        Contact {
            stiffness: default_stiffness(),
            restitution: default_restitution(),
            friction: default_friction(),
            wall_restitution: default_restitution(),
            wall_friction: default_friction(),
            tangential_stiffness_ratio: default_tangential_ratio(),
            law: ContactLaw::default(),
        }
    }
}

/// Switches for the physics terms.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Physics {
    /// `"slab"`: spheres between front and back walls; `"disk"`: one layer of disks.
    #[serde(default)]
    pub dimension: Dimension,
    /// Solve the gas phase and couple it to the particles (default `false`:
    /// a DEM-only run; `true` needs `gas.superficial_velocity` or
    /// `gas.u_over_umf`).
    #[serde(default)]
    pub gas: bool,
    /// Gas–particle drag law (default `"gidaspow"`; see
    /// [`crate::coupling::drag::NAMES`]).
    #[serde(default = "default_drag")]
    pub drag: String,
    /// Two-way coupling: the gas feels the particles' reaction (default
    /// `true`); `false` is one-way (the gas ignores the particles' drag).
    #[serde(default = "yes")]
    pub two_way_coupling: bool,
    /// Gas turbulence model (default `"k-epsilon"`).
    #[serde(default)]
    pub turbulence: Turbulence,
    /// Saffman lift with Mei's correction (default on).
    #[serde(default = "yes")]
    pub saffman: bool,
    /// Magnus lift (default on), by the law of `magnus_law`.
    #[serde(default = "yes")]
    pub magnus: bool,
    /// Magnus lift law (default `"oesterle_bui_dinh"`; `"loth"` is the
    /// wide-range fit; see [`crate::coupling::lift::MAGNUS_NAMES`]).
    #[serde(default = "default_magnus_law")]
    pub magnus_law: String,
    /// Settle the bed, then hold every particle fixed (a fixed bed).
    #[serde(default)]
    pub frozen_particles: bool,
}

fn yes() -> bool {
    true
}

fn default_magnus_law() -> String {
    "oesterle_bui_dinh".to_string()
}

fn default_drag() -> String {
    "gidaspow".to_string()
}

impl Default for Physics {
    fn default() -> Self {
        Physics {
            dimension: Dimension::Slab,
            gas: false,
            drag: default_drag(),
            two_way_coupling: true,
            turbulence: Turbulence::KEpsilon,
            saffman: true,
            magnus: true,
            magnus_law: default_magnus_law(),
            frozen_particles: false,
        }
    }
}

/// Geometric model of the particles.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Dimension {
    /// 3D spheres between front and back walls `depth` apart (pseudo-2D bed).
    #[default]
    Slab,
    /// 2D disks in the x–y plane, one layer (cheap screening model).
    Disk,
}

/// Gas turbulence model.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub enum Turbulence {
    /// Standard k–ε with wall functions.
    #[default]
    #[serde(rename = "k-epsilon")]
    KEpsilon,
    /// No turbulence model.
    #[serde(rename = "laminar")]
    Laminar,
}

/// Numerical choices; `None` (JSON `null`) means "choose for me".
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Numerics {
    /// DEM time step, s. Default: t_c/15 of the stiffest contact
    /// ([`crate::scene::DEFAULT_DT_FRACTION`]).
    #[serde(default)]
    pub dt_dem: Option<f64>,
    /// Gas time step (the coupling interval), s; rounded to a whole number
    /// of DEM steps. Default: the largest multiple of `dt_dem` not above
    /// 5e-4 s nor above the step at which the inlet gas crosses 0.6 cells
    /// ([`crate::scene::DEFAULT_DT_GAS`], [`crate::scene::DEFAULT_GAS_COURANT`]).
    #[serde(default)]
    pub dt_gas: Option<f64>,
    /// Gas grid cells [nx, ny]. Default ([`crate::scene::default_cells`]):
    /// a uniform inlet gets cells of at least 3 of the largest particle
    /// diameters; a jet gets the fewest cells across (of 3 down to 1.5
    /// diameters) that put the jet on at least 2 bottom faces spread over
    /// at most 1.25 jet widths, and near-square cells. Cells under 1.5
    /// diameters are refused.
    #[serde(default)]
    pub cells: Option<[usize; 2]>,
    /// Smoothing length σ of the solids fraction, m: before the gas and the
    /// drag see it, the cell solids fraction is convolved with a Gaussian
    /// of standard deviation σ, mirrored at the box's faces so no solid
    /// volume is lost ([`crate::coupling::porosity::Smoothing`]). Default 0:
    /// off, the divided-volume field as deposited (and no cost).
    #[serde(default)]
    pub porosity_smoothing: f64,
}

/// Run length, sampling and seed.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Run {
    /// Simulated time after settling, s.
    pub duration: f64,
    /// Interval between samples delivered to the observer, s (default 0.01).
    #[serde(default = "default_sample_interval")]
    pub sample_interval: f64,
    /// Seed of the random placement (default 1).
    #[serde(default = "default_seed")]
    pub seed: u64,
    /// End the run once the mixing index has reached its equilibrium (see
    /// [`crate::mixing::equilibrium_reached`]; default `false`).
    #[serde(default)]
    pub stop_at_equilibrium: bool,
}

fn default_sample_interval() -> f64 {
    0.01
}
fn default_seed() -> u64 {
    1
}

/// Lacey mixing-index sampling (see [`crate::mixing::lacey_index`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Mixing {
    /// Sampling cells [nx, ny] over the region the particles occupy (default [6, 10]).
    #[serde(default = "default_mixing_cells")]
    pub cells: [usize; 2],
    /// Cells holding fewer particles are not counted (default 10).
    #[serde(default = "default_min_particles")]
    pub min_particles: usize,
    /// Jetsam fraction of a cell by `"number"` (default) or `"volume"`.
    #[serde(default)]
    pub fraction: MixingFraction,
}

/// How a cell's jetsam fraction is measured.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum MixingFraction {
    /// Share of the cell's particles (the default: Lacey's σr² = p(1 − p)/n̄
    /// is exact for a random mixture counted by number).
    #[default]
    Number,
    /// Share of the cell's particle volume (as a sample thief measures by
    /// mass at equal densities; σr² is then approximate when d* ≠ 1).
    Volume,
}

fn default_mixing_cells() -> [usize; 2] {
    [6, 10]
}
fn default_min_particles() -> usize {
    10
}

impl Default for Mixing {
    fn default() -> Self {
        Mixing {
            cells: default_mixing_cells(),
            min_particles: default_min_particles(),
            fraction: MixingFraction::Number,
        }
    }
}

impl Case {
    /// Parses a case from JSON text. Syntax errors are [`CaseError::Syntax`];
    /// wrong types, missing or unknown fields are [`CaseError::Schema`] naming
    /// the field path (e.g. `species[1].density`).
    pub fn from_json(text: &str) -> Result<Case, CaseError> {
        let de = &mut serde_json::Deserializer::from_str(text);
        match serde_path_to_error::deserialize::<_, Case>(de) {
            Ok(case) => Ok(case),
            Err(err) => {
                let path = err.path().to_string();
                let inner = err.into_inner();
                if inner.is_syntax() || inner.is_eof() || inner.is_io() {
                    Err(CaseError::Syntax {
                        message: inner.to_string(),
                    })
                } else {
                    // serde reports a missing field at the path of its parent.
                    let field = match missing_field_name(&inner.to_string()) {
                        Some(name) if path == "." => name,
                        Some(name) => format!("{path}.{name}"),
                        None => path,
                    };
                    Err(CaseError::Schema {
                        field,
                        message: inner.to_string(),
                    })
                }
            }
        }
    }

    /// Parses a case from a JSON value (the server's path).
    pub fn from_value(value: serde_json::Value) -> Result<Case, CaseError> {
        Case::from_json(&value.to_string())
    }

    /// Number of particles over every species, saturating at `usize::MAX`
    /// (a case not yet validated may name counts whose sum overflows).
    pub fn particle_count(&self) -> usize {
        self.species
            .iter()
            .fold(0usize, |n, s| n.saturating_add(s.count))
    }

    /// Checks the physics and resolves every default into a [`Scene`](crate::scene::Scene).
    /// Collects every violation, each naming its field, value and limit.
    pub fn validate(&self) -> Result<crate::scene::Scene, CaseError> {
        crate::scene::Scene::from_case(self)
    }
}

/// serde reports a missing top-level field as "missing field `x`" at path ".".
fn missing_field_name(message: &str) -> Option<String> {
    let start = message.find("missing field `")? + "missing field `".len();
    let rest = &message[start..];
    let end = rest.find('`')?;
    Some(rest[..end].to_string())
}

/// Collects field errors during validation.
#[derive(Debug, Default)]
pub(crate) struct Checks {
    pub errors: Vec<FieldError>,
}

impl Checks {
    /// Requires `value > 0` and finite.
    pub fn positive(&mut self, field: &str, value: f64) {
        if !(value.is_finite() && value > 0.0) {
            self.errors.push(FieldError::new(
                field,
                format!("must be a positive finite number, got {value}"),
                value.to_string(),
                "> 0",
            ));
        }
    }

    /// Requires `lo <= value <= hi`.
    pub fn within(&mut self, field: &str, value: f64, lo: f64, hi: f64) {
        if !(value.is_finite() && value >= lo && value <= hi) {
            self.errors.push(FieldError::new(
                field,
                format!("must lie in [{lo}, {hi}], got {value}"),
                value.to_string(),
                format!("[{lo}, {hi}]"),
            ));
        }
    }

    /// Requires `value` to be one of `names` (`what` names the kind of
    /// thing in the message, e.g. "drag law").
    pub fn one_of(&mut self, field: &str, what: &str, value: &str, names: &[&str]) {
        if !names.contains(&value) {
            self.errors.push(FieldError::new(
                field,
                format!("unknown {what} {value:?}; choose one of {names:?}"),
                value.to_string(),
                format!("{names:?}"),
            ));
        }
    }

    pub fn push(
        &mut self,
        field: &str,
        message: String,
        value: impl ToString,
        limit: impl ToString,
    ) {
        self.errors
            .push(FieldError::new(field, message, value.to_string(), limit));
    }

    pub fn finish(self) -> Result<(), CaseError> {
        if self.errors.is_empty() {
            Ok(())
        } else {
            Err(CaseError::Invalid(self.errors))
        }
    }
}
