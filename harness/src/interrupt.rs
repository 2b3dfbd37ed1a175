//! What the `harness` binary says when it is stopped from outside: Ctrl-C (SIGINT) or a
//! SIGTERM (Slurm's time limit, `kill`).
//!
//! Stopping is safe for the results: every result file and figure is written to a
//! temporary file and renamed ([`crate::output::atomic_write`]), a finished run's CSV is
//! never touched again, and a running seed's lock is released by the operating system.
//! (Only a partial CSV, a record of a run in progress, may lose its last line.) What a
//! user needs is the account: which runs finished, which were stopped, and what
//! rerunning the command does. The commands that train (`run`, `sweep`, `bench`,
//! `study`) record their work here ([`begin`]; [`crate::sweep::execute`] marks each
//! run's start and end). The binary calls [`install`]: on the first signal its thread
//! prints [`message`] on standard error and then lets the signal end the process as it
//! would without a handler, so the exit status still says "killed by SIGINT" and a shell
//! loop around the harness stops too. A second signal ends the process at once.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::Mutex;

/// The work in progress, as the interrupt message describes it.
#[derive(Debug, Default)]
struct Work {
    /// The command (`sweep`, `run`, `bench`, `study`).
    command: String,
    /// Its output directory.
    out: PathBuf,
    /// What rerunning the command does.
    resume: String,
    /// Runs this call plans (`None` for a command that plans none: a study).
    planned: Option<usize>,
    /// Runs of this call that have their CSV (trained here, by another process
    /// meanwhile, or, for `bench`, reused from an earlier call).
    finished: usize,
    /// Runs going now, by label (`<task>/<algorithm>/seed-<k>`), in start order.
    running: Vec<String>,
    /// The counted step of the latest checkpoint each running run saved, by label.
    checkpoints: Vec<(String, u64)>,
    /// Drawing the figures after the runs.
    drawing_figures: bool,
    /// The progress bars on the terminal, cleared and stopped before the message so
    /// that no redraw overwrites it.
    bars: Option<indicatif::MultiProgress>,
}

static WORK: Mutex<Option<Work>> = Mutex::new(None);

fn with_work(f: impl FnOnce(&mut Work)) {
    // A poisoned lock only means another thread panicked while updating the account.
    let mut guard = WORK.lock().unwrap_or_else(|e| e.into_inner());
    if let Some(w) = guard.as_mut() {
        f(w);
    }
}

/// Handle SIGINT and SIGTERM: print [`message`] on standard error, then end the process
/// by the signal's default action. A second signal while the first is being reported
/// ends it at once (exit code 128 + the signal), even if the report cannot be written.
/// Call once, from the binary. SIGHUP keeps its default action, so `nohup` still works.
pub fn install() -> std::io::Result<()> {
    use signal_hook::consts::{SIGINT, SIGTERM};
    use std::sync::{Arc, atomic::AtomicBool};
    let stopping = Arc::new(AtomicBool::new(false));
    for signal in [SIGINT, SIGTERM] {
        // Registered first, so it sees the flag as it was before this signal.
        signal_hook::flag::register_conditional_shutdown(
            signal,
            128 + signal,
            Arc::clone(&stopping),
        )?;
        signal_hook::flag::register(signal, Arc::clone(&stopping))?;
    }
    let mut signals = signal_hook::iterator::Signals::new([SIGINT, SIGTERM])?;
    std::thread::Builder::new()
        .name("interrupt".into())
        .spawn(move || {
            if let Some(signal) = signals.forever().next() {
                let name = if signal == SIGINT {
                    "SIGINT (Ctrl-C)"
                } else {
                    "SIGTERM"
                };
                let text = message();
                let bars = WORK
                    .lock()
                    .unwrap_or_else(|e| e.into_inner())
                    .as_ref()
                    .and_then(|w| w.bars.clone());
                if let Some(bars) = bars {
                    let _ = bars.clear();
                    bars.set_draw_target(indicatif::ProgressDrawTarget::hidden());
                }
                // A new line first: a progress bar may be half drawn. A failed write
                // (no terminal left) must not keep the process alive.
                let _ = writeln!(std::io::stderr(), "\n{name}: {text}");
                // Die of the signal, as without a handler.
                let _ = signal_hook::low_level::emulate_default_handler(signal);
                std::process::exit(128 + signal);
            }
        })?;
    Ok(())
}

/// `command` starts on `planned` runs (`None` if it plans none) into `out`; `resume`
/// says what running the same command again does. Replaces any earlier account (one
/// command per process).
pub fn begin(command: &str, out: &Path, planned: Option<usize>, resume: &str) {
    let mut guard = WORK.lock().unwrap_or_else(|e| e.into_inner());
    *guard = Some(Work::new(command, out, planned, resume));
}

/// The command's progress bars (if it draws any): the interrupt clears them first.
pub fn show_bars(bars: &indicatif::MultiProgress) {
    with_work(|w| w.bars = Some(bars.clone()));
}

/// The run `label` started.
pub fn run_started(label: &str) {
    with_work(|w| w.started(label));
}

/// The run `label` ended; `finished` when its CSV is written.
pub fn run_ended(label: &str, finished: bool) {
    with_work(|w| w.ended(label, finished));
}

/// The run `label` goes on from its checkpoint at counted step `step`.
pub fn checkpointed(label: &str, step: u64) {
    with_work(|w| w.checkpointed(label, step));
}

/// The run `label` does not go on from a checkpoint after all.
pub fn forget_checkpoint(label: &str) {
    with_work(|w| w.checkpoints.retain(|(l, _)| l != label));
}

