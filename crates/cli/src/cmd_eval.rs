//! `trmrl eval DIR --tasks test --episodes E`: the meta-test protocol on a trained run's
//! checkpoint, task by task, next to two references on the same tasks and reset seeds: the same
//! agent with its latent fixed at zero (no adaptation) and a uniformly random policy. Draws
//! one task's last adapted episode (frame strip and GIF).
//!
//! Writes `DIR/eval-<split>.csv` (`task,mode,episode,return`, then a column per measure of the
//! environment, the walker's `speed`: its mean over the episode) and `DIR/eval-<split>.json`
//! (means), and `DIR/eval-<split>-<task>.png` / `.gif`. Where the family has a parameter
//! `target_<measure>` that varies over the tasks (the walker's `target_speed` in the `speed`
//! family), it also prints how closely each episode's measure follows that target.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use clap::{Args, ValueEnum};
use trmrl_agents::eval::{Paired, Summary, Tracking, draw_seeds, to_env_action};
use trmrl_agents::meta::{
    LatentPolicy, LatentSource, MetaTrainer, TestReport, adapt_on_task, evaluate,
};
use trmrl_agents::multitask_sac::MultitaskSacConfig;
use trmrl_envs::{Env, Task, TaskFamily, Transitions};
use trmrl_experiments::fsio::write_atomic;
use trmrl_nn::checkpoint::Checkpoint;
use trmrl_nn::rng::Rng;

use crate::cmd_meta::{CHECKPOINT, build, read_run_config};

#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum Split {
    Test,
    Train,
}

#[derive(Args, Debug)]
pub struct EvalArgs {
    /// A run directory written by `trmrl train --algo trmrl|trmrl-ls|pearl`.
    pub dir: PathBuf,
    /// Which tasks: the held-out test tasks or the training tasks.
    #[arg(long, value_enum, default_value = "test")]
    pub tasks: Split,
    /// Episodes per task; the first uses `z` from the prior, each later one the posterior.
    #[arg(long, default_value_t = 3)]
    pub episodes: usize,
    /// Evaluate only the first N tasks of the split.
    #[arg(long)]
    pub max_tasks: Option<usize>,
    /// Draw this task's last episode (index in the split).
    #[arg(long, default_value_t = 0)]
    pub draw: usize,
    /// Seed of the evaluation's resets and latents. A run's own evaluations during training
    /// use the run's seed, so `--seed` equal to it (the default 1 on a seed-1 run) repeats
    /// the test resets and latent draws of training, and after the last update reproduces
    /// its last evaluation exactly (seen for TRMRL, RL^2 and VariBAD seed-1 runs). The point
    /// family's resets do not depend on the seed at all.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// `sac-oracle` only: scale its task inputs by this factor instead of the run's own
    /// `oracle_scale`. `0` shows every task as the family's mean task: the test of whether the
    /// oracle uses what it is told. Files are named `eval-<split>-oracle-scale<X>.*`.
    #[arg(long)]
    pub oracle_scale: Option<f32>,
    /// Another run directory evaluated before on the same split (its `eval-<split>.csv`):
    /// prints this run's last adapted episode minus that run's, paired by task, and the same
    /// for the mean over all episodes (that run's episodes 1 to `--episodes` of this
    /// evaluation; it may have more); repeat the
    /// flag for several runs. Both runs' episodes start from the same reset seeds when they
    /// were evaluated with the same `--seed`, so the pairing removes the spread between tasks
    /// and start states.
    #[arg(long)]
    pub against: Vec<PathBuf>,
}

/// Uniform actions in the unit box, whatever the latent.
struct RandomPolicy {
    act_dim: usize,
}

impl LatentPolicy for RandomPolicy {
    fn latent_dim(&self) -> usize {
        1
    }

    fn posterior(&self, _: &Transitions) -> (Vec<f32>, Vec<f32>) {
        (vec![0.0], vec![1.0])
    }

