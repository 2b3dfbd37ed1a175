//! The three P3O policies (P3O.md §8): [`RecurrentPolicy`] (GRU history encoder),
//! [`AttentionPolicy`] (attention belief-set encoder) and [`LinearPolicy`] (linear in the
//! belief mean). Each is a burn module with a free log-std `ρ`, implements
//! [`SmcPolicy`] for batched inference (call it on the `.valid()` copy), and computes its
//! training log-likelihood in tensors (see [`super::train`]). Training calls the recurrent
//! and attention policies in the SMC and the evaluation through their f32 snapshots
//! ([`FrozenRecurrentPolicy`], [`FrozenAttentionPolicy`], via [`super::Fit::snapshot`]).

use super::blocks::{
    AttentionEncoder, AttentionEncoderConfig, GruEncoder, GruEncoderConfig, Mlp, MlpConfig,
};
use super::data::{
    ActionTargets, BeliefPairs, NetError, Paths, guarded_means, tensor_like, to_f32_vec, to_f64_vec,
};
use super::frozen::{FrozenAttentionEncoder, FrozenGruEncoder, FrozenMlp};
use super::init::{NETS, dense, param};
use crate::policy::{InputKind, SmcPolicy};
use burn::module::Param;
use burn::nn::Linear;
use burn::prelude::*;
use envs::{Beliefs, Pomdp, Task};

/// Stream sub-tags of the policies' initialisation: `stream(seed, &[NETS, KIND])`.
const RECURRENT: u64 = 1;
const ATTENTION: u64 = 2;
const LINEAR: u64 = 3;

fn log_std_param(d_a: usize, init_std: f64, device: &Device) -> Param<Tensor<1>> {
    param(vec![init_std.ln() as f32; d_a], [d_a], device)
}

/// Default of the policies' `split_rows` field: never split. burn runs one call on one
/// core, and `SmcPolicy::forward` can evaluate a batch of at least `split_rows` rows as two
/// halves on two threads (`rayon::join`). Measured with the `nets_speed` example on the
/// project's 2-core machine shared with other jobs (load 4–7), recurrent policy at 256
/// rows: one call 4.9–10.2 ms, split 5.0–8.4 ms; at 128 rows 2.4–2.8 ms vs 2.3–4.0 ms —
/// no reliable gain there, so it is opt-in (set e.g. `policy.split_rows = 128` on a
/// machine with idle cores).
pub const NO_SPLIT: usize = usize::MAX;

/// The snapshots ([`FrozenRecurrentPolicy`], [`FrozenAttentionPolicy`]) split batches of
/// at least this many rows over two threads (or from the module's `split_rows`, if
/// smaller): without burn's per-call bookkeeping a half-batch call costs half as much, so
/// the SMC's 128–256 histories per step use both cores.
pub const SNAPSHOT_SPLIT_ROWS: usize = 128;

/// Run `f(first_row, rows, new_carries, means)` over `rows` rows, as two halves on two
/// threads when `rows ≥ split`. Every row's result depends only on its inputs and the
/// (deterministic) split, never on thread timing.
fn split_rows<F>(
    split: usize,
    rows: usize,
    cd: usize,
    da: usize,
    new_carries: &mut [f32],
    means: &mut [f64],
    f: &F,
) where
    F: Fn(usize, usize, &mut [f32], &mut [f64]) + Sync,
{
    if rows < split.max(2) {
        f(
            0,
            rows,
            &mut new_carries[..rows * cd],
            &mut means[..rows * da],
        );
        return;
    }
    let h = rows / 2;
    let (c0, c1) = new_carries[..rows * cd].split_at_mut(h * cd);
    let (m0, m1) = means[..rows * da].split_at_mut(h * da);
    rayon::join(|| f(0, h, c0, m0), || f(h, rows - h, c1, m1));
}

/// The inputs of a recurrent policy's rows (see [`SmcPolicy::forward`]).
#[derive(Clone, Copy)]
struct RecurrentInputs<'a> {
    carries: &'a [f32],
    observations: &'a [f64],
    prev_actions: &'a [f64],
}

