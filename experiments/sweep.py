"""Sweeps of the learner: numeric fields vmapped in one compiled program, structural ones as separate jobs.

    python -m experiments.sweep --model runs/approach-model --out runs/sweep-lr --seeds 0:4 \
        --sweep rl.lr=0.0003,0.001,0.003 --sweep hidden=16,32 [--recipe approach] [--set turn=0.5 ...] \
        [--evaluate offline --data data/appr_eval_s2] [--launcher local --jobs 2 | --launcher slurm --slurm partition=gpu,time=240]

Each ``--sweep field=v1,v2,...`` is one axis of a grid. Fields that one compiled
program can vary (``dreamjax.learn.common.NUMERIC``: rl.lr, rl.gamma, rl.lam,
init_std, cmaes.std_init, the reward weights) and the seeds run inside one ``learn``
job (``learn --seeds ... --sweep ...``, vmapped over the values); every other field
(``hidden``, ``algo``, ``starts``, a recipe's structural choices) makes one job per
value through the launcher (:mod:`experiments.launch`), into ``OUT/<field>=<value>``.
With ``--evaluate`` every member policy is then evaluated (one job each; the trials'
seed is the member's learn seed; one file per recording or target set, so a second
``--evaluate`` adds its numbers beside the first's). The table (mean, standard
deviation and every member, per grid point) is printed and written to
``OUT/sweep_table.json``.
Finished jobs are reused: rerunning the same command continues an interrupted sweep.
"""

from __future__ import annotations

import argparse
import hashlib
import itertools
import json
import os
import re
import sys

import numpy as np

from dreamjax import config as C
from dreamjax import recipes, runs
from dreamjax.learn import run
from dreamjax.learn.common import NUMERIC, LearnConfig
from experiments import launch as L

TABLE_FILE = "sweep_table.json"


def split_values(text: str) -> list:
    """``0.1,0.2`` -> ``["0.1", "0.2"]``; commas inside brackets stay (``[0,19,0],[0,10,0]``)."""
    return [v.strip() for v in re.split(r",(?![^\[]*\])", text) if v.strip()]


def parse_sweeps(items) -> dict:
    """``["rl.lr=0.001,0.01", "hidden=16,32"]`` -> ``{"rl.lr": ["0.001", "0.01"], "hidden": ["16", "32"]}``."""
    out = {}
    for item in items or ():
        name, eq, text = item.partition("=")
        name = name.strip()
        if not eq or not name or not split_values(text):
            raise ValueError(f"--sweep takes field=v1,v2,..., e.g. rl.lr=0.001,0.01; got {item!r}")
        if name in out:
            raise ValueError(f"--sweep {name}: name each field once")
        out[name] = split_values(text)
    return out


def numeric(name: str, values: list, algos) -> bool:
    """Whether ``name`` can vary inside one compiled program for every learner in ``algos``."""
    if name not in NUMERIC or not all(a in NUMERIC[name] for a in algos):
        return False
    try:
        [float(v) for v in values]
    except ValueError:
        return False
    return True


def plan(args, sweeps: dict) -> tuple[dict, dict]:
    """``(numeric, structural)``: the sweep's fields split by :func:`numeric`; the learners
    are the ``algo`` axis's values, else ``--algo``, else the recipe's (default the model's)."""
    recipe = args.recipe or runs.recipe_of(args.model)
    algos = sweeps.get("algo") or [args.algo or recipes.learn_config(recipe, args.overrides).algo]
    num = {k: v for k, v in sweeps.items() if k != "algo" and numeric(k, v, algos)}
    return num, {k: v for k, v in sweeps.items() if k not in num}


def learn_jobs(args, numeric_values: dict, structural: dict) -> list:
    """One ``learn`` job per point of the structural grid: ``(folder, Job)``."""
    jobs = []
    for combo in itertools.product(*structural.values()):
        point = dict(zip(structural, combo))
        out = os.path.join(args.out, ",".join(f"{k}={v}" for k, v in point.items())) if point else args.out
        if os.path.exists(os.path.join(out, "sweep.json")):
            argv = ["learn", "--out", out, "--resume", "--quiet"]
        else:
            argv = ["learn", "--model", args.model, "--out", out, "--seeds", args.seeds, "--quiet"]
            argv += ["--recipe", args.recipe] if args.recipe else []
            argv += ["--algo", args.algo] if args.algo and "algo" not in point else []
            argv += [f for k, v in numeric_values.items() for f in ("--sweep", f"{k}={','.join(v)}")]
            sets = [*args.overrides, *(f"{k}={v}" for k, v in point.items() if k != "algo")]
            argv += ["--algo", point["algo"]] if "algo" in point else []
            argv += ["--set", *sets] if sets else []
        jobs.append((out, L.Job(f"learn {os.path.relpath(out, args.out) if point else out}", tuple(argv))))
    return jobs


def members(folder: str) -> list:
    """``(member folder, its LearnConfig)`` of a finished ``learn --seeds`` job's folder."""
    record = runs.read_json(os.path.join(folder, run.SWEEP_FILE))
    cfg = C.from_dict(LearnConfig, record["config"])
    return run.members(folder, cfg, record["seeds"], record.get("values", {}))


