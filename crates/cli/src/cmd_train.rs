//! `trmrl train`: single-task soft actor-critic on a family's nominal task.
//!
//! ```text
//! trmrl train --algo sac --env pendulum --steps 20000 --seed 0 --out runs/sac-pendulum
//! trmrl train --resume runs/sac-pendulum            # continues a killed run exactly
//! ```
//!
//! The output directory holds
//! - `config.toml`: every setting of the run (written once; `--resume` reads it back),
//! - `progress.csv`: one row per training episode, header `env_steps,episode_return,...`,
//!   with the evaluation mean and spread on the rows where an evaluation ran,
//! - `checkpoint.bin`: networks, optimizer states, replay buffer, generator positions, written
//!   atomically (temporary file + rename) at episode boundaries,
//! - `curve.png`: training and evaluation returns against environment steps.
//!
//! Resuming loads the checkpoint, drops the `progress.csv` rows written after it (they will be
//! produced again, with the same numbers on one thread) and continues.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result, bail};
use clap::{Args, ValueEnum};
use indicatif::{ProgressBar, ProgressStyle};
use trmrl_agents::sac::{EpisodeLog, SacRunConfig, SacTrainer, nominal_task};
use trmrl_envs::{Split, Task};
use trmrl_nn::checkpoint::{Checkpoint, write_atomic};
use trmrl_nn::device::default_device;

/// Algorithms `trmrl train` runs.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum Algo {
    /// Soft actor-critic on the family's nominal task.
    Sac,
    /// TRMRL (the paper's Algorithm 1) with the task-relevant model loss.
    Trmrl,
    /// TRMRL with the least-squares model loss (the ablation).
    TrmrlLs,
    /// PEARL (Rakelly et al. 2019), the baseline.
    Pearl,
    /// RL^2 (Duan et al. 2016): a GRU policy trained by PPO over trials, the on-policy baseline.
    Rl2,
    /// VariBAD (Zintgraf et al. 2020): PPO on the state and a VAE's belief over the task.
    Varibad,
    /// PPO over the training tasks without memory (the on-policy multi-task reference).
    Ppo,
    /// Reference: one SAC policy over the training tasks, no task input (no adaptation).
    SacMultitask,
    /// Reference: the same with the task's normalized parameters as input (perfect knowledge).
    SacOracle,
}

/// `--model-loss`: TRMRL's model loss.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum ModelLossArg {
    /// The task-relevant loss (eq. `encoder-loss`).
    Tr,
    /// Least squares (eq. `model-loss-naive`), the same as `--algo trmrl-ls`.
    Ls,
}

impl Algo {
    fn name(self) -> &'static str {
        match self {
            Algo::Sac => "sac",
            Algo::Trmrl => "trmrl",
            Algo::TrmrlLs => "trmrl-ls",
            Algo::Pearl => "pearl",
            Algo::Rl2 => "rl2",
            Algo::Varibad => "varibad",
            Algo::Ppo => "ppo",
            Algo::SacMultitask => "sac-multitask",
            Algo::SacOracle => "sac-oracle",
        }
    }
}

