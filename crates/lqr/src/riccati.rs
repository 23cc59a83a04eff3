//! The discounted discrete algebraic Riccati equation (DARE)
//!
//! ```text
//! P = Q + g A'PA - g^2 A'PB (R + g B'PB)^{-1} B'PA                  (DESIGN.md §2)
//! K = -g (R + g B'PB)^{-1} B'PA,         u = K x                    (eq. lq-optimal, sign fixed)
//! ```
//!
//! It is the standard DARE of `(F, G) = (sqrt(g) A, sqrt(g) B)` with the same
//! `Q, R`, and both solvers below work on that scaled pair.
//!
//! * [`solve_dare`]: the structure-preserving doubling algorithm (SDA) of
//!   Chu, Fan, Lin and Wang (2004). From `A_0 = F`, `G_0 = G R^{-1} G'`,
//!   `H_0 = Q` it iterates
//!   `W = I + G_k H_k`,
//!   `A_{k+1} = A_k W^{-1} A_k`,
//!   `G_{k+1} = G_k + A_k W^{-1} G_k A_k'`,
//!   `H_{k+1} = H_k + A_k' H_k W^{-1} A_k`,
//!   and `H_k -> P` quadratically when `(F, G)` is stabilizable and `(F, Q)`
//!   detectable. One LU and a handful of products per step, no eigenvectors.
//! * [`solve_dare_warm`]: Newton-Hewer (Kleinman) iteration from a stabilizing
//!   gain `K_0`: `P_j` = value of `K_j` (a Lyapunov solve), then
//!   `K_{j+1} = -(R + G'P_jG)^{-1} G'P_j F`. Quadratic from a good start, so in
//!   the online loop, where the model moves a little per step, the previous
//!   gain gives the new solution in one to three Lyapunov solves.

use crate::error::{LqrError, Result};
use crate::linalg::{
    all_finite, asymmetry, check_finite, frob, mul, mul_add, mul_into, spectral_radius, symmetrize,
    unreachable_mode,
};
use crate::lyapunov::solve_discounted_lyapunov;
use faer::linalg::solvers::{DenseSolveCore, Solve};
use faer::{Mat, MatRef, Side};
use serde::{Deserialize, Serialize};

/// A discounted LQR problem `x' = A x + B u`, cost `x'Qx + u'Ru`, discount `g`.
#[derive(Debug, Clone)]
pub struct Lqr {
    /// State matrix, `n x n`.
    pub a: Mat<f64>,
    /// Input matrix, `n x m`.
    pub b: Mat<f64>,
    /// State cost, `n x n`, symmetric positive semidefinite.
    pub q: Mat<f64>,
    /// Control cost, `m x m`, symmetric positive definite.
    pub r: Mat<f64>,
    /// Discount `g in (0, 1]`.
    pub gamma: f64,
}

impl Lqr {
    /// State dimension `n`.
    pub fn n(&self) -> usize {
        self.a.nrows()
    }
    /// Input dimension `m`.
    pub fn m(&self) -> usize {
        self.b.ncols()
    }

    /// Check shapes, finiteness, symmetry, `R > 0`, `Q >= 0` and `g`.
    pub fn validate(&self) -> Result<()> {
        let (n, m) = (self.a.nrows(), self.b.ncols());
        let shape = |name: &str, got: (usize, usize), want: (usize, usize)| {
            if got == want {
                Ok(())
            } else {
                Err(LqrError::Shape(format!(
                    "{name} is {}x{} but must be {}x{} (A is {n}x{}, B has {m} columns)",
                    got.0,
                    got.1,
                    want.0,
                    want.1,
                    self.a.ncols()
                )))
            }
        };
        if n == 0 || m == 0 {
            return Err(LqrError::Shape("A and B must be non-empty".into()));
        }
        shape("A", (self.a.nrows(), self.a.ncols()), (n, n))?;
        shape("B", (self.b.nrows(), self.b.ncols()), (n, m))?;
        shape("Q", (self.q.nrows(), self.q.ncols()), (n, n))?;
        shape("R", (self.r.nrows(), self.r.ncols()), (m, m))?;
        if !(self.gamma > 0.0 && self.gamma <= 1.0) {
            return Err(LqrError::BadDiscount(self.gamma));
        }
        check_finite(self.a.as_ref(), "A")?;
        check_finite(self.b.as_ref(), "B")?;
        check_finite(self.q.as_ref(), "Q")?;
        check_finite(self.r.as_ref(), "R")?;
        for (name, mat) in [("Q", &self.q), ("R", &self.r)] {
            let asym = asymmetry(mat.as_ref());
            if asym > 1e-10 {
                return Err(LqrError::NotSymmetric { name, asym });
            }
        }
        if self.r.llt(Side::Lower).is_err() {
            return Err(LqrError::NotPositiveDefinite("R"));
        }
        // Q >= 0: a Cholesky of Q + tiny*I succeeds iff no eigenvalue is
        // below -tiny. Cheaper than an eigendecomposition at n = 200.
        let tiny = 1e-12 * (1.0 + frob(self.q.as_ref()));
        let mut q_shift = self.q.clone();
        for i in 0..n {
            q_shift[(i, i)] += tiny;
        }
        if q_shift.llt(Side::Lower).is_err() {
            return Err(LqrError::NotPositiveSemidefinite);
        }
        Ok(())
    }

