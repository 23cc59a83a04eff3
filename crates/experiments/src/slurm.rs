//! The Slurm executor: one `sbatch --array` submission for the jobs that are not done
//! (a job that continues another, `[warm_start]`, once that one has finished).
//!
//! Each array task runs `trmrl compare --out OUT --run-job K`, which reads the comparison
//! copied to `OUT/compare.toml`, looks at job `K`'s directory *when the task starts*, and runs
//! `trmrl train` there, or `train --resume` when a checkpoint exists, with the job's output
//! appended to `OUT/<algo>-s<seed>.log` as the local executor does. So a task that Slurm
//! requeues after preemption (`requeue = true`), or one cancelled and submitted again,
//! continues from its last checkpoint (written atomically every iteration), and nothing in a
//! job directory depends on the executor. Slurm's own output goes to `OUT/slurm/`.
//!
//! Options come from the comparison file's `[slurm]` table and `--slurm-opt KEY=VALUE`:
//!
//! ```toml
//! [slurm]
//! partition = "cpu"
//! time = "1-00:00:00"      # --time, per job
//! account = "lab"
//! mem = "4G"               # --mem, per job
//! qos = "normal"
//! requeue = true           # --requeue: preemptible partitions
//! cpus_per_task = 1        # each job trains on one thread
//! extra = ["--constraint=avx512"]
//! ```

use std::path::{Path, PathBuf};
use std::process::Command;

use anyhow::{Context, Result, bail};
use serde::Deserialize;

use crate::comparison::{Comparison, Job, State};
use crate::executor::{Executor, Failure};
use crate::fsio::write_atomic;

/// The `[slurm]` table of a comparison file.
#[derive(Clone, Debug, Default, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct SlurmOptions {
    pub partition: Option<String>,
    /// `--time`, e.g. `"12:00:00"`.
    pub time: Option<String>,
    pub account: Option<String>,
    /// `--mem`, e.g. `"4G"`.
    pub mem: Option<String>,
    pub qos: Option<String>,
    /// `--requeue`: let Slurm restart a preempted task (it resumes from its checkpoint).
    #[serde(default)]
    pub requeue: bool,
    /// `--cpus-per-task` (default: the comparison's `threads_per_job`, 1 unless set).
    pub cpus_per_task: Option<u32>,
    /// Further `sbatch` options, passed as written.
    #[serde(default)]
    pub extra: Vec<String>,
}

impl SlurmOptions {
    /// Applies one `--slurm-opt KEY=VALUE` (`partition`, `time`, `account`, `mem`, `qos`,
    /// `requeue`, `cpus_per_task`, or `extra` to add a raw option).
    pub fn set(&mut self, item: &str) -> Result<()> {
        let Some((k, v)) = item.split_once('=') else {
            bail!("--slurm-opt {item}: expected KEY=VALUE, e.g. partition=cpu");
        };
        let v = v.trim().to_string();
        match k.trim() {
            "partition" => self.partition = Some(v),
            "time" => self.time = Some(v),
            "account" => self.account = Some(v),
            "mem" => self.mem = Some(v),
            "qos" => self.qos = Some(v),
            "requeue" => {
                self.requeue = v
                    .parse()
                    .with_context(|| format!("--slurm-opt {item}: requeue is true or false"))?
            }
            "cpus_per_task" => {
                let n: u32 = v
                    .parse()
                    .ok()
                    .filter(|&n| n > 0)
                    .with_context(|| format!("--slurm-opt {item}: a positive integer"))?;
                self.cpus_per_task = Some(n)
            }
            "extra" => self.extra.push(v),
            other => bail!(
                "--slurm-opt {item}: unknown key '{other}' (known: partition, time, account, \
                 mem, qos, requeue, cpus_per_task, extra)"
            ),
        }
        Ok(())
    }

    /// The `#SBATCH` option lines.
    pub fn sbatch_options(&self) -> Vec<String> {
        let mut o = vec![format!(
            "--cpus-per-task={}",
            self.cpus_per_task.unwrap_or(1)
        )];
        for (flag, v) in [
            ("partition", &self.partition),
            ("time", &self.time),
            ("account", &self.account),
            ("mem", &self.mem),
            ("qos", &self.qos),
        ] {
            if let Some(v) = v {
                o.push(format!("--{flag}={v}"));
            }
        }
        if self.requeue {
            o.push("--requeue".into());
        }
        o.extend(self.extra.iter().cloned());
        o
    }
}

