//! DualSMC as the reference builds it (BASELINES.md §6): a SAC policy on belief
//! particles plus their mean, a single-head state critic, and an SMC planner that
//! chooses the behaviour actions.
//!
//! * policy `DECODER(Dense_32([φ(X[0]); …; φ(X[M−1]); φ(x̄)]))`, no weights;
//! * critic: **one** head on `[φ(s), a, t/T]`, `s ~ b`;
//! * losses (§6.2) with independent draws `s ~ b_t`, `s' ~ b_{t+1}` and a fresh `s ~ b_t`
//!   for the actor;
//! * behaviour actions from [`plan`] (§6.3), evaluation `tanh(m(X_t))` without the
//!   planner.
//!
//! Fixed by default (each reproducible through [`crate::Quirks`]): the planner starts
//! from normalised weights `W⁰ = 1/P`, so it really plans (Q2: the reference's `W⁰ = 1`
//! collapses it to the first policy sample); the policy sees the same adaptively
//! resampled particles in the losses and evaluation as in the planner (Q3); the encoder
//! is sized from `M`, so any `P` works (Q4); planner times `τ ≥ T` count as done (Q10).

use crate::belief_actor::{BeliefActor, BeliefEval, BeliefFeatures, FrozenBeliefActor};
use crate::collect::Actor;
use crate::config::{DsmcConfig, SacConfig};
use crate::error::BaselineError;
use crate::features::{dsmc_features, resample_stored, sampled_state_features, time_column};
use crate::fused::{
    FusedActor, Gradients, ShardRows, actor_part, critic_part, fused_update, row_slice,
};
use crate::replay::{Batch, Episode, Layout, TransitionBuffer};
use crate::sac::{
    ActorLoss, Critic, CriticLoss, FrozenCritic, SacCore, StepStats, Transitions, normals, rows,
    shard_rows, soft_policy_loss, soft_q_loss, tensor2,
};
use crate::train::Method;
use burn::prelude::*;
use envs::pomdp::MAX_DIM;
use envs::resample::{normalise, systematic_with};
use envs::{Belief, Beliefs, Pomdp, Resampler, Rng, stream};
use p3o::nets::init::NETS;
use rand::RngExt;

/// Stream tag of DualSMC's network initialisation.
pub const DSMC: u64 = 0x44_53_4d_43; // "DSMC"

/// The networks the planner queries.
pub trait PlannerNets: Sync {
    /// One reparameterised policy sample per cloud: `clouds` is `n × M × d_s` (unweighted
    /// particle sets); returns actions `n × d_a` and their log-densities `n`.
    fn sample(&self, clouds: &[f64], n: usize, rng: &mut Rng) -> (Vec<f64>, Vec<f64>);
    /// `Q(s, a, τ)` of the online critic (or the target if `target`) for `n` states
    /// (`n × d_s`), actions (`n × d_a`) and normalised times `τ/T` (`n`).
    fn q(&self, states: &[f64], actions: &[f64], times: &[f64], target: bool) -> Vec<f64>;
}

/// Settings of one planner call.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlannerConfig {
    /// Planner particles `P`.
    pub particles: usize,
    /// Depth `K`.
    pub steps: usize,
    /// Discount `γ`.
    pub gamma: f64,
    /// Entropy weight `α`.
    pub alpha: f64,
    /// Q2 quirk: start from unnormalised weights `W⁰ = 1` (collapses to `A⁰_0`).
    pub unnormalised_init: bool,
    /// Q10 quirk: only `τ == T` is done (plans past the horizon from `t = T`).
    pub past_horizon: bool,
    /// With `unnormalised_init`, skip the simulations whose outcome is known (the
    /// collapsed planner always returns `A⁰_0`, drawn before any simulation): the same
    /// action for the same stream, at the cost of one policy call (§6.4).
    pub skip_collapsed: bool,
}

/// What [`plan`] returns.
#[derive(Debug, Clone, PartialEq)]
pub struct PlanOutcome {
    /// The executed action (`d_a`).
    pub action: Vec<f64>,
    /// The depth-0 policy samples `A⁰` (`P × d_a`).
    pub first_samples: Vec<f64>,
    /// Index `i` of the returned depth-0 sample.
    pub chosen: usize,
}

