//! Sweeps: the grid of (task, algorithm, seed) runs, its deterministic sharding, the
//! plan (resolved configurations, directory guards, skipping finished runs) and the
//! parallel execution of the plan.
//!
//! Planning checks everything before anything runs: unknown names, presets, overrides,
//! budgets, learners that are not built in, and output directories that hold results
//! of another configuration are all reported before the first run starts.

use crate::algo::{Algorithm, CheckpointUse, Registry, RunCheckpoints, RunSpec, Runner};
use crate::config::{
    Overrides, Preset, Provenance, ResolvedConfig, RunSection, resolve_task_options,
};
use crate::error::HarnessError;
use crate::figures::special::{BeliefTrajectory, belief_figure};
use crate::output::{
    DirCheck, RunLock, RunRecorder, atomic_write, checkpoint_file, config_difference, is_held,
    lock_file, prepare_run_dir, read_run_config, remove_stale_checkpoint_temporaries, run_csv,
    run_dir,
};
use crate::progress::Progress;
use envs::{Pomdp, Task, TaskName};
use std::fmt;
use std::fs;
use std::path::{Path, PathBuf};
use std::str::FromStr;
use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::{Duration, Instant};

/// The most seeds one `--seeds` may name: far more than any sweep trains, few enough that
/// a mistyped range (an extra zero or two) is an error instead of a plan of billions of
/// runs held in memory.
pub const MAX_SEEDS: u64 = 100_000;

/// Parse `--seeds`: `A..B` (B exclusive), `A..=B`, a comma list, or one seed; at most
/// [`MAX_SEEDS`] of them.
pub fn parse_seeds(arg: &str) -> Result<Vec<u64>, HarnessError> {
    let bad = |reason: &str| HarnessError::BadSeeds {
        arg: arg.to_string(),
        reason: reason.to_string(),
    };
    let num = |s: &str| {
        s.trim()
            .parse::<u64>()
            .map_err(|_| bad(&format!("`{}` is not a non-negative integer", s.trim())))
    };
    let too_many = |n: u128| {
        bad(&format!(
            "it names {n} seeds; at most {MAX_SEEDS} are allowed (a typo in the range?)"
        ))
    };
    let range = |lo: u64, hi_exclusive: u128| {
        let n = hi_exclusive.saturating_sub(lo as u128);
        if n > MAX_SEEDS as u128 {
            return Err(too_many(n));
        }
        Ok((0..n as u64).map(|k| lo + k).collect())
    };
    let seeds: Vec<u64> = if let Some((a, b)) = arg.split_once("..=") {
        range(num(a)?, num(b)? as u128 + 1)?
    } else if let Some((a, b)) = arg.split_once("..") {
        range(num(a)?, num(b)? as u128)?
    } else {
        arg.split(',').map(num).collect::<Result<_, _>>()?
    };
    if seeds.len() as u64 > MAX_SEEDS {
        return Err(too_many(seeds.len() as u128));
    }
    if seeds.is_empty() {
        return Err(bad("the range is empty"));
    }
    let mut sorted = seeds.clone();
    sorted.sort_unstable();
    sorted.dedup();
    if sorted.len() != seeds.len() {
        return Err(bad("a seed is listed twice"));
    }
    Ok(seeds)
}

/// A 1/N slice of a sweep: the runs whose grid index is `index` modulo `count`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Shard {
    /// This shard, `0 ≤ index < count`.
    pub index: usize,
    /// Number of shards.
    pub count: usize,
}

impl Default for Shard {
    fn default() -> Self {
        Shard { index: 0, count: 1 }
    }
}

impl FromStr for Shard {
    type Err = HarnessError;
    fn from_str(s: &str) -> Result<Self, HarnessError> {
        let bad = || HarnessError::BadShard { arg: s.to_string() };
        let (i, n) = s.split_once('/').ok_or_else(bad)?;
        let index: usize = i.trim().parse().map_err(|_| bad())?;
        let count: usize = n.trim().parse().map_err(|_| bad())?;
        if count == 0 || index >= count {
            return Err(bad());
        }
        Ok(Shard { index, count })
    }
}

impl fmt::Display for Shard {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}/{}", self.index, self.count)
    }
}

