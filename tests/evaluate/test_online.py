import json
import os

import jax.numpy as jnp
import numpy as np
import pytest

from dreamjax import actions as A
from dreamjax import config as C
from dreamjax.__main__ import main
from dreamjax.dream import rollout as R
from dreamjax.evaluate import common, online
from dreamjax.learn import run
from dreamjax.rng import make_key
from dreamjax import geometry


def scripted(actions, goal_at=None):
    """A decide() that plays fixed actions and reports the goal from step ``goal_at`` on."""
    calls = []

    def decide(i, image):
        assert image.shape == (32, 32, 3) and image.dtype == np.uint8
        calls.append(i)
        t = i % 30
        return np.asarray(actions, np.float64), (1.0 if goal_at is not None and t >= goal_at else 0.0)

    return decide, calls


def test_online_trials_follow_the_world_and_the_rules():
    decide, _ = scripted([0.0, 20.0, 0.0])
    a = online.evaluate(decide, "approach", trials=3, seed=1, targets=("duck", "mug"), image_size=32,
                        horizon=4, progress=False)
    b = online.evaluate(scripted([0.0, 20.0, 0.0])[0], "approach", trials=3, seed=1, targets=("duck", "mug"),
                        image_size=32, horizon=4, progress=False)
    assert a == b and a["trials"] == 3
    for r in a["per_trial"]:
        assert r["steps"] == 4 and not r["stopped_by_goal"]
        gap = geometry.goal_gap(r["poses"][-1], r["target_xy"], r["target_radius_m"])
        assert abs(r["final_gap_m"] - gap) < 1e-3  # poses are stored rounded to 0.1 mm
        assert r["success"] == (r["final_gap_m"] < 0.2)


def test_approach_stops_when_the_goal_detector_fires_and_avoid_forces_speed():
    decide, calls = scripted([10.0, 0.0, 0.0], goal_at=2)
    res = online.evaluate(decide, "approach", trials=1, seed=0, targets=("duck",), image_size=32, horizon=5,
                          progress=False)
    assert res["per_trial"][0]["steps"] == 2 and res["per_trial"][0]["stopped_by_goal"]
    decide, _ = scripted([10.0, 0.0, 0.0], goal_at=0)
    res = online.evaluate(decide, "avoid", trials=1, seed=0, targets=("duck",), image_size=32, horizon=3,
                          progress=False)
    r = res["per_trial"][0]
    assert r["steps"] == 3 and all(a[1] == 20.0 for a in r["actions"])
    assert r["escapable"] == common.escapable(r["poses"][0], r["target_xy"], r["target_radius_m"])
    assert res["escapable_rate"] == float(r["escapable"])


@pytest.fixture(scope="module")
def avoid_policy(tiny_run, tmp_path_factory):
    """A tiny REINFORCE avoid policy: avoid never stops early, so every trial takes steps."""
    out = str(tmp_path_factory.mktemp("replay") / "pol")
    cfg = C.apply_overrides(run.LearnConfig(model=tiny_run, algo="reinforce", task="avoid"),
                            ["rl.iterations=2", "rl.chunk=2", "rl.batch=8", "rl.horizon=4"])
    run.learn(out, cfg, progress=False)
    return out


def _norm_ratio(d, s):
    flat = lambda x: np.asarray(x).reshape(len(x), -1)
    return np.linalg.norm(flat(d) - flat(s), axis=1) / np.linalg.norm(flat(s), axis=1)


