//! The comparison file, its jobs and each job's state read from its directory, the job
//! arguments of `trmrl train`, and the samples-to-threshold table (issue 15's structure: the
//! command line keeps argument parsing and printing, [`crate::executor`] runs the jobs).
//!
//! ```toml
//! env = "walker"
//! preset = "cpu"                  # optional (train's default otherwise)
//! budget = 400000                 # environment samples per job
//! algos = ["trmrl", "trmrl-ls", "pearl"]
//! seeds = [0, 1, 2]
//! config = "extra.toml"           # optional: --config of every job, relative to this file
//! set = ["meta.eval_every=4"]     # optional: --set of every job
//! panels = [["trmrl", "pearl"], ["trmrl", "trmrl-ls"]]   # optional: compare.png's panels
//! [budget_per_algo]               # optional
//! pearl = 600000
//! [set_per_algo]                  # optional: --set of one algorithm's new jobs, after `set`
//! pearl = ["kl_lambda=0.001"]
//! [slurm]                         # optional: options of `--executor slurm` (see executor)
//! partition = "cpu"
//! time = "1-00:00:00"
//! ```
//!
//! Job `(algo, seed)` lives in `OUT/<algo>-s<seed>` (algorithms outer, seeds inner). A job
//! with `summary.json` is done, one with `checkpoint.bin` is resumed (`train --resume`, which
//! keeps the run's own configuration: a comparison budget above the run's is an error, never
//! a silent change), any other is new. Nothing in a job directory depends on which executor
//! ran it.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use serde::Deserialize;

use crate::fsio::write_atomic;
use crate::runs::{self, Metric};
use crate::slurm::SlurmOptions;

/// The comparison file.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Comparison {
    pub env: String,
    #[serde(default)]
    pub preset: Option<String>,
    pub budget: u64,
    pub algos: Vec<String>,
    pub seeds: Vec<u64>,
    #[serde(default)]
    pub config: Option<PathBuf>,
    #[serde(default)]
    pub set: Vec<String>,
    #[serde(default)]
    pub budget_per_algo: BTreeMap<String, u64>,
    /// Options of the Slurm executor (partition, time limit, account, memory, ...).
    #[serde(default)]
    pub slurm: SlurmOptions,
    /// Threads of each job: 1, or 2 to run the critic and the actor steps of each update side
    /// by side (`--set sac.parallel=true` for the algorithms of [`TWO_THREAD_ALGOS`], the same
    /// numbers) in the jobs that start. A Slurm task then asks for as many CPUs, and `--jobs`
    /// defaults to the machine's cores divided by this.
    #[serde(default = "one_thread")]
    pub threads_per_job: u32,
    /// Panels of `compare.png`, side by side, each a list of algorithms (the paper's baseline
    /// figure puts TRMRL-LS beside TRMRL in a panel of its own); empty: one panel of all.
    #[serde(default)]
    pub panels: Vec<Vec<String>>,
    /// The algorithm whose median final test return the samples-to-threshold levels are
    /// fractions of (issue 12: 50% and 80% of `sac-oracle`'s); default: the best algorithm's.
    #[serde(default)]
    pub reference: Option<String>,
    /// An algorithm whose median final test return the table subtracts from every
    /// algorithm's (issue 12: TRMRL minus `sac-multitask`, what adaptation adds); optional.
    #[serde(default)]
    pub baseline: Option<String>,
    /// Algorithms whose jobs continue another algorithm's finished job of the same seed:
    /// `sac-oracle = "sac-multitask"` starts each `sac-oracle` job with `--set
    /// warm_start=OUT/sac-multitask-s<seed>` once that job is done (the oracle from a walking
    /// start, docs/trmrl.md). The source must come earlier in `algos`, and the continuation's
    /// budget (`[budget_per_algo]`) must exceed the source's: it counts the source's samples.
    #[serde(default)]
    pub warm_start: BTreeMap<String, String>,
    /// Settings of one algorithm's new jobs, after `set` (which every job gets): `sac-oracle =
    /// ["oracle_params=[\"target_speed\"]"]` gives the oracle only some task inputs. An
    /// existing run in a job's folder must have them. They may not change the task
    /// distribution (`family.*`), which every agent of a comparison shares.
    #[serde(default)]
    pub set_per_algo: BTreeMap<String, Vec<String>>,
}

fn one_thread() -> u32 {
    1
}

/// The key of a `set` item `key=value` (of the list `list`), or an error naming the fix: no
/// `=`, or a key that the comparison itself decides.
fn check_set_item<'a>(list: &str, item: &'a str) -> Result<&'a str> {
    let Some((key, _)) = item.split_once('=') else {
        bail!("{list} item '{item}': expected key=value, e.g. meta.eval_every=4");
    };
    let key = key.trim();
    if let Some((_, by)) = FIXED_KEYS.iter().find(|(k, _)| *k == key) {
        bail!("{list} item '{item}': `{key}` is set by {by}");
    }
    Ok(key)
}

/// A `set` item's value as [`runs::show_value`] shows it in a run's settings.
fn shown_value(value: &str) -> String {
    toml::from_str::<toml::Table>(&format!("v = {value}"))
        .ok()
        .and_then(|mut t| t.remove("v"))
        .map_or_else(|| value.trim().to_string(), |v| runs::show_value(&v))
}

/// `set` keys that the comparison itself decides.
const FIXED_KEYS: [(&str, &str); 6] = [
    (
        "meta.budget",
        "the comparison's `budget` (or `[budget_per_algo]`)",
    ),
    ("seed", "`seeds`"),
    ("algo", "`algos`"),
    ("meta.env", "`env`"),
    ("preset", "`preset`"),
    ("warm_start", "`[warm_start]`"),
];