/// The SMC planner of §6.3 from belief `b_t` at time `t`.
pub fn plan<P: Pomdp + ?Sized, N: PlannerNets + ?Sized>(
    task: &P,
    belief: Belief<'_>,
    t: usize,
    nets: &N,
    cfg: &PlannerConfig,
    rng: &mut Rng,
) -> Result<PlanOutcome, BaselineError> {
    let (ds, da, horizon) = (task.state_dim(), task.action_dim(), task.horizon());
    let (np, m) = (cfg.particles.max(1), belief.len());
    let cloud_len = m * ds;
    // Depth 0: the adaptively resampled belief, copied into P clouds.
    let mut tilde = Beliefs::new(1, m, ds);
    tilde.get_mut(0).copy_from(belief);
    tilde
        .get_mut(0)
        .resample_if_needed(Resampler::Systematic, rng);
    let mut clouds: Vec<f64> = (0..np)
        .flat_map(|_| tilde.get(0).particles.iter().copied())
        .collect();
    let (mut actions, _) = nets.sample(&clouds, np, rng);
    let first_samples = actions.clone();
    if cfg.unnormalised_init && cfg.skip_collapsed {
        return Ok(PlanOutcome {
            action: first_samples[..da].to_vec(),
            first_samples,
            chosen: 0,
        });
    }
    let mut tau = vec![t; np];
    let mut done = vec![false; np];
    let mut weights = if cfg.unnormalised_init {
        vec![1.0; np]
    } else {
        vec![1.0 / np as f64; np]
    };
    let mut ancestors: Vec<Vec<usize>> = Vec::with_capacity(cfg.steps);
    let mut parents = vec![0usize; np];
    let mut next = [0.0; MAX_DIM];
    for depth in 0..cfg.steps {
        if done.iter().any(|&d| d) {
            ancestors.push((0..np).collect());
            continue;
        }
        systematic_with(&weights, rng, &mut parents);
        let bar_clouds: Vec<f64> = parents
            .iter()
            .flat_map(|&i| clouds[i * cloud_len..(i + 1) * cloud_len].iter().copied())
            .collect();
        let bar_actions: Vec<f64> = parents
            .iter()
            .flat_map(|&i| actions[i * da..(i + 1) * da].iter().copied())
            .collect();
        let bar_tau: Vec<usize> = parents.iter().map(|&i| tau[i]).collect();
        // Open-loop propagation and rewards.
        let mut rewards = vec![0.0; np * m];
        let mut new_clouds = vec![0.0; np * cloud_len];
        for i in 0..np {
            let a = &bar_actions[i * da..(i + 1) * da];
            for j in 0..m {
                let s = &bar_clouds[(i * m + j) * ds..(i * m + j + 1) * ds];
                rewards[i * m + j] = task.reward(s, a, bar_tau[i]);
                task.sample_trans(s, a, rng, &mut next[..ds]);
                new_clouds[(i * m + j) * ds..(i * m + j + 1) * ds].copy_from_slice(&next[..ds]);
            }
        }
        for i in 0..np {
            tau[i] = bar_tau[i] + 1;
            done[i] = if cfg.past_horizon {
                tau[i] == horizon
            } else {
                tau[i] >= horizon
            };
        }
        let (new_actions, new_log_probs) = nets.sample(&new_clouds, np, rng);
        // Advantages over every (planner particle, cloud particle) pair: the target
        // critic on the children, the online critic on the parents.
        let rep = |v: &[f64], w: usize| -> Vec<f64> {
            (0..np)
                .flat_map(|i| (0..m).flat_map(move |_| v[i * w..(i + 1) * w].iter().copied()))
                .collect()
        };
        let times_next: Vec<f64> = (0..np * m)
            .map(|r| tau[r / m] as f64 / horizon as f64)
            .collect();
        let next_rep = rep(&new_actions, da);
        let (q_next, q_bar) = critic_passes(
            nets,
            CriticRows {
                states: &new_clouds,
                actions: &next_rep,
                times: &times_next,
            },
            &parents,
            |i| {
                (
                    &bar_clouds[i * cloud_len..(i + 1) * cloud_len],
                    &bar_actions[i * da..(i + 1) * da],
                    bar_tau[i] as f64 / horizon as f64,
                )
            },
            m,
        );
        let mut log_w = vec![0.0; np];
        for i in 0..np {
            let not_done = if done[i] { 0.0 } else { 1.0 };
            let mut acc = 0.0;
            for j in 0..m {
                let r = i * m + j;
                acc += rewards[r]
                    + cfg.gamma * not_done * (q_next[r] - cfg.alpha * new_log_probs[i])
                    - q_bar[r];
            }
            log_w[i] = acc / m as f64;
        }
        // A NaN would make every weight NaN and systematic resampling would then pick
        // particle 0 throughout, silently: it is an error, naming where it arose.
        if let Some((particle, &value)) = log_w.iter().enumerate().find(|(_, v)| !v.is_finite()) {
            return Err(BaselineError::PlannerWeights {
                t,
                depth,
                particle,
                value,
            });
        }
        normalise(&log_w, &mut weights);
        clouds = new_clouds;
        actions = new_actions;
        ancestors.push(parents.clone());
    }
    // Trace the lineage back to depth 0.
    let mut lineage = vec![0usize; np];
    systematic_with(&weights, rng, &mut lineage);
    for anc in ancestors.iter().rev() {
        for j in lineage.iter_mut() {
            *j = anc[*j];
        }
    }
    let c = rng.random_range(0..np);
    let chosen = lineage[c];
    Ok(PlanOutcome {
        action: first_samples[chosen * da..(chosen + 1) * da].to_vec(),
        first_samples,
        chosen,
    })
}

/// Rows of critic inputs: states `n × d_s`, actions `n × d_a`, normalised times `n`.
#[derive(Clone, Copy)]
struct CriticRows<'a> {
    states: &'a [f64],
    actions: &'a [f64],
    times: &'a [f64],
}

impl CriticRows<'_> {
    fn len(&self) -> usize {
        self.times.len()
    }
    /// Rows `r0..r1`.
    fn slice(&self, r0: usize, r1: usize) -> Self {
        let (ds, da) = (
            self.states.len() / self.len().max(1),
            self.actions.len() / self.len().max(1),
        );
        CriticRows {
            states: &self.states[r0 * ds..r1 * ds],
            actions: &self.actions[r0 * da..r1 * da],
            times: &self.times[r0..r1],
        }
    }
}

/// The distinct entries of `parents` in order of first appearance, as indices `i` of
/// their first child, and for every child the position of its parent in that list.
fn distinct_parents(parents: &[usize]) -> (Vec<usize>, Vec<usize>) {
    let mut position = vec![usize::MAX; parents.len()];
    let (mut first_child, mut slot) = (Vec::new(), Vec::with_capacity(parents.len()));
    for (i, &p) in parents.iter().enumerate() {
        if position[p] == usize::MAX {
            position[p] = first_child.len();
            first_child.push(i);
        }
        slot.push(position[p]);
    }
    (first_child, slot)
}

