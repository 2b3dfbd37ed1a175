//! Fitting the policies (P3O.md §9): the losses and one Adam trainer that keeps a single
//! optimiser state over the whole run.
//!
//! * recurrent (§9.1): `loss = −(1/B) Σ_b Σ_{k=0}^{T−1} log π(A[k+1,b] | Z[0..k,b])`;
//! * belief policies (§9.2): `loss = −mean over pairs of log π(a | belief)`.
//!
//! Adam with β₁ = 0.9, β₂ = 0.999, ε = 1e-8 (burn's default is 1e-5), no clipping, no
//! weight decay, constant learning rate (§9.4): [`super::optim::Adam`], burn's update
//! computed in one pass per parameter. Build the policy on an autodiff device
//! (`Device::flex().autodiff()`); [`Trainer::snapshot`] hands out the copy that the SMC
//! calls through [`crate::SmcPolicy`] (f32 snapshots of the recurrent and attention
//! policies, the `.valid()` module for the linear one).

use super::checkpoint::{CheckpointError, SavedAdam, SavedModule, load_module, save_module};
use super::data::{BeliefPairs, NetError, Paths};
use super::fused::{GradRecurrentPolicy, Gradients, Grads};
use super::optim::Adam;
use super::policies::{
    AttentionPolicy, FrozenAttentionPolicy, FrozenRecurrentPolicy, LinearPolicy, RecurrentPolicy,
};
use crate::policy::SmcPolicy;
use burn::module::{Module, ParamId};
use burn::optim::GradientsParams;
use burn::prelude::*;
use rand::seq::SliceRandom;

/// A policy that can be fitted: a module with a scalar loss on a batch.
pub trait Fit: Module {
    /// The training batch type.
    type Batch;
    /// The loss (a one-element tensor) on `batch`.
    fn loss(&self, batch: &Self::Batch) -> Result<Tensor<1>, NetError>;
    /// The exact minimiser of the loss on `batch` where it has a closed form (with or
    /// without the log-std `ρ`, else `ρ` kept); `None` where it has none (only the linear
    /// policy has one).
    fn closed_form(
        &self,
        _batch: &Self::Batch,
        _fit_log_std: bool,
    ) -> Option<Result<Self, NetError>> {
        None
    }
    /// The id of the free log-std parameter `ρ`, if the policy has one
    /// ([`TrainerConfig::log_std_lr_scale`] steps it with its own learning rate).
    fn log_std_id(&self) -> Option<ParamId> {
        None
    }
    /// What the nested SMC, the trajectory extraction and the evaluation call between two
    /// fits: an inference copy of the current parameters.
    type Snapshot: SmcPolicy + Sync;
    /// The snapshot of the current parameters.
    fn snapshot(&self) -> Self::Snapshot;
    /// The gradients of `Σ_s weights[s]·loss(shards[s])` (one part per shard, computed in
    /// parallel) and that loss, by hand-written passes ([`super::fused`]) where the policy
    /// has them (the recurrent policy); `None` where it has none (the autodiff path runs).
    fn fused_grads(
        &self,
        _shards: &[&Self::Batch],
        _weights: &[f64],
    ) -> Option<Result<(Vec<GradientsParams>, f64), NetError>> {
        None
    }
}

impl Fit for RecurrentPolicy {
    type Batch = Paths;
    /// The f32 snapshot: the SMC's and evaluation's many small batches run without burn.
    type Snapshot = FrozenRecurrentPolicy;
    fn snapshot(&self) -> FrozenRecurrentPolicy {
        FrozenRecurrentPolicy::new(self)
    }
    fn loss(&self, batch: &Paths) -> Result<Tensor<1>, NetError> {
        Ok(self.sequence_log_likelihood(batch)?.mean().neg())
    }
    fn log_std_id(&self) -> Option<ParamId> {
        Some(self.log_std.id)
    }
    fn fused_grads(
        &self,
        shards: &[&Paths],
        weights: &[f64],
    ) -> Option<Result<(Vec<GradientsParams>, f64), NetError>> {
        let fused = GradRecurrentPolicy::new(self);
        let device = self.log_std.val().device();
        let parts = in_parallel(shards.len(), |s| {
            let mut grads = Grads::new();
            let value = fused.loss_grads(shards[s], weights[s], &mut grads)?;
            Ok((grads.into_params(&device), value))
        });
        Some(parts.map(|parts| {
            let value = parts.iter().map(|p| p.1).sum();
            (parts.into_iter().map(|p| p.0).collect(), value)
        }))
    }
}