impl Comparison {
    /// Checks the file's contents; every error names the key and the fix.
    pub fn validate(&self) -> Result<()> {
        if self.algos.is_empty() {
            bail!("`algos` is empty");
        }
        if self.seeds.is_empty() {
            bail!("`seeds` is empty");
        }
        if !(1..=2).contains(&self.threads_per_job) {
            bail!(
                "`threads_per_job` is {}; a job trains on 1 or 2 threads",
                self.threads_per_job
            );
        }
        for (i, a) in self.algos.iter().enumerate() {
            if self.algos[..i].contains(a) {
                bail!("algorithm '{a}' is listed twice in `algos`");
            }
            if a.is_empty() || a.contains(['/', '\\']) || a.starts_with('.') {
                bail!("'{a}' is not an algorithm name");
            }
        }
        for (i, s) in self.seeds.iter().enumerate() {
            if self.seeds[..i].contains(s) {
                bail!("seed {s} is listed twice in `seeds`");
            }
        }
        for (k, panel) in self.panels.iter().enumerate() {
            if panel.is_empty() {
                bail!("panel {} of `panels` lists no algorithm", k + 1);
            }
            if let Some(a) = panel.iter().find(|a| !self.algos.contains(a)) {
                bail!(
                    "panel {} of `panels` names '{a}', which is not in `algos`",
                    k + 1
                );
            }
        }
        for (key, name) in [("reference", &self.reference), ("baseline", &self.baseline)] {
            if let Some(a) = name.as_ref().filter(|a| !self.algos.contains(a)) {
                bail!("`{key}` names '{a}', which is not in `algos`");
            }
        }
        for (a, &b) in &self.budget_per_algo {
            if !self.algos.contains(a) {
                bail!("[budget_per_algo] names '{a}', which is not in `algos`");
            }
            if b == 0 {
                bail!("[budget_per_algo] {a} = 0: the budget must be positive");
            }
        }
        if self.budget == 0 {
            bail!("`budget` must be positive");
        }
        let position = |a: &str| self.algos.iter().position(|x| x == a);
        for (to, from) in &self.warm_start {
            let Some(t) = position(to) else {
                bail!("[warm_start] names '{to}', which is not in `algos`");
            };
            let Some(f) = position(from) else {
                bail!("[warm_start] {to} = '{from}': '{from}' is not in `algos`");
            };
            if f >= t {
                bail!(
                    "[warm_start] {to} = '{from}': list '{from}' before '{to}' in `algos`, so that its jobs run first"
                );
            }
            let (bt, bf) = (self.budget_of(to), self.budget_of(from));
            if bt <= bf {
                bail!(
                    "[warm_start] {to} = '{from}': {to}'s budget {bt} must exceed {from}'s {bf} (a continuation counts its source's samples); set [budget_per_algo] {to}"
                );
            }
        }
        for item in &self.set {
            check_set_item("set", item)?;
        }
        for (a, items) in &self.set_per_algo {
            if !self.algos.contains(a) {
                bail!("[set_per_algo] names '{a}', which is not in `algos`");
            }
            let paired = self
                .warm_start
                .iter()
                .any(|(to, from)| to == a || from == a);
            for item in items {
                let key = check_set_item(&format!("[set_per_algo] {a}"), item)?;
                if key == "family"
                    || key.starts_with("family.")
                    || ["meta.task_seed", "meta.n_train", "meta.n_test"].contains(&key)
                {
                    bail!(
                        "[set_per_algo] {a} item '{item}': the tasks are every agent's; put `{key}` in `set`"
                    );
                }
                if key == "device" {
                    bail!(
                        "[set_per_algo] {a} item '{item}': a run does not keep its device; pass --set device=... to trmrl train, or put it in `set`"
                    );
                }
                // A continuation keeps its source's learner and collection; `trmrl train`
                // would refuse it only when the source has finished, hours later.
                let kept = key == "sac"
                    || key.starts_with("sac.")
                    || key == "updates_per_sample"
                    || (key.starts_with("meta.")
                        && ![
                            "meta.eval_every",
                            "meta.eval_episodes",
                            "meta.checkpoint_every",
                        ]
                        .contains(&key));
                if paired && kept {
                    bail!(
                        "[set_per_algo] {a} item '{item}': {a} is in a [warm_start] pair, whose continuation keeps its source's `{key}`; put it in `set`"
                    );
                }
            }
        }
        Ok(())
    }

    /// The sample budget of `algo`'s jobs.
    pub fn budget_of(&self, algo: &str) -> u64 {
        self.budget_per_algo
            .get(algo)
            .copied()
            .unwrap_or(self.budget)
    }

    /// The figure's title: `env (preset, family): what`, with the family's preset where the
    /// file's `set` picks one (`family.preset=speed`), which tells families of one env apart.
    pub fn title(&self, what: &str) -> String {
        let family = (self.set.iter())
            .find_map(|s| s.strip_prefix("family.preset="))
            .map(|f| format!("{} family", f.trim_matches(['"', '\''])));
        let preset = self.preset.as_ref().map(|p| format!("{p} preset"));
        let parts: Vec<String> = preset.into_iter().chain(family).collect();
        if parts.is_empty() {
            format!("{}: {what}", self.env)
        } else {
            format!("{} ({}): {what}", self.env, parts.join(", "))
        }
    }
}

/// Reads and checks a comparison file; `config` is made absolute relative to the file's
/// folder. When that file is missing and `out` holds a copy of it (written by an earlier call),
/// the copy is used.
pub fn read_comparison(path: &Path, out: &Path) -> Result<Comparison> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let mut cmp: Comparison =
        toml::from_str(&text).with_context(|| format!("parsing {}", path.display()))?;
    cmp.validate()
        .with_context(|| format!("in {}", path.display()))?;
    if let Some(c) = &cmp.config {
        let base = path.parent().unwrap_or(Path::new(""));
        let mut resolved = base.join(c);
        if !resolved.is_file()
            && let Some(name) = c.file_name()
            && out.join(name).is_file()
        {
            resolved = out.join(name);
        }
        if !resolved.is_file() {
            bail!(
                "{}: the job config file {} does not exist",
                path.display(),
                resolved.display()
            );
        }
        cmp.config = Some(resolved);
    }
    Ok(cmp)
}

/// What a job's directory holds.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum State {
    /// `summary.json`: finished, skipped.
    Done,
    /// `checkpoint.bin`: continued with `train --resume`.
    Resume,
    /// Nothing usable: started.
    New,
}

impl State {
    /// `done`, `resume` or `new`.
    pub fn name(self) -> &'static str {
        match self {
            State::Done => "done",
            State::Resume => "resume",
            State::New => "new",
        }
    }
}

/// One `(algo, seed)` job of a comparison.
#[derive(Clone, Debug)]
pub struct Job {
    pub algo: String,
    pub seed: u64,
    pub budget: u64,
    pub dir: PathBuf,
    pub state: State,
    /// A remark for the job list (a run budget above the comparison's, progress so far).
    pub note: String,
    /// The finished job a new run of this one continues (`[warm_start]`).
    pub source: Option<PathBuf>,
}

impl Job {
    /// `algo seed S`.
    pub fn name(&self) -> String {
        format!("{} seed {}", self.algo, self.seed)
    }

    /// Whether the job can start now: it is resumed (from its own checkpoint), or it has no
    /// warm-start source, or that source has finished.
    pub fn ready(&self) -> bool {
        self.state == State::Resume
            || self
                .source
                .as_ref()
                .is_none_or(|s| s.join(runs::SUMMARY).is_file())
    }
}

