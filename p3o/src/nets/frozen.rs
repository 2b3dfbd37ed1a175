//! Inference snapshots of the network blocks, for hot loops that evaluate a fixed network on
//! many rows (DualSMC's planner: two critic passes of up to `P × M = 1024` rows at every
//! depth of every call; the evaluations: 1024 rollouts a step; P3O's nested SMC and
//! backward sampling between two fits: hundreds of histories a step).
//!
//! A snapshot copies the weights out of burn into f32 row-major matrices and evaluates
//! them with the `gemm` crate — the kernels the Flex backend itself calls — then adds
//! the bias and applies the activation in one pass over each output row block, eight
//! values at a time for the `exp`-based activations; the ReLU and identity passes are
//! compiled for AVX-512 and AVX2 as well and chosen at run time (`multiversion`; on the
//! Zen 5 the planner's share of them fell from 6 % to 2 %, with the same values). Through
//! burn the same forward allocates and zero-fills every
//! output, adds the bias and applies the activation as separate passes, and lets each
//! product spread over the thread pool; in the planner that bookkeeping was a quarter of
//! the time. A snapshot is single-threaded: callers split rows over threads themselves.
//!
//! Values agree with the module's forward to f32 rounding (the same products, summed by
//! the same kernels; tested against [`Mlp::forward`]); a snapshot does not follow later
//! changes to the module and carries no gradients.

use super::blocks::{
    Activation, AttentionEncoder, EncoderLayout, GruCell, GruEncoder, Mlp, POOLING_EPS,
};
use super::init::LAYER_NORM_EPS;
use burn::nn::{LayerNorm, Linear};
use burn::prelude::*;
use wide::f32x8;

/// The speed of this core just now, in GFLOP/s: a 256 → 256 [`FrozenLinear`] (the
/// networks' hidden width) applied to 256 rows over and over for about `seconds`, on the
/// calling thread. A shared or virtual machine's speed drifts (1.4–1.8× within an hour
/// on this project's machine), so timings are comparable only at a known speed;
/// `harness bench` records this next to every run.
pub fn kernel_gflops(seconds: f64) -> f64 {
    const WIDTH: usize = 256;
    let layer = FrozenLinear {
        d_input: WIDTH,
        d_output: WIDTH,
        weight: (0..WIDTH * WIDTH)
            .map(|i| ((i % 97) as f32 - 48.0) / 97.0)
            .collect(),
        bias: vec![0.01; WIDTH],
    };
    let x: Vec<f32> = (0..WIDTH * WIDTH)
        .map(|i| ((i % 89) as f32 - 44.0) / 89.0)
        .collect();
    let mut out = vec![0.0; WIDTH * WIDTH];
    layer.forward_into(&x, WIDTH, &mut out); // warm-up
    let start = std::time::Instant::now();
    let mut calls = 0u64;
    while calls == 0 || start.elapsed().as_secs_f64() < seconds {
        layer.forward_into(&x, WIDTH, &mut out);
        std::hint::black_box(&out);
        calls += 1;
    }
    let flop = 2.0 * (WIDTH * WIDTH * WIDTH) as f64 * calls as f64;
    flop / start.elapsed().as_secs_f64() / 1e9
}

/// `dst = β · lhs · rhs` through `gemm`, single-threaded, for row-major views with unit
/// column stride in `dst` and `lhs`: `(m, n, k)` the sizes, `dst` `(pointer, row stride)`
/// (`m × n`), `lhs` `(pointer, row stride)` (`m × k`), `rhs` `(pointer, column stride, row
/// stride)` (`k × n`; strides in elements). `dst` is written without being read.
///
/// # Safety
/// Every element the strides address for these sizes must lie inside its allocation, and
/// `dst` must not overlap `lhs` or `rhs`.
unsafe fn product_into(
    (m, n, k): (usize, usize, usize),
    (dst, dst_rs): (*mut f32, isize),
    (lhs, lhs_rs): (*const f32, isize),
    (rhs, rhs_cs, rhs_rs): (*const f32, isize, isize),
    beta: f32,
) {
    // SAFETY: the caller's contract.
    unsafe {
        strided_product(
            (m, n, k),
            (dst, 1, dst_rs),
            false,
            (lhs, 1, lhs_rs),
            (rhs, rhs_cs, rhs_rs),
            beta,
        )
    }
}

/// `dst = β · lhs · rhs` (or `dst += β · lhs · rhs` with `accumulate`) through `gemm`,
/// single-threaded; every operand is `(pointer, column stride, row stride)`, in elements.
///
/// # Safety
/// Every element the strides address for these sizes must lie inside its allocation, and
/// `dst` must not overlap `lhs` or `rhs`.
unsafe fn strided_product(
    (m, n, k): (usize, usize, usize),
    (dst, dst_cs, dst_rs): (*mut f32, isize, isize),
    accumulate: bool,
    (lhs, lhs_cs, lhs_rs): (*const f32, isize, isize),
    (rhs, rhs_cs, rhs_rs): (*const f32, isize, isize),
    beta: f32,
) {
    // SAFETY: the caller's contract; with `read_dst` off gemm writes `dst = β · lhs · rhs`,
    // with it on `dst = 1 · dst + β · lhs · rhs`.
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            dst,
            dst_cs,
            dst_rs,
            accumulate,
            lhs,
            lhs_cs,
            lhs_rs,
            rhs,
            rhs_cs,
            rhs_rs,
            if accumulate { 1.0 } else { 0.0f32 },
            beta,
            false,
            false,
            false,
            gemm::Parallelism::None,
        );
    }
}

/// How a [`matmul`] operand is stored.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stored {
    /// Row-major as the product reads it (`lhs` `m × k`, `rhs` `k × n`).
    AsIs,
    /// Row-major as its transpose (`lhs` `k × m`, `rhs` `n × k`): `Xᵀ` and `Wᵀ` of a
    /// backward pass, read through strides without being copied.
    Transposed,
}

