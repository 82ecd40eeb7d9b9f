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
import itertools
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
from dreamjax.learn.common import NUMERIC, LearnConfig, check_reward_needs
from dreamjax.rng import make_key

MAKERS = {"reinforce": reinforce.make, "actor-critic": actor_critic.make, "cmaes": cmaes.make}
INIT_STREAM = 7_000_001
SWEEP_FILE = "sweep.json"
SUMMARY_FILE = "summary.json"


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


def sweep(out: str, cfg: LearnConfig, seeds, resume: bool = False, progress: bool = True, values=None) -> list:
    """Learn one policy per seed, and per point of the grid of ``values`` (NUMERIC
    field -> list of values; several fields make a grid), in one compiled program into
    ``out/seed_N`` (``out/<field>=<value>,.../seed_N`` with values): each is a plain
    policy run folder with its config's seed and values and the numbers that a run of
    that config alone gives, up to float32 round-off (full CMA-ES, for actors up to
    ``cmaes.full_max_dims`` parameters, up to the round-off of its eigendecomposition,
    which its samples amplify). Hundreds of updates can grow that round-off into another
    policy (docs/learning.md, "A learning-rate sweep"). ``out/sweep.json`` records the
    seeds, the values and the config. Returns each member's last metrics, in the order
    of :func:`members`.

    The grid's points are vmapped: they share the seed's key and differ only in the
    values, arrays in the compiled program (``learn.common.settings``). The seeds run
    one after another inside the program (``lax.map``), not vmapped (DESIGN.md
    convention 4 asks for vmap): under vmap the ``rbg`` generator draws other numbers
    than a key alone draws (``lax.rng_bit_generator``'s batching rule), so vmapped seeds
    would not draw the numbers of the seeds they are named for."""
    seeds = [int(s) for s in seeds]
    if not seeds or len(set(seeds)) != len(seeds):
        raise LearnError(f"--seeds needs distinct seeds, got {seeds}")
    values = check_values(cfg, values or {})
    loaded = load_model(cfg)
    for point in grid(values):
        try:
            check_reward_needs(with_values(cfg, point), loaded[2])
        except ValueError as e:
            raise LearnError(f"--sweep {point_name(point)}: {e}") from None
    path = os.path.join(out, SWEEP_FILE)
    record = {"seeds": seeds, "config": C.to_dict(dataclasses.replace(cfg, seed=seeds[0])),
              **({"values": values} if values else {})}
    if os.path.exists(path):
        if not resume:
            raise LearnError(f"{out} already holds a sweep; pass --resume to continue it, or choose another --out")
        if runs.read_json(path) != record:
            raise LearnError(f"{out}: --resume with other seeds, values or config than its {SWEEP_FILE}")
    else:
        os.makedirs(out, exist_ok=True)
        data.write_json(path, record)
    folders, cfgs = zip(*members(out, cfg, seeds, values))
    hyper = {name: jnp.asarray([point[name] for point in grid(values)], jnp.float32) for name in values}
    lasts = _learn(list(folders), list(cfgs), resume, progress, loaded, hyper)
    write_summary(out, seeds, values, lasts)
    return lasts


def check_values(cfg: LearnConfig, values: dict) -> dict:
    """``values`` (field -> list of numbers) checked for a sweep of ``cfg``'s learner:
    NUMERIC fields its algorithm reads, each value one that a run of it alone takes
    (``LearnConfig``'s checks), and ``reach``/``margin`` above 0 (at 0 the term is off,
    a program of another shape: a separate job)."""
    out = {}
    for name, vals in values.items():
        if name not in NUMERIC:
            raise LearnError(f"--sweep {name}: not a numeric learner field that one compiled program can vary "
                             f"({', '.join(NUMERIC)}); sweep it as separate jobs (python -m experiments.sweep)")
        if cfg.algo not in NUMERIC[name]:
            raise LearnError(f"--sweep {name}: {cfg.algo} does not read it (it is for {', '.join(NUMERIC[name])})")
        vals = [float(v) for v in vals]
        if not vals or len(set(vals)) != len(vals) or not np.isfinite(vals).all():
            raise LearnError(f"--sweep {name}: needs distinct finite values, got {vals}")
        if name in ("reach", "margin") and min(vals) <= 0:
            raise LearnError(f"--sweep {name}: values must be > 0 (at 0 the term is off: run it as its own job)")
        for v in vals:
            try:
                with_values(cfg, {name: v})
            except ValueError as e:
                raise LearnError(f"--sweep {name}={v:g}: {e}") from None
        out[name] = vals
    return out


def grid(values: dict) -> list:
    """Every point (field -> value) of the grid over ``values``, the last field fastest;
    one empty point without values."""
    return [dict(zip(values, combo)) for combo in itertools.product(*values.values())]


