//! Environments and task families for meta-RL.
//!
//! A *task family* is a distribution over MDPs that share state and action spaces
//! (the paper's `p(M)`); a *task* is one draw from it, stored as a flat vector of named
//! parameters; an *environment* simulates one task and can be switched to another task
//! cheaply. Three families implement the same traits:
//!
//! * [`point`]: PEARL's 2-D point robot reaching a goal on a half circle (pure Rust),
//! * [`pendulum`]: Gymnasium's pendulum swing-up with varying mass, length and damping
//!   (pure Rust),
//! * `walker`: the planar MuJoCo walker, in the separate crate `trmrl-walker` so that
//!   nothing here links to MuJoCo.
//!
//! The interface is shaped for batched neural code: observations and actions are `f32`
//! slices written into caller-owned buffers (no allocation per step), environments are
//! `Send` so [`VecEnv`] can step many of them on threads, and [`Transitions`] stores
//! `(s, a, r, s')` as contiguous row-major arrays that become `[n, dim]` tensors as they are.

pub mod draw;
pub mod oracle;
pub mod pendulum;
pub mod point;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

pub use draw::{Frame, Shape, render_rgb};

/// Errors of the environment layer. Each renders as one line.
#[derive(Debug, thiserror::Error)]
pub enum EnvError {
    /// A task vector does not fit the family (wrong length, value out of range).
    #[error("bad task for family '{family}': {reason}")]
    BadTask { family: String, reason: String },
    /// A family name that no crate provides.
    #[error("unknown environment '{0}' (known: {1})")]
    UnknownFamily(String, String),
    /// A family configuration that cannot work (e.g. zero training tasks).
    #[error("bad configuration for '{family}': {reason}")]
    BadConfig { family: String, reason: String },
    /// The simulator failed (missing library, model that does not compile, ...).
    #[error("{0}")]
    Simulator(String),
    /// Writing a picture or a file failed.
    #[error("{0}")]
    Io(String),
}

/// The fixed interface of every environment of a family: what an agent needs to size its
/// networks and to scale its actions.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EnvSpec {
    /// Family name, e.g. `"walker"`.
    pub name: String,
    /// Length of an observation vector.
    pub obs_dim: usize,
    /// Length of an action vector.
    pub act_dim: usize,
    /// Lower action bounds; actions are clipped to `[act_low, act_high]` inside `step`.
    pub act_low: Vec<f32>,
    /// Upper action bounds.
    pub act_high: Vec<f32>,
    /// Episodes are truncated (not terminated) after this many control steps.
    pub episode_len: usize,
    /// Seconds of simulated time per control step (the walker: 0.025 s, i.e. 40 Hz).
    pub control_dt: f64,
}

/// What one control step returns besides the next observation.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StepOutcome {
    /// Reward `r(s, a, s')`.
    pub reward: f32,
    /// The MDP reached an absorbing state (no bootstrapping past it). None of our families
    /// terminates; the flag exists so that agents handle it uniformly.
    pub terminated: bool,
    /// The episode hit [`EnvSpec::episode_len`]: a time limit, so agents should still
    /// bootstrap from `s'`.
    pub truncated: bool,
}

/// Which side of the meta-train / meta-test split a task belongs to.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum Split {
    Train,
    Test,
}

/// One task: a point of the family's parameter space. The names and meanings of the
/// entries of `params` come from [`TaskFamily::params`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Task {
    /// Train or test.
    pub split: Split,
    /// Position in its split (`train/7` is the 8th training task).
    pub index: usize,
    /// Parameter values, in the order of [`TaskFamily::params`].
    pub params: Vec<f64>,
}

impl Task {
    /// Short label for logs and file names, e.g. `train/7`.
    pub fn label(&self) -> String {
        let side = match self.split {
            Split::Train => "train",
            Split::Test => "test",
        };
        format!("{side}/{}", self.index)
    }
}

