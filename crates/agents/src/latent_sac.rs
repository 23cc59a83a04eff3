//! Soft actor-critic conditioned on a task latent, in the form PEARL and TRMRL share (Haarnoja et
//! al. 2018a with a state-value network, as in rlkit): a tanh-Gaussian policy `pi(a | s, z)`,
//! twin critics `Q_i(s, z, a)`, a value net `V(s, z)` with a Polyak target `V'`, a temperature
//! `alpha` (fixed, as PEARL and the TRMRL authors keep it, or learned, as SAC's own default)
//! and a reward scale `c`.
//!
//! With `x = [s, z]`, one update on rows `(x, a)` with a Bellman target `y` supplied by the
//! algorithm (`y = c r + g V'(x')`, from real transitions for PEARL, from the model for TRMRL):
//!
//! ```text
//! J_Q  = mean (Q_1(x, a) - y)^2 + mean (Q_2(x, a) - y)^2
//! a~ ~ pi(. | x) (reparameterized),  q~ = min_i Q_i(x, a~)       (critics not updated by these)
//! J_V  = mean (V(x) - [q~ - alpha log pi(a~ | x)])^2                 (target detached)
//! J_pi = mean [alpha log pi(a~ | x) - q~] + w_mu mean mu^2 + w_sigma mean (log sigma)^2
//! J_alpha = mean [-log alpha (log pi(a~ | x) + H_target)]          (only with learn_alpha)
//! one Adam step on each; V' <- (1 - tau) V' + tau V
//! ```
//!
//! With a fixed `alpha = 1` the reward scale `c` sets the balance of reward and entropy (`c = 5`
//! on rewards in `[0, 1]` and 6 action dimensions leaves the entropy term dominant on the
//! walker); a learned `alpha` finds the balance from the target entropy `H_target = -|A|`
//! (Haarnoja et al. 2018b), whatever `c`.
//!
//! With `bootstrap = "critics"` the target bootstraps from Polyak targets of the critics instead
//! of `V'`, as SAC's second form does (Haarnoja et al. 2018b, and this crate's `sac`):
//!
//! ```text
//! y = c r + g (1 - d) [min_i Q'_i(x', a') - alpha log pi(a' | x')],   a' ~ pi(. | x')
//! Q'_i <- (1 - tau) Q'_i + tau Q_i after each critic step
//! ```
//!
//! `V` and `V'` are still trained then: TRMRL's task-relevant loss (Eq. 8) reads `V'`, and the
//! diagnostics' value error too. Session 17 found the meta-RL agents' learner slower than
//! `sac` on the walker at the same rows and updates (docs/walker-probes.md); the value network
//! is one of the ways the two differ, and this option takes it out of the critics' target.
//!
//! The critic loss is exposed separately ([`LatentSac::q_loss`], [`LatentSac::step_q`]) because
//! PEARL back-propagates it into the context encoder as well; the value and policy losses always
//! see the latent detached.

use serde::{Deserialize, Serialize};
use trmrl_envs::Transitions;
use trmrl_nn::burn::tensor::Gradients;
use trmrl_nn::checkpoint::{Checkpoint, CheckpointError};
use trmrl_nn::critic::{CriticConfig, Temperature, TwinQ, ValueNet, frozen_copy, polyak_update};
use trmrl_nn::encoder::ContextEncoder;
use trmrl_nn::optim::{Adam, AdamConfig};
use trmrl_nn::policy::{PolicyConfig, TanhGaussianPolicy};
use trmrl_nn::rng::Rng;
use trmrl_nn::tensor::{matrix, repeat_row, scalar, to_vec};
use trmrl_nn::{Device, Tensor};

/// What the Bellman target bootstraps from.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Bootstrap {
    /// `V'(x')`, the Polyak target of the value network (PEARL's and the TRMRL authors' form).
    #[default]
    Value,
    /// `min_i Q'_i(x', a') - alpha log pi(a' | x')` with `a' ~ pi(. | x')`, from Polyak targets
    /// of the critics (SAC's form without a value network).
    Critics,
}

