//! Proximal policy optimization (Schulman et al., 2017), the learner of the paper's on-policy
//! baselines RL^2 and VariBAD, as their reference code runs it (lmzintgraf/varibad, built on
//! ikostrikov/pytorch-a2c-ppo-acktr).
//!
//! One update, for a rollout of `envs` environments x `steps` steps collected with the current
//! policy `pi_old`:
//!
//! 1. Advantages by generalized advantage estimation,
//!    `delta_t = r_t + g V(s_{t+1}) - V(s_t)`, `A_t = delta_t + g lambda A_{t+1}`, both cut where a
//!    trajectory ends; returns `R_t = A_t + V(s_t)`. A time-limit truncation is not an end of the
//!    MDP: its last reward gets `g V(s_T)` of the final state added, and only then is the
//!    trajectory cut (the "proper time limits" of the reference code).
//! 2. `epochs` passes over the rollout in `minibatches` minibatches (whole environment sequences
//!    when the policy is recurrent, so that the GRU sees its trials in order), each one Adam step on
//!    `L = L_clip + c_v L_V - c_H H`, with the gradient's global norm clipped to `max_grad_norm`:
//!    - `L_clip = -mean min(rho A, clip(rho, 1 - eps, 1 + eps) A)`, `rho = pi(a|s) / pi_old(a|s)`,
//!      the advantages normalized over the rollout;
//!    - `L_V = mean max(l(V - R), l(V_old + clip(V - V_old, -eps, eps) - R)) / 2`, with
//!      `l(x) = x^2` or, with `huber_value`, the Huber loss `x^2 / 2` for `|x| < 1`, else
//!      `|x| - 1/2`;
//!    - `H`, the entropy of the Gaussian policy (a state-independent `log sigma` per action).
//!
//! Observations are normalized by running moments and clipped to `[-10, 10]`; rewards are
//! divided by the running spread of the discounted return (baselines' `VecNormalize`). Actions
//! are unbounded Gaussian samples; the environment receives them clipped to the unit box and
//! rescaled, and the log-probability is that of the unclipped sample, as in the reference code.
//!
//! The policy may carry a recurrent core ([`Gru`]), as RL^2's does: its state `h_t` is computed
//! from a recurrent input per step, the policy and value heads see `[x_t, h_t]`, and the loss
//! trains the core through time over each minibatch sequence, starting from the state that
//! collection had at the rollout's first step (detached). The state is reset where a trial
//! starts (`keep = 0`), never at a rollout boundary.
//!
//! Departures from the reference code: layers start from this crate's fan-in uniform
//! initialization (hidden biases 0) instead of orthogonal matrices, since `trmrl-nn` draws every
//! parameter from its own seeded generator.

use serde::{Deserialize, Serialize};
use trmrl_nn::belief::linear;
use trmrl_nn::burn;
use trmrl_nn::burn::module::Param;
use trmrl_nn::burn::tensor::activation::relu;
use trmrl_nn::checkpoint::{Checkpoint, CheckpointError};
use trmrl_nn::critic::frozen_copy;
use trmrl_nn::gaussian::HALF_LOG_2PI;
use trmrl_nn::gru::Gru;
use trmrl_nn::mlp::{Activation, Dense, Mlp, MlpConfig};
use trmrl_nn::optim::{Adam, AdamConfig};
use trmrl_nn::rng::Rng;
use trmrl_nn::tensor::{matrix, scalar, to_vec, vector};
use trmrl_nn::{Device, Module, Tensor};

use crate::eval::to_env_action;
use crate::sac::NonFinite;
use trmrl_envs::Env;

/// PPO's hyperparameters. Defaults: the reference code's walker files
/// (`config/mujoco/args_walker_rl2.py`, `args_walker_varibad.py`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PpoConfig {
    /// Hidden widths of the policy and of the value network (separate networks).
    pub hidden: Vec<usize>,
    pub activation: Activation,
    pub lr: f64,
    /// Decay the learning rate linearly from `lr` to 0 over the budget (the reference's
    /// `policy_anneal_lr`, off on its walker files).
    pub anneal_lr: bool,
    pub adam_eps: f32,
    /// Passes over each rollout.
    pub epochs: usize,
    /// Minibatches per pass.
    pub minibatches: usize,
    /// `eps` of the clipped ratio (and of the clipped value loss).
    pub clip: f32,
    /// Clip the value loss around the old values as well.
    pub clip_value: bool,
    /// Huber (smooth L1, `delta = 1`) instead of squared error in the value loss, as the
    /// reference code's walker files use.
    pub huber_value: bool,
    pub value_coef: f32,
    pub entropy_coef: f32,
    /// Global L2 norm the gradient is clipped to.
    pub max_grad_norm: f32,
    pub gamma: f64,
    /// GAE's `lambda`.
    pub gae_lambda: f64,
    pub norm_obs: bool,
    pub norm_rewards: bool,
    /// `log sigma` of the Gaussian policy at initialization.
    pub init_log_std: f32,
    /// Environments stepped side by side.
    pub envs: usize,
    /// Threads that step the environments (1: all on the caller's thread). Every thread
    /// count gives the same numbers: an environment's step depends on that environment only.
    pub env_threads: usize,
    /// Steps per environment per update.
    pub steps: usize,
}

