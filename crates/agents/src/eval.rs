//! Evaluation episodes and the action convention shared by all agents.
//!
//! Policies act in `[-1, 1]^m` (the range of `tanh`); [`to_env_action`] maps that box affinely
//! onto the environment's bounds. Evaluation uses its own reset seeds, derived from the run seed
//! but disjoint from training's, so evaluating never shifts the training random stream.

use serde::{Deserialize, Serialize};
use trmrl_envs::{Env, EnvSpec};

/// `a_env = lo + (a + 1) / 2 (hi - lo)` for `a in [-1, 1]`.
pub fn to_env_action(spec: &EnvSpec, unit: &[f32], out: &mut [f32]) {
    for (i, (u, o)) in unit.iter().zip(out.iter_mut()).enumerate() {
        let (lo, hi) = (spec.act_low[i], spec.act_high[i]);
        *o = lo + 0.5 * (u.clamp(-1.0, 1.0) + 1.0) * (hi - lo);
    }
}

/// Reset seed of evaluation episode `k` of a run with seed `run_seed`; never equal to a
/// training reset seed (those come from a generator stream, these from a fixed mixing).
/// Reset seeds of a drawn episode (`trmrl eval`'s picture): `eval_seed(seed, k)` from
/// k = 1,000,001 on, apart from the test protocol's small `k`, so a drawing never replays an
/// evaluated episode's reset.
pub fn draw_seeds(seed: u64) -> impl FnMut() -> u64 {
    let mut k = 1_000_000u64;
    move || {
        k += 1;
        eval_seed(seed, k)
    }
}

pub fn eval_seed(run_seed: u64, k: u64) -> u64 {
    // splitmix64 of (seed, k) with a domain tag: a cheap bijective mixer.
    let mut z = run_seed ^ 0xE7A1_0000_0000_0000 ^ k.wrapping_mul(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// Mean, standard deviation (population), min and max of some returns.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Summary {
    pub mean: f64,
    pub std: f64,
    pub min: f64,
    pub max: f64,
    pub n: usize,
}

impl Summary {
    pub fn of(xs: &[f64]) -> Self {
        let n = xs.len();
        if n == 0 {
            return Self {
                mean: f64::NAN,
                std: f64::NAN,
                min: f64::NAN,
                max: f64::NAN,
                n,
            };
        }
        let mean = xs.iter().sum::<f64>() / n as f64;
        let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n as f64;
        let min = xs.iter().copied().fold(f64::INFINITY, f64::min);
        let max = xs.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        Self {
            mean,
            std: var.sqrt(),
            min,
            max,
            n,
        }
    }
}

/// A paired comparison over tasks: `d_k = a_k - b_k` for the same tasks (and, within one
/// evaluation, the same reset seeds), its mean, the standard error of that mean
/// `sd(d) / sqrt(n)` (sample standard deviation), and on how many tasks `a` is higher.
/// Pairing removes the spread between tasks, which dominates the walker's returns.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Paired {
    pub mean: f64,
    pub se: f64,
    pub better: usize,
    pub n: usize,
}

impl Paired {
    /// `a` and `b` in the same task order; lengths must agree.
    pub fn of(a: &[f64], b: &[f64]) -> Self {
        assert_eq!(a.len(), b.len(), "paired comparison of unequal task lists");
        let d: Vec<f64> = a.iter().zip(b).map(|(x, y)| x - y).collect();
        let n = d.len();
        let mean = d.iter().sum::<f64>() / n as f64;
        let se = if n > 1 {
            (d.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1) as f64 / n as f64).sqrt()
        } else {
            f64::NAN
        };
        Self {
            mean,
            se,
            better: d.iter().filter(|&&x| x > 0.0).count(),
            n,
        }
    }
}

impl std::fmt::Display for Paired {
    /// `+40.7 ± 9.6 (higher on 25 of 30)`
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{:+.1} ± {:.1} (higher on {} of {})",
            self.mean, self.se, self.better, self.n
        )
    }
}

/// How closely an achieved quantity follows a per-task target over tasks (the walker's speed
/// along the floor against the task's `target_speed`): the mean absolute miss
/// `mean_k |x_k - t_k|`, the least-squares slope `b` of `x = a + b t` (1 when the agent
/// matches each change of the target, 0 when it does the same on every task) and the
/// correlation of `x` with `t`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Tracking {
    pub miss: f64,
    pub slope: f64,
    pub corr: f64,
    pub n: usize,
}

