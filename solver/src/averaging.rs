//! Streaming time-averaged, depth-averaged fields on a grid over the bed
//! (issue 7): solids fraction, particle velocity and speed, gas velocity.
//!
//! [`FieldAverages`] keeps running sums only (no history): each
//! [`FieldAverages::add_sample`] costs O(N + cells) and allocates nothing;
//! [`FieldAverages::finish`] turns the sums into [`Averages`]. Definitions
//! (docs/averaging.md), for cell c of `dx × dy` (m), sample s and particle p
//! with centre in c:
//!
//! * weight w_p = 4/3·π·r_p³ (m³, slab) or π·r_p² (m², disk mode);
//! * solids fraction φ_c = Σ_s Σ_p w_p / (S · V_c), V_c = dx·dy·D (m³) or
//!   dx·dy (m², disk), S the number of samples;
//! * particle velocity and speed: the phase-weighted (Favre) time average of
//!   two-fluid models (Anderson & Jackson 1967, Ind. Eng. Chem. Fundam. 6,
//!   527), ū_c = Σ_s Σ_p w_p u_p / Σ_s Σ_p w_p, so that φ_c·ū_c is the
//!   time-averaged solids flux;
//! * gas velocity: the plain time average of the gas velocity interpolated
//!   at the cell centre.
//!
//! Everything is depth-averaged: z positions are ignored, and the bed's
//! depth D enters only through V_c. The one exception is the optional
//! [`WallLayer`] filter: the same averages over the particles next to the
//! front and back faces of a slab, the layer that a camera sees through a
//! transparent face (PIV of pseudo-2D beds) — what an experiment measured,
//! not the depth average.

use std::f64::consts::PI;

use serde::{Deserialize, Serialize};

use crate::case::Dimension;
use crate::dem::particles::Particles;
use crate::gas::GasSolver;
use crate::scene::Scene;

/// Largest number of cells along either axis.
pub const MAX_CELLS: usize = 1000;

/// Number of time chunks kept for the two-halves comparison (a power of 2;
/// see [`FieldAverages`]).
pub const CHUNKS: usize = 16;

/// What to average: the grid and the start of the averaging window.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AveragingSpec {
    /// Samples taken at t < `start` are ignored, s (the run's clock).
    pub start: f64,
    /// Cells [nx, ny] across the bed width (x) and height (y), each in
    /// 1..=[`MAX_CELLS`].
    pub cells: [usize; 2],
}

/// The particles next to the front and back faces of a slab: centres within
/// `thickness` of z = 0 or of z = `depth` (m). With `thickness` = the largest
/// diameter this is the first layer of particles at each face, the one a
/// camera sees through a transparent front wall (e.g. the PIV of Yue et
/// al. 2020, Ind. Eng. Chem. Res. 59, 13810).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct WallLayer {
    /// Largest distance of a centre from the face, m.
    pub thickness: f64,
    /// Bed depth D, m.
    pub depth: f64,
}

impl WallLayer {
    /// True if a centre at `z` (m) lies in the layer at either face.
    #[inline]
    pub fn holds(&self, z: f64) -> bool {
        z < self.thickness || z > self.depth - self.thickness
    }
}

/// Why an averaging grid could not be set up.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum AveragingError {
    /// A cell count of 0 or above [`MAX_CELLS`].
    #[error("averaging.cells.{axis}: must lie in 1..={MAX_CELLS}, got {got}")]
    Cells { axis: &'static str, got: usize },
    /// A start time that is NaN or infinite.
    #[error("averaging.start: must be a finite time in s, got {0}")]
    Start(f64),
    /// A bed width, height or depth that is not finite and > 0.
    #[error("bed.{field}: must be finite and > 0 m, got {got}")]
    Geometry { field: &'static str, got: f64 },
}

/// One averaged field, for [`Averages::field`] and
/// [`Averages::profile_at_height`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Field {
    /// Time-averaged solids volume (slab) or area (disk) fraction φ, −.
    SolidsFraction,
    /// 1 − φ, −.
    Porosity,
    /// Phase-weighted mean particle x-velocity, m/s.
    ParticleVx,
    /// Phase-weighted mean particle y-velocity, m/s.
    ParticleVy,
    /// Phase-weighted mean particle speed |v| (all three components), m/s.
    ParticleSpeed,
    /// Mean gas x-velocity at the cell centre, m/s.
    GasVx,
    /// Mean gas y-velocity at the cell centre, m/s.
    GasVy,
}

