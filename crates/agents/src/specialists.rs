//! How much does knowing the task pay on a family? Specialists fine-tuned from a task-blind
//! policy, each scored on its own task and on the others.
//!
//! A parameter oracle (`sac-oracle`) answers this only if SAC can learn to use the parameters;
//! on the walker it cannot (docs/walker-probes.md). Here the task is known the plainest way:
//! by training on it alone. From one task-blind `sac-multitask` checkpoint, SAC is fine-tuned
//! on each of `n` tasks for the same number of samples, and every fine-tuned policy is scored
//! on every task:
//!
//! ```text
//! base = the task-blind policy;   for each task j: pi_j = base fine-tuned on task j
//!     (a replay buffer holding `prefill` transitions of the base's own training data, the
//!      same for every j, or none; then `warmup` samples of pi_j's own stochastic policy on
//!      task j, then one update per sample, SAC's own regime, for `steps` samples in all)
//! M[j][k] = mean return of pi_j on task k over `episodes` deterministic episodes
//!           (the same reset seeds for every j, and for base: B[k])
//! specialist_k = M[k][k]      cross_k = mean over j != k of M[j][k]
//! ```
//!
//! `specialist - cross`, paired over tasks, is what fitting the policy to the task it acts in
//! is worth, with the fine-tuning itself (the same samples, updates and buffer size) held equal;
//! A fresh buffer makes the first updates fit a few episodes of one task, which can undo much
//! of what the base knew; a prefilled buffer keeps the base's data in every batch, with the
//! task's own share growing to `steps / (steps + prefill)`.
//! `cross - base` is what fine-tuning on *another* task does (more training and a narrow
//! buffer, less whatever being fitted to the wrong task costs). A
//! family that rewards adaptation shows a clearly positive `specialist - cross`; one where a
//! task-blind policy is as good as any shows none.

use serde::{Deserialize, Serialize};
use trmrl_envs::{Task, TaskFamily};
use trmrl_nn::Device;
use trmrl_nn::replay::Batch;
use trmrl_nn::rng::Rng;

use crate::eval::{Paired, episode_returns, eval_seed};
use crate::sac::{NonFinite, Sac, SacRunConfig, SacTrainer};

/// Settings of the specialists test (module docs).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SpecialistsConfig {
    /// Samples each specialist is fine-tuned for (warm-up included).
    pub steps: u64,
    /// Samples of the specialist's own policy before its first update.
    pub warmup: u64,
    /// Transitions of the base's training data in each specialist's buffer from the start.
    #[serde(default)]
    pub prefill: usize,
    /// Deterministic episodes per score.
    pub episodes: usize,
    /// Seed of the fine-tuning (resets, replay sampling, update noise) and of the scores' resets.
    pub seed: u64,
}

/// The specialists test's scores and their paired comparisons (module docs).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SpecialistsReport {
    pub config: SpecialistsConfig,
    /// Task labels (`test/3`).
    pub tasks: Vec<String>,
    /// `B[k]`: the task-blind policy on task `k`.
    pub base: Vec<f64>,
    /// `M[j][k]`: the specialist of task `j` on task `k`.
    pub matrix: Vec<Vec<f64>>,
    /// The return of every fine-tuning episode of each specialist (stochastic policy), in
    /// order; the last one is cut short when `steps` is not a whole number of episodes.
    pub tuning_returns: Vec<Vec<f64>>,
    pub specialist_minus_cross: Paired,
    pub cross_minus_base: Paired,
    pub specialist_minus_base: Paired,
}

impl SpecialistsReport {
    /// `M[k][k]` per task.
    pub fn specialist(&self) -> Vec<f64> {
        diagonal(&self.matrix)
    }

    /// Mean over `j != k` of `M[j][k]` per task.
    pub fn cross(&self) -> Vec<f64> {
        off_diagonal_mean(&self.matrix)
    }
}

fn diagonal(m: &[Vec<f64>]) -> Vec<f64> {
    (0..m.len()).map(|k| m[k][k]).collect()
}

