"""Model metrics on held-out pairs (paper Section 6.2, Eq. 5; Table II).

    D1 = mean_t ||f(s_t, a_t) - s_t+1||_1 / mean_t ||s_t - s_t+1||_1          # Eq. (5)
    D2 = mean_t ||f(s_t, a_t) - s_t+1||_1 / mean_ij ||s_i - s_j||_1

with s = Enc(I) = mu. D1 is taken as a ratio of means: the per-pair ratio explodes
on pairs where the robot barely moved (a contact, tiny rotations), and the mean of
such ratios says more about those few pairs than about the model. Plus the reconstruction error (per-pixel MSE in [0, 1] units)
and the goal detector's precision and recall on the held-out frames (H(s) > 0.5).
:func:`pose_sensitivity` (``evaluate-model --smoothness``) measures, in the office,
how far small moves carry the state and how well f predicts each.
"""

from __future__ import annotations

import os

import jax
import jax.numpy as jnp
import numpy as np

from dreamjax import data
from dreamjax.model.dreaming import DreamingModel


def _l1(x, y):
    return jnp.sum(jnp.abs(x - y), axis=tuple(range(1, x.ndim)))


def pair_distances(model: DreamingModel, params, batch, target=None):
    """For a batch (I_t, a_t, I_t+1, goal_t+1): per pair ||f - s_t+1||_1,
    ||s_t - s_t+1||_1, the states s_t+1, the goal probabilities H(s_t+1) and the
    reconstruction MSE of I_t+1 (NaN without a decoder)."""
    i_t, a_t, i_t1, _ = batch
    s_t, s_t1 = model.state(params, i_t), model.state(params, i_t1)
    f = model.step(params, s_t, a_t)
    if model.decoder is not None:
        x = i_t1.astype(jnp.float32) / 255.0
        mse = jnp.mean((model.decode(params, s_t1, target) - x) ** 2, axis=(1, 2, 3))
    else:
        mse = jnp.full(i_t.shape[:1], jnp.nan)
    return _l1(f, s_t1), _l1(s_t, s_t1), s_t1, model.goal_prob(params, s_t1), mse


def evaluate(model: DreamingModel, params, rec: data.Recording, batch: int = 256, seed: int = 0,
             num_random_pairs: int = 20000) -> dict:
    """The metrics dict (keys D1, D2, recon_mse, goal_precision, goal_recall, ...)."""
    fn = jax.jit(lambda p, b, t: pair_distances(model, p, b, t))
    tsd = model.cfg.variant == "tsd"
    err, base, states, prob, mse, goal = [], [], [], [], [], []
    if tsd:
        batches = rec.target_batches(batch, seed=seed)
    else:
        batches = ((0, b) for b in rec.batches(batch, seed=None))
    for target, b in batches:
        out = [np.asarray(v) for v in fn(params, b, target)]
        for lst, v in zip((err, base, states, prob, mse), out):
            lst.append(v)
        goal.append(b[3])
    err, base, prob, mse, goal = (np.concatenate(v) for v in (err, base, prob, mse, goal))
    states = np.concatenate(states).reshape(len(err), -1)
    rng = np.random.default_rng(seed)
    i, j = rng.integers(len(states), size=(2, num_random_pairs))
    keep = i != j
    spread = float(np.mean(np.abs(states[i[keep]] - states[j[keep]]).sum(1)))
    pred = prob > 0.5
    tp = int((pred & goal).sum())
    return {
        "D1": float(np.mean(err) / max(float(np.mean(base)), 1e-12)),
        "D2": float(np.mean(err) / spread),
        "recon_mse": None if np.isnan(mse).all() else float(np.mean(mse)),
        "goal_precision": float(tp / pred.sum()) if pred.sum() else None,
        "goal_recall": float(tp / goal.sum()) if goal.sum() else None,
        "pairs": int(len(err)),
        "goal_frames": int(goal.sum()),
        "mean_state_distance": spread,
    }


def held_out(rec: data.Recording, cfg, run_config: dict) -> tuple[data.Recording, str]:
    """The run's validation episodes when ``rec`` is its training recording, else all."""
    if os.path.abspath(rec.root) == os.path.abspath(cfg.data) and run_config.get("val_episodes"):
        return rec.subset(run_config["val_episodes"]), "the run's validation episodes"
    return rec, "all episodes"


POSE_MOVES = (("still", (0.0, 0.0, 0.0)), ("drive 1 cm", (0.0, 1.0, 0.0)), ("drive 5 cm", (0.0, 5.0, 0.0)),
              ("drive 20 cm", (0.0, 20.0, 0.0)), ("turn 1 deg", (1.0, 0.0, 0.0)),
              ("turn 5 deg", (5.0, 0.0, 0.0)), ("turn 20 deg", (20.0, 0.0, 0.0)))


def pose_sensitivity(model: DreamingModel, params, starts: int = 20, seed: int = 0) -> dict:
    """How far small moves carry the state, in the PyBullet office (beyond the paper).
    From each of ``starts`` start poses (``evaluate.online.start``, seeded per start)
    every move of ``POSE_MOVES`` is made from the same pose; per move the mean
    ||Enc(I') - Enc(I)||_1 (``state_change_l1``) and D1 of that one step, the ratio of
    mean ||f(Enc(I), a) - Enc(I')||_1 to it. A state smooth in the pose changes little
    for a one-degree turn (about one pixel at 64 x 64) and a transition that predicts it
    has D1 well below 1. With two or more starts, ``"another start"`` gives the scale: the
    mean ||Enc(I_j) - Enc(I_i)||_1 between the start frames of starts i and j = i + 1
    (cyclically), which lie anywhere in the room."""
    from dreamjax.evaluate import online
    from dreamjax.world import office

    occupancy = model.cfg.variant == "occupancy"
    before, after = [], []
    with office.OfficeWorld(image_size=model.cfg.image_size, segmentation=occupancy) as world:
        for i in range(starts):
            for _, a in POSE_MOVES:  # the start is reset for every move: the world has no pose setter
                start = online.start(world, np.random.default_rng(np.random.SeedSequence([seed, i])))
                before.append(online.frame(start, occupancy))
                after.append(online.frame(world.step(np.asarray(a)), occupancy))
    s0, s1 = model.state(params, np.stack(before)), model.state(params, np.stack(after))
    moves = jnp.tile(jnp.asarray([a for _, a in POSE_MOVES], jnp.float32), (starts, 1))
    change = np.asarray(_l1(s1, s0)).reshape(starts, -1).sum(axis=0)
    err = np.asarray(_l1(model.step(params, s0, moves), s1)).reshape(starts, -1).sum(axis=0)
    out = {n: {"state_change_l1": float(c / starts), "D1": float(e / c) if c > 0 else None}
           for (n, _), c, e in zip(POSE_MOVES, change, err)}
    if starts >= 2:
        first = s0[:: len(POSE_MOVES)]
        out["another start"] = {"state_change_l1": float(jnp.mean(_l1(jnp.roll(first, -1, axis=0), first))),
                                "D1": None}
    return out
