//! TRMRL: task-relevant meta-reinforcement learning (the paper's Algorithm 1).
//!
//! Parts: a context encoder `enc_phi` (product of Gaussian factors and the prior, [`trmrl_nn::encoder`]),
//! a latent-conditioned model `s' = s + f_theta(s, a, z)`, `r = R_theta(s, a, z)`
//! ([`trmrl_nn::model`]), and a soft actor-critic `pi_psi',z`, `Q`, `V_psi,z` with a Polyak target
//! `V'` ([`crate::latent_sac`]). Each iteration `k`:
//!
//! ```text
//! // data collection (lines 4-11)
//! for i in 1..N_task:
//!     M_i ~ T_train;  z_0 ~ N(0, I)
//!     for episode j:  run pi(.|s, z_j) on M_i, add tau_j to B_i,
//!                     z_{j+1} ~ enc_phi(tau_0..tau_j)          (prior for the first prior_steps)
//! // training (lines 13-16), grad_steps_per_iter times:
//! repeat planning_updates times:                                 (Dyna: SAC on the model)
//!     (s, a) from the B_i, perturbed by N(0, perturb_std^2), a clipped;  z ~ N(0, I)
//!         (options: z ~ enc_phi(D_i) for the row's task; a ~ pi(.|s, z))
//!     r^ = R_theta(s, a, z),  s^ = s + f_theta(s, a, z)          (no gradient)
//!     SAC update with y = c r^ + g V'(s^, z)
//! for a meta-batch of tasks i: context D and batch D' from B_i;  z ~ enc_phi(D) (reparameterized)
//!     (option: D from the context_window most recent rows of B_i)
//!     L_TR = mean_D' ( c r + g V'(s', zbar) - c R_theta(s, a, z) - g V'(s + f_theta(s, a, z), zbar) )^2
//!     L_LS = mean_D' ( |s' - s - f_theta(s, a, z)|^2 + (r - R_theta(s, a, z))^2 )      (ablation)
//!     L = L_TR (or L_LS) + kl_lambda mean_i KL(enc_phi(D_i) || N(0, I))
//!     one Adam step on theta and phi
//! ```
//!
//! `V'` in the TR loss is the target value network, held fixed (it has no optimizer here and no
//! gradient is computed for it), and `zbar` is `z` with its gradient stopped in `V'`'s input, so
//! the encoder learns only through the model's predictions (DESIGN.md section 4). The reward
//! scale `c` multiplies the rewards in the TR error as in the Bellman target, so the error is in
//! the units of the value. The KL term is averaged over the meta-batch's tasks, as the model loss is
//! averaged over its rows. (PEARL's code sums it over tasks; with a sum the balance between the
//! two terms would change with the meta-batch size, which the `cpu` preset reduces, and on the
//! point family the summed KL wins against the small reward errors and the posterior collapses
//! to the prior before the model learns to use `z`.)
//! With the Gaussian model the TR loss takes `V'` at one reparameterized sample of the model's
//! next state (an unbiased estimate of the expectation in eq. `encoder-loss`) and the LS loss is
//! the negative log-likelihood.

use serde::{Deserialize, Serialize};
use trmrl_envs::{Env, TaskFamily, Transitions};
use trmrl_nn::checkpoint::{Checkpoint, CheckpointError};
use trmrl_nn::critic::{ValueNet, frozen_copy};
use trmrl_nn::encoder::{ContextEncoder, EncoderConfig, Posterior};
use trmrl_nn::model::{LatentModel, ModelConfig};
use trmrl_nn::optim::{Adam, AdamConfig};
use trmrl_nn::replay::{Batch, TaskBuffers};
use trmrl_nn::rng::{Rng, RngState};
use trmrl_nn::tensor::{matrix, repeat_row, scalar, to_vec};
use trmrl_nn::{Device, Tensor};

use crate::latent_sac::{
    LatentSac, LatentSacConfig, encoder_posterior, load_opt, prior_tasks, with_prior_rows,
};
use crate::meta::{
    IterationLog, LatentPolicy, LossMeans, MetaConfig, MetaRun, MetaTrainer, TrainError,
};
use crate::sac::NonFinite;

/// Which loss trains the encoder and the model.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ModelLoss {
    /// The task-relevant loss, eq. `encoder-loss`.
    Tr,
    /// Least squares / likelihood, eq. `model-loss-naive` (TRMRL-LS).
    Ls,
}

/// The latents the planner trains the policy and critics for.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum PlanningLatent {
    Prior,
    Posterior,
}

/// The actions the planner evaluates the model at.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum PlanningActions {
    /// Replayed actions plus `N(0, perturb_std^2)` noise (Algorithm 1, line 13).
    Replay,
    /// Actions drawn from the current policy at the perturbed replayed state and the planning
    /// latent, so that the critic learns where the policy acts (an option of ours).
    Policy,
}

/// Every setting of a TRMRL run. Build one with [`TrmrlConfig::preset`]; every field is a key
/// of the run's `config.toml`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TrmrlConfig {
    /// The preset this configuration started from (`walker`, `cpu` or `paper`), for the record.
    pub preset: String,
    pub seed: u64,
    pub model_loss: ModelLoss,
    /// Latent dimension `d`.
    pub latent: usize,
    pub encoder_hidden: Vec<usize>,
    pub encoder_lr: f64,
    pub kl_lambda: f32,
    pub model: ModelConfig,
    pub model_lr: f64,
    /// Transitions per task in `D'` and in each planning batch.
    pub batch_size: usize,
    /// Transitions per task in the context `D`.
    pub context_batch: usize,
    /// Draw the context `D` from the task's `context_window` most recent transitions (its last
    /// visit's episodes when it equals the steps collected per visit), as the test protocol's
    /// contexts come from the current policy's episodes; `0`: from the task's whole history
    /// (Algorithm 1). An option of ours, like PEARL's encoder buffer. A number of rows: it does
    /// not follow later changes of `meta.prior_steps` or `meta.posterior_steps`, so set it
    /// with them.
    pub context_window: usize,
    /// Tasks per gradient step.
    pub meta_batch: usize,
    /// Gradient steps (each: `planning_updates` SAC updates and one model step) per iteration.
    pub grad_steps_per_iter: usize,
    pub planning_updates: usize,
    /// Standard deviation of the Gaussian perturbation of replayed states and (with replayed
    /// planning actions) actions.
    pub perturb_std: f32,
    /// Where the planning latents come from: `prior` (Algorithm 1, line 13: `z ~ N(0, I)` per
    /// row) or `posterior` (per task of the planning meta-batch, `z` from the encoder's
    /// posterior given a context of that task drawn as `context_window` says, no gradient),
    /// an option of ours.
    pub planning_latent: PlanningLatent,
    /// The actions the planner evaluates the model at: `replay` (Algorithm 1) or `policy`.
    pub planning_actions: PlanningActions,
    /// Part of each planning batch whose rows keep their real transition (`s, a, r, s'` from
    /// the buffer, unperturbed) instead of the model's prediction: Dyna's direct learning
    /// beside its planning, as MBPO's `real_ratio`. `0` is Algorithm 1 (planning on the model
    /// only). An option of ours, for the question of `trmrl contrast`: whether the critic
    /// lacks what the model does not carry (docs/walker-probes.md, "Session 22"). Needs
    /// `planning_latent = "posterior"`, so that a real row's latent is its own task's.
    pub real_ratio: f32,
    /// Part of each planning meta-batch's tasks whose rows get prior latents `z ~ N(0, I)`
    /// instead of their task's posterior draw: the first `round(prior_share * tasks)` tasks
    /// of every planning update. Posterior planning alone trains the policy and critics only
    /// at the posteriors' latents, while the meta-test's first episode acts on a draw from the
    /// prior, which lands off them: on the walker the first episode is the weakest, and other
    /// tasks' posteriors do better there on average than the prior (`trmrl crossed`). A share
    /// of prior
    /// rows teaches the policy a task-blind behaviour at the prior's draws as well, as
    /// Algorithm 1's prior planning does for every row. `0` (the default) is posterior
    /// planning unchanged; needs `planning_latent = "posterior"` and a share that is at least
    /// one task of `meta_batch` (shares are multiples of `1 / meta_batch`). With `real_ratio`
    /// beside it, a prior task's real rows keep their transition and get the prior's latent
    /// too: what a task-blind learner (`sac-multitask`) sees, at the prior's draws. An option
    /// of ours (docs/trmrl.md, "Prior rows in posterior planning", "Prior rows beside real
    /// rows").
    #[serde(skip_serializing_if = "is_zero")]
    pub prior_share: f32,
    /// Run the model step (lines 15-16) on a thread of its own, beside the same gradient step's
    /// planning updates (lines 13-14). It then reads `V'` as it was before those updates
    /// (`planning_updates` Polyak steps of `tau` older) and draws its noise from a generator
    /// seeded from the replay sampler, so its numbers differ from the serial step's; the
    /// planner's numbers are the serial step's exactly. Off by default (Algorithm 1's order); a
    /// speed option for a job that has two cores (docs/neural.md, "Speed levers").
    pub overlap_model_step: bool,
    pub sac: LatentSacConfig,
    pub meta: MetaConfig,
}

