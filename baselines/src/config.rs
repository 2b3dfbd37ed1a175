//! Configuration of the SAC baselines (BASELINES.md §7), loadable from TOML.
//!
//! Every struct is `#[serde(default)]`: a TOML file names only the keys it changes, and
//! every other key keeps the spec's default. `Default` gives the reference's *config
//! defaults* (the "config default" column of §7.1: 10⁶ steps, a 10⁶ buffer, `K = 10`);
//! `paper()` / `preset(task)` give the settings recommended for the paper runs (the
//! README column: 5·10⁵ steps, a 5·10⁵ buffer, `K = 5`). The reference has no
//! per-environment baseline configs, so the preset is the same for every task; only
//! the derived sizes (horizon, dimensions) differ, and those come from the task.
//!
//! # Reference quirks
//!
//! The reference's bugs (BASELINES.md §8.3) are **fixed by default**. Each has a named
//! switch in [`Quirks`] that reproduces the reference, and
//! [`Quirks::reference_compat`] turns every one of them back on at once.

use crate::fused::Gradients;
use envs::TaskName;
use p3o::nets::{EncoderLayout, GruEncoderConfig};
use serde::{Deserialize, Serialize};

/// Settings shared by SLAC, DVRL and DualSMC: the SAC core and the outer loop.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SacConfig {
    /// Loop bound on the counted steps (`T` per episode).
    pub total_time_steps: u64,
    /// Replay size: transitions (DVRL, DualSMC) or `⌊buffer_size / T⌋` episodes (SLAC).
    pub buffer_size: usize,
    /// Uniform random actions and no learning while the counter is `≤` this.
    pub learning_starts: u64,
    /// Belief particles `M` of the known-model filter.
    pub num_belief_particles: usize,
    /// Adam learning rate of the policy.
    pub policy_lr: f64,
    /// Adam learning rate of the critic.
    pub critic_lr: f64,
    /// Adam `β₁`.
    pub adam_beta1: f64,
    /// Adam `β₂`.
    pub adam_beta2: f64,
    /// Adam `ε` (1e-8 as in optax/PyTorch; burn's own default is 1e-5).
    pub adam_epsilon: f64,
    /// Entropy weight `α` (its initial value when `auto_alpha` is on).
    pub alpha: f64,
    /// Tune `α` automatically (SAC v2) instead of keeping it fixed (the reference).
    pub auto_alpha: bool,
    /// Target entropy for `auto_alpha`; `None` means `−d_a`.
    pub target_entropy: Option<f64>,
    /// Adam learning rate of `log α` for `auto_alpha`.
    pub alpha_lr: f64,
    /// Discount `γ`.
    pub gamma: f64,
    /// Polyak rate `τ` of the target critic.
    pub tau: f64,
    /// Hidden width of the decoder and critic MLPs (256).
    pub hidden: usize,
    /// Lower bound of the actor's log-std.
    pub log_std_min: f64,
    /// Upper bound of the actor's log-std.
    pub log_std_max: f64,
    /// Evaluation rollouts per evaluation.
    pub eval_rollouts: usize,
    /// Evaluate every this many counted episodes (at multiples of this times `T`).
    pub eval_every_episodes: u64,
    /// Data-parallel shards of each gradient step (2: one per core here): the batch is cut
    /// into this many parts whose gradients are computed in parallel and summed, the same
    /// step up to f32 summation order. Fixed by the configuration, not the thread count,
    /// so a run is reproducible on any machine. Not written to a resolved configuration at
    /// its default.
    #[serde(skip_serializing_if = "is_default_shards")]
    pub gradient_shards: usize,
    /// Run each evaluation on its own thread, on a snapshot of the networks, while
    /// training goes on; it is reported when the next one is due. The reports are the
    /// same, only their time columns differ (the phases then share the cores, so
    /// `update_time_s` includes the contention). Worth it with idle cores; on this
    /// project's 2-core machine it saved 0–4 % of a DVRL or SLAC run (2026-12-15,
    /// `harness bench`, 2 rounds), so the default (`false`) evaluates in the loop, as
    /// the reference does. Not written to a resolved configuration at its default.
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    pub overlap_evaluation: bool,
}

/// The default of [`SacConfig::gradient_shards`].
pub const DEFAULT_GRADIENT_SHARDS: usize = 2;

