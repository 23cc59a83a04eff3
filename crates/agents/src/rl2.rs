//! RL^2 (Duan et al., 2016): a recurrent policy trained by PPO over *trials*, several episodes
//! of one task with the recurrent state kept across their boundaries, so that what the policy
//! learns to do with its memory is to adapt.
//!
//! ```text
//! a trial = K episodes of one task (K = meta.eval_episodes, the test protocol's trial);
//!           the GRU's state starts at zero and is never reset inside the trial
//! GRU input per step: [relu(s_t W_s), relu(a_{t-1} W_a), relu(r_{t-1} W_r), d_{t-1}]
//!     (the reference code's embeddings, widths `embed` = 32, 16, 16; d: the previous step
//!     ended an episode; a, r, d are zeros at the trial's first step)
//! policy and value heads on relu(h_t W_l + b_l)    (`latent` = 128 units; the reference
//!     passes no state to them, `pass_state = false`)
//! (`embed = []`, `latent = 0`: the GRU reads [s_t, a_{t-1}, r_{t-1}, d_{t-1}] as they are
//!  and the heads read h_t, or [s_t, h_t] with `pass_state`: the form of runs made before
//!  session 11)
//! each iteration:
//!     every one of ppo.envs environments runs trials_per_update trials, each on a training
//!         task drawn uniformly at the trial's start (stochastic actions)
//!     one PPO update on the rollout (crate::ppo): the policy gradient trains the GRU through
//!         time over whole trials; a trial's end is the end of the meta-episode (no bootstrap)
//! evaluation: on every test task, one trial with the policy's mean action; each episode's
//!     return is logged, the last one is the adapted return, the first the prior one
//! ```
//!
//! Rollouts always hold whole trials. The reference code (lmzintgraf/varibad) collects 200-step
//! rollouts and restarts the GRU from zero at each rollout boundary in training, which on the
//! walker cuts every 2-episode trial in half, while its evaluation keeps the state across the
//! whole trial; here training sees the trials exactly as evaluation does. The reference trains
//! on trials of 2 episodes; here a trial has the test protocol's `meta.eval_episodes` episodes
//! (3 on the walker), so that training and testing trials match.
//!
//! Of `[meta]`, RL^2 uses the task split, the budget, `eval_every`, `eval_episodes` and
//! `checkpoint_every`; the replay and collection keys belong to the off-policy agents.

use serde::{Deserialize, Serialize};
use trmrl_envs::{Env, Frame, Task, TaskFamily};
use trmrl_nn::Device;
use trmrl_nn::checkpoint::{Checkpoint, CheckpointError};
use trmrl_nn::normalize::{ReturnScale, RunningMoments};
use trmrl_nn::rng::Rng;

use crate::eval::eval_seed;
use crate::meta::{
    IterationLog, LatentPolicy, LossMeans, MetaConfig, MetaRun, MetaTrainer, TestReport, TrainError,
};
use crate::ppo::{ActorCritic, Ppo, PpoConfig, PpoStats, Rollout, step_envs};

/// Every setting of an RL^2 run; every field is a key of the run's `config.toml`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Rl2Config {
    pub preset: String,
    pub seed: u64,
    /// Units of the GRU; 0: no memory (`--algo ppo`).
    pub gru: usize,
    /// Trials per environment per PPO update.
    pub trials_per_update: usize,
    /// The policy and value heads see the observation next to the GRU's state (the reference
    /// code: no, the state reaches them through the GRU only).
    pub pass_state: bool,
    /// Widths of the state, action and reward embeddings in front of the GRU (the reference
    /// code's 32, 16, 16; [`crate::ppo::RecurrentEmbedding`]); empty: the GRU reads
    /// `[s, a, r, d]` as they are, as runs made before session 11 did.
    #[serde(default = "Vec::new")]
    pub embed: Vec<usize>,
    /// Width of the ReLU layer between the GRU and the heads (the reference code's
    /// `latent_dim = 128` with `add_nonlinearity_to_latent`); 0: none (runs made before
    /// session 11).
    #[serde(default)]
    pub latent: usize,
    pub ppo: PpoConfig,
    pub meta: MetaConfig,
}