/// The meta-training and meta-test tasks of one run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TaskSet {
    pub train: Vec<Task>,
    pub test: Vec<Task>,
}

/// Description of one task parameter, for `trmrl env info` and for logs.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ParamInfo {
    /// Name, e.g. `density/torso`.
    pub name: String,
    /// The distribution in words, e.g. `1.3^U[-3,3]`.
    pub distribution: String,
    /// Smallest and largest value the distribution can produce (equal when the
    /// parameter's variation is switched off).
    pub range: (f64, f64),
}

/// An environment simulating one task at a time.
///
/// Observations and actions are `f32`; the simulation inside may use `f64`. All methods
/// are deterministic: the same task, the same reset seed and the same actions give
/// bit-identical observations and rewards.
pub trait Env: Send {
    /// Dimensions, bounds, episode length and control period.
    fn spec(&self) -> &EnvSpec;

    /// Starts a new episode in the current task. The initial state is drawn from a
    /// generator seeded with `seed`; the first observation is written to `obs`
    /// (length `obs_dim`).
    fn reset(&mut self, seed: u64, obs: &mut [f32]);

    /// Applies `action` (length `act_dim`, clipped to the bounds) for one control period
    /// and writes the next observation to `obs`. Calling `step` after truncation keeps
    /// simulating; the episode counter is only cleared by [`Env::reset`].
    fn step(&mut self, action: &[f32], obs: &mut [f32]) -> StepOutcome;

    /// Switches to another task of the same family; takes effect at the next reset. Cheap:
    /// no model is re-parsed when only numbers change.
    fn set_task(&mut self, task: &Task) -> Result<(), EnvError>;

    /// The task being simulated.
    fn task(&self) -> &Task;

    /// Control steps taken since the last reset.
    fn elapsed(&self) -> usize;

    /// A 2-D drawing of the current state (world coordinates, metres), for frame strips.
    fn frame(&self) -> Frame;

    /// Names of quantities of the current state that evaluations average over an episode,
    /// in the order [`Env::measure`] writes them: what a return alone does not show. The
    /// walker has `speed`, its speed along the floor in m/s, which a family with a target
    /// speed per task is scored against. Empty by default, so that a user's own family need
    /// not have any.
    ///
    /// A wrapper must forward this and [`Env::measure`] to the environment it wraps.
    fn measure_names(&self) -> &'static [&'static str] {
        &[]
    }

    /// Writes the current values of [`Env::measure_names`] to `out` (the same length).
    fn measure(&self, out: &mut [f64]) {
        let _ = out;
    }

    /// Everything that decides the next steps from here (the simulation's state and the step
    /// counter), to come back to with [`Env::restore`]: what a counterfactual step needs
    /// (several actions tried from one state, as `trmrl contrast` does). `None` for an
    /// environment that cannot (the default, so that a user's own family need not).
    ///
    /// A wrapper must forward this and [`Env::restore`] to the environment it wraps.
    fn snapshot(&self) -> Option<Vec<f64>> {
        None
    }

    /// Returns to a state that [`Env::snapshot`] of this environment gave, on the same task:
    /// the steps that follow are bit-identical to the steps that followed the snapshot. The
    /// observation is not written (the next [`Env::step`] writes one).
    fn restore(&mut self, state: &[f64]) -> Result<(), EnvError> {
        let _ = state;
        Err(EnvError::Simulator(format!(
            "the {} environment cannot restore a snapshot of its state",
            self.spec().name
        )))
    }
}

/// The error of [`Env::restore`] for a state vector of the wrong length.
pub fn bad_snapshot(env: &str, got: usize, want: usize) -> EnvError {
    EnvError::Simulator(format!(
        "a {env} snapshot has {want} numbers, got {got}: restore only what snapshot() of the same environment gave"
    ))
}

/// A distribution over tasks plus a way to simulate them.
pub trait TaskFamily: Send + Sync {
    /// Family name as used on the command line.
    fn name(&self) -> &str;

    /// Interface of every environment of this family.
    fn spec(&self) -> EnvSpec;

