//! Reinforcement-learning agents built from the parts in `trmrl-nn`, on the environments of
//! `trmrl-envs`.
//!
//! - [`sac`]: soft actor-critic on one task (the reference that proves the parts learn).
//! - [`trmrl`]: TRMRL, the paper's Algorithm 1, with the least-squares ablation.
//! - [`pearl`]: PEARL (Rakelly et al. 2019), the baseline, on the same encoder and latent SAC.
//! - [`multitask_sac`]: the reference agents `sac-multitask` (one SAC policy over the training
//!   tasks, no task input) and `sac-oracle` (the same with the task's parameters as input).
//! - [`ppo`]: proximal policy optimization with an optional recurrent core, the learner of the
//!   on-policy baselines.
//! - [`rl2`]: RL^2 (Duan et al. 2016), a GRU policy trained by PPO over whole trials.
//! - [`varibad`]: VariBAD (Zintgraf et al. 2020), PPO on the state and a VAE's belief.
//! - [`latent_sac`]: the latent-conditioned soft actor-critic TRMRL and PEARL plan with.
//! - [`meta`]: tasks, buffers, collection, the meta-test protocol and run state shared by the
//!   meta-RL agents.
//! - [`diagnostics`]: model error, posterior knowledge of the task and KL at each evaluation.
//! - [`contrast`]: whether a model or a critic knows how the value of the next state changes
//!   with the action, from counterfactual steps of the simulator.
//! - [`crossed`]: whether an adaptive agent's latent carries the task it was inferred on, from
//!   episodes run with another task's posterior.
//! - [`specialists`]: how much knowing the task pays on a family, from SAC policies fine-tuned
//!   on one task each and scored on every task.
//! - [`eval`]: evaluation episodes shared by every agent.

// The unit tests train networks: the allocator `trmrl-full` uses (see there for why).
#[cfg(test)]
#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

pub mod contrast;
pub mod crossed;
pub mod diagnostics;
pub mod eval;
pub mod latent_sac;
pub mod meta;
pub mod multitask_sac;
pub mod pearl;
pub mod ppo;
pub mod rl2;
pub mod sac;
pub mod specialists;
pub mod trmrl;
pub mod varibad;
