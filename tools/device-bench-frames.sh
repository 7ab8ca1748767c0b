#!/bin/bash
# Runs on the device machine: the OpenCL tests on the GPU, then full frames of Sponza at 1920×1080
# (photon mapping, 1 spp) with the GPU micro gather at two thresholds and the 16-core ray-traced
# gather, each timed; a short table last. Before the call: tools/device-bench-prepare, then
#   cp "$(cargo test --release --test opencl --no-run 2>&1 | grep -o 'target/release/deps/opencl-[a-z0-9]*')" .bench/opencl-tests
# (the OpenCL tests' binary; without it that step is skipped).
B=target/release/microrender
SP=.bench/scenes/sponza-dabrovic/sponza.xml
O=${OUT:-/tmp/out}; mkdir -p $O
nvidia-smi --query-gpu=name,driver_version --format=csv,noheader > $O/gpu.txt
if [ -x .bench/opencl-tests ]; then
  ( cd .bench && MICRORENDER_REQUIRE_OPENCL=1 timeout 200 ./opencl-tests 2>&1 | tail -30 ) > $O/opencl-tests.txt
fi
P="--integrator photon --width 1920 --height 1080 --spp 1 --param micro_points=1000000 --param micro_resolution=8"
run() { local name=$1; shift; local t0=$(date +%s%N); timeout 150 $B render $SP $P "$@" -o $O/$name.png > $O/$name.log 2>&1; local rc=$?; echo "$name rc=$rc $(( ($(date +%s%N) - t0) / 1000000 )) ms" >> $O/frames.txt; }
run micro_t16 --gather micro --device gpu --param micro_threshold=16 --micro-cache /tmp/sp.mc
run micro_t16_cached --gather micro --device gpu --param micro_threshold=16 --micro-cache /tmp/sp.mc
run micro_t1_cached --gather micro --device gpu --param micro_threshold=1 --micro-cache /tmp/sp.mc
run raytrace --gather raytrace
echo "== gpu"; cat $O/gpu.txt
echo "== opencl tests"; grep -E "test result|FAILED|panicked" $O/opencl-tests.txt 2>/dev/null
echo "== frames"; cat $O/frames.txt
for f in $O/*.log; do echo "== $(basename $f)"; grep -E "final gather|hierarchy|eye pass|photon cache|micro cache" $f | head -6; done
