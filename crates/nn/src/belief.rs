//! VariBAD's variational parts (Zintgraf et al., 2020): a recurrent encoder of a trial's
//! transitions to a diagonal Gaussian *belief* over a latent task variable `m`, and decoders
//! that predict transitions from a sample of `m`.
//!
//! ```text
//! encoder   e_t = [relu(a_t W_a + b_a), relu(s_{t+1} W_s + b_s), relu(r_{t+1} W_r + b_r)]
//!           h_{t+1} = GRU(e_t, h_t),  h_0 = 0
//!           q_t(m) = N(mu(h_t), diag exp(logvar(h_t)))          (q_0: the prior, from h_0 = 0)
//! decoder   y = MLP_relu([m, relu(x_1 V_1 + c_1), ..., relu(x_k V_k + c_k)])
//!           state decoder:  x = (s_t, a_t)            -> y = s_{t+1}
//!           reward decoder: x = (s_{t+1}, s_t, a_t)   -> y = r_{t+1}
//! ```
//!
//! The layout is the reference code's (lmzintgraf/varibad, `models/encoder.py`,
//! `models/decoder.py`): one ReLU embedding per input, no layers between the embeddings and the
//! GRU or between the GRU and the Gaussian heads, and the prior read from a zero state. Every
//! dense layer is drawn as PyTorch's `nn.Linear` draws it (`U[-1/sqrt(in), 1/sqrt(in)]` for
//! weights and biases), from the seeded host generator.

use burn::Tensor;
use burn::module::Module;
use burn::tensor::Device;
use burn::tensor::activation::relu;

use crate::gru::Gru;
use crate::mlp::{Dense, Init, Mlp, MlpConfig};
use crate::rng::Rng;

/// A dense layer with PyTorch's `nn.Linear` initialization (weights and biases from
/// `U[-1/sqrt(in), 1/sqrt(in)]`).
pub fn linear(input: usize, output: usize, rng: &mut Rng, device: &Device) -> Dense {
    Dense::new(
        input,
        output,
        Init::Uniform(1.0 / (input as f32).sqrt()),
        rng,
        device,
    )
}

/// Widths of the encoder's embeddings (the decoders reuse the state and action widths).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EmbedSizes {
    pub state: usize,
    pub action: usize,
    pub reward: usize,
}

/// The trajectory encoder: embeddings, GRU, and the belief's mean and log-variance heads.
#[derive(Module, Debug)]
pub struct BeliefEncoder {
    pub action: Dense,
    pub state: Dense,
    pub reward: Dense,
    pub gru: Gru,
    pub mean: Dense,
    pub log_var: Dense,
}

impl BeliefEncoder {
    pub fn new(
        obs: usize,
        act: usize,
        sizes: EmbedSizes,
        hidden: usize,
        latent: usize,
        rng: &mut Rng,
        device: &Device,
    ) -> Self {
        let action = linear(act, sizes.action, rng, device);
        let state = linear(obs, sizes.state, rng, device);
        let reward = linear(1, sizes.reward, rng, device);
        let gru = Gru::new(
            sizes.action + sizes.state + sizes.reward,
            hidden,
            rng,
            device,
        );
        let mean = linear(hidden, latent, rng, device);
        let log_var = linear(hidden, latent, rng, device);
        Self {
            action,
            state,
            reward,
            gru,
            mean,
            log_var,
        }
    }

    pub fn hidden(&self) -> usize {
        self.gru.hidden()
    }

    pub fn latent(&self) -> usize {
        self.mean.dims().1
    }

    /// `e_t` for rows of `(a_t, s_{t+1}, r_{t+1})`: `[n, A]`, `[n, O]`, `[n, 1]`.
    fn embed(&self, a: Tensor<2>, s_next: Tensor<2>, r: Tensor<2>) -> Tensor<2> {
        Tensor::cat(
            vec![
                relu(self.action.forward(a)),
                relu(self.state.forward(s_next)),
                relu(self.reward.forward(r)),
            ],
            1,
        )
    }

