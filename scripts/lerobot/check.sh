#!/usr/bin/env bash
# Checks a dataset written by `rig export lerobot` with LeRobot 0.7 itself (not in CI: lerobot
# pulls torch, about 6 GB). See scripts/lerobot/README.md.
#
#   scripts/lerobot/check.sh [DATASET]
#
# Without DATASET it records two 4.2 s mocap demos on the simulated rig (2 cameras), exports
# them with the default (LeRobot's) encoding into a temporary directory and checks that.
# Environment: RIG (the rig binary, default target/release/rig), PYTHON (a Python >= 3.12,
# default python3.12), LEROBOT_VENV (default target/lerobot-venv), LEROBOT_VIZ=1 to also save
# a lerobot-dataset-viz recording of episode 0 (installs lerobot[dataset-viz]).
set -euo pipefail

here="$(cd "$(dirname "$0")" && pwd)"
root="$(cd "$here/../.." && pwd)"
rig="${RIG:-$root/target/release/rig}"
python="${PYTHON:-python3.12}"
venv="${LEROBOT_VENV:-$root/target/lerobot-venv}"
extras="dataset"
if [[ "${LEROBOT_VIZ:-0}" == 1 ]]; then extras="dataset,dataset-viz"; fi

if [[ ! -x "$venv/bin/python" ]] || ! "$venv/bin/python" -c "import lerobot, av" 2>/dev/null; then
  echo "making $venv with lerobot[$extras]==0.7.1 (several GB, minutes)"
  "$python" -m venv "$venv"
  "$venv/bin/pip" install --quiet "lerobot[$extras]==0.7.1"
fi

dataset="${1:-}"
if [[ -z "$dataset" ]]; then
  work="$(mktemp -d)"
  trap 'rm -rf "$work"' EXIT
  for name in a b; do
    "$rig" record mocap --sim --cameras 2 --seconds 4.2 --out "$work/episodes" --name "$name" \
      --min-free-mb 10 | tail -1
  done
  "$rig" export lerobot "$work/episodes" --out "$work/dataset"
  dataset="$work/dataset"
fi

echo "== LeRobotDataset, every frame, delta_timestamps, stats against lerobot's compute_stats"
"$venv/bin/python" "$here/check_with_lerobot.py" "$dataset"
echo "== stats.json against the data (pyarrow)"
"$venv/bin/python" "$here/check_stats.py" "$dataset"
echo "== seek cost with PyAV, per camera"
for video in "$dataset"/videos/*/chunk-000/file-000.mp4; do
  "$venv/bin/python" "$here/seek_cost.py" "$video" 118 20
done
if [[ "${LEROBOT_VIZ:-0}" == 1 ]]; then
  echo "== lerobot-dataset-viz --save (the state and action plotted per named channel)"
  out="$(mktemp -d)"
  "$venv/bin/lerobot-dataset-viz" --repo-id local/rig --root "$dataset" --episode-index 0 \
    --save 1 --output-dir "$out" --num-workers 0
  ls -la "$out"
fi
