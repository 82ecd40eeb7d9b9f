"""Fixed image filters written once for any array module (numpy on the robot, jax.numpy in the model)."""

from __future__ import annotations

import numpy as np


def blur3(x, xp=np):
    """The 3x3 binomial low-pass filter ([1, 2, 1] / 4 along H and along W), per channel,
    edge-reflecting, keeping the size: x (N, H, W, C) -> (N, H, W, C). ``xp`` is the array
    module: numpy in the exported policy (``robot.policy``) and ``jax.numpy`` in the
    model (``model.layers.blur3``), so that both run the same filter."""
    for axis in (1, 2):
        n = x.shape[axis]
        if n < 2:
            continue
        pad = [(0, 0)] * 4
        pad[axis] = (1, 1)
        p = xp.pad(x, pad, mode="reflect")

        def shifted(i):
            return p[(slice(None),) * axis + (slice(i, i + n),)]

        x = (shifted(0) + 2 * shifted(1) + shifted(2)) / 4
    return x