def eval_name(args) -> str:
    """Each member's file of this ``--evaluate``, named by its mode and what it ran on
    (``--data``'s folder name or the held-out episodes offline, ``--targets`` online), so
    that evaluations on other recordings or targets sit beside it and are never reused for it."""
    on = (args.targets or "seen") if args.evaluate == "online" else (
        os.path.basename(os.path.normpath(args.data)) if args.data else "held-out")
    if not re.fullmatch(r"[A-Za-z0-9_.-]{1,40}", on):
        on = "targets-" + hashlib.sha1(on.encode()).hexdigest()[:10]
    return f"sweep_eval_{args.evaluate}_{on}.json"


def eval_jobs(args, member_list: list) -> list:
    """One ``evaluate`` job per member not yet evaluated (the trials' seed = its learn seed)."""
    jobs, name = [], eval_name(args)
    for folder, cfg in member_list:
        path = os.path.join(folder, name)
        if os.path.exists(path):
            continue
        argv = ["evaluate", "--policy", folder, "--mode", args.evaluate, "--seed", str(cfg.seed),
                "--json", path, "--quiet"]
        argv += ["--data", args.data] if args.data else []
        argv += ["--trials", str(args.trials)] if args.trials else []
        argv += ["--targets", args.targets] if args.targets else []
        jobs.append(L.Job(f"evaluate {os.path.relpath(folder, args.out)}", tuple(argv)))
    return jobs


def table(args, learned: list) -> dict:
    """Per grid point (the member folder's parent): every member's final dreamed return
    and, with ``--evaluate``, success rate; their mean and standard deviation."""
    points, evaluation = {}, eval_name(args) if args.evaluate else None
    for folder, cfg in learned:
        history = json.load(open(os.path.join(folder, "metrics.json")))["updates"]
        row = {"seed": cfg.seed, "folder": folder, "return": history[-1]["return"] if history else None}
        if args.evaluate:
            row["success_rate"] = json.load(open(os.path.join(folder, evaluation)))["success_rate"]
        name = os.path.relpath(os.path.dirname(folder), args.out)
        points.setdefault("." if name == "." else name, []).append(row)
    out = {"command": args.command, "evaluation": evaluation, "points": []}
    for name, rows in points.items():
        entry = {"point": name, "members": rows}
        for key in ("return", "success_rate"):
            x = np.array([r[key] for r in rows if r.get(key) is not None], float)
            if len(x):
                entry[key] = {"mean": float(x.mean()), "std": float(x.std())}
        out["points"].append(entry)
    return out


def format_table(t: dict) -> str:
    has_success = any("success_rate" in p for p in t["points"])
    lines = [f"{'grid point':<32} {'dreamed return':>22}" + (f" {'success':>16}" if has_success else "")
             + "   members (seed: return" + (", success" if has_success else "") + ")"]
    for p in t["points"]:
        r = p.get("return", {})
        line = f"{p['point']:<32} {r.get('mean', float('nan')):>12.2f} +- {r.get('std', float('nan')):<6.2f}"
        if has_success:
            s = p.get("success_rate", {})
            line += f" {100 * s.get('mean', float('nan')):>8.1f}% +- {100 * s.get('std', float('nan')):<4.1f}"
        line += "   " + ", ".join(f"{m['seed']}: {m['return']:.2f}" + (f", {100 * m['success_rate']:.0f}%"
                                                                           if has_success else "")
                                   for m in p["members"])
        lines.append(line)
    return "\n".join(lines)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--model", required=True, help="train-model run folder")
    p.add_argument("--out", required=True)
    p.add_argument("--recipe", help="named learner settings (default: the model's)")
    p.add_argument("--algo")
    p.add_argument("--seeds", default="0", help="learner seeds, e.g. 0,1,2 or 0:4")
    p.add_argument("--sweep", action="append", required=True, metavar="FIELD=V1,V2,...")
    p.add_argument("--set", dest="overrides", nargs="*", default=[], metavar="FIELD=VALUE")
    p.add_argument("--evaluate", choices=["offline", "online"], help="also evaluate every member policy")
    p.add_argument("--data", help="--evaluate offline: the recording (default: the model's held-out episodes)")
    p.add_argument("--trials", type=int)
    p.add_argument("--targets", help="--evaluate online: seen, unseen, unseen-wide or names")
    p.add_argument("--launcher", default="local", choices=L.KINDS)
    p.add_argument("--jobs", type=int, default=1, help="jobs at once (local processes or Slurm array tasks)")
    p.add_argument("--slurm", default="", help="Slurm options, e.g. partition=gpu,time=240,gpus=1")
    args = p.parse_args(argv)
    args.command = "python -m experiments.sweep " + " ".join(argv if argv is not None else sys.argv[1:])
    how = L.Launch(args.launcher, args.jobs, L.parse_slurm(args.slurm), os.path.join(args.out, "launch"))
    numeric_values, structural = plan(args, parse_sweeps(args.sweep))
    print(f"vmapped in each job: {', '.join(numeric_values) or 'seeds only'}; "
          f"separate jobs: {', '.join(structural) or 'none'}", flush=True)
    jobs = learn_jobs(args, numeric_values, structural)
    L.launch([job for _, job in jobs], how)
    learned = [m for folder, _ in jobs for m in members(folder)]
    if args.evaluate:
        L.launch(eval_jobs(args, learned), how)
    t = table(args, learned)
    with open(os.path.join(args.out, TABLE_FILE), "w") as fh:
        json.dump(t, fh, indent=2)
    print(format_table(t))
    return t


if __name__ == "__main__":
    main()
