//! The solvers against closed forms, series, each other, and every error path.

use faer::Mat;
use proptest::prelude::*;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use trmrl_lqr::linalg::{
    is_controllable, is_stabilizable, spectral_norm, spectral_radius, sym_eig_range,
};
use trmrl_lqr::lyapunov::lyapunov_residual;
use trmrl_lqr::problem::{ProblemSpec, random_problem};
use trmrl_lqr::riccati::closed_loop_radius;
use trmrl_lqr::{
    Lqr, LqrError, dare_residual, gain_value, solve_dare, solve_dare_warm,
    solve_discounted_lyapunov, solve_online,
};

fn mat(rows: &[&[f64]]) -> Mat<f64> {
    Mat::from_fn(rows.len(), rows[0].len(), |i, j| rows[i][j])
}

fn scalar(a: f64, b: f64, q: f64, r: f64, gamma: f64) -> Lqr {
    Lqr {
        a: mat(&[&[a]]),
        b: mat(&[&[b]]),
        q: mat(&[&[q]]),
        r: mat(&[&[r]]),
        gamma,
    }
}

fn max_abs_diff(x: &Mat<f64>, y: &Mat<f64>) -> f64 {
    let mut d = 0f64;
    for i in 0..x.nrows() {
        for j in 0..x.ncols() {
            d = d.max((x[(i, j)] - y[(i, j)]).abs());
        }
    }
    d
}

/// The positive root of `g b^2 p^2 + (r - g q b^2 - g a^2 r) p - q r = 0`,
/// the scalar discounted DARE multiplied out.
fn scalar_p(a: f64, b: f64, q: f64, r: f64, g: f64) -> f64 {
    let lin = r - g * q * b * b - g * a * a * r;
    (-lin + (lin * lin + 4.0 * g * b * b * q * r).sqrt()) / (2.0 * g * b * b)
}

#[test]
fn scalar_dare_matches_closed_form() {
    for &(a, b, q, r, g) in &[
        (2.0, 1.0, 1.0, 1.0, 0.9),
        (0.5, 0.3, 2.0, 0.1, 1.0),
        (3.0, 0.1, 1.0, 1.0, 0.95),
        (-1.5, 2.0, 0.5, 3.0, 0.5),
    ] {
        let lqr = scalar(a, b, q, r, g);
        let sol = solve_dare(&lqr).unwrap();
        let p = scalar_p(a, b, q, r, g);
        assert!(
            (sol.p[(0, 0)] - p).abs() <= 1e-10 * p,
            "a={a}: {} vs {p}",
            sol.p[(0, 0)]
        );
        // K = -g b p a / (r + g b^2 p), and the closed loop is stable under the discount.
        let k = -g * b * p * a / (r + g * b * b * p);
        assert!((sol.gain[(0, 0)] - k).abs() <= 1e-10 * (1.0 + k.abs()));
        assert!(g.sqrt() * (a + b * k).abs() < 1.0);
        assert!(sol.residual < 1e-12);
    }
}

#[test]
fn discount_alone_can_stabilize() {
    // B = 0: no control, so the DARE is the Lyapunov equation p = q + g a^2 p,
    // solvable exactly when sqrt(g) |a| < 1.
    let lqr = scalar(2.0, 0.0, 1.0, 1.0, 0.2);
    let sol = solve_dare(&lqr).unwrap();
    assert!((sol.p[(0, 0)] - 1.0 / (1.0 - 0.2 * 4.0)).abs() < 1e-10);
    let err = solve_dare(&scalar(2.0, 0.0, 1.0, 1.0, 0.3)).unwrap_err();
    assert!(matches!(err, LqrError::NotStabilizable { .. }), "{err}");
}

fn spec(n: usize, m: usize, rho: Option<f64>, gamma: f64) -> ProblemSpec {
    ProblemSpec {
        n,
        m,
        a_max: 0.3,
        b_max: 0.1,
        target_rho: rho,
        q_scale: 1.0,
        r_scale: 1.0,
        gamma,
    }
}

