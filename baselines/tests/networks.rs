//! Network-level checks of the SAC baselines: parameter counts (BASELINES.md §7.3), the
//! squashed-Gaussian head (§3.3, §9.4), hand-computed SAC losses on a two-transition
//! batch, the Polyak update, the networks and losses against the authors' JAX code on
//! shared weights, and DualSMC's planner, the three evaluations, their episode collection
//! and whole short training runs against theirs in distribution (fixtures from
//! `scripts/reference_parity/`).

use baselines::belief_actor::BeliefFeatures;
use baselines::collect::{RandomActor, collect_episode};
use baselines::dvrl::{DvrlInputs, DvrlNoise, dvrl_actor_loss, dvrl_critic_loss};
use baselines::replay::Batch;
use baselines::sac::{Decoder, scalar, squashed_sample, tensor2, values};
use baselines::{Dsmc, DsmcConfig, Dvrl, DvrlConfig, SacConfig, Slac, SlacConfig};
use burn::module::{Module, ModuleVisitor, Param};
use burn::prelude::*;
use envs::{Pomdp, Task, stream};
use p3o::nets::EncoderLayout;
use p3o::nets::data::parameter_values;

fn dev() -> Device {
    Device::flex().autodiff()
}

#[test]
fn parameter_counts_match_section_7_3() {
    // (env, SLAC actor, SLAC critic, DVRL actor, DVRL critic, DSMC actor, DSMC critic)
    let table = [
        (
            "pendulum", 397_698, 135_170, 78_882, 154_146, 77_954, 67_585,
        ),
        (
            "cartpole", 397_954, 136_194, 80_930, 156_194, 80_066, 68_097,
        ),
        (
            "triangulation",
            397_442,
            135_682,
            79_906,
            155_170,
            79_010,
            67_841,
        ),
        (
            "light-dark-2d",
            398_212,
            136_194,
            80_420,
            155_682,
            79_524,
            68_097,
        ),
        (
            "linear-2d",
            397_442,
            134_658,
            77_858,
            153_122,
            76_898,
            67_329,
        ),
    ];
    let d = dev();
    for (name, sa, sc, da, dc, ma, mc) in table {
        let task = Task::from_name(name).unwrap();
        let slac = Slac::new(task.clone(), SlacConfig::default(), 0, &d).unwrap();
        assert_eq!(slac.actor.num_params(), sa, "{name} SLAC actor");
        // The other encoders (§8.1.1): the action input widens the first Dense layer
        // (256 units) by d_a; Table 1's layout adds a final Dense 128 → 128.
        let (width, output) = (256 * task.action_dim(), 128 * 128 + 128);
        for (layout, uses_action, extra) in [
            (EncoderLayout::Reference, Some(true), width),
            (EncoderLayout::Appendix, None, width + output),
            (EncoderLayout::Appendix, Some(false), output),
        ] {
            let config = SlacConfig {
                encoder_layout: layout,
                encoder_uses_action: uses_action,
                ..SlacConfig::default()
            };
            let other = Slac::new(task.clone(), config, 0, &d).unwrap();
            assert_eq!(
                other.actor.num_params(),
                sa + extra,
                "{name} SLAC actor, {layout:?} with action input {uses_action:?}"
            );
        }
        assert_eq!(slac.critic.num_params(), sc, "{name} SLAC critic");
        assert_eq!(slac.target.num_params(), sc, "{name} SLAC target");
        let dvrl = Dvrl::new(task.clone(), DvrlConfig::default(), 0, &d).unwrap();
        assert_eq!(dvrl.actor.num_params(), da, "{name} DVRL actor");
        assert_eq!(dvrl.critic.num_params(), dc, "{name} DVRL critic");
        let dsmc = Dsmc::new(task, DsmcConfig::default(), 0, &d).unwrap();
        assert_eq!(dsmc.actor.num_params(), ma, "{name} DSMC actor");
        assert_eq!(dsmc.critic.num_params(), mc, "{name} DSMC critic");
    }
}

const HALF_LN_2PI: f64 = 0.918_938_533_204_672_8;

#[test]
fn squashed_head_bounds_and_change_of_variables() {
    let d = Device::flex();
    let cfg = SacConfig::default();
    let mut rng = stream(1, &[]);
    let dec = Decoder::new(&mut rng, 3, 16, 1, &cfg, &d);
    // log σ ∈ (−5, 2) for any input, however large.
    let e = tensor2(
        vec![1e4, -1e4, 3.0, -1e4, 1e4, -7.0, 0.0, 0.0, 0.0],
        3,
        3,
        &d,
    );
    let (_, log_std) = dec.forward(e);
    for v in values(log_std) {
        assert!(v > -5.0 - 1e-6 && v < 2.0 + 1e-6, "log σ = {v}");
    }
    // Zero weights on the log-std head: ρ = 0 gives log σ = −1.5 exactly.
    let mut zeroed = dec.clone();
    zeroed.log_std.weight = Param::from_data(TensorData::new(vec![0.0f32; 16], [16, 1]), &d);
    let (_, ls) = zeroed.forward(tensor2(vec![0.3, -0.2, 0.9], 1, 3, &d));
    assert!((values(ls)[0] + 1.5).abs() < 1e-6);

    // log π(a) is the density of tanh(N(m, σ²)): pointwise against the closed form and
    // integrating to one over a ∈ (−1, 1).
    let (m, s) = (0.4f64, 0.7f64);
    let n = 4001;
    let eps: Vec<f32> = (0..n)
        .map(|i| -8.0 + 16.0 * i as f32 / (n - 1) as f32)
        .collect();
    let (a, lp) = squashed_sample(
        tensor2(vec![m as f32; n], n, 1, &d),
        tensor2(vec![s.ln() as f32; n], n, 1, &d),
        tensor2(eps.clone(), n, 1, &d),
    );
    let (a, lp) = (values(a), values(lp));
    for i in (0..n).step_by(50) {
        let x = m + s * eps[i] as f64;
        let want =
            -0.5 * (eps[i] as f64).powi(2) - s.ln() - HALF_LN_2PI - (1.0 - x.tanh().powi(2)).ln();
        if x.abs() < 4.0 {
            assert!((lp[i] - want).abs() < 1e-4, "x = {x}: {} vs {want}", lp[i]);
        }
    }
    let mut integral = 0.0;
    for i in 1..n {
        integral += 0.5 * (lp[i].exp() + lp[i - 1].exp()) * (a[i] - a[i - 1]);
    }
    assert!((integral - 1.0).abs() < 2e-3, "∫ π(a) da = {integral}");
}

fn two_transition_batch(task: &Task, m: usize) -> Batch {
    let ep = collect_episode(
        task,
        m,
        &mut RandomActor,
        &mut stream(3, &[0]),
        &mut stream(3, &[1]),
    )
    .unwrap();
    let horizon = task.horizon();
    Batch::from_records(ep.layout, &[ep.record(4), ep.record(horizon)])
}

/// Flat parameter values in visit order.
fn flat<M: Module>(m: &M) -> Vec<f64> {
    struct V(Vec<f64>);
    impl ModuleVisitor for V {
        fn visit_float<const D: usize>(&mut self, p: &Param<Tensor<D>>) {
            self.0.extend(values(p.val()));
        }
    }
    let mut v = V(Vec::new());
    m.visit(&mut v);
    v.0
}

#[test]
fn hand_computed_sac_losses_and_polyak_on_two_transitions() {
    let task = Task::from_name("pendulum").unwrap();
    let d = dev();
    let mut config = DvrlConfig::default();
    config.sac.alpha = 0.3;
    let mut dvrl = Dvrl::new(task.clone(), config, 2, &d).unwrap();
    // Make the target differ from the critic so the target term is really exercised.
    dvrl.target = dvrl.target.clone().map(&mut Scale(0.9));
    let m = config.sac.num_belief_particles;
    let batch = two_transition_batch(&task, m);
    assert_eq!(batch.done, vec![0.0, 1.0]);
    let mut rng = stream(4, &[]);
    let noise = DvrlNoise::draw(&batch, 1, &mut rng);
    let (alpha, gamma, horizon) = (0.3, 0.99, task.horizon() as f64);

    // By hand, one row at a time, in f64 from the networks' row outputs.
    let row_features = |b: usize, next: bool| {
        let r = batch.record(b);
        let (x, w) = if next {
            (r.next_particles, r.next_weights)
        } else {
            (r.particles, r.weights)
        };
        let f = BeliefFeatures::Dvrl.build(&task, x, w, m);
        tensor2(f.clone(), 1, f.len(), &d)
    };
    let sample = |f: Tensor<2>, e: f32| {
        let (mu, ls) = dvrl.actor.forward(f);
        let (mu, ls) = (values(mu)[0], values(ls)[0]);
        let x = mu + ls.exp() * e as f64;
        let lp = -0.5 * (e as f64).powi(2)
            - ls
            - HALF_LN_2PI
            - 2.0 * (std::f64::consts::LN_2 - x - softplus(-2.0 * x));
        (x.tanh(), lp)
    };
    let q_all = |net: &baselines::sac::Critic, f: Tensor<2>, a: f64, t: f64| {
        values(net.forward(
            f,
            tensor2(vec![a as f32], 1, 1, &d),
            tensor2(vec![t as f32], 1, 1, &d),
        ))
    };
    let mut lq = 0.0;
    let mut lpi = 0.0;
    for b in 0..2 {
        let r = batch.record(b);
        let (a_next, lp_next) = sample(row_features(b, true), noise.next[b]);
        let qn = q_all(
            &dvrl.target,
            row_features(b, true),
            a_next,
            (r.t + 1) as f64 / horizon,
        );
        let y =
            r.reward as f64 + gamma * (1.0 - r.done as f64) * (qn[0].min(qn[1]) - alpha * lp_next);
        let q = q_all(
            &dvrl.critic,
            row_features(b, false),
            r.action[0] as f64,
            r.t as f64 / horizon,
        );
        lq += q.iter().map(|q| 0.5 * (q - y).powi(2)).sum::<f64>() / 4.0;
        let (a, lp) = sample(row_features(b, false), noise.actor[b]);
        let qa = q_all(
            &dvrl.critic,
            row_features(b, false),
            a,
            r.t as f64 / horizon,
        );
        lpi += (alpha * lp - qa[0].min(qa[1])) / 2.0;
    }

    let inputs = DvrlInputs::new(&task, &batch, &d);
    let eps = |v: &Vec<f32>| tensor2(v.clone(), 2, 1, &d);
    let got_q = dvrl_critic_loss(
        &inputs,
        &dvrl.actor,
        &dvrl.critic,
        &dvrl.target,
        eps(&noise.next),
        gamma,
        alpha,
    );
    let got_pi = dvrl_actor_loss(
        &inputs,
        &dvrl.actor,
        &dvrl.critic,
        eps(&noise.actor),
        alpha,
        false,
    );
    let (gq, gp) = (scalar(&got_q.loss), scalar(&got_pi.loss));
    assert!(
        (gq - lq).abs() < 1e-6 * lq.abs().max(1.0),
        "critic loss {gq} vs {lq}"
    );
    assert!(
        (gp - lpi).abs() < 1e-6 * lpi.abs().max(1.0),
        "actor loss {gp} vs {lpi}"
    );

    // One full step: the target moves by exactly τ towards the *updated* critic.
    let target_before = flat(&dvrl.target);
    let actor_before = flat(&dvrl.actor);
    let stats = dvrl.update_with(&batch, &noise).unwrap();
    assert!((stats.critic_loss - lq).abs() < 1e-6 * lq.abs().max(1.0));
    // The actor loss of the step used the just-updated critic (step order of §3.5), so
    // it differs from the loss under the critic before the step.
    assert!(stats.actor_loss.is_finite());
    assert_ne!(stats.actor_loss, gp);
    let critic_after = flat(&dvrl.critic);
    let target_after = flat(&dvrl.target);
    let tau = config.sac.tau;
    for i in 0..target_after.len() {
        let want = tau * critic_after[i] + (1.0 - tau) * target_before[i];
        assert!(
            (target_after[i] - want).abs() < 1e-6,
            "param {i}: {} vs {want}",
            target_after[i]
        );
    }
    assert_ne!(flat(&dvrl.actor), actor_before, "the actor took a step");
    assert_eq!(dvrl.core().steps(), 1);
}

fn softplus(x: f64) -> f64 {
    if x > 0.0 {
        x + (-x).exp().ln_1p()
    } else {
        x.exp().ln_1p()
    }
}

