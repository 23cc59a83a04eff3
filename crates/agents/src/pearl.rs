//! PEARL: probabilistic embeddings for actor-critic RL (Rakelly et al. 2019), the baseline of
//! DESIGN.md section 5, on the parts TRMRL uses.
//!
//! Parts: the same permutation-invariant context encoder `q_phi(z | c)` (a product of Gaussian
//! factors and the prior, [`trmrl_nn::encoder`]) and the same latent soft actor-critic
//! `pi_theta(a | s, z)`, twin `Q(s, z, a)`, `V(s, z)` with a Polyak target `V'`
//! ([`crate::latent_sac`]). Unlike TRMRL there is no model: SAC learns from real transitions and
//! the encoder is trained by the critic's Bellman error.
//!
//! ```text
//! Algorithm 1 (meta-training), as the authors' code runs it
//! B_i: RL replay buffer of task i (MetaRun::buffers);  E_i: encoder buffer (recent data only)
//! initially, for every training task i: initial_steps with z ~ N(0, I) into B_i and E_i
//! each iteration:
//!     repeat tasks_per_iter times:  i ~ U(train tasks)
//!         clear E_i
//!         prior_steps:      z ~ N(0, I) fresh per episode, transitions into B_i and E_i
//!         posterior_steps:  before each episode c ~ E_i (context_batch rows), z ~ q_phi(z | c);
//!                           transitions into B_i (and E_i if posterior_to_encoder)
//!     grad_steps_per_iter times:
//!         a meta-batch of tasks i (with replacement); per task c_i ~ E_i, b_i ~ B_i
//!         z_i ~ q_phi(z | c_i) (reparameterized), repeated over b_i's rows
//!         y    = c r + g (1 - d) V'(s', zbar)                       (zbar: z without gradient)
//!         L_Q  = mean (Q_1(s, z, a) - y)^2 + mean (Q_2(s, z, a) - y)^2
//!         L_KL = mean_i KL(q_phi(z | c_i) || N(0, I))
//!         one backward pass of L_Q + kl_lambda L_KL:  Adam step on Q, Adam step on phi
//!         L_V, L_pi on [s, zbar] with the updated Q:   Adam steps on V and pi;  V' <- Polyak
//!
//! Algorithm 2 (meta-testing, MetaRun::evaluate, shared with TRMRL)
//! c = {};  for k = 1..K:  z ~ q_phi(z | c) (the prior while c is empty);  roll out pi(. | s, z);
//!                         c = c + the episode's transitions
//! ```
//!
//! The encoder learns only through `Q` and the KL term: the policy and value losses see `z`
//! detached, as in the authors' code (`policy(obs, task_z.detach())`, `vf(obs, task_z.detach())`).
//! The KL term is averaged over the meta-batch's tasks, the convention of [`crate::trmrl`]
//! (their `compute_kl_div` sums it: `kl_lambda` 0.1 with their meta-batch of 10 or 16 tasks is
//! 1 or 1.6 here; on point at reward scale 5 the summed KL with 0.1 squeezed the latent, seed 0
//! reached -16.7 after adaptation at 40k samples against about -12.6 with a 10x weaker KL). The encoder buffer exists because the
//! context at test time comes from the current policy's recent episodes: contexts from the
//! whole off-policy history would not match it (the paper's section 4.3). The authors' posterior
//! phase is `num_extra_rl_steps_posterior` (their `num_steps_posterior` is 0 in the MuJoCo
//! configurations), which adds to the RL buffer only; `posterior_to_encoder` turns on the other
//! variant. Two differences from their code: a context transition is `(s, a, r, s')` (the
//! shared encoder's input; their default omits `s'`), and every posterior episode, the first
//! included, draws `z` from a context of the encoder buffer (their `collect_data` starts each
//! phase from the prior).
//!
//! Sample accounting, the task split and the test protocol are [`MetaRun`]'s, identical to
//! TRMRL's: every collected step counts in `run.env_steps`, test episodes never do.

use serde::{Deserialize, Serialize};
use trmrl_envs::{Env, TaskFamily, Transitions};
use trmrl_nn::checkpoint::{Checkpoint, CheckpointError};
use trmrl_nn::critic::frozen_copy;
use trmrl_nn::encoder::{ContextEncoder, EncoderConfig, Posterior};
use trmrl_nn::optim::{Adam, AdamConfig};
use trmrl_nn::replay::{Batch, ReplayBuffer, TaskBuffers};
use trmrl_nn::rng::{Rng, RngState};
use trmrl_nn::tensor::{matrix, scalar, to_vec};
use trmrl_nn::{Device, Tensor};

use crate::latent_sac::{
    LatentSac, LatentSacConfig, encoder_posterior, load_opt, prior_tasks, with_prior_rows,
};
use crate::meta::{
    IterationLog, LatentPolicy, LatentSource, LossMeans, MetaConfig, MetaRun, MetaTrainer,
    TrainError, run_episode, sample_latent,
};
use crate::sac::NonFinite;

