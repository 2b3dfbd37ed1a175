//! The SAC core shared by SLAC, DVRL and DualSMC (BASELINES.md §3.3–§3.6).
//!
//! * [`Decoder`]: the two-head MLP decoder of the appendix's Table 2 with the
//!   squashed-Gaussian head — a state-dependent log-std squashed into
//!   `(log_std_min, log_std_max) = (−5, 2)` (unlike P3O's free log-std), reparameterised
//!   samples `a = tanh(m + σ ε)` scored from the pre-squash sample itself;
//! * [`Critic`]: `n_Q` critic heads `Dense_1(ReLU(Dense_256(ReLU(Dense_256(·)))))` on
//!   `[input, a, t/T]`, optionally behind a linear encoder shared by the heads (DVRL);
//! * [`SacCore`]: the two Adam optimisers (policy 3e-4, critic 1e-3, ε = 1e-8), the
//!   entropy weight (fixed α = 0.2, or tuned), and [`SacCore::update`], which runs one
//!   gradient step in the order of §3.5: critic step with targets from the current
//!   policy and the target critic; actor step through the just-updated, frozen critic;
//!   Polyak update `ψ̄ ← τψ + (1−τ)ψ̄` of every critic parameter;
//! * the loss formulas [`soft_target`], [`critic_loss`] and [`actor_loss`].
//!
//! Networks are f32 burn modules on an autodiff device; all noise (`ε`, belief draws)
//! comes from our own seeded streams.

use crate::config::SacConfig;
use crate::error::BaselineError;
use crate::features::time_column;
use crate::fused::FusedCritic;
use crate::replay::{Ring, SavedRing};
use burn::module::{ModuleVisitor, Param, ParamId};
use burn::nn::Linear;
use burn::optim::GradientsParams;
use burn::prelude::*;
use burn::tensor::activation::{relu, softplus, tanh};
use envs::Rng;
use envs::pomdp::HALF_LN_2PI;
use p3o::nets::checkpoint::{CheckpointError, SavedAdam, SavedModule, load_module, save_module};
use p3o::nets::frozen::{FrozenLinear, FrozenMlp, tanh_via_sigmoid};
use p3o::nets::fused::Grads;
use p3o::nets::init::dense;
use p3o::nets::optim::{Adam, FlatMut, aligned, flatten, update_parameters, values_of};
use p3o::nets::train::in_parallel;
pub use p3o::nets::train::shard_rows;
use p3o::nets::{Mlp, MlpConfig};
use rand_distr::{Distribution, StandardNormal};
use std::collections::HashMap;

/// The decoder of Table 2 with the squashed-Gaussian head (§3.3).
#[derive(Module, Debug)]
pub struct Decoder {
    /// `Dense_h → ReLU → Dense_h` (a ReLU follows in [`Decoder::forward`]).
    pub trunk: Mlp,
    /// Mean head `Dense_{d_a}`.
    pub mean: Linear,
    /// Log-std head `Dense_{d_a}` (pre-squash `ρ`).
    pub log_std: Linear,
    /// Lower log-std bound.
    #[module(skip)]
    pub log_std_min: f64,
    /// Upper log-std bound.
    #[module(skip)]
    pub log_std_max: f64,
}

impl Decoder {
    /// A decoder `d_input → hidden → hidden → (m, log σ) ∈ ℝ^{d_a} × ℝ^{d_a}` with
    /// LeCun-normal kernels from `rng`.
    pub fn new(
        rng: &mut Rng,
        d_input: usize,
        hidden: usize,
        action_dim: usize,
        config: &SacConfig,
        device: &Device,
    ) -> Self {
        let trunk = MlpConfig::new(d_input, vec![hidden], hidden).init_with(rng, device);
        let mean = dense(rng, hidden, action_dim, true, device);
        let log_std = dense(rng, hidden, action_dim, true, device);
        Self {
            trunk,
            mean,
            log_std,
            log_std_min: config.log_std_min,
            log_std_max: config.log_std_max,
        }
    }

    /// `(m, log σ)` with `log σ = min + ½(max − min)(tanh ρ + 1) ∈ (min, max)`.
    pub fn forward(&self, e: Tensor<2>) -> (Tensor<2>, Tensor<2>) {
        let u = relu(self.trunk.forward(e));
        let m = self.mean.forward(u.clone());
        let rho = self.log_std.forward(u);
        let half = 0.5 * (self.log_std_max - self.log_std_min);
        let log_std = (tanh(rho) + 1.0) * half + self.log_std_min;
        (m, log_std)
    }
}

/// Reparameterised squashed-Gaussian sample and its log-density (§3.3):
/// `x = m + exp(log σ) ⊙ ε`, `a = tanh(x)`,
/// `log π(a) = Σ_i[−½ε_i² − log σ_i − ½ log 2π] − Σ_i 2(log 2 − x_i − softplus(−2x_i))`,
/// computed from `x` itself (no inversion, no clipping). Returns `([B, d_a], [B])`.
pub fn squashed_sample(
    mean: Tensor<2>,
    log_std: Tensor<2>,
    eps: Tensor<2>,
) -> (Tensor<2>, Tensor<1>) {
    let x = mean + log_std.clone().exp() * eps.clone();
    let base = (eps.powi_scalar(2) * (-0.5) - log_std - HALF_LN_2PI).sum_dim(1);
    let log_det =
        ((x.clone().neg() + std::f64::consts::LN_2) - softplus(x.clone() * (-2.0), 1.0)) * 2.0;
    let log_prob = (base - log_det.sum_dim(1)).squeeze_dim::<1>(1);
    (tanh(x), log_prob)
}

/// [`squashed_sample`] on values: `mean`, `log_std` and `eps` (`n × d_a` each, f32)
/// → actions `tanh(x)` (`n × d_a`) and `log π` (`n`), computed in f64.
pub fn squashed_sample_values(
    mean: &[f32],
    log_std: &[f32],
    eps: &[f32],
    da: usize,
) -> (Vec<f64>, Vec<f64>) {
    assert!(mean.len() == log_std.len() && mean.len() == eps.len());
    let mut actions = Vec::with_capacity(mean.len());
    let log_probs = (0..mean.len() / da.max(1))
        .map(|r| {
            let mut lp = 0.0;
            for i in r * da..(r + 1) * da {
                let (x, term) = squashed_entry(mean[i] as f64, log_std[i] as f64, eps[i] as f64);
                lp += term;
                actions.push(x.tanh());
            }
            lp
        })
        .collect();
    (actions, log_probs)
}

