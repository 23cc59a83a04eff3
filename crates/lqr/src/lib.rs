//! # trmrl-lqr
//!
//! Exact linear-quadratic control for the online-LQR half of "On Task-Relevant
//! Loss Functions in Meta-Reinforcement Learning and Online LQR":
//!
//! * [`riccati`]: the discounted DARE, by structure-preserving doubling
//!   ([`solve_dare`]) and warm-started Newton-Hewer ([`solve_dare_warm`]);
//! * [`lyapunov`]: the discounted Lyapunov equation `P = W + g A'PA`;
//! * [`linalg`]: spectral radius and norm, PBH controllability/stabilizability;
//! * [`problem`]: the paper's random problem and rank-one initial estimate;
//! * [`learn`]: trajectories, the OLS and task-relevant losses and their
//!   closed-form gradients;
//! * [`online`]: OLS-SGD and TR-SGD with certainty-equivalent control;
//! * [`sweep`]: the step-size fairness protocol.
//!
//! Conventions (DESIGN.md §2): `x' = A x + B u`, `Theta = [A B]`,
//! `z = [x; u]`, cost `x'Qx + u'Ru`, `u = K x` with
//! `K = -g (R + g B'PB)^{-1} B'PA`. No neural network, no simulator.

pub mod error;
pub mod learn;
pub mod linalg;
pub mod lyapunov;
pub mod online;
pub mod problem;
pub mod riccati;
pub mod sweep;

pub use error::{LqrError, Result};
pub use lyapunov::{LyapunovSolution, solve_discounted_lyapunov};
pub use online::{IterRecord, Method, OnlineConfig, Status};
pub use riccati::{
    DareSolution, Lqr, dare_residual, gain, gain_value, solve_dare, solve_dare_warm, solve_online,
};
