"""The plan check: can a learner find what works in this dream? (beyond the paper)

Before spending learning time on a model, dream fixed plans from real starts and
compare: constant forward, the oracle turn-then-drive plan on the known geometry,
standing still (every goal it finds is false) and a sweep of turns; a ridge probe
asks whether the state holds the target's bearing. ``python -m dreamjax
evaluate-model --plans DATA`` prints them (docs/model.md).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from dreamjax import actions as A
from dreamjax import data, geometry
from dreamjax.dream import rollout as R
from dreamjax.evaluate import common
from dreamjax.evaluate.offline import (decoder, real_and_dream_rows, dead_reckon, office_world, render_views,
                                       start_bearings, start_frames, target_distance, target_radii)
from dreamjax.rng import make_key


def plan_success(rec: data.Recording, frames, plans, mask) -> np.ndarray:
    """(N,) bool: does each approach plan (N, T, 3), taken for its ``mask`` (N, T)
    steps from its start frame, end at the goal (dead reckoning)?"""
    radii = target_radii(rec)
    return np.array([dead_reckon("approach", rec.poses[f], plans[n], mask[n], rec.target_xy[f],
                                 radii[rec.target_id[f]])["success"] for n, f in enumerate(frames)])


def oracle_actions(rec: data.Recording, frames, horizon: int = common.HORIZON) -> np.ndarray:
    """The plan that solves approach on the known geometry, (N, T, 3): first turn in
    place toward the target (d_alpha, then d_omega, each within its bounds), then
    drive straight at full speed (``actions.FORWARD``) every step."""
    plans = np.tile(A.FORWARD, (len(frames), horizon, 1))
    for n, f in enumerate(frames):
        b = np.degrees(geometry.bearing(rec.poses[f], rec.target_xy[f]))
        alpha = np.clip(b, A.LOW[0], A.HIGH[0])
        plans[n, 0] = (alpha, 0.0, np.clip(b - alpha, A.LOW[2], A.HIGH[2]))
    return plans


def turn_plans(n: int, alpha_deg: float, horizon: int = common.HORIZON) -> np.ndarray:
    """(n, T, 3): turn ``alpha_deg`` in place, then drive straight at full speed."""
    plans = np.tile(A.FORWARD, (n, horizon, 1))
    plans[:, 0] = (alpha_deg, 0.0, 0.0)
    return plans


SWEEP_DISTANCES_M = (0.0, 1.0, 2.0)  # lower edges of the turn sweep's start distance bins (metres)


def turn_sweep(model, mparams, rec: data.Recording, s0, frames, alphas, horizon: int = common.HORIZON) -> dict:
    """Does the dream know which way to turn? From each start state s0 (N, *state),
    dream every plan of the one-parameter family :func:`turn_plans` (alpha in
    ``alphas``, degrees) and let the dream pick, per start, the alpha of highest
    dreamed return (ties, such as no goal on any plan, go to the plan whose H came
    nearest to firing). Reports the real success of the dream's picks (dead-reckoned,
    stopping where the dream's H fires), of the best plan of the family in hindsight,
    of alpha = 0, and the correlation of the picked alpha with the true bearing: a
    dream a learner can use picks turns that follow the bearing (correlation near 1).
    ``by_distance`` splits the picks' and straight driving's success by the target's
    distance at the start (SWEEP_DISTANCES_M, robot centre to target centre)."""
    score, success = [], []
    for alpha in alphas:
        plans = turn_plans(len(frames), alpha, horizon)
        d = R.rollout(model, mparams, None, None, make_key(0), s0, actions=jnp.asarray(plans))
        score.append(np.asarray(d.returns) + np.asarray(d.goal[:, 1:]).max(axis=1))  # H < 1 breaks ties only
        success.append(plan_success(rec, frames, plans, np.asarray(d.mask)))
    score, success, alphas = np.asarray(score), np.asarray(success), np.asarray(alphas, np.float64)
    pick = score.argmax(axis=0)
    bearing = np.degrees(start_bearings(rec, frames))
    corr = np.corrcoef(alphas[pick], bearing)[0, 1] if np.std(alphas[pick]) > 0 else 0.0
    straight = int(np.argmin(np.abs(alphas)))
    picked = success[pick, np.arange(len(frames))]
    dist = target_distance(rec, frames)
    by_distance = []
    for lo, hi in zip(SWEEP_DISTANCES_M, SWEEP_DISTANCES_M[1:] + (None,)):
        m = (dist >= lo) & (dist < (np.inf if hi is None else hi))
        if m.any():
            by_distance.append({"range_m": [lo, hi], "starts": int(m.sum()),
                                "pick_real_success": float(picked[m].mean()),
                                "straight_real_success": float(success[straight, m].mean())})
    return {"alphas_deg": alphas.tolist(), "pick_real_success": float(picked.mean()),
            "best_real_success": float(success.max(axis=0).mean()),
            "straight_real_success": float(success[straight].mean()),
            "pick_bearing_corr": float(corr), "by_distance": by_distance}


def _dream_summary(d: R.Dream) -> dict:
    """A dreamed plan's mean return, goal rate (H fired at some step) and spread per step."""
    return {"dream_return": float(d.returns.mean()),
            "dream_goal_rate": float(np.mean((np.asarray(d.goal[:, 1:]) > R.GOAL_THRESHOLD).any(axis=1))),
            "dream_spread": float(d.spread_per_step)}


