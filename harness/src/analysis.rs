//! Post-processing of learning curves (EVALUATION.md §5): smoothing, downsampling to a
//! common step grid, aggregation over seeds (mean and SEM with ddof = 1, via
//! [`envs::stats::mean_sem`]) and the bootstrap confidence interval of the summary.

use crate::error::HarnessError;
use rand::RngExt;
use std::collections::BTreeMap;
use std::fmt;
use std::str::FromStr;

/// Smoothing of each run's return series before aggregation (§5 step 4).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Smoothing {
    /// No smoothing.
    #[default]
    None,
    /// `ravg:W` — trailing moving average over `W` points (fewer at the start).
    RunningMean(usize),
    /// `gauss:W` — Gaussian kernel on offsets `−W..W`, σ = `W`, normalised to sum 1,
    /// same-length convolution with zeros outside the series (the post-processing
    /// script's choice; it pulls the first and last `W` points toward 0).
    Gaussian(usize),
}

impl Smoothing {
    /// Apply to one series.
    pub fn apply(self, x: &[f64]) -> Vec<f64> {
        match self {
            Smoothing::None => x.to_vec(),
            Smoothing::RunningMean(w) => trailing_mean(x, w),
            Smoothing::Gaussian(w) => gaussian_zero_padded(x, w),
        }
    }
}

impl fmt::Display for Smoothing {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Smoothing::None => f.write_str("none"),
            Smoothing::RunningMean(w) => write!(f, "ravg:{w}"),
            Smoothing::Gaussian(w) => write!(f, "gauss:{w}"),
        }
    }
}

impl FromStr for Smoothing {
    type Err = HarnessError;
    fn from_str(s: &str) -> Result<Self, HarnessError> {
        let bad = || HarnessError::BadConfig {
            what: "--smooth".into(),
            reason: format!(
                "`{s}` is not a smoothing; valid: none, ravg[:W] (trailing mean, default W = 5), gauss[:W] (zero-padded Gaussian, σ = W, default 5), W >= 1"
            ),
        };
        let (name, w) = match s.split_once(':') {
            Some((n, w)) => (n, w.parse::<usize>().map_err(|_| bad())?),
            None => (s, 5),
        };
        if w == 0 {
            return Err(bad());
        }
        match name {
            "none" if !s.contains(':') => Ok(Smoothing::None),
            "ravg" => Ok(Smoothing::RunningMean(w)),
            "gauss" => Ok(Smoothing::Gaussian(w)),
            _ => Err(bad()),
        }
    }
}

/// Trailing moving average: `y_i = mean(x_{max(0, i−w+1)..=i})`.
pub fn trailing_mean(x: &[f64], w: usize) -> Vec<f64> {
    let w = w.max(1);
    (0..x.len())
        .map(|i| {
            let lo = (i + 1).saturating_sub(w);
            x[lo..=i].iter().sum::<f64>() / (i + 1 - lo) as f64
        })
        .collect()
}

/// The `2w+1` taps of the Gaussian kernel with σ = `w` on offsets `−w..w`, normalised
/// to sum 1.
pub fn gaussian_kernel(w: usize) -> Vec<f64> {
    let sigma = w.max(1) as f64;
    let w = w as i64;
    let k: Vec<f64> = (-w..=w)
        .map(|j| (-(j as f64).powi(2) / (2.0 * sigma * sigma)).exp())
        .collect();
    let total: f64 = k.iter().sum();
    k.into_iter().map(|v| v / total).collect()
}

/// Same-length convolution with [`gaussian_kernel`]`(w)`, values outside the series
/// counted as zero.
pub fn gaussian_zero_padded(x: &[f64], w: usize) -> Vec<f64> {
    let k = gaussian_kernel(w);
    let n = x.len() as i64;
    let w = w as i64;
    (0..n)
        .map(|i| {
            (-w..=w)
                .filter(|j| (0..n).contains(&(i + j)))
                .map(|j| k[(j + w) as usize] * x[(i + j) as usize])
                .sum()
        })
        .collect()
}