    fn act(&self, _: &[f32], _: &[f32], _: bool, rng: &mut Rng, out: &mut [f32]) {
        debug_assert_eq!(out.len(), self.act_dim);
        out.iter_mut().for_each(|a| *a = rng.uniform(-1.0, 1.0));
    }
}

/// The evaluation file `--against DIR` reads, `DIR/eval-<split>.csv`; a missing one is an
/// error naming the command that writes it.
fn against_csv(dir: &std::path::Path, split: &str) -> Result<PathBuf> {
    let path = dir.join(format!("eval-{split}.csv"));
    if !path.is_file() {
        bail!(
            "--against needs {}: run `trmrl eval {}` first",
            path.display(),
            dir.display()
        );
    }
    Ok(path)
}

/// Whether the evaluation file at `path` holds an adapted episode `j` (of any task): an error
/// naming the fix when it does not.
fn has_episode(path: &std::path::Path, j: usize) -> Result<()> {
    let mut reader =
        csv::Reader::from_path(path).with_context(|| format!("reading {}", path.display()))?;
    let j = j.to_string();
    for row in reader.records() {
        let row = row.with_context(|| format!("reading {}", path.display()))?;
        if row.get(1) == Some("adapted") && row.get(2) == Some(j.as_str()) {
            return Ok(());
        }
    }
    bail!(
        "{} lacks adapted episode {j}: evaluate both runs with the same --tasks and --episodes",
        path.display()
    )
}

/// Another run's adapted returns per task from `dir/eval-<split>.csv`, in the order of
/// `tasks`: the last episode's and the mean over all `episodes`. An error names the missing
/// file, task or episode.
fn other_returns(
    dir: &std::path::Path,
    split: &str,
    tasks: &[String],
    episodes: usize,
) -> Result<(Vec<f64>, Vec<f64>)> {
    let path = against_csv(dir, split)?;
    let mut reader =
        csv::Reader::from_path(&path).with_context(|| format!("reading {}", path.display()))?;
    let mut seen: std::collections::HashMap<String, Vec<Option<f64>>> =
        std::collections::HashMap::new();
    for row in reader.records() {
        let row = row.with_context(|| format!("reading {}", path.display()))?;
        if row.get(1) != Some("adapted") {
            continue;
        }
        let j: usize = match row.get(2).and_then(|j| j.parse().ok()) {
            Some(j) if j < episodes => j,
            _ => continue,
        };
        let r: f64 = row
            .get(3)
            .unwrap_or("")
            .parse()
            .with_context(|| format!("a return in {}", path.display()))?;
        seen.entry(row.get(0).unwrap_or("").to_string())
            .or_insert_with(|| vec![None; episodes])[j] = Some(r);
    }
    let mut last = Vec::with_capacity(tasks.len());
    let mut mean = Vec::with_capacity(tasks.len());
    for t in tasks {
        let returns = seen
            .get(t)
            .map(|rs| rs.iter().copied().collect::<Option<Vec<f64>>>());
        let Some(Some(rs)) = returns else {
            bail!(
                "{} lacks adapted episodes 0..{episodes} of task {t}: evaluate both runs with the same --tasks and --episodes",
                path.display()
            );
        };
        last.push(rs[episodes - 1]);
        mean.push(rs.iter().sum::<f64>() / episodes as f64);
    }
    Ok((last, mean))
}

fn mean_of(r: &TestReport, j: usize) -> f64 {
    r.episode_stats(j).0
}

/// Measure `i` of episode `j` on every task of `r`.
fn measured(r: &TestReport, i: usize, j: usize) -> Vec<f64> {
    r.measured.iter().map(|m| m[j][i]).collect()
}

