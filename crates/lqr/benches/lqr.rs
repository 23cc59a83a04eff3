//! Solver and online-loop timings: `cargo bench -p trmrl-lqr`.
//! The SciPy side of the comparison is `scripts/bench_lqr.py`.

use criterion::{BenchmarkId, Criterion, criterion_group, criterion_main};
use faer::Mat;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use std::hint::black_box;
use trmrl_lqr::learn::{sample_trajectory, tr_gradient};
use trmrl_lqr::online::{OnlineConfig, seed_problem, value_error};
use trmrl_lqr::problem::{ProblemSpec, random_problem, with_theta};
use trmrl_lqr::{Lqr, solve_dare, solve_dare_warm, solve_discounted_lyapunov};

/// The distribution `trmrl lqr bench` and `scripts/bench_lqr.py` use.
fn problem(n: usize) -> Lqr {
    let spec = ProblemSpec::benchmark(n, 0.9);
    random_problem(&spec, &mut ChaCha8Rng::seed_from_u64(7)).unwrap()
}

fn solvers(c: &mut Criterion) {
    let mut g = c.benchmark_group("dare");
    g.sample_size(20);
    for n in [20, 50, 100, 200] {
        let lqr = problem(n);
        g.bench_with_input(BenchmarkId::new("sda", n), &lqr, |b, lqr| {
            b.iter(|| solve_dare(black_box(lqr)).unwrap())
        });
        let sol = solve_dare(&lqr).unwrap();
        let k0 = Mat::from_fn(n, n, |i, j| {
            sol.gain[(i, j)] * (1.0 + 1e-3 * ((i * 7 + j * 3) % 5) as f64)
        });
        g.bench_with_input(BenchmarkId::new("newton-warm", n), &lqr, |b, lqr| {
            b.iter(|| solve_dare_warm(black_box(lqr), k0.as_ref()).unwrap())
        });
    }
    g.finish();
    let mut g = c.benchmark_group("lyapunov");
    g.sample_size(20);
    for n in [20, 50, 100, 200] {
        let lqr = problem(n);
        let rho = trmrl_lqr::linalg::spectral_radius(lqr.a.as_ref()).unwrap();
        let a = Mat::from_fn(n, n, |i, j| lqr.a[(i, j)] * 0.9 / rho);
        g.bench_with_input(BenchmarkId::new("smith", n), &a, |b, a| {
            b.iter(|| {
                solve_discounted_lyapunov(black_box(a.as_ref()), lqr.q.as_ref(), 0.9).unwrap()
            })
        });
    }
    g.finish();
}

/// One TR-SGD iteration of the paper's experiment at n = m = 20: a trajectory,
/// the gradient, the DARE of the new estimate (doubling, as the online loop
/// does), and the value of its gain on the true system.
fn online_iteration(c: &mut Criterion) {
    let cfg = OnlineConfig {
        target_rho: Some(1.1),
        ..Default::default()
    };
    let sp = seed_problem(&cfg, 0).unwrap();
    let est = with_theta(&sp.truth, sp.theta0.as_ref());
    let sol = solve_dare(&est).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    c.bench_function("tr-sgd iteration n=20", |b| {
        b.iter(|| {
            let tau = sample_trajectory(&sp.truth, 10, 1.0, &mut rng);
            let grad = tr_gradient(sp.theta0.as_ref(), &tau, sol.p.as_ref(), 1e-5);
            let theta = &sp.theta0 - faer::Scale(1e-6) * &grad;
            let next = solve_dare(&with_theta(&sp.truth, theta.as_ref())).unwrap();
            value_error(&sp.truth, &sp.optimum.p, &next.gain).unwrap()
        })
    });
}

criterion_group!(benches, solvers, online_iteration);
criterion_main!(benches);
