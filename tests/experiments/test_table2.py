import json
import operator
import os

import pytest

from experiments import table2_state_models

from tests.conftest import TINY_MODEL


def test_table2_trains_each_seed_and_reports_the_spread(tiny_recording, eval_recording, tmp_path, capsys):
    runs = str(tmp_path / "table2")
    os.makedirs(runs)
    earlier = {"linear": [{"seed": 0, "D2": 0.5}]}  # a row from an earlier invocation
    json.dump(earlier, open(os.path.join(runs, "table2.json"), "w"))
    argv = ["--data", tiny_recording, "--runs", runs, "--variants", "conv", "--seeds", "0:1", "--epochs", "1",
            "--eval-data", eval_recording, "--results", os.path.join(runs, "results"), "--set", *TINY_MODEL]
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
        other = rows[seed]["eval_data"]  # every model also scored on all of the second recording
        assert other["data"] == eval_recording and other["evaluated_on"].startswith("all episodes")
        assert other["pairs"] == 6 * 3 and other["D2"] != rows[seed]["D2"]
    out = capsys.readouterr().out
    assert "+-" in out and "D2 office_eval" in out
    assert "minus conv" not in out  # no other variant to compare with conv
    saved = json.load(open(os.path.join(runs, "results", "table2_state_models.json")))
    assert saved["seeds"] == [0, 1] and saved["orderings"] == []  # one variant: no ordering to state


def test_quick_table2_states_the_papers_orderings(tmp_path):
    runs = str(tmp_path / "t2")
    result = table2_state_models.main(["--quick", "--runs", runs, "--variants", "linear,conv"])
    (o,) = result.orderings
    d2 = {v: result.data["rows"][v][0]["D2"] for v in ("linear", "conv")}
    assert o.claim == "D2 of conv below linear's" and o.met == (d2["conv"] < d2["linear"])
    assert o.evidence == f"{d2['conv']:.3f} vs {d2['linear']:.3f}"
    md = open(os.path.join(runs, "results", "table2_state_models.md")).read()
    assert "| linear |" in md and "0.82, 0.558" in md and ("met: D2 of conv" in md or "**not met**: D2 of conv" in md)


def test_table2_refuses_to_score_on_the_training_recording(tiny_recording, tmp_path):
    with pytest.raises(SystemExit):
        table2_state_models.main(["--data", tiny_recording, "--eval-data", tiny_recording + "/",
                                  "--runs", str(tmp_path)])
    assert os.listdir(tmp_path) == []  # nothing trained


def test_paired_difference_with_conv_matches_by_seed():
    conv = [{"seed": 0, "D2": 0.25}, {"seed": 1, "D2": 0.30}]
    linear = [{"seed": 1, "D2": 0.32}, {"seed": 0, "D2": 0.24}, {"seed": 5, "D2": 9.0}]  # seed 5: conv has none
    d2 = operator.itemgetter("D2")
    assert table2_state_models.paired(linear, conv, d2) == "+0.0050 +- 0.0150 (1 of 2; paired t 0.33, 1 df)"
    assert table2_state_models.paired([{"seed": 5, "D2": 0.1}], conv, d2).startswith("n/a")
    assert table2_state_models.paired([{"seed": 1, "D2": 0.31}], conv, d2) == "+0.0100 +- 0.0000 (1 of 1)"  # no t
