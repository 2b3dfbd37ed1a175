//! The harness's error type. Every error names what is wrong and, where there is a
//! closed set of valid values, lists them. [`HarnessError::is_usage`] separates bad
//! input (exit code 2) from failures while running (exit code 1).

use std::path::PathBuf;
use thiserror::Error;

/// What can go wrong in the harness.
#[derive(Debug, Error)]
pub enum HarnessError {
    /// An algorithm name that is not registered.
    #[error("unknown algorithm `{name}`; valid algorithms are: {valid}")]
    UnknownAlgorithm {
        /// The name asked for.
        name: String,
        /// The registered names, comma-separated.
        valid: String,
    },
    /// A task name that is not registered.
    #[error("{0}")]
    UnknownTask(#[from] envs::EnvError),
    /// A preset name that is not registered.
    #[error("unknown preset `{name}`; valid presets are: {valid}")]
    UnknownPreset {
        /// The name asked for.
        name: String,
        /// The registered names, comma-separated.
        valid: String,
    },
    /// A preset that does not define the requested task.
    #[error("preset `{preset}` does not define task `{task}`; it defines: {defined}")]
    PresetLacksTask {
        /// The preset.
        preset: String,
        /// The task asked for.
        task: String,
        /// The tasks the preset defines.
        defined: String,
    },
    /// A `--set key=value` argument that cannot be parsed.
    #[error(
        "malformed --set `{arg}`: {reason}; expected KEY=VALUE with a TOML value, e.g. `p3o.smc.tempering=0.3`, `task.light_dark.dynamics=trapezoidal`"
    )]
    BadSet {
        /// The argument as given.
        arg: String,
        /// Why it failed.
        reason: String,
    },
    /// A configuration file that cannot be read or parsed.
    #[error("malformed config file {}: {reason}", path.display())]
    BadConfigFile {
        /// The file.
        path: PathBuf,
        /// Why it failed (the TOML parser's message, on one line).
        reason: String,
    },
    /// A configuration value rejected by the algorithm or task.
    #[error("invalid configuration for {what}: {reason}")]
    BadConfig {
        /// Which configuration (`algorithm p3o`, `task options`).
        what: String,
        /// Why it was rejected.
        reason: String,
    },
    /// An override naming a key that the configuration does not have.
    #[error("unknown configuration key `{key}` for {what}{hint}; valid keys here are: {valid}")]
    UnknownKey {
        /// The dotted key.
        key: String,
        /// Which configuration.
        what: String,
        /// `; did you mean `…`?` with the nearest valid key, or empty.
        hint: String,
        /// The keys at that level.
        valid: String,
    },
    /// A budget of zero steps.
    #[error("budget must be a positive number of environment steps, got {0}")]
    ZeroBudget(u64),
    /// A seed list that cannot be parsed or is empty.
    #[error(
        "bad --seeds `{arg}`: {reason}; expected a range `A..B` (B exclusive) or `A..=B`, a list `0,3,7` or one seed"
    )]
    BadSeeds {
        /// The argument as given.
        arg: String,
        /// Why it failed.
        reason: String,
    },
    /// A shard specification that cannot be parsed.
    #[error("bad --shard `{arg}`: expected I/N with 0 <= I < N (e.g. `0/4`)")]
    BadShard {
        /// The argument as given.
        arg: String,
    },
    /// An output directory that already holds results of another configuration.
    #[error("{} already holds results of a different configuration ({detail}); use another --out or remove that directory, nothing was overwritten", dir.display())]
    ConfigConflict {
        /// The `<out>/<task>/<algorithm>` directory.
        dir: PathBuf,
        /// What differs.
        detail: String,
    },
    /// A run directory in which another process is running a seed right now.
    #[error("{} is in use: {what} ({} is held by a running harness); wait for it to finish or use another --out, nothing was changed", dir.display(), lock.display())]
    RunInProgress {
        /// The `<out>/<task>/<algorithm>` directory.
        dir: PathBuf,
        /// The lock file that is held.
        lock: PathBuf,
        /// Why that stops this command.
        what: String,
    },
    /// An algorithm whose crate is not merged into this harness yet.
    #[error("algorithm `{0}` is not built into this harness yet")]
    NotBuilt(String),
    /// A path given on the command line that is missing or of the wrong kind.
    #[error("{} {reason}", path.display())]
    BadPath {
        /// The path.
        path: PathBuf,
        /// What is wrong with it, and what it was given for.
        reason: String,
    },
    /// A directory without any run CSVs where some were expected.
    #[error("no run CSVs (`<task>/<algorithm>/seed-<k>.csv`) and no CSV of a special figure (`light_dark_belief.csv`, `smc_policy_training.csv` beside `lqg_optimal_baseline.csv`, …) found under {}", .0.display())]
    NoRuns(PathBuf),
    /// A CSV with missing columns or unparsable values.
    #[error("bad CSV {}: {reason}", path.display())]
    BadCsv {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
    /// A file-system failure.
    #[error("{action} {}: {source}", path.display())]
    Io {
        /// What was being done (`writing`, `reading`, …).
        action: &'static str,
        /// The path.
        path: PathBuf,
        /// The underlying error.
        source: std::io::Error,
    },
    /// A figure that plotters could not draw.
    #[error("drawing {}: {reason}", path.display())]
    Plot {
        /// The output file.
        path: PathBuf,
        /// plotters' message.
        reason: String,
    },
    /// A training run that failed.
    #[error("run {run} failed: {reason}")]
    RunFailed {
        /// `<task>/<algorithm>/seed-<k>`.
        run: String,
        /// The learner's message.
        reason: String,
    },
}

impl HarnessError {
    /// Whether the error is bad input from the user (exit code 2) rather than a failure
    /// while running (exit code 1; a directory in use by another run is such a state, to
    /// retry later, not bad input).
    pub fn is_usage(&self) -> bool {
        !matches!(
            self,
            HarnessError::Io { .. }
                | HarnessError::RunInProgress { .. }
                | HarnessError::Plot { .. }
                | HarnessError::RunFailed { .. }
                | HarnessError::BadCsv { .. }
        )
    }

    /// Shorthand for an [`HarnessError::Io`].
    pub fn io(action: &'static str, path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        HarnessError::Io {
            action,
            path: path.into(),
            source,
        }
    }
}

/// Collapse a multi-line message (TOML parser errors) into one line.
pub(crate) fn one_line(msg: &str) -> String {
    msg.split('\n')
        .map(str::trim)
        .filter(|l| !l.is_empty())
        .collect::<Vec<_>>()
        .join(" ")
}
