//! Nested SMC throughput on light-dark-2d at the experiment's size (N = 256, M = 32,
//! T = 30): the forward pass with a belief-mean linear policy and with a small recurrent
//! (EMA) policy, and MCMC backward sampling of S = 512 paths (with and without delayed
//! acceptance) with the recurrent policy. The plain-Rust policies cost almost nothing,
//! so this measures the SMC machinery itself; the GRU policy adds its forward cost.
//!
//! `cargo bench -p p3o --bench smc`

use criterion::{Criterion, criterion_group, criterion_main};
use p3o::smc::testing::{EmaPolicy, LinearBeliefPolicy};
use p3o::smc::{ExtractConfig, Extraction, SmcConfig, extract, nested_smc};
use std::hint::black_box;

fn bench(c: &mut Criterion) {
    let task = envs::Task::from_name("light-dark-2d").expect("registered task");
    let smc = SmcConfig {
        num_history_particles: 256,
        num_belief_particles: 32,
        tempering: 0.2,
        slew_rate_penalty: 0.001,
        ..SmcConfig::default()
    };
    let linear = LinearBeliefPolicy {
        w: vec![-0.1, 0.0, 0.0, 0.0, 0.0, -0.1, 0.0, 0.0],
        b: vec![0.0, 0.0],
        rho: vec![0.0, 0.0],
        squashed: true,
    };
    let recurrent = EmaPolicy {
        alpha: 0.5,
        gain: -0.1,
        bias: 0.0,
        rho: vec![0.0, 0.0],
        obs_dim: 2,
        squashed: true,
    };
    let mut group = c.benchmark_group("nested_smc");
    group.sample_size(10);
    group.bench_function("forward/light-dark-2d/N256-M32/linear", |b| {
        b.iter(|| black_box(nested_smc(&task, &linear, &smc, 0, 0).expect("finite run")))
    });
    group.bench_function("forward/light-dark-2d/N256-M32/ema", |b| {
        b.iter(|| black_box(nested_smc(&task, &recurrent, &smc, 0, 0).expect("finite run")))
    });
    let run = nested_smc(&task, &recurrent, &smc, 0, 0).expect("finite run");
    for delayed in [true, false] {
        let cfg = ExtractConfig {
            method: Extraction::Mcmc { mult: 2.0 },
            delayed_acceptance: delayed,
            ..ExtractConfig::default()
        };
        let paths = extract(&task, &recurrent, &run, &smc, &cfg, 0, 0).expect("finite scores");
        if let Some(stats) = &paths.stats {
            eprintln!(
                "delayed {delayed}: stage-1 rate {:.4}, stage-2 rate {:.4}, move rate {:.4}, policy rows {}",
                stats.stage1_rate(),
                stats.stage2_rate(),
                stats.move_rate(),
                stats.policy_rows
            );
        }
        group.bench_function(
            format!("mcmc-backward/light-dark-2d/N256-M32-S512/ema/delayed-{delayed}"),
            |b| {
                b.iter(|| {
                    black_box(
                        extract(&task, &recurrent, &run, &smc, &cfg, 0, 0).expect("finite scores"),
                    )
                })
            },
        );
    }
    let tracing = ExtractConfig {
        method: Extraction::Tracing { resample: true },
        ..ExtractConfig::default()
    };
    group.bench_function("tracing/light-dark-2d/N256-M32/ema", |b| {
        b.iter(|| black_box(extract(&task, &recurrent, &run, &smc, &tracing, 0, 0).expect("ok")))
    });
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
