#!/bin/bash
# Interleaved burn / fidnet benchmarks at 64x512 f32 on lavapipe, one at a time, under nice 19.
set -u
W=/work/wt-burn; R=$W/benches/burn_fidnet/results
export XDG_RUNTIME_DIR=/tmp
for round in 1 2; do
  { echo "== burn round $round"; uptime; } > $R/burn_64x512_run$round.log
  (cd $W/benches/burn_fidnet && timeout 900 nice -n 19 ./target/release/burn_fidnet --height 64 --width 512 --iters 2 --warmup 2 --json $R/burn_64x512_run$round.json) >> $R/burn_64x512_run$round.log 2>&1
  { echo "rc $?"; uptime; } >> $R/burn_64x512_run$round.log
  { echo "== fidnet round $round"; uptime; } > $R/fidnet_64x512_run$round.log
  (cd $W && timeout 900 nice -n 19 ./target/release/fidnet bench --weights random --precision f32 --height 64 --width 512 --iters 3 --warmup 1 --tune-cache /tmp/burn_cmp_tune.tsv --json $R/fidnet_64x512_run$round.json) >> $R/fidnet_64x512_run$round.log 2>&1
  { echo "rc $?"; uptime; } >> $R/fidnet_64x512_run$round.log
done
echo ALLDONE > $R/.done