/// One planner depth's two critic passes: the target critic on every child row, and the
/// online critic on the `M` rows of each *distinct* parent (its inputs — cloud, action,
/// time — depend only on the parent, and resampling duplicates parents). The work is split
/// evenly over two threads. Returns the target and the online values of every child row
/// (`P × M` each).
fn critic_passes<'a, N: PlannerNets + ?Sized>(
    nets: &N,
    children: CriticRows<'_>,
    parents: &[usize],
    parent_inputs: impl Fn(usize) -> (&'a [f64], &'a [f64], f64),
    m: usize,
) -> (Vec<f64>, Vec<f64>) {
    let (first_child, slot) = distinct_parents(parents);
    let mut states = Vec::new();
    let mut actions = Vec::new();
    let mut times = Vec::with_capacity(first_child.len() * m);
    for &i in &first_child {
        let (cloud, action, time) = parent_inputs(i);
        states.extend_from_slice(cloud);
        for _ in 0..m {
            actions.extend_from_slice(action);
            times.push(time);
        }
    }
    let online = CriticRows {
        states: &states,
        actions: &actions,
        times: &times,
    };
    // Thread one: the first half of all rows (target rows only); thread two: the rest.
    let (n_t, n_o) = (children.len(), online.len());
    let split = ((n_t + n_o) / 2).min(n_t);
    let q = |rows: CriticRows<'_>, target: bool| {
        if rows.len() == 0 {
            Vec::new()
        } else {
            nets.q(rows.states, rows.actions, rows.times, target)
        }
    };
    let (mut q_next, (rest, q_online)) = rayon::join(
        || q(children.slice(0, split), true),
        || (q(children.slice(split, n_t), true), q(online, false)),
    );
    q_next.extend(rest);
    let q_bar = slot
        .iter()
        .flat_map(|&u| q_online[u * m..(u + 1) * m].iter().copied())
        .collect();
    (q_next, q_bar)
}

/// DualSMC's networks as the planner sees them: f32 snapshots of the policy and the
/// critics (the planner's network calls are most of DualSMC's time).
pub struct DsmcNets<'a, P: Pomdp + ?Sized> {
    /// The task (feature map).
    pub task: &'a P,
    /// The policy (snapshot).
    pub actor: FrozenBeliefActor,
    /// The online critic (snapshot).
    pub critic: FrozenCritic,
    /// The target critic (snapshot).
    pub target: FrozenCritic,
    /// Belief particles per cloud `M`.
    pub m: usize,
}

impl<P: Pomdp + ?Sized> PlannerNets for DsmcNets<'_, P> {
    fn sample(&self, clouds: &[f64], n: usize, rng: &mut Rng) -> (Vec<f64>, Vec<f64>) {
        let x: Vec<f32> = clouds.iter().map(|&v| v as f32).collect();
        let f = dsmc_features(self.task, &x, self.m);
        let eps = normals(rng, n, self.task.action_dim());
        self.actor.sample(&f, n, &eps)
    }
    fn q(&self, states: &[f64], actions: &[f64], times: &[f64], target: bool) -> Vec<f64> {
        let n = times.len();
        let (ds, df, da) = (
            self.task.state_dim(),
            self.task.feature_dim(),
            self.task.action_dim(),
        );
        let mut feats = Vec::with_capacity(n * df);
        let mut f = [0.0; MAX_DIM];
        for s in states.chunks_exact(ds) {
            self.task.features(s, &mut f[..df]);
            feats.extend(f[..df].iter().map(|&v| v as f32));
        }
        debug_assert_eq!(actions.len(), n * da);
        let net = if target { &self.target } else { &self.critic };
        let actions: Vec<f32> = actions.iter().map(|&v| v as f32).collect();
        let times: Vec<f32> = times.iter().map(|&v| v as f32).collect();
        net.forward(&feats, &actions, &times)
            .into_iter()
            .map(f64::from)
            .collect()
    }
}

/// The collection actor of DualSMC: every action comes from the planner.
pub struct PlannerActor<'a, P: Pomdp + ?Sized> {
    /// The networks.
    pub nets: DsmcNets<'a, P>,
    /// Planner settings.
    pub config: PlannerConfig,
}

impl<P: Pomdp + ?Sized> Actor for PlannerActor<'_, P> {
    fn reset(&mut self) {}
    fn act(
        &mut self,
        t: usize,
        _obs: &[f64],
        belief: Belief<'_>,
        rng: &mut Rng,
        action: &mut [f64],
    ) -> Result<(), BaselineError> {
        let out = plan(self.nets.task, belief, t, &self.nets, &self.config, rng)?;
        action.copy_from_slice(&out.action);
        Ok(())
    }
}

/// A DualSMC learner on task `P`.
pub struct Dsmc<P: Pomdp> {
    task: P,
    config: DsmcConfig,
    /// The policy network (autodiff).
    pub actor: BeliefActor,
    /// The single-head state critic (autodiff).
    pub critic: Critic,
    /// The target critic.
    pub target: Critic,
    core: SacCore,
    buffer: TransitionBuffer,
    device: Device,
}

impl<P: Pomdp> Dsmc<P> {
    /// A fresh learner; networks from `stream(seed, [NETS, DSMC])`.
    pub fn new(
        task: P,
        config: DsmcConfig,
        seed: u64,
        device: &Device,
    ) -> Result<Self, BaselineError> {
        let sac = &config.sac;
        config.quirks.check_method(crate::Quirks::DUALSMC)?;
        let m = sac.num_belief_particles;
        if config.quirks.dsmc_require_p_equals_m() && config.num_planner_particles != m {
            return Err(BaselineError::InvalidConfig(format!(
                "reference DualSMC needs num_planner_particles = num_belief_particles (got P = {}, M = {m}); turn off dsmc_require_p_equals_m / reference_compat to size the encoder from M",
                config.num_planner_particles
            )));
        }
        if config.batch_size == 0
            || config.num_batches == 0
            || config.encoder_dim == 0
            || config.num_planner_particles == 0
        {
            return Err(BaselineError::InvalidConfig(
                "DualSMC needs batch_size, num_batches (gradient steps per episode), encoder_dim and num_planner_particles > 0".into(),
            ));
        }
        let da = task.action_dim();
        let width = BeliefFeatures::Dsmc.width(&task, m);
        let mut rng = stream(seed, &[NETS, DSMC]);
        let actor = BeliefActor::new(&mut rng, width, config.encoder_dim, da, sac, device);
        let critic = Critic::new(
            &mut rng,
            task.feature_dim(),
            None,
            da,
            sac.hidden,
            1,
            device,
        );
        let target = critic.clone();
        let core = SacCore::new(sac, da)?;
        let buffer = TransitionBuffer::new(Layout::for_task(&task, m), sac.buffer_size)?;
        Ok(Self {
            task,
            config,
            actor,
            critic,
            target,
            core,
            buffer,
            device: device.clone(),
        })
    }

