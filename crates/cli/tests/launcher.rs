//! `trmrl` without MuJoCo: the LQR part works, the rest says how to install it.

use std::process::Command;

/// A copy of the `trmrl` launcher in a folder where the rpath to `.deps/`
/// leads nowhere, as on a machine where MuJoCo was never installed. Three levels
/// deep, so that both folders the launcher probes (`../../.deps` and
/// `../../../.deps`) lie inside the temporary folder: two levels would probe
/// `/tmp/.deps`, which a fresh clone checked out in `/tmp` may well have.
fn stranded_launcher(dir: &std::path::Path) -> std::path::PathBuf {
    let nested = dir.join("a/b/c");
    std::fs::create_dir_all(&nested).unwrap();
    let exe = nested.join("trmrl");
    std::fs::copy(env!("CARGO_BIN_EXE_trmrl"), &exe).unwrap();
    exe
}

#[test]
fn without_mujoco_lqr_works_and_env_names_the_fix() {
    let dir = tempfile::tempdir().unwrap();
    let exe = stranded_launcher(dir.path());
    let problem = dir.path().join("p.json");
    std::fs::write(
        &problem,
        r#"{"a": [[1.1]], "b": [[1.0]], "q": [[1.0]], "r": [[1.0]]}"#,
    )
    .unwrap();
    let out = Command::new(&exe)
        .env_remove("LD_LIBRARY_PATH")
        .args(["lqr", "dare", "--input"])
        .arg(&problem)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(String::from_utf8_lossy(&out.stdout).contains("\"gain\""));

    for cmd in [["env", "info"], ["train", "--help"]] {
        let out = Command::new(&exe)
            .env_remove("LD_LIBRARY_PATH")
            .args(cmd)
            .output()
            .unwrap();
        assert_eq!(out.status.code(), Some(2), "{cmd:?}");
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(err.trim_end().lines().count(), 1, "{err}");
        assert!(
            err.contains("scripts/setup-mujoco.sh") && err.contains("libmujoco.so.3.17.0"),
            "{err}"
        );
    }
    let out = Command::new(&exe)
        .env_remove("LD_LIBRARY_PATH")
        .arg("--help")
        .output()
        .unwrap();
    assert!(out.status.success());
    assert!(String::from_utf8_lossy(&out.stdout).contains("setup-mujoco.sh"));
}

#[test]
fn with_mujoco_the_launcher_hands_over_to_the_full_binary() {
    // In the build folder the rpath finds .deps/ (scripts/test.sh installs it).
    let out = Command::new(env!("CARGO_BIN_EXE_trmrl"))
        .arg("--help")
        .output()
        .unwrap();
    assert!(out.status.success());
    let help = String::from_utf8_lossy(&out.stdout);
    assert!(
        help.contains("env") && help.contains("train") && help.contains("lqr"),
        "{help}"
    );
}
