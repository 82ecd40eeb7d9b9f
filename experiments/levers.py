"""The learning-quality levers as an ablation: each of the recipe's learner fields turned off, and the untried ones turned on.

    python -m experiments.levers --model runs/ta1 [--recipe approach] [--levers recipe,no-turn,...]
        [--eval-data data/appr_eval_s2] [--seeds 0:4] [--online-trials 100] [--unseen unseen-wide] [--quick]

Each lever is a set of learner fields on top of the recipe, learned in the same
dreaming model for all seeds in one ``learn --seeds`` job and evaluated per seed
offline, online at the seen targets and online at ``--unseen`` (forty never-recorded
objects by default; the trials' seed is the learn seed). The
levers of the ``approach`` recipe that ask for no new model:

- ``recipe``: the recipe itself; ``no-turn``: without its turn cost (``turn=0``);
  ``no-reach``: goals from the goal detector alone (``reach=0``); ``real-starts``
  against ``combined-starts`` (``starts=combined``);
- ``temperature``: the dream's sampling noise at World Models' 1.15 (``noise=1.15``);
  ``shaping``: potential-based shaping of the goal probability (``shaping=10``);
  ``wide``: wider exploration (``init_std=0.5``).

Levers that need another model (recolouring, a transition ensemble) are model
studies (``experiments.model_studies``, ``--model-set``). Writes the table (mean,
standard deviation and every seed) and the change of each lever against the recipe
to ``results/levers.md`` and ``.json``. ``--quick``: a tiny model, learner and trials.
"""

from __future__ import annotations

import argparse
import os

import numpy as np

from experiments import common
from experiments import results as res

NAME = "levers"
LEVERS = {"recipe": (), "no-turn": ("turn=0",), "no-reach": ("reach=0",), "combined-starts": ("starts=combined",),
          "temperature": ("noise=1.15",), "shaping": ("shaping=10",), "wide": ("init_std=0.5",)}
COLUMNS = ("offline", "seen", "unseen")


def result_of(args, policy: str, seed: int, column: str) -> dict:
    r = common.evaluate_column(args, policy, seed, "eval_levers", column)
    return {"seed": seed, "success_rate": r["success_rate"], "trials": r["trials"]}


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--model", help="a train-model run folder of the recipe")
    p.add_argument("--recipe", default="approach")
    p.add_argument("--levers", default=",".join(LEVERS))
    p.add_argument("--runs", help="policy folders (default: <model>-levers; --quick: runs/levers-quick)")
    p.add_argument("--eval-data", help="offline trials' recording (default: the model's held-out episodes)")
    common.add_arguments(p, online=True, unseen=True)
    args = p.parse_args(argv)
    from dreamjax import config as C

    if not args.model and not args.quick:
        p.error("--model is required, or --quick")
    seeds = C.seeds(args.seeds)
    args.runs = args.runs or ("runs/levers-quick" if args.quick else os.path.normpath(args.model) + "-levers")
    if args.quick:
        args.eval_data, args.model = common.quick_model(args.runs, args.recipe)
        args.overrides = [*common.QUICK_LEARN, *args.overrides]
        args.trials, args.online_trials = args.trials or common.QUICK_TRIALS, args.online_trials or 2
    table = {}
    for lever in args.levers.split(","):
        if lever not in LEVERS:
            p.error(f"--levers: unknown lever {lever!r} (known: {', '.join(LEVERS)})")
        sets = [*args.overrides, *LEVERS[lever]]
        out = common.learn(os.path.join(args.runs, lever), "--model", args.model, "--recipe", args.recipe,
                           "--seeds", common.seeds_text(seeds), *(["--set", *sets] if sets else []))
        table[lever] = {c: [result_of(args, os.path.join(out, f"seed_{s}"), s, c) for s in seeds] for c in COLUMNS}
    mean = {lv: {c: float(np.mean([r["success_rate"] for r in got[c]])) for c in COLUMNS} for lv, got in table.items()}
    base = mean.get("recipe")
    lines = [[f"`{lv}`", " ".join(LEVERS[lv]) or "(the recipe)",
              *(res.spread([r["success_rate"] for r in got[c]], 100, unit="%") for c in COLUMNS),
              *((f"{100 * (mean[lv][c] - base[c]):+.1f}" for c in COLUMNS) if base and lv != "recipe"
               else ("-",) * len(COLUMNS))]
             for lv, got in table.items()]
    first = next(iter(table.values()))
    result = res.Result(NAME, f"The learning-quality levers on the `{args.recipe}` recipe's learner",
                        common.command(NAME, argv), args.recipe, seeds,
                        res.markdown_table(["lever", "fields on top of the recipe", "offline", "online, seen targets",
                                            f"online, unseen ({args.unseen})", "offline vs recipe (points)",
                                            "seen vs recipe (points)", "unseen vs recipe (points)"], lines)
                        + f"\n\nSuccess (mean +- std over learner seeds, each in brackets): offline over "
                        f"{first['offline'][0]['trials']} trials, online over {first['seen'][0]['trials']} trials "
                        f"each; model `{args.model}`.",
                        {"model": args.model, "unseen": args.unseen, "table": table, "levers": LEVERS},
                        quick=args.quick)
    md, _ = res.write(result, common.results_dir(args))
    print(open(md).read())
    return result


if __name__ == "__main__":
    main()
