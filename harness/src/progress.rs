//! Progress display: one indicatif bar per running job plus one for the sweep (with
//! ETA and the latest return) on a terminal, plain log lines on stdout otherwise or
//! with `--quiet`.

use envs::Report;
use indicatif::{MultiProgress, ProgressBar, ProgressDrawTarget, ProgressStyle};
use std::io::IsTerminal;
use std::time::Instant;

/// The sweep's progress display.
pub enum Progress {
    /// Bars on a terminal.
    Bars {
        /// The bar group.
        multi: MultiProgress,
        /// Runs finished / planned.
        sweep: ProgressBar,
    },
    /// Plain log lines.
    Log {
        /// When the sweep started.
        start: Instant,
        /// Runs planned.
        total: usize,
        /// Runs finished so far.
        done: std::sync::atomic::AtomicUsize,
    },
}

/// The progress display of one run.
pub enum RunProgress {
    /// A bar over the step budget.
    Bar(ProgressBar),
    /// Log lines prefixed with the run's label.
    Log {
        /// `<task>/<algorithm>/seed-<k>`.
        label: String,
        /// When the sweep started (the time stamp of every log line).
        sweep_start: Instant,
    },
}

fn style(template: &str) -> ProgressStyle {
    ProgressStyle::with_template(template)
        .unwrap_or_else(|_| ProgressStyle::default_bar())
        .progress_chars("=> ")
}

impl Progress {
    /// Bars if stdout is a terminal and `quiet` is off, log lines otherwise; `name` labels
    /// the overall bar (`sweep`, `run`, `bench`).
    pub fn new(name: &str, total: usize, quiet: bool) -> Self {
        if !quiet && std::io::stdout().is_terminal() {
            Self::bars(name, total, ProgressDrawTarget::stdout())
        } else {
            Progress::Log {
                start: Instant::now(),
                total,
                done: std::sync::atomic::AtomicUsize::new(0),
            }
        }
    }

    /// Bars drawn to `target`, the overall one labelled `name`.
    pub fn bars(name: &str, total: usize, target: ProgressDrawTarget) -> Self {
        let multi = MultiProgress::with_draw_target(target);
        crate::interrupt::show_bars(&multi);
        let sweep = multi.add(ProgressBar::new(total as u64));
        sweep.set_style(style(
            "{prefix:5} {bar:30.cyan/blue} {pos}/{len} runs  elapsed {elapsed}  ETA {eta}  {msg}",
        ));
        sweep.set_prefix(name.to_string());
        sweep.tick();
        Progress::Bars { multi, sweep }
    }

    /// Print a line above the bars (or as a log line).
    pub fn println(&self, msg: &str) {
        match self {
            Progress::Bars { multi, .. } => {
                // A failed terminal write only loses a display line.
                let _ = multi.println(msg);
            }
            Progress::Log { start, .. } => {
                println!("[{:>8.1}s] {msg}", start.elapsed().as_secs_f64());
            }
        }
    }

    /// A run starts: `steps` is the bar's length, `about` what its budget means (logged).
    pub fn start_run(&self, label: &str, steps: u64, about: &str) -> RunProgress {
        match self {
            Progress::Bars { multi, sweep } => {
                let bar = multi.insert_before(sweep, ProgressBar::new(steps));
                bar.set_style(style(
                    "{prefix:32} {bar:30.green/white} {pos:>8}/{len} steps  ETA {eta}  {msg}",
                ));
                bar.set_prefix(label.to_string());
                bar.tick();
                RunProgress::Bar(bar)
            }
            Progress::Log { start, .. } => {
                self.println(&format!("{label}: started, {about}"));
                RunProgress::Log {
                    label: label.to_string(),
                    sweep_start: *start,
                }
            }
        }
    }

    /// A run ended, with `outcome` the message to show.
    pub fn end_run(&self, run: RunProgress, ok: bool, outcome: &str) {
        match (self, run) {
            (Progress::Bars { multi, sweep }, RunProgress::Bar(bar)) => {
                let label = bar.prefix();
                bar.finish_and_clear();
                multi.remove(&bar);
                sweep.inc(1);
                sweep.set_message(format!("last: {label} {outcome}"));
                if !ok {
                    let _ = multi.println(format!("{label}: {outcome}"));
                }
            }
            (Progress::Log { done, total, .. }, RunProgress::Log { label, .. }) => {
                let d = done.fetch_add(1, std::sync::atomic::Ordering::SeqCst) + 1;
                // The outcome says how long the run took.
                self.println(&format!("{label}: {outcome} [{d}/{total} runs]"));
            }
            (_, _) => {}
        }
    }

    /// The sweep is over.
    pub fn finish(&self) {
        if let Progress::Bars { sweep, .. } = self {
            sweep.finish();
        }
    }
}

impl RunProgress {
    /// Show one evaluation report.
    pub fn report(&self, r: &Report) {
        match self {
            RunProgress::Bar(bar) => {
                bar.set_position(r.step.min(bar.length().unwrap_or(u64::MAX)));
                bar.set_message(format!(
                    "return {:.3} ± {:.3}",
                    r.average_return, r.return_sem
                ));
            }
            RunProgress::Log {
                label, sweep_start, ..
            } => {
                println!(
                    "[{:>8.1}s] {label}: step {} iteration {} return {:.4} ± {:.4}",
                    sweep_start.elapsed().as_secs_f64(),
                    r.step,
                    r.iteration,
                    r.average_return,
                    r.return_sem
                );
            }
        }
    }
}
