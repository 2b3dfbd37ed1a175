//! Network building blocks shared by the P3O policies and the SAC baselines
//! (P3O.md §8.2–8.5, appendix Tables 1–2): the Dense stack [`Mlp`], the flax-convention
//! [`GruCell`], the GRU history encoder [`GruEncoder`] and the belief-set
//! [`AttentionEncoder`].
//!
//! Each block is a `#[derive(Module)]` struct built by its `#[derive(Config)]` config:
//! `config.init(&device)` draws the weights from `envs::stream(config.seed, &[NETS])`;
//! `config.init_with(&mut rng, &device)` draws them from a caller's stream (composite
//! networks pass one stream through their parts in a fixed order).

use super::init::{NETS, dense, layer_norm, linear_from, orthogonal, param, side_by_side};
use burn::nn::{LayerNorm, Linear};
use burn::prelude::*;
use burn::tensor::activation::{relu, sigmoid, softmax};
use envs::Rng;

/// A pointwise nonlinearity.
#[derive(Config, Debug, Copy, PartialEq, Eq)]
pub enum Activation {
    /// `max(x, 0)`.
    Relu,
    /// GELU, tanh approximation (flax `nn.gelu` default).
    Gelu,
    /// `tanh`.
    Tanh,
    /// The identity.
    Identity,
}

impl Activation {
    /// Apply the activation.
    pub fn forward<const D: usize>(self, x: Tensor<D>) -> Tensor<D> {
        match self {
            Activation::Relu => relu(x),
            Activation::Gelu => gelu_tanh(x),
            Activation::Tanh => tanh_via_sigmoid(x),
            Activation::Identity => x,
        }
    }
}

/// GELU, tanh approximation: `½x(1 + tanh(√(2/π)(x + 0.044715x³)))`, evaluated as the
/// identical `x·σ(2√(2/π)(x + 0.044715x³))` (`½(1 + tanh u) = σ(2u)`). burn's
/// `gelu_approximate` computes `x³` with `powf` and is about four times slower on Flex.
pub fn gelu_tanh<const D: usize>(x: Tensor<D>) -> Tensor<D> {
    const TWO_SQRT_2_OVER_PI: f64 =
        2.0 * std::f64::consts::FRAC_2_SQRT_PI * std::f64::consts::FRAC_1_SQRT_2;
    let inner = x.clone() * ((x.clone() * x.clone()) * 0.044715 + 1.0) * TWO_SQRT_2_OVER_PI;
    x * sigmoid(inner)
}

/// `tanh x = 2σ(2x) − 1`: burn's `tanh` on Flex is about 3.4× slower than its `sigmoid`
/// (measured on 1M elements: 27 ms vs 8 ms). Absolute error ≈ 1e-7 in f32.
pub fn tanh_via_sigmoid<const D: usize>(x: Tensor<D>) -> Tensor<D> {
    sigmoid(x * 2.0) * 2.0 - 1.0
}

// ----- MLP ------------------------------------------------------------------------------

/// Configuration of an [`Mlp`]: `d_input → hidden… → d_output`.
#[derive(Config, Debug)]
pub struct MlpConfig {
    /// Input features.
    pub d_input: usize,
    /// Widths of the hidden Dense layers, each followed by `activation`.
    pub hidden: Vec<usize>,
    /// Output features (the last Dense layer is linear).
    pub d_output: usize,
    /// Hidden activation.
    #[config(default = "Activation::Relu")]
    pub activation: Activation,
    /// Seed of [`MlpConfig::init`].
    #[config(default = 0)]
    pub seed: u64,
}

/// A stack of Dense layers with a hidden activation and a linear output (appendix Table 2
/// decoder: Dense256-ReLU, Dense256-ReLU, Dense d_out).
#[derive(Module, Debug)]
pub struct Mlp {
    /// The Dense layers, input first.
    pub layers: Vec<Linear>,
    /// Hidden activation.
    #[module(skip)]
    pub activation: Activation,
}

