//! The walker's reward (DESIGN.md section 3), a function of three numbers so that it can
//! be checked by hand:
//!
//! ```text
//! standing = tol_gauss(height; lower = 1.0, margin = 0.5, value_at_margin = 0.1)
//! upright  = (1 + torso_zz) / 2
//! stand    = (3 standing + upright) / 4
//! move     = tol_linear(speed; lower = 1.0, margin = 0.5, value_at_margin = 0.5)
//! reward   = stand * (5 move + 1) / 6                        in [0, 1]
//! ```
//!
//! A task with a target speed `v* > 0` (the `speed` variation, off in the authors' family)
//! moves the goal from "at least 1 m/s" to "at `v*`", on both sides:
//!
//! ```text
//! move     = max(0, 1 - |speed - v*| / 0.5)
//! ```
//!
//! `height` is the torso's distance above the floor plane, `speed` the walker's
//! centre-of-mass velocity along the floor's uphill direction, `torso_zz` the `zz` entry of
//! the torso's rotation matrix (1 when upright against gravity). The tolerances are DeepMind
//! Control Suite's `rewards.tolerance` with an upper bound of infinity.

/// Torso height at and above which `standing = 1` (the authors' code; DMC uses 1.2).
pub const STAND_HEIGHT: f64 = 1.0;
/// Speed at and above which `move = 1`, m/s.
pub const MOVE_SPEED: f64 = 1.0;
/// Distance from a target speed at which `move` reaches 0, m/s: wide enough that standing
/// still earns part of the slowest targets' `move`, narrow enough that one speed cannot
/// serve the whole `speed` range.
pub const SPEED_MARGIN: f64 = 0.5;

/// `1` for `x >= lower`, else a Gaussian in the distance below `lower` that falls to
/// `value_at_margin` at `margin` below: `exp(-(d s)^2 / 2)` with `d = (lower - x)/margin`
/// and `s = sqrt(-2 ln value_at_margin)`.
pub fn tolerance_gaussian(x: f64, lower: f64, margin: f64, value_at_margin: f64) -> f64 {
    if x >= lower {
        return 1.0;
    }
    let d = (lower - x) / margin;
    let s = (-2.0 * value_at_margin.ln()).sqrt();
    (-0.5 * (d * s).powi(2)).exp()
}

/// `1` for `x >= lower`, else `max(0, 1 - d (1 - value_at_margin))` with
/// `d = (lower - x)/margin`: linear, `value_at_margin` at one margin below, 0 further down.
pub fn tolerance_linear(x: f64, lower: f64, margin: f64, value_at_margin: f64) -> f64 {
    if x >= lower {
        return 1.0;
    }
    let d = (lower - x) / margin;
    let v = 1.0 - d * (1.0 - value_at_margin);
    v.max(0.0)
}

/// The parts of one step's reward, for logs and tests.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RewardParts {
    pub standing: f64,
    pub upright: f64,
    pub stand: f64,
    pub moving: f64,
    pub reward: f64,
}

/// `max(0, 1 - |x - target| / margin)`: 1 at `target`, 0 at one margin from it on either side.
pub fn tolerance_band(x: f64, target: f64, margin: f64) -> f64 {
    (1.0 - (x - target).abs() / margin).max(0.0)
}

/// The reward for a torso `height` above the floor, its `torso_zz` and the `speed` along
/// the floor, for a task's `target_speed` (0: the authors' goal of at least 1 m/s).
pub fn reward(height: f64, torso_zz: f64, speed: f64, target_speed: f64) -> RewardParts {
    let standing = tolerance_gaussian(height, STAND_HEIGHT, STAND_HEIGHT / 2.0, 0.1);
    let upright = (1.0 + torso_zz) / 2.0;
    let stand = (3.0 * standing + upright) / 4.0;
    let moving = if target_speed > 0.0 {
        tolerance_band(speed, target_speed, SPEED_MARGIN)
    } else {
        tolerance_linear(speed, MOVE_SPEED, MOVE_SPEED / 2.0, 0.5)
    };
    RewardParts {
        standing,
        upright,
        stand,
        moving,
        reward: stand * (5.0 * moving + 1.0) / 6.0,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tolerances_hit_their_anchor_values() {
        assert_eq!(tolerance_gaussian(1.3, 1.0, 0.5, 0.1), 1.0);
        assert!((tolerance_gaussian(0.5, 1.0, 0.5, 0.1) - 0.1).abs() < 1e-12);
        assert!(tolerance_gaussian(0.0, 1.0, 0.5, 0.1) < 0.001);
        assert_eq!(tolerance_linear(1.5, 1.0, 0.5, 0.5), 1.0);
        assert!((tolerance_linear(0.5, 1.0, 0.5, 0.5) - 0.5).abs() < 1e-12);
        assert!((tolerance_linear(0.75, 1.0, 0.5, 0.5) - 0.75).abs() < 1e-12);
        assert_eq!(tolerance_linear(0.0, 1.0, 0.5, 0.5), 0.0);
        assert_eq!(tolerance_linear(-2.0, 1.0, 0.5, 0.5), 0.0);
    }

    #[test]
    fn reward_is_in_unit_interval_and_monotone() {
        let mut prev = -1.0;
        for i in 0..=40 {
            let v = i as f64 * 0.05;
            let r = reward(1.2, 1.0, v, 0.0).reward;
            assert!((0.0..=1.0).contains(&r));
            assert!(r >= prev);
            prev = r;
        }
        assert_eq!(reward(2.0, 1.0, 3.0, 0.0).reward, 1.0);
        assert!(reward(0.0, -1.0, -1.0, 0.0).reward < 1e-3);
    }

    #[test]
    fn a_target_speed_rewards_that_speed_and_no_other() {
        let at = |v: f64, target: f64| reward(1.2, 1.0, v, target);
        // Full reward at the target only; what was enough before (1 m/s and more) is not.
        assert_eq!(at(0.5, 0.5).reward, 1.0);
        assert!((at(0.75, 0.5).moving - 0.5).abs() < 1e-12);
        assert!((at(0.25, 0.5).moving - 0.5).abs() < 1e-12);
        assert_eq!(at(1.0, 0.5).moving, 0.0);
        assert_eq!(at(3.0, 0.5).moving, 0.0);
        // Standing in place earns half of the slowest target's move, none of a fast one's.
        assert!((at(0.0, 0.25).moving - 0.5).abs() < 1e-12);
        assert_eq!(at(0.0, 1.25).moving, 0.0);
        // Standing, upright and the weighting are the authors'.
        let (a, b) = (at(1.25, 1.25), reward(1.2, 1.0, 1.25, 0.0));
        assert_eq!((a.stand, a.reward), (b.stand, b.reward));
        for i in 0..=60 {
            let v = -1.0 + i as f64 * 0.05;
            assert!((0.0..=1.0).contains(&at(v, 0.8).reward));
        }
    }
}
