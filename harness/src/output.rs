//! Result files: atomic writes, the per-run CSV recorder, the `config.toml` guard of a
//! run directory, and reading results back.
//!
//! Layout: `<out>/<task>/<algorithm>/seed-<k>.csv`, one per finished run, and
//! `<out>/<task>/<algorithm>/config.toml`, the [`ResolvedConfig`] shared by those seeds.
//! Every file is written to a temporary file in the same directory and renamed, so a
//! `seed-<k>.csv` exists only once its run has finished. While a run is going its rows
//! are appended to `seed-<k>.partial.csv`, which readers and the resume logic ignore
//! and which the finished CSV replaces.

use crate::algo::Algorithm;
use crate::config::ResolvedConfig;
use crate::error::HarnessError;
use envs::{Report, TaskName};
use std::fs;
use std::io::Write;
use std::path::{Path, PathBuf};

/// Write `bytes` to `path` atomically: a temporary file in the same directory, flushed
/// to disk, then renamed over `path`. Readers see the old file or the whole new one.
pub fn atomic_write(path: &Path, bytes: &[u8]) -> Result<(), HarnessError> {
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    };
    fs::create_dir_all(dir).map_err(|e| HarnessError::io("creating", dir, e))?;
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let mut tmp = tempfile::Builder::new()
        .prefix(&format!(".{name}."))
        .suffix(".tmp")
        .tempfile_in(dir)
        .map_err(|e| HarnessError::io("creating a temporary file in", dir, e))?;
    tmp.write_all(bytes)
        .and_then(|_| tmp.as_file().sync_all())
        .map_err(|e| HarnessError::io("writing", tmp.path().to_path_buf(), e))?;
    // Temporary files are created private (0600); results are for sharing (a cluster
    // array writes one directory that everybody reads), so make them 0644 first.
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        tmp.as_file()
            .set_permissions(fs::Permissions::from_mode(0o644))
            .map_err(|e| HarnessError::io("setting permissions of", tmp.path().to_path_buf(), e))?;
    }
    tmp.persist(path)
        .map_err(|e| HarnessError::io("renaming a temporary file to", path, e.error))?;
    Ok(())
}

/// `<out>/<task>/<algorithm>`.
pub fn run_dir(out: &Path, task: TaskName, algorithm: Algorithm) -> PathBuf {
    out.join(task.as_str()).join(algorithm.as_str())
}

/// `<dir>/seed-<seed>.csv`.
pub fn run_csv(dir: &Path, seed: u64) -> PathBuf {
    dir.join(format!("seed-{seed}.csv"))
}

/// `<dir>/seed-<seed>.partial.csv`.
pub fn partial_csv(dir: &Path, seed: u64) -> PathBuf {
    dir.join(format!("seed-{seed}.partial.csv"))
}

/// The fixed leading columns of a run CSV; the algorithm's diagnostics follow, named
/// as in [`Report::diagnostics`], in order of first appearance.
pub const BASE_COLUMNS: [&str; 5] = [
    "step",
    "iteration",
    "wall_time_s",
    "average_return",
    "return_sem",
];

/// The CSV text of `reports` (header and one row per report). A diagnostic missing
/// from a report is written as `NaN`.
pub fn csv_text(reports: &[Report]) -> String {
    let columns = diagnostic_columns(reports);
    let mut s = header(&columns);
    for r in reports {
        s.push_str(&row(r, &columns));
    }
    s
}

fn diagnostic_columns(reports: &[Report]) -> Vec<&'static str> {
    let mut cols: Vec<&'static str> = Vec::new();
    for r in reports {
        for (name, _) in &r.diagnostics {
            if !cols.contains(name) {
                cols.push(name);
            }
        }
    }
    cols
}

fn header(diagnostics: &[&str]) -> String {
    let mut all: Vec<&str> = BASE_COLUMNS.to_vec();
    all.extend_from_slice(diagnostics);
    let mut s = all.join(",");
    s.push('\n');
    s
}

fn row(r: &Report, diagnostics: &[&str]) -> String {
    let mut s = format!(
        "{},{},{},{},{}",
        r.step, r.iteration, r.wall_time_s, r.average_return, r.return_sem
    );
    for name in diagnostics {
        let v = r
            .diagnostics
            .iter()
            .find(|(n, _)| n == name)
            .map_or(f64::NAN, |(_, v)| *v);
        s.push_str(&format!(",{v}"));
    }
    s.push('\n');
    s
}

/// `<dir>/seed-<seed>.checkpoint`: the latest checkpoint of a run in progress (learners
/// that save them: the SAC baselines), removed once its CSV is written.
pub fn checkpoint_file(dir: &Path, seed: u64) -> PathBuf {
    dir.join(format!("seed-{seed}.checkpoint"))
}

/// Collects the reports of one run: appends them to the partial CSV as they arrive and
/// writes the final CSV atomically when the run has finished.
///
/// The partial CSV is only a record of an interrupted run: if a write to it fails, the
/// recorder says so once ([`RunRecorder::record`] returns the warning) and goes on with
/// the reports in memory, so a finished run still gets its CSV.
#[derive(Debug)]
pub struct RunRecorder {
    dir: PathBuf,
    seed: u64,
    reports: Vec<Report>,
    columns: Vec<&'static str>,
    partial_failed: bool,
}

