//! A gated recurrent unit with the seeded initialization of this crate, for the recurrent
//! on-policy agents (RL^2's policy core, VariBAD's trajectory encoder).
//!
//! PyTorch's convention (the reset gate applied after the hidden-side product, as in
//! `torch.nn.GRU`), for an input `x` and a hidden state `h`:
//!
//! ```text
//! r  = sigmoid(x W_xr + b_xr + h W_hr + b_hr)
//! u  = sigmoid(x W_xu + b_xu + h W_hu + b_hu)
//! n  = tanh(x W_xn + b_xn + r * (h W_hn + b_hn))
//! h' = (1 - u) * n + u * h
//! ```
//!
//! Every weight and bias is drawn from `U[-1/sqrt(H), 1/sqrt(H)]` as PyTorch draws them. burn
//! has a GRU of its own (`burn::nn::Gru`), but it draws its initial weights from burn's global
//! generator, which a seed here does not fix, and it cannot reset the state in the middle of
//! a sequence, which a batch of trials needs when a task changes inside a rollout.

use burn::Tensor;
use burn::module::Module;
use burn::tensor::Device;
use burn::tensor::activation::sigmoid;

use crate::mlp::{Dense, Init};
use crate::rng::Rng;

/// `h' = GRU(x, h)` with the three gates' input-side and hidden-side products each fused into
/// one layer of width `3 H` (gate order `r, u, n`).
#[derive(Module, Debug)]
pub struct Gru {
    /// `[in, 3H]`
    pub input: Dense,
    /// `[H, 3H]`
    pub recurrent: Dense,
}

impl Gru {
    /// A cell from `input` features to `hidden` state units.
    pub fn new(input: usize, hidden: usize, rng: &mut Rng, device: &Device) -> Self {
        let bound = 1.0 / (hidden as f32).sqrt();
        Self {
            input: Dense::new(input, 3 * hidden, Init::Uniform(bound), rng, device),
            recurrent: Dense::new(hidden, 3 * hidden, Init::Uniform(bound), rng, device),
        }
    }

    /// State width `H`.
    pub fn hidden(&self) -> usize {
        self.recurrent.dims().0
    }

    pub fn input_dim(&self) -> usize {
        self.input.dims().0
    }

    /// One step from the input-side pre-activations `gx = x W_x + b_x` (`[B, 3H]`).
    fn cell(&self, gx: Tensor<2>, h: Tensor<2>) -> Tensor<2> {
        let n = self.hidden();
        let gh = self.recurrent.forward(h.clone());
        let r = sigmoid(gx.clone().narrow(1, 0, n) + gh.clone().narrow(1, 0, n));
        let u = sigmoid(gx.clone().narrow(1, n, n) + gh.clone().narrow(1, n, n));
        let c = (gx.narrow(1, 2 * n, n) + r * gh.narrow(1, 2 * n, n)).tanh();
        let keep = u.clone();
        c * u.neg().add_scalar(1.0) + keep * h
    }

    /// One step for a batch: `x` `[B, in]`, `h` `[B, H]` -> `h'` `[B, H]`.
    pub fn step(&self, x: Tensor<2>, h: Tensor<2>) -> Tensor<2> {
        self.cell(self.input.forward(x), h)
    }

