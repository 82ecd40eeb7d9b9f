import jax.numpy as jnp
import numpy as np
import pytest

from dreamjax import data
from dreamjax.dream import metrics


class Identity:
    """A stand-in model whose state is the mean image colour and whose transition adds
    d_v / 10 to it: D1 and D2 can be computed by hand."""

    class cfg:
        variant = "conv"

    decoder = None

    def state(self, params, images):
        return images.astype(jnp.float32).mean(axis=(1, 2))  # (B, 3)

    def step(self, params, s, a):
        return s + params * a[:, 1:2]

    def goal_prob(self, params, s):
        return jnp.where(s[:, 0] > 100, 0.9, 0.1)


def test_d1_d2_by_hand(tiny_recording):
    rec = data.load(tiny_recording)
    model = Identity()
    s = rec.images.astype(np.float64).mean(axis=(1, 2))
    s_t, s_t1 = s[rec.pair_frame], s[rec.pair_frame + 1]
    still = metrics.evaluate(model, 0.0, rec, batch=5)  # f(s, a) = s: a "no-motion" transition
    assert still["D1"] == pytest.approx(1.0)  # mean ||s_t - s_t+1|| / mean ||s_t - s_t+1||
    m = metrics.evaluate(model, 0.5, rec, batch=5)  # f(s, a) = s + d_v / 2
    f = s_t + 0.5 * rec.actions[:, 1:2]
    err = np.abs(f - s_t1).sum(1)
    assert m["D1"] == pytest.approx(err.mean() / np.abs(s_t - s_t1).sum(1).mean(), rel=1e-5)
    i, j = np.random.default_rng(0).integers(len(err), size=(2, 20000))
    s_next = np.concatenate([s_t1[k : k + 5] for k in range(0, len(err), 5)])
    keep = i != j
    spread = np.abs(s_next[i[keep]] - s_next[j[keep]]).sum(1).mean()
    assert m["D2"] == pytest.approx(err.mean() / spread, rel=1e-4)
    assert m["recon_mse"] is None and m["pairs"] == rec.num_pairs
    pred = s_t1[:, 0] > 100
    goal = rec.goal[rec.pair_frame + 1]
    if pred.sum():
        assert m["goal_precision"] == pytest.approx((pred & goal).sum() / pred.sum())
