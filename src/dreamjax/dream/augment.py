"""Training-batch augmentations beyond the paper: left-right mirroring and random shifts."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from dreamjax import data


MIRROR_ACTION = np.array([-1.0, 1.0, -1.0], np.float32)  # (d_alpha, d_v, d_omega) of the reflected move
MIRROR_REL = np.array([1.0, -1.0, 1.0], np.float32)  # P's (forward, left, in view) in the reflected world


def mirror_batch(key, batch, rel=None):
    """``train.mirror`` (beyond the paper; the flip augmentation of driving
    networks, Bojarski et al. 2016): each window of ``batch`` is reflected about the
    camera's vertical axis with probability 1/2, drawn from ``key``. The reflected
    window is the same move in the mirrored room: every image (..., S, S, C) flips
    its columns, every action (..., 3) turns the other way (d_alpha, d_omega
    negated; the bounds are symmetric), goal labels stay, and P's labels ``rel``
    (B, k+1, 3) negate the target's left offset. Returns (batch, rel)."""
    flip = jax.random.bernoulli(key, 0.5, (batch.action.shape[0],))

    def reflect(x, mirrored):
        f = flip.reshape(-1, *[1] * (x.ndim - 1))
        return jnp.where(f, mirrored, x)

    def image(x):
        return reflect(x, x[..., ::-1, :])

    def move(a, sign=MIRROR_ACTION):
        return reflect(a, a * sign)

    out = batch._replace(**{n: image(x) for n, x in batch.fields_of(data.IMAGE_FIELDS).items()},
                         **{n: move(x) for n, x in batch.fields_of(data.ACTION_FIELDS).items()})
    return out, (None if rel is None else move(rel, MIRROR_REL))


def shift_batch(key, batch, shift: int):
    """``train.shift`` (beyond the paper; the random-shift augmentation of DrQ, Kostrikov
    et al. 2021): each window of ``batch`` is translated by (dy, dx), each uniform in
    [-shift, shift] and drawn from ``key``, the same for all its images (..., S, S, C),
    the edge pixels repeated into the gap. Actions and labels stay: against 5,000
    recorded frames the model then sees the targets and walls at more places in the
    view. Target masks (a fourth channel) move with their image."""
    off = jax.random.randint(key, (batch.action.shape[0], 2), 0, 2 * shift + 1)

    def move(x):
        lead = x.ndim - 3  # the batch axis and a window axis, if any
        padded = jnp.pad(x, [(0, 0)] * lead + [(shift, shift), (shift, shift), (0, 0)], mode="edge")
        cut = lambda xi, o: jax.lax.dynamic_slice(xi, (0,) * (lead - 1) + (o[0], o[1], 0), x.shape[1:])
        return jax.vmap(cut)(padded, off)

    return batch._replace(**{n: move(x) for n, x in batch.fields_of(data.IMAGE_FIELDS).items()})