/// Hyperparameters of the latent-conditioned SAC (defaults: PEARL and the TRMRL authors).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LatentSacConfig {
    /// Hidden widths of the policy, each Q and V.
    pub hidden: Vec<usize>,
    pub policy_lr: f64,
    pub q_lr: f64,
    pub v_lr: f64,
    /// Discount `g`.
    pub gamma: f32,
    /// Polyak rate of `V'` (and of `Q'` with `bootstrap = "critics"`).
    pub tau: f32,
    /// The Bellman target's bootstrap: `value` (`V'`) or `critics` (`Q'` and the policy).
    pub bootstrap: Bootstrap,
    /// Reward scale `c` (with `alpha = 1`, the inverse temperature).
    pub reward_scale: f32,
    /// The temperature: fixed, or the initial value when `learn_alpha`.
    pub alpha: f32,
    /// Learn `alpha` towards the target entropy (SAC's default; off in the authors' configs).
    pub learn_alpha: bool,
    /// Target entropy `H_target` of the learned temperature; `None`: `-|A|`.
    pub target_entropy: Option<f32>,
    /// Adam learning rate of `log alpha`.
    pub alpha_lr: f64,
    /// Weight of `mean mu^2` in the policy loss.
    pub policy_mean_reg: f32,
    /// Weight of `mean (log sigma)^2` in the policy loss.
    pub policy_std_reg: f32,
    /// Per-tensor gradient-norm clip of every optimizer; `None` disables it.
    pub clip_norm: Option<f32>,
    /// In [`LatentSac::update`], run the critic step and the value/policy steps on two threads
    /// (they read the same parameters, so the numbers are the same as on one).
    pub parallel: bool,
}

impl Default for LatentSacConfig {
    fn default() -> Self {
        Self {
            hidden: vec![300, 300, 300],
            policy_lr: 3e-4,
            q_lr: 3e-4,
            v_lr: 3e-4,
            gamma: 0.99,
            tau: 0.005,
            bootstrap: Bootstrap::Value,
            reward_scale: 5.0,
            alpha: 1.0,
            learn_alpha: false,
            target_entropy: None,
            alpha_lr: 3e-4,
            policy_mean_reg: 1e-3,
            policy_std_reg: 1e-3,
            clip_norm: None,
            parallel: false,
        }
    }
}

impl LatentSacConfig {
    pub fn validate(&self) -> Result<(), String> {
        if self.hidden.is_empty() || self.hidden.contains(&0) {
            return Err("sac.hidden must list positive layer widths".into());
        }
        for (name, lr) in [
            ("policy_lr", self.policy_lr),
            ("q_lr", self.q_lr),
            ("v_lr", self.v_lr),
        ] {
            if !(lr > 0.0 && lr.is_finite()) {
                return Err(format!("sac.{name} must be positive, got {lr}"));
            }
        }
        if !(0.0..1.0).contains(&self.gamma) {
            return Err(format!("sac.gamma must be in [0, 1), got {}", self.gamma));
        }
        if !(self.tau > 0.0 && self.tau <= 1.0) {
            return Err(format!("sac.tau must be in (0, 1], got {}", self.tau));
        }
        if !(self.alpha >= 0.0 && self.reward_scale > 0.0) {
            return Err("sac.alpha must be >= 0 and sac.reward_scale > 0".into());
        }
        if self.learn_alpha && !(self.alpha > 0.0 && self.alpha_lr > 0.0) {
            return Err(
                "sac.learn_alpha needs sac.alpha > 0 (its initial value) and sac.alpha_lr > 0"
                    .into(),
            );
        }
        Ok(())
    }

    fn adam(&self, lr: f64) -> Adam {
        AdamConfig {
            clip_norm: self.clip_norm,
            ..AdamConfig::new(lr)
        }
        .init()
    }
}

/// Scalars of one update, for logs.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct LatentSacStats {
    pub q_loss: f32,
    pub v_loss: f32,
    pub policy_loss: f32,
    /// Mean `-log pi(a~ | x)`.
    pub entropy: f32,
    /// Mean `Q_1(x, a)`.
    pub q_mean: f32,
    /// The temperature this update used.
    pub alpha: f32,
}

