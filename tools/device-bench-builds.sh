#!/bin/bash
# Runs on the device machine: the GPU micro gather of this build (target/release/microrender) and
# of every earlier build copied to .bench/mr_* (e.g. .bench/mr_base), side by side: Sponza 1024² and
# the living room 512² at the thresholds in $TH (default "16 1"). Each run's table is copied to
# $OUT as soon as it ends, so a call cut short still returns what finished; a short table last.
source "$(dirname "$0")/device-bench-common.sh"
O=${OUT:-/tmp/out}; mkdir -p $O
builds="new"; for x in ./.bench/mr_*; do [ -x "$x" ] && builds="$builds $(basename $x)"; done
for t in ${TH:-16 1}; do
  for b in $builds; do
    X=$B; [ $b != new ] && X=./.bench/$b
    for sc in sp lr; do
      f=$SP; g=1024x1024; [ $sc = lr ] && f=$LR && g=512x512
      run ${b}_${sc}_t$t 80 $X bench $f --gather $g --mappings workitem --res 8,16 --points 1000000 $P --param micro_threshold=$t --device gpu --fg-samples 32 --no-cpu-micro --cpu-points 4096 --check-points 1024 --reference-samples 512 --out $R/${b}_${sc}_t$t.json --markdown $R/${b}_${sc}_t$t.md
    done
    cp $R/*.md $R/steps.txt $O/ 2>/dev/null
  done
done
cat $R/gpu.txt; tr '\n' ' ' < $R/steps.txt; echo
for f in $R/*.md; do echo "$(basename $f .md) $(grep -E "micro|raytrace" $f | awk -F'|' '{printf "%s R%s %s v%s %s %s; ", $3, $5,$12,$13,$14,$15}')"; done
