#!/bin/bash
# Runs on the device machine: full frames with three builds side by side (.bench/mr_base,
# .bench/mr_b20, .bench/mr_pipe: here 2^18-sample batches, 2^20, and 2^18 with the gather
# overlapped with the next eye pass), Sponza 1080p and 4K, GPU micro gather at threshold 16,
# both caches shared, two rounds.
SP=.bench/scenes/sponza-dabrovic/sponza.xml
O=${OUT:-/tmp/out}; mkdir -p $O
nvidia-smi --query-gpu=name,driver_version --format=csv,noheader
P="--integrator photon --gather micro --device gpu --spp 1 --param micro_points=1000000 --param micro_resolution=8 --param micro_threshold=16 --micro-cache /tmp/sp.mc --photon-cache /tmp/sp.pc"
.bench/mr_base render $SP $P --width 64 --height 36 -o $O/warm.png > $O/warm.log 2>&1
echo "warm rc=$?"; tail -3 $O/warm.log
for round in 1 2; do
for B in .bench/mr_base .bench/mr_b20 .bench/mr_pipe; do
for wh in "1920 1080" "3840 2160"; do
  set -- $wh
  n=$(basename $B)_$1_$round
  t0=$(date +%s%N)
  timeout 100 $B render $SP $P --width $1 --height $2 -o $O/$n.png > $O/$n.log 2>&1
  echo "$n rc=$? $(( ($(date +%s%N) - t0) / 1000000 )) ms | $(grep -E 'final gather|eye pass|batches' $O/$n.log | tr '\n' ' ' | cut -c1-300)"
done; done; done