impl Default for PpoConfig {
    fn default() -> Self {
        Self {
            hidden: vec![128, 128],
            activation: Activation::Tanh,
            lr: 7e-4,
            anneal_lr: false,
            adam_eps: 1e-8,
            epochs: 2,
            minibatches: 4,
            clip: 0.05,
            clip_value: true,
            huber_value: true,
            value_coef: 0.5,
            entropy_coef: 0.01,
            max_grad_norm: 0.5,
            gamma: 0.97,
            gae_lambda: 0.9,
            norm_obs: true,
            norm_rewards: true,
            init_log_std: 0.0,
            envs: 16,
            env_threads: 1,
            steps: 200,
        }
    }
}

impl PpoConfig {
    /// A one-line message naming the first bad setting.
    pub fn validate(&self) -> Result<(), String> {
        let bad = |m: &str| Err(format!("ppo: {m}"));
        if self.hidden.is_empty() || self.hidden.contains(&0) {
            return bad("hidden needs at least one layer, every width > 0");
        }
        if !(self.lr > 0.0 && self.lr.is_finite()) {
            return bad("lr must be > 0");
        }
        if self.epochs == 0
            || self.minibatches == 0
            || self.envs == 0
            || self.steps == 0
            || self.env_threads == 0
        {
            return bad("epochs, minibatches, envs, env_threads and steps must be >= 1");
        }
        if !(self.clip > 0.0 && self.clip < 1.0) {
            return bad("clip must be in (0, 1)");
        }
        if !(0.0..=1.0).contains(&self.gamma) || !(0.0..=1.0).contains(&self.gae_lambda) {
            return bad("gamma and gae_lambda must be in [0, 1]");
        }
        if self.max_grad_norm.partial_cmp(&0.0) != Some(std::cmp::Ordering::Greater)
            || self.value_coef < 0.0
            || self.entropy_coef < 0.0
        {
            return bad("max_grad_norm must be > 0, value_coef and entropy_coef >= 0");
        }
        Ok(())
    }
}

/// RL^2's input embeddings, as the reference code's recurrent encoder builds them
/// (`args_walker_rl2.py`: state 32, action 16, reward 16): the state, the previous action and
/// the previous reward each through one ReLU layer drawn as PyTorch's `nn.Linear`; the done
/// flag joins them as it is. Rows `[s, a_prev, r_prev, d_prev]` become
/// `[relu(s W_s + b_s), relu(a W_a + b_a), relu(r W_r + b_r), d]`.
#[derive(Module, Debug)]
pub struct RecurrentEmbedding {
    pub state: Dense,
    pub action: Dense,
    pub reward: Dense,
}

impl RecurrentEmbedding {
    /// Embeddings of widths `sizes = [state, action, reward]`.
    pub fn new(obs: usize, act: usize, sizes: [usize; 3], rng: &mut Rng, device: &Device) -> Self {
        Self {
            state: linear(obs, sizes[0], rng, device),
            action: linear(act, sizes[1], rng, device),
            reward: linear(1, sizes[2], rng, device),
        }
    }

    /// Width of the output: the three embeddings and the done flag.
    pub fn width(&self) -> usize {
        self.state.dims().1 + self.action.dims().1 + self.reward.dims().1 + 1
    }

    /// `[n, O + A + 2]` -> `[n, width]`.
    pub fn forward(&self, rec: Tensor<2>) -> Tensor<2> {
        let (o, a) = (self.state.dims().0, self.action.dims().0);
        Tensor::cat(
            vec![
                relu(self.state.forward(rec.clone().narrow(1, 0, o))),
                relu(self.action.forward(rec.clone().narrow(1, o, a))),
                relu(self.reward.forward(rec.clone().narrow(1, o + a, 1))),
                rec.narrow(1, o + a + 1, 1),
            ],
            1,
        )
    }
}

