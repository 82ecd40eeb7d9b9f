"""The learn stage's shell: ``python -m dreamjax learn --model runs/conv --algo ... --out``.

A policy run folder holds ``config.json`` (the LearnConfig and the dreaming model's
config), ``metrics.json`` (one entry per update), ``state.json`` (updates done and the
latest checkpoint), ``checkpoints/update_NNNN/{params,opt_state}`` (the actor and the
learner's whole state, Orbax) and ``learning_curve.png``. Updates run in compiled
chunks of ``rl.chunk`` (or ``cmaes.chunk``) with a checkpoint after each, so an
interrupted run resumes with ``--resume`` and ends where an uninterrupted one would:
update i always uses the key fold_in(key(seed), i). ``sweep`` learns several seeds
in one compiled program into one such folder per seed (``out/seed_N``).

``mpc`` and ``constant`` learn nothing; their folders hold the config that
:func:`load_policy` turns into a controller.
"""

from __future__ import annotations

import dataclasses
import os

import jax
import jax.numpy as jnp
import numpy as np
from tqdm import tqdm

from dreamjax import actions as A
from dreamjax import config as C
from dreamjax import data, draw, runs
from dreamjax.dream import rollout as R
from dreamjax.dream import train
from dreamjax.errors import StageError
from dreamjax.learn import actor_critic, cmaes, mpc
from dreamjax.learn import policy as P
from dreamjax.learn import reinforce
from dreamjax.learn.common import LearnConfig, check_reward_needs
from dreamjax.rng import make_key

MAKERS = {"reinforce": reinforce.make, "actor-critic": actor_critic.make, "cmaes": cmaes.make}
INIT_STREAM = 7_000_001
SWEEP_FILE = "sweep.json"


class LearnError(StageError):
    pass


def constant_forward(_, key, s):
    """The constant-forward baseline: full speed ahead, no turning."""
    a = jnp.broadcast_to(jnp.asarray(A.FORWARD), (s.shape[0], 3))
    return a, jnp.zeros_like(a)


def model_recording(mcfg, model_run: str):
    """The model's recording as it was trained on: (its training episodes, its held-out
    episodes or None where it kept none)."""
    rec = train.model_inputs(data.load(mcfg.data), mcfg.model)
    saved = runs.read_json(os.path.join(model_run, "config.json"))
    episodes, held = saved.get("train_episodes"), saved.get("val_episodes")
    return (rec.subset(episodes) if episodes else rec), (rec.subset(held) if held else None)


def real_bank(model, mparams, mcfg, model_run: str, batch: int = 256, in_view: bool = False) -> np.ndarray:
    """Enc(I) (mean) of every frame of the model's training episodes (N, *state); with
    ``in_view`` (``view_starts``) only of the frames where the target head P puts the
    target in view (its in-view logit > 0)."""
    rec = model_recording(mcfg, model_run)[0]
    bank = R.encode_frames(model, mparams, rec.images, batch)
    if not in_view:
        return bank
    seen = np.asarray(model.target_view_logit(mparams, jnp.asarray(bank))) > 0.0  # a dense head: one call
    if not seen.any():
        raise LearnError(f"view_starts=true: the target head of {model_run} puts the target in view in none of "
                         f"the {len(bank)} recorded frames of {mcfg.data}")
    return bank[seen]


def dream_noise(model, mparams, mcfg, model_run: str, tau: float, batch: int = 256):
    """The dream's sigma for ``noise`` tau (*state): tau times the RMS of the model's
    one-step error over the pairs of its held-out episodes (of its training episodes
    where it kept none), ``dream.rollout.step_error``."""
    train_rec, held = model_recording(mcfg, model_run)
    rec = held if held is not None else train_rec
    states = R.encode_frames(model, mparams, rec.images, batch)
    rms = R.step_error(model, mparams, states[rec.pair_frame], rec.actions, states[rec.pair_frame + 1], batch)
    return jnp.asarray(tau * rms)


def _policy_files(run: str) -> tuple[str, str]:
    """(config.json, state.json) of a policy run folder, with an error that says what
    ``run`` is instead (a seed sweep, or not a finished learn output)."""
    cfg_path, state_path = os.path.join(run, "config.json"), os.path.join(run, "state.json")
    if not os.path.isfile(cfg_path) and os.path.isfile(os.path.join(run, SWEEP_FILE)):
        seeds = runs.read_json(os.path.join(run, SWEEP_FILE)).get("seeds") or [0]
        raise LearnError(f"{run} is a seed sweep; give one of its runs, e.g. {seed_folder(run, seeds[0])}")
    for p in (cfg_path, state_path):
        if not os.path.isfile(p):
            raise LearnError(f"{p} not found: is {run} a `learn` output folder (and did it finish a chunk)?")
    return cfg_path, state_path


