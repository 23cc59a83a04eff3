//! VariBAD (Zintgraf et al., 2020): a variational auto-encoder infers a belief over a latent
//! task variable from the trial so far, and a feed-forward PPO policy acts on the state and
//! that belief. The encoder learns only from the VAE's objective; the policy's loss never
//! reaches it.
//!
//! ```text
//! a trial = K episodes of one task (K = meta.eval_episodes); the belief starts at the prior
//!           q_0 and is updated after every transition, across episode boundaries
//! policy input: [norm(s_t), norm(mu_t), norm(logvar_t)],  q_t = encoder(tau_{:t})  (detached)
//! each iteration:
//!     every one of ppo.envs environments runs trials_per_update trials on training tasks
//!         drawn uniformly (stochastic actions); each trial also goes into the VAE buffer
//!     once precollect samples are in: one PPO update (crate::ppo) on the rollout, the trial's
//!         end being the end of the meta-episode; then vae_updates VAE steps
//! VAE step on vae_batch_trials trials from the buffer (tau of length T each):
//!     q_0..q_T from the encoder over the whole trial (q_0 the prior)
//!     for each trial, elbo_samples indices t in 0..=T; m_t ~ q_t (one sample each)
//!     for each such t, decode_samples transitions j in 0..T of the same trial (past and future):
//!         rec_t = sum_j  state_coef  mean_dims (s_{j+1} - D_s(m_t, s_j, a_j))^2
//!                      + reward_coef (r_{j+1} - D_r(m_t, s_{j+1}, s_j, a_j))^2
//!     kl_t = KL(q_t || q_{t-1}),  q_{-1} = N(0, I)
//!     loss = mean_trials sum_t rec_t + kl_weight * (sum or mean)_trials sum_t kl_t
//! evaluation: on every test task one trial with the mean action and the online belief; the
//!     last episode's return is the adapted one, the first the prior one
//! ```
//!
//! Settings follow the reference code's walker file (`config/mujoco/args_walker_varibad.py`,
//! 2021; preset `reference`) or its first release's (`args_mujoco_walker_varibad.py`, 2020,
//! preset `varibad-2020`: reward decoder instead of state decoder, latent 16, KL weight 0.1,
//! 8 minibatches, the whole trial decoded for each ELBO term). Departures, all deliberate:
//! - Rollouts hold whole trials, as in [`crate::rl2`]: the reference collects 200-step rollouts
//!   of 2-episode trials. A trial here has the test protocol's `meta.eval_episodes` episodes.
//!   `vae_updates` defaults to one VAE step per 3200 samples, the reference's rate.
//! - The encoder's gradient runs through the whole trial (the reference truncates
//!   backpropagation every 50 steps to save memory, `tbptt_stepsize`).
//! - The policy sees the normalized state and belief directly; the reference first embeds each
//!   to 64 units with a tanh layer.
//! - The 2021 reference sums the KL term over the batch's trials while it averages the
//!   reconstruction (`kl_loss.sum(dim=0).mean()` in `vae.py`), so its KL weight is in effect
//!   `kl_weight x vae_batch_trials`; `kl_sum_over_trials` keeps that (on in `reference`), the
//!   2020 code averaged both.
//!
//! Of `[meta]`, VariBAD uses the task split, the budget, `eval_every`, `eval_episodes` and
//! `checkpoint_every`, as RL^2 does.

use serde::{Deserialize, Serialize};
use trmrl_envs::{Env, Frame, Task, TaskFamily};
use trmrl_nn::belief::{BeliefEncoder, Decoder, EmbedSizes, kl_diag};
use trmrl_nn::burn;
use trmrl_nn::checkpoint::{Checkpoint, CheckpointError};
use trmrl_nn::critic::frozen_copy;
use trmrl_nn::normalize::{ReturnScale, RunningMoments};
use trmrl_nn::optim::{Adam, AdamConfig};
use trmrl_nn::rng::Rng;
use trmrl_nn::tensor::{indices, matrix, scalar, to_vec};
use trmrl_nn::{Device, Module, Tensor};

use crate::eval::eval_seed;
use crate::meta::{
    IterationLog, LatentPolicy, LossMeans, MetaConfig, MetaRun, MetaTrainer, TestReport, TrainError,
};
use crate::ppo::{ActorCritic, Ppo, PpoConfig, PpoStats, Rollout, step_envs};
use crate::sac::NonFinite;

/// Every setting of a VariBAD run; every field is a key of the run's `config.toml`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct VaribadConfig {
    pub preset: String,
    pub seed: u64,
    /// Dimension of the latent task variable `m`.
    pub latent: usize,
    /// Units of the encoder's GRU.
    pub encoder_gru: usize,
    pub state_embed: usize,
    pub action_embed: usize,
    pub reward_embed: usize,
    /// Decode next states (`s_{t+1}` from `m, s_t, a_t`).
    pub decode_state: bool,
    pub state_decoder: Vec<usize>,
    pub state_coef: f32,
    /// Decode rewards (`r_{t+1}` from `m, s_{t+1}, s_t, a_t`).
    pub decode_reward: bool,
    pub reward_decoder: Vec<usize>,
    pub reward_coef: f32,
    pub kl_weight: f32,
    /// Sum the KL term over the batch's trials (the 2021 reference) instead of averaging it.
    pub kl_sum_over_trials: bool,
    pub vae_lr: f64,
    /// Trials the VAE buffer keeps (the most recent ones).
    pub vae_buffer_trials: usize,
    /// Trials per VAE step.
    pub vae_batch_trials: usize,
    /// VAE steps after each PPO update.
    pub vae_updates: usize,
    /// ELBO terms per trial and step (`0`: all `T + 1`).
    pub elbo_samples: usize,
    /// Decoded transitions per ELBO term (`0`: the whole trial).
    pub decode_samples: usize,
    /// Samples collected before the first update of either learner.
    pub precollect: u64,
    pub encoder_max_grad_norm: f32,
    pub decoder_max_grad_norm: f32,
    /// Normalize the belief for the policy with running moments.
    pub norm_latent: bool,
    /// Trials per environment per update.
    pub trials_per_update: usize,
    pub ppo: PpoConfig,
    pub meta: MetaConfig,
}

