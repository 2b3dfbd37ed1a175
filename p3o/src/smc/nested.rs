//! The nested model of P3O (P3O.md §6) as a Feynman–Kac model for [`super::engine`].
//!
//! An outer particle at slot `t` is a history (the action stored at slot `t`, the
//! observation `z_t`, the policy carry after `z_{0:t−1}`) and a belief of `M` inner
//! particles after assimilating `z_t`. `M_t` gathers whole beliefs by the outer
//! ancestors, resamples each adaptively (inner resampler), calls the policy once over
//! all `N` rows, samples the actions with [`crate::head::action`], propagates the inner
//! particles, draws `z_t` from the belief predictive and reweights. The log-potential is
//! `η·(ℓ_t − λ‖a_t − a_{t−1}‖²)` with `ℓ_t` the belief-expected reward and the zero dummy
//! action at slot 0.
//!
//! Slot conventions are those of [`envs::pomdp`]: slot `k` of the actions holds the
//! action sampled at step `k` (slot 0: zeros).

use super::config::SmcConfig;
use super::engine::{self, Collector, FeynmanKac, Keys, SmcRun, StepInfo, tag};
use super::error::SmcError;
use crate::head;
use crate::policy::{InputKind, SmcPolicy};
use envs::{Beliefs, Pomdp};
use rand::RngExt;
use rand_distr::StandardNormal;
use rayon::prelude::*;

/// All `N` outer particles of one slot.
#[derive(Debug, Clone, PartialEq)]
pub struct Slot {
    /// Actions stored at this slot, `N × d_a` (zeros at slot 0).
    pub actions: Vec<f64>,
    /// Observations `z_t`, `N × d_z`.
    pub observations: Vec<f64>,
    /// Policy carries after `z_{0:t−1}`, `N × carry_dim` (zeros at slot 0; empty for
    /// belief policies).
    pub carries: Vec<f32>,
    /// Beliefs after assimilating `z_t`; their ancestors are the inner resampling
    /// indices used at this step (identity if not resampled).
    pub beliefs: Beliefs,
    /// Raw belief-expected rewards `ℓ_t` (no tempering, no slew term; zeros at slot 0).
    pub rewards: Vec<f64>,
    /// Whether each belief was resampled at this step (all false at slot 0).
    pub inner_resampled: Vec<bool>,
}

/// The nested model: a POMDP, a policy and the SMC settings.
pub struct NestedModel<'a, P: Pomdp, Pi: SmcPolicy> {
    /// The task.
    pub pomdp: &'a P,
    /// The policy.
    pub policy: &'a Pi,
    /// Settings.
    pub config: &'a SmcConfig,
    /// Random streams of this run.
    pub keys: Keys,
    rho: Vec<f64>,
}

impl<'a, P: Pomdp, Pi: SmcPolicy> NestedModel<'a, P, Pi> {
    /// A model after checking that the policy and the task agree on dimensions.
    pub fn new(
        pomdp: &'a P,
        policy: &'a Pi,
        config: &'a SmcConfig,
        keys: Keys,
    ) -> Result<Self, SmcError> {
        check_policy_dims(pomdp, policy)?;
        if config.num_history_particles == 0 || config.num_belief_particles == 0 {
            return Err(SmcError::InvalidConfig(
                "num_history_particles and num_belief_particles must be positive".into(),
            ));
        }
        let rho = policy.log_std();
        if rho.len() != pomdp.action_dim() {
            return Err(SmcError::InvalidConfig(format!(
                "policy log-std has {} entries, expected {}",
                rho.len(),
                pomdp.action_dim()
            )));
        }
        Ok(Self {
            pomdp,
            policy,
            config,
            keys,
            rho,
        })
    }
}