impl Default for Rl2Config {
    fn default() -> Self {
        Self::preset("reference", "walker", true).expect("built-in preset")
    }
}

/// Preset names RL^2 accepts: all the reference code's walker settings (`args_walker_rl2.py`),
/// so that a comparison file's one preset (`walker`, `cpu`, `paper`) serves every agent.
pub const PRESETS: [&str; 4] = ["reference", "walker", "cpu", "paper"];

impl Rl2Config {
    /// The reference code's settings on the family's protocol ([`MetaConfig::for_env`]), with a
    /// budget for an on-policy learner: 5M samples on the walker, 2M on the small families.
    /// `memory = false` gives `ppo`: the same learner without the GRU (`gru = 0`), one policy
    /// for all training tasks, the on-policy counterpart of `sac-multitask`.
    pub fn preset(name: &str, env: &str, memory: bool) -> Result<Self, String> {
        if !PRESETS.contains(&name) {
            return Err(format!(
                "unknown preset '{name}'; choose one of {}",
                PRESETS.join(", ")
            ));
        }
        let mut meta = MetaConfig::for_env(env);
        // args_walker_rl2.py: one hidden layer, one minibatch, raw observations.
        let mut ppo = PpoConfig {
            hidden: vec![128],
            minibatches: 1,
            norm_obs: false,
            ..PpoConfig::default()
        };
        meta.budget = if env == "walker" {
            5_000_000
        } else {
            2_000_000
        };
        // Evaluate and checkpoint about every 100k samples.
        let per_update = (ppo.envs * meta.eval_episodes * episode_len(env)) as u64;
        meta.eval_every = (100_000 / per_update).max(1);
        meta.checkpoint_every = meta.eval_every;
        if env == "point" {
            ppo.gamma = 0.9;
        }
        Ok(Self {
            preset: name.to_string(),
            seed: 0,
            gru: if memory { 128 } else { 0 },
            trials_per_update: 1,
            pass_state: false,
            embed: if memory { vec![32, 16, 16] } else { Vec::new() },
            latent: if memory { 128 } else { 0 },
            ppo,
            meta,
        })
    }

    /// `rl2`, or `ppo` without memory.
    pub fn algo(&self) -> &'static str {
        if self.gru > 0 { "rl2" } else { "ppo" }
    }

    pub fn validate(&self) -> Result<(), String> {
        self.ppo.validate()?;
        if self.trials_per_update == 0 {
            return Err("rl2: trials_per_update must be >= 1".into());
        }
        if self.meta.eval_episodes == 0 {
            return Err("rl2: meta.eval_episodes (the trial's episodes) must be >= 1".into());
        }
        if !(self.embed.is_empty() || (self.embed.len() == 3 && !self.embed.contains(&0))) {
            return Err(format!(
                "rl2: embed lists the state, action and reward embedding widths (3 positive numbers, e.g. [32, 16, 16]) or nothing, got {:?}",
                self.embed
            ));
        }
        if (!self.embed.is_empty() || self.latent > 0) && self.gru == 0 {
            return Err("rl2: embed and latent shape the memory; with gru = 0 (ppo) set embed = [] and latent = 0".into());
        }
        if !self.embed.is_empty() && self.pass_state {
            return Err("rl2: pass_state works without embeddings only; set embed = [] or pass_state = false".into());
        }
        Ok(())
    }
}

/// Episode length of a family by name (for the preset's schedule only).
fn episode_len(env: &str) -> usize {
    match env {
        "point" => 20,
        _ => 200,
    }
}

/// An RL^2 run: [`MetaRun`] for the tasks, counters and random streams, the PPO learner, the
/// running normalizers and one environment per parallel trial.
pub struct Rl2 {
    pub cfg: Rl2Config,
    pub run: MetaRun,
    pub ppo: Ppo,
    pub obs_moments: RunningMoments,
    pub reward_scale: ReturnScale,
    envs: Vec<Box<dyn Env>>,
    test_envs: Vec<Box<dyn Env>>,
}