impl Default for VaribadConfig {
    fn default() -> Self {
        Self::preset("reference", "walker").expect("built-in preset")
    }
}

/// Preset names VariBAD accepts: `reference` (2021 walker file), `varibad-2020` (the first
/// release), and the shared names of a comparison file, which mean `reference`.
pub const PRESETS: [&str; 5] = ["reference", "varibad-2020", "walker", "cpu", "paper"];

impl VaribadConfig {
    /// The reference code's walker settings on the family's protocol, with the budget of the
    /// on-policy agents (5M samples on the walker, 2M elsewhere).
    pub fn preset(name: &str, env: &str) -> Result<Self, String> {
        if !PRESETS.contains(&name) {
            return Err(format!(
                "unknown preset '{name}'; choose one of {}",
                PRESETS.join(", ")
            ));
        }
        let mut meta = MetaConfig::for_env(env);
        let mut ppo = PpoConfig {
            hidden: vec![128, 128],
            minibatches: 2,
            norm_obs: true,
            ..PpoConfig::default()
        };
        meta.budget = if env == "walker" {
            5_000_000
        } else {
            2_000_000
        };
        let len = if env == "point" { 20 } else { 200 };
        let per_update = (ppo.envs * meta.eval_episodes * len) as u64;
        meta.eval_every = (100_000 / per_update).max(1);
        meta.checkpoint_every = meta.eval_every;
        if env == "point" {
            ppo.gamma = 0.9;
        }
        // What differs between tasks is what must be decoded: the point family's tasks differ
        // in their reward only (the reference decodes rewards on its reward-varying families).
        let reward_varies = env == "point";
        let mut cfg = Self {
            preset: name.to_string(),
            seed: 0,
            latent: 10,
            encoder_gru: 128,
            state_embed: 32,
            action_embed: 32,
            reward_embed: 32,
            decode_state: !reward_varies,
            state_decoder: vec![256, 128],
            state_coef: 1.0,
            decode_reward: reward_varies,
            reward_decoder: vec![256, 64],
            reward_coef: 1.0,
            kl_weight: 1.0,
            kl_sum_over_trials: true,
            vae_lr: 1e-3,
            vae_buffer_trials: 10_000,
            vae_batch_trials: 10,
            vae_updates: ((per_update as f64 / 3200.0).round() as usize).max(1),
            elbo_samples: 50,
            decode_samples: 50,
            precollect: 5000,
            encoder_max_grad_norm: 1.0,
            decoder_max_grad_norm: 1.0,
            norm_latent: true,
            trials_per_update: 1,
            ppo,
            meta,
        };
        if name == "varibad-2020" {
            cfg.latent = 16;
            cfg.action_embed = 16;
            cfg.reward_embed = 16;
            cfg.decode_state = false;
            cfg.decode_reward = true;
            cfg.state_decoder = vec![64, 32];
            cfg.reward_decoder = vec![64, 32];
            cfg.kl_weight = 0.1;
            cfg.kl_sum_over_trials = false;
            cfg.decode_samples = 0;
            cfg.precollect = 0;
            cfg.ppo.minibatches = 8;
        }
        Ok(cfg)
    }

    pub fn validate(&self) -> Result<(), String> {
        self.ppo.validate()?;
        let bad = |m: &str| Err(format!("varibad: {m}"));
        if self.latent == 0 || self.encoder_gru == 0 {
            return bad("latent and encoder_gru must be >= 1");
        }
        if self.state_embed == 0 || self.action_embed == 0 || self.reward_embed == 0 {
            return bad("state_embed, action_embed and reward_embed must be >= 1");
        }
        if !self.decode_state && !self.decode_reward {
            return bad("decode_state or decode_reward must be on (the VAE needs a decoder)");
        }
        if self.vae_batch_trials == 0 || self.vae_buffer_trials < self.vae_batch_trials {
            return bad("vae_batch_trials must be >= 1 and at most vae_buffer_trials");
        }
        if !(self.vae_lr > 0.0 && self.vae_lr.is_finite()) || self.kl_weight < 0.0 {
            return bad("vae_lr must be > 0 and kl_weight >= 0");
        }
        if self.trials_per_update == 0 || self.meta.eval_episodes == 0 {
            return bad("trials_per_update and meta.eval_episodes must be >= 1");
        }
        Ok(())
    }
}

/// The encoder (trained by the VAE step only) and the decoders.
#[derive(Module, Debug)]
pub struct Decoders {
    pub state: Option<Decoder>,
    pub reward: Option<Decoder>,
}

/// The most recent trials, each `T` rows of `[s_t, a_t, r_{t+1}, s_{t+1}]`.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct TrialBuffer {
    pub width: usize,
    pub capacity: usize,
    pub trials: Vec<Vec<f32>>,
    /// Where the next trial goes once the buffer is full.
    pub next: usize,
}

impl TrialBuffer {
    fn push(&mut self, trial: Vec<f32>) {
        if self.trials.len() < self.capacity {
            self.trials.push(trial);
        } else {
            self.trials[self.next] = trial;
        }
        self.next = (self.next + 1) % self.capacity;
    }

    fn to_bytes(&self) -> Vec<u8> {
        let mut out = Vec::new();
        for x in [self.width, self.capacity, self.trials.len(), self.next] {
            out.extend((x as u64).to_le_bytes());
        }
        for t in &self.trials {
            out.extend((t.len() as u64).to_le_bytes());
            out.extend(t.iter().flat_map(|v| v.to_le_bytes()));
        }
        out
    }

