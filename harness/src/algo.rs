//! The runner interface every learner plugs into.
//!
//! A learner crate (`p3o`, `baselines`) provides a type implementing [`Learner`]: a
//! serde configuration struct with the spec's defaults, the configuration of each
//! [`PresetSource`], and `train`, which runs one seeded run under a step budget and calls
//! the [`envs::Reporter`] after every evaluation. [`TypedRunner`] erases the config type
//! so the harness handles every algorithm alike through [`Runner`] (TOML in, TOML out),
//! and a [`Registry`] maps each [`Algorithm`] to its runner. [`BuiltIn`] is the registry
//! of the learners compiled into this binary.
//!
//! Plugging a learner in takes a config struct, a [`Learner`] impl and one arm in
//! [`BuiltIn::runner`]. An illustration (a "learner" that only evaluates a fixed action
//! each iteration, to show the calls; a real one trains between the evaluations):
//!
//! ```
//! use envs::rollout::{ConstantPolicy, EvalConfig, evaluate};
//! use envs::{Report, Reporter, TaskName, Pomdp};
//! use harness::algo::{Learner, RunSpec, TrainResult};
//! use harness::config::PresetSource;
//! use serde::{Deserialize, Serialize};
//!
//! #[derive(Clone, Serialize, Deserialize)]
//! #[serde(default, deny_unknown_fields)]
//! struct FixedConfig { action: f64, rollouts: usize }
//! impl Default for FixedConfig {
//!     fn default() -> Self { Self { action: 0.0, rollouts: 1024 } }
//! }
//!
//! struct Fixed;
//! impl Learner for Fixed {
//!     type Config = FixedConfig;
//!     fn preset(_: PresetSource, _: TaskName) -> FixedConfig { FixedConfig::default() }
//!     fn train(spec: &RunSpec, c: &FixedConfig, report: &mut Reporter<'_>) -> TrainResult {
//!         let policy = ConstantPolicy { action: vec![c.action; spec.task.action_dim()] };
//!         let eval = EvalConfig { rollouts: c.rollouts, ..EvalConfig::default() };
//!         let per_iteration = 128 * (spec.task.horizon() as u64 + 1); // N·(T+1)
//!         let (mut step, mut iteration) = (0, 0);
//!         loop {
//!             let e = evaluate(&spec.task, &policy, &eval, spec.seed, iteration)?;
//!             report(&Report {
//!                 step, iteration, wall_time_s: 0.0,
//!                 average_return: e.average_return, return_sem: e.return_sem,
//!                 diagnostics: vec![("action", c.action)],
//!                 evaluation: None,
//!             });
//!             if step > spec.budget { return Ok(Some(e)); }
//!             step += per_iteration;
//!             iteration += 1;
//!         }
//!     }
//! }
//!
//! // The harness drives it through the erased `Runner`:
//! use harness::{Algorithm, Runner, TypedRunner};
//! let runner = TypedRunner::<Fixed>::new(Algorithm::P3o);
//! let mut over = toml::Table::new();
//! over.insert("rollouts".into(), toml::Value::Integer(16));
//! let resolved = runner.resolve(PresetSource::ConfigDefaults, TaskName::Pendulum, &over).unwrap();
//! let spec = RunSpec { task: envs::Task::from_name("pendulum").unwrap(), seed: 0, budget: 20_000 };
//! let mut steps = Vec::new();
//! runner.train(&spec, &resolved, &mut |r: &Report| steps.push(r.step), None).unwrap();
//! assert_eq!(steps, [0, 12_928, 25_856]); // the P3O schedule: stops once past the budget
//! ```

use crate::config::{PresetSource, check_known_keys, merge_into, remove_path};
use crate::error::{HarnessError, one_line};
use envs::{Reporter, Task, TaskName};
use p3o::nets::checkpoint::{CheckpointError, SavedRun};
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};
use std::fmt;
use std::marker::PhantomData;
use std::str::FromStr;
use std::sync::Arc;

/// The algorithms the harness knows by name.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Algorithm {
    /// P3O with the recurrent (GRU) history policy: `p3o`.
    P3o,
    /// P3O with the belief-attention policy: `p3o-attention`.
    P3oAttention,
    /// SLAC baseline (SAC on a GRU over observations): `slac`.
    Slac,
    /// DVRL baseline (SAC on the weighted particle belief): `dvrl`.
    Dvrl,
    /// DualSMC baseline (SAC with an SMC planner): `dualsmc`.
    Dualsmc,
}

