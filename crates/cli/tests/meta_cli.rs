//! `trmrl train --algo trmrl|trmrl-ls|pearl|rl2|varibad|ppo|sac-multitask|sac-oracle`, `--resume` and
//! `trmrl eval` end to end on a
//! seconds-long point configuration: outputs, the progress header, resume equality after a
//! kill, and one-line errors.

use std::path::Path;
use std::process::{Command, Output};

fn trmrl(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_trmrl"))
        .args(args)
        .output()
        .expect("trmrl runs")
}

fn ok(out: &Output) {
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

/// A tiny point run: 4 training tasks, 2 test tasks, 2 gradient steps and one task (60
/// samples) per iteration, 6 iterations.
const TINY: [&str; 16] = [
    "--set",
    "meta.n_train=4",
    "--set",
    "meta.n_test=2",
    "--set",
    "meta.initial_steps=20",
    "--set",
    "meta.budget=400",
    "--set",
    "grad_steps_per_iter=2",
    "--set",
    "meta.eval_every=2",
    "--set",
    "meta.checkpoint_every=1",
    "--set",
    "meta.tasks_per_iter=1",
];

fn train(algo: &str, out: &Path, extra: &[&str]) -> Output {
    let mut args = vec![
        "train",
        "--algo",
        algo,
        "--env",
        "point",
        "--seed",
        "2",
        "--quiet",
        "--out",
        out.to_str().unwrap(),
    ];
    args.extend_from_slice(&TINY);
    args.extend_from_slice(extra);
    trmrl(&args)
}

/// Everything in progress.csv but the wall clock.
fn numbers(dir: &Path) -> Vec<String> {
    std::fs::read_to_string(dir.join("progress.csv"))
        .unwrap()
        .lines()
        .map(|l| l.rsplit_once(',').unwrap().0.to_string())
        .collect()
}

/// `--set warm_start=DIR` continues a sac-multitask run as the oracle (or task-blind again):
/// its progress goes on from the source's samples to the new budget, and it resumes from its
/// own checkpoint. A source of another seed, algorithm or a spent budget is refused.
#[test]
fn reference_agents_warm_start_from_a_task_blind_run() {
    let tmp = tempfile::tempdir().unwrap();
    let reference = |algo: &str, dir: &Path, seed: &str, extra: &[&str]| {
        let mut args = vec![
            "train", "--algo", algo, "--env", "point", "--seed", seed, "--quiet", "--out",
        ];
        args.push(dir.to_str().unwrap());
        args.extend_from_slice(&TINY[..8]);
        args.extend_from_slice(&TINY[10..]);
        args.extend_from_slice(&["--set", "updates_per_sample=0.05"]);
        args.extend_from_slice(extra);
        trmrl(&args)
    };
    let source = tmp.path().join("blind");
    ok(&reference("sac-multitask", &source, "1", &[]));
    let from = format!("warm_start={}", source.display());
    let oracle = tmp.path().join("oracle");
    let warm = [
        "--set",
        from.as_str(),
        "--set",
        "meta.budget=600",
        "--max-iterations",
        "1",
    ];
    ok(&reference("sac-oracle", &oracle, "1", &warm));
    let config = std::fs::read_to_string(oracle.join("config.toml")).unwrap();
    assert!(config.contains("warm_start = "), "{config}");
    let steps = |dir: &Path| -> Vec<u64> {
        std::fs::read_to_string(dir.join("progress.csv"))
            .unwrap()
            .lines()
            .skip(1)
            .map(|l| l.split(',').next().unwrap().parse().unwrap())
            .collect()
    };
    let last_source = *steps(&source).last().unwrap();
    assert!(steps(&oracle)[0] > last_source, "{:?}", steps(&oracle));
    // Task-blind again, from the same source.
    ok(&reference(
        "sac-multitask",
        &tmp.path().join("again"),
        "1",
        &["--set", from.as_str(), "--set", "meta.budget=600"],
    ));
    // A resumed warm start reads only its own checkpoint: the source may be gone.
    std::fs::rename(&source, tmp.path().join("moved")).unwrap();
    ok(&trmrl(&[
        "train",
        "--resume",
        oracle.to_str().unwrap(),
        "--quiet",
    ]));
    assert!(*steps(&oracle).last().unwrap() >= 600);
    std::fs::rename(tmp.path().join("moved"), &source).unwrap();
    for (algo, seed, budget, want) in [
        ("sac-oracle", "2", "600", "another `seed`"),
        ("sac-oracle", "1", "400", "meta.budget"),
    ] {
        let b = format!("meta.budget={budget}");
        let bad = tmp.path().join(format!("bad-{seed}-{budget}"));
        let out = reference(
            algo,
            &bad,
            seed,
            &["--set", from.as_str(), "--set", b.as_str()],
        );
        assert!(!out.status.success());
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains(want), "{err}");
        assert!(
            !bad.exists(),
            "a refused warm start leaves no run directory"
        );
    }
    let out = train(
        "trmrl",
        &tmp.path().join("bad-algo"),
        &["--set", from.as_str()],
    );
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("sac-multitask and sac-oracle only"), "{err}");
    let trmrl_dir = tmp.path().join("trmrl");
    ok(&train("trmrl", &trmrl_dir, &["--max-iterations", "1"]));
    let from_trmrl = format!("warm_start={}", trmrl_dir.display());
    let out = reference(
        "sac-oracle",
        &tmp.path().join("bad-trmrl"),
        "2",
        &["--set", from_trmrl.as_str()],
    );
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("warm-start from a sac-multitask run"), "{err}");
}

