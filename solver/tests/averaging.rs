//! Issue 7: streaming time-averaged fields against analytical values.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::f64::consts::PI;

use nalgebra::Vector3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use spout_solver::averaging::{
    Averages, AveragingError, AveragingSpec, CHUNKS, Field, FieldAverages, MAX_CELLS, WallLayer,
};
use spout_solver::case::Dimension;
use spout_solver::dem::particles::Particles;
use spout_solver::gas::{GasConfig, GasSolver, Inlet, Top, Turbulence};

/// Counts the allocations made by the current thread (for the
/// allocation-free check; other tests run on other threads).
struct Counting;

thread_local! {
    static ALLOCATIONS: Cell<u64> = const { Cell::new(0) };
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        ALLOCATIONS.with(|a| a.set(a.get() + 1));
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        ALLOCATIONS.with(|a| a.set(a.get() + 1));
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

/// A 1 m × 0.5 m × 0.1 m bed on 4 × 2 cells of 0.25 m (exact in binary).
const W: f64 = 1.0;
const H: f64 = 0.5;
const D: f64 = 0.1;

fn spec(start: f64, nx: usize, ny: usize) -> AveragingSpec {
    AveragingSpec {
        start,
        cells: [nx, ny],
    }
}

fn accumulator(dimension: Dimension) -> FieldAverages {
    FieldAverages::new(spec(0.0, 4, 2), W, H, D, dimension).expect("valid grid")
}

/// Particles of glass (2500 kg/m³) at the given (x, y, radius, velocity).
fn particles(bodies: &[(f64, f64, f64, Vector3<f64>)]) -> Particles {
    let mut p = Particles::default();
    for &(x, y, r, v) in bodies {
        let mass = 2500.0 * 4.0 / 3.0 * PI * r.powi(3);
        p.push(0, r, mass, 0.4 * mass * r * r, Vector3::new(x, y, 0.5 * D));
        let last = p.len() - 1;
        p.velocity[last] = v;
    }
    p
}

fn close(a: f64, b: f64, tol: f64) -> bool {
    (a - b).abs() <= tol * b.abs().max(1e-300)
}

#[test]
fn bad_grids_are_refused_with_typed_errors() {
    let new = |s: AveragingSpec| FieldAverages::new(s, W, H, D, Dimension::Slab).map(|_| ());
    assert_eq!(
        new(spec(0.0, 0, 2)),
        Err(AveragingError::Cells { axis: "nx", got: 0 })
    );
    assert_eq!(
        new(spec(0.0, 4, MAX_CELLS + 1)),
        Err(AveragingError::Cells {
            axis: "ny",
            got: MAX_CELLS + 1
        })
    );
    assert!(new(spec(0.0, MAX_CELLS, 1)).is_ok());
    assert!(matches!(
        new(spec(f64::NAN, 4, 2)),
        Err(AveragingError::Start(s)) if s.is_nan()
    ));
    assert_eq!(
        new(spec(f64::INFINITY, 4, 2)),
        Err(AveragingError::Start(f64::INFINITY))
    );
    assert_eq!(
        FieldAverages::new(spec(0.0, 4, 2), W, -1.0, D, Dimension::Slab).map(|_| ()),
        Err(AveragingError::Geometry {
            field: "height",
            got: -1.0
        })
    );
    let message = new(spec(0.0, 0, 2)).unwrap_err().to_string();
    assert!(message.contains("averaging.cells.nx"), "{message}");
}

#[test]
fn constant_velocities_give_exactly_their_volume_weighted_means() {
    let mut acc = accumulator(Dimension::Slab);
    // Cell (0, 0): two sizes with different velocities; cell (3, 1): one.
    let (r1, r2, r3) = (0.01, 0.02, 0.015);
    let (v1, v2, v3) = (
        Vector3::new(1.0, -2.0, 0.0),
        Vector3::new(-0.5, 0.25, 0.0),
        Vector3::new(0.3, 0.4, 0.0),
    );
    let p = particles(&[(0.1, 0.1, r1, v1), (0.2, 0.2, r2, v2), (0.9, 0.4, r3, v3)]);
    for k in 0..5 {
        assert!(acc.add_sample(0.01 * k as f64, &p, None));
    }
    let a = acc.finish();
    assert_eq!(a.samples, 5);
    assert_eq!((a.nx, a.ny), (4, 2));
    assert_eq!(a.x, vec![0.125, 0.375, 0.625, 0.875]);
    assert_eq!(a.y, vec![0.125, 0.375]);
    assert_eq!((a.dx, a.dy), (0.25, 0.25));
    assert_eq!((a.first, a.end), (Some(0.0), Some(0.04)));
    let (w1, w2) = (r1.powi(3), r2.powi(3));
    let c = a.index(0, 0);
    let vx = (w1 * v1.x + w2 * v2.x) / (w1 + w2);
    let vy = (w1 * v1.y + w2 * v2.y) / (w1 + w2);
    let speed = (w1 * v1.norm() + w2 * v2.norm()) / (w1 + w2);
    assert!(close(a.particle_vx[c].unwrap(), vx, 1e-12));
    assert!(close(a.particle_vy[c].unwrap(), vy, 1e-12));
    assert!(close(a.particle_speed[c].unwrap(), speed, 1e-12));
    let c3 = a.index(3, 1);
    assert!(close(a.particle_vx[c3].unwrap(), 0.3, 1e-12));
    assert!(close(a.particle_vy[c3].unwrap(), 0.4, 1e-12));
    assert!(close(a.particle_speed[c3].unwrap(), 0.5, 1e-12));
    // No particle ever: no velocity, zero solids, serialized as null.
    let empty = a.index(1, 0);
    assert_eq!(a.particle_vx[empty], None);
    assert_eq!(a.particle_speed[empty], None);
    assert_eq!(a.solids_fraction[empty], 0.0);
    assert_eq!(a.gas_vx, None);
    let json = serde_json::to_value(&a).expect("serializes");
    assert!(json["particle_vx"][empty].is_null());
    assert!(json["gas_vx"].is_null());
    let back: Averages = serde_json::from_value(json).expect("deserializes");
    assert_eq!(back, a);
}

/// The wall layer takes the particles whose centres lie within `thickness`
/// of either face, and only those: here a front and a back particle (in,
/// at 0.5·r and D − 0.5·r), one in the middle and one just at the layer's
/// edge (z = thickness: out), all in one cell with different velocities.
#[test]
fn the_wall_layer_averages_only_the_particles_at_the_faces() {
    let r = 0.01;
    let layer = WallLayer {
        thickness: 2.0 * r,
        depth: D,
    };
    let bodies = [
        (0.5 * r, Vector3::new(1.0, 0.0, 0.0)),
        (D - 0.5 * r, Vector3::new(0.0, 3.0, 0.0)),
        (0.5 * D, Vector3::new(10.0, 0.0, 0.0)),
        (2.0 * r, Vector3::new(0.0, -20.0, 0.0)),
    ];
    let mut p = particles(&[]);
    for (z, v) in bodies {
        let mass = 2500.0 * 4.0 / 3.0 * PI * r.powi(3);
        p.push(0, r, mass, 0.4 * mass * r * r, Vector3::new(0.1, 0.1, z));
        let last = p.len() - 1;
        p.velocity[last] = v;
    }
    let mut all = accumulator(Dimension::Slab);
    let mut wall = FieldAverages::new(
        spec(0.0, 4, 2),
        W,
        H,
        2.0 * layer.thickness,
        Dimension::Slab,
    )
    .expect("valid grid");
    for k in 0..3 {
        all.add_sample(k as f64, &p, None);
        wall.add_sample_in(k as f64, &p, None, Some(&layer));
    }
    let (a, w) = (all.finish(), wall.finish());
    let c = a.index(0, 0);
    // Equal sizes: plain means over the particles taken.
    assert!(close(w.particle_speed[c].unwrap(), 2.0, 1e-12));
    assert!(close(w.particle_vx[c].unwrap(), 0.5, 1e-12));
    assert!(close(w.particle_vy[c].unwrap(), 1.5, 1e-12));
    assert!(close(a.particle_speed[c].unwrap(), 34.0 / 4.0, 1e-12));
    // Two particles in the layers' volume dx·dy·(2·thickness).
    let volume = 4.0 / 3.0 * PI * r.powi(3);
    assert!(close(
        w.solids_fraction[c],
        2.0 * volume / (0.25 * 0.25 * 4.0 * r),
        1e-12
    ));
    assert_eq!(w.samples, 3);
}

#[test]
fn velocities_varying_in_time_average_over_the_samples() {
    // One particle, speed 1, 2, 3 m/s along x: the mean is 2 m/s.
    let mut acc = accumulator(Dimension::Disk);
    for (k, u) in [1.0, 2.0, 3.0].into_iter().enumerate() {
        let p = particles(&[(0.6, 0.3, 0.01, Vector3::new(-u, 0.0, 0.0))]);
        acc.add_sample(k as f64, &p, None);
    }
    let a = acc.finish();
    let c = a.index(2, 1);
    assert!(close(a.particle_vx[c].unwrap(), -2.0, 1e-12));
    assert!(close(a.particle_speed[c].unwrap(), 2.0, 1e-12));
    assert_eq!(a.particle_vy[c], Some(0.0));
}

/// A square lattice of spacing `a` (m) over the whole bed, centres at
/// ((m + ½)a, (n + ½)a), radius `r`.
fn lattice(a: f64, r: f64) -> Particles {
    let (mx, my) = ((W / a).round() as usize, (H / a).round() as usize);
    let mut bodies = Vec::new();
    for n in 0..my {
        for m in 0..mx {
            let (x, y) = ((m as f64 + 0.5) * a, (n as f64 + 0.5) * a);
            bodies.push((x, y, r, Vector3::zeros()));
        }
    }
    particles(&bodies)
}

#[test]
fn solids_fraction_of_a_lattice_is_its_analytical_volume_fraction() {
    // 0.05 m lattice: 5 × 5 spheres in every 0.25 m cell.
    let (a, r) = (0.05, 0.02);
    let p = lattice(a, r);
    let mut slab = accumulator(Dimension::Slab);
    let mut disk = accumulator(Dimension::Disk);
    for k in 0..3 {
        slab.add_sample(k as f64, &p, None);
        disk.add_sample(k as f64, &p, None);
    }
    // One sphere per a × a × D prism; one disk per a × a square.
    let sphere = 4.0 / 3.0 * PI * r.powi(3) / (a * a * D);
    let circle = PI * r * r / (a * a);
    let (slab, disk) = (slab.finish(), disk.finish());
    for c in 0..8 {
        assert!(close(slab.solids_fraction[c], sphere, 1e-12), "{slab:?}");
        assert!(close(disk.solids_fraction[c], circle, 1e-12), "{disk:?}");
    }
    let porosity = slab.field(Field::Porosity);
    assert!(close(porosity[5].unwrap(), 1.0 - sphere, 1e-12));
}

#[test]
fn samples_before_start_are_ignored() {
    let mut acc = FieldAverages::new(spec(1.0, 4, 2), W, H, D, Dimension::Slab).unwrap();
    let early = particles(&[(0.1, 0.1, 0.01, Vector3::new(100.0, 0.0, 0.0))]);
    let late = particles(&[(0.1, 0.1, 0.01, Vector3::new(1.0, 0.0, 0.0))]);
    assert!(!acc.add_sample(0.5, &early, None));
    assert!(!acc.add_sample(0.999, &early, None));
    assert!(!acc.add_sample(f64::NAN, &early, None));
    assert!(acc.add_sample(1.0, &late, None));
    assert!(acc.add_sample(1.5, &late, None));
    let a = acc.finish();
    assert_eq!(a.samples, 2);
    assert_eq!((a.start, a.first, a.end), (1.0, Some(1.0), Some(1.5)));
    assert_eq!(a.particle_vx[0], Some(1.0));
    // Nothing at all: zero samples, no means, no halves.
    let none = FieldAverages::new(spec(1.0, 4, 2), W, H, D, Dimension::Slab)
        .unwrap()
        .finish();
    assert_eq!(none.samples, 0);
    assert_eq!((none.first, none.end), (None, None));
    assert!(none.particle_speed.iter().all(Option::is_none));
    assert!(none.convergence().is_none());
}

#[test]
fn particles_on_cell_faces_go_to_the_upper_cell() {
    let mut acc = accumulator(Dimension::Slab);
    let v = |u: f64| Vector3::new(u, 0.0, 0.0);
    let p = particles(&[
        (0.25, 0.1, 0.01, v(1.0)),  // face x = dx: cell (1, 0)
        (0.6, 0.25, 0.01, v(2.0)),  // face y = dy: cell (2, 1)
        (0.0, 0.0, 0.01, v(3.0)),   // corner: cell (0, 0)
        (W, H, 0.01, v(4.0)),       // far corner: cell (3, 1)
        (0.5, 0.6, 0.01, v(50.0)),  // above the top: left out
        (-0.1, 0.1, 0.01, v(50.0)), // outside: left out
    ]);
    acc.add_sample(0.0, &p, None);
    acc.add_sample(1.0, &p, None);
    let a = acc.finish();
    let vx = a.field(Field::ParticleVx);
    assert_eq!(vx[a.index(1, 0)], Some(1.0));
    assert_eq!(vx[a.index(2, 1)], Some(2.0));
    assert_eq!(vx[a.index(0, 0)], Some(3.0));
    assert_eq!(vx[a.index(3, 1)], Some(4.0));
    assert_eq!(vx.iter().filter(|v| v.is_some()).count(), 4);
    assert_eq!(a.outside, 4);
}

#[test]
fn the_solids_fraction_conserves_particle_volume() {
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    for dimension in [Dimension::Slab, Dimension::Disk] {
        let mut acc = FieldAverages::new(spec(0.0, 7, 13), W, H, D, dimension).unwrap();
        let mut total = 0.0;
        let samples = 40;
        for k in 0..samples {
            let bodies: Vec<_> = (0..300)
                .map(|_| {
                    let r = rng.gen_range(0.002..0.01);
                    let v = Vector3::new(rng.gen_range(-1.0..1.0), rng.gen_range(-1.0..1.0), 0.0);
                    (rng.gen_range(0.0..W), rng.gen_range(0.0..H), r, v)
                })
                .collect();
            let p = particles(&bodies);
            total += p
                .radius
                .iter()
                .map(|r| match dimension {
                    Dimension::Slab => 4.0 / 3.0 * PI * r.powi(3),
                    Dimension::Disk => PI * r * r,
                })
                .sum::<f64>();
            acc.add_sample(k as f64 * 0.01, &p, None);
        }
        let a = acc.finish();
        let held: f64 = a.solids_fraction.iter().sum::<f64>() * a.cell_measure();
        let per_sample = total / samples as f64;
        assert!(close(held, per_sample, 1e-12), "{held} vs {per_sample}");
        assert_eq!(a.outside, 0);
    }
}

fn gas(inlet: Inlet) -> GasSolver {
    GasSolver::new(&GasConfig {
        width: W,
        height: H,
        depth: D,
        nx: 8,
        ny: 4,
        density: 1.2,
        viscosity: 1.8e-5,
        gravity: [0.0, -9.81],
        inlet,
        top: Top::Outlet { pressure: 0.0 },
        dt: 0.05,
        turbulence: Turbulence::Laminar,
    })
    .expect("gas config is valid")
}

#[test]
fn gas_at_rest_averages_to_zero() {
    let gas = gas(Inlet::Closed);
    let mut acc = accumulator(Dimension::Slab);
    let p = particles(&[(0.1, 0.1, 0.01, Vector3::zeros())]);
    acc.add_sample(0.0, &p, Some(&gas));
    acc.add_sample(0.1, &p, None);
    acc.add_sample(0.2, &p, Some(&gas));
    let a = acc.finish();
    assert_eq!(a.gas_samples, 2);
    assert_eq!(a.gas_vx, Some(vec![0.0; 8]));
    assert_eq!(a.gas_vy, Some(vec![0.0; 8]));
}

#[test]
fn uniform_inflow_carries_its_superficial_velocity_through_every_row() {
    // On the gas solver's own grid a cell-centre v is the mean of the two
    // face values, so by continuity (ε = 1) every row's mean v is the inlet
    // velocity U, whatever the profile; the mean over samples too.
    let u = 0.3;
    let mut gas = gas(Inlet::Uniform { velocity: u });
    let mut acc = FieldAverages::new(spec(0.0, 8, 4), W, H, D, Dimension::Slab).unwrap();
    let p = Particles::default();
    for k in 0..3 {
        gas.step().expect("gas steps");
        acc.add_sample(k as f64, &p, Some(&gas));
    }
    let a = acc.finish();
    let (gvx, gvy) = (a.gas_vx.clone().unwrap(), a.gas_vy.clone().unwrap());
    for j in 0..4 {
        let row: f64 = (0..8).map(|i| gvy[a.index(i, j)]).sum::<f64>() / 8.0;
        assert!(close(row, u, 1e-6), "row {j}: mean v {row} m/s");
        let profile = a.profile_at_height(a.y[j], Field::GasVy).unwrap();
        assert_eq!(profile[3], Some(gvy[a.index(3, j)]));
    }
    // Symmetric about the centre line: u(x) = −u(W − x).
    for j in 0..4 {
        for i in 0..4 {
            let (l, r) = (gvx[a.index(i, j)], gvx[a.index(7 - i, j)]);
            assert!((l + r).abs() <= 1e-9 * u, "{l} {r}");
        }
    }
    assert!(a.particle_speed.iter().all(Option::is_none));
}

#[test]
fn profile_at_height_is_the_row_holding_y() {
    let mut acc = accumulator(Dimension::Slab);
    let p = particles(&[
        (0.1, 0.3, 0.01, Vector3::new(1.0, 0.0, 0.0)),
        (0.9, 0.3, 0.01, Vector3::new(0.0, 2.0, 0.0)),
    ]);
    acc.add_sample(0.0, &p, None);
    let a = acc.finish();
    let row = a.profile_at_height(0.3, Field::ParticleSpeed).unwrap();
    assert_eq!(row, vec![Some(1.0), None, None, Some(2.0)]);
    assert_eq!(a.profile_at_height(H, Field::ParticleSpeed), Some(row));
    assert_eq!(
        a.profile_at_height(0.0, Field::SolidsFraction),
        Some(vec![Some(0.0); 4])
    );
    assert_eq!(a.profile_at_height(H + 1e-9, Field::ParticleVx), None);
    assert_eq!(a.profile_at_height(-1e-9, Field::ParticleVx), None);
    assert_eq!(a.row_at(0.25), Some(1));
    assert_eq!(a.profile_at_height(0.1, Field::GasVx), Some(vec![None; 4]));
}

#[test]
fn halves_split_the_samples_in_two_and_measure_the_change() {
    // 16 samples: speed 1 m/s in the first 8, 2 m/s in the last 8.
    let mut acc = accumulator(Dimension::Slab);
    for k in 0..16 {
        let u = if k < 8 { 1.0 } else { 2.0 };
        let p = particles(&[(0.1, 0.1, 0.01, Vector3::new(u, 0.0, 0.0))]);
        acc.add_sample(k as f64, &p, None);
    }
    let a = acc.finish();
    let [first, second] = a.halves.clone().unwrap();
    assert_eq!((first.samples, second.samples), (8, 8));
    assert_eq!((first.time, second.time), ([0.0, 7.0], [8.0, 15.0]));
    assert_eq!(first.particle_speed[0], Some(1.0));
    assert_eq!(second.particle_speed[0], Some(2.0));
    let conv = a.convergence().unwrap();
    assert_eq!(conv.samples, [8, 8]);
    assert_eq!(conv.cells_compared, 1);
    // |1 − 2| / ((1 + 2)/2) = 2/3; the solids did not change.
    assert!(close(conv.speed.unwrap(), 2.0 / 3.0, 1e-12), "{conv:?}");
    assert_eq!(conv.solids_fraction, 0.0);
}

#[test]
fn running_averages_grow_from_the_start_of_the_window_to_the_whole_of_it() {
    // Speed k m/s at sample k = 1..=40 (several merges): the running mean
    // up to sample m is (m + 1)/2, and the last window is the whole one.
    let mut acc = accumulator(Dimension::Slab);
    for k in 1..=40u32 {
        let p = particles(&[(0.1, 0.1, 0.01, Vector3::new(k as f64, 0.0, 0.0))]);
        acc.add_sample(k as f64, &p, None);
    }
    let running = acc.running();
    assert!(running.len() >= CHUNKS / 2 && running.len() <= CHUNKS);
    let mut before = 0;
    for w in &running {
        assert_eq!(w.time[0], 1.0, "every window starts at the first sample");
        assert_eq!(w.time[1], w.samples as f64, "and ends at its last");
        assert!(w.samples > before);
        before = w.samples;
        let m = w.samples as f64;
        let v = w.particle_speed[0].expect("solids in the cell");
        assert!(close(v, 0.5 * (m + 1.0), 1e-12), "{m} samples: {v}");
        // One particle of r = 0.01 m in every sample of a 0.25 × 0.25 × 0.1 m cell.
        let fraction = 4.0 / 3.0 * PI * 1e-6 / (0.25 * 0.25 * D);
        assert!(close(w.solids_fraction[0], fraction, 1e-12));
        assert_eq!(w.particle_speed[1], None);
    }
    let all = acc.finish();
    let last = running.last().expect("windows");
    assert_eq!(last.samples, all.samples);
    assert!(close(
        last.particle_speed[0].unwrap(),
        all.particle_speed[0].unwrap(),
        1e-12
    ));
}

#[test]
fn halves_stay_balanced_over_many_merges_and_a_steady_bed_converges() {
    let p = lattice(0.05, 0.01);
    let mut acc = accumulator(Dimension::Slab);
    for n in 1..=1000u64 {
        acc.add_sample(n as f64, &p, None);
        let a = acc.finish();
        match &a.halves {
            None => assert_eq!(n, 1),
            Some([first, second]) => {
                assert_eq!(first.samples + second.samples, n);
                let imbalance = first.samples.abs_diff(second.samples);
                assert!(
                    imbalance as f64 <= (2.0 * n as f64 / CHUNKS as f64).max(1.0),
                    "{n} samples split {} + {}",
                    first.samples,
                    second.samples
                );
                assert_eq!(first.time[0], 1.0);
                assert_eq!(second.time[1], n as f64);
                assert_eq!(first.time[1] + 1.0, second.time[0]);
                let conv = a.convergence().unwrap();
                assert_eq!(conv.speed, Some(0.0));
                assert!(conv.solids_fraction < 1e-12);
            }
        }
    }
}

#[test]
fn adding_a_sample_allocates_nothing() {
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let bodies: Vec<_> = (0..500)
        .map(|_| {
            let v = Vector3::new(rng.gen_range(-1.0..1.0), 0.0, 0.0);
            (rng.gen_range(0.0..W), rng.gen_range(0.0..H), 0.005, v)
        })
        .collect();
    let p = particles(&bodies);
    let gas = gas(Inlet::Uniform { velocity: 0.1 });
    let mut acc = FieldAverages::new(spec(0.0, 20, 10), W, H, D, Dimension::Slab).unwrap();
    let before = ALLOCATIONS.with(Cell::get);
    // Enough samples for several chunk merges.
    for k in 0..200 {
        acc.add_sample(k as f64, &p, (k % 2 == 0).then_some(&gas));
    }
    let after = ALLOCATIONS.with(Cell::get);
    assert_eq!(after - before, 0, "add_sample allocated");
    assert_eq!(acc.samples(), 200);
}