impl Field {
    /// Every field, in the order of the averages CSV columns.
    pub const ALL: [Field; 7] = [
        Field::SolidsFraction,
        Field::Porosity,
        Field::ParticleVx,
        Field::ParticleVy,
        Field::ParticleSpeed,
        Field::GasVx,
        Field::GasVy,
    ];

    /// The snake_case name (as serialized).
    pub fn name(self) -> &'static str {
        match self {
            Field::SolidsFraction => "solids_fraction",
            Field::Porosity => "porosity",
            Field::ParticleVx => "particle_vx",
            Field::ParticleVy => "particle_vy",
            Field::ParticleSpeed => "particle_speed",
            Field::GasVx => "gas_vx",
            Field::GasVy => "gas_vy",
        }
    }

    /// The SI unit, `"-"` for fractions.
    pub fn unit(self) -> &'static str {
        match self {
            Field::SolidsFraction | Field::Porosity => "-",
            _ => "m/s",
        }
    }
}

/// Grid geometry shared by the accumulator's hot loop.
#[derive(Debug, Clone, Copy, Serialize, Deserialize)]
struct Geometry {
    nx: usize,
    ny: usize,
    width: f64,
    height: f64,
    /// nx / width, 1/m.
    x_scale: f64,
    /// ny / height, 1/m.
    y_scale: f64,
}

impl Geometry {
    /// The cell holding the point (x, y), m: i = ⌊x·nx/W⌋, j = ⌊y·ny/H⌋,
    /// a point on the face between two cells going to the upper (right) one
    /// and x = W or y = H to the last cell; `None` outside [0, W] × [0, H]
    /// (or non-finite).
    #[inline(always)]
    fn cell(&self, x: f64, y: f64) -> Option<usize> {
        if !(x >= 0.0 && x <= self.width && y >= 0.0 && y <= self.height) {
            return None;
        }
        let i = ((x * self.x_scale) as usize).min(self.nx - 1);
        let j = ((y * self.y_scale) as usize).min(self.ny - 1);
        Some(j * self.nx + i)
    }
}

/// Streaming accumulator of time-averaged fields over an `nx × ny` grid of
/// the bed's x–y plane (width W along x, height H along y, depth D).
///
/// Besides the totals it keeps the solids weight and speed sums of up to
/// [`CHUNKS`] consecutive time chunks of equal sample count: chunks hold one
/// sample each at first; when all are full, neighbours are merged pairwise
/// and the chunk length doubles. [`FieldAverages::finish`] splits the chunks
/// at the boundary nearest the middle sample into a first and a second half
/// ([`Averages::halves`]): with n samples each half holds n/2 ± n/[`CHUNKS`]
/// of them, whatever the run length (the halves differ by at most one chunk,
/// and after the first merge at least [`CHUNKS`]/2 full chunks exist).
///
/// Memory: (10 + 2·[`CHUNKS`]) · nx · ny f64 values.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct FieldAverages {
    spec: AveragingSpec,
    geometry: Geometry,
    depth: f64,
    dimension: Dimension,
    samples: u64,
    gas_samples: u64,
    outside: u64,
    first: Option<f64>,
    last: Option<f64>,
    // Totals per cell: Σ w (m³ or m²), Σ w·vx, Σ w·vy, Σ w·|v|, Σ gas u, Σ gas v.
    weight: Vec<f64>,
    vx: Vec<f64>,
    vy: Vec<f64>,
    speed: Vec<f64>,
    gas_u: Vec<f64>,
    gas_v: Vec<f64>,
    /// This sample's Σ w, Σ w·vx, Σ w·vy, Σ w·|v| per cell, side by side
    /// so that the particle loop touches one place per particle.
    scratch: Vec<[f64; 4]>,
    // Chunks: CHUNKS blocks of nx·ny values, chunk k at [k·cells, (k+1)·cells).
    chunk_weight: Vec<f64>,
    chunk_speed: Vec<f64>,
    chunk_samples: [u64; CHUNKS],
    /// First and last sample time of each chunk, s.
    chunk_time: [[f64; 2]; CHUNKS],
    /// Samples a chunk holds when full.
    chunk_len: u64,
    /// Chunks in use, the last one being filled.
    chunks_open: usize,
}