def model_path(run: str, model: str | None = None) -> str:
    """The dreaming model's run folder of the policy run ``run``: ``model`` when given,
    else the one it was learned in, looked for where it was, beside the policy as it
    was (for a policy moved or copied with its model) and at its absolute path. It must
    be the model the policy was learned in, by content (``train.model_digest``): a
    different model at any of those paths is refused, naming both digests."""
    saved = runs.read_json(_policy_files(run)[0])
    cfg = C.from_dict(LearnConfig, saved["config"])
    want = saved.get("model_digest")
    here = [os.path.normpath(os.path.join(run, saved["model_relpath"]))] if "model_relpath" in saved else []
    candidates = [model] if model else [cfg.model, *here, saved.get("model_abspath", "")]
    candidates = [c for c in dict.fromkeys(candidates) if c and os.path.isdir(c)]
    if not candidates:
        where = model or " nor ".join(repr(c) for c in dict.fromkeys([cfg.model, *here, saved.get("model_abspath")])
                                       if c)
        raise LearnError(f"the dreaming model of {run} is not there ({where}); name it with --model")
    if want is None:  # a policy learned before digests were recorded: by path alone
        return candidates[0]
    found = {c: train.model_digest(c) for c in candidates}
    for c, digest in found.items():
        if digest == want:
            return c
    c, digest = next(iter(found.items()))
    raise LearnError(f"{c} is not the model {run} was learned in: its checkpoint's digest is {digest[:16]}, the "
                     f"policy's model had {want[:16]}; its actions only make sense on that model's states")


def learn(out: str, cfg: LearnConfig, resume: bool = False, progress: bool = True) -> dict:
    """Learn a policy in the dream of ``cfg.model`` into ``out``; returns the last
    update's metrics."""
    return _learn([out], [cfg], resume, progress)[0]


def sweep(out: str, cfg: LearnConfig, seeds, resume: bool = False, progress: bool = True) -> list:
    """Learn one policy per seed in one compiled program into ``out/seed_N``: each is
    a plain policy run folder with ``cfg.seed = N`` and the numbers that a run of that
    seed alone gives (full CMA-ES, for actors up to ``cmaes.full_max_dims``
    parameters, up to the round-off of its eigendecomposition, which its samples
    amplify). ``out/sweep.json`` records the seeds and the config. Returns
    each seed's last metrics.

    The seeds run one after another inside the program (``lax.map``), not vmapped
    (DESIGN.md convention 4 asks for vmap): under vmap the ``rbg`` generator's random
    bits come from the first member's key alone (``lax.rng_bit_generator``'s batching
    rule), so vmapped seeds would not draw the numbers of the seeds they are named for."""
    seeds = [int(s) for s in seeds]
    if not seeds or len(set(seeds)) != len(seeds):
        raise LearnError(f"--seeds needs distinct seeds, got {seeds}")
    loaded = load_model(cfg)
    path = os.path.join(out, SWEEP_FILE)
    record = {"seeds": seeds, "config": C.to_dict(dataclasses.replace(cfg, seed=seeds[0]))}
    if os.path.exists(path):
        if not resume:
            raise LearnError(f"{out} already holds a seed sweep; pass --resume to continue it, or choose another --out")
        if runs.read_json(path) != record:
            raise LearnError(f"{out}: --resume with other seeds or another config than its {SWEEP_FILE}")
    else:
        os.makedirs(out, exist_ok=True)
        data.write_json(path, record)
    folders = [seed_folder(out, s) for s in seeds]
    return _learn(folders, [dataclasses.replace(cfg, seed=s) for s in seeds], resume, progress, loaded)


def seed_folder(out: str, seed: int) -> str:
    """The policy run folder of ``seed`` in the sweep ``out``."""
    return os.path.join(out, f"seed_{seed}")


