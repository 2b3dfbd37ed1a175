#!/bin/bash
# Run from the repository root after `cargo build --release -p harness`: an uninterrupted
# DVRL run, the same run stopped by SIGTERM after 100 s (checkpoints every 30 s), and the
# same command again, which goes on from the checkpoint.
set -u
H=$(pwd)/target/release/harness
cd results/checkpoint-resume
uptime > uptime-start.txt
/usr/bin/time -v $H run --algo dvrl --env light-dark-2d --seed 0 --budget 30000 --quiet --no-checkpoints --out whole > whole.log 2> whole.time
$H run --algo dvrl --env light-dark-2d --seed 0 --budget 30000 --quiet --checkpoint-every 0.5 --out stopped > stopped1.log 2> stopped1.err &
P=$!
sleep 100
kill -TERM $P
wait $P; echo "status $?" >> stopped1.err
ls -la stopped/light-dark-2d/dvrl/ > stopped-dir.txt
/usr/bin/time -v $H run --algo dvrl --env light-dark-2d --seed 0 --budget 30000 --quiet --checkpoint-every 0.5 --out stopped > stopped2.log 2> stopped2.time
uptime > uptime-end.txt