impl Shard {
    /// The grid positions of this shard. Round-robin, so every shard gets a similar mix
    /// of tasks and algorithms; the shards of one `count` are disjoint and cover the grid.
    pub fn positions(self, len: usize) -> impl Iterator<Item = usize> {
        (self.index..len).step_by(self.count)
    }
}

/// One run of a sweep.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct RunKey {
    /// The task.
    pub task: TaskName,
    /// The algorithm.
    pub algorithm: Algorithm,
    /// The seed.
    pub seed: u64,
}

impl fmt::Display for RunKey {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}/{}/seed-{}", self.task, self.algorithm, self.seed)
    }
}

/// The full grid, task-major, then algorithm, then seed (in the order given).
pub fn grid(tasks: &[TaskName], algorithms: &[Algorithm], seeds: &[u64]) -> Vec<RunKey> {
    let mut v = Vec::with_capacity(tasks.len() * algorithms.len() * seeds.len());
    for &task in tasks {
        for &algorithm in algorithms {
            for &seed in seeds {
                v.push(RunKey {
                    task,
                    algorithm,
                    seed,
                });
            }
        }
    }
    v
}

/// What a sweep is asked to do.
#[derive(Debug, Clone)]
pub struct SweepRequest {
    /// Algorithms, in order.
    pub algorithms: Vec<Algorithm>,
    /// Tasks, in order.
    pub tasks: Vec<TaskName>,
    /// Seeds.
    pub seeds: Vec<u64>,
    /// The preset.
    pub preset: Preset,
    /// Budget override (else the preset's per task).
    pub budget: Option<u64>,
    /// Config-file and `--set` overrides.
    pub overrides: Overrides,
    /// This process's shard.
    pub shard: Shard,
    /// Output root.
    pub out: PathBuf,
    /// Plan only: check the directories but write and remove nothing.
    pub dry_run: bool,
    /// Least wall-clock time between two checkpoints of a run whose learner saves them
    /// (`seed-<k>.checkpoint`); `None`: no checkpoints are saved or resumed from.
    pub checkpoint_every: Option<Duration>,
}

/// A run that is due.
pub struct PlannedRun {
    /// Which run.
    pub key: RunKey,
    /// Its `<out>/<task>/<algorithm>` directory.
    pub dir: PathBuf,
    /// Its resolved configuration.
    pub config: Arc<ResolvedConfig>,
    /// The learner.
    pub runner: Arc<dyn Runner>,
    /// Task, seed and budget.
    pub spec: RunSpec,
    /// [`SweepRequest::checkpoint_every`].
    pub checkpoint_every: Option<Duration>,
}

/// The outcome of planning.
pub struct Plan {
    /// Runs to do, in grid order.
    pub runs: Vec<PlannedRun>,
    /// Runs of this shard whose CSV already exists.
    pub skipped: Vec<RunKey>,
    /// Size of the whole grid (all shards).
    pub grid_len: usize,
    /// Remarks for the user (results made by another build).
    pub notes: Vec<String>,
}

