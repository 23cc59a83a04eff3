//! One walker task simulated by MuJoCo ([`trmrl_envs::Env`]).
//!
//! * Control: 6 motor commands in `[-1, 1]`, held for 10 physics steps of 0.0025 s (40 Hz).
//! * Observation (24 numbers, DMC's layout): the `xx` and `xz` entries of the world rotation
//!   matrix of each of the 7 bodies (14), the torso's height above the floor plane (1), the
//!   9 joint velocities `(rootz, rootx, rooty, hips, knees, ankles)` (9). The paper says 26
//!   dimensions; the authors' code, like this one, produces 24. On a slope the height is
//!   the distance to the tilted floor, not world `z`.
//! * Reward: [`crate::reward`], from the state after the control step, toward the task's
//!   target speed (the authors' "at least 1 m/s" unless the `speed` variation is on).
//! * Reset (DMC's walker): every limited hinge uniform in its range, the torso pitch uniform
//!   in `[-pi, pi]`, the slides at 0, zero velocities; the walker then falls to the floor.
//! * Episodes are truncated after 200 steps; nothing terminates.
//!
//! Changing task compiles nothing: densities (as masses and inertias), frictions,
//! dampings and the slope are written into the compiled model; for the foot length, so are
//! the foot geoms' sizes, positions and bounding volumes and the feet's centres of mass;
//! then `mj_setConst` recomputes what depends on them. The result is bit-identical to
//! compiling our MJCF for the new task (tested).

use crate::mjcf::{self, FLOOR_GEOM, N_SUBSTEPS, RANGES_DEG, TORSO_BODY};
use crate::params::WalkerParams;
use crate::reward::{self, RewardParts};
use mujoco_rs::prelude::{MjData, MjModel};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::f64::consts::PI;
use trmrl_envs::{EnvError, EnvSpec, Frame, Shape, StepOutcome, Task, clip_action};

/// Length of an observation.
pub const OBS_DIM: usize = 24;
/// Length of an action.
pub const ACT_DIM: usize = 6;
/// Control steps per episode (the paper).
pub const EPISODE_LEN: usize = 200;
/// What [`trmrl_envs::Env::snapshot`] keeps of the simulation: everything `mj_step` reads.
const INTEGRATION_STATE: u32 = mujoco_rs::prelude::MjtState::mjSTATE_INTEGRATION as u32;

/// The interface of every walker environment.
pub fn walker_spec() -> EnvSpec {
    EnvSpec {
        name: "walker".into(),
        obs_dim: OBS_DIM,
        act_dim: ACT_DIM,
        act_low: vec![-1.0; ACT_DIM],
        act_high: vec![1.0; ACT_DIM],
        episode_len: EPISODE_LEN,
        control_dt: mjcf::TIMESTEP * N_SUBSTEPS as f64,
    }
}

/// Compiles our MJCF for `p` into a model with its data.
pub fn compile(p: &WalkerParams) -> Result<MjData<Box<MjModel>>, EnvError> {
    crate::check_mujoco()?;
    let model = MjModel::from_xml_string(&mjcf::walker_xml(p))
        .map_err(|e| EnvError::Simulator(format!("walker model does not compile: {e:?}")))?;
    let data = MjData::try_new(Box::new(model))
        .map_err(|e| EnvError::Simulator(format!("walker data: {e:?}")))?;
    Ok(data)
}

/// A walker environment.
pub struct WalkerEnv {
    spec: EnvSpec,
    task: Task,
    params: WalkerParams,
    data: MjData<Box<MjModel>>,
    /// XML compiles so far (1 after construction), for tests and benchmarks.
    compiles: usize,
    t: usize,
    ctrl: [f64; ACT_DIM],
}

impl WalkerEnv {
    /// An environment simulating `task`.
    pub fn new(task: &Task) -> Result<Self, EnvError> {
        let params = WalkerParams::from_task(task)?;
        let data = compile(&params)?;
        let mut env = Self {
            spec: walker_spec(),
            task: task.clone(),
            params,
            data,
            compiles: 1,
            t: 0,
            ctrl: [0.0; ACT_DIM],
        };
        env.data.forward();
        Ok(env)
    }

