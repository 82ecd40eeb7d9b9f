import json
import os
import subprocess
import sys

import cv2
import pytest

from dreamjax.__main__ import build_parser, main
from tests.conftest import SAMPLE

STAGES = ["collect", "import-recording", "show", "train-model", "evaluate-model", "dream", "bench"]


def test_every_stage_has_help():
    out = subprocess.run([sys.executable, "-m", "dreamjax", "--help"], capture_output=True, text=True, check=True)
    for stage in STAGES:
        assert stage in out.stdout
    for stage in STAGES:
        with pytest.raises(SystemExit) as e:
            build_parser().parse_args([stage, "--help"])
        assert e.value.code == 0


def test_readme_flow_import_then_show(tmp_path, capsys):
    out = str(tmp_path / "myrobot")
    assert main(["import-recording", "--frames", os.path.join(SAMPLE, "frames"),
                 "--actions", os.path.join(SAMPLE, "actions.csv"), "--poses", os.path.join(SAMPLE, "poses.csv"),
                 "--goal", os.path.join(SAMPLE, "goal.csv"), "--out", out]) == 0
    png = str(tmp_path / "robot.png")
    assert main(["show", out, "--out", png]) == 0
    img = cv2.imread(png)
    assert img is not None and img.shape[0] > 100 and img.shape[1] > 600


def test_collect_and_show_a_small_office(tmp_path, capsys):
    out = str(tmp_path / "office")
    assert main(["collect", "--out", out, "--episodes", "2", "--steps", "4", "--image-size", "32",
                 "--near-fraction", "0.5", "--far-fraction", "0.5", "--far-gap", "1,2.5", "--workers", "1",
                 "--quiet"]) == 0
    printed = capsys.readouterr().out
    assert "frames/s" in printed and "goal frames" in printed
    assert json.load(open(os.path.join(out, "manifest.json")))["settings"]["far_gap"] == [1.0, 2.5]
    png = str(tmp_path / "office.png")
    assert main(["show", out, "--out", png, "--episodes", "2", "--frames", "5"]) == 0
    assert cv2.imread(png).shape[1] > 500


def test_bad_input_is_an_error_message_not_a_traceback(tmp_path, capsys):
    assert main(["show", str(tmp_path / "none"), "--out", str(tmp_path / "x.png")]) == 2
    assert "error: " in capsys.readouterr().err
    assert main(["collect", "--out", str(tmp_path / "o"), "--targets", "nosuchthing", "--quiet"]) == 2
    assert "unknown target 'nosuchthing'" in capsys.readouterr().err
    assert main(["collect", "--out", str(tmp_path / "o"), "--far-gap", "2,1", "--quiet"]) == 2
    assert "far_gap must be two distances 0 <= lo < hi in metres, got [2.0, 1.0]" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["collect", "--out", str(tmp_path / "o"), "--far-gap", "3m"])
    assert "give two distances in metres as LO,HI, got '3m'" in capsys.readouterr().err
    assert not os.path.exists(tmp_path / "o")
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not a zip")
    for weights in (str(tmp_path / "none.npz"), str(bad)):
        assert main(["collect", "--out", str(tmp_path / "o"), "--policy", weights, "--quiet"]) == 2
        assert os.path.splitext(weights)[0] in capsys.readouterr().err  # the weights or their .json
    assert main(["collect", "--out", str(tmp_path / "o"), "--policy-share", "1.5", "--quiet"]) == 2
    assert "policy_share must be in [0, 1], got 1.5" in capsys.readouterr().err
    assert main(["merge", "--out", str(tmp_path / "m"), str(tmp_path / "none"), str(tmp_path / "none")]) == 2
    assert "recording folder not found" in capsys.readouterr().err
    assert not os.path.exists(tmp_path / "o") and not os.path.exists(tmp_path / "m")


def test_evaluate_model_and_dream_on_a_trained_run(tiny_run, tmp_path, capsys):
    out = str(tmp_path / "m.json")
    assert main(["evaluate-model", "--model", tiny_run, "--json", out]) == 0
    printed = capsys.readouterr().out
    for key in ("D1", "D2", "recon_mse", "goal_precision", "goal_recall"):
        assert key in printed
    m = json.load(open(out))
    assert m["D1"] > 0 and m["D2"] > 0 and 0 < m["recon_mse"] < 1 and m["evaluated_on"] == "the run's validation episodes"
    assert "plans" not in m and "target_head" not in m  # a model without P
    views = m["dream_views"]  # 6-step episodes: windows of 1, 2 and 4 pairs
    assert list(views) == ["1", "2", "4"] and "dreamed views" in printed and "whole view" in printed
    for r in views.values():
        assert 0 < r["recon"] < 1 and 0 < r["dream"] < 1 and 0 < r["mean"] < 1 and r["windows"] > 0
    png = str(tmp_path / "dreams.png")
    assert main(["dream", "--model", tiny_run, "--out", png, "--steps", "4", "--rows", "2"]) == 0
    img = cv2.imread(png)
    assert img.shape[0] > 4 * 32 and img.shape[1] > 5 * 64
    capsys.readouterr()
    bad = str(tmp_path / "bad.png")
    assert main(["dream", "--model", tiny_run, "--out", bad, "--steps", "4", "--episode", "99"]) == 2
    assert "no episode 99" in capsys.readouterr().err and not os.path.exists(bad)


