//! The command line: `list`, `run`, `sweep` and `figures`.

use crate::algo::{Algorithm, BuiltIn, Registry, is_built};
use crate::analysis::Smoothing;
use crate::config::{HARNESS_VERSION, Overrides, Preset, git_revision};
use crate::error::HarnessError;
use crate::figures::{FigureOptions, render_all};
use crate::progress::Progress;
use crate::sweep::{Shard, SweepRequest, execute, parse_seeds, plan};
use clap::{Args, Parser, Subcommand};
use envs::TaskName;
use std::path::PathBuf;

/// p3o-rs lab: train P3O and the SAC baselines on the benchmark POMDPs, sweep seeds,
/// and draw the figures from the CSVs.
#[derive(Debug, Parser)]
#[command(name = "harness", version, about, long_about = None)]
pub struct Cli {
    /// What to do.
    #[command(subcommand)]
    pub command: Command,
}

/// The subcommands.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// List the tasks, algorithms (and whether they are built in) and presets.
    List,
    /// Train one run: one algorithm, one task, one seed.
    Run(RunArgs),
    /// Train a grid of runs (algorithms × tasks × seeds), skipping finished ones.
    Sweep(SweepArgs),
    /// Compute the LQG optimum on linear-2d (EVALUATION.md §6) and write
    /// `lqg_optimal_baseline.csv` for the P3O-vs-LQG figure.
    Lqg(LqgArgs),
    /// Draw learning curves and the summary table from a results directory, plus the
    /// special figures for any of their CSVs found below it.
    Figures(FigureArgs),
}

/// Options shared by `run` and `sweep`.
#[derive(Debug, Args)]
pub struct CommonArgs {
    /// Hyperparameter preset (see `harness list`).
    #[arg(long, default_value = "default")]
    pub preset: String,
    /// Budget in counted environment steps (default: the preset's, per task).
    #[arg(long)]
    pub budget: Option<u64>,
    /// TOML file with `[task_options]` and per-algorithm tables (`[p3o]`, `[slac]`, …),
    /// or a `config.toml` written by the harness.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Override one value: `--set p3o.smc.tempering=0.3`, `--set task.light_dark.dynamics=trapezoidal`.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
    /// Output root: runs go to `<out>/<task>/<algorithm>/seed-<k>.csv`.
    #[arg(long)]
    pub out: PathBuf,
    /// Plain log lines instead of progress bars.
    #[arg(long, short)]
    pub quiet: bool,
    /// Plan only: print the runs that would be done and skipped.
    #[arg(long)]
    pub dry_run: bool,
}

/// `harness run`.
#[derive(Debug, Args)]
pub struct RunArgs {
    /// Algorithm name.
    #[arg(long)]
    pub algo: String,
    /// Task name.
    #[arg(long)]
    pub env: String,
    /// Seed.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Shared options.
    #[command(flatten)]
    pub common: CommonArgs,
}

/// `harness sweep`.
#[derive(Debug, Args)]
pub struct SweepArgs {
    /// Algorithms, comma-separated, or `all`.
    #[arg(long, value_delimiter = ',', required = true)]
    pub algos: Vec<String>,
    /// Tasks, comma-separated, or `all`.
    #[arg(long, value_delimiter = ',', required = true)]
    pub envs: Vec<String>,
    /// Seeds: `0..10` (end exclusive), `0..=9`, `1,4,7` or `3`.
    #[arg(long, default_value = "0..10")]
    pub seeds: String,
    /// Runs in parallel.
    #[arg(long, default_value_t = 1)]
    pub jobs: usize,
    /// Do only shard I of N (`I/N`, 0-based): grid positions ≡ I mod N.
    #[arg(long)]
    pub shard: Option<String>,
    /// Shared options.
    #[command(flatten)]
    pub common: CommonArgs,
}

/// `harness lqg`.
#[derive(Debug, Args)]
pub struct LqgArgs {
    /// Monte-Carlo trajectories.
    #[arg(long, default_value_t = 1024)]
    pub trajectories: usize,
    /// Seed of the trajectories (the reference uses 42).
    #[arg(long, default_value_t = 42)]
    pub seed: u64,
    /// Kalman-filter start: `oracle` (the authors' benchmark: the true s_0) or
    /// `prior-mean` (the information P3O has).
    #[arg(long, default_value = "oracle")]
    pub init: String,
    /// LQR gains: `stationary` (K_inf, the reference) or `finite-horizon`.
    #[arg(long, default_value = "stationary")]
    pub schedule: String,
    /// Rows of the CSV (one per P3O iteration to compare with).
    #[arg(long, default_value_t = 100)]
    pub iterations: usize,
    /// Directory to write `lqg_optimal_baseline.csv` into.
    #[arg(long)]
    pub out: PathBuf,
}