    /// The settings.
    pub fn config(&self) -> &DsmcConfig {
        &self.config
    }
    /// The task.
    pub fn task(&self) -> &P {
        &self.task
    }
    /// The SAC optimiser state.
    pub fn core(&self) -> &SacCore {
        &self.core
    }
    /// The replay buffer.
    pub fn buffer(&self) -> &TransitionBuffer {
        &self.buffer
    }
    /// The planner settings in force.
    pub fn planner_config(&self) -> PlannerConfig {
        PlannerConfig {
            particles: self.config.num_planner_particles,
            steps: self.config.num_planner_steps,
            gamma: self.config.sac.gamma,
            alpha: self.core.alpha(),
            unnormalised_init: self.config.quirks.dsmc_unnormalised_planner_init(),
            past_horizon: self.config.quirks.dsmc_planner_past_horizon(),
            skip_collapsed: self.config.skip_collapsed_planner,
        }
    }
    /// Inference copies of the networks for the planner.
    pub fn planner_nets(&self) -> DsmcNets<'_, P> {
        DsmcNets {
            task: &self.task,
            actor: FrozenBeliefActor::new(&self.actor),
            critic: FrozenCritic::new(&self.critic),
            target: FrozenCritic::new(&self.target),
            m: self.config.sac.num_belief_particles,
        }
    }

    /// One gradient step on `batch` (§6.2), with policy noise and belief draws from `rng`.
    pub fn update(&mut self, batch: &Batch, rng: &mut Rng) -> Result<StepStats, BaselineError> {
        let resample = !self.config.quirks.dsmc_raw_policy_input();
        let draws = DsmcDraws::draw(&self.task, batch, resample, rng);
        self.update_with(batch, &draws)
    }

    /// One gradient step on `batch` with explicit draws (for exact checks), its gradients
    /// computed as `config.gradients` says.
    pub fn update_with(
        &mut self,
        batch: &Batch,
        draws: &DsmcDraws,
    ) -> Result<StepStats, BaselineError> {
        match self.config.gradients {
            Gradients::Fused => self.update_fused(batch, draws),
            Gradients::Autodiff => self.update_autodiff(batch, draws),
        }
    }

    /// [`Dsmc::update_with`] through burn's autodiff.
    fn update_autodiff(
        &mut self,
        batch: &Batch,
        draws: &DsmcDraws,
    ) -> Result<StepStats, BaselineError> {
        let (dev, gamma) = (self.device.clone(), self.config.sac.gamma);
        let inputs = DsmcInputs::new(&self.task, batch, draws, &dev);
        let (n, da) = (batch.rows, self.task.action_dim());
        let (eps_next, eps_actor) = (
            tensor2(draws.noise.next.clone(), n, da, &dev),
            tensor2(draws.noise.actor.clone(), n, da, &dev),
        );
        let (ranges, weights) = shard_rows(n, self.config.sac.gradient_shards);
        self.core.update(
            &mut self.actor,
            &mut self.critic,
            &mut self.target,
            &weights,
            |k, actor, critic, target, alpha| {
                let r = &ranges[k];
                Ok(dsmc_critic_loss(
                    &inputs.rows(r),
                    actor,
                    critic,
                    target,
                    rows(&eps_next, r),
                    gamma,
                    alpha,
                ))
            },
            |k, actor, critic, alpha| {
                let r = &ranges[k];
                Ok(dsmc_actor_loss(
                    &inputs.rows(r),
                    actor,
                    critic,
                    rows(&eps_actor, r),
                    alpha,
                ))
            },
        )
    }

    /// [`Dsmc::update_with`] through the hand-written passes of [`crate::fused`] (the
    /// DVRL step's parts, with the critic on the drawn states and the policy on the
    /// particle sets); the shards run in parallel.
    fn update_fused(
        &mut self,
        batch: &Batch,
        draws: &DsmcDraws,
    ) -> Result<StepStats, BaselineError> {
        let (n, da, horizon) = (batch.rows, self.task.action_dim(), self.task.horizon());
        let times = [
            time_column(&batch.t, 0, horizon),
            time_column(&batch.t, 1, horizon),
        ];
        let (ranges, weights) = shard_rows(n, self.config.sac.gradient_shards);
        let shards: Vec<[ShardRows<'_>; 2]> = (ranges.iter())
            .map(|r| draws.shard_rows(batch, &times, r))
            .collect();
        let eps = |v, s: usize| row_slice(v, &ranges[s], da);
        let actor = FusedActor::new(&self.actor);
        let gamma = self.config.sac.gamma;
        fused_update(
            &mut self.core,
            (&mut self.actor, &mut self.critic, &mut self.target),
            ranges.len(),
            |s, critic, target, alpha| {
                critic_part(
                    &shards[s][0],
                    &actor,
                    critic,
                    target,
                    eps(&draws.noise.next, s),
                    (gamma, alpha),
                    weights[s],
                )
            },
            |s, critic, alpha| {
                actor_part(
                    &shards[s][1],
                    &actor,
                    critic,
                    eps(&draws.noise.actor, s),
                    alpha,
                    false,
                    weights[s],
                )
            },
        )
    }
}

