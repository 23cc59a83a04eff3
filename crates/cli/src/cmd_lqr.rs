//! `trmrl lqr ...`: the online-LQR part of the paper from the command line.
//!
//! * `dare`  — solve one discounted DARE given as JSON (a stable interface for scripts).
//! * `run`   — the paper's experiment: TR-SGD vs OLS-SGD over many seeds, with
//!   `metrics.csv`, `summary.md` and the two learning-curve figures.
//! * `sweep` — the step-size fairness protocol (tune `c` per method on
//!   disjoint seeds, then evaluate at own-best and shared `c`).
//! * `bench` — wall-clock of the solvers, for the side-by-side with SciPy
//!   (`scripts/bench_lqr.py`).

use crate::plot::{BandPlot, BandSeries};
use anyhow::{Context, Result, bail};
use clap::{Args, Subcommand};
use indicatif::{ProgressBar, ProgressStyle};
use plotters::style::RGBColor;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::fmt::Write as _;
use std::io::Read;
use std::path::{Path, PathBuf};
use std::time::Instant;
use trmrl_experiments::fsio::write_atomic;
use trmrl_lqr::linalg::{from_rows, to_rows};
use trmrl_lqr::online::{IterRecord, Method, MethodRuns, OnlineConfig, run_seed};
use trmrl_lqr::sweep::{SweepResult, log_grid, median, quantile, sweep};
use trmrl_lqr::{Lqr, solve_dare};

/// `trmrl lqr`.
#[derive(Args)]
pub struct LqrArgs {
    #[command(subcommand)]
    command: LqrCommand,
}

#[derive(Subcommand)]
enum LqrCommand {
    /// Solve one discounted DARE read from JSON; print {"p","gain","residual"}.
    Dare(DareArgs),
    /// The 20-dimensional experiment: TR-SGD vs OLS-SGD, metrics and figures.
    Run(RunArgs),
    /// Step-size fairness: tune c per method on tuning seeds, evaluate on others.
    Sweep(SweepArgs),
    /// Time the DARE and Lyapunov solvers (compare with scripts/bench_lqr.py).
    Bench(BenchArgs),
}

/// Entry point of `trmrl lqr`.
pub fn run(args: LqrArgs) -> Result<()> {
    match args.command {
        LqrCommand::Dare(a) => dare(a),
        LqrCommand::Run(a) => run_experiment(a),
        LqrCommand::Sweep(a) => run_sweep(a),
        LqrCommand::Bench(a) => bench(a),
    }
}

// ---------------------------------------------------------------- dare

#[derive(Args)]
struct DareArgs {
    /// JSON file `{"a": [[..]], "b": [[..]], "q": [[..]], "r": [[..]], "gamma": 0.9}`, or `-` for stdin.
    #[arg(long)]
    input: PathBuf,
}

/// The JSON problem of `trmrl lqr dare` (rows of numbers; `gamma` defaults to 1).
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct DareInput {
    a: Vec<Vec<f64>>,
    b: Vec<Vec<f64>>,
    q: Vec<Vec<f64>>,
    r: Vec<Vec<f64>>,
    #[serde(default = "one")]
    gamma: f64,
}

fn one() -> f64 {
    1.0
}

#[derive(Serialize)]
struct DareOutput {
    p: Vec<Vec<f64>>,
    gain: Vec<Vec<f64>>,
    residual: f64,
}

fn dare(args: DareArgs) -> Result<()> {
    let text = if args.input.as_os_str() == "-" {
        let mut s = String::new();
        std::io::stdin()
            .read_to_string(&mut s)
            .context("cannot read the problem from stdin")?;
        s
    } else {
        std::fs::read_to_string(&args.input)
            .with_context(|| format!("cannot read {}", args.input.display()))?
    };
    let input: DareInput = serde_json::from_str(&text).with_context(|| {
        format!(
            "{} is not a DARE problem {{\"a\",\"b\",\"q\",\"r\",\"gamma\"}} of rows of numbers",
            args.input.display()
        )
    })?;
    let lqr = Lqr {
        a: from_rows(&input.a, "a")?,
        b: from_rows(&input.b, "b")?,
        q: from_rows(&input.q, "q")?,
        r: from_rows(&input.r, "r")?,
        gamma: input.gamma,
    };
    let sol = solve_dare(&lqr)?;
    let out = DareOutput {
        p: to_rows(sol.p.as_ref()),
        gain: to_rows(sol.gain.as_ref()),
        residual: sol.residual,
    };
    println!("{}", serde_json::to_string(&out)?);
    Ok(())
}