/// Every setting of a PEARL run. Build one with [`PearlConfig::preset`]; every field is a key
/// of the run's `config.toml`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PearlConfig {
    /// The preset this configuration started from (`cpu` or `paper`), for the record.
    pub preset: String,
    pub seed: u64,
    /// Latent dimension `d`.
    pub latent: usize,
    pub encoder_hidden: Vec<usize>,
    pub encoder_lr: f64,
    pub kl_lambda: f32,
    /// Transitions per task in each RL batch.
    pub batch_size: usize,
    /// Transitions per task in a context (drawn with replacement from the encoder buffer).
    pub context_batch: usize,
    /// Tasks per gradient step.
    pub meta_batch: usize,
    /// Gradient steps (one SAC update and one encoder step each) per iteration.
    pub grad_steps_per_iter: usize,
    /// Also add the posterior phase's transitions to the encoder buffer.
    pub posterior_to_encoder: bool,
    /// An ablation, not PEARL: every network sees `z = 0` in place of the latent (in
    /// collection, in the gradient steps and in evaluation), so the critic's loss never
    /// reaches the encoder and the agent is PEARL's soft actor-critic without task input, on
    /// PEARL's meta-batches and work per sample. Against `sac-multitask` it separates what the
    /// latent costs or brings from what PEARL's SAC variant (the `V` network, per-task
    /// meta-batches, reward scale) does. Runs made before session 17 have none and take
    /// `false`.
    pub blind: bool,
    /// Part of each meta-batch's tasks whose RL rows get prior latents `z ~ N(0, I)` instead of
    /// a draw from their task's posterior: the first `round(prior_share * tasks)` tasks of
    /// every gradient step. TRMRL's option of the same name (`TrmrlConfig::prior_share`) for
    /// PEARL, so that both agents can be given it: the policy and critics also learn a
    /// task-blind behaviour at the prior's draws, where the meta-test's first episode acts.
    /// Those rows reach the encoder through the KL term only. `0` (the default) is PEARL; a
    /// share must be at least one task of `meta_batch`. An option of ours (docs/trmrl.md,
    /// "Prior rows beside real rows").
    #[serde(skip_serializing_if = "is_zero")]
    pub prior_share: f32,
    pub sac: LatentSacConfig,
    pub meta: MetaConfig,
}

impl Default for PearlConfig {
    fn default() -> Self {
        Self::preset("cpu", "walker").expect("built-in preset")
    }
}

/// Presets `trmrl train --algo pearl` knows.
pub const PRESETS: [&str; 3] = ["walker", "cpu", "paper"];

impl PearlConfig {
    /// `paper`: PEARL's published walker configuration, from the authors' code
    /// (`katerakelly/oyster`: `configs/default.py`, `configs/walker_rand_params.json`,
    /// `launch_experiment.py`): latent 5 (`latent_size`), policy/Q/V 3x300 (`net_size`) and
    /// encoder 3x200, learning rates 3e-4 (`policy_lr`, `qf_lr`, `vf_lr`, `context_lr`),
    /// `kl_lambda` 0.1, reward scale 5, `g` 0.99, Polyak 0.005 (the [`LatentSacConfig`]
    /// defaults), batch 256 (`batch_size`); walker's own file: meta-batch 10, context 100
    /// (`embedding_batch_size`; the default file has 64), 4000 gradient steps per iteration
    /// (`num_train_steps_per_itr`; the default and cheetah have 2000), `num_initial_steps`
    /// 2000, `num_steps_prior` 400, `num_extra_rl_steps_posterior` 600 (10, 2 and 3 of the
    /// 200-step episodes) and `use_next_obs_in_context` true (the shared encoder's
    /// `(s, a, r, s')`). On walker's 120 training tasks that initial collection is 240k of the
    /// 400k-sample budget (PEARL's walker has 40 tasks); the cpu preset keeps TRMRL's protocol.
    ///
    /// `cpu` (the default): TRMRL's cpu reduction (policy/Q/V 2x256, encoder 2x128, batch 128,
    /// meta-batch 8) and the family's [`MetaConfig::for_env`] protocol, the same samples as
    /// TRMRL. Gradient work per sample: the comment at `grad_steps_per_iter` below (400 PEARL
    /// steps per 3000-sample iteration against TRMRL cpu's 200 steps of 2 SAC updates each).
    ///
    /// On `point` and `pendulum` both presets take TRMRL's small shapes (latent 5, encoder 2x64,
    /// nets 2x128, batch 128, meta-batch 8, point `g` 0.9), a context of 64 (TRMRL's; the point
    /// encoder buffer holds one 20-step episode per visit) and twice TRMRL's gradient steps per
    /// iteration (point 100, pendulum 200: one SAC update per PEARL step against two per TRMRL
    /// step).
    pub fn preset(name: &str, env: &str) -> Result<Self, String> {
        let mut meta = MetaConfig::for_env(env);
        if name == "paper" && env == "walker" {
            meta.initial_steps = 2000;
            meta.prior_steps = 400;
            meta.posterior_steps = 600;
        }
        let paper = Self {
            preset: name.to_string(),
            seed: 0,
            latent: 5,
            encoder_hidden: vec![200, 200, 200],
            encoder_lr: 3e-4,
            kl_lambda: 0.1,
            batch_size: 256,
            context_batch: 100,
            meta_batch: 10,
            grad_steps_per_iter: 4000,
            posterior_to_encoder: false,
            blind: false,
            prior_share: 0.0,
            sac: LatentSacConfig::default(),
            meta,
        };
        let mut cfg = match name {
            "paper" => paper,
            "cpu" | "walker" => Self {
                encoder_hidden: vec![128, 128],
                batch_size: 128,
                meta_batch: 8,
                // The cut TRMRL's cpu preset makes: its 200 x 2 = 400 SAC updates per 3000
                // samples are 6.25x fewer than the paper's 500 x 5 (both per 3000 samples);
                // PEARL's own 4000 updates per 5000 samples cut by 6.25 are 640 per 5000, 384
                // per 3000. A PEARL step (one SAC update on 8 x 128 rows plus the encoder on
                // the context, a few percent of an update) costs about half a TRMRL cpu step,
                // so this is also about the same compute per sample.
                grad_steps_per_iter: 400,
                sac: LatentSacConfig {
                    hidden: vec![256, 256],
                    ..LatentSacConfig::default()
                },
                ..paper
            },
            other => {
                return Err(format!(
                    "unknown preset '{other}'; choose one of {}",
                    PRESETS.join(", ")
                ));
            }
        };
        if name == "walker" {
            if env != "walker" {
                return Err(format!(
                    "the walker preset is for --env walker; use --preset cpu on {env}"
                ));
            }
            // TRMRL's walker preset does 1000 x 2 SAC updates of 8 x 32 rows per iteration;
            // PEARL gets the same work in SAC updates and rows (2000 of one update each), and
            // the same temperature setting.
            cfg.batch_size = 32;
            cfg.grad_steps_per_iter = 2000;
            cfg.sac.learn_alpha = true;
            // TRMRL's walker preset weight, and the better of the two probes (seed 0, 102k
            // samples, results/walker-probe): at 0.1 PEARL scored 49.8 adapted against 59.8
            // from the prior (no adaptation), at 0.001 60.3 against 27.4 (+33). Both at
            // reward scale 5; since session 18 the preset runs at TRMRL's reward scale 1 with
            // the weight scaled by 1 / 5^2, since the critic loss the KL is weighed against
            // is in units of the scale squared (docs/walker-probes.md, "Session 18").
            cfg.sac.reward_scale = 1.0;
            cfg.kl_lambda = 4e-5;
        }
        if env == "point" || env == "pendulum" {
            cfg.latent = 5;
            cfg.encoder_hidden = vec![64, 64];
            cfg.sac.hidden = vec![128, 128];
            cfg.batch_size = 128;
            cfg.context_batch = 64;
            cfg.meta_batch = 8;
            cfg.grad_steps_per_iter = if env == "point" { 100 } else { 200 };
            if env == "point" {
                // Twenty-step episodes: a shorter horizon matches them (as TRMRL's preset).
                cfg.sac.gamma = 0.9;
                // A weaker KL than PEARL's 0.1 keeps the goal in the latent (seed 0, 40k
                // samples: -12.9 after adaptation at 0.1, -9.9 at 0.008).
                cfg.kl_lambda = 0.01;
            }
        }
        Ok(cfg)
    }

