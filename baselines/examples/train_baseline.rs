//! Train one baseline on one task for a small budget and print every evaluation.
//!
//! ```sh
//! cargo run --release -p baselines --example train_baseline -- dvrl light-dark-2d 3000
//! ```
//!
//! Arguments (all optional): method (`slac`, `dvrl`, `dsmc`; default `dvrl`), task
//! (default `light-dark-2d`), total counted steps (default 3000, learning from 1000),
//! seed (default 0). Add `reference` as a fifth argument to turn on every reference
//! quirk (for DualSMC also skipping the collapsed planner's simulations). Evaluations use 128 rollouts and run every 10 episodes.

/// The allocator the harness uses (see `harness/src/main.rs`): the planner's large
/// tensors otherwise cost a page fault per fresh page.
#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

use baselines::{Dsmc, DsmcConfig, Dvrl, DvrlConfig, SacConfig, Slac, SlacConfig, train};
use burn::prelude::*;
use envs::{Report, Task};

fn shrink(sac: &mut SacConfig, steps: u64) {
    sac.total_time_steps = steps;
    sac.learning_starts = steps / 3;
    sac.eval_rollouts = 128;
    sac.eval_every_episodes = 10;
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    p3o::nets::denormals::with_denormals_flushed(run)
}

fn run() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let method = args.first().map_or("dvrl", String::as_str);
    let task = Task::from_name(args.get(1).map_or("light-dark-2d", String::as_str))?;
    let steps: u64 = args.get(2).map_or(Ok(3000), |s| s.parse())?;
    let seed: u64 = args.get(3).map_or(Ok(0), |s| s.parse())?;
    let reference = args.get(4).is_some_and(|s| s == "reference");
    let device = Device::flex().autodiff();
    let mut print = |r: &Report| {
        let diag: Vec<String> = r
            .diagnostics
            .iter()
            .map(|(k, v)| format!("{k}={v:.4}"))
            .collect();
        println!(
            "step {:>7}  episode {:>5}  return {:>10.3} ± {:<8.3} {:>6.1}s  {}",
            r.step,
            r.iteration,
            r.average_return,
            r.return_sem,
            r.wall_time_s,
            diag.join(" ")
        );
    };
    let summary = match method {
        "slac" => {
            let mut c = SlacConfig::paper();
            shrink(&mut c.sac, steps);
            train(&mut Slac::new(task, c, seed, &device)?, seed, &mut print)?
        }
        "dvrl" => {
            let mut c = DvrlConfig::paper();
            shrink(&mut c.sac, steps);
            c.quirks.reference_compat = reference;
            train(&mut Dvrl::new(task, c, seed, &device)?, seed, &mut print)?
        }
        "dsmc" => {
            let mut c = DsmcConfig::paper();
            shrink(&mut c.sac, steps);
            c.quirks.reference_compat = reference;
            train(&mut Dsmc::new(task, c, seed, &device)?, seed, &mut print)?
        }
        other => return Err(format!("unknown method `{other}`; use slac, dvrl or dsmc").into()),
    };
    println!(
        "{} episodes, {} gradient steps",
        summary.episodes, summary.gradient_steps
    );
    Ok(())
}
