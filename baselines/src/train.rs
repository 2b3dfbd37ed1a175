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
use crate::sac::{LearnerState, StepStats};
use crate::schedule::Schedule;
use envs::rollout::{EvalConfig, Evaluation, Policy, RewardConvention, evaluate};
use envs::{Pomdp, Report, Reporter, Rng, stream};
use p3o::nets::checkpoint::{
    CheckpointError, SavedReport, SavedRun, check_build, check_settings, from_cbor,
    load_diagnostics, save_diagnostics, to_cbor,
};
use serde::{Deserialize, Serialize};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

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

    /// The settings that define the run, as text (the task with its options and the
    /// method's configuration): a [`Checkpoint`] is restored only into a learner with the
    /// same.
    fn settings(&self) -> String;
    /// What the learner has learned (networks, optimisers, replay buffer).
    fn save_state(&self) -> LearnerState;
    /// Put [`Method::save_state`]'s state into this learner, built from the same
    /// settings; on an error the learner is unchanged.
    fn restore_state(&mut self, state: &LearnerState) -> Result<(), CheckpointError>;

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

/// What a report says besides its evaluation, fixed when the evaluation is due.
#[derive(Debug, Clone, PartialEq)]
struct Due {
    step: u64,
    iteration: u64,
    wall_time_s: f64,
    diagnostics: Vec<(&'static str, f64)>,
}

/// An evaluation started and not yet reported, with what its report needs.
struct Pending {
    due: Due,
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

/// Version of the [`Checkpoint`] encoding; a checkpoint of another version is refused.
pub const CHECKPOINT_FORMAT: u32 = 2;

/// The diagnostics of a baseline report, in their order.
const DIAGNOSTICS: [&str; 10] = [
    "critic_loss",
    "actor_loss",
    "entropy",
    "mean_q",
    "alpha",
    "gradient_steps",
    "train_return",
    "collect_time_s",
    "update_time_s",
    "eval_time_s",
];

/// A run's state when one of its evaluations is due (after its episode and gradient
/// steps, before the evaluation): the learner's networks, optimisers and replay buffer,
/// the reports so far and the counters. [`train_with`] goes on from it to the same
/// reports, bit for bit, as the run without the interruption (the time columns aside):
/// every random draw comes from a stream named by the run seed and a counter.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Checkpoint {
    build: String,
    method: String,
    settings: String,
    seed: u64,
    /// Counted episodes finished.
    episode: u64,
    gradient_steps: u64,
    /// Index of the due evaluation.
    evaluation: u64,
    due_step: u64,
    due_wall_time_s: f64,
    due_diagnostics: Vec<(String, f64)>,
    reports: Vec<SavedReport>,
    learner: LearnerState,
}

/// The encoding ([`SavedRun::to_bytes`]: [`to_cbor`]'s checksummed header and CBOR),
/// and the counted step of the due evaluation ([`SavedRun::step`]).
impl SavedRun for Checkpoint {
    fn to_bytes(&self) -> Vec<u8> {
        to_cbor(self, CHECKPOINT_FORMAT)
    }
    fn from_bytes(bytes: &[u8]) -> Result<Self, CheckpointError> {
        from_cbor(bytes, CHECKPOINT_FORMAT)
    }
    fn step(&self) -> u64 {
        self.due_step
    }
    fn position(&self) -> String {
        format!(
            "episode {}, after {:.0} s of training",
            self.episode, self.due_wall_time_s
        )
    }
}

/// When a baseline run saves [`Checkpoint`]s, where they go, and the one it goes on
/// from. A checkpoint is taken when an evaluation is due, so runs save at most once per
/// `eval_every_episodes` episodes.
pub type Checkpoints<'a> = p3o::nets::checkpoint::Checkpoints<'a, Checkpoint>;

impl Checkpoint {
    /// The method's name (`"slac"`, `"dvrl"`, `"dsmc"`).
    pub fn method(&self) -> &str {
        &self.method
    }
    /// The run seed.
    pub fn seed(&self) -> u64 {
        self.seed
    }
    /// Counted episodes finished.
    pub fn episode(&self) -> u64 {
        self.episode
    }
    /// Training seconds when it was taken.
    pub fn wall_time_s(&self) -> f64 {
        self.due_wall_time_s
    }
    /// Reports of the run before the due evaluation.
    pub fn reports(&self) -> usize {
        self.reports.len()
    }

