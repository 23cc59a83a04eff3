//! `trmrl train --algo trmrl|trmrl-ls|pearl|rl2|ppo|sac-multitask|sac-oracle`: meta-RL training
//! (and the multi-task reference agents, on the same protocol) on a task family.
//!
//! ```text
//! trmrl train --algo trmrl --env walker --preset cpu --seed 0 --out runs/trmrl-walker-s0
//! trmrl train --algo trmrl-ls --env point --config my.toml --set meta.budget=20000 --out runs/x
//! trmrl train --resume runs/trmrl-walker-s0          # continues a killed run exactly
//! ```
//!
//! The configuration is the preset's (`walker` by default on the walker, `cpu` on the small
//! families and as the cheaper walker setting, `paper` for the authors' numbers),
//! overridden by the `--config` file's keys, then by `--set key=value` (dotted keys reach
//! nested tables, e.g. `--set meta.budget=100000 --set sac.hidden=[64,64]`), then by `--seed`.
//! The output directory holds
//! - `config.toml`: the full resolved configuration with `algo` on top (`--resume` reads it),
//! - `progress.csv`: a row per iteration, header
//!   `env_steps,iteration,test_return_mean,test_return_std,train_return_mean,test_prior_mean,grad_steps,<losses>,wall_s`
//!   (test columns empty between evaluations; `test_return_*` is the last adaptation episode,
//!   `test_prior_mean` the first, `z` from the prior),
//! - `evals.csv`: every test episode's return (`iteration,env_steps,task,episode,return`),
//! - `checkpoint.bin`: everything needed to continue, written atomically between iterations,
//! - `curve.png`: test return against environment samples,
//! - `diagnostics.png`: the diagnostics columns against samples (agents with a latent),
//! - `summary.json`: written when the budget is reached.
//!
//! Resuming drops the rows written after the checkpoint (they are recomputed with the same
//! numbers on one thread) and continues.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result, bail};
use indicatif::{ProgressBar, ProgressStyle};
use serde::Serialize;
use trmrl_agents::meta::{IterationLog, MetaConfig, MetaTrainer};
use trmrl_agents::multitask_sac::{MultitaskSac, MultitaskSacConfig};
use trmrl_agents::pearl::{Pearl, PearlConfig};
use trmrl_agents::rl2::{Rl2, Rl2Config};
use trmrl_agents::trmrl::{ModelLoss, Trmrl, TrmrlConfig};
use trmrl_agents::varibad::{Varibad, VaribadConfig};
use trmrl_envs::TaskFamily;
use trmrl_nn::checkpoint::{Checkpoint, write_atomic};
use trmrl_nn::device::device_named;
use trmrl_walker::WalkerConfig;

use crate::plot::{BandPlot, BandSeries};

pub const CONFIG: &str = "config.toml";
pub const PROGRESS: &str = "progress.csv";
pub const EVALS: &str = "evals.csv";
pub const CHECKPOINT: &str = "checkpoint.bin";
pub const CURVE: &str = "curve.png";
pub const DIAGNOSTICS: &str = "diagnostics.png";
pub const SUMMARY: &str = "summary.json";

/// The meta-RL algorithms.
pub const ALGOS: [&str; 8] = [
    "trmrl",
    "trmrl-ls",
    "pearl",
    "rl2",
    "varibad",
    "ppo",
    "sac-multitask",
    "sac-oracle",
];

/// What `trmrl train` hands over for a meta-RL run.
pub struct MetaArgs {
    pub algo: String,
    pub env: Option<String>,
    pub preset: Option<String>,
    pub config: Option<PathBuf>,
    pub set: Vec<String>,
    pub seed: Option<u64>,
    pub out: Option<PathBuf>,
    pub resume: Option<PathBuf>,
    pub quiet: bool,
    pub max_iterations: Option<u64>,
    /// With `resume`: the new, larger `meta.budget`.
    pub extend_to: Option<u64>,
}

/// Deep merge: keys of `over` replace those of `base`; tables merge recursively.
fn merge(base: &mut toml::Table, over: toml::Table) {
    for (k, v) in over {
        match (base.get_mut(&k), v) {
            (Some(toml::Value::Table(b)), toml::Value::Table(o)) => merge(b, o),
            (_, v) => {
                base.insert(k, v);
            }
        }
    }
}

