//! What an evaluation says about *where* a meta-RL agent falls short, beyond its return.
//!
//! Computed from the test episodes of [`crate::meta::MetaRun::evaluate`] (held-out tasks, never
//! trained on), without drawing any random number, so logging them changes no result:
//!
//! - `model_state_rel`, `model_reward_rel` (agents with a model): the one-step prediction
//!   error on the last test episode of every task, with `z` the posterior mean given the
//!   task's earlier episodes (what the agent knew when it ran that episode), relative to a
//!   trivial predictor:
//!   `sum |s' - s^'|^2 / sum |s' - s|^2` (a model that predicts "no change" scores 1) and
//!   `sum (r - r^)^2 / sum (r - mean r)^2` (predicting the mean reward scores 1; a reward has
//!   no "previous value" within a transition).
//! - `model_value_rel` (the same agents): the error of what the task-relevant loss fits, the
//!   model's one-step Bellman target `c R^ + g V'(s^', z)` against the real one
//!   `c r + g V'(s', z)`, relative to the spread of the real targets:
//!   `sum (y - y^)^2 / sum (y - mean y)^2`. A model can be poor at states and rewards one by
//!   one and still good here, which is the paper's point. (At the model's mean next state, and
//!   without the loss's `(1 - d)`: no family here terminates.)
//! - `kl_test`: the mean over test tasks of `KL(q(z | all episodes) || N(0, I))`, how far the
//!   posterior moved from the prior, in nats.
//! - `r2_<kind>`: how much the posterior knows about the task. Over the test tasks, a
//!   least-squares map (with intercept, ridge `1e-6 n` for conditioning) from the posterior
//!   mean after all episodes (latent columns standardized over tasks; constant ones dropped) to
//!   each normalized task parameter ([`trmrl_envs::oracle::ParamNormalizer`]), scored by its
//!   *leave-one-out* R^2 (`1 - PRESS / total sum of squares`, exact for a linear smoother: the
//!   left-out residual is `e_i / (1 - h_ii)`), averaged over the parameters of one kind
//!   (`density/torso`, `density/left_foot`, ... are kind `density`). In-sample R^2 would reward
//!   noise: 8 random latent columns fit 30 tasks with R^2 near 0.28; leave-one-out scores
//!   them below 0, so 0 means "a linear read-out of the posterior knows nothing about this
//!   kind" and 1 "it recovers the parameter" (a posterior that encodes the task nonlinearly
//!   scores lower than it knows). "Exact" up to the standardization of the latent columns,
//!   which uses every task (the intercept absorbs the centring).

use trmrl_envs::Transitions;

use crate::meta::LatentPolicy;

/// The kind of a task parameter: its name up to the first `/` or `_` (`friction_slide/torso`
/// is `friction`, `foot_half_length` is `foot`, `slope` is `slope`), except the walker's
/// `target_speed`, whose kind is `speed` as on the command line.
pub fn kind_of(name: &str) -> &str {
    if name == "target_speed" {
        return "speed";
    }
    name.split(['/', '_']).next().unwrap_or(name)
}

/// The kinds among `names`, in first-seen order.
pub fn kinds(names: &[String]) -> Vec<String> {
    let mut out: Vec<String> = Vec::new();
    for n in names {
        let k = kind_of(n);
        if !out.iter().any(|o| o == k) {
            out.push(k.to_string());
        }
    }
    out
}

/// `KL(N(mean, diag var) || N(0, I)) = 1/2 sum (var + mean^2 - 1 - ln var)`.
pub fn kl_to_prior(mean: &[f32], var: &[f32]) -> f64 {
    mean.iter()
        .zip(var)
        .map(|(&m, &v)| {
            let (m, v) = (m as f64, v as f64);
            0.5 * (v + m * m - 1.0 - v.ln())
        })
        .sum()
}

/// Inverse of a small symmetric positive definite matrix (row-major, `k x k`) by Gauss-Jordan
/// elimination; `None` if a pivot vanishes.
fn invert(a: &[f64], k: usize) -> Option<Vec<f64>> {
    let mut m = a.to_vec();
    let mut inv: Vec<f64> = (0..k * k)
        .map(|i| if i / k == i % k { 1.0 } else { 0.0 })
        .collect();
    for c in 0..k {
        let p = (c..k).max_by(|&i, &j| m[i * k + c].abs().total_cmp(&m[j * k + c].abs()))?;
        if m[p * k + c].abs() < 1e-300 {
            return None;
        }
        for j in 0..k {
            m.swap(c * k + j, p * k + j);
            inv.swap(c * k + j, p * k + j);
        }
        let d = m[c * k + c];
        for j in 0..k {
            m[c * k + j] /= d;
            inv[c * k + j] /= d;
        }
        for i in 0..k {
            if i != c {
                let f = m[i * k + c];
                if f != 0.0 {
                    for j in 0..k {
                        m[i * k + j] -= f * m[c * k + j];
                        inv[i * k + j] -= f * inv[c * k + j];
                    }
                }
            }
        }
    }
    Some(inv)
}