/// Prints each of the environment's measures `names` (means over tasks per episode), and where
/// the family has a parameter `target_<measure>` that varies over the tasks, how closely each
/// episode follows it ([`Tracking`]): whether the agent finds a goal that only the reward
/// shows. A report without measures (a recurrent agent's own trials) is left out. Returns the
/// same numbers for the JSON summary.
fn report_measures(
    names: &[&str],
    tasks: &[Task],
    family: &dyn TaskFamily,
    reports: [(&str, &str, &TestReport); 3],
) -> serde_json::Value {
    let params = family.params();
    let fmt = |xs: &[f64]| {
        xs.iter()
            .map(|x| format!("{x:.2}"))
            .collect::<Vec<_>>()
            .join(" -> ")
    };
    let mut out = serde_json::Map::new();
    for (i, name) in names.iter().enumerate() {
        let have: Vec<(&str, &str, &TestReport)> = reports
            .iter()
            .copied()
            .filter(|(_, _, r)| r.measure_names.get(i).map(String::as_str) == Some(*name))
            .filter(|(_, _, r)| r.measured.len() == tasks.len())
            .collect();
        if have.is_empty() {
            continue;
        }
        let goal = format!("target_{name}");
        let target: Option<(usize, Vec<f64>)> = params
            .iter()
            .position(|p| p.name == goal && p.range.0 < p.range.1)
            .map(|p| (p, tasks.iter().map(|t| t.params[p]).collect()));
        let (mut means, mut tracks) = (Vec::new(), Vec::new());
        let mut entry = serde_json::Map::new();
        for (label, key, r) in &have {
            // Every episode for the adapted agent, the last one for the references.
            let eps: Vec<usize> = if *label == "adapted" {
                (0..r.episodes()).collect()
            } else {
                vec![r.episodes() - 1]
            };
            let m: Vec<f64> = eps
                .iter()
                .map(|&j| Summary::of(&measured(r, i, j)).mean)
                .collect();
            means.push(format!("{label} {}", fmt(&m)));
            let mut e = serde_json::json!({ "mean_per_episode": m });
            if let Some((_, t)) = &target {
                let tr: Vec<Tracking> = eps
                    .iter()
                    .map(|&j| Tracking::of(&measured(r, i, j), t))
                    .collect();
                let col = |f: fn(&Tracking) -> f64| fmt(&tr.iter().map(f).collect::<Vec<_>>());
                tracks.push(format!(
                    "{label} miss {}, slope {}, correlation {}",
                    col(|t| t.miss),
                    col(|t| t.slope),
                    col(|t| t.corr)
                ));
                e["tracking"] = serde_json::json!(tr);
            }
            entry.insert(key.to_string(), e);
        }
        println!("{name}, mean over tasks: {}", means.join("; "));
        if let Some((p, t)) = &target {
            println!(
                "{name} against each task's {goal} ({}): {} (slope 1: follows the target, 0: one {name} for every task)",
                params[*p].distribution,
                tracks.join("; ")
            );
            entry.insert("target".into(), serde_json::json!(goal));
            entry.insert("targets".into(), serde_json::json!(t));
        }
        out.insert(name.to_string(), serde_json::Value::Object(entry));
    }
    serde_json::Value::Object(out)
}

/// A trained run restored from its checkpoint, with the tasks and the family (as the agent
/// observes it) that it is tested on.
pub struct Restored {
    pub algo: String,
    pub env_name: String,
    pub trainer: Box<dyn MetaTrainer>,
    pub tasks: Vec<Task>,
    pub family: Box<dyn TaskFamily>,
}