/// Networks and optimizers of the latent-conditioned SAC.
pub struct LatentSac {
    pub cfg: LatentSacConfig,
    pub obs_dim: usize,
    pub act_dim: usize,
    pub latent: usize,
    pub policy: TanhGaussianPolicy,
    pub q: TwinQ,
    pub v: ValueNet,
    pub v_target: ValueNet,
    /// Polyak targets of the critics; read and updated only with `bootstrap = "critics"`.
    pub q_target: TwinQ,
    /// `log alpha`; trained only with `learn_alpha`.
    pub temperature: Temperature,
    policy_opt: Adam,
    alpha_opt: Adam,
    target_entropy: f32,
    q_opt: Adam,
    v_opt: Adam,
    device: Device,
}

impl LatentSac {
    /// Networks drawn from `init`.
    pub fn new(
        obs_dim: usize,
        act_dim: usize,
        latent: usize,
        cfg: LatentSacConfig,
        init: &mut Rng,
        device: &Device,
    ) -> Self {
        let x = obs_dim + latent;
        let policy = PolicyConfig::new(x, &cfg.hidden, act_dim).init(init, device);
        let critic = CriticConfig::new(&cfg.hidden);
        let q = critic.twin_q(x, act_dim, init, device);
        let v = critic.v(x, init, device);
        let v_target = frozen_copy(&v);
        let q_target = frozen_copy(&q);
        Self {
            temperature: Temperature::new(cfg.alpha.max(f32::MIN_POSITIVE), device),
            alpha_opt: cfg.adam(cfg.alpha_lr),
            target_entropy: cfg.target_entropy.unwrap_or(-(act_dim as f32)),
            policy_opt: cfg.adam(cfg.policy_lr),
            q_opt: cfg.adam(cfg.q_lr),
            v_opt: cfg.adam(cfg.v_lr),
            cfg,
            obs_dim,
            act_dim,
            latent,
            policy,
            q,
            v,
            v_target,
            q_target,
            device: device.clone(),
        }
    }

    /// The current temperature.
    pub fn alpha(&self) -> f32 {
        if self.cfg.learn_alpha {
            self.temperature.alpha()
        } else {
            self.cfg.alpha
        }
    }

    /// `x = [s, z]` row-wise.
    pub fn input(obs: Tensor<2>, z: Tensor<2>) -> Tensor<2> {
        Tensor::cat(vec![obs, z], 1)
    }

    /// `V'(x)` without gradient, `[n, 1]`.
    pub fn target_value(&self, x: Tensor<2>) -> Tensor<2> {
        self.v_target.forward(x).detach()
    }

    /// The Bellman target `y = c r + g (1 - d) b(x')`, detached, where `b` is `V'` or, with
    /// `bootstrap = "critics"`, `min_i Q'_i(x', a') - alpha log pi(a' | x')` at an action
    /// `a' ~ pi(. | x')` drawn from `rng` (which only that form reads, so runs with `V'` keep
    /// their noise streams).
    pub fn bellman_target(
        &self,
        reward: Tensor<2>,
        next_x: Tensor<2>,
        terminal: Tensor<2>,
        rng: &mut Rng,
    ) -> Tensor<2> {
        let not_done = terminal.neg().add_scalar(1.0);
        let next_value = match self.cfg.bootstrap {
            Bootstrap::Value => self.target_value(next_x),
            Bootstrap::Critics => {
                let [n, _] = next_x.dims();
                let eps = matrix(rng.normals(n * self.act_dim), n, self.act_dim, &self.device);
                let next = frozen_copy(&self.policy).sample_with_noise(next_x.clone(), eps);
                (self.q_target.min(next_x, next.action) - next.log_prob.mul_scalar(self.alpha()))
                    .detach()
            }
        };
        (reward.mul_scalar(self.cfg.reward_scale)
            + not_done * next_value.mul_scalar(self.cfg.gamma))
        .detach()
    }

    /// The Polyak step of `Q'` after a critic step (only with `bootstrap = "critics"`).
    fn track_critics(&mut self) {
        if self.cfg.bootstrap == Bootstrap::Critics {
            self.q_target = polyak_update(
                std::mem::replace(&mut self.q_target, frozen_copy(&self.q)),
                &self.q,
                self.cfg.tau,
            );
        }
    }