#[derive(Args, Debug)]
pub struct TrainArgs {
    /// Learning algorithm.
    #[arg(long, value_enum, default_value = "sac")]
    pub algo: Algo,
    /// TRMRL's model loss: `tr` (task-relevant) or `ls` (least squares, = `--algo trmrl-ls`).
    #[arg(long, value_enum)]
    pub model_loss: Option<ModelLossArg>,
    /// Task family: `pendulum`, `point` or `walker` (trained on its nominal task).
    #[arg(long)]
    pub env: Option<String>,
    /// Environment steps to train for (overrides the config; with `--resume`, extends the run).
    /// SAC only; meta-RL runs take `--set meta.budget=N`.
    #[arg(long)]
    pub steps: Option<u64>,
    /// Meta-RL: the preset to start from: `walker` (the walker's default), `cpu` (the small
    /// families' default; the cheaper walker setting) or `paper` (the authors' numbers).
    #[arg(long)]
    pub preset: Option<String>,
    /// Meta-RL: override any configuration key, e.g. `--set meta.budget=100000` (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
    /// Seed of everything (networks, noise, resets, replay sampling).
    #[arg(long)]
    pub seed: Option<u64>,
    /// Output directory (created; must not hold a checkpoint already).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Continue the run in this directory from its checkpoint.
    #[arg(long, conflicts_with_all = ["env", "seed", "out", "config", "preset", "set", "model_loss"])]
    pub resume: Option<PathBuf>,
    /// A TOML file with run settings (fields of `config.toml`); flags override it.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Meta-RL: the backend to train on, `flex` (the default, CPU), `flex-bf16` (the same with
    /// bf16 matrix products, on processors with AVX-512 BF16) or `cuda` (a build with
    /// `--features cuda`); the same as `--set device=NAME`.
    #[arg(long, conflicts_with = "resume")]
    pub device: Option<String>,
    /// Run the critic and actor steps of each update on two threads (same numbers).
    #[arg(long)]
    pub parallel: bool,
    /// No progress bar (for logs); a line per evaluation instead.
    #[arg(long)]
    pub quiet: bool,
    /// Meta-RL: stop after this many iterations in this invocation, with a checkpoint written
    /// (continue later with `--resume`); for time-boxed sessions.
    #[arg(long)]
    pub max_iterations: Option<u64>,
    /// Meta-RL, with `--resume`: continue the run to N samples, above the budget it was
    /// started with (a finished 100k probe continued to 400k). The run goes on as one started
    /// with budget N would, except for the extra evaluation that ended the old budget where
    /// that iteration was not due for one; `meta.budget` in its config.toml is rewritten.
    #[arg(long, value_name = "N", requires = "resume")]
    pub extend_to: Option<u64>,
}

const CONFIG: &str = "config.toml";
const PROGRESS: &str = "progress.csv";
const CHECKPOINT: &str = "checkpoint.bin";
const CURVE: &str = "curve.png";
const HEADER: &str =
    "env_steps,episode_return,eval_mean,eval_std,q_loss,policy_loss,alpha,entropy,wall_s";

pub fn run(args: TrainArgs) -> Result<()> {
    // A resumed run's algorithm is the one in its config.toml.
    let algo = match &args.resume {
        Some(dir) => std::fs::read_to_string(dir.join(CONFIG))
            .ok()
            .and_then(|t| t.parse::<toml::Table>().ok())
            .and_then(|t| t.get("algo").and_then(|a| a.as_str()).map(String::from))
            .unwrap_or_else(|| "sac".into()),
        None => match (args.algo, args.model_loss) {
            (_, None) => args.algo.name().to_string(),
            (Algo::Trmrl, Some(ModelLossArg::Ls)) | (Algo::TrmrlLs, Some(ModelLossArg::Ls)) => {
                "trmrl-ls".into()
            }
            (Algo::Trmrl, Some(ModelLossArg::Tr)) => "trmrl".into(),
            (other, Some(loss)) => bail!(
                "--model-loss {} chooses TRMRL's loss: use it with --algo trmrl (not {})",
                if loss == ModelLossArg::Tr { "tr" } else { "ls" },
                other.name()
            ),
        },
    };
    if algo == "sac" {
        if args.preset.is_some() || !args.set.is_empty() {
            bail!(
                "--preset and --set are for the meta-RL algorithms; SAC takes --config and --steps"
            );
        }
        return run_sac(args);
    }
    if args.steps.is_some() || args.parallel {
        bail!("--steps and --parallel are SAC options; for {algo} use --set meta.budget=N");
    }
    crate::cmd_meta::run(crate::cmd_meta::MetaArgs {
        algo,
        env: args.env,
        preset: args.preset,
        config: args.config,
        set: {
            let mut set = args.set;
            if let Some(d) = args.device {
                set.push(format!("device=\"{d}\""));
            }
            set
        },
        seed: args.seed,
        out: args.out,
        resume: args.resume,
        quiet: args.quiet,
        max_iterations: args.max_iterations,
        extend_to: args.extend_to,
    })
}