/// Plan a sweep: validate every input, resolve each (task, algorithm) configuration,
/// guard the output directories (writing their `config.toml`), and list the runs of
/// this shard that are not finished yet.
///
/// The resolved algorithm table gets the run's budget in its own budget field
/// ([`Algorithm::budget_key`]), where the preset's default would otherwise stand.
pub fn plan(req: &SweepRequest, registry: &dyn Registry) -> Result<Plan, HarnessError> {
    if let Some(b) = req.budget
        && b == 0
    {
        return Err(HarnessError::ZeroBudget(b));
    }
    let task_options = resolve_task_options(&req.overrides.task)?;
    let keys = grid(&req.tasks, &req.algorithms, &req.seeds);
    let mine: Vec<RunKey> = req.shard.positions(keys.len()).map(|i| keys[i]).collect();

    // Phase 1, learner-independent: presets, budgets, and a first directory check.
    let mut pairs = Vec::new();
    for &task in &req.tasks {
        for &algorithm in &req.algorithms {
            let (source, default_budget) = req.preset.resolve(task)?;
            let overridden = override_budget(&req.overrides.algorithm(algorithm), algorithm)?;
            let run = RunSection {
                algorithm,
                task,
                preset: req.preset,
                budget: req.budget.or(overridden).unwrap_or(default_budget),
            };
            let pre = ResolvedConfig {
                run,
                task_options,
                algorithm: toml::Table::new(),
                provenance: Provenance::current(),
            };
            let dir = run_dir(&req.out, task, algorithm);
            prepare_run_dir(&dir, &pre, DirCheck::Preliminary)?;
            pairs.push((pre, source, dir));
        }
    }
    // Phase 2: the learners resolve their configurations and check them for the task.
    let mut resolved = Vec::new();
    let mut notes = Vec::new();
    for (mut config, source, dir) in pairs {
        let runner = registry.runner(config.run.algorithm)?;
        config.algorithm = runner.resolve(
            source,
            config.run.task,
            &req.overrides.algorithm(config.run.algorithm),
        )?;
        set_budget(
            &mut config.algorithm,
            config.run.algorithm,
            config.run.budget,
        );
        let task = Task::new(config.run.task, &config.task_options);
        runner.validate(&config.algorithm, &task)?;
        if let BudgetMeaning::NoLearning { starts } = budget_meaning(&config, task.horizon()) {
            notes.push(format!(
                "{} on {}: the budget {} is not above sac.learning_starts ({starts}): \
                 these runs collect random-action episodes only and take no gradient step",
                config.run.algorithm, config.run.task, config.run.budget
            ));
        }
        resolved.push((Arc::new(config), runner, dir));
    }
    notes.extend(check_unused_overrides(req, registry)?);
    if let Some(w) = &req.overrides.written_run
        && let Some(t) = w.task
        && !req.tasks.contains(&t)
    {
        let tasks: Vec<&str> = req.tasks.iter().map(|t| t.as_str()).collect();
        notes.push(format!(
            "{} was written for {} on {t}; its settings are applied on {} here",
            w.path.display(),
            w.algorithm,
            tasks.join(", ")
        ));
    }
    if req.tasks.contains(&TaskName::Linear2d)
        && let Some(a) = req.algorithms.iter().find(|a| a.is_baseline())
    {
        notes.push(format!(
            "{a} on linear-2d: the baselines score T+1 rewards R(s_t, a_t) where P3O scores T \
             rewards R(s_t, a_(t-1)) (EVALUATION.md §2), which differ a lot on linear-2d; \
             the reference ran no baseline there, so compare them with P3O elsewhere"
        ));
    }
    // Phase 3: check every directory of this shard, then (unless a dry run) write their
    // configs, and list the due runs. Nothing is written before all of them pass.
    let mut dirs: Vec<(Arc<ResolvedConfig>, PathBuf)> = Vec::new();
    for key in &mine {
        if let Some((c, _, d)) = resolved
            .iter()
            .find(|(c, _, _)| c.run.task == key.task && c.run.algorithm == key.algorithm)
            && !dirs.iter().any(|(_, dd)| dd == d)
        {
            dirs.push((c.clone(), d.clone()));
        }
    }
    for (config, dir) in &dirs {
        let note = prepare_run_dir(dir, config, DirCheck::Full)?;
        if req.dry_run {
            notes.extend(note);
        }
        // A directory a run is due in must take its files; one whose runs have all
        // finished is only read (an archived, read-only results tree can be planned).
        let due = mine.iter().any(|k| {
            k.task == config.run.task
                && k.algorithm == config.run.algorithm
                && !run_csv(dir, k.seed).exists()
        });
        if due {
            crate::output::check_writable(dir, "--out")?;
        }
    }
    if !req.dry_run {
        for (config, dir) in &dirs {
            notes.extend(prepare_run_dir(dir, config, DirCheck::Write)?);
        }
    }
    let mut runs = Vec::new();
    let mut skipped = Vec::new();
    for key in mine {
        let (config, runner, dir) = resolved
            .iter()
            .find(|(c, _, _)| c.run.task == key.task && c.run.algorithm == key.algorithm)
            .map(|(c, r, d)| (c.clone(), r.clone(), d.clone()))
            .ok_or_else(|| HarnessError::BadConfig {
                what: "sweep".into(),
                reason: format!("no configuration planned for {key}"),
            })?;
        if run_csv(&dir, key.seed).exists() {
            skipped.push(key);
            continue;
        }
        if req.dry_run && is_held(&lock_file(&dir, key.seed)) {
            notes.push(format!(
                "{key} is being run by another process now: this run would refuse it"
            ));
        }
        let spec = RunSpec {
            task: Task::new(key.task, &config.task_options),
            seed: key.seed,
            budget: config.run.budget,
        };
        runs.push(PlannedRun {
            key,
            dir,
            config,
            runner,
            spec,
            checkpoint_every: req.checkpoint_every,
        });
    }
    Ok(Plan {
        runs,
        skipped,
        grid_len: keys.len(),
        notes,
    })
}

