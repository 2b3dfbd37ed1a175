//! Tests of the nested SMC and of extraction against exact answers.

use super::SmcError;
use super::config::{ExtractConfig, Extraction, SmcConfig, TransMargWeights};
use super::engine::{Keys, tag};
use super::extract::{self, IndexPaths, Paths, trace, transition_marginal_log_prob};
use super::nested::{NestedRun, log_potential, nested_smc};
use super::testing::{EmaPolicy, LinearBeliefPolicy, ToyPomdp, ToyReward};
use crate::head;
use crate::policy::SmcPolicy;
use envs::resample::{categorical, normalise};
use envs::{Beliefs, Pomdp, ResampleWhen, Resampler, Rng, stream};

fn config(n: usize, m: usize, eta: f64, lambda: f64) -> SmcConfig {
    SmcConfig {
        num_history_particles: n,
        num_belief_particles: m,
        tempering: eta,
        slew_rate_penalty: lambda,
        ..SmcConfig::default()
    }
}

/// `a ~ N(0, 1)`: the linear belief policy with `W = 0, b = 0, ρ = 0`.
fn null_policy() -> LinearBeliefPolicy {
    LinearBeliefPolicy {
        w: vec![0.0],
        b: vec![0.0],
        rho: vec![0.0],
        squashed: false,
    }
}

fn ema(dz: usize, da: usize) -> EmaPolicy {
    EmaPolicy {
        alpha: 0.5,
        gain: -0.8,
        bias: 0.1,
        rho: vec![-0.5; da],
        obs_dim: dz,
        squashed: false,
    }
}

const NEG_A2: ToyReward = ToyReward {
    state: 0.0,
    action: 1.0,
    constant: 0.0,
};

#[test]
fn zero_tempering_gives_uniform_weights_and_zero_log_z() {
    let task = ToyPomdp::new(1, 1, 1, 5, NEG_A2);
    for seed in 0..5 {
        let run = nested_smc(&task, &ema(1, 1), &config(16, 4, 0.0, 0.0), seed, 0).unwrap();
        assert_eq!(run.log_z(), 0.0);
        for t in 0..=5 {
            assert!(run.run.log_weights[t].iter().all(|&x| x == 0.0));
            assert!(!run.run.resampled[t]);
            assert_eq!(
                run.run.ancestors[t],
                if t == 0 {
                    vec![0; 16]
                } else {
                    (0..16).collect()
                }
            );
            assert_eq!(run.diagnostics[t].log_z_increment, 0.0);
        }
    }
}

#[test]
fn constant_reward_gives_exact_log_z() {
    let reward = ToyReward {
        state: 0.0,
        action: 0.0,
        constant: 1.7,
    };
    let task = ToyPomdp::new(1, 1, 1, 3, reward);
    let run = nested_smc(&task, &ema(1, 1), &config(16, 4, 0.5, 0.0), 3, 0).unwrap();
    for t in 1..=3 {
        assert!((run.run.log_z_increments[t] - 0.5 * -1.7).abs() < 1e-14);
        assert!(
            run.run.states[t]
                .rewards
                .iter()
                .all(|&r| (r + 1.7).abs() < 1e-14)
        );
    }
    assert!((run.log_z() - (-2.55)).abs() < 1e-13, "{}", run.log_z());
}

#[test]
fn normaliser_is_unbiased() {
    // P3O.md §14.2: a ~ N(0, 1), R = −a², λ = 0 ⇒ Z = (1 + 2η)^{−T/2}.
    let task = ToyPomdp::new(1, 1, 1, 3, NEG_A2);
    let cfg = config(16, 4, 0.5, 0.0);
    let exact = 2f64.powf(-1.5);
    assert!((exact - 0.35355).abs() < 1e-5);
    assert_unbiased(&task, &cfg, exact);
}

/// Ẑ of the null policy over 20 000 seeds agrees with `exact` within 3 SEM.
fn assert_unbiased(task: &ToyPomdp, cfg: &SmcConfig, exact: f64) {
    assert_unbiased_over(task, cfg, exact, 0..20_000);
}

/// [`assert_unbiased`] over the given seeds.
fn assert_unbiased_over(task: &ToyPomdp, cfg: &SmcConfig, exact: f64, seeds: std::ops::Range<u64>) {
    let z: Vec<f64> = seeds
        .map(|seed| {
            nested_smc(task, &null_policy(), cfg, seed, 7)
                .unwrap()
                .log_z()
                .exp()
        })
        .collect();
    let (mean, sem) = envs::stats::mean_sem(&z);
    assert!(
        (mean - exact).abs() < 3.0 * sem,
        "mean {mean} ± {sem} vs {exact}"
    );
    assert!(sem < 0.002, "sem {sem}");
}

