//! `harness study lqg | eta | trajectory`: the runs behind the special figures of
//! EVALUATION.md §5.1 and §6, each writing the CSV schema that `harness figures` draws
//! (see [`crate::figures`]).
//!
//! * `lqg`: P3O's linear belief-mean policy on linear-2d at the example settings
//!   (`linear-2d-lqg`), one run per seed → `smc_policy_training.csv` (mean over seeds per
//!   iteration, SEM across seeds), `lqg_optimal_baseline.csv`, and
//!   `lqg_tempered_objective.csv`: the learned gains against `−K_∞`, and the tempered
//!   objective `log Ẑ_η` and the return of the learned policy and of the LQR-gain policy
//!   with the learned spread, on common random numbers — whether the LQG gains also
//!   maximise P3O's objective — and the same objective without the slew-rate penalty
//!   (`λ = 0`), which separates the penalty's share of any difference;
//! * `eta`: the gradient-variance study → `tempering_covariance_trace.csv`,
//!   `tempering_log_marginal.csv` and the per-seed values;
//! * `trajectory`: one P3O run on light-dark-2d or triangulation →
//!   `light_dark_belief.csv` / `triangulation_belief.csv` from the final evaluation's
//!   rollout-averaged belief, plus the run's learning curve.

use crate::config::Provenance;
use crate::error::HarnessError;
use crate::figures::special::{BeliefTrajectory, belief_figure, lqg_baseline_csv};
use crate::output::{atomic_write, csv_text};
use envs::lqg::{GainSchedule, KalmanInit, LqgController};
use envs::rollout::{EvalConfig, evaluate};
use envs::stats::mean_sem;
use envs::{Pomdp, Report, Task, TaskName};
use p3o::study::{
    GradientStudy, gradient_variance, linear_gains, log_z_per_seed, lqg_gain_policy, mean_sem_ddof0,
};
use p3o::train::{P3oConfig, budget_for_iterations};
use p3o::{Evaluated, SmcPolicy};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

fn failed(run: &str) -> impl Fn(p3o::P3oError) -> HarnessError + '_ {
    move |e| HarnessError::RunFailed {
        run: run.into(),
        reason: e.to_string(),
    }
}

fn print_report(label: &str, quiet: bool) -> impl FnMut(&Report) + '_ {
    move |r: &Report| {
        if !quiet {
            println!(
                "{label}: iteration {} step {} return {:.4} ± {:.4}",
                r.iteration, r.step, r.average_return, r.return_sem
            );
        }
    }
}

fn p3o_preset(name: &str) -> Result<P3oConfig, HarnessError> {
    P3oConfig::preset(name).map_err(|e| HarnessError::BadConfig {
        what: "--preset".into(),
        reason: e.to_string(),
    })
}

fn with_iterations(mut c: P3oConfig, iterations: Option<u64>, task: &Task) -> P3oConfig {
    if let Some(k) = iterations {
        c.total_time_steps = budget_for_iterations(k, c.smc.num_history_particles, task.horizon());
    }
    c
}

/// The iterations and slew-rate penalty `study lqg` runs with, given its flags (the
/// preset's where a flag is left out): what its `study.toml` records, so that giving a
/// default explicitly is the same study.
pub fn lqg_settings(
    iterations: Option<u64>,
    slew_rate_penalty: Option<f64>,
) -> Result<(u64, f64), HarnessError> {
    let task = Task::from_name("linear-2d")?;
    let c = with_iterations(p3o_preset("linear-2d-lqg")?, iterations, &task);
    Ok((
        effective_iterations(&c, &task),
        slew_rate_penalty.unwrap_or(c.smc.slew_rate_penalty),
    ))
}

/// The preset and iterations `study trajectory` runs with on `task_name`, given its flags
/// (what its `study.toml` records).
pub fn trajectory_settings(
    task_name: TaskName,
    preset: Option<&str>,
    iterations: Option<u64>,
) -> Result<(String, u64), HarnessError> {
    let preset = match preset {
        Some(p) => p.to_string(),
        None => trajectory_preset(task_name)?.to_string(),
    };
    let task = Task::from_name(task_name.as_str())?;
    let c = with_iterations(p3o_preset(&preset)?, iterations, &task);
    Ok((preset, effective_iterations(&c, &task)))
}

fn effective_iterations(c: &P3oConfig, task: &Task) -> u64 {
    p3o::train::iterations_for_budget(
        c.total_time_steps,
        c.smc.num_history_particles,
        task.horizon(),
    )
}

