//! Diagonal Gaussians on batches: log-densities, the tanh change of variables, KL to the standard
//! normal, and the normalized product of Gaussian factors (PEARL's posterior).
//!
//! All functions work row-wise on `[batch, dim]` tensors and return `[batch, 1]` where they reduce
//! over the dimension.

use burn::Tensor;
use burn::tensor::activation::softplus;

/// `log(2 pi) / 2`
pub const HALF_LOG_2PI: f32 = 0.918_938_5;

/// `log N(x; mu, diag(exp(log_std))^2)` summed over the last dimension:
/// `sum_i [ -((x_i - mu_i) / sigma_i)^2 / 2 - log sigma_i - log(2 pi) / 2 ]`.
pub fn log_normal(x: Tensor<2>, mean: Tensor<2>, log_std: Tensor<2>) -> Tensor<2> {
    let z = (x - mean) / log_std.clone().exp();
    (z.square().mul_scalar(-0.5) - log_std)
        .sub_scalar(HALF_LOG_2PI)
        .sum_dim(1)
}

/// The same density with the noise `eps = (x - mu) / sigma` already known (the reparameterized
/// sample): `sum_i [ -eps_i^2 / 2 - log sigma_i - log(2 pi) / 2 ]`. Cheaper and exact.
pub fn log_normal_from_noise(eps: Tensor<2>, log_std: Tensor<2>) -> Tensor<2> {
    (eps.square().mul_scalar(-0.5) - log_std)
        .sub_scalar(HALF_LOG_2PI)
        .sum_dim(1)
}

/// `sum_i log(1 - tanh(u_i)^2)`, the log-Jacobian of `a = tanh(u)`, in the stable form
/// `log(1 - tanh(u)^2) = 2 (log 2 - u - softplus(-2u))`, which has no cancellation for large `|u|`.
pub fn tanh_log_jacobian(u: Tensor<2>) -> Tensor<2> {
    let sp = softplus(u.clone().mul_scalar(-2.0), 1.0);
    (u.neg() - sp)
        .add_scalar(std::f32::consts::LN_2)
        .mul_scalar(2.0)
        .sum_dim(1)
}

/// `KL( N(mu, diag(var)) || N(0, I) ) = sum_i (var_i + mu_i^2 - 1 - log var_i) / 2`, per row.
pub fn kl_to_standard_normal(mean: Tensor<2>, var: Tensor<2>) -> Tensor<2> {
    (var.clone() + mean.square() - var.log())
        .sub_scalar(1.0)
        .mul_scalar(0.5)
        .sum_dim(1)
}

