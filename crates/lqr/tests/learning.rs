//! The learners: gradients against finite differences, the Appendix B orbit,
//! the generator's promises, and reproducibility of the online runs.

use faer::Mat;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use trmrl_lqr::learn::{
    ols_gradient, ols_loss, sample_trajectory, tr_errors, tr_gradient, tr_loss,
};
use trmrl_lqr::linalg::{hstack, is_controllable, spectral_norm, spectral_radius};
use trmrl_lqr::online::{Method, OnlineConfig, Status, run_method, run_seed, seed_problem};
use trmrl_lqr::problem::{ProblemSpec, perturbed_estimate, random_problem, with_theta};
use trmrl_lqr::{Lqr, solve_dare};

fn spec(n: usize, m: usize, rho: Option<f64>) -> ProblemSpec {
    ProblemSpec {
        n,
        m,
        a_max: 0.3,
        b_max: 0.1,
        target_rho: rho,
        q_scale: 1.0,
        r_scale: 1.0,
        gamma: 0.9,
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

fn setup(seed: u64) -> (Lqr, Mat<f64>, trmrl_lqr::learn::Trajectory, Mat<f64>) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let truth = random_problem(&spec(5, 3, Some(1.2)), &mut rng).unwrap();
    let theta = perturbed_estimate(&truth, 0.3, &mut rng).unwrap();
    let tau = sample_trajectory(&truth, 10, 1.0, &mut rng);
    let p = solve_dare(&with_theta(&truth, theta.as_ref())).unwrap().p;
    (truth, theta, tau, p)
}

/// Central differences of `f` at `theta`, entry by entry.
fn numeric_gradient(theta: &Mat<f64>, f: impl Fn(&Mat<f64>) -> f64) -> Mat<f64> {
    Mat::from_fn(theta.nrows(), theta.ncols(), |i, j| {
        let h = 1e-6 * (1.0 + theta[(i, j)].abs());
        let mut plus = theta.clone();
        plus[(i, j)] += h;
        let mut minus = theta.clone();
        minus[(i, j)] -= h;
        (f(&plus) - f(&minus)) / (2.0 * h)
    })
}

#[test]
fn ols_gradient_matches_finite_differences() {
    for seed in 0..3 {
        let (_, theta, tau, _) = setup(seed);
        let g = ols_gradient(theta.as_ref(), &tau, 1e-3);
        let num = numeric_gradient(&theta, |t| ols_loss(t.as_ref(), &tau, 1e-3));
        let scale = spectral_norm(num.as_ref()).unwrap();
        assert!(
            max_abs_diff(&g, &num) < 1e-6 * scale,
            "seed {seed}: {}",
            max_abs_diff(&g, &num)
        );
    }
}

#[test]
fn tr_gradient_matches_finite_differences_away_from_kinks() {
    for seed in 0..3 {
        let (_, theta, tau, p) = setup(seed);
        let e = tr_errors(theta.as_ref(), &tau, p.as_ref());
        // |.| is smooth where no e_k is near 0; the perturbation makes them large.
        let scale_e: f64 = e.iter().map(|x| x.abs()).fold(0.0, f64::max);
        assert!(
            e.iter().all(|x| x.abs() > 1e-4 * scale_e),
            "a kink is too close for this seed"
        );
        let g = tr_gradient(theta.as_ref(), &tau, p.as_ref(), 1e-3);
        let num = numeric_gradient(&theta, |t| tr_loss(t.as_ref(), &tau, p.as_ref(), 1e-3));
        let scale = spectral_norm(num.as_ref()).unwrap();
        assert!(
            max_abs_diff(&g, &num) < 1e-6 * scale,
            "seed {seed}: {}",
            max_abs_diff(&g, &num)
        );
    }
}

/// A random orthogonal matrix (QR of a Gaussian matrix).
fn random_orthogonal(n: usize, rng: &mut ChaCha8Rng) -> Mat<f64> {
    use rand_distr::{Distribution, StandardNormal};
    let g = Mat::<f64>::from_fn(n, n, |_, _| StandardNormal.sample(rng));
    g.qr().compute_Q()
}

/// `P^{1/2}` and `P^{-1/2}` of a symmetric positive definite `P`.
fn sqrt_and_inv_sqrt(p: &Mat<f64>) -> (Mat<f64>, Mat<f64>) {
    let eig = p.self_adjoint_eigen(faer::Side::Lower).unwrap();
    let (u, s) = (eig.U(), eig.S());
    let n = p.nrows();
    let d = Mat::from_fn(n, n, |i, j| if i == j { s[i].sqrt() } else { 0.0 });
    let dinv = Mat::from_fn(n, n, |i, j| if i == j { 1.0 / s[i].sqrt() } else { 0.0 });
    (u * &d * u.transpose(), u * &dinv * u.transpose())
}

/// Appendix B: every `Theta' = P*^{-1/2} V P*^{1/2} Theta` with `V` orthogonal
/// has zero TR loss on the true data, the same DARE solution and the same gain,
/// yet can be far from `Theta`. The TR loss cannot tell these models apart,
/// and it does not need to: they induce the optimal controller.
#[test]
fn appendix_b_orbit_has_zero_tr_loss_and_the_optimal_gain() {
    let mut rng = ChaCha8Rng::seed_from_u64(21);
    let truth = random_problem(&spec(6, 4, None), &mut rng).unwrap();
    let opt = solve_dare(&truth).unwrap();
    let theta = hstack(truth.a.as_ref(), truth.b.as_ref());
    let (half, inv_half) = sqrt_and_inv_sqrt(&opt.p);
    let v = random_orthogonal(6, &mut rng);
    let orbit = &inv_half * &v * &half * &theta;
    let tau = sample_trajectory(&truth, 10, 1.0, &mut rng);

    let e_true = tr_errors(theta.as_ref(), &tau, opt.p.as_ref());
    let e_orbit = tr_errors(orbit.as_ref(), &tau, opt.p.as_ref());
    let size: f64 = (0..tau.len())
        .map(|k| (0..6).map(|i| tau.x_next[(i, k)].powi(2)).sum::<f64>())
        .sum::<f64>();
    for (a, b) in e_true.iter().zip(&e_orbit) {
        assert!(
            a.abs() < 1e-9 * size && b.abs() < 1e-9 * size,
            "TR errors {a} {b}"
        );
    }
    let model_error = spectral_norm((&orbit - &theta).as_ref()).unwrap();
    assert!(
        model_error > 0.1,
        "the orbit point should be far from Theta, got {model_error}"
    );

    let sol = solve_dare(&with_theta(&truth, orbit.as_ref())).unwrap();
    let scale = spectral_norm(opt.p.as_ref()).unwrap();
    assert!(max_abs_diff(&sol.p, &opt.p) < 1e-8 * scale);
    assert!(
        max_abs_diff(&sol.gain, &opt.gain)
            < 1e-8 * (1.0 + spectral_norm(opt.gain.as_ref()).unwrap())
    );
    // OLS does see the difference.
    assert!(
        ols_loss(orbit.as_ref(), &tau, 0.0) > 1e3 * ols_loss(theta.as_ref(), &tau, 0.0).max(1e-300)
    );
}

#[test]
fn generator_keeps_its_promises() {
    let mut rng = ChaCha8Rng::seed_from_u64(8);
    for _ in 0..5 {
        let raw = random_problem(&spec(20, 20, None), &mut rng).unwrap();
        let rho = spectral_radius(raw.a.as_ref()).unwrap();
        assert!(rho > 1.0 && is_controllable(raw.a.as_ref(), raw.b.as_ref()).unwrap());
        assert!(
            raw.a
                .col_iter()
                .flat_map(|c| c.iter().copied().collect::<Vec<_>>())
                .all(|x| (0.0..=0.3).contains(&x))
        );
        let scaled = random_problem(&spec(20, 20, Some(1.1)), &mut rng).unwrap();
        assert!((spectral_radius(scaled.a.as_ref()).unwrap() - 1.1).abs() < 1e-10);
        let theta0 = perturbed_estimate(&raw, 0.5, &mut rng).unwrap();
        let d = &theta0 - hstack(raw.a.as_ref(), raw.b.as_ref());
        // delta * a b' with unit a, b has spectral norm delta and rank one.
        assert!((spectral_norm(d.as_ref()).unwrap() - 0.5).abs() < 1e-12);
        let sv = d.singular_values().unwrap();
        assert!(sv[1] < 1e-12);
    }
}

fn small_cfg() -> OnlineConfig {
    OnlineConfig {
        n: 4,
        m: 3,
        iters: 200,
        seeds: 3,
        target_rho: Some(1.2),
        c_tr: 1e-3,
        c_ols: 1e-2,
        ..Default::default()
    }
}

#[test]
fn runs_are_reproducible_and_record_every_iterate() {
    let cfg = small_cfg();
    let nothing = |_| {};
    let (sp, a) = run_seed(&cfg, 4, &nothing).unwrap();
    let (_, b) = run_seed(&cfg, 4, &nothing).unwrap();
    assert_eq!(a, b);
    for (_, recs) in &a {
        assert_eq!(recs.len(), cfg.iters + 1);
        assert!((recs[0].model_error - cfg.delta).abs() < 1e-12);
        assert_eq!(
            recs[0].value_error, a[0].1[0].value_error,
            "both methods start from the same Theta_0"
        );
    }
    // Another seed, another problem.
    let (sp2, _) = run_seed(&cfg, 5, &nothing).unwrap();
    assert!(max_abs_diff(&sp.truth.a, &sp2.truth.a) > 0.0);
}

/// The paper's 20-dimensional setting with `rho(A)` rescaled to 1.1 and each
/// method at its tuned step constant: both must improve on `Theta_0`.
#[test]
fn ols_sgd_learns_the_model_and_tr_sgd_learns_the_value() {
    let cfg = OnlineConfig {
        iters: 600,
        target_rho: Some(1.1),
        ..Default::default()
    };
    let nothing = |_| {};
    let (mut tr_first, mut tr_last) = (vec![], vec![]);
    for seed in 0..3 {
        let sp = seed_problem(&cfg, seed).unwrap();
        let ols = run_method(&cfg, &sp, Method::OlsSgd, 1e-1, &nothing).unwrap();
        let (first, last) = (ols[0], ols[cfg.iters]);
        assert!(
            last.model_error < 0.8 * first.model_error,
            "seed {seed}: OLS model error {} -> {}",
            first.model_error,
            last.model_error
        );
        assert!(
            last.value_error < first.value_error,
            "seed {seed}: OLS value error {} -> {}",
            first.value_error,
            last.value_error
        );
        let tr = run_method(&cfg, &sp, Method::TrSgd, 1e-2, &nothing).unwrap();
        assert_eq!(tr[cfg.iters].status, Status::Ok);
        tr_first.push(tr[0].value_error);
        tr_last.push(tr[cfg.iters].value_error);
    }
    let med = |v: &[f64]| trmrl_lqr::sweep::median(v);
    assert!(
        med(&tr_last) < med(&tr_first),
        "TR value error {tr_first:?} -> {tr_last:?}"
    );
}

#[test]
fn a_step_size_that_explodes_is_reported_as_divergence() {
    let cfg = OnlineConfig {
        iters: 50,
        ..small_cfg()
    };
    let sp = seed_problem(&cfg, 0).unwrap();
    let recs = run_method(&cfg, &sp, Method::OlsSgd, 1e6, &|_| {}).unwrap();
    let last = recs.last().unwrap();
    assert!(!last.value_error.is_finite());
    assert!(matches!(
        last.status,
        Status::Diverged | Status::NoGain | Status::Unstable
    ));
}

#[test]
fn invalid_configs_name_the_key() {
    for (cfg, key) in [
        (
            OnlineConfig {
                gamma: 1.5,
                ..Default::default()
            },
            "gamma",
        ),
        (
            OnlineConfig {
                n: 0,
                ..Default::default()
            },
            "n =",
        ),
        (
            OnlineConfig {
                c_tr: -1.0,
                ..Default::default()
            },
            "c_tr",
        ),
        (
            OnlineConfig {
                eps: 0.0,
                ..Default::default()
            },
            "eps",
        ),
        (
            OnlineConfig {
                target_rho: Some(0.9),
                ..Default::default()
            },
            "target_rho",
        ),
        (
            OnlineConfig {
                sigma_u: f64::NAN,
                ..Default::default()
            },
            "sigma_u",
        ),
    ] {
        let msg = cfg.validate().unwrap_err().to_string();
        assert!(msg.contains(key), "{msg} should name {key}");
    }
    assert!(
        toml::from_str::<OnlineConfig>("nn = 3").is_err(),
        "unknown keys are rejected"
    );
}