impl RunRecorder {
    /// A recorder for seed `seed` in run directory `dir`.
    pub fn new(dir: &Path, seed: u64) -> Self {
        Self {
            dir: dir.to_path_buf(),
            seed,
            reports: Vec::new(),
            columns: Vec::new(),
            partial_failed: false,
        }
    }

    /// The reports so far.
    pub fn reports(&self) -> &[Report] {
        &self.reports
    }

    /// Record one report and append it to the partial CSV. The first failed write
    /// returns a warning naming it; the partial CSV is not touched again after that
    /// (the final CSV is still written by [`RunRecorder::finish`]).
    pub fn record(&mut self, report: &Report) -> Option<String> {
        self.reports.push(report.clone());
        if self.partial_failed {
            return None;
        }
        self.append_partial(report).err().map(|e| {
            self.partial_failed = true;
            format!(
                "{e}; the run goes on and its final CSV is still written at the end, but until then an interruption loses it"
            )
        })
    }

    fn append_partial(&mut self, report: &Report) -> Result<(), HarnessError> {
        let path = partial_csv(&self.dir, self.seed);
        let new_column = report
            .diagnostics
            .iter()
            .any(|(n, _)| !self.columns.contains(n));
        if new_column || self.reports.len() == 1 {
            // (Re)write the whole partial file with the widened header.
            self.columns = diagnostic_columns(&self.reports);
            fs::create_dir_all(&self.dir)
                .map_err(|e| HarnessError::io("creating", &self.dir, e))?;
            fs::write(&path, csv_text(&self.reports))
                .map_err(|e| HarnessError::io("writing", &path, e))?;
        } else {
            let mut f = fs::OpenOptions::new()
                .append(true)
                .open(&path)
                .map_err(|e| HarnessError::io("opening", &path, e))?;
            f.write_all(row(report, &self.columns).as_bytes())
                .map_err(|e| HarnessError::io("appending to", &path, e))?;
        }
        Ok(())
    }

    /// The run has finished: write `seed-<k>.csv` atomically and remove the partial
    /// file. Returns the CSV's path, and a warning if the partial file could not be
    /// removed (the CSV is written all the same; the partial file is then stale).
    pub fn finish(self) -> Result<(PathBuf, Option<String>), HarnessError> {
        if self.reports.is_empty() {
            return Err(HarnessError::RunFailed {
                run: format!("{}/seed-{}", self.dir.display(), self.seed),
                reason: "the learner returned without reporting any evaluation".into(),
            });
        }
        let path = run_csv(&self.dir, self.seed);
        atomic_write(&path, csv_text(&self.reports).as_bytes())?;
        let partial = partial_csv(&self.dir, self.seed);
        let warning = match fs::remove_file(&partial) {
            Ok(()) => None,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => None,
            Err(e) => Some(HarnessError::io("removing", partial, e).to_string()),
        };
        Ok((path, warning))
    }
}

/// `<dir>/seed-<k>.lock`: held (an OS advisory lock) by the process running that seed.
pub fn lock_file(dir: &Path, seed: u64) -> PathBuf {
    dir.join(format!("seed-{seed}.lock"))
}

/// The lock a process holds while it runs one seed in a run directory (see
/// [`RunLock::acquire`]); released, and its file removed, when dropped.
#[derive(Debug)]
pub struct RunLock {
    file: fs::File,
    path: PathBuf,
    /// Whether the file system gave the lock (see [`RunLock::acquire`]).
    locked: bool,
}

impl RunLock {
    /// Take the lock of seed `seed` in `dir`, creating the directory and the lock file.
    /// This is also the check that the directory can be written, before any training.
    ///
    /// A file system without file locks (some cluster mounts: `ENOSYS`, `ENOLCK`,
    /// `EOPNOTSUPP`) gives an unlocked `RunLock` and [`RunLock::warning`] says so: the
    /// run goes on unprotected, as it would have before locks existed.
    ///
    /// # Errors
    /// [`HarnessError::RunInProgress`] if another process holds it; an I/O error if the
    /// file cannot be created.
    pub fn acquire(dir: &Path, seed: u64) -> Result<Self, HarnessError> {
        let path = lock_file(dir, seed);
        fs::create_dir_all(dir).map_err(|e| HarnessError::io("creating", dir, e))?;
        // A few tries: a planner probing the file holds it for an instant, and a lock
        // taken on a file another process has just removed is retaken on the new one.
        for attempt in 0..5 {
            let file = fs::OpenOptions::new()
                .create(true)
                .truncate(false)
                .write(true)
                .open(&path)
                .map_err(|e| HarnessError::io("creating", &path, e))?;
            match file.try_lock() {
                Ok(()) if same_file(&file, &path) => {
                    return Ok(Self {
                        file,
                        path,
                        locked: true,
                    });
                }
                Ok(()) => {}
                Err(fs::TryLockError::WouldBlock) if attempt == 4 => {
                    return Err(HarnessError::RunInProgress {
                        dir: dir.to_path_buf(),
                        lock: path,
                        what: format!("seed {seed} is being run by another process"),
                    });
                }
                Err(fs::TryLockError::WouldBlock) => {}
                Err(fs::TryLockError::Error(e)) if locks_unsupported(&e) => {
                    return Ok(Self {
                        file,
                        path,
                        locked: false,
                    });
                }
                Err(fs::TryLockError::Error(e)) => {
                    return Err(HarnessError::io("locking", &path, e));
                }
            }
            std::thread::sleep(std::time::Duration::from_millis(20));
        }
        Err(HarnessError::RunInProgress {
            dir: dir.to_path_buf(),
            lock: path,
            what: format!("seed {seed}'s lock file keeps being replaced by another process"),
        })
    }