struct Scale(f64);
impl burn::module::ModuleMapper for Scale {
    fn map_float<const D: usize>(&mut self, p: Param<Tensor<D>>) -> Param<Tensor<D>> {
        let s = self.0;
        p.map(|t| t * s)
    }
}

#[test]
fn actor_loss_belief_quirk_switches_the_policy_input() {
    let task = Task::from_name("light-dark-2d").unwrap();
    let d = dev();
    let dvrl = Dvrl::new(task.clone(), DvrlConfig::default(), 5, &d).unwrap();
    let batch = two_transition_batch(&task, 32);
    let noise = DvrlNoise::draw(&batch, task.action_dim(), &mut stream(6, &[]));
    let inputs = DvrlInputs::new(&task, &batch, &d);
    let eps = tensor2(noise.actor.clone(), 2, 2, &d);
    let fixed = dvrl_actor_loss(&inputs, &dvrl.actor, &dvrl.critic, eps.clone(), 0.2, false);
    let quirk = dvrl_actor_loss(&inputs, &dvrl.actor, &dvrl.critic, eps, 0.2, true);
    // Different policy inputs (b_t vs b_{t+1}) give different samples and losses.
    assert_ne!(values(fixed.log_prob), values(quirk.log_prob));
}

#[test]
fn slac_losses_are_sums_over_time_with_shifted_target_actions() {
    use baselines::replay::{EpisodeBuffer, Record};
    use baselines::slac::{SlacActorPass, SlacNoise, slac_actor_loss, slac_critic_loss};
    let task = Task::from_name("triangulation").unwrap();
    let d = dev();
    let m = 8;
    let mut config = SlacConfig::default();
    config.sac.num_belief_particles = m;
    let mut slac = Slac::new(task.clone(), config, 7, &d).unwrap();
    slac.target = slac.target.clone().map(&mut Scale(1.1));
    // One episode whose stored beliefs are one-hot on particle 0, so every belief draw
    // is that particle.
    let ep = collect_episode(
        &task,
        m,
        &mut RandomActor,
        &mut stream(8, &[0]),
        &mut stream(8, &[1]),
    )
    .unwrap();
    let one_hot: Vec<f32> = (0..m).map(|j| if j == 0 { 1.0 } else { 0.0 }).collect();
    let mut data = ep.data.clone();
    let w = ep.layout.width();
    for t in 0..ep.len() {
        let r = ep.record(t);
        let rec = Record {
            weights: &one_hot,
            next_weights: &one_hot,
            ..r
        };
        let mut row = vec![0.0; w];
        ep.layout.write(&rec, &mut row);
        data[t * w..(t + 1) * w].copy_from_slice(&row);
    }
    let ep = baselines::Episode { data, ..ep };
    let steps = task.horizon() + 1;
    let mut buf = EpisodeBuffer::new(ep.layout, steps, 4).unwrap();
    buf.push_episode(&ep).unwrap();
    let mut rng = stream(9, &[]);
    let batch = buf.sample(&mut rng, 2).unwrap();
    let noise = SlacNoise::draw(&batch, 1, &mut rng);
    let inputs = slac.inputs(&batch, &noise, &mut rng);
    let (alpha, gamma) = (0.2, 0.99);
    let pass = SlacActorPass::new(&inputs, &slac.actor);
    let got_q =
        scalar(&slac_critic_loss(&inputs, &pass, &slac.critic, &slac.target, gamma, alpha).loss);
    let got_pi = scalar(&slac_actor_loss(&inputs, &pass, &slac.critic, alpha).loss);

    // By hand: the GRU over z_0..z_{T+1} once (it is causal, so slot k has seen z_0..z_k).
    let mut z: Vec<f32> = (0..steps).map(|t| ep.record(t).obs[0]).collect();
    z.push(ep.record(steps - 1).next_obs[0]);
    let obs =
        Tensor::<1>::from_data(TensorData::new(z, [steps + 1]), &d).reshape([1, steps + 1, 1]);
    let (mu, ls) = slac.actor.forward_sequence(obs, None);
    let (mu, ls) = (values(mu), values(ls));
    let ds = task.state_dim();
    let q_of = |net: &baselines::sac::Critic, s: &[f32], a: f64, t: f64| {
        values(net.forward(
            tensor2(s.to_vec(), 1, ds, &d),
            tensor2(vec![a as f32], 1, 1, &d),
            tensor2(vec![t as f32], 1, 1, &d),
        ))
    };
    let sample = |k: usize, e: f32| {
        let x = mu[k] + ls[k].exp() * e as f64;
        let lp = -0.5 * (e as f64).powi(2)
            - ls[k]
            - HALF_LN_2PI
            - 2.0 * (std::f64::consts::LN_2 - x - softplus(-2.0 * x));
        (x.tanh(), lp)
    };
    let horizon = task.horizon() as f64;
    let (mut lq, mut lpi) = (0.0, 0.0);
    let mut per_step = Vec::new();
    for t in 0..steps {
        let r = ep.record(t);
        let mut step_loss = 0.0;
        for b in 0..2 {
            let row = b * steps + t;
            let (a_next, lp_next) = sample(t + 1, noise.next[row]);
            let qn = q_of(
                &slac.target,
                &r.next_particles[..ds],
                a_next,
                (t + 1) as f64 / horizon,
            );
            let y = r.reward as f64
                + gamma * (1.0 - r.done as f64) * (qn[0].min(qn[1]) - alpha * lp_next);
            let q = q_of(
                &slac.critic,
                &r.particles[..ds],
                r.action[0] as f64,
                t as f64 / horizon,
            );
            step_loss += q.iter().map(|q| 0.5 * (q - y).powi(2)).sum::<f64>() / 4.0;
            let (a, lp) = sample(t, noise.actor[row]);
            let qa = q_of(&slac.critic, &r.particles[..ds], a, t as f64 / horizon);
            lpi += (alpha * lp - qa[0].min(qa[1])) / 2.0;
        }
        per_step.push(step_loss);
        lq += step_loss;
    }
    // §9.5: the loss of identical episodes is (T+1) × the mean per-step loss.
    let mean_step = per_step.iter().sum::<f64>() / steps as f64;
    assert!((lq - steps as f64 * mean_step).abs() < 1e-9 * lq);
    assert!(
        (got_q - lq).abs() < 1e-5 * lq.abs().max(1.0),
        "critic {got_q} vs {lq}"
    );
    assert!(
        (got_pi - lpi).abs() < 1e-5 * lpi.abs().max(1.0),
        "actor {got_pi} vs {lpi}"
    );
}

fn assert_close(a: &[f64], b: &[f64], what: &str) {
    assert_eq!(a.len(), b.len(), "{what}");
    let worst = a
        .iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs() / (1.0 + y.abs()))
        .fold(0.0, f64::max);
    assert!(worst < 1e-5, "{what}: relative difference {worst}");
}

/// Collect three random episodes (streams of `seed`) into `m`'s buffer.
fn store_three_episodes<M: baselines::Method>(m: &mut M, seed: u64) {
    for e in 0..3 {
        let ep = m
            .collect(
                false,
                &mut stream(seed, &[e, 0]),
                &mut stream(seed, &[e, 1]),
            )
            .unwrap();
        m.store(&ep).unwrap();
    }
}

/// Three collected random episodes, then three gradient steps; the actor's and the
/// critic's parameters after them.
fn params_after_three_steps<M: baselines::Method>(
    mut m: M,
    params: impl Fn(&M) -> (Vec<f64>, Vec<f64>),
) -> (Vec<f64>, Vec<f64>) {
    store_three_episodes(&mut m, 4);
    let mut rng = stream(5, &[]);
    for _ in 0..3 {
        m.gradient_step(&mut rng).unwrap();
    }
    params(&m)
}

/// A gradient step cut into data-parallel shards is the whole-batch step: after three
/// steps on the same batches and draws, every actor and critic parameter of SLAC, DVRL
/// and DualSMC agrees with the unsharded run to f32 rounding (2 and 3 shards).
#[test]
fn sharded_gradient_steps_equal_the_whole_batch_step() {
    let d = dev();
    let (ld, tri) = (
        Task::from_name("light-dark-2d").unwrap(),
        Task::from_name("triangulation").unwrap(),
    );
    let dvrl = |k| {
        let mut c = DvrlConfig::paper();
        (c.batch_size, c.sac.gradient_shards) = (64, k);
        let m = Dvrl::new(ld.clone(), c, 3, &d).unwrap();
        params_after_three_steps(m, |m| {
            (parameter_values(&m.actor), parameter_values(&m.critic))
        })
    };
    let dsmc = |k| {
        let mut c = DsmcConfig::paper();
        (c.batch_size, c.sac.gradient_shards) = (64, k);
        let m = Dsmc::new(ld.clone(), c, 3, &d).unwrap();
        params_after_three_steps(m, |m| {
            (parameter_values(&m.actor), parameter_values(&m.critic))
        })
    };
    let slac = |k| {
        let mut c = SlacConfig::paper();
        (c.batch_size, c.sac.gradient_shards) = (4, k);
        let m = Slac::new(tri.clone(), c, 3, &d).unwrap();
        params_after_three_steps(m, |m| {
            (parameter_values(&m.actor), parameter_values(&m.critic))
        })
    };
    for shards in [2usize, 3] {
        for (name, run) in [
            ("DVRL", &dvrl as &dyn Fn(usize) -> (Vec<f64>, Vec<f64>)),
            ("DualSMC", &dsmc),
            ("SLAC", &slac),
        ] {
            let (whole, split) = (run(1), run(shards));
            assert_close(
                &whole.0,
                &split.0,
                &format!("{name} actor, {shards} shards"),
            );
            assert_close(
                &whole.1,
                &split.1,
                &format!("{name} critic, {shards} shards"),
            );
        }
    }
}

/// Every parameter's gradient in `grads`, flattened in the module's visiting order.
/// [`grads_in_order`] of the hand-written passes' gradients.
fn fused_in_order<M: Module>(m: &M, grads: p3o::nets::fused::Grads, d: &Device) -> Vec<Vec<f64>> {
    grads_in_order(m, &grads.into_params(d))
}

fn grads_in_order<M: Module>(m: &M, grads: &burn::optim::GradientsParams) -> Vec<Vec<f64>> {
    struct V<'a>(&'a burn::optim::GradientsParams, Vec<Vec<f64>>);
    impl ModuleVisitor for V<'_> {
        fn visit_float<const D: usize>(&mut self, p: &Param<Tensor<D>>) {
            let g = self
                .0
                .get::<D>(p.id)
                .expect("a gradient for every parameter");
            self.1.push(values(g));
        }
    }
    let mut v = V(grads, Vec::new());
    m.visit(&mut v);
    v.1
}

/// `loss.backward()`'s gradient of every parameter of `m` (in visiting order) and the loss.
fn autodiff_grads<M: Module>(loss: Tensor<1>, m: &M) -> (Vec<Vec<f64>>, f64) {
    let value = scalar(&loss);
    let grads = burn::optim::GradientsParams::from_grads(loss.backward(), m);
    (grads_in_order(m, &grads), value)
}

/// Two gradient lists agree to f32 rounding: each parameter's largest difference is below
/// 1e-4 of its gradient's largest magnitude (plus 1e-7 absolute), and the loss values to
/// 1e-5 relative.
fn assert_same_gradients(
    what: &str,
    (fused, fused_value): (Vec<Vec<f64>>, f64),
    (autodiff, autodiff_value): (Vec<Vec<f64>>, f64),
) {
    assert!(
        (fused_value - autodiff_value).abs() <= 1e-5 * autodiff_value.abs().max(1.0),
        "{what}: loss {fused_value} vs autodiff {autodiff_value}"
    );
    assert_eq!(fused.len(), autodiff.len(), "{what}: parameter count");
    for (k, (f, a)) in fused.iter().zip(&autodiff).enumerate() {
        assert_eq!(f.len(), a.len(), "{what}: parameter {k}'s length");
        let scale = a.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        let worst = f
            .iter()
            .zip(a)
            .fold(0.0f64, |m, (x, y)| m.max((x - y).abs()));
        assert!(
            worst <= 1e-4 * scale + 1e-7,
            "{what}: parameter {k}: difference {worst:e} against gradients up to {scale:e}"
        );
        assert!(scale > 0.0, "{what}: parameter {k} has no gradient at all");
    }
}

