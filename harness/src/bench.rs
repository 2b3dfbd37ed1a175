//! `harness bench`: whole-run timings of every algorithm, from short real runs.
//!
//! Each (task, algorithm) pair is trained once through the same runner as `run` (same
//! presets, `--config` and `--set` overrides) for a short budget, and the timings are
//! read off its reports:
//!
//! * P3O: the mean over the trained iterations of the per-phase times its reports carry
//!   (`smc_time_s`: the nested SMC forward pass, `extract_time_s`: trajectory
//!   extraction / backward sampling, `fit_time_s`: the training epoch, `eval_time_s`:
//!   the 1024-rollout evaluation) and of the whole iteration (wall time between
//!   consecutive reports);
//! * the SAC baselines: the wall time per 1000 counted environment steps over the
//!   learning phase (from the first evaluation after `learning_starts` to the last),
//!   which includes collection, the DualSMC planner, the gradient steps and the
//!   evaluations every 20 episodes, as the reference's own timing does; and that time
//!   split per 1000 steps into collection (acting through the belief filter, with
//!   DualSMC's planner), gradient steps and evaluations, from the `collect_time_s`,
//!   `update_time_s` and `eval_time_s` the reports carry, plus the mean wall time of one
//!   gradient step (`update_time_s` over `gradient_steps`).
//!
//! Every number is printed as a table and written to `bench.csv`, with the machine's
//! speed around each run (`machine_gflops`: one core's GFLOP/s through the networks'
//! inference kernel, measured for a quarter second just before and just after the run):
//! timings taken at different speeds are not comparable.
//!
//! Timings on a shared or virtual machine drift by tens of percent between minutes, so
//! `--repeats R` trains every pair `R` times, round-robin over the pairs (odd rounds in
//! the given order, even rounds reversed, so no pair always runs first), each round's
//! runs under `runs/repeat-<k>/`; `bench.csv` then holds one row per run (its `repeat`
//! column says which round), and `bench-summary.csv` the minimum, median and maximum of
//! every column over the rounds per pair. With `R = 1` the runs go to `runs/` as before,
//! and no summary is made unless `bench-summary.csv` is already there: then its rows of
//! the pairs measured are replaced by this run's (minimum = median = maximum).

use crate::algo::{Algorithm, Registry};
use crate::config::{Overrides, Preset};
use crate::error::HarnessError;
use crate::output::{NumericTable, atomic_write, run_csv, run_dir};
use crate::progress::Progress;
use crate::sweep::{Shard, SweepRequest, execute, plan};
use envs::{Pomdp, Task, TaskName};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// What to benchmark.
#[derive(Debug, Clone)]
pub struct BenchRequest {
    /// Algorithms.
    pub algorithms: Vec<Algorithm>,
    /// Tasks.
    pub tasks: Vec<TaskName>,
    /// Preset.
    pub preset: Preset,
    /// Overrides.
    pub overrides: Overrides,
    /// P3O iterations to train (after the step-0 evaluation).
    pub iterations: u64,
    /// Counted steps the baselines learn for, after `learning_starts`.
    pub learning_steps: u64,
    /// Seed.
    pub seed: u64,
    /// Rounds: every pair is trained this many times (at least 1).
    pub repeats: u64,
    /// Where the runs and `bench.csv` go.
    pub out: PathBuf,
}

/// One measured (task, algorithm).
#[derive(Debug, Clone, PartialEq)]
pub struct BenchRow {
    /// Task.
    pub task: TaskName,
    /// Algorithm.
    pub algorithm: Algorithm,
    /// The round (1-based) of `--repeats` this run belongs to.
    pub repeat: u64,
    /// Counted steps of the measured span.
    pub steps: f64,
    /// Wall seconds of the measured span.
    pub wall_s: f64,
    /// Wall seconds per 1000 counted steps over the span.
    pub per_1000_steps_s: f64,
    /// P3O: mean seconds per iteration (NaN for the baselines).
    pub iteration_s: f64,
    /// P3O: mean nested-SMC forward time.
    pub smc_s: f64,
    /// P3O: mean extraction (backward sampling) time.
    pub extract_s: f64,
    /// P3O: mean training-epoch time.
    pub fit_s: f64,
    /// P3O: mean evaluation time.
    pub eval_s: f64,
    /// Baselines: seconds collecting episodes per 1000 counted steps of the span.
    pub collect_per_1000_s: f64,
    /// Baselines: seconds in gradient steps per 1000 counted steps of the span.
    pub update_per_1000_s: f64,
    /// Baselines: seconds evaluating per 1000 counted steps of the span.
    pub eval_per_1000_s: f64,
    /// Baselines: mean milliseconds per gradient step over the span.
    pub gradient_step_ms: f64,
    /// The machine's speed around the run ([`p3o::nets::frozen::kernel_gflops`], one
    /// core, mean of a measurement just before and just after it; NaN for a reused run).
    pub machine_gflops: f64,
}

