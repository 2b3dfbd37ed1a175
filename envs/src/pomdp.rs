//! The one interface every task implements, and the diagonal-Gaussian algebra that
//! turns "mean + standard deviation" models into samplers and log-densities.
//!
//! # Time indexing (used throughout p3o-rs)
//!
//! `s_0 ~ p(s_0)` is the initial state and `z_0 ~ g(·|s_0)` the first observation.
//! Action `a_{t−1}` is chosen from the history `z_{0:t−1}` (or the belief after
//! `z_{t−1}`), then `s_t ~ f(·|s_{t−1}, a_{t−1})`, `z_t ~ g(·|s_t)`, and the step earns
//! `R(s_t, a_{t−1}, t)` for `t = 1..T` (P3O's convention; the SAC baselines score
//! `R(s_t, a_t, t)` for `t = 0..T`, see [`crate::rollout::RewardConvention`]).
//! In per-time arrays, slot `k` holds `z_k`, the action that produced `s_k` (slot 0: a
//! zero dummy action), and the belief after assimilating `z_k`.
//!
//! # Actions
//!
//! Policies emit *normalised* actions (in `(−1, 1)` for the squashed policies); each task
//! multiplies by its own [`Pomdp::action_scale`] inside the transition only. Action
//! costs in the reward always use the normalised action.

use crate::rng::Rng;
use rand::RngExt;
use rand_distr::StandardNormal;

/// Largest state, action, observation or feature dimension a task may have (the
/// derived samplers use stack buffers of this size).
pub const MAX_DIM: usize = 8;

/// `Err` naming the dimension if any of the task's state, action or observation
/// dimensions is 0 or above [`MAX_DIM`] (the derived samplers' stack buffers). The
/// evaluator and the training loops check this before they start.
pub fn check_dimensions<P: Pomdp + ?Sized>(task: &P) -> Result<(), crate::EnvError> {
    for (what, d) in [
        ("state", task.state_dim()),
        ("action", task.action_dim()),
        ("observation", task.obs_dim()),
    ] {
        if d == 0 || d > MAX_DIM {
            return Err(crate::EnvError::InvalidConfig(format!(
                "task {}: its {what} dimension is {d}, outside the supported 1..={MAX_DIM} \
                 (envs::pomdp::MAX_DIM)",
                task.name()
            )));
        }
    }
    Ok(())
}

/// `½·log(2π)`.
pub const HALF_LN_2PI: f64 = 0.918_938_533_204_672_8;

/// `log N(x; μ, diag σ²) = Σ_i [−½((x_i−μ_i)/σ_i)² − log σ_i − ½ log 2π]`.
#[inline]
pub fn diag_gaussian_log_prob(x: &[f64], mean: &[f64], std: &[f64]) -> f64 {
    debug_assert!(x.len() == mean.len() && x.len() == std.len());
    let mut acc = 0.0;
    for i in 0..x.len() {
        let r = (x[i] - mean[i]) / std[i];
        acc += -0.5 * r * r - std[i].ln() - HALF_LN_2PI;
    }
    acc
}

/// Write `mean + std ⊙ ε`, `ε ~ N(0, I)`, into `out`.
#[inline]
pub fn diag_gaussian_sample(mean: &[f64], std: &[f64], rng: &mut Rng, out: &mut [f64]) {
    for i in 0..out.len() {
        let e: f64 = rng.sample(StandardNormal);
        out[i] = mean[i] + std[i] * e;
    }
}

/// `θ mod 2π` in floored form, in `[0, 2π)`.
#[inline]
pub fn wrap_angle(theta: f64) -> f64 {
    theta.rem_euclid(std::f64::consts::TAU)
}

/// Sum of `w_i x_i²`.
#[inline]
pub fn weighted_square(w: &[f64], x: &[f64]) -> f64 {
    w.iter().zip(x).map(|(w, x)| w * x * x).sum()
}

/// A partially observed Markov decision process with diagonal-Gaussian initial,
/// transition and observation models, a separable reward `R = −ℓ_t(s) − c(a)` and a
/// finite horizon.
///
/// Implementors provide the means and standard deviations; sampling and log-densities
/// are derived. All vectors are slices of length given by the dimension methods; the
/// `out` buffers are written in full.
pub trait Pomdp: Send + Sync {
    /// The task's registry name (`"light-dark-2d"`, …).
    fn name(&self) -> &'static str;
    /// Dimension of the hidden state `s`.
    fn state_dim(&self) -> usize;
    /// Dimension of the (normalised) action `a`.
    fn action_dim(&self) -> usize;
    /// Dimension of the observation `z`.
    fn obs_dim(&self) -> usize;
    /// Dimension of the particle feature map [`Pomdp::features`].
    fn feature_dim(&self) -> usize;
    /// Horizon `T`: rewards are earned at `t = 1..T`.
    fn horizon(&self) -> usize;

    /// Mean of the initial-state distribution `p(s_0)`.
    fn init_mean(&self) -> &[f64];
    /// Standard deviations of the (diagonal Gaussian) initial-state distribution.
    fn init_std(&self) -> &[f64];
    /// Mean of the belief prior the particle filter starts from (equal to the initial
    /// distribution in every shipped task).
    fn prior_mean(&self) -> &[f64] {
        self.init_mean()
    }
    /// Standard deviations of the belief prior.
    fn prior_std(&self) -> &[f64] {
        self.init_std()
    }

