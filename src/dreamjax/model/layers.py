"""Convolutions with the paper's parameter shapes, computed as matmuls (DESIGN.md).

Parameters keep conv shapes (kernel ``(kh, kw, Cin, Cout)``, bias ``(Cout,)``) so that
checkpoints and exports match Appendix A, but XLA:CPU runs ``lax.conv`` at these sizes
far below its FLOP rate, so each layer computes the same maths as one matmul:

* 1x1 conv: a per-position matmul;
* 4x4 stride-2 conv: im2col (:func:`unfold2x`, with its gradient written out), one dot;
* other kxk convs (VALID or SAME, any stride): im2col from k*k strided slices, one dot;
* 3x3 SAME conv on a grid of at most 2x2: exactly one dense map (H*W*Cin -> H*W*Cout);
* 4x4 stride-2 transposed conv (output twice the input): one dot giving every tap's
  contribution, then col2im (:func:`fold2x`: four phases of shifted adds, interleaved).
  Measured here (batch 64, forward + backward) it beat both ``lax.conv_transpose``
  and a sub-pixel phase form on every decoder layer.

``*_reference`` are the plain ``lax`` forms; tests check both give the same output.

:func:`blur3` is the fixed low-pass filter of anti-aliased downsampling (Zhang 2019).
"""

from __future__ import annotations

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from dreamjax import filters

DN = ("NHWC", "HWIO", "NHWC")


