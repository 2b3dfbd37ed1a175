#!/bin/bash
# Interleaved same-CPU timing: the authors' DualSMC driver against ours in reference mode
# (the reference's quirks on; the collapsed planner skipped, the default).
source "$(dirname "$0")/lib.sh"
REF="--algos dualsmc --envs light-dark-2d --set dualsmc.quirks.reference_compat=true"
authors_run dualsmc-ref-a $(baseline_driver dualsmc); ours_run dualsmc-ref-a $REF
ours_run dualsmc-ref-b $REF; authors_run dualsmc-ref-b $(baseline_driver dualsmc)
echo done > $OUT/REF_DONE
