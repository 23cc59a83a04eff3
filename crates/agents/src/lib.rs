//! Reinforcement-learning agents built from the parts in `trmrl-nn`, on the environments of
//! `trmrl-envs`.
//!
//! - [`sac`]: soft actor-critic on one task (the reference that proves the parts learn).
//! - [`eval`]: evaluation episodes shared by every agent.

pub mod eval;
pub mod sac;
