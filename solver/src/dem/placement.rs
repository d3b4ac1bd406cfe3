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

fn blocks(species: &[SpeciesProps], layout: InitialLayout) -> Vec<Block> {
    match layout {
        InitialLayout::Segregated => {
            let mut order: Vec<usize> = (0..species.len()).collect();
            // Heaviest particles first (bottom); ties keep the case's order.
            order.sort_by(|&a, &b| species[b].mass.total_cmp(&species[a].mass));
            order
                .into_iter()
                .map(|s| Block {
                    spacing: SPACING * species[s].diameter,
                    diameter: species[s].diameter,
                    members: vec![s as u8; species[s].count],
                })
                .collect()
        }
        InitialLayout::Mixed => {
            let d_max = species.iter().map(|s| s.diameter).fold(0.0, f64::max);
            let members = species
                .iter()
                .enumerate()
                .flat_map(|(i, s)| std::iter::repeat_n(i as u8, s.count))
                .collect();
            vec![Block {
                spacing: SPACING * d_max,
                diameter: d_max,
                members,
            }]
        }
    }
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
    let odd = layer % 2 == 1;
    let count = |extent: f64| -> usize {
        let n = ((extent / spacing).floor() as usize).max(1);
        if odd && n > 1 { n - 1 } else { n }
    };
    let nx = count(width);
    let x0 = 0.5 * (width - nx as f64 * spacing) + 0.5 * spacing;
    let (nz, z0) = match dim {
        Dimension::Slab => {
            let nz = count(depth);
            (nz, 0.5 * (depth - nz as f64 * spacing) + 0.5 * spacing)
        }
        Dimension::Disk => (1, 0.0),
    };
    let mut sites = Vec::with_capacity(nx * nz);
    for iz in 0..nz {
        for ix in 0..nx {
            sites.push((x0 + ix as f64 * spacing, z0 + iz as f64 * spacing));
        }
    }
    sites
}

/// Number of lattice layers `count` particles need.
fn layers_needed(count: usize, spacing: f64, dim: Dimension, width: f64, depth: f64) -> usize {
    let mut left = count;
    let mut layers = 0;
    while left > 0 {
        left = left.saturating_sub(layer_sites(layers, spacing, dim, width, depth).len());
        layers += 1;
    }
    layers
}

/// Checks that the lattice fits in the bed: `Err((needed height, bed height))` if not.
pub fn capacity(
    species: &[SpeciesProps],
    layout: InitialLayout,
    dim: Dimension,
    width: f64,
    height: f64,
    depth: f64,
) -> Result<(), (f64, f64)> {
    let mut y = 0.0;
    for b in blocks(species, layout) {
        let layers = layers_needed(b.members.len(), b.spacing, dim, width, depth);
        y += layers as f64 * b.spacing;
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
