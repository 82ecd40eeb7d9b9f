"""The office's geometry as pure maths: poses, bearings, the goal rule, dead reckoning.

No PyBullet: the world (``world.office``), the dream's labels (``dream.train``) and
the evaluations (``evaluate``) all use these. Coordinates: metres, x to the right
along the room's width, y along its depth, theta in radians counter-clockwise from
+x; angles in actions are degrees, positive to the left (paper Section 6.1).
"""

from __future__ import annotations

import math

import numpy as np

ROOM_W, ROOM_D = 6.0, 5.0
ROBOT_RADIUS = 0.175
CAMERA_HEIGHT, CAMERA_FORWARD, CAMERA_PITCH_DEG = 0.45, 0.08, -25.0
FOV_DEG = 60.0
GOAL_GAP = 0.20  # goal: robot edge within 20 cm of the target's edge ...
GOAL_HALF_ANGLE_DEG = 30.0  # ... and the target within the camera's half field of view
SUBSTEP = 0.01  # m

# Furniture: solid boxes and cylinders along the walls; (kind, centre xy, size, rgba).
# Box size is (sx, sy, sz); cylinder size is (radius, height).
FURNITURE = (
    ("box", (0.45, 4.35), (0.8, 1.1, 0.75), (0.55, 0.35, 0.2, 1)),  # desk
    ("box", (2.6, 4.8), (1.6, 0.35, 1.8), (0.35, 0.2, 0.1, 1)),  # bookshelf
    ("box", (5.55, 2.4), (0.8, 1.8, 0.55), (0.2, 0.3, 0.6, 1)),  # sofa
    ("box", (4.9, 0.3), (0.9, 0.5, 1.1), (0.75, 0.75, 0.72, 1)),  # filing cabinet
    ("cylinder", (0.35, 0.4), (0.22, 0.9), (0.1, 0.55, 0.15, 1)),  # plant
    ("box", (2.2, 0.25), (0.6, 0.4, 0.45), (0.8, 0.55, 0.1, 1)),  # low crate
)


def goal_gap(pose, target_xy, target_radius) -> float:
    """Distance in metres between the robot's edge and the target's bounding circle."""
    d = math.hypot(target_xy[0] - pose[0], target_xy[1] - pose[1])
    return d - ROBOT_RADIUS - target_radius


def bearing(pose, target_xy) -> float:
    """Angle of the target seen from the robot, radians in [-pi, pi), 0 straight ahead."""
    b = math.atan2(target_xy[1] - pose[1], target_xy[0] - pose[0]) - pose[2]
    return (b + math.pi) % (2 * math.pi) - math.pi


def in_view(bearing_rad):
    """Does a bearing (radians, scalar or array) lie within the camera's field of view?"""
    return np.abs(bearing_rad) <= math.radians(FOV_DEG / 2)


def camera_eye(x: float, y: float, th: float) -> tuple:
    """The camera's position (x, y, z) for the robot at pose (x, y, th)."""
    return (x + CAMERA_FORWARD * math.cos(th), y + CAMERA_FORWARD * math.sin(th), CAMERA_HEIGHT)


def goal_flag(pose, target_xy, target_radius) -> bool:
    """The goal: within GOAL_GAP of the target's edge and facing it (paper Section 6.4)."""
    if goal_gap(pose, target_xy, target_radius) > GOAL_GAP:
        return False
    return abs(bearing(pose, target_xy)) <= math.radians(GOAL_HALF_ANGLE_DEG)


def apply_action(pose, action, blocked=None, substep=SUBSTEP):
    """Dead-reckon one action from ``pose`` (x, y, theta): rotate, move, rotate.

    ``blocked(x, y) -> bool`` reports a collision at a candidate position; the move
    stops before the first blocked sub-step. Returns (new pose, metres moved).
    Used by the world and by the offline evaluation's dead reckoning.
    """
    d_alpha, d_v, d_omega = (float(v) for v in action)
    x, y, th = (float(v) for v in pose)
    th += math.radians(d_alpha)
    dist = d_v / 100.0
    n = int(math.ceil(dist / substep - 1e-9)) if dist > 0 else 0
    moved = 0.0
    for i in range(1, n + 1):
        step = min(i * substep, dist)
        nx, ny = x + step * math.cos(th), y + step * math.sin(th)
        if blocked is not None and blocked(nx, ny):
            break
        moved = step
    x, y = x + moved * math.cos(th), y + moved * math.sin(th)
    th += math.radians(d_omega)
    th = (th + math.pi) % (2 * math.pi) - math.pi
    return np.array([x, y, th], dtype=np.float64), moved


def room_layout() -> dict:
    """The room, furniture, robot, camera and goal rule as plain data (no world needed)."""
    return {
        "room_m": [ROOM_W, ROOM_D],
        "furniture": [
            {"kind": k, "xy": list(xy), "size": list(size), "rgba": list(rgba)} for k, xy, size, rgba in FURNITURE
        ],
        "robot_radius_m": ROBOT_RADIUS,
        "camera": {"height_m": CAMERA_HEIGHT, "pitch_deg": CAMERA_PITCH_DEG, "fov_deg": FOV_DEG},
        "goal": {"gap_m": GOAL_GAP, "half_angle_deg": GOAL_HALF_ANGLE_DEG},
    }