/// `a.b.c=value` as a nested table; the value is TOML (`3`, `[64, 64]`, `"x"`) or else a bare
/// string.
fn parse_set(item: &str) -> Result<toml::Table> {
    let (key, value) = item
        .split_once('=')
        .with_context(|| format!("--set '{item}': expected key=value, e.g. meta.budget=100000"))?;
    let value: toml::Value = toml::from_str::<toml::Table>(&format!("v = {value}"))
        .ok()
        .and_then(|mut t| t.remove("v"))
        .unwrap_or_else(|| toml::Value::String(value.to_string()));
    let mut keys: Vec<&str> = key.trim().split('.').collect();
    let last = keys
        .pop()
        .filter(|k| !k.is_empty())
        .with_context(|| format!("--set '{item}': empty key"))?;
    let mut table = toml::Table::new();
    table.insert(last.to_string(), value);
    for k in keys.into_iter().rev() {
        let mut outer = toml::Table::new();
        outer.insert(k.to_string(), toml::Value::Table(table));
        table = outer;
    }
    Ok(table)
}

fn to_table<T: Serialize>(cfg: &T) -> Result<toml::Table> {
    toml::Table::try_from(cfg).context("serializing the configuration")
}

/// The preset for `algo` on `env`, as a table.
fn preset_table(algo: &str, preset: &str, env: &str) -> Result<toml::Table> {
    match algo {
        "trmrl" | "trmrl-ls" => {
            let mut cfg = TrmrlConfig::preset(preset, env).map_err(anyhow::Error::msg)?;
            if algo == "trmrl-ls" {
                cfg.model_loss = ModelLoss::Ls;
            }
            to_table(&cfg)
        }
        "pearl" => to_table(&PearlConfig::preset(preset, env).map_err(anyhow::Error::msg)?),
        "sac-multitask" | "sac-oracle" => to_table(
            &MultitaskSacConfig::preset(preset, env, algo == "sac-oracle")
                .map_err(anyhow::Error::msg)?,
        ),
        "rl2" | "ppo" => {
            to_table(&Rl2Config::preset(preset, env, algo == "rl2").map_err(anyhow::Error::msg)?)
        }
        "varibad" => to_table(&VaribadConfig::preset(preset, env).map_err(anyhow::Error::msg)?),
        other => bail!(
            "unknown meta-RL algorithm '{other}'; choose one of {}",
            ALGOS.join(", ")
        ),
    }
}

/// The walker settings of a run's `[family]` table: `preset` (`paper`, the default, `wide` or
/// `speed`; see [`WalkerConfig::preset`]) and then any field of [`WalkerConfig`] on top, e.g.
/// `--set family.preset=wide` or `--set family.slope_range=[-0.3,0.3]`. The task counts are
/// `meta.n_train` and `meta.n_test`, not keys of this table. Returns the preset's name too.
fn walker_settings(env: &str, value: toml::Value) -> Result<(String, WalkerConfig)> {
    if env != "walker" {
        bail!(
            "family settings (a [family] table) exist only for the walker, not {env}; remove them"
        );
    }
    let toml::Value::Table(mut t) = value else {
        bail!("family must be a table of walker settings, e.g. --set family.preset=wide");
    };
    for k in ["n_train", "n_test"] {
        if t.contains_key(k) {
            bail!("family.{k}: the number of tasks is meta.{k}; set that instead");
        }
    }
    let preset = match t.remove("preset") {
        None => "paper".to_string(),
        Some(toml::Value::String(s)) => s,
        Some(other) => bail!(
            "family.preset must be a name ({}), not {other}",
            trmrl_walker::params::WALKER_PRESETS.join(", ")
        ),
    };
    let mut cfg = toml::Table::try_from(WalkerConfig::preset(&preset)?)
        .context("serializing the walker settings")?;
    merge(&mut cfg, t);
    let cfg: WalkerConfig = cfg.try_into().map_err(|e: toml::de::Error| {
        anyhow::anyhow!(
            "invalid [family] table ({}); its keys are preset and the fields of WalkerConfig (crates/walker/src/params.rs)",
            crate::cmd_env::one_line(e.message())
        )
    })?;
    cfg.validate()?;
    Ok((preset, cfg))
}

/// A run configuration's `meta.env` (the walker when absent, as in the agents' defaults).
pub fn meta_env(table: &toml::Table) -> String {
    table
        .get("meta")
        .and_then(|m| m.get("env"))
        .and_then(|v| v.as_str())
        .unwrap_or("walker")
        .to_string()
}

/// `table`'s `[family]` written out in full: its preset's name for the record, and every
/// field of the distribution it resolves to (not the task counts, which are `meta`'s). A run
/// keeps its tasks when a preset's ranges change later, and two runs of one distribution
/// compare equal however they spelled it. A table that resolves to the authors'
/// distribution is dropped, as if never given.
pub fn expand_family(table: &mut toml::Table) -> Result<()> {
    let Some(value) = table.remove("family") else {
        return Ok(());
    };
    let (preset, cfg) = walker_settings(&meta_env(table), value)?;
    if cfg == WalkerConfig::default() {
        return Ok(());
    }
    let mut out = toml::Table::try_from(&cfg).context("serializing the walker settings")?;
    out.remove("n_train");
    out.remove("n_test");
    out.insert("preset".into(), toml::Value::String(preset));
    table.insert("family".into(), toml::Value::Table(out));
    Ok(())
}

