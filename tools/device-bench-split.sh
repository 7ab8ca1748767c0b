#!/bin/bash
# Runs on the device machine: the micro gather on the GPU alone vs GPU + PoCL (`--device all`,
# chunks pulled from a shared queue), chunk trace on; results in $OUT/results.tgz.
source "$(dirname "$0")/device-bench-common.sh"
C="--mappings workitem --res 16 --points 1000000 --no-cpu-micro $P --fg-samples 8 --cpu-points 512 --check-points 256 --reference-samples 64"
export MICRORENDER_CL_TRACE=1
for dev in gpu all; do
  run lr_$dev 90 $B bench $LR --gather 512x512 $C --device $dev --out $R/lr_$dev.json --markdown $R/lr_$dev.md
  run sp_$dev 90 $B bench $SP --gather 1024x1024 $C --device $dev --out $R/sp_$dev.json --markdown $R/sp_$dev.md
done
mkdir -p ${OUT:-/tmp/out}; tar czf ${OUT:-/tmp/out}/results.tgz -C /tmp r
cat $R/gpu.txt $R/steps.txt
for f in $R/*.md; do echo "== $(basename $f)"; grep -E "micro" $f | awk -F'|' '{print $4"|"$10"|"$11"|"$12"|"$14"|"$15}'; done
grep -h "shares" $R/*.log
for f in $R/lr_all.log $R/sp_all.log; do echo "== $f"; grep "cl chunk" $f | awk '{n[$3]++; t[$3]+=$(NF-2)+0} END{for(k in n) print k, n[k], "chunks"}'; grep "cl chunk" $f | tail -4; done
