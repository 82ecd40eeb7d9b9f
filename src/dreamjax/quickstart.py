"""The main job: every stage once, with one recipe, in one folder.

    python -m dreamjax quickstart --out runs/quickstart [--seed N] [--recipe quick]

records the recipe's random-action recording and a held-out one in the PyBullet
office, trains the dreaming model, learns a policy for the recipe's task (approach
unless the recipe says avoid) in its dream and the constant-forward baseline,
evaluates both offline (dead reckoning from the held-out recording's frames) and
online at seen and unseen targets (in the obstacle world where the recipe records
there), exports the policy and drives a few online trials through ``dreamjax.robot``
(numpy only). A rerun reuses every finished stage, so an interrupted run loses nothing
but the stage it was in (and the model and policy keep their own checkpoints inside
that stage).

``<out>/summary.json`` holds the recipe, seed, task and ``obstacle``, the paths
(``recording``, ``model``, ``policy``, ``export``, ...), ``minutes``, each stage's
minutes, and in ``success``, for ``policy`` and ``constant``, the ``offline``,
``online_seen`` and ``online_unseen`` success rates (``distance_m`` the same
evaluations' mean final gaps, in metres).
"""

from __future__ import annotations

import dataclasses
import os
import time

from dreamjax import data, draw, recipes, runs

ROBOT_TRIALS = 5  # online trials driven through the exported weights (dreamjax.robot)
DREAM_STEPS = 10  # steps of the dream strip
SUMMARY = "summary.json"


@dataclasses.dataclass(frozen=True)
class Paths:
    """The folders and files of one quickstart run."""

    out: str
    recording: str
    eval_recording: str
    model: str
    policy: str
    constant: str
    export: str
    dreams: str
    robot: str
    summary: str


def paths(out: str) -> Paths:
    names = dict(recording="recording", eval_recording="eval_recording", model="model", policy="policy",
                 constant="constant", export="policy.npz", dreams="dreams.png", robot="robot_online.json",
                 summary=SUMMARY)
    return Paths(out=out, **{k: os.path.join(out, v) for k, v in names.items()})


def _say(progress: bool, text: str) -> None:
    if progress:
        print(text, flush=True)


def _finished_model(run: str) -> bool:
    state, cfg = os.path.join(run, "state.json"), os.path.join(run, "config.json")
    if not (os.path.exists(state) and os.path.exists(cfg)):
        return False
    c = runs.read_json(cfg)["config"]["train"]
    return runs.read_json(state)["epoch"] >= c["epochs"] + c.get("transition_epochs", 0)


def _evaluation(policy_run: str, mode: str, trials: int, seed: int, progress: bool, json_path: str, **kw) -> dict:
    """``evaluate.run.evaluate_policy``, reusing an earlier result of the same request."""
    from dreamjax.evaluate import run as erun

    if os.path.exists(json_path):
        old = runs.read_json(json_path)
        if old.get("trials") == trials and old.get("seed") == seed:
            return {**old, "written": [json_path, os.path.splitext(json_path)[0] + ".png"]}
    return erun.evaluate_policy(policy_run, mode, trials, seed, json_path=json_path, progress=progress, **kw)


