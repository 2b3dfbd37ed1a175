//! Reads the reference-parity fixtures (`tests/data/*.json` of the including crate), which
//! the `scripts/reference_parity/*_fixture.py` scripts write from the authors' JAX code:
//! sizes, named parameters and gradients (flax module paths, row-major data with shapes),
//! inputs and outputs; and the two-sample statistics of the in-distribution checks. One
//! file for the tests of every crate (`#[path]`-included).

// Each including test crate uses a part of it.
#![allow(dead_code)]

use burn::module::Param;
use burn::prelude::*;

/// A parsed fixture.
pub struct ReferenceFixture(pub serde_json::Value);

impl ReferenceFixture {
    /// `tests/data/{name}` of the crate being tested.
    pub fn load(name: &str) -> Self {
        let path = format!("{}/tests/data/{name}", env!("CARGO_MANIFEST_DIR"));
        let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{path}: {e}"));
        Self(serde_json::from_str(&text).unwrap_or_else(|e| panic!("{path}: {e}")))
    }

    pub fn numbers(v: &serde_json::Value) -> Vec<f64> {
        v.as_array()
            .expect("an array of numbers")
            .iter()
            .map(|x| x.as_f64().expect("a number"))
            .collect()
    }

    /// The top-level array `key`.
    pub fn field(&self, key: &str) -> Vec<f64> {
        Self::numbers(&self.0[key])
    }

    /// The top-level array `key` in f32.
    pub fn f32s(&self, key: &str) -> Vec<f32> {
        self.field(key).into_iter().map(|x| x as f32).collect()
    }

    /// The top-level number `key`.
    pub fn scalar(&self, key: &str) -> f64 {
        self.0[key].as_f64().expect("a number")
    }

    /// `sizes.{key}`.
    pub fn size(&self, key: &str) -> usize {
        self.0["sizes"][key].as_u64().expect("a size") as usize
    }

    /// `sizes.{key}`, a list.
    pub fn sizes(&self, key: &str) -> Vec<usize> {
        Self::numbers(&self.0["sizes"][key])
            .into_iter()
            .map(|x| x as usize)
            .collect()
    }

    fn entry(&self, group: &str, name: &str) -> &serde_json::Value {
        let entry = &self.0[group][name];
        assert!(!entry.is_null(), "fixture has no {group} entry {name}");
        entry
    }

    /// Entry `name` of `group` (`"params"`, `"grads"`, …), flattened row-major.
    pub fn array(&self, group: &str, name: &str) -> Vec<f64> {
        Self::numbers(&self.entry(group, name)["data"])
    }

    /// The flax `Dense` (or `DenseGeneral`, its axes flattened row-major) `name` of `group`
    /// with `d_in` inputs, as a burn `Linear` (`{name}/kernel`, `{name}/bias`).
    pub fn dense(&self, group: &str, name: &str, d_in: usize, device: &Device) -> burn::nn::Linear {
        let f32s = |v: Vec<f64>| v.into_iter().map(|x| x as f32).collect::<Vec<_>>();
        let kernel = f32s(self.array(group, &format!("{name}/kernel")));
        let bias = f32s(self.array(group, &format!("{name}/bias")));
        let d_out = kernel.len() / d_in;
        assert_eq!(
            d_out * d_in,
            kernel.len(),
            "{name}: kernel of {d_in} inputs"
        );
        burn::nn::Linear {
            weight: Param::from_data(TensorData::new(kernel, [d_in, d_out]), device),
            bias: Some(Param::from_data(TensorData::new(bias, [d_out]), device)),
        }
    }
}

/// The columns `[c0, c0 + width)` of a row-major matrix with `cols` columns.
pub fn columns(m: &[f64], cols: usize, c0: usize, width: usize) -> Vec<f64> {
    m.chunks(cols)
        .flat_map(|row| row[c0..c0 + width].iter().copied())
        .collect()
}

