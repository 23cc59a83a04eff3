//! Does an adaptive agent's latent carry *this* task? The crossed-latent test.
//!
//! An agent's adapted episode can beat its first (prior) episode for two reasons: the posterior
//! identifies the task and the policy acts on what it identified, or any posterior (narrow, near
//! the latents the policy was trained at) suits the policy better than a draw from the prior,
//! whatever task it came from. The second is no adaptation to the task. The test tells the two
//! apart by giving the last episode on task `i` the posterior of another task's context:
//!
//! ```text
//! n tasks, E episodes per task as in the meta-test protocol (meta::evaluate)
//! for each task i:  context_i = its first E-1 episodes of the protocol
//!                   q_i = (mean_i, var_i) = posterior(context_i);   eps_i ~ N(0, I)
//! for each task i, for each shift s in {0} ∪ S:   j = (i + s) mod n
//!     z = mean_j + sqrt(var_j) ⊙ eps_i                    (the same eps_i for every s)
//!     R_i(s) = return of one episode on task i from the protocol's last reset seed, with z
//! matched_i = R_i(0)    crossed_i = mean over s in S of R_i(s)
//! ```
//!
//! An agent whose policy ignores its latent (PEARL with `blind = true`) gives `matched = crossed`
//! exactly, whatever the separation of its posteriors.
//!
//! `matched - crossed`, paired over tasks, is what the latent's knowledge of the task is worth
//! to the policy; `crossed - first episode` is what a posterior of *some* task is worth over a
//! draw from the prior. The two add up to the protocol's adaptation gain. The context episodes,
//! their reset seeds, `eps_i` and the last reset seed are exactly those of
//! [`crate::meta::evaluate`] with the same seed, so `matched` is the protocol's adapted last
//! episode (tested), and the shifts change nothing but where the latent comes from.

use serde::{Deserialize, Serialize};
use trmrl_envs::{Env, Task, Transitions};
use trmrl_nn::rng::Rng;

use crate::eval::{Paired, eval_seed};
use crate::meta::{LatentPolicy, LatentSource, adapt_on_task, latent_from_noise, run_episode};

/// The crossed-latent test's returns and their paired comparisons (module docs).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CrossedReport {
    /// Task labels (`test/3`).
    pub tasks: Vec<String>,
    /// Episodes per task of the protocol (`E`); the context is the first `E - 1`.
    pub episodes: usize,
    /// The shifts `S`: task `i`'s crossed episodes use the posteriors of tasks `i + s mod n`.
    pub shifts: Vec<usize>,
    /// The first episode of each task (latent from the prior).
    pub first: Vec<f64>,
    /// `R_i(0)`: the last episode with the task's own posterior.
    pub matched: Vec<f64>,
    /// `crossed[i][k] = R_i(shifts[k])`.
    pub crossed: Vec<Vec<f64>>,
    /// Each task's posterior mean `mean_i` after its context.
    pub posterior_mean: Vec<Vec<f32>>,
    /// Each task's posterior variance `var_i` (per dimension) after its context.
    pub posterior_var: Vec<Vec<f32>>,
    /// How far apart the tasks' posteriors are: the between-task variance of `mean_i`, summed
    /// over the latent's dimensions, over the summed mean `var_i`. Near 0, every task gets
    /// nearly the same latent and crossing cannot matter; well above 1, the latents differ by
    /// more than their own noise, so a policy that ignores the difference ignores the task.
    /// None when every posterior is a point (all variances 0).
    pub separation: Option<f64>,
    /// `matched - mean_k crossed`, paired over tasks.
    pub matched_minus_crossed: Paired,
    /// `mean_k crossed - first`, paired over tasks.
    pub crossed_minus_first: Paired,
    /// `matched - first`: the protocol's adaptation gain, the sum of the two above.
    pub matched_minus_first: Paired,
}

impl CrossedReport {
    /// Per task, the mean return over the crossed latents.
    pub fn crossed_mean(&self) -> Vec<f64> {
        mean_per_task(&self.crossed)
    }
}

fn mean_per_task(rows: &[Vec<f64>]) -> Vec<f64> {
    rows.iter()
        .map(|r| r.iter().sum::<f64>() / r.len() as f64)
        .collect()
}