    pub fn validate(&self) -> Result<(), String> {
        self.sac.validate()?;
        for (name, v) in [
            ("latent", self.latent),
            ("batch_size", self.batch_size),
            ("context_batch", self.context_batch),
            ("meta_batch", self.meta_batch),
        ] {
            if v == 0 {
                return Err(format!("{name} must be positive"));
            }
        }
        if self.encoder_hidden.contains(&0) {
            return Err("encoder_hidden must list positive widths".into());
        }
        if !(self.encoder_lr > 0.0 && self.encoder_lr.is_finite()) {
            return Err(format!(
                "encoder_lr must be positive, got {}",
                self.encoder_lr
            ));
        }
        if !(self.kl_lambda >= 0.0 && self.kl_lambda.is_finite()) {
            return Err(format!("kl_lambda must be >= 0, got {}", self.kl_lambda));
        }
        if !(0.0..=1.0).contains(&self.prior_share) {
            return Err(format!(
                "prior_share must lie in [0, 1] (the part of each meta-batch's tasks at prior latents), got {}",
                self.prior_share
            ));
        }
        if self.prior_share > 0.0 && self.prior_tasks(self.meta_batch) == 0 {
            return Err(format!(
                "prior_share = {} is less than one of meta_batch = {} tasks, so no task would train at the prior; use at least {}",
                self.prior_share,
                self.meta_batch,
                0.5 / self.meta_batch as f32
            ));
        }
        Ok(())
    }

    /// Tasks of a meta-batch of `tasks` whose rows train at prior latents (`prior_share`).
    pub fn prior_tasks(&self, tasks: usize) -> usize {
        prior_tasks(self.prior_share, tasks)
    }
}

/// `prior_share` is left out of a run's `config.toml` at its default, so that runs written
/// before the key existed and runs without it read as the same setting.
fn is_zero(v: &f32) -> bool {
    *v == 0.0
}

/// The networks and optimizers of PEARL.
pub struct PearlAgent {
    pub encoder: ContextEncoder,
    pub sac: LatentSac,
    encoder_opt: Adam,
    act_dim: usize,
    /// [`PearlConfig::blind`]: `z = 0` wherever a network reads the latent.
    blind: bool,
    /// [`PearlConfig::prior_share`].
    prior_share: f32,
    device: Device,
}

/// The critic side of one gradient step, built but not yet differentiated.
struct CriticGraph {
    /// `L_Q` on `[s, z]` with `z` carrying the encoder's graph.
    q_loss: Tensor<1>,
    /// `mean_i KL(q_phi(z | c_i) || N(0, I))`.
    kl: Tensor<1>,
    /// `[s, zbar]`: the input of the value and policy losses (no path to the encoder).
    x_detached: Tensor<2>,
}

impl PearlAgent {
    /// Networks from generator stream 0 of `seed`.
    pub fn new(
        obs_dim: usize,
        act_dim: usize,
        cfg: &PearlConfig,
        seed: u64,
        device: &Device,
    ) -> Self {
        let mut init = Rng::new(seed, 0);
        let d = cfg.latent;
        let encoder = EncoderConfig::new(2 * obs_dim + act_dim + 1, &cfg.encoder_hidden, d)
            .init(&mut init, device);
        let sac = LatentSac::new(obs_dim, act_dim, d, cfg.sac.clone(), &mut init, device);
        let encoder_opt = AdamConfig {
            clip_norm: cfg.sac.clip_norm,
            ..AdamConfig::new(cfg.encoder_lr)
        }
        .init();
        Self {
            encoder,
            sac,
            encoder_opt,
            act_dim,
            blind: cfg.blind,
            prior_share: cfg.prior_share,
            device: device.clone(),
        }
    }