    /// Errors unless this checkpoint is of `method`'s run with `seed` (the same method
    /// and settings), written by `build`: [`train_with`] goes on only from such a
    /// checkpoint.
    pub fn fits<M: Method + ?Sized>(
        &self,
        method: &M,
        seed: u64,
        build: &str,
    ) -> Result<(), CheckpointError> {
        check_build(&self.build, build)?;
        if self.method != method.name() || self.seed != seed {
            return Err(CheckpointError(format!(
                "it is of a {} run with seed {}, not of a {} run with seed {seed}",
                self.method,
                self.seed,
                method.name()
            )));
        }
        check_settings(&self.settings, &method.settings())
    }
}

/// Train `method` with `seed`, calling `reporter` after every evaluation.
pub fn train<M: Method + ?Sized>(
    method: &mut M,
    seed: u64,
    reporter: &mut Reporter<'_>,
) -> Result<TrainSummary, BaselineError> {
    train_with(method, seed, reporter, None)
}

/// [`train`], saving checkpoints and going on from one as `checkpoints` says. A run
/// that goes on from a checkpoint first calls `reporter` with the checkpoint's reports
/// (without their evaluations' rollouts), then evaluates the due evaluation, so the
/// reporter sees every report of the run in order; its time columns go on from the
/// checkpoint's training time.
pub fn train_with<M: Method + ?Sized>(
    method: &mut M,
    seed: u64,
    reporter: &mut Reporter<'_>,
    mut checkpoints: Option<Checkpoints<'_>>,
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
    let resume = checkpoints.as_mut().and_then(|c| c.resume.take());
    let mut run = Run {
        seed,
        overlap: cfg.overlap_evaluation,
        start: Instant::now(),
        reports: Vec::new(),
        last: None,
        pending: None,
        eval_index: 0,
        reporter,
        checkpoints,
        last_checkpoint: Instant::now(),
    };
    let mut acc = Accumulator::default();
    let (mut grad_steps, mut episodes) = (0u64, 0u64);
    match resume {
        None => {
            let due = run.due(0, 0, &mut acc);
            run.evaluate(method, due, None)?;
            let seeding = method.collect(
                false,
                &mut stream(seed, &[COLLECT, 0, 0]),
                &mut stream(seed, &[COLLECT, 0, 1]),
            )?;
            method.store(&seeding)?;
        }
        Some(c) => {
            // Everything checked before anything changes (see `Checkpoints`).
            let build = run.checkpoints.as_ref().map_or("", |k| k.build.as_str());
            c.fits(method, seed, build)?;
            let due_here = schedule
                .episodes()
                .any(|p| p.episode == c.episode && p.evaluate && p.global_step == c.due_step);
            if !due_here || c.reports.len() as u64 != c.evaluation || c.evaluation == 0 {
                return Err(CheckpointError(format!(
                    "its counters (episode {}, step {}, evaluation {}, {} reports) do not fit a run of this configuration",
                    c.episode,
                    c.due_step,
                    c.evaluation,
                    c.reports.len()
                ))
                .into());
            }
            let reports = (c.reports.iter())
                .map(|r| r.to_report(&DIAGNOSTICS))
                .collect::<Result<Vec<_>, _>>()?;
            let due_diagnostics = load_diagnostics(&c.due_diagnostics, &DIAGNOSTICS)?;
            method.restore_state(&c.learner)?;
            for r in reports {
                run.replay(r);
            }
            let elapsed = Duration::try_from_secs_f64(c.due_wall_time_s).unwrap_or_default();
            run.start = Instant::now().checked_sub(elapsed).unwrap_or(run.start);
            run.eval_index = c.evaluation;
            (grad_steps, episodes) = (c.gradient_steps, c.episode);
            let due = Due {
                step: c.due_step,
                iteration: c.episode,
                wall_time_s: c.due_wall_time_s,
                diagnostics: due_diagnostics,
            };
            run.evaluate(method, due, None)?;
        }
    }
    let resumed_after = episodes;
    for plan in schedule.episodes().filter(|p| p.episode > resumed_after) {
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
            let due = run.due(plan.global_step, e, &mut acc);
            run.evaluate(method, due, Some((e, grad_steps)))?;
        }
    }
    if let Some(p) = run.pending.take() {
        run.finish(p)?;
    }
    Ok(TrainSummary {
        reports: run.reports,
        episodes,
        gradient_steps: grad_steps,
        final_evaluation: Arc::unwrap_or_clone(run.last.expect("the loop evaluates at step 0")),
    })
}