/// Per column `k`, the mean of `m[j][k]` over the rows `j != k`.
fn off_diagonal_mean(m: &[Vec<f64>]) -> Vec<f64> {
    let n = m.len();
    (0..n)
        .map(|k| (0..n).filter(|&j| j != k).map(|j| m[j][k]).sum::<f64>() / (n - 1) as f64)
        .collect()
}

/// Mean deterministic return of `agent` on each of `tasks`, from the reset seeds
/// `eval_seed(seed, k * episodes + e)` of task `k` (the same for every agent scored).
fn scores(
    family: &dyn TaskFamily,
    tasks: &[Task],
    agent: &mut Sac,
    cfg: &SpecialistsConfig,
) -> Result<Vec<f64>, String> {
    tasks
        .iter()
        .enumerate()
        .map(|(k, task)| {
            let mut env = family.make_env(task).map_err(|e| e.to_string())?;
            let seeds: Vec<u64> = (0..cfg.episodes)
                .map(|e| eval_seed(cfg.seed, (k * cfg.episodes + e) as u64))
                .collect();
            let r = episode_returns(env.as_mut(), &mut |o, a| agent.act(o, true, a), &seeds);
            Ok(r.iter().sum::<f64>() / r.len() as f64)
        })
        .collect()
}

/// Why the test stopped.
#[derive(Debug, thiserror::Error)]
pub enum SpecialistsError {
    #[error("{0}")]
    Invalid(String),
    #[error("specialist of {task}: {source}")]
    NonFinite {
        task: String,
        #[source]
        source: NonFinite,
    },
}

