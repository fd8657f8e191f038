#!/bin/bash
# One comparison round at 64x512 f32 on this machine's Vulkan adapter: fidnet tune, fidnet bench,
# burn-wgpu, fidnet bench again (so a drift in the machine's speed shows on both sides of burn).
#   benches/burn_fidnet/run_round.sh OUT_DIR [BURN_BINARY]
# Run from the repository root after `cargo build --release`; BURN_BINARY defaults to this crate's
# release build (`cargo build --release` in benches/burn_fidnet).
set -u
R=${1:?output folder}; B=${2:-benches/burn_fidnet/target/release/burn_fidnet}
mkdir -p "$R"
export XDG_RUNTIME_DIR=${XDG_RUNTIME_DIR:-/tmp}
( while true; do echo "$(date +%T) $(cut -d' ' -f1-3 /proc/loadavg)"; sleep 30; done ) > "$R/load.log" &
LP=$!
rm -f "$R/tune.tsv"
timeout 600 ./target/release/fidnet tune --weights random --precision f32 --height 64 --width 512 \
  --tune-cache "$R/tune.tsv" > "$R/tune_64x512.log" 2>&1
fid() {
  timeout 900 ./target/release/fidnet bench --weights random --precision f32 --height 64 --width 512 \
    --iters 3 --warmup 1 --tune-cache "$R/tune.tsv" --json "$R/fidnet_64x512_$1.json" > "$R/fidnet_64x512_$1.log" 2>&1
  echo "rc $?" >> "$R/fidnet_64x512_$1.log"
}
fid a
timeout 900 "$B" --height 64 --width 512 --iters 3 --warmup 1 --json "$R/burn_64x512.json" > "$R/burn_64x512.log" 2>&1
echo "rc $?" >> "$R/burn_64x512.log"
fid b
kill $LP
