//! `trmrl env`: inspect the task families and look at episodes.
//!
//! * `trmrl env info --env walker` prints the dimensions, the parameter distributions and a
//!   sample of tasks (`--xml FILE` also writes the MJCF of training task 0).
//! * `trmrl env rollout --env walker --task K --policy random --steps 200 --seed S --out DIR`
//!   runs one episode of task `K` (`K`, `train/K` or `test/K`) and writes `DIR/rollout.csv`
//!   (`step,reward,obs0..,act0..`), `DIR/rollout.png` (a strip of frames), `DIR/rollout.gif`
//!   (every second control step) and `DIR/task.json` (the task's parameters).
//!
//! Tasks come from `sample_tasks(n_train, n_test, task_seed)` of the family, the same call
//! the trainers make, so `train/K` here is the `K`-th training task of a run with the same
//! task seed and family settings.

use anyhow::{Context, Result, bail};
use clap::{Args, Subcommand, ValueEnum};
use std::io::Write;
use std::path::PathBuf;
use trmrl_envs::pendulum::PendulumFamily;
use trmrl_envs::point::PointFamily;
use trmrl_envs::{Frame, RandomPolicy, Task, TaskFamily, TaskSet};
use trmrl_walker::{WalkerConfig, WalkerFamily};

#[derive(Args, Debug)]
pub struct EnvArgs {
    #[command(subcommand)]
    command: EnvCommand,
}

#[derive(Subcommand, Debug)]
enum EnvCommand {
    /// Print dimensions, parameter distributions and a sample of tasks.
    Info(InfoArgs),
    /// Run one episode; write rollout.csv, a frame strip and an animated GIF.
    Rollout(RolloutArgs),
}

/// Which family, with which settings and task sample.
#[derive(Args, Debug, Clone)]
pub struct FamilyArgs {
    /// Task family: point, pendulum or walker.
    #[arg(long, default_value = "walker")]
    pub env: String,
    /// Seed of the task sample (training and test tasks).
    #[arg(long, default_value_t = 0)]
    pub task_seed: u64,
    /// Number of training tasks (default: the family's; walker 120).
    #[arg(long)]
    pub n_train: Option<usize>,
    /// Number of held-out test tasks (default: the family's; walker 30).
    #[arg(long)]
    pub n_test: Option<usize>,
    /// Walker: the named task distribution to start from, `paper` (the authors'), `wide`
    /// (steeper slopes, lower friction) or `speed` (the authors' physics, a target speed per
    /// task); the config file and flags override it.
    #[arg(long, default_value = "paper")]
    pub walker_preset: String,
    /// Walker settings from a TOML file (fields of `WalkerConfig`); flags override it.
    #[arg(long)]
    pub walker_config: Option<PathBuf>,
    /// Walker: kinds of variation to switch off (density, friction, damping, foot, slope,
    /// speed).
    #[arg(long, value_delimiter = ',')]
    pub fixed: Vec<String>,
    /// Walker: vary only these kinds (to study one factor); the others stay nominal.
    #[arg(long, value_delimiter = ',')]
    pub only: Option<Vec<String>>,
}

impl FamilyArgs {
    /// The family these arguments describe.
    pub fn build(&self) -> Result<Box<dyn TaskFamily>> {
        let walker_only = self.walker_config.is_some()
            || !self.fixed.is_empty()
            || self.only.is_some()
            || self.walker_preset != "paper";
        if walker_only && self.env != "walker" {
            bail!(
                "--walker-preset, --walker-config, --fixed and --only apply to --env walker only"
            );
        }
        Ok(match self.env.as_str() {
            "point" => {
                let mut f = PointFamily::default();
                f.n_train = self.n_train.unwrap_or(f.n_train);
                f.n_test = self.n_test.unwrap_or(f.n_test);
                Box::new(f)
            }
            "pendulum" => {
                let mut f = PendulumFamily::default();
                f.n_train = self.n_train.unwrap_or(f.n_train);
                f.n_test = self.n_test.unwrap_or(f.n_test);
                Box::new(f)
            }
            "walker" => {
                let mut cfg = match &self.walker_config {
                    Some(path) => {
                        let text = std::fs::read_to_string(path)
                            .with_context(|| format!("reading {}", path.display()))?;
                        let mut base =
                            toml::Table::try_from(WalkerConfig::preset(&self.walker_preset)?)?;
                        let file: toml::Table = toml::from_str(&text).map_err(|e| {
                            anyhow::anyhow!("{}: {}", path.display(), one_line(&e.to_string()))
                        })?;
                        base.extend(file);
                        base.try_into::<WalkerConfig>().map_err(|e| {
                            anyhow::anyhow!("{}: {}", path.display(), one_line(&e.to_string()))
                        })?
                    }
                    None => WalkerConfig::preset(&self.walker_preset)?,
                };
                if let Some(only) = &self.only {
                    let kinds: Vec<&str> = only.iter().map(String::as_str).collect();
                    cfg = cfg.only(&kinds)?;
                }
                let fixed: Vec<&str> = self.fixed.iter().map(String::as_str).collect();
                cfg = cfg.without(&fixed)?;
                cfg.n_train = self.n_train.unwrap_or(cfg.n_train);
                cfg.n_test = self.n_test.unwrap_or(cfg.n_test);
                Box::new(WalkerFamily::new(cfg)?)
            }
            other => bail!(
                "unknown environment '{other}' (known: {})",
                trmrl_walker::FAMILIES.join(", ")
            ),
        })
    }
}

