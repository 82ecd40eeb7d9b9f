"""The ``evaluate-model`` report: the model metrics of Table II, the dreamed views,
and optionally the smoothness in the pose and the plan check, as a dict
(:func:`model_report`) and as the text the command prints (:func:`format_report`)."""

from __future__ import annotations

import os

import numpy as np

from dreamjax import data, draw, runs
from dreamjax.diagnose import checks, smoothness
from dreamjax.dream import metrics, train
from dreamjax.errors import StageError


def model_report(model_run: str, data_root: str | None = None, seed: int = 0, plans: str | None = None,
                 smoothness_starts: int = 0, plans_picture: str | None = None) -> dict:
    """D1, D2, reconstruction and goal precision/recall on held-out pairs of
    ``data_root`` (default: the run's own validation episodes), the dreamed views,
    with ``smoothness_starts`` > 0 the pose sensitivity in the office, and with
    ``plans`` (a recording with poses) the plan check, its bearing probe and, with
    ``plans_picture``, the turn picture written there."""
    if smoothness_starts < 0:
        raise ValueError(f"--smoothness takes a number of start poses >= 0, got {smoothness_starts}")
    if plans_picture and not plans:
        raise ValueError("--plans-picture draws the --plans check: give --plans DATA too")
    model, params, cfg = train.load_run(model_run)
    root = data_root or cfg.data
    rec = train.model_inputs(data.load(root), cfg.model)
    held, which = metrics.held_out(rec, cfg, runs.read_json(os.path.join(model_run, "config.json")))
    m = metrics.evaluate(model, params, held, seed=seed)
    m.update({"model": model_run, "variant": cfg.model.variant, "ensemble": cfg.model.ensemble, "data": root,
              "evaluated_on": which})
    if held.has_target_positions:
        head = metrics.target_head(model, params, held, train.target_labels(held, np.arange(len(held.images))))
        if head is not None:
            m["target_head"] = head
    views = metrics.dream_views(model, params, held, seed=seed)
    if views is not None:
        m["dream_views"] = views
    if smoothness_starts:
        m["pose_sensitivity"] = smoothness.pose_sensitivity(model, params, smoothness_starts, seed)
        m["smoothness_starts"] = smoothness_starts
    if plans:
        plan_rec = train.model_inputs(data.load(plans), cfg.model)
        m["plans"] = {"data": plans, **checks.plan_check(model, params, plan_rec)}
        if plans_picture:
            draw.save(plans_picture, checks.turn_picture(model, params, plan_rec))
            m["plans"]["picture"] = plans_picture
        try:
            m["plans"]["bearing_probe"] = checks.bearing_probe(model, params, rec, plan_rec)
        except StageError as e:
            m["plans"]["bearing_probe_unavailable"] = str(e)
    return m


def format_report(m: dict) -> str:
    """The lines ``python -m dreamjax evaluate-model`` prints for :func:`model_report`'s dict."""
    lines = []
    for k in ("D1", "D2", "recon_mse", "goal_precision", "goal_recall"):
        v = m[k]
        lines.append(f"{k:>15}: {'n/a' if v is None else f'{v:.4f}'}")
    lines.append(f"{'':>15}  ({m['pairs']} pairs, {m['goal_frames']} goal frames, {m['evaluated_on']} of {m['data']})")
    head = m.get("target_head")
    if head is not None:
        fmt = lambda v, spec: "n/a" if v is None else format(v, spec)
        line = (f"{'target head':>15}: P's position error, median {fmt(head['position_error_median_m'], '.2f')} m "
                f"over the {head['in_view_frames']} frames with the target in view")
        if "view_accuracy" in head:
            line += (f"; in view told right in {fmt(100 * head['view_accuracy'], '.1f')}% of {head['frames']} "
                     f"frames (precision {fmt(head['view_precision'], '.2f')}, recall {fmt(head['view_recall'], '.2f')})")
        lines.append(line)
    views = m.get("dream_views")
    if views is not None:
        lines.append(f"{'dreamed views':>15}: per-pixel MSE against the real view k steps ahead, dreamed open loop "
                     f"from Enc(I_t) with the recorded actions ({views['1']['windows']} windows); 'followed' is the "
                     f"share of the change of view the dream draws (1: as re-encoding the real view, 0: as not "
                     f"moving)")
        for part, title in (("all", "whole view"), ("target", "target pixels")):
            rows = [(k, v if part == "all" else v.get("target")) for k, v in views.items()]
            if any(r is None for _, r in rows):
                continue
            lines.append(f"{title:>15}: {'k':>2} {'dream':>7} {'still':>7} {'mean':>7} {'recon':>7} {'followed':>8}")
            for k, r in rows:
                followed = "n/a" if r["followed"] is None else f"{r['followed']:.2f}"
                lines.append(f"{'':>15}  {k:>2} {r['dream']:7.4f} {r['still']:7.4f} {r['mean']:7.4f} "
                             f"{r['recon']:7.4f} {followed:>8}")
    if "pose_sensitivity" in m:
        for name, r in m["pose_sensitivity"].items():
            d1 = "n/a" if r["D1"] is None else f"{r['D1']:.2f}"
            lines.append(f"{name:>15}: the state moves {r['state_change_l1']:7.1f} (L1), D1 of f {d1}")
        lines.append(f"{'':>15}  ({m['smoothness_starts']} starts in the office, every move from the same pose)")
    if "plans" in m:
        lines += _format_plans(m["plans"], m["ensemble"] > 1, m["data"])
    return "\n".join(lines)


