//! SLAC as the reference builds it (BASELINES.md §4): a recurrent actor on the
//! observation history with a belief-sampled state critic; no latent model.
//!
//! * actor: the GRU history encoder of P3O (`p3o::nets::GruEncoder`; by default the
//!   reference layout on observations only, or as `SlacConfig::encoder_layout` and
//!   `encoder_uses_action` say, §8.1.1: then slot `t` also reads the previous behaviour
//!   action `a_{t−1}`, zero at `t = 0`) followed by the squashed-Gaussian [`Decoder`];
//! * critic: two heads on `[φ(s), a, t/T]`, `s` one particle drawn from the stored belief;
//! * batches: 16 whole episodes aligned at `t = 0`; the GRU is re-run from zeros with
//!   the current parameters inside each loss; both losses are **sums over time** of
//!   per-time batch means:
//!   `L_Q = Σ_t ½ mean_{b,j}(Q_j([φ(s_t), a_t, t/T]) − y_t)²` with
//!   `y_t = r_t + γ(1−d_t)(min_j Q̄_j([φ(s'_{t+1}), a'_{t+1}, (t+1)/T]) − α log π(a'_{t+1}|z_{0:t+1}))`,
//!   `L_π = Σ_t mean_b(α log π(ã_t|z_{0:t}) − min_j Q_j([φ(s_t), ã_t, t/T]))`.

use crate::collect::Actor;
use crate::config::{SacConfig, SlacConfig};
use crate::error::BaselineError;
use crate::features::sampled_state_features;
use crate::fused::{
    FusedCritic, FusedRecurrentActor, Gradients, RecurrentPass, ShardRows, fused_update,
    soft_policy_part, soft_q_part,
};
use crate::replay::{Batch, Episode, EpisodeBuffer, Layout};
use crate::sac::{
    ActorLoss, Critic, CriticLoss, Decoder, FrozenDecoder, LossPart, SacCore, StepStats,
    Transitions, eval_actions, normals, rows, shard_rows, soft_policy_loss, soft_q_loss,
    squashed_sample, squashed_sample_values, tensor1, tensor2,
};
use crate::train::Method;
use burn::prelude::*;
use envs::rollout::{ActContext, Policy, PolicyInput};
use envs::{Belief, Pomdp, Rng, stream};
use p3o::nets::fused::Grads;
use p3o::nets::init::NETS;
use p3o::nets::train::in_parallel;
use p3o::nets::{FrozenGruEncoder, GruEncoder, GruEncoderConfig};

/// Stream tag of SLAC's network initialisation.
pub const SLAC: u64 = 0x53_4c_41_43; // "SLAC"

/// The SLAC actor: GRU history encoder and squashed-Gaussian decoder.
#[derive(Module, Debug)]
pub struct RecurrentActor {
    /// The GRU encoder (Table 1 as the code builds it).
    pub encoder: GruEncoder,
    /// The decoder on the encoder output.
    pub decoder: Decoder,
}

impl RecurrentActor {
    /// Build from `rng`: the encoder `encoder` says (`SlacConfig::encoder`), decoder to
    /// its `d_action` actions.
    pub fn new(
        rng: &mut Rng,
        encoder: &GruEncoderConfig,
        config: &SacConfig,
        device: &Device,
    ) -> Self {
        let action_dim = encoder.d_action;
        let encoder = encoder.init_with(rng, device);
        let decoder = Decoder::new(
            rng,
            encoder.output_dim(),
            config.hidden,
            action_dim,
            config,
            device,
        );
        Self { encoder, decoder }
    }
    /// The device of the parameters.
    pub fn device(&self) -> Device {
        self.decoder.mean.weight.val().device()
    }
    /// `(m, log σ)` over whole sequences `obs [B, L, d_z]` (and, read by an encoder that
    /// reads them only, previous actions `prev_action [B, L, d_a]`, zeros if `None`) from
    /// the zero carry: `[B·L, d_a]` each, row `b·L + k` having seen `z_0..z_k` (and
    /// `a_{−1}..a_{k−1}`).
    pub fn forward_sequence(
        &self,
        obs: Tensor<3>,
        prev_action: Option<Tensor<3>>,
    ) -> (Tensor<2>, Tensor<2>) {
        let [b, l, _] = obs.shape().dims();
        let (e, _) = self.encoder.forward_sequence(obs, prev_action);
        let d = e.shape().dims::<3>()[2];
        self.decoder.forward(e.reshape([b * l, d]))
    }
}