impl Algorithm {
    /// Every algorithm, P3O first.
    pub const ALL: [Algorithm; 5] = [
        Algorithm::P3o,
        Algorithm::P3oAttention,
        Algorithm::Slac,
        Algorithm::Dvrl,
        Algorithm::Dualsmc,
    ];

    /// Where the learner's configuration keeps its step budget. The run's budget
    /// (`[run] budget`) always wins; the sweep writes it there too, so a `config.toml`
    /// shows the budget its runs really had. Without `--budget`, an override of this
    /// field (`--set`, or a `--config` file such as a written `config.toml`) is the
    /// run's budget, and the preset's applies only where neither gives one.
    pub fn budget_key(self) -> &'static [&'static str] {
        match self {
            Algorithm::P3o | Algorithm::P3oAttention => &["total_time_steps"],
            Algorithm::Slac | Algorithm::Dvrl | Algorithm::Dualsmc => &["sac", "total_time_steps"],
        }
    }

    /// Settings of the learner's configuration that change no reported number apart from
    /// the time columns, only when the work is done (the baselines' evaluation beside
    /// training): results and checkpoints written with one value are continued with the
    /// other (the directory's `config.toml` keeps the value of its first runs).
    pub fn result_neutral_keys(self) -> &'static [&'static [&'static str]] {
        match self {
            Algorithm::P3o | Algorithm::P3oAttention => &[],
            Algorithm::Slac | Algorithm::Dvrl | Algorithm::Dualsmc => {
                &[&["sac", "overlap_evaluation"]]
            }
        }
    }

    /// Whether it is one of the SAC baselines (their reward convention, EVALUATION.md §2).
    pub fn is_baseline(self) -> bool {
        matches!(self, Algorithm::Slac | Algorithm::Dvrl | Algorithm::Dualsmc)
    }

    /// The registry name (also the output directory name).
    pub fn as_str(self) -> &'static str {
        match self {
            Algorithm::P3o => "p3o",
            Algorithm::P3oAttention => "p3o-attention",
            Algorithm::Slac => "slac",
            Algorithm::Dvrl => "dvrl",
            Algorithm::Dualsmc => "dualsmc",
        }
    }

    /// One-line description for `harness list`.
    pub fn description(self) -> &'static str {
        match self {
            Algorithm::P3o => "P3O, recurrent GRU history policy (P3O.md)",
            Algorithm::P3oAttention => "P3O, attention policy over the particle belief (P3O.md)",
            Algorithm::Slac => "SLAC: SAC with a GRU over observations (BASELINES.md)",
            Algorithm::Dvrl => "DVRL: SAC on the weighted particle belief (BASELINES.md)",
            Algorithm::Dualsmc => "DualSMC: SAC with an SMC planner (BASELINES.md)",
        }
    }

    /// The valid names, comma-separated.
    pub fn valid_names() -> String {
        Self::ALL
            .iter()
            .map(|a| a.as_str())
            .collect::<Vec<_>>()
            .join(", ")
    }
}

impl fmt::Display for Algorithm {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl FromStr for Algorithm {
    type Err = HarnessError;
    fn from_str(s: &str) -> Result<Self, HarnessError> {
        Self::ALL
            .iter()
            .copied()
            .find(|a| a.as_str() == s)
            .ok_or_else(|| HarnessError::UnknownAlgorithm {
                name: s.to_string(),
                valid: Self::valid_names(),
            })
    }
}

/// What one training run is asked to do.
#[derive(Debug, Clone)]
pub struct RunSpec {
    /// The task, built with the resolved task options.
    pub task: Task,
    /// The run seed: every random draw of the run derives from it (`envs::stream`).
    pub seed: u64,
    /// Budget in counted environment steps (EVALUATION.md §3): P3O stops after the first
    /// iteration whose counter exceeds it, the baselines log below it.
    pub budget: u64,
}

/// A run's checkpoints as the harness keeps them (`seed-<k>.checkpoint` in the run's
/// directory): the learner encodes and decodes them, the harness stores the bytes.
pub struct RunCheckpoints<'a> {
    /// The build that trains (the harness's version and git revision): a checkpoint of
    /// another build is not resumed.
    pub build: String,
    /// Least wall-clock time between two checkpoints (zero: at every point where the
    /// learner can take one: the baselines' evaluations after the first, P3O's
    /// iterations but the last).
    pub every: std::time::Duration,
    /// The encoded checkpoint an earlier attempt of this run left, if any.
    pub resume: Option<Vec<u8>>,
    /// Stores an encoded checkpoint in place of the previous one, with the counted step
    /// it goes on from. A failure to store is the callee's to report: the run goes on.
    pub save: &'a mut (dyn FnMut(&[u8], u64) + 'a),
    /// Told what the run does with `resume`.
    pub note: &'a mut (dyn FnMut(CheckpointUse) + 'a),
}

