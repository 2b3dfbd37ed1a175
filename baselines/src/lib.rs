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
//!   reference-quirk switches ([`Quirks`]: every bug of §8.3 fixed by default, each
//!   reproducible by name, all at once with `reference_compat`);
//! * [`sac`]: the SAC core — squashed-Gaussian [`sac::Decoder`], [`sac::Critic`],
//!   Polyak targets, the loss formulas and [`sac::SacCore::update`] (the step order
//!   of §3.5);
//! * [`features`], [`belief_actor`]: network inputs built from stored beliefs and the
//!   belief-input actor of DVRL and DualSMC;
//! * [`slac`], [`dvrl`], [`dsmc`]: the three methods, each a [`train::Method`];
//! * [`fused`]: the three methods' gradient steps by hand-written passes (the default;
//!   burn's autodiff with `gradients = "autodiff"`);
//! * [`train`](mod@train): the outer loop, reporting through [`envs::Reporter`].
//!
//! ```no_run
//! use baselines::{DvrlConfig, dvrl::Dvrl, train::train};
//! use burn::prelude::*;
//! let task = envs::Task::from_name("light-dark-2d").unwrap();
//! let mut method = Dvrl::new(task, DvrlConfig::paper(), 0, &Device::flex().autodiff()).unwrap();
//! let summary = train(&mut method, 0, &mut |r: &envs::Report| {
//!     eprintln!("{} {}", r.step, r.average_return)
//! })
//! .unwrap();
//! # let _ = summary;
//! ```

#![warn(missing_docs)]

pub mod belief_actor;
pub mod collect;
pub mod config;
pub mod dsmc;
pub mod dvrl;
pub mod error;
pub mod features;
pub mod fused;
pub mod replay;
pub mod sac;
pub mod schedule;
pub mod slac;
pub mod train;

pub use collect::{Actor, RandomActor, collect_episode};
pub use config::{DsmcConfig, DvrlConfig, Quirks, SacConfig, SlacConfig};
pub use dsmc::Dsmc;
pub use dvrl::Dvrl;
pub use error::BaselineError;
pub use replay::{Batch, Episode, EpisodeBuffer, Layout, Record, Ring, TransitionBuffer};
pub use schedule::{EpisodePlan, Schedule, ScheduleSummary};
pub use slac::Slac;
pub use train::{Checkpoint, Checkpoints, Method, TrainSummary, train, train_with};
