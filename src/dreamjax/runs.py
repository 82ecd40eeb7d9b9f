"""Run folders, shared by ``train-model`` and ``learn``: JSON files, Orbax checkpoints,
their pruning, and the digest that names a checkpoint by content.

A run folder holds ``config.json`` (the recipe and every resolved field),
``metrics.json``, ``state.json`` (the last good checkpoint) and
``checkpoints/<prefix>_NNNN/{params,opt_state}``; every JSON file is written
atomically (``data.write_json``) and a checkpoint is named in state.json only once it
is complete, so an interrupted run resumes from its last good checkpoint.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil

import jax
import numpy as np

from dreamjax.errors import StageError


class RunError(StageError):
    """A run folder or checkpoint cannot be used (missing, damaged, another architecture)."""


def read_json(path: str):
    with open(path) as f:
        return json.load(f)


def recipe_of(folder: str) -> str | None:
    """The recipe a run folder's config.json records ('paper' where it records none: its
    fields are then the defaults), or None where ``folder`` holds no config.json."""
    path = os.path.join(folder, "config.json")
    if not os.path.exists(path):
        return None
    return read_json(path).get("config", {}).get("recipe") or "paper"


def tree_shapes(tree) -> dict:
    """Flat ``{'encoder/conv_0/kernel': shape}`` of a pytree of arrays."""
    flat = jax.tree_util.tree_flatten_with_path(tree)[0]
    return {"/".join(str(getattr(k, "key", k)) for k in path): tuple(int(d) for d in leaf.shape)
            for path, leaf in flat}


def _checkpointer():
    import orbax.checkpoint as ocp

    return ocp.StandardCheckpointer()


def checkpoint_path(run: str, step: int, prefix: str = "epoch") -> str:
    """The absolute path of the checkpoint ``checkpoints/<prefix>_NNNN`` of ``run``."""
    return os.path.abspath(os.path.join(run, "checkpoints", f"{prefix}_{step:04d}"))


def save_checkpoint(run: str, step: int, params, opt_state, prefix: str = "epoch") -> str:
    """Write ``checkpoints/<prefix>_NNNN/{params,opt_state}`` (Orbax, atomic per item).
    Learners store their actor as ``params`` and their whole state as ``opt_state``."""
    path = checkpoint_path(run, step, prefix)
    if os.path.exists(path):
        shutil.rmtree(path)
    ckpt = _checkpointer()
    for name, tree in (("params", params), ("opt_state", opt_state)):
        ckpt.save(os.path.join(path, name), tree)
        ckpt.wait_until_finished()
    return path


def _short(e: Exception) -> str:
    text = f"{type(e).__name__}: {e}"
    return text if len(text) < 300 else text[:300] + " ..."


def _innermost(e: Exception) -> str:
    """The first line of the deepest cause of ``e``: for a damaged Orbax checkpoint,
    TensorStore's own word on which array and file it could not read."""
    while (e.__cause__ or e.__context__) is not None:
        e = e.__cause__ or e.__context__
    line = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
    return line if len(line) < 400 else line[:400] + " ..."


def restore_checkpoint(path: str, params_like, opt_state_like=None):
    """Restore ``{"params"[, "opt_state"]}`` shaped like the given trees, with clear
    errors for a missing, corrupt or foreign checkpoint."""
    import orbax.checkpoint as ocp

    ppath = os.path.join(os.path.abspath(path), "params")
    if not os.path.isdir(ppath):
        raise RunError(f"checkpoint not found: {ppath}")
    ckpt = _checkpointer()
    try:
        tree = ckpt.metadata(ppath)
        tree = getattr(tree, "item_metadata", tree)
        tree = getattr(tree, "tree", tree)
        stored = tree_shapes(jax.tree_util.tree_map(lambda m: np.zeros(m.shape, np.int8), tree,
                                                     is_leaf=lambda m: hasattr(m, "shape")))
    except Exception as e:  # orbax raises many types for unreadable folders
        raise RunError(f"{path}: unreadable checkpoint ({_short(e)})") from None
    expected = tree_shapes(params_like)
    if stored != expected:
        missing = sorted(set(expected) - set(stored))
        extra = sorted(set(stored) - set(expected))
        wrong = sorted(k for k in set(expected) & set(stored) if expected[k] != stored[k])
        parts = []
        if missing:
            parts.append(f"missing {missing[:3]}")
        if extra:
            parts.append(f"unexpected {extra[:3]}")
        if wrong:
            parts.append("shape of " + ", ".join(f"{k} is {stored[k]}, expected {expected[k]}" for k in wrong[:3]))
        raise RunError(f"{path}: checkpoint is from another architecture: " + "; ".join(parts))
    out = {}
    items = [("params", params_like)] + ([("opt_state", opt_state_like)] if opt_state_like is not None else [])
    for name, like in items:
        abstract = jax.tree_util.tree_map(ocp.utils.to_shape_dtype_struct, like)
        try:
            out[name] = ckpt.restore(os.path.join(os.path.abspath(path), name), abstract)
        except Exception as e:
            raise RunError(f"{os.path.join(path, name)}: the checkpoint is damaged (truncated or overwritten "
                                f"files): {_innermost(e)}") from None
    for leaf in jax.tree_util.tree_leaves(out["params"]):
        if not np.isfinite(np.asarray(leaf)).all():
            raise RunError(f"{path}: checkpoint holds NaN or inf parameters")
    return out


def prune_checkpoints(run: str, keep: str, n: int = 2, prefix: str = "epoch"):
    """Keep the newest ``n`` checkpoints (the one in state.json among them)."""
    folder = os.path.join(run, "checkpoints")
    names = sorted(d for d in os.listdir(folder) if d.startswith(prefix + "_"))
    for d in names[:-n]:
        if d != keep:
            shutil.rmtree(os.path.join(folder, d), ignore_errors=True)


def checkpoint_digest(folder: str) -> str:
    """SHA-256 over every file of a checkpoint folder (relative names and bytes)."""
    h = hashlib.sha256()
    for root, dirs, files in os.walk(folder):
        dirs.sort()
        for name in sorted(files):
            path = os.path.join(root, name)
            h.update(os.path.relpath(path, folder).encode() + b"\0")
            with open(path, "rb") as f:
                for block in iter(lambda: f.read(1 << 20), b""):
                    h.update(block)
    return h.hexdigest()