/// The positions `⌊linspace(0, n−1, p)⌋` kept by downsampling (§5 step 5), with
/// duplicates removed. `p = 0` keeps everything.
pub fn downsample_positions(n: usize, p: usize) -> Vec<usize> {
    if n == 0 {
        return Vec::new();
    }
    if p == 0 {
        return (0..n).collect();
    }
    if p == 1 {
        return vec![0];
    }
    // numpy: step = (stop − start)/(num − 1), y = arange(num)·step, last = stop exactly.
    let step = (n - 1) as f64 / (p - 1) as f64;
    let mut v: Vec<usize> = (0..p)
        .map(|i| {
            if i == p - 1 {
                n - 1
            } else {
                (i as f64 * step) as usize
            }
        })
        .collect();
    v.dedup();
    v
}

/// One run's learning curve: counted steps and average returns, in step order.
#[derive(Debug, Clone, PartialEq)]
pub struct Curve {
    /// Counted environment steps.
    pub steps: Vec<u64>,
    /// Average return at each step.
    pub returns: Vec<f64>,
}

/// The curve aggregated over seeds at each step of the grid.
#[derive(Debug, Clone, PartialEq)]
pub struct Aggregate {
    /// The step grid.
    pub steps: Vec<u64>,
    /// Mean over the runs that have the step.
    pub mean: Vec<f64>,
    /// SEM (ddof = 1) over those runs; NaN where only one run has the step.
    pub sem: Vec<f64>,
    /// How many runs have the step.
    pub count: Vec<usize>,
}

/// Smooth each run, downsample to the common grid (the steps of the first run at
/// [`downsample_positions`]`(n, num_points)`, or all steps of any run if
/// `num_points = 0`), and aggregate per step over the runs that have it (§5 steps 4–6).
pub fn aggregate(runs: &[Curve], smoothing: Smoothing, num_points: usize) -> Aggregate {
    let smoothed: Vec<Curve> = runs
        .iter()
        .map(|c| Curve {
            steps: c.steps.clone(),
            returns: smoothing.apply(&c.returns),
        })
        .collect();
    let grid: Option<Vec<u64>> = match (num_points, smoothed.first()) {
        (0, _) | (_, None) => None,
        (p, Some(first)) => {
            let mut unique = first.steps.clone();
            unique.sort_unstable();
            unique.dedup();
            Some(
                downsample_positions(unique.len(), p)
                    .into_iter()
                    .map(|i| unique[i])
                    .collect(),
            )
        }
    };
    let mut by_step: BTreeMap<u64, Vec<f64>> = BTreeMap::new();
    for c in &smoothed {
        for (&s, &r) in c.steps.iter().zip(&c.returns) {
            if grid.as_ref().is_none_or(|g| g.binary_search(&s).is_ok()) {
                by_step.entry(s).or_default().push(r);
            }
        }
    }
    let mut out = Aggregate {
        steps: Vec::new(),
        mean: Vec::new(),
        sem: Vec::new(),
        count: Vec::new(),
    };
    for (s, v) in by_step {
        let (m, e) = envs::stats::mean_sem(&v);
        out.steps.push(s);
        out.mean.push(m);
        out.sem.push(e);
        out.count.push(v.len());
    }
    out
}

/// Linear-interpolation quantile of sorted data (numpy's default).
pub fn quantile_sorted(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let h = q.clamp(0.0, 1.0) * (sorted.len() - 1) as f64;
    let lo = h.floor() as usize;
    let hi = h.ceil() as usize;
    sorted[lo] + (h - lo as f64) * (sorted[hi] - sorted[lo])
}

