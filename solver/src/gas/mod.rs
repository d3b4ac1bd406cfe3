//! The gas phase: 2D volume-averaged Navier–Stokes over the slab on a
//! staggered (MAC) grid. Work in progress (issue 3); not yet coupled to the
//! particles, and `physics.gas: true` is still rejected by validation.