/// `dst (m × n) = lhs · rhs`, or `dst += lhs · rhs` with `accumulate`, single-threaded
/// through `gemm` (the kernel burn-flex calls), every buffer row-major; `lhs` holds
/// `m × k` values and `rhs` `k × n`, stored as `lhs_stored` and `rhs_stored` say.
///
/// # Panics
/// If a buffer's length is not the one its shape implies.
pub fn matmul(
    dst: &mut [f32],
    (m, n, k): (usize, usize, usize),
    lhs: (&[f32], Stored),
    rhs: (&[f32], Stored),
    accumulate: bool,
) {
    assert_eq!(dst.len(), m * n, "matmul: output length");
    if k == 0 {
        check_operands((m, n, k), lhs.0, rhs.0);
        if !accumulate {
            dst.fill(0.0);
        }
        return;
    }
    // SAFETY: `dst` holds the `m × n` values, and as a unique borrow overlaps neither
    // operand.
    unsafe { matmul_raw(dst.as_mut_ptr(), (m, n, k), lhs, rhs, accumulate) }
}

/// [`matmul`] into a new `m × n` buffer (not zero-filled first: `gemm` writes every value).
///
/// # Panics
/// If an operand's length is not the one its shape implies.
pub fn matmul_new(
    (m, n, k): (usize, usize, usize),
    lhs: (&[f32], Stored),
    rhs: (&[f32], Stored),
) -> Vec<f32> {
    if k == 0 {
        check_operands((m, n, k), lhs.0, rhs.0);
        return vec![0.0; m * n];
    }
    let mut out: Vec<f32> = Vec::with_capacity(m * n);
    // SAFETY: the new allocation holds `m × n` values and overlaps nothing else; with
    // `accumulate` off and `k > 0`, gemm writes every one of them without reading any
    // (`read_dst` off), so all are initialised when the length is set.
    unsafe {
        matmul_raw(out.as_mut_ptr(), (m, n, k), lhs, rhs, false);
        out.set_len(m * n);
    }
    out
}

/// Panics unless `lhs` holds `m × k` values and `rhs` `k × n`.
fn check_operands((m, n, k): (usize, usize, usize), lhs: &[f32], rhs: &[f32]) {
    assert_eq!(lhs.len(), m * k, "matmul: left operand length");
    assert_eq!(rhs.len(), k * n, "matmul: right operand length");
}

/// [`matmul`] on a raw output; checks the operands' lengths.
///
/// # Safety
/// `dst` must be valid for writes (and, with `accumulate`, reads) of `m × n` values and
/// must not overlap `lhs` or `rhs`.
unsafe fn matmul_raw(
    dst: *mut f32,
    (m, n, k): (usize, usize, usize),
    (lhs, lhs_stored): (&[f32], Stored),
    (rhs, rhs_stored): (&[f32], Stored),
    accumulate: bool,
) {
    check_operands((m, n, k), lhs, rhs);
    if m == 0 || n == 0 {
        return;
    }
    let (m_, n_, k_) = (m as isize, n as isize, k as isize);
    let lhs_strides = match lhs_stored {
        Stored::AsIs => (1, k_),
        Stored::Transposed => (m_, 1),
    };
    let rhs_strides = match rhs_stored {
        Stored::AsIs => (1, n_),
        Stored::Transposed => (k_, 1),
    };
    // SAFETY: the operands' lengths are asserted above, and the strides address element
    // (i, p) of a row-major `m × k` (or, transposed, `k × m`) buffer, likewise for `rhs`;
    // `dst` is the caller's contract.
    unsafe {
        strided_product(
            (m, n, k),
            (dst, 1, n_),
            accumulate,
            (lhs.as_ptr(), lhs_strides.0, lhs_strides.1),
            (rhs.as_ptr(), rhs_strides.0, rhs_strides.1),
            1.0,
        );
    }
}

/// A Dense layer `y = x W + b` as f32 row-major data.
#[derive(Debug, Clone, PartialEq)]
pub struct FrozenLinear {
    d_input: usize,
    d_output: usize,
    /// `d_input × d_output`, row-major (burn's layout of `Linear::weight`).
    weight: Vec<f32>,
    /// `d_output` (zeros for a layer without bias).
    bias: Vec<f32>,
}

pub(crate) fn f32_values<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    let data = super::optim::aligned(t.into_data());
    match data.as_slice::<f32>() {
        // Copied once, out of burn's buffer.
        Ok(values) => values.to_vec(),
        Err(_) => data
            .convert::<f32>()
            .try_into_vec::<f32>()
            .expect("data converted to f32 reads back as f32"),
    }
}

impl FrozenLinear {
    /// The weights (`d_input × d_output`, row-major) and the bias (`d_output`), to be
    /// changed in place (a training step on this copy).
    pub(crate) fn values_mut(&mut self) -> (&mut [f32], &mut [f32]) {
        (&mut self.weight, &mut self.bias)
    }

    /// The weights and the bias, as [`FrozenLinear::values_mut`] lays them out.
    pub(crate) fn values(&self) -> (&[f32], &[f32]) {
        (&self.weight, &self.bias)
    }

    /// The current weights of `layer`.
    pub fn new(layer: &Linear) -> Self {
        let weight = layer.weight.val();
        let [d_input, d_output] = weight.dims();
        let bias = match &layer.bias {
            Some(b) => f32_values(b.val()),
            None => vec![0.0; d_output],
        };
        Self {
            d_input,
            d_output,
            weight: f32_values(weight),
            bias,
        }
    }

