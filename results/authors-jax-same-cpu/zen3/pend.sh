#!/bin/bash
# P3O on pendulum (config defaults): ours, the authors' recurrent driver (3 iterations), ours.
set -u
H=/work/main/target/release/harness
A=/tmp/authors/particle-pomdp/experiments
PY=/tmp/authors/venv/bin/python
export JAX_PLATFORMS=cpu
ours() {
  uptime > /tmp/ab/ours-p3o-pendulum-$1.uptime
  rm -rf /tmp/ab/ours-p3o-pendulum-$1
  $H bench --algos p3o --envs pendulum --iterations 2 --out /tmp/ab/ours-p3o-pendulum-$1 -q > /tmp/ab/ours-p3o-pendulum-$1.log 2>&1
}
ours 1
uptime > /tmp/ab/authors-p3o-pendulum.uptime
(cd $A && $PY -u p3o_recurrent_experiment.py --env_id pendulum --num_seeds 1 --cuda_device 0 --total_time_steps 38783 --no-use_logger 2>&1 | python3 -u /tmp/ab/stamp.py > /tmp/ab/authors-p3o-pendulum.log)
ours 2
echo done > /tmp/ab/PEND_DONE
