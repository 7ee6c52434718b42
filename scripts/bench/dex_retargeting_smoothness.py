#!/usr/bin/env python3
"""dex-retargeting's smoothness figures on the rig's human hand sequence (issue 24, check side).

Runs dex-retargeting (`pip install dex_retargeting`, it imports torch) on the sequence that
`retarget::smoothness::write_sequence_json` writes (format `rig-hand-sequence/1`, documented in
that Rust module), against the rig's own Allegro URDF, and measures for each method what the Rust
side measures for ours:

- jitter: mean |q[k+1] - 2 q[k] + q[k-1]| over frames k = 1 .. n-2 and the 16 joints, rad;
- steps over the velocity limit: count of (k, j), k = 1 .. n-1, with |q[k][j] - q[k-1][j]| * rate
  above the joint's URDF velocity limit (a NaN step counts as over);
- fingertip error: distance between the robot's `link_*_tip` positions (pinocchio forward
  kinematics of dex-retargeting's own robot model, in `palm_link`) and the sequence's fingertip
  targets `targets[k][0..4]` (our Fingertip IK's targets, scale `allegro_scale`), mean and max, m;
- µs per frame: wall time of `SeqRetargeting.retarget` per frame (mean, median, p99).

Methods (dex-retargeting's defaults otherwise: normal_delta 4e-3, huber_delta 2e-2, DexPilot's
project 3 cm / escape 5 cm, eta1 1e-4, eta2 3e-2, SLSQP):

- `position`: PositionOptimizer on the four fingertip links, targets = `targets[k][0..4]` (our
  `fingertip`);
- `position-midjoint`: PositionOptimizer on the tips and middle links of dex-retargeting's offline
  Allegro config, targets = `targets[k][0..8]` (our `fingertip-midjoint`, but with equal weights);
- `vector`: dex-retargeting's teleop Allegro config (wrist -> tip vectors, scaling 1.6);
- `dexpilot`: dex-retargeting's teleop Allegro DexPilot config (scaling 1.6);
- `position-floor` (only when named): no retargeter, the closest fingertip fit per frame (see
  `run_floor`), a lower bound for every method's fingertip error on the sequence.

Each method is reported twice: `raw` (the optimiser's output, no output filter, as our
retargeters' default `low_pass = 1`) and `lp` (with the config's low-pass filter, alpha 0.2 for
the teleop configs). dex-retargeting warm-starts from its unfiltered previous solution, so the
filtered series is computed from the same run (exactly what SeqRetargeting returns with its
filter on).

Joint order of the output: the URDF's revolute joints in file order (joint_0.0 .. joint_15.0, the
rig's CAN order), mapped from pinocchio's order by name.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import math
import os
import sys
import time
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np

FORMAT = "rig-hand-sequence/1"
HERE = Path(__file__).resolve().parent
DEFAULT_URDF = HERE.parent.parent / "assets" / "robots" / "allegro_right.urdf"
DEFAULT_SEQUENCE = Path("target/hand-sequences/sequence.json")

# dex-retargeting's Allegro link names (its configs), which the rig's URDF shares.
TIP_LINKS = ["link_3.0_tip", "link_7.0_tip", "link_11.0_tip", "link_15.0_tip"]
MID_LINKS = ["link_2.0", "link_6.0", "link_10.0", "link_14.0"]
# MediaPipe indices of the human points matched to TIP_LINKS and MID_LINKS.
TIP_HUMAN = [8, 12, 16, 4]
MID_HUMAN = [6, 10, 14, 2]
WRIST_IN_PALM = np.array([0.0, 0.0, -0.095])
METHODS = ["position", "position-midjoint", "vector", "dexpilot"]
# Not a retargeter: the closest fingertip fit per frame (see run_floor); asked for by name.
EXTRA_METHODS = ["position-floor"]
# The teleop configs' filter (configs/teleop/allegro_hand_right*.yml).
TELEOP_LOW_PASS = 0.2


class BenchError(Exception):
    """A bad input: the message names the file and the value."""


@dataclass
class Sequence:
    """The human hand sequence of one file."""

    path: str
    rate_hz: float
    points: np.ndarray  # (n, 21, 3), canonical frame, unscaled, m
    targets: np.ndarray  # (n, 8, 3), palm_link frame, m
    target_links: list[str]
    allegro_scale: float
    synthetic: bool


@dataclass
class JointLimit:
    """One revolute joint of the URDF."""

    name: str
    lower: float
    upper: float
    velocity: float


def _finite_array(value, shape_tail, what: str, path: str) -> np.ndarray:
    """`value` as a float array of shape (n, *shape_tail), all finite, n >= 3."""
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise BenchError(f"{path}: `{what}` is not a numeric array ({e})") from e
    if arr.ndim != 1 + len(shape_tail) or tuple(arr.shape[1:]) != tuple(shape_tail):
        raise BenchError(
            f"{path}: `{what}` has shape {arr.shape}, expected (frames, {', '.join(map(str, shape_tail))})"
        )
    if arr.shape[0] < 3:
        raise BenchError(f"{path}: `{what}` has {arr.shape[0]} frames, at least 3 are needed")
    bad = np.argwhere(~np.isfinite(arr))
    if bad.size:
        raise BenchError(f"{path}: `{what}` has a non-finite value at index {bad[0].tolist()}")
    return arr


def load_sequence(path: str) -> Sequence:
    """Reads and validates a `rig-hand-sequence/1` file."""
    try:
        with open(path, encoding="utf-8") as f:
            doc = json.load(f)
    except (OSError, json.JSONDecodeError) as e:
        raise BenchError(f"{path}: cannot read the sequence ({e})") from e
    if doc.get("format") != FORMAT:
        raise BenchError(f"{path}: `format` is {doc.get('format')!r}, expected {FORMAT!r}")
    if doc.get("side", "right") != "right":
        raise BenchError(f"{path}: `side` is {doc.get('side')!r}; only the right hand is benchmarked")
    if doc.get("frame", "canonical") != "canonical":
        raise BenchError(f"{path}: `frame` is {doc.get('frame')!r}, expected 'canonical'")
    rate = doc.get("rate_hz")
    if not isinstance(rate, (int, float)) or not math.isfinite(rate) or not 1.0 <= rate <= 10000.0:
        raise BenchError(f"{path}: `rate_hz` is {rate!r}, expected a finite number in [1, 10000]")
    scale = doc.get("allegro_scale")
    if not isinstance(scale, (int, float)) or not math.isfinite(scale) or not 0.1 <= scale <= 10.0:
        raise BenchError(f"{path}: `allegro_scale` is {scale!r}, expected a finite number in [0.1, 10]")
    wrist_z = doc.get("wrist_z_in_palm", WRIST_IN_PALM[2])
    if not isinstance(wrist_z, (int, float)) or not abs(wrist_z - WRIST_IN_PALM[2]) < 1e-9:
        raise BenchError(
            f"{path}: `wrist_z_in_palm` is {wrist_z!r}; the URDF's wrist link is at {WRIST_IN_PALM[2]}"
        )
    points = _finite_array(doc.get("points"), (21, 3), "points", path)
    targets = _finite_array(doc.get("targets"), (8, 3), "targets", path)
    if targets.shape[0] != points.shape[0]:
        raise BenchError(
            f"{path}: `targets` has {targets.shape[0]} frames but `points` has {points.shape[0]}"
        )
    links = doc.get("target_links")
    if links != TIP_LINKS + MID_LINKS:
        raise BenchError(f"{path}: `target_links` is {links!r}, expected {TIP_LINKS + MID_LINKS!r}")
    return Sequence(
        path, float(rate), points, targets, links, float(scale), bool(doc.get("synthetic", False))
    )


def urdf_joint_limits(urdf_path: str) -> list[JointLimit]:
    """The revolute joints of the URDF in file order, with validated limits."""
    try:
        root = ET.parse(urdf_path).getroot()
    except (OSError, ET.ParseError) as e:
        raise BenchError(f"{urdf_path}: cannot read the URDF ({e})") from e
    joints = []
    for joint in root.iter("joint"):
        if joint.get("type") not in ("revolute", "prismatic"):
            continue
        name = joint.get("name")
        limit = joint.find("limit")
        if limit is None:
            raise BenchError(f"{urdf_path}: joint {name} has no <limit>")
        values = {}
        for key in ("lower", "upper", "velocity"):
            try:
                values[key] = float(limit.get(key, "nan"))
            except ValueError as e:
                raise BenchError(f"{urdf_path}: joint {name} limit {key} is not a number") from e
            if not math.isfinite(values[key]):
                raise BenchError(f"{urdf_path}: joint {name} limit {key} is missing or not finite")
        if not values["lower"] < values["upper"] or not values["velocity"] > 0.0:
            raise BenchError(f"{urdf_path}: joint {name} limits {values} are not lower < upper, velocity > 0")
        joints.append(JointLimit(name, values["lower"], values["upper"], values["velocity"]))
    if len(joints) != 16:
        raise BenchError(f"{urdf_path}: {len(joints)} actuated joints, the Allegro has 16")
    return joints


def method_config(method: str, urdf_path: str) -> dict:
    """dex-retargeting's config for a method, as its shipped Allegro configs write it."""
    common = {"urdf_path": urdf_path, "low_pass_alpha": -1.0}  # filter applied afterwards
    if method == "position":
        return common | {
            "type": "position",
            "target_link_names": TIP_LINKS,
            "target_link_human_indices": TIP_HUMAN,
        }
    if method == "position-midjoint":
        return common | {
            "type": "position",
            "target_link_names": TIP_LINKS + MID_LINKS,
            "target_link_human_indices": TIP_HUMAN + MID_HUMAN,
        }
    if method == "vector":  # configs/teleop/allegro_hand_right.yml
        return common | {
            "type": "vector",
            "target_origin_link_names": ["wrist"] * 4,
            "target_task_link_names": ["link_15.0_tip", "link_3.0_tip", "link_7.0_tip", "link_11.0_tip"],
            "scaling_factor": 1.6,
            "target_link_human_indices": [[0, 0, 0, 0], [4, 8, 12, 16]],
        }
    if method == "dexpilot":  # configs/teleop/allegro_hand_right_dexpilot.yml
        return common | {
            "type": "dexpilot",
            "wrist_link_name": "wrist",
            "finger_tip_link_names": ["link_15.0_tip", "link_3.0_tip", "link_7.0_tip", "link_11.0_tip"],
            "scaling_factor": 1.6,
        }
    raise BenchError(f"unknown method {method!r}; known: {', '.join(METHODS)}")


