import json
import os

from experiments import table2_state_models

from tests.conftest import TINY_MODEL


def test_table2_trains_each_seed_and_reports_the_spread(tiny_recording, tmp_path, capsys):
    runs = str(tmp_path / "table2")
    os.makedirs(runs)
    earlier = {"linear": [{"seed": 0, "D2": 0.5}]}  # a row from an earlier invocation
    json.dump(earlier, open(os.path.join(runs, "table2.json"), "w"))
    argv = ["--data", tiny_recording, "--runs", runs, "--variants", "conv", "--seeds", "0,1", "--epochs", "1",
            "--set", *TINY_MODEL]
    table2_state_models.main(argv)
    table = json.load(open(os.path.join(runs, "table2.json")))
    assert table["linear"] == earlier["linear"]  # variants not run this time keep their rows
    rows = table["conv"]
    assert [r["seed"] for r in rows] == [0, 1]
    assert rows[0]["D2"] != rows[1]["D2"]  # two trainings, not one reported twice
    views = rows[0]["dream_views"]  # the dream's share of the change of view at its longest horizon
    assert rows[0]["followed"] == views[max(views, key=int)]["followed"] is not None
    for seed in (0, 1):
        cfg = json.load(open(os.path.join(runs, f"conv_seed{seed}", "config.json")))["config"]
        assert cfg["seed"] == seed and cfg["train"]["epochs"] == 1
    assert "+-" in capsys.readouterr().out
