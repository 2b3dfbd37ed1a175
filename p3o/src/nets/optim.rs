//! Adam on flat parameter buffers: the update of burn's `AdamConfig::init()` (no weight
//! decay, no gradient clipping, no AMSGrad), computed in one pass per parameter instead
//! of burn's dozen tensor operations (each of which allocates a parameter-sized buffer).
//!
//! For every parameter with a gradient `g`, at its `k`-th step:
//! ```text
//! m ← β₁ m + (1 − β₁) g          (m = (1 − β₁) g at k = 1)
//! v ← β₂ v + (1 − β₂) g²         (v = (1 − β₂) g² at k = 1)
//! c₂ = √(1 − β₂ᵏ),  c = c₂ / (1 − β₁ᵏ)
//! θ ← θ − lr · (c m) / (√v + ε c₂)
//! ```
//! in the parameter's element type (f32 or f64), operation for operation as burn computes
//! it, so the parameters it produces are **bit-identical** to burn's (tested below). Parameters without a gradient keep their
//! value and their moments. A parameter may have its own learning-rate multiple
//! ([`Adam::with_lr_scale`]); its moments are its own in any case, as in burn.
//!
//! On DVRL's critic (155 682 f32 parameters) one step took 0.46–0.48 ms with burn's Adam
//! and 0.25–0.27 ms with this one (200 steps each, 2026-12-15, this project's 2-core
//! machine); most of what remains is copying the values out of and back into tensors.

use burn::module::{Module, ModuleMapper, Param, ParamId};
use burn::optim::GradientsParams;
use burn::prelude::*;
use std::collections::HashMap;

/// Adam's state: `β₁`, `β₂`, `ε`, per-parameter learning-rate multiples and moments.
#[derive(Debug, Clone)]
pub struct Adam {
    beta_1: f32,
    beta_2: f32,
    epsilon: f32,
    lr_scale: HashMap<ParamId, f64>,
    moments_f32: HashMap<ParamId, Moments<f32>>,
    moments_f64: HashMap<ParamId, Moments<f64>>,
}

#[derive(Debug, Clone)]
struct Moments<T> {
    m: Vec<T>,
    v: Vec<T>,
    steps: i32,
}

/// The parameter element types (f32, the default, and f64); the scalars are converted
/// as burn's tensor-scalar operations convert them.
trait Element:
    Copy
    + std::ops::Add<Output = Self>
    + std::ops::Mul<Output = Self>
    + std::ops::Div<Output = Self>
    + std::ops::SubAssign
    + burn::tensor::Element
{
    fn of_f32(x: f32) -> Self;
    fn of_f64(x: f64) -> Self;
    fn sqrt(self) -> Self;
    fn moments(adam: &mut Adam) -> &mut HashMap<ParamId, Moments<Self>>;
}

impl Element for f32 {
    fn of_f32(x: f32) -> Self {
        x
    }
    fn of_f64(x: f64) -> Self {
        x as f32
    }
    fn sqrt(self) -> Self {
        f32::sqrt(self)
    }
    fn moments(adam: &mut Adam) -> &mut HashMap<ParamId, Moments<Self>> {
        &mut adam.moments_f32
    }
}

impl Element for f64 {
    fn of_f32(x: f32) -> Self {
        x as f64
    }
    fn of_f64(x: f64) -> Self {
        x
    }
    fn sqrt(self) -> Self {
        f64::sqrt(self)
    }
    fn moments(adam: &mut Adam) -> &mut HashMap<ParamId, Moments<Self>> {
        &mut adam.moments_f64
    }
}

impl Adam {
    /// A fresh optimiser (no moments yet).
    pub fn new(beta_1: f32, beta_2: f32, epsilon: f32) -> Self {
        Self {
            beta_1,
            beta_2,
            epsilon,
            lr_scale: HashMap::new(),
            moments_f32: HashMap::new(),
            moments_f64: HashMap::new(),
        }
    }

    /// Step the parameter `id` at `scale ×` the learning rate given to [`Adam::step`].
    pub fn with_lr_scale(mut self, id: ParamId, scale: f64) -> Self {
        self.lr_scale.insert(id, scale);
        self
    }

    /// Steps taken by the parameter `id` (0 if it never had a gradient).
    pub fn steps_of(&self, id: ParamId) -> i32 {
        let steps = |m: Option<i32>| m.unwrap_or(0);
        steps(self.moments_f32.get(&id).map(|m| m.steps))
            + steps(self.moments_f64.get(&id).map(|m| m.steps))
    }

