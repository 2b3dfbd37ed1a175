//! Hand-written training passes of the networks, where burn's autodiff spends about as
//! long on its bookkeeping as on the products (`baselines/examples/dvrl_matmul_bound.rs`),
//! or, stepping a GRU through time, longer: the SAC baselines' updates (DVRL's belief
//! actor and twin critic, SLAC's GRU actor) and P3O's pathwise fit of the recurrent
//! policy ([`GradRecurrentPolicy`], `fit_gradients`; [`Gradients`] picks the path).
//!
//! A pass copies a module's weights out once ([`FrozenLinear`]), keeps every layer's
//! output, and runs the backward pass by hand: a layer `y = act(x W + b)` takes
//! `g ← g ⊙ act'(y)`, `∂W = xᵀ g`, `∂b = Σ_rows g`, `∂x = g Wᵀ`, each product one `gemm`
//! call on the stored buffers (transposes read through strides, [`matmul_new`]). The
//! gradients go to the optimiser as burn [`GradientsParams`] under the parameters' ids, so
//! the same [`super::optim::Adam`] takes the step.
//!
//! * [`GradDense`], [`GradMlp`]: Dense layers and MLPs (identity and ReLU activations,
//!   whose derivative is read off the output: `y > 0`);
//! * [`GradLayerNorm`]: `∂x = (ĝ − mean ĝ − x̂ · mean(ĝ x̂))/σ` with `ĝ = g γ`;
//! * [`GradGruCell`], [`GradGruEncoder`]: whole sequences from the zero state, time-major,
//!   back-propagated through time (the gates' and the candidate's pre-activation
//!   gradients per step, the recurrent products one per step, the weight gradients one
//!   product over all steps).
//!
//! The values and gradients agree with burn's autodiff to f32 rounding (tested here
//! against `loss.backward()`, and in `baselines/tests/networks.rs` on the baselines'
//! losses).

use super::blocks::{Activation, EncoderLayout, GruCell, GruEncoder, Mlp};
use super::data::{ActionTargets, NetError, Paths, check};
use super::frozen::{
    FrozenLayerNorm, FrozenLinear, Stored, action_input, f32_values, gru_elementwise, matmul,
    matmul_new,
};
use super::policies::RecurrentPolicy;
use burn::module::ParamId;
use burn::nn::{LayerNorm, Linear};
use burn::optim::GradientsParams;
use burn::prelude::*;
use envs::pomdp::HALF_LN_2PI;

/// How a gradient step computes its gradients: the P3O fit of the recurrent policy
/// (`p3o.fit_gradients`) and the SAC steps of DVRL and SLAC (`<baseline>.gradients`).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Gradients {
    /// Hand-written passes over the same weights (this module); the default.
    #[default]
    Fused,
    /// burn's autodiff on the modules (`loss.backward()`).
    Autodiff,
}

/// Gradients of f32 parameters, gathered by hand and handed over as [`GradientsParams`].
#[derive(Debug, Default)]
pub struct Grads {
    parts: Vec<(ParamId, Vec<f32>, Vec<usize>)>,
}

impl Grads {
    /// No gradient yet.
    pub fn new() -> Self {
        Self::default()
    }

    /// Record `values` (row-major, of `shape`) as the gradient of parameter `id`.
    ///
    /// # Panics
    /// If the length is not the shape's, or `id` already has a gradient.
    pub fn add(&mut self, id: ParamId, values: Vec<f32>, shape: Vec<usize>) {
        assert_eq!(
            values.len(),
            shape.iter().product::<usize>(),
            "Grads: gradient of parameter {id} does not fit its shape"
        );
        assert!(
            self.parts.iter().all(|(i, _, _)| *i != id),
            "Grads: parameter {id} has two gradients"
        );
        self.parts.push((id, values, shape));
    }

    /// Number of parameters with a gradient.
    pub fn len(&self) -> usize {
        self.parts.len()
    }

    /// Whether no parameter has a gradient.
    pub fn is_empty(&self) -> bool {
        self.parts.is_empty()
    }

    /// Each parameter's id and gradient values, in the order recorded.
    pub fn into_values(self) -> impl Iterator<Item = (ParamId, Vec<f32>)> {
        self.parts.into_iter().map(|(id, values, _)| (id, values))
    }

    /// The gradients as burn's container, tensors on `device`.
    ///
    /// # Panics
    /// If a gradient is neither of rank 1 nor 2 (Dense layers have no other).
    pub fn into_params(self, device: &Device) -> GradientsParams {
        let mut out = GradientsParams::new();
        for (id, values, shape) in self.parts {
            let data = TensorData::new(values, shape.clone());
            match shape.len() {
                1 => out.register(id, Tensor::<1>::from_data(data, device)),
                2 => out.register(id, Tensor::<2>::from_data(data, device)),
                r => panic!("Grads: parameter {id} has rank {r}"),
            }
        }
        out
    }
}

/// A Dense layer `y = x W + b` with its parameter ids, for hand-written training passes.
#[derive(Debug, Clone)]
pub struct GradDense {
    layer: FrozenLinear,
    weight_id: ParamId,
    bias_id: Option<ParamId>,
}

/// One parameter of a hand-written pass's f32 copy, to be changed in place (Adam, the
/// Polyak blend): its id, values (row-major) and shape.
#[derive(Debug)]
pub struct ParamSlot<'a> {
    /// The parameter's id in the module the copy was taken from.
    pub id: ParamId,
    /// Its values.
    pub values: &'a mut [f32],
    /// Its shape.
    pub shape: Vec<usize>,
}

