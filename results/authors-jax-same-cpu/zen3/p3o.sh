#!/bin/bash
# P3O on light-dark at the README settings: the authors' recurrent driver (4 iterations)
# against `harness bench`, authors-ours-ours-authors.
source "$(dirname "$0")/lib.sh"
DRIVER="p3o_recurrent_experiment.py --env_id light-dark-2d --num_seeds 1 --starting_seed 0 --cuda_device 0 --project_name particle-pomdp --experiment_group p3o-light --experiment_tags p3o light --total_time_steps 31743 --num_history_particles 256 --num_belief_particles 32 --slew_rate_penalty 0.001 --tempering 0.2 --backward_sampling --backward_sampling_mult 2 --learning_rate 0.0003 --batch_size 64 --init_std 1.0 --no-use_logger"
authors_run p3o-1a $DRIVER; ours_run p3o-1a --algos p3o --envs light-dark-2d
ours_run p3o-1b --algos p3o --envs light-dark-2d; authors_run p3o-1b $DRIVER
echo done > $OUT/P3O_DONE