def _same_pads(k: int) -> tuple[int, int]:
    return ((k - 1) // 2, k // 2)


def conv2d_reference(x, kernel, stride: int = 1, padding: str = "VALID"):
    """Plain ``lax.conv``: x (B, H, W, Cin), kernel (kh, kw, Cin, Cout)."""
    kh, kw = kernel.shape[:2]
    pad = padding if padding == "VALID" else (_same_pads(kh), _same_pads(kw))
    return lax.conv_general_dilated(x, kernel, (stride, stride), pad, dimension_numbers=DN)


def conv2d(x, kernel, stride: int = 1, padding: str = "VALID"):
    """The same conv as :func:`conv2d_reference`, as matmuls. x (B, H, W, Cin)."""
    kh, kw, cin, cout = kernel.shape
    b, h, w, _ = x.shape
    if kh == kw == 1 and stride == 1:
        return x @ kernel[0, 0]
    if padding == "SAME" and stride == 1 and h * w <= 4 and kh == kw == 3:
        return (x.reshape(b, h * w * cin) @ dense_same_matrix(kernel, h, w)).reshape(b, h, w, cout)
    if padding == "SAME":
        (t, bo), (l, r) = _same_pads(kh), _same_pads(kw)
        x = jnp.pad(x, ((0, 0), (t, bo), (l, r), (0, 0)))
        h, w = h + t + bo, w + l + r
    ho, wo = (h - kh) // stride + 1, (w - kw) // stride + 1
    if kh == kw == 4 and stride == 2:
        cols = unfold2x(x[:, : 2 * ho + 2, : 2 * wo + 2]).reshape(b, ho, wo, 16 * cin)
        return cols @ _taps(kernel).reshape(16 * cin, cout)
    if ho == 1 and wo == 1 and h == kh and w == kw:
        return (x.reshape(b, kh * kw * cin) @ kernel.reshape(kh * kw * cin, cout)).reshape(b, 1, 1, cout)
    cols = [x[:, i : i + stride * (ho - 1) + 1 : stride, j : j + stride * (wo - 1) + 1 : stride, :]
            for i in range(kh) for j in range(kw)]
    return jnp.concatenate(cols, axis=-1) @ kernel.reshape(kh * kw * cin, cout)


def dense_same_matrix(kernel, h: int, w: int):
    """The (h*w*Cin, h*w*Cout) matrix of a 3x3 SAME conv on an h x w grid.

    Entry [(y', x', c), (y, x, o)] = kernel[y' - y + 1, x' - x + 1, c, o] (zero outside),
    gathered in one op from a fixed table of taps (measured here, forward + backward at
    batch 64, about 1.5x faster than concatenating the blocks).
    """
    kh, kw, cin, cout = kernel.shape
    taps = jnp.concatenate([kernel.reshape(kh * kw, cin, cout), jnp.zeros((1, cin, cout), kernel.dtype)])
    blocks = taps[_same_tap_table(kh, kw, h, w)]  # (h*w in, h*w out, Cin, Cout)
    return blocks.transpose(0, 2, 1, 3).reshape(h * w * cin, h * w * cout)


def _same_tap_table(kh: int, kw: int, h: int, w: int) -> np.ndarray:
    """(h*w, h*w) index of the kernel tap linking input (y', x') to output (y, x) of a
    SAME conv, kh*kw where none does."""
    table = np.full((h * w, h * w), kh * kw)
    for yi, xi, yo, xo in np.ndindex(h, w, h, w):
        dy, dx = yi - yo + kh // 2, xi - xo + kw // 2
        if 0 <= dy < kh and 0 <= dx < kw:
            table[yi * w + xi, yo * w + xo] = dy * kw + dx
    return table


def conv_transpose2x_reference(x, kernel):
    """Plain transposed conv, 4x4 kernel, stride 2, output 2H x 2W.

    The scatter definition (PyTorch ConvTranspose2d(k=4, s=2, p=1)):
    out[o] = sum_i x[i] kernel[o + 1 - 2 i], written as a conv of the 2x-dilated input
    with the flipped kernel.
    """
    return lax.conv_general_dilated(x, kernel[::-1, ::-1], (1, 1), ((2, 2), (2, 2)), lhs_dilation=(2, 2),
                                    dimension_numbers=DN)


def conv_transpose2x(x, kernel):
    """:func:`conv_transpose2x_reference` as one matmul followed by col2im.

    Every input pixel i is multiplied once by all 16 taps, y[i, k] = x[i] kernel[k]
    (one (B*H*W, Cin) x (Cin, 16*Cout) dot), then :func:`fold2x` adds the taps into the
    once-padded output, which is cropped.
    """
    b, h, w, cin = x.shape
    k = _taps(kernel).transpose(4, 0, 1, 2, 3, 5).reshape(cin, -1)  # (Cin, [a1, a2, r1, r2, Cout])
    y = (x.reshape(b * h * w, cin) @ k).reshape(b, h, w, 2, 2, 2, 2, kernel.shape[-1])
    return fold2x(y)[:, 1:-1, 1:-1]


def _taps(kernel):
    """A 4x4 kernel (4, 4, Cin, Cout) as (a1, a2, r1, r2, Cin, Cout), tap k = 2 a + r."""
    return kernel.reshape(2, 2, 2, 2, *kernel.shape[2:]).transpose(0, 2, 1, 3, 4, 5)


@jax.custom_vjp
def fold2x(y):
    """col2im of the 4x4 stride-2 taps: y (B, H, W, 2, 2, 2, 2, C), indexed (a1, a2, r1, r2)
    for tap k = 2 a + r, -> out (B, 2H+2, 2W+2, C), out[q] = sum over i, k with
    2 i + k = q of y[i, k].

    Row q = 2 j + r is phase r of row pair j = i + a, so each phase plane is a sum of
    four planes of y shifted by a, and the phases interleave. Its transpose is
    :func:`unfold2x`; both gradients are written out because the one XLA derives for
    this sum (or for unfold's slices) is a pad and an add per tap, 16 per element,
    which took about 30% of a training step here.
    """
    b, h, w = y.shape[:3]
    phases = sum(jnp.pad(y[:, :, :, a1, a2], ((0, 0), (a1, 1 - a1), (a2, 1 - a2), (0, 0), (0, 0), (0, 0)))
                 for a1 in (0, 1) for a2 in (0, 1))  # (B, H+1, W+1, r1, r2, C)
    return phases.transpose(0, 1, 3, 2, 4, 5).reshape(b, 2 * h + 2, 2 * w + 2, y.shape[-1])


@jax.custom_vjp
def unfold2x(x):
    """im2col of a 4x4 stride-2 VALID conv: x (B, 2H+2, 2W+2, C) -> (B, H, W, 2, 2, 2, 2, C),
    [i, a, r] = x[2 i + k] with k = 2 a + r: each tap reads its input pixel (the
    transpose of :func:`fold2x`)."""
    b, c = x.shape[0], x.shape[3]
    h, w = x.shape[1] // 2 - 1, x.shape[2] // 2 - 1
    pairs = x.reshape(b, h + 1, 2, w + 1, 2, c).transpose(0, 1, 3, 2, 4, 5)  # (B, H+1, W+1, r1, r2, C)
    return jnp.stack([jnp.stack([pairs[:, a1 : a1 + h, a2 : a2 + w] for a2 in (0, 1)], 3) for a1 in (0, 1)], 3)


fold2x.defvjp(lambda y: (fold2x(y), None), lambda _, g: (unfold2x(g),))
unfold2x.defvjp(lambda x: (unfold2x(x), None), lambda _, g: (fold2x(g),))


DENSE = "dense"  # the variable collection of :func:`dense_kernels`


def dense_kernels(params: dict, grid: int) -> dict:
    """The ``DENSE`` collection for the :class:`Conv` layers directly in ``params``
    whose 3x3 SAME kernels act on a ``grid`` x ``grid`` grid of at most 2x2: each
    kernel's :func:`dense_same_matrix` (a leading member axis kept), which those layers
    then apply in place of building it. Built once, a matrix used at many steps (an
    open-loop rollout) sums its gradient over them before one scatter back into the
    kernel, where a matrix built at each step scatters each step's own."""
    if grid * grid > 4:
        return {}
    dense = lambda k: dense_same_matrix(k, grid, grid)
    out = {}
    for name, layer in params.items():
        k = layer.get("kernel") if isinstance(layer, dict) else None
        if k is not None and k.ndim >= 4 and k.shape[-4:-2] == (3, 3):
            out[name] = {"kernel": dense(k) if k.ndim == 4 else jax.vmap(dense)(k)}
    return out


class Conv(nn.Module):
    """A conv layer with params ``kernel`` (k, k, Cin, Cout) and ``bias`` (Cout,); a
    3x3 SAME one reads its dense matrix from the ``DENSE`` collection where the caller
    passes it (:func:`dense_kernels`)."""

    features: int
    kernel_size: int
    stride: int = 1
    padding: str = "VALID"
    fast: bool = True

    @nn.compact
    def __call__(self, x):
        k = self.param("kernel", nn.initializers.lecun_normal(),
                       (self.kernel_size, self.kernel_size, x.shape[-1], self.features))
        bias = self.param("bias", nn.initializers.zeros, (self.features,))
        if self.has_variable(DENSE, "kernel"):  # the kernel's dense matrix, built once by the caller
            b, h, w, _ = x.shape
            return (x.reshape(b, -1) @ self.get_variable(DENSE, "kernel")).reshape(b, h, w, self.features) + bias
        f = conv2d if self.fast else conv2d_reference
        return f(x, k, self.stride, self.padding) + bias


class ConvTranspose2x(nn.Module):
    """A 4x4 stride-2 transposed conv doubling H and W; params as :class:`Conv`."""

    features: int
    fast: bool = True

    @nn.compact
    def __call__(self, x):
        k = self.param("kernel", nn.initializers.lecun_normal(), (4, 4, x.shape[-1], self.features))
        bias = self.param("bias", nn.initializers.zeros, (self.features,))
        f = conv_transpose2x if self.fast else conv_transpose2x_reference
        return f(x, k) + bias


def blur3(x):
    """The 3x3 binomial low-pass filter ([1, 2, 1] / 4 along H and along W), per channel,
    edge-reflecting, keeping the size: x (B, H, W, C) -> (B, H, W, C).

    Before a stride-2 conv it anti-aliases the subsampling (Zhang 2019, "Making
    convolutional networks shift-invariant again"): conv then subsample equals
    subsample(conv(x)), and blurring first removes the frequencies above the new
    Nyquist limit, so a one-pixel shift of the input moves the output a little instead
    of reshuffling it. The same filter as the exported policy's (``filters.blur3``),
    shifted adds that cost next to nothing here.
    """
    return filters.blur3(x, jnp)


def leaky_relu(x):
    """LeakyReLU with slope 0.2 (Appendix A)."""
    return jax.nn.leaky_relu(x, 0.2)
