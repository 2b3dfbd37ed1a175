//! Evaluation rollouts in the true simulator (EVALUATION.md §1, §2, §8).

use envs::rollout::{
    ActContext, ActionMode, ConstantPolicy, EvalConfig, Policy, PolicyInput, RewardConvention,
    evaluate,
};
use envs::{EnvError, Pomdp, Task, TaskName};

/// A reference Monte-Carlo value: (mean return, SEM).
type McRef = (f64, f64);

/// EVALUATION.md §8: the reference evaluation loop with a constant action `c`,
/// deterministic, 4096 trajectories, M = 32: (task, c, value at 0, value at c).
const REFERENCE: [(&str, f64, McRef, McRef); 5] = [
    ("pendulum", 0.5, (-485.437, 0.065), (-383.217, 0.077)),
    ("cartpole", 0.5, (-482.024, 0.102), (-1156.335, 0.301)),
    ("light-dark-2d", 0.5, (-59.279, 0.678), (-1679.385, 3.888)),
    (
        "triangulation",
        0.5,
        (-3221.307, 7.617),
        (-12753.602, 14.152),
    ),
    ("linear-2d", 0.5, (-29.969, 0.302), (-334.312, 1.237)),
];

#[test]
fn constant_policy_matches_reference_monte_carlo() {
    let cfg = EvalConfig {
        rollouts: 4096,
        particles: 32,
        ..Default::default()
    };
    for (name, c, at_zero, at_c) in REFERENCE {
        let task = Task::from_name(name).unwrap();
        for (value, (ref_mean, ref_sem)) in [(0.0, at_zero), (c, at_c)] {
            let policy = ConstantPolicy {
                action: vec![value; task.action_dim()],
            };
            let ev = evaluate(&task, &policy, &cfg, 0, 0).unwrap();
            let tol = 4.0 * (ev.return_sem.powi(2) + ref_sem * ref_sem).sqrt();
            assert!(
                (ev.average_return - ref_mean).abs() < tol,
                "{name}, a = {value}: {:.3} ± {:.3} vs reference {ref_mean} ± {ref_sem}",
                ev.average_return,
                ev.return_sem
            );
        }
    }
}

/// A task with its transition and initial noise switched off (observations stay noisy).
struct NoiseFree(Task);

impl Pomdp for NoiseFree {
    fn name(&self) -> &'static str {
        self.0.name()
    }
    fn state_dim(&self) -> usize {
        self.0.state_dim()
    }
    fn action_dim(&self) -> usize {
        self.0.action_dim()
    }
    fn obs_dim(&self) -> usize {
        self.0.obs_dim()
    }
    fn feature_dim(&self) -> usize {
        self.0.feature_dim()
    }
    fn horizon(&self) -> usize {
        self.0.horizon()
    }
    fn init_mean(&self) -> &[f64] {
        self.0.init_mean()
    }
    fn init_std(&self) -> &[f64] {
        &[0.0; 4][..self.0.state_dim()]
    }
    fn trans_mean(&self, s: &[f64], a: &[f64], out: &mut [f64]) {
        self.0.trans_mean(s, a, out)
    }
    fn trans_std(&self, _s: &[f64], _a: &[f64], out: &mut [f64]) {
        out.fill(0.0)
    }
    fn obs_mean(&self, s: &[f64], out: &mut [f64]) {
        self.0.obs_mean(s, out)
    }
    fn obs_std(&self, s: &[f64], out: &mut [f64]) {
        self.0.obs_std(s, out)
    }
    fn state_cost(&self, s: &[f64], t: usize) -> f64 {
        self.0.state_cost(s, t)
    }
    fn action_cost(&self, a: &[f64]) -> f64 {
        self.0.action_cost(a)
    }
    fn features(&self, s: &[f64], out: &mut [f64]) {
        self.0.features(s, out)
    }
    fn action_scale(&self) -> Option<&[f64]> {
        self.0.action_scale()
    }
}

/// The golden open-loop action sequence `a_t[k] = 0.8·sin(0.3t + k)`.
struct OpenLoop {
    dim: usize,
}

impl Policy for OpenLoop {
    type State = ();
    fn input(&self) -> PolicyInput {
        PolicyInput::History
    }
    fn start(&self, _batch: usize) {}
    fn act(&self, _: &mut (), ctx: &ActContext<'_>, actions: &mut [f64]) {
        for row in actions.chunks_exact_mut(self.dim) {
            for (k, a) in row.iter_mut().enumerate() {
                *a = 0.8 * (0.3 * ctx.step as f64 + k as f64).sin();
            }
        }
    }
}

