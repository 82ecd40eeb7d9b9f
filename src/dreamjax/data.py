"""Recordings on disk: schema, validation, atomic writes, loading and batching.

A recording is a folder with ``manifest.json`` and ``episode_00000.npz``, ... Each
episode holds (DESIGN.md, "Recordings on disk"):

    images     uint8   (T+1, H, W, 3) RGB
    actions    float32 (T, 3)   d_alpha deg, d_v cm, d_omega deg (paper Section 6.1)
    goal       bool    (T+1,)   goal flag of each frame
    poses      float32 (T+1, 3) x m, y m, theta rad        (optional)
    target_xy  float32 (2,)     target position, m          (optional)
    target_id  int32   ()       index into manifest target_names (optional)
    segmentation uint8 (T+1, H, W) class per pixel, manifest segmentation_classes (optional)

The dreaming model trains on pairs ``(I_t, a_t, I_t+1, goal_t+1)`` (paper Section 4).
Every error names the file and the field at fault.
"""

from __future__ import annotations

import dataclasses
import json
import os
import re
import tempfile
import zipfile
import zlib
from typing import NamedTuple

import numpy as np

from dreamjax import actions as A

SCHEMA_VERSION = 1
MANIFEST = "manifest.json"
REQUIRED_MANIFEST_KEYS = ("schema_version", "image_size", "action_bounds", "episodes")


class RecordingError(ValueError):
    """A recording on disk is missing, malformed or inconsistent."""


def episode_path(root: str, index: int) -> str:
    return os.path.join(root, f"episode_{index:05d}.npz")


# Every way reading an npz can fail: not a zip, a damaged member (zlib), a truncated file.
NPZ_ERRORS = (zipfile.BadZipFile, zlib.error, ValueError, OSError, EOFError)


def natural_order(names) -> list:
    """File names in natural order: digit runs compare as numbers, so frame_2 comes before
    frame_10 (plain sorting puts frame_10 first)."""
    def key(name: str):
        return [(0, int(t), "") if t.isdigit() else (1, 0, t.lower()) for t in re.split(r"(\d+)", name) if t]

    return sorted(names, key=key)


def check_image_size(size, what: str = "image_size") -> int:
    """A frame side the model can halve down to its state grid: a power of two, 16-1024."""
    if isinstance(size, bool) or not isinstance(size, (int, np.integer)) or not 16 <= size <= 1024 \
            or size & (size - 1):
        raise ValueError(f"{what} must be a power of two from 16 to 1024 (32, 64, 128, ...), got {size}")
    return int(size)