/// The state of the job in `dir`, checking that an existing run there is this job's.
fn job_state(cmp: &Comparison, algo: &str, seed: u64, dir: &Path) -> Result<(State, String)> {
    let state = if dir.join(runs::SUMMARY).is_file() {
        State::Done
    } else if dir.join(runs::CHECKPOINT).is_file() {
        State::Resume
    } else {
        return Ok((State::New, String::new()));
    };
    let job = format!("job {algo} seed {seed} ({})", dir.display());
    let cfg = runs::read_config(dir).with_context(|| job.clone())?;
    let mismatch = |what: &str, have: String, want: String| {
        anyhow::anyhow!(
            "{job} holds a run with {what} {have}, the comparison asks for {want}; \
             move it away or use another --out"
        )
    };
    let show = |v: &Option<String>| v.clone().unwrap_or_else(|| "(none)".into());
    if cfg.algo.as_deref() != Some(algo) {
        return Err(mismatch("algo", show(&cfg.algo), algo.into()));
    }
    if cfg.env.as_deref() != Some(cmp.env.as_str()) {
        return Err(mismatch("env", show(&cfg.env), cmp.env.clone()));
    }
    if let Some(p) = &cmp.preset
        && cfg.preset.as_ref() != Some(p)
    {
        return Err(mismatch("preset", show(&cfg.preset), p.clone()));
    }
    if cfg.seed != Some(seed) {
        let have = cfg.seed.map_or("(none)".into(), |s| s.to_string());
        return Err(mismatch("seed", have, seed.to_string()));
    }
    // The task distribution: every `family.*` item of `set` against the run's `[family]`
    // table (written out in full by `trmrl train`), and no other distribution than the
    // authors' when `set` names none.
    let mut asked = false;
    for item in &cmp.set {
        let Some((key, value)) = item.split_once('=') else {
            continue;
        };
        let key = key.trim();
        if !key.starts_with("family.") {
            continue;
        }
        asked = true;
        let want = shown_value(value);
        let have = cfg.settings.get(key).cloned();
        if have.as_ref() != Some(&want) {
            return Err(mismatch(key, have.unwrap_or_else(|| "(none)".into()), want));
        }
    }
    if !asked && let Some(p) = cfg.settings.get("family.preset") {
        return Err(mismatch(
            "family.preset",
            p.clone(),
            "the authors' distribution (no family settings)".into(),
        ));
    }
    // The algorithm's own settings, whatever their key.
    for item in cmp.set_per_algo.get(algo).into_iter().flatten() {
        let Some((key, value)) = item.split_once('=') else {
            continue;
        };
        let (key, want) = (key.trim(), shown_value(value));
        let have = cfg.settings.get(key).cloned();
        if have.as_ref() != Some(&want) {
            return Err(mismatch(key, have.unwrap_or_else(|| "(none)".into()), want));
        }
    }
    let want = cmp.budget_of(algo);
    let Some(have) = cfg.budget else {
        bail!("{job}: its config.toml has no meta.budget");
    };
    if want > have {
        bail!(
            "{job} was started with meta.budget = {have}, below the comparison's {want}; a run \
             keeps its budget on --resume, so lower the comparison's budget, or move the job \
             directory away to rerun it"
        );
    }
    let mut note = if have > want {
        format!("runs to its own budget {have}")
    } else {
        String::new()
    };
    if state == State::Resume
        && let Some(x) = runs::last_env_steps(dir)
    {
        if !note.is_empty() {
            note.push_str("; ");
        }
        note.push_str(&format!("at {x} of {have} samples"));
    }
    Ok((state, note))
}

/// Every job of the comparison in run order, with its state.
pub fn jobs(cmp: &Comparison, out: &Path) -> Result<Vec<Job>> {
    let mut jobs = vec![];
    for algo in &cmp.algos {
        for &seed in &cmp.seeds {
            let dir = out.join(format!("{algo}-s{seed}"));
            let (state, mut note) = job_state(cmp, algo, seed, &dir)?;
            let source = cmp
                .warm_start
                .get(algo)
                .map(|from| out.join(format!("{from}-s{seed}")));
            if let Some(src) = source.as_ref().filter(|_| state == State::New) {
                if !note.is_empty() {
                    note.push_str("; ");
                }
                note.push_str(&format!("continues {}", src.display()));
            }
            jobs.push(Job {
                algo: algo.clone(),
                seed,
                budget: cmp.budget_of(algo),
                dir,
                state,
                note,
                source,
            });
        }
    }
    Ok(jobs)
}

/// The `trmrl train` arguments of a job.
pub fn train_args(cmp: &Comparison, job: &Job, quiet: bool) -> Vec<String> {
    let mut a: Vec<String> = vec!["train".into()];
    match job.state {
        State::Resume => {
            a.push("--resume".into());
            a.push(job.dir.display().to_string());
        }
        State::New | State::Done => {
            for (k, v) in [
                ("--algo", job.algo.clone()),
                ("--env", cmp.env.clone()),
                ("--seed", job.seed.to_string()),
                ("--out", job.dir.display().to_string()),
            ] {
                a.push(k.into());
                a.push(v);
            }
            if let Some(p) = &cmp.preset {
                a.push("--preset".into());
                a.push(p.clone());
            }
            if let Some(c) = &cmp.config {
                a.push("--config".into());
                a.push(c.display().to_string());
            }
            for s in cmp
                .set
                .iter()
                .chain(cmp.set_per_algo.get(&job.algo).into_iter().flatten())
            {
                a.push("--set".into());
                a.push(s.clone());
            }
            a.push("--set".into());
            a.push(format!("meta.budget={}", job.budget));
            if let Some(src) = &job.source {
                a.push("--set".into());
                a.push(format!("warm_start={}", src.display()));
            }
            if cmp.threads_per_job > 1 && TWO_THREAD_ALGOS.contains(&job.algo.as_str()) {
                a.push("--set".into());
                a.push("sac.parallel=true".into());
            }
        }
    }
    if quiet {
        a.push("--quiet".into());
    }
    a
}

/// Algorithms whose SAC updates can run their critic and actor steps side by side
/// (`sac.parallel`, the same numbers). PEARL's critic loss also trains its encoder, which the
/// actor step reads, so its steps stay in sequence; the on-policy agents have no such split.
pub const TWO_THREAD_ALGOS: [&str; 4] = ["trmrl", "trmrl-ls", "sac-multitask", "sac-oracle"];

/// The job list as `--dry-run` prints it.
pub fn job_list(cmp: &Comparison, jobs: &[Job], out: &Path) -> String {
    let mut s = format!(
        "comparison on {}{}: {} job{} in {} (numbered for `--run-job`)\n",
        cmp.env,
        cmp.preset
            .as_ref()
            .map(|p| format!(" ({p} preset)"))
            .unwrap_or_default(),
        jobs.len(),
        if jobs.len() == 1 { "" } else { "s" },
        out.display()
    );
    let w = jobs.iter().map(|j| j.algo.len()).max().unwrap_or(0);
    let kw = jobs.len().saturating_sub(1).to_string().len();
    for (k, j) in jobs.iter().enumerate() {
        s.push_str(&format!(
            "  {k:>kw$}  {:<w$}  seed {:<3} budget {:<9} {:<7} {}{}\n",
            j.algo,
            j.seed,
            j.budget,
            j.state.name(),
            j.dir.display(),
            if j.note.is_empty() {
                String::new()
            } else {
                format!("  ({})", j.note)
            }
        ));
    }
    s
}