/// Check the overrides of algorithms that are not in the sweep against their own
/// configurations (a misspelt key is an error even where it would have no effect), and
/// say that they are not used.
fn check_unused_overrides(
    req: &SweepRequest,
    registry: &dyn Registry,
) -> Result<Vec<String>, HarnessError> {
    let mut notes = Vec::new();
    for (&algorithm, table) in &req.overrides.algorithms {
        if req.algorithms.contains(&algorithm) || table.is_empty() {
            continue;
        }
        let Some(&task) = req.tasks.first() else {
            break;
        };
        let (source, _) = req.preset.resolve(task)?;
        if let Ok(runner) = registry.runner(algorithm) {
            runner.resolve(source, task, table)?;
        }
        let used =
            if algorithm == Algorithm::P3o && req.algorithms.contains(&Algorithm::P3oAttention) {
                " (`p3o.*` sets only the recurrent p3o; p3o-attention takes `p3o-attention.*`)"
            } else {
                ""
            };
        notes.push(format!(
            "`{algorithm}.*` settings are given, but {algorithm} is not in this run: they have no effect{used}"
        ));
    }
    let given = |a: Algorithm| {
        req.overrides
            .algorithms
            .get(&a)
            .is_some_and(|t| !t.is_empty())
    };
    let runs = |a: Algorithm| req.algorithms.contains(&a);
    if runs(Algorithm::P3o)
        && runs(Algorithm::P3oAttention)
        && given(Algorithm::P3o)
        && !given(Algorithm::P3oAttention)
    {
        notes.push(
            "`p3o.*` settings apply to p3o (the recurrent policy) only; p3o-attention keeps its \
             preset unless given `p3o-attention.*`"
                .into(),
        );
    }
    Ok(notes)
}

/// How a sweep went.
#[derive(Debug, Default)]
pub struct SweepOutcome {
    /// CSVs written.
    pub finished: Vec<PathBuf>,
    /// Runs that failed, with the reason.
    pub failed: Vec<(RunKey, HarnessError)>,
}

