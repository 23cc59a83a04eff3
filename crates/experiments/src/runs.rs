//! Reading finished or running training directories and aggregating them across seeds:
//! the shared part of `trmrl plot` and `trmrl compare`.
//!
//! Everything here is a pure function of the files (no drawing, no printing):
//! - [`read_run`] reads `config.toml` (algorithm, family, preset, seed, budget), every
//!   curve of `progress.csv` (columns looked up by name) and whether `summary.json` exists;
//! - [`group_runs`] groups runs by algorithm (and family and preset where the runs differ
//!   in those) in order of first appearance;
//! - [`aggregate`] puts a group's curves on a common grid by linear interpolation and takes
//!   the median and quartiles across seeds at every grid point;
//! - [`thresholds`] counts the samples each algorithm needs to reach a fraction of the best
//!   final return, or of a reference algorithm's.
//!
//! Meta-RL runs (`trmrl train --algo trmrl|trmrl-ls|pearl`) write
//! `env_steps,...,test_return_mean,...,train_return_mean,test_prior_mean,...,wall_s`; SAC runs
//! (`env_steps,episode_return,eval_mean,...`) are read too, with `eval_mean` as the test return
//! and `episode_return` as the training return.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};

/// Files of a run directory.
pub const CONFIG: &str = "config.toml";
pub const PROGRESS: &str = "progress.csv";
pub const SUMMARY: &str = "summary.json";
pub const CHECKPOINT: &str = "checkpoint.bin";

/// Which curve of `progress.csv` to aggregate.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Metric {
    /// Test return after adaptation (`test_return_mean`).
    Test,
    /// Test return of the first episode, `z` from the prior (`test_prior_mean`).
    Prior,
    /// Mean return of the iteration's training episodes (`train_return_mean`).
    Train,
}

impl Metric {
    /// Column names that hold this metric, preferred first (meta-RL, then SAC).
    fn columns(self) -> &'static [&'static str] {
        match self {
            Metric::Test => &["test_return_mean", "eval_mean"],
            Metric::Prior => &["test_prior_mean"],
            Metric::Train => &["train_return_mean", "episode_return"],
        }
    }

    /// Axis and table text.
    pub fn describe(self) -> &'static str {
        match self {
            Metric::Test => "test return",
            Metric::Prior => "prior test return",
            Metric::Train => "training return",
        }
    }
}

/// A curve: `(env_steps, value)` at the rows where the value is present, in file order.
pub type Curve = Vec<(f64, f64)>;

/// One run directory.
#[derive(Clone, Debug)]
pub struct Run {
    pub dir: PathBuf,
    pub algo: String,
    pub env: String,
    pub preset: String,
    pub seed: Option<u64>,
    /// Every other setting of its `config.toml` as `dotted.key -> value` (seed and budget
    /// left out), to tell variants of one algorithm apart.
    pub settings: BTreeMap<String, String>,
    /// `summary.json` exists: the run reached its budget.
    pub finished: bool,
    /// `env_steps` of the last row.
    pub last_x: f64,
    /// `wall_s` of the last row.
    pub wall_s: f64,
    pub test: Curve,
    pub prior: Curve,
    pub train: Curve,
    /// The diagnostic columns ([`is_diagnostic`]) of the last evaluation row, in the file's
    /// order; empty for agents that log none.
    pub diagnostics: Vec<(String, f64)>,
}

/// Whether a `progress.csv` column is one of the meta-RL diagnostics of issue 12 that
/// `trmrl compare` gathers into `diagnostics.csv`: the test KL (`kl_test`), the posterior's
/// leave-one-out R^2 per kind of task parameter (`r2_*`) and the model's prediction errors
/// relative to predicting no change (`model_*_rel`).
pub fn is_diagnostic(column: &str) -> bool {
    column == "kl_test"
        || column.starts_with("r2_")
        || (column.starts_with("model_") && column.ends_with("_rel"))
}

impl Run {
    pub fn curve(&self, metric: Metric) -> &Curve {
        match metric {
            Metric::Test => &self.test,
            Metric::Prior => &self.prior,
            Metric::Train => &self.train,
        }
    }

    /// The last value of `metric` (the final evaluation for `test`).
    pub fn final_value(&self, metric: Metric) -> Option<f64> {
        self.curve(metric).last().map(|p| p.1)
    }

    /// The adaptation gain at the final evaluation: the test return after adaptation minus
    /// the first episode's (from the prior) at the same `env_steps`. `None` for a run that
    /// does not log the first episode there (SAC on one task). For agents without memory
    /// (`sac-multitask`, `ppo`) the two episodes differ only in their start states, so their
    /// gain measures that noise.
    pub fn final_gain(&self) -> Option<f64> {
        Some(self.final_value(Metric::Test)? - self.final_prior()?)
    }

    /// The first episode's return (from the prior) at the final evaluation; `None` for a run
    /// that does not log it there.
    pub fn final_prior(&self) -> Option<f64> {
        let &(x, _) = self.test.last()?;
        Some(self.prior.iter().rev().find(|p| p.0 == x)?.1)
    }
}

/// What `config.toml` says about a run.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct RunConfig {
    pub algo: Option<String>,
    pub env: Option<String>,
    pub preset: Option<String>,
    pub seed: Option<u64>,
    pub budget: Option<u64>,
    /// See [`Run::settings`].
    pub settings: BTreeMap<String, String>,
}

/// Completes a run's configuration table with the keys its agent reads (see
/// [`set_completion`]); `None` leaves the table as written.
pub type Completion = fn(&toml::Table) -> Option<toml::Table>;

