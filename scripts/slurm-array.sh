#!/usr/bin/env bash
# One shard of a harness sweep per Slurm array task. All tasks share the output
# directory: each writes only its own runs' CSVs (atomically), the per-(task, algorithm)
# config.toml files are identical across shards, and a resubmitted array skips the
# runs that already have a CSV. Merge = nothing to do; run `harness figures OUT` after.
# A task that hits its time limit gets SIGTERM: the harness then writes to the task's
# log which runs finished and which it stopped, and ends by that signal; resubmitting
# the same array trains only the stopped and unstarted runs, each stopped one from its
# latest checkpoint (saved at most every --checkpoint-every minutes, 10 by default; a
# baseline's is about its replay buffer's size: 660 MB for DVRL at a 500k buffer).
#
#   sbatch --array=0-49 scripts/slurm-array.sh results/paper \
#       --algos all --envs light-dark-2d,triangulation,pendulum,cartpole \
#       --seeds 0..10 --preset paper
#
# The first argument is the output directory; everything after it goes to
# `harness sweep` unchanged (do not pass --shard or --out); shards do not draw figures. Set HARNESS to the binary
# (default: target/release/harness) and JOBS for runs in parallel per array task.
#SBATCH --job-name=p3o-sweep
#SBATCH --cpus-per-task=4
#SBATCH --mem=8G
#SBATCH --time=24:00:00
#SBATCH --output=slurm-%A_%a.out
set -euo pipefail

if [[ $# -lt 1 ]]; then
    echo "usage: sbatch --array=0-(N-1) $0 OUT [harness sweep options...]" >&2
    exit 2
fi
out=$1
shift

: "${SLURM_ARRAY_TASK_ID:?run this under 'sbatch --array=...' (SLURM_ARRAY_TASK_ID is unset)}"
count=${SLURM_ARRAY_TASK_COUNT:?SLURM_ARRAY_TASK_COUNT is unset}
index=$((SLURM_ARRAY_TASK_ID - ${SLURM_ARRAY_TASK_MIN:-0}))
harness=${HARNESS:-target/release/harness}
jobs=${JOBS:-${SLURM_CPUS_PER_TASK:-1}}

echo "shard ${index}/${count} on $(hostname), harness: ${harness}"
exec "${harness}" sweep "$@" --shard "${index}/${count}" --jobs "${jobs}" --out "${out}" --quiet --no-figures
