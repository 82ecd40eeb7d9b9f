"""Paper Table III: offline approach success of policies learned in the dream.

    python -m experiments.table3_dream_learning --model runs/conv [--eval-data data/office_eval]
        [--algos constant,mpc,reinforce,actor-critic,cmaes] [--starts combined] [--trials 500]
        [--set rl.iterations=2000 cmaes.trajectories=256 ...]

Records the evaluation recording if it is missing (100 episodes starting anywhere in
the room, seed 2), learns one policy per algorithm in its own process (each resumes
if interrupted), evaluates it offline on that recording and prints the table; the
results land in ``<model>-policies/table3.json``.
"""

from __future__ import annotations

import argparse
import json
import os

from experiments.shell import run

ALGOS = ("constant", "mpc", "reinforce", "actor-critic", "cmaes")
PAPER_CONV = {"constant": {"combined": 0.22}, "mpc": {"real": 0.28},
              "reinforce": {"random": 0.54, "real": 0.50, "combined": 0.55},
              "actor-critic": {"random": 0.55, "real": 0.52, "combined": 0.61},
              "cmaes": {"random": 0.57, "real": 0.54, "combined": 0.62}}


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--model", default="runs/conv")
    p.add_argument("--out", help="policy folders (default: <model>-policies)")
    p.add_argument("--eval-data", default="data/office_eval")
    p.add_argument("--algos", default=",".join(ALGOS))
    p.add_argument("--starts", default="combined")
    p.add_argument("--task", default="approach")
    p.add_argument("--trials", type=int, default=500)
    p.add_argument("--set", dest="overrides", nargs="*", default=[])
    args = p.parse_args(argv)
    out_root = args.out or os.path.normpath(args.model) + "-policies"
    if not os.path.exists(os.path.join(args.eval_data, "manifest.json")):
        run("collect", "--recipe", "paper", "--out", args.eval_data, "--episodes", "100", "--steps", "20", "--seed", "2",
            "--near-fraction", "0")
    rows = {}
    for algo in args.algos.split(","):
        out = os.path.join(out_root, f"{algo}-{args.task}-{args.starts}")
        if os.path.exists(os.path.join(out, "state.json")):
            run("learn", "--out", out, "--resume")
        else:
            run("learn", "--model", args.model, "--algo", algo, "--task", args.task, "--starts", args.starts,
                "--out", out, "--set", *args.overrides)
        js = os.path.join(out, f"eval_offline_{args.task}.json")
        run("evaluate", "--policy", out, "--mode", "offline", "--trials", str(args.trials), "--data", args.eval_data,
            "--json", js)
        r = json.load(open(js))
        rows[algo] = {k: r[k] for k in ("success_rate", "mean_distance_m", "mean_steps", "trials")}
    print(f"\n{'algorithm':<14} {'success':>8} {'mean gap':>9} {'steps':>6}   paper (conv, {args.starts})")
    for algo, r in rows.items():
        paper = PAPER_CONV.get(algo, {}).get(args.starts)
        print(f"{algo:<14} {100 * r['success_rate']:7.1f}% {r['mean_distance_m']:8.2f}m {r['mean_steps']:6.1f}   "
              + (f"{100 * paper:.0f}%" if paper is not None else "-"))
    with open(os.path.join(out_root, "table3.json"), "w") as fh:
        json.dump({"model": args.model, "starts": args.starts, "task": args.task, "rows": rows}, fh, indent=2)


if __name__ == "__main__":
    main()
