"""Paper Table II: normalised L1 distances D1, D2 of the state models.

    python -m experiments.table2_state_models [--data data/office5k] [--runs runs/table2] [--epochs 20]
        [--variants conv,tsd] [--seeds 0:4] [--eval-data data/office_eval] [--quick]

Records the 5,000-action recording if it is missing, trains each variant and seed in
its own process (structural choices are separate processes; run folders
``<runs>/<variant>_seed<N>``), evaluates it on the held-out episodes and prints the
table, with the mean and the spread over seeds when there are several, and beside it
how much of the change of view the decoded dream draws at its longest horizon
("followed" of evaluate-model's dreamed views), and whether the paper's D2 orderings
hold (conv below linear below Standard-Reward, TSD at most conv); the runs land in
``--runs`` (``table2.json``, updated per variant), the table in
``results/table2_state_models.md`` and ``.json``. ``--quick`` trains every variant
for one epoch on a tiny recording (into ``--runs`` and its ``results/``).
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

from dreamjax import config as C
from experiments import common
from experiments import results as res
from experiments.common import run

VARIANTS = ("standard_reward", "e2c", "linear", "conv", "tsd")
NAME = "table2_state_models"
PAPER = {"standard_reward": (0.97, 0.729), "e2c": (0.95, 0.82), "linear": (0.82, 0.558), "conv": (0.71, 0.448),
         "tsd": (0.68, 0.412), "imagenet": (0.98, 0.741)}


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", default="data/office5k")
    p.add_argument("--runs", help="model folders (default: runs/table2; --quick: runs/table2-quick)")
    p.add_argument("--epochs", type=int, help="training epochs (default 20; --quick 1)")
    p.add_argument("--variants", default=",".join(VARIANTS))
    p.add_argument("--seeds", default="0", help="training seeds, e.g. 0,1,2 or 0:4")
    p.add_argument("--eval-data", default="", help="also score every model on all episodes of this recording")
    p.add_argument("--set", dest="overrides", nargs="*", default=[])
    p.add_argument("--quick", action="store_true", help="a tiny recording and models: checks the pipeline")
    p.add_argument("--results", help="where the .md and .json go (default: results/; --quick: <runs>/results)")
    args = p.parse_args(argv)
    args.runs = args.runs or ("runs/table2-quick" if args.quick else "runs/table2")
    if args.quick:
        args.data = os.path.join(args.runs, "rec")
        common.collect_if_missing(args.data, *common.QUICK_COLLECT, "--seed", "1")
        args.overrides = [*common.QUICK_MODEL, *args.overrides]
    args.epochs = args.epochs or (1 if args.quick else 20)
    if args.eval_data and os.path.realpath(args.eval_data) == os.path.realpath(args.data):
        p.error(f"--eval-data {args.eval_data} is the training recording; its episodes were trained on")
    seeds = C.seeds(args.seeds)
    common.collect_if_missing(args.data, "--recipe", "paper", "--episodes", "50", "--steps", "100", "--seed", "1")
    rows = {}
    for v in args.variants.split(","):
        rows[v] = [train_and_evaluate(args, v, seed) for seed in seeds]
    other = eval_name(args.eval_data)
    header = ["model", "D1", "D2", "recon", "goal P", "goal R", "followed", *([f"D2 {other}"] if other else []),
              "paper D1, D2"]
    lines = []
    for v, ms in rows.items():
        col = lambda key: res.spread([m[key] for m in ms], digits=3)
        lines.append([v, col("D1"), col("D2"), col("recon_mse"), col("goal_precision"), col("goal_recall"),
                      col("followed"), *([res.spread([m["eval_data"]["D2"] for m in ms], digits=3)] if other else []),
                      f"{PAPER[v][0]:.2f}, {PAPER[v][1]:.3f}"])
    notes = []
    if len(seeds) > 1 and "conv" in rows and len(rows) > 1:
        for v in (v for v in rows if v != "conv"):
            notes.append(f"{v}: D2 minus conv's D2 at the same seed (mean +- std; seeds where it is above zero): "
                         f"held-out {paired(rows[v], rows['conv'], lambda m: m['D2'])}"
                         + (f"; {other} {paired(rows[v], rows['conv'], lambda m: m['eval_data']['D2'])}" if other
                            else ""))
    path = os.path.join(args.runs, "table2.json")
    table = json.load(open(path)) if os.path.exists(path) else {}
    table.update(rows)  # variants not run this time keep their rows
    with open(path, "w") as fh:
        json.dump(table, fh, indent=2)
    result = res.Result(NAME, "Table II: normalised L1 distances D1, D2 of the state models",
                        common.command(NAME, argv), "paper", seeds,
                        res.markdown_table(header, lines) + f"\n\nLower is better; mean +- std over training seeds "
                        f"(each seed in brackets), {args.epochs} epoch{'s' * (args.epochs != 1)} on `{args.data}`, scored on its held-out "
                        f"episodes" + (f" and on all of `{args.eval_data}`" if other else "") + ".",
                        {"data": args.data, "epochs": args.epochs, "rows": rows, "paper": PAPER},
                        orderings(rows), notes, quick=args.quick)
    md, _ = res.write(result, common.results_dir(args))
    print(open(md).read())
    return result


def orderings(rows: dict) -> list:
    """The paper's D2 orderings among the variants run: conv below linear below
    Standard-Reward (lower is better), TSD at most conv's."""
    d2 = {v: float(np.mean([m["D2"] for m in ms])) for v, ms in rows.items()}
    out = []
    for better, worse in (("conv", "linear"), ("linear", "standard_reward")):
        if better in d2 and worse in d2:
            out.append(res.Ordering(f"D2 of {better} below {worse}'s", d2[better] < d2[worse],
                                    f"{d2[better]:.3f} vs {d2[worse]:.3f}"))
    if "tsd" in d2 and "conv" in d2:
        out.append(res.Ordering("D2 of TSD at most conv's", d2["tsd"] <= d2["conv"],
                                f"{d2['tsd']:.3f} vs {d2['conv']:.3f}"))
    return out


def eval_name(path: str) -> str:
    """The --eval-data recording's name: its column header and ``eval_<name>.json`` ("" for none)."""
    return os.path.basename(os.path.normpath(path)) if path else ""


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
