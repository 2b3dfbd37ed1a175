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
//! and 0.25–0.27 ms with this one, one parameter after the other (200 steps each,
//! 2026-12-15, this project's 2-core machine). The parameters are now updated in
//! parallel ([`update_parameters`], large ones in pieces), and the shards of a
//! data-parallel step are summed inside the same pass ([`Adam::step_sum`]) instead of
//! by tensor additions before it. The update reads the gradients and changes the values
//! in the tensor data's own buffers ([`FlatMut`]; a gradient of one shard is not copied
//! at all), and its loop over a piece of a parameter is vectorised: in `perf` profiles of
//! DVRL's gradient step (2026-12-18, Zen 3 EPYC) the Adam pass fell from 8.2 % of the
//! samples to 2.3 %, the Polyak blend from 2.6 % to 1.7 %.

use super::fused::{Grads, ParamSlot};
use burn::module::{Module, ModuleMapper, ModuleVisitor, Param, ParamId};
use burn::optim::GradientsParams;
use burn::prelude::*;
use burn::tensor::DType;
use rayon::prelude::*;
use std::collections::HashMap;

/// Adam's state: `β₁`, `β₂`, `ε`, per-parameter learning-rate multiples and moments.
#[derive(Debug, Clone)]
pub struct Adam {
    beta_1: f32,
    beta_2: f32,
    epsilon: f32,
    lr_scale: HashMap<ParamId, f64>,
    moments: HashMap<ParamId, Moments>,
}

/// One parameter's moments, in its element type.
#[derive(Debug, Clone)]
enum Moments {
    F32(MomentsOf<f32>),
    F64(MomentsOf<f64>),
}

#[derive(Debug, Clone)]
struct MomentsOf<T> {
    m: Vec<T>,
    v: Vec<T>,
    steps: i32,
}

impl Moments {
    fn steps(&self) -> i32 {
        match self {
            Moments::F32(m) => m.steps,
            Moments::F64(m) => m.steps,
        }
    }
}

/// The parameter element types (f32, the default, and f64); the scalars are converted
/// as burn's tensor-scalar operations convert them.
trait Element:
    Copy
    + Send
    + Sync
    + std::ops::Add<Output = Self>
    + std::ops::Mul<Output = Self>
    + std::ops::Div<Output = Self>
    + std::ops::SubAssign
    + burn::tensor::Element
{
    fn of_f32(x: f32) -> Self;
    fn of_f64(x: f64) -> Self;
    fn sqrt(self) -> Self;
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
}

/// Entries per parallel task when one parameter is updated in pieces.
const CHUNK: usize = 8192;

impl Adam {
    /// A fresh optimiser (no moments yet).
    pub fn new(beta_1: f32, beta_2: f32, epsilon: f32) -> Self {
        Self {
            beta_1,
            beta_2,
            epsilon,
            lr_scale: HashMap::new(),
            moments: HashMap::new(),
        }
    }

    /// Step the parameter `id` at `scale ×` the learning rate given to [`Adam::step`].
    pub fn with_lr_scale(mut self, id: ParamId, scale: f64) -> Self {
        self.lr_scale.insert(id, scale);
        self
    }

    /// Steps taken by the parameter `id` (0 if it never had a gradient).
    pub fn steps_of(&self, id: ParamId) -> i32 {
        self.moments.get(&id).map_or(0, Moments::steps)
    }

    /// The moments of parameter `id` (first, second, steps), if it has had a gradient.
    pub fn moments_of(&self, id: ParamId) -> Option<(Flat, Flat, i32)> {
        self.moments.get(&id).map(|m| match m {
            Moments::F32(m) => (Flat::F32(m.m.clone()), Flat::F32(m.v.clone()), m.steps),
            Moments::F64(m) => (Flat::F64(m.m.clone()), Flat::F64(m.v.clone()), m.steps),
        })
    }

