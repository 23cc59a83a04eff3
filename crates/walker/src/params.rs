//! Task parameters of the walker family and their distributions (DESIGN.md section 3).
//!
//! A task is 37 numbers, stored in this order in [`trmrl_envs::Task::params`]:
//!
//! | entries | meaning | distribution |
//! |---|---|---|
//! | 0..7   | density of each body's geom, kg/m^3 | `1000 * 1.3^U[-3,3]` |
//! | 7..28  | friction (slide, spin, roll) of each geom, geom-major | `(0.7, 0.1, 0.1) * 1.3^U[-3,3]`, each coefficient drawn on its own |
//! | 28..34 | damping of each actuated hinge, N m s/rad | `0.1 * 1.3^U[-3,3]` |
//! | 34     | foot half-length (both feet), m | `0.1 * 1.3^U[-1.5,3]` |
//! | 35     | floor slope, rad (positive: uphill in +x) | `U[-0.2, 0.2]` |
//! | 36     | target speed along the floor, m/s; 0: the authors' goal of at least 1 m/s | `0` (off; `speed` preset: `U[0.25, 1.75]`) |
//!
//! Choices the authors' generator leaves open, made here and documented:
//! * The root joints (slide x, slide z, pitch) have no damping in the nominal model, so a
//!   multiplier on them would do nothing; only the six actuated hinges vary.
//! * Contacts use `condim = 3` (as DeepMind's walker), where MuJoCo uses only the sliding
//!   coefficient; the spin and roll coefficients are sampled (as the authors do) but have
//!   no effect on the dynamics.
//! * Both feet share one length, so every task's walker is left-right symmetric.
//! * The target speed is not among the authors' variations, and it is off by default. The
//!   authors' kinds all change the physics, and a reactive policy reads most of that from its
//!   own state: knowing them was measured to be worth less than 1% once the walker walks
//!   (docs/trmrl.md, "The oracle from a walking start"). A target speed changes the reward,
//!   which no state shows: a task-blind policy can only walk at one speed for every task.
//!   That makes it the family on which identifying the task must pay (issue 12). It is drawn
//!   only while it is switched on, so every family without it keeps the tasks it had before
//!   the kind existed.
//!
//! Values are absolute (kg/m^3, m, rad), so logs read as physics; the distributions are
//! multipliers of the nominal values above.

use rand::Rng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use trmrl_envs::{EnvError, ParamInfo, Task};

/// Names of the seven bodies (one capsule geom each), in model order.
pub const BODIES: [&str; 7] = [
    "torso",
    "right_thigh",
    "right_leg",
    "right_foot",
    "left_thigh",
    "left_leg",
    "left_foot",
];

/// Names of the six actuated hinges, in model order.
pub const HINGES: [&str; 6] = [
    "right_hip",
    "right_knee",
    "right_ankle",
    "left_hip",
    "left_knee",
    "left_ankle",
];

/// Nominal geom density (water), kg/m^3.
pub const BASE_DENSITY: f64 = 1000.0;
/// Nominal friction (slide, spin, roll).
pub const BASE_FRICTION: [f64; 3] = [0.7, 0.1, 0.1];
/// Nominal hinge damping, N m s/rad.
pub const BASE_DAMPING: f64 = 0.1;
/// Nominal foot half-length, m.
pub const BASE_FOOT: f64 = 0.1;
/// Number of task parameters.
pub const N_PARAMS: usize = 37;
/// Largest target speed a task may ask for, m/s.
pub const MAX_TARGET_SPEED: f64 = 5.0;

/// The physics of one walker task.
#[derive(Clone, Debug, PartialEq)]
pub struct WalkerParams {
    /// Density of each body's geom, kg/m^3 (order of [`BODIES`]).
    pub density: [f64; 7],
    /// Friction (slide, spin, roll) of each body's geom.
    pub friction: [[f64; 3]; 7],
    /// Damping of each actuated hinge (order of [`HINGES`]).
    pub damping: [f64; 6],
    /// Half-length of the cylindrical part of both foot capsules, m.
    pub foot_half_length: f64,
    /// Floor slope, rad; positive means the floor rises along +x.
    pub slope: f64,
    /// Target speed along the floor, m/s: `move` peaks there ([`crate::reward::reward`]).
    /// `0` is the authors' goal, `move = 1` at or above 1 m/s.
    pub target_speed: f64,
}

