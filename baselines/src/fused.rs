//! The gradient steps of DVRL, DualSMC and SLAC by hand-written passes
//! ([`p3o::nets::fused`]) instead of burn's autodiff: the same losses (BASELINES.md §5.3,
//! §6.2, §4.3–§4.4), the same Adam and Polyak steps of the [`SacCore`], with none of
//! autodiff's graph bookkeeping (`DvrlConfig::gradients`, `DsmcConfig::gradients` and
//! `SlacConfig::gradients`, default [`Gradients::Fused`]). On this project's 2-vCPU
//! machine a DVRL step takes about 0.8 of the autodiff step's time, of which the matrix
//! products are about 0.7 (`examples/dvrl_matmul_bound.rs`); a DualSMC step about 0.8
//! (3.1–3.4 ms against 4.0–4.6 on the Zen 5, `harness bench`); a SLAC step, whose GRU
//! autodiff records step by step, about 0.5 (`examples/gradient_paths.rs`).
//!
//! * [`FusedDecoder`]: the SAC decoder's heads and its squashed-Gaussian sample and
//!   log-density, forward and backward; the actors' common part;
//! * [`FusedActor`]: DVRL's and DualSMC's belief actor `DECODER(ENC_π(features))`;
//! * [`FusedRecurrentActor`]: SLAC's GRU actor over whole episodes, back-propagated
//!   through time;
//! * [`FusedCritic`]: the critic's optional shared encoder and heads, forward, the
//!   parameters' gradients (critic loss) and the action's gradient (actor loss); the step
//!   ([`fused_update`], [`SacCore::update_on_copies`]) moves the critic's and the target's
//!   copies in place (Adam, the Polyak blend) and writes the modules from them;
//! * [`soft_q_part`] and [`soft_policy_part`]: the SAC losses of one shard and their
//!   gradients; [`critic_part`] and [`actor_part`] are DVRL's and DualSMC's (whose
//!   critic reads drawn states, [`ShardRows`]); SLAC's are `slac::SlacShard::critic_part`
//!   and `actor_part`.
//!
//! Values and gradients agree with the autodiff path to f32 rounding (tests in
//! `tests/networks.rs`), so the two paths are the same algorithm; a run's numbers differ
//! between them only as far as f32 rounding grows over training.

use crate::belief_actor::BeliefActor;
use crate::error::BaselineError;
use crate::sac::{
    Critic, Decoder, LossPart, SacCore, StepStats, blend_f32, head_input, squashed_entry,
};
use crate::slac::RecurrentActor;
use burn::module::ParamId;
use burn::prelude::*;
use p3o::nets::Activation;
use p3o::nets::fused::{EncoderPass, GradDense, GradGruEncoder, GradMlp, Grads, ParamSlot};
use p3o::nets::optim::install;
use p3o::nets::train::in_parallel;

pub use p3o::nets::fused::Gradients;

/// The SAC decoder (§3.3: trunk, mean and log-std heads) and its squashed-Gaussian
/// sample, for hand-written training passes; the actors' common part.
#[derive(Debug, Clone)]
pub struct FusedDecoder {
    trunk: GradMlp,
    mean: GradDense,
    log_std: GradDense,
    log_std_min: f64,
    log_std_max: f64,
}

/// What [`FusedDecoder::heads`] keeps for the backward pass.
#[derive(Debug, Clone)]
pub struct HeadsPass {
    trunk: Vec<Vec<f32>>,
    /// Means `m`, `n × d_a`.
    pub mean: Vec<f32>,
    /// Pre-squash log-stds `ρ`, `n × d_a`.
    pub rho: Vec<f32>,
}

/// What [`FusedDecoder::sample`] keeps for the backward pass.
#[derive(Debug, Clone)]
pub struct SamplePass {
    /// `tanh ρ` of the log-std head.
    tanh_rho: Vec<f64>,
    /// `σ = exp(log σ)`.
    std: Vec<f64>,
    /// Pre-squash samples `x = m + σ ε`.
    pre: Vec<f64>,
    /// Actions `tanh x`, `n × d_a`.
    pub action: Vec<f32>,
    /// `log π(a)`, `n`.
    pub log_prob: Vec<f64>,
}