/// Leave-one-out R^2 of each column of `y` (`n` rows) regressed on the rows of `x` (module
/// docs). `None` when there are too few rows for a left-out fit (`n < columns + 3`).
pub fn loo_r2(x: &[Vec<f64>], y: &[Vec<f64>]) -> Option<Vec<f64>> {
    let n = x.len();
    let d = x.first().map_or(0, Vec::len);
    // Standardize the regressors; a column that does not vary carries nothing.
    let mut cols: Vec<Vec<f64>> = Vec::new();
    for j in 0..d {
        let c: Vec<f64> = x.iter().map(|r| r[j]).collect();
        let m = c.iter().sum::<f64>() / n as f64;
        let s = (c.iter().map(|v| (v - m).powi(2)).sum::<f64>() / n as f64).sqrt();
        if s > 1e-8 * (1.0 + m.abs()) {
            cols.push(c.iter().map(|v| (v - m) / s).collect());
        }
    }
    let k = cols.len() + 1;
    if n < k + 2 {
        return None;
    }
    let row = |i: usize| -> Vec<f64> {
        std::iter::once(1.0)
            .chain(cols.iter().map(|c| c[i]))
            .collect()
    };
    let rows: Vec<Vec<f64>> = (0..n).map(row).collect();
    let mut xtx = vec![0.0; k * k];
    for r in &rows {
        for a in 0..k {
            for b in 0..k {
                xtx[a * k + b] += r[a] * r[b];
            }
        }
    }
    let ridge = 1e-6 * n as f64;
    for a in 1..k {
        xtx[a * k + a] += ridge;
    }
    let inv = invert(&xtx, k)?;
    let quad = |u: &[f64], v: &[f64]| -> f64 {
        (0..k)
            .map(|a| u[a] * (0..k).map(|b| inv[a * k + b] * v[b]).sum::<f64>())
            .sum()
    };
    let h: Vec<f64> = rows.iter().map(|r| quad(r, r)).collect();
    let t = y.first().map_or(0, Vec::len);
    let mut out = Vec::with_capacity(t);
    for j in 0..t {
        let yj: Vec<f64> = y.iter().map(|r| r[j]).collect();
        let xty: Vec<f64> = (0..k)
            .map(|a| rows.iter().zip(&yj).map(|(r, v)| r[a] * v).sum())
            .collect();
        let beta: Vec<f64> = (0..k)
            .map(|a| (0..k).map(|b| inv[a * k + b] * xty[b]).sum())
            .collect();
        let mean = yj.iter().sum::<f64>() / n as f64;
        let (mut press, mut tss) = (0.0, 0.0);
        for i in 0..n {
            let fit: f64 = rows[i].iter().zip(&beta).map(|(a, b)| a * b).sum();
            press += ((yj[i] - fit) / (1.0 - h[i]).max(1e-12)).powi(2);
            tss += (yj[i] - mean).powi(2);
        }
        out.push(if tss > 0.0 { 1.0 - press / tss } else { 0.0 });
    }
    Some(out)
}

/// The diagnostics' column names for an agent (module docs): empty for an agent without a
/// latent; `kinds` are the kinds of the varying task parameters.
pub fn names(policy: &dyn LatentPolicy, kinds: &[String]) -> Vec<String> {
    let mut out = Vec::new();
    if policy.has_model() {
        out.push("model_state_rel".to_string());
        out.push("model_reward_rel".to_string());
        out.push("model_value_rel".to_string());
    }
    if policy.latent_dim() > 0 {
        out.push("kl_test".to_string());
        out.extend(kinds.iter().map(|k| format!("r2_{k}")));
    }
    out
}

