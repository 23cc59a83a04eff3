//! `trmrl env info` and `trmrl env rollout` end to end: files, CSV layout, determinism and
//! one-line errors.

use std::process::Command;

fn trmrl(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_trmrl"))
        .args(args)
        .output()
        .expect("trmrl runs")
}

#[test]
fn walker_rollout_writes_csv_and_pictures() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("r");
    let out_s = out.to_str().unwrap();
    let args = [
        "env", "rollout", "--env", "walker", "--task", "2", "--policy", "random", "--steps", "30",
        "--seed", "5", "--frames", "4", "--out", out_s,
    ];
    let run = trmrl(&args);
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    let csv = std::fs::read_to_string(out.join("rollout.csv")).unwrap();
    let mut lines = csv.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    assert_eq!(header.len(), 2 + 24 + 6);
    assert_eq!(&header[..3], &["step", "reward", "obs0"]);
    assert_eq!(header[25], "obs23");
    assert_eq!(header[31], "act5");
    let rows: Vec<&str> = lines.collect();
    assert_eq!(rows.len(), 30);
    for row in &rows {
        let r: f64 = row.split(',').nth(1).unwrap().parse().unwrap();
        assert!((0.0..=1.0).contains(&r));
    }
    for f in ["rollout.png", "rollout.gif", "task.json"] {
        assert!(out.join(f).is_file(), "{f} missing");
    }
    let meta: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("task.json")).unwrap()).unwrap();
    assert_eq!(meta["task"], "train/2");
    assert_eq!(meta["params"].as_object().unwrap().len(), 37);

    // Same seed, same numbers.
    let again = dir.path().join("r2");
    let mut args2 = args;
    args2[args2.len() - 1] = again.to_str().unwrap();
    assert!(trmrl(&args2).status.success());
    assert_eq!(
        csv,
        std::fs::read_to_string(again.join("rollout.csv")).unwrap()
    );
}

#[test]
fn info_lists_dimensions_and_distributions() {
    let run = trmrl(&[
        "env", "info", "--env", "walker", "--only", "slope", "--show", "2",
    ]);
    assert!(run.status.success());
    let text = String::from_utf8(run.stdout).unwrap();
    assert!(text.contains("observation 24"));
    assert!(text.contains("U[-0.2,0.2] rad"));
    assert!(
        text.contains("(fixed)"),
        "other kinds are fixed with --only slope"
    );
    assert!(text.contains("train/1:"));
    let run = trmrl(&[
        "env",
        "info",
        "--env",
        "walker",
        "--walker-preset",
        "wide",
        "--only",
        "slope",
    ]);
    assert!(run.status.success());
    let text = String::from_utf8(run.stdout).unwrap();
    assert!(text.contains("U[-0.4,0.4] rad"), "{text}");
    let run = trmrl(&["env", "info", "--env", "pendulum"]);
    assert!(
        String::from_utf8(run.stdout)
            .unwrap()
            .contains("1.3^U[-2,2] kg")
    );
}

#[test]
fn bad_input_is_one_line_and_nonzero() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().to_str().unwrap();
    for args in [
        vec![
            "env", "rollout", "--env", "walker", "--task", "test/99", "--out", out,
        ],
        vec!["env", "rollout", "--env", "hopper", "--out", out],
        vec!["env", "info", "--env", "walker", "--fixed", "mass"],
        vec!["env", "info", "--env", "point", "--only", "slope"],
        vec!["env", "info", "--env", "walker", "--walker-preset", "steep"],
    ] {
        let run = trmrl(&args);
        assert!(!run.status.success(), "{args:?} should fail");
        let err = String::from_utf8(run.stderr).unwrap();
        assert_eq!(err.trim_end().lines().count(), 1, "{args:?}: {err}");
        assert!(err.starts_with("error: "), "{err}");
    }
}
