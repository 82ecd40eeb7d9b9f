"""Paper Tables IX-XI: input resolution, state grid and action representation of the dreaming model.

    python -m experiments.model_studies [--studies input,grid,action] [--recipe approach] [--seeds 0:4]
        [--set ...] [--model-set ...] [--quick]

Each study changes one model field of the recipe (``input``: the recording's and the
model's image size, 32-256 pixels, each recorded with seed 1 and evaluated on a
held-out recording of its own size, seed 2; ``grid``: the state's grid, 1x1-8x8;
``action``: the action representation, linear / spatial / conv), and for every value
records (one recording per image size, shared by the studies), trains, scores D2 (Eq. 5) on the held-out
recording's pairs, learns the recipe's learner for all seeds in one job and evaluates
each seed offline (``common.model_and_policies``). Writes one table per study beside
the paper's (TSD) success, and whether the paper's best value is also ours, to
``results/model_studies.md`` and ``.json``. Finished stages are reused. ``--quick``:
two values per study on a tiny recording, model and learner.
"""

from __future__ import annotations

import argparse
import os

import numpy as np

from experiments import common
from experiments import results as res

NAME = "model_studies"
# study: (the field, the values, the paper's offline approach success per value, its best value)
STUDIES = {
    "input": ("image size", (32, 64, 128, 256), {32: 0.55, 64: 0.65, 128: 0.59, 256: 0.48}),
    "grid": ("model.grid", (1, 2, 4, 8), {1: 0.39, 2: 0.65, 4: 0.60, 8: 0.42}),
    "action": ("model.action_rep", ("linear", "spatial", "conv"), {"linear": 0.48, "spatial": 0.57, "conv": 0.65}),
}
QUICK_VALUES = {"input": (32, 64), "grid": (1, 2), "action": ("linear", "conv")}


def eval_recording(args, size: int) -> str:
    """The held-out recording at ``size`` pixels (recorded where missing)."""
    path = os.path.join(args.runs, f"eval_{size}")
    if args.quick:
        common.collect_if_missing(path, *common.QUICK_EVAL_COLLECT, "--image-size", str(size), "--seed", "2")
    else:
        common.collect_if_missing(path, "--episodes", "100", "--steps", "20", "--seed", "2", "--near-fraction", "0",
                                  "--segmentation", "--image-size", str(size))
    return path


def study(args, name: str, seeds: list) -> dict:
    """Every value of study ``name``: ``{value: {"D2", "policies"}}``."""
    field, values, _ = STUDIES[name]
    values = QUICK_VALUES[name] if args.quick else values
    base = common.QUICK_COLLECT if args.quick else ()
    rows = {}
    for v in values:
        size = v if name == "input" else (32 if args.quick else 64)
        collect = [*base, "--image-size", str(size)]
        model_sets = list(args.model_overrides) + ([] if name == "input" else [f"{field}={v}"])
        rec = os.path.join(args.runs, f"rec_{size}")  # the grid and action studies share one recording
        rows[v] = common.model_and_policies(os.path.join(args.runs, name), f"{v}", args.recipe, rec, collect,
                                            model_sets, args.overrides, eval_recording(args, size), seeds,
                                            args.trials)
    return rows


def ordering(name: str, rows: dict) -> res.Ordering:
    """The paper's best value of the study is also ours (mean offline success)."""
    paper = STUDIES[name][2]
    ours = {v: float(np.mean([r["success_rate"] for r in got["policies"]])) for v, got in rows.items()}
    best_paper = max((v for v in ours if v in paper), key=paper.get, default=None)
    best = max(ours, key=ours.get)
    return res.Ordering(f"{name}: the paper's best value ({best_paper}) is also ours",
                        best_paper is not None and ours[best_paper] >= ours[best],
                        ", ".join(f"{v}: {100 * s:.1f}%" for v, s in ours.items()))


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--studies", default=",".join(STUDIES))
    p.add_argument("--recipe", default="approach")
    p.add_argument("--runs", help="recordings, models and policies (default: runs/model-studies; --quick: "
                                  "runs/model-studies-quick)")
    common.add_arguments(p, model_set=True)
    args = p.parse_args(argv)
    from dreamjax import config as C

    seeds = C.seeds(args.seeds)
    args.runs = args.runs or ("runs/model-studies-quick" if args.quick else "runs/model-studies")
    if args.quick:
        args.model_overrides = [*common.QUICK_RECIPE_MODEL, *args.model_overrides]
        args.overrides = [*common.QUICK_LEARN, *args.overrides]
        args.trials = args.trials or common.QUICK_TRIALS
    tables, data, order = [], {}, []
    for name in args.studies.split(","):
        if name not in STUDIES:
            p.error(f"--studies: unknown study {name!r} (known: {', '.join(STUDIES)})")
        rows = study(args, name, seeds)
        field, _, paper = STUDIES[name]
        lines = [[str(v), f"{got['D2']:.3f}", res.spread([r["success_rate"] for r in got["policies"]], 100, unit="%"),
                  f"{100 * paper[v]:.0f}%" if v in paper else "-"] for v, got in rows.items()]
        tables.append(f"**{name}** (`{field}`)\n\n" + res.markdown_table([field, "D2 (Eq. 5)", "offline approach "
                                                                           "success", "paper (TSD)"], lines))
        data[name] = {str(v): got for v, got in rows.items()}
        order.append(ordering(name, rows))
    trials = next(iter(next(iter(data.values())).values()))["policies"][0]["trials"]
    result = res.Result(NAME, "Tables IX-XI: input resolution, state grid and action representation",
                        common.command(NAME, argv), args.recipe, seeds,
                        "\n\n".join(tables) + f"\n\nSuccess over {trials} offline trials per policy (mean +- std over "
                        f"learner seeds, each in brackets), D2 on the held-out recording's pairs; the "
                        f"`{args.recipe}` recipe with one field changed per row.",
                        {"studies": data, "paper_tsd": {k: {str(v): s for v, s in STUDIES[k][2].items()}
                                                        for k in STUDIES}}, order, quick=args.quick)
    md, _ = res.write(result, common.results_dir(args))
    print(open(md).read())
    return result


if __name__ == "__main__":
    main()
