"""Bad requests and inputs, a row each: the exit code, a message naming the field or
file, and no earlier output changed or new output left behind."""

import json
import os
import shutil

import cv2
import numpy as np
import pytest

from dreamjax import data
from dreamjax.__main__ import main

SAMPLE = os.path.join(os.path.dirname(__file__), "..", "data", "sample_robot")


@pytest.fixture(scope="module")
def policy(tiny_run, eval_recording, tmp_path_factory):
    """A constant-forward policy run on the tiny model, with one offline result."""
    out = str(tmp_path_factory.mktemp("bad") / "constant")
    assert main(["learn", "--model", tiny_run, "--algo", "constant", "--out", out, "--quiet"]) == 0
    assert main(["evaluate", "--policy", out, "--trials", "2", "--data", eval_recording, "--quiet"]) == 0
    return out


def snapshot(root: str) -> dict:
    """{path: bytes} of every file under ``root`` (empty when it does not exist)."""
    out = {}
    for folder, _, files in os.walk(root):
        for f in files:
            out[os.path.join(folder, f)] = open(os.path.join(folder, f), "rb").read()
    return out


CASES = {
    "train-model with no epochs": (lambda t, p, r: ["train-model", "--recipe", "paper", "--data", r, "--out",
                                                    f"{t}/run", "--set", "train.epochs=0"], "train.epochs must be >= 1"),
    "train-model with negative epochs": (lambda t, p, r: ["train-model", "--data", r, "--out", f"{t}/run", "--set",
                                                          "train.epochs=-1"], "train.epochs must be >= 1"),
    "train-model with a negative weight": (lambda t, p, r: ["train-model", "--data", r, "--out", f"{t}/run", "--set",
                                                            "train.still_weight=-1"], "train.still_weight must be >= 0"),
    "train-model with a need unmet": (lambda t, p, r: ["train-model", "--data", r, "--out", f"{t}/run", "--set",
                                                       "train.rollout_steps=1"],
                                      "train.compose_weight=0.5 needs multi-step windows"),
    "collect at an odd image size": (lambda t, p, r: ["collect", "--out", f"{t}/rec", "--image-size", "65",
                                                      "--quiet"], "--image-size must be a power of two"),
    "import at image size 0": (lambda t, p, r: ["import-recording", "--frames", f"{SAMPLE}/frames", "--actions",
                                                f"{SAMPLE}/actions.csv", "--out", f"{t}/imp", "--image-size", "0"],
                               "--image-size must be a power of two"),
    "evaluate with no trials": (lambda t, p, r: ["evaluate", "--policy", p, "--trials", "0"], "--trials must be >= 1"),
    "evaluate with negative trials": (lambda t, p, r: ["evaluate", "--policy", p, "--mode", "online", "--trials", "-3"],
                                      "--trials must be >= 1"),
    "learn with the recipe set as a field": (lambda t, p, r: ["learn", "--model", p, "--out", f"{t}/x", "--set",
                                                              "recipe=approach"], "chosen with --recipe"),
}


@pytest.mark.parametrize("name", list(CASES))
def test_bad_requests_exit_2_name_the_field_and_change_nothing(name, policy, tiny_recording, tmp_path, capsys):
    argv, message = CASES[name]
    before = snapshot(policy), snapshot(tiny_recording)
    assert main(argv(str(tmp_path), policy, tiny_recording)) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err
    assert (snapshot(policy), snapshot(tiny_recording)) == before
    assert os.listdir(tmp_path) == []  # no run folder, recording or import left behind


def test_frames_import_in_natural_order(tmp_path, capsys):
    frames = tmp_path / "frames"
    frames.mkdir()
    for i in range(12):  # frame i is a flat grey of level 20 i
        cv2.imwrite(str(frames / f"frame_{i}.png"), np.full((40, 40, 3), 20 * i, np.uint8))
    actions = tmp_path / "actions.csv"
    actions.write_text("d_alpha_deg,d_v_cm,d_omega_deg\n" + "0,10,0\n" * 11)
    out = str(tmp_path / "imp")
    assert main(["import-recording", "--frames", str(frames), "--actions", str(actions), "--out", out,
                 "--image-size", "32"]) == 0
    images = np.load(data.episode_path(out, 0))["images"]
    assert [int(im.mean().round()) for im in images] == [20 * i for i in range(12)]
    assert data.natural_order(["f10", "f2", "f1"]) == ["f1", "f2", "f10"]
    printed = capsys.readouterr().out
    assert "12 frames in natural name order, frame_0.png to frame_11.png" in printed
    assert "converted every frame to 32x32 RGB from 12 at 40x40 3-channel" in printed