impl FusedDecoder {
    /// The current weights of `decoder`.
    pub fn new(decoder: &Decoder) -> Self {
        Self {
            trunk: GradMlp::new(&decoder.trunk, Activation::Relu),
            mean: GradDense::new(&decoder.mean),
            log_std: GradDense::new(&decoder.log_std),
            log_std_min: decoder.log_std_min,
            log_std_max: decoder.log_std_max,
        }
    }

    /// Action width `d_a`.
    pub fn d_action(&self) -> usize {
        self.mean.d_output()
    }

    fn half_range(&self) -> f64 {
        0.5 * (self.log_std_max - self.log_std_min)
    }

    /// The heads `(m, ρ)` of `n` rows of input `u`.
    pub fn heads(&self, u: &[f32], n: usize) -> HeadsPass {
        let trunk = self.trunk.forward(u, n);
        let last = trunk.last().expect("the trunk has layers");
        let mean = self.mean.forward(last, n, Activation::Identity);
        let rho = self.log_std.forward(last, n, Activation::Identity);
        HeadsPass { trunk, mean, rho }
    }

    /// Reparameterised samples from rows of heads `mean` and `rho` with standard normals
    /// `eps` (all `n × d_a`), as [`crate::sac::squashed_sample`] computes them
    /// (elementwise in f64).
    ///
    /// # Panics
    /// If the lengths differ.
    pub fn sample(&self, mean: &[f32], rho: &[f32], eps: &[f32]) -> SamplePass {
        let (da, len) = (self.d_action(), eps.len());
        assert!(
            mean.len() == len && rho.len() == len,
            "FusedDecoder: noise length"
        );
        let half = self.half_range();
        let (mut tanh_rho, mut std, mut pre) = (
            Vec::with_capacity(len),
            Vec::with_capacity(len),
            Vec::with_capacity(len),
        );
        let mut action = Vec::with_capacity(len);
        let mut log_prob = vec![0.0; len / da.max(1)];
        for i in 0..len {
            let t = (rho[i] as f64).tanh();
            let ls = (t + 1.0) * half + self.log_std_min;
            let (x, term) = squashed_entry(mean[i] as f64, ls, eps[i] as f64);
            log_prob[i / da] += term;
            tanh_rho.push(t);
            std.push(ls.exp());
            pre.push(x);
            action.push(x.tanh() as f32);
        }
        SamplePass {
            tanh_rho,
            std,
            pre,
            action,
            log_prob,
        }
    }

    /// The gradients `(∂m, ∂ρ)` of a loss with gradient `g_action` with respect to the
    /// sample's actions (`n × d_a`) and `g_log_prob` with respect to its log-densities
    /// (`n`); `eps` are the sample's normals.
    pub fn sample_grads(
        &self,
        sample: &SamplePass,
        eps: &[f32],
        (g_action, g_log_prob): (&[f32], &[f64]),
    ) -> (Vec<f32>, Vec<f32>) {
        let (da, len) = (self.d_action(), sample.pre.len());
        let half = self.half_range();
        let (mut g_m, mut g_rho) = (vec![0.0f32; len], vec![0.0f32; len]);
        for i in 0..len {
            let (x, gl) = (sample.pre[i], g_log_prob[i / da]);
            let a = x.tanh();
            // ∂ log π / ∂x = 2 − 4 sigmoid(−2x); ∂a/∂x = 1 − a².
            let sig = 1.0 / (1.0 + (2.0 * x).exp());
            let gx = g_action[i] as f64 * (1.0 - a * a) + gl * (2.0 - 4.0 * sig);
            // x = m + σ ε with σ = exp(log σ), and log π holds −log σ directly.
            let g_ls = gx * sample.std[i] * eps[i] as f64 - gl;
            let t = sample.tanh_rho[i];
            g_m[i] = gx as f32;
            g_rho[i] = (g_ls * half * (1.0 - t * t)) as f32;
        }
        (g_m, g_rho)
    }