/// A GRU cell's values in the port's fused layout (the input kernel `[d_in, 3H]` laid out
/// `ir | iz | in`, its bias `[3H]`, the hidden-gate kernel `[H, 2H]` laid out `hr | hz`),
/// split into the reference's per-gate entries: `(flax path relative to the cell, values)`.
/// The candidate's hidden transform `hn` is a plain Dense in both.
pub fn split_gru_cell(
    input: &[f64],
    input_bias: &[f64],
    gates: &[f64],
    h: usize,
) -> Vec<(String, Vec<f64>)> {
    let mut out = Vec::new();
    for (g, gate) in ["ir", "iz", "in"].iter().enumerate() {
        out.push((format!("{gate}/kernel"), columns(input, 3 * h, g * h, h)));
        out.push((
            format!("{gate}/bias"),
            input_bias[g * h..(g + 1) * h].to_vec(),
        ));
    }
    for (g, gate) in ["hr", "hz"].iter().enumerate() {
        out.push((format!("{gate}/kernel"), columns(gates, 2 * h, g * h, h)));
    }
    out
}

/// The mean of `x` and its squared standard error (variance with ddof = 1, over `n`).
pub fn mean_and_se2(x: &[f64]) -> (f64, f64) {
    let n = x.len() as f64;
    let mean = x.iter().sum::<f64>() / n;
    let var = x.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1.0);
    (mean, var / n)
}

/// Welch's t of the difference of two means, from each one's `(mean, squared standard
/// error)`.
pub fn welch_t_of(a: (f64, f64), b: (f64, f64)) -> f64 {
    (a.0 - b.0) / (a.1 + b.1).sqrt()
}

/// Welch's t of the difference of two sample means.
pub fn welch_t(a: &[f64], b: &[f64]) -> f64 {
    welch_t_of(mean_and_se2(a), mean_and_se2(b))
}

/// Absolute deviations from the median: their means differ where the spreads do
/// (the Brown–Forsythe test of equal variances, read through [`welch_t`]).
pub fn spread(x: &[f64]) -> Vec<f64> {
    let mut sorted = x.to_vec();
    sorted.sort_by(f64::total_cmp);
    let median = sorted[sorted.len() / 2];
    x.iter().map(|v| (v - median).abs()).collect()
}

/// Welch's t of `ours` against a reference sample known by its moments (`summary` of
/// `scripts/reference_parity/common.py`: `n`, `mean`, `var`, `spread_mean`, `spread_var`):
/// `(t of the means, t of the spreads)`, the second the Brown–Forsythe comparison of
/// [`spread`].
pub fn welch_t_against(ours: &[f64], reference: &serde_json::Value) -> (f64, f64) {
    let get = |key: &str| {
        reference[key]
            .as_f64()
            .unwrap_or_else(|| panic!("summary {key}"))
    };
    let n = get("n");
    (
        welch_t_of(mean_and_se2(ours), (get("mean"), get("var") / n)),
        welch_t_of(
            mean_and_se2(&spread(ours)),
            (get("spread_mean"), get("spread_var") / n),
        ),
    )
}

/// Asserts that `ours` agrees with a reference sample known by its moments
/// ([`welch_t_against`]) in mean and in spread, to Welch's |t| < 4; prints both means and
/// both t values under `what`.
pub fn assert_agrees_with(what: &str, ours: &[f64], reference: &serde_json::Value) {
    let (t_mean, t_spread) = welch_t_against(ours, reference);
    eprintln!(
        "{what}: ours {:.6}, theirs {:.6}; Welch t of the mean {t_mean:.2}, of the spread {t_spread:.2}",
        mean_and_se2(ours).0,
        reference["mean"].as_f64().unwrap_or(f64::NAN)
    );
    assert!(
        t_mean.abs() < 4.0 && t_spread.abs() < 4.0,
        "{what}: Welch t {t_mean:.2} (mean), {t_spread:.2} (spread) against the reference"
    );
}
