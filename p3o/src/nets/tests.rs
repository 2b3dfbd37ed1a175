//! Tests of the networks against known answers: parameter counts (P3O.md §8.4–8.5),
//! invariances (§14.2), the head oracles, inference/training consistency, finite
//! differences of the sequence log-likelihood, and one Adam step.

use super::*;
use crate::SmcPolicy;
use crate::head;
use burn::module::{Module, ModuleMapper, Param};
use burn::prelude::*;
use burn::tensor::DType;
use data::{tensor_like, to_f64_vec};
use envs::{Beliefs, Task};
use rand::RngExt;

fn dev() -> Device {
    Device::flex()
}

fn uniform(rng: &mut envs::Rng, n: usize, lo: f64, hi: f64) -> Vec<f64> {
    (0..n).map(|_| rng.random_range(lo..hi)).collect()
}

/// Random slot-major paths with actions in (−1, 1).
fn random_paths(seed: u64, b: usize, slots: usize, dz: usize, da: usize) -> Paths {
    let mut rng = envs::stream(seed, &[99]);
    let obs = uniform(&mut rng, slots * b * dz, -2.0, 2.0);
    let mut act = uniform(&mut rng, slots * b * da, -0.95, 0.95);
    act[..b * da].fill(0.0); // slot 0: the dummy zero action
    Paths::new(b, slots, dz, da, obs, act).expect("consistent shapes")
}

fn max_abs_diff(a: &[f64], b: &[f64]) -> f64 {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max)
}

#[test]
fn parameter_counts_match_the_reference() {
    // P3O.md §8.4: GRU policy, d_z = 2, d_a = 1.
    let gru = RecurrentPolicyConfig::new(GruEncoderConfig::new(2, 1)).init(&dev());
    assert_eq!(gru.num_params(), 397_442);
    assert!(!gru.encoder.reads_actions());
    // §15 `encoder_uses_action` alone: the first Dense layer (256 wide) gets one input
    // row per action dimension, and nothing else changes.
    let with_action =
        RecurrentPolicyConfig::new(GruEncoderConfig::new(2, 1).with_uses_action(Some(true)))
            .init(&dev());
    assert_eq!(with_action.num_params(), 397_442 + 256);
    assert!(with_action.encoder.reads_actions());
    assert_eq!(with_action.encoder.output_dim(), 128);
    assert_eq!(gru.encoder.carry_dim(), 256);
    assert_eq!(SmcPolicy::carry_dim(&gru), 256);
    // §8.5: attention policy with pendulum features (d_φ = 3), d_a = 1; any head count.
    let task = Task::from_name("pendulum").expect("pendulum exists");
    for heads in [8, 4] {
        let cfg = AttentionPolicyConfig::for_task(&task);
        let cfg = AttentionPolicyConfig {
            encoder: cfg.encoder.clone().with_n_heads(heads),
            ..cfg
        };
        assert_eq!(
            cfg.init(&task, &dev()).num_params(),
            166_658,
            "{heads} heads"
        );
    }
}

#[test]
fn initialisation_is_a_pure_function_of_the_seed() {
    let params = |seed| {
        let p = RecurrentPolicyConfig::new(GruEncoderConfig::new(2, 1))
            .with_seed(seed)
            .init(&dev());
        to_f64_vec(p.encoder.cells[1].hidden_gates.weight.val())
    };
    assert_eq!(params(5), params(5));
    assert_ne!(params(5), params(6));
    // Biases zero, LayerNorm scale one, ρ = log(init_std).
    let p = RecurrentPolicyConfig::new(GruEncoderConfig::new(2, 1))
        .with_init_std(0.5)
        .init(&dev());
    assert!(
        to_f64_vec(p.encoder.dense[0].bias.as_ref().expect("bias").val())
            .iter()
            .all(|&v| v == 0.0)
    );
    assert!(
        to_f64_vec(p.encoder.norms[0].gamma.val())
            .iter()
            .all(|&v| v == 1.0)
    );
    assert!((to_f64_vec(p.log_std.val())[0] - 0.5f64.ln()).abs() < 1e-7);
}

#[test]
fn attention_encoder_is_permutation_and_scale_invariant() {
    let enc = AttentionEncoderConfig::new(3).with_seed(11).init(&dev());
    let (b, m, d) = (2, 7, 3);
    let mut rng = envs::stream(1, &[2]);
    let x = uniform(&mut rng, b * m * d, -1.5, 1.5);
    let w = uniform(&mut rng, b * m, 0.05, 1.0);
    let like = Tensor::<1>::zeros([1], &dev());
    let run = |x: &[f64], w: &[f64]| {
        to_f64_vec(enc.forward(
            tensor_like(x, [b, m, d], &like),
            tensor_like(w, [b, m], &like),
        ))
    };
    let base = run(&x, &w);
    // Joint permutation of (particles, weights) within each belief.
    let perm = [3, 0, 6, 1, 5, 2, 4];
    let mut xp = x.clone();
    let mut wp = w.clone();
    for bb in 0..b {
        for (j, &pj) in perm.iter().enumerate() {
            wp[bb * m + j] = w[bb * m + pj];
            xp[(bb * m + j) * d..(bb * m + j + 1) * d]
                .copy_from_slice(&x[(bb * m + pj) * d..(bb * m + pj + 1) * d]);
        }
    }
    let permuted = run(&xp, &wp);
    assert!(
        max_abs_diff(&base, &permuted) < 1e-5,
        "permutation: {}",
        max_abs_diff(&base, &permuted)
    );
    // Rescaled weights (the 1e-8 guard is negligible at these sums).
    let ws: Vec<f64> = w.iter().map(|v| v * 37.0).collect();
    let scaled = run(&x, &ws);
    assert!(
        max_abs_diff(&base, &scaled) < 1e-5,
        "rescaling: {}",
        max_abs_diff(&base, &scaled)
    );
    // A weight of zero removes a particle from the pooling but not from the attention:
    // the output must still depend on the particles, so it is not constant.
    assert!(base.iter().any(|v| v.abs() > 1e-6));
}

#[test]
fn reference_encoder_ignores_the_action() {
    let enc = GruEncoderConfig::new(2, 1).with_seed(3).init(&dev());
    let paths_a = random_paths(1, 4, 6, 2, 1);
    let mut paths_b = paths_a.clone();
    let mut rng = envs::stream(2, &[3]);
    paths_b.actions = uniform(&mut rng, paths_b.actions.len(), -1.0, 1.0);
    let like = Tensor::<1>::zeros([1], &dev());
    let seq = |p: &Paths| {
        let z = tensor_like(&p.batch_major(&p.observations, 2, 0, 5), [4, 5, 2], &like);
        let a = tensor_like(&p.batch_major(&p.actions, 1, 0, 5), [4, 5, 1], &like);
        to_f64_vec(enc.forward_sequence(z, Some(a)).0)
    };
    assert_eq!(seq(&paths_a), seq(&paths_b));
    // The appendix layout does read the action.
    let app = GruEncoderConfig::new(2, 1)
        .with_layout(EncoderLayout::Appendix)
        .with_seed(3)
        .init(&dev());
    let z = tensor_like(&[0.3, -0.4], [1, 2], &like);
    let carry = app.zero_carry(1, &z);
    let out = |a: f64| {
        to_f64_vec(
            app.step(z.clone(), Some(tensor_like(&[a], [1, 1], &like)), &carry)
                .1,
        )
    };
    assert!(max_abs_diff(&out(0.5), &out(-0.5)) > 1e-6);
}

#[test]
fn tensor_head_log_prob_matches_the_oracles() {
    // P3O.md §14.2: μ = (0.3, −0.2), σ = (1, 0.5).
    let actions = [0.5, -0.9, 0.0, 0.0, 0.99999, -0.3];
    let want = [-2.464478242728103, -1.2697298858494, -4.355568690197142];
    let rho = [0.0, 0.5f64.ln()];
    for dtype in [DType::F32, DType::F64] {
        let like = Tensor::<1>::zeros([1], (&dev(), dtype));
        let mean = tensor_like(&[0.3, -0.2, 0.3, -0.2, 0.3, -0.2], [3, 2], &like);
        let log_std = tensor_like(&rho, [2], &like);
        let targets = ActionTargets::new(&actions, 2, true).expect("shapes");
        let got = to_f64_vec(targets.log_prob(mean, log_std));
        let tol = if dtype == DType::F64 { 1e-12 } else { 2e-6 };
        for i in 0..3 {
            assert!(
                (got[i] - want[i]).abs() < tol,
                "{dtype:?} row {i}: {} vs {}",
                got[i],
                want[i]
            );
            let f64_head = head::log_prob(&actions[2 * i..2 * i + 2], &[0.3, -0.2], &rho, true);
            assert!((got[i] - f64_head).abs() < tol);
        }
    }
    // Unsquashed head: a plain Gaussian.
    let like = Tensor::<1>::zeros([1], &dev());
    let t = ActionTargets::new(&[1.0], 1, false).expect("shapes");
    let got = to_f64_vec(t.log_prob(
        tensor_like(&[0.0], [1, 1], &like),
        tensor_like(&[0.0], [1], &like),
    ));
    assert!((got[0] - head::log_prob(&[1.0], &[0.0], &[0.0], false)).abs() < 1e-6);
    assert!(matches!(
        ActionTargets::new(&[1.0, 2.0, 3.0], 2, true),
        Err(NetError::Shape { .. })
    ));
}

#[test]
fn stepped_inference_reproduces_the_pathwise_computation() {
    let policy = RecurrentPolicyConfig::new(GruEncoderConfig::new(2, 1))
        .with_seed(7)
        .init(&dev());
    let (b, slots) = (3, 8);
    let paths = random_paths(4, b, slots, 2, 1);
    let t = slots - 1;
    let path_means = to_f64_vec(policy.pathwise_means(&paths)); // [B, T, 1]
    let path_ll = to_f64_vec(
        policy
            .pathwise_step_log_likelihoods(&paths)
            .expect("shapes"),
    );
    let total = to_f64_vec(policy.sequence_log_likelihood(&paths).expect("shapes"));
    let rho = SmcPolicy::log_std(&policy);
    let cd = SmcPolicy::carry_dim(&policy);
    let mut carries = vec![0.0f32; b * cd];
    let mut sums = vec![0.0; b];
    for k in 0..t {
        let obs = &paths.observations[k * b * 2..(k + 1) * b * 2];
        let mut next = vec![0.0f32; b * cd];
        let mut means = vec![0.0; b];
        let prev = &paths.actions[k * b..(k + 1) * b];
        SmcPolicy::forward(&policy, b, &carries, obs, prev, None, &mut next, &mut means);
        carries = next;
        for row in 0..b {
            let a = paths.actions[(k + 1) * b + row];
            let ll = head::log_prob(&[a], &[means[row]], &rho, true);
            sums[row] += ll;
            assert!(
                (means[row] - path_means[row * t + k]).abs() < 1e-5,
                "mean k={k} row={row}"
            );
            assert!(
                (ll - path_ll[row * t + k]).abs() < 1e-5,
                "ll k={k} row={row}"
            );
        }
    }
    for row in 0..b {
        assert!(
            (sums[row] - total[row]).abs() < 1e-4 * t as f64,
            "sum row={row}"
        );
    }
}

/// Casts every parameter to f64 on `device`, as a leaf that requires gradients.
struct ToF64(Device);