#[test]
fn each_algorithm_writes_its_run_directory() {
    let tmp = tempfile::tempdir().unwrap();
    for algo in ["trmrl", "trmrl-ls", "pearl"] {
        let dir = tmp.path().join(algo);
        ok(&train(algo, &dir, &[]));
        for f in [
            "config.toml",
            "progress.csv",
            "evals.csv",
            "checkpoint.bin",
            "curve.png",
            "summary.json",
        ] {
            assert!(dir.join(f).exists(), "{algo}: no {f}");
        }
        let progress = std::fs::read_to_string(dir.join("progress.csv")).unwrap();
        assert!(
            progress.starts_with(
                "env_steps,iteration,test_return_mean,test_return_std,train_return_mean,"
            ),
            "{progress}"
        );
        let config = std::fs::read_to_string(dir.join("config.toml")).unwrap();
        assert!(
            config.starts_with(&format!("algo = \"{algo}\"")),
            "{config}"
        );
        assert!(config.contains("n_train = 4"), "--set reached the config");
        let summary: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).unwrap())
                .unwrap();
        assert!(summary["env_steps"].as_u64().unwrap() >= 400);
        assert!(summary["final_test_return"].as_f64().unwrap().is_finite());
        // A second start in the same directory is refused.
        let again = train(algo, &dir, &[]);
        assert!(!again.status.success());
        assert!(String::from_utf8_lossy(&again.stderr).contains("--resume"));
    }
    // eval on the trained TRMRL run: per-task table, files, picture.
    let dir = tmp.path().join("trmrl");
    let out = trmrl(&["eval", dir.to_str().unwrap(), "--episodes", "2"]);
    ok(&out);
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(text.contains("test/1") && text.contains("random"), "{text}");
    for f in [
        "eval-test.csv",
        "eval-test.json",
        "eval-test-0.png",
        "eval-test-0.gif",
    ] {
        assert!(dir.join(f).exists(), "no {f}");
    }
    assert!(
        text.contains("last episode minus z = 0") && text.contains("of 2)"),
        "{text}"
    );
    // --against pairs the last episodes with another run's, task by task; it needs that run's
    // evaluation first, and says so.
    let pearl = tmp.path().join("pearl");
    let eval_against = |other: &Path| {
        trmrl(&[
            "eval",
            dir.to_str().unwrap(),
            "--episodes",
            "2",
            "--against",
            other.to_str().unwrap(),
        ])
    };
    let refused = eval_against(&pearl);
    assert!(!refused.status.success());
    let err = String::from_utf8_lossy(&refused.stderr);
    assert!(err.contains("run `trmrl eval"), "{err}");
    ok(&trmrl(&[
        "eval",
        pearl.to_str().unwrap(),
        "--episodes",
        "2",
    ]));
    let out = eval_against(&pearl);
    ok(&out);
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        text.contains("'s ") && text.contains("(higher on"),
        "{text}"
    );
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("eval-test.json")).unwrap())
            .unwrap();
    assert_eq!(json["against"][0]["last_minus_other"]["n"], 2);
    // The paired mean over all episodes, recomputed from both runs' files.
    let episode_means = |run: &Path| {
        let mut sums = std::collections::BTreeMap::<String, f64>::new();
        let mut rows = csv::Reader::from_path(run.join("eval-test.csv")).unwrap();
        for row in rows.records() {
            let row = row.unwrap();
            if &row[1] == "adapted" {
                *sums.entry(row[0].to_string()).or_default() +=
                    row[3].parse::<f64>().unwrap() / 2.0;
            }
        }
        sums
    };
    // The point robot has no measures: the file keeps its four columns.
    let header = std::fs::read_to_string(dir.join("eval-test.csv")).unwrap();
    assert!(header.starts_with("task,mode,episode,return\n"), "{header}");
    let (ours, theirs) = (episode_means(&dir), episode_means(&pearl));
    assert_eq!(ours.len(), 2);
    let expected = ours.iter().map(|(t, m)| m - theirs[t]).sum::<f64>() / 2.0;
    let got = json["against"][0]["mean_minus_other"]["mean"]
        .as_f64()
        .unwrap();
    assert!((got - expected).abs() < 1e-9, "{got} vs {expected}");
    // More episodes than the other run was evaluated with: refused, before the evaluation.
    let more = trmrl(&[
        "eval",
        dir.to_str().unwrap(),
        "--episodes",
        "3",
        "--against",
        pearl.to_str().unwrap(),
    ]);
    assert!(!more.status.success());
    let err = String::from_utf8_lossy(&more.stderr);
    assert!(err.contains("lacks adapted episode 2"), "{err}");
    // contrast: actions tried again from the same states; TRMRL has a model and a critic to
    // score, PEARL a critic only.
    for (run, model) in [(&dir, true), (&pearl, false)] {
        let out = trmrl(&[
            "contrast",
            run.to_str().unwrap(),
            "--episodes",
            "2",
            "--states",
            "4",
            "--actions",
            "3",
        ]);
        ok(&out);
        let text = String::from_utf8_lossy(&out.stdout);
        assert!(
            text.contains("critic Q") && text.contains("uniform actions"),
            "{text}"
        );
        let json: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(run.join("contrast-test.json")).unwrap())
                .unwrap();
        for source in ["policy", "uniform"] {
            let r = &json[source];
            assert_eq!(r["tasks"], 2);
            assert_eq!(r["config"]["actions"], 3);
            let share = r["critic"]["share"].as_f64().unwrap();
            assert!(share > 0.0 && share <= 1.0 + 1e-9, "{r}");
            assert!(r["critic"]["corr_se"].as_f64().unwrap() >= 0.0, "{r}");
            assert_eq!(r["model_value"].is_object(), model, "{r}");
        }
    }
    // At the states of another agent's episodes, recorded in the report.
    let out = trmrl(&[
        "contrast",
        dir.to_str().unwrap(),
        "--episodes",
        "2",
        "--states",
        "4",
        "--states-from",
        pearl.to_str().unwrap(),
    ]);
    ok(&out);
    assert!(String::from_utf8_lossy(&out.stdout).contains("driven by"));
    let json: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(dir.join("contrast-test-at-pearl.json")).unwrap(),
    )
    .unwrap();
    assert!(
        json["uniform"]["config"]["states_from"]
            .as_str()
            .unwrap()
            .ends_with("pearl")
    );
    let refused = trmrl(&["contrast", dir.to_str().unwrap(), "--actions", "1"]);
    assert!(!refused.status.success());
    let err = String::from_utf8_lossy(&refused.stderr);
    assert!(err.contains("2 actions per state"), "{err}");
    // crossed: the last episode again with the other task's posterior; its matched episodes
    // are eval's adapted last ones (the same seed), and one episode per task is refused.
    let out = trmrl(&[
        "crossed",
        dir.to_str().unwrap(),
        "--episodes",
        "2",
        "--shifts",
        "1",
    ]);
    ok(&out);
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(text.contains("matched minus crossed"), "{text}");
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("crossed-test.json")).unwrap())
            .unwrap();
    let report = &json["report"];
    assert_eq!(report["shifts"], serde_json::json!([1]));
    assert_eq!(json["params"].as_array().unwrap().len(), 2);
    assert_eq!(json["param_names"], serde_json::json!(["goal_angle"]));
    let eval_csv = std::fs::read_to_string(dir.join("eval-test.csv")).unwrap();
    for (i, task) in ["test/0", "test/1"].iter().enumerate() {
        let row = format!("{task},adapted,1,");
        let line = eval_csv.lines().find(|l| l.starts_with(&row)).unwrap();
        let last: f64 = line[row.len()..].parse().unwrap();
        // serde_json's default parser may miss the last bit of a float.
        let matched = report["matched"][i].as_f64().unwrap();
        assert!((matched - last).abs() < 1e-9, "{task}: {matched} vs {last}");
    }
    assert!(dir.join("crossed-test.csv").exists());
    let refused = trmrl(&["crossed", dir.to_str().unwrap(), "--episodes", "1"]);
    assert!(!refused.status.success());
    let err = String::from_utf8_lossy(&refused.stderr);
    assert!(err.contains("at least 2 episodes"), "{err}");
}