    /// The scaled pair `(sqrt(g) A, sqrt(g) B)` of the equivalent undiscounted DARE.
    fn scaled(&self) -> (Mat<f64>, Mat<f64>) {
        let s = self.gamma.sqrt();
        (
            Mat::from_fn(self.n(), self.n(), |i, j| s * self.a[(i, j)]),
            Mat::from_fn(self.n(), self.m(), |i, j| s * self.b[(i, j)]),
        )
    }
}

/// A solution of the discounted DARE.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct DareSolution {
    /// Cost-to-go matrix `P` (`V(x) = x'Px`), symmetric positive semidefinite.
    #[serde(with = "mat_rows")]
    pub p: Mat<f64>,
    /// Certainty-equivalent gain `K` (`u = K x`), `m x n`.
    #[serde(with = "mat_rows")]
    pub gain: Mat<f64>,
    /// Relative residual, see [`dare_residual`].
    pub residual: f64,
    /// Iterations of the solver (doubling steps or Newton steps).
    pub iterations: usize,
}

/// Serde helper: matrices as rows of numbers.
pub mod mat_rows {
    use crate::linalg::{from_rows, to_rows};
    use faer::Mat;
    use serde::{Deserialize, Deserializer, Serialize, Serializer};
    /// Serialize as `[[..], ..]`.
    pub fn serialize<S: Serializer>(m: &Mat<f64>, s: S) -> Result<S::Ok, S::Error> {
        to_rows(m.as_ref()).serialize(s)
    }
    /// Deserialize from `[[..], ..]`.
    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Mat<f64>, D::Error> {
        let rows = Vec::<Vec<f64>>::deserialize(d)?;
        from_rows(&rows, "matrix").map_err(serde::de::Error::custom)
    }
}

/// Tolerance on the relative change of `P` between iterations.
const TOL: f64 = 1e-14;
const MAX_SDA: usize = 100;
const MAX_NEWTON: usize = 50;

/// The certainty-equivalent gain of `P` on `(A, B)`:
/// `K = -g (R + g B'PB)^{-1} B'PA`. Errors if `R + g B'PB` is not positive definite.
pub fn gain(lqr: &Lqr, p: MatRef<'_, f64>) -> Result<Mat<f64>> {
    let g = lqr.gamma;
    let pb = mul(p, lqr.b.as_ref());
    let mut s = mul(lqr.b.transpose(), pb.as_ref());
    for j in 0..s.ncols() {
        for i in 0..s.nrows() {
            s[(i, j)] = lqr.r[(i, j)] + g * s[(i, j)];
        }
    }
    symmetrize(&mut s);
    let llt = s
        .llt(Side::Lower)
        .map_err(|_| LqrError::NotPositiveDefinite("R + g B'PB"))?;
    let bpa = mul(pb.transpose(), lqr.a.as_ref());
    let mut k = llt.solve(bpa.as_ref());
    k *= faer::Scale(-g);
    Ok(k)
}