impl ModuleMapper for ToF64 {
    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        let device = self.0.clone();
        param.map(move |t| {
            let data = t.into_data().convert::<f64>();
            let t = Tensor::from_data(data, (&device, DType::F64));
            if device.is_autodiff() {
                t.require_grad()
            } else {
                t
            }
        })
    }
}

/// Adds `delta` to entry `idx` of the `target`-th float parameter (in visiting order).
struct Perturb {
    target: usize,
    idx: usize,
    delta: f64,
    seen: usize,
}

impl ModuleMapper for Perturb {
    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        let here = self.seen;
        self.seen += 1;
        if here != self.target {
            return param;
        }
        let (idx, delta) = (self.idx, self.delta);
        param.map(move |t| {
            let (shape, device, dtype) = (t.dims(), t.device(), t.dtype());
            let mut v = to_f64_vec(t);
            v[idx] += delta;
            Tensor::from_data(TensorData::new(v, shape), (&device, dtype))
        })
    }
}

/// The gradient of every float parameter (in visiting order), flattened.
struct CollectGrads<'a> {
    grads: &'a burn::tensor::Gradients,
    out: Vec<Vec<f64>>,
}

impl burn::module::ModuleVisitor for CollectGrads<'_> {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        let g = param
            .val()
            .grad(self.grads)
            .expect("every parameter gets a gradient");
        self.out.push(to_f64_vec(g));
    }
}

/// Checks autodiff gradients of `loss` against central differences for every parameter
/// tensor of `plain` (a policy on the plain device): the entry with the largest gradient
/// (so a zero gradient cannot pass vacuously) and one pseudo-random entry. Parameters and
/// inputs are f64: with h = 1e-5 the truncation error is O(h²) and the rounding error
/// O(1e-16/h), far below the 1e-6 relative tolerance. The tensors listed in `zero` must
/// have an exactly vanishing gradient (and the differences must agree).
fn check_gradients<P: train::Fit>(plain: P, batch: &P::Batch, zero: &[usize]) {
    let ad = dev().autodiff();
    let policy = plain.clone().map(&mut ToF64(ad));
    let f64_plain = plain.map(&mut ToF64(dev()));
    let loss = policy.loss(batch).expect("shapes");
    assert_eq!(loss.dtype(), DType::F64);
    let grads = loss.backward();
    let mut collect = CollectGrads {
        grads: &grads,
        out: Vec::new(),
    };
    policy.visit(&mut collect);
    let h = 1e-5;
    let eval = |target, idx, delta| {
        let p = f64_plain.clone().map(&mut Perturb {
            target,
            idx,
            delta,
            seen: 0,
        });
        to_f64_vec(p.loss(batch).expect("shapes"))[0]
    };
    let mut rng = envs::stream(17, &[3]);
    for (target, g) in collect.out.iter().enumerate() {
        let largest = (0..g.len())
            .max_by(|&i, &j| g[i].abs().total_cmp(&g[j].abs()))
            .expect("non-empty parameter");
        if zero.contains(&target) {
            assert!(
                g[largest].abs() < 1e-12,
                "parameter {target}: gradient should vanish"
            );
        } else {
            assert!(
                g[largest].abs() > 1e-7,
                "parameter {target}: gradient vanishes"
            );
        }
        for idx in [largest, rng.random_range(0..g.len())] {
            let fd = (eval(target, idx, h) - eval(target, idx, -h)) / (2.0 * h);
            let err = (fd - g[idx]).abs();
            assert!(
                err <= 1e-6 * fd.abs().max(g[idx].abs()) + 1e-9,
                "parameter {target}[{idx}]: autodiff {} vs fd {fd}",
                g[idx]
            );
        }
    }
}

#[test]
fn sequence_log_likelihood_gradient_matches_finite_differences() {
    let paths = random_paths(8, 3, 6, 2, 1);
    for (layout, uses_action) in crate::nets::blocks::ENCODER_INPUTS {
        let enc = GruEncoderConfig::new(2, 1)
            .with_layout(layout)
            .with_uses_action(uses_action);
        let plain = RecurrentPolicyConfig::new(enc)
            .with_seed(21)
            .with_init_std(0.7)
            .init(&dev());
        check_gradients(plain, &paths, &[]);
    }
}

#[test]
fn belief_log_likelihood_gradients_match_finite_differences() {
    let beliefs = random_beliefs(13, 4, 5, 2);
    let mut rng = envs::stream(14, &[1]);
    let pairs =
        BeliefPairs::from_beliefs(&beliefs, &uniform(&mut rng, 4, -0.9, 0.9), 1).expect("shapes");
    let task = Task::from_name("pendulum").expect("pendulum exists");
    let cfg = AttentionPolicyConfig::for_task(&task)
        .with_seed(6)
        .with_init_std(0.8);
    // Tensor 3 is the key bias: it shifts every score of a query by the same q·b_k, which
    // the softmax cancels, so its gradient is exactly zero.
    check_gradients(cfg.init(&task, &dev()), &pairs, &[3]);
    let linear = LinearPolicyConfig::new(2, 1).with_seed(7).init(&dev());
    check_gradients(linear, &pairs, &[]);
}

#[test]
fn one_adam_step_lowers_the_loss() {
    let ad = dev().autodiff();
    let policy = RecurrentPolicyConfig::new(GruEncoderConfig::new(2, 1))
        .with_seed(2)
        .init(&ad);
    let paths = random_paths(5, 4, 6, 2, 1);
    let mut trainer = Trainer::new(policy, &TrainerConfig::new().with_learning_rate(1e-3));
    let before = trainer.step(&paths).expect("shapes");
    let after = to_f64_vec(trainer.inference().loss(&paths).expect("shapes"))[0];
    assert!(after < before, "loss {before} → {after}");
    assert_eq!(trainer.steps(), 1);
    // The inference copy has no autodiff and keeps the trained parameters.
    let inf = trainer.inference();
    assert!(!inf.log_std.val().is_autodiff());
    assert_eq!(
        to_f64_vec(inf.log_std.val()),
        to_f64_vec(trainer.policy().log_std.val())
    );
}

/// Beliefs with random particles and log-weights.
fn random_beliefs(seed: u64, count: usize, m: usize, d: usize) -> Beliefs {
    let mut beliefs = Beliefs::new(count, m, d);
    let mut rng = envs::stream(seed, &[5]);
    for b in beliefs.iter_mut() {
        for p in b.particles.iter_mut() {
            *p = rng.random_range(-2.0..2.0);
        }
        for lw in b.log_weights.iter_mut() {
            *lw = rng.random_range(-3.0..0.5);
        }
    }
    beliefs
}

#[test]
fn belief_policies_agree_between_inference_and_training() {
    let task = Task::from_name("pendulum").expect("pendulum exists");
    let policy = AttentionPolicyConfig::for_task(&task)
        .with_seed(9)
        .init(&task, &dev());
    let beliefs = random_beliefs(3, 5, 6, 2);
    let mut means = vec![0.0; 5];
    SmcPolicy::forward(
        &policy,
        5,
        &[],
        &[],
        &[],
        Some(&beliefs),
        &mut [],
        &mut means,
    );
    let mut rng = envs::stream(4, &[6]);
    let actions = uniform(&mut rng, 5, -0.9, 0.9);
    let pairs = BeliefPairs::from_beliefs(&beliefs, &actions, 1).expect("shapes");
    let ll = to_f64_vec(policy.log_likelihood(&pairs).expect("shapes"));
    let rho = SmcPolicy::log_std(&policy);
    for i in 0..5 {
        let want = head::log_prob(&actions[i..i + 1], &means[i..i + 1], &rho, true);
        assert!((ll[i] - want).abs() < 1e-5);
    }
    let sub = pairs.subset(&[4, 1]);
    let ll_sub = to_f64_vec(policy.log_likelihood(&sub).expect("shapes"));
    assert!((ll_sub[0] - ll[4]).abs() < 1e-6 && (ll_sub[1] - ll[1]).abs() < 1e-6);
}

#[test]
fn linear_policy_is_affine_in_the_belief_mean() {
    let mut policy = LinearPolicyConfig::new(2, 1)
        .with_zero_init(true)
        .init(&dev());
    let beliefs = random_beliefs(7, 4, 5, 2);
    // W = (0.5, −1.5), b = 0.25.
    policy.linear.weight = Param::from_data(TensorData::new(vec![0.5f32, -1.5], [2, 1]), &dev());
    policy.linear.bias = Some(Param::from_data(
        TensorData::new(vec![0.25f32], [1]),
        &dev(),
    ));
    let mut means = vec![0.0; 4];
    SmcPolicy::forward(
        &policy,
        4,
        &[],
        &[],
        &[],
        Some(&beliefs),
        &mut [],
        &mut means,
    );
    for (i, b) in beliefs.iter().enumerate() {
        let mut xbar = [0.0; 2];
        b.mean(&mut xbar);
        let want = 0.5 * xbar[0] - 1.5 * xbar[1] + 0.25;
        assert!((means[i] - want).abs() < 1e-5, "{} vs {want}", means[i]);
    }
    assert!(!SmcPolicy::squashed(&policy));
    // Zero policy: a ~ N(0, 1).
    let zero = LinearPolicyConfig::new(2, 1)
        .with_zero_init(true)
        .init(&dev());
    let pairs = BeliefPairs::from_beliefs(&beliefs, &[0.3, -1.0, 2.0, 0.0], 1).expect("shapes");
    let ll = to_f64_vec(zero.log_likelihood(&pairs).expect("shapes"));
    for (i, a) in [0.3, -1.0, 2.0, 0.0].iter().enumerate() {
        assert!((ll[i] - head::log_prob(&[*a], &[0.0], &[0.0], false)).abs() < 1e-6);
    }
}

#[test]
fn data_constructors_check_shapes() {
    assert!(matches!(
        Paths::new(2, 3, 2, 1, vec![0.0; 11], vec![0.0; 6]),
        Err(NetError::Shape { .. })
    ));
    assert!(matches!(
        Paths::new(2, 1, 2, 1, vec![0.0; 4], vec![0.0; 2]),
        Err(NetError::Empty(_))
    ));
    let p = random_paths(1, 3, 4, 2, 1);
    let s = p.subset(&[2, 0]);
    assert_eq!(s.count, 2);
    assert_eq!(&s.observations[0..2], &p.observations[4..6]);
    assert_eq!(&s.observations[2..4], &p.observations[0..2]);
    let beliefs = random_beliefs(1, 2, 3, 2);
    assert!(BeliefPairs::from_beliefs(&beliefs, &[0.0; 3], 1).is_err());
}

#[test]
fn fast_activations_match_their_definitions() {
    let xs: Vec<f64> = (-80..=80).map(|i| i as f64 * 0.1).collect();
    let like = Tensor::<1>::zeros([1], (&dev(), DType::F64));
    let x = tensor_like(&xs, [xs.len()], &like);
    let gelu = to_f64_vec(blocks::gelu_tanh(x.clone()));
    let tanh = to_f64_vec(blocks::tanh_via_sigmoid(x));
    let c = (2.0 / std::f64::consts::PI).sqrt();
    for (i, &v) in xs.iter().enumerate() {
        let want = 0.5 * v * (1.0 + (c * (v + 0.044715 * v * v * v)).tanh());
        assert!((gelu[i] - want).abs() < 1e-12, "gelu({v})");
        assert!((tanh[i] - v.tanh()).abs() < 1e-12, "tanh({v})");
    }
}

