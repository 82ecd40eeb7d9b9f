import dataclasses
import json
import os

import numpy as np
import pytest

from dreamjax import actions as A
from dreamjax import data
from dreamjax.world import collect
from tests.conftest import TINY


def arrays(root):
    m = json.load(open(os.path.join(root, data.MANIFEST)))
    return [dict(np.load(data.episode_path(root, i))) for i in range(m["episodes"])]


def test_collection_is_valid_and_reports_goal_fraction(tiny_recording):
    m = json.load(open(os.path.join(tiny_recording, data.MANIFEST)))
    assert m["complete"] and m["episodes"] == 3 and m["image_size"] == [32, 32]
    rec = data.load(tiny_recording)
    assert m["stats"]["goal_fraction"] == pytest.approx(rec.goal.mean())
    assert m["stats"]["frames"] == 21 and m["target_names"] == ["duck", "mug"]


def test_same_seed_same_recording_with_any_worker_count(tiny_recording, tmp_path):
    other = str(tmp_path / "again")
    collect.collect(other, TINY, workers=2, progress=False)
    for a, b in zip(arrays(tiny_recording), arrays(other)):
        assert a.keys() == b.keys()
        for k in a:
            assert np.array_equal(a[k], b[k]), k


def test_interrupted_collection_resumes_to_the_complete_recording(tiny_recording, tmp_path, monkeypatch):
    root = str(tmp_path / "interrupted")
    real = collect.record_episode
    calls = []

    def flaky(world, cfg, index, driver=None):
        if len(calls) == 2:
            raise KeyboardInterrupt
        calls.append(index)
        return real(world, cfg, index, driver)

    monkeypatch.setattr(collect, "record_episode", flaky)
    with pytest.raises(KeyboardInterrupt):
        collect.collect(root, TINY, workers=1, progress=False)
    assert sorted(n for n in os.listdir(root) if n.endswith(".npz")) == ["episode_00000.npz", "episode_00001.npz"]
    with pytest.raises(data.RecordingError, match="incomplete"):
        data.load(root)
    before = os.path.getmtime(data.episode_path(root, 0))

    monkeypatch.setattr(collect, "record_episode", real)
    resumed = []
    monkeypatch.setattr(collect, "record_episode", lambda w, c, i, d=None: resumed.append(i) or real(w, c, i, d))
    collect.collect(root, TINY, workers=1, progress=False)
    assert resumed == [2]  # only the missing episode was recorded
    assert os.path.getmtime(data.episode_path(root, 0)) == before
    for a, b in zip(arrays(tiny_recording), arrays(root)):
        for k in a:
            assert np.array_equal(a[k], b[k]), k
    assert data.load(root).num_pairs == 18


def test_damaged_episode_is_recorded_again(tiny_recording, tmp_path):
    import shutil

    root = str(tmp_path / "damaged")
    shutil.copytree(tiny_recording, root)
    with open(data.episode_path(root, 1), "wb") as f:
        f.write(b"garbage")
    collect.collect(root, TINY, workers=1, progress=False)
    assert np.array_equal(arrays(root)[1]["images"], arrays(tiny_recording)[1]["images"])


def test_resume_with_other_settings_is_refused(tiny_recording, tmp_path):
    import shutil

    root = str(tmp_path / "other")
    shutil.copytree(tiny_recording, root)
    with pytest.raises(data.RecordingError, match="seed: 7 on disk vs 8 now"):
        collect.collect(root, dataclasses.replace(TINY, seed=8), workers=1, progress=False)