impl GradDense {
    /// The layer's parameters (weight, then bias if it has one), to change in place.
    pub fn params_mut<'a>(&'a mut self, out: &mut Vec<ParamSlot<'a>>) {
        let (d_in, d_out) = (self.d_input(), self.d_output());
        let (weight_id, bias_id) = (self.weight_id, self.bias_id);
        let (w, b) = self.layer.values_mut();
        out.push(ParamSlot {
            id: weight_id,
            values: w,
            shape: vec![d_in, d_out],
        });
        if let Some(id) = bias_id {
            out.push(ParamSlot {
                id,
                values: b,
                shape: vec![d_out],
            });
        }
    }

    /// The layer's parameters (weight, then bias if it has one): id, values and shape.
    pub fn params<'a>(&'a self, out: &mut Vec<(ParamId, &'a [f32], Vec<usize>)>) {
        let (d_in, d_out) = (self.d_input(), self.d_output());
        let (w, b) = self.layer.values();
        out.push((self.weight_id, w, vec![d_in, d_out]));
        if let Some(id) = self.bias_id {
            out.push((id, b, vec![d_out]));
        }
    }

    /// The current weights of `layer`.
    pub fn new(layer: &Linear) -> Self {
        Self {
            layer: FrozenLinear::new(layer),
            weight_id: layer.weight.id,
            bias_id: layer.bias.as_ref().map(|b| b.id),
        }
    }

    /// Input features.
    pub fn d_input(&self) -> usize {
        self.layer.d_input()
    }

    /// Output features.
    pub fn d_output(&self) -> usize {
        self.layer.d_output()
    }

    /// `act(x W + b)` of `n` rows (`n × d_input` → `n × d_output`).
    ///
    /// # Panics
    /// If `x.len() != n × d_input`.
    pub fn forward(&self, x: &[f32], n: usize, activation: Activation) -> Vec<f32> {
        self.layer.forward_activated(x, n, activation)
    }

    /// Record `∂W = xᵀ g` and `∂b = Σ_rows g` for the layer's input `x` (`n × d_input`)
    /// and the gradient `g` of its pre-activation output (`n × d_output`).
    ///
    /// # Panics
    /// If a length does not fit.
    pub fn param_grads(&self, x: &[f32], g: &[f32], n: usize, grads: &mut Grads) {
        let (d_in, d_out) = (self.d_input(), self.d_output());
        let dw = matmul_new((d_in, d_out, n), (x, Stored::Transposed), (g, Stored::AsIs));
        grads.add(self.weight_id, dw, vec![d_in, d_out]);
        if let Some(id) = self.bias_id {
            let mut db = vec![0.0; d_out];
            for row in g.chunks_exact(d_out.max(1)) {
                db.iter_mut().zip(row).for_each(|(s, v)| *s += v);
            }
            grads.add(id, db, vec![d_out]);
        }
    }

    /// `∂x = g Wᵀ` (`n × d_input`) for the gradient `g` of the pre-activation output.
    ///
    /// # Panics
    /// If `g.len() != n × d_output`.
    pub fn input_grad(&self, g: &[f32], n: usize) -> Vec<f32> {
        let (d_in, d_out) = (self.d_input(), self.d_output());
        matmul_new(
            (n, d_in, d_out),
            (g, Stored::AsIs),
            (self.layer.weight(), Stored::Transposed),
        )
    }
}

/// `g ← g ⊙ act'(y)` for a layer's output `y`: ReLU passes where `y > 0`.
fn through_activation(g: &mut [f32], y: &[f32], activation: Activation) {
    match activation {
        Activation::Identity => {}
        Activation::Relu => g
            .iter_mut()
            .zip(y)
            .for_each(|(g, &y)| *g = if y > 0.0 { *g } else { 0.0 }),
        other => panic!("hand-written training passes support ReLU and identity, not {other:?}"),
    }
}

/// An [`Mlp`] for hand-written training passes: its hidden layers with the Mlp's
/// activation (ReLU or the identity), the output linear, or with ReLU when the caller
/// applies one after it (the SAC decoder's trunk).
#[derive(Debug, Clone)]
pub struct GradMlp {
    layers: Vec<GradDense>,
    hidden_activation: Activation,
    output_activation: Activation,
}

impl GradMlp {
    /// Every layer's parameters, in order, to change in place.
    pub fn params_mut<'a>(&'a mut self, out: &mut Vec<ParamSlot<'a>>) {
        self.layers.iter_mut().for_each(|l| l.params_mut(out));
    }

    /// Every layer's parameters, in order.
    pub fn params<'a>(&'a self, out: &mut Vec<(ParamId, &'a [f32], Vec<usize>)>) {
        self.layers.iter().for_each(|l| l.params(out));
    }

    /// The current weights of `mlp`, with `output_activation` after its last layer.
    ///
    /// # Panics
    /// If the hidden or output activation is not ReLU or the identity.
    pub fn new(mlp: &Mlp, output_activation: Activation) -> Self {
        for a in [mlp.activation, output_activation] {
            assert!(
                matches!(a, Activation::Relu | Activation::Identity),
                "hand-written training passes support ReLU and identity, not {a:?}"
            );
        }
        Self {
            layers: mlp.layers.iter().map(GradDense::new).collect(),
            hidden_activation: mlp.activation,
            output_activation,
        }
    }

    /// Input features.
    pub fn d_input(&self) -> usize {
        self.layers[0].d_input()
    }

    /// Output features.
    pub fn d_output(&self) -> usize {
        self.layers[self.layers.len() - 1].d_output()
    }

    fn activation(&self, layer: usize) -> Activation {
        if layer + 1 == self.layers.len() {
            self.output_activation
        } else {
            self.hidden_activation
        }
    }

    /// Every layer's (activated) output for `n` rows `x`; the last is the network's.
    ///
    /// # Panics
    /// If `x.len() != n × d_input`.
    pub fn forward(&self, x: &[f32], n: usize) -> Vec<Vec<f32>> {
        let mut outs: Vec<Vec<f32>> = Vec::with_capacity(self.layers.len());
        for (i, layer) in self.layers.iter().enumerate() {
            let input = outs.last().map_or(x, |v| v.as_slice());
            let y = layer.forward(input, n, self.activation(i));
            outs.push(y);
        }
        outs
    }

    /// The backward pass of [`GradMlp::forward`]'s `outs` on input `x`, from the gradient
    /// `g` of the last output: every parameter's gradient into `grads` (if given), and the
    /// input gradient `∂x` (`n × d_input`) if `want_input`.
    ///
    /// # Panics
    /// If a length does not fit.
    pub fn backward(
        &self,
        x: &[f32],
        outs: &[Vec<f32>],
        mut g: Vec<f32>,
        n: usize,
        mut grads: Option<&mut Grads>,
        want_input: bool,
    ) -> Option<Vec<f32>> {
        assert_eq!(outs.len(), self.layers.len(), "GradMlp: one output a layer");
        for (i, layer) in self.layers.iter().enumerate().rev() {
            through_activation(&mut g, &outs[i], self.activation(i));
            let input = if i == 0 { x } else { &outs[i - 1] };
            if let Some(grads) = grads.as_deref_mut() {
                layer.param_grads(input, &g, n, grads);
            }
            if i == 0 && !want_input {
                return None;
            }
            g = layer.input_grad(&g, n);
        }
        Some(g)
    }
}