/// The random draws of one DualSMC gradient step (§6.2) as plain rows, drawn in this
/// order: the policy's features of the next and of the current particle sets (each
/// adaptively resampled first unless the quirk Q3 is on), the critic's state draws
/// `s' ~ b_{t+1}`, `s ~ b_t` and the actor loss's fresh `s ~ b_t`, then the noise.
#[derive(Debug, Clone)]
pub struct DsmcDraws {
    /// The policy's features of `(X, w)`: `B × (M+1)·d_φ`.
    pub policy_features: Vec<f32>,
    /// The policy's features of `(X', w')`.
    pub next_policy_features: Vec<f32>,
    /// `φ(s)` of a state drawn from `(X, w)`: `B × d_φ` (the critic's input).
    pub state: Vec<f32>,
    /// `φ(s')` of a state drawn from `(X', w')` (the target's input).
    pub next_state: Vec<f32>,
    /// `φ` of a fresh draw from `(X, w)` (the actor loss's critic input).
    pub actor_state: Vec<f32>,
    /// The standard normals of `a'` and `ã`.
    pub noise: crate::sac::StepNoise,
}

impl DsmcDraws {
    /// The draws for `batch` from `rng`; `resample`: the policy sees adaptively
    /// resampled particle sets (the default; off with the quirk Q3).
    pub fn draw<P: Pomdp + ?Sized>(task: &P, batch: &Batch, resample: bool, rng: &mut Rng) -> Self {
        let (m, ds) = (batch.layout.particles, task.state_dim());
        let policy_features = |x: &[f32], w: &[f32], rng: &mut Rng| {
            if resample {
                let (x, _) = resample_stored(x, w, m, ds, rng);
                dsmc_features(task, &x, m)
            } else {
                dsmc_features(task, x, m)
            }
        };
        let next_policy_features = policy_features(&batch.next_particles, &batch.next_weights, rng);
        let policy_features = policy_features(&batch.particles, &batch.weights, rng);
        let mut state = |x: &[f32], w: &[f32]| sampled_state_features(task, x, w, m, rng);
        let next_state = state(&batch.next_particles, &batch.next_weights);
        let state_now = state(&batch.particles, &batch.weights);
        let actor_state = state(&batch.particles, &batch.weights);
        let noise = crate::sac::StepNoise::draw(batch, task.action_dim(), rng);
        Self {
            policy_features,
            next_policy_features,
            state: state_now,
            next_state,
            actor_state,
            noise,
        }
    }

    /// The critic loss's and the actor loss's rows `r` of `batch` with these draws (the
    /// actor loss's critic input is its own draw `s ~ b_t`); `times`: `t/T` and
    /// `(t+1)/T` of the batch's rows ([`time_column`] at offsets 0 and 1).
    pub fn shard_rows<'a>(
        &'a self,
        batch: &'a Batch,
        times: &'a [Vec<f32>; 2],
        r: &std::ops::Range<usize>,
    ) -> [ShardRows<'a>; 2] {
        let n = batch.rows.max(1);
        let (df, width, da) = (
            self.state.len() / n,
            self.policy_features.len() / n,
            batch.layout.action_dim,
        );
        let critic = ShardRows {
            n: r.len(),
            features: row_slice(&self.state, r, df),
            next_features: row_slice(&self.next_state, r, df),
            policy_features: row_slice(&self.policy_features, r, width),
            next_policy_features: row_slice(&self.next_policy_features, r, width),
            action: row_slice(&batch.action, r, da),
            time: row_slice(&times[0], r, 1),
            next_time: row_slice(&times[1], r, 1),
            reward: row_slice(&batch.reward, r, 1),
            done: row_slice(&batch.done, r, 1),
        };
        let actor = ShardRows {
            features: row_slice(&self.actor_state, r, df),
            ..critic
        };
        [critic, actor]
    }
}

/// The tensors of a DualSMC batch (§6.2).
pub struct DsmcInputs {
    /// The policy's features of `(X, w)`: `[B, (M+1)·d_φ]`.
    pub policy_features: Tensor<2>,
    /// The policy's features of `(X', w')`.
    pub next_policy_features: Tensor<2>,
    /// `φ(s)` of a state drawn from `(X, w)`: `[B, d_φ]` (the critic's input).
    pub state: Tensor<2>,
    /// `φ(s')` of a state drawn from `(X', w')` (the target's input).
    pub next_state: Tensor<2>,
    /// `φ` of a fresh draw from `(X, w)` (the actor loss's critic input).
    pub actor_state: Tensor<2>,
    /// Actions, times, rewards and done flags.
    pub transitions: Transitions,
}

impl DsmcInputs {
    /// The tensors of `batch` and its `draws` on `device`.
    pub fn new<P: Pomdp + ?Sized>(
        task: &P,
        batch: &Batch,
        draws: &DsmcDraws,
        device: &Device,
    ) -> Self {
        let n = batch.rows;
        let (df, width) = (task.feature_dim(), draws.policy_features.len() / n.max(1));
        let t = |v: &Vec<f32>, w| tensor2(v.clone(), n, w, device);
        Self {
            policy_features: t(&draws.policy_features, width),
            next_policy_features: t(&draws.next_policy_features, width),
            state: t(&draws.state, df),
            next_state: t(&draws.next_state, df),
            actor_state: t(&draws.actor_state, df),
            transitions: Transitions::new(task, batch, device),
        }
    }

    /// The rows `range` of every tensor (a data-parallel shard of the batch).
    pub fn rows(&self, range: &std::ops::Range<usize>) -> Self {
        Self {
            policy_features: rows(&self.policy_features, range),
            next_policy_features: rows(&self.next_policy_features, range),
            state: rows(&self.state, range),
            next_state: rows(&self.next_state, range),
            actor_state: rows(&self.actor_state, range),
            transitions: self.transitions.rows(range),
        }
    }
}

