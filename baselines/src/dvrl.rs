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
use crate::replay::{Batch, Episode, Layout, TransitionBuffer};
use crate::sac::{
    ActorLoss, Critic, CriticLoss, SacCore, StepStats, actor_loss, critic_loss, rows, scalar,
    shard_rows, soft_target, tensor1, tensor2,
};
use crate::train::Method;
use burn::prelude::*;
use envs::{Pomdp, Rng, stream};
use p3o::nets::init::NETS;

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
        if config.batch_size == 0 || config.encoder_dim == 0 {
            return Err(BaselineError::InvalidConfig(
                "DVRL needs batch_size > 0 and encoder_dim > 0".into(),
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

    /// One gradient step with explicit noise (for exact checks).
    pub fn update_with(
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
}

/// The standard normals of one DVRL step: `a'` in the target and `ã` in the actor loss.
pub type DvrlNoise = crate::sac::StepNoise;

/// The tensors of a DVRL batch.
pub struct DvrlInputs {
    /// Features of `(X, w)`: `[B, M(d_φ+1)]`.
    pub features: Tensor<2>,
    /// Features of `(X', w')`.
    pub next_features: Tensor<2>,
    /// Stored actions `[B, d_a]`.
    pub action: Tensor<2>,
    /// `t/T`: `[B, 1]`.
    pub time: Tensor<2>,
    /// `(t+1)/T`: `[B, 1]`.
    pub next_time: Tensor<2>,
    /// Rewards `[B]`.
    pub reward: Tensor<1>,
    /// Done flags `[B]`.
    pub done: Tensor<1>,
}

impl DvrlInputs {
    /// The rows `range` of every tensor (a data-parallel shard of the batch).
    pub fn rows(&self, range: &std::ops::Range<usize>) -> Self {
        Self {
            features: rows(&self.features, range),
            next_features: rows(&self.next_features, range),
            action: rows(&self.action, range),
            time: rows(&self.time, range),
            next_time: rows(&self.next_time, range),
            reward: rows(&self.reward, range),
            done: rows(&self.done, range),
        }
    }

    /// Build the tensors of `batch` on `device`.
    pub fn new<P: Pomdp + ?Sized>(task: &P, batch: &Batch, device: &Device) -> Self {
        let (n, m, horizon) = (batch.rows, batch.layout.particles, task.horizon());
        let f = BeliefFeatures::Dvrl.build(task, &batch.particles, &batch.weights, m);
        let fnext = BeliefFeatures::Dvrl.build(task, &batch.next_particles, &batch.next_weights, m);
        let width = f.len() / n;
        Self {
            features: tensor2(f, n, width, device),
            next_features: tensor2(fnext, n, width, device),
            action: tensor2(batch.action.clone(), n, batch.layout.action_dim, device),
            time: tensor2(time_column(&batch.t, 0, horizon), n, 1, device),
            next_time: tensor2(time_column(&batch.t, 1, horizon), n, 1, device),
            reward: tensor1(batch.reward.clone(), device),
            done: tensor1(batch.done.clone(), device),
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
    // The target needs no gradient: evaluate it on inference copies (no autodiff graph).
    let (actor_v, target_v) = (actor.valid(), target.valid());
    let next_features = inp.next_features.clone().inner();
    let (a_next, logp_next) = actor_v.sample(next_features.clone(), eps.inner());
    let q_next = target_v.min_q(next_features, a_next, inp.next_time.clone().inner());
    let y = soft_target(
        inp.reward.clone().inner(),
        inp.done.clone().inner(),
        q_next,
        logp_next,
        gamma,
        alpha,
    );
    let q = critic.forward(inp.features.clone(), inp.action.clone(), inp.time.clone());
    let mean_q = scalar(&q.clone().mean());
    CriticLoss {
        loss: critic_loss(q, y),
        mean_q,
    }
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
    let (a, logp) = actor.sample(policy_input, eps);
    let q = critic.min_q(inp.features.clone(), a, inp.time.clone());
    ActorLoss {
        loss: actor_loss(logp.clone(), q, alpha),
        log_prob: logp,
    }
}

impl<P: Pomdp + Clone + 'static> Method for Dvrl<P> {
    type Task = P;
    type Behaviour<'a>
        = BeliefBehaviour<'a, P>
    where
        P: 'a;
    type Eval = BeliefEval<P>;
    fn name(&self) -> &'static str {
        "dvrl"
    }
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