/// One entry of a squashed-Gaussian sample in f64: the pre-squash `x = m + exp(log σ) ε`
/// and its term `−½ε² − log σ − ½ log 2π − 2(log 2 − x − softplus(−2x))` of `log π`.
pub fn squashed_entry(m: f64, log_std: f64, e: f64) -> (f64, f64) {
    let x = m + log_std.exp() * e;
    // softplus(−2x), stably.
    let z = -2.0 * x;
    let softplus = z.max(0.0) + (-z.abs()).exp().ln_1p();
    let term = -0.5 * e * e - log_std - HALF_LN_2PI - 2.0 * (std::f64::consts::LN_2 - x - softplus);
    (x, term)
}

/// The evaluation actions from a decoder's `(m, log σ)` (`n × d_a` each): a squashed
/// sample with the evaluator's standard normals in stochastic mode, else `tanh(m)`.
pub fn eval_actions(
    mode: envs::rollout::ActionMode,
    noise: Option<&[f64]>,
    mean: &[f32],
    log_std: &[f32],
    da: usize,
) -> Vec<f64> {
    match (mode, noise) {
        (envs::rollout::ActionMode::Stochastic, Some(noise)) => {
            let eps: Vec<f32> = noise.iter().map(|&v| v as f32).collect();
            squashed_sample_values(mean, log_std, &eps, da).0
        }
        _ => mean.iter().map(|&v| (v as f64).tanh()).collect(),
    }
}

/// An f32 inference snapshot of a [`Decoder`] (`p3o::nets::frozen`), both heads in one
/// product.
#[derive(Debug, Clone, PartialEq)]
pub struct FrozenDecoder {
    trunk: FrozenMlp,
    /// `[mean | ρ]`, `2·d_a` outputs.
    heads: FrozenLinear,
    action_dim: usize,
    log_std_min: f32,
    log_std_max: f32,
}

impl FrozenDecoder {
    /// The current weights of `decoder`.
    pub fn new(decoder: &Decoder) -> Self {
        let (mean, rho) = (
            FrozenLinear::new(&decoder.mean),
            FrozenLinear::new(&decoder.log_std),
        );
        Self {
            trunk: FrozenMlp::new(&decoder.trunk),
            action_dim: mean.d_output(),
            heads: FrozenLinear::side_by_side(&[mean, rho]),
            log_std_min: decoder.log_std_min as f32,
            log_std_max: decoder.log_std_max as f32,
        }
    }

    /// Action dimension `d_a`.
    pub fn action_dim(&self) -> usize {
        self.action_dim
    }

    /// `(m, log σ)` of `n` rows `e` (`n × d_input`), each `n × d_a`, as
    /// [`Decoder::forward`].
    pub fn forward(&self, e: &[f32], n: usize) -> (Vec<f32>, Vec<f32>) {
        let mut u = self.trunk.forward(e, n);
        u.iter_mut().for_each(|v| *v = v.max(0.0));
        let out = self.heads.forward(&u, n);
        let da = self.action_dim;
        let half = 0.5 * (self.log_std_max - self.log_std_min);
        let (mut m, mut log_std) = (Vec::with_capacity(n * da), Vec::with_capacity(n * da));
        for row in out.chunks_exact(2 * da) {
            m.extend_from_slice(&row[..da]);
            log_std.extend(
                row[da..]
                    .iter()
                    .map(|&r| (tanh_via_sigmoid(r) + 1.0) * half + self.log_std_min),
            );
        }
        (m, log_std)
    }
}

/// `n_Q` critic heads on `[enc(input), a, t/T]` (§3.4), with an optional linear input
/// encoder shared by the heads (DVRL's critic encoder, §5.2).
#[derive(Module, Debug)]
pub struct Critic {
    /// Linear encoder of the input (DVRL), none for state critics.
    pub encoder: Option<Linear>,
    /// The heads, each `Dense_1(ReLU(Dense_h(ReLU(Dense_h(·)))))`.
    pub heads: Vec<Mlp>,
}

impl Critic {
    /// A critic with `n_heads` heads on inputs of `d_input` features (encoded to
    /// `encoder_dim` first if given), `d_a` actions and the normalised time.
    pub fn new(
        rng: &mut Rng,
        d_input: usize,
        encoder_dim: Option<usize>,
        action_dim: usize,
        hidden: usize,
        n_heads: usize,
        device: &Device,
    ) -> Self {
        let encoder = encoder_dim.map(|e| dense(rng, d_input, e, true, device));
        let d_head = encoder_dim.unwrap_or(d_input) + action_dim + 1;
        let heads = (0..n_heads)
            .map(|_| MlpConfig::new(d_head, vec![hidden, hidden], 1).init_with(rng, device))
            .collect();
        Self { encoder, heads }
    }

    /// All heads: `input [B, d_input]`, `action [B, d_a]`, `time [B, 1]` (`t/T`) →
    /// `[B, n_Q]`.
    pub fn forward(&self, input: Tensor<2>, action: Tensor<2>, time: Tensor<2>) -> Tensor<2> {
        let enc = match &self.encoder {
            Some(e) => e.forward(input),
            None => input,
        };
        let x = Tensor::cat(vec![enc, action, time], 1);
        Tensor::cat(self.heads.iter().map(|h| h.forward(x.clone())).collect(), 1)
    }

    /// `min_j Q_j`: `[B]`.
    pub fn min_q(&self, input: Tensor<2>, action: Tensor<2>, time: Tensor<2>) -> Tensor<1> {
        self.forward(input, action, time)
            .min_dim(1)
            .squeeze_dim::<1>(1)
    }

    /// The device the parameters live on.
    pub fn device(&self) -> Device {
        self.heads[0].layers[0].weight.val().device()
    }
}

/// An f32 inference snapshot of a [`Critic`] (`p3o::nets::frozen`): the same encoder and
/// heads, evaluated with the matrix kernels directly, for DualSMC's planner. It does not
/// follow later updates of the critic.
#[derive(Debug, Clone, PartialEq)]
pub struct FrozenCritic {
    encoder: Option<FrozenLinear>,
    heads: Vec<FrozenMlp>,
}

impl FrozenCritic {
    /// The current weights of `critic`.
    pub fn new(critic: &Critic) -> Self {
        Self {
            encoder: critic.encoder.as_ref().map(FrozenLinear::new),
            heads: critic.heads.iter().map(FrozenMlp::new).collect(),
        }
    }

    /// All heads on `n` rows: `input` `n × d_input`, `action` `n × d_a`, `time` `n`
    /// (`t/T`) → `n × n_Q` (row-major), as [`Critic::forward`].
    ///
    /// # Panics
    /// If the lengths do not fit the critic's widths and `n = time.len()`.
    pub fn forward(&self, input: &[f32], action: &[f32], time: &[f32]) -> Vec<f32> {
        let n = time.len();
        let enc = match &self.encoder {
            Some(e) => std::borrow::Cow::Owned(e.forward(input, n)),
            None => std::borrow::Cow::Borrowed(input),
        };
        let x = head_input(&enc, action, time, self.heads[0].d_input(), "FrozenCritic");
        let outs: Vec<Vec<f32>> = self.heads.iter().map(|h| h.forward(&x, n)).collect();
        (0..n)
            .flat_map(|r| outs.iter().map(move |o| o[r]))
            .collect()
    }
}

