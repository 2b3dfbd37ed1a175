//! Training state saved to go on later: a module's parameters and an [`Adam`]'s moments,
//! **by position** (the module's visiting order), so that a learner rebuilt from its
//! configuration (whose parameters have fresh ids) continues from the saved values, and
//! the CBOR encoding of a whole checkpoint.
//!
//! Float arrays are stored as byte strings of their values in little-endian order, so a
//! checkpoint of a large replay buffer costs its size in bytes, not a CBOR item per value.
//! Restoring checks every count, shape and element type against the rebuilt module and
//! names the first mismatch: a checkpoint of another configuration is refused, not
//! loaded into the wrong parameters.

use super::optim::{Adam, Flat, update_parameters};
use burn::module::{Module, ModuleVisitor, Param, ParamId};
use burn::prelude::*;
use serde::{Deserialize, Serialize};
use std::collections::HashMap;

/// A checkpoint that cannot be read or does not fit what it is restored into.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("checkpoint: {0}")]
pub struct CheckpointError(pub String);

impl CheckpointError {
    /// An error with this message.
    pub fn new(message: impl Into<String>) -> Self {
        Self(message.into())
    }
}

/// Float values (f32 or f64), as little-endian bytes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum Floats {
    /// f32 values.
    F32(#[serde(with = "serde_bytes")] Vec<u8>),
    /// f64 values.
    F64(#[serde(with = "serde_bytes")] Vec<u8>),
}

impl Floats {
    /// f32 values.
    pub fn from_f32(values: &[f32]) -> Self {
        Floats::F32(values.iter().flat_map(|v| v.to_le_bytes()).collect())
    }
    /// f64 values.
    pub fn from_f64(values: &[f64]) -> Self {
        Floats::F64(values.iter().flat_map(|v| v.to_le_bytes()).collect())
    }
    /// The values of `flat`.
    pub fn of(flat: &Flat) -> Self {
        match flat {
            Flat::F32(v) => Self::from_f32(v),
            Flat::F64(v) => Self::from_f64(v),
        }
    }
    /// The f32 values; `what` names them in the error.
    pub fn to_f32(&self, what: &str) -> Result<Vec<f32>, CheckpointError> {
        match self {
            Floats::F32(b) if b.len() % 4 == 0 => Ok(b
                .chunks_exact(4)
                .map(|c| f32::from_le_bytes(c.try_into().expect("4 bytes")))
                .collect()),
            Floats::F32(b) => Err(CheckpointError(format!(
                "{what}: {} bytes are not whole f32 values",
                b.len()
            ))),
            Floats::F64(_) => Err(CheckpointError(format!(
                "{what}: saved as f64, expected f32"
            ))),
        }
    }
    /// The values as a [`Flat`] of their own element type.
    pub fn to_flat(&self, what: &str) -> Result<Flat, CheckpointError> {
        match self {
            Floats::F32(_) => self.to_f32(what).map(Flat::F32),
            Floats::F64(b) if b.len() % 8 == 0 => Ok(Flat::F64(
                b.chunks_exact(8)
                    .map(|c| f64::from_le_bytes(c.try_into().expect("8 bytes")))
                    .collect(),
            )),
            Floats::F64(b) => Err(CheckpointError(format!(
                "{what}: {} bytes are not whole f64 values",
                b.len()
            ))),
        }
    }
}

/// One parameter: its shape and values.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SavedTensor {
    /// Dimensions.
    pub shape: Vec<usize>,
    /// Values, row-major.
    pub values: Floats,
}

/// Every float parameter of a module, in visiting order ([`save_module`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SavedModule(pub Vec<SavedTensor>);

/// The ids and shapes of a module's float parameters, in visiting order.
fn parameters<M: Module>(module: &M) -> Vec<(ParamId, Vec<usize>)> {
    struct Ids(Vec<(ParamId, Vec<usize>)>);
    impl ModuleVisitor for Ids {
        fn visit_float<const D: usize>(&mut self, p: &Param<Tensor<D>>) {
            self.0.push((p.id, p.shape().dims::<D>().to_vec()));
        }
    }
    let mut ids = Ids(Vec::new());
    module.visit(&mut ids);
    ids.0
}