/// Three episodes stored in `m` (seed 8) and three gradient steps taken, so that the
/// networks are not at their initialisation; returns the stream (9) the steps drew from.
fn trained_off_init<M: baselines::Method>(m: &mut M) -> envs::Rng {
    store_three_episodes(m, 8);
    let mut rng = stream(9, &[]);
    for _ in 0..3 {
        m.gradient_step(&mut rng).unwrap();
    }
    rng
}

/// DVRL's hand-written training passes (`baselines::fused`, the default path) against
/// burn's autodiff on the same networks, batch and noise: the critic loss and its
/// gradient with respect to every critic parameter, and the actor loss and its gradient
/// with respect to every actor parameter (with the current and, quirk Q1, the next
/// belief as the policy's input), on light-dark-2d and pendulum, with α = 0.2 and 0.05.
#[test]
fn fused_dvrl_gradients_equal_autodiff() {
    use baselines::features::time_column;
    use baselines::fused::{FusedActor, FusedCritic, ShardRows, actor_part, critic_part};
    let d = dev();
    for (name, alpha) in [("light-dark-2d", 0.2), ("pendulum", 0.05)] {
        let task = Task::from_name(name).unwrap();
        let mut config = DvrlConfig::paper();
        config.batch_size = 48;
        let mut dvrl = Dvrl::new(task.clone(), config, 7, &d).unwrap();
        let mut rng = trained_off_init(&mut dvrl);
        let batch = dvrl.buffer().sample(&mut rng, 48).unwrap();
        let noise = DvrlNoise::draw(&batch, task.action_dim(), &mut rng);
        let (n, m, da) = (batch.rows, batch.layout.particles, task.action_dim());
        let gamma = config.sac.gamma;

        // Autodiff, as `SacCore::update` runs it (one shard).
        let inputs = DvrlInputs::new(&task, &batch, &d);
        let eps = |v: &Vec<f32>| tensor2(v.clone(), n, da, &d);
        let critic = dvrl.critic.valid().train();
        let loss = dvrl_critic_loss(
            &inputs,
            &dvrl.actor.valid(),
            &critic,
            &dvrl.target,
            eps(&noise.next),
            gamma,
            alpha,
        )
        .loss;
        let auto_critic = autodiff_grads(loss, &critic);

        // The fused passes on the same rows.
        let features = BeliefFeatures::Dvrl.build(&task, &batch.particles, &batch.weights, m);
        let next_features =
            BeliefFeatures::Dvrl.build(&task, &batch.next_particles, &batch.next_weights, m);
        let (time, next_time) = (
            time_column(&batch.t, 0, task.horizon()),
            time_column(&batch.t, 1, task.horizon()),
        );
        let rows = ShardRows {
            n,
            features: &features,
            next_features: &next_features,
            policy_features: &features,
            next_policy_features: &next_features,
            action: &batch.action,
            time: &time,
            next_time: &next_time,
            reward: &batch.reward,
            done: &batch.done,
        };
        let (f_actor, f_critic, f_target) = (
            FusedActor::new(&dvrl.actor),
            FusedCritic::new(&dvrl.critic),
            FusedCritic::new(&dvrl.target),
        );
        let part = critic_part(
            &rows,
            &f_actor,
            &f_critic,
            &f_target,
            &noise.next,
            (gamma, alpha),
            1.0,
        );
        let fused_critic = (fused_in_order(&dvrl.critic, part.grads, &d), part.value);
        assert_same_gradients(&format!("{name} critic"), fused_critic, auto_critic);

        for next_belief in [false, true] {
            let actor = dvrl.actor.valid().train();
            let loss = dvrl_actor_loss(
                &inputs,
                &actor,
                &dvrl.critic.valid().train().no_grad(),
                eps(&noise.actor),
                alpha,
                next_belief,
            )
            .loss;
            let auto = autodiff_grads(loss, &actor);
            let part = actor_part(
                &rows,
                &f_actor,
                &f_critic,
                &noise.actor,
                alpha,
                next_belief,
                1.0,
            );
            let fused = (fused_in_order(&dvrl.actor, part.grads, &d), part.value);
            assert_same_gradients(
                &format!("{name} actor (next belief {next_belief})"),
                fused,
                auto,
            );
        }
    }
}

/// DualSMC's hand-written training passes (the default path: the DVRL step's parts with
/// the critic on drawn states and the policy on the particle sets) against burn's
/// autodiff on the same networks, batch, belief draws and noise: the critic loss (§6.2)
/// and its gradient with respect to every critic parameter, and the actor loss and its
/// gradient with respect to every actor parameter, on light-dark-2d and pendulum, with
/// α = 0.2 and 0.05, with the policy's particle sets resampled (the default) and raw
/// (quirk Q3).
#[test]
fn fused_dsmc_gradients_equal_autodiff() {
    use baselines::dsmc::{DsmcDraws, DsmcInputs, dsmc_actor_loss, dsmc_critic_loss};
    use baselines::features::time_column;
    use baselines::fused::{FusedActor, FusedCritic, actor_part, critic_part};
    let d = dev();
    for ((name, alpha), resample) in [("light-dark-2d", 0.2), ("pendulum", 0.05)]
        .into_iter()
        .zip([true, false])
    {
        let task = Task::from_name(name).unwrap();
        let mut config = DsmcConfig::paper();
        config.batch_size = 48;
        let mut dsmc = Dsmc::new(task.clone(), config, 7, &d).unwrap();
        let mut rng = trained_off_init(&mut dsmc);
        let batch = dsmc.buffer().sample(&mut rng, 48).unwrap();
        let draws = DsmcDraws::draw(&task, &batch, resample, &mut rng);
        let (n, da, gamma) = (batch.rows, task.action_dim(), config.sac.gamma);

        // Autodiff, as `SacCore::update` runs it (one shard).
        let inputs = DsmcInputs::new(&task, &batch, &draws, &d);
        let eps = |v: &Vec<f32>| tensor2(v.clone(), n, da, &d);
        let critic = dsmc.critic.valid().train();
        let loss = dsmc_critic_loss(
            &inputs,
            &dsmc.actor.valid(),
            &critic,
            &dsmc.target,
            eps(&draws.noise.next),
            gamma,
            alpha,
        )
        .loss;
        let auto_critic = autodiff_grads(loss, &critic);
        let actor = dsmc.actor.valid().train();
        let loss = dsmc_actor_loss(
            &inputs,
            &actor,
            &dsmc.critic.valid().train().no_grad(),
            eps(&draws.noise.actor),
            alpha,
        )
        .loss;
        let auto_actor = autodiff_grads(loss, &actor);

        // The fused passes on the same rows.
        let times = [
            time_column(&batch.t, 0, task.horizon()),
            time_column(&batch.t, 1, task.horizon()),
        ];
        let [critic_rows, actor_rows] = draws.shard_rows(&batch, &times, &(0..n));
        let (f_actor, f_critic, f_target) = (
            FusedActor::new(&dsmc.actor),
            FusedCritic::new(&dsmc.critic),
            FusedCritic::new(&dsmc.target),
        );
        let part = critic_part(
            &critic_rows,
            &f_actor,
            &f_critic,
            &f_target,
            &draws.noise.next,
            (gamma, alpha),
            1.0,
        );
        let fused = (fused_in_order(&dsmc.critic, part.grads, &d), part.value);
        assert_same_gradients(&format!("{name} DualSMC critic"), fused, auto_critic);
        let part = actor_part(
            &actor_rows,
            &f_actor,
            &f_critic,
            &draws.noise.actor,
            alpha,
            false,
            1.0,
        );
        let fused = (fused_in_order(&dsmc.actor, part.grads, &d), part.value);
        assert_same_gradients(&format!("{name} DualSMC actor"), fused, auto_actor);
    }
}

/// What two gradient steps of a learner produced: their statistics, the actor, critic and
/// target before and after them, and α after them.
type TwoSteps = (
    Vec<baselines::sac::StepStats>,
    (Vec<f64>, Vec<f64>, Vec<f64>),
    (Vec<f64>, Vec<f64>, Vec<f64>),
    f64,
);

/// Two steps on the fused and on the autodiff path agree: the losses and diagnostics
/// they report to f32 rounding, and the networks after them (the critic's Adam step
/// normalises each gradient entry, so entries whose gradient is at rounding level may
/// move differently: the check is on the parameters' mean absolute difference, against
/// the step's size).
fn assert_steps_agree(fused: TwoSteps, autodiff: TwoSteps) {
    for (k, (f, a)) in fused.0.iter().zip(&autodiff.0).enumerate() {
        for (what, x, y) in [
            ("critic loss", f.critic_loss, a.critic_loss),
            ("actor loss", f.actor_loss, a.actor_loss),
            ("entropy", f.entropy, a.entropy),
            ("mean Q", f.mean_q, a.mean_q),
            ("alpha", f.alpha, a.alpha),
        ] {
            assert!(
                (x - y).abs() <= 1e-4 * y.abs().max(1.0),
                "step {k}: {what} {x} (fused) vs {y} (autodiff)"
            );
        }
    }
    assert!((fused.3 - autodiff.3).abs() < 1e-9, "alpha after the steps");
    let mean_abs = |a: &[f64], b: &[f64]| {
        a.iter().zip(b).map(|(x, y)| (x - y).abs()).sum::<f64>() / a.len() as f64
    };
    for (what, before, f, a) in [
        ("actor", &fused.1.0, &fused.2.0, &autodiff.2.0),
        ("critic", &fused.1.1, &fused.2.1, &autodiff.2.1),
        ("target", &fused.1.2, &fused.2.2, &autodiff.2.2),
    ] {
        let moved = mean_abs(before, a);
        let apart = mean_abs(f, a);
        assert!(moved > 0.0, "{what} moved");
        assert!(
            apart < 1e-2 * moved,
            "{what}: the paths differ by {apart:e} on average, against a step of {moved:e}"
        );
    }
    assert_eq!(fused.1, autodiff.1, "the two learners start equal");
}

/// Three episodes stored in `m` (seed 12), then two gradient steps from stream 13: their
/// statistics, and `read(m)`'s (actor, critic, target) before and after them with α after.
fn two_steps<M: baselines::Method>(
    mut m: M,
    read: impl Fn(&M) -> ((Vec<f64>, Vec<f64>, Vec<f64>), f64),
) -> TwoSteps {
    store_three_episodes(&mut m, 12);
    let (before, _) = read(&m);
    let mut rng = stream(13, &[]);
    let stats: Vec<_> = (0..2).map(|_| m.gradient_step(&mut rng).unwrap()).collect();
    let (after, alpha) = read(&m);
    (stats, before, after, alpha)
}

/// A whole DVRL gradient step on the fused path and on the autodiff path, from the same
/// learner, batch and noise ([`assert_steps_agree`]).
#[test]
fn fused_and_autodiff_dvrl_steps_agree() {
    use baselines::fused::Gradients;
    let d = dev();
    let task = Task::from_name("light-dark-2d").unwrap();
    let run = |gradients| {
        let mut config = DvrlConfig::paper();
        (config.batch_size, config.gradients) = (64, gradients);
        config.sac.auto_alpha = true;
        let dvrl = Dvrl::new(task.clone(), config, 11, &d).unwrap();
        two_steps(dvrl, |m| {
            let nets = (flat(&m.actor), flat(&m.critic), flat(&m.target));
            (nets, m.core().alpha())
        })
    };
    assert_steps_agree(run(Gradients::Fused), run(Gradients::Autodiff));
}

/// Two whole DualSMC gradient steps (two shards, α tuned) on the fused and on the
/// autodiff path, from the same learner and stream ([`assert_steps_agree`]).
#[test]
fn fused_and_autodiff_dsmc_steps_agree() {
    use baselines::fused::Gradients;
    let d = dev();
    let task = Task::from_name("light-dark-2d").unwrap();
    let run = |gradients| {
        let mut config = DsmcConfig::paper();
        (config.batch_size, config.gradients) = (64, gradients);
        config.sac.auto_alpha = true;
        let dsmc = Dsmc::new(task.clone(), config, 11, &d).unwrap();
        two_steps(dsmc, |m| {
            let nets = (flat(&m.actor), flat(&m.critic), flat(&m.target));
            (nets, m.core().alpha())
        })
    };
    assert_steps_agree(run(Gradients::Fused), run(Gradients::Autodiff));
}