// ----- LayerNorm and the GRU history encoder -------------------------------------------

/// A LayerNorm over the last axis for hand-written training passes (the biased variance,
/// ε as the blocks build it, like [`FrozenLayerNorm`]).
#[derive(Debug, Clone)]
pub struct GradLayerNorm {
    norm: FrozenLayerNorm,
    gamma_id: ParamId,
    beta_id: Option<ParamId>,
}

/// What [`GradLayerNorm::forward`] keeps for the backward pass.
#[derive(Debug, Clone)]
pub struct NormPass {
    /// `x̂ = (x − mean)/√(var + ε)`, `n × d`.
    x_hat: Vec<f32>,
    /// `1/√(var + ε)` of every row.
    inv_std: Vec<f32>,
}

impl GradLayerNorm {
    /// The current scale and bias of `norm`.
    pub fn new(norm: &LayerNorm) -> Self {
        Self {
            norm: FrozenLayerNorm::new(norm),
            gamma_id: norm.gamma.id,
            beta_id: norm.beta.as_ref().map(|b| b.id),
        }
    }

    /// Width `d`.
    pub fn d(&self) -> usize {
        self.norm.gamma.len()
    }

    /// `x̂ γ + β` of every row of `x` (rows of `d` values).
    pub fn forward(&self, x: &[f32]) -> (Vec<f32>, NormPass) {
        let d = self.d();
        let (gamma, beta) = (&self.norm.gamma, &self.norm.beta);
        let mut x_hat = Vec::with_capacity(x.len());
        let mut y = Vec::with_capacity(x.len());
        let mut inv_std = Vec::with_capacity(x.len() / d.max(1));
        for row in x.chunks_exact(d) {
            let mean = row.iter().sum::<f32>() / d as f32;
            let var = row.iter().map(|v| (v - mean) * (v - mean)).sum::<f32>() / d as f32;
            let inv = 1.0 / (var + self.norm.epsilon).sqrt();
            inv_std.push(inv);
            for ((v, g), b) in row.iter().zip(gamma).zip(beta) {
                let h = (v - mean) * inv;
                x_hat.push(h);
                y.push(h * g + b);
            }
        }
        (y, NormPass { x_hat, inv_std })
    }

    /// The backward pass from the gradient `g` of the output: `∂γ = Σ g ⊙ x̂`, `∂β = Σ g`
    /// into `grads`, and the input gradient
    /// `∂x = (ĝ − mean(ĝ) − x̂ · mean(ĝ ⊙ x̂)) / √(var + ε)` with `ĝ = g ⊙ γ`.
    pub fn backward(&self, pass: &NormPass, g: &[f32], grads: &mut Grads) -> Vec<f32> {
        let d = self.d();
        assert_eq!(g.len(), pass.x_hat.len(), "GradLayerNorm: gradient length");
        let (mut d_gamma, mut d_beta) = (vec![0.0f32; d], vec![0.0f32; d]);
        let mut dx = Vec::with_capacity(g.len());
        let mut g_hat = vec![0.0f32; d];
        for ((gr, xr), &inv) in g
            .chunks_exact(d)
            .zip(pass.x_hat.chunks_exact(d))
            .zip(&pass.inv_std)
        {
            let (mut mean_g, mut mean_gx) = (0.0f32, 0.0f32);
            for i in 0..d {
                d_gamma[i] += gr[i] * xr[i];
                d_beta[i] += gr[i];
                g_hat[i] = gr[i] * self.norm.gamma[i];
                mean_g += g_hat[i];
                mean_gx += g_hat[i] * xr[i];
            }
            let (mean_g, mean_gx) = (mean_g / d as f32, mean_gx / d as f32);
            dx.extend((0..d).map(|i| (g_hat[i] - mean_g - xr[i] * mean_gx) * inv));
        }
        grads.add(self.gamma_id, d_gamma, vec![d]);
        if let Some(id) = self.beta_id {
            grads.add(id, d_beta, vec![d]);
        }
        dx
    }
}

/// A [`GruCell`] for hand-written training passes over whole sequences, stored
/// time-major (`row = k·B + b` for step `k` of sequence `b`), from the zero state.
#[derive(Debug, Clone)]
pub struct GradGruCell {
    input: GradDense,
    gates: GradDense,
    candidate: GradDense,
    /// `H → 3H`: the recurrent transforms of `r`, `u` and `n` in one product.
    hidden: FrozenLinear,
    d_hidden: usize,
}