    fn from_bytes(b: &[u8]) -> Result<Self, String> {
        let mut pos = 0usize;
        let word = |pos: &mut usize| -> Result<usize, String> {
            let s = b.get(*pos..*pos + 8).ok_or("VAE buffer: truncated")?;
            *pos += 8;
            Ok(u64::from_le_bytes(s.try_into().expect("8 bytes")) as usize)
        };
        let (width, capacity, n, next) = (
            word(&mut pos)?,
            word(&mut pos)?,
            word(&mut pos)?,
            word(&mut pos)?,
        );
        let mut trials = Vec::with_capacity(n);
        for _ in 0..n {
            let len = word(&mut pos)?;
            let s = b
                .get(pos..pos + 4 * len)
                .ok_or("VAE buffer: truncated trial")?;
            pos += 4 * len;
            trials.push(
                s.chunks_exact(4)
                    .map(|c| f32::from_le_bytes(c.try_into().expect("4 bytes")))
                    .collect(),
            );
        }
        Ok(Self {
            width,
            capacity,
            trials,
            next,
        })
    }
}

/// A VariBAD run: [`MetaRun`] for the tasks and counters, the PPO learner, the VAE with its
/// optimizers and buffer, the normalizers and one environment per parallel trial.
pub struct Varibad {
    pub cfg: VaribadConfig,
    pub run: MetaRun,
    pub ppo: Ppo,
    pub encoder: BeliefEncoder,
    pub decoders: Decoders,
    /// `encoder` without gradients, for the beliefs during rollouts.
    acting_encoder: BeliefEncoder,
    encoder_opt: Adam,
    decoder_opt: Adam,
    pub buffer: TrialBuffer,
    pub obs_moments: RunningMoments,
    pub latent_moments: RunningMoments,
    pub reward_scale: ReturnScale,
    pub vae_steps: u64,
    envs: Vec<Box<dyn Env>>,
    test_envs: Vec<Box<dyn Env>>,
    device: Device,
}

#[derive(Serialize, Deserialize)]
struct VaribadState {
    obs_moments: RunningMoments,
    latent_moments: RunningMoments,
    reward_scale: ReturnScale,
    updates: u64,
    vae_steps: u64,
}

/// How a batch of trials runs: training (stochastic, recorded, normalizers updated) or testing.
struct TrialMode<'a> {
    deterministic: bool,
    /// Keep the prior belief all along (the no-adaptation ablation).
    forget: bool,
    obs_moments: &'a mut RunningMoments,
    latent_moments: &'a mut RunningMoments,
    record: Option<(&'a mut Rollout, &'a mut ReturnScale)>,
    /// Environment 0's drawings through the last episode of its last trial (`trmrl eval`'s
    /// picture), one after the reset and one after every step.
    frames: Option<&'a mut Vec<Frame>>,
}

/// Every environment's episode returns, and its trials' VAE rows.
type TrialsOut = (Vec<Vec<f64>>, Vec<Vec<f32>>);

/// The VAE's losses of one step.
#[derive(Clone, Copy, Debug, Default)]
pub struct VaeStats {
    pub state: f64,
    pub reward: f64,
    pub kl: f64,
}

const LOSSES: [&str; 9] = [
    "policy_loss",
    "value_loss",
    "entropy",
    "approx_kl",
    "clip_fraction",
    "grad_norm",
    "vae_state",
    "vae_reward",
    "vae_kl",
];

impl Varibad {
    pub fn new(
        family: &dyn TaskFamily,
        cfg: VaribadConfig,
        device: &Device,
    ) -> Result<Self, String> {
        cfg.validate()?;
        cfg.meta.check_family(family)?;
        let run = MetaRun::new(family, cfg.meta.clone(), cfg.seed)?;
        let (o, a, l) = (run.spec.obs_dim, run.spec.act_dim, cfg.latent);
        let mut init = Rng::new(cfg.seed, 0);
        let net = ActorCritic::new(o + 2 * l, 0, 0, true, a, &cfg.ppo, &mut init, device);
        let ppo = Ppo::new(net, &cfg.ppo, device);
        let sizes = EmbedSizes {
            state: cfg.state_embed,
            action: cfg.action_embed,
            reward: cfg.reward_embed,
        };
        let encoder = BeliefEncoder::new(o, a, sizes, cfg.encoder_gru, l, &mut init, device);
        let (se, ae) = (cfg.state_embed, cfg.action_embed);
        let decoders = Decoders {
            state: cfg.decode_state.then(|| {
                Decoder::new(
                    l,
                    &[o, a],
                    &[se, ae],
                    &cfg.state_decoder,
                    o,
                    &mut init,
                    device,
                )
            }),
            reward: cfg.decode_reward.then(|| {
                Decoder::new(
                    l,
                    &[o, o, a],
                    &[se, se, ae],
                    &cfg.reward_decoder,
                    1,
                    &mut init,
                    device,
                )
            }),
        };
        let first = &run.tasks.train[0];
        let envs = (0..cfg.ppo.envs)
            .map(|_| family.make_env(first))
            .collect::<Result<Vec<_>, _>>()
            .map_err(|e| e.to_string())?;
        let test_envs = family
            .make_envs(&run.tasks.test)
            .map_err(|e| e.to_string())?;
        Ok(Self {
            acting_encoder: frozen_copy(&encoder),
            encoder,
            decoders,
            encoder_opt: AdamConfig::new(cfg.vae_lr).init(),
            decoder_opt: AdamConfig::new(cfg.vae_lr).init(),
            buffer: TrialBuffer {
                width: 2 * o + a + 1,
                capacity: cfg.vae_buffer_trials,
                ..TrialBuffer::default()
            },
            obs_moments: RunningMoments::new(o),
            latent_moments: RunningMoments::new(2 * l),
            reward_scale: ReturnScale::new(cfg.ppo.envs, cfg.ppo.gamma),
            vae_steps: 0,
            cfg,
            run,
            ppo,
            envs,
            test_envs,
            device: device.clone(),
        })
    }

