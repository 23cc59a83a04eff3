//! Soft actor-critic (Haarnoja et al. 2018, "Soft Actor-Critic Algorithms and Applications") on a
//! single task.
//!
//! Networks: a tanh-Gaussian policy `pi_phi(a|s)`, twin critics `Q_theta1`, `Q_theta2` with
//! Polyak-averaged targets `Q_theta1'`, `Q_theta2'`, and a temperature `alpha` (learned or fixed).
//! One update on a replay batch `B = {(s, a, r, s', d)}`:
//!
//! ```text
//! a' ~ pi(.|s'),  y = c r + g (1 - d) [ min_i Q_i'(s', a') - alpha log pi(a'|s') ]   (no gradient)
//! J_Q   = mean_B [ (Q_1(s,a) - y)^2 + (Q_2(s,a) - y)^2 ]
//! a~ ~ pi(.|s) (reparameterized)
//! J_pi  = mean_B [ alpha log pi(a~|s) - min_i Q_i(s, a~) ]
//! J_alpha = mean_B [ -log alpha (log pi(a~|s) + H_target) ]         (if learned; H_target = -|A|)
//! take one Adam step on each; theta_i' <- (1 - tau) theta_i' + tau theta_i
//! ```
//!
//! All three losses use the parameters from before the step (as the reference implementations
//! do), so the critic step and the actor step are independent given the batch and the noise. With
//! `parallel = true` they run on two threads: the same numbers, since each thread's arithmetic is
//! unchanged, in about the time of the longer one.
//!
//! The training loop ([`SacTrainer`]) is the usual one: uniform random actions for the first
//! `start_steps` steps, then policy samples; after `update_after` steps, `updates_per_step`
//! updates per environment step on uniform replay batches.

use serde::{Deserialize, Serialize};
use trmrl_envs::{Env, EnvSpec, Task, TaskFamily};
use trmrl_nn::Device;
use trmrl_nn::Tensor;
use trmrl_nn::checkpoint::{Checkpoint, CheckpointError};
use trmrl_nn::critic::{CriticConfig, Temperature, TwinQ, frozen_copy, polyak_update};
use trmrl_nn::optim::{Adam, AdamConfig};
use trmrl_nn::policy::{PolicyConfig, TanhGaussianPolicy};
use trmrl_nn::replay::{BatchTensors, ReplayBuffer};
use trmrl_nn::rng::{Rng, RngState};
use trmrl_nn::tensor::{matrix, repeat_row, scalar, to_vec};

use crate::eval::{Summary, episode_returns, eval_seed, to_env_action};

/// Every hyperparameter of the SAC update. Defaults: Haarnoja et al. 2018b.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SacConfig {
    /// Hidden widths of the policy and of each Q network.
    pub hidden: Vec<usize>,
    /// Adam learning rate of the policy.
    pub policy_lr: f64,
    /// Adam learning rate of the critics.
    pub q_lr: f64,
    /// Adam learning rate of `log alpha`.
    pub alpha_lr: f64,
    /// Discount `g`.
    pub gamma: f32,
    /// Polyak rate `tau` of the target critics.
    pub tau: f32,
    /// Replay batch size.
    pub batch_size: usize,
    /// Reward scale `c` (PEARL and the TRMRL authors use 5 with a fixed `alpha = 1`).
    pub reward_scale: f32,
    /// Learn `alpha` (true) or keep it at `alpha`.
    pub learn_alpha: bool,
    /// Initial (or fixed) temperature.
    pub alpha: f32,
    /// Target entropy `H_target`; `None` means `-|A|`.
    pub target_entropy: Option<f32>,
    /// Per-tensor gradient norm clip for all three optimizers; `None` disables it.
    pub clip_norm: Option<f32>,
    /// Run the critic and actor steps of one update on two threads (same numbers).
    pub parallel: bool,
}

impl Default for SacConfig {
    fn default() -> Self {
        Self {
            hidden: vec![256, 256],
            policy_lr: 3e-4,
            q_lr: 3e-4,
            alpha_lr: 3e-4,
            gamma: 0.99,
            tau: 0.005,
            batch_size: 256,
            reward_scale: 1.0,
            learn_alpha: true,
            alpha: 1.0,
            target_entropy: None,
            clip_norm: None,
            parallel: false,
        }
    }
}

/// Scalars of one update, for logs.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct SacStats {
    pub q_loss: f32,
    pub policy_loss: f32,
    pub alpha: f32,
    /// Mean `Q_1(s, a)` over the batch.
    pub q_mean: f32,
    /// Mean `-log pi(a~|s)` (an entropy estimate).
    pub entropy: f32,
}

/// A loss or a network output became NaN or infinite.
#[derive(Debug, thiserror::Error)]
#[error("training diverged: {what} is not finite at update {update}")]
pub struct NonFinite {
    pub what: &'static str,
    pub update: u64,
}

/// Draws of the next action in [`Sac::critic_view`]'s soft value.
pub const CRITIC_VIEW_DRAWS: usize = 16;

