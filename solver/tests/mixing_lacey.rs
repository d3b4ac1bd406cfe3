//! Lacey index of layouts built directly (issue 4, test 1).

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use spout_solver::case::MixingFraction;
use spout_solver::mixing::{Region, lacey_index};

const W: f64 = 0.15;
const H: f64 = 0.3;
const D: f64 = 0.002;

/// `n` particle centres drawn uniformly in the bed [r, W − r] × [r, H − r];
/// `jetsam(y, rng)` decides the species from the height.
fn layout(
    n: usize,
    seed: u64,
    mut jetsam: impl FnMut(f64, &mut ChaCha8Rng) -> bool,
) -> (Vec<[f64; 2]>, Vec<bool>) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let r = 0.5 * D;
    let mut pos = Vec::with_capacity(n);
    let mut jet = Vec::with_capacity(n);
    for _ in 0..n {
        let x = rng.gen_range(r..W - r);
        let y = rng.gen_range(r..H - r);
        pos.push([x, y]);
        jet.push(jetsam(y, &mut rng));
    }
    (pos, jet)
}

fn region_of(pos: &[[f64; 2]]) -> Region {
    let ys: Vec<f64> = pos.iter().map(|p| p[1]).collect();
    Region::of_bed(W, &ys, &vec![0.5 * D; pos.len()]).expect("particles")
}

fn index(pos: &[[f64; 2]], jet: &[bool], fraction: MixingFraction) -> f64 {
    let d = vec![D; pos.len()];
    lacey_index(pos, jet, &d, region_of(pos), [6, 10], 10, fraction)
        .expect("valid input")
        .value
        .expect("defined")
}

#[test]
fn a_perfectly_segregated_layout_has_an_index_near_zero() {
    // Jetsam below half the bed height, flotsam above.
    let (pos, jet) = layout(10_000, 1, |y, _| y < 0.5 * H);
    let m = index(&pos, &jet, MixingFraction::Number);
    assert!(m.abs() < 0.05, "segregated M = {m}");
    let m = index(&pos, &jet, MixingFraction::Volume);
    assert!(m.abs() < 0.05, "segregated M (volume) = {m}");
}

#[test]
fn a_random_layout_of_10000_particles_has_an_index_near_one() {
    let (pos, jet) = layout(10_000, 2, |_, rng| rng.gen_bool(0.5));
    let m = index(&pos, &jet, MixingFraction::Number);
    assert!((m - 1.0).abs() < 0.05, "random M = {m}");
    // An unequal mixture (30% jetsam) is random too.
    let (pos, jet) = layout(10_000, 3, |_, rng| rng.gen_bool(0.3));
    let m = index(&pos, &jet, MixingFraction::Number);
    assert!((m - 1.0).abs() < 0.05, "random 30% M = {m}");
}

#[test]
fn a_half_mixed_layout_lies_between_and_the_parts_are_reported() {
    // Bottom half random, top half flotsam only: neither 0 nor 1.
    let (pos, jet) = layout(10_000, 4, |y, rng| y < 0.5 * H && rng.gen_bool(0.5));
    let d = vec![D; pos.len()];
    let l = lacey_index(
        &pos,
        &jet,
        &d,
        region_of(&pos),
        [6, 10],
        10,
        MixingFraction::Number,
    )
    .expect("valid input");
    let m = l.value.expect("defined");
    // p = 1/4; cells hold fraction 1/2 (bottom) or 0 (top): σ² = 1/16,
    // σ0² = 3/16, so M ≈ (3/16 − 1/16)/(3/16) = 2/3.
    assert!((m - 2.0 / 3.0).abs() < 0.05, "half-mixed M = {m}");
    assert_eq!(l.cells_total, 60);
    assert_eq!(l.cells_used, 60);
    assert_eq!(l.particles_used, 10_000);
    assert!((l.jetsam_fraction - 0.25).abs() < 0.02, "{l:?}");
    assert!((l.mean_per_cell - 10_000.0 / 60.0).abs() < 1e-9);
}

#[test]
fn sparse_cells_are_not_counted_and_a_single_species_has_no_index() {
    let (pos, jet) = layout(600, 5, |_, rng| rng.gen_bool(0.5));
    let d = vec![D; pos.len()];
    let region = region_of(&pos);
    // ~10 particles per cell: a threshold of 30 leaves no cell.
    let l = lacey_index(&pos, &jet, &d, region, [6, 10], 30, MixingFraction::Number)
        .expect("valid input");
    assert_eq!(l.cells_used, 0);
    assert_eq!(l.value, None);
    let l = lacey_index(&pos, &jet, &d, region, [6, 10], 8, MixingFraction::Number)
        .expect("valid input");
    assert!(l.cells_used > 0 && l.cells_used < 60, "{l:?}");
    let none = vec![false; pos.len()];
    let l = lacey_index(&pos, &none, &d, region, [6, 10], 2, MixingFraction::Number)
        .expect("valid input");
    assert_eq!(l.value, None, "one species: no index");
    assert!(
        lacey_index(
            &pos,
            &jet[1..],
            &d,
            region,
            [6, 10],
            2,
            MixingFraction::Number
        )
        .is_err()
    );
}

#[test]
fn the_volume_fraction_weights_big_particles_by_their_volume() {
    // Two cells side by side: left holds 10 big jetsam (d = 2D) and 10 small
    // flotsam; right the same. By number every cell is 50% jetsam; by volume
    // 8/9. Both cells are alike, so σ² = 0 in both measures; p differs.
    let mut pos = Vec::new();
    let mut jet = Vec::new();
    let mut d = Vec::new();
    for cell in 0..2 {
        for k in 0..20 {
            pos.push([0.25 + 0.5 * cell as f64, 0.01 + 0.04 * k as f64]);
            jet.push(k % 2 == 0);
            d.push(if k % 2 == 0 { 2.0 * D } else { D });
        }
    }
    let region = Region {
        x_min: 0.0,
        x_max: 1.0,
        y_min: 0.0,
        y_max: 1.0,
    };
    let n = lacey_index(&pos, &jet, &d, region, [2, 1], 10, MixingFraction::Number).expect("ok");
    let v = lacey_index(&pos, &jet, &d, region, [2, 1], 10, MixingFraction::Volume).expect("ok");
    assert!((n.jetsam_fraction - 0.5).abs() < 1e-12);
    assert!((v.jetsam_fraction - 8.0 / 9.0).abs() < 1e-12);
    assert!(n.variance.abs() < 1e-15 && v.variance.abs() < 1e-15);
    // Segregate by cell: left all jetsam, right all flotsam.
    let jet: Vec<bool> = (0..40).map(|i| i < 20).collect();
    let m = lacey_index(&pos, &jet, &d, region, [2, 1], 10, MixingFraction::Volume).expect("ok");
    assert!(m.value.expect("defined").abs() < 1e-12, "{m:?}");
}

#[test]
fn the_region_spans_the_bed_width_and_reaches_the_highest_particle_top() {
    let ys = [0.001, 0.004, 0.0125, 0.003];
    let radii = [0.001, 0.001, 0.0015, 0.001];
    let r = Region::of_bed(0.15, &ys, &radii).expect("particles");
    assert_eq!((r.x_min, r.x_max, r.y_min), (0.0, 0.15, 0.0));
    assert!((r.y_max - 0.014).abs() < 1e-15, "{r:?}");
    assert!(Region::of_bed(0.15, &[], &[]).is_none());
}
