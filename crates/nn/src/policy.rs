//! The tanh-squashed Gaussian policy of soft actor-critic.
//!
//! An MLP trunk maps the input (observation, possibly with a task latent appended) to features;
//! two linear heads give the mean `mu` and the log standard deviation `log sigma`, clamped to
//! `[LOG_STD_MIN, LOG_STD_MAX]`. An action is `a = tanh(u)`, `u = mu + sigma * eps`,
//! `eps ~ N(0, I)` (reparameterized, so `a` is differentiable in the parameters), and
//!
//! `log pi(a | s) = log N(u; mu, sigma^2) - sum_i log(1 - tanh(u_i)^2)`.
//!
//! Actions live in `[-1, 1]^m`; environments rescale them to their own bounds.

use burn::Tensor;
use burn::module::Module;
use burn::tensor::Device;
use serde::{Deserialize, Serialize};

use crate::gaussian::{log_normal_from_noise, tanh_log_jacobian};
use crate::mlp::{Activation, Dense, Init};
use crate::rng::Rng;
use crate::tensor::matrix;

/// Lower clamp of `log sigma` (rlkit, PEARL).
pub const LOG_STD_MIN: f32 = -20.0;
/// Upper clamp of `log sigma`.
pub const LOG_STD_MAX: f32 = 2.0;

/// Shape of a [`TanhGaussianPolicy`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PolicyConfig {
    /// Input width (observation plus latent).
    pub input: usize,
    pub hidden: Vec<usize>,
    pub action: usize,
    pub activation: Activation,
    /// Half-width of the heads' uniform initialization.
    pub last_init: f32,
}

impl PolicyConfig {
    pub fn new(input: usize, hidden: &[usize], action: usize) -> Self {
        Self {
            input,
            hidden: hidden.to_vec(),
            action,
            activation: Activation::Relu,
            last_init: 3e-3,
        }
    }

    /// Builds the policy from `rng`.
    pub fn init(&self, rng: &mut Rng, device: &Device) -> TanhGaussianPolicy {
        assert!(
            !self.hidden.is_empty(),
            "a policy needs at least one hidden layer"
        );
        let mut hidden = Vec::new();
        let mut fan_in = self.input;
        for &h in &self.hidden {
            hidden.push(Dense::new(
                fan_in,
                h,
                Init::FanIn {
                    scale: 1.0,
                    bias: 0.1,
                },
                rng,
                device,
            ));
            fan_in = h;
        }
        let mean = Dense::new(
            fan_in,
            self.action,
            Init::Uniform(self.last_init),
            rng,
            device,
        );
        let log_std = Dense::new(
            fan_in,
            self.action,
            Init::Uniform(self.last_init),
            rng,
            device,
        );
        TanhGaussianPolicy {
            hidden,
            mean,
            log_std,
            activation: self.activation,
        }
    }
}

/// `pi(a | x)`: tanh of a diagonal Gaussian whose moments an MLP computes.
#[derive(Module, Debug)]
pub struct TanhGaussianPolicy {
    /// Shared trunk.
    pub hidden: Vec<Dense>,
    pub mean: Dense,
    pub log_std: Dense,
    #[module(skip)]
    pub activation: Activation,
}

/// A reparameterized batch of actions with everything the SAC losses need.
#[derive(Clone, Debug)]
pub struct PolicySample {
    /// `tanh(u)`, `[batch, action]`
    pub action: Tensor<2>,
    /// `log pi(action | x)`, `[batch, 1]`
    pub log_prob: Tensor<2>,
    /// `mu`, `[batch, action]`
    pub mean: Tensor<2>,
    /// clamped `log sigma`, `[batch, action]`
    pub log_std: Tensor<2>,
}

impl TanhGaussianPolicy {
    /// `(mu, log sigma)` for a batch of inputs.
    pub fn moments(&self, x: Tensor<2>) -> (Tensor<2>, Tensor<2>) {
        let mut h = x;
        for layer in &self.hidden {
            h = self.activation.apply(layer.forward(h));
        }
        let mean = self.mean.forward(h.clone());
        let log_std = self.log_std.forward(h).clamp(LOG_STD_MIN, LOG_STD_MAX);
        (mean, log_std)
    }

