"""Actor and critic networks (paper Appendix A) and the squashed Gaussian policy.

Actor: a conv whose kernel covers the whole state grid (the paper's 2x2 on its 2x2
state), ReLU, then a 1x1 conv to 3 channels: the mean ``mu`` of a Gaussian over
pre-squash actions u. The critic is the same with 1 output channel. Vector states
(``linear``, ``e2c``) use dense layers of the same widths.

Actions: u ~ N(mu, sigma^2) with a learned state-independent ``log_std`` (3,); the
physical action is ``from_unit(tanh(u))``, so every sample lies inside the action
bounds; the deterministic action is ``from_unit(tanh(mu))``. The log-density of the
squashed action is log N(u; mu, sigma) - sum log(1 - tanh(u)^2) (Haarnoja et al.
2018, Eq. 21).
"""

from __future__ import annotations

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

from dreamjax import actions as A
from dreamjax.model.layers import Conv

INIT_STD = 0.5
LOG_2PI = float(np.log(2 * np.pi))
INIT_HEAD_SCALE = 0.01


class Net(nn.Module):
    """state (B, G, G, C) or (B, Z) -> (B, out)."""

    out: int
    hidden: int = 32

    @nn.compact
    def __call__(self, s):
        if s.ndim == 2:
            h = nn.relu(nn.Dense(self.hidden, name="fc_0")(s))
            return nn.Dense(self.out, name="fc_1")(h)
        h = nn.relu(Conv(self.hidden, s.shape[1], name="conv_0")(s))
        return Conv(self.out, 1, name="conv_1")(h).reshape(s.shape[0], self.out)


def init_actor(key, state_shape, hidden: int = 32, action=(), std: float = INIT_STD) -> dict:
    """``{"net": ..., "log_std": (3,)}`` for states of ``state_shape``; sigma starts at
    ``std`` (in pre-squash units, the unit action range spans about +-1). With ``action``
    (3 physical values strictly inside the bounds) the actor starts as nearly that
    constant policy: the output layer's bias is atanh(to_unit(action)) and its kernel
    is scaled by ``INIT_HEAD_SCALE``, as policy heads commonly are (Andrychowicz et al.
    2021). Without it the bias is 0 and the mean action of an average state is the
    bounds' midpoint. ``std`` may be an array (a sweep member's, checked before)."""
    net = Net(3, hidden).init(key, jnp.zeros((1, *state_shape), jnp.float32))["params"]
    if len(action):
        last = "conv_1" if "conv_1" in net else "fc_1"
        bias = jnp.arctanh(jnp.asarray(A.to_unit(check_init_action(action)), jnp.float32))
        net = {**net, last: {"kernel": net[last]["kernel"] * INIT_HEAD_SCALE, "bias": bias}}
    log_std = np.log(check_init_std(std)) if isinstance(std, (int, float)) else jnp.log(std)  # an array: a sweep's
    return {"net": net, "log_std": jnp.full((3,), log_std, jnp.float32)}


def check_init_action(action) -> np.ndarray:
    """``action`` as float (3,), or a ValueError: it must be 3 finite physical values
    strictly inside the bounds (the squashed mean reaches a bound only at infinity)."""
    a = np.asarray(action, np.float64)
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        raise ValueError(f"init_action must be 3 finite values {A.NAMES}, got {list(np.ravel(a))}")
    inside = (a > A.LOW) & (a < A.HIGH)
    if not inside.all():
        c = int(np.argmin(inside))
        raise ValueError(f"init_action: {A.NAMES[c]}={a[c]:g} must lie strictly inside ({A.LOW[c]:g}, {A.HIGH[c]:g})")
    return a


def check_init_std(std) -> float:
    """``std`` as a float, or a ValueError: sigma must be finite and > 0."""
    if not (np.isfinite(std) and std > 0):
        raise ValueError(f"init_std must be a finite value > 0, got {std}")
    return float(std)


def init_critic(key, state_shape, hidden: int = 32) -> dict:
    return Net(1, hidden).init(key, jnp.zeros((1, *state_shape), jnp.float32))["params"]


def hidden_width(params) -> int:
    """The hidden width of actor or critic params (read from their shapes)."""
    net = params.get("net", params)
    first = net["conv_0"]["kernel"] if "conv_0" in net else net["fc_0"]["kernel"]
    return int(first.shape[-1])


def mean(params, s):
    """Pre-squash mean mu (B, 3)."""
    return Net(3, hidden_width(params)).apply({"params": params["net"]}, s)


def value(params, s):
    """Critic V(s) (B,)."""
    return Net(1, hidden_width(params)).apply({"params": params}, s)[:, 0]


def squash(u):
    """Pre-squash u (..., 3) -> physical actions inside the bounds."""
    return A.from_unit(jnp.tanh(u))


def deterministic(params, key, s):
    """The mean action: (physical (B, 3), u = mu (B, 3)); ``key`` unused."""
    mu = mean(params, s)
    return squash(mu), mu


def sample(params, key, s):
    """A sampled action: (physical (B, 3), pre-squash u (B, 3))."""
    mu = mean(params, s)
    u = mu + jnp.exp(params["log_std"]) * jax.random.normal(key, mu.shape)
    return squash(u), u


def log_prob(params, s, u):
    """log pi(a | s) of the squashed action a = tanh(u) (B,)."""
    mu, log_std = mean(params, s), params["log_std"]
    z = (u - mu) * jnp.exp(-log_std)
    gauss = -0.5 * jnp.sum(z**2 + LOG_2PI, axis=-1) - jnp.sum(log_std)
    log_jac = 2.0 * (np.log(2.0) - u - jax.nn.softplus(-2.0 * u))  # log(1 - tanh(u)^2), stable
    return gauss - jnp.sum(log_jac, axis=-1)