/// The evaluations and reports of one training attempt.
struct Run<'r, 'q, 'c> {
    seed: u64,
    overlap: bool,
    /// The start of training (moved back by a checkpoint's training time on resuming).
    start: Instant,
    reports: Vec<Report>,
    last: Option<Arc<Evaluation>>,
    pending: Option<Pending>,
    eval_index: u64,
    reporter: &'r mut Reporter<'q>,
    checkpoints: Option<Checkpoints<'c>>,
    last_checkpoint: Instant,
}

impl Run<'_, '_, '_> {
    /// The report fields of an evaluation due now, with the diagnostics since the last.
    fn due(&self, step: u64, iteration: u64, acc: &mut Accumulator) -> Due {
        Due {
            step,
            iteration,
            wall_time_s: self.start.elapsed().as_secs_f64(),
            diagnostics: acc.take(),
        }
    }

    /// Report a report of an earlier attempt.
    fn replay(&mut self, r: Report) {
        (self.reporter)(&r);
        self.reports.push(r);
    }

    /// Report a started evaluation, waiting for its thread if it has one.
    fn finish(&mut self, p: Pending) -> Result<(), BaselineError> {
        let (ev, secs) = match p.run {
            Running::Done(ev, secs) => (ev, secs),
            Running::Thread(handle) => handle
                .join()
                .unwrap_or_else(|panic| std::panic::resume_unwind(panic)),
        };
        let ev = Arc::new(ev?);
        let mut diagnostics = p.due.diagnostics;
        diagnostics.push(("eval_time_s", secs));
        let r = Report {
            step: p.due.step,
            iteration: p.due.iteration,
            wall_time_s: p.due.wall_time_s,
            average_return: ev.average_return,
            return_sem: ev.return_sem,
            diagnostics,
            evaluation: Some(ev.clone()),
        };
        (self.reporter)(&r);
        self.reports.push(r);
        self.last = Some(ev);
        Ok(())
    }

    /// Snapshot the networks for the next evaluation and run it (on its own thread with
    /// the overlap), after reporting the previous one; before running it, save a
    /// checkpoint if one is due (`position`: the episodes and gradient steps so far;
    /// `None` where no checkpoint is taken).
    fn evaluate<M: Method + ?Sized>(
        &mut self,
        method: &M,
        due: Due,
        position: Option<(u64, u64)>,
    ) -> Result<(), BaselineError> {
        let job = method.evaluation(self.seed, self.eval_index);
        let index = self.eval_index;
        self.eval_index += 1;
        if let Some(previous) = self.pending.take() {
            self.finish(previous)?;
        }
        if let (Some(c), Some((episode, gradient_steps))) = (&mut self.checkpoints, position)
            && self.last_checkpoint.elapsed() >= c.every
        {
            let checkpoint = Checkpoint {
                build: c.build.clone(),
                method: method.name().to_string(),
                settings: method.settings(),
                seed: self.seed,
                episode,
                gradient_steps,
                evaluation: index,
                due_step: due.step,
                due_wall_time_s: due.wall_time_s,
                due_diagnostics: save_diagnostics(&due.diagnostics),
                reports: self.reports.iter().map(SavedReport::of).collect(),
                learner: method.save_state(),
            };
            (c.save)(&checkpoint);
            self.last_checkpoint = Instant::now();
        }
        let run = if self.overlap {
            let thread = std::thread::Builder::new()
                .name(format!("{}-evaluation", method.name()))
                .spawn(move || timed(job))
                .map_err(|e| BaselineError::Thread(e.to_string()))?;
            Running::Thread(thread)
        } else {
            let (ev, secs) = timed(job);
            Running::Done(ev, secs)
        };
        let started = Pending { due, run };
        if self.overlap {
            self.pending = Some(started);
        } else {
            // Report it now, as the loop would without the overlap.
            self.finish(started)?;
        }
        Ok(())
    }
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
