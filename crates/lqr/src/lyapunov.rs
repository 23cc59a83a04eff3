//! The discounted discrete Lyapunov (Stein) equation
//!
//! ```text
//! P = W + g A' P A,        equivalently   P = sum_{k >= 0} g^k (A')^k W A^k,
//! ```
//!
//! which gives the cost-to-go `x' P x` of the linear system `x' = A x` with
//! stage cost `x' W x` (the paper's value of a gain, eq. in Sec. "Online LQR",
//! with the discount `g` that the paper omits; see DESIGN.md section 2).
//!
//! Solved by squared Smith (doubling) iteration on `F = sqrt(g) A`:
//! `P_{k+1} = P_k + F_k' P_k F_k`, `F_{k+1} = F_k^2`, so that after `k` steps
//! `P_k` holds the first `2^k` terms of the series. Convergence is quadratic
//! in the number of terms: `k ~ log2(36 / (1 - rho(F)))` steps reach double
//! precision. The series diverges exactly when `rho(F) >= 1`; that is reported
//! as [`LqrError::Unstable`], never as a large number.

use crate::error::{LqrError, Result};
use crate::linalg::{all_finite, check_finite, frob, mul_into, spectral_radius, symmetrize};
use faer::{Mat, MatRef};

/// Hard cap on doubling steps: `2^64` series terms; any stable `F` in double
/// precision has converged long before.
const MAX_DOUBLINGS: usize = 64;

/// Outcome of [`solve_discounted_lyapunov`].
#[derive(Debug, Clone)]
pub struct LyapunovSolution {
    /// The solution `P` (symmetric when `W` is).
    pub p: Mat<f64>,
    /// Doubling steps taken.
    pub iterations: usize,
    /// Relative residual `||W + g A'PA - P||_F / ||P||_F`.
    pub residual: f64,
}

/// Solve `P = W + g A' P A` for symmetric `W`.
///
/// Errors: shape mismatch, non-finite input, `g` outside `(0, 1]`, and
/// [`LqrError::Unstable`] with `sqrt(g) rho(A)` when the sum diverges.
pub fn solve_discounted_lyapunov(
    a: MatRef<'_, f64>,
    w: MatRef<'_, f64>,
    gamma: f64,
) -> Result<LyapunovSolution> {
    let n = a.nrows();
    if a.ncols() != n || w.nrows() != n || w.ncols() != n {
        return Err(LqrError::Shape(format!(
            "Lyapunov: A is {}x{}, W is {}x{}; both must be n x n",
            a.nrows(),
            a.ncols(),
            w.nrows(),
            w.ncols()
        )));
    }
    if !(gamma > 0.0 && gamma <= 1.0) {
        return Err(LqrError::BadDiscount(gamma));
    }
    check_finite(a, "A")?;
    check_finite(w, "W")?;

    let mut f = Mat::from_fn(n, n, |i, j| gamma.sqrt() * a[(i, j)]);
    let mut p = w.to_owned();
    let mut fp = Mat::<f64>::zeros(n, n);
    let mut incr = Mat::<f64>::zeros(n, n);
    let mut f2 = Mat::<f64>::zeros(n, n);
    for k in 1..=MAX_DOUBLINGS {
        // incr = F' P F: the next 2^k terms of the series.
        mul_into(&mut fp, p.as_ref(), f.as_ref());
        mul_into(&mut incr, f.transpose(), fp.as_ref());
        p += &incr;
        symmetrize(&mut p);
        let change = frob(incr.as_ref()) / frob(p.as_ref()).max(f64::MIN_POSITIVE);
        if !all_finite(p.as_ref()) || frob(f.as_ref()) > 1e150 {
            break;
        }
        if change <= 1e-17 || (change <= 1e-15 && frob(f.as_ref()) < 1e-8) {
            let residual = lyapunov_residual(a, w, gamma, p.as_ref());
            return Ok(LyapunovSolution {
                p,
                iterations: k,
                residual,
            });
        }
        mul_into(&mut f2, f.as_ref(), f.as_ref());
        std::mem::swap(&mut f, &mut f2);
    }
    // Either it blew up or it crawled: the spectral radius tells which.
    let rho = gamma.sqrt() * spectral_radius(a)?;
    if rho >= 1.0 - 1e-12 {
        Err(LqrError::Unstable(rho))
    } else {
        Err(LqrError::NoConvergence {
            method: "Lyapunov doubling",
            iterations: MAX_DOUBLINGS,
            last_change: f64::NAN,
        })
    }
}

/// Relative residual `||W + g A'PA - P||_F / ||P||_F`.
pub fn lyapunov_residual(
    a: MatRef<'_, f64>,
    w: MatRef<'_, f64>,
    gamma: f64,
    p: MatRef<'_, f64>,
) -> f64 {
    let n = a.nrows();
    let mut pa = Mat::zeros(n, n);
    mul_into(&mut pa, p, a);
    let mut apa = Mat::zeros(n, n);
    mul_into(&mut apa, a.transpose(), pa.as_ref());
    let r = Mat::from_fn(n, n, |i, j| w[(i, j)] + gamma * apa[(i, j)] - p[(i, j)]);
    frob(r.as_ref()) / frob(p).max(f64::MIN_POSITIVE)
}
