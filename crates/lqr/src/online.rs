//! Online LQR: OLS-SGD and TR-SGD with certainty-equivalent control, as in the
//! paper's Sec. "Online LQR" and its 20-dimensional experiment.
//!
//! ```text
//! draw (A, B) (controllable, A unstable); P*, K* = DARE(A, B)
//! Theta_0 = [A B] + delta a b'
//! for i = 0, 1, ..., iters-1:
//!     P_i, K_i = DARE(Theta_i)              (doubling from scratch, see below)
//!     record  ||P^{K_i} - P*||_2  (value of K_i on the TRUE system; inf if unstable)
//!             ||Theta_i - Theta||_2
//!     tau_i   = N steps of the true system from x_0 = 0, u_k ~ N(0, s_u^2 I)
//!     OLS-SGD: Theta_{i+1} = Theta_i - alpha_i grad J_OLS(Theta_i | tau_i)
//!     TR-SGD:  Theta_{i+1} = Theta_i - alpha_i grad J_TR(Theta_i | tau_i, P_i)
//! ```
//! Both methods see the same trajectories (common random numbers), so their
//! curves on one seed differ only by the loss.
//!
//! The per-iterate DARE uses the doubling solver from scratch rather than
//! Newton-Hewer warm-started from `K_{i-1}` ([`crate::solve_online`]): at
//! `n = 20` doubling takes 0.5 ms and the warm start 0.8 ms (it needs at
//! least two Lyapunov solves to confirm convergence), and the whole default
//! experiment runs about 20% faster with identical numbers.

use crate::error::{LqrError, Result};
use crate::learn::{ols_gradient, sample_trajectory, step_size, tr_gradient};
use crate::linalg::{all_finite, frob, hstack, spectral_norm, spectral_radius, sym_spectral_norm};
use crate::problem::{ProblemSpec, perturbed_estimate, random_problem, with_theta};
use crate::riccati::{DareSolution, Lqr, gain_value, solve_dare};
use faer::Mat;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// Which loss drives the SGD update.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum Method {
    /// Task-relevant loss `J_TR` (eq. `lq-tr-gd`).
    #[serde(rename = "tr-sgd")]
    TrSgd,
    /// Ordinary least squares `J_OLS` (eq. `lq-ols-gd`).
    #[serde(rename = "ols-sgd")]
    OlsSgd,
}

impl Method {
    /// Both methods, TR first.
    pub const ALL: [Method; 2] = [Method::TrSgd, Method::OlsSgd];
    /// The name used in CSV files and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Method::TrSgd => "tr-sgd",
            Method::OlsSgd => "ols-sgd",
        }
    }
}

/// Every setting of the experiment. The paper fixes `n = m = 20`, `N = 10`,
/// `lambda = 1e-5`, the entry distributions and the step-size exponent form;
/// everything else is a documented choice (DESIGN.md §2).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct OnlineConfig {
    /// State dimension `n` (paper: 20).
    pub n: usize,
    /// Input dimension `m` (paper: 20).
    pub m: usize,
    /// `a_ij ~ U[0, a_max]` (paper: 0.3).
    pub a_max: f64,
    /// `b_ij ~ U[0, b_max]` (paper: 0.1).
    pub b_max: f64,
    /// Rescale `A` to this spectral radius after sampling (must be > 1), or
    /// `None` for the paper's raw draw (`rho(A)` about `0.15 n`, so about 3).
    ///
    /// Default 1.1. With the raw draw, length-10 trajectories grow by a factor
    /// of about `3^10`, the SGD steps that do not diverge are below `1e-8`
    /// for both methods, and neither learns anything measurable in 1000
    /// iterations (`results/lqr-sweep-raw`); at `rho = 1.1` both learn.
    pub target_rho: Option<f64>,
    /// Discount `g` (not given by the paper).
    pub gamma: f64,
    /// `Q = q_scale I`.
    pub q_scale: f64,
    /// `R = r_scale I`.
    pub r_scale: f64,
    /// Input noise `s_u` of the exploratory trajectories.
    pub sigma_u: f64,
    /// Size of the rank-one perturbation, `||Theta_0 - Theta||_2 = delta`.
    pub delta: f64,
    /// Ridge weight `lambda` (paper: 1e-5).
    pub lambda: f64,
    /// Step-size exponent offset `eps` in `(1 + i)^{-(1/2 + eps)}`.
    pub eps: f64,
    /// Step-size constant `c` of TR-SGD. Default: the best of the log grid
    /// `1e-4 .. 1` (4 per decade) on tuning seeds, `10^-1.75` (`results/lqr-sweep`).
    pub c_tr: f64,
    /// Step-size constant `c` of OLS-SGD; default chosen the same way, `10^-0.75`.
    pub c_ols: f64,
    /// SGD iterations (one trajectory each).
    pub iters: usize,
    /// Trajectory length `N` (paper: 10).
    pub traj_len: usize,
    /// Number of seeds.
    pub seeds: usize,
    /// The first seed; seeds are `first_seed .. first_seed + seeds`.
    pub first_seed: u64,
}

