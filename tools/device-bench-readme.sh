#!/bin/bash
# Runs on the device machine: the README's GPU table. The GPU micro gather at R 8/16, thresholds
# 1 and 16, on 10⁶-point hierarchies of Sponza (1024² gather points) and the living room (512²),
# with the 16-core ray-traced gather at 32 and 128 rays, all against an independent 2048-ray
# reference of 1024 points; results in $OUT/results.tgz, a short table last.
source "$(dirname "$0")/device-bench-common.sh"
for t in 1 16; do
  run sp_t$t 90 $B bench $SP --gather 1024x1024 --mappings workitem --res 8,16 --points 1000000 $P --param micro_threshold=$t --device gpu --fg-samples 32,128 --cpu-points 16384 --check-points 1024 --reference-samples 2048 --out $R/sp_t$t.json --markdown $R/sp_t$t.md
  run lr_t$t 90 $B bench $LR --gather 512x512 --mappings workitem --res 8,16 --points 1000000 $P --param micro_threshold=$t --device gpu --fg-samples 32,128 --cpu-points 8192 --check-points 1024 --reference-samples 2048 --out $R/lr_t$t.json --markdown $R/lr_t$t.md
done
mkdir -p ${OUT:-/tmp/out}; tar czf ${OUT:-/tmp/out}/results.tgz -C /tmp r
echo "== summary"; cat $R/gpu.txt $R/steps.txt
for f in $R/*.md; do echo "== $(basename $f)"; grep -E "micro|raytrace" $f | awk -F'|' '{print $3"|"$4"|"$5"|"$12"|"$13"|"$14"|"$15}'; done