impl MlpConfig {
    /// Build with weights from `envs::stream(seed, &[NETS])`.
    pub fn init(&self, device: &Device) -> Mlp {
        self.init_with(&mut envs::stream(self.seed, &[NETS]), device)
    }

    /// Build with weights drawn from `rng` (LeCun-normal kernels, zero biases).
    pub fn init_with(&self, rng: &mut Rng, device: &Device) -> Mlp {
        let mut layers = Vec::with_capacity(self.hidden.len() + 1);
        let mut d_in = self.d_input;
        for &h in self.hidden.iter().chain(std::iter::once(&self.d_output)) {
            layers.push(dense(rng, d_in, h, true, device));
            d_in = h;
        }
        Mlp {
            layers,
            activation: self.activation,
        }
    }
}

impl Mlp {
    /// `[..., d_input] → [..., d_output]`.
    pub fn forward<const D: usize>(&self, mut x: Tensor<D>) -> Tensor<D> {
        let last = self.layers.len() - 1;
        for (i, layer) in self.layers.iter().enumerate() {
            x = layer.forward(x);
            if i < last {
                x = self.activation.forward(x);
            }
        }
        x
    }
}

// ----- GRU cell -------------------------------------------------------------------------

/// Configuration of a [`GruCell`].
#[derive(Config, Debug)]
pub struct GruCellConfig {
    /// Input features.
    pub d_input: usize,
    /// Hidden size `H`.
    pub d_hidden: usize,
    /// Seed of [`GruCellConfig::init`].
    #[config(default = 0)]
    pub seed: u64,
}

/// The flax-convention GRU cell (P3O.md §8.2), gates ordered `(r, u, n)`:
/// ```text
/// r  = σ(W_ir y + b_ir + W_hr h)
/// u  = σ(W_iu y + b_iu + W_hu h)
/// n  = tanh(W_in y + b_in + r ⊙ (W_hn h + b_hn))
/// h' = (1 − u) ⊙ n + u ⊙ h
/// ```
/// Only the candidate has a recurrent bias, unlike burn's `nn::Gru`.
#[derive(Module, Debug)]
pub struct GruCell {
    /// `Linear(in, 3H)` with bias: the input transforms of `r`, `u`, `n`.
    pub input: Linear,
    /// `Linear(H, 2H)` without bias: the recurrent transforms of `r`, `u`.
    pub hidden_gates: Linear,
    /// `Linear(H, H)` with bias: the recurrent transform of the candidate.
    pub hidden_candidate: Linear,
    /// Hidden size `H`.
    #[module(skip)]
    pub d_hidden: usize,
}

impl GruCellConfig {
    /// Build with weights from `envs::stream(seed, &[NETS])`.
    pub fn init(&self, device: &Device) -> GruCell {
        self.init_with(&mut envs::stream(self.seed, &[NETS]), device)
    }

    /// Build with weights drawn from `rng`: LeCun-normal input kernels, one orthogonal
    /// `H × H` recurrent kernel per gate, zero biases.
    pub fn init_with(&self, rng: &mut Rng, device: &Device) -> GruCell {
        let (d, h) = (self.d_input, self.d_hidden);
        // Per-gate kernels, as flax draws them (one Dense per gate), laid side by side.
        let gates_in: Vec<Vec<f32>> = (0..3)
            .map(|_| super::init::lecun_normal(rng, d, h))
            .collect();
        let gates_h: Vec<Vec<f32>> = (0..3).map(|_| orthogonal(rng, h, h)).collect();
        let gates_in: Vec<&[f32]> = gates_in.iter().map(Vec::as_slice).collect();
        let gates_h2: Vec<&[f32]> = gates_h[..2].iter().map(Vec::as_slice).collect();
        GruCell {
            input: linear_from(
                super::init::side_by_side(&gates_in, d),
                d,
                3 * h,
                true,
                device,
            ),
            hidden_gates: linear_from(
                super::init::side_by_side(&gates_h2, h),
                h,
                2 * h,
                false,
                device,
            ),
            hidden_candidate: linear_from(gates_h[2].clone(), h, h, true, device),
            d_hidden: h,
        }
    }
}