impl WalkerParams {
    /// The nominal walker (DeepMind Control Suite's physics) on flat ground.
    pub fn nominal() -> Self {
        Self {
            density: [BASE_DENSITY; 7],
            friction: [BASE_FRICTION; 7],
            damping: [BASE_DAMPING; 6],
            foot_half_length: BASE_FOOT,
            slope: 0.0,
            target_speed: 0.0,
        }
    }

    /// Flattens into the task-vector order of the module documentation.
    pub fn to_vec(&self) -> Vec<f64> {
        let mut v = Vec::with_capacity(N_PARAMS);
        v.extend_from_slice(&self.density);
        for f in &self.friction {
            v.extend_from_slice(f);
        }
        v.extend_from_slice(&self.damping);
        v.push(self.foot_half_length);
        v.push(self.slope);
        v.push(self.target_speed);
        v
    }

    /// Reads a task vector, rejecting values that MuJoCo cannot simulate. A vector of 36
    /// numbers, as written before the target speed existed, is that task with the authors'
    /// goal (`target_speed = 0`).
    pub fn from_slice(v: &[f64]) -> Result<Self, EnvError> {
        let bad = |reason: String| EnvError::BadTask {
            family: "walker".into(),
            reason,
        };
        if v.len() == N_PARAMS - 1 {
            let mut full = v.to_vec();
            full.push(0.0);
            return Self::from_slice(&full);
        }
        if v.len() != N_PARAMS {
            return Err(bad(format!(
                "{} parameters given, {N_PARAMS} expected (or {}, without the target speed)",
                v.len(),
                N_PARAMS - 1
            )));
        }
        let mut p = Self::nominal();
        p.density.copy_from_slice(&v[0..7]);
        for (g, f) in p.friction.iter_mut().enumerate() {
            f.copy_from_slice(&v[7 + 3 * g..10 + 3 * g]);
        }
        p.damping.copy_from_slice(&v[28..34]);
        p.foot_half_length = v[34];
        p.slope = v[35];
        p.target_speed = v[36];
        if let Some(x) = v.iter().find(|x| !x.is_finite()) {
            return Err(bad(format!("non-finite parameter {x}")));
        }
        if p.density.iter().any(|&d| d <= 0.0) {
            return Err(bad("densities must be positive".into()));
        }
        if p.friction.iter().flatten().any(|&f| f < 0.0) || p.damping.iter().any(|&d| d < 0.0) {
            return Err(bad("friction and damping must be non-negative".into()));
        }
        if !(0.005..=1.0).contains(&p.foot_half_length) {
            return Err(bad(format!(
                "foot half-length {} m outside [0.005, 1]",
                p.foot_half_length
            )));
        }
        if p.slope.abs() >= 1.0 {
            return Err(bad(format!(
                "slope {} rad: |slope| must be below 1",
                p.slope
            )));
        }
        if !(0.0..=MAX_TARGET_SPEED).contains(&p.target_speed) {
            return Err(bad(format!(
                "target speed {} m/s outside [0, {MAX_TARGET_SPEED}] (0: at least 1 m/s)",
                p.target_speed
            )));
        }
        Ok(p)
    }

    /// Reads a [`Task`] of the walker family (36 or 37 numbers, [`Self::from_slice`]).
    pub fn from_task(task: &Task) -> Result<Self, EnvError> {
        Self::from_slice(&task.params)
    }
}

/// Which kinds of variation are on, their ranges, and how many tasks a run uses.
///
/// Exponent ranges `(lo, hi)` mean a multiplier `base^U[lo, hi]` of the nominal value;
/// a kind that is switched off keeps its nominal value (the slope: 0).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct WalkerConfig {
    pub vary_density: bool,
    pub vary_friction: bool,
    pub vary_damping: bool,
    pub vary_foot: bool,
    pub vary_slope: bool,
    /// Off by default: the authors' family does not vary the goal (module docs).
    pub vary_speed: bool,
    /// The `1.3` of `1.3^U[a,b]`.
    pub base: f64,
    pub density_exp: (f64, f64),
    pub friction_exp: (f64, f64),
    pub damping_exp: (f64, f64),
    pub foot_exp: (f64, f64),
    /// Slope range in rad.
    pub slope_range: (f64, f64),
    /// Target speed range in m/s, when [`Self::vary_speed`] is on.
    pub speed_range: (f64, f64),
    /// Meta-training tasks (the authors: 120).
    pub n_train: usize,
    /// Held-out tasks (the authors evaluate on 5; 30 gives a less noisy estimate).
    pub n_test: usize,
}

