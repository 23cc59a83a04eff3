//! What every meta-RL agent here shares: the task split, per-task replay buffers, the sample
//! accounting, data collection with a latent that is updated after each episode, the meta-test
//! protocol on held-out tasks, the per-iteration log, and the checkpointed run state.
//!
//! Meta-test protocol (DESIGN.md section 4): for each held-out task, the first episode runs with
//! `z` from the prior; after each episode the posterior is computed from everything seen so far
//! on that task and a new `z` is sampled from it; every episode's return is recorded. The
//! learning curve plots the mean over test tasks of the *last* episode's return (after
//! adaptation) against the environment samples collected in training so far; the first
//! episode's mean (no information about the task yet) is logged beside it. Test episodes use
//! the policy's mode `tanh(mu)`; test samples are never counted as training samples.

use serde::{Deserialize, Serialize};
use trmrl_envs::oracle::ParamNormalizer;
use trmrl_envs::{Env, EnvSpec, Task, TaskFamily, TaskSet, Transitions};
use trmrl_nn::checkpoint::{Checkpoint, CheckpointError};
use trmrl_nn::replay::TaskBuffers;
use trmrl_nn::rng::{Rng, RngState};

use crate::eval::{eval_seed, to_env_action};

/// Tasks, sample budget, data collection, evaluation and checkpoint settings (the `[meta]`
/// table of a run's configuration). Step counts are environment steps and must be whole
/// episodes.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MetaConfig {
    /// Task family: `point`, `pendulum` or `walker`.
    pub env: String,
    /// Training tasks (walker: 120).
    pub n_train: usize,
    /// Held-out test tasks (walker: 30).
    pub n_test: usize,
    /// Seed of the task split (independent of the run seed, so that seeds share tasks).
    pub task_seed: u64,
    /// Stop once this many training environment samples have been collected.
    pub budget: u64,
    /// Steps collected on every training task before training, `z` from the prior.
    pub initial_steps: usize,
    /// Training tasks visited per iteration (with replacement).
    pub tasks_per_iter: usize,
    /// Steps per visited task with `z` drawn from the prior (fresh each episode).
    pub prior_steps: usize,
    /// Steps per visited task after the prior ones, `z` from the posterior.
    pub posterior_steps: usize,
    /// Replay capacity per training task, in transitions.
    pub buffer_capacity: usize,
    /// Refuse configurations whose full replay buffers would exceed this many GiB.
    pub max_buffer_gib: f64,
    /// Evaluate on the test tasks every this many iterations (and after the last); 0: never.
    pub eval_every: u64,
    /// Episodes per test task (the first from the prior).
    pub eval_episodes: usize,
    /// Write a checkpoint every this many iterations (and after the last); 0: never.
    pub checkpoint_every: u64,
}

impl Default for MetaConfig {
    fn default() -> Self {
        Self::for_env("walker")
    }
}

impl MetaConfig {
    /// The authors' walker protocol; the same shape, scaled to the episode length, for the
    /// small families.
    pub fn for_env(env: &str) -> Self {
        let walker = Self {
            env: env.to_string(),
            n_train: 120,
            n_test: 30,
            task_seed: 0,
            budget: 400_000,
            initial_steps: 200,
            tasks_per_iter: 5,
            prior_steps: 200,
            posterior_steps: 400,
            buffer_capacity: 1_000_000,
            max_buffer_gib: 8.0,
            eval_every: 2,
            eval_episodes: 3,
            checkpoint_every: 1,
        };
        match env {
            "point" => Self {
                n_train: 40,
                n_test: 10,
                budget: 40_000,
                initial_steps: 100,
                prior_steps: 20,
                posterior_steps: 40,
                eval_every: 10,
                checkpoint_every: 10,
                ..walker
            },
            "pendulum" => Self {
                n_train: 40,
                n_test: 10,
                budget: 100_000,
                initial_steps: 200,
                eval_every: 5,
                checkpoint_every: 5,
                ..walker
            },
            _ => walker,
        }
    }