    /// Several layers on the same input as one: their output columns side by side
    /// (`[y_0 | y_1 | …]`), one product instead of several.
    ///
    /// # Panics
    /// If `layers` is empty or their input widths differ.
    pub fn side_by_side(layers: &[FrozenLinear]) -> Self {
        let d_input = layers[0].d_input;
        assert!(
            layers.iter().all(|l| l.d_input == d_input),
            "FrozenLinear::side_by_side: input widths differ"
        );
        let d_output = layers.iter().map(|l| l.d_output).sum();
        let weights: Vec<&[f32]> = layers.iter().map(|l| l.weight.as_slice()).collect();
        let weight = super::init::side_by_side(&weights, d_input);
        Self {
            d_input,
            d_output,
            weight,
            bias: layers.iter().flat_map(|l| l.bias.iter().copied()).collect(),
        }
    }

    /// Input features.
    pub fn d_input(&self) -> usize {
        self.d_input
    }

    /// Output features.
    pub fn d_output(&self) -> usize {
        self.d_output
    }

    /// The weight, `d_input × d_output` row-major.
    pub fn weight(&self) -> &[f32] {
        &self.weight
    }

    /// `out = x W + b` for `x` of `n × d_input` into `out` of `n × d_output` (both
    /// row-major; `out`'s previous values are ignored).
    ///
    /// # Panics
    /// If a buffer's length is not the one its shape implies.
    pub fn forward_into(&self, x: &[f32], n: usize, out: &mut [f32]) {
        self.forward_activated_into(x, n, out, Activation::Identity);
    }

    /// `out = act(x W + b)`, the bias and the activation applied in one pass.
    ///
    /// # Panics
    /// If a buffer's length is not the one its shape implies.
    pub fn forward_activated_into(
        &self,
        x: &[f32],
        n: usize,
        out: &mut [f32],
        activation: Activation,
    ) {
        assert_eq!(x.len(), n * self.d_input, "FrozenLinear: input length");
        assert_eq!(out.len(), n * self.d_output, "FrozenLinear: output length");
        if n == 0 {
            return;
        }
        let (k, d_out) = (self.d_input as isize, self.d_output as isize);
        // SAFETY: `out` is `n × d_output`, `x` is `n × d_input` and the weight
        // `d_input × d_output`, all row-major with the strides given, as asserted above;
        // `out` does not alias the inputs (it is a unique borrow).
        unsafe {
            product_into(
                (n, self.d_output, self.d_input),
                (out.as_mut_ptr(), d_out),
                (x.as_ptr(), k),
                (self.weight.as_ptr(), 1, d_out),
                1.0,
            );
        }
        self.bias_and_activation(out, activation);
    }

    /// `act(x W + b)` of `n` rows into a new buffer (written by the product, not zero-filled
    /// first).
    ///
    /// # Panics
    /// If `x.len() != n × d_input`.
    pub fn forward_activated(&self, x: &[f32], n: usize, activation: Activation) -> Vec<f32> {
        assert_eq!(x.len(), n * self.d_input, "FrozenLinear: input length");
        let mut out = matmul_new(
            (n, self.d_output, self.d_input),
            (x, Stored::AsIs),
            (&self.weight, Stored::AsIs),
        );
        self.bias_and_activation(&mut out, activation);
        out
    }

    /// The bias added to every row of `out` and the activation applied (ReLU and identity
    /// in one pass).
    fn bias_and_activation(&self, out: &mut [f32], activation: Activation) {
        if self.d_output == 0 {
            return;
        }
        match activation {
            Activation::Relu => add_bias_relu(out, &self.bias),
            Activation::Identity => add_bias(out, &self.bias),
            Activation::Gelu | Activation::Tanh => {
                add_bias(out, &self.bias);
                let f = match activation {
                    Activation::Gelu => gelu_tanh8,
                    _ => tanh_via_sigmoid8,
                };
                out.chunks_exact_mut(self.d_output)
                    .for_each(|row| map_lanes(row, f));
            }
        }
    }

    /// `x W + b` for `x` of `n × d_input` → `n × d_output`.
    ///
    /// # Panics
    /// If `x.len() != n × d_input`.
    pub fn forward(&self, x: &[f32], n: usize) -> Vec<f32> {
        let mut out = vec![0.0; n * self.d_output];
        self.forward_into(x, n, &mut out);
        out
    }
}

/// `ReLU(v + b)` for every row `v` of `out` (rows `bias.len()` wide), compiled for
/// AVX-512 and for AVX2 beside the portable build and chosen at run time. The same bits in
/// every version: an add is exact, and the ReLU is a select (`s > 0 ? s : +0`, so NaN and
/// −0 give +0), where `f32::max` would leave the sign of a zero to the instruction.
#[multiversion::multiversion(targets("x86_64+avx512f", "x86_64+avx2"))]
fn add_bias_relu(out: &mut [f32], bias: &[f32]) {
    for row in out.chunks_exact_mut(bias.len()) {
        row.iter_mut().zip(bias).for_each(|(v, b)| {
            let s = *v + b;
            *v = if s > 0.0 { s } else { 0.0 };
        });
    }
}

/// `v + b` for every row `v` of `out`, as [`add_bias_relu`] without the ReLU.
#[multiversion::multiversion(targets("x86_64+avx512f", "x86_64+avx2"))]
fn add_bias(out: &mut [f32], bias: &[f32]) {
    for row in out.chunks_exact_mut(bias.len()) {
        row.iter_mut().zip(bias).for_each(|(v, b)| *v += b);
    }
}

/// `f` applied to `v` in place, eight values at a time (the last lanes of a short tail
/// padded with zeros and dropped), so that every value goes through the same vector code.
pub(crate) fn map_lanes(v: &mut [f32], f: impl Fn(f32x8) -> f32x8) {
    let mut chunks = v.chunks_exact_mut(LANES);
    for c in &mut chunks {
        let x: [f32; LANES] = (*c).try_into().expect("a chunk of LANES values");
        c.copy_from_slice(&f(f32x8::new(x)).to_array());
    }
    let tail = chunks.into_remainder();
    if !tail.is_empty() {
        let mut x = [0.0; LANES];
        x[..tail.len()].copy_from_slice(tail);
        let y = f(f32x8::new(x)).to_array();
        tail.copy_from_slice(&y[..tail.len()]);
    }
}