def with_values(cfg: LearnConfig, point: dict) -> LearnConfig:
    for name, v in point.items():
        cfg = C.replace(cfg, name, v)
    return cfg


def point_name(point: dict) -> str:
    """``rl.lr=0.003,turn=0.5``: a grid point's folder name ("" without values)."""
    return ",".join(f"{name}={v:g}" for name, v in point.items())


def members(out: str, cfg: LearnConfig, seeds, values=None) -> list:
    """``(folder, config)`` of every member of a sweep: for each grid point, each seed."""
    return [(seed_folder(os.path.join(out, point_name(point)), s), dataclasses.replace(with_values(cfg, point), seed=s))
            for point in grid(values or {}) for s in seeds]


def write_summary(out: str, seeds, values: dict, lasts: list) -> dict:
    """``out/summary.json`` (SUMMARY_FILE): per grid point the final dreamed return and goal rate of
    every seed, their mean and standard deviation."""
    rows = []
    for i, point in enumerate(grid(values)):
        got = lasts[i * len(seeds):(i + 1) * len(seeds)]
        row = {"values": point, "folder": point_name(point), "seeds": list(seeds)}
        for key in ("return", "goal_rate"):
            if got and all(key in g for g in got):
                x = np.array([g[key] for g in got])
                row[key] = {"mean": float(x.mean()), "std": float(x.std()), "members": x.tolist()}
        rows.append(row)
    summary = {"seeds": list(seeds), "values": values, "points": rows}
    data.write_json(os.path.join(out, SUMMARY_FILE), summary)
    return summary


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


def _member(tree, index: tuple):
    """One member's slice of a tree stacked over (seeds, grid points)."""
    return jax.tree_util.tree_map(lambda x: x[index], tree)