static COMPLETION: std::sync::OnceLock<Completion> = std::sync::OnceLock::new();

/// Installs the function that completes a meta-RL run's `config.toml` with every key its
/// agent reads, so that a file written before a key existed gets the value the run was
/// resumed with (the configuration's default) and old and new runs of one setting compare
/// equal. The command line installs one that knows the agents' configuration types; this
/// crate knows none of them, and without one files are compared as written. The first call
/// wins.
pub fn set_completion(f: Completion) {
    let _ = COMPLETION.set(f);
}

fn complete(table: &toml::Table) -> toml::Table {
    let mut t = table.clone();
    // The backend is not a setting of the run's numbers' meaning.
    t.remove("device");
    COMPLETION.get().and_then(|f| f(&t)).unwrap_or(t)
}

/// A setting's value as [`Run::settings`] shows it.
pub fn show_value(v: &toml::Value) -> String {
    match v {
        toml::Value::String(text) => text.clone(),
        // Most settings are f32 written as f64 (0.1 becomes 0.10000000149011612): the legend
        // shows the value as the f32 it was.
        toml::Value::Float(x) if (*x as f32) as f64 == *x => (*x as f32).to_string(),
        other => other.to_string(),
    }
}

/// `table` flattened to `dotted.key -> value`, without the keys that differ between the seeds
/// and budgets of one experiment (and `algo`, `preset`, the family, which group runs anyway).
/// A warm start's source differs between seeds too (each continues its own seed's run), so
/// only whether a run was warm-started sets it apart.
fn settings_of(table: &toml::Table) -> BTreeMap<String, String> {
    fn walk(prefix: &str, t: &toml::Table, out: &mut BTreeMap<String, String>) {
        for (k, v) in t {
            let key = if prefix.is_empty() {
                k.clone()
            } else {
                format!("{prefix}.{k}")
            };
            match v {
                toml::Value::Table(inner) => walk(&key, inner, out),
                other => {
                    out.insert(key, show_value(other));
                }
            }
        }
    }
    let mut out = BTreeMap::new();
    walk("", &complete(table), &mut out);
    for k in [
        "algo",
        "preset",
        "seed",
        "steps",
        "env",
        "meta.env",
        "meta.budget",
    ] {
        out.remove(k);
    }
    if let Some(source) = out.get_mut("warm_start") {
        *source = "yes".into();
    }
    out
}

/// Reads `dir/config.toml` (missing file: everything `None`).
pub fn read_config(dir: &Path) -> Result<RunConfig> {
    let path = dir.join(CONFIG);
    if !path.is_file() {
        return Ok(RunConfig::default());
    }
    let text =
        std::fs::read_to_string(&path).with_context(|| format!("reading {}", path.display()))?;
    let table: toml::Table = text
        .parse()
        .with_context(|| format!("parsing {}", path.display()))?;
    let meta = table.get("meta").and_then(|m| m.as_table());
    let s = |v: Option<&toml::Value>| v.and_then(|v| v.as_str()).map(String::from);
    let u = |v: Option<&toml::Value>| {
        v.and_then(|v| v.as_integer())
            .and_then(|i| u64::try_from(i).ok())
    };
    Ok(RunConfig {
        algo: s(table.get("algo")),
        env: s(meta.and_then(|m| m.get("env"))).or_else(|| s(table.get("env"))),
        preset: s(table.get("preset")),
        seed: u(table.get("seed")),
        budget: u(meta.and_then(|m| m.get("budget"))).or_else(|| u(table.get("steps"))),
        settings: settings_of(&table),
    })
}

/// The parsed rows of a `progress.csv`.
#[derive(Clone, Debug, Default)]
struct Progress {
    last_x: f64,
    wall_s: f64,
    test: Curve,
    prior: Curve,
    train: Curve,
    diagnostics: Vec<(String, f64)>,
    sac: bool,
}

fn read_progress(path: &Path) -> Result<Progress> {
    let mut rdr = csv::ReaderBuilder::new()
        .flexible(true)
        .from_path(path)
        .with_context(|| format!("reading {}", path.display()))?;
    let header = rdr
        .headers()
        .with_context(|| format!("reading {}", path.display()))?
        .clone();
    let find = |names: &[&str]| {
        names
            .iter()
            .find_map(|n| header.iter().position(|c| c == *n))
    };
    let Some(cx) = find(&["env_steps"]) else {
        bail!(
            "{} has no env_steps column (not a trmrl progress file)",
            path.display()
        );
    };
    let (ct, cp, cr, cw) = (
        find(Metric::Test.columns()),
        find(Metric::Prior.columns()),
        find(Metric::Train.columns()),
        find(&["wall_s"]),
    );
    let diagnostic_columns: Vec<(usize, &str)> = header
        .iter()
        .enumerate()
        .filter(|(_, c)| is_diagnostic(c))
        .collect();
    let mut out = Progress {
        sac: header.iter().any(|c| c == "eval_mean"),
        ..Progress::default()
    };
    let records: Vec<csv::StringRecord> = rdr
        .records()
        .collect::<std::result::Result<_, _>>()
        .with_context(|| format!("reading {}", path.display()))?;
    let n = records.len();
    for (i, rec) in records.iter().enumerate() {
        // A last row shorter than the header is a write in progress (a running job).
        if i + 1 == n && rec.len() < header.len() {
            break;
        }
        let line = rec.position().map_or(i + 2, |p| p.line() as usize);
        let num = |c: Option<usize>| -> Result<Option<f64>> {
            match c.and_then(|c| rec.get(c)).map(str::trim) {
                None | Some("") => Ok(None),
                Some(s) => s.parse::<f64>().map(Some).map_err(|_| {
                    anyhow::anyhow!("{} line {line}: '{s}' is not a number", path.display())
                }),
            }
        };
        let Some(x) = num(Some(cx))? else {
            bail!("{} line {line}: empty env_steps", path.display());
        };
        out.last_x = x;
        if let Some(w) = num(cw)? {
            out.wall_s = w;
        }
        let evaluated = num(ct)?.is_some();
        for (c, curve) in [
            (ct, &mut out.test),
            (cp, &mut out.prior),
            (cr, &mut out.train),
        ] {
            if let Some(v) = num(c)?
                && v.is_finite()
            {
                curve.push((x, v));
            }
        }
        if evaluated && !diagnostic_columns.is_empty() {
            out.diagnostics.clear();
            for &(c, name) in &diagnostic_columns {
                if let Some(v) = num(Some(c))? {
                    out.diagnostics.push((name.to_string(), v));
                }
            }
        }
    }
    Ok(out)
}

