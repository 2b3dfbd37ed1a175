//! # harness — the lab of p3o-rs
//!
//! Owns everything around the learners: the command line ([`cli`]), configuration and
//! presets ([`config`]), the runner interface every learner plugs into ([`algo`]),
//! sweeps with sharding and resume ([`sweep`]), result files written atomically
//! ([`output`]), progress display ([`progress`]), post-processing of learning curves
//! ([`analysis`]) and the figures ([`figures`]). Learners never print or write files:
//! they call an [`envs::Reporter`] after each evaluation and the harness turns the
//! reports into CSV rows, progress bars and log lines.

pub mod algo;
pub mod analysis;
pub mod bench;
pub mod cli;
pub mod config;
pub mod error;
pub mod figures;
pub mod interrupt;
pub mod learners;
pub mod output;
pub mod progress;
pub mod study;
pub mod sweep;

pub use algo::{Algorithm, BuiltIn, Learner, Registry, RunSpec, Runner, TrainResult, TypedRunner};
pub use config::{Overrides, Preset, PresetSource, ResolvedConfig};
pub use error::HarnessError;