/// A SLAC learner on task `P`.
pub struct Slac<P: Pomdp> {
    task: P,
    config: SlacConfig,
    /// The recurrent policy (autodiff).
    pub actor: RecurrentActor,
    /// The twin state critic (autodiff).
    pub critic: Critic,
    /// The target critic.
    pub target: Critic,
    core: SacCore,
    buffer: EpisodeBuffer,
    device: Device,
}

/// The standard normals of one SLAC step, batch-major (`row = b·(T+1) + t`).
pub type SlacNoise = crate::sac::StepNoise;

/// SLAC's batch tensors, batch-major (`row = b·(T+1) + t`).
pub struct SlacInputs {
    /// `[z_0, …, z_{T+1}]`: `[B, T+2, d_z]`.
    obs_ext: Tensor<3>,
    /// `[0, a_0, …, a_T]`, the previous action of each slot of `obs_ext`: `[B, T+2, d_a]`;
    /// `None` if the encoder does not read actions.
    prev_ext: Option<Tensor<3>>,
    transitions: Transitions,
    state: Tensor<2>,
    next_state: Tensor<2>,
    actor_state: Tensor<2>,
    eps_next: Tensor<2>,
    eps_actor: Tensor<2>,
    steps: usize,
    batch: usize,
}

impl SlacInputs {
    /// The episodes `range` of the batch (a data-parallel shard).
    pub fn episodes(&self, range: &std::ops::Range<usize>) -> Self {
        let steps = self.steps;
        let r = (range.start * steps)..(range.end * steps);
        SlacInputs {
            obs_ext: rows(&self.obs_ext, range),
            prev_ext: self.prev_ext.as_ref().map(|p| rows(p, range)),
            transitions: self.transitions.rows(&r),
            state: rows(&self.state, &r),
            next_state: rows(&self.next_state, &r),
            actor_state: rows(&self.actor_state, &r),
            eps_next: rows(&self.eps_next, &r),
            eps_actor: rows(&self.eps_actor, &r),
            steps,
            batch: range.len(),
        }
    }
}

