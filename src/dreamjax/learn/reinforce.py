"""REINFORCE in the dream (Williams 1992; paper Section 6.3, Table III), batched.

    grad J = E[ sum_t grad log pi(a_t | s_t) (G_t - b_t) ],   G_t = sum_k>=t gamma^(k-t) r_k

with the baseline b_t the mean G_t over the batch's trajectories still running at t.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from dreamjax.learn import policy as P
from dreamjax.learn.common import LearnConfig, Learner, flat_steps, gradient_learner, returns_to_go


def loss(params, d, gamma: float):
    """Surrogate loss whose gradient is minus the REINFORCE estimate, averaged over the
    steps taken (mask)."""
    b, t = d.mask.shape
    g = returns_to_go(d.rewards, gamma)
    m = d.mask
    baseline = (g * m).sum(0) / jnp.maximum(m.sum(0), 1.0)
    adv = jax.lax.stop_gradient((g - baseline) * m)
    s, u = flat_steps(d)
    logp = P.log_prob(params["actor"], s, u).reshape(b, t)
    policy_loss = -(logp * adv).sum() / jnp.maximum(m.sum(), 1.0)
    return policy_loss, {"policy_loss": policy_loss}


def make(model, mparams, cfg: LearnConfig, noise=None) -> Learner:
    return gradient_learner(model, mparams, cfg, lambda params, d, v: loss(params, d, v["rl.gamma"]), critic=False,
                            noise=noise)
