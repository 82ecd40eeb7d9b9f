"""Benchmarks, ``python -m dreamjax bench <what>``: ratios measured side by side.

``rollout``: dreamed transitions per second of the compiled rollout (sampling actor,
goal detector, transition) at two batch sizes, the FLOP/s of a large float32 matmul
measured in the same process, and the roofline fraction: useful FLOPs per transition
(from the layer sizes, :func:`transition_flops`) x transitions/s / matmul FLOP/s;
with several local devices also the large batch split over all of them
(``sharding.split_leading``) against one; plus the time of one CMA-ES generation
(population x trajectories x horizon; its population split over all devices).

``train-recipe``: a recipe's own training steps (its batch, windows, masks and
heads; default the ``approach`` recipe) on random windows, side by side: the joint
step, the transition-only step from the images (the encoder and decoder passes
included) and from cached posteriors (``losses.transition_only_loss``, what
``train-model`` runs in those epochs), and the time of the recipe's epochs at these
rates for a 5,000-action recording of 20-step episodes; the joint and cached steps
also with the transition's dense 3x3 matrices built at every step
(:class:`DensePerStep`) instead of once per loss.

``train-model``: examples (pairs) per second of one jitted training step of the
dreaming model (Eq. 4 with Adam), in the matmul forms of ``model/layers.py`` and in
the plain ``lax.conv`` forms, in the same process on the same random batch; plus
the time the paper's schedule (20 epochs of a 5,000-action recording) would take.
Each step's FLOPs are XLA's count of the compiled program; against the FLOP/s of a
large matmul measured in the same process they give the fraction of this machine's
roofline the step reaches, and the schedule's time at that roofline (its floor here),
so numbers from machines of different speeds can be compared. The same step is also
timed in a fresh process with glibc's malloc defaults (``DREAMJAX_MALLOC=system``,
see ``memory.py``), against this process's settings.

``sweep``: member-updates per second of a learner sweep's compiled chunk
(``learn.run.compiled_chunk``) on the paper's model: V grid points of one seed
vmapped (what ``learn --sweep`` runs) against the same points one after another in
the program (``lax.map``) and against one member alone, V times; and S seeds one
after another (what ``--seeds`` runs) against vmapped seeds.
"""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
import tempfile
import time

import jax
import numpy as np

from dreamjax import data, memory
from dreamjax.rng import make_key
from dreamjax.dream import rollout as R
from dreamjax.dream import losses, train
from dreamjax.model.dreaming import DreamingModel, ModelConfig
from dreamjax.sharding import split_leading


def recipe_windows(cfg, rng) -> tuple:
    """Random uint8 k-step windows (a :class:`data.Batch`) and P's labels (or None) in
    the shapes a recipe's ``train-model`` steps take: a mask channel with
    ``train.target_weight``, labels with ``train.target_pos_weight``."""
    b, k, s = cfg.train.batch, cfg.train.rollout_steps, cfg.model.image_size
    c = 4 if cfg.train.target_weight else 3
    img = lambda *n: rng.integers(0, 256, (*n, s, s, c), dtype=np.uint8)
    act = lambda *n: rng.uniform([-30, 0, -30], [30, 20, 30], (*n, 3)).astype(np.float32)
    more = dict(more_actions=act(b, k - 1), more_images=img(b, k - 1),
                more_goals=rng.uniform(size=(b, k - 1)) < 0.1) if k > 1 else {}
    batch = data.Batch(image=img(b), action=act(b), next_image=img(b), next_goal=rng.uniform(size=b) < 0.1, **more)
    rel = rng.uniform(size=(b, k + 1, 3)).astype(np.float32) if cfg.train.target_pos_weight else None
    return batch, rel


def time_train_step(model_cfg: ModelConfig, batch_size: int, steps: int, seed: int = 0) -> tuple[float, float]:
    """(seconds per training step, the median of ``steps`` after one compile step;
    FLOPs per step, XLA's cost analysis of the compiled step)."""
    tc = train.TrainConfig(batch=batch_size)
    model = DreamingModel(model_cfg)
    optimizer, _ = train.make_optimizer(tc, steps_per_epoch=100)
    step = train.make_steps(model, tc, optimizer).train
    batch, _ = recipe_windows(train.DreamConfig(model=model_cfg, train=tc), np.random.default_rng(seed))
    params = model.init(make_key(seed))
    opt_state = optimizer.init(params)
    step = step.lower(params, opt_state, make_key(1), batch, 5.0, 0).compile()  # compiled once, timed below
    flops = step.cost_analysis()["flops"]
    params, opt_state, m = step(params, opt_state, make_key(1), batch, 5.0, 0)
    jax.block_until_ready(m)
    times = []
    for i in range(steps):
        t0 = time.perf_counter()
        params, opt_state, m = step(params, opt_state, make_key(i), batch, 5.0, 0)
        jax.block_until_ready(m)
        times.append(time.perf_counter() - t0)
    return float(np.median(times)), float(flops)


