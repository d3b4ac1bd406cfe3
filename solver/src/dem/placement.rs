//! Initial bed: particles on a jittered lattice (seeded RNG), never overlapping.
//!
//! Segregated layouts fill the bed species by species, heaviest particle mass
//! first (the jetsam at the bottom), each species on its own lattice of
//! spacing 1.05 d. Mixed layouts use one lattice of spacing 1.05 d_max and draw
//! the species of every site at random (exact counts). Each centre is jittered
//! by at most (s − d)/2 per axis, so neighbours never overlap.

use nalgebra::Vector3;
use rand::Rng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;

use crate::case::{Dimension, InitialLayout};
use crate::dem::particles::Particles;
use crate::scene::SpeciesProps;

/// Lattice spacing relative to the diameter it is built for.
const SPACING: f64 = 1.05;

/// One block of lattice layers filled with a list of species indices.
struct Block {
    spacing: f64,
    diameter: f64,
    members: Vec<u8>,
}

/// The blocks of layers, bottom first, each as its diameter (m) and the
/// species it holds: one block per species for a segregated bed (heaviest
/// particle mass first, the jetsam at the bottom; ties keep the case's
/// order), one block of every species at d_max for a mixed one.
fn block_species(species: &[SpeciesProps], layout: InitialLayout) -> Vec<(f64, Vec<usize>)> {
    match layout {
        InitialLayout::Segregated => {
            let mut order: Vec<usize> = (0..species.len()).collect();
            order.sort_by(|&a, &b| species[b].mass.total_cmp(&species[a].mass));
            order
                .into_iter()
                .map(|s| (species[s].diameter, vec![s]))
                .collect()
        }
        InitialLayout::Mixed => {
            let d_max = species.iter().map(|s| s.diameter).fold(0.0, f64::max);
            vec![(d_max, (0..species.len()).collect())]
        }
    }
}

fn blocks(species: &[SpeciesProps], layout: InitialLayout) -> Vec<Block> {
    block_species(species, layout)
        .into_iter()
        .map(|(diameter, members)| Block {
            spacing: SPACING * diameter,
            diameter,
            members: members
                .into_iter()
                .flat_map(|i| std::iter::repeat_n(i as u8, species[i].count))
                .collect(),
        })
        .collect()
}

/// Site centres (x, z) of lattice layer `layer`. Odd layers are shifted by
/// half a spacing (and hold one site fewer per axis), so every particle starts
/// above a hollow of the layer below and the bed collapses at once instead of
/// standing as a metastable cubic stack.
fn layer_sites(
    layer: usize,
    spacing: f64,
    dim: Dimension,
    width: f64,
    depth: f64,
) -> Vec<(f64, f64)> {
    let [nx, nz] = layer_shape(layer, spacing, dim, width, depth);
    let x0 = 0.5 * (width - nx as f64 * spacing) + 0.5 * spacing;
    let z0 = match dim {
        Dimension::Slab => 0.5 * (depth - nz as f64 * spacing) + 0.5 * spacing,
        Dimension::Disk => 0.0,
    };
    let mut sites = Vec::with_capacity(nx * nz);
    for iz in 0..nz {
        for ix in 0..nx {
            sites.push((x0 + ix as f64 * spacing, z0 + iz as f64 * spacing));
        }
    }
    sites
}

/// Sites across x and z of lattice layer `layer` (the layout of
/// [`layer_sites`], without building it).
fn layer_shape(layer: usize, spacing: f64, dim: Dimension, width: f64, depth: f64) -> [usize; 2] {
    let odd = layer % 2 == 1;
    let count = |extent: f64| -> usize {
        let n = ((extent / spacing).floor() as usize).max(1);
        if odd && n > 1 { n - 1 } else { n }
    };
    match dim {
        Dimension::Slab => [count(width), count(depth)],
        Dimension::Disk => [count(width), 1],
    }
}

/// Sites of lattice layer `layer` (saturating), from [`layer_shape`].
fn layer_site_count(layer: usize, spacing: f64, dim: Dimension, width: f64, depth: f64) -> usize {
    let [nx, nz] = layer_shape(layer, spacing, dim, width, depth);
    nx.saturating_mul(nz)
}

/// Number of lattice layers `count` particles need: whole pairs of an even
/// and an odd layer, then one or two layers for the rest.
fn layers_needed(count: usize, spacing: f64, dim: Dimension, width: f64, depth: f64) -> usize {
    let sites = |layer| layer_site_count(layer, spacing, dim, width, depth);
    let (even, odd) = (sites(0), sites(1));
    let pair = even.saturating_add(odd);
    let rest = match count % pair {
        0 => 0,
        r if r <= even => 1,
        _ => 2,
    };
    (count / pair).saturating_mul(2).saturating_add(rest)
}

/// Spacing (m) and particle count of each block of layers, bottom first.
fn block_sizes(species: &[SpeciesProps], layout: InitialLayout) -> Vec<(f64, usize)> {
    block_species(species, layout)
        .into_iter()
        .map(|(diameter, members)| {
            let count = members
                .iter()
                .fold(0usize, |n, &i| n.saturating_add(species[i].count));
            (SPACING * diameter, count)
        })
        .collect()
}

