//! Running moments for the input and return normalization of the on-policy agents (what
//! OpenAI baselines' `VecNormalize` does and the PPO, RL^2 and VariBAD reference code uses).
//!
//! Moments are merged batch by batch with Chan et al.'s parallel update, in `f64`:
//!
//! ```text
//! delta = mean_b - mean,  n' = n + n_b
//! mean' = mean + delta n_b / n'
//! var'  = (var n + var_b n_b + delta^2 n n_b / n') / n'
//! ```
//!
//! starting from `n = 1e-4`, `mean = 0`, `var = 1`, as baselines does, so the first batch
//! dominates at once and nothing is divided by zero.

use serde::{Deserialize, Serialize};

/// Per-dimension running mean and variance.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RunningMoments {
    pub count: f64,
    pub mean: Vec<f64>,
    pub var: Vec<f64>,
}

/// Normalized inputs are clipped to `[-CLIP, CLIP]` (baselines' default).
pub const CLIP: f32 = 10.0;
/// Added to the variance before the square root.
pub const EPS: f64 = 1e-8;

impl RunningMoments {
    pub fn new(dim: usize) -> Self {
        Self {
            count: 1e-4,
            mean: vec![0.0; dim],
            var: vec![1.0; dim],
        }
    }

    pub fn dim(&self) -> usize {
        self.mean.len()
    }

    /// Merges the rows of `data` (`[n, dim]`, row-major).
    pub fn update(&mut self, data: &[f32]) {
        let d = self.dim();
        assert_eq!(data.len() % d.max(1), 0, "moments: ragged batch");
        let n = data.len() / d.max(1);
        if n == 0 || d == 0 {
            return;
        }
        let mut mean_b = vec![0.0; d];
        for row in data.chunks(d) {
            for (m, &x) in mean_b.iter_mut().zip(row) {
                *m += x as f64;
            }
        }
        mean_b.iter_mut().for_each(|m| *m /= n as f64);
        let mut var_b = vec![0.0; d];
        for row in data.chunks(d) {
            for ((v, &x), m) in var_b.iter_mut().zip(row).zip(&mean_b) {
                *v += (x as f64 - m).powi(2);
            }
        }
        var_b.iter_mut().for_each(|v| *v /= n as f64);
        let (na, nb) = (self.count, n as f64);
        let total = na + nb;
        for j in 0..d {
            let delta = mean_b[j] - self.mean[j];
            self.mean[j] += delta * nb / total;
            self.var[j] =
                (self.var[j] * na + var_b[j] * nb + delta * delta * na * nb / total) / total;
        }
        self.count = total;
    }

    /// `clip((x - mean) / sqrt(var + eps))` in place, row by row.
    pub fn normalize(&self, data: &mut [f32]) {
        let d = self.dim();
        for row in data.chunks_mut(d.max(1)) {
            for ((x, m), v) in row.iter_mut().zip(&self.mean).zip(&self.var) {
                *x = (((*x as f64 - m) / (v + EPS).sqrt()) as f32).clamp(-CLIP, CLIP);
            }
        }
    }

    /// `x / sqrt(var + eps)` for a one-dimensional statistic (the return scale), no centring.
    pub fn scale(&self, x: f32) -> f32 {
        (x as f64 / (self.var[0] + EPS).sqrt()) as f32
    }
}

/// The discounted-return accumulators that baselines scales rewards by: per environment,
/// `G <- g G + r`, reset at the end of each trial; the running variance of `G` is the scale.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ReturnScale {
    pub moments: RunningMoments,
    pub returns: Vec<f64>,
    pub gamma: f64,
}

impl ReturnScale {
    pub fn new(envs: usize, gamma: f64) -> Self {
        Self {
            moments: RunningMoments::new(1),
            returns: vec![0.0; envs],
            gamma,
        }
    }

    /// Records one step of rewards (one per environment) and returns them scaled; `ends[e]`
    /// resets environment `e`'s accumulator after this step.
    pub fn step(&mut self, rewards: &[f32], ends: &[bool]) -> Vec<f32> {
        let g: Vec<f32> = self
            .returns
            .iter_mut()
            .zip(rewards)
            .map(|(acc, &r)| {
                *acc = *acc * self.gamma + r as f64;
                *acc as f32
            })
            .collect();
        self.moments.update(&g);
        for (acc, &e) in self.returns.iter_mut().zip(ends) {
            if e {
                *acc = 0.0;
            }
        }
        rewards.iter().map(|&r| self.moments.scale(r)).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn batched_moments_equal_the_two_pass_moments() {
        let data: Vec<f32> = (0..60)
            .map(|i| ((i * 37) % 11) as f32 * 0.5 - 2.0)
            .collect();
        let mut m = RunningMoments::new(3);
        for chunk in data.chunks(9 * 3).chain(data[54..].chunks(6)) {
            m.update(chunk);
        }
        // Two-pass over everything merged (the first 54 values, then the last 6 again).
        let mut all = data[..54].to_vec();
        all.extend_from_slice(&data[54..]);
        all.extend_from_slice(&data[54..]);
        for j in 0..3 {
            let xs: Vec<f64> = all.chunks(3).map(|r| r[j] as f64).collect();
            let mean = xs.iter().sum::<f64>() / xs.len() as f64;
            let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / xs.len() as f64;
            assert!((m.mean[j] - mean).abs() < 1e-4, "{} {mean}", m.mean[j]);
            assert!((m.var[j] - var).abs() < 1e-3, "{} {var}", m.var[j]);
        }
        let mut x = vec![m.mean[0] as f32, 1e9, -1e9];
        m.normalize(&mut x);
        assert!(x[0].abs() < 1e-5);
        assert_eq!((x[1], x[2]), (CLIP, -CLIP));
    }

    #[test]
    fn return_scale_divides_by_the_spread_of_discounted_returns() {
        let mut s = ReturnScale::new(1, 0.5);
        let mut last = 0.0;
        for t in 0..200 {
            last = s.step(&[4.0], &[t % 10 == 9])[0];
        }
        // G cycles through 4, 6, 7, 7.5, ...: spread about 1, so a reward of 4 scales to ~4.
        let sd = s.moments.var[0].sqrt();
        assert!(sd > 0.5 && sd < 2.0, "{sd}");
        assert!((last - (4.0 / sd) as f32).abs() < 1e-3);
    }
}
