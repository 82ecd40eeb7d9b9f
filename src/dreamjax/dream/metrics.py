"""Model metrics on held-out pairs (paper Section 6.2, Eq. 5; Table II).

    D1 = mean_t ||f(s_t, a_t) - s_t+1||_1 / mean_t ||s_t - s_t+1||_1          # Eq. (5)
    D2 = mean_t ||f(s_t, a_t) - s_t+1||_1 / mean_ij ||s_i - s_j||_1

with s = Enc(I) = mu. D1 is taken as a ratio of means: the per-pair ratio explodes
on pairs where the robot barely moved (a contact, tiny rotations), and the mean of
such ratios says more about those few pairs than about the model. Plus the reconstruction error (per-pixel MSE in [0, 1] units)
and the goal detector's precision and recall on the held-out frames (H(s) > 0.5);
:func:`target_head` scores the target head P where the model has one.
:func:`dream_views` (beyond the paper) scores the decoded dream against the real views
k steps ahead, next to a dream that does not move and one faded to the mean view.
``diagnose.smoothness`` (``evaluate-model --smoothness``) measures, in the office,
how far small moves carry the state and how well f predicts each.
"""

from __future__ import annotations

import os

import jax
import jax.numpy as jnp
import numpy as np

from dreamjax import data
from dreamjax.model.dreaming import TARGET_SCALE_M, DreamingModel, to_float_image


def l1(x, y):
    """Per-example L1 distance: (B, ...) x (B, ...) -> (B,)."""
    return jnp.sum(jnp.abs(x - y), axis=tuple(range(1, x.ndim)))


def pair_distances(model: DreamingModel, params, batch, target=None):
    """For a :class:`data.Batch`: per pair ||f - s_t+1||_1,
    ||s_t - s_t+1||_1, the states s_t+1, the goal probabilities H(s_t+1) and the
    reconstruction MSE of I_t+1 (NaN without a decoder)."""
    i_t, a_t, i_t1 = batch.image, batch.action, batch.next_image
    s_t, s_t1 = model.state(params, i_t), model.state(params, i_t1)
    f = model.step(params, s_t, a_t)
    if model.decoder is not None:
        x = to_float_image(i_t1)
        mse = jnp.mean((model.decode(params, s_t1, target) - x) ** 2, axis=(1, 2, 3))
    else:
        mse = jnp.full(i_t.shape[:1], jnp.nan)
    return l1(f, s_t1), l1(s_t, s_t1), s_t1, model.goal_prob(params, s_t1), mse


def evaluate(model: DreamingModel, params, rec: data.Recording, batch: int = 256, seed: int = 0,
             num_random_pairs: int = 20000) -> dict:
    """The metrics dict (keys D1, D2, recon_mse, goal_precision, goal_recall, ...)."""
    fn = jax.jit(lambda p, b, t: pair_distances(model, p, b, t))
    tsd = model.cfg.variant == "tsd"
    err, base, states, prob, mse, goal = [], [], [], [], [], []
    if tsd:
        batches = rec.target_batches(batch, seed=seed)
    else:
        batches = ((0, b) for b in rec.batches(batch, seed=None))
    for target, b in batches:
        out = [np.asarray(v) for v in fn(params, b, target)]
        for lst, v in zip((err, base, states, prob, mse), out):
            lst.append(v)
        goal.append(b[3])
    err, base, prob, mse, goal = (np.concatenate(v) for v in (err, base, prob, mse, goal))
    states = np.concatenate(states).reshape(len(err), -1)
    rng = np.random.default_rng(seed)
    i, j = rng.integers(len(states), size=(2, num_random_pairs))
    keep = i != j
    spread = float(np.mean(np.abs(states[i[keep]] - states[j[keep]]).sum(1)))
    pred = prob > 0.5
    tp = int((pred & goal).sum())
    return {
        "D1": float(np.mean(err) / max(float(np.mean(base)), 1e-12)),
        "D2": float(np.mean(err) / spread),
        "recon_mse": None if np.isnan(mse).all() else float(np.mean(mse)),
        "goal_precision": float(tp / pred.sum()) if pred.sum() else None,
        "goal_recall": float(tp / goal.sum()) if goal.sum() else None,
        "pairs": int(len(err)),
        "goal_frames": int(goal.sum()),
        "mean_state_distance": spread,
    }


def target_head(model: DreamingModel, params, rec: data.Recording, labels, batch: int = 256) -> dict | None:
    """P (the target head, beyond the paper) on every frame of ``rec`` against its
    labels (N, 3) (``dream.train.target_labels``): the median and mean error in metres
    of P(Enc(I)) where the target lies in view, and with ``model.target_view`` the
    share of frames whose in-view logit has the label's sign, its precision and recall.
    Does the state hold the target, also for objects the model never saw? None
    without a target head."""
    if model.target_head is None:
        return None
    read = model.target_read if model.cfg.target_view else lambda p, s: (model.target_position(p, s), None)
    fn = jax.jit(lambda p, x: read(p, model.state(p, x)))
    out = [fn(params, rec.images[i : i + batch]) for i in range(0, len(rec.images), batch)]
    pos = np.concatenate([np.asarray(o[0]) for o in out])
    seen = np.asarray(labels)[:, 2] > 0
    err = np.linalg.norm(pos - labels[:, :2], axis=1)[seen] * TARGET_SCALE_M
    m = {"frames": int(len(pos)), "in_view_frames": int(seen.sum()),
         "position_error_median_m": float(np.median(err)) if seen.any() else None,
         "position_error_mean_m": float(np.mean(err)) if seen.any() else None}
    if model.cfg.target_view:
        said = np.concatenate([np.asarray(o[1]) for o in out]) > 0
        m.update({"view_accuracy": float(np.mean(said == seen)),
                  "view_precision": float((said & seen).sum() / said.sum()) if said.any() else None,
                  "view_recall": float((said & seen).sum() / seen.sum()) if seen.any() else None})
    return m


