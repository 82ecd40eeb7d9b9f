"""Dream pictures: random dreams (paper Fig. 3), real vs dreamed (Fig. 4) and, for
target-specific decoders, one state through every target's decoder (Fig. 7)."""

from __future__ import annotations

import jax
import numpy as np

from dreamjax.rng import make_key
from dreamjax import data, draw
from dreamjax.dream import rollout
from dreamjax.world.collect import random_actions


def _to_uint8(x) -> np.ndarray:
    return (np.clip(np.asarray(x), 0.0, 1.0) * 255).round().astype(np.uint8)


def dream_picture(model, params, rec: data.Recording, steps: int = 10, rows: int = 3, seed: int = 0) -> np.ndarray:
    """The BGR picture of (a) ``rows`` dreams from N(0, 1) under random actions, (b) a
    held-out real trajectory above its dream from the same start image and actions,
    and (c) for tsd, one real frame decoded by every target's decoder."""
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

    moving = [e for e in rec.episodes if (rec.frame_episode == e).sum() > steps]
    if moving:
        e = int(rng.choice(moving))
        idx = np.flatnonzero(rec.frame_episode == e)[: steps + 1]
        pairs = np.flatnonzero(np.isin(rec.pair_frame, idx[:-1]))
        real = rec.images[idx]
        target = int(rec.target_id[idx[0]]) if tsd else 0
        s0 = model.state(params, real[:1])
        states = dream(params, s0, rec.actions[pairs][None])[0]
        dreamed = _to_uint8(decode(params, states, target))
        acts_txt = [""] + [f"{a[0]:.0f},{a[1]:.0f},{a[2]:.0f}" for a in rec.actions[pairs]]
        sections.append(draw.title(draw.frame_strip(real, labels=acts_txt, highlight=rec.goal[idx]),
                                   f"real episode {e} (actions d_alpha,d_v,d_omega)"))
        sections.append(draw.title(draw.frame_strip(dreamed, labels=[f"t={i}" for i in range(len(idx))]),
                                   "dreamed from the same first image and actions"))
        if tsd:
            every = _to_uint8(model.decode_all_targets(params, s0)[:, 0])
            frames = np.concatenate([real[:1], every])
            labels = ["input"] + [names[k] if k < len(names) else str(k) for k in range(len(every))]
            sections.append(draw.title(draw.frame_strip(frames, labels=labels),
                                       "one state through every target's decoder"))
    return draw.stack(sections, pad=8)
