//! Errors of the LQR solvers and learners. Every variant's message names the
//! problem and, where there is one, the fix.

use thiserror::Error;

/// What can go wrong in a solver or in the online-learning loop.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum LqrError {
    /// Matrices whose shapes do not fit together.
    #[error("shape mismatch: {0}")]
    Shape(String),
    /// NaN or infinity in an input matrix.
    #[error("non-finite entry (NaN or inf) in {0}")]
    NonFinite(&'static str),
    /// A matrix that must be symmetric is not (relative asymmetry given).
    #[error("{name} is not symmetric (relative asymmetry {asym:.2e}); pass a symmetric matrix")]
    NotSymmetric {
        /// Which matrix.
        name: &'static str,
        /// `||M - M'||_F / ||M||_F`.
        asym: f64,
    },
    /// `R` (or `R + g B'PB`) is not positive definite.
    #[error("{0} is not positive definite; the control cost R must be symmetric positive definite")]
    NotPositiveDefinite(&'static str),
    /// `Q` has a negative eigenvalue.
    #[error(
        "Q is not positive semidefinite; the state cost must be symmetric positive semidefinite"
    )]
    NotPositiveSemidefinite,
    /// The discount is outside `(0, 1]`.
    #[error("discount gamma = {0} is outside (0, 1]")]
    BadDiscount(f64),
    /// Some mode of `sqrt(g) A` with modulus at least one cannot be moved by `B`.
    #[error(
        "(sqrt(gamma) A, sqrt(gamma) B) is not stabilizable: the mode at eigenvalue {re:.6}{im:+.6}i (|lambda| = {modulus:.6}) is not reachable from B (PBH margin {margin:.2e}); no controller has finite cost"
    )]
    NotStabilizable {
        /// Real part of the offending eigenvalue of `sqrt(g) A`.
        re: f64,
        /// Imaginary part.
        im: f64,
        /// Its modulus.
        modulus: f64,
        /// Smallest singular value of `[sqrt(g)A - lambda I, sqrt(g)B]`.
        margin: f64,
    },
    /// `sqrt(g) rho(A) >= 1`: the discounted Lyapunov sum diverges.
    #[error(
        "the discounted system is unstable: sqrt(gamma) * rho(A) = {0:.6} >= 1, so the cost is infinite"
    )]
    Unstable(f64),
    /// An iteration stopped before reaching its tolerance.
    #[error(
        "{method} did not converge in {iterations} iterations (last relative change {last_change:.2e})"
    )]
    NoConvergence {
        /// Which solver.
        method: &'static str,
        /// Iterations run.
        iterations: usize,
        /// Last relative change of the iterate.
        last_change: f64,
    },
    /// The warm-start gain does not stabilize the system it is meant for.
    #[error(
        "the warm-start gain does not stabilize the discounted closed loop (sqrt(gamma) rho(A + B K) = {0:.6}); solve from scratch"
    )]
    WarmStartUnstable(f64),
    /// An eigenvalue or singular value routine failed.
    #[error("eigen/singular value decomposition failed to converge: {0}")]
    Decomposition(String),
    /// A setting of the experiment or generator is invalid.
    #[error("invalid setting: {0}")]
    Config(String),
}

/// Shorthand used across the crate.
pub type Result<T> = std::result::Result<T, LqrError>;
