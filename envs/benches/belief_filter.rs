//! Belief-filter throughput: one filter step (adaptive resampling, propagation,
//! reweighting) for 256 histories × 32 particles on light-dark-2d — the unit of work of
//! P3O's nested SMC, which runs it T times per iteration.
//!
//! `cargo bench -p envs --bench belief_filter`; criterion reports elements/s, where an
//! element is one particle-step.

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use envs::{Beliefs, Pomdp, Resampler, Rng, Task, stream};
use std::hint::black_box;

fn setup(task: &Task, n: usize, m: usize) -> (Beliefs, Vec<Rng>, Vec<f64>, Vec<f64>) {
    let mut beliefs = Beliefs::new(n, m, task.state_dim());
    let mut rngs: Vec<Rng> = (0..n as u64).map(|i| stream(42, &[i])).collect();
    let z0 = [2.0, 2.0];
    for (mut b, rng) in beliefs.iter_mut().zip(rngs.iter_mut()) {
        b.init(task, &z0, rng).expect("finite initial belief");
    }
    let actions: Vec<f64> = (0..n * task.action_dim())
        .map(|i| 0.5 * ((i as f64) * 0.37).sin())
        .collect();
    let observations: Vec<f64> = (0..n * task.obs_dim())
        .map(|i| 2.0 + ((i as f64) * 0.11).cos())
        .collect();
    (beliefs, rngs, actions, observations)
}

fn bench(c: &mut Criterion) {
    let task = Task::from_name("light-dark-2d").expect("registered task");
    let (n, m) = (256, 32);
    let mut group = c.benchmark_group("belief_filter_step");
    group.throughput(Throughput::Elements((n * m) as u64));
    for threads in [1usize, 2] {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .expect("thread pool");
        for resampler in [Resampler::Systematic, Resampler::Multinomial] {
            let (mut beliefs, mut rngs, actions, observations) = setup(&task, n, m);
            group.bench_function(
                format!("light-dark-2d/256x32/{resampler:?}/{threads}-threads"),
                |b| {
                    pool.install(|| {
                        b.iter(|| {
                            black_box(
                                beliefs
                                    .step_all(&task, &actions, &observations, resampler, &mut rngs)
                                    .expect("finite belief"),
                            )
                        })
                    })
                },
            );
        }
    }
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