/// What [`GradGruCell::forward_sequence`] keeps for the backward pass (`steps · B × H`
/// each, time-major).
#[derive(Debug, Clone)]
pub struct GruPass {
    r: Vec<f32>,
    u: Vec<f32>,
    n: Vec<f32>,
    /// `W_hn h + b_hn`.
    gn: Vec<f32>,
    /// The states `h_k`, the cell's output.
    pub h: Vec<f32>,
}

impl GradGruCell {
    /// The current weights of `cell`.
    pub fn new(cell: &GruCell) -> Self {
        let (gates, candidate) = (
            GradDense::new(&cell.hidden_gates),
            GradDense::new(&cell.hidden_candidate),
        );
        Self {
            input: GradDense::new(&cell.input),
            hidden: FrozenLinear::side_by_side(&[gates.layer.clone(), candidate.layer.clone()]),
            gates,
            candidate,
            d_hidden: cell.d_hidden,
        }
    }

    /// Hidden size `H`.
    pub fn d_hidden(&self) -> usize {
        self.d_hidden
    }

    /// The cell over `steps` steps of `batch` sequences from the zero state: input `y`
    /// (`steps · batch × in`, time-major) → every state, as [`GruCell::forward`] steps.
    pub fn forward_sequence(&self, y: &[f32], batch: usize, steps: usize) -> GruPass {
        let hd = self.d_hidden;
        let rows = batch * steps;
        let x = self.input.forward(y, rows, Activation::Identity);
        let len = rows * hd;
        let mut pass = GruPass {
            r: vec![0.0; len],
            u: vec![0.0; len],
            n: vec![0.0; len],
            gn: vec![0.0; len],
            h: vec![0.0; len],
        };
        let zero = vec![0.0f32; batch * hd];
        for k in 0..steps {
            let block = k * batch * hd..(k + 1) * batch * hd;
            let g = {
                let h_prev = if k == 0 {
                    &zero[..]
                } else {
                    &pass.h[block.start - batch * hd..block.start]
                };
                self.hidden.forward(h_prev, batch)
            };
            for b in 0..batch {
                let row = k * batch + b;
                let (xr, gr) = (
                    &x[row * 3 * hd..(row + 1) * 3 * hd],
                    &g[b * 3 * hd..(b + 1) * 3 * hd],
                );
                let o = row * hd;
                // The recurrent transform into the pass's buffers, the gates and the
                // candidate computed there in place.
                pass.r[o..o + hd].copy_from_slice(&gr[..hd]);
                pass.u[o..o + hd].copy_from_slice(&gr[hd..2 * hd]);
                pass.n[o..o + hd].copy_from_slice(&gr[2 * hd..]);
                pass.gn[o..o + hd].copy_from_slice(&gr[2 * hd..]);
                let (done, now) = pass.h.split_at_mut(o);
                let h_prev = (k > 0).then(|| &done[o - batch * hd..o - batch * hd + hd]);
                gru_elementwise(
                    xr,
                    (
                        &mut pass.r[o..o + hd],
                        &mut pass.u[o..o + hd],
                        &mut pass.n[o..o + hd],
                    ),
                    h_prev,
                    &mut now[..hd],
                );
            }
        }
        pass
    }

    /// Back-propagation through time of [`Self::forward_sequence`]'s `pass` on input `y`,
    /// from the gradient `g_h` of every state (`steps · batch × H`): every parameter's
    /// gradient into `grads`, and the input gradient (`steps · batch × in`) if
    /// `want_input`.
    pub fn backward_sequence(
        &self,
        y: &[f32],
        pass: &GruPass,
        g_h: &[f32],
        (batch, steps): (usize, usize),
        grads: &mut Grads,
        want_input: bool,
    ) -> Option<Vec<f32>> {
        let hd = self.d_hidden;
        let rows = batch * steps;
        assert_eq!(g_h.len(), rows * hd, "GradGruCell: state gradient length");
        // Pre-activation gradients of the input transform [r | u | n] and of the
        // recurrent one [r | u | W_hn h + b_hn].
        let mut dx = vec![0.0f32; rows * 3 * hd];
        let mut dg = vec![0.0f32; rows * 3 * hd];
        let mut carry = vec![0.0f32; batch * hd];
        for k in (0..steps).rev() {
            let mut next_carry = vec![0.0f32; batch * hd];
            for b in 0..batch {
                let row = k * batch + b;
                let o = row * hd;
                for i in 0..hd {
                    let g = g_h[o + i] + carry[b * hd + i];
                    let (r, u, n, gn) =
                        (pass.r[o + i], pass.u[o + i], pass.n[o + i], pass.gn[o + i]);
                    let h_prev = if k == 0 {
                        0.0
                    } else {
                        pass.h[o - batch * hd + i]
                    };
                    let dn = g * (1.0 - u);
                    let du = g * (h_prev - n);
                    next_carry[b * hd + i] = g * u;
                    let dan = dn * (1.0 - n * n);
                    let dar = dan * gn * r * (1.0 - r);
                    let dau = du * u * (1.0 - u);
                    let base = row * 3 * hd;
                    dx[base + i] = dar;
                    dx[base + hd + i] = dau;
                    dx[base + 2 * hd + i] = dan;
                    dg[base + i] = dar;
                    dg[base + hd + i] = dau;
                    dg[base + 2 * hd + i] = dan * r;
                }
            }
            if k > 0 {
                let block = &dg[k * batch * 3 * hd..(k + 1) * batch * 3 * hd];
                matmul(
                    &mut next_carry,
                    (batch, hd, 3 * hd),
                    (block, Stored::AsIs),
                    (self.hidden.weight(), Stored::Transposed),
                    true,
                );
            }
            carry = next_carry;
        }
        // ∂W_h = Σ_k h_{k−1}ᵀ dG_k: the zero state at k = 0 adds nothing.
        let tail = (steps.max(1) - 1) * batch;
        let dw = matmul_new(
            (hd, 3 * hd, tail),
            (&pass.h[..tail * hd], Stored::Transposed),
            (&dg[batch * 3 * hd..], Stored::AsIs),
        );
        let (mut d_gates, mut d_cand) =
            (Vec::with_capacity(hd * 2 * hd), Vec::with_capacity(hd * hd));
        for row in dw.chunks_exact(3 * hd) {
            d_gates.extend_from_slice(&row[..2 * hd]);
            d_cand.extend_from_slice(&row[2 * hd..]);
        }
        grads.add(self.gates.weight_id, d_gates, vec![hd, 2 * hd]);
        grads.add(self.candidate.weight_id, d_cand, vec![hd, hd]);
        if let Some(id) = self.candidate.bias_id {
            let mut db = vec![0.0f32; hd];
            for row in dg.chunks_exact(3 * hd) {
                db.iter_mut().zip(&row[2 * hd..]).for_each(|(s, v)| *s += v);
            }
            grads.add(id, db, vec![hd]);
        }
        self.input.param_grads(y, &dx, rows, grads);
        want_input.then(|| self.input.input_grad(&dx, rows))
    }
}

