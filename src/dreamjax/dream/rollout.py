"""The dream: rolling states forward through the learned transition (paper Section 5).

``open_loop`` replays a given action sequence from start states with ``lax.scan``
(used to compare dreams with real trajectories, paper Fig. 4).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from dreamjax.model.dreaming import DreamingModel


def open_loop(model: DreamingModel, params, s0, actions):
    """States s_0..s_T under ``actions``: s0 (B, *state), actions (B, T, 3) physical
    units -> (B, T+1, *state)."""

    def step(s, a):
        s_next = model.step(params, s, a)
        return s_next, s_next

    _, states = jax.lax.scan(step, s0, jnp.swapaxes(actions, 0, 1))
    return jnp.concatenate([s0[:, None], jnp.swapaxes(states, 0, 1)], axis=1)


def prior_states(model: DreamingModel, key, n: int):
    """n start states from the prior N(0, 1) (Section 5)."""
    return jax.random.normal(key, (n, *model.cfg.state_shape()))