    /// A warning when the file system could not lock.
    pub fn warning(&self) -> Option<String> {
        (!self.locked).then(|| {
            format!(
                "{}: this file system has no file locks; the run goes on, but nothing stops \
                 another process from running this seed or changing this directory's \
                 configuration meanwhile",
                self.path.display()
            )
        })
    }
}

/// Whether `file` (open) is still the file at `path` (not one removed meanwhile).
fn same_file(file: &fs::File, path: &Path) -> bool {
    #[cfg(unix)]
    {
        use std::os::unix::fs::MetadataExt;
        match (file.metadata(), fs::metadata(path)) {
            (Ok(a), Ok(b)) => a.dev() == b.dev() && a.ino() == b.ino(),
            _ => false,
        }
    }
    #[cfg(not(unix))]
    {
        let _ = (file, path);
        true
    }
}

/// Whether a locking error means the file system has no locks at all.
fn locks_unsupported(e: &std::io::Error) -> bool {
    e.kind() == std::io::ErrorKind::Unsupported || matches!(e.raw_os_error(), Some(38 | 37 | 95)) // ENOSYS, ENOLCK, EOPNOTSUPP (Linux)
}

impl Drop for RunLock {
    fn drop(&mut self) {
        // Remove the file while still holding the lock, then release it (a process that
        // opened it meanwhile finds it removed and retries on a new one).
        let _ = fs::remove_file(&self.path);
        if self.locked {
            let _ = self.file.unlock();
        }
    }
}

/// The first lock file in `dir` that a running process holds, if any.
fn held_lock(dir: &Path) -> Result<Option<PathBuf>, HarnessError> {
    let entries = match fs::read_dir(dir) {
        Ok(entries) => entries,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(e) => return Err(HarnessError::io("reading", dir, e)),
    };
    let mut locks: Vec<PathBuf> = entries
        .filter_map(Result::ok)
        .map(|e| e.path())
        .filter(|p| p.extension().is_some_and(|x| x == "lock"))
        .collect();
    locks.sort();
    Ok(locks.into_iter().find(|path| is_held(path)))
}

/// Whether a running process holds the lock file `path` (a file that vanished or cannot
/// be opened is not held by a live run).
pub fn is_held(path: &Path) -> bool {
    fs::File::open(path)
        .is_ok_and(|file| matches!(file.try_lock_shared(), Err(fs::TryLockError::WouldBlock)))
}

/// The CSV files in `dir`: `(finished, partial)`.
fn csv_files(dir: &Path) -> Result<(Vec<PathBuf>, Vec<PathBuf>), HarnessError> {
    let entries = match fs::read_dir(dir) {
        Ok(entries) => entries,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok((vec![], vec![])),
        Err(e) => return Err(HarnessError::io("reading", dir, e)),
    };
    let (mut finished, mut partial) = (Vec::new(), Vec::new());
    for e in entries.filter_map(Result::ok) {
        let name = e.file_name().to_string_lossy().into_owned();
        if name.ends_with(".partial.csv") {
            partial.push(e.path());
        } else if name.ends_with(".csv") {
            finished.push(e.path());
        }
    }
    Ok((finished, partial))
}

/// The checkpoints in `dir` (`seed-<k>.checkpoint`) and the temporary files of
/// checkpoints whose writing was cut off (`.seed-<k>.checkpoint.*.tmp`), or only those of
/// `seed`.
pub fn checkpoint_files(dir: &Path) -> Result<Vec<PathBuf>, HarnessError> {
    checkpoint_files_of(dir, None)
}

fn checkpoint_files_of(dir: &Path, seed: Option<u64>) -> Result<Vec<PathBuf>, HarnessError> {
    let entries = match fs::read_dir(dir) {
        Ok(entries) => entries,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(vec![]),
        Err(e) => return Err(HarnessError::io("reading", dir, e)),
    };
    let of_seed = |name: &str| -> bool {
        let Some(rest) = name.strip_prefix("seed-") else {
            return false;
        };
        let Some((k, tail)) = rest.split_once('.') else {
            return false;
        };
        let tail_ok =
            tail == "checkpoint" || (tail.starts_with("checkpoint.") && tail.ends_with(".tmp"));
        tail_ok && k.parse::<u64>().is_ok_and(|k| seed.is_none_or(|s| s == k))
    };
    let mut out: Vec<PathBuf> = entries
        .filter_map(Result::ok)
        .filter(|e| {
            let name = e.file_name().to_string_lossy().into_owned();
            of_seed(name.strip_prefix('.').unwrap_or(&name))
        })
        .map(|e| e.path())
        .collect();
    out.sort();
    Ok(out)
}

/// Remove what interrupted writes of seed `seed`'s checkpoints left in `dir` (temporary
/// files, each up to the checkpoint's size); call it holding the seed's [`RunLock`].
pub fn remove_stale_checkpoint_temporaries(dir: &Path, seed: u64) -> Result<(), HarnessError> {
    for p in checkpoint_files_of(dir, Some(seed))? {
        if p.extension().is_some_and(|x| x == "tmp") {
            fs::remove_file(&p).map_err(|e| HarnessError::io("removing", &p, e))?;
        }
    }
    Ok(())
}