/// Numeric columns of a bench row.
pub const NUMBERS: usize = 13;

/// Seconds of each machine-speed measurement around a run.
const SPEED_SECONDS: f64 = 0.25;

/// The budget of the short run: `iterations` P3O iterations (the `≤` loop needs
/// `(iterations − 1)·N(T+1)`), or `learning_starts + learning_steps` for a baseline.
fn bench_budget(
    req: &BenchRequest,
    algorithm: Algorithm,
    task: TaskName,
    registry: &dyn Registry,
) -> Result<u64, HarnessError> {
    let (source, _) = req.preset.resolve(task)?;
    let resolved =
        registry
            .runner(algorithm)?
            .resolve(source, task, &req.overrides.algorithm(algorithm))?;
    let horizon = Task::from_name(task.as_str())?.horizon();
    if let Some(n) = crate::config::get_int(&resolved, &["smc", "num_history_particles"]) {
        if req.iterations == 0 {
            return Err(HarnessError::BadConfig {
                what: "--iterations".into(),
                reason: "0 iterations time nothing; give at least 1".into(),
            });
        }
        return Ok(p3o::train::budget_for_iterations(
            req.iterations,
            n as usize,
            horizon,
        ));
    }
    let starts =
        crate::config::get_int(&resolved, &["sac", "learning_starts"]).ok_or_else(|| {
            HarnessError::BadConfig {
            what: format!("bench {algorithm}"),
            reason:
                "the configuration has neither smc.num_history_particles nor sac.learning_starts"
                    .into(),
        }
        })?;
    // The timing spans two evaluations after `learning_starts`, which come every
    // `eval_every_episodes·T` counted steps and strictly below the budget: check that
    // the learning phase holds two before anything runs.
    let every = crate::config::get_int(&resolved, &["sac", "eval_every_episodes"])
        .unwrap_or(20)
        .max(1) as u64
        * horizon as u64;
    let starts = starts as u64;
    let first = (starts / every + 1) * every;
    let needed = first + every - starts + 1;
    if req.learning_steps < needed {
        return Err(HarnessError::BadConfig {
            what: format!("bench {algorithm} on {task}"),
            reason: format!(
                "--learning-steps {} leaves fewer than two evaluations after learning_starts \
                 ({starts}) to time between (they come every {every} steps); give at least {needed}",
                req.learning_steps
            ),
        });
    }
    Ok(starts + req.learning_steps)
}

fn mean(v: &[f64]) -> f64 {
    if v.is_empty() {
        f64::NAN
    } else {
        v.iter().sum::<f64>() / v.len() as f64
    }
}

/// The timings of one finished run's CSV.
pub fn timings(
    csv: &Path,
    task: TaskName,
    algorithm: Algorithm,
    learning_starts: f64,
) -> Result<BenchRow, HarnessError> {
    let t = NumericTable::read(csv)?;
    let (step, wall) = (t.column("step")?, t.column("wall_time_s")?);
    let nan = f64::NAN;
    let mut row = BenchRow {
        task,
        algorithm,
        repeat: 1,
        steps: nan,
        wall_s: nan,
        per_1000_steps_s: nan,
        iteration_s: nan,
        smc_s: nan,
        extract_s: nan,
        fit_s: nan,
        eval_s: nan,
        collect_per_1000_s: nan,
        update_per_1000_s: nan,
        eval_per_1000_s: nan,
        gradient_step_ms: nan,
        machine_gflops: nan,
    };
    if t.has("smc_time_s") {
        // Rows 1.. are trained iterations.
        let col = |name: &str| -> Result<f64, HarnessError> { Ok(mean(&t.column(name)?[1..])) };
        let iters: Vec<f64> = wall.windows(2).map(|w| w[1] - w[0]).collect();
        row.iteration_s = mean(&iters);
        row.smc_s = col("smc_time_s")?;
        row.extract_s = col("extract_time_s")?;
        row.fit_s = col("fit_time_s")?;
        row.eval_s = col("eval_time_s")?;
        let first = 0;
        let last = step.len() - 1;
        row.steps = step[last] - step[first];
        row.wall_s = wall[last] - wall[first];
    } else {
        let first = step
            .iter()
            .position(|&s| s > learning_starts)
            .unwrap_or(step.len() - 1);
        let last = step.len() - 1;
        row.steps = step[last] - step[first];
        row.wall_s = wall[last] - wall[first];
        if t.has("update_time_s") {
            // Each report's phase times cover the episodes since the previous report.
            let span = |name: &str| -> Result<f64, HarnessError> {
                Ok(t.column(name)?[first + 1..=last].iter().sum())
            };
            let per_1000 = |secs: f64| secs / row.steps * 1000.0;
            let update = span("update_time_s")?;
            row.collect_per_1000_s = per_1000(span("collect_time_s")?);
            row.update_per_1000_s = per_1000(update);
            row.eval_per_1000_s = per_1000(span("eval_time_s")?);
            row.gradient_step_ms = update / span("gradient_steps")? * 1000.0;
        }
    }
    row.per_1000_steps_s = row.wall_s / row.steps * 1000.0;
    Ok(row)
}