/// With the noise off, the P3O-convention return of the open-loop sequence equals the
/// golden open-loop return of ENVIRONMENTS.md §9: this pins the reward indexing.
#[test]
fn p3o_convention_reproduces_golden_open_loop_returns() {
    let golden = [
        ("pendulum", -338.1784616010555),
        ("cartpole", -271.1973893206449),
        ("light-dark-2d", -281.5960671992188),
        ("triangulation", -5734.477441764024),
        ("linear-2d", -71.1677555708226),
    ];
    let cfg = EvalConfig {
        rollouts: 3,
        particles: 4,
        ..Default::default()
    };
    for (name, want) in golden {
        let task = NoiseFree(Task::from_name(name).unwrap());
        let ev = evaluate(
            &task,
            &OpenLoop {
                dim: task.action_dim(),
            },
            &cfg,
            1,
            0,
        )
        .unwrap();
        for r in &ev.returns {
            assert!(
                (r - want).abs() <= 1e-9 * want.abs(),
                "{name}: {r} vs {want}"
            );
        }
    }
}

/// EVALUATION.md §2: baseline return = P3O return − ℓ_0(s_0) − c(a_T), exactly, when the
/// state path does not depend on the convention (noise off, constant action).
#[test]
fn reward_conventions_differ_by_initial_state_and_final_action_cost() {
    for name in TaskName::ALL {
        let task = NoiseFree(Task::new(name, &Default::default()));
        let a = vec![0.3; task.action_dim()];
        let policy = ConstantPolicy { action: a.clone() };
        let p3o_cfg = EvalConfig {
            rollouts: 2,
            particles: 8,
            record_trajectories: true,
            ..Default::default()
        };
        let base_cfg = EvalConfig {
            convention: RewardConvention::Baseline,
            ..p3o_cfg
        };
        let p3o = evaluate(&task, &policy, &p3o_cfg, 5, 0).unwrap();
        let base = evaluate(&task, &policy, &base_cfg, 5, 0).unwrap();
        let offset = -task.state_cost(task.init_mean(), 0) - task.action_cost(&a);
        for (b, p) in base.returns.iter().zip(&p3o.returns) {
            assert!(
                (b - p - offset).abs() < 1e-9 * p.abs().max(1.0),
                "{name}: {b} − {p} ≠ {offset}"
            );
        }
        let (t, k, ds, da) = (task.horizon(), 2, task.state_dim(), task.action_dim());
        let tr = p3o.trajectories.as_ref().unwrap();
        assert_eq!(tr.states.len(), (t + 1) * k * ds);
        assert_eq!(tr.actions.len(), t * k * da);
        assert_eq!(tr.rewards.len(), t * k);
        let tb = base.trajectories.as_ref().unwrap();
        assert_eq!(tb.actions.len(), (t + 1) * k * da);
        assert_eq!(tb.rewards.len(), (t + 1) * k);
        assert_eq!(tb.states.len(), (t + 1) * k * ds);
        assert_eq!(p3o.belief_mean.len(), (t + 1) * ds);
        assert_eq!(p3o.belief_cov.len(), (t + 1) * ds * ds);
    }
}

/// A belief-based test policy: `a = tanh(−0.3·(weighted mean of the first d_a state
/// components) + σ·ε)`, using the resampled belief copy and the evaluator's noise.
struct BeliefFeedback {
    da: usize,
}

impl Policy for BeliefFeedback {
    type State = usize;
    fn input(&self) -> PolicyInput {
        PolicyInput::Belief { resample: true }
    }
    fn start(&self, _batch: usize) -> usize {
        0
    }
    fn act(&self, calls: &mut usize, ctx: &ActContext<'_>, actions: &mut [f64]) {
        *calls += 1;
        let ds = ctx.beliefs.dim();
        for (i, row) in actions.chunks_exact_mut(self.da).enumerate() {
            let mut mu = vec![0.0; ds];
            ctx.beliefs.get(i).mean(&mut mu);
            for (k, a) in row.iter_mut().enumerate() {
                let eps = ctx.noise.map_or(0.0, |n| n[i * self.da + k]);
                *a = (-0.3 * mu[k] + 0.5 * eps).tanh();
            }
        }
    }
}

fn with_threads<T: Send>(n: usize, f: impl FnOnce() -> T + Send) -> T {
    rayon::ThreadPoolBuilder::new()
        .num_threads(n)
        .build()
        .unwrap()
        .install(f)
}

