"""The one way dreamjax turns a seed into a JAX key (DESIGN.md convention 6).

Keys use the ``rbg`` generator: on XLA:CPU here, programs that draw threefry random
numbers compiled about 8x slower (ten parameter initialisers: 17 s with threefry,
2.3 s with rbg), which dominated start-up and the test suite. rbg streams are
deterministic for a given seed and backend.
"""

import jax

PRNG_IMPL = "rbg"


def make_key(seed: int):
    """A typed JAX key for ``seed``."""
    return jax.random.key(int(seed), impl=PRNG_IMPL)
