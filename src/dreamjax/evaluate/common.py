"""What the offline and online evaluations share (paper Section 6.4, DESIGN.md).

Starts: the robot has the target in its camera's view (|bearing| <= FOV/2) and is not
already at the goal (gap > 20 cm). Distances are gaps: from the robot's edge to the
target's bounding circle (``geometry.goal_gap``). Approach succeeds when the final gap is
under 20 cm; avoid moves d_v = 20 cm every step, fails if the gap is ever under 20 cm
along the path, and reports the mean final gap.
"""

from __future__ import annotations

import itertools

import cv2
import numpy as np

from dreamjax import actions as A
from dreamjax import draw
from dreamjax import geometry

SUCCESS_GAP = geometry.GOAL_GAP  # m
AVOID_SPEED = 20.0  # cm per step, forced in the avoid task
HORIZON = 30


def good_start(pose, target_xy, target_radius) -> bool:
    """Target in view and not yet reached."""
    return (geometry.goal_gap(pose, target_xy, target_radius) > SUCCESS_GAP
            and geometry.in_view(geometry.bearing(pose, target_xy)))


def forced(task: str, a: np.ndarray) -> np.ndarray:
    """The action the robot executes: for avoid, d_v forced to 20 cm."""
    if task == "avoid":
        a = np.array(a, dtype=np.float64)
        a[..., 1] = AVOID_SPEED
    return a


def target_blocks(target_xy, target_radius):
    """``blocked(x, y)`` for dead reckoning: True where the robot would overlap the target."""
    return lambda x, y: geometry.goal_gap((x, y), target_xy, target_radius) < 0.0


def segment_gap(p0, p1, target_xy, target_radius) -> float:
    """Smallest gap along the straight move from pose p0 to pose p1 (an action turns,
    moves straight, turns)."""
    a, b, c = (np.asarray(v[:2], np.float64) for v in (p0, p1, target_xy))
    d = b - a
    t = 0.0 if d @ d == 0 else float(np.clip((c - a) @ d / (d @ d), 0.0, 1.0))
    return float(np.linalg.norm(c - (a + t * d))) - geometry.ROBOT_RADIUS - float(target_radius)


ESCAPE_GRID = 13  # rotations per axis the escape search tries, evenly over the action bounds


def escapable(pose, target_xy, target_radius) -> bool:
    """Whether an avoid trial from ``pose`` can pass at all with d_v forced to 20 cm:
    some first action (d_alpha, d_omega on an ESCAPE_GRID x ESCAPE_GRID grid over the
    bounds) and then a full turn either way keep the gap at least SUCCESS_GAP along both
    moves. Walls and furniture are left out (a contact only stops the robot, which never
    hurts here), so a start this calls hopeless may still pass; starts facing a target
    closer than about 0.35 m are hopeless."""
    turns = [np.linspace(A.LOW[i], A.HIGH[i], ESCAPE_GRID) for i in (0, 2)]
    full = [(A.LOW[0], AVOID_SPEED, A.LOW[2]), (A.HIGH[0], AVOID_SPEED, A.HIGH[2])]

    def passes(p0, action):
        p1, _ = geometry.apply_action(p0, action)
        return p1 if segment_gap(p0, p1, target_xy, target_radius) >= SUCCESS_GAP else None

    for d_alpha, d_omega in itertools.product(*turns):
        p1 = passes(pose, (d_alpha, AVOID_SPEED, d_omega))
        if p1 is not None and any(passes(p1, a) is not None for a in full):
            return True
    return False


def judge(task: str, final_gap: float, min_gap: float) -> bool:
    if task == "approach":
        return final_gap < SUCCESS_GAP
    return min_gap >= SUCCESS_GAP


def summarize(task: str, mode: str, records: list) -> dict:
    """The JSON result: ``success_rate``, ``mean_distance_m``, ``trials`` and the
    per-trial records; where the records carry ``dream_goal`` (offline approach) also
    ``dream_goal_rate``, how often the dream's goal rule stopped a trial, and
    ``false_goal_rate``, how often it stopped one that then failed: the share of the
    policy's dreamed successes that the world does not confirm. Where they carry
    ``escapable`` (avoid) also ``escapable_rate``, the share of trials some action
    could pass (:func:`escapable`), and ``success_rate_escapable``, the success rate
    among those. Where they carry ``dream_actions`` (online with ``replay``) also
    ``dream_action_gap``, the mean |a_t - a'_t| per action component between the
    actions taken on real frames and those the policy takes in the dream along the
    same path, and ``dream_state_gap``, the mean ||s'_t - Enc(I_t)|| / ||Enc(I_t)||,
    both over the steps t >= 1 (step 0 acts on Enc(I_0) in both)."""
    ok = [r["success"] for r in records]
    dist = [r["final_gap_m"] for r in records]
    out = {"task": task, "mode": mode, "trials": len(records),
           "success_rate": float(np.mean(ok)) if ok else 0.0,
           "mean_distance_m": float(np.mean(dist)) if dist else float("nan"),
           "mean_steps": float(np.mean([r["steps"] for r in records])) if records else 0.0}
    if records and "escapable" in records[0]:
        can = np.array([r["escapable"] for r in records])
        out["escapable_rate"] = float(can.mean())
        out["success_rate_escapable"] = float(np.array(ok)[can].mean()) if can.any() else float("nan")
    if records and "dream_goal" in records[0]:
        fired = np.array([r["dream_goal"] for r in records])
        out["dream_goal_rate"] = float(fired.mean())
        out["false_goal_rate"] = float((fired & ~np.array(ok)).mean())
    replayed = [r for r in records if "dream_actions" in r]
    if replayed:
        later = lambda key: np.concatenate([np.reshape(r[key], (len(r[key]), -1))[1:] for r in replayed])
        gap, state = np.abs(later("actions") - later("dream_actions")), later("dream_state_gap")
        out["dream_action_gap"] = gap.mean(axis=0).tolist() if len(gap) else [float("nan")] * 3
        out["dream_state_gap"] = float(state.mean()) if len(state) else float("nan")
    return {**out, "per_trial": records}


def trajectory_picture(result: dict, layout: dict, title: str, max_trials: int = 24) -> np.ndarray:
    """Top-down map of up to ``max_trials`` trials (paper Fig. 6): each path, and the
    circle of its target, green when the trial succeeded and red when it failed; the
    start is a ring with a heading tick."""
    recs = result["per_trial"][:max_trials]
    room = np.asarray(layout.get("room_m", (6.0, 5.0)), np.float64)
    pts = np.concatenate([np.asarray(r["poses"])[:, :2] for r in recs] + [np.zeros((1, 2)), room[None]])
    lo, hi = pts.min(0) - 0.3, pts.max(0) + 0.3
    canvas = draw.MapCanvas(lo, hi, room=False, pixels_per_m=max(30, int(480 / max(hi - lo))))
    cv2.rectangle(canvas.img, canvas.px(0.0, 0.0), canvas.px(*room), (60, 60, 60), 2)
    canvas.furniture(layout.get("furniture", []))
    for r in recs:
        color = (60, 170, 60) if r["success"] else (60, 60, 220)
        cv2.circle(canvas.img, canvas.px(*r["target_xy"]), max(2, int(r["target_radius_m"] * canvas.ppm)), color, 2)
        canvas.trajectory(np.asarray(r["poses"]), color)
    text = f"{title}: success {100 * result['success_rate']:.1f}% of {result['trials']}"
    return draw.title(canvas.img, text + f", mean final gap {result['mean_distance_m']:.2f} m")