/// The policy-mean and value MLPs on `width` features (actor drawn first): hidden biases 0, a
/// small last layer for the mean (0.01) and a fan-in one for the value.
fn heads(width: usize, act: usize, cfg: &PpoConfig, rng: &mut Rng, device: &Device) -> (Mlp, Mlp) {
    let head = |out: usize, last: f32, rng: &mut Rng| {
        let mut m = MlpConfig::new(width, &cfg.hidden, out);
        m.activation = cfg.activation;
        m.hidden_bias = 0.0;
        m.last_init = last;
        m.init(rng, device)
    };
    let actor = head(act, 0.01, rng);
    let critic = head(1, 1.0 / (*cfg.hidden.last().unwrap() as f32).sqrt(), rng);
    (actor, critic)
}

/// Policy mean and value heads on `[x, h]`, the Gaussian's `log sigma`, and an optional
/// recurrent core producing `h` (with RL^2's optional input embeddings in front of it and a
/// ReLU layer behind it).
#[derive(Module, Debug)]
pub struct ActorCritic {
    pub core: Option<Gru>,
    /// Embeddings of the recurrent input before the core; `None`: the core reads it as it is.
    pub embed: Option<RecurrentEmbedding>,
    /// `h <- relu(h W + b)` between the core and the heads (the reference's `latent_dim`
    /// layer with `add_nonlinearity_to_latent`); `None`: the heads read `h`.
    pub latent: Option<Dense>,
    pub actor: Mlp,
    pub critic: Mlp,
    /// `[act]`
    pub log_std: Param<Tensor<1>>,
    /// Input width `x` (the heads' inputs besides the memory).
    #[module(skip)]
    pub input: usize,
    /// Whether the heads see `x` next to the memory `h` (always without a core). RL^2's
    /// reference policy sees `h` only; `x` still enters through the core's own input.
    #[module(skip)]
    pub heads_see_input: bool,
}

impl ActorCritic {
    /// Heads on `input` features (plus `core` units of a GRU fed `recurrent` inputs per step
    /// when `core > 0`; with `heads_see_input = false` on those units only).
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        input: usize,
        recurrent: usize,
        core: usize,
        heads_see_input: bool,
        act: usize,
        cfg: &PpoConfig,
        rng: &mut Rng,
        device: &Device,
    ) -> Self {
        let core = (core > 0).then(|| Gru::new(recurrent, core, rng, device));
        let heads_see_input = heads_see_input || core.is_none();
        let width = if heads_see_input { input } else { 0 } + core.as_ref().map_or(0, Gru::hidden);
        let (actor, critic) = heads(width, act, cfg, rng, device);
        Self {
            core,
            embed: None,
            latent: None,
            actor,
            critic,
            log_std: Param::from_tensor(vector(vec![cfg.init_log_std; act], device)),
            input,
            heads_see_input,
        }
    }

    /// RL^2's policy as the reference code builds it: the embeddings of `[s, a_prev, r_prev,
    /// d_prev]` (`embed` = state, action and reward widths), a GRU of `core` units, a ReLU
    /// layer of `latent` units (0: none) and the heads on that layer only. The observation
    /// reaches the heads through the core, as with `heads_see_input = false`.
    #[allow(clippy::too_many_arguments)]
    pub fn embedded(
        obs: usize,
        act: usize,
        embed: [usize; 3],
        core: usize,
        latent: usize,
        cfg: &PpoConfig,
        rng: &mut Rng,
        device: &Device,
    ) -> Self {
        let embedding = RecurrentEmbedding::new(obs, act, embed, rng, device);
        let gru = Gru::new(embedding.width(), core, rng, device);
        let layer = (latent > 0).then(|| linear(core, latent, rng, device));
        let width = if latent > 0 { latent } else { core };
        let (actor, critic) = heads(width, act, cfg, rng, device);
        Self {
            core: Some(gru),
            embed: Some(embedding),
            latent: layer,
            actor,
            critic,
            log_std: Param::from_tensor(vector(vec![cfg.init_log_std; act], device)),
            input: obs,
            heads_see_input: false,
        }
    }

    /// The recurrent input as the core reads it, `[n, rec]` -> `[n, width]`.
    fn core_input(&self, rec: Tensor<2>) -> Tensor<2> {
        match &self.embed {
            Some(e) => e.forward(rec),
            None => rec,
        }
    }

    /// The core's state as the heads read it.
    fn memory_features(&self, h: Tensor<2>) -> Tensor<2> {
        match &self.latent {
            Some(l) => relu(l.forward(h)),
            None => h,
        }
    }

    pub fn core_dim(&self) -> usize {
        self.core.as_ref().map_or(0, Gru::hidden)
    }

    /// `[x, h]`, or `h` alone when the heads see only the memory.
    fn join(&self, x: Tensor<2>, h: Tensor<2>) -> Tensor<2> {
        if self.heads_see_input {
            Tensor::cat(vec![x, h], 1)
        } else {
            h
        }
    }

    /// Policy means and values for rows of features.
    fn heads(&self, f: Tensor<2>) -> (Tensor<2>, Tensor<2>) {
        (self.actor.forward(f.clone()), self.critic.forward(f))
    }

    /// One step for `n` environments: `x` `[n, in]`, and for a recurrent policy the recurrent
    /// inputs `[n, rec]` with the states `[n, H]` (already reset where a trial starts). Returns
    /// means `[n, act]`, values `[n, 1]` and the new states.
    pub fn step(
        &self,
        x: Tensor<2>,
        rec: Option<(Tensor<2>, Tensor<2>)>,
    ) -> (Tensor<2>, Tensor<2>, Option<Tensor<2>>) {
        match (&self.core, rec) {
            (Some(gru), Some((r, h))) => {
                let h = gru.step(self.core_input(r), h);
                let (m, v) = self.heads(self.join(x, self.memory_features(h.clone())));
                (m, v, Some(h))
            }
            (None, _) => {
                let (m, v) = self.heads(x);
                (m, v, None)
            }
            (Some(_), None) => panic!("a recurrent policy needs its recurrent inputs"),
        }
    }

    /// Sequences of `b` environments x `t` steps: `x` `[b, t, in]`, recurrent inputs
    /// `[b, t, rec]`, states at the first step `[b, H]`, keep masks `[b, t]`. Returns means
    /// `[b t, act]` and values `[b t, 1]`, rows in environment-major order.
    pub fn sequences(
        &self,
        x: Tensor<3>,
        rec: Option<(Tensor<3>, Tensor<2>, Tensor<2>)>,
    ) -> (Tensor<2>, Tensor<2>) {
        let [b, t, i] = x.dims();
        let x = x.reshape([b * t, i]);
        match (&self.core, rec) {
            (Some(gru), Some((r, h0, keep))) => {
                let n = gru.hidden();
                let k = r.dims()[2];
                let r = self.core_input(r.reshape([b * t, k]));
                let w = r.dims()[1];
                let h = gru
                    .forward_seq(r.reshape([b, t, w]), h0, Some(keep))
                    .reshape([b * t, n]);
                self.heads(self.join(x, self.memory_features(h)))
            }
            (None, _) => self.heads(x),
            (Some(_), None) => panic!("a recurrent policy needs its recurrent inputs"),
        }
    }
}