    /// The task parameters, in the order of [`Task::params`].
    fn params(&self) -> Vec<ParamInfo>;

    /// Draws one parameter vector.
    fn sample_params(&self, rng: &mut ChaCha8Rng) -> Vec<f64>;

    /// Default numbers of training and test tasks.
    fn task_counts(&self) -> (usize, usize);

    /// Builds an environment simulating `task`.
    fn make_env(&self, task: &Task) -> Result<Box<dyn Env>, EnvError>;

    /// Samples `n_train` training and `n_test` test tasks from `seed`.
    ///
    /// The two splits use independent random streams, so adding test tasks never changes
    /// the training tasks; a draw equal to an earlier one is redrawn so the splits are
    /// disjoint (unless the distribution is a point mass, e.g. all variation off, when the
    /// repeated task is accepted after a bounded number of redraws).
    fn sample_tasks(&self, n_train: usize, n_test: usize, seed: u64) -> TaskSet {
        let mut seen: Vec<Vec<f64>> = Vec::with_capacity(n_train + n_test);
        let draw = |split: Split, n: usize, stream: u64, seen: &mut Vec<Vec<f64>>| {
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            rng.set_stream(stream);
            (0..n)
                .map(|index| {
                    let mut params = self.sample_params(&mut rng);
                    for _ in 0..100 {
                        if !seen.contains(&params) {
                            break;
                        }
                        params = self.sample_params(&mut rng);
                    }
                    seen.push(params.clone());
                    Task {
                        split,
                        index,
                        params,
                    }
                })
                .collect::<Vec<_>>()
        };
        let train = draw(Split::Train, n_train, 1, &mut seen);
        let test = draw(Split::Test, n_test, 2, &mut seen);
        TaskSet { train, test }
    }

    /// [`TaskFamily::sample_tasks`] with the family's default counts.
    fn tasks(&self, seed: u64) -> TaskSet {
        let (n_train, n_test) = self.task_counts();
        self.sample_tasks(n_train, n_test, seed)
    }

    /// One environment per task, for parallel rollouts ([`VecEnv`]). Families with an
    /// expensive model override this to share compiled pieces.
    fn make_envs(&self, tasks: &[Task]) -> Result<Vec<Box<dyn Env>>, EnvError> {
        tasks.iter().map(|t| self.make_env(t)).collect()
    }

    /// `(name, value)` pairs of a task, for logs.
    fn describe(&self, task: &Task) -> Vec<(String, f64)> {
        self.params()
            .into_iter()
            .map(|p| p.name)
            .zip(task.params.iter().copied())
            .collect()
    }
}

/// Checks that a task vector has the length a family expects.
pub fn check_task_len(family: &str, task: &Task, expected: usize) -> Result<(), EnvError> {
    if task.params.len() != expected {
        return Err(EnvError::BadTask {
            family: family.to_string(),
            reason: format!(
                "{} parameters given, {expected} expected",
                task.params.len()
            ),
        });
    }
    if let Some(bad) = task.params.iter().find(|v| !v.is_finite()) {
        return Err(EnvError::BadTask {
            family: family.to_string(),
            reason: format!("non-finite parameter {bad}"),
        });
    }
    Ok(())
}

/// Clips `action` into the bounds of `spec`, writing to `out`. A NaN component becomes
/// the midpoint of its interval, so a diverged policy cannot poison the simulator state.
pub fn clip_action(spec: &EnvSpec, action: &[f32], out: &mut [f64]) {
    assert_eq!(action.len(), spec.act_dim, "action has the wrong length");
    for (i, (&a, o)) in action.iter().zip(out.iter_mut()).enumerate() {
        let (lo, hi) = (spec.act_low[i], spec.act_high[i]);
        *o = if a.is_nan() {
            0.5 * (lo as f64 + hi as f64)
        } else {
            a.clamp(lo, hi) as f64
        };
    }
}

