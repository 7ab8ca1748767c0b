#!/bin/bash
# Runs on the device machine (tools/device-bench-prepare puts it in .bench/): the GPU micro
# gather on Sponza with the 16-core ray-traced baseline, the GPU + PoCL split (shares and time),
# end-to-end Sponza frames against the Mitsuba reference, then the living room and 2048² batches
# as time allows. Each step has its own time limit; results go to $OUT as they come, and a
# summary is printed last.
set -u
B=./target/release/microrender
S=.bench/scenes
O=${OUT:-/tmp/out}; mkdir -p $O
nvidia-smi --query-gpu=name,driver_version --format=csv,noheader > $O/gpu.txt 2>&1
nproc >> $O/gpu.txt
$B --list-devices > $O/devices.txt 2>&1
run() { local name=$1 t=$2; shift 2; SECONDS=0; timeout $t "$@" > $O/$name.log 2>&1; echo "$name rc=$? ${SECONDS}s" >> $O/steps.txt; }
P="--param diffuse_photons=1000000 --param diffuse_radius=0.3 --param bounces=16"
SP=$S/sponza-dabrovic/sponza.xml
LR=$S/living-room-grey-white/scene-path.xml
C="--mappings workitem --res 16 --points 1000000 --no-cpu-micro $P"
run sp1k_gpu 40 $B bench $SP --gather 1024x1024 $C --device gpu --fg-samples 32 --cpu-points 16384 --check-points 1024 --reference-samples 512 --out $O/sp1k_gpu.json --markdown $O/sp1k_gpu.md
run sp1k_all 45 $B bench $SP --gather 1024x1024 $C --device all --fg-samples 8 --cpu-points 512 --check-points 256 --reference-samples 64 --out $O/sp1k_all.json --markdown $O/sp1k_all.md
F="render $SP --integrator photon $P --param micro_points=1000000 --param micro_resolution=16 --width 256 --height 144 --spp 16"
run fr_micro 25 $B $F --gather micro --device gpu -o $O/sp_micro.exr
run fr_rt 20 $B $F --gather raytrace -o $O/sp_rt.exr
$B compare .bench/refs/sponza.exr $O/sp_micro.exr > $O/cmp_micro.txt 2>&1
$B compare .bench/refs/sponza.exr $O/sp_rt.exr > $O/cmp_rt.txt 2>&1
run lr512_gpu 35 $B bench $LR --gather 512x512 $C --device gpu --fg-samples 32 --cpu-points 8192 --check-points 512 --reference-samples 512 --out $O/lr512_gpu.json --markdown $O/lr512_gpu.md
run lr512_all 50 $B bench $LR --gather 512x512 $C --device all --fg-samples 8 --cpu-points 512 --check-points 256 --reference-samples 64 --out $O/lr512_all.json --markdown $O/lr512_all.md
run sp2k_gpu 40 $B bench $SP --gather 2048x2048 $C --device gpu --fg-samples 8 --cpu-points 512 --check-points 256 --reference-samples 64 --out $O/sp2k_gpu.json --markdown $O/sp2k_gpu.md
run sp2k_all 45 $B bench $SP --gather 2048x2048 $C --device all --fg-samples 8 --cpu-points 512 --check-points 256 --reference-samples 64 --out $O/sp2k_all.json --markdown $O/sp2k_all.md
echo "== summary"; cat $O/gpu.txt $O/steps.txt
for f in $O/*.md; do echo "== $f"; grep -E "micro|raytrace" $f | cut -c1-400; done
grep -h "shares" $O/*.log
grep -h -E "gather \[|eye pass" $O/fr_*.log; cat $O/cmp_*.txt