/// `count` shifts spread evenly over `1..n`: `round(k n / (count + 1))` for `k = 1..=count`,
/// without repeats. Fewer come back when `n - 1 < count`.
pub fn even_shifts(n: usize, count: usize) -> Vec<usize> {
    let mut out: Vec<usize> = (1..=count)
        .map(|k| ((k * n) as f64 / (count + 1) as f64).round() as usize)
        .filter(|&s| s >= 1 && s < n)
        .collect();
    out.dedup();
    out
}

/// [`CrossedReport::separation`] of the posteriors `(mean_i, var_i)`; None when every
/// posterior is a point (all variances 0).
pub fn separation(posts: &[(Vec<f32>, Vec<f32>)]) -> Option<f64> {
    let n = posts.len() as f64;
    let d = posts.first().map_or(0, |(m, _)| m.len());
    let (mut between, mut within) = (0.0, 0.0);
    for c in 0..d {
        let mean = posts.iter().map(|(m, _)| m[c] as f64).sum::<f64>() / n;
        between += posts
            .iter()
            .map(|(m, _)| (m[c] as f64 - mean).powi(2))
            .sum::<f64>()
            / n;
        within += posts.iter().map(|(_, v)| v[c] as f64).sum::<f64>() / n;
    }
    (within > 0.0).then(|| between / within)
}