/// With the slew-rate penalty the normaliser still has a closed form: for `a_t ~ N(0, 1)`,
/// `R = −a²` and `a_0 = 0` before the first action,
/// `Z = E exp(−η Σ_t a_t² − ηλ Σ_t (a_t − a_{t−1})²) = det((1 + 2η) I + 2ηλ DᵀD)^{−1/2}`,
/// with `D` the `T × T` first-difference matrix (`DᵀD` tridiagonal: 2 on the diagonal but
/// 1 in the last entry, −1 beside it). This checks the potential's ancestor-indexed
/// previous action, which the λ = 0 oracle does not reach.
#[test]
fn normaliser_is_unbiased_with_the_slew_penalty() {
    let (eta, lambda, horizon) = (0.5, 0.5, 3);
    let task = ToyPomdp::new(1, 1, 1, horizon, NEG_A2);
    let cfg = config(16, 4, eta, lambda);
    // det of the symmetric tridiagonal matrix by its three-term recursion.
    let diag =
        |t: usize| 1.0 + 2.0 * eta + 2.0 * eta * lambda * if t + 1 < horizon { 2.0 } else { 1.0 };
    let off = 2.0 * eta * lambda;
    let (mut d_prev, mut d) = (1.0, diag(0));
    for t in 1..horizon {
        (d_prev, d) = (d, diag(t) * d - off * off * d_prev);
    }
    let exact = d.powf(-0.5);
    assert!((exact - 0.217571).abs() < 1e-6, "{exact}");
    assert_unbiased(&task, &cfg, exact);
    // §15's alternatives: both filters resampling at every step, the history
    // multinomially (D9), so every slot's previous action comes through drawn ancestors.
    // On other seeds than the adaptive check's: the same seeds draw the same actions, so
    // the two means would move together and not be two checks (on seeds 0..20 000 both
    // fall low, by 2.4 and 3.0 SEM; on 400 000 seeds from 100 000 they are off by −0.64
    // and +0.58 SEM).
    let every_step = SmcConfig {
        history_resampler: Resampler::Multinomial,
        history_resampling: ResampleWhen::EveryStep,
        belief_resampling: ResampleWhen::EveryStep,
        ..cfg
    };
    assert_unbiased_over(&task, &every_step, exact, 20_000..40_000);
}

/// `every-step` resampling (§15): every belief and the outer filter resample at every
/// step, the policy sees uniformly weighted beliefs, and the constant-reward oracle still
/// holds exactly.
#[test]
fn every_step_schedules_resample_at_every_step() {
    let reward = ToyReward {
        state: 0.0,
        action: 0.0,
        constant: 1.7,
    };
    let task = ToyPomdp::new(1, 1, 1, 3, reward);
    let smc = SmcConfig {
        history_resampling: ResampleWhen::EveryStep,
        belief_resampling: ResampleWhen::EveryStep,
        ..config(16, 4, 0.5, 0.0)
    };
    let policy = CheckedInput(null_policy());
    let run = nested_smc(&task, &policy, &smc, 3, 0).unwrap();
    assert!((run.log_z() - (-2.55)).abs() < 1e-13, "{}", run.log_z());
    for t in 1..=3 {
        assert!(run.run.resampled[t], "slot {t}");
        assert!(
            run.run.states[t].inner_resampled.iter().all(|&r| r),
            "slot {t}"
        );
        assert_eq!(run.diagnostics[t].inner_resampled_fraction, 1.0);
    }
    // Adaptive (the default) on the same run: the potentials are constant, so the
    // outer weights stay uniform and the outer filter never resamples.
    let adaptive = nested_smc(&task, &policy, &config(16, 4, 0.5, 0.0), 3, 0).unwrap();
    assert!(adaptive.run.resampled.iter().all(|&r| !r));
}

fn belief_1d(particles: &[f64], log_weights: &[f64]) -> Beliefs {
    let mut b = Beliefs::new(1, particles.len(), 1);
    let v = b.get_mut(0);
    v.particles.copy_from_slice(particles);
    v.log_weights.copy_from_slice(log_weights);
    b
}

#[test]
fn transition_marginal_oracle() {
    let mut task = ToyPomdp::new(1, 1, 1, 1, NEG_A2);
    task.trans_std = 0.5;
    let lw: Vec<f64> = [0.2f64, 0.3, 0.5].iter().map(|w| w.ln()).collect();
    let cur = belief_1d(&[0.0, 1.0, 2.0], &lw);
    let next = belief_1d(&[0.5, 1.7, 2.2], &[0.0; 3]);
    let f = |b: &Beliefs, form| {
        transition_marginal_log_prob(&task, next.get(0), b.get(0), &[0.4], form)
    };
    let norm = f(&cur, TransMargWeights::Normalised);
    assert!((norm - -3.456870583489607).abs() < 1e-12, "{norm}");
    let shifted: Vec<f64> = lw.iter().map(|x| x + 1.0).collect();
    let cur1 = belief_1d(&[0.0, 1.0, 2.0], &shifted);
    assert!((f(&cur1, TransMargWeights::Normalised) - -3.456870583489607).abs() < 1e-12);
    let reference = f(&cur1, TransMargWeights::Reference);
    assert!(
        (reference - -0.4568705834896069).abs() < 1e-12,
        "{reference}"
    );
}