def plan_check(model, mparams, rec: data.Recording, horizon: int = common.HORIZON,
               alphas=tuple(range(-30, 31, 5))) -> dict:
    """Can the dream tell the right behaviour from the wrong one? From every start frame
    of ``rec``, dream two open-loop approach plans, constant forward and the oracle
    turn-then-drive of :func:`oracle_actions`, and report for each its mean dreamed
    return, its dreamed goal rate, its mean ensemble spread per dreamed step (0 for a
    single model) and its real success by dead reckoning, stopping where the dream's
    H fires. Real success of the oracle is near 1 on any model; a
    dream that policies can learn from must also give it the higher return
    (``oracle_margin`` > 0, in reward units).

    For the office's own recordings each plan also gets ``real_view_goal_rate``: how
    often H fires on Enc of the frames the world renders along the unstopped plan,
    i.e. what the dream would say with a perfect transition. High for the oracle
    there but not in the dream: the transition loses the way; low in both: the
    state or R does not see the goal.

    ``still`` dreams standing still (every action zero) from the same starts: for real
    it never reaches the target, so every goal the dream finds there is false, and a
    learner can collect it by acting so that the world barely moves (model
    exploitation). ``turn_sweep`` adds the dream's own choice among turn-then-drive
    plans (:func:`turn_sweep` over ``alphas``)."""
    frames = start_frames(rec)
    radii = target_radii(rec)
    s0 = model.state(mparams, jnp.asarray(rec.images[frames]))
    constant = np.tile(A.FORWARD, (len(frames), horizon, 1))
    out = {"starts": int(len(frames))}
    world = office_world(rec)
    enc = jax.jit(lambda x: model.state(mparams, x))
    for name, plans in (("constant", constant), ("oracle", oracle_actions(rec, frames, horizon))):
        d = R.rollout(model, mparams, None, None, make_key(0), s0, actions=jnp.asarray(plans))
        success = plan_success(rec, frames, plans, np.asarray(d.mask))
        out[name] = {**_dream_summary(d), "real_success": float(np.mean(success))}
        if world is not None:
            states = []
            for n, f in enumerate(frames):
                poses = dead_reckon("approach", rec.poses[f], plans[n], np.ones(horizon), rec.target_xy[f],
                                    radii[rec.target_id[f]])["poses"][1:]
                states.append(np.asarray(enc(jnp.asarray(render_views(world, rec.target_id[f], rec.target_xy[f],
                                                                       poses)))))
            states = np.concatenate([np.asarray(s0)[:, None], np.stack(states)], axis=1)  # (N, T + 1, *state)
            fired = _real_view_goal(model, mparams, states)
            out[name]["real_view_goal_rate"] = float(np.mean(fired.any(axis=1)))
            if name == "oracle":
                out[name]["goal_recall"] = goal_recall(model, mparams, states, plans)
    if world is not None:
        world.close()
    out["still"] = _dream_summary(R.rollout(model, mparams, None, None, make_key(0), s0,
                                            actions=jnp.zeros((len(frames), horizon, 3))))
    out["turn_sweep"] = turn_sweep(model, mparams, rec, s0, frames, alphas, horizon)
    out["oracle_margin"] = out["oracle"]["dream_return"] - out["constant"]["dream_return"]
    return out


GOAL_LEADS = (1, 2, 4, 8)  # steps ahead of the goal at which goal_recall anchors the dream


