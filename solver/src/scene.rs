//! A validated case with every number resolved: what the solver runs.

use nalgebra::Vector3;

use crate::case::{Case, Checks, Dimension, InitialLayout, InletKind, Turbulence};
use crate::coupling::{CouplingSettings, drag, fluidization, lift};
use crate::dem::contact::PairParams;
use crate::dem::placement;
use crate::error::CaseError;
use crate::gas::{self, GasConfig};

/// Standard gravity, m/s².
pub const GRAVITY: f64 = 9.81;
/// Largest supported ratio of the largest to the smallest diameter, − (the
/// neighbour search is exact up to it).
pub const MAX_DIAMETER_RATIO: f64 = 4.0;
/// Default DEM step as a fraction of the shortest contact duration, −: t_c/15
/// since 2026-12-24 (t_c/20 before), with the kick-window contact law, the
/// default law since then. The fidelity study (docs/fidelity.md, "The
/// six-seed check") with six seeds of its reference (t_c/50), of the
/// defaults at t_c/20 and at t_c/15, all with that law, found t_c/15 at
/// Me −0.8%, λ −3.6%, Δp +0.5% of the reference, inside the seed bands
/// (4.1%, 7.4%, 0.82%), and t_c/20 at +3.5%, −5.8%, +1.2% (Δp outside);
/// six seeds of the paper-scale case (docs/fidelity.md, "The next check")
/// put t_c/15 with that law at Me +0.2%, λ +4.1%, Δp −0.3% of six t_c/20
/// seeds with the linear law, inside their bands (2.1%, 14.2%, 4.0%).
/// A single collision's restitution is within 1.66% of the set value at
/// t_c/15 with that law (worst of 64 contact phases;
/// `restitution_at_the_default_step` in solver/tests/dem_analytical.rs);
/// the linear law would be 6.0% off (docs/dem.md).
pub const DEFAULT_DT_FRACTION: f64 = 1.0 / 15.0;
/// Largest DEM step accepted, as a fraction of the shortest contact duration, −.
pub const MAX_DT_FRACTION: f64 = 1.0 / 5.0;
/// Relative slack on that limit: the refusal prints t_c/5 to 4 significant
/// figures (rounding up to 5e-4 relative), and a step computed as t_c/5
/// elsewhere may differ from `MAX_DT_FRACTION * t_c` in the last bit; both
/// are accepted. A step more than 0.05% above t_c/5 is refused.
const DT_LIMIT_SLACK: f64 = 5e-4;
/// Restitution used while the initial bed settles, − (extra damping so it
/// comes to rest quickly).
pub const SETTLE_RESTITUTION: f64 = 0.3;
/// Longest default coupling interval (gas step), s. The default step is the
/// largest multiple of the DEM step not above this nor above the step at
/// which the inlet gas crosses [`DEFAULT_GAS_COURANT`] cells. The fidelity
/// study (docs/fidelity.md, 10 s per run, at equilibrium) found no
/// measurable effect of the gas step from 2.5e-5 to 5e-4 s (Me, λ and Δp
/// inside the seed-noise bands at 5e-5, 1e-4, 2e-4 and 5e-4 s), the last at
/// an inlet Courant number of 0.70.
pub const DEFAULT_DT_GAS: f64 = 5e-4;
/// Inlet Courant number u_jet Δt_gas / min(Δx, Δy) the default gas step
/// keeps to, −: below the 0.70 of the study's longest step (above).
pub const DEFAULT_GAS_COURANT: f64 = 0.6;
/// Default gas cell size, in largest particle diameters (−; at least), when
/// nothing else decides it (a uniform inlet; see [`default_cells`]).
pub const DEFAULT_CELL_DIAMETERS: f64 = 3.0;
/// Largest spread of a jet over the bottom faces it touches (their total
/// width over the jet width, −) that [`default_cells`] accepts at once.
pub const MAX_JET_SPREAD: f64 = 1.25;

/// Number of bottom faces a central jet of `jet` (m, 0 < jet ≤ width)
/// touches on `nx` cells across `width` (m), and its spread: their total
/// width / `jet` (dimensionless, ≥ 1).
pub fn jet_cells(width: f64, jet: f64, nx: usize) -> (usize, f64) {
    let dx = width / nx as f64;
    let (a, b) = (0.5 * (width - jet), 0.5 * (width + jet));
    // A face edge within 1e-9 cells of a jet edge counts as aligned.
    let first = (a / dx + 1e-9).floor();
    let last = (b / dx - 1e-9).ceil();
    let n = (last - first).max(1.0);
    (n as usize, n * dx / jet)
}

