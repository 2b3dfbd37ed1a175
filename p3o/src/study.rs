//! Studies of the P3O objective beyond a training run (EVALUATION.md §5.1, §6):
//!
//! * [`gradient_variance`]: the linear-2d gradient-variance study — for each tempering
//!   `η` and seed, one nested SMC with fixed initial parameters, genealogy tracing of `N`
//!   paths, each path's gradient of `−Σ_t log π(a_t | b_{t−1})`, and the trace of the
//!   sample covariance across paths of the first three flattened parameters (decoder
//!   bias, then the kernel), together with the run's `log Ẑ`;
//! * [`log_z_per_seed`]: the tempered objective `log Ẑ_η(θ)` of a fixed policy, one
//!   nested SMC per seed (common random numbers across policies for the same seeds);
//! * [`lqg_gain_policy`]: the linear belief-mean policy with the LQR gain `−K_∞` of
//!   linear-2d and a given log-std, to score the LQG controller's mean under the same
//!   tempered objective as a learned policy.

use crate::nets::init::linear_from;
use crate::nets::policies::NO_SPLIT;
use crate::nets::{BeliefPairs, LinearPolicy, LinearPolicyConfig};
use crate::smc::{self, ExtractConfig, Extraction, SmcConfig};
use crate::train::P3oError;
use crate::{SmcPolicy, nets};
use burn::prelude::*;
use envs::lqg::Linear2dSystem;
use envs::{Pomdp, Resampler, Task};

/// Settings of the gradient-variance study (EVALUATION.md §4.3, last row, and §5.1).
#[derive(Debug, Clone, PartialEq)]
pub struct GradientStudy {
    /// The temperatures `η`.
    pub temperatures: Vec<f64>,
    /// The SMC seeds (10–19 in the reference).
    pub seeds: Vec<u64>,
    /// Seed of the fixed initial parameters (27 in the reference).
    pub init_seed: u64,
    /// Initial policy standard deviation (2.3 in the reference).
    pub init_std: f64,
    /// The nested SMC (`N = 128`, `M = 32`, `λ = 0.001`, systematic belief resampling);
    /// its `tempering` is replaced by each `η` in turn.
    pub smc: SmcConfig,
    /// How many leading flattened parameters enter the covariance trace (3).
    pub traced_parameters: usize,
}

impl Default for GradientStudy {
    fn default() -> Self {
        Self {
            temperatures: vec![1e-3, 5e-3, 1e-2, 5e-2, 0.1, 0.5, 1.0, 5.0, 10.0],
            seeds: (10..20).collect(),
            init_seed: 27,
            init_std: 2.3,
            smc: SmcConfig {
                num_history_particles: 128,
                num_belief_particles: 32,
                tempering: 1.0,
                slew_rate_penalty: 0.001,
                history_resampler: Resampler::Systematic,
                belief_resampler: Resampler::Systematic,
                ..SmcConfig::default()
            },
            traced_parameters: 3,
        }
    }
}

/// One temperature of the study: per-seed values.
#[derive(Debug, Clone, PartialEq)]
pub struct TemperaturePoint {
    /// `η`.
    pub temperature: f64,
    /// Per seed: the trace of the across-path sample covariance (ddof 1) of the traced
    /// parameters' gradients.
    pub trace: Vec<f64>,
    /// Per seed: the SMC's `log Ẑ`.
    pub log_z: Vec<f64>,
}

/// Mean and the study's standard error over seeds: population std (ddof 0) / √n.
pub fn mean_sem_ddof0(values: &[f64]) -> (f64, f64) {
    let n = values.len() as f64;
    if values.is_empty() {
        return (f64::NAN, f64::NAN);
    }
    let mean = values.iter().sum::<f64>() / n;
    let var = values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n;
    (mean, var.sqrt() / n.sqrt())
}

/// Trace of the sample covariance (ddof 1) of the rows of `g` (`rows × k`).
pub fn covariance_trace(g: &[Vec<f64>]) -> f64 {
    let n = g.len();
    if n < 2 {
        return f64::NAN;
    }
    let k = g[0].len();
    (0..k)
        .map(|j| {
            let mean = g.iter().map(|r| r[j]).sum::<f64>() / n as f64;
            g.iter().map(|r| (r[j] - mean).powi(2)).sum::<f64>() / (n - 1) as f64
        })
        .sum()
}

