//! Network inputs built from stored beliefs (CPU side, f32): one state drawn from a
//! belief, the DVRL belief features, the DualSMC particle-set features, the normalised
//! time column and adaptive resampling of stored beliefs.

use envs::pomdp::MAX_DIM;
use envs::resample::{ESS_THRESHOLD, categorical, systematic_with};
use envs::{Pomdp, Rng};

/// `φ(s)` of one particle stored in f32.
fn phi<P: Pomdp + ?Sized>(task: &P, x: &[f32], out: &mut Vec<f32>) {
    let (ds, df) = (task.state_dim(), task.feature_dim());
    let mut s = [0.0; MAX_DIM];
    let mut f = [0.0; MAX_DIM];
    for i in 0..ds {
        s[i] = x[i] as f64;
    }
    task.features(&s[..ds], &mut f[..df]);
    out.extend(f[..df].iter().map(|&v| v as f32));
}

/// For every row, draw `s ~ b` (`j ~ Categorical(w)`) and return `φ(X[j])`:
/// `rows × d_φ`.
pub fn sampled_state_features<P: Pomdp + ?Sized>(
    task: &P,
    particles: &[f32],
    weights: &[f32],
    m: usize,
    rng: &mut Rng,
) -> Vec<f32> {
    let ds = task.state_dim();
    let rows = weights.len() / m;
    let mut out = Vec::with_capacity(rows * task.feature_dim());
    let mut w = vec![0.0f64; m];
    for r in 0..rows {
        for (o, &v) in w.iter_mut().zip(&weights[r * m..(r + 1) * m]) {
            *o = v as f64;
        }
        let j = categorical(&w, rng);
        let base = (r * m + j) * ds;
        phi(task, &particles[base..base + ds], &mut out);
    }
    out
}

/// DVRL's belief features `[φ(X[0]), w[0], φ(X[1]), w[1], …]` (particle-major,
/// §5.1): `rows × M·(d_φ+1)`.
pub fn dvrl_features<P: Pomdp + ?Sized>(
    task: &P,
    particles: &[f32],
    weights: &[f32],
    m: usize,
) -> Vec<f32> {
    let ds = task.state_dim();
    let rows = weights.len() / m;
    let mut out = Vec::with_capacity(rows * m * (task.feature_dim() + 1));
    for r in 0..rows {
        for j in 0..m {
            let base = (r * m + j) * ds;
            phi(task, &particles[base..base + ds], &mut out);
            out.push(weights[r * m + j]);
        }
    }
    out
}

/// DualSMC's particle-set features `[φ(X[0]); …; φ(X[M−1]); φ(x̄)]` with the
/// *unweighted* mean `x̄` of the raw states last (§6.1): `rows × (M+1)·d_φ`.
pub fn dsmc_features<P: Pomdp + ?Sized>(task: &P, particles: &[f32], m: usize) -> Vec<f32> {
    let ds = task.state_dim();
    let rows = particles.len() / (m * ds);
    let mut out = Vec::with_capacity(rows * (m + 1) * task.feature_dim());
    let mut mean = [0.0f32; MAX_DIM];
    for r in 0..rows {
        let cloud = &particles[r * m * ds..(r + 1) * m * ds];
        mean[..ds].fill(0.0);
        for x in cloud.chunks_exact(ds) {
            phi(task, x, &mut out);
            for i in 0..ds {
                mean[i] += x[i];
            }
        }
        for v in &mut mean[..ds] {
            *v /= m as f32;
        }
        phi(task, &mean[..ds], &mut out);
    }
    out
}

/// Adaptive systematic resampling of stored beliefs (`ESS < 0.75·M`, strict), row by
/// row, returning new particles and weights (uniform where resampled).
pub fn resample_stored(
    particles: &[f32],
    weights: &[f32],
    m: usize,
    ds: usize,
    rng: &mut Rng,
) -> (Vec<f32>, Vec<f32>) {
    let rows = weights.len() / m;
    let mut xp = particles.to_vec();
    let mut wp = weights.to_vec();
    let mut w = vec![0.0f64; m];
    let mut idx = vec![0usize; m];
    for r in 0..rows {
        for (o, &v) in w.iter_mut().zip(&weights[r * m..(r + 1) * m]) {
            *o = v as f64;
        }
        let (s1, s2) = w.iter().fold((0.0, 0.0), |(a, b), &v| (a + v, b + v * v));
        let ess = s1 * s1 / s2;
        if ess < ESS_THRESHOLD * m as f64 {
            let total: f64 = s1;
            for v in &mut w {
                *v /= total;
            }
            systematic_with(&w, rng, &mut idx);
            for (j, &i) in idx.iter().enumerate() {
                let (dst, src) = ((r * m + j) * ds, (r * m + i) * ds);
                xp[dst..dst + ds].copy_from_slice(&particles[src..src + ds]);
            }
            wp[r * m..(r + 1) * m].fill(1.0 / m as f32);
        }
    }
    (xp, wp)
}

/// The normalised time column `t/T` (`rows × 1`), shifted by `offset` (1 for targets).
pub fn time_column(t: &[usize], offset: usize, horizon: usize) -> Vec<f32> {
    t.iter()
        .map(|&k| (k + offset) as f32 / horizon as f32)
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use envs::{Task, stream};

    #[test]
    fn feature_layouts_match_the_spec() {
        let task = Task::from_name("pendulum").unwrap(); // φ = (sin q, cos q, q̇)
        let particles = [0.5f32, 1.0, -0.5, 3.0];
        let weights = [0.25f32, 0.75];
        let f = dvrl_features(&task, &particles, &weights, 2);
        let want = [
            0.5f32.sin(),
            0.5f32.cos(),
            1.0,
            0.25,
            (-0.5f32).sin(),
            (-0.5f32).cos(),
            3.0,
            0.75,
        ];
        for (a, b) in f.iter().zip(want) {
            assert!((a - b).abs() < 1e-6);
        }
        let g = dsmc_features(&task, &particles, 2);
        assert_eq!(g.len(), 9);
        // The mean row (last) is φ of the unweighted mean state (0, 2).
        assert!((g[6] - 0.0).abs() < 1e-6 && (g[7] - 1.0).abs() < 1e-6 && g[8] == 2.0);
        // A one-hot belief always yields that particle.
        let mut rng = stream(0, &[]);
        let s = sampled_state_features(&task, &particles, &[0.0, 1.0], 2, &mut rng);
        assert_eq!(s, vec![(-0.5f32).sin(), (-0.5f32).cos(), 3.0]);
        assert_eq!(time_column(&[0, 29], 1, 30), vec![1.0 / 30.0, 1.0]);
    }

    #[test]
    fn resampling_only_below_the_ess_threshold() {
        let mut rng = stream(1, &[]);
        let particles: Vec<f32> = (0..4).map(|i| i as f32).collect();
        // Uniform weights: ESS = M, untouched.
        let (x, w) = resample_stored(&particles, &[0.25; 4], 4, 1, &mut rng);
        assert_eq!((x, w), (particles.clone(), vec![0.25; 4]));
        // One-hot: every particle becomes particle 2, weights uniform.
        let (x, w) = resample_stored(&particles, &[0.0, 0.0, 1.0, 0.0], 4, 1, &mut rng);
        assert_eq!(x, vec![2.0; 4]);
        assert_eq!(w, vec![0.25; 4]);
    }
}