#[derive(Serialize, Deserialize)]
struct Rl2State {
    obs_moments: RunningMoments,
    reward_scale: ReturnScale,
    updates: u64,
}

/// How a batch of trials runs: training (stochastic, recorded, normalizers updated) or
/// testing (the mean action, nothing recorded).
struct TrialMode<'a> {
    deterministic: bool,
    /// Reset the memory before every step (the no-adaptation ablation).
    forget: bool,
    /// The observation normalizer, updated with every step when recording.
    moments: &'a mut RunningMoments,
    record: Option<(&'a mut Rollout, &'a mut ReturnScale)>,
    /// Environment 0's drawings through the last episode of its last trial (`trmrl eval`'s
    /// picture), one after the reset and one after every step.
    frames: Option<&'a mut Vec<Frame>>,
}

impl Rl2 {
    pub fn new(family: &dyn TaskFamily, cfg: Rl2Config, device: &Device) -> Result<Self, String> {
        cfg.validate()?;
        cfg.meta.check_family(family)?;
        let run = MetaRun::new(family, cfg.meta.clone(), cfg.seed)?;
        let (o, a) = (run.spec.obs_dim, run.spec.act_dim);
        let mut init = Rng::new(cfg.seed, 0);
        let net = if cfg.embed.is_empty() && cfg.latent == 0 {
            ActorCritic::new(
                o,
                o + a + 2,
                cfg.gru,
                cfg.pass_state,
                a,
                &cfg.ppo,
                &mut init,
                device,
            )
        } else if cfg.embed.is_empty() {
            return Err("rl2: latent > 0 needs the embeddings as well (embed = [32, 16, 16]), as the reference code builds them together".into());
        } else {
            let e = [cfg.embed[0], cfg.embed[1], cfg.embed[2]];
            ActorCritic::embedded(o, a, e, cfg.gru, cfg.latent, &cfg.ppo, &mut init, device)
        };
        let ppo = Ppo::new(net, &cfg.ppo, device);
        let first = &run.tasks.train[0];
        let envs = (0..cfg.ppo.envs)
            .map(|_| family.make_env(first))
            .collect::<Result<Vec<_>, _>>()
            .map_err(|e| e.to_string())?;
        let test_envs = family
            .make_envs(&run.tasks.test)
            .map_err(|e| e.to_string())?;
        Ok(Self {
            obs_moments: RunningMoments::new(o),
            reward_scale: ReturnScale::new(cfg.ppo.envs, cfg.ppo.gamma),
            cfg,
            run,
            ppo,
            envs,
            test_envs,
        })
    }

    /// Steps of one trial.
    pub fn trial_len(&self) -> usize {
        self.cfg.meta.eval_episodes * self.run.spec.episode_len
    }