/// The critic heads' input rows `[enc, a, t/T]` (`n × d_head`, `n = time.len()`) from the
/// encoded input (`n × d_enc`) and the actions (`n × d_a`).
///
/// # Panics
/// If `d_enc + d_a + 1 != d_head` (`who` names the caller).
pub fn head_input(enc: &[f32], action: &[f32], time: &[f32], d_head: usize, who: &str) -> Vec<f32> {
    let n = time.len();
    let (d_enc, d_a) = (enc.len() / n.max(1), action.len() / n.max(1));
    assert_eq!(d_enc + d_a + 1, d_head, "{who}: input widths");
    let mut x = Vec::with_capacity(n * d_head);
    for r in 0..n {
        x.extend_from_slice(&enc[r * d_enc..(r + 1) * d_enc]);
        x.extend_from_slice(&action[r * d_a..(r + 1) * d_a]);
        x.push(time[r]);
    }
    x
}

/// `y = r + γ(1−d)·(q_next − α·log π(a'))`, detached (no gradient flows through the
/// target). All inputs `[B]`.
pub fn soft_target(
    reward: Tensor<1>,
    done: Tensor<1>,
    q_next: Tensor<1>,
    log_prob_next: Tensor<1>,
    gamma: f64,
    alpha: f64,
) -> Tensor<1> {
    let not_done = done.neg() + 1.0;
    (reward + not_done * (q_next - log_prob_next * alpha) * gamma).detach()
}

/// The stored per-transition tensors every SAC loss reads: actions, `t/T`, `(t+1)/T`,
/// rewards and done flags of a batch's rows.
pub struct Transitions {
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

impl Transitions {
    /// The rows of `batch`, in its order, on `device`.
    pub fn new<P: envs::Pomdp + ?Sized>(
        task: &P,
        batch: &crate::replay::Batch,
        device: &Device,
    ) -> Self {
        let (n, horizon) = (batch.rows, task.horizon());
        Self {
            action: tensor2(batch.action.clone(), n, batch.layout.action_dim, device),
            time: tensor2(time_column(&batch.t, 0, horizon), n, 1, device),
            next_time: tensor2(time_column(&batch.t, 1, horizon), n, 1, device),
            reward: tensor1(batch.reward.clone(), device),
            done: tensor1(batch.done.clone(), device),
        }
    }

    /// The rows `range` of every tensor (a data-parallel shard of the batch).
    pub fn rows(&self, range: &std::ops::Range<usize>) -> Self {
        Self {
            action: rows(&self.action, range),
            time: rows(&self.time, range),
            next_time: rows(&self.next_time, range),
            reward: rows(&self.reward, range),
            done: rows(&self.done, range),
        }
    }
}

/// The soft Q loss of a batch (§3.5): `½ mean_{b,j}(Q_j(input, a) − y)²` with
/// `y = r + γ(1−d)(min_j Q̄_j(next_input, a') − α log π(a'))` from the target critic, given
/// the target action's sample `(a', log π(a'))` drawn without a graph. Nothing flows into
/// the target.
#[allow(clippy::too_many_arguments)]
pub fn soft_q_loss(
    tr: &Transitions,
    critic: &Critic,
    target: &Critic,
    input: Tensor<2>,
    next_input: Tensor<2>,
    (a_next, log_prob_next): (Tensor<2>, Tensor<1>),
    gamma: f64,
    alpha: f64,
) -> CriticLoss {
    let q_next = target
        .valid()
        .min_q(next_input.inner(), a_next, tr.next_time.clone().inner());
    let y = soft_target(
        tr.reward.clone().inner(),
        tr.done.clone().inner(),
        q_next,
        log_prob_next,
        gamma,
        alpha,
    );
    let q = critic.forward(input, tr.action.clone(), tr.time.clone());
    let mean_q = scalar(&q.clone().mean());
    CriticLoss {
        loss: critic_loss(q, y),
        mean_q,
    }
}

/// The policy loss of a batch (§3.5): `mean_b(α log π(ã) − min_j Q_j(input, ã))` for the
/// reparameterised sample `(ã, log π(ã))`.
pub fn soft_policy_loss(
    tr: &Transitions,
    critic: &Critic,
    input: Tensor<2>,
    (action, log_prob): (Tensor<2>, Tensor<1>),
    alpha: f64,
) -> ActorLoss {
    let q = critic.min_q(input, action, tr.time.clone());
    ActorLoss {
        loss: actor_loss(log_prob.clone(), q, alpha),
        log_prob,
    }
}

/// `½ · mean over (batch × heads) of (Q_j − y)²`: `q [B, n_Q]`, `y [B]` → scalar `[1]`.
pub fn critic_loss(q: Tensor<2>, y: Tensor<1>) -> Tensor<1> {
    let y = y.unsqueeze_dim::<2>(1);
    (q - y).powi_scalar(2).mean() * 0.5
}

/// `mean over batch of [α·log π(ã) − min_j Q_j(ã)]`: `[B]`, `[B]` → `[1]`.
pub fn actor_loss(log_prob: Tensor<1>, q_min: Tensor<1>, alpha: f64) -> Tensor<1> {
    (log_prob * alpha - q_min).mean()
}

/// `t ← t·(1−τ) + s·τ` on f32 values, as the tensor expression of [`polyak`] computes it.
pub fn blend_f32(t: &mut [f32], s: &[f32], tau: f64) {
    let (keep, take) = ((1.0 - tau) as f32, tau as f32);
    t.iter_mut()
        .zip(s)
        .for_each(|(t, s)| *t = *t * keep + *s * take);
}

/// Polyak update `target ← τ·online + (1−τ)·target` over every float parameter, in
/// parallel over the parameters. The two modules' parameters are matched by position
/// (the same module type visits its parameters in one order), not by parameter id: the
/// target the methods make is a clone of the online critic and shares its ids, but a
/// target built or loaded on its own must blend as well.
///
/// # Panics
/// If the two modules do not have the same parameters in number and shape.
pub fn polyak<M: Module>(target: M, online: &M, tau: f64) -> M {
    /// Every float parameter's id, in visiting order, and its flattened values if asked.
    struct Collect(Vec<(ParamId, Option<Tensor<1>>)>, bool);
    impl ModuleVisitor for Collect {
        fn visit_float<const D: usize>(&mut self, p: &Param<Tensor<D>>) {
            let values = self.1.then(|| flatten(p.val()));
            self.0.push((p.id, values));
        }
    }
    let (mut from, mut to) = (Collect(Vec::new(), true), Collect(Vec::new(), false));
    online.visit(&mut from);
    target.visit(&mut to);
    assert_eq!(
        from.0.len(),
        to.0.len(),
        "polyak: the target and online modules have different numbers of parameters"
    );
    let jobs: HashMap<ParamId, Tensor<1>> = (to.0.into_iter().zip(from.0))
        .map(|((id, _), (_, values))| (id, values.expect("the online values")))
        .collect();
    let (blended, _) = update_parameters(target, jobs, |id, online, values| {
        // `t·(1−τ) + s·τ` in the parameter's type, as the tensor expression computes it.
        let online = aligned(online.into_data());
        let what = "polyak: the online value";
        match values {
            FlatMut::F32(t) => {
                let s = values_of::<f32>(&online, what, id);
                assert_eq!(t.len(), s.len(), "polyak: shape of parameter {id}");
                blend_f32(t, s, tau);
            }
            FlatMut::F64(t) => {
                let s = values_of::<f64>(&online, what, id);
                assert_eq!(t.len(), s.len(), "polyak: shape of parameter {id}");
                t.iter_mut()
                    .zip(s)
                    .for_each(|(t, s)| *t = *t * (1.0 - tau) + *s * tau);
            }
        }
    });
    blended
}

/// The [`crate::train::Method`] functions of checkpointing, for a learner with fields
/// `task` (`Debug`: its options are part of the settings), `config`, `actor`, `critic`,
/// `target`, `core` and `buffer`.
macro_rules! learner_state_methods {
    () => {
        fn settings(&self) -> String {
            // Whether evaluations run beside training changes no number a run reports:
            // a run may go on from its checkpoint with the switch flipped.
            let mut config = self.config;
            config.sac.overlap_evaluation = false;
            format!("{:?} {config:?}", self.task)
        }
        fn save_state(&self) -> crate::sac::LearnerState {
            crate::sac::LearnerState::save(
                &self.actor,
                &self.critic,
                &self.target,
                &self.core,
                self.buffer.ring(),
            )
        }
        fn restore_state(
            &mut self,
            state: &crate::sac::LearnerState,
        ) -> Result<(), p3o::nets::checkpoint::CheckpointError> {
            state.restore(
                &mut self.actor,
                &mut self.critic,
                &mut self.target,
                &mut self.core,
                self.buffer.ring_mut(),
            )
        }
    };
}
pub(crate) use learner_state_methods;

/// Diagnostics of one gradient step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepStats {
    /// Critic loss before the step.
    pub critic_loss: f64,
    /// Actor loss before the step.
    pub actor_loss: f64,
    /// `−mean log π` of the actor-loss samples (an entropy estimate).
    pub entropy: f64,
    /// Mean online Q of the batch's stored actions.
    pub mean_q: f64,
    /// The entropy weight used.
    pub alpha: f64,
}