fn run_sac(args: TrainArgs) -> Result<()> {
    let (dir, cfg, resuming) = match &args.resume {
        Some(dir) => {
            let text = std::fs::read_to_string(dir.join(CONFIG))
                .with_context(|| format!("reading {}", dir.join(CONFIG).display()))?;
            let mut cfg: SacRunConfig = toml::from_str(&text)
                .with_context(|| format!("parsing {}", dir.join(CONFIG).display()))?;
            if let Some(steps) = args.steps {
                cfg.steps = steps;
            }
            (dir.clone(), cfg, true)
        }
        None => {
            let env = args.env.clone().unwrap_or_else(|| "pendulum".to_string());
            let mut cfg = match &args.config {
                Some(path) => {
                    let text = std::fs::read_to_string(path)
                        .with_context(|| format!("reading {}", path.display()))?;
                    let mut cfg: SacRunConfig = toml::from_str(&text)
                        .with_context(|| format!("parsing {}", path.display()))?;
                    if args.env.is_some() {
                        cfg.env = env.clone();
                    }
                    cfg
                }
                None => SacRunConfig::for_env(&env),
            };
            if let Some(steps) = args.steps {
                cfg.steps = steps;
            }
            if let Some(seed) = args.seed {
                cfg.seed = seed;
            }
            let dir = args
                .out
                .clone()
                .unwrap_or_else(|| PathBuf::from(format!("runs/sac-{}-s{}", cfg.env, cfg.seed)));
            (dir, cfg, false)
        }
    };
    let mut cfg = cfg;
    if args.parallel {
        cfg.sac.parallel = true;
    }
    cfg.validate().map_err(anyhow::Error::msg)?;

    let family = trmrl_walker::family(&cfg.env)?;
    let task = match cfg.env.as_str() {
        // The walker's nominal task is DMC's walker (every multiplier 1, flat ground).
        "walker" => Task {
            split: Split::Train,
            index: 0,
            params: trmrl_walker::WalkerParams::nominal().to_vec(),
        },
        _ => nominal_task(family.as_ref()).map_err(anyhow::Error::msg)?,
    };
    let device = default_device();
    let mut trainer = SacTrainer::new(family.as_ref(), &task, cfg.clone(), &device)
        .map_err(anyhow::Error::msg)?;

    let ck_path = dir.join(CHECKPOINT);
    let progress_path = dir.join(PROGRESS);
    if resuming {
        let ck = Checkpoint::load(&ck_path)?;
        trainer = trainer.restore(&ck)?;
        truncate_progress(&progress_path, trainer.env_steps)?;
        eprintln!(
            "resuming {} at {} of {} environment steps",
            dir.display(),
            trainer.env_steps,
            cfg.steps
        );
    } else {
        if ck_path.exists() {
            bail!(
                "{} already holds a run; continue it with --resume {0} or choose another --out",
                dir.display()
            );
        }
        std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
        let text = toml::to_string(&cfg).context("serializing the configuration")?;
        write_atomic(&dir.join(CONFIG), text.as_bytes())?;
        std::fs::write(&progress_path, format!("{HEADER}\n"))
            .with_context(|| format!("writing {}", progress_path.display()))?;
    }

    let mut csv = std::fs::OpenOptions::new()
        .append(true)
        .open(&progress_path)
        .with_context(|| format!("opening {}", progress_path.display()))?;
    let bar = if args.quiet {
        ProgressBar::hidden()
    } else {
        ProgressBar::new(cfg.steps)
    };
    bar.set_style(
        ProgressStyle::with_template(
            "{elapsed_precise} [{bar:30}] {pos}/{len} steps {per_sec} {msg}",
        )
        .expect("valid template")
        .progress_chars("=> "),
    );
    bar.set_position(trainer.env_steps);
    let start = Instant::now();
    let wall0 = last_wall(&progress_path);
    let mut next_ck = next_multiple(trainer.env_steps, cfg.checkpoint_every);
    let mut last_eval = String::new();
    while !trainer.done() {
        let log = trainer.run_episode().map_err(|e| {
            anyhow::anyhow!("{e}; the last checkpoint in {} is intact", dir.display())
        })?;
        let wall = wall0 + start.elapsed().as_secs_f64();
        writeln!(csv, "{}", csv_row(&log, wall)).context("appending to progress.csv")?;
        if let Some(e) = &log.eval {
            last_eval = format!(" eval {:.1} ± {:.1}", e.mean, e.std);
            if args.quiet {
                eprintln!(
                    "{} steps: eval return {:.1} ± {:.1} ({} episodes)",
                    log.env_steps, e.mean, e.std, e.n
                );
            }
        }
        bar.set_position(log.env_steps);
        bar.set_message(format!("return {:.1}{last_eval}", log.episode_return));
        if cfg.checkpoint_every > 0 && (trainer.env_steps >= next_ck || trainer.done()) {
            csv.sync_data().context("flushing progress.csv")?;
            trainer.checkpoint().save(&ck_path)?;
            next_ck = next_multiple(trainer.env_steps, cfg.checkpoint_every);
        }
    }
    bar.finish();
    drop(csv);
    let rows = read_progress(&progress_path)?;
    write_curve(
        &dir.join(CURVE),
        &rows,
        &format!("SAC on {} (seed {})", cfg.env, cfg.seed),
    )?;
    if let Some(last) = rows.iter().rev().find(|r| r.eval_mean.is_some()) {
        println!(
            "{}: final evaluation at {} steps: mean return {:.1} ± {:.1}; wrote {}",
            cfg.env,
            last.env_steps,
            last.eval_mean.unwrap(),
            last.eval_std.unwrap_or(0.0),
            dir.display()
        );
    } else {
        println!("wrote {}", dir.display());
    }
    Ok(())
}

