//! Two reference agents that make a meta-RL result readable: soft actor-critic trained over the
//! training tasks, without task input (`sac-multitask`) and with the task's normalized
//! parameters appended to the observation (`sac-oracle`).
//!
//! `sac-multitask` is what no adaptation reaches: one policy for every task of the family.
//! `sac-oracle` is what perfect identification of the task reaches: the upper reference for
//! every agent that has to infer the task from its experience. Both run on the meta-RL protocol
//! of [`MetaRun`] (the same training and test tasks, the same collection schedule of
//! `prior_steps + posterior_steps` per visited task, the same sample accounting and the same
//! test episodes), so they go into one figure with TRMRL and PEARL. Each is SAC's own regime
//! ([`crate::sac`], learned temperature, 2 x 256 networks, 256-row batches) at
//! `updates_per_sample` updates per collected sample:
//!
//! ```text
//! B = the per-task replay buffers of MetaRun, pooled
//! initially, for every training task: initial_steps with the untrained policy
//! each iteration:
//!     visit tasks_per_iter training tasks, prior_steps + posterior_steps each (stochastic policy)
//!     U = floor(updates_per_sample * samples since the initial ones) - updates so far
//!     U times: b ~ B (batch_size transitions, uniform over all stored ones);  SAC update on b
//! evaluate on the test tasks as every meta-RL agent does (eval_episodes episodes per task;
//!     with no latent, the "prior" and "adapted" episodes differ only in their start states)
//! ```
//!
//! The oracle's observation is `[s, (p - mean) / std]` over the parameters that vary
//! ([`trmrl_envs::oracle`]); the multi-task agent sees `s` only. A policy without a latent is a
//! [`LatentPolicy`] with `d = 0`, so collection and evaluation are the meta-RL agents' own code.
//! Updates come after each iteration's collection, as for the meta-RL agents, not interleaved
//! with the steps as in single-task SAC. The initial samples owe no updates, as SAC's warm-up
//! steps owe none: counting them (as before session 10) put `n_train * initial_steps` updates
//! (24,000 on the walker) into the first iteration, 256 passes of 256-row batches over the
//! untrained policy's data. The oracle's critic then overestimated its returns about twofold
//! (`-policy_loss` of 33-36 at 27-30k samples against test returns of 11-16), and in 177k
//! samples it never rose above 27 of 200 while PEARL, at fewer updates per sample, reached 60
//! (docs/trmrl.md, "Reference agents").
//!
//! # Warm start
//!
//! On the walker the oracle trained from nothing stays far below the task-blind agent: 22 task
//! inputs that differ between episodes hold SAC back before it has learned to walk at all, on
//! the training tasks as well (docs/trmrl.md, "Reference agents"). `warm_start` asks what
//! knowing the task is worth once walking is learned. It continues a `sac-multitask` run from
//! its checkpoint, either as the oracle or again task-blind, with everything the source has
//! (networks, temperature, replay buffers, counters, generators) and fresh Adam moments. The
//! oracle's first layers get zero weights on the task inputs:
//!
//! ```text
//! W~ = [W_s; 0; W_a]   (rows for s, the task inputs u, and for the critics the action a)
//! [s, u, a] W~ = [s, a] W      so pi~(.|s, u) = pi(.|s) and Q~(s, u, a) = Q(s, a) at the start
//! ```
//!
//! and every stored observation gets its task's inputs. Both continuations then start from
//! the same data, counters and generators, and differ only in what the oracle can read from
//! `u` (and hence, from their first updates on, in what they collect). Their paired difference
//! on the test tasks is the worth of knowing the task from that point on. The task-blind
//! continuation against the source resumed with `--extend-to` to the same budget would be the
//! cost of the optimizer restart. The continuation's `progress.csv` and `summary.json` count
//! samples, iterations and updates from the source's start, its wall time and best test
//! return from the warm start.

use std::path::PathBuf;