/// SLAC's hand-written passes (the default path: back-propagation through time of the
/// GRU encoder included) against burn's autodiff on the same networks, episodes, belief
/// draws and noise: the critic loss (§4.3) and its gradient with respect to every critic
/// parameter, and the actor loss (§4.4) and its gradient with respect to every actor
/// parameter, on light-dark-2d and pendulum, with α = 0.2 and 0.05; on light-dark-2d
/// also for every other encoder (Table 1's layout, the previous action as input).
#[test]
fn fused_slac_gradients_equal_autodiff() {
    use baselines::fused::{FusedCritic, FusedRecurrentActor};
    use baselines::slac::{SlacActorPass, SlacNoise, slac_actor_loss, slac_critic_loss};
    let d = dev();
    let cases = [
        ("light-dark-2d", 0.2, EncoderLayout::Reference, None),
        ("pendulum", 0.05, EncoderLayout::Reference, None),
        ("light-dark-2d", 0.2, EncoderLayout::Reference, Some(true)),
        ("light-dark-2d", 0.2, EncoderLayout::Appendix, None),
        ("pendulum", 0.05, EncoderLayout::Appendix, Some(false)),
    ];
    for (task_name, alpha, layout, uses_action) in cases {
        let name = format!("{task_name} ({layout:?}, action input {uses_action:?})");
        let task = Task::from_name(task_name).unwrap();
        let mut config = SlacConfig::paper();
        config.batch_size = 4;
        (config.encoder_layout, config.encoder_uses_action) = (layout, uses_action);
        let mut slac = Slac::new(task.clone(), config, 7, &d).unwrap();
        let mut rng = trained_off_init(&mut slac);
        let batch = slac.buffer().sample(&mut rng, 4).unwrap();
        let noise = SlacNoise::draw(&batch, task.action_dim(), &mut rng);
        let gamma = config.sac.gamma;
        // The same belief draws on both sides.
        let inputs = slac.inputs(&batch, &noise, &mut stream(10, &[]));
        let shard = slac.fused_batch(&batch, &noise, &mut stream(10, &[]));

        let critic = slac.critic.valid().train();
        let pass = SlacActorPass::new(&inputs, &slac.actor);
        let loss = slac_critic_loss(&inputs, &pass, &critic, &slac.target, gamma, alpha).loss;
        let auto_critic = autodiff_grads(loss, &critic);
        let f_actor = FusedRecurrentActor::new(&slac.actor);
        let (f_critic, f_target) = (
            FusedCritic::new(&slac.critic),
            FusedCritic::new(&slac.target),
        );
        let f_pass = shard.forward(&f_actor);
        let part = shard.critic_part(
            (&f_actor, &f_pass),
            (&f_critic, &f_target),
            (gamma, alpha),
            1.0,
        );
        let fused_critic = (fused_in_order(&slac.critic, part.grads, &d), part.value);
        assert_same_gradients(&format!("{name} SLAC critic"), fused_critic, auto_critic);

        let actor = slac.actor.valid().train();
        let pass = SlacActorPass::new(&inputs, &actor);
        let loss = slac_actor_loss(
            &inputs,
            &pass,
            &slac.critic.valid().train().no_grad(),
            alpha,
        )
        .loss;
        let auto = autodiff_grads(loss, &actor);
        let part = shard.actor_part((&f_actor, &f_pass), &f_critic, alpha, 1.0);
        let fused = (fused_in_order(&slac.actor, part.grads, &d), part.value);
        assert_same_gradients(&format!("{name} SLAC actor"), fused, auto);
    }
}

/// Two whole SLAC gradient steps (two shards, α tuned) on the fused and on the autodiff
/// path, from the same learner and stream ([`assert_steps_agree`]), with the reference
/// encoder and with the previous action as its input (the batch's action sequences).
#[test]
fn fused_and_autodiff_slac_steps_agree() {
    use baselines::fused::Gradients;
    let d = dev();
    let task = Task::from_name("light-dark-2d").unwrap();
    for uses_action in [None, Some(true)] {
        let run = |gradients| {
            let mut config = SlacConfig::paper();
            (config.batch_size, config.gradients) = (6, gradients);
            config.sac.auto_alpha = true;
            config.encoder_uses_action = uses_action;
            let slac = Slac::new(task.clone(), config, 11, &d).unwrap();
            two_steps(slac, |m| {
                let nets = (flat(&m.actor), flat(&m.critic), flat(&m.target));
                (nets, m.core().alpha())
            })
        };
        assert_steps_agree(run(Gradients::Fused), run(Gradients::Autodiff));
    }
}

/// With the previous action as encoder input, SLAC's training pass over a stored episode
/// sees what its behaviour policy saw while acting: slot `k` of the pass reads `z_k` and
/// `a_{k−1}` (zero at `k = 0`), so its means equal the frozen actor stepped along the
/// episode with the stored actions, and differ once the actions are shifted by one slot.
#[test]
fn slac_action_input_replays_the_behaviour_recursion() {
    use baselines::Method;
    use baselines::fused::FusedRecurrentActor;
    use baselines::slac::{FrozenRecurrentActor, SlacNoise};
    let d = dev();
    let task = Task::from_name("light-dark-2d").unwrap();
    let mut config = SlacConfig {
        encoder_uses_action: Some(true),
        ..SlacConfig::default()
    };
    config.sac.num_belief_particles = 8;
    let mut slac = Slac::new(task.clone(), config, 3, &d).unwrap();
    let mut behaviour = slac.behaviour();
    let ep = collect_episode(
        &task,
        8,
        &mut behaviour,
        &mut stream(4, &[0]),
        &mut stream(4, &[1]),
    )
    .unwrap();
    slac.store(&ep).unwrap();
    let mut rng = stream(5, &[]);
    let batch = slac.buffer().sample(&mut rng, 1).unwrap();
    let noise = SlacNoise::draw(&batch, task.action_dim(), &mut rng);
    let shard = slac.fused_batch(&batch, &noise, &mut rng);
    let pass = shard.forward(&FusedRecurrentActor::new(&slac.actor));
    let steps = ep.len();
    let da = task.action_dim();
    let frozen = FrozenRecurrentActor::new(&slac.actor);
    let f64s = |v: &[f32]| v.iter().map(|&x| x as f64).collect::<Vec<_>>();
    let replay = |shift: usize| {
        let mut carry = None;
        let mut means = Vec::new();
        for k in 0..=steps {
            let z = if k < steps {
                f64s(ep.record(k).obs)
            } else {
                f64s(ep.record(steps - 1).next_obs)
            };
            let prev = match k.checked_sub(1 + shift) {
                Some(j) => f64s(ep.record(j).action),
                None => vec![0.0; da],
            };
            let (c, m, _) = frozen.step(&z, &prev, carry.take(), 1);
            carry = Some(c);
            means.extend(m);
        }
        means
    };
    let max_diff = |want: &[f32]| {
        want.iter()
            .zip(&pass.heads.mean)
            .map(|(w, g)| (w - g).abs())
            .fold(0.0f32, f32::max)
    };
    assert_eq!(pass.heads.mean.len(), (steps + 1) * da);
    let aligned = max_diff(&replay(0));
    assert!(
        aligned < 1e-5,
        "the pass differs from the behaviour's recursion by {aligned}"
    );
    let shifted = max_diff(&replay(1));
    assert!(
        shifted > 1e-3,
        "a one-slot shift of the actions went unseen ({shifted})"
    );
}

#[path = "../../p3o/tests/support/reference_fixture.rs"]
mod reference_fixture;
use reference_fixture::{ReferenceFixture, assert_agrees_with, split_gru_cell, spread, welch_t};

/// Parameter gradients compared with a fixture group: both sides compute in float32, so
/// the tolerance is 1e-5 of the largest magnitude.
fn assert_grads(fx: &ReferenceFixture, group: &str, name: &str, got: Vec<f64>) {
    let want = fx.array(group, name);
    assert_eq!(got.len(), want.len(), "{group} {name}: lengths");
    let scale = want.iter().fold(1.0_f64, |m, x| m.max(x.abs()));
    let err = got
        .iter()
        .zip(&want)
        .map(|(g, w)| (g - w).abs())
        .fold(0.0, f64::max);
    assert!(
        err <= 1e-5 * scale,
        "{group} {name}: max error {err:e} (scale {scale}): {got:?} vs {want:?}"
    );
}

fn grad<const D: usize>(p: &Param<Tensor<D>>, grads: &burn::tensor::Gradients) -> Vec<f64> {
    values(p.val().grad(grads).expect("a gradient"))
}

fn grads_of_dense(
    fx: &ReferenceFixture,
    group: &str,
    name: &str,
    layer: &burn::nn::Linear,
    grads: &burn::tensor::Gradients,
) {
    assert_grads(
        fx,
        group,
        &format!("{name}/kernel"),
        grad(&layer.weight, grads),
    );
    let bias = layer.bias.as_ref().expect("a bias");
    assert_grads(fx, group, &format!("{name}/bias"), grad(bias, grads));
}

/// Every layer of `linears` (flax names relative to `group`) takes the fixture's
/// parameters, at the shape it was built with.
fn load_linears<'a>(
    fx: &ReferenceFixture,
    group: &str,
    linears: impl IntoIterator<Item = (String, &'a mut burn::nn::Linear)>,
) {
    for (name, layer) in linears {
        let device = layer.weight.val().device();
        *layer = fx.dense(group, &name, layer.weight.val().dims()[0], &device);
    }
}

/// The layers of a squashed-Gaussian decoder under their flax names: the reference's
/// `DualHeadMLPDecoder` at `prefix` (`Dense_0`, `Dense_1` the trunk, `Dense_2` the mean,
/// `Dense_3` the log-std).
fn decoder_layers<'a>(
    prefix: &str,
    decoder: &'a mut Decoder,
) -> Vec<(String, &'a mut burn::nn::Linear)> {
    let mut out: Vec<(String, &mut burn::nn::Linear)> = (decoder.trunk.layers.iter_mut())
        .enumerate()
        .map(|(k, l)| (format!("{prefix}/Dense_{k}"), l))
        .collect();
    out.push((format!("{prefix}/Dense_2"), &mut decoder.mean));
    out.push((format!("{prefix}/Dense_3"), &mut decoder.log_std));
    out
}

/// The critic heads under their flax names (`MLPDecoder_j/Dense_k`).
fn head_layers(critic: &mut baselines::sac::Critic) -> Vec<(String, &mut burn::nn::Linear)> {
    (critic.heads.iter_mut().enumerate())
        .flat_map(|(j, head)| {
            (head.layers.iter_mut().enumerate())
                .map(move |(k, l)| (format!("MLPDecoder_{j}/Dense_{k}"), l))
        })
        .collect()
}

/// Asserts a loss against the fixture's `key` and back-propagates it.
fn reference_loss(fx: &ReferenceFixture, key: &str, loss: Tensor<1>) -> burn::tensor::Gradients {
    assert_close(&[scalar(&loss)], &[fx.scalar(key)], key);
    loss.backward()
}

/// Checks the gradients of `layers` against the fixture's `group`.
fn layer_grads(
    fx: &ReferenceFixture,
    group: &str,
    layers: Vec<(String, &mut burn::nn::Linear)>,
    grads: &burn::tensor::Gradients,
) {
    for (name, layer) in layers {
        grads_of_dense(fx, group, &name, layer, grads);
    }
}

/// The fixture's transitions (`actions`, `time`, `rewards`, `done` of `b` rows) as the
/// losses read them.
fn reference_transitions(
    fx: &ReferenceFixture,
    task: &Task,
    b: usize,
    da: usize,
    d: &Device,
) -> baselines::sac::Transitions {
    let horizon = task.horizon() as f32;
    let time: Vec<f32> = fx.f32s("time").iter().map(|t| t / horizon).collect();
    baselines::sac::Transitions {
        action: tensor2(fx.f32s("actions"), b, da, d),
        time: tensor2(time.clone(), b, 1, d),
        next_time: tensor2(time.iter().map(|t| t + 1.0 / horizon).collect(), b, 1, d),
        reward: baselines::sac::tensor1(fx.f32s("rewards"), d),
        done: baselines::sac::tensor1(fx.f32s("done"), d),
    }
}