def test_frames_of_mixed_sizes_and_other_files_are_reported(tmp_path, capsys):
    frames = tmp_path / "frames"
    frames.mkdir()
    cv2.imwrite(str(frames / "a_0.png"), np.full((32, 32, 3), 50, np.uint8))
    cv2.imwrite(str(frames / "a_1.png"), np.full((48, 64), 90, np.uint8))  # grey, another size
    (frames / "notes.txt").write_text("not a frame")
    actions = tmp_path / "actions.csv"
    actions.write_text("d_alpha_deg,d_v_cm,d_omega_deg\n0,10,0\n")
    out = str(tmp_path / "imp")
    assert main(["import-recording", "--frames", str(frames), "--actions", str(actions), "--out", out,
                 "--image-size", "32"]) == 0
    printed = capsys.readouterr().out
    assert "skipped 1 file(s) that are not images: notes.txt" in printed
    assert "1 at 32x32 3-channel (first a_0.png); 1 at 64x48 grey (first a_1.png)" in printed
    notes = json.load(open(os.path.join(out, "manifest.json")))["sources"][0]["notes"]
    assert len(notes) == 3 and all(n in printed for n in notes)


def test_a_policy_is_bound_to_its_model_by_content(tiny_run, tiny_recording, eval_recording, tmp_path, capsys):
    from dreamjax.dream import train
    from tests.conftest import tiny_train_cfg

    root = tmp_path / "runs"
    root.mkdir()
    model, pol = str(root / "m"), str(root / "p")
    shutil.copytree(tiny_run, model)
    assert main(["learn", "--model", model, "--algo", "reinforce", "--out", pol, "--quiet", "--set",
                 "rl.iterations=1", "rl.batch=4", "rl.chunk=1", "hidden=4"]) == 0
    evaluate = ["--trials", "2", "--data", eval_recording, "--quiet"]
    moved = tmp_path / "elsewhere"
    shutil.move(str(root), str(moved))  # the policy and its model moved together
    assert main(["evaluate", "--policy", f"{moved}/p", *evaluate]) == 0
    assert main(["export", "--policy", f"{moved}/p", "--out", str(tmp_path / "a.npz")]) == 0
    copy = str(tmp_path / "copy")
    shutil.copytree(f"{moved}/m", copy)  # a byte-identical copy, named with --model
    shutil.rmtree(f"{moved}/m")
    capsys.readouterr()
    assert main(["evaluate", "--policy", f"{moved}/p", *evaluate]) == 2
    assert "name it with --model" in capsys.readouterr().err
    assert main(["evaluate", "--policy", f"{moved}/p", "--model", copy, *evaluate]) == 0
    train.train(f"{moved}/m", tiny_train_cfg(tiny_recording, "train.epochs=1", "seed=1"), progress=False)
    before = snapshot(f"{moved}/p")
    for argv in (["evaluate", "--policy", f"{moved}/p", *evaluate],
                 ["export", "--policy", f"{moved}/p", "--out", str(tmp_path / "b.npz")],
                 ["export", "--policy", f"{moved}/p", "--model", f"{moved}/m", "--out", str(tmp_path / "b.npz")]):
        assert main(argv) == 2
        err = capsys.readouterr().err
        assert "is not the model" in err and "digest is" in err and "policy's model had" in err
    assert snapshot(f"{moved}/p") == before and not os.path.exists(tmp_path / "b.npz")
    assert main(["export", "--policy", f"{moved}/p", "--model", copy, "--out", str(tmp_path / "c.npz")]) == 0


@pytest.mark.parametrize("damage", ["truncate", "zero"])
def test_a_damaged_checkpoint_is_named_as_damaged(tiny_run, tmp_path, capsys, damage):
    run = str(tmp_path / "m")
    shutil.copytree(tiny_run, run)
    state = json.load(open(os.path.join(run, "state.json")))
    folder = os.path.join(run, state["checkpoint"], "params")
    files = [os.path.join(r, f) for r, _, fs in os.walk(folder) for f in fs if os.sep + "d" + os.sep in
             os.path.join(r, f)]
    biggest = max(files, key=os.path.getsize)
    size = os.path.getsize(biggest)
    with open(biggest, "r+b") as f:
        if damage == "truncate":
            f.truncate(size // 3)
        else:
            f.write(bytes(size))
    assert main(["evaluate-model", "--model", run]) == 2
    err = capsys.readouterr().err
    assert f"{folder}: the checkpoint is damaged" in err and "Traceback" not in err and len(err) < 800
