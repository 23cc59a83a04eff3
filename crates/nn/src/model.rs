//! The latent-conditioned model of TRMRL: `s' = s + delta_scale * f_theta(s, a, z)` and
//! `r = R_theta(s, a, z)` (DESIGN.md section 4).
//!
//! Two MLPs on the concatenation `[s, a, z]`: one for the state change, one for the reward. The
//! residual form `s + f` makes "nothing changes" the easy prediction; the authors scale `f` by
//! the control period, which is `delta_scale` here.
//!
//! The deterministic model is the default, as in the authors' code. With `gaussian = true` the
//! transition network also outputs `log sigma` per state coordinate and the next state is
//! `s + delta_scale * (mu + sigma * eps)`, `eps ~ N(0, I)`, so that a loss can take the
//! expectation of a value over the model's next state by (reparameterized) sampling.

use burn::Tensor;
use burn::module::Module;
use burn::tensor::Device;
use serde::{Deserialize, Serialize};

use crate::gaussian::log_normal;
use crate::mlp::{Mlp, MlpConfig};
use crate::rng::Rng;

/// Clamp of the Gaussian model's `log sigma` (state-change units).
pub const MODEL_LOG_STD: (f32, f32) = (-10.0, 2.0);

/// Shape of a [`LatentModel`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ModelConfig {
    /// Hidden widths of the transition and of the reward network (authors: 3 x 128).
    pub hidden: Vec<usize>,
    /// Gaussian transition (mean and log-std) instead of a deterministic one.
    pub gaussian: bool,
    /// `s' = s + delta_scale * f`.
    pub delta_scale: f32,
}

impl Default for ModelConfig {
    fn default() -> Self {
        Self {
            hidden: vec![128, 128, 128],
            gaussian: false,
            delta_scale: 1.0,
        }
    }
}

impl ModelConfig {
    /// A model for `obs`-dimensional states, `act`-dimensional actions and `latent`-dimensional
    /// task latents.
    pub fn init(
        &self,
        obs: usize,
        act: usize,
        latent: usize,
        rng: &mut Rng,
        device: &Device,
    ) -> LatentModel {
        let input = obs + act + latent;
        let out = if self.gaussian { 2 * obs } else { obs };
        // The default last-layer init (+-3e-3) starts the model at "no change, zero reward".
        LatentModel {
            transition: MlpConfig::new(input, &self.hidden, out).init(rng, device),
            reward: MlpConfig::new(input, &self.hidden, 1).init(rng, device),
            obs,
            gaussian: self.gaussian,
            delta_scale: self.delta_scale,
        }
    }
}

/// `M_theta,z = <T_theta,z, R_theta,z>`.
#[derive(Module, Debug)]
pub struct LatentModel {
    pub transition: Mlp,
    pub reward: Mlp,
    #[module(skip)]
    pub obs: usize,
    #[module(skip)]
    pub gaussian: bool,
    #[module(skip)]
    pub delta_scale: f32,
}

/// One batch of predictions.
#[derive(Clone, Debug)]
pub struct Prediction {
    /// Mean next state `s + delta_scale * mu`, `[n, obs]`.
    pub next_mean: Tensor<2>,
    /// `log sigma` of the state change (Gaussian model only), `[n, obs]`.
    pub log_std: Option<Tensor<2>>,
    /// `R_theta(s, a, z)`, `[n, 1]`.
    pub reward: Tensor<2>,
}

impl LatentModel {
    /// Predictions for states `s` `[n, obs]`, actions `a` `[n, act]`, latents `z` `[n, d]`.
    pub fn predict(&self, s: Tensor<2>, a: Tensor<2>, z: Tensor<2>) -> Prediction {
        let x = Tensor::cat(vec![s.clone(), a, z], 1);
        let out = self.transition.forward(x.clone());
        let reward = self.reward.forward(x);
        let (mu, log_std) = if self.gaussian {
            let mu = out.clone().narrow(1, 0, self.obs);
            let ls = out
                .narrow(1, self.obs, self.obs)
                .clamp(MODEL_LOG_STD.0, MODEL_LOG_STD.1);
            (mu, Some(ls))
        } else {
            (out, None)
        };
        Prediction {
            next_mean: s + mu.mul_scalar(self.delta_scale),
            log_std,
            reward,
        }
    }
}

impl Prediction {
    /// A next state: the mean for the deterministic model, `mean + delta_scale * sigma * eps`
    /// for the Gaussian one (`eps` `[n, obs]` standard normal, from the caller's generator).
    pub fn next_state(&self, eps: impl FnOnce() -> Tensor<2>, delta_scale: f32) -> Tensor<2> {
        match &self.log_std {
            None => self.next_mean.clone(),
            Some(ls) => self.next_mean.clone() + (ls.clone().exp() * eps()).mul_scalar(delta_scale),
        }
    }

    /// Squared-error (deterministic) or negative log-likelihood (Gaussian) of the observed next
    /// state, plus the squared reward error, per row `[n, 1]`: the least-squares / likelihood
    /// loss of the paper's eq. `model-loss-naive`.
    pub fn fit_error(&self, next: Tensor<2>, reward: Tensor<2>, delta_scale: f32) -> Tensor<2> {
        let state = match &self.log_std {
            None => (next - self.next_mean.clone()).square().sum_dim(1),
            // Density of the state change in units of f: (s' - s) / delta_scale.
            Some(ls) => log_normal(
                next.div_scalar(delta_scale),
                self.next_mean.clone().div_scalar(delta_scale),
                ls.clone(),
            )
            .neg(),
        };
        state + (reward - self.reward.clone()).square()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::device::default_device;
    use crate::tensor::{matrix, to_vec};

    #[test]
    fn starts_near_identity_and_has_the_right_shapes() {
        let d = default_device();
        for gaussian in [false, true] {
            let cfg = ModelConfig {
                hidden: vec![16],
                gaussian,
                delta_scale: 0.5,
            };
            let m = cfg.init(3, 2, 4, &mut Rng::new(0, 0), &d);
            let mut rng = Rng::new(1, 0);
            let s = matrix(rng.normals(15), 5, 3, &d);
            let p = m.predict(
                s.clone(),
                matrix(rng.normals(10), 5, 2, &d),
                matrix(rng.normals(20), 5, 4, &d),
            );
            assert_eq!(p.next_mean.dims(), [5, 3]);
            assert_eq!(p.reward.dims(), [5, 1]);
            assert_eq!(p.log_std.is_some(), gaussian);
            for (a, b) in to_vec(p.next_mean.clone()).iter().zip(to_vec(s.clone())) {
                assert!((a - b).abs() < 0.05, "{a} vs {b}");
            }
            let err = p.fit_error(s.clone(), p.reward.clone(), 0.5);
            assert_eq!(err.dims(), [5, 1]);
            if !gaussian {
                assert!(to_vec(err).iter().all(|e| *e < 1e-2));
            }
        }
    }
}