/// The pure-Rust families by name (`point`, `pendulum`) with their default settings.
/// `trmrl-walker` extends this list with `walker`.
pub fn pure_family(name: &str) -> Result<Box<dyn TaskFamily>, EnvError> {
    match name {
        "point" => Ok(Box::new(point::PointFamily::default())),
        "pendulum" => Ok(Box::new(pendulum::PendulumFamily::default())),
        other => Err(EnvError::UnknownFamily(
            other.to_string(),
            "point, pendulum".to_string(),
        )),
    }
}

/// `(s, a, r, s')` transitions stored column-wise in contiguous row-major `f32` arrays:
/// row `i` of `obs` is `obs[i*obs_dim .. (i+1)*obs_dim]`. A neural net can take `obs`,
/// `act`, `rew`, `next_obs` and `done` as `[n, dim]` tensors without gathering rows.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Transitions {
    pub obs_dim: usize,
    pub act_dim: usize,
    /// `[n, obs_dim]` states `s`.
    pub obs: Vec<f32>,
    /// `[n, act_dim]` actions `a` as applied (after clipping).
    pub act: Vec<f32>,
    /// `[n]` rewards `r`.
    pub rew: Vec<f32>,
    /// `[n, obs_dim]` next states `s'`.
    pub next_obs: Vec<f32>,
    /// `[n]` 1.0 where `s'` is terminal (never after a mere time limit), else 0.0.
    pub done: Vec<f32>,
}

impl Transitions {
    /// An empty store for the given dimensions.
    pub fn new(obs_dim: usize, act_dim: usize) -> Self {
        Self {
            obs_dim,
            act_dim,
            ..Self::default()
        }
    }

    /// An empty store with room for `n` transitions.
    pub fn with_capacity(obs_dim: usize, act_dim: usize, n: usize) -> Self {
        Self {
            obs_dim,
            act_dim,
            obs: Vec::with_capacity(n * obs_dim),
            act: Vec::with_capacity(n * act_dim),
            rew: Vec::with_capacity(n),
            next_obs: Vec::with_capacity(n * obs_dim),
            done: Vec::with_capacity(n),
        }
    }

    /// Number of transitions.
    pub fn len(&self) -> usize {
        self.rew.len()
    }

    /// True when empty.
    pub fn is_empty(&self) -> bool {
        self.rew.is_empty()
    }

    /// Appends one transition.
    pub fn push(&mut self, s: &[f32], a: &[f32], r: f32, s_next: &[f32], terminal: bool) {
        assert_eq!(s.len(), self.obs_dim, "state has the wrong length");
        assert_eq!(a.len(), self.act_dim, "action has the wrong length");
        assert_eq!(
            s_next.len(),
            self.obs_dim,
            "next state has the wrong length"
        );
        self.obs.extend_from_slice(s);
        self.act.extend_from_slice(a);
        self.rew.push(r);
        self.next_obs.extend_from_slice(s_next);
        self.done.push(if terminal { 1.0 } else { 0.0 });
    }

    /// Appends all transitions of `other` (same dimensions).
    pub fn extend(&mut self, other: &Transitions) {
        assert_eq!((self.obs_dim, self.act_dim), (other.obs_dim, other.act_dim));
        self.obs.extend_from_slice(&other.obs);
        self.act.extend_from_slice(&other.act);
        self.rew.extend_from_slice(&other.rew);
        self.next_obs.extend_from_slice(&other.next_obs);
        self.done.extend_from_slice(&other.done);
    }

    /// Row `i` as `(s, a, r, s', done)`.
    pub fn get(&self, i: usize) -> (&[f32], &[f32], f32, &[f32], f32) {
        let (o, a) = (self.obs_dim, self.act_dim);
        (
            &self.obs[i * o..(i + 1) * o],
            &self.act[i * a..(i + 1) * a],
            self.rew[i],
            &self.next_obs[i * o..(i + 1) * o],
            self.done[i],
        )
    }