/// `skip_serializing_if` predicate: `gradient_shards` at its default.
fn is_default_shards(v: &usize) -> bool {
    *v == DEFAULT_GRADIENT_SHARDS
}

impl Default for SacConfig {
    fn default() -> Self {
        Self {
            total_time_steps: 1_000_000,
            buffer_size: 1_000_000,
            learning_starts: 5_000,
            num_belief_particles: 32,
            policy_lr: 3e-4,
            critic_lr: 1e-3,
            adam_beta1: 0.9,
            adam_beta2: 0.999,
            adam_epsilon: 1e-8,
            alpha: 0.2,
            auto_alpha: false,
            target_entropy: None,
            alpha_lr: 3e-4,
            gamma: 0.99,
            tau: 0.005,
            hidden: 256,
            log_std_min: -5.0,
            log_std_max: 2.0,
            eval_rollouts: 1024,
            eval_every_episodes: 20,
            gradient_shards: DEFAULT_GRADIENT_SHARDS,
            overlap_evaluation: false,
        }
    }
}

impl SacConfig {
    /// The README settings recommended for the paper runs: 5·10⁵ steps and buffer.
    pub fn paper() -> Self {
        Self {
            total_time_steps: 500_000,
            buffer_size: 500_000,
            ..Self::default()
        }
    }
}

/// The reference's bugs and quirks (BASELINES.md §8.3). Every field `false` (the
/// default) is the fixed behaviour; each field `true` reproduces one reference quirk;
/// `reference_compat = true` reproduces all of them regardless of the others.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Quirks {
    /// Turn every quirk below on: the reference-faithful mode that reproduces the
    /// paper's baseline curves.
    pub reference_compat: bool,
    /// Q1: DVRL's actor loss feeds the policy the *next* belief `b_{t+1}` while the
    /// critic sees `b_t` (fixed: both see `b_t`, one time step consistently).
    pub dvrl_actor_next_belief: bool,
    /// Q2: DualSMC's planner starts from unnormalised weights `W⁰ = 1`, so systematic
    /// resampling picks parent 0 for every particle and the planner returns the first
    /// policy sample (fixed: `W⁰ = 1/P`, an advantage-weighted SMC planner).
    pub dsmc_unnormalised_planner_init: bool,
    /// Q3: DualSMC's losses and evaluation feed the policy the raw, unevenly weighted
    /// particles (fixed: the same adaptive resampling the planner applies, everywhere).
    pub dsmc_raw_policy_input: bool,
    /// Q4: reject `P ≠ M` (the reference sizes the policy encoder from `P` but runs it
    /// on `M` particles; fixed: the encoder is sized from `M`, any `P` works).
    pub dsmc_require_p_equals_m: bool,
    /// Q10: the planner started at `t = T` never sets done and plans past the horizon
    /// (fixed: `τ ≥ T` counts as done).
    pub dsmc_planner_past_horizon: bool,
}

