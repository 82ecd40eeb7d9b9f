"""What the experiment modules share: running a stage in its own process, seeds, and
the ``--quick`` settings (a tiny recording, model and learner that check a whole
experiment in a minute or two on a CPU, not the paper's numbers)."""

from __future__ import annotations

import json
import os
import subprocess
import sys

# --quick: 6 episodes of 8 steps at 32x32, a model of a few thousand parameters, learners of a few updates.
QUICK_STEPS = 8
QUICK_WORLD = ("--image-size", "32", "--targets", "duck,mug")
QUICK_COLLECT = ("--episodes", "6", "--steps", str(QUICK_STEPS), *QUICK_WORLD)
QUICK_EVAL_COLLECT = ("--episodes", "4", "--steps", "6", *QUICK_WORLD, "--near-fraction", "0", "--segmentation")
QUICK_MODEL = ("model.state_channels=8", "model.encoder_channels=[4,8,8]", "model.decoder_channels=[8,8,4,3]",
               "model.transition_channels=[32,32,16]", "train.batch=4", "train.epochs=2", "train.val_fraction=0.34")
# the approach-like recipes' models at that size: 2-step rollouts, one transition-only epoch
QUICK_RECIPE_MODEL = (*QUICK_MODEL, "train.rollout_steps=2", "train.transition_epochs=1")
QUICK_LEARN = ("rl.iterations=4", "rl.chunk=2", "rl.batch=8", "rl.horizon=5", "hidden=4", "cmaes.population=4",
               "cmaes.generations=2", "cmaes.trajectories=4", "cmaes.horizon=4", "mpc.candidates=4", "mpc.horizon=3")
QUICK_TRIALS = 8


def run(*args):
    """``python -m dreamjax <args>`` in a subprocess, echoed first; raises on failure."""
    print("$ python -m dreamjax " + " ".join(args), flush=True)
    subprocess.run([sys.executable, "-m", "dreamjax", *args], check=True)


def seeds_text(values) -> str:
    return ",".join(str(s) for s in values)


def command(module: str, argv) -> str:
    """The command line that ran ``module`` with ``argv`` (None: this process's)."""
    return " ".join(["python", "-m", f"experiments.{module}", *(sys.argv[1:] if argv is None else argv)])


def add_arguments(p, seeds: str = "0:4", online: bool = False, model_set: bool = False, unseen: bool = False) -> None:
    """The options every experiment shares: --seeds, --trials (and --online-trials,
    --unseen), --set (and --model-set), --quick and --results."""
    p.add_argument("--seeds", default=seeds, help="learner seeds, e.g. 0,1,2 or 0:4")
    p.add_argument("--trials", type=int, help="offline trials per policy (default: the recipe's, 500)")
    if online:
        p.add_argument("--online-trials", type=int, help="online trials per policy (default: the recipe's, 100)")
    if unseen:
        p.add_argument("--unseen", default="unseen-wide", help="online unseen targets (default: forty other objects)")
    p.add_argument("--set", dest="overrides", nargs="*", default=[], metavar="FIELD=VALUE", help="learner fields")
    if model_set:
        p.add_argument("--model-set", dest="model_overrides", nargs="*", default=[], metavar="FIELD=VALUE",
                       help="model fields")
    p.add_argument("--quick", action="store_true", help="a tiny recording, model and learners: checks the pipeline")
    p.add_argument("--results", help="where the results go (default: results/; --quick: <runs>/results)")


def results_dir(args) -> str:
    """``--results``, else ``<runs>/results`` for a --quick run (never the committed full runs'), else results/."""
    return args.results or (os.path.join(args.runs, "results") if args.quick else "results")


def evaluate_column(args, policy: str, seed: int, prefix: str, column: str) -> dict:
    """``policy`` evaluated offline on ``args.eval_data`` (column "offline"), or online at
    the seen targets ("seen") or at ``args.unseen`` ("unseen"), into
    ``<policy>/<prefix>_<column>.json`` (:func:`evaluated`)."""
    if column == "offline":
        mode, trials = ["--mode", "offline", *(["--data", args.eval_data] if args.eval_data else [])], args.trials
    else:
        targets = "seen" if column == "seen" else args.unseen
        mode, trials = ["--mode", "online", "--targets", targets], args.online_trials
    return evaluated(policy, f"{prefix}_{column}", seed, *mode, *(["--trials", str(trials)] if trials else []))


def learn(out: str, *args) -> str:
    """``learn --out out <args>`` (a ``--seeds`` job), or ``learn --out out --resume``
    where ``out`` already holds one: finished jobs are reused, interrupted ones resumed."""
    if os.path.exists(os.path.join(out, "sweep.json")):
        run("learn", "--out", out, "--resume", "--quiet")
    else:
        run("learn", "--out", out, "--quiet", *args)
    return out