def held_out(rec: data.Recording, cfg, run_config: dict) -> tuple[data.Recording, str]:
    """The run's validation episodes when ``rec`` is its training recording, else all."""
    if os.path.abspath(rec.root) == os.path.abspath(cfg.data) and run_config.get("val_episodes"):
        return rec.subset(run_config["val_episodes"]), "the run's validation episodes"
    return rec, "all episodes"


DREAM_STEPS = (1, 2, 4, 8)


def dream_views(model: DreamingModel, params, rec: data.Recording, steps=DREAM_STEPS, max_windows: int = 512,
                batch: int = 64, seed: int = 0) -> dict | None:
    """How the decoded dream follows the real views (beyond the paper; the dream
    pictures in numbers). From s = Enc(I_t) at the start of up to ``max_windows``
    windows of max(steps) recorded pairs (drawn with ``seed``), the dream steps open
    loop with the recorded actions, s_k = f(s_k-1, a_t+k-1), and for each k in ``steps``
    the per-pixel MSE (RGB in [0, 1]) against the real I_t+k of

        dream: Dec(s_k);   still: Dec(s), a dream that does not move;
        mean:  the mean frame of ``rec``, a dream faded to the mean view;
        recon: Dec(Enc(I_t+k)), what a perfect transition would draw.

    ``followed`` = (still - dream) / (still - recon): the share of the change of view
    the dream draws (1 as good as re-encoding the real view, 0 no better than not
    moving). With segmentation masks, ``target`` holds the same four errors on the
    target's pixels of I_t+k alone (windows where it is in view): does the dream draw
    the target where the actions put it? Returns {k: {...}} with string keys for the k
    that fit in the episodes, or None without a decoder or a pair. tsd decodes each
    window with its target's decoder."""
    steps = tuple(k for k in steps if len(rec.window_pairs(k)))  # those the episodes are long enough for
    if model.decoder is None or not steps:
        return None
    horizon = max(steps)
    starts = rec.window_pairs(horizon)
    if len(starts) > max_windows:
        starts = np.sort(np.random.default_rng(seed).choice(starts, max_windows, replace=False))
    mean = jnp.asarray(rec.images[..., :3].astype(np.float32).mean(axis=0) / 255.0)
    names = rec.manifest.get("segmentation_classes") or []
    seg = rec.segmentation if rec.segmentation is not None and "target" in names else None
    ks = np.asarray(steps) - 1

    def errors(p, i0, acts, real, masks, target):
        """Per pixel mask, the whole view's and each of ``masks`` (M-1, B, horizon, S, S):
        the four views' summed weighted squared errors (M, 4, B, len(steps)) and the
        weights' sums (M, B, len(steps))."""
        s0 = model.state(p, i0)
        step = lambda s, a: (model.step(p, s, a),) * 2
        dreamed = jnp.swapaxes(jax.lax.scan(step, s0, jnp.swapaxes(acts, 0, 1))[1], 0, 1)[:, ks]  # (B, K, *state)
        b, k = dreamed.shape[:2]
        x = to_float_image(real[:, ks, ..., :3])  # (B, K, S, S, 3)
        flat = lambda v: v.reshape(b * k, *v.shape[2:])
        draw = lambda st: model.decode(p, st, target).reshape(x.shape)
        still = jnp.broadcast_to(model.decode(p, s0, target)[:, None], x.shape)
        views = jnp.stack([draw(flat(dreamed)), still, jnp.broadcast_to(mean, x.shape),
                           draw(model.state(p, flat(real[:, ks])))])  # (4, B, K, S, S, 3)
        w = jnp.concatenate([jnp.ones((1,) + x.shape[:-1]), masks[:, :, ks]])[..., None]  # (M, B, K, S, S, 1)
        sse = jnp.sum(w[:, None] * (views - x)[None] ** 2, axis=(4, 5, 6))
        return sse, 3 * jnp.sum(w, axis=(3, 4, 5))

    fn = jax.jit(errors)
    tsd = model.cfg.variant == "tsd"
    target_of = rec.target_id[rec.pair_frame[starts]] if tsd else np.zeros(len(starts), np.int64)
    parts = ("all",) if seg is None else ("all", "target")
    sums, weights = [], []
    for t in np.unique(target_of):
        group = starts[target_of == t]
        for i in range(0, len(group), batch):
            f = rec.pair_frame[group[i : i + batch]]
            frames = f[:, None] + 1 + np.arange(horizon)
            acts = rec.actions[group[i : i + batch, None] + np.arange(horizon)]
            if seg is None:
                masks = np.zeros((0,) + frames.shape + rec.image_size, np.float32)
            else:
                masks = (seg[frames] == names.index("target"))[None].astype(np.float32)
            e, w = fn(params, rec.images[f], acts, rec.images[frames], masks, int(t))
            sums.append(np.asarray(e))
            weights.append(np.asarray(w))
    sums, weights = np.concatenate(sums, axis=2), np.concatenate(weights, axis=1)  # (M, 4, N, K), (M, N, K)
    out = {}
    for n, k in enumerate(steps):
        row = {}
        for m, name in enumerate(parts):
            w = weights[m, :, n]
            if w.sum() == 0:
                continue
            dream, still, mean_view, recon = (sums[m, :, :, n].sum(axis=1) / w.sum()).tolist()
            gap = still - recon
            row[name] = {"dream": dream, "still": still, "mean": mean_view, "recon": recon,
                         "followed": (still - dream) / gap if gap > 0 else None, "windows": int((w > 0).sum())}
        out[str(k)] = {**row.pop("all"), **row}
    return out