/// What a critic-loss closure returns: the scalar loss and the mean online Q.
pub struct CriticLoss {
    /// Scalar loss `[1]`.
    pub loss: Tensor<1>,
    /// Mean of `Q_j(input, a)` over batch and heads (diagnostic).
    pub mean_q: f64,
}

/// What an actor-loss closure returns: the scalar loss and the samples' log-densities.
pub struct ActorLoss {
    /// Scalar loss `[1]`.
    pub loss: Tensor<1>,
    /// `log π(ã)` of the batch (`[B]`), for the entropy estimate and α tuning.
    pub log_prob: Tensor<1>,
}

/// One data-parallel shard's part of a loss ([`SacCore::update_from_parts`]; with the
/// hand-written passes' gradients, [`SacCore::update_on_copies`]).
pub struct LossPart<G = GradientsParams> {
    /// The gradient of the shard's weighted loss `weights[s]·L_s`.
    pub grads: G,
    /// The weighted loss `weights[s]·L_s`.
    pub value: f64,
    /// The loss's weighted diagnostic: mean online Q (critic), mean `log π` (actor).
    pub stat: f64,
}

/// A [`SacCore`]'s state in a checkpoint ([`SacCore::save`]).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SavedCore {
    actor_opt: SavedAdam,
    critic_opt: SavedAdam,
    log_alpha: f64,
    alpha_moments: (f64, f64),
    steps: u64,
}

/// Everything a SAC learner has learned (its networks, optimisers, entropy weight and
/// replay buffer), as a checkpoint stores it; the settings and task are not in it: they
/// rebuild the learner that [`LearnerState::restore`] fills.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct LearnerState {
    actor: SavedModule,
    critic: SavedModule,
    target: SavedModule,
    core: SavedCore,
    buffer: SavedRing,
}

impl LearnerState {
    /// The state of a learner made of these parts.
    pub fn save<A: Module, C: Module>(
        actor: &A,
        critic: &C,
        target: &C,
        core: &SacCore,
        buffer: &Ring,
    ) -> Self {
        Self {
            actor: save_module(actor),
            critic: save_module(critic),
            target: save_module(target),
            core: core.save(actor, critic),
            buffer: buffer.save(),
        }
    }

    /// Put this state into a learner's parts (built from the same settings); on an
    /// error the parts are unchanged.
    pub fn restore<A: Module + Clone, C: Module + Clone>(
        &self,
        actor: &mut A,
        critic: &mut C,
        target: &mut C,
        core: &mut SacCore,
        buffer: &mut Ring,
    ) -> Result<(), CheckpointError> {
        let new_actor = load_module(actor.clone(), &self.actor, "the actor")?;
        let new_critic = load_module(critic.clone(), &self.critic, "the critic")?;
        let new_target = load_module(target.clone(), &self.target, "the target critic")?;
        let mut new_core = core.clone();
        new_core.restore(&new_actor, &new_critic, &self.core)?;
        // Last: it leaves the buffer unchanged on an error.
        buffer.restore(&self.buffer)?;
        (*actor, *critic, *target, *core) = (new_actor, new_critic, new_target, new_core);
        Ok(())
    }
}

/// Optimisers and entropy weight of one SAC learner; [`SacCore::update`] is one
/// gradient step in the order of §3.5.
#[derive(Clone)]
pub struct SacCore {
    config: SacConfig,
    actor_opt: Adam,
    critic_opt: Adam,
    log_alpha: f64,
    alpha_moments: (f64, f64),
    target_entropy: f64,
    steps: u64,
}

impl std::fmt::Debug for SacCore {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SacCore")
            .field("config", &self.config)
            .field("alpha", &self.alpha())
            .field("steps", &self.steps)
            .finish()
    }
}