#[test]
fn split_batches_give_the_same_means() {
    // 200 rows ≥ split_rows: evaluated as two halves; compare with row blocks of 50
    // evaluated separately below the threshold.
    let rows = 200;
    let mut policy = RecurrentPolicyConfig::new(GruEncoderConfig::new(2, 1))
        .with_seed(1)
        .init(&dev());
    assert_eq!(policy.split_rows, policies::NO_SPLIT);
    policy.split_rows = 100;
    let mut rng = envs::stream(9, &[1]);
    let carries: Vec<f32> = uniform(&mut rng, rows * 256, -0.5, 0.5)
        .iter()
        .map(|&v| v as f32)
        .collect();
    let obs = uniform(&mut rng, rows * 2, -1.0, 1.0);
    let (mut nc, mut means) = (vec![0.0f32; rows * 256], vec![0.0; rows]);
    let prev = vec![0.0; rows];
    SmcPolicy::forward(
        &policy, rows, &carries, &obs, &prev, None, &mut nc, &mut means,
    );
    for r0 in (0..rows).step_by(50) {
        let (mut nc1, mut m1) = (vec![0.0f32; 50 * 256], vec![0.0; 50]);
        let c = &carries[r0 * 256..(r0 + 50) * 256];
        SmcPolicy::forward(
            &policy,
            50,
            c,
            &obs[r0 * 2..(r0 + 50) * 2],
            &prev[r0..r0 + 50],
            None,
            &mut nc1,
            &mut m1,
        );
        assert!(max_abs_diff(&m1, &means[r0..r0 + 50]) < 1e-6);
        let d = nc1
            .iter()
            .zip(&nc[r0 * 256..(r0 + 50) * 256])
            .map(|(a, b)| (a - b).abs())
            .fold(0.0f32, f32::max);
        assert!(d < 1e-6);
    }
    let task = Task::from_name("pendulum").expect("pendulum exists");
    let att = AttentionPolicyConfig::for_task(&task)
        .with_seed(2)
        .init(&task, &dev());
    let beliefs = random_beliefs(2, 130, 4, 2);
    let mut all = vec![0.0; 130];
    SmcPolicy::forward(&att, 130, &[], &[], &[], Some(&beliefs), &mut [], &mut all);
    let first = beliefs.gather(&(0..10).collect::<Vec<_>>());
    let mut part = vec![0.0; 10];
    SmcPolicy::forward(&att, 10, &[], &[], &[], Some(&first), &mut [], &mut part);
    assert!(max_abs_diff(&part, &all[..10]) < 1e-6);
}

#[test]
fn minibatches_are_a_partial_permutation() {
    let mut rng = envs::stream(3, &[7]);
    let batches = train::minibatches(37, 8, &mut rng);
    assert_eq!(batches.len(), 4);
    let mut seen: Vec<usize> = batches.iter().flatten().copied().collect();
    assert!(batches.iter().all(|b| b.len() == 8));
    seen.sort_unstable();
    seen.dedup();
    assert_eq!(seen.len(), 32);
    assert!(seen.iter().all(|&i| i < 37));
    // A pure function of the stream.
    assert_eq!(
        batches,
        train::minibatches(37, 8, &mut envs::stream(3, &[7]))
    );
}

#[test]
fn belief_policies_train_and_plain_policies_refuse() {
    let ad = dev().autodiff();
    let beliefs = random_beliefs(11, 24, 8, 2);
    let mut rng = envs::stream(12, &[1]);
    let actions = uniform(&mut rng, 24, -0.8, 0.8);
    let pairs = BeliefPairs::from_beliefs(&beliefs, &actions, 1).expect("shapes");
    let task = Task::from_name("pendulum").expect("pendulum exists");
    let att = AttentionPolicyConfig::for_task(&task)
        .with_seed(3)
        .init(&task, &ad);
    let mut trainer = Trainer::new(att, &TrainerConfig::new().with_learning_rate(1e-3));
    let before = trainer.step(&pairs).expect("trainable");
    let after = to_f64_vec(trainer.inference().loss(&pairs).expect("shapes"))[0];
    assert!(after < before, "attention: {before} → {after}");
    // Beliefs of another state dimension than the task's are refused, not misread.
    let wrong = BeliefPairs::from_beliefs(&random_beliefs(11, 24, 8, 3), &actions, 1).unwrap();
    assert!(matches!(trainer.step(&wrong), Err(NetError::Shape { .. })));
    let lin = LinearPolicyConfig::new(2, 1).with_seed(4).init(&ad);
    let mut trainer = Trainer::new(lin, &TrainerConfig::new().with_learning_rate(1e-2));
    let losses = trainer
        .epoch(&pairs, 8, &mut envs::stream(1, &[2]))
        .expect("trainable");
    assert_eq!((losses.len(), trainer.steps()), (3, 3));
    let after = to_f64_vec(trainer.inference().loss(&pairs).expect("shapes"))[0];
    let start = to_f64_vec(
        LinearPolicyConfig::new(2, 1)
            .with_seed(4)
            .init(&dev())
            .loss(&pairs)
            .expect("shapes"),
    )[0];
    assert!(after < start, "linear: {start} → {after}");
    // A policy on a plain device cannot be trained.
    let plain = LinearPolicyConfig::new(2, 1).init(&dev());
    let mut trainer = Trainer::new(plain, &TrainerConfig::new());
    assert_eq!(trainer.step(&pairs), Err(NetError::NotTrainable));
}

#[test]
fn appendix_layout_steps_match_the_pathwise_computation() {
    let policy = RecurrentPolicyConfig::new(
        GruEncoderConfig::new(2, 1).with_layout(EncoderLayout::Appendix),
    )
    .with_seed(5)
    .init(&dev());
    assert_eq!(policy.encoder.output_dim(), 128);
    let (b, slots) = (2, 6);
    let paths = random_paths(6, b, slots, 2, 1);
    let t = slots - 1;
    let path_means = to_f64_vec(policy.pathwise_means(&paths));
    let mut carries = vec![0.0f32; b * 256];
    for k in 0..t {
        let obs = &paths.observations[k * b * 2..(k + 1) * b * 2];
        let prev = &paths.actions[k * b..(k + 1) * b];
        let (mut next, mut means) = (vec![0.0f32; b * 256], vec![0.0; b]);
        // Through the SmcPolicy interface the nested SMC and the evaluator use, which
        // passes the previous actions on.
        crate::SmcPolicy::forward(&policy, b, &carries, obs, prev, None, &mut next, &mut means);
        carries = next;
        for row in 0..b {
            assert!(
                (means[row] - path_means[row * t + k]).abs() < 1e-5,
                "k={k} row={row}"
            );
        }
    }
}

#[test]
fn layer_norm_is_the_flax_one() {
    // (x − mean) / sqrt(var + 1e-6) with the biased variance; small-variance rows make
    // the 1e-6 visible.
    let ln = init::layer_norm(4, &dev());
    for row in [[0.3, -1.2, 2.0, 0.7], [1e-3, 2e-3, -1e-3, 0.0]] {
        let like = Tensor::<1>::zeros([1], &dev());
        let got = to_f64_vec(ln.forward(tensor_like(&row, [1, 4], &like)));
        let mean = row.iter().sum::<f64>() / 4.0;
        let var = row.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / 4.0;
        for i in 0..4 {
            let want = (row[i] - mean) / (var + 1e-6).sqrt();
            assert!(
                (got[i] - want).abs() < 1e-5 * want.abs().max(1.0),
                "{row:?}[{i}]: {} vs {want}",
                got[i]
            );
        }
    }
}

#[test]
fn policies_run_through_the_evaluator() {
    use envs::rollout::{EvalConfig, evaluate};
    let config = EvalConfig {
        rollouts: 6,
        particles: 8,
        ..EvalConfig::default()
    };
    let pendulum = Task::from_name("pendulum").expect("pendulum exists");
    let rec = RecurrentPolicyConfig::for_task(&pendulum)
        .with_seed(1)
        .init(&dev());
    let att = AttentionPolicyConfig::for_task(&pendulum)
        .with_seed(1)
        .init(&pendulum, &dev());
    let linear2d = Task::from_name("linear-2d").expect("linear-2d exists");
    let lin = LinearPolicyConfig::new(
        envs::Pomdp::state_dim(&linear2d),
        envs::Pomdp::action_dim(&linear2d),
    )
    .init(&dev());
    let run = |task: &Task, p: &dyn Fn(u64) -> f64| {
        let (a, b) = (p(3), p(3));
        assert!(a.is_finite(), "{}: {a}", envs::Pomdp::name(task));
        assert_eq!(a, b, "evaluation is a pure function of the seed");
    };
    run(&pendulum, &|s| {
        evaluate(&pendulum, &crate::Evaluated(&rec), &config, s, 0)
            .expect("valid config")
            .average_return
    });
    run(&pendulum, &|s| {
        evaluate(&pendulum, &crate::Evaluated(&att), &config, s, 0)
            .expect("valid config")
            .average_return
    });
    run(&linear2d, &|s| {
        evaluate(&linear2d, &crate::Evaluated(&lin), &config, s, 0)
            .expect("valid config")
            .average_return
    });
}

#[test]
fn adam_uses_the_papers_epsilon() {
    // Zero linear policy, ρ = 0, every action 3e-6: the loss −mean log N(a; b, 1) has
    // ∂/∂b = −3e-6. Adam's first step is lr·g/(|g| + ε) per entry: 0.99668·lr with the
    // paper's ε = 1e-8, but only 0.23·lr with burn's default ε = 1e-5.
    let ad = dev().autodiff();
    let policy = LinearPolicyConfig::new(2, 1).with_zero_init(true).init(&ad);
    let beliefs = random_beliefs(1, 8, 4, 2);
    let pairs = BeliefPairs::from_beliefs(&beliefs, &[3e-6; 8], 1).expect("shapes");
    let lr = 1e-3;
    let mut trainer = Trainer::new(policy, &TrainerConfig::new().with_learning_rate(lr));
    trainer.step(&pairs).expect("trainable");
    let bias = to_f64_vec(trainer.inference().linear.bias.expect("bias").val())[0];
    let want = lr * 3e-6 / (3e-6 + 1e-8);
    assert!((bias - want).abs() < 2e-3 * want, "b = {bias}, want {want}");
}

#[test]
fn empty_batches_are_a_no_op() {
    let rec = RecurrentPolicyConfig::new(GruEncoderConfig::new(2, 1)).init(&dev());
    SmcPolicy::forward(&rec, 0, &[], &[], &[], None, &mut [], &mut []);
    let lin = LinearPolicyConfig::new(2, 1).init(&dev());
    SmcPolicy::forward(&lin, 0, &[], &[], &[], None, &mut [], &mut []);
}

