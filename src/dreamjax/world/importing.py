"""Import a real robot's recording into the recording schema (DESIGN.md).

Input: a video file or a folder of images (in natural name order), ``actions.csv`` with
columns ``d_alpha_deg,d_v_cm,d_omega_deg`` (one row per action, T rows), and
optionally ``poses.csv`` (``x_m,y_m,theta_rad``, T+1 rows) and ``goal.csv``
(``goal``: 0/1, T+1 rows). Frames are read with OpenCV, turned from BGR to RGB and
resized with area interpolation. Each import adds one episode.
"""

from __future__ import annotations

import csv
import os

import cv2
import numpy as np

from dreamjax import actions as A
from dreamjax import data

IMAGE_EXTENSIONS = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp")
POSE_COLUMNS = ("x_m", "y_m", "theta_rad")
GOAL_COLUMNS = ("goal",)
TRUE, FALSE = {"1", "true", "yes"}, {"0", "false", "no"}


def _to_rgb(frame_bgr: np.ndarray, size: int, where: str) -> np.ndarray:
    if frame_bgr is None or frame_bgr.size == 0:
        raise data.RecordingError(f"{where}: could not decode the image")
    if frame_bgr.ndim == 2:
        frame_bgr = cv2.cvtColor(frame_bgr, cv2.COLOR_GRAY2BGR)
    if frame_bgr.ndim != 3 or frame_bgr.shape[2] not in (3, 4):
        raise data.RecordingError(f"{where}: expected a colour image, got shape {frame_bgr.shape}")
    frame_bgr = frame_bgr[..., :3]
    if frame_bgr.dtype != np.uint8:
        raise data.RecordingError(f"{where}: expected 8-bit pixels, got {frame_bgr.dtype}")
    rgb = cv2.cvtColor(frame_bgr, cv2.COLOR_BGR2RGB)
    if rgb.shape[:2] != (size, size):
        rgb = cv2.resize(rgb, (size, size), interpolation=cv2.INTER_AREA)
    return rgb


def read_video(path: str, size: int) -> np.ndarray:
    """All frames of a video as uint8 (N, size, size, 3) RGB."""
    if not os.path.isfile(path):
        raise data.RecordingError(f"{path}: video file not found")
    cap = cv2.VideoCapture(path)
    try:
        if not cap.isOpened():
            raise data.RecordingError(f"{path}: OpenCV cannot open this video (unreadable or unsupported codec)")
        frames = []
        while True:
            ok, frame = cap.read()
            if not ok:
                break
            frames.append(_to_rgb(frame, size, f"{path} frame {len(frames)}"))
    finally:
        cap.release()
    if not frames:
        raise data.RecordingError(f"{path}: no frames could be read from this video")
    return np.stack(frames)


