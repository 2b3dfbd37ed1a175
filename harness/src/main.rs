//! The `harness` binary: parse the command line, run it, map errors to exit codes
//! (2 for bad input, 1 for failures while running).

use clap::Parser;
use std::process::ExitCode;

/// mimalloc instead of the system allocator. The networks allocate and free a tensor per
/// operation; with glibc's malloc the large ones (a 1024-row planner or evaluation batch
/// is ~1 MB) go back to the kernel and return as fresh zeroed pages, and DualSMC's
/// collection spent more time in page faults than in its critic passes (3.7 M faults in
/// 600 steps; 17 k with mimalloc, task-clock −37 %).
#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

fn main() -> ExitCode {
    // Output into a closed pipe (`harness list | head -1`) ends the process quietly, as
    // it does other Unix tools, instead of a panic per print (Rust ignores SIGPIPE).
    // SAFETY: setting a signal's disposition to its default, before any thread starts.
    #[cfg(unix)]
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
    let cli = harness::cli::Cli::parse();
    // Ctrl-C and SIGTERM print what finished, what stopped and how to go on.
    if let Err(e) = harness::interrupt::install() {
        eprintln!("warning: no message on Ctrl-C or SIGTERM ({e}); they still stop the harness");
    }
    // Subnormal floats flushed to zero for all the work and every thread it starts
    // (`p3o::nets::denormals`; `P3O_KEEP_DENORMALS=1` keeps them).
    match p3o::nets::denormals::with_denormals_flushed(|| harness::cli::run(cli)) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::from(if e.is_usage() { 2 } else { 1 })
        }
    }
}
