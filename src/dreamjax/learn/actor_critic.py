"""Actor-critic in the dream (paper Algorithm 1), batched over trajectories and steps.

    delta_t = r_t + gamma (1 - end_t) V(s_t+1) - V(s_t)
    A_t = sum_k>=t (gamma lam)^(k-t) delta_k,   y_t = A_t + V(s_t)
    actor:  grad log pi(a_t | s_t) A_t        critic: minimise |V(s_t) - y_t|

``end_t`` is 1 where the goal detector ended the trajectory at step t. At the horizon
the critic bootstraps by default (the dream is cut, not ended); with
``bootstrap=False`` (``rl.bootstrap``; beyond the paper) end_T-1 = 1 there too: the
horizon is part of the task, as in the evaluations, and no target then rests on
V(s_T), a value the dream may have drifted far from the recordings to reach
(Pardo et al. 2018, time limits in RL). y and A are held constant.
``lam`` = 0 (``rl.lam``, the default) is Algorithm 1's one-step TD advantage; lam > 0
is the generalised advantage estimate (GAE, Schulman et al. 2016; beyond the paper),
trading the critic's bias for the sampled returns' variance.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from dreamjax.dream import rollout as R
from dreamjax.learn import policy as P
from dreamjax.learn.common import LearnConfig, Learner, flat_steps, gradient_learner, returns_to_go


def loss(params, d, gamma: float, lam: float = 0.0, bootstrap: bool = True):
    """Actor loss + critic loss, each averaged over the steps taken (mask)."""
    b, t = d.mask.shape
    m = d.mask
    n = jnp.maximum(m.sum(), 1.0)
    s, u = flat_steps(d)
    s_next = d.states[:, 1:].reshape(s.shape)
    v = P.value(params["critic"], s).reshape(b, t)
    v_next = P.value(params["critic"], s_next).reshape(b, t)
    end = (d.goal[:, 1:] > R.GOAL_THRESHOLD).astype(jnp.float32)
    if not bootstrap:
        end = end.at[:, -1].set(1.0)
    delta = (d.rewards + gamma * (1.0 - end) * v_next - v) * m
    adv = jax.lax.stop_gradient(returns_to_go(delta, gamma * lam))  # 0 after the end: delta is masked
    y = jax.lax.stop_gradient(adv + v)
    logp = P.log_prob(params["actor"], s, u).reshape(b, t)
    actor_loss = -(logp * adv).sum() / n
    critic_loss = (jnp.abs(v - y) * m).sum() / n
    return actor_loss + critic_loss, {"actor_loss": actor_loss, "critic_loss": critic_loss}


def make(model, mparams, cfg: LearnConfig, noise=None) -> Learner:
    step_loss = lambda params, d, v: loss(params, d, v["rl.gamma"], v["rl.lam"], cfg.rl.bootstrap)
    return gradient_learner(model, mparams, cfg, step_loss, critic=True, noise=noise)
