"""Paper Table VIII: approaching the target past a standing pipe, dreaming against an object-occupancy state.

    python -m experiments.table8_obstacle [--seeds 0:4] [--online-trials 100] [--set ...] [--quick]

One recording with the pipe (the ``obstacle`` recipe's collection, seed 1) and a
held-out one (seed 2). Rows: the ``obstacle`` recipe's dreaming model and learner; the
paper's baseline, a state of fixed object-occupancy cells from the segmentation
masks (``model.variant=occupancy``, standing in for its SSD detector) with the
paper's settings (its model can have no decoder-trained fields) and learner; and
constant forward. Each learned row: all seeds in one ``learn`` job, every seed
evaluated offline on the held-out recording (the dead reckoning does not see the
pipe) and online in the office with the pipe at the seen targets. Writes the table
beside the paper's, and whether dreaming beats the occupancy state and constant
forward online, to ``results/table8_obstacle.md`` and ``.json``. Finished stages
are reused. ``--quick``: a tiny recording, models, learners and a few trials.
"""

from __future__ import annotations

import argparse
import os

import numpy as np

from experiments import common
from experiments import results as res

NAME = "table8_obstacle"
# row: (recipe of model and learner, model fields), the paper's (online, offline) success
ROWS = {"dreaming (`obstacle` recipe)": ("obstacle", ()),
        "object-occupancy state (paper settings)": ("paper", ("model.variant=occupancy",))}
PAPER = {"dreaming (`obstacle` recipe)": ("75%", "70%"), "object-occupancy state (paper settings)": ("38%", "50%"),
         "constant forward": ("-", "-")}


def online(args, policy: str, seed: int) -> dict:
    return common.evaluated(policy, "eval_online_table8", seed, "--mode", "online", "--obstacle", "--targets",
                            "seen", *(["--trials", str(args.online_trials)] if args.online_trials else []))


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--runs", help="recordings, models and policies (default: runs/table8; --quick: runs/table8-quick)")
    common.add_arguments(p, online=True, model_set=True)
    args = p.parse_args(argv)
    from dreamjax import config as C

    seeds = C.seeds(args.seeds)
    args.runs = args.runs or ("runs/table8-quick" if args.quick else "runs/table8")
    rec, eval_data = os.path.join(args.runs, "rec"), os.path.join(args.runs, "eval")
    collect = common.QUICK_COLLECT if args.quick else ()
    if args.quick:
        common.collect_if_missing(eval_data, "--recipe", "obstacle", *common.QUICK_EVAL_COLLECT, "--seed", "2")
        args.overrides = [*common.QUICK_LEARN, *args.overrides]
        args.trials, args.online_trials = args.trials or common.QUICK_TRIALS, args.online_trials or 2
    else:
        common.collect_if_missing(eval_data, "--recipe", "obstacle", "--episodes", "100", "--steps", "20", "--seed",
                                  "2", "--near-fraction", "0", "--far-fraction", "0", "--straight-fraction", "0")
    common.collect_if_missing(rec, "--recipe", "obstacle", *collect, "--seed", "1")  # every row's recording
    table = {}
    for row, (recipe, fields) in ROWS.items():
        quick = common.quick_model_sets(recipe) if args.quick else ()
        got = common.model_and_policies(args.runs, recipe, recipe, rec, (), [*quick, *args.model_overrides, *fields],
                                        args.overrides, eval_data, seeds, args.trials)
        learned = os.path.join(args.runs, f"learn_{recipe}")
        got["online"] = [online(args, os.path.join(learned, f"seed_{s}"), s) for s in seeds]
        table[row] = got
    policy = common.constant_forward(args.runs, "constant", os.path.join(args.runs, "model_obstacle"), seeds[0])
    table["constant forward"] = {"policies": [common.offline_row(policy, seeds[0], eval_data, args.trials)],
                                 "online": [online(args, policy, seeds[0])]}
    rate = lambda rs: res.spread([r["success_rate"] for r in rs], 100, unit="%")
    lines = [[row, rate(got["online"]), rate(got["policies"]), *PAPER[row]] for row, got in table.items()]
    mean = {row: float(np.mean([r["success_rate"] for r in got["online"]])) for row, got in table.items()}
    dreaming, occupancy = list(ROWS)
    order = [res.Ordering(f"online, dreaming above the {other}", mean[dreaming] > mean[other],
                          f"{100 * mean[dreaming]:.1f}% vs {100 * mean[other]:.1f}%")
             for other in (occupancy, "constant forward")]
    first = table[dreaming]
    result = res.Result(NAME, "Table VIII: approaching the target past a standing pipe", common.command(NAME, argv),
                        "obstacle", seeds,
                        res.markdown_table(["state", "online, with the pipe", "offline", "paper: online",
                                            "paper: offline"], lines)
                        + f"\n\nSuccess (mean +- std over learner seeds, each in brackets): online over "
                        f"{first['online'][0]['trials']} trials each at the seen targets with the pipe, offline over "
                        f"{first['policies'][0]['trials']} trials from `{eval_data}` (its dead reckoning does not see "
                        f"the pipe).", {"table": table, "paper": PAPER}, order, quick=args.quick)
    md, _ = res.write(result, common.results_dir(args))
    print(open(md).read())
    return result


if __name__ == "__main__":
    main()
