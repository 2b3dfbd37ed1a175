//! The belief-input actor of DVRL and DualSMC: a linear encoder of the flattened belief
//! features (§5.1, §6.1) followed by the squashed-Gaussian [`Decoder`], plus its
//! adapters for acting ([`BeliefBehaviour`], a collection [`Actor`]) and for evaluation
//! ([`BeliefEval`], an [`envs::rollout::Policy`]).

use crate::collect::Actor;
use crate::error::BaselineError;
use crate::features::{dsmc_features, dvrl_features, resample_stored};
use crate::sac::{Decoder, normals, squashed_sample, tensor2, values};
use burn::nn::Linear;
use burn::prelude::*;
use burn::tensor::activation::tanh;
use envs::rollout::{ActContext, ActionMode, Policy, PolicyInput};
use envs::{Belief, Beliefs, Pomdp, Rng};
use p3o::nets::init::dense;

/// Which belief features the encoder reads.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BeliefFeatures {
    /// DVRL: `[φ(X[m]) ‖ w[m]]` for every particle, `M·(d_φ+1)` wide.
    Dvrl,
    /// DualSMC: `φ(X[m])` for every particle plus `φ` of their unweighted mean,
    /// `(M+1)·d_φ` wide, no weights.
    Dsmc,
}

impl BeliefFeatures {
    /// Width of the flattened features for `m` particles.
    pub fn width<P: Pomdp + ?Sized>(self, task: &P, m: usize) -> usize {
        match self {
            BeliefFeatures::Dvrl => m * (task.feature_dim() + 1),
            BeliefFeatures::Dsmc => (m + 1) * task.feature_dim(),
        }
    }
    /// The features of stored beliefs (`rows × M × d_s` particles, `rows × M` weights).
    pub fn build<P: Pomdp + ?Sized>(
        self,
        task: &P,
        particles: &[f32],
        weights: &[f32],
        m: usize,
    ) -> Vec<f32> {
        match self {
            BeliefFeatures::Dvrl => dvrl_features(task, particles, weights, m),
            BeliefFeatures::Dsmc => dsmc_features(task, particles, m),
        }
    }
}

/// `DECODER(Dense_e(features))`: the DVRL / DualSMC policy network.
#[derive(Module, Debug)]
pub struct BeliefActor {
    /// Linear encoder of the flattened belief features (no activation).
    pub encoder: Linear,
    /// The squashed-Gaussian decoder.
    pub decoder: Decoder,
}

impl BeliefActor {
    /// `(m, log σ)` of `features [B, width]`.
    pub fn forward(&self, features: Tensor<2>) -> (Tensor<2>, Tensor<2>) {
        self.decoder.forward(self.encoder.forward(features))
    }
    /// The device of the parameters.
    pub fn device(&self) -> Device {
        self.encoder.weight.val().device()
    }
    /// Build with LeCun-normal kernels from `rng`: encoder `width → encoder_dim`, then
    /// the decoder.
    pub fn new(
        rng: &mut Rng,
        width: usize,
        encoder_dim: usize,
        action_dim: usize,
        config: &crate::config::SacConfig,
        device: &Device,
    ) -> Self {
        let encoder = dense(rng, width, encoder_dim, true, device);
        let decoder = Decoder::new(rng, encoder_dim, config.hidden, action_dim, config, device);
        Self { encoder, decoder }
    }
    /// Reparameterised samples `(a [B, d_a], log π [B])` for `features [B, width]` and
    /// standard normals `eps [B, d_a]`.
    pub fn sample(&self, features: Tensor<2>, eps: Tensor<2>) -> (Tensor<2>, Tensor<1>) {
        let (m, log_std) = self.forward(features);
        squashed_sample(m, log_std, eps)
    }
}

/// f64 beliefs → f32 particles and normalised weights.
pub fn beliefs_to_f32(beliefs: &Beliefs) -> (Vec<f32>, Vec<f32>) {
    let particles = beliefs.particles().iter().map(|&x| x as f32).collect();
    let mut weights = Vec::with_capacity(beliefs.count() * beliefs.particles_per_belief());
    for b in beliefs.iter() {
        weights.extend(b.weights_vec().into_iter().map(|w| w as f32));
    }
    (particles, weights)
}

/// One belief view → f32 particles and normalised weights.
pub fn belief_to_f32(b: Belief<'_>) -> (Vec<f32>, Vec<f32>) {
    (
        b.particles.iter().map(|&x| x as f32).collect(),
        b.weights_vec().into_iter().map(|w| w as f32).collect(),
    )
}

/// Collection actor: `a_t ~ π(·|b_t)` from the raw filter belief (adaptively
/// resampled first if `resample`).
pub struct BeliefBehaviour<'a, P: Pomdp + ?Sized> {
    /// The task (feature map).
    pub task: &'a P,
    /// An inference copy of the actor.
    pub actor: BeliefActor,
    /// Which features.
    pub features: BeliefFeatures,
    /// Adaptively resample the belief before the policy sees it.
    pub resample: bool,
}

impl<P: Pomdp + ?Sized> Actor for BeliefBehaviour<'_, P> {
    fn reset(&mut self) {}
    fn act(
        &mut self,
        _t: usize,
        _obs: &[f64],
        belief: Belief<'_>,
        rng: &mut Rng,
        action: &mut [f64],
    ) -> Result<(), BaselineError> {
        let m = belief.len();
        let (mut x, mut w) = belief_to_f32(belief);
        if self.resample {
            (x, w) = resample_stored(&x, &w, m, belief.dim, rng);
        }
        let f = self.features.build(self.task, &x, &w, m);
        let dev = self.actor.device();
        let da = action.len();
        let eps = tensor2(normals(rng, 1, da), 1, da, &dev);
        let (a, _) = self.actor.sample(tensor2(f.clone(), 1, f.len(), &dev), eps);
        action.copy_from_slice(&values(a));
        Ok(())
    }
}

/// Evaluation adapter: deterministic `tanh(m(features))` (or a sample with the
/// evaluator's noise), batched over all rollouts.
pub struct BeliefEval<'a, P: Pomdp + ?Sized> {
    /// The task (feature map).
    pub task: &'a P,
    /// An inference copy of the actor.
    pub actor: BeliefActor,
    /// Which features.
    pub features: BeliefFeatures,
    /// Let the evaluator resample a copy of each belief first.
    pub resample: bool,
}

impl<P: Pomdp + ?Sized> Policy for BeliefEval<'_, P> {
    type State = ();
    fn input(&self) -> PolicyInput {
        PolicyInput::Belief {
            resample: self.resample,
        }
    }
    fn start(&self, _batch: usize) {}
    fn act(&self, _state: &mut (), ctx: &ActContext<'_>, actions: &mut [f64]) {
        let beliefs = ctx.beliefs;
        let (rows, m) = (beliefs.count(), beliefs.particles_per_belief());
        let (x, w) = beliefs_to_f32(beliefs);
        let f = self.features.build(self.task, &x, &w, m);
        let dev = self.actor.device();
        let width = f.len() / rows;
        let (mean, log_std) = self.actor.forward(tensor2(f, rows, width, &dev));
        let a = match (ctx.mode, ctx.noise) {
            (ActionMode::Stochastic, Some(noise)) => {
                let da = actions.len() / rows;
                let eps = tensor2(noise.iter().map(|&v| v as f32).collect(), rows, da, &dev);
                squashed_sample(mean, log_std, eps).0
            }
            _ => tanh(mean),
        };
        actions.copy_from_slice(&values(a));
    }
}