#[test]
fn twenty_dimensional_problems_solve_to_small_residual() {
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    for _ in 0..5 {
        let lqr = random_problem(&spec(20, 20, None, 0.9), &mut rng).unwrap();
        assert!(spectral_radius(lqr.a.as_ref()).unwrap() > 1.0);
        let sol = solve_dare(&lqr).unwrap();
        assert!(sol.residual < 1e-10, "residual {}", sol.residual);
        assert!(dare_residual(&lqr, sol.p.as_ref()).unwrap() < 1e-10);
        let (lo, _) = sym_eig_range(sol.p.as_ref()).unwrap();
        assert!(lo >= 1.0 - 1e-9, "P >= Q = I, smallest eigenvalue {lo}");
        assert!(closed_loop_radius(&lqr, sol.gain.as_ref()).unwrap() < 1.0);
        // P is the value of its own gain.
        let pk = gain_value(&lqr, sol.gain.as_ref()).unwrap();
        assert!(max_abs_diff(&pk, &sol.p) < 1e-8 * spectral_norm(sol.p.as_ref()).unwrap());
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(24))]

    /// SDA from scratch and Newton-Hewer from a perturbed optimal gain agree.
    #[test]
    fn sda_and_newton_agree(seed in 0u64..10_000, n in 1usize..8, m in 1usize..5, gamma in 0.5f64..1.0) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let lqr = random_problem(&spec(n, m, Some(1.3), gamma), &mut rng).unwrap();
        let sol = solve_dare(&lqr).unwrap();
        prop_assert!(sol.residual < 1e-9);
        let k0 = Mat::from_fn(m, n, |i, j| sol.gain[(i, j)] * (1.0 + 0.01 * ((i + 2 * j) % 3) as f64));
        if closed_loop_radius(&lqr, k0.as_ref()).unwrap() < 1.0 {
            let warm = solve_dare_warm(&lqr, k0.as_ref()).unwrap();
            let scale = spectral_norm(sol.p.as_ref()).unwrap();
            prop_assert!(max_abs_diff(&warm.p, &sol.p) < 1e-8 * scale);
            prop_assert!(warm.iterations <= 8);
        }
    }
}

#[test]
fn warm_start_from_an_unstable_gain_is_reported_and_online_falls_back() {
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let lqr = random_problem(&spec(6, 3, Some(3.0), 0.9), &mut rng).unwrap();
    let zero = Mat::<f64>::zeros(3, 6); // sqrt(0.9) * 3 > 1: the open loop is unstable
    let err = solve_dare_warm(&lqr, zero.as_ref()).unwrap_err();
    assert!(matches!(err, LqrError::WarmStartUnstable(_)), "{err}");
    let sol = solve_online(&lqr, Some(zero.as_ref())).unwrap();
    assert!(sol.residual < 1e-10);
}

#[test]
fn bad_inputs_are_errors_with_a_named_problem() {
    let good = scalar(1.2, 1.0, 1.0, 1.0, 0.9);
    let mut bad = good.clone();
    bad.b = Mat::zeros(2, 1);
    assert!(matches!(solve_dare(&bad), Err(LqrError::Shape(_))));
    let mut bad = good.clone();
    bad.r = mat(&[&[-1.0]]);
    assert!(matches!(
        solve_dare(&bad),
        Err(LqrError::NotPositiveDefinite("R"))
    ));
    let mut bad = good.clone();
    bad.q = mat(&[&[-1.0]]);
    assert!(matches!(
        solve_dare(&bad),
        Err(LqrError::NotPositiveSemidefinite)
    ));
    let mut bad = good.clone();
    bad.a[(0, 0)] = f64::NAN;
    assert!(matches!(solve_dare(&bad), Err(LqrError::NonFinite(_))));
    for g in [0.0, -0.5, 1.5, f64::NAN] {
        let mut bad = good.clone();
        bad.gamma = g;
        assert!(
            matches!(solve_dare(&bad), Err(LqrError::BadDiscount(_))),
            "gamma {g}"
        );
    }
    let q_asym = Lqr {
        a: Mat::identity(2, 2),
        b: Mat::identity(2, 2),
        q: mat(&[&[1.0, 0.5], &[0.0, 1.0]]),
        r: Mat::identity(2, 2),
        gamma: 1.0,
    };
    assert!(matches!(
        solve_dare(&q_asym),
        Err(LqrError::NotSymmetric { name: "Q", .. })
    ));
    // Mode 2 of A is not reachable from B: not stabilizable, and the error names it.
    let unstab = Lqr {
        a: mat(&[&[2.0, 0.0], &[0.0, 0.5]]),
        b: mat(&[&[0.0], &[1.0]]),
        q: Mat::identity(2, 2),
        r: mat(&[&[1.0]]),
        gamma: 1.0,
    };
    assert!(!is_stabilizable(unstab.a.as_ref(), unstab.b.as_ref()).unwrap());
    match solve_dare(&unstab) {
        Err(LqrError::NotStabilizable { modulus, .. }) => assert!((modulus - 2.0).abs() < 1e-12),
        other => panic!("expected NotStabilizable, got {other:?}"),
    }
    let msg = solve_dare(&unstab).unwrap_err().to_string();
    assert!(msg.contains("stabiliz"), "{msg}");
}