def _prepare(out: str, cfg: LearnConfig, mcfg, resume: bool, digest: str) -> None:
    """Check that ``out`` may be (re)started and write its config.json."""
    state_path, cfg_path = os.path.join(out, "state.json"), os.path.join(out, "config.json")
    if os.path.exists(state_path) and not resume:
        raise LearnError(f"{out} already holds a policy run; pass --resume to continue it, or choose another --out")
    if resume and os.path.exists(cfg_path):
        record = runs.read_json(cfg_path)
        if C.from_dict(LearnConfig, record["config"]) != cfg:
            raise LearnError(f"{out}: --resume with a different config than the run's config.json")
        if record.get("model_digest", digest) != digest:
            raise LearnError(f"{out}: --resume on another model than the one it was learned in: {cfg.model}'s "
                             f"checkpoint digest is {digest[:16]}, the run's model had {record['model_digest'][:16]}")
    else:
        os.makedirs(out, exist_ok=True)
        data.write_json(cfg_path, {"config": C.to_dict(cfg), "model_abspath": os.path.abspath(cfg.model),
                                   "model_relpath": os.path.relpath(cfg.model, out), "model_digest": digest,
                                   "model_config": C.to_dict(mcfg)})


def _member(tree, i: int):
    """Seed ``i``'s slice of a tree stacked over seeds."""
    return jax.tree_util.tree_map(lambda x: x[i], tree)


def _finite(returns, policy) -> bool:
    """Whether a seed's returns (n,) and policy parameters are all finite."""
    return bool(np.isfinite(returns).all()) and all(np.isfinite(np.asarray(x)).all()
                                                    for x in jax.tree_util.tree_leaves(policy))


def _restore(folders, learner, state):
    """``(updates done, stacked state, histories)`` from the seed folders' checkpoints:
    all resume at the fewest updates any of them saved (an interruption between their
    writes leaves one a chunk ahead; its previous checkpoint is kept)."""
    sts = [runs.read_json(p) if os.path.exists(p := os.path.join(f, "state.json")) else {} for f in folders]
    done = min(st.get("updates", 0) if st.get("checkpoint") else 0 for st in sts)
    if done == 0:
        return 0, state, [[] for _ in folders]
    members = []
    for i, f in enumerate(folders):
        like = _member(state, i)
        members.append(runs.restore_checkpoint(runs.checkpoint_path(f, done, "update"), learner.policy(like),
                                                like)["opt_state"])
    histories = [runs.read_json(os.path.join(f, "metrics.json"))["updates"][:done] for f in folders]
    return done, jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *members), histories


def load_model(cfg: LearnConfig):
    """``(model, params, model config)`` of ``cfg.model``, checked against the reward
    terms that ``cfg`` asks of it."""
    if not cfg.model:
        raise LearnError("--model (a train-model run folder) is required")
    model, mparams, mcfg = train.load_run(cfg.model)
    try:
        check_reward_needs(cfg, mcfg)
    except ValueError as e:
        raise LearnError(str(e)) from None
    return model, mparams, mcfg


