#!/usr/bin/env bash
# Side by side in one run, alternating per round: the untuned default before the rule (OLD binary,
# no cache), the rule (NEW binary, no cache), first use with a budget (NEW, a fresh cache,
# --tune-budget BUDGET) and the run after it (NEW, that cache), and fully tuned (NEW, TABLE).
#   bash side_by_side.sh OLD NEW OUT HEIGHT WIDTH ROUNDS ITERS BUDGET [VK_ICD [TABLE]]
# Rounds are numbered from $FIRST_ROUND (default 1); $RUNS picks configurations (default all five,
# in this order). times.txt gets each run's wall seconds.
set -eu
old=$1 new=$2 out=$3 h=$4 w=$5 rounds=$6 iters=$7 budget=$8
icd=${9:-}
table=${10:-$(dirname "$0")/tune_lavapipe_${h}x${w}.tsv}
first=${FIRST_ROUND:-1}
mkdir -p "$out"
none=$out/no-such-cache.tsv
[ -n "$icd" ] && export VK_ICD_FILENAMES=$icd
for r in $(seq "$first" $((first + rounds - 1))); do
    fresh=$out/first-use_${h}x${w}_r$r.tsv
    rm -f "$fresh"
    for run in ${RUNS:-old rule budget1 budget2 tuned}; do
        extra=()
        case $run in
            old) bin=$old cache=$none ;;
            rule) bin=$new cache=$none ;;
            budget1) bin=$new cache=$fresh extra=(--tune-budget "$budget") ;;
            budget2) bin=$new cache=$fresh ;;
            tuned) bin=$new cache=$table ;;
        esac
        log=$out/${run}_${h}x${w}_r$r
        t0=$(date +%s.%N)
        "$bin" bench --weights random --height "$h" --width "$w" --iters "$iters" --warmup 1 \
            --tune-cache "$cache" "${extra[@]}" --json "$log.json" >"$log.log" 2>&1
        printf '%s %s %sx%s round %s: %.1f s wall\n' "$(date -u +%T)" "$run" "$h" "$w" "$r" \
            "$(echo "$(date +%s.%N) - $t0" | bc)" | tee -a "$out/times.txt"
    done
done
