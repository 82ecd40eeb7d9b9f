"""Training-batch augmentations beyond the paper: left-right mirroring, random shifts and
recoloured targets."""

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


RECOLOUR_GAIN = 0.4  # a recoloured target's brightness is x U(1 - g, 1 + g)
GREY_AXIS = np.full(3, 1 / np.sqrt(3), np.float32)  # u, the unit grey direction of RGB
GREY_PROJECTION = np.outer(GREY_AXIS, GREY_AXIS)  # J = u u^T


def hue_rotation(theta):
    """(..., 3, 3) rotations of RGB about the grey axis u = (1, 1, 1) / sqrt(3) by
    ``theta`` (...) radians (Rodrigues): hue turns, grey stays grey."""
    u = GREY_AXIS
    cross = np.array([[0, -u[2], u[1]], [u[2], 0, -u[0]], [-u[1], u[0], 0]], np.float32)
    c, s = jnp.cos(theta)[..., None, None], jnp.sin(theta)[..., None, None]
    return c * np.eye(3, dtype=np.float32) + (1 - c) * GREY_PROJECTION + s * cross


FLAT_SHADE = (0.5, 1.5)  # a flat-painted pixel's brightness relative to its target's mean, clipped


def recolour_batch(key, batch, p: float, saturation: float = 0.0, flat: float = 0.0):
    """``train.recolour`` p (beyond the paper; domain randomisation of object colours,
    Tobin et al. 2017): with probability p a window's target pixels (its images'
    fourth channel > 0, from ``train.target_weight``) are repainted, RGB -> clip(g S R x)
    with R a random hue rotation (:func:`hue_rotation`, angle uniform in [0, 2 pi)),
    g ~ U(1 - RECOLOUR_GAIN, 1 + RECOLOUR_GAIN) and S = J + c (I - J), J = u u^T the
    projection on the grey axis, c ~ U(1 - saturation, 1 + saturation)
    (``train.recolour_saturation``; S = I at 0, a grey copy at c = 0), the same for every
    image of the window: against seven recorded targets the model then meets targets
    of every colour, and with a saturation jitter dull ones too. With probability
    ``flat`` (``train.recolour_flat``) a repainted window is instead painted one flat
    colour q ~ U(0, 255)^3: RGB -> clip(q l / l_mean), l a pixel's brightness (the mean
    of its RGB) and l_mean the mean over the image's target pixels, the ratio clipped to
    FLAT_SHADE: shading stays, texture fades (the look of a plain-coloured object never
    recorded, as pybullet's random_urdfs). Everything else stays, the masks too."""
    k_on, k_theta, k_gain = jax.random.split(key, 3)
    b = batch.action.shape[0]
    on = jax.random.bernoulli(k_on, p, (b,))
    theta = jax.random.uniform(k_theta, (b,), maxval=2 * np.pi)
    gain = jax.random.uniform(k_gain, (b,), minval=1 - RECOLOUR_GAIN, maxval=1 + RECOLOUR_GAIN)
    paint = hue_rotation(theta) * gain[:, None, None]  # (B, 3, 3)
    if saturation:
        c = jax.random.uniform(jax.random.fold_in(key, 3), (b, 1, 1), minval=1 - saturation, maxval=1 + saturation)
        paint = (GREY_PROJECTION + c * (np.eye(3, dtype=np.float32) - GREY_PROJECTION)) @ paint

    if flat:  # which repainted windows get one flat colour, and which colour
        k_flat, k_colour = jax.random.split(jax.random.fold_in(key, 4))
        plain = jax.random.bernoulli(k_flat, flat, (b,))
        colour = jax.random.uniform(k_colour, (b, 3), maxval=255.0)

    def repaint(x):
        window = (b, *[1] * (x.ndim - 1))  # one value per window, broadcast over its pixels
        rgb = x[..., :3].astype(jnp.float32)
        mask = x[..., 3:] > 0
        new = jnp.sum(paint.reshape(*window[:-1], 3, 3) * rgb[..., None, :], axis=-1)
        if flat:
            lum = rgb.mean(axis=-1, keepdims=True)
            mean = (jnp.sum(lum * mask, axis=(-3, -2), keepdims=True)
                    / jnp.maximum(jnp.sum(mask, axis=(-3, -2), keepdims=True), 1))
            shade = jnp.clip(lum / jnp.maximum(mean, 1.0), *FLAT_SHADE)
            new = jnp.where(plain.reshape(window), colour.reshape(*window[:-1], 3) * shade, new)
        new = jnp.clip(jnp.round(new), 0, 255).astype(x.dtype)
        hit = mask & on.reshape(window)
        return jnp.concatenate([jnp.where(hit, new, x[..., :3]), x[..., 3:]], axis=-1)

    return batch._replace(**{n: repaint(x) for n, x in batch.fields_of(data.IMAGE_FIELDS).items()})