impl Quirks {
    /// All quirks on.
    pub fn reference() -> Self {
        Self {
            reference_compat: true,
            ..Self::default()
        }
    }
    /// Effective Q1.
    pub fn dvrl_actor_next_belief(&self) -> bool {
        self.reference_compat || self.dvrl_actor_next_belief
    }
    /// Effective Q2.
    pub fn dsmc_unnormalised_planner_init(&self) -> bool {
        self.reference_compat || self.dsmc_unnormalised_planner_init
    }
    /// Effective Q3.
    pub fn dsmc_raw_policy_input(&self) -> bool {
        self.reference_compat || self.dsmc_raw_policy_input
    }
    /// Effective Q4.
    pub fn dsmc_require_p_equals_m(&self) -> bool {
        self.reference_compat || self.dsmc_require_p_equals_m
    }
    /// Effective Q10.
    pub fn dsmc_planner_past_horizon(&self) -> bool {
        self.reference_compat || self.dsmc_planner_past_horizon
    }
    /// Each single quirk switch with its value and the method it belongs to. (The
    /// destructuring names every field, so a new quirk does not compile until it is
    /// listed here.)
    fn switches(&self) -> [(&'static str, bool, &'static str); 5] {
        let Quirks {
            reference_compat: _,
            dvrl_actor_next_belief,
            dsmc_unnormalised_planner_init,
            dsmc_raw_policy_input,
            dsmc_require_p_equals_m,
            dsmc_planner_past_horizon,
        } = *self;
        [
            ("dvrl_actor_next_belief", dvrl_actor_next_belief, Self::DVRL),
            (
                "dsmc_unnormalised_planner_init",
                dsmc_unnormalised_planner_init,
                Self::DUALSMC,
            ),
            (
                "dsmc_raw_policy_input",
                dsmc_raw_policy_input,
                Self::DUALSMC,
            ),
            (
                "dsmc_require_p_equals_m",
                dsmc_require_p_equals_m,
                Self::DUALSMC,
            ),
            (
                "dsmc_planner_past_horizon",
                dsmc_planner_past_horizon,
                Self::DUALSMC,
            ),
        ]
    }
    /// [`Quirks::check_method`]'s name of DVRL.
    pub const DVRL: &'static str = "DVRL";
    /// [`Quirks::check_method`]'s name of DualSMC.
    pub const DUALSMC: &'static str = "DualSMC";
    /// Errors if a quirk of another method than `method` ([`Quirks::DVRL`],
    /// [`Quirks::DUALSMC`]) is switched on: it would do nothing, so the run would not be
    /// what its configuration says.
    pub fn check_method(&self, method: &str) -> Result<(), crate::BaselineError> {
        assert!(
            [Self::DVRL, Self::DUALSMC].contains(&method),
            "no quirks of a method {method}"
        );
        match self
            .switches()
            .into_iter()
            .find(|&(_, on, of)| on && of != method)
        {
            None => Ok(()),
            Some((name, _, of)) => Err(crate::BaselineError::InvalidConfig(format!(
                "quirks.{name} is a {of} quirk and does nothing in {method}; switch it off \
                 ({method}'s own: {})",
                self.switches()
                    .iter()
                    .filter(|(_, _, m)| *m == method)
                    .map(|(n, _, _)| *n)
                    .collect::<Vec<_>>()
                    .join(", ")
            ))),
        }
    }
}

/// SLAC (BASELINES.md §4): GRU actor on observations, twin state critics on one
/// belief sample, whole-episode replay.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SlacConfig {
    /// The SAC core and outer loop.
    pub sac: SacConfig,
    /// Episodes per batch.
    pub batch_size: usize,
    /// Gradient steps per collected episode (`G`; the reference always takes 1, §7.1).
    /// Each step draws a fresh batch of `batch_size` episodes, as DVRL's and DualSMC's
    /// `G` do. Not written to a resolved configuration when it is 1.
    #[serde(skip_serializing_if = "is_one")]
    pub num_batches: usize,
    /// How the gradient step computes its gradients: `"fused"` (the default), by the
    /// hand-written passes of [`crate::fused`] (back-propagation through time included),
    /// or `"autodiff"`, by burn's autodiff. The two agree to f32 rounding. Not written to
    /// a resolved configuration at its default.
    #[serde(skip_serializing_if = "is_default_gradients")]
    pub gradients: Gradients,
    /// The actor's GRU encoder layout (BASELINES.md §8.1.1, P3O.md §13 D1/D2):
    /// `Reference` (the default, as the authors' code: `Dense → LN → ReLU`, input `z`) or
    /// `Appendix` (Table 1: `Dense → ReLU → LN`, a final Dense, input `(z, a_prev)`). Not
    /// written to a resolved configuration at its default.
    #[serde(skip_serializing_if = "is_reference_layout")]
    pub encoder_layout: EncoderLayout,
    /// Whether the actor's GRU encoder reads `concat(z_t, a_{t−1})` (the previous
    /// behaviour action, zero at `t = 0`), changing the input alone, as P3O's
    /// `encoder_uses_action`; `None` (default): the layout's own input. Not written to a
    /// resolved configuration when `None`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub encoder_uses_action: Option<bool>,
}

impl Default for SlacConfig {
    fn default() -> Self {
        Self {
            sac: SacConfig::default(),
            batch_size: 16,
            num_batches: 1,
            gradients: Gradients::default(),
            encoder_layout: EncoderLayout::Reference,
            encoder_uses_action: None,
        }
    }
}

/// `skip_serializing_if` predicate: the encoder layout is the reference's.
fn is_reference_layout(layout: &EncoderLayout) -> bool {
    *layout == EncoderLayout::Reference
}

/// `skip_serializing_if` predicate: the value is the default 1.
fn is_one(v: &usize) -> bool {
    *v == 1
}