/// Three Adam steps on a minibatch cut into data-parallel shards equal three whole-batch
/// steps (f32 rounding): the recurrent policy's parameters and losses on paths, the
/// attention policy's losses on pairs. Uneven shards (5 paths in 2 and 3 parts) are weighted
/// by size.
#[test]
fn sharded_adam_steps_equal_whole_batch_steps() {
    let ad = dev().autodiff();
    let close = |a: &[f64], b: &[f64], what: &str| {
        assert_eq!(a.len(), b.len());
        let worst = a
            .iter()
            .zip(b)
            .map(|(x, y)| (x - y).abs() / (1.0 + y.abs()))
            .fold(0.0, f64::max);
        assert!(worst < 1e-5, "{what}: {worst}");
    };
    let paths = random_paths(5, 4, 6, 2, 1);
    let beliefs = random_beliefs(11, 12, 8, 2);
    let actions = uniform(&mut envs::stream(12, &[1]), 12, -0.8, 0.8);
    let pairs = BeliefPairs::from_beliefs(&beliefs, &actions, 1).expect("shapes");
    let task = Task::from_name("pendulum").expect("pendulum exists");
    for k in [2usize, 3] {
        let run = |shards: usize| {
            let policy = RecurrentPolicyConfig::new(GruEncoderConfig::new(2, 1))
                .with_seed(2)
                .init(&ad);
            let mut t = Trainer::new(policy, &TrainerConfig::new().with_learning_rate(1e-3));
            let (ranges, weights) = train::shard_rows(paths.count, shards);
            let parts: Vec<Paths> = ranges
                .into_iter()
                .map(|r| paths.subset(&r.collect::<Vec<_>>()))
                .collect();
            let losses: Vec<f64> = (0..3)
                .map(|_| t.step_shards(&parts, &weights).expect("trainable"))
                .collect();
            (losses, data::parameter_values(t.policy()))
        };
        let (whole, split) = (run(1), run(k));
        close(&whole.0, &split.0, "recurrent losses");
        close(&whole.1, &split.1, "recurrent parameters");

        let run = |shards: usize| {
            let att = AttentionPolicyConfig::for_task(&task)
                .with_seed(3)
                .init(&task, &ad);
            let mut t = Trainer::new(att, &TrainerConfig::new().with_learning_rate(1e-3));
            let (ranges, weights) = train::shard_rows(pairs.count, shards);
            let parts: Vec<BeliefPairs> = ranges
                .into_iter()
                .map(|r| pairs.subset(&r.collect::<Vec<_>>()))
                .collect();
            let mut losses: Vec<f64> = (0..3)
                .map(|_| t.step_shards(&parts, &weights).expect("trainable"))
                .collect();
            losses.push(to_f64_vec(t.inference().loss(&pairs).expect("shapes"))[0]);
            losses
        };
        // The attention policy is compared by its losses, not its parameters: the key
        // projection's bias has an exactly zero gradient (softmax is shift-invariant), so
        // Adam turns float noise there into steps of size lr in either run.
        close(&run(1), &run(k), "attention losses");
    }
}

/// Pairs on random beliefs whose actions are `g(W x̄ + b + σ ε)` (`g` = tanh when
/// `squashed`), `W = [0.7, −1.3]`, `b = 0.25`; returns the pairs and the belief means.
fn linear_pairs(count: usize, sigma: f64, squashed: bool) -> (BeliefPairs, Vec<f64>) {
    let beliefs = random_beliefs(21, count, 8, 2);
    let pairs = BeliefPairs::from_beliefs(&beliefs, &vec![0.0; count], 1).expect("shapes");
    let xbar = data::guarded_means(&pairs.particles, &pairs.weights, 8, 2);
    let mut rng = envs::stream(22, &[1]);
    let actions: Vec<f64> = (0..count)
        .map(|r| {
            let eps: f64 = rng.sample(rand_distr::StandardNormal);
            let u = 0.7 * xbar[2 * r] - 1.3 * xbar[2 * r + 1] + 0.25 + sigma * eps;
            if squashed { u.tanh() } else { u }
        })
        .collect();
    (BeliefPairs { actions, ..pairs }, xbar)
}

/// The gradient of the loss of `policy` (f64 leaves) on `pairs`, every parameter.
fn loss_gradient<P: train::Fit>(policy: &P, pairs: &P::Batch) -> Vec<f64> {
    let grads = policy.loss(pairs).expect("shapes").backward();
    let mut collect = CollectGrads {
        grads: &grads,
        out: Vec::new(),
    };
    policy.visit(&mut collect);
    collect.out.concat()
}

#[test]
fn least_squares_fit_is_the_exact_maximiser_of_the_pair_likelihood() {
    let ad = dev().autodiff();
    let start = LinearPolicyConfig::new(2, 1)
        .with_seed(4)
        .init(&ad)
        .map(&mut ToF64(ad.clone()));
    let (pairs, _) = linear_pairs(400, 0.4, false);
    let fitted = start.least_squares(&pairs, true).expect("shapes");
    // Stationary: the loss gradient vanishes in every parameter (f64 leaves).
    let g = loss_gradient(&fitted, &pairs);
    assert_eq!(g.len(), 4, "W (2), b, ρ");
    assert!(g.iter().all(|v| v.abs() < 1e-9), "gradient {g:?}");
    // The generating values, within their sampling error (n = 400).
    let w = to_f64_vec(fitted.linear.weight.val());
    let b = to_f64_vec(fitted.linear.bias.as_ref().unwrap().val())[0];
    let sigma = to_f64_vec(fitted.log_std.val())[0].exp();
    assert!(
        (w[0] - 0.7).abs() < 0.1 && (w[1] + 1.3).abs() < 0.1,
        "W {w:?}"
    );
    assert!(
        (b - 0.25).abs() < 0.1 && (sigma - 0.4).abs() < 0.05,
        "b {b}, σ {sigma}"
    );
    // No better point: Adam from the start ends above it.
    let mut trainer = Trainer::new(
        start.clone(),
        &TrainerConfig::new().with_learning_rate(1e-2),
    );
    for _ in 0..300 {
        trainer.step(&pairs).expect("trainable");
    }
    let adam = trainer.loss(&pairs).unwrap();
    let exact = to_f64_vec(fitted.loss(&pairs).unwrap())[0];
    assert!(exact <= adam, "least squares {exact} vs Adam {adam}");
    // Ids are kept; without ρ the mean is the same and ρ stays.
    assert_eq!(fitted.linear.weight.id, start.linear.weight.id);
    assert_eq!(fitted.log_std.id, start.log_std.id);
    let mean_only = start.least_squares(&pairs, false).expect("shapes");
    assert_eq!(to_f64_vec(mean_only.linear.weight.val()), w);
    assert_eq!(
        to_f64_vec(mean_only.log_std.val()),
        to_f64_vec(start.log_std.val())
    );
    // Through the trainer: the loss before the fit is returned, the policy replaced.
    let mut trainer = Trainer::new(start.clone(), &TrainerConfig::new());
    let before = trainer.fit_closed_form(&pairs, true).unwrap().unwrap();
    assert_eq!(before, to_f64_vec(start.loss(&pairs).unwrap())[0]);
    assert_eq!(trainer.loss(&pairs).unwrap(), exact);
    // The recurrent policy has no closed form: nothing changes.
    let rec = RecurrentPolicyConfig::new(GruEncoderConfig::new(2, 1)).init(&ad);
    let paths = random_paths(5, 4, 6, 2, 1);
    assert_eq!(
        Trainer::new(rec, &TrainerConfig::new()).fit_closed_form(&paths, true),
        Ok(None)
    );
}

#[test]
fn least_squares_fit_inverts_the_squashing_exactly() {
    let ad = dev().autodiff();
    let start = LinearPolicyConfig::new(2, 1)
        .with_squashed(true)
        .init(&ad)
        .map(&mut ToF64(ad.clone()));
    // Noise-free squashed actions: the fit recovers W and b, and σ hits its floor.
    let (pairs, _) = linear_pairs(50, 0.0, true);
    let fitted = start.least_squares(&pairs, true).expect("shapes");
    let w = to_f64_vec(fitted.linear.weight.val());
    let b = to_f64_vec(fitted.linear.bias.as_ref().unwrap().val())[0];
    assert!(
        max_abs_diff(&w, &[0.7, -1.3]) < 1e-9 && (b - 0.25).abs() < 1e-9,
        "W {w:?}, b {b}, dtype {:?}",
        fitted.linear.weight.val().dtype()
    );
    let rho = to_f64_vec(fitted.log_std.val())[0];
    assert!(
        (rho - 0.5 * MIN_FITTED_VARIANCE.ln()).abs() < 1e-12,
        "ρ {rho}"
    );
    // Collinear belief means (one belief repeated): the minimum-norm solution, finite.
    let one = BeliefPairs::from_beliefs(&random_beliefs(3, 1, 8, 2), &[0.3], 1).unwrap();
    let repeated = one.subset(&[0; 10]);
    let fitted = start.least_squares(&repeated, true).expect("shapes");
    let means = to_f64_vec(fitted.means(&repeated.particles, &repeated.weights, 8));
    assert!(
        means.iter().all(|m| (m - 0.3f64.atanh()).abs() < 1e-9),
        "{means:?}"
    );
    // Wrong shapes are refused.
    let wrong = BeliefPairs::from_beliefs(&random_beliefs(3, 4, 8, 3), &[0.1; 4], 1).unwrap();
    assert!(matches!(
        start.least_squares(&wrong, true),
        Err(NetError::Shape { .. })
    ));
}

/// Replaces every float parameter by uniform values in (−0.5, 0.5) (nonzero biases).
struct Randomise(envs::Rng);

impl ModuleMapper for Randomise {
    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        let rng = &mut self.0;
        param.map(|t| {
            let (shape, device) = (t.dims(), t.device());
            let n = shape.iter().product();
            let v: Vec<f32> = uniform(rng, n, -0.5, 0.5)
                .into_iter()
                .map(|x| x as f32)
                .collect();
            Tensor::from_data(TensorData::new(v, shape), &device)
        })
    }
}

#[test]
fn the_kernel_speed_probe_measures_a_positive_rate() {
    // Not a speed target: the probe runs at least one product and reports a finite,
    // positive GFLOP/s (a 256-wide layer on 256 rows is 33.6 MFLOP per call).
    let g = crate::nets::frozen::kernel_gflops(0.0);
    assert!(g.is_finite() && g > 0.0, "{g}");
}

#[test]
fn frozen_mlp_matches_the_module_forward() {
    for (k, activation) in [
        Activation::Relu,
        Activation::Gelu,
        Activation::Tanh,
        Activation::Identity,
    ]
    .into_iter()
    .enumerate()
    {
        let mlp = MlpConfig::new(7, vec![64, 48], 3)
            .with_activation(activation)
            .init(&dev())
            .map(&mut Randomise(envs::stream(k as u64, &[5])));
        let frozen = FrozenMlp::new(&mlp);
        assert_eq!((frozen.d_input(), frozen.d_output()), (7, 3));
        for n in [1usize, 5, 300] {
            let x: Vec<f32> = uniform(&mut envs::stream(n as u64, &[6]), n * 7, -2.0, 2.0)
                .into_iter()
                .map(|v| v as f32)
                .collect();
            let expected = to_f64_vec(mlp.forward(Tensor::<2>::from_data(
                TensorData::new(x.clone(), [n, 7]),
                &dev(),
            )));
            let got: Vec<f64> = frozen.forward(&x, n).iter().map(|&v| v as f64).collect();
            let scale = expected.iter().fold(1.0f64, |m, v| m.max(v.abs()));
            let diff = max_abs_diff(&got, &expected);
            assert!(
                diff < 1e-5 * scale,
                "{activation:?}, n = {n}: max difference {diff} (scale {scale})"
            );
        }
        assert!(frozen.forward(&[], 0).is_empty());
    }
    // No hidden layer (a single Dense), over several row blocks.
    let mlp = MlpConfig::new(4, vec![], 2)
        .init(&dev())
        .map(&mut Randomise(envs::stream(9, &[5])));
    let n = 2 * frozen::ROW_BLOCK + 3;
    let x: Vec<f32> = (0..n * 4).map(|i| (i % 17) as f32 * 0.1 - 0.8).collect();
    let expected = to_f64_vec(mlp.forward(Tensor::<2>::from_data(
        TensorData::new(x.clone(), [n, 4]),
        &dev(),
    )));
    let got: Vec<f64> = FrozenMlp::new(&mlp)
        .forward(&x, n)
        .iter()
        .map(|&v| v as f64)
        .collect();
    assert!(max_abs_diff(&got, &expected) < 1e-5);
}

