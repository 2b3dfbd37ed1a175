//! Linear-Gaussian double integrator with a known LQG optimum (ENVIRONMENTS.md §7).

use crate::pomdp::Pomdp;

/// Double integrator `s' = A s + B u + w`, `z = C s + v`, with `Δt = 0.1`,
/// `A = [[1, 0.1], [0, 1]]`, `B = [0, 0.1]ᵀ`, `C = [1, 0]`, process covariance
/// `diag(1e-4, 1e-3)`, observation variance `1e-3`, reward `−½(sᵀQs + uᵀRu)` with
/// `Q = diag(1, 0.1)`, `R = 1e-3` at every step (no terminal term), start
/// `N((1, 0), diag(0.1, 0.1)²)`, `T = 50`. Actions are raw and unbounded (no scale, no
/// squashing). The matrices are exported in [`Linear2d::system`] for the LQG ground truth.
#[derive(Debug, Clone, Default)]
pub struct Linear2d;

/// Time step.
pub const DT: f64 = 0.1;
/// Horizon `T`.
pub const HORIZON: usize = 50;
const INIT_MEAN: [f64; 2] = [1.0, 0.0];
const INIT_STD: [f64; 2] = [0.1, 0.1];
const PROC_VAR: [f64; 2] = [1e-4, 1e-3];
const OBS_VAR: f64 = 1e-3;
const Q_COST: [f64; 2] = [1.0, 0.1];
const R_COST: f64 = 1e-3;

/// The matrices of a linear-Gaussian system with quadratic cost, row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct LinearSystem {
    /// Dynamics `A` (2×2).
    pub a: [[f64; 2]; 2],
    /// Input matrix `B` (2×1).
    pub b: [[f64; 1]; 2],
    /// Observation matrix `C` (1×2).
    pub c: [[f64; 2]; 1],
    /// Process-noise covariance (2×2).
    pub q_proc: [[f64; 2]; 2],
    /// Observation-noise covariance (1×1).
    pub r_obs: [[f64; 1]; 1],
    /// State-cost weight `Q` (2×2).
    pub q_cost: [[f64; 2]; 2],
    /// Action-cost weight `R` (1×1).
    pub r_cost: [[f64; 1]; 1],
    /// Initial mean.
    pub init_mean: [f64; 2],
    /// Initial covariance.
    pub init_cov: [[f64; 2]; 2],
    /// Horizon.
    pub horizon: usize,
}

impl Linear2d {
    /// The system matrices, as exported by the reference for its LQG benchmark.
    pub fn system() -> LinearSystem {
        LinearSystem {
            a: [[1.0, DT], [0.0, 1.0]],
            b: [[0.0], [DT]],
            c: [[1.0, 0.0]],
            q_proc: [[PROC_VAR[0], 0.0], [0.0, PROC_VAR[1]]],
            r_obs: [[OBS_VAR]],
            q_cost: [[Q_COST[0], 0.0], [0.0, Q_COST[1]]],
            r_cost: [[R_COST]],
            init_mean: INIT_MEAN,
            init_cov: [
                [INIT_STD[0] * INIT_STD[0], 0.0],
                [0.0, INIT_STD[1] * INIT_STD[1]],
            ],
            horizon: HORIZON,
        }
    }
}

impl Pomdp for Linear2d {
    fn name(&self) -> &'static str {
        "linear-2d"
    }
    fn state_dim(&self) -> usize {
        2
    }
    fn action_dim(&self) -> usize {
        1
    }
    fn obs_dim(&self) -> usize {
        1
    }
    fn feature_dim(&self) -> usize {
        2
    }
    fn horizon(&self) -> usize {
        HORIZON
    }
    fn init_mean(&self) -> &[f64] {
        &INIT_MEAN
    }
    fn init_std(&self) -> &[f64] {
        &INIT_STD
    }
    #[inline]
    fn trans_mean(&self, s: &[f64], a: &[f64], out: &mut [f64]) {
        out[0] = s[0] + DT * s[1];
        out[1] = s[1] + DT * a[0];
    }
    #[inline]
    fn trans_std(&self, _s: &[f64], _a: &[f64], out: &mut [f64]) {
        out[0] = PROC_VAR[0].sqrt();
        out[1] = PROC_VAR[1].sqrt();
    }
    #[inline]
    fn obs_mean(&self, s: &[f64], out: &mut [f64]) {
        out[0] = s[0];
    }
    #[inline]
    fn obs_std(&self, _s: &[f64], out: &mut [f64]) {
        out[0] = OBS_VAR.sqrt();
    }
    #[inline]
    fn state_cost(&self, s: &[f64], _t: usize) -> f64 {
        0.5 * (Q_COST[0] * s[0] * s[0] + Q_COST[1] * s[1] * s[1])
    }
    #[inline]
    fn action_cost(&self, a: &[f64]) -> f64 {
        0.5 * R_COST * a[0] * a[0]
    }
    fn features(&self, s: &[f64], out: &mut [f64]) {
        out.copy_from_slice(&s[..2]);
    }
    fn action_scale(&self) -> Option<&[f64]> {
        None
    }
}
