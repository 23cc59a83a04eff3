//! Agreement with SciPy (`scripts/lqr_fixtures.py` made `fixtures/scipy.json`):
//! `solve_discrete_are` (Schur/QZ) and `solve_discrete_lyapunov`.

use faer::Mat;
use serde::Deserialize;
use trmrl_lqr::linalg::{from_rows, spectral_norm};
use trmrl_lqr::{Lqr, solve_dare, solve_discounted_lyapunov};

#[derive(Deserialize)]
struct DareCase {
    a: Vec<Vec<f64>>,
    b: Vec<Vec<f64>>,
    q: Vec<Vec<f64>>,
    r: Vec<Vec<f64>>,
    gamma: f64,
    p: Vec<Vec<f64>>,
}

#[derive(Deserialize)]
struct LyapCase {
    a: Vec<Vec<f64>>,
    w: Vec<Vec<f64>>,
    gamma: f64,
    p: Vec<Vec<f64>>,
}

#[derive(Deserialize)]
struct Fixtures {
    dare: Vec<DareCase>,
    lyapunov: Vec<LyapCase>,
}

fn load() -> Fixtures {
    let text = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/fixtures/scipy.json"
    ))
    .unwrap();
    serde_json::from_str(&text).unwrap()
}

fn rel_diff(x: &Mat<f64>, y: &Mat<f64>) -> f64 {
    spectral_norm((x - y).as_ref()).unwrap() / spectral_norm(y.as_ref()).unwrap()
}

#[test]
fn dare_agrees_with_scipy() {
    let fx = load();
    assert!(fx.dare.len() >= 5);
    for (i, c) in fx.dare.iter().enumerate() {
        let lqr = Lqr {
            a: from_rows(&c.a, "a").unwrap(),
            b: from_rows(&c.b, "b").unwrap(),
            q: from_rows(&c.q, "q").unwrap(),
            r: from_rows(&c.r, "r").unwrap(),
            gamma: c.gamma,
        };
        let sol = solve_dare(&lqr).unwrap();
        let want = from_rows(&c.p, "p").unwrap();
        let d = rel_diff(&sol.p, &want);
        assert!(
            d < 1e-9,
            "case {i} (n = {}): relative difference {d:e}",
            lqr.n()
        );
    }
}

#[test]
fn lyapunov_agrees_with_scipy() {
    for (i, c) in load().lyapunov.iter().enumerate() {
        let a = from_rows(&c.a, "a").unwrap();
        let w = from_rows(&c.w, "w").unwrap();
        let sol = solve_discounted_lyapunov(a.as_ref(), w.as_ref(), c.gamma).unwrap();
        let d = rel_diff(&sol.p, &from_rows(&c.p, "p").unwrap());
        assert!(d < 1e-10, "case {i}: relative difference {d:e}");
    }
}
