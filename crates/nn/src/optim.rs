//! Adam on one network, with optional gradient clipping, and the parameter-group discipline that
//! lets a loss flow through a network without updating it.
//!
//! A backward pass computes one [`Gradients`] set for every parameter that requires a gradient.
//! Each [`Adam`] extracts only the gradients of the module it owns
//! ([`GradientsParams::from_module`]) and steps only that module. So one loss can train the
//! model's parameters *through* a value network: give the value net no optimizer (and make it
//! [`frozen_copy`](crate::critic::frozen_copy) so that its gradients are not even computed), and
//! its parameters stay exactly as they were. The test below checks this.

use burn::Tensor;
use burn::module::{Module, ModuleVisitor, Param, ParamId};
use burn::optim::{AdamConfig as BurnAdamConfig, GradientsParams, ModuleOptimizer};
use burn::tensor::Gradients;
use serde::{Deserialize, Serialize};

/// Adam hyperparameters (PyTorch's defaults except the learning rate).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct AdamConfig {
    pub lr: f64,
    pub beta1: f32,
    pub beta2: f32,
    pub eps: f32,
    /// Clip each parameter tensor's gradient to this L2 norm (burn clips per tensor, not
    /// globally); `None` disables clipping.
    pub clip_norm: Option<f32>,
}

impl AdamConfig {
    pub fn new(lr: f64) -> Self {
        Self {
            lr,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
            clip_norm: None,
        }
    }

    pub fn init(&self) -> Adam {
        let mut cfg = BurnAdamConfig::new()
            .with_beta_1(self.beta1)
            .with_beta_2(self.beta2)
            .with_epsilon(self.eps);
        if let Some(c) = self.clip_norm {
            cfg =
                cfg.with_grad_clipping(Some(burn::grad_clipping::GradientClippingConfig::Norm(c)));
        }
        Adam {
            inner: cfg.init(),
            lr: self.lr,
        }
    }
}

/// Adam bound to one module: `step` updates that module and nothing else.
pub struct Adam {
    inner: ModuleOptimizer,
    lr: f64,
}

impl Adam {
    /// One Adam step on `module` from the module's share of `grads` (the others stay in `grads`
    /// for other optimizers).
    pub fn step<M: Module>(&mut self, module: M, grads: &mut Gradients) -> M {
        let mine = GradientsParams::from_module(grads, &module);
        self.inner.step(self.lr, module, mine)
    }

    /// One Adam step on `module` after scaling its gradients to a global L2 norm of at most
    /// `max_norm` (PyTorch's `clip_grad_norm_`: one norm over all of the module's parameters,
    /// unlike the per-tensor [`AdamConfig::clip_norm`]). Returns the module and the norm before
    /// clipping.
    pub fn step_clip_global<M: Module>(
        &mut self,
        module: M,
        grads: &mut Gradients,
        max_norm: f32,
    ) -> (M, f32) {
        let mut mine = GradientsParams::from_module(grads, &module);
        let norm = clip_global_norm(&module, &mut mine, max_norm);
        (self.inner.step(self.lr, module, mine), norm)
    }

    pub fn lr(&self) -> f64 {
        self.lr
    }

    pub fn set_lr(&mut self, lr: f64) {
        self.lr = lr;
    }

    /// The optimizer state (moments and step counts, keyed by parameter id) as bytes.
    pub fn to_bytes(&self) -> Vec<u8> {
        self.inner
            .into_bytes()
            .expect("serializing optimizer state")
            .to_vec()
    }

    /// Restores a state written by [`Adam::to_bytes`]. The module it steps must carry the same
    /// parameter ids (checkpoints restore them).
    pub fn load_bytes(self, bytes: &[u8]) -> Result<Self, String> {
        let inner = self
            .inner
            .from_bytes(burn::tensor::Bytes::from_bytes_vec(bytes.to_vec()))
            .map_err(|e| format!("optimizer state: {e:?}"))?;
        Ok(Self { inner, lr: self.lr })
    }
}

