"""The dreaming model (paper Section 4, Appendix A): Enc, Dec, G(a) + F, R.

The model is four flax.linen modules with pure ``apply`` functions, held together by
:class:`DreamingModel`; its parameters are one pytree
``{"encoder", "decoder", "transition", "reward"}``. States are ``(B, G, G, C)`` for the
convolutional variants and ``(B, Z)`` for ``linear``.

Choices where the paper is silent, each a config field:

* ``decoder_channels``: Appendix A lists "5 transposed convolutional layers" but four
  widths (128, 64, 32, 3); from a 2x2 state five 2x upsamplings reach 64x64, so the
  default is (256, 128, 64, 32, 3), mirroring the encoder.
* ``transition_out``: Appendix A puts a LeakyReLU after every layer of F, the last too;
  the state it must regress is a Gaussian code (mostly in [-3, 3], negative half the
  time), and a LeakyReLU would squash every negative target by 5x, so the default is a
  linear last layer ("leaky_relu" restores the paper's reading).
* the encoder's second head outputs log sigma^2 (unconstrained), sigma = exp(h / 2).

Beyond the paper, ``ensemble`` K > 1 trains K transitions from different
initialisations (their parameters gain a leading member axis), on the same batches
or, with ``train.bootstrap``, each on its own bootstrap resample. A dream then steps
with the members' mean, and counts a goal only where H fires on every member's
prediction (:meth:`DreamingModel.dream_step`): a policy cannot collect the goal
reward in states the members disagree about, which is where a single model is most
easily exploited (the pessimism of offline model-based RL, e.g. MOReL, Kidambi et
al. 2020). The members' spread is also returned, for the learners' optional
uncertainty penalty (MOPO, Yu et al. 2020).

Also beyond the paper, ``target_head`` adds P, a linear read-out of the target's
position in the robot's frame from the state, trained on encoded and on predicted
states (``train.target_pos_weight``) so that the encoder and the transition keep
where a small target lies (an auxiliary task, as UNREAL, Jaderberg et al. 2017).
``target_view`` gives P a third output, the logit that the target is in view
(``train.target_view_weight``). Dreams use P only when a learner asks for the
aiming cost or for P's agreement with H's goals (``aim``, ``reach``, ``dream.rollout``).

``transition_residual`` (beyond the paper) makes f(s, a) = s + F([s, G(a)]): keeping
the state is then the default, and F learns only what an action changes, as the
dynamics models of Nagabandi et al. (2017), which predict state differences.

``action_input="pose"`` (beyond the paper) feeds G the action's commanded change of
pose (forward, left, heading; ``actions.pose_change``) instead of the action itself.
What the camera sees next depends on the pose change alone, and many actions share
one: (25, 5, -28) barely moves the robot, like (0, 5, 0), but lies in a corner of the
action box that random actions rarely visit, so a model fed the raw action guesses
there, and the learners were measured to exploit the guess (docs/learning.md).

``anti_alias`` (beyond the paper) blurs each stride-2 conv's input with a fixed 3x3
binomial filter (``layers.blur3``, Zhang 2019). The paper's encoder subsamples without
it, and a one-degree turn, about one pixel, was measured to move its state almost half
as far as a 20 cm drive (``evaluate-model --smoothness``): a state that rough in the
pose cannot be predicted from the action. The parameters keep their shapes.
"""

from __future__ import annotations

import dataclasses

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

from dreamjax import actions as A
from dreamjax.model import pretrained
from dreamjax.model.layers import DENSE, Conv, ConvTranspose2x, blur3, dense_kernels, leaky_relu

VARIANTS = ("conv", "linear", "tsd", "standard_reward", "imagenet", "e2c", "occupancy")
ACTION_REPS = ("conv", "spatial", "linear")
ACTION_INPUTS = ("action", "pose")