/// What a run does with the checkpoint an earlier attempt left ([`RunCheckpoints::note`]).
#[derive(Debug, Clone, PartialEq)]
pub enum CheckpointUse {
    /// It goes on from the checkpoint's counted step; `detail` says where that is.
    Resumed {
        /// The counted step.
        step: u64,
        /// E.g. `episode 70, after 11 s of training`.
        detail: String,
    },
    /// The checkpoint cannot be used (why): the run trains from its start.
    Unusable(String),
    /// The learner refused the checkpoint it was to go on from (why), before it reported
    /// or changed anything (after [`CheckpointUse::Resumed`]): the run trains from its
    /// start instead.
    Refused(String),
}

/// `c.resume` decoded and checked by `fits` (given the checkpoint and `c.build`): the
/// checkpoint, or why it cannot be used. For [`train_with_checkpoints`].
pub fn decode_checkpoint<C: SavedRun>(
    c: &RunCheckpoints<'_>,
    fits: impl Fn(&C, &str) -> Result<(), CheckpointError>,
) -> Option<Result<C, String>> {
    c.resume.as_deref().map(|bytes| {
        C::from_bytes(bytes)
            .and_then(|ck| fits(&ck, &c.build).map(|()| ck))
            .map_err(|e| e.0)
    })
}

