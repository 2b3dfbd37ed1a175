//! DVRL as the reference builds it (BASELINES.md §5): SAC on a linear embedding of the
//! known-model particle belief.
//!
//! * actor `DECODER(ENC_π(X, w))` with `ENC = Dense_32([φ(X[m]) ‖ w[m]]_m)`;
//! * critic: its own encoder `ENC_Q`, shared by two heads on `[enc, a, t/T]`; the
//!   target is a full copy including the encoder;
//! * losses (batch of 256 transitions, 8 steps per episode):
//!   `y = r + γ(1−d)(min_j Q̄_j(ENC_Q̄(X',w'), a', (t+1)/T) − α log π(a'|X',w'))`,
//!   `L_Q = ½ mean_{b,j}(Q_j(ENC_Q(X,w), a, t/T) − y)²`,
//!   `L_π = mean_b(α log π(ã|X,w) − min_j Q_j(ENC_Q(X,w), ã, t/T))`.
//!   With the quirk `dvrl_actor_next_belief` (Q1) the actor samples `ã` from the *next*
//!   belief `(X', w')` while the critic still sees `(X, w)`, as the reference does.
//! * acting `a_t ~ π(·|X_t, w_t)`, evaluation `tanh(m(X_t, w_t))`, raw filter output.

use crate::belief_actor::{
    BeliefActor, BeliefBehaviour, BeliefEval, BeliefFeatures, FrozenBeliefActor,
};
use crate::config::{DvrlConfig, SacConfig};
use crate::error::BaselineError;
use crate::features::time_column;
use crate::fused::{
    FusedActor, Gradients, ShardRows, actor_part, critic_part, fused_update, row_slice,
};
use crate::replay::{Batch, Episode, Layout, TransitionBuffer};
use crate::sac::{
    ActorLoss, Critic, CriticLoss, SacCore, StepStats, Transitions, rows, shard_rows,
    soft_policy_loss, soft_q_loss, tensor2,
};
use crate::train::Method;
use burn::prelude::*;
use envs::{Pomdp, Rng, stream};
use p3o::nets::init::NETS;
use p3o::nets::train::in_parallel;

/// Stream tag of DVRL's network initialisation.
pub const DVRL: u64 = 0x44_56_52_4c; // "DVRL"

/// A DVRL learner on task `P`.
pub struct Dvrl<P: Pomdp> {
    task: P,
    config: DvrlConfig,
    /// The policy network (autodiff).
    pub actor: BeliefActor,
    /// The twin critic with its encoder (autodiff).
    pub critic: Critic,
    /// The target critic.
    pub target: Critic,
    core: SacCore,
    buffer: TransitionBuffer,
    device: Device,
}

impl<P: Pomdp> Dvrl<P> {
    /// A fresh learner; networks are drawn from `stream(seed, [NETS, DVRL])`, the target
    /// is an exact copy of the critic. `device` should be an autodiff device.
    pub fn new(
        task: P,
        config: DvrlConfig,
        seed: u64,
        device: &Device,
    ) -> Result<Self, BaselineError> {
        let sac = &config.sac;
        config.quirks.check_method(crate::Quirks::DVRL)?;
        if config.batch_size == 0 || config.num_batches == 0 || config.encoder_dim == 0 {
            return Err(BaselineError::InvalidConfig(
                "DVRL needs batch_size, num_batches (gradient steps per episode) and encoder_dim > 0".into(),
            ));
        }
        let m = sac.num_belief_particles;
        let width = BeliefFeatures::Dvrl.width(&task, m);
        let da = task.action_dim();
        let mut rng = stream(seed, &[NETS, DVRL]);
        let actor = BeliefActor::new(&mut rng, width, config.encoder_dim, da, sac, device);
        let critic = Critic::new(
            &mut rng,
            width,
            Some(config.encoder_dim),
            da,
            sac.hidden,
            2,
            device,
        );
        let target = critic.clone();
        let core = SacCore::new(sac, da)?;
        let buffer = TransitionBuffer::new(Layout::for_task(&task, m), sac.buffer_size)?;
        Ok(Self {
            task,
            config,
            actor,
            critic,
            target,
            core,
            buffer,
            device: device.clone(),
        })
    }

    /// The settings.
    pub fn config(&self) -> &DvrlConfig {
        &self.config
    }
    /// The task.
    pub fn task(&self) -> &P {
        &self.task
    }
    /// The replay buffer.
    pub fn buffer(&self) -> &TransitionBuffer {
        &self.buffer
    }
    /// The SAC optimiser state.
    pub fn core(&self) -> &SacCore {
        &self.core
    }