impl Tracking {
    /// `achieved` and `target` in the same task order; lengths must agree. The slope and the
    /// correlation are NaN where the targets (or, for the correlation, the achieved values)
    /// do not vary.
    pub fn of(achieved: &[f64], target: &[f64]) -> Self {
        assert_eq!(
            achieved.len(),
            target.len(),
            "tracking of unequal task lists"
        );
        let n = achieved.len();
        let mean = |v: &[f64]| v.iter().sum::<f64>() / n as f64;
        let (mx, mt) = (mean(achieved), mean(target));
        let (mut sxt, mut stt, mut sxx) = (0.0, 0.0, 0.0);
        let (mut t2, mut x2) = (0.0, 0.0);
        for (x, t) in achieved.iter().zip(target) {
            sxt += (x - mx) * (t - mt);
            stt += (t - mt) * (t - mt);
            sxx += (x - mx) * (x - mx);
            t2 += t * t;
            x2 += x * x;
        }
        // A spread at the level of rounding is no spread: equal values give NaN, not a huge
        // slope.
        let (stt, sxx) = (
            if stt > 1e-12 * t2 { stt } else { 0.0 },
            if sxx > 1e-12 * x2 { sxx } else { 0.0 },
        );
        let ratio = |a: f64, b: f64| if b > 0.0 { a / b } else { f64::NAN };
        Self {
            miss: achieved
                .iter()
                .zip(target)
                .map(|(x, t)| (x - t).abs())
                .sum::<f64>()
                / n as f64,
            slope: ratio(sxt, stt),
            corr: ratio(sxt, (stt * sxx).sqrt()),
            n,
        }
    }
}

/// Returns of full episodes (one per seed) with `policy`, which writes a unit-box action for an
/// observation.
pub fn episode_returns(
    env: &mut dyn Env,
    policy: &mut dyn FnMut(&[f32], &mut [f32]),
    seeds: &[u64],
) -> Vec<f64> {
    let spec = env.spec().clone();
    let mut obs = vec![0.0; spec.obs_dim];
    let mut unit = vec![0.0; spec.act_dim];
    let mut act = vec![0.0; spec.act_dim];
    seeds
        .iter()
        .map(|&seed| {
            env.reset(seed, &mut obs);
            let mut ret = 0.0;
            for _ in 0..spec.episode_len {
                policy(&obs, &mut unit);
                to_env_action(&spec, &unit, &mut act);
                let out = env.step(&act, &mut obs);
                ret += out.reward as f64;
                if out.terminated {
                    break;
                }
            }
            ret
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A perfect follower, one that ignores the target, and one that overshoots by half.
    #[test]
    fn tracking_measures_how_a_quantity_follows_its_target() {
        let t = [0.25, 1.0, 1.75, 0.5];
        let same = Tracking::of(&t, &t);
        assert_eq!((same.miss, same.n), (0.0, 4));
        assert!((same.slope - 1.0).abs() < 1e-12 && (same.corr - 1.0).abs() < 1e-12);
        let blind = Tracking::of(&[1.0; 4], &t);
        assert!((blind.miss - (0.75 + 0.0 + 0.75 + 0.5) / 4.0).abs() < 1e-12);
        assert_eq!(blind.slope, 0.0);
        assert!(blind.corr.is_nan(), "a constant has no correlation");
        let over: Vec<f64> = t.iter().map(|x| 1.5 * x - 0.2).collect();
        let o = Tracking::of(&over, &t);
        assert!((o.slope - 1.5).abs() < 1e-12 && (o.corr - 1.0).abs() < 1e-12);
        assert!(Tracking::of(&t, &[1.0; 4]).slope.is_nan());
        // Targets equal up to rounding (0.1 + 0.2 is not 0.3) do not vary either.
        let rounded = Tracking::of(&[0.2, 0.9, 1.4], &[0.3, 0.1 + 0.2, 0.3]);
        assert!(rounded.slope.is_nan() && rounded.corr.is_nan());
    }

    #[test]
    fn action_scaling_and_summary() {
        let spec = EnvSpec {
            name: "t".into(),
            obs_dim: 1,
            act_dim: 2,
            act_low: vec![-2.0, 0.0],
            act_high: vec![2.0, 1.0],
            episode_len: 1,
            control_dt: 1.0,
        };
        let mut out = [0.0; 2];
        to_env_action(&spec, &[1.0, -1.0], &mut out);
        assert_eq!(out, [2.0, 0.0]);
        to_env_action(&spec, &[0.0, 0.5], &mut out);
        assert_eq!(out, [0.0, 0.75]);
        let s = Summary::of(&[1.0, 3.0]);
        assert_eq!((s.mean, s.std, s.min, s.max), (2.0, 1.0, 1.0, 3.0));
        let p = Paired::of(&[3.0, 1.0, 5.0], &[1.0, 2.0, 1.0]);
        // Differences 2, -1, 4: mean 5/3, sample variance over n - 1 = 2.
        let (m, var) = (
            5.0 / 3.0,
            ((2.0f64 - 5.0 / 3.0).powi(2)
                + (-1.0f64 - 5.0 / 3.0).powi(2)
                + (4.0f64 - 5.0 / 3.0).powi(2))
                / 2.0,
        );
        assert!((p.mean - m).abs() < 1e-12 && (p.se - (var / 3.0).sqrt()).abs() < 1e-12);
        assert_eq!((p.better, p.n), (2, 3));
        assert_eq!(
            p.to_string(),
            format!("+1.7 ± {:.1} (higher on 2 of 3)", (var / 3.0).sqrt())
        );
        assert_ne!(eval_seed(1, 0), eval_seed(1, 1));
        assert_ne!(eval_seed(1, 0), eval_seed(2, 0));
    }
}