def reference_values(method: str, retargeting, seq: Sequence) -> np.ndarray:
    """Per-frame inputs of the method, as dex-retargeting's examples build them."""
    if method in ("position", "position-floor"):
        return seq.targets[:, 0:4, :]
    if method == "position-midjoint":
        return seq.targets[:, 0:8, :]
    indices = np.asarray(retargeting.optimizer.target_link_human_indices)
    return seq.points[:, indices[1], :] - seq.points[:, indices[0], :]


def own_tip_targets(method: str, seq: Sequence) -> np.ndarray:
    """Fingertip targets at the method's own scale (wrist + scaling * human wrist -> tip)."""
    if method.startswith("position"):
        return seq.targets[:, 0:4, :]
    return WRIST_IN_PALM + 1.6 * (seq.points[:, TIP_HUMAN, :] - seq.points[:, 0:1, :])


def run_once(method: str, urdf_path: str, seq: Sequence) -> tuple:
    """One pass of a freshly built retargeter over the sequence: (retargeting, q, times, failures)."""
    from dex_retargeting.retargeting_config import RetargetingConfig

    retargeting = RetargetingConfig.from_dict(method_config(method, urdf_path)).build()
    refs = reference_values(method, retargeting, seq)
    n = refs.shape[0]
    q_pin = np.zeros((n, retargeting.optimizer.robot.dof))
    times = np.zeros(n)
    printed = io.StringIO()  # SeqRetargeting prints nlopt failures and returns the previous q
    with contextlib.redirect_stdout(printed):
        for k in range(n):
            tic = time.perf_counter()
            q_pin[k] = retargeting.retarget(refs[k])
            times[k] = time.perf_counter() - tic
    failures = sum(1 for line in printed.getvalue().splitlines() if line.strip())
    return retargeting, q_pin, times, failures


