#!/usr/bin/env bash
# Reproduces the small trained models that ship in assets/models (docs/learned.md, "Shipped
# models"): Ω, shared by the tasks, and the bottle task's ψ and Ψ, on demos disjoint from the
# held-out seeds 0 … 99 that `rig demo` and `rig eval` replay.
#
#   scripts/train-shipped-models.sh [OUT]
#
# 10 mocap demos per task (seeds 100 … 109, 6 cameras), then Ω (64 wide, 2 layers × 4 heads, 5
# epochs, on the 30 mocap demos), then the bottle's ψ, E and Ψ by scripts/train-models.sh (its
# recipe: 20 robot demos of seeds 100 … 119, ψ 64 wide 60 epochs, E 60 latent iterations, Ψ 64
# wide 30 epochs, training seed 0). OUT (default assets/models) receives each model's card.json
# and model.safetensors: regressor/, bottle/manifold-oh/, bottle/manifold-ohr/. The demos, the
# triplets, the checkpoints and the loss plots stay in a temporary folder, which the script names
# at the end. Every step is timed (/usr/bin/time).
set -euo pipefail
out=${1:-assets/models}
rig=${RIG:-target/release/rig}
[[ -x $rig ]] || cargo build --release --locked -p rig
work=$(mktemp -d -t rig-shipped-models.XXXXXX)
models=$work/models
mocap=$models/demos/mocap
time=(/usr/bin/time -f "%e s wall, %U s user, %M KB")
for task in bottle bowl book; do
  "${time[@]}" "$rig" simulate demos --task "$task" --count 10 --first-seed 100 --cameras 6 \
    --no-rehearsal --out "$mocap/$task"
done
"${time[@]}" "$rig" train regressor --episodes "$mocap/bottle" "$mocap/bowl" "$mocap/book" \
  --models "$models" --epochs 5 --width 64 --layers 2 --heads 4
# The same demo command again finds the bottle's 10 demos recorded and keeps them.
RIG=$rig TASKS=bottle "$(dirname "$0")/train-models.sh" "$models" 1
for model in regressor bottle/manifold-oh bottle/manifold-ohr; do
  mkdir -p "$out/$model"
  cp "$models/$model/card.json" "$models/$model/model.safetensors" "$out/$model/"
done
echo "models in $out; demos, triplets and checkpoints in $work"