// ---------------------------------------------------------------- shared flags

/// Every setting of the experiment as an optional flag; unset flags keep the
/// value from `--config` or the default of [`OnlineConfig`].
#[derive(Args, Clone, Default)]
struct ExperimentFlags {
    /// TOML file with any keys of the experiment config (flags override it).
    #[arg(long)]
    config: Option<PathBuf>,
    /// State dimension n.
    #[arg(long)]
    n: Option<usize>,
    /// Input dimension m.
    #[arg(long)]
    m: Option<usize>,
    /// Discount g in (0, 1].
    #[arg(long)]
    gamma: Option<f64>,
    /// Input noise s_u of the exploratory trajectories.
    #[arg(long)]
    sigma_u: Option<f64>,
    /// Size of the rank-one initial perturbation.
    #[arg(long)]
    delta: Option<f64>,
    /// Ridge weight lambda.
    #[arg(long)]
    lambda: Option<f64>,
    /// Step-size exponent offset: alpha_i = c (1+i)^-(1/2+eps).
    #[arg(long)]
    eps: Option<f64>,
    /// Step constant c of TR-SGD.
    #[arg(long)]
    c_tr: Option<f64>,
    /// Step constant c of OLS-SGD.
    #[arg(long)]
    c_ols: Option<f64>,
    /// SGD iterations.
    #[arg(long)]
    iters: Option<usize>,
    /// Number of seeds.
    #[arg(long)]
    seeds: Option<usize>,
    /// First seed (seeds are first_seed .. first_seed + seeds).
    #[arg(long)]
    first_seed: Option<u64>,
    /// Trajectory length N.
    #[arg(long)]
    traj_len: Option<usize>,
    /// Rescale A to this spectral radius (> 1); `--rho none` for the paper's raw draw.
    #[arg(long, value_parser = parse_rho)]
    rho: Option<RhoFlag>,
    /// Entries of A are U[0, a_max].
    #[arg(long)]
    a_max: Option<f64>,
    /// Entries of B are U[0, b_max].
    #[arg(long)]
    b_max: Option<f64>,
    /// Q = q_scale I.
    #[arg(long)]
    q_scale: Option<f64>,
    /// R = r_scale I.
    #[arg(long)]
    r_scale: Option<f64>,
    /// Worker threads for the seeds (default: all cores). Results do not depend on it.
    #[arg(long)]
    threads: Option<usize>,
}

#[derive(Clone, Copy)]
struct RhoFlag(Option<f64>);

fn parse_rho(s: &str) -> std::result::Result<RhoFlag, String> {
    if s.eq_ignore_ascii_case("none") || s.eq_ignore_ascii_case("raw") {
        return Ok(RhoFlag(None));
    }
    s.parse::<f64>()
        .map(|v| RhoFlag(Some(v)))
        .map_err(|_| format!("'{s}' is neither a number nor 'none'"))
}

impl ExperimentFlags {
    /// Defaults, then the config file, then the flags; validated.
    fn resolve(&self) -> Result<OnlineConfig> {
        let mut cfg = match &self.config {
            Some(path) => {
                let text = std::fs::read_to_string(path)
                    .with_context(|| format!("cannot read config {}", path.display()))?;
                toml::from_str::<OnlineConfig>(&text).map_err(|e| {
                    anyhow::anyhow!("invalid config {}: {}", path.display(), e.message().trim())
                })?
            }
            None => OnlineConfig::default(),
        };
        macro_rules! set {
            ($($field:ident),*) => { $( if let Some(v) = self.$field { cfg.$field = v; } )* };
        }
        set!(
            n, m, gamma, sigma_u, delta, lambda, eps, c_tr, c_ols, iters, seeds, first_seed,
            traj_len
        );
        set!(a_max, b_max, q_scale, r_scale);
        if let Some(RhoFlag(rho)) = self.rho {
            cfg.target_rho = rho;
        }
        cfg.validate()?;
        Ok(cfg)
    }

