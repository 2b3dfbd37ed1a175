//! Learning curves: one panel per task, one line per algorithm (mean over seeds) with a
//! ±1 SEM band, on the counted-step axis.

use super::{
    FigureOptions, band_outline, draw_legend, padded_range, plot_err, series_color, step_label,
    write_svg,
};
use crate::analysis::{Aggregate, Curve, aggregate};
use crate::error::HarnessError;
use crate::output::{NumericTable, RunFile, atomic_write};
use plotters::prelude::*;
use std::path::{Path, PathBuf};

/// The runs of one (task, algorithm) pair.
#[derive(Debug, Clone, PartialEq)]
pub struct Group {
    /// The algorithm directory's name.
    pub algorithm: String,
    /// Seeds, in order.
    pub seeds: Vec<u64>,
    /// One curve per seed.
    pub curves: Vec<Curve>,
}

/// All runs of one task.
#[derive(Debug, Clone, PartialEq)]
pub struct TaskRuns {
    /// The task directory's name.
    pub task: String,
    /// One group per algorithm, in algorithm order.
    pub groups: Vec<Group>,
}

/// Read the `step` and `average_return` columns of every run, grouped by task and
/// algorithm (in the order of `runs`, which [`crate::output::discover_runs`] sorts).
pub fn load(runs: &[RunFile]) -> Result<Vec<TaskRuns>, HarnessError> {
    let mut tasks: Vec<TaskRuns> = Vec::new();
    for r in runs {
        let t = NumericTable::read(&r.path)?;
        let steps = t.column("step")?;
        let returns = t.column("average_return")?;
        let mut pairs: Vec<(u64, f64)> = steps.iter().map(|&s| s as u64).zip(returns).collect();
        pairs.sort_by_key(|p| p.0);
        let curve = Curve {
            steps: pairs.iter().map(|p| p.0).collect(),
            returns: pairs.iter().map(|p| p.1).collect(),
        };
        if tasks.last().is_none_or(|x| x.task != r.task) {
            tasks.push(TaskRuns {
                task: r.task.clone(),
                groups: Vec::new(),
            });
        }
        let task = tasks
            .last_mut()
            .ok_or_else(|| HarnessError::NoRuns(r.path.clone()))?;
        if task
            .groups
            .last()
            .is_none_or(|g| g.algorithm != r.algorithm)
        {
            task.groups.push(Group {
                algorithm: r.algorithm.clone(),
                seeds: Vec::new(),
                curves: Vec::new(),
            });
        }
        if let Some(g) = task.groups.last_mut() {
            g.seeds.push(r.seed);
            g.curves.push(curve);
        }
    }
    Ok(tasks)
}

/// Write `<out>/curves/<task>/<algorithm>.csv` with the post-processing script's
/// columns `Step, Mean, Sem` (plus `Runs`, the seeds present at the step).
pub fn write_aggregates(
    data: &[TaskRuns],
    out: &Path,
    options: &FigureOptions,
) -> Result<Vec<PathBuf>, HarnessError> {
    let mut written = Vec::new();
    for t in data {
        for g in &t.groups {
            let a = aggregate(&g.curves, options.smoothing, options.num_points);
            let mut s = String::from("Step,Mean,Sem,Runs\n");
            for i in 0..a.steps.len() {
                s.push_str(&format!(
                    "{},{},{},{}\n",
                    a.steps[i], a.mean[i], a.sem[i], a.count[i]
                ));
            }
            let path = out
                .join("curves")
                .join(&t.task)
                .join(format!("{}.csv", g.algorithm));
            atomic_write(&path, s.as_bytes())?;
            written.push(path);
        }
    }
    Ok(written)
}

/// The best return of a plan that ignores every observation on `task` (a task directory's
/// name), for the learning-curve panel: `envs::open_loop`'s optimum of the task with its
/// reference options, where the task is linear-quadratic once the observations are
/// ignored and P3O's and the baselines' return conventions give the same bound (to
/// 10⁻³; light-dark-2d: −18.605). `None` for every other task (linear-2d's bounds differ
/// by the baselines' extra start cost, so no one line fits both kinds of curve).
pub fn open_loop_bound(task: &str) -> Option<f64> {
    use envs::open_loop::LinearQuadratic;
    use envs::rollout::RewardConvention;
    let name: envs::TaskName = task.parse().ok()?;
    let model = LinearQuadratic::from_task(&envs::Task::new(name, &Default::default())).ok()?;
    let value = |c| {
        model
            .open_loop_optimum(c)
            .ok()
            .map(|p| p.value.expected_return)
    };
    let (p3o, baseline) = (
        value(RewardConvention::P3o)?,
        value(RewardConvention::Baseline)?,
    );
    ((p3o - baseline).abs() < 1e-3).then_some(p3o)
}

/// Series with at most this many points get a marker at each point.
pub const MARKER_MAX_POINTS: usize = 40;