/// Relative residual of the discounted DARE,
/// `||Q + g A'PA - g^2 A'PB (R + g B'PB)^{-1} B'PA - P||_F / ||P||_F`,
/// evaluated as `||Q + g A'P(A + B K) - P||_F / ||P||_F` with the gain `K` of `P`
/// (the same quantity, since `g A'PB K = -g^2 A'PB (R + gB'PB)^{-1} B'PA`).
pub fn dare_residual(lqr: &Lqr, p: MatRef<'_, f64>) -> Result<f64> {
    let k = gain(lqr, p)?;
    let mut acl = lqr.a.clone();
    mul_add(&mut acl, lqr.b.as_ref(), k.as_ref(), 1.0);
    let pacl = mul(p, acl.as_ref());
    let mut res = lqr.q.clone();
    mul_add(&mut res, lqr.a.transpose(), pacl.as_ref(), lqr.gamma);
    res -= p;
    Ok(frob(res.as_ref()) / frob(p).max(f64::MIN_POSITIVE))
}

/// Value of the gain `K` on `lqr`: `P^K = Q + K'RK + g (A+BK)' P^K (A+BK)`.
/// [`LqrError::Unstable`] when `sqrt(g) rho(A + BK) >= 1` (infinite cost).
pub fn gain_value(lqr: &Lqr, k: MatRef<'_, f64>) -> Result<Mat<f64>> {
    let mut acl = lqr.a.clone();
    mul_add(&mut acl, lqr.b.as_ref(), k, 1.0);
    let rk = mul(lqr.r.as_ref(), k);
    let mut w = lqr.q.clone();
    mul_add(&mut w, k.transpose(), rk.as_ref(), 1.0);
    symmetrize(&mut w);
    Ok(solve_discounted_lyapunov(acl.as_ref(), w.as_ref(), lqr.gamma)?.p)
}

/// Solve the discounted DARE from scratch by the structure-preserving doubling
/// algorithm. Validates the problem first; on failure says whether the pair is
/// not stabilizable or the iteration did not converge.
pub fn solve_dare(lqr: &Lqr) -> Result<DareSolution> {
    lqr.validate()?;
    let n = lqr.n();
    let (f, gb) = lqr.scaled();

    // G_0 = G R^{-1} G'.
    let r_llt = lqr
        .r
        .llt(Side::Lower)
        .map_err(|_| LqrError::NotPositiveDefinite("R"))?;
    let rinv_gt = r_llt.solve(gb.transpose());
    let mut gk = mul(gb.as_ref(), rinv_gt.as_ref());
    symmetrize(&mut gk);
    let mut ak = f.clone();
    let mut hk = lqr.q.clone();

    let mut w = Mat::<f64>::zeros(n, n);
    let mut rhs = Mat::<f64>::zeros(n, 2 * n);
    let mut tmp = Mat::<f64>::zeros(n, n);
    let mut last_change = f64::INFINITY;
    for k in 1..=MAX_SDA {
        // W = I + G_k H_k; solve W [Y1 Y2] = [A_k G_k].
        mul_into(&mut w, gk.as_ref(), hk.as_ref());
        for i in 0..n {
            w[(i, i)] += 1.0;
        }
        let lu = w.partial_piv_lu();
        rhs.as_mut().submatrix_mut(0, 0, n, n).copy_from(&ak);
        rhs.as_mut().submatrix_mut(0, n, n, n).copy_from(&gk);
        lu.solve_in_place(rhs.as_mut());
        let y1 = rhs.as_ref().submatrix(0, 0, n, n);
        let y2 = rhs.as_ref().submatrix(0, n, n, n);

        // H_{k+1} = H_k + A_k' H_k Y1.
        mul_into(&mut tmp, hk.as_ref(), y1);
        let mut dh = mul(ak.transpose(), tmp.as_ref());
        symmetrize(&mut dh);
        // G_{k+1} = G_k + A_k Y2 A_k'.
        mul_into(&mut tmp, ak.as_ref(), y2);
        mul_add(&mut gk, tmp.as_ref(), ak.transpose(), 1.0);
        symmetrize(&mut gk);
        // A_{k+1} = A_k Y1.
        mul_into(&mut tmp, ak.as_ref(), y1);
        std::mem::swap(&mut ak, &mut tmp);

        hk += &dh;
        if !all_finite(hk.as_ref()) || !all_finite(gk.as_ref()) || !all_finite(ak.as_ref()) {
            break;
        }
        last_change = frob(dh.as_ref()) / frob(hk.as_ref()).max(f64::MIN_POSITIVE);
        if last_change <= TOL {
            // A_k -> 0 certifies a stabilizing solution (A_k ~ (F + G K)^{2^k}).
            if frob(ak.as_ref()) > 1e-6 * (1.0 + frob(f.as_ref())) {
                return Err(diagnose(lqr, "SDA", k, last_change));
            }
            let gain = gain(lqr, hk.as_ref())?;
            let residual = dare_residual(lqr, hk.as_ref())?;
            return Ok(DareSolution {
                p: hk,
                gain,
                residual,
                iterations: k,
            });
        }
    }
    Err(diagnose(lqr, "SDA", MAX_SDA, last_change))
}

