//! Train P3O on one task and print the learning curve (one line per evaluation).
//!
//! ```text
//! cargo run --release -p p3o --example train -- TASK [POLICY] [--preset NAME]
//!     [--budget STEPS] [--iterations K] [--seed S] [--set-eta X] [--csv FILE]
//!     [--trajectory FILE]   # final evaluation's rollout-averaged belief mean/cov per slot
//! ```
//!
//! POLICY is `recurrent` (default), `attention` or `linear`; without `--preset` the task's
//! default preset is used (EVALUATION.md §4). `--iterations K` sets the budget so that
//! exactly K iterations run. The harness (`harness run`) is the full tool; this example
//! exists to exercise the training loop directly.

use envs::{Pomdp, Task, TaskName};
use p3o::train::{P3oConfig, PolicyKind, budget_for_iterations, train};
use std::io::Write;
use std::process::ExitCode;

/// The `--help` text: the arguments and the P3O presets.
fn usage() -> String {
    let mut s = format!(
        "cargo run --release -p p3o --example train -- TASK [POLICY] [--preset NAME]\n    \
         [--budget STEPS] [--iterations K] [--seed S] [--set-eta X] [--csv FILE]\n    \
         [--trajectory FILE]\n\nTASK (default linear-2d): {}.\n\
         POLICY: recurrent (default), attention, linear.\n\
         Presets (without --preset, the task's default):\n",
        TaskName::valid_names()
    );
    for p in p3o::train::PRESETS {
        let task = p.task.map_or("any task", TaskName::as_str);
        s += &format!("  {:<24} {task}: {}\n", p.name, p.source);
    }
    s
}

fn run() -> Result<(), String> {
    let mut args = std::env::args().skip(1);
    let mut positional = Vec::new();
    let mut trajectory: Option<String> = None;
    let (mut preset, mut budget, mut iterations, mut seed, mut csv, mut eta) =
        (None, None, None, 0u64, None, None);
    while let Some(a) = args.next() {
        let mut value = |flag: &str| args.next().ok_or_else(|| format!("{flag} needs a value"));
        match a.as_str() {
            "--help" | "-h" => {
                print!("{}", usage());
                return Ok(());
            }
            "--preset" => preset = Some(value("--preset")?),
            "--budget" => {
                budget = Some(
                    value("--budget")?
                        .parse::<u64>()
                        .map_err(|e| format!("--budget: {e}"))?,
                )
            }
            "--iterations" => {
                iterations = Some(
                    value("--iterations")?
                        .parse::<u64>()
                        .map_err(|e| format!("--iterations: {e}"))?,
                )
            }
            "--seed" => {
                seed = value("--seed")?
                    .parse()
                    .map_err(|e| format!("--seed: {e}"))?
            }
            "--csv" => csv = Some(value("--csv")?),
            "--trajectory" => trajectory = Some(value("--trajectory")?),
            "--set-eta" => {
                eta = Some(
                    value("--set-eta")?
                        .parse::<f64>()
                        .map_err(|e| format!("--set-eta: {e}"))?,
                )
            }
            _ => positional.push(a),
        }
    }
    let name: TaskName = positional
        .first()
        .map(String::as_str)
        .unwrap_or("linear-2d")
        .parse()
        .map_err(|e: envs::EnvError| e.to_string())?;
    let policy = match positional.get(1).map(String::as_str) {
        None | Some("recurrent") => PolicyKind::Recurrent,
        Some("attention") => PolicyKind::Attention,
        Some("linear") => PolicyKind::Linear,
        Some(other) => {
            return Err(format!(
                "unknown policy `{other}`; valid: recurrent, attention, linear"
            ));
        }
    };
    let task = Task::new(name, &Default::default());
    let mut config = match preset {
        Some(p) => P3oConfig::preset(&p).map_err(|e| e.to_string())?,
        None => P3oConfig::for_task(name, policy),
    };
    if let Some(e) = eta {
        config.smc.tempering = e;
    }
    if let Some(b) = budget {
        config.total_time_steps = b;
    }
    if let Some(k) = iterations {
        config.total_time_steps =
            budget_for_iterations(k, config.smc.num_history_particles, task.horizon());
    }
    let mut out: Option<std::fs::File> = match &csv {
        Some(path) => Some(std::fs::File::create(path).map_err(|e| format!("{path}: {e}"))?),
        None => None,
    };
    println!(
        "# P3O {:?} on {name}, seed {seed}: {config:?}",
        config.policy
    );
    let header = "step,iteration,wall_time_s,average_return,return_sem,log_z,loss,entropy,bs_move_rate,smc_s,extract_s,fit_s,eval_s";
    println!("{header}");
    if let Some(Err(e)) = out.as_mut().map(|f| writeln!(f, "{header}")) {
        return Err(format!("writing the CSV: {e}"));
    }
    let mut write_err = None;
    let summary = train(&task, &config, seed, &mut |r| {
        let d = |k: &str| {
            r.diagnostics
                .iter()
                .find(|(n, _)| *n == k)
                .map_or(f64::NAN, |(_, v)| *v)
        };
        let line = format!(
            "{},{},{:.2},{:.4},{:.4},{:.4},{:.4},{:.4},{:.4},{:.3},{:.3},{:.3},{:.3}",
            r.step,
            r.iteration,
            r.wall_time_s,
            r.average_return,
            r.return_sem,
            d("log_z"),
            d("loss"),
            d("entropy"),
            d("bs_move_rate"),
            d("smc_time_s"),
            d("extract_time_s"),
            d("fit_time_s"),
            d("eval_time_s")
        );
        println!("{line}");
        if let Some(Err(e)) = out.as_mut().map(|f| writeln!(f, "{line}")) {
            write_err.get_or_insert(e.to_string());
        }
    })
    .map_err(|e| e.to_string())?;
    if let Some(e) = write_err {
        return Err(format!("writing the CSV: {e}"));
    }
    if let Some(path) = trajectory {
        // The final evaluation's belief mean and covariance, averaged over rollouts, per slot.
        let ev = &summary.final_evaluation;
        let d = ev.state_dim;
        let mut text = String::from("t");
        for i in 0..d {
            text += &format!(",mean_{i}");
        }
        for i in 0..d {
            for j in 0..d {
                text += &format!(",cov_{i}{j}");
            }
        }
        text.push('\n');
        for (t, (mu, cov)) in ev
            .belief_mean
            .chunks(d)
            .zip(ev.belief_cov.chunks(d * d))
            .enumerate()
        {
            text += &t.to_string();
            for v in mu.iter().chain(cov) {
                text += &format!(",{v}");
            }
            text.push('\n');
        }
        std::fs::write(&path, text).map_err(|e| format!("{path}: {e}"))?;
    }
    println!(
        "# final return (mean of the last 5 evaluations): {:.4}; wall time {:.1} s",
        summary.final_return, summary.wall_time_s
    );
    Ok(())
}

fn main() -> ExitCode {
    match p3o::nets::denormals::with_denormals_flushed(run) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::from(2)
        }
    }
}
