//! Dense layers and multi-layer perceptrons with the initialization of the authors' code.
//!
//! A dense layer computes `y = x W + b` with `W` of shape `[in, out]`. Initialization (rlkit, used
//! by PEARL and the TRMRL authors):
//! - hidden layers: `W_ij ~ U[-1/sqrt(in), 1/sqrt(in)]` ("fan-in uniform"), `b_j = 0.1`;
//! - last layer: `W_ij, b_j ~ U[-s, s]` with a small `s` (default `3e-3`), so that initial outputs
//!   (policy means, Q values) start near zero.
//!
//! Parameters are created eagerly from the seeded host [`Rng`], never lazily: clones of a lazy
//! parameter share its not-yet-initialized state, which is how a "frozen copy" silently changes.

use burn::Tensor;
use burn::module::{Module, Param};
use burn::tensor::Device;
use burn::tensor::activation;
use serde::{Deserialize, Serialize};

use crate::rng::Rng;
use crate::tensor::{matrix, vector};

/// Nonlinearity between hidden layers.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Activation {
    #[default]
    Relu,
    Tanh,
    /// `max(0.01 x, x)`
    LeakyRelu,
    /// `x` (no nonlinearity)
    Identity,
}

impl Activation {
    /// Applies the nonlinearity elementwise.
    pub fn apply<const D: usize>(self, x: Tensor<D>) -> Tensor<D> {
        match self {
            Activation::Relu => activation::relu(x),
            Activation::Tanh => x.tanh(),
            Activation::LeakyRelu => activation::leaky_relu(x, 0.01),
            Activation::Identity => x,
        }
    }
}

/// How a dense layer's weights are drawn.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub enum Init {
    /// `W ~ U[-scale/sqrt(in), scale/sqrt(in)]`, `b = bias`.
    FanIn { scale: f32, bias: f32 },
    /// `W, b ~ U[-s, s]`.
    Uniform(f32),
}

/// `y = x W + b`.
#[derive(Module, Debug)]
pub struct Dense {
    /// `[in, out]`
    pub weight: Param<Tensor<2>>,
    /// `[out]`
    pub bias: Param<Tensor<1>>,
}

impl Dense {
    /// A new layer with parameters drawn from `rng` according to `init`.
    pub fn new(input: usize, output: usize, init: Init, rng: &mut Rng, device: &Device) -> Self {
        let (w, b): (Vec<f32>, Vec<f32>) = match init {
            Init::FanIn { scale, bias } => {
                let bound = scale / (input as f32).sqrt();
                (
                    (0..input * output)
                        .map(|_| rng.uniform(-bound, bound))
                        .collect(),
                    vec![bias; output],
                )
            }
            Init::Uniform(s) => (
                (0..input * output).map(|_| rng.uniform(-s, s)).collect(),
                (0..output).map(|_| rng.uniform(-s, s)).collect(),
            ),
        };
        Self {
            weight: Param::from_tensor(matrix(w, input, output, device)),
            bias: Param::from_tensor(vector(b, device)),
        }
    }

    /// `x W + b` for `x` of shape `[batch, in]`.
    pub fn forward(&self, x: Tensor<2>) -> Tensor<2> {
        x.matmul(self.weight.val()) + self.bias.val().unsqueeze()
    }

    /// `(in, out)`
    pub fn dims(&self) -> (usize, usize) {
        let [i, o] = self.weight.val().dims();
        (i, o)
    }
}

/// Shape and initialization of an [`Mlp`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct MlpConfig {
    pub input: usize,
    pub hidden: Vec<usize>,
    pub output: usize,
    pub activation: Activation,
    /// Applied to the output (identity for critics and Gaussian heads).
    pub output_activation: Activation,
    /// Half-width of the last layer's uniform initialization.
    pub last_init: f32,
    /// Bias of hidden layers at initialization (rlkit: 0.1).
    pub hidden_bias: f32,
}