impl<P: Pomdp> Slac<P> {
    /// A fresh learner; networks from `stream(seed, [NETS, SLAC])`.
    pub fn new(
        task: P,
        config: SlacConfig,
        seed: u64,
        device: &Device,
    ) -> Result<Self, BaselineError> {
        let sac = &config.sac;
        if config.batch_size == 0 || config.num_batches == 0 {
            return Err(BaselineError::InvalidConfig(
                "SLAC needs batch_size and num_batches (gradient steps per episode) > 0".into(),
            ));
        }
        let da = task.action_dim();
        let mut rng = stream(seed, &[NETS, SLAC]);
        let actor = RecurrentActor::new(&mut rng, &config.encoder(task.obs_dim(), da), sac, device);
        let critic = Critic::new(
            &mut rng,
            task.feature_dim(),
            None,
            da,
            sac.hidden,
            2,
            device,
        );
        let target = critic.clone();
        let core = SacCore::new(sac, da)?;
        let horizon = task.horizon();
        let buffer = EpisodeBuffer::new(
            Layout::for_task(&task, sac.num_belief_particles),
            horizon + 1,
            EpisodeBuffer::capacity_for(sac.buffer_size, horizon).max(1),
        )?;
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
    pub fn config(&self) -> &SlacConfig {
        &self.config
    }
    /// The task.
    pub fn task(&self) -> &P {
        &self.task
    }
    /// The replay buffer.
    pub fn buffer(&self) -> &EpisodeBuffer {
        &self.buffer
    }
    /// The SAC optimiser state.
    pub fn core(&self) -> &SacCore {
        &self.core
    }

    /// The plain values of an episode batch, batch-major, with the three belief draws
    /// (`s_t`, `s'_{t+1}` and the actor's fresh `s_t`) from `rng`.
    fn rows(&self, batch: &Batch, rng: &mut Rng) -> SlacRows {
        let task = &self.task;
        let (nb, steps) = (batch.batch, batch.rows / batch.batch.max(1));
        let (da, dz, m) = (task.action_dim(), task.obs_dim(), batch.layout.particles);
        let horizon = task.horizon() as f32;
        // Batch-major order of the time-major batch rows.
        let order: Vec<usize> = (0..nb)
            .flat_map(|b| (0..steps).map(move |t| t * nb + b))
            .collect();
        let pick = |src: &[f32], w: usize| -> Vec<f32> {
            order
                .iter()
                .flat_map(|&r| src[r * w..(r + 1) * w].iter().copied())
                .collect()
        };
        let mut obs_ext = Vec::with_capacity(nb * (steps + 1) * dz);
        for b in 0..nb {
            for t in 0..steps {
                obs_ext.extend_from_slice(batch.record(t * nb + b).obs);
            }
            obs_ext.extend_from_slice(batch.record((steps - 1) * nb + b).next_obs);
        }
        let action = pick(&batch.action, da);
        // The previous action of slot k of `obs_ext` is a_{k−1} (zero at k = 0): the
        // behaviour actions the observations followed.
        let prev_ext = if self.actor.encoder.reads_actions() {
            (0..nb)
                .flat_map(|b| {
                    std::iter::repeat_n(0.0, da)
                        .chain(action[b * steps * da..(b + 1) * steps * da].iter().copied())
                })
                .collect()
        } else {
            Vec::new()
        };
        let (x, w) = (
            pick(&batch.particles, m * task.state_dim()),
            pick(&batch.weights, m),
        );
        let (xn, wn) = (
            pick(&batch.next_particles, m * task.state_dim()),
            pick(&batch.next_weights, m),
        );
        let state = sampled_state_features(task, &x, &w, m, rng);
        let next_state = sampled_state_features(task, &xn, &wn, m, rng);
        let actor_state = sampled_state_features(task, &x, &w, m, rng);
        SlacRows {
            obs_ext,
            prev_ext,
            action,
            time: order.iter().map(|&r| batch.t[r] as f32 / horizon).collect(),
            next_time: order
                .iter()
                .map(|&r| (batch.t[r] + 1) as f32 / horizon)
                .collect(),
            reward: pick(&batch.reward, 1),
            done: pick(&batch.done, 1),
            state,
            next_state,
            actor_state,
            steps,
            batch: nb,
        }
    }

    /// The tensors of an episode batch; the three belief draws (`s_t`, `s'_{t+1}` and
    /// the actor's fresh `s_t`) come from `rng`, the policy noise from `noise`.
    pub fn inputs(&self, batch: &Batch, noise: &SlacNoise, rng: &mut Rng) -> SlacInputs {
        let r = self.rows(batch, rng);
        let (nb, steps, n) = (r.batch, r.steps, r.batch * r.steps);
        let (da, dz, df) = (
            self.task.action_dim(),
            self.task.obs_dim(),
            self.task.feature_dim(),
        );
        let dev = &self.device;
        SlacInputs {
            obs_ext: Tensor::<1>::from_data(
                TensorData::new(r.obs_ext, [nb * (steps + 1) * dz]),
                dev,
            )
            .reshape([nb, steps + 1, dz]),
            prev_ext: (!r.prev_ext.is_empty()).then(|| {
                Tensor::<1>::from_data(TensorData::new(r.prev_ext, [nb * (steps + 1) * da]), dev)
                    .reshape([nb, steps + 1, da])
            }),
            transitions: Transitions {
                action: tensor2(r.action, n, da, dev),
                time: tensor2(r.time, n, 1, dev),
                next_time: tensor2(r.next_time, n, 1, dev),
                reward: tensor1(r.reward, dev),
                done: tensor1(r.done, dev),
            },
            state: tensor2(r.state, n, df, dev),
            next_state: tensor2(r.next_state, n, df, dev),
            actor_state: tensor2(r.actor_state, n, df, dev),
            eps_next: tensor2(noise.next.clone(), n, da, dev),
            eps_actor: tensor2(noise.actor.clone(), n, da, dev),
            steps,
            batch: nb,
        }
    }

    /// One gradient step on an episode batch (time-major, from [`EpisodeBuffer`]), its
    /// gradients computed as `config.gradients` says.
    pub fn update(&mut self, batch: &Batch, rng: &mut Rng) -> Result<StepStats, BaselineError> {
        let noise = SlacNoise::draw(batch, self.task.action_dim(), rng);
        match self.config.gradients {
            Gradients::Fused => self.update_fused(batch, &noise, rng),
            Gradients::Autodiff => self.update_autodiff(batch, &noise, rng),
        }
    }

    /// [`Slac::update`] through burn's autodiff.
    fn update_autodiff(
        &mut self,
        batch: &Batch,
        noise: &SlacNoise,
        rng: &mut Rng,
    ) -> Result<StepStats, BaselineError> {
        let inp = self.inputs(batch, noise, rng);
        let gamma = self.config.sac.gamma;
        let (ranges, weights) = shard_rows(inp.batch, self.config.sac.gradient_shards);
        let shards: Vec<SlacInputs> = ranges.iter().map(|r| inp.episodes(r)).collect();
        // One GRU pass per shard serves both losses: the critic target reads its values,
        // the actor loss back-propagates through it.
        self.core.update_with_pass(
            &mut self.actor,
            &mut self.critic,
            &mut self.target,
            &weights,
            |s, actor| Ok(SlacActorPass::new(&shards[s], actor)),
            |s, _, critic, target, alpha, pass| {
                Ok(slac_critic_loss(
                    &shards[s], pass, critic, target, gamma, alpha,
                ))
            },
            |s, _, critic, alpha, pass| Ok(slac_actor_loss(&shards[s], pass, critic, alpha)),
        )
    }

    /// [`Slac::update`] by the hand-written passes of [`crate::fused`]: the same losses
    /// on the same draws. Each shard's GRU pass runs once, before the critic's step, and
    /// serves both losses (the actor does not change before its own step).
    fn update_fused(
        &mut self,
        batch: &Batch,
        noise: &SlacNoise,
        rng: &mut Rng,
    ) -> Result<StepStats, BaselineError> {
        let rows = self.rows(batch, rng);
        let (ranges, weights) = shard_rows(rows.batch, self.config.sac.gradient_shards);
        let shards: Vec<SlacShard> = ranges
            .iter()
            .map(|r| SlacShard::new(&rows, noise, r, self.widths()))
            .collect();
        let count = shards.len();
        let actor = FusedRecurrentActor::new(&self.actor);
        let passes = in_parallel::<_, BaselineError>(count, |s| Ok(shards[s].forward(&actor)))?;
        let gamma = self.config.sac.gamma;
        fused_update(
            &mut self.core,
            (&mut self.actor, &mut self.critic, &mut self.target),
            count,
            |s, critic, target, alpha| {
                shards[s].critic_part(
                    (&actor, &passes[s]),
                    (critic, target),
                    (gamma, alpha),
                    weights[s],
                )
            },
            |s, critic, alpha| {
                shards[s].actor_part((&actor, &passes[s]), critic, alpha, weights[s])
            },
        )
    }

    /// `(d_z, d_φ, d_a)`.
    fn widths(&self) -> (usize, usize, usize) {
        (
            self.task.obs_dim(),
            self.task.feature_dim(),
            self.task.action_dim(),
        )
    }

    /// The whole of `batch` as one shard for the hand-written passes, with the same draws
    /// from `rng` as [`Slac::inputs`] (for exact checks against the autodiff path).
    pub fn fused_batch(&self, batch: &Batch, noise: &SlacNoise, rng: &mut Rng) -> SlacShard {
        let rows = self.rows(batch, rng);
        SlacShard::new(&rows, noise, &(0..rows.batch), self.widths())
    }
}

/// SLAC's batch as plain values, batch-major (`row = b·(T+1) + t`; `obs_ext` is
/// `[B, T+2, d_z]`).
struct SlacRows {
    obs_ext: Vec<f32>,
    /// `[B, T+2, d_a]`, the previous action of each slot of `obs_ext`; empty if the
    /// encoder does not read actions.
    prev_ext: Vec<f32>,
    action: Vec<f32>,
    time: Vec<f32>,
    next_time: Vec<f32>,
    reward: Vec<f32>,
    done: Vec<f32>,
    state: Vec<f32>,
    next_state: Vec<f32>,
    actor_state: Vec<f32>,
    steps: usize,
    batch: usize,
}

/// One data-parallel shard of a SLAC batch for the hand-written passes: its episodes'
/// values time-major (`row = t·B_s + b`), as the GRU steps through them.
pub struct SlacShard {
    /// `z_0..z_{T+1}`: `(T+2)·B_s × d_z`.
    obs: Vec<f32>,
    /// Their previous actions `0, a_0..a_T`: `(T+2)·B_s × d_a`; `None` if the encoder
    /// does not read actions.
    prev: Option<Vec<f32>>,
    state: Vec<f32>,
    next_state: Vec<f32>,
    actor_state: Vec<f32>,
    action: Vec<f32>,
    time: Vec<f32>,
    next_time: Vec<f32>,
    reward: Vec<f32>,
    done: Vec<f32>,
    eps_next: Vec<f32>,
    eps_actor: Vec<f32>,
    /// `T + 1`.
    steps: usize,
    /// Episodes `B_s`.
    batch: usize,
}

impl SlacShard {
    /// Episodes `range` of `rows` and `noise` (both batch-major), time-major;
    /// `(d_z, d_φ, d_a)` are the widths.
    fn new(
        rows: &SlacRows,
        noise: &SlacNoise,
        range: &std::ops::Range<usize>,
        (dz, df, da): (usize, usize, usize),
    ) -> Self {
        let steps = rows.steps;
        // Row (b, t) of a batch-major buffer with `slots` rows per episode.
        let tm = |v: &[f32], w: usize, slots: usize| -> Vec<f32> {
            (0..slots)
                .flat_map(|t| range.clone().map(move |b| (b * slots + t) * w))
                .flat_map(|i| v[i..i + w].iter().copied())
                .collect()
        };
        Self {
            obs: tm(&rows.obs_ext, dz, steps + 1),
            prev: (!rows.prev_ext.is_empty()).then(|| tm(&rows.prev_ext, da, steps + 1)),
            state: tm(&rows.state, df, steps),
            next_state: tm(&rows.next_state, df, steps),
            actor_state: tm(&rows.actor_state, df, steps),
            action: tm(&rows.action, da, steps),
            time: tm(&rows.time, 1, steps),
            next_time: tm(&rows.next_time, 1, steps),
            reward: tm(&rows.reward, 1, steps),
            done: tm(&rows.done, 1, steps),
            eps_next: tm(&noise.next, da, steps),
            eps_actor: tm(&noise.actor, da, steps),
            steps,
            batch: range.len(),
        }
    }

