//! Trajectory extraction from one nested SMC run (P3O.md §7): genealogy tracing,
//! MCMC backward sampling (one independent-proposal Metropolis–Hastings step per slot
//! from the genealogical parent, optionally with delayed acceptance) and full FFBS.
//!
//! The backward score of candidate `c` at slot `t`, for a path whose slot-`t+1`
//! particle is `j` and whose future `Ã[t+1..T]`, `Z̃[t+1..T]` is already chosen, is
//!
//! ```text
//! L(c) = SEQ_LOGP(c, t)                                    (policy factor, §7.2)
//!      + TRANS_MARG(B_{t+1}[j], B_t[c], Ã[t+1])            (eq. 14, §7.3)
//!      − η·λ·‖Ã[t+1] − A_t[c]‖²                            (slew part of log G_{t+1})
//! ```
//!
//! and the slot-`t` backward target is `∝ W_t(c)·exp(L(c))` (the expected-reward part
//! of the potential is the same for every candidate and cancels). MCMC proposes from
//! `W_t`, so its MH ratio is `exp(L(prop) − L(anc))`. With delayed acceptance the
//! proposal is first accepted with probability `min(1, exp(ΔL_cheap))` on the cheap
//! factor (eq. 14 + slew), and only then with `min(1, exp(ΔSEQ_LOGP))` on the policy
//! factor: the product of two MH ratios of a factorised target is again reversible
//! with respect to that target, and the policy replays are only run for proposals
//! that passed the first stage. Being reversible for the same target does not make one
//! step from the genealogical parent (a start that is not a draw from the target) give
//! paths of the same law as one plain MH step: the two-stage step accepts less often
//! (see [`ExtractConfig::delayed_acceptance`]).
//!
//! `SEQ_LOGP` is batched: at each slot, all chains and both candidates form the rows of
//! `T − t` policy calls (one call per replayed slot, not one per chain). For belief
//! policies only the next action depends on the candidate, so `SEQ_LOGP` is the single
//! term `log π(Ã[t+1] | B_t[c])`, scored on the stored (weighted) belief; during the
//! forward pass the action was drawn from its adaptively resampled copy, which differs
//! only when that belief was resampled (the reference extracts belief-policy paths by
//! tracing, where this does not arise).
//!
//! In delayed-acceptance mode the proposal's eq. (14) sum stops early, exactly, as soon
//! as it cannot pass the first stage (see `transition_marginal_bounded`).

use super::config::{ExtractConfig, Extraction, SmcConfig, TransMargWeights};
use super::engine::{Keys, tag};
use super::error::SmcError;
use super::nested::{NestedRun, squared_distance};
use crate::head;
use crate::policy::{InputKind, SmcPolicy};
use envs::pomdp::{HALF_LN_2PI, MAX_DIM};
use envs::resample::{categorical, log_sum_exp, normalise};
use envs::{Belief, Beliefs, Pomdp, Resampler, Rng};
use rand::RngExt;
use rayon::prelude::*;

/// Policy rows per batched replay call (bounds the memory of FFBS with many rows).
const MAX_ROWS: usize = 16_384;

/// Stream keys of extraction: `[slot or CHAIN, …]` under the `EXTRACT` stage.
const CHAIN: u64 = 0x43_48_41_49_4e; // "CHAIN"
const FINAL: u64 = 0x46_49_4e_41_4c; // "FINAL"

/// Outer-particle index paths, slot-major: `indices[k·count + s]` is the particle at
/// slot `k` of path `s`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct IndexPaths {
    /// `T + 1`.
    pub slots: usize,
    /// Number of paths `S`.
    pub count: usize,
    /// `(T+1) × S` particle indices.
    pub indices: Vec<usize>,
}

impl IndexPaths {
    /// `slots × count` zeros.
    pub fn zeros(slots: usize, count: usize) -> Self {
        Self {
            slots,
            count,
            indices: vec![0; slots * count],
        }
    }
    /// Particle at slot `k` of path `s`.
    #[inline]
    pub fn get(&self, k: usize, s: usize) -> usize {
        self.indices[k * self.count + s]
    }
    /// The particles of all paths at slot `k`.
    #[inline]
    pub fn slot(&self, k: usize) -> &[usize] {
        &self.indices[k * self.count..(k + 1) * self.count]
    }
    fn slot_mut(&mut self, k: usize) -> &mut [usize] {
        &mut self.indices[k * self.count..(k + 1) * self.count]
    }
}

