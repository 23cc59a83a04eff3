//! PEARL's permutation-invariant context encoder.
//!
//! Each context transition `c_n = (s, a, r, s')` of a task passes through an MLP that outputs a
//! Gaussian factor `Psi(z | c_n) = N(mu_n, diag(sigma_n^2))` (variance through a softplus). The
//! posterior is the normalized product of the factors and the prior,
//! `q(z | c_1..N) ∝ N(0, I) prod_n Psi(z | c_n)` (see [`product_with_prior`]), which does not
//! depend on the order of the transitions. Its KL divergence to `N(0, I)` regularizes the
//! encoder.

use burn::Tensor;
use burn::module::Module;
use burn::tensor::Device;
use burn::tensor::activation::softplus;
use serde::{Deserialize, Serialize};

use crate::gaussian::{kl_to_standard_normal, product_with_prior};
use crate::mlp::{Mlp, MlpConfig};
use crate::rng::Rng;
use crate::tensor::matrix;

/// Variances below this are clamped, so that one very confident factor cannot make the
/// posterior precision infinite (PEARL uses the same floor).
pub const MIN_VAR: f32 = 1e-7;

/// Shape of a [`ContextEncoder`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EncoderConfig {
    /// Width of one context transition, `2 obs + act + 1` for `(s, a, r, s')`.
    pub input: usize,
    pub hidden: Vec<usize>,
    /// Latent dimension `d`.
    pub latent: usize,
}

impl EncoderConfig {
    pub fn new(input: usize, hidden: &[usize], latent: usize) -> Self {
        Self {
            input,
            hidden: hidden.to_vec(),
            latent,
        }
    }

    pub fn init(&self, rng: &mut Rng, device: &Device) -> ContextEncoder {
        ContextEncoder {
            net: MlpConfig::new(self.input, &self.hidden, 2 * self.latent).init(rng, device),
            latent: self.latent,
        }
    }
}

/// `c -> (mu, sigma^2)` per transition, combined into a posterior per task.
#[derive(Module, Debug)]
pub struct ContextEncoder {
    pub net: Mlp,
    #[module(skip)]
    pub latent: usize,
}

/// A diagonal Gaussian belief per task: `mean`, `var` of shape `[tasks, d]`.
#[derive(Clone, Debug)]
pub struct Posterior {
    pub mean: Tensor<2>,
    pub var: Tensor<2>,
}

impl ContextEncoder {
    /// The factors `(mu_n, sigma_n^2)` of each row, `[rows, d]` each.
    pub fn factors(&self, context: Tensor<2>) -> (Tensor<2>, Tensor<2>) {
        let out = self.net.forward(context);
        let d = self.latent;
        let mean = out.clone().narrow(1, 0, d);
        let var = softplus(out.narrow(1, d, d), 1.0).clamp_min(MIN_VAR);
        (mean, var)
    }

    /// The posterior of each of `tasks` tasks from a task-major context batch
    /// (`[tasks * n, width]`, rows `k n .. (k+1) n` from task `k`).
    pub fn posterior(&self, context: Tensor<2>, tasks: usize) -> Posterior {
        let [rows, _] = context.dims();
        assert!(
            tasks > 0 && rows % tasks == 0,
            "context rows {rows} not divisible by {tasks} tasks"
        );
        let n = rows / tasks;
        let d = self.latent;
        let (mean, var) = self.factors(context);
        let (mean, var) =
            product_with_prior(mean.reshape([tasks, n, d]), var.reshape([tasks, n, d]));
        Posterior { mean, var }
    }
}

impl Posterior {
    /// `N(0, I)` for `tasks` tasks.
    pub fn prior(tasks: usize, latent: usize, device: &Device) -> Self {
        Self {
            mean: Tensor::zeros([tasks, latent], device),
            var: Tensor::ones([tasks, latent], device),
        }
    }

    /// `z = mu + sigma * eps` (reparameterized, so gradients reach the encoder), `[tasks, d]`.
    pub fn sample(&self, rng: &mut Rng) -> Tensor<2> {
        let [t, d] = self.mean.dims();
        let eps = matrix(rng.normals(t * d), t, d, &self.mean.device());
        self.mean.clone() + self.var.clone().sqrt() * eps
    }