    /// `h_{t+1}` from `h_t` and one transition per row.
    pub fn step(&self, a: Tensor<2>, s_next: Tensor<2>, r: Tensor<2>, h: Tensor<2>) -> Tensor<2> {
        self.gru.step(self.embed(a, s_next, r), h)
    }

    /// The belief `(mu, logvar)` `[n, L]` of states `h` `[n, H]`.
    pub fn belief(&self, h: Tensor<2>) -> (Tensor<2>, Tensor<2>) {
        (self.mean.forward(h.clone()), self.log_var.forward(h))
    }

    /// Beliefs along `b` whole trials of `t` transitions: `a` `[b, t, A]`, `s_next` `[b, t, O]`,
    /// `r` `[b, t, 1]`. Returns `(mu, logvar)` `[b (t + 1), L]`, trial-major, row `k (t + 1)`
    /// the prior `q_0` of trial `k` and row `k (t + 1) + j` the belief after `j` transitions.
    pub fn beliefs(&self, a: Tensor<3>, s_next: Tensor<3>, r: Tensor<3>) -> (Tensor<2>, Tensor<2>) {
        let [b, t, na] = a.dims();
        let no = s_next.dims()[2];
        let e = self.embed(
            a.reshape([b * t, na]),
            s_next.reshape([b * t, no]),
            r.reshape([b * t, 1]),
        );
        let width = e.dims()[1];
        let n = self.hidden();
        let device = e.device();
        let h0 = Tensor::<2>::zeros([b, n], &device);
        let hs = self.gru.forward_seq(e.reshape([b, t, width]), h0, None);
        let all = Tensor::cat(vec![Tensor::<3>::zeros([b, 1, n], &device), hs], 1);
        self.belief(all.reshape([b * (t + 1), n]))
    }
}

/// A decoder of one quantity from a latent sample and embedded inputs.
#[derive(Module, Debug)]
pub struct Decoder {
    pub embeds: Vec<Dense>,
    pub mlp: Mlp,
}

impl Decoder {
    /// Inputs of widths `inputs`, each embedded to the matching width of `embeds`, then
    /// `layers` ReLU units and `output` outputs.
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        latent: usize,
        inputs: &[usize],
        embeds: &[usize],
        layers: &[usize],
        output: usize,
        rng: &mut Rng,
        device: &Device,
    ) -> Self {
        assert_eq!(
            inputs.len(),
            embeds.len(),
            "one embedding per decoder input"
        );
        let embeds: Vec<Dense> = inputs
            .iter()
            .zip(embeds)
            .map(|(&i, &e)| linear(i, e, rng, device))
            .collect();
        let width = latent + embeds.iter().map(|d| d.dims().1).sum::<usize>();
        let mut cfg = MlpConfig::new(width, layers, output);
        cfg.hidden_bias = 0.0;
        cfg.last_init = 1.0 / (*layers.last().unwrap_or(&width) as f32).sqrt();
        Self {
            embeds,
            mlp: cfg.init(rng, device),
        }
    }

    /// Predictions `[n, output]` for latent samples `m` `[n, L]` and the inputs `[n, in_k]`.
    pub fn forward(&self, m: Tensor<2>, inputs: Vec<Tensor<2>>) -> Tensor<2> {
        assert_eq!(inputs.len(), self.embeds.len(), "decoder inputs");
        let mut parts = vec![m];
        parts.extend(
            self.embeds
                .iter()
                .zip(inputs)
                .map(|(e, x)| relu(e.forward(x))),
        );
        self.mlp.forward(Tensor::cat(parts, 1))
    }
}