/// The diagnostics of one evaluation: `data[t]` holds test task `t`'s episodes in order
/// (`episode_len` steps each), `targets[t]` its normalized varying parameters, `param_names`
/// their names. Returns `(name, value)` for the names of [`names`] that could be computed.
pub fn compute(
    policy: &dyn LatentPolicy,
    data: &[Transitions],
    targets: &[Vec<f32>],
    param_names: &[String],
    episode_len: usize,
) -> Vec<(String, f64)> {
    let mut out = Vec::new();
    let d = policy.latent_dim();
    if policy.has_model() {
        let (mut se, mut s0, mut re, mut rs, mut r2s, mut nr) = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0f64);
        let (mut ve, mut ys, mut y2s, mut ny) = (0.0, 0.0, 0.0, 0.0f64);
        for task in data {
            let n = task.len();
            let start = n.saturating_sub(episode_len);
            let z = if start == 0 {
                vec![0.0; d]
            } else {
                let mut ctx = Transitions::with_capacity(task.obs_dim, task.act_dim, start);
                task.gather_into(&(0..start).collect::<Vec<_>>(), &mut ctx);
                policy.posterior(&ctx).0
            };
            let mut last = Transitions::with_capacity(task.obs_dim, task.act_dim, n - start);
            task.gather_into(&(start..n).collect::<Vec<_>>(), &mut last);
            if let Some((next, rew)) = policy.predict(&last.obs, &last.act, &z) {
                let o = task.obs_dim;
                for i in 0..last.len() {
                    let (s, _, r, s2, _) = last.get(i);
                    for j in 0..o {
                        se += (s2[j] as f64 - next[i * o + j] as f64).powi(2);
                        s0 += (s2[j] as f64 - s[j] as f64).powi(2);
                    }
                    re += (r as f64 - rew[i] as f64).powi(2);
                    rs += r as f64;
                    r2s += (r as f64).powi(2);
                    nr += 1.0;
                }
            }
            if let Some((y, y_hat)) =
                policy.bellman_targets(&last.obs, &last.act, &last.rew, &last.next_obs, &z)
            {
                for (a, b) in y.iter().zip(&y_hat) {
                    ve += (*a as f64 - *b as f64).powi(2);
                    ys += *a as f64;
                    y2s += (*a as f64).powi(2);
                    ny += 1.0;
                }
            }
        }
        let var = r2s - rs * rs / nr.max(1.0);
        out.push((
            "model_state_rel".into(),
            if s0 > 0.0 { se / s0 } else { f64::NAN },
        ));
        out.push((
            "model_reward_rel".into(),
            if var > 0.0 { re / var } else { f64::NAN },
        ));
        let y_var = y2s - ys * ys / ny.max(1.0);
        out.push((
            "model_value_rel".into(),
            if y_var > 0.0 { ve / y_var } else { f64::NAN },
        ));
        out.retain(|(_, v)| v.is_finite());
    }
    if d > 0 && !data.is_empty() {
        let posts: Vec<(Vec<f32>, Vec<f32>)> = data.iter().map(|t| policy.posterior(t)).collect();
        let kl = posts.iter().map(|(m, v)| kl_to_prior(m, v)).sum::<f64>() / posts.len() as f64;
        out.push(("kl_test".into(), kl));
        let x: Vec<Vec<f64>> = posts
            .iter()
            .map(|(m, _)| m.iter().map(|&v| v as f64).collect())
            .collect();
        let y: Vec<Vec<f64>> = targets
            .iter()
            .map(|t| t.iter().map(|&v| v as f64).collect())
            .collect();
        if let Some(r2) = loo_r2(&x, &y) {
            for kind in kinds(param_names) {
                let vals: Vec<f64> = param_names
                    .iter()
                    .zip(&r2)
                    .filter(|(n, _)| kind_of(n) == kind)
                    .map(|(_, &v)| v)
                    .collect();
                out.push((
                    format!("r2_{kind}"),
                    vals.iter().sum::<f64>() / vals.len() as f64,
                ));
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use trmrl_nn::rng::Rng;

    #[test]
    fn kinds_group_parameters_by_prefix() {
        let names: Vec<String> = [
            "density/torso",
            "density/left_foot",
            "friction_slide/torso",
            "friction_roll/torso",
            "foot_half_length",
            "slope",
            "target_speed",
        ]
        .iter()
        .map(|s| s.to_string())
        .collect();
        assert_eq!(
            kinds(&names),
            ["density", "friction", "foot", "slope", "speed"]
        );
    }

    #[test]
    fn kl_of_the_prior_is_zero_and_grows_with_the_mean() {
        assert_eq!(kl_to_prior(&[0.0, 0.0], &[1.0, 1.0]), 0.0);
        assert!((kl_to_prior(&[2.0], &[1.0]) - 2.0).abs() < 1e-12);
        assert!(kl_to_prior(&[0.0], &[0.1]) > 0.0);
    }

    /// A latent that carries the parameter scores near 1; noise columns score below 0 (where
    /// in-sample R^2 would be positive); too few tasks give no score.
    #[test]
    fn leave_one_out_r2_tells_knowledge_from_noise() {
        let mut rng = Rng::new(1, 0);
        let n = 30;
        let p: Vec<f64> = (0..n).map(|_| rng.normal() as f64).collect();
        let informative: Vec<Vec<f64>> = p
            .iter()
            .map(|&v| vec![2.0 * v + 0.05 * rng.normal() as f64, rng.normal() as f64])
            .collect();
        let y: Vec<Vec<f64>> = p.iter().map(|&v| vec![v]).collect();
        let r2 = loo_r2(&informative, &y).unwrap();
        assert!(r2[0] > 0.95, "{r2:?}");
        let noise: Vec<Vec<f64>> = (0..n)
            .map(|_| (0..8).map(|_| rng.normal() as f64).collect())
            .collect();
        let r2 = loo_r2(&noise, &y).unwrap();
        assert!(r2[0] < 0.0, "{r2:?}");
        // A constant (collapsed) latent column is dropped, not a singular matrix.
        let collapsed: Vec<Vec<f64>> = informative.iter().map(|r| vec![r[0], 0.0]).collect();
        assert!(loo_r2(&collapsed, &y).unwrap()[0] > 0.95);
        assert!(loo_r2(&noise[..5], &y[..5]).is_none());
    }
}
