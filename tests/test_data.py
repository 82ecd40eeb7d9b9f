import json
import os
import shutil

import numpy as np
import pytest

from dreamjax import data


@pytest.fixture()
def rec_copy(tiny_recording, tmp_path):
    root = str(tmp_path / "copy")
    shutil.copytree(tiny_recording, root)
    return root


def rewrite(root, index=0, **changes):
    path = data.episode_path(root, index)
    with np.load(path) as f:
        ep = {k: f[k] for k in f.files}
    for k, v in changes.items():
        if v is None:
            ep.pop(k)
        else:
            ep[k] = v
    data.write_episode(path, ep)
    return path


def test_load_validates_and_holds_every_pair(tiny_recording):
    rec = data.load(tiny_recording)
    assert rec.images.shape == (3 * 7, 32, 32, 3) and rec.images.dtype == np.uint8
    assert rec.num_pairs == 3 * 6 and rec.actions.dtype == np.float32
    assert rec.poses.shape == (21, 3) and rec.goal.dtype == np.bool_
    assert set(rec.target_id.tolist()) <= {0, 1}
    # I_t+1 of every pair is the next frame of the same episode.
    assert (rec.frame_episode[rec.pair_frame] == rec.frame_episode[rec.pair_frame + 1]).all()


def test_batches_are_consistent_pairs(tiny_recording):
    rec = data.load(tiny_recording)
    ep0 = np.load(data.episode_path(tiny_recording, 0))
    seen = 0
    for b in rec.batches(4, seed=3):
        i_t, a_t, i_t1, g_t1 = b.image, b.action, b.next_image, b.next_goal
        assert b.more_actions is None and b.more_images is None and b.more_goals is None
        assert i_t.shape[1:] == (32, 32, 3) and a_t.shape[1:] == (3,) and g_t1.dtype == np.bool_
        for k in range(len(a_t)):
            hits = np.flatnonzero((ep0["actions"] == a_t[k]).all(1))
            for t in hits:  # a pair from episode 0: check against the file itself
                assert np.array_equal(i_t[k], ep0["images"][t]) and np.array_equal(i_t1[k], ep0["images"][t + 1])
                assert g_t1[k] == ep0["goal"][t + 1]
        seen += len(a_t)
    assert seen == rec.num_pairs
    first = [b.action for b in rec.batches(5, seed=1)]
    again = [b.action for b in rec.batches(5, seed=1)]
    assert all(np.array_equal(x, y) for x, y in zip(first, again))
    assert sum(len(b.action) for b in rec.batches(4, seed=0, drop_last=True)) == 16


def test_split_is_by_episode_and_seeded(tiny_recording):
    rec = data.load(tiny_recording)
    train, val = rec.split(0.34, seed=0)
    assert len(val.episodes) == 1 and len(train.episodes) == 2
    assert not set(train.episodes) & set(val.episodes)
    assert train.num_pairs + val.num_pairs == rec.num_pairs
    assert np.array_equal(rec.split(0.34, seed=0)[1].episodes, val.episodes)
    e = int(val.episodes[0])
    assert np.array_equal(val.images, rec.images[rec.frame_episode == e])
    for b in val.batches(100, seed=None):
        assert np.array_equal(b.image[0], val.images[0]) and np.array_equal(b.next_image[0], val.images[1])


def test_missing_manifest(tmp_path):
    with pytest.raises(data.RecordingError, match="manifest missing"):
        data.load(str(tmp_path))
    with pytest.raises(data.RecordingError, match="not found"):
        data.load(str(tmp_path / "nothing"))