/// Genealogy tracing (§7.1) of the final particles `finals`: slot `T` holds `finals`,
/// slot `k` the parents `ancestors[k+1]` of slot `k+1`.
pub fn trace(ancestors: &[Vec<usize>], finals: &[usize]) -> IndexPaths {
    let slots = ancestors.len();
    let mut out = IndexPaths::zeros(slots, finals.len());
    out.slot_mut(slots - 1).copy_from_slice(finals);
    for k in (0..slots - 1).rev() {
        for s in 0..finals.len() {
            let child = out.get(k + 1, s);
            out.indices[k * finals.len() + s] = ancestors[k + 1][child];
        }
    }
    out
}

/// Acceptance statistics of MCMC backward sampling, per slot `t = 0..T−1`.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct BackwardStats {
    /// Chains whose proposal differed from the genealogical parent.
    pub proposals: Vec<usize>,
    /// Of those, the ones accepted by the cheap first stage (equal to `proposals`
    /// without delayed acceptance).
    pub stage1_accepted: Vec<usize>,
    /// Moves finally accepted.
    pub accepted: Vec<usize>,
    /// Policy rows replayed by `SEQ_LOGP` (chains × candidates, summed over slots).
    pub policy_rows: usize,
    /// Number of chains.
    pub chains: usize,
}

impl BackwardStats {
    fn new(horizon: usize, chains: usize) -> Self {
        Self {
            proposals: vec![0; horizon],
            stage1_accepted: vec![0; horizon],
            accepted: vec![0; horizon],
            policy_rows: 0,
            chains,
        }
    }
    /// Fraction of non-trivial proposals accepted by the first stage.
    pub fn stage1_rate(&self) -> f64 {
        ratio(
            self.stage1_accepted.iter().sum(),
            self.proposals.iter().sum(),
        )
    }
    /// Fraction of first-stage survivors accepted by the second stage.
    pub fn stage2_rate(&self) -> f64 {
        ratio(
            self.accepted.iter().sum(),
            self.stage1_accepted.iter().sum(),
        )
    }
    /// Fraction of all chain steps that moved away from the genealogical parent.
    pub fn move_rate(&self) -> f64 {
        ratio(
            self.accepted.iter().sum(),
            self.chains * self.proposals.len(),
        )
    }
}

fn ratio(a: usize, b: usize) -> f64 {
    if b == 0 { 0.0 } else { a as f64 / b as f64 }
}

/// Eq. (14): `Σ_{m'} LSE_k[log f(s_next^{m'} | s_cur^k, a) + ω_k]` with `ω = log W`
/// (normalised) or `ω = lw` (the reference's stored log-weights).
pub fn transition_marginal_log_prob<P: Pomdp + ?Sized>(
    pomdp: &P,
    next: Belief<'_>,
    cur: Belief<'_>,
    a: &[f64],
    weights: TransMargWeights,
) -> f64 {
    transition_marginal_bounded(pomdp, next, cur, a, weights, f64::NEG_INFINITY)
        .unwrap_or(f64::NEG_INFINITY)
}

