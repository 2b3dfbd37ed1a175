#!/bin/bash
set -u
H=/work/main/target/release/harness
A=/tmp/authors/particle-pomdp/experiments
PY=/tmp/authors/venv/bin/python
export JAX_PLATFORMS=cpu
authors() {
  uptime > /tmp/ab/authors-p3o-$1.uptime
  (cd $A && $PY -u p3o_recurrent_experiment.py --env_id light-dark-2d --num_seeds 1 --starting_seed 0 --cuda_device 0 --project_name particle-pomdp --experiment_group p3o-light --experiment_tags p3o light --total_time_steps 31743 --num_history_particles 256 --num_belief_particles 32 --slew_rate_penalty 0.001 --tempering 0.2 --backward_sampling --backward_sampling_mult 2 --learning_rate 0.0003 --batch_size 64 --init_std 1.0 --no-use_logger 2>&1 | python3 -u /tmp/ab/stamp.py > /tmp/ab/authors-p3o-$1.log)
}
ours() {
  uptime > /tmp/ab/ours-p3o-$1.uptime
  rm -rf /tmp/ab/ours-p3o-$1
  $H bench --algos p3o --envs light-dark-2d --out /tmp/ab/ours-p3o-$1 -q > /tmp/ab/ours-p3o-$1.log 2>&1
}
authors 1a; ours 1a; ours 1b; authors 1b
echo done > /tmp/ab/P3O_DONE