def run_floor(urdf_path: str, seq: Sequence, starts: int = 4) -> tuple:
    """The reach floor: per frame, the fingertip fit closest to the targets that dex-retargeting's
    PositionOptimizer finds with no temporal term, a tight tolerance and several starts (the
    previous frame's answer and seeded random ones); a lower bound for any method's tip error."""
    from dex_retargeting.retargeting_config import RetargetingConfig

    retargeting = RetargetingConfig.from_dict(method_config("position", urdf_path)).build()
    opt, robot = retargeting.optimizer, retargeting.optimizer.robot
    opt.norm_delta = 0.0
    opt.opt.set_ftol_abs(1e-12)
    opt.opt.set_maxeval(3000)
    ids = [robot.get_link_index(name) for name in TIP_LINKS]
    lower, upper = retargeting.joint_limits[:, 0], retargeting.joint_limits[:, 1]
    rng = np.random.default_rng(0)
    n = seq.targets.shape[0]
    q_pin = np.zeros((n, robot.dof))
    times = np.zeros(n)
    previous = (0.5 * (lower + upper)).astype(np.float32)
    with contextlib.redirect_stdout(io.StringIO()):
        for k in range(n):
            tic = time.perf_counter()
            target = seq.targets[k, 0:4].astype(np.float32)
            best, best_err = previous, math.inf
            for s in range(starts):
                x0 = previous if s == 0 else (lower + rng.random(len(lower)) * (upper - lower))
                # As SeqRetargeting does: SLSQP may end a hair outside the bounds, which nlopt
                # refuses as a start.
                x0 = np.clip(x0, lower, upper).astype(np.float32)
                q = opt.retarget(target, np.array([]), x0)
                robot.compute_forward_kinematics(q.astype(np.float64))
                err = sum(
                    np.linalg.norm(robot.get_link_pose(i)[:3, 3] - seq.targets[k, j])
                    for j, i in enumerate(ids)
                )
                if err < best_err:
                    best, best_err = q, err
            q_pin[k], previous = best, best
            times[k] = time.perf_counter() - tic
    return retargeting, q_pin, times, 0


