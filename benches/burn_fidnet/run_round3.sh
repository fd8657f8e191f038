#!/bin/bash
# Round 3: fidnet, burn, fidnet (bracketing), with the load average sampled every 30 s.
set -u
W=/work/wt-burn; R=$W/benches/burn_fidnet/results
export XDG_RUNTIME_DIR=/tmp
( while true; do echo "$(date +%T) $(cut -d' ' -f1-3 /proc/loadavg)"; sleep 30; done ) > $R/load_round3.log &
LP=$!
fid() {
  { echo "== fidnet $1"; uptime; } > $R/fidnet_64x512_$1.log
  (cd $W && timeout 900 nice -n 19 ./target/release/fidnet bench --weights random --precision f32 --height 64 --width 512 --iters 3 --warmup 1 --tune-cache /tmp/burn_cmp_tune.tsv --json $R/fidnet_64x512_$1.json) >> $R/fidnet_64x512_$1.log 2>&1
  { echo "rc $?"; uptime; } >> $R/fidnet_64x512_$1.log
}
fid run3a
{ echo "== burn run3"; uptime; } > $R/burn_64x512_run3.log
(cd $W/benches/burn_fidnet && timeout 900 nice -n 19 ./target/release/burn_fidnet --height 64 --width 512 --iters 3 --warmup 1 --json $R/burn_64x512_run3.json) >> $R/burn_64x512_run3.log 2>&1
{ echo "rc $?"; uptime; } >> $R/burn_64x512_run3.log
fid run3b
kill $LP
echo ALLDONE > $R/.done3
