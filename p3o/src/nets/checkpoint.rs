//! Training state saved to go on later: a module's parameters and an [`Adam`]'s moments,
//! **by position** (the module's visiting order), so that a learner rebuilt from its
//! configuration (whose parameters have fresh ids) continues from the saved values, and
//! the encoding of a whole checkpoint (a header with the payload's length and CRC-32,
//! then CBOR).
//!
//! Float arrays are stored as byte strings of their values in little-endian order, so a
//! checkpoint of a large replay buffer costs its size in bytes, not a CBOR item per value.
//! Restoring checks every count, shape and element type against the rebuilt module and
//! names the first mismatch: a checkpoint of another configuration is refused, not
//! loaded into the wrong parameters.

use super::optim::{Adam, Flat, FlatMut, update_parameters};
use burn::module::{Module, ModuleVisitor, Param, ParamId};
use burn::prelude::*;
use envs::Report;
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

/// The ids and shapes of a module's float parameters, in visiting order, and whether
/// each is f64 (the others are stored as f32, as [`Flat`] reads them).
fn parameters<M: Module>(module: &M) -> Vec<(ParamId, Vec<usize>, bool)> {
    struct Ids(Vec<(ParamId, Vec<usize>, bool)>);
    impl ModuleVisitor for Ids {
        fn visit_float<const D: usize>(&mut self, p: &Param<Tensor<D>>) {
            let f64 = p.val().dtype() == burn::tensor::DType::F64;
            self.0.push((p.id, p.shape().dims::<D>().to_vec(), f64));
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
    for (k, ((id, shape, _), s)) in params.into_iter().zip(&saved.0).enumerate() {
        if shape != s.shape {
            return Err(CheckpointError(format!(
                "{what}: parameter {k} has shape {shape:?}, the checkpoint {:?}",
                s.shape
            )));
        }
        let values = s.values.to_flat(&format!("{what}: parameter {k}"))?;
        let needed: usize = shape.iter().product();
        if values.len() != needed {
            return Err(CheckpointError(format!(
                "{what}: parameter {k} has shape {shape:?} ({needed} values), the checkpoint {} values",
                values.len()
            )));
        }
        jobs.insert(id, values);
    }
    let (module, outcomes) =
        update_parameters(module, jobs, |_, saved, values| match (values, &saved) {
            // The lengths were checked against the shapes above.
            (FlatMut::F32(v), Flat::F32(s)) => {
                v.copy_from_slice(s);
                Ok(())
            }
            (FlatMut::F64(v), Flat::F64(s)) => {
                v.copy_from_slice(s);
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
                .map(|(id, _, _)| {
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
        for (k, ((id, shape, f64), s)) in params.into_iter().zip(&saved.0).enumerate() {
            let moments = match s {
                None => None,
                Some(s) => {
                    let name = format!("{what}: moments of parameter {k}");
                    let (m, v) = (s.m.to_flat(&name)?, s.v.to_flat(&name)?);
                    if matches!(m, Flat::F64(_)) != f64 || matches!(v, Flat::F64(_)) != f64 {
                        return Err(CheckpointError(format!(
                            "{name}: another element type than the parameter's"
                        )));
                    }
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

/// A report as a checkpoint keeps it: everything but its evaluation's rollouts.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SavedReport {
    step: u64,
    iteration: u64,
    wall_time_s: f64,
    average_return: f64,
    return_sem: f64,
    diagnostics: Vec<(String, f64)>,
}

impl SavedReport {
    /// The saved form of `report`.
    pub fn of(report: &Report) -> Self {
        Self {
            step: report.step,
            iteration: report.iteration,
            wall_time_s: report.wall_time_s,
            average_return: report.average_return,
            return_sem: report.return_sem,
            diagnostics: save_diagnostics(&report.diagnostics),
        }
    }

    /// The report again, without an evaluation; its diagnostics must be among `names`
    /// (the learner's diagnostic columns).
    pub fn to_report(&self, names: &[&'static str]) -> Result<Report, CheckpointError> {
        Ok(Report {
            step: self.step,
            iteration: self.iteration,
            wall_time_s: self.wall_time_s,
            average_return: self.average_return,
            return_sem: self.return_sem,
            diagnostics: load_diagnostics(&self.diagnostics, names)?,
            evaluation: None,
        })
    }
}

/// Diagnostics with owned names, for a checkpoint.
pub fn save_diagnostics(d: &[(&'static str, f64)]) -> Vec<(String, f64)> {
    d.iter().map(|(k, v)| (k.to_string(), *v)).collect()
}

/// [`save_diagnostics`]'s output with its names among `names` again.
pub fn load_diagnostics(
    d: &[(String, f64)],
    names: &[&'static str],
) -> Result<Vec<(&'static str, f64)>, CheckpointError> {
    d.iter()
        .map(|(k, v)| match names.iter().find(|n| **n == k) {
            Some(name) => Ok((*name, *v)),
            None => Err(CheckpointError(format!(
                "unknown diagnostic `{k}` in a report"
            ))),
        })
        .collect()
}

/// Errors unless a checkpoint's run settings (`saved`, as text) equal this run's
/// (`current`), naming where they first differ.
pub fn check_settings(saved: &str, current: &str) -> Result<(), CheckpointError> {
    if saved == current {
        return Ok(());
    }
    let at = saved
        .char_indices()
        .zip(current.chars())
        .find(|((_, a), b)| a != b)
        .map_or(saved.len().min(current.len()), |((i, _), _)| i);
    // Up to 50 characters of each from the start of the field (`, ` or `{ ` before it)
    // where they first differ.
    let around = |text: &str| -> String {
        let head = &text[..at.min(text.len())];
        let from = [", ", "{ "]
            .iter()
            .filter_map(|sep| head.rfind(sep).map(|i| i + sep.len()))
            .max()
            .unwrap_or(0);
        let tail: String = text[from..].chars().take(50).collect();
        let more = if text.len() > from + tail.len() {
            "…"
        } else {
            ""
        };
        format!("{}{tail}{more}", if from > 0 { "…" } else { "" })
    };
    Err(CheckpointError(format!(
        "its run has other settings (the checkpoint's `{}` where this run has `{}`)",
        around(saved),
        around(current)
    )))
}

/// When a training run saves checkpoints of type `C`, where they go, and the one it goes
/// on from (`p3o::train::train_with`, `baselines::train_with`).
///
/// A run goes on only from a checkpoint of the same settings, seed and `build`. Before
/// it reports or changes anything it checks all of the checkpoint, so an error about the
/// checkpoint ([`CheckpointError`]) leaves the learner as it was: the caller can then
/// train from the start instead.
pub struct Checkpoints<'a, C> {
    /// The build that trains (e.g. the program's version and source revision), stored in
    /// each checkpoint: one of another build is refused, so that a run's reports all come
    /// from one build.
    pub build: String,
    /// Least wall-clock time between two checkpoints, counted from the start of this
    /// attempt (zero: at every point where one can be taken).
    pub every: std::time::Duration,
    /// A checkpoint of an earlier attempt of this run (same settings and seed) to go on
    /// from.
    pub resume: Option<C>,
    /// Receives each checkpoint (to store it). Training goes on whatever it does with
    /// it, so a failure to store one should be reported by the callback itself.
    pub save: &'a mut (dyn FnMut(&C) + 'a),
}

/// A learner's checkpoint as a program that stores it sees it (the harness).
pub trait SavedRun: Sized {
    /// The encoding ([`to_cbor`]).
    fn to_bytes(&self) -> Vec<u8>;
    /// Decode [`SavedRun::to_bytes`]'s output (its format checked).
    fn from_bytes(bytes: &[u8]) -> Result<Self, CheckpointError>;
    /// The counted environment step the run goes on from.
    fn step(&self) -> u64;
    /// Where that is besides the step, for a log line (e.g. `iteration 3, after 41 s of
    /// training`).
    fn position(&self) -> String;
}

/// The first bytes of every checkpoint ([`to_cbor`]).
const MAGIC: &[u8; 8] = b"p3o-ckpt";
/// Bytes before the CBOR payload: [`MAGIC`], the format (u32), the payload's length (u64)
/// and the CRC-32 (u32) of the 20 header bytes before it and the payload, all
/// little-endian.
const HEADER_LEN: usize = 24;

/// The CRC-32 that the header of `bytes` (a whole checkpoint) stores: of the header's
/// first 20 bytes and the payload.
fn checksum(bytes: &[u8]) -> u32 {
    let mut h = crc32fast::Hasher::new();
    h.update(&bytes[..20]);
    h.update(&bytes[HEADER_LEN..]);
    h.finalize()
}

/// The encoding of a checkpoint of version `format`: a fixed 24-byte header (the mark
/// `p3o-ckpt`, the format, the payload's length and a CRC-32 of the rest of the header
/// and the payload), then the checkpoint as CBOR (float arrays as little-endian byte
/// strings). The header lets [`from_cbor`] refuse a file that was cut short or damaged
/// (a flipped bit in a float array would otherwise restore silently), and one of
/// another format without decoding it.
pub fn to_cbor<C: Serialize>(checkpoint: &C, format: u32) -> Vec<u8> {
    let mut out = vec![0; HEADER_LEN];
    ciborium::into_writer(checkpoint, &mut out).expect("writing CBOR into memory");
    let len = (out.len() - HEADER_LEN) as u64;
    out[..8].copy_from_slice(MAGIC);
    out[8..12].copy_from_slice(&format.to_le_bytes());
    out[12..20].copy_from_slice(&len.to_le_bytes());
    let crc = checksum(&out);
    out[20..24].copy_from_slice(&crc.to_le_bytes());
    out
}

/// Decode [`to_cbor`]'s output, which must be of version `format`. The header is checked
/// first, in this order: the mark, the length, the checksum (so a damaged header is
/// named as damage, not as another format), the format; so each kind of unusable file
/// is named as such.
pub fn from_cbor<C: serde::de::DeserializeOwned>(
    bytes: &[u8],
    format: u32,
) -> Result<C, CheckpointError> {
    let refuse = |why: String| Err(CheckpointError(why));
    if !bytes.starts_with(&MAGIC[..bytes.len().min(8)]) || bytes.is_empty() {
        return refuse(match layout_one_format(bytes) {
            Some(old) => format!(
                "it has format {old} (the first layout, without a header), and this \
                 version reads format {format}"
            ),
            None => format!(
                "it is not a checkpoint of this program: its {} byte(s) do not start \
                 with the mark `p3o-ckpt`",
                bytes.len()
            ),
        });
    }
    if bytes.len() < HEADER_LEN {
        return refuse(format!(
            "it was cut short inside its {HEADER_LEN}-byte header ({} byte(s))",
            bytes.len()
        ));
    }
    let word = |at: usize, n: usize| -> u64 {
        let mut b = [0u8; 8];
        b[..n].copy_from_slice(&bytes[at..at + n]);
        u64::from_le_bytes(b)
    };
    let (len, payload) = (word(12, 8), bytes.len() - HEADER_LEN);
    if payload as u64 != len {
        return refuse(format!(
            "it was cut short or run on (or its header is damaged): its header gives \
             {len} payload bytes, and the file holds {payload} after the header"
        ));
    }
    let (crc, actual) = (word(20, 4), u64::from(checksum(bytes)));
    if crc != actual {
        return refuse(format!(
            "it is damaged: its CRC-32 is {actual:08x}, and its header gives {crc:08x}"
        ));
    }
    let saved_format = word(8, 4);
    if saved_format != u64::from(format) {
        return refuse(format!(
            "it has format {saved_format} and this version reads format {format}"
        ));
    }
    ciborium::from_reader(&bytes[HEADER_LEN..])
        .map_err(|e| CheckpointError(format!("it cannot be decoded ({e})")))
}

/// The format of a checkpoint of the first layout (CBOR of a struct whose first field
/// is `format`, with no header), if `bytes` is one; for a clear message only. It reads
/// the whole struct (the CBOR decoder walks every entry to find the field), which for a
/// large replay buffer takes about as long as decoding it, on a path that then trains
/// from the start.
fn layout_one_format(bytes: &[u8]) -> Option<u64> {
    #[derive(Deserialize)]
    struct Header {
        format: u64,
    }
    // A CBOR map of up to 23 entries (a struct) begins with 0xa0 + its length.
    matches!(bytes.first(), Some(0xa1..=0xb7))
        .then(|| ciborium::from_reader::<Header, _>(bytes).ok())
        .flatten()
        .map(|h| h.format)
}

/// Errors unless a checkpoint of `saved_build` may be resumed by `build`.
pub fn check_build(saved_build: &str, build: &str) -> Result<(), CheckpointError> {
    if saved_build == build {
        Ok(())
    } else {
        Err(CheckpointError(format!(
            "it was written by {saved_build}, and this is {build}"
        )))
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

    #[test]
    fn differing_settings_are_named_where_they_differ() {
        assert_eq!(check_settings("a b", "a b"), Ok(()));
        let e = check_settings(
            "Dvrl { batch_size: 256, num_batches: 8, encoder_dim: 32 }",
            "Dvrl { batch_size: 32, num_batches: 8, encoder_dim: 32 }",
        )
        .unwrap_err()
        .to_string();
        assert_eq!(
            e,
            "checkpoint: its run has other settings (the checkpoint's `…batch_size: 256, num_batches: 8, encoder_dim: 32 }` where this run has `…batch_size: 32, num_batches: 8, encoder_dim: 32 }`)"
        );
        let e = check_settings("x, ab", "x, abc").unwrap_err().to_string();
        assert!(e.contains("`…ab` where this run has `…abc`"), "{e}");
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
        let mut shortened = saved.clone();
        shortened.0[0].values = Floats::from_f32(&[0.0; 23]);
        let e = load_module(net(1, &device), &shortened, "actor").unwrap_err();
        assert!(
            e.to_string()
                .contains("parameter 0 has shape [3, 8] (24 values), the checkpoint 23 values"),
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

    /// The header names each kind of unusable file: another format, a file cut short
    /// (also inside its header) or run on, a flipped bit anywhere after the mark, a file
    /// of the first (header-less) layout, and one that is not a checkpoint at all.
    #[test]
    fn the_header_refuses_other_formats_and_damaged_files() {
        #[derive(Debug, PartialEq, Serialize, Deserialize)]
        struct Saved {
            name: String,
            values: Floats,
        }
        let saved = Saved {
            name: "run".into(),
            values: Floats::from_f32(&[1.0, -2.5, 3.25]),
        };
        let bytes = to_cbor(&saved, 7);
        assert_eq!(&bytes[..8], b"p3o-ckpt");
        assert_eq!(from_cbor::<Saved>(&bytes, 7), Ok(saved));
        let refused = |bytes: &[u8]| from_cbor::<Saved>(bytes, 7).unwrap_err().to_string();
        let e = refused(&to_cbor(&"other", 6));
        assert!(
            e.contains("it has format 6 and this version reads format 7"),
            "{e}"
        );
        let e = refused(&bytes[..bytes.len() - 1]);
        let payload = bytes.len() - HEADER_LEN;
        assert!(
            e.contains(&format!(
                "cut short or run on (or its header is damaged): its header gives {payload} payload bytes, and the file holds {} after the header",
                payload - 1
            )),
            "{e}"
        );
        let e = refused(&[&bytes[..], &[0]].concat());
        assert!(e.contains("cut short or run on"), "{e}");
        for cut in [1, 8, 23] {
            let e = refused(&bytes[..cut]);
            assert!(
                e.contains(&format!(
                    "cut short inside its 24-byte header ({cut} byte(s))"
                )),
                "{e}"
            );
        }
        // Every single flipped bit of the format, the checksum and the payload is
        // named as damage (one of the length, as a length that does not fit).
        for at in 8..bytes.len() {
            for bit in 0..8 {
                let mut flipped = bytes.clone();
                flipped[at] ^= 1 << bit;
                let e = refused(&flipped);
                let named = match at {
                    12..20 => "(or its header is damaged)",
                    _ => "it is damaged: its CRC-32 is",
                };
                assert!(e.contains(named), "byte {at} bit {bit}: {e}");
            }
        }
        #[derive(Serialize)]
        struct LayoutOne {
            format: u32,
            name: String,
        }
        let mut old = Vec::new();
        let layout_one = LayoutOne {
            format: 1,
            name: "run".into(),
        };
        ciborium::into_writer(&layout_one, &mut old).unwrap();
        let e = refused(&old);
        assert!(
            e.contains("it has format 1 (the first layout, without a header), and this version reads format 7"),
            "{e}"
        );
        let e = refused(b"not a checkpoint");
        assert!(
            e.contains("not a checkpoint of this program: its 16 byte(s) do not start with the mark `p3o-ckpt`"),
            "{e}"
        );
    }
}