/// The LQG optimum of linear-2d (EVALUATION.md §6): mean and SEM over `trajectories`.
pub fn lqg_optimum(
    trajectories: usize,
    seed: u64,
    init: KalmanInit,
    schedule: GainSchedule,
) -> Result<(f64, f64), HarnessError> {
    if trajectories < 2 {
        return Err(HarnessError::BadConfig {
            what: "--trajectories".into(),
            reason: "needs at least 2 trajectories for a standard error".into(),
        });
    }
    let ctrl = LqgController::linear_2d(init, schedule).map_err(|e| HarnessError::BadConfig {
        what: "LQG controller".into(),
        reason: e.to_string(),
    })?;
    ctrl.expected_return(trajectories, seed)
        .map_err(|e| HarnessError::RunFailed {
            run: "lqg".into(),
            reason: e.to_string(),
        })
}

/// Seeds of the tempered-objective comparison's SMC runs (common to both policies).
pub const OBJECTIVE_SEEDS: std::ops::Range<u64> = 1000..1016;

/// `study lqg`: train the linear policy for each seed and compare it with the LQG
/// controller, writing the three CSVs into `out`. Returns the files written.
pub fn lqg(
    seeds: &[u64],
    iterations: Option<u64>,
    fit_epochs: usize,
    fit_method: p3o::FitMethod,
    slew_rate_penalty: Option<f64>,
    out: &Path,
    quiet: bool,
) -> Result<Vec<PathBuf>, HarnessError> {
    let task = Task::from_name("linear-2d")?;
    let mut config = with_iterations(p3o_preset("linear-2d-lqg")?, iterations, &task);
    config.fit_epochs = fit_epochs;
    config.fit_method = fit_method;
    if let Some(lambda) = slew_rate_penalty {
        if !(lambda.is_finite() && lambda >= 0.0) {
            return Err(HarnessError::BadConfig {
                what: "--slew-rate-penalty".into(),
                reason: format!("{lambda} is not a finite non-negative penalty"),
            });
        }
        config.smc.slew_rate_penalty = lambda;
    }
    config.validate().map_err(|e| HarnessError::BadConfig {
        what: "--fit-epochs / --fit-method".into(),
        reason: e.to_string(),
    })?;
    let objective_seeds: Vec<u64> = OBJECTIVE_SEEDS.collect();
    let eval_config = EvalConfig {
        rollouts: config.eval.rollouts,
        particles: config.smc.num_belief_particles,
        mode: config.eval.mode,
        ..EvalConfig::default()
    };
    let mut curves: Vec<Vec<Report>> = Vec::new();
    let mut objective = String::from(
        "seed,policy,w_position,w_velocity,bias,log_std,log_z_mean,log_z_sem,average_return,return_sem,log_z_no_slew_mean,log_z_no_slew_sem\n",
    );
    let no_slew = p3o::smc::SmcConfig {
        slew_rate_penalty: 0.0,
        ..config.smc.clone()
    };
    let mut written = Vec::new();
    for &seed in seeds {
        let label = format!("linear-2d/p3o-linear/seed-{seed}");
        let (summary, learned) =
            p3o::train_linear(&task, &config, seed, &mut print_report(&label, quiet))
                .map_err(failed(&label))?;
        let per_seed = out.join(format!("training-seed-{seed}.csv"));
        atomic_write(&per_seed, csv_text(&summary.reports).as_bytes())?;
        written.push(per_seed);
        let gains = lqg_gain_policy(&learned).map_err(failed(&label))?;
        for (name, policy) in [("learned", &learned), ("lqr-gain", &gains)] {
            let log_z = log_z_per_seed(&task, policy, &config.smc, &objective_seeds, 0)
                .map_err(failed(&label))?;
            let (lz, lz_sem) = mean_sem(&log_z);
            // Trained without the penalty already: the same runs, not run twice.
            let log_z0 = if config.smc.slew_rate_penalty == 0.0 {
                log_z.clone()
            } else {
                log_z_per_seed(&task, policy, &no_slew, &objective_seeds, 0)
                    .map_err(failed(&label))?
            };
            let (lz0, lz0_sem) = mean_sem(&log_z0);
            let ev =
                evaluate(&task, &Evaluated(policy), &eval_config, seed, 1 << 32).map_err(|e| {
                    HarnessError::RunFailed {
                        run: label.clone(),
                        reason: e.to_string(),
                    }
                })?;
            let (w, b) = linear_gains(policy);
            let _ = writeln!(
                objective,
                "{seed},{name},{},{},{b},{},{lz},{lz_sem},{},{},{lz0},{lz0_sem}",
                w[0],
                w[1],
                policy.log_std()[0],
                ev.average_return,
                ev.return_sem
            );
            if !quiet {
                println!(
                    "{label}: {name:<8} gains ({:+.3}, {:+.3}) bias {b:+.3} log Ẑ {lz:.3} ± {lz_sem:.3} (λ = 0: {lz0:.3} ± {lz0_sem:.3}), return {:.4} ± {:.4}",
                    w[0], w[1], ev.average_return, ev.return_sem
                );
            }
        }
        curves.push(summary.reports);
    }
    // Mean over seeds per iteration; SEM across seeds (the evaluation's SEM for one seed).
    let mut training = String::from("Iteration,Reward,Sem\n");
    let rows = curves.iter().map(Vec::len).min().unwrap_or(0);
    for i in 0..rows {
        let values: Vec<f64> = curves.iter().map(|c| c[i].average_return).collect();
        let (mean, sem) = if values.len() > 1 {
            mean_sem(&values)
        } else {
            (values[0], curves[0][i].return_sem)
        };
        let _ = writeln!(training, "{},{mean},{sem}", curves[0][i].iteration);
    }
    let (mean, sem) = lqg_optimum(1024, 42, KalmanInit::Oracle, GainSchedule::Stationary)?;
    for (name, text) in [
        ("smc_policy_training.csv", training),
        (
            "lqg_optimal_baseline.csv",
            lqg_baseline_csv(mean, sem, rows.max(1)),
        ),
        ("lqg_tempered_objective.csv", objective),
    ] {
        let p = out.join(name);
        atomic_write(&p, text.as_bytes())?;
        written.push(p);
    }
    Ok(written)
}