    /// `J_Q` and the mean of `Q_1(x, a)`. Gradients of `J_Q` reach whatever `x` was computed
    /// from (PEARL's encoder) as well as the critics.
    pub fn q_loss(&self, x: Tensor<2>, a: Tensor<2>, y: Tensor<2>) -> (Tensor<1>, f32) {
        twin_q_loss(&self.q, x, a, y)
    }

    /// One Adam step of the critics from a backward pass of [`LatentSac::q_loss`] (and the
    /// Polyak step of `Q'` where it is used).
    pub fn step_q(&mut self, grads: &mut Gradients) {
        self.q = self.q_opt.step(self.q.clone(), grads);
        self.track_critics();
    }

    /// `J_V` and `J_pi` on detached inputs `x` with reparameterization noise `eps`
    /// (`[n, act]`), one Adam step on each, then the Polyak step of `V'`. The critics are read
    /// as they are now (call before or after [`LatentSac::step_q`], consistently).
    /// Returns `(J_V, J_pi, mean -log pi)`.
    pub fn actor_value_step(&mut self, x: Tensor<2>, eps: Tensor<2>) -> (f32, f32, f32) {
        let x = x.detach();
        let alpha = self.alpha();
        let q_view = frozen_copy(&self.q);
        let s = self.policy.sample_with_noise(x.clone(), eps);
        let q_new = q_view.min(x.clone(), s.action.clone());
        let v_goal = (q_new.clone() - s.log_prob.clone().mul_scalar(alpha)).detach();
        let v_loss = (self.v.forward(x) - v_goal).square().mean();
        let policy_loss = (s.log_prob.clone().mul_scalar(alpha) - q_new).mean()
            + s.mean.square().mean().mul_scalar(self.cfg.policy_mean_reg)
            + s.log_std
                .square()
                .mean()
                .mul_scalar(self.cfg.policy_std_reg);
        let (vl, pl) = (scalar(v_loss.clone()), scalar(policy_loss.clone()));
        let log_prob = s.log_prob.detach();
        let entropy = -scalar(log_prob.clone().mean());
        // One backward pass: V's loss does not depend on the policy (its goal is detached) and
        // the policy's loss does not involve V, so each optimizer sees only its own gradient.
        // The temperature enters both as a number, so its own loss reaches only `log alpha`.
        let mut grads = if self.cfg.learn_alpha {
            let alpha_loss = self.temperature.loss(log_prob, self.target_entropy);
            (v_loss + policy_loss + alpha_loss).backward()
        } else {
            (v_loss + policy_loss).backward()
        };
        self.v = self.v_opt.step(self.v.clone(), &mut grads);
        self.policy = self.policy_opt.step(self.policy.clone(), &mut grads);
        if self.cfg.learn_alpha {
            self.temperature = self.alpha_opt.step(self.temperature.clone(), &mut grads);
        }
        self.v_target = polyak_update(
            std::mem::replace(&mut self.v_target, frozen_copy(&self.v)),
            &self.v,
            self.cfg.tau,
        );
        (vl, pl, entropy)
    }

    /// One full update with a given target (TRMRL's planning step): critic step, then value and
    /// policy steps, all from the parameters before the update.
    pub fn update(
        &mut self,
        x: Tensor<2>,
        a: Tensor<2>,
        y: Tensor<2>,
        rng: &mut Rng,
    ) -> LatentSacStats {
        let [n, _] = x.dims();
        let eps = matrix(rng.normals(n * self.act_dim), n, self.act_dim, &self.device);
        let x = x.detach();
        let alpha = self.alpha();
        if self.cfg.parallel {
            let q = self.q.clone();
            let mut q_opt = std::mem::replace(&mut self.q_opt, AdamConfig::new(1.0).init());
            let xq = x.clone();
            let ((q, ql, q_mean), (v_loss, policy_loss, entropy)) = std::thread::scope(|sc| {
                let critic = sc.spawn(|| {
                    let (loss, q_mean) = twin_q_loss(&q, xq, a, y);
                    let ql = scalar(loss.clone());
                    let mut grads = loss.backward();
                    (q_opt.step(q.clone(), &mut grads), ql, q_mean)
                });
                let av = self.actor_value_step(x, eps);
                (critic.join().expect("critic thread panicked"), av)
            });
            self.q = q;
            self.q_opt = q_opt;
            self.track_critics();
            return LatentSacStats {
                q_loss: ql,
                v_loss,
                policy_loss,
                entropy,
                q_mean,
                alpha,
            };
        }
        let (q_loss, q_mean) = self.q_loss(x.clone(), a, y);
        let ql = scalar(q_loss.clone());
        // The actor and value steps read the critics from before this update (as in rlkit's
        // ordering of the losses), so do them first.
        let (v_loss, policy_loss, entropy) = self.actor_value_step(x, eps);
        let mut grads = q_loss.backward();
        self.step_q(&mut grads);
        LatentSacStats {
            q_loss: ql,
            v_loss,
            policy_loss,
            entropy,
            q_mean,
            alpha,
        }
    }

