"""The main job on a tiny recipe: every stage, the summary, reuse on a rerun, Ctrl-C."""

import dataclasses
import json
import os

import pytest

from dreamjax import quickstart, recipes
from dreamjax.__main__ import main
from tests.conftest import TINY_MODEL

TINY = recipes.Recipe(
    name="tiny", summary="the approach pipeline at test size", doc="for tests only",
    collect={**recipes.APPROACH.collect, "episodes": 4, "steps": 9, "image_size": 32, "targets": ("duck", "mug")},
    model={**recipes.APPROACH.model, **{k: json.loads(v) for k, v in (o.split("=") for o in TINY_MODEL)},
           "train.epochs": 1,
           "train.transition_epochs": 1, "train.rollout_steps": 3, "train.lr_decay_every": 1},
    learn={**recipes.APPROACH.learn, "rl.iterations": 2, "rl.batch": 8, "rl.chunk": 1, "hidden": 4},
    evaluate={"offline_trials": 3, "online_trials": 2, "eval_episodes": 6, "eval_steps": 4},
)


@pytest.fixture()
def tiny_recipe(monkeypatch):
    monkeypatch.setitem(recipes.RECIPES, "tiny", TINY)
    monkeypatch.setattr(quickstart, "ROBOT_TRIALS", 1)
    monkeypatch.setattr(quickstart, "DREAM_STEPS", 3)


def test_quickstart_runs_every_stage_and_reuses_them(tiny_recipe, tmp_path, capsys, interrupt_after_first_checkpoint):
    out = str(tmp_path / "qs")
    disarm = interrupt_after_first_checkpoint()
    assert main(["quickstart", "--out", out, "--recipe", "tiny", "--quiet"]) == 130  # Ctrl-C after epoch 1
    assert json.load(open(os.path.join(out, "model", "state.json")))["epoch"] == 1
    assert not os.path.exists(os.path.join(out, "summary.json"))
    disarm()
    assert main(["quickstart", "--out", out, "--recipe", "tiny", "--quiet"]) == 0
    printed = capsys.readouterr().out
    s = json.load(open(os.path.join(out, "summary.json")))
    assert (s["recipe"], s["seed"], s["algo"]) == ("tiny", 0, "actor-critic") and s["minutes"] > 0
    for key in ("recording", "eval_recording", "model", "policy", "constant", "export"):
        assert os.path.exists(s[key]), key
    assert set(s["success"]) == {"policy", "constant"}
    for r in s["success"].values():
        assert set(r) == {"offline", "online_seen", "online_unseen"} and all(0 <= v <= 1 for v in r.values())
    assert json.load(open(os.path.join(s["policy"], "eval_offline.json")))["trials"] == 3
    assert json.load(open(os.path.join(s["constant"], "eval_online_unseen.json")))["targets"] == \
        ["domino", "r2d2", "random_000", "random_001", "random_002"]
    assert s["robot"]["trials"] == 1 and json.load(open(s["robot"]["result"]))["through_export"] == s["export"]
    assert all(os.path.getsize(p) > 0 for p in s["pictures"].values())
    assert json.load(open(os.path.join(s["model"], "config.json")))["config"]["recipe"] == "tiny"
    assert json.load(open(os.path.join(s["model"], "state.json")))["epoch"] == 2  # resumed, not restarted
    assert "constant forward" in printed and "online unseen" in printed
    rows = [l for l in printed.splitlines() if l.startswith(("policy (actor-critic)", "constant forward"))]
    assert len(rows) == 2 and all(r.count("%") == 3 for r in rows)

    before = {k: os.path.getmtime(os.path.join(s["policy"], k)) for k in ("state.json", "eval_online_seen.json")}
    again = quickstart.quickstart(out, recipe="tiny", seed=0, progress=False)
    assert again["success"] == s["success"]
    assert before == {k: os.path.getmtime(os.path.join(s["policy"], k)) for k in before}

    assert main(["quickstart", "--out", out, "--recipe", "tiny", "--seed", "1", "--quiet"]) == 2
    assert "holds a quickstart with --recipe tiny --seed 0" in capsys.readouterr().err


def test_the_seed_and_the_recipes_task_and_world_reach_every_stage(tiny_recipe, tmp_path, monkeypatch, capsys):
    """Seed 1 of an avoid recipe recorded with the pipe: every stage's seed; the policy,
    its evaluations and the printed table are the avoid task's; both recordings and
    every online evaluation have the pipe."""
    learn = {k: v for k, v in TINY.learn.items() if k not in ("reach", "stop")}
    avoid = dataclasses.replace(TINY, name="tiny-avoid", learn={**learn, "task": "avoid"},
                                collect={**TINY.collect, "obstacle": True})
    monkeypatch.setitem(recipes.RECIPES, "tiny-avoid", avoid)
    out = str(tmp_path / "qs1")
    assert main(["quickstart", "--out", out, "--recipe", "tiny-avoid", "--seed", "1", "--quiet"]) == 0
    printed = capsys.readouterr().out
    s = json.load(open(os.path.join(out, "summary.json")))
    assert s["task"] == "avoid" and "avoid success (pipe)" in printed and "mean final gap" in printed
    assert s["obstacle"] and json.load(open(s["robot"]["result"]))["obstacle"]
    for rec in (s["recording"], s["eval_recording"]):
        assert json.load(open(os.path.join(rec, "manifest.json")))["settings"]["obstacle"]
    for folder in (s["policy"], s["constant"]):
        assert json.load(open(os.path.join(folder, "config.json")))["config"]["task"] == "avoid"
        for where in ("seen", "unseen"):
            online = json.load(open(os.path.join(folder, f"eval_online_{where}.json")))
            assert online["task"] == "avoid" and online["obstacle"]
    assert all(d >= 0 for r in s["distance_m"].values() for d in r.values())
    manifest = json.load(open(os.path.join(s["recording"], "manifest.json")))
    assert manifest["settings"]["seed"] == 1
    assert json.load(open(os.path.join(s["eval_recording"], "manifest.json")))["settings"]["seed"] == 2
    assert json.load(open(os.path.join(s["model"], "config.json")))["config"]["seed"] == 1
    assert json.load(open(os.path.join(s["policy"], "config.json")))["config"]["seed"] == 1
    assert json.load(open(os.path.join(s["policy"], "eval_online_seen.json")))["seed"] == 1