/// The belief actor's `(mean, log σ)` on `policy_input` and the critic's values on
/// `critic_input` with the stored actions and times, against the fixture's `mean`,
/// `log_std` and `q`.
fn assert_reference_outputs(
    fx: &ReferenceFixture,
    actor: &baselines::belief_actor::BeliefActor,
    critic: &baselines::sac::Critic,
    policy_input: Tensor<2>,
    critic_input: Tensor<2>,
    tr: &baselines::sac::Transitions,
) {
    let (mean, log_std) = actor.forward(policy_input);
    assert_close(&values(mean), &fx.field("mean"), "actor mean");
    assert_close(&values(log_std), &fx.field("log_std"), "actor log-std");
    let q = critic.forward(critic_input, tr.action.clone(), tr.time.clone());
    assert_close(&values(q), &fx.field("q"), "critic values");
}

/// SLAC with the networks of a fixture written by `slac_fixture.py` (their GRU history
/// policy, `encoder` and `decoder`, and twin state critics), at its sizes, on `config`
/// otherwise.
fn reference_slac(
    fx: &ReferenceFixture,
    mut config: SlacConfig,
    task: &Task,
    d: &Device,
) -> Slac<Task> {
    let (dz, ds, da) = (fx.size("d_obs"), fx.size("d_state"), fx.size("d_action"));
    config.sac.hidden = fx.size("hidden");
    config.sac.num_belief_particles = fx.size("particles");
    let hidden = config.sac.hidden;
    let mut slac = Slac::new(task.clone(), config, 0, d).unwrap();
    let recurrent = fx.sizes("recurrent");
    let mut encoder = p3o::nets::GruEncoderConfig::new(dz, da)
        .with_dense(fx.sizes("dense"))
        .with_d_embed(recurrent[0])
        .with_recurrent(recurrent.clone())
        .init(d);
    let pp = "policy_params";
    encoder.load_flax(|name| fx.array(pp, &format!("encoder/{name}")));
    let mut rng = stream(0, &[]);
    let h_out = *recurrent.last().unwrap();
    let mut decoder = Decoder::new(&mut rng, h_out, hidden, da, &config.sac, d);
    load_linears(fx, pp, decoder_layers("decoder", &mut decoder));
    slac.actor = baselines::slac::RecurrentActor { encoder, decoder };
    let critic_from = |group: &str| {
        let mut c = baselines::sac::Critic::new(&mut rng.clone(), ds, None, da, hidden, 2, d);
        load_linears(fx, group, head_layers(&mut c));
        c
    };
    slac.critic = critic_from("critic_params");
    slac.target = critic_from("target_params");
    slac
}

/// A belief actor (`features` of `particles`-particle beliefs) at the sizes of a fixture
/// written by `dvrl_fixture.py` or `dsmc_fixture.py`, with its `policy_params` (their
/// `PolicyNetwork`: the `DenseGeneral_0` encoder and `DualHeadMLPDecoder_0`).
fn reference_belief_actor(
    fx: &ReferenceFixture,
    task: &Task,
    features: BeliefFeatures,
    d: &Device,
) -> baselines::belief_actor::BeliefActor {
    let (m, da) = (fx.size("particles"), fx.size("d_action"));
    let config = SacConfig {
        hidden: fx.size("hidden"),
        ..SacConfig::default()
    };
    let width = features.width(task, m);
    let mut rng = stream(0, &[]);
    let encoding = fx.size("encoding");
    let mut actor =
        baselines::belief_actor::BeliefActor::new(&mut rng, width, encoding, da, &config, d);
    let mut layers: Vec<(String, &mut burn::nn::Linear)> =
        vec![("DenseGeneral_0".into(), &mut actor.encoder)];
    layers.extend(decoder_layers("DualHeadMLPDecoder_0", &mut actor.decoder));
    load_linears(fx, "policy_params", layers);
    actor
}

/// DVRL against the authors' JAX implementation on shared (perturbed) parameters and one
/// batch of five light-dark-2d transitions with four-particle beliefs: their
/// `PolicyNetwork` (a DenseGeneral over particles × [φ(x) ‖ w], the dual-head decoder,
/// the squashed log-std), their twin `CriticNetwork` (shared encoder, `t/T` input), the
/// loss of their `critic_train_step` (target critic, soft target, done mask) and of their
/// `policy_train_step` in its reference form (actor on the next belief, §8.3 Q1), with the
/// standard normals their samples used, and the gradient of each loss for every
/// parameter.
#[test]
fn dvrl_matches_the_reference_implementation() {
    let fx = ReferenceFixture::load("dvrl_reference.json");
    let task = Task::from_name("light-dark-2d").unwrap();
    let d = dev();
    let (b, m, d_a) = (fx.size("batch"), fx.size("particles"), fx.size("d_action"));
    assert_eq!(fx.size("horizon"), task.horizon());
    let width = BeliefFeatures::Dvrl.width(&task, m);
    let (mut actor, mut critic, target) =
        reference_belief_networks(&fx, &task, BeliefFeatures::Dvrl, &d);
    let decoder = "DualHeadMLPDecoder_0";

    let features = |x: &str, w: &str| {
        let f = BeliefFeatures::Dvrl.build(&task, &fx.f32s(x), &fx.f32s(w), m);
        tensor2(f, b, width, &d)
    };
    let inputs = DvrlInputs {
        features: features("particles", "weights"),
        next_features: features("next_particles", "next_weights"),
        transitions: reference_transitions(&fx, &task, b, d_a, &d),
    };

    let (policy_input, critic_input) = (inputs.features.clone(), inputs.features.clone());
    assert_reference_outputs(
        &fx,
        &actor,
        &critic,
        policy_input,
        critic_input,
        &inputs.transitions,
    );

    let (alpha, gamma) = (fx.scalar("alpha"), fx.scalar("gamma"));
    let eps = |key: &str| tensor2(fx.f32s(key), b, d_a, &d);
    let critic_loss = dvrl_critic_loss(
        &inputs,
        &actor,
        &critic,
        &target,
        eps("critic_eps"),
        gamma,
        alpha,
    );
    let grads = reference_loss(&fx, "critic_loss", critic_loss.loss);
    let encoder = critic.encoder.as_ref().expect("an encoder");
    grads_of_dense(&fx, "critic_grads", "DenseGeneral_0", encoder, &grads);
    layer_grads(&fx, "critic_grads", head_layers(&mut critic), &grads);

    let actor_loss = dvrl_actor_loss(&inputs, &actor, &critic, eps("policy_eps"), alpha, true);
    let grads = reference_loss(&fx, "policy_loss", actor_loss.loss);
    grads_of_dense(
        &fx,
        "policy_grads",
        "DenseGeneral_0",
        &actor.encoder,
        &grads,
    );
    layer_grads(
        &fx,
        "policy_grads",
        decoder_layers(decoder, &mut actor.decoder),
        &grads,
    );
}

/// SLAC against the authors' JAX implementation on shared (perturbed) parameters and a
/// batch of two whole light-dark-2d episodes (`tests/data/slac_reference.json`, from
/// `scripts/reference_parity/slac_fixture.py`): their GRU history actor with the dual-head
/// decoder, their twin state critic, the loss of their `critic_train_step` (target actions
/// from the actor one observation ahead, a sum over time of per-step means) and of their
/// `policy_train_step`, with the standard normals their samples used, and the gradient of
/// each loss for every parameter. The stored beliefs are one-hot, so the hidden-state draws
/// of both are the hot particle.
#[test]
fn slac_matches_the_reference_implementation() {
    use baselines::replay::Layout;
    use baselines::slac::{SlacActorPass, SlacNoise, slac_actor_loss, slac_critic_loss};
    let fx = ReferenceFixture::load("slac_reference.json");
    let task = Task::from_name("light-dark-2d").unwrap();
    let d = dev();
    let (nb, steps, m) = (fx.size("episodes"), fx.size("steps"), fx.size("particles"));
    let (dz, ds, da) = (fx.size("d_obs"), fx.size("d_state"), fx.size("d_action"));
    assert_eq!(steps, task.horizon() + 1);
    let mut slac = reference_slac(&fx, SlacConfig::default(), &task, &d);

    // The time-major batch: row k·B + b holds slot k of episode b.
    let (z, x, w) = (
        fx.f32s("observations"),
        fx.f32s("particles"),
        fx.f32s("weights"),
    );
    let slot = |v: &[f32], width: usize, k: usize| v[k * nb * width..(k + 1) * nb * width].to_vec();
    let range = |v: &[f32], width: usize, ks: std::ops::Range<usize>| {
        ks.flat_map(|k| slot(v, width, k)).collect::<Vec<f32>>()
    };
    let batch = Batch {
        layout: Layout::for_task(&task, m),
        rows: steps * nb,
        batch: nb,
        t: (0..steps)
            .flat_map(|k| std::iter::repeat_n(k, nb))
            .collect(),
        done: fx.f32s("done"),
        reward: fx.f32s("rewards"),
        action: fx.f32s("actions"),
        obs: range(&z, dz, 0..steps),
        next_obs: range(&z, dz, 1..steps + 1),
        particles: range(&x, m * ds, 0..steps),
        weights: range(&w, m, 0..steps),
        next_particles: range(&x, m * ds, 1..steps + 1),
        next_weights: range(&w, m, 1..steps + 1),
    };
    // The fixture's normals are time-major, the port's episode-major (row b·(T+1) + k).
    let episode_major = |v: Vec<f32>| {
        let mut out = vec![0.0; v.len()];
        for k in 0..steps {
            for b in 0..nb {
                let (from, to) = ((k * nb + b) * da, (b * steps + k) * da);
                out[to..to + da].copy_from_slice(&v[from..from + da]);
            }
        }
        out
    };
    let noise = SlacNoise {
        next: episode_major(fx.f32s("critic_eps")),
        actor: episode_major(fx.f32s("policy_eps")),
    };
    let inputs = slac.inputs(&batch, &noise, &mut stream(1, &[]));
    let (alpha, gamma) = (fx.scalar("alpha"), fx.scalar("gamma"));

    let pass = SlacActorPass::new(&inputs, &slac.actor);
    let critic_loss = slac_critic_loss(&inputs, &pass, &slac.critic, &slac.target, gamma, alpha);
    let grads = reference_loss(&fx, "critic_loss", critic_loss.loss);
    layer_grads(&fx, "critic_grads", head_layers(&mut slac.critic), &grads);

    let pass = SlacActorPass::new(&inputs, &slac.actor);
    let actor_loss = slac_actor_loss(&inputs, &pass, &slac.critic, alpha);
    let grads = reference_loss(&fx, "policy_loss", actor_loss.loss);
    let pg = "policy_grads";
    let encoder = &slac.actor.encoder;
    for (k, (layer, norm)) in encoder.dense.iter().zip(&encoder.norms).enumerate() {
        grads_of_dense(&fx, pg, &format!("encoder/Dense_{k}"), layer, &grads);
        let name = format!("encoder/LayerNorm_{k}");
        assert_grads(&fx, pg, &format!("{name}/scale"), grad(&norm.gamma, &grads));
        let beta = norm.beta.as_ref().expect("a LayerNorm bias");
        assert_grads(&fx, pg, &format!("{name}/bias"), grad(beta, &grads));
    }
    for (j, cell) in encoder.cells.iter().enumerate() {
        let split = split_gru_cell(
            &grad(&cell.input.weight, &grads),
            &grad(cell.input.bias.as_ref().expect("a bias"), &grads),
            &grad(&cell.hidden_gates.weight, &grads),
            cell.d_hidden,
        );
        for (name, got) in split {
            assert_grads(&fx, pg, &format!("encoder/GRUCell_{j}/{name}"), got);
        }
        let hn = format!("encoder/GRUCell_{j}/hn");
        grads_of_dense(&fx, pg, &hn, &cell.hidden_candidate, &grads);
    }
    let decoder = decoder_layers("decoder", &mut slac.actor.decoder);
    layer_grads(&fx, pg, decoder, &grads);
}

