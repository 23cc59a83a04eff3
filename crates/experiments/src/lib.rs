//! The experiment logic of `trmrl plot` and `trmrl compare`, apart from the command line and
//! the figures, and with neither MuJoCo nor networks:
//!
//! * [`runs`]: reading run directories (`config.toml`, `progress.csv`, `summary.json`),
//!   grouping runs, aggregating curves across seeds, samples-to-threshold;
//! * [`comparison`]: the comparison file, its jobs and each job's state read from its
//!   directory, the `trmrl train` arguments of a job, the thresholds table;
//! * [`executor`]: what runs the jobs: [`executor::Local`] (child processes, N at a time)
//!   and [`slurm::Slurm`] (one `sbatch --array` submission), behind [`executor::Executor`];
//! * [`heldout`]: the runs' held-out evaluations (`eval-test.json`) gathered into
//!   `heldout.csv` and a table of medians;
//! * [`fsio`]: atomic writes.

pub mod comparison;
pub mod executor;
pub mod fsio;
pub mod heldout;
pub mod runs;
pub mod slurm;
