//! The `trmrl lqr` interfaces that scripts rely on.

use std::process::Command;

fn trmrl() -> Command {
    Command::new(env!("CARGO_BIN_EXE_trmrl"))
}

#[test]
fn dare_prints_p_gain_residual() {
    let dir = tempfile::tempdir().unwrap();
    let input = dir.path().join("p.json");
    // Scalar: a = 2, b = 1, q = r = 1, g = 0.9; p solves 0.9 p^2 + (1 - 0.9 - 3.6) p - 1 = 0.
    std::fs::write(
        &input,
        r#"{"a": [[2.0]], "b": [[1.0]], "q": [[1.0]], "r": [[1.0]], "gamma": 0.9}"#,
    )
    .unwrap();
    let out = trmrl()
        .args(["lqr", "dare", "--input"])
        .arg(&input)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let lin: f64 = 1.0 - 0.9 - 0.9 * 4.0;
    let p = (-lin + (lin * lin + 4.0 * 0.9).sqrt()) / (2.0 * 0.9);
    assert!((v["p"][0][0].as_f64().unwrap() - p).abs() < 1e-12);
    let k = -0.9 * p * 2.0 / (1.0 + 0.9 * p);
    assert!((v["gain"][0][0].as_f64().unwrap() - k).abs() < 1e-12);
    assert!(v["residual"].as_f64().unwrap() < 1e-12);
    assert_eq!(v.as_object().unwrap().len(), 3);
}

#[test]
fn bad_dare_input_is_one_line_and_exit_2() {
    let dir = tempfile::tempdir().unwrap();
    for (name, text, needle) in [
        (
            "shape",
            r#"{"a": [[1.0, 0.0]], "b": [[1.0]], "q": [[1.0]], "r": [[1.0]]}"#,
            "must be",
        ),
        (
            "r",
            r#"{"a": [[1.0]], "b": [[1.0]], "q": [[1.0]], "r": [[-1.0]]}"#,
            "positive definite",
        ),
        (
            "unstab",
            r#"{"a": [[2.0]], "b": [[0.0]], "q": [[1.0]], "r": [[1.0]], "gamma": 1.0}"#,
            "stabiliz",
        ),
        ("json", r#"{"a": [[1.0]], "b": "#, "not a DARE problem"),
        (
            "key",
            r#"{"a": [[1.0]], "b": [[1.0]], "q": [[1.0]], "r": [[1.0]], "gama": 0.9}"#,
            "not a DARE problem",
        ),
    ] {
        let input = dir.path().join(format!("{name}.json"));
        std::fs::write(&input, text).unwrap();
        let out = trmrl()
            .args(["lqr", "dare", "--input"])
            .arg(&input)
            .output()
            .unwrap();
        assert_eq!(out.status.code(), Some(2), "{name}");
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(err.trim_end().lines().count(), 1, "{name}: {err}");
        assert!(err.contains(needle), "{name}: {err}");
        assert!(out.stdout.is_empty());
    }
}

#[test]
fn run_writes_its_outputs_and_does_not_depend_on_threads() {
    let dir = tempfile::tempdir().unwrap();
    let mut csvs = vec![];
    for threads in ["1", "2"] {
        let out_dir = dir.path().join(format!("t{threads}"));
        let out = trmrl()
            .args([
                "lqr",
                "run",
                "--n",
                "5",
                "--m",
                "3",
                "--iters",
                "30",
                "--seeds",
                "3",
                "--rho",
                "1.2",
                "--threads",
                threads,
                "--out",
            ])
            .arg(&out_dir)
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        for f in [
            "metrics.csv",
            "summary.md",
            "config.toml",
            "value_error.png",
            "model_error.png",
        ] {
            assert!(out_dir.join(f).exists(), "{f} missing");
        }
        let csv = std::fs::read_to_string(out_dir.join("metrics.csv")).unwrap();
        assert!(csv.starts_with("method,seed,iter,value_error,model_error\n"));
        assert_eq!(csv.lines().count(), 1 + 2 * 3 * 31);
        assert!(
            csv.lines().any(|l| l.starts_with("tr-sgd,"))
                && csv.lines().any(|l| l.starts_with("ols-sgd,"))
        );
        csvs.push(csv);
    }
    assert_eq!(
        csvs[0], csvs[1],
        "same seeds, same numbers, whatever the thread count"
    );
}

#[test]
fn config_file_and_flags_combine_and_bad_keys_fail() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = dir.path().join("c.toml");
    std::fs::write(
        &cfg,
        "n = 4\nm = 2\niters = 5\nseeds = 2\ntarget_rho = 1.3\n",
    )
    .unwrap();
    let out_dir = dir.path().join("o");
    let out = trmrl()
        .args(["lqr", "run", "--iters", "7", "--config"])
        .arg(&cfg)
        .arg("--out")
        .arg(&out_dir)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let resolved = std::fs::read_to_string(out_dir.join("config.toml")).unwrap();
    assert!(
        resolved.contains("n = 4") && resolved.contains("iters = 7"),
        "{resolved}"
    );

    std::fs::write(&cfg, "n = 4\nstep = 3\n").unwrap();
    let out = trmrl()
        .args(["lqr", "run", "--config"])
        .arg(&cfg)
        .arg("--out")
        .arg(&out_dir)
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("step"));

    let out = trmrl()
        .args(["lqr", "run", "--gamma", "1.5", "--out"])
        .arg(&out_dir)
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("gamma"));
}
