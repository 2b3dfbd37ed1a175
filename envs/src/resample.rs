//! Small pure functions over (log-)weights: log-sum-exp, normalisation, effective sample
//! size, and the systematic and multinomial resamplers.
//!
//! Resamplers take *normalised* weights and write ancestor indices. The random input is
//! explicit (`u` for systematic resampling) so the exact oracles of the spec can be
//! tested; the `*_with` variants draw it from a [`Rng`].

use crate::rng::Rng;
use rand::RngExt;
use serde::{Deserialize, Serialize};

/// Relative ESS below which the adaptive rule resamples (strictly: `ESS < 0.75·M`).
pub const ESS_THRESHOLD: f64 = 0.75;

/// `log Σ_i exp(x_i)`, shifted by the maximum. Returns `-inf` for an empty slice or when
/// every entry is `-inf`, and `NaN` if any entry is `NaN`.
#[inline]
pub fn log_sum_exp(x: &[f64]) -> f64 {
    let max = x.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    if x.iter().any(|v| v.is_nan()) {
        return f64::NAN;
    }
    if max == f64::NEG_INFINITY {
        return f64::NEG_INFINITY;
    }
    if max == f64::INFINITY {
        return f64::INFINITY;
    }
    let s: f64 = x.iter().map(|&v| (v - max).exp()).sum();
    max + s.ln()
}

/// Effective sample size from (possibly unnormalised) log-weights:
/// `exp(2·LSE(lw) − LSE(2·lw))`.
#[inline]
pub fn ess(log_weights: &[f64]) -> f64 {
    let max = log_weights
        .iter()
        .copied()
        .fold(f64::NEG_INFINITY, f64::max);
    if !max.is_finite() {
        return f64::NAN;
    }
    // Shift by the max: ESS = (Σ e^{x-max})² / Σ e^{2(x-max)}.
    let (mut s1, mut s2) = (0.0, 0.0);
    for &v in log_weights {
        let e = (v - max).exp();
        s1 += e;
        s2 += e * e;
    }
    s1 * s1 / s2
}

/// Write `softmax(log_weights)` into `out` and return the log-normaliser `LSE(log_weights)`.
#[inline]
pub fn normalise(log_weights: &[f64], out: &mut [f64]) -> f64 {
    debug_assert_eq!(log_weights.len(), out.len());
    let lse = log_sum_exp(log_weights);
    for (o, &v) in out.iter_mut().zip(log_weights) {
        *o = (v - lse).exp();
    }
    lse
}

/// Which resampler to use.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum Resampler {
    /// One uniform, `M` evenly spaced positions (low variance; the default).
    #[default]
    Systematic,
    /// `M` independent categorical draws.
    Multinomial,
}

impl Resampler {
    /// Draw `out.len()` ancestor indices from the normalised `weights`.
    pub fn resample(self, weights: &[f64], rng: &mut Rng, out: &mut [usize]) {
        match self {
            Resampler::Systematic => systematic_with(weights, rng, out),
            Resampler::Multinomial => multinomial_with(weights, rng, out),
        }
    }
}

/// When a particle filter resamples (P3O.md §15 `history_resampling` and
/// `belief_resampling`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum ResampleWhen {
    /// The adaptive rule, `ESS < 0.75·n` (strict; the reference, and the default).
    #[default]
    Adaptive,
    /// At every step, whatever the ESS. For the beliefs this makes eq. (14)'s
    /// integration over the resampling indices exact (D8); for the history particles,
    /// with the multinomial resampler, it is the setting the Dau–Chopin backward
    /// sampler assumes (D9).
    EveryStep,
}

impl ResampleWhen {
    /// Whether a filter of `n` particles whose weights have effective sample size `ess`
    /// resamples now.
    #[inline]
    pub fn due(self, ess: f64, n: usize) -> bool {
        match self {
            ResampleWhen::Adaptive => ess < ESS_THRESHOLD * n as f64,
            ResampleWhen::EveryStep => true,
        }
    }