    /// The critic loss's rows.
    fn q_rows(&self) -> ShardRows<'_> {
        ShardRows {
            n: self.batch * self.steps,
            features: &self.state,
            next_features: &self.next_state,
            // The recurrent policy reads the observations, not these rows.
            policy_features: &[],
            next_policy_features: &[],
            action: &self.action,
            time: &self.time,
            next_time: &self.next_time,
            reward: &self.reward,
            done: &self.done,
        }
    }

    /// The actor's pass over `z_0..z_{T+1}` of every episode.
    pub fn forward(&self, actor: &FusedRecurrentActor) -> RecurrentPass {
        actor.forward(&self.obs, self.prev.as_deref(), self.batch, self.steps + 1)
    }

    /// The shard's critic loss (§4.3) times `weight`, and its gradient, as
    /// [`slac_critic_loss`]: `a'_{t+1} ~ π(·|z_{0:t+1})` from slots `1..=T+1` of the
    /// actor's `pass`; the stat is `weight` times the mean online Q.
    pub fn critic_part(
        &self,
        (actor, pass): (&FusedRecurrentActor, &RecurrentPass),
        (critic, target): (&FusedCritic, &FusedCritic),
        gamma_alpha: (f64, f64),
        weight: f64,
    ) -> LossPart<Grads> {
        let heads = &pass.heads;
        let from = self.batch * actor.decoder.d_action();
        let next = (actor.decoder).sample(&heads.mean[from..], &heads.rho[from..], &self.eps_next);
        soft_q_part(
            &self.q_rows(),
            &next,
            critic,
            target,
            gamma_alpha,
            (weight, self.steps as f64),
        )
    }

