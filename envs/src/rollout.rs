//! Evaluation of a policy in the true simulator (EVALUATION.md §1–§2).
//!
//! `K` independent rollouts (default 1024) run in lockstep: at every step the policy
//! chooses the actions of all rollouts in one batched call, then every rollout advances
//! its true state, draws its observation and steps its belief filter, in parallel over
//! rollouts with rayon. Rollout `k` of evaluation `e` draws every random number from the
//! stream `[EVAL, e, k]` under the run seed, in a fixed order, so the result is
//! bit-identical for any number of threads.
//!
//! Two reward conventions (EVALUATION.md §2):
//! * [`RewardConvention::P3o`]: `T` actions `a_0..a_{T−1}`, return
//!   `Σ_{t=1}^{T} R(s_t, a_{t−1}, t)`;
//! * [`RewardConvention::Baseline`]: `T+1` actions `a_0..a_T`, return
//!   `Σ_{t=0}^{T} R(s_t, a_t, t)` (the SAC baselines' convention).

use crate::belief::Beliefs;
use crate::error::EnvError;
use crate::pomdp::{MAX_DIM, Pomdp};
use crate::resample::Resampler;
use crate::rng::{self, Rng};
use crate::stats::mean_sem;
use rand::RngExt;
use rand_distr::StandardNormal;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// Which reward indexing the return uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum RewardConvention {
    /// `Σ_{t=1}^{T} R(s_t, a_{t−1}, t)`: P3O's objective.
    #[default]
    P3o,
    /// `Σ_{t=0}^{T} R(s_t, a_t, t)`: the baselines' episodes of `T+1` transitions.
    Baseline,
}

/// Whether the policy acts with its mean action or a sample.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ActionMode {
    /// The deterministic action (`tanh(μ)` for squashed policies, `μ` for linear ones).
    #[default]
    Deterministic,
    /// A sample from the policy, driven by the standard normals in [`ActContext::noise`].
    Stochastic,
}

/// What a policy conditions on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PolicyInput {
    /// The observation history (fed one observation per step; the policy keeps its own
    /// recurrent state in [`Policy::State`]).
    History,
    /// The current belief. With `resample`, the evaluator first applies one more
    /// adaptive systematic resampling to a *copy* of the belief (P3O's belief policies,
    /// EVALUATION.md §1); without, the raw weighted particles (the baselines).
    Belief {
        /// Resample a copy before feeding it.
        resample: bool,
    },
}

/// Everything a policy may look at when choosing the actions of a batch of rollouts.
#[derive(Debug)]
pub struct ActContext<'a> {
    /// Time slot `k` of the latest observation: the actions chosen are `a_k`.
    pub step: usize,
    /// Latest observation `z_k` of every rollout (`K × d_z`).
    pub observations: &'a [f64],
    /// Previous action `a_{k−1}` of every rollout (`K × d_a`, zeros at `k = 0`).
    pub prev_actions: &'a [f64],
    /// Belief after `z_k` of every rollout (resampled copy if the policy asked for it).
    pub beliefs: &'a Beliefs,
    /// Deterministic or stochastic actions.
    pub mode: ActionMode,
    /// With [`ActionMode::Stochastic`]: `K × d_a` standard normals drawn from each
    /// rollout's own stream, for the policy's reparameterised sample.
    pub noise: Option<&'a [f64]>,
}