/// Lanes of [`f32x8`].
const LANES: usize = 8;

/// `Σ v`, summed in eight interleaved partial sums (vectorised; the order differs from a
/// sequential sum only by f32 rounding).
fn lane_sum(v: &[f32], f: impl Fn(f32x8) -> f32x8) -> f32 {
    let mut chunks = v.chunks_exact(LANES);
    let mut acc = f32x8::ZERO;
    for c in &mut chunks {
        let x: [f32; LANES] = c.try_into().expect("a chunk of LANES values");
        acc += f(f32x8::new(x));
    }
    let tail = chunks.remainder();
    if !tail.is_empty() {
        let mut x = [0.0; LANES];
        x[..tail.len()].copy_from_slice(tail);
        let mask = f32x8::new(std::array::from_fn(
            |i| if i < tail.len() { 1.0 } else { 0.0 },
        ));
        acc += f(f32x8::new(x)) * mask;
    }
    acc.reduce_add()
}

/// `σ(x) = 1/(1 + e^{−x})` on eight lanes (`wide`'s vectorised `exp`, within a few ulp
/// of libm's).
pub(crate) fn sigmoid8(x: f32x8) -> f32x8 {
    f32x8::ONE / (f32x8::ONE + (-x).exp())
}

/// `tanh x = 2σ(2x) − 1` on eight lanes, as [`super::blocks::tanh_via_sigmoid`] computes
/// it for tensors.
pub(crate) fn tanh_via_sigmoid8(x: f32x8) -> f32x8 {
    sigmoid8(x + x) * 2.0 - f32x8::ONE
}

/// GELU, tanh approximation, as [`super::blocks::gelu_tanh`]: `x·σ(2√(2/π)(x + 0.044715x³))`.
fn gelu_tanh8(x: f32x8) -> f32x8 {
    const TWO_SQRT_2_OVER_PI: f32 =
        2.0 * std::f32::consts::FRAC_2_SQRT_PI * std::f32::consts::FRAC_1_SQRT_2;
    x * sigmoid8(x * (x * x * 0.044715 + f32x8::ONE) * TWO_SQRT_2_OVER_PI)
}

/// `tanh x = 2σ(2x) − 1` of one value, by the same vector code as the snapshots'
/// activations.
pub fn tanh_via_sigmoid(x: f32) -> f32 {
    tanh_via_sigmoid8(f32x8::splat(x)).to_array()[0]
}

/// An [`Mlp`] as f32 data: Dense layers with the hidden activation, linear output.
#[derive(Debug, Clone, PartialEq)]
pub struct FrozenMlp {
    layers: Vec<FrozenLinear>,
    activation: Activation,
}

impl FrozenMlp {
    /// The current weights of `mlp`.
    pub fn new(mlp: &Mlp) -> Self {
        Self {
            layers: mlp.layers.iter().map(FrozenLinear::new).collect(),
            activation: mlp.activation,
        }
    }

    /// Input features.
    pub fn d_input(&self) -> usize {
        self.layers[0].d_input
    }

    /// Output features.
    pub fn d_output(&self) -> usize {
        self.layers[self.layers.len() - 1].d_output
    }

    /// The forward of `n` rows `x` (`n × d_input`, row-major) → `n × d_output`.
    ///
    /// Rows go through all layers in blocks of [`ROW_BLOCK`], so that the hidden
    /// activations stay in the core's cache instead of streaming `n × width` matrices
    /// through memory between layers.
    ///
    /// # Panics
    /// If `x.len() != n × d_input`.
    pub fn forward(&self, x: &[f32], n: usize) -> Vec<f32> {
        let (d_in, d_out) = (self.d_input(), self.d_output());
        assert_eq!(x.len(), n * d_in, "FrozenMlp: input length");
        let mut out = vec![0.0; n * d_out];
        let width = self.layers[..self.layers.len() - 1]
            .iter()
            .map(|l| l.d_output)
            .max()
            .unwrap_or(0);
        let rows_max = n.min(ROW_BLOCK);
        let (mut h, mut g) = (vec![0.0; rows_max * width], vec![0.0; rows_max * width]);
        let (last, rest) = self.layers.split_last().expect("an Mlp has a layer");
        for r0 in (0..n).step_by(ROW_BLOCK) {
            let rows = ROW_BLOCK.min(n - r0);
            let xb = &x[r0 * d_in..(r0 + rows) * d_in];
            let ob = &mut out[r0 * d_out..(r0 + rows) * d_out];
            let Some((first, middle)) = rest.split_first() else {
                last.forward_into(xb, rows, ob);
                continue;
            };
            let mut d = first.d_output;
            first.forward_activated_into(xb, rows, &mut h[..rows * d], self.activation);
            for layer in middle {
                let dst = &mut g[..rows * layer.d_output];
                layer.forward_activated_into(&h[..rows * d], rows, dst, self.activation);
                d = layer.d_output;
                std::mem::swap(&mut h, &mut g);
            }
            last.forward_into(&h[..rows * d], rows, ob);
        }
        out
    }
}

/// Rows per block of [`FrozenMlp::forward`]: 128 rows of 256 f32 features are 128 KiB.
pub const ROW_BLOCK: usize = 128;

/// A LayerNorm over the last axis as f32 data: `(x − mean)/√(var + ε) · γ + β` with the
/// biased variance, as burn computes it.
#[derive(Debug, Clone, PartialEq)]
pub struct FrozenLayerNorm {
    pub(crate) gamma: Vec<f32>,
    pub(crate) beta: Vec<f32>,
    pub(crate) epsilon: f32,
}

