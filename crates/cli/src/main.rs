//! The `trmrl` command line.
//!
//! This binary links neither MuJoCo nor burn. It runs `trmrl lqr ...` itself
//! and hands every other subcommand to `trmrl-full` (built next to it from
//! `src/bin/trmrl-full.rs`), which links the MuJoCo library dynamically. The
//! split exists for one reason: a program linked against a missing shared
//! library dies in the system loader before `main`, with a message that does
//! not say how to fix it. Here we look for the library first and, when it is
//! missing, say so in one line with the command that installs it; and the LQR
//! part works on a machine without MuJoCo at all.
//!
//! Errors are printed as one line on stderr with exit code 2.

mod cmd_lqr;
mod plot;
mod report;

use clap::{CommandFactory, Parser, Subcommand};
use std::ffi::OsString;
use std::path::{Path, PathBuf};

/// The subcommands this binary runs in-process.
#[derive(Parser)]
#[command(
    name = "trmrl",
    version,
    about = "Task-relevant model learning: online LQR and meta-RL"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Online LQR: Riccati solver, TR-SGD vs OLS-SGD experiment, step-size sweep.
    Lqr(cmd_lqr::LqrArgs),
}

/// The library file `mujoco-rs` 7.0 links against.
const MUJOCO_LIB: &str = "libmujoco.so.3.17.0";
const SETUP: &str = "scripts/setup-mujoco.sh";

/// Folders the dynamic loader would search for [`MUJOCO_LIB`]: the rpath that
/// `.cargo/config.toml` gives our binaries (relative to the executable),
/// `LD_LIBRARY_PATH`, and the usual system folders.
fn library_dirs(exe_dir: &Path) -> Vec<PathBuf> {
    let mut dirs = vec![
        exe_dir.join("../../.deps/mujoco-3.17.0/lib"),
        exe_dir.join("../../../.deps/mujoco-3.17.0/lib"),
    ];
    if let Some(paths) = std::env::var_os("LD_LIBRARY_PATH") {
        dirs.extend(std::env::split_paths(&paths).filter(|p| !p.as_os_str().is_empty()));
    }
    for sys in [
        "/usr/local/lib",
        "/usr/lib",
        "/usr/lib/x86_64-linux-gnu",
        "/usr/lib/aarch64-linux-gnu",
        "/lib",
    ] {
        dirs.push(PathBuf::from(sys));
    }
    dirs
}

fn find_mujoco(exe_dir: &Path) -> Option<PathBuf> {
    library_dirs(exe_dir)
        .into_iter()
        .map(|d| d.join(MUJOCO_LIB))
        .find(|p| p.is_file())
}

/// Replace this process by `trmrl-full` with the same arguments.
fn hand_over(exe_dir: &Path, args: &[OsString]) -> anyhow::Error {
    let full = exe_dir.join("trmrl-full");
    if !full.is_file() {
        return anyhow::anyhow!(
            "{} is missing (it runs every subcommand but `lqr`): build it with `cargo build -p trmrl-cli`",
            full.display()
        );
    }
    #[cfg(unix)]
    {
        use std::os::unix::process::CommandExt;
        let err = std::process::Command::new(&full).args(args).exec();
        anyhow::anyhow!("cannot start {}: {err}", full.display())
    }
    #[cfg(not(unix))]
    {
        match std::process::Command::new(&full).args(args).status() {
            Ok(status) => std::process::exit(status.code().unwrap_or(2)),
            Err(err) => anyhow::anyhow!("cannot start {}: {err}", full.display()),
        }
    }
}

fn main() {
    let args: Vec<OsString> = std::env::args_os().collect();
    let first = args.get(1).and_then(|a| a.to_str()).unwrap_or("");
    if first == "lqr" {
        let Command::Lqr(lqr) = Cli::parse().command;
        if let Err(err) = cmd_lqr::run(lqr) {
            report::exit_with(err);
        }
        return;
    }
    let exe = std::env::current_exe().unwrap_or_else(|_| PathBuf::from("trmrl"));
    let exe_dir = exe.parent().map(Path::to_path_buf).unwrap_or_default();
    if find_mujoco(&exe_dir).is_some() {
        report::exit_with(hand_over(&exe_dir, &args[1..]));
    }
    // No MuJoCo: help and version still work (for the LQR part), every other
    // subcommand gets the one-line fix.
    let missing = format!(
        "the MuJoCo 3.17.0 library ({MUJOCO_LIB}) is not installed where trmrl looks \
         (.deps/mujoco-3.17.0/lib of the repository, LD_LIBRARY_PATH, system folders): run {SETUP}"
    );
    if matches!(first, "" | "-h" | "--help" | "help" | "-V" | "--version") {
        if matches!(first, "-V" | "--version") {
            println!("trmrl {}", env!("CARGO_PKG_VERSION"));
        } else {
            let _ = Cli::command().print_help();
            println!("\n`trmrl env` and `trmrl train` are unavailable: {missing}");
        }
        return;
    }
    report::exit_with(anyhow::anyhow!("`trmrl {first}` needs MuJoCo: {missing}"));
}