/// Run one planned run to completion: train, record every report, write the CSV.
pub fn execute_run(run: &PlannedRun, progress: &Progress) -> Result<PathBuf, HarnessError> {
    let label = run.key.to_string();
    let budget = run.spec.budget;
    let (steps, about) = match budget_meaning(&run.config, run.spec.task.horizon()) {
        BudgetMeaning::Iterations { count, each } => (
            count * each,
            format!(
                "budget {budget} steps: {count} iteration{} of {each} steps, to step {}",
                if count == 1 { "" } else { "s" },
                count * each
            ),
        ),
        BudgetMeaning::NoLearning { starts } => (
            budget,
            format!("budget {budget} steps, not above learning_starts {starts}: no learning"),
        ),
        BudgetMeaning::Steps => (budget, format!("budget {budget} steps")),
    };
    let bar = progress.start_run(&label, steps, &about);
    // Held until the run's files are written: another process cannot run this seed here,
    // nor replace the directory's configuration under it. Taking it also checks, before
    // any training, that the directory can be written. Under it, the directory is checked
    // again: another process may have finished this seed, or given the directory another
    // configuration, since this sweep was planned.
    let checked = RunLock::acquire(&run.dir, run.key.seed).and_then(|lock| {
        if let Some(w) = lock.warning() {
            progress.println(&format!("{label}: warning: {w}"));
        }
        let csv = run_csv(&run.dir, run.key.seed);
        if csv.exists() {
            return Ok((lock, Some(csv)));
        }
        let detail = match read_run_config(&run.dir)? {
            Some(there) => config_difference(&there, &run.config, true),
            None => Some("its config.toml is gone".into()),
        };
        if let Some(detail) = detail {
            return Err(HarnessError::ConfigConflict {
                dir: run.dir.clone(),
                detail: format!(
                    "{detail}; another process changed it after this sweep was planned"
                ),
            });
        }
        Ok((lock, None))
    });
    let _lock = match checked {
        Ok((_, Some(csv))) => {
            let msg = format!("finished by another process meanwhile -> {}", csv.display());
            progress.end_run(bar, true, &msg);
            return Ok(csv);
        }
        Ok((lock, None)) => lock,
        Err(e) => {
            let e = HarnessError::RunFailed {
                run: label,
                reason: e.to_string(),
            };
            progress.end_run(bar, false, &format!("FAILED: {e}"));
            return Err(e);
        }
    };
    if let Err(e) = remove_stale_checkpoint_temporaries(&run.dir, run.key.seed) {
        progress.println(&format!("{label}: warning: {e}"));
    }
    let mut recorder = RunRecorder::new(&run.dir, run.key.seed);
    let mut partial_belief_ok = true;
    let started = Instant::now();
    let checkpoint = checkpoint_file(&run.dir, run.key.seed);
    // The step of the checkpoint the run goes on from: its evaluations up to there come
    // again from the checkpoint, into the CSV, but are not shown as new.
    let resumed_at = std::cell::Cell::new(None);
    let (mut save, mut note) = (
        checkpoint_saver(&label, &checkpoint, progress),
        checkpoint_note(&label, &checkpoint, progress, &resumed_at),
    );
    let checkpoints = run
        .checkpoint_every
        .filter(|_| run.runner.checkpoints())
        .map(|every| RunCheckpoints {
            build: crate::config::build_identity().to_string(),
            every,
            resume: read_checkpoint(&label, &checkpoint, progress),
            save: &mut save,
            note: &mut note,
        });
    let result = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        run.runner.train(
            &run.spec,
            &run.config.algorithm,
            &mut |r| {
                if let Some(warning) = recorder.record(r) {
                    progress.println(&format!("{label}: warning: {warning}"));
                }
                // The partial belief path, like the partial CSV, only serves an
                // interrupted run: a failed write is a warning.
                if partial_belief_ok
                    && let Err(e) = write_partial_belief(run, r.evaluation.as_deref())
                {
                    partial_belief_ok = false;
                    progress.println(&format!("{label}: warning: {e}; the run goes on"));
                }
                if resumed_at.get().is_none_or(|step| r.step > step) {
                    bar.report(r);
                }
            },
            checkpoints,
        )
    }));
    let mut note = String::new();
    let outcome = match result {
        // The belief path first: a finished CSV means the whole run is on disk.
        Ok(Ok(evaluation)) => write_belief(run, evaluation.as_ref(), progress)
            .map(|max_x| {
                if let Some(x) = max_x.filter(|_| run.key.task == TaskName::LightDark2d) {
                    note = format!(" (mean belief max x {x:.2})");
                }
            })
            .and_then(|()| recorder.finish())
            .map(|(path, warning)| {
                if let Some(w) = warning {
                    progress.println(&format!("{label}: warning: {w}"));
                }
                // The run is on disk: its checkpoint has served.
                match fs::remove_file(&checkpoint) {
                    Err(e) if e.kind() != std::io::ErrorKind::NotFound => {
                        let e = HarnessError::io("removing", &checkpoint, e);
                        progress.println(&format!("{label}: warning: {e}"));
                    }
                    _ => {}
                }
                path
            }),
        Ok(Err(e)) => Err(HarnessError::RunFailed {
            run: label.clone(),
            reason: e.to_string(),
        }),
        Err(panic) => Err(HarnessError::RunFailed {
            run: label.clone(),
            reason: format!(
                "the learner panicked: {}",
                panic
                    .downcast_ref::<String>()
                    .map(String::as_str)
                    .or_else(|| panic.downcast_ref::<&str>().copied())
                    .unwrap_or("(no message)")
            ),
        }),
    };
    let msg = match &outcome {
        Ok(p) => format!(
            "done in {:.1}s -> {}{note}",
            started.elapsed().as_secs_f64(),
            p.display()
        ),
        Err(e) => format!("FAILED after {:.1}s: {e}", started.elapsed().as_secs_f64()),
    };
    progress.end_run(bar, outcome.is_ok(), &msg);
    outcome
}

