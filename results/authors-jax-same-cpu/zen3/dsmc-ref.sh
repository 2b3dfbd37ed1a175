#!/bin/bash
# Interleaved same-CPU timing: the authors' DualSMC driver against ours in reference mode.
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
ours_ref() {  # DualSMC in reference mode: the reference's quirks on, the collapsed planner skipped (the default)
  uptime > /tmp/ab/ours-dualsmc-$1.uptime
  rm -rf /tmp/ab/ours-dualsmc-$1
  $H bench --algos dualsmc --envs light-dark-2d --set dualsmc.quirks.reference_compat=true --out /tmp/ab/ours-dualsmc-$1 -q > /tmp/ab/ours-dualsmc-$1.log 2>&1
}
authors dualsmc ref-a; ours_ref ref-a
ours_ref ref-b; authors dualsmc ref-b
echo done > /tmp/ab/REF_DONE
