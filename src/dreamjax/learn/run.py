"""The learn stage's shell: ``python -m dreamjax learn --model runs/conv --algo ... --out``.

A policy run folder holds ``config.json`` (the LearnConfig and the dreaming model's
config), ``metrics.json`` (one entry per update), ``state.json`` (updates done and the
latest checkpoint), ``checkpoints/update_NNNN/{params,opt_state}`` (the actor and the
learner's whole state, Orbax) and ``learning_curve.png``. Updates run in compiled
chunks of ``rl.chunk`` (or ``cmaes.chunk``) with a checkpoint after each, so an
interrupted run resumes with ``--resume`` and ends where an uninterrupted one would:
update i always uses the key fold_in(key(seed), i).

``mpc`` and ``constant`` learn nothing; their folders hold the config that
:func:`load_policy` turns into a controller.
"""

from __future__ import annotations

import os

import jax
import jax.numpy as jnp
import numpy as np
from tqdm import tqdm

from dreamjax import actions as A
from dreamjax import config as C
from dreamjax import data, draw
from dreamjax.dream import rollout as R
from dreamjax.dream import train
from dreamjax.errors import StageError
from dreamjax.learn import actor_critic, cmaes, mpc
from dreamjax.learn import policy as P
from dreamjax.learn import reinforce
from dreamjax.learn.common import LearnConfig
from dreamjax.rng import make_key

MAKERS = {"reinforce": reinforce.make, "actor-critic": actor_critic.make, "cmaes": cmaes.make}
INIT_STREAM = 7_000_001


class LearnError(StageError):
    pass


def constant_forward(_, key, s):
    """The constant-forward baseline: full speed ahead, no turning."""
    a = jnp.broadcast_to(jnp.asarray(A.FORWARD), (s.shape[0], 3))
    return a, jnp.zeros_like(a)


def real_bank(model, mparams, mcfg, model_run: str, batch: int = 256) -> np.ndarray:
    """Enc(I) (mean) of every frame of the model's training episodes (N, *state)."""
    rec = train.model_inputs(data.load(mcfg.data), mcfg.model)
    episodes = train.read_json(os.path.join(model_run, "config.json")).get("train_episodes")
    if episodes:
        rec = rec.subset(episodes)
    return R.encode_frames(model, mparams, rec.images, batch)


def model_path(run: str) -> str:
    """The dreaming model's run folder of the policy run ``run``."""
    saved = train.read_json(os.path.join(run, "config.json"))
    return _model_path(C.from_dict(LearnConfig, saved["config"]), saved)


def _model_path(cfg: LearnConfig, saved: dict) -> str:
    if os.path.isdir(cfg.model):
        return cfg.model
    alt = saved.get("model_abspath", "")
    if alt and os.path.isdir(alt):
        return alt
    raise LearnError(f"the dreaming model {cfg.model!r} of this policy is not there (nor {alt!r})")