/// The policy, critic and target critic of a DVRL or DualSMC parity fixture
/// (`features` says which: `dvrl_fixture.py`'s twin `CriticNetwork` with its own
/// `DenseGeneral_0` encoder of the belief, or `dsmc_fixture.py`'s single-head state
/// critic), at the fixture's sizes, with its `policy_params`, `critic_params` and
/// `target_params`.
fn reference_belief_networks(
    fx: &ReferenceFixture,
    task: &Task,
    features: BeliefFeatures,
    d: &Device,
) -> (
    baselines::belief_actor::BeliefActor,
    baselines::sac::Critic,
    baselines::sac::Critic,
) {
    let (m, ds, da) = (
        fx.size("particles"),
        fx.size("d_state"),
        fx.size("d_action"),
    );
    let (encoding, hidden) = (fx.size("encoding"), fx.size("hidden"));
    let (input, encoder, heads) = match features {
        BeliefFeatures::Dvrl => (features.width(task, m), Some(encoding), 2),
        BeliefFeatures::Dsmc => (ds, None, 1),
    };
    let critic_from = |group: &str| {
        let mut rng = stream(1, &[]);
        let mut c = baselines::sac::Critic::new(&mut rng, input, encoder, da, hidden, heads, d);
        if let Some(encoder) = c.encoder.as_mut() {
            load_linears(fx, group, [("DenseGeneral_0".to_string(), encoder)]);
        }
        load_linears(fx, group, head_layers(&mut c));
        c
    };
    (
        reference_belief_actor(fx, task, features, d),
        critic_from("critic_params"),
        critic_from("target_params"),
    )
}

/// The hot particle of each of the first `rows` one-hot beliefs (particles `x`, `m × d_s`
/// per row; weights `w`, `m` per row): `rows × d_s` values, what every state draw from such
/// a belief returns.
fn hot_particles(x: &[f32], w: &[f32], rows: usize, m: usize, ds: usize) -> Vec<f32> {
    (0..rows)
        .flat_map(|i| {
            let hot = (0..m)
                .find(|&j| w[i * m + j] == 1.0)
                .expect("a one-hot belief");
            x[(i * m + hot) * ds..(i * m + hot + 1) * ds].to_vec()
        })
        .collect()
}

/// [`hot_particles`] of a fixture's batch of one-hot beliefs: `[B, d_s]`.
fn one_hot_states(fx: &ReferenceFixture, x: &str, w: &str, d: &Device) -> Tensor<2> {
    let (b, m, ds) = (fx.size("batch"), fx.size("particles"), fx.size("d_state"));
    tensor2(hot_particles(&fx.f32s(x), &fx.f32s(w), b, m, ds), b, ds, d)
}

/// DualSMC against the authors' JAX implementation on shared (perturbed) parameters and one
/// batch of five light-dark-2d transitions with one-hot four-particle beliefs
/// (`tests/data/dsmc_reference.json`, from `scripts/reference_parity/dsmc_fixture.py`):
/// their `PolicyNetwork` (a DenseGeneral over the particles and their unweighted mean, fed
/// the raw particles as the reference does, §8.3 Q3), their single state critic, the losses
/// of their `critic_train_step` and `policy_train_step` with the standard normals their
/// samples used, and the gradient of each loss for every parameter.
#[test]
fn dsmc_matches_the_reference_implementation() {
    use baselines::dsmc::{DsmcInputs, dsmc_actor_loss, dsmc_critic_loss};
    let fx = ReferenceFixture::load("dsmc_reference.json");
    let task = Task::from_name("light-dark-2d").unwrap();
    let d = dev();
    let (b, m, da) = (fx.size("batch"), fx.size("particles"), fx.size("d_action"));
    let width = BeliefFeatures::Dsmc.width(&task, m);
    let (mut actor, mut critic, target) =
        reference_belief_networks(&fx, &task, BeliefFeatures::Dsmc, &d);

    // One-hot beliefs: every state draw is the hot particle.
    let hot_states = |x: &str, w: &str| one_hot_states(&fx, x, w, &d);
    let features = |x: &str| {
        let f = BeliefFeatures::Dsmc.build(&task, &fx.f32s(x), &[], m);
        tensor2(f, b, width, &d)
    };
    let inputs = DsmcInputs {
        policy_features: features("particles"),
        next_policy_features: features("next_particles"),
        state: hot_states("particles", "weights"),
        next_state: hot_states("next_particles", "next_weights"),
        actor_state: hot_states("particles", "weights"),
        transitions: reference_transitions(&fx, &task, b, da, &d),
    };

    let (policy_input, critic_input) = (inputs.policy_features.clone(), inputs.state.clone());
    assert_reference_outputs(
        &fx,
        &actor,
        &critic,
        policy_input,
        critic_input,
        &inputs.transitions,
    );

    let (alpha, gamma) = (fx.scalar("alpha"), fx.scalar("gamma"));
    let eps = |key: &str| tensor2(fx.f32s(key), b, da, &d);
    let critic_loss = dsmc_critic_loss(
        &inputs,
        &actor,
        &critic,
        &target,
        eps("critic_eps"),
        gamma,
        alpha,
    );
    let grads = reference_loss(&fx, "critic_loss", critic_loss.loss);
    layer_grads(&fx, "critic_grads", head_layers(&mut critic), &grads);

    let actor_loss = dsmc_actor_loss(&inputs, &actor, &critic, eps("policy_eps"), alpha);
    let grads = reference_loss(&fx, "policy_loss", actor_loss.loss);
    grads_of_dense(
        &fx,
        "policy_grads",
        "DenseGeneral_0",
        &actor.encoder,
        &grads,
    );
    let decoder = decoder_layers("DualHeadMLPDecoder_0", &mut actor.decoder);
    layer_grads(&fx, "policy_grads", decoder, &grads);
}

/// DualSMC's SMC planner (§6.3) against the authors' `planner_run`, in distribution
/// (`tests/data/dsmc_planner_reference.json`, from
/// `scripts/reference_parity/dsmc_planner_fixture.py`): the networks of the DualSMC
/// fixture, one four-particle light-dark-2d belief whose weights trigger the adaptive
/// resampling at depth 0, P = 8 planner particles, K = 3 depths, and three cases:
/// their planner as it is (W⁰ = 1, the collapse of §6.4) against
/// `dsmc_unnormalised_planner_init`, and §6.4's fix W⁰ = 1/P (their `planner_init`
/// wrapped) from t = 10, from t = 28, where depth 3 meets the horizon and freezes, and
/// from t = T, where their done test `τ == T` never fires and the planner runs on the
/// terminal cost. The port runs with `past_horizon` (Q10) as the reference does; the
/// port's default done test `τ ≥ T` agrees with it from every start before T. The
/// port's `plan` runs as often as theirs did; for each action component, the mean and the
/// spread (Brown–Forsythe) of the returned actions must agree to Welch's |t| < 4. The
/// planner must also be visible: with the fix, the returned actions must differ from the
/// collapsed planner's (|t| > 4 on some statistic). The critics' output layers are
/// scaled by 10 in the fixture, so the advantages move the weights; light-dark's rewards
/// differ too little between planner particles over three depths to be seen here (the
/// `envs` tests check them).
#[test]
fn dsmc_planner_matches_the_reference_in_distribution() {
    use baselines::belief_actor::FrozenBeliefActor;
    use baselines::dsmc::{DsmcNets, PlannerConfig, plan};
    use baselines::sac::FrozenCritic;
    use rayon::prelude::*;
    let fx = ReferenceFixture::load("dsmc_planner_reference.json");
    let task = Task::from_name("light-dark-2d").unwrap();
    let d = dev();
    let (m, ds, da) = (
        fx.size("particles"),
        fx.size("d_state"),
        fx.size("d_action"),
    );
    let (actor, critic, target) = reference_belief_networks(&fx, &task, BeliefFeatures::Dsmc, &d);
    let nets = DsmcNets {
        task: &task,
        actor: FrozenBeliefActor::new(&actor),
        critic: FrozenCritic::new(&critic),
        target: FrozenCritic::new(&target),
        m,
    };
    let mut belief = envs::Beliefs::new(1, m, ds);
    {
        let b = belief.get_mut(0);
        b.particles.copy_from_slice(&fx.field("belief_particles"));
        for (lw, w) in b.log_weights.iter_mut().zip(fx.field("belief_weights")) {
            *lw = w.ln();
        }
    }
    let runs = fx.size("runs");
    let cases = fx.0["cases"].as_array().expect("the planner cases");
    let mut ours_by_case = Vec::new();
    for (c, case) in cases.iter().enumerate() {
        let start = case["start"].as_u64().expect("a start time") as usize;
        let normalised = case["normalised_init"].as_bool().expect("a flag");
        let cfg = PlannerConfig {
            particles: fx.size("planner_particles"),
            steps: fx.size("planner_steps"),
            gamma: fx.scalar("gamma"),
            alpha: fx.scalar("alpha"),
            unnormalised_init: !normalised,
            past_horizon: true,
            skip_collapsed: false,
        };
        let ours: Vec<Vec<f64>> = (0..runs as u64)
            .into_par_iter()
            .map(|k| {
                let mut rng = stream(17, &[c as u64, k]);
                plan(&task, belief.get(0), start, &nets, &cfg, &mut rng)
                    .unwrap()
                    .action
            })
            .collect();
        let theirs = case["actions"]
            .as_array()
            .expect("one summary per component");
        assert_eq!(theirs.len(), da, "case {c}: action components");
        for (j, summary) in theirs.iter().enumerate() {
            let a: Vec<f64> = ours.iter().map(|x| x[j]).collect();
            let what = format!("planner from t = {start}, W⁰ normalised {normalised}, a[{j}]");
            assert_agrees_with(&what, &a, summary);
        }
        ours_by_case.push((start, normalised, ours));
    }
    // The fix must change what the planner returns (same start, same belief).
    let (_, _, collapsed) = (ours_by_case.iter())
        .find(|(s, n, _)| *s == 10 && !n)
        .expect("the collapsed case");
    let (_, _, planned) = (ours_by_case.iter())
        .find(|(s, n, _)| *s == 10 && *n)
        .expect("the planned case");
    let visible = (0..da)
        .flat_map(|j| {
            let a: Vec<f64> = planned.iter().map(|x| x[j]).collect();
            let b: Vec<f64> = collapsed.iter().map(|x| x[j]).collect();
            [welch_t(&a, &b), welch_t(&spread(&a), &spread(&b))]
        })
        .fold(0.0_f64, |m, t| m.max(t.abs()));
    eprintln!("planned against collapsed, largest |t|: {visible:.2}");
    assert!(
        visible > 4.0,
        "with W⁰ = 1/P the planner's actions should differ from the collapsed planner's (largest |t| {visible:.2})"
    );
}

/// SLAC, DVRL and DualSMC with the networks of their parity fixtures
/// (`{slac,dvrl,dsmc}_reference.json`), at those fixtures' sizes, `eval_rollouts` rollouts
/// per evaluation, and DualSMC in reference mode (every quirk on: raw policy input,
/// collapsed planner with P = M, `planner_steps` depths): what the reference's evaluation
/// and collection run on the same weights.
fn reference_methods(
    task: &Task,
    eval_rollouts: usize,
    planner_steps: usize,
    d: &Device,
) -> (Slac<Task>, Dvrl<Task>, Dsmc<Task>) {
    let mut config = SlacConfig::default();
    config.sac.eval_rollouts = eval_rollouts;
    let slac = reference_slac(
        &ReferenceFixture::load("slac_reference.json"),
        config,
        task,
        d,
    );
    let sac_for = |net: &ReferenceFixture| SacConfig {
        hidden: net.size("hidden"),
        num_belief_particles: net.size("particles"),
        eval_rollouts,
        ..SacConfig::default()
    };
    let net = ReferenceFixture::load("dvrl_reference.json");
    let config = DvrlConfig {
        sac: sac_for(&net),
        encoder_dim: net.size("encoding"),
        ..DvrlConfig::default()
    };
    let mut dvrl = Dvrl::new(task.clone(), config, 0, d).unwrap();
    dvrl.actor = reference_belief_actor(&net, task, BeliefFeatures::Dvrl, d);
    let net = ReferenceFixture::load("dsmc_reference.json");
    let config = DsmcConfig {
        sac: sac_for(&net),
        encoder_dim: net.size("encoding"),
        num_planner_particles: net.size("particles"),
        num_planner_steps: planner_steps,
        quirks: baselines::Quirks::reference(),
        ..DsmcConfig::default()
    };
    let mut dsmc = Dsmc::new(task.clone(), config, 0, d).unwrap();
    (dsmc.actor, dsmc.critic, dsmc.target) =
        reference_belief_networks(&net, task, BeliefFeatures::Dsmc, d);
    (slac, dvrl, dsmc)
}