    /// The one-line error when this configuration is for another family than `family`.
    pub fn check_family(&self, family: &dyn TaskFamily) -> Result<(), String> {
        if self.env == family.name() {
            Ok(())
        } else {
            Err(format!(
                "config is for '{}' but the family is '{}'",
                self.env,
                family.name()
            ))
        }
    }

    /// Agents that draw meta-batches from every training task's own buffer (TRMRL, PEARL)
    /// need data in each before the first update. The reference agents pool all buffers
    /// and may start from none, which lets them train on thousands of tasks, each visited
    /// once or not at all (`initial_steps = 0`).
    pub fn require_initial_steps(&self) -> Result<(), String> {
        if self.initial_steps == 0 {
            return Err(
                "meta.initial_steps must be positive (training samples from every task's buffer)"
                    .into(),
            );
        }
        Ok(())
    }

    pub fn validate(&self, spec: &EnvSpec) -> Result<(), String> {
        let len = spec.episode_len;
        for (name, v) in [
            ("initial_steps", self.initial_steps),
            ("prior_steps", self.prior_steps),
            ("posterior_steps", self.posterior_steps),
        ] {
            if v % len != 0 {
                return Err(format!(
                    "meta.{name} = {v} is not a whole number of {len}-step {} episodes; use a multiple of {len}",
                    spec.name
                ));
            }
        }
        if self.prior_steps + self.posterior_steps == 0 || self.tasks_per_iter == 0 {
            return Err(
                "meta.tasks_per_iter and meta.prior_steps + meta.posterior_steps must be positive"
                    .into(),
            );
        }
        if self.n_train == 0 || self.n_test == 0 {
            return Err("meta.n_train and meta.n_test must be positive".into());
        }
        if self.eval_episodes == 0 {
            return Err("meta.eval_episodes must be at least 1".into());
        }
        if self.buffer_capacity == 0 {
            return Err("meta.buffer_capacity must be positive".into());
        }
        Ok(())
    }

    /// The task split of this configuration.
    pub fn tasks(&self, family: &dyn TaskFamily) -> TaskSet {
        family.sample_tasks(self.n_train, self.n_test, self.task_seed)
    }
}

/// A policy conditioned on a task latent, with the encoder that infers the latent: all that
/// collection and evaluation need from an agent.
pub trait LatentPolicy {
    fn latent_dim(&self) -> usize;
    /// Posterior mean and variance of `z` (each `[d]`) given one task's transitions (actions in
    /// the unit box, as stored in the replay buffers).
    fn posterior(&self, context: &Transitions) -> (Vec<f32>, Vec<f32>);
    /// Unit-box action for one observation and latent.
    fn act(&self, obs: &[f32], z: &[f32], deterministic: bool, rng: &mut Rng, out: &mut [f32]);
    /// Whether [`LatentPolicy::predict`] answers (the agent has a model of the task).
    fn has_model(&self) -> bool {
        false
    }
    /// The model's one-step predictions for `n` rows of `obs` (`[n, obs]`) and unit-box `act`
    /// (`[n, act]`) under one latent `z`: next states `[n, obs]` and rewards `[n]`. `None` for
    /// model-free agents.
    fn predict(&self, _obs: &[f32], _act: &[f32], _z: &[f32]) -> Option<(Vec<f32>, Vec<f32>)> {
        None
    }
    /// What the task-relevant loss compares, for `n` real transitions under one latent `z`:
    /// the Bellman targets `c r + g V'(s', z)` of the real next states and rewards, and
    /// `c R^(s, a, z) + g V'(s^', z)` of the model's (each `[n]`). `None` without a model.
    fn bellman_targets(
        &self,
        _obs: &[f32],
        _act: &[f32],
        _rew: &[f32],
        _next_obs: &[f32],
        _z: &[f32],
    ) -> Option<(Vec<f32>, Vec<f32>)> {
        None
    }
    /// The critic's view of `n` real transitions under one latent `z`: their one-step targets
    /// (`c r + g V'(s', z)` for the latent SAC, the soft value of the target critics for the
    /// task-blind SAC) and the critic's `min_i Q_i(s, a, z)` (each `[n]`). `None` for agents
    /// without a critic.
    fn critic_targets(
        &self,
        _obs: &[f32],
        _act: &[f32],
        _rew: &[f32],
        _next_obs: &[f32],
        _z: &[f32],
    ) -> Option<(Vec<f32>, Vec<f32>)> {
        None
    }
}

