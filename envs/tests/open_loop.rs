//! The best open-loop plan (`envs::open_loop`): its closed form against hand-derived values,
//! the reference's constant-action Monte-Carlo values, its own rollouts in the true
//! simulator, and first-order optimality.

use envs::open_loop::LinearQuadratic;
use envs::rollout::{EvalConfig, RewardConvention, evaluate};
use envs::{Pomdp, Task, TaskName, TaskOptions};

fn model(name: &str) -> LinearQuadratic {
    LinearQuadratic::from_task(&Task::from_name(name).unwrap()).unwrap()
}

#[test]
fn light_dark_model_is_read_off_exactly() {
    let m = model("light-dark-2d");
    // p' = p + 0.1 v, v' = v + ½·0.1²·100·a = v + 0.5 a (ENVIRONMENTS.md §5).
    let mut a = nalgebra::DMatrix::<f64>::identity(4, 4);
    a[(0, 2)] = 0.1;
    a[(1, 3)] = 0.1;
    assert!((&m.a - &a).abs().max() < 1e-15, "A = {}", m.a);
    let mut b = nalgebra::DMatrix::<f64>::zeros(4, 2);
    b[(2, 0)] = 0.5;
    b[(3, 1)] = 0.5;
    assert!((&m.b - &b).abs().max() < 1e-15, "B = {}", m.b);
    for (t, q) in m.q.iter().enumerate() {
        let w = if t >= 30 { 10.0 } else { 0.0 };
        let want = nalgebra::DMatrix::from_diagonal(&nalgebra::DVector::from_column_slice(&[
            w, w, 1e-3, 1e-3,
        ]));
        assert!((q - &want).abs().max() < 1e-15, "Q_{t} = {q}");
    }
    assert!((m.r[(0, 0)] - 1e-3).abs() < 1e-18 && m.r[(0, 1)].abs() < 1e-18);
    assert_eq!(m.horizon, 30);
}

#[test]
fn light_dark_noise_part_matches_the_hand_derived_variance() {
    // p_T = p_0 + 0.1·(T v_0 + Σ_j (T−1−j) e_j) + Σ_k e'_k, so per coordinate
    // Var p_T = 1 + T·1e-4 + 0.01·(T²·1e-8 + 0.01·Σ_{m=1}^{T−1} m²), and Var v_t = 1e-8 + 0.01 t.
    let t = 30.0_f64;
    let sum_m2 = (t - 1.0) * t * (2.0 * t - 1.0) / 6.0;
    let var_p = 1.0 + t * 1e-4 + 0.01 * (t * t * 1e-8 + 0.01 * sum_m2);
    let vel: f64 = (1..=30).map(|k| 1e-8 + 0.01 * k as f64).sum();
    let want = -(0.5 * 10.0 * 2.0 * var_p + 0.5 * 1e-3 * 2.0 * vel);
    let m = model("light-dark-2d");
    let d = m.expected_return(&[], RewardConvention::P3o).unwrap();
    assert!(
        (d.noise_part - want).abs() < 1e-12,
        "{} vs {want}",
        d.noise_part
    );
    let plan = m.open_loop_optimum(RewardConvention::P3o).unwrap();
    assert_eq!(plan.value.noise_part, d.noise_part);
    // The optimum pays 0.0149 to steer the mean from (2, 2) to the goal, within the box.
    assert!(
        (plan.value.expected_return - (-18.604_554_676)).abs() < 1e-6,
        "{:?}",
        plan.value
    );
    assert!(plan.max_abs_action < 1.0, "{}", plan.max_abs_action);
}

/// EVALUATION.md §8: the reference's evaluation loop with a constant action (4096
/// trajectories, key 0): mean and SEM at `c = 0` and `c = 0.5`. The closed form of each
/// constant plan must lie within 3 of the reference's standard errors.
#[test]
fn constant_plans_match_the_reference_monte_carlo() {
    for (name, refs) in [
        ("light-dark-2d", [(-59.279, 0.678), (-1679.385, 3.888)]),
        ("linear-2d", [(-29.969, 0.302), (-334.312, 1.237)]),
    ] {
        let m = model(name);
        for (c, (mean, sem)) in [0.0, 0.5].into_iter().zip(refs) {
            let plan = vec![vec![c; m.b.ncols()]; m.horizon];
            let v = m
                .expected_return(&plan, RewardConvention::P3o)
                .unwrap()
                .expected_return;
            assert!(
                (v - mean).abs() < 3.0 * sem,
                "{name}, c = {c}: closed form {v} vs reference {mean} ± {sem}"
            );
        }
    }
}