/// The three baselines' evaluations against the authors' `policy_evaluation`, in
/// distribution (`tests/data/baseline_eval_reference.json`, from
/// `scripts/reference_parity/baseline_eval_fixture.py`): deterministic light-dark-2d
/// rollouts of the SLAC, DVRL and DualSMC policies of the parity fixtures above (the
/// belief filter with as many particles as those policies read), T + 1 actions each and the
/// returns summed in the baselines' convention. Each method's own evaluation runs as many
/// rollouts as theirs did; the mean and the spread (Brown–Forsythe) of the returns must
/// agree to Welch's |t| < 4. DualSMC evaluates on the raw particles as the reference does
/// (`dsmc_raw_policy_input`, Q3).
#[test]
fn baseline_evaluations_match_the_reference_in_distribution() {
    use baselines::Method;
    let fx = ReferenceFixture::load("baseline_eval_reference.json");
    let task = Task::from_name("light-dark-2d").unwrap();
    assert_eq!(fx.scalar("horizon") as usize, task.horizon());
    let d = dev();
    let runs = fx.scalar("runs") as usize;
    let theirs = |name: &str| fx.0["methods"][name]["returns"].clone();
    let (slac, dvrl, dsmc) = reference_methods(&task, runs, 1, &d);
    let report = [
        ("SLAC", slac.evaluate(3, 0).unwrap().returns, theirs("slac")),
        ("DVRL", dvrl.evaluate(3, 1).unwrap().returns, theirs("dvrl")),
        (
            "DualSMC",
            dsmc.evaluate(3, 2).unwrap().returns,
            theirs("dsmc"),
        ),
    ];
    for (name, ours, theirs) in report {
        assert_eq!(ours.len(), runs, "{name}: rollouts");
        assert_agrees_with(&format!("{name}'s evaluation returns"), &ours, &theirs);
    }
}

/// The three baselines' episode collection against the authors' `pomdp_rollout`, in
/// distribution (`tests/data/baseline_collect_reference.json`, from
/// `scripts/reference_parity/baseline_collect_fixture.py`): light-dark-2d episodes of the
/// behaviour policies of the parity fixtures (SLAC's GRU on the observations, DVRL's policy
/// on the belief, DualSMC's planner as the reference runs it: W⁰ = 1, P = M, K = 2). Each
/// method's own behaviour actor collects as many episodes on the same weights; per episode
/// the return, the terminal reward, each action component's mean, the stored belief's mean
/// position, the stored weights' Σ w² and the first observation component's mean, each
/// averaged over the episode, must agree with theirs in mean and spread (Brown–Forsythe)
/// to Welch's |t| < 4. The stored times
/// and done flags must be `0..=T` and `1[t = T]` exactly, as the script checks theirs.
#[test]
fn baseline_collection_matches_the_reference_in_distribution() {
    use baselines::Method;
    use baselines::collect::collect_episode;
    use baselines::replay::Episode;
    let fx = ReferenceFixture::load("baseline_collect_reference.json");
    let task = Task::from_name("light-dark-2d").unwrap();
    let horizon = task.horizon();
    assert_eq!(fx.scalar("horizon") as usize, horizon);
    let d = dev();
    let runs = fx.scalar("runs") as usize;
    // Per-episode statistics, named as in the fixture.
    let statistics = |episode: &Episode| -> Vec<(&'static str, f64)> {
        let steps = episode.len();
        assert_eq!(steps, horizon + 1, "records per episode");
        let mean_over = |f: &dyn Fn(usize) -> f64| (0..steps).map(f).sum::<f64>() / steps as f64;
        let record = |t: usize| episode.record(t);
        for t in 0..steps {
            assert_eq!(record(t).t, t, "stored time");
            assert_eq!(
                record(t).done,
                if t == horizon { 1.0 } else { 0.0 },
                "done flag"
            );
        }
        let belief_mean = |t: usize, j: usize| {
            let r = record(t);
            let ds = r.particles.len() / r.weights.len();
            (r.weights.iter().enumerate())
                .map(|(m, &w)| f64::from(w) * f64::from(r.particles[m * ds + j]))
                .sum::<f64>()
        };
        vec![
            (
                "return",
                (0..steps).map(|t| f64::from(record(t).reward)).sum(),
            ),
            ("terminal_reward", f64::from(record(horizon).reward)),
            ("action_0", mean_over(&|t| f64::from(record(t).action[0]))),
            ("action_1", mean_over(&|t| f64::from(record(t).action[1]))),
            ("belief_x", mean_over(&|t| belief_mean(t, 0))),
            ("belief_y", mean_over(&|t| belief_mean(t, 1))),
            (
                "weight_concentration",
                mean_over(&|t| {
                    record(t)
                        .weights
                        .iter()
                        .map(|&w| f64::from(w).powi(2))
                        .sum()
                }),
            ),
            ("observation_0", mean_over(&|t| f64::from(record(t).obs[0]))),
        ]
    };
    fn episodes<M: Method>(method: &M, runs: usize) -> Vec<Episode> {
        let m = method.sac_config().num_belief_particles;
        (0..runs as u64)
            .map(|k| {
                let (mut env_rng, mut act_rng) = (stream(41, &[k]), stream(43, &[k]));
                let mut actor = method.behaviour();
                collect_episode(method.task(), m, &mut actor, &mut env_rng, &mut act_rng).unwrap()
            })
            .collect()
    }
    let planner_steps = fx.scalar("planner_steps") as usize;
    let (slac, dvrl, dsmc) = reference_methods(&task, 1, planner_steps, &d);
    let theirs = |name: &str| fx.0["methods"][name]["statistics"].clone();
    let report = [
        ("SLAC", episodes(&slac, runs), theirs("slac")),
        ("DVRL", episodes(&dvrl, runs), theirs("dvrl")),
        ("DualSMC", episodes(&dsmc, runs), theirs("dsmc")),
    ];
    for (name, episodes, theirs) in report {
        let episodes: Vec<_> = episodes.iter().map(statistics).collect();
        for (k, (stat, _)) in episodes[0].iter().enumerate() {
            let ours: Vec<f64> = episodes.iter().map(|e| e[k].1).collect();
            assert_agrees_with(
                &format!("{name}'s collection, {stat}"),
                &ours,
                &theirs[*stat],
            );
        }
    }
}

/// Three whole DVRL gradient steps against the authors' `gradient_step`
/// (`dvrl_reference.json`'s `steps`, from `dvrl_fixture.py`): on the DVRL fixture's
/// networks and batch, each step takes the critic's Adam step, then the actor's on the
/// just-updated critic, then the Polyak blend of the target (BASELINES.md §3.5), with
/// their optimisers (`optax.adam` at 3e-4 and 1e-3, ε = 1e-8; τ = 0.005) and the normals
/// their keys drew. After the three steps every parameter of the policy, the critic and
/// the target must equal theirs to float32 rounding, and must have moved.
#[test]
fn dvrl_gradient_steps_match_the_reference_implementation() {
    use baselines::dvrl::DvrlNoise;
    use baselines::replay::Layout;
    let fx = ReferenceFixture::load("dvrl_reference.json");
    let steps = ReferenceFixture(fx.0["steps"].clone());
    let task = Task::from_name("light-dark-2d").unwrap();
    let d = dev();
    let (b, m, da) = (fx.size("batch"), fx.size("particles"), fx.size("d_action"));
    let mut config = DvrlConfig {
        encoder_dim: fx.size("encoding"),
        ..DvrlConfig::default()
    };
    config.sac.hidden = fx.size("hidden");
    config.sac.num_belief_particles = m;
    config.sac.policy_lr = steps.scalar("policy_lr");
    config.sac.critic_lr = steps.scalar("critic_lr");
    config.sac.tau = steps.scalar("tau");
    config.sac.alpha = fx.scalar("alpha");
    config.sac.gamma = fx.scalar("gamma");
    config.quirks.dvrl_actor_next_belief = true; // the reference's actor loss (Q1)
    let mut dvrl = Dvrl::new(task.clone(), config, 0, &d).unwrap();
    (dvrl.actor, dvrl.critic, dvrl.target) =
        reference_belief_networks(&fx, &task, BeliefFeatures::Dvrl, &d);
    let before = (flat(&dvrl.actor), flat(&dvrl.critic), flat(&dvrl.target));

    let dz = task.obs_dim();
    let batch = Batch {
        layout: Layout::for_task(&task, m),
        rows: b,
        batch: b,
        t: fx.field("time").iter().map(|&t| t as usize).collect(),
        done: fx.f32s("done"),
        reward: fx.f32s("rewards"),
        action: fx.f32s("actions"),
        obs: vec![0.0; b * dz], // DVRL reads beliefs only
        next_obs: vec![0.0; b * dz],
        particles: fx.f32s("particles"),
        weights: fx.f32s("weights"),
        next_particles: fx.f32s("next_particles"),
        next_weights: fx.f32s("next_weights"),
    };
    let (critic_eps, policy_eps) = (steps.f32s("critic_eps"), steps.f32s("policy_eps"));
    let per_step = b * da;
    for k in 0..steps.scalar("count") as usize {
        let noise = DvrlNoise {
            next: critic_eps[k * per_step..(k + 1) * per_step].to_vec(),
            actor: policy_eps[k * per_step..(k + 1) * per_step].to_vec(),
        };
        dvrl.update_with(&batch, &noise).unwrap();
    }

    let check = |group: &str, name: &str, got: Vec<f64>| {
        let want = steps.array(group, name);
        assert_eq!(got.len(), want.len(), "{group} {name}: lengths");
        let err = got
            .iter()
            .zip(&want)
            .map(|(g, w)| (g - w).abs() / (1.0 + w.abs()))
            .fold(0.0, f64::max);
        assert!(
            err <= 2e-6,
            "{group} {name} after the steps: max error {err:e}"
        );
    };
    let dense = |group: &str, name: &str, layer: &burn::nn::Linear| {
        check(group, &format!("{name}/kernel"), values(layer.weight.val()));
        let bias = layer.bias.as_ref().expect("a bias");
        check(group, &format!("{name}/bias"), values(bias.val()));
    };
    dense("policy_params", "DenseGeneral_0", &dvrl.actor.encoder);
    for (name, layer) in decoder_layers("DualHeadMLPDecoder_0", &mut dvrl.actor.decoder) {
        dense("policy_params", &name, layer);
    }
    for (group, critic) in [
        ("critic_params", &mut dvrl.critic),
        ("target_params", &mut dvrl.target),
    ] {
        dense(
            group,
            "DenseGeneral_0",
            critic.encoder.as_ref().expect("an encoder"),
        );
        for (name, layer) in head_layers(critic) {
            dense(group, &name, layer);
        }
    }
    let moved = |a: &[f64], b: Vec<f64>| {
        a.iter()
            .zip(&b)
            .map(|(x, y)| (x - y).abs())
            .fold(0.0, f64::max)
    };
    let (actor_moved, critic_moved, target_moved) = (
        moved(&before.0, flat(&dvrl.actor)),
        moved(&before.1, flat(&dvrl.critic)),
        moved(&before.2, flat(&dvrl.target)),
    );
    eprintln!(
        "largest moves: actor {actor_moved:e}, critic {critic_moved:e}, target {target_moved:e}"
    );
    assert!(actor_moved > 1e-4 && critic_moved > 1e-3 && target_moved > 1e-4);
}

/// The settings of a run fixture written by `baseline_run_fixture.py` (`fx`) for the
/// networks of the parity fixture it names (`net`): sizes, loop counters, learning
/// rates, τ, α, γ, and one evaluation after the last counted episode, as theirs.
fn run_fixture_sac(fx: &ReferenceFixture, net: &ReferenceFixture, horizon: u64) -> SacConfig {
    let total = fx.scalar("total_time_steps") as u64;
    SacConfig {
        hidden: net.size("hidden"),
        num_belief_particles: fx.size("particles"),
        total_time_steps: total,
        buffer_size: fx.size("buffer_size"),
        learning_starts: fx.scalar("learning_starts") as u64,
        policy_lr: fx.scalar("policy_lr"),
        critic_lr: fx.scalar("critic_lr"),
        tau: fx.scalar("tau"),
        alpha: fx.scalar("alpha"),
        gamma: fx.scalar("gamma"),
        eval_rollouts: fx.size("eval_rollouts"),
        eval_every_episodes: (total - 1) / horizon, // counted episodes g = T, 2T, … < total
        ..SacConfig::default()
    }
}