/// Folder of the submission script, Slurm's output files and the submitted job ids.
pub fn slurm_dir(out: &Path) -> PathBuf {
    out.join("slurm")
}

const SUBMITTED: &str = "submitted.txt";

/// Submits the jobs that are not done as one Slurm job array.
pub struct Slurm {
    /// The `trmrl` executable the tasks run (absolute: tasks start elsewhere).
    pub program: PathBuf,
    /// The comparison's output folder (absolute).
    pub out: PathBuf,
    pub options: SlurmOptions,
}

/// The array script: `#SBATCH` lines, then the task's `compare --run-job`.
pub fn array_script(program: &Path, out: &Path, indices: &[usize], opts: &SlurmOptions) -> String {
    let name = out
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "compare".into());
    let list: Vec<String> = indices.iter().map(|i| i.to_string()).collect();
    let mut s = String::from("#!/bin/bash\n");
    s.push_str(
        "# Written by `trmrl compare --executor slurm`: one array task per job that is not done.\n",
    );
    s.push_str(&format!("#SBATCH --job-name=trmrl-{name}\n"));
    s.push_str(&format!("#SBATCH --array={}\n", list.join(",")));
    s.push_str(&format!(
        "#SBATCH --output={}/%A_%a.out\n",
        slurm_dir(out).display()
    ));
    for o in opts.sbatch_options() {
        s.push_str(&format!("#SBATCH {o}\n"));
    }
    s.push_str(&format!(
        "exec {} compare --out {} --run-job \"$SLURM_ARRAY_TASK_ID\"\n",
        shell_quote(&program.display().to_string()),
        shell_quote(&out.display().to_string())
    ));
    s
}

/// `s` as one word for `bash`.
pub fn shell_quote(s: &str) -> String {
    if !s.is_empty()
        && s.chars()
            .all(|c| c.is_ascii_alphanumeric() || "/._-+=:,".contains(c))
    {
        s.to_string()
    } else {
        format!("'{}'", s.replace('\'', "'\\''"))
    }
}

/// The options of the array's tasks: a task asks for the CPUs its job trains on (the
/// comparison's `threads_per_job`) unless `cpus_per_task` says otherwise.
pub fn task_options(options: &SlurmOptions, cmp: &Comparison) -> SlurmOptions {
    let mut o = options.clone();
    o.cpus_per_task.get_or_insert(cmp.threads_per_job);
    o
}

impl Executor for Slurm {
    fn run(&self, cmp: &Comparison, jobs: &[Job]) -> Result<Vec<Failure>> {
        // A continuation (`[warm_start]`) is submitted once its source has finished, by a
        // later call: the array's tasks do not wait for each other.
        let waiting: Vec<&Job> = jobs
            .iter()
            .filter(|j| j.state != State::Done && !j.ready())
            .collect();
        let indices: Vec<usize> = jobs
            .iter()
            .enumerate()
            .filter(|(_, j)| j.state != State::Done && j.ready())
            .map(|(i, _)| i)
            .collect();
        if !waiting.is_empty() {
            let names: Vec<String> = waiting.iter().map(|j| j.name()).collect();
            eprintln!(
                "not submitted, waiting for their warm-start sources: {}; run the same command again when those have finished",
                names.join(", ")
            );
        }
        if indices.is_empty() {
            if waiting.is_empty() {
                eprintln!("every job is done; nothing to submit");
            }
            return Ok(vec![]);
        }
        let options = task_options(&self.options, cmp);
        let dir = slurm_dir(&self.out);
        std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
        let script = dir.join("array.sh");
        write_atomic(
            &script,
            array_script(&self.program, &self.out, &indices, &options).as_bytes(),
        )?;
        let output = Command::new("sbatch")
            .arg("--parsable")
            .arg(&script)
            .output()
            .context("running sbatch: is Slurm installed and SLURM_CONF set? (scripts/slurm-local.sh start brings up a test cluster)")?;
        if !output.status.success() {
            bail!(
                "sbatch {} failed ({}): {}",
                script.display(),
                output.status,
                String::from_utf8_lossy(&output.stderr).trim()
            );
        }
        let id = String::from_utf8_lossy(&output.stdout)
            .trim()
            .split(';')
            .next()
            .unwrap_or_default()
            .to_string();
        if id.is_empty() || !id.chars().all(|c| c.is_ascii_digit()) {
            bail!(
                "sbatch printed no job id: {:?}",
                String::from_utf8_lossy(&output.stdout)
            );
        }
        let record = dir.join(SUBMITTED);
        let mut text = std::fs::read_to_string(&record).unwrap_or_default();
        text.push_str(&format!("{id} {}\n", indices.len()));
        write_atomic(&record, text.as_bytes())?;
        eprintln!(
            "submitted Slurm array job {id}: {} task{} ({}); `trmrl compare --out {} --status` shows them",
            indices.len(),
            if indices.len() == 1 { "" } else { "s" },
            script.display(),
            self.out.display()
        );
        Ok(vec![])
    }
}

