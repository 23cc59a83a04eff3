//! `trmrl specialists DIR`: how much knowing the task pays on a family. From a task-blind
//! `sac-multitask` run, SAC is fine-tuned on each of the first N tasks alone, and every
//! fine-tuned policy is scored on every one of those tasks ([`trmrl_agents::specialists`]).
//!
//! Writes `DIR/specialists-<split>[-from<K>][-prefill<N>].json` (the score matrix and the paired
//! comparisons; `K` and `N` from `--offset` and `--prefill` when not 0).

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use clap::Args;
use trmrl_agents::multitask_sac::MultitaskSacConfig;
use trmrl_agents::sac::Sac;
use trmrl_agents::specialists::{SpecialistsConfig, specialists};
use trmrl_nn::checkpoint::Checkpoint;

use crate::cmd_eval::{Restored, Split, restore_run};
use crate::cmd_meta::{CHECKPOINT, read_run_config, take_device};

#[derive(Args, Debug)]
pub struct SpecialistsArgs {
    /// A run directory written by `trmrl train --algo sac-multitask`.
    pub dir: PathBuf,
    /// Which tasks: the held-out test tasks or the training tasks.
    #[arg(long, value_enum, default_value = "test")]
    pub tasks: Split,
    /// Fine-tune on (and score on) the first N tasks of the split.
    #[arg(long, default_value_t = 6)]
    pub max_tasks: usize,
    /// Samples each specialist is fine-tuned for, warm-up included (one update per sample
    /// after it).
    #[arg(long, default_value_t = 15_000)]
    pub steps: u64,
    /// Samples of the specialist's own policy before its first update.
    #[arg(long, default_value_t = 1_000)]
    pub warmup: u64,
    /// Transitions of the run's own training data (uniform over its training tasks' replay,
    /// the same for every specialist) in each specialist's buffer from the start; 0: a fresh
    /// buffer.
    #[arg(long, default_value_t = 0)]
    pub prefill: usize,
    /// Skip the first K tasks of the split (so that two runs can cover different tasks).
    #[arg(long, default_value_t = 0)]
    pub offset: usize,
    /// Deterministic episodes per score.
    #[arg(long, default_value_t = 5)]
    pub episodes: usize,
    /// Seed of the fine-tuning and of the scores' resets.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
}

pub fn run(args: SpecialistsArgs) -> Result<()> {
    let (algo, table) = read_run_config(&args.dir)?;
    if algo != "sac-multitask" {
        bail!(
            "specialists starts from a task-blind policy: {} is a {algo} run, give a sac-multitask run",
            args.dir.display()
        );
    }
    let Restored {
        env_name,
        trainer,
        tasks,
        family,
        ..
    } = restore_run(
        &args.dir,
        args.tasks,
        Some(args.offset + args.max_tasks),
        None,
    )?;
    let split = format!("{:?}", args.tasks).to_lowercase();
    if tasks.len() <= args.offset {
        bail!(
            "--offset {} skips all {} {split} tasks of {}",
            args.offset,
            tasks.len(),
            args.dir.display()
        );
    }
    let tasks = tasks[args.offset..].to_vec();
    // The trainer holds every task's replay buffer: keep its count and the prefill, not it.
    let env_steps_trained = trainer.run().env_steps;
    let buffers = &trainer.run().buffers;
    if args.prefill > 0 && buffers.total() == 0 {
        bail!("{} has no replay data to prefill from", args.dir.display());
    }
    let prefill = if args.prefill > 0 {
        buffers.sample_pooled(args.prefill, &mut trmrl_nn::rng::Rng::new(args.seed, 7))
    } else {
        trmrl_nn::replay::Batch::empty(family.spec().obs_dim, family.spec().act_dim)
    };
    drop(trainer);
    let mut table = table;
    let device = take_device(&mut table)?;
    table.remove("family");
    let cfg: MultitaskSacConfig = table
        .try_into()
        .context("reading the run's config.toml as a sac-multitask configuration")?;
    let ck = Checkpoint::load(&args.dir.join(CHECKPOINT))
        .with_context(|| format!("{} has no usable checkpoint", args.dir.display()))?;
    let spec = family.spec();
    let base = || -> Result<Sac, String> {
        Sac::new(
            spec.obs_dim,
            spec.act_dim,
            cfg.sac.clone(),
            cfg.seed,
            &device,
        )
        .load(&ck, "sac/")
        .map_err(|e| format!("loading the task-blind policy: {e}"))
    };
    let sc = SpecialistsConfig {
        steps: args.steps,
        warmup: args.warmup,
        prefill: args.prefill,
        episodes: args.episodes,
        seed: args.seed,
    };
    println!(
        "sac-multitask on {env_name}: a specialist fine-tuned on each of {} {split} tasks (from {}) for {} samples, its buffer prefilled with {} of the run's own, each scored on all of them ({} episodes per score)",
        tasks.len(),
        tasks[0].label(),
        args.steps,
        args.prefill,
        args.episodes
    );
    let r = specialists(
        family.as_ref(),
        &tasks,
        &base,
        &cfg.sac,
        &prefill,
        &sc,
        &device,
        &mut |j, tuning| {
            println!(
                "  specialist of {} done (mean return of its fine-tuning episodes {tuning:.1})",
                tasks[j].label()
            )
        },
    )
    .map_err(anyhow::Error::msg)?;
    let cells = |row: &[f64]| {
        row.iter()
            .map(|x| format!("{x:7.1}"))
            .collect::<Vec<_>>()
            .join(" ")
    };
    println!(
        "{:<14} {} (scored on)",
        "tuned on",
        r.tasks
            .iter()
            .map(|t| format!("{t:>7}"))
            .collect::<Vec<_>>()
            .join(" ")
    );
    println!("{:<14} {}", "task-blind", cells(&r.base));
    for (j, row) in r.matrix.iter().enumerate() {
        println!("{:<14} {}", r.tasks[j], cells(row));
    }
    let mean = |x: &[f64]| x.iter().sum::<f64>() / x.len() as f64;
    println!(
        "mean over tasks: task-blind {:.1}, specialist on its own task {:.1}, on the others' {:.1}",
        mean(&r.base),
        mean(&r.specialist()),
        mean(&r.cross())
    );
    println!(
        "paired over tasks: own specialist minus the others' {} (what knowing the task is worth); the others' minus task-blind {} (what fine-tuning does by itself); own minus task-blind {}",
        r.specialist_minus_cross, r.cross_minus_base, r.specialist_minus_base
    );
    let mut stem = format!("specialists-{split}");
    if args.offset > 0 {
        stem += &format!("-from{}", args.offset);
    }
    if args.prefill > 0 {
        stem += &format!("-prefill{}", args.prefill);
    }
    let path = args.dir.join(format!("{stem}.json"));
    let json = serde_json::json!({
        "algo": algo, "env": env_name, "split": split,
        "env_steps_trained": env_steps_trained,
        "report": r,
    });
    std::fs::write(&path, serde_json::to_string_pretty(&json)? + "\n")
        .with_context(|| format!("writing {}", path.display()))?;
    println!("wrote {}", path.display());
    Ok(())
}
