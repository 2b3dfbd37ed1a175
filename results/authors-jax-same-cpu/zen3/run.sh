#!/bin/bash
# Interleaved same-CPU timing: the authors' baseline drivers against ours (harness bench),
# authors-ours-ours-authors per round (ROUNDS="2 3 4" gave halves 2a..4b; round 1 ran as
# halves 1 and 2). ALGOS picks the methods (all three by default).
source "$(dirname "$0")/lib.sh"
for r in ${ROUNDS:-1}; do for algo in ${ALGOS:-dvrl dualsmc slac}; do
  authors_run $algo-${r}a $(baseline_driver $algo); ours_run $algo-${r}a --algos $algo --envs light-dark-2d
  ours_run $algo-${r}b --algos $algo --envs light-dark-2d; authors_run $algo-${r}b $(baseline_driver $algo)
done; done
echo done > $OUT/DONE