    /// Set the moments of parameter `id` (first, second, steps; `None`: as if it never
    /// had a gradient). Errors if the two moments differ in element type or length.
    pub fn set_moments(
        &mut self,
        id: ParamId,
        moments: Option<(Flat, Flat, i32)>,
    ) -> Result<(), String> {
        let moments = match moments {
            None => {
                self.moments.remove(&id);
                return Ok(());
            }
            Some((m, v, _)) if m.len() != v.len() => {
                return Err(format!("{} first and {} second moments", m.len(), v.len()));
            }
            Some((Flat::F32(m), Flat::F32(v), steps)) => Moments::F32(MomentsOf { m, v, steps }),
            Some((Flat::F64(m), Flat::F64(v), steps)) => Moments::F64(MomentsOf { m, v, steps }),
            Some(_) => return Err("the two moments differ in element type".into()),
        };
        self.moments.insert(id, moments);
        Ok(())
    }

    /// One step on every parameter of `module` that has a gradient in `grads`; the
    /// others are returned unchanged. Parameter ids and `require_grad` are kept.
    ///
    /// # Panics
    /// If a gradient's length or element type differs from its parameter's, or a
    /// parameter is neither f32 nor f64.
    pub fn step<M: Module>(&mut self, lr: f64, module: M, grads: GradientsParams) -> M {
        self.step_sum(lr, module, vec![grads])
    }

    /// [`Adam::step`] with each parameter's gradient the sum of its gradients in `parts`,
    /// added in order (the shards of a data-parallel step): the parameters are those of
    /// `step` after summing the parts with tensor additions, bit for bit. The parameters
    /// are updated in parallel (large ones in pieces of 8 192 entries); each entry's
    /// arithmetic does not depend on the split.
    pub fn step_sum<M: Module>(
        &mut self,
        lr: f64,
        module: M,
        mut parts: Vec<GradientsParams>,
    ) -> M {
        struct Gather<'a> {
            parts: &'a mut [GradientsParams],
            grads: HashMap<ParamId, Vec<Tensor<1>>>,
        }
        impl ModuleVisitor for Gather<'_> {
            fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
                let grads: Vec<Tensor<1>> = self
                    .parts
                    .iter_mut()
                    .filter_map(|part| part.remove::<D>(param.id))
                    .map(flatten)
                    .collect();
                if !grads.is_empty() {
                    self.grads.insert(param.id, grads);
                }
            }
        }
        let mut gather = Gather {
            parts: &mut parts,
            grads: HashMap::new(),
        };
        module.visit(&mut gather);
        let jobs: HashMap<ParamId, AdamJob> = gather
            .grads
            .into_iter()
            .map(|(id, grads)| {
                let job = AdamJob {
                    grads,
                    moments: self.moments.remove(&id),
                    lr: lr * self.lr_scale.get(&id).copied().unwrap_or(1.0),
                };
                (id, job)
            })
            .collect();
        let (b1, b2, eps) = (self.beta_1, self.beta_2, self.epsilon);
        let (module, moments) = update_parameters(module, jobs, |id, job, values| {
            job.apply(id, values, b1, b2, eps)
        });
        self.moments.extend(moments);
        module
    }
}

impl Adam {
    /// [`Adam::step_sum`] on a hand-written pass's f32 copy of a network, in place: each
    /// slot of `params` that has gradients in `parts` (summed in order, as `step_sum`
    /// sums them) takes one step, with the moments and learning-rate multiple of its id.
    /// The values are those `step_sum` gives the module, bit for bit; gradients of ids
    /// that are not in `params` are ignored. The slots are updated in parallel.
    pub fn step_in_place(&mut self, lr: f64, params: Vec<ParamSlot<'_>>, parts: Vec<Grads>) {
        let mut grads: HashMap<ParamId, Vec<Vec<f32>>> = HashMap::new();
        for part in parts {
            for (id, values) in part.into_values() {
                grads.entry(id).or_default().push(values);
            }
        }
        // A slot with its gradient parts, moments and learning rate.
        struct Job<'a>(ParamSlot<'a>, Vec<Vec<f32>>, Option<Moments>, f64);
        let jobs: Vec<Job<'_>> = params
            .into_iter()
            .filter_map(|slot| {
                let g = grads.remove(&slot.id)?;
                let moments = self.moments.remove(&slot.id);
                let scale = self.lr_scale.get(&slot.id).copied().unwrap_or(1.0);
                Some(Job(slot, g, moments, lr * scale))
            })
            .collect();
        let (b1, b2, eps) = (self.beta_1, self.beta_2, self.epsilon);
        let moments: Vec<(ParamId, Moments)> = jobs
            .into_par_iter()
            .map(|Job(slot, g, moments, lr)| {
                let id = slot.id;
                let m = moments.map(|m| match m {
                    Moments::F32(m) => m,
                    Moments::F64(_) => panic!("Adam: parameter {id} changed element type"),
                });
                let parts: Vec<&[f32]> = g.iter().map(Vec::as_slice).collect();
                let g = summed(&parts, id);
                (
                    id,
                    Moments::F32(adam_update(id, lr, slot.values, &g, m, b1, b2, eps)),
                )
            })
            .collect();
        self.moments.extend(moments);
    }
}