/// A policy that can be evaluated: history-based or belief-based, batched over rollouts.
pub trait Policy: Sync {
    /// Per-batch recurrent state (e.g. GRU hidden states of all rollouts); `()` if none.
    type State: Send;
    /// What the policy conditions on.
    fn input(&self) -> PolicyInput;
    /// Fresh state for `batch` rollouts (reset at the start of each rollout).
    fn start(&self, batch: usize) -> Self::State;
    /// Write the actions `a_k` of all rollouts (`K × d_a`, normalised) into `actions`.
    fn act(&self, state: &mut Self::State, ctx: &ActContext<'_>, actions: &mut [f64]);
}

/// The same action at every step, for every rollout: the reference's check policy
/// (EVALUATION.md §8) and a simple default for examples.
#[derive(Debug, Clone, PartialEq)]
pub struct ConstantPolicy {
    /// The action (length `d_a`).
    pub action: Vec<f64>,
}

impl Policy for ConstantPolicy {
    type State = ();
    fn input(&self) -> PolicyInput {
        PolicyInput::History
    }
    fn start(&self, _batch: usize) -> Self::State {}
    /// # Panics
    /// If the action's length is not the task's action dimension (as far as the batch
    /// shows it: zero, or not dividing the batch's `K·d_a` actions).
    fn act(&self, _state: &mut (), _ctx: &ActContext<'_>, actions: &mut [f64]) {
        let d = self.action.len();
        assert!(
            d > 0 && actions.len().is_multiple_of(d),
            "ConstantPolicy: its action has length {d}, which does not fit the batch's {} \
             action values (it must have the task's action dimension)",
            actions.len()
        );
        for row in actions.chunks_exact_mut(d) {
            row.copy_from_slice(&self.action);
        }
    }
}

/// A [`Policy`] run as two halves of the batch on two threads (`rayon::join`) when the
/// batch has at least `min_rows` rows. burn runs one call on one core, so a network
/// policy's call over all rollouts leaves the second core idle; here each half is one
/// call on its own core. The split depends only on the batch size (never on the number
/// of threads), so a result does not depend on the machine. A row-wise policy gives
/// bit-identical actions; a network policy the same up to its matrix kernels' rounding
/// for a different row count.
#[derive(Debug, Clone, Copy)]
pub struct Halves<'a, P: ?Sized> {
    /// The policy.
    pub policy: &'a P,
    /// Smallest batch that is split.
    pub min_rows: usize,
}

/// [`Halves`]' state: the whole batch's, or each half's with the first half's size.
pub enum HalvesState<S> {
    /// Below `min_rows`: one state.
    Whole(S),
    /// Two halves: rows `0..h` and `h..`.
    Split(S, S, usize),
}

impl<P: Policy + ?Sized> Policy for Halves<'_, P> {
    type State = HalvesState<P::State>;
    fn input(&self) -> PolicyInput {
        self.policy.input()
    }
    fn start(&self, batch: usize) -> Self::State {
        if batch >= self.min_rows.max(2) {
            let h = batch / 2;
            HalvesState::Split(self.policy.start(h), self.policy.start(batch - h), h)
        } else {
            HalvesState::Whole(self.policy.start(batch))
        }
    }
    fn act(&self, state: &mut Self::State, ctx: &ActContext<'_>, actions: &mut [f64]) {
        let (s0, s1, h) = match state {
            HalvesState::Whole(s) => return self.policy.act(s, ctx, actions),
            HalvesState::Split(s0, s1, h) => (s0, s1, *h),
        };
        let k = ctx.beliefs.count();
        let (da, dz) = (actions.len() / k, ctx.observations.len() / k);
        let first: Vec<usize> = (0..h).collect();
        let second: Vec<usize> = (h..k).collect();
        let (b0, b1) = (ctx.beliefs.gather(&first), ctx.beliefs.gather(&second));
        let half = |beliefs, rows: std::ops::Range<usize>| ActContext {
            step: ctx.step,
            observations: &ctx.observations[rows.start * dz..rows.end * dz],
            prev_actions: &ctx.prev_actions[rows.start * da..rows.end * da],
            beliefs,
            mode: ctx.mode,
            noise: ctx.noise.map(|n| &n[rows.start * da..rows.end * da]),
        };
        let (c0, c1) = (half(&b0, 0..h), half(&b1, h..k));
        let (a0, a1) = actions.split_at_mut(h * da);
        rayon::join(
            || self.policy.act(s0, &c0, a0),
            || self.policy.act(s1, &c1, a1),
        );
    }
}

/// Evaluation settings (EVALUATION.md §1: 1024 rollouts, the run's `M`, deterministic).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EvalConfig {
    /// Number of rollouts `K`.
    pub rollouts: usize,
    /// Belief particles `M` per rollout.
    pub particles: usize,
    /// Deterministic or stochastic actions.
    pub mode: ActionMode,
    /// Reward indexing.
    pub convention: RewardConvention,
    /// Resampler of the belief filters (systematic in every reference evaluation).
    pub resampler: Resampler,
    /// Keep every rollout's states, actions and rewards in the result.
    pub record_trajectories: bool,
}

