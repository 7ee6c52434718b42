"""OpenCV (cv2.FileStorage, cv2.projectPoints) and PyYAML read the calibration files the rig writes
beside calibration.toml, and they project like the rig does.

Usage: python opencv_ros_read_calibration.py EXPECTED_JSON

EXPECTED_JSON holds {"points": [[x, y, z], ...], "cameras": [{"name", "opencv", "ros", "width",
"height", "pixels": [[u, v], ...]}, ...]}: the files of each camera and the rig's own projections of
the points (world frame). Prints the largest pixel difference per camera and tool, then
"N passed, 0 failed"; exits non-zero naming the camera, file and field that differ.

(a) OpenCV: the FileStorage YAML opened by cv2.FileStorage; its camera_matrix,
    distortion_coefficients, rvec and tvec given to cv2.projectPoints; R must be Rodrigues(rvec).
(b) ROS: the camera_info YAML loaded by PyYAML and checked as camera_calibration_parsers reads
    it (image_width / image_height integers, camera_matrix 3 x 3 row-major, distortion_model
    plumb_bob with 5 coefficients or rational_polynomial with 8, rectification_matrix the identity,
    projection_matrix 3 x 4 = [K | 0] for a mono camera, every data entry a float); its K and D
    given to cv2.projectPoints with the OpenCV file's pose.
"""

import json
import sys

import cv2
import numpy as np
import yaml

TOLERANCE_PX = 1e-6


def fail(message):
    print(f"FAIL: {message}")
    sys.exit(1)


def read_opencv(path, cam):
    fs = cv2.FileStorage(path, cv2.FILE_STORAGE_READ)
    if not fs.isOpened():
        fail(f"{path}: cv2.FileStorage cannot open it")
    width = fs.getNode("image_width")
    height = fs.getNode("image_height")
    if not (width.isInt() and height.isInt()):
        fail(f"{path}: image_width / image_height are not integers")
    if (int(width.real()), int(height.real())) != (cam["width"], cam["height"]):
        fail(f"{path}: size {width.real()} x {height.real()}, the rig {cam['width']} x {cam['height']}")
    if fs.getNode("camera_name").string() != cam["name"]:
        fail(f"{path}: camera_name {fs.getNode('camera_name').string()!r}, expected {cam['name']!r}")
    k = fs.getNode("camera_matrix").mat()
    d = fs.getNode("distortion_coefficients").mat()
    rvec = fs.getNode("rvec").mat()
    tvec = fs.getNode("tvec").mat()
    r = fs.getNode("R").mat()
    for key, m, shape in [("camera_matrix", k, (3, 3)), ("distortion_coefficients", d, (5, 1)),
                          ("rvec", rvec, (3, 1)), ("tvec", tvec, (3, 1)), ("R", r, (3, 3))]:
        if m is None or m.shape != shape or m.dtype != np.float64:
            fail(f"{path}: {key} is {None if m is None else (m.shape, m.dtype)}, expected {shape} float64")
    if np.abs(cv2.Rodrigues(rvec)[0] - r).max() > 1e-12:
        fail(f"{path}: R is not Rodrigues(rvec)")
    rms = fs.getNode("avg_reprojection_error")
    if not rms.isReal():
        fail(f"{path}: no avg_reprojection_error")
    fs.release()
    return k, d, rvec, tvec


def read_ros(path, cam, k_opencv, d_opencv):
    with open(path) as f:
        doc = yaml.safe_load(f)
    for key in ["image_width", "image_height", "camera_name", "camera_matrix", "distortion_model",
                "distortion_coefficients", "rectification_matrix", "projection_matrix"]:
        if key not in doc:
            fail(f"{path}: no {key}")
    if not (isinstance(doc["image_width"], int) and isinstance(doc["image_height"], int)):
        fail(f"{path}: image_width / image_height are not integers")
    if (doc["image_width"], doc["image_height"]) != (cam["width"], cam["height"]):
        fail(f"{path}: size differs from the rig's")
    if doc["camera_name"] != cam["name"]:
        fail(f"{path}: camera_name {doc['camera_name']!r}, expected {cam['name']!r}")

    def matrix(key, rows, cols=None):
        m = doc[key]
        if set(m) != {"rows", "cols", "data"}:
            fail(f"{path}: {key} has keys {sorted(m)}")
        if m["rows"] != rows or (cols is not None and m["cols"] != cols):
            fail(f"{path}: {key} is {m['rows']} x {m['cols']}")
        data = m["data"]
        if len(data) != m["rows"] * m["cols"] or not all(isinstance(v, float) for v in data):
            fail(f"{path}: {key} data {data} is not {m['rows']} x {m['cols']} floats")
        return np.array(data, dtype=float).reshape(m["rows"], m["cols"])

    k = matrix("camera_matrix", 3, 3)
    d = matrix("distortion_coefficients", 1)
    r = matrix("rectification_matrix", 3, 3)
    p = matrix("projection_matrix", 3, 4)
    model = doc["distortion_model"]
    if (model, d.shape[1]) not in [("plumb_bob", 5), ("rational_polynomial", 8)]:
        fail(f"{path}: distortion_model {model} with {d.shape[1]} coefficients")
    if not np.array_equal(r, np.eye(3)):
        fail(f"{path}: rectification_matrix {r.tolist()} is not the identity of a mono camera")
    if not np.array_equal(p, np.hstack([k, np.zeros((3, 1))])):
        fail(f"{path}: projection_matrix {p.tolist()} is not [K | 0]")
    if not (np.array_equal(k, k_opencv) and np.array_equal(d.ravel(), d_opencv.ravel())):
        fail(f"{path}: K or D differ from the OpenCV file's")
    if k[0, 1] != 0 or k[1, 0] != 0 or list(k[2]) != [0, 0, 1]:
        fail(f"{path}: camera_matrix {k.tolist()} is not row-major [fx 0 cx; 0 fy cy; 0 0 1]")
    return k, d


expected = json.load(open(sys.argv[1]))
points = np.array(expected["points"], dtype=float).reshape(-1, 1, 3)
checks = 0
for cam in expected["cameras"]:
    rig_pixels = np.array(cam["pixels"], dtype=float)
    k, d, rvec, tvec = read_opencv(cam["opencv"], cam)
    ros_k, ros_d = read_ros(cam["ros"], cam, k, d)
    for tool, kk, dd in [("opencv", k, d), ("ros", ros_k, ros_d)]:
        projected, _ = cv2.projectPoints(points, rvec, tvec, kk, dd)
        error = np.abs(projected.reshape(-1, 2) - rig_pixels).max()
        print(f"{tool}: {cam['name']} max |cv2.projectPoints - rig| = {error:.3e} px over {len(rig_pixels)} points")
        if not error <= TOLERANCE_PX:
            fail(f"{cam['name']}: cv2.projectPoints with the {tool} file gives {projected.reshape(-1, 2).tolist()}, "
                 f"the rig {rig_pixels.tolist()} ({error} px)")
        checks += 1
print(f"cv2 {cv2.__version__}, PyYAML {yaml.__version__}")
print(f"{checks} passed, 0 failed")
