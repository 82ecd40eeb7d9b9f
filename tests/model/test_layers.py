import jax
import jax.numpy as jnp
import numpy as np
import pytest

from dreamjax.rng import make_key
from dreamjax.model import layers as L


def rand(shape, seed):
    return jax.random.normal(make_key(seed), shape)


@pytest.mark.parametrize("x_shape, k, stride, padding", [
    ((2, 64, 64, 3), 4, 2, "VALID"),  # encoder conv_0
    ((2, 31, 31, 32), 4, 2, "VALID"),  # encoder conv_1
    ((2, 14, 14, 64), 4, 2, "VALID"),  # encoder conv_2
    ((2, 9, 12, 5), 4, 2, "VALID"),  # odd sizes: the last row and column are not read
    ((2, 9, 9, 5), 4, 2, "SAME"),
    ((2, 6, 6, 128), 4, 2, "VALID"),  # encoder conv_3 (6 -> 2)
    ((2, 2, 2, 256), 1, 1, "VALID"),  # mu / log_var heads, F's 1x1 layers
    ((2, 2, 2, 320), 3, 1, "SAME"),  # F conv_0 as one dense map
    ((2, 2, 2, 32), 3, 1, "SAME"),  # G(a) conv
    ((2, 1, 1, 8), 3, 1, "SAME"),  # 1x1 grid (Table X)
    ((2, 4, 4, 8), 3, 1, "SAME"),  # 4x4 grid: im2col
    ((2, 2, 2, 256), 2, 1, "VALID"),  # R / policy 2x2 conv as one dense layer
    ((2, 4, 4, 16), 2, 1, "VALID"),  # R on a 4x4 grid
    ((2, 6, 6, 16), 3, 1, "VALID"),  # the encoder's landing conv (6 -> 4)
])
def test_fast_conv_equals_lax_conv(x_shape, k, stride, padding):
    x = rand(x_shape, 0)
    w = rand((k, k, x_shape[-1], 7), 1) / np.sqrt(k * k * x_shape[-1])
    fast, ref = L.conv2d(x, w, stride, padding), L.conv2d_reference(x, w, stride, padding)
    assert fast.shape == ref.shape
    np.testing.assert_allclose(fast, ref, atol=2e-5, rtol=1e-5)


@pytest.mark.parametrize("x_shape, cout", [((2, 2, 2, 16), 8), ((2, 4, 4, 8), 3), ((1, 3, 5, 4), 2), ((2, 32, 32, 8), 3)])
def test_fast_transposed_conv_equals_lax(x_shape, cout):
    x = rand(x_shape, 2)
    w = rand((4, 4, x_shape[-1], cout), 3) / 4.0
    fast, ref = L.conv_transpose2x(x, w), L.conv_transpose2x_reference(x, w)
    assert fast.shape == (x_shape[0], 2 * x_shape[1], 2 * x_shape[2], cout) == ref.shape
    np.testing.assert_allclose(fast, ref, atol=2e-5, rtol=1e-5)


def assert_same_gradients(fast, ref, x, w, out_shape):
    """Both gradients of <fast(x, w), cot> equal lax's, under jit and under vmap over w."""
    cot = rand(out_shape, 7)

    def grads(f):
        return jax.jit(jax.grad(lambda x, w: jnp.sum(f(x, w) * cot), argnums=(0, 1)))

    for g_fast, g_ref in zip(grads(fast)(x, w), grads(ref)(x, w)):
        assert g_fast.shape == g_ref.shape
        np.testing.assert_allclose(g_fast, g_ref, atol=5e-5, rtol=1e-5)
    ws = jnp.stack([w, 2.0 * w])
    g_fast = jax.vmap(grads(fast), in_axes=(None, 0))(x, ws)[1]
    np.testing.assert_allclose(g_fast, jax.vmap(grads(ref), in_axes=(None, 0))(x, ws)[1], atol=5e-5, rtol=1e-5)


