//! The outer loop shared by the three baselines (BASELINES.md §3.8).
//!
//! [`train`] drives any [`Method`]: evaluate at step 0, insert one uniformly random
//! seeding episode (not counted), then for each counted episode of the [`Schedule`]
//! collect (random actions until `learning_starts`, the method's behaviour policy
//! after), insert it, take `G` gradient steps once learning has started, and evaluate
//! every `eval_every_episodes` episodes, reporting each evaluation through a
//! [`Reporter`] with the diagnostics averaged over the gradient steps since the last
//! report (critic loss, actor loss, entropy, mean Q, α; NaN before learning starts) and
//! the seconds spent since the last report collecting episodes (`collect_time_s`: acting
//! through the belief filter, storing), in gradient steps (`update_time_s`) and in the
//! report's own evaluation (`eval_time_s`). A report's `wall_time_s` is the time since
//! the start at which the evaluated networks were snapshotted.
//!
//! With [`SacConfig::overlap_evaluation`] (off by default) each evaluation runs on its own
//! thread, on a snapshot of the networks (`p3o::nets::frozen`) and a copy of the task,
//! while training goes on; it is reported when the next evaluation is due (or at the
//! end), so at most one is in flight and the reports keep their order. An evaluation
//! draws only from its own streams, so the reports are the same as without the overlap;
//! only the time columns differ.
//!
//! Random streams (all under the run seed): episode `e` (0 = seeding) simulates from
//! `[COLLECT, e, 0]` and acts from `[COLLECT, e, 1]`; gradient step `k` samples from
//! `[LEARN, k]`; evaluation `i` is `envs::rollout::evaluate(seed, i)`.

use crate::collect::{Actor, RandomActor, collect_episode};
use crate::config::SacConfig;
use crate::error::BaselineError;
use crate::replay::Episode;
use crate::sac::StepStats;
use crate::schedule::Schedule;
use envs::rollout::{EvalConfig, Evaluation, Policy, RewardConvention, evaluate};
use envs::{Pomdp, Report, Reporter, Rng, stream};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::Instant;

/// Stream tag of episode collection.
pub const COLLECT: u64 = 0x43_4f_4c_4c; // "COLL"
/// Stream tag of gradient steps.
pub const LEARN: u64 = 0x4c_45_41_52; // "LEAR"

/// A SAC baseline as the outer loop sees it.
pub trait Method {
    /// The task type.
    type Task: Pomdp + Clone + 'static;
    /// The learned behaviour actor (DualSMC: its planner over the networks).
    type Behaviour<'a>: Actor
    where
        Self: 'a;
    /// The deterministic evaluation policy (`tanh(mean)`), owning its network snapshot.
    type Eval: Policy + Send + 'static;
    /// Method name (`"slac"`, `"dvrl"`, `"dsmc"`).
    fn name(&self) -> &'static str;
    /// The task.
    fn task(&self) -> &Self::Task;
    /// The shared SAC settings.
    fn sac_config(&self) -> &SacConfig;
    /// Gradient steps per learning episode (`G`).
    fn gradient_steps_per_episode(&self) -> usize;
    /// The behaviour actor of learned episodes, on f32 snapshots of the networks
    /// (`p3o::nets::frozen`).
    fn behaviour(&self) -> Self::Behaviour<'_>;
    /// The evaluation policy, on f32 snapshots of the networks.
    fn eval_policy(&self) -> Self::Eval;
    /// Insert an episode into the replay buffer.
    fn store(&mut self, episode: &Episode) -> Result<(), BaselineError>;
    /// One gradient step on a fresh batch drawn with `rng`.
    fn gradient_step(&mut self, rng: &mut Rng) -> Result<StepStats, BaselineError>;

