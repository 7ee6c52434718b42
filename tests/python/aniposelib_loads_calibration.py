"""aniposelib reads a calibration.toml written by the rig and projects like the rig does.

Usage: python aniposelib_loads_calibration.py CALIBRATION_TOML EXPECTED_JSON

EXPECTED_JSON holds {"names": [...], "points": [[x, y, z], ...], "pixels": [[[u, v], ...] per camera]}:
the rig's own projections of the points into each camera. Exits non-zero naming what differs.
"""

import json
import sys

import numpy as np
from aniposelib.cameras import CameraGroup

path, expected_path = sys.argv[1], sys.argv[2]
expected = json.load(open(expected_path))
group = CameraGroup.load(path)
names = [c.get_name() for c in group.cameras]
if names != expected["names"]:
    print(f"FAIL: camera names {names}, expected {expected['names']}")
    sys.exit(1)
points = np.array(expected["points"], dtype=float)
checks = 0
for cam, pixels in zip(group.cameras, expected["pixels"]):
    projected = cam.project(points).reshape(-1, 2)
    error = np.abs(projected - np.array(pixels)).max()
    if error > 1e-6:
        print(f"FAIL: {cam.get_name()} projects {projected.tolist()}, the rig {pixels} (max difference {error} px)")
        sys.exit(1)
    checks += 1
print(f"{checks} passed, 0 failed")
