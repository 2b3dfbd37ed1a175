//! Wall-clock cost of the baselines' inner operations at the paper's sizes, on the CPU
//! (Flex backend): one gradient step of each method, one DualSMC planner call, one
//! collected episode. Run with `cargo run --release -p baselines --example step_timing`.

/// The allocator the harness uses (see `harness/src/main.rs`): the planner's large
/// tensors otherwise cost a page fault per fresh page.
#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

use baselines::dsmc::plan;
use baselines::{Dsmc, DsmcConfig, Dvrl, DvrlConfig, Method, Slac, SlacConfig};
use burn::prelude::*;
use envs::{Task, stream};
use std::time::Instant;

/// Repetitions: `reps`, times `STEP_TIMING_SCALE` from the environment (default 1).
fn time<F: FnMut()>(label: &str, reps: usize, mut f: F) {
    let scale: usize = std::env::var("STEP_TIMING_SCALE")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(1);
    let reps = reps * scale.max(1);
    f(); // warm-up
    let t = Instant::now();
    for _ in 0..reps {
        f();
    }
    println!(
        "{label:<48} {:>9.2} ms",
        t.elapsed().as_secs_f64() * 1e3 / reps as f64
    );
}

fn fill<M: Method>(m: &mut M, episodes: u64) {
    for e in 0..episodes {
        let ep = m
            .collect(false, &mut stream(0, &[e, 0]), &mut stream(0, &[e, 1]))
            .expect("collection");
        m.store(&ep).expect("store");
    }
}

fn main() {
    p3o::nets::denormals::with_denormals_flushed(run)
}

fn run() {
    let d = Device::flex().autodiff();
    for name in ["pendulum", "light-dark-2d"] {
        let task = Task::from_name(name).expect("task");
        println!("== {name} (T = {})", envs::Pomdp::horizon(&task));
        let mut slac = Slac::new(task.clone(), SlacConfig::paper(), 0, &d).expect("slac");
        fill(&mut slac, 20);
        let mut rng = stream(1, &[]);
        time("SLAC gradient step (16 episodes x (T+1))", 3, || {
            slac.gradient_step(&mut rng).expect("step");
        });
        let mut dvrl = Dvrl::new(task.clone(), DvrlConfig::paper(), 0, &d).expect("dvrl");
        fill(&mut dvrl, 20);
        time("DVRL gradient step (256 transitions)", 10, || {
            dvrl.gradient_step(&mut rng).expect("step");
        });
        let mut dsmc = Dsmc::new(task.clone(), DsmcConfig::paper(), 0, &d).expect("dsmc");
        fill(&mut dsmc, 20);
        time("DualSMC gradient step (256 transitions)", 10, || {
            dsmc.gradient_step(&mut rng).expect("step");
        });
        let ep = dsmc
            .collect(false, &mut stream(2, &[0]), &mut stream(2, &[1]))
            .expect("episode");
        let mut beliefs = envs::Beliefs::new(1, 32, envs::Pomdp::state_dim(&task));
        {
            let r = ep.record(3);
            let b = beliefs.get_mut(0);
            for (o, &x) in b.particles.iter_mut().zip(r.particles) {
                *o = x as f64;
            }
            for (o, &w) in b.log_weights.iter_mut().zip(r.weights) {
                *o = (w as f64).ln();
            }
        }
        let (nets, cfg) = (dsmc.planner_nets(), dsmc.planner_config());
        time("DualSMC planner call (P = M = 32, K = 5)", 10, || {
            plan(&task, beliefs.get(0), 3, &nets, &cfg, &mut rng).unwrap();
        });
        time("DualSMC learned episode (planner every step)", 1, || {
            dsmc.collect(true, &mut stream(3, &[0]), &mut stream(3, &[1]))
                .expect("episode");
        });
        time("SLAC learned episode", 3, || {
            slac.collect(true, &mut stream(3, &[0]), &mut stream(3, &[1]))
                .expect("episode");
        });
        let rollouts = slac.sac_config().eval_rollouts;
        time(&format!("SLAC evaluation ({rollouts} rollouts)"), 3, || {
            slac.evaluate(0, 0).expect("evaluation");
        });
        time(&format!("DVRL evaluation ({rollouts} rollouts)"), 3, || {
            dvrl.evaluate(0, 0).expect("evaluation");
        });
        time(
            &format!("DualSMC evaluation ({rollouts} rollouts)"),
            3,
            || {
                dsmc.evaluate(0, 0).expect("evaluation");
            },
        );
    }
}