/// The order of the (task, algorithm) pairs in round `k` (1-based): the given order in
/// odd rounds, reversed in even ones.
pub fn round_order<T: Clone>(pairs: &[T], k: u64) -> Vec<T> {
    let mut order = pairs.to_vec();
    if k.is_multiple_of(2) {
        order.reverse();
    }
    order
}

/// Where round `k` of `repeats` keeps its runs: `out/runs` for a single round, else
/// `out/runs/repeat-<k>`.
pub fn round_dir(out: &Path, k: u64, repeats: u64) -> PathBuf {
    if repeats <= 1 {
        out.join("runs")
    } else {
        out.join("runs").join(format!("repeat-{k}"))
    }
}

/// What `bench` measured and wrote.
#[derive(Debug, Clone)]
pub struct BenchOutcome {
    /// One row per run, in the order they ran.
    pub rows: Vec<BenchRow>,
    /// With more than one round, or into a directory that has a summary: minimum, median
    /// and maximum per pair.
    pub summary: Vec<BenchSummary>,
    /// `bench.csv`, and `bench-summary.csv` when [`BenchOutcome::summary`] is made.
    pub written: Vec<PathBuf>,
    /// What happened to rows of earlier calls in those files (kept, or their file set
    /// aside because its columns differ).
    pub notes: Vec<String>,
}

/// Run the benchmark: `req.repeats` rounds of one short run per (task, algorithm), then
/// the tables. Runs already finished in a round's directory are reused (delete it to
/// remeasure). `bench.csv` and `bench-summary.csv` keep the rows of other pairs from
/// earlier calls into `req.out`.
pub fn bench(
    req: &BenchRequest,
    registry: &dyn Registry,
    progress: &Progress,
) -> Result<BenchOutcome, HarnessError> {
    let repeats = req.repeats.max(1);
    let pairs: Vec<(TaskName, Algorithm)> = req
        .tasks
        .iter()
        .flat_map(|&t| req.algorithms.iter().map(move |&a| (t, a)))
        .collect();
    // Every pair's budget first, so a bad configuration fails before anything runs.
    let mut budgeted = Vec::with_capacity(pairs.len());
    for &(task, algorithm) in &pairs {
        budgeted.push((
            task,
            algorithm,
            bench_budget(req, algorithm, task, registry)?,
        ));
    }
    let sweep = |k: u64, task, algorithm, budget, dry_run| SweepRequest {
        algorithms: vec![algorithm],
        tasks: vec![task],
        seeds: vec![req.seed],
        preset: req.preset,
        budget: Some(budget),
        overrides: req.overrides.clone(),
        shard: Shard::default(),
        out: round_dir(&req.out, k, repeats),
        dry_run,
        // A benchmark times training alone, from the start.
        checkpoint_every: None,
    };
    // Every run's plan (settings the learner refuses, output directories) is checked
    // before the first one trains.
    for k in 1..=repeats {
        for &(task, algorithm, budget) in &budgeted {
            plan(&sweep(k, task, algorithm, budget, true), registry)?;
        }
    }
    let mut rows = Vec::new();
    for k in 1..=repeats {
        let runs_out = round_dir(&req.out, k, repeats);
        for (task, algorithm, budget) in round_order(&budgeted, k) {
            let p = plan(&sweep(k, task, algorithm, budget, false), registry)?;
            let fresh = !p.runs.is_empty();
            // A run finished by an earlier call is reused: it counts as finished here.
            for key in &p.skipped {
                crate::interrupt::run_ended(&key.to_string(), true);
            }
            let before = if fresh {
                p3o::nets::frozen::kernel_gflops(SPEED_SECONDS)
            } else {
                f64::NAN
            };
            let outcome = execute(&p, 1, progress);
            let speed = if fresh {
                0.5 * (before + p3o::nets::frozen::kernel_gflops(SPEED_SECONDS))
            } else {
                f64::NAN
            };
            if let Some((key, e)) = outcome.failed.into_iter().next() {
                return Err(HarnessError::RunFailed {
                    run: key.to_string(),
                    reason: e.to_string(),
                });
            }
            let starts = budget.saturating_sub(req.learning_steps.max(1)) as f64;
            let csv = run_csv(&run_dir(&runs_out, task, algorithm), req.seed);
            let mut row = timings(&csv, task, algorithm, starts)?;
            if row.steps.is_nan() || row.steps <= 0.0 {
                return Err(HarnessError::BadConfig {
                    what: format!("bench {algorithm} on {task}"),
                    reason: format!(
                        "its run has no two evaluations inside the learning phase to time \
                         between; raise --learning-steps (now {})",
                        req.learning_steps
                    ),
                });
            }
            row.repeat = k;
            row.machine_gflops = speed;
            rows.push(row);
        }
    }
    write_tables(&req.out, &pairs, rows, repeats)
}