def _real_view_goal(model, mparams, states) -> np.ndarray:
    """Does H fire on the real views' states (N, T + 1, *state) at steps 1..T? (N, T) bool."""
    n, t1 = states.shape[:2]
    g = model.goal_prob(mparams, jnp.asarray(states[:, 1:].reshape(n * (t1 - 1), *states.shape[2:])))
    return np.asarray(g).reshape(n, t1 - 1) > R.GOAL_THRESHOLD


def goal_recall(model, mparams, states, plans, leads=GOAL_LEADS) -> dict:
    """How many steps ahead does the dream see the goal? ``states`` (N, T + 1, *state)
    are Enc of the start and of the real views along each plan (N, T, 3). For every
    plan on which H fires on a real view, first at step t* < T, and every lead k <= t*,
    the dream starts from the real view's state at t* - k and follows the plan's next
    k + 1 actions; it hits when its H first fires k - 1, k or k + 1 steps in. Returns
    {k: {"recall": share of hits (None without plans), "plans": how many}}: near 1
    at every k for a transition that keeps the approach; the k where it falls is how
    far ahead the dream loses the goal."""
    fired = _real_view_goal(model, mparams, states)
    first = np.where(fired.any(axis=1), 1 + fired.argmax(axis=1), plans.shape[1] + 1)  # t*, T + 1: never
    out = {}
    for k in leads:
        n = np.flatnonzero((first >= k) & (first < plans.shape[1]))
        if not len(n):
            out[str(k)] = {"recall": None, "plans": 0}
            continue
        t0 = first[n] - k
        acts = plans[n[:, None], t0[:, None] + np.arange(k + 1)]  # (M, k + 1, 3)
        d = R.rollout(model, mparams, None, None, make_key(0), jnp.asarray(states[n, t0]), actions=jnp.asarray(acts),
                      terminate=False)
        g = np.asarray(d.goal[:, 1:]) > R.GOAL_THRESHOLD
        j = np.where(g.any(axis=1), 1 + g.argmax(axis=1), -k)  # the dream's first firing step, -k: none
        out[str(k)] = {"recall": float(np.mean(np.abs(j - k) <= 1)), "plans": int(len(n))}
    return out


def fit_ridge(x_fit, y_fit, ridge: float = 100.0):
    """Ridge regression from features (N, D) to a scalar (N,) on standardised
    ``x_fit``, solved in the smaller of the N and D forms; returns predict (M, D) -> (M,)."""
    mean, std = x_fit.mean(0), x_fit.std(0) + 1e-6
    a, y0 = (x_fit - mean) / std, y_fit.mean()
    if len(a) < a.shape[1]:
        w = a.T @ np.linalg.solve(a @ a.T + ridge * np.eye(len(a)), y_fit - y0)
    else:
        w = np.linalg.solve(a.T @ a + ridge * np.eye(a.shape[1]), a.T @ (y_fit - y0))
    return lambda x: ((x - mean) / std) @ w + y0


def probe_score(pred, y) -> dict:
    """R^2 (1 - SSE/SST, <= 0 for no skill) and the fraction of signs right of ``pred`` for ``y``."""
    r2 = 1.0 - np.sum((pred - y) ** 2) / max(np.sum((y - y.mean()) ** 2), 1e-12)
    return {"r2": float(r2), "sign_accuracy": float(np.mean(np.sign(pred) == np.sign(y)))}


def ridge_probe(x_fit, y_fit, x_test, y_test, ridge: float = 100.0) -> dict:
    """:func:`fit_ridge` on (x_fit, y_fit), scored (:func:`probe_score`) on the test set."""
    return probe_score(fit_ridge(x_fit, y_fit, ridge)(x_test), y_test)