impl FieldAverages {
    /// Whether [`FieldAverages::new`] accepts `spec` for a bed `width ×
    /// height × depth` (m), without allocating the accumulator (case
    /// validation calls this).
    pub fn check(
        spec: AveragingSpec,
        width: f64,
        height: f64,
        depth: f64,
    ) -> Result<(), AveragingError> {
        for (axis, got) in ["nx", "ny"].into_iter().zip(spec.cells) {
            if got == 0 || got > MAX_CELLS {
                return Err(AveragingError::Cells { axis, got });
            }
        }
        if !spec.start.is_finite() {
            return Err(AveragingError::Start(spec.start));
        }
        for (field, got) in [("width", width), ("height", height), ("depth", depth)] {
            if !(got.is_finite() && got > 0.0) {
                return Err(AveragingError::Geometry { field, got });
            }
        }
        Ok(())
    }

    /// An empty accumulator for a bed `width × height × depth` (m) in the
    /// given particle model. The depth only sets the cell volume of the
    /// slab model, but must be finite and > 0 in both.
    pub fn new(
        spec: AveragingSpec,
        width: f64,
        height: f64,
        depth: f64,
        dimension: Dimension,
    ) -> Result<FieldAverages, AveragingError> {
        FieldAverages::check(spec, width, height, depth)?;
        let [nx, ny] = spec.cells;
        let n = nx * ny;
        Ok(FieldAverages {
            spec,
            geometry: Geometry {
                nx,
                ny,
                width,
                height,
                x_scale: nx as f64 / width,
                y_scale: ny as f64 / height,
            },
            depth,
            dimension,
            samples: 0,
            gas_samples: 0,
            outside: 0,
            first: None,
            last: None,
            weight: vec![0.0; n],
            vx: vec![0.0; n],
            vy: vec![0.0; n],
            speed: vec![0.0; n],
            gas_u: vec![0.0; n],
            gas_v: vec![0.0; n],
            scratch: vec![[0.0; 4]; n],
            chunk_weight: vec![0.0; CHUNKS * n],
            chunk_speed: vec![0.0; CHUNKS * n],
            chunk_samples: [0; CHUNKS],
            chunk_time: [[f64::NAN; 2]; CHUNKS],
            chunk_len: 1,
            chunks_open: 0,
        })
    }

    /// An accumulator over the bed of `scene` (its width, height, depth in
    /// m and its particle model).
    pub fn for_scene(spec: AveragingSpec, scene: &Scene) -> Result<FieldAverages, AveragingError> {
        FieldAverages::new(
            spec,
            scene.width,
            scene.height,
            scene.depth,
            scene.dimension,
        )
    }

    /// An accumulator for the [`WallLayer`] of `scene` (slab only; `None`
    /// in disk mode): the layer of the largest diameter at each face. Its
    /// cell measure uses the depth 2·thickness of the two layers, so its
    /// solids fraction is roughly that of the layers (a particle counts
    /// wholly where its centre is).
    pub fn for_wall_layer(
        spec: AveragingSpec,
        scene: &Scene,
    ) -> Result<Option<(WallLayer, FieldAverages)>, AveragingError> {
        if scene.dimension != Dimension::Slab {
            return Ok(None);
        }
        let thickness = scene
            .species
            .iter()
            .map(|s| s.diameter)
            .fold(0.0, f64::max)
            .min(0.5 * scene.depth);
        let layer = WallLayer {
            thickness,
            depth: scene.depth,
        };
        let acc = FieldAverages::new(
            spec,
            scene.width,
            scene.height,
            2.0 * thickness,
            scene.dimension,
        )?;
        Ok(Some((layer, acc)))
    }

    /// The spec it was built with.
    pub fn spec(&self) -> AveragingSpec {
        self.spec
    }

    /// Samples taken so far (those with t ≥ start).
    pub fn samples(&self) -> u64 {
        self.samples
    }

    /// Adds the state at time `t` (s): every particle whose centre lies in
    /// [0, W] × [0, H] (others are counted in [`Averages::outside`]) and, if
    /// given, the gas velocity at every cell centre. A sample with t < start
    /// or a non-finite t is ignored; returns whether the sample was taken.
    /// O(N + nx·ny), allocation-free.
    pub fn add_sample(&mut self, t: f64, particles: &Particles, gas: Option<&GasSolver>) -> bool {
        self.add_sample_in(t, particles, gas, None)
    }