    /// The shard's actor loss (§4.4) times `weight`, and its gradient back-propagated
    /// through time, as [`slac_actor_loss`]: `ã_t ~ π(·|z_{0:t})` from slots `0..=T` of
    /// `pass`; the stat is `weight` times the mean `log π`.
    pub fn actor_part(
        &self,
        (actor, pass): (&FusedRecurrentActor, &RecurrentPass),
        critic: &FusedCritic,
        alpha: f64,
        weight: f64,
    ) -> LossPart<Grads> {
        let heads = &pass.heads;
        let len = self.batch * self.steps * actor.decoder.d_action();
        let sample = (actor.decoder).sample(&heads.mean[..len], &heads.rho[..len], &self.eps_actor);
        let part = soft_policy_part(
            critic,
            (&self.actor_state, &self.time),
            &sample,
            alpha,
            (weight, self.steps as f64),
        );
        let (mut g_m, mut g_rho) = actor.decoder.sample_grads(
            &sample,
            &self.eps_actor,
            (&part.g_action, &part.g_log_prob),
        );
        // Slot T+1 does not enter the actor loss.
        g_m.resize(heads.mean.len(), 0.0);
        g_rho.resize(heads.rho.len(), 0.0);
        let mut grads = Grads::new();
        actor.backward(pass, (&g_m, &g_rho), &mut grads);
        LossPart {
            grads,
            value: part.value,
            stat: part.stat,
        }
    }
}