/// Eq. (14), stopping early with `None` once the result is certain to be below `floor`.
///
/// Each of the `M` summands is at most `U = LSE_k(ω_k − Σ log σ_k − d/2·log 2π)` (the
/// Gaussian density is largest at its mean), so after `i` summands the total is at most
/// `partial + (M − i)·U`. MH steps use this to reject hopeless proposals exactly,
/// usually after a few summands.
pub(crate) fn transition_marginal_bounded<P: Pomdp + ?Sized>(
    pomdp: &P,
    next: Belief<'_>,
    cur: Belief<'_>,
    a: &[f64],
    weights: TransMargWeights,
    floor: f64,
) -> Option<f64> {
    let d = cur.dim;
    let m = cur.len();
    // Precompute per current particle: the transition mean, 1/σ and the constant
    // ω_k − Σ log σ − d/2·log 2π, so each of the M² terms is a d-dim quadratic form.
    let shift = match weights {
        TransMargWeights::Normalised => cur.log_normaliser(),
        TransMargWeights::Reference => 0.0,
    };
    let mut means = vec![0.0; m * d];
    let mut inv_std = vec![0.0; m * d];
    let mut consts = vec![0.0; m];
    let mut std = [0.0; MAX_DIM];
    for k in 0..m {
        let s = cur.particle(k);
        pomdp.trans_mean(s, a, &mut means[k * d..(k + 1) * d]);
        pomdp.trans_std(s, a, &mut std[..d]);
        let mut c = cur.log_weights[k] - shift - d as f64 * HALF_LN_2PI;
        for i in 0..d {
            inv_std[k * d + i] = 1.0 / std[i];
            c -= std[i].ln();
        }
        consts[k] = c;
    }
    let bound = if floor > f64::NEG_INFINITY {
        log_sum_exp(&consts)
    } else {
        f64::INFINITY
    };
    let mut terms = vec![0.0; m];
    let mut total = 0.0;
    let count = next.len();
    for mp in 0..count {
        let x = next.particle(mp);
        let mut max = f64::NEG_INFINITY;
        for k in 0..m {
            let mut q = 0.0;
            for i in 0..d {
                let r = (x[i] - means[k * d + i]) * inv_std[k * d + i];
                q += r * r;
            }
            let v = consts[k] - 0.5 * q;
            terms[k] = v;
            max = max.max(v);
        }
        total += if max.is_finite() {
            max + terms.iter().map(|&v| (v - max).exp()).sum::<f64>().ln()
        } else {
            log_sum_exp(&terms)
        };
        if total + (count - mp - 1) as f64 * bound < floor {
            return None;
        }
    }
    Some(total)
}

/// Scores backward candidates of one run.
struct Scorer<'a, P: Pomdp, Pi: SmcPolicy> {
    pomdp: &'a P,
    policy: &'a Pi,
    run: &'a NestedRun,
    eta: f64,
    lambda: f64,
    weights: TransMargWeights,
    rho: Vec<f64>,
}

impl<P: Pomdp, Pi: SmcPolicy> Scorer<'_, P, Pi> {
    /// Eq. (14) plus the slew part of `log G_{t+1}` for candidate `c` at slot `t`
    /// below the particle `j` of slot `t+1`.
    fn cheap(&self, t: usize, j: usize, c: usize) -> f64 {
        let run = &self.run.run;
        let a = self.run.action(t + 1, j);
        let tm = transition_marginal_log_prob(
            self.pomdp,
            run.states[t + 1].beliefs.get(j),
            run.states[t].beliefs.get(c),
            a,
            self.weights,
        );
        tm - self.eta * self.lambda * squared_distance(a, self.run.action(t, c))
    }

    /// [`Self::cheap`], or `None` as soon as it is certain to be below `floor`.
    fn cheap_bounded(&self, t: usize, j: usize, c: usize, floor: f64) -> Option<f64> {
        let run = &self.run.run;
        let a = self.run.action(t + 1, j);
        let slew = self.eta * self.lambda * squared_distance(a, self.run.action(t, c));
        transition_marginal_bounded(
            self.pomdp,
            run.states[t + 1].beliefs.get(j),
            run.states[t].beliefs.get(c),
            a,
            self.weights,
            floor + slew,
        )
        .map(|tm| tm - slew)
    }

    /// `SEQ_LOGP(c, t)` for rows `(candidate, path)`, where `paths` holds the chosen
    /// future (slots `> t`) of each path.
    fn seq_logp(&self, t: usize, rows: &[(usize, usize)], paths: &IndexPaths) -> Vec<f64> {
        let mut out = Vec::with_capacity(rows.len());
        for chunk in rows.chunks(MAX_ROWS) {
            out.extend(self.seq_logp_chunk(t, chunk, paths));
        }
        out
    }

    fn seq_logp_chunk(&self, t: usize, rows: &[(usize, usize)], paths: &IndexPaths) -> Vec<f64> {
        let r = rows.len();
        let run = self.run;
        let (da, dz, cd) = (run.action_dim, run.obs_dim, run.carry_dim);
        let squashed = self.policy.squashed();
        let horizon = run.horizon();
        // The inputs at slot t: each candidate's observation and the action that led to it.
        let mut obs = Vec::with_capacity(r * dz);
        let mut prev = Vec::with_capacity(r * da);
        for &(c, _) in rows {
            obs.extend_from_slice(run.observation(t, c));
            prev.extend_from_slice(run.action(t, c));
        }
        let mut means = vec![0.0; r * da];
        let mut total = vec![0.0; r];
        let add_log_probs = |k: usize, means: &[f64], total: &mut [f64]| {
            total
                .par_iter_mut()
                .zip(means.par_chunks(da))
                .zip(rows.par_iter())
                .for_each(|((l, mu), &(_, s))| {
                    let a = run.action(k, paths.get(k, s));
                    *l += head::log_prob(a, mu, &self.rho, squashed);
                });
        };
        match self.policy.input_kind() {
            InputKind::Belief => {
                let cands: Vec<usize> = rows.iter().map(|&(c, _)| c).collect();
                let beliefs = run.run.states[t].beliefs.gather(&cands);
                self.policy
                    .forward(r, &[], &obs, &prev, Some(&beliefs), &mut [], &mut means);
                add_log_probs(t + 1, &means, &mut total);
            }
            InputKind::Recurrent => {
                let mut carries = Vec::with_capacity(r * cd);
                for &(c, _) in rows {
                    carries.extend_from_slice(run.carry(t, c));
                }
                let mut next = vec![0.0f32; r * cd];
                for k in t + 1..=horizon {
                    self.policy
                        .forward(r, &carries, &obs, &prev, None, &mut next, &mut means);
                    add_log_probs(k, &means, &mut total);
                    if k < horizon {
                        std::mem::swap(&mut carries, &mut next);
                        obs.clear();
                        prev.clear();
                        for &(_, s) in rows {
                            let at = paths.get(k, s);
                            obs.extend_from_slice(run.observation(k, at));
                            prev.extend_from_slice(run.action(k, at));
                        }
                    }
                }
            }
        }
        total
    }
}

