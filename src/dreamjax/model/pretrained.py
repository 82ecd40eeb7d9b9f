"""A user-supplied pretrained feature extractor (the Standard-ImageNet baseline, Table II).

No weights can be downloaded here, so the baseline reads a CNN from a numpy file:

    conv_0/kernel  float32 (kh, kw, Cin=3, C0)   conv_0/bias (C0,)   conv_0/stride  int ()
    conv_1/kernel  float32 (kh, kw, C0, C1)      ...
    mean, std      float32 (3,)  optional: input normalisation of RGB in [0, 1]

(the layout of a Flax/TF NHWC conv; a PyTorch OIHW kernel is ``w.transpose(2, 3, 1, 0)``).
Every layer is a VALID conv followed by ReLU; the last feature map is averaged down to
the model's grid and is the state, frozen while the transition and goal detector train.
"""

from __future__ import annotations

import os

import jax
import numpy as np

from dreamjax import data
from dreamjax.errors import StageError
from dreamjax.model.layers import conv2d


def load_features(path: str):
    """Read and check the file: (params {'conv_i': {'kernel', 'bias'}}, strides, mean, std)."""
    if not path:
        raise StageError("model.variant=imagenet needs model.features=PATH to a feature extractor .npz")
    if not os.path.isfile(path):
        raise StageError(f"feature extractor file not found: {path}")
    try:
        with np.load(path, allow_pickle=False) as f:
            arrays = {k: f[k] for k in f.files}
    except data.NPZ_ERRORS as e:
        raise StageError(f"{path}: not a readable npz file: {e}") from None
    params, strides, cin, i = {}, [], 3, 0
    while f"conv_{i}/kernel" in arrays:
        k, b = arrays[f"conv_{i}/kernel"], arrays.get(f"conv_{i}/bias")
        if k.ndim != 4 or k.shape[2] != cin:
            raise StageError(f"{path}: conv_{i}/kernel has shape {k.shape}, expected (kh, kw, {cin}, C)")
        if b is None or b.shape != (k.shape[3],):
            raise StageError(f"{path}: conv_{i}/bias missing or not of shape ({k.shape[3]},)")
        if not (np.isfinite(k).all() and np.isfinite(b).all()):
            raise StageError(f"{path}: conv_{i} holds NaN or inf")
        stride = int(arrays.get(f"conv_{i}/stride", 1))
        params[f"conv_{i}"] = {"kernel": k.astype(np.float32), "bias": b.astype(np.float32)}
        strides.append(stride)
        cin, i = k.shape[3], i + 1
    if not params:
        raise StageError(f"{path}: no conv_0/kernel array (see dreamjax.model.pretrained for the layout)")
    mean = arrays.get("mean", np.zeros(3, np.float32)).astype(np.float32)
    std = arrays.get("std", np.ones(3, np.float32)).astype(np.float32)
    if mean.shape != (3,) or std.shape != (3,) or not (std > 0).all():
        raise StageError(f"{path}: mean and std must be (3,) with std > 0")
    return params, tuple(strides), mean, std


def extract(params, strides, mean, std, images, grid: int):
    """Frozen features: images float (B, S, S, 3) in [0, 1] -> (B, grid, grid, C)."""
    x = (images - mean) / std
    for i, stride in enumerate(strides):
        p = params[f"conv_{i}"]
        x = jax.nn.relu(conv2d(x, p["kernel"], stride, "VALID") + p["bias"])
    if x.shape[1] < grid:
        raise StageError(f"the feature map is {x.shape[1]}x{x.shape[2]}, smaller than the grid {grid}")
    x = jax.image.resize(x, (x.shape[0], grid, grid, x.shape[3]), "linear", antialias=True)
    return jax.lax.stop_gradient(x)