def _format_plans(plans: dict, ensemble: bool, root: str) -> list:
    lines = []
    spread = lambda r: f", spread {r['dream_spread']:.3g}/step" if ensemble else ""
    for name in ("constant", "oracle"):
        r = plans[name]
        seen = f", H on real views {r['real_view_goal_rate']:.2f}" if "real_view_goal_rate" in r else ""
        lines.append(f"{name + ' plan':>15}: dreamed return {r['dream_return']:7.2f}, dreamed goal rate "
                     f"{r['dream_goal_rate']:.2f}{seen}{spread(r)}, real success {100 * r['real_success']:.0f}%")
    still = plans["still"]
    lines.append(f"{'still plan':>15}: dreamed goal rate {still['dream_goal_rate']:.2f}{spread(still)} (standing "
                 f"still never reaches the target: each of these goals is false, and a learner can collect it)")
    if "goal_recall" in plans["oracle"]:
        pct = lambda r: "n/a" if r["recall"] is None else f"{100 * r['recall']:.0f}% of {r['plans']}"
        lead = ", ".join(f"{k} steps ahead {pct(r)}" for k, r in plans["oracle"]["goal_recall"].items())
        lines.append(f"{'goal recall':>15}: {lead} (the dream, started from the real view k steps before H fires "
                     f"on the real views along the oracle plan, fires within a step of k)")
    lines.append(f"{'oracle margin':>15}: {plans['oracle_margin']:.2f}  ({plans['starts']} starts of {plans['data']}; "
                 f"> 0 when the dream rewards turning to the target over driving straight)")
    sweep = plans["turn_sweep"]
    lines.append(f"{'turn sweep':>15}: the dream's pick of turn-then-drive ({len(sweep['alphas_deg'])} turns) "
                 f"succeeds {100 * sweep['pick_real_success']:.0f}% (straight {100 * sweep['straight_real_success']:.0f}%, "
                 f"best in hindsight {100 * sweep['best_real_success']:.0f}%); picked turn vs bearing r = "
                 f"{sweep['pick_bearing_corr']:.2f}")
    span = lambda r: f"{r[0]:g}-{r[1]:g} m" if r[1] is not None else f"over {r[0]:g} m"
    lines.append(f"{'':>15}  by the target's distance at the start: " + ", ".join(
        f"{span(b['range_m'])}: {100 * b['pick_real_success']:.0f}% (straight "
        f"{100 * b['straight_real_success']:.0f}%) of {b['starts']}" for b in sweep["by_distance"]))
    if "picture" in plans:
        lines.append(f"wrote {plans['picture']}")
    if "bearing_probe_unavailable" in plans:
        lines.append(f"{'bearing probe':>15}: n/a ({plans['bearing_probe_unavailable']})")
    elif "bearing_probe" in plans:
        probe = plans["bearing_probe"]
        lines.append(f"{'bearing probe':>15}: R^2 {probe['r2']:.2f}, left/right right "
                     f"{100 * probe['sign_accuracy']:.0f}% (ridge from Enc to the target's bearing, fitted on "
                     f"{probe['fit_starts']} starts of {root}, tested on {probe['test_starts']} of {plans['data']}; "
                     f"near 50% when the state lacks it)")
        along = ", ".join(f"step {j} R^2 {r['r2']:.2f}" + (f" (real views {r['real_view_r2']:.2f})"
                                                           if "real_view_r2" in r else "") + f" on {r['in_view']}"
                          for j, r in probe["dream"].items())
        lines.append(f"{'':>15}  along dreamed turns, where the target is in view: {along}; near the real views' "
                     f"when the dream keeps the target")
    return lines