#[test]
fn controllability_helpers() {
    let a = mat(&[&[1.0, 1.0], &[0.0, 1.0]]);
    assert!(is_controllable(a.as_ref(), mat(&[&[0.0], &[1.0]]).as_ref()).unwrap());
    assert!(!is_controllable(a.as_ref(), mat(&[&[1.0], &[0.0]]).as_ref()).unwrap());
    // A stable unreachable mode keeps the pair stabilizable.
    let a = mat(&[&[0.5, 0.0], &[0.0, 2.0]]);
    let b = mat(&[&[0.0], &[1.0]]);
    assert!(!is_controllable(a.as_ref(), b.as_ref()).unwrap());
    assert!(is_stabilizable(a.as_ref(), b.as_ref()).unwrap());
    // Spectral radius of a rotation by 90 degrees scaled by 3 is 3 (complex pair).
    let rot = mat(&[&[0.0, -3.0], &[3.0, 0.0]]);
    assert!((spectral_radius(rot.as_ref()).unwrap() - 3.0).abs() < 1e-12);
    assert!(
        (spectral_norm(mat(&[&[3.0, 0.0], &[4.0, 0.0]]).as_ref()).unwrap() - 5.0).abs() < 1e-12
    );
}

#[test]
fn lyapunov_matches_its_series_and_reports_instability() {
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let lqr = random_problem(&spec(8, 2, Some(1.05), 0.8), &mut rng).unwrap();
    let (a, w, g) = (lqr.a.clone(), lqr.q.clone(), 0.8);
    let sol = solve_discounted_lyapunov(a.as_ref(), w.as_ref(), g).unwrap();
    assert!(lyapunov_residual(a.as_ref(), w.as_ref(), g, sol.p.as_ref()) < 1e-12);
    // P = sum_k g^k (A')^k W A^k; sqrt(0.8) * 1.05 = 0.94, so 2000 terms suffice.
    let mut sum = Mat::<f64>::zeros(8, 8);
    let mut term = w.clone();
    for _ in 0..2000 {
        sum += &term;
        term = faer::Scale(g) * (a.transpose() * &term * &a);
    }
    assert!(max_abs_diff(&sum, &sol.p) < 1e-9 * spectral_norm(sum.as_ref()).unwrap());
    // Just past the edge: sqrt(g) rho(A) = 1.001.
    let g_bad = (1.001f64 / 1.05).powi(2);
    match solve_discounted_lyapunov(a.as_ref(), w.as_ref(), g_bad) {
        Err(LqrError::Unstable(r)) => assert!((r - 1.001).abs() < 1e-9, "{r}"),
        other => panic!("expected Unstable, got {other:?}"),
    }
    assert!(matches!(
        solve_discounted_lyapunov(a.as_ref(), Mat::<f64>::zeros(3, 3).as_ref(), g),
        Err(LqrError::Shape(_))
    ));
}

#[test]
fn value_of_an_unstable_gain_is_an_error_not_a_number() {
    let lqr = scalar(2.0, 1.0, 1.0, 1.0, 1.0);
    let k = mat(&[&[0.0]]);
    assert!(matches!(
        gain_value(&lqr, k.as_ref()),
        Err(LqrError::Unstable(_))
    ));
}