/// `log N(a; mu, sigma^2)` summed over actions, on the host, from the noise `eps = (a - mu) /
/// sigma`.
pub fn log_prob_from_noise(eps: &[f32], log_std: &[f32]) -> f32 {
    eps.iter()
        .zip(log_std)
        .map(|(e, l)| -0.5 * e * e - l - HALF_LOG_2PI)
        .sum()
}

/// What an update trains on: `envs` x `steps` transitions, stored environment-major
/// (row `e * steps + t`).
#[derive(Clone, Debug, Default)]
pub struct Rollout {
    pub envs: usize,
    pub steps: usize,
    pub input_dim: usize,
    pub rec_dim: usize,
    pub act_dim: usize,
    pub core_dim: usize,
    /// Policy inputs `[envs, steps, input]` (normalized observations, ...).
    pub inputs: Vec<f32>,
    /// Recurrent inputs `[envs, steps, rec]` (empty without a core).
    pub rec: Vec<f32>,
    /// `0` where the recurrent state is reset before the step (a trial starts), else `1`.
    pub keep: Vec<f32>,
    /// Recurrent states before each environment's first step `[envs, H]`.
    pub h0: Vec<f32>,
    /// Unclipped Gaussian actions `[envs, steps, act]`.
    pub actions: Vec<f32>,
    pub log_probs: Vec<f32>,
    pub values: Vec<f32>,
    /// Rewards as the learner sees them (scaled, a truncation's bootstrap added).
    pub rewards: Vec<f32>,
    /// The trajectory ends after this step (no bootstrapping across it).
    pub ends: Vec<bool>,
    /// `V` after each environment's last step (`[envs]`), for the bootstrap at the rollout's end.
    pub last_values: Vec<f32>,
}

