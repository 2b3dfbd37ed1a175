//! Training data for the policies (P3O.md §9) and the tensor form of the Gaussian action
//! head (§8.1).
//!
//! * [`Paths`]: extracted trajectories for the pathwise fit of the recurrent policy,
//!   slot-major as in the spec (`Ã (T+1, B, d_a)`, `Z̃ (T+1, B, d_z)`; slot 0 of the
//!   actions is the dummy zero action);
//! * [`BeliefPairs`]: (belief, action) pairs for the belief policies;
//! * [`ActionTargets`] and [`gaussian_log_prob`]: the log-density of actions under the
//!   head, with the pre-images `artanh(clip(a))` and the tanh log-determinants computed in
//!   f64 by [`crate::head`] (one implementation of the clip), and the Gaussian part in
//!   tensors so that gradients reach `μ` and `ρ`.

use crate::head;
use burn::prelude::*;
use burn::tensor::DType;
use envs::pomdp::HALF_LN_2PI;
use envs::{Belief, Beliefs};

/// Errors of the network data constructors.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum NetError {
    /// A buffer does not have the length its shape implies.
    #[error("{what}: expected {expected} values, got {got}")]
    Shape {
        /// Which buffer.
        what: &'static str,
        /// Length implied by the dimensions.
        expected: usize,
        /// Length given.
        got: usize,
    },
    /// A batch needs at least one row (and paths at least one step).
    #[error("{0} must not be empty")]
    Empty(&'static str),
    /// The policy is not on an autodiff device, so it cannot be trained.
    #[error("the policy is not on an autodiff device (build it on `Device::flex().autodiff()`)")]
    NotTrainable,
}

pub(crate) fn check(what: &'static str, expected: usize, got: usize) -> Result<(), NetError> {
    if expected == got {
        Ok(())
    } else {
        Err(NetError::Shape {
            what,
            expected,
            got,
        })
    }
}

/// A float tensor of `shape` from f64 `values`, on the device and in the float type of
/// `like` (f32 normally; f64 when a model has been cast to f64, e.g. for gradient checks).
pub fn tensor_like<const D: usize, const L: usize>(
    values: &[f64],
    shape: [usize; D],
    like: &Tensor<L>,
) -> Tensor<D> {
    let device = like.device();
    let dtype = like.dtype();
    let data = if dtype == DType::F64 {
        TensorData::new(values.to_vec(), shape)
    } else {
        TensorData::new(
            values.iter().map(|&v| v as f32).collect::<Vec<f32>>(),
            shape,
        )
    };
    Tensor::from_data(data, (&device, dtype))
}

/// The values of a float tensor as f64, row-major.
pub fn to_f64_vec<const D: usize>(t: Tensor<D>) -> Vec<f64> {
    t.into_data()
        .convert::<f64>()
        .try_into_vec::<f64>()
        .expect("data converted to f64 reads back as f64")
}

/// Every float parameter of a module as f64, parameter after parameter in the module's
/// visiting order (to compare two trained networks value by value).
pub fn parameter_values<M: burn::module::Module>(module: &M) -> Vec<f64> {
    struct Collect(Vec<f64>);
    impl burn::module::ModuleVisitor for Collect {
        fn visit_float<const D: usize>(&mut self, p: &burn::module::Param<Tensor<D>>) {
            self.0.extend(to_f64_vec(p.val()));
        }
    }
    let mut c = Collect(Vec::new());
    module.visit(&mut c);
    c.0
}

/// The values of a float tensor as f32, row-major.
pub fn to_f32_vec<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data()
        .convert::<f32>()
        .try_into_vec::<f32>()
        .expect("data converted to f32 reads back as f32")
}

// ----- action targets ----------------------------------------------------------------------

/// Actions prepared for scoring: pre-images `x = artanh(clip(a))` (or `a`) and the summed
/// log-determinant `Σ_i ℓdj(x_i)` per row (0 for unsquashed heads), computed in f64.
#[derive(Debug, Clone, PartialEq)]
pub struct ActionTargets {
    /// Number of rows.
    pub rows: usize,
    /// Action dimension.
    pub action_dim: usize,
    /// Pre-images, `rows × action_dim`.
    pub pre_images: Vec<f64>,
    /// `Σ_i ℓdj(x_i)` per row.
    pub log_det: Vec<f64>,
}