    /// The critic against its one-step target on `n` real transitions under one latent `z`
    /// (`[d]`), without gradient, on the host: `(c r + g V'(s', z), min_i Q_i(s, a, z))`, each
    /// `[n]`. The smaller critic is what the actor follows. The target bootstraps from `V'`
    /// whatever `bootstrap` says (it draws no action), so it is the fixed point the critics fit
    /// with `bootstrap = "value"`, the setting of every published run.
    pub fn critic_view(
        &self,
        obs: &[f32],
        act: &[f32],
        rew: &[f32],
        next_obs: &[f32],
        z: &[f32],
    ) -> (Vec<f32>, Vec<f32>) {
        let n = rew.len();
        let dev = &self.device;
        assert_eq!(z.len(), self.latent, "one latent of the agent's size");
        let zs = repeat_row(z, n, dev);
        let x = Self::input(matrix(obs.to_vec(), n, self.obs_dim, dev), zs.clone());
        let next_x = Self::input(matrix(next_obs.to_vec(), n, self.obs_dim, dev), zs);
        let y = matrix(rew.to_vec(), n, 1, dev).mul_scalar(self.cfg.reward_scale)
            + self.target_value(next_x).mul_scalar(self.cfg.gamma);
        let q = frozen_copy(&self.q).min(x, matrix(act.to_vec(), n, self.act_dim, dev));
        (to_vec(y), to_vec(q))
    }

    /// Actions in `[-1, 1]^m` for a batch of observations `obs` (`[n, obs]`, row-major) and
    /// latents `z` (`[n, d]`): samples, or `tanh(mu)` if `deterministic`.
    pub fn act(&self, obs: &[f32], z: &[f32], deterministic: bool, rng: &mut Rng, out: &mut [f32]) {
        let n = obs.len() / self.obs_dim;
        let x = Self::input(
            matrix(obs.to_vec(), n, self.obs_dim, &self.device),
            matrix(z.to_vec(), n, self.latent, &self.device),
        );
        let policy = frozen_copy(&self.policy);
        let a = if deterministic {
            policy.mode(x)
        } else {
            policy.sample(x, rng).action
        };
        out.copy_from_slice(&to_vec(a));
    }

    pub fn save(&self, ck: &mut Checkpoint, prefix: &str) {
        ck.put_module(&format!("{prefix}policy"), &self.policy);
        ck.put_module(&format!("{prefix}q"), &self.q);
        ck.put_module(&format!("{prefix}v"), &self.v);
        ck.put_module(&format!("{prefix}v_target"), &self.v_target);
        // Only runs that bootstrap from the critics keep `Q'` (older checkpoints keep their
        // layout).
        if self.cfg.bootstrap == Bootstrap::Critics {
            ck.put_module(&format!("{prefix}q_target"), &self.q_target);
        }
        ck.put_bytes(&format!("{prefix}policy_opt"), self.policy_opt.to_bytes());
        ck.put_bytes(&format!("{prefix}q_opt"), self.q_opt.to_bytes());
        ck.put_bytes(&format!("{prefix}v_opt"), self.v_opt.to_bytes());
        // Only a learned temperature has state (and checkpoints of fixed-temperature runs keep
        // their layout).
        if self.cfg.learn_alpha {
            ck.put_module(&format!("{prefix}temperature"), &self.temperature);
            ck.put_bytes(&format!("{prefix}alpha_opt"), self.alpha_opt.to_bytes());
        }
    }