/// The first difference between two configurations, ignoring provenance and, unless
/// `with_algorithm`, the algorithm table.
pub fn config_difference(
    there: &ResolvedConfig,
    now: &ResolvedConfig,
    with_algorithm: bool,
) -> Option<String> {
    let (a, b) = (&there.run, &now.run);
    if a.algorithm != b.algorithm {
        return Some(format!(
            "algorithm {} there, {} now",
            a.algorithm, b.algorithm
        ));
    }
    if a.task != b.task {
        return Some(format!("task {} there, {} now", a.task, b.task));
    }
    // The preset is only where the settings started: the resolved algorithm table below
    // is what the runs ran, so `--preset quick` and `--preset default` that resolve alike
    // are the same configuration.
    if a.budget != b.budget {
        return Some(format!("budget {} there, {} now", a.budget, b.budget));
    }
    // Only this task's options: another task's (from a sweep's shared `--set task.…`)
    // change nothing here.
    let (x, y) = (
        there.task_options.for_task(b.task),
        now.task_options.for_task(b.task),
    );
    if x != y {
        let table = |o: &envs::TaskOptions| toml::Table::try_from(o).unwrap_or_default();
        return Some(
            table_difference(&table(&x), &table(&y), "task_options")
                .unwrap_or_else(|| format!("task options {x:?} there, {y:?} now")),
        );
    }
    if with_algorithm {
        // The budget is compared above; the algorithm's own budget field holds the preset
        // default in directories written before it was set to the run's budget.
        let skipped: Vec<Vec<String>> = std::iter::once(b.algorithm.budget_key())
            .chain(b.algorithm.result_neutral_keys().iter().copied())
            .map(|key| key.iter().map(|k| k.to_string()).collect())
            .collect();
        let compared = |t: &toml::Table| {
            let mut t = t.clone();
            for key in &skipped {
                crate::config::remove_path(&mut t, key);
            }
            t
        };
        return table_difference(
            &compared(&there.algorithm),
            &compared(&now.algorithm),
            "algorithm",
        );
    }
    None
}

/// Equality of two settings, where a NaN equals a NaN (a setting is the same setting
/// whatever its value).
fn same_value(x: Option<&toml::Value>, y: Option<&toml::Value>) -> bool {
    use toml::Value;
    match (x, y) {
        (Some(Value::Float(a)), Some(Value::Float(b))) => a == b || (a.is_nan() && b.is_nan()),
        (Some(Value::Array(a)), Some(Value::Array(b))) => {
            a.len() == b.len() && a.iter().zip(b).all(|(a, b)| same_value(Some(a), Some(b)))
        }
        (Some(Value::Table(a)), Some(Value::Table(b))) => {
            a.len() == b.len() && a.iter().all(|(k, v)| same_value(Some(v), b.get(k)))
        }
        _ => x == y,
    }
}

fn table_difference(a: &toml::Table, b: &toml::Table, prefix: &str) -> Option<String> {
    let mut keys: Vec<&String> = a.keys().chain(b.keys()).collect();
    keys.sort();
    keys.dedup();
    for k in keys {
        let key = format!("{prefix}.{k}");
        match (a.get(k), b.get(k)) {
            (Some(toml::Value::Table(x)), Some(toml::Value::Table(y))) => {
                if let Some(d) = table_difference(x, y, &key) {
                    return Some(d);
                }
            }
            (x, y) if !same_value(x, y) => {
                let show =
                    |v: Option<&toml::Value>| v.map_or("unset".to_string(), |v| v.to_string());
                return Some(format!("{key} = {} there, {} now", show(x), show(y)));
            }
            _ => {}
        }
    }
    None
}

/// Whether `dir`'s `config.toml` is `config` (provenance aside): a run there keeps its
/// checkpoints and partial files.
pub fn holds_config(dir: &Path, config: &ResolvedConfig) -> bool {
    matches!(read_run_config(dir), Ok(Some(there)) if config_difference(&there, config, true).is_none())
}

/// How far [`prepare_run_dir`] goes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DirCheck {
    /// Compare only the learner-independent part (run section, task options), before the
    /// learners resolve their configurations; write nothing.
    Preliminary,
    /// Compare the whole configuration and look for a run in progress; write nothing
    /// (a dry run, and a sweep's check of every directory before it writes any).
    Full,
    /// As [`DirCheck::Full`], then write `config.toml` and, where the configuration
    /// changed, remove the old configuration's partial files.
    Write,
}

