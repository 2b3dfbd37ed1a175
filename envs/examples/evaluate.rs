//! Evaluate a simple fixed policy on a task in the true simulator and print the average
//! return (1024 rollouts, 32 belief particles, P3O's reward convention).
//!
//! ```text
//! cargo run --release -p envs --example evaluate                 # linear-2d, LQG controller
//! cargo run --release -p envs --example evaluate -- pendulum 0.5 # constant action 0.5
//! ```
//!
//! On `linear-2d` without an action value it runs the LQG controller (Kalman filter +
//! LQR), the optimum P3O is compared with; elsewhere a constant action (default 0).

use envs::lqg::{GainSchedule, KalmanInit, LqgController};
use envs::rollout::{ConstantPolicy, EvalConfig, Evaluation, evaluate};
use envs::{Pomdp, Task};
use std::process::ExitCode;
use std::time::Instant;

fn run() -> Result<(), String> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let name = args.first().map(String::as_str).unwrap_or("linear-2d");
    let task = Task::from_name(name).map_err(|e| e.to_string())?;
    let action: Option<f64> = match args.get(1) {
        Some(v) => Some(
            v.parse()
                .map_err(|_| format!("action value `{v}` is not a number"))?,
        ),
        None => None,
    };
    let cfg = EvalConfig::default();
    let seed = 0;
    let start = Instant::now();
    let (label, ev): (String, Result<Evaluation, envs::EnvError>) = match (task.name(), action) {
        ("linear-2d", None) => {
            let ctrl = LqgController::linear_2d(KalmanInit::PriorMean, GainSchedule::FiniteHorizon)
                .map_err(|e| e.to_string())?;
            (
                "LQG controller (Kalman filter + finite-horizon LQR)".into(),
                evaluate(&task, &ctrl, &cfg, seed, 0),
            )
        }
        (_, a) => {
            let a = a.unwrap_or(0.0);
            let policy = ConstantPolicy {
                action: vec![a; task.action_dim()],
            };
            (
                format!("constant action {a}"),
                evaluate(&task, &policy, &cfg, seed, 0),
            )
        }
    };
    let ev = ev.map_err(|e| e.to_string())?;
    println!(
        "{name}: {label}\n  average return {:.4} ± {:.4} (SEM) over {} rollouts, M = {} belief particles, seed {seed}, {:.2} s",
        ev.average_return,
        ev.return_sem,
        cfg.rollouts,
        cfg.particles,
        start.elapsed().as_secs_f64()
    );
    Ok(())
}

fn main() -> ExitCode {
    match run() {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::from(2)
        }
    }
}
