//! `trmrl contrast DIR`: whether a trained agent's model and critic know how the value of the
//! next state changes with the action, measured by trying several actions from the same
//! simulator states of held-out tasks ([`trmrl_agents::contrast`]).
//!
//! Writes `DIR/contrast-<split>.json` with the scores for each source of actions
//! (`DIR/contrast-<split>-at-<run>.json` at the states of `--states-from <run>`).

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use clap::Args;
use trmrl_agents::contrast::{ActionSource, ContrastConfig, ContrastReport, ContrastScore, probe};

use crate::cmd_eval::{Restored, Split, restore_run};

#[derive(Args, Debug)]
pub struct ContrastArgs {
    /// A run directory written by `trmrl train --algo trmrl|trmrl-ls|pearl|sac-multitask|sac-oracle`.
    pub dir: PathBuf,
    /// Which tasks: the held-out test tasks or the training tasks.
    #[arg(long, value_enum, default_value = "test")]
    pub tasks: Split,
    /// Use only the first N tasks of the split.
    #[arg(long)]
    pub max_tasks: Option<usize>,
    /// Episodes per task as in `trmrl eval`; the actions are tried in the last one, with the
    /// posterior mean of the earlier ones as `z`.
    #[arg(long, default_value_t = 3)]
    pub episodes: usize,
    /// States per task, evenly spaced over that episode.
    #[arg(long, default_value_t = 20)]
    pub states: usize,
    /// Actions tried from each state.
    #[arg(long, default_value_t = 8)]
    pub actions: usize,
    /// Seed of the resets (as `trmrl eval --seed`) and of the tried actions.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Another run (on the same tasks) whose policy, at its prior mean latent, drives the
    /// episode the actions are tried in: scores several agents at the same states (a
    /// task-blind `sac-multitask` run's gait, for example).
    #[arg(long)]
    pub states_from: Option<PathBuf>,
}

/// Three decimals, none from 100 on (a model's reward differences can be off by hundreds).
fn num(x: f64) -> String {
    if x.abs() >= 100.0 {
        format!("{x:.0}")
    } else {
        format!("{x:.3}")
    }
}

/// `rel ± se, corr ± se, share, level` of one score.
fn cells(s: &Option<ContrastScore>) -> String {
    match s {
        Some(s) => {
            let se = |x: Option<f64>| x.map_or("-".to_string(), num);
            format!(
                "{:>7} ± {:<5} {:>6.3} ± {:<5} {:>6.4} {:>6}",
                num(s.rel),
                se(s.rel_se),
                s.corr,
                se(s.corr_se),
                s.share,
                num(s.level)
            )
        }
        None => format!("{:>44}", "-"),
    }
}

pub fn run(args: ContrastArgs) -> Result<()> {
    let Restored {
        algo,
        env_name,
        trainer,
        tasks,
        family,
    } = restore_run(&args.dir, args.tasks, args.max_tasks, None)?;
    let split = format!("{:?}", args.tasks).to_lowercase();
    let Some(policy) = trainer.policy() else {
        bail!(
            "contrast needs an agent that acts step by step (trmrl, trmrl-ls, pearl, sac-multitask, sac-oracle); {} is a {algo} run",
            args.dir.display()
        );
    };
    let driver_run = match &args.states_from {
        Some(dir) => {
            let other = restore_run(dir, args.tasks, args.max_tasks, None)?;
            if other.family.spec().obs_dim != family.spec().obs_dim {
                bail!(
                    "--states-from {} observes {} numbers per step and {} observes {}: drive with a run of the same observations (a sac-oracle run sees the task too)",
                    dir.display(),
                    other.family.spec().obs_dim,
                    args.dir.display(),
                    family.spec().obs_dim
                );
            }
            if other.tasks != tasks || other.env_name != env_name {
                bail!(
                    "--states-from {} has other {split} tasks than {}: both runs must be of the same family and task split",
                    dir.display(),
                    args.dir.display()
                );
            }
            Some(other)
        }
        None => None,
    };
    let driver = match &driver_run {
        Some(r) => Some(r.trainer.policy().with_context(|| {
            format!(
                "--states-from {} has no policy that acts step by step",
                args.states_from.as_ref().expect("set").display()
            )
        })?),
        None => None,
    };
    let mut env = family.make_env(&tasks[0])?;
    let mut reports: Vec<ContrastReport> = Vec::new();
    for source in [ActionSource::Policy, ActionSource::Uniform] {
        let cfg = ContrastConfig {
            episodes: args.episodes,
            states: args.states,
            actions: args.actions,
            source,
            seed: args.seed,
            states_from: args.states_from.as_ref().map(|d| d.display().to_string()),
        };
        reports
            .push(probe(env.as_mut(), &tasks, policy, driver, &cfg).map_err(anyhow::Error::msg)?);
    }
    if reports
        .iter()
        .all(|r| r.critic.is_none() && r.model_value.is_none())
    {
        bail!(
            "{algo} has neither a model nor a critic to probe; contrast applies to trmrl, trmrl-ls, pearl, sac-multitask and sac-oracle runs"
        );
    }
    let whose = match &args.states_from {
        Some(d) => format!(" driven by {}", d.display()),
        None => String::new(),
    };
    println!(
        "{algo} on {env_name}, {} {split} tasks: {} states of episode {}{whose} (z = posterior mean of the ones before), {} actions tried from each",
        tasks.len(),
        args.states,
        args.episodes,
        args.actions
    );
    println!(
        "rel: error of the differences between actions (1 = blind to the action); corr: their correlation (± jackknife error over tasks);"
    );
    println!(
        "share: part of the real spread that lies between actions; level: the aggregate error on the same rows"
    );
    println!(
        "{:<14} | {:^44} | {:^44}",
        "", "actions from the policy", "uniform actions"
    );
    let head = format!(
        "{:>15} {:>14} {:>6} {:>6}",
        "rel ± se", "corr ± se", "share", "level"
    );
    println!("{:<14} | {head} | {head}", "");
    let (p, u) = (&reports[0], &reports[1]);
    for (name, a, b) in [
        ("model value", &p.model_value, &u.model_value),
        ("model reward", &p.model_reward, &u.model_reward),
        ("model state", &p.model_state, &u.model_state),
        ("critic Q", &p.critic, &u.critic),
    ] {
        println!("{name:<14} | {} | {}", cells(a), cells(b));
    }
    // Scores at another run's states go to a file of their own, named after that run.
    let stem = match &args.states_from {
        Some(d) => format!(
            "contrast-{split}-at-{}",
            d.file_name()
                .map_or("other".into(), |n| n.to_string_lossy().into_owned())
        ),
        None => format!("contrast-{split}"),
    };
    let path = args.dir.join(format!("{stem}.json"));
    let json = serde_json::json!({
        "algo": algo, "env": env_name, "split": split,
        "env_steps_trained": trainer.run().env_steps,
        "policy": reports[0], "uniform": reports[1],
    });
    std::fs::write(&path, serde_json::to_string_pretty(&json)? + "\n")?;
    println!("wrote {}", path.display());
    Ok(())
}
