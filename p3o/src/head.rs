//! The Gaussian action head in f64 (P3O.md §8.1): the tanh-squashed diagonal Gaussian of
//! the GRU and attention policies, and the plain Gaussian of the linear policy.
//!
//! Networks produce the pre-squash mean `μ`; the log-std `ρ` is a free vector that does
//! not depend on the input. The SMC draws actions and scores them here, in f64, so the
//! weights never see f32 rounding of the log-densities.

use envs::pomdp::HALF_LN_2PI;

/// Clip applied before `artanh` when scoring a squashed action: `|x| ≤ 5.298…`.
pub const TANH_INVERSE_CLIP: f64 = 0.99995;

/// `log(1 − tanh²x) = 2·(log 2 − x − softplus(−2x))`, stable for all `x`.
#[inline]
pub fn tanh_log_det(x: f64) -> f64 {
    2.0 * (std::f64::consts::LN_2 - x - softplus(-2.0 * x))
}

/// `log(1 + eˣ)`, stable.
#[inline]
pub fn softplus(x: f64) -> f64 {
    if x > 0.0 {
        x + (-x).exp().ln_1p()
    } else {
        x.exp().ln_1p()
    }
}

/// The action for pre-squash mean `mu`, log-std `rho` and standard normal `eps`
/// (`eps = 0` gives the deterministic action): `tanh(μ + σε)` if `squashed`, else
/// `μ + σε`.
#[inline]
pub fn action(mu: f64, rho: f64, eps: f64, squashed: bool) -> f64 {
    let x = mu + rho.exp() * eps;
    if squashed { x.tanh() } else { x }
}

/// The pre-squash point an action is scored at: `artanh(clip(a, ±0.99995))` for squashed
/// heads, `a` itself otherwise.
#[inline]
pub fn pre_image(a: f64, squashed: bool) -> f64 {
    if squashed {
        a.clamp(-TANH_INVERSE_CLIP, TANH_INVERSE_CLIP).atanh()
    } else {
        a
    }
}

/// `log π(a)` summed over the action components: for squashed heads
/// `x = artanh(clip(a))`, `Σ log N(x; μ, σ²) − ℓdj(x)`; for plain heads `Σ log N(a; μ, σ²)`.
#[inline]
pub fn log_prob(a: &[f64], mu: &[f64], rho: &[f64], squashed: bool) -> f64 {
    let mut acc = 0.0;
    for i in 0..a.len() {
        let x = pre_image(a[i], squashed);
        let r = (x - mu[i]) * (-rho[i]).exp();
        acc += -0.5 * r * r - rho[i] - HALF_LN_2PI;
        if squashed {
            acc -= tanh_log_det(x);
        }
    }
    acc
}

/// Entropy of the base (pre-squash) Gaussian, as the reference logs it:
/// `½·d_a·log(2πe) + Σ ρ_i`.
pub fn base_entropy(rho: &[f64]) -> f64 {
    rho.len() as f64 * (HALF_LN_2PI + 0.5) + rho.iter().sum::<f64>()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tanh_gaussian_oracles() {
        // P3O.md §14.2: μ = (0.3, −0.2), σ = (1, 0.5).
        let mu = [0.3, -0.2];
        let rho = [0.0, 0.5f64.ln()];
        let cases = [
            ([0.5, -0.9], -2.464478242728103),
            ([0.0, 0.0], -1.2697298858494),
            ([0.99999, -0.3], -4.355568690197142),
        ];
        for (a, want) in cases {
            let got = log_prob(&a, &mu, &rho, true);
            assert!((got - want).abs() < 1e-12, "a = {a:?}: {got} vs {want}");
        }
        assert!((tanh_log_det(0.7) - (-0.45454046)).abs() < 1e-8);
        assert!((tanh_log_det(-1.2) - (-1.18737794)).abs() < 1e-8);
        // BASELINES.md §3.3: ℓdj(0) = 0, ℓdj(1) = −0.8676.
        assert!(tanh_log_det(0.0).abs() < 1e-15);
        assert!((tanh_log_det(1.0) - (-0.8676)).abs() < 1e-4);
        // ℓdj(x) = log(1 − tanh²x) where that is computable.
        for x in [-3.0, -0.4, 0.2, 2.5] {
            let direct = (1.0 - f64::tanh(x).powi(2)).ln();
            assert!((tanh_log_det(x) - direct).abs() < 1e-12);
        }
        assert!(tanh_log_det(400.0).is_finite() && tanh_log_det(-400.0).is_finite());
    }

    #[test]
    fn plain_gaussian_and_actions() {
        let lp = log_prob(&[1.0], &[0.0], &[0.0], false);
        assert!((lp - (-0.5 - HALF_LN_2PI)).abs() < 1e-15);
        assert_eq!(action(0.3, 0.0, 0.0, true), 0.3f64.tanh());
        assert_eq!(action(0.3, 1f64.ln(), 2.0, false), 2.3);
        assert!(
            (base_entropy(&[0.0]) - 0.5 * (2.0 * std::f64::consts::PI * std::f64::consts::E).ln())
                .abs()
                < 1e-12
        );
    }
}