    /// `KL(q || N(0, I))` per task, `[tasks, 1]`.
    pub fn kl(&self) -> Tensor<2> {
        kl_to_standard_normal(self.mean.clone(), self.var.clone())
    }

    pub fn tasks(&self) -> usize {
        self.mean.dims()[0]
    }

    /// Each task's latent repeated for its `n` rows, `[tasks * n, d]`, to append to a task-major
    /// batch of observations.
    pub fn repeat_rows(z: Tensor<2>, n: usize) -> Tensor<2> {
        let [t, d] = z.dims();
        z.unsqueeze_dim::<3>(1).repeat_dim(1, n).reshape([t * n, d])
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::device::default_device;
    use crate::tensor::to_vec;

    #[test]
    fn posterior_is_the_product_of_the_factors_and_permutation_invariant() {
        let d = default_device();
        let enc = EncoderConfig::new(4, &[16], 3).init(&mut Rng::new(0, 0), &d);
        let rows = Rng::new(1, 0).normals(2 * 5 * 4);
        let ctx = matrix(rows.clone(), 10, 4, &d);
        let post = enc.posterior(ctx.clone(), 2);
        assert_eq!(post.mean.dims(), [2, 3]);
        // Against the closed form from the factors.
        let (m, v) = enc.factors(ctx);
        let (m, v) = (to_vec(m), to_vec(v));
        let (pm, pv) = (to_vec(post.mean.clone()), to_vec(post.var.clone()));
        for t in 0..2 {
            for j in 0..3 {
                let prec = 1.0 + (0..5).map(|k| 1.0 / v[(t * 5 + k) * 3 + j]).sum::<f32>();
                let mu = (0..5)
                    .map(|k| m[(t * 5 + k) * 3 + j] / v[(t * 5 + k) * 3 + j])
                    .sum::<f32>()
                    / prec;
                assert!((pv[t * 3 + j] - 1.0 / prec).abs() < 1e-5);
                assert!((pm[t * 3 + j] - mu).abs() < 1e-5);
            }
        }
        // Reverse the order of task 0's rows: same posterior.
        let mut perm = Vec::new();
        for k in (0..5).rev() {
            perm.extend_from_slice(&rows[k * 4..(k + 1) * 4]);
        }
        perm.extend_from_slice(&rows[20..]);
        let post2 = enc.posterior(matrix(perm, 10, 4, &d), 2);
        for (a, b) in pm.iter().zip(to_vec(post2.mean)) {
            assert!((a - b).abs() < 1e-6);
        }
        // More data, more confidence: the posterior variance is below the prior's.
        assert!(pv.iter().all(|&v| v < 1.0));
        assert_eq!(post.kl().dims(), [2, 1]);
        assert!(
            to_vec(Posterior::prior(2, 3, &d).kl())
                .iter()
                .all(|k| k.abs() < 1e-7)
        );
    }

    #[test]
    fn repeat_rows_is_task_major() {
        let d = default_device();
        let z = matrix(vec![1.0, 2.0, 3.0, 4.0], 2, 2, &d);
        assert_eq!(
            to_vec(Posterior::repeat_rows(z, 3)),
            vec![1.0, 2.0, 1.0, 2.0, 1.0, 2.0, 3.0, 4.0, 3.0, 4.0, 3.0, 4.0]
        );
    }

    #[test]
    fn kl_gradient_reaches_the_encoder() {
        let d = default_device();
        let enc = EncoderConfig::new(4, &[8], 2).init(&mut Rng::new(0, 0), &d);
        let post = enc.posterior(matrix(Rng::new(1, 0).normals(12), 3, 4, &d), 1);
        let z = post.sample(&mut Rng::new(2, 0));
        let loss = post.kl().sum() + z.square().sum();
        let grads = loss.backward();
        assert!(enc.net.last.weight.val().grad(&grads).is_some());
    }
}
