#!/bin/bash
# P3O on pendulum (config defaults): ours, the authors' recurrent driver (3 iterations), ours.
source "$(dirname "$0")/lib.sh"
ours_run p3o-pendulum-1 --algos p3o --envs pendulum --iterations 2
authors_run p3o-pendulum p3o_recurrent_experiment.py --env_id pendulum --num_seeds 1 --cuda_device 0 --total_time_steps 38783 --no-use_logger
ours_run p3o-pendulum-2 --algos p3o --envs pendulum --iterations 2
echo done > $OUT/PEND_DONE
