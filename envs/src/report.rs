//! The progress record every training algorithm emits, so the harness can treat P3O and
//! the baselines alike (progress bars, CSV rows, logs). Algorithms never print or write
//! files themselves: they call a [`Reporter`] after every evaluation.

use crate::rollout::Evaluation;
use std::sync::Arc;

/// One evaluation point of a training run.
#[derive(Debug, Clone, PartialEq)]
pub struct Report {
    /// Counted environment steps so far, by the algorithm's own accounting
    /// (EVALUATION.md §3: `N·(T+1)` per P3O iteration, `T` per baseline episode).
    pub step: u64,
    /// Iterations (P3O) or episodes (baselines) completed.
    pub iteration: u64,
    /// Wall-clock seconds since the start of training at which the evaluated policy was
    /// fixed: before this report's own evaluation (timed by the `eval_time_s` diagnostic
    /// where a learner reports it), after every earlier one (except with the baselines'
    /// `overlap_evaluation`, where the previous evaluation may still be running). P3O
    /// and the baselines both follow this, so curves against wall time line up.
    pub wall_time_s: f64,
    /// Average return of the evaluation rollouts.
    pub average_return: f64,
    /// Its standard error.
    pub return_sem: f64,
    /// Algorithm-specific diagnostics with stable names (CSV columns), e.g. `log_z`,
    /// `outer_ess`, `loss`, `entropy`. NaN where a value is not defined at this point.
    pub diagnostics: Vec<(&'static str, f64)>,
    /// The evaluation behind `average_return` (per-rollout returns, the rollout-averaged
    /// belief path), where the algorithm has one: lets a caller keep the latest belief
    /// path of a run that may not finish. Shared, so cloning a report stays cheap.
    pub evaluation: Option<Arc<Evaluation>>,
}

/// Receives every [`Report`] of a run, in order.
pub type Reporter<'a> = dyn FnMut(&Report) + 'a;