/// `KL(N(mu_1, diag e^{lv_1}) || N(mu_0, diag e^{lv_0}))` per row `[n, 1]`:
/// `0.5 sum_j (lv_0 - lv_1 - 1 + e^{lv_1 - lv_0} + (mu_1 - mu_0)^2 e^{-lv_0})`.
pub fn kl_diag(mu1: Tensor<2>, lv1: Tensor<2>, mu0: Tensor<2>, lv0: Tensor<2>) -> Tensor<2> {
    let ratio = (lv1.clone() - lv0.clone()).exp();
    let d2 = (mu1 - mu0).square() * lv0.clone().neg().exp();
    ((lv0 - lv1).add_scalar(-1.0) + ratio + d2)
        .sum_dim(1)
        .mul_scalar(0.5)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::device::default_device;
    use crate::tensor::{matrix, to_vec};

    /// The beliefs of a whole trial equal those of stepping the encoder transition by
    /// transition, and the first one is the prior of a zero state.
    #[test]
    fn trial_beliefs_match_stepping() {
        let d = default_device();
        let mut rng = Rng::new(3, 0);
        let sizes = EmbedSizes {
            state: 5,
            action: 4,
            reward: 3,
        };
        let enc = BeliefEncoder::new(2, 1, sizes, 6, 3, &mut rng, &d);
        let (b, t) = (2, 4);
        let a: Vec<f32> = (0..b * t).map(|_| rng.uniform(-1.0, 1.0)).collect();
        let s: Vec<f32> = (0..b * t * 2).map(|_| rng.uniform(-1.0, 1.0)).collect();
        let r: Vec<f32> = (0..b * t).map(|_| rng.uniform(-1.0, 1.0)).collect();
        let (mu, lv) = enc.beliefs(
            matrix(a.clone(), b * t, 1, &d).reshape([b, t, 1]),
            matrix(s.clone(), b * t, 2, &d).reshape([b, t, 2]),
            matrix(r.clone(), b * t, 1, &d).reshape([b, t, 1]),
        );
        let (mu, lv) = (to_vec(mu), to_vec(lv));
        assert_eq!(mu.len(), b * (t + 1) * 3);
        for k in 0..b {
            let mut h = Tensor::<2>::zeros([1, 6], &d);
            for j in 0..=t {
                let (m1, l1) = enc.belief(h.clone());
                let row = k * (t + 1) + j;
                for (x, y) in to_vec(m1).iter().zip(&mu[row * 3..row * 3 + 3]) {
                    assert!((x - y).abs() < 1e-5, "mean at trial {k} step {j}");
                }
                for (x, y) in to_vec(l1).iter().zip(&lv[row * 3..row * 3 + 3]) {
                    assert!((x - y).abs() < 1e-5, "log-variance at trial {k} step {j}");
                }
                if j < t {
                    let i = k * t + j;
                    h = enc.step(
                        matrix(vec![a[i]], 1, 1, &d),
                        matrix(s[i * 2..i * 2 + 2].to_vec(), 1, 2, &d),
                        matrix(vec![r[i]], 1, 1, &d),
                        h,
                    );
                }
            }
        }
    }

    /// The KL of two diagonal Gaussians against its closed form in one dimension, and zero
    /// between equal ones.
    #[test]
    fn kl_matches_the_closed_form() {
        let d = default_device();
        let m = |v: Vec<f32>| matrix(v, 2, 1, &d);
        let kl = to_vec(kl_diag(
            m(vec![1.0, 0.3]),
            m(vec![0.5, -0.2]),
            m(vec![0.0, 0.3]),
            m(vec![0.0, -0.2]),
        ));
        // KL(N(1, e^0.5) || N(0, 1)) = 0.5 (e^0.5 + 1 - 1 - 0.5)
        let want = 0.5 * (0.5f32.exp() + 1.0 - 1.0 - 0.5);
        assert!((kl[0] - want).abs() < 1e-6, "{} vs {want}", kl[0]);
        assert!(kl[1].abs() < 1e-6);
    }

    #[test]
    fn decoder_shapes() {
        let d = default_device();
        let mut rng = Rng::new(1, 0);
        let dec = Decoder::new(3, &[2, 1], &[4, 4], &[8, 8], 2, &mut rng, &d);
        let y = dec.forward(
            Tensor::zeros([5, 3], &d),
            vec![Tensor::zeros([5, 2], &d), Tensor::ones([5, 1], &d)],
        );
        assert_eq!(y.dims(), [5, 2]);
    }
}