def run_method(method: str, urdf_path: str, seq: Sequence, ours: list[str], repeat: int) -> dict:
    """Runs one method `repeat` times; joint series, per-frame times (fastest of the repeats: the
    machine is shared), whether the repeats agreed, and the index map to our joint order."""
    run = run_floor if method == "position-floor" else lambda u, s: run_once(method, u, s)
    retargeting, q_pin, times, failures = run(urdf_path, seq)
    all_times = [times]
    deterministic = True
    for _ in range(repeat - 1):
        _, q_again, times_again, _ = run(urdf_path, seq)
        deterministic &= bool(np.array_equal(q_again, q_pin))
        all_times.append(times_again)
    robot = retargeting.optimizer.robot
    pin_names = list(robot.dof_joint_names)
    missing = [n for n in ours if n not in pin_names]
    if missing:
        raise BenchError(f"{urdf_path}: joints {missing} are not in dex-retargeting's model {pin_names}")
    to_ours = np.array([pin_names.index(n) for n in ours])
    return {
        "robot": robot,
        "q_pin": q_pin,
        "to_ours": to_ours,
        "times": np.min(np.stack(all_times), axis=0),
        "run_medians_us": [float(np.median(t) * 1e6) for t in all_times],
        "failures": failures,
        "deterministic": deterministic,
    }