/// A [`GruEncoder`] for hand-written training passes over whole sequences from the zero
/// carry (both layouts), time-major (`row = k·B + b`).
#[derive(Debug, Clone)]
pub struct GradGruEncoder {
    dense: Vec<GradDense>,
    norms: Vec<GradLayerNorm>,
    cells: Vec<GradGruCell>,
    output: Option<GradDense>,
    layout: EncoderLayout,
    uses_action: bool,
    d_obs: usize,
    d_action: usize,
}

/// What [`GradGruEncoder::forward_sequence`] keeps for the backward pass.
#[derive(Debug, Clone)]
pub struct EncoderPass {
    /// The input of every Dense layer (the first: the observations, with the previous
    /// actions if the encoder reads them).
    dense_in: Vec<Vec<f32>>,
    /// `Appendix`: the ReLU outputs before each LayerNorm.
    relu: Vec<Vec<f32>>,
    norms: Vec<NormPass>,
    /// The embedding (the first cell's input).
    embedded: Vec<f32>,
    cells: Vec<GruPass>,
    /// The encoder's output (`steps · B × output_dim`).
    pub out: Vec<f32>,
    batch: usize,
    steps: usize,
}

impl GradGruEncoder {
    /// The current weights of `encoder`.
    pub fn new(encoder: &GruEncoder) -> Self {
        Self {
            dense: encoder.dense.iter().map(GradDense::new).collect(),
            norms: encoder.norms.iter().map(GradLayerNorm::new).collect(),
            cells: encoder.cells.iter().map(GradGruCell::new).collect(),
            output: encoder.output.as_ref().map(GradDense::new),
            layout: encoder.layout,
            uses_action: encoder.uses_action,
            d_obs: encoder.d_obs,
            d_action: encoder.d_action,
        }
    }

    /// Width of the output.
    pub fn output_dim(&self) -> usize {
        match &self.output {
            Some(o) => o.d_output(),
            None => self.cells.last().map_or(0, |c| c.d_hidden),
        }
    }

    /// The encoder over `steps` steps of `batch` sequences from the zero carry, as
    /// [`GruEncoder::forward_sequence`]: observations `steps · batch × d_z` and (read by
    /// an encoder that reads them only; zeros if `None`) previous actions `steps · batch × d_a`,
    /// both time-major. The output is [`EncoderPass::out`].
    ///
    /// # Panics
    /// If a length does not fit.
    pub fn forward_sequence(
        &self,
        obs: &[f32],
        prev_action: Option<&[f32]>,
        batch: usize,
        steps: usize,
    ) -> EncoderPass {
        let rows = batch * steps;
        let (dz, da) = (self.d_obs, self.d_action);
        assert_eq!(obs.len(), rows * dz, "GradGruEncoder: observation length");
        let mut y = if self.uses_action {
            action_input(obs, prev_action, 0..rows, (dz, da))
        } else {
            obs.to_vec()
        };
        let last = self.dense.len() - 1;
        let (mut dense_in, mut relu, mut norms) = (Vec::new(), Vec::new(), Vec::new());
        for (i, (layer, norm)) in self.dense.iter().zip(&self.norms).enumerate() {
            let (z, pass) = match self.layout {
                EncoderLayout::Reference => {
                    let (mut z, pass) =
                        norm.forward(&layer.forward(&y, rows, Activation::Identity));
                    if i < last {
                        z.iter_mut().for_each(|v| *v = v.max(0.0));
                    }
                    (z, pass)
                }
                EncoderLayout::Appendix => {
                    let a = layer.forward(&y, rows, Activation::Relu);
                    let out = norm.forward(&a);
                    relu.push(a);
                    out
                }
            };
            dense_in.push(std::mem::replace(&mut y, z));
            norms.push(pass);
        }
        let mut cells: Vec<GruPass> = Vec::with_capacity(self.cells.len());
        for cell in &self.cells {
            let input = cells.last().map_or(&y[..], |p| &p.h[..]);
            let pass = cell.forward_sequence(input, batch, steps);
            cells.push(pass);
        }
        let h = &cells.last().expect("the encoder has cells").h;
        let out = match &self.output {
            Some(o) => o.forward(h, rows, Activation::Relu),
            None => h.iter().map(|v| v.max(0.0)).collect(),
        };
        EncoderPass {
            dense_in,
            relu,
            norms,
            embedded: y,
            cells,
            out,
            batch,
            steps,
        }
    }

