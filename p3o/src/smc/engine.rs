//! A generic sequential Monte Carlo engine over a Feynman–Kac model, in the manner of
//! `particles` (N. Chopin): the model supplies the initial kernel `M_0`, the
//! propagation `M_t` from resampled parents and the log-potential `log G_t`, all batched
//! over the `N` particles; the engine does ESS-adaptive resampling, accumulates the
//! log-normaliser and stores the history that trajectory extraction needs.
//!
//! One step `t = 1..T` (P3O.md §6.2 steps 1, 7, 8):
//! 1. if `ESS(lw) < 0.75·N` (strict; or at every step, [`ResampleWhen::EveryStep`])
//!    draw ancestors `A` from `W = softmax(lw)` and set `lw ← 0`, else `A = identity`;
//! 2. `x_t = M_t(x_{t−1}, A)` (the model gathers by `A` itself);
//! 3. `lw_new = lw + log G_t(x_{t−1}[A], x_t)`;
//! 4. `Δlog Ẑ = LSE(lw_new) − LSE(lw)` with `lw` the post-resampling log-weights.
//!
//! No potential is applied at slot 0. The engine stores per slot the particles, the
//! ancestor indices (zeros at slot 0, as the reference) and the unnormalised
//! log-weights after reweighting.

use super::error::SmcError;
use envs::resample::{ResampleWhen, ess, log_sum_exp, normalise};
use envs::{Resampler, Rng, stream};

/// A batched Feynman–Kac model: `N` particles, horizon `T`, kernels and potentials.
pub trait FeynmanKac: Sync {
    /// All `N` particles of one slot.
    type State: Send + Sync;

    /// Number of particles `N`.
    fn num_particles(&self) -> usize;
    /// Horizon `T` (the run has slots `0..=T`).
    fn horizon(&self) -> usize;
    /// `M_0`: the particles of slot 0.
    fn m0(&self) -> Result<Self::State, SmcError>;
    /// `M_t`: particle `n` of slot `t` drawn from the parent `prev[ancestors[n]]`.
    fn m(&self, t: usize, prev: &Self::State, ancestors: &[usize])
    -> Result<Self::State, SmcError>;
    /// `log G_t` of particle `n` of `new` (whose parent is `prev[ancestors[n]]`) into
    /// `out[n]`.
    fn log_g(
        &self,
        t: usize,
        prev: &Self::State,
        ancestors: &[usize],
        new: &Self::State,
        out: &mut [f64],
    ) -> Result<(), SmcError>;
}

/// Key paths of the random streams of one stage of one iteration:
/// `stream(seed, [stage, iteration, …])`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Keys {
    /// Run seed.
    pub seed: u64,
    /// Stage tag (see [`tag`]).
    pub stage: u64,
    /// Iteration of the training loop.
    pub iteration: u64,
}

impl Keys {
    /// The stream `stream(seed, [stage, iteration, path…])` (`path` at most 6 words).
    #[inline]
    pub fn stream(&self, path: &[u64]) -> Rng {
        let mut full = [0u64; 8];
        full[0] = self.stage;
        full[1] = self.iteration;
        full[2..2 + path.len()].copy_from_slice(path);
        stream(self.seed, &full[..2 + path.len()])
    }

    /// The same keys for another stage.
    pub fn with_stage(self, stage: u64) -> Self {
        Self { stage, ..self }
    }
}

/// Stage tags and per-slot purpose keys of P3O's streams.
pub mod tag {
    /// The nested SMC forward pass.
    pub const SMC: u64 = 0x50_33_4f_53; // "P3OS"
    /// Trajectory extraction.
    pub const EXTRACT: u64 = 0x50_33_4f_45; // "P3OE"
    /// Preparation of belief-policy training pairs (§9.2).
    pub const PREPARE: u64 = 0x50_33_4f_50; // "P3OP"
    /// Outer resampling at a slot: `[slot, OUTER]`.
    pub const OUTER: u64 = 1;
    /// Belief-prior particles: `[0, PRIOR, n]`.
    pub const PRIOR: u64 = 2;
    /// Inner resampling: `[slot, INNER, n]`.
    pub const INNER: u64 = 3;
    /// Action noise: `[slot, ACTION, n]`.
    pub const ACTION: u64 = 4;
    /// Propagation of the inner particles: `[slot, PROPAGATE, n]`.
    pub const PROPAGATE: u64 = 5;
    /// Predictive observation: `[slot, OBS, n]`.
    pub const OBS: u64 = 6;
}

/// What the engine reports to a [`Collector`] after each slot.
#[derive(Debug)]
pub struct StepInfo<'a, S> {
    /// Slot index (`0` for the initial step).
    pub t: usize,
    /// The particles of slot `t`.
    pub state: &'a S,
    /// Unnormalised log-weights after reweighting at slot `t`.
    pub log_weights: &'a [f64],
    /// Outer ESS that decided the resampling at this step (`N` at slot 0).
    pub ess_before: f64,
    /// ESS of the log-weights after reweighting.
    pub ess_after: f64,
    /// Whether the outer particles were resampled at this step.
    pub resampled: bool,
    /// `Δlog Ẑ` of this step (`0` at slot 0).
    pub log_z_increment: f64,
}

