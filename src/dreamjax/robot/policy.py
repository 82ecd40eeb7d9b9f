"""The exported policy in numpy: frame -> Enc (mean) -> actor -> action, and H (goal).

``policy.npz`` holds float32 arrays under flat names (``encoder/conv_0/kernel``,
``policy/conv_1/bias``, ``reward/conv_0/kernel``, ...) and ``meta/fingerprint``;
``policy.json`` beside it holds the schema version, the input preprocessing, the
layer list of each network, every array's shape, the action bounds, the goal
threshold, ``reach_m`` and the fingerprint (a SHA-256 of the layers and shapes). A
policy learned with ``reach`` d > 0 also carries the target head P (``target/fc``): its
goal probability is H's only where P puts the target in view within d metres, as in the
dreams it learned in (``dreamjax.dream.rollout.agreed_goal``); schema version 1 had no
``reach_m`` and reads as d = 0. Version 3 adds ``"blur": true`` to the encoder layers of
an anti-aliased model (``model.anti_alias``), whose input is low-passed first
(:func:`blur3`); an older reader would skip it silently, hence the new version.
:meth:`Policy.load`
checks all of it and names what is wrong. This module imports only numpy (and OpenCV
when a frame needs converting or resizing), never JAX.
"""

from __future__ import annotations

import hashlib
import json
import os
import zipfile
import zlib

import numpy as np

from dreamjax.filters import blur3

SCHEMA_VERSION = 3
READS = (1, 2, 3)  # schema versions this module loads
FORMAT = "dreamjax-policy"


class PolicyFileError(ValueError):
    """A policy file that cannot be used (missing, corrupt, wrong version or shapes)."""


class FrameError(ValueError):
    """A camera frame that cannot be used (empty, wrong dtype or channel count)."""