/// Restores the run in `dir` and picks its tasks of `split` (the first `max_tasks`);
/// `oracle_scale` replaces a `sac-oracle` run's own scale of its task inputs.
pub fn restore_run(
    dir: &Path,
    split: Split,
    max_tasks: Option<usize>,
    oracle_scale: Option<f32>,
) -> Result<Restored> {
    let (algo, table) = read_run_config(dir)?;
    if oracle_scale.is_some() && algo != "sac-oracle" {
        bail!(
            "--oracle-scale applies to sac-oracle runs only; {} is a {algo} run",
            dir.display()
        );
    }
    let env_name = crate::cmd_meta::meta_env(&table);
    let mut table_for_eval = table.clone();
    table_for_eval.remove("device");
    let family_table = table_for_eval.remove("family");
    let mut trainer = build(&algo, table)?;
    let ck = Checkpoint::load(&dir.join(CHECKPOINT))
        .with_context(|| format!("{} has no usable checkpoint", dir.display()))?;
    trainer.restore(&ck)?;
    let run = trainer.run();
    let mut tasks: Vec<Task> = match split {
        Split::Test => run.tasks.test.clone(),
        Split::Train => run.tasks.train.clone(),
    };
    if let Some(n) = max_tasks {
        tasks.truncate(n);
    }
    if tasks.is_empty() {
        bail!(
            "no {} tasks to evaluate in {} (its split is empty, or --max-tasks is 0)",
            format!("{split:?}").to_lowercase(),
            dir.display()
        );
    }
    let family = crate::cmd_meta::family_of(&env_name, family_table)?;
    // The oracle acts on observations that carry the task, as in training.
    let family: Box<dyn TaskFamily> = if algo == "sac-oracle" {
        let mut cfg: MultitaskSacConfig = table_for_eval
            .try_into()
            .context("reading the oracle's config.toml")?;
        if let Some(x) = oracle_scale {
            if !(x >= 0.0 && x.is_finite()) {
                bail!("--oracle-scale must be finite and >= 0, got {x}");
            }
            cfg.oracle_scale = x;
        }
        cfg.observed_family(family).map_err(anyhow::Error::msg)?
    } else {
        family
    };
    Ok(Restored {
        algo,
        env_name,
        trainer,
        tasks,
        family,
    })
}