impl Default for TrmrlConfig {
    fn default() -> Self {
        Self::preset("cpu", "walker").expect("built-in preset")
    }
}

/// `prior_share` is left out of a run's `config.toml` at its default, so that runs written
/// before the key existed and runs without it read as the same setting (`trmrl plot` tells
/// variants apart by the keys of their files).
fn is_zero(v: &f32) -> bool {
    *v == 0.0
}

/// Presets `trmrl train` knows.
pub const PRESETS: [&str; 3] = ["walker", "cpu", "paper"];

impl TrmrlConfig {
    /// `paper`: the authors' walker configuration (DESIGN.md section 4). `cpu`: the default, less
    /// work per environment sample so that a 400k-sample walker run fits a 2-core machine
    /// (docs/trmrl.md gives the measurements behind the numbers). On `point` and `pendulum` both
    /// presets use smaller networks and the family's collection protocol.
    pub fn preset(name: &str, env: &str) -> Result<Self, String> {
        let paper = Self {
            preset: name.to_string(),
            seed: 0,
            model_loss: ModelLoss::Tr,
            latent: 15,
            encoder_hidden: vec![200, 200, 200],
            encoder_lr: 3e-4,
            kl_lambda: 0.1,
            model: ModelConfig::default(),
            model_lr: 1e-3,
            batch_size: 256,
            context_batch: 64,
            context_window: 0,
            meta_batch: 16,
            grad_steps_per_iter: 500,
            planning_updates: 5,
            perturb_std: 0.1,
            planning_latent: PlanningLatent::Prior,
            planning_actions: PlanningActions::Replay,
            real_ratio: 0.0,
            prior_share: 0.0,
            overlap_model_step: false,
            sac: LatentSacConfig::default(),
            meta: MetaConfig::for_env(env),
        };
        let mut cfg = match name {
            "paper" => paper,
            "cpu" | "walker" => Self {
                latent: 8,
                encoder_hidden: vec![128, 128],
                model: ModelConfig {
                    hidden: vec![128, 128],
                    ..ModelConfig::default()
                },
                batch_size: 128,
                meta_batch: 8,
                grad_steps_per_iter: 200,
                planning_updates: 2,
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
            // The walker preset (docs/trmrl.md, "The walker preset", gives the runs behind
            // each number): the cpu shapes with 1000 gradient steps of 8 x 32 rows (2 SAC
            // updates each) per 3000 samples, SAC's own 256 rows per update. That is 0.67
            // updates per sample, four times session 13's 250 steps of 8 x 128 rows at the
            // same wall-clock (a 32-row step costs a third of a 128-row one): seed 0 had
            // 54-61 at 120-132k where 250 steps had 38-42, and 145.7 at 402k against
            // 107.5-116.7; both fit issue 12's 3 hours per 400k samples on one core. Then the temperature learned towards
            // the target entropy instead of alpha = 1 at reward scale 5, and planning at
            // posterior latents from contexts of a task's last visit (its 200 + 400 steps; a
            // number of rows, so set it anew with `--set context_window=` when changing
            // `meta.prior_steps` or `meta.posterior_steps`).
            cfg.batch_size = 32;
            cfg.grad_steps_per_iter = 1000;
            cfg.sac.learn_alpha = true;
            cfg.planning_latent = PlanningLatent::Posterior;
            cfg.context_window = cfg.meta.prior_steps + cfg.meta.posterior_steps;
            // At the authors' 0.1 the posterior collapsed to the prior (0.014 nats per task by
            // 45k samples) and the adapted episode gained +1 over the prior one at 90k
            // samples; at 0.001 it keeps 19-32 nats and gains +23 to +27 at 96-102k samples,
            // at the same return (60-62; seed 0, docs/trmrl.md "The walker preset"). 0.01
            // had the higher return at 72-84k (up to 65.8) with gains of only +2 to +6.
            // Those probes ran at reward scale 5. Since session 18 the preset runs at reward
            // scale 1, and the weight scales with it: the TR error is in units of the reward
            // scale `c` (rewards and values both are), so its square, which the KL is weighed
            // against, in units of `c^2`. At `c = 1` and 0.001 the posterior collapsed (0.6-1.5
            // nats, no adaptation: 138.3 adapted, 144.4 at `z = 0`, seed 1 at 402k);
            // 0.001 / 5^2 = 4e-5 keeps 19-22 nats as 0.001 did at `c = 5`, and adapts
            // (docs/walker-probes.md, "Session 18"). Reward scale 1 itself: +17.7 for TRMRL
            // and +26.6 for PEARL at 402k over their scale-5 runs of the same seed, paired by
            // task; with SAC's learned temperature the scale no longer sets the balance of
            // reward and entropy, and the critics and `V` fit values 5 times smaller.
            cfg.sac.reward_scale = 1.0;
            cfg.kl_lambda = 4e-5;
        }
        if env == "point" || env == "pendulum" {
            cfg.latent = 5;
            cfg.encoder_hidden = vec![64, 64];
            cfg.model.hidden = vec![64, 64];
            cfg.sac.hidden = vec![128, 128];
            cfg.batch_size = 128;
            cfg.meta_batch = 8;
            cfg.grad_steps_per_iter = if env == "point" { 50 } else { 100 };
            cfg.planning_updates = 2;
            if env == "point" {
                // Twenty-step episodes: a shorter horizon matches them.
                cfg.sac.gamma = 0.9;
                cfg.perturb_std = 0.02;
                // The point's reward errors are small (rewards within [-2, 0], a model that
                // ignores the goal errs by about 0.15): at 0.1 the KL term collapsed the
                // posterior to the prior (0.04 nats after 25k samples, no adaptation), at
                // 0.001 it keeps about 17 nats and the agent adapts (docs/trmrl.md).
                cfg.kl_lambda = 0.001;
                // Algorithm 1's prior latents and whole-history contexts barely adapt here
                // (seed 0, 60k samples, training tasks: -15.1 after adaptation against -15.6
                // with z = 0); planning at posterior latents from contexts of the task's last
                // visit (its 20 + 40 steps) matches what the agent sees at test time: -10.0 and
                // -9.2 on the test goals (seeds 0, 1) against -17.4 and -16.7 (docs/trmrl.md).
                cfg.planning_latent = PlanningLatent::Posterior;
                cfg.context_window = cfg.meta.prior_steps + cfg.meta.posterior_steps;
            }
        }
        Ok(cfg)
    }

    /// Rows per task of a planning batch that keep their real transition (`real_ratio`).
    pub fn real_rows(&self) -> usize {
        (self.real_ratio * self.batch_size as f32).round() as usize
    }

    /// Tasks of a planning meta-batch of `tasks` that plan at prior latents (`prior_share`).
    pub fn prior_tasks(&self, tasks: usize) -> usize {
        prior_tasks(self.prior_share, tasks)
    }

    /// `trmrl` or `trmrl-ls`.
    pub fn algo(&self) -> &'static str {
        match self.model_loss {
            ModelLoss::Tr => "trmrl",
            ModelLoss::Ls => "trmrl-ls",
        }
    }

