#!/bin/bash
# Interleaved same-CPU timing: the authors' baseline drivers against ours (harness bench).
set -u
H=/work/main/target/release/harness
A=/tmp/authors/particle-pomdp/experiments
PY=/tmp/authors/venv/bin/python
export JAX_PLATFORMS=cpu
COMMON="--env_id light-dark-2d --num_seeds 1 --cuda_device 0 --project_name particle-pomdp --total_time_steps 8401 --num_belief_particles 32 --buffer_size 10_000 --learning_starts 5000 --policy_lr 0.0003 --critic_lr 0.001 --alpha 0.2 --gamma 0.99 --tau 0.005 --no-use_logger"
authors() {  # $1 algo $2 round
  local extra
  case $1 in
    slac) extra="slac_experiment.py $COMMON --experiment_group slac-light --experiment_tags slac light --batch_size 16";;
    dvrl) extra="dvrl_experiment.py $COMMON --experiment_group dvrl-light --experiment_tags dvrl light --batch_size 256 --num_batches 8";;
    dualsmc) extra="dsmc_experiment.py $COMMON --experiment_group dsmc-light --experiment_tags dsmc light --num_planner_steps 5 --num_planner_particles 32 --batch_size 256 --num_batches 8";;
  esac
  uptime > /tmp/ab/authors-$1-$2.uptime
  (cd $A && $PY -u $extra 2>&1 | python3 -u /tmp/ab/stamp.py > /tmp/ab/authors-$1-$2.log)
}
ours() {
  uptime > /tmp/ab/ours-$1-$2.uptime
  rm -rf /tmp/ab/ours-$1-$2
  $H bench --algos $1 --envs light-dark-2d --out /tmp/ab/ours-$1-$2 -q > /tmp/ab/ours-$1-$2.log 2>&1
}
for r in ${ROUNDS:-1}; do for algo in dvrl dualsmc slac; do
  authors $algo ${r}a; ours $algo ${r}a
  ours $algo ${r}b; authors $algo ${r}b
done; done
echo done > /tmp/ab/DONE