/// Train with `c`'s checkpoints of type `C`, as every checkpointing learner does:
/// `decoded` is [`decode_checkpoint`]'s (an error: the checkpoint is
/// [`CheckpointUse::Unusable`]), `train` trains (resuming from what it is given), and a
/// checkpoint error from `train` ([`Refusal`]; raised before it reports or changes
/// anything) is [`CheckpointUse::Refused`] and the run trains again from the start.
pub fn train_with_checkpoints<C: SavedRun, E: Refusal + Into<LearnerError>>(
    c: RunCheckpoints<'_>,
    decoded: Option<Result<C, String>>,
    mut train: impl FnMut(CheckpointsOf<'_, C>) -> Result<envs::rollout::Evaluation, E>,
) -> TrainResult {
    let RunCheckpoints {
        build,
        every,
        resume,
        save,
        note,
    } = c;
    // Decoded already: the bytes (a baseline's: its whole replay buffer) go now.
    drop(resume);
    let mut save = |ck: &C| save(&ck.to_bytes(), ck.step());
    let resume = decoded.and_then(|d| match d {
        Ok(ck) => {
            note(CheckpointUse::Resumed {
                step: ck.step(),
                detail: ck.position(),
            });
            Some(ck)
        }
        Err(why) => {
            note(CheckpointUse::Unusable(why));
            None
        }
    });
    let resumed = resume.is_some();
    let first = train(CheckpointsOf {
        build: build.clone(),
        every,
        resume,
        save: &mut save,
    });
    let evaluation = match first {
        Err(e) if resumed && e.refusal().is_some() => {
            note(CheckpointUse::Refused(e.refusal().unwrap_or_default()));
            train(CheckpointsOf {
                build,
                every,
                resume: None,
                save: &mut save,
            })
        }
        other => other,
    };
    Ok(Some(evaluation.map_err(Into::into)?))
}

/// A learner error that may be the refusal of a checkpoint (why it cannot be used).
pub trait Refusal {
    /// Why the checkpoint was refused, if this error is that.
    fn refusal(&self) -> Option<String>;
}

impl Refusal for p3o::P3oError {
    fn refusal(&self) -> Option<String> {
        match self {
            p3o::P3oError::Checkpoint(e) => Some(e.0.clone()),
            _ => None,
        }
    }
}

impl Refusal for baselines::BaselineError {
    fn refusal(&self) -> Option<String> {
        match self {
            baselines::BaselineError::Checkpoint(e) => Some(e.0.clone()),
            _ => None,
        }
    }
}

/// The learner crates' checkpoint settings for checkpoints of type `C`.
pub type CheckpointsOf<'a, C> = p3o::nets::checkpoint::Checkpoints<'a, C>;

/// The error a learner returns from a failed run.
pub type LearnerError = Box<dyn std::error::Error + Send + Sync>;

/// What a finished run returns: its last evaluation if the learner keeps it (the
/// harness writes that evaluation's mean belief path for the tasks with a trajectory
/// figure), `None` otherwise.
pub type TrainResult = Result<Option<envs::rollout::Evaluation>, LearnerError>;

/// A training algorithm as the learner crates implement it.
pub trait Learner: Send + Sync + 'static {
    /// The algorithm's configuration: one serde struct whose defaults are the spec's.
    type Config: Serialize + DeserializeOwned + Clone + Send + Sync;

    /// The configuration of `source` for `task` (the config-class defaults, or the
    /// light-dark README command line of EVALUATION.md §4.2).
    fn preset(source: PresetSource, task: TaskName) -> Self::Config;

    /// Check a configuration for `task` before any run starts, so that a value the
    /// learner would refuse is reported once, as bad input, and not as every run's
    /// failure. The default accepts everything.
    fn validate(config: &Self::Config, task: &Task) -> Result<(), LearnerError> {
        let _ = (config, task);
        Ok(())
    }

    /// Train one run and call `reporter` after every evaluation (including the one at
    /// step 0), in order; return the last evaluation. Never prints and never writes files.
    fn train(spec: &RunSpec, config: &Self::Config, reporter: &mut Reporter<'_>) -> TrainResult;

    /// Whether [`Learner::train_checkpointed`] saves checkpoints (the default: no).
    const CHECKPOINTS: bool = false;

    /// [`Learner::train`], saving checkpoints through `checkpoints` and going on from
    /// its `resume`, so that a run stopped midway loses at most `every` and one interval
    /// between checkpoint points. The default trains from the start and saves none.
    fn train_checkpointed(
        spec: &RunSpec,
        config: &Self::Config,
        reporter: &mut Reporter<'_>,
        checkpoints: RunCheckpoints<'_>,
    ) -> TrainResult {
        let _ = checkpoints;
        Self::train(spec, config, reporter)
    }
}

/// A learner with its configuration type erased to TOML, as the harness drives it.
pub trait Runner: Send + Sync {
    /// The algorithm this runner trains.
    fn algorithm(&self) -> Algorithm;

    /// The fully resolved configuration: the preset's, with `overrides` merged in
    /// (unknown keys and invalid values are errors), as a TOML table.
    fn resolve(
        &self,
        source: PresetSource,
        task: TaskName,
        overrides: &toml::Table,
    ) -> Result<toml::Table, HarnessError>;

    /// [`Learner::validate`] of a configuration produced by [`Runner::resolve`].
    fn validate(&self, resolved: &toml::Table, task: &Task) -> Result<(), HarnessError>;

    /// Train one run with a configuration produced by [`Runner::resolve`], with
    /// checkpoints where `checkpoints` is given and the learner saves them.
    fn train(
        &self,
        spec: &RunSpec,
        resolved: &toml::Table,
        reporter: &mut Reporter<'_>,
        checkpoints: Option<RunCheckpoints<'_>>,
    ) -> TrainResult;

    /// Whether the learner saves checkpoints ([`Learner::CHECKPOINTS`]).
    fn checkpoints(&self) -> bool;
}

/// The [`Runner`] of a [`Learner`].
pub struct TypedRunner<L: Learner> {
    algorithm: Algorithm,
    _learner: PhantomData<fn() -> L>,
}

impl<L: Learner> TypedRunner<L> {
    /// The runner that trains `algorithm` with learner `L`.
    pub fn new(algorithm: Algorithm) -> Self {
        Self {
            algorithm,
            _learner: PhantomData,
        }
    }
}

impl<L: Learner> Runner for TypedRunner<L> {
    fn algorithm(&self) -> Algorithm {
        self.algorithm
    }

    fn resolve(
        &self,
        source: PresetSource,
        task: TaskName,
        overrides: &toml::Table,
    ) -> Result<toml::Table, HarnessError> {
        let what = format!("algorithm {}", self.algorithm);
        let bad = |e: &dyn fmt::Display| HarnessError::BadConfig {
            what: what.clone(),
            reason: crate::config::with_field_hint(one_line(&e.to_string())),
        };
        let resolve = |overrides: &toml::Table| -> Result<toml::Table, HarnessError> {
            let mut merged = toml::Table::try_from(L::preset(source, task)).map_err(|e| bad(&e))?;
            merge_into(&mut merged, overrides);
            let config: L::Config = merged.try_into().map_err(|e| bad(&e))?;
            toml::Table::try_from(config).map_err(|e| bad(&e))
        };
        let resolved = resolve(overrides)?;
        // A key the resolved table lacks is still valid if it names a field written only
        // away from its default (e.g. `fit_epochs`) and is set to that default: dropping
        // it then changes nothing.
        let omitted_default = |path: &[String]| {
            let mut fewer = overrides.clone();
            remove_path(&mut fewer, path);
            resolve(&fewer).is_ok_and(|r| r == resolved)
        };
        check_known_keys(overrides, &resolved, &[], &what, &omitted_default)?;
        Ok(resolved)
    }

    fn validate(&self, resolved: &toml::Table, task: &Task) -> Result<(), HarnessError> {
        let bad = |e: &dyn fmt::Display| HarnessError::BadConfig {
            what: format!(
                "algorithm {} on {}",
                self.algorithm,
                envs::Pomdp::name(task)
            ),
            reason: one_line(&e.to_string()),
        };
        let config: L::Config = resolved.clone().try_into().map_err(|e| bad(&e))?;
        L::validate(&config, task).map_err(|e| bad(&e))
    }

    fn train(
        &self,
        spec: &RunSpec,
        resolved: &toml::Table,
        reporter: &mut Reporter<'_>,
        checkpoints: Option<RunCheckpoints<'_>>,
    ) -> TrainResult {
        let config: L::Config = resolved.clone().try_into()?;
        match checkpoints {
            Some(c) => L::train_checkpointed(spec, &config, reporter, c),
            None => L::train(spec, &config, reporter),
        }
    }

    fn checkpoints(&self) -> bool {
        L::CHECKPOINTS
    }
}

/// Maps each algorithm to the runner that trains it.
pub trait Registry: Send + Sync {
    /// The runner of `algorithm`, or [`HarnessError::NotBuilt`].
    fn runner(&self, algorithm: Algorithm) -> Result<Arc<dyn Runner>, HarnessError>;
}

/// The learners compiled into this binary.
///
/// When a learner crate is merged, its arm becomes
/// `Ok(Arc::new(TypedRunner::<p3o::Recurrent>::new(algorithm)))`; until then the arm
/// reports that the algorithm is not built in. No results are ever made up.
#[derive(Debug, Clone, Copy, Default)]
pub struct BuiltIn;

impl Registry for BuiltIn {
    fn runner(&self, algorithm: Algorithm) -> Result<Arc<dyn Runner>, HarnessError> {
        match algorithm {
            Algorithm::P3o => Ok(Arc::new(TypedRunner::<crate::learners::P3oRecurrent>::new(
                algorithm,
            ))),
            Algorithm::P3oAttention => Ok(Arc::new(
                TypedRunner::<crate::learners::P3oAttention>::new(algorithm),
            )),
            Algorithm::Slac => Ok(Arc::new(TypedRunner::<crate::learners::Slac>::new(
                algorithm,
            ))),
            Algorithm::Dvrl => Ok(Arc::new(TypedRunner::<crate::learners::Dvrl>::new(
                algorithm,
            ))),
            Algorithm::Dualsmc => Ok(Arc::new(TypedRunner::<crate::learners::DualSmc>::new(
                algorithm,
            ))),
        }
    }
}

/// Whether `algorithm` is available in `registry` (for `harness list`).
pub fn is_built(registry: &dyn Registry, algorithm: Algorithm) -> bool {
    registry.runner(algorithm).is_ok()
}
