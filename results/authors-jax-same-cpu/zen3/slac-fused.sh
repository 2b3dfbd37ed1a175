#!/bin/bash
# SLAC after the hand-written gradient step: the authors' SLAC driver against ours with
# `gradients = "fused"` (the default) and with `gradients = "autodiff"`, in the order
# authors, fused, autodiff, autodiff, fused, authors per round (ROUNDS, default "1 2 3 4":
# halves <r>a, <r>b). Logs and bench directories go to $OUT (lib.sh); `python3
# summarise.py slac-fused-<commit>` pairs them once copied to slac-fused-<commit>/logs and
# slac-fused-<commit>/ours (the autodiff runs as ours-slac-auto-<half>).
source "$(dirname "$0")/lib.sh"
mkdir -p $OUT
for r in ${ROUNDS:-1 2 3 4}; do
  authors_run slac-${r}a $(baseline_driver slac)
  ours_run slac-${r}a --algos slac --envs light-dark-2d
  ours_run slac-auto-${r}a --algos slac --envs light-dark-2d --set slac.gradients=autodiff
  ours_run slac-auto-${r}b --algos slac --envs light-dark-2d --set slac.gradients=autodiff
  ours_run slac-${r}b --algos slac --envs light-dark-2d
  authors_run slac-${r}b $(baseline_driver slac)
done
echo done > $OUT/DONE