    /// A batch of sequences: `x` `[B, T, in]` from the states `h0` `[B, H]`. Where
    /// `keep[b, t] = 0` the state is reset to zero before step `t` (a new trial starts there);
    /// `keep = None` never resets. Returns every step's state `[B, T, H]`.
    pub fn forward_seq(&self, x: Tensor<3>, h0: Tensor<2>, keep: Option<Tensor<2>>) -> Tensor<3> {
        let [b, t, i] = x.dims();
        let n = self.hidden();
        // The input side of every step in one product.
        let gx = self
            .input
            .forward(x.reshape([b * t, i]))
            .reshape([b, t, 3 * n]);
        let mut h = h0;
        let mut out = Vec::with_capacity(t);
        // The backward pass of a slice fills a zero tensor of the *whole* sliced tensor (burn's
        // autodiff), so one slice of `gx` per step costs T fills of `[B, T, 3H]`: O(T^2) work
        // that made a 600-step RL^2 update ten times slower than PyTorch's. Slicing blocks of
        // about sqrt(T) steps first, then the steps within each block, costs about 2 sqrt(T)
        // such fills. The gradient is the same sum of disjoint pieces, bit for bit.
        let block = (t as f64).sqrt().ceil().max(1.0) as usize;
        for start in (0..t).step_by(block) {
            let len = block.min(t - start);
            let gb = gx.clone().narrow(1, start, len);
            for s in 0..len {
                if let Some(k) = &keep {
                    h = h * k.clone().narrow(1, start + s, 1);
                }
                h = self.cell(gb.clone().narrow(1, s, 1).reshape([b, 3 * n]), h);
                out.push(h.clone());
            }
        }
        Tensor::stack(out, 1)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::device::default_device;
    use crate::tensor::{matrix, to_vec};

    fn sig(x: f32) -> f32 {
        1.0 / (1.0 + (-x).exp())
    }

    /// One step against the formula in the module docs, computed by hand on the host.
    #[test]
    fn step_matches_the_gru_equations() {
        let d = default_device();
        let mut rng = Rng::new(4, 0);
        let (i, n) = (3, 2);
        let gru = Gru::new(i, n, &mut rng, &d);
        let x = rng.normals(i);
        let h = rng.normals(n);
        let out = to_vec(gru.step(matrix(x.clone(), 1, i, &d), matrix(h.clone(), 1, n, &d)));
        let (wx, bx) = (to_vec(gru.input.weight.val()), to_vec(gru.input.bias.val()));
        let (wh, bh) = (
            to_vec(gru.recurrent.weight.val()),
            to_vec(gru.recurrent.bias.val()),
        );
        let gx = |c: usize| bx[c] + (0..i).map(|k| x[k] * wx[k * 3 * n + c]).sum::<f32>();
        let gh = |c: usize| bh[c] + (0..n).map(|k| h[k] * wh[k * 3 * n + c]).sum::<f32>();
        for j in 0..n {
            let r = sig(gx(j) + gh(j));
            let u = sig(gx(n + j) + gh(n + j));
            let c = (gx(2 * n + j) + r * gh(2 * n + j)).tanh();
            let want = (1.0 - u) * c + u * h[j];
            assert!((out[j] - want).abs() < 1e-5, "{} vs {want}", out[j]);
        }
    }

    /// The sequence form equals repeated steps, and a reset mask restarts from zero.
    #[test]
    fn sequence_equals_steps_and_resets_restart() {
        let d = default_device();
        let mut rng = Rng::new(5, 0);
        let (b, t, i, n) = (2, 4, 3, 5);
        let gru = Gru::new(i, n, &mut rng, &d);
        let xs = rng.normals(b * t * i);
        let x = Tensor::<1>::from_floats(xs.as_slice(), &d).reshape([b, t, i]);
        // Sequence 1 resets before step 2.
        let mut keep = vec![1.0; b * t];
        keep[t + 2] = 0.0;
        let seq = to_vec(gru.forward_seq(
            x.clone(),
            matrix(vec![0.3; b * n], b, n, &d),
            Some(matrix(keep, b, t, &d)),
        ));
        for row in 0..b {
            let mut h = matrix(vec![0.3; n], 1, n, &d);
            for s in 0..t {
                if row == 1 && s == 2 {
                    h = matrix(vec![0.0; n], 1, n, &d);
                }
                let xr = x.clone().narrow(0, row, 1).narrow(1, s, 1).reshape([1, i]);
                h = gru.step(xr, h);
                let got = &seq[(row * t + s) * n..(row * t + s + 1) * n];
                for (g, w) in got.iter().zip(to_vec(h.clone())) {
                    assert!((g - w).abs() < 1e-5);
                }
            }
        }
    }
}
