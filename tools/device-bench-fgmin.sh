#!/bin/bash
# Sponza 1024², R = 8 and 16, threshold 16, GPU micro gather: the 512-ray reference and the 32-ray
# gather at fg_min_pathlen 0.2 and at the default (0.6 with diffuse_radius=0.3): whether the
# reference's fg_min_pathlen explains the 15 % rise of the GPU error since a3d7a72 (BENCHMARKS).
source "$(dirname "$0")/device-bench-common.sh"
O=${OUT:-/tmp/out}; mkdir -p $O
for fm in 0.2 default; do
  Q=""; [ $fm != default ] && Q="--param fg_min_pathlen=$fm"
  run sp_fm$fm 200 $B bench $SP --gather 1024x1024 --mappings workitem --res 8,16 --points 1000000 $P $Q --param micro_threshold=16 --device gpu --fg-samples 32 --no-cpu-micro --cpu-points 4096 --check-points 1024 --reference-samples 512 --out $R/sp_fm$fm.json --markdown $R/sp_fm$fm.md
  cp $R/*.md $R/*.log $R/steps.txt $O/ 2>/dev/null
done
cat $R/gpu.txt; tr '\n' ' ' < $R/steps.txt; echo
for f in $R/*.md; do echo "$(basename $f .md) $(grep -E "micro|raytrace" $f | awk -F'|' '{printf "%s R%s %s v%s %s %s; ", $3, $5,$12,$13,$14,$15}')"; done
