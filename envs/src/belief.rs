//! The bootstrap particle belief filter shared by P3O's inner filters, every baseline
//! and every evaluation (ENVIRONMENTS.md §2.5).
//!
//! A belief is `M` weighted particles in f64 with *unnormalised* log-weights accumulated
//! since the last resampling; normalised weights are derived when needed, never stored.
//! [`Beliefs`] stores many beliefs of equal size contiguously (one per history particle
//! or per rollout) and hands out [`Belief`] / [`BeliefMut`] views; every operation is a
//! method on a view, so a single belief and a batch share one implementation.
//!
//! One filter step ([`BeliefMut::step`]): adaptive resampling (if `ESS < 0.75·M`),
//! propagation through `f(·|s, a)`, reweighting by `g(z|s)`. It returns the
//! log-likelihood increment `log p̂(z_t | z_{0:t−1})`.
//!
//! Underflow: weights live in the log domain and every normalisation is shifted by the
//! maximum, so observation log-densities that are all tiny (say `−1e6`) are handled
//! exactly. Only a non-finite log-normaliser (every likelihood exactly zero, or NaN) is
//! unrecoverable and yields [`EnvError::DegenerateBelief`].

use crate::error::EnvError;
use crate::pomdp::{MAX_DIM, Pomdp};
use crate::resample::{ResampleWhen, Resampler, categorical, ess, log_sum_exp};
use crate::rng::Rng;
use rayon::prelude::*;

/// Read-only view of one belief.
#[derive(Debug, Clone, Copy)]
pub struct Belief<'a> {
    /// Particles, row-major `M × dim`.
    pub particles: &'a [f64],
    /// Unnormalised log-weights (length `M`).
    pub log_weights: &'a [f64],
    /// Ancestor index of each particle at the last step (identity if not resampled).
    pub ancestors: &'a [usize],
    /// State dimension.
    pub dim: usize,
}

/// Mutable view of one belief.
#[derive(Debug)]
pub struct BeliefMut<'a> {
    /// Particles, row-major `M × dim`.
    pub particles: &'a mut [f64],
    /// Unnormalised log-weights (length `M`).
    pub log_weights: &'a mut [f64],
    /// Ancestor index of each particle at the last step.
    pub ancestors: &'a mut [usize],
    /// State dimension.
    pub dim: usize,
}

impl<'a> Belief<'a> {
    /// Number of particles `M`.
    #[inline]
    pub fn len(&self) -> usize {
        self.log_weights.len()
    }
    /// Whether the belief has no particles.
    #[inline]
    pub fn is_empty(&self) -> bool {
        self.log_weights.is_empty()
    }
    /// Particle `m`.
    #[inline]
    pub fn particle(&self, m: usize) -> &'a [f64] {
        &self.particles[m * self.dim..(m + 1) * self.dim]
    }
    /// `LSE(log_weights)`.
    #[inline]
    pub fn log_normaliser(&self) -> f64 {
        log_sum_exp(self.log_weights)
    }
    /// Effective sample size.
    #[inline]
    pub fn ess(&self) -> f64 {
        ess(self.log_weights)
    }
    /// Whether the adaptive rule would resample (`ESS < 0.75·M`, strict).
    #[inline]
    pub fn needs_resampling(&self) -> bool {
        ResampleWhen::Adaptive.due(self.ess(), self.len())
    }
    /// Normalised weights `W = softmax(lw)` written into `out`.
    pub fn weights(&self, out: &mut [f64]) {
        crate::resample::normalise(self.log_weights, out);
    }
    /// Normalised weights as a new vector.
    pub fn weights_vec(&self) -> Vec<f64> {
        let mut w = vec![0.0; self.len()];
        self.weights(&mut w);
        w
    }
    /// `Σ_m W_m h(s_m)`.
    #[inline]
    pub fn expectation(&self, mut h: impl FnMut(&[f64]) -> f64) -> f64 {
        let lse = self.log_normaliser();
        let mut acc = 0.0;
        for (x, &lw) in self.particles.chunks_exact(self.dim).zip(self.log_weights) {
            acc += (lw - lse).exp() * h(x);
        }
        acc
    }
    /// Expected reward `ℓ = Σ_m W_m R(s_m, a, t)` under the belief.
    #[inline]
    pub fn expected_reward<P: Pomdp + ?Sized>(&self, pomdp: &P, a: &[f64], t: usize) -> f64 {
        // R = −ℓ_t(s) − c(a): the action cost does not depend on the particle.
        self.expectation(|s| -pomdp.state_cost(s, t)) - pomdp.action_cost(a)
    }
    /// Weighted mean (length `dim`).
    pub fn mean(&self, out: &mut [f64]) {
        crate::stats::weighted_mean(self.particles, self.dim, &self.weights_vec(), out);
    }
    /// Weighted covariance, row-major `dim × dim`, no bias correction.
    pub fn cov(&self, out: &mut [f64]) {
        crate::stats::weighted_cov(self.particles, self.dim, &self.weights_vec(), out);
    }
    /// [`Belief::mean`] and [`Belief::cov`] from one computation of the weights.
    pub fn mean_cov(&self, mean: &mut [f64], cov: &mut [f64]) {
        let w = self.weights_vec();
        crate::stats::weighted_mean_cov(self.particles, self.dim, &w, mean, cov);
    }
    /// Draw `z ~ Σ_m W_m g(·|s_m)`: pick a particle by its weight, then sample `g`.
    pub fn sample_predictive_obs<P: Pomdp + ?Sized>(
        &self,
        pomdp: &P,
        rng: &mut Rng,
        out: &mut [f64],
    ) {
        let j = categorical(&self.weights_vec(), rng);
        pomdp.sample_obs(self.particle(j), rng, out);
    }
}

