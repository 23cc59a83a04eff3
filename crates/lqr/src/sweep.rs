//! Step-size fairness (DESIGN.md §2): the paper's claim is only meaningful if
//! each method runs at a step size that suits it.
//!
//! 1. On *tuning* seeds (disjoint from the evaluation seeds) run each method at
//!    every constant `c` of a log-spaced grid; score a `(method, c)` pair by
//!    the median over tuning seeds of its final value error (`inf` counts as
//!    worst, so a `c` that destabilizes half the seeds cannot win).
//! 2. Take each method's best `c`.
//! 3. On the evaluation seeds run both methods at their own best `c`, and both
//!    at each of the two best constants (the equal-step-size comparisons).

use crate::error::Result;
use crate::online::{IterRecord, Method, OnlineConfig, run_method, seed_problem};
use rayon::prelude::*;
use serde::Serialize;

/// Median of values where `inf` (or NaN) sorts last.
pub fn median(values: &[f64]) -> f64 {
    quantile(values, 0.5)
}

/// Linear-interpolated quantile `q in [0, 1]`; non-finite values sort last and
/// propagate as `inf` when the quantile reaches them.
pub fn quantile(values: &[f64], q: f64) -> f64 {
    if values.is_empty() {
        return f64::NAN;
    }
    let mut v: Vec<f64> = values
        .iter()
        .map(|x| if x.is_finite() { *x } else { f64::INFINITY })
        .collect();
    v.sort_by(|a, b| a.partial_cmp(b).expect("NaN mapped to inf"));
    let pos = q.clamp(0.0, 1.0) * (v.len() - 1) as f64;
    let lo = pos.floor() as usize;
    let t = pos - lo as f64;
    if t == 0.0 {
        return v[lo];
    }
    let hi = lo + 1;
    // Sorted, so an infinite lower neighbour implies an infinite upper one.
    if !v[hi].is_finite() {
        return f64::INFINITY;
    }
    v[lo] * (1.0 - t) + v[hi] * t
}

/// One grid cell of the tuning stage.
#[derive(Debug, Clone, Serialize)]
pub struct TuneCell {
    /// Method.
    pub method: Method,
    /// Step constant.
    pub c: f64,
    /// Median over tuning seeds of the final value error.
    pub median_value_error: f64,
    /// Median over tuning seeds of the final model error.
    pub median_model_error: f64,
    /// Tuning seeds whose final controller is unstable or missing.
    pub unstable_seeds: usize,
}

/// One evaluation of the protocol.
#[derive(Debug, Clone, Serialize)]
pub struct EvalRow {
    /// Which comparison: `own-best`, `shared c_tr*`, `shared c_ols*`.
    pub setting: String,
    /// Method.
    pub method: Method,
    /// Step constant used.
    pub c: f64,
    /// Median final value error over evaluation seeds.
    pub value_median: f64,
    /// 25% quantile.
    pub value_q25: f64,
    /// 75% quantile.
    pub value_q75: f64,
    /// Median final model error.
    pub model_median: f64,
    /// 25% quantile.
    pub model_q25: f64,
    /// 75% quantile.
    pub model_q75: f64,
    /// Iterates (all seeds, all iterations) with infinite value error.
    pub unstable_iterates: usize,
    /// Evaluation seeds where this method's final value error is below the other's
    /// in the same setting.
    pub wins_value: usize,
    /// Number of evaluation seeds.
    pub seeds: usize,
}

/// Full sweep output.
#[derive(Debug, Clone, Serialize)]
pub struct SweepResult {
    /// The tuning grid results.
    pub tuning: Vec<TuneCell>,
    /// Best `c` for TR-SGD.
    pub best_c_tr: f64,
    /// Best `c` for OLS-SGD.
    pub best_c_ols: f64,
    /// Evaluation rows.
    pub evaluation: Vec<EvalRow>,
}

/// A log-spaced grid `lo, ..., hi` with `per_decade` points per decade.
pub fn log_grid(lo: f64, hi: f64, per_decade: usize) -> Vec<f64> {
    let (a, b) = (lo.log10(), hi.log10());
    let steps = ((b - a) * per_decade as f64).round().max(0.0) as usize;
    (0..=steps)
        .map(|k| 10f64.powf(a + (b - a) * k as f64 / steps.max(1) as f64))
        .collect()
}

fn final_errors(records: &[IterRecord]) -> (f64, f64) {
    let last = records.last().expect("a run records at least iterate 0");
    (last.value_error, last.model_error)
}