def test_dream_replay_acts_on_the_open_loop_dream_from_the_first_frame(avoid_policy):
    """Short and full trials (the padding to the horizon) against the dream computed
    directly: s'_0 = Enc(I_0), s'_t+1 = f(s'_t, a_t), the policy's actions on it."""
    _, model, mparams, policy, actor = run.load_policy(avoid_policy)
    replay = online.dream_replay(model, mparams, policy, actor, "avoid", horizon=6)
    rng = np.random.default_rng(0)
    for t in (2, 6):
        frames = rng.integers(0, 256, (t + 1, 32, 32, 3), dtype=np.uint8)
        actions = rng.uniform(A.LOW, A.HIGH, (t, 3)).astype(np.float32)
        out = replay(frames, actions)
        s = model.state(mparams, jnp.asarray(frames))
        d = R.open_loop(model, mparams, s[:1], jnp.asarray(actions[None]))[0]
        want = np.asarray(policy(actor, make_key(0), d[:-1])[0], np.float64)
        want[:, 1] = 20.0  # avoid forces d_v
        np.testing.assert_allclose(out["dream_actions"], want, atol=2e-3)
        np.testing.assert_allclose(out["dream_state_gap"], _norm_ratio(d, s), atol=2e-4)
        assert out["dream_state_gap"][0] == 0.0 and min(out["dream_state_gap"][1:]) > 0.0
    for bad in (np.zeros((7, 3)), np.zeros((0, 3))):
        with pytest.raises(ValueError, match="1-6 actions"):
            replay(frames[: len(bad) + 1], bad)


def test_dream_replay_in_the_closed_loop_changes_nothing_else(avoid_policy):
    _, model, mparams, policy, actor = run.load_policy(avoid_policy)
    kw = dict(task="avoid", trials=2, seed=3, targets=("duck", "mug"), image_size=32, horizon=5, progress=False)
    plain = online.evaluate(online.jax_decider(model, mparams, policy, actor), **kw)
    res = online.evaluate(online.jax_decider(model, mparams, policy, actor), **kw,
                          replay=online.dream_replay(model, mparams, policy, actor, "avoid", horizon=5))
    gaps = []
    for r, q in zip(res["per_trial"], plain["per_trial"]):
        assert {k: v for k, v in r.items() if not k.startswith("dream_")} == q
        assert len(r["dream_actions"]) == r["steps"] == 5 and len(r["dream_state_gap"]) == 6
        np.testing.assert_allclose(r["dream_actions"][0], r["actions"][0], atol=2e-3)  # both act on Enc(I_0)
        gaps.append(np.abs(np.subtract(r["actions"], r["dream_actions"]))[1:])
    np.testing.assert_allclose(res["dream_action_gap"], np.concatenate(gaps).mean(axis=0))
    assert res["dream_state_gap"] == pytest.approx(np.mean([r["dream_state_gap"][1:] for r in res["per_trial"]]))
    assert "dream_action_gap" not in plain


def test_cli_dream_replay(avoid_policy, tmp_path, capsys):
    js = str(tmp_path / "on.json")
    assert main(["evaluate", "--policy", avoid_policy, "--mode", "online", "--trials", "1", "--dream-replay",
                 "--json", js, "--quiet"]) == 0
    result = json.load(open(js))
    assert len(result["dream_action_gap"]) == 3 and len(result["per_trial"][0]["dream_actions"]) == 30
    assert "the policy's actions differ by" in capsys.readouterr().out
    for extra, message in ((["--mode", "offline"], "are for --mode online"),
                           (["--mode", "online", "--export", "p.npz"], "leave out --export")):
        assert main(["evaluate", "--policy", avoid_policy, "--dream-replay", *extra]) == 2
        assert message in capsys.readouterr().err


def test_cli_stop_is_checked_before_any_trial(avoid_policy, tmp_path, capsys):
    js = str(tmp_path / "stop.json")
    for extra, message in ((["--stop", "0.5"], "stop=0.5 needs the approach task"),
                           (["--stop", "-1"], "stop must be >= 0"),
                           (["--stop", "0.5", "--export", "p.npz"], "an export carries its own")):
        assert main(["evaluate", "--policy", avoid_policy, "--mode", "online", "--trials", "1", "--json", js,
                     *extra]) == 2
        assert message in capsys.readouterr().err
    assert not os.path.exists(js)