    /// The backward pass of `pass` from the gradient `g_out` of its output: every
    /// parameter's gradient into `grads` (the input's is not needed by any caller).
    ///
    /// # Panics
    /// If a length does not fit.
    pub fn backward(&self, pass: &EncoderPass, mut g: Vec<f32>, grads: &mut Grads) {
        let (batch, steps) = (pass.batch, pass.steps);
        let rows = batch * steps;
        assert_eq!(
            g.len(),
            pass.out.len(),
            "GradGruEncoder: output gradient length"
        );
        through_activation(&mut g, &pass.out, Activation::Relu);
        let last_h = &pass.cells.last().expect("the encoder has cells").h;
        if let Some(o) = &self.output {
            o.param_grads(last_h, &g, rows, grads);
            g = o.input_grad(&g, rows);
        }
        for (l, cell) in self.cells.iter().enumerate().rev() {
            let input = if l == 0 {
                &pass.embedded[..]
            } else {
                &pass.cells[l - 1].h[..]
            };
            g = cell
                .backward_sequence(input, &pass.cells[l], &g, (batch, steps), grads, true)
                .expect("the input gradient was asked for");
        }
        let last = self.dense.len() - 1;
        for (i, (layer, norm)) in self.dense.iter().zip(&self.norms).enumerate().rev() {
            let g_pre = match self.layout {
                EncoderLayout::Reference => {
                    if i < last {
                        // The ReLU after the norm passed where its output (the next
                        // layer's input) is positive.
                        through_activation(&mut g, &pass.dense_in[i + 1], Activation::Relu);
                    }
                    norm.backward(&pass.norms[i], &g, grads)
                }
                EncoderLayout::Appendix => {
                    let mut g_a = norm.backward(&pass.norms[i], &g, grads);
                    through_activation(&mut g_a, &pass.relu[i], Activation::Relu);
                    g_a
                }
            };
            layer.param_grads(&pass.dense_in[i], &g_pre, rows, grads);
            if i > 0 {
                g = layer.input_grad(&g_pre, rows);
            }
        }
    }
}

// ----- the recurrent policy's pathwise fit --------------------------------------------

/// The recurrent policy (GRU encoder, decoder MLP, free log-std `ρ`) for hand-written
/// training passes: the pathwise fit's loss (P3O.md §9.1,
/// `−(1/B) Σ_b Σ_{k=0}^{T−1} log π(A[k+1,b] | Z[0..k,b])`) and its gradient, as
/// [`RecurrentPolicy::sequence_log_likelihood`] computes the loss.
#[derive(Debug, Clone)]
pub struct GradRecurrentPolicy {
    encoder: GradGruEncoder,
    decoder: GradMlp,
    log_std: Vec<f32>,
    log_std_id: ParamId,
    squashed: bool,
}

impl GradRecurrentPolicy {
    /// The current weights of `policy`.
    pub fn new(policy: &RecurrentPolicy) -> Self {
        Self {
            encoder: GradGruEncoder::new(&policy.encoder),
            decoder: GradMlp::new(&policy.decoder, Activation::Identity),
            log_std: f32_values(policy.log_std.val()),
            log_std_id: policy.log_std.id,
            squashed: policy.squashed,
        }
    }

    /// `weight` times the loss on `paths`, with its gradient added to `grads` (every
    /// parameter's, `ρ`'s included).
    ///
    /// # Errors
    /// The shape errors of the autodiff path ([`ActionTargets::new`]; widths that do not
    /// fit the policy's).
    pub fn loss_grads(
        &self,
        paths: &Paths,
        weight: f64,
        grads: &mut Grads,
    ) -> Result<f64, NetError> {
        let (b, t, dz, da) = (paths.count, paths.steps(), paths.obs_dim, paths.action_dim);
        check("action dimension", self.log_std.len(), da)?;
        check("observation dimension", self.encoder.d_obs, dz)?;
        let rows = b * t;
        // Slot-major buffers are time-major rows `k·B + b` already: slots 0..T−1 of the
        // observations and previous actions, slots 1..T of the targets.
        let to_f32 = |v: &[f64]| -> Vec<f32> { v.iter().map(|&x| x as f32).collect() };
        let obs = to_f32(&paths.observations[..rows * dz]);
        let prev = to_f32(&paths.actions[..rows * da]);
        let targets =
            ActionTargets::new(&paths.actions[b * da..(rows + b) * da], da, self.squashed)?;
        let pass = self.encoder.forward_sequence(&obs, Some(&prev), b, t);
        let outs = self.decoder.forward(&pass.out, rows);
        let mean = outs.last().expect("the decoder has layers");
        let scale = weight / b as f64;
        let inv_var: Vec<f64> = self
            .log_std
            .iter()
            .map(|&r| (-2.0 * r as f64).exp())
            .collect();
        let mut log_lik = 0.0;
        let mut g_mean = vec![0.0f32; rows * da];
        let mut g_rho = vec![0.0f64; da];
        for r in 0..rows {
            for i in 0..da {
                let j = r * da + i;
                let diff = targets.pre_images[j] - mean[j] as f64;
                let rho = self.log_std[i] as f64;
                let z2 = diff * diff * inv_var[i];
                log_lik += -0.5 * z2 - rho;
                // ∂(−log π)/∂μ = −(x − μ)/σ², ∂(−log π)/∂ρ = 1 − (x − μ)²/σ².
                g_mean[j] = (-scale * diff * inv_var[i]) as f32;
                g_rho[i] += scale * (1.0 - z2);
            }
            log_lik -= HALF_LN_2PI * da as f64 + targets.log_det[r];
        }
        let g_e = self
            .decoder
            .backward(&pass.out, &outs, g_mean, rows, Some(grads), true)
            .expect("the input gradient was asked for");
        self.encoder.backward(&pass, g_e, grads);
        grads.add(
            self.log_std_id,
            g_rho.into_iter().map(|v| v as f32).collect(),
            vec![da],
        );
        Ok(-scale * log_lik)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nets::MlpConfig;
    use crate::nets::data::to_f64_vec;
    use burn::module::{Module, ModuleVisitor, Param};

    /// Every parameter's gradient in `ours` against autodiff's `want`, to `tol` relative
    /// to the parameter's largest gradient (and 1e-7 absolute); the number checked.
    fn check_param_grads<M: Module>(
        module: &M,
        want: &burn::tensor::Gradients,
        ours: &GradientsParams,
        tol: f64,
    ) -> usize {
        struct Check<'a>(&'a burn::tensor::Gradients, &'a GradientsParams, f64, usize);
        impl ModuleVisitor for Check<'_> {
            fn visit_float<const D: usize>(&mut self, p: &Param<Tensor<D>>) {
                let want = to_f64_vec(p.val().grad(self.0).expect("autodiff gradient"));
                let got = to_f64_vec(self.1.get::<D>(p.id).expect("hand-written gradient"));
                assert_eq!(got.len(), want.len(), "parameter {}", p.id);
                let scale = want.iter().fold(0.0f64, |a, v| a.max(v.abs()));
                for (u, v) in got.iter().zip(&want) {
                    assert!(
                        (u - v).abs() <= self.2 * scale + 1e-7,
                        "parameter {} (largest gradient {scale}): {u} vs {v}",
                        p.id
                    );
                }
                self.3 += 1;
            }
        }
        let mut check = Check(want, ours, tol, 0);
        module.visit(&mut check);
        check.3
    }