    /// Lines 13-17 and 21 of Algorithm 1 for a meta-batch: `z` from the encoder posterior of
    /// `context` (reparameterized), the Bellman target with `zbar`, `L_Q` and the KL sum.
    /// `context` and `batch` are task-major over the same `tasks` tasks. With `prior_share`
    /// the first tasks' blocks take `z ~ N(0, I)` instead, drawn after the posterior's sample
    /// so that a share of 0 keeps every number.
    fn critic_graph(
        &self,
        context: &Batch,
        batch: &Batch,
        tasks: usize,
        rng: &mut Rng,
    ) -> CriticGraph {
        let dev = &self.device;
        let post = self.encoder.posterior(context.context(dev), tasks);
        let rows = batch.len / tasks;
        let z = Posterior::repeat_rows(post.sample(rng), rows);
        let z = with_prior_rows(z, prior_tasks(self.prior_share, tasks) * rows, rng, dev);
        // The sample is drawn either way, so a blind run keeps the noise streams of PEARL's.
        let z = if self.blind { z.zeros_like() } else { z };
        let zbar = z.clone().detach();
        let b = batch.to_tensors(dev);
        let y = self.sac.bellman_target(
            b.rew,
            LatentSac::input(b.next_obs, zbar.clone()),
            b.terminal,
            rng,
        );
        let (q_loss, _) = self
            .sac
            .q_loss(LatentSac::input(b.obs.clone(), z), b.act, y);
        CriticGraph {
            q_loss,
            kl: post.kl().mean(),
            x_detached: LatentSac::input(b.obs, zbar),
        }
    }

    /// One gradient step: one backward pass of `L_Q + kl_lambda L_KL` stepping the critics and
    /// the encoder, then the value and policy steps on `[s, zbar]` (reading the updated critics,
    /// as the authors' code does). Returns `[L_Q, L_V, L_pi, mean KL per task]`.
    fn train_step(
        &mut self,
        context: &Batch,
        batch: &Batch,
        tasks: usize,
        cfg: &PearlConfig,
        rng: &mut Rng,
    ) -> [f32; 4] {
        let g = self.critic_graph(context, batch, tasks, rng);
        let total = g.q_loss.clone() + g.kl.clone().mul_scalar(cfg.kl_lambda);
        let (q_loss, kl) = (scalar(g.q_loss), scalar(g.kl));
        let mut grads = total.backward();
        self.sac.step_q(&mut grads);
        self.encoder = self.encoder_opt.step(self.encoder.clone(), &mut grads);
        let n = batch.len;
        let eps = matrix(rng.normals(n * self.act_dim), n, self.act_dim, &self.device);
        let (v_loss, policy_loss, _) = self.sac.actor_value_step(g.x_detached, eps);
        [q_loss, v_loss, policy_loss, kl]
    }

    /// Posterior mean and variance of one task's context batch (rows as the buffers store
    /// them), on the host.
    fn batch_posterior(&self, context: &Batch) -> (Vec<f32>, Vec<f32>) {
        let enc = frozen_copy(&self.encoder);
        let post = enc.posterior(context.context(&self.device), 1);
        (to_vec(post.mean), to_vec(post.var))
    }

    pub fn save(&self, ck: &mut Checkpoint) {
        ck.put_module("encoder", &self.encoder);
        ck.put_bytes("encoder_opt", self.encoder_opt.to_bytes());
        self.sac.save(ck, "sac/");
    }

    pub fn load(&mut self, ck: &Checkpoint) -> Result<(), CheckpointError> {
        self.encoder = ck.load_module("encoder", self.encoder.clone())?;
        let enc = std::mem::replace(&mut self.encoder_opt, AdamConfig::new(1.0).init());
        self.encoder_opt = load_opt(ck, "encoder_opt", enc)?;
        let sac = std::mem::replace(
            &mut self.sac,
            LatentSac::new(
                1,
                1,
                1,
                LatentSacConfig::default(),
                &mut Rng::new(0, 0),
                &self.device,
            ),
        );
        self.sac = sac.load(ck, "sac/")?;
        Ok(())
    }
}

impl LatentPolicy for PearlAgent {
    fn latent_dim(&self) -> usize {
        self.sac.latent
    }

    fn posterior(&self, context: &Transitions) -> (Vec<f32>, Vec<f32>) {
        encoder_posterior(&self.encoder, context, &self.device)
    }

    fn act(&self, obs: &[f32], z: &[f32], deterministic: bool, rng: &mut Rng, out: &mut [f32]) {
        let zeros;
        let z = if self.blind {
            zeros = vec![0.0; z.len()];
            &zeros
        } else {
            z
        };
        self.sac.act(obs, z, deterministic, rng, out);
    }

    fn critic_targets(
        &self,
        obs: &[f32],
        act: &[f32],
        rew: &[f32],
        next_obs: &[f32],
        z: &[f32],
    ) -> Option<(Vec<f32>, Vec<f32>)> {
        let zeros = vec![0.0; z.len()];
        let z = if self.blind { &zeros } else { z };
        Some(self.sac.critic_view(obs, act, rew, next_obs, z))
    }
}

/// Appends rows `from..` of `data` to `buf`.
fn push_rows(buf: &mut ReplayBuffer, data: &Transitions, from: usize) {
    for i in from..data.len() {
        let (s, a, r, s2, d) = data.get(i);
        buf.push(s, a, r, s2, d > 0.5);
    }
}