/// The SAC learner: networks, optimizers and its noise generator.
pub struct Sac {
    pub cfg: SacConfig,
    pub obs_dim: usize,
    pub act_dim: usize,
    pub policy: TanhGaussianPolicy,
    pub q: TwinQ,
    pub q_target: TwinQ,
    pub temperature: Temperature,
    policy_opt: Adam,
    q_opt: Adam,
    alpha_opt: Adam,
    target_entropy: f32,
    /// Reparameterization noise of the updates and exploration.
    pub rng: Rng,
    pub updates: u64,
    device: Device,
}

impl Sac {
    /// Networks drawn from `seed` (generator stream 0 initializes, stream 1 is the noise).
    pub fn new(obs_dim: usize, act_dim: usize, cfg: SacConfig, seed: u64, device: &Device) -> Self {
        let mut init = Rng::new(seed, 0);
        let policy = PolicyConfig::new(obs_dim, &cfg.hidden, act_dim).init(&mut init, device);
        let q = CriticConfig::new(&cfg.hidden).twin_q(obs_dim, act_dim, &mut init, device);
        let q_target = frozen_copy(&q);
        let temperature = Temperature::new(cfg.alpha, device);
        let adam = |lr: f64| {
            AdamConfig {
                clip_norm: cfg.clip_norm,
                ..AdamConfig::new(lr)
            }
            .init()
        };
        Self {
            policy_opt: adam(cfg.policy_lr),
            q_opt: adam(cfg.q_lr),
            alpha_opt: adam(cfg.alpha_lr),
            target_entropy: cfg.target_entropy.unwrap_or(-(act_dim as f32)),
            cfg,
            obs_dim,
            act_dim,
            policy,
            q,
            q_target,
            temperature,
            rng: Rng::new(seed, 1),
            updates: 0,
            device: device.clone(),
        }
    }

    /// Current temperature.
    pub fn alpha(&self) -> f32 {
        self.temperature.alpha()
    }

    /// One action in `[-1, 1]^m` for one observation: a sample, or `tanh(mu)` if
    /// `deterministic`.
    pub fn act(&mut self, obs: &[f32], deterministic: bool, out: &mut [f32]) {
        let x = matrix(obs.to_vec(), 1, self.obs_dim, &self.device);
        // A no-grad view: a forward pass through the trained parameters would leave an autodiff
        // graph behind, and burn's sweep of those graphs at every backward pass grows with
        // their number (multi-task SAC collects thousands of steps between updates).
        let policy = frozen_copy(&self.policy);
        let a = if deterministic {
            policy.mode(x)
        } else {
            policy.sample(x, &mut self.rng).action
        };
        out.copy_from_slice(&to_vec(a));
    }

    /// As [`Sac::act`] with the exploration noise from `rng` instead of the learner's own
    /// stream (collection by the multi-task reference agents draws from the run's streams).
    pub fn act_with(&self, obs: &[f32], deterministic: bool, rng: &mut Rng, out: &mut [f32]) {
        let x = matrix(obs.to_vec(), 1, self.obs_dim, &self.device);
        let policy = frozen_copy(&self.policy);
        let a = if deterministic {
            policy.mode(x)
        } else {
            policy.sample(x, rng).action
        };
        out.copy_from_slice(&to_vec(a));
    }

    /// The critic against its one-step target on `n` real transitions, without gradient, on
    /// the host: `(c r + g [min Q'(s', a') - alpha log pi(a' | s')], min_i Q_i(s, a))`, each
    /// `[n]`, the soft value of `s'` averaged over [`CRITIC_VIEW_DRAWS`] draws of `a'`. Draw
    /// `m` uses the same noise for every row (common random numbers), so the targets of nearby
    /// next states differ by their states, not by the draws: the differences between actions
    /// that [`crate::contrast`] scores are a fraction of a percent of the targets' spread.
    pub fn critic_view(
        &self,
        obs: &[f32],
        act: &[f32],
        rew: &[f32],
        next_obs: &[f32],
    ) -> (Vec<f32>, Vec<f32>) {
        let n = rew.len();
        let dev = &self.device;
        let policy = frozen_copy(&self.policy);
        let q_target = frozen_copy(&self.q_target);
        let next = matrix(next_obs.to_vec(), n, self.obs_dim, dev);
        let mut noise = Rng::new(0, 93);
        let mut soft_v: Option<Tensor<2>> = None;
        for _ in 0..CRITIC_VIEW_DRAWS {
            let e = noise.normals(self.act_dim);
            let eps = repeat_row(&e, n, dev);
            let a = policy.sample_with_noise(next.clone(), eps);
            let v = q_target.min(next.clone(), a.action) - a.log_prob.mul_scalar(self.alpha());
            soft_v = Some(match soft_v {
                None => v,
                Some(acc) => acc + v,
            });
        }
        let soft_v = soft_v
            .expect("at least one draw")
            .div_scalar(CRITIC_VIEW_DRAWS as f32);
        let y = matrix(rew.to_vec(), n, 1, dev).mul_scalar(self.cfg.reward_scale)
            + soft_v.mul_scalar(self.cfg.gamma);
        let q = frozen_copy(&self.q).min(
            matrix(obs.to_vec(), n, self.obs_dim, dev),
            matrix(act.to_vec(), n, self.act_dim, dev),
        );
        (to_vec(y), to_vec(q))
    }