    pub fn validate(&self) -> Result<(), String> {
        self.sac.validate()?;
        let positive = [
            ("latent", self.latent),
            ("batch_size", self.batch_size),
            ("context_batch", self.context_batch),
            ("meta_batch", self.meta_batch),
        ];
        for (name, v) in positive {
            if v == 0 {
                return Err(format!("{name} must be positive"));
            }
        }
        if self.encoder_hidden.contains(&0) || self.model.hidden.contains(&0) {
            return Err("encoder_hidden and model.hidden must list positive widths".into());
        }
        for (name, lr) in [("encoder_lr", self.encoder_lr), ("model_lr", self.model_lr)] {
            if !(lr > 0.0 && lr.is_finite()) {
                return Err(format!("{name} must be positive, got {lr}"));
            }
        }
        if !(0.0..=1.0).contains(&self.real_ratio) {
            return Err(format!(
                "real_ratio must lie in [0, 1] (the part of each planning batch kept real), got {}",
                self.real_ratio
            ));
        }
        if self.real_ratio > 0.0 && self.planning_latent == PlanningLatent::Prior {
            // A real row is one task's transition; a latent drawn from the prior for it would
            // teach the critic that the latent does not matter.
            return Err(
                "real_ratio > 0 needs planning_latent = \"posterior\" (real rows must carry their task's latent)"
                    .into(),
            );
        }
        if !(0.0..=1.0).contains(&self.prior_share) {
            return Err(format!(
                "prior_share must lie in [0, 1] (the part of each planning meta-batch's tasks at prior latents), got {}",
                self.prior_share
            ));
        }
        if self.prior_share > 0.0 && self.planning_latent == PlanningLatent::Prior {
            // Prior planning has every row at the prior already. Real rows are allowed beside
            // a prior share: a prior task's real row pairs a transition with a latent that does
            // not name its task, which is the task-blind problem `sac-multitask` learns, the
            // one the meta-test's first episode faces.
            return Err("prior_share > 0 needs planning_latent = \"posterior\"".into());
        }
        if self.prior_share > 0.0 && self.prior_tasks(self.meta_batch) == 0 {
            return Err(format!(
                "prior_share = {} is less than one of meta_batch = {} tasks, so no task would plan at the prior; use at least {}",
                self.prior_share,
                self.meta_batch,
                0.5 / self.meta_batch as f32
            ));
        }
        if !(self.kl_lambda >= 0.0 && self.perturb_std >= 0.0 && self.model.delta_scale > 0.0) {
            return Err("kl_lambda and perturb_std must be >= 0, model.delta_scale > 0".into());
        }
        Ok(())
    }
}

/// Stream of the model step's noise generator under `overlap_model_step` (seeded afresh at
/// every gradient step from the replay sampler, so it needs no checkpoint of its own).
const MODEL_NOISE_STREAM: u64 = 0x0de1_5eed;

/// What the planning updates change: the SAC networks (and the shapes they need).
struct Planner<'a> {
    sac: &'a mut LatentSac,
    obs_dim: usize,
    act_dim: usize,
    device: &'a Device,
}

/// What the model step changes: encoder, model and their optimizers.
struct ModelLearner<'a> {
    encoder: &'a mut ContextEncoder,
    model: &'a mut LatentModel,
    encoder_opt: &'a mut Adam,
    model_opt: &'a mut Adam,
    obs_dim: usize,
    device: &'a Device,
}

/// Lines 13-14: `planning_updates` SAC updates on one-step model predictions for prior
/// latents (or posterior ones given `context`) and perturbed replayed states with replayed
/// actions (or the policy's, [`PlanningActions`]). Returns the last update's
/// `(J_Q, J_V, J_pi)`.
///
/// `planner` holds the SAC networks it trains; `encoder` and `model` are read only (frozen
/// copies), so a model step may change the originals meanwhile.
/// The `n x d` planning latents (line 13): `z ~ N(0, I)` per row without a context (Algorithm
/// 1); with one, a draw from each task's posterior repeated over its block of rows
/// (task-major, as the batch), except the first `prior_tasks` blocks, which draw from the
/// prior (`prior_share`), after the posterior's draws so that a share of 0 keeps every
/// number.
fn planning_latents(
    encoder: &ContextEncoder,
    context: Option<(&Batch, usize)>,
    n: usize,
    cfg: &TrmrlConfig,
    rng: &mut Rng,
    device: &Device,
) -> Tensor<2> {
    let d = cfg.latent;
    let Some((ctx, tasks)) = context else {
        return matrix(rng.normals(n * d), n, d, device);
    };
    let post = encoder.posterior(ctx.context(device), tasks);
    let z = Posterior::repeat_rows(post.sample(rng), n / tasks).detach();
    with_prior_rows(z, cfg.prior_tasks(tasks) * (n / tasks), rng, device)
}

