"""Offline evaluation (paper Section 6.4): real starts, dreamed states, dead reckoning.

Each trial starts from a recorded frame I_0 with a known pose: s_0 = Enc(I_0). The
policy then acts on dreamed states only, s_t+1 = f(s_t, a_t), for up to 30 steps; the
approach task stops when the goal detector fires, H(s_t+1) > 0.5 (for a policy
learned with ``reach``, where the target head agrees as in its dreams), avoid always runs
30 steps with d_v forced to 20 cm. The chosen actions are dead-reckoned from the
recorded pose (``geometry.apply_action``) on the known geometry: the robot cannot drive
through the target (it stops at contact, as in the world), while walls and furniture,
whose shapes a real recording does not give, are not modelled. Trials are judged on
the known target position (see ``evaluate/common.py``).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from dreamjax import data
from dreamjax.dream import rollout as R
from dreamjax.errors import StageError
from dreamjax.evaluate import common
from dreamjax.rng import make_key
from dreamjax import geometry
from dreamjax.world import office


def start_frames(rec: data.Recording) -> np.ndarray:
    """Indices of frames that can start a trial: known pose and target, target in view,
    not at the goal."""
    if rec.poses is None or np.isnan(rec.target_xy).any() or (rec.target_id < 0).any():
        raise StageError(f"{rec.root}: offline evaluation needs poses, target_xy and target_id in every episode")
    radii = target_radii(rec)
    ok = [i for i in range(len(rec.images))
          if common.good_start(rec.poses[i], rec.target_xy[i], radii[rec.target_id[i]])]
    if not ok:
        raise StageError(f"{rec.root}: no frame has the target in view and away from the goal")
    return np.asarray(ok)


def target_radii(rec: data.Recording) -> list:
    radii = rec.manifest.get("world", {}).get("target_radii_m")
    if not radii:
        raise StageError(f"{rec.root}/manifest.json: no world.target_radii_m; offline evaluation needs the targets' sizes")
    return radii


def dead_reckon(task: str, pose0, actions, mask, target_xy, target_radius) -> dict:
    """One trial's record from its dreamed actions (T, 3) and step mask (T,)."""
    pose, poses, min_gap = np.asarray(pose0, np.float64), [np.asarray(pose0, np.float64)], np.inf
    steps = int(np.sum(mask > 0))
    for a in actions[:steps]:
        new, _ = geometry.apply_action(pose, common.forced(task, a), common.target_blocks(target_xy, target_radius))
        min_gap = min(min_gap, common.segment_gap(pose, new, target_xy, target_radius))
        pose = new
        poses.append(pose)
    final = float(geometry.goal_gap(pose, target_xy, target_radius))
    min_gap = min(min_gap, final)
    return {"start_pose": [float(v) for v in pose0], "target_xy": [float(v) for v in target_xy],
            "target_radius_m": float(target_radius), "steps": steps,
            "actions": np.asarray(actions[:steps], np.float64).round(3).tolist(),
            "poses": np.asarray(poses).round(4).tolist(), "final_gap_m": final, "min_gap_m": float(min_gap),
            "success": bool(common.judge(task, final, min_gap))}


def evaluate(model, mparams, policy, pparams, rec: data.Recording, task: str, trials: int = 500, seed: int = 0,
             horizon: int = common.HORIZON, chunk: int = 100, keep: int = 6, reach: float = 0.0):
    """Run ``trials`` offline trials from frames of ``rec`` drawn with ``seed``. Returns
    (result, the dreamed states (keep, T+1, *state) and H (keep, T+1) of the first
    ``keep`` trials, for :func:`dream_vs_real`). ``reach`` d > 0: the robot stops where
    H fires and the target head P agrees, the goal rule of a policy learned with
    ``reach`` (``dream.rollout.agreed_goal``). Approach trials also record
    ``dream_goal``, whether that rule stopped them (``common.summarize`` turns it into
    the dream's goal rate and its false goals)."""
    R.check_task(task)
    frames = start_frames(rec)
    rng = np.random.default_rng(seed)
    idx = rng.choice(frames, size=trials, replace=len(frames) < trials)
    radii = target_radii(rec)

    def act(pp, key, s):
        a, u = policy(pp, key, s)
        return (a.at[:, 1].set(common.AVOID_SPEED) if task == "avoid" else a), u

    @jax.jit
    def dream(pp, key, images):
        s0 = model.state(mparams, images)
        d = R.rollout(model, mparams, act, pp, key, s0, horizon, task, terminate=task == "approach",
                      keep_states=True, reach=reach)
        return d.actions, d.mask, d.goal, d.states

    records, kept = [], None
    for c in range(0, trials, chunk):
        part = idx[c : c + chunk]
        images = rec.images[np.pad(part, (0, chunk - len(part)), mode="edge")]  # one compiled shape
        a, m, g, states = dream(pparams, jax.random.fold_in(make_key(seed), c), jnp.asarray(images))
        g = np.asarray(g)
        if kept is None:
            kept = {"states": np.asarray(states[:keep]), "goal": g[:keep]}
        a, m, g = np.asarray(a)[: len(part)], np.asarray(m)[: len(part)], g[: len(part)]
        fired = (g[:, 0] > R.GOAL_THRESHOLD) | ((g[:, 1:] > R.GOAL_THRESHOLD) & (m > 0)).any(axis=1)
        for j, f in enumerate(part):
            r = dead_reckon(task, rec.poses[f], a[j], m[j], rec.target_xy[f], radii[rec.target_id[f]])
            if task == "approach":
                r["dream_goal"] = bool(fired[j])
            elif task == "avoid":
                r["escapable"] = common.escapable(rec.poses[f], rec.target_xy[f], radii[rec.target_id[f]])
            records.append({"trial": c + j, "frame": int(f), "episode": int(rec.frame_episode[f]),
                            "target_id": int(rec.target_id[f]), **r})
    return common.summarize(task, "offline", records), kept