impl SacCore {
    /// Optimisers for a learner with `action_dim` actions. Errors on out-of-range
    /// settings.
    pub fn new(config: &SacConfig, action_dim: usize) -> Result<Self, BaselineError> {
        validate(config)?;
        let adam = || {
            Adam::new(
                config.adam_beta1 as f32,
                config.adam_beta2 as f32,
                config.adam_epsilon as f32,
            )
        };
        Ok(Self {
            config: *config,
            actor_opt: adam(),
            critic_opt: adam(),
            log_alpha: config.alpha.ln(),
            alpha_moments: (0.0, 0.0),
            target_entropy: config.target_entropy.unwrap_or(-(action_dim as f64)),
            steps: 0,
        })
    }

    /// The settings.
    pub fn config(&self) -> &SacConfig {
        &self.config
    }
    /// The current entropy weight α.
    pub fn alpha(&self) -> f64 {
        self.log_alpha.exp()
    }
    /// Gradient steps taken.
    pub fn steps(&self) -> u64 {
        self.steps
    }

    /// One SAC gradient step (§3.5), its batch cut into `weights.len()` shards that run in
    /// parallel (shard `s` holds the fraction `weights[s]` of the rows):
    /// 1. `critic_loss(s, actor, critic, target, α)` per shard → the gradient of
    ///    `Σ_s weights[s]·L_s` (the whole batch's mean loss) → one Adam step on the critic
    ///    (`actor` is an inference copy there: no gradient reaches it);
    /// 2. `actor_loss(s, actor, updated critic, α)` per shard likewise → one Adam step on
    ///    the actor (the critic is frozen: its copy tracks no parameter gradients);
    /// 3. (with `auto_alpha`) one Adam step on `log α`;
    /// 4. Polyak update of every target parameter.
    ///
    /// Each shard works on its own copies of the networks (same parameters, fresh autodiff
    /// leaves), so the shards' graphs are independent and their backward passes run on
    /// separate cores. The shards are fixed by the caller, not by the thread count, so a
    /// step is the same computation on any number of threads.
    pub fn update<A, C, FC, FA>(
        &mut self,
        actor: &mut A,
        critic: &mut C,
        target: &mut C,
        weights: &[f64],
        critic_loss_fn: FC,
        actor_loss_fn: FA,
    ) -> Result<StepStats, BaselineError>
    where
        A: Module + Sync,
        C: Module + Sync,
        FC: Fn(usize, &A, &C, &C, f64) -> Result<CriticLoss, BaselineError> + Sync,
        FA: Fn(usize, &A, &C, f64) -> Result<ActorLoss, BaselineError> + Sync,
    {
        self.update_with_pass(
            actor,
            critic,
            target,
            weights,
            |_, _| Ok(()),
            |s, a, c, t, alpha, _| critic_loss_fn(s, a, c, t, alpha),
            |s, a, c, alpha, _| actor_loss_fn(s, a, c, alpha),
        )
    }

    /// [`SacCore::update`] with an actor pass computed once per shard and shared by both
    /// losses: `pass(s, actor)` runs first, on the shard's autodiff copy of the actor that
    /// the actor loss later differentiates, so a method whose critic target and actor
    /// loss read the same actor outputs (SLAC: one GRU pass over the episodes) runs the
    /// actor once. The critic loss must use the pass's values without their graph. The
    /// actor's parameters do not change before the actor loss, so the values are those a
    /// separate pass would give.
    #[allow(clippy::too_many_arguments)]
    pub fn update_with_pass<A, C, P, FP, FC, FA>(
        &mut self,
        actor: &mut A,
        critic: &mut C,
        target: &mut C,
        weights: &[f64],
        pass_fn: FP,
        critic_loss_fn: FC,
        actor_loss_fn: FA,
    ) -> Result<StepStats, BaselineError>
    where
        A: Module + Sync,
        C: Module + Sync,
        P: Send + Sync,
        FP: Fn(usize, &A) -> Result<P, BaselineError> + Sync,
        FC: Fn(usize, &A, &C, &C, f64, &P) -> Result<CriticLoss, BaselineError> + Sync,
        FA: Fn(usize, &A, &C, f64, &P) -> Result<ActorLoss, BaselineError> + Sync,
    {
        let actors: Vec<A> = weights.iter().map(|_| actor.valid().train()).collect();
        let passes = in_parallel::<_, BaselineError>(weights.len(), |s| pass_fn(s, &actors[s]))?;
        let fresh = |m: &C| m.valid().train();
        self.update_from_parts(
            actor,
            critic,
            target,
            |actor, critic, target, alpha| {
                in_parallel::<_, BaselineError>(weights.len(), |s| {
                    // The critic loss never differentiates through the actor: an inference
                    // copy.
                    let (a, c) = (actor.valid(), fresh(critic));
                    let CriticLoss { loss, mean_q } =
                        critic_loss_fn(s, &a, &c, target, alpha, &passes[s])?;
                    let loss = loss * weights[s];
                    Ok(LossPart {
                        value: scalar(&loss),
                        grads: GradientsParams::from_grads(loss.backward(), &c),
                        stat: mean_q * weights[s],
                    })
                })
            },
            |_, critic, alpha| {
                in_parallel::<_, BaselineError>(weights.len(), |s| {
                    // The actor loss differentiates through the critic's input only: its
                    // parameters need no gradient.
                    let (a, c) = (&actors[s], fresh(critic).no_grad());
                    let ActorLoss { loss, log_prob } = actor_loss_fn(s, a, &c, alpha, &passes[s])?;
                    let loss = loss * weights[s];
                    Ok(LossPart {
                        value: scalar(&loss),
                        grads: GradientsParams::from_grads(loss.backward(), a),
                        stat: scalar(&log_prob.detach().mean()) * weights[s],
                    })
                })
            },
        )
    }

