//! `trmrl compare --executor slurm` against a real one-node Slurm (`scripts/slurm-local.sh`).
//!
//! The tests run when `SLURM_CONF` names a cluster that answers `sinfo`. `scripts/test.sh`
//! starts one and sets `TRMRL_REQUIRE_SLURM=1`, which turns a missing cluster into a failure,
//! so the suite of the README's test command never skips them silently.

use std::path::Path;
use std::process::{Command, Output};
use std::time::{Duration, Instant};

fn trmrl(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_trmrl"))
        .args(args)
        .output()
        .expect("trmrl runs")
}

fn text(b: &[u8]) -> String {
    String::from_utf8_lossy(b).into_owned()
}

fn cluster_up() -> bool {
    let up = std::env::var_os("SLURM_CONF").is_some()
        && Command::new("sinfo")
            .arg("-h")
            .output()
            .is_ok_and(|o| o.status.success());
    if !up {
        assert!(
            std::env::var_os("TRMRL_REQUIRE_SLURM").is_none(),
            "TRMRL_REQUIRE_SLURM is set but no Slurm cluster answers: scripts/slurm-local.sh start, then export SLURM_CONF"
        );
        eprintln!(
            "skipped: no Slurm cluster (scripts/slurm-local.sh start, then export SLURM_CONF)"
        );
    }
    up
}

fn submitted_id(out: &Path) -> String {
    let t = std::fs::read_to_string(out.join("slurm/submitted.txt")).unwrap();
    t.lines()
        .last()
        .unwrap()
        .split_whitespace()
        .next()
        .unwrap()
        .to_string()
}

fn queue_empty(id: &str) -> bool {
    let o = Command::new("squeue")
        .args(["-h", "-r", "-j", id])
        .output()
        .unwrap();
    o.status.success() && text(&o.stdout).trim().is_empty()
}

fn wait_until(what: &str, limit: Duration, mut done: impl FnMut() -> bool) {
    let t0 = Instant::now();
    while !done() {
        assert!(t0.elapsed() < limit, "timed out waiting for {what}");
        std::thread::sleep(Duration::from_millis(200));
    }
}

/// The numbers of a `progress.csv`, without the clock column (the last).
fn numbers(p: &Path) -> Vec<String> {
    std::fs::read_to_string(p)
        .unwrap_or_else(|e| panic!("{}: {e}", p.display()))
        .lines()
        .map(|l| l.rsplit_once(',').map_or(l, |(a, _)| a).to_string())
        .collect()
}

/// Two agents x two seeds on point; TRMRL's jobs run long enough (many short iterations) for
/// a cancel after the first checkpoint to land before the end.
const SMALL: &str = "env = \"point\"\npreset = \"cpu\"\nbudget = 1200\nalgos = [\"trmrl\", \"pearl\"]\n\
     seeds = [0, 1]\nset = [\"grad_steps_per_iter=4\", \"meta.n_train=4\", \"meta.n_test=2\", \
     \"meta.initial_steps=20\", \"meta.eval_every=1\"]\n[budget_per_algo]\ntrmrl = 8000\n";

/// Submitted as an array, one task cancelled halfway (it has a checkpoint), submitted again:
/// every job finishes with the numbers of the local executor, byte for byte (clock aside).
#[test]
fn slurm_runs_equal_local_runs_after_a_cancel_and_a_resubmission() {
    if !cluster_up() {
        return;
    }
    let tmp = tempfile::tempdir().unwrap();
    let file = tmp.path().join("c.toml");
    std::fs::write(&file, SMALL).unwrap();
    let file = file.to_str().unwrap();
    let slurm_out = tmp.path().join("slurm-run");
    let so = slurm_out.to_str().unwrap();

    let r = trmrl(&[
        "compare",
        "--config",
        file,
        "--out",
        so,
        "--executor",
        "slurm",
        "--quiet",
    ]);
    assert!(r.status.success(), "{}", text(&r.stderr));
    let id = submitted_id(&slurm_out);
    // Job 0 (trmrl seed 0) gets a checkpoint after its first iteration: cancel it then.
    let ckpt = slurm_out.join("trmrl-s0/checkpoint.bin");
    wait_until("job 0's first checkpoint", Duration::from_secs(300), || {
        ckpt.is_file()
    });
    let c = Command::new("scancel")
        .arg(format!("{id}_0"))
        .output()
        .unwrap();
    assert!(c.status.success(), "{}", text(&c.stderr));
    wait_until(
        "the array to leave the queue",
        Duration::from_secs(600),
        || queue_empty(&id),
    );
    assert!(
        !slurm_out.join("trmrl-s0/summary.json").is_file(),
        "the cancelled job did not finish"
    );
    let status = trmrl(&["compare", "--out", so, "--status"]);
    assert!(status.status.success(), "{}", text(&status.stderr));
    let s = text(&status.stdout);
    assert!(s.contains("resume") && s.contains("done"), "{s}");

    // Submitted again: only the cancelled job is in the array, and it resumes.
    let r = trmrl(&[
        "compare",
        "--out",
        so,
        "--executor",
        "slurm",
        "--wait",
        "--quiet",
    ]);
    assert!(r.status.success(), "{}", text(&r.stderr));
    let err = text(&r.stderr);
    assert!(err.contains("1 task"), "{err}");
    let script = std::fs::read_to_string(slurm_out.join("slurm/array.sh")).unwrap();
    assert!(script.contains("#SBATCH --array=0\n"), "{script}");
    assert!(slurm_out.join("compare.png").is_file());

    let local_out = tmp.path().join("local-run");
    let r = trmrl(&[
        "compare",
        "--config",
        file,
        "--out",
        local_out.to_str().unwrap(),
        "--jobs",
        "2",
        "--quiet",
    ]);
    assert!(r.status.success(), "{}", text(&r.stderr));
    for job in ["trmrl-s0", "trmrl-s1", "pearl-s0", "pearl-s1"] {
        assert_eq!(
            numbers(&slurm_out.join(job).join("progress.csv")),
            numbers(&local_out.join(job).join("progress.csv")),
            "{job}"
        );
        assert!(slurm_out.join(format!("{job}.log")).is_file(), "{job}.log");
    }
}