/// Write `bench.csv` and, with more than one round or where a summary of earlier calls
/// is there, `bench-summary.csv` into `out`, keeping the rows of other pairs than `pairs`
/// from earlier calls.
/// With one round the summary's rows of `pairs` are that run's (minimum = median =
/// maximum), so an earlier summary of a pair measured again is not left stale beside
/// `bench.csv`'s new rows.
fn write_tables(
    out: &Path,
    pairs: &[(TaskName, Algorithm)],
    rows: Vec<BenchRow>,
    repeats: u64,
) -> Result<BenchOutcome, HarnessError> {
    let mut notes = Vec::new();
    let path = out.join("bench.csv");
    let text = merge_earlier_rows(&path, &bench_csv(&rows), pairs, &mut notes)?;
    atomic_write(&path, text.as_bytes())?;
    let mut written = vec![path];
    let path = out.join("bench-summary.csv");
    let mut summary = Vec::new();
    if repeats > 1 || path.exists() {
        summary = summarise(pairs, &rows);
        let text = merge_earlier_rows(&path, &summary_csv(&summary), pairs, &mut notes)?;
        atomic_write(&path, text.as_bytes())?;
        written.push(path);
    }
    Ok(BenchOutcome {
        rows,
        summary,
        written,
        notes,
    })
}

/// `new` (a CSV whose first two columns are task and algorithm) with the rows of the
/// file at `path` kept for every pair not in `pairs`: a second `bench` call into the same
/// directory adds its pairs to the table instead of dropping the first call's (a pair
/// measured again replaces its old rows). A file with other columns (an older version's)
/// is not merged but renamed to `<name>.before-<unix seconds>.csv`, so nothing is lost.
fn merge_earlier_rows(
    path: &Path,
    new: &str,
    pairs: &[(TaskName, Algorithm)],
    notes: &mut Vec<String>,
) -> Result<String, HarnessError> {
    let old = match std::fs::read_to_string(path) {
        Ok(old) => old,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(new.to_string()),
        Err(e) => return Err(HarnessError::io("reading", path, e)),
    };
    let (header, rows) = new.split_once('\n').unwrap_or((new, ""));
    let mut old_lines = old.lines();
    if old_lines.next() != Some(header) {
        let secs = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_secs());
        let stem = path
            .file_stem()
            .map_or_else(String::new, |s| s.to_string_lossy().into_owned());
        let aside = path.with_file_name(format!("{stem}.before-{secs}.csv"));
        std::fs::rename(path, &aside).map_err(|e| HarnessError::io("renaming", path, e))?;
        notes.push(format!(
            "{} had other columns (an earlier version's): kept as {}",
            path.display(),
            aside.display()
        ));
        return Ok(new.to_string());
    }
    let measured = |line: &str| {
        let mut cells = line.split(',');
        let (task, algorithm) = (cells.next(), cells.next());
        pairs
            .iter()
            .any(|(t, a)| Some(t.as_str()) == task && Some(a.as_str()) == algorithm)
    };
    let kept: Vec<&str> = old_lines
        .filter(|l| !l.is_empty() && !measured(l))
        .collect();
    if !kept.is_empty() {
        notes.push(format!(
            "{}: kept {} row(s) of other pairs from earlier calls",
            path.display(),
            kept.len()
        ));
    }
    let mut text = String::with_capacity(old.len() + new.len());
    text.push_str(header);
    text.push('\n');
    for line in kept {
        text.push_str(line);
        text.push('\n');
    }
    text.push_str(rows);
    Ok(text)
}

/// Minimum, median and maximum of every numeric column over the rounds of one pair
/// (NaN where a column does not apply; NaNs are ignored otherwise).
#[derive(Debug, Clone, PartialEq)]
pub struct BenchSummary {
    /// Task.
    pub task: TaskName,
    /// Algorithm.
    pub algorithm: Algorithm,
    /// Rounds measured.
    pub repeats: usize,
    /// Column-wise minimum, in [`BenchRow::numbers`] order.
    pub min: [f64; NUMBERS],
    /// Column-wise median (the mean of the middle two for an even count).
    pub median: [f64; NUMBERS],
    /// Column-wise maximum.
    pub max: [f64; NUMBERS],
}