impl MlpConfig {
    /// ReLU hidden layers, identity output, the authors' initialization.
    pub fn new(input: usize, hidden: &[usize], output: usize) -> Self {
        Self {
            input,
            hidden: hidden.to_vec(),
            output,
            activation: Activation::Relu,
            output_activation: Activation::Identity,
            last_init: 3e-3,
            hidden_bias: 0.1,
        }
    }

    /// Builds the network, drawing its parameters from `rng`.
    pub fn init(&self, rng: &mut Rng, device: &Device) -> Mlp {
        let mut layers = Vec::new();
        let mut fan_in = self.input;
        for &h in &self.hidden {
            let init = Init::FanIn {
                scale: 1.0,
                bias: self.hidden_bias,
            };
            layers.push(Dense::new(fan_in, h, init, rng, device));
            fan_in = h;
        }
        let last = Dense::new(
            fan_in,
            self.output,
            Init::Uniform(self.last_init),
            rng,
            device,
        );
        Mlp {
            hidden: layers,
            last,
            activation: self.activation,
            output_activation: self.output_activation,
        }
    }
}

/// `x -> act(... act(x W1 + b1) ...) Wk + bk`, then the output activation.
#[derive(Module, Debug)]
pub struct Mlp {
    pub hidden: Vec<Dense>,
    pub last: Dense,
    #[module(skip)]
    pub activation: Activation,
    #[module(skip)]
    pub output_activation: Activation,
}

impl Mlp {
    /// Output for a batch `[batch, in] -> [batch, out]`.
    pub fn forward(&self, x: Tensor<2>) -> Tensor<2> {
        self.output_activation
            .apply(self.last.forward(self.features(x)))
    }

    /// The last hidden layer's activations (the input itself for a network without hidden
    /// layers); policies put several heads on these.
    pub fn features(&self, mut x: Tensor<2>) -> Tensor<2> {
        for layer in &self.hidden {
            x = self.activation.apply(layer.forward(x));
        }
        x
    }

    pub fn input_dim(&self) -> usize {
        self.hidden.first().unwrap_or(&self.last).dims().0
    }

    pub fn output_dim(&self) -> usize {
        self.last.dims().1
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::device::default_device;
    use crate::tensor::to_vec;

    #[test]
    fn shapes_and_initialization_bounds() {
        let device = default_device();
        let mut rng = Rng::new(0, 0);
        let mlp = MlpConfig::new(5, &[16, 8], 3).init(&mut rng, &device);
        let w0 = to_vec(mlp.hidden[0].weight.val());
        let bound = 1.0 / 5f32.sqrt();
        assert!(w0.iter().all(|w| w.abs() <= bound));
        assert!(w0.iter().any(|w| w.abs() > 0.5 * bound), "uses the range");
        assert!(to_vec(mlp.hidden[1].bias.val()).iter().all(|&b| b == 0.1));
        assert!(
            to_vec(mlp.last.weight.val())
                .iter()
                .all(|w| w.abs() <= 3e-3)
        );
        let y = mlp.forward(matrix(vec![1.0; 10], 2, 5, &device));
        assert_eq!(y.dims(), [2, 3]);
        assert_eq!(mlp.input_dim(), 5);
        assert_eq!(mlp.output_dim(), 3);
    }

    #[test]
    fn same_seed_same_network() {
        let device = default_device();
        let cfg = MlpConfig::new(4, &[8], 2);
        let a = cfg.init(&mut Rng::new(3, 0), &device);
        let b = cfg.init(&mut Rng::new(3, 0), &device);
        assert_eq!(
            to_vec(a.hidden[0].weight.val()),
            to_vec(b.hidden[0].weight.val())
        );
    }

    #[test]
    fn forward_matches_hand_computation() {
        let device = default_device();
        let mut rng = Rng::new(1, 0);
        let layer = Dense::new(2, 1, Init::Uniform(1.0), &mut rng, &device);
        let w = to_vec(layer.weight.val());
        let b = to_vec(layer.bias.val());
        let y = to_vec(layer.forward(matrix(vec![2.0, -1.0], 1, 2, &device)));
        assert!((y[0] - (2.0 * w[0] - w[1] + b[0])).abs() < 1e-6);
    }
}