/// The checkpoint an earlier attempt of a run left at `path`, if any (a file that
/// cannot be read is a warning: the run then trains from the start).
fn read_checkpoint(label: &str, path: &Path, progress: &Progress) -> Option<Vec<u8>> {
    match fs::read(path) {
        Ok(bytes) => Some(bytes),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => None,
        Err(e) => {
            let e = HarnessError::io("reading", path, e);
            progress.println(&format!("{label}: warning: {e}; training from the start"));
            None
        }
    }
}

/// The `save` of a run's [`RunCheckpoints`]: write each checkpoint to `path` atomically
/// (a failure is a warning, once: the run goes on, and an earlier checkpoint stays
/// whole) and tell the interrupt account.
fn checkpoint_saver<'a>(
    label: &'a str,
    path: &'a Path,
    progress: &'a Progress,
) -> impl FnMut(&[u8], u64) + 'a {
    let mut failed = false;
    move |bytes: &[u8], step: u64| match crate::interrupt::save_checkpoint(label, step, || {
        atomic_write(path, bytes)
    }) {
        Ok(()) => {}
        Err(e) if !failed => {
            failed = true;
            progress.println(&format!(
                "{label}: warning: {e}; the run goes on, but an interruption now loses what it learns after its last checkpoint"
            ));
        }
        Err(_) => {}
    }
}

/// The `note` of a run's [`RunCheckpoints`]: say what the run does with its checkpoint at
/// `path` and tell the interrupt account; an unusable one is removed (the run's next
/// checkpoint would replace it anyway).
fn checkpoint_note<'a>(
    label: &'a str,
    path: &'a Path,
    progress: &'a Progress,
    resumed_at: &'a std::cell::Cell<Option<u64>>,
) -> impl FnMut(CheckpointUse) + 'a {
    move |what: CheckpointUse| {
        let (why, not_used, start) = match what {
            CheckpointUse::Resumed { step, detail } => {
                resumed_at.set(Some(step));
                crate::interrupt::checkpointed(label, step);
                progress.println(&format!(
                    "{label}: goes on from its checkpoint at step {step} ({detail})"
                ));
                return;
            }
            CheckpointUse::Unusable(why) => (why, "is not used", "trains from its start"),
            CheckpointUse::Refused(why) => (
                why,
                "could not be restored after all",
                "trains from its start instead",
            ),
        };
        resumed_at.set(None);
        crate::interrupt::forget_checkpoint(label);
        let removed = match fs::remove_file(path) {
            Ok(()) => "removed it".to_string(),
            Err(e) => format!("could not remove it ({e})"),
        };
        progress.println(&format!(
            "{label}: warning: its checkpoint {not_used}: {why}; {removed}, and the run {start}"
        ));
    }
}

/// `<run dir>/beliefs/seed-<k>/`: where a run's final mean belief path goes (a folder per
/// seed, so the figure file keeps the name `harness figures` draws it from).
pub fn belief_dir(run_dir: &std::path::Path, seed: u64) -> PathBuf {
    run_dir.join("beliefs").join(format!("seed-{seed}"))
}

/// The file under [`belief_dir`] that holds the latest evaluation's belief path while a
/// run is going (`light_dark_belief.partial.csv` beside the final `light_dark_belief.csv`):
/// an interrupted run keeps the path of its last evaluation. The figures ignore it.
pub fn partial_belief_file(final_file: &str) -> String {
    match final_file.strip_suffix(".csv") {
        Some(stem) => format!("{stem}.partial.csv"),
        None => format!("{final_file}.partial"),
    }
}