impl Fit for AttentionPolicy {
    type Batch = BeliefPairs;
    /// The f32 snapshot: the SMC's and evaluation's beliefs run without burn.
    type Snapshot = FrozenAttentionPolicy;
    fn snapshot(&self) -> FrozenAttentionPolicy {
        FrozenAttentionPolicy::new(self)
    }
    fn loss(&self, batch: &BeliefPairs) -> Result<Tensor<1>, NetError> {
        Ok(self.log_likelihood(batch)?.mean().neg())
    }
    fn log_std_id(&self) -> Option<ParamId> {
        Some(self.log_std.id)
    }
}

impl Fit for LinearPolicy {
    type Batch = BeliefPairs;
    type Snapshot = LinearPolicy;
    fn snapshot(&self) -> LinearPolicy {
        self.valid()
    }
    fn loss(&self, batch: &BeliefPairs) -> Result<Tensor<1>, NetError> {
        Ok(self.log_likelihood(batch)?.mean().neg())
    }
    fn log_std_id(&self) -> Option<ParamId> {
        Some(self.log_std.id)
    }
    fn closed_form(
        &self,
        batch: &BeliefPairs,
        fit_log_std: bool,
    ) -> Option<Result<Self, NetError>> {
        Some(self.least_squares(batch, fit_log_std))
    }
}

/// Training data that can be cut into minibatches.
pub trait Batchable: Sized {
    /// Number of items (trajectories or pairs).
    fn items(&self) -> usize;
    /// The items at `indices`, in that order.
    fn select(&self, indices: &[usize]) -> Self;
}

impl Batchable for Paths {
    fn items(&self) -> usize {
        self.count
    }
    fn select(&self, indices: &[usize]) -> Self {
        self.subset(indices)
    }
}

impl Batchable for BeliefPairs {
    fn items(&self) -> usize {
        self.count
    }
    fn select(&self, indices: &[usize]) -> Self {
        self.subset(indices)
    }
}

/// The minibatches of one pass (P3O.md §9.3 `batch_data`): a random permutation of
/// `0..items` cut into `⌊items / batch_size⌋` batches of `batch_size`; the incomplete
/// remainder is dropped.
pub fn minibatches(items: usize, batch_size: usize, rng: &mut envs::Rng) -> Vec<Vec<usize>> {
    if batch_size == 0 {
        return Vec::new();
    }
    let mut order: Vec<usize> = (0..items).collect();
    order.shuffle(rng);
    order
        .chunks_exact(batch_size)
        .map(<[usize]>::to_vec)
        .collect()
}

// ----- data-parallel gradient steps -------------------------------------------------

/// `f(0), …, f(n − 1)`, run in parallel, in order; the first error wins.
pub fn in_parallel<T: Send, E: Send>(
    n: usize,
    f: impl Fn(usize) -> Result<T, E> + Sync,
) -> Result<Vec<T>, E> {
    use rayon::prelude::*;
    (0..n).into_par_iter().map(&f).collect()
}

/// Cut `n` rows into `shards` contiguous, nearly equal ranges (fewer if `n < shards`),
/// with the fraction of the rows each holds: the data-parallel shards of a gradient step
/// and the weights of their mean losses.
pub fn shard_rows(n: usize, shards: usize) -> (Vec<std::ops::Range<usize>>, Vec<f64>) {
    let k = shards.clamp(1, n.max(1));
    let ranges: Vec<_> = (0..k).map(|s| (s * n / k)..((s + 1) * n / k)).collect();
    let weights = ranges
        .iter()
        .map(|r| r.len() as f64 / n.max(1) as f64)
        .collect();
    (ranges, weights)
}

