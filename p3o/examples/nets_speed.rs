//! Timing of the P3O policy networks on the CPU (Flex backend): batched inference of the
//! recurrent policy as one burn call (`forward_rows`) and through `SmcPolicy::forward`
//! (two halves on two threads from `split_rows` = 128 rows), the attention policy (burn and
//! its f32 snapshot), one Adam step of the attention policy, and one pathwise Adam step
//! of the recurrent policy.
//!
//! `cargo run --release -p p3o --example nets_speed`

use burn::prelude::*;
use envs::Task;
use p3o::SmcPolicy;
use p3o::nets::{
    AttentionPolicyConfig, BeliefPairs, FrozenAttentionPolicy, GruEncoderConfig, Paths,
    RecurrentPolicyConfig, Trainer, TrainerConfig,
};
use std::time::Instant;

/// CPU seconds (user + system) of the whole process so far, from `/proc/self/stat`
/// (clock ticks of 10 ms); `None` where that file does not exist.
fn cpu_seconds() -> Option<f64> {
    let stat = std::fs::read_to_string("/proc/self/stat").ok()?;
    let fields: Vec<&str> = stat.rsplit(')').next()?.split_whitespace().collect();
    let utime: f64 = fields.get(11)?.parse().ok()?;
    let stime: f64 = fields.get(12)?.parse().ok()?;
    Some((utime + stime) / 100.0)
}

/// Milliseconds per call: wall clock, and CPU time of the process (which is what counts
/// on a machine shared with other jobs; for the two-thread variant it adds both threads).
fn time<F: FnMut()>(min_secs: f64, mut f: F) -> (f64, f64) {
    f();
    let (start, cpu0) = (Instant::now(), cpu_seconds());
    let mut reps = 0;
    while start.elapsed().as_secs_f64() < min_secs {
        f();
        reps += 1;
    }
    let wall = start.elapsed().as_secs_f64() * 1e3 / reps as f64;
    let cpu = match (cpu0, cpu_seconds()) {
        (Some(a), Some(b)) => (b - a) * 1e3 / reps as f64,
        _ => f64::NAN,
    };
    (wall, cpu)
}

fn main() {
    p3o::nets::denormals::with_denormals_flushed(run)
}

fn run() {
    let dev = Device::flex();
    let mut policy = RecurrentPolicyConfig::new(GruEncoderConfig::new(2, 1)).init(&dev);
    policy.split_rows = 128;
    for rows in [16usize, 128, 256, 1024] {
        let carries = vec![0.1f32; rows * 256];
        let obs = vec![0.3f64; rows * 2];
        let prev = vec![0.0f64; rows];
        let mut next = vec![0.0f32; rows * 256];
        let mut means = vec![0.0; rows];
        // `forward_rows` is one burn call; `SmcPolicy::forward` splits batches of at least
        // `split_rows` = 128 rows into two halves on two threads.
        let whole = time(2.0, || {
            policy.forward_rows(rows, &carries, &obs, None, &mut next, &mut means)
        });
        let halves = time(2.0, || {
            policy.forward(rows, &carries, &obs, &prev, None, &mut next, &mut means)
        });
        println!(
            "recurrent forward  B={rows:4}: whole {:.3} ms (cpu {:.3}), split over 2 threads {:.3} ms (cpu {:.3})",
            whole.0, whole.1, halves.0, halves.1
        );
    }

    let task = Task::from_name("pendulum").expect("pendulum");
    let att = AttentionPolicyConfig::for_task(&task).init(&task, &dev);
    for rows in [128usize, 256] {
        let mut beliefs = envs::Beliefs::new(rows, 32, 2);
        for (i, b) in beliefs.iter_mut().enumerate() {
            for (j, p) in b.particles.iter_mut().enumerate() {
                *p = ((i * 7 + j) % 13) as f64 / 13.0;
            }
        }
        let mut means = vec![0.0; rows];
        let whole = time(3.0, || {
            att.forward(rows, &[], &[], &[], Some(&beliefs), &mut [], &mut means)
        });
        let frozen = FrozenAttentionPolicy::new(&att);
        let snapshot = time(3.0, || {
            frozen.forward(rows, &[], &[], &[], Some(&beliefs), &mut [], &mut means)
        });
        println!(
            "attention forward  B={rows:4}, M=32: {:.2} ms (cpu {:.2}), f32 snapshot {:.2} ms (cpu {:.2})",
            whole.0, whole.1, snapshot.0, snapshot.1
        );
    }

    let ad = dev.clone().autodiff();
    // One Adam step of the attention policy on B (belief, action) pairs, as the training
    // loop takes it: two data-parallel shards.
    for b in [16usize, 256] {
        let policy = AttentionPolicyConfig::for_task(&task).init(&task, &ad);
        let mut beliefs = envs::Beliefs::new(b, 32, 2);
        for (i, belief) in beliefs.iter_mut().enumerate() {
            for (j, p) in belief.particles.iter_mut().enumerate() {
                *p = ((i * 5 + j) % 11) as f64 / 11.0 - 0.5;
            }
        }
        let actions: Vec<f64> = (0..b).map(|i| ((i % 7) as f64 / 7.0) - 0.5).collect();
        let pairs = BeliefPairs::from_beliefs(&beliefs, &actions, 1).expect("shapes");
        let (ranges, weights) = p3o::nets::train::shard_rows(b, 2);
        let shards: Vec<BeliefPairs> = ranges
            .into_iter()
            .map(|r| pairs.subset(&r.collect::<Vec<_>>()))
            .collect();
        let mut trainer = Trainer::new(policy, &TrainerConfig::new());
        let ms = time(4.0, || {
            trainer.step_shards(&shards, &weights).expect("shapes");
        });
        println!(
            "attention train step B={b:3}, M=32 (2 shards): {:.1} ms (cpu {:.1})",
            ms.0, ms.1
        );
    }
    for (b, slots) in [(16usize, 51usize), (16, 101), (64, 51)] {
        let policy = RecurrentPolicyConfig::new(GruEncoderConfig::new(2, 1)).init(&ad);
        let obs: Vec<f64> = (0..slots * b * 2)
            .map(|i| ((i % 17) as f64 / 17.0) - 0.5)
            .collect();
        let act: Vec<f64> = (0..slots * b)
            .map(|i| ((i % 11) as f64 / 11.0) - 0.5)
            .collect();
        let paths = Paths::new(b, slots, 2, 1, obs, act).expect("shapes");
        let mut trainer = Trainer::new(policy, &TrainerConfig::new());
        let ms = time(4.0, || {
            trainer.step(&paths).expect("shapes");
        });
        println!(
            "pathwise train step B={b}, T={}: {:.1} ms (cpu {:.1})",
            slots - 1,
            ms.0,
            ms.1
        );
    }
}
