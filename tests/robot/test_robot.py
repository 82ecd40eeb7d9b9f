import csv
import dataclasses
import json
import os
import shutil
import subprocess
import sys

import numpy as np
import pytest

from dreamjax import data
from dreamjax.__main__ import main as dreamjax_main
from dreamjax.dream import rollout as R
from dreamjax.errors import StageError
from dreamjax.evaluate import online
from dreamjax.learn import policy as P
from dreamjax.learn import run
from dreamjax.robot import FrameError, Policy, PolicyFileError
from dreamjax.robot.__main__ import main as robot_main

from tests.conftest import REPO, SAMPLE

SMALL = ["rl.iterations=2", "rl.chunk=2", "rl.batch=8", "rl.horizon=4"]


def learn(tiny_run, out, *extra):
    cfg = run.C.apply_overrides(run.LearnConfig(model=tiny_run, algo="reinforce"), SMALL + list(extra))
    run.learn(out, cfg, progress=False)
    return out


@pytest.fixture(scope="module")
def exported(tiny_run, tmp_path_factory):
    root = tmp_path_factory.mktemp("export")
    pol = learn(tiny_run, str(root / "pol"), "hidden=8")
    npz = str(root / "policy.npz")
    assert dreamjax_main(["export", "--policy", pol, "--model", tiny_run, "--out", npz]) == 0
    return pol, npz


def copy_export(npz, folder):
    os.makedirs(folder, exist_ok=True)
    out = os.path.join(folder, "policy.npz")
    shutil.copy(npz, out)
    shutil.copy(npz[:-4] + ".json", out[:-4] + ".json")
    return out


def test_json_describes_the_export(exported):
    _, npz = exported
    meta = json.load(open(npz[:-4] + ".json"))
    assert meta["schema_version"] == 3 and meta["input"]["size"] == 32
    assert meta["reach_m"] == 0.0 and "target" not in meta["networks"]
    assert meta["actions"]["names"] == ["d_alpha_deg", "d_v_cm", "d_omega_deg"]
    assert meta["arrays"]["policy/conv_0/kernel"] == [2, 2, 8, 8]
    assert "encoder/log_var/kernel" not in meta["arrays"] and meta["goal_threshold"] == 0.5
    assert meta["source"]["policy_checkpoint"] == "checkpoints/update_0002"