use serde::{Deserialize, Serialize};
use trmrl_envs::oracle::{ParamNormalizer, TaskInObservation};
use trmrl_envs::{Env, TaskFamily, Transitions};
use trmrl_nn::Device;
use trmrl_nn::checkpoint::{Checkpoint, CheckpointError, widen_inputs};
use trmrl_nn::replay::{ReplayBuffer, ReplayError, TaskBuffers};
use trmrl_nn::rng::{Rng, RngState};

use crate::meta::{
    IterationLog, LatentPolicy, LossMeans, MetaConfig, MetaRun, MetaTrainer, TrainError,
};
use crate::sac::{NonFinite, Sac, SacConfig};

/// Every setting of a multi-task SAC run; every field is a key of the run's `config.toml`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MultitaskSacConfig {
    /// The comparison preset this run belongs to, for the record: the reference agents have one
    /// setting, SAC's own regime, whatever the meta-RL agents' preset.
    pub preset: String,
    pub seed: u64,
    /// Append the normalized task parameters to the observation (`sac-oracle`).
    pub oracle: bool,
    /// The kinds of parameters the oracle sees (names before `/`, e.g. `density`); empty:
    /// every parameter that varies (the setting of runs made before session 10). The walker
    /// preset leaves out `friction_spin` and `friction_roll`, which the simulation never reads
    /// (`condim = 3` contacts use only the sliding coefficient; docs/trmrl.md, "Reference
    /// agents"). It names `target_speed`, which only the `speed` walker family varies (runs
    /// made before that family existed list the other five kinds, the same inputs).
    #[serde(default = "Vec::new")]
    pub oracle_params: Vec<String>,
    /// Factor on the oracle's normalized parameters ([`TaskInObservation::scaled`]); runs
    /// made before session 11 have none and take 1.
    #[serde(default = "unit_scale")]
    pub oracle_scale: f32,
    /// SAC updates per collected environment sample (SAC's own regime: 1).
    pub updates_per_sample: f64,
    pub sac: SacConfig,
    pub meta: MetaConfig,
    /// A finished or stopped `sac-multitask` run directory to continue from ([`MultitaskSac::
    /// warm_start`], module docs "Warm start"). Read once, when the run starts; a resumed run
    /// restores its own checkpoint and never reads it again.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub warm_start: Option<PathBuf>,
}

fn unit_scale() -> f32 {
    1.0
}

impl Default for MultitaskSacConfig {
    fn default() -> Self {
        Self::preset("walker", "walker", false).expect("built-in preset")
    }
}

/// Preset names the reference agents accept (all the same setting; see [`MultitaskSacConfig`]).
pub const PRESETS: [&str; 3] = ["walker", "cpu", "paper"];

impl MultitaskSacConfig {
    /// SAC's own regime on the family's meta-RL protocol ([`MetaConfig::for_env`]); on `point`,
    /// whose episodes are 20 steps, the discount is the meta-RL agents' 0.9.
    pub fn preset(name: &str, env: &str, oracle: bool) -> Result<Self, String> {
        if !PRESETS.contains(&name) {
            return Err(format!(
                "unknown preset '{name}'; choose one of {}",
                PRESETS.join(", ")
            ));
        }
        let mut sac = SacConfig::default();
        if env == "point" {
            sac.gamma = 0.9;
        }
        let oracle_params = if env == "walker" {
            [
                "density",
                "friction_slide",
                "damping",
                "foot_half_length",
                "slope",
                "target_speed",
            ]
            .map(String::from)
            .to_vec()
        } else {
            Vec::new()
        };
        Ok(Self {
            preset: name.to_string(),
            seed: 0,
            oracle,
            oracle_params,
            oracle_scale: 1.0,
            updates_per_sample: 1.0,
            sac,
            meta: MetaConfig::for_env(env),
            warm_start: None,
        })
    }