#[test]
fn same_seed_is_bit_identical_with_one_and_two_threads() {
    let task = Task::from_name("light-dark-2d").unwrap();
    let policy = BeliefFeedback { da: 2 };
    for mode in [ActionMode::Deterministic, ActionMode::Stochastic] {
        let cfg = EvalConfig {
            rollouts: 257,
            particles: 32,
            mode,
            record_trajectories: true,
            ..Default::default()
        };
        let one = with_threads(1, || evaluate(&task, &policy, &cfg, 9, 3).unwrap());
        let two = with_threads(2, || evaluate(&task, &policy, &cfg, 9, 3).unwrap());
        assert_eq!(one, two, "{mode:?}");
        let other_seed = with_threads(2, || evaluate(&task, &policy, &cfg, 10, 3).unwrap());
        assert_ne!(one.returns, other_seed.returns);
    }
    let det = EvalConfig {
        rollouts: 64,
        ..Default::default()
    };
    let sto = EvalConfig {
        mode: ActionMode::Stochastic,
        ..det
    };
    let a = evaluate(&task, &policy, &det, 1, 0).unwrap();
    let b = evaluate(&task, &policy, &sto, 1, 0).unwrap();
    assert_ne!(
        a.returns, b.returns,
        "stochastic actions must use the noise"
    );
}

/// A policy whose output turns NaN at step 4.
struct Diverging;

impl Policy for Diverging {
    type State = ();
    fn input(&self) -> PolicyInput {
        PolicyInput::History
    }
    fn start(&self, _batch: usize) {}
    fn act(&self, _: &mut (), ctx: &ActContext<'_>, actions: &mut [f64]) {
        actions.fill(if ctx.step == 4 { f64::NAN } else { 0.1 });
    }
}

#[test]
fn nan_action_is_a_clear_error() {
    let task = Task::from_name("pendulum").unwrap();
    let err = evaluate(
        &task,
        &Diverging,
        &EvalConfig {
            rollouts: 8,
            ..Default::default()
        },
        0,
        0,
    )
    .unwrap_err();
    assert!(
        matches!(
            err,
            EnvError::NonFiniteAction {
                rollout: 0,
                step: 4,
                component: 0,
                ..
            }
        ),
        "{err:?}"
    );
    let msg = err.to_string();
    assert!(
        msg.contains("non-finite action") && msg.contains("step 4"),
        "{msg}"
    );
}

/// An observation that no particle can explain stops the evaluation with an error naming
/// the rollout and slot, instead of a NaN return.
#[test]
fn degenerate_belief_is_a_clear_error() {
    // Triangulation's reference bearing is NaN at x = y = 0: start every state there.
    struct AtOrigin(Task);
    impl Pomdp for AtOrigin {
        fn name(&self) -> &'static str {
            "at-origin"
        }
        fn state_dim(&self) -> usize {
            4
        }
        fn action_dim(&self) -> usize {
            1
        }
        fn obs_dim(&self) -> usize {
            1
        }
        fn feature_dim(&self) -> usize {
            4
        }
        fn horizon(&self) -> usize {
            3
        }
        fn init_mean(&self) -> &[f64] {
            &[0.0; 4]
        }
        fn init_std(&self) -> &[f64] {
            &[0.0; 4]
        }
        fn trans_mean(&self, s: &[f64], a: &[f64], out: &mut [f64]) {
            self.0.trans_mean(s, a, out)
        }
        fn trans_std(&self, s: &[f64], a: &[f64], out: &mut [f64]) {
            self.0.trans_std(s, a, out)
        }
        fn obs_mean(&self, s: &[f64], out: &mut [f64]) {
            self.0.obs_mean(s, out)
        }
        fn obs_std(&self, s: &[f64], out: &mut [f64]) {
            self.0.obs_std(s, out)
        }
        fn state_cost(&self, s: &[f64], t: usize) -> f64 {
            self.0.state_cost(s, t)
        }
        fn action_cost(&self, a: &[f64]) -> f64 {
            self.0.action_cost(a)
        }
        fn features(&self, s: &[f64], out: &mut [f64]) {
            self.0.features(s, out)
        }
        fn action_scale(&self) -> Option<&[f64]> {
            self.0.action_scale()
        }
    }
    let task = AtOrigin(Task::from_name("triangulation").unwrap());
    let policy = ConstantPolicy { action: vec![0.0] };
    let err = evaluate(
        &task,
        &policy,
        &EvalConfig {
            rollouts: 4,
            ..Default::default()
        },
        0,
        0,
    )
    .unwrap_err();
    let msg = err.to_string();
    assert!(
        msg.contains("degenerate belief") && msg.contains("rollout 0, slot 0"),
        "{msg}"
    );
}

#[test]
fn empty_evaluation_is_rejected() {
    let task = Task::from_name("pendulum").unwrap();
    let err = evaluate(
        &task,
        &ConstantPolicy { action: vec![0.0] },
        &EvalConfig {
            rollouts: 0,
            ..Default::default()
        },
        0,
        0,
    )
    .unwrap_err();
    assert!(err.to_string().contains("at least one rollout"), "{err}");
}

