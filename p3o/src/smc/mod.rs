//! P3O's nested sequential Monte Carlo (Algorithm 2) and trajectory extraction.
//!
//! * [`engine`]: a generic SMC engine over a batched Feynman–Kac model (adaptive
//!   resampling, `log Ẑ`, stored history, collectors);
//! * [`nested`]: the nested model of P3O.md §6 (outer histories each carrying an inner
//!   belief) and [`nested_smc`], one forward run;
//! * [`extract`]: genealogy tracing, MCMC backward sampling (with delayed acceptance)
//!   and FFBS (P3O.md §7), producing slot-major paths ready for training;
//! * [`config`]: the serde settings with the spec's defaults.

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
pub use extract::{BackwardStats, IndexPaths, Paths, extract, transition_marginal_log_prob};
pub use nested::{NestedRun, Slot, SlotDiagnostics, log_potential, nested_smc};
