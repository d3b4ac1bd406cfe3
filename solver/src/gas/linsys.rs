//! Five-point sparse systems on a rectangular block of unknowns, and the
//! faer solvers behind them: Jacobi-preconditioned BiCGSTAB (van der Vorst
//! 1992) warm-started from the last time step for the transport equations,
//! with sparse LU as the fallback, and sparse Cholesky for the pressure. The
//! sparsity pattern, its symbolic factorisations and the scratch memory are
//! built once; each step only rewrites the values.

use faer::dyn_stack::{MemBuffer, MemStack};
use faer::matrix_free::bicgstab::{BicgParams, bicgstab, bicgstab_scratch};
use faer::matrix_free::{IdentityPrecond, InitialGuessStatus};
use faer::sparse::linalg::cholesky::{
    LltRef, SymbolicCholesky, SymmetricOrdering, factorize_symbolic_cholesky,
};
use faer::sparse::linalg::lu::{NumericLu, SymbolicLu, factorize_symbolic_lu};
use faer::sparse::{SparseColMat, Triplet};
use faer::{Conj, MatMut, MatRef, Par, Side};

/// Slot of a neighbour in [`Stencil::pos`].
pub(crate) const P: usize = 0;
pub(crate) const W: usize = 1;
pub(crate) const E: usize = 2;
pub(crate) const S: usize = 3;
pub(crate) const N: usize = 4;
const NONE: usize = usize::MAX;

/// A five-point matrix over `ni × nj` unknowns (`k = j·ni + i`).
pub(crate) struct Stencil {
    pub mat: SparseColMat<usize, f64>,
    /// For each row, the value index of its P, W, E, S, N entries.
    pos: Vec<[usize; 5]>,
}

impl Stencil {
    pub fn new(ni: usize, nj: usize) -> Result<Self, String> {
        let n = ni * nj;
        let mut trips = Vec::with_capacity(5 * n);
        for j in 0..nj {
            for i in 0..ni {
                let k = j * ni + i;
                let mut push = |c: usize| {
                    trips.push(Triplet {
                        row: k,
                        col: c,
                        val: 1.0,
                    })
                };
                push(k);
                if i > 0 {
                    push(k - 1);
                }
                if i + 1 < ni {
                    push(k + 1);
                }
                if j > 0 {
                    push(k - ni);
                }
                if j + 1 < nj {
                    push(k + ni);
                }
            }
        }
        let mat = SparseColMat::<usize, f64>::try_new_from_triplets(n, n, &trips)
            .map_err(|e| format!("sparse pattern: {e:?}"))?;
        let find = |r: usize, c: usize| -> usize {
            let sym = mat.symbolic();
            let (a, b) = (sym.col_ptr()[c], sym.col_ptr()[c + 1]);
            (a..b)
                .find(|&q| sym.row_idx()[q] == r)
                .expect("entry in pattern")
        };
        let mut pos = vec![[NONE; 5]; n];
        for j in 0..nj {
            for i in 0..ni {
                let k = j * ni + i;
                pos[k][P] = find(k, k);
                if i > 0 {
                    pos[k][W] = find(k, k - 1);
                }
                if i + 1 < ni {
                    pos[k][E] = find(k, k + 1);
                }
                if j > 0 {
                    pos[k][S] = find(k, k - ni);
                }
                if j + 1 < nj {
                    pos[k][N] = find(k, k + ni);
                }
            }
        }
        Ok(Stencil { mat, pos })
    }

    /// Writes row `k`: `a[P]·x_k − Σ a[nb]·x_nb`; neighbours outside the
    /// block must have been folded into the right-hand side (their `a` is
    /// ignored).
    #[inline]
    pub fn set_row(&mut self, k: usize, a: [f64; 5]) {
        let pos = self.pos[k];
        let val = self.mat.val_mut();
        val[pos[P]] = a[P];
        for s in [W, E, S, N] {
            if pos[s] != NONE {
                val[pos[s]] = -a[s];
            }
        }
    }

    /// The diagonal entry of row `k`.
    #[inline]
    pub fn diagonal(&self, k: usize) -> f64 {
        self.mat.val()[self.pos[k][P]]
    }
}

/// Relative residual ‖b − A x‖ / ‖b‖ at which BiCGSTAB stops, −. Far below
/// the discretisation error, and far below the 1e-3 … 1e-4 relative changes
/// a time step makes in a field.
pub(crate) const TRANSPORT_TOLERANCE: f64 = 1e-10;
/// BiCGSTAB iterations before the direct solver takes over.
const TRANSPORT_MAX_ITERS: usize = 200;