/// How an MCMC chain picks its starting candidate at slot `t` (the genealogical parent
/// in the algorithm; tests start from an exact draw to check invariance).
pub(crate) type StartFn<'a> = dyn Fn(usize, usize, &IndexPaths, &mut Rng) -> usize + Sync + 'a;

fn check_nan(t: usize, c: usize, s: usize, v: f64) -> Result<f64, SmcError> {
    if v.is_nan() {
        Err(SmcError::NanScore {
            slot: t,
            candidate: c,
            trajectory: s,
        })
    } else {
        Ok(v)
    }
}

/// MCMC backward sampling of `count` paths; `start` overrides the genealogical parent.
#[allow(clippy::too_many_arguments)]
pub(crate) fn mcmc_backward<P: Pomdp, Pi: SmcPolicy>(
    pomdp: &P,
    policy: &Pi,
    run: &NestedRun,
    smc: &SmcConfig,
    weights: TransMargWeights,
    delayed: bool,
    count: usize,
    keys: &Keys,
    start: Option<&StartFn<'_>>,
) -> Result<(IndexPaths, BackwardStats), SmcError> {
    let scorer = Scorer {
        pomdp,
        policy,
        run,
        eta: smc.tempering,
        lambda: smc.slew_rate_penalty,
        weights,
        rho: policy.log_std(),
    };
    let horizon = run.horizon();
    let mut paths = IndexPaths::zeros(horizon + 1, count);
    let mut stats = BackwardStats::new(horizon, count);
    let mut rngs: Vec<Rng> = (0..count as u64)
        .map(|s| keys.stream(&[CHAIN, s]))
        .collect();
    let w_final = run.run.weights(horizon);
    for (s, rng) in rngs.iter_mut().enumerate() {
        paths.indices[horizon * count + s] = categorical(&w_final, rng);
    }
    for t in (0..horizon).rev() {
        let w = run.run.weights(t);
        let parents = &run.run.ancestors[t + 1];
        let next = paths.slot(t + 1).to_vec();
        // Draw (start, proposal, u1, u2) per chain from its own stream.
        let draws: Vec<(usize, usize, f64, f64)> = rngs
            .par_iter_mut()
            .enumerate()
            .map(|(s, rng)| {
                let anc = match start {
                    Some(f) => f(s, t, &paths, rng),
                    None => parents[next[s]],
                };
                let prop = categorical(&w, rng);
                let u1: f64 = rng.random();
                let u2: f64 = rng.random();
                (anc, prop, u1, u2)
            })
            .collect();
        let mut chosen: Vec<usize> = draws.iter().map(|d| d.0).collect();
        let active: Vec<usize> = (0..count).filter(|&s| draws[s].0 != draws[s].1).collect();
        stats.proposals[t] = active.len();
        // The cheap factor for both candidates of every active chain.
        // With delayed acceptance the first stage accepts iff
        // L_cheap(prop) > L_cheap(anc) + ln u1, so the proposal's eq. (14) sum can stop
        // as soon as it cannot reach that floor (`-inf` marks such a rejection).
        // Chains below the same slot-(t+1) particle share their parent, so the parent's
        // cheap factor is computed once per distinct (child, parent) pair.
        let mut pairs: Vec<(usize, usize)> =
            active.iter().map(|&s| (next[s], draws[s].0)).collect();
        pairs.sort_unstable();
        pairs.dedup();
        let parent_scores: Vec<f64> = pairs
            .par_iter()
            .map(|&(j, anc)| scorer.cheap(t, j, anc))
            .collect();
        let cheap: Vec<(f64, f64)> = active
            .par_iter()
            .map(|&s| {
                let (anc, prop, u1, _) = draws[s];
                let key = (next[s], anc);
                let la = match pairs.binary_search(&key) {
                    Ok(i) => parent_scores[i],
                    Err(_) => scorer.cheap(t, next[s], anc),
                };
                let la = check_nan(t, anc, s, la)?;
                let lp = if delayed {
                    scorer
                        .cheap_bounded(t, next[s], prop, la + u1.ln())
                        .unwrap_or(f64::NEG_INFINITY)
                } else {
                    scorer.cheap(t, next[s], prop)
                };
                Ok((la, check_nan(t, prop, s, lp)?))
            })
            .collect::<Result<_, SmcError>>()?;
        // Chains that go on to the policy factor.
        let survivors: Vec<usize> = if delayed {
            active
                .iter()
                .zip(&cheap)
                .filter(|&(&s, &(la, lp))| draws[s].2.ln() < lp - la)
                .map(|(&s, _)| s)
                .collect()
        } else {
            active.clone()
        };
        stats.stage1_accepted[t] = survivors.len();
        let rows: Vec<(usize, usize)> = survivors
            .iter()
            .flat_map(|&s| [(draws[s].0, s), (draws[s].1, s)])
            .collect();
        stats.policy_rows += rows.len();
        let policy_scores = scorer.seq_logp(t, &rows, &paths);
        let mut cheap_of = vec![(0.0, 0.0); count];
        for (&s, &c) in active.iter().zip(&cheap) {
            cheap_of[s] = c;
        }
        let mut accepted = 0;
        for (i, &s) in survivors.iter().enumerate() {
            let (anc, prop, u1, u2) = draws[s];
            let la = check_nan(t, anc, s, policy_scores[2 * i])?;
            let lp = check_nan(t, prop, s, policy_scores[2 * i + 1])?;
            let accept = if delayed {
                u2.ln() < lp - la
            } else {
                let (ca, cp) = cheap_of[s];
                u1.ln() < (lp + cp) - (la + ca)
            };
            if accept {
                chosen[s] = prop;
                accepted += 1;
            }
        }
        stats.accepted[t] = accepted;
        paths.slot_mut(t).copy_from_slice(&chosen);
    }
    Ok((paths, stats))
}

