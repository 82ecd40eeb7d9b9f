import numpy as np

from dreamjax.evaluate import online
from dreamjax.world import office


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
        gap = office.goal_gap(r["poses"][-1], r["target_xy"], r["target_radius_m"])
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
