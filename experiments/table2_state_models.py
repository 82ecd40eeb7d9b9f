"""Paper Table II: normalised L1 distances D1, D2 of the state models.

    python -m experiments.table2_state_models [--data data/office5k] [--runs runs/table2] [--epochs 20]
        [--variants conv,tsd] [--seeds 0,1,2] [--eval-data data/office_eval]

Records the 5,000-action recording if it is missing, trains each variant and seed in
its own process (structural choices are separate processes; run folders
``<runs>/<variant>_seed<N>``), evaluates it on the held-out episodes and prints the
table, with the mean and the spread over seeds when there are several, and beside it
how much of the change of view the decoded dream draws at its longest horizon
("followed" of evaluate-model's dreamed views); everything lands in ``--runs`` (``table2.json``, updated per variant).
``--eval-data`` also scores every model on all episodes of a second recording, the
same pairs for every seed. With several seeds, each variant's D2 is also compared
with conv's at the same seed, whose model saw the same split: the
mean +- std of the difference, at how many seeds it is above zero, and the paired t.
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
    p.add_argument("--eval-data", default="", help="also score every model on all episodes of this recording")
    p.add_argument("--set", dest="overrides", nargs="*", default=[])
    args = p.parse_args(argv)
    if args.eval_data and os.path.realpath(args.eval_data) == os.path.realpath(args.data):
        p.error(f"--eval-data {args.eval_data} is the training recording; its episodes were trained on")
    seeds = [int(x) for x in args.seeds.split(",")]
    if not os.path.exists(os.path.join(args.data, "manifest.json")):
        run("collect", "--recipe", "paper", "--out", args.data, "--episodes", "50", "--steps", "100", "--seed", "1")
    rows = {}
    for v in args.variants.split(","):
        rows[v] = [train_and_evaluate(args, v, seed) for seed in seeds]
    other = eval_name(args.eval_data)
    print(f"\n{'model':<16} {'D1':>13} {'D2':>13} {'recon':>7} {'goal P':>7} {'goal R':>7} {'followed':>13}"
          + (f" {'D2 ' + other:>15}" if other else "") + "   paper D1, D2"
          + f"   ({len(seeds)} seed{'s' * (len(seeds) > 1)}: mean +- std)")
    for v, ms in rows.items():
        def col(key, width=13):
            return f"{spread([m[key] for m in ms]):>{width}}"
        print(f"{v:<16} {col('D1')} {col('D2')} {col('recon_mse', 7)} {col('goal_precision', 7)} "
              f"{col('goal_recall', 7)} {col('followed')}"
              + (f" {spread([m['eval_data']['D2'] for m in ms]):>15}" if other else "")
              + f"   {PAPER[v][0]:.2f}, {PAPER[v][1]:.3f}")
    if len(seeds) > 1 and "conv" in rows and len(rows) > 1:
        print("\nD2 minus conv's D2 at the same seed (mean +- std; seeds where it is above zero):")
        for v in (v for v in rows if v != "conv"):
            print(f"{v:<16} held-out {paired(rows[v], rows['conv'], lambda m: m['D2'])}"
                  + (f"   {other} {paired(rows[v], rows['conv'], lambda m: m['eval_data']['D2'])}" if other else ""))
    path = os.path.join(args.runs, "table2.json")
    table = json.load(open(path)) if os.path.exists(path) else {}
    table.update(rows)  # variants not run this time keep their rows
    with open(path, "w") as fh:
        json.dump(table, fh, indent=2)


def eval_name(path: str) -> str:
    """The --eval-data recording's name: its column header and ``eval_<name>.json``."""
    return os.path.basename(os.path.normpath(path))


def spread(values) -> str:
    """'mean +- std' of the values that are not None ('n/a' if none are; no spread for one)."""
    x = np.array([np.nan if v is None else v for v in values], float)
    return "n/a" if np.isnan(x).all() else f"{np.nanmean(x):.3f}" + (f" +- {np.nanstd(x):.3f}" if len(x) > 1 else "")


def paired(rows, conv_rows, d2) -> str:
    """The difference d2(row) - d2(conv's row) over the n seeds both have, as
    'mean +- std (k of n; paired t T, n-1 df)', k the seeds where it is above zero and
    T = mean / (s / sqrt(n)) with s the sample std (no t for one seed or no spread)."""
    conv = {r["seed"]: d2(r) for r in conv_rows}
    diff = np.array([d2(r) - conv[r["seed"]] for r in rows if r["seed"] in conv])
    if not len(diff):
        return "n/a (no common seeds)"
    n, s = len(diff), diff.std(ddof=1) if len(diff) > 1 else 0.0
    t = f"; paired t {diff.mean() / (s / np.sqrt(n)):.2f}, {n - 1} df" if s > 0 else ""
    return f"{diff.mean():+.4f} +- {diff.std():.4f} ({(diff > 0).sum()} of {n}{t})"


def train_and_evaluate(args, variant: str, seed: int) -> dict:
    """Train (or resume, or reuse) one variant at one seed; its evaluate-model metrics."""
    out = os.path.join(args.runs, f"{variant}_seed{seed}")
    state = os.path.join(out, "state.json")
    done = os.path.exists(state) and json.load(open(state))["epoch"] >= args.epochs
    if not done:
        resume = ["--resume"] if os.path.exists(state) else []
        new = ["--recipe", "paper", "--data", args.data, "--set", f"model.variant={variant}",
               f"train.epochs={args.epochs}", f"seed={seed}", *args.overrides]
        run("train-model", "--out", out, *(resume or new))
    metrics = os.path.join(out, "eval.json")
    run("evaluate-model", "--model", out, "--json", metrics)
    m = json.load(open(metrics))
    views = m.get("dream_views")  # None without a decoder
    row = {"seed": seed, **m, "followed": views[max(views, key=int)]["followed"] if views else None}
    if args.eval_data:
        other = os.path.join(out, f"eval_{eval_name(args.eval_data)}.json")
        run("evaluate-model", "--model", out, "--data", args.eval_data, "--json", other)
        row["eval_data"] = {k: v for k, v in json.load(open(other)).items() if k != "dream_views"}
    return row


if __name__ == "__main__":
    main()
