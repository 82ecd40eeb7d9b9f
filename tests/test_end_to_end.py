"""Every stage once through the command line, on a tiny approach-recipe config."""

import csv
import json
import os
import subprocess
import sys

import numpy as np

from dreamjax.__main__ import main
from dreamjax.robot import Policy
from tests.conftest import TINY_MODEL

SAMPLE_FRAMES = os.path.join(os.path.dirname(__file__), "..", "data", "sample_robot", "frames")


def test_every_stage_end_to_end(tmp_path, capsys):
    rec, held, model, policy, npz = (str(tmp_path / n) for n in ("rec", "held", "model", "policy", "policy.npz"))
    assert main(["collect", "--recipe", "approach", "--out", rec, "--episodes", "4", "--steps", "9", "--image-size",
                 "32", "--targets", "duck,mug", "--workers", "1", "--quiet"]) == 0
    manifest = json.load(open(os.path.join(rec, "manifest.json")))
    assert manifest["episodes"] == 4 and manifest["complete"] and manifest["settings"]["segmentation"] is True
    assert manifest["settings"]["far_fraction"] == 0.5  # the recipe's, under the options given
    assert main(["collect", "--recipe", "paper", "--out", held, "--episodes", "3", "--steps", "6", "--image-size",
                 "32", "--targets", "duck,mug", "--near-fraction", "0", "--seed", "2", "--workers", "1", "--quiet"]) == 0

    assert main(["train-model", "--recipe", "approach", "--data", rec, "--out", model, "--quiet", "--set",
                 *TINY_MODEL, "train.epochs=1", "train.transition_epochs=1", "train.lr_decay_every=1"]) == 0
    saved = json.load(open(os.path.join(model, "config.json")))["config"]
    assert saved["recipe"] == "approach" and saved["train"]["rollout_steps"] == 8 and saved["train"]["batch"] == 4
    assert json.load(open(os.path.join(model, "state.json")))["epoch"] == 2

    # learn takes the model's recipe: actor-critic from real starts, dreamed goals where P agrees within
    # 0.6 m, a stop where it acts within 0.5 m
    assert main(["learn", "--model", model, "--out", policy, "--quiet", "--set", "rl.iterations=2", "rl.batch=8",
                 "rl.chunk=1", "hidden=4"]) == 0
    lcfg = json.load(open(os.path.join(policy, "config.json")))["config"]
    learned = (lcfg["recipe"], lcfg["algo"], lcfg["starts"], lcfg["reach"], lcfg["stop"])
    assert learned == ("approach", "actor-critic", "real", 0.6, 0.5)
    assert json.load(open(os.path.join(policy, "state.json")))["updates"] == 2

    assert main(["evaluate", "--policy", policy, "--mode", "offline", "--trials", "4", "--data", held,
                 "--quiet"]) == 0
    assert main(["evaluate", "--policy", policy, "--mode", "online", "--trials", "2", "--quiet"]) == 0
    capsys.readouterr()
    offline = json.load(open(os.path.join(policy, "eval_offline_approach_held.json")))
    online = json.load(open(os.path.join(policy, "eval_online_approach_seen.json")))
    assert offline["trials"] == 4 and online["trials"] == 2 and 0 <= online["success_rate"] <= 1
    assert os.path.getsize(os.path.join(policy, "eval_online_approach_seen.png")) > 0

    assert main(["export", "--policy", policy, "--out", npz]) == 0
    meta = json.load(open(os.path.join(tmp_path, "policy.json")))
    assert meta["reach_m"] == 0.5 and "target" in meta["networks"]

    out_csv = str(tmp_path / "actions.csv")
    code = ("import sys; from dreamjax.robot.__main__ import main; r = main(sys.argv[1:]); "
            "assert not any(m in sys.modules for m in ('jax', 'flax', 'optax')), 'the robot loaded JAX'; sys.exit(r)")
    done = subprocess.run([sys.executable, "-c", code, "--weights", npz, "--frames", SAMPLE_FRAMES, "--out", out_csv],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    rows = list(csv.DictReader(open(out_csv)))
    assert len(rows) == len(os.listdir(SAMPLE_FRAMES))
    acts = np.array([[float(r["d_alpha_deg"]), float(r["d_v_cm"]), float(r["d_omega_deg"])] for r in rows])
    assert np.all(np.abs(acts[:, [0, 2]]) <= 30) and np.all((acts[:, 1] >= 0) & (acts[:, 1] <= 20))

    # a second round: the exported policy drives a recording, merged beside the first
    round2, both = str(tmp_path / "round2"), str(tmp_path / "both")
    assert main(["collect", "--recipe", "approach", "--out", round2, "--episodes", "2", "--steps", "9", "--image-size",
                 "32", "--targets", "duck,mug", "--seed", "3", "--policy", npz, "--policy-share", "1",
                 "--quiet"]) == 0
    driven = json.load(open(os.path.join(round2, "manifest.json")))
    assert driven["settings"]["policy"] == npz and driven["stats"]["workers"] == 1
    with np.load(os.path.join(round2, "episode_00000.npz")) as ep:
        assert np.allclose(ep["actions"][0], Policy.load(npz).act(ep["images"][0], rgb=True)[0], atol=1e-4)
    assert main(["merge", "--out", both, rec, round2]) == 0
    assert "both: 6 episodes from" in capsys.readouterr().out
    assert json.load(open(os.path.join(both, "manifest.json")))["episodes"] == 6
