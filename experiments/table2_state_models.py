"""Paper Table II: normalised L1 distances D1, D2 of the state models.

    python -m experiments.table2_state_models [--data data/office5k] [--runs runs/table2] [--epochs 20]
        [--variants conv,tsd] [--seeds 0,1,2]

Records the 5,000-action recording if it is missing, trains each variant and seed in
its own process (structural choices are separate processes; run folders
``<runs>/<variant>_seed<N>``), evaluates it on the held-out episodes and prints the
table, with the mean and the spread over seeds when there are several, and beside it
how much of the change of view the decoded dream draws at its longest horizon
("followed" of evaluate-model's dreamed views); everything lands in ``--runs`` (``table2.json``, updated per variant).
Finished runs are kept and reused, interrupted ones resumed. Standard-ImageNet needs a
pretrained extractor file: ``--variants imagenet --set model.features=PATH.npz``.
"""

from __future__ import annotations

import argparse
import json
import os

import numpy as np

from experiments.shell import run

VARIANTS = ("standard_reward", "e2c", "linear", "conv", "tsd")
PAPER = {"standard_reward": (0.97, 0.729), "e2c": (0.95, 0.82), "linear": (0.82, 0.558), "conv": (0.71, 0.448),
         "tsd": (0.68, 0.412), "imagenet": (0.98, 0.741)}


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", default="data/office5k")
    p.add_argument("--runs", default="runs/table2")
    p.add_argument("--epochs", type=int, default=20)
    p.add_argument("--variants", default=",".join(VARIANTS))
    p.add_argument("--seeds", default="0", help="comma-separated training seeds")
    p.add_argument("--set", dest="overrides", nargs="*", default=[])
    args = p.parse_args(argv)
    seeds = [int(x) for x in args.seeds.split(",")]
    if not os.path.exists(os.path.join(args.data, "manifest.json")):
        run("collect", "--out", args.data, "--episodes", "50", "--steps", "100", "--seed", "1")
    rows = {}
    for v in args.variants.split(","):
        rows[v] = [train_and_evaluate(args, v, seed) for seed in seeds]
    print(f"\n{'model':<16} {'D1':>13} {'D2':>13} {'recon':>7} {'goal P':>7} {'goal R':>7} {'followed':>13}"
          f"   paper D1, D2"
          f"   ({len(seeds)} seed{'s' * (len(seeds) > 1)}: mean +- std)")
    for v, ms in rows.items():
        def f(key, width=13):
            x = np.array([np.nan if m[key] is None else m[key] for m in ms], float)
            text = "n/a" if np.isnan(x).all() else f"{x.mean():.3f}" + (f" +- {x.std():.3f}" if len(x) > 1 else "")
            return f"{text:>{width}}"
        print(f"{v:<16} {f('D1')} {f('D2')} {f('recon_mse', 7)} {f('goal_precision', 7)} {f('goal_recall', 7)} "
              f"{f('followed')}   "
              f"{PAPER[v][0]:.2f}, {PAPER[v][1]:.3f}")
    path = os.path.join(args.runs, "table2.json")
    table = json.load(open(path)) if os.path.exists(path) else {}
    table.update(rows)  # variants not run this time keep their rows
    with open(path, "w") as fh:
        json.dump(table, fh, indent=2)


def train_and_evaluate(args, variant: str, seed: int) -> dict:
    """Train (or resume, or reuse) one variant at one seed; its evaluate-model metrics."""
    out = os.path.join(args.runs, f"{variant}_seed{seed}")
    state = os.path.join(out, "state.json")
    done = os.path.exists(state) and json.load(open(state))["epoch"] >= args.epochs
    if not done:
        resume = ["--resume"] if os.path.exists(state) else []
        run("train-model", "--out", out, *(resume or ["--data", args.data, "--set", f"model.variant={variant}",
                                                      f"train.epochs={args.epochs}", f"seed={seed}",
                                                      *args.overrides]))
    metrics = os.path.join(out, "eval.json")
    run("evaluate-model", "--model", out, "--json", metrics)
    m = json.load(open(metrics))
    views = m.get("dream_views")  # None without a decoder
    return {"seed": seed, **m, "followed": views[max(views, key=int)]["followed"] if views else None}


if __name__ == "__main__":
    main()