fn plan(
    planner: &mut Planner<'_>,
    encoder: &ContextEncoder,
    model: &LatentModel,
    batch: &Batch,
    context: Option<(&Batch, usize)>,
    cfg: &TrmrlConfig,
    rng: &mut Rng,
) -> [f32; 3] {
    let Planner {
        sac,
        obs_dim,
        act_dim,
        device,
    } = planner;
    let device: &Device = device;
    let n = batch.len;
    let (o, m) = (*obs_dim, *act_dim);
    let noise = cfg.perturb_std;
    // Rows whose transition stays real (`real_ratio`): the first ones of each task's block
    // (the batch is task-major, `batch_size` rows per task). The noise is drawn for every
    // row, so that `real_ratio = 0` keeps Algorithm 1's numbers exactly.
    let k_real = cfg.real_rows();
    let real = |row: usize| row % cfg.batch_size < k_real;
    let obs: Vec<f32> = (batch.obs.iter().enumerate())
        .map(|(j, s)| {
            let e = noise * rng.normal();
            if real(j / o) { *s } else { s + e }
        })
        .collect();
    let s = matrix(obs, n, o, device);
    let replayed = match cfg.planning_actions {
        PlanningActions::Replay => {
            let act: Vec<f32> = (batch.act.iter().enumerate())
                .map(|(j, a)| {
                    let e = noise * rng.normal();
                    if real(j / m) {
                        *a
                    } else {
                        (a + e).clamp(-1.0, 1.0)
                    }
                })
                .collect();
            Some(matrix(act, n, m, device))
        }
        PlanningActions::Policy => None,
    };
    let z = planning_latents(encoder, context, n, cfg, rng, device);
    let a = replayed.unwrap_or_else(|| {
        let policy = frozen_copy(&sac.policy);
        let x = LatentSac::input(s.clone(), z.clone());
        let a = policy.sample(x, rng).action.detach();
        if k_real == 0 {
            return a;
        }
        matrix(with_real_rows(to_vec(a), &batch.act, m, real), n, m, device)
    });
    let pred = model.predict(s.clone(), a.clone(), z.clone());
    let eps = || matrix(rng.normals(n * o), n, o, device);
    let s_next = pred.next_state(eps, model.delta_scale).detach();
    let (reward, s_next, terminal) = if k_real == 0 {
        (pred.reward.detach(), s_next, Tensor::zeros([n, 1], device))
    } else {
        let done: Vec<f32> = (0..n)
            .map(|i| if real(i) { batch.terminal[i] } else { 0.0 })
            .collect();
        (
            matrix(
                with_real_rows(to_vec(pred.reward), &batch.rew, 1, real),
                n,
                1,
                device,
            ),
            matrix(
                with_real_rows(to_vec(s_next), &batch.next_obs, o, real),
                n,
                o,
                device,
            ),
            matrix(done, n, 1, device),
        )
    };
    let y = sac.bellman_target(reward, LatentSac::input(s_next, z.clone()), terminal, rng);
    let st = sac.update(LatentSac::input(s, z), a, y, rng);
    [st.q_loss, st.v_loss, st.policy_loss]
}

/// `model` (`[n, w]`, row-major) with the rows that `real` picks replaced by `data`'s.
fn with_real_rows(
    mut model: Vec<f32>,
    data: &[f32],
    w: usize,
    real: impl Fn(usize) -> bool,
) -> Vec<f32> {
    for (i, row) in model.chunks_mut(w).enumerate() {
        if real(i) {
            row.copy_from_slice(&data[i * w..(i + 1) * w]);
        }
    }
    model
}

/// Lines 15-16: one Adam step of encoder and model on the TR (or LS) loss plus
/// `kl_lambda` KL. `context` and `batch` are task-major over the same `tasks` tasks.
/// Returns `(model loss, mean KL)`.
///
/// `v_target` is the `V'` the TR loss reads (frozen; the LS loss ignores it).
fn model_step(
    learner: &mut ModelLearner<'_>,
    v_target: &ValueNet,
    context: &Batch,
    batch: &Batch,
    tasks: usize,
    cfg: &TrmrlConfig,
    rng: &mut Rng,
) -> (f32, f32) {
    let ModelLearner {
        encoder,
        model,
        encoder_opt,
        model_opt,
        obs_dim,
        device: dev,
    } = learner;
    let dev: &Device = dev;
    let n = batch.len / tasks;
    let post = encoder.posterior(context.context(dev), tasks);
    let z = Posterior::repeat_rows(post.sample(rng), n);
    let b = batch.to_tensors(dev);
    let pred = model.predict(b.obs.clone(), b.act.clone(), z.clone());
    let loss = match cfg.model_loss {
        ModelLoss::Tr => {
            let (c, g) = (cfg.sac.reward_scale, cfg.sac.gamma);
            let zbar = z.detach();
            let o = *obs_dim;
            let eps = || matrix(rng.normals(batch.len * o), batch.len, o, dev);
            let s_model = pred.next_state(eps, model.delta_scale);
            let not_done = b.terminal.clone().neg().add_scalar(1.0);
            // V' is a frozen copy: gradients pass through its input to the model, and none
            // is computed for its own parameters.
            let v_real = v_target
                .forward(LatentSac::input(b.next_obs.clone(), zbar.clone()))
                .detach();
            let v_model = v_target.forward(LatentSac::input(s_model, zbar));
            let err = (b.rew.clone() - pred.reward.clone()).mul_scalar(c)
                + (not_done * (v_real - v_model)).mul_scalar(g);
            err.square().mean()
        }
        ModelLoss::Ls => pred
            .fit_error(b.next_obs.clone(), b.rew.clone(), model.delta_scale)
            .mean(),
    };
    let kl = post.kl().mean();
    let total = loss.clone() + kl.clone().mul_scalar(cfg.kl_lambda);
    let (l, k) = (scalar(loss), scalar(kl));
    let mut grads = total.backward();
    **model = model_opt.step(model.clone(), &mut grads);
    **encoder = encoder_opt.step(encoder.clone(), &mut grads);
    (l, k)
}

/// The networks and optimizers of TRMRL.
pub struct TrmrlAgent {
    pub encoder: ContextEncoder,
    pub model: LatentModel,
    pub sac: LatentSac,
    encoder_opt: Adam,
    model_opt: Adam,
    obs_dim: usize,
    act_dim: usize,
    device: Device,
}

impl TrmrlAgent {
    /// Networks from generator stream 0 of `seed`.
    pub fn new(
        obs_dim: usize,
        act_dim: usize,
        cfg: &TrmrlConfig,
        seed: u64,
        device: &Device,
    ) -> Self {
        let mut init = Rng::new(seed, 0);
        let d = cfg.latent;
        let encoder = EncoderConfig::new(2 * obs_dim + act_dim + 1, &cfg.encoder_hidden, d)
            .init(&mut init, device);
        let model = cfg.model.init(obs_dim, act_dim, d, &mut init, device);
        let sac = LatentSac::new(obs_dim, act_dim, d, cfg.sac.clone(), &mut init, device);
        let adam = |lr| {
            AdamConfig {
                clip_norm: cfg.sac.clip_norm,
                ..AdamConfig::new(lr)
            }
            .init()
        };
        Self {
            encoder,
            model,
            sac,
            encoder_opt: adam(cfg.encoder_lr),
            model_opt: adam(cfg.model_lr),
            obs_dim,
            act_dim,
            device: device.clone(),
        }
    }

