"""Run folders, shared by ``train-model`` and ``learn``: JSON files, Orbax checkpoints,
their pruning, and the digest that names a checkpoint by content.

A run folder holds ``config.json`` (the recipe and every resolved field),
``metrics.json``, ``state.json`` (the last good checkpoint) and
``checkpoints/<prefix>_NNNN/{params,opt_state}``; every JSON file is written
atomically (``data.write_json``) and a checkpoint is named in state.json only once it
is complete, so an interrupted run resumes from its last good checkpoint. The same
metrics also stream to ``metrics.jsonl`` (one JSON object per epoch or update, for
``tail -f`` and plotting tools) and, where ``tensorboardX`` is installed, to
TensorBoard event files in ``tensorboard/`` (:class:`MetricLog`).
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import time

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


METRIC_LINES = "metrics.jsonl"
TENSORBOARD = "tensorboard"


class MetricLog:
    """A run's metric stream: ``metrics.jsonl`` and, with tensorboardX, an event file.

    ``MetricLog(run, history, step_key)`` starts it where a (resumed) run stands: the
    lines are rewritten to ``history`` (entries past a resumed run's checkpoint are
    dropped; TensorBoard drops them on reading the ``SessionLog.START`` written at the
    first new step, as ``SummaryWriter(purge_step=...)`` does); :meth:`append` adds
    entries, each a flat or nested dict of numbers with its step under ``step_key``;
    nested names become tags like ``train/loss``. Events are written and flushed as
    they come (tensorboardX's ``EventsWriter``, not its writer thread, which may still
    hold them when a run is interrupted), one file per start."""

    def __init__(self, run: str, history: list, step_key: str):
        self.path, self.step_key = os.path.join(run, METRIC_LINES), step_key
        tmp = self.path + ".tmp"
        with open(tmp, "w") as f:
            f.writelines(json.dumps(e) + "\n" for e in history)
        os.replace(tmp, self.path)
        try:
            from tensorboardX.event_file_writer import EventsWriter
            from tensorboardX.proto.event_pb2 import Event, SessionLog
        except ImportError:
            self.events = None
            return
        self.Event = Event
        os.makedirs(os.path.join(run, TENSORBOARD), exist_ok=True)
        # a suffix of its own: a run started again within the same second would share the file name
        self.events = EventsWriter(os.path.join(run, TENSORBOARD, "events"), f".{time.time_ns()}")
        if history:
            self.events.write_event(Event(step=history[-1][step_key] + 1, wall_time=time.time(),
                                          session_log=SessionLog(status=SessionLog.START)))
            self.events.flush()

    def append(self, entries: list) -> None:
        with open(self.path, "a") as f:
            f.writelines(json.dumps(e) + "\n" for e in entries)
        if self.events is None:
            return
        from tensorboardX.summary import scalar

        for e in entries:
            for tag, value in _scalars(e):
                if tag != self.step_key:
                    self.events.write_event(self.Event(step=e[self.step_key], wall_time=time.time(),
                                                       summary=scalar(tag, value)))
        self.events.flush()

    def close(self) -> None:
        if self.events is not None:
            self.events.close()


def _scalars(entry: dict, prefix: str = ""):
    """``(tag, number)`` of every number in a nested dict (booleans left out)."""
    for k, v in entry.items():
        if isinstance(v, dict):
            yield from _scalars(v, f"{prefix}{k}/")
        elif isinstance(v, (int, float)) and not isinstance(v, bool):
            yield f"{prefix}{k}", v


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
