//! Light-dark 2-D navigation (ENVIRONMENTS.md §5).

use crate::pomdp::Pomdp;
use serde::{Deserialize, Serialize};

/// How positions integrate the velocity (ENVIRONMENTS.md §10, item 8).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum LightDarkDynamics {
    /// The reference: `p' = p + Δt·v`, `v' = v + ½Δt²·u` (the velocity gets the
    /// `½Δt²` factor, the position does not see the step's velocity change).
    #[default]
    Reference,
    /// A consistent constant-acceleration step with the same velocity increment
    /// `δv = ½Δt²·u`: `v' = v + δv`, `p' = p + Δt·(v + v')/2`.
    Trapezoidal,
}

/// Options of [`LightDark2d`].
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LightDarkOptions {
    /// Position update; see [`LightDarkDynamics`].
    pub dynamics: LightDarkDynamics,
}

/// Light-dark navigation: reach the origin at `t = T = 30`, localising first.
///
/// State `(p_x, p_y, v_x, v_y)`; action `a ∈ (−1,1)²` scaled to the acceleration
/// `u = 100a` with `Δt = 0.1` (so `v' = v + 0.5a` in the reference dynamics);
/// transition noise std `(1e-2, 1e-2, 1e-1, 1e-1)`. Observation `z = p + ε` with
/// `ε ~ N(0, σ(s)²I₂)`, `σ(s) = √(5(p_x − 5)² + 1e-4)`: the light is the strip
/// `p_x = 5`. Reward `−½[w(t)(p_x² + p_y²) + 1e-3|v|²] − ½·1e-3|a|²` with `w(t) = 10`
/// at `t ≥ 30` and 0 before: the position cost is terminal. Start `N((2,2,0,0),
/// diag(1,1,1e-4,1e-4)²)`.
///
/// Reference quirk (ENVIRONMENTS.md §10.8): the position update ignores the step's
/// velocity change; [`LightDarkDynamics::Trapezoidal`] gives the consistent form.
#[derive(Debug, Clone, Default)]
pub struct LightDark2d {
    /// The task's options.
    pub options: LightDarkOptions,
}

const DT: f64 = 0.1;
const SCALE: [f64; 2] = [100.0, 100.0];
const INIT_MEAN: [f64; 4] = [2.0, 2.0, 0.0, 0.0];
const INIT_STD: [f64; 4] = [1.0, 1.0, 1e-4, 1e-4];
const TRANS_STD: [f64; 4] = [1e-2, 1e-2, 1e-1, 1e-1];
/// Horizon `T`.
pub const HORIZON: usize = 30;
/// Position of the light strip.
pub const LIGHT_X: f64 = 5.0;

impl LightDark2d {
    /// The task with the given options.
    pub fn new(options: LightDarkOptions) -> Self {
        Self { options }
    }

    /// Observation noise standard deviation at horizontal position `p_x`.
    #[inline]
    pub fn obs_sigma(p_x: f64) -> f64 {
        let d = p_x - LIGHT_X;
        (5.0 * d * d + 1e-4).sqrt()
    }
}

impl Pomdp for LightDark2d {
    fn name(&self) -> &'static str {
        "light-dark-2d"
    }
    fn state_dim(&self) -> usize {
        4
    }
    fn action_dim(&self) -> usize {
        2
    }
    fn obs_dim(&self) -> usize {
        2
    }
    fn feature_dim(&self) -> usize {
        4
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
        let k = 0.5 * DT * DT;
        let dvx = k * SCALE[0] * a[0];
        let dvy = k * SCALE[1] * a[1];
        match self.options.dynamics {
            LightDarkDynamics::Reference => {
                out[0] = s[0] + DT * s[2];
                out[1] = s[1] + DT * s[3];
            }
            LightDarkDynamics::Trapezoidal => {
                out[0] = s[0] + DT * (s[2] + 0.5 * dvx);
                out[1] = s[1] + DT * (s[3] + 0.5 * dvy);
            }
        }
        out[2] = s[2] + dvx;
        out[3] = s[3] + dvy;
    }
    #[inline]
    fn trans_std(&self, _s: &[f64], _a: &[f64], out: &mut [f64]) {
        out.copy_from_slice(&TRANS_STD);
    }
    #[inline]
    fn obs_mean(&self, s: &[f64], out: &mut [f64]) {
        out[0] = s[0];
        out[1] = s[1];
    }
    #[inline]
    fn obs_std(&self, s: &[f64], out: &mut [f64]) {
        let sigma = Self::obs_sigma(s[0]);
        out[0] = sigma;
        out[1] = sigma;
    }
    /// Specialised: one `σ` for both components (one sqrt and one log instead of two).
    #[inline]
    fn obs_log_prob(&self, z: &[f64], s: &[f64]) -> f64 {
        let sigma2 = {
            let d = s[0] - LIGHT_X;
            5.0 * d * d + 1e-4
        };
        let (rx, ry) = (z[0] - s[0], z[1] - s[1]);
        -0.5 * (rx * rx + ry * ry) / sigma2 - sigma2.ln() - 2.0 * crate::pomdp::HALF_LN_2PI
    }
    #[inline]
    fn state_cost(&self, s: &[f64], t: usize) -> f64 {
        let w = if t >= HORIZON { 10.0 } else { 0.0 };
        0.5 * (w * (s[0] * s[0] + s[1] * s[1]) + 1e-3 * (s[2] * s[2] + s[3] * s[3]))
    }
    #[inline]
    fn action_cost(&self, a: &[f64]) -> f64 {
        0.5 * 1e-3 * (a[0] * a[0] + a[1] * a[1])
    }
    fn features(&self, s: &[f64], out: &mut [f64]) {
        out.copy_from_slice(&s[..4]);
    }
    fn action_scale(&self) -> Option<&[f64]> {
        Some(&SCALE)
    }
}