impl Default for OnlineConfig {
    fn default() -> Self {
        Self {
            n: 20,
            m: 20,
            a_max: 0.3,
            b_max: 0.1,
            target_rho: Some(1.1),
            gamma: 0.9,
            q_scale: 1.0,
            r_scale: 1.0,
            sigma_u: 1.0,
            delta: 0.5,
            lambda: 1e-5,
            eps: 0.01,
            c_tr: 0.0178,
            c_ols: 0.178,
            iters: 1000,
            traj_len: 10,
            seeds: 20,
            first_seed: 0,
        }
    }
}

impl OnlineConfig {
    /// Check every setting; the message names the key and the valid range.
    pub fn validate(&self) -> Result<()> {
        let bad = |msg: String| Err(LqrError::Config(msg));
        if self.n == 0 || self.m == 0 {
            return bad(format!(
                "n = {} and m = {} must be at least 1",
                self.n, self.m
            ));
        }
        if self.n > 2000 || self.m > 2000 {
            return bad("n and m above 2000 are not supported by the dense solvers".into());
        }
        if !(self.gamma > 0.0 && self.gamma <= 1.0) {
            return bad(format!("gamma = {} must be in (0, 1]", self.gamma));
        }
        for (name, v) in [
            ("sigma_u", self.sigma_u),
            ("c_tr", self.c_tr),
            ("c_ols", self.c_ols),
            ("q_scale", self.q_scale),
            ("r_scale", self.r_scale),
            ("a_max", self.a_max),
            ("b_max", self.b_max),
        ] {
            if !(v > 0.0 && v.is_finite()) {
                return bad(format!("{name} = {v} must be a finite number > 0"));
            }
        }
        for (name, v) in [("delta", self.delta), ("lambda", self.lambda)] {
            if !(v >= 0.0 && v.is_finite()) {
                return bad(format!("{name} = {v} must be a finite number >= 0"));
            }
        }
        if !(self.eps > 0.0 && self.eps <= 0.5) {
            return bad(format!(
                "eps = {} must be in (0, 0.5] for the Robbins-Monro conditions",
                self.eps
            ));
        }
        if self.traj_len == 0 || self.iters == 0 || self.seeds == 0 {
            return bad("traj_len, iters and seeds must be at least 1".into());
        }
        if let Some(rho) = self.target_rho
            && !(rho > 1.0 && rho.is_finite())
        {
            return bad(format!(
                "target_rho = {rho} must be > 1 (the paper's A is unstable)"
            ));
        }
        Ok(())
    }

    /// The generator settings.
    pub fn spec(&self) -> ProblemSpec {
        ProblemSpec {
            n: self.n,
            m: self.m,
            a_max: self.a_max,
            b_max: self.b_max,
            target_rho: self.target_rho,
            q_scale: self.q_scale,
            r_scale: self.r_scale,
            gamma: self.gamma,
        }
    }

    /// The seeds of the run.
    pub fn seed_list(&self) -> Vec<u64> {
        (0..self.seeds as u64)
            .map(|s| self.first_seed + s)
            .collect()
    }

    /// Step-size constant of `method`.
    pub fn c(&self, method: Method) -> f64 {
        match method {
            Method::TrSgd => self.c_tr,
            Method::OlsSgd => self.c_ols,
        }
    }
}

/// What the certainty-equivalent controller of an iterate did.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Status {
    /// `K_i` stabilizes the true system: finite value error.
    Ok,
    /// `K_i` exists but `sqrt(g) rho(A + B K_i) >= 1` on the true system.
    Unstable,
    /// The estimate's own DARE has no stabilizing solution: no controller.
    NoGain,
    /// SGD produced a non-finite `Theta`: the run diverged.
    Diverged,
}

/// One iterate's metrics.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct IterRecord {
    /// Iteration `i` (0 is the initial estimate).
    pub iter: usize,
    /// `||P^{K_i} - P*||_2`, `inf` unless `status` is `Ok`.
    pub value_error: f64,
    /// `||Theta_i - Theta||_2`, `inf` if diverged.
    pub model_error: f64,
    /// How the controller fared.
    pub status: Status,
}

impl IterRecord {
    /// Iterate `iter` of a run whose `Theta` has diverged: both errors infinite.
    pub fn diverged(iter: usize) -> Self {
        Self {
            iter,
            value_error: f64::INFINITY,
            model_error: f64::INFINITY,
            status: Status::Diverged,
        }
    }
}

/// The true problem of one seed with its optimum and the shared initial estimate.
#[derive(Debug, Clone)]
pub struct SeedProblem {
    /// The seed.
    pub seed: u64,
    /// True system and costs.
    pub truth: Lqr,
    /// `P*` and `K*`.
    pub optimum: DareSolution,
    /// `Theta_0`.
    pub theta0: Mat<f64>,
    /// `rho(A)` of the true system.
    pub rho_a: f64,
}