def test_parity_with_flax_on_random_and_recorded_frames(exported, tiny_recording):
    pol, npz = exported
    _, model, mparams, _, actor = run.load_policy(pol)
    robot = Policy.load(npz)
    rec = data.load(tiny_recording)
    images = np.concatenate([rec.images[:10], np.random.default_rng(0).integers(0, 256, (10, 32, 32, 3), np.uint8)])
    s = np.asarray(model.state(mparams, images))
    x = images.astype(np.float32) / 255.0
    np.testing.assert_allclose(robot.state(x), s, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(np.tanh(robot.mean(robot.state(x))), np.tanh(P.mean(actor, s)), atol=1e-5)
    a, g = robot.forward(x)
    np.testing.assert_allclose(a, P.squash(P.mean(actor, s)), rtol=1e-5, atol=1e-4)
    np.testing.assert_allclose(g, model.goal_prob(mparams, s), atol=1e-5)
    # act() on a BGR camera frame equals forward() on the RGB image
    a0, g0 = robot.act(images[0][..., ::-1].copy())
    np.testing.assert_allclose(a0, a[0], atol=1e-5)
    assert robot.act(images[0], rgb=True)[1] == pytest.approx(g0)


def test_frames_of_any_size_and_sampling(exported):
    robot = Policy.load(exported[1])
    frame = np.random.default_rng(1).integers(0, 256, (75, 100, 3), np.uint8)
    a, g = robot.act(frame)
    assert a.shape == (3,) and 0.0 <= g <= 1.0
    assert np.all(a >= [-30, 0, -30]) and np.all(a <= [30, 20, 30])
    s1 = robot.act(frame, sample=True, rng=np.random.default_rng(5))[0]
    s2 = robot.act(frame, sample=True, rng=np.random.default_rng(5))[0]
    np.testing.assert_array_equal(s1, s2)
    assert not np.allclose(s1, a)


def test_bad_frames_are_clear_errors(exported):
    robot = Policy.load(exported[1])
    with pytest.raises(FrameError, match="dtype is float32"):
        robot.act(np.zeros((32, 32, 3), np.float32))
    with pytest.raises(FrameError, match=r"shape is \(32, 32, 4\)"):
        robot.act(np.zeros((32, 32, 4), np.uint8))
    with pytest.raises(FrameError, match=r"shape is \(32, 32\)"):
        robot.act(np.zeros((32, 32), np.uint8))
    with pytest.raises(FrameError, match="empty frame"):
        robot.act(np.zeros((0, 32, 3), np.uint8))


def test_bad_weights_files_are_clear_errors(exported, tiny_run, tmp_path):
    pol, npz = exported
    # wrong schema version
    p = copy_export(npz, tmp_path / "version")
    meta = json.load(open(p[:-4] + ".json"))
    meta["schema_version"] = 99
    json.dump(meta, open(p[:-4] + ".json", "w"))
    with pytest.raises(PolicyFileError, match="schema version 99"):
        Policy.load(p)
    # missing array / wrong shape (the npz rewritten, its fingerprint kept)
    arrays = dict(np.load(npz))
    for name, change, message in (("missing", lambda a: a.pop("reward/conv_1/bias"), r"missing array\(s\) \['reward/conv_1/bias'\]"),
                                  ("shape", lambda a: a.update({"policy/conv_1/kernel": np.zeros((1, 1, 8, 2), np.float32)}),
                                   r"policy/conv_1/kernel has shape \(1, 1, 8, 2\), expected \(1, 1, 8, 3\)"),
                                  ("dtype", lambda a: a.update({"policy/log_std": np.zeros(3, np.float64)}),
                                   "dtype float64, expected float32")):
        p = copy_export(npz, tmp_path / name)
        bad = dict(arrays)
        change(bad)
        np.savez(p, **bad)
        with pytest.raises(PolicyFileError, match=message):
            Policy.load(p)
    # foreign architecture: weights of another export (hidden width 4) beside this json
    other = learn(tiny_run, str(tmp_path / "other_pol"), "hidden=4")
    q = str(tmp_path / "other" / "policy.npz")
    dreamjax_main(["export", "--policy", other, "--out", q])
    p = copy_export(npz, tmp_path / "foreign")
    shutil.copy(q, p)
    with pytest.raises(PolicyFileError, match="different exports"):
        Policy.load(p)
    # truncated weights; missing json; json edited by hand
    p = copy_export(npz, tmp_path / "truncated")
    with open(p, "r+b") as f:
        f.truncate(os.path.getsize(p) // 2)
    with pytest.raises(PolicyFileError, match="corrupt or truncated"):
        Policy.load(p)
    p = copy_export(npz, tmp_path / "nojson")
    os.remove(p[:-4] + ".json")
    with pytest.raises(PolicyFileError, match="policy.json not found"):
        Policy.load(p)
    p = copy_export(npz, tmp_path / "edited")
    meta = json.load(open(p[:-4] + ".json"))
    meta["arrays"]["policy/conv_1/kernel"] = [1, 1, 8, 4]
    json.dump(meta, open(p[:-4] + ".json", "w"))
    with pytest.raises(PolicyFileError, match="fingerprint does not match"):
        Policy.load(p)


@pytest.fixture(scope="module")
def reach_export(tiny_head_run, tiny_recording, tmp_path_factory):
    """A policy learned with ``reach`` 2d and ``stop`` d on the tiny model with the
    target head, d the mean distance at which P puts the target on the recorded frames
    (means, not medians, so that no frame sits on a threshold); exported: the robot
    stops by ``stop``'s d, not by the dream's.
    (policy run, npz, d, frames, the shift of P's in-view bias that puts some of the
    frames in view: the tiny model's logits are all negative)."""
    from dreamjax.dream import train

    model, mparams, _ = train.load_run(tiny_head_run)
    images = data.load(tiny_recording).images
    p, view = model.target_read(mparams, model.state(mparams, images))
    d = float(np.mean(np.linalg.norm(np.asarray(p), axis=1) * R.TARGET_SCALE_M))
    root = tmp_path_factory.mktemp("reach")
    pol = learn(tiny_head_run, str(root / "pol"), "hidden=8", f"reach={2 * d}", f"stop={d}")
    npz = str(root / "policy.npz")
    assert dreamjax_main(["export", "--policy", pol, "--out", npz]) == 0
    return pol, npz, d, images, -float(np.mean(np.asarray(view)))


def test_a_reach_policy_stops_where_the_target_head_agrees_on_the_robot(reach_export, tmp_path):
    """reach d: the export carries P and d, and the robot's goal probability is H's
    only where P puts the target in view within d metres, as JAX's agreed_goal and the
    online decider (float64: to 1e-12)."""
    pol, npz, d, images, shift = reach_export
    meta = json.load(open(npz[:-4] + ".json"))
    assert meta["reach_m"] == d and meta["target_scale_m"] == R.TARGET_SCALE_M
    assert meta["networks"]["target"][0]["op"] == "dense" and "target/fc/kernel" in meta["arrays"]
    _, model, mparams, _, actor = run.load_policy(pol)
    head = mparams["target_head"]["fc"]
    mparams = {**mparams, "target_head": {"fc": {**head, "bias": head["bias"].at[2].add(shift)}}}
    robot, wide = Policy.load(npz), Policy.load(npz, dtype=np.float64)
    for r in (robot, wide):
        r.arrays["target/fc/bias"] = r.arrays["target/fc/bias"] + np.array([0, 0, shift], r.dtype)
    s = model.state(mparams, images)
    h = np.asarray(model.goal_prob(mparams, s))
    want = np.asarray(R.agreed_goal(model, mparams, s, model.goal_prob(mparams, s), d))
    _, g = robot.forward(images.astype(np.float32) / 255.0)
    np.testing.assert_allclose(g, want, atol=1e-5)
    assert (want == 0).any() and (want == h).any() and (h > 0).all()  # P agrees on some frames, not on others
    decide = online.jax_decider(model, mparams, P.deterministic, actor, precision="float64", reach=d)
    for image, w in zip(images, want):
        (a, g), (b, k) = decide(0, image), wide.act(image, rgb=True)
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-9)
        assert abs(g - k) < 1e-12 and (g == 0) == (w == 0)
    for change, message in ((lambda m: m.update(reach_m=-1.0), "reach_m must be a number >= 0"),
                            (lambda m: m["networks"].pop("target"), "needs the target head")):
        p = copy_export(npz, tmp_path / message.split()[0])
        bad = json.load(open(p[:-4] + ".json"))
        change(bad)
        json.dump(bad, open(p[:-4] + ".json", "w"))
        with pytest.raises(PolicyFileError, match=message):
            Policy.load(p)


def test_export_errors(tiny_run, tmp_path, exported):
    const = str(tmp_path / "const")
    run.learn(const, run.LearnConfig(model=tiny_run, algo="constant"), progress=False)
    with pytest.raises(StageError, match="no network to export"):
        run_export(const, str(tmp_path / "c.npz"))
    with pytest.raises(StageError, match="is .* a train-model output folder"):
        run_export(exported[0], str(tmp_path / "m.npz"), model=str(tmp_path))  # not a model at all


def run_export(policy, out, model=None):
    from dreamjax import export

    return export.export(policy, out, model_run=model)


def test_the_robot_module_imports_no_jax(exported):
    code = ("import sys, numpy as np; from dreamjax.robot import Policy; p = Policy.load(sys.argv[1]); "
            "p.act(np.zeros((48, 64, 3), np.uint8)); "
            "print([m for m in ('jax', 'flax', 'optax', 'orbax', 'evosax', 'pybullet') "
            "if any(k == m or k.startswith(m + '.') for k in sys.modules)])")
    out = subprocess.run([sys.executable, "-c", code, exported[1]], capture_output=True, text=True, cwd=REPO)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]"