/// The run's task family: `env` (`meta.env`), with the walker's settings from the run's
/// `[family]` table when it has one ([`walker_settings`]).
pub fn family_of(env: &str, table: Option<toml::Value>) -> Result<Box<dyn TaskFamily>> {
    let Some(value) = table else {
        return Ok(trmrl_walker::family(env)?);
    };
    let (_, cfg) = walker_settings(env, value)?;
    Ok(trmrl_walker::family_with(env, Some(cfg))?)
}

/// Takes the run's `device` key out of `table` and chooses that backend (`flex` when absent).
pub fn take_device(table: &mut toml::Table) -> Result<trmrl_nn::Device> {
    match table.remove("device") {
        None => device_named("flex"),
        Some(toml::Value::String(name)) => device_named(&name),
        Some(other) => Err(format!(
            "device must be a name (flex, flex-bf16, cuda), not {other}"
        )),
    }
    .map_err(anyhow::Error::msg)
}

/// The trainer for a resolved configuration table (without the `algo` key).
/// The run's `device` key (`flex` when absent) is taken out of `table` and chosen here, so that
/// the agents never see a backend name; so is its `[family]` table ([`family_of`]), so that
/// the agents see a family, never its settings.
pub fn build(algo: &str, mut table: toml::Table) -> Result<Box<dyn MetaTrainer>> {
    if matches!(algo, "sac-multitask" | "sac-oracle") {
        return Ok(Box::new(build_multitask(algo, table)?));
    }
    let device = take_device(&mut table)?;
    let family_table = table.remove("family");
    match algo {
        "trmrl" | "trmrl-ls" => {
            let cfg: TrmrlConfig = table.try_into().context(
                "invalid TRMRL configuration (see `trmrl train --help` and docs/trmrl.md)",
            )?;
            if (algo == "trmrl-ls") != (cfg.model_loss == ModelLoss::Ls) {
                bail!(
                    "algo '{algo}' contradicts model_loss = {:?}; use --algo trmrl-ls for the least-squares loss",
                    cfg.model_loss
                );
            }
            let family = family_of(&cfg.meta.env, family_table)?;
            Ok(Box::new(
                Trmrl::new(family.as_ref(), cfg, &device).map_err(anyhow::Error::msg)?,
            ))
        }
        "pearl" => {
            let cfg: PearlConfig = table
                .try_into()
                .context("invalid PEARL configuration (see crates/agents/src/pearl.rs)")?;
            let family = family_of(&cfg.meta.env, family_table)?;
            Ok(Box::new(
                Pearl::new(family.as_ref(), cfg, &device).map_err(anyhow::Error::msg)?,
            ))
        }
        "rl2" | "ppo" => {
            let cfg: Rl2Config = table
                .try_into()
                .context("invalid RL^2 / PPO configuration (see crates/agents/src/rl2.rs)")?;
            if algo != cfg.algo() {
                bail!(
                    "algo '{algo}' contradicts gru = {}; use --algo {} instead (gru = 0 is ppo, no memory)",
                    cfg.gru,
                    cfg.algo()
                );
            }
            let family = family_of(&cfg.meta.env, family_table)?;
            Ok(Box::new(
                Rl2::new(family.as_ref(), cfg, &device).map_err(anyhow::Error::msg)?,
            ))
        }
        "varibad" => {
            let cfg: VaribadConfig = table
                .try_into()
                .context("invalid VariBAD configuration (see crates/agents/src/varibad.rs)")?;
            let family = family_of(&cfg.meta.env, family_table)?;
            Ok(Box::new(
                Varibad::new(family.as_ref(), cfg, &device).map_err(anyhow::Error::msg)?,
            ))
        }
        other => bail!(
            "unknown meta-RL algorithm '{other}'; choose one of {}",
            ALGOS.join(", ")
        ),
    }
}

/// The configuration of a reference agent's table, without its `device` and `family` keys.
fn multitask_config(algo: &str, mut table: toml::Table) -> Result<MultitaskSacConfig> {
    table.remove("device");
    table.remove("family");
    let cfg: MultitaskSacConfig = table
        .try_into()
        .context("invalid multi-task SAC configuration (see crates/agents/src/multitask_sac.rs)")?;
    if (algo == "sac-oracle") != cfg.oracle {
        bail!(
            "algo '{algo}' contradicts oracle = {}; use --algo {} instead",
            cfg.oracle,
            cfg.algo()
        );
    }
    Ok(cfg)
}

/// `sac-multitask` or `sac-oracle` ([`build`]).
fn build_multitask(algo: &str, mut table: toml::Table) -> Result<MultitaskSac> {
    let device = take_device(&mut table)?;
    let family_table = table.remove("family");
    let cfg = multitask_config(algo, table)?;
    let family = family_of(&cfg.meta.env, family_table)?;
    MultitaskSac::new(family, cfg, &device).map_err(anyhow::Error::msg)
}

