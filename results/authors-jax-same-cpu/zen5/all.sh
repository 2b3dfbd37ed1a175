#!/bin/bash
# The Zen 5 timing session of 2026-12-25 (00:06-00:45 UTC), run with nothing else on the
# machine: P3O on light-dark and pendulum, then three ABBA rounds of the baselines, then
# DualSMC in reference mode, then two more rounds of DVRL and DualSMC (01:17-01:31 UTC),
# all with zen3/'s scripts. H, A, PY and OUT may be set from the
# environment as zen3/lib.sh says (OUT is /tmp/ab by default; logs/ and ours/ here are its
# *.log, *.uptime and ours-*/bench.csv files, copied).
Z=$(cd "$(dirname "$0")/../zen3" && pwd)
bash $Z/p3o.sh
bash $Z/pend.sh
ROUNDS="1 2 3" bash $Z/run.sh
bash $Z/dsmc-ref.sh
ROUNDS="4 5" ALGOS="dvrl dualsmc" bash $Z/run.sh