    /// Horizon `T` of the task.
    fn horizon(&self) -> usize {
        self.task().horizon()
    }
    /// Collect one episode through the belief filter, with uniform random actions or
    /// the learned behaviour actor.
    fn collect(
        &mut self,
        learned: bool,
        env_rng: &mut Rng,
        act_rng: &mut Rng,
    ) -> Result<Episode, BaselineError> {
        let m = self.sac_config().num_belief_particles;
        if learned {
            let mut actor = self.behaviour();
            collect_episode(self.task(), m, &mut actor, env_rng, act_rng)
        } else {
            collect_episode(self.task(), m, &mut RandomActor, env_rng, act_rng)
        }
    }
    /// Evaluation number `index` of the run with `seed`: the evaluation policy over
    /// `eval_rollouts` rollouts with the baselines' reward convention (EVALUATION.md §2).
    fn evaluate(&self, seed: u64, index: u64) -> Result<Evaluation, BaselineError> {
        self.evaluation(seed, index)()
    }
    /// [`Method::evaluate`] as a job that owns what it needs (the policy's snapshot and a
    /// copy of the task), to run on another thread while the networks train on.
    fn evaluation(&self, seed: u64, index: u64) -> EvalJob {
        let sac = self.sac_config();
        let cfg = EvalConfig {
            rollouts: sac.eval_rollouts,
            particles: sac.num_belief_particles,
            convention: RewardConvention::Baseline,
            ..EvalConfig::default()
        };
        let (task, policy) = (self.task().clone(), self.eval_policy());
        Box::new(move || Ok(evaluate(&task, &policy, &cfg, seed, index)?))
    }
}

/// An evaluation that owns its inputs ([`Method::evaluation`]).
pub type EvalJob = Box<dyn FnOnce() -> Result<Evaluation, BaselineError> + Send>;