/// `harness figures`.
#[derive(Debug, Args)]
pub struct FigureArgs {
    /// Results directory (`<dir>/<task>/<algorithm>/seed-<k>.csv`).
    pub dir: PathBuf,
    /// Smoothing of each run's curve: `none`, `ravg[:W]` or `gauss[:W]`.
    #[arg(long, default_value = "none")]
    pub smooth: String,
    /// Downsample each curve to this many steps (0: keep all).
    #[arg(long, default_value_t = 0)]
    pub num_points: usize,
    /// Bootstrap resamples for the summary's 95 % interval.
    #[arg(long, default_value_t = 10_000)]
    pub bootstrap: usize,
    /// Where to write the figures (default `<dir>/figures`).
    #[arg(long)]
    pub out: Option<PathBuf>,
}

fn parse_list<T, E>(items: &[String], all: &[T]) -> Result<Vec<T>, HarnessError>
where
    T: std::str::FromStr<Err = E> + Copy + PartialEq,
    E: Into<HarnessError>,
{
    let mut v = Vec::new();
    for s in items.iter().map(|s| s.trim()).filter(|s| !s.is_empty()) {
        if s == "all" {
            v.extend_from_slice(all);
        } else {
            v.push(s.parse::<T>().map_err(Into::into)?);
        }
    }
    let mut out: Vec<T> = Vec::new();
    for x in v {
        if !out.contains(&x) {
            out.push(x);
        }
    }
    Ok(out)
}

fn overrides(common: &CommonArgs) -> Result<Overrides, HarnessError> {
    let mut o = Overrides::default();
    if let Some(path) = &common.config {
        o.add_file(path)?;
    }
    for s in &common.set {
        o.add_set(s)?;
    }
    Ok(o)
}

fn sweep_request(
    algorithms: Vec<Algorithm>,
    tasks: Vec<TaskName>,
    seeds: Vec<u64>,
    shard: Shard,
    common: &CommonArgs,
) -> Result<SweepRequest, HarnessError> {
    if algorithms.is_empty() {
        return Err(HarnessError::UnknownAlgorithm {
            name: String::new(),
            valid: Algorithm::valid_names(),
        });
    }
    if tasks.is_empty() {
        return Err(envs::EnvError::UnknownTask {
            name: String::new(),
            valid: TaskName::valid_names(),
        }
        .into());
    }
    let preset: Preset = common.preset.parse()?;
    if common.budget == Some(0) {
        return Err(HarnessError::ZeroBudget(0));
    }
    Ok(SweepRequest {
        algorithms,
        tasks,
        seeds,
        preset,
        budget: common.budget,
        overrides: overrides(common)?,
        shard,
        out: common.out.clone(),
    })
}

fn run_sweep(
    req: &SweepRequest,
    jobs: usize,
    common: &CommonArgs,
    registry: &dyn Registry,
) -> Result<(), HarnessError> {
    let planned = plan(req, registry)?;
    for note in &planned.notes {
        eprintln!("note: {note}");
    }
    let summary = format!(
        "grid {} runs, shard {}: {} to do, {} already finished",
        planned.grid_len,
        req.shard,
        planned.runs.len(),
        planned.skipped.len()
    );
    if common.dry_run {
        println!("{summary}");
        for r in &planned.runs {
            println!("run  {} (budget {})", r.key, r.spec.budget);
        }
        for k in &planned.skipped {
            println!("skip {k}");
        }
        return Ok(());
    }
    let progress = Progress::new(planned.runs.len(), common.quiet);
    progress.println(&summary);
    let outcome = execute(&planned, jobs, &progress);
    progress.println(&format!(
        "{} runs finished, {} failed",
        outcome.finished.len(),
        outcome.failed.len()
    ));
    match outcome.failed.into_iter().next() {
        Some((_, first)) => Err(first),
        None => Ok(()),
    }
}

