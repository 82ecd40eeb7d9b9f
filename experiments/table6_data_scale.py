"""Paper Table VI: the dreaming model and its policies from 1,000 to 40,000 recorded actions.

    python -m experiments.table6_data_scale [--recipe approach] [--actions 1000,2000,5000,10000,20000,40000]
        [--seeds 0:4] [--eval-data data/appr_eval_s2] [--set ...] [--quick]

For each number of actions, records that many with the recipe's collection (its
episode length, seed 1), trains the recipe's model on it, scores D2 (Eq. 5) on the
evaluation recording's pairs, learns the recipe's learner for all seeds in one
``learn --seeds`` job and evaluates each seed offline on the evaluation recording
(its approach trials), and constant forward in the same model (its detector ends
the trials) at the first seed. Writes the table beside the paper's (TSD) numbers,
whether more data did better (D2 not rising and success not falling from each size to the
next), and ``table6_data_scale.png`` (success and D2 against the actions) to
``results/``. Finished stages are reused. ``--quick`` runs 48 and 96 actions of a
tiny recording with a tiny model and learner.
"""

from __future__ import annotations

import argparse
import os

import numpy as np

from experiments import common
from experiments import results as res

NAME = "table6_data_scale"
PAPER_TSD = {1000: (0.57, 0.56), 2000: (0.52, 0.58), 5000: (0.49, 0.63), 10000: (0.45, 0.64), 20000: (0.41, 0.65),
             40000: (0.40, 0.65)}  # actions: (D2, offline approach success)


def one_size(args, actions: int, seeds: list) -> dict:
    """Record, train, score and learn at ``actions`` actions (``common.model_and_policies``)."""
    from dreamjax import recipes

    steps = common.QUICK_STEPS if args.quick else recipes.collect_config(args.recipe).steps
    episodes = max(1, actions // steps)
    got = common.model_and_policies(args.runs, str(actions), args.recipe, os.path.join(args.runs, f"rec_{actions}"),
                                    [*(common.QUICK_WORLD if args.quick else ()), "--episodes", str(episodes),
                                     "--steps", str(steps)], args.model_overrides, args.overrides, args.eval_data,
                                    seeds, args.trials, constant=True)
    return {"actions": episodes * steps, "episodes": episodes, **got}


def orderings(sizes: dict) -> list:
    """More data did better: from each size to the next, D2 did not rise and the mean success did not fall."""
    ns = sorted(sizes)
    d2 = [sizes[n]["D2"] for n in ns]
    ok = [float(np.mean([r["success_rate"] for r in sizes[n]["policies"]])) for n in ns]
    return [res.Ordering("more data, lower D2 (each size to the next)", all(b <= a for a, b in zip(d2, d2[1:])),
                         ", ".join(f"{n}: {v:.3f}" for n, v in zip(ns, d2))),
            res.Ordering("more data, higher offline approach success (each size to the next)",
                         all(b >= a for a, b in zip(ok, ok[1:])),
                         ", ".join(f"{n}: {100 * v:.1f}%" for n, v in zip(ns, ok)))]


def plot(sizes: dict, path: str) -> None:
    """Offline success (mean and every seed) and D2 against the recorded actions."""
    from dreamjax import draw

    ns = sorted(sizes)
    series = {"offline success": [float(np.mean([r["success_rate"] for r in sizes[n]["policies"]])) for n in ns],
              "D2": [sizes[n]["D2"] for n in ns]}
    img = draw.line_plot(series, "Table VI: offline approach success and D2", "recorded actions: "
                         + ", ".join(f"{n:,}" for n in ns))
    draw.save(path, img)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--recipe", default="approach")
    p.add_argument("--actions", default="1000,2000,5000,10000,20000,40000")
    p.add_argument("--runs", help="recordings, models and policies (default: runs/table6; --quick: runs/table6-quick)")
    p.add_argument("--eval-data", default="data/appr_eval_s2", help="D2 pairs and offline trials (recorded if missing)")
    common.add_arguments(p, model_set=True)
    args = p.parse_args(argv)
    from dreamjax import config as C

    seeds = C.seeds(args.seeds)
    args.runs = args.runs or ("runs/table6-quick" if args.quick else "runs/table6")
    if args.quick:
        args.actions = "48,96" if args.actions == p.get_default("actions") else args.actions
        args.eval_data = os.path.join(args.runs, "eval")
        common.collect_if_missing(args.eval_data, *common.QUICK_EVAL_COLLECT, "--seed", "2")
        args.model_overrides = [*common.QUICK_RECIPE_MODEL, *args.model_overrides]
        args.overrides = [*common.QUICK_LEARN, *args.overrides]
        args.trials = args.trials or common.QUICK_TRIALS
    else:
        common.collect_if_missing(args.eval_data, "--episodes", "100", "--steps", "20", "--seed", "2",
                                  "--near-fraction", "0", "--segmentation")
    sizes = {int(n): one_size(args, int(n), seeds) for n in args.actions.split(",")}
    rows = [[f"{s['actions']:,} ({s['episodes']} episodes)", f"{s['D2']:.3f}",
             res.spread([r["success_rate"] for r in s["policies"]], 100, unit="%"),
             f"{100 * s['constant']['success_rate']:.1f}%",
             f"{PAPER_TSD[n][0]:.2f}, {100 * PAPER_TSD[n][1]:.0f}%" if n in PAPER_TSD else "-"]
            for n, s in sizes.items()]
    root = common.results_dir(args)
    os.makedirs(root, exist_ok=True)
    plot(sizes, os.path.join(root, f"{NAME}.png"))
    trials = next(iter(sizes.values()))["policies"][0]["trials"]
    result = res.Result(NAME, "Table VI: the dreaming model and its policies from 1,000 to 40,000 actions",
                        common.command(NAME, argv), args.recipe, seeds,
                        res.markdown_table(["recorded actions", "D2 (Eq. 5)", "offline approach success",
                                            "constant forward", "paper (TSD): D2, success"], rows)
                        + f"\n\nD2 on the pairs of `{args.eval_data}`, success over {trials} offline trials from "
                        f"it (mean +- std over learner seeds, each in brackets); every size recorded with seed 1 "
                        f"and the `{args.recipe}` recipe. ![success and D2]({NAME}.png)",
                        {"eval_data": args.eval_data, "sizes": sizes, "paper_tsd": PAPER_TSD}, orderings(sizes),
                        quick=args.quick)
    md, _ = res.write(result, root)
    print(open(md).read())
    return result


if __name__ == "__main__":
    main()