    fn pool(&self) -> Result<rayon::ThreadPool> {
        let mut b = rayon::ThreadPoolBuilder::new();
        if let Some(t) = self.threads {
            if t == 0 {
                bail!("--threads must be at least 1");
            }
            b = b.num_threads(t);
        }
        b.build().context("cannot start the worker threads")
    }
}

fn progress_bar(total: u64, what: &str) -> ProgressBar {
    let bar = ProgressBar::new(total);
    bar.set_style(
        ProgressStyle::with_template(
            "{prefix} [{bar:40}] {percent:>3}% {elapsed_precise} eta {eta}",
        )
        .expect("valid template")
        .progress_chars("=> "),
    );
    bar.set_prefix(what.to_string());
    bar
}

fn fmt_num(v: f64) -> String {
    if v.is_finite() {
        format!("{v:.4e}")
    } else {
        "inf".into()
    }
}

// ---------------------------------------------------------------- run

#[derive(Args)]
struct RunArgs {
    #[command(flatten)]
    flags: ExperimentFlags,
    /// Output folder (created if missing).
    #[arg(long)]
    out: PathBuf,
}

/// All records of a run: per seed, per method.
struct RunData {
    cfg: OnlineConfig,
    /// `(seed, rho(A), [(method, records)])`, sorted by seed.
    seeds: Vec<(u64, f64, MethodRuns)>,
}

impl RunData {
    /// Values of `pick` at iteration `i` across seeds for `method`.
    fn column(&self, method: Method, i: usize, pick: fn(&IterRecord) -> f64) -> Vec<f64> {
        self.seeds
            .iter()
            .map(|(_, _, runs)| {
                let recs = &runs
                    .iter()
                    .find(|(m, _)| *m == method)
                    .expect("both methods run")
                    .1;
                pick(&recs[i])
            })
            .collect()
    }
}

fn run_experiment(args: RunArgs) -> Result<()> {
    let cfg = args.flags.resolve()?;
    let pool = args.flags.pool()?;
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("cannot create {}", args.out.display()))?;
    eprintln!(
        "online LQR: n = {}, m = {}, gamma = {}, rho(A) {}, {} seeds x {} iterations, c_tr = {:e}, c_ols = {:e}",
        cfg.n,
        cfg.m,
        cfg.gamma,
        cfg.target_rho
            .map_or("as drawn".to_string(), |r| format!("rescaled to {r}")),
        cfg.seeds,
        cfg.iters,
        cfg.c_tr,
        cfg.c_ols
    );
    let started = Instant::now();
    let bar = progress_bar((cfg.seeds * 2 * (cfg.iters + 1)) as u64, "seeds");
    let tick = |k: u64| bar.inc(k);
    let mut seeds: Vec<_> = pool.install(|| {
        cfg.seed_list()
            .par_iter()
            .map(|&seed| run_seed(&cfg, seed, &tick).map(|(sp, runs)| (seed, sp.rho_a, runs)))
            .collect::<trmrl_lqr::Result<Vec<_>>>()
    })?;
    bar.finish_and_clear();
    seeds.sort_by_key(|s| s.0);
    let data = RunData { cfg, seeds };
    let secs = started.elapsed().as_secs_f64();

    write_metrics(&data, &args.out.join("metrics.csv"))?;
    let summary = summary_markdown(&data, secs);
    write_atomic(&args.out.join("summary.md"), summary.as_bytes())?;
    let toml = toml::to_string(&data.cfg)?;
    write_atomic(&args.out.join("config.toml"), toml.as_bytes())?;
    curve_plot(&data, "value", &args.out.join("value_error.png"))?;
    curve_plot(&data, "model", &args.out.join("model_error.png"))?;
    println!("{summary}");
    eprintln!(
        "wrote {}/{{metrics.csv,summary.md,config.toml,value_error.png,model_error.png}}",
        args.out.display()
    );
    Ok(())
}