/// Full backward sampling (FFBS, §7.5) of `count` paths: at each slot every one of the
/// `N` candidates is scored and `j ~ softmax(L + lw_t)`.
#[allow(clippy::too_many_arguments)]
pub(crate) fn ffbs<P: Pomdp, Pi: SmcPolicy>(
    pomdp: &P,
    policy: &Pi,
    run: &NestedRun,
    smc: &SmcConfig,
    weights: TransMargWeights,
    count: usize,
    keys: &Keys,
) -> Result<IndexPaths, SmcError> {
    let scorer = Scorer {
        pomdp,
        policy,
        run,
        eta: smc.tempering,
        lambda: smc.slew_rate_penalty,
        weights,
        rho: policy.log_std(),
    };
    let horizon = run.horizon();
    let n = run.num_particles();
    let mut paths = IndexPaths::zeros(horizon + 1, count);
    let mut rngs: Vec<Rng> = (0..count as u64)
        .map(|s| keys.stream(&[CHAIN, s]))
        .collect();
    let w_final = run.run.weights(horizon);
    for (s, rng) in rngs.iter_mut().enumerate() {
        paths.indices[horizon * count + s] = categorical(&w_final, rng);
    }
    for t in (0..horizon).rev() {
        let lw = &run.run.log_weights[t];
        let next = paths.slot(t + 1).to_vec();
        let rows: Vec<(usize, usize)> = (0..count)
            .flat_map(|s| (0..n).map(move |c| (c, s)))
            .collect();
        let cheap: Vec<f64> = rows
            .par_iter()
            .map(|&(c, s)| check_nan(t, c, s, scorer.cheap(t, next[s], c)))
            .collect::<Result<_, SmcError>>()?;
        let pol = scorer.seq_logp(t, &rows, &paths);
        let chosen: Vec<usize> = rngs
            .par_iter_mut()
            .enumerate()
            .map(|(s, rng)| {
                let mut scores = vec![0.0; n];
                for c in 0..n {
                    let v = check_nan(t, c, s, pol[s * n + c])?;
                    scores[c] = cheap[s * n + c] + v + lw[c];
                }
                let mut w = vec![0.0; n];
                let lse = normalise(&scores, &mut w);
                if !lse.is_finite() {
                    return Err(SmcError::NanScore {
                        slot: t,
                        candidate: 0,
                        trajectory: s,
                    });
                }
                Ok(categorical(&w, rng))
            })
            .collect::<Result<_, SmcError>>()?;
        paths.slot_mut(t).copy_from_slice(&chosen);
    }
    Ok(paths)
}