/// The actor's `(m, log σ)` over `z_0..z_{T+1}` of a batch from the zero carry: slot `k`
/// has seen `z_0..z_k`. Slots `1..=T+1` give the critic target's `a'_{t+1}` (no gradient),
/// slots `0..=T` the actor loss's `ã_t` (back-propagated through time).
pub struct SlacActorPass {
    mean: Tensor<3>,
    log_std: Tensor<3>,
}

impl SlacActorPass {
    /// Run `actor` over the batch's extended observation sequences, on its autodiff graph.
    pub fn new(inp: &SlacInputs, actor: &RecurrentActor) -> Self {
        let (nb, slots) = (inp.batch, inp.steps + 1);
        let (mu, log_std) = actor.forward_sequence(inp.obs_ext.clone(), inp.prev_ext.clone());
        let da = mu.shape().dims::<2>()[1];
        Self {
            mean: mu.reshape([nb, slots, da]),
            log_std: log_std.reshape([nb, slots, da]),
        }
    }

    /// `(m, log σ)` at slots `from..from + T + 1`, as `[B·(T+1), d_a]` rows `b·(T+1) + t`.
    fn window(&self, from: usize) -> (Tensor<2>, Tensor<2>) {
        let [nb, slots, da] = self.mean.shape().dims();
        let w = |x: &Tensor<3>| {
            x.clone()
                .narrow(1, from, slots - 1)
                .reshape([nb * (slots - 1), da])
        };
        (w(&self.mean), w(&self.log_std))
    }
}

/// SLAC's critic loss (§4.3): `Σ_t ½ mean_{b,j}(Q_j − y_t)²`, with `a'_{t+1} ~
/// π(·|z_{0:t+1})` from slots `1..=T+1` of the actor pass (no gradient flows into the
/// target).
pub fn slac_critic_loss(
    inp: &SlacInputs,
    pass: &SlacActorPass,
    critic: &Critic,
    target: &Critic,
    gamma: f64,
    alpha: f64,
) -> CriticLoss {
    let (mu, log_std) = pass.window(1);
    let next = squashed_sample(mu.inner(), log_std.inner(), inp.eps_next.clone().inner());
    let (input, next_input) = (inp.state.clone(), inp.next_state.clone());
    let loss = soft_q_loss(
        &inp.transitions,
        critic,
        target,
        input,
        next_input,
        next,
        gamma,
        alpha,
    );
    // Every time step has B rows, so Σ_t of per-time means = (T+1) × the overall mean.
    CriticLoss {
        loss: loss.loss * inp.steps as f64,
        mean_q: loss.mean_q,
    }
}