    /// Runs `trials` trials in each of `envs` side by side; `task_of(e, k)` is the task of
    /// environment `e`'s trial `k`, `seed()` gives each episode's reset seed. Returns every
    /// environment's episode returns in order.
    #[allow(clippy::too_many_arguments)]
    fn run_trials(
        ppo: &Ppo,
        envs: &mut [Box<dyn Env>],
        trials: usize,
        trial_episodes: usize,
        task_of: &mut dyn FnMut(usize, usize) -> Task,
        seed: &mut dyn FnMut() -> u64,
        rng: &mut Rng,
        mut mode: TrialMode,
    ) -> Result<Vec<Vec<f64>>, String> {
        let n = envs.len();
        let spec = envs[0].spec().clone();
        let (o, a, len) = (spec.obs_dim, spec.act_dim, spec.episode_len);
        let h_dim = ppo.net.core_dim();
        let trial_len = trial_episodes * len;
        let total = trials * trial_len;
        let mut obs = vec![0.0f32; n * o];
        // [a_{t-1}, r_{t-1}, d_{t-1}] per environment.
        let mut prev = vec![0.0f32; n * (a + 2)];
        let mut h = vec![0.0f32; n * h_dim];
        let mut returns: Vec<Vec<f64>> = vec![Vec::new(); n];
        let mut rec = vec![0.0f32; n * (o + a + 2)];
        let mut rewards = vec![0.0f32; n];
        for s in 0..total {
            let k = s % trial_len;
            if k.is_multiple_of(len) {
                for (e, env) in envs.iter_mut().enumerate() {
                    if k == 0 {
                        env.set_task(&task_of(e, s / trial_len))
                            .map_err(|x| x.to_string())?;
                        prev[e * (a + 2)..(e + 1) * (a + 2)].fill(0.0);
                        h[e * h_dim..(e + 1) * h_dim].fill(0.0);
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
                h.fill(0.0);
            }
            let mut x = obs.clone();
            if ppo.cfg.norm_obs {
                if mode.record.is_some() {
                    mode.moments.update(&obs);
                }
                mode.moments.normalize(&mut x);
            }
            for e in 0..n {
                let r = &mut rec[e * (o + a + 2)..(e + 1) * (o + a + 2)];
                r[..o].copy_from_slice(&x[e * o..(e + 1) * o]);
                r[o..].copy_from_slice(&prev[e * (a + 2)..(e + 1) * (a + 2)]);
            }
            let recs = rec.clone();
            let recurrent = h_dim > 0;
            let (actions, log_probs, values, h_new) = ppo.act(
                &x,
                recurrent.then_some((rec.as_slice(), h.as_slice())),
                mode.deterministic,
                rng,
            );
            let episode_end = (k + 1).is_multiple_of(len);
            let trial_end = k + 1 == trial_len;
            // Without memory every episode stands alone; with it, the trial is the episode.
            let cut = trial_end || (episode_end && !recurrent);
            let units: Vec<f32> = actions.iter().map(|x| x.clamp(-1.0, 1.0)).collect();
            step_envs(envs, &units, &mut obs, &mut rewards, ppo.cfg.env_threads);
            if let Some(f) = mode.frames.as_mut().filter(|_| drawn) {
                f.push(envs[0].frame());
            }
            for e in 0..n {
                *returns[e].last_mut().expect("episode started") += rewards[e] as f64;
                let p = &mut prev[e * (a + 2)..(e + 1) * (a + 2)];
                p[..a].copy_from_slice(&units[e * a..(e + 1) * a]);
                p[a] = rewards[e];
                p[a + 1] = if episode_end { 1.0 } else { 0.0 };
            }
            if let Some(hn) = h_new {
                h = hn;
            }
            if let Some((ro, scale)) = mode.record.as_mut() {
                let mut learner_rewards = if ppo.cfg.norm_rewards {
                    scale.step(&rewards, &vec![cut; n])
                } else {
                    rewards.clone()
                };
                if cut {
                    // A time limit, not an end of the MDP: bootstrap from the final state.
                    let mut xf = obs.clone();
                    if ppo.cfg.norm_obs {
                        mode.moments.normalize(&mut xf);
                    }
                    for e in 0..n {
                        let r = &mut rec[e * (o + a + 2)..(e + 1) * (o + a + 2)];
                        r[..o].copy_from_slice(&xf[e * o..(e + 1) * o]);
                        r[o..].copy_from_slice(&prev[e * (a + 2)..(e + 1) * (a + 2)]);
                    }
                    let v = ppo.values(&xf, recurrent.then_some((rec.as_slice(), h.as_slice())));
                    for (lr, v) in learner_rewards.iter_mut().zip(v) {
                        *lr += (ppo.cfg.gamma as f32) * v;
                    }
                }
                for e in 0..n {
                    let row = e * total + s;
                    let (ri, rr) = (ro.input_dim, ro.rec_dim);
                    ro.inputs[row * ri..(row + 1) * ri].copy_from_slice(&x[e * o..(e + 1) * o]);
                    if recurrent {
                        ro.rec[row * rr..(row + 1) * rr]
                            .copy_from_slice(&recs[e * rr..(e + 1) * rr]);
                    }
                    ro.keep[row] = if k == 0 { 0.0 } else { 1.0 };
                    ro.actions[row * a..(row + 1) * a]
                        .copy_from_slice(&actions[e * a..(e + 1) * a]);
                    ro.log_probs[row] = log_probs[e];
                    ro.values[row] = values[e];
                    ro.rewards[row] = learner_rewards[e];
                    ro.ends[row] = cut;
                }
            }
        }
        Ok(returns)
    }

    /// One rollout of whole trials on training tasks. Returns it with the mean episode return.
    fn collect(&mut self) -> Result<(Rollout, f64), TrainError> {
        let (o, a) = (self.run.spec.obs_dim, self.run.spec.act_dim);
        let n = self.cfg.ppo.envs;
        let steps = self.cfg.trials_per_update * self.trial_len();
        let mut ro = Rollout::new(n, steps, o, o + a + 2, a, self.cfg.gru);
        let run = &mut self.run;
        let (train, n_train) = (&run.tasks.train, run.cfg.n_train);
        let sample_rng = &mut run.sample_rng;
        let env_rng = &mut run.env_rng;
        let mut task_of = |_e: usize, _k: usize| train[sample_rng.index(n_train)].clone();
        let mut seed = || env_rng.next_u64();
        let returns = Self::run_trials(
            &self.ppo,
            &mut self.envs,
            self.cfg.trials_per_update,
            self.cfg.meta.eval_episodes,
            &mut task_of,
            &mut seed,
            &mut run.act_rng,
            TrialMode {
                deterministic: false,
                forget: false,
                moments: &mut self.obs_moments,
                record: Some((&mut ro, &mut self.reward_scale)),
                frames: None,
            },
        )
        .map_err(TrainError::Env)?;
        run.env_steps += (n * steps) as u64;
        let all: Vec<f64> = returns.into_iter().flatten().collect();
        Ok((ro, all.iter().sum::<f64>() / all.len() as f64))
    }

    /// The test protocol on `tasks` (one trial each, the mean action), reset seeds from `seed`
    /// only. With `forget`, the memory is reset before every step (no adaptation).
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
        // As many trials side by side as there are test environments.
        for chunk in tasks.chunks(self.test_envs.len()) {
            let mut task_of = |e: usize, _k: usize| chunk[e].clone();
            returns.extend(Self::run_trials(
                &self.ppo,
                &mut self.test_envs[..chunk.len()],
                1,
                self.cfg.meta.eval_episodes,
                &mut task_of,
                &mut next_seed,
                &mut rng,
                TrialMode {
                    deterministic: true,
                    forget,
                    moments: &mut self.obs_moments,
                    record: None,
                    frames: None,
                },
            )?);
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
        let returns = Self::run_trials(
            &self.ppo,
            &mut self.test_envs[..1],
            1,
            self.cfg.meta.eval_episodes,
            &mut |_, _| task.clone(),
            &mut next_seed,
            &mut rng,
            TrialMode {
                deterministic: true,
                forget: false,
                moments: &mut self.obs_moments,
                record: None,
                frames: Some(&mut frames),
            },
        )?;
        let last = *returns[0].last().expect("a trial has an episode");
        Ok((frames, last))
    }
}

const LOSSES: [&str; 6] = PpoStats::NAMES;

impl MetaTrainer for Rl2 {
    fn algo(&self) -> &'static str {
        self.cfg.algo()
    }

    fn loss_names(&self) -> &'static [&'static str] {
        &LOSSES
    }