/// Save the run `label`'s checkpoint at counted step `step` with `write`, and record it
/// once written. The account is locked meanwhile, so a signal that arrives during the
/// write is reported after it, with the checkpoint that is then on disk (a checkpoint
/// takes seconds to write: the report waits that long).
pub fn save_checkpoint<E>(
    label: &str,
    step: u64,
    write: impl FnOnce() -> Result<(), E>,
) -> Result<(), E> {
    let mut guard = WORK.lock().unwrap_or_else(|e| e.into_inner());
    write()?;
    if let Some(w) = guard.as_mut() {
        w.checkpointed(label, step);
    }
    Ok(())
}

/// The runs are over; the command draws its figures.
pub fn drawing_figures() {
    with_work(|w| w.drawing_figures = true);
}

/// The account printed on an interrupt: the command, its output directory, the runs
/// that finished and the ones stopped, and what rerunning does. Without a recorded
/// command, only that the result files written so far are whole.
pub fn message() -> String {
    let guard = WORK.lock().unwrap_or_else(|e| e.into_inner());
    match guard.as_ref() {
        Some(w) => w.message(),
        None => "stopped before finishing; every result file and figure written so far is \
                 complete (each is written whole or not at all)"
            .to_string(),
    }
}

impl Work {
    fn new(command: &str, out: &Path, planned: Option<usize>, resume: &str) -> Self {
        Work {
            command: command.to_string(),
            out: out.to_path_buf(),
            resume: resume.to_string(),
            planned,
            ..Work::default()
        }
    }

    fn started(&mut self, label: &str) {
        self.running.push(label.to_string());
    }

    fn checkpointed(&mut self, label: &str, step: u64) {
        match self.checkpoints.iter_mut().find(|(l, _)| l == label) {
            Some(c) => c.1 = step,
            None => self.checkpoints.push((label.to_string(), step)),
        }
    }

    fn ended(&mut self, label: &str, finished: bool) {
        if let Some(i) = self.running.iter().position(|l| l == label) {
            self.running.remove(i);
        }
        self.checkpoints.retain(|(l, _)| l != label);
        if finished {
            self.finished += 1;
        }
    }

    fn message(&self) -> String {
        let mut text = format!("stopped the {} into {}", self.command, self.out.display());
        match self.planned {
            None => text.push('.'),
            Some(planned) => text.push_str(&format!(
                "; {} of its {planned} run(s) had finished{}",
                self.finished,
                if self.finished > 0 {
                    " (their seed-<k>.csv are kept)."
                } else {
                    "."
                }
            )),
        }
        if !self.running.is_empty() {
            let running: Vec<String> = self
                .running
                .iter()
                .map(
                    |label| match self.checkpoints.iter().find(|(l, _)| l == label) {
                        Some((_, step)) => format!("{label} (checkpoint at step {step})"),
                        None => label.clone(),
                    },
                )
                .collect();
            text.push_str(&format!(
                " Stopped in progress, without a CSV: {} (a run's seed-<k>.partial.csv records its evaluations, from its latest attempt that reached one).",
                running.join(", ")
            ));
        } else if self.drawing_figures {
            text.push_str(&format!(
                " It was drawing the figures: `harness figures {}` draws them again.",
                self.out.display()
            ));
        } else if self.planned.is_some() {
            text.push_str(" No run was in progress.");
        }
        text.push(' ');
        text.push_str(&self.resume);
        text
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_message_accounts_for_finished_and_stopped_runs() {
        // The account itself (the process-wide one is shared by every test thread).
        let mut w = Work::new(
            "sweep",
            Path::new("results/quick"),
            Some(4),
            "Run the same command again to resume.",
        );
        w.started("light-dark-2d/p3o/seed-0");
        w.started("light-dark-2d/dvrl/seed-0");
        w.ended("light-dark-2d/p3o/seed-0", true);
        w.started("light-dark-2d/p3o/seed-1");
        w.checkpointed("light-dark-2d/dvrl/seed-0", 2000);
        w.checkpointed("light-dark-2d/dvrl/seed-0", 4000);
        let m = w.message();
        assert!(
            m.starts_with("stopped the sweep into results/quick; 1 of its 4 run(s) had finished (their seed-<k>.csv are kept)."),
            "{m}"
        );
        assert!(
            m.contains("without a CSV: light-dark-2d/dvrl/seed-0 (checkpoint at step 4000), light-dark-2d/p3o/seed-1 (a"),
            "{m}"
        );
        assert!(!m.contains("p3o/seed-0,"), "{m}");
        assert!(m.ends_with("Run the same command again to resume."), "{m}");
        w.ended("light-dark-2d/dvrl/seed-0", false);
        assert!(
            w.checkpoints.is_empty(),
            "an ended run's checkpoint leaves the account"
        );
        w.ended("light-dark-2d/p3o/seed-1", true);
        let m = w.message();
        assert!(m.contains("2 of its 4 run(s) had finished"), "{m}");
        assert!(m.contains("No run was in progress."), "{m}");
        w.drawing_figures = true;
        let m = w.message();
        assert!(
            m.contains(
                "It was drawing the figures: `harness figures results/quick` draws them again."
            ),
            "{m}"
        );
        // A sweep with nothing left to do still counts its runs.
        let w = Work::new("sweep", Path::new("r"), Some(0), "Again.");
        assert_eq!(
            w.message(),
            "stopped the sweep into r; 0 of its 0 run(s) had finished. No run was in progress. Again."
        );
        // A study plans no runs: only its directory and what rerunning does.
        let w = Work::new("study", Path::new("results/eta"), None, "Rerun it.");
        assert_eq!(w.message(), "stopped the study into results/eta. Rerun it.");
    }
}