/// SLAC's actor loss (§4.4): `Σ_t mean_b(α log π(ã_t|z_{0:t}) − min_j Q_j)` on slots
/// `0..=T` of the actor pass, back-propagated through time over `T+1` steps.
pub fn slac_actor_loss(
    inp: &SlacInputs,
    pass: &SlacActorPass,
    critic: &Critic,
    alpha: f64,
) -> ActorLoss {
    let (mu, log_std) = pass.window(0);
    let sample = squashed_sample(mu, log_std, inp.eps_actor.clone());
    let loss = soft_policy_loss(
        &inp.transitions,
        critic,
        inp.actor_state.clone(),
        sample,
        alpha,
    );
    ActorLoss {
        loss: loss.loss * inp.steps as f64,
        log_prob: loss.log_prob,
    }
}

/// An f32 inference snapshot of a [`RecurrentActor`] (`p3o::nets::frozen`), stepped one
/// observation at a time over many rows; it does not follow later updates of the actor.
#[derive(Debug, Clone, PartialEq)]
pub struct FrozenRecurrentActor {
    encoder: FrozenGruEncoder,
    decoder: FrozenDecoder,
}

impl FrozenRecurrentActor {
    /// The current weights of `actor`.
    pub fn new(actor: &RecurrentActor) -> Self {
        Self {
            encoder: FrozenGruEncoder::new(&actor.encoder),
            decoder: FrozenDecoder::new(&actor.decoder),
        }
    }

    /// One step of `n` rows: observations `n × d_z`, the previous actions `n × d_a`
    /// (read only if the encoder reads actions) and the carry (the zero carry if `None`)
    /// → (new carry, `m`, `log σ`), each of the latter `n × d_a`.
    pub fn step(
        &self,
        obs: &[f64],
        prev_action: &[f64],
        carry: Option<Vec<Vec<f32>>>,
        n: usize,
    ) -> (Vec<Vec<f32>>, Vec<f32>, Vec<f32>) {
        let z: Vec<f32> = obs.iter().map(|&v| v as f32).collect();
        let a: Option<Vec<f32>> =
            (self.encoder.reads_actions()).then(|| prev_action.iter().map(|&v| v as f32).collect());
        let carry = carry.unwrap_or_else(|| self.encoder.zero_carry(n));
        let (carry, e) = self.encoder.step(&z, a.as_deref(), &carry, n);
        let (m, log_std) = self.decoder.forward(&e, n);
        (carry, m, log_std)
    }
}

/// SLAC's collection actor: `a_t ~ π(·|z_{0:t})` through the GRU recursion.
pub struct RecurrentBehaviour {
    /// A snapshot of the actor.
    pub actor: FrozenRecurrentActor,
    carry: Option<Vec<Vec<f32>>>,
    /// The action of the previous step (empty before the first: the zero action).
    prev_action: Vec<f64>,
}

impl RecurrentBehaviour {
    /// Act with a snapshot of the actor.
    pub fn new(actor: FrozenRecurrentActor) -> Self {
        Self {
            actor,
            carry: None,
            prev_action: Vec::new(),
        }
    }
}

impl Actor for RecurrentBehaviour {
    fn reset(&mut self) {
        self.carry = None;
        self.prev_action.clear();
    }
    fn act(
        &mut self,
        _t: usize,
        obs: &[f64],
        _belief: Belief<'_>,
        rng: &mut Rng,
        action: &mut [f64],
    ) -> Result<(), BaselineError> {
        self.prev_action.resize(action.len(), 0.0);
        let (carry, m, log_std) = self
            .actor
            .step(obs, &self.prev_action, self.carry.take(), 1);
        self.carry = Some(carry);
        let eps = normals(rng, 1, action.len());
        action.copy_from_slice(&squashed_sample_values(&m, &log_std, &eps, action.len()).0);
        self.prev_action.copy_from_slice(action);
        Ok(())
    }
}