    /// One SAC update (module docs) on a replay batch.
    pub fn update(&mut self, batch: &BatchTensors) -> Result<SacStats, NonFinite> {
        let [n, _] = batch.obs.dims();
        let m = self.act_dim;
        let eps_next = matrix(self.rng.normals(n * m), n, m, &self.device);
        let eps_now = matrix(self.rng.normals(n * m), n, m, &self.device);
        let alpha = self.alpha();
        let targets = TargetInputs {
            // No-grad views: the critic's target must not reach the policy, and the actor's loss
            // must not compute gradients for the critics it does not update.
            policy: frozen_copy(&self.policy),
            q_target: &self.q_target,
            gamma: self.cfg.gamma,
            reward_scale: self.cfg.reward_scale,
            alpha,
        };
        let q_view = frozen_copy(&self.q);
        let (q, q_opt) = (self.q.clone(), &mut self.q_opt);
        let (policy, policy_opt) = (self.policy.clone(), &mut self.policy_opt);
        let (critic, actor) = if self.cfg.parallel {
            std::thread::scope(|s| {
                let c = s.spawn(|| critic_step(q, q_opt, batch, eps_next, &targets));
                let a = actor_step(
                    policy,
                    policy_opt,
                    &q_view,
                    batch.obs.clone(),
                    eps_now,
                    alpha,
                );
                (c.join().expect("critic thread panicked"), a)
            })
        } else {
            (
                critic_step(q, q_opt, batch, eps_next, &targets),
                actor_step(
                    policy,
                    policy_opt,
                    &q_view,
                    batch.obs.clone(),
                    eps_now,
                    alpha,
                ),
            )
        };
        self.q = critic.q;
        self.policy = actor.policy;
        if self.cfg.learn_alpha {
            let loss = self.temperature.loss(actor.log_prob, self.target_entropy);
            let mut grads = loss.backward();
            self.temperature = self.alpha_opt.step(self.temperature.clone(), &mut grads);
        }
        self.q_target = polyak_update(
            std::mem::replace(&mut self.q_target, frozen_copy(&self.q)),
            &self.q,
            self.cfg.tau,
        );
        self.updates += 1;
        let stats = SacStats {
            q_loss: critic.loss,
            policy_loss: actor.loss,
            alpha,
            q_mean: critic.q_mean,
            entropy: -actor.log_prob_mean,
        };
        for (what, v) in [
            ("critic loss", stats.q_loss),
            ("policy loss", stats.policy_loss),
            ("alpha", stats.alpha),
        ] {
            if !v.is_finite() {
                return Err(NonFinite {
                    what,
                    update: self.updates,
                });
            }
        }
        Ok(stats)
    }

    /// Stores networks, optimizer states, temperature, noise generator and counters under
    /// `prefix`.
    pub fn save(&self, ck: &mut Checkpoint, prefix: &str) {
        ck.put_module(&format!("{prefix}policy"), &self.policy);
        ck.put_module(&format!("{prefix}q"), &self.q);
        ck.put_module(&format!("{prefix}q_target"), &self.q_target);
        ck.put_module(&format!("{prefix}temperature"), &self.temperature);
        ck.put_bytes(&format!("{prefix}policy_opt"), self.policy_opt.to_bytes());
        ck.put_bytes(&format!("{prefix}q_opt"), self.q_opt.to_bytes());
        ck.put_bytes(&format!("{prefix}alpha_opt"), self.alpha_opt.to_bytes());
        ck.put_json(
            &format!("{prefix}state"),
            &SacState {
                rng: self.rng.state(),
                updates: self.updates,
            },
        );
    }

    /// Restores what [`Sac::save`] stored into a learner built with the same configuration.
    pub fn load(mut self, ck: &Checkpoint, prefix: &str) -> Result<Self, CheckpointError> {
        let p = |s: &str| format!("{prefix}{s}");
        self.policy = ck.load_module(&p("policy"), self.policy)?;
        self.q = ck.load_module(&p("q"), self.q)?;
        self.q_target = ck.load_module(&p("q_target"), self.q_target)?;
        self.temperature = ck.load_module(&p("temperature"), self.temperature)?;
        let opt = |o: Adam, name: &str| -> Result<Adam, CheckpointError> {
            o.load_bytes(ck.bytes(&p(name))?)
                .map_err(CheckpointError::Corrupt)
        };
        self.policy_opt = opt(self.policy_opt, "policy_opt")?;
        self.q_opt = opt(self.q_opt, "q_opt")?;
        self.alpha_opt = opt(self.alpha_opt, "alpha_opt")?;
        let st: SacState = ck.json(&p("state"))?;
        self.rng = Rng::from_state(&st.rng);
        self.updates = st.updates;
        Ok(self)
    }
}