def _learn(folders: list, cfgs: list, resume: bool, progress: bool, loaded=None) -> list:
    """Learn one policy per (folder, config); the configs differ only in their seed;
    ``loaded`` is :func:`load_model`'s result if the caller has it. Every chunk of
    updates runs for all seeds in one call, then each seed's checkpoint, metrics and
    state.json are written, then old checkpoints are pruned."""
    cfg = cfgs[0]
    model, mparams, mcfg = loaded or load_model(cfg)
    learns = cfg.algo in MAKERS
    bank = jnp.asarray(real_bank(model, mparams, mcfg, cfg.model, in_view=cfg.view_starts)) \
        if learns and cfg.starts != "random" else jnp.zeros((1, *mcfg.model.state_shape()))
    digest = train.model_digest(cfg.model)
    for out, c in zip(folders, cfgs):
        _prepare(out, c, mcfg, resume, digest)
    if not learns:
        for out in folders:
            data.write_json(os.path.join(out, "state.json"), {"updates": 0, "checkpoint": None})
        return [{} for _ in folders]

    noise = dream_noise(model, mparams, mcfg, cfg.model, cfg.noise) if cfg.noise else None
    learner = MAKERS[cfg.algo](model, mparams, cfg, noise=noise)
    keys = jnp.stack([make_key(c.seed) for c in cfgs])
    state = jax.jit(lambda ks: jax.lax.map(lambda k: learner.init(jax.random.fold_in(k, INIT_STREAM)), ks))(keys)
    done, histories = 0, [[] for _ in folders]
    if resume:
        done, state, histories = _restore(folders, learner, state)

    def chunk(state, key, idx, bank):
        """One seed's updates ``idx``: update i uses fold_in(key, i)."""
        def body(state, i):
            k_start, k_update = jax.random.split(jax.random.fold_in(key, i))
            s0 = R.start_states(k_start, cfg.batch, cfg.starts, bank, cfg.mix)
            return learner.update(k_update, state, s0)

        return jax.lax.scan(body, state, idx)

    run_chunk = jax.jit(lambda state, keys, idx, bank: jax.lax.map(lambda sk: chunk(*sk, idx, bank), (state, keys)))
    unit = "gen" if cfg.algo == "cmaes" else "it"
    seeds = f" x {len(cfgs)} seeds" if len(cfgs) > 1 else ""
    bar = tqdm(total=cfg.updates, initial=done, disable=not progress, unit=unit, dynamic_ncols=True,
               desc=f"{cfg.algo} {cfg.task}{seeds}")
    while done < cfg.updates:
        n = min(cfg.chunk, cfg.updates - done)
        new_state, m = run_chunk(state, keys, done + jnp.arange(n), bank)
        m = {k: np.asarray(v, np.float64) for k, v in m.items()}
        members = [_member(new_state, i) for i in range(len(cfgs))]
        bad = [c.seed for c, one, ret in zip(cfgs, members, m["return"]) if not _finite(ret, learner.policy(one))]
        if bad:
            bar.close()
            raise LearnError(f"non-finite return or parameters in updates {done + 1}-{done + n} (seed "
                             f"{', '.join(map(str, bad))}); stopped. The last good checkpoint (update {done}) is kept "
                             f"in {', '.join(folders)}; try a lower learning rate")
        state = new_state
        done += n
        ckpts = []
        for i, (out, history, one) in enumerate(zip(folders, histories, members)):
            history += [{"update": done - n + j + 1, **{k: float(v[i, j]) for k, v in m.items()}} for j in range(n)]
            ckpts.append(runs.save_checkpoint(out, done, learner.policy(one), one, prefix="update"))
            data.write_json(os.path.join(out, "metrics.json"), {"updates": history})
            data.write_json(os.path.join(out, "state.json"), {"updates": done,
                                                              "checkpoint": os.path.relpath(ckpts[-1], out)})
        for out, ckpt in zip(folders, ckpts):
            runs.prune_checkpoints(out, keep=os.path.basename(ckpt), prefix="update")
        bar.update(n)
        bar.set_postfix({k: f"{np.mean([h[-1][k] for h in histories]):.3g}" for k in ("return", "goal_rate")
                         if k in histories[0][-1]}, refresh=False)
    bar.close()
    for out, c, history in zip(folders, cfgs, histories):
        draw_curve(out, history, c)
    return [history[-1] if history else {} for history in histories]


def draw_curve(out: str, history: list, cfg: LearnConfig) -> None:
    """``learning_curve.png``: the mean dreamed return per update."""
    if not history:
        return
    series = {k: [h[k] for h in history] for k in ("return", "best_return") if k in history[0]}
    unit = "generation" if cfg.algo == "cmaes" else "iteration"
    img = draw.line_plot(series, f"{cfg.algo}, {cfg.task}, {cfg.starts} starts: mean dreamed return", unit)
    draw.save(os.path.join(out, "learning_curve.png"), img)


def load_policy(run: str, model: str | None = None):
    """``(cfg, model, mparams, policy, policy_params)`` of a learn run folder, where
    ``policy(policy_params, key, s) -> (actions, u)`` acts deterministically; the model
    is found and checked by :func:`model_path` (``model``: a folder to use instead)."""
    return load_policy_at(run, model_path(run, model))


def load_policy_at(run: str, model_dir: str):
    """:func:`load_policy` with its model at ``model_dir``, a folder that
    :func:`model_path` returned (it is not checked again)."""
    cfg_path, state_path = _policy_files(run)
    try:
        saved = runs.read_json(cfg_path)
        cfg = C.from_dict(LearnConfig, saved["config"])
        st = runs.read_json(state_path)
    except (ValueError, KeyError, TypeError) as e:
        raise LearnError(f"{run}: unreadable run files ({e})") from None
    model, mparams, mcfg = train.load_run(model_dir)
    if cfg.algo == "constant":
        return cfg, model, mparams, constant_forward, None
    if cfg.algo == "mpc":
        return cfg, model, mparams, mpc.controller(model, mparams, cfg.task, cfg.mpc), None
    if not st.get("checkpoint"):
        raise LearnError(f"{run}: no checkpoint yet (state.json has none)")
    like = P.init_actor(make_key(0), mcfg.model.state_shape(), cfg.hidden)
    actor = runs.restore_checkpoint(os.path.join(run, st["checkpoint"]), like)["params"]
    return cfg, model, mparams, P.deterministic, actor

