//! Configuration of the nested SMC and of trajectory extraction, with the spec's
//! defaults (P3O.md §10, §15).

use envs::{ResampleWhen, Resampler};
use serde::{Deserialize, Serialize};

/// The nested SMC forward pass (P3O.md §6).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SmcConfig {
    /// Outer ("history") particles `N` (default 128).
    pub num_history_particles: usize,
    /// Inner ("belief") particles `M` per history particle (default 32).
    pub num_belief_particles: usize,
    /// Tempering `η`, the inverse temperature of the potential (default 0.3).
    pub tempering: f64,
    /// Slew-rate penalty `λ` inside the potential (default 0.05).
    pub slew_rate_penalty: f64,
    /// Outer resampler (default systematic).
    pub history_resampler: Resampler,
    /// When the outer filter resamples (§15 `history_resampling`): `adaptive`, at
    /// `ESS < 0.75·N` (the reference, default), or `every-step`; with the multinomial
    /// `history_resampler` the latter is the setting the Dau–Chopin backward sampler
    /// assumes (D9). Not written to a resolved configuration when adaptive.
    #[serde(skip_serializing_if = "ResampleWhen::is_adaptive")]
    pub history_resampling: ResampleWhen,
    /// Inner resampler. The reference uses multinomial exactly when backward
    /// sampling is on (eq. 14 assumes i.i.d. categorical indices, D8), systematic
    /// otherwise; the default here is multinomial, matching the default extraction.
    pub belief_resampler: Resampler,
    /// When each belief resamples (§15 `belief_resampling`): `adaptive`, at
    /// `ESS < 0.75·M` (the reference, default), or `every-step`, which makes eq. (14)'s
    /// integration over the inner resampling indices exact (D8). Not written to a
    /// resolved configuration when adaptive.
    #[serde(skip_serializing_if = "ResampleWhen::is_adaptive")]
    pub belief_resampling: ResampleWhen,
}

impl Default for SmcConfig {
    fn default() -> Self {
        Self {
            num_history_particles: 128,
            num_belief_particles: 32,
            tempering: 0.3,
            slew_rate_penalty: 0.05,
            history_resampler: Resampler::Systematic,
            history_resampling: ResampleWhen::Adaptive,
            belief_resampler: Resampler::Multinomial,
            belief_resampling: ResampleWhen::Adaptive,
        }
    }
}

/// Which weights enter the belief transition marginal of eq. (14) (P3O.md §7.3, D7).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum TransMargWeights {
    /// `LSE_k[log f + log W_k]` with normalised weights, as in the paper (default).
    #[default]
    Normalised,
    /// `LSE_k[log f + lw_k]` with the stored unnormalised log-weights, as the reference
    /// code does (adds `M·LSE(lw)` per candidate).
    Reference,
}

/// How trajectories are extracted from one SMC run (P3O.md §7).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case", deny_unknown_fields)]
pub enum Extraction {
    /// Genealogy tracing of `N` paths (§7.1).
    Tracing {
        /// Draw the `N` final particles from `W_T` with the outer resampler (reference
        /// default, and the default when only `kind` is given), instead of taking each
        /// final particle once.
        #[serde(default = "default_resample")]
        resample: bool,
    },
    /// MCMC backward sampling of `⌊N·mult⌋` paths (§7.4).
    Mcmc {
        /// Paths per outer particle (default 2).
        #[serde(default = "default_mult")]
        mult: f64,
    },
    /// Full forward-filtering backward-sampling of `⌊N·mult⌋` paths (§7.5); costs `N`
    /// times more than MCMC, for small `N`.
    Ffbs {
        /// Paths per outer particle (default 2, the reference's `backward_sampling_mult`).
        #[serde(default = "default_mult")]
        mult: f64,
    },
}

/// [`Extraction::Tracing`]'s `resample` when a configuration gives only the kind.
fn default_resample() -> bool {
    true
}

/// The paths per outer particle of MCMC and FFBS when a configuration gives only the
/// kind (the reference's `backward_sampling_mult`).
fn default_mult() -> f64 {
    2.0
}

impl Default for Extraction {
    fn default() -> Self {
        Extraction::Mcmc {
            mult: default_mult(),
        }
    }
}

impl Extraction {
    /// Number of paths extracted from a run with `n` outer particles.
    pub fn num_paths(&self, n: usize) -> usize {
        match *self {
            Extraction::Tracing { .. } => n,
            Extraction::Mcmc { mult } | Extraction::Ffbs { mult } => {
                (n as f64 * mult).floor().max(0.0) as usize
            }
        }
    }
}

/// Trajectory extraction settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ExtractConfig {
    /// The method (default MCMC backward sampling with `mult = 2`).
    pub method: Extraction,
    /// Weights in eq. (14) (default normalised, D7).
    pub trans_marg_weights: TransMargWeights,
    /// Delayed acceptance in MCMC backward sampling: accept first on the cheap factor
    /// (eq. 14 plus the potential), and only then on the policy factor `SEQ_LOGP`
    /// (default on, as issue #3 asks of an exact and faster step; `false` is the
    /// reference's plain MH step, P3O.md §7.4).
    ///
    /// Both kernels leave the backward target invariant, but the sampler takes one step
    /// from the genealogical parent, which is not a draw from that target, so the two do
    /// not give paths of the same law: the two-stage acceptance `min(1, a)·min(1, b)` is
    /// never above the plain `min(1, ab)`, and the chain stays at the parent more often.
    /// On the SMC tests' tiny model (T = 2, N = 3, M = 2, η = λ = 1, 60 000 paths) the
    /// move rate is 0.193 against plain MH's 0.221; on the paper's tasks both chains
    /// essentially never leave the parent (§7.4, D10), so training is unaffected there.
    pub delayed_acceptance: bool,
}

impl Default for ExtractConfig {
    fn default() -> Self {
        Self {
            method: Extraction::default(),
            trans_marg_weights: TransMargWeights::Normalised,
            delayed_acceptance: true,
        }
    }
}