impl ActionTargets {
    /// Prepare `actions` (`rows × action_dim`, row-major).
    pub fn new(actions: &[f64], action_dim: usize, squashed: bool) -> Result<Self, NetError> {
        if action_dim == 0 {
            return Err(NetError::Empty("action dimension"));
        }
        let rows = actions.len() / action_dim;
        check("actions", rows * action_dim, actions.len())?;
        let pre_images: Vec<f64> = actions
            .iter()
            .map(|&a| head::pre_image(a, squashed))
            .collect();
        let log_det = pre_images
            .chunks_exact(action_dim)
            .map(|x| {
                if squashed {
                    x.iter().map(|&x| head::tanh_log_det(x)).sum()
                } else {
                    0.0
                }
            })
            .collect();
        Ok(Self {
            rows,
            action_dim,
            pre_images,
            log_det,
        })
    }

    /// `log π(a)` per row (`[rows]`) for pre-squash means `[rows, d_a]` and log-std
    /// `[d_a]`.
    pub fn log_prob(&self, mean: Tensor<2>, log_std: Tensor<1>) -> Tensor<1> {
        let x = tensor_like(&self.pre_images, [self.rows, self.action_dim], &log_std);
        let log_det = tensor_like(&self.log_det, [self.rows], &log_std);
        gaussian_log_prob(x, mean, log_std) - log_det
    }
}

/// `Σ_i log N(x_i; μ_i, exp(ρ_i)²)` per row: `x`, `mean` `[rows, d_a]`, `log_std` `[d_a]`
/// → `[rows]`.
pub fn gaussian_log_prob(x: Tensor<2>, mean: Tensor<2>, log_std: Tensor<1>) -> Tensor<1> {
    let d_a = log_std.dims()[0];
    let rho = log_std.unsqueeze_dim::<2>(0); // [1, d_a]
    let r = (x - mean) * rho.clone().neg().exp();
    let per = r.clone() * r * (-0.5) - rho;
    per.sum_dim(1).squeeze_dim::<1>(1) - HALF_LN_2PI * d_a as f64
}

// ----- paths --------------------------------------------------------------------------------

/// Trajectories for the pathwise fit, slot-major: slot `k` of `observations` is `z_k`,
/// slot `k` of `actions` the action sampled at SMC step `k` (slot 0: the zero dummy).
#[derive(Debug, Clone, PartialEq)]
pub struct Paths {
    /// Number of trajectories `B`.
    pub count: usize,
    /// Slots per trajectory, `T + 1`.
    pub slots: usize,
    /// Observation dimension.
    pub obs_dim: usize,
    /// Action dimension.
    pub action_dim: usize,
    /// `slots × count × obs_dim`.
    pub observations: Vec<f64>,
    /// `slots × count × action_dim`.
    pub actions: Vec<f64>,
}

impl Paths {
    /// Wrap slot-major buffers, checking their lengths.
    pub fn new(
        count: usize,
        slots: usize,
        obs_dim: usize,
        action_dim: usize,
        observations: Vec<f64>,
        actions: Vec<f64>,
    ) -> Result<Self, NetError> {
        if count == 0 {
            return Err(NetError::Empty("paths"));
        }
        if slots < 2 {
            return Err(NetError::Empty("path steps (need T + 1 ≥ 2 slots)"));
        }
        check("observations", slots * count * obs_dim, observations.len())?;
        check("actions", slots * count * action_dim, actions.len())?;
        Ok(Self {
            count,
            slots,
            obs_dim,
            action_dim,
            observations,
            actions,
        })
    }

    /// Number of scored steps `T` per path.
    pub fn steps(&self) -> usize {
        self.slots - 1
    }

    /// The paths at `indices` (a minibatch), in that order.
    pub fn subset(&self, indices: &[usize]) -> Paths {
        let (dz, da) = (self.obs_dim, self.action_dim);
        let mut observations = Vec::with_capacity(self.slots * indices.len() * dz);
        let mut actions = Vec::with_capacity(self.slots * indices.len() * da);
        for k in 0..self.slots {
            for &b in indices {
                let o = (k * self.count + b) * dz;
                observations.extend_from_slice(&self.observations[o..o + dz]);
                let a = (k * self.count + b) * da;
                actions.extend_from_slice(&self.actions[a..a + da]);
            }
        }
        Paths {
            count: indices.len(),
            observations,
            actions,
            ..*self
        }
    }

