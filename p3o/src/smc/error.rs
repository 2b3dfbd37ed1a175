//! Errors of the nested SMC and of trajectory extraction.

use envs::EnvError;
use thiserror::Error;

/// What can go wrong in a nested SMC run or an extraction.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum SmcError {
    /// The policy returned a NaN or infinite action.
    #[error(
        "policy produced a non-finite action ({value}) at slot {slot}, outer particle {particle}, component {component}; the policy's parameters or inputs contain NaN/inf"
    )]
    NonFiniteAction {
        /// Slot at which the action was sampled.
        slot: usize,
        /// Outer particle index.
        particle: usize,
        /// Action component.
        component: usize,
        /// The offending value.
        value: f64,
    },
    /// An inner belief became degenerate (all likelihoods zero or NaN).
    #[error("at slot {slot}, outer particle {particle}: {source}")]
    Belief {
        /// Slot.
        slot: usize,
        /// Outer particle index.
        particle: usize,
        /// The belief filter's error.
        source: EnvError,
    },
    /// A log-potential was NaN or infinite.
    #[error(
        "non-finite log-potential ({value}) at slot {slot}, outer particle {particle}: expected reward {reward}; check the task's reward and the actions"
    )]
    NonFinitePotential {
        /// Slot.
        slot: usize,
        /// Outer particle index.
        particle: usize,
        /// The log-potential.
        value: f64,
        /// The belief-expected reward that entered it.
        reward: f64,
    },
    /// Every outer log-weight is `-inf` or NaN.
    #[error(
        "all outer log-weights are non-finite at slot {slot} (log-normaliser {log_normaliser})"
    )]
    DegenerateWeights {
        /// Slot.
        slot: usize,
        /// `LSE` of the log-weights.
        log_normaliser: f64,
    },
    /// A backward-sampling score was NaN.
    #[error(
        "backward sampling: NaN score at slot {slot} for candidate {candidate} (trajectory {trajectory})"
    )]
    NanScore {
        /// Slot.
        slot: usize,
        /// Candidate outer particle.
        candidate: usize,
        /// Trajectory (chain) index.
        trajectory: usize,
    },
    /// Inconsistent sizes or settings.
    #[error("invalid configuration: {0}")]
    InvalidConfig(String),
}