    /// One step on every parameter of `module` that has a gradient in `grads`; the
    /// others are returned unchanged. Parameter ids and `require_grad` are kept.
    ///
    /// # Panics
    /// If a gradient's length or element type differs from its parameter's, or a
    /// parameter is neither f32 nor f64.
    pub fn step<M: Module>(&mut self, lr: f64, module: M, grads: GradientsParams) -> M {
        module.map(&mut StepMapper {
            adam: self,
            lr,
            grads,
        })
    }

    /// The update of one flat parameter `w` with gradient `g` (the formula above), in
    /// the parameter's element type; `β`, `1 − β`, the bias corrections and `ε c₂` are
    /// computed in f32 and the learning rate in f64, as burn's Adam computes them.
    fn update<T: Element>(&mut self, id: ParamId, lr: f64, w: &mut [T], g: &[T]) {
        assert_eq!(w.len(), g.len(), "Adam: gradient length of parameter {id}");
        let (b1, b2, epsilon) = (self.beta_1, self.beta_2, self.epsilon);
        let lr = T::of_f64(lr * self.lr_scale.get(&id).copied().unwrap_or(1.0));
        let state = T::moments(self).entry(id).or_insert_with(|| Moments {
            m: Vec::new(),
            v: Vec::new(),
            steps: 0,
        });
        let k = state.steps + 1;
        let c2 = (1.0 - b2.powi(k)).sqrt();
        let c = T::of_f32(c2 / (1.0 - b1.powi(k)));
        let eps = T::of_f32(epsilon * c2);
        let (f1, f2) = (T::of_f32(1.0 - b1), T::of_f32(1.0 - b2));
        let (b1, b2) = (T::of_f32(b1), T::of_f32(b2));
        if state.steps == 0 {
            state.m = g.iter().map(|&g| g * f1).collect();
            state.v = g.iter().map(|&g| (g * g) * f2).collect();
        } else {
            for ((m, v), &g) in state.m.iter_mut().zip(state.v.iter_mut()).zip(g) {
                *m = *m * b1 + g * f1;
                *v = *v * b2 + (g * g) * f2;
            }
        }
        state.steps = k;
        for ((w, &m), &v) in w.iter_mut().zip(&state.m).zip(&state.v) {
            *w -= ((m * c) / (v.sqrt() + eps)) * lr;
        }
    }
}

struct StepMapper<'a> {
    adam: &'a mut Adam,
    lr: f64,
    grads: GradientsParams,
}

impl ModuleMapper for StepMapper<'_> {
    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        let (id, tensor, mapper) = param.consume();
        let Some(grad) = self.grads.remove::<D>(id) else {
            return Param::from_mapped_value(id, tensor, mapper);
        };
        let (shape, device, require_grad) =
            (tensor.shape(), tensor.device(), tensor.is_require_grad());
        let (w, g) = (tensor.inner().into_data(), grad.into_data());
        let dtype = w.dtype();
        let data = match dtype {
            burn::tensor::DType::F64 => self.updated::<f64>(id, w, g, shape),
            _ => self.updated::<f32>(id, w, g, shape),
        };
        let mut updated = Tensor::<D>::from_data(data, (&device, dtype));
        if require_grad {
            updated = updated.require_grad();
        }
        Param::from_mapped_value(id, updated, mapper)
    }
}