    pub fn load(mut self, ck: &Checkpoint, prefix: &str) -> Result<Self, CheckpointError> {
        let p = |s: &str| format!("{prefix}{s}");
        self.policy = ck.load_module(&p("policy"), self.policy)?;
        self.q = ck.load_module(&p("q"), self.q)?;
        self.v = ck.load_module(&p("v"), self.v)?;
        self.v_target = ck.load_module(&p("v_target"), self.v_target)?;
        if self.cfg.bootstrap == Bootstrap::Critics {
            self.q_target = ck.load_module(&p("q_target"), self.q_target)?;
        }
        self.policy_opt = load_opt(ck, &p("policy_opt"), self.policy_opt)?;
        self.q_opt = load_opt(ck, &p("q_opt"), self.q_opt)?;
        self.v_opt = load_opt(ck, &p("v_opt"), self.v_opt)?;
        if self.cfg.learn_alpha {
            self.temperature = ck.load_module(&p("temperature"), self.temperature)?;
            self.alpha_opt = load_opt(ck, &p("alpha_opt"), self.alpha_opt)?;
        }
        Ok(self)
    }
}

/// `J_Q = mean (Q_1(x, a) - y)^2 + mean (Q_2(x, a) - y)^2` (target detached) and the mean of
/// `Q_1(x, a)`.
fn twin_q_loss(q: &TwinQ, x: Tensor<2>, a: Tensor<2>, y: Tensor<2>) -> (Tensor<1>, f32) {
    let (q1, q2) = q.forward(x, a);
    let q_mean = scalar(q1.clone().mean());
    let y = y.detach();
    (
        (q1 - y.clone()).square().mean() + (q2 - y).square().mean(),
        q_mean,
    )
}

/// An optimizer state stored under `name`.
pub fn load_opt(ck: &Checkpoint, name: &str, opt: Adam) -> Result<Adam, CheckpointError> {
    opt.load_bytes(ck.bytes(name)?)
        .map_err(CheckpointError::Corrupt)
}

// The latents PEARL and TRMRL both feed this SAC: a task's posterior on the host, and the
// prior rows of `prior_share`.

/// The posterior of one task's transitions under `encoder`, on the host.
pub fn encoder_posterior(
    encoder: &ContextEncoder,
    context: &Transitions,
    device: &Device,
) -> (Vec<f32>, Vec<f32>) {
    let (o, a) = (context.obs_dim, context.act_dim);
    let w = 2 * o + a + 1;
    let mut rows = Vec::with_capacity(context.len() * w);
    for i in 0..context.len() {
        let (s, act, r, s2, _) = context.get(i);
        rows.extend_from_slice(s);
        rows.extend_from_slice(act);
        rows.push(r);
        rows.extend_from_slice(s2);
    }
    let enc = frozen_copy(encoder);
    let post = enc.posterior(matrix(rows, context.len(), w, device), 1);
    (to_vec(post.mean), to_vec(post.var))
}

/// Tasks of a meta-batch of `tasks` at prior latents for a `prior_share` of `share`: the
/// nearest whole number of tasks.
pub(crate) fn prior_tasks(share: f32, tasks: usize) -> usize {
    (share * tasks as f32).round() as usize
}

/// `z` (`[n, d]`) with its first `k` rows replaced by draws from the prior `N(0, I)`, drawn
/// after `z` itself so that `k = 0` keeps every number (`prior_share`, TRMRL's and PEARL's).
pub(crate) fn with_prior_rows(z: Tensor<2>, k: usize, rng: &mut Rng, device: &Device) -> Tensor<2> {
    if k == 0 {
        return z;
    }
    let [n, d] = z.dims();
    let prior = matrix(rng.normals(k * d), k, d, device);
    Tensor::cat(vec![prior, z.slice([k..n, 0..d])], 0)
}

#[cfg(test)]
mod tests {
    use super::*;
    use trmrl_nn::device::default_device;
    use trmrl_nn::tensor::flat_params;