/// Receives one [`StepInfo`] per slot (diagnostics; the history itself is stored by
/// the engine).
pub trait Collector<S> {
    /// Record slot `info.t`.
    fn collect(&mut self, info: &StepInfo<'_, S>);
}

impl<S> Collector<S> for () {
    fn collect(&mut self, _: &StepInfo<'_, S>) {}
}

/// The stored output of one SMC run (slots `0..=T`).
#[derive(Debug, Clone)]
pub struct SmcRun<S> {
    /// Particles per slot.
    pub states: Vec<S>,
    /// `ancestors[t][n]`: index at slot `t−1` of the parent of particle `n` of slot
    /// `t` (identity if no resampling happened at step `t`; zeros at slot 0).
    pub ancestors: Vec<Vec<usize>>,
    /// Unnormalised log-weights after reweighting, per slot (accumulated since the last
    /// outer resampling).
    pub log_weights: Vec<Vec<f64>>,
    /// Whether step `t` resampled (false at slot 0).
    pub resampled: Vec<bool>,
    /// `Δlog Ẑ` per slot (0 at slot 0).
    pub log_z_increments: Vec<f64>,
    /// `log Ẑ = Σ_t Δlog Ẑ_t`.
    pub log_z: f64,
}

impl<S> SmcRun<S> {
    /// Horizon `T`.
    pub fn horizon(&self) -> usize {
        self.states.len() - 1
    }
    /// Number of particles `N`.
    pub fn num_particles(&self) -> usize {
        self.log_weights[0].len()
    }
    /// Normalised weights `W_t = softmax(lw_t)`.
    pub fn weights(&self, t: usize) -> Vec<f64> {
        let mut w = vec![0.0; self.log_weights[t].len()];
        normalise(&self.log_weights[t], &mut w);
        w
    }
}

/// Run the SMC: `M_0`, then `T` steps of resampling (with `resampler`, when `when`
/// says, from the stream `keys.stream([t, OUTER])`), propagation and reweighting.
pub fn run<F: FeynmanKac, C: Collector<F::State>>(
    model: &F,
    resampler: Resampler,
    when: ResampleWhen,
    keys: &Keys,
    collector: &mut C,
) -> Result<SmcRun<F::State>, SmcError> {
    let n = model.num_particles();
    let horizon = model.horizon();
    if n == 0 {
        return Err(SmcError::InvalidConfig(
            "the SMC needs at least one particle".into(),
        ));
    }
    let x0 = model.m0()?;
    let lw0 = vec![0.0; n];
    collector.collect(&StepInfo {
        t: 0,
        state: &x0,
        log_weights: &lw0,
        ess_before: n as f64,
        ess_after: n as f64,
        resampled: false,
        log_z_increment: 0.0,
    });
    let mut out = SmcRun {
        states: vec![x0],
        ancestors: vec![vec![0; n]],
        log_weights: vec![lw0],
        resampled: vec![false],
        log_z_increments: vec![0.0],
        log_z: 0.0,
    };
    let mut w = vec![0.0; n];
    let mut log_g = vec![0.0; n];
    for t in 1..=horizon {
        let prev_lw = &out.log_weights[t - 1];
        let ess_before = ess(prev_lw);
        let resampled = when.due(ess_before, n);
        let mut ancestors: Vec<usize> = (0..n).collect();
        let mut lw = if resampled {
            normalise(prev_lw, &mut w);
            let mut rng = keys.stream(&[t as u64, tag::OUTER]);
            resampler.resample(&w, &mut rng, &mut ancestors);
            vec![0.0; n]
        } else {
            prev_lw.clone()
        };
        let lse_before = log_sum_exp(&lw);
        let prev = &out.states[t - 1];
        let x = model.m(t, prev, &ancestors)?;
        model.log_g(t, prev, &ancestors, &x, &mut log_g)?;
        for (l, g) in lw.iter_mut().zip(&log_g) {
            *l += g;
        }
        let lse_after = log_sum_exp(&lw);
        if !lse_after.is_finite() {
            return Err(SmcError::DegenerateWeights {
                slot: t,
                log_normaliser: lse_after,
            });
        }
        let inc = lse_after - lse_before;
        collector.collect(&StepInfo {
            t,
            state: &x,
            log_weights: &lw,
            ess_before,
            ess_after: ess(&lw),
            resampled,
            log_z_increment: inc,
        });
        out.log_z += inc;
        out.states.push(x);
        out.ancestors.push(ancestors);
        out.log_weights.push(lw);
        out.resampled.push(resampled);
        out.log_z_increments.push(inc);
    }
    Ok(out)
}
