import argparse
import json
import os

import pytest

from experiments import sweep

SMALL = ["rl.iterations=2", "rl.chunk=2", "rl.batch=4", "rl.horizon=3", "hidden=4"]


def test_a_sweep_vmaps_numeric_fields_runs_structural_ones_as_jobs_and_tables_every_member(
        tiny_run, eval_recording, tmp_path, capsys):
    out = str(tmp_path / "sw")
    argv = ["--model", tiny_run, "--out", out, "--algo", "reinforce", "--seeds", "0:1", "--sweep", "rl.lr=0.001,0.01",
            "--sweep", "hidden=4,6", "--set", *SMALL, "--evaluate", "offline", "--data", eval_recording,
            "--trials", "2", "--jobs", "2"]
    t = sweep.main(argv)
    printed = capsys.readouterr().out
    evaluation = f"sweep_eval_offline_{os.path.basename(eval_recording)}.json"
    assert t["evaluation"] == evaluation
    assert "vmapped in each job: rl.lr; separate jobs: hidden" in printed
    names = [p["point"] for p in t["points"]]
    assert names == [os.path.join(f"hidden={h}", f"rl.lr={lr}") for h in (4, 6) for lr in ("0.001", "0.01")]
    for p in t["points"]:
        hidden = int(p["point"].split("/")[0].split("=")[1])
        assert [m["seed"] for m in p["members"]] == [0, 1]
        for m in p["members"]:
            cfg = json.load(open(os.path.join(m["folder"], "config.json")))["config"]
            assert cfg["hidden"] == hidden and cfg["seed"] == m["seed"]  # the structural value reached the job
            ev = json.load(open(os.path.join(m["folder"], evaluation)))
            assert ev["trials"] == 2 and ev["seed"] == m["seed"] and m["success_rate"] == ev["success_rate"]
        assert p["success_rate"]["mean"] == pytest.approx(sum(m["success_rate"] for m in p["members"]) / 2)
    assert json.load(open(os.path.join(out, sweep.TABLE_FILE)))["points"] == t["points"]
    assert "hidden=6/rl.lr=0.01" in printed and "0: " in printed
    mtime = os.path.getmtime(os.path.join(t["points"][0]["members"][0]["folder"], evaluation))
    assert sweep.main(argv)["points"] == t["points"]  # rerun: everything finished is reused
    assert os.path.getmtime(os.path.join(t["points"][0]["members"][0]["folder"], evaluation)) == mtime


def test_sweep_fields_split_by_what_one_program_can_vary():
    assert sweep.split_values("[0,19,0],[0,10,0]") == ["[0,19,0]", "[0,10,0]"]
    assert sweep.numeric("rl.lr", ["0.1"], ["actor-critic"]) and not sweep.numeric("rl.lr", ["0.1"], ["cmaes"])
    assert not sweep.numeric("hidden", ["4"], ["reinforce"]) and not sweep.numeric("turn", ["x"], ["reinforce"])
    with pytest.raises(ValueError, match="name each field once"):
        sweep.parse_sweeps(["turn=0,1", "turn=2"])
    with pytest.raises(ValueError, match="field=v1,v2"):
        sweep.parse_sweeps(["turn"])


def test_each_evaluation_of_a_member_has_a_file_of_its_own():
    def name(evaluate, data=None, targets=None):
        return sweep.eval_name(argparse.Namespace(evaluate=evaluate, data=data, targets=targets))
    names = [name("offline"), name("offline", data="data/a/"), name("offline", data="data/b"), name("online"),
             name("online", targets="unseen-wide"), name("online", targets="duck,mug"),
             name("online", targets="duck,cube")]
    assert names[:5] == ["sweep_eval_offline_held-out.json", "sweep_eval_offline_a.json", "sweep_eval_offline_b.json",
                         "sweep_eval_online_seen.json", "sweep_eval_online_unseen-wide.json"]
    assert len(set(names)) == len(names) and all("," not in n for n in names)