impl Default for EvalConfig {
    fn default() -> Self {
        Self {
            rollouts: 1024,
            particles: 32,
            mode: ActionMode::Deterministic,
            convention: RewardConvention::P3o,
            resampler: Resampler::Systematic,
            record_trajectories: false,
        }
    }
}

/// Per-rollout trajectories (only with [`EvalConfig::record_trajectories`]).
#[derive(Debug, Clone, PartialEq)]
pub struct Trajectories {
    /// True states, `(T+1) × K × d_s` (slot-major).
    pub states: Vec<f64>,
    /// Actions, `A × K × d_a` where `A` is the number of actions (T or T+1).
    pub actions: Vec<f64>,
    /// Rewards, `A × K`, in the order they were earned.
    pub rewards: Vec<f64>,
}

/// The outcome of an evaluation.
#[derive(Debug, Clone, PartialEq)]
pub struct Evaluation {
    /// Mean over rollouts of the undiscounted return.
    pub average_return: f64,
    /// Standard error of that mean (ddof = 1).
    pub return_sem: f64,
    /// Every rollout's return.
    pub returns: Vec<f64>,
    /// Belief mean averaged over rollouts, per slot `k = 0..T`: `(T+1) × d_s`.
    pub belief_mean: Vec<f64>,
    /// Belief covariance averaged over rollouts, per slot: `(T+1) × d_s × d_s`.
    pub belief_cov: Vec<f64>,
    /// State dimension (row width of `belief_mean`).
    pub state_dim: usize,
    /// Trajectories, if recorded.
    pub trajectories: Option<Trajectories>,
}

/// Per-rollout mutable state, kept in one struct so the parallel step zips few slices.
struct Rollout {
    rng: Rng,
    state: [f64; MAX_DIM],
    obs: [f64; MAX_DIM],
    ret: f64,
}

/// Evaluate `policy` on `task`: evaluation number `eval_index` of the run with `seed`.
pub fn evaluate<P, Pi>(
    task: &P,
    policy: &Pi,
    config: &EvalConfig,
    seed: u64,
    eval_index: u64,
) -> Result<Evaluation, EnvError>
where
    P: Pomdp + ?Sized,
    Pi: Policy + ?Sized,
{
    evaluate_split(task, policy, config, seed, eval_index, EVAL_SPLIT_ROWS)
}

/// Evaluations of at least this many rollouts call the policy as two [`Halves`] on two
/// threads (measured on the project's 2-core machine, `harness bench` on light-dark-2d:
/// P3O's recurrent evaluation of 1024 rollouts 0.73 s → 0.51 s, with identical returns).
pub const EVAL_SPLIT_ROWS: usize = 256;