def fingerprint(networks: dict, arrays: dict) -> str:
    """SHA-256 over the layer lists and the array shapes (sorted JSON)."""
    text = json.dumps({"networks": networks, "arrays": arrays}, sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()


def json_path(npz_path: str) -> str:
    return os.path.splitext(npz_path)[0] + ".json"


def _conv(x, kernel, bias, stride: int):
    """VALID conv as im2col + one matmul: x (N, H, W, Cin) -> (N, Ho, Wo, Cout)."""
    kh, kw, cin, cout = kernel.shape
    n, h, w, _ = x.shape
    ho, wo = (h - kh) // stride + 1, (w - kw) // stride + 1
    if kh == kw == 1 and stride == 1:
        return x @ kernel[0, 0] + bias
    sn, sh, sw, sc = x.strides
    patches = np.lib.stride_tricks.as_strided(x, (n, ho, wo, kh, kw, cin),
                                              (sn, sh * stride, sw * stride, sh, sw, sc), writeable=False)
    cols = patches.reshape(n * ho * wo, kh * kw * cin)
    return (cols @ kernel.reshape(kh * kw * cin, cout) + bias).reshape(n, ho, wo, cout)


def run_layers(layers: list, arrays: dict, prefix: str, x):
    """Apply a network's layer list: each {"name", "op": conv|dense, "stride", "act"},
    and ``"blur": true`` where the layer's input is low-passed first."""
    for layer in layers:
        k, b = arrays[f"{prefix}/{layer['name']}/kernel"], arrays[f"{prefix}/{layer['name']}/bias"]
        if layer.get("blur"):
            x = blur3(x)
        if layer["op"] == "conv":
            x = _conv(np.ascontiguousarray(x), k, b, layer.get("stride", 1))
        else:
            x = x.reshape(x.shape[0], -1) @ k + b
        if layer.get("act") == "relu":
            x = np.maximum(x, 0.0)
    return x


class Policy:
    """An exported policy. ``act(frame)`` -> (action (3,) float64 in physical units
    (d_alpha_deg, d_v_cm, d_omega_deg), goal probability)."""

    def __init__(self, meta: dict, arrays: dict, path: str = "", dtype=np.float32):
        self.dtype = np.dtype(dtype)
        if self.dtype not in (np.float32, np.float64):
            raise ValueError(f"dtype must be float32 or float64, got {self.dtype}")
        self.meta, self.path = meta, path
        self.arrays = {k: v.astype(self.dtype, copy=False) for k, v in arrays.items()}
        self.size = int(meta["input"]["size"])
        self.low = np.asarray(meta["actions"]["low"], self.dtype)
        self.high = np.asarray(meta["actions"]["high"], self.dtype)
        self.goal_threshold = float(meta["goal_threshold"])
        self.networks = meta["networks"]
        self.reach = float(meta.get("reach_m", 0.0))
        self.target_scale = float(meta.get("target_scale_m", 0.0))

    @classmethod
    def load(cls, path: str, dtype=np.float32) -> "Policy":
        """Load ``policy.npz`` and the ``policy.json`` beside it, checking the schema
        version, the fingerprint and every array's name, shape and dtype. ``dtype``:
        the precision to compute in (float32 as exported; float64 for reference runs)."""
        jpath = json_path(path)
        for p in (path, jpath):
            if not os.path.isfile(p):
                raise PolicyFileError(f"{p} not found (an export writes policy.npz and policy.json side by side)")
        try:
            with open(jpath) as f:
                meta = json.load(f)
        except (OSError, ValueError) as e:
            raise PolicyFileError(f"{jpath}: not readable as JSON ({e})") from None
        if not isinstance(meta, dict) or meta.get("format") != FORMAT:
            raise PolicyFileError(f"{jpath}: not a dreamjax policy file (no \"format\": \"{FORMAT}\")")
        if meta.get("schema_version") not in READS:
            raise PolicyFileError(f"{jpath}: schema version {meta.get('schema_version')!r}; this module reads "
                                  f"versions {READS}; export the policy again")
        for key in ("networks", "arrays", "fingerprint", "input", "actions", "goal_threshold"):
            if key not in meta:
                raise PolicyFileError(f"{jpath}: missing field {key!r}")
        reach = meta.get("reach_m", 0.0)
        if not isinstance(reach, (int, float)) or not reach >= 0:
            raise PolicyFileError(f"{jpath}: reach_m must be a number >= 0, got {reach!r}")
        if reach and ("target" not in meta["networks"] or not meta.get("target_scale_m", 0) > 0):
            raise PolicyFileError(f"{jpath}: reach_m = {reach} needs the target head (networks.target) and "
                                  f"target_scale_m > 0")
        if fingerprint(meta["networks"], meta["arrays"]) != meta["fingerprint"]:
            raise PolicyFileError(f"{jpath}: the fingerprint does not match the layers and shapes it lists "
                                  f"(edited by hand?)")
        try:
            with np.load(path, allow_pickle=False) as z:
                arrays = {name: z[name] for name in z.files}
        except (OSError, ValueError, EOFError, zipfile.BadZipFile, zlib.error, KeyError) as e:
            raise PolicyFileError(f"{path}: corrupt or truncated weights file ({type(e).__name__}: {e})") from None
        stored = arrays.pop("meta/fingerprint", None)
        if stored is None or bytes(stored).decode(errors="replace") != meta["fingerprint"]:
            raise PolicyFileError(f"{path}: its fingerprint does not match {jpath}: the two files come from "
                                  f"different exports (another architecture?)")
        want = {k: tuple(v) for k, v in meta["arrays"].items()}
        missing = sorted(set(want) - set(arrays))
        extra = sorted(set(arrays) - set(want))
        if missing:
            raise PolicyFileError(f"{path}: missing array(s) {missing[:4]}")
        if extra:
            raise PolicyFileError(f"{path}: unexpected array(s) {extra[:4]} (another architecture?)")
        for name, shape in want.items():
            a = arrays[name]
            if a.shape != shape:
                raise PolicyFileError(f"{path}: array {name} has shape {a.shape}, expected {shape}")
            if a.dtype != np.float32:
                raise PolicyFileError(f"{path}: array {name} has dtype {a.dtype}, expected float32")
            if not np.isfinite(a).all():
                raise PolicyFileError(f"{path}: array {name} holds NaN or inf")
        size = meta["input"].get("size") if isinstance(meta["input"], dict) else None
        if isinstance(size, bool) or not isinstance(size, int) or size < 1:
            raise PolicyFileError(f"{jpath}: input.size must be a whole number of pixels >= 1, got {size!r}")
        policy = cls(meta, arrays, path, dtype)
        try:  # the frame size has to lead the encoder's layers to the arrays' shapes
            policy.forward(np.zeros((1, size, size, 3), dtype))
        except ValueError as e:
            raise PolicyFileError(f"{jpath}: input.size = {size} does not fit the arrays of {path} ({e}); "
                                  f"export the policy again") from None
        return policy

    # -- frames ------------------------------------------------------------------------
    def prepare(self, frame, rgb: bool = False) -> np.ndarray:
        """A camera frame (H, W, 3) uint8, BGR unless ``rgb`` -> (S, S, 3) RGB in [0, 1]
        (the policy's dtype), resized (INTER_AREA) as recordings are."""
        f = np.asarray(frame)
        if f.size == 0:
            raise FrameError(f"empty frame (shape {f.shape})")
        if f.dtype != np.uint8:
            raise FrameError(f"frame dtype is {f.dtype}; expected uint8 (0-255) as a camera gives")
        if f.ndim != 3 or f.shape[2] != 3:
            raise FrameError(f"frame shape is {f.shape}; expected (H, W, 3) colour")
        if not rgb:
            f = f[..., ::-1]
        if f.shape[:2] != (self.size, self.size):
            import cv2

            f = cv2.resize(np.ascontiguousarray(f), (self.size, self.size), interpolation=cv2.INTER_AREA)
        return f.astype(self.dtype) / self.dtype.type(255.0)

    # -- the networks ----------------------------------------------------------------------
    def state(self, x) -> np.ndarray:
        """Enc mean: x float32 (N, S, S, 3) in [0, 1] -> (N, *state)."""
        return run_layers(self.networks["encoder"], self.arrays, "encoder", x)

    def mean(self, s) -> np.ndarray:
        """The actor's pre-squash mean (N, 3)."""
        return run_layers(self.networks["policy"], self.arrays, "policy", s).reshape(s.shape[0], 3)

    def goal_prob(self, s) -> np.ndarray:
        """H(s) (N,): the mean of the reward net's outputs, then a sigmoid; with
        ``reach_m`` d > 0, 0 where P(s) does not put the target in view within d metres."""
        logit = run_layers(self.networks["reward"], self.arrays, "reward", s)
        logit = logit.reshape(s.shape[0], -1).mean(axis=1)
        g = 1.0 / (1.0 + np.exp(-logit))
        if not self.reach:
            return g
        p = run_layers(self.networks["target"], self.arrays, "target", s)
        near = (np.hypot(p[:, 0], p[:, 1]) * self.target_scale < self.reach) & (p[:, 2] > 0.0)
        return np.where(near, g, 0.0)

    def to_action(self, u) -> np.ndarray:
        """Pre-squash u (..., 3) -> physical units: low + (tanh(u) + 1) / 2 (high - low),
        in the policy's dtype as the JAX side computes it."""
        t = self.dtype.type
        a = self.low + (np.tanh(u.astype(self.dtype)) + t(1.0)) * t(0.5) * (self.high - self.low)
        return a.astype(np.float64)

    def forward(self, x, sample: bool = False, rng: np.random.Generator | None = None):
        """Batched: x float32 (N, S, S, 3) -> (actions (N, 3), goal probabilities (N,))."""
        s = self.state(x)
        u = self.mean(s)
        if sample:
            std = np.exp(self.arrays["policy/log_std"])
            u = u + std * (rng if rng is not None else np.random.default_rng()).normal(size=u.shape)
        return self.to_action(u), self.goal_prob(s).astype(np.float64)

    def act(self, frame, rgb: bool = False, sample: bool = False, rng: np.random.Generator | None = None):
        """One camera frame -> (action (3,) (d_alpha_deg, d_v_cm, d_omega_deg), goal
        probability). Deterministic (the mean) unless ``sample``; pass ``rng`` (e.g.
        ``np.random.default_rng(seed)``) for reproducible samples."""
        a, g = self.forward(self.prepare(frame, rgb)[None], sample, rng)
        return a[0], float(g[0])
