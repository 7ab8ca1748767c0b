#!/usr/bin/env bash
# Counts the instructions of the CPU micro gather (traversal + pixel set-up only) with callgrind:
# deterministic, unlike wall-clock timings on a shared machine. The figures in BENCHMARKS.md
# ("callgrind, Sponza 100 k points, 2368 buffers") come from this command.
#   tools/callgrind-gather.sh [BINARY] [OUTFILE]     env: R (resolution, 8), T (threshold, 16),
#   G (gather grid, 64x36: every grid point is timed, in pixel order)
# Needs valgrind and ../shared; one thread, about a minute at R = 8, four at R = 16.
set -euo pipefail
cd "$(dirname "$0")/.."
bin=${1:-target/release/microrender}
out=${2:-/tmp/callgrind.gather.out}
valgrind --tool=callgrind --callgrind-out-file="$out" \
  --toggle-collect='*traverse_with*' --toggle-collect='*setup_directions*' \
  "$bin" bench ../shared/scenes/sponza-dabrovic/sponza.xml --gather "${G:-64x36}" --res "${R:-8}" \
  --points 100000 --param diffuse_photons=100000 --param diffuse_radius=0.3 --param bounces=4 \
  --param micro_threshold="${T:-16}" --device cpu --fg-samples 1 --cpu-points 1000000 \
  --check-points 64 --reference-samples 16 --threads 1 \
  --out /tmp/callgrind.bench.json --markdown /tmp/callgrind.bench.md 2>&1 |
  grep -E "micro CPU|Collected"
