import json
import os

from experiments import online_study


def test_quick_study_evaluates_every_policy_three_ways_against_constant_forward(tmp_path):
    runs = str(tmp_path / "study")
    result = online_study.main(["--quick", "--runs", runs, "--tasks", "avoid", "--seeds", "0", "--unseen", "teddy"])
    avoid = result.data["table"]["avoid"]
    for learner in ("recipe", "constant"):
        for column, trials in (("offline", 8), ("seen", 2), ("unseen", 2)):
            (row,) = avoid[learner][column]
            ev = json.load(open(os.path.join(runs, f"avoid-{learner}", "seed_0", f"eval_study_{column}.json")))
            assert (row["trials"], ev["trials"], ev["seed"]) == (trials, trials, 0)
            assert row["success_rate"] == ev["success_rate"]
    cfg = json.load(open(os.path.join(runs, "avoid-recipe", "seed_0", "config.json")))["config"]
    assert (cfg["recipe"], cfg["task"], cfg["margin"]) == ("avoid", "avoid", 1.2)
    unseen = json.load(open(os.path.join(runs, "avoid-recipe", "seed_0", "eval_study_unseen.json")))
    assert unseen["targets"] == ["teddy"]
    assert [o.claim for o in result.orderings] == [f"avoid, {c}: the learned policy above constant forward"
                                                   for c in ("offline", "seen", "unseen")]
    md = open(os.path.join(runs, "results", "online_study.md")).read()
    assert "| avoid | `avoid` recipe |" in md and "| avoid | constant forward |" in md and " m |" in md