/// Reads one run directory. Errors (one line each): the directory is missing, it has no
/// `progress.csv`, or that file has no evaluation row (no `test_return_mean` value).
pub fn read_run(dir: &Path) -> Result<Run> {
    if !dir.is_dir() {
        bail!("run directory {} does not exist", dir.display());
    }
    let progress = dir.join(PROGRESS);
    if !progress.is_file() {
        bail!(
            "{} has no {PROGRESS} (not a training run directory, or a run that has not started)",
            dir.display()
        );
    }
    let p = read_progress(&progress)?;
    if p.test.is_empty() {
        bail!(
            "{} has no evaluations yet (no row with a test return)",
            progress.display()
        );
    }
    let cfg = read_config(dir)?;
    let algo = match cfg.algo {
        Some(a) => a,
        None if p.sac => "sac".to_string(),
        None => bail!("{}: no `algo` key", dir.join(CONFIG).display()),
    };
    Ok(Run {
        dir: dir.to_path_buf(),
        algo,
        env: cfg.env.unwrap_or_else(|| "?".into()),
        preset: cfg.preset.unwrap_or_else(|| "-".into()),
        seed: cfg.seed,
        settings: cfg.settings,
        finished: dir.join(SUMMARY).is_file(),
        last_x: p.last_x,
        wall_s: p.wall_s,
        test: p.test,
        prior: p.prior,
        train: p.train,
        diagnostics: p.diagnostics,
    })
}

/// `env_steps` of the last complete row of `dir/progress.csv`, if there is one.
pub fn last_env_steps(dir: &Path) -> Option<f64> {
    read_progress(&dir.join(PROGRESS))
        .ok()
        .filter(|p| p.last_x > 0.0)
        .map(|p| p.last_x)
}

/// Runs of one algorithm (on one family with one preset).
#[derive(Clone, Debug)]
pub struct Group {
    /// Legend and table text: the algorithm, with family and preset when the runs differ in them.
    pub label: String,
    pub algo: String,
    pub runs: Vec<Run>,
}

/// Groups `runs` by algorithm, family, preset and the settings in which runs of one
/// algorithm differ (anything in `config.toml` but seed and budget), in order of first
/// appearance. The label is the algorithm name, followed in parentheses by the family and/or
/// preset when not every run shares them, and by the differing settings as `key=value`
/// (`key=-` where a run's file lacks the key).
pub fn group_runs(runs: Vec<Run>) -> Vec<Group> {
    let same_env = runs.iter().all(|r| r.env == runs[0].env);
    let same_preset = runs.iter().all(|r| r.preset == runs[0].preset);
    // Per algorithm, the keys on which its runs disagree.
    let mut differing: BTreeMap<String, Vec<String>> = BTreeMap::new();
    for r in &runs {
        let keys = differing.entry(r.algo.clone()).or_default();
        for other in runs.iter().filter(|o| o.algo == r.algo) {
            for k in r.settings.keys().chain(other.settings.keys()) {
                if r.settings.get(k) != other.settings.get(k) && !keys.contains(k) {
                    keys.push(k.clone());
                }
            }
        }
    }
    for keys in differing.values_mut() {
        keys.sort();
    }
    let variant = |r: &Run| -> Vec<String> {
        differing[r.algo.as_str()]
            .iter()
            .map(|k| format!("{k}={}", r.settings.get(k).map_or("-", String::as_str)))
            .collect()
    };
    let mut groups: Vec<(String, String, Vec<String>, Group)> = vec![];
    for run in runs {
        let v = variant(&run);
        match groups
            .iter_mut()
            .find(|(e, p, w, g)| g.algo == run.algo && *e == run.env && *p == run.preset && *w == v)
        {
            Some((_, _, _, g)) => g.runs.push(run),
            None => {
                let mut extra = vec![];
                if !same_env {
                    extra.push(run.env.clone());
                }
                if !same_preset {
                    extra.push(run.preset.clone());
                }
                extra.extend(v.iter().cloned());
                let label = if extra.is_empty() {
                    run.algo.clone()
                } else {
                    format!("{} ({})", run.algo, extra.join(", "))
                };
                groups.push((
                    run.env.clone(),
                    run.preset.clone(),
                    v,
                    Group {
                        label,
                        algo: run.algo.clone(),
                        runs: vec![run],
                    },
                ));
            }
        }
    }
    groups.into_iter().map(|(_, _, _, g)| g).collect()
}