/// Stopped after two iterations (a kill right after a checkpoint, plus a row the checkpoint
/// never saw), then resumed: the same numbers as a run that never stopped.
#[test]
fn resume_after_a_kill_gives_the_same_progress() {
    let tmp = tempfile::tempdir().unwrap();
    let (whole, parts) = (tmp.path().join("whole"), tmp.path().join("parts"));
    ok(&train("trmrl", &whole, &[]));
    ok(&train("trmrl", &parts, &["--max-iterations", "2"]));
    assert!(!parts.join("summary.json").exists());
    use std::io::Write;
    let mut f = std::fs::OpenOptions::new()
        .append(true)
        .open(parts.join("progress.csv"))
        .unwrap();
    writeln!(f, "999,3,1,1,1,1,1,1,1,1,1,1,1").unwrap();
    drop(f);
    ok(&trmrl(&[
        "train",
        "--resume",
        parts.to_str().unwrap(),
        "--quiet",
    ]));
    assert_eq!(numbers(&whole), numbers(&parts));
    assert!(numbers(&whole).len() > 3);
}

/// A finished run continued to a larger budget (`--resume --extend-to`) goes on as a run
/// started with that budget: the same samples, iterations and training returns at every
/// row, and the same last row (only the old budget's closing evaluation may be extra).
#[test]
fn a_finished_run_extended_to_a_larger_budget_matches_one_started_with_it() {
    let tmp = tempfile::tempdir().unwrap();
    let (whole, short) = (tmp.path().join("whole"), tmp.path().join("short"));
    ok(&train("trmrl", &whole, &[]));
    ok(&train("trmrl", &short, &["--set", "meta.budget=200"]));
    assert!(short.join("summary.json").exists());
    let s = short.to_str().unwrap();
    let low = trmrl(&["train", "--resume", s, "--extend-to", "100", "--quiet"]);
    assert_eq!(low.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&low.stderr).contains("can only be raised"));
    ok(&trmrl(&[
        "train",
        "--resume",
        s,
        "--extend-to",
        "400",
        "--quiet",
    ]));
    assert!(short.join("summary.json").exists());
    let config = std::fs::read_to_string(short.join("config.toml")).unwrap();
    assert!(config.contains("budget = 400"), "{config}");
    let (a, b) = (numbers(&whole), numbers(&short));
    assert_eq!(a.len(), b.len());
    let cols = |row: &str| -> Vec<String> {
        let f: Vec<&str> = row.split(',').collect();
        [0, 1, 4].iter().map(|&i| f[i].to_string()).collect()
    };
    for (x, y) in a.iter().zip(&b) {
        assert_eq!(cols(x), cols(y));
    }
    assert_eq!(a.last(), b.last());
}