#[derive(Serialize, Deserialize)]
struct SacState {
    rng: RngState,
    updates: u64,
}

struct TargetInputs<'a> {
    policy: TanhGaussianPolicy,
    q_target: &'a TwinQ,
    gamma: f32,
    reward_scale: f32,
    alpha: f32,
}

struct CriticOut {
    q: TwinQ,
    loss: f32,
    q_mean: f32,
}

/// `y = c r + g (1 - d) [min Q'(s', a') - alpha log pi(a'|s')]`, then one Adam step on `J_Q`.
fn critic_step(
    q: TwinQ,
    opt: &mut Adam,
    b: &BatchTensors,
    eps_next: Tensor<2>,
    t: &TargetInputs<'_>,
) -> CriticOut {
    let next = t.policy.sample_with_noise(b.next_obs.clone(), eps_next);
    let soft_v =
        t.q_target.min(b.next_obs.clone(), next.action) - next.log_prob.mul_scalar(t.alpha);
    let not_done = b.terminal.clone().neg().add_scalar(1.0);
    let y =
        (b.rew.clone().mul_scalar(t.reward_scale) + not_done * soft_v.mul_scalar(t.gamma)).detach();
    let (q1, q2) = q.forward(b.obs.clone(), b.act.clone());
    let q_mean = scalar(q1.clone().mean());
    let loss = (q1 - y.clone()).square().mean() + (q2 - y).square().mean();
    let loss_value = scalar(loss.clone());
    let mut grads = loss.backward();
    let q = opt.step(q, &mut grads);
    CriticOut {
        q,
        loss: loss_value,
        q_mean,
    }
}

struct ActorOut {
    policy: TanhGaussianPolicy,
    loss: f32,
    /// Detached `log pi(a~|s)`, `[n, 1]`, for the temperature loss.
    log_prob: Tensor<2>,
    log_prob_mean: f32,
}

/// `J_pi = mean [alpha log pi(a~|s) - min Q(s, a~)]`, then one Adam step on the policy.
fn actor_step(
    policy: TanhGaussianPolicy,
    opt: &mut Adam,
    q_view: &TwinQ,
    obs: Tensor<2>,
    eps: Tensor<2>,
    alpha: f32,
) -> ActorOut {
    let s = policy.sample_with_noise(obs.clone(), eps);
    let log_prob = s.log_prob.clone().detach();
    let loss = (s.log_prob.mul_scalar(alpha) - q_view.min(obs, s.action)).mean();
    let loss_value = scalar(loss.clone());
    let mut grads = loss.backward();
    let policy = opt.step(policy, &mut grads);
    let log_prob_mean = scalar(log_prob.clone().mean());
    ActorOut {
        policy,
        loss: loss_value,
        log_prob,
        log_prob_mean,
    }
}

/// Settings of a single-task SAC run (besides the update's [`SacConfig`]).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SacRunConfig {
    /// Task family; SAC trains on its nominal task.
    pub env: String,
    /// Environment steps to train for.
    pub steps: u64,
    /// Seed of everything (networks, noise, resets, replay sampling).
    pub seed: u64,
    /// Replay capacity in transitions.
    pub buffer_capacity: usize,
    /// Uniform random actions for this many first steps.
    pub start_steps: u64,
    /// No updates before this many steps.
    pub update_after: u64,
    /// Updates per environment step once updating.
    pub updates_per_step: usize,
    /// Evaluate (deterministic policy) every this many environment steps; 0 disables.
    pub eval_every: u64,
    /// Episodes per evaluation.
    pub eval_episodes: usize,
    /// Write a checkpoint at the first episode end after every this many steps; 0 disables.
    pub checkpoint_every: u64,
    pub sac: SacConfig,
}

impl Default for SacRunConfig {
    fn default() -> Self {
        Self::for_env("pendulum")
    }
}

impl SacRunConfig {
    /// Defaults per family: pendulum learns in 20k steps with a short random warm-up; the
    /// walker uses the usual MuJoCo warm-up.
    pub fn for_env(env: &str) -> Self {
        let (steps, warm, eval_every, ck) = match env {
            "walker" => (300_000, 5_000, 10_000, 10_000),
            "pendulum" => (20_000, 1_000, 1_000, 2_000),
            _ => (50_000, 1_000, 2_000, 5_000),
        };
        Self {
            env: env.to_string(),
            steps,
            seed: 0,
            buffer_capacity: 1_000_000,
            start_steps: warm,
            update_after: warm,
            updates_per_step: 1,
            eval_every,
            eval_episodes: 10,
            checkpoint_every: ck,
            sac: SacConfig::default(),
        }
    }