/// `Err` unless `policy` reads and writes rows of `pomdp`'s widths: its action dimension,
/// and its input width (`d_z` for a recurrent policy, `d_s` for a belief policy). A policy
/// built for another task would otherwise read its rows at the wrong offsets.
pub(crate) fn check_policy_dims<P: Pomdp + ?Sized, Pi: SmcPolicy + ?Sized>(
    pomdp: &P,
    policy: &Pi,
) -> Result<(), SmcError> {
    let (what, want) = match policy.input_kind() {
        InputKind::Recurrent => ("observation", pomdp.obs_dim()),
        InputKind::Belief => ("belief state", pomdp.state_dim()),
    };
    for (what, got, want) in [
        ("action", policy.action_dim(), pomdp.action_dim()),
        (what, policy.input_dim(), want),
    ] {
        if got != want {
            return Err(SmcError::InvalidConfig(format!(
                "the policy's {what} dimension {got} differs from the task's {want} ({})",
                pomdp.name()
            )));
        }
    }
    Ok(())
}

/// Rows `indices` of a row-major matrix with `width` columns.
pub(crate) fn gather_rows<T: Copy>(x: &[T], width: usize, indices: &[usize]) -> Vec<T> {
    let mut out = Vec::with_capacity(indices.len() * width);
    for &i in indices {
        out.extend_from_slice(&x[i * width..(i + 1) * width]);
    }
    out
}

impl<P: Pomdp, Pi: SmcPolicy> FeynmanKac for NestedModel<'_, P, Pi> {
    type State = Slot;

    fn num_particles(&self) -> usize {
        self.config.num_history_particles
    }

    fn horizon(&self) -> usize {
        self.pomdp.horizon()
    }

    fn m0(&self) -> Result<Slot, SmcError> {
        let (n, m) = (
            self.config.num_history_particles,
            self.config.num_belief_particles,
        );
        let (ds, da, dz) = (
            self.pomdp.state_dim(),
            self.pomdp.action_dim(),
            self.pomdp.obs_dim(),
        );
        let mut beliefs = Beliefs::new(n, m, ds);
        let mut observations = vec![0.0; n * dz];
        beliefs
            .par_iter_mut()
            .zip(observations.par_chunks_mut(dz))
            .enumerate()
            .try_for_each(|(i, (mut b, z))| {
                let mut rng = self.keys.stream(&[0, tag::PRIOR, i as u64]);
                b.init_prior(self.pomdp, &mut rng);
                let mut rng = self.keys.stream(&[0, tag::OBS, i as u64]);
                b.as_ref().sample_predictive_obs(self.pomdp, &mut rng, z);
                b.reweight(self.pomdp, z)
                    .map(|_| ())
                    .map_err(|source| SmcError::Belief {
                        slot: 0,
                        particle: i,
                        source,
                    })
            })?;
        Ok(Slot {
            actions: vec![0.0; n * da],
            observations,
            carries: vec![0.0; n * self.policy.carry_dim()],
            beliefs,
            rewards: vec![0.0; n],
            inner_resampled: vec![false; n],
        })
    }

    fn m(&self, t: usize, prev: &Slot, ancestors: &[usize]) -> Result<Slot, SmcError> {
        let n = ancestors.len();
        let (da, dz, cd) = (
            self.pomdp.action_dim(),
            self.pomdp.obs_dim(),
            self.policy.carry_dim(),
        );
        let tt = t as u64;
        // 1. Gather whole belief sets by the outer ancestors, 2. inner adaptive resampling.
        let mut beliefs = prev.beliefs.gather(ancestors);
        let (resampler, when) = (self.config.belief_resampler, self.config.belief_resampling);
        let inner_resampled: Vec<bool> = beliefs
            .par_iter_mut()
            .enumerate()
            .map(|(i, mut b)| {
                let mut rng = self.keys.stream(&[tt, tag::INNER, i as u64]);
                b.resample_when(when, resampler, &mut rng)
            })
            .collect();
        // 3. One batched policy call over all N rows.
        let parent_obs = gather_rows(&prev.observations, dz, ancestors);
        let parent_actions = gather_rows(&prev.actions, da, ancestors);
        let mut carries = vec![0.0f32; n * cd];
        let mut means = vec![0.0; n * da];
        match self.policy.input_kind() {
            InputKind::Recurrent => {
                let parent_carries = gather_rows(&prev.carries, cd, ancestors);
                self.policy.forward(
                    n,
                    &parent_carries,
                    &parent_obs,
                    &parent_actions,
                    None,
                    &mut carries,
                    &mut means,
                );
            }
            // The inner-resampled beliefs already passed the adaptive rule (or were just
            // resampled, every step), so they are the policy input of §9.2 (a second
            // adaptive resample would be a no-op).
            InputKind::Belief => self.policy.forward(
                n,
                &[],
                &parent_obs,
                &parent_actions,
                Some(&beliefs),
                &mut carries,
                &mut means,
            ),
        }
        let squashed = self.policy.squashed();
        let mut actions = vec![0.0; n * da];
        actions
            .par_chunks_mut(da)
            .zip(means.par_chunks(da))
            .enumerate()
            .try_for_each(|(i, (a, mu))| {
                let mut rng = self.keys.stream(&[tt, tag::ACTION, i as u64]);
                for k in 0..da {
                    let eps: f64 = rng.sample(StandardNormal);
                    a[k] = head::action(mu[k], self.rho[k], eps, squashed);
                    if !a[k].is_finite() {
                        return Err(SmcError::NonFiniteAction {
                            slot: t,
                            particle: i,
                            component: k,
                            value: a[k],
                        });
                    }
                }
                Ok(())
            })?;
        // 4.–6. Propagate, predictive observation, assimilate; expected rewards.
        let mut observations = vec![0.0; n * dz];
        let mut rewards = vec![0.0; n];
        beliefs
            .par_iter_mut()
            .zip(observations.par_chunks_mut(dz))
            .zip(rewards.par_iter_mut())
            .zip(actions.par_chunks(da))
            .enumerate()
            .try_for_each(|(i, (((mut b, z), r), a))| {
                let mut rng = self.keys.stream(&[tt, tag::PROPAGATE, i as u64]);
                b.propagate(self.pomdp, a, &mut rng);
                let mut rng = self.keys.stream(&[tt, tag::OBS, i as u64]);
                b.as_ref().sample_predictive_obs(self.pomdp, &mut rng, z);
                b.reweight(self.pomdp, z)
                    .map_err(|source| SmcError::Belief {
                        slot: t,
                        particle: i,
                        source,
                    })?;
                *r = b.as_ref().expected_reward(self.pomdp, a, t);
                Ok(())
            })?;
        Ok(Slot {
            actions,
            observations,
            carries,
            beliefs,
            rewards,
            inner_resampled,
        })
    }

    fn log_g(
        &self,
        t: usize,
        prev: &Slot,
        ancestors: &[usize],
        new: &Slot,
        out: &mut [f64],
    ) -> Result<(), SmcError> {
        let da = self.pomdp.action_dim();
        for (i, o) in out.iter_mut().enumerate() {
            let a = &new.actions[i * da..(i + 1) * da];
            let j = ancestors[i];
            let a_prev = &prev.actions[j * da..(j + 1) * da];
            let lg = log_potential(
                new.rewards[i],
                a,
                a_prev,
                self.config.tempering,
                self.config.slew_rate_penalty,
            );
            if !lg.is_finite() {
                return Err(SmcError::NonFinitePotential {
                    slot: t,
                    particle: i,
                    value: lg,
                    reward: new.rewards[i],
                });
            }
            *o = lg;
        }
        Ok(())
    }
}