/// The values of every float parameter of `module`, in visiting order.
pub fn save_module<M: Module>(module: &M) -> SavedModule {
    struct Values(Vec<SavedTensor>);
    impl ModuleVisitor for Values {
        fn visit_float<const D: usize>(&mut self, p: &Param<Tensor<D>>) {
            let value = p.val();
            let shape = value.dims().to_vec();
            let flat = Flat::of(super::optim::flatten(value).into_data(), "value", p.id);
            self.0.push(SavedTensor {
                shape,
                values: Floats::of(&flat),
            });
        }
    }
    let mut values = Values(Vec::new());
    module.visit(&mut values);
    SavedModule(values.0)
}

/// `module` with the values of `saved` ([`save_module`] of a module of the same
/// structure); ids and `require_grad` are kept. `what` names the module in errors.
pub fn load_module<M: Module>(
    module: M,
    saved: &SavedModule,
    what: &str,
) -> Result<M, CheckpointError> {
    let params = parameters(&module);
    if params.len() != saved.0.len() {
        return Err(CheckpointError(format!(
            "{what} has {} parameters, the checkpoint {}",
            params.len(),
            saved.0.len()
        )));
    }
    let mut jobs = HashMap::with_capacity(params.len());
    for (k, ((id, shape), s)) in params.into_iter().zip(&saved.0).enumerate() {
        if shape != s.shape {
            return Err(CheckpointError(format!(
                "{what}: parameter {k} has shape {shape:?}, the checkpoint {:?}",
                s.shape
            )));
        }
        jobs.insert(id, s.values.to_flat(&format!("{what}: parameter {k}"))?);
    }
    let (module, outcomes) =
        update_parameters(module, jobs, |_, saved, values| match (&*values, &saved) {
            (Flat::F32(_), Flat::F32(_)) | (Flat::F64(_), Flat::F64(_)) => {
                *values = saved;
                Ok(())
            }
            _ => Err(()),
        });
    if outcomes.values().any(Result::is_err) {
        return Err(CheckpointError(format!(
            "{what}: a parameter's element type differs from the checkpoint's"
        )));
    }
    Ok(module)
}

/// One parameter's Adam moments.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SavedMoments {
    /// First moments.
    pub m: Floats,
    /// Second moments.
    pub v: Floats,
    /// Steps taken.
    pub steps: i32,
}

/// An [`Adam`]'s moments for the parameters of one module, in visiting order (`None`
/// for a parameter that has not had a gradient yet). The hyperparameters and
/// learning-rate multiples are the optimiser's own: they come from the configuration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SavedAdam(pub Vec<Option<SavedMoments>>);

impl Adam {
    /// The moments of `module`'s parameters, in visiting order.
    pub fn save<M: Module>(&self, module: &M) -> SavedAdam {
        SavedAdam(
            parameters(module)
                .into_iter()
                .map(|(id, _)| {
                    self.moments_of(id).map(|(m, v, steps)| SavedMoments {
                        m: Floats::of(&m),
                        v: Floats::of(&v),
                        steps,
                    })
                })
                .collect(),
        )
    }