/// `z ~ N(mean, diag(var))`: [`latent_from_noise`] of `d` standard normals drawn in order.
pub fn sample_latent(mean: &[f32], var: &[f32], rng: &mut Rng) -> Vec<f32> {
    latent_from_noise(mean, var, &rng.normals(mean.len()))
}

/// `z = mean + sqrt(var) * eps` (elementwise): the reparameterized latent for given noise.
pub fn latent_from_noise(mean: &[f32], var: &[f32], eps: &[f32]) -> Vec<f32> {
    mean.iter()
        .zip(var)
        .zip(eps)
        .map(|((m, v), e)| m + v.sqrt() * e)
        .collect()
}

/// One episode from reset `seed` with latent `z`; transitions (unit-box actions) are appended
/// to `out`. Returns the episode's return.
pub fn run_episode(
    env: &mut dyn Env,
    seed: u64,
    policy: &dyn LatentPolicy,
    z: &[f32],
    deterministic: bool,
    rng: &mut Rng,
    out: &mut Transitions,
) -> f64 {
    run_episode_measured(env, seed, policy, z, deterministic, rng, out, &mut [])
}

/// [`run_episode`], also writing to `means` the first `means.len()` of the environment's
/// measures ([`Env::measure_names`]) averaged over the episode's steps, each taken after a
/// step. An empty `means` measures nothing.
#[allow(clippy::too_many_arguments)]
pub fn run_episode_measured(
    env: &mut dyn Env,
    seed: u64,
    policy: &dyn LatentPolicy,
    z: &[f32],
    deterministic: bool,
    rng: &mut Rng,
    out: &mut Transitions,
    means: &mut [f64],
) -> f64 {
    let spec = env.spec().clone();
    let mut obs = vec![0.0; spec.obs_dim];
    let mut next = vec![0.0; spec.obs_dim];
    let mut unit = vec![0.0; spec.act_dim];
    let mut act = vec![0.0; spec.act_dim];
    let mut now = vec![
        0.0;
        if means.is_empty() {
            0
        } else {
            env.measure_names().len()
        }
    ];
    means.fill(0.0);
    env.reset(seed, &mut obs);
    let mut ret = 0.0;
    let mut steps = 0usize;
    for _ in 0..spec.episode_len {
        policy.act(&obs, z, deterministic, rng, &mut unit);
        to_env_action(&spec, &unit, &mut act);
        let step = env.step(&act, &mut next);
        out.push(&obs, &unit, step.reward, &next, step.terminated);
        ret += step.reward as f64;
        steps += 1;
        if !means.is_empty() {
            env.measure(&mut now);
            for (m, x) in means.iter_mut().zip(&now) {
                *m += x;
            }
        }
        std::mem::swap(&mut obs, &mut next);
        if step.terminated {
            break;
        }
    }
    for m in means.iter_mut() {
        *m /= steps.max(1) as f64;
    }
    ret
}

/// Where the latent of each episode comes from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum LatentSource {
    /// Algorithm 1 / the meta-test protocol: the first `prior_episodes` episodes draw `z` from
    /// the prior, each later one from the posterior given all earlier episodes on the task.
    Adaptive { prior_episodes: usize },
    /// `z = 0` throughout: the same agent without adaptation (an ablation).
    Zero,
}

/// Episodes on the task `env` is set to, with the latent updated as `source` says. Returns each
/// episode's return and all transitions.
pub fn adapt_on_task(
    env: &mut dyn Env,
    policy: &dyn LatentPolicy,
    episodes: usize,
    source: LatentSource,
    deterministic: bool,
    seeds: &mut dyn FnMut() -> u64,
    rng: &mut Rng,
) -> (Vec<f64>, Transitions) {
    let (returns, seen, _) =
        adapt_on_task_measured(env, policy, episodes, source, deterministic, seeds, rng, 0);
    (returns, seen)
}