#[test]
fn bad_meta_settings_are_one_line_errors() {
    let tmp = tempfile::tempdir().unwrap();
    for (extra, needle) in [
        (vec!["--set", "meta.prior_steps=7"], "meta.prior_steps"),
        (vec!["--set", "no_such_key=1"], "no_such_key"),
        (vec!["--preset", "huge"], "unknown preset"),
        (vec!["--set", "meta_batch"], "key=value"),
        (vec!["--device", "tpu"], "unknown device 'tpu'"),
        (vec!["--set", "family.preset=wide"], "only for the walker"),
        #[cfg(not(feature = "cuda"))]
        (vec!["--device", "cuda"], "--features cuda"),
    ] {
        let out = train("trmrl", &tmp.path().join("x"), &extra);
        assert_eq!(out.status.code(), Some(2));
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(err.trim().lines().count(), 1, "{err}");
        assert!(err.contains(needle), "{needle}: {err}");
    }
    let out = train("pearl", &tmp.path().join("y"), &["--model-loss", "ls"]);
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("use it with --algo trmrl (not pearl)"),
        "{err}"
    );
}

/// The reference agents run on the same protocol and write the same run directory; the
/// meta-RL agents' progress files carry the diagnostics columns (the model's only for
/// TRMRL), and a run whose columns differ from this version's is not resumed.
#[test]
fn reference_agents_and_diagnostics_columns() {
    let tmp = tempfile::tempdir().unwrap();
    let header = |dir: &Path| {
        std::fs::read_to_string(dir.join("progress.csv"))
            .unwrap()
            .lines()
            .next()
            .unwrap()
            .to_string()
    };
    for algo in ["sac-multitask", "sac-oracle"] {
        let dir = tmp.path().join(algo);
        let mut args = vec![
            "train",
            "--algo",
            algo,
            "--env",
            "point",
            "--seed",
            "1",
            "--quiet",
            "--out",
            dir.to_str().unwrap(),
        ];
        // TINY without grad_steps_per_iter (the reference agents count updates per sample).
        args.extend_from_slice(&TINY[..8]);
        args.extend_from_slice(&TINY[10..]);
        args.extend_from_slice(&["--set", "updates_per_sample=0.05"]);
        ok(&trmrl(&args));
        let config = std::fs::read_to_string(dir.join("config.toml")).unwrap();
        assert!(
            config.starts_with(&format!("algo = \"{algo}\"")),
            "{config}"
        );
        assert_eq!(config.contains("oracle = true"), algo == "sac-oracle");
        assert!(
            header(&dir).ends_with("grad_steps,q_loss,policy_loss,alpha,entropy,wall_s"),
            "{}",
            header(&dir)
        );
        let summary: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).unwrap())
                .unwrap();
        assert!(summary["final_test_return"].as_f64().unwrap().is_finite());
        // eval acts on the observations the agent was trained on (the oracle's carry the task).
        let out = trmrl(&["eval", dir.to_str().unwrap(), "--episodes", "2"]);
        ok(&out);
        assert!(String::from_utf8_lossy(&out.stdout).contains("random"));
        // The oracle's inputs can be scaled at evaluation (0: every task as the mean task),
        // into files of their own; for the task-blind agent the option is an error.
        let out = trmrl(&[
            "eval",
            dir.to_str().unwrap(),
            "--episodes",
            "2",
            "--oracle-scale",
            "0",
        ]);
        if algo == "sac-oracle" {
            ok(&out);
            assert!(dir.join("eval-test-oracle-scale0.csv").exists());
            assert!(dir.join("eval-test.csv").exists());
        } else {
            assert!(!out.status.success());
            let err = String::from_utf8_lossy(&out.stderr);
            assert!(err.contains("sac-oracle runs only"), "{err}");
        }
        // Their critic is scored too (no model).
        ok(&trmrl(&[
            "contrast",
            dir.to_str().unwrap(),
            "--episodes",
            "2",
            "--states",
            "4",
        ]));
        let json: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(dir.join("contrast-test.json")).unwrap())
                .unwrap();
        let share = json["uniform"]["critic"]["share"].as_f64().unwrap();
        assert!(share > 0.0 && share <= 1.0 + 1e-9, "{json}");
        assert!(json["uniform"]["model_value"].is_null());
        // No latent to cross.
        let refused = trmrl(&["crossed", dir.to_str().unwrap()]);
        assert!(!refused.status.success());
        let err = String::from_utf8_lossy(&refused.stderr);
        assert!(err.contains("a latent it infers"), "{err}");
        // Specialists start from the task-blind policy only.
        let specialists = |extra: &[&str]| {
            let mut args = vec![
                "specialists",
                dir.to_str().unwrap(),
                "--max-tasks",
                "2",
                "--steps",
                "60",
                "--warmup",
                "20",
                "--episodes",
                "1",
            ];
            args.extend_from_slice(extra);
            trmrl(&args)
        };
        let out = specialists(&[]);
        if algo == "sac-multitask" {
            ok(&out);
            let text = String::from_utf8_lossy(&out.stdout);
            assert!(text.contains("own specialist minus the others'"), "{text}");
            let json: serde_json::Value = serde_json::from_str(
                &std::fs::read_to_string(dir.join("specialists-test.json")).unwrap(),
            )
            .unwrap();
            let m = json["report"]["matrix"].as_array().unwrap();
            assert_eq!(m.len(), 2);
            assert_eq!(
                json["report"]["tuning_returns"][0]
                    .as_array()
                    .unwrap()
                    .len(),
                3
            );
            // Prefilled from the run's own replay, into a file of its own.
            ok(&specialists(&["--prefill", "50"]));
            let json: serde_json::Value = serde_json::from_str(
                &std::fs::read_to_string(dir.join("specialists-test-prefill50.json")).unwrap(),
            )
            .unwrap();
            assert_eq!(json["report"]["config"]["prefill"], 50);
            let refused = trmrl(&["specialists", dir.to_str().unwrap(), "--offset", "2"]);
            assert!(!refused.status.success());
            let err = String::from_utf8_lossy(&refused.stderr);
            assert!(err.contains("skips all 2 test tasks"), "{err}");
        } else {
            assert!(!out.status.success());
            let err = String::from_utf8_lossy(&out.stderr);
            assert!(err.contains("give a sac-multitask run"), "{err}");
        }
    }
    let trmrl_dir = tmp.path().join("trmrl");
    ok(&train("trmrl", &trmrl_dir, &["--max-iterations", "2"]));
    assert!(
        header(&trmrl_dir)
            .contains(",alpha,model_state_rel,model_reward_rel,model_value_rel,kl_test,r2_goal,"),
        "{}",
        header(&trmrl_dir)
    );
    let pearl_dir = tmp.path().join("pearl");
    // Ten test tasks: enough for the leave-one-out regression of the posterior (latent 5).
    ok(&train("pearl", &pearl_dir, &["--set", "meta.n_test=10"]));
    assert!(header(&pearl_dir).contains(",alpha,kl_test,r2_goal,wall_s"));
    assert!(pearl_dir.join("diagnostics.png").exists());
    // The KL after adaptation is a non-negative number in every evaluation row.
    let rows = std::fs::read_to_string(pearl_dir.join("progress.csv")).unwrap();
    let cols: Vec<&str> = rows.lines().next().unwrap().split(',').collect();
    let (test, kl) = (
        cols.iter().position(|c| *c == "test_return_mean").unwrap(),
        cols.iter().position(|c| *c == "kl_test").unwrap(),
    );
    let mut evals = 0;
    for line in rows.lines().skip(1) {
        let cells: Vec<&str> = line.split(',').collect();
        if !cells[test].is_empty() {
            let v: f64 = cells[kl].parse().unwrap();
            assert!(v >= 0.0 && v.is_finite(), "{line}");
            let r2: f64 = cells[kl + 1].parse().unwrap();
            assert!(r2.is_finite() && r2 <= 1.0, "{line}");
            evals += 1;
        }
    }
    assert!(evals >= 2);
    // A progress file of other columns (an older version's) is refused on resume.
    let progress = trmrl_dir.join("progress.csv");
    let text = std::fs::read_to_string(&progress).unwrap();
    std::fs::write(&progress, text.replacen(",r2_goal", "", 1)).unwrap();
    let out = trmrl(&["train", "--resume", trmrl_dir.to_str().unwrap(), "--quiet"]);
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("other columns"), "{err}");
    // An oracle setting that contradicts the algorithm is refused.
    let out = trmrl(&[
        "train",
        "--algo",
        "sac-multitask",
        "--env",
        "point",
        "--set",
        "oracle=true",
        "--out",
        tmp.path().join("bad").to_str().unwrap(),
    ]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("contradicts oracle"));
}