/// A PEARL training run: [`MetaRun`] (tasks, RL buffers, streams, counters), the agent, the
/// per-task encoder buffers and the training noise generator.
pub struct Pearl {
    pub cfg: PearlConfig,
    pub run: MetaRun,
    pub agent: PearlAgent,
    /// Per-task encoder buffers `E_i`: only the data of the task's latest visit (or the initial
    /// collection until the first visit).
    pub enc_buffers: TaskBuffers,
    /// Latent and reparameterization noise of the gradient steps (stream 1).
    noise: Rng,
}

#[derive(Serialize, Deserialize)]
struct PearlState {
    noise: RngState,
}

const LOSSES: [&str; 5] = ["q_loss", "v_loss", "policy_loss", "kl", "alpha"];

impl Pearl {
    pub fn new(family: &dyn TaskFamily, cfg: PearlConfig, device: &Device) -> Result<Self, String> {
        cfg.validate()?;
        cfg.meta.require_initial_steps()?;
        cfg.meta.check_family(family)?;
        let run = MetaRun::new(family, cfg.meta.clone(), cfg.seed)?;
        let m = &cfg.meta;
        let visit = m.prior_steps
            + if cfg.posterior_to_encoder {
                m.posterior_steps
            } else {
                0
            };
        let capacity = m.initial_steps.max(visit).max(1);
        let max_bytes = (m.max_buffer_gib * (1u64 << 30) as f64) as u64;
        let enc_buffers = TaskBuffers::new(
            m.n_train,
            run.spec.obs_dim,
            run.spec.act_dim,
            capacity,
            max_bytes,
        )
        .map_err(|e| format!("encoder buffers: {e}"))?;
        let agent = PearlAgent::new(run.spec.obs_dim, run.spec.act_dim, &cfg, cfg.seed, device);
        Ok(Self {
            noise: Rng::new(cfg.seed, 1),
            cfg,
            run,
            agent,
            enc_buffers,
        })
    }

    /// The initial collection: `initial_steps` on every training task with `z` from the prior,
    /// into both buffers. Returns the mean episode return.
    fn collect_initial(&mut self) -> Result<f64, String> {
        let episodes = self.run.initial_episodes();
        let mut sum = 0.0;
        for t in 0..self.run.cfg.n_train {
            let (r, data) = self.run.collect(
                t,
                &self.agent,
                episodes,
                LatentSource::Adaptive {
                    prior_episodes: episodes,
                },
            )?;
            push_rows(self.enc_buffers.task_mut(t), &data, 0);
            sum += r.iter().sum::<f64>();
        }
        Ok(sum / (episodes * self.run.cfg.n_train) as f64)
    }

    /// The posterior phase on task `t`: before each episode a context from `E_t` and
    /// `z ~ q_phi(z | c)` (the prior while `E_t` is empty); transitions into `B_t` (and `E_t`
    /// with `posterior_to_encoder`), counted as [`MetaRun::collect`] counts them.
    fn collect_posterior(&mut self, t: usize, episodes: usize) -> Result<Vec<f64>, String> {
        let run = &mut self.run;
        run.env
            .set_task(&run.tasks.train[t])
            .map_err(|e| e.to_string())?;
        let (o, a, len) = (run.spec.obs_dim, run.spec.act_dim, run.spec.episode_len);
        let d = self.cfg.latent;
        let mut data = Transitions::with_capacity(o, a, episodes * len);
        let mut returns = Vec::with_capacity(episodes);
        for _ in 0..episodes {
            let enc = self.enc_buffers.task(t);
            let z = if enc.is_empty() {
                run.act_rng.normals(d)
            } else {
                let context = enc.sample(self.cfg.context_batch, &mut run.sample_rng);
                let (mean, var) = self.agent.batch_posterior(&context);
                sample_latent(&mean, &var, &mut run.act_rng)
            };
            let seed = run.env_rng.next_u64();
            let start = data.len();
            returns.push(run_episode(
                run.env.as_mut(),
                seed,
                &self.agent,
                &z,
                false,
                &mut run.act_rng,
                &mut data,
            ));
            push_rows(run.buffers.task_mut(t), &data, start);
            if self.cfg.posterior_to_encoder {
                push_rows(self.enc_buffers.task_mut(t), &data, start);
            }
            run.env_steps += (data.len() - start) as u64;
        }
        Ok(returns)
    }

    /// Lines 3-10: `tasks_per_iter` training tasks drawn uniformly; each has its encoder
    /// buffer cleared, then the prior phase and the posterior phase. Returns the mean return
    /// of the episodes.
    fn collect_iteration(&mut self) -> Result<f64, String> {
        let len = self.run.spec.episode_len;
        let prior = self.run.cfg.prior_steps / len;
        let posterior = self.run.cfg.posterior_steps / len;
        let mut sum = 0.0;
        let mut n = 0;
        for _ in 0..self.run.cfg.tasks_per_iter {
            let t = self.run.sample_rng.index(self.run.cfg.n_train);
            self.enc_buffers.task_mut(t).clear();
            let (r, data) = self.run.collect(
                t,
                &self.agent,
                prior,
                LatentSource::Adaptive {
                    prior_episodes: prior,
                },
            )?;
            push_rows(self.enc_buffers.task_mut(t), &data, 0);
            let r2 = self.collect_posterior(t, posterior)?;
            sum += r.iter().chain(&r2).sum::<f64>();
            n += r.len() + r2.len();
        }
        Ok(sum / n as f64)
    }