def learn(out: str, cfg: LearnConfig, resume: bool = False, progress: bool = True) -> dict:
    """Learn a policy in the dream of ``cfg.model`` into ``out``; returns the last
    update's metrics."""
    state_path, cfg_path = os.path.join(out, "state.json"), os.path.join(out, "config.json")
    if os.path.exists(state_path) and not resume:
        raise LearnError(f"{out} already holds a policy run; pass --resume to continue it, or choose another --out")
    if not cfg.model:
        raise LearnError("--model (a train-model run folder) is required")
    model, mparams, mcfg = train.load_run(cfg.model)
    if cfg.penalty and mcfg.model.ensemble < 2:
        raise LearnError(f"penalty={cfg.penalty} weighs the disagreement of a transition ensemble, but {cfg.model} "
                         f"has model.ensemble={mcfg.model.ensemble}; train one with --set model.ensemble=5")
    if (cfg.aim or cfg.reach) and not mcfg.model.target_view:
        raise LearnError(f"aim={cfg.aim} and reach={cfg.reach} read where the target is and whether it is in view "
                         f"from the target head P, but {cfg.model} has no in-view output; train one with --set "
                         "train.target_pos_weight=3000 train.target_view_weight=100")
    if resume and os.path.exists(cfg_path):
        saved = C.from_dict(LearnConfig, train.read_json(cfg_path)["config"])
        if saved != cfg:
            raise LearnError(f"{out}: --resume with a different config than the run's config.json")
    else:
        os.makedirs(out, exist_ok=True)
        data.write_json(cfg_path, {"config": C.to_dict(cfg), "model_abspath": os.path.abspath(cfg.model),
                                   "model_config": C.to_dict(mcfg)})
    if cfg.algo not in MAKERS:
        data.write_json(state_path, {"updates": 0, "checkpoint": None})
        return {}

    learner = MAKERS[cfg.algo](model, mparams, cfg)
    shape = mcfg.model.state_shape()
    bank = jnp.asarray(real_bank(model, mparams, mcfg, cfg.model)) if cfg.starts != "random" else jnp.zeros((1, *shape))
    key = make_key(cfg.seed)
    state = jax.jit(learner.init)(jax.random.fold_in(key, INIT_STREAM))
    done, history = 0, []
    if resume and os.path.exists(state_path):
        st = train.read_json(state_path)
        if st.get("checkpoint"):
            restored = train.restore_checkpoint(os.path.join(out, st["checkpoint"]), learner.policy(state), state)
            state, done = restored["opt_state"], st["updates"]
            history = train.read_json(os.path.join(out, "metrics.json"))["updates"][:done]

    def chunk(state, idx, bank):
        def body(state, i):
            k_start, k_update = jax.random.split(jax.random.fold_in(key, i))
            s0 = R.start_states(k_start, cfg.batch, cfg.starts, bank, cfg.mix)
            return learner.update(k_update, state, s0)

        return jax.lax.scan(body, state, idx)

    run_chunk = jax.jit(chunk)
    unit = "gen" if cfg.algo == "cmaes" else "it"
    bar = tqdm(total=cfg.updates, initial=done, disable=not progress, unit=unit, dynamic_ncols=True,
               desc=f"{cfg.algo} {cfg.task}")
    while done < cfg.updates:
        n = min(cfg.chunk, cfg.updates - done)
        new_state, m = run_chunk(state, done + jnp.arange(n), bank)
        m = {k: np.asarray(v, np.float64) for k, v in m.items()}
        if not np.isfinite(m["return"]).all() or not all(
                np.isfinite(np.asarray(x)).all() for x in jax.tree_util.tree_leaves(learner.policy(new_state))):
            bar.close()
            raise LearnError(f"non-finite return or parameters in updates {done + 1}-{done + n}; stopped. The last "
                             f"good checkpoint (update {done}) is kept in {out}; try a lower learning rate")
        state = new_state
        history += [{"update": done + j + 1, **{k: float(v[j]) for k, v in m.items()}} for j in range(n)]
        done += n
        ckpt = train.save_checkpoint(out, done, learner.policy(state), state, prefix="update")
        data.write_json(os.path.join(out, "metrics.json"), {"updates": history})
        data.write_json(state_path, {"updates": done, "checkpoint": os.path.relpath(ckpt, out)})
        train.prune_checkpoints(out, keep=os.path.basename(ckpt), prefix="update")
        bar.update(n)
        bar.set_postfix({k: f"{history[-1][k]:.3g}" for k in ("return", "goal_rate") if k in history[-1]},
                        refresh=False)
    bar.close()
    draw_curve(out, history, cfg)
    return history[-1] if history else {}


def draw_curve(out: str, history: list, cfg: LearnConfig) -> None:
    """``learning_curve.png``: the mean dreamed return per update."""
    if not history:
        return
    series = {k: [h[k] for h in history] for k in ("return", "best_return") if k in history[0]}
    unit = "generation" if cfg.algo == "cmaes" else "iteration"
    img = draw.line_plot(series, f"{cfg.algo}, {cfg.task}, {cfg.starts} starts: mean dreamed return", unit)
    draw.save(os.path.join(out, "learning_curve.png"), img)


def load_policy(run: str):
    """``(cfg, model, mparams, policy, policy_params)`` of a learn run folder, where
    ``policy(policy_params, key, s) -> (actions, u)`` acts deterministically."""
    cfg_path, state_path = os.path.join(run, "config.json"), os.path.join(run, "state.json")
    for p in (cfg_path, state_path):
        if not os.path.isfile(p):
            raise LearnError(f"{p} not found: is {run} a `learn` output folder (and did it finish a chunk)?")
    try:
        saved = train.read_json(cfg_path)
        cfg = C.from_dict(LearnConfig, saved["config"])
        st = train.read_json(state_path)
    except (ValueError, KeyError, TypeError) as e:
        raise LearnError(f"{run}: unreadable run files ({e})") from None
    model, mparams, mcfg = train.load_run(_model_path(cfg, saved))
    if cfg.algo == "constant":
        return cfg, model, mparams, constant_forward, None
    if cfg.algo == "mpc":
        return cfg, model, mparams, mpc.controller(model, mparams, cfg.task, cfg.mpc), None
    if not st.get("checkpoint"):
        raise LearnError(f"{run}: no checkpoint yet (state.json has none)")
    like = P.init_actor(make_key(0), mcfg.model.state_shape(), cfg.hidden)
    actor = train.restore_checkpoint(os.path.join(run, st["checkpoint"]), like)["params"]
    return cfg, model, mparams, P.deterministic, actor