impl Default for WalkerConfig {
    fn default() -> Self {
        Self {
            vary_density: true,
            vary_friction: true,
            vary_damping: true,
            vary_foot: true,
            vary_slope: true,
            vary_speed: false,
            base: 1.3,
            density_exp: (-3.0, 3.0),
            friction_exp: (-3.0, 3.0),
            damping_exp: (-3.0, 3.0),
            foot_exp: (-1.5, 3.0),
            slope_range: (-0.2, 0.2),
            speed_range: (0.25, 1.75),
            n_train: 120,
            n_test: 30,
        }
    }
}

/// Names accepted by [`WalkerConfig::preset`].
pub const WALKER_PRESETS: [&str; 3] = ["paper", "wide", "speed"];

/// Names accepted by [`WalkerConfig::only`] and [`WalkerConfig::without`].
pub const VARIATION_KINDS: [&str; 6] = ["density", "friction", "damping", "foot", "slope", "speed"];

impl WalkerConfig {
    /// Named distributions over the tasks:
    /// * `paper`: the authors' generator (DESIGN.md section 3), the [`Default`].
    /// * `wide`: the same kinds of variation, with the floor's slope in `U[-0.4, 0.4]` rad
    ///   (twice the authors' range: up to 23 degrees) and every friction coefficient a
    ///   multiplier `1.3^U[-6, 3]` (down to 0.21 of the nominal, sliding friction 0.145).
    ///   Issue 12 asks for such a setting where a policy that knows the task clearly beats
    ///   one that does not, which the authors' ranges were not shown to reward
    ///   (docs/trmrl.md, "A family that rewards adaptation"). Density, damping and foot
    ///   length keep the authors' ranges.
    /// * `speed`: the authors' physics, and each task asks for its own speed along the floor,
    ///   `U[0.25, 1.75]` m/s ([`crate::reward::reward`]: `move` is 1 at that speed and 0 at
    ///   0.5 m/s from it). The goal is in the reward, not in the state, so a task-blind
    ///   policy cannot meet every task's goal (module docs). The range is three margins
    ///   wide: one speed held exactly earns at most a third of the best `move` averaged over
    ///   the tasks, so a policy told the goal keeps a clear lead even when its speed swings
    ///   within a stride. It is centred on the authors' 1 m/s.
    pub fn preset(name: &str) -> Result<Self, EnvError> {
        match name {
            "paper" => Ok(Self::default()),
            "wide" => Ok(Self {
                friction_exp: (-6.0, 3.0),
                slope_range: (-0.4, 0.4),
                ..Self::default()
            }),
            "speed" => Ok(Self {
                vary_speed: true,
                ..Self::default()
            }),
            other => Err(EnvError::BadConfig {
                family: "walker".into(),
                reason: format!(
                    "unknown walker preset '{other}' (known: {})",
                    WALKER_PRESETS.join(", ")
                ),
            }),
        }
    }

    /// Checks ranges and counts; every error is one line.
    pub fn validate(&self) -> Result<(), EnvError> {
        let bad = |reason: String| EnvError::BadConfig {
            family: "walker".into(),
            reason,
        };
        if !(self.base > 1.0 && self.base.is_finite()) {
            return Err(bad(format!("base must be above 1, got {}", self.base)));
        }
        for (name, (lo, hi)) in [
            ("density_exp", self.density_exp),
            ("friction_exp", self.friction_exp),
            ("damping_exp", self.damping_exp),
            ("foot_exp", self.foot_exp),
            ("slope_range", self.slope_range),
            ("speed_range", self.speed_range),
        ] {
            if !(lo.is_finite() && hi.is_finite() && lo <= hi) {
                return Err(bad(format!("{name} = ({lo}, {hi}) is not an interval")));
            }
        }
        let (flo, fhi) = self.foot_exp;
        let foot = (
            BASE_FOOT * self.base.powf(flo),
            BASE_FOOT * self.base.powf(fhi),
        );
        if foot.0 < 0.005 || foot.1 > 1.0 {
            return Err(bad(format!(
                "foot half-lengths {:.4}..{:.4} m leave [0.005, 1]",
                foot.0, foot.1
            )));
        }
        let (slo, shi) = self.slope_range;
        if slo <= -1.0 || shi >= 1.0 {
            return Err(bad("slope_range must lie inside (-1, 1) rad".into()));
        }
        let (vlo, vhi) = self.speed_range;
        if !(vlo > 0.0 && vhi <= MAX_TARGET_SPEED) {
            return Err(bad(format!(
                "speed_range must lie inside (0, {MAX_TARGET_SPEED}] m/s"
            )));
        }
        if self.n_train == 0 {
            return Err(bad("n_train must be at least 1".into()));
        }
        Ok(())
    }