/// What one parameter's Adam step needs: its gradient parts, moments and learning rate.
struct AdamJob {
    grads: Vec<Tensor<1>>,
    moments: Option<Moments>,
    lr: f64,
}

impl AdamJob {
    /// Sum the gradient parts and update `values` and the moments (the formula above).
    fn apply(self, id: ParamId, values: &mut FlatMut<'_>, b1: f32, b2: f32, eps: f32) -> Moments {
        let parts: Vec<TensorData> = (self.grads.into_iter())
            .map(|g| aligned(g.into_data()))
            .collect();
        let what = "Adam: the gradient";
        match (values, self.moments) {
            (FlatMut::F32(w), m) => {
                let m = m.map(|m| match m {
                    Moments::F32(m) => m,
                    Moments::F64(_) => panic!("Adam: parameter {id} changed element type"),
                });
                let parts: Vec<&[f32]> = parts.iter().map(|d| values_of(d, what, id)).collect();
                let g = summed(&parts, id);
                Moments::F32(adam_update(id, self.lr, w, &g, m, b1, b2, eps))
            }
            (FlatMut::F64(w), m) => {
                let m = m.map(|m| match m {
                    Moments::F64(m) => m,
                    Moments::F32(_) => panic!("Adam: parameter {id} changed element type"),
                });
                let parts: Vec<&[f64]> = parts.iter().map(|d| values_of(d, what, id)).collect();
                let g = summed(&parts, id);
                Moments::F64(adam_update(id, self.lr, w, &g, m, b1, b2, eps))
            }
        }
    }
}

/// The sum of a parameter's gradient parts, added in order (the one part itself, read in
/// place, when there is only one).
///
/// # Panics
/// If there is no part, or a part's length differs from the first part's (a part of
/// another element type than the parameter's is refused where it is read, by
/// [`values_of`]).
fn summed<'a, T: Element>(parts: &[&'a [T]], id: ParamId) -> std::borrow::Cow<'a, [T]> {
    match parts {
        [] => panic!("Adam: parameter {id} has no gradient part"),
        [one] => std::borrow::Cow::Borrowed(one),
        [first, rest @ ..] => {
            let mut sum = first.to_vec();
            for part in rest {
                assert_eq!(sum.len(), part.len(), "lengths of parameter {id}'s parts");
                sum.iter_mut().zip(*part).for_each(|(a, &b)| *a = *a + b);
            }
            std::borrow::Cow::Owned(sum)
        }
    }
}

