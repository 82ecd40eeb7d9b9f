import json
import math
import re

import numpy as np
import pytest

from dreamjax import data
from dreamjax.errors import StageError
from dreamjax.evaluate import common, offline
from dreamjax.learn import run
from dreamjax import geometry

from tests.conftest import fire_in_view

R_ROBOT = geometry.ROBOT_RADIUS


def test_dead_reckoning_matches_hand_computed_poses():
    # turn left 90 deg and move 10 cm, then move 20 cm and turn right 90 deg
    acts = np.array([[90.0, 10.0, 0.0], [0.0, 20.0, -90.0], [0.0, 5.0, 0.0]])
    rec = offline.dead_reckon("approach", (0.0, 0.0, 0.0), acts, np.array([1, 1, 0]), (2.0, 2.0), 0.1)
    np.testing.assert_allclose(rec["poses"], [[0, 0, 0], [0, 0.1, math.pi / 2], [0, 0.3, 0]], atol=1e-4)
    assert rec["steps"] == 2  # the masked third action is not taken
    assert rec["final_gap_m"] == pytest.approx(math.hypot(2.0, 1.7) - R_ROBOT - 0.1)
    assert not rec["success"]


def test_the_robot_stops_at_the_target_and_succeeds():
    rec = offline.dead_reckon("approach", (0.0, 0.0, 0.0), np.tile([0.0, 20.0, 0.0], (3, 1)), np.ones(3),
                              (0.6, 0.0), 0.1)
    assert rec["poses"][-1][0] == pytest.approx(0.6 - 0.1 - R_ROBOT, abs=0.011)  # 1 cm sub-steps
    assert 0.0 <= rec["final_gap_m"] < 0.011 and rec["success"]


def test_avoid_forces_20cm_and_fails_when_passing_near_the_target():
    # the policy asks for 0 cm; avoid moves 20 cm a step and passes 15 cm beside the target's edge
    side = (0.5, R_ROBOT + 0.1 + 0.15)
    rec = offline.dead_reckon("avoid", (0.0, 0.0, 0.0), np.zeros((4, 3)), np.ones(4), side, 0.1)
    np.testing.assert_allclose(rec["poses"][-1], [0.8, 0.0, 0.0], atol=1e-6)
    assert rec["min_gap_m"] == pytest.approx(0.15, abs=1e-6) and not rec["success"]
    far = offline.dead_reckon("avoid", (0.0, 0.0, 0.0), np.zeros((4, 3)), np.ones(4), (0.5, 2.0), 0.1)
    assert far["success"] and far["final_gap_m"] > 0.2


def test_escapable_tells_hopeless_avoid_starts_from_passable_ones():
    """Facing a target 0.3 m ahead, no turn of at most 30 deg before a forced 20 cm move
    keeps 20 cm off; 0.6 m ahead, or 0.3 m with the target 60 deg aside, one does."""
    r = 0.1
    ahead = lambda gap: (gap + R_ROBOT + r, 0.0)
    assert not common.escapable((0.0, 0.0, 0.0), ahead(0.3), r)
    assert common.escapable((0.0, 0.0, 0.0), ahead(0.6), r)
    d = 0.3 + R_ROBOT + r
    assert common.escapable((0.0, 0.0, 0.0), (d * math.cos(math.radians(60)), d * math.sin(math.radians(60))), r)
    records = [{"success": s, "final_gap_m": 1.0, "steps": 30, "escapable": e}
               for s, e in ((False, False), (True, True), (False, True), (True, True))]
    out = common.summarize("avoid", "online", records)
    assert out["success_rate"] == 0.5 and out["escapable_rate"] == 0.75
    assert out["success_rate_escapable"] == pytest.approx(2 / 3)


def test_segment_gap_is_the_closest_approach():
    assert common.segment_gap((0, 0), (2, 0), (1, 1), 0.1) == pytest.approx(1 - R_ROBOT - 0.1)
    assert common.segment_gap((0, 0), (0.5, 0), (1, 0), 0.1) == pytest.approx(0.5 - R_ROBOT - 0.1)


@pytest.fixture(scope="module")
def constant(tiny_run, tmp_path_factory):
    out = str(tmp_path_factory.mktemp("pol") / "constant")
    run.learn(out, run.LearnConfig(model=tiny_run, algo="constant"), progress=False)
    return run.load_policy(out)