def tip_positions(robot, q_pin: np.ndarray) -> np.ndarray:
    """(n, 4, 3) positions of TIP_LINKS in palm_link by dex-retargeting's pinocchio model."""
    ids = [robot.get_link_index(name) for name in TIP_LINKS]
    out = np.zeros((q_pin.shape[0], 4, 3))
    for k, q in enumerate(q_pin):
        robot.compute_forward_kinematics(q)
        for i, link in enumerate(ids):
            out[k, i] = robot.get_link_pose(link)[:3, 3]
    return out


def low_pass(q: np.ndarray, alpha: float) -> np.ndarray:
    """dex-retargeting's LPFilter over a series: y0 = x0, y <- y + alpha (x - y)."""
    y = np.array(q, copy=True)
    for k in range(1, len(y)):
        y[k] = y[k - 1] + alpha * (q[k] - y[k - 1])
    return y


def measure(
    q: np.ndarray, tips: np.ndarray, seq: Sequence, own: np.ndarray, limits: list[JointLimit]
) -> dict:
    """The figures of one joint series (our order) and its fingertip positions."""
    vmax = np.array([j.velocity for j in limits])
    speed = np.abs(np.diff(q, axis=0)) * seq.rate_hz  # (n-1, 16)
    over = ~(speed <= vmax)  # NaN counts as over; row i is the step into frame k = i + 1
    d2 = np.abs(q[2:] - 2.0 * q[1:-1] + q[:-2])
    err = np.linalg.norm(tips - seq.targets[:, 0:4, :], axis=2)
    err_own = np.linalg.norm(tips - own, axis=2)
    lower = np.array([j.lower for j in limits])
    upper = np.array([j.upper for j in limits])
    return {
        "jitter_mean_abs_d2q_rad": float(np.mean(d2)),
        "jitter_max_abs_d2q_rad": float(np.max(d2)),
        "steps_over_velocity_limit": int(np.sum(over)),
        "steps_over_by_joint": {limits[j].name: int(np.sum(over[:, j])) for j in range(len(limits))},
        "steps_over_after_frame_5": int(np.sum(over[5:])),
        "frames_with_steps_over": (np.nonzero(over.any(axis=1))[0] + 1).tolist()[:100],
        "max_joint_speed_rad_s": float(np.max(speed)),
        "fingertip_error_mean_m": float(np.mean(err)),
        "fingertip_error_max_m": float(np.max(err)),
        "fingertip_error_max_after_frame_5_m": float(np.max(err[6:])) if len(err) > 6 else None,
        "frame_of_max_fingertip_error": int(np.argmax(np.max(err, axis=1))),
        "fingertip_error_own_scale_mean_m": float(np.mean(err_own)),
        "fingertip_error_own_scale_max_m": float(np.max(err_own)),
        "outside_urdf_limits": int(np.sum((q < lower - 1e-3) | (q > upper + 1e-3) | ~np.isfinite(q))),
    }


def timing(times: np.ndarray) -> dict:
    """µs per frame: all frames, and the warm ones (frame 0 is solved cold)."""
    us = times * 1e6
    return {
        "us_per_frame_mean": float(np.mean(us)),
        "us_per_frame_median": float(np.median(us)),
        "us_per_frame_p99": float(np.percentile(us, 99)),
        "us_first_frame": float(us[0]),
        "us_per_frame_warm_mean": float(np.mean(us[1:])),
    }


def bench(
    seq: Sequence, urdf_path: str, methods: list[str], low_pass_alpha: float, repeat: int
) -> list[dict]:
    """All rows: per method, `raw` then `lp`."""
    limits = urdf_joint_limits(urdf_path)
    ours = [j.name for j in limits]
    rows = []
    for method in methods:
        run = run_method(method, urdf_path, seq, ours, repeat)
        own = own_tip_targets(method, seq)
        t = timing(run["times"])
        for variant, q_pin in (("raw", run["q_pin"]), ("lp", low_pass(run["q_pin"], low_pass_alpha))):
            tips = tip_positions(run["robot"], q_pin)
            q = q_pin[:, run["to_ours"]]
            row = {"method": method, "output": variant, "optimizer_failures": run["failures"]}
            row |= {
                "repeats": repeat,
                "repeats_identical": run["deterministic"],
                "run_medians_us": run["run_medians_us"],
            }
            row["low_pass_alpha"] = None if variant == "raw" else low_pass_alpha
            row |= measure(q, tips, seq, own, limits) | t
            if variant == "raw":
                row["joints"] = ours
                row["q"] = np.round(q, 6).tolist()
            rows.append(row)
    return rows