/// The value of the piecewise-linear curve through `points` (sorted by x) at `x`, for
/// `x` within the points' range; `None` outside it. Points with the same x: the last wins.
pub fn interpolate(points: &[(f64, f64)], x: f64) -> Option<f64> {
    let first = points.first()?;
    let last = points.last()?;
    if x < first.0 || x > last.0 {
        return None;
    }
    // The first point at or right of x.
    let k = points.partition_point(|p| p.0 < x);
    let (x1, y1) = points[k];
    if x1 == x {
        // Several points at x: take the last of them.
        let j = points.partition_point(|p| p.0 <= x) - 1;
        return Some(points[j].1);
    }
    let (x0, y0) = points[k - 1];
    Some(y0 + (y1 - y0) * (x - x0) / (x1 - x0))
}

/// The `q`-quantile (0..=1) of `v` by linear interpolation between order statistics (NumPy's
/// default). `NaN` for an empty slice.
pub fn quantile(v: &[f64], q: f64) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    let pos = q.clamp(0.0, 1.0) * (s.len() - 1) as f64;
    let (i, frac) = (pos.floor() as usize, pos - pos.floor());
    // frac == 0 must not touch the next value: it may be infinite (a run that never got there).
    if i + 1 < s.len() && frac > 0.0 {
        s[i] + frac * (s[i + 1] - s[i])
    } else {
        s[i]
    }
}

/// The distinct items of `items`, in order of first appearance.
pub fn distinct<'a>(items: impl IntoIterator<Item = &'a str>) -> Vec<&'a str> {
    let mut out: Vec<&str> = vec![];
    for s in items {
        if !out.contains(&s) {
            out.push(s);
        }
    }
    out
}

pub fn median(v: &[f64]) -> f64 {
    quantile(v, 0.5)
}

/// A group's curve across seeds: median and quartiles on a common grid. With a single run,
/// `lo` and `hi` are `NaN` (no band).
#[derive(Clone, Debug, PartialEq)]
pub struct Aggregate {
    pub x: Vec<f64>,
    pub median: Vec<f64>,
    pub lo: Vec<f64>,
    pub hi: Vec<f64>,
}

/// Sorted by x (stable: rows in file order keep their order at equal x).
fn sorted(curve: &[(f64, f64)]) -> Curve {
    let mut c = curve.to_vec();
    c.sort_by(|a, b| a.0.total_cmp(&b.0));
    c
}

/// Median and interquartile range of `curves` on the union of their x values from the
/// largest first x to the smallest last x (where every curve is defined, so nothing is
/// extrapolated), each curve linearly interpolated there.
pub fn aggregate(curves: &[&Curve]) -> Aggregate {
    let curves: Vec<Curve> = curves
        .iter()
        .filter(|c| !c.is_empty())
        .map(|c| sorted(c))
        .collect();
    let empty = Aggregate {
        x: vec![],
        median: vec![],
        lo: vec![],
        hi: vec![],
    };
    if curves.is_empty() {
        return empty;
    }
    let start = curves.iter().map(|c| c[0].0).fold(f64::MIN, f64::max);
    let end = curves
        .iter()
        .map(|c| c[c.len() - 1].0)
        .fold(f64::MAX, f64::min);
    let mut grid: Vec<f64> = curves
        .iter()
        .flatten()
        .map(|p| p.0)
        .filter(|&x| x >= start && x <= end)
        .collect();
    grid.sort_by(f64::total_cmp);
    grid.dedup();
    let single = curves.len() == 1;
    let mut out = empty;
    for x in grid {
        let ys: Vec<f64> = curves.iter().filter_map(|c| interpolate(c, x)).collect();
        out.x.push(x);
        out.median.push(median(&ys));
        if single {
            out.lo.push(f64::NAN);
            out.hi.push(f64::NAN);
        } else {
            out.lo.push(quantile(&ys, 0.25));
            out.hi.push(quantile(&ys, 0.75));
        }
    }
    out
}

/// Per-group numbers for the tables of `plot` and `compare`.
#[derive(Clone, Debug, PartialEq)]
pub struct GroupStats {
    pub label: String,
    pub runs: usize,
    /// Runs that reached their budget (`summary.json`).
    pub finished: usize,
    /// Smallest and largest last `env_steps` over the runs.
    pub last_x: (f64, f64),
    /// Median over runs of the last value of the metric.
    pub median_final: f64,
    /// First and third quartiles over runs of the last value of the metric (both the median
    /// for one run).
    pub final_quartiles: (f64, f64),
    /// Median over runs of [`Run::final_gain`] (the runs that log it); `NaN` when none does.
    pub median_gain: f64,
    /// Median over runs of the last `wall_s`.
    pub median_wall_s: f64,
}

pub fn group_stats(g: &Group, metric: Metric) -> GroupStats {
    let finals: Vec<f64> = g
        .runs
        .iter()
        .filter_map(|r| r.final_value(metric))
        .collect();
    let walls: Vec<f64> = g.runs.iter().map(|r| r.wall_s).collect();
    let gains: Vec<f64> = g.runs.iter().filter_map(Run::final_gain).collect();
    let xs = g.runs.iter().map(|r| r.last_x);
    GroupStats {
        label: g.label.clone(),
        runs: g.runs.len(),
        finished: g.runs.iter().filter(|r| r.finished).count(),
        last_x: (
            xs.clone().fold(f64::INFINITY, f64::min),
            xs.fold(f64::NEG_INFINITY, f64::max),
        ),
        median_final: median(&finals),
        final_quartiles: (quantile(&finals, 0.25), quantile(&finals, 0.75)),
        median_gain: median(&gains),
        median_wall_s: median(&walls),
    }
}

