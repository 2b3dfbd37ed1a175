//! Cart-pole swing-up (ENVIRONMENTS.md §4).

use crate::pomdp::{Pomdp, weighted_square, wrap_angle};
use std::f64::consts::PI;

/// Cart-pole swing-up with hidden velocities.
///
/// State `(x, θ, ẋ, θ̇)` with `θ = 0` hanging down and the goal `θ = π`; observation
/// `(x, sin θ, cos θ) + ε`, ε std `1e-2`; force `u = 50a`; explicit Euler with
/// `Δt = 0.05`; `T = 100`. Reward
/// `−½[h₁x² + h₂(wrap(θ) − π)² + h₃ẋ² + h₄θ̇²] − ½·1e-3·a²` with
/// `h = (0.1, 1, 0.01, 0.01)` for `t > 0` and `h = 0` at `t = 0`.
#[derive(Debug, Clone, Default)]
pub struct Cartpole;

const G: f64 = 9.81;
const L: f64 = 0.5;
const MC: f64 = 10.0;
const MP: f64 = 1.0;
const DT: f64 = 0.05;
const SCALE: [f64; 1] = [50.0];
const INIT_MEAN: [f64; 4] = [0.0; 4];
const INIT_STD: [f64; 4] = [1e-4, 1e-2, 1e-4, 1e-2];
const TRANS_STD: [f64; 4] = [1e-4, 1e-4, 1e-2, 1e-2];
const OBS_STD: [f64; 3] = [1e-2; 3];
const H: [f64; 4] = [1e-1, 1.0, 1e-2, 1e-2];

impl Pomdp for Cartpole {
    fn name(&self) -> &'static str {
        "cartpole"
    }
    fn state_dim(&self) -> usize {
        4
    }
    fn action_dim(&self) -> usize {
        1
    }
    fn obs_dim(&self) -> usize {
        3
    }
    fn feature_dim(&self) -> usize {
        5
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
        let (x, q, xd, qd) = (s[0], s[1], s[2], s[3]);
        let u = SCALE[0] * a[0];
        let (sn, cs) = q.sin_cos();
        let xdd = (u + MP * sn * (L * qd * qd + G * cs)) / (MC + MP * sn * sn);
        let qdd = (-u * cs - MP * L * qd * qd * cs * sn - (MC + MP) * G * sn)
            / (L * MC + L * MP * sn * sn);
        out[0] = x + DT * xd;
        out[1] = q + DT * qd;
        out[2] = xd + DT * xdd;
        out[3] = qd + DT * qdd;
    }
    #[inline]
    fn trans_std(&self, _s: &[f64], _a: &[f64], out: &mut [f64]) {
        out.copy_from_slice(&TRANS_STD);
    }
    #[inline]
    fn obs_mean(&self, s: &[f64], out: &mut [f64]) {
        out[0] = s[0];
        out[1] = s[1].sin();
        out[2] = s[1].cos();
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
        let e = [s[0], wrap_angle(s[1]) - PI, s[2], s[3]];
        0.5 * weighted_square(&H, &e)
    }
    #[inline]
    fn action_cost(&self, a: &[f64]) -> f64 {
        0.5 * 1e-3 * a[0] * a[0]
    }
    fn features(&self, s: &[f64], out: &mut [f64]) {
        let (sn, cs) = s[1].sin_cos();
        out.copy_from_slice(&[s[0], sn, cs, s[2], s[3]]);
    }
    fn action_scale(&self) -> Option<&[f64]> {
        Some(&SCALE)
    }
}
