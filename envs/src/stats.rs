//! Weighted particle summaries and sample statistics.

/// Weighted mean `Σ_m W_m x_m` of `particles` (row-major, `dim` columns) with normalised
/// weights.
pub fn weighted_mean(particles: &[f64], dim: usize, weights: &[f64], out: &mut [f64]) {
    out.fill(0.0);
    for (x, &w) in particles.chunks_exact(dim).zip(weights) {
        for i in 0..dim {
            out[i] += w * x[i];
        }
    }
}

/// Weighted covariance `Σ_m W_m (x_m − μ)(x_m − μ)ᵀ` (no bias correction), row-major
/// `dim × dim`, with normalised weights.
pub fn weighted_cov(particles: &[f64], dim: usize, weights: &[f64], out: &mut [f64]) {
    let mut mu = vec![0.0; dim];
    weighted_mean_cov(particles, dim, weights, &mut mu, out);
}

/// [`weighted_mean`] into `mean` and [`weighted_cov`] into `cov` in one call (the same
/// values: the covariance is taken about that mean).
pub fn weighted_mean_cov(
    particles: &[f64],
    dim: usize,
    weights: &[f64],
    mean: &mut [f64],
    cov: &mut [f64],
) {
    weighted_mean(particles, dim, weights, mean);
    cov.fill(0.0);
    for (x, &w) in particles.chunks_exact(dim).zip(weights) {
        for i in 0..dim {
            let di = x[i] - mean[i];
            for j in 0..dim {
                cov[i * dim + j] += w * di * (x[j] - mean[j]);
            }
        }
    }
}

/// Mean and standard error of the mean (sample std with ddof = 1, over √n).
pub fn mean_sem(x: &[f64]) -> (f64, f64) {
    let n = x.len() as f64;
    if x.is_empty() {
        return (f64::NAN, f64::NAN);
    }
    let mean = x.iter().sum::<f64>() / n;
    if x.len() < 2 {
        return (mean, f64::NAN);
    }
    let var = x.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1.0);
    (mean, (var / n).sqrt())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn weighted_covariance_oracle() {
        // P3O.md §14.2.
        let x = [0.0, 1.0, 2.0, 0.0, 1.0, 1.0];
        let w = [0.5, 0.25, 0.25];
        let mut cov = [0.0; 4];
        weighted_cov(&x, 2, &w, &mut cov);
        let expected = [0.6875, -0.3125, -0.3125, 0.1875];
        for (c, e) in cov.iter().zip(expected) {
            assert!((c - e).abs() < 1e-15, "{cov:?}");
        }
        let mut mu = [0.0; 2];
        weighted_mean(&x, 2, &w, &mut mu);
        assert_eq!(mu, [0.75, 0.75]);
        // Both in one call: the same values.
        let (mut mu2, mut cov2) = ([0.0; 2], [0.0; 4]);
        weighted_mean_cov(&x, 2, &w, &mut mu2, &mut cov2);
        assert_eq!((mu2, cov2), (mu, cov));
    }

    #[test]
    fn mean_sem_uses_ddof_one() {
        let (m, s) = mean_sem(&[1.0, 2.0, 3.0, 4.0]);
        assert_eq!(m, 2.5);
        assert!((s - (5.0f64 / 3.0 / 4.0).sqrt()).abs() < 1e-15);
    }
}