impl GruCell {
    /// One step from the input `y` (`[B, in]`) and state `h` (`[B, H]`).
    pub fn forward(&self, y: Tensor<2>, h: Tensor<2>) -> Tensor<2> {
        self.forward_projected(self.input.forward(y), h)
    }

    /// One step from the already projected input `x = input.forward(y)` (`[B, 3H]`):
    /// lets a caller project a whole sequence at once.
    pub fn forward_projected(&self, x: Tensor<2>, h: Tensor<2>) -> Tensor<2> {
        let hd = self.d_hidden;
        // Both gates in one sigmoid over [B, 2H].
        let ru = sigmoid(x.clone().narrow(1, 0, 2 * hd) + self.hidden_gates.forward(h.clone()));
        let r = ru.clone().narrow(1, 0, hd);
        let u = ru.narrow(1, hd, hd);
        let n = tanh_via_sigmoid(
            x.narrow(1, 2 * hd, hd) + r * self.hidden_candidate.forward(h.clone()),
        );
        // (1 − u) ⊙ n + u ⊙ h = n + u ⊙ (h − n)
        n.clone() + u * (h - n)
    }
}

// ----- GRU history encoder -------------------------------------------------------------

/// Layer layout of the [`GruEncoder`] (P3O.md §13 D1/D2). Each layout brings its own
/// input (D1), which [`GruEncoderConfig::uses_action`] (§15 `encoder_uses_action`) can
/// change on its own.
#[derive(Config, Debug, Copy, PartialEq, Eq)]
pub enum EncoderLayout {
    /// The authors' code (default): input `z` only; `Dense → LN → ReLU` for each Dense
    /// layer, the last (embedding) Dense followed by LN without activation; the GRUs; the
    /// output is `ReLU(h_last)`.
    Reference,
    /// The appendix Table 1: input `concat(z, a_prev)`; `Dense → ReLU → LN` for every Dense
    /// layer; the GRUs; a final `Dense(d_output)` followed by ReLU (the table does not
    /// name the last activation; ReLU is assumed, since a linear layer would fold into the
    /// decoder's first Dense).
    Appendix,
}

/// Every encoder input the tests cover: each layout with its own input, and each with the
/// other's (`uses_action` set against the layout).
#[cfg(test)]
pub(crate) const ENCODER_INPUTS: [(EncoderLayout, Option<bool>); 4] = [
    (EncoderLayout::Reference, None),
    (EncoderLayout::Appendix, None),
    (EncoderLayout::Reference, Some(true)),
    (EncoderLayout::Appendix, Some(false)),
];

impl EncoderLayout {
    /// Whether the layout's own input has the previous action (`Appendix`, D1).
    pub fn own_input_has_action(self) -> bool {
        self == EncoderLayout::Appendix
    }
}

/// Configuration of a [`GruEncoder`] (defaults: the paper's sizes).
#[derive(Config, Debug)]
pub struct GruEncoderConfig {
    /// Observation dimension `d_z`.
    pub d_obs: usize,
    /// Action dimension `d_a` (read only when the input has the previous action).
    pub d_action: usize,
    /// Widths of the Dense layers before the embedding layer.
    #[config(default = "vec![256, 256]")]
    pub dense: Vec<usize>,
    /// Width of the embedding Dense layer that feeds the first GRU.
    #[config(default = 128)]
    pub d_embed: usize,
    /// Hidden sizes of the stacked GRU cells.
    #[config(default = "vec![128, 128]")]
    pub recurrent: Vec<usize>,
    /// Width of the final Dense layer (`Appendix` layout only).
    #[config(default = 128)]
    pub d_output: usize,
    /// Layer layout.
    #[config(default = "EncoderLayout::Reference")]
    pub layout: EncoderLayout,
    /// Whether the input is `concat(z, a_prev)` (§15 `encoder_uses_action`, D1) whatever
    /// the layout; `None` (default): the layout's own input (`Reference` `z` only,
    /// `Appendix` with the action).
    #[config(default = "None")]
    pub uses_action: Option<bool>,
    /// Seed of [`GruEncoderConfig::init`].
    #[config(default = 0)]
    pub seed: u64,
}