    /// An environment for explicit parameters (a task labelled `train/0`).
    pub fn from_params(params: &WalkerParams) -> Result<Self, EnvError> {
        Self::new(&Task {
            split: trmrl_envs::Split::Train,
            index: 0,
            params: params.to_vec(),
        })
    }

    /// The physics of the current task.
    pub fn params(&self) -> &WalkerParams {
        &self.params
    }

    /// Number of XML compiles this environment has done.
    pub fn compiles(&self) -> usize {
        self.compiles
    }

    /// The MuJoCo model and data (read-only), e.g. for comparisons in tests.
    pub fn data(&self) -> &MjData<Box<MjModel>> {
        &self.data
    }

    /// Writes the task's parameters into the compiled model. Only values change, never
    /// the model's sizes or addresses, which is what makes the unchecked `model_mut`
    /// access sound.
    fn write_in_place(&mut self) {
        let p = &self.params;
        let inert = mjcf::inertials(p);
        // SAFETY: only values are changed, no sizes, counts or addresses.
        let model = unsafe { self.data.model_mut() };
        for (b, (mass, _, diag)) in inert.iter().enumerate() {
            model.body_mass_mut()[b + 1] = *mass;
            model.body_inertia_mut()[b + 1] = *diag;
        }
        for (g, f) in p.friction.iter().enumerate() {
            model.geom_friction_mut()[g + 1] = *f;
        }
        for (j, d) in p.damping.iter().enumerate() {
            model.dof_damping_mut()[3 + j] = *d;
        }
        model.geom_quat_mut()[FLOOR_GEOM] = mjcf::floor_quat(p.slope);
        // The feet: what the compiler derives from a capsule's size, written the way it
        // does (size, position, bounding sphere and box, the body's bounding-volume box
        // and centre of mass), so that a new foot length needs no compile either.
        let caps = mjcf::capsules(p.foot_half_length);
        for b in [3usize, 6] {
            let (id, c) = (b + 1, caps[b]);
            let (r, h) = (c.radius, c.half_length);
            model.geom_size_mut()[id][1] = h;
            model.geom_pos_mut()[id] = c.center;
            model.geom_rbound_mut()[id] = r + h;
            model.geom_aabb_mut()[id] = [0.0, 0.0, 0.0, r, r, r + h];
            model.body_ipos_mut()[id] = c.center;
            // The body's only bounding volume: the geom's box turned into the body frame.
            let q = model.geom_quat()[id];
            let rot = quat_to_mat(q);
            let half = [r, r, r + h];
            let mut bvh = [0.0; 6];
            for i in 0..3 {
                bvh[i] = c.center[i];
                bvh[3 + i] = (0..3).map(|j| rot[3 * i + j].abs() * half[j]).sum();
            }
            let adr = model.body_bvhadr()[id] as usize;
            model.bvh_aabb_mut()[adr] = bvh;
        }
        // Recomputes the qpos0-dependent constants (inverse weights, subtree masses,
        // mean inertia) from the new masses.
        self.data.set_const();
    }

    /// Sets the joint positions and velocities (length 9 each, model order) and recomputes
    /// the kinematics, for tests and demonstrations.
    pub fn set_state(&mut self, qpos: &[f64], qvel: &[f64]) {
        self.data.qpos_mut().copy_from_slice(qpos);
        self.data.qvel_mut().copy_from_slice(qvel);
        self.data.forward();
    }

    /// Joint positions (9, model order: rootz, rootx, rooty, then the hinges).
    pub fn qpos(&self) -> &[f64] {
        self.data.qpos()
    }

    /// Joint velocities (9).
    pub fn qvel(&self) -> &[f64] {
        self.data.qvel()
    }

    /// Unit vectors of the floor: uphill direction and normal, in the world `(x, z)` plane.
    fn floor_axes(&self) -> ([f64; 2], [f64; 2]) {
        let s = self.params.slope;
        ([s.cos(), s.sin()], [-s.sin(), s.cos()])
    }

    /// Distance of the torso's centre above the floor plane.
    pub fn torso_height(&self) -> f64 {
        let p = self.data.xpos()[TORSO_BODY];
        let (_, n) = self.floor_axes();
        n[0] * p[0] + n[1] * p[2]
    }