impl StepMapper<'_> {
    fn updated<T: Element>(
        &mut self,
        id: ParamId,
        w: TensorData,
        g: TensorData,
        shape: burn::tensor::Shape,
    ) -> TensorData {
        let flat = |d: TensorData, what: &str| {
            d.try_into_vec::<T>()
                .unwrap_or_else(|e| panic!("Adam: {what} of parameter {id}: {e:?}"))
        };
        let (mut w, g) = (flat(w, "value"), flat(g, "gradient"));
        self.adam.update(id, self.lr, &mut w, &g);
        TensorData::new(w, shape)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nets::data::parameter_values as values;
    use crate::nets::init::dense;
    use burn::nn::{LayerNorm, LayerNormConfig, Linear};
    use burn::optim::AdamConfig;
    use burn::tensor::DType;

    #[derive(Module, Debug)]
    struct Net {
        a: Linear,
        norm: LayerNorm,
        b: Linear,
        rho: Param<Tensor<1>>,
    }

    fn net(device: &Device) -> Net {
        let mut rng = envs::stream(3, &[7]);
        Net {
            a: dense(&mut rng, 5, 16, true, device),
            norm: LayerNormConfig::new(16).init(device),
            b: dense(&mut rng, 16, 3, true, device),
            rho: Param::from_tensor(Tensor::zeros([3], device)),
        }
    }

    fn loss(net: &Net, x: Tensor<2>) -> Tensor<1> {
        let h = burn::tensor::activation::relu(net.norm.forward(net.a.forward(x)));
        let out = net.b.forward(h) * net.rho.val().exp().unsqueeze_dim::<2>(0);
        out.powi_scalar(2).mean() + net.rho.val().sum() * 0.1
    }

    /// Every parameter cast to `dtype` (a fresh leaf that requires its gradient).
    struct Cast(Device, DType);
    impl ModuleMapper for Cast {
        fn map_float<const D: usize>(&mut self, p: Param<Tensor<D>>) -> Param<Tensor<D>> {
            let (device, dtype) = (self.0.clone(), self.1);
            p.map(|t| {
                let data = t.into_data().convert_dtype(dtype);
                Tensor::from_data(data, (&device, dtype)).require_grad()
            })
        }
    }

    fn input(step: usize, device: &Device, dtype: DType) -> Tensor<2> {
        let data: Vec<f32> = (0..40)
            .map(|i| ((i * 7 + step * 13) % 11) as f32 / 5.0 - 1.0)
            .collect();
        Tensor::from_data(
            TensorData::new(data, [8, 5]).convert_dtype(dtype),
            (device, dtype),
        )
    }

    /// Ten steps from the same start give the same bits as burn's Adam (β₁ 0.9, β₂ 0.999,
    /// ε 1e-8, as the P3O fit and the SAC core configure it), for f32 and f64
    /// parameters, with `require_grad` kept.
    #[test]
    fn matches_burns_adam_bit_for_bit() {
        let device = Device::flex().autodiff();
        for dtype in [DType::F32, DType::F64] {
            let start = net(&device).map(&mut Cast(device.clone(), dtype));
            let (mut ours, mut theirs) = (start.clone(), start.clone());
            let mut adam = Adam::new(0.9, 0.999, 1e-8);
            let mut reference = AdamConfig::new()
                .with_beta_1(0.9)
                .with_beta_2(0.999)
                .with_epsilon(1e-8)
                .init();
            for step in 0..10 {
                let lr = if step < 5 { 1e-2 } else { 3e-4 };
                let x = input(step, &device, dtype);
                let g = GradientsParams::from_grads(loss(&ours, x.clone()).backward(), &ours);
                ours = adam.step(lr, ours, g);
                let g = GradientsParams::from_grads(loss(&theirs, x).backward(), &theirs);
                theirs = reference.step(lr, theirs, g);
                assert_eq!(values(&ours), values(&theirs), "{dtype:?} step {step}");
            }
            assert_eq!(ours.a.weight.val().dtype(), dtype);
            assert!(ours.rho.val().is_require_grad() && ours.a.weight.val().is_require_grad());
            assert_eq!(adam.steps_of(ours.rho.id), 10);
            assert_ne!(values(&ours), values(&start), "the parameters moved");
        }
    }

    /// A parameter without a gradient keeps its value and its moments; a scaled one moves
    /// `scale ×` as far on its first step (Adam's first step is lr·g/(|g| + ε) per entry).
    #[test]
    fn missing_gradients_and_learning_rate_scales() {
        let device = Device::flex().autodiff();
        let start = net(&device);
        let g_of = |n: &Net| {
            GradientsParams::from_grads(loss(n, input(0, &device, DType::F32)).backward(), n)
        };
        // Only ρ's gradient.
        let mut g = g_of(&start);
        let rho_grad = g.remove::<1>(start.rho.id).unwrap();
        let mut only_rho = GradientsParams::new();
        only_rho.register(start.rho.id, rho_grad);
        let mut plain = Adam::new(0.9, 0.999, 1e-8);
        let moved = plain.step(1e-3, start.clone(), only_rho);
        // ρ (3 values) is the last parameter in visiting order.
        let (before, after) = (values(&start), values(&moved));
        let rest = before.len() - 3;
        assert_eq!(before[..rest], after[..rest]);
        assert_ne!(before[rest..], after[rest..]);
        assert_eq!(plain.steps_of(start.a.weight.id), 0);
        assert_eq!(plain.steps_of(start.rho.id), 1);
        // ρ at 10× the rate: 10× the displacement, everything else as at 1×.
        let mut scaled = Adam::new(0.9, 0.999, 1e-8).with_lr_scale(start.rho.id, 10.0);
        let mut unscaled = Adam::new(0.9, 0.999, 1e-8);
        let a = values(&scaled.step(1e-3, start.clone(), g_of(&start)));
        let b = values(&unscaled.step(1e-3, start.clone(), g_of(&start)));
        assert_eq!(a[..rest], b[..rest]);
        for i in rest..before.len() {
            let (da, db) = (a[i] - before[i], b[i] - before[i]);
            assert!(
                (da - 10.0 * db).abs() <= 1e-6 * da.abs(),
                "{da} vs 10 × {db}"
            );
        }
    }
}