/// [`evaluate`] with the policy split into [`Halves`] from `min_rows` rollouts on.
pub(crate) fn evaluate_split<P, Pi>(
    task: &P,
    policy: &Pi,
    config: &EvalConfig,
    seed: u64,
    eval_index: u64,
    min_rows: usize,
) -> Result<Evaluation, EnvError>
where
    P: Pomdp + ?Sized,
    Pi: Policy + ?Sized,
{
    let policy = &Halves { policy, min_rows };
    let (k, m) = (config.rollouts, config.particles);
    if k == 0 || m == 0 {
        return Err(EnvError::InvalidConfig(format!(
            "evaluation needs at least one rollout and one particle (got rollouts = {k}, particles = {m})"
        )));
    }
    crate::pomdp::check_dimensions(task)?;
    let (ds, da, dz, horizon) = (
        task.state_dim(),
        task.action_dim(),
        task.obs_dim(),
        task.horizon(),
    );
    let n_actions = match config.convention {
        RewardConvention::P3o => horizon,
        RewardConvention::Baseline => horizon + 1,
    };
    let where_ = |r: usize, t: usize| move || format!("evaluation rollout {r}, slot {t}");

    // Slot 0: s_0, z_0 and the initial belief of every rollout.
    let mut rollouts: Vec<Rollout> = (0..k as u64)
        .map(|r| Rollout {
            rng: rng::stream(seed, &[rng::tag::EVAL, eval_index, r]),
            state: [0.0; MAX_DIM],
            obs: [0.0; MAX_DIM],
            ret: 0.0,
        })
        .collect();
    let mut beliefs = Beliefs::new(k, m, ds);
    rollouts
        .par_iter_mut()
        .zip(beliefs.par_iter_mut())
        .enumerate()
        .map(|(r, (ro, mut b))| {
            task.sample_init(&mut ro.rng, &mut ro.state[..ds]);
            task.sample_obs(&ro.state[..ds], &mut ro.rng, &mut ro.obs[..dz]);
            b.init(task, &ro.obs[..dz], &mut ro.rng)
                .map(|_| ())
                .map_err(|e| e.at(where_(r, 0)))
        })
        .collect::<Vec<_>>()
        .into_iter()
        .collect::<Result<(), _>>()?;

    let mut belief_mean = vec![0.0; (horizon + 1) * ds];
    let mut belief_cov = vec![0.0; (horizon + 1) * ds * ds];
    accumulate_summaries(&beliefs, &mut belief_mean[..ds], &mut belief_cov[..ds * ds]);

    let mut traj = config.record_trajectories.then(|| Trajectories {
        states: Vec::with_capacity((horizon + 1) * k * ds),
        actions: Vec::with_capacity(n_actions * k * da),
        rewards: Vec::with_capacity(n_actions * k),
    });
    if let Some(tr) = traj.as_mut() {
        rollouts
            .iter()
            .for_each(|ro| tr.states.extend_from_slice(&ro.state[..ds]));
    }

    let mut policy_state = policy.start(k);
    let mut actions = vec![0.0; k * da];
    let mut prev_actions = vec![0.0; k * da];
    let mut observations = vec![0.0; k * dz];
    let mut noise = vec![0.0; k * da];
    let mut step_rewards = vec![0.0; k];

    for t in 0..n_actions {
        for (row, ro) in observations.chunks_exact_mut(dz).zip(&rollouts) {
            row.copy_from_slice(&ro.obs[..dz]);
        }
        // Policy input: a resampled copy of the beliefs if the policy asks for it.
        let resampled;
        let policy_beliefs = match policy.input() {
            PolicyInput::Belief { resample: true } => {
                let mut rngs: Vec<&mut Rng> = rollouts.iter_mut().map(|ro| &mut ro.rng).collect();
                resampled = beliefs.resampled_copy(config.resampler, &mut rngs);
                &resampled
            }
            _ => &beliefs,
        };
        if config.mode == ActionMode::Stochastic {
            for (row, ro) in noise.chunks_exact_mut(da).zip(rollouts.iter_mut()) {
                for x in row.iter_mut() {
                    *x = ro.rng.sample(StandardNormal);
                }
            }
        }
        let ctx = ActContext {
            step: t,
            observations: &observations,
            prev_actions: &prev_actions,
            beliefs: policy_beliefs,
            mode: config.mode,
            noise: (config.mode == ActionMode::Stochastic).then_some(&noise[..]),
        };
        policy.act(&mut policy_state, &ctx, &mut actions);
        if let Some((i, &value)) = actions.iter().enumerate().find(|(_, a)| !a.is_finite()) {
            return Err(EnvError::NonFiniteAction {
                rollout: i / da,
                step: t,
                component: i % da,
                value,
            });
        }

        // Advance every rollout: reward, transition, observation, belief step.
        let last = t + 1 == n_actions;
        let convention = config.convention;
        rollouts
            .par_iter_mut()
            .zip(beliefs.par_iter_mut())
            .zip(actions.par_chunks(da))
            .zip(step_rewards.par_iter_mut())
            .enumerate()
            .map(|(r, (((ro, mut b), a), rew))| {
                if convention == RewardConvention::Baseline {
                    *rew = task.reward(&ro.state[..ds], a, t);
                    if last {
                        ro.ret += *rew;
                        return Ok(());
                    }
                }
                let mut next = [0.0; MAX_DIM];
                task.sample_trans(&ro.state[..ds], a, &mut ro.rng, &mut next[..ds]);
                ro.state = next;
                if convention == RewardConvention::P3o {
                    *rew = task.reward(&ro.state[..ds], a, t + 1);
                }
                ro.ret += *rew;
                task.sample_obs(&ro.state[..ds], &mut ro.rng, &mut ro.obs[..dz]);
                b.step(task, a, &ro.obs[..dz], config.resampler, &mut ro.rng)
                    .map(|_| ())
                    .map_err(|e| e.at(where_(r, t + 1)))
            })
            .collect::<Vec<_>>()
            .into_iter()
            .collect::<Result<(), _>>()?;

        let slot = t + 1;
        if slot <= horizon && !(last && convention == RewardConvention::Baseline) {
            accumulate_summaries(
                &beliefs,
                &mut belief_mean[slot * ds..(slot + 1) * ds],
                &mut belief_cov[slot * ds * ds..(slot + 1) * ds * ds],
            );
        }
        if let Some(tr) = traj.as_mut() {
            tr.actions.extend_from_slice(&actions);
            tr.rewards.extend_from_slice(&step_rewards);
            if !(last && convention == RewardConvention::Baseline) {
                rollouts
                    .iter()
                    .for_each(|ro| tr.states.extend_from_slice(&ro.state[..ds]));
            }
        }
        std::mem::swap(&mut prev_actions, &mut actions);
    }

    let returns: Vec<f64> = rollouts.iter().map(|ro| ro.ret).collect();
    let (average_return, return_sem) = mean_sem(&returns);
    Ok(Evaluation {
        average_return,
        return_sem,
        returns,
        belief_mean,
        belief_cov,
        state_dim: ds,
        trajectories: traj,
    })
}