    /// The model step's networks and the planner's, borrowed apart so that the two can run on
    /// two threads.
    fn parts(&mut self) -> (ModelLearner<'_>, Planner<'_>) {
        (
            ModelLearner {
                encoder: &mut self.encoder,
                model: &mut self.model,
                encoder_opt: &mut self.encoder_opt,
                model_opt: &mut self.model_opt,
                obs_dim: self.obs_dim,
                device: &self.device,
            },
            Planner {
                sac: &mut self.sac,
                obs_dim: self.obs_dim,
                act_dim: self.act_dim,
                device: &self.device,
            },
        )
    }

    /// One gradient step of Algorithm 1's training stage on the per-task buffers: the planning
    /// updates, each on its own meta-batch, then the model step on a fresh meta-batch (context
    /// and `D'` from the same tasks). Returns `[J_Q, J_V, J_pi, model loss, KL]`, the SAC
    /// values from the last planning update.
    ///
    /// Every replay row is drawn first, in the order of the serial step, so `sample_rng` moves
    /// the same way whether or not `overlap_model_step` runs the model step on a second thread.
    pub fn train_step(
        &mut self,
        buffers: &TaskBuffers,
        cfg: &TrmrlConfig,
        sample_rng: &mut Rng,
        noise: &mut Rng,
    ) -> [f32; 5] {
        let meta_batch = |rng: &mut Rng| -> Vec<usize> {
            (0..cfg.meta_batch)
                .map(|_| rng.index(buffers.len()))
                .collect()
        };
        let planning: Vec<(Batch, Option<Batch>, usize)> = (0..cfg.planning_updates)
            .map(|_| {
                let tasks = meta_batch(sample_rng);
                let batch = buffers.sample_tasks(&tasks, cfg.batch_size, sample_rng);
                let context = match cfg.planning_latent {
                    PlanningLatent::Prior => None,
                    PlanningLatent::Posterior => Some(buffers.sample_tasks_recent(
                        &tasks,
                        cfg.context_batch,
                        cfg.context_window,
                        sample_rng,
                    )),
                };
                (batch, context, tasks.len())
            })
            .collect();
        let tasks = meta_batch(sample_rng);
        let context =
            buffers.sample_tasks_recent(&tasks, cfg.context_batch, cfg.context_window, sample_rng);
        let batch = buffers.sample_tasks(&tasks, cfg.batch_size, sample_rng);
        // The planner reads frozen copies of encoder and model from before the model step
        // (the serial order); overlapped, the model step reads V' from before the planning.
        let (encoder, model) = (frozen_copy(&self.encoder), frozen_copy(&self.model));
        let plan_all = |planner: &mut Planner<'_>, noise: &mut Rng| {
            let mut sac = [0.0; 3];
            for (b, c, t) in &planning {
                let c = c.as_ref().map(|c| (c, *t));
                sac = plan(planner, &encoder, &model, b, c, cfg, noise);
            }
            sac
        };
        let (sac, (model_loss, kl)) = if cfg.overlap_model_step {
            let v_target = frozen_copy(&self.sac.v_target);
            let mut model_noise = Rng::new(sample_rng.next_u64(), MODEL_NOISE_STREAM);
            let (mut learner, mut planner) = self.parts();
            std::thread::scope(|sc| {
                let learn = sc.spawn(|| {
                    model_step(
                        &mut learner,
                        &v_target,
                        &context,
                        &batch,
                        tasks.len(),
                        cfg,
                        &mut model_noise,
                    )
                });
                let sac = plan_all(&mut planner, noise);
                (sac, learn.join().expect("model-step thread panicked"))
            })
        } else {
            let (mut learner, mut planner) = self.parts();
            let sac = plan_all(&mut planner, noise);
            let v_target = &planner.sac.v_target;
            let step = model_step(
                &mut learner,
                v_target,
                &context,
                &batch,
                tasks.len(),
                cfg,
                noise,
            );
            (sac, step)
        };
        [sac[0], sac[1], sac[2], model_loss, kl]
    }

    pub fn save(&self, ck: &mut Checkpoint) {
        ck.put_module("encoder", &self.encoder);
        ck.put_module("model", &self.model);
        ck.put_bytes("encoder_opt", self.encoder_opt.to_bytes());
        ck.put_bytes("model_opt", self.model_opt.to_bytes());
        self.sac.save(ck, "sac/");
    }

    pub fn load(&mut self, ck: &Checkpoint) -> Result<(), CheckpointError> {
        self.encoder = ck.load_module("encoder", self.encoder.clone())?;
        self.model = ck.load_module("model", self.model.clone())?;
        let enc = std::mem::replace(&mut self.encoder_opt, AdamConfig::new(1.0).init());
        self.encoder_opt = load_opt(ck, "encoder_opt", enc)?;
        let model = std::mem::replace(&mut self.model_opt, AdamConfig::new(1.0).init());
        self.model_opt = load_opt(ck, "model_opt", model)?;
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

impl LatentPolicy for TrmrlAgent {
    fn latent_dim(&self) -> usize {
        self.sac.latent
    }

    fn posterior(&self, context: &Transitions) -> (Vec<f32>, Vec<f32>) {
        encoder_posterior(&self.encoder, context, &self.device)
    }

    fn act(&self, obs: &[f32], z: &[f32], deterministic: bool, rng: &mut Rng, out: &mut [f32]) {
        self.sac.act(obs, z, deterministic, rng, out);
    }

    fn has_model(&self) -> bool {
        true
    }

    /// The model's mean prediction `s + f_theta(s, a, z)`, `R_theta(s, a, z)`.
    fn predict(&self, obs: &[f32], act: &[f32], z: &[f32]) -> Option<(Vec<f32>, Vec<f32>)> {
        let n = obs.len() / self.obs_dim;
        let dev = &self.device;
        let model = frozen_copy(&self.model);
        let pred = model.predict(
            matrix(obs.to_vec(), n, self.obs_dim, dev),
            matrix(act.to_vec(), n, self.act_dim, dev),
            repeat_row(z, n, dev),
        );
        Some((to_vec(pred.next_mean), to_vec(pred.reward)))
    }

    /// `c r + g V'(s', z)` and `c R_theta + g V'(s + f_theta, z)` (the model's mean next state).
    fn bellman_targets(
        &self,
        obs: &[f32],
        act: &[f32],
        rew: &[f32],
        next_obs: &[f32],
        z: &[f32],
    ) -> Option<(Vec<f32>, Vec<f32>)> {
        let n = obs.len() / self.obs_dim;
        let dev = &self.device;
        let zs = repeat_row(z, n, dev);
        let model = frozen_copy(&self.model);
        let pred = model.predict(
            matrix(obs.to_vec(), n, self.obs_dim, dev),
            matrix(act.to_vec(), n, self.act_dim, dev),
            zs.clone(),
        );
        let (c, g) = (self.sac.cfg.reward_scale, self.sac.cfg.gamma);
        let v = |s: Tensor<2>| {
            self.sac
                .target_value(LatentSac::input(s, zs.clone()))
                .mul_scalar(g)
        };
        let real = matrix(rew.to_vec(), n, 1, dev).mul_scalar(c)
            + v(matrix(next_obs.to_vec(), n, self.obs_dim, dev));
        let predicted = pred.reward.mul_scalar(c) + v(pred.next_mean);
        Some((to_vec(real), to_vec(predicted)))
    }

    fn critic_targets(
        &self,
        obs: &[f32],
        act: &[f32],
        rew: &[f32],
        next_obs: &[f32],
        z: &[f32],
    ) -> Option<(Vec<f32>, Vec<f32>)> {
        Some(self.sac.critic_view(obs, act, rew, next_obs, z))
    }
}

/// A TRMRL training run: [`MetaRun`] plus the agent and its noise generator.
pub struct Trmrl {
    pub cfg: TrmrlConfig,
    pub run: MetaRun,
    pub agent: TrmrlAgent,
    /// Planning and model-step noise (stream 1).
    noise: Rng,
}

#[derive(Serialize, Deserialize)]
struct TrmrlState {
    noise: RngState,
}

const LOSSES: [&str; 6] = [
    "q_loss",
    "v_loss",
    "policy_loss",
    "model_loss",
    "kl",
    "alpha",
];

impl Trmrl {
    pub fn new(family: &dyn TaskFamily, cfg: TrmrlConfig, device: &Device) -> Result<Self, String> {
        cfg.validate()?;
        cfg.meta.require_initial_steps()?;
        cfg.meta.check_family(family)?;
        let run = MetaRun::new(family, cfg.meta.clone(), cfg.seed)?;
        let agent = TrmrlAgent::new(run.spec.obs_dim, run.spec.act_dim, &cfg, cfg.seed, device);
        Ok(Self {
            noise: Rng::new(cfg.seed, 1),
            cfg,
            run,
            agent,
        })
    }

    /// One gradient step (planning, then the model step). Returns the five loss values and
    /// the temperature after the step.
    pub fn grad_step(&mut self) -> Result<[f32; 6], NonFinite> {
        let [q, v, pi, model, kl] = self.agent.train_step(
            &self.run.buffers,
            &self.cfg,
            &mut self.run.sample_rng,
            &mut self.noise,
        );
        let values = [q, v, pi, model, kl, self.agent.sac.alpha()];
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

impl MetaTrainer for Trmrl {
    fn algo(&self) -> &'static str {
        self.cfg.algo()
    }

    fn loss_names(&self) -> &'static [&'static str] {
        &LOSSES
    }

    fn iteration(&mut self) -> Result<IterationLog, TrainError> {
        let train_return = self.run.collect_for_iteration(&self.agent)?;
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
        ck.put_json(
            "trmrl",
            &TrmrlState {
                noise: self.noise.state(),
            },
        );
        ck
    }

    fn restore(&mut self, ck: &Checkpoint) -> Result<(), CheckpointError> {
        self.run.load(ck)?;
        self.agent.load(ck)?;
        let st: TrmrlState = ck.json("trmrl")?;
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
    use trmrl_envs::point::PointFamily;
    use trmrl_nn::device::default_device;
    use trmrl_nn::tensor::flat_params;

    /// A few-second point configuration: 4 training tasks, 2 test tasks, tiny networks, and
    /// Algorithm 1's planning (prior latents, whole-history contexts: the walker default).
    fn tiny(model_loss: ModelLoss, gaussian: bool) -> TrmrlConfig {
        let mut cfg = TrmrlConfig::preset("cpu", "point").unwrap();
        cfg.planning_latent = PlanningLatent::Prior;
        cfg.context_window = 0;
        cfg.model_loss = model_loss;
        cfg.model.gaussian = gaussian;
        cfg.seed = 3;
        cfg.latent = 3;
        cfg.encoder_hidden = vec![16];
        cfg.model.hidden = vec![16];
        cfg.sac.hidden = vec![16];
        cfg.batch_size = 16;
        cfg.context_batch = 8;
        cfg.meta_batch = 2;
        cfg.grad_steps_per_iter = 3;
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

    fn trainer(cfg: TrmrlConfig) -> Trmrl {
        Trmrl::new(&PointFamily::default(), cfg, &default_device()).unwrap()
    }

    /// Every sample is counted once: 4 tasks x 20 initial steps, then 2 tasks x 40 per
    /// iteration; evaluations come on schedule and hold every test task's episodes.
    #[test]
    fn iterations_count_samples_and_evaluate_on_schedule() {
        for (loss, gaussian) in [
            (ModelLoss::Tr, false),
            (ModelLoss::Ls, false),
            (ModelLoss::Tr, true),
            (ModelLoss::Ls, true),
        ] {
            let mut t = trainer(tiny(loss, gaussian));
            let first = t.iteration().unwrap();
            assert_eq!(first.env_steps, 80 + 80);
            assert!(first.test.is_none());
            let second = t.iteration().unwrap();
            assert_eq!(second.env_steps, 240);
            assert_eq!(second.grad_steps, 6);
            let test = second.test.clone().expect("evaluation at iteration 2");
            assert_eq!(test.returns.len(), 2);
            assert!(test.returns.iter().all(|r| r.len() == 2));
            assert!(
                second.losses.iter().all(|l| l.is_finite()),
                "{loss:?} {gaussian}: {second:?}"
            );
            // The budget (260) is crossed by the third iteration, which ends with an evaluation.
            let third = t.iteration().unwrap();
            assert!(t.done());
            assert!(third.test.is_some());
            assert_eq!(t.run.buffers.total() as u64, t.run.env_steps);
        }
    }

    /// Each planning option trains (finite losses, every sample counted) and changes what is
    /// learned: the policies after one iteration differ from the Algorithm 1 defaults'.
    #[test]
    fn planning_options_train_and_matter() {
        let policy_after = |latent, actions, window| {
            let mut cfg = tiny(ModelLoss::Tr, false);
            cfg.planning_latent = latent;
            cfg.planning_actions = actions;
            cfg.context_window = window;
            let mut t = trainer(cfg);
            let log = t.iteration().unwrap();
            assert_eq!(log.env_steps, 160);
            assert!(log.losses.iter().all(|l| l.is_finite()), "{log:?}");
            flat_params(&t.agent.sac.policy)
        };
        use PlanningActions::{Policy, Replay};
        use PlanningLatent::{Posterior, Prior};
        let base = policy_after(Prior, Replay, 0);
        assert_eq!(base, policy_after(Prior, Replay, 0), "reproducible");
        // A window as long as the data seen is the whole history.
        assert_eq!(base, policy_after(Prior, Replay, 1000));
        for (latent, actions, window) in [
            (Posterior, Replay, 0),
            (Prior, Policy, 0),
            (Posterior, Replay, 20),
            (Posterior, Policy, 20),
        ] {
            assert_ne!(
                base,
                policy_after(latent, actions, window),
                "{latent:?} {actions:?} {window}"
            );
        }
    }

    /// Which network a planning-update test takes from another agent.
    #[derive(Clone, Copy)]
    enum Swap {
        Model,
        Encoder,
    }

    /// The critics after one planning update on 2 tasks, with the model or the encoder taken
    /// from a fresh agent of `other_seed` (the run's own networks where it is `cfg.seed`), at
    /// prior latents or, `with_context`, at the tasks' posteriors.
    fn critics_after_planning(
        cfg: &TrmrlConfig,
        swap: Swap,
        other_seed: u64,
        with_context: bool,
    ) -> Vec<f32> {
        let mut t = trainer(cfg.clone());
        t.run.collect_initial(&t.agent).unwrap();
        let (o, m) = (t.run.spec.obs_dim, t.run.spec.act_dim);
        let other = TrmrlAgent::new(o, m, cfg, other_seed, &default_device());
        let mut encoder = frozen_copy(&t.agent.encoder);
        let mut model = frozen_copy(&t.agent.model);
        if other_seed != cfg.seed {
            match swap {
                Swap::Model => model = other.model,
                Swap::Encoder => encoder = other.encoder,
            }
        }
        let tasks = t.run.meta_batch(2);
        let rng = &mut t.run.sample_rng;
        let batch = t.run.buffers.sample_tasks(&tasks, cfg.batch_size, rng);
        let context = with_context
            .then(|| (t.run.buffers).sample_tasks_recent(&tasks, cfg.context_batch, 0, rng));
        let (_, mut planner) = t.agent.parts();
        let context = context.as_ref().map(|c| (c, tasks.len()));
        let losses = plan(
            &mut planner,
            &encoder,
            &model,
            &batch,
            context,
            cfg,
            &mut t.noise,
        );
        assert!(losses.iter().all(|l| l.is_finite()));
        flat_params(&t.agent.sac.q)
    }

    /// With every planning row real (`real_ratio = 1`) the planner never reads the model: a
    /// planning update gives the same critics whatever the model's weights, and with
    /// `real_ratio = 0` it does not. A ratio outside `[0, 1]` is refused.
    #[test]
    fn real_rows_replace_the_model_in_planning() {
        let critics_after = |ratio: f32, model_seed: u64| {
            let mut cfg = tiny(ModelLoss::Tr, false);
            cfg.real_ratio = ratio;
            cfg.planning_latent = PlanningLatent::Posterior;
            critics_after_planning(&cfg, Swap::Model, model_seed, false)
        };
        let seed = tiny(ModelLoss::Tr, false).seed;
        assert_eq!(critics_after(1.0, seed), critics_after(1.0, seed + 7));
        assert_ne!(critics_after(0.0, seed), critics_after(0.0, seed + 7));
        assert_ne!(critics_after(0.5, seed), critics_after(0.5, seed + 7));
        let mut cfg = tiny(ModelLoss::Tr, false);
        cfg.planning_latent = PlanningLatent::Posterior;
        cfg.real_ratio = 1.5;
        assert!(cfg.validate().unwrap_err().contains("real_ratio"));
        // Real rows at prior latents would carry another task's latent.
        cfg.real_ratio = 0.5;
        assert!(cfg.validate().is_ok());
        cfg.planning_latent = PlanningLatent::Prior;
        assert!(cfg.validate().unwrap_err().contains("posterior"));
    }

    /// With every planning task at the prior (`prior_share = 1`) the planner never reads the
    /// encoder: a planning update gives the same critics whatever the encoder's weights, and
    /// with a share of 0 or 1/2 it does not. Shares outside `[0, 1]`, and shares beside prior
    /// planning, are refused.
    #[test]
    fn prior_share_plans_some_tasks_at_the_prior() {
        let critics_after = |share: f32, encoder_seed: u64| {
            let mut cfg = tiny(ModelLoss::Tr, false);
            cfg.prior_share = share;
            cfg.planning_latent = PlanningLatent::Posterior;
            assert!(cfg.validate().is_ok());
            critics_after_planning(&cfg, Swap::Encoder, encoder_seed, true)
        };
        let seed = tiny(ModelLoss::Tr, false).seed;
        assert_eq!(critics_after(1.0, seed), critics_after(1.0, seed + 7));
        assert_ne!(critics_after(0.0, seed), critics_after(0.0, seed + 7));
        assert_ne!(critics_after(0.5, seed), critics_after(0.5, seed + 7));
        assert_ne!(critics_after(0.5, seed), critics_after(0.0, seed));

        // The rows themselves: with 2 tasks and a share of 1/2, the first task's block is the
        // prior's (the same whatever the encoder), the second is its posterior's draw, equal
        // to the one a share of 0 gives from the same generator state.
        let mut cfg = tiny(ModelLoss::Tr, false);
        cfg.planning_latent = PlanningLatent::Posterior;
        let mut t = trainer(cfg.clone());
        t.run.collect_initial(&t.agent).unwrap();
        let tasks = t.run.meta_batch(2);
        let rng = &mut t.run.sample_rng;
        let context = (t.run.buffers).sample_tasks_recent(&tasks, cfg.context_batch, 0, rng);
        let (o, m, dev) = (t.run.spec.obs_dim, t.run.spec.act_dim, default_device());
        let other = TrmrlAgent::new(o, m, &cfg, cfg.seed + 7, &dev).encoder;
        let rows = |encoder: &ContextEncoder, share: f32| {
            let mut c = cfg.clone();
            c.prior_share = share;
            let n = 2 * c.batch_size;
            let z = planning_latents(
                encoder,
                Some((&context, 2)),
                n,
                &c,
                &mut Rng::new(5, 1),
                &dev,
            );
            assert_eq!(z.dims(), [n, c.latent]);
            let v = to_vec(z);
            let half = v.len() / 2;
            (v[..half].to_vec(), v[half..].to_vec())
        };
        let own = &t.agent.encoder;
        let (prior_a, post_a) = rows(own, 0.5);
        let (prior_b, post_b) = rows(&other, 0.5);
        let (first_0, post_0) = rows(own, 0.0);
        assert_eq!(prior_a, prior_b);
        assert_ne!(post_a, post_b);
        assert_eq!(post_a, post_0);
        assert_ne!(prior_a, first_0);
        // At its default the key stays out of the run's config (older runs read the same), and a
        // share below one task of the meta-batch is refused.
        assert!(!serde_json::to_string(&cfg).unwrap().contains("prior_share"));
        let mut c = cfg.clone();
        c.prior_share = 0.5;
        assert!(
            serde_json::to_string(&c)
                .unwrap()
                .contains("\"prior_share\":0.5")
        );
        c.prior_share = 0.2;
        assert!(
            c.validate()
                .unwrap_err()
                .contains("less than one of meta_batch")
        );
        let mut cfg = tiny(ModelLoss::Tr, false);
        cfg.planning_latent = PlanningLatent::Posterior;
        cfg.prior_share = -0.1;
        assert!(cfg.validate().unwrap_err().contains("prior_share"));
        cfg.prior_share = 0.25;
        cfg.planning_latent = PlanningLatent::Prior;
        assert!(cfg.validate().unwrap_err().contains("posterior"));
    }

    /// Prior rows beside real rows: with every task at the prior and every row real the
    /// planner reads neither the encoder nor the model (the task-blind update on real data),
    /// while half of each keeps both in play. The two options validate together.
    #[test]
    fn prior_share_with_real_rows() {
        let critics_after = |share: f32, ratio: f32, swap: Swap, other: u64| {
            let mut cfg = tiny(ModelLoss::Tr, false);
            cfg.planning_latent = PlanningLatent::Posterior;
            cfg.prior_share = share;
            cfg.real_ratio = ratio;
            assert!(cfg.validate().is_ok());
            critics_after_planning(&cfg, swap, other, true)
        };
        let seed = tiny(ModelLoss::Tr, false).seed;
        for swap in [Swap::Encoder, Swap::Model] {
            assert_eq!(
                critics_after(1.0, 1.0, swap, seed),
                critics_after(1.0, 1.0, swap, seed + 7)
            );
            assert_ne!(
                critics_after(0.5, 0.5, swap, seed),
                critics_after(0.5, 0.5, swap, seed + 7)
            );
        }
        // The prior's latents change a real-row update: a share of 1/2 is not a share of 0.
        assert_ne!(
            critics_after(0.5, 1.0, Swap::Model, seed),
            critics_after(0.0, 1.0, Swap::Model, seed)
        );
    }

    /// The TR step moves the model and the encoder but never the target value net, which the
    /// loss only reads.
    #[test]
    fn model_step_trains_model_and_encoder_not_the_value() {
        let mut t = trainer(tiny(ModelLoss::Tr, false));
        t.run.collect_initial(&t.agent).unwrap();
        let v0 = flat_params(&t.agent.sac.v_target);
        let (m0, e0) = (flat_params(&t.agent.model), flat_params(&t.agent.encoder));
        let tasks = t.run.meta_batch(2);
        let ctx = t.run.buffers.sample_tasks(&tasks, 8, &mut t.run.sample_rng);
        let batch = t
            .run
            .buffers
            .sample_tasks(&tasks, 16, &mut t.run.sample_rng);
        let cfg = t.cfg.clone();
        let (mut learner, planner) = t.agent.parts();
        let v_target = &planner.sac.v_target;
        let (loss, kl) = model_step(&mut learner, v_target, &ctx, &batch, 2, &cfg, &mut t.noise);
        assert!(loss.is_finite() && kl >= 0.0);
        assert_eq!(flat_params(&t.agent.sac.v_target), v0);
        assert_ne!(flat_params(&t.agent.model), m0);
        assert_ne!(flat_params(&t.agent.encoder), e0);
    }

    /// Saving after one iteration and continuing in a fresh trainer gives the same logs and
    /// networks as never stopping.
    /// For Algorithm 1's planning, for the point preset's options and for a target from the
    /// critics (whose `Q'` the checkpoint must hold).
    #[test]
    fn resume_gives_the_same_run() {
        let mut point = tiny(ModelLoss::Tr, false);
        point.planning_latent = PlanningLatent::Posterior;
        point.context_window = 40;
        let mut critics = point.clone();
        critics.sac.bootstrap = crate::latent_sac::Bootstrap::Critics;
        for cfg in [tiny(ModelLoss::Tr, false), point, critics] {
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
                flat_params(&whole.agent.sac.policy),
                flat_params(&resumed.agent.sac.policy)
            );
            assert_eq!(
                flat_params(&whole.agent.encoder),
                flat_params(&resumed.agent.encoder)
            );
        }
    }

    /// The point criterion: after 60k samples (point preset, seed 0) the adapted third episode
    /// beats the same agent with `z = 0` by more than 3 on the held-out goals, and -15 (a
    /// random policy scores about -21, staying at the origin -20). About 5
    /// minutes on a quiet core: `cargo test -p trmrl-agents -- --ignored point_adapts`.
    #[test]
    #[ignore = "learning run, minutes"]
    fn point_adapts_above_zero_latent_and_random() {
        let mut cfg = TrmrlConfig::preset("cpu", "point").unwrap();
        cfg.meta.budget = 60_000;
        let mut t = trainer(cfg);
        while !t.done() {
            t.iteration().unwrap();
        }
        let tasks = t.run.tasks.test.clone();
        let mut report = |source| {
            crate::meta::evaluate(t.run.env.as_mut(), &tasks, &t.agent, 3, source, 1).unwrap()
        };
        let (adapted, _) =
            report(crate::meta::LatentSource::Adaptive { prior_episodes: 1 }).episode_stats(2);
        let (zero, _) = report(crate::meta::LatentSource::Zero).episode_stats(2);
        assert!(adapted > zero + 3.0, "adapted {adapted} vs z = 0 {zero}");
        assert!(adapted > -15.0, "adapted {adapted}");
    }

    /// With `overlap_model_step` the planner's numbers are the serial step's exactly (it reads
    /// encoder and model from before the model step either way, and the same noise); the model
    /// step still trains, differs from the serial one (older `V'`, its own noise) and repeats
    /// exactly with the same seed.
    #[test]
    fn overlapped_model_step_keeps_the_planner_and_repeats() {
        let cfg = tiny(ModelLoss::Tr, false);
        let step = |overlap: bool| {
            let mut cfg = cfg.clone();
            cfg.overlap_model_step = overlap;
            let mut t = trainer(cfg.clone());
            t.run.collect_initial(&t.agent).unwrap();
            let m0 = flat_params(&t.agent.model);
            let out: Vec<[f32; 5]> = (0..3)
                .map(|_| {
                    t.agent
                        .train_step(&t.run.buffers, &cfg, &mut t.run.sample_rng, &mut t.noise)
                })
                .collect();
            assert_ne!(flat_params(&t.agent.model), m0, "the model step trains");
            let sac = [
                flat_params(&t.agent.sac.policy),
                flat_params(&t.agent.sac.q),
                flat_params(&t.agent.sac.v),
            ];
            (out, sac, flat_params(&t.agent.model))
        };
        let (serial, serial_sac, serial_model) = step(false);
        let (overlap, overlap_sac, overlap_model) = step(true);
        // First step: the planner's losses agree exactly, the model step's differ.
        assert_eq!(serial[0][..3], overlap[0][..3]);
        assert_ne!(serial[0][3], overlap[0][3]);
        // Later planning reads the model each variant trained, so only the first step's SAC
        // numbers must agree; both variants learn and stay finite.
        assert_ne!(serial_model, overlap_model);
        assert!(overlap.iter().flatten().all(|v| v.is_finite()));
        assert!(overlap_sac.iter().flatten().all(|v| v.is_finite()));
        assert_eq!(serial_sac.len(), overlap_sac.len());
        let (again, again_sac, again_model) = step(true);
        assert_eq!(overlap, again);
        assert_eq!(overlap_sac, again_sac);
        assert_eq!(overlap_model, again_model);
    }

    #[test]
    fn bad_settings_are_refused_with_the_key_named() {
        let mut cfg = tiny(ModelLoss::Tr, false);
        cfg.meta.prior_steps = 30;
        let err = Trmrl::new(&PointFamily::default(), cfg, &default_device())
            .err()
            .unwrap();
        assert!(err.contains("meta.prior_steps"), "{err}");
        let mut cfg = tiny(ModelLoss::Tr, false);
        cfg.meta_batch = 0;
        assert!(cfg.validate().unwrap_err().contains("meta_batch"));
        assert!(
            TrmrlConfig::preset("fast", "walker")
                .unwrap_err()
                .contains("walker, cpu, paper")
        );
        assert!(
            TrmrlConfig::preset("walker", "point")
                .unwrap_err()
                .contains("--preset cpu")
        );
    }
}