    /// One gradient step on `batch`, drawing the policy noise from `rng`.
    pub fn update(&mut self, batch: &Batch, rng: &mut Rng) -> Result<StepStats, BaselineError> {
        let noise = DvrlNoise::draw(batch, self.task.action_dim(), rng);
        self.update_with(batch, &noise)
    }

    /// One gradient step with explicit noise (for exact checks), its gradients computed
    /// as `config.gradients` says.
    pub fn update_with(
        &mut self,
        batch: &Batch,
        noise: &DvrlNoise,
    ) -> Result<StepStats, BaselineError> {
        match self.config.gradients {
            Gradients::Fused => self.update_fused(batch, noise),
            Gradients::Autodiff => self.update_autodiff(batch, noise),
        }
    }

    /// [`Dvrl::update_with`] through burn's autodiff.
    fn update_autodiff(
        &mut self,
        batch: &Batch,
        noise: &DvrlNoise,
    ) -> Result<StepStats, BaselineError> {
        let inputs = DvrlInputs::new(&self.task, batch, &self.device);
        let next_actor = self.config.quirks.dvrl_actor_next_belief();
        let (gamma, dev) = (self.config.sac.gamma, self.device.clone());
        let (n, da) = (batch.rows, self.task.action_dim());
        let (eps_next, eps_actor) = (
            tensor2(noise.next.clone(), n, da, &dev),
            tensor2(noise.actor.clone(), n, da, &dev),
        );
        let (ranges, weights) = shard_rows(n, self.config.sac.gradient_shards);
        let shards: Vec<(DvrlInputs, Tensor<2>, Tensor<2>)> = ranges
            .iter()
            .map(|r| (inputs.rows(r), rows(&eps_next, r), rows(&eps_actor, r)))
            .collect();
        self.core.update(
            &mut self.actor,
            &mut self.critic,
            &mut self.target,
            &weights,
            |s, actor, critic, target, alpha| {
                let (inp, eps, _) = &shards[s];
                Ok(dvrl_critic_loss(
                    inp,
                    actor,
                    critic,
                    target,
                    eps.clone(),
                    gamma,
                    alpha,
                ))
            },
            |s, actor, critic, alpha| {
                let (inp, _, eps) = &shards[s];
                Ok(dvrl_actor_loss(
                    inp,
                    actor,
                    critic,
                    eps.clone(),
                    alpha,
                    next_actor,
                ))
            },
        )
    }

    /// [`Dvrl::update_with`] through the hand-written passes of [`crate::fused`]: each
    /// network's weights are read out once per loss, and the shards run in parallel.
    fn update_fused(
        &mut self,
        batch: &Batch,
        noise: &DvrlNoise,
    ) -> Result<StepStats, BaselineError> {
        let (n, m, da) = (batch.rows, batch.layout.particles, self.task.action_dim());
        let horizon = self.task.horizon();
        let (time, next_time) = (
            time_column(&batch.t, 0, horizon),
            time_column(&batch.t, 1, horizon),
        );
        let (ranges, weights) = shard_rows(n, self.config.sac.gradient_shards);
        let count = ranges.len();
        let (ds, task) = (batch.layout.state_dim, &self.task);
        // Each shard's belief features on its own core, beside the actor's snapshot (the
        // actor does not change before its own loss: one snapshot serves both losses).
        let (features, actor) = rayon::join(
            || {
                in_parallel::<_, BaselineError>(count, |s| {
                    let r = &ranges[s];
                    let build = |x: &[f32], w: &[f32]| {
                        let (x, w) = (row_slice(x, r, m * ds), row_slice(w, r, m));
                        BeliefFeatures::Dvrl.build(task, x, w, m)
                    };
                    Ok((
                        build(&batch.particles, &batch.weights),
                        build(&batch.next_particles, &batch.next_weights),
                    ))
                })
            },
            || FusedActor::new(&self.actor),
        );
        let features = features?;
        let shards: Vec<ShardRows<'_>> = (ranges.iter().zip(&features))
            .map(|(r, (f, f_next))| ShardRows {
                n: r.len(),
                features: f,
                next_features: f_next,
                policy_features: f,
                next_policy_features: f_next,
                action: row_slice(&batch.action, r, da),
                time: row_slice(&time, r, 1),
                next_time: row_slice(&next_time, r, 1),
                reward: row_slice(&batch.reward, r, 1),
                done: row_slice(&batch.done, r, 1),
            })
            .collect();
        let eps = |v, s: usize| row_slice(v, &ranges[s], da);
        let next_actor = self.config.quirks.dvrl_actor_next_belief();
        let gamma = self.config.sac.gamma;
        fused_update(
            &mut self.core,
            (&mut self.actor, &mut self.critic, &mut self.target),
            count,
            |s, critic, target, alpha| {
                critic_part(
                    &shards[s],
                    &actor,
                    critic,
                    target,
                    eps(&noise.next, s),
                    (gamma, alpha),
                    weights[s],
                )
            },
            |s, critic, alpha| {
                actor_part(
                    &shards[s],
                    &actor,
                    critic,
                    eps(&noise.actor, s),
                    alpha,
                    next_actor,
                    weights[s],
                )
            },
        )
    }
}