/// The smallest multiple of `every` above `steps` (`u64::MAX` when checkpoints are off).
fn next_multiple(steps: u64, every: u64) -> u64 {
    steps
        .checked_div(every)
        .map_or(u64::MAX, |q| (q + 1) * every)
}

fn opt(v: Option<f64>) -> String {
    v.map(|x| format!("{x}")).unwrap_or_default()
}

fn csv_row(log: &EpisodeLog, wall: f64) -> String {
    let s = log.stats;
    let f = |g: fn(&trmrl_agents::sac::SacStats) -> f32| opt(s.as_ref().map(|s| g(s) as f64));
    format!(
        "{},{},{},{},{},{},{},{},{:.3}",
        log.env_steps,
        log.episode_return,
        opt(log.eval.map(|e| e.mean)),
        opt(log.eval.map(|e| e.std)),
        f(|s| s.q_loss),
        f(|s| s.policy_loss),
        f(|s| s.alpha),
        f(|s| s.entropy),
        wall
    )
}

/// One parsed row of `progress.csv`.
#[derive(Clone, Debug, PartialEq)]
struct Row {
    env_steps: u64,
    episode_return: f64,
    eval_mean: Option<f64>,
    eval_std: Option<f64>,
    wall_s: f64,
}

fn read_progress(path: &Path) -> Result<Vec<Row>> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let mut lines = text.lines();
    match lines.next() {
        Some(h) if h.starts_with("env_steps,episode_return") => {}
        _ => bail!("{} does not start with the progress header", path.display()),
    }
    let num = |s: &str| -> Option<f64> { if s.is_empty() { None } else { s.parse().ok() } };
    lines
        .filter(|l| !l.is_empty())
        .enumerate()
        .map(|(i, l)| {
            let f: Vec<&str> = l.split(',').collect();
            let bad = || anyhow::anyhow!("{} line {}: malformed row", path.display(), i + 2);
            if f.len() < 9 {
                return Err(bad());
            }
            Ok(Row {
                env_steps: f[0].parse().map_err(|_| bad())?,
                episode_return: f[1].parse().map_err(|_| bad())?,
                eval_mean: num(f[2]),
                eval_std: num(f[3]),
                wall_s: num(f[8]).unwrap_or(0.0),
            })
        })
        .collect()
}