PAPER_SCHEDULE_PAIRS = 20 * 5000  # 20 epochs of a 5,000-action recording (Appendix A)


def step_in_fresh_process(batch: int, steps: int, variant: str, env: dict) -> float:
    """Seconds per training step in the matmul forms, timed by ``python -m dreamjax bench
    train-model`` in a new process with ``env`` added to this one's environment."""
    with tempfile.TemporaryDirectory() as d:
        path = os.path.join(d, "bench.json")
        cmd = [sys.executable, "-m", "dreamjax", "bench", "train-model", "--batch", str(batch), "--steps", str(steps),
               "--variant", variant, "--no-plain", "--no-malloc", "--json", path]
        run = subprocess.run(cmd, env={**os.environ, **env}, capture_output=True, text=True)
        if run.returncode:
            raise RuntimeError(f"{' '.join(cmd)} failed ({run.returncode}): {run.stderr[-2000:]}")
        with open(path) as f:
            return json.load(f)["fast_step_s"]


def bench_train_model(batch: int = 64, steps: int = 5, variant: str = "conv", plain: bool = True,
                      malloc: bool = True) -> dict:
    cfg = ModelConfig(variant=variant, num_targets=7 if variant == "tsd" else 1)
    fast_s, flops = time_train_step(cfg, batch, steps)
    peak = matmul_flops_per_s()
    out = {"variant": variant, "batch": batch, "kept_memory": memory.applied,
           "fast_step_s": fast_s, "fast_pairs_per_s": batch / fast_s,
           "paper_schedule_s": PAPER_SCHEDULE_PAIRS / (batch / fast_s), "flops_per_pair": flops / batch,
           "matmul_flops_per_s": peak, "roofline_fraction": flops / fast_s / peak,
           "roofline_schedule_s": PAPER_SCHEDULE_PAIRS * flops / batch / peak}
    if plain:
        plain_s, _ = time_train_step(dataclasses.replace(cfg, fast=False), batch, max(2, steps // 2))
        out.update({"plain_step_s": plain_s, "plain_pairs_per_s": batch / plain_s, "speedup": plain_s / fast_s})
    if malloc:
        system_s = step_in_fresh_process(batch, steps, variant, {memory.OPT_OUT: "system"})
        out.update({"system_malloc_step_s": system_s, "system_malloc_pairs_per_s": batch / system_s,
                    "malloc_speedup": system_s / fast_s})
    return out


class DensePerStep(DreamingModel):
    """The model with each transition step building its own dense matrices of the 3x3
    kernels (as before ``DreamingModel.with_dense_transition``), for the bench's comparison."""

    def with_dense_transition(self, params):
        return params


def bench_train_recipe(name: str = "approach", steps: int = 5, episode_steps: int = 20, actions: int = 5000) -> dict:
    """Seconds per step of recipe ``name``'s joint step, its transition-only step from
    the images, and from cached posteriors (medians of ``steps`` after a compile), and
    its epochs' time at those rates on ``actions`` actions in episodes of ``episode_steps``."""
    from dreamjax import recipes

    cfg = recipes.model_config(name, data="")
    tc = cfg.train
    model_cfg = dataclasses.replace(cfg.model, target_head=tc.target_pos_weight > 0,
                                    target_view=tc.target_pos_weight > 0 and tc.target_view_weight > 0)
    model = DreamingModel(model_cfg)
    optimizer, _ = train.make_optimizer(tc, steps_per_epoch=100)
    fns = train.make_steps(model, tc, optimizer)
    batch, rel = recipe_windows(dataclasses.replace(cfg, model=model_cfg), np.random.default_rng(0))
    params = model.init(make_key(0))
    opt_state = optimizer.init(params)
    cache = lambda x: losses.encode_frames(model, params, x.reshape(-1, *x.shape[-3:])).reshape(
        *x.shape[:-3], *model_cfg.state_shape()[:-1], -1)
    states = batch._replace(**{f: cache(getattr(batch, f)) for f in data.IMAGE_FIELDS if getattr(batch, f) is not None})
    per_step = train.make_steps(DensePerStep(model_cfg), tc, optimizer)
    forms = {"joint": lambda k: fns.train(params, opt_state, k, batch, 1.0, 0, None, rel),
             "transition_from_images": lambda k: fns.train(params, opt_state, k, batch, 1.0, 0, None, rel, frozen=True),
             "transition_from_cache": lambda k: fns.transition(params, opt_state, k, states, 1.0, None),
             "joint_dense_per_step": lambda k: per_step.train(params, opt_state, k, batch, 1.0, 0, None, rel),
             "transition_from_cache_dense_per_step": lambda k: per_step.transition(params, opt_state, k, states, 1.0,
                                                                                   None)}
    out = {"recipe": name, "batch": tc.batch, "rollout_steps": tc.rollout_steps}
    for fn in forms.values():
        jax.block_until_ready(fn(make_key(0)))
    times = {form: [] for form in forms}
    for i in range(steps):  # the forms in turn, so that a change of the machine's speed reaches them all
        for form, fn in forms.items():
            t0 = time.perf_counter()
            jax.block_until_ready(fn(make_key(i)))
            times[form].append(time.perf_counter() - t0)
    out.update({f"{form}_step_s": float(np.median(t)) for form, t in times.items()})
    windows = actions // episode_steps * (episode_steps - tc.rollout_steps + 1)
    per_epoch = int(windows * (1 - tc.val_fraction)) // tc.batch
    out["steps_per_epoch"] = per_epoch
    for form in ("transition_from_images", "transition_from_cache"):
        out[f"schedule_s_{form}"] = per_epoch * (tc.epochs * out["joint_step_s"]
                                                 + tc.transition_epochs * out[f"{form}_step_s"])
    return out


def conv_macs(k: int, cin: int, cout: int, grid: int, same: bool) -> int:
    """Multiply-adds of a k x k stride-1 conv on a grid x grid map, counting only taps
    that fall inside the map (SAME) or the one full-size output (VALID, k == grid)."""
    if not same:
        return (grid - k + 1) ** 2 * k * k * cin * cout
    lo = (k - 1) // 2
    taps = sum(sum(0 <= y + d - lo < grid for d in range(k)) for y in range(grid)) ** 2
    return taps * cin * cout


def transition_flops(cfg: ModelConfig, hidden: int = 32) -> int:
    """Useful FLOPs (2 x multiply-adds) of one dreamed step of the conv model: the actor,
    G(a) + F (Appendix A), and the goal detector on the new state."""
    g, c = cfg.grid, cfg.state_channels
    macs = conv_macs(g, c, hidden, g, False) + hidden * 3  # actor
    macs += 3 * 64 + 64 * 128  # action fc layers
    macs += conv_macs(3, 32, 32, g, True) + conv_macs(1, 32, 64, g, True)  # action convs
    w0, w1, w2 = cfg.transition_channels
    macs += conv_macs(3, c + 64, w0, g, True) + conv_macs(1, w0, w1, g, True)
    macs += conv_macs(3, w1, w2, g, True) + conv_macs(1, w2, c, g, True)  # F
    macs += conv_macs(min(2, g), c, 32, g, False) + 32 * (g - min(2, g) + 1) ** 2  # R
    return 2 * macs


def _best_time(fn, *args, repeats: int = 3) -> float:
    jax.block_until_ready(fn(*args))
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(*args))
        times.append(time.perf_counter() - t0)
    return float(min(times))


def matmul_flops_per_s(sizes=(1024, 2048, 4096)) -> float:
    """The best FLOP/s of square float32 matmuls of these sizes (the roofline)."""
    best = 0.0
    for n in sizes:
        x = jax.random.normal(make_key(0), (n, n), dtype=np.float32)
        best = max(best, 2 * n**3 / _best_time(jax.jit(lambda a: a @ a), x))
    return best


def bench_rollout(batch: int = 256, steps: int = 30, big_batch: int = 4096, cmaes_generation: bool = True) -> dict:
    from dreamjax.learn import cmaes
    from dreamjax.learn import policy as P
    from dreamjax.learn.common import LearnConfig

    cfg = ModelConfig()
    model = DreamingModel(cfg)
    params = model.init(make_key(0))
    actor = P.init_actor(make_key(1), cfg.state_shape())
    dream = jax.jit(lambda k, s0: R.rollout(model, params, P.sample, actor, k, s0, steps).returns)
    out = {"steps": steps, "flops_per_transition": transition_flops(cfg), "matmul_flops_per_s": matmul_flops_per_s()}
    for name, b in (("", batch), ("_big", big_batch)):
        s0 = R.prior_states(model, make_key(2), b)
        tps = b * steps / _best_time(dream, make_key(3), s0)
        out[f"batch{name}"] = b
        out[f"transitions_per_s{name}"] = tps
        out[f"roofline_fraction{name}"] = tps * out["flops_per_transition"] / out["matmul_flops_per_s"]
    out["devices"] = len(jax.devices())
    if out["devices"] > 1:  # the big batch split over every local device, against one device above
        spread = jax.jit(lambda k, s0: R.rollout(model, params, P.sample, actor, k, split_leading(s0), steps).returns)
        s0 = R.prior_states(model, make_key(2), big_batch)
        out["transitions_per_s_big_all_devices"] = big_batch * steps / _best_time(spread, make_key(3), s0)
        out["all_devices_speedup"] = out["transitions_per_s_big_all_devices"] / out["transitions_per_s_big"]
    if cmaes_generation:
        lc = LearnConfig(algo="cmaes")
        learner = cmaes.make(model, params, lc)
        state = jax.jit(learner.init)(make_key(4))
        s0 = R.prior_states(model, make_key(5), lc.cmaes.trajectories)
        update = jax.jit(learner.update)
        out["cmaes_generation_s"] = _best_time(lambda st: update(make_key(6), st, s0)[1]["return"], state, repeats=1)
        out["cmaes_shape"] = [lc.cmaes.population, lc.cmaes.trajectories, lc.cmaes.horizon]
    return out


def bench_sweep(points: int = 4, seeds: int = 2, updates: int = 5, algo: str = "actor-critic",
                model_cfg: ModelConfig = ModelConfig(), overrides=()) -> dict:
    """Member-updates per second of a sweep's chunk of ``updates`` updates in each form
    (the module's docstring) on a model of ``model_cfg`` (the paper's) with random
    parameters, over ``points`` learning rates (CMA-ES: initial sigmas) and ``seeds``
    seeds; the best of three timed calls after a compile. ``overrides`` ("a.b=v")
    apply to the learner's config."""
    import jax.numpy as jnp

    from dreamjax import config as C
    from dreamjax.learn import run
    from dreamjax.learn.common import LearnConfig

    cfg = C.apply_overrides(LearnConfig(algo=algo, starts="random"), overrides)
    model = DreamingModel(model_cfg)
    learner = run.MAKERS[algo](model, model.init(make_key(0)), cfg)
    bank = jnp.zeros((1, *model.cfg.state_shape()))
    idx = jnp.arange(updates)
    grid = {"rl.lr" if algo != "cmaes" else "cmaes.std_init": jnp.geomspace(0.001, 0.03, points).astype(np.float32)}
    forms = {"alone": ({}, 1, "vmap", "map"), "points_vmap": (grid, 1, "vmap", "map"),
             "points_map": (grid, 1, "map", "map"), "seeds_map": ({}, seeds, "vmap", "map"),
             "seeds_vmap": ({}, seeds, "vmap", "vmap")}
    out = {"algo": algo, "points": points, "seeds": seeds, "updates": updates, "batch": cfg.batch,
           "horizon": cfg.rl.horizon if algo != "cmaes" else cfg.cmaes.horizon}
    for form, (hyper, n_seeds, point_form, seed_form) in forms.items():
        keys = jnp.stack([make_key(s) for s in range(n_seeds)])
        state = run.initial_state(learner, keys, hyper)
        chunk = run.compiled_chunk(learner, cfg, hyper, point_form, seed_form)
        members = n_seeds * (points if hyper else 1)
        out[f"{form}_member_updates_per_s"] = members * updates / _best_time(
            lambda st: chunk(st, keys, idx, bank)[1]["return"], state)
    for form in ("points_vmap", "points_map", "seeds_map", "seeds_vmap"):
        out[f"{form}_speedup"] = out[f"{form}_member_updates_per_s"] / out["alone_member_updates_per_s"]
    return out
