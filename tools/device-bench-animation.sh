#!/bin/bash
# Runs on the device machine: the Sponza fly-through (.bench/flythrough.gltf, from
# tools/sponza-flythrough-gltf.py), GPU micro gather (10⁶ points, R = 8, threshold 16), 1080p,
# 1 spp, both caches warm: three frames as runs of their own, then 24 frames (2 s at 12 fps) in
# one run with --frames. Logs under $OUT, a short table last.
F=.bench/flythrough.gltf
B=./target/release/microrender
O=${OUT:-/tmp/out}; mkdir -p $O
nvidia-smi --query-gpu=name,driver_version --format=csv,noheader | tee $O/gpu.txt
P="--integrator photon --gather micro --device gpu --spp 1 --param micro_points=1000000 --param micro_resolution=8 --param micro_threshold=16 --micro-cache /tmp/fly.mc --photon-cache /tmp/fly.pc"
ms() { echo $(( ($(date +%s%N) - $1) / 1000000 )); }
t0=$(date +%s%N); $B render $F $P --time 0 --width 64 --height 36 -o /tmp/warm.png > $O/warm.log 2>&1
echo "warm (builds both caches) rc=$? $(ms $t0) ms" | tee $O/table.txt
for t in 0 0.5 1; do
  t0=$(date +%s%N); $B render $F $P --time $t --width 1920 --height 1080 -o /tmp/single_$t.png > $O/single_$t.log 2>&1
  echo "run of its own, --time $t: rc=$? $(ms $t0) ms | $(grep -E 'eye pass|final gather' $O/single_$t.log | cut -c1-60 | tr '\n' ' ')" | tee -a $O/table.txt
done
t0=$(date +%s%N); $B render $F $P --frames 0..23 --fps 12 --width 1920 --height 1080 -o /tmp/fr_##.png > $O/frames.log 2>&1
total=$(ms $t0)
echo "--frames 0..23 in one run: rc=$? $total ms, $((total / 24)) ms a frame" | tee -a $O/table.txt
grep -E "eye pass" $O/frames.log | awk '{s+=$3} END {print "  eye passes (gather included) sum " s " s over " NR " frames"}' | tee -a $O/table.txt
grep -c "reused from the previous frame" $O/frames.log | sed 's/^/  frames reusing the previous one: /' | tee -a $O/table.txt
cmp /tmp/fr_06.png /tmp/single_0.5.png && echo "  frame 6 (t = 0.5 s) identical to its own run" | tee -a $O/table.txt
cmp /tmp/fr_12.png /tmp/single_1.png && echo "  frame 12 (t = 1 s) identical to its own run" | tee -a $O/table.txt
cp /tmp/fr_00.png /tmp/fr_23.png $O/