/// `study eta`: the gradient-variance study; writes the trace and log-marginal CSVs and
/// the per-seed values into `out`.
pub fn eta(study: &GradientStudy, out: &Path, quiet: bool) -> Result<Vec<PathBuf>, HarnessError> {
    if study.temperatures.is_empty() || study.seeds.is_empty() {
        return Err(HarnessError::BadConfig {
            what: "study eta".into(),
            reason: "needs at least one temperature and one seed".into(),
        });
    }
    if let Some(bad) = study
        .temperatures
        .iter()
        .find(|t| !t.is_finite() || **t <= 0.0)
    {
        return Err(HarnessError::BadConfig {
            what: "--temperatures".into(),
            reason: format!(
                "{bad} is not a finite positive temperature (the figure has a log axis)"
            ),
        });
    }
    let task = Task::from_name("linear-2d")?;
    let points = gradient_variance(&task, study).map_err(failed("study eta"))?;
    let (mut trace, mut marginal) = (
        String::from("Temperature,Mean,SEM\n"),
        String::from("Temperature,Mean,SEM\n"),
    );
    let mut per_seed = String::from("temperature,seed,covariance_trace,log_z\n");
    for p in &points {
        let (tm, ts) = mean_sem_ddof0(&p.trace);
        let (lm, ls) = mean_sem_ddof0(&p.log_z);
        let _ = writeln!(trace, "{},{tm},{ts}", p.temperature);
        let _ = writeln!(marginal, "{},{lm},{ls}", p.temperature);
        for (i, seed) in study.seeds.iter().enumerate() {
            let _ = writeln!(
                per_seed,
                "{},{seed},{},{}",
                p.temperature, p.trace[i], p.log_z[i]
            );
        }
        if !quiet {
            println!(
                "eta {:<7} covariance trace {tm:.4e} ± {ts:.2e}   log Ẑ {lm:.3} ± {ls:.3}",
                p.temperature
            );
        }
    }
    let mut written = Vec::new();
    for (name, text) in [
        ("tempering_covariance_trace.csv", trace),
        ("tempering_log_marginal.csv", marginal),
        ("tempering_per_seed.csv", per_seed),
    ] {
        let p = out.join(name);
        atomic_write(&p, text.as_bytes())?;
        written.push(p);
    }
    Ok(written)
}

