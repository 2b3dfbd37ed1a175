//! Inference snapshots of the Dense blocks, for hot loops that evaluate a fixed network on
//! many rows (DualSMC's planner: two critic passes of up to `P × M = 1024` rows at every
//! depth of every call).
//!
//! A snapshot copies the weights out of burn into f32 row-major matrices and evaluates
//! them with the `gemm` crate — the kernels the Flex backend itself calls — then adds
//! the bias and applies the activation in one pass over each output row block. Through burn the same forward allocates and zero-fills every
//! output, adds the bias and applies the activation as separate passes, and lets each
//! product spread over the thread pool; in the planner that bookkeeping was a quarter of
//! the time. A snapshot is single-threaded: callers split rows over threads themselves.
//!
//! Values agree with the module's forward to f32 rounding (the same products, summed by
//! the same kernels; tested against [`Mlp::forward`]); a snapshot does not follow later
//! changes to the module and carries no gradients.

use super::blocks::{Activation, Mlp};
use burn::nn::Linear;
use burn::prelude::*;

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

fn f32_values<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data()
        .convert::<f32>()
        .try_into_vec::<f32>()
        .expect("data converted to f32 reads back as f32")
}

impl FrozenLinear {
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
        let mut weight = Vec::with_capacity(d_input * d_output);
        for r in 0..d_input {
            for l in layers {
                weight.extend_from_slice(&l.weight[r * l.d_output..(r + 1) * l.d_output]);
            }
        }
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
        // `out` does not alias the inputs (it is a unique borrow). With `read_dst` off,
        // gemm writes `out = 1 · x W` without reading it.
        unsafe {
            gemm::gemm(
                n,
                self.d_output,
                self.d_input,
                out.as_mut_ptr(),
                1,
                d_out,
                false,
                x.as_ptr(),
                1,
                k,
                self.weight.as_ptr(),
                1,
                d_out,
                0.0f32,
                1.0f32,
                false,
                false,
                false,
                gemm::Parallelism::None,
            );
        }
        for row in out.chunks_exact_mut(self.d_output) {
            let pairs = row.iter_mut().zip(&self.bias);
            match activation {
                Activation::Relu => pairs.for_each(|(v, b)| *v = (*v + b).max(0.0)),
                Activation::Gelu => pairs.for_each(|(v, b)| *v = gelu_tanh(*v + b)),
                Activation::Tanh => pairs.for_each(|(v, b)| *v = (*v + b).tanh()),
                Activation::Identity => pairs.for_each(|(v, b)| *v += b),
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

/// GELU, tanh approximation, as [`super::blocks::gelu_tanh`]: `x·σ(2√(2/π)(x + 0.044715x³))`.
fn gelu_tanh(x: f32) -> f32 {
    const TWO_SQRT_2_OVER_PI: f32 =
        2.0 * std::f32::consts::FRAC_2_SQRT_PI * std::f32::consts::FRAC_1_SQRT_2;
    x / (1.0 + (-(x * (x * x * 0.044715 + 1.0) * TWO_SQRT_2_OVER_PI)).exp())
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
