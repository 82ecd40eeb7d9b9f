import json
import os

import pytest

from experiments import levers


def test_quick_levers_learn_each_lever_on_one_model_and_compare_with_the_recipe(tmp_path):
    runs = str(tmp_path / "lv")
    result = levers.main(["--quick", "--runs", runs, "--levers", "recipe,no-turn", "--seeds", "0"])
    for lever, turn in (("recipe", 0.5), ("no-turn", 0.0)):
        cfg = json.load(open(os.path.join(runs, lever, "seed_0", "config.json")))
        assert cfg["config"]["turn"] == turn and cfg["model_abspath"] == os.path.abspath(os.path.join(runs, "model"))
    table = result.data["table"]
    delta = 100 * (table["no-turn"]["seen"][0]["success_rate"] - table["recipe"]["seen"][0]["success_rate"])
    md = open(os.path.join(runs, "results", "levers.md")).read()
    assert "| `no-turn` | turn=0 |" in md and f"{delta:+.1f}" in md
    with pytest.raises(SystemExit):
        levers.main(["--quick", "--runs", runs, "--levers", "nope"])
