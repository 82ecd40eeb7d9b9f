"""Dream pictures: random dreams (paper Fig. 3), real vs dreamed (Fig. 4) and, for
target-specific decoders, one state through every target's decoder (Fig. 7)."""

from __future__ import annotations

import jax
import numpy as np

from dreamjax.rng import make_key
from dreamjax import data, draw
from dreamjax.dream import rollout
from dreamjax.errors import StageError
from dreamjax.evaluate import offline
from dreamjax.world.collect import random_actions


def _to_uint8(x) -> np.ndarray:
    return (np.clip(np.asarray(x), 0.0, 1.0) * 255).round().astype(np.uint8)


NEAR_START_M = 1.5  # office5k_fvs: a target this close at the start covers a median 290 of 4,096 pixels, at 2-3 m 54


def pick_episode(rec: data.Recording, steps: int, rng: np.random.Generator, episode: int | None = None) -> int | None:
    """The real episode drawn above its dream: ``episode`` if given, else a random one
    of more than ``steps`` frames, preferring those whose first frame could start an
    offline trial (target in view, :func:`offline.start_frames`) with the target's
    centre within ``NEAR_START_M``, then any that could start a trial, so that the
    strip shows whether the dream moves a target large enough to see as the actions
    do. None if no episode is long enough."""
    eps, first, counts = np.unique(rec.frame_episode, return_index=True, return_counts=True)
    length = dict(zip(eps.tolist(), counts.tolist()))
    if episode is not None:
        if episode not in length:
            raise ValueError(f"{rec.root}: no episode {episode} (it holds {len(length)} episodes, "
                             f"{min(length, default=0)}-{max(length, default=0)})")
        if length[episode] <= steps:
            raise ValueError(f"{rec.root}: episode {episode} has {length[episode]} frames; "
                             f"{steps} steps need {steps + 1}")
        return episode
    long = counts > steps
    tiers = [long]
    try:
        start = long & np.isin(first, offline.start_frames(rec))
        near = offline.target_distance(rec, first) < NEAR_START_M
        tiers = [start & near, start, long]
    except StageError:  # no poses, targets or target sizes: any long episode will do
        pass
    chosen = next((eps[t] for t in tiers if t.any()), eps[:0])
    return int(rng.choice(chosen)) if len(chosen) else None


def dream_picture(model, params, rec: data.Recording, steps: int = 10, rows: int = 3, seed: int = 0,
                  episode: int | None = None) -> np.ndarray:
    """The BGR picture of (a) ``rows`` dreams from N(0, 1) under random actions, (b) a
    real trajectory above its dream from the same start image and actions (episode
    from :func:`pick_episode`), and (c) for tsd, one real frame decoded by every
    target's decoder."""
    if model.decoder is None:
        raise ValueError(f"model variant {model.cfg.variant!r} has no decoder: there is nothing to draw")
    rng = np.random.default_rng(seed)
    key = make_key(seed)
    tsd = model.cfg.variant == "tsd"
    names = rec.manifest.get("target_names") or []
    decode = jax.jit(lambda p, s, t: model.decode(p, s, t))
    dream = jax.jit(lambda p, s0, a: rollout.open_loop(model, p, s0, a))
    sections = []

    acts = np.stack([random_actions(rng, steps) for _ in range(rows)])
    states = dream(params, rollout.prior_states(model, key, rows), acts)
    for r in range(rows):
        t = r % model.cfg.num_targets if tsd else 0
        frames = _to_uint8(decode(params, states[r], t))
        label = f"dream {r + 1} from s0 ~ N(0,1), random actions" + (f", decoder {names[t]}" if tsd and names else "")
        sections.append(draw.title(draw.frame_strip(frames, labels=[f"t={i}" for i in range(steps + 1)]), label))

    e = pick_episode(rec, steps, rng, episode)
    if e is not None:
        idx = np.flatnonzero(rec.frame_episode == e)[: steps + 1]
        pairs = np.flatnonzero(np.isin(rec.pair_frame, idx[:-1]))
        real = rec.images[idx]
        target = int(rec.target_id[idx[0]]) if tsd else 0
        s0 = model.state(params, real[:1])
        states = dream(params, s0, rec.actions[pairs][None])[0]
        dreamed = _to_uint8(decode(params, states, target))
        acts_txt = [""] + [f"{a[0]:.0f},{a[1]:.0f},{a[2]:.0f}" for a in rec.actions[pairs]]
        d = offline.target_distance(rec, idx[0])
        away = "" if np.isnan(d) else f"target {d:.1f} m away at the start; "
        sections.append(draw.title(draw.frame_strip(real, labels=acts_txt, highlight=rec.goal[idx]),
                                   f"real episode {e} ({away}actions d_alpha,d_v,d_omega)"))
        mse = np.mean((dreamed / 255.0 - real[..., :3] / 255.0) ** 2, axis=(1, 2, 3))
        sections.append(draw.title(draw.frame_strip(dreamed, labels=[f"t={i} MSE {m:.4f}" for i, m in enumerate(mse)]),
                                   "dreamed from the same first image and actions (MSE against the real view above)"))
        if tsd:
            every = _to_uint8(model.decode_all_targets(params, s0)[:, 0])
            frames = np.concatenate([real[:1], every])
            labels = ["input"] + [names[k] if k < len(names) else str(k) for k in range(len(every))]
            sections.append(draw.title(draw.frame_strip(frames, labels=labels),
                                       "one state through every target's decoder"))
    return draw.stack(sections, pad=8)