    /// [`FieldAverages::add_sample`] over the particles of `layer` only
    /// (every particle if `None`).
    pub fn add_sample_in(
        &mut self,
        t: f64,
        particles: &Particles,
        gas: Option<&GasSolver>,
        layer: Option<&WallLayer>,
    ) -> bool {
        if !(t.is_finite() && t >= self.spec.start) {
            return false;
        }
        let k = self.open_chunk(t);
        let g = self.geometry;
        let n = g.nx * g.ny;
        let (coefficient, slab) = match self.dimension {
            Dimension::Slab => (4.0 / 3.0 * PI, 1.0),
            Dimension::Disk => (PI, 0.0),
        };
        let mut outside = 0;
        let scratch = &mut self.scratch;
        scratch.fill([0.0; 4]);
        for ((x, v), &r) in particles
            .position
            .iter()
            .zip(&particles.velocity)
            .zip(&particles.radius)
        {
            if layer.is_some_and(|l| !l.holds(x.z)) {
                continue;
            }
            let Some(c) = g.cell(x.x, x.y) else {
                outside += 1;
                continue;
            };
            // r³ in the slab, r² in disk mode, without a branch.
            let w = coefficient * r * r * (slab * r + (1.0 - slab));
            let sums = &mut scratch[c];
            sums[0] += w;
            sums[1] += w * v.x;
            sums[2] += w * v.y;
            sums[3] += w * v.norm();
        }
        self.outside += outside;
        let chunk_weight = &mut self.chunk_weight[k * n..(k + 1) * n];
        let chunk_speed = &mut self.chunk_speed[k * n..(k + 1) * n];
        for (c, sums) in scratch.iter().enumerate() {
            self.weight[c] += sums[0];
            self.vx[c] += sums[1];
            self.vy[c] += sums[2];
            self.speed[c] += sums[3];
            chunk_weight[c] += sums[0];
            chunk_speed[c] += sums[3];
        }
        if let Some(gas) = gas {
            let (dx, dy) = (g.width / g.nx as f64, g.height / g.ny as f64);
            for j in 0..g.ny {
                let y = (j as f64 + 0.5) * dy;
                for i in 0..g.nx {
                    let x = (i as f64 + 0.5) * dx;
                    let c = j * g.nx + i;
                    self.gas_u[c] += gas.u_at(x, y);
                    self.gas_v[c] += gas.v_at(x, y);
                }
            }
            self.gas_samples += 1;
        }
        self.samples += 1;
        self.first.get_or_insert(t);
        self.last = Some(t);
        true
    }

    /// Index of the chunk that takes a sample at `t`, opening (and if need
    /// be merging) chunks first.
    fn open_chunk(&mut self, t: f64) -> usize {
        let n = self.geometry.nx * self.geometry.ny;
        if self.chunks_open == 0 || self.chunk_samples[self.chunks_open - 1] == self.chunk_len {
            if self.chunks_open == CHUNKS {
                self.merge_chunks();
            }
            let k = self.chunks_open;
            self.chunk_weight[k * n..(k + 1) * n].fill(0.0);
            self.chunk_speed[k * n..(k + 1) * n].fill(0.0);
            self.chunk_samples[k] = 0;
            self.chunk_time[k] = [t, t];
            self.chunks_open += 1;
        }
        let k = self.chunks_open - 1;
        self.chunk_samples[k] += 1;
        self.chunk_time[k][1] = t;
        k
    }

    /// Merges chunks 2k and 2k + 1 into k; the chunk length doubles.
    fn merge_chunks(&mut self) {
        let n = self.geometry.nx * self.geometry.ny;
        for k in 0..CHUNKS / 2 {
            let (a, b) = (2 * k * n, (2 * k + 1) * n);
            for c in 0..n {
                self.chunk_weight[k * n + c] = self.chunk_weight[a + c] + self.chunk_weight[b + c];
                self.chunk_speed[k * n + c] = self.chunk_speed[a + c] + self.chunk_speed[b + c];
            }
            self.chunk_samples[k] = self.chunk_samples[2 * k] + self.chunk_samples[2 * k + 1];
            self.chunk_time[k] = [self.chunk_time[2 * k][0], self.chunk_time[2 * k + 1][1]];
        }
        self.chunks_open = CHUNKS / 2;
        self.chunk_len *= 2;
    }