    /// Velocity of the walker's centre of mass along the floor (uphill positive).
    pub fn speed_along_floor(&self) -> f64 {
        let v = &self.data.sensordata()[0..3];
        let (d, _) = self.floor_axes();
        d[0] * v[0] + d[1] * v[2]
    }

    /// The reward of the current state, with its parts.
    pub fn reward_parts(&self) -> RewardParts {
        let zz = self.data.xmat()[TORSO_BODY][8];
        reward::reward(
            self.torso_height(),
            zz,
            self.speed_along_floor(),
            self.params.target_speed,
        )
    }

    fn write_obs(&self, obs: &mut [f32]) {
        assert_eq!(obs.len(), OBS_DIM, "walker observations have 24 numbers");
        let xmat = self.data.xmat();
        for b in 0..7 {
            obs[2 * b] = xmat[b + 1][0] as f32;
            obs[2 * b + 1] = xmat[b + 1][2] as f32;
        }
        obs[14] = self.torso_height() as f32;
        for (o, v) in obs[15..].iter_mut().zip(self.data.qvel()) {
            *o = *v as f32;
        }
    }

    /// World `(x, z)` end points of each body's capsule axis, with its radius.
    pub fn limbs(&self) -> Vec<([f64; 2], [f64; 2], f64)> {
        let caps = mjcf::capsules(self.params.foot_half_length);
        let (xpos, xmat) = (self.data.xpos(), self.data.xmat());
        caps.iter()
            .enumerate()
            .map(|(b, c)| {
                let (p, r) = (xpos[b + 1], xmat[b + 1]);
                let world = |q: [f64; 3]| {
                    [
                        p[0] + r[0] * q[0] + r[1] * q[1] + r[2] * q[2],
                        p[2] + r[6] * q[0] + r[7] * q[1] + r[8] * q[2],
                    ]
                };
                let (a, e) = c.ends();
                (world(a), world(e), c.radius)
            })
            .collect()
    }
}

impl trmrl_envs::Env for WalkerEnv {
    fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    fn reset(&mut self, seed: u64, obs: &mut [f32]) {
        self.data.reset();
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let qpos = self.data.qpos_mut();
        // DMC's order: the joints in model order; the slides stay at 0.
        qpos[2] = rng.random_range(-PI..=PI);
        for j in 0..ACT_DIM {
            let (lo, hi) = RANGES_DEG[j % 3];
            qpos[3 + j] = rng.random_range(lo.to_radians()..=hi.to_radians());
        }
        self.data.forward();
        self.t = 0;
        self.write_obs(obs);
    }

    fn step(&mut self, action: &[f32], obs: &mut [f32]) -> StepOutcome {
        clip_action(&self.spec, action, &mut self.ctrl);
        self.data.ctrl_mut().copy_from_slice(&self.ctrl);
        // dm_control's stepping: the first step's position stage was done by the previous
        // call (or reset), so finish it with step2, take the other steps whole, and end
        // with step1 so that positions, velocities and sensors describe the new state,
        // all for the cost of N_SUBSTEPS steps.
        self.data.step2();
        for _ in 1..N_SUBSTEPS {
            self.data.step();
        }
        self.data.step1();
        self.t += 1;
        self.write_obs(obs);
        StepOutcome {
            reward: self.reward_parts().reward as f32,
            terminated: false,
            truncated: self.t >= self.spec.episode_len,
        }
    }

    /// Switches the physics; the simulation is reset to the model's default pose (call
    /// [`trmrl_envs::Env::reset`] next).
    fn set_task(&mut self, task: &Task) -> Result<(), EnvError> {
        self.params = WalkerParams::from_task(task)?;
        self.write_in_place();
        self.task = task.clone();
        self.data.reset();
        self.data.forward();
        self.t = 0;
        Ok(())
    }

    fn task(&self) -> &Task {
        &self.task
    }

    fn elapsed(&self) -> usize {
        self.t
    }