def print_table(rows: list[dict], seq: Sequence) -> None:
    """One line per method and output."""
    n = seq.points.shape[0]
    print(f"sequence {seq.path}: {n} frames at {seq.rate_hz:g} Hz{' (synthetic)' if seq.synthetic else ''}")
    head = (
        f"{'method':<18} {'out':<4} {'mean|d2q| rad':>13} {'max|d2q|':>9} {'steps>vmax':>10} {'(k>5)':>5} "
        f"{'tip err mean/max mm':>20} {'own-scale mm':>14} {'us/frame mean/med/p99':>23} {'fail':>5}"
    )
    print(head)
    print("-" * len(head))
    for r in rows:
        tip = f"{r['fingertip_error_mean_m'] * 1e3:.2f}/{r['fingertip_error_max_m'] * 1e3:.2f}"
        own_mean, own_max = r["fingertip_error_own_scale_mean_m"], r["fingertip_error_own_scale_max_m"]
        own = f"{own_mean * 1e3:.1f}/{own_max * 1e3:.1f}"
        us = f"{r['us_per_frame_mean']:.0f}/{r['us_per_frame_median']:.0f}/{r['us_per_frame_p99']:.0f}"
        print(
            f"{r['method']:<18} {r['output']:<4} {r['jitter_mean_abs_d2q_rad']:>13.5f} "
            f"{r['jitter_max_abs_d2q_rad']:>9.4f} {r['steps_over_velocity_limit']:>10d} "
            f"{r['steps_over_after_frame_5']:>5d} "
            f"{tip:>20} {own:>14} {us:>23} {r['optimizer_failures']:>5d}"
        )


def versions() -> dict:
    """Versions of what produced the figures."""
    from importlib.metadata import PackageNotFoundError, version

    out = {"python": sys.version.split()[0]}
    for pkg in ("dex_retargeting", "torch", "nlopt", "pin", "numpy"):
        try:
            out[pkg] = version(pkg)
        except PackageNotFoundError:
            out[pkg] = None
    return out


def minimum_jerk(s: float) -> float:
    """0 -> 1 over s in [0, 1] with zero velocity and acceleration at both ends."""
    s = min(max(s, 0.0), 1.0)
    return s**3 * (10.0 - 15.0 * s + 6.0 * s * s)


