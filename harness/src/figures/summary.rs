//! The summary table: the final return per task and algorithm, as mean ± SEM over seeds
//! (ddof = 1) with a 95 % percentile-bootstrap confidence interval of the mean; the best
//! mean per task in bold. A run's final return is its last evaluation, or with a final
//! window of K the mean of its last K evaluations (the P3O issue's "mean of the last five
//! evaluations" is K = 5).

use super::curves::TaskRuns;
use crate::analysis::bootstrap_ci;
use crate::error::HarnessError;
use crate::output::atomic_write;
use std::path::{Path, PathBuf};

/// One cell of the summary.
#[derive(Debug, Clone, PartialEq)]
pub struct SummaryRow {
    /// Task.
    pub task: String,
    /// Algorithm.
    pub algorithm: String,
    /// Seeds aggregated.
    pub runs: usize,
    /// The largest final step among the runs.
    pub final_step: u64,
    /// Mean final return.
    pub mean: f64,
    /// Evaluations averaged per run for its final return (the last `final_window`).
    pub final_window: usize,
    /// Its SEM (ddof = 1; NaN for one run).
    pub sem: f64,
    /// 95 % bootstrap interval, low end.
    pub ci_low: f64,
    /// 95 % bootstrap interval, high end.
    pub ci_high: f64,
}

/// A run's final return: the mean of its last `window` evaluations (all of them if it has
/// fewer; `None` without any). `window` 0 counts as 1.
pub fn final_return(returns: &[f64], window: usize) -> Option<f64> {
    let tail = &returns[returns.len().saturating_sub(window.max(1))..];
    (!tail.is_empty()).then(|| tail.iter().sum::<f64>() / tail.len() as f64)
}

/// The summary rows, in task and algorithm order, each run's final return the mean of its
/// last `final_window` evaluations. The bootstrap of cell `(i, j)` uses seed
/// `i·1000 + j`, so the table is reproducible.
pub fn summarize(data: &[TaskRuns], resamples: usize, final_window: usize) -> Vec<SummaryRow> {
    let final_window = final_window.max(1);
    let mut rows = Vec::new();
    for (i, t) in data.iter().enumerate() {
        for (j, g) in t.groups.iter().enumerate() {
            let finals: Vec<f64> = g
                .curves
                .iter()
                .filter_map(|c| final_return(&c.returns, final_window))
                .collect();
            let final_step = g
                .curves
                .iter()
                .filter_map(|c| c.steps.last().copied())
                .max()
                .unwrap_or(0);
            let (mean, sem) = envs::stats::mean_sem(&finals);
            let (ci_low, ci_high) = bootstrap_ci(&finals, 0.95, resamples, (i * 1000 + j) as u64);
            rows.push(SummaryRow {
                task: t.task.clone(),
                algorithm: g.algorithm.clone(),
                runs: finals.len(),
                final_step,
                mean,
                final_window,
                sem,
                ci_low,
                ci_high,
            });
        }
    }
    rows
}

fn fmt_num(v: f64) -> String {
    if !v.is_finite() {
        return "–".into();
    }
    let a = v.abs();
    if a >= 100.0 {
        format!("{v:.1}")
    } else if a >= 1.0 {
        format!("{v:.2}")
    } else {
        format!("{v:.4}")
    }
}

/// The Markdown table: one row per task, one column per algorithm, each cell
/// `mean ± SEM [low, high] (n)`; the best mean of each task in bold.
pub fn markdown(rows: &[SummaryRow]) -> String {
    let mut algos: Vec<&str> = Vec::new();
    let mut tasks: Vec<&str> = Vec::new();
    for r in rows {
        if !algos.contains(&r.algorithm.as_str()) {
            algos.push(&r.algorithm);
        }
        if !tasks.contains(&r.task.as_str()) {
            tasks.push(&r.task);
        }
    }
    let window = rows.first().map_or(1, |r| r.final_window);
    let what = if window == 1 {
        "the last evaluation of each run".to_string()
    } else {
        format!("each run's mean of its last {window} evaluations")
    };
    let mut s = format!(
        "# Final average return\n\nMean ± SEM (ddof = 1) over seeds of {what}, \
         95 % bootstrap interval of the mean in brackets, number of seeds in parentheses. \
         Best mean per task in bold.\n\n",
    );
    s.push_str(&format!("| task | {} |\n", algos.join(" | ")));
    s.push_str(&format!("|---|{}\n", "---|".repeat(algos.len())));
    for &task in &tasks {
        let best = rows
            .iter()
            .filter(|r| r.task == task && r.mean.is_finite())
            .map(|r| r.mean)
            .fold(f64::NEG_INFINITY, f64::max);
        let cells: Vec<String> = algos
            .iter()
            .map(
                |a| match rows.iter().find(|r| r.task == task && r.algorithm == *a) {
                    None => "".to_string(),
                    Some(r) => {
                        let m = if r.mean == best {
                            format!("**{}**", fmt_num(r.mean))
                        } else {
                            fmt_num(r.mean)
                        };
                        format!(
                            "{m} ± {} [{}, {}] ({})",
                            fmt_num(r.sem),
                            fmt_num(r.ci_low),
                            fmt_num(r.ci_high),
                            r.runs
                        )
                    }
                },
            )
            .collect();
        s.push_str(&format!("| {task} | {} |\n", cells.join(" | ")));
    }
    s.push_str(&step_notes(rows, &tasks));
    for task in &tasks {
        if let Some(b) = super::curves::open_loop_bound(task) {
            s.push_str(&format!(
                "\nOn {task} the best plan that ignores every observation scores {} \
                 (`harness open-loop`): a final return above it uses the observations.\n",
                fmt_num(b)
            ));
        }
    }
    s
}