/// The update of one flat parameter `w` with gradient `g` (the formula above), in the
/// parameter's element type, with the constants of [`AdamCoefficients::new`].
#[allow(clippy::too_many_arguments)]
fn adam_update<T: Element>(
    id: ParamId,
    lr: f64,
    w: &mut [T],
    g: &[T],
    state: Option<MomentsOf<T>>,
    b1: f32,
    b2: f32,
    epsilon: f32,
) -> MomentsOf<T> {
    assert_eq!(w.len(), g.len(), "Adam: gradient length of parameter {id}");
    let k = state.as_ref().map_or(0, |s| s.steps) + 1;
    let coefficients = AdamCoefficients::new(lr, k, b1, b2, epsilon);
    let mut state = match state {
        Some(s) => {
            assert_eq!(s.m.len(), w.len(), "Adam: moments of parameter {id}");
            s
        }
        None => MomentsOf {
            m: vec![T::of_f32(0.0); w.len()],
            v: vec![T::of_f32(0.0); w.len()],
            steps: 0,
        },
    };
    let first = state.steps == 0;
    w.par_chunks_mut(CHUNK)
        .zip(state.m.par_chunks_mut(CHUNK))
        .zip(state.v.par_chunks_mut(CHUNK))
        .zip(g.par_chunks(CHUNK))
        .for_each(|(((w, m), v), g)| coefficients.apply(first, w, m, v, g));
    state.steps = k;
    state
}

/// The per-element constants of one Adam step, by value, so that the loops over a
/// chunk see them as constants and vectorise (they did not when the loop read them
/// through the closure's captured references and branched on `first` per element).
#[derive(Clone, Copy)]
struct AdamCoefficients<T> {
    b1: T,
    b2: T,
    f1: T,
    f2: T,
    c: T,
    eps: T,
    lr: T,
}

impl<T: Element> AdamCoefficients<T> {
    /// The constants of step `k` (from 1): `β`, `1 − β`, the bias corrections and `ε c₂`
    /// computed in f32 and the learning rate in f64, as burn's Adam computes them.
    fn new(lr: f64, k: i32, b1: f32, b2: f32, epsilon: f32) -> Self {
        let c2 = (1.0 - b2.powi(k)).sqrt();
        Self {
            b1: T::of_f32(b1),
            b2: T::of_f32(b2),
            f1: T::of_f32(1.0 - b1),
            f2: T::of_f32(1.0 - b2),
            c: T::of_f32(c2 / (1.0 - b1.powi(k))),
            eps: T::of_f32(epsilon * c2),
            lr: T::of_f64(lr),
        }
    }

    /// `m ← β₁m + (1−β₁)g` (`(1−β₁)g` at the first step), likewise `v` with `g²`, then
    /// `w ← w − lr·(m·c)/(√v + ε c₂)`, element by element (each element's arithmetic is
    /// the same whichever loop runs it).
    fn apply(self, first: bool, w: &mut [T], m: &mut [T], v: &mut [T], g: &[T]) {
        let (b1, b2, f1, f2, c, eps, lr) = (
            self.b1, self.b2, self.f1, self.f2, self.c, self.eps, self.lr,
        );
        let n = w.len();
        let (m, v, g) = (&mut m[..n], &mut v[..n], &g[..n]);
        if first {
            for i in 0..n {
                let gi = g[i];
                m[i] = gi * f1;
                v[i] = (gi * gi) * f2;
                w[i] -= ((m[i] * c) / (v[i].sqrt() + eps)) * lr;
            }
        } else {
            for i in 0..n {
                let gi = g[i];
                m[i] = m[i] * b1 + gi * f1;
                v[i] = v[i] * b2 + (gi * gi) * f2;
                w[i] -= ((m[i] * c) / (v[i].sqrt() + eps)) * lr;
            }
        }
    }
}

// ----- parallel parameter updates -----------------------------------------------------

/// A float parameter's values (or a gradient), flattened row-major, in its element type.
#[derive(Debug, Clone, PartialEq)]
pub enum Flat {
    /// f32 values ([`Flat::of`] refuses other float types than f32 and f64).
    F32(Vec<f32>),
    /// f64 values.
    F64(Vec<f64>),
}

impl Flat {
    /// The values of `data`; `what` and `id` name it in the panic message.
    ///
    /// # Panics
    /// If the values cannot be read in the element type their dtype names.
    pub fn of(data: TensorData, what: &str, id: ParamId) -> Self {
        let fail = |e: burn::tensor::DataError| -> ! { panic!("{what} of parameter {id}: {e:?}") };
        match data.dtype() {
            DType::F64 => Flat::F64(data.try_into_vec::<f64>().unwrap_or_else(|e| fail(e))),
            _ => Flat::F32(data.try_into_vec::<f32>().unwrap_or_else(|e| fail(e))),
        }
    }