/// Draw the learning curves of every task into one SVG (panels in a grid of up to two
/// columns). Each algorithm is one line (its mean) with a ±1 SEM band; with a single
/// seed there is no band. Series of up to [`MARKER_MAX_POINTS`] points are marked. With
/// [`FigureOptions::open_loop_bound`], a task's [`open_loop_bound`] is a dashed grey line.
pub fn plot_learning_curves(
    data: &[TaskRuns],
    path: &Path,
    options: &FigureOptions,
) -> Result<PathBuf, HarnessError> {
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir).map_err(|e| HarnessError::io("creating", dir, e))?;
    }
    let cols = data.len().clamp(1, 2);
    let rows = data.len().div_ceil(cols).max(1);
    let (pw, ph) = (640u32, 440u32);
    let err = plot_err(path);
    write_svg(path, (pw * cols as u32, ph * rows as u32), |root| {
        root.fill(&WHITE).map_err(&err)?;
        let panels = root.split_evenly((rows, cols));
        for (t, area) in data.iter().zip(panels.iter()) {
            let aggs: Vec<(String, Aggregate, usize)> = t
                .groups
                .iter()
                .map(|g| {
                    (
                        g.algorithm.clone(),
                        aggregate(&g.curves, options.smoothing, options.num_points),
                        g.curves.len(),
                    )
                })
                .collect();
            let (x0, x1) = padded_range(
                aggs.iter()
                    .flat_map(|(_, a, _)| a.steps.iter().map(|&s| s as f64)),
            );
            let (x0, x1) = (x0.max(0.0), x1);
            let bound = options
                .open_loop_bound
                .then(|| open_loop_bound(&t.task))
                .flatten();
            let (y0, y1) = padded_range(
                aggs.iter()
                    .flat_map(|(_, a, _)| {
                        a.mean
                            .iter()
                            .zip(&a.sem)
                            .flat_map(|(m, s)| {
                                let s = if s.is_finite() { *s } else { 0.0 };
                                [m - s, m + s]
                            })
                            .collect::<Vec<_>>()
                    })
                    .chain(bound),
            );
            let caption = match options.smoothing {
                crate::analysis::Smoothing::None => t.task.clone(),
                s => format!("{} (smoothing {s})", t.task),
            };
            let mut chart = ChartBuilder::on(area)
                .caption(caption, ("sans-serif", 22))
                .margin(12)
                .x_label_area_size(45)
                .y_label_area_size(70)
                .build_cartesian_2d(x0..x1, y0..y1)
                .map_err(&err)?;
            chart
                .configure_mesh()
                .x_desc("environment steps (counted)")
                .y_desc("average return")
                .x_label_formatter(&step_label)
                .label_style(("sans-serif", 14))
                .axis_desc_style(("sans-serif", 16))
                .light_line_style(WHITE.mix(0.0))
                .draw()
                .map_err(&err)?;
            if let Some(b) = bound {
                let grey = BLACK.mix(0.55);
                chart
                    .draw_series(DashedLineSeries::new(
                        vec![(x0, b), (x1, b)],
                        8,
                        5,
                        grey.stroke_width(1),
                    ))
                    .map_err(&err)?
                    .label(format!("open-loop bound {b:.2} (no observations)"))
                    .legend(move |(x, y)| {
                        PathElement::new(vec![(x, y), (x + 22, y)], grey.stroke_width(1))
                    });
            }
            for (i, (name, a, n)) in aggs.iter().enumerate() {
                let color = series_color(name, i);
                let pts: Vec<(f64, f64, f64)> = a
                    .steps
                    .iter()
                    .zip(a.mean.iter().zip(&a.sem))
                    .map(|(&st, (&m, &s))| (st as f64, m, s))
                    .collect();
                let band = band_outline(&pts);
                if band.len() >= 4 {
                    chart
                        .draw_series(std::iter::once(Polygon::new(band, color.mix(0.2).filled())))
                        .map_err(&err)?;
                }
                let line: Vec<(f64, f64)> = a
                    .steps
                    .iter()
                    .zip(&a.mean)
                    .filter(|(_, m)| m.is_finite())
                    .map(|(&s, &m)| (s as f64, m))
                    .collect();
                // Markers where the points are few enough to see, so that a series
                // with a single evaluation (or a short one) is visible too.
                if line.len() <= MARKER_MAX_POINTS {
                    chart
                        .draw_series(line.iter().map(|&p| Circle::new(p, 3, color.filled())))
                        .map_err(&err)?;
                }
                chart
                    .draw_series(LineSeries::new(line, color.stroke_width(2)))
                    .map_err(&err)?
                    .label(format!("{name} (n = {n})"))
                    .legend(move |(x, y)| {
                        PathElement::new(vec![(x, y), (x + 22, y)], color.stroke_width(3))
                    });
            }
            draw_legend(&mut chart, SeriesLabelPosition::LowerRight, 15, path)?;
        }
        Ok(())
    })
}