/// The first x at which `curve` (in file order) is at least `threshold`.
pub fn first_reaching(curve: &[(f64, f64)], threshold: f64) -> Option<f64> {
    curve.iter().find(|p| p.1 >= threshold).map(|p| p.0)
}

/// Samples to reach one threshold, over a group's runs.
#[derive(Clone, Debug, PartialEq)]
pub struct Reach {
    pub threshold: f64,
    /// Runs whose test return reached the threshold at some evaluation.
    pub reached: usize,
    pub runs: usize,
    /// Median over runs of the first evaluation's x at or above the threshold, a run that
    /// never reached it counting as infinitely many samples: `None` when more than half of
    /// the runs did not reach it (the median is then not a number of samples).
    pub median_samples: Option<f64>,
}

impl Reach {
    /// Table text: `"12000"`, `"12000 (2/3)"` when not every run got there, or
    /// `"not reached (1/3)"`.
    pub fn describe(&self) -> String {
        let count = if self.reached < self.runs {
            format!(" ({}/{})", self.reached, self.runs)
        } else {
            String::new()
        };
        match self.median_samples {
            Some(x) => format!("{x}{count}"),
            None => format!("not reached{count}"),
        }
    }
}

pub fn reach(g: &Group, threshold: f64) -> Reach {
    let xs: Vec<f64> = g
        .runs
        .iter()
        .map(|r| first_reaching(&r.test, threshold).unwrap_or(f64::INFINITY))
        .collect();
    let m = median(&xs);
    Reach {
        threshold,
        reached: xs.iter().filter(|x| x.is_finite()).count(),
        runs: xs.len(),
        median_samples: m.is_finite().then_some(m),
    }
}

/// How the thresholds were set.
#[derive(Clone, Debug, PartialEq)]
pub struct Thresholds {
    /// The return the fractions are taken of: the reference group's median final test return,
    /// or, without one, the max over groups.
    pub best: f64,
    /// The label of the group whose median final test return is `best`.
    pub by: String,
    /// `by` is the reference asked for (not the best group).
    pub is_reference: bool,
    /// The return levels, one per fraction.
    pub levels: Vec<f64>,
    /// `None`: `fraction * best`. `Some(base)`: `best` is not positive, so a fraction of it
    /// means nothing; the levels are `base + fraction * (best - base)` with `base` the lowest
    /// median first evaluation over groups.
    pub base: Option<f64>,
    /// A reference was asked for but has no final evaluation among `groups` (its jobs have
    /// not evaluated yet): its name. `best` is then the max over groups.
    pub reference_missing: Option<String>,
}

/// The group of algorithm `name`: the one labelled `name`, else the first of that algorithm.
pub fn find_group<'a>(groups: &'a [Group], name: &str) -> Option<&'a Group> {
    groups
        .iter()
        .find(|g| g.label == name)
        .or_else(|| groups.iter().find(|g| g.algo == name))
}

/// Return levels at `fractions` of a reference return: the median final test return of the
/// group of algorithm `reference` (issue 12 measures samples to 50% and 80% of the oracle's
/// final return), or, without one, the best median final test return over `groups`.
pub fn thresholds(groups: &[Group], fractions: &[f64], reference: Option<&str>) -> Thresholds {
    let finals: Vec<(&str, f64)> = groups
        .iter()
        .map(|g| (g.label.as_str(), group_stats(g, Metric::Test).median_final))
        .filter(|(_, v)| v.is_finite())
        .collect();
    let of_reference = reference.and_then(|name| {
        let label = find_group(groups, name)?.label.as_str();
        finals.iter().find(|(l, _)| *l == label).copied()
    });
    let reference_missing = match (reference, of_reference) {
        (Some(name), None) => Some(name.to_string()),
        _ => None,
    };
    let (by, best) = of_reference.unwrap_or_else(|| {
        finals.iter().copied().fold(
            ("", f64::NEG_INFINITY),
            |a, b| if b.1 > a.1 { b } else { a },
        )
    });
    let by = by.to_string();
    let is_reference = of_reference.is_some();
    if best > 0.0 || !best.is_finite() {
        return Thresholds {
            best,
            by,
            is_reference,
            levels: fractions.iter().map(|f| f * best).collect(),
            base: None,
            reference_missing,
        };
    }
    let base = groups
        .iter()
        .map(|g| {
            let firsts: Vec<f64> = g
                .runs
                .iter()
                .filter_map(|r| r.test.first().map(|p| p.1))
                .collect();
            median(&firsts)
        })
        .filter(|v| v.is_finite())
        .fold(f64::INFINITY, f64::min)
        .min(best);
    Thresholds {
        best,
        by,
        is_reference,
        levels: fractions.iter().map(|f| base + f * (best - base)).collect(),
        base: Some(base),
        reference_missing,
    }
}

/// Seconds as `"42 s"`, `"12.5 min"` or `"3.2 h"`.
pub fn human_seconds(s: f64) -> String {
    if !s.is_finite() {
        "-".into()
    } else if s < 120.0 {
        format!("{s:.0} s")
    } else if s < 7200.0 {
        format!("{:.1} min", s / 60.0)
    } else {
        format!("{:.1} h", s / 3600.0)
    }
}

/// A number with at most 4 decimals and no trailing zeros.
pub fn short(v: f64) -> String {
    if !v.is_finite() {
        return "-".into();
    }
    let s = format!("{v:.4}");
    let s = s.trim_end_matches('0').trim_end_matches('.');
    if s == "-0" { "0".into() } else { s.into() }
}

#[cfg(test)]
mod tests {
    use super::*;

    const HEADER: &str = "env_steps,iteration,test_return_mean,test_return_std,train_return_mean,test_prior_mean,grad_steps,model_loss,q_loss,wall_s";

