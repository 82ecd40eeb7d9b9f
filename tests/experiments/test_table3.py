import json
import os

from experiments import table3_dream_learning as t3


def test_quick_table3_learns_each_start_for_every_seed_and_writes_the_results(tmp_path, capsys):
    runs = str(tmp_path / "t3")
    argv = ["--quick", "--runs", runs, "--seeds", "0:1", "--algos", "constant,reinforce", "--starts", "random,combined"]
    result = t3.main(argv)
    table = result.data["table"]
    assert [r["seed"] for r in table["reinforce"]["random"]] == [0, 1]
    assert list(table["constant"]) == ["combined"] and len(table["constant"]["combined"]) == 1  # learns nothing
    for seed in (0, 1):
        ev = json.load(open(os.path.join(runs, "reinforce-combined", f"seed_{seed}", "eval_offline_table3.json")))
        assert ev["seed"] == seed and ev["trials"] == 8
        assert table["reinforce"]["combined"][seed]["success_rate"] == ev["success_rate"]
    saved = json.load(open(os.path.join(runs, "results", "table3_dream_learning.json")))
    assert saved["quick"] and saved["seeds"] == [0, 1] and saved["machine"]["cores"] >= 1
    assert saved["data"]["table"] == json.loads(json.dumps(table))
    (o,) = saved["orderings"]
    assert o["claim"] == "reinforce: combined starts at least as good as random starts"
    rate = lambda s: 100 * sum(r["success_rate"] for r in table["reinforce"][s]) / 2
    assert o["met"] == (rate("combined") >= rate("random")) and f"random {rate('random'):.1f}%" in o["evidence"]
    md = open(os.path.join(runs, "results", "table3_dream_learning.md")).read()
    assert "| reinforce |" in md and "55%" in md and "--quick" in md and "Command: `python -m experiments." in md
    capsys.readouterr()
    t3.main(argv)  # finished: learned and evaluated policies are reused
    assert "$ python -m dreamjax evaluate" not in capsys.readouterr().out
