//! Small dense helpers on top of `faer`: spectral radius and norm, symmetry,
//! PBH controllability and stabilizability tests, conversions.
//!
//! All routines run single-threaded (`Par::Seq`): the online experiment
//! parallelises across seeds instead, which scales better at `n = 20`.

use crate::error::{LqrError, Result};
use faer::linalg::matmul::matmul;
use faer::{Accum, Mat, MatRef, Par, c64};

/// `dst = alpha * lhs * rhs` (replacing `dst`), single-threaded.
#[inline]
pub fn mul_into(dst: &mut Mat<f64>, lhs: MatRef<'_, f64>, rhs: MatRef<'_, f64>) {
    if dst.nrows() != lhs.nrows() || dst.ncols() != rhs.ncols() {
        *dst = Mat::zeros(lhs.nrows(), rhs.ncols());
    }
    matmul(dst.as_mut(), Accum::Replace, lhs, rhs, 1.0, Par::Seq);
}

/// `lhs * rhs` as a new matrix, single-threaded.
#[inline]
pub fn mul(lhs: MatRef<'_, f64>, rhs: MatRef<'_, f64>) -> Mat<f64> {
    let mut out = Mat::zeros(lhs.nrows(), rhs.ncols());
    matmul(out.as_mut(), Accum::Replace, lhs, rhs, 1.0, Par::Seq);
    out
}

/// `dst += alpha * lhs * rhs`, single-threaded.
#[inline]
pub fn mul_add(dst: &mut Mat<f64>, lhs: MatRef<'_, f64>, rhs: MatRef<'_, f64>, alpha: f64) {
    matmul(dst.as_mut(), Accum::Add, lhs, rhs, alpha, Par::Seq);
}

/// Replace `m` by its symmetric part `(m + m') / 2`. Iterations that should
/// stay symmetric drift by rounding; this keeps them exactly symmetric.
pub fn symmetrize(m: &mut Mat<f64>) {
    let n = m.nrows();
    for j in 0..n {
        for i in (j + 1)..n {
            let s = 0.5 * (m[(i, j)] + m[(j, i)]);
            m[(i, j)] = s;
            m[(j, i)] = s;
        }
    }
}

/// Frobenius norm `||m||_F`.
#[inline]
pub fn frob(m: MatRef<'_, f64>) -> f64 {
    m.norm_l2()
}

/// True when every entry is finite.
pub fn all_finite(m: MatRef<'_, f64>) -> bool {
    (0..m.ncols()).all(|j| (0..m.nrows()).all(|i| m[(i, j)].is_finite()))
}

/// Error unless every entry of `m` is finite.
pub fn check_finite(m: MatRef<'_, f64>, name: &'static str) -> Result<()> {
    if all_finite(m) {
        Ok(())
    } else {
        Err(LqrError::NonFinite(name))
    }
}

/// Relative asymmetry `||m - m'||_F / max(||m||_F, tiny)`.
pub fn asymmetry(m: MatRef<'_, f64>) -> f64 {
    let n = m.nrows();
    let mut num = 0.0;
    for j in 0..n {
        for i in 0..n {
            let d = m[(i, j)] - m[(j, i)];
            num += d * d;
        }
    }
    num.sqrt() / frob(m).max(f64::MIN_POSITIVE)
}

/// Eigenvalues of a general square matrix.
pub fn eigenvalues(a: MatRef<'_, f64>) -> Result<Vec<c64>> {
    a.eigenvalues()
        .map_err(|e| LqrError::Decomposition(format!("{e:?}")))
}

/// Spectral radius `rho(A) = max |lambda_i(A)|`.
pub fn spectral_radius(a: MatRef<'_, f64>) -> Result<f64> {
    Ok(eigenvalues(a)?.iter().map(|l| l.norm()).fold(0.0, f64::max))
}

/// Spectral norm `||M||_2 = sigma_max(M)`.
pub fn spectral_norm(m: MatRef<'_, f64>) -> Result<f64> {
    if m.nrows() == 0 || m.ncols() == 0 {
        return Ok(0.0);
    }
    let s = m
        .singular_values()
        .map_err(|e| LqrError::Decomposition(format!("{e:?}")))?;
    Ok(s.first().copied().unwrap_or(0.0))
}

/// Spectral norm of a symmetric matrix, `max |lambda_i|`; cheaper than an SVD.
pub fn sym_spectral_norm(m: MatRef<'_, f64>) -> Result<f64> {
    let ev = m
        .self_adjoint_eigenvalues(faer::Side::Lower)
        .map_err(|e| LqrError::Decomposition(format!("{e:?}")))?;
    Ok(ev.iter().map(|x| x.abs()).fold(0.0, f64::max))
}

