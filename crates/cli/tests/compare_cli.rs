//! `trmrl plot` and `trmrl compare` end to end: pictures from synthetic run directories, the
//! job list of a dry run, one-line errors, and a tiny real comparison on the point robot.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn trmrl(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_trmrl"))
        .args(args)
        .output()
        .expect("trmrl runs")
}

fn text(b: &[u8]) -> String {
    String::from_utf8_lossy(b).into_owned()
}

/// Fails with exit code 2 and a single `error: ...` line on stderr containing `want`.
fn assert_one_line_error(out: &Output, want: &str) {
    let err = text(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "stderr: {err}");
    assert_eq!(err.lines().count(), 1, "{err}");
    assert!(err.starts_with("error: ") && err.contains(want), "{err}");
}

const HEADER: &str = "env_steps,iteration,test_return_mean,test_return_std,train_return_mean,\
                      test_prior_mean,grad_steps,q_loss,model_loss,wall_s";

/// A meta-RL run directory: evaluations every other row, starting at `offset` samples.
fn synthetic_run(root: &Path, algo: &str, seed: u64, offset: u64, gain: f64) -> PathBuf {
    let dir = root.join(format!("{algo}-s{seed}"));
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::write(
        dir.join("config.toml"),
        format!(
            "algo = \"{algo}\"\npreset = \"cpu\"\nseed = {seed}\n[meta]\nenv = \"walker\"\nbudget = 4000\n"
        ),
    )
    .unwrap();
    let mut csv = format!("{HEADER}\n");
    for it in 0..10u64 {
        let x = 400 * (it + 1) + offset;
        let ret = gain * (it as f64) + seed as f64;
        let eval = it % 2 == 1 || it == 0;
        let (mean, std, prior) = if eval {
            (
                format!("{ret}"),
                "1.5".to_string(),
                format!("{}", ret - 2.0),
            )
        } else {
            Default::default()
        };
        csv.push_str(&format!(
            "{x},{},{mean},{std},{},{prior},{},0.1,0.2,{}\n",
            it + 1,
            ret - 1.0,
            10 * (it + 1),
            3.0 * (it + 1) as f64
        ));
    }
    std::fs::write(dir.join("progress.csv"), csv).unwrap();
    std::fs::write(dir.join("summary.json"), "{}").unwrap();
    dir
}

fn is_png(path: &Path) -> bool {
    std::fs::read(path).is_ok_and(|b| b.len() > 1000 && &b[1..4] == b"PNG")
}