    /// Slots `from..from+len` of a slot-major buffer with `dim` values per entry,
    /// rearranged batch-major (`count × len × dim`).
    pub(crate) fn batch_major(&self, buf: &[f64], dim: usize, from: usize, len: usize) -> Vec<f64> {
        let mut out = Vec::with_capacity(self.count * len * dim);
        for b in 0..self.count {
            for k in from..from + len {
                let o = (k * self.count + b) * dim;
                out.extend_from_slice(&buf[o..o + dim]);
            }
        }
        out
    }
}

// ----- belief pairs --------------------------------------------------------------------------

/// (belief, action) pairs for the belief policies: normalised weights, batch-major.
#[derive(Debug, Clone, PartialEq)]
pub struct BeliefPairs {
    /// Number of pairs.
    pub count: usize,
    /// Particles per belief `M`.
    pub particles_per_belief: usize,
    /// State dimension `d_s`.
    pub state_dim: usize,
    /// Action dimension `d_a`.
    pub action_dim: usize,
    /// `count × M × d_s`.
    pub particles: Vec<f64>,
    /// Normalised weights, `count × M`.
    pub weights: Vec<f64>,
    /// `count × d_a`.
    pub actions: Vec<f64>,
}

impl BeliefPairs {
    /// No pairs yet, for beliefs of `m` particles of dimension `state_dim`.
    pub fn new(m: usize, state_dim: usize, action_dim: usize) -> Self {
        Self {
            count: 0,
            particles_per_belief: m,
            state_dim,
            action_dim,
            particles: Vec::new(),
            weights: Vec::new(),
            actions: Vec::new(),
        }
    }

    /// Append one pair.
    pub fn push(&mut self, belief: Belief<'_>, action: &[f64]) -> Result<(), NetError> {
        check("belief particles", self.particles_per_belief, belief.len())?;
        check("belief state dimension", self.state_dim, belief.dim)?;
        check("action", self.action_dim, action.len())?;
        self.particles.extend_from_slice(belief.particles);
        let start = self.weights.len();
        self.weights.resize(start + belief.len(), 0.0);
        belief.weights(&mut self.weights[start..]);
        self.actions.extend_from_slice(action);
        self.count += 1;
        Ok(())
    }

    /// One pair per belief of `beliefs`, with `actions` (`count × action_dim`).
    pub fn from_beliefs(
        beliefs: &Beliefs,
        actions: &[f64],
        action_dim: usize,
    ) -> Result<Self, NetError> {
        check("actions", beliefs.count() * action_dim, actions.len())?;
        let mut pairs = Self::new(beliefs.particles_per_belief(), beliefs.dim(), action_dim);
        for (b, a) in beliefs.iter().zip(actions.chunks_exact(action_dim.max(1))) {
            pairs.push(b, a)?;
        }
        Ok(pairs)
    }

    /// The pairs at `indices` (a minibatch), in that order.
    pub fn subset(&self, indices: &[usize]) -> BeliefPairs {
        let (m, d, da) = (self.particles_per_belief, self.state_dim, self.action_dim);
        let mut out = BeliefPairs::new(m, d, da);
        for &i in indices {
            out.particles
                .extend_from_slice(&self.particles[i * m * d..(i + 1) * m * d]);
            out.weights
                .extend_from_slice(&self.weights[i * m..(i + 1) * m]);
            out.actions
                .extend_from_slice(&self.actions[i * da..(i + 1) * da]);
        }
        out.count = indices.len();
        out
    }
}

/// The guarded weighted mean `Σ_m s_m w_m / (Σ_m w_m + 1e-8)` of each of `count` beliefs
/// (`particles` `count × M × d`, `weights` `count × M`) → `count × d` (P3O.md §8.6).
pub fn guarded_means(particles: &[f64], weights: &[f64], m: usize, d: usize) -> Vec<f64> {
    let count = weights.len() / m.max(1);
    let mut out = vec![0.0; count * d];
    for b in 0..count {
        let w = &weights[b * m..(b + 1) * m];
        let total: f64 = w.iter().sum::<f64>() + super::blocks::POOLING_EPS;
        let o = &mut out[b * d..(b + 1) * d];
        for (j, &wj) in w.iter().enumerate() {
            let s = &particles[(b * m + j) * d..(b * m + j + 1) * d];
            for i in 0..d {
                o[i] += s[i] * wj;
            }
        }
        for v in o.iter_mut() {
            *v /= total;
        }
    }
    out
}