#[test]
fn frozen_linear_without_bias_and_into_a_buffer() {
    let mut rng = envs::stream(3, &[7]);
    let layer =
        init::dense(&mut rng, 4, 5, false, &dev()).map(&mut Randomise(envs::stream(4, &[])));
    assert!(layer.bias.is_none());
    let frozen = FrozenLinear::new(&layer);
    let x: Vec<f32> = (0..12).map(|i| i as f32 * 0.25 - 1.0).collect();
    let expected = to_f64_vec(layer.forward(Tensor::<2>::from_data(
        TensorData::new(x.clone(), [3, 4]),
        &dev(),
    )));
    // A dirty buffer: forward_into overwrites it.
    let mut out = vec![f32::NAN; 15];
    frozen.forward_into(&x, 3, &mut out);
    let got: Vec<f64> = out.iter().map(|&v| v as f64).collect();
    assert!(max_abs_diff(&got, &expected) < 1e-6);
    // By hand: y_j = Σ_i x_i W_ij.
    let w = to_f64_vec(layer.weight.val());
    for r in 0..3 {
        for j in 0..5 {
            let y: f64 = (0..4).map(|i| x[r * 4 + i] as f64 * w[i * 5 + j]).sum();
            assert!((got[r * 5 + j] - y).abs() < 1e-5, "row {r} col {j}");
        }
    }
}

#[test]
#[should_panic(expected = "FrozenLinear: input length")]
fn frozen_linear_refuses_a_wrong_input_length() {
    let layer = init::dense(&mut envs::stream(0, &[]), 4, 5, true, &dev());
    FrozenLinear::new(&layer).forward(&[0.0; 7], 2);
}

#[test]
fn frozen_gru_encoder_matches_the_module_over_several_steps() {
    for (layout, uses_action) in crate::nets::blocks::ENCODER_INPUTS {
        let (dz, da) = (3, 2);
        let encoder = GruEncoderConfig::new(dz, da)
            .with_dense(vec![24])
            .with_d_embed(16)
            .with_recurrent(vec![12, 10])
            .with_d_output(8)
            .with_layout(layout)
            .with_uses_action(uses_action)
            .init(&dev())
            .map(&mut Randomise(envs::stream(21, &[])));
        let frozen = FrozenGruEncoder::new(&encoder);
        assert_eq!(frozen.output_dim(), encoder.output_dim());
        let n = frozen::ROW_BLOCK + 9;
        let mut rng = envs::stream(22, &[]);
        let like = Tensor::<2>::zeros([n, dz], &dev());
        let mut carry = encoder.zero_carry(n, &like);
        let mut frozen_carry = frozen.zero_carry(n);
        for step in 0..4 {
            let obs: Vec<f32> = uniform(&mut rng, n * dz, -2.0, 2.0)
                .into_iter()
                .map(|v| v as f32)
                .collect();
            let act: Vec<f32> = uniform(&mut rng, n * da, -1.0, 1.0)
                .into_iter()
                .map(|v| v as f32)
                .collect();
            let (c, e) = encoder.step(
                Tensor::from_data(TensorData::new(obs.clone(), [n, dz]), &dev()),
                Some(Tensor::from_data(
                    TensorData::new(act.clone(), [n, da]),
                    &dev(),
                )),
                &carry,
            );
            let (fc, fe) = frozen.step(&obs, Some(&act), &frozen_carry, n);
            // The actions change the output exactly when the encoder reads them.
            let (_, without) = frozen.step(&obs, None, &frozen_carry, n);
            assert_eq!(
                without == fe,
                !frozen.reads_actions(),
                "{layout:?} {uses_action:?}"
            );
            assert_eq!(frozen.reads_actions(), encoder.reads_actions());
            let f64s = |v: &[f32]| v.iter().map(|&x| x as f64).collect::<Vec<_>>();
            let diff = max_abs_diff(&f64s(&fe), &to_f64_vec(e));
            assert!(
                diff < 2e-5,
                "{layout:?} {uses_action:?} step {step}: output differs by {diff}"
            );
            for (l, (a, b)) in fc.iter().zip(&c).enumerate() {
                let diff = max_abs_diff(&f64s(a), &to_f64_vec(b.clone()));
                assert!(
                    diff < 2e-5,
                    "{layout:?} {uses_action:?} step {step} cell {l}: differs by {diff}"
                );
            }
            (carry, frozen_carry) = (c, fc);
        }
    }
}

#[test]
fn log_std_learning_rate_scale_moves_only_rho_faster() {
    let ad = dev().autodiff();
    let beliefs = random_beliefs(11, 24, 8, 2);
    let actions = uniform(&mut envs::stream(12, &[1]), 48, -0.8, 0.8);
    let pairs = BeliefPairs::from_beliefs(&beliefs, &actions, 2).expect("shapes");
    // One step with one rate and with ρ's rate ×10, whole and in shards (both step paths).
    let run = |scale: f64, shards: bool| {
        let lin = LinearPolicyConfig::new(2, 2).with_seed(4).init(&ad);
        let start = lin.clone();
        let config = TrainerConfig::new()
            .with_learning_rate(1e-3)
            .with_log_std_lr_scale(scale);
        let mut trainer = Trainer::new(lin, &config);
        {
            if shards {
                let halves = [
                    pairs.select(&(0..12).collect::<Vec<_>>()),
                    pairs.select(&(12..24).collect::<Vec<_>>()),
                ];
                trainer
                    .step_shards(&halves, &[0.5, 0.5])
                    .expect("trainable");
            } else {
                trainer.step(&pairs).expect("trainable");
            }
        }
        let p = trainer.into_policy();
        let rho_moved: Vec<f64> = to_f64_vec(p.log_std.val())
            .iter()
            .zip(to_f64_vec(start.log_std.val()))
            .map(|(a, b)| a - b)
            .collect();
        (
            rho_moved,
            to_f64_vec(p.linear.weight.val()),
            to_f64_vec(p.linear.bias.as_ref().unwrap().val()),
        )
    };
    for shards in [false, true] {
        let (rho_1, w_1, b_1) = run(1.0, shards);
        let (rho_10, w_10, b_10) = run(10.0, shards);
        assert_eq!(
            (w_1, b_1),
            (w_10, b_10),
            "W and b do not depend on ρ's rate"
        );
        for (a, b) in rho_10.iter().zip(&rho_1) {
            // Adam's first step moves a parameter by ≈ its learning rate (lr·g/(|g|+ε)),
            // and ρ's gradient is the same in both runs: ×10 for ρ alone.
            assert!(b.abs() > 0.9e-3, "ρ moved {b} with the base rate");
            assert!((a / b - 10.0).abs() < 1e-3, "ρ moved {a} vs {b}");
        }
    }
}

#[test]
fn the_recurrent_snapshot_matches_the_module_step_by_step() {
    // The paper's sizes (256-wide carry), both layouts, a batch over two row blocks and
    // split over two threads; the carries are fed back for several steps.
    for (layout, uses_action, split) in [
        (EncoderLayout::Reference, None, policies::NO_SPLIT),
        (EncoderLayout::Appendix, None, 100),
        (EncoderLayout::Reference, Some(true), 100),
        (EncoderLayout::Appendix, Some(false), policies::NO_SPLIT),
    ] {
        let (dz, da, rows) = (2, 2, frozen::ROW_BLOCK + 37);
        let mut enc = GruEncoderConfig::new(dz, da);
        enc.layout = layout;
        enc.uses_action = uses_action;
        let mut policy = RecurrentPolicyConfig::new(enc)
            .with_seed(4)
            .with_init_std(0.7)
            .init(&dev())
            .map(&mut Randomise(envs::stream(31, &[])));
        policy.split_rows = split;
        let snapshot = FrozenRecurrentPolicy::new(&policy);
        let cd = SmcPolicy::carry_dim(&policy);
        assert_eq!(SmcPolicy::carry_dim(&snapshot), cd);
        assert_eq!(SmcPolicy::action_dim(&snapshot), da);
        assert_eq!(SmcPolicy::log_std(&snapshot), SmcPolicy::log_std(&policy));
        assert_eq!(SmcPolicy::squashed(&snapshot), SmcPolicy::squashed(&policy));
        let mut rng = envs::stream(32, &[]);
        let (mut carry, mut frozen_carry) = (vec![0.0f32; rows * cd], vec![0.0f32; rows * cd]);
        for step in 0..5 {
            let obs = uniform(&mut rng, rows * dz, -3.0, 3.0);
            let prev = uniform(&mut rng, rows * da, -1.0, 1.0);
            let (mut nc, mut mu) = (vec![0.0f32; rows * cd], vec![0.0; rows * da]);
            SmcPolicy::forward(&policy, rows, &carry, &obs, &prev, None, &mut nc, &mut mu);
            let (mut fnc, mut fmu) = (vec![0.0f32; rows * cd], vec![0.0; rows * da]);
            SmcPolicy::forward(
                &snapshot,
                rows,
                &frozen_carry,
                &obs,
                &prev,
                None,
                &mut fnc,
                &mut fmu,
            );
            let scale = mu.iter().fold(1.0f64, |m, v| m.max(v.abs()));
            let diff = max_abs_diff(&fmu, &mu);
            assert!(
                diff < 1e-5 * scale,
                "{layout:?} {uses_action:?} step {step}: means differ by {diff} (scale {scale})"
            );
            let f64s = |v: &[f32]| v.iter().map(|&x| x as f64).collect::<Vec<_>>();
            let diff = max_abs_diff(&f64s(&fnc), &f64s(&nc));
            assert!(
                diff < 2e-5,
                "{layout:?} {uses_action:?} step {step}: carries differ by {diff}"
            );
            (carry, frozen_carry) = (nc, fnc);
        }
    }
}

#[test]
fn the_attention_snapshot_matches_the_module() {
    // Light-dark (d_s = 4, two actions) with 8 heads and pendulum (trigonometric features)
    // with 4; more beliefs than one row block, weighted particles, split over two threads.
    for (task, heads, split) in [("light-dark-2d", 8, policies::NO_SPLIT), ("pendulum", 4, 9)] {
        let task = Task::from_name(task).expect("task exists");
        let mut cfg = AttentionPolicyConfig::for_task(&task).with_seed(5);
        cfg.encoder.n_heads = heads;
        let mut policy = cfg
            .init(&task, &dev())
            .map(&mut Randomise(envs::stream(41, &[heads as u64])));
        policy.split_rows = split;
        let snapshot = FrozenAttentionPolicy::new(&policy);
        assert_eq!(
            SmcPolicy::action_dim(&snapshot),
            SmcPolicy::action_dim(&policy)
        );
        assert_eq!(SmcPolicy::log_std(&snapshot), SmcPolicy::log_std(&policy));
        assert_eq!(SmcPolicy::input_kind(&snapshot), crate::InputKind::Belief);
        let (count, m, ds) = (19, 32, envs::Pomdp::state_dim(&task));
        let beliefs = random_beliefs(42, count, m, ds);
        let da = SmcPolicy::action_dim(&policy);
        let (mut want, mut got) = (vec![0.0; count * da], vec![0.0; count * da]);
        let run = |p: &dyn SmcPolicy, out: &mut [f64]| {
            p.forward(count, &[], &[], &[], Some(&beliefs), &mut [], out)
        };
        run(&policy, &mut want);
        run(&snapshot, &mut got);
        let scale = want.iter().fold(1.0f64, |m, v| m.max(v.abs()));
        let diff = max_abs_diff(&got, &want);
        assert!(
            diff < 1e-5 * scale,
            "{heads} heads: means differ by {diff} (scale {scale})"
        );
    }
}