    fn iteration(&mut self) -> Result<IterationLog, TrainError> {
        self.run.iteration += 1;
        let (rollout, train_return) = self.collect()?;
        self.ppo
            .anneal(self.run.env_steps as f64 / self.cfg.meta.budget as f64);
        let stats = self.ppo.update(&rollout, &mut self.run.sample_rng)?;
        self.run.grad_steps += (self.cfg.ppo.epochs * self.cfg.ppo.minibatches) as u64;
        let mut means = LossMeans::new(LOSSES.len());
        means.add(&stats.values());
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
        ck.put_json(
            "rl2",
            &Rl2State {
                obs_moments: self.obs_moments.clone(),
                reward_scale: self.reward_scale.clone(),
                updates: self.ppo.updates,
            },
        );
        ck
    }

    fn restore(&mut self, ck: &Checkpoint) -> Result<(), CheckpointError> {
        self.run.load(ck)?;
        self.ppo.load(ck, "ppo/")?;
        let st: Rl2State = ck.json("rl2")?;
        self.obs_moments = st.obs_moments;
        self.reward_scale = st.reward_scale;
        self.ppo.updates = st.updates;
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
        Some(Rl2::draw_trial(self, task, seed))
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

    fn small(env: &str) -> Rl2Config {
        let mut cfg = Rl2Config::preset("reference", env, true).unwrap();
        cfg.gru = 16;
        cfg.ppo.hidden = vec![32];
        cfg.ppo.envs = 4;
        cfg.meta.n_train = 6;
        cfg.meta.n_test = 3;
        cfg.meta.eval_every = 2;
        cfg.meta.budget = 4 * 3 * 20 * 4;
        cfg
    }

    /// Samples are counted per environment step, every update sees whole trials (the GRU state
    /// reset exactly where one starts), and a trial's end ends the trajectory.
    #[test]
    fn rollouts_hold_whole_trials_and_count_every_step() {
        let family = pure_family("point").unwrap();
        let mut agent = Rl2::new(family.as_ref(), small("point"), &default_device()).unwrap();
        let (ro, ret) = agent.collect().unwrap();
        assert!(ret.is_finite());
        assert_eq!(agent.run.env_steps, 4 * 60);
        assert_eq!((ro.envs, ro.steps), (4, 60));
        for e in 0..4 {
            for t in 0..60 {
                let i = e * 60 + t;
                assert_eq!(ro.keep[i], if t == 0 { 0.0 } else { 1.0 });
                assert_eq!(ro.ends[i], t == 59);
                // The done flag of the recurrent input marks the step after each episode's end.
                let d = ro.rec[i * ro.rec_dim + ro.rec_dim - 1];
                assert_eq!(d, if t == 20 || t == 40 { 1.0 } else { 0.0 }, "t {t}");
            }
        }
        let log = agent.iteration().unwrap();
        assert_eq!(log.env_steps, 2 * 240);
        assert!(log.losses.iter().all(|v| v.is_finite()), "{:?}", log.losses);
        assert!(log.test.is_none(), "no evaluation at iteration 1");
        let log = agent.iteration().unwrap();
        assert!(log.test.is_some(), "evaluation due at iteration 2");
        assert_eq!(log.test.unwrap().episodes(), 3);
    }

    /// `trmrl eval`'s drawing: the last episode of one test trial, a frame after the reset
    /// and after every step, the same on a second call (the mean action, fixed seeds).
    #[test]
    fn draws_the_last_episode_of_a_trial() {
        let family = pure_family("point").unwrap();
        let mut agent = Rl2::new(family.as_ref(), small("point"), &default_device()).unwrap();
        let task = agent.run.tasks.test[0].clone();
        let (frames, ret) = agent.draw_trial(&task, 3).unwrap();
        assert_eq!(frames.len(), 20 + 1);
        assert!(ret.is_finite());
        assert_ne!(frames[0], frames[20], "the point moves");
        let (again, ret2) = agent.draw_trial(&task, 3).unwrap();
        assert_eq!((again, ret2), (frames, ret));
    }

    /// A killed and resumed run continues with the same numbers.
    #[test]
    fn resume_gives_the_same_numbers() {
        let family = pure_family("point").unwrap();
        let dev = default_device();
        let mut a = Rl2::new(family.as_ref(), small("point"), &dev).unwrap();
        a.iteration().unwrap();
        let ck = Checkpoint::from_bytes(&a.checkpoint().to_bytes()).unwrap();
        let want: Vec<IterationLog> = (0..2).map(|_| a.iteration().unwrap()).collect();
        let mut b = Rl2::new(family.as_ref(), small("point"), &dev).unwrap();
        b.restore(&ck).unwrap();
        let got: Vec<IterationLog> = (0..2).map(|_| b.iteration().unwrap()).collect();
        assert_eq!(got, want);
    }

    /// Stepping the environments on several threads changes no number.
    #[test]
    fn env_threads_change_no_number() {
        let family = pure_family("pendulum").unwrap();
        let dev = default_device();
        let logs: Vec<Vec<IterationLog>> = [1, 3]
            .iter()
            .map(|&threads| {
                let mut cfg = small("pendulum");
                cfg.meta.eval_episodes = 1;
                cfg.ppo.env_threads = threads;
                cfg.meta.budget = 3 * 4 * 200;
                let mut agent = Rl2::new(family.as_ref(), cfg, &dev).unwrap();
                (0..3).map(|_| agent.iteration().unwrap()).collect()
            })
            .collect();
        assert_eq!(logs[0], logs[1]);
        assert!(logs[0].iter().any(|l| l.test.is_some()));
    }

    #[test]
    fn bad_settings_are_one_line_errors() {
        let family = pure_family("point").unwrap();
        let mut cfg = small("point");
        cfg.ppo.clip = 0.0;
        let err = Rl2::new(family.as_ref(), cfg, &default_device())
            .err()
            .unwrap();
        assert!(err.contains("clip"), "{err}");
        assert!(Rl2Config::preset("fast", "point", true).is_err());
        let mut cfg = small("point");
        cfg.embed = vec![32, 16];
        assert!(cfg.validate().unwrap_err().contains("embed"));
        let mut cfg = small("point");
        cfg.gru = 0;
        assert!(cfg.validate().unwrap_err().contains("gru = 0"));
    }

    /// The presets build the reference code's embeddings and latent layer; a `config.toml`
    /// written before they existed has neither key and keeps the plain GRU it was trained with.
    #[test]
    fn presets_embed_and_old_configs_do_not() {
        let cfg = Rl2Config::preset("walker", "walker", true).unwrap();
        assert_eq!((cfg.embed.clone(), cfg.latent), (vec![32, 16, 16], 128));
        let ppo = Rl2Config::preset("walker", "walker", false).unwrap();
        assert_eq!((ppo.embed.len(), ppo.latent), (0, 0));
        let mut value = serde_json::to_value(&cfg).unwrap();
        let map = value.as_object_mut().unwrap();
        map.remove("embed");
        map.remove("latent");
        let old: Rl2Config = serde_json::from_value(value).unwrap();
        assert_eq!((old.embed.len(), old.latent), (0, 0));
        let family = pure_family("point").unwrap();
        let agent = Rl2::new(family.as_ref(), small("point"), &default_device()).unwrap();
        let net = &agent.ppo.net;
        assert_eq!(
            net.embed.as_ref().map(|e| e.width()),
            Some(32 + 16 + 16 + 1)
        );
        assert_eq!(net.latent.as_ref().map(|l| l.dims()), Some((16, 128)));
        assert_eq!(net.actor.hidden[0].dims().0, 128);
    }

    /// Without memory every episode is its own trajectory, bootstrapped at its time limit;
    /// with memory only the trial's end cuts.
    #[test]
    fn episodes_cut_without_memory_and_trials_cut_with_it() {
        let family = pure_family("point").unwrap();
        let mut cfg = small("point");
        cfg.gru = 0;
        cfg.embed.clear();
        cfg.latent = 0;
        let mut agent = Rl2::new(family.as_ref(), cfg, &default_device()).unwrap();
        assert_eq!(agent.algo(), "ppo");
        let (ro, _) = agent.collect().unwrap();
        for t in 0..60 {
            assert_eq!(ro.ends[t], (t + 1).is_multiple_of(20));
        }
        assert!(ro.rec.is_empty());
    }

    /// PPO learns: on one point task, 60k samples lift the test return well above the
    /// untrained policy's.
    #[test]
    fn ppo_learns_a_point_task() {
        let family = pure_family("point").unwrap();
        let mut cfg = small("point");
        cfg.gru = 0;
        cfg.embed.clear();
        cfg.latent = 0;
        cfg.ppo.hidden = vec![64, 64];
        cfg.ppo.envs = 8;
        cfg.ppo.clip = 0.2;
        cfg.ppo.epochs = 4;
        cfg.ppo.lr = 1e-3;
        cfg.meta.n_train = 1;
        cfg.meta.n_test = 1;
        cfg.meta.budget = 60_000;
        cfg.meta.eval_every = 1000;
        let mut agent = Rl2::new(family.as_ref(), cfg, &default_device()).unwrap();
        // The test task is the training task, so this measures learning, not transfer.
        let task = agent.run.tasks.train[0].clone();
        let before = agent
            .evaluate_tasks(std::slice::from_ref(&task), false, 0)
            .unwrap();
        while !agent.done() {
            agent.iteration().unwrap();
        }
        let after = agent
            .evaluate_tasks(std::slice::from_ref(&task), false, 0)
            .unwrap();
        let (b, a) = (before.final_stats().0, after.final_stats().0);
        assert!(
            a > b + 0.5 * b.abs() && a > b + 2.0,
            "before {b:.2}, after {a:.2}"
        );
    }

    /// The proof issue 13 asks for before anything recurrent: feed-forward PPO on one task,
    /// Gymnasium's pendulum (`m = l = 1`, `b = 0`), learns the swing-up. Long (300k samples,
    /// about 10 minutes): `cargo test --workspace --lib -- --ignored ppo_swings_up --nocapture`.
    #[test]
    #[ignore]
    fn ppo_swings_up_the_pendulum() {
        let family = pure_family("pendulum").unwrap();
        let mut cfg = Rl2Config::preset("reference", "pendulum", false).unwrap();
        // The common PPO settings for this problem (rl-baselines3-zoo's Pendulum-v1).
        cfg.ppo.hidden = vec![64, 64];
        cfg.ppo.gamma = 0.9;
        cfg.ppo.gae_lambda = 0.95;
        cfg.ppo.epochs = 10;
        cfg.ppo.minibatches = 32;
        cfg.ppo.lr = 1e-3;
        cfg.ppo.clip = 0.2;
        cfg.ppo.entropy_coef = 0.0;
        cfg.ppo.norm_obs = true;
        cfg.ppo.envs = 8;
        // rl-baselines3-zoo's value loss (squared error, no clipping around the old values)
        // and a learning rate decaying to zero: with the walker files' Huber and clipped
        // value loss, or a constant rate, the swing-up is found and then lost again.
        cfg.ppo.huber_value = false;
        cfg.ppo.clip_value = false;
        cfg.ppo.anneal_lr = true;
        cfg.meta.n_train = 1;
        cfg.meta.n_test = 1;
        cfg.meta.eval_episodes = 1;
        cfg.meta.budget = 300_000;
        cfg.meta.eval_every = 100;
        let mut agent = Rl2::new(family.as_ref(), cfg, &default_device()).unwrap();
        let nominal = Task {
            split: trmrl_envs::Split::Train,
            index: 0,
            params: vec![1.0, 1.0, 0.0],
        };
        agent.run.tasks.train = vec![nominal.clone()];
        let tasks: Vec<Task> = (0..10).map(|_| nominal.clone()).collect();
        let mut best = f64::NEG_INFINITY;
        while !agent.done() {
            let log = agent.iteration().unwrap();
            if log.iteration.is_multiple_of(25) {
                let r = agent.evaluate_tasks(&tasks, false, log.iteration).unwrap();
                let m = r.final_stats().0;
                best = best.max(m);
                println!("{} samples: test return {m:.1} (10 resets)", log.env_steps);
            }
        }
        let r = agent.evaluate_tasks(&tasks, false, 7).unwrap();
        let last = r.final_stats().0;
        println!(
            "final test return {last:.1} (best {best:.1}); a random policy scores about -1200"
        );
        assert!(last > -400.0, "no swing-up: {last:.1}");
    }
}
