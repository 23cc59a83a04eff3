//! PEARL's 2-D point-robot navigation.
//!
//! A point starts at the origin and must reach a goal `g = (cos phi, sin phi)` on the
//! upper half of the unit circle; the task is `phi ~ U[0, pi]`. Dynamics and reward:
//!
//! ```text
//! s' = s + clip(a, -0.1, 0.1)        (per coordinate)
//! r  = -|s' - g|_2                    (dense: minus the distance after the move)
//! ```
//!
//! Episodes last 20 steps. Because the clipping is per axis, one step moves at most
//! `0.1 / max(|u_x|, |u_y|)` along a unit direction `u` (0.1 along an axis, 0.141 along a
//! diagonal), so every goal is reachable within 10 steps.
//! The observation is the position `s` (2 numbers); the goal is not observed, so a
//! meta-learner has to infer it from rewards.

use crate::{
    EnvError, EnvSpec, Frame, ParamInfo, Shape, StepOutcome, Task, TaskFamily, check_task_len,
    clip_action,
};
use rand::Rng;
use rand_chacha::ChaCha8Rng;

/// Largest move per axis and step.
pub const MAX_STEP: f32 = 0.1;
/// Steps per episode.
pub const EPISODE_LEN: usize = 20;

/// The family of goals on the half circle.
#[derive(Clone, Debug)]
pub struct PointFamily {
    /// Radius of the goal circle (PEARL: 1).
    pub radius: f64,
    /// Default numbers of training and test tasks.
    pub n_train: usize,
    pub n_test: usize,
}

impl Default for PointFamily {
    fn default() -> Self {
        Self {
            radius: 1.0,
            n_train: 40,
            n_test: 10,
        }
    }
}

fn spec() -> EnvSpec {
    EnvSpec {
        name: "point".into(),
        obs_dim: 2,
        act_dim: 2,
        act_low: vec![-MAX_STEP; 2],
        act_high: vec![MAX_STEP; 2],
        episode_len: EPISODE_LEN,
        // Kinematic steps have no physical duration; one unit per step.
        control_dt: 1.0,
    }
}

impl TaskFamily for PointFamily {
    fn name(&self) -> &str {
        "point"
    }

    fn spec(&self) -> EnvSpec {
        spec()
    }

    fn params(&self) -> Vec<ParamInfo> {
        vec![ParamInfo {
            name: "goal_angle".into(),
            distribution: "U[0, pi] rad".into(),
            range: (0.0, std::f64::consts::PI),
        }]
    }

    fn sample_params(&self, rng: &mut ChaCha8Rng) -> Vec<f64> {
        vec![rng.random_range(0.0..=std::f64::consts::PI)]
    }

    fn task_counts(&self) -> (usize, usize) {
        (self.n_train, self.n_test)
    }

    fn make_env(&self, task: &Task) -> Result<Box<dyn crate::Env>, EnvError> {
        Ok(Box::new(PointEnv::new(self.radius, task)?))
    }
}

/// One point-robot task.
pub struct PointEnv {
    spec: EnvSpec,
    task: Task,
    radius: f64,
    goal: [f64; 2],
    pos: [f64; 2],
    t: usize,
}

impl PointEnv {
    /// An environment whose goal is at angle `task.params[0]` on a circle of `radius`.
    pub fn new(radius: f64, task: &Task) -> Result<Self, EnvError> {
        let mut env = Self {
            spec: spec(),
            task: task.clone(),
            radius,
            goal: [0.0; 2],
            pos: [0.0; 2],
            t: 0,
        };
        crate::Env::set_task(&mut env, task)?;
        Ok(env)
    }

    /// The goal `g` of the current task.
    pub fn goal(&self) -> [f64; 2] {
        self.goal
    }

    /// The current position `s`.
    pub fn position(&self) -> [f64; 2] {
        self.pos
    }
}

impl crate::Env for PointEnv {
    fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    /// The start is always the origin (PEARL); the seed is unused but accepted so the
    /// interface is uniform.
    fn reset(&mut self, _seed: u64, obs: &mut [f32]) {
        self.pos = [0.0; 2];
        self.t = 0;
        obs[0] = 0.0;
        obs[1] = 0.0;
    }

    fn step(&mut self, action: &[f32], obs: &mut [f32]) -> StepOutcome {
        let mut a = [0.0f64; 2];
        clip_action(&self.spec, action, &mut a);
        self.pos[0] += a[0];
        self.pos[1] += a[1];
        self.t += 1;
        let d =
            ((self.pos[0] - self.goal[0]).powi(2) + (self.pos[1] - self.goal[1]).powi(2)).sqrt();
        obs[0] = self.pos[0] as f32;
        obs[1] = self.pos[1] as f32;
        StepOutcome {
            reward: -d as f32,
            terminated: false,
            truncated: self.t >= self.spec.episode_len,
        }
    }

    fn set_task(&mut self, task: &Task) -> Result<(), EnvError> {
        check_task_len("point", task, 1)?;
        let phi = task.params[0];
        self.goal = [self.radius * phi.cos(), self.radius * phi.sin()];
        self.task = task.clone();
        Ok(())
    }

    fn task(&self) -> &Task {
        &self.task
    }

    fn elapsed(&self) -> usize {
        self.t
    }

    /// `[x, y, t]`.
    fn snapshot(&self) -> Option<Vec<f64>> {
        Some(vec![self.pos[0], self.pos[1], self.t as f64])
    }

    fn restore(&mut self, state: &[f64]) -> Result<(), EnvError> {
        let &[x, y, t] = state else {
            return Err(crate::bad_snapshot("point", state.len(), 3));
        };
        self.pos = [x, y];
        self.t = t as usize;
        Ok(())
    }

    /// The goal half circle (grey), the goal (red ring) and the robot (blue disc).
    fn frame(&self) -> Frame {
        let mut shapes = Vec::new();
        let n = 24;
        for i in 0..n {
            let (p, q) = (
                std::f64::consts::PI * i as f64 / n as f64,
                std::f64::consts::PI * (i + 1) as f64 / n as f64,
            );
            shapes.push(Shape::Line {
                a: [self.radius * p.cos(), self.radius * p.sin()],
                b: [self.radius * q.cos(), self.radius * q.sin()],
                width: 1,
                rgb: [170, 170, 170],
            });
        }
        shapes.push(Shape::Disc {
            c: self.goal,
            r: 0.06,
            rgb: [200, 40, 40],
            filled: false,
        });
        shapes.push(Shape::Disc {
            c: self.pos,
            r: 0.04,
            rgb: [40, 80, 200],
            filled: true,
        });
        Frame {
            shapes,
            center: [0.0, 0.4 * self.radius],
            half_extent: 1.3 * self.radius,
            caption: format!("t={}", self.t),
        }
    }
}