    /// Cell measure V_c: dx·dy·D (m³, slab) or dx·dy (m², disk).
    fn cell_measure(&self) -> f64 {
        let g = self.geometry;
        let area = g.width / g.nx as f64 * (g.height / g.ny as f64);
        match self.dimension {
            Dimension::Slab => area * self.depth,
            Dimension::Disk => area,
        }
    }

    /// The solids fraction and particle speed over the samples of `chunks`
    /// (a non-empty range of open chunks).
    fn over_chunks(&self, chunks: std::ops::Range<usize>) -> HalfAverages {
        let n = self.geometry.nx * self.geometry.ny;
        let measure = self.cell_measure();
        let mut weight = vec![0.0; n];
        let mut speed = vec![0.0; n];
        for k in chunks.clone() {
            for c in 0..n {
                weight[c] += self.chunk_weight[k * n + c];
                speed[c] += self.chunk_speed[k * n + c];
            }
        }
        let samples: u64 = chunks.clone().map(|k| self.chunk_samples[k]).sum();
        HalfAverages {
            samples,
            time: [
                self.chunk_time[chunks.start][0],
                self.chunk_time[chunks.end - 1][1],
            ],
            solids_fraction: solids_fraction(&weight, samples, measure),
            particle_speed: weighted_mean(&speed, &weight),
        }
    }

    /// The running averages: for each time chunk, the solids fraction and
    /// particle speed over the samples from the start of the window to the
    /// end of that chunk (8 to [`CHUNKS`] windows, the last one the whole
    /// window). How the mean still moves as the window grows shows whether
    /// it has converged, beyond the two halves of [`Averages::halves`].
    pub fn running(&self) -> Vec<HalfAverages> {
        (1..=self.chunks_open)
            .map(|k| self.over_chunks(0..k))
            .collect()
    }

    /// The averages of the samples taken so far (the accumulator may go on).
    pub fn finish(&self) -> Averages {
        let g = self.geometry;
        let (dx, dy) = (g.width / g.nx as f64, g.height / g.ny as f64);
        let measure = self.cell_measure();
        let gas_mean = |sum: &[f64]| -> Option<Vec<f64>> {
            (self.gas_samples > 0)
                .then(|| sum.iter().map(|s| s / self.gas_samples as f64).collect())
        };
        let half = |chunks| self.over_chunks(chunks);
        let halves = (self.chunks_open >= 2).then(|| {
            let total = self.samples as i128;
            let mut best = (i128::MAX, 1);
            let mut cumulative = 0i128;
            for b in 1..self.chunks_open {
                cumulative += self.chunk_samples[b - 1] as i128;
                let imbalance = (2 * cumulative - total).abs();
                if imbalance < best.0 {
                    best = (imbalance, b);
                }
            }
            [half(0..best.1), half(best.1..self.chunks_open)]
        });
        Averages {
            dimension: self.dimension,
            nx: g.nx,
            ny: g.ny,
            width: g.width,
            height: g.height,
            depth: self.depth,
            dx,
            dy,
            x: (0..g.nx).map(|i| (i as f64 + 0.5) * dx).collect(),
            y: (0..g.ny).map(|j| (j as f64 + 0.5) * dy).collect(),
            start: self.spec.start,
            first: self.first,
            end: self.last,
            samples: self.samples,
            gas_samples: self.gas_samples,
            outside: self.outside,
            solids_fraction: solids_fraction(&self.weight, self.samples, measure),
            particle_vx: weighted_mean(&self.vx, &self.weight),
            particle_vy: weighted_mean(&self.vy, &self.weight),
            particle_speed: weighted_mean(&self.speed, &self.weight),
            gas_vx: gas_mean(&self.gas_u),
            gas_vy: gas_mean(&self.gas_v),
            halves,
        }
    }
}

/// Solids fraction per cell from its summed solids measure over `samples`
/// samples, − (0 without samples).
fn solids_fraction(weight: &[f64], samples: u64, measure: f64) -> Vec<f64> {
    weight
        .iter()
        .map(|w| {
            if samples == 0 {
                0.0
            } else {
                w / (samples as f64 * measure)
            }
        })
        .collect()
}