/// The GRU history encoder (P3O.md §8.2). The carry is the list of GRU states (zeros at
/// the start of a history); the output embedding feeds a decoder.
#[derive(Module, Debug)]
pub struct GruEncoder {
    /// Dense layers, embedding layer last.
    pub dense: Vec<Linear>,
    /// One LayerNorm per Dense layer.
    pub norms: Vec<LayerNorm>,
    /// The stacked GRU cells.
    pub cells: Vec<GruCell>,
    /// The final Dense layer (`Appendix` layout only).
    pub output: Option<Linear>,
    /// Layer layout.
    #[module(skip)]
    pub layout: EncoderLayout,
    /// Whether the input is `concat(z, a_prev)`.
    #[module(skip)]
    pub uses_action: bool,
    /// Observation dimension `d_z`.
    #[module(skip)]
    pub d_obs: usize,
    /// Action dimension `d_a`.
    #[module(skip)]
    pub d_action: usize,
}

impl GruEncoderConfig {
    /// Whether the encoder built reads the previous actions: [`Self::uses_action`], or
    /// the layout's own input.
    pub fn reads_actions(&self) -> bool {
        self.uses_action
            .unwrap_or_else(|| self.layout.own_input_has_action())
    }

    /// Build with weights from `envs::stream(seed, &[NETS])`.
    pub fn init(&self, device: &Device) -> GruEncoder {
        self.init_with(&mut envs::stream(self.seed, &[NETS]), device)
    }

    /// Build with weights drawn from `rng` in layer order.
    pub fn init_with(&self, rng: &mut Rng, device: &Device) -> GruEncoder {
        let uses_action = self.reads_actions();
        let mut d_in = self.d_obs + if uses_action { self.d_action } else { 0 };
        let mut dense_layers = Vec::new();
        let mut norms = Vec::new();
        for &w in self.dense.iter().chain(std::iter::once(&self.d_embed)) {
            dense_layers.push(dense(rng, d_in, w, true, device));
            norms.push(layer_norm(w, device));
            d_in = w;
        }
        let mut cells = Vec::new();
        for &h in &self.recurrent {
            cells.push(GruCellConfig::new(d_in, h).init_with(rng, device));
            d_in = h;
        }
        let output = (self.layout == EncoderLayout::Appendix)
            .then(|| dense(rng, d_in, self.d_output, true, device));
        GruEncoder {
            dense: dense_layers,
            norms,
            cells,
            output,
            layout: self.layout,
            uses_action,
            d_obs: self.d_obs,
            d_action: self.d_action,
        }
    }
}