pub fn run(args: EvalArgs) -> Result<()> {
    if args.episodes == 0 {
        bail!("--episodes must be at least 1");
    }
    // Refuse a missing --against file before the minutes of evaluation, not after them.
    let base_split = format!("{:?}", args.tasks).to_lowercase();
    for other in &args.against {
        against_csv(other, &base_split)?;
    }
    let Restored {
        algo,
        env_name,
        mut trainer,
        tasks,
        family,
    } = restore_run(&args.dir, args.tasks, args.max_tasks, args.oracle_scale)?;
    let env_steps_trained = trainer.run().env_steps;
    if args.draw >= tasks.len() {
        bail!(
            "--draw {} but only {} tasks are evaluated",
            args.draw,
            tasks.len()
        );
    }
    let mut env = family.make_env(&tasks[0])?;
    let spec = env.spec().clone();
    let adaptive = LatentSource::Adaptive { prior_episodes: 1 };
    // Recurrent agents test in their own trials (their length is the run's), against the same
    // agent with its memory reset before every step.
    let recurrent_agent = trainer.policy().is_none();
    let recurrent = if recurrent_agent {
        let adapted = trainer
            .test_trials(&tasks, false, args.seed)
            .context("this agent has neither a latent policy nor trials")?
            .map_err(anyhow::Error::msg)?;
        let forget = trainer
            .test_trials(&tasks, true, args.seed)
            .context("this agent has neither a latent policy nor trials")?
            .map_err(anyhow::Error::msg)?;
        Some((adapted, forget))
    } else {
        None
    };
    let e = match &recurrent {
        Some((a, _)) => a.episodes(),
        None => args.episodes,
    };
    for other in &args.against {
        has_episode(&against_csv(other, &base_split)?, e - 1)?;
    }
    let eval = |env: &mut dyn Env, p: &dyn LatentPolicy, src| {
        evaluate(env, &tasks, p, e, src, args.seed).map_err(anyhow::Error::msg)
    };
    let (adapted, zero) = match recurrent {
        Some(pair) => pair,
        None => {
            let policy = trainer.policy().expect("latent policy");
            (
                eval(env.as_mut(), policy, adaptive)?,
                eval(env.as_mut(), policy, LatentSource::Zero)?,
            )
        }
    };
    let random = eval(
        env.as_mut(),
        &RandomPolicy {
            act_dim: spec.act_dim,
        },
        LatentSource::Zero,
    )?;

    let mut split = base_split.clone();
    if let Some(x) = args.oracle_scale {
        split = format!("{split}-oracle-scale{x}");
    }
    let csv_path = args.dir.join(format!("eval-{split}.csv"));
    // Built in memory and written atomically with the JSON below, so that a reader beside a
    // running evaluation (`compare --plot-only`, `--against`) never sees half a file.
    let mut csv = String::new();
    // The environment's measures (the walker's speed) as further columns, blank where an agent
    // tests in its own trials and measures nothing.
    let names = env.measure_names();
    let header: String = names.iter().map(|n| format!(",{n}")).collect();
    writeln!(csv, "task,mode,episode,return{header}")?;
    println!(
        "{algo} on {env_name}, {} {split} tasks, {e} episodes each (first from the prior):",
        tasks.len()
    );
    let eps: Vec<String> = (0..e).map(|j| format!("ep{j}")).collect();
    println!("{:<10} {} | z = 0 | random", "task", eps.join("   "));
    for (k, task) in adapted.tasks.iter().enumerate() {
        for (mode, rep) in [("adapted", &adapted), ("zero", &zero), ("random", &random)] {
            for (j, r) in rep.returns[k].iter().enumerate() {
                let cells: String = (0..names.len())
                    .map(|i| match rep.measured.get(k) {
                        Some(m) => format!(",{}", m[j][i]),
                        None => ",".to_string(),
                    })
                    .collect();
                writeln!(csv, "{task},{mode},{j},{r}{cells}")?;
            }
        }
        let cells: Vec<String> = adapted.returns[k]
            .iter()
            .map(|r| format!("{r:6.1}"))
            .collect();
        println!(
            "{task:<10} {} | {:6.1} | {:6.1}",
            cells.join(" "),
            zero.returns[k][e - 1],
            random.returns[k][e - 1]
        );
    }
    let per_ep: Vec<f64> = (0..e).map(|j| mean_of(&adapted, j)).collect();
    let last_of = |r: &TestReport| r.returns.iter().map(|x| x[e - 1]).collect::<Vec<f64>>();
    let (ours, zero_last) = (last_of(&adapted), last_of(&zero));
    let (a, z, r) = (
        Summary::of(&ours),
        Summary::of(&zero_last),
        Summary::of(&last_of(&random)),
    );
    println!(
        "mean over tasks: adapted {} (last {:.1} ± {:.1}); z = 0 {:.1} ± {:.1}; random {:.1} ± {:.1}",
        per_ep
            .iter()
            .map(|m| format!("{m:.1}"))
            .collect::<Vec<_>>()
            .join(" -> "),
        a.mean,
        a.std,
        z.mean,
        z.std,
        r.mean,
        r.std
    );
    // Paired by task (same tasks, same reset seeds): what adaptation buys over the prior mean
    // and over the first episode, free of the spread between tasks.
    let first: Vec<f64> = adapted.returns.iter().map(|x| x[0]).collect();
    let over_zero = Paired::of(&ours, &zero_last);
    let over_first = Paired::of(&ours, &first);
    println!(
        "paired over tasks: last episode minus z = 0 {over_zero}; last minus first episode {over_first}"
    );
    // The mean over all episodes is the steadier comparison of agents that do not adapt
    // (task-blind or told the task), whose episodes differ by noise only.
    let ours_mean: Vec<f64> = adapted
        .returns
        .iter()
        .map(|x| x.iter().sum::<f64>() / e as f64)
        .collect();
    let mut against = Vec::new();
    for other in &args.against {
        let (theirs, theirs_mean) = other_returns(other, &base_split, &adapted.tasks, e)?;
        let p = Paired::of(&ours, &theirs);
        let m = Paired::of(&ours_mean, &theirs_mean);
        println!(
            "paired over tasks: last episode minus {}'s {p}; mean of {e} episodes minus theirs {m}",
            other.display()
        );
        against.push(serde_json::json!({
            "run": other.display().to_string(), "last_minus_other": p, "mean_minus_other": m,
        }));
    }
    let measures = report_measures(
        names,
        &tasks,
        family.as_ref(),
        [
            ("adapted", "adapted", &adapted),
            ("z = 0", "zero_latent", &zero),
            ("random", "random", &random),
        ],
    );
    let summary = serde_json::json!({
        "algo": algo, "env": env_name, "split": split, "tasks": tasks.len(), "episodes": e,
        "seed": args.seed,
        "measures": measures,
        "env_steps_trained": env_steps_trained,
        "adapted_mean_per_episode": per_ep,
        "adapted_last": a, "zero_latent_last": z, "random_last": r,
        "last_minus_zero_latent": over_zero, "last_minus_first": over_first,
        "against": against,
    });
    write_atomic(&csv_path, csv.as_bytes())?;
    write_atomic(
        &args.dir.join(format!("eval-{split}.json")),
        (serde_json::to_string_pretty(&summary)? + "\n").as_bytes(),
    )?;

    // The drawn task: the same protocol, recording the last episode's frames.
    let task = &tasks[args.draw];
    let (frames, ret) = if trainer.policy().is_none() {
        trainer
            .draw_trial(task, args.seed)
            .context("this agent has neither a latent policy nor trials")?
            .map_err(anyhow::Error::msg)?
    } else {
        let policy = trainer.policy().expect("latent policy");
        env.set_task(task)?;
        let mut rng = Rng::new(args.seed, 91);
        let mut seeds = draw_seeds(args.seed);
        let (_, seen) = adapt_on_task(
            env.as_mut(),
            policy,
            e - 1,
            adaptive,
            true,
            &mut seeds,
            &mut rng,
        );
        let z = if seen.is_empty() {
            rng.normals(policy.latent_dim())
        } else {
            let (m, v) = policy.posterior(&seen);
            trmrl_agents::meta::sample_latent(&m, &v, &mut rng)
        };
        let mut obs = vec![0.0; spec.obs_dim];
        let mut unit = vec![0.0; spec.act_dim];
        let mut act = vec![0.0; spec.act_dim];
        env.reset(seeds(), &mut obs);
        let mut frames = vec![env.frame()];
        let mut ret = 0.0;
        for _ in 0..spec.episode_len {
            policy.act(&obs, &z, true, &mut rng, &mut unit);
            to_env_action(&spec, &unit, &mut act);
            let out = env.step(&act, &mut obs);
            ret += out.reward as f64;
            frames.push(env.frame());
            if out.terminated {
                break;
            }
        }
        (frames, ret)
    };
    let stem = format!("eval-{split}-{}", args.draw);
    let strip: Vec<_> = (0..6)
        .map(|i| frames[i * (frames.len() - 1) / 5].clone())
        .collect();
    let png = args.dir.join(format!("{stem}.png"));
    trmrl_envs::draw::frame_strip(&strip, &png, 6, 240)?;
    let gif = args.dir.join(format!("{stem}.gif"));
    let every2: Vec<_> = frames.iter().step_by(2).cloned().collect();
    let delay = (2.0 * spec.control_dt * 1000.0).round().clamp(20.0, 1000.0) as u32;
    trmrl_envs::draw::animated_gif(&every2, &gif, 320, delay)?;
    let zero_rows = if recurrent_agent {
        " (`zero` rows: memory reset before every step)"
    } else {
        ""
    };
    println!(
        "drew {} (episode {e} after adaptation, return {ret:.1}): {}, {}; per-task returns in {}{zero_rows}",
        task.label(),
        png.display(),
        gif.display(),
        csv_path.display()
    );
    Ok(())
}