fn write_metrics(data: &RunData, path: &Path) -> Result<()> {
    let tmp = path.with_extension("tmp");
    {
        let mut w = csv::Writer::from_path(&tmp)
            .with_context(|| format!("cannot write {}", tmp.display()))?;
        w.write_record(["method", "seed", "iter", "value_error", "model_error"])?;
        for method in Method::ALL {
            for (seed, _, runs) in &data.seeds {
                let recs = &runs
                    .iter()
                    .find(|(m, _)| *m == method)
                    .expect("both methods run")
                    .1;
                for r in recs {
                    w.write_record([
                        method.name().to_string(),
                        seed.to_string(),
                        r.iter.to_string(),
                        num_csv(r.value_error),
                        num_csv(r.model_error),
                    ])?;
                }
            }
        }
        w.flush()?;
    }
    std::fs::rename(&tmp, path)?;
    Ok(())
}

/// Shortest round-trip text, `inf` for infinity.
fn num_csv(v: f64) -> String {
    if v.is_finite() {
        format!("{v}")
    } else {
        "inf".into()
    }
}

/// The iterations the summary reports: 0, a few in between, the last.
fn report_iters(iters: usize) -> Vec<usize> {
    let mut v: Vec<usize> = [0, iters / 100, iters / 10, iters / 4, iters / 2, iters]
        .into_iter()
        .collect();
    v.sort_unstable();
    v.dedup();
    v
}

fn summary_markdown(data: &RunData, secs: f64) -> String {
    let cfg = &data.cfg;
    let mut s = String::new();
    let rhos: Vec<f64> = data.seeds.iter().map(|x| x.1).collect();
    let _ = writeln!(s, "# Online LQR: TR-SGD vs OLS-SGD\n");
    let _ = writeln!(
        s,
        "n = {}, m = {}, gamma = {}, sigma_u = {}, delta = {}, lambda = {:e}, eps = {}, N = {}, \
         c_tr = {:e}, c_ols = {:e}; {} seeds ({}..{}), {} iterations; rho(A) median {:.3} (range {:.3}..{:.3}){}; {:.1} s.\n",
        cfg.n,
        cfg.m,
        cfg.gamma,
        cfg.sigma_u,
        cfg.delta,
        cfg.lambda,
        cfg.eps,
        cfg.traj_len,
        cfg.c_tr,
        cfg.c_ols,
        cfg.seeds,
        cfg.first_seed,
        cfg.first_seed + cfg.seeds as u64 - 1,
        cfg.iters,
        median(&rhos),
        rhos.iter().cloned().fold(f64::INFINITY, f64::min),
        rhos.iter().cloned().fold(0.0, f64::max),
        if cfg.target_rho.is_some() {
            " after rescaling"
        } else {
            " as drawn"
        },
        secs
    );
    let _ = writeln!(
        s,
        "Median [25%, 75%] across seeds. `inf`: the certainty-equivalent gain does not stabilize \
         the true discounted system (or the estimate has no DARE solution), so its value is infinite.\n"
    );
    let _ = writeln!(
        s,
        "| iter | method | value error | model error | seeds unstable |"
    );
    let _ = writeln!(s, "|---:|---|---|---|---:|");
    for i in report_iters(cfg.iters) {
        for method in Method::ALL {
            let ve = data.column(method, i, |r| r.value_error);
            let me = data.column(method, i, |r| r.model_error);
            let _ = writeln!(
                s,
                "| {i} | {} | {} [{}, {}] | {} [{}, {}] | {} |",
                method.name(),
                fmt_num(median(&ve)),
                fmt_num(quantile(&ve, 0.25)),
                fmt_num(quantile(&ve, 0.75)),
                fmt_num(median(&me)),
                fmt_num(quantile(&me, 0.25)),
                fmt_num(quantile(&me, 0.75)),
                ve.iter().filter(|v| !v.is_finite()).count()
            );
        }
    }
    let _ = writeln!(
        s,
        "\n| method | unstable iterates (all seeds, all iterations) | of |"
    );
    let _ = writeln!(s, "|---|---:|---:|");
    for method in Method::ALL {
        let count: usize = (0..=cfg.iters)
            .map(|i| {
                data.column(method, i, |r| r.value_error)
                    .iter()
                    .filter(|v| !v.is_finite())
                    .count()
            })
            .sum();
        let _ = writeln!(
            s,
            "| {} | {count} | {} |",
            method.name(),
            cfg.seeds * (cfg.iters + 1)
        );
    }
    let last = cfg.iters;
    let tr_v = data.column(Method::TrSgd, last, |r| r.value_error);
    let ols_v = data.column(Method::OlsSgd, last, |r| r.value_error);
    let tr_m = data.column(Method::TrSgd, last, |r| r.model_error);
    let ols_m = data.column(Method::OlsSgd, last, |r| r.model_error);
    let wins = |a: &[f64], b: &[f64]| a.iter().zip(b).filter(|(x, y)| x < y).count();
    let _ = writeln!(
        s,
        "\nAt the last iterate, paired by seed: TR-SGD has the lower value error on {} of {} seeds \
         (OLS-SGD on {}); OLS-SGD has the lower model error on {} of {} seeds (TR-SGD on {}).",
        wins(&tr_v, &ols_v),
        cfg.seeds,
        wins(&ols_v, &tr_v),
        wins(&ols_m, &tr_m),
        cfg.seeds,
        wins(&tr_m, &ols_m)
    );
    s
}

