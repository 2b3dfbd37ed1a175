//! DVRL's gradient step by hand-written passes ([`p3o::nets::fused`]) instead of burn's
//! autodiff: the same losses (BASELINES.md §5.3), the same Adam and Polyak steps of the
//! [`SacCore`](crate::sac::SacCore), with none of autodiff's graph bookkeeping
//! (`DvrlConfig::gradients`, default [`Gradients::Fused`]). A step takes about 0.8 of
//! the autodiff step's time on this project's 2-vCPU machine, of which the matrix
//! products are about 0.7 (`examples/dvrl_matmul_bound.rs`).
//!
//! * [`FusedActor`]: the belief actor `DECODER(ENC_π(features))` with its squashed-Gaussian
//!   sample and log-density, forward and backward;
//! * [`FusedCritic`]: the critic's shared encoder and heads, forward, the parameters'
//!   gradients (critic loss) and the action's gradient (actor loss);
//! * [`critic_part`] and [`actor_part`]: one shard's weighted loss and its gradient.
//!
//! Values and gradients agree with the autodiff path to f32 rounding (tests in
//! `tests/networks.rs`), so the two paths are the same algorithm; a run's numbers differ
//! between them only as far as f32 rounding grows over training.

use crate::belief_actor::BeliefActor;
use crate::sac::{Critic, LossPart, head_input, squashed_entry};
use burn::prelude::*;
use p3o::nets::Activation;
use p3o::nets::fused::{GradDense, GradMlp, Grads};
use serde::{Deserialize, Serialize};

/// How DVRL's gradient step computes its gradients.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Gradients {
    /// Hand-written passes over the same weights ([`crate::fused`]); the default.
    #[default]
    Fused,
    /// burn's autodiff on the modules (`loss.backward()`).
    Autodiff,
}

/// The belief actor for hand-written training passes.
#[derive(Debug, Clone)]
pub struct FusedActor {
    encoder: GradDense,
    trunk: GradMlp,
    mean: GradDense,
    log_std: GradDense,
    log_std_min: f64,
    log_std_max: f64,
}

/// What [`FusedActor::sample`] keeps for the backward pass.
#[derive(Debug, Clone)]
pub struct ActorPass {
    encoded: Vec<f32>,
    trunk: Vec<Vec<f32>>,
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

impl FusedActor {
    /// The current weights of `actor`.
    pub fn new(actor: &BeliefActor) -> Self {
        let d = &actor.decoder;
        Self {
            encoder: GradDense::new(&actor.encoder),
            trunk: GradMlp::new(&d.trunk, Activation::Relu),
            mean: GradDense::new(&d.mean),
            log_std: GradDense::new(&d.log_std),
            log_std_min: d.log_std_min,
            log_std_max: d.log_std_max,
        }
    }

    fn half_range(&self) -> f64 {
        0.5 * (self.log_std_max - self.log_std_min)
    }