/// An evaluation started and not yet reported, with what its report needs.
struct Pending {
    step: u64,
    iteration: u64,
    wall_time_s: f64,
    diagnostics: Vec<(&'static str, f64)>,
    run: Running,
}

/// An evaluation's result with its duration, or the thread computing them.
enum Running {
    Done(Result<Evaluation, BaselineError>, f64),
    Thread(JoinHandle<(Result<Evaluation, BaselineError>, f64)>),
}

/// Run `job`, timing it.
fn timed(job: EvalJob) -> (Result<Evaluation, BaselineError>, f64) {
    let t = Instant::now();
    let ev = job();
    (ev, t.elapsed().as_secs_f64())
}

/// What a finished run returns.
#[derive(Debug, Clone, PartialEq)]
pub struct TrainSummary {
    /// Every report, in order.
    pub reports: Vec<Report>,
    /// Counted episodes run.
    pub episodes: u64,
    /// Gradient steps taken.
    pub gradient_steps: u64,
    /// The last evaluation (its per-rollout returns and the rollout-averaged belief
    /// path, for trajectory figures).
    pub final_evaluation: Evaluation,
}

/// Train `method` with `seed`, calling `reporter` after every evaluation.
pub fn train<M: Method + ?Sized>(
    method: &mut M,
    seed: u64,
    reporter: &mut Reporter<'_>,
) -> Result<TrainSummary, BaselineError> {
    envs::pomdp::check_dimensions(method.task())?;
    let cfg = *method.sac_config();
    let schedule = Schedule {
        horizon: method.horizon() as u64,
        total_time_steps: cfg.total_time_steps,
        learning_starts: cfg.learning_starts,
        eval_every_episodes: cfg.eval_every_episodes,
        gradient_steps_per_episode: method.gradient_steps_per_episode() as u64,
    };
    let start = Instant::now();
    let mut reports = Vec::new();
    let mut acc = Accumulator::default();
    let mut last: Option<Arc<Evaluation>> = None;
    let mut pending: Option<Pending> = None;
    // Report a started evaluation, waiting for its thread if it has one.
    let mut finish = |p: Pending| -> Result<(), BaselineError> {
        let (ev, secs) = match p.run {
            Running::Done(ev, secs) => (ev, secs),
            Running::Thread(handle) => handle
                .join()
                .unwrap_or_else(|panic| std::panic::resume_unwind(panic)),
        };
        let ev = Arc::new(ev?);
        let mut diagnostics = p.diagnostics;
        diagnostics.push(("eval_time_s", secs));
        let r = Report {
            step: p.step,
            iteration: p.iteration,
            wall_time_s: p.wall_time_s,
            average_return: ev.average_return,
            return_sem: ev.return_sem,
            diagnostics,
            evaluation: Some(ev.clone()),
        };
        reporter(&r);
        reports.push(r);
        last = Some(ev);
        Ok(())
    };
    // Snapshot the networks for evaluation `index` and run it (on its own thread with
    // the overlap), after reporting the previous one.
    let mut eval_index = 0u64;
    let mut begin = |method: &M,
                     step: u64,
                     iteration: u64,
                     acc: &mut Accumulator,
                     pending: &mut Option<Pending>|
     -> Result<(), BaselineError> {
        let wall_time_s = start.elapsed().as_secs_f64();
        let diagnostics = acc.take();
        let job = method.evaluation(seed, eval_index);
        eval_index += 1;
        if let Some(previous) = pending.take() {
            finish(previous)?;
        }
        let run = if cfg.overlap_evaluation {
            let thread = std::thread::Builder::new()
                .name(format!("{}-evaluation", method.name()))
                .spawn(move || timed(job))
                .map_err(|e| BaselineError::Thread(e.to_string()))?;
            Running::Thread(thread)
        } else {
            let (ev, secs) = timed(job);
            Running::Done(ev, secs)
        };
        let started = Pending {
            step,
            iteration,
            wall_time_s,
            diagnostics,
            run,
        };
        if cfg.overlap_evaluation {
            *pending = Some(started);
        } else {
            // Report it now, as the loop would without the overlap.
            finish(started)?;
        }
        Ok(())
    };

    begin(method, 0, 0, &mut acc, &mut pending)?;
    let seeding = method.collect(
        false,
        &mut stream(seed, &[COLLECT, 0, 0]),
        &mut stream(seed, &[COLLECT, 0, 1]),
    )?;
    method.store(&seeding)?;
    let mut grad_steps = 0u64;
    let mut episodes = 0u64;
    for plan in schedule.episodes() {
        let e = plan.episode;
        let t_collect = Instant::now();
        let ep = method.collect(
            plan.learn,
            &mut stream(seed, &[COLLECT, e, 0]),
            &mut stream(seed, &[COLLECT, e, 1]),
        )?;
        acc.episode_returns.push(ep.episode_return);
        method.store(&ep)?;
        acc.collect_s += t_collect.elapsed().as_secs_f64();
        if plan.learn {
            let t_update = Instant::now();
            for _ in 0..method.gradient_steps_per_episode() {
                let stats = method.gradient_step(&mut stream(seed, &[LEARN, grad_steps]))?;
                acc.add(&stats);
                grad_steps += 1;
            }
            acc.update_s += t_update.elapsed().as_secs_f64();
        }
        episodes = e;
        if plan.evaluate {
            begin(method, plan.global_step, e, &mut acc, &mut pending)?;
        }
    }
    if let Some(p) = pending.take() {
        finish(p)?;
    }
    Ok(TrainSummary {
        reports,
        episodes,
        gradient_steps: grad_steps,
        final_evaluation: Arc::unwrap_or_clone(last.expect("the loop evaluates at step 0")),
    })
}

/// Running means of the step diagnostics between two reports.
#[derive(Debug, Default)]
struct Accumulator {
    n: usize,
    sums: [f64; 5],
    episode_returns: Vec<f64>,
    collect_s: f64,
    update_s: f64,
}

impl Accumulator {
    fn add(&mut self, s: &StepStats) {
        self.n += 1;
        for (a, v) in
            self.sums
                .iter_mut()
                .zip([s.critic_loss, s.actor_loss, s.entropy, s.mean_q, s.alpha])
        {
            *a += v;
        }
    }
    fn take(&mut self) -> Vec<(&'static str, f64)> {
        let mean = |s: f64| {
            if self.n == 0 {
                f64::NAN
            } else {
                s / self.n as f64
            }
        };
        let train_return = if self.episode_returns.is_empty() {
            f64::NAN
        } else {
            self.episode_returns.iter().sum::<f64>() / self.episode_returns.len() as f64
        };
        let out = vec![
            ("critic_loss", mean(self.sums[0])),
            ("actor_loss", mean(self.sums[1])),
            ("entropy", mean(self.sums[2])),
            ("mean_q", mean(self.sums[3])),
            ("alpha", mean(self.sums[4])),
            ("gradient_steps", self.n as f64),
            ("train_return", train_return),
            ("collect_time_s", self.collect_s),
            ("update_time_s", self.update_s),
        ];
        *self = Self::default();
        out
    }
}
