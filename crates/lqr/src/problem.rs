//! The paper's random problem generator (Sec. "Online LQR", experiment):
//! `a_ij ~ U[0, 0.3]`, `b_ij ~ U[0, 0.1]`, resampled until `(A, B)` is
//! controllable and `A` is unstable, and the rank-one perturbation of the true
//! `Theta = [A B]` that gives the learner its initial estimate.

use crate::error::{LqrError, Result};
use crate::linalg::{hstack, is_controllable, spectral_radius};
use crate::riccati::{Lqr, solve_dare};
use faer::{Mat, MatRef};
use rand::Rng;
use rand_distr::{Distribution, StandardNormal, Uniform};

/// Settings of the generator.
#[derive(Debug, Clone, PartialEq)]
pub struct ProblemSpec {
    /// State dimension `n`.
    pub n: usize,
    /// Input dimension `m`.
    pub m: usize,
    /// Upper end of `U[0, a_max]` for the entries of `A` (paper: 0.3).
    pub a_max: f64,
    /// Upper end of `U[0, b_max]` for the entries of `B` (paper: 0.1).
    pub b_max: f64,
    /// If set, `A` is rescaled after sampling so that `rho(A)` equals this.
    /// Must be `> 1` so that `A` stays unstable as the paper requires.
    pub target_rho: Option<f64>,
    /// `Q = q_scale I`.
    pub q_scale: f64,
    /// `R = r_scale I`.
    pub r_scale: f64,
    /// Discount `g`.
    pub gamma: f64,
}

impl ProblemSpec {
    /// The solver benchmarks' distribution (`trmrl lqr bench`, `cargo bench`,
    /// `scripts/bench_lqr.py`): `m = n`, `a_ij ~ U[0, 6/n]` rescaled to
    /// `rho(A) = 1.5`, `b_ij ~ U[0, 0.1]`, `Q = R = I`.
    pub fn benchmark(n: usize, gamma: f64) -> Self {
        Self {
            n,
            m: n,
            a_max: 0.3 * 20.0 / n as f64,
            b_max: 0.1,
            target_rho: Some(1.5),
            q_scale: 1.0,
            r_scale: 1.0,
            gamma,
        }
    }
}

/// Draw `(A, B)` as the paper does and wrap it as an LQR problem.
///
/// Resamples (at most 1000 times) until `(A, B)` is controllable (PBH) and
/// `rho(A) > 1`; with `target_rho` set, any controllable draw with
/// `rho(A) > 0` is rescaled to `target_rho` instead (small `n` rarely draws an
/// unstable `A` on its own).
pub fn random_problem<R: Rng + ?Sized>(spec: &ProblemSpec, rng: &mut R) -> Result<Lqr> {
    if spec.n == 0 || spec.m == 0 {
        return Err(LqrError::Config(format!(
            "n = {} and m = {} must both be at least 1",
            spec.n, spec.m
        )));
    }
    if !(spec.a_max > 0.0 && spec.b_max > 0.0) {
        return Err(LqrError::Config("a_max and b_max must be positive".into()));
    }
    if let Some(rho) = spec.target_rho
        && !(rho > 1.0 && rho.is_finite())
    {
        return Err(LqrError::Config(format!(
            "target spectral radius {rho} must be > 1 (the paper's A is unstable)"
        )));
    }
    if !(spec.q_scale > 0.0 && spec.r_scale > 0.0) {
        return Err(LqrError::Config(
            "q_scale and r_scale must be positive".into(),
        ));
    }
    let ua = Uniform::new_inclusive(0.0, spec.a_max).expect("a_max checked positive");
    let ub = Uniform::new_inclusive(0.0, spec.b_max).expect("b_max checked positive");
    for _ in 0..1000 {
        let mut a = Mat::from_fn(spec.n, spec.n, |_, _| ua.sample(rng));
        let b = Mat::from_fn(spec.n, spec.m, |_, _| ub.sample(rng));
        let rho = spectral_radius(a.as_ref())?;
        let unstable_enough = if spec.target_rho.is_some() {
            rho > 1e-9
        } else {
            rho > 1.0
        };
        if !unstable_enough || !is_controllable(a.as_ref(), b.as_ref())? {
            continue;
        }
        if let Some(target) = spec.target_rho {
            a *= faer::Scale(target / rho);
        }
        return Ok(Lqr {
            a,
            b,
            q: Mat::from_fn(
                spec.n,
                spec.n,
                |i, j| if i == j { spec.q_scale } else { 0.0 },
            ),
            r: Mat::from_fn(
                spec.m,
                spec.m,
                |i, j| if i == j { spec.r_scale } else { 0.0 },
            ),
            gamma: spec.gamma,
        });
    }
    Err(LqrError::Config(format!(
        "no controllable pair with unstable A in 1000 draws at n = {}, m = {}, a_max = {}; \
         increase a_max or n",
        spec.n, spec.m, spec.a_max
    )))
}

/// A unit vector with a uniformly random direction.
pub fn random_unit<R: Rng + ?Sized>(len: usize, rng: &mut R) -> Vec<f64> {
    loop {
        let v: Vec<f64> = (0..len).map(|_| StandardNormal.sample(rng)).collect();
        let norm = v.iter().map(|x| x * x).sum::<f64>().sqrt();
        if norm > 1e-12 {
            return v.into_iter().map(|x| x / norm).collect();
        }
    }
}

/// The initial estimate `Theta_0 = Theta + delta * a b'` with random unit
/// `a in R^n`, `b in R^{n+m}`, so that `||Theta_0 - Theta||_2 = delta` exactly.
///
/// Redraws the direction (at most 100 times) until the estimate's own DARE is
/// solvable, as the paper requires ("small enough that the nominal DARE is
/// solvable").
pub fn perturbed_estimate<R: Rng + ?Sized>(
    truth: &Lqr,
    delta: f64,
    rng: &mut R,
) -> Result<Mat<f64>> {
    if !(delta >= 0.0 && delta.is_finite()) {
        return Err(LqrError::Config(format!(
            "delta = {delta} must be a finite number >= 0"
        )));
    }
    let theta = hstack(truth.a.as_ref(), truth.b.as_ref());
    let (n, nm) = (theta.nrows(), theta.ncols());
    for _ in 0..100 {
        let u = random_unit(n, rng);
        let v = random_unit(nm, rng);
        let est = Mat::from_fn(n, nm, |i, j| theta[(i, j)] + delta * u[i] * v[j]);
        if solve_dare(&with_theta(truth, est.as_ref())).is_ok() {
            return Ok(est);
        }
    }
    Err(LqrError::Config(format!(
        "no rank-one perturbation of size delta = {delta} leaves a solvable DARE in 100 draws; reduce delta"
    )))
}

/// The LQR problem with the same costs and discount as `base` but dynamics
/// `Theta = [A B]`.
pub fn with_theta(base: &Lqr, theta: MatRef<'_, f64>) -> Lqr {
    let n = base.n();
    Lqr {
        a: theta.submatrix(0, 0, n, n).to_owned(),
        b: theta.submatrix(0, n, n, base.m()).to_owned(),
        q: base.q.clone(),
        r: base.r.clone(),
        gamma: base.gamma,
    }
}