/// Copies the comparison file (and its job config file) into `out`, unless it is that copy.
pub fn copy_comparison(src: &Path, cmp: &Comparison, out: &Path) -> Result<()> {
    let copy = |from: &Path, to: PathBuf| -> Result<()> {
        let same = match (from.canonicalize(), to.canonicalize()) {
            (Ok(a), Ok(b)) => a == b,
            _ => false,
        };
        if !same {
            let bytes =
                std::fs::read(from).with_context(|| format!("reading {}", from.display()))?;
            write_atomic(&to, &bytes)?;
        }
        Ok(())
    };
    copy(src, out.join("compare.toml"))?;
    if let Some(c) = &cmp.config
        && let Some(name) = c.file_name()
    {
        if name == "compare.toml" {
            bail!(
                "the job config file may not be called compare.toml ({})",
                c.display()
            );
        }
        copy(c, out.join(name))?;
    }
    Ok(())
}

/// The log file of a job run beside others: `OUT/<algo>-s<seed>.log`.
pub fn log_path(job: &Job) -> PathBuf {
    let mut name = job.dir.file_name().unwrap_or_default().to_os_string();
    name.push(".log");
    job.dir.with_file_name(name)
}

/// The last `n` lines of a file (empty if it cannot be read).
pub fn tail(path: &Path, n: usize) -> String {
    let text = std::fs::read_to_string(path).unwrap_or_default();
    let lines: Vec<&str> = text.lines().collect();
    lines[lines.len().saturating_sub(n)..].join("\n")
}

/// One row of `thresholds.csv`.
#[derive(Clone, Debug)]
pub struct ThresholdRow {
    pub algo: String,
    pub stats: runs::GroupStats,
    pub reach: Vec<runs::Reach>,
    /// This algorithm's median final test return minus the baseline's, where the baseline
    /// has a final evaluation.
    pub minus_baseline: Option<f64>,
}

/// What `thresholds.csv` and the printed table hold.
#[derive(Clone, Debug)]
pub struct ThresholdTable {
    pub thresholds: runs::Thresholds,
    /// The baseline's name as asked for, and the label of the group it resolved to (`None`:
    /// it has no final evaluation yet).
    pub baseline: Option<(String, Option<String>)>,
    pub rows: Vec<ThresholdRow>,
}

/// The fractions of the reference (or best) median final return whose samples-to-reach are
/// reported.
pub const FRACTIONS: [f64; 2] = [0.5, 0.8];

/// The thresholds of `groups` (fractions of `reference`'s median final test return, or of
/// the best) and one row per group, with its difference to `baseline` where one is named.
/// A name matches the group labelled with it, else the first group of that algorithm.
pub fn threshold_rows(
    groups: &[runs::Group],
    reference: Option<&str>,
    baseline: Option<&str>,
) -> ThresholdTable {
    let thresholds = runs::thresholds(groups, &FRACTIONS, reference);
    let base = baseline
        .and_then(|b| runs::find_group(groups, b))
        .map(|g| {
            let v = runs::group_stats(g, Metric::Test).median_final;
            (g.label.clone(), v)
        })
        .filter(|(_, v)| v.is_finite());
    let rows = groups
        .iter()
        .map(|g| {
            let stats = runs::group_stats(g, Metric::Test);
            ThresholdRow {
                algo: g.label.clone(),
                reach: thresholds
                    .levels
                    .iter()
                    .map(|&l| runs::reach(g, l))
                    .collect(),
                minus_baseline: base.as_ref().map(|(_, b)| stats.median_final - b),
                stats,
            }
        })
        .collect();
    ThresholdTable {
        thresholds,
        baseline: baseline.map(|b| (b.to_string(), base.map(|(label, _)| label))),
        rows,
    }
}

fn pct(f: f64) -> String {
    format!("{}", (f * 100.0).round())
}

/// A number for the CSV: empty when not a number.
fn cell(v: f64) -> String {
    if v.is_finite() {
        format!("{v}")
    } else {
        String::new()
    }
}

/// A text field for the CSV: quoted when it holds a comma or a quote (a variant's label
/// lists its settings, `trmrl (context_window=600, kl_lambda=0.1)`).
pub(crate) fn text_cell(s: &str) -> String {
    if s.contains([',', '"', '\n']) {
        format!("\"{}\"", s.replace('"', "\"\""))
    } else {
        s.to_string()
    }
}

/// `thresholds.csv`: per algorithm the median final test return with its quartiles over
/// seeds, the median adaptation gain (adapted minus first episode at the final evaluation),
/// each threshold with the median samples to reach it, the group the thresholds are
/// fractions of, the baseline and the difference to it, and the median wall-clock time.
/// Empty cells are values that do not exist (no first episode logged, threshold not reached
/// by most runs, no baseline or none evaluated yet).
pub fn thresholds_csv(table: &ThresholdTable) -> String {
    let t = &table.thresholds;
    let mut head = vec![
        "algo".to_string(),
        "runs".into(),
        "finished".into(),
        "median_final_test_return".into(),
        "q25_final_test_return".into(),
        "q75_final_test_return".into(),
        "median_adaptation_gain".into(),
    ];
    for f in FRACTIONS {
        let p = pct(f);
        head.extend([
            format!("threshold_{p}pct"),
            format!("samples_to_{p}pct"),
            format!("runs_reached_{p}pct"),
        ]);
    }
    head.extend([
        "threshold_of".into(),
        "baseline".into(),
        "minus_baseline".into(),
        "median_wall_s".into(),
    ]);
    let baseline = match &table.baseline {
        Some((_, Some(label))) => label.as_str(),
        _ => "",
    };
    let mut out = head.join(",") + "\n";
    for r in &table.rows {
        let mut f = vec![
            text_cell(&r.algo),
            r.stats.runs.to_string(),
            r.stats.finished.to_string(),
            cell(r.stats.median_final),
            cell(r.stats.final_quartiles.0),
            cell(r.stats.final_quartiles.1),
            cell(r.stats.median_gain),
        ];
        for (level, reach) in t.levels.iter().zip(&r.reach) {
            f.push(cell(*level));
            f.push(reach.median_samples.map(cell).unwrap_or_default());
            f.push(reach.reached.to_string());
        }
        f.push(text_cell(&t.by));
        f.push(text_cell(baseline));
        f.push(r.minus_baseline.map(cell).unwrap_or_default());
        f.push(format!("{:.3}", r.stats.median_wall_s));
        out.push_str(&(f.join(",") + "\n"));
    }
    out
}