def _indices(n_members: int, n_seeds: int) -> list:
    """The (seed, grid point) position of each member, in :func:`members`' order
    (grid points outer, seeds inner)."""
    return [(k % n_seeds, k // n_seeds) for k in range(n_members)]


def _stack(trees: list, n_seeds: int):
    """Members' trees (in :func:`members`' order) stacked as (seeds, grid points, ...)."""
    n_points = len(trees) // n_seeds
    by_seed = [[trees[v * n_seeds + s] for v in range(n_points)] for s in range(n_seeds)]
    return jax.tree_util.tree_map(lambda *xs: jnp.stack(xs).reshape(n_seeds, n_points, *xs[0].shape),
                                  *[t for row in by_seed for t in row])


def _finite(returns, policy) -> bool:
    """Whether a member's returns (n,) and policy parameters are all finite."""
    return bool(np.isfinite(returns).all()) and all(np.isfinite(np.asarray(x)).all()
                                                    for x in jax.tree_util.tree_leaves(policy))


def _restore(folders, learner, state, n_seeds: int):
    """``(updates done, stacked state, histories)`` from the member folders' checkpoints:
    all resume at the fewest updates any of them saved (an interruption between their
    writes leaves one a chunk ahead; its previous checkpoint is kept)."""
    sts = [runs.read_json(p) if os.path.exists(p := os.path.join(f, "state.json")) else {} for f in folders]
    done = min(st.get("updates", 0) if st.get("checkpoint") else 0 for st in sts)
    if done == 0:
        return 0, state, [[] for _ in folders]
    restored = []
    for f, index in zip(folders, _indices(len(folders), n_seeds)):
        like = _member(state, index)
        restored.append(runs.restore_checkpoint(runs.checkpoint_path(f, done, "update"), learner.policy(like),
                                                 like)["opt_state"])
    histories = [runs.read_json(os.path.join(f, "metrics.json"))["updates"][:done] for f in folders]
    return done, _stack(restored, n_seeds), histories


def over_points(fn, hyper: dict, form: str = "vmap"):
    """``fn(*args, h)`` over a sweep's grid points, the arguments and the result stacked
    over V: vmapped over ``hyper``'s (V,) arrays (``form="map"``: ``lax.map``, one
    point after another, as ``bench sweep`` compares); where nothing is swept
    (``hyper`` empty) ``fn(*args, {})`` once, in a program no vmap changes, with V = 1
    added to its arguments and result."""
    if not hyper:
        first = lambda tree: jax.tree_util.tree_map(lambda x: x[0], tree)
        return lambda *args: jax.tree_util.tree_map(lambda x: x[None], fn(*first(args), {}))
    if form == "vmap":
        return lambda *args: jax.vmap(fn)(*args, hyper)
    return lambda *args: jax.lax.map(lambda a: fn(*a), (*args, hyper))


def compiled_chunk(learner, cfg: LearnConfig, hyper: dict, points: str = "vmap", seeds: str = "map"):
    """The compiled program of one chunk of updates of every member: ``(state (S, V,
    ...), keys (S,), idx (n,), bank) -> (state, metrics (S, V, n))``; update i of a
    member uses fold_in(its seed's key, i); the grid points of a seed share its key.
    ``points`` and ``seeds``: "vmap" or "map" (``lax.map``), the forms ``bench sweep``
    compares; under "vmap" seeds draw other numbers than they draw alone
    (:func:`sweep`)."""
    def chunk(state, key, idx, bank, h):
        def body(state, i):
            k_start, k_update = jax.random.split(jax.random.fold_in(key, i))
            s0 = R.start_states(k_start, cfg.batch, cfg.starts, bank, cfg.mix)
            return learner.update(k_update, state, s0, h)

        return jax.lax.scan(body, state, idx)

    def seed_chunk(state, key, idx, bank):
        return over_points(lambda st, h: chunk(st, key, idx, bank, h), hyper, points)(state)

    if seeds == "vmap":
        return jax.jit(lambda state, keys, idx, bank: jax.vmap(seed_chunk, (0, 0, None, None))(state, keys, idx, bank))
    return jax.jit(lambda state, keys, idx, bank: jax.lax.map(lambda sk: seed_chunk(*sk, idx, bank), (state, keys)))


def initial_state(learner, keys, hyper: dict):
    """Every member's first state (S, V, ...) from its seed's key (S,) and its values."""
    init = lambda key: over_points(lambda h: learner.init(jax.random.fold_in(key, INIT_STREAM), h), hyper)()
    return jax.jit(lambda ks: jax.lax.map(init, ks))(keys)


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


def _learn(folders: list, cfgs: list, resume: bool, progress: bool, loaded=None, hyper=None) -> list:
    """Learn one policy per (folder, config), in :func:`members`' order: the configs
    differ only in their seed and in the NUMERIC fields of ``hyper`` (field -> (V,)
    values, one per grid point; None or empty: seeds only); ``loaded`` is
    :func:`load_model`'s result if the caller has it. Every chunk of updates runs for
    all members in one call, then each member's checkpoint, metrics and state.json are
    written, then old checkpoints are pruned."""
    cfg, hyper = cfgs[0], hyper or {}
    n_points = len(next(iter(hyper.values()))) if hyper else 1
    seeds = [c.seed for c in cfgs[: len(cfgs) // n_points]]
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
    keys = jnp.stack([make_key(s) for s in seeds])
    state = initial_state(learner, keys, hyper)
    done, histories = 0, [[] for _ in folders]
    if resume:
        done, state, histories = _restore(folders, learner, state, len(seeds))
    run_chunk = compiled_chunk(learner, cfg, hyper)
    unit = "gen" if cfg.algo == "cmaes" else "it"
    many = f" x {len(seeds)} seeds" * (len(seeds) > 1) + f" x {n_points} grid points" * (n_points > 1)
    bar = tqdm(total=cfg.updates, initial=done, disable=not progress, unit=unit, dynamic_ncols=True,
               desc=f"{cfg.algo} {cfg.task}{many}")
    indices = _indices(len(cfgs), len(seeds))
    logs = [runs.MetricLog(out, history, "update") for out, history in zip(folders, histories)]
    while done < cfg.updates:
        n = min(cfg.chunk, cfg.updates - done)
        new_state, m = run_chunk(state, keys, done + jnp.arange(n), bank)
        m = {k: np.asarray(v, np.float64) for k, v in m.items()}
        states = [_member(new_state, index) for index in indices]
        bad = [out for out, one, index in zip(folders, states, indices)
               if not _finite(m["return"][index], learner.policy(one))]
        if bad:
            bar.close()
            raise LearnError(f"non-finite return or parameters in updates {done + 1}-{done + n} ({', '.join(bad)}); "
                             f"stopped. The last good checkpoint (update {done}) is kept in {', '.join(folders)}; "
                             f"try a lower learning rate")
        state = new_state
        done += n
        ckpts = []
        for out, history, one, index, log in zip(folders, histories, states, indices, logs):
            new = [{"update": done - n + j + 1, **{k: float(v[index][j]) for k, v in m.items()}} for j in range(n)]
            history += new
            ckpts.append(runs.save_checkpoint(out, done, learner.policy(one), one, prefix="update"))
            data.write_json(os.path.join(out, "metrics.json"), {"updates": history})
            data.write_json(os.path.join(out, "state.json"), {"updates": done,
                                                              "checkpoint": os.path.relpath(ckpts[-1], out)})
            log.append(new)
        for out, ckpt in zip(folders, ckpts):
            runs.prune_checkpoints(out, keep=os.path.basename(ckpt), prefix="update")
        bar.update(n)
        bar.set_postfix({k: f"{np.mean([h[-1][k] for h in histories]):.3g}" for k in ("return", "goal_rate")
                         if k in histories[0][-1]}, refresh=False)
    bar.close()
    for out, c, history, log in zip(folders, cfgs, histories, logs):
        log.close()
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