impl<'a> BeliefMut<'a> {
    /// Read-only view.
    #[inline]
    pub fn as_ref(&self) -> Belief<'_> {
        Belief {
            particles: self.particles,
            log_weights: self.log_weights,
            ancestors: self.ancestors,
            dim: self.dim,
        }
    }

    /// Number of particles `M`.
    #[inline]
    pub fn len(&self) -> usize {
        self.log_weights.len()
    }
    /// Whether the belief has no particles.
    #[inline]
    pub fn is_empty(&self) -> bool {
        self.log_weights.is_empty()
    }

    /// Fill with i.i.d. belief-prior particles and uniform weights (`lw = 0`).
    pub fn init_prior<P: Pomdp + ?Sized>(&mut self, pomdp: &P, rng: &mut Rng) {
        for x in self.particles.chunks_exact_mut(self.dim) {
            pomdp.sample_prior(rng, x);
        }
        self.log_weights.fill(0.0);
        for (m, a) in self.ancestors.iter_mut().enumerate() {
            *a = m;
        }
    }

    /// Filter initialisation from the first observation: prior particles, then
    /// reweighting by `g(z_0|s)`. Returns `log p̂(z_0) = LSE(log g) − log M`.
    pub fn init<P: Pomdp + ?Sized>(
        &mut self,
        pomdp: &P,
        z0: &[f64],
        rng: &mut Rng,
    ) -> Result<f64, EnvError> {
        self.init_prior(pomdp, rng);
        self.reweight(pomdp, z0)
    }

    /// Add `log g(z|s_m)` to every log-weight. Returns the log-likelihood increment
    /// `LSE(lw_new) − LSE(lw_old)`, or [`EnvError::DegenerateBelief`] if the new
    /// log-normaliser is not finite.
    #[inline]
    pub fn reweight<P: Pomdp + ?Sized>(&mut self, pomdp: &P, z: &[f64]) -> Result<f64, EnvError> {
        let before = log_sum_exp(self.log_weights);
        for (x, lw) in self
            .particles
            .chunks_exact(self.dim)
            .zip(self.log_weights.iter_mut())
        {
            *lw += pomdp.obs_log_prob(z, x);
        }
        let after = log_sum_exp(self.log_weights);
        if !after.is_finite() {
            return Err(EnvError::DegenerateBelief {
                context: String::new(),
                particles: self.len(),
                log_normaliser: after,
            });
        }
        Ok(after - before)
    }

    /// Propagate every particle independently through `f(·|s, a)`; weights unchanged.
    #[inline]
    pub fn propagate<P: Pomdp + ?Sized>(&mut self, pomdp: &P, a: &[f64], rng: &mut Rng) {
        let d = self.dim;
        let mut next = [0.0; MAX_DIM];
        for x in self.particles.chunks_exact_mut(d) {
            pomdp.sample_trans(x, a, rng, &mut next[..d]);
            x.copy_from_slice(&next[..d]);
        }
    }

    /// Resample unconditionally: draw `M` ancestors from `W`, gather, set `lw = 0`.
    pub fn resample(&mut self, resampler: Resampler, rng: &mut Rng) {
        let m = self.len();
        let w = self.as_ref().weights_vec();
        resampler.resample(&w, rng, self.ancestors);
        let old = self.particles.to_vec();
        let d = self.dim;
        for (j, &i) in self.ancestors.iter().enumerate() {
            self.particles[j * d..(j + 1) * d].copy_from_slice(&old[i * d..(i + 1) * d]);
        }
        debug_assert_eq!(self.ancestors.len(), m);
        self.log_weights.fill(0.0);
    }

    /// The adaptive rule: resample iff `ESS < 0.75·M`; otherwise record the identity
    /// ancestors and keep the weights. Returns whether it resampled.
    #[inline]
    pub fn resample_if_needed(&mut self, resampler: Resampler, rng: &mut Rng) -> bool {
        self.resample_when(ResampleWhen::Adaptive, resampler, rng)
    }

    /// Resample if `when` says so (the adaptive rule, or every step); otherwise record
    /// the identity ancestors and keep the weights. Returns whether it resampled.
    #[inline]
    pub fn resample_when(
        &mut self,
        when: ResampleWhen,
        resampler: Resampler,
        rng: &mut Rng,
    ) -> bool {
        if when.due(self.as_ref().ess(), self.len()) {
            self.resample(resampler, rng);
            true
        } else {
            for (m, a) in self.ancestors.iter_mut().enumerate() {
                *a = m;
            }
            false
        }
    }

    /// One filter step with action `a` and new observation `z`: adaptive resampling,
    /// propagation, reweighting. Returns `log p̂(z | past)`.
    #[inline]
    pub fn step<P: Pomdp + ?Sized>(
        &mut self,
        pomdp: &P,
        a: &[f64],
        z: &[f64],
        resampler: Resampler,
        rng: &mut Rng,
    ) -> Result<f64, EnvError> {
        self.resample_if_needed(resampler, rng);
        self.propagate(pomdp, a, rng);
        self.reweight(pomdp, z)
    }

    /// Overwrite this belief with a copy of `src` (same `M` and `dim`).
    pub fn copy_from(&mut self, src: Belief<'_>) {
        self.particles.copy_from_slice(src.particles);
        self.log_weights.copy_from_slice(src.log_weights);
        self.ancestors.copy_from_slice(src.ancestors);
    }
}