impl SlacConfig {
    /// The paper-run preset (README column).
    pub fn paper() -> Self {
        Self {
            sac: SacConfig::paper(),
            ..Self::default()
        }
    }
    /// The preset for `task` (the same for every task: the reference has none per task).
    pub fn preset(_task: TaskName) -> Self {
        Self::paper()
    }

    /// The actor's GRU encoder for `d_z` observations and `d_a` actions, as
    /// `encoder_layout` and `encoder_uses_action` say.
    pub fn encoder(&self, obs_dim: usize, action_dim: usize) -> GruEncoderConfig {
        let mut encoder = GruEncoderConfig::new(obs_dim, action_dim);
        encoder.layout = self.encoder_layout;
        encoder.uses_action = self.encoder_uses_action;
        encoder
    }
}

/// DVRL (BASELINES.md §5): linear belief encoders, twin critics sharing one encoder,
/// transition replay.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DvrlConfig {
    /// The SAC core and outer loop.
    pub sac: SacConfig,
    /// Transitions per batch.
    pub batch_size: usize,
    /// Gradient steps per collected episode (`G`).
    pub num_batches: usize,
    /// Output width of the linear belief encoders (32).
    pub encoder_dim: usize,
    /// Reference quirks (only Q1 applies to DVRL).
    pub quirks: Quirks,
    /// How the gradient step computes its gradients: `"fused"` (the default), by the
    /// hand-written passes of [`crate::fused`], or `"autodiff"`, by burn's autodiff. The
    /// two agree to f32 rounding. Not written to a resolved configuration at its default.
    #[serde(skip_serializing_if = "is_default_gradients")]
    pub gradients: Gradients,
}

/// `skip_serializing_if` predicate: `gradients` at its default.
fn is_default_gradients(g: &Gradients) -> bool {
    *g == Gradients::default()
}

impl Default for DvrlConfig {
    fn default() -> Self {
        Self {
            sac: SacConfig::default(),
            batch_size: 256,
            num_batches: 8,
            encoder_dim: 32,
            quirks: Quirks::default(),
            gradients: Gradients::default(),
        }
    }
}

impl DvrlConfig {
    /// The paper-run preset (README column).
    pub fn paper() -> Self {
        Self {
            sac: SacConfig::paper(),
            ..Self::default()
        }
    }
    /// The preset for `task` (the same for every task: the reference has none per task).
    pub fn preset(_task: TaskName) -> Self {
        Self::paper()
    }
}

/// DualSMC (BASELINES.md §6): particle-set policy, single-head state critic, SMC
/// planner for behaviour actions.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DsmcConfig {
    /// The SAC core and outer loop.
    pub sac: SacConfig,
    /// Transitions per batch.
    pub batch_size: usize,
    /// Gradient steps per collected episode (`G`).
    pub num_batches: usize,
    /// Output width of the linear particle-set encoder (32).
    pub encoder_dim: usize,
    /// Planner particles `P`.
    pub num_planner_particles: usize,
    /// Planner depth `K` (10 in the config, 5 in the README).
    pub num_planner_steps: usize,
    /// Reference quirks (Q2, Q3, Q4 and Q10 apply to DualSMC).
    pub quirks: Quirks,
    /// When the Q2 quirk is on, skip the planner's simulations, whose result is known
    /// (the first policy sample, §6.4): the same action from the same random stream, a
    /// fraction of the time (light-dark-2d at the README settings: 4.0 s per 1000 steps in
    /// place of 23.8, `harness bench`, 2026-12-17). On by default, as §6.4 allows; the
    /// skipped simulations draw no random numbers, so later draws differ from a run
    /// without the skip (the same law). Turn it off only to reproduce the reference's
    /// wall-clock cost. No effect without Q2 (the planner then really plans).
    pub skip_collapsed_planner: bool,
    /// How the gradient step computes its gradients: `"fused"` (the default), by the
    /// hand-written passes of [`crate::fused`], or `"autodiff"`, by burn's autodiff. The
    /// two agree to f32 rounding. Not written to a resolved configuration at its default.
    #[serde(skip_serializing_if = "is_default_gradients")]
    pub gradients: Gradients,
}