#[test]
fn log_potential_oracle() {
    let reward = ToyReward {
        state: 1.0,
        action: 0.1,
        constant: 0.0,
    };
    let task = ToyPomdp::new(1, 1, 1, 1, reward);
    let lw: Vec<f64> = [0.5f64, 0.25, 0.25].iter().map(|w| w.ln()).collect();
    let b = belief_1d(&[0.5, 1.7, 2.2], &lw);
    let l = b.get(0).expected_reward(&task, &[0.4], 1);
    assert!((l - -2.0735).abs() < 1e-12, "{l}");
    let lg = log_potential(l, &[0.4], &[-0.1], 0.3, 0.05);
    assert!((lg - -0.6258).abs() < 1e-12, "{lg}");
}

/// Follow the stored ancestors from slot T down, as the reference test does.
fn ancestor_of(ancestors: &[Vec<usize>], n: usize, k: usize) -> usize {
    let mut idx = n;
    for slot in (k + 1..ancestors.len()).rev() {
        idx = ancestors[slot][idx];
    }
    idx
}

#[test]
fn genealogy_tracing_returns_the_stored_ancestors() {
    // §14.1 item 6 with random ancestors: N = 3, T = 3.
    let mut rng = stream(9, &[]);
    let ancestors: Vec<Vec<usize>> = (0..4)
        .map(|_| {
            (0..3)
                .map(|_| categorical(&[1.0 / 3.0; 3], &mut rng))
                .collect()
        })
        .collect();
    let paths = trace(&ancestors, &[0, 1, 2]);
    for n in 0..3 {
        for k in 0..=3 {
            assert_eq!(paths.get(k, n), ancestor_of(&ancestors, n, k));
        }
    }
    // On a real run: observations, actions and carries along traced paths are the
    // stored ones of the ancestors, and the carries equal a re-run of the encoder.
    let task = ToyPomdp::new(2, 2, 2, 6, NEG_A2);
    let policy = ema(2, 2);
    let run = nested_smc(&task, &policy, &config(3, 8, 2.0, 0.5), 11, 0).unwrap();
    assert!(
        run.run.resampled.iter().any(|&r| r),
        "the test needs resampling"
    );
    let cfg = ExtractConfig {
        method: Extraction::Tracing { resample: false },
        ..ExtractConfig::default()
    };
    let p = extract::extract(&task, &policy, &run, &SmcConfig::default(), &cfg, 1, 0).unwrap();
    assert_eq!(p.distinct(), 3);
    // Repeated final picks repeat whole paths: 5 paths, 3 distinct.
    let repeated =
        extract::Paths::from_indices(&run, trace(&run.run.ancestors, &[0, 0, 2, 2, 1]), false);
    assert_eq!((repeated.count(), repeated.distinct()), (5, 3));
    let carries = p.carries(&run);
    for n in 0..3 {
        let mut h = vec![0.0f32; 2];
        for k in 0..=6 {
            let a = ancestor_of(&run.run.ancestors, n, k);
            assert_eq!(&p.actions[(k * 3 + n) * 2..][..2], run.action(k, a));
            assert_eq!(
                &p.observations[(k * 3 + n) * 2..][..2],
                run.observation(k, a)
            );
            assert_eq!(&carries[(k * 3 + n) * 2..][..2], run.carry(k, a));
            assert_eq!(&carries[(k * 3 + n) * 2..][..2], &h[..]);
            let mut h2 = vec![0.0f32; 2];
            let mut mu = vec![0.0; 2];
            policy.forward(1, &h, run.observation(k, a), &[0.0], None, &mut h2, &mut mu);
            h = h2;
        }
    }
}

#[test]
fn shapes_and_finiteness() {
    // §14.1 item 4 (H = first two coordinates, reward −0.1·Σ(s² + a²)).
    let reward = ToyReward {
        state: 0.1,
        action: 0.1,
        constant: 0.0,
    };
    let task = ToyPomdp::new(3, 3, 2, 50, reward);
    let policy = ema(2, 3);
    let run = nested_smc(&task, &policy, &config(128, 64, 0.5, 0.0), 0, 0).unwrap();
    assert_eq!(run.run.states.len(), 51);
    assert_eq!(run.run.ancestors.len(), 51);
    assert_eq!(run.run.log_weights.len(), 51);
    for s in &run.run.states {
        assert_eq!(s.observations.len(), 128 * 2);
        assert_eq!(s.actions.len(), 128 * 3);
        assert_eq!(s.carries.len(), 128 * 2);
        assert_eq!(s.beliefs.count(), 128);
        assert_eq!(s.beliefs.particles().len(), 128 * 64 * 3);
        assert_eq!(s.beliefs.log_weights().len(), 128 * 64);
        assert!(s.beliefs.log_weights().iter().all(|x| x.is_finite()));
        assert!(s.observations.iter().all(|x| x.is_finite()));
    }
    for lw in &run.run.log_weights {
        assert_eq!(lw.len(), 128);
        assert!(lw.iter().all(|x| x.is_finite()));
    }
    assert!(run.log_z().is_finite());
    assert_eq!(run.diagnostics.len(), 51);
    let d = &run.diagnostics[10];
    assert!(d.mean_inner_ess > 0.0 && d.mean_inner_ess <= 64.0);
    assert!(d.outer_ess > 0.0 && d.outer_ess <= 128.0);
}

