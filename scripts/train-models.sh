#!/usr/bin/env bash
# The learned method's models for every task (docs/learned.md's recipe), for the full table of
# scripts/eval-at-scale.sh: per task 10 mocap demos (seeds 100 … 109, 6 cameras) and 20 robot
# demos (seeds 100 … 119), ψ (64 wide, 60 epochs), E (60 latent iterations) and Ψ (64 wide, 30
# epochs) once per training seed 0 … SEEDS-1, all on the shipped Ω (assets/models/regressor,
# which scripts/train-shipped-models.sh reproduces), copied into MODELS unless one is there.
#
#   scripts/train-models.sh MODELS [SEEDS]
#
# MODELS receives regressor/ and, per task, manifold-oh/, triplets/, manifold-ohr/ (Ψ of seed 0)
# and manifold-ohr-seed-K/ (seeds 1 … SEEDS-1; default SEEDS 3), then
# `scripts/eval-at-scale.sh OUT 100 MODELS SEEDS`. The demos go to MODELS/demos (disjoint from
# the held-out seeds 0 … 99). Every step is timed (/usr/bin/time). Demos already recorded are
# kept and a training whose checkpoint is there resumes from it, so an interrupted run goes on
# where it stopped. TASKS (default "bowl book bottle") picks the tasks; with MODELS/regressor
# already there (scripts/train-shipped-models.sh trains Ω there first) it is kept. Measured: 52
# minutes on a 2-vCPU VM beside a recording job (docs/simulation.md).
set -euo pipefail
models=${1:?usage: scripts/train-models.sh MODELS [SEEDS]}
seeds=${2:-3}
rig=${RIG:-target/release/rig}
[[ -x $rig ]] || cargo build --release --locked -p rig
mkdir -p "$models"
[[ -d $models/regressor ]] || cp -r assets/models/regressor "$models/"
time=(/usr/bin/time -f "%e s wall, %U s user, %M KB")
for task in ${TASKS:-bowl book bottle}; do
  "${time[@]}" "$rig" simulate demos --task "$task" --count 10 --first-seed 100 --cameras 6 \
    --no-rehearsal --out "$models/demos/mocap/$task"
  "${time[@]}" "$rig" simulate demos --task "$task" --kind teleop --count 20 --first-seed 100 \
    --cameras 0 --out "$models/demos/teleop/$task"
  "${time[@]}" "$rig" train manifold-oh --task "$task" --episodes "$models/demos/mocap/$task" \
    --models "$models" --width 64 --epochs 60
  "${time[@]}" "$rig" synthesize --task "$task" --episodes "$models/demos/teleop/$task" \
    --models "$models" --iterations 60
  "${time[@]}" "$rig" train manifold-ohr --task "$task" --models "$models" --width 64 \
    --epochs 30 --seeds "$seeds"
done
echo "models in $models: scripts/eval-at-scale.sh OUT 100 $models $seeds"