impl GruEncoder {
    /// Overwrite every parameter with those of the authors' flax `GRUEncoder` of the same
    /// sizes (reference layout): `get(path)` returns the row-major values at the flax path
    /// relative to the encoder, `Dense_k/{kernel,bias}` and `LayerNorm_k/{scale,bias}`
    /// for the Dense layers, and per GRU cell `GRUCell_j/{ir,iz,in,hn}/{kernel,bias}` and
    /// `GRUCell_j/{hr,hz}/kernel`, whose gate kernels are laid side by side into the fused
    /// `input` (`ir | iz | in`) and `hidden_gates` (`hr | hz`) kernels. Used to check the
    /// port against the reference on shared weights, and to start from weights trained
    /// with it.
    ///
    /// # Panics
    /// On the appendix layout (which the reference does not build), or when a value count
    /// does not fit this encoder's sizes.
    pub fn load_flax(&mut self, get: impl Fn(&str) -> Vec<f64>) {
        assert!(
            self.output.is_none(),
            "the reference GRUEncoder has no output layer (appendix layout)"
        );
        let device = self.dense[0].weight.val().device();
        let values = |path: &str, len: usize| {
            let v: Vec<f32> = get(path).into_iter().map(|x| x as f32).collect();
            assert_eq!(v.len(), len, "{path}: {} values where {len} fit", v.len());
            v
        };
        let linear = |kernel: Vec<f32>, bias: Option<Vec<f32>>, [d_in, d_out]: [usize; 2]| Linear {
            weight: param(kernel, [d_in, d_out], &device),
            bias: bias.map(|b| param(b, [d_out], &device)),
        };
        for (k, (layer, norm)) in self.dense.iter_mut().zip(&mut self.norms).enumerate() {
            let [d_in, d_out] = layer.weight.val().dims();
            let kernel = values(&format!("Dense_{k}/kernel"), d_in * d_out);
            let bias = values(&format!("Dense_{k}/bias"), d_out);
            *layer = linear(kernel, Some(bias), [d_in, d_out]);
            norm.gamma = param(
                values(&format!("LayerNorm_{k}/scale"), d_out),
                [d_out],
                &device,
            );
            norm.beta = Some(param(
                values(&format!("LayerNorm_{k}/bias"), d_out),
                [d_out],
                &device,
            ));
        }
        for (j, cell) in self.cells.iter_mut().enumerate() {
            let h = cell.d_hidden;
            let d_in = cell.input.weight.val().dims()[0];
            let gate = |name: &str, what: &str, len: usize| {
                values(&format!("GRUCell_{j}/{name}/{what}"), len)
            };
            let (ir, iz, inn) = (
                gate("ir", "kernel", d_in * h),
                gate("iz", "kernel", d_in * h),
                gate("in", "kernel", d_in * h),
            );
            let bias = [
                gate("ir", "bias", h),
                gate("iz", "bias", h),
                gate("in", "bias", h),
            ];
            cell.input = linear(
                side_by_side(&[&ir[..], &iz, &inn], d_in),
                Some(bias.concat()),
                [d_in, 3 * h],
            );
            let (hr, hz) = (gate("hr", "kernel", h * h), gate("hz", "kernel", h * h));
            cell.hidden_gates = linear(side_by_side(&[&hr[..], &hz], h), None, [h, 2 * h]);
            cell.hidden_candidate = linear(
                gate("hn", "kernel", h * h),
                Some(gate("hn", "bias", h)),
                [h, h],
            );
        }
    }

    /// Floats of carry per row: the sum of the GRU hidden sizes.
    pub fn carry_dim(&self) -> usize {
        self.cells.iter().map(|c| c.d_hidden).sum()
    }

    /// Width of the output embedding.
    pub fn output_dim(&self) -> usize {
        match &self.output {
            Some(o) => o.weight.val().dims()[1],
            None => self.cells.last().map_or(0, |c| c.d_hidden),
        }
    }

    /// The GRU hidden sizes, in order.
    pub fn hidden_sizes(&self) -> Vec<usize> {
        self.cells.iter().map(|c| c.d_hidden).collect()
    }

    /// Whether the input is `concat(z, a_prev)` (the `Appendix` layout's own input, or
    /// [`GruEncoderConfig::uses_action`]).
    pub fn reads_actions(&self) -> bool {
        self.uses_action
    }

    /// The Dense part: `[..., d_z]` (and `[..., d_a]` previous actions) → `[..., d_embed]`.
    /// It has no recurrence, so it can be applied to a whole `[B, T, ·]` sequence at once.
    /// An encoder whose input has no action ignores `prev_action` (D1).
    pub fn embed<const D: usize>(
        &self,
        obs: Tensor<D>,
        prev_action: Option<Tensor<D>>,
    ) -> Tensor<D> {
        let mut y = match (self.uses_action, prev_action) {
            (true, Some(a)) => Tensor::cat(vec![obs, a], D - 1),
            (true, None) => {
                // No previous action given: the zero action of slot 0.
                let mut dims = obs.shape().dims::<D>();
                dims[D - 1] = self.d_action;
                let zeros = Tensor::zeros(dims, (&obs.device(), obs.dtype()));
                Tensor::cat(vec![obs, zeros], D - 1)
            }
            (false, _) => obs,
        };
        let last = self.dense.len() - 1;
        for (i, (layer, norm)) in self.dense.iter().zip(&self.norms).enumerate() {
            y = layer.forward(y);
            y = match self.layout {
                EncoderLayout::Reference if i < last => relu(norm.forward(y)),
                EncoderLayout::Reference => norm.forward(y),
                EncoderLayout::Appendix => norm.forward(relu(y)),
            };
        }
        y
    }

