"""How far small moves in the office carry the state (``evaluate-model --smoothness``; beyond the paper)."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from dreamjax.dream import metrics
from dreamjax.evaluate import online
from dreamjax.model.dreaming import DreamingModel
from dreamjax.world import office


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
    change = np.asarray(metrics.l1(s1, s0)).reshape(starts, -1).sum(axis=0)
    err = np.asarray(metrics.l1(model.step(params, s0, moves), s1)).reshape(starts, -1).sum(axis=0)
    out = {n: {"state_change_l1": float(c / starts), "D1": float(e / c) if c > 0 else None}
           for (n, _), c, e in zip(POSE_MOVES, change, err)}
    if starts >= 2:
        first = s0[:: len(POSE_MOVES)]
        out["another start"] = {"state_change_l1": float(jnp.mean(metrics.l1(jnp.roll(first, -1, axis=0), first))),
                                "D1": None}
    return out
