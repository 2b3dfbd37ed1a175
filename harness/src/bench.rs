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
//! Every number is printed as a table and written to `bench.csv`.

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
}

fn toml_int(t: &toml::Table, path: &[&str]) -> Option<i64> {
    let mut cur = t;
    for (i, k) in path.iter().enumerate() {
        let v = cur.get(*k)?;
        if i + 1 == path.len() {
            return v.as_integer();
        }
        cur = v.as_table()?;
    }
    None
}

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
    if let Some(n) = toml_int(&resolved, &["smc", "num_history_particles"]) {
        return Ok(p3o::train::budget_for_iterations(
            req.iterations.max(1),
            n as usize,
            horizon,
        ));
    }
    let starts = toml_int(&resolved, &["sac", "learning_starts"]).ok_or_else(|| {
        HarnessError::BadConfig {
            what: format!("bench {algorithm}"),
            reason:
                "the configuration has neither smc.num_history_particles nor sac.learning_starts"
                    .into(),
        }
    })?;
    Ok(starts as u64 + req.learning_steps.max(1))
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

/// Run the benchmark: one short run per (task, algorithm) under `req.out/runs`, then the
/// table. Runs already finished there are reused (delete the directory to remeasure).
pub fn bench(
    req: &BenchRequest,
    registry: &dyn Registry,
    progress: &Progress,
) -> Result<(Vec<BenchRow>, PathBuf), HarnessError> {
    let runs_out = req.out.join("runs");
    let mut rows = Vec::new();
    for &task in &req.tasks {
        for &algorithm in &req.algorithms {
            let budget = bench_budget(req, algorithm, task, registry)?;
            let sweep = SweepRequest {
                algorithms: vec![algorithm],
                tasks: vec![task],
                seeds: vec![req.seed],
                preset: req.preset,
                budget: Some(budget),
                overrides: req.overrides.clone(),
                shard: Shard::default(),
                out: runs_out.clone(),
            };
            let p = plan(&sweep, registry)?;
            let outcome = execute(&p, 1, progress);
            if let Some((key, e)) = outcome.failed.into_iter().next() {
                return Err(HarnessError::RunFailed {
                    run: key.to_string(),
                    reason: e.to_string(),
                });
            }
            let starts = budget.saturating_sub(req.learning_steps.max(1)) as f64;
            let csv = run_csv(&run_dir(&runs_out, task, algorithm), req.seed);
            rows.push(timings(&csv, task, algorithm, starts)?);
        }
    }
    let path = req.out.join("bench.csv");
    atomic_write(&path, bench_csv(&rows).as_bytes())?;
    Ok((rows, path))
}

impl BenchRow {
    /// The numeric columns in [`BENCH_COLUMNS`] order (after task and algorithm).
    pub fn numbers(&self) -> [f64; 12] {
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
        ]
    }
}

/// The columns of `bench.csv`.
pub const BENCH_COLUMNS: [&str; 14] = [
    "task",
    "algorithm",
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
];

/// The `bench.csv` text.
pub fn bench_csv(rows: &[BenchRow]) -> String {
    let mut s = BENCH_COLUMNS.join(",") + "\n";
    for r in rows {
        let numbers: Vec<String> = r.numbers().iter().map(f64::to_string).collect();
        let _ = writeln!(
            s,
            "{},{},{}",
            r.task.as_str(),
            r.algorithm.as_str(),
            numbers.join(",")
        );
    }
    s
}

/// The table printed by `harness bench` (seconds; `-` where a column does not apply).
pub fn bench_table(rows: &[BenchRow]) -> String {
    let widths = [14usize, 14, 8, 9, 16, 11, 8, 9, 8, 8, 18, 17, 15, 16];
    let cell = |i: usize, text: &str| {
        if i < 2 {
            format!("{text:<w$} ", w = widths[i])
        } else {
            format!("{text:>w$} ", w = widths[i])
        }
    };
    let mut s: String = BENCH_COLUMNS
        .iter()
        .enumerate()
        .map(|(i, c)| cell(i, c))
        .collect();
    s = s.trim_end().to_string() + "\n";
    for r in rows {
        let mut line = cell(0, r.task.as_str()) + &cell(1, r.algorithm.as_str());
        for (j, v) in r.numbers().iter().enumerate() {
            let text = match (j, v.is_nan()) {
                (_, true) => "-".to_string(),
                (0, _) => format!("{v:.0}"),
                _ => format!("{v:.3}"),
            };
            line += &cell(j + 2, &text);
        }
        s += line.trim_end();
        s.push('\n');
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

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
}
