//! The task in the observation: a family adaptor for the *oracle* reference agent.
//!
//! [`TaskInObservation`] wraps a family so that every observation ends with the task's
//! parameters, normalized to zero mean and unit spread over the family's distribution:
//!
//! ```text
//! o~ = [o, (p_j - mean_j) / std_j  for each parameter j with std_j > 0]
//! ```
//!
//! Parameters whose variation is switched off (a point mass, `std_j = 0`) are left out, so the
//! oracle sees exactly the kinds of variation that make tasks differ. `mean_j` and `std_j` are
//! the moments of [`NORMALIZER_DRAWS`] draws of [`TaskFamily::sample_params`] from a fixed
//! seed: generic over families (log-uniform multipliers, uniform offsets, goals on a circle) and
//! the same on every machine. A policy trained on `o~` knows the task perfectly from the first
//! step, the upper reference for every agent that has to infer it.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::{Env, EnvError, EnvSpec, Frame, ParamInfo, StepOutcome, Task, TaskFamily};

/// Draws from the family's distribution that fix the normalization.
pub const NORMALIZER_DRAWS: usize = 4096;

/// Seed of those draws (independent of any run or task split).
const NORMALIZER_SEED: u64 = 0x07AC_1E5E_ED00_0001;

/// Which parameters enter the observation, and how they are scaled.
#[derive(Clone, Debug, PartialEq)]
pub struct ParamNormalizer {
    /// `(index into Task::params, mean, std)` for each varying parameter.
    pub columns: Vec<(usize, f64, f64)>,
    /// Their names, for logs.
    pub names: Vec<String>,
}

impl ParamNormalizer {
    /// Moments of the family's parameter distribution (module docs).
    pub fn of(family: &dyn TaskFamily) -> Self {
        Self::of_kinds(family, &[]).expect("no kind selection, no error")
    }

    /// As [`Self::of`], keeping only the parameters whose kind (the part of the name before
    /// `/`, e.g. `density` in `density/torso`) is one of `kinds`; all of them when `kinds` is
    /// empty. A kind that names no parameter of the family is an error.
    pub fn of_kinds(family: &dyn TaskFamily, kinds: &[String]) -> Result<Self, String> {
        let info = family.params();
        let kind_of = |name: &str| name.split('/').next().unwrap_or(name).to_string();
        for k in kinds {
            if !info.iter().any(|p| &kind_of(&p.name) == k) {
                let mut known: Vec<String> = info.iter().map(|p| kind_of(&p.name)).collect();
                known.dedup();
                return Err(format!(
                    "oracle_params: '{k}' is no kind of parameter of {} (kinds: {})",
                    family.name(),
                    known.join(", ")
                ));
            }
        }
        let k = info.len();
        let mut rng = ChaCha8Rng::seed_from_u64(NORMALIZER_SEED);
        let mut sum = vec![0.0; k];
        let mut sq = vec![0.0; k];
        let draws: Vec<Vec<f64>> = (0..NORMALIZER_DRAWS)
            .map(|_| family.sample_params(&mut rng))
            .collect();
        for p in &draws {
            for j in 0..k {
                sum[j] += p[j];
            }
        }
        let n = NORMALIZER_DRAWS as f64;
        let mean: Vec<f64> = sum.iter().map(|s| s / n).collect();
        for p in &draws {
            for j in 0..k {
                sq[j] += (p[j] - mean[j]).powi(2);
            }
        }
        let mut columns = Vec::new();
        let mut names = Vec::new();
        for (j, ParamInfo { name, range, .. }) in info.into_iter().enumerate() {
            let std = (sq[j] / n).sqrt();
            // A parameter switched off has a point-mass range; tiny spreads from rounding are
            // not variation either.
            let chosen = kinds.is_empty() || kinds.contains(&kind_of(&name));
            if chosen && range.0 < range.1 && std > 1e-12 * (1.0 + mean[j].abs()) {
                columns.push((j, mean[j], std));
                names.push(name);
            }
        }
        Ok(Self { columns, names })
    }

    /// Number of entries appended to the observation.
    pub fn len(&self) -> usize {
        self.columns.len()
    }

    pub fn is_empty(&self) -> bool {
        self.columns.is_empty()
    }

    /// The normalized varying parameters of `task`.
    pub fn normalize(&self, task: &Task) -> Vec<f32> {
        self.columns
            .iter()
            .map(|&(j, m, s)| ((task.params[j] - m) / s) as f32)
            .collect()
    }

    /// `scale` times [`Self::normalize`]: what [`TaskInObservation`] appends.
    pub fn scaled(&self, task: &Task, scale: f32) -> Vec<f32> {
        self.normalize(task)
            .into_iter()
            .map(|x| scale * x)
            .collect()
    }
}

/// A family whose observations carry the normalized task parameters (module docs). Its name,
/// tasks and simulation are the wrapped family's; only `obs_dim` grows.
pub struct TaskInObservation {
    inner: Box<dyn TaskFamily>,
    norm: ParamNormalizer,
    /// Factor on the normalized parameters ([`Self::scaled`]).
    scale: f32,
}