    /// The backward pass of [`Self::heads`] on input `u` from the gradients of its heads:
    /// every parameter's gradient into `grads`, and the input gradient (`n × d_input`).
    pub fn backward(
        &self,
        u: &[f32],
        heads: &HeadsPass,
        (g_m, g_rho): (&[f32], &[f32]),
        n: usize,
        grads: &mut Grads,
    ) -> Vec<f32> {
        let last = heads.trunk.last().expect("the trunk has layers");
        self.mean.param_grads(last, g_m, n, grads);
        self.log_std.param_grads(last, g_rho, n, grads);
        let mut g_u = self.mean.input_grad(g_m, n);
        let g_u_rho = self.log_std.input_grad(g_rho, n);
        g_u.iter_mut().zip(&g_u_rho).for_each(|(a, b)| *a += b);
        self.trunk
            .backward(u, &heads.trunk, g_u, n, Some(grads), true)
            .expect("the input gradient was asked for")
    }
}

/// The belief actor for hand-written training passes.
#[derive(Debug, Clone)]
pub struct FusedActor {
    encoder: GradDense,
    decoder: FusedDecoder,
}

/// What [`FusedActor::sample`] keeps for the backward pass.
#[derive(Debug, Clone)]
pub struct ActorPass {
    encoded: Vec<f32>,
    heads: HeadsPass,
    /// The sample.
    pub sample: SamplePass,
}

impl FusedActor {
    /// The current weights of `actor`.
    pub fn new(actor: &BeliefActor) -> Self {
        Self {
            encoder: GradDense::new(&actor.encoder),
            decoder: FusedDecoder::new(&actor.decoder),
        }
    }

    /// Reparameterised samples for `n` rows of `features` and standard normals `eps`
    /// (`n × d_a`), as [`BeliefActor::sample`] computes them (elementwise in f64).
    pub fn sample(&self, features: &[f32], n: usize, eps: &[f32]) -> ActorPass {
        let encoded = self.encoder.forward(features, n, Activation::Identity);
        let heads = self.decoder.heads(&encoded, n);
        assert_eq!(
            eps.len(),
            n * self.decoder.d_action(),
            "FusedActor: noise length"
        );
        let sample = self.decoder.sample(&heads.mean, &heads.rho, eps);
        ActorPass {
            encoded,
            heads,
            sample,
        }
    }

    /// Every parameter's gradient, into `grads`, of a loss with gradient `g_action` with
    /// respect to the pass's actions (`n × d_a`) and `g_log_prob` with respect to its
    /// log-densities (`n`); `features` and `eps` are the pass's inputs.
    pub fn param_grads(
        &self,
        features: &[f32],
        pass: &ActorPass,
        eps: &[f32],
        g: (&[f32], &[f64]),
        n: usize,
        grads: &mut Grads,
    ) {
        let (g_m, g_rho) = self.decoder.sample_grads(&pass.sample, eps, g);
        let g_enc = self
            .decoder
            .backward(&pass.encoded, &pass.heads, (&g_m, &g_rho), n, grads);
        self.encoder.param_grads(features, &g_enc, n, grads);
    }
}

/// SLAC's recurrent actor (§4.1: GRU encoder and decoder) for hand-written training
/// passes over whole episodes, time-major (`row = k·B + b`).
#[derive(Debug, Clone)]
pub struct FusedRecurrentActor {
    encoder: GradGruEncoder,
    /// The decoder.
    pub decoder: FusedDecoder,
}

/// What [`FusedRecurrentActor::forward`] keeps for the backward pass.
#[derive(Debug, Clone)]
pub struct RecurrentPass {
    encoder: EncoderPass,
    /// The decoder's heads on every row.
    pub heads: HeadsPass,
}

impl FusedRecurrentActor {
    /// The current weights of `actor`.
    pub fn new(actor: &RecurrentActor) -> Self {
        Self {
            encoder: GradGruEncoder::new(&actor.encoder),
            decoder: FusedDecoder::new(&actor.decoder),
        }
    }

    /// `(m, ρ)` over `steps` observations of `batch` sequences (`steps · batch × d_z`,
    /// time-major; with their previous actions `steps · batch × d_a`, read by an encoder
    /// that reads them only, zeros if `None`) from the zero carry: row `k·B + b` has seen
    /// `z_0..z_k` of sequence `b`.
    pub fn forward(
        &self,
        obs: &[f32],
        prev_action: Option<&[f32]>,
        batch: usize,
        steps: usize,
    ) -> RecurrentPass {
        let encoder = self
            .encoder
            .forward_sequence(obs, prev_action, batch, steps);
        let heads = self.decoder.heads(&encoder.out, batch * steps);
        RecurrentPass { encoder, heads }
    }