    /// Copies the rows `idx` (e.g. a random minibatch) into `out`, replacing its contents
    /// but keeping its allocation.
    pub fn gather_into(&self, idx: &[usize], out: &mut Transitions) {
        out.obs_dim = self.obs_dim;
        out.act_dim = self.act_dim;
        out.obs.clear();
        out.act.clear();
        out.rew.clear();
        out.next_obs.clear();
        out.done.clear();
        for &i in idx {
            let (s, a, r, s2, d) = self.get(i);
            out.obs.extend_from_slice(s);
            out.act.extend_from_slice(a);
            out.rew.push(r);
            out.next_obs.extend_from_slice(s2);
            out.done.push(d);
        }
    }

    /// Drops all transitions, keeping the allocation.
    pub fn clear(&mut self) {
        self.obs.clear();
        self.act.clear();
        self.rew.clear();
        self.next_obs.clear();
        self.done.clear();
    }
}

/// Summary of one episode.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct EpisodeStats {
    /// Undiscounted sum of rewards.
    pub ret: f64,
    /// Control steps taken.
    pub len: usize,
}

/// Runs one full episode (reset with `seed`, then `episode_len` steps) with `policy`,
/// which maps an observation to an action written into its second argument. Appends the
/// transitions to `out` and returns the episode's return.
pub fn rollout(
    env: &mut dyn Env,
    policy: &mut dyn FnMut(&[f32], &mut [f32]),
    seed: u64,
    out: &mut Transitions,
) -> EpisodeStats {
    let spec = env.spec().clone();
    let mut s = vec![0.0f32; spec.obs_dim];
    let mut s_next = vec![0.0f32; spec.obs_dim];
    let mut a = vec![0.0f32; spec.act_dim];
    env.reset(seed, &mut s);
    let mut ret = 0.0;
    for t in 0..spec.episode_len {
        policy(&s, &mut a);
        for (i, x) in a.iter_mut().enumerate() {
            *x = x.clamp(spec.act_low[i], spec.act_high[i]);
        }
        let step = env.step(&a, &mut s_next);
        out.push(&s, &a, step.reward, &s_next, step.terminated);
        ret += step.reward as f64;
        std::mem::swap(&mut s, &mut s_next);
        if step.terminated {
            return EpisodeStats { ret, len: t + 1 };
        }
    }
    EpisodeStats {
        ret,
        len: spec.episode_len,
    }
}

/// A policy that draws actions uniformly within the bounds, from its own seeded
/// generator (the `--policy random` of the CLI).
pub struct RandomPolicy {
    rng: ChaCha8Rng,
    low: Vec<f32>,
    high: Vec<f32>,
}

impl RandomPolicy {
    /// A uniform policy over the action box of `spec`.
    pub fn new(spec: &EnvSpec, seed: u64) -> Self {
        Self {
            rng: ChaCha8Rng::seed_from_u64(seed),
            low: spec.act_low.clone(),
            high: spec.act_high.clone(),
        }
    }

    /// Writes one action `a_i ~ U[low_i, high_i]`.
    pub fn act(&mut self, _obs: &[f32], action: &mut [f32]) {
        for (i, a) in action.iter_mut().enumerate() {
            *a = self.rng.random_range(self.low[i]..=self.high[i]);
        }
    }
}

/// Several environments stepped together, in parallel on the current rayon pool.
///
/// Observations, actions and rewards are packed row-major: environment `i` reads
/// `actions[i*act_dim..]` and writes `obs[i*obs_dim..]` and `rewards[i]`, which is the
/// `[k, dim]` batch layout of the policy network. Results do not depend on the number of
/// threads, because each environment only touches its own state.
pub struct VecEnv {
    envs: Vec<Box<dyn Env>>,
    spec: EnvSpec,
}