@dataclasses.dataclass(frozen=True)
class ModelConfig:
    """Architecture. ``variant``: conv (the paper's), linear (vector latent, World
    Models), tsd (target-specific decoders, Fig. 8), standard_reward (goal-classifier
    CNN features as the state, no decoder), imagenet (frozen features of a pretrained
    CNN read from ``features``, an .npz; see model/pretrained.py), e2c (Embed to
    Control, Watter et al. 2015: a vector latent with locally linear dynamics),
    occupancy (a fixed object-occupancy grid from segmentation masks, standing in for
    the paper's SSD detector, Table VIII; see :func:`occupancy_images`). ``grid``: representation size (Table X);
    ``image_size``: input size (Table IX); ``action_rep``: Table XII; ``action_input``:
    what G and E2C's B read, the action scaled to [-1, 1] (the paper's) or its pose
    change (:func:`action_features`);
    ``transition_channels``: the widths of F's first three layers (Appendix A)."""

    variant: str = "conv"
    image_size: int = 64
    grid: int = 2
    state_channels: int = 256
    latent_dim: int = 1024
    encoder_channels: tuple[int, ...] = (32, 64, 128, 256)
    decoder_channels: tuple[int, ...] = (256, 128, 64, 32, 3)
    transition_channels: tuple[int, int, int] = (512, 512, 256)
    action_rep: str = "conv"
    transition_out: str = "linear"
    num_targets: int = 1
    features: str = ""
    fast: bool = True
    ensemble: int = 1
    target_head: bool = False
    target_view: bool = False
    transition_residual: bool = False
    action_input: str = "action"
    anti_alias: bool = False

    def __post_init__(self):
        if self.variant not in VARIANTS:
            raise ValueError(f"model.variant must be one of {VARIANTS}, got {self.variant!r}")
        if self.action_rep not in ACTION_REPS:
            raise ValueError(f"model.action_rep must be one of {ACTION_REPS}, got {self.action_rep!r}")
        if self.action_input not in ACTION_INPUTS:
            raise ValueError(f"model.action_input must be one of {ACTION_INPUTS}, got {self.action_input!r}")
        if self.transition_out not in ("linear", "leaky_relu"):
            raise ValueError(f"model.transition_out must be 'linear' or 'leaky_relu', got {self.transition_out!r}")
        if len(self.transition_channels) != 3 or min(self.transition_channels) < 1:
            raise ValueError(f"model.transition_channels must be three widths >= 1, got {self.transition_channels}")
        if self.transition_residual and self.variant == "e2c":
            raise ValueError("model.transition_residual does not apply to e2c, whose A = I + v r^T already keeps z")
        if self.ensemble < 1 or (self.ensemble > 1 and self.variant == "e2c"):
            raise ValueError(f"model.ensemble must be >= 1 (and 1 for e2c), got {self.ensemble}")
        encoder_plan(self)  # raises on sizes that do not fit
        decoder_plan(self)

    @property
    def has_decoder(self) -> bool:
        return self.variant not in ("standard_reward", "imagenet", "occupancy")

    @property
    def vector_state(self) -> bool:
        return self.variant in ("linear", "e2c")

    def state_shape(self) -> tuple[int, ...]:
        return (self.latent_dim,) if self.vector_state else (self.grid, self.grid, self.state_channels)


def encoder_plan(cfg: ModelConfig) -> list[tuple[int, int, int]]:
    """(kernel, stride, channels) of the encoder trunk for ``cfg.image_size`` -> grid.

    4x4 stride-2 VALID convs (Appendix A) while the next size stays >= grid (64 -> 31
    -> 14 -> 6 -> 2, and 32, 128, 256 also land on 2), then, if needed, one VALID conv
    with kernel size - grid + 1 to land exactly on the grid.
    """
    size, plan, i = cfg.image_size, [], 0
    while (size - 4) // 2 + 1 >= cfg.grid and (size - 4) // 2 + 1 >= 1:
        ch = cfg.encoder_channels[min(i, len(cfg.encoder_channels) - 1)]
        plan.append((4, 2, ch))
        size, i = (size - 4) // 2 + 1, i + 1
    if not plan:
        raise ValueError(f"model.image_size {cfg.image_size} is too small for grid {cfg.grid}")
    if size != cfg.grid:
        plan.append((size - cfg.grid + 1, 1, cfg.encoder_channels[-1]))
    return plan


def decoder_plan(cfg: ModelConfig) -> tuple[int, ...]:
    """Channels of the 2x transposed convs from grid up to image_size."""
    size, n = cfg.grid, 0
    while size < cfg.image_size:
        size, n = size * 2, n + 1
    if size != cfg.image_size:
        raise ValueError(f"model.image_size {cfg.image_size} is not grid {cfg.grid} times a power of two")
    ch = tuple(cfg.decoder_channels)
    if n > len(ch):
        ch = (ch[0],) * (n - len(ch)) + ch
    return ch[len(ch) - n :]


