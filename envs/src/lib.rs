//! # envs — the POMDP world of p3o-rs
//!
//! Everything the learners share and nothing they learn:
//!
//! * [`Pomdp`]: the one trait a task implements (dimensions, horizon, diagonal-Gaussian
//!   initial/transition/observation models, reward `R(s_t, a_{t−1}, t)`, action scale,
//!   feature map), with the five benchmark tasks in [`tasks`], selectable by name
//!   through [`Task::from_name`];
//! * [`belief`]: the bootstrap particle belief filter (log-domain weights, ESS-adaptive
//!   resampling) with the resamplers of [`resample`];
//! * [`lqg`]: the Kalman filter, the discrete-time LQR and the LQG controller's expected
//!   return — the ground truth for `linear-2d`;
//! * [`open_loop`]: the best plan that ignores every observation, in closed form, for the
//!   tasks that are linear-quadratic once observations are ignored (light-dark-2d, linear-2d);
//! * [`rollout`]: evaluation of a policy in the true simulator, parallel over rollouts
//!   and bit-reproducible for any number of threads.
//!
//! Time indexing and action conventions are documented once, in [`pomdp`].

pub mod belief;
pub mod error;
pub mod lqg;
pub mod open_loop;
pub mod pomdp;
pub mod report;
pub mod resample;
pub mod rng;
pub mod rollout;
pub mod stats;
pub mod tasks;

pub use belief::{Belief, BeliefMut, Beliefs};
pub use error::EnvError;
pub use pomdp::Pomdp;
pub use report::{Report, Reporter};
pub use resample::{ResampleWhen, Resampler};
pub use rng::{Rng, stream};
pub use tasks::{Task, TaskName, TaskOptions};
