#!/bin/bash
# Runs on the device machine: the GPU (and 16-core CPU) micro gather at micro_threshold 1/4/16,
# R 8/16, with the ray-traced baselines, plus Sponza frames against the reference; results in
# $OUT/results.tgz, a short table last.
source "$(dirname "$0")/device-bench-common.sh"
for t in 1 4 16; do
  run sp_t$t 60 $B bench $SP --gather 1024x1024 --mappings workitem --res 8,16 --points 1000000 $P --param micro_threshold=$t --device gpu --fg-samples 32,128 --cpu-points 4096 --check-points 1024 --reference-samples 512 --out $R/sp_t$t.json --markdown $R/sp_t$t.md
done
for t in 1 4; do
  run lr_t$t 60 $B bench $LR --gather 512x512 --mappings workitem --res 8,16 --points 1000000 $P --param micro_threshold=$t --device gpu --fg-samples 32,128 --cpu-points 4096 --check-points 1024 --reference-samples 512 --out $R/lr_t$t.json --markdown $R/lr_t$t.md
done
F="render $SP --integrator photon $P --param micro_points=1000000 --width 256 --height 144 --spp 16"
run fr_r16t1 30 $B $F --gather micro --param micro_resolution=16 --device gpu -o $R/fr_r16t1.exr
run fr_r8t4 30 $B $F --gather micro --param micro_resolution=8 --param micro_threshold=4 --device gpu -o $R/fr_r8t4.exr
run fr_r16t4 30 $B $F --gather micro --param micro_resolution=16 --param micro_threshold=4 --device gpu -o $R/fr_r16t4.exr
run fr_rt 20 $B $F --gather raytrace -o $R/fr_rt.exr
for f in fr_r16t1 fr_r8t4 fr_r16t4 fr_rt; do echo "$f $($B compare .bench/refs/sponza.exr $R/$f.exr 2>&1)" >> $R/cmp.txt; done
rm -f $R/*.exr
mkdir -p ${OUT:-/tmp/out}; tar czf ${OUT:-/tmp/out}/results.tgz -C /tmp r
echo "== summary"; cat $R/gpu.txt $R/steps.txt
for f in $R/*.md; do echo "== $(basename $f)"; grep -E "micro|raytrace" $f | awk -F'|' '{print $3"|"$5"|"$12"|"$13"|"$14"|"$15}'; done
grep -h -E "final gather \[" $R/fr_*.log | cut -c1-90; cat $R/cmp.txt