def occupancy_images(classes: np.ndarray) -> np.ndarray:
    """Class maps uint8 (N, H, W) (office.CLASSES) -> occupancy 'images' uint8 (N, H, W, 3)
    with one channel each for furniture, target and obstacle (255 where present)."""
    return np.stack([(classes == c) * np.uint8(255) for c in (1, 2, 3)], axis=-1).astype(np.uint8)


def to_float_image(images):
    """uint8 (B, H, W, 3) -> float32 in [0, 1]."""
    return images.astype(jnp.float32) / 255.0


class Encoder(nn.Module):
    """Enc: image (B, S, S, 3) float -> (mu, log sigma^2), each of the state shape.

    Every layer runs in its matmul form; measured here (batch 64, forward on I_t and
    I_t+1, backward on I_t) the 4x4 stride-2 im2col beat ``lax.conv`` on every layer,
    the 31x31x32 one included (62 against 77 ms).
    """

    cfg: ModelConfig

    @nn.compact
    def __call__(self, x):
        cfg = self.cfg
        for i, (k, s, ch) in enumerate(encoder_plan(cfg)):
            if cfg.anti_alias and s == 2:
                x = blur3(x)
            x = nn.relu(Conv(ch, k, s, fast=cfg.fast, name=f"conv_{i}")(x))
        if cfg.variant == "standard_reward":  # deterministic CNN features
            return x, jnp.full_like(x, -jnp.inf)
        if cfg.vector_state:
            x = x.reshape(x.shape[0], -1)
            return nn.Dense(cfg.latent_dim, name="mu")(x), nn.Dense(cfg.latent_dim, name="log_var")(x)
        mu = Conv(cfg.state_channels, 1, fast=cfg.fast, name="mu")(x)
        return mu, Conv(cfg.state_channels, 1, fast=cfg.fast, name="log_var")(x)


class Decoder(nn.Module):
    """Dec: state -> image (B, S, S, 3) in [0, 1]: 3x3 conv 256 + ReLU, then 2x
    transposed convs with ReLU between and a sigmoid at the end."""

    cfg: ModelConfig

    @nn.compact
    def __call__(self, s):
        cfg = self.cfg
        if cfg.vector_state:
            s = nn.Dense(cfg.grid * cfg.grid * cfg.encoder_channels[-1], name="fc")(s)
            s = nn.relu(s).reshape(s.shape[0], cfg.grid, cfg.grid, cfg.encoder_channels[-1])
        x = nn.relu(Conv(256, 3, padding="SAME", fast=cfg.fast, name="conv_0")(s))
        chans = decoder_plan(cfg)
        for i, ch in enumerate(chans):
            x = ConvTranspose2x(ch, fast=cfg.fast, name=f"deconv_{i}")(x)
            x = nn.relu(x) if i < len(chans) - 1 else nn.sigmoid(x)
        return x


def action_features(cfg: ModelConfig, a):
    """What the transition reads of physical actions a (B, 3): the action scaled to
    [-1, 1] (``action_input="action"``, the paper's), or its pose change over
    ``actions.POSE_SCALE`` (``"pose"``), also within about [-1, 1]."""
    if cfg.action_input == "pose":
        return A.pose_change(a.astype(jnp.float32), jnp) / A.POSE_SCALE
    return A.to_unit(a).astype(jnp.float32)