/// Average over beliefs of their weighted means and covariances (summed in a fixed
/// order, so the result does not depend on the thread count).
fn accumulate_summaries(beliefs: &Beliefs, mean: &mut [f64], cov: &mut [f64]) {
    let ds = beliefs.dim();
    // Each belief's mean and covariance side by side, then summed in belief order.
    let width = ds + ds * ds;
    let mut per = vec![0.0; beliefs.count() * width];
    per.par_chunks_mut(width).enumerate().for_each(|(i, out)| {
        let (mu, c) = out.split_at_mut(ds);
        beliefs.get(i).mean_cov(mu, c);
    });
    let inv = 1.0 / beliefs.count() as f64;
    for row in per.chunks_exact(width) {
        let (mu, c) = row.split_at(ds);
        for (o, x) in mean.iter_mut().zip(mu) {
            *o += x * inv;
        }
        for (o, x) in cov.iter_mut().zip(c) {
            *o += x * inv;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tasks::Task;

    /// A row-wise stateful belief policy: each row's action depends on its observation,
    /// its belief's first particle coordinate, its previous action, a per-row step
    /// counter and (stochastic mode) its noise.
    struct RowWise;

    impl Policy for RowWise {
        type State = Vec<f64>;
        fn input(&self) -> PolicyInput {
            PolicyInput::Belief { resample: false }
        }
        fn start(&self, batch: usize) -> Vec<f64> {
            vec![0.0; batch]
        }
        fn act(&self, state: &mut Vec<f64>, ctx: &ActContext<'_>, actions: &mut [f64]) {
            let k = ctx.beliefs.count();
            assert_eq!(state.len(), k, "the state covers exactly this batch");
            let (da, dz) = (actions.len() / k, ctx.observations.len() / k);
            for r in 0..k {
                state[r] += 1.0;
                let b = ctx.beliefs.get(r);
                for j in 0..da {
                    let noise = ctx.noise.map_or(0.0, |n| n[r * da + j]);
                    actions[r * da + j] = (0.3 * ctx.observations[r * dz]
                        + 0.1 * b.particles[0]
                        + 0.2 * ctx.prev_actions[r * da + j]
                        - 0.05 * state[r]
                        + 0.5 * noise)
                        .tanh();
                }
            }
        }
    }

    #[test]
    fn halves_give_the_same_evaluation() {
        let task = Task::from_name("light-dark-2d").unwrap();
        for mode in [ActionMode::Deterministic, ActionMode::Stochastic] {
            let config = EvalConfig {
                rollouts: 37,
                particles: 8,
                mode,
                record_trajectories: true,
                ..EvalConfig::default()
            };
            let whole = evaluate_split(&task, &RowWise, &config, 3, 1, usize::MAX).unwrap();
            let halves = evaluate_split(&task, &RowWise, &config, 3, 1, 2).unwrap();
            assert_eq!(whole, halves, "{mode:?}");
        }
    }
}