impl TaskInObservation {
    pub fn new(inner: Box<dyn TaskFamily>) -> Self {
        let norm = ParamNormalizer::of(inner.as_ref());
        Self {
            inner,
            norm,
            scale: 1.0,
        }
    }

    /// Only the parameters of the given kinds in the observation ([`ParamNormalizer::of_kinds`]).
    pub fn with_kinds(inner: Box<dyn TaskFamily>, kinds: &[String]) -> Result<Self, String> {
        let norm = ParamNormalizer::of_kinds(inner.as_ref(), kinds)?;
        Ok(Self {
            inner,
            norm,
            scale: 1.0,
        })
    }

    /// Multiply the appended parameters by `scale`: `o~ = [o, scale (p - mean) / std]`. A
    /// network's first layer starts with every input at the same weight scale, so unit-spread
    /// task inputs make each task's features differ from the first update on; a small `scale`
    /// lets the shared behaviour be learned first while the inputs stay fully informative
    /// (Adam's steps do not shrink with the input). `0` gives the task-blind agent with inert
    /// extra inputs, a check of the wrapping itself.
    pub fn scaled(mut self, scale: f32) -> Self {
        self.scale = scale;
        self
    }

    pub fn normalizer(&self) -> &ParamNormalizer {
        &self.norm
    }
}

impl TaskFamily for TaskInObservation {
    fn name(&self) -> &str {
        self.inner.name()
    }

    fn spec(&self) -> EnvSpec {
        let mut spec = self.inner.spec();
        spec.obs_dim += self.norm.len();
        spec
    }

    fn params(&self) -> Vec<ParamInfo> {
        self.inner.params()
    }

    fn sample_params(&self, rng: &mut ChaCha8Rng) -> Vec<f64> {
        self.inner.sample_params(rng)
    }

    fn task_counts(&self) -> (usize, usize) {
        self.inner.task_counts()
    }

    /// The wrapped family's split, exactly (so the oracle meets the other agents' tasks).
    fn sample_tasks(&self, n_train: usize, n_test: usize, seed: u64) -> crate::TaskSet {
        self.inner.sample_tasks(n_train, n_test, seed)
    }

    fn make_env(&self, task: &Task) -> Result<Box<dyn Env>, EnvError> {
        let env = self.inner.make_env(task)?;
        let mut spec = env.spec().clone();
        let base = spec.obs_dim;
        spec.obs_dim += self.norm.len();
        Ok(Box::new(TaskObsEnv {
            suffix: self.norm.scaled(task, self.scale),
            scale: self.scale,
            norm: self.norm.clone(),
            inner: env,
            spec,
            base,
        }))
    }
}

/// One environment of [`TaskInObservation`].
struct TaskObsEnv {
    inner: Box<dyn Env>,
    norm: ParamNormalizer,
    spec: EnvSpec,
    /// The wrapped environment's `obs_dim`.
    base: usize,
    /// The current task's normalized parameters, times `scale`.
    suffix: Vec<f32>,
    scale: f32,
}

impl Env for TaskObsEnv {
    fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    fn reset(&mut self, seed: u64, obs: &mut [f32]) {
        self.inner.reset(seed, &mut obs[..self.base]);
        obs[self.base..].copy_from_slice(&self.suffix);
    }

    fn step(&mut self, action: &[f32], obs: &mut [f32]) -> StepOutcome {
        let out = self.inner.step(action, &mut obs[..self.base]);
        obs[self.base..].copy_from_slice(&self.suffix);
        out
    }

    fn set_task(&mut self, task: &Task) -> Result<(), EnvError> {
        self.inner.set_task(task)?;
        self.suffix = self.norm.scaled(task, self.scale);
        Ok(())
    }

    fn task(&self) -> &Task {
        self.inner.task()
    }

    fn elapsed(&self) -> usize {
        self.inner.elapsed()
    }

