//! # p3o — Particle POMDP Policy Optimization
//!
//! The method of "Sequential Monte Carlo for Policy Optimization in Continuous POMDPs":
//! a nested SMC over histories (outer particles) each carrying a belief (inner
//! particles), trajectory extraction from the smoothing distribution, the policies
//! (recurrent GRU, attention belief-set, linear belief-mean) and the training loop.
//! The specification is `shared/spec/P3O.md`.

pub mod head;
pub mod nets;
pub mod policy;

pub use policy::{Evaluated, InputKind, SmcPolicy};
