//! Critics of soft actor-critic: `Q(x, a)`, twin Q, `V(x)`, Polyak-averaged targets and the
//! entropy temperature.
//!
//! Soft Bellman targets use the minimum of two Q networks (clipped double Q) to counter the
//! over-estimation of a single maximized critic. Targets follow their online networks by Polyak
//! averaging `theta' <- (1 - tau) theta' + tau theta`.

use burn::Tensor;
use burn::module::{Module, ModuleMapper, ModuleVisitor, Param};
use burn::tensor::Device;
use serde::{Deserialize, Serialize};

use crate::mlp::{Mlp, MlpConfig};
use crate::rng::Rng;
use crate::tensor::vector;

/// Shape of a critic; its input width is given at construction.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CriticConfig {
    pub hidden: Vec<usize>,
    pub last_init: f32,
}

impl CriticConfig {
    pub fn new(hidden: &[usize]) -> Self {
        Self {
            hidden: hidden.to_vec(),
            last_init: 3e-3,
        }
    }

    fn mlp(&self, input: usize) -> MlpConfig {
        let mut c = MlpConfig::new(input, &self.hidden, 1);
        c.last_init = self.last_init;
        c
    }

    /// `Q(x, a)` for inputs of width `input` (observation plus latent) and actions of width `action`.
    pub fn q(&self, input: usize, action: usize, rng: &mut Rng, device: &Device) -> QNet {
        QNet {
            net: self.mlp(input + action).init(rng, device),
        }
    }

    /// Two independently initialized Q networks.
    pub fn twin_q(&self, input: usize, action: usize, rng: &mut Rng, device: &Device) -> TwinQ {
        TwinQ {
            q1: self.q(input, action, rng, device),
            q2: self.q(input, action, rng, device),
        }
    }

    /// `V(x)`.
    pub fn v(&self, input: usize, rng: &mut Rng, device: &Device) -> ValueNet {
        ValueNet {
            net: self.mlp(input).init(rng, device),
        }
    }
}

/// `Q(x, a)`: an MLP on the concatenation `[x, a]`.
#[derive(Module, Debug)]
pub struct QNet {
    pub net: Mlp,
}

impl QNet {
    /// `[batch, 1]`
    pub fn forward(&self, x: Tensor<2>, a: Tensor<2>) -> Tensor<2> {
        self.net.forward(Tensor::cat(vec![x, a], 1))
    }
}

/// Two Q networks; the soft Bellman target uses their minimum.
#[derive(Module, Debug)]
pub struct TwinQ {
    pub q1: QNet,
    pub q2: QNet,
}

impl TwinQ {
    /// `(Q1, Q2)`, each `[batch, 1]`.
    pub fn forward(&self, x: Tensor<2>, a: Tensor<2>) -> (Tensor<2>, Tensor<2>) {
        (self.q1.forward(x.clone(), a.clone()), self.q2.forward(x, a))
    }

    /// `min(Q1, Q2)`, `[batch, 1]`.
    pub fn min(&self, x: Tensor<2>, a: Tensor<2>) -> Tensor<2> {
        let (q1, q2) = self.forward(x, a);
        q1.min_pair(q2)
    }
}

/// `V(x)`: an MLP on the input.
#[derive(Module, Debug)]
pub struct ValueNet {
    pub net: Mlp,
}

impl ValueNet {
    /// `[batch, 1]`
    pub fn forward(&self, x: Tensor<2>) -> Tensor<2> {
        self.net.forward(x)
    }
}

/// A frozen copy of `net` for use as a target: every parameter is detached and requires no
/// gradient, so no loss can reach it and no optimizer step changes it.
///
/// Parameters are eager in this crate (see [`crate::mlp`]), so the clone owns its values.
pub fn frozen_copy<M: Module>(net: &M) -> M {
    net.clone().no_grad()
}

/// `target <- (1 - tau) target + tau source`, parameter by parameter (same architecture).
///
/// The result is detached: without that, every update would chain the new target onto the
/// previous step's graph and the autodiff tape would grow without bound.
pub fn polyak_update<M: Module>(target: M, source: &M, tau: f32) -> M {
    let mut collect = Collect::default();
    source.visit(&mut collect);
    let mut mapper = Blend {
        source: collect.values.into_iter(),
        tau,
    };
    let out = target.map(&mut mapper);
    assert!(
        mapper.source.next().is_none(),
        "polyak_update: source has more parameters than target"
    );
    out
}