class Transition(nn.Module):
    """f(s, a) = F([s, G(a)]) (Eqs. 2-3), or s + F([s, G(a)]) with
    ``transition_residual``; ``a`` in physical units, read by :func:`action_features`."""

    cfg: ModelConfig

    @nn.compact
    def __call__(self, s, a):
        cfg = self.cfg
        u = action_features(cfg, a)
        g = leaky_relu(nn.Dense(64, name="action_fc_0")(u))
        g = leaky_relu(nn.Dense(128, name="action_fc_1")(g))
        if cfg.vector_state:
            h = jnp.concatenate([s, g], axis=-1)
            h = leaky_relu(nn.Dense(1024, name="fc_0")(h))
            h = leaky_relu(nn.Dense(1024, name="fc_1")(h))
            return self._finish(s, nn.Dense(cfg.latent_dim, name="fc_2")(h))
        b, gr = s.shape[0], cfg.grid
        if cfg.action_rep == "linear":  # Table XII (i): 32-d vector at every position
            g = nn.Dense(32, name="action_fc_2")(g)
            g = jnp.broadcast_to(g[:, None, None, :], (b, gr, gr, 32))
        else:  # depool: fc to G*G*32, reshape (Table XII (ii) 'spatial' stops here)
            if gr != 2:
                g = leaky_relu(nn.Dense(gr * gr * 32, name="action_fc_2")(g))
            g = g.reshape(b, gr, gr, 32)
            if cfg.action_rep == "conv":
                g = leaky_relu(Conv(32, 3, padding="SAME", fast=cfg.fast, name="action_conv_0")(g))
                g = leaky_relu(Conv(64, 1, fast=cfg.fast, name="action_conv_1")(g))
        h = jnp.concatenate([s, g], axis=-1)
        w0, w1, w2 = cfg.transition_channels
        h = leaky_relu(Conv(w0, 3, padding="SAME", fast=cfg.fast, name="conv_0")(h))
        h = leaky_relu(Conv(w1, 1, fast=cfg.fast, name="conv_1")(h))
        h = leaky_relu(Conv(w2, 3, padding="SAME", fast=cfg.fast, name="conv_2")(h))
        return self._finish(s, Conv(s.shape[-1], 1, fast=cfg.fast, name="conv_3")(h))

    def _finish(self, s, out):
        """F's last activation, then s + F(...) when ``transition_residual``."""
        out = leaky_relu(out) if self.cfg.transition_out == "leaky_relu" else out
        return s + out if self.cfg.transition_residual else out


class LocallyLinear(nn.Module):
    """E2C's transition (Watter et al. 2015, Eq. 6): z' = A z + B u + o with
    A = I + v r^T, and v, r, B, o predicted from z by a small MLP; u = a in [-1, 1]."""

    cfg: ModelConfig
    hidden: int = 256

    def setup(self):
        n = self.cfg.latent_dim
        self.fc_0, self.fc_1 = nn.Dense(self.hidden), nn.Dense(self.hidden)
        self.v, self.r, self.B, self.o = nn.Dense(n), nn.Dense(n), nn.Dense(n * 3), nn.Dense(n)

    def parts(self, z):
        """(v, r, B, o) for each z: (B, Z), (B, Z), (B, Z, 3), (B, Z)."""
        h = nn.relu(self.fc_1(nn.relu(self.fc_0(z))))
        return self.v(h), self.r(h), self.B(h).reshape(z.shape[0], z.shape[1], 3), self.o(h)

    def __call__(self, z, a, return_parts: bool = False):
        v, r, b, o = self.parts(z)
        u = action_features(self.cfg, a)
        nxt = z + v * jnp.sum(r * z, axis=-1, keepdims=True) + jnp.einsum("bij,bj->bi", b, u) + o
        return (nxt, (v, r)) if return_parts else nxt


class Reward(nn.Module):
    """R / H: state -> goal logit (B,): 2x2 conv 32 + ReLU, 1x1 conv 1 (Appendix A);
    the sigmoid of the logit is the goal probability. On grids larger than 2x2 the
    per-position logits are averaged."""

    cfg: ModelConfig

    @nn.compact
    def __call__(self, s):
        cfg = self.cfg
        if s.ndim == 2:
            h = nn.relu(nn.Dense(32, name="fc_0")(s))
            return nn.Dense(1, name="fc_1")(h)[:, 0]
        k = min(2, s.shape[1])
        h = nn.relu(Conv(32, k, fast=cfg.fast, name="conv_0")(s))
        return Conv(1, 1, fast=cfg.fast, name="conv_1")(h).mean(axis=(1, 2, 3))


class TargetHead(nn.Module):
    """P: state (B, *state) -> the target's position in the robot's frame (B, 2),
    (forward, left) in units of ``TARGET_SCALE_M``: one dense layer on the flattened
    state, so what it reads is linearly present in the state. With ``view`` a third
    column is the logit that the target lies in the camera's field of view."""

    view: bool = False

    @nn.compact
    def __call__(self, s):
        return nn.Dense(3 if self.view else 2, name="fc")(s.reshape(s.shape[0], -1))