    /// Number of values.
    pub fn len(&self) -> usize {
        match self {
            Flat::F32(v) => v.len(),
            Flat::F64(v) => v.len(),
        }
    }

    /// Whether there are no values.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// A parameter's values, flattened row-major, changed in place: the buffer of the tensor
/// data that [`update_parameters`] takes from the parameter (`into_data` of a tensor the
/// module still holds, so a copy of the module's buffer), not a further copy of it.
#[derive(Debug, PartialEq)]
pub enum FlatMut<'a> {
    /// f32 values (a parameter of another float type than f32 or f64 is refused).
    F32(&'a mut [f32]),
    /// f64 values.
    F64(&'a mut [f64]),
}

impl<'a> FlatMut<'a> {
    /// The values of `data` in place; `what` and `id` name it in the panic message.
    ///
    /// # Panics
    /// If the values are neither f32 nor f64, or `data` is not [`aligned`].
    pub fn of(data: &'a mut TensorData, what: &str, id: ParamId) -> Self {
        let fail = |e: burn::tensor::DataError| -> ! { panic!("{what} of parameter {id}: {e:?}") };
        match data.dtype() {
            DType::F64 => FlatMut::F64(data.as_mut_slice::<f64>().unwrap_or_else(|e| fail(e))),
            _ => FlatMut::F32(data.as_mut_slice::<f32>().unwrap_or_else(|e| fail(e))),
        }
    }
}

/// The values of `data` read in place as `E`; `what` and `id` name them in the panic
/// message.
///
/// # Panics
/// If `data` does not hold `E` values (or is not [`aligned`]).
pub fn values_of<'a, E: burn::tensor::Element>(
    data: &'a TensorData,
    what: &str,
    id: ParamId,
) -> &'a [E] {
    data.as_slice::<E>()
        .unwrap_or_else(|e| panic!("{what} of parameter {id} has another element type: {e:?}"))
}

/// `data` itself if its bytes can be read in place as its element type, otherwise (f32 or
/// f64 values whose buffer is not aligned for them) a copy that can: burn's buffers are
/// byte vectors, so their alignment is the allocator's (in practice always enough). Other
/// element types are returned as they are (the views refuse them, naming the parameter).
pub fn aligned(data: TensorData) -> TensorData {
    let shape = data.shape().to_vec();
    match data.dtype() {
        DType::F64 if data.as_slice::<f64>().is_err() => {
            TensorData::new(decode(data.bytes(), f64::from_ne_bytes), shape)
        }
        DType::F32 if data.as_slice::<f32>().is_err() => {
            TensorData::new(decode(data.bytes(), f32::from_ne_bytes), shape)
        }
        _ => data,
    }
}

/// The values whose native-endian bytes are `bytes`, in chunks of `N`, whatever their
/// alignment.
fn decode<T, const N: usize>(bytes: &[u8], from: fn([u8; N]) -> T) -> Vec<T> {
    bytes
        .chunks_exact(N)
        .map(|b| from(b.try_into().expect("chunks of N bytes")))
        .collect()
}

/// A tensor's values as a 1-D tensor on the inner backend (a view, no graph).
pub fn flatten<const D: usize>(t: Tensor<D>) -> Tensor<1> {
    let n = t.shape().num_elements();
    t.inner().reshape([n])
}

