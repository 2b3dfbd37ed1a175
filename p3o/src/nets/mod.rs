//! The networks of P3O and its baselines (P3O.md §8–9), in burn 0.22.1.
//!
//! * [`init`]: flax-default initialisation from our seeded streams;
//! * [`blocks`]: the reusable blocks — [`Mlp`], [`GruCell`], [`GruEncoder`],
//!   [`AttentionEncoder`] — each with a `Config` whose `init(&device)` builds it.

pub mod blocks;
pub mod init;

pub use blocks::{
    Activation, AttentionEncoder, AttentionEncoderConfig, EncoderLayout, GruCell, GruCellConfig,
    GruEncoder, GruEncoderConfig, Mlp, MlpConfig,
};