// ----- parity with the reference implementation -----------------------------------------

#[path = "../../tests/support/reference_fixture.rs"]
mod reference_fixture;
use reference_fixture::{ReferenceFixture, assert_agrees_with, split_gru_cell, spread, welch_t};

fn f32s(v: Vec<f64>) -> Vec<f32> {
    v.into_iter().map(|x| x as f32).collect()
}

/// The reference's parameters loaded into a [`RecurrentPolicy`] of the same sizes: the
/// encoder's through [`GruEncoder::load_flax`], the decoder's `Dense_k` into `layers[k]`,
/// and the log-std.
fn reference_recurrent_policy(fx: &ReferenceFixture, device: &Device) -> RecurrentPolicy {
    let (d_z, d_a) = (fx.size("d_obs"), fx.size("d_action"));
    let (dense, recurrent) = (fx.sizes("dense"), fx.sizes("recurrent"));
    let config = RecurrentPolicyConfig::new(
        GruEncoderConfig::new(d_z, d_a)
            .with_dense(dense.clone())
            .with_d_embed(recurrent[0])
            .with_recurrent(recurrent.clone()),
    )
    .with_decoder_hidden(fx.sizes("decoder"));
    let mut policy = config.init(device);
    policy
        .encoder
        .load_flax(|name| fx.array("params", &format!("encoder/{name}")));
    let mut d_in = policy.encoder.output_dim();
    for (k, layer) in policy.decoder.layers.iter_mut().enumerate() {
        *layer = fx.dense("params", &format!("decoder/Dense_{k}"), d_in, device);
        d_in = layer.weight.val().dims()[1];
    }
    policy.log_std = init::param(f32s(fx.array("params", "decoder/log_std")), [d_a], device);
    policy
}

/// `max |got − want| ≤ tol · max(1, max |want|)`.
fn assert_close(what: &str, got: &[f64], want: &[f64], tol: f64) {
    assert_eq!(got.len(), want.len(), "{what}: lengths");
    let scale = want.iter().fold(1.0_f64, |m, x| m.max(x.abs()));
    let err = max_abs_diff(got, want);
    assert!(
        err <= tol * scale,
        "{what}: max error {err:e} (scale {scale}), got {got:?}, want {want:?}"
    );
}

/// Compares autodiff gradients with a fixture's `grads` group. The reference hands Adam its
/// gradients in the parameters' float32 (f64 for the log-std), so they carry float32
/// rounding, ≈ 6e-8 of each value: the tolerance is 1e-6 of the largest.
struct GradCheck<'a> {
    fx: &'a ReferenceFixture,
    grads: &'a burn::tensor::Gradients,
}

impl GradCheck<'_> {
    const TOL: f64 = 1e-6;

    fn of<const D: usize>(&self, p: &Param<Tensor<D>>) -> Vec<f64> {
        to_f64_vec(p.val().grad(self.grads).expect("a gradient"))
    }

    fn values(&self, name: &str, got: &[f64]) {
        assert_close(name, got, &self.fx.array("grads", name), Self::TOL);
    }

    fn param<const D: usize>(&self, name: &str, p: &Param<Tensor<D>>) {
        self.values(name, &self.of(p));
    }

    /// A Dense layer: `{name}/kernel` and `{name}/bias`.
    fn dense(&self, name: &str, layer: &burn::nn::Linear) {
        self.param(&format!("{name}/kernel"), &layer.weight);
        self.param(&format!("{name}/bias"), layer.bias.as_ref().expect("bias"));
    }
}

/// The recurrent policy against the authors' JAX implementation on the same parameters
/// (every one perturbed off its initial value) and paths: the per-path sequence
/// log-likelihood (`pathwise_log_prob`, including actions past the 0.99995 clip), the
/// deterministic action of every step, and the gradient of the training loss
/// −mean log-likelihood for every parameter. The reference computes in f64 on float32
/// parameters; so does this check (the parameters are exactly the fixture's).
#[test]
fn the_recurrent_policy_matches_the_reference_implementation() {
    let fx = ReferenceFixture::load("recurrent_reference.json");
    let (d_z, d_a) = (fx.size("d_obs"), fx.size("d_action"));
    let (b, slots) = (fx.size("paths"), fx.size("slots"));
    let paths = Paths::new(
        b,
        slots,
        d_z,
        d_a,
        fx.field("observations"),
        fx.field("actions"),
    )
    .expect("fixture shapes");
    let ad = dev().autodiff();
    let policy = reference_recurrent_policy(&fx, &dev()).map(&mut ToF64(ad));

    let log_likelihood = policy.sequence_log_likelihood(&paths).expect("shapes");
    assert_close(
        "log-likelihoods",
        &to_f64_vec(log_likelihood),
        &fx.field("log_probs"),
        1e-10,
    );

    // Reference means are [T, B, d_a] of tanh(μ); ours are [B, T, d_a] of μ.
    let mu = to_f64_vec(policy.pathwise_means(&paths));
    let t = slots - 1;
    let mut means = vec![0.0; t * b * d_a];
    for (i, m) in mu.iter().enumerate() {
        let (path, k, j) = (i / (t * d_a), (i / d_a) % t, i % d_a);
        means[(k * b + path) * d_a + j] = m.tanh();
    }
    assert_close("deterministic actions", &means, &fx.field("means"), 1e-12);

    // The f32 snapshot that the SMC, backward sampling and evaluation call, step by step.
    let snapshot = reference_recurrent_policy(&fx, &dev()).snapshot();
    let (obs, act) = (fx.field("observations"), fx.field("actions"));
    let cd = snapshot.carry_dim();
    let (mut carry, mut next) = (vec![0.0_f32; b * cd], vec![0.0_f32; b * cd]);
    let mut stepped = Vec::new();
    for k in 0..t {
        let mut mean = vec![0.0; b * d_a];
        let (z, a) = (
            &obs[k * b * d_z..(k + 1) * b * d_z],
            &act[k * b * d_a..(k + 1) * b * d_a],
        );
        snapshot.forward(b, &carry, z, a, None, &mut next, &mut mean);
        std::mem::swap(&mut carry, &mut next);
        stepped.extend(mean.iter().map(|m| m.tanh()));
    }
    assert_close(
        "snapshot's deterministic actions",
        &stepped,
        &fx.field("means"),
        1e-5,
    );

    let loss = policy.loss(&paths).expect("shapes");
    assert_close(
        "loss",
        &to_f64_vec(loss.clone()),
        &[fx.scalar("loss")],
        1e-12,
    );
    let grads = loss.backward();
    let check = GradCheck {
        fx: &fx,
        grads: &grads,
    };
    for (k, layer) in policy.encoder.dense.iter().enumerate() {
        check.dense(&format!("encoder/Dense_{k}"), layer);
        let norm = &policy.encoder.norms[k];
        let name = format!("encoder/LayerNorm_{k}");
        check.param(&format!("{name}/scale"), &norm.gamma);
        check.param(&format!("{name}/bias"), norm.beta.as_ref().expect("beta"));
    }
    for (j, cell) in policy.encoder.cells.iter().enumerate() {
        let split = split_gru_cell(
            &check.of(&cell.input.weight),
            &check.of(cell.input.bias.as_ref().expect("bias")),
            &check.of(&cell.hidden_gates.weight),
            cell.d_hidden,
        );
        for (name, got) in split {
            check.values(&format!("encoder/GRUCell_{j}/{name}"), &got);
        }
        check.dense(&format!("encoder/GRUCell_{j}/hn"), &cell.hidden_candidate);
    }
    for (k, layer) in policy.decoder.layers.iter().enumerate() {
        check.dense(&format!("decoder/Dense_{k}"), layer);
    }
    check.param("decoder/log_std", &policy.log_std);
}

/// The attention encoder and its decoder loaded with the reference's parameters: flax's
/// `SelfAttention_0/{query,key,value}` kernels `[in, heads, D]` are our `[in, heads·D]`
/// projections (head-major columns), `out` `[heads, D, out]` is `[heads·D, out]`, and the
/// encoder's `Dense_0`, `Dense_1`, `Dense_2` are the two GELU layers and the final Dense.
fn reference_attention_modules(
    fx: &ReferenceFixture,
    device: &Device,
) -> (AttentionEncoder, Mlp, Param<Tensor<1>>) {
    let (d_phi, d_a) = (fx.size("d_feature"), fx.size("d_action"));
    let (width, hidden) = (fx.size("attention"), fx.size("hidden"));
    let mut encoder = AttentionEncoderConfig::new(d_phi)
        .with_d_attention(width)
        .with_n_heads(fx.size("heads"))
        .with_d_hidden(hidden)
        .with_d_output(fx.size("output"))
        .init(device);
    let p = |name: &str| fx.array("params", name);
    let dense = |name: &str, d_in: usize| fx.dense("params", name, d_in, device);
    let attention = "encoder/SelfAttention_0";
    encoder.query = dense(&format!("{attention}/query"), d_phi);
    encoder.key = dense(&format!("{attention}/key"), d_phi);
    encoder.value = dense(&format!("{attention}/value"), d_phi);
    encoder.out = dense(&format!("{attention}/out"), width);
    encoder.hidden = vec![
        dense("encoder/Dense_0", width),
        dense("encoder/Dense_1", hidden),
    ];
    encoder.final_dense = dense("encoder/Dense_2", hidden);
    let mut decoder = MlpConfig::new(fx.size("output"), fx.sizes("decoder"), d_a).init(device);
    let mut d_in = fx.size("output");
    for (k, layer) in decoder.layers.iter_mut().enumerate() {
        *layer = dense(&format!("decoder/Dense_{k}"), d_in);
        d_in = layer.weight.val().dims()[1];
    }
    let log_std = init::param(f32s(p("decoder/log_std")), [d_a], device);
    (encoder, decoder, log_std)
}

/// [`reference_attention_modules`] as the light-dark attention policy (tanh-squashed,
/// never split).
fn reference_attention_policy(fx: &ReferenceFixture, device: &Device) -> AttentionPolicy {
    let (encoder, decoder, log_std) = reference_attention_modules(fx, device);
    AttentionPolicy {
        encoder,
        decoder,
        log_std,
        squashed: true,
        split_rows: policies::NO_SPLIT,
        task: Task::from_name("light-dark-2d").expect("a task"),
    }
}

