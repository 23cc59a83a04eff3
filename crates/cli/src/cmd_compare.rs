//! `trmrl compare`: several algorithms over several seeds at a common sample budget, each job
//! a `trmrl train` child process, then the comparison figure and a samples-to-threshold table.
//!
//! ```text
//! trmrl compare --config walker.toml --out runs/cmp-walker --dry-run   # the jobs and their state
//! trmrl compare --config walker.toml --out runs/cmp-walker             # runs / continues them
//! trmrl compare --out runs/cmp-walker --plot-only                       # draws what exists
//! ```
//!
//! The comparison file:
//! ```toml
//! env = "walker"
//! preset = "cpu"                  # optional (train's default otherwise)
//! budget = 400000                 # environment samples per job
//! algos = ["trmrl", "trmrl-ls", "pearl"]
//! seeds = [0, 1, 2]
//! config = "extra.toml"           # optional: --config of every job, relative to this file
//! set = ["meta.eval_every=4"]     # optional: --set of every job
//! threads_per_job = 2             # optional (default 1): sac.parallel where it exists
//! reference = "trmrl"             # optional: thresholds are fractions of its final return
//! baseline = "pearl"              # optional: the table's "minus pearl" column
//! [budget_per_algo]               # optional
//! pearl = 600000
//! [set_per_algo]                  # optional: --set of one algorithm's new jobs, after `set`
//! pearl = ["kl_lambda=0.001"]
//! [warm_start]                    # optional: continue another algorithm's finished job
//! # sac-oracle = "sac-multitask"  # (the continuation's budget above the source's)
//! ```
//!
//! Job `(algo, seed)` lives in `OUT/<algo>-s<seed>`. Jobs run in order (algorithms outer, seeds
//! inner): a job with `summary.json` is done and skipped, one with `checkpoint.bin` is resumed
//! (`train --resume`, which keeps the run's own configuration: a comparison budget above the
//! run's is an error, never a silent change), any other is started. `--jobs N` runs N of them
//! at a time (default: the machine's cores divided by the file's `threads_per_job`, 1 or 2;
//! each child's output then goes to `OUT/<algo>-s<seed>.log`); a job that fails is
//! reported with the end of its log and the others go on; the call then exits with an error
//! naming the failed jobs and draws nothing. Ctrl-C reaches the children too (one process
//! group); their checkpoints are written atomically, so the next call resumes them.
//! Afterwards `OUT/compare.png` is drawn exactly as `trmrl plot` draws the job
//! directories, and `OUT/thresholds.csv` and a table give, per algorithm, the median final test
//! return with its interquartile range over seeds, the median adaptation gain (the adapted
//! episode's return minus the first episode's, at the final evaluation), the samples needed to
//! reach 50% and 80% of the `reference` algorithm's median final test return (of the best
//! algorithm's without one), the difference to the `baseline` algorithm's median final test
//! return where one is named, and the median wall-clock time per run. `OUT/runs.csv` has the
//! numbers behind those medians, one row per run: its final test and first-episode returns and
//! the samples of its first evaluation at or above each threshold. `OUT/diagnostics.csv`
//! has one row per meta-RL run with its last evaluation's test KL, the posterior's R^2 of each
//! kind of task parameter and the model's relative errors (written when any run logs them).
//! `OUT/heldout.csv` and a second table gather the runs' held-out evaluations, where a run
//! has one (`DIR/eval-test.json`, from `trmrl eval DIR --seed 1 --against ...`, which
//! `scripts/eval-finished.sh` runs for every finished job): each episode's mean return, the
//! gain of the last over the first, the last episode minus the same seed's `baseline` and
//! `reference` runs paired by task, and the environment's measures against their targets.
//!
//! The comparison file is copied to `OUT/compare.toml` (with its `config` file next to it), so
//! `--config` may be left out on later calls; `--plot-only --config F` copies `F` too, so the
//! copy always names the jobs of the latest figure.

