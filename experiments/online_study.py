"""Paper Tables IV and V: approach and avoid, offline and online at seen and unseen targets, against constant forward.

    python -m experiments.online_study --model runs/ta0-rc [--eval-data data/appr_eval_s2] [--seeds 0:4]
        [--tasks approach,avoid] [--unseen unseen-wide] [--set ...] [--quick]

For each task, learns the recipe of that name (``approach``, ``avoid``: both learn
in the same dreaming model, the approach recipe's) for all seeds in one ``learn
--seeds`` job, and constant forward once; evaluates every policy offline on
``--eval-data`` (Table IV's protocol) and online in the office at the seen targets
and at ``--unseen`` (forty never-recorded objects by default; Table V's protocol
in simulation), the trials' seed being the learn seed. Writes the table (mean,
standard deviation and every seed; avoid with its mean final distance) beside the
paper's numbers for its conv model, and whether each learned policy beats constant
forward, to ``results/online_study.md`` and ``.json``. Finished policies and
evaluations are reused. ``--quick`` records a tiny recording, trains a tiny approach
model and runs tiny learners and a few trials.
"""

from __future__ import annotations

import argparse
import os

import numpy as np

from experiments import common
from experiments import results as res

NAME = "online_study"
TASKS = ("approach", "avoid")
COLUMNS = ("offline", "seen", "unseen")
# Paper, Dreaming (conv): Table IV offline (approach success, avoid mean distance) and
# Table V real robot (success at seen and unseen targets).
PAPER_CONV = {"approach": {"offline": "62%", "seen": "47%", "unseen": "40%"},
              "avoid": {"offline": "1.8 m", "seen": "100%", "unseen": "20%"}}


def quick_inputs(args) -> None:
    """``--quick``: a tiny approach-recipe recording, evaluation recording and model under ``--runs``."""
    args.eval_data, args.model = common.quick_model(args.runs, "approach")
    args.overrides = [*common.QUICK_LEARN, *args.overrides]
    args.trials, args.online_trials = args.trials or common.QUICK_TRIALS, args.online_trials or 2


def evaluate(args, policy: str, seed: int, column: str) -> dict:
    """One evaluation of ``policy`` (reused where it exists): offline, or online at the seen or unseen targets."""
    r = common.evaluate_column(args, policy, seed, "eval_study", column)
    return {"seed": seed, "success_rate": r["success_rate"], "mean_distance_m": r["mean_distance_m"],
            "trials": r["trials"]}


def learn(args, task: str, learner: str, seeds: list) -> str:
    algo = ["--algo", "constant", "--task", task] if learner == "constant" else []
    return common.learn(os.path.join(args.runs, f"{task}-{learner}"), "--model", args.model, "--recipe", task, *algo,
                        "--seeds", common.seeds_text(seeds),
                        *(["--set", *args.overrides] if args.overrides and learner != "constant" else []))


def cell(rows: list, task: str) -> str:
    text = res.spread([r["success_rate"] for r in rows], 100, unit="%")
    if task == "avoid":
        text += f", {np.mean([r['mean_distance_m'] for r in rows]):.2f} m"
    return text


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--model", help="an approach-recipe train-model run folder")
    p.add_argument("--runs", help="policy folders (default: <model>-study; --quick: runs/study-quick)")
    p.add_argument("--eval-data", help="offline trials' recording (default: the model's held-out episodes)")
    p.add_argument("--tasks", default=",".join(TASKS))
    common.add_arguments(p, online=True, unseen=True)
    args = p.parse_args(argv)
    from dreamjax import config as C

    if not args.model and not args.quick:
        p.error("--model is required (an approach-recipe model), or --quick")
    seeds = C.seeds(args.seeds)
    args.runs = args.runs or ("runs/study-quick" if args.quick else os.path.normpath(args.model) + "-study")
    if args.quick:
        quick_inputs(args)
    table, rows, order = {}, [], []
    for task in args.tasks.split(","):
        table[task] = {}
        for learner, learner_seeds in (("recipe", seeds), ("constant", seeds[:1])):
            out = learn(args, task, learner, learner_seeds)
            table[task][learner] = {c: [evaluate(args, os.path.join(out, f"seed_{s}"), s, c) for s in learner_seeds]
                                    for c in COLUMNS}
        for learner in ("recipe", "constant"):
            name = f"`{task}` recipe" if learner == "recipe" else "constant forward"
            rows.append([task, name, *(cell(table[task][learner][c], task) for c in COLUMNS),
                         ", ".join(PAPER_CONV[task].values()) if learner == "recipe" else "-"])
        for c in COLUMNS:
            ours, const = (np.mean([r["success_rate"] for r in table[task][k][c]]) for k in ("recipe", "constant"))
            order.append(res.Ordering(f"{task}, {c}: the learned policy above constant forward", bool(ours > const),
                                      f"{100 * ours:.1f}% vs {100 * const:.1f}%"))
    header = ["task", "policy", "offline", "online, seen targets", f"online, unseen ({args.unseen})",
              "paper (conv): offline, real robot seen, unseen"]
    first = table[next(iter(table))]["recipe"]
    note = (f"Success rate (mean +- std over learner seeds, each in brackets; avoid: never within 20 cm, and the mean "
            f"final distance): offline over {first['offline'][0]['trials']} trials from `{args.eval_data}`, online "
            f"over {first['seen'][0]['trials']} trials each in the PyBullet office; model `{args.model}`. The "
            f"paper's offline avoid column is the mean distance, its online columns are 15 (approach) and 10 "
            f"(avoid) real-robot trials.")
    result = res.Result(NAME, "Tables IV and V: approach and avoid offline and online, against constant forward",
                        common.command(NAME, argv), ", ".join(table), seeds,
                        res.markdown_table(header, rows) + "\n\n" + note,
                        {"model": args.model, "eval_data": args.eval_data, "unseen": args.unseen, "table": table,
                         "paper_conv": PAPER_CONV}, order, quick=args.quick)
    md, _ = res.write(result, common.results_dir(args))
    print(open(md).read())
    return result


if __name__ == "__main__":
    main()