/// The trainer of a new run: [`build`], except that a reference agent with `warm_start` set
/// continues that `sac-multitask` run ([`MultitaskSac::warm_start`]). The source must hold
/// this run's data and networks: the same seed, `sac`, `updates_per_sample`, walker settings,
/// and `meta` keys that decide the tasks and buffers (the budget, evaluation and checkpoint
/// schedule and memory bound may differ).
fn build_new(algo: &str, table: &toml::Table) -> Result<Box<dyn MetaTrainer>> {
    let Some(src) = table.get("warm_start") else {
        return build(algo, table.clone());
    };
    if !matches!(algo, "sac-multitask" | "sac-oracle") {
        bail!("warm_start applies to sac-multitask and sac-oracle only, not {algo}; remove it");
    }
    let src = PathBuf::from(
        src.as_str()
            .context("warm_start must be the directory of a sac-multitask run")?,
    );
    let (src_algo, src_table) = read_run_config(&src)?;
    if src_algo != "sac-multitask" {
        bail!(
            "warm_start: {} is a {src_algo} run; warm-start from a sac-multitask run",
            src.display()
        );
    }
    let mut trainer = build_multitask(algo, table.clone())?;
    let (want, have) = (
        &trainer.cfg,
        multitask_config(&src_algo, src_table.clone())?,
    );
    // The keys that change neither the tasks nor the stored data.
    let free = MetaConfig {
        budget: want.meta.budget,
        max_buffer_gib: want.meta.max_buffer_gib,
        eval_every: want.meta.eval_every,
        eval_episodes: want.meta.eval_episodes,
        checkpoint_every: want.meta.checkpoint_every,
        ..have.meta.clone()
    };
    let walker = |t: &toml::Table| -> Result<Option<WalkerConfig>> {
        if want.meta.env != "walker" {
            return Ok(None);
        }
        Ok(Some(match t.get("family") {
            None => WalkerConfig::default(),
            Some(v) => walker_settings("walker", v.clone())?.1,
        }))
    };
    let differs = [
        ("seed", want.seed != have.seed),
        ("sac", want.sac != have.sac),
        (
            "updates_per_sample",
            want.updates_per_sample != have.updates_per_sample,
        ),
        ("meta", want.meta != free),
        ("family", walker(table)? != walker(&src_table)?),
    ];
    if let Some((key, _)) = differs.iter().find(|(_, d)| *d) {
        bail!(
            "warm_start: {} has another `{key}` than this run; a warm start continues a run with its own settings (only meta.budget and the evaluation schedule may differ)",
            src.display()
        );
    }
    let ck = Checkpoint::load(&src.join(CHECKPOINT))
        .with_context(|| format!("warm_start: {} has no usable checkpoint", src.display()))?;
    trainer.warm_start(&ck).map_err(anyhow::Error::msg)?;
    eprintln!(
        "warm start from {} at iteration {}, {} samples",
        src.display(),
        trainer.run.iteration,
        trainer.run.env_steps
    );
    Ok(Box::new(trainer))
}

/// The resolved configuration of a new run: preset < config file < --set < --seed.
pub fn resolve(args: &MetaArgs) -> Result<toml::Table> {
    let mut file = match &args.config {
        Some(p) => {
            let text =
                std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?;
            text.parse::<toml::Table>()
                .with_context(|| format!("parsing {}", p.display()))?
        }
        None => toml::Table::new(),
    };
    if let Some(a) = file
        .remove("algo")
        .and_then(|v| v.as_str().map(String::from))
        && a != args.algo
    {
        bail!(
            "the config file is for algo '{a}' but --algo is '{}'",
            args.algo
        );
    }
    let file_env = file
        .get("meta")
        .and_then(|m| m.get("env"))
        .and_then(|v| v.as_str())
        .map(String::from);
    let env = args
        .env
        .clone()
        .or(file_env)
        .unwrap_or_else(|| "walker".into());
    let preset = args
        .preset
        .clone()
        .or_else(|| {
            file.get("preset")
                .and_then(|v| v.as_str())
                .map(String::from)
        })
        // The walker has its own preset (docs/trmrl.md); the small families take `cpu`.
        .unwrap_or_else(|| if env == "walker" { "walker" } else { "cpu" }.into());
    let mut table = preset_table(&args.algo, &preset, &env)?;
    merge(&mut table, file);
    for item in &args.set {
        merge(&mut table, parse_set(item)?);
    }
    let mut fixed = toml::Table::new();
    let mut meta = toml::Table::new();
    meta.insert("env".into(), toml::Value::String(env));
    fixed.insert("meta".into(), toml::Value::Table(meta));
    fixed.insert("preset".into(), toml::Value::String(preset));
    if let Some(seed) = args.seed {
        fixed.insert("seed".into(), toml::Value::Integer(seed as i64));
    }
    merge(&mut table, fixed);
    expand_family(&mut table)?;
    Ok(table)
}