def test_csv_dry_run_on_the_sample_recording(exported, tmp_path, capsys):
    out = str(tmp_path / "actions.csv")
    assert robot_main(["--weights", exported[1], "--frames", os.path.join(SAMPLE, "frames"), "--out", out]) == 0
    rows = list(csv.DictReader(open(out)))
    assert len(rows) == len(os.listdir(os.path.join(SAMPLE, "frames")))
    robot = Policy.load(exported[1])
    import cv2

    first = cv2.imread(os.path.join(SAMPLE, "frames", rows[0]["frame"]))
    a, g = robot.act(first)
    assert float(rows[0]["d_alpha_deg"]) == pytest.approx(a[0], abs=1e-4)
    assert float(rows[0]["goal_prob"]) == pytest.approx(g, abs=1e-4)
    assert robot_main(["--weights", str(tmp_path / "none.npz"), "--frames", SAMPLE]) == 2
    assert "not found" in capsys.readouterr().err


def test_a_failed_dry_run_keeps_the_earlier_csv(exported, tmp_path, capsys):
    import cv2

    frames = tmp_path / "frames"
    frames.mkdir()
    for i in (1, 2, 10):
        cv2.imwrite(str(frames / f"f_{i}.png"), np.full((24, 24, 3), 20 * i, np.uint8))
    out = tmp_path / "actions.csv"
    assert robot_main(["--weights", exported[1], "--frames", str(frames), "--out", str(out)]) == 0
    assert [r["frame"] for r in csv.DictReader(open(out))] == ["f_1.png", "f_2.png", "f_10.png"]  # natural order
    before = out.read_bytes()
    (frames / "f_3.png").write_bytes(b"not an image")
    assert robot_main(["--weights", exported[1], "--frames", str(frames), "--out", str(out)]) == 2
    assert "f_3.png: could not decode the image" in capsys.readouterr().err
    assert out.read_bytes() == before and sorted(os.listdir(tmp_path)) == ["actions.csv", "frames"]
    assert os.stat(out).st_mode & 0o777 == 0o666 & ~_umask()


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def test_an_input_size_that_does_not_fit_the_arrays_names_the_field(exported, tmp_path):
    p = copy_export(exported[1], tmp_path / "size")
    meta = json.load(open(p[:-4] + ".json"))
    for size, message in ((4, "input.size = 4 does not fit the arrays"), (0, "input.size must be a whole number"),
                          ("64", "input.size must be a whole number")):
        meta["input"]["size"] = size
        json.dump(meta, open(p[:-4] + ".json", "w"))
        with pytest.raises(PolicyFileError, match=message) as e:
            Policy.load(p)
        assert p[:-4] + ".json" in str(e.value)


