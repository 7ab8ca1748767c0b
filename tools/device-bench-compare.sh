#!/bin/bash
# Runs on the device machine: two builds side by side (.bench/mr_base, the previous commit's
# binary, and target/release/microrender), GPU micro gather on Sponza 1024² and the living room
# 512² at the thresholds in $TH, then 256×144 16-spp frames of both scenes against the Mitsuba references
# (micro R=16 from each build, ray-traced once). Results in $OUT/results.tgz, a short table last.
source "$(dirname "$0")/device-bench-common.sh"
NEW=$B
BASE=./.bench/mr_base
# Thresholds to compare (TH, default 1); FRAMES=0 skips the frames.
for t in ${TH:-1}; do
  for b in base new; do
    B=$NEW; [ $b = base ] && B=$BASE
    FG="--fg-samples 32"; [ $b = new ] && [ $t = 1 ] && FG="--fg-samples 32,128"
    run ${b}_sp_t$t 90 $B bench $SP --gather 1024x1024 --mappings workitem --res 8,16 --points 1000000 $P --param micro_threshold=$t --device gpu $FG --no-cpu-micro --cpu-points 4096 --check-points 1024 --reference-samples 512 --out $R/${b}_sp_t$t.json --markdown $R/${b}_sp_t$t.md
    run ${b}_lr_t$t 90 $B bench $LR --gather 512x512 --mappings workitem --res 8,16 --points 1000000 $P --param micro_threshold=$t --device gpu $FG --no-cpu-micro --cpu-points 4096 --check-points 1024 --reference-samples 512 --out $R/${b}_lr_t$t.json --markdown $R/${b}_lr_t$t.md
  done
done
[ "${FRAMES:-1}" = 0 ] || for sc in sponza living-room; do
  f=$SP; [ $sc = living-room ] && f=$LR
  F="render $f --integrator photon $P --param micro_points=1000000 --width 256 --height 144 --spp 16"
  run fr_${sc}_base 60 $BASE $F --gather micro --param micro_resolution=16 --device gpu -o $R/fr_${sc}_base.exr
  run fr_${sc}_new 60 $NEW $F --gather micro --param micro_resolution=16 --device gpu -o $R/fr_${sc}_new.exr
  run fr_${sc}_new8 60 $NEW $F --gather micro --param micro_resolution=8 --param micro_threshold=4 --device gpu -o $R/fr_${sc}_new8.exr
  run fr_${sc}_rt 60 $NEW $F --gather raytrace -o $R/fr_${sc}_rt.exr
  for v in base new new8 rt; do echo "fr_${sc}_$v $($NEW compare .bench/refs/$sc.exr $R/fr_${sc}_$v.exr 2>&1)" >> $R/cmp.txt; done
done
rm -f $R/*.exr
mkdir -p ${OUT:-/tmp/out}; tar czf ${OUT:-/tmp/out}/results.tgz -C /tmp r
echo "== summary"; cat $R/gpu.txt $R/steps.txt
for f in $R/*.md; do echo "== $(basename $f)"; grep -E "micro|raytrace" $f | awk -F'|' '{print $3"|"$5"|"$12"|"$13"|"$14"|"$15}'; done
grep -h -E "final gather \[" $R/fr_*.log 2>/dev/null | cut -c1-90; cat $R/cmp.txt 2>/dev/null
