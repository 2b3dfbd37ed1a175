//! The two ways a baseline's gradient step can compute its gradients, timed against each
//! other in one process: burn's autodiff (`gradients = "autodiff"`) and the hand-written
//! passes of `baselines::fused` (`"fused"`, the default), for SLAC (the GRU actor
//! back-propagated through time over 16 whole episodes) and DVRL (256 transitions), at
//! the paper preset on light-dark-2d. Both learners start from the same weights and
//! replay buffer (40 collected episodes) and alternate in rounds of `STEPS` steps each
//! (the machine's speed drifts, so only steps taken close together are compared); each
//! round prints both times and their ratio, and the last line the medians.
//!
//! `cargo run --release -p baselines --example gradient_paths -- [slac|dvrl] [ROUNDS] [STEPS]`
//! (defaults: slac, 6 rounds of 20 steps).

/// The allocator the harness uses (see `harness/src/main.rs`).
#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

use baselines::fused::Gradients;
use baselines::{Dvrl, DvrlConfig, Method, Slac, SlacConfig};
use burn::prelude::*;
use envs::{Task, stream};
use std::time::Instant;

fn main() {
    p3o::nets::denormals::with_denormals_flushed(run)
}

/// A learner of `method` with its gradient path, and 40 episodes stored.
fn learner(method: &str, gradients: Gradients, task: &Task, d: &Device) -> Box<dyn Step> {
    fn filled<M: Method + 'static>(mut m: M) -> Box<dyn Step> {
        for e in 0..40u64 {
            let ep = m
                .collect(false, &mut stream(0, &[e, 0]), &mut stream(0, &[e, 1]))
                .expect("collection");
            m.store(&ep).expect("store");
        }
        Box::new(m)
    }
    match method {
        "slac" => {
            let mut c = SlacConfig::paper();
            c.gradients = gradients;
            filled(Slac::new(task.clone(), c, 0, d).expect("slac"))
        }
        "dvrl" => {
            let mut c = DvrlConfig::paper();
            c.gradients = gradients;
            filled(Dvrl::new(task.clone(), c, 0, d).expect("dvrl"))
        }
        other => panic!("unknown method {other:?} (slac or dvrl)"),
    }
}

/// One gradient step of any method.
trait Step {
    fn step(&mut self, rng: &mut envs::Rng);
}

impl<M: Method> Step for M {
    fn step(&mut self, rng: &mut envs::Rng) {
        self.gradient_step(rng).expect("gradient step");
    }
}

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn run() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let method = args.first().map_or("slac", String::as_str);
    let rounds: usize = args.get(1).map_or(6, |v| v.parse().expect("ROUNDS"));
    let steps: usize = args.get(2).map_or(20, |v| v.parse().expect("STEPS"));
    let d = Device::flex().autodiff();
    let task = Task::from_name("light-dark-2d").expect("task");
    let mut autodiff = learner(method, Gradients::Autodiff, &task, &d);
    let mut fused = learner(method, Gradients::Fused, &task, &d);
    let (mut ra, mut rf) = (stream(1, &[]), stream(1, &[]));
    for _ in 0..3 {
        autodiff.step(&mut ra);
        fused.step(&mut rf);
    }
    let time = |l: &mut Box<dyn Step>, rng: &mut envs::Rng| {
        let t = Instant::now();
        for _ in 0..steps {
            l.step(rng);
        }
        t.elapsed().as_secs_f64() * 1e3 / steps as f64
    };
    let (mut ta, mut tf, mut ratio) = (Vec::new(), Vec::new(), Vec::new());
    for round in 0..rounds {
        let (a, f) = if round % 2 == 0 {
            let a = time(&mut autodiff, &mut ra);
            (a, time(&mut fused, &mut rf))
        } else {
            let f = time(&mut fused, &mut rf);
            (time(&mut autodiff, &mut ra), f)
        };
        println!(
            "{method} round {round}: autodiff {a:.2} ms, fused {f:.2} ms a step: {:.2}x",
            a / f
        );
        ta.push(a);
        tf.push(f);
        ratio.push(a / f);
    }
    println!(
        "{method} medians over {rounds} rounds of {steps} steps: autodiff {:.2} ms, fused {:.2} ms, ratio {:.2}x",
        median(&mut ta),
        median(&mut tf),
        median(&mut ratio)
    );
}