    /// Every parameter's gradient, into `grads`, from the gradients of the heads on every
    /// row of `pass`, back-propagated through time.
    pub fn backward(&self, pass: &RecurrentPass, g: (&[f32], &[f32]), grads: &mut Grads) {
        let rows = pass.encoder.out.len() / self.encoder.output_dim().max(1);
        let g_e = self
            .decoder
            .backward(&pass.encoder.out, &pass.heads, g, rows, grads);
        self.encoder.backward(&pass.encoder, g_e, grads);
    }
}

/// The critic (shared encoder, `n_Q` heads) for hand-written training passes.
#[derive(Debug, Clone)]
pub struct FusedCritic {
    encoder: Option<GradDense>,
    heads: Vec<GradMlp>,
}

/// What [`FusedCritic::forward`] keeps for the backward pass.
#[derive(Debug, Clone)]
pub struct CriticPass {
    /// The heads' input `[enc(input), a, t/T]`, `n × d_head`.
    x: Vec<f32>,
    d_enc: usize,
    /// Every head's layer outputs.
    outs: Vec<Vec<Vec<f32>>>,
    /// `Q_j` of every row, `n × n_Q` row-major.
    pub q: Vec<f32>,
}

impl FusedCritic {
    /// The current weights of `critic` (the heads read out in parallel).
    pub fn new(critic: &Critic) -> Self {
        use rayon::prelude::*;
        Self {
            encoder: critic.encoder.as_ref().map(GradDense::new),
            heads: critic
                .heads
                .par_iter()
                .map(|h| GradMlp::new(h, Activation::Identity))
                .collect(),
        }
    }

    /// Number of heads `n_Q`.
    pub fn heads(&self) -> usize {
        self.heads.len()
    }