    /// Steps of one trial.
    pub fn trial_len(&self) -> usize {
        self.cfg.meta.eval_episodes * self.run.spec.episode_len
    }

    /// The beliefs `[n, 2L]` (`mu`, then `logvar`) of encoder states `h` `[n, H]`.
    fn beliefs(encoder: &BeliefEncoder, h: Tensor<2>) -> Vec<f32> {
        let (mu, lv) = encoder.belief(h);
        to_vec(Tensor::cat(vec![mu, lv], 1))
    }

    /// Runs `trials` trials in each of `envs` side by side (see [`crate::rl2`]'s twin); returns
    /// every environment's episode returns and, per environment, its trials' VAE rows.
    #[allow(clippy::too_many_arguments)]
    fn run_trials(
        ppo: &Ppo,
        encoder: &BeliefEncoder,
        norm_latent: bool,
        envs: &mut [Box<dyn Env>],
        trials: usize,
        trial_episodes: usize,
        task_of: &mut dyn FnMut(usize, usize) -> Task,
        seed: &mut dyn FnMut() -> u64,
        rng: &mut Rng,
        mut mode: TrialMode,
    ) -> Result<TrialsOut, String> {
        let n = envs.len();
        let spec = envs[0].spec().clone();
        let (o, a, len) = (spec.obs_dim, spec.act_dim, spec.episode_len);
        let (l, hd) = (encoder.latent(), encoder.hidden());
        let dev = encoder.mean.weight.val().device();
        let trial_len = trial_episodes * len;
        let total = trials * trial_len;
        let width = 2 * o + a + 1;
        let prior = Self::beliefs(encoder, Tensor::zeros([1, hd], &dev));
        let mut obs = vec![0.0f32; n * o];
        let mut h = vec![0.0f32; n * hd];
        let mut belief = vec![0.0f32; n * 2 * l];
        let mut returns: Vec<Vec<f64>> = vec![Vec::new(); n];
        let mut vae_rows: Vec<Vec<f32>> = vec![Vec::with_capacity(total * width); n];
        let mut rewards = vec![0.0f32; n];
        let mut next_all = vec![0.0f32; n * o];
        // The policy's input: [norm(s), norm(belief)].
        let policy_input = |obs: &[f32],
                            belief: &[f32],
                            om: &RunningMoments,
                            lm: &RunningMoments,
                            norm_obs: bool| {
            let mut x = vec![0.0f32; n * (o + 2 * l)];
            for e in 0..n {
                let row = &mut x[e * (o + 2 * l)..(e + 1) * (o + 2 * l)];
                row[..o].copy_from_slice(&obs[e * o..(e + 1) * o]);
                if norm_obs {
                    om.normalize(&mut row[..o]);
                }
                row[o..].copy_from_slice(&belief[e * 2 * l..(e + 1) * 2 * l]);
                if norm_latent {
                    lm.normalize(&mut row[o..]);
                }
            }
            x
        };
        for s in 0..total {
            let k = s % trial_len;
            if k.is_multiple_of(len) {
                for (e, env) in envs.iter_mut().enumerate() {
                    if k == 0 {
                        env.set_task(&task_of(e, s / trial_len))
                            .map_err(|x| x.to_string())?;
                        h[e * hd..(e + 1) * hd].fill(0.0);
                        belief[e * 2 * l..(e + 1) * 2 * l].copy_from_slice(&prior);
                    }
                    env.reset(seed(), &mut obs[e * o..(e + 1) * o]);
                    returns[e].push(0.0);
                }
            }
            let drawn = s + len >= total;
            if let Some(f) = mode
                .frames
                .as_mut()
                .filter(|_| drawn && k.is_multiple_of(len))
            {
                f.push(envs[0].frame());
            }
            if mode.forget {
                for e in 0..n {
                    belief[e * 2 * l..(e + 1) * 2 * l].copy_from_slice(&prior);
                }
            }
            if mode.record.is_some() {
                if ppo.cfg.norm_obs {
                    mode.obs_moments.update(&obs);
                }
                if norm_latent {
                    mode.latent_moments.update(&belief);
                }
            }
            let x = policy_input(
                &obs,
                &belief,
                mode.obs_moments,
                mode.latent_moments,
                ppo.cfg.norm_obs,
            );
            let (actions, log_probs, values, _) = ppo.act(&x, None, mode.deterministic, rng);
            let trial_end = k + 1 == trial_len;
            let units: Vec<f32> = actions.iter().map(|x| x.clamp(-1.0, 1.0)).collect();
            step_envs(
                envs,
                &units,
                &mut next_all,
                &mut rewards,
                ppo.cfg.env_threads,
            );
            if let Some(f) = mode.frames.as_mut().filter(|_| drawn) {
                f.push(envs[0].frame());
            }
            for e in 0..n {
                *returns[e].last_mut().expect("episode started") += rewards[e] as f64;
                let rows = &mut vae_rows[e];
                rows.extend_from_slice(&obs[e * o..(e + 1) * o]);
                rows.extend_from_slice(&units[e * a..(e + 1) * a]);
                rows.push(rewards[e]);
                rows.extend_from_slice(&next_all[e * o..(e + 1) * o]);
            }
            // The belief after this transition (the encoder sees raw states, as the reference).
            let hn = encoder.step(
                matrix(units.clone(), n, a, &dev),
                matrix(next_all.clone(), n, o, &dev),
                matrix(rewards.clone(), n, 1, &dev),
                matrix(h.clone(), n, hd, &dev),
            );
            h = to_vec(hn.clone());
            belief = Self::beliefs(encoder, hn);
            obs.copy_from_slice(&next_all);
            if let Some((ro, scale)) = mode.record.as_mut() {
                let mut learner_rewards = if ppo.cfg.norm_rewards {
                    scale.step(&rewards, &vec![trial_end; n])
                } else {
                    rewards.clone()
                };
                if trial_end {
                    // The trial's end is a time limit: bootstrap from the final state and belief.
                    let xf = policy_input(
                        &obs,
                        &belief,
                        mode.obs_moments,
                        mode.latent_moments,
                        ppo.cfg.norm_obs,
                    );
                    for (lr, v) in learner_rewards.iter_mut().zip(ppo.values(&xf, None)) {
                        *lr += (ppo.cfg.gamma as f32) * v;
                    }
                }
                let ri = ro.input_dim;
                for e in 0..n {
                    let row = e * total + s;
                    ro.inputs[row * ri..(row + 1) * ri].copy_from_slice(&x[e * ri..(e + 1) * ri]);
                    ro.actions[row * a..(row + 1) * a]
                        .copy_from_slice(&actions[e * a..(e + 1) * a]);
                    ro.log_probs[row] = log_probs[e];
                    ro.values[row] = values[e];
                    ro.rewards[row] = learner_rewards[e];
                    ro.ends[row] = trial_end;
                }
            }
        }
        Ok((returns, vae_rows))
    }