/// Run the protocol. `cfg` gives the problem settings and the evaluation seeds;
/// `tuning_seeds` must not overlap them. `progress` is called once per run.
pub fn sweep(
    cfg: &OnlineConfig,
    grid_tr: &[f64],
    grid_ols: &[f64],
    tuning_seeds: &[u64],
    progress: &(dyn Fn(u64) + Sync),
) -> Result<SweepResult> {
    cfg.validate()?;
    let eval_seeds = cfg.seed_list();
    if let Some(s) = tuning_seeds.iter().find(|s| eval_seeds.contains(s)) {
        return Err(crate::LqrError::Config(format!(
            "tuning seed {s} is also an evaluation seed; tuning and evaluation seeds must be disjoint"
        )));
    }
    let nothing = |_| {};
    let tune_problems: Vec<_> = tuning_seeds
        .par_iter()
        .map(|&s| seed_problem(cfg, s))
        .collect::<Result<_>>()?;
    let mut jobs = Vec::new();
    for &c in grid_tr {
        jobs.push((Method::TrSgd, c));
    }
    for &c in grid_ols {
        jobs.push((Method::OlsSgd, c));
    }
    let tuning: Vec<TuneCell> = jobs
        .par_iter()
        .map(|&(method, c)| {
            let finals: Vec<(f64, f64)> = tune_problems
                .iter()
                .map(|sp| run_method(cfg, sp, method, c, &nothing).map(|r| final_errors(&r)))
                .collect::<Result<_>>()?;
            progress(1);
            let ve: Vec<f64> = finals.iter().map(|f| f.0).collect();
            let me: Vec<f64> = finals.iter().map(|f| f.1).collect();
            Ok(TuneCell {
                method,
                c,
                median_value_error: median(&ve),
                median_model_error: median(&me),
                unstable_seeds: ve.iter().filter(|v| !v.is_finite()).count(),
            })
        })
        .collect::<Result<_>>()?;
    let best = |m: Method| {
        tuning
            .iter()
            .filter(|t| t.method == m)
            .min_by(|a, b| {
                let key = |t: &TuneCell| {
                    if t.median_value_error.is_finite() {
                        t.median_value_error
                    } else {
                        f64::MAX
                    }
                };
                key(a).partial_cmp(&key(b)).expect("finite keys")
            })
            .map(|t| t.c)
            .expect("non-empty grid")
    };
    let (best_c_tr, best_c_ols) = (best(Method::TrSgd), best(Method::OlsSgd));

    let eval_problems: Vec<_> = eval_seeds
        .par_iter()
        .map(|&s| seed_problem(cfg, s))
        .collect::<Result<_>>()?;
    let settings = [
        ("own-best", best_c_tr, best_c_ols),
        ("shared c = c_tr*", best_c_tr, best_c_tr),
        ("shared c = c_ols*", best_c_ols, best_c_ols),
    ];
    let mut evaluation = Vec::new();
    for (name, c_tr, c_ols) in settings {
        let runs: Vec<[Vec<IterRecord>; 2]> = eval_problems
            .par_iter()
            .map(|sp| {
                let tr = run_method(cfg, sp, Method::TrSgd, c_tr, &nothing)?;
                let ols = run_method(cfg, sp, Method::OlsSgd, c_ols, &nothing)?;
                progress(1);
                Ok([tr, ols])
            })
            .collect::<Result<_>>()?;
        for (idx, (method, c)) in [(Method::TrSgd, c_tr), (Method::OlsSgd, c_ols)]
            .into_iter()
            .enumerate()
        {
            let fin: Vec<(f64, f64)> = runs.iter().map(|r| final_errors(&r[idx])).collect();
            let other: Vec<f64> = runs.iter().map(|r| final_errors(&r[1 - idx]).0).collect();
            let ve: Vec<f64> = fin.iter().map(|f| f.0).collect();
            let me: Vec<f64> = fin.iter().map(|f| f.1).collect();
            evaluation.push(EvalRow {
                setting: name.to_string(),
                method,
                c,
                value_median: median(&ve),
                value_q25: quantile(&ve, 0.25),
                value_q75: quantile(&ve, 0.75),
                model_median: median(&me),
                model_q25: quantile(&me, 0.25),
                model_q75: quantile(&me, 0.75),
                unstable_iterates: runs
                    .iter()
                    .flat_map(|r| r[idx].iter())
                    .filter(|x| !x.value_error.is_finite())
                    .count(),
                wins_value: ve.iter().zip(&other).filter(|(a, b)| a < b).count(),
                seeds: runs.len(),
            });
        }
    }
    Ok(SweepResult {
        tuning,
        best_c_tr,
        best_c_ols,
        evaluation,
    })
}