/// Write an evaluation's rollout-averaged belief path of a run on a task with a
/// trajectory figure into `file` of its belief folder; returns its largest mean `x`,
/// `None` when nothing was written.
fn write_belief_file(
    run: &PlannedRun,
    evaluation: Option<&envs::rollout::Evaluation>,
    file: impl Fn(&'static str) -> String,
) -> Result<Option<f64>, HarnessError> {
    let (Some(ev), Some((name, x, y))) = (evaluation, belief_figure(run.key.task)) else {
        return Ok(None);
    };
    let path = BeliefTrajectory::from_evaluation(ev, x, y)?;
    let dir = belief_dir(&run.dir, run.key.seed);
    std::fs::create_dir_all(&dir).map_err(|e| HarnessError::io("creating", &dir, e))?;
    atomic_write(&dir.join(file(name)), path.to_csv().as_bytes())?;
    Ok(Some(path.max_x()))
}

/// The latest evaluation's belief path, written after every report (see
/// [`partial_belief_file`]).
fn write_partial_belief(
    run: &PlannedRun,
    evaluation: Option<&envs::rollout::Evaluation>,
) -> Result<(), HarnessError> {
    write_belief_file(run, evaluation, partial_belief_file).map(|_| ())
}

/// Write the final evaluation's belief path (and remove the partial one: a failure there
/// is a warning); returns its largest mean `x`, `None` when nothing was written.
fn write_belief(
    run: &PlannedRun,
    evaluation: Option<&envs::rollout::Evaluation>,
    progress: &Progress,
) -> Result<Option<f64>, HarnessError> {
    let max_x = write_belief_file(run, evaluation, str::to_string)?;
    if let Some((name, _, _)) = belief_figure(run.key.task) {
        let partial = belief_dir(&run.dir, run.key.seed).join(partial_belief_file(name));
        match std::fs::remove_file(&partial) {
            Ok(()) => {}
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
            Err(e) => progress.println(&format!(
                "{}: warning: {}",
                run.key,
                HarnessError::io("removing", partial, e)
            )),
        }
    }
    Ok(max_x)
}

/// Run the plan with `jobs` runs in parallel (each learner may use rayon inside). A
/// failed run does not stop the others; its partial CSV stays, its CSV is not written.
pub fn execute(plan: &Plan, jobs: usize, progress: &Progress) -> SweepOutcome {
    let next = AtomicUsize::new(0);
    let results = std::sync::Mutex::new(Vec::new());
    std::thread::scope(|scope| {
        for _ in 0..jobs.max(1).min(plan.runs.len().max(1)) {
            scope.spawn(|| {
                loop {
                    let i = next.fetch_add(1, Ordering::SeqCst);
                    let Some(run) = plan.runs.get(i) else { break };
                    let label = run.key.to_string();
                    crate::interrupt::run_started(&label);
                    let r = execute_run(run, progress);
                    crate::interrupt::run_ended(&label, r.is_ok());
                    if let Ok(mut v) = results.lock() {
                        v.push((i, run.key, r));
                    }
                }
            });
        }
    });
    let mut results = results.into_inner().unwrap_or_default();
    results.sort_by_key(|(i, _, _)| *i);
    let mut outcome = SweepOutcome::default();
    for (_, key, r) in results {
        match r {
            Ok(p) => outcome.finished.push(p),
            Err(e) => outcome.failed.push((key, e)),
        }
    }
    progress.finish();
    outcome
}

/// What a run's budget means for its learner.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BudgetMeaning {
    /// P3O: `count` whole iterations of `each` counted steps, run while the steps so far
    /// are at most the budget (the reference's loop), so the run ends past the budget.
    Iterations {
        /// Iterations.
        count: u64,
        /// Counted steps per iteration, `N·(T+1)`.
        each: u64,
    },
    /// A baseline whose budget is not above `learning_starts`: no gradient step.
    NoLearning {
        /// `sac.learning_starts`.
        starts: u64,
    },
    /// Counted steps up to the budget.
    Steps,
}

/// [`BudgetMeaning`] of `config`'s budget on a task of horizon `horizon`, read from the
/// resolved algorithm table (P3O's `smc.num_history_particles`, a baseline's
/// `sac.learning_starts`).
pub fn budget_meaning(config: &ResolvedConfig, horizon: usize) -> BudgetMeaning {
    let int = |path: &[&str]| {
        crate::config::get_int(&config.algorithm, path).and_then(|v| u64::try_from(v).ok())
    };
    let budget = config.run.budget;
    if let Some(n) = int(&["smc", "num_history_particles"]).filter(|&n| n > 0) {
        let each = n * (horizon as u64 + 1);
        return BudgetMeaning::Iterations {
            count: p3o::train::iterations_for_budget(budget, n as usize, horizon),
            each,
        };
    }
    match int(&["sac", "learning_starts"]) {
        Some(starts) if budget <= starts => BudgetMeaning::NoLearning { starts },
        _ => BudgetMeaning::Steps,
    }
}