/// Extracted trajectories, slot-major and ready for training.
#[derive(Debug, Clone)]
pub struct Paths {
    /// Which outer particle each path visits at each slot.
    pub indices: IndexPaths,
    /// `(T+1) × S × d_a`: slot `k` holds the action that led into slot `k` (slot 0:
    /// zeros).
    pub actions: Vec<f64>,
    /// `(T+1) × S × d_z`.
    pub observations: Vec<f64>,
    /// For belief policies, the beliefs along each path: one [`Beliefs`] of `S` beliefs
    /// per slot (`None` for recurrent policies).
    pub beliefs: Option<Vec<Beliefs>>,
    /// Acceptance statistics (MCMC backward sampling only).
    pub stats: Option<BackwardStats>,
}

/// Per-step training pairs of belief policies (§9.2): `beliefs` holds `T·S` beliefs,
/// row `k·S + s` being the fresh adaptive (systematic) resample of the belief at slot
/// `k` of path `s`, and `actions` the action of slot `k+1` of that path.
#[derive(Debug, Clone)]
pub struct BeliefPairs {
    /// `T·S` beliefs.
    pub beliefs: Beliefs,
    /// `T·S × d_a` actions.
    pub actions: Vec<f64>,
}

impl Paths {
    /// Gather actions, observations and (if `with_beliefs`) beliefs along `indices`.
    pub fn from_indices(run: &NestedRun, indices: IndexPaths, with_beliefs: bool) -> Self {
        let (da, dz) = (run.action_dim, run.obs_dim);
        let mut actions = Vec::with_capacity(indices.slots * indices.count * da);
        let mut observations = Vec::with_capacity(indices.slots * indices.count * dz);
        for k in 0..indices.slots {
            for &j in indices.slot(k) {
                actions.extend_from_slice(run.action(k, j));
                observations.extend_from_slice(run.observation(k, j));
            }
        }
        let beliefs = with_beliefs.then(|| {
            (0..indices.slots)
                .map(|k| run.run.states[k].beliefs.gather(indices.slot(k)))
                .collect()
        });
        Self {
            indices,
            actions,
            observations,
            beliefs,
            stats: None,
        }
    }

    /// Number of paths `S`.
    pub fn count(&self) -> usize {
        self.indices.count
    }

