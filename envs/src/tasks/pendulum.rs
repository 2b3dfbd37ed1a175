//! Pendulum swing-up (ENVIRONMENTS.md §3).

use crate::pomdp::{Pomdp, wrap_angle};
use std::f64::consts::PI;

/// Pendulum swing-up with hidden angular velocity.
///
/// State `(θ, θ̇)` with `θ = 0` hanging down and the goal `θ = π`; observation
/// `(sin θ, cos θ) + ε`, ε std `1e-2`; torque `u = 2a`; one explicit-Euler step of
/// `θ̈ = −(3g/2ℓ) sin θ + (3/mℓ²)(u − dθ̇)` with `Δt = 0.05`; `T = 100`.
/// Reward `−½[h₁(wrap(θ) − π)² + h₂θ̇²] − ½·1e-3·a²` with `(h₁, h₂) = (1, 1e-2)` for
/// `t > 0` and `(0, 0)` at `t = 0` (the `t = 0` branch only matters for the baselines'
/// reward convention).
#[derive(Debug, Clone, Default)]
pub struct Pendulum;

const M: f64 = 1.0;
const L: f64 = 1.0;
const G: f64 = 9.81;
const DAMPING: f64 = 1e-3;
const DT: f64 = 0.05;
const SCALE: [f64; 1] = [2.0];
const INIT_MEAN: [f64; 2] = [0.0, 0.0];
const INIT_STD: [f64; 2] = [1e-2, 1e-2];
const TRANS_STD: [f64; 2] = [1e-4, 1e-2];
const OBS_STD: [f64; 2] = [1e-2, 1e-2];

impl Pomdp for Pendulum {
    fn name(&self) -> &'static str {
        "pendulum"
    }
    fn state_dim(&self) -> usize {
        2
    }
    fn action_dim(&self) -> usize {
        1
    }
    fn obs_dim(&self) -> usize {
        2
    }
    fn feature_dim(&self) -> usize {
        3
    }
    fn horizon(&self) -> usize {
        100
    }
    fn init_mean(&self) -> &[f64] {
        &INIT_MEAN
    }
    fn init_std(&self) -> &[f64] {
        &INIT_STD
    }
    #[inline]
    fn trans_mean(&self, s: &[f64], a: &[f64], out: &mut [f64]) {
        let (q, qd) = (s[0], s[1]);
        let u = SCALE[0] * a[0];
        let qdd = -3.0 * G / (2.0 * L) * q.sin() + 3.0 / (M * L * L) * (u - DAMPING * qd);
        out[0] = q + DT * qd;
        out[1] = qd + DT * qdd;
    }
    #[inline]
    fn trans_std(&self, _s: &[f64], _a: &[f64], out: &mut [f64]) {
        out.copy_from_slice(&TRANS_STD);
    }
    #[inline]
    fn obs_mean(&self, s: &[f64], out: &mut [f64]) {
        out[0] = s[0].sin();
        out[1] = s[0].cos();
    }
    #[inline]
    fn obs_std(&self, _s: &[f64], out: &mut [f64]) {
        out.copy_from_slice(&OBS_STD);
    }
    #[inline]
    fn state_cost(&self, s: &[f64], t: usize) -> f64 {
        if t == 0 {
            return 0.0;
        }
        let e = wrap_angle(s[0]) - PI;
        0.5 * (e * e + 1e-2 * s[1] * s[1])
    }
    #[inline]
    fn action_cost(&self, a: &[f64]) -> f64 {
        0.5 * 1e-3 * a[0] * a[0]
    }
    fn features(&self, s: &[f64], out: &mut [f64]) {
        out[0] = s[0].sin();
        out[1] = s[0].cos();
        out[2] = s[1];
    }
    fn action_scale(&self) -> Option<&[f64]> {
        Some(&SCALE)
    }
}