def read_frames(folder: str, size: int, notes: list | None = None) -> np.ndarray:
    """Images of a folder in natural name order (frame_2 before frame_10,
    ``data.natural_order``), as uint8 (N, size, size, 3) RGB. What was skipped (files
    that are not images) or converted (grey or 4-channel frames, mixed sizes) is
    appended to ``notes`` as one line each."""
    if not os.path.isdir(folder):
        raise data.RecordingError(f"{folder}: frames folder not found")
    entries = sorted(os.listdir(folder))
    names = data.natural_order(n for n in entries if n.lower().endswith(IMAGE_EXTENSIONS))
    if not names:
        raise data.RecordingError(f"{folder}: no image files ({', '.join(IMAGE_EXTENSIONS)}) found")
    frames, shapes = [], {}
    for n in names:
        path = os.path.join(folder, n)
        raw = cv2.imread(path, cv2.IMREAD_UNCHANGED)
        if raw is not None and raw.dtype == np.uint16:
            raw = (raw // 257).astype(np.uint8)
        if raw is not None and raw.size:
            kind = "grey" if raw.ndim == 2 else f"{raw.shape[2]}-channel"
            shapes.setdefault((raw.shape[1], raw.shape[0], kind), []).append(n)
        frames.append(_to_rgb(raw, size, path))
    if notes is not None:
        skipped = [n for n in entries if n not in names and os.path.isfile(os.path.join(folder, n))]
        if skipped:
            notes.append(f"{folder}: skipped {len(skipped)} file(s) that are not images: {', '.join(skipped[:5])}"
                         + (" ..." if len(skipped) > 5 else ""))
        if len(shapes) > 1 or any(k != "3-channel" or (w, h) != (size, size) for w, h, k in shapes):
            kinds = "; ".join(f"{len(v)} at {w}x{h} {k} (first {v[0]})" for (w, h, k), v in shapes.items())
            notes.append(f"{folder}: converted every frame to {size}x{size} RGB from {kinds}")
        notes.append(f"{folder}: {len(names)} frames in natural name order, {names[0]} to {names[-1]}")
    return np.stack(frames)


def read_csv(path: str, columns: tuple[str, ...]) -> np.ndarray:
    """The named columns of a CSV file as float64 (rows, len(columns))."""
    if not os.path.isfile(path):
        raise data.RecordingError(f"{path}: file not found")
    with open(path, newline="") as f:
        reader = csv.DictReader(f)
        header = [h.strip() for h in (reader.fieldnames or [])]
        missing = [c for c in columns if c not in header]
        if missing:
            raise data.RecordingError(f"{path}: missing column(s) {', '.join(missing)} (header: {','.join(header)})")
        rows = []
        for line, row in enumerate(reader, start=2):
            row = {k.strip(): v for k, v in row.items() if k is not None}
            values = []
            for c in columns:
                text = (row.get(c) or "").strip()
                if c == "goal" and text.lower() in TRUE | FALSE:
                    values.append(1.0 if text.lower() in TRUE else 0.0)
                    continue
                try:
                    values.append(float(text))
                except ValueError:
                    raise data.RecordingError(f"{path} line {line}: column {c} = {text!r} is not a number") from None
            rows.append(values)
    if not rows:
        raise data.RecordingError(f"{path}: no data rows")
    return np.asarray(rows, dtype=np.float64)


def import_recording(out: str, actions_csv: str, video: str | None = None, frames: str | None = None,
                     poses_csv: str | None = None, goal_csv: str | None = None, image_size: int = 64,
                     append: bool = False) -> dict:
    """Convert one real recording into an episode under ``out``; returns the manifest.

    With ``append`` the episode is added to an existing imported recording.
    """
    data.check_image_size(image_size, "--image-size")
    if (video is None) == (frames is None):
        raise ValueError("give exactly one of video= or frames=")
    source = video if video is not None else frames
    notes = []
    images = read_video(video, image_size) if video is not None else read_frames(frames, image_size, notes)
    acts = read_csv(actions_csv, A.NAMES)
    if len(images) != len(acts) + 1:
        raise data.RecordingError(
            f"{source} has {len(images)} frames but {actions_csv} has {len(acts)} actions; "
            f"a recording needs frames = actions + 1"
        )
    try:
        acts = A.check(acts, f"{actions_csv} (data row = index + 1)")
    except ValueError as e:
        raise data.RecordingError(str(e)) from None
    episode = {"images": images, "actions": acts}
    for path, cols, key in ((poses_csv, POSE_COLUMNS, "poses"), (goal_csv, GOAL_COLUMNS, "goal")):
        if path is None:
            continue
        values = read_csv(path, cols)
        if len(values) != len(images):
            raise data.RecordingError(f"{path} has {len(values)} rows but {source} has {len(images)} frames")
        if not np.isfinite(values).all():
            raise data.RecordingError(f"{path}: contains NaN or inf")
        episode[key] = values.astype(np.float32) if key == "poses" else values[:, 0] > 0.5
    episode.setdefault("goal", np.zeros(len(images), dtype=bool))

    manifest_path = os.path.join(out, data.MANIFEST)
    entry = {"frames": os.path.abspath(source), "actions": os.path.abspath(actions_csv),
             "poses": poses_csv and os.path.abspath(poses_csv), "goal": goal_csv and os.path.abspath(goal_csv),
             "notes": notes}
    if os.path.exists(manifest_path):
        if not append:
            raise data.RecordingError(f"{out} already holds a recording; pass --append to add an episode to it")
        manifest = data.read_manifest(out)
        if manifest.get("source") != "import" or manifest["image_size"] != [image_size, image_size]:
            raise data.RecordingError(
                f"{manifest_path}: cannot append: it is a {manifest.get('source')!r} recording of size "
                f"{manifest['image_size']}, this import is 'import' at {[image_size, image_size]}"
            )
    else:
        manifest = {
            "schema_version": data.SCHEMA_VERSION,
            "source": "import",
            "created_by": "dreamjax import-recording",
            "episodes": 0,
            "image_size": [image_size, image_size],
            "action_bounds": A.bounds(),
            "sources": [],
        }
    index = manifest["episodes"]
    data.write_episode(data.episode_path(out, index), episode)
    manifest["episodes"] = index + 1
    manifest["sources"].append(entry)
    manifest["has_poses"] = manifest.get("has_poses", True) and "poses" in episode
    manifest["has_goal_labels"] = manifest.get("has_goal_labels", True) and goal_csv is not None
    data.write_json(manifest_path, manifest)
    return manifest