impl FrozenLayerNorm {
    /// The current scale and bias of `norm`, with ε = [`LAYER_NORM_EPS`], the ε of every
    /// LayerNorm our blocks build ([`super::init::layer_norm`]; burn keeps a module's ε
    /// private).
    pub fn new(norm: &LayerNorm) -> Self {
        let gamma = f32_values(norm.gamma.val());
        let beta = match &norm.beta {
            Some(b) => f32_values(b.val()),
            None => vec![0.0; gamma.len()],
        };
        Self {
            gamma,
            beta,
            epsilon: LAYER_NORM_EPS as f32,
        }
    }

    /// Normalise every row of `x` (rows of `γ.len()` values) in place.
    pub fn apply(&self, x: &mut [f32]) {
        let d = self.gamma.len();
        for row in x.chunks_exact_mut(d) {
            let mean = lane_sum(row, |v| v) / d as f32;
            let centre = f32x8::splat(mean);
            let var = lane_sum(row, |v| (v - centre) * (v - centre)) / d as f32;
            let inv = 1.0 / (var + self.epsilon).sqrt();
            for ((v, g), b) in row.iter_mut().zip(&self.gamma).zip(&self.beta) {
                *v = (*v - mean) * inv * g + b;
            }
        }
    }
}

/// A [`GruCell`] as f32 data; the recurrent transforms of the gates and the candidate in
/// one product.
#[derive(Debug, Clone, PartialEq)]
pub struct FrozenGruCell {
    /// `in → 3H`: `r`, `u`, `n`.
    input: FrozenLinear,
    /// `H → 3H`: `r`, `u` (no bias), `n` (bias `b_hn`).
    hidden: FrozenLinear,
    d_hidden: usize,
}

impl FrozenGruCell {
    /// The current weights of `cell`.
    pub fn new(cell: &GruCell) -> Self {
        Self {
            input: FrozenLinear::new(&cell.input),
            hidden: FrozenLinear::side_by_side(&[
                FrozenLinear::new(&cell.hidden_gates),
                FrozenLinear::new(&cell.hidden_candidate),
            ]),
            d_hidden: cell.d_hidden,
        }
    }

    /// One step, as [`GruCell::forward`]: input `y` (`n × in`) and state `h` (`n × H`)
    /// → the new state (`n × H`).
    pub fn step(&self, y: &[f32], h: &[f32], n: usize) -> Vec<f32> {
        let hd = self.d_hidden;
        assert_eq!(h.len(), n * hd, "FrozenGruCell: state length");
        let x = self.input.forward(y, n);
        let mut g = self.hidden.forward(h, n);
        let mut out = vec![0.0; n * hd];
        let rows = x
            .chunks_exact(3 * hd)
            .zip(g.chunks_exact_mut(3 * hd))
            .zip(h.chunks_exact(hd).zip(out.chunks_exact_mut(hd)));
        for ((xr, gr), (hr, or)) in rows {
            // The gates and the candidate in place of the recurrent transform's values.
            let (reset, rest) = gr.split_at_mut(hd);
            let (update, cand) = rest.split_at_mut(hd);
            gru_elementwise(xr, (reset, update, cand), Some(hr), or);
        }
        out
    }
}

/// The element-wise part of one GRU step on one row, as [`GruCell::forward`] computes it
/// (`H = h.len()`): `x` is the input transform `[x_r | x_u | x_n]` (`3H`); `r`, `u`, `n`
/// hold the recurrent transform's `W_hr h`, `W_hu h` and `W_hn h + b_hn` on entry and the
/// gates `r = σ(x_r + ·)`, `u = σ(x_u + ·)` and the candidate `n = tanh(x_n + r ⊙ ·)` on
/// return; `h` gets the new state `n + u ⊙ (h_prev − n)` (`h_prev = None`: the zero state).
/// Inference ([`FrozenGruCell::step`]) and training ([`super::fused::GradGruCell`], which
/// keeps `r`, `u`, `n` for the backward pass) share it.
pub(crate) fn gru_elementwise(
    x: &[f32],
    (r, u, n): (&mut [f32], &mut [f32], &mut [f32]),
    h_prev: Option<&[f32]>,
    h: &mut [f32],
) {
    let hd = h.len();
    let (xr, xu, xn) = (&x[..hd], &x[hd..2 * hd], &x[2 * hd..3 * hd]);
    r.iter_mut().zip(xr).for_each(|(g, x)| *g += x);
    u.iter_mut().zip(xu).for_each(|(g, x)| *g += x);
    map_lanes(r, sigmoid8);
    map_lanes(u, sigmoid8);
    for ((c, x), r) in n.iter_mut().zip(xn).zip(&*r) {
        *c = x + r * *c;
    }
    map_lanes(n, tanh_via_sigmoid8);
    match h_prev {
        Some(hp) => {
            for (((o, c), u), hp) in h.iter_mut().zip(&*n).zip(&*u).zip(hp) {
                *o = c + u * (hp - c);
            }
        }
        None => {
            for ((o, c), u) in h.iter_mut().zip(&*n).zip(&*u) {
                *o = c + u * (0.0 - c);
            }
        }
    }
}

/// A [`GruEncoder`] as f32 data, stepped one observation at a time over many rows.
#[derive(Debug, Clone, PartialEq)]
pub struct FrozenGruEncoder {
    dense: Vec<FrozenLinear>,
    norms: Vec<FrozenLayerNorm>,
    cells: Vec<FrozenGruCell>,
    output: Option<FrozenLinear>,
    layout: EncoderLayout,
    uses_action: bool,
    d_obs: usize,
    d_action: usize,
}