fn header(losses: &[&str], diagnostics: &[String]) -> String {
    let mut cols: Vec<&str> = losses.to_vec();
    cols.extend(diagnostics.iter().map(String::as_str));
    format!(
        "env_steps,iteration,test_return_mean,test_return_std,train_return_mean,test_prior_mean,grad_steps,{},wall_s",
        cols.join(",")
    )
}

fn num(x: f64) -> String {
    if x.is_finite() {
        format!("{x}")
    } else {
        String::new()
    }
}

fn progress_row(log: &IterationLog, diagnostics: &[String], wall: f64) -> String {
    let (tm, ts, tp) = match &log.test {
        Some(t) => {
            let (m, s) = t.final_stats();
            (num(m), num(s), num(t.episode_stats(0).0))
        }
        None => Default::default(),
    };
    let mut losses: Vec<String> = log.losses.iter().map(|&l| num(l)).collect();
    // Diagnostics come with evaluations; a name without a value (too few test tasks for a
    // regression, say) is an empty cell.
    losses.extend(diagnostics.iter().map(|name| {
        log.test
            .as_ref()
            .and_then(|t| t.diagnostics.iter().find(|(n, _)| n == name))
            .map_or(String::new(), |(_, v)| num(*v))
    }));
    format!(
        "{},{},{tm},{ts},{},{tp},{},{},{wall:.3}",
        log.env_steps,
        log.iteration,
        num(log.train_return_mean),
        log.grad_steps,
        losses.join(",")
    )
}

/// Keeps the header and the rows whose column `col` (an iteration or a step count) is at most
/// `iteration`, atomically.
pub fn truncate_rows(path: &Path, col: usize, iteration: u64) -> Result<()> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let mut out = String::new();
    for (i, line) in text.lines().enumerate() {
        let keep = i == 0
            || line
                .split(',')
                .nth(col)
                .and_then(|s| s.parse::<u64>().ok())
                .is_some_and(|it| it <= iteration);
        if keep {
            out.push_str(line);
            out.push('\n');
        }
    }
    write_atomic(path, out.as_bytes())?;
    Ok(())
}

/// One evaluation point of `progress.csv`.
#[derive(Clone, Debug, PartialEq)]
pub struct EvalPoint {
    pub env_steps: f64,
    pub mean: f64,
    pub std: f64,
    pub prior: f64,
    pub wall_s: f64,
}

/// The evaluation rows of a run's `progress.csv`, and the last row's wall time.
pub fn read_evals(path: &Path) -> Result<(Vec<EvalPoint>, f64)> {
    let mut rdr =
        csv::Reader::from_path(path).with_context(|| format!("reading {}", path.display()))?;
    let h = rdr.headers()?.clone();
    let col = |name: &str| {
        h.iter()
            .position(|c| c == name)
            .with_context(|| format!("{}: no column '{name}'", path.display()))
    };
    let (cx, cm, cs, cp, cw) = (
        col("env_steps")?,
        col("test_return_mean")?,
        col("test_return_std")?,
        col("test_prior_mean")?,
        col("wall_s")?,
    );
    let mut out = Vec::new();
    let mut wall = 0.0;
    for rec in rdr.records() {
        let rec = rec.with_context(|| format!("reading {}", path.display()))?;
        let f = |c: usize| rec.get(c).and_then(|s| s.parse::<f64>().ok());
        wall = f(cw).unwrap_or(wall);
        if let (Some(x), Some(m)) = (f(cx), f(cm)) {
            out.push(EvalPoint {
                env_steps: x,
                mean: m,
                std: f(cs).unwrap_or(0.0),
                prior: f(cp).unwrap_or(f64::NAN),
                wall_s: wall,
            });
        }
    }
    Ok((out, wall))
}

fn write_curve(dir: &Path, title: &str) -> Result<()> {
    let (evals, _) = read_evals(&dir.join(PROGRESS))?;
    if evals.is_empty() {
        return Ok(());
    }
    let x: Vec<f64> = evals.iter().map(|e| e.env_steps).collect();
    let plot = BandPlot {
        title: title.to_string(),
        x_label: "environment samples".into(),
        y_label: "test return".into(),
        log_y: false,
        log_x: false,
        note: Some("band: ±1 std over test tasks".into()),
        series: vec![
            BandSeries {
                label: "after adaptation (last episode)".into(),
                color: plotters::style::RGBColor(31, 119, 180),
                dashed: false,
                x: x.clone(),
                median: evals.iter().map(|e| e.mean).collect(),
                lo: evals.iter().map(|e| e.mean - e.std).collect(),
                hi: evals.iter().map(|e| e.mean + e.std).collect(),
            },
            BandSeries {
                label: "first episode (z from the prior)".into(),
                color: plotters::style::RGBColor(150, 150, 150),
                dashed: true,
                x: x.clone(),
                median: evals.iter().map(|e| e.prior).collect(),
                lo: evals.iter().map(|e| e.prior).collect(),
                hi: evals.iter().map(|e| e.prior).collect(),
            },
        ],
    };
    plot.save(&dir.join(CURVE), 900, 540)?;
    write_diagnostics(dir, title)
}