/// Adam settings of the policy fit (P3O.md §9.4).
#[derive(Config, Debug)]
pub struct TrainerConfig {
    /// Learning rate (3e-4; 1e-3 in the triangulation and linear-2d examples).
    #[config(default = 3e-4)]
    pub learning_rate: f64,
    /// Adam β₁.
    #[config(default = 0.9)]
    pub beta_1: f32,
    /// Adam β₂.
    #[config(default = 0.999)]
    pub beta_2: f32,
    /// Adam ε (the paper's 1e-8, not burn's default 1e-5).
    #[config(default = 1e-8)]
    pub epsilon: f32,
    /// The log-std `ρ`'s learning rate as a multiple of `learning_rate` (1: one rate for
    /// all parameters, the reference). Any other value steps `ρ` at `learning_rate ×
    /// log_std_lr_scale` (same β, ε; Adam's moments are per parameter anyway). Adam moves
    /// a parameter by about its learning rate per step, so at the reference's 3e-4 and 8
    /// steps per iteration `ρ` can move only ≈ 0.15 over a 64-iteration run.
    #[config(default = 1.0)]
    pub log_std_lr_scale: f64,
    /// How a step computes its gradients where the policy has hand-written passes (the
    /// recurrent policy: [`Fit::fused_grads`]); the other policies always use autodiff.
    #[config(default = "Gradients::Fused")]
    pub gradients: Gradients,
}

/// A [`Trainer`]'s state in a checkpoint ([`Trainer::save`]).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SavedTrainer {
    policy: SavedModule,
    optim: SavedAdam,
    steps: u64,
}

/// A policy and its Adam state; [`Trainer::step`] takes one gradient step.
pub struct Trainer<P: Fit> {
    policy: P,
    optim: Adam,
    learning_rate: f64,
    gradients: Gradients,
    steps: usize,
}

impl<P: Fit> Trainer<P> {
    /// Start fitting `policy` (built on an autodiff device) with a fresh Adam state.
    pub fn new(policy: P, config: &TrainerConfig) -> Self {
        let mut optim = Adam::new(config.beta_1, config.beta_2, config.epsilon);
        if let Some(id) = policy.log_std_id() {
            optim = optim.with_lr_scale(id, config.log_std_lr_scale);
        }
        Self {
            policy,
            optim,
            learning_rate: config.learning_rate,
            gradients: config.gradients,
            steps: 0,
        }
    }

    /// The policy's parameters, Adam's moments and the step count, for a checkpoint.
    pub fn save(&self) -> SavedTrainer {
        SavedTrainer {
            policy: save_module(&self.policy),
            optim: self.optim.save(&self.policy),
            steps: self.steps as u64,
        }
    }

    /// Go on from [`Trainer::save`]'s state: this trainer must have been built from the
    /// same configuration (policy structure, learning rates). On an error it is unchanged.
    pub fn restore(&mut self, saved: &SavedTrainer) -> Result<(), CheckpointError> {
        let policy = load_module(self.policy.clone(), &saved.policy, "the policy")?;
        let mut optim = self.optim.clone();
        optim.restore(&policy, &saved.optim, "the policy's optimiser")?;
        (self.policy, self.optim, self.steps) = (policy, optim, saved.steps as usize);
        Ok(())
    }

    /// One step by the policy's hand-written passes, if it has them and the configuration
    /// asks for them; `None` otherwise.
    fn fused_step(
        &mut self,
        shards: &[&P::Batch],
        weights: &[f64],
    ) -> Option<Result<f64, NetError>> {
        if self.gradients != Gradients::Fused {
            return None;
        }
        let result = self.policy.fused_grads(shards, weights)?;
        Some(result.map(|(parts, value)| {
            self.apply(parts);
            self.steps += 1;
            value
        }))
    }

    /// One optimiser step with the sum of the gradient `parts` (ρ at its own rate if it
    /// has one).
    fn apply(&mut self, parts: Vec<GradientsParams>) {
        self.policy = self
            .optim
            .step_sum(self.learning_rate, self.policy.clone(), parts);
    }

