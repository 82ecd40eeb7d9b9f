"""The robot's action space (paper Section 6.1).

An action is ``a = (d_alpha, d_v, d_omega)`` in physical units: rotate by d_alpha
degrees, move d_v centimetres forward, then rotate by d_omega degrees. Positive
angles turn counter-clockwise (to the left). This module is numpy-only so that the
robot side can use it.
"""

from __future__ import annotations

import numpy as np

NAMES = ("d_alpha_deg", "d_v_cm", "d_omega_deg")
LOW = np.array([-30.0, 0.0, -30.0], dtype=np.float32)
HIGH = np.array([30.0, 20.0, 30.0], dtype=np.float32)
FORWARD = np.array([0.0, HIGH[1], 0.0], dtype=np.float32)  # full speed ahead, no turning
# Slack for float round-off when reading actions back from files.
TOLERANCE = 1e-4


def bounds() -> dict:
    """The bounds as a JSON-friendly dict, stored with recordings and exports."""
    return {"names": list(NAMES), "low": LOW.tolist(), "high": HIGH.tolist()}


def check(actions, where: str = "action") -> np.ndarray:
    """Validate actions of shape (..., 3); return them as float32.

    Raises ValueError naming ``where``, the first bad index and the component when
    an action is non-finite or outside [LOW, HIGH].
    """
    a = np.asarray(actions, dtype=np.float64)
    if a.ndim == 0 or a.shape[-1] != 3:
        raise ValueError(f"{where}: expected shape (..., 3) (d_alpha_deg, d_v_cm, d_omega_deg), got {a.shape}")
    bad = ~np.isfinite(a)
    if bad.any():
        idx = tuple(int(i) for i in np.argwhere(bad)[0])
        raise ValueError(f"{where}: non-finite {NAMES[idx[-1]]} at index {idx[:-1]}: {a[idx]}")
    out = (a < LOW - TOLERANCE) | (a > HIGH + TOLERANCE)
    if out.any():
        idx = tuple(int(i) for i in np.argwhere(out)[0])
        c = idx[-1]
        raise ValueError(
            f"{where}: {NAMES[c]}={a[idx]:.4g} at index {idx[:-1]} is outside [{LOW[c]:g}, {HIGH[c]:g}]"
        )
    return np.clip(a, LOW, HIGH).astype(np.float32)


def to_unit(actions: np.ndarray) -> np.ndarray:
    """Scale physical actions (..., 3) to [-1, 1] per component."""
    return 2.0 * (actions - LOW) / (HIGH - LOW) - 1.0


# Divides pose_change to about [-1, 1]: the longest move, and the largest net turn.
POSE_SCALE = np.array([HIGH[1], HIGH[1], HIGH[0] + HIGH[2]], dtype=np.float32)


def pose_change(actions, xp=np):
    """The commanded change of pose of actions (..., 3) in the robot's frame before the
    action: (forward cm, left cm, heading deg) = (d_v cos d_alpha, d_v sin d_alpha,
    d_alpha + d_omega). ``xp`` is numpy or jax.numpy. Many actions share one pose
    change (any (x, 0, -x) is no motion), and what the camera sees next depends on
    the pose change alone."""
    alpha = xp.deg2rad(actions[..., 0])
    return xp.stack([actions[..., 1] * xp.cos(alpha), actions[..., 1] * xp.sin(alpha),
                     actions[..., 0] + actions[..., 2]], axis=-1)


def compose(a1, a2, xp=np):
    """An action (..., 3) whose :func:`pose_change` is that of a1 then a2 (..., 3): turn
    toward the net displacement, drive its length, turn to the net heading. Its d_v
    reaches 40 cm and its net turn 120 degrees, beyond one action's bounds; only
    ``pose_change`` is meant to read it (``train.compose_weight``). ``xp`` as there."""
    p1, p2 = pose_change(a1, xp), pose_change(a2, xp)
    h = xp.deg2rad(p1[..., 2])
    dx = p1[..., 0] + p2[..., 0] * xp.cos(h) - p2[..., 1] * xp.sin(h)
    dy = p1[..., 1] + p2[..., 0] * xp.sin(h) + p2[..., 1] * xp.cos(h)
    alpha = xp.rad2deg(xp.arctan2(dy, dx))
    return xp.stack([alpha, xp.sqrt(dx**2 + dy**2), p1[..., 2] + p2[..., 2] - alpha], axis=-1)


def from_unit(u: np.ndarray) -> np.ndarray:
    """Inverse of :func:`to_unit`: [-1, 1] (..., 3) to physical units."""
    return LOW + (u + 1.0) * 0.5 * (HIGH - LOW)
