import dataclasses
import math

import jax.numpy as jnp
import numpy as np
import pytest

from dreamjax import actions as A, data, geometry
from dreamjax.diagnose import checks
from dreamjax.dream import rollout as R
from dreamjax.evaluate import offline
from dreamjax.learn import run

from tests.conftest import shift_goal_logit


@pytest.fixture(scope="module")
def constant(tiny_run, tmp_path_factory):
    out = str(tmp_path_factory.mktemp("pol") / "constant")
    run.learn(out, run.LearnConfig(model=tiny_run, algo="constant"), progress=False)
    return run.load_policy(out)


def test_oracle_plan_turns_to_the_target_then_drives():
    from types import SimpleNamespace

    rec = SimpleNamespace(poses=np.array([[0.0, 0.0, 0.0], [0.0, 0.0, math.pi]]),
                          target_xy=np.array([[1.0, 1.0], [1.0, -0.2]]))
    plans = checks.oracle_actions(rec, [0, 1], horizon=3)
    np.testing.assert_allclose(plans[0], [[30.0, 0.0, 15.0], [0.0, 20.0, 0.0], [0.0, 20.0, 0.0]], atol=1e-4)
    assert math.degrees(geometry.bearing(rec.poses[1], rec.target_xy[1])) == pytest.approx(168.69, abs=0.01)
    np.testing.assert_allclose(plans[1, 0], [30.0, 0.0, 30.0])  # beyond 60 degrees: both turns at their limit


SHORT = {"horizon": 12, "alphas": (-30, 0, 30)}  # plan_check in a few seconds; the CLI test runs the defaults


def test_plan_check_compares_the_dreamed_plans(constant, eval_recording):
    _, model, mparams, _, _ = constant
    rec = data.load(eval_recording)
    frames = offline.start_frames(rec)
    radii = offline.target_radii(rec)
    plans = checks.oracle_actions(rec, frames)
    unstopped = [offline.dead_reckon("approach", rec.poses[f], plans[n], np.ones(len(plans[n])), rec.target_xy[f],
                                     radii[rec.target_id[f]])["success"] for n, f in enumerate(frames)]
    assert all(unstopped)  # on the known geometry the oracle always reaches the target
    out = checks.plan_check(model, mparams, rec, **SHORT)
    assert out["starts"] == len(frames)
    assert out["oracle_margin"] == pytest.approx(out["oracle"]["dream_return"] - out["constant"]["dream_return"])
    for name in ("constant", "oracle"):
        assert 0.0 <= out[name]["real_success"] <= 1.0 and 0.0 <= out[name]["dream_goal_rate"] <= 1.0
        assert -12.0 <= out[name]["dream_return"] <= 100.0
        assert 0.0 <= out[name]["real_view_goal_rate"] <= 1.0
        assert out[name]["dream_spread"] == 0.0  # a single model's members cannot disagree
    assert 0.0 <= out["still"]["dream_goal_rate"] <= 1.0 and out["still"]["dream_spread"] == 0.0
    assert -12.0 <= out["still"]["dream_return"] <= 100.0
    assert set(out["oracle"]["goal_recall"]) == {str(k) for k in checks.GOAL_LEADS}
    assert "goal_recall" not in out["constant"]
    sweep = out["turn_sweep"]
    assert 0.0 <= sweep["straight_real_success"] <= sweep["best_real_success"] <= 1.0
    assert 0.0 <= sweep["pick_real_success"] <= sweep["best_real_success"]
    assert out == checks.plan_check(model, mparams, rec, **SHORT)


def _fake_dream(score):
    """A stand-in for rollout.rollout whose dreamed return is score(alpha (N,), start n (N,))."""
    def fake(model, mparams, policy, pparams, key, s0, horizon=30, actions=None, **kw):
        alpha, n = np.asarray(actions)[:, 0, 0], np.arange(len(actions))
        rewards = np.zeros(actions.shape[:2], np.float32)
        rewards[:, 0] = score(alpha, n)
        return R.Dream(actions, actions, jnp.asarray(rewards), jnp.ones(actions.shape[:2]),
                       jnp.zeros((len(actions), actions.shape[1] + 1)), None, jnp.zeros(actions.shape[:2]))
    return fake


