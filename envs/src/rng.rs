//! Seedable, thread-count-independent random streams.
//!
//! Every random draw in p3o-rs comes from a [`Rng`] obtained with [`stream`], whose
//! state is a pure function of the run seed and a *key path* naming the consumer
//! (stage, iteration, time step, particle, rollout …). Two consumers with different
//! paths get statistically independent streams, and the stream a rollout or particle
//! sees does not depend on which thread runs it, so results are bit-identical for any
//! number of rayon threads.

use rand::SeedableRng;

/// The generator used everywhere: xoshiro256++ (fast, 256-bit state, passes BigCrush).
pub type Rng = rand::rngs::Xoshiro256PlusPlus;

/// SplitMix64 finaliser: a bijective 64-bit mixer with full avalanche.
#[inline]
fn mix64(mut z: u64) -> u64 {
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

/// Hash a seed and a key path into one 64-bit stream identifier.
///
/// The path is absorbed word by word with distinct round constants, so `[1, 2]`,
/// `[2, 1]` and `[1, 2, 0]` all differ.
#[inline]
pub fn stream_id(seed: u64, path: &[u64]) -> u64 {
    const GOLDEN: u64 = 0x9e37_79b9_7f4a_7c15;
    let mut h = mix64(seed ^ 0x5851_f42d_4c95_7f2d);
    for (i, &k) in path.iter().enumerate() {
        h = mix64(h ^ mix64(k.wrapping_add(GOLDEN.wrapping_mul(i as u64 + 1))));
    }
    mix64(h ^ (path.len() as u64))
}

/// The random stream for `path` under `seed`.
#[inline]
pub fn stream(seed: u64, path: &[u64]) -> Rng {
    Rng::seed_from_u64(stream_id(seed, path))
}

/// Well-known first keys of stream paths, so that stages never share a stream.
pub mod tag {
    /// Evaluation rollouts: path `[EVAL, evaluation index, rollout]`.
    pub const EVAL: u64 = 0x45_56_41_4c; // "EVAL"
    /// Particle-filter checks and examples.
    pub const FILTER: u64 = 0x46_49_4c_54; // "FILT"
    /// LQG Monte Carlo: path `[LQG, trajectory]`.
    pub const LQG: u64 = 0x4c_51_47; // "LQG"
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::RngExt;

    #[test]
    fn streams_are_pure_functions_of_seed_and_path() {
        let mut r1 = stream(7, &[1, 2, 3]);
        let mut r2 = stream(7, &[1, 2, 3]);
        for _ in 0..100 {
            assert_eq!(r1.random::<u64>(), r2.random::<u64>());
        }
    }

    #[test]
    fn distinct_paths_give_distinct_streams() {
        let ids = [
            stream_id(0, &[]),
            stream_id(0, &[0]),
            stream_id(0, &[0, 0]),
            stream_id(0, &[1, 2]),
            stream_id(0, &[2, 1]),
            stream_id(1, &[1, 2]),
        ];
        for i in 0..ids.len() {
            for j in 0..i {
                assert_ne!(ids[i], ids[j], "paths {i} and {j} collide");
            }
        }
    }
}