/// The default gas grid [nx, ny] for a bed `width` × `height` (m) of
/// particles up to `d_max` (m), with a central jet of `jet` (m) or a
/// uniform inlet (`None`).
///
/// Uniform inlet: cells of at least [`DEFAULT_CELL_DIAMETERS`] d_max each way.
/// Jet: the fidelity study (docs/fidelity.md) found the 3 d rule alone
/// outside the seed-noise band (Me −27%, Δp +9.8% on its spouted bed)
/// because the inlet spreads the jet's flow over every face it touches
/// ([`crate::gas::boundary::inlet_velocities`]) and the jet became two
/// faces at 60% of its speed. So: the fewest cells across, from 3 d_max
/// down to [`MIN_CELL_DIAMETERS`] d_max, whose faces under the jet number
/// at least 2 with a spread of at most [`MAX_JET_SPREAD`]; if no cell size
/// in that range manages it, the one with the smallest spread. ny then
/// makes the cells as square as a whole number allows (dy ≥ dx). A default
/// grid above 4096 cells per axis is refused by validation, which then asks
/// for `numerics.cells`.
pub fn default_cells(width: f64, height: f64, d_max: f64, jet: Option<f64>) -> [usize; 2] {
    let cell = DEFAULT_CELL_DIAMETERS * d_max;
    let coarsest = ((width / cell).floor() as usize).max(2);
    let nx = match jet {
        Some(jet) if jet > 0.0 && jet < width => {
            let finest = ((width / (MIN_CELL_DIAMETERS * d_max)).floor() as usize).max(coarsest);
            let mut best: Option<(usize, f64)> = None;
            let mut chosen = None;
            for nx in coarsest..=finest {
                let (faces, spread) = jet_cells(width, jet, nx);
                if faces < 2 {
                    continue;
                }
                // 1e-9: a spread of exactly 1.25 in decimal stays accepted.
                if spread <= MAX_JET_SPREAD + 1e-9 {
                    chosen = Some(nx);
                    break;
                }
                if best.is_none_or(|(_, s)| spread < s - 1e-9) {
                    best = Some((nx, spread));
                }
            }
            chosen.or(best.map(|(nx, _)| nx)).unwrap_or(coarsest)
        }
        _ => return [coarsest, ((height / cell).floor() as usize).max(2)],
    };
    let dx = width / nx as f64;
    // 1e-9: a height that is a whole number of cells stays one.
    let ny = ((height / dx + 1e-9).floor() as usize).max(2);
    [nx, ny]
}
/// Most particles a run holds, −: about 7.7 GB at the 765 B per particle
/// the DEM benchmark measures (docs/performance/report.md); well inside the
/// particles' 32-bit slot indices.
pub const MAX_PARTICLES: usize = 10_000_000;
/// Most samples a run takes (duration / sample interval), −: each is a
/// row of every series of the result and a progress event of the service.
pub const MAX_SAMPLES: f64 = 1e6;
/// Largest bed width, height or depth in largest particle diameters, −
/// (0.28 m of 2.5-mm beads is 112; 1 m of 0.1-mm powder 10,000).
pub const MAX_EXTENT_DIAMETERS: f64 = 1e5;
/// Largest bed volume in cubes of the largest diameter (slab; the area in
/// squares in disk mode), −: the neighbour search's cell grid has at most
/// this many cells (2^26; its index, 4 B a cell, then takes 256 MiB).
pub const MAX_NEIGHBOUR_CELLS: f64 = 67_108_864.0;
/// Most sites a layer of the initial lattice may have, −: the placement
/// builds a layer at a time (16 B a site; 2^22 sites is 64 MiB).
pub const MAX_LAYER_SITES: f64 = 4_194_304.0;
/// Most gas cells (nx · ny), −: the gas solver, its coupling fields and the
/// pressure system's stencils hold roughly 100 numbers a cell (about 0.8 kB)
/// before the sparse factors, so 2^20 cells is about 1 GB; the finest grid
/// the project runs is 70 × 250 (docs/validation/yue2020-sensitivity).
pub const MAX_GAS_CELLS: usize = 1 << 20;
/// Longest settling before the run, s: the bed is settled until it is at
/// rest or this much time has passed (at the settling step, at least t_c/25).
pub const SETTLE_MAX_TIME: f64 = 5.0;
/// Most DEM steps of a run, settling and the run each, −.
pub const MAX_STEPS: f64 = 1e10;

/// Mass of a sphere of diameter `d` (m) and density `rho` (kg/m³), kg:
/// ρπd³/6 (a disk stands for the sphere of its diameter, docs/case-format.md).
fn sphere_mass(d: f64, rho: f64) -> f64 {
    rho * std::f64::consts::PI * d.powi(3) / 6.0
}