def test_turn_sweep_follows_the_dreams_preference(constant, eval_recording, monkeypatch):
    """A dream that scores each turn by its distance from the true bearing picks turns
    that follow the bearing and succeeds at least as often as driving straight; a dream
    that always prefers the hardest left turn picks it everywhere (no correlation)."""
    _, model, mparams, _, _ = constant
    rec = data.load(eval_recording)
    frames = offline.start_frames(rec)
    bearing = np.degrees([geometry.bearing(rec.poses[f], rec.target_xy[f]) for f in frames])
    s0 = model.state(mparams, jnp.asarray(rec.images[frames]))
    alphas = (-30, -15, 0, 15, 30)
    monkeypatch.setattr(checks.R, "rollout", _fake_dream(lambda a, n: -np.abs(a - bearing[n])))
    right = checks.turn_sweep(model, mparams, rec, s0, frames, alphas)
    nearest = np.asarray(alphas)[np.abs(np.asarray(alphas)[:, None] - bearing[None]).argmin(0)]
    assert right["pick_bearing_corr"] == pytest.approx(np.corrcoef(nearest, bearing)[0, 1])
    assert right["pick_bearing_corr"] > 0.5
    assert right["straight_real_success"] <= right["pick_real_success"] <= right["best_real_success"]
    bins = right["by_distance"]
    dist = np.array([np.hypot(*(rec.target_xy[f] - rec.poses[f][:2])) for f in frames])
    assert [b["starts"] for b in bins] == [int(np.sum((dist >= b["range_m"][0]) & (dist < (b["range_m"][1] or 1e9))))
                                           for b in bins] and sum(b["starts"] for b in bins) == len(frames)
    for key in ("pick_real_success", "straight_real_success"):
        assert sum(b["starts"] * b[key] for b in bins) / len(frames) == pytest.approx(right[key])
    monkeypatch.setattr(checks.R, "rollout", _fake_dream(lambda a, n: -a))
    left = checks.turn_sweep(model, mparams, rec, s0, frames, alphas)
    assert left["pick_bearing_corr"] == 0.0
    radii = offline.target_radii(rec)
    hard_left = [offline.dead_reckon("approach", rec.poses[f], checks.turn_plans(1, -30.0)[0], np.ones(30),
                                     rec.target_xy[f], radii[rec.target_id[f]])["success"] for f in frames]
    assert left["pick_real_success"] == pytest.approx(np.mean(hard_left))


def test_plan_check_applies_h_to_the_real_views(constant, eval_recording):
    """real_view_goal_rate is H on Enc of the rendered views: an H forced on or off
    gives 1 or 0 for both plans; a recording from elsewhere has no views to render."""
    _, model, mparams, _, _ = constant
    rec = data.load(eval_recording)
    for bias, rate in ((1e4, 1.0), (-1e4, 0.0)):
        forced = shift_goal_logit(mparams, bias)
        out = checks.plan_check(model, forced, rec, **SHORT)
        assert out["constant"]["real_view_goal_rate"] == rate and out["oracle"]["real_view_goal_rate"] == rate
        assert out["still"]["dream_goal_rate"] == rate
    elsewhere = dataclasses.replace(rec, manifest={**rec.manifest, "source": "import"})
    assert "real_view_goal_rate" not in checks.plan_check(model, mparams, elsewhere, **SHORT)["oracle"]


def test_ridge_probe_scores_linear_features_high_and_noise_low():
    rng = np.random.default_rng(0)
    y = rng.uniform(-0.5, 0.5, 400)
    informative = np.c_[y, rng.normal(size=(400, 20))]
    good = checks.ridge_probe(informative[:300], y[:300], informative[300:], y[300:], ridge=1.0)
    assert good["r2"] > 0.95 and good["sign_accuracy"] > 0.95
    noise = rng.normal(size=(400, 2000))  # more dimensions than fit rows: the dual form
    bad = checks.ridge_probe(noise[:300], y[:300], noise[300:], y[300:])
    assert bad["r2"] < 0.1 and bad["sign_accuracy"] < 0.7