    /// One rollout of whole trials on training tasks; its trials enter the VAE buffer.
    fn collect(&mut self) -> Result<(Rollout, f64), TrainError> {
        let (o, a, l) = (
            self.run.spec.obs_dim,
            self.run.spec.act_dim,
            self.cfg.latent,
        );
        let n = self.cfg.ppo.envs;
        let steps = self.cfg.trials_per_update * self.trial_len();
        let trial_floats = self.trial_len() * self.buffer.width;
        let mut ro = Rollout::new(n, steps, o + 2 * l, 0, a, 0);
        let run = &mut self.run;
        let (train, n_train) = (&run.tasks.train, run.cfg.n_train);
        let sample_rng = &mut run.sample_rng;
        let env_rng = &mut run.env_rng;
        let mut task_of = |_e: usize, _k: usize| train[sample_rng.index(n_train)].clone();
        let mut seed = || env_rng.next_u64();
        let (returns, rows) = Self::run_trials(
            &self.ppo,
            &self.acting_encoder,
            self.cfg.norm_latent,
            &mut self.envs,
            self.cfg.trials_per_update,
            self.cfg.meta.eval_episodes,
            &mut task_of,
            &mut seed,
            &mut run.act_rng,
            TrialMode {
                deterministic: false,
                forget: false,
                obs_moments: &mut self.obs_moments,
                latent_moments: &mut self.latent_moments,
                record: Some((&mut ro, &mut self.reward_scale)),
                frames: None,
            },
        )
        .map_err(TrainError::Env)?;
        for env_rows in rows {
            for trial in env_rows.chunks(trial_floats) {
                self.buffer.push(trial.to_vec());
            }
        }
        run.env_steps += (n * steps) as u64;
        let all: Vec<f64> = returns.into_iter().flatten().collect();
        Ok((ro, all.iter().sum::<f64>() / all.len() as f64))
    }