/// Make sure `dir` may receive results of `config`, and (with [`DirCheck::Write`]) write
/// its `config.toml`.
///
/// * no `config.toml` and no CSV: write it;
/// * an equal `config.toml` (provenance aside): keep the existing file;
/// * a different one (or CSVs without any `config.toml`): if the directory holds a
///   finished CSV, [`HarnessError::ConfigConflict`]; if a process is running a seed
///   there ([`RunLock`]), [`HarnessError::RunInProgress`]; otherwise no results are at
///   stake: the file is replaced and the interrupted runs' partial CSVs (and belief
///   paths) of the old configuration are removed (they would be redone from the
///   start anyway). A dry run ([`DirCheck::Full`]) only says that it would.
///
/// Returns a note when the existing results came from another build, or when partial
/// results of the old configuration are (or would be) removed.
pub fn prepare_run_dir(
    dir: &Path,
    config: &ResolvedConfig,
    mode: DirCheck,
) -> Result<Option<String>, HarnessError> {
    let path = dir.join("config.toml");
    let existing = read_run_config(dir)?;
    let conflict = match &existing {
        Some(there) => config_difference(there, config, mode != DirCheck::Preliminary),
        None => Some("it has no config.toml".to_string()),
    };
    if let Some(detail) = conflict {
        let (finished, partial) = csv_files(dir)?;
        if !finished.is_empty() {
            return Err(HarnessError::ConfigConflict {
                dir: dir.to_path_buf(),
                detail: if existing.is_some() {
                    detail
                } else {
                    "it has CSVs but no config.toml".into()
                },
            });
        }
        if mode == DirCheck::Preliminary {
            return Ok(None);
        }
        if let Some(lock) = held_lock(dir)? {
            return Err(HarnessError::RunInProgress {
                dir: dir.to_path_buf(),
                lock,
                what: format!("it runs a different configuration ({detail})"),
            });
        }
        // No run has finished here: every belief path and checkpoint is an interrupted
        // run's (a checkpoint of the old configuration must not be resumed under the new).
        let partial_beliefs = belief_files(dir)?;
        let checkpoints = checkpoint_files(dir)?;
        let removed = partial.len() + partial_beliefs.len() + checkpoints.len();
        let note = |verb: &str| {
            (removed > 0).then(|| {
                format!(
                    "{}: the configuration changed ({detail}); {verb} {} file(s) of interrupted runs (partial CSVs, belief paths, checkpoints)",
                    dir.display(),
                    removed
                )
            })
        };
        if mode == DirCheck::Full {
            return Ok(note("would remove"));
        }
        for p in partial.iter().chain(&partial_beliefs).chain(&checkpoints) {
            fs::remove_file(p).map_err(|e| HarnessError::io("removing", p, e))?;
        }
        atomic_write(&path, config.to_toml()?.as_bytes())?;
        return Ok(note("removed"));
    }
    Ok(existing.and_then(|there| {
        (there.provenance != config.provenance).then(|| {
            format!(
                "{}: existing results were made by harness {} at revision {}, this is {} at {}",
                dir.display(),
                there.provenance.harness_version,
                there.provenance.git_revision,
                config.provenance.harness_version,
                config.provenance.git_revision
            )
        })
    }))
}

/// The `config.toml` of run directory `dir`, `None` if it has none (or does not exist);
/// a clear error if `dir` (or a folder above it) is a file.
pub fn read_run_config(dir: &Path) -> Result<Option<ResolvedConfig>, HarnessError> {
    let path = dir.join("config.toml");
    match fs::read_to_string(&path) {
        Ok(text) => Ok(Some(ResolvedConfig::from_toml(&text, &path)?)),
        Err(e) if e.kind() == std::io::ErrorKind::NotADirectory => Err(not_a_directory(dir)),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            if dir.exists() && !dir.is_dir() {
                return Err(not_a_directory(dir));
            }
            Ok(None)
        }
        Err(e) => Err(HarnessError::io("reading", &path, e)),
    }
}

/// An error naming the first folder of `dir` (or `dir` itself) that exists and is not
/// a directory, `flag` the option that gave it; `Ok` if there is none (`dir` may not
/// exist yet).
pub fn check_directory_path(dir: &Path, flag: &str) -> Result<(), HarnessError> {
    check_no_file_above(dir, flag)?;
    check_writable(dir, flag)
}

/// The first half of [`check_directory_path`]: no folder of `dir` is a file.
pub fn check_no_file_above(dir: &Path, flag: &str) -> Result<(), HarnessError> {
    if let Some(file) = dir
        .ancestors()
        .filter(|a| !a.as_os_str().is_empty())
        .filter(|a| a.exists() && !a.is_dir())
        .last()
    {
        return Err(HarnessError::BadPath {
            path: file.to_path_buf(),
            reason: format!("is a file, not a directory (check {flag})"),
        });
    }
    Ok(())
}

/// The second half of [`check_directory_path`]: the deepest folder of `dir` that exists
/// lets this process create entries in it (checked without writing anything).
pub fn check_writable(dir: &Path, flag: &str) -> Result<(), HarnessError> {
    let existing = dir
        .ancestors()
        .map(|a| {
            if a.as_os_str().is_empty() {
                Path::new(".")
            } else {
                a
            }
        })
        .find(|a| a.is_dir());
    if let Some(existing) = existing
        && !may_create_in(existing)
    {
        return Err(HarnessError::BadPath {
            path: existing.to_path_buf(),
            reason: format!(
                "is not writable by this user, so nothing can be written below it (check {flag})"
            ),
        });
    }
    Ok(())
}

/// Whether this process may create files in the directory `dir` (`faccessat(2)` for
/// write and search permission with the effective ids: root's rights and capabilities
/// count, and a read-only mount refuses).
fn may_create_in(dir: &Path) -> bool {
    use std::os::unix::ffi::OsStrExt;
    let Ok(c) = std::ffi::CString::new(dir.as_os_str().as_bytes()) else {
        return true; // a path with a NUL byte fails later, with the OS's own message
    };
    // SAFETY: `c` is a valid NUL-terminated string that outlives the call; `faccessat`
    // only reads it.
    unsafe {
        libc::faccessat(
            libc::AT_FDCWD,
            c.as_ptr(),
            libc::W_OK | libc::X_OK,
            libc::AT_EACCESS,
        ) == 0
    }
}

