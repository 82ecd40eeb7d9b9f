import dataclasses

import jax.numpy as jnp
import numpy as np
import pytest

from dreamjax import data
from dreamjax.dream import metrics


class Identity:
    """A stand-in model whose state is the mean image colour and whose transition adds
    d_v / 10 to it: D1 and D2 can be computed by hand."""

    class cfg:
        variant = "conv"

    decoder = None
    target_head = None

    def state(self, params, images):
        return images.astype(jnp.float32).mean(axis=(1, 2))  # (B, 3)

    def step(self, params, s, a):
        return s + params * a[:, 1:2]

    def goal_prob(self, params, s):
        return jnp.where(s[:, 0] > 100, 0.9, 0.1)


def test_d1_d2_by_hand(tiny_recording):
    rec = data.load(tiny_recording)
    model = Identity()
    s = rec.images.astype(np.float64).mean(axis=(1, 2))
    s_t, s_t1 = s[rec.pair_frame], s[rec.pair_frame + 1]
    still = metrics.evaluate(model, 0.0, rec, batch=5)  # f(s, a) = s: a "no-motion" transition
    assert still["D1"] == pytest.approx(1.0)  # mean ||s_t - s_t+1|| / mean ||s_t - s_t+1||
    m = metrics.evaluate(model, 0.5, rec, batch=5)  # f(s, a) = s + d_v / 2
    f = s_t + 0.5 * rec.actions[:, 1:2]
    err = np.abs(f - s_t1).sum(1)
    assert m["D1"] == pytest.approx(err.mean() / np.abs(s_t - s_t1).sum(1).mean(), rel=1e-5)
    i, j = np.random.default_rng(0).integers(len(err), size=(2, 20000))
    s_next = np.concatenate([s_t1[k : k + 5] for k in range(0, len(err), 5)])
    keep = i != j
    spread = np.abs(s_next[i[keep]] - s_next[j[keep]]).sum(1).mean()
    assert m["D2"] == pytest.approx(err.mean() / spread, rel=1e-4)
    assert m["recon_mse"] is None and m["pairs"] == rec.num_pairs
    pred = s_t1[:, 0] > 100
    goal = rec.goal[rec.pair_frame + 1]
    if pred.sum():
        assert m["goal_precision"] == pytest.approx((pred & goal).sum() / pred.sum())


class Head(Identity):
    """A stand-in with a target head: P reads the target's offset off the state's red
    and green (times ``params``) and puts it in view where blue exceeds 100."""

    target_head = "P"

    class cfg:
        variant = "conv"
        target_view = True

    def target_read(self, params, s):
        return s[:, :2] / 255.0 * params, s[:, 2] - 100.0

    def target_position(self, params, s):
        return self.target_read(params, s)[0]


def test_target_head_by_hand(tiny_recording):
    rec = data.load(tiny_recording)
    rng = np.random.default_rng(0)
    labels = np.concatenate([rng.normal(size=(len(rec.images), 2)), rng.random((len(rec.images), 1)) < 0.5], 1)
    m = metrics.target_head(Head(), 2.0, rec, labels, batch=7)
    colour = rec.images.astype(np.float64).mean(axis=(1, 2))
    seen, said = labels[:, 2] > 0, colour[:, 2] > 100
    err = np.linalg.norm(colour[:, :2] / 255.0 * 2.0 - labels[:, :2], axis=1)[seen] * 3.0  # TARGET_SCALE_M
    assert m["frames"] == len(rec.images) and m["in_view_frames"] == seen.sum() > 0
    assert m["position_error_median_m"] == pytest.approx(np.median(err), rel=1e-5)
    assert m["position_error_mean_m"] == pytest.approx(np.mean(err), rel=1e-5)
    assert m["view_accuracy"] == pytest.approx(np.mean(said == seen))
    if said.any():
        assert m["view_precision"] == pytest.approx((said & seen).sum() / said.sum())
    assert m["view_recall"] == pytest.approx((said & seen).sum() / seen.sum())
    assert metrics.target_head(Identity(), 2.0, rec, labels) is None  # no target head


class Gray:
    """A stand-in whose state is a frame's grey level (B, 1), whose transition adds
    ``params`` times d_v, and whose decoder paints the level back: on a recording where
    each step brightens the frame by d_v, params = 1 dreams every view exactly."""

    class cfg:
        variant = "conv"

    decoder = "paints the level"

    def state(self, params, images):
        return images[..., :3].astype(jnp.float32).mean(axis=(1, 2, 3))[:, None]

    def step(self, params, s, a):
        return s + params * a[:, 1:2]

    def decode(self, params, s, target=None):
        return jnp.broadcast_to(s[:, None, None, :] / 255.0, (s.shape[0], 8, 8, 3))