impl Rollout {
    pub fn new(
        envs: usize,
        steps: usize,
        input: usize,
        rec: usize,
        act: usize,
        core: usize,
    ) -> Self {
        let n = envs * steps;
        Self {
            envs,
            steps,
            input_dim: input,
            rec_dim: rec,
            act_dim: act,
            core_dim: core,
            inputs: vec![0.0; n * input],
            rec: vec![0.0; if core > 0 { n * rec } else { 0 }],
            keep: vec![1.0; n],
            h0: vec![0.0; envs * core],
            actions: vec![0.0; n * act],
            log_probs: vec![0.0; n],
            values: vec![0.0; n],
            rewards: vec![0.0; n],
            ends: vec![false; n],
            last_values: vec![0.0; envs],
        }
    }
}

/// Steps environment `e` with the unit-box action row `unit[e]` (`[-1, 1]`, mapped to the
/// environment's bounds), writing its next observation to row `e` of `next` and its reward to
/// `rewards[e]`. With `threads > 1` the environments are split into that many contiguous
/// groups, each stepped on a scoped thread; the numbers do not depend on `threads`.
pub fn step_envs(
    envs: &mut [Box<dyn Env>],
    unit: &[f32],
    next: &mut [f32],
    rewards: &mut [f32],
    threads: usize,
) {
    let n = envs.len();
    if n == 0 {
        return;
    }
    let (o, a) = (envs[0].spec().obs_dim, envs[0].spec().act_dim);
    let step_group =
        |envs: &mut [Box<dyn Env>], unit: &[f32], next: &mut [f32], rewards: &mut [f32]| {
            let mut act = vec![0.0f32; a];
            for (e, env) in envs.iter_mut().enumerate() {
                let spec = env.spec().clone();
                to_env_action(&spec, &unit[e * a..(e + 1) * a], &mut act);
                rewards[e] = env.step(&act, &mut next[e * o..(e + 1) * o]).reward;
            }
        };
    let groups = threads.clamp(1, n);
    if groups == 1 {
        step_group(envs, unit, next, rewards);
        return;
    }
    let per = n.div_ceil(groups);
    std::thread::scope(|scope| {
        for (((envs, unit), next), rewards) in envs
            .chunks_mut(per)
            .zip(unit.chunks(per * a))
            .zip(next.chunks_mut(per * o))
            .zip(rewards.chunks_mut(per))
        {
            scope.spawn(move || step_group(envs, unit, next, rewards));
        }
    });
}

/// Generalized advantage estimation (module docs, step 1) over a rollout: advantages and
/// returns, environment-major.
pub fn gae(ro: &Rollout, gamma: f64, lambda: f64) -> (Vec<f32>, Vec<f32>) {
    let n = ro.envs * ro.steps;
    let (mut adv, mut ret) = (vec![0.0f32; n], vec![0.0f32; n]);
    for e in 0..ro.envs {
        let mut next_value = ro.last_values[e] as f64;
        let mut next_adv = 0.0f64;
        for t in (0..ro.steps).rev() {
            let i = e * ro.steps + t;
            if ro.ends[i] {
                next_value = 0.0;
                next_adv = 0.0;
            }
            let v = ro.values[i] as f64;
            let delta = ro.rewards[i] as f64 + gamma * next_value - v;
            let a = delta + gamma * lambda * next_adv;
            adv[i] = a as f32;
            ret[i] = (a + v) as f32;
            next_value = v;
            next_adv = a;
        }
    }
    (adv, ret)
}

/// Means over an update's minibatch steps.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct PpoStats {
    pub policy_loss: f64,
    pub value_loss: f64,
    pub entropy: f64,
    /// `mean(log pi_old - log pi)`, an estimate of the KL the update moved.
    pub approx_kl: f64,
    /// Share of samples whose ratio was clipped.
    pub clip_fraction: f64,
    /// Global gradient norm before clipping.
    pub grad_norm: f64,
}

impl PpoStats {
    pub const NAMES: [&'static str; 6] = [
        "policy_loss",
        "value_loss",
        "entropy",
        "approx_kl",
        "clip_fraction",
        "grad_norm",
    ];

    pub fn values(&self) -> [f32; 6] {
        [
            self.policy_loss as f32,
            self.value_loss as f32,
            self.entropy as f32,
            self.approx_kl as f32,
            self.clip_fraction as f32,
            self.grad_norm as f32,
        ]
    }
}

/// The learner: network, optimizer, and a frozen copy for acting.
pub struct Ppo {
    pub cfg: PpoConfig,
    pub net: ActorCritic,
    /// `net` without gradients, refreshed after each update: collection builds no graph.
    pub acting: ActorCritic,
    opt: Adam,
    device: Device,
    /// Updates done (for error messages).
    pub updates: u64,
}

