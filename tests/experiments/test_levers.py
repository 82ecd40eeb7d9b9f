import json
import os

import pytest

from dreamjax.world import office
from experiments import levers


def test_quick_levers_learn_each_lever_on_one_model_and_compare_with_the_recipe(tmp_path):
    runs = str(tmp_path / "lv")
    result = levers.main(["--quick", "--runs", runs, "--levers", "recipe,no-turn", "--seeds", "0"])
    for lever, turn in (("recipe", 0.5), ("no-turn", 0.0)):
        cfg = json.load(open(os.path.join(runs, lever, "seed_0", "config.json")))
        assert cfg["config"]["turn"] == turn and cfg["model_abspath"] == os.path.abspath(os.path.join(runs, "model"))
    table = result.data["table"]
    deltas = [100 * (table["no-turn"][c][0]["success_rate"] - table["recipe"][c][0]["success_rate"])
              for c in ("offline", "seen", "unseen")]
    md = open(os.path.join(runs, "results", "levers.md")).read()
    row = next(line for line in md.splitlines() if line.startswith("| `no-turn` | turn=0 |"))
    assert row.endswith(" | ".join(f"{d:+.1f}" for d in deltas) + " |")
    unseen = json.load(open(os.path.join(runs, "no-turn", "seed_0", "eval_levers_unseen.json")))
    assert unseen["targets"] == list(office.WIDE_UNSEEN_TARGETS) and "online, unseen (unseen-wide)" in md
    with pytest.raises(SystemExit):
        levers.main(["--quick", "--runs", runs, "--levers", "nope"])