def start_bearings(rec: data.Recording, frames) -> np.ndarray:
    """(N,) the target's bearing from the robot at each of ``frames``, radians (geometry.bearing)."""
    return np.array([geometry.bearing(rec.poses[f], rec.target_xy[f]) for f in frames])


def target_distance(rec: data.Recording, frames) -> np.ndarray:
    """Metres from the robot to the target's centre at ``frames`` (NaN where unknown)."""
    frames = np.asarray(frames)
    if rec.poses is None:
        return np.full(frames.shape, np.nan)
    return np.linalg.norm(rec.poses[frames, :2] - rec.target_xy[frames], axis=-1)


def office_world(rec: data.Recording):
    """A world that renders what the robot would see in ``rec``'s room: for the office's
    own recordings without the pipe (whose place a recording does not give), else None."""
    if rec.manifest.get("source") == "pybullet-office" and not rec.manifest.get("settings", {}).get("obstacle"):
        return office.OfficeWorld(image_size=rec.image_size[0], targets=rec.manifest["target_names"])
    return None


def render_views(world, target_id, target_xy, poses) -> np.ndarray:
    """uint8 (N, S, S, 3): the robot's views at ``poses`` (N, 3), the target placed."""
    world._place_target(int(target_id), target_xy)
    views = []
    for pose in poses:
        world.pose = np.asarray(pose, np.float64)
        views.append(world.render())
    return np.stack(views)


def real_and_dream_rows(world, decode, target_id, target_xy, radius, poses, states, goal) -> list:
    """Frame strips for one trajectory: the views rendered at ``poses`` (n, 3), labelled
    with the goal gap, when ``world`` is not None, above the decoded dreamed ``states``
    (n, *state), labelled with H (n,), when the model has a decoder."""
    from dreamjax import draw

    rows = []
    if world is not None:
        gaps = [geometry.goal_gap(p, target_xy, radius) for p in poses]
        rows.append(draw.frame_strip(render_views(world, target_id, target_xy, poses),
                                     labels=[f"gap {g:.2f}" for g in gaps]))
    if decode is not None:
        dec = (np.clip(np.asarray(decode(states)), 0, 1) * 255).round().astype(np.uint8)
        rows.append(draw.frame_strip(dec, labels=[f"H {x:.2f}" for x in goal]))
    return rows


def decoder(model, mparams):
    if model.decoder is None:
        return None
    return jax.jit(lambda s: model.decode(mparams, s, 0 if model.cfg.variant == "tsd" else None))


def dream_vs_real(model, mparams, rec: data.Recording, result: dict, kept: dict, steps: int = 10) -> np.ndarray:
    """Pairs of rows for the first trials: what the robot would see at its dead-reckoned
    poses (rendered in the office, for the office's own recordings without the pipe; the
    recorded start frame otherwise) above the decoded dreamed states the policy acted
    on, each labelled with H(s). Where the rows part, the dream has left reality."""
    from dreamjax import draw

    world, decode = office_world(rec), decoder(model, mparams)
    rows = []
    try:
        for r, states, goal in zip(result["per_trial"], kept["states"], kept["goal"]):
            n = min(r["steps"], steps - 1) + 1
            if world is None:
                rows.append(draw.frame_strip(rec.images[r["frame"]][None], labels=["start"]))
            rows += real_and_dream_rows(world, decode, r["target_id"], r["target_xy"], r["target_radius_m"],
                                         r["poses"][:n], states[:n], goal[:n])
    finally:
        if world is not None:
            world.close()
    return draw.title(draw.stack(rows), "real views at the dead-reckoned poses (gap m) above the dream (H)")