impl BenchSummary {
    /// The statistics as labelled rows: `min`, `median`, `max`.
    pub fn stats(&self) -> [(&'static str, [f64; NUMBERS]); 3] {
        [
            ("min", self.min),
            ("median", self.median),
            ("max", self.max),
        ]
    }
}

/// The sorted finite-or-infinite (non-NaN) values of `v`.
fn sorted_values(v: impl Iterator<Item = f64>) -> Vec<f64> {
    let mut v: Vec<f64> = v.filter(|x| !x.is_nan()).collect();
    v.sort_by(f64::total_cmp);
    v
}

/// The median of sorted values (NaN if there are none).
fn median_of_sorted(v: &[f64]) -> f64 {
    match v.len() {
        0 => f64::NAN,
        n if n % 2 == 1 => v[n / 2],
        n => 0.5 * (v[n / 2 - 1] + v[n / 2]),
    }
}

/// The per-pair statistics of `rows`, in the order of `pairs`.
pub fn summarise(pairs: &[(TaskName, Algorithm)], rows: &[BenchRow]) -> Vec<BenchSummary> {
    pairs
        .iter()
        .map(|&(task, algorithm)| {
            let mine: Vec<[f64; NUMBERS]> = rows
                .iter()
                .filter(|r| r.task == task && r.algorithm == algorithm)
                .map(BenchRow::numbers)
                .collect();
            let mut s = BenchSummary {
                task,
                algorithm,
                repeats: mine.len(),
                min: [f64::NAN; NUMBERS],
                median: [f64::NAN; NUMBERS],
                max: [f64::NAN; NUMBERS],
            };
            for j in 0..NUMBERS {
                let v = sorted_values(mine.iter().map(|n| n[j]));
                if let (Some(&lo), Some(&hi)) = (v.first(), v.last()) {
                    s.min[j] = lo;
                    s.max[j] = hi;
                }
                s.median[j] = median_of_sorted(&v);
            }
            s
        })
        .collect()
}

/// The `bench-summary.csv` text: `task, algorithm, stat, repeats`, then the numeric
/// columns of `bench.csv`.
pub fn summary_csv(summary: &[BenchSummary]) -> String {
    let mut s = format!(
        "task,algorithm,stat,repeats,{}\n",
        BENCH_COLUMNS[3..].join(",")
    );
    for p in summary {
        for (stat, numbers) in p.stats() {
            let repeats = p.repeats.to_string();
            let labels = [p.task.as_str(), p.algorithm.as_str(), stat, &repeats];
            csv_row(&mut s, &labels, &numbers);
        }
    }
    s
}

/// Append one CSV line: the label fields, then the numbers.
fn csv_row(s: &mut String, labels: &[&str], numbers: &[f64; NUMBERS]) {
    let numbers: Vec<String> = numbers.iter().map(f64::to_string).collect();
    let _ = writeln!(s, "{},{}", labels.join(","), numbers.join(","));
}

impl BenchRow {
    /// The numeric columns in [`BENCH_COLUMNS`] order (after task and algorithm).
    pub fn numbers(&self) -> [f64; NUMBERS] {
        [
            self.steps,
            self.wall_s,
            self.per_1000_steps_s,
            self.iteration_s,
            self.smc_s,
            self.extract_s,
            self.fit_s,
            self.eval_s,
            self.collect_per_1000_s,
            self.update_per_1000_s,
            self.eval_per_1000_s,
            self.gradient_step_ms,
            self.machine_gflops,
        ]
    }
}

/// The columns of `bench.csv`.
pub const BENCH_COLUMNS: [&str; NUMBERS + 3] = [
    "task",
    "algorithm",
    "repeat",
    "steps",
    "wall_s",
    "per_1000_steps_s",
    "iteration_s",
    "smc_s",
    "extract_s",
    "fit_s",
    "eval_s",
    "collect_per_1000_s",
    "update_per_1000_s",
    "eval_per_1000_s",
    "gradient_step_ms",
    "machine_gflops",
];

/// The `bench.csv` text.
pub fn bench_csv(rows: &[BenchRow]) -> String {
    let mut s = BENCH_COLUMNS.join(",") + "\n";
    for r in rows {
        let repeat = r.repeat.to_string();
        let labels = [r.task.as_str(), r.algorithm.as_str(), &repeat];
        csv_row(&mut s, &labels, &r.numbers());
    }
    s
}

/// A fixed-width table: a label column (`repeat` or `stat`) after task and algorithm,
/// then the numeric columns (seconds; `-` where a column does not apply).
fn table(label: &str, rows: &[(TaskName, Algorithm, String, [f64; NUMBERS])]) -> String {
    let widths = [14usize, 14, 7, 8, 9, 16, 11, 8, 9, 8, 8, 18, 17, 15, 16, 14];
    let cell = |i: usize, text: &str| {
        if i < 2 {
            format!("{text:<w$} ", w = widths[i])
        } else {
            format!("{text:>w$} ", w = widths[i])
        }
    };
    let mut header = BENCH_COLUMNS;
    header[2] = label;
    let mut s: String = header.iter().enumerate().map(|(i, c)| cell(i, c)).collect();
    s = s.trim_end().to_string() + "\n";
    for (task, algorithm, tag, numbers) in rows {
        let mut line = cell(0, task.as_str()) + &cell(1, algorithm.as_str()) + &cell(2, tag);
        for (j, v) in numbers.iter().enumerate() {
            let text = match (j, v.is_nan()) {
                (_, true) => "-".to_string(),
                (0, _) => format!("{v:.0}"),
                _ => format!("{v:.3}"),
            };
            line += &cell(j + 3, &text);
        }
        s += line.trim_end();
        s.push('\n');
    }
    s
}

/// The table of runs printed by `harness bench`.
pub fn bench_table(rows: &[BenchRow]) -> String {
    let rows: Vec<_> = rows
        .iter()
        .map(|r| (r.task, r.algorithm, r.repeat.to_string(), r.numbers()))
        .collect();
    table("repeat", &rows)
}

/// The per-pair statistics table printed after the runs with more than one round.
pub fn summary_table(summary: &[BenchSummary]) -> String {
    let rows: Vec<_> = summary
        .iter()
        .flat_map(|p| {
            p.stats()
                .into_iter()
                .map(|(stat, n)| (p.task, p.algorithm, format!("{stat}/{}", p.repeats), n))
        })
        .collect();
    table("stat", &rows)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::algo::BuiltIn;

    /// Too short a run to time is refused before anything trains, with the smallest
    /// value that works (DVRL's defaults on pendulum: evaluations every 20·100 steps,
    /// learning from 5000, so the first two after it are at 6000 and 8000).
    #[test]
    fn a_bench_too_short_to_time_is_refused_up_front() {
        let req = |algorithm, iterations, learning_steps| BenchRequest {
            algorithms: vec![algorithm],
            tasks: vec![TaskName::Pendulum],
            preset: Preset::Default,
            overrides: Overrides::default(),
            iterations,
            learning_steps,
            seed: 0,
            repeats: 1,
            out: PathBuf::from("unused"),
        };
        let budget = |a, i, l| bench_budget(&req(a, i, l), a, TaskName::Pendulum, &BuiltIn);
        let e = budget(Algorithm::Dvrl, 3, 3000).unwrap_err().to_string();
        assert!(e.contains("give at least 3001"), "{e}");
        assert_eq!(budget(Algorithm::Dvrl, 3, 3001).unwrap(), 8001);
        let e = budget(Algorithm::P3o, 0, 6000).unwrap_err().to_string();
        assert!(e.contains("--iterations"), "{e}");
        assert!(budget(Algorithm::P3o, 1, 6000).is_ok());
    }

    #[test]
    fn timings_of_a_p3o_and_a_baseline_csv() {
        let dir = tempfile::tempdir().expect("tmp");
        let p = dir.path().join("p.csv");
        std::fs::write(
            &p,
            "step,iteration,wall_time_s,average_return,return_sem,smc_time_s,extract_time_s,fit_time_s,eval_time_s\n\
             0,0,1.0,-5,0.1,NaN,NaN,NaN,0.5\n\
             100,1,4.0,-4,0.1,1.0,0.5,1.0,0.5\n\
             200,2,8.0,-3,0.1,2.0,0.5,1.0,0.5\n",
        )
        .expect("write");
        let r = timings(&p, TaskName::LightDark2d, Algorithm::P3o, 0.0).expect("p3o");
        assert_eq!((r.steps, r.wall_s), (200.0, 7.0));
        assert!((r.iteration_s - 3.5).abs() < 1e-12 && (r.smc_s - 1.5).abs() < 1e-12);
        assert!((r.per_1000_steps_s - 35.0).abs() < 1e-9);
        let b = dir.path().join("b.csv");
        std::fs::write(
            &b,
            "step,iteration,wall_time_s,average_return,return_sem,gradient_steps,collect_time_s,update_time_s,eval_time_s\n\
             0,0,0.5,-5,0.1,0,0,0,0.1\n600,20,1.0,-5,0.1,0,0.4,0,0.1\n\
             1200,40,5.0,-4,0.1,20,1.0,2.8,0.2\n1800,60,9.0,-3,0.1,20,1.2,2.4,0.4\n",
        )
        .expect("write");
        // learning starts after step 600: the span is 1200 → 1800.
        let r = timings(&b, TaskName::LightDark2d, Algorithm::Dvrl, 600.0).expect("dvrl");
        assert_eq!((r.steps, r.wall_s), (600.0, 4.0));
        assert!(r.iteration_s.is_nan());
        assert!((r.per_1000_steps_s - 4.0 / 0.6).abs() < 1e-9);
        // Only the row at 1800 lies inside the span.
        assert!((r.collect_per_1000_s - 1.2 / 0.6).abs() < 1e-9);
        assert!((r.update_per_1000_s - 2.4 / 0.6).abs() < 1e-9);
        assert!((r.eval_per_1000_s - 0.4 / 0.6).abs() < 1e-9);
        assert!((r.gradient_step_ms - 120.0).abs() < 1e-9);
        assert!(bench_table(std::slice::from_ref(&r)).contains("dvrl"));
        assert_eq!(bench_csv(&[r]).lines().count(), 2);
    }

    fn row(algorithm: Algorithm, repeat: u64, per_1000: f64, step_ms: f64) -> BenchRow {
        let dir = tempfile::tempdir().expect("tmp");
        let b = dir.path().join("b.csv");
        std::fs::write(
            &b,
            "step,iteration,wall_time_s,average_return,return_sem\n0,0,0.0,-5,0.1\n1000,1,1.0,-4,0.1\n",
        )
        .expect("write");
        let mut r = timings(&b, TaskName::LightDark2d, algorithm, 0.0).expect("row");
        r.repeat = repeat;
        r.per_1000_steps_s = per_1000;
        r.gradient_step_ms = step_ms;
        r
    }

    #[test]
    fn a_second_call_adds_its_pairs_to_the_tables_of_the_first() {
        let dir = tempfile::tempdir().expect("tmp");
        let path = dir.path().join("bench.csv");
        let (slac, dvrl) = (
            (TaskName::LightDark2d, Algorithm::Slac),
            (TaskName::LightDark2d, Algorithm::Dvrl),
        );
        let mut notes = Vec::new();
        // First call: SLAC and DVRL.
        let first = bench_csv(&[
            row(Algorithm::Slac, 1, 3.0, 40.0),
            row(Algorithm::Dvrl, 1, 5.0, 17.0),
        ]);
        let text = merge_earlier_rows(&path, &first, &[slac, dvrl], &mut notes).expect("merge");
        assert_eq!(text, first);
        std::fs::write(&path, &text).expect("write");
        // Second call: DVRL again and DualSMC; SLAC's row stays, DVRL's is replaced.
        let dsmc = (TaskName::LightDark2d, Algorithm::Dualsmc);
        let second = bench_csv(&[
            row(Algorithm::Dvrl, 1, 4.0, 16.0),
            row(Algorithm::Dualsmc, 1, 9.0, 5.0),
        ]);
        let text = merge_earlier_rows(&path, &second, &[dvrl, dsmc], &mut notes).expect("merge");
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines.len(), 4, "{text}");
        assert_eq!(lines[0], BENCH_COLUMNS.join(","));
        assert_eq!(lines[1], first.lines().nth(1).expect("slac row"));
        assert_eq!(lines[2..], second.lines().skip(1).collect::<Vec<_>>()[..]);
        assert_eq!(notes.len(), 1);
        assert!(notes[0].contains("kept 1 row(s)"), "{notes:?}");
        // A file of other columns is set aside whole, not merged.
        std::fs::write(&path, "task,algorithm,old_column\nlight-dark-2d,slac,1\n").expect("write");
        let text = merge_earlier_rows(&path, &second, &[dvrl, dsmc], &mut notes).expect("merge");
        assert_eq!(text, second);
        let aside: Vec<_> = std::fs::read_dir(dir.path())
            .expect("dir")
            .map(|e| e.expect("entry").file_name().to_string_lossy().into_owned())
            .filter(|n| n.starts_with("bench.before-"))
            .collect();
        assert_eq!(aside.len(), 1, "{aside:?}");
        assert_eq!(
            std::fs::read_to_string(dir.path().join(&aside[0])).expect("aside"),
            "task,algorithm,old_column\nlight-dark-2d,slac,1\n"
        );
        assert!(notes[1].contains("had other columns"), "{notes:?}");
    }