/// Joins a multi-line message (TOML errors quote the file) into one line.
pub(crate) fn one_line(s: &str) -> String {
    s.split_whitespace().collect::<Vec<_>>().join(" ")
}

#[derive(Args, Debug)]
struct InfoArgs {
    #[command(flatten)]
    family: FamilyArgs,
    /// How many training tasks to print.
    #[arg(long, default_value_t = 3)]
    show: usize,
    /// Walker: also write the MJCF of training task 0 to this file (e.g. for
    /// scripts/bench_walker_python.py).
    #[arg(long)]
    xml: Option<PathBuf>,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
enum PolicyKind {
    /// Uniform actions in the bounds.
    Random,
    /// All-zero actions.
    Zero,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
enum Picture {
    Strip,
    Gif,
    Both,
    None,
}

#[derive(Args, Debug)]
struct RolloutArgs {
    #[command(flatten)]
    family: FamilyArgs,
    /// Task: `K` or `train/K` (K-th training task) or `test/K`.
    #[arg(long, default_value = "0")]
    task: String,
    /// Policy that chooses the actions.
    #[arg(long, value_enum, default_value_t = PolicyKind::Random)]
    policy: PolicyKind,
    /// Control steps (default: the episode length).
    #[arg(long)]
    steps: Option<usize>,
    /// Seed of the initial state and of the random policy.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Output folder (created).
    #[arg(long)]
    out: PathBuf,
    /// Pictures to draw.
    #[arg(long, value_enum, default_value_t = Picture::Both)]
    picture: Picture,
    /// Panels in the frame strip.
    #[arg(long, default_value_t = 12)]
    frames: usize,
}

pub fn run(args: EnvArgs) -> Result<()> {
    match args.command {
        EnvCommand::Info(a) => info(a),
        EnvCommand::Rollout(a) => rollout(a),
    }
}

fn info(a: InfoArgs) -> Result<()> {
    let fam = a.family.build()?;
    let spec = fam.spec();
    let (n_train, n_test) = fam.task_counts();
    println!("family      {}", fam.name());
    println!("observation {} numbers", spec.obs_dim);
    println!(
        "action      {} numbers in [{}, {}]",
        spec.act_dim,
        fmt_list(&spec.act_low),
        fmt_list(&spec.act_high)
    );
    println!(
        "episode     {} steps of {} s (truncated, not terminated)",
        spec.episode_len, spec.control_dt
    );
    println!(
        "tasks       {n_train} train + {n_test} test from --task-seed {}",
        a.family.task_seed
    );
    println!("parameters  {}", fam.params().len());
    for p in fam.params() {
        println!(
            "  {:<28} {:<32} [{:.4}, {:.4}]",
            p.name, p.distribution, p.range.0, p.range.1
        );
    }
    let tasks = fam.sample_tasks(n_train, n_test, a.family.task_seed);
    for t in tasks.train.iter().take(a.show) {
        let desc: Vec<String> = fam
            .describe(t)
            .iter()
            .map(|(k, v)| format!("{k}={v:.4}"))
            .collect();
        println!("{}: {}", t.label(), desc.join(" "));
    }
    if let Some(path) = &a.xml {
        if fam.name() != "walker" {
            bail!("--xml needs --env walker");
        }
        let task = tasks.train.first().context("no training task")?;
        let p = trmrl_walker::WalkerParams::from_task(task)?;
        std::fs::write(path, trmrl_walker::mjcf::walker_xml(&p))
            .with_context(|| format!("writing {}", path.display()))?;
        println!("wrote the MJCF of {} to {}", task.label(), path.display());
    }
    Ok(())
}

fn fmt_list(v: &[f32]) -> String {
    let first = v.first().copied().unwrap_or(0.0);
    if v.iter().all(|&x| x == first) {
        format!("{first}")
    } else {
        format!("{v:?}")
    }
}

/// Picks the task named by `--task` out of the sample.
fn pick_task<'a>(tasks: &'a TaskSet, name: &str) -> Result<&'a Task> {
    let (list, side, idx) = match name.split_once('/') {
        Some(("train", k)) => (&tasks.train, "train", k),
        Some(("test", k)) => (&tasks.test, "test", k),
        None => (&tasks.train, "train", name),
        Some(_) => bail!("--task '{name}': expected K, train/K or test/K"),
    };
    let k: usize = idx
        .parse()
        .map_err(|_| anyhow::anyhow!("--task '{name}': '{idx}' is not an index"))?;
    list.get(k).ok_or_else(|| {
        anyhow::anyhow!(
            "--task {side}/{k}: only {} {side} tasks (change --n-{side})",
            list.len()
        )
    })
}