fn not_a_directory(dir: &Path) -> HarnessError {
    // The first component of `dir` that exists and is not a directory: usually `--out`.
    check_no_file_above(dir, "--out")
        .err()
        .unwrap_or_else(|| HarnessError::BadPath {
            path: dir.to_path_buf(),
            reason: "is not a directory (check --out)".into(),
        })
}

/// Every belief path (`beliefs/seed-<k>/*.csv`, partial or final) under a run directory.
/// Where no run has finished, all of them were left by interrupted runs (one killed
/// between writing its final belief path and its CSV leaves a final one).
fn belief_files(dir: &Path) -> Result<Vec<PathBuf>, HarnessError> {
    let root = dir.join("beliefs");
    let seeds = match fs::read_dir(&root) {
        Ok(entries) => entries,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(vec![]),
        Err(e) => return Err(HarnessError::io("reading", &root, e)),
    };
    let mut out = Vec::new();
    for seed in seeds.filter_map(Result::ok) {
        let Ok(files) = fs::read_dir(seed.path()) else {
            continue;
        };
        out.extend(
            files
                .filter_map(Result::ok)
                .map(|f| f.path())
                .filter(|p| p.extension().is_some_and(|x| x == "csv")),
        );
    }
    out.sort();
    Ok(out)
}

/// A CSV of numbers with named columns.
#[derive(Debug, Clone, PartialEq)]
pub struct NumericTable {
    /// The file it came from.
    pub path: PathBuf,
    /// Column names.
    pub headers: Vec<String>,
    /// Rows, one value per column.
    pub rows: Vec<Vec<f64>>,
}

impl NumericTable {
    /// Read a CSV whose every field is a number (`NaN` allowed). Headers are trimmed.
    pub fn read(path: &Path) -> Result<Self, HarnessError> {
        let bad = |reason: String| HarnessError::BadCsv {
            path: path.to_path_buf(),
            reason,
        };
        let mut rdr = csv::ReaderBuilder::new()
            .trim(csv::Trim::All)
            .from_path(path)
            .map_err(|e| bad(e.to_string()))?;
        let headers: Vec<String> = rdr
            .headers()
            .map_err(|e| bad(e.to_string()))?
            .iter()
            .map(str::to_string)
            .collect();
        let mut rows = Vec::new();
        for (i, rec) in rdr.records().enumerate() {
            let rec = rec.map_err(|e| bad(e.to_string()))?;
            let row = rec
                .iter()
                .enumerate()
                .map(|(j, f)| {
                    f.parse::<f64>().map_err(|_| {
                        bad(format!(
                            "row {}, column `{}`: `{f}` is not a number",
                            i + 2,
                            headers.get(j).map_or("?", |h| h.as_str())
                        ))
                    })
                })
                .collect::<Result<Vec<f64>, _>>()?;
            rows.push(row);
        }
        Ok(Self {
            path: path.to_path_buf(),
            headers,
            rows,
        })
    }

    /// The column called `name`, or an error naming the columns that exist.
    pub fn column(&self, name: &str) -> Result<Vec<f64>, HarnessError> {
        let j =
            self.headers
                .iter()
                .position(|h| h == name)
                .ok_or_else(|| HarnessError::BadCsv {
                    path: self.path.clone(),
                    reason: format!(
                        "no column `{name}`; its columns are: {}",
                        self.headers.join(", ")
                    ),
                })?;
        Ok(self.rows.iter().map(|r| r[j]).collect())
    }

    /// Whether a column called `name` exists.
    pub fn has(&self, name: &str) -> bool {
        self.headers.iter().any(|h| h == name)
    }
}

/// One finished run found on disk.
#[derive(Debug, Clone, PartialEq)]
pub struct RunFile {
    /// The task directory's name.
    pub task: String,
    /// The algorithm directory's name.
    pub algorithm: String,
    /// The seed from the file name.
    pub seed: u64,
    /// The CSV.
    pub path: PathBuf,
}

fn order_key<T: Copy + PartialEq>(all: &[T], name: &str, as_str: fn(T) -> &'static str) -> usize {
    all.iter()
        .position(|&x| as_str(x) == name)
        .unwrap_or(all.len())
}

/// Every `<dir>/<task>/<algorithm>/seed-<k>.csv`, ordered by task (paper order, then
/// unknown names alphabetically), algorithm (P3O first) and seed.
pub fn discover_runs(dir: &Path) -> Result<Vec<RunFile>, HarnessError> {
    Ok(discover(dir)?.0)
}

/// The `seed-<k>.partial.csv` files of unfinished runs below `dir` (as
/// `<task>/<algorithm>/seed-<k>`), which the figures leave out.
pub fn unfinished_runs(dir: &Path) -> Result<Vec<String>, HarnessError> {
    Ok(discover(dir)?.1)
}