    /// A summary is written with more than one round; a later one-round call into the
    /// same directory replaces the summary rows of the pair it measures again (so they
    /// agree with `bench.csv`'s), keeps the other pairs', and a one-round call into a
    /// fresh directory writes no summary.
    #[test]
    fn a_one_round_call_replaces_the_summary_rows_of_its_pairs() {
        let dir = tempfile::tempdir().expect("tmp");
        let (slac, dvrl) = (
            (TaskName::LightDark2d, Algorithm::Slac),
            (TaskName::LightDark2d, Algorithm::Dvrl),
        );
        let rounds = [
            row(Algorithm::Slac, 1, 3.0, 40.0),
            row(Algorithm::Dvrl, 1, 5.0, 17.0),
            row(Algorithm::Dvrl, 2, 6.0, 18.0),
            row(Algorithm::Slac, 2, 2.0, 41.0),
        ];
        let first = write_tables(dir.path(), &[slac, dvrl], rounds.to_vec(), 2).expect("write");
        assert_eq!((first.summary.len(), first.written.len()), (2, 2));
        let later = [row(Algorithm::Dvrl, 1, 4.5, 16.0)];
        let second = write_tables(dir.path(), &[dvrl], later.to_vec(), 1).expect("write");
        assert_eq!((second.summary.len(), second.written.len()), (1, 2));
        let notes = second.notes;
        assert!(
            notes.iter().any(|n| n.contains("bench-summary.csv")),
            "{notes:?}"
        );
        let text = std::fs::read_to_string(dir.path().join("bench-summary.csv")).expect("read");
        let per_1000 = 4 + BENCH_COLUMNS[3..]
            .iter()
            .position(|c| *c == "per_1000_steps_s")
            .expect("column");
        let cell = |algo: &str, stat: &str| -> (String, String) {
            let line = (text.lines())
                .find(|l| l.starts_with(&format!("light-dark-2d,{algo},{stat},")))
                .unwrap_or_else(|| panic!("{algo} {stat} in {text}"));
            let fields: Vec<&str> = line.split(',').collect();
            (fields[3].to_string(), fields[per_1000].to_string())
        };
        for stat in ["min", "median", "max"] {
            assert_eq!(cell("dvrl", stat), ("1".into(), "4.5".into()), "{text}");
        }
        assert_eq!(cell("slac", "min"), ("2".into(), "2".into()));
        assert_eq!(cell("slac", "max"), ("2".into(), "3".into()));
        let fresh = tempfile::tempdir().expect("tmp");
        let third = write_tables(fresh.path(), &[dvrl], later.to_vec(), 1).expect("write");
        assert!(third.summary.is_empty());
        assert_eq!(third.written, vec![fresh.path().join("bench.csv")]);
        assert!(!fresh.path().join("bench-summary.csv").exists());
    }