#[test]
fn the_plan_scores_its_closed_form_in_the_true_simulator() {
    for name in ["light-dark-2d", "linear-2d"] {
        let task = Task::from_name(name).unwrap();
        let m = LinearQuadratic::from_task(&task).unwrap();
        for convention in [RewardConvention::P3o, RewardConvention::Baseline] {
            let plan = m.open_loop_optimum(convention).unwrap();
            let cfg = EvalConfig {
                rollouts: 40_000,
                particles: 1,
                convention,
                ..Default::default()
            };
            let ev = evaluate(&task, &plan, &cfg, 7, 0).unwrap();
            let want = plan.value.expected_return;
            assert!(
                (ev.average_return - want).abs() < 4.0 * ev.return_sem,
                "{name} {convention:?}: simulated {} ± {} vs closed form {want}",
                ev.average_return,
                ev.return_sem
            );
        }
    }
}

#[test]
fn no_plan_near_the_optimum_does_better() {
    for name in ["light-dark-2d", "linear-2d"] {
        let m = model(name);
        let plan = m.open_loop_optimum(RewardConvention::P3o).unwrap();
        let best = plan.value.expected_return;
        let score = |actions: &[Vec<f64>]| {
            m.expected_return(actions, RewardConvention::P3o)
                .unwrap()
                .expected_return
        };
        assert_eq!(score(&plan.actions), best);
        // First order: each coordinate moved either way loses (the loss is quadratic).
        for t in 0..plan.actions.len() {
            for i in 0..plan.actions[t].len() {
                for delta in [-1e-3, 1e-3] {
                    let mut p = plan.actions.clone();
                    p[t][i] += delta;
                    let loss = best - score(&p);
                    assert!(loss > 0.0, "{name}: a_{t}[{i}] + {delta} gains {}", -loss);
                }
            }
        }
        // Whole-plan moves lose too.
        let mut g = envs::rng::stream(3, &[]);
        for _ in 0..20 {
            use rand::RngExt;
            let p: Vec<Vec<f64>> = plan
                .actions
                .iter()
                .map(|a| a.iter().map(|x| x + g.random_range(-0.1..0.1)).collect())
                .collect();
            assert!(score(&p) < best);
        }
    }
}

#[test]
fn the_baseline_convention_adds_the_start_cost_only() {
    for name in ["light-dark-2d", "linear-2d"] {
        let m = model(name);
        let p3o = m.open_loop_optimum(RewardConvention::P3o).unwrap();
        let base = m.open_loop_optimum(RewardConvention::Baseline).unwrap();
        assert_eq!(p3o.actions, base.actions);
        let q0 = &m.q[0];
        let start_cost =
            0.5 * m.init_mean.dot(&(q0 * &m.init_mean)) + 0.5 * (q0 * &m.init_cov).trace();
        let gap = p3o.value.expected_return - base.value.expected_return;
        assert!(
            (gap - start_cost).abs() < 1e-12,
            "{name}: {gap} vs {start_cost}"
        );
    }
}

#[test]
fn light_dark_trapezoidal_dynamics_are_linear_too() {
    let mut options = TaskOptions::default();
    options.light_dark.dynamics = envs::tasks::LightDarkDynamics::Trapezoidal;
    let task = Task::new(TaskName::LightDark2d, &options);
    let m = LinearQuadratic::from_task(&task).unwrap();
    // p' = p + 0.1 (v + 0.25 a): the position sees half the step's velocity change.
    assert!((m.b[(0, 0)] - 0.025).abs() < 1e-15, "B = {}", m.b);
    let plan = m.open_loop_optimum(RewardConvention::P3o).unwrap();
    let reference = model("light-dark-2d")
        .open_loop_optimum(RewardConvention::P3o)
        .unwrap();
    // The noise is the same; only the (tiny) steering cost can differ.
    assert_eq!(plan.value.noise_part, reference.value.noise_part);
    assert!((plan.value.mean_part - reference.value.mean_part).abs() < 1e-2);
}

#[test]
fn nonlinear_tasks_are_refused_by_name() {
    for name in ["pendulum", "cartpole", "triangulation"] {
        let task = Task::from_name(name).unwrap();
        let err = LinearQuadratic::from_task(&task).unwrap_err().to_string();
        assert!(
            err.contains(name) && err.contains("no closed-form open-loop optimum"),
            "{name}: {err}"
        );
        assert_eq!(task.name(), name);
    }
}

#[test]
fn a_plan_of_the_wrong_width_is_refused() {
    let m = model("light-dark-2d");
    let err = m
        .expected_return(&[vec![0.0]], RewardConvention::P3o)
        .unwrap_err()
        .to_string();
    assert!(err.contains("action dimension 2"), "{err}");
}
