"""A batch axis split over all local devices with ``jax.sharding`` (DESIGN.md roadmap).

    s0 = split_leading(s0)   # inside a jitted function: (B, ...) split over a Mesh of jax.devices()

On one device :func:`split_leading` is the identity and the programs are those of a
single device. With several (GPUs, or CPU devices made with
``XLA_FLAGS=--xla_force_host_platform_device_count=N``) it constrains the leading
axis of each array to a 1-D ``Mesh`` over ``jax.devices()`` (axis ``"batch"``):
XLA partitions everything computed from it and all-reduces what sums over it, so a
dream's B trajectories, a CMA-ES population and a training batch run on all devices
and give the one-device numbers up to float32 round-off. An array whose leading
axis the device count does not divide is left to XLA. Across hosts
(``jax.distributed.initialize()``) ``jax.devices()`` are every host's devices.
"""

from __future__ import annotations

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

AXIS = "batch"


def mesh() -> Mesh | None:
    """A 1-D mesh over every device, or None on one device."""
    devices = jax.devices()
    return Mesh(np.array(devices), (AXIS,)) if len(devices) > 1 else None


def split_leading(tree):
    """``tree`` with each array's leading axis split over :func:`mesh`'s devices
    (identity on one device, for scalars and where the count does not divide it)."""
    m = mesh()
    if m is None:
        return tree
    spec = NamedSharding(m, PartitionSpec(AXIS))

    def one(x):
        if getattr(x, "ndim", 0) == 0 or x.shape[0] % m.size:
            return x
        return jax.lax.with_sharding_constraint(x, spec)

    return jax.tree_util.tree_map(one, tree)
