#!/bin/bash
# DVRL only, after the in-place, vectorised Adam (ae67bcd): the authors' DVRL driver
# against ours, authors-ours-ours-authors per round (ROUNDS, default "1 2 3 4": halves
# 1a..4b). Logs and bench directories go to $OUT (lib.sh); `python3 summarise.py
# adam-ae67bcd` pairs them once copied to adam-ae67bcd/logs and adam-ae67bcd/ours.
source "$(dirname "$0")/lib.sh"
mkdir -p $OUT
for r in ${ROUNDS:-1 2 3 4}; do
  authors_run dvrl-${r}a $(baseline_driver dvrl); ours_run dvrl-${r}a --algos dvrl --envs light-dark-2d
  ours_run dvrl-${r}b --algos dvrl --envs light-dark-2d; authors_run dvrl-${r}b $(baseline_driver dvrl)
done
echo done > $OUT/DONE