    /// Every parameter (the encoder's, then each head's), to change in place.
    pub fn params_mut(&mut self) -> Vec<ParamSlot<'_>> {
        let mut out = Vec::new();
        if let Some(e) = &mut self.encoder {
            e.params_mut(&mut out);
        }
        self.heads.iter_mut().for_each(|h| h.params_mut(&mut out));
        out
    }

    /// Every parameter, in the order of [`FusedCritic::params_mut`].
    pub fn params(&self) -> Vec<(ParamId, &[f32], Vec<usize>)> {
        let mut out = Vec::new();
        if let Some(e) = &self.encoder {
            e.params(&mut out);
        }
        self.heads.iter().for_each(|h| h.params(&mut out));
        out
    }

    /// `critic` (the module this copy was read from) with this copy's values.
    pub fn install(&self, critic: &Critic) -> Critic {
        let values = (self.params().into_iter())
            .map(|(id, v, shape)| (id, TensorData::new(v.to_vec(), shape)))
            .collect();
        install(critic.clone(), values)
    }

    /// The Polyak blend toward `online` (a copy of a critic of the same layout), in
    /// place: [`crate::sac::polyak`]'s arithmetic.
    ///
    /// # Panics
    /// If the layouts differ.
    pub fn blend_toward(&mut self, online: &FusedCritic, tau: f64) {
        use rayon::prelude::*;
        let (mine, theirs) = (self.params_mut(), online.params());
        assert_eq!(mine.len(), theirs.len(), "blend_toward: parameter counts");
        mine.into_par_iter()
            .zip(theirs)
            .for_each(|(t, (_, s, shape))| {
                assert_eq!(t.shape, shape, "blend_toward: shape of parameter {}", t.id);
                blend_f32(t.values, s, tau);
            });
    }

    /// All heads on `n` rows: `input` (`n × d_input`), `action` (`n × d_a`), `time`
    /// (`n`, `t/T`), as [`Critic::forward`].
    ///
    /// # Panics
    /// If the widths do not fit the critic's.
    pub fn forward(&self, input: &[f32], action: &[f32], time: &[f32], n: usize) -> CriticPass {
        let encoded = self
            .encoder
            .as_ref()
            .map(|e| e.forward(input, n, Activation::Identity));
        let enc = encoded.as_deref().unwrap_or(input);
        assert_eq!(time.len(), n, "FusedCritic: one time a row");
        let d_enc = enc.len() / n.max(1);
        let x = head_input(enc, action, time, self.heads[0].d_input(), "FusedCritic");
        let outs: Vec<Vec<Vec<f32>>> = self.heads.iter().map(|h| h.forward(&x, n)).collect();
        let nh = self.heads.len();
        let mut q = vec![0.0; n * nh];
        for (j, o) in outs.iter().enumerate() {
            let last = o.last().expect("a head has layers");
            (0..n).for_each(|r| q[r * nh + j] = last[r]);
        }
        CriticPass { x, d_enc, outs, q }
    }

    /// Column `j` of `g` (`n × n_Q`).
    fn head_grad(&self, g: &[f32], j: usize) -> Vec<f32> {
        g.iter()
            .skip(j)
            .step_by(self.heads.len())
            .copied()
            .collect()
    }

    /// Every parameter's gradient, into `grads`, of a loss with gradient `g_q`
    /// (`n × n_Q`) with respect to the pass's `Q` values; `input` is the pass's input.
    pub fn param_grads(
        &self,
        input: &[f32],
        pass: &CriticPass,
        g_q: &[f32],
        n: usize,
        grads: &mut Grads,
    ) {
        let want_input = self.encoder.is_some();
        let mut g_x: Option<Vec<f32>> = None;
        for (j, head) in self.heads.iter().enumerate() {
            let g = self.head_grad(g_q, j);
            let dx = head.backward(&pass.x, &pass.outs[j], g, n, Some(grads), want_input);
            if let Some(dx) = dx {
                match &mut g_x {
                    Some(sum) => sum.iter_mut().zip(&dx).for_each(|(a, b)| *a += b),
                    None => g_x = Some(dx),
                }
            }
        }
        if let (Some(encoder), Some(g_x)) = (&self.encoder, g_x) {
            let d_head = self.heads[0].d_input();
            let g_enc: Vec<f32> = g_x
                .chunks_exact(d_head)
                .flat_map(|row| row[..pass.d_enc].iter().copied())
                .collect();
            encoder.param_grads(input, &g_enc, n, grads);
        }
    }

    /// The gradient (`n × d_a`) with respect to the pass's actions of a loss with
    /// gradient `g_q` (`n × n_Q`) with respect to its `Q` values; no parameter gradient.
    /// Each head's backward pass runs on the rows where its gradient is not zero only
    /// (the actor loss reads `min_j Q_j`: each row's gradient reaches one head).
    pub fn action_grad(&self, pass: &CriticPass, g_q: &[f32], n: usize) -> Vec<f32> {
        let d_head = self.heads[0].d_input();
        let da = d_head - pass.d_enc - 1;
        let mut g_a = vec![0.0; n * da];
        let nh = self.heads.len();
        for (j, head) in self.heads.iter().enumerate() {
            let live: Vec<usize> = (0..n).filter(|&r| g_q[r * nh + j] != 0.0).collect();
            if live.is_empty() {
                continue;
            }
            let g: Vec<f32> = live.iter().map(|&r| g_q[r * nh + j]).collect();
            let dx = if live.len() == n {
                head.backward(&pass.x, &pass.outs[j], g, n, None, true)
            } else {
                let x = gather_rows(&pass.x, &live, d_head);
                let outs: Vec<Vec<f32>> = (pass.outs[j].iter())
                    .map(|o| gather_rows(o, &live, o.len() / n))
                    .collect();
                head.backward(&x, &outs, g, live.len(), None, true)
            }
            .expect("the input gradient was asked for");
            for (&r, row) in live.iter().zip(dx.chunks_exact(d_head)) {
                let cols = &row[pass.d_enc..pass.d_enc + da];
                g_a[r * da..(r + 1) * da]
                    .iter_mut()
                    .zip(cols)
                    .for_each(|(a, b)| *a += b);
            }
        }
        g_a
    }
}

