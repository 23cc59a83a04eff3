//! Counterfactual action contrasts: does a model, or a critic, know how the value of what
//! follows changes with the action?
//!
//! The task-relevant loss (paper, eq. `tr-loss`) fits the Bellman target
//! `y(s, a) = c r + g V'(s', z)` of the transitions in the data, one action per state, and
//! the least-squares loss fits `s'` and `r`. The aggregate errors of
//! [`crate::diagnostics`] (`model_value_rel` and the rest) are dominated by how targets differ
//! *between* states. What planning needs for the actor is how `y` changes with `a` at a fixed
//! state, and a model can fit the levels closely while it gets those differences wrong. This
//! module measures the differences directly, with the simulator as the ground truth:
//!
//! ```text
//! for each task: run the meta-test protocol's first E-1 episodes, z = posterior mean of them
//!     run episode E with the policy's mean action at z; at S evenly spaced steps:
//!         keep the simulator's state (Env::snapshot)
//!         K actions a_k (samples of the policy at z, or uniform in the box), each from that
//!             same state (Env::restore): real r_k, s'_k, y_k = c r_k + g V'(s'_k, z)
//! with d the deviation from the state's mean over its K actions (dy_k = y_k - mean_k y):
//!     rel   = sum (dy - dy^)^2 / sum dy^2       1: no action dependence at all, 0: exact
//!     corr  = sum dy dy^ / sqrt(sum dy^2 sum dy^2^)   the direction alone, whatever the scale
//!     share = sum dy^2 / sum (y - mean y)^2     how much of the targets' spread on these
//!                                               rows comes from the action, not the state
//!     level = sum (y - y^)^2 / sum (y - mean y)^2   the aggregate error on the same rows
//! ```
//!
//! for `y^` the model's target `c R^(s, a, z) + g V'(s^', z)`, and the same for the reward
//! (`r^`), the next state (`s^'`, deviations summed over its entries) and the critic
//! (`min_i Q_i(s, a, z)` against `y`, for every agent with a critic: PEARL and the reference
//! agents too, whose target is `c r + g` times the soft value of `s'` under their target
//! critics, [`crate::sac::Sac::critic_view`]). A critic that ranks the actions as the real
//! targets do has `corr` near 1, whatever its levels. Nothing here changes a run: it reads a
//! checkpoint and draws from its own streams.

use serde::{Deserialize, Serialize};
use trmrl_envs::{Env, Task, Transitions};
use trmrl_nn::rng::Rng;

use crate::eval::{eval_seed, to_env_action};
use crate::meta::{LatentPolicy, LatentSource, adapt_on_task, sample_latent};

/// Where the tried actions come from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ActionSource {
    /// Samples of the stochastic policy at the state and `z`: the actions the actor weighs.
    Policy,
    /// Uniform in the unit box: the whole action space.
    Uniform,
}

/// Sums of one contrast (module docs), over groups of `K` rows with `w` numbers each.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ContrastSums {
    /// `sum (dy - dy^)^2`.
    pub err: f64,
    /// `sum dy^2`.
    pub real: f64,
    /// `sum dy^^2`.
    pub pred: f64,
    /// `sum dy dy^`.
    pub cross: f64,
    /// `sum (y - y^)^2`.
    pub level_err: f64,
    /// `sum y`, `sum y^2` and the count, per entry, for the spread of `y` over all rows.
    sum: Vec<f64>,
    sq: Vec<f64>,
    n: f64,
}