def test_bench_runs_single_threaded(exported):
    out = subprocess.run([sys.executable, "-m", "dreamjax.robot", "--weights", exported[1], "--bench",
                          "--bench-frames", "50"], capture_output=True, text=True, cwd=REPO)
    assert out.returncode == 0, out.stderr
    assert "frames/s single-threaded" in out.stdout


def test_online_through_the_export_matches_the_jax_path(exported):
    """In float64 both loops compute the same function to ~1e-12, so every trial takes
    the same actions and poses (and approach stops at the same step); in float32 they
    agree to round-off and may part ways. Avoid never stops early, so its trials are
    sure to take steps whatever the tiny model's goal detector says."""
    pol, npz = exported
    _, model, mparams, policy, actor = run.load_policy(pol)
    for task in ("approach", "avoid"):
        kw = dict(task=task, trials=3, seed=4, targets=("duck", "mug"), image_size=32, horizon=6, progress=False)
        via_jax = online.evaluate(online.jax_decider(model, mparams, policy, actor, precision="float64"), **kw)
        via_numpy = online.evaluate(online.export_decider(npz, precision="float64"), **kw)
        assert via_jax["success_rate"] == via_numpy["success_rate"]
        for a, b in zip(via_jax["per_trial"], via_numpy["per_trial"]):
            assert (a["steps"], a["success"], a["stopped_by_goal"]) == (b["steps"], b["success"], b["stopped_by_goal"])
            assert a["actions"] == b["actions"] and a["poses"] == b["poses"]
    assert sum(t["steps"] for t in via_jax["per_trial"]) == 3 * 6  # avoid: every step taken
    f32 = online.evaluate(online.export_decider(npz), **kw)
    for a, b in zip(f32["per_trial"], via_numpy["per_trial"]):
        np.testing.assert_allclose(a["actions"][:1], b["actions"][:1], atol=1e-3)


def test_float64_parity_with_flax(exported, tiny_recording):
    pol, npz = exported
    _, model, mparams, _, actor = run.load_policy(pol)
    images = data.load(tiny_recording).images[:4]
    decide = online.jax_decider(model, mparams, P.deterministic, actor, precision="float64")
    robot = Policy.load(npz, dtype=np.float64)
    for image in images:
        (a, g), (b, h) = decide(0, image), robot.act(image, rgb=True)
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-9)
        assert abs(g - h) < 1e-12


def test_precision_is_checked(exported):
    with pytest.raises(ValueError, match="precision"):
        online.export_decider(exported[1], precision="float16")
    with pytest.raises(ValueError, match="dtype"):
        Policy.load(exported[1], dtype=np.int32)


def test_an_anti_aliased_encoder_runs_the_same_on_the_robot():
    from dreamjax import export
    from dreamjax.model.dreaming import DreamingModel, ModelConfig
    from dreamjax.rng import make_key
    from dreamjax.robot import policy as robot

    cfg = ModelConfig(image_size=32, state_channels=8, encoder_channels=(4, 8, 8), decoder_channels=(8, 8, 4, 3),
                      transition_channels=(16, 16, 8), anti_alias=True)
    model = DreamingModel(cfg)
    mparams = model.init(make_key(0))
    nets = export.networks(cfg)
    assert [layer.get("blur", False) for layer in nets["encoder"]] == [True, True, True, False]
    plain = export.networks(dataclasses.replace(cfg, anti_alias=False))
    assert robot.fingerprint(nets, {}) != robot.fingerprint(plain, {})  # an old reader's weights cannot pass
    arrays = export.flat_arrays(mparams, P.init_actor(make_key(1), cfg.state_shape(), hidden=4))
    images = np.random.default_rng(2).integers(0, 256, (3, 32, 32, 3), np.uint8)
    s = robot.run_layers(nets["encoder"], arrays, "encoder", images.astype(np.float32) / 255.0)
    np.testing.assert_allclose(s, np.asarray(model.state(mparams, images)), rtol=1e-5, atol=1e-5)
    without = robot.run_layers(plain["encoder"], arrays, "encoder", images.astype(np.float32) / 255.0)
    assert np.abs(without - s).max() > 1e-3  # the blur is there and matters
