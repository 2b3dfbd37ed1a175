//! Embed the git revision as `P3O_GIT_REVISION` (unless the environment already sets
//! it, e.g. for a build from a source tarball); `unknown` when git is unavailable.

use std::process::Command;

fn git(args: &[&str]) -> Option<String> {
    let out = Command::new("git").args(args).output().ok()?;
    if !out.status.success() {
        return None;
    }
    let s = String::from_utf8(out.stdout).ok()?.trim().to_string();
    (!s.is_empty()).then_some(s)
}

fn main() {
    println!("cargo:rerun-if-env-changed=P3O_GIT_REVISION");
    if std::env::var_os("P3O_GIT_REVISION").is_some() {
        return;
    }
    let rev = git(&["describe", "--always", "--dirty", "--abbrev=12"])
        .unwrap_or_else(|| "unknown".into());
    println!("cargo:rustc-env=P3O_GIT_REVISION={rev}");
    // Ask git again whenever the code this binary is built from changes, so `--dirty`
    // is the tree's state at this build, not at the last one: the sources and manifests
    // of every crate it contains (these changes rebuild it anyway).
    for p in [
        "src",
        "Cargo.toml",
        "../envs/src",
        "../envs/Cargo.toml",
        "../p3o/src",
        "../p3o/Cargo.toml",
        "../baselines/src",
        "../baselines/Cargo.toml",
        "../workspace-hack/Cargo.toml",
        "../Cargo.toml",
        "../Cargo.lock",
    ] {
        println!("cargo:rerun-if-changed={p}");
    }
    // And when HEAD moves (works in worktrees too: ask git where the files are). Only
    // files that exist are named: cargo takes a missing one as changed at every build
    // (a clone whose refs were never packed has no packed-refs), and a branch whose
    // loose ref is packed later loses that file, which is a change cargo sees.
    let branch = git(&["symbolic-ref", "-q", "HEAD"]);
    for p in ["HEAD", "packed-refs"].into_iter().chain(branch.as_deref()) {
        if let Some(path) = git(&["rev-parse", "--git-path", p])
            && std::path::Path::new(&path).exists()
        {
            println!("cargo:rerun-if-changed={path}");
        }
    }
}