    /// A run directory with `rows` of `(env_steps, Option<test>, train, wall)`.
    fn write_run(
        root: &Path,
        name: &str,
        algo: &str,
        seed: u64,
        rows: &[(u64, Option<f64>, f64, f64)],
    ) -> PathBuf {
        let dir = root.join(name);
        std::fs::create_dir_all(&dir).unwrap();
        std::fs::write(
            dir.join(CONFIG),
            format!(
                "algo = \"{algo}\"\npreset = \"cpu\"\nseed = {seed}\n[meta]\nenv = \"point\"\nbudget = 1000\n"
            ),
        )
        .unwrap();
        let mut text = format!("{HEADER}\n");
        for (k, (x, t, tr, w)) in rows.iter().enumerate() {
            let (tm, ts, tp) = match t {
                Some(v) => (format!("{v}"), "1".to_string(), format!("{}", v - 1.0)),
                None => Default::default(),
            };
            text.push_str(&format!(
                "{x},{k},{tm},{ts},{tr},{tp},{},0.5,,{w}\n",
                10 * k
            ));
        }
        std::fs::write(dir.join(PROGRESS), text).unwrap();
        dir
    }

    #[test]
    fn reads_config_and_curves_by_column_name() {
        let tmp = tempfile::tempdir().unwrap();
        let dir = write_run(
            tmp.path(),
            "a",
            "trmrl",
            3,
            &[
                (100, Some(1.0), -1.0, 0.5),
                (200, None, -2.0, 1.0),
                (300, Some(3.0), -3.0, 1.5),
            ],
        );
        let run = read_run(&dir).unwrap();
        assert_eq!(run.algo, "trmrl");
        assert_eq!(run.env, "point");
        assert_eq!(run.preset, "cpu");
        assert_eq!(run.seed, Some(3));
        assert!(!run.finished);
        assert_eq!(run.test, vec![(100.0, 1.0), (300.0, 3.0)]);
        assert_eq!(run.prior, vec![(100.0, 0.0), (300.0, 2.0)]);
        assert_eq!(run.train.len(), 3);
        assert_eq!(run.last_x, 300.0);
        assert_eq!(run.wall_s, 1.5);
        assert_eq!(run.final_value(Metric::Test), Some(3.0));
        std::fs::write(dir.join(SUMMARY), "{}").unwrap();
        assert!(read_run(&dir).unwrap().finished);

        // A half-written last row (a running job) is left out.
        let mut text = std::fs::read_to_string(dir.join(PROGRESS)).unwrap();
        text.push_str("400,3,4.0");
        std::fs::write(dir.join(PROGRESS), text).unwrap();
        assert_eq!(read_run(&dir).unwrap().test.len(), 2);
    }

    /// The diagnostics come from the last row with an evaluation, by column name; other
    /// losses (`model_loss`) are not diagnostics.
    #[test]
    fn reads_the_last_evaluations_diagnostics() {
        let tmp = tempfile::tempdir().unwrap();
        let dir = write_run(tmp.path(), "d", "trmrl", 0, &[(100, Some(1.0), 0.0, 1.0)]);
        std::fs::write(
            dir.join(PROGRESS),
            "env_steps,test_return_mean,test_prior_mean,model_loss,model_state_rel,kl_test,r2_slope,wall_s\n\
             100,1,0.5,3,0.9,5,0.25,1\n200,2,1.5,2,0.8,6,,2\n300,,,1,,,,3\n",
        )
        .unwrap();
        let run = read_run(&dir).unwrap();
        assert_eq!(
            run.diagnostics,
            vec![
                ("model_state_rel".to_string(), 0.8),
                ("kl_test".to_string(), 6.0)
            ]
        );
        assert!(!is_diagnostic("model_loss") && is_diagnostic("model_reward_rel"));
    }

    #[test]
    fn reads_sac_runs() {
        let tmp = tempfile::tempdir().unwrap();
        let dir = tmp.path().join("sac");
        std::fs::create_dir_all(&dir).unwrap();
        std::fs::write(
            dir.join(CONFIG),
            "env = \"pendulum\"\nseed = 1\nsteps = 800\n",
        )
        .unwrap();
        std::fs::write(
            dir.join(PROGRESS),
            "env_steps,episode_return,eval_mean,eval_std,q_loss,policy_loss,alpha,entropy,wall_s\n\
             200,-1,,,,,,,1.0\n400,-2,-3,1,,,,,2.0\n",
        )
        .unwrap();
        let run = read_run(&dir).unwrap();
        assert_eq!((run.algo.as_str(), run.env.as_str()), ("sac", "pendulum"));
        assert_eq!(read_config(&dir).unwrap().budget, Some(800));
        assert_eq!(run.test, vec![(400.0, -3.0)]);
        assert_eq!(run.train, vec![(200.0, -1.0), (400.0, -2.0)]);
    }

    #[test]
    fn one_line_errors_for_bad_directories() {
        let tmp = tempfile::tempdir().unwrap();
        let err = read_run(&tmp.path().join("nope")).unwrap_err().to_string();
        assert!(err.contains("does not exist"), "{err}");
        let err = read_run(tmp.path()).unwrap_err().to_string();
        assert!(err.contains("has no progress.csv"), "{err}");
        let dir = write_run(tmp.path(), "b", "pearl", 0, &[(100, None, -1.0, 1.0)]);
        let err = read_run(&dir).unwrap_err().to_string();
        assert!(err.contains("no evaluations"), "{err}");
        std::fs::write(dir.join(PROGRESS), format!("{HEADER}\n10,0,x,,,,,,,1\n")).unwrap();
        let err = format!("{:#}", read_run(&dir).unwrap_err());
        assert!(err.contains("line 2") && err.contains("'x'"), "{err}");
        assert_eq!(err.lines().count(), 1);
    }

