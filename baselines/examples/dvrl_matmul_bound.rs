//! How fast is DVRL's gradient step, and how fast could any implementation of it be on
//! this machine, given its arithmetic? Alternating step by step in one process, this
//! times
//!
//! * `Dvrl::gradient_step` (paper preset, light-dark-2d) with `gradients = "autodiff"`:
//!   burn's whole step, batch sampling, features, both losses, Adam and the Polyak blend
//!   included;
//! * the same with `gradients = "fused"` (the default): the hand-written passes of
//!   `baselines::fused`, the same Adam and Polyak;
//! * only that step's matrix products, through the kernel both call (`gemm` 0.19,
//!   single-threaded, transposed operands passed as strides), one thread per data-parallel
//!   shard as the SAC core runs them, into buffers allocated once: no element-wise work,
//!   no allocation, no autodiff graph.
//!
//! The third is a lower bound for any implementation over the same FLOPs. The product
//! list mirrors `dvrl_critic_loss` and `dvrl_actor_loss` layer by layer, and is checked
//! against the modules' parameter counts.
//!
//! `cargo run --release -p baselines --example dvrl_matmul_bound -- [ROUNDS] [STEPS]`
//! (default 6 rounds of 60 steps each way, alternating step by step; the median of each).

/// The allocator the harness uses (see `harness/src/main.rs`).
#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

use baselines::belief_actor::BeliefFeatures;
use baselines::fused::Gradients;
use baselines::sac::shard_rows;
use baselines::{Dvrl, DvrlConfig, Method};
use burn::module::Module;
use burn::prelude::*;
use envs::{Pomdp, Task, stream};
use p3o::nets::frozen::{Stored, matmul};
use rayon::prelude::*;
use std::time::Instant;

/// One product `C[m×n] = A[m×k]·B[k×n]`; `a_t`/`b_t`: that operand is the transpose of a
/// row-major buffer (as autodiff's backward passes `Xᵀ` and `Wᵀ`).
#[derive(Clone, Copy)]
struct Product {
    m: usize,
    n: usize,
    k: usize,
    a_t: bool,
    b_t: bool,
}

/// A dense layer `in → out` applied to `rows` rows: its forward product, and the two of
/// its backward pass (weight gradient `Xᵀ·dY`, input gradient `dY·Wᵀ`).
#[derive(Clone, Copy)]
struct Layer {
    inp: usize,
    out: usize,
}

impl Layer {
    fn forward(self, rows: usize) -> Product {
        Product {
            m: rows,
            n: self.out,
            k: self.inp,
            a_t: false,
            b_t: false,
        }
    }
    fn weight_grad(self, rows: usize) -> Product {
        Product {
            m: self.inp,
            n: self.out,
            k: rows,
            a_t: true,
            b_t: false,
        }
    }
    fn input_grad(self, rows: usize) -> Product {
        Product {
            m: rows,
            n: self.inp,
            k: self.out,
            a_t: false,
            b_t: true,
        }
    }
    fn params(self) -> usize {
        self.inp * self.out + self.out
    }
}

/// The DVRL networks' dense layers: the actor's encoder and decoder MLP, the critic's
/// shared encoder and the layers of one of its heads.
struct Nets {
    actor_encoder: Layer,
    actor_mlp: Vec<Layer>,
    critic_encoder: Layer,
    head: Vec<Layer>,
    heads: usize,
}

impl Nets {
    fn of(task: &Task, config: &DvrlConfig) -> Self {
        let (sac, e) = (&config.sac, config.encoder_dim);
        let width = BeliefFeatures::Dvrl.width(task, sac.num_belief_particles);
        let (h, da) = (sac.hidden, task.action_dim());
        let mlp = |inp: usize, out: usize| {
            vec![
                Layer { inp, out: h },
                Layer { inp: h, out: h },
                Layer { inp: h, out },
            ]
        };
        Self {
            actor_encoder: Layer { inp: width, out: e },
            actor_mlp: mlp(e, 2 * da),
            critic_encoder: Layer { inp: width, out: e },
            head: mlp(e + da + 1, 1),
            heads: 2,
        }
    }