    #[test]
    fn rounds_alternate_their_order_and_keep_their_own_directories() {
        let pairs = [
            (TaskName::LightDark2d, Algorithm::Slac),
            (TaskName::LightDark2d, Algorithm::Dvrl),
            (TaskName::Pendulum, Algorithm::Dvrl),
        ];
        assert_eq!(round_order(&pairs, 1), pairs.to_vec());
        let mut reversed = pairs.to_vec();
        reversed.reverse();
        assert_eq!(round_order(&pairs, 2), reversed);
        assert_eq!(round_order(&pairs, 3), pairs.to_vec());
        let out = Path::new("/x");
        assert_eq!(round_dir(out, 1, 1), Path::new("/x/runs"));
        assert_eq!(round_dir(out, 1, 3), Path::new("/x/runs/repeat-1"));
        assert_eq!(round_dir(out, 3, 3), Path::new("/x/runs/repeat-3"));
    }

    #[test]
    fn the_summary_gives_min_median_max_per_pair_ignoring_nan() {
        let pairs = [
            (TaskName::LightDark2d, Algorithm::Slac),
            (TaskName::LightDark2d, Algorithm::Dvrl),
        ];
        let rows = vec![
            row(Algorithm::Slac, 1, 3.0, 40.0),
            row(Algorithm::Dvrl, 1, 5.0, f64::NAN),
            row(Algorithm::Dvrl, 2, 4.0, 12.0),
            row(Algorithm::Slac, 2, 2.0, 50.0),
            row(Algorithm::Slac, 3, 2.5, 45.0),
            row(Algorithm::Dvrl, 3, 7.0, 10.0),
            row(Algorithm::Dvrl, 4, 6.0, 11.0),
        ];
        let s = summarise(&pairs, &rows);
        assert_eq!(s.len(), 2);
        // per_1000_steps_s is column 2 of `numbers`, gradient_step_ms column 11.
        let (slac, dvrl) = (&s[0], &s[1]);
        assert_eq!(slac.algorithm, Algorithm::Slac);
        assert_eq!(slac.repeats, 3);
        assert_eq!((slac.min[2], slac.median[2], slac.max[2]), (2.0, 2.5, 3.0));
        assert_eq!(
            (slac.min[11], slac.median[11], slac.max[11]),
            (40.0, 45.0, 50.0)
        );
        assert_eq!(dvrl.repeats, 4);
        // An even count: the mean of the middle two.
        assert_eq!((dvrl.min[2], dvrl.median[2], dvrl.max[2]), (4.0, 5.5, 7.0));
        // The NaN of round 1 is ignored: 10, 11, 12.
        assert_eq!(
            (dvrl.min[11], dvrl.median[11], dvrl.max[11]),
            (10.0, 11.0, 12.0)
        );
        // A column that never applies stays NaN.
        assert!(slac.min[3].is_nan() && slac.median[3].is_nan() && slac.max[3].is_nan());
        let csv = summary_csv(&s);
        let lines: Vec<&str> = csv.lines().collect();
        assert_eq!(lines.len(), 1 + 3 * 2);
        assert!(lines[0].starts_with("task,algorithm,stat,repeats,steps,wall_s,per_1000_steps_s"));
        assert!(lines[0].ends_with(",gradient_step_ms,machine_gflops"));
        assert_eq!(lines[2].split(',').count(), 4 + NUMBERS);
        assert!(lines[2].starts_with("light-dark-2d,slac,median,3,"));
        assert_eq!(lines[2].split(',').nth(6), Some("2.5"));
        let table = summary_table(&s);
        assert!(table.contains("median/4") && table.contains("stat"));
        let runs = bench_csv(&rows);
        assert!(
            runs.lines()
                .next()
                .unwrap()
                .starts_with("task,algorithm,repeat,steps")
        );
        assert!(
            runs.lines()
                .nth(2)
                .unwrap()
                .starts_with("light-dark-2d,dvrl,1,")
        );
    }
}