const TR_BLUE: RGBColor = RGBColor(31, 90, 200);
const OLS_RED: RGBColor = RGBColor(210, 40, 40);

fn curve_plot(data: &RunData, which: &str, path: &Path) -> Result<()> {
    let pick: fn(&IterRecord) -> f64 = if which == "value" {
        |r| r.value_error
    } else {
        |r| r.model_error
    };
    let x: Vec<f64> = (0..=data.cfg.iters).map(|i| i as f64).collect();
    let series = Method::ALL
        .into_iter()
        .map(|method| {
            let cols: Vec<Vec<f64>> = (0..=data.cfg.iters)
                .map(|i| data.column(method, i, pick))
                .collect();
            BandSeries {
                label: method.name().to_uppercase(),
                color: if method == Method::TrSgd {
                    TR_BLUE
                } else {
                    OLS_RED
                },
                dashed: method == Method::OlsSgd,
                x: x.clone(),
                median: cols.iter().map(|c| median(c)).collect(),
                lo: cols.iter().map(|c| quantile(c, 0.25)).collect(),
                hi: cols.iter().map(|c| quantile(c, 0.75)).collect(),
            }
        })
        .collect();
    let (title, y_label) = if which == "value" {
        ("Value error ||P^{K_i} - P*||_2", "value error")
    } else {
        ("Model error ||Theta_i - Theta||_2", "model error")
    };
    BandPlot {
        title: format!("{title}, n = {}, {} seeds", data.cfg.n, data.cfg.seeds),
        x_label: "iteration i".into(),
        y_label: y_label.into(),
        log_y: true,
        log_x: false,
        note: Some(
            "line: median over seeds; band: 25%-75%; gaps: median infinite (unstable); band at top edge: 75% infinite"
                .into(),
        ),
        series,
    }
    .save(path, 900, 560)
}

// ---------------------------------------------------------------- sweep

#[derive(Args)]
struct SweepArgs {
    #[command(flatten)]
    flags: ExperimentFlags,
    /// Smallest c of the log grid.
    #[arg(long, default_value_t = 1e-6)]
    c_min: f64,
    /// Largest c of the log grid.
    #[arg(long, default_value_t = 1e-1)]
    c_max: f64,
    /// Grid points per decade.
    #[arg(long, default_value_t = 2)]
    per_decade: usize,
    /// Number of tuning seeds.
    #[arg(long, default_value_t = 10)]
    tuning_seeds: usize,
    /// First tuning seed; tuning seeds must not overlap the evaluation seeds.
    #[arg(long, default_value_t = 1_000_000)]
    tuning_first_seed: u64,
    /// Output folder (sweep.md, sweep.json, tuning.csv).
    #[arg(long)]
    out: PathBuf,
}