/// `η·(ℓ − λ‖a − a_prev‖²)` (P3O.md §5).
#[inline]
pub fn log_potential(
    expected_reward: f64,
    a: &[f64],
    a_prev: &[f64],
    eta: f64,
    lambda: f64,
) -> f64 {
    eta * (expected_reward - lambda * squared_distance(a, a_prev))
}

/// `‖x − y‖²`.
#[inline]
pub(crate) fn squared_distance(x: &[f64], y: &[f64]) -> f64 {
    x.iter().zip(y).map(|(a, b)| (a - b) * (a - b)).sum()
}

/// Per-slot diagnostics of a nested SMC run.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SlotDiagnostics {
    /// Slot.
    pub t: usize,
    /// Outer ESS that decided the resampling at this step.
    pub outer_ess: f64,
    /// Outer ESS after reweighting.
    pub outer_ess_after: f64,
    /// Whether the outer particles were resampled at this step.
    pub resampled: bool,
    /// Mean over outer particles of the inner ESS after reweighting.
    pub mean_inner_ess: f64,
    /// Fraction of outer particles whose belief was resampled at this step.
    pub inner_resampled_fraction: f64,
    /// `Δlog Ẑ`.
    pub log_z_increment: f64,
    /// Plain mean over outer particles of the expected reward `ℓ_t`.
    pub mean_expected_reward: f64,
    /// Mean of `ℓ_t` under the outer weights after reweighting.
    pub weighted_expected_reward: f64,
}

