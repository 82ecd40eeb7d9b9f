"""``python -m dreamjax export``: a learned policy as plain numpy weights for the robot.

Writes ``policy.npz`` (float32 arrays under flat names: the encoder's mean path,
the actor, the goal detector, for a policy learned with ``reach`` the target head P
that must agree with it, and ``meta/fingerprint``) and ``policy.json`` (see
``dreamjax/robot/policy.py`` for the schema). Both writes are atomic; the JSON is
written last, so a reader never sees a JSON without its weights.
"""

from __future__ import annotations

import os

import jax
import numpy as np

from dreamjax import actions as A
from dreamjax import data, runs
from dreamjax.dream import rollout as R
from dreamjax.errors import StageError
from dreamjax.learn import run
from dreamjax.model.dreaming import TARGET_SCALE_M, ModelConfig, encoder_plan
from dreamjax.robot import policy as robot

EXPORTABLE = ("conv", "tsd", "linear", "standard_reward", "e2c")


def networks(cfg: ModelConfig, reach: float = 0.0) -> dict:
    """The layer lists the numpy side runs (names match the Flax parameter names); the
    target head's only with ``reach`` > 0."""
    if cfg.variant not in EXPORTABLE:
        raise StageError(f"model variant {cfg.variant!r} cannot be exported (its state needs more than the camera "
                         f"frame); exportable: {EXPORTABLE}")
    enc = [{"name": f"conv_{i}", "op": "conv", "stride": s, "act": "relu"}
           for i, (_, s, _) in enumerate(encoder_plan(cfg))]
    for layer in enc:
        if cfg.anti_alias and layer["stride"] == 2:
            layer["blur"] = True
    op = "dense" if cfg.vector_state else "conv"
    if cfg.variant != "standard_reward":
        enc.append({"name": "mu", "op": op, "stride": 1, "act": None})
    names = ("fc_0", "fc_1") if cfg.vector_state else ("conv_0", "conv_1")
    head = [{"name": names[0], "op": op, "stride": 1, "act": "relu"}, {"name": names[1], "op": op, "stride": 1,
                                                                        "act": None}]
    nets = {"encoder": enc, "policy": head, "reward": head}
    if reach:
        nets["target"] = [{"name": "fc", "op": "dense", "stride": 1, "act": None}]
    return nets


def flat_arrays(mparams, actor, reach: float = 0.0) -> dict:
    """``{"encoder/conv_0/kernel": float32 array, ...}`` of what the robot runs."""
    out = {}
    trees = {"encoder": {k: v for k, v in mparams["encoder"].items() if k != "log_var"},
             "policy": actor["net"], "reward": mparams["reward"]}
    if reach:
        trees["target"] = mparams["target_head"]
    for prefix, tree in trees.items():
        for path, leaf in jax.tree_util.tree_flatten_with_path(tree)[0]:
            out["/".join([prefix] + [str(getattr(k, "key", k)) for k in path])] = np.asarray(leaf, np.float32)
    out["policy/log_std"] = np.asarray(actor["log_std"], np.float32)
    return out


def export(policy_run: str, out: str, model_run: str | None = None) -> dict:
    """Export the actor of ``policy_run`` with its dreaming model's encoder and goal
    detector to ``out`` (.npz) and the .json beside it; returns the JSON dict."""
    if not out.endswith(".npz"):
        raise ValueError(f"--out must end in .npz, got {out!r}")
    learned_in = run.model_path(policy_run, model_run)  # refuses a model other than the one it was learned in
    cfg, model, mparams, _, actor = run.load_policy_at(policy_run, learned_in)
    if actor is None:
        raise StageError(f"{policy_run}: the {cfg.algo!r} policy has no network to export")
    mcfg = model.cfg
    nets = networks(mcfg, cfg.stop_reach)
    arrays = flat_arrays(mparams, actor, cfg.stop_reach)
    shapes = {k: list(v.shape) for k, v in sorted(arrays.items())}
    fp = robot.fingerprint(nets, shapes)
    model_state = runs.read_json(os.path.join(learned_in, "state.json"))
    policy_state = runs.read_json(os.path.join(policy_run, "state.json"))
    meta = {
        "format": robot.FORMAT, "schema_version": robot.SCHEMA_VERSION,
        "input": {"size": mcfg.image_size, "channels": "RGB", "dtype": "uint8", "scale": "1/255",
                  "resize": "cv2.resize to size x size, INTER_AREA (as import-recording)",
                  "camera_default": "BGR (OpenCV); act(frame, rgb=True) for RGB frames"},
        "state_shape": list(mcfg.state_shape()), "networks": nets, "arrays": shapes, "fingerprint": fp,
        "actions": {**A.bounds(), "units": ["deg", "cm", "deg"],
                    "squash": "low + (tanh(u) + 1) / 2 * (high - low); deterministic u = policy mean"},
        "goal_threshold": R.GOAL_THRESHOLD, "task": cfg.task, "algo": cfg.algo,
        "reach_m": cfg.stop_reach, "target_scale_m": TARGET_SCALE_M,
        "source": {"model": os.path.abspath(learned_in), "model_checkpoint": model_state.get("checkpoint"),
                   "policy": os.path.abspath(policy_run), "policy_checkpoint": policy_state.get("checkpoint"),
                   "model_config": runs.read_json(os.path.join(learned_in, "config.json"))["config"],
                   "learn_config": runs.read_json(os.path.join(policy_run, "config.json"))["config"]},
    }
    stored = {**arrays, "meta/fingerprint": np.frombuffer(fp.encode(), np.uint8)}
    data.atomic_write(out, lambda f: np.savez(f, **stored))
    data.write_json(robot.json_path(out), meta)
    return meta
