"""Evaluate a learned policy run (paper Section 6.4) and write its result files.

``evaluate_policy`` is what ``python -m dreamjax evaluate`` and the quickstart call:
offline from a recording's frames with dead reckoning (``offline``), or online in the
PyBullet office (``online``); it writes ``<policy>/eval_<mode>_<task>_<tag>.json``
and the trajectory picture beside it, and returns the result with those paths.
"""

from __future__ import annotations

import dataclasses
import os

from dreamjax import data, draw, geometry, runs
from dreamjax.dream import metrics, train
from dreamjax.evaluate import common, offline, online
from dreamjax.learn import run
from dreamjax.learn.common import check_reward_needs


def evaluate_policy(policy_run: str, mode: str = "offline", trials: int = 500, seed: int = 0,
                    data_root: str | None = None, targets=None, obstacle: bool = False, export: str | None = None,
                    precision: str = "float32", dream_replay: bool = False, json_path: str | None = None,
                    plot: str | None = None, model: str | None = None, stop: float | None = None,
                    progress: bool = True) -> dict:
    """Evaluate ``policy_run`` over ``trials`` trials; returns the result dict with
    ``written``, the files it wrote. Nothing is written for an invalid request. ``model``:
    the dreaming model's folder, where it is not where the policy expects it
    (``learn.run.model_path`` checks it is the one the policy was learned in); ``stop``
    the stop rule's d in metres for this evaluation in place of the policy's
    (``LearnConfig.stop``)."""
    if mode not in ("offline", "online"):
        raise ValueError(f"mode must be 'offline' or 'online', got {mode!r}")
    if trials < 1:
        raise ValueError(f"--trials must be >= 1, got {trials}")
    mrun = run.model_path(policy_run, model)
    cfg, model, mparams, policy, pparams = run.load_policy_at(policy_run, mrun)
    model_cfg = train.load_run_config(mrun)[0]
    if stop is not None:
        if export:
            raise ValueError("--stop replaces the JAX policy's stop rule; an export carries its own (export again "
                             "from a policy learned with --set stop=D)")
        cfg = dataclasses.replace(cfg, stop=stop)
        check_reward_needs(cfg, model_cfg)
    mcfg = model.cfg
    if mode == "offline":
        if targets or obstacle or export or precision != "float32" or dream_replay:
            raise ValueError("--targets, --obstacle, --export, --precision and --dream-replay are for --mode online; "
                             "offline dreams on the recording's frames")
        root = data_root or model_cfg.data
        rec = train.model_inputs(data.load(root), mcfg)
        rec, which = metrics.held_out(rec, model_cfg, runs.read_json(os.path.join(mrun, "config.json")))
        result, kept = offline.evaluate(model, mparams, policy, pparams, rec, cfg.task, trials, seed,
                                         reach=cfg.stop_reach)
        result.update({"data": root, "evaluated_on": which})
        tag, layout = os.path.basename(os.path.normpath(root)), rec.manifest.get("world", {})
    else:
        from dreamjax.world import office

        targets = tuple(targets or office.SEEN_TARGETS)
        if export and dream_replay:
            raise ValueError("--dream-replay dreams with the JAX model; leave out --export")
        replay = online.dream_replay(model, mparams, policy, pparams, cfg.task) if dream_replay else None
        if export:
            decide = online.export_decider(export, precision)
        else:
            decide = online.jax_decider(model, mparams, policy, pparams, seed, precision, cfg.stop_reach)
        result = online.evaluate(decide, cfg.task, trials, seed, targets, obstacle, mcfg.image_size,
                                 occupancy=mcfg.variant == "occupancy", progress=progress, replay=replay)
        result.update({"targets": list(targets), "obstacle": obstacle, "through_export": export,
                       "precision": precision})
        tag = {office.SEEN_TARGETS: "seen", office.UNSEEN_TARGETS: "unseen",
               office.WIDE_UNSEEN_TARGETS: "unseen_wide"}.get(targets, "custom")
        tag += "_obstacle" if obstacle else ""
        layout = geometry.room_layout()
    result.update({"policy": policy_run, "algo": cfg.algo, "seed": seed, "policy_seed": cfg.seed,
                   "stop_reach_m": cfg.stop_reach})
    out_json = json_path or os.path.join(policy_run, f"eval_{mode}_{cfg.task}_{tag}.json")
    out_png = plot or os.path.splitext(out_json)[0] + ".png"
    draw.save(out_png, common.trajectory_picture(result, layout, f"{cfg.algo} {cfg.task} {mode} ({tag})"))
    written = [out_json, out_png]
    if mode == "offline":
        written.append(os.path.splitext(out_png)[0] + "_dreams.png")
        draw.save(written[-1], offline.dream_vs_real(model, mparams, rec, result, kept))
    data.write_json(out_json, result)
    return {**result, "mode": mode, "task": cfg.task, "written": written}


def format_result(result: dict) -> str:
    """The lines ``python -m dreamjax evaluate`` prints for a result of :func:`evaluate_policy`."""
    dreamed = ""
    if "dream_goal_rate" in result:
        dreamed = (f"; the dream's goal stopped {100 * result['dream_goal_rate']:.1f}% of the trials, "
                   f"{100 * result['false_goal_rate']:.1f}% short of the target")
    lines = [f"{result['policy']}: {result['mode']} {result['task']}: success {100 * result['success_rate']:.1f}% of "
             f"{result['trials']} trials, mean final gap {result['mean_distance_m']:.2f} m, "
             f"{result['mean_steps']:.1f} steps on average{dreamed}"]
    if "escapable_rate" in result:
        lines.append(f"{100 * result['escapable_rate']:.1f}% of the trials could pass at all (common.escapable); "
                     f"success {100 * result['success_rate_escapable']:.1f}% of those")
    if "dream_action_gap" in result:
        da, dv, dw = result["dream_action_gap"]
        lines.append(f"in the dream along the same paths the state is {100 * result['dream_state_gap']:.0f}% of its "
                     f"norm from the real frames' encodings, and the policy's actions differ by {da:.1f} deg, "
                     f"{dv:.1f} cm, {dw:.1f} deg per step on average")
    lines.append("wrote " + ", ".join(result["written"]))
    return "\n".join(lines)