/// [`adapt_on_task`], also returning each episode's means of the first `measures` of the
/// environment's measures ([`run_episode_measured`]; `[episode][measure]`).
#[allow(clippy::too_many_arguments)]
pub fn adapt_on_task_measured(
    env: &mut dyn Env,
    policy: &dyn LatentPolicy,
    episodes: usize,
    source: LatentSource,
    deterministic: bool,
    seeds: &mut dyn FnMut() -> u64,
    rng: &mut Rng,
    measures: usize,
) -> (Vec<f64>, Transitions, Vec<Vec<f64>>) {
    let spec = env.spec().clone();
    let d = policy.latent_dim();
    let mut measured = Vec::with_capacity(episodes);
    let mut seen =
        Transitions::with_capacity(spec.obs_dim, spec.act_dim, episodes * spec.episode_len);
    let mut returns = Vec::with_capacity(episodes);
    for j in 0..episodes {
        let z = match source {
            LatentSource::Zero => vec![0.0; d],
            LatentSource::Adaptive { prior_episodes } if j < prior_episodes || seen.is_empty() => {
                rng.normals(d)
            }
            LatentSource::Adaptive { .. } => {
                let (m, v) = policy.posterior(&seen);
                sample_latent(&m, &v, rng)
            }
        };
        let seed = seeds();
        let mut means = vec![0.0; measures];
        returns.push(run_episode_measured(
            env,
            seed,
            policy,
            &z,
            deterministic,
            rng,
            &mut seen,
            &mut means,
        ));
        measured.push(means);
    }
    (returns, seen, measured)
}

/// Per-task, per-episode test returns.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TestReport {
    /// Task labels (`test/3`).
    pub tasks: Vec<String>,
    /// `returns[task][episode]`.
    pub returns: Vec<Vec<f64>>,
    /// What the evaluation says about the agent's parts ([`crate::diagnostics`]), the names of
    /// [`MetaTrainer::diagnostic_names`] that could be computed.
    #[serde(default)]
    pub diagnostics: Vec<(String, f64)>,
    /// The environment's measures ([`Env::measure_names`]) that `measured` holds; empty where
    /// the environment has none or the agent tests in its own trials.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub measure_names: Vec<String>,
    /// `measured[task][episode][k]`: measure `k` averaged over the episode's steps.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub measured: Vec<Vec<Vec<f64>>>,
}

impl TestReport {
    /// Mean and population spread over tasks of episode `j`'s return.
    pub fn episode_stats(&self, j: usize) -> (f64, f64) {
        let xs: Vec<f64> = self.returns.iter().map(|r| r[j]).collect();
        let s = crate::eval::Summary::of(&xs);
        (s.mean, s.std)
    }

    pub fn episodes(&self) -> usize {
        self.returns.first().map_or(0, Vec::len)
    }

    /// The learning curve's number: mean and spread of the last episode's return.
    pub fn final_stats(&self) -> (f64, f64) {
        self.episode_stats(self.episodes() - 1)
    }
}

/// The meta-test protocol on `tasks` (module docs). Reset seeds come from `seed` and the
/// evaluation's index `k` only, so every evaluation of a run sees the same starts and never
/// touches the training streams.
pub fn evaluate(
    env: &mut dyn Env,
    tasks: &[Task],
    policy: &dyn LatentPolicy,
    episodes: usize,
    source: LatentSource,
    seed: u64,
) -> Result<TestReport, String> {
    evaluate_with_data(env, tasks, policy, episodes, source, seed).map(|(r, _)| r)
}