    /// Mean of `f(·|s, a)`; `a` is the normalised action.
    fn trans_mean(&self, s: &[f64], a: &[f64], out: &mut [f64]);
    /// Standard deviations of `f(·|s, a)`.
    fn trans_std(&self, s: &[f64], a: &[f64], out: &mut [f64]);
    /// Mean of `g(·|s)`.
    fn obs_mean(&self, s: &[f64], out: &mut [f64]);
    /// Standard deviations of `g(·|s)`.
    fn obs_std(&self, s: &[f64], out: &mut [f64]);
    /// Residual `z − obs_mean(s)` used by the observation density. The default is the
    /// plain difference; a task with an angular observation may wrap it.
    fn obs_residual(&self, z: &[f64], mean: &[f64], out: &mut [f64]) {
        for i in 0..out.len() {
            out[i] = z[i] - mean[i];
        }
    }

    /// State cost `ℓ_t(s) ≥ 0` (may depend on the time index `t`).
    fn state_cost(&self, s: &[f64], t: usize) -> f64;
    /// Action cost `c(a) ≥ 0` of the normalised action.
    fn action_cost(&self, a: &[f64]) -> f64;
    /// Reward `R(s, a, t) = −ℓ_t(s) − c(a)`.
    #[inline]
    fn reward(&self, s: &[f64], a: &[f64], t: usize) -> f64 {
        -self.state_cost(s, t) - self.action_cost(a)
    }

    /// Feature map φ(s) applied to belief particles by belief-based networks.
    fn features(&self, s: &[f64], out: &mut [f64]);
    /// Physical scale applied to the normalised action inside the transition, per
    /// component (`None` for tasks whose actions are raw and unbounded).
    fn action_scale(&self) -> Option<&[f64]>;
    /// Whether policies for this task squash their actions into `(−1, 1)` with `tanh`.
    fn squashed_actions(&self) -> bool {
        self.action_scale().is_some()
    }

    // ----- derived samplers and densities ---------------------------------------------

    /// Draw `s_0 ~ p(s_0)`.
    #[inline]
    fn sample_init(&self, rng: &mut Rng, out: &mut [f64]) {
        diag_gaussian_sample(self.init_mean(), self.init_std(), rng, out);
    }
    /// Draw a belief-prior particle.
    #[inline]
    fn sample_prior(&self, rng: &mut Rng, out: &mut [f64]) {
        diag_gaussian_sample(self.prior_mean(), self.prior_std(), rng, out);
    }
    /// `log p(s_0)`.
    #[inline]
    fn init_log_prob(&self, s: &[f64]) -> f64 {
        diag_gaussian_log_prob(s, self.init_mean(), self.init_std())
    }
    /// Draw `s' ~ f(·|s, a)`.
    #[inline]
    fn sample_trans(&self, s: &[f64], a: &[f64], rng: &mut Rng, out: &mut [f64]) {
        let d = self.state_dim();
        let mut std = [0.0; MAX_DIM];
        self.trans_mean(s, a, out);
        self.trans_std(s, a, &mut std[..d]);
        for i in 0..d {
            let e: f64 = rng.sample(StandardNormal);
            out[i] += std[i] * e;
        }
    }
    /// `log f(s'|s, a)`.
    #[inline]
    fn trans_log_prob(&self, s_next: &[f64], s: &[f64], a: &[f64]) -> f64 {
        let d = self.state_dim();
        let (mut mean, mut std) = ([0.0; MAX_DIM], [0.0; MAX_DIM]);
        self.trans_mean(s, a, &mut mean[..d]);
        self.trans_std(s, a, &mut std[..d]);
        diag_gaussian_log_prob(s_next, &mean[..d], &std[..d])
    }
    /// Draw `z ~ g(·|s)`.
    #[inline]
    fn sample_obs(&self, s: &[f64], rng: &mut Rng, out: &mut [f64]) {
        let d = self.obs_dim();
        let (mut mean, mut std) = ([0.0; MAX_DIM], [0.0; MAX_DIM]);
        self.obs_mean(s, &mut mean[..d]);
        self.obs_std(s, &mut std[..d]);
        diag_gaussian_sample(&mean[..d], &std[..d], rng, out);
    }
    /// `log g(z|s)`.
    #[inline]
    fn obs_log_prob(&self, z: &[f64], s: &[f64]) -> f64 {
        let d = self.obs_dim();
        let (mut mean, mut std, mut res) = ([0.0; MAX_DIM], [0.0; MAX_DIM], [0.0; MAX_DIM]);
        self.obs_mean(s, &mut mean[..d]);
        self.obs_std(s, &mut std[..d]);
        self.obs_residual(z, &mean[..d], &mut res[..d]);
        let mut acc = 0.0;
        for i in 0..d {
            let r = res[i] / std[i];
            acc += -0.5 * r * r - std[i].ln() - HALF_LN_2PI;
        }
        acc
    }
}