/// SLAC's evaluation adapter: the same recursion with `tanh(m)`, batched over rollouts.
pub struct RecurrentEval {
    /// A snapshot of the actor.
    pub actor: FrozenRecurrentActor,
}

impl Policy for RecurrentEval {
    type State = Option<Vec<Vec<f32>>>;
    fn input(&self) -> PolicyInput {
        PolicyInput::History
    }
    fn start(&self, _batch: usize) -> Self::State {
        None
    }
    fn act(&self, state: &mut Self::State, ctx: &ActContext<'_>, actions: &mut [f64]) {
        let rows = ctx.beliefs.count();
        let (carry, m, log_std) =
            (self.actor).step(ctx.observations, ctx.prev_actions, state.take(), rows);
        *state = Some(carry);
        let da = actions.len() / rows.max(1);
        actions.copy_from_slice(&eval_actions(ctx.mode, ctx.noise, &m, &log_std, da));
    }
}

impl<P: Pomdp + Clone + std::fmt::Debug + 'static> Method for Slac<P> {
    type Task = P;
    type Behaviour<'a>
        = RecurrentBehaviour
    where
        P: 'a;
    type Eval = RecurrentEval;
    fn name(&self) -> &'static str {
        "slac"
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
    fn behaviour(&self) -> RecurrentBehaviour {
        RecurrentBehaviour::new(FrozenRecurrentActor::new(&self.actor))
    }
    fn eval_policy(&self) -> RecurrentEval {
        RecurrentEval {
            actor: FrozenRecurrentActor::new(&self.actor),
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sac::tests::Randomise;
    use crate::sac::values;
    use p3o::nets::EncoderLayout;

    /// Every encoder input: each layout with its own input, and each with the other's.
    pub(crate) const ENCODER_INPUTS: [(EncoderLayout, Option<bool>); 4] = [
        (EncoderLayout::Reference, None),
        (EncoderLayout::Appendix, None),
        (EncoderLayout::Reference, Some(true)),
        (EncoderLayout::Appendix, Some(false)),
    ];

    #[test]
    fn frozen_recurrent_actor_steps_like_the_actor() {
        let d = Device::flex();
        let (dz, da, n) = (2, 2, 150);
        for (layout, uses_action) in ENCODER_INPUTS {
            let config = SlacConfig {
                encoder_layout: layout,
                encoder_uses_action: uses_action,
                ..SlacConfig::default()
            };
            let actor = RecurrentActor::new(
                &mut envs::stream(5, &[]),
                &config.encoder(dz, da),
                &SacConfig::default(),
                &d,
            )
            .map(&mut Randomise(envs::stream(6, &[])));
            let frozen = FrozenRecurrentActor::new(&actor);
            let mut rng = envs::stream(7, &[]);
            let (mut carry, mut frozen_carry) = (None::<Vec<Tensor<2>>>, None);
            for step in 0..3 {
                let obs: Vec<f64> = normals(&mut rng, n, dz).iter().map(|&v| v as f64).collect();
                let prev: Vec<f64> = normals(&mut rng, n, da).iter().map(|&v| v as f64).collect();
                let z = tensor2(obs.iter().map(|&v| v as f32).collect(), n, dz, &d);
                let a = tensor2(prev.iter().map(|&v| v as f32).collect(), n, da, &d);
                let c = carry
                    .take()
                    .unwrap_or_else(|| actor.encoder.zero_carry(n, &z));
                let (c, e) = actor.encoder.step(z, Some(a), &c);
                let (m, log_std) = actor.decoder.forward(e);
                let (fc, fm, fls) = frozen.step(&obs, &prev, frozen_carry.take(), n);
                for (want, got) in [(values(m), fm), (values(log_std), fls)] {
                    let diff = want
                        .iter()
                        .zip(&got)
                        .map(|(w, g)| (w - *g as f64).abs())
                        .fold(0.0, f64::max);
                    assert!(
                        diff < 5e-5,
                        "{layout:?} {uses_action:?}, step {step}: differs by {diff}"
                    );
                }
                (carry, frozen_carry) = (Some(c), Some(fc));
            }
        }
    }
}