impl FrozenGruEncoder {
    /// The current weights of `encoder`.
    pub fn new(encoder: &GruEncoder) -> Self {
        Self {
            dense: encoder.dense.iter().map(FrozenLinear::new).collect(),
            norms: encoder.norms.iter().map(FrozenLayerNorm::new).collect(),
            cells: encoder.cells.iter().map(FrozenGruCell::new).collect(),
            output: encoder.output.as_ref().map(FrozenLinear::new),
            layout: encoder.layout,
            uses_action: encoder.uses_action,
            d_obs: encoder.d_obs,
            d_action: encoder.d_action,
        }
    }

    /// Observation width `d_z`.
    pub fn d_obs(&self) -> usize {
        self.d_obs
    }

    /// Hidden width of each GRU layer (the carry is their states side by side).
    pub fn hidden_sizes(&self) -> Vec<usize> {
        self.cells.iter().map(|c| c.d_hidden).collect()
    }

    /// Whether [`Self::step`] reads the previous actions ([`GruEncoder::reads_actions`]).
    pub fn reads_actions(&self) -> bool {
        self.uses_action
    }

    /// Width of the output embedding.
    pub fn output_dim(&self) -> usize {
        match &self.output {
            Some(o) => o.d_output,
            None => self.cells.last().map_or(0, |c| c.d_hidden),
        }
    }

    /// The zero carry of `n` rows: one `n × H_l` state per cell.
    pub fn zero_carry(&self, n: usize) -> Vec<Vec<f32>> {
        self.cells
            .iter()
            .map(|c| vec![0.0; n * c.d_hidden])
            .collect()
    }

    /// One step, as [`GruEncoder::step`]: observations `n × d_z`, previous actions
    /// `n × d_a` (read only if [`Self::reads_actions`]; zeros if `None`) and the carry →
    /// (new carry, output `n × output_dim`). Rows go through in blocks of
    /// [`ROW_BLOCK`].
    pub fn step(
        &self,
        obs: &[f32],
        prev_action: Option<&[f32]>,
        carry: &[Vec<f32>],
        n: usize,
    ) -> (Vec<Vec<f32>>, Vec<f32>) {
        let (dz, da) = (self.d_obs, self.d_action);
        assert_eq!(obs.len(), n * dz, "FrozenGruEncoder: observation length");
        assert_eq!(carry.len(), self.cells.len(), "FrozenGruEncoder: carry");
        let mut next: Vec<Vec<f32>> = self
            .cells
            .iter()
            .map(|c| Vec::with_capacity(n * c.d_hidden))
            .collect();
        let mut out = Vec::with_capacity(n * self.output_dim());
        for r0 in (0..n).step_by(ROW_BLOCK) {
            let rows = ROW_BLOCK.min(n - r0);
            let mut y = if self.uses_action {
                action_input(obs, prev_action, r0..r0 + rows, (dz, da))
            } else {
                obs[r0 * dz..(r0 + rows) * dz].to_vec()
            };
            let last = self.dense.len() - 1;
            for (i, (layer, norm)) in self.dense.iter().zip(&self.norms).enumerate() {
                let mut z = vec![0.0; rows * layer.d_output];
                match self.layout {
                    EncoderLayout::Reference => {
                        layer.forward_into(&y, rows, &mut z);
                        norm.apply(&mut z);
                        if i < last {
                            z.iter_mut().for_each(|v| *v = v.max(0.0));
                        }
                    }
                    EncoderLayout::Appendix => {
                        layer.forward_activated_into(&y, rows, &mut z, Activation::Relu);
                        norm.apply(&mut z);
                    }
                }
                y = z;
            }
            for ((cell, h), nx) in self.cells.iter().zip(carry).zip(&mut next) {
                let hd = cell.d_hidden;
                y = cell.step(&y, &h[r0 * hd..(r0 + rows) * hd], rows);
                nx.extend_from_slice(&y);
            }
            match &self.output {
                Some(o) => {
                    let mut z = vec![0.0; rows * o.d_output];
                    o.forward_activated_into(&y, rows, &mut z, Activation::Relu);
                    out.extend_from_slice(&z);
                }
                None => out.extend(y.iter().map(|v| v.max(0.0))),
            }
        }
        (next, out)
    }
}

/// The input rows `[z, a_prev]` of an encoder that reads the previous actions, for
/// `rows` (`obs` `· × d_z`, `prev_action` `· × d_a`, zeros if `None`), as
/// [`GruEncoder::embed`] concatenates them.
pub(crate) fn action_input(
    obs: &[f32],
    prev_action: Option<&[f32]>,
    rows: std::ops::Range<usize>,
    (dz, da): (usize, usize),
) -> Vec<f32> {
    let mut y = Vec::with_capacity(rows.len() * (dz + da));
    for r in rows {
        y.extend_from_slice(&obs[r * dz..(r + 1) * dz]);
        match prev_action {
            Some(a) => y.extend_from_slice(&a[r * da..(r + 1) * da]),
            None => y.extend(std::iter::repeat_n(0.0, da)),
        }
    }
    y
}

/// An [`AttentionEncoder`] as f32 data, for the SMC's and the evaluation's many beliefs:
/// the q/k/v projections as one product, each belief's attention per head as two `gemm`
/// products on strided views (scores `M × M`, then their exponentials times the values;
/// the softmax's `exp` eight values at a time), then the output
/// projection, the GELU layers, the weighted pooling and the final Dense. Through burn the
/// same forward is a chain of `[B, heads, M, M]` tensor operations, each allocating its
/// result, with a scalar `exp` per score and per GELU value.
#[derive(Debug, Clone, PartialEq)]
pub struct FrozenAttentionEncoder {
    /// `d_φ → 3A`: `[q | k | v]`.
    qkv: FrozenLinear,
    out: FrozenLinear,
    hidden: Vec<FrozenLinear>,
    final_dense: FrozenLinear,
    n_heads: usize,
}

