import json
import subprocess

import numpy as np
import pytest

from dreamjax import bench
from dreamjax.model.dreaming import ModelConfig


def test_conv_macs_counts_only_taps_inside_the_map():
    assert bench.conv_macs(3, 1, 1, 2, same=True) == 16  # 4 outputs x 4 taps on a 2x2 map
    assert bench.conv_macs(3, 1, 1, 3, same=True) == 49  # 3x3 map: 4*4 + 4*6 + 9
    assert bench.conv_macs(1, 2, 5, 4, same=True) == 16 * 10
    assert bench.conv_macs(2, 3, 4, 2, same=False) == 4 * 12


def test_transition_flops_of_the_paper_model():
    # F alone: 2 * 4 * (4 * 320 * 512 + 512 * 512 + 4 * 512 * 256 + 256 * 256) = 12.06 MFLOP
    f = 2 * 4 * (4 * 320 * 512 + 512 * 512 + 4 * 512 * 256 + 256 * 256)
    total = bench.transition_flops(ModelConfig())
    assert f < total < f * 1.03
    assert np.isclose(total / 1e6, 12.2, atol=0.1)
    narrow = bench.transition_flops(ModelConfig(transition_channels=(64, 32, 16)))
    f_narrow = 2 * 4 * (4 * 320 * 64 + 64 * 32 + 4 * 32 * 16 + 16 * 256)
    assert np.isclose(total - narrow, f - f_narrow)  # F's widths come from the config


def test_train_step_flops_are_per_batch_and_count_the_convs():
    _, one = bench.time_train_step(ModelConfig(), batch_size=1, steps=1)
    _, two = bench.time_train_step(ModelConfig(), batch_size=2, steps=1)
    per_pair = two - one  # Adam's per-parameter work cancels
    assert 1.5 < two / one <= 2.0  # the pair's work dominates the step
    # The encoder's forward multiply-adds on one 64x64 image (Appendix A), by hand:
    # 31^2*16*3*32 + 14^2*16*32*64 + 6^2*16*64*128 + 2^2*16*128*256 + 2 * 2^2*256*256
    enc = 961 * 1536 + 196 * 32768 + 36 * 131072 + 4 * 524288 + 2 * 262144  # 15.2 M
    # A pair encodes I_t (trained) and I_t+1 and decodes twice: far more than 2 encoder passes.
    assert per_pair > 2 * 2 * enc


def test_bench_train_model_reports_the_roofline(monkeypatch):
    monkeypatch.setattr(bench, "time_train_step", lambda cfg, b, steps: (0.5, 1e9 * b))
    monkeypatch.setattr(bench, "matmul_flops_per_s", lambda: 8e9)
    r = bench.bench_train_model(batch=4, plain=False, malloc=False)
    assert r["fast_pairs_per_s"] == 8 and r["flops_per_pair"] == 1e9
    assert r["roofline_fraction"] == 1.0  # 4 GFLOP in 0.5 s against 8 GFLOP/s
    assert np.isclose(r["roofline_schedule_s"], 100_000 * 1e9 / 8e9)


def test_bench_train_model_times_glibc_defaults_in_a_fresh_process(monkeypatch):
    seen = {}

    def fake_run(cmd, env, **kw):
        seen.update(cmd=cmd, env=env)
        with open(cmd[cmd.index("--json") + 1], "w") as f:
            json.dump({"fast_step_s": 0.75}, f)
        return subprocess.CompletedProcess(cmd, 0, "", "")

    monkeypatch.setattr(bench.subprocess, "run", fake_run)
    monkeypatch.setattr(bench, "time_train_step", lambda cfg, b, steps: (0.5, 1e9 * b))
    monkeypatch.setattr(bench, "matmul_flops_per_s", lambda: 8e9)
    r = bench.bench_train_model(batch=4, plain=False)
    assert seen["env"]["DREAMJAX_MALLOC"] == "system"
    assert seen["cmd"][seen["cmd"].index("--batch") + 1] == "4" and "--no-malloc" in seen["cmd"]
    assert r["system_malloc_step_s"] == 0.75 and r["malloc_speedup"] == 1.5


def test_a_failing_fresh_process_is_a_clear_error(monkeypatch):
    monkeypatch.setattr(bench.subprocess, "run",
                        lambda cmd, **kw: subprocess.CompletedProcess(cmd, 1, "", "MemoryError: out of memory"))
    with pytest.raises(RuntimeError, match="failed \\(1\\).*out of memory"):
        bench.step_in_fresh_process(4, 1, "conv", {"DREAMJAX_MALLOC": "system"})


def test_bench_train_recipe_times_the_recipes_own_steps(monkeypatch):
    """train-recipe: the joint and both transition-only steps of a recipe, and its
    epochs' time from those rates (here the test-size approach recipe, 3-step windows)."""
    from dreamjax import recipes
    from tests.test_quickstart import TINY

    monkeypatch.setitem(recipes.RECIPES, "tiny", TINY)
    r = bench.bench_train_recipe("tiny", steps=1)
    assert (r["recipe"], r["batch"], r["rollout_steps"]) == ("tiny", TINY.model["train.batch"], 3)
    windows = 250 * 18  # 5,000 actions in 20-step episodes, 18 3-step windows each
    assert r["steps_per_epoch"] == int(windows * (1 - TINY.model["train.val_fraction"])) // TINY.model["train.batch"]
    for form in ("joint", "transition_from_images", "transition_from_cache", "joint_dense_per_step",
                 "transition_from_cache_dense_per_step"):
        assert r[f"{form}_step_s"] > 0
    n = r["steps_per_epoch"]
    assert np.isclose(r["schedule_s_transition_from_cache"], n * (r["joint_step_s"] + r["transition_from_cache_step_s"]))


@pytest.mark.parametrize("algo", ["reinforce", "cmaes"])
def test_bench_sweep_times_every_form_against_one_member_alone(algo):
    tiny = ModelConfig(image_size=32, state_channels=8, encoder_channels=(4, 8, 8), decoder_channels=(8, 8, 4, 3),
                       transition_channels=(32, 32, 16))
    r = bench.bench_sweep(points=2, seeds=2, updates=1, algo=algo, model_cfg=tiny,
                          overrides=["rl.batch=4", "rl.horizon=3", "hidden=4", "cmaes.population=4",
                                     "cmaes.trajectories=4", "cmaes.horizon=3"])
    for form in ("points_vmap", "points_map", "seeds_map", "seeds_vmap"):
        assert r[f"{form}_member_updates_per_s"] > 0
        assert r[f"{form}_speedup"] == r[f"{form}_member_updates_per_s"] / r["alone_member_updates_per_s"]
    assert (r["batch"], r["horizon"]) == (4, 3)