def test_offline_evaluation_is_deterministic_and_judged_by_the_rules(constant, eval_recording):
    _, model, mparams, policy, pparams = constant
    rec = data.load(eval_recording)
    a, kept = offline.evaluate(model, mparams, policy, pparams, rec, "approach", trials=8, seed=3, chunk=4, keep=3)
    b, kept_b = offline.evaluate(model, mparams, policy, pparams, rec, "approach", trials=8, seed=3, chunk=4)
    assert a == b
    np.testing.assert_array_equal(kept["states"], kept_b["states"][:3])
    assert kept["states"].shape == (3, 31, *model.cfg.state_shape())
    img = offline.dream_vs_real(model, mparams, rec, a, kept, steps=4)
    assert img.ndim == 3 and img.shape[0] > 4 * 32  # three real rows and three dream rows
    assert a["trials"] == 8 and set(a) >= {"success_rate", "mean_distance_m", "per_trial"}
    fired = np.array([r["dream_goal"] for r in a["per_trial"]])
    assert a["dream_goal_rate"] == fired.mean()
    assert a["false_goal_rate"] == np.mean(fired & ~np.array([r["success"] for r in a["per_trial"]]))
    for r in a["per_trial"]:
        assert r["success"] == (r["final_gap_m"] < 0.2)
        assert r["dream_goal"] or r["steps"] == 30  # only the goal rule stops a trial early
        assert all(x == [0.0, 20.0, 0.0] for x in r["actions"])
        assert common.good_start(r["start_pose"], r["target_xy"], r["target_radius_m"])
    assert a["success_rate"] == np.mean([r["success"] for r in a["per_trial"]])


def test_a_reach_policy_stops_offline_only_where_the_target_head_agrees(tiny_head_run, eval_recording, tmp_path,
                                                                        monkeypatch, capsys):
    """With H firing and P saying "in view" on every state, the plain rule stops at
    once (no step), reach 1e9 too (every P distance is within it), reach 1e-9 never
    (all 5 steps); ``evaluate`` hands the policy's own reach to the offline trials."""
    from dreamjax.__main__ import main as dreamjax_main

    out = str(tmp_path / "const")
    run.learn(out, run.LearnConfig(model=tiny_head_run, algo="constant", reach=0.7, seed=4), progress=False)
    _, model, mparams, policy, pparams = run.load_policy(out)
    fires = fire_in_view(mparams)
    rec = data.load(eval_recording)
    steps, fired = {}, {}
    for reach in (0.0, 1e9, 1e-9):
        res, _ = offline.evaluate(model, fires, policy, pparams, rec, "approach", trials=4, horizon=5, reach=reach)
        steps[reach] = [r["steps"] for r in res["per_trial"]]
        fired[reach] = [r["dream_goal"] for r in res["per_trial"]]
        assert res["false_goal_rate"] == np.mean(fired[reach])  # a stop where it starts fails: no start is at the goal
    assert steps == {0.0: [0] * 4, 1e9: [0] * 4, 1e-9: [5] * 4}
    assert fired == {0.0: [True] * 4, 1e9: [True] * 4, 1e-9: [False] * 4}
    seen = []
    real = offline.evaluate
    monkeypatch.setattr(offline, "evaluate", lambda *a, **k: seen.append(k["reach"]) or real(*a, **k))
    js = str(tmp_path / "offline.json")
    assert dreamjax_main(["evaluate", "--policy", out, "--mode", "offline", "--trials", "2", "--data",
                          eval_recording, "--seed", "2", "--json", js]) == 0
    assert seen == [0.7]
    saved = json.load(open(js))
    assert saved["seed"] == 2 and saved["policy_seed"] == 4  # the trials' seed, the policy's learn seed
    assert saved["stop_reach_m"] == 0.7
    stopped = str(tmp_path / "stop")  # stop replaces reach where the policy acts; --stop replaces both
    run.learn(stopped, run.LearnConfig(model=tiny_head_run, algo="constant", reach=0.7, stop=0.4), progress=False)
    for extra, want in (([], 0.4), (["--stop", "0.2"], 0.2)):
        assert dreamjax_main(["evaluate", "--policy", stopped, "--mode", "offline", "--trials", "2", "--data",
                              eval_recording, "--json", js, *extra]) == 0
        assert seen[-1] == want and json.load(open(js))["stop_reach_m"] == want
    assert re.search(r"the dream's goal stopped \d+\.\d% of the trials, \d+\.\d% short of the target",
                     capsys.readouterr().out)


def test_offline_needs_poses(constant, eval_recording):
    _, model, mparams, policy, pparams = constant
    rec = data.load(eval_recording)
    rec.poses = None
    with pytest.raises(StageError, match="needs poses"):
        offline.evaluate(model, mparams, policy, pparams, rec, "approach", trials=2)
