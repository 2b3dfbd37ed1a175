//! Small plain-Rust policies and a toy POMDP for tests and benchmarks of the SMC: a
//! linear-Gaussian belief-mean policy, a recurrent policy whose carry is an exponential
//! moving average of the observations, and a linear-Gaussian random-walk task.

use crate::policy::{InputKind, SmcPolicy};
use envs::{Beliefs, Pomdp};

/// Belief policy `μ = W x̄ + b` with `x̄` the weighted belief mean (P3O.md §8.6).
#[derive(Debug, Clone)]
pub struct LinearBeliefPolicy {
    /// `d_a × d_s`, row-major.
    pub w: Vec<f64>,
    /// `d_a`.
    pub b: Vec<f64>,
    /// Log-std `ρ` (`d_a`).
    pub rho: Vec<f64>,
    /// `tanh`-squash the actions.
    pub squashed: bool,
}

impl SmcPolicy for LinearBeliefPolicy {
    fn input_kind(&self) -> InputKind {
        InputKind::Belief
    }
    fn action_dim(&self) -> usize {
        self.b.len()
    }
    fn input_dim(&self) -> usize {
        self.w.len() / self.b.len().max(1)
    }
    fn carry_dim(&self) -> usize {
        0
    }
    fn squashed(&self) -> bool {
        self.squashed
    }
    fn log_std(&self) -> Vec<f64> {
        self.rho.clone()
    }
    fn forward(
        &self,
        rows: usize,
        _carries: &[f32],
        _observations: &[f64],
        _prev_actions: &[f64],
        beliefs: Option<&Beliefs>,
        _new_carries: &mut [f32],
        means: &mut [f64],
    ) {
        let beliefs = beliefs.expect("a belief policy needs beliefs");
        let da = self.b.len();
        let ds = beliefs.dim();
        let mut mean = vec![0.0; ds];
        for r in 0..rows {
            beliefs.get(r).mean(&mut mean);
            for k in 0..da {
                let row = &self.w[k * ds..(k + 1) * ds];
                means[r * da + k] =
                    self.b[k] + row.iter().zip(&mean).map(|(w, x)| w * x).sum::<f64>();
            }
        }
    }
}

/// Recurrent policy: carry `h' = (1 − α)·h + α·z` (f32, `d_z` floats per row) and
/// `μ_k = gain·h'_{k mod d_z} + bias`.
#[derive(Debug, Clone)]
pub struct EmaPolicy {
    /// Smoothing factor `α`.
    pub alpha: f32,
    /// Gain.
    pub gain: f64,
    /// Bias.
    pub bias: f64,
    /// Log-std `ρ` (`d_a`).
    pub rho: Vec<f64>,
    /// Observation dimension.
    pub obs_dim: usize,
    /// `tanh`-squash the actions.
    pub squashed: bool,
}

impl SmcPolicy for EmaPolicy {
    fn input_kind(&self) -> InputKind {
        InputKind::Recurrent
    }
    fn action_dim(&self) -> usize {
        self.rho.len()
    }
    fn input_dim(&self) -> usize {
        self.obs_dim
    }
    fn carry_dim(&self) -> usize {
        self.obs_dim
    }
    fn squashed(&self) -> bool {
        self.squashed
    }
    fn log_std(&self) -> Vec<f64> {
        self.rho.clone()
    }
    fn forward(
        &self,
        rows: usize,
        carries: &[f32],
        observations: &[f64],
        _prev_actions: &[f64],
        _beliefs: Option<&Beliefs>,
        new_carries: &mut [f32],
        means: &mut [f64],
    ) {
        let (dz, da) = (self.obs_dim, self.rho.len());
        for r in 0..rows {
            for i in 0..dz {
                let h = carries[r * dz + i];
                new_carries[r * dz + i] =
                    (1.0 - self.alpha) * h + self.alpha * observations[r * dz + i] as f32;
            }
            for k in 0..da {
                means[r * da + k] = self.gain * new_carries[r * dz + k % dz] as f64 + self.bias;
            }
        }
    }
}

/// Reward of [`ToyPomdp`]: `R = −state·‖s‖² − action·‖a‖² − constant`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ToyReward {
    /// Weight of `‖s‖²`.
    pub state: f64,
    /// Weight of `‖a‖²`.
    pub action: f64,
    /// Constant cost.
    pub constant: f64,
}

/// Linear-Gaussian toy task: `s_0 ~ N(0, I)`, `s' = s + a + N(0, σ_f² I)` (the action
/// added to the first `d_a` components), `z = s[..d_z] + N(0, σ_g² I)`; unsquashed
/// actions.
#[derive(Debug, Clone)]
pub struct ToyPomdp {
    /// `d_s`.
    pub state_dim: usize,
    /// `d_a` (at most `d_s`).
    pub action_dim: usize,
    /// `d_z` (at most `d_s`).
    pub obs_dim: usize,
    /// Horizon `T`.
    pub horizon: usize,
    /// Transition noise `σ_f`.
    pub trans_std: f64,
    /// Observation noise `σ_g`.
    pub obs_std: f64,
    /// The reward.
    pub reward: ToyReward,
    zeros: Vec<f64>,
    ones: Vec<f64>,
}

impl ToyPomdp {
    /// A toy task; panics if `d_a` or `d_z` exceeds `d_s` (a test fixture).
    pub fn new(
        state_dim: usize,
        action_dim: usize,
        obs_dim: usize,
        horizon: usize,
        reward: ToyReward,
    ) -> Self {
        assert!(action_dim <= state_dim && obs_dim <= state_dim);
        Self {
            state_dim,
            action_dim,
            obs_dim,
            horizon,
            trans_std: 1.0,
            obs_std: 1.0,
            reward,
            zeros: vec![0.0; state_dim],
            ones: vec![1.0; state_dim],
        }
    }
}

impl Pomdp for ToyPomdp {
    fn name(&self) -> &'static str {
        "toy-random-walk"
    }
    fn state_dim(&self) -> usize {
        self.state_dim
    }
    fn action_dim(&self) -> usize {
        self.action_dim
    }
    fn obs_dim(&self) -> usize {
        self.obs_dim
    }
    fn feature_dim(&self) -> usize {
        self.state_dim
    }
    fn horizon(&self) -> usize {
        self.horizon
    }
    fn init_mean(&self) -> &[f64] {
        &self.zeros
    }
    fn init_std(&self) -> &[f64] {
        &self.ones
    }
    fn trans_mean(&self, s: &[f64], a: &[f64], out: &mut [f64]) {
        out.copy_from_slice(s);
        for (o, a) in out.iter_mut().zip(a) {
            *o += a;
        }
    }
    fn trans_std(&self, _s: &[f64], _a: &[f64], out: &mut [f64]) {
        out.fill(self.trans_std);
    }
    fn obs_mean(&self, s: &[f64], out: &mut [f64]) {
        out.copy_from_slice(&s[..self.obs_dim]);
    }
    fn obs_std(&self, _s: &[f64], out: &mut [f64]) {
        out.fill(self.obs_std);
    }
    fn state_cost(&self, s: &[f64], _t: usize) -> f64 {
        self.reward.state * s.iter().map(|x| x * x).sum::<f64>() + self.reward.constant
    }
    fn action_cost(&self, a: &[f64]) -> f64 {
        self.reward.action * a.iter().map(|x| x * x).sum::<f64>()
    }
    fn features(&self, s: &[f64], out: &mut [f64]) {
        out.copy_from_slice(s);
    }
    fn action_scale(&self) -> Option<&[f64]> {
        None
    }
}