/// [`evaluate`], also returning every task's test transitions (its episodes in order).
pub fn evaluate_with_data(
    env: &mut dyn Env,
    tasks: &[Task],
    policy: &dyn LatentPolicy,
    episodes: usize,
    source: LatentSource,
    seed: u64,
) -> Result<(TestReport, Vec<Transitions>), String> {
    let mut returns = Vec::with_capacity(tasks.len());
    let mut measured = Vec::with_capacity(tasks.len());
    let mut data = Vec::with_capacity(tasks.len());
    let mut rng = Rng::new(seed, 90);
    let mut k = 0u64;
    let names = env.measure_names();
    for task in tasks {
        env.set_task(task).map_err(|e| e.to_string())?;
        let mut seeds = || {
            k += 1;
            eval_seed(seed, k)
        };
        let (r, seen, m) = adapt_on_task_measured(
            env,
            policy,
            episodes,
            source,
            true,
            &mut seeds,
            &mut rng,
            names.len(),
        );
        returns.push(r);
        measured.push(m);
        data.push(seen);
    }
    let report = TestReport {
        tasks: tasks.iter().map(Task::label).collect(),
        returns,
        diagnostics: Vec::new(),
        measure_names: names.iter().map(|n| n.to_string()).collect(),
        measured: if names.is_empty() {
            Vec::new()
        } else {
            measured
        },
    };
    Ok((report, data))
}

/// Why an iteration stopped.
#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    #[error(transparent)]
    NonFinite(#[from] crate::sac::NonFinite),
    #[error("environment: {0}")]
    Env(String),
}

/// One iteration's record, the row of `progress.csv`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct IterationLog {
    pub iteration: u64,
    /// Training samples collected so far (initial collection included).
    pub env_steps: u64,
    /// Gradient steps taken so far.
    pub grad_steps: u64,
    /// Mean return of this iteration's training episodes.
    pub train_return_mean: f64,
    /// The evaluation after this iteration, if one was due.
    pub test: Option<TestReport>,
    /// Means over the iteration's gradient steps, in the order of the agent's `loss_names`.
    pub losses: Vec<f64>,
}

/// A meta-RL training run as the command line drives it.
pub trait MetaTrainer {
    /// `trmrl`, `trmrl-ls`, `pearl`.
    fn algo(&self) -> &'static str;
    /// Names of [`IterationLog::losses`].
    fn loss_names(&self) -> &'static [&'static str];
    /// Collect, train, and evaluate if due.
    fn iteration(&mut self) -> Result<IterationLog, TrainError>;
    fn run(&self) -> &MetaRun;
    fn done(&self) -> bool {
        self.run().env_steps >= self.run().cfg.budget
    }
    /// Everything needed to continue exactly (taken between iterations).
    fn checkpoint(&self) -> Checkpoint;
    fn restore(&mut self, ck: &Checkpoint) -> Result<(), CheckpointError>;
    /// The trained policy and encoder, for agents whose memory is a task latent (`None` for the
    /// recurrent agents, which test through their own trials).
    fn policy(&self) -> Option<&dyn LatentPolicy>;
    /// The names of the diagnostics every evaluation logs ([`crate::diagnostics`]).
    fn diagnostic_names(&self) -> Vec<String> {
        match self.policy() {
            Some(p) => crate::diagnostics::names(p, &self.run().param_kinds()),
            None => Vec::new(),
        }
    }
    /// The run's environment (set to whichever task was used last).
    fn env_mut(&mut self) -> &mut dyn Env;
    /// For agents without a latent policy ([`MetaTrainer::policy`] is `None`): the test
    /// protocol on `tasks`, one trial each with the agent's memory, or with the memory reset
    /// before every step (`forget`, no adaptation); reset seeds from `seed` only.
    fn test_trials(
        &mut self,
        _tasks: &[Task],
        _forget: bool,
        _seed: u64,
    ) -> Option<Result<TestReport, String>> {
        None
    }
    /// For agents without a latent policy: one test trial on `task` with the agent's memory
    /// (reset seeds from `seed`), drawn: the frames of its last episode (after the reset and
    /// after every step) and that episode's return.
    fn draw_trial(
        &mut self,
        _task: &Task,
        _seed: u64,
    ) -> Option<Result<(Vec<trmrl_envs::Frame>, f64), String>> {
        None
    }
}