#[test]
fn plot_draws_groups_of_synthetic_runs() {
    let tmp = tempfile::tempdir().unwrap();
    let dirs: Vec<PathBuf> = [
        ("trmrl", 0, 0, 10.0),
        ("trmrl", 1, 7, 11.0),
        ("trmrl", 2, 13, 9.0),
    ]
    .iter()
    .chain(&[("pearl", 0, 0, 5.0), ("pearl", 1, 3, 6.0)])
    .map(|&(a, s, o, g)| synthetic_run(tmp.path(), a, s, o, g))
    .collect();
    let mut args: Vec<&str> = vec!["plot"];
    args.extend(dirs.iter().map(|d| d.to_str().unwrap()));
    let png = tmp.path().join("figs/curves.png");
    args.extend(["--out", png.to_str().unwrap(), "--title", "synthetic"]);
    let out = trmrl(&args);
    assert!(out.status.success(), "{}", text(&out.stderr));
    assert!(is_png(&png));
    let stdout = text(&out.stdout);
    // Final test returns: trmrl 90, 100, 83 (median 90); pearl 45, 55 (median 50).
    assert!(
        stdout.contains("| trmrl | 3 | 3 | 4000 to 4013 | 90 |"),
        "{stdout}"
    );
    assert!(
        stdout.contains("| pearl | 2 | 2 | 4000 to 4003 | 50 |"),
        "{stdout}"
    );

    for y in ["prior", "train"] {
        let png = tmp.path().join(format!("{y}.png"));
        let mut a = args[..6].to_vec();
        a.extend(["--out", png.to_str().unwrap(), "--y", y]);
        let out = trmrl(&a);
        assert!(out.status.success(), "{}", text(&out.stderr));
        assert!(is_png(&png));
    }
    // One run: a line without a band.
    let one = tmp.path().join("one.png");
    let out = trmrl(&[
        "plot",
        dirs[0].to_str().unwrap(),
        "--out",
        one.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", text(&out.stderr));
    assert!(is_png(&one));
}

#[test]
fn plot_errors_are_one_line() {
    let tmp = tempfile::tempdir().unwrap();
    let png = tmp.path().join("x.png");
    let png = png.to_str().unwrap();
    let missing = tmp.path().join("missing");
    assert_one_line_error(
        &trmrl(&["plot", missing.to_str().unwrap(), "--out", png]),
        "does not exist",
    );
    assert_one_line_error(
        &trmrl(&["plot", tmp.path().to_str().unwrap(), "--out", png]),
        "has no progress.csv",
    );
    let dir = synthetic_run(tmp.path(), "trmrl", 0, 0, 1.0);
    std::fs::write(
        dir.join("progress.csv"),
        format!("{HEADER}\n400,1,,,-3,,10,0.1,0.2,1\n"),
    )
    .unwrap();
    assert_one_line_error(
        &trmrl(&["plot", dir.to_str().unwrap(), "--out", png]),
        "no evaluations",
    );
    assert!(!Path::new(png).exists());
}

fn write(path: &Path, s: &str) -> String {
    std::fs::write(path, s).unwrap();
    path.to_str().unwrap().to_string()
}

#[test]
fn compare_dry_run_lists_jobs_and_rejects_bad_files() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("cmp");
    std::fs::create_dir_all(&out).unwrap();
    std::fs::write(tmp.path().join("extra.toml"), "[meta]\neval_every = 2\n").unwrap();
    let file = write(
        &tmp.path().join("c.toml"),
        "env = \"walker\"\npreset = \"cpu\"\nbudget = 4000\nalgos = [\"trmrl\", \"pearl\"]\n\
         seeds = [0, 1]\nconfig = \"extra.toml\"\nset = [\"meta.n_test=2\"]\n\
         [budget_per_algo]\npearl = 6000\n",
    );
    // A finished job (budget 4000) and a killed one with a checkpoint.
    synthetic_run(&out, "trmrl", 0, 0, 1.0);
    let killed = synthetic_run(&out, "trmrl", 1, 0, 1.0);
    std::fs::remove_file(killed.join("summary.json")).unwrap();
    std::fs::write(killed.join("checkpoint.bin"), "x").unwrap();
    let o = out.to_str().unwrap();
    let run = trmrl(&["compare", "--config", &file, "--out", o, "--dry-run"]);
    assert!(run.status.success(), "{}", text(&run.stderr));
    let list = text(&run.stdout);
    let lines: Vec<&str> = list.lines().collect();
    assert_eq!(lines.len(), 5, "{list}");
    assert!(
        lines[1].contains("trmrl") && lines[1].contains("done"),
        "{list}"
    );
    assert!(
        lines[2].contains("resume") && lines[2].contains("at 4000 of 4000"),
        "{list}"
    );
    assert!(lines[3].contains("pearl") && lines[3].contains("6000") && lines[3].contains("new"));
    assert!(lines[4].contains("pearl-s1"), "{list}");
    // Each job carries its number for `--run-job`, in the order the comparison runs them.
    for (k, line) in lines[1..].iter().enumerate() {
        assert!(line.trim_start().starts_with(&format!("{k} ")), "{list}");
    }
    // A dry run writes nothing.
    assert!(!out.join("compare.toml").exists());

    // Plot-only draws what exists (the two trmrl jobs), skipping the pearl ones.
    let run = trmrl(&["compare", "--config", &file, "--out", o, "--plot-only"]);
    assert!(run.status.success(), "{}", text(&run.stderr));
    assert!(is_png(&out.join("compare.png")));
    let csv = std::fs::read_to_string(out.join("thresholds.csv")).unwrap();
    assert!(csv.starts_with(
        "algo,runs,finished,median_final_test_return,q25_final_test_return,\
         q75_final_test_return,median_adaptation_gain,threshold_50pct,"
    ));
    assert!(
        csv.lines().nth(1).unwrap().starts_with("trmrl,2,1,"),
        "{csv}"
    );
    assert!(text(&run.stdout).contains("| trmrl | 2 (1 finished) |"));
    assert!(text(&run.stderr).contains("skipping pearl seed 0"));
    // One row per run read, the unfinished one marked so.
    let per_run = std::fs::read_to_string(out.join("runs.csv")).unwrap();
    let rows: Vec<&str> = per_run.lines().collect();
    assert_eq!(rows.len(), 3, "{per_run}");
    assert!(rows[0].starts_with("algo,seed,env_steps,finished,final_test_return,"));
    assert_eq!(
        rows[1..].iter().filter(|l| l.contains(",false,")).count(),
        1,
        "{per_run}"
    );
    // No run has a held-out evaluation yet: no heldout.csv.
    assert!(!out.join("heldout.csv").exists());
    std::fs::write(
        out.join("trmrl-s0/eval-test.json"),
        r#"{"adapted_mean_per_episode": [3.0, 5.0, 8.0], "env_steps_trained": 4000,
            "last_minus_first": {"mean": 5.0, "se": 1.0, "better": 2, "n": 2}}"#,
    )
    .unwrap();
    // A broken one (trmrl seed 1's) is skipped with a note, not fatal.
    std::fs::write(out.join("trmrl-s1/eval-test.json"), "{").unwrap();
    // The same figure on a logarithmic sample axis.
    let before = std::fs::read(out.join("compare.png")).unwrap();
    let log = trmrl(&[
        "compare",
        "--config",
        &file,
        "--out",
        o,
        "--plot-only",
        "--log-x",
    ]);
    assert!(log.status.success(), "{}", text(&log.stderr));
    assert!(is_png(&out.join("compare.png")));
    // ... now with the held-out evaluation of trmrl seed 0 gathered.
    let held = std::fs::read_to_string(out.join("heldout.csv")).unwrap();
    assert_eq!(held.lines().count(), 2, "{held}");
    assert!(
        held.starts_with(
            "algo,seed,env_steps,tasks,eval_seed,episode_1,episode_2,episode_3,mean_of_episodes,"
        ),
        "{held}"
    );
    assert!(
        held.lines()
            .nth(1)
            .unwrap()
            .starts_with("trmrl,0,4000,,,3,5,8,"),
        "{held}"
    );
    assert!(
        text(&log.stderr).contains("skipping a held-out evaluation: reading"),
        "{}",
        text(&log.stderr)
    );
    assert!(
        text(&log.stdout).contains("| trmrl | 1 | 8 (8 to 8) | 3 -> 5 -> 8 | 5 |"),
        "{}",
        text(&log.stdout)
    );
    assert_ne!(std::fs::read(out.join("compare.png")).unwrap(), before);
    // ... and keeps the comparison file that names its jobs next to the figure.
    assert_eq!(
        std::fs::read_to_string(out.join("compare.toml")).unwrap(),
        std::fs::read_to_string(&file).unwrap()
    );
    assert!(out.join("extra.toml").is_file());

    // A comparison budget above a run's own one is refused, naming the job.
    let bigger = write(
        &tmp.path().join("big.toml"),
        "env = \"walker\"\nbudget = 5000\nalgos = [\"trmrl\"]\nseeds = [1]\n",
    );
    let e = trmrl(&["compare", "--config", &bigger, "--out", o, "--dry-run"]);
    assert_one_line_error(&e, "trmrl seed 1");
    assert!(text(&e.stderr).contains("meta.budget = 4000"));

    for (body, want) in [
        (
            "env = \"walker\"\nalgos = [\"trmrl\"]\nseeds = [0]\n",
            "budget",
        ),
        (
            "env = \"walker\"\nbudget = 10\nalgos = [\"trmrl\"]\nseeds = [0]\nset = [\"meta.budget=3\"]\n",
            "meta.budget",
        ),
        (
            "env = \"walker\"\nbudget = 10\nalgos = [\"trmrl\"]\nseeds = [0]\nconfig = \"nope.toml\"\n",
            "does not exist",
        ),
        (
            "env = \"walker\"\nbudget = 10\nalgos = []\nseeds = [0]\n",
            "`algos` is empty",
        ),
    ] {
        let f = write(&tmp.path().join("bad.toml"), body);
        let fresh = tmp.path().join("fresh");
        let e = trmrl(&[
            "compare",
            "--config",
            &f,
            "--out",
            fresh.to_str().unwrap(),
            "--dry-run",
        ]);
        assert_one_line_error(&e, want);
    }
    let nothing = tmp.path().join("nothing");
    assert_one_line_error(
        &trmrl(&["compare", "--out", nothing.to_str().unwrap()]),
        "--config",
    );
}