fn discover(dir: &Path) -> Result<(Vec<RunFile>, Vec<String>), HarnessError> {
    let list = |d: &Path| -> Result<Vec<PathBuf>, HarnessError> {
        let mut v: Vec<PathBuf> = fs::read_dir(d)
            .map_err(|e| HarnessError::io("reading", d, e))?
            .filter_map(Result::ok)
            .map(|e| e.path())
            .collect();
        v.sort();
        Ok(v)
    };
    let mut runs = Vec::new();
    let mut unfinished = Vec::new();
    for task_dir in list(dir)?.into_iter().filter(|p| p.is_dir()) {
        for algo_dir in list(&task_dir)?.into_iter().filter(|p| p.is_dir()) {
            for file in list(&algo_dir)? {
                let name = file.file_name().map(|n| n.to_string_lossy().into_owned());
                if let Some(stem) = name.as_deref().and_then(|n| n.strip_suffix(".partial.csv"))
                    && !algo_dir.join(format!("{stem}.csv")).exists()
                {
                    let rel = algo_dir.strip_prefix(dir).unwrap_or(&algo_dir);
                    unfinished.push(format!("{}/{stem}", rel.display()));
                    continue;
                }
                let seed = name
                    .as_deref()
                    .and_then(|n| n.strip_prefix("seed-"))
                    .and_then(|n| n.strip_suffix(".csv"))
                    .and_then(|n| n.parse::<u64>().ok());
                if let Some(seed) = seed {
                    let dir_name = |p: &Path| {
                        p.file_name()
                            .map(|n| n.to_string_lossy().into_owned())
                            .unwrap_or_default()
                    };
                    runs.push(RunFile {
                        task: dir_name(&task_dir),
                        algorithm: dir_name(&algo_dir),
                        seed,
                        path: file.clone(),
                    });
                }
            }
        }
    }
    runs.sort_by(|a, b| {
        let ka = (
            order_key(&TaskName::ALL, &a.task, TaskName::as_str),
            &a.task,
            order_key(&Algorithm::ALL, &a.algorithm, Algorithm::as_str),
            &a.algorithm,
            a.seed,
        );
        let kb = (
            order_key(&TaskName::ALL, &b.task, TaskName::as_str),
            &b.task,
            order_key(&Algorithm::ALL, &b.algorithm, Algorithm::as_str),
            &b.algorithm,
            b.seed,
        );
        ka.cmp(&kb)
    });
    Ok((runs, unfinished))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// What makes two configurations of a run directory differ: not the preset's name, a
    /// NaN against a NaN, another task's options or the baselines' evaluation overlap; a
    /// real difference is named by its key.
    #[test]
    fn configurations_differ_only_where_the_runs_would() {
        use crate::config::{Preset, Provenance, ResolvedConfig, RunSection};
        use envs::TaskOptions;
        let config =
            |preset: Preset, task: TaskName, options: TaskOptions, sac: &str| ResolvedConfig {
                run: RunSection {
                    algorithm: Algorithm::Slac,
                    task,
                    preset,
                    budget: 1000,
                },
                task_options: options,
                algorithm: toml::from_str(sac).unwrap(),
                provenance: Provenance::current(),
            };
        let trapezoidal = {
            let mut o = TaskOptions::default();
            o.light_dark.dynamics = envs::tasks::LightDarkDynamics::Trapezoidal;
            o
        };
        let base = "batch_size = 16\n[sac]\nalpha = nan\noverlap_evaluation = false\n";
        let there = config(
            Preset::Paper,
            TaskName::Pendulum,
            TaskOptions::default(),
            base,
        );
        let same = [
            config(
                Preset::Default,
                TaskName::Pendulum,
                TaskOptions::default(),
                base,
            ),
            config(Preset::Paper, TaskName::Pendulum, trapezoidal, base),
            config(
                Preset::Paper,
                TaskName::Pendulum,
                TaskOptions::default(),
                "batch_size = 16\n[sac]\nalpha = nan\noverlap_evaluation = true\n",
            ),
        ];
        for now in &same {
            assert_eq!(config_difference(&there, now, true), None, "{now:?}");
        }
        let differ = |now: &ResolvedConfig| config_difference(&there, now, true).unwrap();
        let alpha = config(
            Preset::Paper,
            TaskName::Pendulum,
            TaskOptions::default(),
            "batch_size = 16\n[sac]\nalpha = 0.2\n",
        );
        assert_eq!(differ(&alpha), "algorithm.sac.alpha = nan there, 0.2 now");
        let ld = |options| config(Preset::Paper, TaskName::LightDark2d, options, base);
        assert_eq!(
            config_difference(&ld(TaskOptions::default()), &ld(trapezoidal), true).unwrap(),
            "task_options.light_dark.dynamics = \"reference\" there, \"trapezoidal\" now"
        );
    }

    /// A seed's cut-off checkpoint writes go; its checkpoint, other seeds' files and
    /// look-alikes stay.
    #[test]
    fn stale_checkpoint_temporaries_of_one_seed_are_removed() {
        let dir = tempfile::tempdir().unwrap();
        let names = [
            "seed-1.checkpoint",
            ".seed-1.checkpoint.x1Y2z3.tmp",
            ".seed-12.checkpoint.a.tmp",
            ".seed-2.checkpoint.b.tmp",
            "seed-1.partial.csv",
            ".seed-1.csv.c.tmp",
        ];
        for n in names {
            fs::write(dir.path().join(n), "x").unwrap();
        }
        let all: Vec<String> = checkpoint_files(dir.path())
            .unwrap()
            .iter()
            .map(|p| p.file_name().unwrap().to_string_lossy().into_owned())
            .collect();
        assert_eq!(
            all,
            [
                ".seed-1.checkpoint.x1Y2z3.tmp",
                ".seed-12.checkpoint.a.tmp",
                ".seed-2.checkpoint.b.tmp",
                "seed-1.checkpoint"
            ]
        );
        remove_stale_checkpoint_temporaries(dir.path(), 1).unwrap();
        for n in names {
            let gone = n == ".seed-1.checkpoint.x1Y2z3.tmp";
            assert_eq!(!dir.path().join(n).exists(), gone, "{n}");
        }
    }

    fn report(step: u64, ret: f64, diag: Vec<(&'static str, f64)>) -> Report {
        Report {
            step,
            iteration: step / 10,
            wall_time_s: 0.5,
            average_return: ret,
            return_sem: 0.25,
            diagnostics: diag,
            evaluation: None,
        }
    }

    #[test]
    fn atomic_write_replaces_whole_file_and_leaves_no_temporaries() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("sub").join("a.txt");
        atomic_write(&p, b"first").unwrap();
        atomic_write(&p, b"second, longer").unwrap();
        assert_eq!(fs::read_to_string(&p).unwrap(), "second, longer");
        let names: Vec<_> = fs::read_dir(p.parent().unwrap())
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        assert_eq!(names, vec!["a.txt".to_string()]);
        #[cfg(unix)]
        {
            use std::os::unix::fs::PermissionsExt;
            let mode = fs::metadata(&p).unwrap().permissions().mode() & 0o777;
            assert_eq!(mode, 0o644, "results are readable by others");
        }
    }

    #[test]
    fn recorder_writes_csv_only_when_finished() {
        let dir = tempfile::tempdir().unwrap();
        let mut rec = RunRecorder::new(dir.path(), 3);
        rec.record(&report(0, -10.0, vec![("log_z", 1.5)]));
        rec.record(&report(10, -5.0, vec![("log_z", 2.0), ("loss", 0.1)]));
        rec.record(&report(20, -4.0, vec![("loss", 0.2)]));
        assert!(!run_csv(dir.path(), 3).exists());
        let partial = fs::read_to_string(partial_csv(dir.path(), 3)).unwrap();
        assert_eq!(partial.lines().count(), 4);
        assert!(
            partial
                .starts_with("step,iteration,wall_time_s,average_return,return_sem,log_z,loss\n")
        );
        let (path, warning) = rec.finish().unwrap();
        assert_eq!(warning, None);
        assert!(!partial_csv(dir.path(), 3).exists());
        let text = fs::read_to_string(&path).unwrap();
        assert_eq!(
            text,
            "step,iteration,wall_time_s,average_return,return_sem,log_z,loss\n\
             0,0,0.5,-10,0.25,1.5,NaN\n10,1,0.5,-5,0.25,2,0.1\n20,2,0.5,-4,0.25,NaN,0.2\n"
        );
        let t = NumericTable::read(&path).unwrap();
        assert_eq!(t.column("average_return").unwrap(), vec![-10.0, -5.0, -4.0]);
        assert!(t.column("log_z").unwrap()[2].is_nan());
        assert!(t.column("nope").unwrap_err().to_string().contains("log_z"));
    }

    /// A partial CSV that cannot be written costs only the record of an interruption:
    /// one warning, and the finished run still gets its CSV with every report.
    #[test]
    fn a_failed_partial_write_still_gives_the_final_csv() {
        let dir = tempfile::tempdir().unwrap();
        // A directory where the partial file should be makes every write to it fail.
        fs::create_dir(partial_csv(dir.path(), 3)).unwrap();
        let mut rec = RunRecorder::new(dir.path(), 3);
        let warning = rec.record(&report(0, -10.0, vec![]));
        assert!(
            warning
                .as_deref()
                .is_some_and(|w| w.contains("seed-3.partial.csv") && w.contains("final CSV")),
            "{warning:?}"
        );
        assert_eq!(rec.record(&report(10, -5.0, vec![])), None, "warned once");
        // The blocking directory cannot be removed as a file either: a warning, and the
        // CSV is written.
        let (path, warning) = rec.finish().unwrap();
        assert!(warning.is_some_and(|w| w.contains("removing")));
        let t = NumericTable::read(&path).unwrap();
        assert_eq!(t.column("average_return").unwrap(), vec![-10.0, -5.0]);
    }

    #[test]
    fn discovery_orders_runs_and_ignores_partials() {
        let dir = tempfile::tempdir().unwrap();
        for (task, algo, file) in [
            ("pendulum", "slac", "seed-10.csv"),
            ("pendulum", "slac", "seed-2.csv"),
            ("pendulum", "p3o", "seed-0.csv"),
            ("light-dark-2d", "dvrl", "seed-0.csv"),
            ("pendulum", "p3o", "seed-1.partial.csv"),
        ] {
            let d = dir.path().join(task).join(algo);
            fs::create_dir_all(&d).unwrap();
            fs::write(d.join(file), "step,average_return\n0,1\n").unwrap();
        }
        let runs = discover_runs(dir.path()).unwrap();
        let got: Vec<_> = runs
            .iter()
            .map(|r| format!("{}/{}/{}", r.task, r.algorithm, r.seed))
            .collect();
        assert_eq!(
            got,
            [
                "light-dark-2d/dvrl/0",
                "pendulum/p3o/0",
                "pendulum/slac/2",
                "pendulum/slac/10"
            ]
        );
    }
}