/// The state every meta-RL run keeps besides its networks: tasks, environment, per-task
/// buffers, random streams and counters.
pub struct MetaRun {
    pub cfg: MetaConfig,
    pub seed: u64,
    pub tasks: TaskSet,
    pub spec: EnvSpec,
    /// One environment, switched between tasks (a switch costs microseconds).
    pub env: Box<dyn Env>,
    /// Replay buffer per training task.
    pub buffers: TaskBuffers,
    /// Reset seeds of training episodes.
    pub env_rng: Rng,
    /// Latents and action noise of collection.
    pub act_rng: Rng,
    /// Which tasks to visit and which rows to train on.
    pub sample_rng: Rng,
    pub env_steps: u64,
    pub iteration: u64,
    pub grad_steps: u64,
    pub evals_done: u64,
    /// Normalization of the varying task parameters, the targets of the posterior diagnostics.
    pub params: ParamNormalizer,
}

#[derive(Serialize, Deserialize)]
struct RunState {
    env_rng: RngState,
    act_rng: RngState,
    sample_rng: RngState,
    env_steps: u64,
    iteration: u64,
    grad_steps: u64,
    evals_done: u64,
}

impl MetaRun {
    /// Tasks, environment and empty buffers for `cfg` (generator streams 10-12 of `seed`).
    pub fn new(family: &dyn TaskFamily, cfg: MetaConfig, seed: u64) -> Result<Self, String> {
        let spec = family.spec();
        cfg.validate(&spec)?;
        let tasks = cfg.tasks(family);
        let env = family
            .make_env(&tasks.train[0])
            .map_err(|e| e.to_string())?;
        let max_bytes = (cfg.max_buffer_gib * (1u64 << 30) as f64) as u64;
        // Buffers grow with their data, and a run never collects more than its budget (plus
        // the initial steps and one iteration past the budget): bound that, not the worst case
        // of every task's buffer full.
        let per_iter = (cfg.tasks_per_iter * (cfg.prior_steps + cfg.posterior_steps)) as u64;
        let most = cfg.budget + (cfg.n_train * cfg.initial_steps) as u64 + per_iter;
        let capacity = cfg.buffer_capacity.min(most as usize);
        let per = trmrl_nn::replay::ReplayBuffer::bytes_per_transition(spec.obs_dim, spec.act_dim);
        let need = (cfg.n_train as u64 * capacity as u64).min(most) * per as u64;
        if need > max_bytes {
            return Err(format!(
                "replay buffers may need {need} bytes ({most} transitions x {per} bytes), over meta.max_buffer_gib = {}; raise it or lower meta.budget / meta.buffer_capacity",
                cfg.max_buffer_gib
            ));
        }
        let buffers = TaskBuffers::new(cfg.n_train, spec.obs_dim, spec.act_dim, capacity, u64::MAX)
            .map_err(|e| e.to_string())?;
        Ok(Self {
            cfg,
            seed,
            tasks,
            spec,
            env,
            buffers,
            env_rng: Rng::new(seed, 10),
            act_rng: Rng::new(seed, 11),
            sample_rng: Rng::new(seed, 12),
            env_steps: 0,
            iteration: 0,
            grad_steps: 0,
            evals_done: 0,
            params: ParamNormalizer::of(family),
        })
    }

    /// The kinds of the varying task parameters (`density`, `friction`, ...).
    pub fn param_kinds(&self) -> Vec<String> {
        crate::diagnostics::kinds(&self.params.names)
    }

    /// Collects on training task `t` as `source` says (stochastic actions), stores every
    /// transition in the task's buffer and counts it. Returns the episode returns and the
    /// transitions.
    pub fn collect(
        &mut self,
        t: usize,
        policy: &dyn LatentPolicy,
        episodes: usize,
        source: LatentSource,
    ) -> Result<(Vec<f64>, Transitions), String> {
        self.env
            .set_task(&self.tasks.train[t])
            .map_err(|e| e.to_string())?;
        let env_rng = &mut self.env_rng;
        let mut seeds = || env_rng.next_u64();
        let (returns, data) = adapt_on_task(
            self.env.as_mut(),
            policy,
            episodes,
            source,
            false,
            &mut seeds,
            &mut self.act_rng,
        );
        let buf = self.buffers.task_mut(t);
        for i in 0..data.len() {
            let (s, a, r, s2, d) = data.get(i);
            buf.push(s, a, r, s2, d > 0.5);
        }
        self.env_steps += data.len() as u64;
        Ok((returns, data))
    }