    /// Whether this is the default, [`ResampleWhen::Adaptive`] (a `skip_serializing_if`
    /// predicate: configurations written before the switch existed stay the same).
    pub fn is_adaptive(&self) -> bool {
        *self == ResampleWhen::Adaptive
    }
}

/// Systematic resampling with the given uniform `u ∈ [0, 1)`: for `j = 0..K−1` the
/// index is the first `i` with `cumsum(W)_i ≥ (j + u)/K` (a left-sided search), clipped
/// to `n − 1` in case the cumulative sum falls short of 1 by rounding.
pub fn systematic(weights: &[f64], u: f64, out: &mut [usize]) {
    let n = weights.len();
    let k = out.len();
    assert!(n > 0, "systematic resampling needs at least one weight");
    let mut i = 0;
    let mut cum = weights[0];
    for (j, o) in out.iter_mut().enumerate() {
        let pos = (j as f64 + u) / k as f64;
        while cum < pos && i < n - 1 {
            i += 1;
            cum += weights[i];
        }
        *o = i;
    }
}

/// Systematic resampling drawing its uniform from `rng`.
pub fn systematic_with(weights: &[f64], rng: &mut Rng, out: &mut [usize]) {
    let u: f64 = rng.random();
    systematic(weights, u, out);
}

/// Index of the first cumulative weight `≥ r` (left-sided search), clipped to `n − 1`.
#[inline]
fn search_left(cumulative: &[f64], r: f64) -> usize {
    cumulative
        .partition_point(|&c| c < r)
        .min(cumulative.len() - 1)
}

/// Multinomial resampling: `K` independent categorical draws by inverse CDF
/// (`r = c_{n−1}·(1 − u)`, first `i` with `c_i ≥ r`, as the reference does).
pub fn multinomial_with(weights: &[f64], rng: &mut Rng, out: &mut [usize]) {
    let mut cumulative = Vec::with_capacity(weights.len());
    let mut acc = 0.0;
    for &w in weights {
        acc += w;
        cumulative.push(acc);
    }
    let total = acc;
    for o in out.iter_mut() {
        let u: f64 = rng.random();
        *o = search_left(&cumulative, total * (1.0 - u));
    }
}