def test_manifest_from_before_a_setting_existed_still_resumes(tiny_recording, tmp_path):
    import shutil

    root = str(tmp_path / "older")
    shutil.copytree(tiny_recording, root)
    path = os.path.join(root, data.MANIFEST)
    m = json.load(open(path))
    del m["settings"]["straight_fraction"], m["settings"]["far_gap"]
    json.dump(m, open(path, "w"))
    collect.collect(root, TINY, workers=1, progress=False)  # the defaults are what it was recorded with
    with pytest.raises(data.RecordingError, match="straight_fraction: 0.0 on disk vs 0.5 now"):
        collect.collect(root, dataclasses.replace(TINY, straight_fraction=0.5), workers=1, progress=False)
    with pytest.raises(data.RecordingError, match=r"far_gap: \[0.5, 3.0\] on disk vs \[1.0, 2.0\] now"):
        collect.collect(root, dataclasses.replace(TINY, far_gap=(1.0, 2.0)), workers=1, progress=False)


def test_random_actions_uniform_within_bounds_and_smooth_option():
    rng = np.random.default_rng(0)
    a = collect.random_actions(rng, 4000)
    assert a.dtype == np.float32 and (a >= A.LOW).all() and (a <= A.HIGH).all()
    np.testing.assert_allclose(a.mean(0), (A.LOW + A.HIGH) / 2, atol=0.6)
    s = collect.random_actions(rng, 4000, smooth=0.9)
    assert (s >= A.LOW).all() and (s <= A.HIGH).all()
    lag1 = [np.corrcoef(x[:-1, c], x[1:, c])[0, 1] for x in (a, s) for c in range(3)]
    assert max(abs(v) for v in lag1[:3]) < 0.06 and min(lag1[3:]) > 0.8


@pytest.mark.parametrize("run,tol", [(5.0, 0.4), (10.0, 1.0)])
def test_straight_runs_share_run_length_and_unchanged_default(run, tol):
    a0 = collect.random_actions(np.random.default_rng(3), 50)
    np.testing.assert_array_equal(a0, collect.random_actions(np.random.default_rng(3), 50, straight=0.0))
    a = collect.random_actions(np.random.default_rng(4), 20000, straight=0.4, run=run)
    assert a.dtype == np.float32 and (a >= A.LOW).all() and (a <= A.HIGH).all()
    lo, hi = collect.STRAIGHT_DV_CM
    on = ((np.abs(a[:, [0, 2]]) <= collect.STRAIGHT_TURN_DEG).all(1) & (a[:, 1] >= lo) & (a[:, 1] <= hi))
    # a uniform action passes that test with probability (6/60)^2 (5/20) = 0.0025
    assert abs(on.mean() - 0.4) < 0.03
    starts = np.flatnonzero(np.diff(on.astype(int)) == 1)
    assert abs(on.sum() / len(starts) - run) < tol
    with pytest.raises(ValueError, match="straight_fraction must be in"):
        collect.CollectConfig(straight_fraction=1.0)
    with pytest.raises(ValueError, match="straight_run must be >= 1"):
        collect.CollectConfig(straight_run=0.5)


def test_start_fractions_are_checked_and_far_starts_are_recorded():
    with pytest.raises(ValueError, match="near_fraction and far_fraction"):
        collect.CollectConfig(near_fraction=0.6, far_fraction=0.5)
    with pytest.raises(ValueError, match="far_fraction"):
        collect.CollectConfig(far_fraction=-0.1)
    cfg = collect.CollectConfig(episodes=1, steps=1, image_size=32, near_fraction=0.0, far_fraction=1.0)
    with collect._make_world(cfg) as w:
        ep = collect.record_episode(w, cfg, 0)
    from dreamjax import geometry
    from dreamjax.world import office
    gap = geometry.goal_gap(ep["poses"][0], ep["target_xy"], w.target_radius)
    assert office.FAR_GAP[0] <= gap <= office.FAR_GAP[1] + 0.011
    for lo, hi in ((3.0, 3.5), (0.6, 0.7)):  # --far-gap: the far starts' range
        far = dataclasses.replace(cfg, far_gap=(lo, hi))
        with collect._make_world(far) as w:
            gaps = [geometry.goal_gap((ep := collect.record_episode(w, far, i))["poses"][0], ep["target_xy"],
                                    w.target_radius) for i in range(3)]
        assert all(lo <= g <= hi + 0.011 for g in gaps), gaps
    for bad in ((2.0, 1.0), (-1.0, 1.0), (1.0,)):
        with pytest.raises(ValueError, match="far_gap must be two distances"):
            collect.CollectConfig(far_gap=bad)


