"""Validates a LeRobot v3 dataset written by `rig export lerobot`, reading it with pyarrow.

Checks the layout of lerobot's `datasets/utils.py` (codebase v3.0): meta/info.json and its
features, the data, episodes and tasks parquet files, frame timestamps against the rate, the
episodes' global index ranges, and that every episode's video file exists. Prints a JSON summary;
exits non-zero naming the first problem.
"""

import json
import sys
from pathlib import Path

import pyarrow.parquet as pq

DEFAULT_FEATURES = {
    "timestamp": "float32",
    "frame_index": "int64",
    "episode_index": "int64",
    "index": "int64",
    "task_index": "int64",
}
INFO_KEYS = [
    "codebase_version", "robot_type", "total_episodes", "total_frames", "total_tasks",
    "chunks_size", "data_files_size_in_mb", "video_files_size_in_mb", "fps", "splits",
    "data_path", "video_path", "features",
]
VIDEO_INFO = ["video.height", "video.width", "video.codec", "video.pix_fmt",
              "video.is_depth_map", "video.fps", "video.channels", "has_audio"]


def fail(message):
    print(f"invalid dataset: {message}", file=sys.stderr)
    sys.exit(1)


def check(condition, message):
    if not condition:
        fail(message)


def main(root):
    root = Path(root)
    info = json.loads((root / "meta" / "info.json").read_text())
    for key in INFO_KEYS:
        check(key in info, f"info.json has no {key!r}")
    check(info["codebase_version"] == "v3.0", f"codebase_version {info['codebase_version']}")
    fps = info["fps"]
    features = info["features"]
    for name, dtype in DEFAULT_FEATURES.items():
        check(name in features, f"feature {name} missing")
        check(features[name]["dtype"] == dtype, f"feature {name} is {features[name]['dtype']}")
    if info["robot_type"] == "xarm6_allegro":
        # Teleop datasets: the action sent (R) and the measured robot, as lerobot names them.
        for name, width in (("action", 25), ("observation.state", 22)):
            check(name in features, f"a robot dataset has no {name}")
            check(features[name]["shape"] == [width], f"{name} has shape {features[name]['shape']}")
    videos = []
    for name, feature in features.items():
        for key in ("dtype", "shape", "names"):
            check(key in feature, f"feature {name} has no {key}")
        if feature["dtype"] == "video":
            videos.append(name)
            check(len(feature["shape"]) == 3, f"{name}: a video's shape has 3 entries")
            for key in VIDEO_INFO:
                check(key in feature.get("info", {}), f"{name}: info has no {key}")
            check(feature["info"]["video.fps"] == fps, f"{name}: video.fps differs")
        elif feature["names"] is not None:
            check(len(feature["names"]) == feature["shape"][0],
                  f"{name}: {len(feature['names'])} names for shape {feature['shape']}")

    # Episodes.
    episodes = pq.read_table(root / "meta" / "episodes" / "chunk-000" / "file-000.parquet")
    columns = set(episodes.column_names)
    needed = ["episode_index", "tasks", "length", "data/chunk_index", "data/file_index",
              "dataset_from_index", "dataset_to_index",
              "meta/episodes/chunk_index", "meta/episodes/file_index"]
    for video in videos:
        needed += [f"videos/{video}/{c}" for c in
                   ("chunk_index", "file_index", "from_timestamp", "to_timestamp")]
    for c in needed:
        check(c in columns, f"the episodes table has no column {c}")
    rows = episodes.to_pylist()
    check(len(rows) == info["total_episodes"], "total_episodes differs from the episodes table")
    check(info["splits"]["train"] == f"0:{len(rows)}", f"splits {info['splits']}")

    # Data: every file the episodes name.
    files = sorted({(r["data/chunk_index"], r["data/file_index"]) for r in rows})
    tables = [pq.read_table(root / info["data_path"].format(chunk_index=c, file_index=f))
              for c, f in files]
    frames = [row for t in tables for row in t.to_pylist()]
    check(len(frames) == info["total_frames"], f"{len(frames)} frames, info says {info['total_frames']}")
    for t in tables:
        for name, feature in features.items():
            if feature["dtype"] == "video":
                continue
            check(name in t.column_names, f"the data has no column {name}")
            column = t.schema.field(name).type
            if feature["shape"] != [1]:
                check(getattr(column, "list_size", None) == feature["shape"][0],
                      f"{name} is {column}, shape {feature['shape']}")
    check([f["index"] for f in frames] == list(range(len(frames))), "index is not 0..N")
    for r in rows:
        start, end = r["dataset_from_index"], r["dataset_to_index"]
        check(end - start == r["length"], f"episode {r['episode_index']}: range vs length")
        span = frames[start:end]
        check(all(f["episode_index"] == r["episode_index"] for f in span),
              f"episode {r['episode_index']}: frames of another episode in its range")
        for k, f in enumerate(span):
            check(f["frame_index"] == k, f"episode {r['episode_index']}: frame_index {f['frame_index']} at {k}")
            check(abs(f["timestamp"] - k / fps) < 1e-4,
                  f"episode {r['episode_index']} frame {k}: timestamp {f['timestamp']}")
        check(len(r["tasks"]) >= 1, f"episode {r['episode_index']} has no task")
        for video in videos:
            path = root / info["video_path"].format(
                video_key=video,
                chunk_index=r[f"videos/{video}/chunk_index"],
                file_index=r[f"videos/{video}/file_index"])
            check(path.is_file(), f"{path} is missing")
            duration = r[f"videos/{video}/to_timestamp"] - r[f"videos/{video}/from_timestamp"]
            check(abs(duration - r["length"] / fps) < 1e-6,
                  f"episode {r['episode_index']}: {video} spans {duration} s for {r['length']} frames")

    # Tasks: indexed by the task string.
    tasks = pq.read_table(root / "meta" / "tasks.parquet")
    check({"task_index", "task"} <= set(tasks.column_names), f"tasks columns {tasks.column_names}")
    pandas = json.loads(tasks.schema.metadata[b"pandas"])
    check(pandas["index_columns"] == ["task"], "tasks.parquet is not indexed by task")
    check(tasks.num_rows == info["total_tasks"], "total_tasks differs from tasks.parquet")
    task_names = set(tasks.column("task").to_pylist())
    for r in rows:
        check(set(r["tasks"]) <= task_names, f"episode {r['episode_index']}: unknown task")
    stats = json.loads((root / "meta" / "stats.json").read_text())
    for name, s in stats.items():
        check(name in features, f"stats for an unknown feature {name}")
        for key in ("min", "max", "mean", "std", "count"):
            check(key in s, f"stats of {name} have no {key}")

    print(json.dumps({
        "episodes": len(rows),
        "frames": len(frames),
        "videos": videos,
        "tasks": sorted(task_names),
        "lengths": [r["length"] for r in rows],
    }))


if __name__ == "__main__":
    main(sys.argv[1])