    /// With `g = 0` the critics fit `y = c r`; V follows `min Q - alpha log pi`; the policy moves.
    #[test]
    fn updates_fit_the_given_target() {
        let d = default_device();
        let cfg = LatentSacConfig {
            hidden: vec![32],
            q_lr: 3e-3,
            v_lr: 3e-3,
            gamma: 0.0,
            tau: 0.1,
            ..LatentSacConfig::default()
        };
        let mut rng = Rng::new(0, 0);
        let mut sac = LatentSac::new(3, 2, 2, cfg, &mut rng, &d);
        let x = matrix(rng.normals(64 * 5), 64, 5, &d);
        let a = matrix(rng.normals(64 * 2), 64, 2, &d).clamp(-1.0, 1.0);
        let y = matrix(vec![2.0; 64], 64, 1, &d);
        let p0 = flat_params(&sac.policy);
        let first = sac.update(x.clone(), a.clone(), y.clone(), &mut rng);
        let mut last = first;
        for _ in 0..200 {
            last = sac.update(x.clone(), a.clone(), y.clone(), &mut rng);
        }
        assert!(last.q_loss < 0.05 * first.q_loss, "{first:?} -> {last:?}");
        assert!((last.q_mean - 2.0).abs() < 0.15, "{last:?}");
        assert_ne!(flat_params(&sac.policy), p0);
        assert!(last.v_loss.is_finite() && last.entropy.is_finite());
    }

    /// `bootstrap = "critics"`: the target is `c r + g [min Q'(x', a') - alpha log pi(a' | x')]`
    /// at the action drawn from the given stream, `Q'` trails the critics by Polyak steps and
    /// survives a checkpoint; `bootstrap = "value"` reads `V'` and draws nothing from the stream.
    #[test]
    fn critics_bootstrap_reads_the_target_critics() {
        let d = default_device();
        let cfg = LatentSacConfig {
            hidden: vec![16],
            bootstrap: Bootstrap::Critics,
            gamma: 0.9,
            tau: 0.1,
            learn_alpha: true,
            alpha: 0.3,
            ..LatentSacConfig::default()
        };
        let mut rng = Rng::new(6, 0);
        let mut sac = LatentSac::new(3, 2, 2, cfg.clone(), &mut rng, &d);
        let x = matrix(rng.normals(32 * 5), 32, 5, &d);
        let next_x = matrix(rng.normals(32 * 5), 32, 5, &d);
        let a = matrix(rng.normals(32 * 2), 32, 2, &d).clamp(-1.0, 1.0);
        let r = matrix(rng.normals(32), 32, 1, &d);
        let done = Tensor::zeros([32, 1], &d);

        let by_hand = |sac: &LatentSac, stream: &mut Rng| {
            let eps = matrix(stream.normals(32 * 2), 32, 2, &d);
            let next = sac.policy.sample_with_noise(next_x.clone(), eps);
            let soft = sac.q_target.min(next_x.clone(), next.action)
                - next.log_prob.mul_scalar(sac.alpha());
            to_vec(r.clone().mul_scalar(sac.cfg.reward_scale) + soft.mul_scalar(0.9))
        };
        let y = sac.bellman_target(r.clone(), next_x.clone(), done.clone(), &mut Rng::new(1, 0));
        let expected = by_hand(&sac, &mut Rng::new(1, 0));
        for (u, v) in to_vec(y.clone()).iter().zip(&expected) {
            assert!((u - v).abs() < 1e-5, "{u} vs {v}");
        }

        let (q0, qt0) = (flat_params(&sac.q), flat_params(&sac.q_target));
        assert_eq!(q0, qt0);
        for _ in 0..5 {
            let y = sac.bellman_target(r.clone(), next_x.clone(), done.clone(), &mut rng);
            sac.update(x.clone(), a.clone(), y, &mut rng);
        }
        let (q, qt) = (flat_params(&sac.q), flat_params(&sac.q_target));
        // Q' moved from its start, towards Q, and not all the way.
        let dist =
            |u: &[f32], v: &[f32]| u.iter().zip(v).map(|(a, b)| (a - b).powi(2)).sum::<f32>();
        assert!(dist(&qt, &qt0) > 0.0 && dist(&qt, &q) > 0.0);
        assert!(dist(&qt, &q) < dist(&qt0, &q));

        let mut ck = Checkpoint::new();
        sac.save(&mut ck, "s/");
        let loaded = LatentSac::new(3, 2, 2, cfg, &mut Rng::new(9, 0), &d)
            .load(&ck, "s/")
            .unwrap();
        assert_eq!(flat_params(&loaded.q_target), qt);

        // The value form reads V' and leaves the stream where it was.
        let value = LatentSac::new(
            3,
            2,
            2,
            LatentSacConfig {
                hidden: vec![16],
                gamma: 0.9,
                ..LatentSacConfig::default()
            },
            &mut Rng::new(6, 0),
            &d,
        );
        let mut stream = Rng::new(3, 0);
        let y = value.bellman_target(r.clone(), next_x.clone(), done, &mut stream);
        let v = value.target_value(next_x.clone());
        let expected = to_vec(r.mul_scalar(value.cfg.reward_scale) + v.mul_scalar(0.9));
        assert_eq!(to_vec(y), expected);
        assert_eq!(stream.next_u64(), Rng::new(3, 0).next_u64());
        let mut ck = Checkpoint::new();
        value.save(&mut ck, "s/");
        assert!(
            !ck.has("s/q_target"),
            "a value-form checkpoint keeps its layout"
        );
    }