/// One categorical draw from the normalised `weights`, by the same inverse-CDF rule.
#[inline]
pub fn categorical(weights: &[f64], rng: &mut Rng) -> usize {
    let u: f64 = rng.random();
    let r = 1.0 - u;
    let mut acc = 0.0;
    for (i, &w) in weights.iter().enumerate() {
        acc += w;
        if acc >= r {
            return i;
        }
    }
    // The weights summed to a little under 1 by rounding and `r` was above the sum: the
    // last index with positive weight (never a particle of weight zero).
    weights
        .iter()
        .rposition(|&w| w > 0.0)
        .unwrap_or(weights.len() - 1)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::stream;

    #[test]
    fn systematic_oracles() {
        // P3O.md §14.2 and BASELINES.md §3.1.
        let w = [0.1, 0.2, 0.3, 0.4];
        let mut idx = [0usize; 4];
        systematic(&w, 0.5, &mut idx);
        assert_eq!(idx, [1, 2, 3, 3]);
        systematic(&w, 0.0, &mut idx);
        assert_eq!(idx, [0, 1, 2, 3]);
        // Unnormalised all-ones weights: every position is already covered by c_0 = 1.
        let ones = [1.0; 5];
        let mut idx5 = [9usize; 5];
        systematic(&ones, 0.5, &mut idx5);
        assert_eq!(idx5, [0; 5]);
    }

    #[test]
    fn systematic_clips_when_cumsum_falls_short() {
        let w = [0.2, 0.2, 0.2, 0.2, 0.2 - 1e-12];
        let mut idx = [0usize; 5];
        systematic(&w, 0.999_999_999_999, &mut idx);
        assert_eq!(idx[4], 4);
    }

    #[test]
    fn systematic_offspring_counts_are_within_floor_and_ceil() {
        let mut rng = stream(1, &[]);
        for trial in 0..2000 {
            let n = 1 + trial % 37;
            let raw: Vec<f64> = (0..n).map(|_| rng.random::<f64>().powi(3)).collect();
            let total: f64 = raw.iter().sum();
            let w: Vec<f64> = raw.iter().map(|x| x / total).collect();
            let mut idx = vec![0usize; n];
            systematic_with(&w, &mut rng, &mut idx);
            let mut counts = vec![0usize; n];
            for &i in &idx {
                counts[i] += 1;
            }
            for i in 0..n {
                let expected = n as f64 * w[i];
                // Exact arithmetic gives floor(NW_i) ≤ count ≤ ceil(NW_i); the 1e-9 slack
                // only matters when NW_i is an integer up to rounding.
                let lo = (expected - 1e-9).floor() as usize;
                let hi = (expected + 1e-9).ceil() as usize;
                assert!(
                    (lo..=hi).contains(&counts[i]),
                    "trial {trial}: count {} outside [{lo}, {hi}] (N·W = {expected})",
                    counts[i]
                );
            }
        }
    }

    #[test]
    fn ess_oracle() {
        let lw = [0.0, 2f64.ln(), 3f64.ln(), -1.0];
        assert!((ess(&lw) - 2.8686895474904572).abs() < 1e-12);
        // Invariant to a common shift (unnormalised log-weights).
        let shifted: Vec<f64> = lw.iter().map(|x| x + 1234.5).collect();
        assert!((ess(&shifted) - 2.8686895474904572).abs() < 1e-9);
        assert!((ess(&[0.0; 8]) - 8.0).abs() < 1e-12);
    }

    #[test]
    fn log_sum_exp_handles_extremes() {
        assert_eq!(log_sum_exp(&[f64::NEG_INFINITY; 3]), f64::NEG_INFINITY);
        assert!(log_sum_exp(&[0.0, f64::NAN]).is_nan());
        let v = log_sum_exp(&[-1e6, -1e6]);
        assert!((v - (-1e6 + 2f64.ln())).abs() < 1e-9);
        let v = log_sum_exp(&[800.0, 800.0]);
        assert!((v - (800.0 + 2f64.ln())).abs() < 1e-9);
    }

    /// Weights that sum to less than 1 (rounding, here exaggerated) never make the draw
    /// fall through to a trailing particle of weight zero.
    #[test]
    fn categorical_never_picks_a_zero_weight_particle() {
        let mut rng = stream(4, &[]);
        for _ in 0..1000 {
            assert!(categorical(&[0.3, 0.3, 0.0], &mut rng) < 2);
        }
    }

    /// Chi-square goodness of fit of multinomial draws against the weights.
    #[test]
    fn multinomial_frequencies_match_weights() {
        let w = [0.05, 0.15, 0.3, 0.5];
        let mut rng = stream(3, &[]);
        let draws = 200_000;
        let mut idx = vec![0usize; draws];
        multinomial_with(&w, &mut rng, &mut idx);
        let mut counts = [0f64; 4];
        for &i in &idx {
            counts[i] += 1.0;
        }
        let chi2: f64 = (0..4)
            .map(|i| {
                let e = w[i] * draws as f64;
                (counts[i] - e).powi(2) / e
            })
            .sum();
        // 3 degrees of freedom: the 99.9% quantile is 16.27.
        assert!(chi2 < 16.27, "chi2 = {chi2}");
        // Categorical draws too.
        let mut counts = [0f64; 4];
        for _ in 0..draws {
            counts[categorical(&w, &mut rng)] += 1.0;
        }
        let chi2: f64 = (0..4)
            .map(|i| {
                let e = w[i] * draws as f64;
                (counts[i] - e).powi(2) / e
            })
            .sum();
        assert!(chi2 < 16.27, "chi2 = {chi2}");
    }
}
