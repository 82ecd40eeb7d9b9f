"""REINFORCE and actor-critic gradients against hand-computed values.

The actor's last bias shifts the pre-squash mean mu directly, so
d log pi / d bias = (u - mu) / sigma^2 and d log pi / d log_std = (u - mu)^2 / sigma^2 - 1;
the critic's last bias shifts V directly, so d|V - y| / d bias = sign(V - y).
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from dreamjax.dream import rollout as R
from dreamjax.learn import actor_critic, policy as P, reinforce
from dreamjax.learn.common import returns_to_go
from dreamjax.rng import make_key

B, T, SHAPE = 3, 4, (2, 2, 5)


def dream():
    rng = np.random.default_rng(0)
    states = rng.normal(size=(B, T + 1, *SHAPE)).astype(np.float32)
    u = rng.normal(size=(B, T, 3)).astype(np.float32)
    mask = np.array([[1, 1, 1, 1], [1, 1, 0, 0], [1, 1, 1, 0]], np.float32)
    rewards = np.array([[-1, -1, -1, -1], [-1, 100, 0, 0], [-1, -1, 100, 0]], np.float32)
    goal = np.zeros((B, T + 1), np.float32)
    goal[1, 2], goal[2, 3] = 0.9, 0.8  # the goal ends trajectory 1 after step 1, 2 after step 2
    return R.Dream(jnp.zeros((B, T, 3)), jnp.asarray(u), jnp.asarray(rewards), jnp.asarray(mask), jnp.asarray(goal),
                   jnp.asarray(states))


def params():
    return {"actor": P.init_actor(make_key(1), SHAPE, hidden=6), "critic": P.init_critic(make_key(2), SHAPE, hidden=6)}


def actor_terms(p, d):
    mu = np.asarray(P.mean(p["actor"], d.states[:, :-1].reshape(B * T, *SHAPE))).reshape(B, T, 3)
    sigma = np.exp(np.asarray(p["actor"]["log_std"]))
    return np.asarray(d.u) - mu, sigma


def test_returns_to_go_by_hand():
    g = returns_to_go(jnp.array([[1.0, 2.0, 3.0]]), 0.5)
    np.testing.assert_allclose(g, [[1 + 0.5 * 2 + 0.25 * 3, 2 + 0.5 * 3, 3]], rtol=1e-6)


def test_reinforce_gradient_matches_hand_computation():
    d, p, gamma = dream(), params(), 0.9
    m, r = np.asarray(d.mask), np.asarray(d.rewards)
    g = np.zeros_like(r)
    for b in range(B):
        for t in range(T):
            g[b, t] = sum(gamma ** (k - t) * r[b, k] for k in range(t, T))
    baseline = (g * m).sum(0) / np.maximum(m.sum(0), 1)
    adv = (g - baseline) * m
    diff, sigma = actor_terms(p, d)
    n = m.sum()
    want_bias = -(adv[..., None] * diff / sigma**2).sum((0, 1)) / n
    want_log_std = -(adv[..., None] * (diff**2 / sigma**2 - 1)).sum((0, 1)) / n
    grads = jax.grad(lambda q: reinforce.loss(q, d, gamma)[0])(p)
    np.testing.assert_allclose(grads["actor"]["net"]["conv_1"]["bias"], want_bias, rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(grads["actor"]["log_std"], want_log_std, rtol=1e-4, atol=1e-5)


@pytest.mark.parametrize("lam, bootstrap", [(0.0, True), (0.5, True), (0.5, False)])
def test_actor_critic_gradients_match_hand_computation(lam, bootstrap):
    """lam 0: Algorithm 1's one-step advantage; lam 0.5: GAE, summed by hand; without
    bootstrap, trajectory 0 (cut by the horizon) ends at its last step instead."""
    d, p, gamma = dream(), params(), 0.9
    m, r = np.asarray(d.mask), np.asarray(d.rewards)
    flat = lambda x: x.reshape(B * T, *SHAPE)
    v = np.asarray(P.value(p["critic"], flat(d.states[:, :-1]))).reshape(B, T)
    v_next = np.asarray(P.value(p["critic"], flat(d.states[:, 1:]))).reshape(B, T)
    end = (np.asarray(d.goal)[:, 1:] > 0.5).astype(np.float32)
    if not bootstrap:
        end[0, T - 1] = 1.0
    delta = (r + gamma * (1 - end) * v_next - v) * m
    adv = np.array([[sum((gamma * lam) ** (k - t) * delta[b, k] for k in range(t, T)) for t in range(T)]
                    for b in range(B)]) * m
    y = adv + v
    diff, sigma = actor_terms(p, d)
    n = m.sum()
    grads = jax.grad(lambda q: actor_critic.loss(q, d, gamma, lam, bootstrap)[0])(p)
    np.testing.assert_allclose(grads["actor"]["net"]["conv_1"]["bias"],
                               -(adv[..., None] * diff / sigma**2).sum((0, 1)) / n, rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(grads["critic"]["conv_1"]["bias"], [(np.sign(v - y) * m).sum() / n], rtol=1e-5)


def test_log_prob_is_the_squashed_gaussian_density():
    actor = P.init_actor(make_key(3), SHAPE, hidden=4)
    s = jnp.asarray(np.random.default_rng(1).normal(size=(2, *SHAPE)), jnp.float32)
    u = jnp.array([[0.3, -1.2, 2.0], [0.0, 0.5, -0.7]])
    mu, sigma = np.asarray(P.mean(actor, s)), np.exp(np.asarray(actor["log_std"]))
    gauss = -0.5 * ((np.asarray(u) - mu) / sigma) ** 2 - np.log(sigma * np.sqrt(2 * np.pi))
    want = (gauss - np.log(1 - np.tanh(np.asarray(u)) ** 2)).sum(-1)
    np.testing.assert_allclose(P.log_prob(actor, s, u), want, rtol=1e-5, atol=1e-5)


def test_actions_stay_inside_the_bounds_even_for_huge_means():
    a = P.squash(jnp.array([[50.0, -50.0, 0.0], [-1e4, 1e4, 3.0]]))
    assert np.all(a >= np.array([-30, 0, -30])) and np.all(a <= np.array([30, 20, 30]))
    np.testing.assert_allclose(a[0], [30, 0, 0], atol=1e-4)
