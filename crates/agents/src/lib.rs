//! Reinforcement-learning agents built from the parts in `trmrl-nn`, on the environments of
//! `trmrl-envs`.
//!
//! - [`sac`]: soft actor-critic on one task (the reference that proves the parts learn).
//! - [`trmrl`]: TRMRL, the paper's Algorithm 1, with the least-squares ablation.
//! - [`latent_sac`]: the latent-conditioned soft actor-critic TRMRL and PEARL plan with.
//! - [`meta`]: tasks, buffers, collection, the meta-test protocol and run state shared by the
//!   meta-RL agents.
//! - [`eval`]: evaluation episodes shared by every agent.

pub mod eval;
pub mod latent_sac;
pub mod meta;
pub mod sac;
pub mod trmrl;