    /// One SAC gradient step (§3.5) from the losses' gradients, however they are computed
    /// (burn's autodiff in [`SacCore::update_with_pass`], the hand-written passes of
    /// [`crate::fused`]):
    /// 1. `critic_parts(actor, critic, target, α)`: each data-parallel shard's gradient of
    ///    its weighted critic loss, the loss, and its weighted mean online Q → one Adam
    ///    step on the critic with the parts' sum;
    /// 2. `actor_parts(actor, updated critic, α)`: likewise for the actor loss, with the
    ///    weighted mean `log π` of its samples → one Adam step on the actor;
    /// 3. (with `auto_alpha`) one Adam step on `log α`;
    /// 4. Polyak update of every target parameter.
    ///
    /// A loss that is not finite stops the step before its optimiser moves anything.
    pub fn update_from_parts<A, C, FC, FA>(
        &mut self,
        actor: &mut A,
        critic: &mut C,
        target: &mut C,
        critic_parts: FC,
        actor_parts: FA,
    ) -> Result<StepStats, BaselineError>
    where
        A: Module + Sync,
        C: Module + Sync,
        FC: FnOnce(&A, &C, &C, f64) -> Result<Vec<LossPart>, BaselineError>,
        FA: FnOnce(&A, &C, f64) -> Result<Vec<LossPart>, BaselineError>,
    {
        let alpha = self.alpha();
        let parts = critic_parts(actor, critic, target, alpha)?;
        let critic_value: f64 = parts.iter().map(|p| p.value).sum();
        let mean_q: f64 = parts.iter().map(|p| p.stat).sum();
        self.check("critic loss", critic_value)?;
        let grads = parts.into_iter().map(|p| p.grads).collect();
        *critic = self
            .critic_opt
            .step_sum(self.config.critic_lr, critic.clone(), grads);

        let parts = actor_parts(actor, critic, alpha)?;
        let actor_value: f64 = parts.iter().map(|p| p.value).sum();
        let mean_log_prob: f64 = parts.iter().map(|p| p.stat).sum();
        self.check("actor loss", actor_value)?;
        let grads = parts.into_iter().map(|p| p.grads).collect();
        // The actor's step and the target's blend are independent: run them side by side.
        let (policy_lr, tau) = (self.config.policy_lr, self.config.tau);
        let actor_opt = &mut self.actor_opt;
        let (critic_now, target_now): (&C, &C) = (critic, target);
        let (new_actor, new_target) = rayon::join(
            || actor_opt.step_sum(policy_lr, actor.clone(), grads),
            || polyak(target_now.clone(), critic_now, tau),
        );
        (*actor, *target) = (new_actor, new_target);
        Ok(self.finish(alpha, (critic_value, mean_q), (actor_value, mean_log_prob)))
    }

    /// [`SacCore::update_from_parts`] for the hand-written passes ([`crate::fused`]): the
    /// critic and the target are read into f32 copies once, Adam steps the critic's copy
    /// in place and the Polyak blend the target's, and the modules are written from the
    /// copies (the critic's beside the actor's loss, which reads the stepped copy). The
    /// networks and optimiser states it leaves are those of `update_from_parts` with the
    /// same gradients, bit for bit: the same Adam and blend arithmetic, without reading
    /// the modules again or building burn gradients for the critic.
    ///
    /// # Errors
    /// A loss that is not finite, as [`SacCore::update_from_parts`].
    pub fn update_on_copies<A, FC, FA>(
        &mut self,
        actor: &mut A,
        critic: &mut Critic,
        target: &mut Critic,
        critic_parts: FC,
        actor_parts: FA,
    ) -> Result<StepStats, BaselineError>
    where
        A: Module + Sync,
        FC: FnOnce(&FusedCritic, &FusedCritic, f64) -> Result<Vec<LossPart<Grads>>, BaselineError>,
        FA: FnOnce(&FusedCritic, f64) -> Result<Vec<LossPart<Grads>>, BaselineError> + Send,
    {
        let alpha = self.alpha();
        let (mut online, mut blended) =
            rayon::join(|| FusedCritic::new(critic), || FusedCritic::new(target));
        let parts = critic_parts(&online, &blended, alpha)?;
        let critic_value: f64 = parts.iter().map(|p| p.value).sum();
        let mean_q: f64 = parts.iter().map(|p| p.stat).sum();
        self.check("critic loss", critic_value)?;
        let grads = parts.into_iter().map(|p| p.grads).collect();
        (self.critic_opt).step_in_place(self.config.critic_lr, online.params_mut(), grads);

        // The critic module from its stepped copy, beside the actor's loss on that copy.
        let (new_critic, parts) =
            rayon::join(|| online.install(critic), || actor_parts(&online, alpha));
        *critic = new_critic;
        let parts = parts?;
        let actor_value: f64 = parts.iter().map(|p| p.value).sum();
        let mean_log_prob: f64 = parts.iter().map(|p| p.stat).sum();
        self.check("actor loss", actor_value)?;
        let device = critic.device();
        let grads = (parts.into_iter())
            .map(|p| p.grads.into_params(&device))
            .collect();
        let (policy_lr, tau) = (self.config.policy_lr, self.config.tau);
        let actor_opt = &mut self.actor_opt;
        let (new_actor, new_target) = rayon::join(
            || actor_opt.step_sum(policy_lr, actor.clone(), grads),
            || {
                blended.blend_toward(&online, tau);
                blended.install(target)
            },
        );
        (*actor, *target) = (new_actor, new_target);
        Ok(self.finish(alpha, (critic_value, mean_q), (actor_value, mean_log_prob)))
    }

    /// The end of a step: α's own step (with `auto_alpha`), the count, the statistics.
    fn finish(
        &mut self,
        alpha: f64,
        (critic_value, mean_q): (f64, f64),
        (actor_value, mean_log_prob): (f64, f64),
    ) -> StepStats {
        if self.config.auto_alpha {
            self.alpha_step(mean_log_prob);
        }
        self.steps += 1;
        StepStats {
            critic_loss: critic_value,
            actor_loss: actor_value,
            entropy: -mean_log_prob,
            mean_q,
            alpha,
        }
    }

    /// The optimisers' moments (for the parameters of `actor` and `critic`), `log α`
    /// with its moments, and the step count, as a checkpoint stores them.
    pub fn save<A: Module, C: Module>(&self, actor: &A, critic: &C) -> SavedCore {
        SavedCore {
            actor_opt: self.actor_opt.save(actor),
            critic_opt: self.critic_opt.save(critic),
            log_alpha: self.log_alpha,
            alpha_moments: self.alpha_moments,
            steps: self.steps,
        }
    }

    /// Restore [`SacCore::save`]'s state for the (restored) `actor` and `critic`.
    pub fn restore<A: Module, C: Module>(
        &mut self,
        actor: &A,
        critic: &C,
        saved: &SavedCore,
    ) -> Result<(), CheckpointError> {
        let (mut actor_opt, mut critic_opt) = (self.actor_opt.clone(), self.critic_opt.clone());
        actor_opt.restore(actor, &saved.actor_opt, "the actor's optimiser")?;
        critic_opt.restore(critic, &saved.critic_opt, "the critic's optimiser")?;
        (self.actor_opt, self.critic_opt) = (actor_opt, critic_opt);
        self.log_alpha = saved.log_alpha;
        self.alpha_moments = saved.alpha_moments;
        self.steps = saved.steps;
        Ok(())
    }

