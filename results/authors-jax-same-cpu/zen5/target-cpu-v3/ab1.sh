# ABBA: the default build (A) against one built with RUSTFLAGS="-C target-cpu=x86-64-v3"
# into CARGO_TARGET_DIR=/tmp/tv3 (B), both of the same commit.
A=${A:-/tmp/z5/harness}; B=${B:-/tmp/tv3/release/harness}
run() { rm -rf $2; $1 bench --algos $3 --envs $4 --out $2 -q > $2.log 2>&1; }
for r in 1 2; do for algo in dvrl dualsmc slac p3o; do
  run $A base-$algo-${r}a $algo light-dark-2d; run $B v3-$algo-${r}a $algo light-dark-2d
  run $B v3-$algo-${r}b $algo light-dark-2d; run $A base-$algo-${r}b $algo light-dark-2d
done; done
echo done > DONE
