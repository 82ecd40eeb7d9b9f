"""``show``: a recording as frame strips plus a top-down map of its trajectories."""

from __future__ import annotations

import numpy as np

from dreamjax import data, draw


MAP_TRAJECTORIES = 12


def show_recording(root: str, out: str, episodes: int = 4, frames: int = 10, seed: int = 0) -> np.ndarray:
    """Draw ``episodes`` episodes (picked with ``seed``; half of them goal-reaching) as
    strips of ``frames`` evenly spaced frames, and a top-down map: the trajectories
    of those and a few more episodes, every target position and every goal frame.
    Writes ``out`` and returns the BGR picture."""
    rec = data.load(root)
    names = rec.manifest.get("target_names")
    rng = np.random.default_rng(seed)
    with_goal = [e for e in rec.episodes if rec.goal[rec.frame_episode == e].any()]
    without = [e for e in rec.episodes if e not in set(with_goal)]
    picked = list(rng.permutation(with_goal))[: (episodes + 1) // 2]
    picked += list(rng.permutation(without))[: episodes - len(picked)]
    picked += [e for e in rng.permutation(with_goal) if e not in picked][: episodes - len(picked)]
    rows = []
    for e in sorted(int(e) for e in picked):
        idx = np.flatnonzero(rec.frame_episode == e)
        take = idx[np.unique(np.linspace(0, len(idx) - 1, frames).round().astype(int))]
        tid = int(rec.target_id[idx[0]])
        what = f"episode {e}" + (f", target {names[tid]}" if names and tid >= 0 else "")
        strip = draw.frame_strip(rec.images[take], labels=[f"t={t - idx[0]}" for t in take],
                                 highlight=rec.goal[take])
        rows.append(draw.title(strip, what + " (green: goal frames)", draw.PALETTE[e % len(draw.PALETTE)]))
    picture = draw.stack(rows)
    if rec.poses is not None:
        world = rec.manifest.get("world")
        if world:
            canvas = draw.MapCanvas(hi=world["room_m"])
            canvas.furniture(world["furniture"])
        else:
            canvas = draw.MapCanvas.around(rec.poses[:, :2])
        radii = world.get("target_radii_m") if world else None
        on_map = picked + [e for e in rng.permutation(rec.episodes) if e not in picked]
        on_map = set(int(e) for e in on_map[:MAP_TRAJECTORIES])
        for e in rec.episodes:
            idx = np.flatnonzero(rec.frame_episode == e)
            xy, tid = rec.target_xy[idx[0]], int(rec.target_id[idx[0]])
            color = draw.PALETTE[int(e) % len(draw.PALETTE)] if int(e) in on_map else (200, 200, 200)
            if np.isfinite(xy).all():
                label = names[tid] if names and tid >= 0 and int(e) in picked else ""
                radius = radii[tid] if radii and tid >= 0 and int(e) in on_map else 0.04
                canvas.target(xy, color, label, radius_m=radius)
        for e in sorted(on_map):
            idx = np.flatnonzero(rec.frame_episode == e)
            canvas.trajectory(rec.poses[idx], draw.PALETTE[e % len(draw.PALETTE)], radius_m=0.06)
        canvas.goal_points(rec.poses[rec.goal])
        frac = float(rec.goal.mean())
        world_map = draw.title(canvas.img, f"{len(rec.episodes)} episodes, {len(rec.goal)} frames, "
                                           f"goal frames {100 * frac:.1f}% (green); {len(on_map)} tracks")
        picture = draw.side_by_side(picture, world_map)
    draw.save(out, picture)
    return picture