/// `update(id, job, values)` on every float parameter of `module` that has a job in
/// `jobs`, in parallel over the parameters: `values` are the parameter's, flattened
/// row-major, changed in place. The other parameters are returned unchanged; ids,
/// shapes, element types and `require_grad` are kept. Also returns what each `update`
/// returned, by id. Jobs whose id is not a parameter of `module` are dropped.
pub fn update_parameters<M, J, R, F>(
    module: M,
    jobs: HashMap<ParamId, J>,
    update: F,
) -> (M, HashMap<ParamId, R>)
where
    M: Module,
    J: Send,
    R: Send,
    F: Fn(ParamId, J, &mut FlatMut<'_>) -> R + Sync,
{
    struct Item<J> {
        id: ParamId,
        values: Tensor<1>,
        shape: Vec<usize>,
        job: J,
    }
    struct Gather<J> {
        jobs: HashMap<ParamId, J>,
        items: Vec<Item<J>>,
    }
    impl<J> ModuleVisitor for Gather<J> {
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            if let Some(job) = self.jobs.remove(&param.id) {
                let value = param.val();
                self.items.push(Item {
                    id: param.id,
                    shape: value.dims().to_vec(),
                    values: flatten(value),
                    job,
                });
            }
        }
    }
    let mut gather = Gather {
        jobs,
        items: Vec::new(),
    };
    module.visit(&mut gather);
    let done: Vec<(ParamId, TensorData, R)> = gather
        .items
        .into_par_iter()
        .map(|item| {
            let mut data = aligned(item.values.into_data());
            let out = update(
                item.id,
                item.job,
                &mut FlatMut::of(&mut data, "value", item.id),
            );
            let dtype = data.dtype();
            let data = TensorData::from_bytes(data.into_bytes(), item.shape, dtype);
            (item.id, data, out)
        })
        .collect();
    let mut outputs = HashMap::with_capacity(done.len());
    let mut values = HashMap::with_capacity(done.len());
    for (id, data, out) in done {
        values.insert(id, data);
        outputs.insert(id, out);
    }
    (install(module, values), outputs)
}

