//! `trmrl-full`: every subcommand, including those that need MuJoCo and burn
//! (`env`, `train`). Users run `trmrl`, which handles `lqr` itself and hands
//! everything else to this binary once it has checked that the MuJoCo library
//! can be found (see `src/main.rs`).

#[path = "../cmd_compare.rs"]
mod cmd_compare;
#[path = "../cmd_contrast.rs"]
mod cmd_contrast;
#[path = "../cmd_crossed.rs"]
mod cmd_crossed;
#[path = "../cmd_env.rs"]
mod cmd_env;
#[path = "../cmd_eval.rs"]
mod cmd_eval;
#[path = "../cmd_lqr.rs"]
mod cmd_lqr;
#[path = "../cmd_meta.rs"]
mod cmd_meta;
#[path = "../cmd_plot.rs"]
mod cmd_plot;
#[path = "../cmd_specialists.rs"]
mod cmd_specialists;
#[path = "../cmd_train.rs"]
mod cmd_train;
#[path = "../completion.rs"]
mod completion;
#[path = "../plot.rs"]
mod plot;
#[path = "../report.rs"]
mod report;

use clap::{Parser, Subcommand};

/// Training allocates and frees many multi-megabyte tensors in every gradient step. glibc's
/// allocator hands each one fresh pages (large blocks are mapped, the heap top is trimmed), and
/// a quarter of a TRMRL step went to page faults and TLB flushes; mimalloc keeps freed memory
/// for reuse (the gain is measured in the README, "Throughput").
#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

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
    /// Train an agent: TRMRL, TRMRL-LS (meta-RL on a task family) or SAC (one task).
    Train(cmd_train::TrainArgs),
    /// Task families: dimensions, parameter distributions, episode rollouts and pictures.
    Env(cmd_env::EnvArgs),
    /// Learning curves of run directories: median over seeds and interquartile band per algorithm.
    Plot(cmd_plot::PlotArgs),
    /// Run a comparison (algorithms x seeds at one budget), then its figure and threshold table.
    Compare(cmd_compare::CompareArgs),
    /// Meta-test a trained run on held-out tasks, against z = 0 and a random policy.
    Eval(cmd_eval::EvalArgs),
    /// Whether a trained agent's model and critic know how the value of the next state changes
    /// with the action: several actions tried from the same simulator states of held-out tasks.
    Contrast(cmd_contrast::ContrastArgs),
    /// Whether an adaptive agent's latent carries its task: each held-out task's last episode
    /// run with the posteriors of other tasks' contexts.
    Crossed(cmd_crossed::CrossedArgs),
    /// How much knowing the task pays on a family: SAC fine-tuned from a task-blind run on each
    /// of a few tasks alone, every specialist scored on every task.
    Specialists(cmd_specialists::SpecialistsArgs),
}

fn main() {
    completion::install();
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Lqr(args) => cmd_lqr::run(args),
        Command::Train(args) => cmd_train::run(args),
        Command::Env(args) => cmd_env::run(args),
        Command::Plot(args) => cmd_plot::run(args),
        Command::Compare(args) => cmd_compare::run(args),
        Command::Eval(args) => cmd_eval::run(args),
        Command::Contrast(args) => cmd_contrast::run(args),
        Command::Crossed(args) => cmd_crossed::run(args),
        Command::Specialists(args) => cmd_specialists::run(args),
    };
    if let Err(err) = result {
        report::exit_with(err);
    }
}