# -- atomic writes ------------------------------------------------------------------
def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def atomic_write(path: str, write) -> None:
    """Call ``write(file)`` on a temp file beside ``path``, then rename it into place,
    with the mode an ordinary new file gets (0666 less the umask; a temp file's own
    mode is 0600)."""
    folder = os.path.dirname(os.path.abspath(path))
    os.makedirs(folder, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=folder, prefix="." + os.path.basename(path), suffix=".tmp")
    try:
        os.fchmod(fd, 0o666 & ~_umask())
        with os.fdopen(fd, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def write_json(path: str, obj) -> None:
    atomic_write(path, lambda f: f.write((json.dumps(obj, indent=2) + "\n").encode()))


def write_episode(path: str, episode: dict) -> None:
    """Write one episode's arrays atomically (compressed npz)."""
    atomic_write(path, lambda f: np.savez_compressed(f, **episode))


# -- validation ---------------------------------------------------------------------
def read_manifest(root: str) -> dict:
    """Read and check ``root/manifest.json``."""
    path = os.path.join(root, MANIFEST)
    if not os.path.isdir(root):
        raise RecordingError(f"recording folder not found: {root}")
    if not os.path.isfile(path):
        raise RecordingError(f"{path}: manifest missing (is {root} a dreamjax recording?)")
    try:
        with open(path) as f:
            manifest = json.load(f)
    except (OSError, json.JSONDecodeError) as e:
        raise RecordingError(f"{path}: unreadable manifest: {e}") from None
    if not isinstance(manifest, dict):
        raise RecordingError(f"{path}: manifest must be a JSON object")
    for key in REQUIRED_MANIFEST_KEYS:
        if key not in manifest:
            raise RecordingError(f"{path}: manifest field '{key}' missing")
    if manifest["schema_version"] != SCHEMA_VERSION:
        raise RecordingError(
            f"{path}: schema_version {manifest['schema_version']!r} is not supported (expected {SCHEMA_VERSION})"
        )
    size = manifest["image_size"]
    if not (isinstance(size, list) and len(size) == 2 and all(isinstance(v, int) and v > 0 for v in size)):
        raise RecordingError(f"{path}: field 'image_size' must be [height, width], got {size!r}")
    if not (isinstance(manifest["episodes"], int) and manifest["episodes"] >= 0):
        raise RecordingError(f"{path}: field 'episodes' must be a count, got {manifest['episodes']!r}")
    if manifest.get("complete") is False:
        raise RecordingError(
            f"{path}: the recording is incomplete (an interrupted collection); rerun the same command to finish it"
        )
    return manifest


def _field(path, data, name, dtype, shape, required=True):
    """Fetch ``name`` from an open npz and check its dtype and shape (None = any size)."""
    if name not in data.files:
        if required:
            raise RecordingError(f"{path}: field '{name}' missing")
        return None
    try:
        arr = data[name]
    except NPZ_ERRORS as e:
        raise RecordingError(f"{path}: field '{name}' unreadable (truncated or corrupt file?): {e}") from None
    if arr.dtype != np.dtype(dtype):
        raise RecordingError(f"{path}: field '{name}' has dtype {arr.dtype}, expected {np.dtype(dtype)}")
    if arr.ndim != len(shape) or any(s is not None and a != s for a, s in zip(arr.shape, shape)):
        want = "(" + ", ".join("*" if s is None else str(s) for s in shape) + ")"
        raise RecordingError(f"{path}: field '{name}' has shape {arr.shape}, expected {want}")
    return arr


def validate_episode(path: str, image_size, n_targets: int | None = None, n_classes: int | None = None) -> dict:
    """Load one episode file and check every field; returns its arrays.

    ``image_size`` is (H, W). Raises RecordingError naming ``path`` and the field.
    """
    h, w = image_size
    if not os.path.isfile(path):
        raise RecordingError(f"{path}: episode file missing")
    try:
        data = np.load(path, allow_pickle=False)
    except NPZ_ERRORS as e:
        raise RecordingError(f"{path}: not a readable npz file (truncated or corrupt?): {e}") from None
    with data:
        images = _field(path, data, "images", np.uint8, (None, h, w, 3))
        t1 = images.shape[0]
        if t1 < 2:
            raise RecordingError(f"{path}: field 'images' has {t1} frame(s); an episode needs at least 2")
        actions = _field(path, data, "actions", np.float32, (t1 - 1, 3))
        goal = _field(path, data, "goal", np.bool_, (t1,))
        poses = _field(path, data, "poses", np.float32, (t1, 3), required=False)
        target_xy = _field(path, data, "target_xy", np.float32, (2,), required=False)
        segmentation = _field(path, data, "segmentation", np.uint8, (t1, h, w), required=False)
        if segmentation is not None and n_classes is not None and segmentation.max(initial=0) >= n_classes:
            raise RecordingError(f"{path}: field 'segmentation' has class {segmentation.max()}, "
                                 f"but the manifest names {n_classes} classes")
        target_id = None
        if "target_id" in data.files:
            target_id = data["target_id"]
            if target_id.shape != () or not np.issubdtype(target_id.dtype, np.integer):
                raise RecordingError(f"{path}: field 'target_id' must be an integer scalar, got "
                                     f"{target_id.dtype} {target_id.shape}")
            if n_targets is not None and not 0 <= int(target_id) < n_targets:
                raise RecordingError(f"{path}: field 'target_id' = {int(target_id)} is not in [0, {n_targets})")
    try:
        A.check(actions, f"{path}: field 'actions'")
    except ValueError as e:
        raise RecordingError(str(e)) from None
    for name, arr in (("poses", poses), ("target_xy", target_xy)):
        if arr is not None and not np.isfinite(arr).all():
            raise RecordingError(f"{path}: field '{name}' contains NaN or inf")
    out = {"images": images, "actions": actions, "goal": goal}
    if poses is not None:
        out["poses"] = poses
    if target_xy is not None:
        out["target_xy"] = target_xy
    if target_id is not None:
        out["target_id"] = np.int32(target_id)
    if segmentation is not None:
        out["segmentation"] = segmentation
    return out


# -- merging ------------------------------------------------------------------------
MERGE_AGREE = ("source", "image_size", "segmentation_classes")  # manifest fields parts share


def _episode_checks(manifest: dict) -> tuple:
    """(image size, number of targets or None, number of classes or None): what
    :func:`validate_episode` checks each episode of a recording with this manifest against."""
    return (tuple(manifest["image_size"]),
            len(manifest["target_names"]) if "target_names" in manifest else None,
            len(manifest["segmentation_classes"]) if "segmentation_classes" in manifest else None)


def merged_targets(roots, manifests) -> tuple:
    """The merged recording's ``target_names``, every part's names in order of first
    appearance (None where no part names its targets), and for each part the array
    mapping its target ids to the merged ones (None where they stay)."""
    named = ["target_names" in m for m in manifests]
    if not any(named):
        return None, [None] * len(roots)
    if not all(named):
        root = roots[named.index(False)]
        raise RecordingError(f"{root}: no target_names while {roots[named.index(True)]} has them; "
                             "the parts of a merged recording must all name their targets or none")
    names = list(dict.fromkeys(n for m in manifests for n in m["target_names"]))
    maps = [np.array([names.index(n) for n in m["target_names"]], np.int32) for m in manifests]
    return names, [None if np.array_equal(mp, np.arange(len(mp))) else mp for mp in maps]


def merge(out: str, roots) -> dict:
    """Write a new recording ``out`` holding every episode of ``roots`` in order (e.g. a
    first, random round and a second one driven by a policy, or recordings of different
    targets: the model trains on one folder). The parts must agree on ``MERGE_AGREE``
    and on the pipe (settings ``obstacle``); their targets are joined
    (:func:`merged_targets`), each episode's ``target_id`` renumbered where its part's
    names moved. The manifest is the first part's with the joined ``target_names``,
    ``episodes`` and ``parts`` (each root, its episode count and settings). Every episode
    is validated before anything is written; the folder appears only when complete
    (written beside it under ``.partial`` first). Returns the manifest."""
    roots = list(roots)
    if len(roots) < 2:
        raise ValueError(f"merge needs two or more recordings, got {len(roots)}")
    if os.path.exists(out):
        raise RecordingError(f"{out} exists; merge writes a new recording (choose another --out)")
    manifests = [read_manifest(r) for r in roots]
    first = manifests[0]

    def shared(m: dict) -> dict:
        return {**{k: m.get(k) for k in MERGE_AGREE}, "obstacle": bool(m.get("settings", {}).get("obstacle"))}

    for root, m in zip(roots[1:], manifests[1:]):
        for key, value in shared(m).items():
            if value != shared(first)[key]:
                raise RecordingError(f"{root}: {key} {value!r} differs from {roots[0]}'s {shared(first)[key]!r}; "
                                     "the parts of a merged recording must agree")
    names, maps = merged_targets(roots, manifests)
    sources = [(episode_path(r, i), _episode_checks(m), mp)
               for r, m, mp in zip(roots, manifests, maps) for i in range(m["episodes"])]
    for path, checks, _ in sources:
        validate_episode(path, *checks)
    partial = out.rstrip(os.sep) + ".partial"
    if os.path.isdir(partial):  # an interrupted merge's own leftovers
        for name in os.listdir(partial):
            os.remove(os.path.join(partial, name))
    os.makedirs(partial, exist_ok=True)
    for i, (path, checks, mp) in enumerate(sources):
        if mp is None:
            with open(path, "rb") as f:
                blob = f.read()
            atomic_write(episode_path(partial, i), lambda f: f.write(blob))
        else:
            episode = validate_episode(path, *checks)
            if "target_id" in episode:
                episode["target_id"] = mp[episode["target_id"]]
            write_episode(episode_path(partial, i), episode)
    manifest = {k: v for k, v in first.items() if k != "stats"}
    if names is not None:
        manifest["target_names"] = names
    manifest.update(created_by="dreamjax merge", episodes=len(sources),
                    parts=[{"root": os.path.abspath(r), "episodes": m["episodes"], "settings": m.get("settings")}
                           for r, m in zip(roots, manifests)])
    write_json(os.path.join(partial, MANIFEST), manifest)
    os.rename(partial, out)
    return manifest


# -- loading ------------------------------------------------------------------------
@dataclasses.dataclass
class Recording:
    """A validated recording (or a split of one) held in memory.

    images: uint8 (N, H, W, 3), every frame of every episode, episode after episode;
    actions: float32 (P, 3), one per pair; pair_frame: int64 (P,), index of I_t in
    ``images`` for each pair (I_t+1 is the next frame); goal: bool (N,);
    frame_episode: int64 (N,), the episode each frame belongs to; poses: float32
    (N, 3) or None; target_id: int32 (N,) (-1 where unknown); episodes: the episode
    indices held; manifest: the recording's manifest.
    """

    root: str
    manifest: dict
    episodes: np.ndarray
    images: np.ndarray
    actions: np.ndarray
    pair_frame: np.ndarray
    goal: np.ndarray
    frame_episode: np.ndarray
    poses: np.ndarray | None
    target_id: np.ndarray
    target_xy: np.ndarray  # float32 (N, 2), NaN where unknown
    segmentation: np.ndarray | None = None  # uint8 (N, H, W) class maps, if recorded

    @property
    def num_pairs(self) -> int:
        return int(self.actions.shape[0])

    @property
    def image_size(self) -> tuple[int, int]:
        return tuple(self.images.shape[1:3])

    @property
    def has_target_positions(self) -> bool:
        """Every frame's pose and target position is known (what P's labels need)."""
        return self.poses is not None and bool(np.isfinite(self.target_xy).all())

    def subset(self, episodes) -> "Recording":
        """The recording restricted to the given episode indices."""
        episodes = np.asarray(sorted(int(e) for e in episodes), dtype=np.int64)
        keep = np.isin(self.frame_episode, episodes)
        new_index = np.cumsum(keep) - 1
        pair_keep = keep[self.pair_frame]
        return Recording(
            root=self.root,
            manifest=self.manifest,
            episodes=episodes,
            images=self.images[keep],
            actions=self.actions[pair_keep],
            pair_frame=new_index[self.pair_frame[pair_keep]],
            goal=self.goal[keep],
            frame_episode=self.frame_episode[keep],
            poses=None if self.poses is None else self.poses[keep],
            target_id=self.target_id[keep],
            target_xy=self.target_xy[keep],
            segmentation=None if self.segmentation is None else self.segmentation[keep],
        )

    def split(self, val_fraction: float = 0.1, seed: int = 0) -> tuple["Recording", "Recording"]:
        """Split by episode into (train, validation); at least one episode each when
        there are two or more episodes."""
        if not 0.0 <= val_fraction < 1.0:
            raise ValueError(f"val_fraction must be in [0, 1), got {val_fraction}")
        order = np.random.default_rng(seed).permutation(self.episodes)
        n_val = int(round(val_fraction * len(order)))
        if val_fraction > 0 and len(order) >= 2:
            n_val = min(max(n_val, 1), len(order) - 1)
        return self.subset(order[n_val:]), self.subset(order[:n_val])

    def window_pairs(self, k: int = 1) -> np.ndarray:
        """Indices of the pairs that start a window of ``k`` consecutive pairs of one episode."""
        if k < 1:
            raise ValueError(f"window length must be >= 1, got {k}")
        p = np.arange(self.num_pairs - k + 1)
        return p[self.pair_frame[p + k - 1] == self.pair_frame[p] + k - 1]

    def batch_indices(self, batch_size: int, seed: int | None = 0, drop_last: bool = False, k: int = 1):
        """Yield the pair indices (B,) of each batch of :meth:`batches`."""
        if batch_size < 1:
            raise ValueError(f"batch_size must be >= 1, got {batch_size}")
        idx = self.window_pairs(k)
        n = len(idx)
        order = idx if seed is None else idx[np.random.default_rng(seed).permutation(n)]
        stop = n - n % batch_size if drop_last else n
        for start in range(0, stop, batch_size):
            yield order[start : start + batch_size]

    def batches(self, batch_size: int, seed: int | None = 0, drop_last: bool = False, k: int = 1):
        """Yield a :class:`Batch` of numpy arrays at a time over all pairs once (with
        ``k`` > 1, over the pairs that start a k-step window, see :meth:`pairs`).
        Shuffled with ``seed``; in order when ``seed`` is None.
        """
        for idx in self.batch_indices(batch_size, seed, drop_last, k):
            yield self.pairs(idx, k)

    def target_batches(self, batch_size: int, seed: int = 0, drop_last: bool = False, k: int = 1):
        """Yield ``(target_id, batch)`` where every batch comes from one target (for
        target-specific decoders); batch order shuffled with ``seed``."""
        rng = np.random.default_rng(seed)
        starts = self.window_pairs(k)
        tid = self.target_id[self.pair_frame[starts]]
        chunks = []
        for t in np.unique(tid):
            idx = starts[rng.permutation(np.flatnonzero(tid == t))]
            stop = len(idx) - len(idx) % batch_size if drop_last else len(idx)
            chunks += [(int(t), idx[s : s + batch_size]) for s in range(0, stop, batch_size)]
        for j in rng.permutation(len(chunks)):
            yield chunks[j][0], self.pairs(chunks[j][1], k)

    def grouped_batches(self, per_group: int, seed: int = 0, k: int = 1):
        """Yield ``(targets, batch)`` for training target-specific decoders: every batch
        holds ``per_group`` pairs of each target present, grouped in the order of
        ``targets`` (int32 (G,)); G * per_group pairs. Targets with fewer pairs are
        cycled. One pass is num_pairs // (G * per_group) batches."""
        rng = np.random.default_rng(seed)
        starts = self.window_pairs(k)
        tid = self.target_id[self.pair_frame[starts]]
        targets = np.unique(tid[tid >= 0]).astype(np.int32)
        if len(targets) == 0:
            raise RecordingError(f"{self.root}: no target ids to group by")
        pools = [starts[rng.permutation(np.flatnonzero(tid == t))] for t in targets]
        for step in range(len(starts) // (per_group * len(targets))):
            span = np.arange(step * per_group, (step + 1) * per_group)
            yield targets, self.pairs(np.concatenate([np.take(p, span, mode="wrap") for p in pools]), k)

    def pairs(self, idx, k: int = 1) -> "Batch":
        """The :class:`Batch` of the pairs at indices ``idx``; with ``k`` > 1 (each index
        must start a k-step window) it also holds the rest of each window."""
        f = self.pair_frame[idx]
        first = dict(image=self.images[f], action=self.actions[idx], next_image=self.images[f + 1],
                     next_goal=self.goal[f + 1])
        if k == 1:
            return Batch(**first)
        j = np.arange(1, k)
        return Batch(**first, more_actions=self.actions[np.asarray(idx)[:, None] + j],
                     more_images=self.images[f[:, None] + 1 + j], more_goals=self.goal[f[:, None] + 1 + j])


class Batch(NamedTuple):
    """A batch of k-step windows from :meth:`Recording.pairs` (k = 1: pairs).

    image I_t, next_image I_t+1: uint8 (B, H, W, C); action a_t: float32 (B, 3);
    next_goal goal_t+1: bool (B,); with k > 1 the rest of the window, else None:
    more_actions a_t+1..t+k-1 (B, k-1, 3), more_images I_t+2..t+k (B, k-1, H, W, C),
    more_goals goal_t+2..t+k (B, k-1)."""

    image: np.ndarray
    action: np.ndarray
    next_image: np.ndarray
    next_goal: np.ndarray
    more_actions: np.ndarray | None = None
    more_images: np.ndarray | None = None
    more_goals: np.ndarray | None = None

    def fields_of(self, names) -> dict:
        """``{name: array}`` for those of ``names`` this batch holds (not None)."""
        return {n: getattr(self, n) for n in names if getattr(self, n) is not None}


IMAGE_FIELDS = ("image", "next_image", "more_images")  # the image fields of a Batch
ACTION_FIELDS = ("action", "more_actions")  # its action fields


def load(root: str) -> Recording:
    """Validate the recording at ``root`` (manifest and every episode) and load it."""
    manifest = read_manifest(root)
    if manifest["episodes"] < 1:
        raise RecordingError(f"{os.path.join(root, MANIFEST)}: the recording has no episodes")
    parts = [validate_episode(episode_path(root, i), *_episode_checks(manifest)) for i in range(manifest["episodes"])]
    lengths = np.array([len(ep["images"]) for ep in parts])
    starts = np.concatenate([[0], np.cumsum(lengths)[:-1]])
    has_poses = all("poses" in ep for ep in parts)
    has_seg = all("segmentation" in ep for ep in parts)
    return Recording(
        root=root,
        manifest=manifest,
        episodes=np.arange(len(parts)),
        images=np.concatenate([ep["images"] for ep in parts]),
        actions=np.concatenate([ep["actions"] for ep in parts]),
        pair_frame=np.concatenate([s + np.arange(n - 1) for s, n in zip(starts, lengths)]).astype(np.int64),
        goal=np.concatenate([ep["goal"] for ep in parts]),
        frame_episode=np.repeat(np.arange(len(parts)), lengths),
        poses=np.concatenate([ep["poses"] for ep in parts]) if has_poses else None,
        target_id=np.repeat([int(ep.get("target_id", -1)) for ep in parts], lengths).astype(np.int32),
        target_xy=np.repeat([ep.get("target_xy", np.full(2, np.nan, np.float32)) for ep in parts], lengths,
                            axis=0).astype(np.float32),
        segmentation=np.concatenate([ep["segmentation"] for ep in parts]) if has_seg else None,
    )