/// A recurrent policy's [`SmcPolicy::forward`] through [`split_rows`]:
/// `f(rows, inputs, new_carries, means)` on each part's rows, `widths` = (carry, action,
/// observation) floats per row.
#[allow(clippy::too_many_arguments)]
fn recurrent_halves<F>(
    split: usize,
    (cd, da, dz): (usize, usize, usize),
    rows: usize,
    x: RecurrentInputs<'_>,
    new_carries: &mut [f32],
    means: &mut [f64],
    f: &F,
) where
    F: Fn(usize, RecurrentInputs<'_>, &mut [f32], &mut [f64]) + Sync,
{
    split_rows(split, rows, cd, da, new_carries, means, &|r0, n, nc, m| {
        let part = RecurrentInputs {
            carries: &x.carries[r0 * cd..(r0 + n) * cd],
            observations: &x.observations[r0 * dz..(r0 + n) * dz],
            // Only an encoder with the action input reads them: a caller may pass none.
            prev_actions: x.prev_actions.get(r0 * da..(r0 + n) * da).unwrap_or(&[]),
        };
        f(n, part, nc, m)
    });
}

fn copy_means(t: Tensor<2>, means: &mut [f64]) {
    let v = to_f64_vec(t);
    means.copy_from_slice(&v[..means.len()]);
}

/// A snapshot's f32 means into the caller's f64 buffer (as [`copy_means`] for tensors).
fn copy_f32_means(v: &[f32], means: &mut [f64]) {
    for (m, &x) in means.iter_mut().zip(v) {
        *m = f64::from(x);
    }
}

// ----- recurrent ---------------------------------------------------------------------------

/// Configuration of a [`RecurrentPolicy`]: GRU encoder, decoder MLP, log-std.
#[derive(Config, Debug)]
pub struct RecurrentPolicyConfig {
    /// The history encoder.
    pub encoder: GruEncoderConfig,
    /// Hidden widths of the decoder MLP (appendix Table 2).
    #[config(default = "vec![256, 256]")]
    pub decoder_hidden: Vec<usize>,
    /// Initial standard deviation `exp(ρ)`.
    #[config(default = 1.0)]
    pub init_std: f64,
    /// Whether actions are tanh-squashed.
    #[config(default = true)]
    pub squashed: bool,
    /// Seed of the initialisation.
    #[config(default = 0)]
    pub seed: u64,
}

impl RecurrentPolicyConfig {
    /// The paper's policy for `task` (reference encoder layout).
    pub fn for_task<P: Pomdp + ?Sized>(task: &P) -> Self {
        Self::new(GruEncoderConfig::new(task.obs_dim(), task.action_dim()))
            .with_squashed(task.squashed_actions())
    }

    /// Build, drawing all weights from `stream(seed, &[NETS, 1])` (encoder, then decoder).
    pub fn init(&self, device: &Device) -> RecurrentPolicy {
        let mut rng = envs::stream(self.seed, &[NETS, RECURRENT]);
        let encoder = self.encoder.init_with(&mut rng, device);
        let decoder = MlpConfig::new(
            encoder.output_dim(),
            self.decoder_hidden.clone(),
            self.encoder.d_action,
        )
        .init_with(&mut rng, device);
        RecurrentPolicy {
            encoder,
            decoder,
            log_std: log_std_param(self.encoder.d_action, self.init_std, device),
            squashed: self.squashed,
            split_rows: NO_SPLIT,
        }
    }
}

/// The recurrent policy: `(carry', e) = ENC(carry, z)`, `μ = DEC(e)`, free `ρ`.
#[derive(Module, Debug)]
pub struct RecurrentPolicy {
    /// The GRU history encoder.
    pub encoder: GruEncoder,
    /// The decoder MLP → `μ`.
    pub decoder: Mlp,
    /// The log-std `ρ` (`[d_a]`).
    pub log_std: Param<Tensor<1>>,
    /// Whether actions are tanh-squashed.
    #[module(skip)]
    pub squashed: bool,
    /// `SmcPolicy::forward` splits batches of at least this many rows over two threads
    /// ([`NO_SPLIT`] by default).
    #[module(skip)]
    pub split_rows: usize,
}

impl RecurrentPolicy {
    /// Action dimension.
    pub fn action_dim(&self) -> usize {
        self.log_std.val().dims()[0]
    }

    /// One step: observation `[B, d_z]` (previous action, if the encoder reads it) and
    /// carry → (new carry, pre-squash mean `[B, d_a]`).
    pub fn step(
        &self,
        obs: Tensor<2>,
        prev_action: Option<Tensor<2>>,
        carry: &[Tensor<2>],
    ) -> (Vec<Tensor<2>>, Tensor<2>) {
        let (carry, e) = self.encoder.step(obs, prev_action, carry);
        (carry, self.decoder.forward(e))
    }

    /// The pathwise means: the encoder run from the zero carry along each path's own
    /// observations `Z[0..T−1]` (previous actions `A[0..T−1]`); slot `k` of the result
    /// (`[B, T, d_a]`) is the mean of the action at slot `k + 1`.
    pub fn pathwise_means(&self, paths: &Paths) -> Tensor<3> {
        let like = self.log_std.val();
        let (b, t) = (paths.count, paths.steps());
        let z = paths.batch_major(&paths.observations, paths.obs_dim, 0, t);
        let z = tensor_like(&z, [b, t, paths.obs_dim], &like);
        let a_prev = paths.batch_major(&paths.actions, paths.action_dim, 0, t);
        let a_prev = tensor_like(&a_prev, [b, t, paths.action_dim], &like);
        let (e, _) = self.encoder.forward_sequence(z, Some(a_prev));
        self.decoder.forward(e)
    }

    /// Per step log-likelihoods `[B, T]`: slot `k` is `log π(A[k+1] | Z[0..k])`.
    pub fn pathwise_step_log_likelihoods(
        &self,
        paths: &Paths,
    ) -> Result<Tensor<2>, super::data::NetError> {
        let (b, t, da) = (paths.count, paths.steps(), paths.action_dim);
        let targets = paths.batch_major(&paths.actions, da, 1, t);
        let targets = ActionTargets::new(&targets, da, self.squashed)?;
        let mean = self.pathwise_means(paths).reshape([b * t, da]);
        Ok(targets.log_prob(mean, self.log_std.val()).reshape([b, t]))
    }

    /// The sequence log-likelihood of each path, `Σ_{k=0}^{T−1} log π(A[k+1] | Z[0..k])`
    /// (`[B]`, P3O.md §8.4 `pathwise_log_prob`).
    pub fn sequence_log_likelihood(
        &self,
        paths: &Paths,
    ) -> Result<Tensor<1>, super::data::NetError> {
        Ok(self
            .pathwise_step_log_likelihoods(paths)?
            .sum_dim(1)
            .squeeze_dim::<1>(1))
    }

    /// Batched inference on flat buffers (see [`SmcPolicy::forward`]), with optional
    /// previous actions (`rows × d_a`, needed if the encoder reads them).
    pub fn forward_rows(
        &self,
        rows: usize,
        carries: &[f32],
        observations: &[f64],
        prev_actions: Option<&[f64]>,
        new_carries: &mut [f32],
        means: &mut [f64],
    ) {
        if rows == 0 {
            return;
        }
        let like = self.log_std.val();
        let device = like.device();
        let cd = self.encoder.carry_dim();
        let d_z = self.encoder.d_obs;
        let carry = Tensor::<2>::from_data(
            TensorData::new(carries[..rows * cd].to_vec(), [rows, cd]),
            (&device, like.dtype()),
        );
        let mut parts = Vec::new();
        let mut start = 0;
        for h in self.encoder.hidden_sizes() {
            parts.push(carry.clone().narrow(1, start, h));
            start += h;
        }
        let obs = tensor_like(&observations[..rows * d_z], [rows, d_z], &like);
        let da = self.action_dim();
        let a_prev = prev_actions.map(|a| tensor_like(&a[..rows * da], [rows, da], &like));
        let (next, mean) = self.step(obs, a_prev, &parts);
        new_carries[..rows * cd].copy_from_slice(&to_f32_vec(Tensor::cat(next, 1)));
        copy_means(mean, means);
    }
}

impl SmcPolicy for RecurrentPolicy {
    fn input_kind(&self) -> InputKind {
        InputKind::Recurrent
    }
    fn action_dim(&self) -> usize {
        RecurrentPolicy::action_dim(self)
    }
    fn input_dim(&self) -> usize {
        self.encoder.d_obs
    }
    fn carry_dim(&self) -> usize {
        self.encoder.carry_dim()
    }
    fn squashed(&self) -> bool {
        self.squashed
    }
    fn log_std(&self) -> Vec<f64> {
        to_f64_vec(self.log_std.val())
    }
    /// An encoder without the action input (the `Reference` layout's own) ignores
    /// `prev_actions`; one with it (the `Appendix` layout's, or `uses_action`) feeds them
    /// to the encoder with the observations.
    fn forward(
        &self,
        rows: usize,
        carries: &[f32],
        observations: &[f64],
        prev_actions: &[f64],
        _beliefs: Option<&Beliefs>,
        new_carries: &mut [f32],
        means: &mut [f64],
    ) {
        let reads_actions = self.encoder.reads_actions();
        let widths = (
            self.encoder.carry_dim(),
            RecurrentPolicy::action_dim(self),
            self.encoder.d_obs,
        );
        let inputs = RecurrentInputs {
            carries,
            observations,
            prev_actions,
        };
        recurrent_halves(
            self.split_rows,
            widths,
            rows,
            inputs,
            new_carries,
            means,
            &|n, x, nc, m| {
                let prev = reads_actions.then_some(x.prev_actions);
                self.forward_rows(n, x.carries, x.observations, prev, nc, m)
            },
        );
    }
}

/// An inference snapshot of a [`RecurrentPolicy`]: its encoder and decoder as f32 data
/// ([`FrozenGruEncoder`], [`FrozenMlp`]), evaluated without burn. The nested SMC, the
/// backward sampling's replays and the evaluation call the policy with fixed parameters
/// over hundreds of rows per step; there burn's per-operation allocations and passes cost
/// more than the products. The means and carries agree with the module's
/// [`SmcPolicy::forward`] to f32 rounding (tested); the snapshot does not follow later
/// changes to the module.
#[derive(Debug, Clone)]
pub struct FrozenRecurrentPolicy {
    encoder: FrozenGruEncoder,
    decoder: FrozenMlp,
    log_std: Vec<f64>,
    squashed: bool,
    split_rows: usize,
}

impl FrozenRecurrentPolicy {
    /// The current parameters of `policy` (on any device).
    pub fn new(policy: &RecurrentPolicy) -> Self {
        Self {
            encoder: FrozenGruEncoder::new(&policy.encoder),
            decoder: FrozenMlp::new(&policy.decoder),
            log_std: to_f64_vec(policy.log_std.val()),
            squashed: policy.squashed,
            split_rows: policy.split_rows.min(SNAPSHOT_SPLIT_ROWS),
        }
    }

    /// [`SmcPolicy::forward`] on `rows` rows of flat buffers.
    fn forward_rows(
        &self,
        rows: usize,
        carries: &[f32],
        observations: &[f64],
        prev_actions: &[f64],
        new_carries: &mut [f32],
        means: &mut [f64],
    ) {
        if rows == 0 {
            return;
        }
        let sizes = self.encoder.hidden_sizes();
        let cd: usize = sizes.iter().sum();
        let da = self.log_std.len();
        // The carry rows hold the layers' states side by side; the encoder takes one
        // `rows × H_l` matrix per layer.
        let mut carry: Vec<Vec<f32>> = sizes
            .iter()
            .map(|&h| Vec::with_capacity(rows * h))
            .collect();
        for row in carries[..rows * cd].chunks_exact(cd) {
            let mut start = 0;
            for (c, &h) in carry.iter_mut().zip(&sizes) {
                c.extend_from_slice(&row[start..start + h]);
                start += h;
            }
        }
        let f32s = |v: &[f64]| v.iter().map(|&x| x as f32).collect::<Vec<f32>>();
        let obs = f32s(&observations[..rows * self.encoder.d_obs()]);
        let actions = self
            .encoder
            .reads_actions()
            .then(|| f32s(&prev_actions[..rows * da]));
        let (next, e) = self.encoder.step(&obs, actions.as_deref(), &carry, rows);
        for (r, row) in new_carries[..rows * cd].chunks_exact_mut(cd).enumerate() {
            let mut start = 0;
            for (c, &h) in next.iter().zip(&sizes) {
                row[start..start + h].copy_from_slice(&c[r * h..(r + 1) * h]);
                start += h;
            }
        }
        copy_f32_means(&self.decoder.forward(&e, rows), &mut means[..rows * da]);
    }
}

impl SmcPolicy for FrozenRecurrentPolicy {
    fn input_kind(&self) -> InputKind {
        InputKind::Recurrent
    }
    fn action_dim(&self) -> usize {
        self.log_std.len()
    }
    fn input_dim(&self) -> usize {
        self.encoder.d_obs()
    }
    fn carry_dim(&self) -> usize {
        self.encoder.hidden_sizes().iter().sum()
    }
    fn squashed(&self) -> bool {
        self.squashed
    }
    fn log_std(&self) -> Vec<f64> {
        self.log_std.clone()
    }
    fn forward(
        &self,
        rows: usize,
        carries: &[f32],
        observations: &[f64],
        prev_actions: &[f64],
        _beliefs: Option<&Beliefs>,
        new_carries: &mut [f32],
        means: &mut [f64],
    ) {
        let widths = (self.carry_dim(), self.action_dim(), self.encoder.d_obs());
        let inputs = RecurrentInputs {
            carries,
            observations,
            prev_actions,
        };
        recurrent_halves(
            self.split_rows,
            widths,
            rows,
            inputs,
            new_carries,
            means,
            &|n, x, nc, m| self.forward_rows(n, x.carries, x.observations, x.prev_actions, nc, m),
        );
    }
}

// ----- attention ---------------------------------------------------------------------------

/// Configuration of an [`AttentionPolicy`]: attention encoder, decoder MLP, log-std.
#[derive(Config, Debug)]
pub struct AttentionPolicyConfig {
    /// The belief-set encoder (`d_feature` = the task's feature dimension).
    pub encoder: AttentionEncoderConfig,
    /// Hidden widths of the decoder MLP.
    #[config(default = "vec![256, 256]")]
    pub decoder_hidden: Vec<usize>,
    /// Action dimension.
    pub action_dim: usize,
    /// Initial standard deviation `exp(ρ)`.
    #[config(default = 1.0)]
    pub init_std: f64,
    /// Whether actions are tanh-squashed.
    #[config(default = true)]
    pub squashed: bool,
    /// Seed of the initialisation.
    #[config(default = 0)]
    pub seed: u64,
}

impl AttentionPolicyConfig {
    /// The paper's attention policy for `task` (8 heads).
    pub fn for_task<P: Pomdp + ?Sized>(task: &P) -> Self {
        Self::new(
            AttentionEncoderConfig::new(task.feature_dim()),
            task.action_dim(),
        )
        .with_squashed(task.squashed_actions())
    }

    /// Build for `task` (whose feature map is applied to the particles), drawing all
    /// weights from `stream(seed, &[NETS, 2])`.
    ///
    /// # Panics
    /// If the task's feature dimension differs from `encoder.d_feature`.
    pub fn init(&self, task: &Task, device: &Device) -> AttentionPolicy {
        assert_eq!(
            task.feature_dim(),
            self.encoder.d_feature,
            "feature dimension of the task"
        );
        let mut rng = envs::stream(self.seed, &[NETS, ATTENTION]);
        let encoder = self.encoder.init_with(&mut rng, device);
        let decoder = MlpConfig::new(
            encoder.output_dim(),
            self.decoder_hidden.clone(),
            self.action_dim,
        )
        .init_with(&mut rng, device);
        AttentionPolicy {
            encoder,
            decoder,
            log_std: log_std_param(self.action_dim, self.init_std, device),
            squashed: self.squashed,
            split_rows: NO_SPLIT,
            task: task.clone(),
        }
    }
}

/// The attention belief policy: `μ = DEC(ENC(φ(particles), weights))`, free `ρ`.
#[derive(Module, Debug)]
pub struct AttentionPolicy {
    /// The belief-set encoder.
    pub encoder: AttentionEncoder,
    /// The decoder MLP → `μ`.
    pub decoder: Mlp,
    /// The log-std `ρ` (`[d_a]`).
    pub log_std: Param<Tensor<1>>,
    /// Whether actions are tanh-squashed.
    #[module(skip)]
    pub squashed: bool,
    /// `SmcPolicy::forward` splits batches of at least this many rows over two threads
    /// ([`NO_SPLIT`] by default).
    #[module(skip)]
    pub split_rows: usize,
    /// The task whose feature map φ is applied to the particles.
    #[module(skip)]
    pub task: Task,
}

impl AttentionPolicy {
    /// State dimension of the beliefs it reads (its task's).
    pub fn belief_state_dim(&self) -> usize {
        self.task.state_dim()
    }

    /// Pre-squash means `[count, d_a]` for `count` beliefs given as particles
    /// (`count × M × d_s`) and weights (`count × M`).
    pub fn means(&self, particles: &[f64], weights: &[f64], m: usize) -> Tensor<2> {
        let like = self.log_std.val();
        let (d_s, d_f) = (self.task.state_dim(), self.task.feature_dim());
        let count = weights.len() / m.max(1);
        let mut feats = vec![0.0; count * m * d_f];
        for (s, f) in particles.chunks_exact(d_s).zip(feats.chunks_exact_mut(d_f)) {
            self.task.features(s, f);
        }
        let feats = tensor_like(&feats, [count, m, d_f], &like);
        let w = tensor_like(weights, [count, m], &like);
        self.decoder.forward(self.encoder.forward(feats, w))
    }
}

/// A belief policy's [`SmcPolicy::forward`] through [`split_rows`]:
/// `f(particles, normalised weights, M, means)` on each part's beliefs.
///
/// # Panics
/// If `beliefs` is `None` or holds fewer than `rows` beliefs.
fn belief_halves<F>(
    split: usize,
    rows: usize,
    da: usize,
    beliefs: Option<&Beliefs>,
    means: &mut [f64],
    f: &F,
) where
    F: Fn(&[f64], &[f64], usize, &mut [f64]) + Sync,
{
    if rows == 0 {
        return;
    }
    let beliefs = beliefs.expect("a belief policy needs beliefs");
    assert!(beliefs.count() >= rows, "fewer beliefs than rows");
    let (m, d) = (beliefs.particles_per_belief(), beliefs.dim());
    let w = normalised_weights(beliefs);
    split_rows(split, rows, 0, da, &mut [], means, &|r0, n, _, out| {
        let p = &beliefs.particles()[r0 * m * d..(r0 + n) * m * d];
        f(p, &w[r0 * m..(r0 + n) * m], m, out)
    });
}

/// Normalised weights of every belief, `count × M`.
fn normalised_weights(beliefs: &Beliefs) -> Vec<f64> {
    let m = beliefs.particles_per_belief();
    let mut w = vec![0.0; beliefs.count() * m];
    for (b, out) in beliefs.iter().zip(w.chunks_exact_mut(m)) {
        b.weights(out);
    }
    w
}

/// The shared pieces of the two belief policies: the per-pair log-likelihood and the
/// batched [`SmcPolicy`] inference (both only need `means`, `log_std`, `squashed` and
/// `split_rows`).
macro_rules! belief_policy_impls {
    ($policy:ty) => {
        impl $policy {
            /// `log π(a | belief)` for each pair (`[count]`).
            pub fn log_likelihood(
                &self,
                pairs: &BeliefPairs,
            ) -> Result<Tensor<1>, super::data::NetError> {
                // The policy reads beliefs of its own state dimension (`means` cuts the
                // particle buffer by it).
                super::data::check(
                    "belief state dimension",
                    self.belief_state_dim(),
                    pairs.state_dim,
                )?;
                let targets = ActionTargets::new(&pairs.actions, pairs.action_dim, self.squashed)?;
                let mean = self.means(&pairs.particles, &pairs.weights, pairs.particles_per_belief);
                Ok(targets.log_prob(mean, self.log_std.val()))
            }
        }

        impl SmcPolicy for $policy {
            fn input_kind(&self) -> InputKind {
                InputKind::Belief
            }
            fn action_dim(&self) -> usize {
                self.log_std.val().dims()[0]
            }
            fn input_dim(&self) -> usize {
                self.belief_state_dim()
            }
            fn carry_dim(&self) -> usize {
                0
            }
            fn squashed(&self) -> bool {
                self.squashed
            }
            fn log_std(&self) -> Vec<f64> {
                to_f64_vec(self.log_std.val())
            }
            /// # Panics
            /// If `beliefs` is `None` or holds fewer than `rows` beliefs.
            fn forward(
                &self,
                rows: usize,
                _carries: &[f32],
                _observations: &[f64],
                _prev_actions: &[f64],
                beliefs: Option<&Beliefs>,
                _new_carries: &mut [f32],
                means: &mut [f64],
            ) {
                let da = self.log_std.val().dims()[0];
                belief_halves(
                    self.split_rows,
                    rows,
                    da,
                    beliefs,
                    means,
                    &|p, w, m, out| copy_means(self.means(p, w, m), out),
                );
            }
        }
    };
}

belief_policy_impls!(AttentionPolicy);

/// An inference snapshot of an [`AttentionPolicy`]: its encoder and decoder as f32 data
/// ([`FrozenAttentionEncoder`], [`FrozenMlp`]), for the nested SMC and the evaluation, which
/// call the policy with fixed parameters on hundreds of beliefs per step. The means agree
/// with the module's [`SmcPolicy::forward`] to f32 rounding (tested); the snapshot does
/// not follow later changes to the module.
#[derive(Debug, Clone)]
pub struct FrozenAttentionPolicy {
    encoder: FrozenAttentionEncoder,
    decoder: FrozenMlp,
    log_std: Vec<f64>,
    squashed: bool,
    split_rows: usize,
    task: Task,
}

impl FrozenAttentionPolicy {
    /// The current parameters of `policy` (on any device).
    pub fn new(policy: &AttentionPolicy) -> Self {
        Self {
            encoder: FrozenAttentionEncoder::new(&policy.encoder),
            decoder: FrozenMlp::new(&policy.decoder),
            log_std: to_f64_vec(policy.log_std.val()),
            squashed: policy.squashed,
            split_rows: policy.split_rows.min(SNAPSHOT_SPLIT_ROWS),
            task: policy.task.clone(),
        }
    }

    /// Pre-squash means (`count × d_a`) of `count` beliefs given as particles
    /// (`count × M × d_s`) and normalised weights (`count × M`), as
    /// [`AttentionPolicy::means`].
    fn means(&self, particles: &[f64], weights: &[f64], m: usize) -> Vec<f32> {
        let (d_s, d_f) = (self.task.state_dim(), self.task.feature_dim());
        let count = weights.len() / m.max(1);
        let mut phi = [0.0; envs::pomdp::MAX_DIM];
        let mut features = Vec::with_capacity(count * m * d_f);
        for s in particles.chunks_exact(d_s) {
            self.task.features(s, &mut phi[..d_f]);
            features.extend(phi[..d_f].iter().map(|&v| v as f32));
        }
        let w: Vec<f32> = weights.iter().map(|&v| v as f32).collect();
        let e = self.encoder.forward(&features, &w, count, m);
        self.decoder.forward(&e, count)
    }
}

impl SmcPolicy for FrozenAttentionPolicy {
    fn input_kind(&self) -> InputKind {
        InputKind::Belief
    }
    fn action_dim(&self) -> usize {
        self.log_std.len()
    }
    fn input_dim(&self) -> usize {
        self.task.state_dim()
    }
    fn carry_dim(&self) -> usize {
        0
    }
    fn squashed(&self) -> bool {
        self.squashed
    }
    fn log_std(&self) -> Vec<f64> {
        self.log_std.clone()
    }
    /// # Panics
    /// If `beliefs` is `None` or holds fewer than `rows` beliefs.
    fn forward(
        &self,
        rows: usize,
        _carries: &[f32],
        _observations: &[f64],
        _prev_actions: &[f64],
        beliefs: Option<&Beliefs>,
        _new_carries: &mut [f32],
        means: &mut [f64],
    ) {
        belief_halves(
            self.split_rows,
            rows,
            self.log_std.len(),
            beliefs,
            means,
            &|p, w, m, out| copy_f32_means(&self.means(p, w, m), out),
        );
    }
}

// ----- linear ------------------------------------------------------------------------------

/// Configuration of a [`LinearPolicy`] (P3O.md §8.6).
#[derive(Config, Debug)]
pub struct LinearPolicyConfig {
    /// State dimension `d_s`.
    pub state_dim: usize,
    /// Action dimension `d_a`.
    pub action_dim: usize,
    /// Initial standard deviation `exp(ρ)`.
    #[config(default = 1.0)]
    pub init_std: f64,
    /// Whether actions are tanh-squashed (the reference linear policy is not).
    #[config(default = false)]
    pub squashed: bool,
    /// Start from `W = 0, b = 0` instead of a LeCun-normal `W`.
    #[config(default = false)]
    pub zero_init: bool,
    /// Seed of the initialisation.
    #[config(default = 0)]
    pub seed: u64,
}

impl LinearPolicyConfig {
    /// Build, drawing `W` from `stream(seed, &[NETS, 3])` (or zero, see `zero_init`).
    pub fn init(&self, device: &Device) -> LinearPolicy {
        let mut rng = envs::stream(self.seed, &[NETS, LINEAR]);
        let linear = if self.zero_init {
            super::init::linear_from(
                vec![0.0; self.state_dim * self.action_dim],
                self.state_dim,
                self.action_dim,
                true,
                device,
            )
        } else {
            dense(&mut rng, self.state_dim, self.action_dim, true, device)
        };
        LinearPolicy {
            linear,
            log_std: log_std_param(self.action_dim, self.init_std, device),
            squashed: self.squashed,
            split_rows: NO_SPLIT,
        }
    }
}

/// The linear belief policy: `μ = W x̄ + b` on the guarded weighted belief mean `x̄` (raw
/// state, no feature map), free `ρ`, unsquashed by default.
#[derive(Module, Debug)]
pub struct LinearPolicy {
    /// `W`, `b` (`Linear(d_s, d_a)`).
    pub linear: Linear,
    /// The log-std `ρ` (`[d_a]`).
    pub log_std: Param<Tensor<1>>,
    /// Whether actions are tanh-squashed.
    #[module(skip)]
    pub squashed: bool,
    /// `SmcPolicy::forward` splits batches of at least this many rows over two threads
    /// ([`NO_SPLIT`] by default).
    #[module(skip)]
    pub split_rows: usize,
}

impl LinearPolicy {
    /// State dimension of the beliefs it reads.
    pub fn belief_state_dim(&self) -> usize {
        self.linear.weight.val().dims()[0]
    }

    /// Pre-squash means `[count, d_a]` for beliefs given as particles and weights.
    pub fn means(&self, particles: &[f64], weights: &[f64], m: usize) -> Tensor<2> {
        let d = self.linear.weight.val().dims()[0];
        let xbar = guarded_means(particles, weights, m, d);
        let count = xbar.len() / d;
        self.linear
            .forward(tensor_like(&xbar, [count, d], &self.log_std.val()))
    }

    /// The exact maximiser of the pairs' mean log-likelihood, the loss the Adam steps of
    /// §9.2 decrease (an option beyond the reference). The mean is linear in the belief
    /// mean, so `(W, b)` is the least-squares fit of the pre-squash actions (`artanh` of
    /// the clipped action when squashed, whose log-det does not depend on the parameters)
    /// on `[x̄, 1]`, the minimum-norm one when the belief means are collinear; with
    /// `fit_log_std`, `σ_d² = ` the mean squared residual of component `d` (at least
    /// [`MIN_FITTED_VARIANCE`]), else `ρ` is kept. Parameter ids (and so any optimiser
    /// state) are kept.
    ///
    /// # Errors
    /// Shape errors of the pairs; [`NetError::Empty`] without pairs.
    pub fn least_squares(
        &self,
        pairs: &BeliefPairs,
        fit_log_std: bool,
    ) -> Result<LinearPolicy, NetError> {
        use nalgebra::DMatrix;
        let (d, da, n) = (self.belief_state_dim(), pairs.action_dim, pairs.count);
        super::data::check("belief state dimension", d, pairs.state_dim)?;
        super::data::check("action dimension", self.log_std.val().dims()[0], da)?;
        if n == 0 {
            return Err(NetError::Empty("training pairs"));
        }
        let xbar = guarded_means(
            &pairs.particles,
            &pairs.weights,
            pairs.particles_per_belief,
            d,
        );
        let design = DMatrix::from_fn(n, d + 1, |r, c| if c < d { xbar[r * d + c] } else { 1.0 });
        let targets = DMatrix::from_fn(n, da, |r, c| {
            crate::head::pre_image(pairs.actions[r * da + c], self.squashed)
        });
        let gram = design.transpose() * &design;
        let moments = design.transpose() * &targets;
        let svd = gram.svd(true, true);
        let tol = 1e-12 * svd.singular_values.max().max(f64::MIN_POSITIVE);
        let beta = svd
            .solve(&moments, tol)
            .expect("both singular-vector sets were computed");
        let log_std = if fit_log_std {
            let residuals = &targets - &design * &beta;
            let rho: Vec<f64> = (0..da)
                .map(|c| {
                    let var = residuals.column(c).norm_squared() / n as f64;
                    0.5 * var.max(MIN_FITTED_VARIANCE).ln()
                })
                .collect();
            replace_values(self.log_std.clone(), &rho)
        } else {
            self.log_std.clone()
        };
        // Burn's kernel is `[d_in, d_out]`: row i holds the weights of input i.
        let kernel: Vec<f64> = (0..d)
            .flat_map(|i| (0..da).map(move |j| (i, j)))
            .map(|(i, j)| beta[(i, j)])
            .collect();
        let bias: Vec<f64> = (0..da).map(|j| beta[(d, j)]).collect();
        Ok(LinearPolicy {
            linear: Linear {
                weight: replace_values(self.linear.weight.clone(), &kernel),
                bias: self.linear.bias.clone().map(|b| replace_values(b, &bias)),
            },
            log_std,
            squashed: self.squashed,
            split_rows: self.split_rows,
        })
    }
}

/// Smallest variance [`LinearPolicy::least_squares`] fits (`σ ≥ 1e-4`): keeps `ρ` finite
/// when the fitted actions have no spread.
pub const MIN_FITTED_VARIANCE: f64 = 1e-8;

/// The parameter with new values (same id, shape, float type, device and gradient
/// requirement).
fn replace_values<const D: usize>(p: Param<Tensor<D>>, values: &[f64]) -> Param<Tensor<D>> {
    p.map(|old| {
        let grad = old.is_require_grad();
        let new = tensor_like(values, old.dims(), &old);
        if grad { new.require_grad() } else { new }
    })
}

belief_policy_impls!(LinearPolicy);