    /// Episodes of the initial collection per task.
    pub fn initial_episodes(&self) -> usize {
        self.cfg.initial_steps / self.spec.episode_len
    }

    /// Algorithm 1's collection stage: `tasks_per_iter` training tasks drawn uniformly, each
    /// with `prior_steps` from the prior and `posterior_steps` from the updated posterior.
    /// Returns the mean return of the episodes.
    pub fn collect_iteration(&mut self, policy: &dyn LatentPolicy) -> Result<f64, String> {
        let len = self.spec.episode_len;
        let prior = self.cfg.prior_steps / len;
        let episodes = prior + self.cfg.posterior_steps / len;
        let mut sum = 0.0;
        let mut n = 0;
        for _ in 0..self.cfg.tasks_per_iter {
            let t = self.sample_rng.index(self.cfg.n_train);
            let (r, _) = self.collect(
                t,
                policy,
                episodes,
                LatentSource::Adaptive {
                    prior_episodes: prior,
                },
            )?;
            sum += r.iter().sum::<f64>();
            n += r.len();
        }
        Ok(sum / n as f64)
    }

    /// The initial collection on every training task (`z` from the prior), before iteration 1.
    pub fn collect_initial(&mut self, policy: &dyn LatentPolicy) -> Result<f64, String> {
        let episodes = self.initial_episodes();
        if episodes == 0 {
            return Ok(f64::NAN);
        }
        let mut sum = 0.0;
        for t in 0..self.cfg.n_train {
            let (r, _) = self.collect(
                t,
                policy,
                episodes,
                LatentSource::Adaptive {
                    prior_episodes: episodes,
                },
            )?;
            sum += r.iter().sum::<f64>();
        }
        Ok(sum / (episodes * self.cfg.n_train) as f64)
    }

    /// Whether the sample budget is spent.
    pub fn budget_spent(&self) -> bool {
        self.env_steps >= self.cfg.budget
    }

    /// The collection that opens iteration `iteration + 1` (Algorithm 1, lines 4-11): the
    /// initial collection before the first, then a meta-batch of visits unless the budget is
    /// spent. Returns the mean training return of what was collected (NaN if nothing was).
    pub fn collect_for_iteration(&mut self, policy: &dyn LatentPolicy) -> Result<f64, TrainError> {
        let mut train_return = f64::NAN;
        if self.iteration == 0 && self.env_steps == 0 {
            train_return = self.collect_initial(policy).map_err(TrainError::Env)?;
        }
        self.iteration += 1;
        if !self.budget_spent() {
            train_return = self.collect_iteration(policy).map_err(TrainError::Env)?;
        }
        Ok(train_return)
    }

    /// The end of an iteration: the evaluation if one is due, and the log row.
    pub fn finish_iteration(
        &mut self,
        policy: &dyn LatentPolicy,
        train_return: f64,
        losses: &LossMeans,
    ) -> Result<IterationLog, TrainError> {
        let last = self.budget_spent();
        let test = if self.eval_due(last) {
            Some(self.evaluate(policy).map_err(TrainError::Env)?)
        } else {
            None
        };
        Ok(IterationLog {
            iteration: self.iteration,
            env_steps: self.env_steps,
            grad_steps: self.grad_steps,
            train_return_mean: train_return,
            test,
            losses: losses.means(),
        })
    }

    /// `n` training-task indices, uniform with replacement: a meta-batch.
    pub fn meta_batch(&mut self, n: usize) -> Vec<usize> {
        (0..n)
            .map(|_| self.sample_rng.index(self.cfg.n_train))
            .collect()
    }

    /// Whether iteration `self.iteration` ends with an evaluation.
    pub fn eval_due(&self, last: bool) -> bool {
        self.cfg.eval_every > 0 && (self.iteration.is_multiple_of(self.cfg.eval_every) || last)
    }

