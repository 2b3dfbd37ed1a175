//! # baselines — the SAC baselines of p3o-rs (SLAC, DVRL, DualSMC)
//!
//! The three baselines of the paper as the authors' code builds them
//! (`shared/spec/BASELINES.md`): off-policy SAC variants on the known-model particle
//! belief (`M = 32`, systematic adaptive resampling), sharing one outer loop, one replay
//! buffer and one SAC core, and differing only in what the actor and critic see.
//!
//! * [`replay`]: FIFO ring buffers with uniform sampling (per episode for SLAC, per
//!   transition for DVRL and DualSMC);
//! * [`collect`]: episode collection through the belief filter;
//! * [`schedule`]: the outer loop's step accounting;
//! * [`config`]: serde configuration with the spec's defaults, presets and the
//!   reference-quirk switches.

pub mod belief_actor;
pub mod collect;
pub mod config;
pub mod dsmc;
pub mod dvrl;
pub mod error;
pub mod features;
pub mod replay;
pub mod sac;
pub mod schedule;
pub mod train;

pub use collect::{Actor, RandomActor, collect_episode};
pub use config::{DsmcConfig, DvrlConfig, Quirks, SacConfig, SlacConfig};
pub use error::BaselineError;
pub use replay::{Batch, Episode, EpisodeBuffer, Layout, Record, Ring, TransitionBuffer};
pub use schedule::{EpisodePlan, Schedule, ScheduleSummary};