def test_truncated_npz_names_the_file(rec_copy):
    path = data.episode_path(rec_copy, 1)
    size = os.path.getsize(path)
    with open(path, "r+b") as f:
        f.truncate(size // 2)
    with pytest.raises(data.RecordingError, match=r"episode_00001\.npz: not a readable npz"):
        data.load(rec_copy)


def test_corrupt_npz_names_the_file_and_stage_commands_exit_cleanly(rec_copy, tmp_path, capsys):
    """Bytes changed inside an episode's compressed images (the zip directory intact)."""
    from dreamjax.__main__ import main

    path = data.episode_path(rec_copy, 1)
    raw = bytearray(open(path, "rb").read())
    start = raw.index(b"images.npy") + 200  # inside the images member's deflate stream
    raw[start : start + 64] = bytes(64)
    open(path, "wb").write(bytes(raw))
    before = open(path, "rb").read()
    with pytest.raises(data.RecordingError, match=r"episode_00001\.npz: field 'images' unreadable"):
        data.load(rec_copy)
    for argv in (["show", rec_copy, "--out", str(tmp_path / "x.png")],
                 ["train-model", "--recipe", "paper", "--data", rec_copy, "--out", str(tmp_path / "run")]):
        assert main(argv) == 2
        err = capsys.readouterr().err
        assert "error:" in err and "episode_00001.npz" in err and "Traceback" not in err
    assert open(path, "rb").read() == before and not os.path.exists(tmp_path / "run")


@pytest.mark.parametrize("field, value, message", [
    ("images", np.zeros((7, 16, 16, 3), np.uint8), r"'images' has shape \(7, 16, 16, 3\), expected \(\*, 32, 32, 3\)"),
    ("images", np.zeros((7, 32, 32, 3), np.float32), "'images' has dtype float32, expected uint8"),
    ("images", np.zeros((7, 32, 32), np.uint8), "'images' has shape"),
    ("actions", np.zeros((5, 3), np.float32), r"'actions' has shape \(5, 3\), expected \(6, 3\)"),
    ("actions", np.full((6, 3), np.nan, np.float32), "'actions'.*non-finite d_alpha_deg"),
    ("actions", np.tile(np.float32([[0, 50, 0]]), (6, 1)), "d_v_cm=50 .* outside"),
    ("goal", np.zeros(7, np.int64), "'goal' has dtype int64, expected bool"),
    ("goal", None, "field 'goal' missing"),
    ("poses", np.full((7, 3), np.nan, np.float32), "'poses' contains NaN"),
    ("target_id", np.int32(9), "'target_id' = 9 is not in"),
])
def test_each_bad_field_is_rejected_naming_file_and_field(rec_copy, field, value, message):
    rewrite(rec_copy, 2, **{field: value})
    with pytest.raises(data.RecordingError, match=message) as err:
        data.load(rec_copy)
    assert "episode_00002.npz" in str(err.value)


def test_bad_manifests(rec_copy):
    path = os.path.join(rec_copy, data.MANIFEST)
    m = json.load(open(path))
    data.write_json(path, {**m, "schema_version": 99})
    with pytest.raises(data.RecordingError, match="schema_version 99 is not supported"):
        data.load(rec_copy)
    data.write_json(path, {k: v for k, v in m.items() if k != "image_size"})
    with pytest.raises(data.RecordingError, match="'image_size' missing"):
        data.load(rec_copy)
    with open(path, "w") as f:
        f.write("{not json")
    with pytest.raises(data.RecordingError, match="unreadable manifest"):
        data.load(rec_copy)
    data.write_json(path, {**m, "episodes": 4})
    with pytest.raises(data.RecordingError, match="episode_00003.npz: episode file missing"):
        data.load(rec_copy)


def test_atomic_write_leaves_no_partial_file(tmp_path):
    target = str(tmp_path / "episode_00000.npz")

    class Boom(Exception):
        pass

    def write(f):
        f.write(b"partial")
        raise Boom

    with pytest.raises(Boom):
        data.atomic_write(target, write)
    assert os.listdir(tmp_path) == []


@pytest.mark.parametrize("umask", [0o022, 0o077])
def test_atomic_writes_follow_the_umask(tmp_path, umask):
    old = os.umask(umask)
    try:
        data.write_json(str(tmp_path / "a.json"), {"x": 1})
        data.atomic_write(str(tmp_path / "b.npz"), lambda f: f.write(b"1"))
        with open(tmp_path / "plain", "w"):
            pass
    finally:
        os.umask(old)
    plain = os.stat(tmp_path / "plain").st_mode & 0o777
    assert plain == 0o666 & ~umask
    for name in ("a.json", "b.npz"):
        assert os.stat(tmp_path / name).st_mode & 0o777 == plain


def test_grouped_batches_hold_every_target_equally(tiny_recording):
    rec = data.load(tiny_recording)
    tid = rec.target_id[rec.pair_frame]
    batches = list(rec.grouped_batches(2, seed=0))
    assert len(batches) == rec.num_pairs // (2 * len(np.unique(tid)))
    for targets, b in batches:
        a_t = b.action
        assert a_t.shape == (2 * len(targets), 3)
        for k, t in enumerate(targets):  # each group's pairs come from its target's episodes
            for a in a_t[2 * k : 2 * k + 2]:
                rows = np.flatnonzero((rec.actions == a).all(1))
                assert (tid[rows] == t).any()


def test_windows_stay_inside_one_episode(tiny_recording):
    rec = data.load(tiny_recording)  # 3 episodes of 6 actions
    starts = rec.window_pairs(4)
    assert len(starts) == 3 * (6 - 4 + 1)
    for p in starts:
        assert rec.frame_episode[rec.pair_frame[p]] == rec.frame_episode[rec.pair_frame[p + 3] + 1]
    i_t, a_t, i_t1, g_t1, a_more, i_more, g_more = rec.pairs(starts[:2], k=4)
    assert a_more.shape == (2, 3, 3) and i_more.shape == (2, 3, 32, 32, 3) and g_more.shape == (2, 3)
    f = rec.pair_frame[starts[1]]
    np.testing.assert_array_equal(i_more[1, 2], rec.images[f + 4])
    np.testing.assert_array_equal(a_more[1], rec.actions[starts[1] + 1 : starts[1] + 4])
    assert sum(len(b[0]) for b in rec.batches(5, seed=0, k=4)) == len(starts)
    with pytest.raises(ValueError, match="window length"):
        rec.window_pairs(0)


def test_merge_holds_every_episode_in_order_and_refuses_parts_that_disagree(tiny_recording, seg_recording, tmp_path):
    out = str(tmp_path / "both")
    m = data.merge(out, [tiny_recording, tiny_recording])
    a, both = data.load(tiny_recording), data.load(out)
    assert m["episodes"] == 6 and [p["episodes"] for p in m["parts"]] == [3, 3] and "stats" not in m
    assert np.array_equal(both.images, np.concatenate([a.images, a.images]))
    assert np.array_equal(both.actions, np.concatenate([a.actions, a.actions]))
    assert both.manifest["target_names"] == a.manifest["target_names"]
    assert not os.path.exists(out + ".partial")
    with pytest.raises(data.RecordingError, match="exists; merge writes a new recording"):
        data.merge(out, [tiny_recording, tiny_recording])
    with pytest.raises(data.RecordingError, match="segmentation_classes None differs"):
        data.merge(str(tmp_path / "x"), [seg_recording, tiny_recording])
    with pytest.raises(ValueError, match="two or more"):
        data.merge(str(tmp_path / "x"), [tiny_recording])
    assert not os.path.exists(str(tmp_path / "x"))


def test_merge_joins_the_parts_targets_and_renumbers_their_episodes(tiny_recording, rec_copy, tmp_path):
    path = os.path.join(rec_copy, data.MANIFEST)
    manifest = json.load(open(path))
    own = manifest["target_names"]
    manifest["target_names"] = ["random_003", *own[::-1]]  # the copy's ids now name other objects
    data.write_json(path, manifest)
    m = data.merge(str(tmp_path / "both"), [tiny_recording, rec_copy])
    assert m["target_names"] == [*own, "random_003"]
    both, a, b = data.load(str(tmp_path / "both")), data.load(tiny_recording), data.load(rec_copy)
    names = lambda rec: [rec.manifest["target_names"][i] for i in rec.target_id]
    assert names(both) == names(a) + names(b) and names(b) != names(a)
    assert np.array_equal(both.images, np.concatenate([a.images, b.images]))
    manifest.pop("target_names")
    data.write_json(path, manifest)
    with pytest.raises(data.RecordingError, match="copy: no target_names while"):
        data.merge(str(tmp_path / "x"), [tiny_recording, rec_copy])
    assert not os.path.exists(str(tmp_path / "x"))


def test_merge_validates_every_episode_before_writing(rec_copy, tiny_recording, tmp_path):
    rewrite(rec_copy, 2, actions=np.full((6, 3), np.nan, np.float32))
    with pytest.raises(data.RecordingError, match="episode_00002.npz"):
        data.merge(str(tmp_path / "m"), [tiny_recording, rec_copy])
    assert not os.path.exists(str(tmp_path / "m")) and not os.path.exists(str(tmp_path / "m.partial"))
