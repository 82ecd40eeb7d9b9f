"""Paper Table III: offline approach success of policies learned in the dream, by learner and start states.

    python -m experiments.table3_dream_learning --model runs/conv [--eval-data data/office_eval]
        [--algos constant,mpc,reinforce,actor-critic,cmaes] [--starts random,real,combined] [--seeds 0:4]
        [--recipe R] [--set rl.iterations=2000 cmaes.trajectories=256 ...] [--trials 500] [--quick]

Records the evaluation recording if it is missing (100 episodes starting anywhere in
the room, seed 2), learns every algorithm from every kind of start state for all
seeds in one ``learn --seeds`` job (each resumes if interrupted), evaluates each
seed's policy offline on that recording (the trials' seed is the learn seed) and
writes the table beside the paper's numbers (conv model) with the mean, standard
deviation and every seed, and whether combined starts are at least as good as real
and random ones, to ``results/table3_dream_learning.md`` and ``.json``. ``constant``
and ``mpc`` learn nothing and run once. ``--quick`` records a tiny recording, trains a
tiny model and runs tiny learners in a minute or two, into ``--runs`` and its
``results/``.
"""

from __future__ import annotations

import argparse
import json
import os

import numpy as np

from experiments import common
from experiments import results as res

ALGOS = ("constant", "mpc", "reinforce", "actor-critic", "cmaes")
STARTS = ("random", "real", "combined")
LEARNERS = ("reinforce", "actor-critic", "cmaes")
PAPER_CONV = {"constant": {"combined": 0.22}, "mpc": {"real": 0.28},
              "reinforce": {"random": 0.54, "real": 0.50, "combined": 0.55},
              "actor-critic": {"random": 0.55, "real": 0.52, "combined": 0.61},
              "cmaes": {"random": 0.57, "real": 0.54, "combined": 0.62}}
NAME = "table3_dream_learning"


def quick_inputs(args) -> None:
    """``--quick``: a tiny recording, evaluation recording and model under ``--runs``."""
    args.eval_data, args.model = common.quick_model(args.runs, "paper")
    args.overrides = [*common.QUICK_LEARN, *args.overrides]
    args.trials = args.trials or common.QUICK_TRIALS


def learn_and_evaluate(args, algo: str, starts: str, seeds: list) -> list:
    """Learn ``algo`` from ``starts`` for ``seeds`` (one job; constant and mpc once) and
    evaluate each seed offline; every seed's offline result."""
    out = os.path.join(args.runs, f"{algo}-{starts}")
    seeds = seeds if algo in LEARNERS else seeds[:1]
    common.learn(out, "--model", args.model, "--algo", algo, "--task", "approach", "--starts", starts,
                 "--seeds", common.seeds_text(seeds), *(["--recipe", args.recipe] if args.recipe else []),
                 *(["--set", *args.overrides] if args.overrides else []))
    return [common.offline_row(os.path.join(out, f"seed_{seed}"), seed, args.eval_data, args.trials,
                               "eval_offline_table3", ("success_rate", "mean_distance_m", "mean_steps", "trials"))
            for seed in seeds]


def orderings(table: dict) -> list:
    """Combined starts at least as good as real and as random ones, per learner (means)."""
    out = []
    for algo in LEARNERS:
        got = {s: np.mean([r["success_rate"] for r in table[algo][s]]) for s in STARTS
               if s in table.get(algo, {})}
        if "combined" in got and len(got) > 1:
            others = {s: v for s, v in got.items() if s != "combined"}
            out.append(res.Ordering(f"{algo}: combined starts at least as good as "
                                    + " and ".join(others) + " starts",
                                    bool(got["combined"] >= max(others.values())),
                                    ", ".join(f"{s} {100 * v:.1f}%" for s, v in got.items())))
    return out


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--model", default="runs/conv")
    p.add_argument("--runs", help="policy folders (default: <model>-table3; --quick: runs/table3-quick)")
    p.add_argument("--eval-data", default="data/office_eval")
    p.add_argument("--algos", default=",".join(ALGOS))
    p.add_argument("--starts", default=",".join(STARTS))
    p.add_argument("--recipe", help="named learner settings (default: the model's)")
    common.add_arguments(p, seeds="0")
    args = p.parse_args(argv)
    from dreamjax import config as C

    seeds = C.seeds(args.seeds)
    args.runs = args.runs or ("runs/table3-quick" if args.quick else os.path.normpath(args.model) + "-table3")
    if args.quick:
        quick_inputs(args)
    else:
        common.collect_if_missing(args.eval_data, "--recipe", "paper", "--episodes", "100", "--steps", "20",
                                  "--seed", "2", "--near-fraction", "0")
    algos, starts = args.algos.split(","), args.starts.split(",")
    table = {algo: {s: learn_and_evaluate(args, algo, s, seeds) for s in (starts if algo in LEARNERS
                                                                           else starts[-1:])} for algo in algos}
    header = ["learner", *(f"{s} starts" for s in starts), "paper (conv): " + ", ".join(starts)]
    rows = []
    for algo, by_start in table.items():
        cells = [res.spread([r["success_rate"] for r in by_start[s]], 100, unit="%") if s in by_start else "-"
                 for s in starts]
        paper = ", ".join(f"{100 * PAPER_CONV[algo][s]:.0f}%" if s in PAPER_CONV.get(algo, {}) else "-"
                          for s in starts)
        rows.append([algo, *cells, paper])
    recipe = args.recipe or (json.load(open(os.path.join(args.model, "config.json")))["config"].get("recipe")
                             or "paper")
    result = res.Result(NAME, "Table III: offline approach success of policies learned in the dream",
                        common.command(NAME, argv), recipe, seeds,
                        res.markdown_table(header, rows) + f"\n\nOffline success over {table[algos[0]][starts[-1]][0]['trials']} "
                        f"trials per policy on `{args.eval_data}` (mean +- std over learner seeds, each seed in brackets); "
                        f"model `{args.model}`.",
                        {"model": args.model, "eval_data": args.eval_data, "table": table, "paper_conv": PAPER_CONV},
                        orderings(table), quick=args.quick)
    md, _ = res.write(result, common.results_dir(args))
    print(open(md).read())
    return result


if __name__ == "__main__":
    main()
