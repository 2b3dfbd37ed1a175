#!/bin/bash
# ABBA: the default build (A) against one of the same commit built with
# RUSTFLAGS="-C target-cpu=x86-64-v3" into CARGO_TARGET_DIR=/tmp/tv3 (B), `harness bench`
# for each job of JOBS (";"-separated: algorithm, task, extra bench arguments) in each round.
# Session 1 (runs.csv's `ab1`): ROUNDS="1 2" JOBS="dvrl light-dark-2d;dualsmc light-dark-2d;slac light-dark-2d;p3o light-dark-2d"
# Session 2 (`ab2`): the defaults below.
A=${A:-/tmp/z5/harness}; B=${B:-/tmp/tv3/release/harness}
ROUNDS=${ROUNDS:-1 2 3}
JOBS=${JOBS:-p3o light-dark-2d;p3o pendulum --iterations=2;dualsmc light-dark-2d;slac light-dark-2d}
run() { rm -rf $2; $1 bench --algos $3 --envs $4 $5 --out $2 -q > $2.log 2>&1; }
IFS=';' read -ra jobs <<< "$JOBS"
for r in $ROUNDS; do for job in "${jobs[@]}"; do
  set -- $job; n=$1-$2
  run $A base-$n-${r}a $1 $2 $3; run $B v3-$n-${r}a $1 $2 $3
  run $B v3-$n-${r}b $1 $2 $3; run $A base-$n-${r}b $1 $2 $3
done; done
echo done > DONE