    /// One gradient step (lines 11-22) on a meta-batch: contexts from the encoder buffers, RL
    /// batches from the RL buffers of the same tasks. Returns the four loss values.
    pub fn grad_step(&mut self) -> Result<[f32; 5], NonFinite> {
        let cfg = &self.cfg;
        let tasks = self.run.meta_batch(cfg.meta_batch);
        let context =
            self.enc_buffers
                .sample_tasks(&tasks, cfg.context_batch, &mut self.run.sample_rng);
        let batch = self
            .run
            .buffers
            .sample_tasks(&tasks, cfg.batch_size, &mut self.run.sample_rng);
        let [q, v, pi, kl] =
            self.agent
                .train_step(&context, &batch, tasks.len(), cfg, &mut self.noise);
        let values = [q, v, pi, kl, self.agent.sac.alpha()];
        self.run.grad_steps += 1;
        for (name, v) in LOSSES.iter().zip(values) {
            if !v.is_finite() {
                return Err(NonFinite {
                    what: name,
                    update: self.run.grad_steps,
                });
            }
        }
        Ok(values)
    }
}

impl MetaTrainer for Pearl {
    fn algo(&self) -> &'static str {
        "pearl"
    }

    fn loss_names(&self) -> &'static [&'static str] {
        &LOSSES
    }

    fn iteration(&mut self) -> Result<IterationLog, TrainError> {
        let mut train_return = f64::NAN;
        if self.run.iteration == 0 && self.run.env_steps == 0 {
            train_return = self.collect_initial().map_err(TrainError::Env)?;
        }
        self.run.iteration += 1;
        if !self.done() {
            train_return = self.collect_iteration().map_err(TrainError::Env)?;
        }
        let mut means = LossMeans::new(LOSSES.len());
        for _ in 0..self.cfg.grad_steps_per_iter {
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
        self.agent.save(&mut ck);
        ck.put_bytes("pearl/enc_buffers", self.enc_buffers.to_bytes());
        ck.put_json(
            "pearl",
            &PearlState {
                noise: self.noise.state(),
            },
        );
        ck
    }

    fn restore(&mut self, ck: &Checkpoint) -> Result<(), CheckpointError> {
        self.run.load(ck)?;
        self.agent.load(ck)?;
        let enc = TaskBuffers::from_bytes(ck.bytes("pearl/enc_buffers")?)
            .map_err(|e| CheckpointError::Corrupt(e.to_string()))?;
        if enc.len() != self.cfg.meta.n_train {
            return Err(CheckpointError::Corrupt(format!(
                "checkpoint has {} encoder buffers, the configuration {}",
                enc.len(),
                self.cfg.meta.n_train
            )));
        }
        self.enc_buffers = enc;
        let st: PearlState = ck.json("pearl")?;
        self.noise = Rng::from_state(&st.noise);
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
    use crate::latent_sac::Bootstrap;
    use trmrl_envs::point::PointFamily;
    use trmrl_nn::device::default_device;
    use trmrl_nn::tensor::flat_params;

    /// A small point run: 10 training tasks, 3 iterations after the initial collection.
    fn tiny(seed: u64) -> PearlConfig {
        let mut cfg = PearlConfig::preset("cpu", "point").unwrap();
        cfg.seed = seed;
        cfg.encoder_hidden = vec![16];
        cfg.sac.hidden = vec![16, 16];
        cfg.batch_size = 16;
        cfg.context_batch = 8;
        cfg.meta_batch = 3;
        cfg.grad_steps_per_iter = 4;
        cfg.meta.n_train = 10;
        cfg.meta.n_test = 2;
        cfg.meta.initial_steps = 40;
        cfg.meta.tasks_per_iter = 2;
        cfg.meta.budget = 400 + 3 * 2 * 60;
        cfg.meta.eval_every = 2;
        cfg.meta.eval_episodes = 2;
        cfg
    }

    fn pearl(cfg: PearlConfig) -> Pearl {
        Pearl::new(&PointFamily::default(), cfg, &default_device()).unwrap()
    }

    /// The encoder learns from the critic's Bellman error (and the KL), never from the policy
    /// or value losses.
    #[test]
    fn encoder_gets_gradients_from_the_critic_loss_only() {
        let mut p = pearl(tiny(0));
        p.collect_initial().unwrap();
        let tasks = [0, 3, 7];
        let mut rng = Rng::new(5, 0);
        let context = p.enc_buffers.sample_tasks(&tasks, 8, &mut rng);
        let batch = p.run.buffers.sample_tasks(&tasks, 16, &mut rng);
        let agent = &p.agent;
        let enc_w = || agent.encoder.net.last.weight.val();
        let nonzero = |g: Option<Tensor<2>>| g.is_some_and(|g| to_vec(g).iter().any(|x| *x != 0.0));

        // Critic loss alone (no KL): gradient reaches the encoder.
        let g = agent.critic_graph(&context, &batch, 3, &mut rng);
        let grads = g.q_loss.backward();
        assert!(
            nonzero(enc_w().grad(&grads)),
            "critic loss must reach the encoder"
        );

        // Policy and value losses on the detached input: no gradient for the encoder, while
        // the policy and V do get theirs.
        let g = agent.critic_graph(&context, &batch, 3, &mut rng);
        let x = g.x_detached;
        let [n, _] = x.dims();
        let eps = matrix(rng.normals(n * 2), n, 2, &default_device());
        let s = agent.sac.policy.sample_with_noise(x.clone(), eps);
        let q_new = agent.sac.q.min(x.clone(), s.action.clone());
        let policy_loss = (s.log_prob.clone() - q_new.clone()).mean();
        let v_loss = (agent.sac.v.forward(x) - (q_new - s.log_prob).detach())
            .square()
            .mean();
        let grads = (policy_loss + v_loss).backward();
        let enc_grad = enc_w().grad(&grads);
        assert!(
            !nonzero(enc_grad),
            "policy/value losses must not reach the encoder"
        );
        assert!(nonzero(agent.sac.policy.mean.weight.val().grad(&grads)));
        assert!(nonzero(agent.sac.v.net.last.weight.val().grad(&grads)));

        // And a full step moves the encoder.
        let e0 = flat_params(&p.agent.encoder);
        p.grad_step().unwrap();
        assert_ne!(flat_params(&p.agent.encoder), e0);
    }

    /// The blind ablation: the critic's loss no longer reaches the encoder, and the policy
    /// acts the same whatever latent it is given, while a normal agent's does not.
    #[test]
    fn blind_agent_ignores_the_latent() {
        let mut cfg = tiny(0);
        cfg.blind = true;
        let mut p = pearl(cfg);
        p.collect_initial().unwrap();
        let tasks = [0, 3, 7];
        let mut rng = Rng::new(5, 0);
        let context = p.enc_buffers.sample_tasks(&tasks, 8, &mut rng);
        let batch = p.run.buffers.sample_tasks(&tasks, 16, &mut rng);
        let g = p.agent.critic_graph(&context, &batch, 3, &mut rng);
        let grads = g.q_loss.backward();
        let enc_grad = p.agent.encoder.net.last.weight.val().grad(&grads);
        assert!(enc_grad.is_none_or(|g| to_vec(g).iter().all(|x| *x == 0.0)));

        let act = |agent: &PearlAgent, z: &[f32]| {
            let mut out = [0.0; 2];
            agent.act(&[0.3, -0.2], z, true, &mut Rng::new(1, 0), &mut out);
            out
        };
        let (z1, z2) = ([2.0; 5], [-2.0; 5]);
        assert_eq!(act(&p.agent, &z1), act(&p.agent, &z2));
        let seeing = pearl(tiny(0));
        assert_ne!(act(&seeing.agent, &z1), act(&seeing.agent, &z2));
    }

    /// `prior_share`: with every task at the prior the critic's loss reads no encoder (no
    /// gradient reaches it, and a second agent's encoder gives the same loss), with half of the
    /// tasks it does; the other tasks' rows keep their posterior draws. Shares outside
    /// `[0, 1]` or below one task are refused, and the key stays out of a default config.
    #[test]
    fn prior_share_trains_some_tasks_at_the_prior() {
        let loss_and_grad = |share: f32, encoder_seed: u64| {
            let mut cfg = tiny(0);
            cfg.meta_batch = 2;
            cfg.prior_share = share;
            assert!(cfg.validate().is_ok());
            let mut p = pearl(cfg.clone());
            p.collect_initial().unwrap();
            let mut other = cfg.clone();
            other.seed = encoder_seed;
            p.agent.encoder = pearl(other).agent.encoder;
            let tasks = [0, 3];
            let mut rng = Rng::new(5, 0);
            let context = p.enc_buffers.sample_tasks(&tasks, 8, &mut rng);
            let batch = p.run.buffers.sample_tasks(&tasks, 16, &mut rng);
            let g = p.agent.critic_graph(&context, &batch, 2, &mut rng);
            let loss = scalar(g.q_loss.clone());
            let grads = g.q_loss.backward();
            let reached = (p.agent.encoder.net.last.weight.val().grad(&grads))
                .is_some_and(|g| to_vec(g).iter().any(|x| *x != 0.0));
            (loss, reached)
        };
        let (all_a, reached) = loss_and_grad(1.0, 0);
        assert!(!reached);
        assert_eq!(all_a, loss_and_grad(1.0, 9).0);
        let (half_a, reached) = loss_and_grad(0.5, 0);
        assert!(reached);
        assert_ne!(half_a, loss_and_grad(0.5, 9).0);
        assert_ne!(half_a, loss_and_grad(0.0, 0).0);

        let mut cfg = tiny(0);
        assert!(!serde_json::to_string(&cfg).unwrap().contains("prior_share"));
        cfg.prior_share = 1.5;
        assert!(cfg.validate().unwrap_err().contains("prior_share"));
        cfg.prior_share = 0.1;
        assert!(
            cfg.validate()
                .unwrap_err()
                .contains("less than one of meta_batch")
        );
        cfg.prior_share = 1.0 / 3.0;
        assert!(cfg.validate().is_ok());
    }

    /// A few iterations: finite losses, the sample count of the protocol, encoder buffers that
    /// hold only the latest visit's prior data.
    #[test]
    fn iterations_run_with_finite_losses_and_exact_sample_counts() {
        let cfg = tiny(1);
        let mut p = pearl(cfg.clone());
        let mut logs = Vec::new();
        while !p.done() {
            logs.push(p.iteration().unwrap());
        }
        let m = &cfg.meta;
        let per_iter = (m.tasks_per_iter * (m.prior_steps + m.posterior_steps)) as u64;
        assert_eq!(logs.len(), 3);
        for (k, log) in logs.iter().enumerate() {
            let expect = (m.n_train * m.initial_steps) as u64 + (k as u64 + 1) * per_iter;
            assert_eq!(log.env_steps, expect);
            assert_eq!(log.grad_steps, 4 * (k as u64 + 1));
            assert!(log.losses.iter().all(|l| l.is_finite()), "{log:?}");
            assert!(log.train_return_mean.is_finite());
        }
        assert_eq!(p.run.buffers.total() as u64, p.run.env_steps);
        assert!(logs[1].test.is_some() && logs[2].test.is_some());
        // Every encoder buffer holds the initial data (40) or one visit's prior episode (20).
        for t in 0..m.n_train {
            let len = p.enc_buffers.task(t).len();
            assert!(
                len == m.initial_steps || len == m.prior_steps,
                "task {t}: {len}"
            );
        }
        assert!((0..m.n_train).any(|t| p.enc_buffers.task(t).len() == m.prior_steps));
    }

    /// Checkpoint after one iteration, restore into a fresh run, continue: the same logs,
    /// networks and buffers as an uninterrupted run.
    #[test]
    /// Also with the target from the critics, whose `Q'` the checkpoint must hold.
    fn resume_from_checkpoint_continues_with_identical_numbers() {
        for bootstrap in [Bootstrap::Value, Bootstrap::Critics] {
            let cfg = || {
                let mut cfg = tiny(2);
                cfg.sac.bootstrap = bootstrap;
                cfg
            };
            let mut whole = pearl(cfg());
            let mut logs_whole = Vec::new();
            while !whole.done() {
                logs_whole.push(whole.iteration().unwrap());
            }
            let mut first = pearl(cfg());
            let mut logs = vec![first.iteration().unwrap()];
            let ck = Checkpoint::from_bytes(&first.checkpoint().to_bytes()).unwrap();
            drop(first);
            let mut resumed = pearl(cfg());
            resumed.restore(&ck).unwrap();
            while !resumed.done() {
                logs.push(resumed.iteration().unwrap());
            }
            assert!(logs_whole.iter().any(|l| l.test.is_some()));
            assert_eq!(logs, logs_whole, "{bootstrap:?}");
            let (a, b) = (&resumed.agent, &whole.agent);
            assert_eq!(flat_params(&a.encoder), flat_params(&b.encoder));
            assert_eq!(flat_params(&a.sac.policy), flat_params(&b.sac.policy));
            assert_eq!(flat_params(&a.sac.q), flat_params(&b.sac.q));
            assert_eq!(flat_params(&a.sac.q_target), flat_params(&b.sac.q_target));
            assert_eq!(flat_params(&a.sac.v_target), flat_params(&b.sac.v_target));
            assert_eq!(resumed.enc_buffers, whole.enc_buffers);
            assert_eq!(resumed.run.buffers, whole.run.buffers);
        }
    }

    #[test]
    fn config_validation_and_presets() {
        for env in ["point", "pendulum", "walker"] {
            for preset in PRESETS {
                if preset == "walker" && env != "walker" {
                    assert!(PearlConfig::preset(preset, env).is_err());
                    continue;
                }
                let cfg = PearlConfig::preset(preset, env).unwrap();
                cfg.validate().unwrap();
                assert_eq!(cfg.meta.env, env);
            }
        }
        // The walker preset: TRMRL walker's SAC work (1000 x 2 updates of 8 x 32 rows) in
        // PEARL steps, counted in updates and in rows, its learned temperature and its KL
        // weight.
        let walker = PearlConfig::preset("walker", "walker").unwrap();
        let trmrl = crate::trmrl::TrmrlConfig::preset("walker", "walker").unwrap();
        assert_eq!(
            walker.grad_steps_per_iter,
            trmrl.grad_steps_per_iter * trmrl.planning_updates
        );
        assert_eq!(
            (walker.meta_batch, walker.batch_size),
            (trmrl.meta_batch, trmrl.batch_size)
        );
        assert_eq!(
            walker.grad_steps_per_iter * walker.meta_batch * walker.batch_size,
            trmrl.grad_steps_per_iter
                * trmrl.planning_updates
                * trmrl.meta_batch
                * trmrl.batch_size
        );
        assert_eq!(walker.sac, trmrl.sac);
        assert_eq!(walker.kl_lambda, trmrl.kl_lambda);
        let paper = PearlConfig::preset("paper", "walker").unwrap();
        assert_eq!(
            (
                paper.latent,
                paper.grad_steps_per_iter,
                paper.meta.initial_steps
            ),
            (5, 4000, 2000)
        );
        assert_eq!(
            PearlConfig::preset("cpu", "walker").unwrap().meta,
            MetaConfig::for_env("walker")
        );
        assert!(
            PearlConfig::preset("fast", "point")
                .unwrap_err()
                .contains("unknown preset")
        );
        let bad = |f: &dyn Fn(&mut PearlConfig)| {
            let mut c = PearlConfig::preset("cpu", "point").unwrap();
            f(&mut c);
            c.validate().unwrap_err()
        };
        assert!(bad(&|c| c.context_batch = 0).contains("context_batch"));
        assert!(bad(&|c| c.meta_batch = 0).contains("meta_batch"));
        assert!(bad(&|c| c.encoder_hidden = vec![8, 0]).contains("encoder_hidden"));
        assert!(bad(&|c| c.encoder_lr = 0.0).contains("encoder_lr"));
        assert!(bad(&|c| c.kl_lambda = -1.0).contains("kl_lambda"));
        assert!(bad(&|c| c.sac.gamma = 1.0).contains("gamma"));
        // Unknown keys are refused; missing ones take the defaults.
        let err = serde_json::from_str::<PearlConfig>(r#"{"kl_lamda": 1.0}"#).unwrap_err();
        assert!(err.to_string().contains("kl_lamda"));
        // A config for another family is refused, and whole-episode step counts are checked.
        let mut c = tiny(0);
        c.meta.env = "walker".into();
        assert!(Pearl::new(&PointFamily::default(), c, &default_device()).is_err());
        let mut c = tiny(0);
        c.meta.prior_steps = 30;
        let err = Pearl::new(&PointFamily::default(), c, &default_device())
            .err()
            .unwrap();
        assert!(err.contains("whole number"), "{err}");
    }
}
