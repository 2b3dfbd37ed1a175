//! # p3o — Particle POMDP Policy Optimization
//!
//! The method of "Sequential Monte Carlo for Policy Optimization in Continuous POMDPs":
//! a nested SMC over histories (outer particles) each carrying a belief (inner
//! particles), trajectory extraction from the smoothing distribution, the policies
//! (recurrent GRU, attention belief-set, linear belief-mean) and the training loop.
//! The specification is `shared/spec/P3O.md`.
//!
//! * [`head`]: the Gaussian action head in f64 (sampling and scoring);
//! * [`policy`]: the [`SmcPolicy`] interface the SMC and evaluation call;
//! * [`nets`]: the burn networks — reusable blocks (MLP, flax GRU cell, GRU encoder,
//!   attention belief-set encoder), the three policies, their losses and the Adam trainer.

pub mod head;
pub mod nets;
pub mod policy;
pub mod smc;
pub mod study;
pub mod train;

pub use policy::{Evaluated, InputKind, SmcPolicy};
pub use train::{
    FitMethod, Iteration, P3oCheckpoint, P3oCheckpoints, P3oConfig, P3oError, PolicyKind,
    TrainSummary, iterate, train, train_linear, train_with,
};