/// Sites of the largest lattice layer the initial bed would lay (the
/// bottom layer of the block with the finest spacing), −, from
/// [`layer_shape`] without building the layer; saturating, so a bed of any
/// size gives a finite answer.
pub fn largest_layer_sites(
    species: &[SpeciesProps],
    layout: InitialLayout,
    dim: Dimension,
    width: f64,
    depth: f64,
) -> f64 {
    block_sizes(species, layout)
        .into_iter()
        .map(|(spacing, _)| layer_site_count(0, spacing, dim, width, depth) as f64)
        .fold(0.0, f64::max)
}

/// Checks that the lattice fits in the bed: `Err((needed height, bed height))`
/// (m) if not. Builds no lattice: the cost does not grow with the counts.
pub fn capacity(
    species: &[SpeciesProps],
    layout: InitialLayout,
    dim: Dimension,
    width: f64,
    height: f64,
    depth: f64,
) -> Result<(), (f64, f64)> {
    let mut y = 0.0;
    for (spacing, count) in block_sizes(species, layout) {
        let layers = layers_needed(count, spacing, dim, width, depth);
        y += layers as f64 * spacing;
    }
    if y <= height {
        Ok(())
    } else {
        Err((y, height))
    }
}

/// Places every particle of `species` at rest in the bed.
pub fn place(
    species: &[SpeciesProps],
    layout: InitialLayout,
    dim: Dimension,
    width: f64,
    depth: f64,
    rng: &mut ChaCha8Rng,
) -> Particles {
    let mut particles = Particles::default();
    let mut y_base = 0.0;
    for mut block in blocks(species, layout) {
        if layout == InitialLayout::Mixed {
            block.members.shuffle(rng);
        }
        let s = block.spacing;
        let jitter_max = 0.5 * (s - block.diameter);
        let layers = layers_needed(block.members.len(), s, dim, width, depth);
        let mut next = 0;
        for layer in 0..layers {
            let mut sites = layer_sites(layer, s, dim, width, depth);
            let remaining = block.members.len() - next;
            if remaining < sites.len() {
                // A partial top layer: spread its particles over random sites.
                sites.shuffle(rng);
                sites.truncate(remaining);
                sites.sort_by(|a, b| {
                    (a.1, a.0)
                        .partial_cmp(&(b.1, b.0))
                        .unwrap_or(std::cmp::Ordering::Equal)
                });
            }
            for (sx, sz) in sites {
                let sp = block.members[next] as usize;
                next += 1;
                let r = 0.5 * species[sp].diameter;
                // Jitter within the site; smaller particles have more room.
                let room = jitter_max + 0.5 * (block.diameter - species[sp].diameter);
                let mut jitter = || rng.gen_range(-room..=room);
                let x = sx + jitter();
                let y = y_base + 0.5 * s + layer as f64 * s + jitter();
                let z = match dim {
                    Dimension::Slab => sz + jitter(),
                    Dimension::Disk => 0.0,
                };
                let sp_props = &species[sp];
                particles.push(
                    sp as u8,
                    r,
                    sp_props.mass,
                    sp_props.inertia,
                    Vector3::new(x, y.max(r), z),
                );
            }
        }
        y_base += layers as f64 * s;
    }
    particles
}

#[cfg(test)]
mod tests {
    use super::*;

    fn species(diameter: f64, count: usize) -> SpeciesProps {
        SpeciesProps {
            name: format!("d{diameter}"),
            diameter,
            density: 2500.0,
            count,
            mass: 1.0,
            inertia: 1.0,
        }
    }

    /// The closed form counts the layers the lattice itself lays: filling
    /// layer after layer (`layer_sites`) needs the same number, in both
    /// models and for counts that end on, just past and within a layer.
    #[test]
    fn layers_needed_is_the_count_of_built_layers() {
        for dim in [Dimension::Slab, Dimension::Disk] {
            for (width, depth, spacing) in [(0.15, 0.015, 2.1e-3), (0.01, 0.0021, 2.1e-3)] {
                for count in [0, 1, 7, 70, 71, 139, 140, 141, 1000, 12345] {
                    let (mut left, mut built): (usize, usize) = (count, 0);
                    while left > 0 {
                        left = left
                            .saturating_sub(layer_sites(built, spacing, dim, width, depth).len());
                        built += 1;
                    }
                    assert_eq!(
                        layers_needed(count, spacing, dim, width, depth),
                        built,
                        "{dim:?} {width} × {depth} m, {count} particles"
                    );
                }
            }
        }
    }

    /// A count no machine could hold is refused by arithmetic alone: no
    /// list of its members or of its layers' sites is built.
    #[test]
    fn capacity_of_a_huge_count_builds_nothing() {
        let s = [species(2e-3, usize::MAX / 2), species(1e-3, usize::MAX / 2)];
        for layout in [InitialLayout::Segregated, InitialLayout::Mixed] {
            let got = capacity(&s, layout, Dimension::Slab, 0.1, 0.5, 0.01);
            let (needed, height) = got.expect_err("cannot fit");
            assert!(needed > 1e10 && height == 0.5, "{needed} {height}");
        }
        let sites = largest_layer_sites(&s, InitialLayout::Segregated, Dimension::Slab, 1e4, 1e4);
        assert!(
            (sites / (1e7f64 / 1.05).floor().powi(2) - 1.0).abs() < 1e-12,
            "{sites}"
        );
    }
}