/// The attention encoder, decoder and tanh head against the authors' JAX implementation
/// on the same (perturbed) parameters and weighted particle sets: the embeddings, the
/// log-probs (actions past the clip included), the deterministic actions, the f32
/// snapshot's embeddings, and the gradient of −mean log-prob for every parameter.
#[test]
fn the_attention_policy_matches_the_reference_implementation() {
    let fx = ReferenceFixture::load("attention_reference.json");
    let (d_phi, d_a) = (fx.size("d_feature"), fx.size("d_action"));
    let (b, m) = (fx.size("beliefs"), fx.size("particles"));
    let (particles, weights) = (fx.field("particles"), fx.field("weights"));

    let (encoder, decoder, log_std) = reference_attention_modules(&fx, &dev());
    let frozen = FrozenAttentionEncoder::new(&encoder);
    let embedding = frozen.forward(&f32s(particles.clone()), &f32s(weights.clone()), b, m);
    let embedding: Vec<f64> = embedding.into_iter().map(f64::from).collect();
    assert_close(
        "snapshot's embeddings",
        &embedding,
        &fx.field("embedding"),
        1e-5,
    );

    let ad = dev().autodiff();
    let encoder = encoder.map(&mut ToF64(ad.clone()));
    let decoder = decoder.map(&mut ToF64(ad.clone()));
    let log_std = Param::from_tensor(
        Tensor::<1>::from_data(
            TensorData::new(to_f64_vec(log_std.val()), [d_a]),
            (&ad, DType::F64),
        )
        .require_grad(),
    );
    let like = log_std.val();
    let x = tensor_like(&particles, [b, m, d_phi], &like);
    let w = tensor_like(&weights, [b, m], &like);
    let e = encoder.forward(x, w);
    assert_close(
        "embeddings",
        &to_f64_vec(e.clone()),
        &fx.field("embedding"),
        1e-10,
    );
    let mean = decoder.forward(e);
    let means: Vec<f64> = to_f64_vec(mean.clone()).iter().map(|v| v.tanh()).collect();
    assert_close("deterministic actions", &means, &fx.field("means"), 1e-12);
    let targets = ActionTargets::new(&fx.field("actions"), d_a, true).expect("actions");
    let log_prob = targets.log_prob(mean, log_std.val());
    assert_close(
        "log-probs",
        &to_f64_vec(log_prob.clone()),
        &fx.field("log_probs"),
        1e-10,
    );

    let grads = log_prob.mean().neg().backward();
    let check = GradCheck {
        fx: &fx,
        grads: &grads,
    };
    let attention = "encoder/SelfAttention_0";
    check.dense(&format!("{attention}/query"), &encoder.query);
    check.dense(&format!("{attention}/key"), &encoder.key);
    check.dense(&format!("{attention}/value"), &encoder.value);
    check.dense(&format!("{attention}/out"), &encoder.out);
    check.dense("encoder/Dense_0", &encoder.hidden[0]);
    check.dense("encoder/Dense_1", &encoder.hidden[1]);
    check.dense("encoder/Dense_2", &encoder.final_dense);
    for (k, layer) in decoder.layers.iter().enumerate() {
        check.dense(&format!("decoder/Dense_{k}"), layer);
    }
    check.param("decoder/log_std", &log_std);
}

/// The SMC settings an SMC fixture `fx` (`smc_fixture.py`) ran with, and the inner
/// resampler of the driver it stands for.
fn reference_smc_config(
    fx: &ReferenceFixture,
    belief_resampler: envs::Resampler,
) -> crate::smc::SmcConfig {
    let setting = |key: &str| fx.0["smc"][key].as_f64().expect("an SMC setting");
    crate::smc::SmcConfig {
        num_history_particles: setting("num_history_particles") as usize,
        num_belief_particles: setting("num_belief_particles") as usize,
        tempering: setting("tempering"),
        slew_rate_penalty: setting("slew_rate_penalty"),
        belief_resampler,
        ..crate::smc::SmcConfig::default()
    }
}

/// Runs the port's nested SMC, trajectory extraction and evaluation with `policy` as the
/// fixture `fx` (`scripts/reference_parity/smc_fixture.py`) says, as many times, and
/// asserts that Welch's t of every recorded statistic against the reference's is below 4
/// in magnitude: `log Ẑ` and its spread (Brown–Forsythe); of the paths that genealogy
/// tracing (final particles resampled) and, where the fixture has them, plain MCMC
/// backward sampling (eq. 14 in the reference's unnormalised form) draw from each run, the
/// mean action over slots 1..T and the mean squared last observation; and the returns of
/// deterministic evaluation rollouts. Plain MH replays the policy for both candidates at
/// every step, so it runs on the first quarter of the repetitions only.
fn assert_smc_matches_reference<Pi: SmcPolicy + Sync>(
    fx: &ReferenceFixture,
    policy: &Pi,
    belief_resampler: envs::Resampler,
) {
    use crate::smc::{ExtractConfig, Extraction, TransMargWeights, extract, nested_smc};
    use envs::Pomdp;
    use rayon::prelude::*;

    let task = Task::from_name("light-dark-2d").expect("a task");
    let setting = |key: &str| fx.0["smc"][key].as_f64().expect("an SMC setting");
    let smc = reference_smc_config(fx, belief_resampler);
    let tracing = ExtractConfig {
        method: Extraction::Tracing { resample: true },
        trans_marg_weights: TransMargWeights::Reference,
        delayed_acceptance: false,
    };
    let mcmc = ExtractConfig {
        method: Extraction::Mcmc {
            mult: setting("mult"),
        },
        ..tracing.clone()
    };
    let with_mcmc = !fx.0["mcmc_action"].is_null();
    let (t, d_a, d_z) = (task.horizon(), task.action_dim(), task.obs_dim());
    let stats = |p: &crate::smc::Paths| {
        let s = p.count();
        let actions = &p.actions[s * d_a..];
        let last = &p.observations[t * s * d_z..];
        [
            actions.iter().sum::<f64>() / actions.len() as f64,
            last.iter().map(|z| z * z).sum::<f64>() / s as f64,
        ]
    };
    let runs = fx.field("log_z").len() as u64;
    let ours: Vec<Vec<f64>> = (0..runs)
        .into_par_iter()
        .map(|r| {
            let run = nested_smc(&task, policy, &smc, 2026, r).expect("an SMC run");
            let traced = extract(&task, policy, &run, &smc, &tracing, 2026, r).expect("tracing");
            let mut row = vec![run.log_z()];
            row.extend(stats(&traced));
            if with_mcmc && r < runs / 4 {
                let sampled = extract(&task, policy, &run, &smc, &mcmc, 2026, r).expect("MCMC");
                row.extend(stats(&sampled));
            }
            row
        })
        .collect();
    let column = |j: usize| {
        ours.iter()
            .filter_map(|r| r.get(j).copied())
            .collect::<Vec<_>>()
    };
    let names = [
        "log_z",
        "tracing_action",
        "tracing_obs_sq",
        "mcmc_action",
        "mcmc_obs_sq",
    ];
    let mut report = Vec::new();
    for (j, name) in names.iter().enumerate().take(if with_mcmc { 5 } else { 3 }) {
        report.push((name.to_string(), welch_t(&column(j), &fx.field(name))));
    }
    report.push((
        "log_z spread".into(),
        welch_t(&spread(&column(0)), &spread(&fx.field("log_z"))),
    ));

    let reference_returns = fx.field("eval_returns");
    let eval = envs::rollout::evaluate(
        &task,
        &crate::Evaluated(policy),
        &envs::rollout::EvalConfig {
            rollouts: reference_returns.len(),
            particles: smc.num_belief_particles,
            ..Default::default()
        },
        2026,
        0,
    )
    .expect("an evaluation");
    report.push((
        "eval_returns".into(),
        welch_t(&eval.returns, &reference_returns),
    ));
    println!("Welch t, ours against the reference: {report:?}");
    for (name, t) in &report {
        assert!(t.abs() < 4.0, "{name}: Welch t = {t:.2} ({report:?})");
    }
}

/// The nested SMC, both trajectory extractions and the evaluation rollouts with the
/// recurrent policy against the authors' JAX implementation in distribution. Random
/// algorithms cannot agree draw for draw across two random streams, but on the same policy
/// parameters (those of `smc_reference.json`, every one perturbed) and the same
/// light-dark-2d task, every statistic of a run has one law in both. The fixture holds 400
/// independent repetitions of their `smc` (multinomial inner resampling, as their driver
/// with backward sampling), the statistics of the paths their `mcmc_backward_sampling`
/// (plain MH) and `backward_tracing` draw from each, and 4096 returns of their
/// deterministic `policy_evaluation`; [`assert_smc_matches_reference`] compares. With 400
/// repetitions a side, a tempering of 0.055 instead of 0.05 moves the mean of `log Ẑ`
/// (standard deviation ≈ 0.28) by five standard errors. (Here, as §7.4 says, the MH chain
/// does not leave the genealogical parent, so the MCMC statistics check the draw of the
/// final particles and the paths, not the move; the enumerated-kernel tests of `smc`
/// check the move.)
#[test]
fn the_nested_smc_matches_the_reference_in_distribution() {
    let fx = ReferenceFixture::load("smc_reference.json");
    let policy = reference_recurrent_policy(&fx, &dev()).snapshot();
    assert_smc_matches_reference(&fx, &policy, envs::Resampler::Multinomial);
}

/// One whole P3O iteration against the body of the authors' recurrent driver, in
/// distribution (`tests/data/p3o_iteration_reference.json`, from
/// `scripts/reference_parity/p3o_iteration_fixture.py`): from the perturbed recurrent
/// policy of the SMC fixture, with its SMC settings, [`crate::train::iterate`] runs the
/// nested SMC, MCMC backward sampling of N·mult paths (their driver's multinomial inner
/// resampling, eq. 14 in their form) and one pass of Adam steps on minibatches of 16
/// (lr 1e-3, fresh moments), as often as their loop body ran. Per iteration: the mean of
/// the steps' losses, the fitted policy's entropy, and its loss on a fixed set of 16 paths
/// stored in the fixture; each must agree with theirs in mean and spread (Brown–Forsythe)
/// to Welch's |t| < 4. The initial policy's entropy and fixed-path loss must equal theirs.
#[test]
fn a_p3o_iteration_matches_the_reference_in_distribution() {
    use crate::train::{iterate, recurrent_paths};
    use rayon::prelude::*;
    let fx = ReferenceFixture::load("p3o_iteration_reference.json");
    let fit = FitFixture::new(&fx);
    let make_batch = recurrent_paths(&fit.task);
    let runs = fx.0["fit"]["runs"].as_u64().expect("a run count");
    let ours: Vec<[f64; 3]> = (0..runs)
        .into_par_iter()
        .map(|k| {
            let mut trainer = fit.fresh();
            let policy = trainer.snapshot();
            let it = iterate(
                &fit.task,
                &fit.config,
                &fit.config.extraction,
                &mut trainer,
                &policy,
                &make_batch,
                k,
                0,
            )
            .expect("an iteration");
            [
                it.loss_mean,
                policy_entropy(&trainer),
                fit.fixed_loss(&trainer),
            ]
        })
        .collect();
    for (j, name) in ["loss_mean", "entropy_after", "fixed_loss_after"]
        .iter()
        .enumerate()
    {
        let column: Vec<f64> = ours.iter().map(|r| r[j]).collect();
        assert_agrees_with(name, &column, &fx.0[*name]);
    }
}