    /// One step of the VAE on `vae_batch_trials` trials of the buffer (module docs).
    pub fn vae_step(&mut self) -> Result<VaeStats, TrainError> {
        let cfg = &self.cfg;
        let (o, a, l) = (self.run.spec.obs_dim, self.run.spec.act_dim, cfg.latent);
        let w = self.buffer.width;
        let t = self.trial_len();
        let rng = &mut self.run.sample_rng;
        let have = self.buffer.trials.len();
        let b = cfg.vae_batch_trials.min(have);
        // Distinct trials, uniformly.
        let mut pool: Vec<usize> = (0..have).collect();
        for k in 0..b {
            let j = k + rng.index(have - k);
            pool.swap(k, j);
        }
        let chosen = &pool[..b];
        let column = |from: usize, width: usize| -> Vec<f32> {
            chosen
                .iter()
                .flat_map(|&i| {
                    let trial = &self.buffer.trials[i];
                    (0..t).flat_map(move |j| trial[j * w + from..j * w + from + width].iter())
                })
                .copied()
                .collect()
        };
        let (s, act, r, s_next) = (
            column(0, o),
            column(o, a),
            column(o + a, 1),
            column(o + a + 1, o),
        );
        let dev = &self.device;
        let (mu, lv) = self.encoder.beliefs(
            matrix(act.clone(), b * t, a, dev).reshape([b, t, a]),
            matrix(s_next.clone(), b * t, o, dev).reshape([b, t, o]),
            matrix(r.clone(), b * t, 1, dev).reshape([b, t, 1]),
        );
        // ELBO terms: rows k (t + 1) + j of the beliefs.
        let e_per = if cfg.elbo_samples == 0 {
            t + 1
        } else {
            cfg.elbo_samples
        };
        let mut elbo_rows = Vec::with_capacity(b * e_per);
        for k in 0..b {
            for q in 0..e_per {
                let j = if cfg.elbo_samples == 0 {
                    q
                } else {
                    rng.index(t + 1)
                };
                elbo_rows.push(k * (t + 1) + j);
            }
        }
        // KL(q_j || q_{j-1}), q_{-1} = N(0, I): the predecessors from beliefs with a zero row on top.
        let zero = Tensor::<2>::zeros([1, l], dev);
        let mu_ext = Tensor::cat(vec![zero.clone(), mu.clone()], 0);
        let lv_ext = Tensor::cat(vec![zero, lv.clone()], 0);
        let prev: Vec<usize> = elbo_rows
            .iter()
            .map(|&row| if row % (t + 1) == 0 { 0 } else { row })
            .collect();
        let sel = indices(&elbo_rows, dev);
        let prev = indices(&prev, dev);
        let kl = kl_diag(
            mu.clone().select(0, sel.clone()),
            lv.clone().select(0, sel.clone()),
            mu_ext.select(0, prev.clone()),
            lv_ext.select(0, prev),
        )
        .sum();
        let kl = if cfg.kl_sum_over_trials {
            kl
        } else {
            kl.div_scalar(b as f32)
        };
        // One latent sample per ELBO term.
        let m_sel = {
            let eps = matrix(rng.normals(elbo_rows.len() * l), elbo_rows.len(), l, dev);
            mu.select(0, sel.clone()) + lv.select(0, sel).mul_scalar(0.5).exp() * eps
        };
        // Decoded transitions: for ELBO term q of trial k, transitions j of trial k.
        let d_per = if cfg.decode_samples == 0 {
            t
        } else {
            cfg.decode_samples
        };
        let mut z_rows = Vec::with_capacity(elbo_rows.len() * d_per);
        let mut data_rows = Vec::with_capacity(elbo_rows.len() * d_per);
        for (q, &row) in elbo_rows.iter().enumerate() {
            let k = row / (t + 1);
            for p in 0..d_per {
                let j = if cfg.decode_samples == 0 {
                    p
                } else {
                    rng.index(t)
                };
                z_rows.push(q);
                data_rows.push(k * t + j);
            }
        }
        let nd = z_rows.len();
        let pick = |src: &[f32], width: usize| -> Tensor<2> {
            let v: Vec<f32> = data_rows
                .iter()
                .flat_map(|&i| src[i * width..(i + 1) * width].iter().copied())
                .collect();
            matrix(v, nd, width, dev)
        };
        let z = m_sel.select(0, indices(&z_rows, dev));
        let zero_loss = || Tensor::<1>::zeros([1], dev);
        let state_loss = match &self.decoders.state {
            Some(dec) => {
                let pred = dec.forward(z.clone(), vec![pick(&s, o), pick(&act, a)]);
                (pred - pick(&s_next, o))
                    .square()
                    .mean_dim(1)
                    .sum()
                    .div_scalar(b as f32)
            }
            None => zero_loss(),
        };
        let reward_loss = match &self.decoders.reward {
            Some(dec) => {
                let pred = dec.forward(z, vec![pick(&s_next, o), pick(&s, o), pick(&act, a)]);
                (pred - pick(&r, 1)).square().sum().div_scalar(b as f32)
            }
            None => zero_loss(),
        };
        let stats = VaeStats {
            state: scalar(state_loss.clone()) as f64,
            reward: scalar(reward_loss.clone()) as f64,
            kl: scalar(kl.clone()) as f64,
        };
        if !(stats.state.is_finite() && stats.reward.is_finite() && stats.kl.is_finite()) {
            return Err(TrainError::NonFinite(NonFinite {
                what: "VAE loss",
                update: self.vae_steps,
            }));
        }
        let loss = state_loss.mul_scalar(cfg.state_coef)
            + reward_loss.mul_scalar(cfg.reward_coef)
            + kl.mul_scalar(cfg.kl_weight);
        let mut grads = loss.backward();
        let (enc_clip, dec_clip) = (cfg.encoder_max_grad_norm, cfg.decoder_max_grad_norm);
        let encoder = std::mem::replace(&mut self.encoder, frozen_copy(&self.acting_encoder));
        let (encoder, _) = self
            .encoder_opt
            .step_clip_global(encoder, &mut grads, enc_clip);
        self.encoder = encoder;
        let decoders = std::mem::replace(
            &mut self.decoders,
            Decoders {
                state: None,
                reward: None,
            },
        );
        let (decoders, _) = self
            .decoder_opt
            .step_clip_global(decoders, &mut grads, dec_clip);
        self.decoders = decoders;
        self.acting_encoder = frozen_copy(&self.encoder);
        self.vae_steps += 1;
        Ok(stats)
    }

    /// The test protocol on `tasks` (one trial each, the mean action, the online belief);
    /// with `forget` the policy keeps the prior belief (no adaptation).
    pub fn evaluate_tasks(
        &mut self,
        tasks: &[Task],
        forget: bool,
        seed: u64,
    ) -> Result<TestReport, String> {
        let mut k = 0u64;
        let mut next_seed = || {
            k += 1;
            eval_seed(seed, k)
        };
        let mut rng = Rng::new(seed, 90);
        let mut returns = Vec::with_capacity(tasks.len());
        for chunk in tasks.chunks(self.test_envs.len()) {
            let mut task_of = |e: usize, _k: usize| chunk[e].clone();
            returns.extend(
                Self::run_trials(
                    &self.ppo,
                    &self.acting_encoder,
                    self.cfg.norm_latent,
                    &mut self.test_envs[..chunk.len()],
                    1,
                    self.cfg.meta.eval_episodes,
                    &mut task_of,
                    &mut next_seed,
                    &mut rng,
                    TrialMode {
                        deterministic: true,
                        forget,
                        obs_moments: &mut self.obs_moments,
                        latent_moments: &mut self.latent_moments,
                        record: None,
                        frames: None,
                    },
                )?
                .0,
            );
        }
        Ok(TestReport {
            tasks: tasks.iter().map(Task::label).collect(),
            returns,
            diagnostics: Vec::new(),
            measure_names: Vec::new(),
            measured: Vec::new(),
        })
    }