def test_a_driver_takes_its_share_of_the_steps_and_the_rest_stay_the_random_ones(tiny_recording, tmp_path):
    """A second round: where the driver acts, its action on the current frame is recorded
    and executed; elsewhere the first round's random action; the same seed gives the same
    driven recording; a driver without a policy named (or the reverse) is refused."""
    seen = []

    def driver(image):
        seen.append(image.copy())
        return np.array([7.0, 11.0, -5.0])

    weights = str(tmp_path / "p.npz")
    open(weights, "wb").write(b"weights")  # the manifest keeps the named policy's hash
    cfg = dataclasses.replace(TINY, policy=weights, policy_share=0.5)
    first, again = str(tmp_path / "driven"), str(tmp_path / "again")
    with pytest.raises(ValueError, match="a driver is needed"):
        collect.collect(first, cfg, progress=False)
    with pytest.raises(ValueError, match="a driver is needed"):
        collect.collect(first, TINY, progress=False, driver=driver)
    collect.collect(first, cfg, progress=False, driver=driver)
    collect.collect(again, cfg, progress=False, driver=driver)
    m = json.load(open(os.path.join(first, data.MANIFEST)))
    assert m["settings"]["policy"] == weights and len(m["policy_sha256"]) == 64
    driven = np.concatenate([e["actions"] for e in arrays(first)])
    random = np.concatenate([e["actions"] for e in arrays(tiny_recording)])
    by_driver = np.all(driven == np.float32([7, 11, -5]), axis=1)
    assert 0 < by_driver.sum() < len(driven) and len(seen) == 2 * by_driver.sum()
    assert np.array_equal(driven[~by_driver], random[~by_driver])
    assert seen[0].shape == (32, 32, 3) and seen[0].dtype == np.uint8
    for a, b in zip(arrays(first), arrays(again)):
        assert all(np.array_equal(a[k], b[k]) for k in a)


def test_a_driver_with_a_bad_action_is_stopped_naming_the_policy_episode_and_step(tmp_path):
    open(tmp_path / "p.npz", "wb").write(b"weights")
    cfg = dataclasses.replace(TINY, policy=str(tmp_path / "p.npz"), policy_share=1.0)
    with pytest.raises(ValueError, match=r"p.npz: the driver's action at episode 0, step 0: non-finite d_v"):
        collect.collect(str(tmp_path / "r"), cfg, progress=False, driver=lambda image: np.array([0, np.nan, 0]))


def test_an_obstacle_share_takes_the_pipe_out_of_the_other_episodes_from_the_same_starts():
    with pytest.raises(ValueError, match="obstacle_share must be in"):
        collect.CollectConfig(obstacle=True, obstacle_share=1.5)
    every = collect.CollectConfig(episodes=8, steps=2, image_size=32, obstacle=True, segmentation=True,
                                  near_fraction=0.0, far_fraction=1.0)
    half = dataclasses.replace(every, obstacle_share=0.5)
    with collect._make_world(every) as w:
        eps = [(collect.record_episode(w, every, i), collect.record_episode(w, half, i)) for i in range(8)]
    from dreamjax.world import office
    pipe_class = office.CLASSES.index("obstacle")
    with_pipe = [bool((b["segmentation"] == pipe_class).any()) for _, b in eps]
    assert 0 < sum(with_pipe) < 8, with_pipe
    for (a, b), pipe in zip(eps, with_pipe):
        np.testing.assert_array_equal(a["poses"][0], b["poses"][0])  # the same start
        np.testing.assert_array_equal(a["actions"], b["actions"])
        assert (a["segmentation"] == pipe_class).any()
        assert np.array_equal(a["images"], b["images"]) == pipe  # with the pipe: the episode unchanged