impl ContrastSums {
    /// Adds one group: `y` and `y_hat` hold `k` rows of `w` numbers each (row-major), the
    /// outcomes of `k` actions from one state.
    pub fn add_group(&mut self, y: &[f32], y_hat: &[f32], k: usize, w: usize) {
        assert_eq!(y.len(), k * w, "a group has k rows of w numbers");
        assert_eq!(y_hat.len(), k * w, "a group has k rows of w numbers");
        if self.sum.is_empty() {
            self.sum = vec![0.0; w];
            self.sq = vec![0.0; w];
        }
        for j in 0..w {
            let col = |v: &[f32], i: usize| v[i * w + j] as f64;
            let my = (0..k).map(|i| col(y, i)).sum::<f64>() / k as f64;
            let mp = (0..k).map(|i| col(y_hat, i)).sum::<f64>() / k as f64;
            for i in 0..k {
                let (a, b) = (col(y, i), col(y_hat, i));
                let (dy, dp) = (a - my, b - mp);
                self.err += (dy - dp).powi(2);
                self.real += dy * dy;
                self.pred += dp * dp;
                self.cross += dy * dp;
                self.level_err += (a - b).powi(2);
                self.sum[j] += a;
                self.sq[j] += a * a;
            }
        }
        self.n += k as f64;
    }

    /// Adds another set of sums (of rows with the same width).
    pub fn merge(&mut self, other: &ContrastSums) {
        if other.sum.is_empty() {
            return;
        }
        if self.sum.is_empty() {
            self.sum = vec![0.0; other.sum.len()];
            self.sq = vec![0.0; other.sq.len()];
        }
        self.err += other.err;
        self.real += other.real;
        self.pred += other.pred;
        self.cross += other.cross;
        self.level_err += other.level_err;
        for (a, b) in self.sum.iter_mut().zip(&other.sum) {
            *a += b;
        }
        for (a, b) in self.sq.iter_mut().zip(&other.sq) {
            *a += b;
        }
        self.n += other.n;
    }

    /// The four scores of the module docs on these sums, without standard errors.
    fn point(&self) -> Option<[f64; 4]> {
        if self.real <= 0.0 || self.n == 0.0 {
            return None;
        }
        let spread: f64 = self
            .sum
            .iter()
            .zip(&self.sq)
            .map(|(s, q)| q - s * s / self.n)
            .sum();
        let corr = if self.pred > 0.0 {
            self.cross / (self.real * self.pred).sqrt()
        } else {
            0.0
        };
        Some([
            self.err / self.real,
            corr,
            self.real / spread,
            self.level_err / spread,
        ])
    }

    /// The scores of the module docs; `None` without any action dependence to score.
    pub fn score(&self) -> Option<ContrastScore> {
        let [rel, corr, share, level] = self.point()?;
        Some(ContrastScore {
            rel,
            corr,
            share,
            level,
            rel_se: None,
            corr_se: None,
        })
    }

    /// [`Self::score`] of the pooled sums of `parts` (one per task), with jackknife standard
    /// errors over the parts for `rel` and `corr`: `sqrt((n - 1) / n sum_i (t_i - mean t)^2)`,
    /// `t_i` the score without part `i`. The tasks, not the rows, are the independent units
    /// (rows of one task share its latent and its episode).
    pub fn pooled(parts: &[ContrastSums]) -> Option<ContrastScore> {
        let mut all = ContrastSums::default();
        parts.iter().for_each(|p| all.merge(p));
        let mut score = all.score()?;
        let n = parts.len();
        if n < 2 {
            return Some(score);
        }
        let leave_out: Vec<[f64; 4]> = (0..n)
            .filter_map(|i| {
                let mut rest = ContrastSums::default();
                parts
                    .iter()
                    .enumerate()
                    .filter(|&(j, _)| j != i)
                    .for_each(|(_, p)| rest.merge(p));
                rest.point()
            })
            .collect();
        if leave_out.len() == n {
            let se = |k: usize| {
                let m = leave_out.iter().map(|t| t[k]).sum::<f64>() / n as f64;
                ((n as f64 - 1.0) / n as f64
                    * leave_out.iter().map(|t| (t[k] - m).powi(2)).sum::<f64>())
                .sqrt()
            };
            score.rel_se = Some(se(0));
            score.corr_se = Some(se(1));
        }
        Some(score)
    }
}

/// One contrast's scores (module docs).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct ContrastScore {
    pub rel: f64,
    pub corr: f64,
    pub share: f64,
    pub level: f64,
    /// Jackknife standard errors over tasks ([`ContrastSums::pooled`]; none for one task).
    pub rel_se: Option<f64>,
    pub corr_se: Option<f64>,
}

