//! Parameter initialisation with the flax defaults of the reference (P3O.md §8.7), drawn
//! from our own seeded streams ([`envs::stream`]) instead of burn's global RNG, so a
//! network is a pure function of its seed.
//!
//! * dense kernels: LeCun normal, a standard normal truncated to `[−2, 2]` scaled by
//!   `sqrt(1/fan_in) / 0.879 625 661 034 239 78` (the truncation's standard deviation);
//! * recurrent kernels: orthogonal (QR of a Gaussian matrix with the sign fix, done here by
//!   Gram–Schmidt, which yields the same positive-diagonal factor);
//! * biases zero, LayerNorm scale one and bias zero.
//!
//! Weights are built as [`TensorData`] and loaded into burn modules with
//! [`Param::from_data`]; burn's `Linear` stores its kernel as `[d_in, d_out]`.

use burn::module::Param;
use burn::nn::{LayerNorm, LayerNormConfig, Linear};
use burn::prelude::*;
use envs::Rng;
use rand_distr::{Distribution, StandardNormal};

/// Stream tag for network initialisation: `envs::stream(seed, &[NETS, …])`.
pub const NETS: u64 = 0x4e_45_54_53; // "NETS"

/// Standard deviation of a standard normal truncated to `[−2, 2]`.
#[allow(clippy::excessive_precision)] // the digits of the spec (0.87962566103423978)
pub const TRUNCATED_NORMAL_STD: f64 = 0.879_625_661_034_239_78;

/// LayerNorm ε of flax (`1e-6`), used by every LayerNorm here.
pub const LAYER_NORM_EPS: f64 = 1e-6;

/// A standard normal draw truncated to `[−2, 2]` (rejection; acceptance ≈ 0.954).
pub fn truncated_standard_normal(rng: &mut Rng) -> f64 {
    loop {
        let x: f64 = StandardNormal.sample(rng);
        if x.abs() <= 2.0 {
            return x;
        }
    }
}

/// A LeCun-normal kernel `[fan_in, fan_out]`, row-major.
pub fn lecun_normal(rng: &mut Rng, fan_in: usize, fan_out: usize) -> Vec<f32> {
    let scale = (1.0 / fan_in as f64).sqrt() / TRUNCATED_NORMAL_STD;
    (0..fan_in * fan_out)
        .map(|_| (truncated_standard_normal(rng) * scale) as f32)
        .collect()
}

/// An orthogonal matrix `[rows, cols]`, row-major: orthonormal columns if
/// `rows ≥ cols`, orthonormal rows otherwise (flax `orthogonal()`, scale 1).
pub fn orthogonal(rng: &mut Rng, rows: usize, cols: usize) -> Vec<f32> {
    let (n, k) = (rows.max(cols), rows.min(cols));
    // k Gaussian columns of length n, orthonormalised by modified Gram–Schmidt
    // (equivalent to Q of a QR decomposition with R's diagonal made positive).
    let mut q: Vec<Vec<f64>> = (0..k)
        .map(|_| (0..n).map(|_| StandardNormal.sample(rng)).collect())
        .collect();
    for j in 0..k {
        for i in 0..j {
            let (done, rest) = q.split_at_mut(j);
            let dot: f64 = done[i].iter().zip(&rest[0]).map(|(a, b)| a * b).sum();
            for (x, y) in rest[0].iter_mut().zip(&done[i]) {
                *x -= dot * y;
            }
        }
        let norm = q[j].iter().map(|x| x * x).sum::<f64>().sqrt();
        for x in &mut q[j] {
            *x /= norm;
        }
    }
    let mut out = vec![0.0f32; rows * cols];
    for r in 0..rows {
        for c in 0..cols {
            // Column c of an n × k matrix when rows ≥ cols, its transpose otherwise.
            out[r * cols + c] = if rows >= cols { q[c][r] } else { q[r][c] } as f32;
        }
    }
    out
}

/// A float parameter from `values` with `shape`.
pub fn param<const D: usize>(
    values: Vec<f32>,
    shape: [usize; D],
    device: &Device,
) -> Param<Tensor<D>> {
    Param::from_data(TensorData::new(values, shape), device)
}