/// A job that fails (a key its agent does not have) is reported as failed with its log, and
/// the other job finishes.
#[test]
fn a_failing_slurm_job_is_reported_and_the_others_finish() {
    if !cluster_up() {
        return;
    }
    let tmp = tempfile::tempdir().unwrap();
    let file = tmp.path().join("c.toml");
    // `planning_updates` is a TRMRL key: PEARL's configuration rejects it.
    std::fs::write(
        &file,
        "env = \"point\"\npreset = \"cpu\"\nbudget = 300\nalgos = [\"trmrl\", \"pearl\"]\n\
         seeds = [0]\nset = [\"planning_updates=1\", \"grad_steps_per_iter=2\", \"meta.n_train=4\", \
         \"meta.n_test=2\", \"meta.initial_steps=20\", \"meta.eval_every=1\"]\n",
    )
    .unwrap();
    let out = tmp.path().join("cmp");
    let r = trmrl(&[
        "compare",
        "--config",
        file.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--executor",
        "slurm",
        "--wait",
        "--quiet",
    ]);
    assert_eq!(r.status.code(), Some(2), "{}", text(&r.stderr));
    let err = text(&r.stderr);
    let last = err.lines().last().unwrap();
    assert!(
        last.starts_with("error: job pearl seed 0 failed") && last.contains("pearl-s0.log"),
        "{err}"
    );
    assert!(
        err.contains("planning_updates"),
        "the log's end is shown: {err}"
    );
    assert!(
        out.join("trmrl-s0/summary.json").is_file(),
        "the other job ran"
    );
}

/// `[warm_start]` on Slurm: the first array holds the task-blind job only; with `--wait` the
/// oracle's continuation is submitted when it has finished, and it continues that run.
#[test]
fn slurm_submits_a_continuation_after_its_source() {
    if !cluster_up() {
        return;
    }
    let tmp = tempfile::tempdir().unwrap();
    let file = tmp.path().join("c.toml");
    std::fs::write(
        &file,
        "env = \"point\"\nbudget = 400\nalgos = [\"sac-multitask\", \"sac-oracle\"]\nseeds = [0]\n\
         set = [\"updates_per_sample=0.05\", \"meta.n_train=4\", \"meta.n_test=2\", \
         \"meta.initial_steps=20\", \"meta.eval_every=2\", \"meta.tasks_per_iter=1\"]\n\
         [budget_per_algo]\nsac-oracle = 600\n[warm_start]\nsac-oracle = \"sac-multitask\"\n",
    )
    .unwrap();
    let out = tmp.path().join("cmp");
    let r = trmrl(&[
        "compare",
        "--config",
        file.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--executor",
        "slurm",
        "--wait",
        "--quiet",
    ]);
    assert!(r.status.success(), "{}", text(&r.stderr));
    let err = text(&r.stderr);
    assert!(
        err.contains("waiting for their warm-start sources: sac-oracle seed 0"),
        "{err}"
    );
    let submissions = std::fs::read_to_string(out.join("slurm/submitted.txt")).unwrap();
    assert_eq!(submissions.lines().count(), 2, "{submissions}");
    let config = std::fs::read_to_string(out.join("sac-oracle-s0/config.toml")).unwrap();
    assert!(config.contains("sac-multitask-s0"), "{config}");
    assert!(out.join("sac-oracle-s0/summary.json").is_file());
    assert!(out.join("compare.png").is_file());
}