impl Ppo {
    pub fn new(net: ActorCritic, cfg: &PpoConfig, device: &Device) -> Self {
        let mut adam = AdamConfig::new(cfg.lr);
        adam.eps = cfg.adam_eps;
        Self {
            cfg: cfg.clone(),
            acting: frozen_copy(&net),
            net,
            opt: adam.init(),
            device: device.clone(),
            updates: 0,
        }
    }

    /// Samples actions for `n` rows of inputs: unclipped Gaussian actions `[n, act]` (the mean
    /// when `deterministic`), their log-probabilities and the values; for a recurrent policy
    /// also the new states.
    #[allow(clippy::type_complexity)]
    pub fn act(
        &self,
        inputs: &[f32],
        rec: Option<(&[f32], &[f32])>,
        deterministic: bool,
        rng: &mut Rng,
    ) -> (Vec<f32>, Vec<f32>, Vec<f32>, Option<Vec<f32>>) {
        let net = &self.acting;
        let a = net.log_std.val().dims()[0];
        let i = net.input;
        let n = inputs.len() / i;
        let dev = &self.device;
        let x = matrix(inputs.to_vec(), n, i, dev);
        let rec = rec.map(|(r, h)| {
            let k = r.len() / n;
            (
                matrix(r.to_vec(), n, k, dev),
                matrix(h.to_vec(), n, net.core_dim(), dev),
            )
        });
        let (mean, value, h) = net.step(x, rec);
        let mean = to_vec(mean);
        let log_std = to_vec(net.log_std.val());
        let mut actions = mean.clone();
        let mut log_probs = vec![0.0; n];
        for r in 0..n {
            let eps: Vec<f32> = if deterministic {
                vec![0.0; a]
            } else {
                rng.normals(a)
            };
            for j in 0..a {
                actions[r * a + j] += log_std[j].exp() * eps[j];
            }
            log_probs[r] = log_prob_from_noise(&eps, &log_std);
        }
        (actions, log_probs, to_vec(value), h.map(to_vec))
    }

    /// Values of `n` rows (after the last step of a rollout, or of a truncated episode's final
    /// state).
    pub fn values(&self, inputs: &[f32], rec: Option<(&[f32], &[f32])>) -> Vec<f32> {
        let mut rng = Rng::new(0, 0);
        self.act(inputs, rec, true, &mut rng).2
    }

    /// Sets the learning rate for a run that has spent `done` of its budget (`[0, 1]`):
    /// `lr (1 - done)` with `anneal_lr`, `lr` otherwise.
    pub fn anneal(&mut self, done: f64) {
        let lr = if self.cfg.anneal_lr {
            self.cfg.lr * (1.0 - done.clamp(0.0, 1.0))
        } else {
            self.cfg.lr
        };
        self.opt.set_lr(lr);
    }

    /// PPO's update on one rollout (module docs, step 2).
    pub fn update(&mut self, ro: &Rollout, rng: &mut Rng) -> Result<PpoStats, NonFinite> {
        let cfg = self.cfg.clone();
        let (mut adv, ret) = gae(ro, cfg.gamma, cfg.gae_lambda);
        let n = adv.len();
        let mean = adv.iter().map(|&a| a as f64).sum::<f64>() / n as f64;
        let sd = (adv.iter().map(|&a| (a as f64 - mean).powi(2)).sum::<f64>() / n as f64).sqrt();
        for a in &mut adv {
            *a = ((*a as f64 - mean) / (sd + 1e-5)) as f32;
        }
        let recurrent = ro.core_dim > 0;
        // Recurrent policies train on whole environment sequences, others on single steps.
        let units = if recurrent { ro.envs } else { n };
        let per = units.div_ceil(cfg.minibatches.min(units));
        let mut sums = PpoStats::default();
        let mut count = 0.0;
        for _ in 0..cfg.epochs {
            let mut order: Vec<usize> = (0..units).collect();
            for k in (1..units).rev() {
                order.swap(k, rng.index(k + 1));
            }
            for chunk in order.chunks(per) {
                let rows: Vec<usize> = if recurrent {
                    chunk
                        .iter()
                        .flat_map(|&e| e * ro.steps..(e + 1) * ro.steps)
                        .collect()
                } else {
                    chunk.to_vec()
                };
                let s = self.minibatch_step(ro, chunk, &rows, &adv, &ret)?;
                sums.policy_loss += s.policy_loss;
                sums.value_loss += s.value_loss;
                sums.entropy += s.entropy;
                sums.approx_kl += s.approx_kl;
                sums.clip_fraction += s.clip_fraction;
                sums.grad_norm += s.grad_norm;
                count += 1.0;
            }
        }
        self.acting = frozen_copy(&self.net);
        self.updates += 1;
        Ok(PpoStats {
            policy_loss: sums.policy_loss / count,
            value_loss: sums.value_loss / count,
            entropy: sums.entropy / count,
            approx_kl: sums.approx_kl / count,
            clip_fraction: sums.clip_fraction / count,
            grad_norm: sums.grad_norm / count,
        })
    }

