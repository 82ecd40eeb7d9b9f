"""Paper Table II: normalised L1 distances D1, D2 of the state models.

    python -m experiments.table2_state_models [--data data/office5k] [--runs runs/table2] [--epochs 20]

Records the 5,000-action recording if it is missing, trains each variant in its own
process (structural choices are separate processes), evaluates it on the held-out
episodes and prints the table; everything lands in ``--runs`` (``table2.json``).
Finished runs are kept and reused, interrupted ones resumed. Standard-ImageNet needs a
pretrained extractor file: ``--variants imagenet --set model.features=PATH.npz``.
"""

from __future__ import annotations

import argparse
import json
import os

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
    p.add_argument("--set", dest="overrides", nargs="*", default=[])
    args = p.parse_args(argv)
    if not os.path.exists(os.path.join(args.data, "manifest.json")):
        run("collect", "--out", args.data, "--episodes", "50", "--steps", "100", "--seed", "1")
    rows = {}
    for v in args.variants.split(","):
        out = os.path.join(args.runs, v)
        state = os.path.join(out, "state.json")
        done = os.path.exists(state) and json.load(open(state))["epoch"] >= args.epochs
        if not done:
            resume = ["--resume"] if os.path.exists(state) else []
            run("train-model", "--out", out, *(resume or ["--data", args.data, "--set", f"model.variant={v}",
                                                          f"train.epochs={args.epochs}", *args.overrides]))
        metrics = os.path.join(out, "eval.json")
        run("evaluate-model", "--model", out, "--json", metrics)
        rows[v] = json.load(open(metrics))
    print(f"\n{'model':<16} {'D1':>6} {'D2':>6} {'recon':>7} {'goal P':>7} {'goal R':>7}   paper D1, D2")
    for v, m in rows.items():
        f = lambda x: "   n/a" if x is None else f"{x:6.3f}"
        print(f"{v:<16} {f(m['D1'])} {f(m['D2'])} {f(m['recon_mse']):>7} {f(m['goal_precision']):>7} "
              f"{f(m['goal_recall']):>7}   {PAPER[v][0]:.2f}, {PAPER[v][1]:.3f}")
    with open(os.path.join(args.runs, "table2.json"), "w") as fh:
        json.dump(rows, fh, indent=2)


if __name__ == "__main__":
    main()