    /// Replace the moments of `module`'s parameters by `saved` ([`Adam::save`] for a
    /// module of the same structure). `what` names the optimiser in errors.
    pub fn restore<M: Module>(
        &mut self,
        module: &M,
        saved: &SavedAdam,
        what: &str,
    ) -> Result<(), CheckpointError> {
        let params = parameters(module);
        if params.len() != saved.0.len() {
            return Err(CheckpointError(format!(
                "{what}: the module has {} parameters, the checkpoint {}",
                params.len(),
                saved.0.len()
            )));
        }
        let mut restored = Vec::with_capacity(params.len());
        for (k, ((id, shape), s)) in params.into_iter().zip(&saved.0).enumerate() {
            let moments = match s {
                None => None,
                Some(s) => {
                    let name = format!("{what}: moments of parameter {k}");
                    let (m, v) = (s.m.to_flat(&name)?, s.v.to_flat(&name)?);
                    let n: usize = shape.iter().product();
                    if m.len() != n || v.len() != n || s.steps < 1 {
                        return Err(CheckpointError(format!(
                            "{name}: {} and {} values after {} steps for {n} parameters",
                            m.len(),
                            v.len(),
                            s.steps
                        )));
                    }
                    Some((m, v, s.steps))
                }
            };
            restored.push((id, moments));
        }
        for (id, moments) in restored {
            self.set_moments(id, moments)
                .map_err(|e| CheckpointError(format!("{what}: {e}")))?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nets::init::dense;
    use burn::nn::Linear;

    #[derive(Module, Debug)]
    struct Net {
        a: Linear,
        b: Linear,
        rho: Param<Tensor<1>>,
    }

    fn net(seed: u64, device: &Device) -> Net {
        let mut rng = envs::stream(seed, &[11]);
        Net {
            a: dense(&mut rng, 3, 8, true, device),
            b: dense(&mut rng, 8, 2, true, device),
            rho: Param::from_tensor(Tensor::zeros([2], device)),
        }
    }

    fn loss(net: &Net, x: Tensor<2>) -> Tensor<1> {
        let h = burn::tensor::activation::tanh(net.a.forward(x));
        (net.b.forward(h) * net.rho.val().exp().unsqueeze_dim::<2>(0))
            .powi_scalar(2)
            .mean()
    }

    fn step(net: Net, adam: &mut Adam, device: &Device, k: u64) -> Net {
        let mut rng = envs::stream(k, &[12]);
        let x: Vec<f32> = (0..12)
            .map(|_| rand_distr::Distribution::sample(&rand_distr::StandardNormal, &mut rng))
            .collect();
        let x = Tensor::<2>::from_data(TensorData::new(x, [4, 3]), device);
        let grads = loss(&net, x).backward();
        let grads = burn::optim::GradientsParams::from_grads(grads, &net);
        adam.step(1e-2, net, grads)
    }

    /// Training that is saved after three steps and restored into a network and an
    /// optimiser built afresh (other ids, other initial values) takes the same fourth
    /// and fifth steps, bit for bit, as training straight through; the saved form
    /// survives CBOR.
    #[test]
    fn a_restored_module_and_optimiser_go_on_bit_for_bit() {
        let device = Device::flex().autodiff();
        let new_adam = || Adam::new(0.9, 0.999, 1e-8);
        let (mut straight, mut adam) = (net(1, &device), new_adam());
        for k in 0..3 {
            straight = step(straight, &mut adam, &device, k);
        }
        let saved = (save_module(&straight), adam.save(&straight));
        let mut bytes = Vec::new();
        ciborium::into_writer(&saved, &mut bytes).unwrap();
        let (module, moments): (SavedModule, SavedAdam) =
            ciborium::from_reader(bytes.as_slice()).unwrap();
        assert_eq!((&module, &moments), (&saved.0, &saved.1));

        let mut resumed = load_module(net(2, &device), &module, "net").unwrap();
        let mut adam2 = new_adam();
        adam2.restore(&resumed, &moments, "adam").unwrap();
        assert_eq!(save_module(&resumed), saved.0);
        for k in 3..5 {
            straight = step(straight, &mut adam, &device, k);
            resumed = step(resumed, &mut adam2, &device, k);
        }
        assert_eq!(save_module(&resumed), save_module(&straight));
        assert_eq!(adam2.save(&resumed), adam.save(&straight));
        // The restored parameters still train (their gradients are tracked).
        assert_ne!(save_module(&resumed), saved.0);
    }

    /// A checkpoint of another structure is refused with a message naming the mismatch.
    #[test]
    fn a_checkpoint_of_another_structure_is_refused() {
        let device = Device::flex().autodiff();
        let saved = save_module(&net(1, &device));
        let mut fewer = saved.clone();
        fewer.0.pop();
        let e = load_module(net(1, &device), &fewer, "actor").unwrap_err();
        assert!(
            e.to_string()
                .contains("actor has 5 parameters, the checkpoint 4"),
            "{e}"
        );
        let mut reshaped = saved.clone();
        reshaped.0[0].shape = vec![8, 3];
        let e = load_module(net(1, &device), &reshaped, "actor").unwrap_err();
        assert!(
            e.to_string().contains("parameter 0 has shape [3, 8]"),
            "{e}"
        );
        let mut retyped = saved;
        retyped.0[1].values = Floats::from_f64(&[0.0; 8]);
        let e = load_module(net(1, &device), &retyped, "actor").unwrap_err();
        assert!(e.to_string().contains("element type"), "{e}");
        let e = Adam::new(0.9, 0.999, 1e-8)
            .restore(
                &net(1, &device),
                &SavedAdam(vec![None; 4]),
                "critic optimiser",
            )
            .unwrap_err();
        assert!(e.to_string().contains("critic optimiser"), "{e}");
    }
}