#[test]
fn same_seed_same_output_for_any_thread_count() {
    let task = envs::Task::from_name("light-dark-2d").unwrap();
    let policy = LinearBeliefPolicy {
        w: vec![-0.1, 0.0, 0.0, 0.0, 0.0, -0.1, 0.0, 0.0],
        b: vec![0.0, 0.0],
        rho: vec![-1.0, -1.0],
        squashed: true,
    };
    let recurrent = EmaPolicy {
        squashed: true,
        ..ema(2, 2)
    };
    let smc = config(32, 8, 0.2, 0.01);
    let go = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        pool.install(|| {
            let a = nested_smc(&task, &policy, &smc, 5, 2).unwrap();
            let b = nested_smc(&task, &recurrent, &smc, 5, 2).unwrap();
            let pa = extract::extract(&task, &policy, &a, &smc, &ExtractConfig::default(), 5, 2)
                .unwrap();
            let pb = extract::extract(&task, &recurrent, &b, &smc, &ExtractConfig::default(), 5, 2)
                .unwrap();
            let pairs = pa.belief_pairs(5, 2).unwrap();
            let log_z = a.log_z();
            (
                a.run.states,
                a.run.log_weights,
                log_z,
                b.run.states,
                pa.indices,
                pb.indices,
                pb.actions,
                pairs.beliefs,
            )
        })
    };
    assert_eq!(go(1), go(2));
}

struct NanPolicy;
impl SmcPolicy for NanPolicy {
    fn input_kind(&self) -> crate::policy::InputKind {
        crate::policy::InputKind::Recurrent
    }
    fn action_dim(&self) -> usize {
        1
    }
    fn input_dim(&self) -> usize {
        1
    }
    fn carry_dim(&self) -> usize {
        0
    }
    fn squashed(&self) -> bool {
        true
    }
    fn log_std(&self) -> Vec<f64> {
        vec![0.0]
    }
    fn forward(
        &self,
        rows: usize,
        _: &[f32],
        obs: &[f64],
        _prev_actions: &[f64],
        _: Option<&Beliefs>,
        _: &mut [f32],
        means: &mut [f64],
    ) {
        for r in 0..rows {
            means[r] = if r == 3 && obs[r].is_finite() {
                f64::NAN
            } else {
                0.0
            };
        }
    }
}

#[test]
fn errors_name_slot_and_particle() {
    let task = ToyPomdp::new(1, 1, 1, 3, NEG_A2);
    let err = nested_smc(&task, &NanPolicy, &config(8, 4, 0.5, 0.0), 0, 0).unwrap_err();
    assert!(
        matches!(
            err,
            SmcError::NonFiniteAction {
                slot: 1,
                particle: 3,
                ..
            }
        ),
        "{err:?}"
    );
    assert!(err.to_string().contains("slot 1, outer particle 3"));
    let mut degenerate = task.clone();
    degenerate.obs_std = 0.0;
    let err = nested_smc(&degenerate, &null_policy(), &config(8, 4, 0.5, 0.0), 0, 0).unwrap_err();
    assert!(matches!(err, SmcError::Belief { slot: 0, .. }), "{err:?}");
    assert!(err.to_string().contains("degenerate belief"), "{err}");
}

// ----- backward samplers against the exact backward kernel -------------------------------

/// Naive (unbatched) backward score of candidate `c` at slot `t` for the path `path`
/// (slots > t chosen): one policy row per replayed slot.
#[allow(clippy::too_many_arguments, clippy::needless_range_loop)]
fn naive_score<P: Pomdp, Pi: SmcPolicy>(
    task: &P,
    policy: &Pi,
    run: &NestedRun,
    smc: &SmcConfig,
    form: TransMargWeights,
    t: usize,
    c: usize,
    path: &[usize],
) -> f64 {
    let horizon = run.horizon();
    let rho = policy.log_std();
    let mut h = run.carry(t, c).to_vec();
    let mut z = run.observation(t, c).to_vec();
    let mut logp = 0.0;
    for k in t + 1..=horizon {
        let mut h2 = vec![0.0f32; h.len()];
        let mut mu = vec![0.0; run.action_dim];
        policy.forward(1, &h, &z, &[0.0], None, &mut h2, &mut mu);
        logp += head::log_prob(run.action(k, path[k]), &mu, &rho, policy.squashed());
        h = h2;
        z = run.observation(k, path[k]).to_vec();
    }
    let j = path[t + 1];
    let a = run.action(t + 1, j);
    let tm = transition_marginal_log_prob(
        task,
        run.run.states[t + 1].beliefs.get(j),
        run.run.states[t].beliefs.get(c),
        a,
        form,
    );
    let slew: f64 = a
        .iter()
        .zip(run.action(t, c))
        .map(|(x, y)| (x - y) * (x - y))
        .sum();
    logp + tm - smc.tempering * smc.slew_rate_penalty * slew
}