TARGET_SCALE_M = 3.0  # P's unit; the office is 6 m x 5 m


class DreamingModel:
    """The four modules and their pure functions of ``params``.

    ``params["decoder"]`` has a leading target axis (size num_targets) for ``tsd``,
    ``params["transition"]`` a leading member axis (size ensemble) when ensemble > 1.
    """

    def __init__(self, cfg: ModelConfig):
        self.cfg = cfg
        self.encoder, self.reward = Encoder(cfg), Reward(cfg)
        self.transition = LocallyLinear(cfg) if cfg.variant == "e2c" else Transition(cfg)
        self.decoder = Decoder(cfg) if cfg.has_decoder else None
        self.target_head = TargetHead(cfg.target_view) if cfg.target_head else None
        self.features = pretrained.load_features(cfg.features) if cfg.variant == "imagenet" else None

    def init(self, key) -> dict:
        """Fresh parameters (jitted: op-by-op initialisation of 6 M parameters is slow)."""
        return jax.jit(self._init)(key)

    def _init(self, key) -> dict:
        cfg = self.cfg
        k1, k2, k3, k4 = jax.random.split(key, 4)
        img = jnp.zeros((1, cfg.image_size, cfg.image_size, 3), jnp.float32)
        s = jnp.zeros((1, *cfg.state_shape()), jnp.float32)
        params = {
            "encoder": self._encoder_init(k1, img),
            "transition": self._transition_init(k2, s),
            "reward": self.reward.init(k3, s)["params"],
        }
        if self.target_head is not None:
            params["target_head"] = self.target_head.init(jax.random.fold_in(k3, 1), s)["params"]
        if cfg.variant == "tsd":
            keys = jax.random.split(k4, cfg.num_targets)
            params["decoder"] = jax.vmap(lambda k: self.decoder.init(k, s)["params"])(keys)
        elif self.decoder is not None:
            params["decoder"] = self.decoder.init(k4, s)["params"]
        return params

    def _transition_init(self, key, s):
        init = lambda k: self.transition.init(k, s, jnp.zeros((1, 3), jnp.float32))["params"]
        return init(key) if self.cfg.ensemble == 1 else jax.vmap(init)(jax.random.split(key, self.cfg.ensemble))

    def _encoder_init(self, key, img):
        if self.cfg.variant == "occupancy":
            return {}
        return self.features[0] if self.features else self.encoder.init(key, img)["params"]

    def encode(self, params, images):
        """uint8 or float images (B, S, S, 3) -> (mu, log_var) of the state shape."""
        x = to_float_image(images) if images.dtype == jnp.uint8 else images
        if self.cfg.variant == "occupancy":  # fixed: the fraction of each cell each class covers
            g = self.cfg.grid
            s = jax.image.resize(x, (x.shape[0], g, g, 3), "linear", antialias=True)
            return jax.lax.stop_gradient(s), jnp.full_like(s, -jnp.inf)
        if self.features:
            _, strides, mean, std = self.features
            s = pretrained.extract(params["encoder"], strides, mean, std, x, self.cfg.grid)
            return s, jnp.full_like(s, -jnp.inf)
        return self.encoder.apply({"params": params["encoder"]}, x)

    def state(self, params, images):
        """s = mu, the state after training (Section 4.1)."""
        return self.encode(params, images)[0]

    def decode(self, params, s, target=None):
        """Dec(s) in [0, 1]; for tsd ``target`` (an int, traced or not) picks the decoder."""
        p = params["decoder"]
        if self.cfg.variant == "tsd":
            if target is None:
                raise ValueError("the tsd model needs a target index to decode")
            p = jax.tree_util.tree_map(lambda x: x[target], p)
        return self.decoder.apply({"params": p}, s)

    def decode_grouped(self, params, s, targets):
        """tsd: s (G, n, *state) where group g is decoded by decoder ``targets[g]``
        -> (G, n, S, S, 3); one pass through each group's decoder."""
        p = jax.tree_util.tree_map(lambda x: x[targets], params["decoder"])
        return jax.vmap(lambda pk, sk: self.decoder.apply({"params": pk}, sk))(p, s)

    def decode_all_targets(self, params, s):
        """tsd: every target's decoding of s, (K, B, S, S, 3) (paper Fig. 7)."""
        return jax.vmap(lambda p: self.decoder.apply({"params": p}, s))(params["decoder"])

    def with_dense_transition(self, params):
        """``params`` with the transition's 3x3 SAME kernels also as dense matrices
        (:func:`layers.dense_kernels`, under ``transition_dense``), which :meth:`step` and
        :meth:`step_members` then use: a loss that steps the transition many times builds
        them once, and each kernel's gradient is summed over the steps before its one
        scatter (docs/performance.md). Unchanged for the plain forms (``fast`` off), a
        vector state or a grid wider than 2x2."""
        if not self.cfg.fast:
            return params
        dense = dense_kernels(params["transition"], self.cfg.grid)
        return {**params, "transition_dense": dense} if dense else params

    @staticmethod
    def _transition_vars(params):
        """The transition's variables: its params, and its dense kernels where built."""
        dense = params.get("transition_dense")
        return {"params": params["transition"], **({DENSE: dense} if dense else {})}

    def step(self, params, s, a):
        """f(s, a): (B, *state), (B, 3) physical actions -> next state (B, *state); with
        an ensemble, the members' mean."""
        if self.cfg.ensemble == 1:
            return self.transition.apply(self._transition_vars(params), s, a)
        return self.step_members(params, self.tile(s), a).mean(axis=0)

    def tile(self, s):
        """One state per ensemble member: (B, *state) -> (K, B, *state)."""
        return jnp.broadcast_to(s, (self.cfg.ensemble, *s.shape))

    def step_members(self, params, s, a):
        """Each member k steps its own state: s (K, B, *state), a (B, 3) -> (K, B, *state)."""
        if self.cfg.ensemble == 1:
            return self.transition.apply(self._transition_vars(params), s[0], a)[None]
        return jax.vmap(lambda v, sk: self.transition.apply(v, sk, a))(self._transition_vars(params), s)

    def dream_step(self, params, s, a, noise=None, key=None):
        """One dreamed step: (next state (B, *state), its goal probability (B,), the
        members' spread (B,)). With an ensemble the next state is the members' mean
        f_bar, the goal probability the smallest H over the members' predictions (a
        goal needs them all), and the spread sqrt(mean_k ||f_k - f_bar||^2); a single
        model's spread is 0. ``noise`` sigma (*state) makes the step a sample: each
        prediction f + sigma eps, eps ~ N(0, 1) drawn with ``key``."""
        sample = (lambda f: f) if noise is None else (lambda f: f + noise * jax.random.normal(key, f.shape, f.dtype))
        if self.cfg.ensemble == 1:
            nxt = sample(self.step(params, s, a))
            return nxt, self.goal_prob(params, nxt), jnp.zeros(s.shape[:1], nxt.dtype)
        f = sample(self.step_members(params, self.tile(s), a))
        mean = f.mean(axis=0)
        spread = jnp.sqrt(jnp.mean(jnp.sum((f - mean) ** 2, axis=tuple(range(2, f.ndim))), axis=0))
        return mean, jax.vmap(lambda x: self.goal_prob(params, x))(f).min(axis=0), spread

    def step_e2c(self, params, s, a):
        """E2C: (next mean, (v, r)) where A = I + v r^T, for the KL of its loss."""
        return self.transition.apply({"params": params["transition"]}, s, a, return_parts=True)

    def goal_logit(self, params, s):
        return self.reward.apply({"params": params["reward"]}, s)

    def target_read(self, params, s):
        """P(s) with the in-view output (``model.target_view``): ((B, 2) the target's
        (forward, left) offset / TARGET_SCALE_M, (B,) the logit that it is in view)."""
        out = self.target_head.apply({"params": params["target_head"]}, s)
        return out[:, :2], out[:, 2]

    def target_position(self, params, s):
        """P(s): (B, *state) -> (B, 2), the target's (forward, left) offset / TARGET_SCALE_M."""
        return self.target_head.apply({"params": params["target_head"]}, s)[:, :2]

    def target_view_logit(self, params, s):
        """(B,) the logit that the target is in view in s (``model.target_view``)."""
        return self.target_read(params, s)[1]

    def goal_prob(self, params, s):
        """H(s): the goal probability (B,)."""
        return jax.nn.sigmoid(self.goal_logit(params, s))