    /// Reparameterised samples for `n` rows of `features` and standard normals `eps`
    /// (`n × d_a`), as [`BeliefActor::sample`] computes them (elementwise in f64).
    pub fn sample(&self, features: &[f32], n: usize, eps: &[f32]) -> ActorPass {
        let encoded = self.encoder.forward(features, n, Activation::Identity);
        let trunk = self.trunk.forward(&encoded, n);
        let u = trunk.last().expect("the trunk has layers");
        let m = self.mean.forward(u, n, Activation::Identity);
        let rho = self.log_std.forward(u, n, Activation::Identity);
        let da = self.mean.d_output();
        assert_eq!(eps.len(), n * da, "FusedActor: noise length");
        let half = self.half_range();
        let len = n * da;
        let (mut tanh_rho, mut std, mut pre) = (
            Vec::with_capacity(len),
            Vec::with_capacity(len),
            Vec::with_capacity(len),
        );
        let mut action = Vec::with_capacity(len);
        let mut log_prob = vec![0.0; n];
        for i in 0..len {
            let t = (rho[i] as f64).tanh();
            let ls = (t + 1.0) * half + self.log_std_min;
            let (x, term) = squashed_entry(m[i] as f64, ls, eps[i] as f64);
            log_prob[i / da] += term;
            tanh_rho.push(t);
            std.push(ls.exp());
            pre.push(x);
            action.push(x.tanh() as f32);
        }
        ActorPass {
            encoded,
            trunk,
            tanh_rho,
            std,
            pre,
            action,
            log_prob,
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
        (g_action, g_log_prob): (&[f32], &[f64]),
        n: usize,
        grads: &mut Grads,
    ) {
        let da = self.mean.d_output();
        let half = self.half_range();
        let (mut g_m, mut g_rho) = (vec![0.0f32; n * da], vec![0.0f32; n * da]);
        for i in 0..n * da {
            let (x, gl) = (pass.pre[i], g_log_prob[i / da]);
            let a = x.tanh();
            // ∂ log π / ∂x = 2 − 4 sigmoid(−2x); ∂a/∂x = 1 − a².
            let sig = 1.0 / (1.0 + (2.0 * x).exp());
            let gx = g_action[i] as f64 * (1.0 - a * a) + gl * (2.0 - 4.0 * sig);
            // x = m + σ ε with σ = exp(log σ), and log π holds −log σ directly.
            let g_ls = gx * pass.std[i] * eps[i] as f64 - gl;
            let t = pass.tanh_rho[i];
            g_m[i] = gx as f32;
            g_rho[i] = (g_ls * half * (1.0 - t * t)) as f32;
        }
        let u = pass.trunk.last().expect("the trunk has layers");
        self.mean.param_grads(u, &g_m, n, grads);
        self.log_std.param_grads(u, &g_rho, n, grads);
        let mut g_u = self.mean.input_grad(&g_m, n);
        let g_u_rho = self.log_std.input_grad(&g_rho, n);
        g_u.iter_mut().zip(&g_u_rho).for_each(|(a, b)| *a += b);
        let g_enc = self
            .trunk
            .backward(&pass.encoded, &pass.trunk, g_u, n, Some(grads), true)
            .expect("the input gradient was asked for");
        self.encoder.param_grads(features, &g_enc, n, grads);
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

/// The rows `rows` of a row-major buffer of rows `width` wide, in that order.
fn gather_rows(v: &[f32], rows: &[usize], width: usize) -> Vec<f32> {
    let mut out = Vec::with_capacity(rows.len() * width);
    for &r in rows {
        out.extend_from_slice(&v[r * width..(r + 1) * width]);
    }
    out
}

/// One shard's rows of a DVRL batch as plain values.
#[derive(Debug, Clone, Copy)]
pub struct ShardRows<'a> {
    /// Rows.
    pub n: usize,
    /// Features of `(X, w)`, `n × width`.
    pub features: &'a [f32],
    /// Features of `(X', w')`.
    pub next_features: &'a [f32],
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

/// One shard's weighted critic loss `weight · ½ mean_{b,j}(Q_j − y)²` (§5.3) and its
/// gradient, `y` from the target critic and the actor's sample `a'` with normals
/// `eps_next`, as `dvrl_critic_loss`; the stat is the weighted mean online Q.
#[allow(clippy::too_many_arguments)]
pub fn critic_part(
    rows: &ShardRows<'_>,
    actor: &FusedActor,
    critic: &FusedCritic,
    target: &FusedCritic,
    eps_next: &[f32],
    (gamma, alpha): (f64, f64),
    weight: f64,
    device: &Device,
) -> LossPart {
    let n = rows.n;
    let next = actor.sample(rows.next_features, n, eps_next);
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
            (scale * diff) as f32
        })
        .collect();
    let mut grads = Grads::new();
    critic.param_grads(rows.features, &pass, &g_q, n, &mut grads);
    LossPart {
        grads: grads.into_params(device),
        value: value * scale,
        stat: sum_q * scale,
    }
}

/// One shard's weighted actor loss `weight · mean_b(α log π(ã) − min_j Q_j(ã))` (§5.3)
/// and its gradient, with normals `eps`, as `dvrl_actor_loss` (`next_belief`: the quirk
/// Q1, the actor reads the next belief); the stat is the weighted mean `log π`.
#[allow(clippy::too_many_arguments)]
pub fn actor_part(
    rows: &ShardRows<'_>,
    actor: &FusedActor,
    critic: &FusedCritic,
    eps: &[f32],
    alpha: f64,
    next_belief: bool,
    weight: f64,
    device: &Device,
) -> LossPart {
    let n = rows.n;
    let policy_input = if next_belief {
        rows.next_features
    } else {
        rows.features
    };
    let sample = actor.sample(policy_input, n, eps);
    let pass = critic.forward(rows.features, &sample.action, rows.time, n);
    let nh = critic.heads();
    let scale = weight / n as f64;
    let mut g_q = vec![0.0f32; n * nh];
    let (mut value, mut sum_log_prob) = (0.0, 0.0);
    for r in 0..n {
        let row = &pass.q[r * nh..(r + 1) * nh];
        let j = argmin(row);
        value += alpha * sample.log_prob[r] - row[j] as f64;
        sum_log_prob += sample.log_prob[r];
        g_q[r * nh + j] = -scale as f32;
    }
    let g_action = critic.action_grad(&pass, &g_q, n);
    let g_log_prob = vec![alpha * scale; n];
    let mut grads = Grads::new();
    actor.param_grads(
        policy_input,
        &sample,
        eps,
        (&g_action, &g_log_prob),
        n,
        &mut grads,
    );
    LossPart {
        grads: grads.into_params(device),
        value: value * scale,
        stat: sum_log_prob * scale,
    }
}