/// `runs.csv`: one row per run, the numbers behind each group's medians in `thresholds.csv`:
/// its last `env_steps`, whether it finished, its final test and first-episode returns, the
/// samples of its first evaluation at or above each threshold of `table` (empty: never
/// reached) and its wall-clock seconds. The median over a group's rows of a threshold column,
/// a never-reached run counting as infinitely many samples, is that group's
/// `samples_to_*pct`; the per-seed crossings say whether a difference of medians holds seed by
/// seed.
pub fn runs_csv(groups: &[runs::Group], table: &ThresholdTable) -> String {
    let mut head = vec![
        "algo".to_string(),
        "seed".into(),
        "env_steps".into(),
        "finished".into(),
        "final_test_return".into(),
        "first_episode".into(),
    ];
    head.extend(
        FRACTIONS
            .iter()
            .map(|f| format!("samples_to_{}pct", pct(*f))),
    );
    head.push("wall_s".into());
    let mut out = head.join(",") + "\n";
    for g in groups {
        for r in &g.runs {
            let mut f = vec![
                text_cell(&g.label),
                r.seed.map(|s| s.to_string()).unwrap_or_default(),
                cell(r.last_x),
                r.finished.to_string(),
                r.test.last().map(|p| cell(p.1)).unwrap_or_default(),
                r.final_prior().map(cell).unwrap_or_default(),
            ];
            for &level in &table.thresholds.levels {
                f.push(
                    runs::first_reaching(&r.test, level)
                        .map(cell)
                        .unwrap_or_default(),
                );
            }
            f.push(format!("{:.3}", r.wall_s));
            out.push_str(&(f.join(",") + "\n"));
        }
    }
    out
}

/// `diagnostics.csv`: one row per run with the diagnostics of its last evaluation (issue 12:
/// the test KL, the posterior's leave-one-out R^2 per kind of task parameter, the model's
/// errors relative to predicting no change; [`runs::is_diagnostic`]), next to its final test
/// and first-episode returns. The columns are the union over the runs, in order of first
/// appearance; a run without one leaves it empty. `None` when no run logs any diagnostic
/// (the reference agents and the on-policy ones log none).
pub fn diagnostics_csv(groups: &[runs::Group]) -> Option<String> {
    let columns = runs::distinct(
        (groups.iter().flat_map(|g| &g.runs))
            .flat_map(|r| &r.diagnostics)
            .map(|(name, _)| name.as_str()),
    );
    if columns.is_empty() {
        return None;
    }
    let mut out = ["algo", "seed", "env_steps", "test_return", "first_episode"]
        .iter()
        .copied()
        .chain(columns.iter().copied())
        .collect::<Vec<_>>()
        .join(",")
        + "\n";
    for g in groups {
        for r in &g.runs {
            let Some(&(x, test)) = r.test.last() else {
                continue;
            };
            let mut f = vec![
                text_cell(&g.label),
                r.seed.map(|s| s.to_string()).unwrap_or_default(),
                cell(x),
                cell(test),
                r.final_prior().map(cell).unwrap_or_default(),
            ];
            for c in &columns {
                let v = r.diagnostics.iter().find(|d| d.0 == *c).map(|d| d.1);
                f.push(v.map(cell).unwrap_or_default());
            }
            out.push_str(&(f.join(",") + "\n"));
        }
    }
    Some(out)
}