//!
//! `--executor slurm` submits the jobs that are not done as one `sbatch --array` instead
//! (options from the file's `[slurm]` table and `--slurm-opt`; see
//! `trmrl_experiments::slurm` and docs/cluster.md); `--status` lists each job's state with
//! its Slurm state, `--wait` polls until the array has left the queue and then draws the
//! figure. The logic lives in `trmrl-experiments`; this module parses and prints.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use clap::Args;
use trmrl_experiments::comparison::{
    Comparison, Job, State, copy_comparison, diagnostics_csv, job_list, jobs, log_path,
    read_comparison, runs_csv, tail, threshold_rows, thresholds_csv, thresholds_table,
};
use trmrl_experiments::executor::{self, Executor, Failure, Local};
use trmrl_experiments::fsio::write_atomic;
use trmrl_experiments::heldout;
use trmrl_experiments::runs::{self, Metric};
use trmrl_experiments::slurm::{self, Slurm};

use crate::cmd_plot;

#[derive(Args, Debug)]
pub struct CompareArgs {
    /// The comparison file (TOML); default: OUT/compare.toml of an earlier call.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Output directory: one folder per job, compare.toml, compare.png, thresholds.csv.
    #[arg(long)]
    pub out: PathBuf,
    /// List the jobs and their state (done, resume, new) and exit.
    #[arg(long)]
    pub dry_run: bool,
    /// Run nothing: draw compare.png and thresholds.csv from the jobs that have evaluations.
    #[arg(long, conflicts_with = "dry_run")]
    pub plot_only: bool,
    /// Passed to every job: no progress bars, a line per evaluation.
    #[arg(long)]
    pub quiet: bool,
    /// Logarithmic sample axis in `compare.png`, so that off-policy (400k) and on-policy
    /// (millions of samples) agents both read.
    #[arg(long)]
    pub log_x: bool,
    /// Jobs run at a time, each a `trmrl train` child on the comparison's `threads_per_job`
    /// threads (default: as many as fit the machine's cores, at least 1). Above 1, each
    /// job's output goes to `OUT/<job>.log`.
    #[arg(long, value_parser = clap::value_parser!(u64).range(1..))]
    pub jobs: Option<u64>,
    /// `local` (child processes of this call) or `slurm` (one `sbatch --array` submission).
    #[arg(long, value_enum, default_value_t = ExecutorKind::Local)]
    pub executor: ExecutorKind,
    /// A Slurm option over the comparison file's `[slurm]` table, `KEY=VALUE` (partition,
    /// time, account, mem, qos, requeue, cpus_per_task, extra); repeatable.
    #[arg(long = "slurm-opt", value_name = "KEY=VALUE")]
    pub slurm_opt: Vec<String>,
    /// List each job's state from its directory and, for a Slurm submission, its state in
    /// the queue; run nothing.
    #[arg(long, conflicts_with_all = ["dry_run", "plot_only"])]
    pub status: bool,
    /// With `--executor slurm`: after submitting, poll the queue until the array has left
    /// it, then report as a local run does.
    #[arg(long)]
    pub wait: bool,
    /// Run job K of the comparison in OUT alone, logged to OUT/<job>.log (what a Slurm array
    /// task calls; `--dry-run` numbers the jobs, algorithms outer, seeds inner, from 0).
    #[arg(long, value_name = "K")]
    pub run_job: Option<usize>,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum ExecutorKind {
    Local,
    Slurm,
}

/// Draws `compare.png`, writes `thresholds.csv`, `runs.csv` (and `diagnostics.csv`, and
/// `heldout.csv` where runs have an `eval-test.json`) and prints the tables, from the jobs with
/// evaluations (`partial`: the others are skipped with a note; otherwise each must be readable).
fn report(cmp: &Comparison, jobs: &[Job], out: &Path, partial: bool, log_x: bool) -> Result<()> {
    let mut found = vec![];
    for j in jobs {
        match runs::read_run(&j.dir) {
            Ok(r) => found.push(r),
            Err(e) if partial => eprintln!("skipping {}: {e:#}", j.name()),
            Err(e) => return Err(e.context(format!("job {}", j.name()))),
        }
    }
    if found.is_empty() {
        bail!(
            "nothing to plot in {}: no job has an evaluation yet",
            out.display()
        );
    }
    let groups = runs::group_runs(found);
    let title = cmp.title("test return");
    let png = out.join("compare.png");
    cmd_plot::draw_panels(&groups, &cmp.panels, Metric::Test, &title, log_x, &png)?;
    let table = threshold_rows(&groups, cmp.reference.as_deref(), cmp.baseline.as_deref());
    let csv = out.join("thresholds.csv");
    write_atomic(&csv, thresholds_csv(&table).as_bytes())?;
    let per_run = out.join("runs.csv");
    write_atomic(&per_run, runs_csv(&groups, &table).as_bytes())?;
    print!("{}", thresholds_table(&table));
    println!(
        "wrote {}, {} and {} (each run's final return and samples to each threshold)",
        png.display(),
        csv.display(),
        per_run.display()
    );
    if let Some(text) = diagnostics_csv(&groups) {
        let path = out.join("diagnostics.csv");
        write_atomic(&path, text.as_bytes())?;
        println!(
            "wrote {} (each run's last test KL, posterior R^2 and model errors)",
            path.display()
        );
    }
    let (evaluated, unreadable) = heldout::gather(&groups);
    for note in unreadable {
        eprintln!("skipping a held-out evaluation: {note}");
    }
    if !evaluated.is_empty() {
        let others = runs::distinct(
            [cmp.baseline.as_deref(), cmp.reference.as_deref()]
                .into_iter()
                .flatten(),
        );
        let path = out.join("heldout.csv");
        write_atomic(&path, heldout::heldout_csv(&evaluated, &others).as_bytes())?;
        print!(
            "\n{}",
            heldout::heldout_table(&evaluated, cmp.baseline.as_deref())
        );
        println!(
            "wrote {} (each evaluated run's held-out episodes, pairs and measures)",
            path.display()
        );
    }
    Ok(())
}

pub fn run(args: CompareArgs) -> Result<()> {
    let path = args
        .config
        .clone()
        .unwrap_or_else(|| args.out.join("compare.toml"));
    if args.config.is_none() && !path.is_file() {
        bail!(
            "{} has no compare.toml: give the comparison file with --config",
            args.out.display()
        );
    }
    let cmp = read_comparison(&path, &args.out)?;
    let jobs = jobs(&cmp, &args.out)?;
    let exe = std::env::current_exe().context("finding this executable")?;
    if let Some(k) = args.run_job {
        let job = jobs.get(k).with_context(|| {
            format!(
                "--run-job {k}: the comparison in {} has {} jobs",
                args.out.display(),
                jobs.len()
            )
        })?;
        return match executor::run_one_logged(&exe, &cmp, job)? {
            None => Ok(()),
            Some(f) => Err(executor::failed(&[f], 1)),
        };
    }
    if args.dry_run {
        print!("{}", job_list(&cmp, &jobs, &args.out));
        return Ok(());
    }
    if args.status {
        print!("{}", status(&cmp, &jobs, &args.out));
        return Ok(());
    }
    if args.plot_only {
        // The figure is drawn from this file's jobs, so the copy next to it must be this file
        // (shares of one comparison each leave their own there).
        if args.config.is_some() && args.out.is_dir() {
            copy_comparison(&path, &cmp, &args.out)?;
        }
        return report(&cmp, &jobs, &args.out, true, args.log_x);
    }
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    copy_comparison(&path, &cmp, &args.out)?;
    eprint!("{}", job_list(&cmp, &jobs, &args.out));
    match args.executor {
        ExecutorKind::Local => {
            let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
            let threads = cmp.threads_per_job as usize;
            let parallel = args.jobs.map_or((cores / threads).max(1), |n| n as usize);
            if parallel * threads > cores {
                eprintln!(
                    "note: {parallel} jobs x {threads} threads on {cores} cores; they will share them"
                );
            }
            let local = Local {
                program: exe,
                parallel,
                quiet: args.quiet,
            };
            let failures = local.run(&cmp, &jobs)?;
            if !failures.is_empty() {
                return Err(executor::failed(&failures, jobs.len()));
            }
        }
        ExecutorKind::Slurm => {
            let mut options = cmp.slurm.clone();
            for o in &args.slurm_opt {
                options.set(o)?;
            }
            // Array tasks start in another directory, perhaps on another machine.
            let out = std::path::absolute(&args.out)
                .with_context(|| format!("resolving {}", args.out.display()))?;
            let slurm = Slurm {
                program: exe,
                out,
                options,
            };
            // With --wait, a continuation (`[warm_start]`) whose source finished in this
            // array is submitted next, and waited for too.
            let mut jobs = jobs;
            loop {
                let waiting: Vec<PathBuf> = jobs
                    .iter()
                    .filter(|j| j.state != State::Done && !j.ready())
                    .map(|j| j.dir.clone())
                    .collect();
                slurm.run(&cmp, &jobs)?;
                if !args.wait {
                    return Ok(());
                }
                wait_for_queue(&args.out)?;
                jobs = trmrl_experiments::comparison::jobs(&cmp, &args.out)?;
                let unblocked = jobs
                    .iter()
                    .any(|j| waiting.contains(&j.dir) && j.state != State::Done && j.ready());
                if !unblocked {
                    break;
                }
            }
            let failures: Vec<Failure> = jobs
                .iter()
                .filter(|j| j.state != State::Done)
                .map(|j| Failure {
                    job: j.name(),
                    dir: j.dir.clone(),
                    status: format!("left the queue {}", j.state.name()),
                    log: Some(log_path(j)),
                })
                .collect();
            for f in &failures {
                if let Some(log) = &f.log {
                    eprintln!(
                        "job {} did not finish; the end of {}:\n{}",
                        f.job,
                        log.display(),
                        tail(log, 10)
                    );
                }
            }
            if !failures.is_empty() {
                return Err(executor::failed(&failures, jobs.len()));
            }
            return report(&cmp, &jobs, &args.out, false, args.log_x);
        }
    }
    report(&cmp, &jobs, &args.out, false, args.log_x)
}

/// `--status`: the job list with each job's progress and, where a Slurm array was
/// submitted and `squeue` answers, its tasks' states in the queue.
fn status(cmp: &Comparison, jobs: &[Job], out: &Path) -> String {
    let mut s = job_list(cmp, jobs, out);
    if let Some(id) = slurm::last_submission(out) {
        match slurm::queue_states(&id) {
            None => s.push_str(&format!(
                "Slurm array job {id}: squeue is not available here\n"
            )),
            Some(q) if q.is_empty() => s.push_str(&format!(
                "Slurm array job {id}: no task left in the queue\n"
            )),
            Some(q) => {
                s.push_str(&format!("Slurm array job {id}:\n"));
                for (k, state) in q {
                    let name = jobs.get(k).map(|j| j.name()).unwrap_or_else(|| "?".into());
                    s.push_str(&format!("  task {k:<4} {name:<24} {state}\n"));
                }
            }
        }
    }
    s
}

/// Polls `squeue` every 5 s until the last submitted array has left the queue.
fn wait_for_queue(out: &Path) -> Result<()> {
    let id = slurm::last_submission(out).context("no Slurm submission recorded to wait for")?;
    eprintln!("waiting for Slurm array job {id} to leave the queue");
    loop {
        match slurm::queue_states(&id) {
            None => bail!(
                "squeue failed while waiting for array job {id}; check the cluster, then rerun with --status"
            ),
            Some(q) if q.is_empty() => return Ok(()),
            Some(_) => std::thread::sleep(std::time::Duration::from_secs(5)),
        }
    }
}