/// A [`Collector`] recording [`SlotDiagnostics`].
#[derive(Debug, Clone, Default)]
pub struct DiagnosticsCollector {
    /// One entry per slot.
    pub slots: Vec<SlotDiagnostics>,
}

impl Collector<Slot> for DiagnosticsCollector {
    fn collect(&mut self, info: &StepInfo<'_, Slot>) {
        let s = info.state;
        let n = s.rewards.len() as f64;
        let inner_ess: f64 = s.beliefs.iter().map(|b| b.ess()).sum::<f64>() / n;
        let inner_resampled = s.inner_resampled.iter().filter(|&&r| r).count() as f64 / n;
        let mut w = vec![0.0; info.log_weights.len()];
        envs::resample::normalise(info.log_weights, &mut w);
        self.slots.push(SlotDiagnostics {
            t: info.t,
            outer_ess: info.ess_before,
            outer_ess_after: info.ess_after,
            resampled: info.resampled,
            mean_inner_ess: inner_ess,
            inner_resampled_fraction: inner_resampled,
            log_z_increment: info.log_z_increment,
            mean_expected_reward: s.rewards.iter().sum::<f64>() / n,
            weighted_expected_reward: s.rewards.iter().zip(&w).map(|(r, w)| r * w).sum(),
        });
    }
}

/// The output of one nested SMC run.
#[derive(Debug, Clone)]
pub struct NestedRun {
    /// The stored history (slots, ancestors, log-weights, `log Ẑ`).
    pub run: SmcRun<Slot>,
    /// Per-slot diagnostics.
    pub diagnostics: Vec<SlotDiagnostics>,
    /// `d_a`.
    pub action_dim: usize,
    /// `d_z`.
    pub obs_dim: usize,
    /// Floats of carry per row.
    pub carry_dim: usize,
}

impl NestedRun {
    /// `log Ẑ`.
    pub fn log_z(&self) -> f64 {
        self.run.log_z
    }
    /// Horizon `T`.
    pub fn horizon(&self) -> usize {
        self.run.horizon()
    }
    /// Number of outer particles `N`.
    pub fn num_particles(&self) -> usize {
        self.run.num_particles()
    }
    /// Action of particle `n` at slot `t`.
    pub fn action(&self, t: usize, n: usize) -> &[f64] {
        &self.run.states[t].actions[n * self.action_dim..(n + 1) * self.action_dim]
    }
    /// Observation of particle `n` at slot `t`.
    pub fn observation(&self, t: usize, n: usize) -> &[f64] {
        &self.run.states[t].observations[n * self.obs_dim..(n + 1) * self.obs_dim]
    }
    /// Carry of particle `n` at slot `t`.
    pub fn carry(&self, t: usize, n: usize) -> &[f32] {
        &self.run.states[t].carries[n * self.carry_dim..(n + 1) * self.carry_dim]
    }
}

/// One nested SMC run (P3O.md §6.3) with streams `stream(seed, [SMC, iteration, …])`.
pub fn nested_smc<P: Pomdp, Pi: SmcPolicy>(
    pomdp: &P,
    policy: &Pi,
    config: &SmcConfig,
    seed: u64,
    iteration: u64,
) -> Result<NestedRun, SmcError> {
    let keys = Keys {
        seed,
        stage: tag::SMC,
        iteration,
    };
    let model = NestedModel::new(pomdp, policy, config, keys)?;
    let mut diagnostics = DiagnosticsCollector::default();
    let run = engine::run(
        &model,
        config.history_resampler,
        config.history_resampling,
        &keys,
        &mut diagnostics,
    )?;
    Ok(NestedRun {
        run,
        diagnostics: diagnostics.slots,
        action_dim: pomdp.action_dim(),
        obs_dim: pomdp.obs_dim(),
        carry_dim: policy.carry_dim(),
    })
}