/// A real comparison: two algorithms, one seed, a few hundred samples on the point robot.
#[test]
fn compare_runs_trains_and_skips_finished_jobs() {
    let tmp = tempfile::tempdir().unwrap();
    let file = write(
        &tmp.path().join("c.toml"),
        "env = \"point\"\npreset = \"cpu\"\nbudget = 600\nalgos = [\"trmrl\", \"trmrl-ls\"]\n\
         seeds = [0]\nset = [\"grad_steps_per_iter=2\", \"meta.n_train=4\", \"meta.n_test=2\", \
         \"meta.initial_steps=20\", \"meta.eval_every=1\", \"meta.checkpoint_every=1\"]\n",
    );
    let out = tmp.path().join("cmp");
    let o = out.to_str().unwrap();
    let run = trmrl(&["compare", "--config", &file, "--out", o, "--quiet"]);
    assert!(run.status.success(), "{}", text(&run.stderr));
    for f in ["compare.png", "thresholds.csv", "runs.csv", "compare.toml"] {
        assert!(out.join(f).is_file(), "{f} missing");
    }
    assert!(is_png(&out.join("compare.png")));
    let csv = std::fs::read_to_string(out.join("thresholds.csv")).unwrap();
    let algos: Vec<&str> = csv
        .lines()
        .skip(1)
        .map(|l| l.split(',').next().unwrap())
        .collect();
    assert_eq!(algos, ["trmrl", "trmrl-ls"]);
    for a in ["trmrl-s0", "trmrl-ls-s0"] {
        assert!(out.join(a).join("summary.json").is_file(), "{a}");
    }
    assert!(
        text(&run.stdout).contains("| trmrl-ls | 1 |"),
        "{}",
        text(&run.stdout)
    );

    // Again, from the copy in the output folder: nothing is trained.
    let progress = std::fs::read_to_string(out.join("trmrl-s0/progress.csv")).unwrap();
    let again = trmrl(&["compare", "--out", o, "--quiet"]);
    assert!(again.status.success(), "{}", text(&again.stderr));
    let err = text(&again.stderr);
    assert!(
        !err.contains("starting") && !err.contains("resuming"),
        "{err}"
    );
    assert_eq!(
        progress,
        std::fs::read_to_string(out.join("trmrl-s0/progress.csv")).unwrap()
    );

    // A job without summary but with a checkpoint is resumed, not restarted.
    std::fs::remove_file(out.join("trmrl-ls-s0/summary.json")).unwrap();
    let dry = trmrl(&["compare", "--out", o, "--dry-run"]);
    assert!(
        text(&dry.stdout).contains("resume"),
        "{}",
        text(&dry.stdout)
    );
    let resumed = trmrl(&["compare", "--out", o, "--quiet"]);
    assert!(resumed.status.success(), "{}", text(&resumed.stderr));
    assert!(text(&resumed.stderr).contains("resuming trmrl-ls seed 0"));
    assert!(out.join("trmrl-ls-s0/summary.json").is_file());
}