/// The probe's settings.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ContrastConfig {
    /// Episodes per task as in the meta-test protocol; the probe runs in the last one, with `z`
    /// the posterior mean of the ones before (the prior mean 0 when there are none).
    pub episodes: usize,
    /// States per task, evenly spaced over the probe episode.
    pub states: usize,
    /// Actions tried from each state.
    pub actions: usize,
    pub source: ActionSource,
    /// Seed of the protocol's resets (as `trmrl eval --seed`) and of the tried actions.
    pub seed: u64,
    /// The run whose policy drives the probe episode, if not the probed agent's own (a label
    /// for the record; see [`probe`]).
    #[serde(default)]
    pub states_from: Option<String>,
}

/// What the probe found, for each part the agent has.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ContrastReport {
    pub config: ContrastConfig,
    pub tasks: usize,
    /// The model's Bellman target `c R^ + g V'(s^')` against the real one.
    pub model_value: Option<ContrastScore>,
    pub model_reward: Option<ContrastScore>,
    pub model_state: Option<ContrastScore>,
    /// The critic's `min_i Q_i(s, a, z)` against the real target.
    pub critic: Option<ContrastScore>,
}

/// The tried rows of one task: `groups` states, `actions` rows each, and its `z`.
struct TaskRows {
    rows: Transitions,
    z: Vec<f32>,
}

/// Runs the probe on `tasks` (module docs). Needs an environment that keeps snapshots
/// ([`Env::snapshot`]); the error says which cannot.
///
/// With a `driver`, the probe episode follows the driver's mean action (at its prior mean
/// latent, `z = 0`) instead of the probed agent's, so that agents are scored at the same
/// states: each agent's own states differ (one that cannot walk is scored lying down). The
/// probed agent still adapts on its own episodes, and its policy still proposes the tried
/// actions with [`ActionSource::Policy`].
pub fn probe(
    env: &mut dyn Env,
    tasks: &[Task],
    policy: &dyn LatentPolicy,
    driver: Option<&dyn LatentPolicy>,
    cfg: &ContrastConfig,
) -> Result<ContrastReport, String> {
    if cfg.episodes == 0 || cfg.states == 0 || cfg.actions < 2 {
        return Err(format!(
            "contrast needs at least 1 episode, 1 state and 2 actions per state (got {}, {}, {})",
            cfg.episodes, cfg.states, cfg.actions
        ));
    }
    let spec = env.spec().clone();
    if cfg.states > spec.episode_len {
        return Err(format!(
            "{} states per task, but an episode has {} steps",
            cfg.states, spec.episode_len
        ));
    }
    let d = policy.latent_dim();
    // The protocol's streams, as in `meta::evaluate_with_data`, so that the adaptation
    // episodes are the ones `trmrl eval --seed` runs.
    let mut rng = Rng::new(cfg.seed, 90);
    let mut tries = Rng::new(cfg.seed, 92);
    let mut k = 0u64;
    // Evenly spaced: the middle step of each of `states` equal parts of the episode.
    let probed: Vec<usize> = (0..cfg.states)
        .map(|i| (2 * i + 1) * spec.episode_len / (2 * cfg.states))
        .collect();
    let mut per_task = Vec::with_capacity(tasks.len());
    let (mut obs, mut next, mut tried) = (
        vec![0.0; spec.obs_dim],
        vec![0.0; spec.obs_dim],
        vec![0.0; spec.obs_dim],
    );
    let (mut unit, mut act) = (vec![0.0; spec.act_dim], vec![0.0; spec.act_dim]);
    for task in tasks {
        env.set_task(task).map_err(|e| e.to_string())?;
        // Refuse before the adaptation episodes, not after them.
        if env.snapshot().is_none() {
            return Err(no_snapshots(&spec.name));
        }
        let mut seeds = || {
            k += 1;
            eval_seed(cfg.seed, k)
        };
        let adaptive = LatentSource::Adaptive { prior_episodes: 1 };
        let (_, seen) = adapt_on_task(
            env,
            policy,
            cfg.episodes - 1,
            adaptive,
            true,
            &mut seeds,
            &mut rng,
        );
        // The posterior mean, and the draws the protocol's last episode takes for its latent,
        // so that the next task's adaptation episodes are `trmrl eval`'s too.
        let z = if seen.is_empty() {
            rng.normals(d);
            vec![0.0; d]
        } else {
            let (m, v) = policy.posterior(&seen);
            sample_latent(&m, &v, &mut rng);
            m
        };
        let mut rows =
            Transitions::with_capacity(spec.obs_dim, spec.act_dim, cfg.states * cfg.actions);
        env.reset(seeds(), &mut obs);
        for t in 0..spec.episode_len {
            if probed.contains(&t) {
                let snap = env.snapshot().ok_or_else(|| no_snapshots(&spec.name))?;
                for _ in 0..cfg.actions {
                    match cfg.source {
                        ActionSource::Policy => policy.act(&obs, &z, false, &mut tries, &mut unit),
                        ActionSource::Uniform => {
                            unit.iter_mut().for_each(|u| *u = tries.uniform(-1.0, 1.0))
                        }
                    }
                    to_env_action(&spec, &unit, &mut act);
                    let out = env.step(&act, &mut tried);
                    rows.push(&obs, &unit, out.reward, &tried, out.terminated);
                    env.restore(&snap).map_err(|e| e.to_string())?;
                }
            }
            match driver {
                Some(d) => d.act(&obs, &vec![0.0; d.latent_dim()], true, &mut rng, &mut unit),
                None => policy.act(&obs, &z, true, &mut rng, &mut unit),
            }
            to_env_action(&spec, &unit, &mut act);
            let out = env.step(&act, &mut next);
            std::mem::swap(&mut obs, &mut next);
            if out.terminated {
                break;
            }
        }
        per_task.push(TaskRows { rows, z });
    }
    Ok(score(policy, &per_task, cfg))
}

