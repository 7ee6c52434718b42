"""Checks a LeRobot dataset's meta/stats.json against its data, reading the parquet with pyarrow.

LeRobot 0.7 (`lerobot/datasets/compute_stats.py`) writes per feature `min max mean std count`
and the quantiles `q01 q10 q50 q90 q99`: each episode's from a 5000-bin histogram, then for the
dataset the smallest episode's value for q01..q50 and the largest for q90, q99; mean and std over
all frames. This recomputes every non-camera feature from `data/` and checks:

- each quantile lies within one histogram bin of the order statistic it estimates, per episode,
  and the dataset's value is the envelope of those;
- min, max, mean, std, count against the frames;
- the camera features' statistics have LeRobot's shape (3 x 1 x 1, in [0, 1]);
- a mocap dataset's `action` is the next frame's `observation.state`.

Usage: python check_stats.py DATASET. Prints a JSON summary; exits non-zero naming the first
problem. Needs pyarrow only.
"""

import json
import math
import sys
from pathlib import Path

import pyarrow.parquet as pq

QUANTILES = {"q01": 0.01, "q10": 0.10, "q50": 0.50, "q90": 0.90, "q99": 0.99}
KEYS = ["min", "max", "mean", "std", "count", *QUANTILES]


def fail(message):
    print(f"invalid stats: {message}", file=sys.stderr)
    sys.exit(1)


def check(condition, message):
    if not condition:
        fail(message)


def close(a, b, scale):
    return abs(a - b) <= 1e-6 * (1.0 + abs(scale))


def columns_of(values, shape):
    """The frames' values of a feature as one list per channel."""
    if shape == [1]:
        return [[float(v[0] if isinstance(v, list) else v) for v in values]]
    return [[float(row[i]) for row in values] for i in range(shape[0])]


def bracket(sorted_values, q):
    """Where LeRobot's histogram quantile of these values can lie."""
    n = len(sorted_values)
    lo, hi = sorted_values[0], sorted_values[-1]
    width = (hi - lo) / 5000 + 1e-6 * (1.0 + abs(hi))
    k = max(1, math.ceil(q * n))
    x = sorted_values[k - 1]
    return x - width, x + width


def check_feature(name, stats, per_episode):
    """`per_episode`: for each episode, its channels' values."""
    channels = len(per_episode[0])
    total = sum(len(ep[0]) for ep in per_episode)
    check(stats["count"] == [total], f"{name}: count {stats['count']}, {total} frames")
    for key in KEYS[:4] + list(QUANTILES):
        check(len(stats[key]) == channels, f"{name}: {key} has {len(stats[key])} of {channels}")
    checked = 0
    for c in range(channels):
        values = [v for ep in per_episode for v in ep[c]]
        mean = sum(values) / total
        std = math.sqrt(max(0.0, sum(v * v for v in values) / total - mean * mean))
        check(stats["min"][c] == min(values), f"{name}[{c}]: min {stats['min'][c]}")
        check(stats["max"][c] == max(values), f"{name}[{c}]: max {stats['max'][c]}")
        check(close(stats["mean"][c], mean, mean), f"{name}[{c}]: mean {stats['mean'][c]} vs {mean}")
        check(close(stats["std"][c], std, mean), f"{name}[{c}]: std {stats['std'][c]} vs {std}")
        previous = -math.inf
        for key, q in QUANTILES.items():
            value = stats[key][c]
            check(previous <= value, f"{name}[{c}]: {key} {value} below the quantile before it")
            previous = value
            brackets = []
            for ep in per_episode:
                s = sorted(ep[c])
                if len(s) < 2:
                    m = sum(s) / len(s)
                    brackets.append((m - 1e-9, m + 1e-9))
                else:
                    brackets.append(bracket(s, q))
            pick = min if q <= 0.5 else max
            lo = pick(b[0] for b in brackets)
            hi = pick(b[1] for b in brackets)
            check(lo <= value <= hi, f"{name}[{c}]: {key} {value} outside [{lo}, {hi}]")
            checked += 1
    return checked


def check_image(name, stats):
    for key in KEYS:
        check(key in stats, f"{name}: no {key}")
    for key in KEYS:
        if key == "count":
            continue
        value = stats[key]
        check(len(value) == 3 and all(len(v) == 1 and len(v[0]) == 1 for v in value),
              f"{name}: {key} is not 3 x 1 x 1")
        check(all(0.0 <= v[0][0] <= 1.0 for v in value), f"{name}: {key} outside [0, 1]")
    for c in range(3):
        qs = [stats[k][c][0][0] for k in QUANTILES]
        check(qs == sorted(qs), f"{name}[{c}]: quantiles out of order {qs}")
        check(stats["min"][c][0][0] <= qs[0] and qs[-1] <= stats["max"][c][0][0],
              f"{name}[{c}]: quantiles outside min..max")


def main(root):
    root = Path(root)
    info = json.loads((root / "meta" / "info.json").read_text())
    stats = json.loads((root / "meta" / "stats.json").read_text())
    episodes = pq.read_table(root / "meta" / "episodes" / "chunk-000" / "file-000.parquet").to_pylist()
    data = pq.read_table(root / "data" / "chunk-000" / "file-000.parquet")
    checked = 0
    features = 0
    for name, feature in info["features"].items():
        check(name in stats, f"stats.json has no {name}")
        for key in KEYS:
            check(key in stats[name], f"stats of {name} have no {key}")
        features += 1
        if feature["dtype"] == "video":
            check_image(name, stats[name])
            continue
        values = data.column(name).to_pylist()
        per_episode = []
        for ep in episodes:
            span = values[ep["dataset_from_index"]:ep["dataset_to_index"]]
            per_episode.append(columns_of(span, feature["shape"]))
        checked += check_feature(name, stats[name], per_episode)
    if info["robot_type"] == "human_mocap":
        state = data.column("observation.state").to_pylist()
        action = data.column("action").to_pylist()
        for ep in episodes:
            start, end = ep["dataset_from_index"], ep["dataset_to_index"]
            for k in range(start, end):
                nxt = min(k + 1, end - 1)
                check(action[k] == state[nxt], f"frame {k}: action is not the next frame's state")
        names = info["features"]["observation.state"]["names"]
        check(len(names) == len(state[0]), "observation.state names do not match its width")
    print(json.dumps({"features": features, "quantiles_checked": checked,
                      "frames": data.num_rows}))


if __name__ == "__main__":
    main(sys.argv[1])