def test_bearing_probe_pairs_each_start_state_with_its_bearing(eval_recording):
    """A state that reads the bearing off the first pixel is probed perfectly; a
    mix-up of frames and bearings would not be. Along the dreamed turns, a stand-in
    dream that turns the state's bearing as the actions turn the robot keeps the
    probe's skill after the turn; one that leaves the state as it was loses it."""
    rec = data.load(eval_recording)
    frames = offline.start_frames(rec)
    images = rec.images.copy()
    for f in frames:
        images[f, 0, 0, 0] = np.uint8(round(127 + 200 * geometry.bearing(rec.poses[f], rec.target_xy[f])))
    rec = dataclasses.replace(rec, images=images)

    class FirstPixel:
        def __init__(self, turns):
            self.turns = turns

        def state(self, params, x):
            return (x[:, 0, 0, :1].astype(jnp.float32) - 127) / 200

        def goal_prob(self, params, s):
            return jnp.zeros(s.shape[:1])

        def dream_step(self, params, s, a, noise=None, key=None):
            turn = jnp.radians(a[:, :1] + a[:, 2:]) if self.turns else 0.0
            return s - turn, self.goal_prob(params, s), jnp.zeros(s.shape[:1])

    turning = checks.bearing_probe(FirstPixel(True), None, rec, rec, ridge=1e-6, steps=(1, 2))
    frozen = checks.bearing_probe(FirstPixel(False), None, rec, rec, ridge=1e-6, steps=(1, 2))
    for out in (turning, frozen):
        assert out["fit_starts"] == out["test_starts"] == len(frames)
        assert out["r2"] > 0.999 and out["sign_accuracy"] == 1.0
        assert set(out["dream"]) == {"1", "2"} and "real_view_r2" in out["dream"]["1"]
        assert 0 < out["dream"]["1"]["in_view"] <= 3 * len(frames)
    assert turning["dream"]["1"]["r2"] > 0.99  # the first step only turns: exact
    assert frozen["dream"]["1"]["r2"] < turning["dream"]["1"]["r2"] - 0.2
    assert turning["dream"]["2"]["r2"] > frozen["dream"]["2"]["r2"]


def test_goal_recall_anchors_the_dream_k_steps_before_the_real_goal(constant, monkeypatch):
    """goal_recall: with H first firing on the real views at t*, the dream starts from the
    real state at t* - k and hits when it fires k - 1..k + 1 steps in. A stand-in dream
    that sees the goal up to L = 3 steps ahead recalls every lead k <= 3 and none beyond;
    one that fires at once, however far the goal, hits only k <= 2."""
    _, model, mparams, _, _ = constant
    horizon, first = 30, np.array([1, 3, 5, 9, 12, 29, 30, 31])  # t* per plan; 31: H never fires
    states = np.arange(len(first), dtype=np.float32)[:, None, None, None, None] + np.zeros((1, horizon + 1, 2, 2, 8))
    fired = np.arange(1, horizon + 1)[None] == first[:, None]
    monkeypatch.setattr(checks, "_real_view_goal", lambda m, p, s: fired[np.asarray(s)[:, 0, 0, 0, 0].astype(int)])
    plans = np.tile(A.FORWARD, (len(first), horizon, 1))
    anchors = []

    def dream_seeing(lead):
        def fake(model, mparams, policy, pparams, key, s0, horizon=30, actions=None, terminate=True, **kw):
            m, t = actions.shape[:2]
            k = t - 1
            goal = np.zeros((m, t + 1), np.float32)
            if lead is None:
                goal[:, 1] = 1.0
            elif k <= lead:
                goal[:, k] = 1.0
            assert not terminate
            anchors.append(np.asarray(s0)[:, 0, 0, 0].astype(int))
            return R.Dream(actions, actions, jnp.zeros((m, t)), jnp.ones((m, t)), jnp.asarray(goal), None,
                           jnp.zeros((m, t)))
        return fake

    monkeypatch.setattr(checks.R, "rollout", dream_seeing(3))
    out = checks.goal_recall(model, mparams, states, plans, leads=(1, 2, 3, 4, 8))
    assert {k: v["plans"] for k, v in out.items()} == {"1": 6, "2": 5, "3": 5, "4": 4, "8": 3}
    assert {k: v["recall"] for k, v in out.items()} == {"1": 1.0, "2": 1.0, "3": 1.0, "4": 0.0, "8": 0.0}
    np.testing.assert_array_equal(anchors[0], [0, 1, 2, 3, 4, 5])  # plans whose goal lies 1..29 steps out
    monkeypatch.setattr(checks.R, "rollout", dream_seeing(None))
    out = checks.goal_recall(model, mparams, states, plans, leads=(1, 2, 4))
    assert [out[k]["recall"] for k in ("1", "2", "4")] == [1.0, 1.0, 0.0]
    none = checks.goal_recall(model, mparams, states[-2:], plans[-2:], leads=(1,))
    assert none == {"1": {"recall": None, "plans": 0}}