    /// For agents that test through their own trials: when an evaluation is due after this
    /// iteration, counts it and returns the test tasks with the run's seed.
    pub fn take_eval(&mut self) -> Option<(Vec<Task>, u64)> {
        if !self.eval_due(self.budget_spent()) {
            return None;
        }
        self.evals_done += 1;
        Some((self.tasks.test.clone(), self.seed))
    }

    /// This iteration's record from the run's counters.
    pub fn log(
        &self,
        train_return_mean: f64,
        test: Option<TestReport>,
        losses: &LossMeans,
    ) -> IterationLog {
        IterationLog {
            iteration: self.iteration,
            env_steps: self.env_steps,
            grad_steps: self.grad_steps,
            train_return_mean,
            test,
            losses: losses.means(),
        }
    }

    /// The meta-test protocol on all test tasks (seeds fixed per run, the same for every
    /// evaluation so that curves compare like with like).
    pub fn evaluate(&mut self, policy: &dyn LatentPolicy) -> Result<TestReport, String> {
        self.evals_done += 1;
        let tasks = self.tasks.test.clone();
        let (mut report, data) = evaluate_with_data(
            self.env.as_mut(),
            &tasks,
            policy,
            self.cfg.eval_episodes,
            LatentSource::Adaptive { prior_episodes: 1 },
            self.seed,
        )?;
        let targets: Vec<Vec<f32>> = tasks.iter().map(|t| self.params.normalize(t)).collect();
        report.diagnostics = crate::diagnostics::compute(
            policy,
            &data,
            &targets,
            &self.params.names,
            self.spec.episode_len,
        );
        Ok(report)
    }

    pub fn save(&self, ck: &mut Checkpoint) {
        ck.put_bytes("meta/buffers", self.buffers.to_bytes());
        ck.put_json(
            "meta/state",
            &RunState {
                env_rng: self.env_rng.state(),
                act_rng: self.act_rng.state(),
                sample_rng: self.sample_rng.state(),
                env_steps: self.env_steps,
                iteration: self.iteration,
                grad_steps: self.grad_steps,
                evals_done: self.evals_done,
            },
        );
    }

    pub fn load(&mut self, ck: &Checkpoint) -> Result<(), CheckpointError> {
        let buffers = TaskBuffers::from_bytes(ck.bytes("meta/buffers")?)
            .map_err(|e| CheckpointError::Corrupt(e.to_string()))?;
        if buffers.len() != self.cfg.n_train {
            return Err(CheckpointError::Corrupt(format!(
                "checkpoint has {} task buffers, the configuration {}",
                buffers.len(),
                self.cfg.n_train
            )));
        }
        self.load_state(ck)?;
        self.buffers = buffers;
        Ok(())
    }

    /// Restores the generators and counters of [`Self::save`], not the buffers (a warm start
    /// brings its own).
    pub fn load_state(&mut self, ck: &Checkpoint) -> Result<(), CheckpointError> {
        let st: RunState = ck.json("meta/state")?;
        self.env_rng = Rng::from_state(&st.env_rng);
        self.act_rng = Rng::from_state(&st.act_rng);
        self.sample_rng = Rng::from_state(&st.sample_rng);
        self.env_steps = st.env_steps;
        self.iteration = st.iteration;
        self.grad_steps = st.grad_steps;
        self.evals_done = st.evals_done;
        Ok(())
    }
}

/// Running means of a fixed number of loss values.
#[derive(Clone, Debug)]
pub struct LossMeans {
    sums: Vec<f64>,
    n: usize,
}

impl LossMeans {
    pub fn new(k: usize) -> Self {
        Self {
            sums: vec![0.0; k],
            n: 0,
        }
    }

    pub fn add(&mut self, values: &[f32]) {
        for (s, v) in self.sums.iter_mut().zip(values) {
            *s += *v as f64;
        }
        self.n += 1;
    }

    /// Means (NaN where no values were added).
    pub fn means(&self) -> Vec<f64> {
        self.sums.iter().map(|s| s / self.n as f64).collect()
    }
}