/// Row-major matrices `[rows, w_k]` laid side by side as one `[rows, Σ w_k]` (each block's
/// width is its length over `rows`): flax's per-gate GRU kernels as one fused kernel, or
/// several layers on one input as one product.
///
/// # Panics
/// If a block's length is not a multiple of `rows`.
pub fn side_by_side<T: Copy>(blocks: &[&[T]], rows: usize) -> Vec<T> {
    if rows == 0 {
        return Vec::new();
    }
    let widths: Vec<usize> = blocks
        .iter()
        .map(|b| {
            assert!(b.len().is_multiple_of(rows), "side_by_side: ragged block");
            b.len() / rows
        })
        .collect();
    let mut out = Vec::with_capacity(blocks.iter().map(|b| b.len()).sum());
    for r in 0..rows {
        for (b, &w) in blocks.iter().zip(&widths) {
            out.extend_from_slice(&b[r * w..(r + 1) * w]);
        }
    }
    out
}

/// A `Linear(d_in, d_out)` with the given kernel (`[d_in, d_out]`, row-major) and a zero
/// bias if `bias`.
pub fn linear_from(
    kernel: Vec<f32>,
    d_in: usize,
    d_out: usize,
    bias: bool,
    device: &Device,
) -> Linear {
    Linear {
        weight: param(kernel, [d_in, d_out], device),
        bias: bias.then(|| param(vec![0.0; d_out], [d_out], device)),
    }
}

/// A dense layer with a LeCun-normal kernel and (if `bias`) a zero bias.
pub fn dense(rng: &mut Rng, d_in: usize, d_out: usize, bias: bool, device: &Device) -> Linear {
    linear_from(lecun_normal(rng, d_in, d_out), d_in, d_out, bias, device)
}

/// A LayerNorm over `d` features with ε = 1e-6, scale 1 and bias 0.
pub fn layer_norm(d: usize, device: &Device) -> LayerNorm {
    LayerNormConfig::new(d)
        .with_epsilon(LAYER_NORM_EPS)
        .init(device)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn orthogonal_is_orthogonal() {
        let mut rng = envs::stream(3, &[NETS]);
        for (r, c) in [(16, 16), (12, 5), (5, 12)] {
            let q = orthogonal(&mut rng, r, c);
            // Gram matrix of the shorter side must be the identity.
            // Entry i of the a-th orthonormal vector.
            let tall = r >= c;
            let (n, k) = if tall { (r, c) } else { (c, r) };
            let at = |q: &[f32], i: usize, a: usize, c: usize| {
                if tall { q[i * c + a] } else { q[a * c + i] }
            };
            for a in 0..k {
                for b in 0..k {
                    let dot: f64 = (0..n)
                        .map(|i| at(&q, i, a, c) as f64 * at(&q, i, b, c) as f64)
                        .sum();
                    let want = if a == b { 1.0 } else { 0.0 };
                    assert!((dot - want).abs() < 1e-5, "({r},{c}) [{a},{b}] = {dot}");
                }
            }
        }
    }

    #[test]
    fn lecun_normal_has_variance_one_over_fan_in() {
        let mut rng = envs::stream(4, &[NETS]);
        let fan_in = 64;
        let w = lecun_normal(&mut rng, fan_in, 1000);
        let n = w.len() as f64;
        let mean = w.iter().map(|&x| x as f64).sum::<f64>() / n;
        let var = w.iter().map(|&x| (x as f64 - mean).powi(2)).sum::<f64>() / n;
        // 64 000 draws: the sample variance has relative standard error ≈ 0.5 %.
        assert!(mean.abs() < 3.0 * (1.0 / fan_in as f64 / n).sqrt());
        assert!(
            (var * fan_in as f64 - 1.0).abs() < 0.03,
            "var·fan_in = {}",
            var * fan_in as f64
        );
        let bound = 2.0 * (1.0 / fan_in as f64).sqrt() / TRUNCATED_NORMAL_STD;
        assert!(w.iter().all(|&x| (x as f64).abs() <= bound + 1e-6));
    }
}
