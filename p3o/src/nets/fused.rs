//! Hand-written training passes of ReLU Dense networks, for the SAC baselines' update
//! (DVRL's belief actor and twin critic), where burn's autodiff spends about as long on
//! its bookkeeping as on the products (`baselines/examples/dvrl_matmul_bound.rs`).
//!
//! A pass copies a module's weights out once ([`FrozenLinear`]), keeps every layer's
//! output, and runs the backward pass by hand: a layer `y = act(x W + b)` takes
//! `g ← g ⊙ act'(y)`, `∂W = xᵀ g`, `∂b = Σ_rows g`, `∂x = g Wᵀ`, each product one `gemm`
//! call on the stored buffers (transposes read through strides, [`matmul_new`]). The
//! gradients go to the optimiser as burn [`GradientsParams`] under the parameters' ids, so
//! the same [`super::optim::Adam`] takes the step.
//!
//! Only the identity and ReLU are supported as activations (the derivative is read off
//! the output: `y > 0`). The values and gradients agree with burn's autodiff to f32
//! rounding (tested on the baselines' networks against `loss.backward()`).

use super::blocks::{Activation, Mlp};
use super::frozen::{FrozenLinear, Stored, matmul_new};
use burn::module::ParamId;
use burn::nn::Linear;
use burn::optim::GradientsParams;
use burn::prelude::*;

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

impl GradDense {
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nets::MlpConfig;
    use crate::nets::data::to_f64_vec;
    use burn::module::{Module, ModuleVisitor, Param};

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

            struct Check<'a>(&'a burn::tensor::Gradients, &'a GradientsParams, usize);
            impl ModuleVisitor for Check<'_> {
                fn visit_float<const D: usize>(&mut self, p: &Param<Tensor<D>>) {
                    let want = to_f64_vec(p.val().grad(self.0).unwrap());
                    let got = to_f64_vec(self.1.get::<D>(p.id).unwrap());
                    assert_eq!(got.len(), want.len());
                    for (u, v) in got.iter().zip(&want) {
                        assert!((u - v).abs() < 1e-5 * (1.0 + v.abs()), "{u} vs {v}");
                    }
                    self.2 += 1;
                }
            }
            let mut check = Check(&grads, &ours, 0);
            mlp.visit(&mut check);
            assert_eq!(check.2, 6, "three layers' weights and biases");
        }
    }
}