    /// Switches off the kinds of variation named in `kinds` (see [`VARIATION_KINDS`]).
    pub fn without(mut self, kinds: &[&str]) -> Result<Self, EnvError> {
        for k in kinds {
            *self.flag(k)? = false;
        }
        Ok(self)
    }

    /// Keeps only the kinds of variation named in `kinds`, to study one factor.
    pub fn only(mut self, kinds: &[&str]) -> Result<Self, EnvError> {
        for k in VARIATION_KINDS {
            *self.flag(k)? = false;
        }
        for k in kinds {
            *self.flag(k)? = true;
        }
        Ok(self)
    }

    fn flag(&mut self, kind: &str) -> Result<&mut bool, EnvError> {
        Ok(match kind {
            "density" => &mut self.vary_density,
            "friction" => &mut self.vary_friction,
            "damping" => &mut self.vary_damping,
            "foot" => &mut self.vary_foot,
            "slope" => &mut self.vary_slope,
            "speed" => &mut self.vary_speed,
            other => {
                return Err(EnvError::BadConfig {
                    family: "walker".into(),
                    reason: format!(
                        "unknown variation '{other}' (known: {})",
                        VARIATION_KINDS.join(", ")
                    ),
                });
            }
        })
    }

    /// Draws one task. Every random number of the authors' kinds is drawn whether or not
    /// its kind of variation is on, so switching one of them off leaves the other parameters
    /// of each task unchanged. The target speed is drawn last and only while it is on, so
    /// that families without it keep their tasks (module docs); switching it on changes the
    /// physics of every task after the first.
    pub fn sample(&self, rng: &mut ChaCha8Rng) -> WalkerParams {
        let b = self.base;
        let mut mult = |(lo, hi): (f64, f64), on: bool| {
            let e = if hi > lo {
                rng.random_range(lo..=hi)
            } else {
                lo
            };
            if on { b.powf(e) } else { 1.0 }
        };
        let mut p = WalkerParams::nominal();
        for d in &mut p.density {
            *d = BASE_DENSITY * mult(self.density_exp, self.vary_density);
        }
        for f in &mut p.friction {
            for (c, base) in f.iter_mut().zip(BASE_FRICTION) {
                *c = base * mult(self.friction_exp, self.vary_friction);
            }
        }
        for d in &mut p.damping {
            *d = BASE_DAMPING * mult(self.damping_exp, self.vary_damping);
        }
        p.foot_half_length = BASE_FOOT * mult(self.foot_exp, self.vary_foot);
        let (lo, hi) = self.slope_range;
        let s = if hi > lo {
            rng.random_range(lo..=hi)
        } else {
            lo
        };
        p.slope = if self.vary_slope { s } else { 0.0 };
        if self.vary_speed {
            let (lo, hi) = self.speed_range;
            p.target_speed = if hi > lo {
                rng.random_range(lo..=hi)
            } else {
                lo
            };
        }
        p
    }