/// The crossed-latent test on `tasks` (module docs), with the reset seeds and latent draws of
/// `meta::evaluate(.., episodes, Adaptive { prior_episodes: 1 }, seed)`.
pub fn crossed_latents(
    env: &mut dyn Env,
    tasks: &[Task],
    policy: &dyn LatentPolicy,
    episodes: usize,
    shifts: &[usize],
    seed: u64,
) -> Result<CrossedReport, String> {
    let n = tasks.len();
    if episodes < 2 {
        return Err(format!(
            "the crossed-latent test needs at least 2 episodes per task (a context and the episode it is crossed into), got {episodes}"
        ));
    }
    if n < 2 {
        return Err(format!(
            "the crossed-latent test needs at least 2 tasks to cross latents between, got {n}"
        ));
    }
    if policy.latent_dim() == 0 {
        return Err(
            "this agent has no latent (d = 0), so there is nothing to cross; the test applies to trmrl, trmrl-ls and pearl runs"
                .to_string(),
        );
    }
    if shifts.is_empty() || shifts.iter().any(|&s| s == 0 || s >= n) {
        return Err(format!(
            "shifts must be in 1..{n} (another task of the {n}), got {shifts:?}"
        ));
    }
    let ctx = episodes - 1;
    let last_seed = |i: usize| eval_seed(seed, (i * episodes + episodes) as u64);
    let mut scratch = Transitions::with_capacity(
        env.spec().obs_dim,
        env.spec().act_dim,
        env.spec().episode_len,
    );
    // First pass, exactly meta::evaluate: one stream over the tasks in order, the context
    // episodes, then the last episode with the task's own posterior (sample_latent's normals
    // drawn here so that the crossed episodes can reuse them).
    let mut rng = Rng::new(seed, 90);
    let mut first = Vec::with_capacity(n);
    let mut matched = Vec::with_capacity(n);
    let mut posts: Vec<(Vec<f32>, Vec<f32>)> = Vec::with_capacity(n);
    let mut noise: Vec<Vec<f32>> = Vec::with_capacity(n);
    for (i, task) in tasks.iter().enumerate() {
        env.set_task(task).map_err(|e| e.to_string())?;
        let mut k = (i * episodes) as u64;
        let mut seeds = || {
            k += 1;
            eval_seed(seed, k)
        };
        let (returns, seen) = adapt_on_task(
            env,
            policy,
            ctx,
            LatentSource::Adaptive { prior_episodes: 1 },
            true,
            &mut seeds,
            &mut rng,
        );
        first.push(returns[0]);
        let post = policy.posterior(&seen);
        let eps = rng.normals(policy.latent_dim());
        let z = latent_from_noise(&post.0, &post.1, &eps);
        scratch.clear();
        matched.push(run_episode(
            env,
            last_seed(i),
            policy,
            &z,
            true,
            &mut rng,
            &mut scratch,
        ));
        posts.push(post);
        noise.push(eps);
    }
    // Second pass: the same last episodes with the other tasks' posteriors. A deterministic
    // policy draws nothing from its generator, which is there for the interface only.
    let mut crossed = Vec::with_capacity(n);
    for (i, task) in tasks.iter().enumerate() {
        env.set_task(task).map_err(|e| e.to_string())?;
        let mut row = Vec::with_capacity(shifts.len());
        for &s in shifts {
            let (m, v) = &posts[(i + s) % n];
            let z = latent_from_noise(m, v, &noise[i]);
            scratch.clear();
            let mut unused = Rng::new(seed, 91);
            row.push(run_episode(
                env,
                last_seed(i),
                policy,
                &z,
                true,
                &mut unused,
                &mut scratch,
            ));
        }
        crossed.push(row);
    }
    let crossed_mean = mean_per_task(&crossed);
    Ok(CrossedReport {
        tasks: tasks.iter().map(Task::label).collect(),
        episodes,
        shifts: shifts.to_vec(),
        matched_minus_crossed: Paired::of(&matched, &crossed_mean),
        crossed_minus_first: Paired::of(&crossed_mean, &first),
        matched_minus_first: Paired::of(&matched, &first),
        first,
        matched,
        crossed,
        separation: separation(&posts),
        posterior_mean: posts.iter().map(|(m, _)| m.clone()).collect(),
        posterior_var: posts.iter().map(|(_, v)| v.clone()).collect(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::meta::evaluate;
    use trmrl_envs::TaskFamily;
    use trmrl_envs::point::PointFamily;

    /// A policy that heads for its latent's direction on a path bent by a swirl (so that its
    /// positions are never collinear): on the point family it gets close to the goal when the
    /// latent names the task's goal. Its posterior finds the goal angle whose distances best
    /// explain the context's rewards (`r = -|s' - g|`), as a trained encoder would from its
    /// own experience.
    struct Homing;

    impl LatentPolicy for Homing {
        fn latent_dim(&self) -> usize {
            2
        }

        fn posterior(&self, context: &Transitions) -> (Vec<f32>, Vec<f32>) {
            let misfit = |phi: f64| -> f64 {
                let g = [phi.cos(), phi.sin()];
                (0..context.len())
                    .map(|t| {
                        let (_, _, r, s, _) = context.get(t);
                        let d =
                            ((s[0] as f64 - g[0]).powi(2) + (s[1] as f64 - g[1]).powi(2)).sqrt();
                        (r as f64 + d).powi(2)
                    })
                    .sum()
            };
            let grid = 2000;
            let phi = (0..=grid)
                .map(|k| std::f64::consts::PI * k as f64 / grid as f64)
                .min_by(|a, b| misfit(*a).total_cmp(&misfit(*b)))
                .unwrap();
            (vec![phi.cos() as f32, phi.sin() as f32], vec![1e-6, 1e-6])
        }

        fn act(&self, obs: &[f32], z: &[f32], _det: bool, _rng: &mut Rng, out: &mut [f32]) {
            let norm = (z[0] * z[0] + z[1] * z[1]).sqrt().max(1e-6);
            out[0] = (0.7 * z[0] / norm - 0.5 * obs[1]).clamp(-1.0, 1.0);
            out[1] = (0.7 * z[1] / norm + 0.5 * obs[0]).clamp(-1.0, 1.0);
        }
    }

    #[test]
    fn separation_is_between_task_over_within_task_variance() {
        // Means 0 and 2 in one dimension (between-task variance 1), variances 0.5 and 1.5.
        let posts = vec![(vec![0.0], vec![0.5]), (vec![2.0], vec![1.5])];
        assert!((separation(&posts).unwrap() - 1.0).abs() < 1e-12);
        let same = vec![(vec![1.0, 3.0], vec![1.0, 1.0]); 4];
        assert_eq!(separation(&same), Some(0.0));
        let points = vec![(vec![0.0], vec![0.0]), (vec![1.0], vec![0.0])];
        assert_eq!(separation(&points), None);
    }

    #[test]
    fn even_shifts_spread_over_the_other_tasks() {
        assert_eq!(even_shifts(30, 5), vec![5, 10, 15, 20, 25]);
        assert_eq!(even_shifts(3, 5), vec![1, 2]);
        assert_eq!(even_shifts(2, 1), vec![1]);
    }

    #[test]
    fn matched_is_the_protocols_last_episode_and_crossing_costs_a_task_specific_policy() {
        let family = PointFamily::default();
        let set = family.sample_tasks(2, 6, 4);
        let mut env = family.make_env(&set.test[0]).unwrap();
        let shifts = even_shifts(6, 2);
        let r = crossed_latents(env.as_mut(), &set.test, &Homing, 3, &shifts, 7).unwrap();
        let protocol = evaluate(
            env.as_mut(),
            &set.test,
            &Homing,
            3,
            LatentSource::Adaptive { prior_episodes: 1 },
            7,
        )
        .unwrap();
        let last: Vec<f64> = protocol.returns.iter().map(|x| x[2]).collect();
        let first: Vec<f64> = protocol.returns.iter().map(|x| x[0]).collect();
        assert_eq!(r.matched, last);
        assert_eq!(r.first, first);
        assert_eq!(r.crossed.len(), 6);
        assert!(r.crossed.iter().all(|c| c.len() == 2));
        // Walking to another task's goal is worse on (nearly) every task.
        assert!(r.matched_minus_crossed.mean > 0.0, "{r:?}");
        assert!(r.matched_minus_crossed.better >= 5, "{r:?}");
        let sum = r.matched_minus_crossed.mean + r.crossed_minus_first.mean;
        assert!((sum - r.matched_minus_first.mean).abs() < 1e-9);
    }

    /// A pendulum policy whose torque depends on the state and on its latent, with a posterior
    /// read off the context's rewards: its returns change with the reset and with the latent.
    struct Reactive;

    impl LatentPolicy for Reactive {
        fn latent_dim(&self) -> usize {
            1
        }

        fn posterior(&self, context: &Transitions) -> (Vec<f32>, Vec<f32>) {
            let mean = context.rew.iter().sum::<f32>() / context.len() as f32;
            (vec![mean / 8.0], vec![0.01])
        }

        fn act(&self, obs: &[f32], z: &[f32], _det: bool, _rng: &mut Rng, out: &mut [f32]) {
            out[0] = (z[0] * obs[0] - 0.5 * obs[2]).clamp(-1.0, 1.0);
        }
    }

    /// The pendulum's starts depend on the reset seed (the point's do not), so this pins the
    /// seeds of every episode to the protocol's.
    #[test]
    fn matched_repeats_the_protocol_where_resets_depend_on_the_seed() {
        use trmrl_envs::pendulum::PendulumFamily;
        let family = PendulumFamily::default();
        let set = family.sample_tasks(2, 4, 9);
        let mut env = family.make_env(&set.test[0]).unwrap();
        for episodes in [2, 3] {
            let r =
                crossed_latents(env.as_mut(), &set.test, &Reactive, episodes, &[1, 3], 5).unwrap();
            let mut protocol = |seed| {
                let adaptive = LatentSource::Adaptive { prior_episodes: 1 };
                evaluate(env.as_mut(), &set.test, &Reactive, episodes, adaptive, seed)
                    .unwrap()
                    .returns
            };
            let (ours, other) = (protocol(5), protocol(6));
            let last: Vec<f64> = ours.iter().map(|x| x[episodes - 1]).collect();
            assert_eq!(r.matched, last);
            // Another seed gives other starts and other returns: the seeds matter here.
            assert_ne!(other, ours);
        }
    }

    #[test]
    fn refuses_what_it_cannot_cross() {
        let family = PointFamily::default();
        let set = family.sample_tasks(2, 3, 4);
        let mut env = family.make_env(&set.test[0]).unwrap();
        let err = crossed_latents(env.as_mut(), &set.test, &Homing, 1, &[1], 0).unwrap_err();
        assert!(err.contains("at least 2 episodes"), "{err}");
        let err = crossed_latents(env.as_mut(), &set.test[..1], &Homing, 3, &[1], 0).unwrap_err();
        assert!(err.contains("at least 2 tasks"), "{err}");
        let err = crossed_latents(env.as_mut(), &set.test, &Homing, 3, &[3], 0).unwrap_err();
        assert!(err.contains("shifts must be in 1..3"), "{err}");
    }
}
