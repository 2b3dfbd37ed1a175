//! Errors of the `baselines` crate.

use envs::EnvError;
use thiserror::Error;

/// What can go wrong while configuring, collecting or training a SAC baseline.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum BaselineError {
    /// The environment or its belief filter failed (degenerate belief, bad action …).
    #[error(transparent)]
    Env(#[from] EnvError),
    /// Inconsistent sizes or settings, with an explanation of what to change.
    #[error("invalid baseline configuration: {0}")]
    InvalidConfig(String),
    /// A replay row of the wrong width was inserted.
    #[error("replay row has {got} values but the buffer stores rows of {expected}")]
    RowWidth {
        /// Width of the buffer's rows.
        expected: usize,
        /// Width of the row offered.
        got: usize,
    },
    /// A batch was requested from an empty replay buffer.
    #[error("cannot sample a batch from an empty replay buffer")]
    EmptyBuffer,
    /// A network produced a non-finite value during training.
    #[error(
        "non-finite {what} ({value}) at gradient step {step}; lower the learning rates or check the rewards' scale"
    )]
    NonFinite {
        /// Which quantity (critic loss, actor loss, action …).
        what: &'static str,
        /// The value.
        value: f64,
        /// Gradient steps taken so far.
        step: u64,
    },
    /// DualSMC's planner scored its particles with a non-finite advantage.
    #[error(
        "non-finite advantage ({value}) for planner particle {particle} at depth {depth} of the plan from step {t}: the critic or the rewards gave a non-finite value; lower the learning rates or check the rewards' scale"
    )]
    PlannerWeights {
        /// The task step the plan starts from.
        t: usize,
        /// The planner depth (0-based) whose weights are non-finite.
        depth: usize,
        /// The first planner particle with a non-finite advantage.
        particle: usize,
        /// Its advantage.
        value: f64,
    },
    /// A checkpoint that cannot be read or belongs to another run.
    #[error(transparent)]
    Checkpoint(#[from] p3o::nets::checkpoint::CheckpointError),
    /// The evaluation thread could not be started.
    #[error(
        "could not start the evaluation thread ({0}); set overlap_evaluation = false to evaluate on the training thread"
    )]
    Thread(String),
}
