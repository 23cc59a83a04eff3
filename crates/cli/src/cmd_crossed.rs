//! `trmrl crossed DIR`: whether an adaptive agent's latent carries the task it was inferred on.
//! Each held-out task's last episode is run again with the posteriors of other tasks' contexts
//! ([`trmrl_agents::crossed`]); a policy that uses what its latent says about the task does worse
//! with another task's latent.
//!
//! Writes `DIR/crossed-<split>.json` (returns and paired comparisons) and
//! `DIR/crossed-<split>.csv` (`task,source,return`: `first`, `matched`, or the shift `+s`). The
//! JSON also holds each task's normalized parameters (as the oracle sees them), to relate what a
//! crossing costs to how far apart the two tasks are. A run whose policy ignores its latent (PEARL
//! with `blind = true`) gives `matched = crossed` exactly.

use std::io::Write;
use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use clap::Args;
use trmrl_agents::crossed::{crossed_latents, even_shifts};
use trmrl_envs::oracle::ParamNormalizer;

use crate::cmd_eval::{Restored, Split, restore_run};

#[derive(Args, Debug)]
pub struct CrossedArgs {
    /// A run directory written by `trmrl train --algo trmrl|trmrl-ls|pearl`.
    pub dir: PathBuf,
    /// Which tasks: the held-out test tasks or the training tasks.
    #[arg(long, value_enum, default_value = "test")]
    pub tasks: Split,
    /// Use only the first N tasks of the split.
    #[arg(long)]
    pub max_tasks: Option<usize>,
    /// Episodes per task as in `trmrl eval`: the first `E - 1` are the context, the last is
    /// run with the task's own posterior and with the others'.
    #[arg(long, default_value_t = 3)]
    pub episodes: usize,
    /// How many other tasks' posteriors each task's last episode is run with (evenly spaced
    /// shifts over the task list).
    #[arg(long, default_value_t = 5)]
    pub shifts: usize,
    /// Seed of the resets and latent draws (as `trmrl eval --seed`: the matched episodes are
    /// that command's adapted last episodes).
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
}

pub fn run(args: CrossedArgs) -> Result<()> {
    if args.shifts == 0 {
        bail!("--shifts must be at least 1");
    }
    let Restored {
        algo,
        env_name,
        trainer,
        tasks,
        family,
    } = restore_run(&args.dir, args.tasks, args.max_tasks, None)?;
    let split = format!("{:?}", args.tasks).to_lowercase();
    let policy = match trainer.policy() {
        Some(p) if p.latent_dim() > 0 => p,
        _ => bail!(
            "crossed needs an agent with a latent it infers from a context (trmrl, trmrl-ls, pearl); {} is a {algo} run",
            args.dir.display()
        ),
    };
    let shifts = even_shifts(tasks.len(), args.shifts);
    let mut env = family.make_env(&tasks[0])?;
    let r = crossed_latents(
        env.as_mut(),
        &tasks,
        policy,
        args.episodes,
        &shifts,
        args.seed,
    )
    .map_err(anyhow::Error::msg)?;
    let crossed = r.crossed_mean();
    println!(
        "{algo} on {env_name}, {} {split} tasks: the last of {} episodes with the task's own posterior (matched) and with those of the tasks {} places on (crossed)",
        tasks.len(),
        args.episodes,
        shifts
            .iter()
            .map(|s| format!("+{s}"))
            .collect::<Vec<_>>()
            .join(", ")
    );
    println!(
        "{:<10} {:>7} {:>8} {:>8} | crossed, by shift",
        "task", "first", "matched", "crossed"
    );
    let csv_path = args.dir.join(format!("crossed-{split}.csv"));
    let mut csv = std::fs::File::create(&csv_path)
        .with_context(|| format!("writing {}", csv_path.display()))?;
    writeln!(csv, "task,source,return")?;
    for (i, task) in r.tasks.iter().enumerate() {
        writeln!(csv, "{task},first,{}", r.first[i])?;
        writeln!(csv, "{task},matched,{}", r.matched[i])?;
        for (s, x) in shifts.iter().zip(&r.crossed[i]) {
            writeln!(csv, "{task},+{s},{x}")?;
        }
        let cells: Vec<String> = r.crossed[i].iter().map(|x| format!("{x:6.1}")).collect();
        println!(
            "{task:<10} {:7.1} {:8.1} {:8.1} | {}",
            r.first[i],
            r.matched[i],
            crossed[i],
            cells.join(" ")
        );
    }
    let mean = |x: &[f64]| x.iter().sum::<f64>() / x.len() as f64;
    println!(
        "mean over tasks: first {:.1}, matched {:.1}, crossed {:.1}",
        mean(&r.first),
        mean(&r.matched),
        mean(&crossed)
    );
    println!(
        "separation of the tasks' posteriors (between-task variance of the means over the mean variance): {}",
        r.separation
            .map_or("- (every posterior is a point)".to_string(), |x| format!(
                "{x:.1}"
            ))
    );
    println!(
        "paired over tasks: matched minus crossed {} (what the latent's task is worth); crossed minus first {} (what some task's posterior is worth); matched minus first {}",
        r.matched_minus_crossed, r.crossed_minus_first, r.matched_minus_first
    );
    // The tasks' normalized parameters, to relate what a crossing costs to how far apart the
    // two tasks are in each kind of variation.
    let norm = ParamNormalizer::of(family.as_ref());
    let params: Vec<Vec<f32>> = tasks.iter().map(|t| norm.normalize(t)).collect();
    let path = args.dir.join(format!("crossed-{split}.json"));
    let json = serde_json::json!({
        "algo": algo, "env": env_name, "split": split, "seed": args.seed,
        "env_steps_trained": trainer.run().env_steps,
        "report": r,
        "param_names": norm.names, "params": params,
    });
    std::fs::write(&path, serde_json::to_string_pretty(&json)? + "\n")
        .with_context(|| format!("writing {}", path.display()))?;
    println!("wrote {} and {}", path.display(), csv_path.display());
    Ok(())
}
