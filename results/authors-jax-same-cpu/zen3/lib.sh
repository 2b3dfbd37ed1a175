# Shared by the timing scripts of this folder (sourced): the paths, and one run of the
# authors' code or of ours, each with the load (`uptime`) before it. The authors' drivers
# run from their folder with every output line time-stamped (stamp.py).
set -u
H=${H:-/work/main/target/release/harness}
A=${A:-/tmp/authors/particle-pomdp/experiments}
PY=${PY:-/tmp/authors/venv/bin/python}
# The drivers import `ppomdp` and `baselines` from the repository root (no package is installed).
export PYTHONPATH="$(dirname "$A")${PYTHONPATH:+:$PYTHONPATH}"
OUT=${OUT:-/tmp/ab}
mkdir -p "$OUT"
HERE=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
export JAX_PLATFORMS=cpu
COMMON="--env_id light-dark-2d --num_seeds 1 --cuda_device 0 --project_name particle-pomdp --total_time_steps 8401 --num_belief_particles 32 --buffer_size 10_000 --learning_starts 5000 --policy_lr 0.0003 --critic_lr 0.001 --alpha 0.2 --gamma 0.99 --tau 0.005 --no-use_logger"
# authors_run NAME DRIVER ARGS...: $OUT/authors-NAME.log
authors_run() {
  local name=$1
  shift
  uptime > $OUT/authors-$name.uptime
  (cd $A && $PY -u "$@" 2>&1 | python3 -u $HERE/stamp.py > $OUT/authors-$name.log)
}
# ours_run NAME BENCH-ARGS...: `harness bench` into $OUT/ours-NAME/ (bench.csv), log beside it
ours_run() {
  local name=$1
  shift
  uptime > $OUT/ours-$name.uptime
  rm -rf $OUT/ours-$name
  $H bench "$@" --out $OUT/ours-$name -q > $OUT/ours-$name.log 2>&1
}
# baseline_driver ALGO: the authors' driver and arguments for ALGO (timing/c_*_cmd.txt)
baseline_driver() {
  case $1 in
    slac) echo "slac_experiment.py $COMMON --experiment_group slac-light --experiment_tags slac light --batch_size 16";;
    dvrl) echo "dvrl_experiment.py $COMMON --experiment_group dvrl-light --experiment_tags dvrl light --batch_size 256 --num_batches 8";;
    dualsmc) echo "dsmc_experiment.py $COMMON --experiment_group dsmc-light --experiment_tags dsmc light --num_planner_steps 5 --num_planner_particles 32 --batch_size 256 --num_batches 8";;
  esac
}
