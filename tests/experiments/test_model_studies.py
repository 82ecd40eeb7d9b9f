import json
import os

from experiments import model_studies


def test_quick_grid_study_trains_each_grid_on_one_recording_and_learns_on_it(tmp_path):
    runs = str(tmp_path / "ms")
    result = model_studies.main(["--quick", "--runs", runs, "--studies", "grid", "--seeds", "0"])
    rows = result.data["studies"]["grid"]
    assert list(rows) == ["1", "2"]
    for grid in (1, 2):
        saved = json.load(open(os.path.join(runs, "grid", f"model_{grid}", "config.json")))["config"]
        assert saved["model"]["grid"] == grid and saved["data"] == os.path.join(runs, "rec_32")
        (p,) = rows[str(grid)]["policies"]
        assert p["trials"] == 8
    assert sorted(os.listdir(runs)) == ["eval_32", "grid", "rec_32", "results"]  # one recording for both grids
    (o,) = result.orderings
    assert o.claim == "grid: the paper's best value (2) is also ours"
    md = open(os.path.join(runs, "results", "model_studies.md")).read()
    assert "**grid** (`model.grid`)" in md and "| 2 |" in md and "65%" in md
