"""The official UFACTORY Python SDK (xarm-python-sdk) drives `rig emulate xarm`.

Usage: python xarm_sdk_drives_emulator.py HOST RIG_BINARY [COMMAND_PORT]

The SDK reads its reports from the real port 30002 on HOST (its report parser is chosen by that
port number). Its command port is 502 unless COMMAND_PORT is given: then the SDK's port constant
is pointed there, for machines where the test may not bind a privileged port.
Every SDK call must return 0; joints and poses must match what was commanded and the rig's own
forward kinematics. Exits non-zero with a message naming the call at fault.
"""

import json
import math
import subprocess
import sys
import time

from xarm.core.config.x_config import XCONF
from xarm.wrapper import XArmAPI

host, rig = sys.argv[1], sys.argv[2]
if len(sys.argv) == 4:
    XCONF.SocketConf.TCP_CONTROL_PORT = int(sys.argv[3])

checks = 0


def fail(message):
    print(f"FAIL: {message}", flush=True)
    sys.exit(1)


def ok(name, code):
    global checks
    if code != 0:
        fail(f"{name} returned {code}")
    checks += 1


def fk(joints):
    """The rig's forward kinematics of the flange (metres, radians)."""
    out = subprocess.run(
        [rig, "kinematics", "fk", "--robot", "xarm6", "--joints", ",".join(repr(q) for q in joints)],
        check=True, capture_output=True, text=True,
    ).stdout
    return json.loads(out)


def angle_diff(a, b):
    return abs((a - b + math.pi) % (2 * math.pi) - math.pi)


def close(name, actual, expected, tol):
    global checks
    for i, (a, e) in enumerate(zip(actual, expected)):
        if abs(a - e) > tol:
            fail(f"{name}[{i}] = {a}, expected {e} (tolerance {tol})")
    checks += 1


def close_pose(name, pose_mm_rad, fk_pose, offset_mm=(0.0, 0.0, 0.0)):
    position = [1000.0 * v + o for v, o in zip(fk_pose["position"], offset_mm)]
    close(name + " position (mm)", pose_mm_rad[:3], position, 0.05)
    for i, (a, e) in enumerate(zip(pose_mm_rad[3:6], fk_pose["rpy"])):
        if angle_diff(a, e) > 1e-3 and not (i == 0 and abs(abs(a) - math.pi) < 1e-3 and abs(abs(e) - math.pi) < 1e-3):
            fail(f"{name} rpy[{i}] = {a}, expected {e}")


arm = XArmAPI(host, is_radian=True, forbid_uds=True)
if not arm.connected:
    fail("the SDK did not connect")
print(f"connected, version {arm.version}", flush=True)

ok("motion_enable", arm.motion_enable(enable=True))
ok("set_mode(0)", arm.set_mode(0))
ok("set_state(0)", arm.set_state(0))
time.sleep(0.3)

# Queued joint move with completion.
target = [0.3, -0.2, -0.9, 0.1, 1.1, -0.2]
ok("set_servo_angle(wait=True)", arm.set_servo_angle(angle=target, speed=1.0, mvacc=10.0, wait=True))
code, angles = arm.get_servo_angle()
ok("get_servo_angle", code)
close("get_servo_angle after the joint move", angles[:6], target, 1e-4)
code, pose = arm.get_position()
ok("get_position", code)
close_pose("get_position after the joint move", pose, fk(angles[:6]))

# Queued linear move with completion.
goal = [pose[0] + 40.0, pose[1] - 30.0, pose[2] - 20.0, pose[3], pose[4], pose[5]]
ok("set_position(wait=True)", arm.set_position(*goal, speed=100, mvacc=1000, wait=True))
code, pose = arm.get_position()
ok("get_position", code)
close("get_position after the linear move", pose[:3], goal[:3], 0.05)
code, angles = arm.get_servo_angle()
ok("get_servo_angle", code)
close_pose("pose after the linear move", pose, fk(angles[:6]))

# Servo streaming: joints, then Cartesian.
ok("set_mode(1)", arm.set_mode(1))
ok("set_state(0)", arm.set_state(0))
time.sleep(0.3)
code, start = arm.get_servo_angle()
ok("get_servo_angle", code)
q = list(start[:6])
for k in range(100):
    q[0] = start[0] + 0.002 * (k + 1)
    ok(f"set_servo_angle_j #{k}", arm.set_servo_angle_j(angles=q + [0.0]))
    time.sleep(0.01)
time.sleep(0.2)
code, angles = arm.get_servo_angle()
ok("get_servo_angle", code)
close("get_servo_angle after streaming", angles[:6], q, 1e-4)
code, pose = arm.get_position()
ok("get_position", code)
cart = list(pose[:6])
for k in range(50):
    cart[2] = pose[2] + 0.5 * (k + 1)
    ok(f"set_servo_cartesian #{k}", arm.set_servo_cartesian(cart))
    time.sleep(0.01)
time.sleep(0.2)
code, pose = arm.get_position()
ok("get_position", code)
close("get_position after Cartesian streaming", pose[:3], cart[:3], 0.05)
code, torques = arm.get_joints_torque()
ok("get_joints_torque", code)

# TCP offset: 50 mm along the flange z axis.
code, angles = arm.get_servo_angle()
ok("get_servo_angle", code)
ok("set_tcp_offset", arm.set_tcp_offset([0, 0, 50, 0, 0, 0]))
ok("set_state(0)", arm.set_state(0))
time.sleep(0.3)
code, pose = arm.get_position()
ok("get_position", code)
flange = fk(angles[:6])
# The flange z axis in the base frame is the third column of R(rpy).
r, p, y = flange["rpy"]
z_axis = [
    math.cos(y) * math.sin(p) * math.cos(r) + math.sin(y) * math.sin(r),
    math.sin(y) * math.sin(p) * math.cos(r) - math.cos(y) * math.sin(r),
    math.cos(p) * math.cos(r),
]
close_pose("get_position with the TCP offset", pose, flange, [50.0 * v for v in z_axis])
ok("set_collision_sensitivity", arm.set_collision_sensitivity(3))

arm.emergency_stop()
code, state = arm.get_state()
ok("get_state", code)
if state != 4:
    fail(f"state after emergency_stop is {state}, expected 4")
arm.disconnect()
print(f"{checks} passed, 0 failed", flush=True)