/// The id of the last array job submitted for `out`, if any.
pub fn last_submission(out: &Path) -> Option<String> {
    let text = std::fs::read_to_string(slurm_dir(out).join(SUBMITTED)).ok()?;
    text.lines()
        .last()
        .and_then(|l| l.split_whitespace().next())
        .map(String::from)
}

/// Slurm's state of each task of array job `id` still in the queue, as `(task index, state)`
/// (`PENDING`, `RUNNING`, ...); `None` when `squeue` is not there or fails.
pub fn queue_states(id: &str) -> Option<Vec<(usize, String)>> {
    let out = Command::new("squeue")
        .args(["-h", "-r", "-j", id, "-o", "%K %T"])
        .output()
        .ok()?;
    if !out.status.success() {
        return None;
    }
    Some(
        String::from_utf8_lossy(&out.stdout)
            .lines()
            .filter_map(|l| {
                let (k, st) = l.trim().split_once(' ')?;
                Some((k.parse().ok()?, st.trim().to_string()))
            })
            .collect(),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn options_from_the_table_and_the_command_line() {
        let mut o: SlurmOptions =
            toml::from_str("partition = \"cpu\"\ntime = \"2:00:00\"\nrequeue = true\n").unwrap();
        o.set("mem=4G").unwrap();
        o.set("extra=--constraint=avx512").unwrap();
        assert_eq!(
            o.sbatch_options(),
            [
                "--cpus-per-task=1",
                "--partition=cpu",
                "--time=2:00:00",
                "--mem=4G",
                "--requeue",
                "--constraint=avx512"
            ]
        );
        for (bad, want) in [
            ("nokey", "KEY=VALUE"),
            ("gpus=1", "unknown key 'gpus'"),
            ("cpus_per_task=0", "positive"),
            ("requeue=maybe", "true or false"),
        ] {
            let err = format!("{:#}", o.set(bad).unwrap_err());
            assert!(err.contains(want), "{bad}: {err}");
        }
        assert!(toml::from_str::<SlurmOptions>("gpus = 1").is_err());
    }

    #[test]
    fn tasks_ask_for_the_threads_of_their_jobs() {
        let cmp = |extra: &str| -> Comparison {
            toml::from_str(&format!(
                "env = \"point\"\nbudget = 10\nalgos = [\"trmrl\"]\nseeds = [0]\n{extra}"
            ))
            .unwrap()
        };
        let none = SlurmOptions::default();
        let two = cmp("threads_per_job = 2\n");
        assert_eq!(task_options(&none, &cmp("")).cpus_per_task, Some(1));
        assert_eq!(task_options(&none, &two).cpus_per_task, Some(2));
        let mut four = SlurmOptions::default();
        four.set("cpus_per_task=4").unwrap();
        assert_eq!(task_options(&four, &two).cpus_per_task, Some(4));
    }

    #[test]
    fn the_array_script_runs_each_task_through_compare_run_job() {
        let s = array_script(
            Path::new("/opt/trmrl/bin/trmrl"),
            Path::new("/scratch/runs/walker walks"),
            &[1, 3, 4],
            &SlurmOptions::default(),
        );
        assert!(s.starts_with("#!/bin/bash\n"));
        assert!(s.contains("#SBATCH --array=1,3,4\n"));
        assert!(s.contains("#SBATCH --cpus-per-task=1\n"));
        assert!(s.contains("#SBATCH --output=/scratch/runs/walker walks/slurm/%A_%a.out\n"));
        assert!(s.ends_with(
            "exec /opt/trmrl/bin/trmrl compare --out '/scratch/runs/walker walks' --run-job \"$SLURM_ARRAY_TASK_ID\"\n"
        ));
        assert_eq!(shell_quote("it's"), "'it'\\''s'");
    }
}
