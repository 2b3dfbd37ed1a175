# ABBA as ab1.sh, three rounds of P3O (light-dark, pendulum), DualSMC and SLAC.
A=${A:-/tmp/z5/harness}; B=${B:-/tmp/tv3/release/harness}
run() { rm -rf $2; $1 bench --algos $3 --envs $4 $5 --out $2 -q > $2.log 2>&1; }
for r in 1 2 3; do for job in "p3o light-dark-2d" "p3o pendulum --iterations=2" "dualsmc light-dark-2d" "slac light-dark-2d"; do
  set -- $job; n=$1-$2
  run $A base-$n-${r}a $1 $2 $3; run $B v3-$n-${r}a $1 $2 $3
  run $B v3-$n-${r}b $1 $2 $3; run $A base-$n-${r}b $1 $2 $3
done; done
echo done > DONE
