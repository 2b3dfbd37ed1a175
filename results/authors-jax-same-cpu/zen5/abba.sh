#!/bin/bash
# ABBA of two of our binaries or settings: `harness bench` of DualSMC on light-dark-2d at the
# paper preset, rounds of A-B-B-A (ROUNDS, default "1 2 3"). A and B are a name, a harness
# binary and extra bench arguments: A_NAME, A_BIN, A_ARGS, B_NAME, B_BIN, B_ARGS. Each
# run's bench.csv row goes to $OUT/runs.csv behind its run name (round-name-random), with
# the load before it in $OUT/<run>.uptime. `python3 abba.py runs.csv A_NAME B_NAME` pairs them.
set -u
OUT=${OUT:-/tmp/abba}; mkdir -p $OUT
for r in ${ROUNDS:-1 2 3}; do for v in A B B A; do
  if [ $v = A ]; then name=$A_NAME bin=$A_BIN args=${A_ARGS:-}; else name=$B_NAME bin=$B_BIN args=${B_ARGS:-}; fi
  k=$r-$name-$RANDOM; uptime > $OUT/$k.uptime
  $bin bench --algos dualsmc --envs light-dark-2d -q $args --out $OUT/out-$k > $OUT/$k.log 2>&1
  [ -f $OUT/runs.csv ] || echo "run,$(head -1 $OUT/out-$k/bench.csv)" > $OUT/runs.csv
  tail -1 $OUT/out-$k/bench.csv | sed "s/^/$k,/" >> $OUT/runs.csv
done; done