/// `--algo trmrl --model-loss ls` is the least-squares ablation, `--algo trmrl-ls`.
#[test]
fn model_loss_flag_selects_the_ablation() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("ls");
    ok(&train(
        "trmrl",
        &dir,
        &["--model-loss", "ls", "--max-iterations", "1"],
    ));
    let config = std::fs::read_to_string(dir.join("config.toml")).unwrap();
    assert!(config.starts_with("algo = \"trmrl-ls\""), "{config}");
    assert!(config.contains("model_loss = \"ls\""), "{config}");
}

/// RL^2, VariBAD and memoryless PPO end to end: run directory, resume equality, `eval` against the
/// memory-reset ablation, and a second start refused before the first checkpoint exists.
#[test]
fn recurrent_agents_train_resume_and_eval() {
    let tmp = tempfile::tempdir().unwrap();
    let small = |algo: &'static str, dir: &Path, extra: &[&str]| {
        let mut args = vec![
            "train",
            "--algo",
            algo,
            "--env",
            "point",
            "--seed",
            "1",
            "--quiet",
            "--out",
            dir.to_str().unwrap(),
            "--set",
            "meta.n_train=4",
            "--set",
            "meta.n_test=2",
            "--set",
            "ppo.envs=2",
            "--set",
            "ppo.hidden=[16]",
            // One 60-step trial per environment per iteration: 120 samples.
            "--set",
            "meta.budget=600",
            "--set",
            "meta.eval_every=2",
            "--set",
            "meta.checkpoint_every=1",
        ];
        if algo == "rl2" {
            args.extend_from_slice(&["--set", "gru=8"]);
        }
        if algo == "varibad" {
            for kv in [
                "latent=2",
                "encoder_gru=8",
                "reward_decoder=[8]",
                "vae_batch_trials=2",
                "elbo_samples=4",
                "decode_samples=4",
                "precollect=0",
            ] {
                args.extend_from_slice(&["--set", kv]);
            }
        }
        args.extend_from_slice(extra);
        trmrl(&args)
    };
    for algo in ["rl2", "ppo", "varibad"] {
        let (whole, parts) = (
            tmp.path().join(algo),
            tmp.path().join(format!("{algo}-parts")),
        );
        ok(&small(algo, &whole, &[]));
        ok(&small(algo, &parts, &["--max-iterations", "2"]));
        ok(&trmrl(&[
            "train",
            "--resume",
            parts.to_str().unwrap(),
            "--quiet",
        ]));
        assert_eq!(numbers(&whole), numbers(&parts), "{algo}");
        let header = numbers(&whole)[0].clone();
        let last = if algo == "varibad" {
            "grad_norm,vae_state,vae_reward,vae_kl"
        } else {
            "approx_kl,clip_fraction,grad_norm"
        };
        assert!(header.ends_with(last), "{header}");
        let out = trmrl(&["eval", whole.to_str().unwrap()]);
        ok(&out);
        let text = String::from_utf8_lossy(&out.stdout);
        assert!(text.contains("test/1") && text.contains("random"), "{text}");
        assert!(whole.join("eval-test.csv").exists());
        // The recurrent agents' test trial is drawn as the others' episodes are.
        assert!(text.contains("drew test/0"), "{text}");
        for f in ["eval-test-0.png", "eval-test-0.gif"] {
            assert!(whole.join(f).exists(), "{algo}: {f}");
        }
    }
    // A directory with a run that has no checkpoint yet is not overwritten.
    let young = tmp.path().join("young");
    std::fs::create_dir_all(&young).unwrap();
    std::fs::write(young.join("progress.csv"), "env_steps\n").unwrap();
    let out = small("rl2", &young, &[]);
    assert!(!out.status.success());
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("no checkpoint yet"),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert_eq!(
        std::fs::read_to_string(young.join("progress.csv")).unwrap(),
        "env_steps\n"
    );
}