def write_synthetic(path: str, urdf_path: str, seconds: float, rate_hz: float, scale: float) -> None:
    """A stand-in sequence in the same format, made from the Allegro's own kinematics (reachable
    by construction): open -> power grasp -> pinch -> open, minimum-jerk, with a slow drift. Only
    the wrist, tips and middle points are meaningful; the other points are interpolated."""
    import pinocchio as pin

    model = pin.buildModelFromUrdf(urdf_path)
    data = model.createData()
    names = [j.name for j in urdf_joint_limits(urdf_path)]
    open_q = np.zeros(16)
    open_q[12] = 0.4
    grasp = np.array([0, 1.1, 1.0, 0.8] * 3 + [1.2, 0.5, 0.6, 0.6])
    pinch = np.array([0, 0.9, 0.6, 0.4, 0, 0.3, 0.3, 0.2, 0, 0.3, 0.3, 0.2, 1.3, 0.4, 0.3, 0.4])
    keys = [open_q, grasp, pinch, open_q]
    n = int(round(seconds * rate_hz))
    seg = n / (len(keys) - 1)
    points, targets = [], []
    tip_ids = [model.getFrameId(name) for name in TIP_LINKS]
    mid_ids = [model.getFrameId(name) for name in MID_LINKS]
    for k in range(n):
        t = k / rate_hz
        i = min(int(k / seg), len(keys) - 2)
        q_ours = keys[i] + minimum_jerk((k - i * seg) / (0.6 * seg)) * (keys[i + 1] - keys[i])
        q_ours = q_ours + 0.03 * np.sin(2 * np.pi * 0.4 * t + np.arange(16))
        q = np.zeros(model.nq)
        for j, name in enumerate(names):
            q[model.joints[model.getJointId(name)].idx_q] = q_ours[j]
        pin.framesForwardKinematics(model, data, q)
        tgt = np.array([data.oMf[f].translation for f in tip_ids + mid_ids])
        human = np.zeros((21, 3))
        for slot in range(4):
            human[TIP_HUMAN[slot]] = (tgt[slot] - WRIST_IN_PALM) / scale
            human[MID_HUMAN[slot]] = (tgt[4 + slot] - WRIST_IN_PALM) / scale
        for a, b in ((1, 2), (5, 6), (9, 10), (13, 14), (17, 18)):
            human[a] = 0.5 * human[b] if a != 17 else human[13] + [0, -0.02, -0.01]
        for mid, tip in ((3, (2, 4)), (7, (6, 8)), (11, (10, 12)), (15, (14, 16))):
            human[mid] = 0.5 * (human[tip[0]] + human[tip[1]])
        human[18:21] = human[14:17] + [0, -0.02, -0.015]
        points.append(human)
        targets.append(WRIST_IN_PALM + scale * human[TIP_HUMAN + MID_HUMAN])
    doc = {
        "format": FORMAT,
        "rate_hz": rate_hz,
        "side": "right",
        "frame": "canonical",
        "synthetic": True,
        "points": np.round(np.array(points), 7).tolist(),
        "allegro_scale": scale,
        "target_links": TIP_LINKS + MID_LINKS,
        "targets": np.round(np.array(targets), 7).tolist(),
    }
    with open(path, "w", encoding="utf-8") as f:
        json.dump(doc, f)


def self_test(urdf_path: str) -> None:
    """Checks the measurements on series with known answers (numpy only; no dex-retargeting)."""
    import tempfile

    limits = urdf_joint_limits(urdf_path)
    assert [j.name for j in limits] == [f"joint_{i}.0" for i in range(16)], limits
    assert all(j.velocity == 7.0 for j in limits), limits
    n, rate = 6, 100.0
    seq = Sequence(
        "self-test", rate, np.zeros((n, 21, 3)), np.zeros((n, 8, 3)), TIP_LINKS + MID_LINKS, 1.2, True
    )
    q = np.zeros((n, 16))
    q[3, 0] = 0.08  # 8 rad/s into frame 3 and out of it: two steps over 7 rad/s
    q[5, 1] = 0.06  # 6 rad/s: not over
    tips = np.zeros((n, 4, 3))
    tips[2, 1] = [0.0, 0.003, 0.004]  # 5 mm at one fingertip of one frame
    m = measure(q, tips, seq, tips, limits)
    assert m["steps_over_velocity_limit"] == 2 and m["frames_with_steps_over"] == [3, 4], m
    # |d2q| = 0.08, 0.16, 0.08 (joint 0) and 0.06 (joint 1) over 4 frames x 16 joints
    assert math.isclose(m["jitter_mean_abs_d2q_rad"], 0.38 / 64.0), m
    assert math.isclose(m["fingertip_error_max_m"], 0.005) and m["fingertip_error_own_scale_max_m"] == 0.0, m
    q[4, 2] = float("nan")
    assert measure(q, tips, seq, tips, limits)["steps_over_velocity_limit"] == 4, "NaN steps count as over"
    assert np.allclose(low_pass(np.array([[0.0], [1.0], [1.0]]), 0.5)[:, 0], [0.0, 0.5, 0.75])
    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, "seq.json")
        good = {
            "format": FORMAT,
            "rate_hz": 120.0,
            "side": "right",
            "frame": "canonical",
            "points": np.zeros((3, 21, 3)).tolist(),
            "allegro_scale": 1.2,
            "target_links": TIP_LINKS + MID_LINKS,
            "targets": np.zeros((3, 8, 3)).tolist(),
        }
        for key, bad in (
            ("rate_hz", float("nan")),
            ("format", "other/1"),
            ("allegro_scale", -1.0),
            ("targets", np.zeros((2, 8, 3)).tolist()),
        ):
            with open(path, "w", encoding="utf-8") as f:
                json.dump(good | {key: bad}, f)  # json writes NaN as NaN, which Python reads back
            try:
                load_sequence(path)
            except BenchError as e:
                assert key in str(e), e
            else:
                raise AssertionError(f"a bad `{key}` ({bad}) was accepted")
        with open(path, "w", encoding="utf-8") as f:
            json.dump(good, f)
        assert load_sequence(path).points.shape == (3, 21, 3)
    print("self-test: 9 passed, 0 failed")