/// The L2 norm over every gradient of `module` in `grads`; where it exceeds `max_norm`, every
/// gradient is multiplied by `max_norm / (norm + 1e-6)` (PyTorch's `clip_grad_norm_`).
/// Returns the norm before clipping.
pub fn clip_global_norm<M: Module>(module: &M, grads: &mut GradientsParams, max_norm: f32) -> f32 {
    struct Ids(Vec<(ParamId, usize)>);
    impl ModuleVisitor for Ids {
        fn visit_float<const D: usize>(&mut self, p: &Param<Tensor<D>>) {
            self.0.push((p.id, D));
        }
    }
    fn sq<const D: usize>(g: &GradientsParams, id: ParamId) -> f64 {
        g.get::<D>(id)
            .map_or(0.0, |t| crate::tensor::scalar(t.square().sum()) as f64)
    }
    fn scale<const D: usize>(g: &mut GradientsParams, id: ParamId, c: f32) {
        if let Some(t) = g.remove::<D>(id) {
            g.register(id, t.mul_scalar(c));
        }
    }
    let mut ids = Ids(Vec::new());
    module.visit(&mut ids);
    let total: f64 = ids
        .0
        .iter()
        .map(|&(id, d)| match d {
            1 => sq::<1>(grads, id),
            2 => sq::<2>(grads, id),
            3 => sq::<3>(grads, id),
            _ => panic!("clip_global_norm: a rank-{d} parameter"),
        })
        .sum();
    let norm = total.sqrt() as f32;
    if norm > max_norm {
        let c = max_norm / (norm + 1e-6);
        for &(id, d) in &ids.0 {
            match d {
                1 => scale::<1>(grads, id, c),
                2 => scale::<2>(grads, id, c),
                _ => scale::<3>(grads, id, c),
            }
        }
    }
    norm
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::critic::{CriticConfig, frozen_copy};
    use crate::device::default_device;
    use crate::mlp::MlpConfig;
    use crate::rng::Rng;
    use crate::tensor::{flat_params, matrix, to_vec};

    /// The TRMRL pattern: a model predicts the next state, a value net scores it, the loss flows
    /// through the value net into the model. The value net must not move; the model must.
    #[test]
    fn loss_through_a_frozen_net_updates_only_the_other_net() {
        let d = default_device();
        let mut rng = Rng::new(11, 0);
        let mut model = MlpConfig::new(3, &[16], 3).init(&mut rng, &d);
        let value = frozen_copy(&CriticConfig::new(&[16]).v(3, &mut rng, &d));
        let mut opt = AdamConfig::new(1e-2).init();
        let (model0, value0) = (flat_params(&model), flat_params(&value));
        let x = matrix(rng.normals(24), 8, 3, &d);
        for _ in 0..3 {
            let loss = value.forward(model.forward(x.clone())).square().mean();
            let mut grads = loss.backward();
            model = opt.step(model, &mut grads);
        }
        assert_eq!(flat_params(&value), value0, "frozen value net changed");
        let moved = flat_params(&model)
            .iter()
            .zip(&model0)
            .filter(|(a, b)| a != b)
            .count();
        assert!(
            moved > model0.len() / 2,
            "only {moved} of {} model parameters moved",
            model0.len()
        );
    }

    /// The global norm is the norm of all gradients together, and clipping rescales them all
    /// by one factor.
    #[test]
    fn global_clipping_rescales_all_gradients_by_one_factor() {
        let d = default_device();
        let mut rng = Rng::new(8, 0);
        let net = MlpConfig::new(3, &[4], 2).init(&mut rng, &d);
        let x = matrix(rng.normals(15), 5, 3, &d);
        let loss = net.forward(x).square().sum().mul_scalar(100.0);
        let grads = loss.backward();
        let mut g = GradientsParams::from_grads(grads, &net);
        let w = |g: &GradientsParams| to_vec(g.get::<2>(net.hidden[0].weight.id).unwrap());
        let before = w(&g);
        let norm = clip_global_norm(&net, &mut g, 0.5);
        assert!(norm > 0.5, "test needs a large gradient, got {norm}");
        let after = w(&g);
        let c = 0.5 / norm;
        for (a, b) in after.iter().zip(&before) {
            assert!((a - b * c).abs() <= 1e-5 * b.abs().max(1e-3));
        }
        assert!((clip_global_norm(&net, &mut g, 0.5) - 0.5).abs() < 1e-3);
    }

    /// Two optimizers on two nets sharing one backward pass each take only their own gradients.
    #[test]
    fn optimizer_state_round_trip_gives_identical_steps() {
        let d = default_device();
        let mut rng = Rng::new(3, 0);
        let net = MlpConfig::new(2, &[8], 1).init(&mut rng, &d);
        let x = matrix(rng.normals(8), 4, 2, &d);
        let loss = |n: &crate::mlp::Mlp| n.forward(x.clone()).square().mean();
        let mut opt = AdamConfig::new(1e-2).init();
        let mut g = loss(&net).backward();
        let net = opt.step(net, &mut g);
        let bytes = opt.to_bytes();
        let mut opt2 = AdamConfig::new(1e-2).init().load_bytes(&bytes).unwrap();
        let net2 = net.clone();
        let mut g1 = loss(&net).backward();
        let a = opt.step(net, &mut g1);
        let mut g2 = loss(&net2).backward();
        let b = opt2.step(net2, &mut g2);
        assert_eq!(flat_params(&a), flat_params(&b));
    }
}