/// Percentile bootstrap confidence interval of the mean of `x` at level `level`
/// (e.g. 0.95), from `resamples` resamples with replacement drawn from
/// `envs::stream(seed, &[BOOTSTRAP])` — deterministic for a given seed. Undefined (NaN)
/// for fewer than two values, whose resamples are all the same, or no resamples.
pub fn bootstrap_ci(x: &[f64], level: f64, resamples: usize, seed: u64) -> (f64, f64) {
    if x.len() < 2 || resamples == 0 {
        return (f64::NAN, f64::NAN);
    }
    const BOOTSTRAP: u64 = 0x424f_4f54; // "BOOT"
    let mut rng = envs::stream(seed, &[BOOTSTRAP]);
    let n = x.len();
    let mut means: Vec<f64> = (0..resamples)
        .map(|_| (0..n).map(|_| x[rng.random_range(0..n)]).sum::<f64>() / n as f64)
        .collect();
    means.sort_by(f64::total_cmp);
    let a = (1.0 - level) / 2.0;
    (quantile_sorted(&means, a), quantile_sorted(&means, 1.0 - a))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn trailing_mean_averages_what_is_available() {
        let y = trailing_mean(&[1.0, 2.0, 3.0, 4.0, 5.0], 3);
        assert_eq!(y, vec![1.0, 1.5, 2.0, 3.0, 4.0]);
        assert_eq!(trailing_mean(&[4.0, 8.0], 1), vec![4.0, 8.0]);
    }

    #[test]
    fn gaussian_kernel_has_2w_plus_1_taps_with_sigma_w() {
        let k = gaussian_kernel(2);
        assert_eq!(k.len(), 5);
        let raw = [
            (-2.0f64 / 4.0).exp(),
            (-0.125f64).exp(),
            1.0,
            (-0.125f64).exp(),
            (-0.5f64).exp(),
        ];
        let total: f64 = raw.iter().sum();
        for (a, b) in k.iter().zip(raw) {
            assert!((a - b / total).abs() < 1e-15);
        }
        assert!((k.iter().sum::<f64>() - 1.0).abs() < 1e-15);
    }

    #[test]
    fn gaussian_smoothing_pads_with_zeros() {
        // A constant series: the interior is unchanged, the ends lose the taps that
        // fall outside (they are pulled toward 0).
        let w = 2;
        let k = gaussian_kernel(w);
        let y = gaussian_zero_padded(&[-10.0; 7], w);
        assert!((y[3] + 10.0).abs() < 1e-12);
        assert!((y[2] + 10.0).abs() < 1e-12);
        assert!((y[0] + 10.0 * (k[2] + k[3] + k[4])).abs() < 1e-12);
        assert!((y[1] + 10.0 * (k[1] + k[2] + k[3] + k[4])).abs() < 1e-12);
        assert!((y[6] - y[0]).abs() < 1e-12);
        // A unit impulse reproduces the kernel.
        let mut x = vec![0.0; 9];
        x[4] = 1.0;
        let y = gaussian_zero_padded(&x, w);
        for j in 0..5 {
            assert!((y[2 + j] - k[j]).abs() < 1e-15);
        }
        assert_eq!(y[0], 0.0);
    }

    #[test]
    fn smoothing_names_parse() {
        assert_eq!(
            "ravg:7".parse::<Smoothing>().unwrap(),
            Smoothing::RunningMean(7)
        );
        assert_eq!(
            "gauss".parse::<Smoothing>().unwrap(),
            Smoothing::Gaussian(5)
        );
        assert_eq!("none".parse::<Smoothing>().unwrap(), Smoothing::None);
        for bad in ["gauss:0", "box:3", "ravg:x", "none:2"] {
            assert!(bad.parse::<Smoothing>().is_err(), "{bad}");
        }
    }

    #[test]
    fn downsample_positions_match_numpy_linspace_truncation() {
        assert_eq!(downsample_positions(10, 4), vec![0, 3, 6, 9]);
        assert_eq!(downsample_positions(11, 4), vec![0, 3, 6, 10]);
        // int(linspace(0, 78, 5)) = [0, 19, 39, 58, 78]
        assert_eq!(downsample_positions(79, 5), vec![0, 19, 39, 58, 78]);
        assert_eq!(downsample_positions(3, 10), vec![0, 1, 2]);
        assert_eq!(downsample_positions(5, 0), vec![0, 1, 2, 3, 4]);
        assert_eq!(downsample_positions(5, 1), vec![0]);
    }

    #[test]
    fn aggregate_uses_ddof_one_and_only_present_runs() {
        let runs = vec![
            Curve {
                steps: vec![0, 10, 20],
                returns: vec![1.0, 2.0, 3.0],
            },
            Curve {
                steps: vec![0, 10, 20],
                returns: vec![3.0, 4.0, 7.0],
            },
            Curve {
                steps: vec![0, 10],
                returns: vec![5.0, 6.0],
            },
        ];
        let a = aggregate(&runs, Smoothing::None, 0);
        assert_eq!(a.steps, vec![0, 10, 20]);
        assert_eq!(a.mean, vec![3.0, 4.0, 5.0]);
        assert_eq!(a.count, vec![3, 3, 2]);
        // step 0: values 1,3,5 → sd 2 (ddof 1) → SEM 2/√3; step 20: 3,7 → sd √8 → SEM 2.
        assert!((a.sem[0] - 2.0 / 3f64.sqrt()).abs() < 1e-15);
        assert!((a.sem[2] - 2.0).abs() < 1e-15);
        // Downsampling keeps the first run's steps at the truncated positions.
        let d = aggregate(&runs, Smoothing::None, 2);
        assert_eq!(d.steps, vec![0, 20]);
        // Smoothing is applied per run before aggregation.
        let s = aggregate(&runs, Smoothing::RunningMean(2), 0);
        assert_eq!(s.mean[1], (1.5 + 3.5 + 5.5) / 3.0);
    }

    #[test]
    fn bootstrap_ci_matches_the_exact_two_point_distribution() {
        // Resampling {0, 1}: the mean is 0 w.p. 1/4, 0.5 w.p. 1/2, 1 w.p. 1/4, so the
        // 2.5 % and 97.5 % quantiles are 0 and 1.
        let (lo, hi) = bootstrap_ci(&[0.0, 1.0], 0.95, 4000, 1);
        assert_eq!((lo, hi), (0.0, 1.0));
        // A 40 % interval: quantiles 0.3 and 0.7 of that distribution are 0.5 (far
        // from the jumps at 0.25 and 0.75, several binomial sd away).
        let (lo, hi) = bootstrap_ci(&[0.0, 1.0], 0.4, 4000, 1);
        assert_eq!((lo, hi), (0.5, 0.5));
        // Constant data: a point interval.
        assert_eq!(bootstrap_ci(&[2.5; 6], 0.95, 100, 3), (2.5, 2.5));
        // One value (one seed): no interval.
        let (lo, hi) = bootstrap_ci(&[2.5], 0.95, 100, 3);
        assert!(lo.is_nan() && hi.is_nan());
        // Deterministic per seed.
        let x: Vec<f64> = (0..10).map(|i| (i * i) as f64).collect();
        assert_eq!(
            bootstrap_ci(&x, 0.95, 500, 9),
            bootstrap_ci(&x, 0.95, 500, 9)
        );
    }

    #[test]
    fn bootstrap_ci_approaches_the_normal_interval() {
        // For n = 400 the bootstrap distribution of the mean is close to normal with
        // sd σ/√n (σ with ddof 0): the interval is mean ± 1.96·σ/√n within ~5 %.
        let x: Vec<f64> = (0..400).map(|i| ((i * 37) % 101) as f64).collect();
        let n = x.len() as f64;
        let m = x.iter().sum::<f64>() / n;
        let sd = (x.iter().map(|v| (v - m).powi(2)).sum::<f64>() / n).sqrt();
        let half = 1.96 * sd / n.sqrt();
        let (lo, hi) = bootstrap_ci(&x, 0.95, 20_000, 5);
        assert!(((m - lo) / half - 1.0).abs() < 0.05, "{lo} {m} {half}");
        assert!(((hi - m) / half - 1.0).abs() < 0.05, "{hi} {m} {half}");
    }
}