/// The standard normals of one DVRL step: `a'` in the target and `ã` in the actor loss.
pub type DvrlNoise = crate::sac::StepNoise;

/// The tensors of a DVRL batch.
pub struct DvrlInputs {
    /// Features of `(X, w)`: `[B, M(d_φ+1)]`.
    pub features: Tensor<2>,
    /// Features of `(X', w')`.
    pub next_features: Tensor<2>,
    /// Actions, times, rewards and done flags.
    pub transitions: Transitions,
}

impl DvrlInputs {
    /// The rows `range` of every tensor (a data-parallel shard of the batch).
    pub fn rows(&self, range: &std::ops::Range<usize>) -> Self {
        Self {
            features: rows(&self.features, range),
            next_features: rows(&self.next_features, range),
            transitions: self.transitions.rows(range),
        }
    }

    /// Build the tensors of `batch` on `device`.
    pub fn new<P: Pomdp + ?Sized>(task: &P, batch: &Batch, device: &Device) -> Self {
        let (n, m) = (batch.rows, batch.layout.particles);
        let f = BeliefFeatures::Dvrl.build(task, &batch.particles, &batch.weights, m);
        let fnext = BeliefFeatures::Dvrl.build(task, &batch.next_particles, &batch.next_weights, m);
        let width = f.len() / n;
        Self {
            features: tensor2(f, n, width, device),
            next_features: tensor2(fnext, n, width, device),
            transitions: Transitions::new(task, batch, device),
        }
    }
}

/// DVRL's critic loss (§5.3) with explicit target-action noise `eps [B, d_a]`.
pub fn dvrl_critic_loss(
    inp: &DvrlInputs,
    actor: &BeliefActor,
    critic: &Critic,
    target: &Critic,
    eps: Tensor<2>,
    gamma: f64,
    alpha: f64,
) -> CriticLoss {
    // The target action needs no gradient: the actor's inference copy, detached inputs.
    let next = actor
        .valid()
        .sample(inp.next_features.clone().inner(), eps.inner());
    let (input, next_input) = (inp.features.clone(), inp.next_features.clone());
    soft_q_loss(
        &inp.transitions,
        critic,
        target,
        input,
        next_input,
        next,
        gamma,
        alpha,
    )
}

/// DVRL's actor loss (§5.3) with explicit noise; `next_belief` reproduces Q1.
pub fn dvrl_actor_loss(
    inp: &DvrlInputs,
    actor: &BeliefActor,
    critic: &Critic,
    eps: Tensor<2>,
    alpha: f64,
    next_belief: bool,
) -> ActorLoss {
    let policy_input = if next_belief {
        inp.next_features.clone()
    } else {
        inp.features.clone()
    };
    let sample = actor.sample(policy_input, eps);
    soft_policy_loss(
        &inp.transitions,
        critic,
        inp.features.clone(),
        sample,
        alpha,
    )
}

impl<P: Pomdp + Clone + std::fmt::Debug + 'static> Method for Dvrl<P> {
    type Task = P;
    type Behaviour<'a>
        = BeliefBehaviour<'a, P>
    where
        P: 'a;
    type Eval = BeliefEval<P>;
    fn name(&self) -> &'static str {
        "dvrl"
    }
    crate::sac::learner_state_methods!();
    fn task(&self) -> &P {
        &self.task
    }
    fn sac_config(&self) -> &SacConfig {
        &self.config.sac
    }
    fn gradient_steps_per_episode(&self) -> usize {
        self.config.num_batches
    }
    fn behaviour(&self) -> BeliefBehaviour<'_, P> {
        BeliefBehaviour {
            task: &self.task,
            actor: FrozenBeliefActor::new(&self.actor),
            features: BeliefFeatures::Dvrl,
            resample: false,
        }
    }
    fn eval_policy(&self) -> BeliefEval<P> {
        BeliefEval {
            task: self.task.clone(),
            actor: FrozenBeliefActor::new(&self.actor),
            features: BeliefFeatures::Dvrl,
            resample: false,
        }
    }
    fn store(&mut self, episode: &Episode) -> Result<(), BaselineError> {
        self.buffer.push_episode(episode)
    }
    fn gradient_step(&mut self, rng: &mut Rng) -> Result<StepStats, BaselineError> {
        let batch = self.buffer.sample(rng, self.config.batch_size)?;
        self.update(&batch, rng)
    }
}
