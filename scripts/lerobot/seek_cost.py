"""The cost of fetching one frame of a LeRobot dataset's video, as LeRobot's PyAV reader does it.

`lerobot.datasets.video_utils.decode_video_frames_pyav`: open the file, seek to the keyframe at
or before the frame's time, decode forward to the frame. Its cost grows with the distance from
the previous keyframe, which the encoder's keyframe interval (`g`) bounds.

Usage: python seek_cost.py VIDEO.mp4 [FRAME [REPEATS]]   (default frame 118, 20 repeats)
Prints JSON: the frames decoded to reach it, the keyframes' count, the median and best time (ms).
Needs PyAV (`pip install av`).
"""

import json
import statistics
import sys
import time

import av


def fetch(path, frame):
    """Decodes `frame` as LeRobot's PyAV reader does; returns the frames decoded."""
    with av.open(path) as container:
        stream = container.streams.video[0]
        fps = float(stream.average_rate)
        ts = frame / fps
        container.seek(round(ts / stream.time_base) - 1, backward=True, any_frame=False,
                       stream=stream)
        decoded = 0
        for f in container.decode(stream):
            if f.pts is None:
                continue
            decoded += 1
            f.to_ndarray(format="rgb24")
            if float(f.pts * stream.time_base) >= ts - 1e-6:
                return decoded
    raise SystemExit(f"{path}: frame {frame} not reached")


def keyframes(path):
    with av.open(path) as container:
        stream = container.streams.video[0]
        return sum(1 for p in container.demux(stream) if p.is_keyframe)


def main():
    path = sys.argv[1]
    frame = int(sys.argv[2]) if len(sys.argv) > 2 else 118
    repeats = int(sys.argv[3]) if len(sys.argv) > 3 else 20
    times = []
    decoded = 0
    for _ in range(repeats):
        start = time.perf_counter()
        decoded = fetch(path, frame)
        times.append((time.perf_counter() - start) * 1e3)
    print(json.dumps({
        "video": path,
        "frame": frame,
        "frames_decoded": decoded,
        "keyframes": keyframes(path),
        "median_ms": round(statistics.median(times), 2),
        "best_ms": round(min(times), 2),
    }))


if __name__ == "__main__":
    main()
