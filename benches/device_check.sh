#!/usr/bin/env bash
# The device check: everything fidnet needs measured on a real GPU, in one go, with no network.
#
#   bash benches/device_check.sh OUT_DIR [FIDNET_BINARY]
#
# Built for a machine with an NVIDIA GPU that has PyTorch but perhaps no Vulkan loader: build the
# binary on a CPU machine (`cargo build --release`), copy the repository with it, unpack the Vulkan
# loader packages there if this script says they are missing, and run it. Every step has its own time
# limit so that the whole check ends within ~8 minutes; a step that fails or runs out of time is
# recorded in OUT_DIR/summary.txt and the check goes on. Without a GPU it runs on whatever Vulkan
# device there is (lavapipe) and PyTorch on the CPU, which proves the script end to end; set smaller
# sizes there:
#
#   FIDNET_CHECK_SIZES="16x512 16x256" bash benches/device_check.sh /tmp/check
#
# Environment: FIDNET_CHECK_SIZES (default "64x2048 64x512"; the first size is also verify's),
# FIDNET_CHECK_ITERS (bench iterations, default 20), FIDNET_ADAPTER (adapter name filter),
# FIDNET_CHECK_TIME_SCALE (integer factor on every step's time limit, default 1; for slow devices).
#
# OUT_DIR gets: env.txt (machine, driver, loader), adapters.txt, tune_HxW.log and tune.tsv (the
# kernel choices, f32 and f16, at every size, when the binary has `fidnet tune`; verify and bench then
# use them), selfcheck.log (when it has the cooperative-matrix self-check),
# verify_{f32,f16}.log, bench_{f32,f16}_HxW.{json,log}, torch_HxW.{json,log}, summary.txt.
set -u
out=${1:?usage: device_check.sh OUT_DIR [FIDNET_BINARY]}
repo=$(cd "$(dirname "$0")/.." && pwd)
fidnet=${2:-$repo/target/release/fidnet}
sizes=${FIDNET_CHECK_SIZES:-64x2048 64x512}
iters=${FIDNET_CHECK_ITERS:-20}
scale=${FIDNET_CHECK_TIME_SCALE:-1}
adapter=()
[ -n "${FIDNET_ADAPTER:-}" ] && adapter=(--adapter "$FIDNET_ADAPTER")
tuning=()
mkdir -p "$out"
summary=$out/summary.txt
: >"$summary"
started=$(date +%s)

note() { echo "$*" | tee -a "$summary"; }

# step NAME LIMIT_S LOG CMD...: runs CMD with a time limit, its output in LOG, one summary line.
step() {
    local name=$1 limit=$(($2 * scale)) log=$3 t0 rc
    shift 3
    t0=$(date +%s%N)
    timeout --kill-after=5 "$limit" "$@" >"$log" 2>&1
    rc=$?
    local ms=$((($(date +%s%N) - t0) / 1000000))
    case $rc in
        0) note "ok      $name ($((ms / 1000)).$(printf %03d $((ms % 1000))) s)" ;;
        124 | 137) note "TIMEOUT $name after $limit s (see $(basename "$log"))" ;;
        *) note "FAILED  $name, exit $rc (see $(basename "$log"))" ;;
    esac
    return $rc
}

has_command() { "$fidnet" help "$1" >/dev/null 2>&1; }

environment() {
    {
        echo "date: $(date -u +%FT%TZ)"
        echo "host: $(uname -a)"
        echo "cpu: $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2-) ($(nproc) threads)"
        command -v nvidia-smi >/dev/null && nvidia-smi --query-gpu=name,driver_version,memory.total --format=csv
        echo "vulkan loader: $(ldconfig -p | grep -m1 'libvulkan.so.1' || echo MISSING)"
        echo "VK_DRIVER_FILES=${VK_DRIVER_FILES:-} VK_ICD_FILENAMES=${VK_ICD_FILENAMES:-}"
        echo "fidnet: $("$fidnet" --version 2>&1)"
        python3 -c 'import torch; print("torch", torch.__version__, "cuda", torch.cuda.is_available())' 2>&1
    } >"$out/env.txt"
    if ! ldconfig -p | grep -q 'libvulkan.so.1'; then
        note "MISSING the Vulkan loader (libvulkan.so.1): unpack the libvulkan1 package (dpkg -x libvulkan1_*.deb /; ldconfig)"
    fi
    # NVIDIA's container images keep the ICD outside the loader's default search path.
    local icd=/usr/local/nvidia/share/vulkan/icd.d/nvidia_icd.json
    if [ -z "${VK_DRIVER_FILES:-}${VK_ICD_FILENAMES:-}" ] && [ -f $icd ]; then
        export VK_DRIVER_FILES=$icd
        note "using the NVIDIA Vulkan ICD at $icd"
    fi
}

gpu_checks() {
    local first=${sizes%% *} h w
    step "list adapters" 30 "$out/adapters.txt" "$fidnet" bench --list-adapters || return
    if has_command tune; then
        for s in $sizes; do
            step "fidnet tune $s" 120 "$out/tune_$s.log" "$fidnet" tune "${adapter[@]}" \
                --precision f32,f16 --height "${s%x*}" --width "${s#*x}" --tune-cache "$out/tune.tsv"
        done
        tuning=(--tune-cache "$out/tune.tsv")
    else
        note "skipped fidnet tune (this binary has no tune command)"
    fi
    if "$fidnet" bench --help | grep -q -- '--self-check'; then
        step "cooperative-matrix self-check" 60 "$out/selfcheck.log" "$fidnet" bench --self-check "${adapter[@]}"
    else
        note "skipped the cooperative-matrix self-check (not in this binary)"
    fi
    for p in f32 f16; do
        step "verify $p ${first}" 90 "$out/verify_$p.log" "$fidnet" verify --weights random \
            --precision $p --height "${first%x*}" --width "${first#*x}" "${adapter[@]}" "${tuning[@]}"
    done
    for s in $sizes; do
        h=${s%x*} w=${s#*x}
        for p in f32 f16; do
            step "bench $p $s" 60 "$out/bench_${p}_$s.log" "$fidnet" bench --precision $p \
                --height "$h" --width "$w" --iters "$iters" "${adapter[@]}" "${tuning[@]}" --json "$out/bench_${p}_$s.json"
        done
    done
}

torch_checks() {
    local s
    for s in $sizes; do
        step "PyTorch $s" 150 "$out/torch_$s.log" python3 "$repo/weights_tools/bench_torch_gpu.py" \
            --height "${s%x*}" --width "${s#*x}" --iters "$iters" --json "$out/torch_$s.json"
    done
}

environment
gpu_checks
torch_checks
note "done in $(($(date +%s) - started)) s; files in $out"