/// The default P3O preset of `study trajectory` per task.
pub fn trajectory_preset(task: TaskName) -> Result<&'static str, HarnessError> {
    match task {
        TaskName::LightDark2d => Ok("light-dark-recurrent"),
        TaskName::Triangulation => Ok("triangulation-recurrent"),
        other => Err(HarnessError::BadConfig {
            what: "study trajectory --env".into(),
            reason: format!(
                "`{}` has no belief-trajectory figure; valid tasks are: light-dark-2d, triangulation",
                other.as_str()
            ),
        }),
    }
}

/// `study trajectory`: one P3O run; writes the belief CSV of its final evaluation and
/// its learning curve into `out`. Returns the files written and the largest mean-belief
/// `x` along the path (light-dark: whether it reaches the light at `x ≥ 4`).
pub fn trajectory(
    task_name: TaskName,
    preset: Option<&str>,
    iterations: Option<u64>,
    seed: u64,
    out: &Path,
    quiet: bool,
) -> Result<(Vec<PathBuf>, f64), HarnessError> {
    let preset = preset.unwrap_or(trajectory_preset(task_name)?);
    let (file, x, y) = belief_figure(task_name).expect("trajectory_preset accepted the task");
    let task = Task::from_name(task_name.as_str())?;
    let config = with_iterations(p3o_preset(preset)?, iterations, &task);
    let label = format!("{}/p3o/seed-{seed}", task_name.as_str());
    let summary = p3o::train(&task, &config, seed, &mut print_report(&label, quiet))
        .map_err(failed(&label))?;
    let path = BeliefTrajectory::from_evaluation(&summary.final_evaluation, x, y)?;
    let max_x = path.max_x();
    let belief = out.join(file);
    atomic_write(&belief, path.to_csv().as_bytes())?;
    let curve = out.join(format!("training-seed-{seed}.csv"));
    atomic_write(&curve, csv_text(&summary.reports).as_bytes())?;
    Ok((vec![belief, curve], max_x))
}

/// A study's record, `out/study.toml`: its `settings` (its name and every option that
/// shapes its numbers) and the build that ran it; [`StudyRecord::write`] it once the
/// study has written its CSVs.
#[derive(Debug)]
pub struct StudyRecord {
    path: PathBuf,
    text: String,
}

impl StudyRecord {
    /// Write `study.toml`.
    pub fn write(self) -> Result<(), HarnessError> {
        atomic_write(&self.path, self.text.as_bytes())
    }
}