    /// Refuses settings that cannot work, with one-line reasons.
    pub fn validate(&self) -> Result<(), String> {
        self.sac.validate()?;
        let checks: [(bool, &str); 3] = [
            (self.buffer_capacity > 0, "buffer_capacity must be positive"),
            (
                self.eval_episodes > 0 || self.eval_every == 0,
                "eval_episodes must be positive when evaluating",
            ),
            (self.steps > 0, "steps must be positive"),
        ];
        first_failure(&checks)
    }
}

impl SacConfig {
    /// Refuses update settings that cannot work, with one-line reasons naming the key.
    pub fn validate(&self) -> Result<(), String> {
        let s = self;
        let checks: [(bool, &str); 6] = [
            (s.batch_size > 0, "sac.batch_size must be positive"),
            (
                !s.hidden.is_empty() && s.hidden.iter().all(|&h| h > 0),
                "sac.hidden needs at least one positive width",
            ),
            (
                s.gamma > 0.0 && s.gamma <= 1.0,
                "sac.gamma must be in (0, 1]",
            ),
            (s.tau > 0.0 && s.tau <= 1.0, "sac.tau must be in (0, 1]"),
            (
                s.policy_lr > 0.0 && s.q_lr > 0.0 && s.alpha_lr > 0.0,
                "learning rates must be positive",
            ),
            (s.alpha > 0.0, "sac.alpha must be positive"),
        ];
        first_failure(&checks)
    }
}

fn first_failure(checks: &[(bool, &str)]) -> Result<(), String> {
    match checks.iter().find(|(ok, _)| !ok) {
        Some((_, why)) => Err(why.to_string()),
        None => Ok(()),
    }
}

/// One finished training episode.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EpisodeLog {
    /// Environment steps after this episode.
    pub env_steps: u64,
    pub episode_return: f64,
    /// Mean stats of the updates done during the episode (none before `update_after`).
    pub stats: Option<SacStats>,
    /// Evaluation done right after this episode, if one was due.
    pub eval: Option<Summary>,
}

/// Trains SAC on one task: the environment loop around [`Sac`].
pub struct SacTrainer {
    pub cfg: SacRunConfig,
    pub agent: Sac,
    pub buffer: ReplayBuffer,
    env: Box<dyn Env>,
    eval_env: Box<dyn Env>,
    spec: EnvSpec,
    /// Reset seeds and warm-up actions.
    env_rng: Rng,
    /// Replay sampling.
    replay_rng: Rng,
    pub env_steps: u64,
    pub episodes: u64,
    next_eval: u64,
    evals_done: u64,
    device: Device,
}

/// Trainer counters and generator positions (the networks and the buffer are separate sections).
#[derive(Serialize, Deserialize)]
struct TrainerState {
    env_rng: RngState,
    replay_rng: RngState,
    env_steps: u64,
    episodes: u64,
    next_eval: u64,
    evals_done: u64,
}

impl SacTrainer {
    /// A trainer on `task` of `family`.
    pub fn new(
        family: &dyn TaskFamily,
        task: &Task,
        cfg: SacRunConfig,
        device: &Device,
    ) -> Result<Self, String> {
        cfg.validate()?;
        let env = family.make_env(task).map_err(|e| e.to_string())?;
        let eval_env = family.make_env(task).map_err(|e| e.to_string())?;
        let spec = env.spec().clone();
        let agent = Sac::new(
            spec.obs_dim,
            spec.act_dim,
            cfg.sac.clone(),
            cfg.seed,
            device,
        );
        let buffer = ReplayBuffer::new(spec.obs_dim, spec.act_dim, cfg.buffer_capacity)
            .map_err(|e| e.to_string())?;
        Ok(Self {
            env_rng: Rng::new(cfg.seed, 2),
            replay_rng: Rng::new(cfg.seed, 3),
            next_eval: cfg.eval_every,
            cfg,
            agent,
            buffer,
            env,
            eval_env,
            spec,
            env_steps: 0,
            episodes: 0,
            evals_done: 0,
            device: device.clone(),
        })
    }

    pub fn done(&self) -> bool {
        self.env_steps >= self.cfg.steps
    }