/// Draw seed `seed`'s problem: stream 0 of `ChaCha8(seed)` makes the system and
/// the perturbation; stream 1 (see [`run_method`]) makes the trajectories.
pub fn seed_problem(cfg: &OnlineConfig, seed: u64) -> Result<SeedProblem> {
    cfg.validate()?;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let truth = random_problem(&cfg.spec(), &mut rng)?;
    let optimum = solve_dare(&truth)?;
    let theta0 = perturbed_estimate(&truth, cfg.delta, &mut rng)?;
    let rho_a = spectral_radius(truth.a.as_ref())?;
    Ok(SeedProblem {
        seed,
        truth,
        optimum,
        theta0,
        rho_a,
    })
}

/// Value error of the gain `k` on the true system: `||P^K - P*||_2`, or `None`
/// when the discounted closed loop is unstable (infinite cost).
pub fn value_error(truth: &Lqr, p_star: &Mat<f64>, k: &Mat<f64>) -> Result<Option<f64>> {
    match gain_value(truth, k.as_ref()) {
        Ok(pk) => {
            let diff = &pk - p_star;
            Ok(Some(sym_spectral_norm(diff.as_ref())?))
        }
        Err(LqrError::Unstable(_)) => Ok(None),
        Err(e) => Err(e),
    }
}

/// Run one method on one seed's problem with step constant `c`; calls
/// `progress(1)` after each iteration. Returns `iters + 1` records
/// (iterates `0..=iters`).
pub fn run_method(
    cfg: &OnlineConfig,
    sp: &SeedProblem,
    method: Method,
    c: f64,
    progress: &(dyn Fn(u64) + Sync),
) -> Result<Vec<IterRecord>> {
    let truth = &sp.truth;
    let theta_star = hstack(truth.a.as_ref(), truth.b.as_ref());
    let mut data_rng = ChaCha8Rng::seed_from_u64(sp.seed);
    data_rng.set_stream(1);

    let mut theta = sp.theta0.clone();
    // TR-SGD needs a P_i; if an estimate's DARE fails, it keeps the last one.
    let mut p_last: Option<Mat<f64>> = None;
    let mut records = Vec::with_capacity(cfg.iters + 1);
    let mut diverged = false;
    for i in 0..=cfg.iters {
        if diverged || !all_finite(theta.as_ref()) {
            diverged = true;
            records.push(IterRecord::diverged(i));
            progress(1);
            continue;
        }
        // An eigen/singular-value solver that fails on a finite Theta means
        // entries so large that the run has numerically diverged.
        let model_error = match spectral_norm((&theta - &theta_star).as_ref()) {
            Ok(v) => v,
            Err(LqrError::Decomposition(_)) => {
                diverged = true;
                records.push(IterRecord::diverged(i));
                progress(1);
                continue;
            }
            Err(e) => return Err(e),
        };
        let estimate = with_theta(truth, theta.as_ref());
        let (value_error, status) = match solve_dare(&estimate) {
            Ok(sol) => {
                // A gain so large that the eigensolver fails on A + B K is
                // as far from stabilizing as it gets: count it as unstable.
                let ve = match value_error(truth, &sp.optimum.p, &sol.gain) {
                    Err(LqrError::Decomposition(_)) => None,
                    other => other?,
                };
                p_last = Some(sol.p);
                match ve {
                    Some(v) => (v, Status::Ok),
                    None => (f64::INFINITY, Status::Unstable),
                }
            }
            // The estimate has no usable certainty-equivalent controller: not
            // stabilizable, no convergence, or so far off that R + g B'PB is not
            // numerically positive definite. A real outcome of SGD, not a bug.
            Err(
                LqrError::NotStabilizable { .. }
                | LqrError::NoConvergence { .. }
                | LqrError::NotPositiveDefinite(_)
                | LqrError::NonFinite(_)
                | LqrError::Decomposition(_),
            ) => (f64::INFINITY, Status::NoGain),
            Err(e) => return Err(e),
        };
        records.push(IterRecord {
            iter: i,
            value_error,
            model_error,
            status,
        });
        if i == cfg.iters {
            progress(1);
            break;
        }

        let tau = sample_trajectory(truth, cfg.traj_len, cfg.sigma_u, &mut data_rng);
        let grad = match method {
            Method::OlsSgd => ols_gradient(theta.as_ref(), &tau, cfg.lambda),
            Method::TrSgd => {
                let p = p_last
                    .as_ref()
                    .expect("Theta_0 has a solvable DARE by construction");
                tr_gradient(theta.as_ref(), &tau, p.as_ref(), cfg.lambda)
            }
        };
        let alpha = step_size(c, cfg.eps, i);
        theta -= faer::Scale(alpha) * &grad;
        if !frob(theta.as_ref()).is_finite() {
            diverged = true;
        }
        progress(1);
    }
    Ok(records)
}

/// Each method's records on one seed.
pub type MethodRuns = Vec<(Method, Vec<IterRecord>)>;

/// Both methods on one seed, with the step constants of `cfg`.
pub fn run_seed(
    cfg: &OnlineConfig,
    seed: u64,
    progress: &(dyn Fn(u64) + Sync),
) -> Result<(SeedProblem, MethodRuns)> {
    let sp = seed_problem(cfg, seed)?;
    let mut out = Vec::new();
    for method in Method::ALL {
        out.push((
            method,
            run_method(cfg, &sp, method, cfg.c(method), progress)?,
        ));
    }
    Ok((sp, out))
}