/// Exact slot-t conditional ∝ W_t(c)·exp(L(c)).
fn exact_conditional<P: Pomdp, Pi: SmcPolicy>(
    task: &P,
    policy: &Pi,
    run: &NestedRun,
    smc: &SmcConfig,
    form: TransMargWeights,
    t: usize,
    path: &[usize],
) -> Vec<f64> {
    let n = run.num_particles();
    let scores: Vec<f64> = (0..n)
        .map(|c| run.run.log_weights[t][c] + naive_score(task, policy, run, smc, form, t, c, path))
        .collect();
    let mut w = vec![0.0; n];
    normalise(&scores, &mut w);
    w
}

/// Probabilities of every index path (j_0, …, j_T), slot 0 fastest.
fn exact_path_distribution<P: Pomdp, Pi: SmcPolicy>(
    task: &P,
    policy: &Pi,
    run: &NestedRun,
    smc: &SmcConfig,
    form: TransMargWeights,
) -> Vec<f64> {
    let n = run.num_particles();
    let horizon = run.horizon();
    let cells = n.pow(horizon as u32 + 1);
    let w_final = run.run.weights(horizon);
    (0..cells)
        .map(|cell| {
            let path: Vec<usize> = (0..=horizon)
                .map(|k| (cell / n.pow(k as u32)) % n)
                .collect();
            let mut p = w_final[path[horizon]];
            for t in (0..horizon).rev() {
                p *= exact_conditional(task, policy, run, smc, form, t, &path)[path[t]];
            }
            p
        })
        .collect()
}

fn cell_of(paths: &IndexPaths, s: usize, n: usize) -> usize {
    (0..paths.slots)
        .map(|k| paths.get(k, s) * n.pow(k as u32))
        .sum()
}

/// Pearson chi-square of `paths` against `probs`, cells with expectation < 5 pooled;
/// returns (statistic, 99.9% quantile of its null distribution).
fn chi_square(paths: &IndexPaths, probs: &[f64], n: usize) -> (f64, f64) {
    let count = paths.count as f64;
    let mut observed = vec![0.0; probs.len()];
    for s in 0..paths.count {
        observed[cell_of(paths, s, n)] += 1.0;
    }
    let (mut stat, mut cells) = (0.0, 0usize);
    let (mut pooled_o, mut pooled_e) = (0.0, 0.0);
    for (o, p) in observed.iter().zip(probs) {
        let e = p * count;
        if e < 5.0 {
            pooled_o += o;
            pooled_e += e;
        } else {
            stat += (o - e) * (o - e) / e;
            cells += 1;
        }
    }
    if pooled_e > 0.0 {
        stat += (pooled_o - pooled_e).powi(2) / pooled_e.max(1e-300);
        cells += 1;
    }
    let df = (cells - 1) as f64;
    // Wilson–Hilferty with z = 3.09 (99.9%).
    let q = df * (1.0 - 2.0 / (9.0 * df) + 3.09 * (2.0 / (9.0 * df)).sqrt()).powi(3);
    (stat, q)
}

struct Tiny {
    task: ToyPomdp,
    policy: EmaPolicy,
    smc: SmcConfig,
    run: NestedRun,
}

fn tiny() -> Tiny {
    let mut task = ToyPomdp::new(1, 1, 1, 2, NEG_A2);
    task.trans_std = 1.5;
    let policy = EmaPolicy {
        alpha: 0.7,
        gain: -1.0,
        bias: 0.0,
        rho: vec![-0.3],
        obs_dim: 1,
        squashed: false,
    };
    let smc = SmcConfig {
        belief_resampler: Resampler::Multinomial,
        ..config(3, 2, 1.0, 1.0)
    };
    let run = nested_smc(&task, &policy, &smc, 21, 0).unwrap();
    Tiny {
        task,
        policy,
        smc,
        run,
    }
}

#[test]
fn ffbs_matches_the_exact_backward_kernel() {
    let tiny = tiny();
    for form in [TransMargWeights::Normalised, TransMargWeights::Reference] {
        let probs = exact_path_distribution(&tiny.task, &tiny.policy, &tiny.run, &tiny.smc, form);
        assert!((probs.iter().sum::<f64>() - 1.0).abs() < 1e-9);
        let keys = Keys {
            seed: 3,
            stage: tag::EXTRACT,
            iteration: 0,
        };
        let paths = extract::ffbs(
            &tiny.task,
            &tiny.policy,
            &tiny.run,
            &tiny.smc,
            form,
            30_000,
            &keys,
        )
        .unwrap();
        let (stat, q) = chi_square(&paths, &probs, 3);
        assert!(stat < q, "{form:?}: chi2 {stat} ≥ {q}");
    }
}