/// `[warm_start]`: with two jobs at a time, each oracle job waits for the task-blind job of
/// its seed and then continues it; a continuation whose source failed is reported as such.
#[test]
fn compare_warm_starts_continuations_after_their_sources() {
    let tmp = tempfile::tempdir().unwrap();
    let file = write(
        &tmp.path().join("c.toml"),
        "env = \"point\"\nbudget = 400\nalgos = [\"sac-multitask\", \"sac-oracle\"]\n\
         seeds = [0, 1]\nset = [\"updates_per_sample=0.05\", \"meta.n_train=4\", \"meta.n_test=2\", \
         \"meta.initial_steps=20\", \"meta.eval_every=2\", \"meta.tasks_per_iter=1\"]\n\
         reference = \"sac-oracle\"\n[budget_per_algo]\nsac-oracle = 600\n\
         [warm_start]\nsac-oracle = \"sac-multitask\"\n",
    );
    let out = tmp.path().join("cmp");
    let o = out.to_str().unwrap();
    let dry = trmrl(&["compare", "--config", &file, "--out", o, "--dry-run"]);
    assert!(
        text(&dry.stdout).contains("continues"),
        "{}",
        text(&dry.stdout)
    );
    let run = trmrl(&[
        "compare", "--config", &file, "--out", o, "--quiet", "--jobs", "2",
    ]);
    assert!(run.status.success(), "{}", text(&run.stderr));
    let first_steps = |dir: &Path| -> Vec<u64> {
        std::fs::read_to_string(dir.join("progress.csv"))
            .unwrap()
            .lines()
            .skip(1)
            .map(|l| l.split(',').next().unwrap().parse().unwrap())
            .collect()
    };
    for seed in [0, 1] {
        let blind = out.join(format!("sac-multitask-s{seed}"));
        let oracle = out.join(format!("sac-oracle-s{seed}"));
        let config = std::fs::read_to_string(oracle.join("config.toml")).unwrap();
        assert!(
            config.contains(&format!("sac-multitask-s{seed}")),
            "{config}"
        );
        let (b, w) = (first_steps(&blind), first_steps(&oracle));
        assert!(
            w[0] > *b.last().unwrap() && *w.last().unwrap() >= 600,
            "{b:?} {w:?}"
        );
    }
    assert!(out.join("compare.png").is_file());

    // A source that cannot finish: its continuation is not started, and says why.
    let broken = tmp.path().join("broken");
    let file = write(
        &tmp.path().join("b.toml"),
        "env = \"point\"\nbudget = 400\nalgos = [\"no-such-algo\", \"sac-oracle\"]\nseeds = [0]\n\
         [budget_per_algo]\nsac-oracle = 600\n[warm_start]\nsac-oracle = \"no-such-algo\"\n",
    );
    let run = trmrl(&[
        "compare",
        "--config",
        &file,
        "--out",
        broken.to_str().unwrap(),
        "--quiet",
        "--jobs",
        "2",
    ]);
    assert_eq!(run.status.code(), Some(2));
    let err = text(&run.stderr);
    assert!(
        err.contains("2 of 2 jobs failed") && err.contains("sac-oracle seed 0"),
        "{err}"
    );
    assert!(!broken.join("sac-oracle-s0").join("config.toml").exists());
}