    /// The hand-written back-propagation through time of the GRU encoder (both layouts,
    /// two stacked cells, over time-major rows) against burn's autodiff of
    /// `Σ c ⊙ forward_sequence(obs)`: the outputs, and every parameter's gradient.
    #[test]
    fn grad_gru_encoder_matches_autodiff() {
        let d = Device::flex().autodiff();
        let (batch, steps, dz, da) = (3, 5, 3, 2);
        for (layout, uses_action) in crate::nets::blocks::ENCODER_INPUTS {
            let enc = crate::nets::GruEncoderConfig::new(dz, da)
                .with_dense(vec![7])
                .with_d_embed(6)
                .with_recurrent(vec![5, 4])
                .with_d_output(3)
                .with_layout(layout)
                .with_uses_action(uses_action)
                .with_seed(11)
                .init(&d);
            let d_in = enc.dense[0].weight.val().dims()[0];
            assert_eq!(d_in, if enc.reads_actions() { dz + da } else { dz });
            let width = enc.output_dim();
            // Batch-major values [b][k][·] for burn, time-major rows k·B + b for ours.
            let value =
                |b: usize, k: usize, i: usize, f: f32| ((b * 31 + k * 7 + i) as f32 * f).sin();
            let bm = |w: usize, f: f32| -> Vec<f32> {
                (0..batch * steps * w)
                    .map(|j| value(j / (steps * w), (j / w) % steps, j % w, f))
                    .collect()
            };
            let tm = |w: usize, f: f32| -> Vec<f32> {
                (0..batch * steps * w)
                    .map(|j| value((j / w) % batch, j / (batch * w), j % w, f))
                    .collect()
            };
            let t3 = |v: Vec<f32>, w: usize| {
                Tensor::<3>::from_data(TensorData::new(v, [batch, steps, w]), &d)
            };
            let (out, _) = enc.forward_sequence(t3(bm(dz, 0.7), dz), Some(t3(bm(da, 1.3), da)));
            let c = t3(bm(width, 0.37), width);
            let got_out = to_f64_vec(out.clone());
            let grads = (out * c).sum().backward();

            let fused = GradGruEncoder::new(&enc);
            let pass = fused.forward_sequence(&tm(dz, 0.7), Some(&tm(da, 1.3)), batch, steps);
            for j in 0..batch * steps * width {
                let (b, k, i) = ((j / width) % batch, j / (batch * width), j % width);
                let want = got_out[(b * steps + k) * width + i];
                assert!(
                    (pass.out[j] as f64 - want).abs() < 1e-5,
                    "{layout:?} {uses_action:?} output {j}"
                );
            }
            let mut ours = Grads::new();
            fused.backward(&pass, tm(width, 0.37), &mut ours);
            let ours = ours.into_params(&d);
            let n_params = match layout {
                // Two Dense + LayerNorm pairs (4 each), two cells (5 each).
                EncoderLayout::Reference => 18,
                // And the output Dense.
                EncoderLayout::Appendix => 20,
            };
            assert_eq!(
                check_param_grads(&enc, &grads, &ours, 1e-5),
                n_params,
                "{layout:?} {uses_action:?}"
            );
        }
    }

