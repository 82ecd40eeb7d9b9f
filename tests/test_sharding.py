"""Sharded dreams, learners and training on two CPU devices give the one-device numbers."""

import json
import os
import subprocess
import sys

import numpy as np

from tests.conftest import TINY_MODEL

PROBE = r"""
import json, sys
import jax, jax.numpy as jnp, numpy as np
from dreamjax import config as C, sharding
from dreamjax.dream import train
from dreamjax.learn import run
from dreamjax.learn.common import LearnConfig

model, recording, out, tiny = sys.argv[1], sys.argv[2], sys.argv[3], json.loads(sys.argv[4])
spread = jax.jit(sharding.split_leading)(jnp.ones((4, 3)))
result = {"devices": len(jax.devices()), "split_over": len(spread.sharding.device_set)}
from dreamjax.dream import rollout as R
from dreamjax.learn import policy as P
from dreamjax.rng import make_key
m, mp, mcfg = train.load_run(model)
actor = P.init_actor(make_key(1), mcfg.model.state_shape(), 4)
s0 = R.prior_states(m, make_key(2), 16)
dream = lambda split: jax.jit(lambda k, s: R.rollout(m, mp, P.sample, actor, k, split(s), 6, keep_states=True))(
    make_key(3), s0)
plain, spread = dream(lambda s: s), dream(sharding.split_leading)
result["rollout_split_over"] = len(spread.states.sharding.device_set)
result["rollout_max_diff"] = max(float(jnp.abs(a - b).max()) for a, b in zip(plain, spread) if a is not None)
small = ["rl.iterations=4", "rl.chunk=2", "rl.batch=8", "rl.horizon=5", "hidden=4", "cmaes.population=4",
         "cmaes.generations=2", "cmaes.trajectories=4", "cmaes.horizon=4", "cmaes.form=sep"]
for algo in ("actor-critic", "cmaes"):
    cfg = C.apply_overrides(LearnConfig(model=model, algo=algo), small)
    result[algo] = run.learn(f"{out}/{algo}", cfg, progress=False)
    result[algo + "_actor"] = [np.asarray(x).tolist() for x in jax.tree_util.tree_leaves(run.load_policy(f"{out}/{algo}")[4])]
cfg = C.apply_overrides(train.DreamConfig(data=recording), tiny + ["train.epochs=1"])
result["train"] = train.train(f"{out}/model", cfg, progress=False)
print("RESULT" + json.dumps(result))
"""


def probe(devices: int, tiny_run, tiny_recording, out) -> dict:
    flags = [f for f in os.environ.get("XLA_FLAGS", "").split() if "device_count" not in f]
    env = {**os.environ, "XLA_FLAGS": " ".join(flags + [f"--xla_force_host_platform_device_count={devices}"])}
    done = subprocess.run([sys.executable, "-c", PROBE, tiny_run, tiny_recording, str(out), json.dumps(TINY_MODEL)],
                          env=env, capture_output=True, text=True)
    assert done.returncode == 0, done.stderr[-3000:]
    return json.loads(next(x for x in done.stdout.splitlines() if x.startswith("RESULT"))[len("RESULT"):])


def close(a: dict, b: dict, what: str):
    """The same keys, and every number within float32 round-off."""
    assert set(a) == set(b), what
    for k in a:
        if isinstance(a[k], dict):
            close(a[k], b[k], f"{what}: {k}")
        elif isinstance(a[k], (int, float)) and not k.endswith(("_s", "per_s")):  # not the timings
            np.testing.assert_allclose(a[k], b[k], rtol=2e-4, atol=2e-5, err_msg=f"{what}: {k}")


def test_two_devices_split_the_batch_and_give_the_one_device_numbers(tiny_run, tiny_recording, tmp_path):
    one = probe(1, tiny_run, tiny_recording, tmp_path / "one")
    two = probe(2, tiny_run, tiny_recording, tmp_path / "two")
    assert (one["devices"], one["split_over"]) == (1, 1)
    assert (two["devices"], two["split_over"]) == (2, 2)  # the mesh is live: the batch axis really is split
    assert two["rollout_split_over"] == 2 and two["rollout_max_diff"] < 1e-4  # a dream on both devices, as on one
    for algo in ("actor-critic", "cmaes"):
        close(one[algo], two[algo], algo)
        for x, y in zip(one[algo + "_actor"], two[algo + "_actor"]):
            np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=2e-4, atol=2e-5, err_msg=algo)
    assert {"loss", "recon", "goal"} <= set(one["train"]["val"])
    close(one["train"], two["train"], "train-model")