/// Each path's gradient of `−Σ_t log π(a_t | b_{t−1})` for the linear policy, flattened
/// as the reference flattens its parameters: the bias (`d_a`), then the kernel
/// (`d_s × d_a`, row-major); the log-std is excluded. `pairs` holds `T·S` pairs with row
/// `k·S + s` belonging to path `s` (the layout of [`smc::Paths::belief_pairs`]);
/// `policy` must be on an autodiff device.
///
/// # Errors
/// Shape errors of the pairs; [`nets::NetError::NotTrainable`] off an autodiff device.
pub fn per_path_gradients(
    policy: &LinearPolicy,
    pairs: &BeliefPairs,
    paths: usize,
) -> Result<Vec<Vec<f64>>, nets::NetError> {
    if paths == 0 || !pairs.count.is_multiple_of(paths) {
        return Err(nets::NetError::Empty(
            "paths (pairs not a multiple of the paths)",
        ));
    }
    let steps = pairs.count / paths;
    (0..paths)
        .map(|s| {
            let rows: Vec<usize> = (0..steps).map(|k| k * paths + s).collect();
            let loss = policy.log_likelihood(&pairs.subset(&rows))?.sum().neg();
            if !loss.is_autodiff() {
                return Err(nets::NetError::NotTrainable);
            }
            let grads = loss.backward();
            let mut flat = Vec::new();
            if let Some(b) = &policy.linear.bias {
                let g = b.val().grad(&grads).ok_or(nets::NetError::NotTrainable)?;
                flat.extend(nets::data::to_f64_vec(g));
            }
            let g = policy
                .linear
                .weight
                .val()
                .grad(&grads)
                .ok_or(nets::NetError::NotTrainable)?;
            flat.extend(nets::data::to_f64_vec(g));
            Ok(flat)
        })
        .collect()
}

/// The gradient-variance study on `task` (linear-2d in the reference), one
/// [`TemperaturePoint`] per temperature, each SMC with streams `(seed, iteration 0)`.
///
/// # Errors
/// SMC failures (e.g. a degenerate weight vector) and network shape errors, naming `η`.
pub fn gradient_variance(
    task: &Task,
    study: &GradientStudy,
) -> Result<Vec<TemperaturePoint>, P3oError> {
    let device = Device::flex().autodiff();
    let policy = LinearPolicyConfig::new(task.state_dim(), task.action_dim())
        .with_squashed(task.squashed_actions())
        .with_init_std(study.init_std)
        .with_seed(study.init_seed)
        .init(&device);
    let inference = policy.valid();
    let extraction = ExtractConfig {
        method: Extraction::Tracing { resample: true },
        ..ExtractConfig::default()
    };
    let n = study.smc.num_history_particles;
    study
        .temperatures
        .iter()
        .map(|&eta| {
            let smc_config = SmcConfig {
                tempering: eta,
                ..study.smc.clone()
            };
            let mut point = TemperaturePoint {
                temperature: eta,
                trace: Vec::new(),
                log_z: Vec::new(),
            };
            for &seed in &study.seeds {
                let run =
                    smc::nested_smc(task, &inference, &smc_config, seed, 0).map_err(|source| {
                        P3oError::Smc {
                            iteration: 0,
                            source,
                        }
                    })?;
                let paths = smc::extract(task, &inference, &run, &smc_config, &extraction, seed, 0)
                    .map_err(|source| P3oError::Smc {
                        iteration: 0,
                        source,
                    })?;
                let raw = paths.belief_pairs(seed, 0).ok_or(P3oError::Fit {
                    iteration: 0,
                    source: nets::NetError::Empty("beliefs along the paths"),
                })?;
                let pairs =
                    BeliefPairs::from_beliefs(&raw.beliefs, &raw.actions, task.action_dim())
                        .map_err(|source| P3oError::Fit {
                            iteration: 0,
                            source,
                        })?;
                let grads =
                    per_path_gradients(&policy, &pairs, n).map_err(|source| P3oError::Fit {
                        iteration: 0,
                        source,
                    })?;
                let k = study.traced_parameters.min(grads[0].len());
                let leading: Vec<Vec<f64>> = grads.iter().map(|g| g[..k].to_vec()).collect();
                point.trace.push(covariance_trace(&leading));
                point.log_z.push(run.log_z());
            }
            Ok(point)
        })
        .collect()
}

/// `log Ẑ` of one nested SMC under `policy` per seed (streams `(seed, iteration)`), the
/// Monte-Carlo estimate of the tempered objective `log Z_η(θ)` that P3O maximises. The
/// same seeds give common random numbers across policies.
///
/// # Errors
/// SMC failures, naming the iteration.
pub fn log_z_per_seed<Pi: SmcPolicy>(
    task: &Task,
    policy: &Pi,
    smc_config: &SmcConfig,
    seeds: &[u64],
    iteration: u64,
) -> Result<Vec<f64>, P3oError> {
    seeds
        .iter()
        .map(|&seed| {
            smc::nested_smc(task, policy, smc_config, seed, iteration)
                .map(|run| run.log_z())
                .map_err(|source| P3oError::Smc { iteration, source })
        })
        .collect()
}