/// DualSMC's critic loss (§6.2) with explicit target-action noise `eps [B, d_a]`: the
/// target critic at a state drawn from the next belief, the critic at one drawn from the
/// current belief.
pub fn dsmc_critic_loss(
    inp: &DsmcInputs,
    actor: &BeliefActor,
    critic: &Critic,
    target: &Critic,
    eps: Tensor<2>,
    gamma: f64,
    alpha: f64,
) -> CriticLoss {
    // The target action needs no gradient: the actor's inference copy, detached inputs.
    let next = actor
        .valid()
        .sample(inp.next_policy_features.clone().inner(), eps.inner());
    let (input, next_input) = (inp.state.clone(), inp.next_state.clone());
    soft_q_loss(
        &inp.transitions,
        critic,
        target,
        input,
        next_input,
        next,
        gamma,
        alpha,
    )
}

/// DualSMC's actor loss (§6.2) with explicit noise `eps [B, d_a]`.
pub fn dsmc_actor_loss(
    inp: &DsmcInputs,
    actor: &BeliefActor,
    critic: &Critic,
    eps: Tensor<2>,
    alpha: f64,
) -> ActorLoss {
    let sample = actor.sample(inp.policy_features.clone(), eps);
    soft_policy_loss(
        &inp.transitions,
        critic,
        inp.actor_state.clone(),
        sample,
        alpha,
    )
}