def main(argv: list[str] | None = None) -> int:
    """Command line."""
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--sequence", default=str(DEFAULT_SEQUENCE), help="rig-hand-sequence/1 JSON file")
    p.add_argument("--urdf", default=str(DEFAULT_URDF), help="the Allegro URDF (the rig's)")
    p.add_argument(
        "--methods", default=",".join(METHODS), help=f"comma-separated, of {METHODS + EXTRA_METHODS}"
    )
    p.add_argument("--low-pass", type=float, default=TELEOP_LOW_PASS, help="alpha of the `lp` rows")
    p.add_argument("--out", help="write the figures (and the raw joint series) as JSON here")
    p.add_argument("--repeat", type=int, default=1, help="passes per method; times = fastest per frame")
    p.add_argument("--torch-threads", type=int, default=1, help="torch intra-op threads (tiny tensors)")
    p.add_argument("--self-test", action="store_true", help="check the measurements, then exit")
    p.add_argument(
        "--write-synthetic", metavar="PATH", help="write a synthetic sequence to PATH, then bench it"
    )
    args = p.parse_args(argv)
    try:
        if not 0.0 < args.low_pass <= 1.0:
            raise BenchError(f"--low-pass is {args.low_pass}, expected 0 < alpha <= 1")
        if not 1 <= args.repeat <= 50:
            raise BenchError(f"--repeat is {args.repeat}, expected 1 ..= 50")
        if args.torch_threads < 1:
            raise BenchError(f"--torch-threads is {args.torch_threads}, expected >= 1")
        methods = [m.strip() for m in args.methods.split(",") if m.strip()]
        for m in methods:
            if m not in METHODS + EXTRA_METHODS:
                known = ", ".join(METHODS + EXTRA_METHODS)
                raise BenchError(f"--methods: unknown method {m!r}; known: {known}")
        urdf = os.path.abspath(args.urdf)
        if args.self_test:
            self_test(urdf)
            return 0
        import torch

        torch.set_num_threads(args.torch_threads)
        if args.write_synthetic:
            write_synthetic(args.write_synthetic, urdf, 6.0, 120.0, 1.2)
            args.sequence = args.write_synthetic
        seq = load_sequence(args.sequence)
        load_before = os.getloadavg()[0]
        rows = bench(seq, urdf, methods, args.low_pass, args.repeat)
        load_after = os.getloadavg()[0]
    except BenchError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print_table(rows, seq)
    print(f"load average (1 min) before/after: {load_before:.2f}/{load_after:.2f} on {os.cpu_count()} CPUs")
    if args.out:
        doc = {
            "sequence": seq.path,
            "frames": int(seq.points.shape[0]),
            "rate_hz": seq.rate_hz,
            "synthetic": seq.synthetic,
            "urdf": urdf,
            "torch_threads": args.torch_threads,
            "cpu_count": os.cpu_count(),
            "load_average_1min_before_after": [load_before, load_after],
            "versions": versions(),
            "rows": rows,
        }
        with open(args.out, "w", encoding="utf-8") as f:
            json.dump(doc, f, indent=1)
        print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