/// A `sac-oracle` walker run of a few hundred samples on two training tasks (a test adds its
/// test tasks, budget and output folder).
const TINY_WALKER_ORACLE: [&str; 20] = [
    "train",
    "--algo",
    "sac-oracle",
    "--env",
    "walker",
    "--seed",
    "0",
    "--quiet",
    "--set",
    "meta.n_train=2",
    "--set",
    "meta.tasks_per_iter=1",
    "--set",
    "meta.prior_steps=200",
    "--set",
    "meta.posterior_steps=0",
    "--set",
    "meta.eval_episodes=1",
    "--set",
    "updates_per_sample=0.01",
];

/// A walker run with the `wide` task distribution keeps its `[family]` table in
/// `config.toml`, resumes from it, and bad walker settings are one-line errors.
#[test]
fn walker_family_settings_travel_with_the_run() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("wide");
    let d = dir.to_str().unwrap();
    let mut base = TINY_WALKER_ORACLE.to_vec();
    base.extend_from_slice(&["--set", "meta.n_test=1", "--set", "meta.budget=800"]);
    let mut args = base.clone();
    args.extend_from_slice(&[
        "--set",
        "family.preset=wide",
        "--out",
        d,
        "--max-iterations",
        "1",
    ]);
    ok(&trmrl(&args));
    let config = std::fs::read_to_string(dir.join("config.toml")).unwrap();
    // Written out in full, so that the run keeps its tasks if a preset's ranges change.
    assert!(config.contains("[family]\n"), "{config}");
    assert!(config.contains("preset = \"wide\""), "{config}");
    assert!(config.contains("slope_range = [-0.4, 0.4]"), "{config}");
    ok(&trmrl(&["train", "--resume", d, "--quiet"]));
    assert!(dir.join("summary.json").exists());
    for (set, needle) in [
        ("family.slope_range=[0.5,-0.5]", "not an interval"),
        ("family.preset=steep", "unknown walker preset 'steep'"),
        ("family.n_train=3", "meta.n_train"),
        ("family.slopes=1", "slopes"),
        ("family=3", "family must be a table"),
    ] {
        let mut args = base.to_vec();
        let out = tmp.path().join("bad");
        args.extend_from_slice(&["--set", set, "--out", out.to_str().unwrap()]);
        let run = trmrl(&args);
        assert_eq!(run.status.code(), Some(2), "{set}");
        let err = String::from_utf8_lossy(&run.stderr);
        assert_eq!(err.trim().lines().count(), 1, "{set}: {err}");
        assert!(err.contains(needle), "{set}: {err}");
    }
}