fn last_wall(path: &Path) -> f64 {
    read_progress(path)
        .ok()
        .and_then(|r| r.last().map(|r| r.wall_s))
        .unwrap_or(0.0)
}

/// Keeps the header and the rows up to `env_steps` (those the checkpoint has seen), atomically.
fn truncate_progress(path: &Path, env_steps: u64) -> Result<()> {
    crate::cmd_meta::truncate_rows(path, 0, env_steps)
}

/// Training returns (thin) and evaluation means with a ±1 std band against environment steps.
fn write_curve(path: &Path, rows: &[Row], title: &str) -> Result<()> {
    use plotters::prelude::*;
    static FONT: std::sync::Once = std::sync::Once::new();
    FONT.call_once(|| {
        // Fails only on invalid font bytes; the embedded font is valid.
        let _ = plotters::style::register_font(
            "sans-serif",
            FontStyle::Normal,
            dejavu::sans::regular(),
        );
    });
    if rows.is_empty() {
        return Ok(());
    }
    let evals: Vec<(f64, f64, f64)> = rows
        .iter()
        .filter_map(|r| {
            r.eval_mean
                .map(|m| (r.env_steps as f64, m, r.eval_std.unwrap_or(0.0)))
        })
        .collect();
    let x_max = rows.iter().map(|r| r.env_steps).max().unwrap_or(1).max(1) as f64;
    let ys = rows
        .iter()
        .map(|r| r.episode_return)
        .chain(evals.iter().flat_map(|&(_, m, s)| [m - s, m + s]));
    let (mut lo, mut hi) = ys.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), y| {
        (a.min(y), b.max(y))
    });
    // Also catches no data (lo = inf, hi = -inf) and NaN.
    if hi.partial_cmp(&lo) != Some(std::cmp::Ordering::Greater) {
        lo -= 1.0;
        hi += 1.0;
    }
    let pad = 0.05 * (hi - lo);
    let draw = || -> std::result::Result<(), Box<dyn std::error::Error>> {
        let root = BitMapBackend::new(path, (900, 540)).into_drawing_area();
        root.fill(&WHITE)?;
        let mut chart = ChartBuilder::on(&root)
            .caption(title, ("sans-serif", 22))
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(60)
            .build_cartesian_2d(0.0..x_max, (lo - pad)..(hi + pad))?;
        chart
            .configure_mesh()
            .x_desc("environment steps")
            .y_desc("episode return")
            .draw()?;
        chart
            .draw_series(LineSeries::new(
                rows.iter().map(|r| (r.env_steps as f64, r.episode_return)),
                RGBColor(150, 150, 150).stroke_width(1),
            ))?
            .label("training episode")
            .legend(|(x, y)| PathElement::new([(x, y), (x + 20, y)], RGBColor(150, 150, 150)));
        if !evals.is_empty() {
            let band: Vec<(f64, f64)> = evals
                .iter()
                .map(|&(x, m, s)| (x, m + s))
                .chain(evals.iter().rev().map(|&(x, m, s)| (x, m - s)))
                .collect();
            chart.draw_series(std::iter::once(Polygon::new(band, BLUE.mix(0.2).filled())))?;
            chart
                .draw_series(LineSeries::new(
                    evals.iter().map(|&(x, m, _)| (x, m)),
                    BLUE.stroke_width(2),
                ))?
                .label("evaluation mean ± std")
                .legend(|(x, y)| PathElement::new([(x, y), (x + 20, y)], BLUE.stroke_width(2)));
        }
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::LowerRight)
            .border_style(BLACK)
            .background_style(WHITE.mix(0.8))
            .draw()?;
        root.present()?;
        Ok(())
    };
    draw().map_err(|e| anyhow::anyhow!("drawing {}: {e}", path.display()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn truncation_keeps_rows_up_to_the_checkpoint() {
        let dir = std::env::temp_dir().join(format!("trmrl-train-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join(PROGRESS);
        std::fs::write(
            &p,
            format!("{HEADER}\n200,-1,,,,,,,1.0\n400,-2,-3,1,,,,,2.0\n600,-4,,,,,,,3.0\n"),
        )
        .unwrap();
        truncate_progress(&p, 400).unwrap();
        let rows = read_progress(&p).unwrap();
        assert_eq!(rows.len(), 2);
        assert_eq!(rows[1].eval_mean, Some(-3.0));
        assert_eq!(last_wall(&p), 2.0);
        write_curve(&dir.join(CURVE), &rows, "t").unwrap();
        assert!(dir.join(CURVE).metadata().unwrap().len() > 1000);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    fn args(
        out: Option<PathBuf>,
        config: Option<PathBuf>,
        resume: Option<PathBuf>,
        steps: u64,
    ) -> TrainArgs {
        TrainArgs {
            algo: Algo::Sac,
            model_loss: None,
            env: None,
            steps: Some(steps),
            preset: None,
            set: vec![],
            seed: None,
            out,
            resume,
            config,
            device: None,
            parallel: false,
            quiet: true,
            max_iterations: None,
            extend_to: None,
        }
    }

    /// The numeric columns that must repeat exactly (everything but the wall clock).
    fn numbers(dir: &Path) -> Vec<String> {
        let text = std::fs::read_to_string(dir.join(PROGRESS)).unwrap();
        text.lines()
            .map(|l| l.rsplit_once(',').unwrap().0.to_string())
            .collect()
    }

    /// A run killed after its checkpoint at 400 steps (with a row written after it) and resumed
    /// to 800 steps writes the same progress as an uninterrupted 800-step run.
    #[test]
    fn resume_continues_a_killed_run_with_the_same_numbers() {
        let root = std::env::temp_dir().join(format!("trmrl-train-resume-{}", std::process::id()));
        std::fs::create_dir_all(&root).unwrap();
        let config = root.join("small.toml");
        std::fs::write(
            &config,
            "env = \"pendulum\"\nseed = 3\nstart_steps = 200\nupdate_after = 200\neval_every = 400\n\
             eval_episodes = 2\ncheckpoint_every = 400\nbuffer_capacity = 5000\n\
             [sac]\nhidden = [16]\nbatch_size = 16\n",
        )
        .unwrap();
        let (whole, parts) = (root.join("whole"), root.join("parts"));
        run(args(Some(whole.clone()), Some(config.clone()), None, 800)).unwrap();
        run(args(Some(parts.clone()), Some(config.clone()), None, 400)).unwrap();
        // Starting over in a directory with a run is refused.
        let err = run(args(Some(parts.clone()), Some(config), None, 400)).unwrap_err();
        assert!(err.to_string().contains("--resume"), "{err}");
        // The kill: a row after the last checkpoint that the resumed run must replace.
        let mut f = std::fs::OpenOptions::new()
            .append(true)
            .open(parts.join(PROGRESS))
            .unwrap();
        writeln!(f, "600,-1,,,,,,,9.0").unwrap();
        drop(f);
        run(args(None, None, Some(parts.clone()), 800)).unwrap();
        let (a, b) = (numbers(&whole), numbers(&parts));
        assert_eq!(a.len(), 5, "header and four episodes");
        assert_eq!(a, b);
        assert!(parts.join(CURVE).exists());
        let leftovers = std::fs::read_dir(&parts)
            .unwrap()
            .filter(|e| {
                e.as_ref()
                    .unwrap()
                    .file_name()
                    .to_string_lossy()
                    .contains(".tmp")
            })
            .count();
        assert_eq!(leftovers, 0, "no temporary file is left behind");
        std::fs::remove_dir_all(&root).unwrap();
    }

    #[test]
    fn next_checkpoint_step() {
        assert_eq!(next_multiple(0, 2000), 2000);
        assert_eq!(next_multiple(2000, 2000), 4000);
        assert_eq!(next_multiple(2199, 2000), 4000);
        assert_eq!(next_multiple(5, 0), u64::MAX);
    }
}