/// A transport equation's (momentum, k, ε) linear solver: BiCGSTAB with a
/// Jacobi preconditioner, started from the caller's guess (the field of the
/// last step). The implicit transport matrices are diagonally dominant, so it
/// converges in a few iterations where a numeric LU refactorisation of the
/// banded matrix was ~90% of a gas step. If it does not converge within
/// [`TRANSPORT_MAX_ITERS`], sparse LU (faer, COLAMD ordering, the symbolic
/// factorisation built once) solves the system directly.
pub(crate) struct TransportSolver {
    symbolic: SymbolicLu<usize>,
    numeric: NumericLu<usize, f64>,
    buf: MemBuffer,
    /// 1/diagonal of the current matrix (the preconditioner).
    inv_diag: Vec<f64>,
    /// The iterate.
    x: Vec<f64>,
    krylov: MemBuffer,
    /// Iterative solves, their iterations in all, and LU fallbacks.
    pub solves: u64,
    pub iterations: u64,
    pub fallbacks: u64,
}

impl TransportSolver {
    pub fn new(st: &Stencil) -> Result<Self, String> {
        let symbolic = factorize_symbolic_lu(st.mat.symbolic(), Default::default())
            .map_err(|e| format!("symbolic LU: {e:?}"))?;
        let req = symbolic
            .factorize_numeric_lu_scratch::<f64>(Par::Seq, Default::default())
            .or(symbolic.solve_in_place_scratch::<f64>(1, Par::Seq));
        let n = st.mat.nrows();
        let inv_diag = vec![1.0; n];
        let krylov = MemBuffer::new(bicgstab_scratch(
            faer::col::ColRef::from_slice(&inv_diag).as_diagonal(),
            IdentityPrecond { dim: n },
            st.mat.as_ref(),
            1,
            Par::Seq,
        ));
        Ok(TransportSolver {
            symbolic,
            numeric: NumericLu::new(),
            buf: MemBuffer::new(req),
            inv_diag,
            x: vec![0.0; n],
            krylov,
            solves: 0,
            iterations: 0,
            fallbacks: 0,
        })
    }

    /// The initial guess of the next [`TransportSolver::solve`], to be filled by the
    /// caller (the field of the last step).
    pub fn guess_mut(&mut self) -> &mut [f64] {
        &mut self.x
    }

    /// Solves `st.mat · x = rhs` from the guess in [`TransportSolver::guess_mut`]
    /// and overwrites `rhs` with the solution (BiCGSTAB; LU if that fails).
    pub fn solve(&mut self, st: &Stencil, rhs: &mut [f64]) -> Result<(), String> {
        let n = rhs.len();
        for (k, d) in self.inv_diag.iter_mut().enumerate() {
            *d = 1.0 / st.diagonal(k);
        }
        // A non-finite value would make the stopping test NaN (200 useless
        // iterations): such a system goes to the direct solver, as before.
        let finite = |v: &[f64]| v.iter().all(|x| x.is_finite());
        if !(finite(rhs) && finite(&self.inv_diag) && finite(&self.x)) {
            self.solves += 1;
            self.fallbacks += 1;
            return self.factor_solve(st, rhs);
        }
        let params = BicgParams {
            initial_guess: InitialGuessStatus::MaybeNonZero,
            abs_tolerance: 0.0,
            rel_tolerance: TRANSPORT_TOLERANCE,
            max_iters: TRANSPORT_MAX_ITERS,
            ..Default::default()
        };
        let outcome = bicgstab(
            MatMut::from_column_major_slice_mut(&mut self.x, n, 1),
            faer::col::ColRef::from_slice(&self.inv_diag).as_diagonal(),
            IdentityPrecond { dim: n },
            st.mat.as_ref(),
            MatRef::from_column_major_slice(rhs, n, 1),
            params,
            |_| {},
            Par::Seq,
            MemStack::new(&mut self.krylov),
        );
        self.solves += 1;
        match outcome {
            Ok(info) if self.x.iter().all(|v| v.is_finite()) => {
                self.iterations += info.iter_count as u64;
                rhs.copy_from_slice(&self.x);
                Ok(())
            }
            _ => {
                self.fallbacks += 1;
                self.factor_solve(st, rhs)
            }
        }
    }

    /// Factors `st.mat` and overwrites `rhs` with the solution.
    pub fn factor_solve(&mut self, st: &Stencil, rhs: &mut [f64]) -> Result<(), String> {
        let lu = self
            .symbolic
            .factorize_numeric_lu(
                &mut self.numeric,
                st.mat.as_ref(),
                Par::Seq,
                MemStack::new(&mut self.buf),
                Default::default(),
            )
            .map_err(|e| format!("numeric LU: {e:?}"))?;
        let n = rhs.len();
        lu.solve_in_place_with_conj(
            Conj::No,
            MatMut::from_column_major_slice_mut(rhs, n, 1),
            Par::Seq,
            MemStack::new(&mut self.buf),
        );
        Ok(())
    }
}