/// One SAC step ([`SacCore::update_on_copies`]) whose `count` data-parallel shards'
/// loss parts come from hand-written passes on f32 copies of the networks, computed on
/// the shards' own cores: `critic_part(s, critic, target, α)` against the critic and the
/// target before the critic's step, then `actor_part(s, critic, α)` against the critic
/// after it.
///
/// # Errors
/// A loss that is not finite ([`SacCore::update_on_copies`]).
pub fn fused_update<A: burn::module::Module + Sync>(
    core: &mut SacCore,
    (actor, critic, target): (&mut A, &mut Critic, &mut Critic),
    count: usize,
    critic_part: impl Fn(usize, &FusedCritic, &FusedCritic, f64) -> LossPart<Grads> + Sync,
    actor_part: impl Fn(usize, &FusedCritic, f64) -> LossPart<Grads> + Sync + Send,
) -> Result<StepStats, BaselineError> {
    core.update_on_copies(
        actor,
        critic,
        target,
        |critic, target, alpha| in_parallel(count, |s| Ok(critic_part(s, critic, target, alpha))),
        |critic, alpha| in_parallel(count, |s| Ok(actor_part(s, critic, alpha))),
    )
}

/// The rows `rows` of a row-major buffer of rows `width` wide, in that order.
fn gather_rows(v: &[f32], rows: &[usize], width: usize) -> Vec<f32> {
    let mut out = Vec::with_capacity(rows.len() * width);
    for &r in rows {
        out.extend_from_slice(&v[r * width..(r + 1) * width]);
    }
    out
}

/// One shard's rows of a DVRL or DualSMC batch as plain values.
#[derive(Debug, Clone, Copy)]
pub struct ShardRows<'a> {
    /// Rows.
    pub n: usize,
    /// The critic's input at `(X, w)`, `n × width`: DVRL's belief features, DualSMC's
    /// `φ(s)` of a state drawn from the belief.
    pub features: &'a [f32],
    /// The target critic's input at `(X', w')`.
    pub next_features: &'a [f32],
    /// The policy's input at `(X, w)` (DVRL: `features` again).
    pub policy_features: &'a [f32],
    /// The policy's input at `(X', w')` (DVRL: `next_features` again).
    pub next_policy_features: &'a [f32],
    /// Stored actions, `n × d_a`.
    pub action: &'a [f32],
    /// `t/T`.
    pub time: &'a [f32],
    /// `(t+1)/T`.
    pub next_time: &'a [f32],
    /// Rewards.
    pub reward: &'a [f32],
    /// Done flags.
    pub done: &'a [f32],
}

/// Rows `range` of a row-major buffer of rows `width` wide.
pub fn row_slice<'a>(v: &'a [f32], range: &std::ops::Range<usize>, width: usize) -> &'a [f32] {
    &v[range.start * width..range.end * width]
}

/// The index of the smallest value of `row` (the first on ties).
fn argmin(row: &[f32]) -> usize {
    (1..row.len()).fold(0, |best, j| if row[j] < row[best] { j } else { best })
}

/// One shard's critic loss `½ mean_{b,j}(Q_j − y)²` (§3.5) times `weight · factor`, and
/// its gradient: `y` from the target critic at `rows.next_features` with the actor's
/// sample `next` there, `Q` of the critic at `rows.features`; the stat is `weight` times
/// the mean online Q. DVRL's loss has `factor` 1; SLAC's sums `T + 1` per-time means.
#[allow(clippy::too_many_arguments)]
pub fn soft_q_part(
    rows: &ShardRows<'_>,
    next: &SamplePass,
    critic: &FusedCritic,
    target: &FusedCritic,
    (gamma, alpha): (f64, f64),
    (weight, factor): (f64, f64),
) -> LossPart<Grads> {
    let n = rows.n;
    let q_next = target.forward(rows.next_features, &next.action, rows.next_time, n);
    let nh = critic.heads();
    let y: Vec<f64> = (0..n)
        .map(|r| {
            let qn = q_next.q[r * nh..(r + 1) * nh]
                .iter()
                .fold(f32::INFINITY, |a, &b| a.min(b)) as f64;
            let not_done = 1.0 - rows.done[r] as f64;
            rows.reward[r] as f64 + not_done * (qn - next.log_prob[r] * alpha) * gamma
        })
        .collect();
    let pass = critic.forward(rows.features, rows.action, rows.time, n);
    let scale = weight / (n * nh) as f64;
    let (mut value, mut sum_q) = (0.0, 0.0);
    let g_q: Vec<f32> = (0..n * nh)
        .map(|i| {
            let q = pass.q[i] as f64;
            let diff = q - y[i / nh];
            value += 0.5 * diff * diff;
            sum_q += q;
            (scale * factor * diff) as f32
        })
        .collect();
    let mut grads = Grads::new();
    critic.param_grads(rows.features, &pass, &g_q, n, &mut grads);
    LossPart {
        grads,
        value: value * scale * factor,
        stat: sum_q * scale,
    }
}