/// Particle rows per block of [`FrozenAttentionEncoder::forward`] (whole beliefs).
const ATTENTION_ROWS: usize = 256;

impl FrozenAttentionEncoder {
    /// The current weights of `encoder`.
    pub fn new(encoder: &AttentionEncoder) -> Self {
        Self {
            qkv: FrozenLinear::side_by_side(&[
                FrozenLinear::new(&encoder.query),
                FrozenLinear::new(&encoder.key),
                FrozenLinear::new(&encoder.value),
            ]),
            out: FrozenLinear::new(&encoder.out),
            hidden: encoder.hidden.iter().map(FrozenLinear::new).collect(),
            final_dense: FrozenLinear::new(&encoder.final_dense),
            n_heads: encoder.n_heads,
        }
    }

    /// Feature width `d_φ` of a particle.
    pub fn d_feature(&self) -> usize {
        self.qkv.d_input
    }

    /// Width of the output embedding.
    pub fn output_dim(&self) -> usize {
        self.final_dense.d_output
    }

    /// As [`AttentionEncoder::forward`]: `count` beliefs of `m` particles, features
    /// `count × m × d_φ` and non-negative weights `count × m` → `count × output_dim`.
    ///
    /// # Panics
    /// If a buffer's length is not the one its shape implies.
    pub fn forward(&self, features: &[f32], weights: &[f32], count: usize, m: usize) -> Vec<f32> {
        let df = self.d_feature();
        assert_eq!(
            features.len(),
            count * m * df,
            "FrozenAttentionEncoder: features"
        );
        assert_eq!(weights.len(), count * m, "FrozenAttentionEncoder: weights");
        let width = self.out.d_input;
        let pooled_width = self.hidden.last().map_or(width, |l| l.d_output);
        let mut pooled = vec![0.0; count * pooled_width];
        let per_block = (ATTENTION_ROWS / m.max(1)).max(1);
        // One set of block buffers for the whole call, each overwritten in full by its
        // product (`gemm` writes without reading), so nothing is zero-filled per block.
        let rows_max = per_block.min(count) * m;
        let hidden_max = self.hidden.iter().map(|l| l.d_output).max().unwrap_or(0);
        let mut qkv = vec![0.0; rows_max * 3 * width];
        let mut attended = vec![0.0; rows_max * width];
        let mut x = vec![0.0; rows_max * width.max(hidden_max)];
        let mut y = x.clone();
        for b0 in (0..count).step_by(per_block) {
            let nb = per_block.min(count - b0);
            let rows = nb * m;
            let qkv = &mut qkv[..rows * 3 * width];
            self.qkv
                .forward_into(&features[b0 * m * df..(b0 + nb) * m * df], rows, qkv);
            let attended = &mut attended[..rows * width];
            self.attend(qkv, nb, m, attended);
            self.out
                .forward_into(attended, rows, &mut x[..rows * width]);
            let mut x_width = width;
            for layer in &self.hidden {
                let (input, output) = (&x[..rows * x_width], &mut y[..rows * layer.d_output]);
                layer.forward_activated_into(input, rows, output, Activation::Gelu);
                std::mem::swap(&mut x, &mut y);
                x_width = layer.d_output;
            }
            // Pooling: Σ_m (w_m / (Σ w + ε)) x_m, as the module (f32).
            for (bi, out) in pooled[b0 * pooled_width..(b0 + nb) * pooled_width]
                .chunks_exact_mut(pooled_width)
                .enumerate()
            {
                let w = &weights[(b0 + bi) * m..(b0 + bi + 1) * m];
                let total = w.iter().sum::<f32>() + POOLING_EPS as f32;
                for (j, &wj) in w.iter().enumerate() {
                    let share = wj / total;
                    let xj = &x[(bi * m + j) * pooled_width..(bi * m + j + 1) * pooled_width];
                    out.iter_mut().zip(xj).for_each(|(o, v)| *o += v * share);
                }
            }
        }
        self.final_dense.forward(&pooled, count)
    }

