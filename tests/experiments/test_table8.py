import json
import os

from experiments import table8_obstacle as t8


def test_quick_table8_compares_dreaming_with_the_occupancy_state_past_the_pipe(tmp_path):
    runs = str(tmp_path / "t8")
    result = t8.main(["--quick", "--runs", runs, "--seeds", "0"])
    table = result.data["table"]
    assert list(table) == [*t8.ROWS, "constant forward"]
    assert json.load(open(os.path.join(runs, "rec", "manifest.json")))["settings"]["obstacle"]
    occupancy = json.load(open(os.path.join(runs, "model_paper", "config.json")))["config"]["model"]["variant"]
    assert occupancy == "occupancy"
    for row, got in table.items():
        (on,) = got["online"]
        assert on["trials"] == 2 and on["obstacle"] and "per_trial" not in on  # the summary, not every trial
    assert [o.claim for o in result.orderings] == ["online, dreaming above the object-occupancy state (paper settings)",
                                                   "online, dreaming above the constant forward"]
    assert "| object-occupancy state (paper settings) |" in open(os.path.join(runs, "results", "table8_obstacle.md")).read()