/// The specialists test on `tasks` (module docs). `base` builds a fresh copy of the task-blind
/// learner (networks, optimizers and temperature as trained); `sac` is the update setting it was
/// trained with; `prefill` holds the `cfg.prefill` transitions every specialist's buffer starts
/// with (an empty batch when 0); `progress(j, mean tuning return)` is called after each
/// specialist.
#[allow(clippy::too_many_arguments)]
pub fn specialists(
    family: &dyn TaskFamily,
    tasks: &[Task],
    base: &dyn Fn() -> Result<Sac, String>,
    sac: &crate::sac::SacConfig,
    prefill: &Batch,
    cfg: &SpecialistsConfig,
    device: &Device,
    progress: &mut dyn FnMut(usize, f64),
) -> Result<SpecialistsReport, SpecialistsError> {
    let invalid = SpecialistsError::Invalid;
    if prefill.len != cfg.prefill {
        return Err(invalid(format!(
            "prefill holds {} transitions where the setting says {}",
            prefill.len, cfg.prefill
        )));
    }
    if tasks.len() < 2 {
        return Err(invalid(format!(
            "the specialists test needs at least 2 tasks (a specialist is scored against the others'), got {}",
            tasks.len()
        )));
    }
    if cfg.episodes == 0 {
        return Err(invalid(
            "episodes per score must be at least 1 (--episodes)".into(),
        ));
    }
    if cfg.warmup >= cfg.steps {
        return Err(invalid(format!(
            "warmup ({}) must be below steps ({}), or no update is ever made",
            cfg.warmup, cfg.steps
        )));
    }
    let obs_dim = family.spec().obs_dim;
    if prefill.len > 0 && prefill.obs_dim != obs_dim {
        return Err(invalid(format!(
            "prefill rows observe {} numbers, the family {obs_dim}",
            prefill.obs_dim
        )));
    }
    let mut blind = base().map_err(invalid)?;
    let base_scores = scores(family, tasks, &mut blind, cfg).map_err(invalid)?;
    let mut matrix = Vec::with_capacity(tasks.len());
    let mut tuning_returns = Vec::with_capacity(tasks.len());
    for (j, task) in tasks.iter().enumerate() {
        let run = SacRunConfig {
            env: family.name().to_string(),
            steps: cfg.steps,
            // Each specialist has its own resets and replay draws.
            seed: cfg.seed.wrapping_mul(1_000_003).wrapping_add(j as u64),
            buffer_capacity: cfg.steps as usize + cfg.prefill,
            // Its own policy from the first step: random actions would only undo the base.
            start_steps: 0,
            update_after: cfg.warmup,
            updates_per_step: 1,
            eval_every: 0,
            eval_episodes: 1,
            checkpoint_every: 0,
            sac: sac.clone(),
        };
        let mut trainer = SacTrainer::new(family, task, run, device).map_err(invalid)?;
        trainer.buffer.push_batch(prefill);
        trainer.agent = base().map_err(invalid)?;
        trainer.agent.rng = Rng::new(cfg.seed, 100 + j as u64);
        let mut rets = Vec::new();
        while !trainer.done() {
            let log = trainer
                .run_episode()
                .map_err(|source| SpecialistsError::NonFinite {
                    task: task.label(),
                    source,
                })?;
            rets.push(log.episode_return);
        }
        progress(j, rets.iter().sum::<f64>() / rets.len() as f64);
        tuning_returns.push(rets);
        matrix.push(scores(family, tasks, &mut trainer.agent, cfg).map_err(invalid)?);
    }
    let (s, c) = (diagonal(&matrix), off_diagonal_mean(&matrix));
    Ok(SpecialistsReport {
        config: cfg.clone(),
        tasks: tasks.iter().map(Task::label).collect(),
        specialist_minus_cross: Paired::of(&s, &c),
        cross_minus_base: Paired::of(&c, &base_scores),
        specialist_minus_base: Paired::of(&s, &base_scores),
        base: base_scores,
        matrix,
        tuning_returns,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sac::SacConfig;
    use trmrl_envs::point::PointFamily;

    fn small_sac() -> SacConfig {
        SacConfig {
            hidden: vec![32, 32],
            batch_size: 64,
            gamma: 0.9,
            ..SacConfig::default()
        }
    }

    /// On the point family every task is a different goal, so a policy fine-tuned on one goal
    /// is worse on the others: the test must see that knowing the task pays there.
    #[test]
    fn specialists_beat_each_other_where_tasks_differ() {
        let family = PointFamily::default();
        let set = family.sample_tasks(2, 3, 11);
        let tasks = vec![
            set.test[0].clone(),
            set.test[1].clone(),
            set.test[2].clone(),
        ];
        // Goals more than 0.3 rad apart make "the other task's policy" clearly wrong.
        let angles: Vec<f64> = tasks.iter().map(|t| t.params[0]).collect();
        let apart = (0..3)
            .flat_map(|a| (0..3).map(move |b| (a, b)))
            .filter(|(a, b)| a != b)
            .all(|(a, b)| (angles[a] - angles[b]).abs() > 0.3);
        assert!(apart, "the test's tasks are too alike: {angles:?}");
        let device = trmrl_nn::device::default_device();
        let sac = small_sac();
        let base = || Ok(Sac::new(2, 2, sac.clone(), 5, &device));
        let cfg = SpecialistsConfig {
            steps: 1500,
            warmup: 100,
            prefill: 0,
            episodes: 1,
            seed: 3,
        };
        let mut seen = Vec::new();
        let none = Batch::empty(2, 2);
        let r = specialists(
            &family,
            &tasks,
            &base,
            &sac,
            &none,
            &cfg,
            &device,
            &mut |j, _| seen.push(j),
        )
        .unwrap();
        assert_eq!(seen, vec![0, 1, 2]);
        assert_eq!(r.matrix.len(), 3);
        assert!(r.matrix.iter().all(|row| row.len() == 3));
        assert_eq!(r.tuning_returns[0].len(), 1500 / 20);
        assert!(r.specialist_minus_cross.mean > 1.0, "{r:?}");
        let sum = r.specialist_minus_cross.mean + r.cross_minus_base.mean;
        assert!((sum - r.specialist_minus_base.mean).abs() < 1e-9);
    }

    /// Every agent is scored from the same starts: `eval_seed(seed, k * episodes + e)` on task
    /// `k`. The pendulum's starts depend on the seed, so this pins them.
    #[test]
    fn scores_use_the_same_starts_for_every_agent() {
        use trmrl_envs::pendulum::PendulumFamily;
        let family = PendulumFamily::default();
        let set = family.sample_tasks(2, 3, 4);
        let device = trmrl_nn::device::default_device();
        let mut agent = Sac::new(3, 1, small_sac(), 8, &device);
        let cfg = SpecialistsConfig {
            steps: 10,
            warmup: 1,
            prefill: 0,
            episodes: 2,
            seed: 21,
        };
        let got = scores(&family, &set.test, &mut agent, &cfg).unwrap();
        assert_eq!(got, scores(&family, &set.test, &mut agent, &cfg).unwrap());
        for (k, task) in set.test.iter().enumerate() {
            let mut env = family.make_env(task).unwrap();
            let seeds = [eval_seed(21, 2 * k as u64), eval_seed(21, 2 * k as u64 + 1)];
            let r = episode_returns(env.as_mut(), &mut |o, a| agent.act(o, true, a), &seeds);
            assert_eq!(got[k], (r[0] + r[1]) / 2.0);
            let shifted = [
                eval_seed(21, 2 * k as u64 + 1),
                eval_seed(21, 2 * k as u64 + 2),
            ];
            let r = episode_returns(env.as_mut(), &mut |o, a| agent.act(o, true, a), &shifted);
            assert_ne!(got[k], (r[0] + r[1]) / 2.0, "the starts must matter");
        }
    }

    #[test]
    fn refuses_settings_that_cannot_work() {
        let family = PointFamily::default();
        let set = family.sample_tasks(2, 3, 11);
        let device = trmrl_nn::device::default_device();
        let sac = small_sac();
        let base = || Ok(Sac::new(2, 2, sac.clone(), 5, &device));
        let cfg = SpecialistsConfig {
            steps: 100,
            warmup: 100,
            prefill: 0,
            episodes: 1,
            seed: 3,
        };
        let none = Batch::empty(2, 2);
        let run = |tasks: &[Task], cfg: &SpecialistsConfig| {
            specialists(
                &family,
                tasks,
                &base,
                &sac,
                &none,
                cfg,
                &device,
                &mut |_, _| {},
            )
            .unwrap_err()
            .to_string()
        };
        assert!(run(&set.test, &cfg).contains("warmup (100) must be below steps"));
        assert!(run(&set.test[..1], &cfg).contains("at least 2 tasks"));
        let said = SpecialistsConfig {
            warmup: 10,
            prefill: 5,
            ..cfg
        };
        assert!(
            run(&set.test, &said).contains("prefill holds 0 transitions where the setting says 5")
        );
    }

    /// A prefilled buffer changes the fine-tuning (its batches hold the base's data), and the
    /// buffer has room for it and for every new sample.
    #[test]
    fn a_prefilled_buffer_changes_the_specialists() {
        let family = PointFamily::default();
        let set = family.sample_tasks(2, 2, 11);
        let device = trmrl_nn::device::default_device();
        let sac = small_sac();
        let base = || Ok(Sac::new(2, 2, sac.clone(), 5, &device));
        let mut replay = trmrl_nn::replay::ReplayBuffer::new(2, 2, 100).unwrap();
        for i in 0..100 {
            let x = i as f32 / 100.0;
            replay.push(&[x, 0.0], &[1.0, 0.0], -1.0, &[x + 0.1, 0.0], false);
        }
        let prefill = replay.sample(300, &mut Rng::new(1, 0));
        let cfg = SpecialistsConfig {
            steps: 200,
            warmup: 40,
            prefill: 0,
            episodes: 1,
            seed: 3,
        };
        let fresh = specialists(
            &family,
            &set.test,
            &base,
            &sac,
            &Batch::empty(2, 2),
            &cfg,
            &device,
            &mut |_, _| {},
        )
        .unwrap();
        let filled_cfg = SpecialistsConfig {
            prefill: 300,
            ..cfg
        };
        let filled = specialists(
            &family,
            &set.test,
            &base,
            &sac,
            &prefill,
            &filled_cfg,
            &device,
            &mut |_, _| {},
        )
        .unwrap();
        assert_eq!(fresh.base, filled.base);
        assert_ne!(fresh.matrix, filled.matrix);
        assert_eq!(filled.config.prefill, 300);
    }
}
