//! The belief-input actor of DVRL and DualSMC: a linear encoder of the flattened belief
//! features (§5.1, §6.1) followed by the squashed-Gaussian [`Decoder`], plus its
//! adapters for acting ([`BeliefBehaviour`], a collection [`Actor`]) and for evaluation
//! ([`BeliefEval`], an [`envs::rollout::Policy`]).

use crate::collect::Actor;
use crate::error::BaselineError;
use crate::features::{dsmc_features, dvrl_features, resample_stored};
use crate::sac::{
    Decoder, FrozenDecoder, eval_actions, normals, squashed_sample, squashed_sample_values,
};
use burn::nn::Linear;
use burn::prelude::*;
use envs::rollout::{ActContext, Policy, PolicyInput};
use envs::{Belief, Beliefs, Pomdp, Rng};
use p3o::nets::frozen::FrozenLinear;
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

/// An f32 inference snapshot of a [`BeliefActor`] (`p3o::nets::frozen`), for acting,
/// planning and evaluation; it does not follow later updates of the actor.
#[derive(Debug, Clone, PartialEq)]
pub struct FrozenBeliefActor {
    encoder: FrozenLinear,
    decoder: FrozenDecoder,
}

impl FrozenBeliefActor {
    /// The current weights of `actor`.
    pub fn new(actor: &BeliefActor) -> Self {
        Self {
            encoder: FrozenLinear::new(&actor.encoder),
            decoder: FrozenDecoder::new(&actor.decoder),
        }
    }

    /// `(m, log σ)` of `n` rows of features (`n × width`), each `n × d_a`.
    pub fn forward(&self, features: &[f32], n: usize) -> (Vec<f32>, Vec<f32>) {
        self.decoder.forward(&self.encoder.forward(features, n), n)
    }

    /// Reparameterised samples `(a, log π)` (`n × d_a`, `n`) with standard normals `eps`
    /// (`n × d_a`), as [`BeliefActor::sample`].
    pub fn sample(&self, features: &[f32], n: usize, eps: &[f32]) -> (Vec<f64>, Vec<f64>) {
        let (m, log_std) = self.forward(features, n);
        squashed_sample_values(&m, &log_std, eps, self.decoder.action_dim())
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
    /// A snapshot of the actor.
    pub actor: FrozenBeliefActor,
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
        let eps = normals(rng, 1, action.len());
        let (a, _) = self.actor.sample(&f, 1, &eps);
        action.copy_from_slice(&a);
        Ok(())
    }
}

/// Evaluation adapter: deterministic `tanh(m(features))` (or a sample with the
/// evaluator's noise), batched over all rollouts.
pub struct BeliefEval<P: Pomdp> {
    /// The task (feature map): a copy, so the evaluation can run beside training.
    pub task: P,
    /// A snapshot of the actor.
    pub actor: FrozenBeliefActor,
    /// Which features.
    pub features: BeliefFeatures,
    /// Let the evaluator resample a copy of each belief first.
    pub resample: bool,
}

impl<P: Pomdp> Policy for BeliefEval<P> {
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
        let f = self.features.build(&self.task, &x, &w, m);
        let (mean, log_std) = self.actor.forward(&f, rows);
        let da = actions.len() / rows.max(1);
        actions.copy_from_slice(&eval_actions(ctx.mode, ctx.noise, &mean, &log_std, da));
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::SacConfig;
    use crate::sac::tests::Randomise;
    use crate::sac::{squashed_sample, tensor2, values};

    #[test]
    fn frozen_belief_actor_matches_the_actor() {
        let d = Device::flex();
        let (width, da, n) = (9, 2, 41);
        let actor = BeliefActor::new(
            &mut envs::stream(1, &[]),
            width,
            8,
            da,
            &SacConfig::default(),
            &d,
        )
        .map(&mut Randomise(envs::stream(2, &[])));
        let frozen = FrozenBeliefActor::new(&actor);
        let mut rng = envs::stream(3, &[]);
        let f = normals(&mut rng, n, width);
        let eps = normals(&mut rng, n, da);
        let (a_want, lp_want) = actor.sample(
            tensor2(f.clone(), n, width, &d),
            tensor2(eps.clone(), n, da, &d),
        );
        let (a, lp) = frozen.sample(&f, n, &eps);
        let close = |x: &[f64], y: &[f64], tol: f64| {
            x.len() == y.len()
                && x.iter()
                    .zip(y)
                    .all(|(a, b)| (a - b).abs() <= tol * (1.0 + b.abs()))
        };
        assert!(close(&a, &values(a_want), 1e-5));
        assert!(close(&lp, &values(lp_want), 1e-4));
        let (m, log_std) = actor.forward(tensor2(f.clone(), n, width, &d));
        let (fm, fls) = frozen.forward(&f, n);
        let f64s = |v: Vec<f32>| v.into_iter().map(f64::from).collect::<Vec<_>>();
        assert!(close(&f64s(fm), &values(m), 1e-5));
        assert!(close(&f64s(fls), &values(log_std), 1e-5));
    }

    #[test]
    fn squashed_sample_values_match_the_tensor_form() {
        let d = Device::flex();
        let (n, da) = (50, 3);
        let mut rng = envs::stream(4, &[]);
        let mut m = normals(&mut rng, n, da);
        m.iter_mut().for_each(|v| *v *= 4.0); // far into the tanh tails too
        let ls = normals(&mut rng, n, da);
        let eps = normals(&mut rng, n, da);
        let (a, lp) = squashed_sample_values(&m, &ls, &eps, da);
        let (a_t, lp_t) = squashed_sample(
            tensor2(m, n, da, &d),
            tensor2(ls, n, da, &d),
            tensor2(eps, n, da, &d),
        );
        for (x, y) in a.iter().zip(values(a_t)) {
            assert!((x - y).abs() < 1e-6);
        }
        for (x, y) in lp.iter().zip(values(lp_t)) {
            assert!((x - y).abs() < 1e-4 * (1.0 + y.abs()), "{x} vs {y}");
        }
    }
}
