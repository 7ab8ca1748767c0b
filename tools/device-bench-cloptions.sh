#!/bin/bash
# Runs on the device machine: the living room at threshold 1, R = 8, 10⁶ points, GPU against the
# CPU gather on 1024 check points, with the kernel built under several option sets
# (MICRORENDER_CL_OPTIONS); the bench also reports how many differing points are ones the CPU
# itself changes when they move by one ulp. Results in $OUT/results.tgz, a short table last.
source "$(dirname "$0")/device-bench-common.sh"
i=0
# OPTS: the option sets, separated by "|" (default: these four).
IFS='|' read -ra sets <<< "${OPTS:--cl-std=CL1.2 -cl-mad-enable|-cl-std=CL1.2|-cl-std=CL1.2 -cl-fp32-correctly-rounded-divide-sqrt|-cl-std=CL1.2 -cl-opt-disable}"
for o in "${sets[@]}"; do
  i=$((i+1)); echo "opt$i: $o" >> $R/options.txt
  MICRORENDER_CL_OPTIONS="$o" run lr_opt$i 120 $B bench $LR --gather 256x256 --mappings workitem --res 8 --points 1000000 $P --param micro_threshold=1 --device gpu --fg-samples 16 --no-cpu-micro --check-points 1024 --reference-samples 64 --out $R/lr_opt$i.json --markdown $R/lr_opt$i.md
done
mkdir -p ${OUT:-/tmp/out}; tar czf ${OUT:-/tmp/out}/results.tgz -C /tmp r
echo "== summary"; cat $R/gpu.txt $R/steps.txt $R/options.txt
grep -h -E "one ulp|build failed|ptxas" $R/lr_opt*.log | cut -c1-400
