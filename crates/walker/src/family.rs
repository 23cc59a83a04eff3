//! The walker task family ([`trmrl_envs::TaskFamily`]): DESIGN.md section 3's distributions
//! over the walker's physics, configurable through [`WalkerConfig`].

use crate::env::{WalkerEnv, walker_spec};
use crate::params::WalkerConfig;
use rand_chacha::ChaCha8Rng;
use trmrl_envs::{Env, EnvError, EnvSpec, ParamInfo, Task, TaskFamily};

/// Planar walkers with varying densities, frictions, dampings, foot length and slope, and
/// (the `speed` variation, off by default) target speeds.
#[derive(Clone, Debug, Default)]
pub struct WalkerFamily {
    config: WalkerConfig,
}

impl WalkerFamily {
    /// A family with the given configuration (checked, and MuJoCo checked to be usable).
    pub fn new(config: WalkerConfig) -> Result<Self, EnvError> {
        config.validate()?;
        crate::check_mujoco()?;
        Ok(Self { config })
    }

    /// The configuration in use.
    pub fn config(&self) -> &WalkerConfig {
        &self.config
    }
}

impl TaskFamily for WalkerFamily {
    fn name(&self) -> &str {
        "walker"
    }

    fn spec(&self) -> EnvSpec {
        walker_spec()
    }

    fn params(&self) -> Vec<ParamInfo> {
        self.config.param_info()
    }

    fn sample_params(&self, rng: &mut ChaCha8Rng) -> Vec<f64> {
        self.config.sample(rng).to_vec()
    }

    fn task_counts(&self) -> (usize, usize) {
        (self.config.n_train, self.config.n_test)
    }

    fn make_env(&self, task: &Task) -> Result<Box<dyn Env>, EnvError> {
        Ok(Box::new(WalkerEnv::new(task)?))
    }
}