    /// Runs one episode (stopping early at the step budget), updating as it goes, then
    /// evaluates if an evaluation is due.
    pub fn run_episode(&mut self) -> Result<EpisodeLog, NonFinite> {
        let (od, ad) = (self.spec.obs_dim, self.spec.act_dim);
        let mut obs = vec![0.0; od];
        let mut next = vec![0.0; od];
        let mut unit = vec![0.0; ad];
        let mut act = vec![0.0; ad];
        self.env.reset(self.env_rng.next_u64(), &mut obs);
        let mut ret = 0.0;
        let mut sums = SacStats::default();
        let mut n_updates = 0u32;
        for _ in 0..self.spec.episode_len {
            if self.env_steps < self.cfg.start_steps {
                unit.iter_mut()
                    .for_each(|u| *u = self.env_rng.uniform(-1.0, 1.0));
            } else {
                self.agent.act(&obs, false, &mut unit);
            }
            to_env_action(&self.spec, &unit, &mut act);
            let out = self.env.step(&act, &mut next);
            self.buffer
                .push(&obs, &unit, out.reward, &next, out.terminated);
            ret += out.reward as f64;
            self.env_steps += 1;
            std::mem::swap(&mut obs, &mut next);
            if self.env_steps >= self.cfg.update_after {
                for _ in 0..self.cfg.updates_per_step {
                    let batch = self
                        .buffer
                        .sample(self.cfg.sac.batch_size, &mut self.replay_rng)
                        .to_tensors(&self.device);
                    let s = self.agent.update(&batch)?;
                    sums.q_loss += s.q_loss;
                    sums.policy_loss += s.policy_loss;
                    sums.alpha += s.alpha;
                    sums.q_mean += s.q_mean;
                    sums.entropy += s.entropy;
                    n_updates += 1;
                }
            }
            if out.terminated || self.done() {
                break;
            }
        }
        self.episodes += 1;
        let stats = (n_updates > 0).then(|| {
            let k = n_updates as f32;
            SacStats {
                q_loss: sums.q_loss / k,
                policy_loss: sums.policy_loss / k,
                alpha: sums.alpha / k,
                q_mean: sums.q_mean / k,
                entropy: sums.entropy / k,
            }
        });
        let eval = if self.cfg.eval_every > 0 && (self.env_steps >= self.next_eval || self.done()) {
            while self.next_eval <= self.env_steps {
                self.next_eval += self.cfg.eval_every;
            }
            Some(self.evaluate())
        } else {
            None
        };
        Ok(EpisodeLog {
            env_steps: self.env_steps,
            episode_return: ret,
            stats,
            eval,
        })
    }

    /// Returns of `eval_episodes` deterministic episodes on fresh evaluation seeds.
    pub fn evaluate(&mut self) -> Summary {
        let k0 = self.evals_done * self.cfg.eval_episodes as u64;
        let seeds: Vec<u64> = (0..self.cfg.eval_episodes as u64)
            .map(|k| eval_seed(self.cfg.seed, k0 + k))
            .collect();
        self.evals_done += 1;
        let agent = &mut self.agent;
        let returns = episode_returns(
            self.eval_env.as_mut(),
            &mut |o, a| agent.act(o, true, a),
            &seeds,
        );
        Summary::of(&returns)
    }

    /// Everything needed to continue this run exactly (taken at an episode boundary).
    pub fn checkpoint(&self) -> Checkpoint {
        let mut ck = Checkpoint::new();
        self.agent.save(&mut ck, "sac/");
        ck.put_bytes("replay", self.buffer.to_bytes());
        ck.put_json(
            "trainer",
            &TrainerState {
                env_rng: self.env_rng.state(),
                replay_rng: self.replay_rng.state(),
                env_steps: self.env_steps,
                episodes: self.episodes,
                next_eval: self.next_eval,
                evals_done: self.evals_done,
            },
        );
        ck
    }

    /// Continues from a checkpoint written by a trainer with the same configuration.
    pub fn restore(mut self, ck: &Checkpoint) -> Result<Self, CheckpointError> {
        self.agent = self.agent.load(ck, "sac/")?;
        self.buffer = ReplayBuffer::from_bytes(ck.bytes("replay")?)
            .map_err(|e| CheckpointError::Corrupt(e.to_string()))?;
        let st: TrainerState = ck.json("trainer")?;
        self.env_rng = Rng::from_state(&st.env_rng);
        self.replay_rng = Rng::from_state(&st.replay_rng);
        self.env_steps = st.env_steps;
        self.episodes = st.episodes;
        self.next_eval = st.next_eval;
        self.evals_done = st.evals_done;
        Ok(self)
    }
}