fn rollout(a: RolloutArgs) -> Result<()> {
    let fam = a.family.build()?;
    let (n_train, n_test) = fam.task_counts();
    let tasks = fam.sample_tasks(n_train, n_test, a.family.task_seed);
    let task = pick_task(&tasks, &a.task)?;
    let mut env = fam.make_env(task)?;
    let spec = env.spec().clone();
    let steps = a.steps.unwrap_or(spec.episode_len);
    if steps == 0 {
        bail!("--steps must be at least 1");
    }
    if a.frames == 0 {
        bail!("--frames must be at least 1");
    }
    std::fs::create_dir_all(&a.out).with_context(|| format!("creating {}", a.out.display()))?;

    // The policy gets its own stream so that the initial state does not depend on it.
    let mut random = RandomPolicy::new(&spec, a.seed.wrapping_add(0x9e37_79b9_7f4a_7c15));
    let mut obs = vec![0.0f32; spec.obs_dim];
    let mut act = vec![0.0f32; spec.act_dim];
    env.reset(a.seed, &mut obs);

    let csv_path = a.out.join("rollout.csv");
    let file = std::fs::File::create(&csv_path)
        .with_context(|| format!("creating {}", csv_path.display()))?;
    let mut csv = std::io::BufWriter::new(file);
    let mut header = vec!["step".to_string(), "reward".to_string()];
    header.extend((0..spec.obs_dim).map(|i| format!("obs{i}")));
    header.extend((0..spec.act_dim).map(|i| format!("act{i}")));
    writeln!(csv, "{}", header.join(","))?;

    // Frames for the strip at evenly spaced steps (the first is the initial state), and
    // every second step for the GIF (20 pictures per simulated second for the walker).
    let strip_at: Vec<usize> = if a.frames == 1 {
        vec![steps]
    } else {
        (0..a.frames).map(|i| i * steps / (a.frames - 1)).collect()
    };
    let mut strip: Vec<Frame> = Vec::new();
    let mut gif: Vec<Frame> = vec![env.frame()];
    if strip_at.contains(&0) {
        strip.push(env.frame());
    }
    let mut ret = 0.0f64;
    for t in 0..steps {
        // Each row is (s_t, a_t, r_t): the observation the action was chosen from.
        match a.policy {
            PolicyKind::Random => random.act(&obs, &mut act),
            PolicyKind::Zero => act.iter_mut().for_each(|x| *x = 0.0),
        }
        let row_obs = obs.clone();
        let out = env.step(&act, &mut obs);
        ret += out.reward as f64;
        let mut row = vec![t.to_string(), out.reward.to_string()];
        row.extend(row_obs.iter().map(|x| x.to_string()));
        row.extend(act.iter().map(|x| x.to_string()));
        writeln!(csv, "{}", row.join(","))?;
        if strip_at.contains(&(t + 1)) {
            strip.push(env.frame());
        }
        if (t + 1) % 2 == 0 {
            gif.push(env.frame());
        }
    }
    csv.flush()?;

    let task_path = a.out.join("task.json");
    let described: serde_json::Map<String, serde_json::Value> = fam
        .describe(task)
        .into_iter()
        .map(|(k, v)| (k, serde_json::json!(v)))
        .collect();
    let meta = serde_json::json!({
        "family": fam.name(),
        "task": task.label(),
        "task_seed": a.family.task_seed,
        "seed": a.seed,
        "policy": format!("{:?}", a.policy).to_lowercase(),
        "steps": steps,
        "return": ret,
        "params": described,
    });
    std::fs::write(&task_path, serde_json::to_string_pretty(&meta)? + "\n")
        .with_context(|| format!("writing {}", task_path.display()))?;

    let mut written = vec![
        csv_path.display().to_string(),
        task_path.display().to_string(),
    ];
    if matches!(a.picture, Picture::Strip | Picture::Both) {
        let path = a.out.join("rollout.png");
        let cols = strip.len().min(6);
        trmrl_envs::draw::frame_strip(&strip, &path, cols, 240)?;
        written.push(path.display().to_string());
    }
    if matches!(a.picture, Picture::Gif | Picture::Both) {
        let path = a.out.join("rollout.gif");
        let delay = (2.0 * spec.control_dt * 1000.0).round().clamp(20.0, 1000.0) as u32;
        trmrl_envs::draw::animated_gif(&gif, &path, 320, delay)?;
        written.push(path.display().to_string());
    }
    println!(
        "{} {}: {steps} steps, return {ret:.3}; wrote {}",
        fam.name(),
        task.label(),
        written.join(", ")
    );
    Ok(())
}
