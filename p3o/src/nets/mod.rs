//! The networks of P3O and its baselines (P3O.md §8–9), in burn 0.22.1.
//!
//! * [`init`]: flax-default initialisation from our seeded streams;
//! * [`blocks`]: the reusable blocks — [`Mlp`], [`GruCell`], [`GruEncoder`],
//!   [`AttentionEncoder`] — each with a `Config` whose `init(&device)` builds it;
//! * [`policies`]: [`RecurrentPolicy`], [`AttentionPolicy`], [`LinearPolicy`], each an
//!   [`crate::SmcPolicy`];
//! * [`data`]: training batches ([`Paths`], [`BeliefPairs`]) and the tensor log-density
//!   of the action head ([`ActionTargets`]);
//! * [`train`]: the losses ([`Fit`]) and the Adam [`Trainer`];
//! * [`optim`]: [`optim::Adam`], burn's Adam update in one pass per parameter;
//! * [`checkpoint`]: a module's parameters and an Adam's moments saved by position, to
//!   go on with training later;
//! * [`frozen`]: f32 inference snapshots of the Dense blocks ([`FrozenMlp`]) for hot
//!   inference loops;
//! * [`fused`]: hand-written training passes (forward with activations kept, backward by
//!   hand) of ReLU Dense networks, for the SAC baselines' update;
//! * [`denormals`]: run a computation with subnormal floats flushed to zero (what the
//!   binaries do around all their work).

pub mod blocks;
pub mod checkpoint;
pub mod data;
pub mod denormals;
pub mod frozen;
pub mod fused;
pub mod init;
pub mod optim;
pub mod policies;
pub mod train;

pub use blocks::{
    Activation, AttentionEncoder, AttentionEncoderConfig, EncoderLayout, GruCell, GruCellConfig,
    GruEncoder, GruEncoderConfig, Mlp, MlpConfig,
};
pub use data::{ActionTargets, BeliefPairs, NetError, Paths, gaussian_log_prob};
pub use frozen::{
    FrozenAttentionEncoder, FrozenGruCell, FrozenGruEncoder, FrozenLayerNorm, FrozenLinear,
    FrozenMlp,
};
pub use policies::{
    AttentionPolicy, AttentionPolicyConfig, FrozenAttentionPolicy, FrozenRecurrentPolicy,
    LinearPolicy, LinearPolicyConfig, MIN_FITTED_VARIANCE, RecurrentPolicy, RecurrentPolicyConfig,
};
pub use train::{Batchable, Fit, Trainer, TrainerConfig, minibatches};

#[cfg(test)]
mod tests;
