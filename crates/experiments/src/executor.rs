//! Executors: what runs a comparison's jobs ([`Executor`]); [`Local`] here, Slurm in
//! [`crate::slurm`].

use std::path::{Path, PathBuf};
use std::process::Command;

use anyhow::{Context, Result};

use crate::comparison::{Comparison, Job, State, log_path, tail, train_args};

/// A job that did not finish: its name, directory, exit status and log.
#[derive(Clone, Debug)]
pub struct Failure {
    pub job: String,
    pub dir: PathBuf,
    pub status: String,
    pub log: Option<PathBuf>,
}

/// What runs a comparison's jobs. Every executor runs `trmrl train` (or `train --resume`)
/// in the job's directory with the arguments of [`train_args`], so nothing in a job
/// directory depends on which one ran it.
pub trait Executor {
    /// Runs (or, for a batch system, submits) the jobs that are not done. Returns the jobs
    /// that failed; the others ran to their end (or were submitted).
    fn run(&self, cmp: &Comparison, jobs: &[Job]) -> Result<Vec<Failure>>;
}

/// Jobs as child processes of this machine, `parallel` at a time, each on one thread.
///
/// A job that continues another (`[warm_start]`) waits until its source has finished; it
/// fails, with the reason, when its source failed.
///
/// With one at a time a child prints to the terminal; otherwise to its log file
/// `OUT/<algo>-s<seed>.log` (appended, `--quiet`). A job that fails is reported with the end
/// of its log and the others go on. Ctrl-C reaches the children too (one process group);
/// their checkpoints are written atomically, so the next call resumes them.
pub struct Local {
    /// The `trmrl` executable the children run.
    pub program: PathBuf,
    /// Jobs at a time (one per core is the right number).
    pub parallel: usize,
    /// Pass `--quiet` to children that print to the terminal.
    pub quiet: bool,
}

impl Executor for Local {
    fn run(&self, cmp: &Comparison, jobs: &[Job]) -> Result<Vec<Failure>> {
        run_local(
            &self.program,
            cmp,
            jobs,
            self.quiet,
            self.parallel.max(1),
            self.parallel > 1,
        )
    }
}

/// Runs job `job` of `jobs` (what one Slurm array task does), with its output appended to
/// its log file; `Ok(None)` when it finished or was already done.
pub fn run_one_logged(exe: &Path, cmp: &Comparison, job: &Job) -> Result<Option<Failure>> {
    if job.state == State::Done {
        eprintln!("{} is done already", job.name());
        return Ok(None);
    }
    let mut f = run_local(exe, cmp, std::slice::from_ref(job), true, 1, true)?;
    Ok(f.pop())
}

fn run_local(
    exe: &Path,
    cmp: &Comparison,
    jobs: &[Job],
    quiet: bool,
    parallel: usize,
    to_logs: bool,
) -> Result<Vec<Failure>> {
    let todo: Vec<&Job> = jobs.iter().filter(|j| j.state != State::Done).collect();
    let n = jobs.len();
    let index = |job: &Job| jobs.iter().position(|j| j.dir == job.dir).unwrap_or(0) + 1;
    let announce = |job: &Job, log: Option<&Path>| {
        eprintln!(
            "[{}/{n}] {} {}: {}{}",
            index(job),
            if job.state == State::Resume {
                "resuming"
            } else {
                "starting"
            },
            job.name(),
            job.dir.display(),
            log.map(|l| format!(" (log {})", l.display()))
                .unwrap_or_default()
        );
    };
    let mut failures = Vec::new();
    let unready = |job: &Job| Failure {
        job: job.name(),
        dir: job.dir.clone(),
        status: format!(
            "its warm-start source {} did not finish",
            job.source
                .as_ref()
                .map(|s| s.display().to_string())
                .unwrap_or_default()
        ),
        log: None,
    };
    if !to_logs {
        for job in todo {
            if !job.ready() {
                failures.push(unready(job));
                continue;
            }
            announce(job, None);
            let status = Command::new(exe)
                .args(train_args(cmp, job, quiet))
                .status()
                .with_context(|| format!("starting {} for job {}", exe.display(), job.name()))?;
            if !status.success() {
                failures.push(Failure {
                    job: job.name(),
                    dir: job.dir.clone(),
                    status: status.to_string(),
                    log: None,
                });
            }
        }
        return Ok(failures);
    }
    let mut queue: std::collections::VecDeque<&Job> = todo.into();
    let mut running: Vec<(std::process::Child, &Job, PathBuf)> = Vec::new();
    loop {
        while running.len() < parallel {
            // The first job in run order that can start; one waiting for its source lets
            // the jobs behind it go first.
            let Some(k) = queue.iter().position(|j| j.ready()) else {
                break;
            };
            let job = queue.remove(k).expect("a queued job");
            let log = log_path(job);
            let file = std::fs::OpenOptions::new()
                .create(true)
                .append(true)
                .open(&log)
                .with_context(|| format!("opening {}", log.display()))?;
            let child = Command::new(exe)
                .args(train_args(cmp, job, true))
                .stdout(file.try_clone().context("duplicating a log handle")?)
                .stderr(file)
                .spawn()
                .with_context(|| format!("starting {} for job {}", exe.display(), job.name()))?;
            announce(job, Some(&log));
            running.push((child, job, log));
        }
        if running.is_empty() {
            // What is left waits for sources that will not finish now.
            failures.extend(queue.drain(..).map(unready));
            break;
        }
        std::thread::sleep(std::time::Duration::from_millis(200));
        let mut k = 0;
        while k < running.len() {
            match running[k].0.try_wait().context("waiting for a job")? {
                None => k += 1,
                Some(status) => {
                    let (_, job, log) = running.swap_remove(k);
                    if status.success() {
                        eprintln!("finished {}", job.name());
                    } else {
                        eprintln!(
                            "job {} failed ({status}); the end of {}:\n{}",
                            job.name(),
                            log.display(),
                            tail(&log, 10)
                        );
                        failures.push(Failure {
                            job: job.name(),
                            dir: job.dir.clone(),
                            status: status.to_string(),
                            log: Some(log),
                        });
                    }
                }
            }
        }
    }
    Ok(failures)
}

/// The one-line error for jobs that failed.
pub fn failed(failures: &[Failure], total: usize) -> anyhow::Error {
    if let [f] = failures {
        let log = f
            .log
            .as_ref()
            .map(|l| format!(", its log {}", l.display()))
            .unwrap_or_default();
        return anyhow::anyhow!(
            "job {} failed ({}); its directory is {}{log}; the other jobs ran; rerun the comparison to continue",
            f.job,
            f.status,
            f.dir.display()
        );
    }
    let names: Vec<String> = failures.iter().map(|f| f.job.clone()).collect();
    anyhow::anyhow!(
        "{} of {total} jobs failed ({}); see their logs next to their directories; rerun the comparison to continue",
        failures.len(),
        names.join(", ")
    )
}
