"""Online evaluation: the closed loop in the PyBullet office (stands in for the paper's
real-robot trials, Section 6.5).

Each trial resets the world (seeded per trial) until the robot has the target in view
and away from the goal, then runs frame -> Enc -> policy -> world step for up to 30
steps. Approach stops when the policy's goal detector fires on the current frame,
H(Enc(I)) > 0.5 (for a policy learned with ``reach``, where the target head P agrees,
``dream.rollout.agreed_goal``); avoid runs 30 steps with d_v forced to 20 cm. Contacts stop the
robot as in recording. Success rules: ``evaluate/common.py``.

``decide`` is the policy's side of the loop: ``decide(key, image uint8 (H, W, 3)) ->
(action (3,), goal probability)``. :func:`jax_decider` builds it from the Flax model;
the exported numpy module provides the same call (:func:`export_decider`).

``replay`` (:func:`dream_replay`, beyond the paper) asks, after each trial, what the
policy would have done in the dream along the same path: the dream rolled open loop
from Enc(I_0) under the trial's own actions. A policy can only be trusted online where
it acts alike on dreamed states and on encodings of real frames.

``precision``: both deciders compute in float32 by default, as trained and exported.
The loop is chaotic: a 1e-6 difference in an action moves an edge across a pixel a few
steps later, so two float32 implementations that sum in different orders (XLA's and
numpy's BLAS) part ways in a few trials of hundreds (measured: 197 of 200 agreed).
With ``"float64"`` both compute the same float32 weights in double precision (JAX
under ``enable_x64``); their differences fall to ~1e-12 and the trials agree one for
one, which is how the export's closed loop is checked against the JAX one.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from tqdm import tqdm

from dreamjax.dream import rollout as R
from dreamjax.evaluate import common
from dreamjax.model.dreaming import occupancy_images
from dreamjax.rng import make_key
from dreamjax import geometry
from dreamjax.world import office

MAX_RESETS = 200


PRECISIONS = ("float32", "float64")


def _check_precision(precision: str):
    if precision not in PRECISIONS:
        raise ValueError(f"precision must be one of {PRECISIONS}, got {precision!r}")


def jax_decider(model, mparams, policy, pparams, seed: int = 0, precision: str = "float32", reach: float = 0.0):
    """``decide(key_index, image) -> (action (3,), goal probability)`` through JAX; with
    ``reach`` d > 0 the goal probability is 0 unless P agrees (``agreed_goal``)."""
    _check_precision(precision)
    wide = precision == "float64"
    with jax.enable_x64(wide):
        if wide:
            mparams, pparams = jax.tree_util.tree_map(lambda x: jnp.asarray(x, jnp.float64), (mparams, pparams))
        base = make_key(seed)

    @jax.jit
    def step(key, images):
        s = model.state(mparams, images)
        a, _ = policy(pparams, key, s)
        g = model.goal_prob(mparams, s)
        return a[0], (R.agreed_goal(model, mparams, s, g, reach) if reach else g)[0]

    def decide(i, image):
        with jax.enable_x64(wide):
            x = image[None].astype(np.float64) / 255.0 if wide else image[None]
            a, g = step(jax.random.fold_in(base, i), x)
            return np.asarray(a, np.float64), float(g)

    return decide


def export_decider(weights: str, precision: str = "float32"):
    """``decide`` through the numpy robot module (the world plays the robot)."""
    from dreamjax.robot import Policy

    _check_precision(precision)
    policy = Policy.load(weights, dtype=np.dtype(precision))
    return lambda i, image: policy.act(image, rgb=True)


def dream_replay(model, mparams, policy, pparams, task: str, horizon: int = common.HORIZON):
    """``replay(frames uint8 (T+1, S, S, 3), actions (T, 3)) -> dict`` for one online
    trial of T <= ``horizon`` steps: the dream s'_0 = Enc(I_0), s'_t+1 = f(s'_t, a_t)
    under the actions taken; ``dream_actions`` (T, 3), the policy's (forced) actions on
    s'_0..s'_T-1, and ``dream_state_gap`` (T+1,), ||s'_t - Enc(I_t)|| / ||Enc(I_t)||
    (0 at t = 0). One compiled program: trials are padded to ``horizon`` steps."""

    @jax.jit
    def both(images, actions):
        s = model.state(mparams, images)
        d = R.open_loop(model, mparams, s[:1], actions[None])[0]
        a, _ = policy(pparams, make_key(0), d[:-1])
        flat = lambda x: x.reshape(x.shape[0], -1)
        return a, jnp.linalg.norm(flat(d - s), axis=1) / jnp.linalg.norm(flat(s), axis=1)

    def replay(frames, actions):
        t = len(actions)
        if not 0 < t <= horizon or len(frames) != t + 1:
            raise ValueError(f"replay needs 1-{horizon} actions and one frame more, got {t} and {len(frames)}")
        pad = horizon - t
        frames = np.concatenate([frames, np.repeat(frames[-1:], pad, axis=0)])
        actions = np.concatenate([np.asarray(actions, np.float32), np.zeros((pad, 3), np.float32)])
        a, gap = both(frames, actions)
        return {"dream_actions": common.forced(task, np.asarray(a[:t], np.float64)).round(3).tolist(),
                "dream_state_gap": np.asarray(gap[: t + 1], np.float64).round(4).tolist()}

    return replay


def start(world: office.OfficeWorld, rng: np.random.Generator):
    """Reset until the start is good (target in view, not at the goal)."""
    for _ in range(MAX_RESETS):
        obs = world.reset(rng)
        if common.good_start(world.pose, world.target_xy, world.target_radius):
            return obs
    raise RuntimeError(f"no good start in {MAX_RESETS} resets")


def frame(obs, occupancy: bool) -> np.ndarray:
    return occupancy_images(obs.classes[None])[0] if occupancy else obs.image


def evaluate(decide, task: str, trials: int = 100, seed: int = 0, targets=office.SEEN_TARGETS,
             obstacle: bool = False, image_size: int = 64, occupancy: bool = False,
             horizon: int = common.HORIZON, progress: bool = True, replay=None) -> dict:
    """Run ``trials`` closed-loop trials; trial i resets with SeedSequence([seed, i]).
    ``replay`` (:func:`dream_replay`) adds its keys to every trial that took a step."""
    R.check_task(task)
    records = []
    with office.OfficeWorld(image_size=image_size, targets=targets, obstacle=obstacle,
                            segmentation=occupancy) as world:
        for i in tqdm(range(trials), disable=not progress, desc=f"online {task}", unit="trial", dynamic_ncols=True):
            obs = start(world, np.random.default_rng(np.random.SeedSequence([seed, i])))
            txy, rad = world.target_xy.copy(), world.target_radius
            poses, actions, min_gap, stopped = [world.pose.copy()], [], np.inf, False
            frames = []  # kept for replay: the frames the policy saw, and the last one
            for t in range(horizon):
                image = frame(obs, occupancy)
                if replay:
                    frames.append(image)
                a, g = decide(i * horizon + t, image)
                if task == "approach" and g > R.GOAL_THRESHOLD:
                    stopped = True
                    break
                a = common.forced(task, a)
                before = world.pose.copy()
                obs = world.step(a)
                min_gap = min(min_gap, common.segment_gap(before, world.pose, txy, rad))
                poses.append(world.pose.copy())
                actions.append(a)
            final = float(geometry.goal_gap(world.pose, txy, rad))
            min_gap = min(min_gap, final)
            records.append({"trial": i, "target": world.target_names[world.target_id], "target_xy": txy.tolist(),
                            "target_radius_m": float(rad), "steps": len(actions), "stopped_by_goal": stopped,
                            "actions": np.asarray(actions).round(3).tolist(),
                            "poses": np.asarray(poses).round(4).tolist(), "final_gap_m": final,
                            "min_gap_m": float(min_gap), "success": bool(common.judge(task, final, min_gap))})
            if task == "avoid":
                records[-1]["escapable"] = common.escapable(poses[0], txy, rad)
            if replay and actions:
                if not stopped:  # the frame after the last step, which the policy did not see
                    frames.append(frame(obs, occupancy))
                records[-1].update(replay(np.stack(frames), np.asarray(actions)))
    return common.summarize(task, "online", records)