/// Sparse Cholesky `L·Lᵀ` (faer, AMD ordering) of a symmetric positive
/// definite matrix; refactored only when its values change.
pub(crate) struct LltSolver {
    symbolic: SymbolicCholesky<usize>,
    l_values: Vec<f64>,
    /// The matrix values of the current factorisation.
    factored: Vec<f64>,
    buf: MemBuffer,
    /// Numeric factorisations done so far.
    pub factorizations: u64,
}

impl LltSolver {
    pub fn new(st: &Stencil) -> Result<Self, String> {
        let symbolic = factorize_symbolic_cholesky(
            st.mat.symbolic(),
            Side::Lower,
            SymmetricOrdering::Amd,
            Default::default(),
        )
        .map_err(|e| format!("symbolic Cholesky: {e:?}"))?;
        let req = symbolic
            .factorize_numeric_llt_scratch::<f64>(Par::Seq, Default::default())
            .or(symbolic.solve_in_place_scratch::<f64>(1, Par::Seq));
        Ok(LltSolver {
            l_values: vec![0.0; symbolic.len_val()],
            symbolic,
            factored: Vec::new(),
            buf: MemBuffer::new(req),
            factorizations: 0,
        })
    }

    /// Refactors `st.mat` if its values differ from the last factorisation.
    pub fn refactor_if_changed(&mut self, st: &Stencil) -> Result<(), String> {
        let vals = st.mat.val();
        if self.factored.as_slice() == vals {
            return Ok(());
        }
        self.symbolic
            .factorize_numeric_llt(
                &mut self.l_values,
                st.mat.as_ref(),
                Side::Lower,
                Default::default(),
                Par::Seq,
                MemStack::new(&mut self.buf),
                Default::default(),
            )
            .map_err(|e| format!("numeric Cholesky: {e:?}"))?;
        self.factored.clear();
        self.factored.extend_from_slice(vals);
        self.factorizations += 1;
        Ok(())
    }

    /// Overwrites `rhs` with the solution.
    pub fn solve(&mut self, rhs: &mut [f64]) {
        let n = rhs.len();
        LltRef::new(&self.symbolic, &self.l_values).solve_in_place_with_conj(
            Conj::No,
            MatMut::from_column_major_slice_mut(rhs, n, 1),
            Par::Seq,
            MemStack::new(&mut self.buf),
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A diagonally dominant, non-symmetric five-point system like an
    /// implicit transport step (a_P = Σ a_nb + a large transient term, the
    /// convection making W/E and S/N unequal).
    fn system(ni: usize, nj: usize) -> (Stencil, Vec<f64>) {
        let mut st = Stencil::new(ni, nj).expect("pattern");
        let rhs = (0..ni * nj)
            .map(|k| (k as f64 * 0.37).sin() + 1.0)
            .collect();
        for k in 0..ni * nj {
            let (i, j) = (k % ni, k / ni);
            let w = if i > 0 {
                1.0 + 0.3 * (k % 3) as f64
            } else {
                0.0
            };
            let e = if i + 1 < ni { 0.4 } else { 0.0 };
            let so = if j > 0 { 0.9 } else { 0.0 };
            let n = if j + 1 < nj {
                0.2 + 0.1 * (k % 5) as f64
            } else {
                0.0
            };
            st.set_row(k, [w + e + so + n + 2.0, w, e, so, n]);
        }
        (st, rhs)
    }

    #[test]
    fn bicgstab_agrees_with_lu_and_falls_back_on_non_finite_input() {
        let (st, rhs) = system(12, 9);
        let mut direct = rhs.clone();
        TransportSolver::new(&st)
            .expect("solver")
            .factor_solve(&st, &mut direct)
            .expect("LU");
        let mut solver = TransportSolver::new(&st).expect("solver");
        solver.guess_mut().fill(0.0);
        let mut iterative = rhs.clone();
        solver.solve(&st, &mut iterative).expect("BiCGSTAB");
        let scale = direct.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        for (a, b) in iterative.iter().zip(&direct) {
            assert!((a - b).abs() <= 1e-8 * scale, "{a} vs {b}");
        }
        assert_eq!((solver.solves, solver.fallbacks), (1, 0));
        assert!(solver.iterations > 0);

        // A NaN guess goes straight to the direct solver, which still solves.
        solver.guess_mut().fill(f64::NAN);
        let mut again = rhs.clone();
        solver.solve(&st, &mut again).expect("LU fallback");
        assert_eq!(solver.fallbacks, 1);
        for (a, b) in again.iter().zip(&direct) {
            assert_eq!(a, b);
        }
    }
}
