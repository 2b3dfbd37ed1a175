//! Errors of the `envs` crate.

use thiserror::Error;

/// What can go wrong in the POMDP world.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum EnvError {
    /// A task name that is not registered.
    #[error("unknown task `{name}`; valid tasks are: {valid}")]
    UnknownTask {
        /// The name asked for.
        name: String,
        /// The registered names.
        valid: String,
    },
    /// Every particle of a belief got zero (or NaN) likelihood: the filter cannot continue.
    #[error(
        "degenerate belief{}: the log-sum-exp of all {particles} particles' log-weights after the observation is {log_normaliser} (non-finite), so the belief has no valid weights; check the task's observation model and the states/actions that led here",
        context_suffix(.context)
    )]
    DegenerateBelief {
        /// Where it happened (`"rollout 3, step 7"`), if known.
        context: String,
        /// Number of particles.
        particles: usize,
        /// The offending log-normaliser (`-inf`, `+inf` or `NaN`).
        log_normaliser: f64,
    },
    /// A policy returned a NaN or infinite action.
    #[error(
        "policy produced a non-finite action ({value}) in rollout {rollout} at step {step}, component {component}; the policy's parameters or inputs contain NaN/inf"
    )]
    NonFiniteAction {
        /// Rollout index.
        rollout: usize,
        /// Time slot of the observation the action was chosen from.
        step: usize,
        /// Action component.
        component: usize,
        /// The value.
        value: f64,
    },
    /// Inconsistent sizes or settings.
    #[error("invalid configuration: {0}")]
    InvalidConfig(String),
}

fn context_suffix(context: &str) -> String {
    if context.is_empty() {
        String::new()
    } else {
        format!(" ({context})")
    }
}

impl EnvError {
    /// Attach a location to a [`EnvError::DegenerateBelief`] (other variants unchanged).
    pub fn at(self, where_: impl FnOnce() -> String) -> Self {
        match self {
            EnvError::DegenerateBelief {
                particles,
                log_normaliser,
                ..
            } => EnvError::DegenerateBelief {
                context: where_(),
                particles,
                log_normaliser,
            },
            other => other,
        }
    }
}