def bearing_probe(model, mparams, fit_rec: data.Recording, test_rec: data.Recording, ridge: float = 100.0,
                  batch: int = 256, alphas=(-25.0, 0.0, 25.0), steps=(1, 4, 8)) -> dict:
    """Does the state s = Enc(I) know where the target lies, and does the dream move it
    as the actions do? A ridge probe from the flattened state to the target's bearing
    (radians, geometry.bearing), fitted on the start frames of ``fit_rec`` (the model's
    training recording) and scored on those of ``test_rec``: no policy can steer to a
    target whose bearing the start state lacks (sign accuracy near 0.5).

    ``dream``: the same probe read on the dreamed states j steps (j in ``steps``) into
    the turn-then-drive plans of :func:`turn_plans` (alpha in ``alphas``) from the
    test starts, scored against the true bearing at the dead-reckoned poses where the
    target is then in view (``in_view`` of them; out of view no frame shows where it
    is); and, where the office can render those poses (:func:`office_world`), on Enc
    of the rendered views (``real_view_r2``, what a perfect transition would give). A
    dream whose R^2 stays near the real views' as j grows keeps the target where the
    actions put it."""
    def features(states):
        return np.asarray(states).reshape(len(states), -1)

    fit, test = start_frames(fit_rec), start_frames(test_rec)
    probe = fit_ridge(features(R.encode_frames(model, mparams, fit_rec.images[fit], batch)),
                      start_bearings(fit_rec, fit), ridge)
    s0 = R.encode_frames(model, mparams, test_rec.images[test], batch)
    out = {**probe_score(probe(features(s0)), start_bearings(test_rec, test)),
           "fit_starts": int(len(fit)), "test_starts": int(len(test)), "ridge": ridge}
    radii, world = target_radii(test_rec), office_world(test_rec)
    dreamed, views, truth = {j: [] for j in steps}, {j: [] for j in steps}, {j: [] for j in steps}
    try:
        for alpha in alphas:
            plans = turn_plans(len(test), alpha, max(steps))
            states = np.asarray(R.rollout(model, mparams, None, None, make_key(0), jnp.asarray(s0),
                                          actions=jnp.asarray(plans), keep_states=True).states)
            for n, f in enumerate(test):
                poses = dead_reckon("approach", test_rec.poses[f], plans[n], np.ones(max(steps)),
                                    test_rec.target_xy[f], radii[test_rec.target_id[f]])["poses"]
                if world is not None:
                    rendered = render_views(world, test_rec.target_id[f], test_rec.target_xy[f],
                                            [poses[j] for j in steps])
                for i, j in enumerate(steps):
                    truth[j].append(geometry.bearing(poses[j], test_rec.target_xy[f]))
                    dreamed[j].append(states[n, j])
                    if world is not None:
                        views[j].append(rendered[i])
    finally:
        if world is not None:
            world.close()
    out["dream"] = {}
    for j in steps:
        y = np.asarray(truth[j])
        seen = geometry.in_view(y)
        out["dream"][str(j)] = {**probe_score(probe(features(np.stack(dreamed[j])[seen])), y[seen]),
                                "in_view": int(seen.sum())}
        if world is not None:
            enc = R.encode_frames(model, mparams, np.stack(views[j])[seen], batch)
            out["dream"][str(j)]["real_view_r2"] = probe_score(probe(features(enc)), y[seen])["r2"]
    return out


def turn_picture(model, mparams, rec: data.Recording, starts: int = 3, alpha_deg: float = 25.0,
                 steps: int = 12) -> np.ndarray:
    """The BGR picture behind :func:`turn_sweep`: for the ``starts`` start frames whose
    target lies furthest to one side, the plan that turns ``alpha_deg`` toward the
    target and the one that turns as far away, each then driving straight, drawn as
    the views along the plan (rendered in the office, as :func:`dream_vs_real`) above
    its dream (H per step). A dream a learner can use shows the target growing and H
    rising after the turn toward it, not after the turn away."""
    from dreamjax import draw

    frames = start_frames(rec)
    radii = target_radii(rec)
    bearing = np.degrees(start_bearings(rec, frames))
    world, decode = office_world(rec), decoder(model, mparams)
    sections = []
    try:
        for i in np.argsort(-np.abs(bearing), kind="stable")[:starts]:
            f = frames[i]
            s0 = model.state(mparams, jnp.asarray(rec.images[f : f + 1]))
            for name, alpha in (("toward", np.sign(bearing[i]) * alpha_deg), ("away", -np.sign(bearing[i]) * alpha_deg)):
                plan = turn_plans(1, alpha)
                d = R.rollout(model, mparams, None, None, make_key(0), s0, actions=jnp.asarray(plan), keep_states=True)
                poses = dead_reckon("approach", rec.poses[f], plan[0], np.ones(len(plan[0])), rec.target_xy[f],
                                    radii[rec.target_id[f]])["poses"][:steps + 1]
                rows = real_and_dream_rows(world, decode, rec.target_id[f], rec.target_xy[f], radii[rec.target_id[f]],
                                            poses, np.asarray(d.states[0, :steps + 1]), np.asarray(d.goal[0, :steps + 1]))
                sections.append(draw.title(draw.stack(rows), f"frame {f}, target at {bearing[i]:+.0f} deg: turn {name} "
                                           f"({alpha:+.0f} deg), then forward; dreamed return {float(d.returns[0]):.0f}"))
    finally:
        if world is not None:
            world.close()
    return draw.stack(sections)