/// On the `speed` family, `trmrl eval` writes each episode's mean speed along the floor beside
/// its return and says how closely the speeds follow the tasks' targets; the numbers of the
/// JSON summary agree with the CSV's.
#[test]
fn eval_measures_the_walkers_speed_against_its_target() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("speed");
    let d = dir.to_str().unwrap();
    let mut args = TINY_WALKER_ORACLE.to_vec();
    args.extend_from_slice(&[
        "--set",
        "family.preset=speed",
        "--set",
        "meta.n_test=4",
        "--set",
        "meta.budget=600",
        "--out",
        d,
    ]);
    ok(&trmrl(&args));
    let out = trmrl(&["eval", d, "--episodes", "2"]);
    ok(&out);
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(text.contains("speed, mean over tasks: adapted "), "{text}");
    assert!(
        text.contains("speed against each task's target_speed (U[0.25,1.75] m/s)"),
        "{text}"
    );
    let mut rows = csv::Reader::from_path(dir.join("eval-test.csv")).unwrap();
    assert_eq!(
        rows.headers().unwrap().iter().collect::<Vec<_>>(),
        ["task", "mode", "episode", "return", "speed"]
    );
    let mut last = Vec::new();
    for row in rows.records() {
        let row = row.unwrap();
        let speed: f64 = row[4].parse().unwrap();
        assert!(speed.is_finite() && speed.abs() < 10.0, "{row:?}");
        if &row[1] == "adapted" && &row[2] == "1" {
            last.push(speed);
        }
    }
    assert_eq!(last.len(), 4);
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("eval-test.json")).unwrap())
            .unwrap();
    let speed = &json["measures"]["speed"];
    let targets: Vec<f64> = speed["targets"]
        .as_array()
        .unwrap()
        .iter()
        .map(|t| t.as_f64().unwrap())
        .collect();
    assert_eq!(targets.len(), 4);
    assert!(
        targets.iter().all(|t| (0.25..=1.75).contains(t)),
        "{targets:?}"
    );
    let got = &speed["adapted"]["tracking"][1];
    let miss = last
        .iter()
        .zip(&targets)
        .map(|(x, t)| (x - t).abs())
        .sum::<f64>()
        / 4.0;
    assert!(
        (got["miss"].as_f64().unwrap() - miss).abs() < 1e-9,
        "{got} vs {miss}"
    );
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    let (mx, mt) = (mean(&last), mean(&targets));
    let cov: f64 = last
        .iter()
        .zip(&targets)
        .map(|(x, t)| (x - mx) * (t - mt))
        .sum();
    let var: f64 = targets.iter().map(|t| (t - mt) * (t - mt)).sum();
    assert!(
        (got["slope"].as_f64().unwrap() - cov / var).abs() < 1e-9,
        "{got}"
    );
    let means = &speed["adapted"]["mean_per_episode"];
    assert!(
        (means[1].as_f64().unwrap() - mean(&last)).abs() < 1e-9,
        "{means}"
    );
    assert_eq!(
        speed["zero_latent"]["tracking"].as_array().unwrap().len(),
        1
    );
    // Another run's five-column file serves `--against`: the oracle with its inputs zeroed
    // against itself with them.
    let out = trmrl(&[
        "eval",
        d,
        "--episodes",
        "2",
        "--oracle-scale",
        "0",
        "--against",
        d,
    ]);
    ok(&out);
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(text.contains("mean of 2 episodes minus theirs"), "{text}");
}