/// The checks on the bed's size against the particles' (`d_max`, m) that
/// keep what the run allocates bounded: [`MAX_EXTENT_DIAMETERS`],
/// [`MAX_NEIGHBOUR_CELLS`], [`MAX_LAYER_SITES`].
fn bed_size_checks(c: &mut Checks, case: &Case, d_max: f64) {
    let bed = &case.bed;
    let slab = case.physics.dimension == Dimension::Slab;
    let mut finite = true;
    for (field, extent) in [
        ("bed.width", bed.width),
        ("bed.height", bed.height),
        ("bed.depth", bed.depth),
    ] {
        if !(extent.is_finite() && extent > 0.0) {
            finite = false;
            continue;
        }
        if (field != "bed.depth" || slab) && extent / d_max > MAX_EXTENT_DIAMETERS {
            c.push(
                field,
                format!(
                    "{extent} m is {:.3e} particle diameters ({d_max} m); at most \
                     {MAX_EXTENT_DIAMETERS:e} are supported",
                    extent / d_max
                ),
                extent,
                format!("<= {:e}", MAX_EXTENT_DIAMETERS * d_max),
            );
            finite = false;
        }
    }
    if !finite {
        return;
    }
    let depth = if slab { bed.depth / d_max } else { 1.0 };
    let cells = (bed.width / d_max) * (bed.height / d_max) * depth;
    if cells > MAX_NEIGHBOUR_CELLS {
        c.push(
            "bed",
            format!(
                "the bed is {cells:.3e} particle diameters cubed; at most \
                 {MAX_NEIGHBOUR_CELLS:e} are supported (the neighbour search's cell grid): \
                 make the bed smaller or the particles larger"
            ),
            format!("{} × {} × {} m", bed.width, bed.height, bed.depth),
            format!("<= {MAX_NEIGHBOUR_CELLS:e} d_max³"),
        );
    }
}

/// Smallest gas cell accepted, in largest particle diameters (−): below it one
/// particle fills most of a cell and the porosity is meaningless.
pub const MIN_CELL_DIAMETERS: f64 = 1.5;
/// Inlet turbulence intensity of the k–ε model, −.
pub const INLET_TURBULENCE_INTENSITY: f64 = 0.05;
/// Inlet turbulence length scale, as a fraction of the inlet width, −.
pub const INLET_LENGTH_SCALE_FRACTION: f64 = 0.07;

/// Properties of one species, derived from the case.
#[derive(Debug, Clone, PartialEq)]
pub struct SpeciesProps {
    pub name: String,
    /// Diameter, m.
    pub diameter: f64,
    /// Density, kg/m³.
    pub density: f64,
    /// Number of particles.
    pub count: usize,
    /// Mass, kg: a sphere's, ρπd³/6 (also in disk mode, where a disk stands for a sphere).
    pub mass: f64,
    /// Moment of inertia, kg·m²: 2/5 m r² (sphere) or 1/2 m r² (disk).
    pub inertia: f64,
}

/// Contact parameters for every species pair and every species–wall pair.
#[derive(Debug, Clone, PartialEq)]
pub struct ContactTable {
    /// Number of species.
    pub species: usize,
    /// Row-major `species × species` particle–particle parameters.
    pub pairs: Vec<PairParams>,
    /// Particle–wall parameters per species.
    pub walls: Vec<PairParams>,
}

impl ContactTable {
    /// Builds the table for normal stiffness `k` (N/m) and the given restitution and friction.
    pub fn new(
        species: &[SpeciesProps],
        contact: &crate::case::Contact,
        restitution: f64,
        wall_restitution: f64,
    ) -> ContactTable {
        let n = species.len();
        let mut pairs = Vec::with_capacity(n * n);
        for a in species {
            for b in species {
                let m_eff = a.mass * b.mass / (a.mass + b.mass);
                pairs.push(PairParams::new(
                    contact.stiffness,
                    contact.tangential_stiffness_ratio,
                    restitution,
                    contact.friction,
                    m_eff,
                ));
            }
        }
        let walls = species
            .iter()
            .map(|s| {
                PairParams::new(
                    contact.stiffness,
                    contact.tangential_stiffness_ratio,
                    wall_restitution,
                    contact.wall_friction,
                    s.mass,
                )
            })
            .collect();
        ContactTable {
            species: n,
            pairs,
            walls,
        }
    }

    /// Parameters of the pair (species `a`, species `b`).
    #[inline(always)]
    pub fn pair(&self, a: u8, b: u8) -> &PairParams {
        &self.pairs[a as usize * self.species + b as usize]
    }

    /// The shortest contact duration of any pair, s.
    pub fn shortest_contact_time(&self) -> f64 {
        self.pairs
            .iter()
            .chain(self.walls.iter())
            .map(|p| p.contact_time)
            .fold(f64::INFINITY, f64::min)
    }
}