    #[test]
    fn interpolation_and_quantiles() {
        let c = [(0.0, 0.0), (10.0, 10.0), (20.0, 0.0)];
        assert_eq!(interpolate(&c, 5.0), Some(5.0));
        assert_eq!(interpolate(&c, 15.0), Some(5.0));
        assert_eq!(interpolate(&c, 10.0), Some(10.0));
        assert_eq!(interpolate(&c, 0.0), Some(0.0));
        assert_eq!(interpolate(&c, 20.0), Some(0.0));
        assert_eq!(interpolate(&c, 21.0), None);
        assert_eq!(interpolate(&c, -1.0), None);
        assert_eq!(interpolate(&[(1.0, 1.0), (1.0, 2.0)], 1.0), Some(2.0));
        assert_eq!(interpolate(&[], 1.0), None);

        assert_eq!(median(&[3.0, 1.0, 2.0]), 2.0);
        assert_eq!(median(&[4.0, 1.0, 2.0, 3.0]), 2.5);
        assert_eq!(quantile(&[1.0, 2.0, 3.0, 4.0, 5.0], 0.25), 2.0);
        assert_eq!(quantile(&[1.0, 2.0], 0.25), 1.25);
        assert_eq!(quantile(&[7.0], 0.75), 7.0);
        assert!(median(&[]).is_nan());
    }

    #[test]
    fn aggregate_on_common_grid() {
        // Evaluations at slightly different samples; the grid stops at the shortest run.
        let a: Curve = vec![(0.0, 0.0), (100.0, 10.0), (200.0, 20.0)];
        let b: Curve = vec![(0.0, 2.0), (110.0, 13.0), (210.0, 23.0), (300.0, 30.0)];
        let c: Curve = vec![(0.0, 4.0), (90.0, 13.0), (190.0, 23.0), (250.0, 99.0)];
        let agg = aggregate(&[&a, &b, &c]);
        assert_eq!(agg.x, vec![0.0, 90.0, 100.0, 110.0, 190.0, 200.0]);
        assert_eq!(agg.median[0], 2.0);
        assert_eq!((agg.lo[0], agg.hi[0]), (1.0, 3.0));
        // At 100: a = 10, b = 2 + 11 * 100/110 = 12, c = 13 + 10 * 10/100 = 14.
        assert!((agg.median[2] - 12.0).abs() < 1e-12);
        assert!((agg.lo[2] - 11.0).abs() < 1e-12 && (agg.hi[2] - 13.0).abs() < 1e-12);

        // A curve that starts late moves the start of the grid (no extrapolation).
        let d: Curve = vec![(100.0, 0.0), (200.0, 1.0)];
        assert_eq!(aggregate(&[&a, &d]).x, vec![100.0, 200.0]);

        // One run: its own points, no band.
        let one = aggregate(&[&b]);
        assert_eq!(one.x, vec![0.0, 110.0, 210.0, 300.0]);
        assert_eq!(one.median, vec![2.0, 13.0, 23.0, 30.0]);
        assert!(one.lo.iter().chain(&one.hi).all(|v| v.is_nan()));
        assert!(aggregate(&[]).x.is_empty());
    }

    fn run(algo: &str, seed: u64, env: &str, test: Curve) -> Run {
        Run {
            dir: PathBuf::from(format!("{algo}-s{seed}")),
            algo: algo.into(),
            env: env.into(),
            preset: "cpu".into(),
            seed: Some(seed),
            settings: BTreeMap::new(),
            finished: true,
            last_x: test.last().unwrap().0,
            wall_s: 10.0 * (seed + 1) as f64,
            test,
            prior: vec![],
            train: vec![],
            diagnostics: vec![],
        }
    }

    #[test]
    fn groups_by_algorithm_and_labels_differences() {
        let c: Curve = vec![(0.0, 1.0)];
        let g = group_runs(vec![
            run("trmrl", 0, "point", c.clone()),
            run("pearl", 0, "point", c.clone()),
            run("trmrl", 1, "point", c.clone()),
        ]);
        let labels: Vec<&str> = g.iter().map(|g| g.label.as_str()).collect();
        assert_eq!(labels, ["trmrl", "pearl"]);
        assert_eq!(g[0].runs.len(), 2);

        let g = group_runs(vec![
            run("trmrl", 0, "point", c.clone()),
            run("trmrl", 0, "walker", c.clone()),
        ]);
        let labels: Vec<&str> = g.iter().map(|g| g.label.as_str()).collect();
        assert_eq!(labels, ["trmrl (point)", "trmrl (walker)"]);

        // Variants of one algorithm: split by the settings they differ in, seeds kept together.
        let with = |seed, window: Option<&str>| {
            let mut r = run("trmrl", seed, "walker", c.clone());
            r.settings.insert("kl_lambda".into(), "0.1".into());
            if let Some(w) = window {
                r.settings.insert("context_window".into(), w.into());
            }
            r
        };
        let g = group_runs(vec![
            with(0, None),
            with(0, Some("600")),
            with(1, None),
            with(1, Some("600")),
            run("pearl", 0, "walker", c.clone()),
        ]);
        let labels: Vec<&str> = g.iter().map(|g| g.label.as_str()).collect();
        assert_eq!(
            labels,
            [
                "trmrl (context_window=-)",
                "trmrl (context_window=600)",
                "pearl"
            ]
        );
        assert!(g.iter().take(2).all(|g| g.runs.len() == 2));
    }