    /// One Adam step on `batch`; returns the loss before the step.
    ///
    /// # Errors
    /// [`NetError::NotTrainable`] if the step runs through autodiff (the belief policies,
    /// or `gradients = autodiff`) and the policy is not on an autodiff device; shape errors
    /// of the batch.
    pub fn step(&mut self, batch: &P::Batch) -> Result<f64, NetError> {
        if let Some(value) = self.fused_step(&[batch], &[1.0]) {
            return value;
        }
        let loss = self.policy.loss(batch)?;
        if !loss.is_autodiff() {
            return Err(NetError::NotTrainable);
        }
        let value = super::data::to_f64_vec(loss.clone().detach())[0];
        let grads = GradientsParams::from_grads(loss.backward(), &self.policy);
        self.apply(vec![grads]);
        self.steps += 1;
        Ok(value)
    }

    /// One Adam step on a minibatch given as data-parallel shards: `shards[s]` holds the
    /// fraction `weights[s]` of the minibatch, its loss is computed on its own copy of the
    /// policy (fresh autodiff leaves) in parallel with the others, and the gradients of
    /// `Σ_s weights[s]·loss_s` (the whole minibatch's mean loss) are summed. One shard is
    /// [`Trainer::step`]. Returns the loss before the step.
    ///
    /// # Errors
    /// As [`Trainer::step`].
    pub fn step_shards(&mut self, shards: &[P::Batch], weights: &[f64]) -> Result<f64, NetError>
    where
        P: Sync,
        P::Batch: Sync,
    {
        if shards.len() == 1 {
            return self.step(&shards[0]);
        }
        let refs: Vec<&P::Batch> = shards.iter().collect();
        if let Some(value) = self.fused_step(&refs, weights) {
            return value;
        }
        let policy = &self.policy;
        let parts = in_parallel(shards.len(), |s| {
            let copy = policy.valid().train();
            let loss = copy.loss(&shards[s])? * weights[s];
            if !loss.is_autodiff() {
                return Err(NetError::NotTrainable);
            }
            let value = super::data::to_f64_vec(loss.clone().detach())[0];
            Ok((GradientsParams::from_grads(loss.backward(), &copy), value))
        })?;
        let value = parts.iter().map(|p| p.1).sum();
        self.apply(parts.into_iter().map(|p| p.0).collect());
        self.steps += 1;
        Ok(value)
    }

    /// One pass over `data` in minibatches of `batch_size` (see [`minibatches`]), one
    /// Adam step per batch; returns the loss of each step.
    pub fn epoch(
        &mut self,
        data: &P::Batch,
        batch_size: usize,
        rng: &mut envs::Rng,
    ) -> Result<Vec<f64>, NetError>
    where
        P::Batch: Batchable,
    {
        minibatches(data.items(), batch_size, rng)
            .iter()
            .map(|idx| self.step(&data.select(idx)))
            .collect()
    }

    /// The policy being trained (autodiff).
    pub fn policy(&self) -> &P {
        &self.policy
    }

    /// The loss of the policy being trained on `batch`, without a step.
    ///
    /// # Errors
    /// Shape errors of the batch.
    pub fn loss(&self, batch: &P::Batch) -> Result<f64, NetError> {
        Ok(super::data::to_f64_vec(self.policy.valid().loss(batch)?)[0])
    }

    /// Set the policy to the exact minimiser of the loss on `batch` ([`Fit::closed_form`];
    /// the Adam state is kept, parameter ids are unchanged); returns the loss before, or
    /// `None` (nothing changed) where the policy has no closed form.
    ///
    /// # Errors
    /// Shape errors of the batch.
    pub fn fit_closed_form(
        &mut self,
        batch: &P::Batch,
        fit_log_std: bool,
    ) -> Result<Option<f64>, NetError> {
        let Some(fitted) = self.policy.closed_form(batch, fit_log_std) else {
            return Ok(None);
        };
        let before = self.loss(batch)?;
        self.policy = fitted?;
        Ok(Some(before))
    }

    /// The inference copy (`.valid()`: no autodiff, same parameters).
    pub fn inference(&self) -> P {
        self.policy.valid()
    }

    /// The policy's [`Fit::snapshot`] for the SMC, extraction and evaluation.
    pub fn snapshot(&self) -> P::Snapshot {
        self.policy.snapshot()
    }

    /// Gradient steps taken so far.
    pub fn steps(&self) -> usize {
        self.steps
    }

    /// The trained policy.
    pub fn into_policy(self) -> P {
        self.policy
    }
}