/// `runs` short training runs of `baselines::train::train` on fresh methods from `fresh`
/// (seeds 500…) against the run fixture `fx` of the authors' driver loop, in
/// distribution: the final evaluation's mean return, the counted episodes' mean return,
/// the critic and actor losses averaged over the run, what `fixed` reads from the trained
/// method on the parity fixture's fixed transitions (the online and target critics' mean
/// value, the policy's mean `mean` and `log σ`), and the squared distance each network
/// moved (`parameters`: the policy's, the critic's and the target's flat parameters) must
/// agree with theirs in mean and spread (Brown–Forsythe) to Welch's |t| < 4. The reports
/// must come at step 0 and after the last episode, and the gradient steps must number `G`
/// per learning episode.
fn assert_short_runs_match<M: baselines::Method>(
    what: &str,
    fx: &ReferenceFixture,
    runs: u64,
    fresh: impl Fn() -> M,
    parameters: impl Fn(&mut M) -> [Vec<f64>; 3],
    fixed: impl Fn(&mut M) -> [f64; 4],
) {
    let names = [
        "return_final",
        "train_return",
        "critic_loss",
        "actor_loss",
        "q_fixed",
        "target_q_fixed",
        "policy_mean_fixed",
        "policy_log_std_fixed",
        "displacement_policy",
        "displacement_critic",
        "displacement_target",
    ];
    let squared_distance =
        |a: &[f64], b: &[f64]| -> f64 { a.iter().zip(b).map(|(x, y)| (x - y).powi(2)).sum() };
    let mut ours: Vec<Vec<f64>> = vec![Vec::new(); names.len()];
    for seed in 0..runs {
        let mut method = fresh();
        let (horizon, sac) = (method.horizon() as u64, *method.sac_config());
        let before = parameters(&mut method);
        let summary = baselines::train(&mut method, 500 + seed, &mut |_| {}).unwrap();
        let steps: Vec<u64> = summary.reports.iter().map(|r| r.step).collect();
        let last_episode = sac.eval_every_episodes;
        assert_eq!(
            steps,
            vec![0, last_episode * horizon],
            "{what}: evaluation steps"
        );
        let learning = (1..=last_episode)
            .filter(|e| e * horizon > sac.learning_starts)
            .count();
        let g = method.gradient_steps_per_episode();
        assert_eq!(
            summary.gradient_steps,
            (learning * g) as u64,
            "{what}: steps"
        );
        let last = summary.reports.last().unwrap();
        let diag = |k: &str| last.diagnostics.iter().find(|(n, _)| *n == k).unwrap().1;
        let after = parameters(&mut method);
        let run = [
            [
                last.average_return,
                diag("train_return"),
                diag("critic_loss"),
                diag("actor_loss"),
            ],
            fixed(&mut method),
        ];
        let moved = (0..3).map(|k| squared_distance(&before[k], &after[k]));
        for (k, v) in run.into_iter().flatten().chain(moved).enumerate() {
            ours[k].push(v);
        }
    }
    let theirs = &fx.0["statistics"];
    for (name, ours) in names.iter().zip(&ours) {
        assert_agrees_with(&format!("{what} run, {name}"), ours, &theirs[*name]);
    }
}

/// The mean of a tensor's values.
fn mean_value(t: Tensor<2>) -> f64 {
    let v = values(t);
    v.iter().sum::<f64>() / v.len() as f64
}

/// The three networks of DVRL or DualSMC, for loading and reading them.
type BeliefNetworks<'a> = (
    &'a mut baselines::belief_actor::BeliefActor,
    &'a mut baselines::sac::Critic,
    &'a mut baselines::sac::Critic,
);

/// A short-run check of DVRL or DualSMC (`features` says which) against the run fixture
/// `fixture` ([`assert_short_runs_match`], 64 runs): `new` builds the method from the run
/// settings and the parity fixture's networks; `networks` opens its policy, critic and
/// target, which are replaced by the parity fixture's and read after the run, on the
/// parity fixture's five fixed transitions (the critics on the belief features for
/// DVRL, on the one-hot beliefs' hot particles for DualSMC).
fn assert_short_belief_runs_match<M: baselines::Method<Task = Task>>(
    what: &str,
    fixture: &str,
    features: BeliefFeatures,
    new: impl Fn(&ReferenceFixture, &ReferenceFixture, SacConfig) -> M,
    networks: fn(&mut M) -> BeliefNetworks<'_>,
) {
    let fx = ReferenceFixture::load(fixture);
    let net = ReferenceFixture::load(fx.0["fixture"].as_str().expect("a fixture name"));
    let task = Task::from_name("light-dark-2d").unwrap();
    assert_eq!(fx.size("horizon"), task.horizon());
    let d = dev();
    let (m, da, b) = (
        fx.size("particles"),
        net.size("d_action"),
        net.size("batch"),
    );
    assert_eq!(net.size("particles"), m);
    let sac = run_fixture_sac(&fx, &net, task.horizon() as u64);
    let width = features.width(&task, m);
    let built = features.build(&task, &net.f32s("particles"), &net.f32s("weights"), m);
    let policy_input = tensor2(built, b, width, &d);
    let critic_input = match features {
        BeliefFeatures::Dvrl => policy_input.clone(),
        BeliefFeatures::Dsmc => one_hot_states(&net, "particles", "weights", &d),
    };
    let tr = reference_transitions(&net, &task, b, da, &d);
    let parameters = |method: &mut M| {
        let (actor, critic, target) = networks(method);
        [flat(&*actor), flat(&*critic), flat(&*target)]
    };
    let fixed = |method: &mut M| {
        let (actor, critic, target) = networks(method);
        let q = |c: &baselines::sac::Critic| {
            mean_value(c.forward(critic_input.clone(), tr.action.clone(), tr.time.clone()))
        };
        let (mean, log_std) = actor.forward(policy_input.clone());
        [
            q(&*critic),
            q(&*target),
            mean_value(mean),
            mean_value(log_std),
        ]
    };
    let fresh = || {
        let mut method = new(&fx, &net, sac);
        let (actor, critic, target) = reference_belief_networks(&net, &task, features, &d);
        let opened = networks(&mut method);
        (*opened.0, *opened.1, *opened.2) = (actor, critic, target);
        method
    };
    assert_short_runs_match(what, &fx, 64, fresh, parameters, fixed);
}

/// Whole short DVRL runs against the authors' driver loop, in distribution
/// (`tests/data/dvrl_run_reference.json`, from
/// `scripts/reference_parity/baseline_run_fixture.py dvrl`: 200 of their runs of
/// `experiments/dvrl_experiment.py`'s loop). From the DVRL fixture's networks, at the run
/// fixture's settings (a 100-transition queue that wraps, three random then four learning
/// light-dark-2d episodes of `G` steps each, large learning rates and τ, the reference's
/// actor loss), 64 runs must agree with theirs ([`assert_short_belief_runs_match`]).
#[test]
fn a_short_dvrl_run_matches_the_reference_in_distribution() {
    let new = |fx: &ReferenceFixture, net: &ReferenceFixture, sac| {
        let config = DvrlConfig {
            sac,
            encoder_dim: net.size("encoding"),
            batch_size: fx.size("batch_size"),
            num_batches: fx.size("num_batches"),
            quirks: baselines::Quirks::reference(), // the reference's actor loss (Q1)
            ..DvrlConfig::default()
        };
        let task = Task::from_name("light-dark-2d").unwrap();
        Dvrl::new(task, config, 0, &dev()).unwrap()
    };
    assert_short_belief_runs_match(
        "DVRL",
        "dvrl_run_reference.json",
        BeliefFeatures::Dvrl,
        new,
        |m| (&mut m.actor, &mut m.critic, &mut m.target),
    );
}

/// Whole short DualSMC runs against the authors' driver loop, in distribution
/// (`tests/data/dsmc_run_reference.json`, from
/// `scripts/reference_parity/baseline_run_fixture.py dsmc`: 200 of their runs of
/// `experiments/dsmc_experiment.py`'s loop), at the DVRL run's settings, from the
/// DualSMC fixture's networks, in reference mode as their code runs it (the collapsed
/// planner with P = M and K = 2 collects the learning episodes; the policy reads the raw
/// particles). Theirs runs the planner's simulations; ours skips them by default
/// (`skip_collapsed_planner`, BASELINES.md §6.4), so this also checks that the skip
/// leaves the training's law unchanged. 64 runs must agree with theirs
/// ([`assert_short_belief_runs_match`]).
#[test]
fn a_short_dsmc_run_matches_the_reference_in_distribution() {
    let new = |fx: &ReferenceFixture, net: &ReferenceFixture, sac| {
        let config = DsmcConfig {
            sac,
            encoder_dim: net.size("encoding"),
            batch_size: fx.size("batch_size"),
            num_batches: fx.size("num_batches"),
            num_planner_particles: fx.size("planner_particles"),
            num_planner_steps: fx.size("planner_steps"),
            quirks: baselines::Quirks::reference(),
            ..DsmcConfig::default() // the collapsed planner's simulations skipped (§6.4)
        };
        let task = Task::from_name("light-dark-2d").unwrap();
        Dsmc::new(task, config, 0, &dev()).unwrap()
    };
    assert_short_belief_runs_match(
        "DualSMC",
        "dsmc_run_reference.json",
        BeliefFeatures::Dsmc,
        new,
        |m| (&mut m.actor, &mut m.critic, &mut m.target),
    );
}

/// Whole short SLAC runs against the authors' driver loop, in distribution
/// (`tests/data/slac_run_reference.json`, from
/// `scripts/reference_parity/baseline_run_fixture.py slac`: 200 of their runs of
/// `experiments/slac_experiment.py`'s loop): from the SLAC fixture's networks, a queue of
/// ⌊100 / T⌋ = 3 whole episodes (it wraps), batches of 4 episodes, one random then twelve
/// learning light-dark-2d episodes of one gradient step each (their driver's), the DVRL
/// run's learning rates and τ. 64 runs must agree with theirs
/// ([`assert_short_runs_match`]); the networks are read on the SLAC fixture's two
/// episodes (the policy over their observation histories from the zero carry, the
/// critics on the hot particles of their one-hot beliefs with the stored actions).
#[test]
fn a_short_slac_run_matches_the_reference_in_distribution() {
    let fx = ReferenceFixture::load("slac_run_reference.json");
    let net = ReferenceFixture::load(fx.0["fixture"].as_str().expect("a fixture name"));
    let task = Task::from_name("light-dark-2d").unwrap();
    let horizon = task.horizon();
    assert_eq!(fx.size("horizon"), horizon);
    let d = dev();
    let (nb, steps, m) = (
        net.size("episodes"),
        net.size("steps"),
        net.size("particles"),
    );
    let (dz, ds, da) = (net.size("d_obs"), net.size("d_state"), net.size("d_action"));
    assert_eq!(fx.size("particles"), m);
    let config = SlacConfig {
        sac: run_fixture_sac(&fx, &net, horizon as u64),
        batch_size: fx.size("batch_size"),
        num_batches: fx.size("num_batches"),
        ..SlacConfig::default()
    };
    // The fixture is time-major: row k·B + b holds slot k of episode b.
    let (z, x, w) = (
        net.f32s("observations"),
        net.f32s("particles"),
        net.f32s("weights"),
    );
    let obs: Vec<f32> = (0..nb)
        .flat_map(|b| (0..steps).flat_map(move |k| (0..dz).map(move |j| (k, b, j))))
        .map(|(k, b, j)| z[(k * nb + b) * dz + j])
        .collect();
    let obs = Tensor::<1>::from_data(TensorData::new(obs, [nb * steps * dz]), &d)
        .reshape([nb, steps, dz]);
    let hot = hot_particles(&x, &w, steps * nb, m, ds);
    let state = tensor2(hot, steps * nb, ds, &d);
    let action = tensor2(net.f32s("actions"), steps * nb, da, &d);
    let time: Vec<f32> = (0..steps * nb)
        .map(|row| (row / nb) as f32 / horizon as f32)
        .collect();
    let time = tensor2(time, steps * nb, 1, &d);
    let parameters =
        |slac: &mut Slac<Task>| [flat(&slac.actor), flat(&slac.critic), flat(&slac.target)];
    let fixed = |slac: &mut Slac<Task>| {
        let q = |c: &baselines::sac::Critic| {
            mean_value(c.forward(state.clone(), action.clone(), time.clone()))
        };
        let (mean, log_std) = slac.actor.forward_sequence(obs.clone(), None);
        [
            q(&slac.critic),
            q(&slac.target),
            mean_value(mean),
            mean_value(log_std),
        ]
    };
    let fresh = || reference_slac(&net, config, &task, &d);
    assert_short_runs_match("SLAC", &fx, 64, fresh, parameters, fixed);
}
