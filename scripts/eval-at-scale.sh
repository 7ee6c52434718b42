#!/usr/bin/env bash
# The paper's evaluation at scale (docs/simulation.md, "At scale"): COUNT held-out mocap demos per
# task, then the table of every method without noise and with the paper's σ = 1 mm on the human
# input, all on the simulated clock with every core.
#
#   scripts/eval-at-scale.sh OUT [COUNT] [MODELS] [SEEDS]
#
# OUT: where the demos (OUT/demos) and the tables (OUT/table-noise-0, OUT/table-noise-1mm) go;
# COUNT: demos per task (default 100, seeds 0 … COUNT-1: the held-out seeds, disjoint from the
# training demos' 100 … of docs/learned.md); MODELS: the learned method's models (rig train's
# --models), which adds the learned method's rows (every task's: scripts/train-models.sh MODELS
# SEEDS; assets/models has the bottle's only); SEEDS: with MODELS, the learned method on Ψs of
# training seeds 0 … SEEDS-1 (`rig train manifold-ohr --seeds SEEDS`), a row per seed and their
# spread in OUT/table-*/seeds.md (default 1). Demos already in OUT/demos are kept, so an
# interrupted run goes on where it stopped. Every step is timed (/usr/bin/time).
set -euo pipefail
out=${1:?usage: scripts/eval-at-scale.sh OUT [COUNT] [MODELS] [SEEDS]}
count=${2:-100}
models=${3:-}
seeds=${4:-1}
rig=${RIG:-target/release/rig}
[[ -x $rig ]] || cargo build --release --locked -p rig
methods=fingertip,fingertip-midjoint,oracle
learned=()
if [[ -n $models ]]; then
  methods=$methods,learned
  learned=(--models "$models" --seeds "$seeds")
fi
time=(/usr/bin/time -f "%e s wall, %U s user, %M KB")
for task in bottle bowl book; do
  "${time[@]}" "$rig" simulate demos --task "$task" --count "$count" --first-seed 0 \
    --cameras 6 --no-rehearsal --jobs 1 --out "$out/demos"
done
for noise in 0 0.001; do
  name=table-noise-$([[ $noise == 0 ]] && echo 0 || echo 1mm)
  "${time[@]}" "$rig" eval --task bottle,bowl,book --method "$methods" "${learned[@]}" \
    --episodes "$out/demos" --limit "$count" --noise "$noise" --out "$out/$name"
done