/// A job whose training fails is reported, the others still run, and the call ends with a
/// line naming the failed job and its directory (no figure).
#[test]
fn a_failing_job_does_not_stop_the_others() {
    let tmp = tempfile::tempdir().unwrap();
    let file = write(
        &tmp.path().join("c.toml"),
        "env = \"point\"\npreset = \"cpu\"\nbudget = 300\nalgos = [\"no-such-algo\", \"trmrl\"]\n\
         seeds = [0]\nset = [\"grad_steps_per_iter=2\", \"meta.n_train=4\", \"meta.n_test=2\", \
         \"meta.initial_steps=20\", \"meta.eval_every=1\"]\n",
    );
    for jobs in ["1", "2"] {
        let out = tmp.path().join(format!("cmp{jobs}"));
        let run = trmrl(&[
            "compare",
            "--config",
            &file,
            "--out",
            out.to_str().unwrap(),
            "--quiet",
            "--jobs",
            jobs,
        ]);
        assert_eq!(run.status.code(), Some(2));
        let err = text(&run.stderr);
        let last = err.lines().last().unwrap();
        assert!(
            last.starts_with("error: job no-such-algo seed 0 failed")
                && last.contains("no-such-algo-s0")
                && last.contains("the other jobs ran"),
            "{err}"
        );
        assert!(
            out.join("trmrl-s0/summary.json").is_file(),
            "the other job ran"
        );
        assert!(!out.join("compare.png").exists());
        if jobs == "2" {
            // The failure is shown with the end of the job's log.
            assert!(out.join("no-such-algo-s0.log").is_file());
            assert!(
                err.contains("unknown meta-RL algorithm") || err.contains("no-such-algo"),
                "{err}"
            );
        }
    }
}

/// Two jobs at a time give the same numbers as one at a time (the clock column aside), with
/// each job's output in its log.
#[test]
fn parallel_jobs_give_the_same_numbers() {
    let tmp = tempfile::tempdir().unwrap();
    let file = write(
        &tmp.path().join("c.toml"),
        "env = \"point\"\npreset = \"cpu\"\nbudget = 400\nalgos = [\"trmrl\", \"pearl\"]\n\
         seeds = [0, 1]\nset = [\"grad_steps_per_iter=2\", \"meta.n_train=4\", \"meta.n_test=2\", \
         \"meta.initial_steps=20\", \"meta.eval_every=1\"]\n",
    );
    let numbers = |p: &Path| -> Vec<String> {
        std::fs::read_to_string(p)
            .unwrap()
            .lines()
            .map(|l| l.rsplit_once(',').map_or(l, |(a, _)| a).to_string())
            .collect()
    };
    let run = |jobs: &str| {
        let out = tmp.path().join(format!("cmp{jobs}"));
        let r = trmrl(&[
            "compare",
            "--config",
            &file,
            "--out",
            out.to_str().unwrap(),
            "--quiet",
            "--jobs",
            jobs,
        ]);
        assert!(r.status.success(), "{}", text(&r.stderr));
        out
    };
    let (one, two) = (run("1"), run("2"));
    for job in ["trmrl-s0", "trmrl-s1", "pearl-s0", "pearl-s1"] {
        assert_eq!(
            numbers(&one.join(job).join("progress.csv")),
            numbers(&two.join(job).join("progress.csv")),
            "{job}"
        );
        assert!(two.join(format!("{job}.log")).is_file(), "{job}.log");
    }
    assert!(two.join("compare.png").is_file());
}
