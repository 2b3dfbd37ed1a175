#!/bin/bash
# The authors' recurrent P3O driver at the light-dark README command, one seed per run,
# one after the other: SEEDS (default "3 4 5"). Writes seed-K.log (time-stamped by
# ../zen3/stamp.py, with START / CMD / END lines) into OUT (default: this folder); then
# `python3 to_csv.py seed-K.log > seed-K.csv`. Paths A and PY as in ../zen3/lib.sh.
set -u
A=${A:-/tmp/authors/particle-pomdp/experiments}
PY=${PY:-/tmp/authors/venv/bin/python}
HERE=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
OUT=${OUT:-$HERE}
export JAX_PLATFORMS=cpu
for k in ${SEEDS:-3 4 5}; do
  cmd="$PY p3o_recurrent_experiment.py --env_id light-dark-2d --num_seeds 1 --starting_seed $k --cuda_device 0 --project_name particle-pomdp --experiment_group p3o-light --experiment_tags p3o light --total_time_steps 500_000 --num_history_particles 256 --num_belief_particles 32 --slew_rate_penalty 0.001 --tempering 0.2 --backward_sampling --backward_sampling_mult 2 --learning_rate 0.0003 --batch_size 64 --init_std 1.0 --no-use_logger"
  log=$OUT/seed-$k.log
  echo "START $(date -Iseconds) epoch=$(date +%s.%N) uptime: $(uptime)" > $log
  echo "CMD (cwd $A): $cmd" >> $log
  (cd $A && $cmd 2>&1 | python3 -u $HERE/../zen3/stamp.py >> $log)
  echo "END $(date -Iseconds) epoch=$(date +%s.%N) rc=${PIPESTATUS[0]}" >> $log
done