    /// One Adam step on `log α` with the loss `−log α · (mean log π + H̄)`.
    fn alpha_step(&mut self, mean_log_prob: f64) {
        let c = &self.config;
        let grad = -(mean_log_prob + self.target_entropy);
        let (m, v) = &mut self.alpha_moments;
        *m = c.adam_beta1 * *m + (1.0 - c.adam_beta1) * grad;
        *v = c.adam_beta2 * *v + (1.0 - c.adam_beta2) * grad * grad;
        let k = (self.steps + 1) as i32;
        let m_hat = *m / (1.0 - c.adam_beta1.powi(k));
        let v_hat = *v / (1.0 - c.adam_beta2.powi(k));
        self.log_alpha -= c.alpha_lr * m_hat / (v_hat.sqrt() + c.adam_epsilon);
    }

    fn check(&self, what: &'static str, value: f64) -> Result<(), BaselineError> {
        if value.is_finite() {
            Ok(())
        } else {
            Err(BaselineError::NonFinite {
                what,
                value,
                step: self.steps,
            })
        }
    }
}

fn validate(c: &SacConfig) -> Result<(), BaselineError> {
    let bad = |msg: String| Err(BaselineError::InvalidConfig(msg));
    let positive = |v: f64| v.is_finite() && v > 0.0;
    if !(positive(c.policy_lr) && positive(c.critic_lr) && positive(c.alpha_lr)) {
        return bad(format!(
            "learning rates must be finite and positive (policy_lr = {}, critic_lr = {}, alpha_lr = {})",
            c.policy_lr, c.critic_lr, c.alpha_lr
        ));
    }
    for (what, v) in [("adam_beta1", c.adam_beta1), ("adam_beta2", c.adam_beta2)] {
        if !(0.0..1.0).contains(&v) {
            return bad(format!("{what} must lie in [0, 1), got {v}"));
        }
    }
    if !positive(c.adam_epsilon) {
        return bad(format!(
            "adam_epsilon must be finite and positive (the reference uses 1e-8), got {}",
            c.adam_epsilon
        ));
    }
    if let Some(h) = c.target_entropy
        && !h.is_finite()
    {
        return bad(format!(
            "target_entropy must be a finite number (leave it out for −dim(A)), got {h}"
        ));
    }
    if !(c.tau > 0.0 && c.tau <= 1.0) {
        return bad(format!("tau must lie in (0, 1], got {}", c.tau));
    }
    if !(0.0..=1.0).contains(&c.gamma) {
        return bad(format!("gamma must lie in [0, 1], got {}", c.gamma));
    }
    if !positive(c.alpha) {
        return bad(format!(
            "alpha must be finite and positive, got {}",
            c.alpha
        ));
    }
    if !(c.log_std_min.is_finite() && c.log_std_max.is_finite())
        || c.log_std_min.partial_cmp(&c.log_std_max) != Some(std::cmp::Ordering::Less)
    {
        return bad(format!(
            "log_std_min ({}) and log_std_max ({}) must be finite, with log_std_min below",
            c.log_std_min, c.log_std_max
        ));
    }
    if c.num_belief_particles == 0 || c.hidden == 0 || c.eval_rollouts == 0 {
        return bad("num_belief_particles, hidden and eval_rollouts must be positive".into());
    }
    if c.eval_every_episodes == 0 {
        return bad(
            "eval_every_episodes must be positive (the reference evaluates every 20)".into(),
        );
    }
    if c.gradient_shards == 0 {
        return bad("gradient_shards must be positive (1 computes a step in one pass)".into());
    }
    Ok(())
}

/// Rows `range` (along the first axis) of `t`.
pub fn rows<const D: usize>(t: &Tensor<D>, range: &std::ops::Range<usize>) -> Tensor<D> {
    t.clone().narrow(0, range.start, range.len())
}

/// The first value of a tensor as f64.
pub fn scalar<const D: usize>(t: &Tensor<D>) -> f64 {
    p3o::nets::data::to_f64_vec(t.clone().detach())
        .first()
        .copied()
        .unwrap_or(f64::NAN)
}

/// The values of a tensor as f64, row-major.
pub fn values<const D: usize>(t: Tensor<D>) -> Vec<f64> {
    p3o::nets::data::to_f64_vec(t.detach())
}

/// A `[rows, cols]` f32 tensor on `device`.
pub fn tensor2(values: Vec<f32>, rows: usize, cols: usize, device: &Device) -> Tensor<2> {
    Tensor::from_data(TensorData::new(values, [rows, cols]), device)
}

/// A `[n]` f32 tensor on `device`.
pub fn tensor1(values: Vec<f32>, device: &Device) -> Tensor<1> {
    let n = values.len();
    Tensor::from_data(TensorData::new(values, [n]), device)
}

/// `rows × cols` standard normals from `rng`.
pub fn normals(rng: &mut Rng, rows: usize, cols: usize) -> Vec<f32> {
    (0..rows * cols)
        .map(|_| {
            let x: f64 = StandardNormal.sample(rng);
            x as f32
        })
        .collect()
}

/// The standard normals of one SAC gradient step: the next-state action `a'` of the critic
/// target and the actor-loss action `ã`, `rows × d_a` each, drawn in that order.
#[derive(Debug, Clone, PartialEq)]
pub struct StepNoise {
    /// Normals of `a' ~ π(·|next input)`.
    pub next: Vec<f32>,
    /// Normals of `ã ~ π(·|input)`.
    pub actor: Vec<f32>,
}