    /// `sac-multitask` or `sac-oracle`.
    pub fn algo(&self) -> &'static str {
        if self.oracle {
            "sac-oracle"
        } else {
            "sac-multitask"
        }
    }

    /// The family as this agent observes it: with the task's chosen parameters appended for
    /// the oracle (`oracle_params`), unchanged for the task-blind agent. Training and
    /// `trmrl eval` both go through here.
    pub fn observed_family(
        &self,
        family: Box<dyn TaskFamily>,
    ) -> Result<Box<dyn TaskFamily>, String> {
        Ok(if self.oracle {
            Box::new(self.oracle_family(family)?)
        } else {
            family
        })
    }

    /// The oracle's view of `family`: its chosen parameters, scaled, in the observation.
    fn oracle_family(&self, family: Box<dyn TaskFamily>) -> Result<TaskInObservation, String> {
        let wrapped =
            TaskInObservation::with_kinds(family, &self.oracle_params)?.scaled(self.oracle_scale);
        if wrapped.normalizer().is_empty() {
            return Err(format!(
                "sac-oracle: no parameter of '{}' varies, so there is no task to know; switch a variation on",
                self.meta.env
            ));
        }
        Ok(wrapped)
    }

    pub fn validate(&self) -> Result<(), String> {
        if !(self.oracle_scale >= 0.0 && self.oracle_scale.is_finite()) {
            return Err(format!(
                "oracle_scale must be finite and >= 0, got {}",
                self.oracle_scale
            ));
        }
        if !(self.updates_per_sample > 0.0 && self.updates_per_sample.is_finite()) {
            return Err(format!(
                "updates_per_sample must be positive, got {}",
                self.updates_per_sample
            ));
        }
        self.sac.validate()
    }
}

/// A task-blind policy is a latent policy with `d = 0`.
impl LatentPolicy for Sac {
    fn latent_dim(&self) -> usize {
        0
    }

    fn posterior(&self, _context: &Transitions) -> (Vec<f32>, Vec<f32>) {
        (Vec::new(), Vec::new())
    }

    fn act(&self, obs: &[f32], _z: &[f32], deterministic: bool, rng: &mut Rng, out: &mut [f32]) {
        self.act_with(obs, deterministic, rng, out);
    }

    fn critic_targets(
        &self,
        obs: &[f32],
        act: &[f32],
        rew: &[f32],
        next_obs: &[f32],
        _z: &[f32],
    ) -> Option<(Vec<f32>, Vec<f32>)> {
        Some(self.critic_view(obs, act, rew, next_obs))
    }
}

/// A multi-task SAC run: [`MetaRun`] and the SAC learner (whose own stream is its update
/// noise).
pub struct MultitaskSac {
    pub cfg: MultitaskSacConfig,
    pub run: MetaRun,
    pub agent: Sac,
    /// Replay sampling (stream 2).
    replay_rng: Rng,
    device: Device,
    /// The oracle's task inputs: their normalization and scale (`None` for the task-blind agent).
    oracle_inputs: Option<(ParamNormalizer, f32)>,
}

#[derive(Serialize, Deserialize)]
struct MultitaskState {
    replay_rng: RngState,
}

const LOSSES: [&str; 4] = ["q_loss", "policy_loss", "alpha", "entropy"];

impl MultitaskSac {
    /// `family` is the plain family; the oracle wraps it itself.
    pub fn new(
        family: Box<dyn TaskFamily>,
        cfg: MultitaskSacConfig,
        device: &Device,
    ) -> Result<Self, String> {
        cfg.validate()?;
        cfg.meta.check_family(family.as_ref())?;
        let (family, oracle_inputs): (Box<dyn TaskFamily>, _) = if cfg.oracle {
            let wrapped = cfg.oracle_family(family)?;
            let inputs = (wrapped.normalizer().clone(), cfg.oracle_scale);
            (Box::new(wrapped), Some(inputs))
        } else {
            (family, None)
        };
        let run = MetaRun::new(family.as_ref(), cfg.meta.clone(), cfg.seed)?;
        let agent = Sac::new(
            run.spec.obs_dim,
            run.spec.act_dim,
            cfg.sac.clone(),
            cfg.seed,
            device,
        );
        Ok(Self {
            replay_rng: Rng::new(cfg.seed, 2),
            cfg,
            run,
            agent,
            device: device.clone(),
            oracle_inputs,
        })
    }