fn run_sweep(args: SweepArgs) -> Result<()> {
    let cfg = args.flags.resolve()?;
    let pool = args.flags.pool()?;
    if !(args.c_min > 0.0 && args.c_max >= args.c_min && args.c_max.is_finite()) {
        bail!("--c-min and --c-max must satisfy 0 < c_min <= c_max");
    }
    if args.per_decade == 0 || args.tuning_seeds == 0 {
        bail!("--per-decade and --tuning-seeds must be at least 1");
    }
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("cannot create {}", args.out.display()))?;
    let grid = log_grid(args.c_min, args.c_max, args.per_decade);
    let tuning: Vec<u64> = (0..args.tuning_seeds as u64)
        .map(|s| args.tuning_first_seed + s)
        .collect();
    let bar = progress_bar((2 * grid.len() + 3 * cfg.seeds) as u64, "runs");
    let started = Instant::now();
    let tick = |k: u64| bar.inc(k);
    let result = pool.install(|| sweep(&cfg, &grid, &grid, &tuning, &tick))?;
    bar.finish_and_clear();
    let secs = started.elapsed().as_secs_f64();
    let md = sweep_markdown(&cfg, &result, &tuning, secs);
    write_atomic(&args.out.join("sweep.md"), md.as_bytes())?;
    write_atomic(
        &args.out.join("sweep.json"),
        serde_json::to_string_pretty(&result)?.as_bytes(),
    )?;
    let mut csv = String::from("method,c,median_value_error,median_model_error,unstable_seeds\n");
    for t in &result.tuning {
        let _ = writeln!(
            csv,
            "{},{},{},{},{}",
            t.method.name(),
            t.c,
            num_csv(t.median_value_error),
            num_csv(t.median_model_error),
            t.unstable_seeds
        );
    }
    write_atomic(&args.out.join("tuning.csv"), csv.as_bytes())?;
    write_atomic(
        &args.out.join("config.toml"),
        toml::to_string(&cfg)?.as_bytes(),
    )?;
    println!("{md}");
    Ok(())
}

fn sweep_markdown(cfg: &OnlineConfig, r: &SweepResult, tuning: &[u64], secs: f64) -> String {
    let mut s = String::new();
    let _ = writeln!(s, "# Step-size sweep: TR-SGD vs OLS-SGD\n");
    let _ = writeln!(
        s,
        "Tuning seeds {}..{} ({}), evaluation seeds {}..{} ({}), {} iterations, n = {}, gamma = {}, sigma_u = {}, \
         rho(A) {}; score = median final value error over tuning seeds; {:.0} s.\n",
        tuning[0],
        tuning[tuning.len() - 1],
        tuning.len(),
        cfg.first_seed,
        cfg.first_seed + cfg.seeds as u64 - 1,
        cfg.seeds,
        cfg.iters,
        cfg.n,
        cfg.gamma,
        cfg.sigma_u,
        cfg.target_rho
            .map_or("as drawn".to_string(), |v| format!("rescaled to {v}")),
        secs
    );
    let _ = writeln!(
        s,
        "## Tuning\n\n| c | TR-SGD value | TR-SGD model | TR unstable | OLS-SGD value | OLS-SGD model | OLS unstable |"
    );
    let _ = writeln!(s, "|---:|---|---|---:|---|---|---:|");
    let mut cs: Vec<f64> = r.tuning.iter().map(|t| t.c).collect();
    cs.sort_by(|a, b| a.partial_cmp(b).expect("finite grid"));
    cs.dedup();
    for c in cs {
        let cell = |m: Method| r.tuning.iter().find(|t| t.method == m && t.c == c);
        let (tr, ols) = (cell(Method::TrSgd), cell(Method::OlsSgd));
        let show = |t: Option<&trmrl_lqr::sweep::TuneCell>| match t {
            Some(t) => format!(
                "{} | {} | {}",
                fmt_num(t.median_value_error),
                fmt_num(t.median_model_error),
                t.unstable_seeds
            ),
            None => "- | - | -".into(),
        };
        let _ = writeln!(s, "| {c:.1e} | {} | {} |", show(tr), show(ols));
    }
    let _ = writeln!(
        s,
        "\nBest c: TR-SGD {:.1e}, OLS-SGD {:.1e}.\n",
        r.best_c_tr, r.best_c_ols
    );
    let _ = writeln!(s, "## Evaluation (final iterate, median [25%, 75%])\n");
    let _ = writeln!(
        s,
        "| setting | method | c | value error | model error | unstable iterates | lower value error on |"
    );
    let _ = writeln!(s, "|---|---|---:|---|---|---:|---:|");
    for e in &r.evaluation {
        let _ = writeln!(
            s,
            "| {} | {} | {:.1e} | {} [{}, {}] | {} [{}, {}] | {} | {}/{} |",
            e.setting,
            e.method.name(),
            e.c,
            fmt_num(e.value_median),
            fmt_num(e.value_q25),
            fmt_num(e.value_q75),
            fmt_num(e.model_median),
            fmt_num(e.model_q25),
            fmt_num(e.model_q75),
            e.unstable_iterates,
            e.wins_value,
            e.seeds
        );
    }
    s
}