impl StepNoise {
    /// Draw the noise for the rows of `batch`.
    pub fn draw(batch: &crate::replay::Batch, action_dim: usize, rng: &mut Rng) -> Self {
        Self {
            next: normals(rng, batch.rows, action_dim),
            actor: normals(rng, batch.rows, action_dim),
        }
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use burn::module::ModuleMapper;

    #[test]
    fn soft_target_and_losses_on_numbers() {
        let d = Device::flex();
        let y = soft_target(
            tensor1(vec![1.0, -2.0], &d),
            tensor1(vec![0.0, 1.0], &d),
            tensor1(vec![3.0, 100.0], &d),
            tensor1(vec![-0.5, 7.0], &d),
            0.9,
            0.2,
        );
        // 1 + 0.9·(3 + 0.1) = 3.79; the done row keeps only its reward.
        let y = values(y);
        assert!((y[0] - 3.79).abs() < 1e-6 && (y[1] + 2.0).abs() < 1e-6);
        let q = tensor2(vec![3.0, 4.0, -2.0, 0.0], 2, 2, &d);
        let l = scalar(&critic_loss(q, tensor1(vec![3.79, -2.0], &d)));
        let want = 0.5 * (0.79f64.powi(2) + 0.21f64.powi(2) + 0.0 + 4.0) / 4.0;
        assert!((l - want).abs() < 1e-6);
        let a = scalar(&actor_loss(
            tensor1(vec![-1.0, 2.0], &d),
            tensor1(vec![0.5, -0.5], &d),
            0.2,
        ));
        assert!((a - ((-0.2 - 0.5) + (0.4 + 0.5)) / 2.0).abs() < 1e-6);
    }

    /// Every float parameter replaced by uniform values in (−0.3, 0.3).
    pub(crate) struct Randomise(pub(crate) Rng);
    impl ModuleMapper for Randomise {
        fn map_float<const D: usize>(&mut self, p: Param<Tensor<D>>) -> Param<Tensor<D>> {
            use rand::RngExt;
            let rng = &mut self.0;
            p.map(|t| {
                let (shape, device) = (t.dims(), t.device());
                let v: Vec<f32> = (0..shape.iter().product::<usize>())
                    .map(|_| rng.random_range(-0.3f32..0.3))
                    .collect();
                Tensor::from_data(TensorData::new(v, shape), &device)
            })
        }
    }

    #[test]
    fn frozen_critic_matches_the_critic() {
        let d = Device::flex();
        // DVRL's shape (encoder, two heads) and DualSMC's (state input, one head).
        for (encoder, heads) in [(Some(8), 2), (None, 1)] {
            let mut rng = envs::stream(11, &[]);
            let critic = Critic::new(&mut rng, 6, encoder, 2, 32, heads, &d)
                .map(&mut Randomise(envs::stream(12, &[])));
            let frozen = FrozenCritic::new(&critic);
            let n = 37;
            let mut rng = envs::stream(13, &[]);
            let mut draw = |k: usize| normals(&mut rng, 1, k);
            let (input, action, time) = (draw(n * 6), draw(n * 2), draw(n));
            let want = values(critic.forward(
                tensor2(input.clone(), n, 6, &d),
                tensor2(action.clone(), n, 2, &d),
                tensor2(time.clone(), n, 1, &d),
            ));
            let got = frozen.forward(&input, &action, &time);
            assert_eq!(got.len(), n * heads);
            for (g, w) in got.iter().zip(&want) {
                assert!((*g as f64 - w).abs() < 1e-5 * (1.0 + w.abs()), "{g} vs {w}");
            }
        }
    }

    /// The one-pass Polyak update gives the bits of the tensor expression
    /// `t·(1−τ) + s·τ` for every parameter, and keeps the target's parameter ids.
    #[test]
    fn polyak_equals_the_tensor_expression_bit_for_bit() {
        let d = Device::flex().autodiff();
        let mut rng = envs::stream(21, &[]);
        let online = Critic::new(&mut rng, 6, Some(8), 2, 32, 2, &d)
            .map(&mut Randomise(envs::stream(22, &[])));
        let target = online.clone().map(&mut Randomise(envs::stream(23, &[])));
        let tau = 0.005;
        let blended = polyak(target.clone(), &online, tau);
        let flat = p3o::nets::data::parameter_values::<Critic>;
        struct Expr<'a>(&'a HashMap<ParamId, Tensor<1>>, f64);
        let mut online_flat = HashMap::new();
        struct Ids<'a>(&'a mut HashMap<ParamId, Tensor<1>>);
        impl ModuleVisitor for Ids<'_> {
            fn visit_float<const D: usize>(&mut self, p: &Param<Tensor<D>>) {
                self.0.insert(p.id, p.val().flatten::<1>(0, D - 1));
            }
        }
        online.visit(&mut Ids(&mut online_flat));
        impl ModuleMapper for Expr<'_> {
            fn map_float<const D: usize>(&mut self, p: Param<Tensor<D>>) -> Param<Tensor<D>> {
                let s = self.0[&p.id].clone().reshape(p.val().shape());
                let tau = self.1;
                p.map(|t| t.detach() * (1.0 - tau) + s * tau)
            }
        }
        let want = target.clone().map(&mut Expr(&online_flat, tau));
        assert_eq!(flat(&blended), flat(&want));
        assert_ne!(flat(&blended), flat(&target));
        let ids = |c: &Critic| {
            let mut m = HashMap::new();
            c.visit(&mut Ids(&mut m));
            let mut k: Vec<_> = m.into_keys().collect();
            k.sort_by_key(|id| id.val());
            k
        };
        assert_eq!(ids(&blended), ids(&target));

        // A target built on its own (other parameter ids) blends position by position.
        let separate = Critic::new(&mut envs::stream(24, &[]), 6, Some(8), 2, 32, 2, &d)
            .map(&mut Randomise(envs::stream(25, &[])));
        assert_ne!(ids(&separate), ids(&online));
        let (keep, take) = ((1.0 - tau) as f32, tau as f32);
        let want: Vec<f64> = (flat(&separate).iter().zip(flat(&online)))
            .map(|(&t, s)| f64::from(t as f32 * keep + s as f32 * take))
            .collect();
        assert_eq!(flat(&polyak(separate.clone(), &online, tau)), want);

        // The hand-written step's copies: the blend in place and `install` give the
        // module's bits, and the target keeps its ids (of the separate one too).
        for target in [target, separate] {
            let mut copy = crate::fused::FusedCritic::new(&target);
            copy.blend_toward(&crate::fused::FusedCritic::new(&online), tau);
            let installed = copy.install(&target);
            assert_eq!(
                flat(&installed),
                flat(&polyak(target.clone(), &online, tau))
            );
            assert_eq!(ids(&installed), ids(&target));
        }
    }

    #[test]
    fn auto_alpha_moves_towards_the_target_entropy() {
        let config = SacConfig {
            auto_alpha: true,
            ..SacConfig::default()
        };
        let mut core = SacCore::new(&config, 1).unwrap();
        let a0 = core.alpha();
        // Entropy −5 below the target −1: α must grow; by about alpha_lr per step.
        core.alpha_step(5.0);
        assert!(core.alpha() > a0);
        assert!(((core.alpha() / a0).ln() - config.alpha_lr).abs() < 1e-6);
        core.steps += 1;
        // Entropy above target: α shrinks.
        let a1 = core.alpha();
        for _ in 0..10 {
            core.alpha_step(-3.0);
            core.steps += 1;
        }
        assert!(core.alpha() < a1);
    }

    #[test]
    fn invalid_settings_are_rejected() {
        for bad in [
            SacConfig {
                tau: 0.0,
                ..SacConfig::default()
            },
            SacConfig {
                gamma: 1.5,
                ..SacConfig::default()
            },
            SacConfig {
                alpha: f64::NAN,
                ..SacConfig::default()
            },
            SacConfig {
                log_std_min: 3.0,
                ..SacConfig::default()
            },
            SacConfig {
                critic_lr: 0.0,
                ..SacConfig::default()
            },
            SacConfig {
                gradient_shards: 0,
                ..SacConfig::default()
            },
        ] {
            assert!(matches!(
                SacCore::new(&bad, 1),
                Err(BaselineError::InvalidConfig(_))
            ));
        }
    }
}