def quickstart(out: str, recipe: str = "quick", seed: int = 0, progress: bool = True) -> dict:
    """Run (or finish) the main job into ``out``; returns the summary (also ``out/summary.json``)."""
    from dreamjax import export
    from dreamjax.diagnose import pictures
    from dreamjax.dream import train
    from dreamjax.learn import run as lrun
    from dreamjax.world import collect, office

    ecfg = recipes.evaluate_config(recipe)
    p = paths(out)
    if os.path.exists(p.summary):
        earlier = runs.read_json(p.summary)
        if (earlier.get("recipe"), earlier.get("seed")) != (recipe, seed):
            raise ValueError(f"{out} holds a quickstart with --recipe {earlier.get('recipe')} --seed "
                             f"{earlier.get('seed')}; choose another --out for --recipe {recipe} --seed {seed}")
    os.makedirs(out, exist_ok=True)
    minutes, t_start = {}, time.perf_counter()

    def stage(i: int, name: str, what: str) -> None:
        _say(progress, f"[{i}/5] {what}")
        minutes[name] = time.perf_counter()

    def done(name: str) -> None:
        minutes[name] = (time.perf_counter() - minutes[name]) / 60

    ccfg = recipes.collect_config(recipe, seed=seed)
    stage(1, "recording", f"recording {ccfg.episodes * ccfg.steps:,} random actions ({ccfg.episodes} episodes) and "
                          f"a held-out recording ({ecfg.eval_episodes} episodes) in the office")
    collect.collect(p.recording, ccfg, progress=progress)
    eval_cfg = collect.CollectConfig(episodes=ecfg.eval_episodes, steps=ecfg.eval_steps,
                                     seed=seed + ecfg.eval_seed_offset, near_fraction=ecfg.eval_near_fraction,
                                     image_size=ccfg.image_size, segmentation=ccfg.segmentation,
                                     obstacle=ccfg.obstacle)
    collect.collect(p.eval_recording, eval_cfg, progress=progress)
    done("recording")

    stage(2, "model", "training the dreaming model")
    if not _finished_model(p.model):
        mcfg = recipes.model_config(recipe, p.recording, [f"seed={seed}"])
        train.train(p.model, mcfg, resume=os.path.exists(os.path.join(p.model, "state.json")), progress=progress)
    done("model")

    task = recipes.learn_config(recipe).task
    stage(3, "policy", f"learning an {task} policy in the dream, and the constant-forward baseline")
    algo = None
    for folder, given in ((p.policy, {}), (p.constant, {"algo": "constant"})):
        lcfg = recipes.learn_config(recipe, (), model=p.model, seed=seed, **given)
        algo = algo or lcfg.algo
        lrun.learn(folder, lcfg, resume=os.path.exists(os.path.join(folder, "config.json")), progress=progress)
    done("policy")

    world = {"obstacle": ccfg.obstacle}  # every online evaluation runs in the recording's world
    where = " in the obstacle world" if ccfg.obstacle else ""
    stage(4, "evaluate", f"evaluating offline ({ecfg.offline_trials} trials) and online{where} at seen and unseen "
                         f"targets ({ecfg.online_trials} trials each), the policy and constant forward")
    results = {}
    for name, folder in (("policy", p.policy), ("constant", p.constant)):
        results[name] = {
            "offline": _evaluation(folder, "offline", ecfg.offline_trials, seed, progress,
                                   os.path.join(folder, "eval_offline.json"), data_root=p.eval_recording),
            "online_seen": _evaluation(folder, "online", ecfg.online_trials, seed, progress,
                                       os.path.join(folder, "eval_online_seen.json"), targets=office.SEEN_TARGETS,
                                       **world),
            "online_unseen": _evaluation(folder, "online", ecfg.online_trials, seed, progress,
                                         os.path.join(folder, "eval_online_unseen.json"),
                                         targets=office.UNSEEN_TARGETS, **world),
        }
    done("evaluate")

    stage(5, "export", f"exporting the policy and driving {ROBOT_TRIALS} online trials through dreamjax.robot")
    export.export(p.policy, p.export)
    robot = _evaluation(p.policy, "online", ROBOT_TRIALS, seed, progress, p.robot, export=p.export, **world)
    model, params, _ = train.load_run(p.model)
    draw.save(p.dreams, pictures.dream_picture(model, params, data.load(p.eval_recording), steps=DREAM_STEPS,
                                               rows=2, seed=seed))
    done("export")

    summary = {
        "recipe": recipe, "seed": seed, "algo": algo, "task": task, "obstacle": ccfg.obstacle,
        "minutes": (time.perf_counter() - t_start) / 60, "stage_minutes": minutes,
        "recording": p.recording, "eval_recording": p.eval_recording, "model": p.model, "policy": p.policy,
        "constant": p.constant, "export": p.export,
        "pictures": {"dreams": p.dreams, "trajectories_online_seen": results["policy"]["online_seen"]["written"][1],
                     "trajectories_offline": results["policy"]["offline"]["written"][1]},
        "robot": {"trials": robot["trials"], "success_rate": robot["success_rate"], "result": p.robot},
    }
    summary["success"] = {name: {k: v["success_rate"] for k, v in r.items()} for name, r in results.items()}
    summary["distance_m"] = {name: {k: v["mean_distance_m"] for k, v in r.items()} for name, r in results.items()}
    data.write_json(p.summary, summary)
    return summary


def format_summary(s: dict) -> str:
    """The results table the quickstart prints."""
    rows = [("policy (" + s["algo"] + ")", s["success"]["policy"]), ("constant forward", s["success"]["constant"])]
    task = s.get("task", "approach")
    head = task + " success" + (" (pipe)" if s.get("obstacle") else "")
    lines = [f"{head:<24} {'offline':>8} {'online seen':>12} {'online unseen':>14}"]
    for name, r in rows:
        lines.append(f"{name:<24} {100 * r['offline']:>7.1f}% {100 * r['online_seen']:>11.1f}% "
                     f"{100 * r['online_unseen']:>13.1f}%")
    if task == "avoid":
        gaps = "; ".join(f"{name} " + ", ".join(f"{v:.2f}" for v in s["distance_m"][name].values())
                         for name in ("policy", "constant"))
        lines.append(f"mean final gap (m; offline, online seen, online unseen): {gaps}")
    lines.append(f"through dreamjax.robot: {100 * s['robot']['success_rate']:.0f}% of {s['robot']['trials']} "
                 f"online trials at seen targets")
    lines.append(f"{s['minutes']:.1f} minutes (" + ", ".join(f"{k} {v:.1f}" for k, v in s["stage_minutes"].items())
                 + "; a rerun reuses every finished stage)")
    lines.append("pictures: " + ", ".join(s["pictures"].values()))
    lines.append(f"summary: {os.path.join(os.path.dirname(s['model']), SUMMARY)}")
    return "\n".join(lines)