    /// Continues the task-blind run whose checkpoint is `ck` (module docs, "Warm start"): its
    /// networks, temperature, noise and replay generators, sample and update counters, and
    /// replay buffers, each observation extended by its task's inputs for the oracle; the
    /// oracle's first layers get zero weights on those inputs, so it starts out acting and
    /// valuing as the source does (up to rounding). The optimizers start afresh (their state is keyed
    /// by the layers that widen), the same for both agents. The source must have this run's
    /// `meta`, `sac` and seed (the CLI checks its `config.toml`), so that its buffers are this
    /// run's tasks.
    pub fn warm_start(&mut self, ck: &Checkpoint) -> Result<(), String> {
        let bad = |e: CheckpointError| format!("warm start: {e}");
        let (obs_dim, act_dim) = (self.run.spec.obs_dim, self.run.spec.act_dim);
        let extra = self.oracle_inputs.as_ref().map_or(0, |(n, _)| n.len());
        let base = obs_dim - extra;
        let fit = |e: String| {
            format!(
                "warm start: the source's networks do not fit this run ({e}); start from a sac-multitask run with the same sac settings"
            )
        };
        let source = Sac::new(
            base,
            act_dim,
            self.cfg.sac.clone(),
            self.cfg.seed,
            &self.device,
        )
        .load(ck, "sac/")
        .map_err(|e| fit(e.to_string()))?;
        let agent = &mut self.agent;
        agent.policy =
            widen_inputs(&source.policy, agent.policy.clone(), base, extra).map_err(fit)?;
        agent.q = widen_inputs(&source.q, agent.q.clone(), base, extra).map_err(fit)?;
        agent.q_target =
            widen_inputs(&source.q_target, agent.q_target.clone(), base, extra).map_err(fit)?;
        agent.temperature =
            widen_inputs(&source.temperature, agent.temperature.clone(), 0, 0).map_err(fit)?;
        agent.rng = source.rng;
        agent.updates = source.updates;

        let buffers = TaskBuffers::from_bytes(ck.bytes("meta/buffers").map_err(bad)?)
            .map_err(|e| format!("warm start: {e}"))?;
        let train = &self.run.tasks.train;
        if buffers.len() != train.len() || buffers.buffers.iter().any(|b| b.obs_dim() != base) {
            return Err(format!(
                "warm start: the source has {} task buffers of {} inputs, this run needs {} of {base}; start from a task-blind run of the same family and task split",
                buffers.len(),
                buffers.buffers.first().map_or(0, |b| b.obs_dim()),
                train.len()
            ));
        }
        // Each task's rows in their order, in a buffer of this run's capacity (its budget's).
        let capacity = self.run.buffers.task(0).capacity();
        let widened = TaskBuffers {
            buffers: buffers
                .buffers
                .iter()
                .zip(train)
                .map(|(b, task)| {
                    let rows = match &self.oracle_inputs {
                        Some((norm, scale)) => b.with_obs_suffix(&norm.scaled(task, *scale)).all(),
                        None => b.all(),
                    };
                    let mut fresh = ReplayBuffer::new(obs_dim, act_dim, capacity)?;
                    fresh.push_batch(&rows);
                    Ok(fresh)
                })
                .collect::<Result<_, ReplayError>>()
                .map_err(|e| format!("warm start: {e}"))?,
        };
        self.run.load_state(ck).map_err(bad)?;
        self.run.buffers = widened;
        let st: MultitaskState = ck.json("multitask").map_err(bad)?;
        self.replay_rng = Rng::from_state(&st.replay_rng);
        if self.run.env_steps >= self.cfg.meta.budget {
            return Err(format!(
                "warm start: the source has already collected {} samples; set meta.budget above that (e.g. --set meta.budget={})",
                self.run.env_steps,
                self.run.env_steps + 60_000
            ));
        }
        Ok(())
    }

    /// Updates owed after `env_steps` samples: `updates_per_sample` per sample collected after
    /// the initial ones (see the module docs).
    fn updates_due(&self) -> u64 {
        let initial = (self.cfg.meta.n_train * self.cfg.meta.initial_steps) as u64;
        let after = self.run.env_steps.saturating_sub(initial);
        // The epsilon keeps an exact product (0.57 x 100) from rounding down to 56.
        (self.cfg.updates_per_sample * after as f64 + 1e-9).floor() as u64
    }