def gray_recording(lengths=(10, 12)):
    """Episodes of uniform grey 8x8 frames, each step brightening by its d_v; the target
    (segmentation class 2) fills the left half of every third frame."""
    rng = np.random.default_rng(0)
    images, actions, pair_frame, frame_episode, seg = [], [], [], [], []
    for e, n in enumerate(lengths):
        dv = rng.integers(0, 15, n - 1).astype(np.float32)
        level = 20.0 + 30 * e + np.concatenate([[0.0], np.cumsum(dv)])
        pair_frame += list(len(images) + np.arange(n - 1))
        images += [np.full((8, 8, 3), v, np.uint8) for v in level]
        actions += [(0.0, d, 0.0) for d in dv]
        frame_episode += [e] * n
    for i in range(len(images)):
        m = np.zeros((8, 8), np.uint8)
        m[:, :4] = 2 if i % 3 == 0 else 0
        seg.append(m)
    n = len(images)
    return data.Recording(root="gray", manifest={"segmentation_classes": ["room", "furniture", "target", "obstacle"]},
                          episodes=np.arange(len(lengths)), images=np.stack(images),
                          actions=np.asarray(actions, np.float32), pair_frame=np.asarray(pair_frame),
                          goal=np.zeros(n, bool), frame_episode=np.asarray(frame_episode), poses=None,
                          target_id=np.zeros(n, np.int32), target_xy=np.full((n, 2), np.nan, np.float32),
                          segmentation=np.stack(seg))


def test_dream_views_by_hand():
    rec = gray_recording()
    level = rec.images[:, 0, 0, 0].astype(np.float64) / 255.0
    starts = rec.window_pairs(8)
    f = rec.pair_frame[starts]
    exact = metrics.dream_views(Gray(), 1.0, rec, batch=3)
    frozen = metrics.dream_views(Gray(), 0.0, rec, batch=3)
    assert list(exact) == ["1", "2", "4", "8"]
    mean = level.mean()
    for k in (1, 2, 4, 8):
        e, z = exact[str(k)], frozen[str(k)]
        still = np.mean((level[f] - level[f + k]) ** 2)
        assert e["windows"] == len(starts) == 2 + 4  # windows of 8 pairs in 9 and 11 pairs
        assert e["dream"] == pytest.approx(0.0, abs=1e-9) and e["recon"] == pytest.approx(0.0, abs=1e-9)
        assert e["still"] == pytest.approx(still, rel=1e-5) and z["dream"] == pytest.approx(still, rel=1e-5)
        assert e["mean"] == pytest.approx(np.mean((mean - level[f + k]) ** 2), rel=1e-5)
        assert e["followed"] == pytest.approx(1.0) and z["followed"] == pytest.approx(0.0, abs=1e-6)
        seen = (f + k) % 3 == 0  # windows whose view k steps ahead holds the target
        t = z["target"]
        assert t["windows"] == seen.sum() > 0
        assert t["dream"] == pytest.approx(np.mean((level[f] - level[f + k])[seen] ** 2), rel=1e-5)
        assert t["mean"] == pytest.approx(np.mean((mean - level[f + k])[seen] ** 2), rel=1e-5)
        assert exact[str(k)]["target"]["dream"] == pytest.approx(0.0, abs=1e-9)


def test_dream_views_subsamples_and_skips():
    rec = gray_recording(lengths=(30, 30))
    a = metrics.dream_views(Gray(), 0.5, rec, max_windows=10, seed=1)
    assert a == metrics.dream_views(Gray(), 0.5, rec, max_windows=10, seed=1)  # the same draw
    assert a["8"]["windows"] == 10
    assert a != metrics.dream_views(Gray(), 0.5, rec, max_windows=10, seed=2)
    assert "target" not in metrics.dream_views(Gray(), 0.5, dataclasses.replace(rec, segmentation=None))["1"]
    short = metrics.dream_views(Gray(), 0.5, gray_recording(lengths=(8, 5)))  # 7 and 4 pairs: no window of 8
    assert list(short) == ["1", "2", "4"] and short["1"]["windows"] == 4 + 1
    assert metrics.dream_views(Identity(), 0.5, rec) is None  # no decoder: nothing to draw


def test_dream_views_decodes_each_window_with_its_targets_decoder(tiny_recording):
    import jax

    from dreamjax.model.dreaming import DreamingModel, ModelConfig
    from dreamjax.rng import make_key

    rec = data.load(tiny_recording)
    assert len(np.unique(rec.target_id)) == 2
    model = DreamingModel(ModelConfig(variant="tsd", num_targets=2, state_channels=8, image_size=32,
                                      decoder_channels=(8, 8, 4, 3), transition_channels=(16, 16, 8)))
    params = model.init(make_key(0))
    last = sorted(params["decoder"])[-1]  # brighten decoder 1: its views differ from decoder 0's
    params["decoder"][last]["bias"] = params["decoder"][last]["bias"].at[1].add(2.0)
    one = dataclasses.replace(rec, target_id=np.zeros_like(rec.target_id))  # every window through decoder 0
    first_twice = {**params, "decoder": jax.tree_util.tree_map(lambda x: x.at[1].set(x[0]), params["decoder"])}
    numbers = lambda views: [r[name] for r in views.values() for name in ("dream", "still", "recon")]
    assert numbers(metrics.dream_views(model, first_twice, rec)) == pytest.approx(
        numbers(metrics.dream_views(model, params, one)), rel=1e-5)
    assert numbers(metrics.dream_views(model, params, rec)) != pytest.approx(
        numbers(metrics.dream_views(model, params, one)), rel=1e-3)
