"""Random-shooting MPC in the dream (Nagabandi et al. 2017), a baseline of Table III.

At every step: draw ``candidates`` action sequences of ``horizon`` steps uniformly
within the bounds, dream each from the current state (ending where H fires), and take
the first action of the sequence with the highest dreamed return.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from dreamjax import actions as A
from dreamjax.dream import rollout as R
from dreamjax.learn.common import MPCConfig


def controller(model, mparams, task: str, c: MPCConfig):
    """``act(_, key, s) -> (actions (B, 3), zeros (B, 3))`` for states s (B, *state)."""

    def act(_, key, s):
        b, k, h = s.shape[0], c.candidates, c.horizon
        u = jax.random.uniform(key, (b * k, h, 3), minval=-1.0, maxval=1.0)
        seqs = A.from_unit(u)
        reps = jnp.repeat(s, k, axis=0)
        d = R.rollout(model, mparams, None, None, key, reps, actions=seqs, task=task)
        best = jnp.argmax(d.returns.reshape(b, k), axis=1)
        first = seqs.reshape(b, k, h, 3)[jnp.arange(b), best, 0]
        return first, jnp.zeros_like(first)

    return act