    /// The recurrent part for one step: embedded input `y` (`[B, d_embed]`) and carry
    /// (one `[B, H_l]` state per cell) → (new carry, output `[B, output_dim]`).
    pub fn step_embedded(&self, y: Tensor<2>, carry: &[Tensor<2>]) -> (Vec<Tensor<2>>, Tensor<2>) {
        let mut x = y;
        let mut next = Vec::with_capacity(self.cells.len());
        for (cell, h) in self.cells.iter().zip(carry) {
            x = cell.forward(x, h.clone());
            next.push(x.clone());
        }
        (next, self.head(x))
    }

    /// One full step: observation `[B, d_z]`, previous action `[B, d_a]` (ignored without
    /// [`Self::reads_actions`]) and carry → (new carry, output).
    pub fn step(
        &self,
        obs: Tensor<2>,
        prev_action: Option<Tensor<2>>,
        carry: &[Tensor<2>],
    ) -> (Vec<Tensor<2>>, Tensor<2>) {
        self.step_embedded(self.embed(obs, prev_action), carry)
    }

    /// The zero carry for `batch` rows, shaped like `like` (device and float type).
    pub fn zero_carry(&self, batch: usize, like: &Tensor<2>) -> Vec<Tensor<2>> {
        self.cells
            .iter()
            .map(|c| Tensor::zeros([batch, c.d_hidden], (&like.device(), like.dtype())))
            .collect()
    }

    /// Run over whole sequences from the zero carry: observations `[B, T, d_z]` (and
    /// previous actions `[B, T, d_a]`) → outputs `[B, T, output_dim]` (slot k has seen
    /// `z_0..z_k`) and the final carry. The Dense part runs once over the whole sequence;
    /// only the GRUs step over time, and the first GRU's input projection is also done
    /// once for the whole sequence.
    pub fn forward_sequence(
        &self,
        obs: Tensor<3>,
        prev_action: Option<Tensor<3>>,
    ) -> (Tensor<3>, Vec<Tensor<2>>) {
        let [b, t, _] = obs.shape().dims();
        let y = self.embed(obs, prev_action);
        let first = &self.cells[0];
        let x1 = first.input.forward(y); // [B, T, 3H]
        let like = x1.clone().narrow(1, 0, 1).squeeze_dim::<2>(1);
        let mut carry = self.zero_carry(b, &like);
        let mut outputs = Vec::with_capacity(t);
        for xk in x1.chunk(t, 1) {
            let mut x = first.forward_projected(xk.squeeze_dim::<2>(1), carry[0].clone());
            carry[0] = x.clone();
            for (l, cell) in self.cells.iter().enumerate().skip(1) {
                x = cell.forward(x, carry[l].clone());
                carry[l] = x.clone();
            }
            outputs.push(self.head(x));
        }
        (Tensor::stack(outputs, 1), carry)
    }

    /// The output map after the last GRU.
    fn head(&self, h: Tensor<2>) -> Tensor<2> {
        match &self.output {
            Some(o) => relu(o.forward(h)),
            None => relu(h),
        }
    }
}

// ----- attention belief-set encoder ------------------------------------------------------

/// Configuration of an [`AttentionEncoder`] (defaults: the experiment runner's sizes).
#[derive(Config, Debug)]
pub struct AttentionEncoderConfig {
    /// Feature dimension `d_φ` of a particle.
    pub d_feature: usize,
    /// Width of the q/k/v/out projections.
    #[config(default = 128)]
    pub d_attention: usize,
    /// Number of heads (must divide `d_attention`).
    #[config(default = 8)]
    pub n_heads: usize,
    /// Width of the two GELU Dense layers.
    #[config(default = 128)]
    pub d_hidden: usize,
    /// Width of the final linear Dense layer.
    #[config(default = 128)]
    pub d_output: usize,
    /// Seed of [`AttentionEncoderConfig::init`].
    #[config(default = 0)]
    pub seed: u64,
}

