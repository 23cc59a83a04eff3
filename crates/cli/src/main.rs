//! The `trmrl` command line. One module per subcommand; shared plotting in
//! [`plot`]. Errors are printed as one line on stderr with exit code 2.

mod cmd_env;
mod cmd_lqr;
mod cmd_train;
mod plot;

use clap::{Parser, Subcommand};

#[derive(Parser)]
#[command(name = "trmrl", version, about = "Task-relevant model learning: online LQR and meta-RL")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Online LQR: Riccati solver, TR-SGD vs OLS-SGD experiment, step-size sweep.
    Lqr(cmd_lqr::LqrArgs),
    /// Train an agent on one task (soft actor-critic on a family's nominal task).
    Train(cmd_train::TrainArgs),
    /// Task families: dimensions, parameter distributions, episode rollouts and pictures.
    Env(cmd_env::EnvArgs),
}

fn main() {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Lqr(args) => cmd_lqr::run(args),
        Command::Train(args) => cmd_train::run(args),
        Command::Env(args) => cmd_env::run(args),
    };
    if let Err(err) = result {
        // One line: the whole anyhow context chain joined, and any multi-line
        // message from a dependency folded.
        let text = format!("{err:#}");
        let line: Vec<&str> = text.lines().map(str::trim).filter(|l| !l.is_empty()).collect();
        eprintln!("error: {}", line.join(" "));
        std::process::exit(2);
    }
}
