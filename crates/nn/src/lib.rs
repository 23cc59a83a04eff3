//! Neural building blocks for the meta-RL agents, on [burn](https://burn.dev) 0.22.
//!
//! Everything here is device-agnostic: tensors carry their device, and [`device::default_device`]
//! picks the pure-Rust `flex` CPU backend with autodiff. Randomness never comes from burn's global
//! generator: every initialization and every sampling noise is drawn from a seeded
//! [`rng::Rng`] on the host and uploaded, so a seed fixes every number (single thread).
//!
//! | part | module |
//! |---|---|
//! | dense layers, MLPs with the authors' initialization | [`mlp`] |
//! | diagonal Gaussians, tanh-squashed Gaussian policy | [`gaussian`], [`policy`] |
//! | Q and V critics, twin Q, Polyak targets, entropy temperature | [`critic`] |
//! | Adam with parameter groups, clipping, frozen networks | [`optim`] |
//! | per-task replay buffers with a memory bound | [`replay`] |
//! | PEARL's product-of-Gaussians context encoder | [`encoder`] |
//! | gated recurrent unit (RL^2, VariBAD) | [`gru`] |
//! | VariBAD's belief encoder and transition decoders | [`belief`] |
//! | running moments for input and return normalization (PPO) | [`normalize`] |
//! | TRMRL's latent-conditioned dynamics and reward model | [`model`] |
//! | atomic checkpoints of networks, optimizers, buffers | [`checkpoint`] |

// The unit tests train networks: the allocator `trmrl-full` uses (see there for why).
#[cfg(test)]
#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

pub mod belief;
pub mod checkpoint;
pub mod critic;
pub mod device;
pub mod encoder;
pub mod gaussian;
pub mod gru;
pub mod mlp;
pub mod model;
pub mod normalize;
pub mod optim;
pub mod policy;
pub mod replay;
pub mod rng;
pub mod tensor;

pub use burn;
pub use burn::Tensor;
pub use burn::module::Module;
pub use burn::tensor::Device;