/// The belief-set encoder (P3O.md §8.5, D3): one multi-head self-attention layer over the
/// particles' features (own q/k/v/out projections, no mask, no residual, no LayerNorm),
/// two GELU Dense layers, belief-weighted mean pooling `Σ_m w_m x_m / (Σ_m w_m + 1e-8)`,
/// and a final linear Dense layer. Invariant to joint permutations of (particles,
/// weights).
#[derive(Module, Debug)]
pub struct AttentionEncoder {
    /// Query projection.
    pub query: Linear,
    /// Key projection.
    pub key: Linear,
    /// Value projection.
    pub value: Linear,
    /// Output projection of the concatenated heads.
    pub out: Linear,
    /// The two GELU Dense layers.
    pub hidden: Vec<Linear>,
    /// Final linear Dense layer after pooling.
    pub final_dense: Linear,
    /// Number of heads.
    #[module(skip)]
    pub n_heads: usize,
}

/// Guard added to the weight sum in the pooling (and the linear policy's belief mean).
pub const POOLING_EPS: f64 = 1e-8;

impl AttentionEncoderConfig {
    /// Build with weights from `envs::stream(seed, &[NETS])`.
    pub fn init(&self, device: &Device) -> AttentionEncoder {
        self.init_with(&mut envs::stream(self.seed, &[NETS]), device)
    }

    /// Build with weights drawn from `rng` in layer order (LeCun-normal kernels, zero
    /// biases).
    ///
    /// # Panics
    /// If `n_heads` does not divide `d_attention`.
    pub fn init_with(&self, rng: &mut Rng, device: &Device) -> AttentionEncoder {
        assert!(
            self.n_heads > 0 && self.d_attention.is_multiple_of(self.n_heads),
            "n_heads = {} must divide d_attention = {}",
            self.n_heads,
            self.d_attention
        );
        let (f, a) = (self.d_feature, self.d_attention);
        AttentionEncoder {
            query: dense(rng, f, a, true, device),
            key: dense(rng, f, a, true, device),
            value: dense(rng, f, a, true, device),
            out: dense(rng, a, a, true, device),
            hidden: vec![
                dense(rng, a, self.d_hidden, true, device),
                dense(rng, self.d_hidden, self.d_hidden, true, device),
            ],
            final_dense: dense(rng, self.d_hidden, self.d_output, true, device),
            n_heads: self.n_heads,
        }
    }
}

impl AttentionEncoder {
    /// Width of the output embedding.
    pub fn output_dim(&self) -> usize {
        self.final_dense.weight.val().dims()[1]
    }

    /// Features `[B, M, d_φ]` and (non-negative, not necessarily normalised) weights
    /// `[B, M]` → embedding `[B, d_output]`.
    pub fn forward(&self, features: Tensor<3>, weights: Tensor<2>) -> Tensor<2> {
        let [b, m, _] = features.shape().dims();
        let width = self.query.weight.val().dims()[1];
        let (hh, d) = (self.n_heads, width / self.n_heads);
        let split = |x: Tensor<3>| x.reshape([b, m, hh, d]).swap_dims(1, 2); // [B, Hh, M, D]
        let q = split(self.query.forward(features.clone()));
        let k = split(self.key.forward(features.clone()));
        let v = split(self.value.forward(features));
        let scores = q.matmul(k.swap_dims(2, 3)) / (d as f64).sqrt(); // [B, Hh, M, M]
        let alpha = softmax(scores, 3);
        let o = alpha.matmul(v).swap_dims(1, 2).reshape([b, m, width]);
        let mut x = self.out.forward(o);
        for layer in &self.hidden {
            x = gelu_tanh(layer.forward(x));
        }
        let total = weights.clone().sum_dim(1) + POOLING_EPS; // [B, 1]
        let w = (weights / total).unsqueeze_dim::<3>(2); // [B, M, 1]
        let pooled = (x * w).sum_dim(1).squeeze_dim::<2>(1); // [B, width]
        self.final_dense.forward(pooled)
    }
}