    /// One SAC update on a pooled batch; its logged values.
    pub fn grad_step(&mut self) -> Result<[f32; 4], NonFinite> {
        let batch = self
            .run
            .buffers
            .sample_pooled(self.cfg.sac.batch_size, &mut self.replay_rng)
            .to_tensors(&self.device);
        let s = self.agent.update(&batch)?;
        self.run.grad_steps += 1;
        Ok([s.q_loss, s.policy_loss, s.alpha, s.entropy])
    }
}

impl MetaTrainer for MultitaskSac {
    fn algo(&self) -> &'static str {
        self.cfg.algo()
    }

    fn loss_names(&self) -> &'static [&'static str] {
        &LOSSES
    }

    fn iteration(&mut self) -> Result<IterationLog, TrainError> {
        let train_return = self.run.collect_for_iteration(&self.agent)?;
        let mut means = LossMeans::new(LOSSES.len());
        while self.run.grad_steps < self.updates_due() {
            means.add(&self.grad_step()?);
        }
        self.run.finish_iteration(&self.agent, train_return, &means)
    }

    fn run(&self) -> &MetaRun {
        &self.run
    }

    fn checkpoint(&self) -> Checkpoint {
        let mut ck = Checkpoint::new();
        self.run.save(&mut ck);
        self.agent.save(&mut ck, "sac/");
        ck.put_json(
            "multitask",
            &MultitaskState {
                replay_rng: self.replay_rng.state(),
            },
        );
        ck
    }

    fn restore(&mut self, ck: &Checkpoint) -> Result<(), CheckpointError> {
        self.run.load(ck)?;
        let fresh = Sac::new(
            self.run.spec.obs_dim,
            self.run.spec.act_dim,
            self.cfg.sac.clone(),
            self.cfg.seed,
            &self.device,
        );
        self.agent = fresh.load(ck, "sac/")?;
        let st: MultitaskState = ck.json("multitask")?;
        self.replay_rng = Rng::from_state(&st.replay_rng);
        Ok(())
    }

    fn policy(&self) -> Option<&dyn LatentPolicy> {
        Some(&self.agent)
    }

    fn env_mut(&mut self) -> &mut dyn Env {
        self.run.env.as_mut()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use trmrl_envs::point::PointFamily;
    use trmrl_nn::device::default_device;
    use trmrl_nn::tensor::{flat_params, matrix, to_vec};

    fn tiny(oracle: bool) -> MultitaskSacConfig {
        let mut cfg = MultitaskSacConfig::preset("walker", "point", oracle).unwrap();
        cfg.seed = 2;
        cfg.updates_per_sample = 0.25;
        cfg.sac.hidden = vec![16];
        cfg.sac.batch_size = 16;
        cfg.meta = MetaConfig {
            n_train: 4,
            n_test: 2,
            budget: 260,
            initial_steps: 20,
            tasks_per_iter: 2,
            prior_steps: 20,
            posterior_steps: 20,
            eval_every: 2,
            eval_episodes: 2,
            ..MetaConfig::for_env("point")
        };
        cfg
    }

    fn trainer(cfg: MultitaskSacConfig) -> MultitaskSac {
        MultitaskSac::new(Box::new(PointFamily::default()), cfg, &default_device()).unwrap()
    }

    /// The meta-RL sample accounting, `updates_per_sample` updates per sample, evaluations on
    /// schedule; the oracle sees one more input (the goal angle) than the task-blind agent.
    #[test]
    fn iterations_count_samples_and_updates() {
        for oracle in [false, true] {
            let mut t = trainer(tiny(oracle));
            assert_eq!(t.run.spec.obs_dim, 2 + usize::from(oracle));
            let first = t.iteration().unwrap();
            // 80 initial samples (4 tasks x 20), which owe no updates, and 80 collected.
            assert_eq!(first.env_steps, 160);
            assert_eq!(first.grad_steps, 20);
            assert!(first.losses.iter().all(|l| l.is_finite()), "{first:?}");
            let second = t.iteration().unwrap();
            assert_eq!((second.env_steps, second.grad_steps), (240, 40));
            let test = second.test.expect("evaluation at iteration 2");
            assert_eq!(test.returns.len(), 2);
            assert_eq!(t.agent.updates, 40);
            t.iteration().unwrap();
            assert!(t.done());
            assert_eq!(t.run.buffers.total() as u64, t.run.env_steps);
        }
    }

    /// The oracle's stored observations end with the task's normalized goal: the same value on
    /// every row of a task, different between tasks.
    #[test]
    fn oracle_buffers_carry_the_task() {
        let mut t = trainer(tiny(true));
        t.iteration().unwrap();
        let tail = |task: usize| {
            let all = t.run.buffers.task(task).all();
            let col: Vec<f32> = all.obs.chunks(3).map(|r| r[2]).collect();
            assert!(col.iter().all(|&x| x == col[0]));
            col[0]
        };
        assert_ne!(tail(0), tail(1));
    }

    /// Saving after one iteration and continuing in a fresh trainer gives the same logs and
    /// networks as never stopping.
    #[test]
    fn resume_gives_the_same_run() {
        let cfg = tiny(true);
        let mut whole = trainer(cfg.clone());
        let mut logs = Vec::new();
        while !whole.done() {
            logs.push(whole.iteration().unwrap());
        }
        let mut first = trainer(cfg.clone());
        let mut resumed_logs = vec![first.iteration().unwrap()];
        let ck = Checkpoint::from_bytes(&first.checkpoint().to_bytes()).unwrap();
        drop(first);
        let mut resumed = trainer(cfg);
        resumed.restore(&ck).unwrap();
        while !resumed.done() {
            resumed_logs.push(resumed.iteration().unwrap());
        }
        assert_eq!(logs, resumed_logs);
        assert_eq!(
            flat_params(&whole.agent.policy),
            flat_params(&resumed.agent.policy)
        );
    }

    /// Without initial samples the reference agents train on many tasks, most never
    /// visited: the first iteration's visits are all the data, and each owes its updates.
    #[test]
    fn many_tasks_without_initial_samples() {
        let mut cfg = tiny(true);
        cfg.meta.n_train = 200;
        cfg.meta.initial_steps = 0;
        let mut t = trainer(cfg.clone());
        let first = t.iteration().unwrap();
        assert_eq!((first.env_steps, first.grad_steps), (80, 20));
        assert!(first.train_return_mean.is_finite());
        let visited = (0..200)
            .filter(|&i| !t.run.buffers.task(i).is_empty())
            .count();
        assert!((1..=2).contains(&visited), "{visited} tasks hold data");
        // The agents that meta-batch from every task's own buffer still need data there.
        let mut trmrl = crate::trmrl::TrmrlConfig::preset("cpu", "point").unwrap();
        trmrl.meta = cfg.meta;
        let err = crate::trmrl::Trmrl::new(&PointFamily::default(), trmrl, &default_device())
            .err()
            .expect("refused");
        assert!(err.contains("meta.initial_steps must be positive"), "{err}");
    }

    /// A warm start continues the task-blind run: again task-blind, it holds the source's
    /// networks, data and counters exactly; as the oracle, it acts as the source does on every
    /// task before its first update, stores each task's inputs with the source's rows, and
    /// trains on from there. Sources that do not fit are refused.
    #[test]
    fn warm_start_continues_a_task_blind_run() {
        let mut source = trainer(tiny(false));
        source.iteration().unwrap();
        let ck = Checkpoint::from_bytes(&source.checkpoint().to_bytes()).unwrap();
        let at = source.run.env_steps;

        let mut blind = trainer(tiny(false));
        blind.warm_start(&ck).unwrap();
        let (b, s) = (&blind.agent, &source.agent);
        assert_eq!(flat_params(&b.policy), flat_params(&s.policy));
        assert_eq!(flat_params(&b.q), flat_params(&s.q));
        assert_eq!(flat_params(&b.q_target), flat_params(&s.q_target));
        assert_eq!(flat_params(&b.temperature), flat_params(&s.temperature));
        assert_eq!((b.rng.state(), b.updates), (s.rng.state(), s.updates));
        assert_eq!(blind.replay_rng.state(), source.replay_rng.state());
        assert_eq!(blind.run.buffers, source.run.buffers);
        assert_eq!(
            (
                blind.run.env_steps,
                blind.run.iteration,
                blind.run.grad_steps
            ),
            (at, source.run.iteration, source.run.grad_steps)
        );
        assert_eq!(
            (blind.run.sample_rng.state(), blind.run.env_rng.state()),
            (source.run.sample_rng.state(), source.run.env_rng.state())
        );

        // A scale other than 1 on the task inputs: the stored suffix carries it.
        let mut cfg = tiny(true);
        cfg.oracle_scale = 0.5;
        let mut oracle = trainer(cfg);
        oracle.warm_start(&ck).unwrap();
        assert_eq!(oracle.run.env_steps, at);
        let device = default_device();
        for t in 0..2 {
            let (plain, wide) = (
                source.run.buffers.task(t).all(),
                oracle.run.buffers.task(t).all(),
            );
            assert_eq!(wide.len, plain.len);
            let norm = &oracle.oracle_inputs.as_ref().unwrap().0;
            let goal = 0.5 * norm.normalize(&oracle.run.tasks.train[t])[0];
            assert!(goal != 0.0);
            for (i, row) in wide.obs.chunks(3).enumerate() {
                assert_eq!(row[..2], plain.obs[2 * i..2 * i + 2]);
                assert_eq!(row[2], goal);
            }
            let obs = [plain.obs[0], plain.obs[1]];
            let (mut a, mut b) = (vec![0.0; 2], vec![0.0; 2]);
            source
                .agent
                .act(&obs, &[], true, &mut Rng::new(0, 0), &mut a);
            oracle.agent.act(
                &[obs[0], obs[1], goal],
                &[],
                true,
                &mut Rng::new(0, 0),
                &mut b,
            );
            // The critics (input [s, u, a]) and their targets value the stored rows alike.
            let act = matrix(plain.act.clone(), plain.len, 2, &device);
            let narrow = matrix(plain.obs.clone(), plain.len, 2, &device);
            let widened = matrix(wide.obs.clone(), wide.len, 3, &device);
            for (q_source, q_oracle) in [
                (&source.agent.q, &oracle.agent.q),
                (&source.agent.q_target, &oracle.agent.q_target),
            ] {
                let (s1, s2) = q_source.forward(narrow.clone(), act.clone());
                let (o1, o2) = q_oracle.forward(widened.clone(), act.clone());
                a.extend(to_vec(s1).into_iter().chain(to_vec(s2)));
                b.extend(to_vec(o1).into_iter().chain(to_vec(o2)));
            }
            for (x, y) in a.iter().zip(&b) {
                assert!((x - y).abs() < 1e-5, "{x} vs {y}");
            }
        }
        while !oracle.done() {
            let log = oracle.iteration().unwrap();
            assert!(log.losses.iter().all(|l| l.is_finite()), "{log:?}");
        }
        assert_eq!(oracle.run.buffers.total() as u64, oracle.run.env_steps);

        let mut spent = tiny(true);
        spent.meta.budget = at;
        let err = trainer(spent).warm_start(&ck).unwrap_err();
        assert!(err.contains("meta.budget"), "{err}");
        let mut wider = tiny(true);
        wider.sac.hidden = vec![8];
        let err = trainer(wider).warm_start(&ck).unwrap_err();
        assert!(err.contains("do not fit"), "{err}");
    }

    #[test]
    fn bad_settings_are_refused() {
        let mut cfg = tiny(false);
        cfg.updates_per_sample = 0.0;
        assert!(cfg.validate().unwrap_err().contains("updates_per_sample"));
        assert!(
            MultitaskSacConfig::preset("fast", "walker", false)
                .unwrap_err()
                .contains("walker, cpu, paper")
        );
    }
}