/// `module` with the parameters named in `values` replaced by those values (row-major,
/// shaped as given); the others unchanged. Ids, devices, element types and
/// `require_grad` are kept.
pub fn install<M: Module>(module: M, values: HashMap<ParamId, TensorData>) -> M {
    struct Install(HashMap<ParamId, TensorData>);
    impl ModuleMapper for Install {
        fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
            let (id, tensor, mapper) = param.consume();
            let Some(data) = self.0.remove(&id) else {
                return Param::from_mapped_value(id, tensor, mapper);
            };
            let (device, dtype, require_grad) =
                (tensor.device(), tensor.dtype(), tensor.is_require_grad());
            let mut updated = Tensor::<D>::from_data(data, (&device, dtype));
            if require_grad {
                updated = updated.require_grad();
            }
            Param::from_mapped_value(id, updated, mapper)
        }
    }
    module.map(&mut Install(values))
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
        /// 16 × 640 weights: more than one [`CHUNK`], so updated in pieces.
        wide: Linear,
        b: Linear,
        rho: Param<Tensor<1>>,
    }

    fn net(device: &Device) -> Net {
        let mut rng = envs::stream(3, &[7]);
        Net {
            a: dense(&mut rng, 5, 16, true, device),
            norm: LayerNormConfig::new(16).init(device),
            wide: dense(&mut rng, 16, 640, true, device),
            b: dense(&mut rng, 640, 3, true, device),
            rho: Param::from_tensor(Tensor::zeros([3], device)),
        }
    }

    fn loss(net: &Net, x: Tensor<2>) -> Tensor<1> {
        let h = burn::tensor::activation::relu(net.norm.forward(net.a.forward(x)));
        let h = burn::tensor::activation::tanh(net.wide.forward(h));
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

    /// Summing shard gradients inside the step gives the bits of summing them with tensor
    /// additions first (the shards' order kept), over several steps, for f32 and f64.
    #[test]
    fn step_sum_equals_stepping_on_the_summed_gradients() {
        let device = Device::flex().autodiff();
        for dtype in [DType::F32, DType::F64] {
            let start = net(&device).map(&mut Cast(device.clone(), dtype));
            let (mut ours, mut theirs) = (start.clone(), start.clone());
            let (mut a, mut b) = (Adam::new(0.9, 0.999, 1e-8), Adam::new(0.9, 0.999, 1e-8));
            for step in 0..4 {
                let parts = |n: &Net| -> Vec<GradientsParams> {
                    (0..3)
                        .map(|s| {
                            let x = input(3 * step + s, &device, dtype);
                            GradientsParams::from_grads(loss(n, x).backward(), n)
                        })
                        .collect()
                };
                let g = parts(&ours);
                ours = a.step_sum(1e-2, ours, g);
                // The reference: the tensor sum of the parts, in order, then one step.
                struct Sum(Vec<GradientsParams>, GradientsParams);
                impl burn::module::ModuleVisitor for Sum {
                    fn visit_float<const D: usize>(&mut self, p: &Param<Tensor<D>>) {
                        let mut acc: Option<Tensor<D>> = None;
                        for part in &mut self.0 {
                            if let Some(g) = part.remove::<D>(p.id) {
                                acc = Some(acc.map_or(g.clone(), |a| a + g));
                            }
                        }
                        if let Some(g) = acc {
                            self.1.register(p.id, g);
                        }
                    }
                }
                let mut sum = Sum(parts(&theirs), GradientsParams::new());
                theirs.visit(&mut sum);
                theirs = b.step(1e-2, theirs, sum.1);
                assert_eq!(values(&ours), values(&theirs), "{dtype:?} step {step}");
            }
            assert_ne!(values(&ours), values(&start));
            assert_eq!(a.steps_of(ours.wide.weight.id), 4);
        }
    }

    /// `step_in_place` on f32 copies of the Dense layers (`GradDense`) gives their values
    /// the bits `step_sum` gives the module, with the same gradient parts (three shards),
    /// the moments and a learning-rate multiple; the parameters it is not given (the
    /// LayerNorm, ρ) are left alone, their gradients ignored; `install` writes the copies
    /// back.
    #[test]
    fn step_in_place_on_copies_equals_step_sum() {
        use crate::nets::fused::{GradDense, Grads};
        let device = Device::flex().autodiff();
        let start = net(&device);
        let mut module = start.clone();
        let mut copies: Vec<GradDense> = [&module.a, &module.wide, &module.b]
            .into_iter()
            .map(GradDense::new)
            .collect();
        let scaled = module.wide.weight.id;
        let mut a = Adam::new(0.9, 0.999, 1e-8).with_lr_scale(scaled, 3.0);
        let mut b = Adam::new(0.9, 0.999, 1e-8).with_lr_scale(scaled, 3.0);
        for step in 0..4 {
            let parts: Vec<GradientsParams> = (0..3)
                .map(|s| {
                    let x = input(3 * step + s, &device, DType::F32);
                    GradientsParams::from_grads(loss(&module, x).backward(), &module)
                })
                .collect();
            // The same gradients as f32 vectors, every parameter's (the copies' and not).
            struct Flat<'a>(&'a GradientsParams, Grads);
            impl burn::module::ModuleVisitor for Flat<'_> {
                fn visit_float<const D: usize>(&mut self, p: &Param<Tensor<D>>) {
                    let g = self.0.get::<D>(p.id).expect("a gradient");
                    let shape = g.dims().to_vec();
                    let v = g.into_data().convert::<f32>().try_to_vec::<f32>().unwrap();
                    self.1.add(p.id, v, shape);
                }
            }
            let flat: Vec<Grads> = (parts.iter())
                .map(|g| {
                    let mut f = Flat(g, Grads::new());
                    module.visit(&mut f);
                    f.1
                })
                .collect();
            module = a.step_sum(1e-2, module, parts);
            let mut slots = Vec::new();
            copies.iter_mut().for_each(|c| c.params_mut(&mut slots));
            b.step_in_place(1e-2, slots, flat);
            let mut ours = Vec::new();
            copies.iter().for_each(|c| c.params(&mut ours));
            for ((id, v, _), layer) in
                ours.chunks(2)
                    .map(|w| w[0].clone())
                    .zip([&module.a, &module.wide, &module.b])
            {
                assert_eq!(id, layer.weight.id);
                let theirs = layer.weight.val().into_data().try_to_vec::<f32>().unwrap();
                assert_eq!(v, &theirs[..], "step {step}: weight of {id}");
            }
            for (k, layer) in [&module.a, &module.wide, &module.b].into_iter().enumerate() {
                let (id, v, _) = &ours[2 * k + 1];
                let bias = layer.bias.as_ref().unwrap();
                assert_eq!(*id, bias.id);
                let theirs = bias.val().into_data().try_to_vec::<f32>().unwrap();
                assert_eq!(*v, &theirs[..], "step {step}: bias");
            }
            assert_eq!(b.steps_of(scaled), step as i32 + 1);
            assert_eq!(b.steps_of(module.rho.id), 0, "ρ was not given");
        }
        // `install` writes the copies' values into the module they were read from.
        let fresh = start;
        let mut ours = Vec::new();
        copies.iter().for_each(|c| c.params(&mut ours));
        let values = (ours.into_iter())
            .map(|(id, v, shape)| (id, TensorData::new(v.to_vec(), shape)))
            .collect();
        let installed = install(fresh.clone(), values);
        assert_eq!(
            installed.wide.weight.val().into_data(),
            module.wide.weight.val().into_data()
        );
        assert_eq!(
            installed.norm.gamma.val().into_data(),
            fresh.norm.gamma.val().into_data()
        );
        assert!(installed.a.weight.val().is_require_grad());
    }

    /// `aligned` keeps a readable buffer as it is, and its copy of one that is not
    /// aligned for its type (`decode`) reads the values at any byte offset.
    #[test]
    fn aligned_buffers_are_kept_and_unaligned_bytes_decoded() {
        let data = TensorData::new(vec![1.5f32, -2.25, 3.0e-7], [3]);
        assert_eq!(aligned(data.clone()), data);
        let (f32s, f64s) = ([1.5f32, -2.25, 3.0e-7], [1.5f64, -2.25e300, 3.0e-300]);
        let mut bytes = [0u8; 1 + 24];
        for (k, v) in f32s.iter().enumerate() {
            bytes[1 + 4 * k..5 + 4 * k].copy_from_slice(&v.to_ne_bytes());
        }
        assert_eq!(decode(&bytes[1..13], f32::from_ne_bytes), f32s);
        for (k, v) in f64s.iter().enumerate() {
            bytes[1 + 8 * k..9 + 8 * k].copy_from_slice(&v.to_ne_bytes());
        }
        assert_eq!(decode(&bytes[1..], f64::from_ne_bytes), f64s);
    }

    /// `update_parameters` changes exactly the parameters with a job, returns each job's
    /// output by id, drops jobs of unknown ids, and keeps ids, shapes, element types and
    /// `require_grad`.
    #[test]
    fn update_parameters_changes_only_the_parameters_with_a_job() {
        let device = Device::flex().autodiff();
        let start = net(&device);
        let mut jobs = HashMap::new();
        jobs.insert(start.wide.weight.id, 2.0f32);
        jobs.insert(start.rho.id, -1.0f32);
        jobs.insert(ParamId::new(), 5.0f32);
        let (changed, out) = update_parameters(start.clone(), jobs, |_, add, values| {
            let FlatMut::F32(v) = values else {
                panic!("f32 parameters")
            };
            v.iter_mut().for_each(|x| *x += add);
            v.len()
        });
        assert_eq!(out.len(), 2);
        assert_eq!(out[&start.wide.weight.id], 16 * 640);
        assert_eq!(out[&start.rho.id], 3);
        let flat = |t: Tensor<2>| crate::nets::data::to_f32_vec(t);
        let (w0, w1) = (
            flat(start.wide.weight.val()),
            flat(changed.wide.weight.val()),
        );
        assert!(w0.iter().zip(&w1).all(|(a, b)| *b == *a + 2.0));
        assert_eq!(
            crate::nets::data::to_f32_vec(changed.rho.val()),
            vec![-1.0; 3]
        );
        assert_eq!(flat(changed.a.weight.val()), flat(start.a.weight.val()));
        assert_eq!(changed.wide.weight.val().dims(), [16, 640]);
        assert_eq!(changed.wide.weight.id, start.wide.weight.id);
        assert_eq!(changed.rho.id, start.rho.id);
        assert!(changed.wide.weight.val().is_require_grad() && changed.rho.val().is_require_grad());
        assert_eq!(changed.wide.weight.val().dtype(), DType::F32);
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