    fn actor_params(&self) -> usize {
        self.actor_encoder.params() + self.actor_mlp.iter().map(|l| l.params()).sum::<usize>()
    }

    fn critic_params(&self) -> usize {
        self.critic_encoder.params()
            + self.heads * self.head.iter().map(|l| l.params()).sum::<usize>()
    }

    fn actor_forward(&self, rows: usize, out: &mut Vec<Product>) {
        out.push(self.actor_encoder.forward(rows));
        out.extend(self.actor_mlp.iter().map(|l| l.forward(rows)));
    }

    fn critic_forward(&self, rows: usize, out: &mut Vec<Product>) {
        out.push(self.critic_encoder.forward(rows));
        for _ in 0..self.heads {
            out.extend(self.head.iter().map(|l| l.forward(rows)));
        }
    }

    /// The products of one shard's step, critic loss then actor loss.
    fn step(&self, rows: usize) -> Vec<Product> {
        let mut p = Vec::new();
        // Critic loss: the target action (actor, inference), the target critic, the online
        // critic; then the online critic's backward pass: every layer's weight gradient
        // and input gradient (the first layers' reach the shared encoder), and the
        // encoder's weight gradient (its input, the features, needs none).
        self.actor_forward(rows, &mut p);
        self.critic_forward(rows, &mut p);
        self.critic_forward(rows, &mut p);
        for _ in 0..self.heads {
            for l in self.head.iter().rev() {
                p.extend([l.weight_grad(rows), l.input_grad(rows)]);
            }
        }
        p.push(self.critic_encoder.weight_grad(rows));
        // Actor loss: actor and critic forward; back through the critic's heads to the
        // action (input gradients only: its parameters take no gradient), then the
        // actor's whole backward pass.
        self.actor_forward(rows, &mut p);
        self.critic_forward(rows, &mut p);
        for _ in 0..self.heads {
            p.extend(self.head.iter().rev().map(|l| l.input_grad(rows)));
        }
        for l in self.actor_mlp.iter().rev() {
            p.extend([l.weight_grad(rows), l.input_grad(rows)]);
        }
        p.push(self.actor_encoder.weight_grad(rows));
        p
    }
}

/// Operand and output buffers large enough for every product of `list`.
struct Buffers {
    a: Vec<f32>,
    b: Vec<f32>,
    c: Vec<f32>,
}

impl Buffers {
    fn for_list(list: &[Product]) -> Self {
        let max = |f: fn(&Product) -> usize| list.iter().map(f).max().unwrap_or(0);
        let fill = |n: usize| (0..n).map(|i| ((i % 13) as f32 - 6.0) * 0.05).collect();
        Self {
            a: fill(max(|p| p.m * p.k)),
            b: fill(max(|p| p.k * p.n)),
            c: vec![0.0; max(|p| p.m * p.n)],
        }
    }

    fn run(&mut self, list: &[Product]) {
        let stored = |t: bool| if t { Stored::Transposed } else { Stored::AsIs };
        for p in list {
            let (m, n, k) = (p.m, p.n, p.k);
            matmul(
                &mut self.c[..m * n],
                (m, n, k),
                (&self.a[..m * k], stored(p.a_t)),
                (&self.b[..k * n], stored(p.b_t)),
                false,
            );
        }
    }
}

fn flops(list: &[Product]) -> f64 {
    list.iter().map(|p| 2.0 * (p.m * p.n * p.k) as f64).sum()
}

/// Wall time of one call of `f`, in ms.
fn time_ms(f: impl FnOnce()) -> f64 {
    let start = Instant::now();
    f();
    start.elapsed().as_secs_f64() * 1e3
}

fn median(mut t: Vec<f64>) -> f64 {
    t.sort_by(f64::total_cmp);
    t[t.len() / 2]
}

fn main() {
    p3o::nets::denormals::with_denormals_flushed(run)
}