/// The Markdown table printed after a comparison, with the notes that say what its
/// thresholds and its baseline column are.
pub fn thresholds_table(table: &ThresholdTable) -> String {
    let t = &table.thresholds;
    let mut out = String::from(
        "| algo | runs | median final test return (IQR) | adaptation gain (adapted - first) |",
    );
    for (f, l) in FRACTIONS.iter().zip(&t.levels) {
        out.push_str(&format!(" samples to {}% ({}) |", pct(*f), runs::short(*l)));
    }
    if let Some((name, label)) = &table.baseline {
        out.push_str(&format!(" minus {} |", label.as_deref().unwrap_or(name)));
    }
    out.push_str(" median wall-clock per run |\n|---|---:|---:|---:|");
    out.push_str(&"---:|".repeat(FRACTIONS.len() + usize::from(table.baseline.is_some())));
    out.push_str("---:|\n");
    for r in &table.rows {
        let runs = if r.stats.finished < r.stats.runs {
            format!("{} ({} finished)", r.stats.runs, r.stats.finished)
        } else {
            r.stats.runs.to_string()
        };
        let (q1, q3) = r.stats.final_quartiles;
        let iqr = if r.stats.runs > 1 && q1.is_finite() {
            format!(" ({} to {})", runs::short(q1), runs::short(q3))
        } else {
            String::new()
        };
        out.push_str(&format!(
            "| {} | {runs} | {}{iqr} | {} |",
            r.algo,
            runs::short(r.stats.median_final),
            runs::short(r.stats.median_gain)
        ));
        for reach in &r.reach {
            out.push_str(&format!(" {} |", reach.describe()));
        }
        if table.baseline.is_some() {
            let d = r.minus_baseline.unwrap_or(f64::NAN);
            let d = runs::short(d);
            let sign = if d != "0" && !d.starts_with(['-']) {
                "+"
            } else {
                ""
            };
            out.push_str(&format!(" {sign}{d} |"));
        }
        out.push_str(&format!(
            " {} |\n",
            runs::human_seconds(r.stats.median_wall_s)
        ));
    }
    let of = match &t.reference_missing {
        Some(name) => format!(
            "the best median final test return ({}'s; the reference, {name}, has no final \
             evaluation yet)",
            t.by
        ),
        None if t.by.is_empty() => "the best median final test return".to_string(),
        None if t.is_reference => format!("the median final test return of {}", t.by),
        None => format!("the best median final test return ({}'s)", t.by),
    };
    match t.base {
        None => out.push_str(&format!(
            "\nthresholds: 50% and 80% of {of}, {}\n",
            runs::short(t.best)
        )),
        Some(b) => out.push_str(&format!(
            "\n{of}, {}, is not positive: thresholds are 50% and 80% of the way from the \
             lowest median first evaluation, {}, to it\n",
            runs::short(t.best),
            runs::short(b)
        )),
    }
    if let Some((name, None)) = &table.baseline {
        out.push_str(&format!(
            "the baseline, {name}, has no final evaluation yet: no differences\n"
        ));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cmp(extra: &str) -> Result<Comparison> {
        let text = format!(
            "env = \"point\"\npreset = \"cpu\"\nbudget = 1000\nalgos = [\"trmrl\", \"pearl\"]\n\
             seeds = [0, 1]\n{extra}"
        );
        let c: Comparison = toml::from_str(&text)?;
        c.validate()?;
        Ok(c)
    }

    /// The title names the preset and, where `set` picks one, the family's preset.
    #[test]
    fn the_title_names_preset_and_family() {
        assert_eq!(
            cmp("").unwrap().title("test return"),
            "point (cpu preset): test return"
        );
        let speed = cmp("set = [\"meta.n_test=2\", 'family.preset=\"speed\"']\n").unwrap();
        assert_eq!(speed.title("x"), "point (cpu preset, speed family): x");
        let mut bare = speed.clone();
        bare.preset = None;
        assert_eq!(bare.title("x"), "point (speed family): x");
        bare.set.clear();
        assert_eq!(bare.title("x"), "point: x");
    }

    fn meta_run(algo: &str, seed: u64, test: runs::Curve, prior: runs::Curve) -> runs::Run {
        runs::Run {
            dir: PathBuf::from(format!("{algo}-s{seed}")),
            algo: algo.into(),
            env: "walker".into(),
            preset: "walker".into(),
            seed: Some(seed),
            settings: BTreeMap::new(),
            finished: true,
            last_x: test.last().unwrap().0,
            wall_s: 100.0,
            test,
            prior,
            train: vec![],
            diagnostics: vec![],
        }
    }

    /// One row per run with its last evaluation's diagnostics; columns a run lacks stay
    /// empty, and agents without diagnostics give no file.
    #[test]
    fn diagnostics_gathered_per_run() {
        let xs = |a: f64, b: f64| vec![(100.0, a), (200.0, b)];
        let mut t0 = meta_run("trmrl", 0, xs(50.0, 100.0), xs(40.0, 80.0));
        t0.diagnostics = vec![("kl_test".into(), 30.5), ("r2_slope".into(), 0.75)];
        let mut p1 = meta_run("pearl", 1, xs(60.0, 90.0), xs(30.0, 70.0));
        p1.diagnostics = vec![("r2_slope".into(), 0.25), ("r2_foot".into(), -0.5)];
        let blind = meta_run("sac-multitask", 0, xs(90.0, 150.0), xs(90.0, 150.0));
        let csv = diagnostics_csv(&runs::group_runs(vec![t0, p1, blind.clone()])).unwrap();
        assert_eq!(
            csv,
            "algo,seed,env_steps,test_return,first_episode,kl_test,r2_slope,r2_foot\n\
             trmrl,0,200,100,80,30.5,0.75,\n\
             pearl,1,200,90,70,,0.25,-0.5\n\
             sac-multitask,0,200,150,150,,,\n"
        );
        assert_eq!(diagnostics_csv(&runs::group_runs(vec![blind])), None);
    }

    /// Issue 12's table: thresholds of the oracle's final return, quartiles, adaptation gain
    /// and the difference to the task-blind agent, in the CSV and the printed table.
    #[test]
    fn table_against_a_reference_and_a_baseline() {
        let xs = |a: f64, b: f64| vec![(100.0, a), (200.0, b)];
        let groups = runs::group_runs(vec![
            meta_run("trmrl", 0, xs(50.0, 100.0), xs(40.0, 80.0)),
            meta_run("trmrl", 1, xs(90.0, 120.0), xs(40.0, 90.0)),
            meta_run("trmrl", 2, xs(70.0, 140.0), xs(40.0, 100.0)),
            meta_run("sac-oracle", 0, xs(100.0, 150.0), xs(100.0, 150.0)),
            meta_run("sac-multitask", 0, xs(60.0, 90.0), xs(60.0, 95.0)),
        ]);
        let table = threshold_rows(&groups, Some("sac-oracle"), Some("sac-multitask"));
        let (t, rows) = (&table.thresholds, &table.rows);
        assert_eq!((t.best, t.levels.clone()), (150.0, vec![75.0, 120.0]));
        let trmrl = &rows[0];
        assert_eq!(trmrl.stats.median_final, 120.0);
        assert_eq!(trmrl.stats.final_quartiles, (110.0, 130.0));
        assert_eq!(trmrl.stats.median_gain, 30.0);
        assert_eq!(trmrl.minus_baseline, Some(30.0));
        // 75 is first reached at 200, 100, 200; 120 at 200 by two of three runs.
        assert_eq!(trmrl.reach[0].median_samples, Some(200.0));
        assert_eq!(trmrl.reach[1].describe(), "200 (2/3)");
        assert_eq!(rows[2].stats.median_gain, -5.0);

        let csv = thresholds_csv(&table);
        let lines: Vec<&str> = csv.lines().collect();
        assert_eq!(
            lines[0],
            "algo,runs,finished,median_final_test_return,q25_final_test_return,\
             q75_final_test_return,median_adaptation_gain,threshold_50pct,samples_to_50pct,\
             runs_reached_50pct,threshold_80pct,samples_to_80pct,runs_reached_80pct,\
             threshold_of,baseline,minus_baseline,median_wall_s"
        );
        assert_eq!(
            lines[1],
            "trmrl,3,3,120,110,130,30,75,200,3,120,200,2,sac-oracle,sac-multitask,30,100.000"
        );
        assert_eq!(
            lines[3],
            "sac-multitask,1,1,90,90,90,-5,75,200,1,120,,0,sac-oracle,sac-multitask,0,100.000"
        );

        let text = thresholds_table(&table);
        assert!(text.contains("| minus sac-multitask |"), "{text}");
        assert!(
            text.contains("| trmrl | 3 | 120 (110 to 130) | 30 | 200 | 200 (2/3) | +30 |"),
            "{text}"
        );
        assert!(text.contains("| sac-oracle | 1 | 150 | 0 |"), "{text}");
        assert!(text.contains("| sac-multitask | 1 | 90 | -5 |"), "{text}");
        assert!(text.contains("return of sac-oracle, 150"), "{text}");

        // Before the oracle and the task-blind agent have evaluated, the best algorithm sets
        // the levels, and the notes say so.
        let table = threshold_rows(&groups[..1], Some("sac-oracle"), Some("sac-multitask"));
        assert_eq!(table.thresholds.best, 120.0);
        assert_eq!(table.rows[0].minus_baseline, None);
        let text = thresholds_table(&table);
        assert!(
            text.contains("(trmrl's; the reference, sac-oracle, has no"),
            "{text}"
        );
        assert!(
            text.contains("the baseline, sac-multitask, has no final"),
            "{text}"
        );
        assert!(text.contains("| 100 | 200 | - |"), "{text}");
        // Labels with commas are quoted.
        assert_eq!(text_cell("trmrl (a=1, b=2)"), "\"trmrl (a=1, b=2)\"");
        assert_eq!(text_cell("say \"x\", y"), "\"say \"\"x\"\", y\"");
    }

    /// Each run's own crossings, whose median over a group is its `samples_to_*pct`; a run
    /// that never reaches a threshold leaves the cell empty.
    #[test]
    fn runs_csv_lists_each_seed() {
        let xs = |a: f64, b: f64| vec![(100.0, a), (200.0, b)];
        let groups = runs::group_runs(vec![
            meta_run("trmrl", 0, xs(50.0, 100.0), xs(40.0, 80.0)),
            meta_run("trmrl", 1, xs(90.0, 120.0), xs(40.0, 90.0)),
            meta_run("sac-oracle", 0, xs(100.0, 150.0), xs(100.0, 150.0)),
        ]);
        let table = threshold_rows(&groups, Some("sac-oracle"), None);
        let csv = runs_csv(&groups, &table);
        assert_eq!(
            csv,
            "algo,seed,env_steps,finished,final_test_return,first_episode,samples_to_50pct,\
             samples_to_80pct,wall_s\n\
             trmrl,0,200,true,100,80,200,,100.000\n\
             trmrl,1,200,true,120,90,100,200,100.000\n\
             sac-oracle,0,200,true,150,150,100,200,100.000\n"
        );
        assert_eq!(table.rows[0].reach[0].median_samples, Some(150.0));
    }

    #[test]
    fn validates_the_comparison_file() {
        let c = cmp("set = [\"meta.eval_every=4\"]\n[budget_per_algo]\npearl = 3000\n").unwrap();
        let p = cmp("panels = [[\"trmrl\", \"pearl\"], [\"trmrl\"]]").unwrap();
        assert_eq!(p.panels.len(), 2);
        assert_eq!((c.budget_of("trmrl"), c.budget_of("pearl")), (1000, 3000));
        for (extra, want) in [
            (
                "set = [\"meta.budget=5\"]",
                "is set by the comparison's `budget`",
            ),
            ("set = [\"seed=5\"]", "`seeds`"),
            ("set = [\"nokey\"]", "expected key=value"),
            ("[budget_per_algo]\nsac = 5", "not in `algos`"),
            ("bogus = 1", "unknown field"),
            ("threads_per_job = 3", "1 or 2 threads"),
            ("threads_per_job = 0", "1 or 2 threads"),
            (
                "panels = [[\"trmrl\", \"rl2\"]]",
                "names 'rl2', which is not in `algos`",
            ),
            ("panels = [[]]", "lists no algorithm"),
            (
                "reference = \"sac-oracle\"",
                "`reference` names 'sac-oracle', which is not in `algos`",
            ),
            (
                "baseline = \"sac\"",
                "`baseline` names 'sac', which is not in `algos`",
            ),
            (
                "[warm_start]\nsac-oracle = \"trmrl\"",
                "names 'sac-oracle', which is not in `algos`",
            ),
            ("[warm_start]\npearl = \"sac\"", "'sac' is not in `algos`"),
            (
                "[warm_start]\ntrmrl = \"pearl\"\n[budget_per_algo]\ntrmrl = 5000",
                "list 'pearl' before 'trmrl'",
            ),
            (
                "[warm_start]\npearl = \"trmrl\"",
                "pearl's budget 1000 must exceed trmrl's 1000",
            ),
            ("set = [\"warm_start=x\"]", "is set by `[warm_start]`"),
            (
                "[set_per_algo]\nsac = [\"kl_lambda=1\"]",
                "[set_per_algo] names 'sac', which is not in `algos`",
            ),
            (
                "[set_per_algo]\npearl = [\"seed=3\"]",
                "[set_per_algo] pearl item 'seed=3': `seed` is set by `seeds`",
            ),
            ("[set_per_algo]\npearl = [\"x\"]", "expected key=value"),
            (
                "[set_per_algo]\npearl = [\"family.preset=wide\"]",
                "put `family.preset` in `set`",
            ),
            (
                "[set_per_algo]\npearl = [\"family={preset=\\\"wide\\\"}\"]",
                "put `family` in `set`",
            ),
            (
                "[set_per_algo]\npearl = [\"meta.n_train=3\"]",
                "the tasks are every agent's",
            ),
            (
                "[set_per_algo]\ntrmrl = [\"device=\\\"cuda\\\"\"]",
                "a run does not keep its device",
            ),
            (
                "[warm_start]\npearl = \"trmrl\"\n[budget_per_algo]\npearl = 5000\n[set_per_algo]\ntrmrl = [\"sac.tau=0.01\"]",
                "trmrl is in a [warm_start] pair, whose continuation keeps its source's `sac.tau`",
            ),
        ] {
            let err = format!("{:#}", cmp(extra).unwrap_err());
            assert!(err.contains(want), "{extra}: {err}");
        }
    }

    #[test]
    fn job_states_and_train_arguments() {
        let tmp = tempfile::tempdir().unwrap();
        let c = cmp("set = [\"meta.eval_every=4\"]\n").unwrap();
        let out = tmp.path();
        let write_cfg = |name: &str, algo: &str, seed: u64, budget: u64| {
            let d = out.join(name);
            std::fs::create_dir_all(&d).unwrap();
            std::fs::write(
                d.join(runs::CONFIG),
                format!(
                    "algo = \"{algo}\"\npreset = \"cpu\"\nseed = {seed}\n[meta]\nenv = \"point\"\nbudget = {budget}\n"
                ),
            )
            .unwrap();
            d
        };
        let d = write_cfg("trmrl-s0", "trmrl", 0, 1000);
        std::fs::write(d.join(runs::SUMMARY), "{}").unwrap();
        let d = write_cfg("trmrl-s1", "trmrl", 1, 1000);
        std::fs::write(d.join(runs::CHECKPOINT), "x").unwrap();
        let js = jobs(&c, out).unwrap();
        let states: Vec<State> = js.iter().map(|j| j.state).collect();
        assert_eq!(states, [State::Done, State::Resume, State::New, State::New]);
        assert_eq!(
            train_args(&c, &js[1], true),
            [
                "train",
                "--resume",
                &out.join("trmrl-s1").display().to_string(),
                "--quiet"
            ]
        );
        let a = train_args(&c, &js[3], false);
        let s = a.join(" ");
        assert!(
            s.starts_with("train --algo pearl --env point --seed 1 --out ")
                && s.ends_with("--preset cpu --set meta.eval_every=4 --set meta.budget=1000"),
            "{s}"
        );
        let list = job_list(&c, &js, out);
        assert!(list.contains("done") && list.contains("resume") && list.contains("new"));
        // Two threads per job: new TRMRL jobs train with `sac.parallel`; PEARL's updates have
        // no two-thread path, and a resumed job keeps the configuration it started with.
        let two = cmp("threads_per_job = 2\n").unwrap();
        let parallel = |c: &Comparison, j: &Job| {
            train_args(c, j, true).contains(&"sac.parallel=true".to_string())
        };
        assert_eq!(
            js.iter().map(|j| parallel(&two, j)).collect::<Vec<_>>(),
            [true, false, false, false]
        );
        assert!(js.iter().all(|j| !parallel(&c, j)));

        // A run with a smaller budget cannot serve the comparison; a larger one can.
        write_cfg("trmrl-s1", "trmrl", 1, 500);
        let err = jobs(&c, out).unwrap_err().to_string();
        assert!(
            err.contains("meta.budget = 500") && err.contains("trmrl-s1"),
            "{err}"
        );
        write_cfg("trmrl-s1", "trmrl", 1, 2000);
        assert!(jobs(&c, out).unwrap()[1].note.contains("2000"));
        // Another algorithm's run in the job's folder.
        write_cfg("trmrl-s1", "pearl", 1, 1000);
        let err = jobs(&c, out).unwrap_err().to_string();
        assert!(err.contains("algo pearl"), "{err}");

        // The task distribution must be the comparison's, both ways.
        let family = |name: &str, seed: u64, preset: &str| {
            let d = write_cfg(name, "trmrl", seed, 1000);
            let mut text = std::fs::read_to_string(d.join(runs::CONFIG)).unwrap();
            text.push_str(&format!("[family]\npreset = \"{preset}\"\n"));
            std::fs::write(d.join(runs::CONFIG), text).unwrap();
        };
        family("trmrl-s0", 0, "wide");
        family("trmrl-s1", 1, "wide");
        let err = jobs(&c, out).unwrap_err().to_string();
        assert!(err.contains("family.preset wide"), "{err}");
        let wide = cmp("set = [\"family.preset=wide\"]\n").unwrap();
        assert_eq!(jobs(&wide, out).unwrap()[0].state, State::Done);
        family("trmrl-s0", 0, "steep");
        let err = jobs(&wide, out).unwrap_err().to_string();
        assert!(err.contains("family.preset steep"), "{err}");
        write_cfg("trmrl-s0", "trmrl", 0, 1000);
        let err = jobs(&wide, out).unwrap_err().to_string();
        assert!(err.contains("family.preset (none)"), "{err}");

        // One algorithm's own settings: on its new jobs after `set`, and an existing run of it
        // must have them.
        write_cfg("trmrl-s1", "trmrl", 1, 1000);
        let own = cmp(
            "set = [\"meta.eval_every=4\"]\n[set_per_algo]\ntrmrl = [\"oracle_params=[\\\"slope\\\"]\", \"kl_lambda=0.1\"]\n",
        )
        .unwrap();
        let err = jobs(&own, out).unwrap_err().to_string();
        assert!(
            err.contains("trmrl-s0") && err.contains("oracle_params (none)"),
            "{err}"
        );
        for name in ["trmrl-s0", "trmrl-s1"] {
            let d = out.join(name);
            let mut text = std::fs::read_to_string(d.join(runs::CONFIG)).unwrap();
            text = text.replace(
                "[meta]",
                "oracle_params = [\"slope\"]\nkl_lambda = 0.10000000149011612\n[meta]",
            );
            std::fs::write(d.join(runs::CONFIG), text).unwrap();
        }
        let js = jobs(&own, out).unwrap();
        let pearl = train_args(&own, &js[2], true).join(" ");
        assert!(!pearl.contains("kl_lambda"), "{pearl}");
        std::fs::remove_dir_all(out.join("trmrl-s1")).unwrap();
        let js = jobs(&own, out).unwrap();
        let trmrl = train_args(&own, &js[1], true).join(" ");
        assert!(
            trmrl.contains(
                "--set meta.eval_every=4 --set oracle_params=[\"slope\"] --set kl_lambda=0.1 --set meta.budget=1000"
            ),
            "{trmrl}"
        );
    }

    /// Every comparison file the project ships (`experiments/*.toml`) reads and validates, so
    /// that a change of the format cannot leave one of them behind.
    #[test]
    fn the_shipped_comparison_files_are_valid() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../experiments");
        let mut n = 0;
        for entry in std::fs::read_dir(&dir).unwrap() {
            let path = entry.unwrap().path();
            if path.extension().is_some_and(|e| e == "toml") {
                let tmp = tempfile::tempdir().unwrap();
                let c = read_comparison(&path, tmp.path())
                    .unwrap_or_else(|e| panic!("{}: {e:#}", path.display()));
                assert!(!c.algos.is_empty() && !c.seeds.is_empty());
                n += 1;
            }
        }
        assert!(n >= 8, "found {n} comparison files in {}", dir.display());
    }

    /// A continuation starts from its source's folder once that has finished; resumed, it
    /// needs no source.
    #[test]
    fn warm_started_jobs_wait_for_their_source() {
        let tmp = tempfile::tempdir().unwrap();
        let out = tmp.path();
        let c = cmp("[warm_start]\npearl = \"trmrl\"\n[budget_per_algo]\npearl = 1500\n").unwrap();
        let js = jobs(&c, out).unwrap();
        let pearl0 = &js[2];
        assert_eq!((pearl0.algo.as_str(), pearl0.seed), ("pearl", 0));
        assert_eq!(pearl0.source, Some(out.join("trmrl-s0")));
        assert!(js[0].ready() && !pearl0.ready());
        assert!(pearl0.note.contains("continues"), "{}", pearl0.note);
        let args = train_args(&c, pearl0, true).join(" ");
        let want = format!("--set warm_start={}", out.join("trmrl-s0").display());
        assert!(
            args.contains(&want) && args.contains("meta.budget=1500"),
            "{args}"
        );
        assert!(
            !train_args(&c, &js[0], true)
                .join(" ")
                .contains("warm_start")
        );
        // The source finishes: the continuation can start; seed 1's still waits.
        let d = out.join("trmrl-s0");
        std::fs::create_dir_all(&d).unwrap();
        std::fs::write(
            d.join(runs::CONFIG),
            "algo = \"trmrl\"\npreset = \"cpu\"\nseed = 0\n[meta]\nenv = \"point\"\nbudget = 1000\n",
        )
        .unwrap();
        std::fs::write(d.join(runs::SUMMARY), "{}").unwrap();
        let js = jobs(&c, out).unwrap();
        assert!(js[2].ready() && !js[3].ready());
        // A resumed continuation reads its own checkpoint only.
        let resumed = Job {
            state: State::Resume,
            ..js[3].clone()
        };
        assert!(resumed.ready());
        assert!(
            !train_args(&c, &resumed, true)
                .join(" ")
                .contains("warm_start")
        );
    }
}
