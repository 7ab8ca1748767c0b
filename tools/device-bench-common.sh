# Sourced by the device-bench scripts (on the device machine): paths, the photon settings every
# benchmark uses, and `run NAME SECONDS CMD…` (log in $R/NAME.log, exit status and time in
# $R/steps.txt).
set -u
B=./target/release/microrender
S=.bench/scenes
R=/tmp/r; mkdir -p $R
nvidia-smi --query-gpu=name,driver_version --format=csv,noheader > $R/gpu.txt 2>&1
run() { local name=$1 t=$2; shift 2; SECONDS=0; timeout $t "$@" > $R/$name.log 2>&1; echo "$name rc=$? ${SECONDS}s" >> $R/steps.txt; }
P="--param diffuse_photons=1000000 --param diffuse_radius=0.3 --param bounces=16"
SP=$S/sponza-dabrovic/sponza.xml
LR=$S/living-room-grey-white/scene-path.xml