    fn minibatch_step(
        &mut self,
        ro: &Rollout,
        envs: &[usize],
        rows: &[usize],
        adv: &[f32],
        ret: &[f32],
    ) -> Result<PpoStats, NonFinite> {
        let dev = &self.device;
        let m = rows.len();
        let gather = |src: &[f32], w: usize| -> Vec<f32> {
            rows.iter()
                .flat_map(|&r| src[r * w..(r + 1) * w].iter().copied())
                .collect()
        };
        let col = |src: &[f32]| matrix(gather(src, 1), m, 1, dev);
        let (i, a) = (ro.input_dim, ro.act_dim);
        let (mean, value) = if ro.core_dim > 0 {
            let (b, t, h) = (envs.len(), ro.steps, ro.core_dim);
            let x = matrix(gather(&ro.inputs, i), m, i, dev).reshape([b, t, i]);
            let r =
                matrix(gather(&ro.rec, ro.rec_dim), m, ro.rec_dim, dev).reshape([b, t, ro.rec_dim]);
            let h0: Vec<f32> = envs
                .iter()
                .flat_map(|&e| ro.h0[e * h..(e + 1) * h].iter().copied())
                .collect();
            let keep = matrix(gather(&ro.keep, 1), b, t, dev);
            self.net
                .sequences(x, Some((r, matrix(h0, b, h, dev), keep)))
        } else {
            let x = matrix(gather(&ro.inputs, i), m, i, dev).reshape([m, 1, i]);
            self.net.sequences(x, None)
        };
        let log_std = self.net.log_std.val();
        let actions = matrix(gather(&ro.actions, a), m, a, dev);
        let log_prob = trmrl_nn::gaussian::log_normal(
            actions,
            mean,
            log_std.clone().unsqueeze::<2>().repeat_dim(0, m),
        );
        let old = col(&ro.log_probs);
        let ratio = (log_prob.clone() - old.clone()).exp();
        let advantage = col(adv);
        let eps = self.cfg.clip;
        let surrogate = (ratio.clone() * advantage.clone())
            .min_pair(ratio.clone().clamp(1.0 - eps, 1.0 + eps) * advantage);
        let policy_loss = surrogate.mean().neg();
        let returns = col(ret);
        let old_value = col(&ro.values);
        let huber = self.cfg.huber_value;
        // l(x): x^2, or Huber as 0.5 m^2 + (|x| - m) with m = min(|x|, 1).
        let l = |x: Tensor<2>| {
            if huber {
                let a = x.abs();
                let m = a.clone().clamp_max(1.0);
                m.clone().square().mul_scalar(0.5) + a - m
            } else {
                x.square()
            }
        };
        let unclipped = l(value.clone() - returns.clone());
        let value_loss = if self.cfg.clip_value {
            let clipped = old_value.clone() + (value - old_value).clamp(-eps, eps);
            unclipped.max_pair(l(clipped - returns))
        } else {
            unclipped
        }
        .mean()
        .mul_scalar(0.5);
        // The Gaussian's entropy: sum_j (log sigma_j + (1 + log 2 pi) / 2).
        let entropy = log_std.add_scalar(0.5 + HALF_LOG_2PI).sum();
        let loss = policy_loss.clone() + value_loss.clone().mul_scalar(self.cfg.value_coef)
            - entropy.clone().mul_scalar(self.cfg.entropy_coef);
        let stats = PpoStats {
            policy_loss: scalar(policy_loss) as f64,
            value_loss: scalar(value_loss) as f64,
            entropy: scalar(entropy.clone()) as f64,
            approx_kl: scalar((old - log_prob).mean()) as f64,
            clip_fraction: {
                let r = to_vec(ratio);
                r.iter().filter(|x| (**x - 1.0).abs() > eps).count() as f64 / m as f64
            },
            grad_norm: 0.0,
        };
        if !(stats.policy_loss.is_finite() && stats.value_loss.is_finite()) {
            return Err(NonFinite {
                what: "PPO loss",
                update: self.updates,
            });
        }
        let mut grads = loss.backward();
        let net = std::mem::replace(&mut self.net, frozen_copy(&self.acting));
        let (net, norm) = self
            .opt
            .step_clip_global(net, &mut grads, self.cfg.max_grad_norm);
        self.net = net;
        if !norm.is_finite() {
            return Err(NonFinite {
                what: "PPO gradient",
                update: self.updates,
            });
        }
        Ok(PpoStats {
            grad_norm: norm as f64,
            ..stats
        })
    }