    /// One test trial on `task` (reset seeds from `seed`), drawn: the frames of its last
    /// episode and that episode's return.
    pub fn draw_trial(&mut self, task: &Task, seed: u64) -> Result<(Vec<Frame>, f64), String> {
        let mut next_seed = crate::eval::draw_seeds(seed);
        let mut rng = Rng::new(seed, 91);
        let mut frames = Vec::new();
        let (returns, _) = Self::run_trials(
            &self.ppo,
            &self.acting_encoder,
            self.cfg.norm_latent,
            &mut self.test_envs[..1],
            1,
            self.cfg.meta.eval_episodes,
            &mut |_, _| task.clone(),
            &mut next_seed,
            &mut rng,
            TrialMode {
                deterministic: true,
                forget: false,
                obs_moments: &mut self.obs_moments,
                latent_moments: &mut self.latent_moments,
                record: None,
                frames: Some(&mut frames),
            },
        )?;
        let last = *returns[0].last().expect("a trial has an episode");
        Ok((frames, last))
    }
}

impl MetaTrainer for Varibad {
    fn algo(&self) -> &'static str {
        "varibad"
    }

    fn loss_names(&self) -> &'static [&'static str] {
        &LOSSES
    }

    fn iteration(&mut self) -> Result<IterationLog, TrainError> {
        self.run.iteration += 1;
        let (rollout, train_return) = self.collect()?;
        let mut means = LossMeans::new(LOSSES.len());
        if self.run.env_steps >= self.cfg.precollect {
            self.ppo
                .anneal(self.run.env_steps as f64 / self.cfg.meta.budget as f64);
            let stats: PpoStats = self.ppo.update(&rollout, &mut self.run.sample_rng)?;
            self.run.grad_steps += (self.cfg.ppo.epochs * self.cfg.ppo.minibatches) as u64;
            let mut vae = VaeStats::default();
            for _ in 0..self.cfg.vae_updates {
                let v = self.vae_step()?;
                vae.state += v.state / self.cfg.vae_updates as f64;
                vae.reward += v.reward / self.cfg.vae_updates as f64;
                vae.kl += v.kl / self.cfg.vae_updates as f64;
            }
            self.run.grad_steps += self.cfg.vae_updates as u64;
            let p = stats.values();
            let mut row = p.to_vec();
            row.extend([vae.state as f32, vae.reward as f32, vae.kl as f32]);
            means.add(&row);
        }
        let test = match self.run.take_eval() {
            Some((tasks, seed)) => Some(
                self.evaluate_tasks(&tasks, false, seed)
                    .map_err(TrainError::Env)?,
            ),
            None => None,
        };
        Ok(self.run.log(train_return, test, &means))
    }

    fn run(&self) -> &MetaRun {
        &self.run
    }

    fn checkpoint(&self) -> Checkpoint {
        let mut ck = Checkpoint::new();
        self.run.save(&mut ck);
        self.ppo.save(&mut ck, "ppo/");
        ck.put_module("varibad/encoder", &self.encoder);
        ck.put_module("varibad/decoders", &self.decoders);
        ck.put_bytes("varibad/encoder_opt", self.encoder_opt.to_bytes());
        ck.put_bytes("varibad/decoder_opt", self.decoder_opt.to_bytes());
        ck.put_bytes("varibad/buffer", self.buffer.to_bytes());
        ck.put_json(
            "varibad",
            &VaribadState {
                obs_moments: self.obs_moments.clone(),
                latent_moments: self.latent_moments.clone(),
                reward_scale: self.reward_scale.clone(),
                updates: self.ppo.updates,
                vae_steps: self.vae_steps,
            },
        );
        ck
    }

    fn restore(&mut self, ck: &Checkpoint) -> Result<(), CheckpointError> {
        self.run.load(ck)?;
        self.ppo.load(ck, "ppo/")?;
        let enc = std::mem::replace(&mut self.encoder, frozen_copy(&self.acting_encoder));
        self.encoder = ck.load_module("varibad/encoder", enc)?;
        let dec = std::mem::replace(
            &mut self.decoders,
            Decoders {
                state: None,
                reward: None,
            },
        );
        self.decoders = ck.load_module("varibad/decoders", dec)?;
        let fresh = AdamConfig::new(self.cfg.vae_lr).init();
        let old = std::mem::replace(&mut self.encoder_opt, fresh);
        self.encoder_opt = old
            .load_bytes(ck.bytes("varibad/encoder_opt")?)
            .map_err(CheckpointError::Corrupt)?;
        let fresh = AdamConfig::new(self.cfg.vae_lr).init();
        let old = std::mem::replace(&mut self.decoder_opt, fresh);
        self.decoder_opt = old
            .load_bytes(ck.bytes("varibad/decoder_opt")?)
            .map_err(CheckpointError::Corrupt)?;
        self.buffer = TrialBuffer::from_bytes(ck.bytes("varibad/buffer")?)
            .map_err(CheckpointError::Corrupt)?;
        let st: VaribadState = ck.json("varibad")?;
        self.obs_moments = st.obs_moments;
        self.latent_moments = st.latent_moments;
        self.reward_scale = st.reward_scale;
        self.ppo.updates = st.updates;
        self.vae_steps = st.vae_steps;
        self.acting_encoder = frozen_copy(&self.encoder);
        Ok(())
    }

    fn policy(&self) -> Option<&dyn LatentPolicy> {
        None
    }

    fn test_trials(
        &mut self,
        tasks: &[Task],
        forget: bool,
        seed: u64,
    ) -> Option<Result<TestReport, String>> {
        Some(self.evaluate_tasks(tasks, forget, seed))
    }

    fn draw_trial(&mut self, task: &Task, seed: u64) -> Option<Result<(Vec<Frame>, f64), String>> {
        Some(Varibad::draw_trial(self, task, seed))
    }

    fn env_mut(&mut self) -> &mut dyn Env {
        self.run.env.as_mut()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use trmrl_envs::pure_family;
    use trmrl_nn::device::default_device;

    fn small(env: &str) -> VaribadConfig {
        let mut cfg = VaribadConfig::preset("reference", env).unwrap();
        cfg.latent = 3;
        cfg.encoder_gru = 16;
        cfg.state_embed = 8;
        cfg.action_embed = 8;
        cfg.reward_embed = 8;
        cfg.state_decoder = vec![16];
        cfg.reward_decoder = vec![16];
        cfg.ppo.hidden = vec![32];
        cfg.ppo.envs = 4;
        cfg.vae_batch_trials = 3;
        cfg.vae_buffer_trials = 6;
        cfg.elbo_samples = 8;
        cfg.decode_samples = 8;
        cfg.precollect = 0;
        cfg.meta.n_train = 6;
        cfg.meta.n_test = 3;
        cfg.meta.eval_every = 2;
        cfg.meta.budget = 4 * 3 * 20 * 4;
        cfg
    }

    /// Rollouts hold whole trials and only the trial's end cuts; every trial enters the VAE
    /// buffer, whose rows are the transitions the environment made; the buffer keeps the most
    /// recent trials.
    #[test]
    fn rollouts_hold_whole_trials_and_fill_the_buffer() {
        let family = pure_family("point").unwrap();
        let mut agent = Varibad::new(family.as_ref(), small("point"), &default_device()).unwrap();
        assert!(agent.decoders.reward.is_some() && agent.decoders.state.is_none());
        let (ro, ret) = agent.collect().unwrap();
        assert!(ret.is_finite());
        assert_eq!(agent.run.env_steps, 4 * 60);
        assert_eq!((ro.envs, ro.steps, ro.input_dim), (4, 60, 2 + 2 * 3));
        for e in 0..4 {
            for t in 0..60 {
                assert_eq!(ro.ends[e * 60 + t], t == 59);
            }
        }
        assert_eq!(agent.buffer.trials.len(), 4);
        let w = agent.buffer.width;
        assert_eq!(w, 2 + 2 + 1 + 2);
        let trial = &agent.buffer.trials[0];
        assert_eq!(trial.len(), 60 * w);
        // Inside an episode, each row's next state is the following row's state; at an
        // episode boundary the state is a fresh reset instead.
        for j in 0..59 {
            let (next, state) = (
                &trial[j * w + 5..j * w + 7],
                &trial[(j + 1) * w..(j + 1) * w + 2],
            );
            if (j + 1) % 20 != 0 {
                assert_eq!(next, state, "row {j}");
            }
        }
        agent.collect().unwrap();
        assert_eq!(agent.buffer.trials.len(), 6, "capacity");
        let log = agent.iteration().unwrap();
        assert!(log.losses.iter().all(|v| v.is_finite()), "{:?}", log.losses);
        assert!(log.test.is_none());
        let log = agent.iteration().unwrap();
        assert_eq!(log.test.unwrap().episodes(), 3);
    }

    /// The VAE learns: on a fixed buffer of point trials, 60 steps lower the reward
    /// reconstruction error well below its start.
    #[test]
    fn vae_steps_lower_the_reconstruction_error() {
        let family = pure_family("point").unwrap();
        let mut cfg = small("point");
        cfg.vae_buffer_trials = 8;
        cfg.vae_batch_trials = 8;
        let mut agent = Varibad::new(family.as_ref(), cfg, &default_device()).unwrap();
        agent.collect().unwrap();
        agent.collect().unwrap();
        let mean = |a: &mut Varibad, k: usize| {
            (0..k).map(|_| a.vae_step().unwrap().reward).sum::<f64>() / k as f64
        };
        let before = mean(&mut agent, 3);
        for _ in 0..60 {
            agent.vae_step().unwrap();
        }
        let after = mean(&mut agent, 3);
        assert!(after < 0.5 * before, "before {before:.4}, after {after:.4}");
    }

    /// A killed and resumed run continues with the same numbers (VAE buffer and optimizers
    /// included).
    #[test]
    fn resume_gives_the_same_numbers() {
        let family = pure_family("point").unwrap();
        let dev = default_device();
        let mut a = Varibad::new(family.as_ref(), small("point"), &dev).unwrap();
        a.iteration().unwrap();
        let ck = Checkpoint::from_bytes(&a.checkpoint().to_bytes()).unwrap();
        let want: Vec<IterationLog> = (0..2).map(|_| a.iteration().unwrap()).collect();
        let mut b = Varibad::new(family.as_ref(), small("point"), &dev).unwrap();
        b.restore(&ck).unwrap();
        let got: Vec<IterationLog> = (0..2).map(|_| b.iteration().unwrap()).collect();
        assert_eq!(got, want);
    }

    #[test]
    fn bad_settings_are_one_line_errors() {
        let family = pure_family("point").unwrap();
        let mut cfg = small("point");
        cfg.decode_reward = false;
        cfg.decode_state = false;
        let err = Varibad::new(family.as_ref(), cfg, &default_device())
            .err()
            .unwrap();
        assert!(err.contains("decode") && !err.contains('\n'), "{err}");
        let mut cfg = small("point");
        cfg.vae_batch_trials = 100;
        assert!(Varibad::new(family.as_ref(), cfg, &default_device()).is_err());
        assert!(VaribadConfig::preset("fast", "point").is_err());
        let old = VaribadConfig::preset("varibad-2020", "walker").unwrap();
        assert!(old.decode_reward && !old.decode_state && old.latent == 16);
        let new = VaribadConfig::preset("reference", "walker").unwrap();
        assert!(new.decode_state && !new.decode_reward && new.latent == 10);
        assert_eq!(
            new.vae_updates, 3,
            "16 x 600 samples per update, one VAE step per 3200"
        );
    }
}