/// Smallest and largest eigenvalue of a symmetric matrix.
pub fn sym_eig_range(m: MatRef<'_, f64>) -> Result<(f64, f64)> {
    let ev = m
        .self_adjoint_eigenvalues(faer::Side::Lower)
        .map_err(|e| LqrError::Decomposition(format!("{e:?}")))?;
    Ok((ev[0], ev[ev.len() - 1]))
}

/// The Popov-Belevitch-Hautus margin of one eigenvalue `lambda` of `A`:
/// `sigma_min([A - lambda I, B])`. The pair `(A, B)` can move the mode at
/// `lambda` iff this is positive.
pub fn pbh_margin(a: MatRef<'_, f64>, b: MatRef<'_, f64>, lambda: c64) -> Result<f64> {
    let n = a.nrows();
    let m = b.ncols();
    let mut pencil = Mat::<c64>::zeros(n, n + m);
    for i in 0..n {
        for j in 0..n {
            pencil[(i, j)] = c64::new(a[(i, j)], 0.0);
        }
        pencil[(i, i)] -= lambda;
        for j in 0..m {
            pencil[(i, n + j)] = c64::new(b[(i, j)], 0.0);
        }
    }
    let s = pencil
        .singular_values()
        .map_err(|e| LqrError::Decomposition(format!("{e:?}")))?;
    Ok(s.last().copied().unwrap_or(0.0))
}

/// Numerical rank threshold used by the PBH tests: a margin below
/// `1e3 * eps * (n + m) * ||[A B]||_F` counts as zero.
fn pbh_tolerance(a: MatRef<'_, f64>, b: MatRef<'_, f64>) -> f64 {
    let scale = (frob(a).powi(2) + frob(b).powi(2)).sqrt().max(1.0);
    1e3 * f64::EPSILON * (a.nrows() + b.ncols()) as f64 * scale
}

/// The first eigenvalue of `A` with `|lambda| >= min_modulus` that `B` cannot
/// reach (PBH test), with its margin; `None` when every such mode is reachable.
pub fn unreachable_mode(
    a: MatRef<'_, f64>,
    b: MatRef<'_, f64>,
    min_modulus: f64,
) -> Result<Option<(c64, f64)>> {
    let tol = pbh_tolerance(a, b);
    for lambda in eigenvalues(a)? {
        if lambda.norm() >= min_modulus && lambda.im >= 0.0 {
            let margin = pbh_margin(a, b, lambda)?;
            if margin <= tol {
                return Ok(Some((lambda, margin)));
            }
        }
    }
    Ok(None)
}

/// `(A, B)` controllable: every eigenvalue passes the PBH rank test.
pub fn is_controllable(a: MatRef<'_, f64>, b: MatRef<'_, f64>) -> Result<bool> {
    Ok(unreachable_mode(a, b, 0.0)?.is_none())
}

/// `(A, B)` stabilizable in discrete time: every eigenvalue with `|lambda| >= 1`
/// passes the PBH rank test.
pub fn is_stabilizable(a: MatRef<'_, f64>, b: MatRef<'_, f64>) -> Result<bool> {
    Ok(unreachable_mode(a, b, 1.0 - 1e-12)?.is_none())
}

/// Build a matrix from rows (as read from JSON). Errors on ragged rows.
pub fn from_rows(rows: &[Vec<f64>], name: &str) -> Result<Mat<f64>> {
    let nrows = rows.len();
    let ncols = rows.first().map_or(0, |r| r.len());
    if let Some((i, r)) = rows.iter().enumerate().find(|(_, r)| r.len() != ncols) {
        return Err(LqrError::Shape(format!(
            "{name}: row {i} has {} entries but row 0 has {ncols}",
            r.len()
        )));
    }
    Ok(Mat::from_fn(nrows, ncols, |i, j| rows[i][j]))
}

/// Rows of a matrix (for JSON output).
pub fn to_rows(m: MatRef<'_, f64>) -> Vec<Vec<f64>> {
    (0..m.nrows())
        .map(|i| (0..m.ncols()).map(|j| m[(i, j)]).collect())
        .collect()
}

/// `[A B]`, the stacked parameter `Theta` of `x' = A x + B u = Theta z`.
pub fn hstack(a: MatRef<'_, f64>, b: MatRef<'_, f64>) -> Mat<f64> {
    let n = a.nrows();
    let (na, nb) = (a.ncols(), b.ncols());
    Mat::from_fn(
        n,
        na + nb,
        |i, j| if j < na { a[(i, j)] } else { b[(i, j - na)] },
    )
}