impl Default for DsmcConfig {
    fn default() -> Self {
        Self {
            sac: SacConfig::default(),
            batch_size: 256,
            num_batches: 8,
            encoder_dim: 32,
            num_planner_particles: 32,
            num_planner_steps: 10,
            quirks: Quirks::default(),
            skip_collapsed_planner: true,
            gradients: Gradients::default(),
        }
    }
}

impl DsmcConfig {
    /// The paper-run preset (README column, `K = 5`).
    pub fn paper() -> Self {
        Self {
            sac: SacConfig::paper(),
            num_planner_steps: 5,
            ..Self::default()
        }
    }
    /// The preset for `task` (the same for every task: the reference has none per task).
    pub fn preset(_task: TaskName) -> Self {
        Self::paper()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_the_spec_table() {
        let c = SacConfig::default();
        assert_eq!(c.total_time_steps, 1_000_000);
        assert_eq!(c.buffer_size, 1_000_000);
        assert_eq!(c.learning_starts, 5_000);
        assert_eq!(c.num_belief_particles, 32);
        assert_eq!(
            (c.policy_lr, c.critic_lr, c.adam_epsilon),
            (3e-4, 1e-3, 1e-8)
        );
        assert_eq!((c.alpha, c.gamma, c.tau), (0.2, 0.99, 0.005));
        assert!(!c.auto_alpha);
        assert_eq!((c.eval_rollouts, c.eval_every_episodes), (1024, 20));
        assert_eq!(SlacConfig::default().batch_size, 16);
        let d = DvrlConfig::default();
        assert_eq!((d.batch_size, d.num_batches, d.encoder_dim), (256, 8, 32));
        let s = DsmcConfig::default();
        assert_eq!((s.num_planner_particles, s.num_planner_steps), (32, 10));
        assert_eq!(DsmcConfig::paper().num_planner_steps, 5);
        assert_eq!(
            DsmcConfig::preset(TaskName::LightDark2d)
                .sac
                .total_time_steps,
            500_000
        );
        assert_eq!(
            SlacConfig::preset(TaskName::Pendulum).sac.buffer_size,
            500_000
        );
    }

    #[test]
    fn quirks_are_fixed_by_default_and_one_switch_restores_them() {
        let q = Quirks::default();
        assert!(!q.dvrl_actor_next_belief() && !q.dsmc_unnormalised_planner_init());
        assert!(!q.dsmc_raw_policy_input() && !q.dsmc_require_p_equals_m());
        assert!(!q.dsmc_planner_past_horizon());
        let r = Quirks::reference();
        assert!(r.dvrl_actor_next_belief() && r.dsmc_unnormalised_planner_init());
        assert!(r.dsmc_raw_policy_input() && r.dsmc_require_p_equals_m());
        assert!(r.dsmc_planner_past_horizon());
        let one = Quirks {
            dsmc_unnormalised_planner_init: true,
            ..Quirks::default()
        };
        assert!(one.dsmc_unnormalised_planner_init() && !one.dvrl_actor_next_belief());
    }

    /// A method refuses another method's quirk (it would do nothing) and takes its own
    /// and `reference_compat`.
    #[test]
    fn a_quirk_of_another_method_is_refused() {
        let dsmc_quirk = Quirks {
            dsmc_raw_policy_input: true,
            ..Quirks::default()
        };
        let e = dsmc_quirk
            .check_method(Quirks::DVRL)
            .unwrap_err()
            .to_string();
        assert_eq!(
            e,
            "invalid baseline configuration: quirks.dsmc_raw_policy_input is a DualSMC quirk and does nothing in DVRL; switch it off (DVRL's own: dvrl_actor_next_belief)"
        );
        assert_eq!(dsmc_quirk.check_method(Quirks::DUALSMC), Ok(()));
        let dvrl_quirk = Quirks {
            dvrl_actor_next_belief: true,
            ..Quirks::default()
        };
        let e = dvrl_quirk
            .check_method(Quirks::DUALSMC)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("quirks.dvrl_actor_next_belief is a DVRL quirk"),
            "{e}"
        );
        assert!(e.contains("(DualSMC's own: dsmc_unnormalised_planner_init, dsmc_raw_policy_input, dsmc_require_p_equals_m, dsmc_planner_past_horizon)"), "{e}");
        for method in [Quirks::DVRL, Quirks::DUALSMC] {
            assert_eq!(Quirks::reference().check_method(method), Ok(()));
            assert_eq!(Quirks::default().check_method(method), Ok(()));
        }
    }
}