// ---------------------------------------------------------------- bench

#[derive(Args)]
struct BenchArgs {
    /// State dimensions to time (m = n).
    #[arg(long, value_delimiter = ',', default_value = "20,50,100,200")]
    n: Vec<usize>,
    /// Problems per dimension (median time reported).
    #[arg(long, default_value_t = 10)]
    reps: usize,
    /// Discount.
    #[arg(long, default_value_t = 0.9)]
    gamma: f64,
    /// Print JSON lines instead of a table.
    #[arg(long)]
    json: bool,
}

#[derive(Serialize)]
struct BenchRow {
    n: usize,
    dare_sda_ms: f64,
    dare_warm_ms: f64,
    lyapunov_ms: f64,
    residual_max: f64,
}

fn bench(args: BenchArgs) -> Result<()> {
    use rand::SeedableRng;
    use trmrl_lqr::problem::{ProblemSpec, random_problem};
    use trmrl_lqr::{solve_dare_warm, solve_discounted_lyapunov};
    if args.reps == 0 {
        bail!("--reps must be at least 1");
    }
    if !args.json {
        println!(
            "| n | DARE (SDA) ms | DARE warm (Newton, 1e-3 perturbed gain) ms | Lyapunov ms | max residual |"
        );
        println!("|---:|---:|---:|---:|---:|");
    }
    for &n in &args.n {
        let spec = ProblemSpec::benchmark(n, args.gamma);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let (mut t_sda, mut t_warm, mut t_lyap, mut res) = (vec![], vec![], vec![], 0f64);
        for _ in 0..args.reps {
            let lqr = random_problem(&spec, &mut rng)?;
            let t = Instant::now();
            let sol = solve_dare(&lqr)?;
            t_sda.push(t.elapsed().as_secs_f64() * 1e3);
            res = res.max(sol.residual);
            let k0 = faer::Mat::from_fn(n, n, |i, j| {
                sol.gain[(i, j)] * (1.0 + 1e-3 * ((i * 7 + j * 3) % 5) as f64)
            });
            let t = Instant::now();
            let warm = solve_dare_warm(&lqr, k0.as_ref())?;
            t_warm.push(t.elapsed().as_secs_f64() * 1e3);
            res = res.max(warm.residual);
            // A stable A for the Lyapunov timing: scale to rho = 0.9.
            let rho = trmrl_lqr::linalg::spectral_radius(lqr.a.as_ref())?;
            let a = faer::Mat::from_fn(n, n, |i, j| lqr.a[(i, j)] * 0.9 / rho);
            let t = Instant::now();
            let _ = solve_discounted_lyapunov(a.as_ref(), lqr.q.as_ref(), args.gamma)?;
            t_lyap.push(t.elapsed().as_secs_f64() * 1e3);
        }
        let row = BenchRow {
            n,
            dare_sda_ms: median(&t_sda),
            dare_warm_ms: median(&t_warm),
            lyapunov_ms: median(&t_lyap),
            residual_max: res,
        };
        if args.json {
            println!("{}", serde_json::to_string(&row)?);
        } else {
            println!(
                "| {} | {:.3} | {:.3} | {:.3} | {:.1e} |",
                row.n, row.dare_sda_ms, row.dare_warm_ms, row.lyapunov_ms, row.residual_max
            );
        }
    }
    Ok(())
}