    /// Multi-head self-attention within each of `nb` beliefs: `qkv` holds `nb·m` rows of
    /// `[q | k | v]`; writes the heads' outputs side by side into `attended` (`nb·m × A`).
    ///
    /// Per belief and head, two products through `gemm` on strided views of `qkv` (no
    /// copies): the scores `Q_h K_hᵀ / √D` (`m × m`), and, after the softmax's
    /// exponentials, `E V_h` (`m × D`) written into the head's columns, each row then
    /// divided by its exponentials' sum.
    fn attend(&self, qkv: &[f32], nb: usize, m: usize, attended: &mut [f32]) {
        let width = self.out.d_input;
        let d = width / self.n_heads;
        let scale = 1.0 / (d as f32).sqrt();
        let stride = 3 * width;
        assert_eq!(qkv.len(), nb * m * stride, "FrozenAttentionEncoder: qkv");
        assert_eq!(
            attended.len(),
            nb * m * width,
            "FrozenAttentionEncoder: attended"
        );
        if m == 0 {
            return; // no particles, nothing attended (and no rows to chunk)
        }
        let mut scores = vec![0.0f32; m * m];
        let mut totals = vec![0.0f32; m];
        let (mi, wi, si) = (m as isize, width as isize, stride as isize);
        for bi in 0..nb {
            let base = bi * m * stride;
            for h in 0..self.n_heads {
                let (q, k, v) = (base + h * d, base + width + h * d, base + 2 * width + h * d);
                // SAFETY: rows `bi·m .. bi·m + m` of `qkv` exist (asserted above), so
                // every element `q + i·stride + c`, `k + j·stride + c` and
                // `v + j·stride + c` for `i, j < m`, `c < d` lies inside `qkv`; `scores`
                // is `m × m`; `attended`'s block `(bi·m + i)·width + h·d + c` lies inside
                // it. Destinations are unique borrows that alias no input.
                unsafe {
                    // scores[i][j] = Σ_c q[i][c] k[j][c] / √d: lhs q (m × d, row stride
                    // `stride`), rhs kᵀ (d × m: column j is key row j).
                    product_into(
                        (m, m, d),
                        (scores.as_mut_ptr(), mi),
                        (qkv.as_ptr().add(q), si),
                        (qkv.as_ptr().add(k), si, 1),
                        scale,
                    );
                }
                // The softmax's exponentials over the keys, their sums kept per query.
                for (row, total) in scores.chunks_exact_mut(m).zip(totals.iter_mut()) {
                    let max = row.iter().fold(f32::NEG_INFINITY, |a, &v| a.max(v));
                    row.iter_mut().for_each(|v| *v -= max);
                    map_lanes(row, f32x8::exp);
                    *total = lane_sum(row, |x| x);
                }
                let out = bi * m * width + h * d;
                // SAFETY: as above; the destination is the head's `m × d` block of
                // `attended` (row stride `width`).
                unsafe {
                    product_into(
                        (m, d, m),
                        (attended.as_mut_ptr().add(out), wi),
                        (scores.as_ptr(), mi),
                        (qkv.as_ptr().add(v), 1, si),
                        1.0,
                    );
                }
                for (i, total) in totals.iter().enumerate() {
                    let inv = 1.0 / total;
                    attended[out + i * width..][..d]
                        .iter_mut()
                        .for_each(|o| *o *= inv);
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The bias-and-activation loops in the version chosen for this CPU (AVX-512, AVX2 or
    /// the portable build) give exactly the definition's bits, signed zeros, subnormals,
    /// infinities and NaNs included (NaN and −0 through the ReLU give +0), on a row width
    /// that is not a multiple of any vector width.
    #[test]
    fn bias_loops_equal_the_portable_arithmetic_bit_for_bit() {
        let specials = [
            0.0,
            -0.0,
            1e-40,
            -1e-40,
            f32::INFINITY,
            f32::NEG_INFINITY,
            f32::NAN,
            f32::MAX,
            -f32::MIN_POSITIVE,
        ];
        let width = 37;
        let bias: Vec<f32> = (0..width)
            .map(|j| {
                specials
                    .get(j % 12)
                    .copied()
                    .unwrap_or(j as f32 * 0.37 - 5.0)
            })
            .collect();
        let x: Vec<f32> = (0..width * 23)
            .map(|i| {
                specials
                    .get(i % 17)
                    .copied()
                    .unwrap_or((i as f32 * 0.731).sin() * 9.0)
            })
            .collect();
        let (mut relu, mut plain) = (x.clone(), x.clone());
        add_bias_relu(&mut relu, &bias);
        add_bias(&mut plain, &bias);
        for (i, ((&v, &r), &p)) in x.iter().zip(&relu).zip(&plain).enumerate() {
            let b = bias[i % width];
            let s = v + b;
            let want = if s > 0.0 { s } else { 0.0 };
            assert_eq!(r.to_bits(), want.to_bits(), "ReLU at {i}: {v} + {b}");
            assert!(s > 0.0 || r.to_bits() == 0, "ReLU at {i}: +0 for {s}");
            assert_eq!(p.to_bits(), (v + b).to_bits(), "identity at {i}: {v} + {b}");
        }
    }

    #[test]
    fn lane_activations_match_their_definitions() {
        // A dense grid through the range where the values change, the far tails (where
        // e^{−x} overflows or underflows f32), and a length that is not a multiple of the
        // lane count, so the padded tail goes through the same code.
        let mut xs: Vec<f32> = (-1200..=1200).map(|i| i as f32 * 0.01).collect();
        xs.extend([-200.0, -90.0, -50.0, 50.0, 90.0, 200.0, 0.0, -0.0, 1e-7]);
        assert_ne!(xs.len() % LANES, 0);
        let sigmoid = |v: f64| 1.0 / (1.0 + (-v).exp());
        let c = (2.0 / std::f64::consts::PI).sqrt();
        type Case<'a> = (fn(f32x8) -> f32x8, &'a dyn Fn(f64) -> f64);
        let cases: [Case<'_>; 3] = [
            (sigmoid8, &sigmoid),
            (tanh_via_sigmoid8, &|v: f64| v.tanh()),
            (gelu_tanh8, &|v: f64| {
                0.5 * v * (1.0 + (c * (v + 0.044715 * v * v * v)).tanh())
            }),
        ];
        for (k, (lanes, exact)) in cases.into_iter().enumerate() {
            let mut ys = xs.clone();
            map_lanes(&mut ys, lanes);
            for (&x, &y) in xs.iter().zip(&ys) {
                let want = exact(x as f64);
                // f32 rounding of the result and of the intermediate e^{−x}.
                let tol = 4.0 * f32::EPSILON as f64 * want.abs().max(1.0);
                assert!(
                    (y as f64 - want).abs() <= tol,
                    "activation {k} at {x}: {y} vs {want}"
                );
            }
        }
        assert_eq!(tanh_via_sigmoid(0.5), {
            let mut v = [0.5f32];
            map_lanes(&mut v, tanh_via_sigmoid8);
            v[0]
        });
    }

    #[test]
    fn lane_sums_are_sums() {
        let v: Vec<f32> = (0..37).map(|i| i as f32 * 0.25 - 3.0).collect();
        let want: f64 = v.iter().map(|&x| x as f64).sum();
        assert!((lane_sum(&v, |x| x) as f64 - want).abs() < 1e-5);
        let sq: f64 = v.iter().map(|&x| (x as f64) * (x as f64)).sum();
        assert!((lane_sum(&v, |x| x * x) as f64 - sq).abs() < 1e-4);
        assert_eq!(lane_sum(&[], |x| x), 0.0);
    }
}