    /// Number of distinct paths (distinct sequences of outer-particle indices): how many
    /// different trajectories the training data holds, since multinomial final draws
    /// (and backward chains that stay at the parent) repeat paths.
    pub fn distinct(&self) -> usize {
        let (slots, count) = (self.indices.slots, self.indices.count);
        let set: std::collections::HashSet<Vec<usize>> = (0..count)
            .map(|s| (0..slots).map(|k| self.indices.get(k, s)).collect())
            .collect();
        set.len()
    }

    /// The stored carries along the paths, `(T+1) × S × carry_dim`. Along traced paths
    /// they equal the carries of re-running the encoder on the path's observations;
    /// along stitched (backward-sampled) paths they do not, and training must recompute
    /// them (§9.1).
    pub fn carries(&self, run: &NestedRun) -> Vec<f32> {
        let mut out = Vec::with_capacity(self.indices.indices.len() * run.carry_dim);
        for k in 0..self.indices.slots {
            for &j in self.indices.slot(k) {
                out.extend_from_slice(run.carry(k, j));
            }
        }
        out
    }

    /// The training pairs of belief policies (§9.2), with streams
    /// `stream(seed, [PREPARE, iteration, k, s])`. `None` if the paths carry no beliefs.
    pub fn belief_pairs(&self, seed: u64, iteration: u64) -> Option<BeliefPairs> {
        let beliefs = self.beliefs.as_ref()?;
        let keys = Keys {
            seed,
            stage: tag::PREPARE,
            iteration,
        };
        let slots = self.indices.slots;
        let s_count = self.indices.count;
        let da = self.actions.len() / (slots * s_count).max(1);
        let first = beliefs.first()?;
        let mut out = Beliefs::new(
            (slots - 1) * s_count,
            first.particles_per_belief(),
            first.dim(),
        );
        out.par_iter_mut().enumerate().for_each(|(row, mut b)| {
            let (k, s) = (row / s_count, row % s_count);
            b.copy_from(beliefs[k].get(s));
            let mut rng = keys.stream(&[k as u64, s as u64]);
            b.resample_if_needed(Resampler::Systematic, &mut rng);
        });
        let actions = self.actions[s_count * da..].to_vec();
        Some(BeliefPairs {
            beliefs: out,
            actions,
        })
    }
}

/// Extract trajectories from `run` as `config` says, with streams
/// `stream(seed, [EXTRACT, iteration, …])`. Beliefs along the paths are included for
/// belief policies.
pub fn extract<P: Pomdp, Pi: SmcPolicy>(
    pomdp: &P,
    policy: &Pi,
    run: &NestedRun,
    smc: &SmcConfig,
    config: &ExtractConfig,
    seed: u64,
    iteration: u64,
) -> Result<Paths, SmcError> {
    let keys = Keys {
        seed,
        stage: tag::EXTRACT,
        iteration,
    };
    super::nested::check_policy_dims(pomdp, policy)?;
    let n = run.num_particles();
    let with_beliefs = policy.input_kind() == InputKind::Belief;
    let count = config.method.num_paths(n);
    if count == 0 {
        return Err(SmcError::InvalidConfig(
            "extraction would produce no paths (mult too small)".into(),
        ));
    }
    match config.method {
        Extraction::Tracing { resample } => {
            let horizon = run.horizon();
            let finals: Vec<usize> = if resample {
                let w = run.run.weights(horizon);
                let mut idx = vec![0; n];
                let mut rng = keys.stream(&[FINAL]);
                smc.history_resampler.resample(&w, &mut rng, &mut idx);
                idx
            } else {
                (0..n).collect()
            };
            let idx = trace(&run.run.ancestors, &finals);
            Ok(Paths::from_indices(run, idx, with_beliefs))
        }
        Extraction::Mcmc { .. } => {
            let (idx, stats) = mcmc_backward(
                pomdp,
                policy,
                run,
                smc,
                config.trans_marg_weights,
                config.delayed_acceptance,
                count,
                &keys,
                None,
            )?;
            let mut p = Paths::from_indices(run, idx, with_beliefs);
            p.stats = Some(stats);
            Ok(p)
        }
        Extraction::Ffbs { .. } => {
            let idx = ffbs(
                pomdp,
                policy,
                run,
                smc,
                config.trans_marg_weights,
                count,
                &keys,
            )?;
            Ok(Paths::from_indices(run, idx, with_beliefs))
        }
    }
}