/// A line for each task whose algorithms' last evaluations are at different steps (P3O
/// ends on whole iterations, the baselines every 20 episodes): their final returns are
/// then not from the same budget.
fn step_notes(rows: &[SummaryRow], tasks: &[&str]) -> String {
    let mut s = String::new();
    for task in tasks {
        let here: Vec<&SummaryRow> = rows.iter().filter(|r| r.task == *task).collect();
        if here.iter().all(|r| r.final_step == here[0].final_step) {
            continue;
        }
        let steps: Vec<String> = here
            .iter()
            .map(|r| format!("{} {}", r.algorithm, r.final_step))
            .collect();
        s.push_str(&format!(
            "\nOn {task} the last evaluations are at different steps (each algorithm's \
             latest over its seeds): {}.\n",
            steps.join(", ")
        ));
    }
    s
}

/// The CSV: `task,algorithm,runs,final_step,mean,sem,ci95_low,ci95_high,final_window`.
pub fn csv(rows: &[SummaryRow]) -> String {
    let mut s =
        String::from("task,algorithm,runs,final_step,mean,sem,ci95_low,ci95_high,final_window\n");
    for r in rows {
        s.push_str(&format!(
            "{},{},{},{},{},{},{},{},{}\n",
            r.task,
            r.algorithm,
            r.runs,
            r.final_step,
            r.mean,
            r.sem,
            r.ci_low,
            r.ci_high,
            r.final_window
        ));
    }
    s
}

/// Write `summary.md` and `summary.csv` into `out`.
pub fn write_summary(
    data: &[TaskRuns],
    out: &Path,
    resamples: usize,
    final_window: usize,
) -> Result<Vec<PathBuf>, HarnessError> {
    let rows = summarize(data, resamples, final_window);
    let md = out.join("summary.md");
    let cs = out.join("summary.csv");
    atomic_write(&md, markdown(&rows).as_bytes())?;
    atomic_write(&cs, csv(&rows).as_bytes())?;
    Ok(vec![md, cs])
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row(task: &str, algorithm: &str, final_step: u64, mean: f64) -> SummaryRow {
        SummaryRow {
            task: task.into(),
            algorithm: algorithm.into(),
            runs: 2,
            final_step,
            mean,
            final_window: 1,
            sem: 0.5,
            ci_low: mean - 1.0,
            ci_high: mean + 1.0,
        }
    }

    #[test]
    fn the_table_says_where_final_steps_differ() {
        let rows = [
            row("linear-2d", "p3o", 6528, -3.0),
            row("linear-2d", "slac", 2000, -9.0),
            row("pendulum", "p3o", 1000, -200.0),
            row("pendulum", "slac", 1000, -300.0),
        ];
        let md = markdown(&rows);
        assert!(
            md.contains("| linear-2d | **-3.00** ± 0.5000 [-4.00, -2.00] (2) |"),
            "{md}"
        );
        assert!(
            md.contains("On linear-2d the last evaluations are at different steps (each algorithm's latest over its seeds): p3o 6528, slac 2000."),
            "{md}"
        );
        assert!(!md.contains("On pendulum"), "{md}");
        // Neither task has one open-loop bound for both return conventions.
        assert!(!md.contains("ignores every observation"), "{md}");
    }

    #[test]
    fn the_table_gives_light_dark_its_open_loop_bound() {
        let md = markdown(&[row("light-dark-2d", "p3o", 500_000, -27.0)]);
        assert!(
            md.contains("On light-dark-2d the best plan that ignores every observation scores -18.60 (`harness open-loop`)"),
            "{md}"
        );
    }
}
