//! Pendulum swing-up with varying mass, length and damping.
//!
//! For the nominal task (`m = 1`, `l = 1`, `b = 0`) this is Gymnasium's `Pendulum-v1`
//! exactly: a uniform rod of mass `m` and length `l` hinged at one end, angle `theta`
//! measured from upright, gravity `g = 10`, torque `u in [-2, 2]`, and a semi-implicit
//! Euler step of `dt = 0.05` s:
//!
//! ```text
//! theta_dot' = clip(theta_dot + dt * (3g/(2l) sin(theta) + 3/(m l^2) (u - b theta_dot)), -8, 8)
//! theta'     = theta + dt * theta_dot'
//! r          = -(norm(theta)^2 + 0.1 theta_dot^2 + 0.001 u^2)      (before the step)
//! ```
//!
//! `3/(m l^2)` is the inverse of the rod's inertia about its end, `m l^2 / 3`, and the
//! gravity term is its torque `m g (l/2) sin(theta)` divided by that inertia. The damping
//! torque `-b theta_dot` is our addition (zero in Gymnasium). The observation is
//! `(cos theta, sin theta, theta_dot)`; the reset draws `theta ~ U[-pi, pi]`,
//! `theta_dot ~ U[-1, 1]`. Episodes last 200 steps.
//!
//! Task distribution (chosen here; the paper has no pendulum): `m = 1.3^U[-2,2]`,
//! `l = 1.3^U[-1,1]`, `b = U[0, 0.2]` N m s/rad, so the swing-up always needs pumping
//! (the largest gravity torque `m g l / 2` is 2.3 to 11 N m against the 2 N m motor).