impl<P: Pomdp + Clone + std::fmt::Debug + 'static> Method for Dsmc<P> {
    type Task = P;
    type Behaviour<'a>
        = PlannerActor<'a, P>
    where
        P: 'a;
    type Eval = BeliefEval<P>;
    fn name(&self) -> &'static str {
        "dsmc"
    }
    crate::sac::learner_state_methods!();
    fn task(&self) -> &P {
        &self.task
    }
    fn sac_config(&self) -> &SacConfig {
        &self.config.sac
    }
    fn gradient_steps_per_episode(&self) -> usize {
        self.config.num_batches
    }
    fn behaviour(&self) -> PlannerActor<'_, P> {
        PlannerActor {
            nets: self.planner_nets(),
            config: self.planner_config(),
        }
    }
    fn eval_policy(&self) -> BeliefEval<P> {
        BeliefEval {
            task: self.task.clone(),
            actor: FrozenBeliefActor::new(&self.actor),
            features: BeliefFeatures::Dsmc,
            resample: !self.config.quirks.dsmc_raw_policy_input(),
        }
    }
    fn store(&mut self, episode: &Episode) -> Result<(), BaselineError> {
        self.buffer.push_episode(episode)
    }
    fn gradient_step(&mut self, rng: &mut Rng) -> Result<StepStats, BaselineError> {
        let batch = self.buffer.sample(rng, self.config.batch_size)?;
        self.update(&batch, rng)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use envs::Task;
    use rand_distr::{Distribution, StandardNormal};

    /// A policy `a = tanh(0.5 ε)` and a critic `Q = 20·a₀` that ignores the state: the
    /// advantage then strongly prefers particles whose depth-0 action is small.
    struct Fake {
        da: usize,
    }
    impl PlannerNets for Fake {
        fn sample(&self, _clouds: &[f64], n: usize, rng: &mut Rng) -> (Vec<f64>, Vec<f64>) {
            let mut a = Vec::with_capacity(n * self.da);
            let mut lp = Vec::with_capacity(n);
            for _ in 0..n {
                let mut l = 0.0;
                for _ in 0..self.da {
                    let e: f64 = StandardNormal.sample(rng);
                    let x = 0.5 * e;
                    a.push(x.tanh());
                    l += -0.5 * e * e
                        - 0.5f64.ln()
                        - envs::pomdp::HALF_LN_2PI
                        - p3o::head::tanh_log_det(x);
                }
                lp.push(l);
            }
            (a, lp)
        }
        fn q(&self, _s: &[f64], actions: &[f64], _t: &[f64], _target: bool) -> Vec<f64> {
            actions.chunks_exact(self.da).map(|a| 20.0 * a[0]).collect()
        }
    }

    /// [`Fake`], whose critic gives NaN for the target network's rows past the first.
    struct NanCritic(Fake);
    impl PlannerNets for NanCritic {
        fn sample(&self, clouds: &[f64], n: usize, rng: &mut Rng) -> (Vec<f64>, Vec<f64>) {
            self.0.sample(clouds, n, rng)
        }
        fn q(&self, s: &[f64], actions: &[f64], t: &[f64], target: bool) -> Vec<f64> {
            let mut q = self.0.q(s, actions, t, target);
            if target && q.len() > 5 {
                q[5] = f64::NAN;
            }
            q
        }
    }

    #[test]
    fn a_non_finite_advantage_is_an_error_naming_where() {
        let task = Task::from_name("light-dark-2d").unwrap();
        let b = fixed_belief(&task, 4);
        let cfg = PlannerConfig {
            particles: 8,
            steps: 3,
            gamma: 0.99,
            alpha: 0.2,
            unnormalised_init: false,
            past_horizon: false,
            skip_collapsed: false,
        };
        // Without the NaN the same call plans.
        plan(
            &task,
            b.get(0),
            2,
            &Fake { da: 2 },
            &cfg,
            &mut stream(1, &[]),
        )
        .unwrap();
        let err = plan(
            &task,
            b.get(0),
            2,
            &NanCritic(Fake { da: 2 }),
            &cfg,
            &mut stream(1, &[]),
        )
        .expect_err("a NaN critic value must not give an action");
        match &err {
            // Row 5 of the 8 × 4 (particle, cloud) rows belongs to planner particle 1.
            BaselineError::PlannerWeights {
                t: 2,
                depth: 0,
                particle: 1,
                value,
            } => assert!(value.is_nan()),
            other => panic!("unexpected error {other:?}"),
        }
        let text = err.to_string();
        assert!(text.contains("planner particle 1 at depth 0"), "{text}");
    }

    fn fixed_belief(task: &Task, m: usize) -> Beliefs {
        let mut b = Beliefs::new(1, m, task.state_dim());
        let mut rng = stream(5, &[]);
        let mut z = vec![0.0; task.obs_dim()];
        let mut s = vec![0.0; task.state_dim()];
        task.sample_init(&mut rng, &mut s);
        task.sample_obs(&s, &mut rng, &mut z);
        b.get_mut(0).init(task, &z, &mut rng).unwrap();
        b
    }

    fn run(unnormalised: bool, trials: u64) -> (Vec<f64>, Vec<f64>, usize) {
        let task = Task::from_name("light-dark-2d").unwrap();
        let b = fixed_belief(&task, 8);
        let cfg = PlannerConfig {
            particles: 32,
            steps: 3,
            gamma: 0.99,
            alpha: 0.2,
            unnormalised_init: unnormalised,
            past_horizon: unnormalised,
            skip_collapsed: false,
        };
        let nets = Fake { da: 2 };
        let (mut planned, mut bare, mut first_chosen) = (Vec::new(), Vec::new(), 0);
        for k in 0..trials {
            let mut rng = stream(7, &[k]);
            let out = plan(&task, b.get(0), 3, &nets, &cfg, &mut rng).unwrap();
            planned.push(out.action[0]);
            // A bare policy sample: the first depth-0 sample, independent of the weights.
            bare.push(out.first_samples[0]);
            if out.chosen == 0 && out.action == out.first_samples[..2] {
                first_chosen += 1;
            }
        }
        (planned, bare, first_chosen)
    }

    fn mean_se(x: &[f64]) -> (f64, f64) {
        let n = x.len() as f64;
        let m = x.iter().sum::<f64>() / n;
        let v = x.iter().map(|v| (v - m).powi(2)).sum::<f64>() / (n - 1.0);
        (m, (v / n).sqrt())
    }

    /// Counts online-critic calls (one per planner depth), to see how many depths ran.
    struct Counting(std::sync::atomic::AtomicUsize, Fake);
    impl PlannerNets for Counting {
        fn sample(&self, c: &[f64], n: usize, rng: &mut Rng) -> (Vec<f64>, Vec<f64>) {
            self.1.sample(c, n, rng)
        }
        fn q(&self, s: &[f64], a: &[f64], t: &[f64], target: bool) -> Vec<f64> {
            if !target {
                self.0.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
            }
            self.1.q(s, a, t, target)
        }
    }

    /// A critic that depends on every input and differs between online and target, row
    /// by row (no batch effects), counting the online rows it is asked for.
    struct RowWise(std::sync::atomic::AtomicUsize);
    impl PlannerNets for RowWise {
        fn sample(&self, _c: &[f64], n: usize, _rng: &mut Rng) -> (Vec<f64>, Vec<f64>) {
            (vec![0.0; n], vec![0.0; n])
        }
        fn q(&self, s: &[f64], a: &[f64], t: &[f64], target: bool) -> Vec<f64> {
            if !target {
                self.0
                    .fetch_add(t.len(), std::sync::atomic::Ordering::Relaxed);
            }
            let (ds, da) = (s.len() / t.len(), a.len() / t.len());
            (0..t.len())
                .map(|r| {
                    let ss: f64 = s[r * ds..(r + 1) * ds]
                        .iter()
                        .enumerate()
                        .map(|(k, v)| (k + 1) as f64 * v)
                        .sum();
                    ss + 3.0 * a[r * da] - 2.0 * t[r] + if target { 0.5 } else { 0.0 }
                })
                .collect()
        }
    }

    /// The online critic runs once per distinct parent; the values it gives every child
    /// equal the per-child evaluation (exactly for a row-wise critic, to f32 rounding for
    /// DualSMC's networks), and the target values equal a single pass over all children.
    #[test]
    fn critic_passes_evaluate_each_distinct_parent_once_and_match_per_child_passes() {
        let task = Task::from_name("light-dark-2d").unwrap();
        let (ds, da, m, np) = (4, 2, 4, 8);
        let mut rng = stream(21, &[]);
        let mut draw =
            |n: usize| -> Vec<f64> { normals(&mut rng, 1, n).into_iter().map(f64::from).collect() };
        let (prev_clouds, prev_actions, children) =
            (draw(np * m * ds), draw(np * da), draw(np * m * ds));
        let child_actions = draw(np * m * da);
        let prev_tau = [3usize, 4, 5, 6, 7, 8, 9, 10];
        let parents = [0usize, 0, 3, 3, 3, 5, 7, 7];
        let bar = |v: &[f64], w: usize| -> Vec<f64> {
            parents
                .iter()
                .flat_map(|&p| v[p * w..(p + 1) * w].iter().copied())
                .collect()
        };
        let (bar_clouds, bar_actions) = (bar(&prev_clouds, m * ds), bar(&prev_actions, da));
        let bar_tau: Vec<f64> = parents.iter().map(|&p| prev_tau[p] as f64 / 30.0).collect();
        let times_next: Vec<f64> = (0..np * m)
            .map(|r| (bar_tau[r / m] * 30.0 + 1.0) / 30.0)
            .collect();
        let bar_rep: Vec<f64> = (0..np * m)
            .flat_map(|r| bar_actions[(r / m) * da..(r / m + 1) * da].iter().copied())
            .collect();
        let bar_times: Vec<f64> = (0..np * m).map(|r| bar_tau[r / m]).collect();
        let children_rows = CriticRows {
            states: &children,
            actions: &child_actions,
            times: &times_next,
        };
        let inputs = |i: usize| {
            (
                &bar_clouds[i * m * ds..(i + 1) * m * ds],
                &bar_actions[i * da..(i + 1) * da],
                bar_tau[i],
            )
        };

        let exact = RowWise(Default::default());
        let (q_next, q_bar) = critic_passes(&exact, children_rows, &parents, inputs, m);
        assert_eq!(
            exact.0.load(std::sync::atomic::Ordering::Relaxed),
            4 * m,
            "4 distinct parents"
        );
        assert_eq!(
            q_next,
            exact.q(&children, &child_actions, &times_next, true)
        );
        assert_eq!(q_bar, exact.q(&bar_clouds, &bar_rep, &bar_times, false));

        let dev = Device::flex().autodiff();
        let d = Dsmc::new(task, DsmcConfig::paper(), 2, &dev).unwrap();
        let mut nets = d.planner_nets();
        nets.m = m;
        let (q_next, q_bar) = critic_passes(&nets, children_rows, &parents, inputs, m);
        let close = |a: &[f64], b: &[f64]| {
            a.len() == b.len()
                && a.iter()
                    .zip(b)
                    .all(|(x, y)| (x - y).abs() <= 1e-5 * (1.0 + y.abs()))
        };
        assert!(close(
            &q_next,
            &nets.q(&children, &child_actions, &times_next, true)
        ));
        assert!(close(
            &q_bar,
            &nets.q(&bar_clouds, &bar_rep, &bar_times, false)
        ));
    }

    #[test]
    fn planner_stops_at_the_horizon_unless_the_quirk_is_on() {
        let task = Task::from_name("light-dark-2d").unwrap();
        let b = fixed_belief(&task, 4);
        let horizon = task.horizon();
        for (quirk, t, depths) in [
            (false, horizon, 1),     // depth 1 reaches τ = T+1 ≥ T: done, then frozen
            (true, horizon, 4),      // Q10: τ == T never fires from t = T
            (false, horizon - 2, 2), // τ = T at depth 2
            (true, horizon - 2, 2),
        ] {
            let nets = Counting(Default::default(), Fake { da: 2 });
            let cfg = PlannerConfig {
                particles: 8,
                steps: 4,
                gamma: 0.99,
                alpha: 0.2,
                unnormalised_init: false,
                past_horizon: quirk,
                skip_collapsed: false,
            };
            plan(&task, b.get(0), t, &nets, &cfg, &mut stream(1, &[])).unwrap();
            let calls = nets.0.load(std::sync::atomic::Ordering::Relaxed);
            assert_eq!(calls, depths, "quirk {quirk}, t = {t}");
        }
    }

    #[test]
    fn skipping_the_collapsed_planner_returns_the_same_action() {
        let task = Task::from_name("light-dark-2d").unwrap();
        let b = fixed_belief(&task, 8);
        let mut cfg = PlannerConfig {
            particles: 16,
            steps: 5,
            gamma: 0.99,
            alpha: 0.2,
            unnormalised_init: true,
            past_horizon: true,
            skip_collapsed: false,
        };
        let nets = Fake { da: 2 };
        for k in 0..10 {
            let full = plan(&task, b.get(0), 2, &nets, &cfg, &mut stream(3, &[k])).unwrap();
            cfg.skip_collapsed = true;
            let fast = plan(&task, b.get(0), 2, &nets, &cfg, &mut stream(3, &[k])).unwrap();
            cfg.skip_collapsed = false;
            assert_eq!(full, fast);
        }
    }

    #[test]
    fn systematic_resampling_vectors_of_section_3_1() {
        // The planner relies on these: unnormalised ones give parent 0 everywhere (Q2).
        let mut idx = [0usize; 4];
        envs::resample::systematic(&[0.1, 0.2, 0.3, 0.4], 0.5, &mut idx);
        assert_eq!(idx, [1, 2, 3, 3]);
        let mut idx = [9usize; 8];
        envs::resample::systematic(&[1.0; 8], 0.7, &mut idx);
        assert_eq!(idx, [0; 8]);
    }

    #[test]
    fn planner_changes_the_action_distribution_when_on() {
        let (planned, bare, _) = run(false, 300);
        let (mp, sp) = mean_se(&planned);
        let (mb, sb) = mean_se(&bare);
        // Q = 20·a₀ makes the advantage −20·Ā₀ + noise: the planner picks small actions.
        let z = (mb - mp) / (sp * sp + sb * sb).sqrt();
        assert!(z > 6.0, "planned mean {mp} vs policy mean {mb} (z = {z})");
    }

    #[test]
    fn reference_planner_returns_the_first_policy_sample() {
        // BASELINES.md §6.4 / §9.6: with W⁰ = 1 every trial returns A⁰_0 exactly.
        let (planned, bare, first) = run(true, 100);
        assert_eq!(first, 100);
        assert_eq!(planned, bare);
    }

    #[test]
    fn reference_planner_with_real_networks_collapses_too() {
        let task = Task::from_name("pendulum").unwrap();
        let mut config = DsmcConfig::paper();
        config.quirks.reference_compat = true;
        let dev = Device::flex().autodiff();
        let d = Dsmc::new(task.clone(), config, 1, &dev).unwrap();
        let b = fixed_belief(&task, 32);
        let nets = d.planner_nets();
        let cfg = d.planner_config();
        for k in 0..5 {
            let out = plan(&task, b.get(0), 10, &nets, &cfg, &mut stream(11, &[k])).unwrap();
            assert_eq!(out.chosen, 0);
            assert_eq!(out.action, out.first_samples[..1]);
        }
        // With the fix, the planner's weights decide: over a few calls some lineage other
        // than particle 0 is returned.
        let mut fixed = config;
        fixed.quirks = Default::default();
        let d2 = Dsmc::new(task.clone(), fixed, 1, &dev).unwrap();
        let (nets2, cfg2) = (d2.planner_nets(), d2.planner_config());
        let others = (0..8)
            .filter(|&k| {
                plan(&task, b.get(0), 10, &nets2, &cfg2, &mut stream(12, &[k]))
                    .unwrap()
                    .chosen
                    != 0
            })
            .count();
        assert!(others > 0);
        // P ≠ M is rejected in reference mode and accepted otherwise.
        config.num_planner_particles = 16;
        assert!(Dsmc::new(task.clone(), config, 1, &dev).is_err());
        config.quirks = Default::default();
        assert!(Dsmc::new(task, config, 1, &dev).is_ok());
    }
}