/// The MH step (plain and delayed acceptance, both eq. 14 forms) started from an exact
/// draw of the slot-t conditional must return an exact draw: the sampled index paths
/// follow the exact backward path distribution.
#[test]
fn mcmc_step_leaves_the_backward_conditional_invariant() {
    let tiny = tiny();
    let (task, policy, run, smc) = (&tiny.task, &tiny.policy, &tiny.run, &tiny.smc);
    for form in [TransMargWeights::Normalised, TransMargWeights::Reference] {
        let probs = exact_path_distribution(task, policy, run, smc, form);
        // The test is only informative if the conditional differs from the proposal W_t.
        let mut far = 0.0f64;
        for cell in 0..probs.len() {
            let path: Vec<usize> = (0..3).map(|k| (cell / 3usize.pow(k)) % 3).collect();
            let cond = exact_conditional(task, policy, run, smc, form, 0, &path);
            let w = run.run.weights(0);
            far = far.max(cond.iter().zip(&w).map(|(a, b)| (a - b).abs()).sum());
        }
        assert!(far > 0.3, "conditional too close to the proposal: {far}");
        let start = |_s: usize, t: usize, paths: &IndexPaths, rng: &mut Rng| {
            let s = _s;
            let path: Vec<usize> = (0..paths.slots)
                .map(|k| if k > t { paths.get(k, s) } else { 0 })
                .collect();
            categorical(
                &exact_conditional(task, policy, run, smc, form, t, &path),
                rng,
            )
        };
        for delayed in [false, true] {
            let keys = Keys {
                seed: 4 + delayed as u64,
                stage: tag::EXTRACT,
                iteration: 0,
            };
            let (paths, stats) = extract::mcmc_backward(
                task,
                policy,
                run,
                smc,
                form,
                delayed,
                30_000,
                &keys,
                Some(&start),
            )
            .unwrap();
            let (stat, q) = chi_square(&paths, &probs, 3);
            assert!(stat < q, "{form:?}, delayed {delayed}: chi2 {stat} ≥ {q}");
            assert!(stats.accepted.iter().sum::<usize>() > 1000, "{stats:?}");
            let proposals: usize = stats.proposals.iter().sum();
            assert!(stats.policy_rows <= 2 * proposals);
            if delayed {
                assert!(stats.policy_rows < 2 * proposals);
            } else {
                assert_eq!(stats.policy_rows, 2 * proposals);
            }
            // A sampler that always accepted (or never did) would fail: check that it
            // both moves and rejects.
            assert!(
                stats.move_rate() > 0.05 && stats.move_rate() < 0.95,
                "{stats:?}"
            );
        }
    }
}

/// Each chain starts from its path's genealogical parent (P3O.md §7.4): at every slot, the
/// paths whose particle is not the parent of their next particle are exactly the moves
/// the sampler accepted (`accepted` counts only proposals that differ from the parent).
/// A chain started anywhere else would leave more paths off the genealogy than it
/// accepted moves.
#[test]
fn mcmc_chains_start_from_the_genealogical_parent() {
    let tiny = tiny();
    let horizon = tiny.run.horizon();
    for delayed in [false, true] {
        let cfg = ExtractConfig {
            method: Extraction::Mcmc { mult: 400.0 },
            delayed_acceptance: delayed,
            ..ExtractConfig::default()
        };
        let p: Paths =
            extract::extract(&tiny.task, &tiny.policy, &tiny.run, &tiny.smc, &cfg, 0, 0).unwrap();
        assert_eq!(p.count(), 1200);
        assert_eq!(p.actions.len(), (horizon + 1) * 1200);
        assert!(p.indices.indices.iter().all(|&i| i < 3));
        let stats = p.stats.clone().unwrap();
        assert_eq!(stats.accepted.len(), horizon);
        for t in 0..horizon {
            let parents = &tiny.run.run.ancestors[t + 1];
            let off_genealogy = (0..p.count())
                .filter(|&s| p.indices.get(t, s) != parents[p.indices.get(t + 1, s)])
                .count();
            assert_eq!(
                off_genealogy, stats.accepted[t],
                "delayed {delayed}, slot {t}: {stats:?}"
            );
            assert!(stats.accepted[t] <= stats.proposals[t]);
        }
        assert!(
            stats.accepted.iter().sum::<usize>() > 100,
            "the check needs moves: {stats:?}"
        );
    }
}

/// The policy must read rows of the task's widths: a recurrent policy built for another
/// observation dimension, or a belief policy for another state dimension, is refused by
/// the SMC and by the extraction instead of reading its rows at the wrong offsets.
#[test]
fn a_policy_of_other_input_width_is_refused() {
    let task = ToyPomdp::new(2, 1, 2, 3, NEG_A2);
    let err = nested_smc(&task, &ema(1, 1), &config(8, 4, 0.5, 0.0), 0, 0).unwrap_err();
    assert!(
        err.to_string()
            .contains("observation dimension 1 differs from the task's 2"),
        "{err}"
    );
    let err = nested_smc(&task, &null_policy(), &config(8, 4, 0.5, 0.0), 0, 0).unwrap_err();
    assert!(
        err.to_string()
            .contains("belief state dimension 1 differs from the task's 2"),
        "{err}"
    );
    let run = nested_smc(&task, &ema(2, 1), &config(8, 4, 0.5, 0.0), 0, 0).unwrap();
    let err = extract::extract(
        &task,
        &ema(3, 1),
        &run,
        &config(8, 4, 0.5, 0.0),
        &ExtractConfig::default(),
        0,
        0,
    )
    .unwrap_err();
    assert!(err.to_string().contains("observation dimension 3"), "{err}");
}

