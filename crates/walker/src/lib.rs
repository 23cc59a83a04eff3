//! The varying-physics planar walker of the paper's main experiment, on MuJoCo 3.17.0
//! through `mujoco-rs` (DESIGN.md section 3).
//!
//! * [`params`]: the 37 task parameters (36 of the physics, a target speed), their distributions and [`WalkerConfig`] (which
//!   kinds vary, ranges, numbers of train/test tasks: 120/30 by default).
//! * [`mjcf`]: our MJCF generated from a task's parameters.
//! * [`reward`]: the `[0, 1]` reward for standing and moving along the floor.
//! * [`env`]: [`WalkerEnv`], one task simulated by MuJoCo, implementing
//!   [`trmrl_envs::Env`]; task switches write the model in place, without XML.
//! * [`family`]: [`WalkerFamily`], implementing [`trmrl_envs::TaskFamily`].
//!
//! [`family`](fn@family) looks up any of the three families by name, so that command-line
//! code and agents need one call.
//!
//! MuJoCo is linked dynamically from `.deps/mujoco-3.17.0/lib` (installed by
//! `scripts/setup-mujoco.sh`); [`check_mujoco`] turns a wrong library version into a
//! one-line error.

pub mod env;
pub mod family;
pub mod mjcf;
pub mod params;
pub mod reward;

pub use env::{WalkerEnv, walker_spec};
pub use family::WalkerFamily;
pub use params::{WalkerConfig, WalkerParams};

use trmrl_envs::{EnvError, TaskFamily};

/// The MuJoCo version this crate is built for, as `mj_version()` reports it.
pub const MUJOCO_VERSION: i32 = 3017000;

/// The command that installs the right MuJoCo.
pub const SETUP_HINT: &str = "scripts/setup-mujoco.sh";

/// Checks that the loaded MuJoCo library is 3.17.0 (the one the bindings were made for).
pub fn check_mujoco() -> Result<(), EnvError> {
    // SAFETY: `mj_version` only returns a constant of the loaded library.
    let found = unsafe { mujoco_rs::mujoco_c::mj_version() };
    if found != MUJOCO_VERSION {
        return Err(EnvError::Simulator(format!(
            "MuJoCo library version {}.{}.{} found, 3.17.0 needed: run {SETUP_HINT} --force",
            found / 1_000_000,
            found / 1000 % 1000,
            found % 1000
        )));
    }
    Ok(())
}

/// Names of all families.
pub const FAMILIES: [&str; 3] = ["point", "pendulum", "walker"];

/// The family `name` with the walker's settings `walker` (its [`WalkerConfig::default`] when
/// `None`); the pure families take no settings.
pub fn family_with(
    name: &str,
    walker: Option<WalkerConfig>,
) -> Result<Box<dyn TaskFamily>, EnvError> {
    match (name, walker) {
        ("walker", Some(cfg)) => Ok(Box::new(WalkerFamily::new(cfg)?)),
        (_, None) => family(name),
        (other, Some(_)) => Err(EnvError::BadConfig {
            family: other.to_string(),
            reason: "family settings (a [family] table) exist only for the walker; remove them"
                .into(),
        }),
    }
}

/// The family `name` with default settings: `point`, `pendulum` or `walker`.
pub fn family(name: &str) -> Result<Box<dyn TaskFamily>, EnvError> {
    match name {
        "walker" => Ok(Box::new(WalkerFamily::new(WalkerConfig::default())?)),
        "point" | "pendulum" => trmrl_envs::pure_family(name),
        other => Err(EnvError::UnknownFamily(
            other.to_string(),
            FAMILIES.join(", "),
        )),
    }
}