/// Guard a study's output directory before the study runs. A directory whose
/// `study.toml` records other settings is refused ([`HarnessError::ConfigConflict`],
/// nothing is overwritten: use another `--out`); one with the same settings is rerun in
/// place. A directory that holds CSVs but no `study.toml` (an interrupted study, or one
/// written before studies kept a record) is overwritten with a note. `legacy`: the same
/// settings as older builds recorded them (stand-ins for flags left out), also accepted
/// (the record is then rewritten with `settings`). Returns the record to write after the
/// study and that note.
pub fn guard_study(
    out: &Path,
    settings: toml::Table,
    legacy: Option<toml::Table>,
) -> Result<(StudyRecord, Option<String>), HarnessError> {
    let path = out.join("study.toml");
    let mut record = toml::Table::new();
    record.insert("settings".into(), toml::Value::Table(settings));
    let provenance =
        toml::Table::try_from(Provenance::current()).map_err(|e| HarnessError::BadConfig {
            what: "study record".into(),
            reason: e.to_string(),
        })?;
    record.insert("provenance".into(), toml::Value::Table(provenance));
    let mut note = None;
    match std::fs::read_to_string(&path) {
        Ok(text) => {
            let there: toml::Table =
                text.parse()
                    .map_err(|e: toml::de::Error| HarnessError::BadConfigFile {
                        path: path.clone(),
                        reason: crate::error::one_line(&e.to_string()),
                    })?;
            let legacy = legacy.map(toml::Value::Table);
            if there.get("settings") != record.get("settings")
                && (legacy.is_none() || there.get("settings") != legacy.as_ref())
            {
                let show = |t: Option<&toml::Value>| {
                    t.map_or("nothing".to_string(), |v| v.to_string().replace('\n', " "))
                };
                return Err(HarnessError::ConfigConflict {
                    dir: out.to_path_buf(),
                    detail: format!(
                        "study.toml records {} there, {} now",
                        show(there.get("settings")),
                        show(record.get("settings"))
                    ),
                });
            }
        }
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            let has_csv = std::fs::read_dir(out).is_ok_and(|d| {
                d.filter_map(Result::ok)
                    .any(|e| e.path().extension().is_some_and(|x| x == "csv"))
            });
            if has_csv {
                note = Some(format!(
                    "{}: overwriting study CSVs that have no study.toml (no record of their settings)",
                    out.display()
                ));
            }
        }
        Err(e) => return Err(HarnessError::io("reading", &path, e)),
    }
    let text = toml::to_string(&record).map_err(|e| HarnessError::BadConfig {
        what: "study record".into(),
        reason: e.to_string(),
    })?;
    Ok((StudyRecord { path, text }, note))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn settings(eta: f64) -> toml::Table {
        let mut t = toml::Table::new();
        t.insert("study".into(), "eta".into());
        t.insert("temperatures".into(), toml::Value::from(vec![eta]));
        t
    }

    /// A flag left out and the same flag at its default record the same settings.
    #[test]
    fn a_default_given_explicitly_is_the_same_study() {
        let (iterations, lambda) = lqg_settings(None, None).unwrap();
        assert_eq!((iterations, lambda), (100, 0.001), "EVALUATION.md §4.3");
        assert_eq!(
            lqg_settings(Some(100), Some(0.001)).unwrap(),
            (iterations, lambda)
        );
        assert_eq!(lqg_settings(Some(7), Some(0.0)).unwrap(), (7, 0.0));
        let (preset, iterations) = trajectory_settings(TaskName::LightDark2d, None, None).unwrap();
        assert_eq!(preset, "light-dark-recurrent");
        assert_eq!(
            trajectory_settings(TaskName::LightDark2d, Some(&preset), Some(iterations)).unwrap(),
            (preset, iterations)
        );
    }

    /// A study directory records its settings; the same settings rerun in place, others
    /// are refused and leave the files as they were; CSVs without a record get a note.
    #[test]
    fn a_study_directory_keeps_its_settings() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("eta");
        let (record, note) = guard_study(&out, settings(0.5), None).unwrap();
        assert_eq!(note, None);
        assert!(
            !out.join("study.toml").exists(),
            "written only after the study"
        );
        std::fs::create_dir_all(&out).unwrap();
        std::fs::write(out.join("tempering_log_marginal.csv"), "x\n1\n").unwrap();
        record.write().unwrap();
        let record = std::fs::read_to_string(out.join("study.toml")).unwrap();
        assert!(record.contains("temperatures = [0.5]"), "{record}");
        assert_eq!(guard_study(&out, settings(0.5), None).unwrap().1, None);
        let e = guard_study(&out, settings(0.1), None).unwrap_err();
        assert!(matches!(e, HarnessError::ConfigConflict { .. }), "{e}");
        assert!(e.to_string().contains("[0.1]"), "{e}");
        assert_eq!(
            std::fs::read_to_string(out.join("study.toml")).unwrap(),
            record
        );
        assert_eq!(
            std::fs::read_to_string(out.join("tempering_log_marginal.csv")).unwrap(),
            "x\n1\n"
        );
        let old = dir.path().join("old");
        std::fs::create_dir(&old).unwrap();
        std::fs::write(old.join("tempering_log_marginal.csv"), "x\n1\n").unwrap();
        let note = guard_study(&old, settings(0.5), None).unwrap().1.unwrap();
        assert!(note.contains("no study.toml"), "{note}");
    }

    /// A record an older build wrote with stand-ins for the flags left out takes the same
    /// command (whose record now holds the effective values), and only that command.
    #[test]
    fn an_older_builds_record_takes_the_same_command() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("eta");
        let stand_in = {
            let mut t = settings(0.5);
            t.insert("temperatures".into(), toml::Value::Array(vec![]));
            t
        };
        let (record, _) = guard_study(&out, stand_in.clone(), None).unwrap();
        std::fs::create_dir_all(&out).unwrap();
        record.write().unwrap();
        // The effective list with the stand-in as the legacy form: accepted.
        let (record, _) = guard_study(&out, settings(0.5), Some(stand_in.clone())).unwrap();
        // Another effective list whose legacy form is not what is recorded: refused.
        assert!(guard_study(&out, settings(0.1), Some(settings(0.2))).is_err());
        record.write().unwrap();
        let text = std::fs::read_to_string(out.join("study.toml")).unwrap();
        assert!(text.contains("temperatures = [0.5]"), "rewritten: {text}");
        assert!(guard_study(&out, settings(0.5), None).is_ok());
    }
}
