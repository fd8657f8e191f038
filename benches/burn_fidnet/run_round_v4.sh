#!/bin/bash
# fidnet (tuned, kernel set v4) vs burn-wgpu at 64x512 f32 on lavapipe: tune, fidnet, burn, fidnet.
set -u
R=/work/results/s5_issue11; M=/work/main; B=/work/wt-burn/benches/burn_fidnet
export XDG_RUNTIME_DIR=/tmp
( while true; do echo "$(date +%T) $(cut -d' ' -f1-3 /proc/loadavg)"; sleep 30; done ) > $R/load.log &
LP=$!
rm -f $R/tune.tsv
(cd $M && timeout 600 ./target/release/fidnet tune --weights random --precision f32 --height 64 --width 512 --tune-cache $R/tune.tsv) > $R/tune_64x512.log 2>&1
fid() {
  (cd $M && timeout 900 ./target/release/fidnet bench --weights random --precision f32 --height 64 --width 512 --iters 3 --warmup 1 --tune-cache $R/tune.tsv --json $R/fidnet_64x512_$1.json) > $R/fidnet_64x512_$1.log 2>&1
  echo "rc $?" >> $R/fidnet_64x512_$1.log
}
fid a
(cd $B && timeout 900 ./target/release/burn_fidnet --height 64 --width 512 --iters 3 --warmup 1 --json $R/burn_64x512.json) > $R/burn_64x512.log 2>&1
echo "rc $?" >> $R/burn_64x512.log
fid b
kill $LP
echo ALLDONE > $R/.done