#[test]
fn config_defaults_follow_the_spec() {
    let smc = SmcConfig::default();
    assert_eq!(smc.num_history_particles, 128);
    assert_eq!(smc.num_belief_particles, 32);
    assert_eq!(smc.tempering, 0.3);
    assert_eq!(smc.slew_rate_penalty, 0.05);
    // §15: both filters resample adaptively, the history systematically.
    assert_eq!(smc.history_resampler, Resampler::Systematic);
    assert_eq!(smc.history_resampling, ResampleWhen::Adaptive);
    assert_eq!(smc.belief_resampling, ResampleWhen::Adaptive);
    let ex = ExtractConfig::default();
    assert_eq!(ex.method.num_paths(128), 256);
    assert_eq!(ex.trans_marg_weights, TransMargWeights::Normalised);
    assert_eq!(Extraction::Tracing { resample: true }.num_paths(128), 128);
}

// ----- the generic engine on its own -------------------------------------------------------

/// `x_t ~ N(0, 1)` i.i.d., `G_t(x) = exp(−x²/2)`: `Z = 2^{−T/2}`.
struct GaussianPotential {
    n: usize,
    horizon: usize,
    keys: Keys,
}

impl super::FeynmanKac for GaussianPotential {
    type State = Vec<f64>;
    fn num_particles(&self) -> usize {
        self.n
    }
    fn horizon(&self) -> usize {
        self.horizon
    }
    fn m0(&self) -> Result<Vec<f64>, SmcError> {
        Ok(vec![0.0; self.n])
    }
    fn m(&self, t: usize, prev: &Vec<f64>, ancestors: &[usize]) -> Result<Vec<f64>, SmcError> {
        use rand::RngExt;
        let mut rng = self.keys.stream(&[t as u64, 99]);
        Ok(ancestors
            .iter()
            .map(|&a| 0.0 * prev[a] + rng.sample::<f64, _>(rand_distr::StandardNormal))
            .collect())
    }
    fn log_g(
        &self,
        _t: usize,
        _prev: &Vec<f64>,
        _ancestors: &[usize],
        new: &Vec<f64>,
        out: &mut [f64],
    ) -> Result<(), SmcError> {
        for (o, x) in out.iter_mut().zip(new) {
            *o = -0.5 * x * x;
        }
        Ok(())
    }
}

/// Checks the resampling rule on every step.
struct RuleChecker {
    n: usize,
    steps: usize,
    when: ResampleWhen,
}

impl super::Collector<Vec<f64>> for RuleChecker {
    fn collect(&mut self, info: &super::StepInfo<'_, Vec<f64>>) {
        if info.t > 0 {
            let due = match self.when {
                ResampleWhen::Adaptive => info.ess_before < 0.75 * self.n as f64,
                ResampleWhen::EveryStep => true,
            };
            assert_eq!(info.resampled, due);
        }
        self.steps += 1;
    }
}

#[test]
fn engine_normaliser_is_unbiased_and_resamples_by_the_ess_rule() {
    for (resampler, when) in [
        (Resampler::Systematic, ResampleWhen::Adaptive),
        (Resampler::Multinomial, ResampleWhen::Adaptive),
        (Resampler::Multinomial, ResampleWhen::EveryStep),
        (Resampler::Systematic, ResampleWhen::EveryStep),
    ] {
        let runs = 4000u64;
        let mut z = Vec::new();
        let mut any_resampled = false;
        for seed in 0..runs {
            let keys = Keys {
                seed,
                stage: 1,
                iteration: 0,
            };
            let model = GaussianPotential {
                n: 8,
                horizon: 4,
                keys,
            };
            let mut checker = RuleChecker {
                n: 8,
                steps: 0,
                when,
            };
            let run = super::engine::run(&model, resampler, when, &keys, &mut checker).unwrap();
            assert_eq!(checker.steps, 5);
            any_resampled |= run.resampled.iter().any(|&r| r);
            let sum: f64 = run.log_z_increments.iter().sum();
            assert!((sum - run.log_z).abs() < 1e-12);
            z.push(run.log_z.exp());
        }
        assert!(any_resampled);
        let (mean, sem) = envs::stats::mean_sem(&z);
        assert!(
            (mean - 0.25).abs() < 3.0 * sem,
            "{resampler:?} {when:?}: {mean} ± {sem}"
        );
    }
}

/// Wraps a belief policy and checks that every input belief passed the adaptive rule.
struct CheckedInput(LinearBeliefPolicy);