/// Σ w·q / Σ w per cell (`None` where no solids were seen).
fn weighted_mean(sum: &[f64], weight: &[f64]) -> Vec<Option<f64>> {
    sum.iter()
        .zip(weight)
        .map(|(s, w)| (*w > 0.0).then(|| s / w))
        .collect()
}

/// The solids fraction and particle speed of one half of the samples (or
/// of any run of consecutive time chunks: [`FieldAverages::running`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct HalfAverages {
    /// Samples in this half.
    pub samples: u64,
    /// Times of its first and last sample, s.
    pub time: [f64; 2],
    /// As [`Averages::solids_fraction`], over this half, −.
    pub solids_fraction: Vec<f64>,
    /// As [`Averages::particle_speed`], over this half, m/s.
    pub particle_speed: Vec<Option<f64>>,
}

/// How far the two halves of the averaging window differ (see
/// [`Averages::convergence`]).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Convergence {
    /// Samples in the first and the second half.
    pub samples: [u64; 2],
    /// Relative difference of the particle-speed fields, −: R_s = Σ_c w_c
    /// |s₁,c − s₂,c| / Σ_c w_c (s₁,c + s₂,c)/2 over the cells holding
    /// particles in both halves, w_c = φ₁,c + φ₂,c; 0 if every speed is 0,
    /// `None` if no cell holds particles in both halves.
    pub speed: Option<f64>,
    /// Relative difference of the solids-fraction fields, −: R_φ = Σ_c
    /// |φ₁,c − φ₂,c| / Σ_c (φ₁,c + φ₂,c)/2 over all cells (0 if the bed
    /// was empty).
    pub solids_fraction: f64,
    /// Cells compared for `speed`.
    pub cells_compared: usize,
}

/// Time-averaged, depth-averaged fields over the bed. Every per-cell field
/// is row-major with i (x) fastest: cell (i, j) at index j·nx + i, centred
/// at (`x[i]`, `y[j]`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Averages {
    /// Particle model (sets what the solids fraction measures).
    pub dimension: Dimension,
    /// Cells along x.
    pub nx: usize,
    /// Cells along y.
    pub ny: usize,
    /// Bed width W, m.
    pub width: f64,
    /// Bed height H, m.
    pub height: f64,
    /// Bed depth D, m.
    pub depth: f64,
    /// Cell width W/nx, m.
    pub dx: f64,
    /// Cell height H/ny, m.
    pub dy: f64,
    /// x of the cell centres, m (nx values).
    pub x: Vec<f64>,
    /// y of the cell centres, m (ny values).
    pub y: Vec<f64>,
    /// Start of the averaging window, s.
    pub start: f64,
    /// Time of the first sample taken, s.
    pub first: Option<f64>,
    /// Time of the last sample taken, s.
    pub end: Option<f64>,
    /// Samples averaged.
    pub samples: u64,
    /// Samples that came with a gas field.
    pub gas_samples: u64,
    /// Particle-samples left out because the centre was outside
    /// [0, W] × [0, H] (e.g. above an open top).
    pub outside: u64,
    /// Time-averaged solids fraction φ, −: particle volume (slab, 4/3·π·r³)
    /// or disk area (disk mode, π·r²) with its centre in the cell over the
    /// cell's volume dx·dy·D or area dx·dy. A particle counts wholly in the
    /// cell of its centre, so cells smaller than a few diameters are noisy
    /// and may exceed the packing limit. All 0 when `samples` is 0.
    pub solids_fraction: Vec<f64>,
    /// Phase-weighted mean particle x-velocity Σ w·vx / Σ w, m/s; `None`
    /// where no particle ever was.
    pub particle_vx: Vec<Option<f64>>,
    /// Phase-weighted mean particle y-velocity, m/s; `None` where no
    /// particle ever was.
    pub particle_vy: Vec<Option<f64>>,
    /// Phase-weighted mean particle speed Σ w·|v| / Σ w, m/s; `None` where
    /// no particle ever was.
    pub particle_speed: Vec<Option<f64>>,
    /// Mean gas x-velocity at the cell centres over the `gas_samples`, m/s;
    /// `None` without gas.
    pub gas_vx: Option<Vec<f64>>,
    /// Mean gas y-velocity at the cell centres, m/s; `None` without gas.
    pub gas_vy: Option<Vec<f64>>,
    /// The first and second half of the samples (see [`FieldAverages`]);
    /// `None` with fewer than 2 samples.
    pub halves: Option<[HalfAverages; 2]>,
}