/// `count` beliefs of `M` particles each, stored contiguously.
#[derive(Debug, Clone, PartialEq)]
pub struct Beliefs {
    count: usize,
    m: usize,
    dim: usize,
    particles: Vec<f64>,
    log_weights: Vec<f64>,
    ancestors: Vec<usize>,
}

impl Beliefs {
    /// `count` empty (all-zero, uniform-weight) beliefs of `m` particles of dimension `dim`.
    pub fn new(count: usize, m: usize, dim: usize) -> Self {
        assert!(m > 0, "a belief needs at least one particle");
        assert!(
            dim > 0 && dim <= MAX_DIM,
            "state dimension must be in 1..={MAX_DIM}"
        );
        let ancestors = (0..count).flat_map(|_| 0..m).collect();
        Self {
            count,
            m,
            dim,
            particles: vec![0.0; count * m * dim],
            log_weights: vec![0.0; count * m],
            ancestors,
        }
    }

    /// Number of beliefs.
    #[inline]
    pub fn count(&self) -> usize {
        self.count
    }
    /// Particles per belief `M`.
    #[inline]
    pub fn particles_per_belief(&self) -> usize {
        self.m
    }
    /// State dimension.
    #[inline]
    pub fn dim(&self) -> usize {
        self.dim
    }
    /// All particles, `count × M × dim` row-major.
    #[inline]
    pub fn particles(&self) -> &[f64] {
        &self.particles
    }
    /// All log-weights, `count × M`.
    #[inline]
    pub fn log_weights(&self) -> &[f64] {
        &self.log_weights
    }
    /// All ancestor indices, `count × M`.
    #[inline]
    pub fn ancestors(&self) -> &[usize] {
        &self.ancestors
    }

