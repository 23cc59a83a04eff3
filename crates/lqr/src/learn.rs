//! Data and losses of the online learners (Sec. "Online LQR", eqs. `lq-ols-gd`,
//! `lq-tr-obj`, `lq-tr-gd`), with closed-form gradients.
//!
//! A trajectory `tau = (x_0, u_0, ..., x_N)` from `x_0 = 0` with
//! `u_k ~ N(0, s_u^2 I)` is stored as two matrices whose columns are the
//! regressors `z_k = [x_k; u_k]` and the targets `x_{k+1}`.

use crate::linalg::{mul, mul_add, mul_into};
use crate::riccati::Lqr;
use faer::{Mat, MatRef};
use rand::Rng;
use rand_distr::{Distribution, Normal};

/// Columns `z_k = [x_k; u_k]` and `x_{k+1}`, `k = 0..N-1`.
#[derive(Debug, Clone)]
pub struct Trajectory {
    /// `(n + m) x N` regressors.
    pub z: Mat<f64>,
    /// `n x N` next states.
    pub x_next: Mat<f64>,
}

impl Trajectory {
    /// Number of transitions `N`.
    pub fn len(&self) -> usize {
        self.z.ncols()
    }
    /// True for a trajectory with no transitions.
    pub fn is_empty(&self) -> bool {
        self.z.ncols() == 0
    }
}

/// Roll the TRUE system `x_{k+1} = A x_k + B u_k` from `x_0 = 0` for `len`
/// steps with inputs `u_k ~ N(0, sigma_u^2 I)`.
pub fn sample_trajectory<R: Rng + ?Sized>(
    truth: &Lqr,
    len: usize,
    sigma_u: f64,
    rng: &mut R,
) -> Trajectory {
    let (n, m) = (truth.n(), truth.m());
    let normal = Normal::new(0.0, sigma_u).expect("sigma_u is validated as finite and > 0");
    let mut z = Mat::<f64>::zeros(n + m, len);
    let mut x_next = Mat::<f64>::zeros(n, len);
    let mut x = vec![0.0; n];
    for k in 0..len {
        let u: Vec<f64> = (0..m).map(|_| normal.sample(rng)).collect();
        for (i, xi) in x.iter().enumerate() {
            z[(i, k)] = *xi;
        }
        for (j, uj) in u.iter().enumerate() {
            z[(n + j, k)] = *uj;
        }
        for i in 0..n {
            let ax: f64 = (0..n).map(|j| truth.a[(i, j)] * x[j]).sum();
            let bu: f64 = u
                .iter()
                .enumerate()
                .map(|(j, uj)| truth.b[(i, j)] * uj)
                .sum();
            let acc = ax + bu;
            x_next[(i, k)] = acc;
        }
        for (i, xi) in x.iter_mut().enumerate() {
            *xi = x_next[(i, k)];
        }
    }
    Trajectory { z, x_next }
}

/// `lambda ||Theta||_F^2`.
fn ridge(theta: MatRef<'_, f64>, lambda: f64) -> f64 {
    lambda * theta.squared_norm_l2()
}

/// `J_OLS(Theta | tau) = (1/N) sum_k |x_{k+1} - Theta z_k|^2 + lambda |Theta|_F^2`.
pub fn ols_loss(theta: MatRef<'_, f64>, tau: &Trajectory, lambda: f64) -> f64 {
    let mut e = tau.x_next.clone();
    mul_add(&mut e, theta, tau.z.as_ref(), -1.0);
    e.squared_norm_l2() / tau.len() as f64 + ridge(theta, lambda)
}

/// `grad J_OLS = -(2/N) sum_k (x_{k+1} - Theta z_k) z_k' + 2 lambda Theta`.
pub fn ols_gradient(theta: MatRef<'_, f64>, tau: &Trajectory, lambda: f64) -> Mat<f64> {
    let mut e = tau.x_next.clone();
    mul_add(&mut e, theta, tau.z.as_ref(), -1.0);
    let mut grad = Mat::from_fn(theta.nrows(), theta.ncols(), |i, j| {
        2.0 * lambda * theta[(i, j)]
    });
    mul_add(
        &mut grad,
        e.as_ref(),
        tau.z.transpose(),
        -2.0 / tau.len() as f64,
    );
    grad
}

/// The TR errors `e_k = x_{k+1}' P x_{k+1} - (Theta z_k)' P (Theta z_k)`, the
/// LQR form of `(T - T_Theta) V_Theta` (eq. `lqr-core-expression`).
pub fn tr_errors(theta: MatRef<'_, f64>, tau: &Trajectory, p: MatRef<'_, f64>) -> Vec<f64> {
    let y = mul(theta, tau.z.as_ref());
    let py = mul(p, y.as_ref());
    let px = mul(p, tau.x_next.as_ref());
    (0..tau.len())
        .map(|k| {
            let xpx: f64 = (0..p.nrows())
                .map(|i| tau.x_next[(i, k)] * px[(i, k)])
                .sum();
            let ypy: f64 = (0..p.nrows()).map(|i| y[(i, k)] * py[(i, k)]).sum();
            xpx - ypy
        })
        .collect()
}

/// `J_TR(Theta | tau, P) = (1/N) sum_k |e_k| + lambda |Theta|_F^2` (eq. `lq-tr-obj`).
pub fn tr_loss(theta: MatRef<'_, f64>, tau: &Trajectory, p: MatRef<'_, f64>, lambda: f64) -> f64 {
    let e = tr_errors(theta, tau, p);
    e.iter().map(|x| x.abs()).sum::<f64>() / tau.len() as f64 + ridge(theta, lambda)
}

/// `grad J_TR = -(2/N) sum_k sign(e_k) P Theta z_k z_k' + 2 lambda Theta`, with
/// `P` held fixed (DESIGN.md §2). `sign(0) = 0`, the subgradient of `|.|` at 0.
pub fn tr_gradient(
    theta: MatRef<'_, f64>,
    tau: &Trajectory,
    p: MatRef<'_, f64>,
    lambda: f64,
) -> Mat<f64> {
    let e = tr_errors(theta, tau, p);
    let y = mul(theta, tau.z.as_ref());
    let mut py = Mat::zeros(p.nrows(), y.ncols());
    mul_into(&mut py, p, y.as_ref());
    for (k, ek) in e.iter().enumerate() {
        let s = if *ek > 0.0 {
            1.0
        } else if *ek < 0.0 {
            -1.0
        } else {
            0.0
        };
        for i in 0..py.nrows() {
            py[(i, k)] *= s;
        }
    }
    let mut grad = Mat::from_fn(theta.nrows(), theta.ncols(), |i, j| {
        2.0 * lambda * theta[(i, j)]
    });
    mul_add(
        &mut grad,
        py.as_ref(),
        tau.z.transpose(),
        -2.0 / tau.len() as f64,
    );
    grad
}

/// Robbins-Monro step size `alpha_i = c (1 + i)^{-(1/2 + eps)}`:
/// `sum alpha_i = inf` and `sum alpha_i^2 < inf` for `eps in (0, 1/2]`.
pub fn step_size(c: f64, eps: f64, i: usize) -> f64 {
    c * (1.0 + i as f64).powf(-(0.5 + eps))
}