/// `diagnostics.png`: the posterior's leave-one-out R^2 per kind of task parameter and the
/// model's relative one-step errors against samples (agents that log them).
fn write_diagnostics(dir: &Path, title: &str) -> Result<()> {
    let path = dir.join(PROGRESS);
    let mut rdr =
        csv::Reader::from_path(&path).with_context(|| format!("reading {}", path.display()))?;
    let h = rdr.headers()?.clone();
    let cols: Vec<(usize, String)> = h
        .iter()
        .enumerate()
        .filter(|(_, c)| c.starts_with("r2_") || c.starts_with("model_") && c.ends_with("_rel"))
        .map(|(i, c)| (i, c.to_string()))
        .collect();
    let Some(cx) = h.iter().position(|c| c == "env_steps") else {
        return Ok(());
    };
    if cols.is_empty() {
        return Ok(());
    }
    let mut xs: Vec<Vec<f64>> = vec![Vec::new(); cols.len()];
    let mut ys: Vec<Vec<f64>> = vec![Vec::new(); cols.len()];
    for rec in rdr.records() {
        let rec = rec.with_context(|| format!("reading {}", path.display()))?;
        let f = |c: usize| rec.get(c).and_then(|s| s.parse::<f64>().ok());
        for (k, &(c, _)) in cols.iter().enumerate() {
            if let (Some(x), Some(y)) = (f(cx), f(c)) {
                xs[k].push(x);
                ys[k].push(y);
            }
        }
    }
    let palette = [
        (31, 119, 180),
        (255, 127, 14),
        (44, 160, 44),
        (214, 39, 40),
        (148, 103, 189),
        (140, 86, 75),
        (227, 119, 194),
        (127, 127, 127),
    ];
    let series: Vec<BandSeries> = cols
        .iter()
        .enumerate()
        .filter(|(k, _)| !xs[*k].is_empty())
        .map(|(k, (_, name))| {
            let (r, g, b) = palette[k % palette.len()];
            BandSeries {
                label: name.clone(),
                color: plotters::style::RGBColor(r, g, b),
                dashed: name.starts_with("model_"),
                x: xs[k].clone(),
                median: ys[k].clone(),
                lo: ys[k].clone(),
                hi: ys[k].clone(),
            }
        })
        .collect();
    if series.is_empty() {
        return Ok(());
    }
    let plot = BandPlot {
        title: format!("{title}: diagnostics"),
        x_label: "environment samples".into(),
        y_label: "R^2 (leave-one-out) / relative error".into(),
        log_y: false,
        log_x: false,
        note: Some(
            "solid: posterior mean -> task parameters, R^2 over test tasks; dashed: model error / trivial predictor"
                .into(),
        ),
        series,
    };
    plot.save(&dir.join(DIAGNOSTICS), 900, 540)
}

#[derive(Serialize)]
struct Summary<'a> {
    algo: &'a str,
    env: &'a str,
    preset: &'a str,
    seed: u64,
    env_steps: u64,
    iterations: u64,
    grad_steps: u64,
    final_test_return: f64,
    final_test_std: f64,
    final_test_prior: f64,
    best_test_return: f64,
    wall_s: f64,
}

/// A meta-RL run directory's algorithm and configuration (its `config.toml` without `algo`).
pub fn read_run_config(dir: &Path) -> Result<(String, toml::Table)> {
    let path = dir.join(CONFIG);
    let text =
        std::fs::read_to_string(&path).with_context(|| format!("reading {}", path.display()))?;
    let mut table: toml::Table = text
        .parse()
        .with_context(|| format!("parsing {}", path.display()))?;
    let algo = table
        .remove("algo")
        .and_then(|v| v.as_str().map(String::from))
        .with_context(|| format!("{} is not a meta-RL run (no `algo` key)", path.display()))?;
    Ok((algo, table))
}