impl SmcPolicy for CheckedInput {
    fn input_kind(&self) -> crate::policy::InputKind {
        self.0.input_kind()
    }
    fn action_dim(&self) -> usize {
        self.0.action_dim()
    }
    fn input_dim(&self) -> usize {
        self.0.input_dim()
    }
    fn carry_dim(&self) -> usize {
        0
    }
    fn squashed(&self) -> bool {
        self.0.squashed()
    }
    fn log_std(&self) -> Vec<f64> {
        self.0.log_std()
    }
    fn forward(
        &self,
        rows: usize,
        carries: &[f32],
        observations: &[f64],
        prev_actions: &[f64],
        beliefs: Option<&Beliefs>,
        new_carries: &mut [f32],
        means: &mut [f64],
    ) {
        let b = beliefs.expect("beliefs");
        assert_eq!(b.count(), rows);
        for v in b.iter() {
            assert!(
                v.ess() >= 0.75 * v.len() as f64,
                "input belief not resampled"
            );
        }
        self.0.forward(
            rows,
            carries,
            observations,
            prev_actions,
            beliefs,
            new_carries,
            means,
        )
    }
}

#[test]
fn belief_policies_see_resampled_beliefs_and_get_training_pairs() {
    let reward = ToyReward {
        state: 0.5,
        action: 0.1,
        constant: 0.0,
    };
    let mut task = ToyPomdp::new(2, 1, 1, 4, reward);
    task.obs_std = 0.3; // sharp likelihoods: inner resampling is frequent
    let policy = CheckedInput(LinearBeliefPolicy {
        w: vec![-0.5, 0.0],
        b: vec![0.0],
        rho: vec![-1.0],
        squashed: false,
    });
    let smc = config(16, 16, 0.5, 0.1);
    let run = nested_smc(&task, &policy, &smc, 1, 0).unwrap();
    assert!(
        run.run.states[1..]
            .iter()
            .any(|s| s.inner_resampled.iter().any(|&r| r))
    );
    // Training pairs of §9.2 from traced paths.
    let cfg = ExtractConfig {
        method: Extraction::Tracing { resample: true },
        ..ExtractConfig::default()
    };
    let paths = extract::extract(&task, &policy, &run, &smc, &cfg, 1, 0).unwrap();
    let beliefs = paths.beliefs.as_ref().unwrap();
    assert_eq!(beliefs.len(), 5);
    let pairs = paths.belief_pairs(1, 0).unwrap();
    assert_eq!(pairs.beliefs.count(), 4 * 16);
    assert_eq!(pairs.actions.len(), 4 * 16);
    let mut fresh = 0;
    #[allow(clippy::needless_range_loop)]
    for k in 0..4 {
        for s in 0..16 {
            let row = k * 16 + s;
            assert_eq!(pairs.actions[row], paths.actions[(k + 1) * 16 + s]);
            let original = beliefs[k].get(s);
            let prepared = pairs.beliefs.get(row);
            assert!(prepared.ess() >= 0.75 * 16.0);
            if !original.needs_resampling() {
                assert_eq!(prepared.particles, original.particles);
                assert_eq!(prepared.log_weights, original.log_weights);
            } else {
                assert!(prepared.log_weights.iter().all(|&x| x == 0.0));
                fresh += 1;
            }
            // The path's belief at slot k is the stored belief of its particle.
            let j = paths.indices.get(k, s);
            assert_eq!(
                original.particles,
                run.run.states[k].beliefs.get(j).particles
            );
        }
    }
    assert!(fresh > 0, "no path belief needed the fresh resample");
}

#[test]
fn bounded_transition_marginal_stops_only_below_the_floor() {
    use rand::RngExt;
    let task = envs::Task::from_name("light-dark-2d").unwrap();
    let mut rng = stream(17, &[]);
    let mut early = 0;
    for trial in 0..200 {
        let mut cur = Beliefs::new(1, 16, 4);
        let mut next = Beliefs::new(1, 16, 4);
        for b in [&mut cur, &mut next] {
            let v = b.get_mut(0);
            for x in v.particles.iter_mut() {
                *x = 2.0 * rng.sample::<f64, _>(rand_distr::StandardNormal);
            }
            for lw in v.log_weights.iter_mut() {
                *lw = 5.0 + rng.sample::<f64, _>(rand_distr::StandardNormal);
            }
        }
        let a = [0.3, -0.2];
        for form in [TransMargWeights::Normalised, TransMargWeights::Reference] {
            let full = transition_marginal_log_prob(&task, next.get(0), cur.get(0), &a, form);
            let floor = full + (trial as f64 - 100.0);
            match extract::transition_marginal_bounded(
                &task,
                next.get(0),
                cur.get(0),
                &a,
                form,
                floor,
            ) {
                Some(v) => assert!((v - full).abs() < 1e-9 * full.abs().max(1.0)),
                None => {
                    assert!(full < floor, "stopped early although {full} ≥ {floor}");
                    early += 1;
                }
            }
        }
    }
    assert!(early > 0);
}
