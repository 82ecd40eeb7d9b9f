"""Which real episode the dream picture draws above its dream."""

import dataclasses

import numpy as np
import pytest

from dreamjax import data
from dreamjax.diagnose.pictures import pick_episode
from dreamjax.evaluate.offline import target_distance


def _first_frames(rec):
    return {int(e): int(np.flatnonzero(rec.frame_episode == e)[0]) for e in rec.episodes}


def _with_targets_ahead(rec, ahead: dict):
    """A copy of ``rec`` whose targets lie ``ahead[e]`` metres ahead of episode e's first
    pose, and 2 m behind it for episodes not in ``ahead``."""
    xy = rec.target_xy.copy()
    for e, f in _first_frames(rec).items():
        x, y, th = rec.poses[f]
        d = ahead.get(e, -2.0)
        xy[rec.frame_episode == e] = (x + d * np.cos(th), y + d * np.sin(th))
    return dataclasses.replace(rec, target_xy=xy)


def _picked(rec, seeds: int) -> set:
    return {pick_episode(rec, 4, np.random.default_rng(seed)) for seed in range(seeds)}


def test_the_picture_prefers_an_episode_that_starts_with_the_target_in_view(tiny_recording):
    rec = data.load(tiny_recording)
    assert len(rec.episodes) >= 3
    for ahead in (int(rec.episodes[0]), int(rec.episodes[-1])):
        assert _picked(_with_targets_ahead(rec, {ahead: 2.0}), 8) == {ahead}
    picked = _picked(_with_targets_ahead(rec, {}), 16)  # the target behind every start: any episode will do
    assert len(picked) > 1 and picked <= {int(e) for e in rec.episodes}


def test_the_picture_prefers_a_target_near_enough_to_see(tiny_recording):
    rec = data.load(tiny_recording)
    first, last = int(rec.episodes[0]), int(rec.episodes[-1])
    assert _picked(_with_targets_ahead(rec, {first: 2.5, last: 1.0}), 8) == {last}
    assert _picked(_with_targets_ahead(rec, {first: 1.0, last: 2.5}), 8) == {first}
    assert _picked(_with_targets_ahead(rec, {first: 2.5, last: 3.0}), 16) == {first, last}  # none near: either


def test_the_picture_draws_the_episode_asked_for_and_names_a_bad_one(tiny_recording):
    rec = data.load(tiny_recording)
    e = int(rec.episodes[1])
    assert pick_episode(rec, 4, np.random.default_rng(0), episode=e) == e
    with pytest.raises(ValueError, match="no episode 99"):
        pick_episode(rec, 4, np.random.default_rng(0), episode=99)
    frames = int((rec.frame_episode == e).sum())
    with pytest.raises(ValueError, match=f"episode {e} has {frames} frames; {frames} steps need {frames + 1}"):
        pick_episode(rec, frames, np.random.default_rng(0), episode=e)
    assert pick_episode(rec, frames, np.random.default_rng(0)) is None  # no episode long enough: no section


def test_the_target_distance_is_nan_where_unknown(tiny_recording):
    loaded = data.load(tiny_recording)
    e = int(loaded.episodes[0])
    rec = _with_targets_ahead(loaded, {e: 1.25})
    f = _first_frames(rec)[e]
    assert target_distance(rec, f) == pytest.approx(1.25, abs=1e-5)
    assert np.isnan(target_distance(dataclasses.replace(rec, poses=None), [f, f + 1])).all()
    unknown = rec.target_xy.copy()
    unknown[f] = np.nan
    assert np.isnan(target_distance(dataclasses.replace(rec, target_xy=unknown), f))