/// `--extend-to N`: raises the run's `meta.budget` to `n` in `table` and in its
/// `config.toml` (atomically), and removes its `summary.json` so that it counts as unfinished.
fn extend_budget(dir: &Path, algo: &str, table: &mut toml::Table, n: u64) -> Result<()> {
    let old = table
        .get("meta")
        .and_then(|m| m.get("budget"))
        .and_then(|b| b.as_integer())
        .with_context(|| format!("{} has no meta.budget", dir.join(CONFIG).display()))?;
    if (n as i128) < old as i128 {
        bail!("--extend-to {n} is below the run's budget {old}; a budget can only be raised");
    }
    let meta = table
        .get_mut("meta")
        .and_then(|m| m.as_table_mut())
        .context("config.toml has no [meta] table")?;
    meta.insert("budget".into(), toml::Value::Integer(n as i64));
    let mut full = toml::Table::new();
    full.insert("algo".into(), toml::Value::String(algo.to_string()));
    full.extend(table.clone());
    let text = toml::to_string(&full).context("serializing the configuration")?;
    write_atomic(&dir.join(CONFIG), text.as_bytes())?;
    let summary = dir.join(SUMMARY);
    if summary.exists() {
        std::fs::remove_file(&summary)
            .with_context(|| format!("removing {}", summary.display()))?;
    }
    eprintln!("{}: meta.budget {old} -> {n}", dir.display());
    Ok(())
}