/// The nominal task of a family: the parameters at which every multiplier is 1 and every offset
/// 0 (pendulum: Gymnasium's `m = l = 1`, `b = 0`). SAC trains on it.
pub fn nominal_task(family: &dyn TaskFamily) -> Result<Task, String> {
    let params = match family.name() {
        "pendulum" => vec![1.0, 1.0, 0.0],
        "point" => family.tasks(0).train[0].params.clone(),
        other => {
            // Families whose parameters are all multipliers and offsets around a nominal point:
            // the parameter range tells which is which (a range containing 1 and not 0 is a
            // multiplier).
            family
                .params()
                .iter()
                .map(|p| {
                    let (lo, hi) = p.range;
                    if lo <= 0.0 && 0.0 <= hi {
                        Ok(0.0)
                    } else if lo <= 1.0 && 1.0 <= hi {
                        Ok(1.0)
                    } else {
                        Err(format!(
                            "family '{other}': no nominal value for parameter '{}'",
                            p.name
                        ))
                    }
                })
                .collect::<Result<Vec<_>, _>>()?
        }
    };
    Ok(Task {
        split: trmrl_envs::Split::Train,
        index: 0,
        params,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use trmrl_envs::pendulum::PendulumFamily;
    use trmrl_nn::device::default_device;
    use trmrl_nn::replay::Batch;
    use trmrl_nn::tensor::flat_params;

    /// A small, fast configuration: two 200-step episodes of warm-up, then updates.
    fn small_run(seed: u64) -> SacRunConfig {
        SacRunConfig {
            steps: 1_000,
            seed,
            buffer_capacity: 10_000,
            start_steps: 300,
            update_after: 300,
            eval_every: 400,
            eval_episodes: 2,
            checkpoint_every: 0,
            sac: SacConfig {
                hidden: vec![32, 32],
                batch_size: 32,
                ..SacConfig::default()
            },
            ..SacRunConfig::for_env("pendulum")
        }
    }

    fn trainer(cfg: SacRunConfig) -> SacTrainer {
        let family = PendulumFamily::default();
        let task = nominal_task(&family).unwrap();
        SacTrainer::new(&family, &task, cfg, &default_device()).unwrap()
    }

    /// Stopping after two episodes, saving, loading into a fresh trainer and continuing gives
    /// bit-identical episode logs, evaluations and networks to an uninterrupted run.
    #[test]
    fn resume_from_checkpoint_continues_with_identical_numbers() {
        let mut whole = trainer(small_run(4));
        let mut logs_whole = Vec::new();
        while !whole.done() {
            logs_whole.push(whole.run_episode().unwrap());
        }

        let mut first = trainer(small_run(4));
        let mut logs = vec![first.run_episode().unwrap(), first.run_episode().unwrap()];
        // Round trip through bytes, as a file would.
        let ck = Checkpoint::from_bytes(&first.checkpoint().to_bytes()).unwrap();
        drop(first);
        let mut resumed = trainer(small_run(4)).restore(&ck).unwrap();
        while !resumed.done() {
            logs.push(resumed.run_episode().unwrap());
        }
        assert_eq!(logs.len(), 5);
        assert!(
            logs_whole.iter().any(|l| l.stats.is_some()),
            "the run must include updates"
        );
        assert!(
            logs_whole.iter().any(|l| l.eval.is_some()),
            "the run must include evaluations"
        );
        assert_eq!(logs, logs_whole);
        assert_eq!(
            flat_params(&resumed.agent.policy),
            flat_params(&whole.agent.policy)
        );
        assert_eq!(
            flat_params(&resumed.agent.q_target),
            flat_params(&whole.agent.q_target)
        );
        assert_eq!(resumed.agent.alpha(), whole.agent.alpha());
        assert_eq!(resumed.buffer, whole.buffer);
    }

    /// Same seed, same numbers; another seed, other numbers.
    #[test]
    fn seeds_fix_the_run() {
        let run = |seed| {
            let mut cfg = small_run(seed);
            cfg.steps = 400;
            cfg.start_steps = 200;
            cfg.update_after = 200;
            let mut t = trainer(cfg);
            (
                t.run_episode().unwrap(),
                t.run_episode().unwrap(),
                flat_params(&t.agent.q),
            )
        };
        assert_eq!(run(1), run(1));
        assert_ne!(run(1).2, run(2).2);
    }

    fn batch(n: usize, reward: f32) -> Batch {
        let mut rng = Rng::new(9, 0);
        Batch {
            len: n,
            obs_dim: 3,
            act_dim: 1,
            obs: rng.normals(3 * n),
            act: (0..n).map(|_| rng.uniform(-1.0, 1.0)).collect(),
            rew: vec![reward; n],
            next_obs: rng.normals(3 * n),
            terminal: vec![0.0; n],
        }
    }

    /// Running the critic and actor steps on two threads changes nothing but the speed.
    #[test]
    fn parallel_update_gives_the_same_numbers() {
        let d = default_device();
        let run = |parallel| {
            let cfg = SacConfig {
                hidden: vec![16],
                batch_size: 16,
                parallel,
                ..SacConfig::default()
            };
            let mut sac = Sac::new(3, 1, cfg, 5, &d);
            let stats: Vec<SacStats> = (0..5)
                .map(|_| sac.update(&batch(16, 0.5).to_tensors(&d)).unwrap())
                .collect();
            (
                stats,
                flat_params(&sac.policy),
                flat_params(&sac.q),
                flat_params(&sac.q_target),
            )
        };
        assert_eq!(run(true), run(false));
    }

    /// A NaN reward poisons the critic loss; the update reports it instead of training on.
    #[test]
    fn non_finite_loss_is_an_error() {
        let d = default_device();
        let cfg = SacConfig {
            hidden: vec![8],
            batch_size: 4,
            ..SacConfig::default()
        };
        let mut sac = Sac::new(3, 1, cfg, 0, &d);
        assert!(sac.update(&batch(4, 1.0).to_tensors(&d)).is_ok());
        let err = sac.update(&batch(4, f32::NAN).to_tensors(&d)).unwrap_err();
        assert_eq!(err.what, "critic loss");
        assert!(err.to_string().contains("not finite"), "{err}");
    }

    /// Updates move the critics toward the soft Bellman target: with reward 1 everywhere and
    /// `g = 0`, `Q` must approach `c r = 2`; the target critics trail by Polyak averaging; the
    /// temperature moves when learned and stays when fixed.
    #[test]
    fn updates_fit_the_bellman_target_and_respect_fixed_alpha() {
        let d = default_device();
        for learn_alpha in [true, false] {
            let cfg = SacConfig {
                hidden: vec![32],
                batch_size: 64,
                gamma: 0.0,
                reward_scale: 2.0,
                q_lr: 3e-3,
                tau: 0.1,
                learn_alpha,
                alpha: 0.5,
                ..SacConfig::default()
            };
            let mut sac = Sac::new(3, 1, cfg, 1, &d);
            let b = batch(64, 1.0).to_tensors(&d);
            let first = sac.update(&b).unwrap();
            let mut last = first;
            for _ in 0..150 {
                last = sac.update(&b).unwrap();
            }
            assert!(
                last.q_loss < 0.05 * first.q_loss,
                "critic loss {} -> {}",
                first.q_loss,
                last.q_loss
            );
            assert!((last.q_mean - 2.0).abs() < 0.1, "Q mean {}", last.q_mean);
            let target_q = scalar(sac.q_target.q1.forward(b.obs.clone(), b.act.clone()).mean());
            assert!((target_q - 2.0).abs() < 0.3, "target Q mean {target_q}");
            if learn_alpha {
                assert_ne!(sac.alpha(), 0.5);
            } else {
                assert_eq!(sac.alpha(), 0.5);
            }
        }
    }

    /// The critic's view of a trained critic: `Q` near its fitted `c r = 2` and, with `g = 0`,
    /// the target exactly `c r`; the same numbers on every call (its draws are its own).
    #[test]
    fn critic_view_reads_the_fitted_critic() {
        let d = default_device();
        let cfg = SacConfig {
            hidden: vec![32],
            batch_size: 64,
            gamma: 0.0,
            reward_scale: 2.0,
            q_lr: 3e-3,
            ..SacConfig::default()
        };
        let mut sac = Sac::new(3, 1, cfg, 1, &d);
        let raw = batch(64, 1.0);
        let b = raw.to_tensors(&d);
        for _ in 0..150 {
            sac.update(&b).unwrap();
        }
        let (obs, act, next) = (
            to_vec(b.obs.clone()),
            to_vec(b.act.clone()),
            to_vec(b.next_obs.clone()),
        );
        let rew = vec![1.0; 64];
        let (y, q) = sac.critic_view(&obs, &act, &rew, &next);
        assert_eq!((y.len(), q.len()), (64, 64));
        assert!(y.iter().all(|&v| (v - 2.0).abs() < 1e-6), "{y:?}");
        let mean_q = q.iter().sum::<f32>() / 64.0;
        assert!((mean_q - 2.0).abs() < 0.15, "Q mean {mean_q}");
        assert_eq!(sac.critic_view(&obs, &act, &rew, &next), (y, q));

        // With g > 0 the target adds g times the soft value of s' under the target critics,
        // averaged over the draws (written out here from the parts).
        sac.cfg.gamma = 0.9;
        let (y, _) = sac.critic_view(&obs, &act, &rew, &next);
        let mut noise = Rng::new(0, 93);
        let mut soft = vec![0.0f32; 64];
        for _ in 0..CRITIC_VIEW_DRAWS {
            let eps = repeat_row(&noise.normals(1), 64, &d);
            let a = sac.policy.sample_with_noise(b.next_obs.clone(), eps);
            let v =
                sac.q_target.min(b.next_obs.clone(), a.action) - a.log_prob.mul_scalar(sac.alpha());
            for (s, v) in soft.iter_mut().zip(to_vec(v)) {
                *s += v / CRITIC_VIEW_DRAWS as f32;
            }
        }
        for (i, (&yi, &si)) in y.iter().zip(&soft).enumerate() {
            assert!(
                (yi - (2.0 + 0.9 * si)).abs() < 1e-4,
                "row {i}: {yi} vs {si}"
            );
        }
        assert!(
            y.iter().any(|&v| (v - y[0]).abs() > 1e-6),
            "the target follows s'"
        );
    }

    /// The success criterion of the issue: mean deterministic return over 10 evaluation
    /// episodes of at least -200 within 20k environment steps on the nominal pendulum.
    /// Run with `cargo test -p trmrl-agents --release -- --ignored pendulum`.
    #[test]
    #[ignore = "learning run, minutes"]
    fn sac_learns_pendulum_within_20k_steps() {
        let cfg = SacRunConfig::for_env("pendulum");
        let mut t = trainer(cfg);
        let mut best = f64::NEG_INFINITY;
        while !t.done() {
            let log = t.run_episode().unwrap();
            if let Some(e) = log.eval {
                eprintln!("{} steps: eval {:.1} ± {:.1}", log.env_steps, e.mean, e.std);
                best = best.max(e.mean);
            }
        }
        assert!(best >= -200.0, "best evaluation mean {best}");
    }
}
