import json
import os

from experiments import table6_data_scale as t6


def test_quick_table6_records_trains_and_learns_at_each_size(tmp_path):
    runs = str(tmp_path / "t6")
    result = t6.main(["--quick", "--runs", runs, "--seeds", "0"])
    sizes = result.data["sizes"]
    assert [(n, s["actions"], s["episodes"]) for n, s in sizes.items()] == [(48, 48, 6), (96, 96, 12)]
    for n, s in sizes.items():
        manifest = json.load(open(os.path.join(runs, f"rec_{n}", "manifest.json")))
        assert manifest["episodes"] == s["episodes"]
        assert s["D2"] == json.load(open(os.path.join(runs, f"model_{n}", "eval_study.json")))["D2"]
        (p,) = s["policies"]
        assert p["trials"] == 8 and p["seed"] == 0
        assert s["constant"]["trials"] == 8  # constant forward in the same model
        assert json.load(open(os.path.join(runs, f"learn_{n}_constant", "seed_0", "config.json")))["config"]["algo"] \
            == "constant"
    d2, more_data = result.orderings
    assert d2.met == (sizes[96]["D2"] <= sizes[48]["D2"])
    assert more_data.met == (sizes[96]["policies"][0]["success_rate"] >= sizes[48]["policies"][0]["success_rate"])
    assert os.path.getsize(os.path.join(runs, "results", "table6_data_scale.png")) > 1000
    md = open(os.path.join(runs, "results", "table6_data_scale.md")).read()
    assert "| 96 (12 episodes) |" in md and "| constant forward |" in md and "table6_data_scale.png" in md