    /// `speed`: [`WalkerEnv::speed_along_floor`], m/s, uphill positive.
    fn measure_names(&self) -> &'static [&'static str] {
        &["speed"]
    }

    fn measure(&self, out: &mut [f64]) {
        out[0] = self.speed_along_floor();
    }

    /// `[t, MuJoCo's integration state]` (`mj_getState` with `mjSTATE_INTEGRATION`: time,
    /// positions, velocities, controls, the solver's warm start, ...), so that a restored
    /// simulation steps bit-identically (tested).
    fn snapshot(&self) -> Option<Vec<f64>> {
        let mut out = vec![self.t as f64];
        out.extend_from_slice(&self.data.state(INTEGRATION_STATE));
        Some(out)
    }

    fn restore(&mut self, state: &[f64]) -> Result<(), EnvError> {
        let want = 1 + self.data.model().state_size(INTEGRATION_STATE);
        if state.len() != want {
            return Err(trmrl_envs::bad_snapshot("walker", state.len(), want));
        }
        self.data
            .set_state(&state[1..], INTEGRATION_STATE)
            .map_err(|e| EnvError::Simulator(format!("walker restore: {e}")))?;
        // The state a step leaves: positions, velocities and sensors of the restored state
        // (`step` begins with step2).
        self.data.step1();
        self.t = state[0] as usize;
        Ok(())
    }

    /// The floor (with a tick every 0.5 m so that motion shows while the view follows the
    /// torso), the limbs as thick lines (right side blue, left side orange) and the joints.
    fn frame(&self) -> Frame {
        let torso = self.data.xpos()[TORSO_BODY];
        let (d, n) = self.floor_axes();
        let half = 1.3;
        let mut shapes = Vec::new();
        // Floor point under the torso, along the floor direction.
        let along = d[0] * torso[0] + d[1] * torso[2];
        let floor_at = |u: f64| [d[0] * u, d[1] * u];
        shapes.push(Shape::Line {
            a: floor_at(along - 3.0 * half),
            b: floor_at(along + 3.0 * half),
            width: 3,
            rgb: [90, 70, 50],
        });
        let first = ((along - 2.0 * half) / 0.5).floor() as i64;
        for k in first..first + (8.0 * half) as i64 {
            let u = k as f64 * 0.5;
            let p = floor_at(u);
            shapes.push(Shape::Line {
                a: p,
                b: [
                    p[0] - 0.08 * n[0] + 0.05 * d[0],
                    p[1] - 0.08 * n[1] + 0.05 * d[1],
                ],
                width: 1,
                rgb: [140, 120, 100],
            });
        }
        let colors = [
            [60, 60, 60],
            [40, 90, 200],
            [40, 90, 200],
            [40, 90, 200],
            [230, 120, 30],
            [230, 120, 30],
            [230, 120, 30],
        ];
        let widths = [9, 7, 6, 6, 7, 6, 6];
        // Left limbs are drawn first so the right (near) side is on top.
        let limbs = self.limbs();
        for b in [4, 5, 6, 0, 1, 2, 3] {
            let (a, e, r) = limbs[b];
            shapes.push(Shape::Line {
                a,
                b: e,
                width: widths[b],
                rgb: colors[b],
            });
            shapes.push(Shape::Disc {
                c: a,
                r: r * 0.6,
                rgb: colors[b],
                filled: true,
            });
        }
        let parts = self.reward_parts();
        // The view follows the floor point under the torso, so the floor stays in the lower
        // part of the panel whether the walker stands or lies.
        let under = floor_at(along);
        Frame {
            shapes,
            center: [under[0], under[1] + 0.75],
            half_extent: half,
            caption: format!("t={} r={:.2}", self.t, parts.reward),
        }
    }
}

/// Row-major rotation matrix of a unit quaternion `(w, x, y, z)` (MuJoCo's `mju_quat2Mat`).
fn quat_to_mat(q: [f64; 4]) -> [f64; 9] {
    let [w, x, y, z] = q;
    [
        w * w + x * x - y * y - z * z,
        2.0 * (x * y - w * z),
        2.0 * (x * z + w * y),
        2.0 * (x * y + w * z),
        w * w - x * x + y * y - z * z,
        2.0 * (y * z - w * x),
        2.0 * (x * z - w * y),
        2.0 * (y * z + w * x),
        w * w - x * x - y * y + z * z,
    ]
}