use crate::{
    EnvError, EnvSpec, Frame, ParamInfo, Shape, StepOutcome, Task, TaskFamily, check_task_len,
    clip_action,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Gravity (Gymnasium's default `g = 10`).
pub const GRAVITY: f64 = 10.0;
/// Integration step and control period.
pub const DT: f64 = 0.05;
/// Largest motor torque.
pub const MAX_TORQUE: f32 = 2.0;
/// Angular speed limit.
pub const MAX_SPEED: f64 = 8.0;
/// Steps per episode.
pub const EPISODE_LEN: usize = 200;

/// Physical parameters of one pendulum task.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PendulumParams {
    /// Mass `m` in kg.
    pub mass: f64,
    /// Length `l` in m.
    pub length: f64,
    /// Viscous damping `b` at the hinge, N m s / rad.
    pub damping: f64,
}

impl PendulumParams {
    /// Gymnasium's pendulum.
    pub const NOMINAL: Self = Self {
        mass: 1.0,
        length: 1.0,
        damping: 0.0,
    };

    /// Reads `(m, l, b)` from a task vector.
    pub fn from_task(task: &Task) -> Result<Self, EnvError> {
        check_task_len("pendulum", task, 3)?;
        let p = Self {
            mass: task.params[0],
            length: task.params[1],
            damping: task.params[2],
        };
        if p.mass <= 0.0 || p.length <= 0.0 || p.damping < 0.0 {
            return Err(EnvError::BadTask {
                family: "pendulum".into(),
                reason: format!("need m > 0, l > 0, b >= 0, got {p:?}"),
            });
        }
        Ok(p)
    }
}

/// The family of pendulums.
#[derive(Clone, Debug)]
pub struct PendulumFamily {
    /// Exponent range of the mass multiplier `1.3^U[lo,hi]`.
    pub mass_exp: (f64, f64),
    /// Exponent range of the length multiplier `1.3^U[lo,hi]`.
    pub length_exp: (f64, f64),
    /// Range of the damping `U[lo,hi]`.
    pub damping: (f64, f64),
    /// Default numbers of training and test tasks.
    pub n_train: usize,
    pub n_test: usize,
}

impl Default for PendulumFamily {
    fn default() -> Self {
        Self {
            mass_exp: (-2.0, 2.0),
            length_exp: (-1.0, 1.0),
            damping: (0.0, 0.2),
            n_train: 40,
            n_test: 10,
        }
    }
}

fn spec() -> EnvSpec {
    EnvSpec {
        name: "pendulum".into(),
        obs_dim: 3,
        act_dim: 1,
        act_low: vec![-MAX_TORQUE],
        act_high: vec![MAX_TORQUE],
        episode_len: EPISODE_LEN,
        control_dt: DT,
    }
}

/// A uniform draw in `[lo, hi]` that returns `lo` for an empty interval (variation off).
fn uniform(rng: &mut ChaCha8Rng, (lo, hi): (f64, f64)) -> f64 {
    if hi > lo {
        rng.random_range(lo..=hi)
    } else {
        lo
    }
}

impl TaskFamily for PendulumFamily {
    fn name(&self) -> &str {
        "pendulum"
    }

    fn spec(&self) -> EnvSpec {
        spec()
    }

    fn params(&self) -> Vec<ParamInfo> {
        let (m, l, b) = (self.mass_exp, self.length_exp, self.damping);
        vec![
            ParamInfo {
                name: "mass".into(),
                distribution: format!("1.3^U[{},{}] kg", m.0, m.1),
                range: (1.3f64.powf(m.0), 1.3f64.powf(m.1)),
            },
            ParamInfo {
                name: "length".into(),
                distribution: format!("1.3^U[{},{}] m", l.0, l.1),
                range: (1.3f64.powf(l.0), 1.3f64.powf(l.1)),
            },
            ParamInfo {
                name: "damping".into(),
                distribution: format!("U[{},{}] N m s/rad", b.0, b.1),
                range: b,
            },
        ]
    }

    fn sample_params(&self, rng: &mut ChaCha8Rng) -> Vec<f64> {
        let m = 1.3f64.powf(uniform(rng, self.mass_exp));
        let l = 1.3f64.powf(uniform(rng, self.length_exp));
        let b = uniform(rng, self.damping);
        vec![m, l, b]
    }

    fn task_counts(&self) -> (usize, usize) {
        (self.n_train, self.n_test)
    }

    fn make_env(&self, task: &Task) -> Result<Box<dyn crate::Env>, EnvError> {
        Ok(Box::new(PendulumEnv::new(task)?))
    }
}

/// Wraps an angle into `[-pi, pi)`, as Gymnasium's `angle_normalize`.
pub fn angle_normalize(x: f64) -> f64 {
    use std::f64::consts::PI;
    (x + PI).rem_euclid(2.0 * PI) - PI
}

/// One pendulum task.
pub struct PendulumEnv {
    spec: EnvSpec,
    task: Task,
    params: PendulumParams,
    /// Angle from upright, rad.
    pub theta: f64,
    /// Angular velocity, rad/s.
    pub theta_dot: f64,
    t: usize,
}

impl PendulumEnv {
    /// An environment for `task = (m, l, b)`.
    pub fn new(task: &Task) -> Result<Self, EnvError> {
        Ok(Self {
            spec: spec(),
            task: task.clone(),
            params: PendulumParams::from_task(task)?,
            theta: 0.0,
            theta_dot: 0.0,
            t: 0,
        })
    }

    /// The physical parameters in use.
    pub fn params(&self) -> PendulumParams {
        self.params
    }

    /// Places the pendulum at a given state (for tests and demonstrations).
    pub fn set_state(&mut self, theta: f64, theta_dot: f64) {
        self.theta = theta;
        self.theta_dot = theta_dot;
    }

    fn write_obs(&self, obs: &mut [f32]) {
        obs[0] = self.theta.cos() as f32;
        obs[1] = self.theta.sin() as f32;
        obs[2] = self.theta_dot as f32;
    }
}

impl crate::Env for PendulumEnv {
    fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    fn reset(&mut self, seed: u64, obs: &mut [f32]) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        self.theta = rng.random_range(-std::f64::consts::PI..=std::f64::consts::PI);
        self.theta_dot = rng.random_range(-1.0..=1.0);
        self.t = 0;
        self.write_obs(obs);
    }

    fn step(&mut self, action: &[f32], obs: &mut [f32]) -> StepOutcome {
        let mut u = [0.0f64];
        clip_action(&self.spec, action, &mut u);
        let u = u[0];
        let PendulumParams {
            mass: m,
            length: l,
            damping: b,
        } = self.params;
        let (th, thd) = (self.theta, self.theta_dot);
        // The cost is of the state the action is taken in (Gymnasium's convention).
        let cost = angle_normalize(th).powi(2) + 0.1 * thd * thd + 0.001 * u * u;
        let acc = 3.0 * GRAVITY / (2.0 * l) * th.sin() + 3.0 / (m * l * l) * (u - b * thd);
        let new_thd = (thd + acc * DT).clamp(-MAX_SPEED, MAX_SPEED);
        self.theta = th + new_thd * DT;
        self.theta_dot = new_thd;
        self.t += 1;
        self.write_obs(obs);
        StepOutcome {
            reward: -cost as f32,
            terminated: false,
            truncated: self.t >= self.spec.episode_len,
        }
    }

    fn set_task(&mut self, task: &Task) -> Result<(), EnvError> {
        self.params = PendulumParams::from_task(task)?;
        self.task = task.clone();
        Ok(())
    }

    fn task(&self) -> &Task {
        &self.task
    }

    fn elapsed(&self) -> usize {
        self.t
    }

    /// `[theta, theta_dot, t]`.
    fn snapshot(&self) -> Option<Vec<f64>> {
        Some(vec![self.theta, self.theta_dot, self.t as f64])
    }

    fn restore(&mut self, state: &[f64]) -> Result<(), EnvError> {
        let &[theta, theta_dot, t] = state else {
            return Err(crate::bad_snapshot("pendulum", state.len(), 3));
        };
        self.theta = theta;
        self.theta_dot = theta_dot;
        self.t = t as usize;
        Ok(())
    }

    /// The rod from the hinge, with its length to scale (upright is `theta = 0`).
    fn frame(&self) -> Frame {
        let l = self.params.length;
        let tip = [l * self.theta.sin(), l * self.theta.cos()];
        Frame {
            shapes: vec![
                Shape::Line {
                    a: [0.0, 0.0],
                    b: tip,
                    width: 5,
                    rgb: [200, 90, 40],
                },
                Shape::Disc {
                    c: [0.0, 0.0],
                    r: 0.05,
                    rgb: [40, 40, 40],
                    filled: true,
                },
            ],
            center: [0.0, 0.0],
            half_extent: 2.4,
            caption: format!("t={}", self.t),
        }
    }
}