    /// A reparameterized sample with the given standard normal noise `eps` (`[batch, action]`,
    /// drawn by the caller from its seeded generator).
    pub fn sample_with_noise(&self, x: Tensor<2>, eps: Tensor<2>) -> PolicySample {
        let (mean, log_std) = self.moments(x);
        let u = mean.clone() + log_std.clone().exp() * eps.clone();
        let log_prob = log_normal_from_noise(eps, log_std.clone()) - tanh_log_jacobian(u.clone());
        PolicySample {
            action: u.tanh(),
            log_prob,
            mean,
            log_std,
        }
    }

    /// A reparameterized sample, noise drawn from `rng`.
    pub fn sample(&self, x: Tensor<2>, rng: &mut Rng) -> PolicySample {
        let [batch, _] = x.dims();
        let m = self.action_dim();
        let device = x.device();
        let eps = matrix(rng.normals(batch * m), batch, m, &device);
        self.sample_with_noise(x, eps)
    }

    /// The deterministic evaluation action `tanh(mu)`.
    pub fn mode(&self, x: Tensor<2>) -> Tensor<2> {
        self.moments(x).0.tanh()
    }

    pub fn action_dim(&self) -> usize {
        self.mean.dims().1
    }

    pub fn input_dim(&self) -> usize {
        self.hidden[0].dims().0
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::device::default_device;
    use crate::tensor::to_vec;

    /// The log-density of `a = tanh(u)` equals the change-of-variables density computed in f64
    /// with a numerical Jacobian: `log N(atanh a; mu, sigma) + log |d atanh(a) / da|`, the
    /// derivative by central differences.
    #[test]
    fn tanh_gaussian_log_density_matches_numerical_density() {
        let device = default_device();
        let policy = PolicyConfig::new(2, &[8], 1).init(&mut Rng::new(5, 0), &device);
        let x = matrix(vec![0.4, -0.3], 1, 2, &device);
        let (mu, ls) = policy.moments(x.clone());
        let (mu, sigma) = (to_vec(mu)[0] as f64, to_vec(ls)[0].exp() as f64);
        for &eps in &[-2.0f32, -0.5, 0.0, 0.8, 1.7] {
            let s = policy.sample_with_noise(x.clone(), matrix(vec![eps], 1, 1, &device));
            let a = to_vec(s.action)[0] as f64;
            let lp = to_vec(s.log_prob)[0] as f64;
            let u = a.atanh();
            let h = 1e-6 * (1.0 - a * a);
            let jac = ((a + h).atanh() - (a - h).atanh()) / (2.0 * h);
            let log_gauss = -0.5 * ((u - mu) / sigma).powi(2)
                - sigma.ln()
                - 0.5 * (2.0 * std::f64::consts::PI).ln();
            let numeric = log_gauss + jac.ln();
            assert!((lp - numeric).abs() < 2e-3, "eps={eps}: {lp} vs {numeric}");
        }
    }

    #[test]
    fn sample_shapes_bounds_and_mode() {
        let device = default_device();
        let policy = PolicyConfig::new(3, &[16, 16], 2).init(&mut Rng::new(1, 0), &device);
        let x = matrix(vec![0.1; 12], 4, 3, &device);
        let s = policy.sample(x.clone(), &mut Rng::new(2, 0));
        assert_eq!(s.action.dims(), [4, 2]);
        assert_eq!(s.log_prob.dims(), [4, 1]);
        assert!(to_vec(s.action).iter().all(|a| a.abs() <= 1.0));
        let m1 = to_vec(policy.mode(x.clone()));
        let m2 = to_vec(policy.mode(x));
        assert_eq!(m1, m2);
        assert_eq!(policy.input_dim(), 3);
    }
}