/// Starts or resumes a meta-RL run.
pub fn run(args: MetaArgs) -> Result<()> {
    let (dir, algo, table, resuming) = match &args.resume {
        Some(dir) => {
            let (algo, mut table) = read_run_config(dir)?;
            if let Some(n) = args.extend_to {
                extend_budget(dir, &algo, &mut table, n)?;
            }
            (dir.clone(), algo, table, true)
        }
        None => {
            let table = resolve(&args)?;
            let seed = table.get("seed").and_then(|v| v.as_integer()).unwrap_or(0);
            let env = table["meta"]["env"]
                .as_str()
                .unwrap_or("walker")
                .to_string();
            let dir = args
                .out
                .clone()
                .unwrap_or_else(|| PathBuf::from(format!("runs/{}-{env}-s{seed}", args.algo)));
            (dir, args.algo.clone(), table, false)
        }
    };
    let preset = table
        .get("preset")
        .and_then(|v| v.as_str())
        .unwrap_or("")
        .to_string();
    let mut trainer = if resuming {
        build(&algo, table.clone())?
    } else {
        build_new(&algo, &table)?
    };
    let (ck_path, progress, evals_path) =
        (dir.join(CHECKPOINT), dir.join(PROGRESS), dir.join(EVALS));
    if resuming {
        let ck = Checkpoint::load(&ck_path)
            .with_context(|| format!("{} has no usable checkpoint", dir.display()))?;
        trainer.restore(&ck)?;
        let want = header(trainer.loss_names(), &trainer.diagnostic_names());
        let have = std::fs::read_to_string(&progress)
            .with_context(|| format!("reading {}", progress.display()))?;
        if have.lines().next() != Some(want.as_str()) {
            bail!(
                "{} has other columns than this version of trmrl writes (expected `{want}`); resume it with the version that started it",
                progress.display()
            );
        }
        let it = trainer.run().iteration;
        truncate_rows(&progress, 1, it)?;
        truncate_rows(&evals_path, 0, it)?;
        eprintln!(
            "resuming {} at iteration {it}, {} of {} samples",
            dir.display(),
            trainer.run().env_steps,
            trainer.run().cfg.budget
        );
    } else {
        if ck_path.exists() || dir.join(SUMMARY).exists() {
            bail!(
                "{} already holds a run; continue it with --resume {0} or choose another --out",
                dir.display()
            );
        }
        // A run still before its first checkpoint (or running now) has only its log files:
        // starting another one there would overwrite them.
        if progress.exists() {
            bail!(
                "{} already holds a run that has written no checkpoint yet (it may still be running); choose another --out, or remove the directory to start over",
                dir.display()
            );
        }
        std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
        let mut full = toml::Table::new();
        full.insert("algo".into(), toml::Value::String(algo.clone()));
        full.extend(table.clone());
        let text = toml::to_string(&full).context("serializing the configuration")?;
        write_atomic(&dir.join(CONFIG), text.as_bytes())?;
        write_atomic(
            &progress,
            format!(
                "{}\n",
                header(trainer.loss_names(), &trainer.diagnostic_names())
            )
            .as_bytes(),
        )?;
        write_atomic(&evals_path, b"iteration,env_steps,task,episode,return\n")?;
    }
    let open = |p: &Path| {
        std::fs::OpenOptions::new()
            .append(true)
            .open(p)
            .with_context(|| format!("opening {}", p.display()))
    };
    let (mut csv, mut evals_csv) = (open(&progress)?, open(&evals_path)?);
    let budget = trainer.run().cfg.budget;
    let bar = if args.quiet {
        ProgressBar::hidden()
    } else {
        ProgressBar::new(budget)
    };
    bar.set_style(
        ProgressStyle::with_template(
            "{elapsed_precise} [{bar:30}] {pos}/{len} samples (eta {eta}) {msg}",
        )
        .expect("valid template")
        .progress_chars("=> "),
    );
    bar.set_position(trainer.run().env_steps);
    let wall0 = read_evals(&progress).map(|(_, w)| w).unwrap_or(0.0);
    let start = Instant::now();
    let ck_every = trainer.run().cfg.checkpoint_every;
    let diagnostic_names = trainer.diagnostic_names();
    let mut last_test = String::new();
    let mut best = f64::NEG_INFINITY;
    let mut this_call = 0u64;
    while !trainer.done() {
        if args.max_iterations.is_some_and(|m| this_call >= m) {
            trainer.checkpoint().save(&ck_path)?;
            eprintln!(
                "stopped after {this_call} iterations at {} samples as asked; continue with --resume {}",
                trainer.run().env_steps,
                dir.display()
            );
            return Ok(());
        }
        this_call += 1;
        let log = trainer.iteration().map_err(|e| {
            anyhow::anyhow!(
                "{e}; the last checkpoint in {} is intact (lower the learning rates or enable sac.clip_norm)",
                dir.display()
            )
        })?;
        let wall = wall0 + start.elapsed().as_secs_f64();
        writeln!(csv, "{}", progress_row(&log, &diagnostic_names, wall))
            .context("appending to progress.csv")?;
        if let Some(t) = &log.test {
            for (task, rs) in t.tasks.iter().zip(&t.returns) {
                for (j, r) in rs.iter().enumerate() {
                    writeln!(
                        evals_csv,
                        "{},{},{task},{j},{r}",
                        log.iteration, log.env_steps
                    )?;
                }
            }
            let (m, s) = t.final_stats();
            best = best.max(m);
            last_test = format!(
                " | test {m:.1} ± {s:.1} (prior {:.1})",
                t.episode_stats(0).0
            );
            if args.quiet {
                eprintln!(
                    "iteration {} ({} samples): test return {m:.1} ± {s:.1}, first episode {:.1}, train {:.1}",
                    log.iteration,
                    log.env_steps,
                    t.episode_stats(0).0,
                    log.train_return_mean
                );
            }
        }
        bar.set_position(log.env_steps);
        bar.set_message(format!(
            "it {} | train {:.1}{last_test}",
            log.iteration, log.train_return_mean
        ));
        let due = ck_every > 0 && (log.iteration.is_multiple_of(ck_every) || trainer.done());
        if due {
            csv.sync_data().context("flushing progress.csv")?;
            evals_csv.sync_data().context("flushing evals.csv")?;
            trainer.checkpoint().save(&ck_path)?;
        }
    }
    bar.finish_and_clear();
    drop((csv, evals_csv));
    let run = trainer.run();
    let title = format!(
        "{} on {} ({} preset, seed {})",
        algo, run.cfg.env, preset, run.seed
    );
    write_curve(&dir, &title)?;
    let (evals, wall) = read_evals(&progress)?;
    let last = evals.last().cloned();
    let best = evals.iter().map(|e| e.mean).fold(best, f64::max);
    let summary = Summary {
        algo: &algo,
        env: &run.cfg.env,
        preset: &preset,
        seed: run.seed,
        env_steps: run.env_steps,
        iterations: run.iteration,
        grad_steps: run.grad_steps,
        final_test_return: last.as_ref().map_or(f64::NAN, |e| e.mean),
        final_test_std: last.as_ref().map_or(f64::NAN, |e| e.std),
        final_test_prior: last.as_ref().map_or(f64::NAN, |e| e.prior),
        best_test_return: best,
        wall_s: wall,
    };
    write_atomic(
        &dir.join(SUMMARY),
        serde_json::to_string_pretty(&summary)?.as_bytes(),
    )?;
    println!(
        "{title}: {} samples, test return {:.1} ± {:.1} after adaptation ({:.1} in the first episode), {:.0} s; wrote {}",
        run.env_steps,
        summary.final_test_return,
        summary.final_test_std,
        summary.final_test_prior,
        wall,
        dir.display()
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn set_items_become_nested_tables_and_merge() {
        let mut base: toml::Table = "a = 1\n[meta]\nbudget = 5\nenv = \"walker\"\n"
            .parse()
            .unwrap();
        merge(&mut base, parse_set("meta.budget=7").unwrap());
        merge(&mut base, parse_set("sac.hidden=[4, 4]").unwrap());
        merge(&mut base, parse_set("preset=cpu").unwrap());
        assert_eq!(base["meta"]["budget"].as_integer(), Some(7));
        assert_eq!(base["meta"]["env"].as_str(), Some("walker"));
        assert_eq!(base["sac"]["hidden"].as_array().unwrap().len(), 2);
        assert_eq!(base["preset"].as_str(), Some("cpu"));
        assert!(parse_set("novalue").is_err());
    }
}