def evaluated(policy: str, name: str, seed: int, *args) -> dict:
    """``policy``'s evaluation ``<policy>/<name>.json`` (``evaluate --policy policy --seed
    seed <args>``, run only where the file is missing), without its ``per_trial`` record
    (which stays in that file, out of the results files)."""
    js = os.path.join(policy, f"{name}.json")
    if not os.path.exists(js):
        run("evaluate", "--policy", policy, "--seed", str(seed), "--json", js, "--quiet", *args)
    with open(js) as fh:
        return {k: v for k, v in json.load(fh).items() if k != "per_trial"}


def quick_model(runs: str, recipe: str) -> tuple[str, str]:
    """``--quick``'s inputs under ``runs``: a tiny recording of ``recipe``, a held-out one and
    a tiny model of ``recipe`` trained on the first; returns (held-out recording, model)."""
    rec, eval_data, model = (os.path.join(runs, n) for n in ("rec", "eval", "model"))
    collect_if_missing(rec, "--recipe", recipe, *QUICK_COLLECT, "--seed", "1")
    collect_if_missing(eval_data, *QUICK_EVAL_COLLECT, "--seed", "2")
    if not os.path.exists(os.path.join(model, "state.json")):
        run("train-model", "--recipe", recipe, "--data", rec, "--out", model, "--quiet", "--set",
            *quick_model_sets(recipe))
    return eval_data, model


def quick_model_sets(recipe: str) -> tuple:
    """The ``--quick`` model fields for ``recipe``: the paper's model has no rollouts to shorten."""
    return QUICK_MODEL if recipe == "paper" else QUICK_RECIPE_MODEL


def collect_if_missing(path: str, *args) -> None:
    """Record ``path`` with ``collect <args>`` unless it already holds a recording."""
    if not os.path.exists(os.path.join(path, "manifest.json")):
        run("collect", "--out", path, *args)


def offline_row(policy: str, seed: int, eval_data: str, trials=None, name: str = "eval_offline_study",
                fields=("success_rate", "trials")) -> dict:
    """``policy`` evaluated offline on ``eval_data`` into ``<policy>/<name>.json``
    (:func:`evaluated`), as ``{"seed", *fields}``."""
    r = evaluated(policy, name, seed, "--mode", "offline", "--data", eval_data,
                  *(["--trials", str(trials)] if trials else []))
    return {"seed": seed, **{k: r[k] for k in fields}}


def constant_forward(runs: str, name: str, model: str, seed: int) -> str:
    """Constant forward in ``model``'s dream, learned into ``runs/learn_<name>`` (its
    detector still ends the offline trials); returns its policy folder."""
    out = learn(os.path.join(runs, f"learn_{name}"), "--model", model, "--algo", "constant", "--seeds", str(seed))
    return os.path.join(out, f"seed_{seed}")


def model_and_policies(runs: str, name: str, recipe: str, rec: str, collect_args, model_sets, learn_sets,
                       eval_data: str, seeds, trials=None, constant: bool = False) -> dict:
    """One row of a model study: record ``rec`` where missing (``collect --recipe recipe
    <collect_args> --seed 1``), train ``runs/model_<name>`` on it with ``model_sets``, score its
    D2 (Eq. 5) on ``eval_data``'s pairs, learn the recipe's learner with ``learn_sets``
    for ``seeds`` in one job and evaluate each seed offline on ``eval_data``. Every
    finished stage is reused. Returns ``{"D2", "policies": [{"seed", "success_rate",
    "trials"}]}``, with ``constant`` also ``"constant"``: constant forward in that model
    at the first seed (:func:`constant_forward`)."""
    model = os.path.join(runs, f"model_{name}")
    collect_if_missing(rec, "--recipe", recipe, *collect_args, "--seed", "1")
    if not os.path.exists(os.path.join(model, "state.json")):
        run("train-model", "--recipe", recipe, "--data", rec, "--out", model, "--quiet",
            *(["--set", *model_sets] if model_sets else []))
    scored = os.path.join(model, "eval_study.json")
    if not os.path.exists(scored):
        run("evaluate-model", "--model", model, "--data", eval_data, "--json", scored)
    with open(scored) as fh:
        d2 = json.load(fh)["D2"]
    out = learn(os.path.join(runs, f"learn_{name}"), "--model", model, "--recipe", recipe,
                "--seeds", seeds_text(seeds), *(["--set", *learn_sets] if learn_sets else []))
    got = {"D2": d2, "policies": [offline_row(os.path.join(out, f"seed_{s}"), s, eval_data, trials) for s in seeds]}
    if constant:
        got["constant"] = offline_row(constant_forward(runs, f"{name}_constant", model, seeds[0]), seeds[0],
                                      eval_data, trials)
    return got