#[derive(Default)]
struct Collect {
    values: Vec<Tensor<1>>,
}

impl ModuleVisitor for Collect {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        self.values.push(param.val().detach().flatten(0, D - 1));
    }
}

struct Blend {
    source: std::vec::IntoIter<Tensor<1>>,
    tau: f32,
}

impl ModuleMapper for Blend {
    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        let (id, t, mapper) = param.consume();
        let src = self
            .source
            .next()
            .expect("polyak_update: target has more parameters than source");
        let shape = t.shape();
        let src: Tensor<D> = src.reshape(shape);
        let out = (t.detach().mul_scalar(1.0 - self.tau) + src.mul_scalar(self.tau)).detach();
        Param::from_mapped_value(id, out, mapper)
    }
}

/// Entropy temperature `alpha = exp(log_alpha)`, learned to keep the policy's entropy near a
/// target (`-|A|` by default): `J(alpha) = E[-log_alpha (log pi(a|s) + H_target)]`.
#[derive(Module, Debug)]
pub struct Temperature {
    pub log_alpha: Param<Tensor<1>>,
}

impl Temperature {
    pub fn new(initial_alpha: f32, device: &Device) -> Self {
        Self {
            log_alpha: Param::from_tensor(vector(vec![initial_alpha.ln()], device)),
        }
    }

    /// `log alpha` as a `[1, 1]` tensor (broadcasts against `[batch, 1]`).
    pub fn log_alpha(&self) -> Tensor<2> {
        self.log_alpha.val().unsqueeze()
    }

    /// Current `alpha` on the host.
    pub fn alpha(&self) -> f32 {
        crate::tensor::scalar(self.log_alpha.val()).exp()
    }

    /// The temperature loss for a batch of detached `log pi` values (`[batch, 1]`).
    pub fn loss(&self, log_prob: Tensor<2>, target_entropy: f32) -> Tensor<1> {
        (self.log_alpha() * log_prob.detach().add_scalar(target_entropy))
            .neg()
            .mean()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::device::default_device;
    use crate::tensor::{matrix, to_vec};

    fn params<M: Module>(m: &M) -> Vec<f32> {
        let mut c = Collect::default();
        m.visit(&mut c);
        c.values.into_iter().flat_map(to_vec).collect()
    }

    #[test]
    fn polyak_blends_and_detaches() {
        let d = default_device();
        let cfg = CriticConfig::new(&[8]);
        let source = cfg.q(3, 1, &mut Rng::new(1, 0), &d);
        let target = cfg.q(3, 1, &mut Rng::new(2, 0), &d);
        let (s, t) = (params(&source), params(&target));
        let out = polyak_update(frozen_copy(&target), &source, 0.25);
        for ((o, s), t) in params(&out).iter().zip(&s).zip(&t) {
            assert!((o - (0.75 * t + 0.25 * s)).abs() < 1e-6);
        }
        let y = out.forward(matrix(vec![0.0; 3], 1, 3, &d), matrix(vec![0.0], 1, 1, &d));
        assert!(
            !y.is_tracked(),
            "a target's output must not carry an autodiff graph"
        );
        // Repeated updates from a source that just took part in a backward pass stay detached:
        // an attached result would chain every step's graph onto the last.
        let mut target = out;
        for _ in 0..3 {
            let x = matrix(vec![1.0; 3], 1, 3, &d);
            let _ = source
                .forward(x, matrix(vec![0.5], 1, 1, &d))
                .sum()
                .backward();
            target = polyak_update(target, &source, 0.25);
        }
        let w = target.net.last.weight.val();
        assert!(
            !w.is_tracked() && !w.is_require_grad(),
            "Polyak result must be a detached leaf"
        );
    }

    #[test]
    fn twin_q_min_and_temperature() {
        let d = default_device();
        let tq = CriticConfig::new(&[8]).twin_q(2, 1, &mut Rng::new(0, 0), &d);
        let x = matrix(vec![1.0, 2.0, 3.0, 4.0], 2, 2, &d);
        let a = matrix(vec![0.5, -0.5], 2, 1, &d);
        let (q1, q2) = tq.forward(x.clone(), a.clone());
        let m = to_vec(tq.min(x, a));
        for ((m, a), b) in m.iter().zip(to_vec(q1)).zip(to_vec(q2)) {
            assert_eq!(*m, a.min(b));
        }
        let t = Temperature::new(0.2, &d);
        assert!((t.alpha() - 0.2).abs() < 1e-6);
    }
}