fn no_snapshots(env: &str) -> String {
    format!(
        "the {env} environment keeps no snapshots (Env::snapshot), so no action can be tried from a state again"
    )
}

/// The scores of the tried rows (module docs).
fn score(policy: &dyn LatentPolicy, per_task: &[TaskRows], cfg: &ContrastConfig) -> ContrastReport {
    let k = cfg.actions;
    let (mut value, mut reward, mut state, mut critic) =
        (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    for TaskRows { rows, z } in per_task {
        let o = rows.obs_dim;
        let groups = rows.len() / k;
        let (s, a, r, s2) = (&rows.obs, &rows.act, &rows.rew, &rows.next_obs);
        if let Some((y, y_hat)) = policy.bellman_targets(s, a, r, s2, z) {
            let (next_hat, r_hat) = policy.predict(s, a, z).expect("a model predicts");
            let (mut v, mut rw, mut st) = (
                ContrastSums::default(),
                ContrastSums::default(),
                ContrastSums::default(),
            );
            for g in 0..groups {
                let rg = g * k..(g + 1) * k;
                v.add_group(&y[rg.clone()], &y_hat[rg.clone()], k, 1);
                rw.add_group(&r[rg.clone()], &r_hat[rg.clone()], k, 1);
                let sg = g * k * o..(g + 1) * k * o;
                st.add_group(&s2[sg.clone()], &next_hat[sg], k, o);
            }
            value.push(v);
            reward.push(rw);
            state.push(st);
        }
        if let Some((y, q)) = policy.critic_targets(s, a, r, s2, z) {
            let mut c = ContrastSums::default();
            for g in 0..groups {
                let rg = g * k..(g + 1) * k;
                c.add_group(&y[rg.clone()], &q[rg], k, 1);
            }
            critic.push(c);
        }
    }
    ContrastReport {
        config: cfg.clone(),
        tasks: per_task.len(),
        model_value: ContrastSums::pooled(&value),
        model_reward: ContrastSums::pooled(&reward),
        model_state: ContrastSums::pooled(&state),
        critic: ContrastSums::pooled(&critic),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A prediction that follows the action exactly scores rel 0 and corr 1 whatever its
    /// level; one blind to the action scores rel 1; a reversed one corr -1; `share` is the
    /// part of the spread that lies within the groups.
    #[test]
    fn sums_score_the_differences_within_a_state() {
        // Two states (levels 10 and 20), three actions each, differences -1, 0, +1.
        let y = [9.0, 10.0, 11.0, 19.0, 20.0, 21.0f32];
        let exact_shifted: Vec<f32> = y.iter().map(|v| v + 5.0).collect();
        let blind = [10.0, 10.0, 10.0, 20.0, 20.0, 20.0f32];
        let reversed = [11.0, 10.0, 9.0, 21.0, 20.0, 19.0f32];
        let run = |p: &[f32]| {
            let mut s = ContrastSums::default();
            s.add_group(&y[..3], &p[..3], 3, 1);
            s.add_group(&y[3..], &p[3..], 3, 1);
            s.score().unwrap()
        };
        let e = run(&exact_shifted);
        assert!(e.rel.abs() < 1e-12 && (e.corr - 1.0).abs() < 1e-12, "{e:?}");
        // Within-group spread 4 of the total 4 + 6 x 25 = 154.
        assert!((e.share - 4.0 / 154.0).abs() < 1e-12, "{e:?}");
        assert!((e.level - 6.0 * 25.0 / 154.0).abs() < 1e-12, "{e:?}");
        let b = run(&blind);
        assert!((b.rel - 1.0).abs() < 1e-12 && b.corr == 0.0, "{b:?}");
        // The aggregate error of the blind prediction is tiny: the point of the probe.
        assert!(b.level < 0.03, "{b:?}");
        let r = run(&reversed);
        assert!(
            (r.corr + 1.0).abs() < 1e-12 && (r.rel - 4.0).abs() < 1e-12,
            "{r:?}"
        );
        // No difference within any group: nothing to score.
        let mut flat = ContrastSums::default();
        flat.add_group(&blind[..3], &y[..3], 3, 1);
        assert!(flat.score().is_none());
    }

    /// Pooling parts gives the scores of one set of sums; the jackknife error is 0 when every
    /// part says the same and grows when they disagree.
    #[test]
    fn pooled_parts_and_their_spread() {
        let y = [9.0, 10.0, 11.0f32];
        let part = |p: &[f32]| {
            let mut s = ContrastSums::default();
            s.add_group(&y, p, 3, 1);
            s
        };
        let same = [part(&[8.0, 10.0, 12.0]), part(&[8.0, 10.0, 12.0])];
        let sc = ContrastSums::pooled(&same).unwrap();
        assert!(
            (sc.rel - 1.0).abs() < 1e-12 && (sc.corr - 1.0).abs() < 1e-12,
            "{sc:?}"
        );
        assert!(
            sc.rel_se.unwrap().abs() < 1e-12 && sc.corr_se.unwrap().abs() < 1e-12,
            "{sc:?}"
        );
        let mixed = [part(&[8.0, 10.0, 12.0]), part(&[12.0, 10.0, 8.0])];
        let sc = ContrastSums::pooled(&mixed).unwrap();
        assert!(sc.corr.abs() < 1e-12 && sc.corr_se.unwrap() > 0.5, "{sc:?}");
        assert!(ContrastSums::pooled(&[]).is_none());
        assert!(ContrastSums::pooled(&same[..1]).unwrap().corr_se.is_none());
    }

    /// Vector outcomes are centred per entry and summed over entries.
    #[test]
    fn vector_rows_are_centred_per_entry() {
        // Two actions, two entries: entry 0 differs by the action, entry 1 is constant 100.
        let y = [1.0, 100.0, 3.0, 100.0f32];
        let p = [2.0, 50.0, 2.0, 50.0f32];
        let mut s = ContrastSums::default();
        s.add_group(&y, &p, 2, 2);
        let sc = s.score().unwrap();
        // dy = (-1, +1) on entry 0, the prediction has none: rel 1.
        assert!((sc.rel - 1.0).abs() < 1e-12, "{sc:?}");
        assert!((sc.share - 1.0).abs() < 1e-12, "{sc:?}");
    }
}
