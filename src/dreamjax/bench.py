"""Benchmarks, ``python -m dreamjax bench <what>``: ratios measured side by side.

``train-model``: examples (pairs) per second of one jitted training step of the
dreaming model (Eq. 4 with Adam), in the matmul forms of ``model/layers.py`` and in
the plain ``lax.conv`` forms, in the same process on the same random batch; plus
the time the paper's schedule (20 epochs of a 5,000-action recording) would take.
"""

from __future__ import annotations

import dataclasses
import time

import jax
import numpy as np

from dreamjax.rng import make_key
from dreamjax.dream import train
from dreamjax.model.dreaming import DreamingModel, ModelConfig


def time_train_step(model_cfg: ModelConfig, batch_size: int, steps: int, seed: int = 0) -> float:
    """Seconds per training step (median of ``steps`` after one compile step)."""
    tc = train.TrainConfig(batch=batch_size)
    model = DreamingModel(model_cfg)
    optimizer, _ = train.make_optimizer(tc, steps_per_epoch=100)
    step, _ = train.make_steps(model, tc, optimizer)
    rng = np.random.default_rng(seed)
    s = model_cfg.image_size
    batch = (rng.integers(0, 256, (batch_size, s, s, 3), dtype=np.uint8),
             rng.uniform([-30, 0, -30], [30, 20, 30], (batch_size, 3)).astype(np.float32),
             rng.integers(0, 256, (batch_size, s, s, 3), dtype=np.uint8), rng.uniform(size=batch_size) < 0.1)
    params = model.init(make_key(seed))
    opt_state = optimizer.init(params)
    params, opt_state, m = step(params, opt_state, make_key(1), batch, 5.0, 0)
    jax.block_until_ready(m)
    times = []
    for i in range(steps):
        t0 = time.perf_counter()
        params, opt_state, m = step(params, opt_state, make_key(i), batch, 5.0, 0)
        jax.block_until_ready(m)
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def bench_train_model(batch: int = 64, steps: int = 5, variant: str = "conv", plain: bool = True) -> dict:
    cfg = ModelConfig(variant=variant, num_targets=7 if variant == "tsd" else 1)
    fast_s = time_train_step(cfg, batch, steps)
    out = {"variant": variant, "batch": batch, "fast_step_s": fast_s, "fast_pairs_per_s": batch / fast_s,
           "paper_schedule_s": 20 * 5000 / (batch / fast_s)}
    if plain:
        plain_s = time_train_step(dataclasses.replace(cfg, fast=False), batch, max(2, steps // 2))
        out.update({"plain_step_s": plain_s, "plain_pairs_per_s": batch / plain_s, "speedup": plain_s / fast_s})
    return out