    /// The recurrent policy's pathwise-fit loss and its gradient by hand-written passes
    /// against burn's autodiff of `weight · loss`: both encoder layouts, squashed and
    /// plain actions, a perturbed log-std; every parameter, `ρ` included.
    #[test]
    fn grad_recurrent_policy_matches_autodiff() {
        use crate::nets::{Fit, GruEncoderConfig, RecurrentPolicyConfig};
        use rand::RngExt;
        let d = Device::flex().autodiff();
        let (b, slots, dz, da) = (4, 6, 3, 2);
        let mut rng = envs::stream(5, &[]);
        let obs: Vec<f64> = (0..slots * b * dz)
            .map(|_| rng.random_range(-2.0..2.0))
            .collect();
        let mut act: Vec<f64> = (0..slots * b * da)
            .map(|_| rng.random_range(-0.9..0.9))
            .collect();
        act[..b * da].fill(0.0);
        let paths = Paths::new(b, slots, dz, da, obs, act).unwrap();
        for (layout, uses_action, squashed) in [
            (EncoderLayout::Reference, None, true),
            (EncoderLayout::Appendix, None, false),
            (EncoderLayout::Reference, Some(true), false),
            (EncoderLayout::Appendix, Some(false), true),
        ] {
            let enc = GruEncoderConfig::new(dz, da)
                .with_dense(vec![9])
                .with_d_embed(7)
                .with_recurrent(vec![6, 5])
                .with_d_output(4)
                .with_layout(layout)
                .with_uses_action(uses_action);
            let mut policy = RecurrentPolicyConfig::new(enc)
                .with_decoder_hidden(vec![8, 8])
                .with_squashed(squashed)
                .with_init_std(0.6)
                .with_seed(3)
                .init(&d);
            let rho = Tensor::<1>::from_data(TensorData::new(vec![-0.4f32, 0.3], [da]), &d);
            policy.log_std = Param::from_tensor(rho);
            let weight = 0.7;
            let loss = policy.loss(&paths).unwrap() * weight;
            let want_value = to_f64_vec(loss.clone())[0];
            let grads = loss.backward();
            let mut ours = Grads::new();
            let value = GradRecurrentPolicy::new(&policy)
                .loss_grads(&paths, weight, &mut ours)
                .unwrap();
            assert!(
                (value - want_value).abs() < 1e-5 * want_value.abs().max(1.0),
                "{layout:?} {uses_action:?}: loss {value} vs {want_value}"
            );
            let ours = ours.into_params(&d);
            let n_params = match layout {
                EncoderLayout::Reference => 18 + 6 + 1,
                EncoderLayout::Appendix => 20 + 6 + 1,
            };
            assert_eq!(
                check_param_grads(&policy, &grads, &ours, 1e-5),
                n_params,
                "{layout:?} {uses_action:?}"
            );
        }
    }

    /// Every storage of both operands, with and without accumulation, against the
    /// triple loop.
    #[test]
    fn matmul_reads_every_storage_and_accumulates() {
        use crate::nets::frozen::matmul;
        let (m, n, k) = (5, 7, 3);
        let a: Vec<f32> = (0..m * k).map(|i| (i as f32 * 0.37).sin()).collect();
        let b: Vec<f32> = (0..k * n).map(|i| (i as f32 * 0.71).cos()).collect();
        let transpose = |v: &[f32], rows: usize, cols: usize| -> Vec<f32> {
            (0..cols * rows)
                .map(|i| v[(i % rows) * cols + i / rows])
                .collect()
        };
        let want: Vec<f64> = (0..m * n)
            .map(|i| {
                let (r, c) = (i / n, i % n);
                (0..k)
                    .map(|p| a[r * k + p] as f64 * b[p * n + c] as f64)
                    .sum()
            })
            .collect();
        let (at, bt) = (transpose(&a, m, k), transpose(&b, k, n));
        for (lhs, rhs) in [
            ((&a, Stored::AsIs), (&b, Stored::AsIs)),
            ((&at, Stored::Transposed), (&b, Stored::AsIs)),
            ((&a, Stored::AsIs), (&bt, Stored::Transposed)),
            ((&at, Stored::Transposed), (&bt, Stored::Transposed)),
        ] {
            let what = format!("{:?} {:?}", lhs.1, rhs.1);
            let fresh = matmul_new((m, n, k), (lhs.0, lhs.1), (rhs.0, rhs.1));
            let mut acc = vec![1.0f32; m * n];
            matmul(&mut acc, (m, n, k), (lhs.0, lhs.1), (rhs.0, rhs.1), true);
            for i in 0..m * n {
                assert!((fresh[i] as f64 - want[i]).abs() < 1e-5, "{what}: {i}");
                assert!((acc[i] as f64 - want[i] - 1.0).abs() < 1e-5, "{what}: {i}");
            }
        }
        assert_eq!(
            matmul_new((2, 3, 0), (&[], Stored::AsIs), (&[], Stored::AsIs)),
            vec![0.0; 6]
        );
    }

    /// The hand-written backward pass of a ReLU MLP (with a linear and with a ReLU output)
    /// against burn's autodiff of `Σ c ⊙ mlp(x)`: every parameter's gradient and the input's.
    #[test]
    fn grad_mlp_matches_autodiff() {
        let d = Device::flex().autodiff();
        let (n, d_in, d_out) = (9, 4, 3);
        for output_activation in [Activation::Identity, Activation::Relu] {
            let mlp = MlpConfig::new(d_in, vec![6, 5], d_out)
                .with_seed(3)
                .init(&d);
            let x: Vec<f32> = (0..n * d_in).map(|i| (i as f32 * 0.53).sin()).collect();
            let c: Vec<f32> = (0..n * d_out).map(|i| (i as f32 * 0.29).cos()).collect();

            let xt =
                Tensor::<2>::from_data(TensorData::new(x.clone(), [n, d_in]), &d).require_grad();
            let ct = Tensor::<2>::from_data(TensorData::new(c.clone(), [n, d_out]), &d);
            let mut y = mlp.forward(xt.clone());
            if output_activation == Activation::Relu {
                y = burn::tensor::activation::relu(y);
            }
            let grads = (y * ct).sum().backward();

            let fused = GradMlp::new(&mlp, output_activation);
            let outs = fused.forward(&x, n);
            let mut ours = Grads::new();
            let dx = fused
                .backward(&x, &outs, c.clone(), n, Some(&mut ours), true)
                .unwrap();
            let ours = ours.into_params(&d);
            let close = |a: &[f64], b: &[f64], what: &str| {
                assert_eq!(a.len(), b.len(), "{what}");
                for (u, v) in a.iter().zip(b) {
                    assert!((u - v).abs() < 1e-5 * (1.0 + v.abs()), "{what}: {u} vs {v}");
                }
            };
            let want_dx = to_f64_vec(xt.grad(&grads).unwrap());
            let got_dx: Vec<f64> = dx.iter().map(|&v| v as f64).collect();
            close(&got_dx, &want_dx, "input gradient");

            let checked = check_param_grads(&mlp, &grads, &ours, 1e-5);
            assert_eq!(checked, 6, "three layers' weights and biases");
        }
    }
}