    fn measure_names(&self) -> &'static [&'static str] {
        self.inner.measure_names()
    }

    fn measure(&self, out: &mut [f64]) {
        self.inner.measure(out)
    }

    fn snapshot(&self) -> Option<Vec<f64>> {
        self.inner.snapshot()
    }

    fn restore(&mut self, state: &[f64]) -> Result<(), EnvError> {
        self.inner.restore(state)
    }

    fn frame(&self) -> Frame {
        self.inner.frame()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::pendulum::PendulumFamily;
    use crate::point::PointFamily;

    /// The suffix is the normalized task, kept through steps and replaced on a task switch;
    /// the wrapped observation is unchanged.
    #[test]
    fn observations_end_with_the_normalized_task() {
        let family = TaskInObservation::new(Box::new(PendulumFamily::default()));
        let plain = PendulumFamily::default();
        let tasks = family.tasks(0);
        let k = family.normalizer().len();
        assert!(k > 0);
        assert_eq!(family.spec().obs_dim, plain.spec().obs_dim + k);
        let mut env = family.make_env(&tasks.train[0]).unwrap();
        let mut base = plain.make_env(&tasks.train[0]).unwrap();
        let (n, b) = (family.spec().obs_dim, plain.spec().obs_dim);
        let (mut o, mut ob) = (vec![0.0; n], vec![0.0; b]);
        env.reset(5, &mut o);
        base.reset(5, &mut ob);
        assert_eq!(&o[..b], &ob[..]);
        let want = family.normalizer().normalize(&tasks.train[0]);
        assert_eq!(&o[b..], &want[..]);
        let act = vec![0.3; family.spec().act_dim];
        let (r1, r2) = (env.step(&act, &mut o), base.step(&act, &mut ob));
        assert_eq!(r1, r2);
        assert_eq!(&o[..b], &ob[..]);
        assert_eq!(&o[b..], &want[..]);
        env.set_task(&tasks.train[1]).unwrap();
        env.reset(5, &mut o);
        assert_eq!(&o[b..], &family.normalizer().normalize(&tasks.train[1])[..]);
        assert_ne!(want, family.normalizer().normalize(&tasks.train[1]));

        // A scale multiplies the suffix, after a task switch as well.
        let family = TaskInObservation::new(Box::new(PendulumFamily::default())).scaled(0.25);
        let mut env = family.make_env(&tasks.train[0]).unwrap();
        env.reset(5, &mut o);
        let quarter: Vec<f32> = want.iter().map(|x| 0.25 * x).collect();
        assert_eq!(&o[b..], &quarter[..]);
        env.set_task(&tasks.train[1]).unwrap();
        env.step(&act, &mut o);
        let next = family.normalizer().normalize(&tasks.train[1]);
        assert_eq!(o[b], 0.25 * next[0]);
    }

    /// Snapshots pass through the wrapper (and through the point and pendulum environments):
    /// a step after restoring repeats the step after the snapshot, suffix included.
    #[test]
    fn snapshots_pass_through() {
        for family in [
            TaskInObservation::new(Box::new(PendulumFamily::default())),
            TaskInObservation::new(Box::new(PointFamily::default())),
        ] {
            let tasks = family.tasks(0);
            let mut env = family.make_env(&tasks.train[0]).unwrap();
            let n = family.spec().obs_dim;
            let (mut o, mut again) = (vec![0.0; n], vec![0.0; n]);
            env.reset(3, &mut o);
            let act = vec![0.4; family.spec().act_dim];
            env.step(&act, &mut o);
            let snap = env.snapshot().expect("both keep snapshots");
            let first = env.step(&act, &mut o);
            env.step(&act, &mut again);
            env.restore(&snap).unwrap();
            assert_eq!(env.elapsed(), 1);
            assert_eq!(env.step(&act, &mut again), first);
            assert_eq!(o, again);
            assert!(env.restore(&[0.0]).is_err());
        }
    }

    /// A selection of kinds keeps exactly those parameters; an unknown kind is refused.
    #[test]
    fn kinds_select_parameters() {
        let family = PendulumFamily::default();
        let all = ParamNormalizer::of(&family);
        let first = all.names[0].split('/').next().unwrap().to_string();
        let some = ParamNormalizer::of_kinds(&family, std::slice::from_ref(&first)).unwrap();
        assert!(!some.is_empty() && some.len() <= all.len());
        assert!(
            some.names
                .iter()
                .all(|n| n.split('/').next() == Some(first.as_str()))
        );
        let err = ParamNormalizer::of_kinds(&family, &["colour".to_string()]).unwrap_err();
        assert!(
            err.contains("'colour' is no kind") && err.contains(&first),
            "{err}"
        );
    }

    /// Over many tasks each entry has mean near 0 and spread near 1; parameters without
    /// variation are left out.
    #[test]
    fn normalized_parameters_have_zero_mean_unit_spread() {
        for family in [
            Box::new(PendulumFamily::default()) as Box<dyn TaskFamily>,
            Box::new(PointFamily::default()),
        ] {
            let norm = ParamNormalizer::of(family.as_ref());
            let info = family.params();
            let varying = info.iter().filter(|p| p.range.0 < p.range.1).count();
            assert_eq!(norm.len(), varying, "{}", family.name());
            let tasks = family.sample_tasks(2000, 1, 77);
            for c in 0..norm.len() {
                let xs: Vec<f64> = tasks
                    .train
                    .iter()
                    .map(|t| norm.normalize(t)[c] as f64)
                    .collect();
                let m = xs.iter().sum::<f64>() / xs.len() as f64;
                let s = (xs.iter().map(|x| (x - m).powi(2)).sum::<f64>() / xs.len() as f64).sqrt();
                assert!(
                    m.abs() < 0.1,
                    "{} {}: mean {m}",
                    family.name(),
                    norm.names[c]
                );
                assert!(
                    (s - 1.0).abs() < 0.1,
                    "{} {}: std {s}",
                    family.name(),
                    norm.names[c]
                );
            }
        }
    }
}
