//! The policy interface of the nested SMC, trajectory extraction and evaluation.
//!
//! A policy is a network that maps its input to the pre-squash mean `μ` of a Gaussian
//! with a free, input-independent log-std `ρ` (P3O.md §8), batched over rows:
//! * **recurrent** policies read the latest observation and their carry (the recurrent
//!   state after `z_0..z_{k−1}`, `carry_dim()` f32 values per row) and return the new
//!   carry;
//! * **belief** policies read a belief (particles and weights) and have no carry.
//!
//! Actions are drawn and scored in f64 by [`crate::head`]. [`Evaluated`] adapts any
//! [`SmcPolicy`] to the evaluation interface of `envs`.

use crate::head;
use envs::Beliefs;
use envs::rollout::{ActContext, ActionMode, Policy, PolicyInput};

/// What a policy conditions on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum InputKind {
    /// Observation history through a recurrent carry.
    Recurrent,
    /// The current belief.
    Belief,
}

/// A Gaussian policy evaluated in batches of rows.
pub trait SmcPolicy: Sync {
    /// Recurrent or belief input.
    fn input_kind(&self) -> InputKind;
    /// Action dimension `d_a`.
    fn action_dim(&self) -> usize;
    /// The width of one input row: the observation dimension `d_z` for recurrent
    /// policies, the belief's state dimension `d_s` for belief policies. The SMC and the
    /// extraction refuse a policy whose input width is not the task's.
    fn input_dim(&self) -> usize;
    /// Floats of recurrent state per row (0 for belief policies). The initial carry is
    /// all zeros.
    fn carry_dim(&self) -> usize;
    /// Whether actions are `tanh`-squashed.
    fn squashed(&self) -> bool;
    /// The log-std `ρ` (length `d_a`).
    fn log_std(&self) -> Vec<f64>;
    /// One batched forward pass over `rows` rows. Recurrent policies read
    /// `carries` (`rows × carry_dim`), `observations` (`rows × d_z`, the latest
    /// observation `z_k` of each row) and `prev_actions` (`rows × d_a`, the action
    /// `a_{k−1}` that led to it, zeros at `k = 0`; read by the appendix GRU layout only)
    /// and write `new_carries`; belief policies read `beliefs` (one belief per row). Both
    /// write the pre-squash means (`rows × d_a`).
    #[allow(clippy::too_many_arguments)]
    fn forward(
        &self,
        rows: usize,
        carries: &[f32],
        observations: &[f64],
        prev_actions: &[f64],
        beliefs: Option<&Beliefs>,
        new_carries: &mut [f32],
        means: &mut [f64],
    );
}

/// Adapter that evaluates an [`SmcPolicy`] through [`envs::rollout::evaluate`]:
/// deterministic actions are `tanh(μ)` (or `μ`), stochastic ones use the evaluator's noise.
pub struct Evaluated<'a, P: SmcPolicy + ?Sized>(pub &'a P);

impl<P: SmcPolicy + ?Sized> Policy for Evaluated<'_, P> {
    /// The carries of all rollouts.
    type State = Vec<f32>;

    fn input(&self) -> PolicyInput {
        match self.0.input_kind() {
            InputKind::Recurrent => PolicyInput::History,
            InputKind::Belief => PolicyInput::Belief { resample: true },
        }
    }

    fn start(&self, batch: usize) -> Vec<f32> {
        vec![0.0; batch * self.0.carry_dim()]
    }

    fn act(&self, carries: &mut Vec<f32>, ctx: &ActContext<'_>, actions: &mut [f64]) {
        let da = self.0.action_dim();
        let rows = actions.len() / da;
        let mut new_carries = vec![0.0; carries.len()];
        let mut means = vec![0.0; rows * da];
        let beliefs = (self.0.input_kind() == InputKind::Belief).then_some(ctx.beliefs);
        self.0.forward(
            rows,
            carries,
            ctx.observations,
            ctx.prev_actions,
            beliefs,
            &mut new_carries,
            &mut means,
        );
        *carries = new_carries;
        let rho = self.0.log_std();
        let squashed = self.0.squashed();
        for (i, (a, mu)) in actions.iter_mut().zip(&means).enumerate() {
            let eps = match (ctx.mode, ctx.noise) {
                (ActionMode::Stochastic, Some(noise)) => noise[i],
                _ => 0.0,
            };
            *a = head::action(*mu, rho[i % da], eps, squashed);
        }
    }
}