/// The budget an override table gives in `algorithm`'s budget field, if it names one.
fn override_budget(
    overrides: &toml::Table,
    algorithm: Algorithm,
) -> Result<Option<u64>, HarnessError> {
    let key = algorithm.budget_key();
    let Some(value) = crate::config::get_path(overrides, key) else {
        return Ok(None);
    };
    match value.as_integer() {
        Some(b) if b > 0 => Ok(Some(b as u64)),
        _ => Err(HarnessError::BadConfig {
            what: format!("algorithm {algorithm}"),
            reason: format!(
                "`{algorithm}.{}` = {value} is the run's budget and must be a positive integer of counted steps (or use --budget)",
                key.join(".")
            ),
        }),
    }
}

/// Write `budget` into `algorithm`'s budget field of its resolved table (if it has one).
fn set_budget(table: &mut toml::Table, algorithm: Algorithm, budget: u64) {
    let key = algorithm.budget_key();
    if crate::config::get_path(table, key).is_some() {
        crate::config::set_path(table, key, toml::Value::Integer(budget as i64))
            .expect("the budget field's parents are tables");
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn seeds_parse() {
        assert_eq!(parse_seeds("0..3").unwrap(), vec![0, 1, 2]);
        assert_eq!(parse_seeds("2..=4").unwrap(), vec![2, 3, 4]);
        assert_eq!(parse_seeds("5,1,9").unwrap(), vec![5, 1, 9]);
        assert_eq!(parse_seeds("7").unwrap(), vec![7]);
        for bad in ["3..3", "a..4", "1,1", "", "-1"] {
            assert!(parse_seeds(bad).is_err(), "{bad}");
        }
        // Ranges are counted before they are built: a billion seeds is refused at once.
        assert_eq!(parse_seeds("0..100000").unwrap().len(), 100_000);
        assert_eq!(parse_seeds("5..=100004").unwrap().len(), 100_000);
        let max = u64::MAX;
        assert_eq!(parse_seeds(&format!("{max}..={max}")).unwrap(), vec![max]);
        for huge in ["0..100001", "0..1000000000", "0..=18446744073709551615"] {
            let e = parse_seeds(huge).unwrap_err().to_string();
            assert!(e.contains("at most 100000 are allowed"), "{huge}: {e}");
        }
    }

    #[test]
    fn shards_are_disjoint_covering_and_deterministic() {
        let keys = grid(
            &TaskName::ALL,
            &Algorithm::ALL,
            &(0..10).collect::<Vec<_>>(),
        );
        assert_eq!(keys.len(), 250);
        for count in [1, 2, 3, 7, 250, 300] {
            let mut seen = vec![0usize; keys.len()];
            for index in 0..count {
                let shard = Shard { index, count };
                let a: Vec<_> = shard.positions(keys.len()).collect();
                let b: Vec<_> = shard.positions(keys.len()).collect();
                assert_eq!(a, b);
                // Balanced: sizes differ by at most one.
                assert!(a.len() == keys.len() / count || a.len() == keys.len() / count + 1);
                for i in a {
                    seen[i] += 1;
                }
            }
            assert!(seen.iter().all(|&c| c == 1), "count {count}");
        }
        assert_eq!(
            "2/5".parse::<Shard>().unwrap(),
            Shard { index: 2, count: 5 }
        );
        for bad in ["5/5", "1/0", "x/2", "3"] {
            assert!(bad.parse::<Shard>().is_err(), "{bad}");
        }
    }

    #[test]
    fn grid_is_task_major() {
        let g = grid(
            &[TaskName::Pendulum, TaskName::Cartpole],
            &[Algorithm::P3o, Algorithm::Slac],
            &[0, 1],
        );
        assert_eq!(g.len(), 8);
        assert_eq!(g[0].to_string(), "pendulum/p3o/seed-0");
        assert_eq!(g[3].to_string(), "pendulum/slac/seed-1");
        assert_eq!(g[4].to_string(), "cartpole/p3o/seed-0");
    }
}
