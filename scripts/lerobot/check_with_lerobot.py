"""Checks a dataset written by `rig export lerobot` with LeRobot itself (lerobot 0.7).

- `LeRobotDataset` loads it; every frame reads (every camera decoded);
- `delta_timestamps` windows (state and camera one frame back, action two frames ahead) read;
- the time to fetch frame 118 (or the last) of episode 0 with LeRobot's default decoder;
- `meta/stats.json` against LeRobot's own `compute_stats` (`get_feature_stats` per episode,
  `aggregate_stats`) run on the dataset's data: the largest difference of each statistic,
  relative to the channel's range.

Usage: python check_with_lerobot.py DATASET. Prints JSON; exits non-zero on the first failure.
Run it through scripts/lerobot/check.sh, which makes the virtualenv.
"""

import json
import statistics
import sys
import time
from pathlib import Path

import numpy as np
from lerobot.datasets.compute_stats import aggregate_stats, get_feature_stats
from lerobot.datasets.lerobot_dataset import LeRobotDataset

STATS = ["min", "max", "mean", "std", "q01", "q10", "q50", "q90", "q99"]


def compare_stats(dataset, ours):
    """LeRobot's statistics of the non-camera features against ours."""
    features = {k: f for k, f in dataset.meta.features.items() if f["dtype"] not in ("video", "image", "string")}
    table = dataset.hf_dataset.with_format("numpy")
    episodes = np.asarray(table["episode_index"])
    per_episode = []
    for e in sorted(set(episodes.tolist())):
        rows = np.nonzero(episodes == e)[0]
        stats = {}
        for key in features:
            data = np.asarray(table[key])[rows].astype(np.float32)
            stats[key] = get_feature_stats(data, axis=0, keepdims=data.ndim == 1)
        per_episode.append(stats)
    theirs = aggregate_stats(per_episode)
    worst = {}
    for key in features:
        for s in STATS:
            a = np.asarray(ours[key][s], dtype=np.float64).reshape(-1)
            b = np.asarray(theirs[key][s], dtype=np.float64).reshape(-1)
            span = np.asarray(theirs[key]["max"], dtype=np.float64).reshape(-1) - np.asarray(
                theirs[key]["min"], dtype=np.float64).reshape(-1)
            diff = np.abs(a - b) / np.maximum(span, 1e-9)
            worst[s] = max(worst.get(s, 0.0), float(diff.max()))
        if list(ours[key]["count"]) != [int(theirs[key]["count"][0])]:
            raise SystemExit(f"{key}: count {ours[key]['count']} vs {theirs[key]['count']}")
    return worst


def main(root):
    root = Path(root)
    started = time.perf_counter()
    dataset = LeRobotDataset("local/rig", root=root)
    loaded = time.perf_counter() - started
    cameras = dataset.meta.camera_keys
    n = len(dataset)
    started = time.perf_counter()
    for i in range(n):
        item = dataset[i]
        for c in cameras:
            assert item[c].shape[0] == 3, f"frame {i}: {c} has shape {tuple(item[c].shape)}"
    every_frame = time.perf_counter() - started

    fps = dataset.fps
    deltas = {"observation.state": [-1 / fps, 0.0], "action": [0.0, 1 / fps, 2 / fps]}
    for c in cameras:
        deltas[c] = [-1 / fps, 0.0]
    windowed = LeRobotDataset("local/rig", root=root, delta_timestamps=deltas)
    item = windowed[min(10, n - 1)]
    shapes = {k: list(item[k].shape) for k in deltas}
    assert shapes["action"][0] == 3 and shapes["observation.state"][0] == 2, shapes

    frame = min(118, dataset.meta.episodes[0]["length"] - 1)
    times = []
    for _ in range(10):
        fresh = LeRobotDataset("local/rig", root=root)
        started = time.perf_counter()
        fresh[frame]
        times.append((time.perf_counter() - started) * 1e3)

    ours = json.loads((root / "meta" / "stats.json").read_text())
    missing = [k for k in dataset.meta.features if k not in ours]
    assert not missing, f"stats.json lacks {missing}"
    worst = compare_stats(dataset, ours)
    print(json.dumps({
        "frames": n,
        "episodes": dataset.meta.total_episodes,
        "cameras": cameras,
        "load_s": round(loaded, 3),
        "every_frame_s": round(every_frame, 2),
        "delta_timestamps_shapes": shapes,
        f"fetch_frame_{frame}_ms_median": round(statistics.median(times), 1),
        "stats_worst_relative_difference": {k: round(v, 6) for k, v in worst.items()},
    }, indent=1))


if __name__ == "__main__":
    main(sys.argv[1])