    /// Two threads change nothing but the speed.
    #[test]
    fn parallel_update_gives_the_same_numbers() {
        let d = default_device();
        let run = |parallel| {
            let cfg = LatentSacConfig {
                hidden: vec![16],
                parallel,
                ..LatentSacConfig::default()
            };
            let mut rng = Rng::new(4, 0);
            let mut sac = LatentSac::new(3, 2, 2, cfg, &mut rng, &d);
            let x = matrix(rng.normals(32 * 5), 32, 5, &d);
            let a = matrix(rng.normals(32 * 2), 32, 2, &d).clamp(-1.0, 1.0);
            let y = matrix(rng.normals(32), 32, 1, &d);
            let stats: Vec<LatentSacStats> = (0..4)
                .map(|_| sac.update(x.clone(), a.clone(), y.clone(), &mut rng))
                .collect();
            (
                stats,
                flat_params(&sac.q),
                flat_params(&sac.policy),
                flat_params(&sac.v_target),
            )
        };
        assert_eq!(run(true), run(false));
    }

    /// A learned temperature moves towards the target entropy (down when the policy is more
    /// random than the target, up when less), a fixed one stays, and both survive a
    /// checkpoint.
    #[test]
    fn learned_temperature_follows_the_target_entropy() {
        let d = default_device();
        let alpha_after = |learn_alpha: bool, target: f32| {
            let cfg = LatentSacConfig {
                hidden: vec![16],
                learn_alpha,
                alpha: 0.5,
                alpha_lr: 1e-2,
                target_entropy: Some(target),
                ..LatentSacConfig::default()
            };
            let mut rng = Rng::new(2, 0);
            let mut sac = LatentSac::new(3, 2, 2, cfg, &mut rng, &d);
            let x = matrix(rng.normals(32 * 5), 32, 5, &d);
            let a = matrix(rng.normals(32 * 2), 32, 2, &d).clamp(-1.0, 1.0);
            let y = matrix(vec![1.0; 32], 32, 1, &d);
            let first = sac.update(x.clone(), a.clone(), y.clone(), &mut rng);
            assert_eq!(first.alpha, 0.5);
            for _ in 0..20 {
                sac.update(x.clone(), a.clone(), y.clone(), &mut rng);
            }
            let mut ck = Checkpoint::new();
            sac.save(&mut ck, "s/");
            let fresh = LatentSac::new(3, 2, 2, sac.cfg.clone(), &mut Rng::new(9, 0), &d);
            let loaded = fresh.load(&ck, "s/").unwrap();
            assert_eq!(loaded.alpha(), sac.alpha());
            sac.alpha()
        };
        // The initial tanh-Gaussian policy's entropy estimate is near 0 nats for 2 actions.
        assert!(alpha_after(true, -20.0) < 0.5);
        assert!(alpha_after(true, 20.0) > 0.5);
        assert_eq!(alpha_after(false, -20.0), 0.5);
    }
}