impl Averages {
    /// Index of cell (i, j) in the per-cell fields.
    pub fn index(&self, i: usize, j: usize) -> usize {
        j * self.nx + i
    }

    /// Cell measure V_c: dx·dy·D (m³, slab) or dx·dy (m², disk).
    pub fn cell_measure(&self) -> f64 {
        match self.dimension {
            Dimension::Slab => self.dx * self.dy * self.depth,
            Dimension::Disk => self.dx * self.dy,
        }
    }

    /// The row holding height `y` (m): ⌊y·ny/H⌋, y = H in the top row;
    /// `None` outside [0, H].
    pub fn row_at(&self, y: f64) -> Option<usize> {
        (y >= 0.0 && y <= self.height)
            .then(|| ((y * self.ny as f64 / self.height) as usize).min(self.ny - 1))
    }

    /// The value of `field` in cell (i, j) (units: [`Field::unit`]); `None`
    /// where it is undefined (no particle, no gas) or (i, j) is off the grid.
    pub fn value(&self, i: usize, j: usize, field: Field) -> Option<f64> {
        if i >= self.nx || j >= self.ny {
            return None;
        }
        let c = self.index(i, j);
        match field {
            Field::SolidsFraction => self.solids_fraction.get(c).copied(),
            Field::Porosity => self.solids_fraction.get(c).map(|f| 1.0 - f),
            Field::ParticleVx => self.particle_vx.get(c).copied().flatten(),
            Field::ParticleVy => self.particle_vy.get(c).copied().flatten(),
            Field::ParticleSpeed => self.particle_speed.get(c).copied().flatten(),
            Field::GasVx => self.gas_vx.as_ref().and_then(|g| g.get(c).copied()),
            Field::GasVy => self.gas_vy.as_ref().and_then(|g| g.get(c).copied()),
        }
    }

    /// Every cell's value of `field`, row-major with i fastest, in the
    /// field's unit ([`Field::unit`]).
    pub fn field(&self, field: Field) -> Vec<Option<f64>> {
        (0..self.ny)
            .flat_map(|j| (0..self.nx).map(move |i| (i, j)))
            .map(|(i, j)| self.value(i, j, field))
            .collect()
    }

    /// The values of `field` across x (nx values, at `x`, in the field's
    /// unit, [`Field::unit`]) in the row holding height `y` (m; see
    /// [`Averages::row_at`]); `None` outside [0, H].
    pub fn profile_at_height(&self, y: f64, field: Field) -> Option<Vec<Option<f64>>> {
        let j = self.row_at(y)?;
        Some((0..self.nx).map(|i| self.value(i, j, field)).collect())
    }

    /// Compares the first and second half of the samples ([`Averages::halves`];
    /// see [`Convergence`] for the two relative differences). A stationary
    /// bed drives both towards 0 as the window grows, like the statistical
    /// error of a mean (∝ 1/√samples for uncorrelated samples); a bed still
    /// developing keeps them high. `None` with fewer than 2 samples.
    pub fn convergence(&self) -> Option<Convergence> {
        let [a, b] = self.halves.as_ref()?;
        let (mut num, mut den, mut compared) = (0.0, 0.0, 0);
        for c in 0..a.solids_fraction.len().min(b.solids_fraction.len()) {
            if let (Some(Some(s1)), Some(Some(s2))) =
                (a.particle_speed.get(c), b.particle_speed.get(c))
            {
                let w = a.solids_fraction[c] + b.solids_fraction[c];
                num += w * (s1 - s2).abs();
                den += w * 0.5 * (s1 + s2);
                compared += 1;
            }
        }
        let speed = (compared > 0).then(|| if den > 0.0 { num / den } else { 0.0 });
        let (num_f, den_f) = a
            .solids_fraction
            .iter()
            .zip(&b.solids_fraction)
            .fold((0.0, 0.0), |(n, d), (f1, f2)| {
                (n + (f1 - f2).abs(), d + 0.5 * (f1 + f2))
            });
        Some(Convergence {
            samples: [a.samples, b.samples],
            speed,
            solids_fraction: if den_f > 0.0 { num_f / den_f } else { 0.0 },
            cells_compared: compared,
        })
    }
}