@pytest.mark.parametrize("x_shape, cout", [((2, 2, 2, 16), 8), ((1, 3, 5, 4), 2), ((2, 8, 8, 8), 3)])
def test_fast_transposed_conv_gradients_equal_lax(x_shape, cout):
    """fold2x's gradient is written by hand (seeds are vmapped in one compile)."""
    x, w = rand(x_shape, 5), rand((4, 4, x_shape[-1], cout), 6) / 4.0
    assert_same_gradients(L.conv_transpose2x, L.conv_transpose2x_reference, x, w,
                          (x_shape[0], 2 * x_shape[1], 2 * x_shape[2], cout))


@pytest.mark.parametrize("x_shape", [(2, 31, 31, 4), (1, 6, 6, 8), (2, 9, 12, 3)])
def test_fast_stride2_conv_gradients_equal_lax(x_shape):
    """unfold2x's gradient is written by hand; odd sizes leave the last row unread."""
    x, w = rand(x_shape, 5), rand((4, 4, x_shape[-1], 5), 6) / 4.0
    out = (x_shape[0], (x_shape[1] - 4) // 2 + 1, (x_shape[2] - 4) // 2 + 1, 5)
    assert_same_gradients(lambda x, w: L.conv2d(x, w, 2), lambda x, w: L.conv2d_reference(x, w, 2), x, w, out)


def test_transposed_conv_is_the_scatter_definition_by_hand():
    x = np.arange(4, dtype=np.float32).reshape(1, 2, 2, 1) + 1
    w = np.arange(16, dtype=np.float32).reshape(4, 4, 1, 1)
    out = np.zeros((1, 4, 4, 1), np.float32)
    for i in range(2):
        for j in range(2):
            for o in range(4):
                for q in range(4):
                    ki, kj = o + 1 - 2 * i, q + 1 - 2 * j
                    if 0 <= ki < 4 and 0 <= kj < 4:
                        out[0, o, q, 0] += x[0, i, j, 0] * w[ki, kj, 0, 0]
    assert out[0, 0, 0, 0] == 1 * 5  # o = q = 0 sees only x[0, 0] through tap (1, 1)
    np.testing.assert_allclose(L.conv_transpose2x(jnp.array(x), jnp.array(w)), out, atol=1e-5)
    np.testing.assert_allclose(L.conv_transpose2x_reference(jnp.array(x), jnp.array(w)), out, atol=1e-5)


def test_dense_same_matrix_by_hand():
    w = rand((3, 3, 1, 1), 4)
    m = L.dense_same_matrix(w, 2, 2)
    # Input (0, 0) to output (1, 1) is offset (-1, -1): kernel tap (0, 0).
    assert m.shape == (4, 4)
    assert float(m[0, 3]) == pytest.approx(float(w[0, 0, 0, 0]))
    assert float(m[3, 0]) == pytest.approx(float(w[2, 2, 0, 0]))
    assert float(m[1, 1]) == pytest.approx(float(w[1, 1, 0, 0]))


def test_blur3_is_the_binomial_filter_with_reflected_edges():
    x = rand((2, 7, 5, 3), 4)
    taps = jnp.array([1.0, 2.0, 1.0]) / 4
    kernel = jnp.tile((taps[:, None] * taps[None, :])[:, :, None, None], (1, 1, 1, 3))  # depthwise
    padded = jnp.pad(x, ((0, 0), (1, 1), (1, 1), (0, 0)), mode="reflect")
    ref = jax.lax.conv_general_dilated(padded, kernel, (1, 1), "VALID", dimension_numbers=L.DN,
                                       feature_group_count=3)
    np.testing.assert_allclose(L.blur3(x), ref, atol=1e-6)
    np.testing.assert_allclose(L.blur3(jnp.full((1, 4, 4, 2), 0.7)), 0.7, atol=1e-6)  # keeps a constant
    impulse = jnp.zeros((1, 5, 5, 1)).at[0, 2, 2, 0].set(1.0)
    np.testing.assert_allclose(L.blur3(impulse)[0, 1:4, 1:4, 0], np.outer([1, 2, 1], [1, 2, 1]) / 16, atol=1e-7)