fn list(registry: &dyn Registry) {
    println!("harness {HARNESS_VERSION} ({})", git_revision());
    println!("\ntasks:");
    for t in TaskName::ALL {
        let task = envs::Task::new(t, &envs::TaskOptions::default());
        use envs::Pomdp;
        println!(
            "  {:<15} T = {:>3}, d_s = {}, d_a = {}, d_z = {}",
            t.as_str(),
            task.horizon(),
            task.state_dim(),
            task.action_dim(),
            task.obs_dim()
        );
    }
    println!("\nalgorithms:");
    for a in Algorithm::ALL {
        let built = if is_built(registry, a) {
            "built in"
        } else {
            "not built in yet"
        };
        println!("  {:<15} {:<60} [{built}]", a.as_str(), a.description());
    }
    println!("\npresets:");
    for p in Preset::ALL {
        let budgets: Vec<String> = p
            .tasks()
            .iter()
            .filter_map(|&t| p.resolve(t).ok().map(|(_, b)| format!("{t} {b}")))
            .collect();
        println!("  {:<15} {}", p.as_str(), p.description());
        println!("  {:<15} budgets: {}", "", budgets.join(", "));
    }
}

fn parse_enum<T: serde::de::DeserializeOwned>(
    what: &str,
    value: &str,
    valid: &str,
) -> Result<T, HarnessError> {
    T::deserialize(serde::de::value::StrDeserializer::<serde::de::value::Error>::new(value))
        .map_err(|_| HarnessError::BadConfig {
            what: what.into(),
            reason: format!("`{value}` is not valid; valid values are: {valid}"),
        })
}

fn lqg(a: &LqgArgs) -> Result<(), HarnessError> {
    use envs::lqg::{GainSchedule, KalmanInit, LqgController};
    let init: KalmanInit = parse_enum("--init", &a.init, "oracle, prior-mean")?;
    let schedule: GainSchedule =
        parse_enum("--schedule", &a.schedule, "stationary, finite-horizon")?;
    if a.trajectories < 2 {
        return Err(HarnessError::BadConfig {
            what: "--trajectories".into(),
            reason: "needs at least 2 trajectories for a standard error".into(),
        });
    }
    let ctrl = LqgController::linear_2d(init, schedule).map_err(|e| HarnessError::BadConfig {
        what: "LQG controller".into(),
        reason: e.to_string(),
    })?;
    let (mean, sem) =
        ctrl.expected_return(a.trajectories, a.seed)
            .map_err(|e| HarnessError::RunFailed {
                run: "lqg".into(),
                reason: e.to_string(),
            })?;
    let path = a.out.join("lqg_optimal_baseline.csv");
    crate::output::atomic_write(
        &path,
        crate::figures::special::lqg_baseline_csv(mean, sem, a.iterations).as_bytes(),
    )?;
    println!(
        "LQG optimum on linear-2d ({} trajectories, seed {}, init {}, gains {}): {mean:.4} ± {sem:.4} (95 % CI ± {:.4}) -> {}",
        a.trajectories,
        a.seed,
        a.init,
        a.schedule,
        1.96 * sem,
        path.display()
    );
    Ok(())
}

/// Run the command line with the built-in learners.
pub fn run(cli: Cli) -> Result<(), HarnessError> {
    run_with(cli, &BuiltIn)
}

/// Run the command line with the learners of `registry`.
pub fn run_with(cli: Cli, registry: &dyn Registry) -> Result<(), HarnessError> {
    match cli.command {
        Command::List => {
            list(registry);
            Ok(())
        }
        Command::Run(a) => {
            let algorithm: Algorithm = a.algo.trim().parse()?;
            let task: TaskName = a.env.trim().parse()?;
            let req = sweep_request(
                vec![algorithm],
                vec![task],
                vec![a.seed],
                Shard::default(),
                &a.common,
            )?;
            run_sweep(&req, 1, &a.common, registry)
        }
        Command::Sweep(a) => {
            let algorithms = parse_list(&a.algos, &Algorithm::ALL)?;
            let tasks = parse_list::<TaskName, envs::EnvError>(&a.envs, &TaskName::ALL)?;
            let seeds = parse_seeds(&a.seeds)?;
            let shard = match &a.shard {
                Some(s) => s.parse()?,
                None => Shard::default(),
            };
            if a.jobs == 0 {
                return Err(HarnessError::BadConfig {
                    what: "--jobs".into(),
                    reason: "must be at least 1".into(),
                });
            }
            let req = sweep_request(algorithms, tasks, seeds, shard, &a.common)?;
            run_sweep(&req, a.jobs, &a.common, registry)
        }
        Command::Lqg(a) => lqg(&a),
        Command::Figures(a) => {
            let smoothing: Smoothing = a.smooth.parse()?;
            let out = a.out.clone().unwrap_or_else(|| a.dir.join("figures"));
            let options = FigureOptions {
                smoothing,
                num_points: a.num_points,
                bootstrap_resamples: a.bootstrap,
            };
            let written = render_all(&a.dir, &out, &options)?;
            for p in written {
                println!("wrote {}", p.display());
            }
            Ok(())
        }
    }
}