/// The linear belief-mean policy `μ = −K_∞ x̄` (no bias) of the linear-2d LQR, with the
/// log-std of `like` (on `like`'s device): the LQG controller's action rule on the
/// particle belief mean, scored as a stochastic policy with the learned spread.
///
/// # Errors
/// If the Riccati iteration does not converge.
pub fn lqg_gain_policy(like: &LinearPolicy) -> Result<LinearPolicy, P3oError> {
    let lqr = Linear2dSystem::linear_2d()
        .lqr_infinite(1e-8, 1000)
        .map_err(|e| P3oError::InvalidConfig(format!("LQR of linear-2d: {e}")))?;
    let device = like.log_std.val().device();
    let kernel = vec![-lqr.k[(0, 0)] as f32, -lqr.k[(0, 1)] as f32];
    Ok(LinearPolicy {
        linear: linear_from(kernel, 2, 1, true, &device),
        log_std: like.log_std.clone(),
        squashed: false,
        split_rows: NO_SPLIT,
    })
}

/// The gains `(w, b)` of a linear policy with one action: the kernel column and the bias.
pub fn linear_gains(policy: &LinearPolicy) -> (Vec<f64>, f64) {
    let w = nets::data::to_f64_vec(policy.linear.weight.val());
    let b = policy
        .linear
        .bias
        .as_ref()
        .map_or(0.0, |b| nets::data::to_f64_vec(b.val())[0]);
    (w, b)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn covariance_trace_and_sem_match_hand_values() {
        // Columns (1, 2, 3) and (2, 2, 5): variances 1 and 3 (ddof 1).
        let g = vec![vec![1.0, 2.0], vec![2.0, 2.0], vec![3.0, 5.0]];
        assert!((covariance_trace(&g) - 4.0).abs() < 1e-12);
        let (m, s) = mean_sem_ddof0(&[1.0, 2.0, 3.0, 6.0]);
        assert!((m - 3.0).abs() < 1e-12);
        // population variance (4 + 1 + 0 + 9) / 4 = 3.5
        assert!((s - (3.5f64).sqrt() / 2.0).abs() < 1e-12);
    }

    /// The per-path gradients equal the closed form of the Gaussian score: for
    /// `μ = W x̄ + b`, `∂/∂b (−Σ log π) = −Σ_t (a_t − μ_t)/σ²` and
    /// `∂/∂W = −Σ_t x̄_t (a_t − μ_t)/σ²`.
    #[test]
    fn per_path_gradients_match_the_gaussian_score() {
        let device = Device::flex().autodiff();
        let policy = LinearPolicyConfig::new(2, 1)
            .with_init_std(0.7)
            .with_seed(5)
            .init(&device);
        let (w, b) = linear_gains(&policy);
        let (m, paths, steps) = (3usize, 2usize, 4usize);
        let mut rng = envs::stream(9, &[1]);
        let mut beliefs = envs::Beliefs::new(paths * steps, m, 2);
        let mut actions = Vec::new();
        use rand::RngExt;
        for i in 0..paths * steps {
            let bm = beliefs.get_mut(i);
            for x in bm.particles.iter_mut() {
                *x = rng.random_range(-1.0..1.0);
            }
            for lw in bm.log_weights.iter_mut() {
                *lw = rng.random_range(-1.0..0.0);
            }
            actions.push(rng.random_range(-2.0..2.0));
        }
        let pairs = BeliefPairs::from_beliefs(&beliefs, &actions, 1).expect("pairs");
        let grads = per_path_gradients(&policy, &pairs, paths).expect("grads");
        let sigma2 = 0.7f64 * 0.7;
        for (s, g) in grads.iter().enumerate() {
            let mut expect = [0.0; 3];
            for k in 0..steps {
                let row = k * paths + s;
                let bl = beliefs.get(row);
                let wsum: f64 = bl.log_weights.iter().map(|l| l.exp()).sum();
                let mut xbar = [0.0; 2];
                for j in 0..m {
                    let wj = bl.log_weights[j].exp() / wsum;
                    xbar[0] += wj * bl.particles[j * 2];
                    xbar[1] += wj * bl.particles[j * 2 + 1];
                }
                let mu = w[0] * xbar[0] + w[1] * xbar[1] + b;
                let r = (actions[row] - mu) / sigma2;
                expect[0] -= r;
                expect[1] -= r * xbar[0];
                expect[2] -= r * xbar[1];
            }
            for j in 0..3 {
                assert!(
                    (g[j] - expect[j]).abs() < 1e-3 * (1.0 + expect[j].abs()),
                    "path {s} parameter {j}: {} vs {}",
                    g[j],
                    expect[j]
                );
            }
        }
    }
}