fn run() {
    let args: Vec<usize> = std::env::args()
        .skip(1)
        .map(|a| {
            a.parse()
                .expect("arguments: [ROUNDS] [STEPS], whole numbers")
        })
        .collect();
    let (rounds, steps) = (
        args.first().copied().unwrap_or(6),
        args.get(1).copied().unwrap_or(60).max(1),
    );
    let task = Task::from_name("light-dark-2d").expect("task");
    let config = DvrlConfig::paper();
    let device = Device::flex().autodiff();
    let learner = |gradients| {
        let config = DvrlConfig {
            gradients,
            ..config
        };
        let mut dvrl = Dvrl::new(task.clone(), config, 0, &device).expect("dvrl");
        for e in 0..20 {
            let ep = dvrl
                .collect(false, &mut stream(0, &[e, 0]), &mut stream(0, &[e, 1]))
                .expect("collection");
            dvrl.store(&ep).expect("store");
        }
        dvrl
    };
    let (mut dvrl, mut fused) = (learner(Gradients::Autodiff), learner(Gradients::Fused));
    let nets = Nets::of(&task, &config);
    assert_eq!(
        (nets.actor_params(), nets.critic_params()),
        (dvrl.actor.num_params(), dvrl.critic.num_params()),
        "the product list no longer matches the DVRL modules' layers"
    );
    let (ranges, _) = shard_rows(config.batch_size, config.sac.gradient_shards);
    let lists: Vec<Vec<Product>> = ranges.iter().map(|r| nets.step(r.len())).collect();
    let mut buffers: Vec<Buffers> = lists.iter().map(|l| Buffers::for_list(l)).collect();
    let gflop = lists.iter().map(|l| flops(l)).sum::<f64>() / 1e9;
    println!(
        "DVRL on light-dark-2d: batch {} in {} shards, {} products a shard, {gflop:.3} GFLOP a step",
        config.batch_size,
        lists.len(),
        lists[0].len()
    );
    println!(
        "round | autodiff step ms | fused step ms | products only ms (GFLOP/s) | autodiff / fused | products / autodiff | products / fused"
    );
    let mut rng = stream(1, &[]);
    let mut fused_rng = stream(1, &[]);
    let (mut shares, mut speedups, mut fused_shares) = (Vec::new(), Vec::new(), Vec::new());
    let mut burn_step = || dvrl.gradient_step(&mut rng).expect("gradient step");
    let mut fused_step = || fused.gradient_step(&mut fused_rng).expect("gradient step");
    let mut products = || {
        buffers
            .par_iter_mut()
            .zip(&lists)
            .for_each(|(b, list)| b.run(list))
    };
    // Warm-up.
    burn_step();
    fused_step();
    products();
    for round in 1..=rounds {
        // The three alternate step by step: this machine's speed drifts within seconds.
        let (mut burn, mut hand, mut bound) = (Vec::new(), Vec::new(), Vec::new());
        for _ in 0..steps {
            burn.push(time_ms(|| {
                burn_step();
            }));
            hand.push(time_ms(|| {
                fused_step();
            }));
            bound.push(time_ms(&mut products));
        }
        let (burn, hand, bound) = (median(burn), median(hand), median(bound));
        shares.push(bound / burn);
        speedups.push(burn / hand);
        fused_shares.push(bound / hand);
        println!(
            "{round:>5} | {burn:>16.3} | {hand:>13.3} | {bound:>8.3} ({:>5.1}) | {:>16.2} | {:>19.2} | {:.2}",
            gflop / bound * 1e3,
            burn / hand,
            bound / burn,
            bound / hand
        );
    }
    for (what, mut v) in [
        ("autodiff step / fused step", speedups),
        ("products / autodiff step", shares),
        ("products / fused step", fused_shares),
    ] {
        v.sort_by(f64::total_cmp);
        if let (Some(lo), Some(hi)) = (v.first(), v.last()) {
            println!(
                "{what}: median {:.2} (range {lo:.2}-{hi:.2})",
                v[v.len() / 2]
            );
        }
    }
}
