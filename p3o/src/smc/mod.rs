//! P3O's nested sequential Monte Carlo (Algorithm 2) and trajectory extraction.
//!
//! * [`engine`]: a generic SMC engine over a batched Feynman–Kac model (adaptive
//!   resampling, `log Ẑ`, stored history, collectors);
//! * [`nested`]: the nested model of P3O.md §6 (outer histories each carrying an inner
//!   belief) and [`nested_smc`], one forward run;
//! * [`mod@extract`]: genealogy tracing, MCMC backward sampling (with delayed acceptance)
//!   and FFBS (P3O.md §7), producing slot-major paths ready for training;
//! * [`config`]: the serde settings with the spec's defaults;
//! * [`testing`]: small plain-Rust policies and a toy task for tests and benchmarks.
//!
//! A training iteration calls [`nested_smc`] and then [`extract()`]:
//!
//! ```no_run
//! # use p3o::smc::{*, testing::*};
//! let task = envs::Task::from_name("light-dark-2d").unwrap();
//! let policy = EmaPolicy { alpha: 0.5, gain: -0.1, bias: 0.0, rho: vec![0.0; 2], obs_dim: 2, squashed: true };
//! let (smc, ex) = (SmcConfig::default(), ExtractConfig::default());
//! let run = nested_smc(&task, &policy, &smc, 0, 0)?;
//! let paths = extract(&task, &policy, &run, &smc, &ex, 0, 0)?;
//! # Ok::<(), SmcError>(())
//! ```

pub mod config;
pub mod engine;
pub mod error;
pub mod extract;
pub mod nested;
pub mod testing;

#[cfg(test)]
mod tests;

pub use config::{ExtractConfig, Extraction, SmcConfig, TransMargWeights};
pub use engine::{Collector, FeynmanKac, Keys, SmcRun, StepInfo};
pub use error::SmcError;
pub use extract::{
    BackwardStats, BeliefPairs, IndexPaths, Paths, extract, trace, transition_marginal_log_prob,
};
pub use nested::{
    DiagnosticsCollector, NestedModel, NestedRun, Slot, SlotDiagnostics, log_potential, nested_smc,
};
