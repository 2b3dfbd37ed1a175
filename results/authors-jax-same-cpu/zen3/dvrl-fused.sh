#!/bin/bash
# DVRL after the hand-written gradient step: the authors' DVRL driver against ours with
# `gradients = "fused"` (the default) and with `gradients = "autodiff"`, in the order
# authors, fused, autodiff, autodiff, fused, authors per round (ROUNDS, default "1 2 3 4":
# halves <r>a, <r>b). Logs and bench directories go to $OUT (lib.sh); `python3
# summarise.py fused-<commit>` pairs them once copied to fused-<commit>/logs and
# fused-<commit>/ours (the autodiff runs as ours-dvrl-auto-<half>). Run at 2e755c4
# (OUT=/tmp/ab-fused) and at 1e80667 (OUT=/tmp/ab-fused2).
source "$(dirname "$0")/lib.sh"
mkdir -p $OUT
for r in ${ROUNDS:-1 2 3 4}; do
  authors_run dvrl-${r}a $(baseline_driver dvrl)
  ours_run dvrl-${r}a --algos dvrl --envs light-dark-2d
  ours_run dvrl-auto-${r}a --algos dvrl --envs light-dark-2d --set dvrl.gradients=autodiff
  ours_run dvrl-auto-${r}b --algos dvrl --envs light-dark-2d --set dvrl.gradients=autodiff
  ours_run dvrl-${r}b --algos dvrl --envs light-dark-2d
  authors_run dvrl-${r}b $(baseline_driver dvrl)
done
echo done > $OUT/DONE
