//! Mixing analysis: the Lacey index, its equilibrium fit and the mixing
//! correlation. Work in progress (issue 4).