/// Normalized product of the prior `N(0, I)` and `n` Gaussian factors `N(mu_k, diag(var_k))`, for
/// each of `tasks` independent groups.
///
/// With precisions `lambda_k = 1 / var_k` the product is Gaussian with
/// `var = 1 / (1 + sum_k lambda_k)` and `mu = var * sum_k lambda_k mu_k`
/// (the prior contributes precision 1 and mean 0).
///
/// `mean`, `var`: `[tasks, n, dim]`. Returns `(mu, var)` of shape `[tasks, dim]`. With `n = 0`
/// factors this is the prior itself.
pub fn product_with_prior(mean: Tensor<3>, var: Tensor<3>) -> (Tensor<2>, Tensor<2>) {
    let precision = var.recip();
    let total = precision.clone().sum_dim(1).add_scalar(1.0);
    let weighted = (precision * mean).sum_dim(1);
    let post_var = total.recip();
    let post_mean = weighted * post_var.clone();
    (post_mean.squeeze_dim(1), post_var.squeeze_dim(1))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::device::default_device;
    use crate::tensor::{matrix, to_vec};
    use burn::tensor::TensorData;

    #[test]
    fn log_normal_matches_scalar_formula() {
        let d = default_device();
        let x = matrix(vec![0.3, -1.2], 1, 2, &d);
        let m = matrix(vec![0.1, 0.5], 1, 2, &d);
        let ls = matrix(vec![-0.7, 0.2], 1, 2, &d);
        let got = to_vec(log_normal(x, m, ls))[0];
        let want: f32 = [(0.3f32, 0.1f32, -0.7f32), (-1.2, 0.5, 0.2)]
            .iter()
            .map(|&(x, m, ls)| -0.5 * ((x - m) / ls.exp()).powi(2) - ls - HALF_LOG_2PI)
            .sum();
        assert!((got - want).abs() < 1e-5, "{got} vs {want}");
    }

    #[test]
    fn tanh_jacobian_is_stable_and_exact() {
        let d = default_device();
        let us = vec![-30.0, -3.0, -0.5, 0.0, 0.7, 4.0, 25.0];
        let n = us.len();
        let got = to_vec(tanh_log_jacobian(matrix(us.clone(), n, 1, &d)));
        for (u, g) in us.iter().zip(got) {
            let u = *u as f64;
            // log(1 - tanh^2) = log(sech^2) = -2 log cosh u, in f64 via a stable cosh.
            let want = -2.0 * (u.abs() + (-2.0 * u.abs()).exp().ln_1p() - std::f64::consts::LN_2);
            assert!(g.is_finite());
            assert!(
                (g as f64 - want).abs() < 1e-4 * (1.0 + want.abs()),
                "u={u}: {g} vs {want}"
            );
        }
    }

    #[test]
    fn kl_is_zero_at_the_prior_and_matches_formula() {
        let d = default_device();
        let kl0 = to_vec(kl_to_standard_normal(
            matrix(vec![0.0; 3], 1, 3, &d),
            matrix(vec![1.0; 3], 1, 3, &d),
        ))[0];
        assert!(kl0.abs() < 1e-7);
        let kl = to_vec(kl_to_standard_normal(
            matrix(vec![1.0, -2.0], 1, 2, &d),
            matrix(vec![0.5, 3.0], 1, 2, &d),
        ))[0];
        let want = 0.5 * ((0.5 + 1.0 - 1.0 - 0.5f32.ln()) + (3.0 + 4.0 - 1.0 - 3.0f32.ln()));
        assert!((kl - want).abs() < 1e-5);
    }

    /// Closed form in one dimension: multiply densities explicitly on a grid and compare moments.
    #[test]
    fn product_of_gaussians_matches_closed_form_and_numerical_product() {
        let d = default_device();
        // Two tasks, three factors, two dims.
        let mus = [
            [[0.5f32, -1.0], [1.5, 0.0], [-0.2, 2.0]],
            [[0.0, 0.0], [3.0, -3.0], [1.0, 1.0]],
        ];
        let vars = [
            [[0.5f32, 2.0], [1.0, 0.3], [4.0, 1.0]],
            [[0.1, 10.0], [2.0, 2.0], [0.5, 0.25]],
        ];
        let flat =
            |a: &[[[f32; 2]; 3]; 2]| a.iter().flatten().flatten().copied().collect::<Vec<_>>();
        let mean = Tensor::<3>::from_data(TensorData::new(flat(&mus), [2, 3, 2]), &d);
        let var = Tensor::<3>::from_data(TensorData::new(flat(&vars), [2, 3, 2]), &d);
        let (pm, pv) = product_with_prior(mean, var);
        let (pm, pv) = (to_vec(pm), to_vec(pv));
        for t in 0..2 {
            for j in 0..2 {
                // Closed form.
                let prec: f64 = 1.0 + (0..3).map(|k| 1.0 / vars[t][k][j] as f64).sum::<f64>();
                let mu: f64 = (0..3)
                    .map(|k| mus[t][k][j] as f64 / vars[t][k][j] as f64)
                    .sum::<f64>()
                    / prec;
                assert!((pv[t * 2 + j] as f64 - 1.0 / prec).abs() < 1e-5);
                assert!((pm[t * 2 + j] as f64 - mu).abs() < 1e-5);
                // Numerical: the normalized pointwise product on a fine grid has these moments.
                let (mut z, mut m1, mut m2) = (0.0f64, 0.0f64, 0.0f64);
                let n = 200_000;
                for i in 0..n {
                    let x = -12.0 + 24.0 * (i as f64 + 0.5) / n as f64;
                    let mut logp = -0.5 * x * x;
                    for k in 0..3 {
                        let (m, v) = (mus[t][k][j] as f64, vars[t][k][j] as f64);
                        logp -= 0.5 * (x - m).powi(2) / v;
                    }
                    let p = logp.exp();
                    z += p;
                    m1 += p * x;
                    m2 += p * x * x;
                }
                let (mean_num, var_num) = (m1 / z, m2 / z - (m1 / z).powi(2));
                assert!((mean_num - mu).abs() < 1e-4, "mean {mean_num} vs {mu}");
                assert!(
                    (var_num - 1.0 / prec).abs() < 1e-4,
                    "var {var_num} vs {}",
                    1.0 / prec
                );
            }
        }
    }
}