    pub fn save(&self, ck: &mut Checkpoint, prefix: &str) {
        ck.put_module(&format!("{prefix}net"), &self.net);
        ck.put_bytes(&format!("{prefix}opt"), self.opt.to_bytes());
    }

    pub fn load(&mut self, ck: &Checkpoint, prefix: &str) -> Result<(), CheckpointError> {
        let net = std::mem::replace(&mut self.net, frozen_copy(&self.acting));
        self.net = ck.load_module(&format!("{prefix}net"), net)?;
        let mut adam = AdamConfig::new(self.cfg.lr);
        adam.eps = self.cfg.adam_eps;
        let fresh = std::mem::replace(&mut self.opt, adam.init());
        self.opt = fresh
            .load_bytes(ck.bytes(&format!("{prefix}opt"))?)
            .map_err(CheckpointError::Corrupt)?;
        self.acting = frozen_copy(&self.net);
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use trmrl_nn::device::default_device;

    /// GAE by its recursion, against the closed form on a two-environment rollout with a cut.
    #[test]
    fn gae_matches_the_closed_form_and_stops_at_ends() {
        let mut ro = Rollout::new(2, 3, 1, 0, 1, 0);
        ro.rewards = vec![1.0, 2.0, 3.0, 0.5, 0.0, -1.0];
        ro.values = vec![0.1, 0.2, 0.3, 0.4, 0.5, 0.6];
        ro.ends = vec![false, true, false, false, false, false];
        ro.last_values = vec![10.0, 2.0];
        let (g, l) = (0.9f64, 0.8f64);
        let (adv, ret) = gae(&ro, g, l);
        let d = |r: f64, v: f64, next: f64| r + g * next - v;
        // Environment 0: step 1 ends its trajectory; step 2 bootstraps from last_values[0].
        let a2 = d(3.0, 0.3, 10.0);
        let a1 = d(2.0, 0.2, 0.0);
        let a0 = d(1.0, 0.1, 0.2) + g * l * a1;
        // Environment 1: no cut.
        let b2 = d(-1.0, 0.6, 2.0);
        let b1 = d(0.0, 0.5, 0.6) + g * l * b2;
        let b0 = d(0.5, 0.4, 0.5) + g * l * b1;
        for (got, want) in adv.iter().zip([a0, a1, a2, b0, b1, b2]) {
            assert!((*got as f64 - want).abs() < 1e-5, "{got} vs {want}");
        }
        for i in 0..6 {
            assert!((ret[i] - (adv[i] + ro.values[i])).abs() < 1e-6);
        }
    }

    /// One update on a rollout whose advantages favour positive actions moves the policy mean
    /// up, and the reported statistics are sane.
    #[test]
    fn an_update_moves_the_policy_towards_advantageous_actions() {
        let d = default_device();
        let mut rng = Rng::new(1, 0);
        let cfg = PpoConfig {
            hidden: vec![16],
            epochs: 4,
            minibatches: 2,
            clip: 0.2,
            lr: 3e-3,
            ..Default::default()
        };
        let net = ActorCritic::new(2, 0, 0, true, 1, &cfg, &mut rng, &d);
        let mut ppo = Ppo::new(net, &cfg, &d);
        let (n, t) = (4, 16);
        let mut ro = Rollout::new(n, t, 2, 0, 1, 0);
        ro.inputs = rng.normals(n * t * 2);
        let (acts, logp, vals, _) = ppo.act(&ro.inputs, None, false, &mut rng);
        ro.rewards = acts.iter().map(|a| a.signum()).collect();
        ro.ends = vec![true; n * t];
        (ro.actions, ro.log_probs, ro.values) = (acts, logp, vals);
        let mean0: f32 = ppo.act(&ro.inputs, None, true, &mut rng).0.iter().sum();
        let stats = ppo.update(&ro, &mut rng).unwrap();
        let mean1: f32 = ppo.act(&ro.inputs, None, true, &mut rng).0.iter().sum();
        assert!(mean1 > mean0, "mean action {mean0} -> {mean1}");
        assert!(stats.grad_norm > 0.0 && stats.approx_kl.is_finite());
        assert!((0.0..=1.0).contains(&stats.clip_fraction));
        assert_eq!(ppo.updates, 1);
    }
}