impl VecEnv {
    /// Wraps environments of one family (they must share dimensions).
    pub fn new(envs: Vec<Box<dyn Env>>) -> Result<Self, EnvError> {
        let first = envs.first().ok_or_else(|| EnvError::BadConfig {
            family: "vec-env".into(),
            reason: "no environments".into(),
        })?;
        let spec = first.spec().clone();
        if envs
            .iter()
            .any(|e| e.spec().obs_dim != spec.obs_dim || e.spec().act_dim != spec.act_dim)
        {
            return Err(EnvError::BadConfig {
                family: spec.name.clone(),
                reason: "environments of different dimensions".into(),
            });
        }
        Ok(Self { envs, spec })
    }

    /// Number of environments `k`.
    pub fn len(&self) -> usize {
        self.envs.len()
    }

    /// True when there are no environments (never, by construction).
    pub fn is_empty(&self) -> bool {
        self.envs.is_empty()
    }

    /// The shared interface.
    pub fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    /// The environments, e.g. to switch their tasks.
    pub fn envs_mut(&mut self) -> &mut [Box<dyn Env>] {
        &mut self.envs
    }

    /// Resets environment `i` with `seeds[i]`; `obs` is `[k, obs_dim]`.
    pub fn reset(&mut self, seeds: &[u64], obs: &mut [f32]) {
        let od = self.spec.obs_dim;
        assert_eq!(seeds.len(), self.envs.len());
        assert_eq!(obs.len(), od * self.envs.len());
        self.envs
            .par_iter_mut()
            .zip(obs.par_chunks_mut(od))
            .zip(seeds.par_iter())
            .for_each(|((env, o), &seed)| env.reset(seed, o));
    }

    /// Steps every environment once; `actions` is `[k, act_dim]`, `obs` `[k, obs_dim]`,
    /// `out` `[k]`.
    pub fn step(&mut self, actions: &[f32], obs: &mut [f32], out: &mut [StepOutcome]) {
        let (od, ad) = (self.spec.obs_dim, self.spec.act_dim);
        assert_eq!(actions.len(), ad * self.envs.len());
        assert_eq!(obs.len(), od * self.envs.len());
        assert_eq!(out.len(), self.envs.len());
        self.envs
            .par_iter_mut()
            .zip(actions.par_chunks(ad))
            .zip(obs.par_chunks_mut(od))
            .zip(out.par_iter_mut())
            .for_each(|(((env, a), o), r)| *r = env.step(a, o));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn transitions_layout_is_row_major() {
        let mut t = Transitions::new(2, 1);
        t.push(&[1.0, 2.0], &[0.5], 3.0, &[4.0, 5.0], false);
        t.push(&[6.0, 7.0], &[-0.5], -1.0, &[8.0, 9.0], true);
        assert_eq!(t.len(), 2);
        assert_eq!(t.obs, vec![1.0, 2.0, 6.0, 7.0]);
        assert_eq!(t.next_obs, vec![4.0, 5.0, 8.0, 9.0]);
        assert_eq!(t.done, vec![0.0, 1.0]);
        let mut b = Transitions::default();
        t.gather_into(&[1, 1, 0], &mut b);
        assert_eq!(b.len(), 3);
        assert_eq!(b.obs, vec![6.0, 7.0, 6.0, 7.0, 1.0, 2.0]);
        assert_eq!(b.rew, vec![-1.0, -1.0, 3.0]);
    }

    #[test]
    fn clip_action_clips_and_neutralises_nan() {
        let spec = EnvSpec {
            name: "x".into(),
            obs_dim: 1,
            act_dim: 3,
            act_low: vec![-1.0; 3],
            act_high: vec![1.0; 3],
            episode_len: 1,
            control_dt: 1.0,
        };
        let mut out = [9.0; 3];
        clip_action(&spec, &[2.0, f32::NAN, -0.25], &mut out);
        assert_eq!(out, [1.0, 0.0, -0.25]);
    }

    #[test]
    fn unknown_family_is_an_error() {
        let err = pure_family("hopper").err().unwrap().to_string();
        assert!(err.contains("hopper") && err.contains("point"), "{err}");
    }
}