    /// Warm-started seeds continue different source runs and still form one group, apart
    /// from the runs started from nothing.
    #[test]
    fn warm_started_seeds_share_their_settings() {
        let table = |seed: i64, from: Option<&str>| {
            let mut t = toml::Table::new();
            t.insert("algo".into(), "sac-oracle".into());
            t.insert("seed".into(), seed.into());
            if let Some(f) = from {
                t.insert("warm_start".into(), f.into());
            }
            settings_of(&t)
        };
        let a = table(0, Some("runs/w/sac-multitask-s0"));
        assert_eq!(a, table(2, Some("runs/w/sac-multitask-s2")));
        assert_eq!(a["warm_start"], "yes");
        assert_ne!(a, table(0, None));
    }

    #[test]
    fn thresholds_and_samples_to_reach_them() {
        let g = group_runs(vec![
            run(
                "trmrl",
                0,
                "p",
                vec![(0.0, 0.0), (100.0, 60.0), (200.0, 100.0)],
            ),
            run(
                "trmrl",
                1,
                "p",
                vec![(0.0, 0.0), (150.0, 90.0), (250.0, 80.0)],
            ),
            run(
                "trmrl",
                2,
                "p",
                vec![(0.0, 0.0), (100.0, 10.0), (200.0, 120.0)],
            ),
            run(
                "pearl",
                0,
                "p",
                vec![(0.0, 0.0), (100.0, 20.0), (200.0, 50.0)],
            ),
            run(
                "pearl",
                1,
                "p",
                vec![(0.0, 0.0), (100.0, 45.0), (200.0, 40.0)],
            ),
        ]);
        let s = group_stats(&g[0], Metric::Test);
        assert_eq!((s.runs, s.finished, s.median_final), (3, 3, 100.0));
        assert_eq!(s.last_x, (200.0, 250.0));
        assert_eq!(s.median_wall_s, 20.0);
        assert_eq!(s.final_quartiles, (90.0, 110.0));
        // No run logs its first episode: no gain.
        assert!(s.median_gain.is_nan());
        let t = thresholds(&g, &[0.5, 0.8], None);
        assert_eq!(
            (t.best, t.by.as_str(), t.levels.clone(), t.base),
            (100.0, "trmrl", vec![50.0, 80.0], None)
        );
        // A reference algorithm sets the levels; one without evaluations is reported.
        let t = thresholds(&g, &[0.5, 0.8], Some("pearl"));
        assert_eq!(
            (t.best, t.by.as_str(), t.levels),
            (45.0, "pearl", vec![22.5, 36.0])
        );
        assert_eq!(t.reference_missing, None);
        let t = thresholds(&g, &[0.5], Some("sac-oracle"));
        assert_eq!(
            (t.best, t.reference_missing),
            (100.0, Some("sac-oracle".into()))
        );
        // trmrl reaches 50 at 100, 150, 200 and 80 at 200, 150, 200.
        let r = reach(&g[0], 50.0);
        assert_eq!((r.reached, r.median_samples), (3, Some(150.0)));
        assert_eq!(r.describe(), "150");
        assert_eq!(reach(&g[0], 80.0).median_samples, Some(200.0));
        // pearl: one of two runs reaches 50 (median over {200, inf} is inf).
        let r = reach(&g[1], 50.0);
        assert_eq!((r.reached, r.runs, r.median_samples), (1, 2, None));
        assert_eq!(r.describe(), "not reached (1/2)");
        let r = reach(&g[1], 40.0);
        assert_eq!(r.describe(), "150");
        let three = group_runs(vec![
            run("x", 0, "p", vec![(0.0, 0.0), (10.0, 5.0)]),
            run("x", 1, "p", vec![(0.0, 0.0), (20.0, 5.0)]),
            run("x", 2, "p", vec![(0.0, 0.0), (30.0, 1.0)]),
        ]);
        assert_eq!(reach(&three[0], 5.0).describe(), "20 (2/3)");

        // Negative returns: levels between the lowest start and the best final.
        let neg = group_runs(vec![run("a", 0, "p", vec![(0.0, -100.0), (10.0, -20.0)])]);
        let t = thresholds(&neg, &[0.5], None);
        assert_eq!(
            (t.best, t.base, t.levels),
            (-20.0, Some(-100.0), vec![-60.0])
        );
    }

    /// The adaptation gain is taken at the final evaluation's row, per run, then the median.
    #[test]
    fn adaptation_gain_at_the_final_evaluation() {
        let mut a = run("trmrl", 0, "p", vec![(100.0, 30.0), (200.0, 50.0)]);
        a.prior = vec![(100.0, 10.0), (200.0, 40.0)];
        let mut b = run("trmrl", 1, "p", vec![(100.0, 20.0), (200.0, 70.0)]);
        b.prior = vec![(100.0, 25.0), (200.0, 40.0)];
        let mut c = run("trmrl", 2, "p", vec![(100.0, 20.0), (300.0, 60.0)]);
        // Its first episode was not logged at the final evaluation: no gain from this run.
        c.prior = vec![(100.0, 5.0)];
        assert_eq!(
            (a.final_gain(), b.final_gain(), c.final_gain()),
            (Some(10.0), Some(30.0), None)
        );
        let s = group_stats(&group_runs(vec![a, b, c])[0], Metric::Test);
        assert_eq!(s.median_gain, 20.0);
        assert_eq!(s.median_final, 60.0);
        assert_eq!(s.final_quartiles, (55.0, 65.0));
    }
}