    /// Name, distribution and range of each task parameter, in task-vector order.
    pub fn param_info(&self) -> Vec<ParamInfo> {
        let b = self.base;
        let mult = |base: f64, (lo, hi): (f64, f64), on: bool, unit: &str| {
            if on {
                (
                    format!("{base} * {b}^U[{lo},{hi}]{unit}"),
                    (base * b.powf(lo), base * b.powf(hi)),
                )
            } else {
                (format!("{base}{unit} (fixed)"), (base, base))
            }
        };
        let mut out = Vec::with_capacity(N_PARAMS);
        for body in BODIES {
            let (distribution, range) =
                mult(BASE_DENSITY, self.density_exp, self.vary_density, " kg/m^3");
            out.push(ParamInfo {
                name: format!("density/{body}"),
                distribution,
                range,
            });
        }
        for body in BODIES {
            for (coef, base) in ["slide", "spin", "roll"].iter().zip(BASE_FRICTION) {
                let (distribution, range) = mult(base, self.friction_exp, self.vary_friction, "");
                out.push(ParamInfo {
                    name: format!("friction_{coef}/{body}"),
                    distribution,
                    range,
                });
            }
        }
        for hinge in HINGES {
            let (distribution, range) = mult(
                BASE_DAMPING,
                self.damping_exp,
                self.vary_damping,
                " N m s/rad",
            );
            out.push(ParamInfo {
                name: format!("damping/{hinge}"),
                distribution,
                range,
            });
        }
        let (distribution, range) = mult(BASE_FOOT, self.foot_exp, self.vary_foot, " m");
        out.push(ParamInfo {
            name: "foot_half_length".into(),
            distribution,
            range,
        });
        // Uniform kinds: U[lo, hi] when on, else their fixed value (0 for both).
        let uniform =
            |name: &str, on: bool, (lo, hi): (f64, f64), unit: &str, fixed: &str| ParamInfo {
                name: name.into(),
                distribution: if on {
                    format!("U[{lo},{hi}] {unit}")
                } else {
                    fixed.into()
                },
                range: if on { (lo, hi) } else { (0.0, 0.0) },
            };
        out.push(uniform(
            "slope",
            self.vary_slope,
            self.slope_range,
            "rad",
            "0 rad (fixed)",
        ));
        out.push(uniform(
            "target_speed",
            self.vary_speed,
            self.speed_range,
            "m/s",
            "0 (fixed: at least 1 m/s)",
        ));
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn vector_round_trip() {
        let cfg = WalkerConfig::default();
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let p = cfg.sample(&mut rng);
        let v = p.to_vec();
        assert_eq!(v.len(), N_PARAMS);
        assert_eq!(WalkerParams::from_slice(&v).unwrap(), p);
        assert_eq!(cfg.param_info().len(), N_PARAMS);
    }

    #[test]
    fn wide_preset_widens_slope_and_friction_only() {
        let paper = WalkerConfig::preset("paper").unwrap();
        let wide = WalkerConfig::preset("wide").unwrap();
        assert_eq!(paper, WalkerConfig::default());
        wide.validate().unwrap();
        let (a, b) = (paper.param_info(), wide.param_info());
        for (pa, pb) in a.iter().zip(&b) {
            let wider = pb.range.0 < pa.range.0 && pb.range.1 >= pa.range.1;
            let kind = pa.name.split('/').next().unwrap();
            assert_eq!(
                wider,
                kind == "slope" || kind.starts_with("friction"),
                "{}: {:?} -> {:?}",
                pa.name,
                pa.range,
                pb.range
            );
        }
        // The same random numbers give the same densities, dampings and feet.
        let p = paper.sample(&mut ChaCha8Rng::seed_from_u64(9));
        let w = wide.sample(&mut ChaCha8Rng::seed_from_u64(9));
        assert_eq!(p.density, w.density);
        assert_eq!(p.damping, w.damping);
        assert!(WalkerConfig::preset("steep").is_err());
    }

    #[test]
    fn switching_a_kind_off_keeps_the_others() {
        let all = WalkerConfig::default();
        let no_slope = all.clone().without(&["slope"]).unwrap();
        let a = all.sample(&mut ChaCha8Rng::seed_from_u64(5));
        let b = no_slope.sample(&mut ChaCha8Rng::seed_from_u64(5));
        assert_eq!(a.density, b.density);
        assert_eq!(a.foot_half_length, b.foot_half_length);
        assert_ne!(a.slope, 0.0);
        assert_eq!(b.slope, 0.0);
        let only_foot = all.only(&["foot"]).unwrap();
        let c = only_foot.sample(&mut ChaCha8Rng::seed_from_u64(5));
        assert_eq!(c.density, [BASE_DENSITY; 7]);
        assert_eq!(c.foot_half_length, a.foot_half_length);
    }

    #[test]
    fn bad_inputs_are_rejected() {
        let mut v = WalkerParams::nominal().to_vec();
        v[3] = -1.0;
        assert!(WalkerParams::from_slice(&v).is_err());
        assert!(WalkerParams::from_slice(&v[..10]).is_err());
        assert!(WalkerConfig::default().without(&["mass"]).is_err());
        let cfg = WalkerConfig {
            foot_exp: (-20.0, 0.0),
            ..WalkerConfig::default()
        };
        assert!(cfg.validate().is_err());
        assert!(WalkerConfig::default().validate().is_ok());
        for speed_range in [(1.5, 0.5), (0.0, 1.0), (0.5, 9.0)] {
            let cfg = WalkerConfig {
                speed_range,
                ..WalkerConfig::preset("speed").unwrap()
            };
            assert!(cfg.validate().is_err(), "{speed_range:?}");
        }
    }
}