/// The policy loss `mean_b(α log π(ã) − min_j Q_j(input, ã))` (§3.5) of `n` rows of the
/// actor's `sample`, times `weight · factor`: its gradients with respect to the sample's
/// actions and log-densities, the loss, and `weight` times the mean `log π`.
pub fn soft_policy_part(
    critic: &FusedCritic,
    (input, time): (&[f32], &[f32]),
    sample: &SamplePass,
    alpha: f64,
    (weight, factor): (f64, f64),
) -> PolicyPart {
    let n = time.len();
    let pass = critic.forward(input, &sample.action, time, n);
    let nh = critic.heads();
    let scale = weight / n as f64;
    let mut g_q = vec![0.0f32; n * nh];
    let (mut value, mut sum_log_prob) = (0.0, 0.0);
    for r in 0..n {
        let row = &pass.q[r * nh..(r + 1) * nh];
        let j = argmin(row);
        value += alpha * sample.log_prob[r] - row[j] as f64;
        sum_log_prob += sample.log_prob[r];
        g_q[r * nh + j] = -(scale * factor) as f32;
    }
    PolicyPart {
        g_action: critic.action_grad(&pass, &g_q, n),
        g_log_prob: vec![alpha * scale * factor; n],
        value: value * scale * factor,
        stat: sum_log_prob * scale,
    }
}

/// What [`soft_policy_part`] returns.
#[derive(Debug, Clone)]
pub struct PolicyPart {
    /// The loss's gradient with respect to the sample's actions, `n × d_a`.
    pub g_action: Vec<f32>,
    /// Its gradient with respect to the sample's log-densities, `n`.
    pub g_log_prob: Vec<f64>,
    /// The weighted loss.
    pub value: f64,
    /// The weighted mean `log π`.
    pub stat: f64,
}

/// One shard's weighted critic loss `weight · ½ mean_{b,j}(Q_j − y)²` (§5.3, §6.2) and
/// its gradient, `y` from the target critic at `rows.next_features` and the actor's
/// sample `a'` at `rows.next_policy_features` with normals `eps_next`, as
/// `dvrl_critic_loss` and `dsmc_critic_loss`; the stat is the weighted mean online Q.
#[allow(clippy::too_many_arguments)]
pub fn critic_part(
    rows: &ShardRows<'_>,
    actor: &FusedActor,
    critic: &FusedCritic,
    target: &FusedCritic,
    eps_next: &[f32],
    gamma_alpha: (f64, f64),
    weight: f64,
) -> LossPart<Grads> {
    let next = actor.sample(rows.next_policy_features, rows.n, eps_next);
    soft_q_part(
        rows,
        &next.sample,
        critic,
        target,
        gamma_alpha,
        (weight, 1.0),
    )
}

/// One shard's weighted actor loss `weight · mean_b(α log π(ã) − min_j Q_j(ã))` (§5.3,
/// §6.2) and its gradient, `ã` sampled at `rows.policy_features` with normals `eps` and
/// the critic at `rows.features`, as `dvrl_actor_loss` and `dsmc_actor_loss`
/// (`next_belief`: DVRL's quirk Q1, the actor reads `rows.next_policy_features`); the
/// stat is the weighted mean `log π`.
#[allow(clippy::too_many_arguments)]
pub fn actor_part(
    rows: &ShardRows<'_>,
    actor: &FusedActor,
    critic: &FusedCritic,
    eps: &[f32],
    alpha: f64,
    next_belief: bool,
    weight: f64,
) -> LossPart<Grads> {
    let n = rows.n;
    let policy_input = if next_belief {
        rows.next_policy_features
    } else {
        rows.policy_features
    };
    let sample = actor.sample(policy_input, n, eps);
    let part = soft_policy_part(
        critic,
        (rows.features, rows.time),
        &sample.sample,
        alpha,
        (weight, 1.0),
    );
    let mut grads = Grads::new();
    actor.param_grads(
        policy_input,
        &sample,
        eps,
        (&part.g_action, &part.g_log_prob),
        n,
        &mut grads,
    );
    LossPart {
        grads,
        value: part.value,
        stat: part.stat,
    }
}