/// Belief policies that ask for it see an adaptively resampled copy (ESS ≥ 0.75·M at
/// every step); the others see the raw filter, whose ESS does drop below the threshold.
#[test]
fn belief_policies_get_a_resampled_copy_on_request() {
    struct MinEss(PolicyInput);
    impl Policy for MinEss {
        type State = f64;
        fn input(&self) -> PolicyInput {
            self.0
        }
        fn start(&self, _batch: usize) -> f64 {
            f64::INFINITY
        }
        fn act(&self, min_ratio: &mut f64, ctx: &ActContext<'_>, actions: &mut [f64]) {
            for b in ctx.beliefs.iter() {
                *min_ratio = min_ratio.min(b.ess() / b.len() as f64);
            }
            actions.fill(0.0);
        }
    }
    let task = Task::from_name("linear-2d").unwrap();
    let cfg = EvalConfig {
        rollouts: 16,
        ..Default::default()
    };
    for (resample, expect_resampled) in [(false, false), (true, true)] {
        // Run the evaluator through a wrapper that exposes the policy state at the end.
        struct Probe<'a>(&'a MinEss, std::sync::Mutex<f64>);
        impl Policy for Probe<'_> {
            type State = f64;
            fn input(&self) -> PolicyInput {
                self.0.input()
            }
            fn start(&self, batch: usize) -> f64 {
                self.0.start(batch)
            }
            fn act(&self, st: &mut f64, ctx: &ActContext<'_>, actions: &mut [f64]) {
                self.0.act(st, ctx, actions);
                *self.1.lock().unwrap() = *st;
            }
        }
        let inner = MinEss(PolicyInput::Belief { resample });
        let probe = Probe(&inner, std::sync::Mutex::new(f64::NAN));
        evaluate(&task, &probe, &cfg, 4, 0).unwrap();
        let min_ratio = *probe.1.lock().unwrap();
        assert_eq!(
            min_ratio >= 0.75 - 1e-12,
            expect_resampled,
            "resample = {resample}: min ESS/M = {min_ratio}"
        );
    }
}

/// A task whose observation dimension exceeds the samplers' stack buffers is refused with
/// an error naming that dimension, before any rollout runs (not a slice-index panic).
#[test]
fn a_task_too_wide_for_the_samplers_is_a_clear_error() {
    struct WideObs(Task);
    impl Pomdp for WideObs {
        fn name(&self) -> &'static str {
            "wide-obs"
        }
        fn state_dim(&self) -> usize {
            self.0.state_dim()
        }
        fn action_dim(&self) -> usize {
            self.0.action_dim()
        }
        fn obs_dim(&self) -> usize {
            envs::pomdp::MAX_DIM + 1
        }
        fn feature_dim(&self) -> usize {
            self.0.feature_dim()
        }
        fn horizon(&self) -> usize {
            self.0.horizon()
        }
        fn init_mean(&self) -> &[f64] {
            self.0.init_mean()
        }
        fn init_std(&self) -> &[f64] {
            self.0.init_std()
        }
        fn trans_mean(&self, s: &[f64], a: &[f64], out: &mut [f64]) {
            self.0.trans_mean(s, a, out)
        }
        fn trans_std(&self, s: &[f64], a: &[f64], out: &mut [f64]) {
            self.0.trans_std(s, a, out)
        }
        fn obs_mean(&self, _s: &[f64], out: &mut [f64]) {
            out.fill(0.0)
        }
        fn obs_std(&self, _s: &[f64], out: &mut [f64]) {
            out.fill(1.0)
        }
        fn state_cost(&self, s: &[f64], t: usize) -> f64 {
            self.0.state_cost(s, t)
        }
        fn action_cost(&self, a: &[f64]) -> f64 {
            self.0.action_cost(a)
        }
        fn features(&self, s: &[f64], out: &mut [f64]) {
            self.0.features(s, out)
        }
        fn action_scale(&self) -> Option<&[f64]> {
            self.0.action_scale()
        }
    }
    let task = WideObs(Task::from_name("pendulum").unwrap());
    let policy = ConstantPolicy { action: vec![0.0] };
    let cfg = EvalConfig {
        rollouts: 2,
        particles: 4,
        ..Default::default()
    };
    let msg = evaluate(&task, &policy, &cfg, 0, 0)
        .unwrap_err()
        .to_string();
    assert!(
        msg.contains("wide-obs") && msg.contains("observation dimension is 9"),
        "{msg}"
    );
}