/// A whole short P3O run against the authors' recurrent driver's training loop, in
/// distribution (`tests/data/p3o_run_reference.json`, from
/// `scripts/reference_parity/p3o_run_fixture.py recurrent`): from the SMC fixture's
/// perturbed recurrent policy with the settings of
/// [`a_p3o_iteration_matches_the_reference_in_distribution`], [`crate::train::train_from`]
/// runs four iterations with one Adam state for the whole run (lr 1e-3; the moments and
/// step count carry over), each iteration's SMC and backward sampling using the policy the
/// previous one fitted, and evaluates after each (256 deterministic rollouts). The
/// statistics are those of [`assert_short_runs_match`]; the fixed data are the iteration
/// fixture's 16 paths.
#[test]
fn a_short_p3o_run_matches_the_reference_in_distribution() {
    use crate::train::recurrent_paths;
    let fx = ReferenceFixture::load("p3o_run_reference.json");
    let fit = FitFixture::new(&ReferenceFixture::load(
        fx.0["fixed_paths_fixture"].as_str().expect("a name"),
    ));
    assert_short_runs_match(
        &fx,
        &fit.task,
        &fit.config,
        || fit.fresh(),
        || recurrent_paths(&fit.task),
        &fit.fixed,
    );
}

/// [`a_short_p3o_run_matches_the_reference_in_distribution`] with the attention belief-set
/// policy (`tests/data/p3o_attention_run_reference.json`, from `p3o_run_fixture.py
/// attention`), as the authors' attention driver trains it: from the attention SMC
/// fixture's perturbed policy and settings (systematic inner resampling), each iteration
/// traces the genealogy, pairs each traced belief, resampled afresh, with the action that
/// follows it (their `prepare_trajectories`: T·N pairs, P3O.md §9.2), and takes one pass of
/// Adam steps on minibatches of 32 pairs; one Adam state for the run. The fixed data are
/// 16 of their pairs spread over the time steps of one traced run; the initial policy's
/// entropy and loss on them must equal theirs.
#[test]
fn a_short_p3o_run_with_the_attention_policy_matches_the_reference_in_distribution() {
    use crate::train::{P3oConfig, belief_pairs};
    use envs::Pomdp;
    let fx = ReferenceFixture::load("p3o_attention_run_reference.json");
    let policy_fx = ReferenceFixture::load(fx.0["policy_fixture"].as_str().expect("a name"));
    let task = Task::from_name("light-dark-2d").expect("a task");
    let run = |key: &str| fx.0["run"][key].as_f64().expect("a run setting");
    let config = P3oConfig {
        policy: crate::train::PolicyKind::Attention,
        smc: reference_smc_config(&policy_fx, envs::Resampler::Systematic),
        learning_rate: run("learning_rate"),
        batch_size: run("batch_size") as usize,
        ..P3oConfig::default()
    };
    let trainer_config = TrainerConfig::new().with_learning_rate(config.learning_rate);
    let fresh = || {
        Trainer::new(
            reference_attention_policy(&policy_fx, &dev().autodiff()),
            &trainer_config,
        )
    };
    let pairs = &fx.0["fixed_pairs"];
    let fixed = BeliefPairs {
        count: pairs["count"].as_u64().expect("a count") as usize,
        particles_per_belief: config.smc.num_belief_particles,
        state_dim: task.state_dim(),
        action_dim: task.action_dim(),
        particles: ReferenceFixture::numbers(&pairs["particles"]),
        weights: ReferenceFixture::numbers(&pairs["weights"]),
        actions: ReferenceFixture::numbers(&pairs["actions"]),
    };
    assert_initial_matches(&fx, &fresh(), &fixed);
    assert_short_runs_match(&fx, &task, &config, fresh, || belief_pairs(&task), &fixed);
}

/// Runs 64 short P3O runs (the fixture `fx` holds 200 of theirs), each [`crate::train::train_from`]
/// on a `fresh()` trainer for the fixture's iterations and evaluation size, and compares
/// with theirs: each iteration's log Ẑ and evaluation return, the final entropy, the final
/// loss on `fixed`, and the squared distance the parameters moved; each must agree in mean
/// and spread to Welch's |t| < 4 (the t accounts for the two sample sizes).
fn assert_short_runs_match<Pol, F>(
    fx: &ReferenceFixture,
    task: &Task,
    config: &crate::train::P3oConfig,
    fresh: impl Fn() -> Trainer<Pol> + Sync,
    make_batch: impl Fn() -> F + Sync,
    fixed: &Pol::Batch,
) where
    Pol: train::Fit + Sync,
    Pol::Batch: crate::train::Subset + Sync,
    F: Fn(crate::smc::Paths, (u64, u64)) -> Result<Pol::Batch, NetError>,
{
    use crate::train::{P3oConfig, budget_for_iterations, train_from};
    use envs::Pomdp;
    use rayon::prelude::*;
    let setting = |key: &str| fx.0["run"][key].as_f64().expect("a run setting");
    assert_eq!(setting("learning_rate"), config.learning_rate);
    assert_eq!(setting("batch_size") as usize, config.batch_size);
    let iterations = setting("iterations") as usize;
    let mut config = P3oConfig {
        total_time_steps: budget_for_iterations(
            iterations as u64,
            config.smc.num_history_particles,
            task.horizon(),
        ),
        ..config.clone()
    };
    config.eval.rollouts = setting("eval_trajectories") as usize;
    let initial = parameter_values(fresh().policy());
    let runs = 64;
    let ours: Vec<Vec<f64>> = (0..runs)
        .into_par_iter()
        .map(|k| {
            let mut trainer = fresh();
            let summary = train_from(
                task,
                &config,
                k,
                &mut trainer,
                &mut |_: &envs::Report| {},
                make_batch(),
                None,
            )
            .expect("a run");
            assert_eq!(
                summary.reports.len(),
                iterations + 1,
                "evaluations of a run"
            );
            let after = &summary.reports[1..];
            let log_z = |r: &envs::Report| {
                r.diagnostics
                    .iter()
                    .find(|(name, _)| *name == "log_z")
                    .map(|(_, v)| *v)
                    .expect("a log_z column")
            };
            let moved: f64 = parameter_values(trainer.policy())
                .iter()
                .zip(&initial)
                .map(|(a, b)| (a - b).powi(2))
                .sum();
            after
                .iter()
                .map(log_z)
                .chain(after.iter().map(|r| r.average_return))
                .chain([
                    policy_entropy(&trainer),
                    trainer.loss(fixed).expect("a loss"),
                    moved,
                ])
                .collect()
        })
        .collect();
    let names: Vec<String> = (1..=iterations)
        .map(|k| format!("log_z_{k}"))
        .chain((1..=iterations).map(|k| format!("return_{k}")))
        .chain([
            "entropy_final".into(),
            "fixed_loss_final".into(),
            "displacement_final".into(),
        ])
        .collect();
    for (j, name) in names.iter().enumerate() {
        let column: Vec<f64> = ours.iter().map(|r| r[j]).collect();
        assert_agrees_with(name, &column, &fx.0[name.as_str()]);
    }
}

/// The set-up of the fit checks against the authors' driver (`p3o_iteration_reference.json`
/// and the SMC fixture it names): their SMC settings and fit (Adam at their learning rate,
/// their minibatch size; MCMC backward sampling with eq. 14 in their form, their driver's
/// multinomial inner resampling), their initial policy, and the 16 fixed paths on which the
/// fitted policies are scored. Building it checks that the initial policy's entropy and
/// fixed-path loss equal theirs.
struct FitFixture {
    task: Task,
    config: crate::train::P3oConfig,
    policy: ReferenceFixture,
    trainer_config: TrainerConfig,
    fixed: Paths,
}

impl FitFixture {
    fn new(fx: &ReferenceFixture) -> Self {
        use crate::smc::{ExtractConfig, Extraction, TransMargWeights};
        use crate::train::P3oConfig;
        use envs::Pomdp;
        let policy = ReferenceFixture::load(fx.0["policy_fixture"].as_str().expect("a name"));
        let task = Task::from_name("light-dark-2d").expect("a task");
        let setting = |key: &str| policy.0["smc"][key].as_f64().expect("an SMC setting");
        let fit = |key: &str| fx.0["fit"][key].as_f64().expect("a fit setting");
        let config = P3oConfig {
            smc: reference_smc_config(&policy, envs::Resampler::Multinomial),
            extraction: ExtractConfig {
                method: Extraction::Mcmc {
                    mult: setting("mult"),
                },
                trans_marg_weights: TransMargWeights::Reference,
                ..ExtractConfig::default()
            },
            learning_rate: fit("learning_rate"),
            batch_size: fit("batch_size") as usize,
            ..P3oConfig::default()
        };
        let trainer_config = TrainerConfig::new().with_learning_rate(config.learning_rate);
        let paths = &fx.0["fixed_paths"];
        let fixed = Paths::new(
            paths["count"].as_u64().expect("a count") as usize,
            task.horizon() + 1,
            task.obs_dim(),
            task.action_dim(),
            ReferenceFixture::numbers(&paths["observations"]),
            ReferenceFixture::numbers(&paths["actions"]),
        )
        .expect("the fixed paths");
        let out = Self {
            task,
            config,
            policy,
            trainer_config,
            fixed,
        };
        assert_initial_matches(fx, &out.fresh(), &out.fixed);
        out
    }

    /// A trainer on their initial policy, with fresh Adam moments.
    fn fresh(&self) -> Trainer<RecurrentPolicy> {
        let policy = reference_recurrent_policy(&self.policy, &dev().autodiff());
        Trainer::new(policy, &self.trainer_config)
    }

    fn fixed_loss(&self, trainer: &Trainer<RecurrentPolicy>) -> f64 {
        trainer.loss(&self.fixed).expect("a loss")
    }
}

/// The entropy of the trainer's policy (of the pre-squash Gaussian, as the reports carry it).
fn policy_entropy<Pol: train::Fit>(trainer: &Trainer<Pol>) -> f64 {
    head::base_entropy(&trainer.snapshot().log_std())
}

/// The initial policy's entropy and loss on the fixed data `fixed` equal the fixture's
/// `initial` values (to 1e-9, and to 1e-5 relative).
fn assert_initial_matches<Pol: train::Fit>(
    fx: &ReferenceFixture,
    initial: &Trainer<Pol>,
    fixed: &Pol::Batch,
) {
    let want = |key: &str| fx.0["initial"][key].as_f64().expect("an initial value");
    let (h0, l0) = (
        policy_entropy(initial),
        initial.loss(fixed).expect("a loss"),
    );
    assert!(
        (h0 - want("entropy")).abs() < 1e-9,
        "initial entropy {h0} vs {}",
        want("entropy")
    );
    assert!(
        (l0 - want("fixed_loss")).abs() < 1e-5 * want("fixed_loss").abs().max(1.0),
        "initial loss on the fixed data {l0} vs {}",
        want("fixed_loss")
    );
}

/// Every float parameter of `module`, flattened in visiting order.
fn parameter_values<M: Module>(module: &M) -> Vec<f64> {
    struct Values(Vec<f64>);
    impl burn::module::ModuleVisitor for Values {
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            self.0.extend(to_f64_vec(param.val()));
        }
    }
    let mut values = Values(Vec::new());
    module.visit(&mut values);
    values.0
}

/// As [`the_nested_smc_matches_the_reference_in_distribution`], with the attention
/// belief-set policy (`smc_attention_reference.json`): the policy reads each outer
/// particle's inner belief (particles through the task's feature map, and weights), and
/// the inner filter resamples systematically, as the authors' attention driver does.
#[test]
fn the_nested_smc_with_a_belief_policy_matches_the_reference_in_distribution() {
    let fx = ReferenceFixture::load("smc_attention_reference.json");
    let policy = reference_attention_policy(&fx, &dev()).snapshot();
    assert_smc_matches_reference(&fx, &policy, envs::Resampler::Systematic);
}