/// A validated, fully resolved case.
#[derive(Debug, Clone)]
pub struct Scene {
    /// The case with every default filled in (and `numerics.dt_dem` resolved).
    pub case: Case,
    pub dimension: Dimension,
    /// Bed width (x), height (y), depth (z), m.
    pub width: f64,
    pub height: f64,
    pub depth: f64,
    pub species: Vec<SpeciesProps>,
    /// Contact parameters used during the run.
    pub contact: ContactTable,
    /// Contact parameters used while the initial bed settles.
    pub settle_contact: ContactTable,
    /// Gravitational acceleration, m/s².
    pub gravity: Vector3<f64>,
    /// DEM time step, s.
    pub dt: f64,
    /// Shortest contact duration t_c of any pair, s.
    pub contact_time: f64,
    /// How the neighbour-list skin is chosen at each build.
    pub skin: crate::dem::neighbours::SkinRule,
    /// Closed lid at y = height (tests and closed boxes; the case format's top is open).
    pub closed_top: bool,
    pub initial: InitialLayout,
    /// Simulated duration after settling, s.
    pub duration: f64,
    /// Sampling interval, s.
    pub sample_interval: f64,
    pub seed: u64,
    /// Hold particles fixed after settling.
    pub frozen: bool,
    /// Jetsam species of a binary mixture (largest particle mass); `None`
    /// for 1 or more than 2 species (no Lacey index then).
    pub jetsam: Option<u8>,
    /// Mixing-index grid, threshold and fraction (from `mixing`).
    pub mixing: crate::case::Mixing,
    /// End the run once the mixing index is at equilibrium.
    pub stop_at_equilibrium: bool,
    /// Longest settling time before the run starts anyway, s.
    pub settle_max_time: f64,
    /// Settling ends when no particle moves faster than this, m/s.
    pub settle_speed: f64,
    /// The gas and its coupling (`None` for a DEM-only run).
    pub coupling: Option<CouplingSettings>,
    /// Superficial gas velocity (volumetric flow / (W·D)), m/s (`None`
    /// without gas).
    pub superficial_velocity: Option<f64>,
    /// Wen–Yu minimum fluidization velocity per species (in case order), m/s.
    pub u_mf: Vec<f64>,
    /// The mixture's u_mf (see [`fluidization::mixture_umf`]), m/s.
    pub mixture_umf: f64,
    /// Time-averaged fields to accumulate (`averaging`).
    pub averaging: Option<crate::averaging::AveragingSpec>,
}