def test_evaluate_model_scores_the_target_head_on_another_recording(tiny_head_run, seg_recording, tmp_path, capsys):
    out = str(tmp_path / "m.json")
    assert main(["evaluate-model", "--model", tiny_head_run, "--data", seg_recording, "--json", out]) == 0
    assert "target head: P's position error, median" in capsys.readouterr().out
    head = json.load(open(out))["target_head"]
    assert head["frames"] > head["in_view_frames"] > 0 and head["position_error_median_m"] > 0
    assert 0 <= head["view_accuracy"] <= 1 and 0 <= head["view_recall"] <= 1


def test_evaluate_model_smoothness_moves_from_the_same_pose(tiny_run, tmp_path, capsys):
    import jax.numpy as jnp
    import numpy as np

    from dreamjax.diagnose import smoothness
    from dreamjax.dream import train
    from dreamjax.evaluate import online
    from dreamjax.world import office

    out = str(tmp_path / "m.json")
    assert main(["evaluate-model", "--model", tiny_run, "--smoothness", "2", "--json", out]) == 0
    assert "D1 of f" in capsys.readouterr().out
    ps = json.load(open(out))["pose_sensitivity"]
    assert list(ps) == [n for n, _ in smoothness.POSE_MOVES] + ["another start"]
    assert ps["still"] == {"state_change_l1": 0.0, "D1": None}  # the same pose renders the same frame
    assert all(ps[n]["state_change_l1"] > 0 and ps[n]["D1"] > 0 for n, _ in smoothness.POSE_MOVES[1:])
    model, params, _ = train.load_run(tiny_run)
    with office.OfficeWorld(image_size=model.cfg.image_size) as world:
        first = [online.start(world, np.random.default_rng(np.random.SeedSequence([0, i]))).image for i in (0, 1)]
    s = model.state(params, np.stack(first))
    assert ps["another start"]["state_change_l1"] == pytest.approx(float(jnp.abs(s[1] - s[0]).sum()), rel=1e-4)
    one = smoothness.pose_sensitivity(model, params, starts=1, seed=3)["turn 5 deg"]
    with office.OfficeWorld(image_size=model.cfg.image_size) as world:
        before = online.start(world, np.random.default_rng(np.random.SeedSequence([3, 0])))
        after = world.step(np.array([5.0, 0.0, 0.0]))
    s0, s1 = model.state(params, before.image[None]), model.state(params, after.image[None])
    f = model.step(params, s0, jnp.asarray([[5.0, 0.0, 0.0]]))
    assert one["state_change_l1"] == pytest.approx(float(jnp.abs(s1 - s0).sum()), rel=1e-5)
    assert one["D1"] == pytest.approx(float(jnp.abs(f - s1).sum() / jnp.abs(s1 - s0).sum()), rel=1e-4)
    assert main(["evaluate-model", "--model", tiny_run, "--smoothness", "-1"]) == 2
    assert "--smoothness takes a number" in capsys.readouterr().err


def test_evaluate_model_compares_the_dreamed_plans(tiny_run, eval_recording, tmp_path, capsys):
    out = str(tmp_path / "m.json")
    png = str(tmp_path / "turns.png")
    assert main(["evaluate-model", "--model", tiny_run, "--plans", eval_recording, "--json", out,
                 "--plans-picture", png]) == 0
    printed = capsys.readouterr().out
    img = cv2.imread(png)
    assert img.shape[0] > 3 * 2 * 2 * 32 and img.shape[1] > 13 * 32  # 3 starts x 2 turns x (real, dream), 13 steps
    assert "oracle margin" in printed and "bearing probe: R^2" in printed and "turn sweep" in printed
    assert "goal recall: 1 steps ahead" in printed and "by the target's distance at the start: " in printed
    assert "still plan: dreamed goal rate" in printed
    plans = json.load(open(out))["plans"]
    assert plans["data"] == eval_recording
    assert set(plans) >= {"constant", "oracle", "still", "oracle_margin", "starts", "turn_sweep"}
    probe = plans["bearing_probe"]
    assert probe["fit_starts"] > 0 and probe["test_starts"] == plans["starts"] and 0 <= probe["sign_accuracy"] <= 1
    assert set(probe["dream"]) == {"1", "4", "8"} and "where the target is in view: step 1 R^2" in printed
    assert main(["evaluate-model", "--model", tiny_run, "--plans", str(tmp_path / "none")]) == 2
    assert "not found" in capsys.readouterr().err
    assert main(["evaluate-model", "--model", tiny_run, "--plans-picture", png]) == 2
    assert "give --plans" in capsys.readouterr().err


def test_train_model_cli_errors(tmp_path, capsys):
    assert main(["train-model", "--out", str(tmp_path / "r"), "--data", str(tmp_path / "none")]) == 2
    assert "recording folder not found" in capsys.readouterr().err
    assert main(["evaluate-model", "--model", str(tmp_path / "nothing")]) == 2
    assert "config.json not found" in capsys.readouterr().err
    assert main(["train-model", "--out", str(tmp_path / "r"), "--data", "x", "--set", "train.epoch=1"]) == 2
    assert "unknown config field 'train.epoch'" in capsys.readouterr().err


def test_train_model_resume_takes_only_transition_epochs(tiny_run, tmp_path, capsys):
    import json
    import shutil

    run = str(tmp_path / "run")
    shutil.copytree(tiny_run, run)
    assert main(["train-model", "--out", run, "--resume", "--set", "train.lr=0.5"]) == 2
    assert "no --set but train.transition_epochs=N" in capsys.readouterr().err
    assert main(["train-model", "--out", run, "--resume", "--quiet", "--set", "train.transition_epochs=1"]) == 0
    assert "trained 3 epochs" in capsys.readouterr().out
    assert [e["transition_only"] for e in json.load(open(f"{run}/metrics.json"))["epochs"]] == [False, False, True]