    /// View of belief `i`.
    #[inline]
    pub fn get(&self, i: usize) -> Belief<'_> {
        let (m, d) = (self.m, self.dim);
        Belief {
            particles: &self.particles[i * m * d..(i + 1) * m * d],
            log_weights: &self.log_weights[i * m..(i + 1) * m],
            ancestors: &self.ancestors[i * m..(i + 1) * m],
            dim: d,
        }
    }

    /// Mutable view of belief `i`.
    #[inline]
    pub fn get_mut(&mut self, i: usize) -> BeliefMut<'_> {
        let (m, d) = (self.m, self.dim);
        BeliefMut {
            particles: &mut self.particles[i * m * d..(i + 1) * m * d],
            log_weights: &mut self.log_weights[i * m..(i + 1) * m],
            ancestors: &mut self.ancestors[i * m..(i + 1) * m],
            dim: d,
        }
    }

    /// Iterator over views.
    pub fn iter(&self) -> impl ExactSizeIterator<Item = Belief<'_>> + '_ {
        (0..self.count).map(move |i| self.get(i))
    }

    /// Parallel iterator over mutable views (for rayon).
    pub fn par_iter_mut(&mut self) -> impl IndexedParallelIterator<Item = BeliefMut<'_>> + '_ {
        let (m, d) = (self.m, self.dim);
        self.particles
            .par_chunks_mut(m * d)
            .zip(self.log_weights.par_chunks_mut(m))
            .zip(self.ancestors.par_chunks_mut(m))
            .map(move |((p, lw), a)| BeliefMut {
                particles: p,
                log_weights: lw,
                ancestors: a,
                dim: d,
            })
    }

    /// Sequential iterator over mutable views.
    pub fn iter_mut(&mut self) -> impl Iterator<Item = BeliefMut<'_>> + '_ {
        let (m, d) = (self.m, self.dim);
        self.particles
            .chunks_mut(m * d)
            .zip(self.log_weights.chunks_mut(m))
            .zip(self.ancestors.chunks_mut(m))
            .map(move |((p, lw), a)| BeliefMut {
                particles: p,
                log_weights: lw,
                ancestors: a,
                dim: d,
            })
    }

    /// The beliefs at `indices`, in that order (whole belief sets are copied).
    pub fn gather(&self, indices: &[usize]) -> Beliefs {
        let mut out = Beliefs::new(indices.len(), self.m, self.dim);
        for (j, &i) in indices.iter().enumerate() {
            out.get_mut(j).copy_from(self.get(i));
        }
        out
    }

    /// Run one filter step on every belief in parallel: belief `i` uses action row `i`
    /// of `actions`, observation row `i` of `observations` and `rngs[i]`. Returns the
    /// log-likelihood increments, or the first degenerate belief's error (naming its
    /// index).
    pub fn step_all<P: Pomdp + ?Sized>(
        &mut self,
        pomdp: &P,
        actions: &[f64],
        observations: &[f64],
        resampler: Resampler,
        rngs: &mut [Rng],
    ) -> Result<Vec<f64>, EnvError> {
        let (da, dz) = (pomdp.action_dim(), pomdp.obs_dim());
        assert_eq!(actions.len(), self.count * da, "one action row per belief");
        assert_eq!(
            observations.len(),
            self.count * dz,
            "one observation row per belief"
        );
        assert_eq!(rngs.len(), self.count, "one random stream per belief");
        self.par_iter_mut()
            .zip(actions.par_chunks(da))
            .zip(observations.par_chunks(dz))
            .zip(rngs.par_iter_mut())
            .enumerate()
            .map(|(i, (((mut b, a), z), rng))| {
                b.step(pomdp, a, z, resampler, rng)
                    .map_err(|e| e.at(|| format!("belief {i}")))
            })
            // Every result first, then the first error in belief order: rayon's own
            // `collect` into a `Result` returns whichever error a thread met first.
            .collect::<Vec<_>>()
            .into_iter()
            .collect()
    }

    /// A copy in which every belief is adaptively resampled with its own stream
    /// (`rngs[i]` for belief `i`): the input of belief policies, prepared without
    /// touching the filter itself.
    pub fn resampled_copy<R>(&self, resampler: Resampler, rngs: &mut [R]) -> Beliefs
    where
        R: std::borrow::BorrowMut<Rng> + Send,
    {
        assert_eq!(rngs.len(), self.count, "one random stream per belief");
        let mut out = self.clone();
        out.par_iter_mut()
            .zip(rngs.par_iter_mut())
            .for_each(|(mut b, rng)| {
                b.resample_if_needed(resampler, rng.borrow_mut());
            });
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::stream;
    use crate::tasks::Task;
    use rand::RngExt;

    #[test]
    fn resampling_gathers_and_resets_weights() {
        // The reference's intended test (EVALUATION.md §7.1): M = 20, d_s = 3,
        // log-weights ~ N(0, 1), seeds 0 and 123.
        for seed in [0u64, 123] {
            let mut rng = stream(seed, &[]);
            let mut b = Beliefs::new(1, 20, 3);
            let mut v = b.get_mut(0);
            for x in v.particles.iter_mut() {
                *x = rng.sample(rand_distr::StandardNormal);
            }
            for lw in v.log_weights.iter_mut() {
                *lw = 3.0 * rng.sample::<f64, _>(rand_distr::StandardNormal);
            }
            let before = v.as_ref().particles.to_vec();
            let resampled = v.resample_if_needed(Resampler::Systematic, &mut rng);
            assert!(resampled, "ESS of N(0, 9) log-weights is far below 0.75·M");
            for (j, &i) in v.ancestors.iter().enumerate() {
                assert!(i < 20);
                assert_eq!(&v.particles[j * 3..j * 3 + 3], &before[i * 3..i * 3 + 3]);
            }
            assert!(v.log_weights.iter().all(|&x| x == 0.0));
            // Uniform weights: no resampling, identity ancestors, weights untouched.
            let resampled = v.resample_if_needed(Resampler::Systematic, &mut rng);
            assert!(!resampled);
            assert!(v.ancestors.iter().enumerate().all(|(j, &i)| i == j));
            assert!(
                v.log_weights.iter().all(|&x| x == 0.0),
                "weights must be left untouched"
            );
            assert_eq!(v.as_ref().particles.len(), before.len());
        }
    }

    /// `EveryStep` resamples whatever the ESS, uniform weights included (P3O.md §15's
    /// always-resample alternative), and `Adaptive` is `resample_if_needed`.
    #[test]
    fn every_step_resamples_uniform_weights_too() {
        let mut rng = stream(4, &[]);
        let mut b = Beliefs::new(1, 6, 1);
        let mut v = b.get_mut(0);
        for (m, x) in v.particles.iter_mut().enumerate() {
            *x = m as f64;
        }
        assert!(!v.resample_when(ResampleWhen::Adaptive, Resampler::Multinomial, &mut rng));
        assert_eq!(v.ancestors, &[0, 1, 2, 3, 4, 5]);
        // Multinomial draws from six equal weights repeat an index with probability
        // 1 − 6!/6⁶ ≈ 0.985; the stream is fixed, so check what it drew is a gather.
        assert!(v.resample_when(ResampleWhen::EveryStep, Resampler::Multinomial, &mut rng));
        let anc = v.ancestors.to_vec();
        assert!(anc != [0, 1, 2, 3, 4, 5], "{anc:?}");
        for (j, &i) in anc.iter().enumerate() {
            assert_eq!(v.particles[j], i as f64);
        }
        assert!(v.log_weights.iter().all(|&x| x == 0.0));
        assert!(ResampleWhen::EveryStep.due(6.0, 6));
        assert!(!ResampleWhen::Adaptive.due(4.5, 6));
        assert!(ResampleWhen::Adaptive.due(4.49, 6));
    }

    /// The threshold is strict (ENVIRONMENTS.md §2.5, EVALUATION.md §7.2.3): M = 4 with
    /// log-weights (0, 0, 0, −∞) has ESS exactly 3 = 0.75·M, which does not resample; with
    /// the third weight e^{−0.1} the ESS is 2.994, which does.
    #[test]
    fn the_ess_threshold_is_strict() {
        let mut rng = stream(9, &[]);
        let mut b = Beliefs::new(1, 4, 1);
        let mut v = b.get_mut(0);
        v.log_weights
            .copy_from_slice(&[0.0, 0.0, 0.0, f64::NEG_INFINITY]);
        assert_eq!(v.as_ref().ess(), 3.0);
        assert!(!v.resample_if_needed(Resampler::Systematic, &mut rng));
        assert_eq!(v.ancestors, &[0, 1, 2, 3]);
        v.log_weights
            .copy_from_slice(&[0.0, 0.0, -0.1, f64::NEG_INFINITY]);
        assert!(v.as_ref().ess() < 3.0);
        assert!(v.resample_if_needed(Resampler::Systematic, &mut rng));
        assert!(
            v.ancestors.iter().all(|&a| a < 3),
            "the −∞ particle is never picked"
        );
    }

    #[test]
    fn without_resampling_log_weights_accumulate() {
        let task = Task::from_name("linear-2d").unwrap();
        let mut rng = stream(5, &[]);
        let mut b = Beliefs::new(1, 64, 2);
        let mut v = b.get_mut(0);
        v.init_prior(&task, &mut rng);
        let z = [1.0];
        v.reweight(&task, &z).unwrap();
        let lw1 = v.log_weights.to_vec();
        v.reweight(&task, &[1.05]).unwrap();
        // No renormalisation in log space: the second increment adds on top of the first.
        let expected: Vec<f64> = (0..64)
            .map(|m| lw1[m] + task.obs_log_prob(&[1.05], &v.particles[m * 2..m * 2 + 2]))
            .collect();
        assert_eq!(v.log_weights.to_vec(), expected);
        assert!(lw1.iter().all(|&x| x != 0.0));
    }

    #[test]
    fn tiny_likelihoods_do_not_underflow() {
        // Every particle far from the observation: log g ≈ −5e5, exp underflows to 0 in
        // the linear domain, but the log-domain filter keeps valid weights.
        let task = Task::from_name("linear-2d").unwrap();
        let mut rng = stream(6, &[]);
        let mut b = Beliefs::new(1, 32, 2);
        let mut v = b.get_mut(0);
        v.init_prior(&task, &mut rng);
        let z = [1000.0];
        let inc = v.reweight(&task, &z).unwrap();
        assert!(inc < -1e8 && inc.is_finite());
        let w = v.as_ref().weights_vec();
        assert!(w.iter().all(|x| x.is_finite()));
        assert!((w.iter().sum::<f64>() - 1.0).abs() < 1e-12);
        // The particle closest to the observation carries the weight.
        let best = (0..32)
            .max_by(|&i, &j| v.particles[i * 2].total_cmp(&v.particles[j * 2]))
            .unwrap();
        assert!(w[best] > 0.5);
    }

    #[test]
    fn nan_observation_is_a_clear_error() {
        let task = Task::from_name("pendulum").unwrap();
        let mut rng = stream(7, &[]);
        let mut b = Beliefs::new(1, 8, 2);
        let mut v = b.get_mut(0);
        v.init_prior(&task, &mut rng);
        let err = v.reweight(&task, &[f64::NAN, 0.0]).unwrap_err();
        let msg = err.to_string();
        assert!(
            msg.contains("degenerate belief") && msg.contains("8 particles"),
            "{msg}"
        );
    }

    #[test]
    fn step_all_is_thread_count_independent() {
        let task = Task::from_name("light-dark-2d").unwrap();
        let run = |threads: usize| {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap();
            pool.install(|| {
                let n = 64;
                let mut beliefs = Beliefs::new(n, 32, 4);
                let mut rngs: Vec<Rng> = (0..n as u64).map(|i| stream(11, &[i])).collect();
                for (mut b, rng) in beliefs.iter_mut().zip(rngs.iter_mut()) {
                    b.init(&task, &[2.0, 2.0], rng).unwrap();
                }
                let actions = vec![0.3; n * 2];
                let obs = vec![2.1; n * 2];
                let mut incs = Vec::new();
                for _ in 0..5 {
                    incs.extend(
                        beliefs
                            .step_all(&task, &actions, &obs, Resampler::Systematic, &mut rngs)
                            .unwrap(),
                    );
                }
                (beliefs, incs)
            })
        };
        assert_eq!(run(1), run(2));
    }
}
