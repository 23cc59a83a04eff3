//! The `trmrl` command line. One module per subcommand; shared plotting in
//! [`plot`]. Errors are printed as one line on stderr with exit code 2.

mod cmd_lqr;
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
}

fn main() {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Lqr(args) => cmd_lqr::run(args),
    };
    if let Err(err) = result {
        // One line: the whole anyhow context chain joined.
        eprintln!("error: {err:#}");
        std::process::exit(2);
    }
}