impl Scene {
    /// Validates `case` and resolves its defaults.
    pub fn from_case(case: &Case) -> Result<Scene, CaseError> {
        // A jet given without its width has the default one, as a case
        // without an inlet.
        let mut case = std::borrow::Cow::Borrowed(case);
        if case.bed.inlet.kind == InletKind::Jet && case.bed.inlet.width.is_none() {
            case.to_mut().bed.inlet.width = crate::case::Inlet::default().width;
        }
        let case: &Case = &case;
        let mut c = Checks::default();
        let bed = &case.bed;
        c.positive("bed.width", bed.width);
        c.positive("bed.height", bed.height);
        c.positive("bed.depth", bed.depth);
        if !(bed.inlet.ramp.is_finite() && bed.inlet.ramp >= 0.0) {
            c.push(
                "bed.inlet.ramp",
                format!("must be a finite time >= 0 s, got {}", bed.inlet.ramp),
                bed.inlet.ramp,
                ">= 0",
            );
        }
        match bed.inlet.kind {
            InletKind::Jet => match bed.inlet.width {
                // Filled in with the default above.
                None => {}
                Some(w) => {
                    c.positive("bed.inlet.width", w);
                    if w.is_finite() && bed.width.is_finite() && w >= bed.width {
                        c.push(
                            "bed.inlet.width",
                            format!(
                                "the jet ({w} m) must be narrower than the bed ({} m); use \
                                 inlet.kind \"uniform\" for gas over the whole bottom",
                                bed.width
                            ),
                            w,
                            format!("< bed.width = {}", bed.width),
                        );
                    }
                }
            },
            InletKind::Uniform => {}
        }

        if case.species.is_empty() || case.species.len() > 8 {
            c.push(
                "species",
                format!("give 1 to 8 species, got {}", case.species.len()),
                case.species.len(),
                "1..=8",
            );
        }
        let dimension = case.physics.dimension;
        for (i, s) in case.species.iter().enumerate() {
            let f = |name: &str| format!("species[{i}].{name}");
            if s.name.trim().is_empty() {
                c.push(&f("name"), "must not be empty".into(), "\"\"", "non-empty");
            }
            // Only among a count the rules accept: a hostile list of thousands
            // is refused for its length without comparing every pair.
            if case.species.len() <= 8 && case.species[..i].iter().any(|o| o.name == s.name) {
                c.push(
                    &f("name"),
                    format!("duplicate species name {:?}", s.name),
                    &s.name,
                    "unique",
                );
            }
            c.positive(&f("diameter"), s.diameter);
            c.positive(&f("density"), s.density);
            let mass = sphere_mass(s.diameter, s.density);
            if s.density.is_finite() && s.diameter.is_finite() && !mass.is_finite() {
                c.push(
                    &f("density"),
                    format!("the particle's mass ρπd³/6 overflows ({mass})"),
                    s.density,
                    "a finite mass",
                );
            }
            if s.count == 0 {
                c.push(&f("count"), "must be at least 1".into(), 0, ">= 1");
            }
            if s.diameter.is_finite() && s.diameter > 0.0 {
                if dimension == Dimension::Slab && s.diameter >= bed.depth {
                    c.push(
                        &f("diameter"),
                        format!(
                            "a {} m sphere does not fit between the front and back walls \
                             (bed.depth = {} m)",
                            s.diameter, bed.depth
                        ),
                        s.diameter,
                        format!("< bed.depth = {}", bed.depth),
                    );
                }
                if s.diameter * 4.0 > bed.width {
                    c.push(
                        &f("diameter"),
                        format!(
                            "the bed must be at least 4 diameters wide (bed.width = {} m)",
                            bed.width
                        ),
                        s.diameter,
                        format!("<= bed.width/4 = {}", bed.width / 4.0),
                    );
                }
            }
        }
        let total = case.particle_count();
        if total > MAX_PARTICLES {
            c.push(
                "species",
                format!(
                    "{total} particles in all; a run holds at most {MAX_PARTICLES} (about \
                     {:.1} GB at the measured 765 B per particle)",
                    MAX_PARTICLES as f64 * 765e-9
                ),
                total,
                format!("<= {MAX_PARTICLES}"),
            );
        }
        let diameters: Vec<f64> = case.species.iter().map(|s| s.diameter).collect();
        let d_min = diameters.iter().cloned().fold(f64::INFINITY, f64::min);
        let d_max = diameters.iter().cloned().fold(0.0, f64::max);
        if d_max.is_finite() && d_max > 0.0 {
            bed_size_checks(&mut c, case, d_max);
        }
        if d_min > 0.0 && d_max / d_min > MAX_DIAMETER_RATIO {
            let i = diameters.iter().position(|&d| d == d_max).unwrap_or(0);
            c.push(
                &format!("species[{i}].diameter"),
                format!(
                    "diameter ratio {:.3} exceeds the supported {MAX_DIAMETER_RATIO}",
                    d_max / d_min
                ),
                d_max,
                format!("<= {MAX_DIAMETER_RATIO} × {d_min}"),
            );
        }

        let gas = &case.gas;
        c.positive("gas.density", gas.density);
        c.positive("gas.viscosity", gas.viscosity);
        if let Some(u) = gas.superficial_velocity
            && !(u.is_finite() && u >= 0.0)
        {
            c.push(
                "gas.superficial_velocity",
                format!("must be a finite number >= 0, got {u}"),
                u,
                ">= 0",
            );
        }
        if let Some(u) = gas.u_over_umf {
            c.positive("gas.u_over_umf", u);
        }
        if gas.superficial_velocity.is_some() && gas.u_over_umf.is_some() {
            c.push(
                "gas.u_over_umf",
                "give either gas.superficial_velocity or gas.u_over_umf, not both".into(),
                "both given",
                "one of the two",
            );
        }
        let k = &case.contact;
        c.positive("contact.stiffness", k.stiffness);
        c.within("contact.restitution", k.restitution, 1e-3, 1.0);
        c.within("contact.friction", k.friction, 0.0, 10.0);
        c.within("contact.wall_restitution", k.wall_restitution, 1e-3, 1.0);
        c.within("contact.wall_friction", k.wall_friction, 0.0, 10.0);
        c.within(
            "contact.tangential_stiffness_ratio",
            k.tangential_stiffness_ratio,
            0.0,
            1.0,
        );

        let run = &case.run;
        c.positive("run.duration", run.duration);
        c.positive("run.sample_interval", run.sample_interval);
        if run.sample_interval.is_finite()
            && run.duration.is_finite()
            && run.sample_interval > run.duration
            && run.duration > 0.0
        {
            c.push(
                "run.sample_interval",
                format!(
                    "the sample interval ({} s) is longer than the run ({} s)",
                    run.sample_interval, run.duration
                ),
                run.sample_interval,
                format!("<= run.duration = {}", run.duration),
            );
        }
        if run.sample_interval > 0.0 && run.duration / run.sample_interval > MAX_SAMPLES {
            c.push(
                "run.sample_interval",
                format!(
                    "{} s over {} s is {:.3e} samples; a run takes at most {MAX_SAMPLES:e} \
                     (each is a row of every series and a progress event)",
                    run.sample_interval,
                    run.duration,
                    run.duration / run.sample_interval
                ),
                run.sample_interval,
                format!(">= {:e}", run.duration / MAX_SAMPLES),
            );
        }
        for (axis, &n) in ["nx", "ny"].iter().zip(case.mixing.cells.iter()) {
            if n == 0 || n > 1000 {
                c.push(
                    &format!("mixing.cells.{axis}"),
                    format!("must lie in 1..=1000, got {n}"),
                    n,
                    "1..=1000",
                );
            }
        }
        if case.mixing.min_particles < 2 || case.mixing.min_particles > total.max(2) {
            c.push(
                "mixing.min_particles",
                format!(
                    "must lie in 2..={} (the particle count), got {}",
                    total.max(2),
                    case.mixing.min_particles
                ),
                case.mixing.min_particles,
                format!("2..={}", total.max(2)),
            );
        }
        if let Some(dt) = case.numerics.dt_gas {
            c.positive("numerics.dt_gas", dt);
        }
        c.within(
            "numerics.porosity_smoothing",
            case.numerics.porosity_smoothing,
            0.0,
            0.5 * case.bed.width,
        );
        if let Some(cells) = case.numerics.cells
            && cells.iter().any(|&n| n == 0 || n > 4096)
        {
            c.push(
                "numerics.cells",
                format!("each count must lie in 1..=4096, got {cells:?}"),
                format!("{cells:?}"),
                "1..=4096",
            );
        }

        if let Some(spec) = case.averaging
            && let Err(e) =
                crate::averaging::FieldAverages::check(spec, bed.width, bed.height, bed.depth)
        {
            use crate::averaging::AveragingError;
            let field = match &e {
                AveragingError::Cells { axis, .. } => format!("averaging.cells.{axis}"),
                AveragingError::Start(_) => "averaging.start".to_string(),
                AveragingError::Geometry { field, .. } => format!("bed.{field}"),
            };
            let message = e.to_string();
            let message = message
                .split_once(": ")
                .map_or(message.clone(), |(_, m)| m.to_string());
            c.push(
                &field,
                message,
                format!("{spec:?}"),
                "see docs/averaging.md",
            );
        }

        // Stop here if the basics are broken: what follows derives from them.
        c.finish()?;
        let mut c = Checks::default();

        let species: Vec<SpeciesProps> = case
            .species
            .iter()
            .map(|s| {
                let r = 0.5 * s.diameter;
                let mass = sphere_mass(s.diameter, s.density);
                let inertia = match dimension {
                    Dimension::Slab => 0.4 * mass * r * r,
                    Dimension::Disk => 0.5 * mass * r * r,
                };
                SpeciesProps {
                    name: s.name.clone(),
                    diameter: s.diameter,
                    density: s.density,
                    count: s.count,
                    mass,
                    inertia,
                }
            })
            .collect();
        let contact = ContactTable::new(&species, k, k.restitution, k.wall_restitution);
        let settle_contact = ContactTable::new(
            &species,
            k,
            k.restitution.min(SETTLE_RESTITUTION),
            k.wall_restitution.min(SETTLE_RESTITUTION),
        );
        let t_c = contact.shortest_contact_time();
        let dt = match case.numerics.dt_dem {
            Some(dt) => {
                c.positive("numerics.dt_dem", dt);
                if dt > MAX_DT_FRACTION * t_c * (1.0 + DT_LIMIT_SLACK) {
                    c.push(
                        "numerics.dt_dem",
                        format!(
                            "dt_dem = {dt:.3e} s exceeds t_c/5 = {:.3e} s (t_c = {t_c:.3e} s, the \
                             contact duration of the stiffest pair); the explicit DEM would be \
                             unstable or inaccurate. Use dt_dem <= {:.3e} s or null for t_c/15",
                            MAX_DT_FRACTION * t_c,
                            MAX_DT_FRACTION * t_c
                        ),
                        dt,
                        format!("<= t_c/5 = {:.3e}", MAX_DT_FRACTION * t_c),
                    );
                }
                dt
            }
            None => DEFAULT_DT_FRACTION * t_c,
        };
        if run.sample_interval < dt {
            c.push(
                "run.sample_interval",
                format!(
                    "the sample interval ({} s) is shorter than the DEM step ({dt:.3e} s)",
                    run.sample_interval
                ),
                run.sample_interval,
                format!(">= dt_dem = {dt:.3e}"),
            );
        }
        let steps = run.duration / dt;
        if steps > MAX_STEPS {
            c.push(
                "run.duration",
                format!("{steps:.3e} DEM steps are more than this solver will run (1e10)"),
                run.duration,
                format!("<= {:.3e}", MAX_STEPS * dt),
            );
        }
        // Settling may take SETTLE_MAX_TIME at its own step (at least
        // t_c/25, `Simulation::dt_for`): bounded as the run is.
        let settle_steps = SETTLE_MAX_TIME / dt.max(crate::simulation::SETTLE_DT_FRACTION * t_c);
        if settle_steps > MAX_STEPS {
            c.push(
                "contact.stiffness",
                format!(
                    "settling the bed could take {settle_steps:.3e} DEM steps ({SETTLE_MAX_TIME} \
                     s at the contact duration t_c = {t_c:.3e} s), more than this solver will \
                     run (1e10): lower contact.stiffness"
                ),
                k.stiffness,
                "settling <= 1e10 DEM steps",
            );
        }
        let u_mf: Vec<f64> = species
            .iter()
            .map(|s| fluidization::wen_yu_umf(s.diameter, s.density, gas.density, gas.viscosity))
            .collect();
        let mixture: Vec<(f64, f64, usize)> = species
            .iter()
            .map(|s| (s.diameter, s.density, s.count))
            .collect();
        let mixture_umf = fluidization::mixture_umf(&mixture, gas.density, gas.viscosity);
        let mut superficial_velocity = None;
        let mut coupling = None;
        // The law names are checked with the gas off too: a misspelt law
        // must not pass unnoticed until the gas is switched on.
        c.one_of("physics.drag", "drag law", &case.physics.drag, drag::NAMES);
        c.one_of(
            "physics.magnus_law",
            "Magnus lift law",
            &case.physics.magnus_law,
            lift::MAGNUS_NAMES,
        );
        if case.physics.gas {
            // Particles no denser than the gas float: no minimum fluidization
            // velocity (Wen-Yu gives a negative or NaN one) and no bed.
            for (i, s) in species.iter().enumerate() {
                if s.density <= gas.density {
                    c.push(
                        &format!("species[{i}].density"),
                        format!(
                            "particles of {} kg/m³ are no denser than the gas ({} kg/m³); \
                             densities are in kg/m³ (glass is 2500)",
                            s.density, gas.density
                        ),
                        s.density,
                        format!("> gas.density = {}", gas.density),
                    );
                }
            }
            let u = match (gas.superficial_velocity, gas.u_over_umf) {
                (Some(u), _) => Some(u),
                (None, Some(r)) if !(mixture_umf.is_finite() && mixture_umf > 0.0) => {
                    c.push(
                        "gas.u_over_umf",
                        format!(
                            "the mixture's minimum fluidization velocity is {mixture_umf} m/s; \
                             give gas.superficial_velocity instead"
                        ),
                        r,
                        "a positive u_mf",
                    );
                    None
                }
                (None, Some(r)) => Some(r * mixture_umf),
                (None, None) => {
                    c.push(
                        "gas.superficial_velocity",
                        "physics.gas is on: give gas.superficial_velocity (m/s) or \
                         gas.u_over_umf"
                            .into(),
                        "null",
                        ">= 0",
                    );
                    None
                }
            };
            let min_cell = MIN_CELL_DIAMETERS * d_max;
            let [nx, ny] = case.numerics.cells.unwrap_or_else(|| {
                let jet = match bed.inlet.kind {
                    InletKind::Jet => bed.inlet.width,
                    InletKind::Uniform => None,
                };
                default_cells(bed.width, bed.height, d_max, jet)
            });
            let (dx, dy) = (bed.width / nx as f64, bed.height / ny as f64);
            if nx <= 4096 && ny <= 4096 && nx * ny > MAX_GAS_CELLS {
                c.push(
                    "numerics.cells",
                    format!(
                        "a gas grid of [{nx}, {ny}] is {} cells, more than {MAX_GAS_CELLS} \
                         (about 1 GB of gas fields); use fewer cells",
                        nx * ny
                    ),
                    format!("[{nx}, {ny}]"),
                    format!("nx · ny <= {MAX_GAS_CELLS}"),
                );
            } else if case.numerics.cells.is_none() && (nx > 4096 || ny > 4096) {
                c.push(
                    "numerics.cells",
                    format!(
                        "the default gas grid for this bed would be [{nx}, {ny}] cells, above \
                         4096 per axis; give numerics.cells"
                    ),
                    format!("[{nx}, {ny}]"),
                    "<= 4096 per axis",
                );
            } else if nx < 2 || ny < 2 {
                c.push(
                    "numerics.cells",
                    format!("the gas grid needs at least 2 cells each way, got [{nx}, {ny}]"),
                    format!("[{nx}, {ny}]"),
                    ">= [2, 2]",
                );
            } else if dx < min_cell || dy < min_cell {
                c.push(
                    "numerics.cells",
                    format!(
                        "cells of {dx:.4} x {dy:.4} m are smaller than {MIN_CELL_DIAMETERS} \
                         particle diameters ({min_cell:.4} m): the porosity of a cell would \
                         swing with single particles. Use at most [{}, {}] cells or null \
                         for the default grid (cells of 1.5 to {DEFAULT_CELL_DIAMETERS} \
                         diameters that resolve the jet)",
                        (bed.width / min_cell).floor(),
                        (bed.height / min_cell).floor()
                    ),
                    format!("[{nx}, {ny}]"),
                    format!("cell size >= {min_cell:.4} m"),
                );
            }
            // The gas speed at the inlet (the jet's, or the uniform inflow's), m/s.
            let inlet_speed = u.map(|u| match bed.inlet.kind {
                InletKind::Jet => u * bed.width / bed.inlet.width.unwrap_or(bed.width),
                InletKind::Uniform => u,
            });
            let substeps = match case.numerics.dt_gas {
                Some(dt_gas) if dt_gas.is_finite() && dt_gas > 0.0 => {
                    if dt_gas < 0.5 * dt {
                        c.push(
                            "numerics.dt_gas",
                            format!(
                                "dt_gas = {dt_gas:.3e} s is shorter than the DEM step \
                                 ({dt:.3e} s); the gas steps once per DEM step at most"
                            ),
                            dt_gas,
                            format!(">= dt_dem = {dt:.3e}"),
                        );
                    }
                    (dt_gas / dt).round().max(1.0)
                }
                _ => {
                    let longest = match inlet_speed {
                        Some(speed) if speed > 0.0 => {
                            DEFAULT_DT_GAS.min(DEFAULT_GAS_COURANT * dx.min(dy) / speed)
                        }
                        _ => DEFAULT_DT_GAS,
                    };
                    (longest / dt).floor().max(1.0)
                }
            };
            if substeps > 1e6 {
                c.push(
                    "numerics.dt_gas",
                    format!("{substeps:.0} DEM steps per gas step are more than 1e6"),
                    substeps,
                    "<= 1e6 DEM steps",
                );
            }
            if let (Some(u), Some(jet_speed)) = (u, inlet_speed) {
                let courant = jet_speed * substeps * dt / dx.min(dy);
                if courant > crate::coupling::MAX_COURANT {
                    c.push(
                        "numerics.dt_gas",
                        format!(
                            "the gas step {:.3e} s carries the inlet gas ({jet_speed:.2} m/s) \
                             {courant:.1} cells per step, above the Courant limit {}; use \
                             dt_gas <= {:.3e} s or null",
                            substeps * dt,
                            crate::coupling::MAX_COURANT,
                            crate::coupling::MAX_COURANT * dx.min(dy) / jet_speed.max(1e-12)
                        ),
                        substeps * dt,
                        format!("Courant <= {}", crate::coupling::MAX_COURANT),
                    );
                }
                let (inlet, inlet_width) = match bed.inlet.kind {
                    InletKind::Jet => {
                        let w = bed.inlet.width.unwrap_or(bed.width);
                        (
                            gas::Inlet::Jet {
                                width: w,
                                velocity: u * bed.width / w,
                            },
                            w,
                        )
                    }
                    InletKind::Uniform => (gas::Inlet::Uniform { velocity: u }, bed.width),
                };
                let turbulence = match case.physics.turbulence {
                    Turbulence::Laminar => gas::Turbulence::Laminar,
                    Turbulence::KEpsilon => gas::Turbulence::KEpsilon {
                        intensity: INLET_TURBULENCE_INTENSITY,
                        length_scale: INLET_LENGTH_SCALE_FRACTION * inlet_width,
                    },
                };
                superficial_velocity = Some(u);
                coupling = Some(CouplingSettings {
                    gas: GasConfig {
                        width: bed.width,
                        height: bed.height,
                        depth: bed.depth,
                        nx,
                        ny,
                        density: gas.density,
                        viscosity: gas.viscosity,
                        gravity: [0.0, -GRAVITY],
                        inlet,
                        top: gas::Top::Outlet { pressure: 0.0 },
                        dt: substeps * dt,
                        turbulence,
                    },
                    substeps: substeps.min(1e6) as u32,
                    drag: case.physics.drag.clone(),
                    saffman: case.physics.saffman,
                    magnus: case.physics.magnus,
                    magnus_law: case.physics.magnus_law.clone(),
                    two_way: case.physics.two_way_coupling,
                    inlet_ramp: bed.inlet.ramp,
                    porosity_smoothing: case.numerics.porosity_smoothing,
                });
            }
        }
        // Every particle needs a site of the initial lattice.
        let layer_sites =
            placement::largest_layer_sites(&species, case.initial, dimension, bed.width, bed.depth);
        let capacity_check = if layer_sites > MAX_LAYER_SITES {
            c.push(
                "bed.width",
                format!(
                    "a layer of the initial lattice across the bed's floor would hold \
                     {layer_sites:.3e} particles; at most {MAX_LAYER_SITES:e} are supported: \
                     make the bed narrower or shallower, or the particles larger"
                ),
                bed.width,
                format!("<= {MAX_LAYER_SITES:e} lattice sites a layer"),
            );
            Ok(())
        } else {
            placement::capacity(
                &species,
                case.initial,
                dimension,
                bed.width,
                bed.height,
                bed.depth,
            )
        };
        if let Err((needed_height, available)) = capacity_check {
            c.push(
                "species",
                format!(
                    "{total} particles do not fit in the bed: the initial loose packing needs \
                     a bed {needed_height:.4} m tall but bed.height is {available} m; raise \
                     bed.height or lower the counts"
                ),
                total,
                format!("bed.height >= {needed_height:.4}"),
            );
        }
        c.finish()?;

        let mut resolved = case.clone();
        resolved.numerics.dt_dem = Some(dt);
        if let Some(cs) = &coupling {
            resolved.numerics.dt_gas = Some(cs.gas.dt);
            resolved.numerics.cells = Some([cs.gas.nx, cs.gas.ny]);
        }
        if resolved.bed.inlet.kind == InletKind::Uniform {
            resolved.bed.inlet.width = None;
        }
        let jetsam = crate::mixing::jetsam_species(&species);
        Ok(Scene {
            case: resolved,
            dimension,
            width: bed.width,
            height: bed.height,
            depth: bed.depth,
            skin: crate::dem::neighbours::SkinRule { diameter: d_max },
            species,
            contact,
            settle_contact,
            gravity: Vector3::new(0.0, -GRAVITY, 0.0),
            dt,
            contact_time: t_c,
            closed_top: false,
            initial: case.initial,
            duration: run.duration,
            sample_interval: run.sample_interval,
            seed: run.seed,
            frozen: case.physics.frozen_particles,
            jetsam,
            mixing: case.mixing.clone(),
            stop_at_equilibrium: run.stop_at_equilibrium,
            settle_max_time: SETTLE_MAX_TIME,
            settle_speed: 1e-3,
            coupling,
            superficial_velocity,
            u_mf,
            mixture_umf,
            averaging: case.averaging,
        })
    }

    /// Total number of particles.
    pub fn particle_count(&self) -> usize {
        self.species.iter().map(|s| s.count).sum()
    }

    /// Largest particle diameter, m.
    pub fn max_diameter(&self) -> f64 {
        self.species.iter().map(|s| s.diameter).fold(0.0, f64::max)
    }
}