/// A failed solve is either an unstabilizable pair (PBH test on the scaled
/// pair) or plain non-convergence.
fn diagnose(lqr: &Lqr, method: &'static str, iterations: usize, last_change: f64) -> LqrError {
    let (f, g) = lqr.scaled();
    match unreachable_mode(f.as_ref(), g.as_ref(), 1.0 - 1e-12) {
        Ok(Some((lambda, margin))) => LqrError::NotStabilizable {
            re: lambda.re,
            im: lambda.im,
            modulus: lambda.norm(),
            margin,
        },
        Ok(None) => LqrError::NoConvergence {
            method,
            iterations,
            last_change,
        },
        Err(e) => e,
    }
}

/// Solve the discounted DARE by Newton-Hewer iteration warm-started from a gain
/// `k0` that stabilizes `lqr` (`sqrt(g) rho(A + B k0) < 1`).
///
/// Returns [`LqrError::WarmStartUnstable`] when `k0` does not stabilize, so the
/// caller can fall back to [`solve_dare`]; [`solve_online`] does exactly that.
pub fn solve_dare_warm(lqr: &Lqr, k0: MatRef<'_, f64>) -> Result<DareSolution> {
    lqr.validate()?;
    if k0.nrows() != lqr.m() || k0.ncols() != lqr.n() {
        return Err(LqrError::Shape(format!(
            "warm-start gain is {}x{} but must be m x n = {}x{}",
            k0.nrows(),
            k0.ncols(),
            lqr.m(),
            lqr.n()
        )));
    }
    check_finite(k0, "K0")?;
    let mut k = k0.to_owned();
    let mut p_prev: Option<Mat<f64>> = None;
    let mut last_change = f64::INFINITY;
    for j in 1..=MAX_NEWTON {
        let p = match gain_value(lqr, k.as_ref()) {
            Ok(p) => p,
            Err(LqrError::Unstable(rho)) if j == 1 => return Err(LqrError::WarmStartUnstable(rho)),
            Err(e) => return Err(e),
        };
        k = gain(lqr, p.as_ref())?;
        if let Some(prev) = &p_prev {
            let diff = Mat::from_fn(lqr.n(), lqr.n(), |r, c| p[(r, c)] - prev[(r, c)]);
            last_change = frob(diff.as_ref()) / frob(p.as_ref()).max(f64::MIN_POSITIVE);
            if last_change <= TOL * 10.0 {
                let residual = dare_residual(lqr, p.as_ref())?;
                return Ok(DareSolution {
                    p,
                    gain: k,
                    residual,
                    iterations: j,
                });
            }
        }
        p_prev = Some(p);
    }
    Err(LqrError::NoConvergence {
        method: "Newton-Hewer",
        iterations: MAX_NEWTON,
        last_change,
    })
}

/// The online loop's solver: Newton-Hewer from `warm` when given and
/// stabilizing, otherwise SDA from scratch.
pub fn solve_online(lqr: &Lqr, warm: Option<MatRef<'_, f64>>) -> Result<DareSolution> {
    if let Some(k0) = warm {
        match solve_dare_warm(lqr, k0) {
            Ok(sol) => return Ok(sol),
            Err(LqrError::WarmStartUnstable(_)) | Err(LqrError::NoConvergence { .. }) => {}
            Err(e) => return Err(e),
        }
    }
    solve_dare(lqr)
}

/// `sqrt(g) rho(A + B K)`, the discounted closed-loop spectral radius.
pub fn closed_loop_radius(lqr: &Lqr, k: MatRef<'_, f64>) -> Result<f64> {
    let mut acl = lqr.a.clone();
    mul_add(&mut acl, lqr.b.as_ref(), k, 1.0);
    Ok(lqr.gamma.sqrt() * spectral_radius(acl.as_ref())?)
}

/// The inverse of a square matrix by LU (used by tests and the orbit check).
pub fn inverse(m: MatRef<'_, f64>) -> Mat<f64> {
    m.partial_piv_lu().inverse()
}
