import dataclasses
import json
import os
import shutil

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from dreamjax import actions as A
from dreamjax import bench
from dreamjax import config as C
from dreamjax import runs
from dreamjax.dream import augment, losses, train
from dreamjax.model.dreaming import DreamingModel, ModelConfig
from dreamjax.rng import make_key

from tests.conftest import scalar_events
from tests.conftest import tiny_train_cfg as tiny_cfg


def final_params(run):
    return train.load_run(run)[1]


@pytest.fixture()
def trained(tiny_run):
    return tiny_run


def test_run_folder_holds_config_metrics_and_checkpoints(trained):
    cfg = json.load(open(os.path.join(trained, "config.json")))
    assert cfg["config"]["model"]["image_size"] == 32  # taken from the recording
    metrics = json.load(open(os.path.join(trained, "metrics.json")))["epochs"]
    assert [e["epoch"] for e in metrics] == [1, 2]
    for key in ("loss", "recon", "kl", "state", "future_recon", "goal"):
        assert np.isfinite(metrics[-1]["train"][key]) and np.isfinite(metrics[-1]["val"][key])
    assert json.load(open(os.path.join(trained, "state.json")))["checkpoint"] == "checkpoints/epoch_0002"
    model, params, _ = train.load_run(trained)
    assert runs.tree_shapes(params)["encoder/mu/kernel"] == (1, 1, 8, 8)


def test_loss_falls_on_a_tiny_recording(tiny_recording, tmp_path):
    run = str(tmp_path / "falls")
    train.train(run, tiny_cfg(tiny_recording, "train.epochs=10", "train.lr=0.005"), progress=False)
    epochs = json.load(open(os.path.join(run, "metrics.json")))["epochs"]
    first, last = epochs[0]["train"], epochs[-1]["train"]
    assert last["loss"] < 0.7 * first["loss"]
    assert last["recon"] < first["recon"]


def test_resume_equals_an_uninterrupted_run(trained, tiny_recording, tmp_path, interrupt_after_first_checkpoint):
    run = str(tmp_path / "resumed")
    disarm = interrupt_after_first_checkpoint()
    with pytest.raises(KeyboardInterrupt):
        train.train(run, tiny_cfg(tiny_recording, "train.epochs=2"), progress=False)
    assert json.load(open(os.path.join(run, "state.json")))["epoch"] == 1
    disarm()
    with pytest.raises(train.TrainingError, match="already holds a run; pass --resume"):
        train.train(run, tiny_cfg(tiny_recording, "train.epochs=2"), progress=False)
    train.train(run, tiny_cfg(tiny_recording, "train.epochs=2"), resume=True, progress=False)
    epochs = json.load(open(os.path.join(run, "metrics.json")))["epochs"]
    assert [json.loads(x) for x in open(os.path.join(run, "metrics.jsonl"))] == epochs  # streamed, once per epoch
    events = {(tag, step): v for tag, step, v in scalar_events(os.path.join(run, "tensorboard"))}
    assert events[("val/loss", 2)] == pytest.approx(epochs[1]["val"]["loss"], rel=1e-6)
    assert sorted(step for tag, step in events if tag == "train/loss") == [1, 2]
    a, b = final_params(trained), final_params(run)
    for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)):
        assert np.array_equal(np.asarray(x), np.asarray(y))
    with pytest.raises(train.TrainingError, match="different config"):
        train.train(run, tiny_cfg(tiny_recording, "train.epochs=2", "train.lr=0.5"), resume=True, progress=False)


def test_nan_or_diverged_loss_stops_and_keeps_the_last_good_checkpoint(trained, tmp_path, monkeypatch):
    run = str(tmp_path / "nan")
    shutil.copytree(trained, run)
    cfg = train.C.from_dict(train.DreamConfig, json.load(open(os.path.join(run, "config.json")))["config"])
    cfg = C.replace(cfg, "train.epochs", 3)
    data_cfg = json.load(open(os.path.join(run, "config.json")))
    data_cfg["config"] = C.to_dict(cfg)
    train.data.write_json(os.path.join(run, "config.json"), data_cfg)
    real = losses.joint_loss

    def nan_loss(*args, **kw):
        loss, m = real(*args, **kw)
        return loss * jnp.nan, {**m, "loss": loss * jnp.nan}

    monkeypatch.setattr(losses, "joint_loss", nan_loss)
    with pytest.raises(train.TrainingError, match=r"loss became nan at epoch 3, step 1.*last good checkpoint "
                                                  r"\(epoch 2\)"):
        train.train(run, cfg, resume=True, progress=False)
    assert json.load(open(os.path.join(run, "state.json")))["epoch"] == 2
    good = final_params(run)  # still loads
    assert all(np.isfinite(np.asarray(x)).all() for x in jax.tree_util.tree_leaves(good))

    def diverged(*args, **kw):  # finite, but far beyond anything the first epoch saw
        loss, m = real(*args, **kw)
        return loss * 1e5, {**m, "loss": loss * 1e5}

    monkeypatch.setattr(losses, "joint_loss", diverged)
    with pytest.raises(train.TrainingError, match=r"at epoch 3, step 1, over 1000 x the first epoch's mean .*"
                                                  r"diverged.*last good checkpoint \(epoch 2\)"):
        train.train(run, cfg, resume=True, progress=False)
    assert json.load(open(os.path.join(run, "state.json")))["epoch"] == 2


def test_bad_checkpoints_are_clear_errors(trained, tiny_recording, tmp_path):
    with pytest.raises(train.TrainingError, match="config.json not found"):
        train.load_run(str(tmp_path / "nothing"))
    # Missing checkpoint folder.
    run = str(tmp_path / "missing")
    shutil.copytree(trained, run)
    shutil.rmtree(os.path.join(run, "checkpoints", "epoch_0002"))
    with pytest.raises(runs.RunError, match="checkpoint not found"):
        train.load_run(run)
    # Corrupt files.
    run = str(tmp_path / "corrupt")
    shutil.copytree(trained, run)
    for root, _, files in os.walk(os.path.join(run, "checkpoints", "epoch_0002", "params")):
        for f in files:
            with open(os.path.join(root, f), "wb") as fh:
                fh.write(b"\x00garbage")
    with pytest.raises(runs.RunError, match="epoch_0002"):
        train.load_run(run)
    # A checkpoint from another architecture.
    other = str(tmp_path / "other")
    train.train(other, tiny_cfg(tiny_recording, "train.epochs=1", "model.state_channels=4"), progress=False)
    run = str(tmp_path / "foreign")
    shutil.copytree(trained, run)
    shutil.rmtree(os.path.join(run, "checkpoints"))
    shutil.copytree(os.path.join(other, "checkpoints"), os.path.join(run, "checkpoints"))
    train.data.write_json(os.path.join(run, "state.json"), {"epoch": 1, "checkpoint": "checkpoints/epoch_0001"})
    with pytest.raises(runs.RunError, match=r"another architecture: shape of decoder/conv_0/kernel is "
                                                  r"\(3, 3, 4, 256\), expected \(3, 3, 8, 256\)"):
        train.load_run(run)


def test_multi_step_terms_follow_the_open_loop_dream(trained, tiny_recording, tmp_path):
    from dreamjax import data

    model, params, _ = train.load_run(trained)
    rec = data.load(tiny_recording)
    batch = rec.pairs(rec.window_pairs(3)[:4], k=3)
    i_t, a_t, _, _, a_more, i_more, g_more = batch
    s = model.state(params, i_t)
    f1 = model.step(params, s, a_t)
    state, goal, pos = losses.rollout_terms(model, params, f1[None], batch, 2.0)
    f2 = model.step(params, f1, a_more[:, 0])
    f3 = model.step(params, f2, a_more[:, 1])
    enc = lambda x: model.state(params, x)
    sse = lambda x, y: jnp.sum((x - y) ** 2, axis=(1, 2, 3)).mean()
    want = (sse(f2, enc(i_more[:, 0])) + sse(f3, enc(i_more[:, 1]))) / 2
    np.testing.assert_allclose(state, want, rtol=1e-5)
    assert np.isfinite(goal) and goal > 0 and pos == (0.0, 0.0)
    run = str(tmp_path / "k3")
    train.train(run, tiny_cfg(tiny_recording, "train.epochs=1", "train.rollout_steps=3"), progress=False)
    last = json.load(open(os.path.join(run, "metrics.json")))["epochs"][-1]["train"]
    assert np.isfinite(last["rollout_state"]) and np.isfinite(last["rollout_goal"])
    with pytest.raises(ValueError, match="train.rollout_steps must be >= 1"):
        train.train(str(tmp_path / "k0"), tiny_cfg(tiny_recording, "train.rollout_steps=0"), progress=False)


def test_an_ensemble_trains_every_member_and_resumes(tiny_recording, tmp_path, interrupt_after_first_checkpoint):
    """model.ensemble=3 with train.bootstrap: K transitions from different inits, each on
    its own resample, each fitted (its state loss falls), and the run resumes as any other."""
    cfg = tiny_cfg(tiny_recording, "train.epochs=2", "model.ensemble=3", "train.rollout_steps=2",
                   "train.bootstrap=true", "model.transition_channels=[128,128,64]")  # fits in 2 epochs
    runs = {name: str(tmp_path / name) for name in ("whole", "part")}
    train.train(runs["whole"], cfg, progress=False)
    disarm = interrupt_after_first_checkpoint()
    with pytest.raises(KeyboardInterrupt):
        train.train(runs["part"], cfg, progress=False)
    disarm()
    train.train(runs["part"], cfg, resume=True, progress=False)
    jax.tree_util.tree_map(np.testing.assert_array_equal, *(train.load_run(r)[1] for r in runs.values()))
    model, params, _ = train.load_run(runs["whole"])
    k = params["transition"]["conv_0"]["kernel"]
    assert k.shape[0] == 3 and not np.allclose(k[0], k[1])
    rec = train.data.load(tiny_recording)
    b = rec.pairs(np.arange(8))
    i_t, a_t, i_t1 = b.image, b.action, b.next_image
    s, target = model.state(params, i_t), model.state(params, i_t1)
    fresh = {**params, "transition": model.init(make_key(5))["transition"]}
    err = lambda p: jnp.sum((model.step_members(p, model.tile(s), a_t) - target) ** 2, axis=(2, 3, 4)).mean(1)
    assert np.all(err(params) < 0.7 * err(fresh))  # every member fitted, not just their mean


def test_bootstrap_counts_weigh_each_members_examples(tiny_recording):
    """train.bootstrap: fixed Poisson(1) resample counts per member and pair, from the
    seed; a member's state and goal losses weigh its examples by them, so a pair it
    did not draw (count 0) gives it no gradient."""
    cfg = tiny_cfg(tiny_recording, "model.ensemble=3", "train.bootstrap=true")
    counts = train.bootstrap_counts(cfg, 4000)
    assert counts.shape == (3, 4000) and abs(counts.mean() - 1.0) < 0.05 and (counts == 0).mean() > 0.3
    np.testing.assert_array_equal(counts, train.bootstrap_counts(cfg, 4000))
    assert not np.array_equal(counts[0], counts[1])
    assert not np.array_equal(counts, train.bootstrap_counts(dataclasses.replace(cfg, seed=1), 4000))

    model = train.DreamingModel(dataclasses.replace(cfg.model, image_size=32))
    params = model.init(make_key(0))
    f = jax.random.normal(make_key(1), (3, 4, *model.cfg.state_shape()))
    target = jax.random.normal(make_key(2), (4, *model.cfg.state_shape()))
    label = jnp.array([True, False, False, True])
    w = jnp.array([[1.0, 2.0, 0.0, 1.0], [0.0, 0.0, 0.0, 0.0], [1.0, 1.0, 1.0, 1.0]])
    sse = jnp.sum((f - target) ** 2, axis=(2, 3, 4))
    np.testing.assert_allclose(losses.member_state_loss(f, target, w), jnp.mean(w * sse), rtol=1e-5)
    np.testing.assert_allclose(losses.member_state_loss(f, target, jnp.ones((3, 4))),
                               losses.member_state_loss(f, target), rtol=1e-6)
    both = lambda f: losses.member_state_loss(f, target, w) + losses.member_goal_loss(model, params, f, label, 2.0,
                                                                                      True, w)
    g = jax.grad(both)(f)
    assert np.all(np.asarray(g[1]) == 0) and np.all(np.asarray(g[0, 2]) == 0)
    assert np.any(np.asarray(g[0, 1]) != 0) and np.any(np.asarray(g[2]) != 0)
    for bad in ("model.ensemble=1", "model.variant=tsd"):
        with pytest.raises(train.TrainingError, match="train.bootstrap"):
            train.train("unused", tiny_cfg(tiny_recording, "model.ensemble=3", "train.bootstrap=true", bad),
                        progress=False)


def test_clip_norm_clips_the_gradient_before_adam(tiny_recording):
    """train.clip_norm=c: each step's update is Adam's on g * min(1, c / |g|); the
    default (0) is plain Adam; a negative c is an error."""
    grads = [{"w": jnp.array([30.0, -40.0]), "b": jnp.array([0.0])}, {"w": jnp.array([0.3, 0.1]), "b": jnp.array([0.2])}]
    params = {"w": jnp.zeros(2), "b": jnp.zeros(1)}

    def updates(opt, scale=lambda g: g):
        state, out = opt.init(params), []
        for g in grads:
            u, state = opt.update(scale(g), state, params)
            out.append(u)
        return out

    clipped, _ = train.make_optimizer(train.TrainConfig(clip_norm=5.0), 10)
    plain, _ = train.make_optimizer(train.TrainConfig(), 10)
    norm = lambda g: float(np.sqrt(sum(float(jnp.sum(x**2)) for x in g.values())))
    by_hand = updates(plain, lambda g: {k: v * min(1.0, 5.0 / norm(g)) for k, v in g.items()})
    for got, want in zip(updates(clipped), by_hand):
        jax.tree_util.tree_map(lambda x, y: np.testing.assert_allclose(x, y, rtol=1e-5, atol=1e-8), got, want)
    assert not np.allclose(updates(plain)[1]["w"], by_hand[1]["w"])  # the clip changed the second step
    with pytest.raises(ValueError, match="train.clip_norm must be >= 0"):
        train.train("unused", tiny_cfg(tiny_recording, "train.clip_norm=-1"), progress=False)


def test_goal_loss_shapes_the_dream_only_when_asked(trained, tiny_recording):
    """train.goal_shapes_dream: R's loss on predicted states trains the transition too."""
    model, params, _ = train.load_run(trained)
    b = train.data.load(tiny_recording).pairs(np.arange(6))
    i_t, a_t = b.image, b.action
    g_t1 = np.arange(6) % 2 == 0  # both classes, so the loss has a gradient

    def loss(p, shape):
        f = model.step_members(p, model.tile(model.state(p, i_t)), a_t)
        return losses.member_goal_loss(model, p, f, g_t1, 2.0, shape)

    for shape in (False, True):
        grads = jax.jit(jax.grad(loss), static_argnums=1)(params, shape)
        norm = lambda tree: float(sum(jnp.sum(x**2) for x in jax.tree_util.tree_leaves(tree)))
        assert norm(grads["reward"]) > 0
        assert (norm(grads["transition"]) > 0) == shape and (norm(grads["encoder"]) > 0) == shape


def test_goal_weight_scales_only_the_goal_terms(trained, tiny_recording):
    """train.goal_weight w: the total is the other terms plus w times R's losses (one-step and open-loop)."""
    model, params, saved = train.load_run(trained)
    rec = train.data.load(tiny_recording)
    batch = rec.pairs(rec.window_pairs(3)[:4], k=3)
    named = {}
    for w in (1.0, 7.0):
        tc = dataclasses.replace(saved.train, rollout_steps=3, goal_weight=w)
        named[w] = losses.joint_loss(model, tc, params, make_key(1), batch, 2.0)[1]
    goal = named[1.0]["goal"] + named[1.0]["rollout_goal"]
    assert float(goal) > 0
    np.testing.assert_allclose(named[7.0]["loss"] - named[1.0]["loss"], 6.0 * goal, rtol=1e-4)
    for name in ("recon", "state", "goal", "rollout_goal"):
        np.testing.assert_allclose(named[7.0][name], named[1.0][name], rtol=1e-6)


def test_the_future_terms_can_be_kept_from_the_decoder_or_the_encoder(trained, tiny_recording, tmp_path):
    """train.future_trains_decoder / future_trains_encoder = false: the same losses, but
    the part held learns from the reconstruction of I_t and the KL alone, as with no
    future terms at all; the other parts' gradients do not change."""
    model, params, saved = train.load_run(trained)
    rec = train.data.load(tiny_recording)
    batch = rec.pairs(rec.window_pairs(3)[:4], k=3)

    def run(**fields):
        tc = dataclasses.replace(saved.train, rollout_steps=3, **fields)
        loss = lambda p: losses.joint_loss(model, tc, p, make_key(1), batch, 2.0)
        return jax.jit(jax.grad(lambda p: loss(p)[0]))(params), loss(params)[1]

    def close(a, b):
        return all(np.allclose(x, y, rtol=1e-4, atol=1e-7) for x, y in zip(jax.tree_util.tree_leaves(a),
                                                                          jax.tree_util.tree_leaves(b)))

    (plain, named), (no_future, _) = run(), run(future_weight=0.0)
    assert float(named["future_recon"]) > 0 and float(named["rollout_state"]) > 0
    for field, part, other in (("future_trains_decoder", "decoder", "encoder"),
                               ("future_trains_encoder", "encoder", "decoder")):
        held, held_named = run(**{field: False})
        for name in named:
            np.testing.assert_allclose(held_named[name], named[name], rtol=1e-6)
        assert close(held[part], no_future[part]) and not close(plain[part], no_future[part])
        assert close(held[other], plain[other]) and not close(held[other], no_future[other])
        assert close(held["transition"], plain["transition"])
        for variant in ("standard_reward", "e2c"):
            with pytest.raises(train.TrainingError, match=f"got model.variant={variant}"):
                train.train(str(tmp_path / variant), tiny_cfg(tiny_recording, f"train.{field}=false",
                                                              f"model.variant={variant}"), progress=False)
            assert not os.path.exists(tmp_path / variant / "state.json")


def test_decode_batch_decodes_each_group_with_its_targets_decoder():
    model = DreamingModel(ModelConfig(variant="tsd", num_targets=3, state_channels=8, image_size=32,
                                      decoder_channels=(8, 8, 4, 3), transition_channels=(16, 16, 8)))
    params = model.init(make_key(0))
    s = jax.random.normal(make_key(1), (2, 4, 2, 2, 8))  # (n, B = 2 groups of 2, *state)
    target = jnp.array([2, 0])
    out = losses.decode_batch(model, params, s, target)
    assert out.shape == (2, 4, 32, 32, 3)
    for g, t in enumerate((2, 0)):
        np.testing.assert_allclose(out[:, 2 * g : 2 * g + 2], jax.vmap(lambda x: model.decode(params, x, t))(
            s[:, 2 * g : 2 * g + 2]), atol=1e-6)


def test_the_transition_epochs_fit_the_states_alone(trained, tiny_recording):
    model, params, saved = train.load_run(trained)
    rec = train.data.load(tiny_recording)
    batch = rec.pairs(rec.window_pairs(3)[:4], k=3)
    tc = dataclasses.replace(saved.train, rollout_steps=3, still_weight=2.0, future_weight=0.25)
    named = losses.joint_loss(model, tc, params, make_key(1), batch, 2.0)[1]
    want = 0.25 * (named["state"] + named["rollout_state"]) + 2.0 * named["still"]
    np.testing.assert_allclose(losses.state_terms(tc, named), want, rtol=1e-6)
    assert float(named["future_recon"]) > 0 and float(named["goal"]) > 0  # in the joint loss, not in these



def test_transition_epochs_from_cached_posteriors_match_the_joint_loss(trained, tiny_recording):
    """The transition-only epochs step from each frame's posterior encoded once: the
    same state terms, with the same sampled state, and the same gradient for the
    transition as the joint loss computed from the images."""
    model, params, saved = train.load_run(trained)
    rec = train.data.load(tiny_recording)
    idx = rec.window_pairs(3)[:4]
    tc = dataclasses.replace(saved.train, rollout_steps=3, still_weight=2.0, future_weight=0.25)
    cached = dataclasses.replace(rec, images=losses.encode_frames(model, params, rec.images, chunk=5))
    key = make_key(3)

    def from_images(p):
        return losses.state_terms(tc, losses.joint_loss(model, tc, {**params, "transition": p}, key,
                                                        rec.pairs(idx, 3), 2.0)[1])

    def from_cache(p):
        return losses.transition_only_loss(model, tc, {**params, "transition": p}, key, cached.pairs(idx, 3), 2.0)[0]

    want, got = jax.value_and_grad(from_images)(params["transition"]), jax.value_and_grad(from_cache)(
        params["transition"])
    np.testing.assert_allclose(got[0], want[0], rtol=1e-5)
    for g, w in zip(jax.tree_util.tree_leaves(got[1]), jax.tree_util.tree_leaves(want[1])):
        np.testing.assert_allclose(g, w, rtol=1e-4, atol=1e-6)
    named = losses.transition_only_loss(model, tc, params, key, cached.pairs(idx, 3), 2.0)[1]
    assert set(named) == {"loss", "state", "still", "rollout_state", "rollout_goal"}
    assert train.caches_states(saved) and not train.caches_states(
        dataclasses.replace(saved, train=dataclasses.replace(saved.train, mirror=True)))


def test_the_transitions_dense_kernels_built_once_give_the_loss_and_gradient_of_every_form(trained, tiny_recording):
    """with_dense_transition: the dense matrices of F's 3x3 kernels built once per loss
    and shared by the rollout's steps give the same loss and gradient as building them
    at every step and as the plain lax.conv forms; an ensemble's members keep their own."""
    model, params, saved = train.load_run(trained)
    assert model.cfg.grid == 2 and set(model.with_dense_transition(params)["transition_dense"]) == {
        "conv_0", "conv_2", "action_conv_0"}

    rec = train.data.load(tiny_recording)
    batch = rec.pairs(rec.window_pairs(3)[:4], 3)
    tc = dataclasses.replace(saved.train, rollout_steps=3, still_weight=2.0)
    forms = {"once": model, "per step": bench.DensePerStep(model.cfg), "plain": DreamingModel(
        dataclasses.replace(model.cfg, fast=False))}
    got = {name: jax.value_and_grad(lambda p, m=m: losses.joint_loss(m, tc, p, make_key(2), batch, 2.0)[0])(params)
           for name, m in forms.items()}
    for name in ("per step", "plain"):
        np.testing.assert_allclose(got["once"][0], got[name][0], rtol=1e-5)
        for g, w in zip(jax.tree_util.tree_leaves(got["once"][1]), jax.tree_util.tree_leaves(got[name][1])):
            np.testing.assert_allclose(g, w, rtol=1e-3, atol=1e-5)
    ens = DreamingModel(dataclasses.replace(model.cfg, ensemble=2))
    p2 = ens.init(make_key(4))
    s, a = jnp.ones((3, *ens.cfg.state_shape())), batch.action[:3]
    np.testing.assert_allclose(ens.step_members(ens.with_dense_transition(p2), ens.tile(s), a),
                               ens.step_members(p2, ens.tile(s), a), rtol=1e-5, atol=1e-6)
    assert "transition_dense" not in forms["plain"].with_dense_transition(params)


def test_first_steps_stack_the_first_still_and_composed_predictions_in_one_pass(trained, tiny_recording):
    model, params, saved = train.load_run(trained)
    rec = train.data.load(tiny_recording)
    batch = rec.pairs(rec.window_pairs(2)[:5], k=2)
    s = model.state(params, batch.image)
    tc = dataclasses.replace(saved.train, still_weight=1.0, compose_weight=1.0)
    first = losses.first_steps(model, tc, params, s, batch)
    alone = {"first": batch.action, "still": np.zeros((5, 3), np.float32),
             "compose": A.compose(batch.action, batch.more_actions[:, 0], np)}
    assert set(first) == set(alone)
    for name, a in alone.items():
        np.testing.assert_allclose(first[name][0], model.step(params, s, jnp.asarray(a)), rtol=1e-4, atol=1e-5)
    assert set(losses.first_steps(model, saved.train, params, s, batch)) == {"first"}

def test_target_weight_counts_target_pixels_more(seg_recording, tmp_path):
    """train.target_weight: a fourth image channel marks the target's pixels (from the
    segmentation masks); they weigh 1 + w in both reconstruction terms, and the
    encoder still sees RGB only."""
    plain = train.data.load(seg_recording)
    rec = train.with_target_mask(plain)
    target = plain.segmentation == plain.manifest["segmentation_classes"].index("target")
    assert rec.images.shape == plain.images.shape[:3] + (4,) and target.any() and not target.all()
    np.testing.assert_array_equal(rec.images[..., :3], plain.images)
    x, w = losses.split_mask(rec.images, 3.0)
    np.testing.assert_array_equal(w[..., 0], 1.0 + 3.0 * target)
    np.testing.assert_allclose(x, plain.images / 255.0, atol=1e-7)
    assert np.all(losses.split_mask(plain.images, 3.0)[1] == 1.0)

    run = str(tmp_path / "tw")
    train.train(run, tiny_cfg(seg_recording, "train.epochs=1", "train.target_weight=5"), progress=False)
    model, params, cfg = train.load_run(run)
    assert cfg.train.target_weight == 5.0
    frames = np.flatnonzero(target.any(axis=(1, 2))[rec.pair_frame])[:4]  # pairs whose I_t shows the target
    batch = rec.pairs(frames)

    def recon(w):
        tc = dataclasses.replace(cfg.train, target_weight=w)
        named = losses.joint_loss(model, tc, params, make_key(1), batch, 1.0)[1]
        return float(named["recon"]), float(named["future_recon"])

    r0, r1, r2 = recon(0.0), recon(1.0), recon(2.0)
    for j in range(2):  # linear in w, with a positive target share
        assert r1[j] > r0[j]
        np.testing.assert_allclose(r2[j] - r0[j], 2 * (r1[j] - r0[j]), rtol=1e-3)
    assert recon(0.0) == r0  # and the same key gives the same loss


def test_target_weight_needs_masks_and_a_decoder(tiny_recording, seg_recording, tmp_path):
    with pytest.raises(train.TrainingError, match=r"train.target_weight=5 needs segmentation masks \(record with `collect --segmentation`\)"):
        train.train(str(tmp_path / "a"), tiny_cfg(tiny_recording, "train.target_weight=5"), progress=False)
    with pytest.raises(train.TrainingError, match="train.target_weight=5 needs a model with a decoder.*; got model.variant=standard_reward"):
        train.train(str(tmp_path / "b"), tiny_cfg(seg_recording, "train.target_weight=5",
                                                  "model.variant=standard_reward"), progress=False)
    with pytest.raises(ValueError, match="train.target_weight must be >= 0"):
        train.train(str(tmp_path / "c"), tiny_cfg(seg_recording, "train.target_weight=-1"), progress=False)
    assert not os.path.exists(tmp_path / "a" / "state.json")


def test_target_labels_are_the_targets_offset_in_the_robots_frame(tiny_recording):
    from dreamjax import geometry

    rec = train.data.load(tiny_recording)
    frames = np.arange(len(rec.images))
    labels = train.target_labels(rec, frames)
    rel = labels[:, :2] * train.TARGET_SCALE_M
    for f in frames:
        b = geometry.bearing(rec.poses[f], rec.target_xy[f])
        np.testing.assert_allclose(np.arctan2(rel[f, 1], rel[f, 0]), b, atol=1e-5)
        np.testing.assert_allclose(np.linalg.norm(rel[f]), np.linalg.norm(rec.target_xy[f] - rec.poses[f, :2]),
                                   rtol=1e-5)
        assert labels[f, 2] == (abs(np.degrees(b)) <= geometry.FOV_DEG / 2)
    pose = np.array([[1.0, 2.0, np.pi / 2], [1.0, 2.0, 0.0]], np.float32)  # facing +y, then +x
    two = dataclasses.replace(rec, poses=pose, target_xy=np.array([[2.0, 2.0], [2.0, 2.0]], np.float32))
    labels = train.target_labels(two, [0, 1])  # 1 m to the right, out of view; then 1 m ahead
    np.testing.assert_allclose(labels[:, :2] * train.TARGET_SCALE_M, [[0.0, -1.0], [1.0, 0.0]], atol=1e-6)
    np.testing.assert_array_equal(labels[:, 2], [0.0, 1.0])


def _head_window(recording, model, params, saved):
    """Four 3-step windows of ``recording`` with P's labels (some frames marked in view,
    some not), the joint loss's named terms on them (key 1), and the states P is read
    on: Enc(I_t), f and the two open-loop predictions, recomputed by hand."""
    rec = train.data.load(recording)
    idx = rec.window_pairs(3)[:4]
    batch, rel = rec.pairs(idx, k=3), train._rel(rec, saved, idx)
    rel[:, :, 2] = np.arange(16).reshape(4, 4) % 3 > 0
    named = losses.joint_loss(model, saved.train, params, make_key(1), batch, 1.0, rel=rel)[1]
    i_t, a_t, _, _, a_more, _, _ = batch
    mu = model.state(params, i_t)
    s = mu + jnp.exp(0.5 * model.encode(params, i_t)[1]) * jax.random.normal(make_key(1), mu.shape)
    f1 = model.step(params, s, a_t)
    f2 = model.step(params, f1, a_more[:, 0])
    return batch, rel, named, (mu, f1, f2, model.step(params, f2, a_more[:, 1]))


@pytest.fixture(scope="module")
def head_run(tiny_head_run):
    """The tiny model with P's position and in-view terms: (model, params, saved config, per-epoch metrics)."""
    model, params, saved = train.load_run(tiny_head_run)
    return model, params, saved, json.load(open(os.path.join(tiny_head_run, "metrics.json")))["epochs"]


def test_target_head_is_trained_on_encoded_and_dreamed_states(tiny_recording, head_run):
    """train.target_pos_weight: P reads the target's offset from Enc(I_t), from f and from
    each open-loop prediction; its loss is their sum (the rollout's as a mean) and its
    gradient reaches the encoder and the transition. Without the in-view term P has
    two outputs, with it three."""
    model, params, saved, epochs = head_run
    assert params["target_head"]["fc"]["kernel"].shape == (8 * 2 * 2, 3)
    no_view = DreamingModel(dataclasses.replace(saved.model, target_view=False))
    assert runs.tree_shapes(jax.eval_shape(no_view.init, make_key(0)))["target_head/fc/kernel"] == (8 * 2 * 2, 2)
    assert epochs[1]["train"]["target_pos"] < epochs[0]["train"]["target_pos"]

    batch, rel, named, (mu, f1, f2, f3) = _head_window(tiny_recording, model, params, saved)
    assert rel.shape == (4, 4, 3)
    err = lambda x, j: jnp.mean(rel[:, j, 2] * jnp.sum((model.target_position(params, x) - rel[:, j, :2]) ** 2, -1))
    np.testing.assert_allclose(named["target_pos"], err(mu, 0) + err(f1, 1) + (err(f2, 2) + err(f3, 3)) / 2,
                               rtol=1e-4)
    plain = losses.joint_loss(model, saved.train, params, make_key(1), batch, 1.0)[1]
    assert "target_pos" not in plain
    np.testing.assert_allclose(named["loss"] - plain["loss"], 10 * named["target_pos"] + 5 * named["target_view"],
                               rtol=1e-4)
    grads = jax.jit(jax.grad(lambda p: losses.joint_loss(model, saved.train, p, make_key(1), batch, 1.0, rel=rel)[1]
                             ["target_pos"]))(params)
    for part in ("encoder", "transition", "target_head"):
        assert float(sum(jnp.sum(x**2) for x in jax.tree_util.tree_leaves(grads[part]))) > 0, part


def test_target_view_head_learns_whether_the_target_is_in_view(tiny_recording, head_run):
    """train.target_view_weight: P's third column is a logit of the in-view label,
    trained with a logistic loss on every frame (in view or not) of Enc(I_t), f and the
    open-loop predictions; the position loss is unchanged."""
    model, params, saved, epochs = head_run
    assert saved.model.target_view and params["target_head"]["fc"]["kernel"].shape == (8 * 2 * 2, 3)
    assert epochs[1]["train"]["target_view"] < epochs[0]["train"]["target_view"]

    rec = train.data.load(tiny_recording)
    batch, rel, named, (mu, f1, f2, f3) = _head_window(tiny_recording, model, params, saved)
    v = lambda j: rel[:, j, 2]

    def bce(x, j):
        z = model.target_view_logit(params, x)
        return jnp.mean(v(j) * jax.nn.softplus(-z) + (1 - v(j)) * jax.nn.softplus(z))

    np.testing.assert_allclose(named["target_view"], bce(mu, 0) + bce(f1, 1) + (bce(f2, 2) + bce(f3, 3)) / 2,
                               rtol=1e-4)
    err = lambda x, j: jnp.mean(v(j) * jnp.sum((model.target_position(params, x) - rel[:, j, :2]) ** 2, -1))
    np.testing.assert_allclose(named["target_pos"], err(mu, 0) + err(f1, 1) + (err(f2, 2) + err(f3, 3)) / 2,
                               rtol=1e-4)
    no_view = dataclasses.replace(saved.train, target_view_weight=0.0)
    plain = losses.joint_loss(model, no_view, params, make_key(1), batch, 1.0, rel=rel)[1]
    np.testing.assert_allclose(named["loss"] - plain["loss"], 5 * named["target_view"], rtol=1e-4)
    for bad in ("train.target_view_weight=-1", "train.target_pos_weight=0"):
        with pytest.raises((ValueError, train.TrainingError), match="target_view_weight( must be >= 0|=1 needs the target head)"):
            train.prepare(tiny_cfg(tiny_recording, "train.target_view_weight=1", bad), rec)


def test_target_pos_weight_needs_poses_and_a_plain_variant(tiny_recording):
    rec = train.data.load(tiny_recording)
    cfg = tiny_cfg(tiny_recording, "train.target_pos_weight=1")
    unknown = rec.target_xy.copy()
    unknown[3] = np.nan
    with pytest.raises(train.TrainingError, match="needs every frame's pose and target position"):
        train.prepare(cfg, dataclasses.replace(rec, target_xy=unknown))
    with pytest.raises(train.TrainingError, match="needs every frame's pose"):
        train.prepare(cfg, dataclasses.replace(rec, poses=None))
    for bad in ("model.variant=tsd", "model.variant=e2c"):
        with pytest.raises(train.TrainingError, match="train.target_pos_weight=1 needs a variant other than"):
            train.prepare(tiny_cfg(tiny_recording, "train.target_pos_weight=1", bad), rec)
    with pytest.raises(ValueError, match="target_pos_weight must be >= 0"):
        train.prepare(tiny_cfg(tiny_recording, "train.target_pos_weight=-1"), rec)
    assert not train.prepare(tiny_cfg(tiny_recording), rec).model.target_head


def test_mirror_reflects_half_the_windows_consistently(seg_recording):
    """train.mirror: a reflected window flips every image's columns, negates both turns
    and P's left offset, keeps the goal labels; the rest stay as they were. In the
    reflected images the target still lies on the side P's label says."""
    rec = train.with_target_mask(train.data.load(seg_recording))
    idx = rec.window_pairs(3)
    batch, rel = rec.pairs(idx, k=3), train.target_labels(rec, rec.pair_frame[idx][:, None] + np.arange(4))
    out, out_rel = augment.mirror_batch(make_key(3), batch, rel)
    again, _ = augment.mirror_batch(make_key(3), batch, rel)
    flip = np.asarray(out.action[:, 0] != batch.action[:, 0])
    assert 0 < flip.sum() < len(flip)
    for x, y, z in zip(batch, out, again):
        np.testing.assert_array_equal(y, z)  # the key fixes the flips
    for name in ("image", "next_image", "more_images"):
        x, y = getattr(batch, name), getattr(out, name)
        np.testing.assert_array_equal(y[flip], x[flip][..., ::-1, :])
        np.testing.assert_array_equal(y[~flip], x[~flip])
    for name in ("action", "more_actions"):
        x, y = getattr(batch, name), getattr(out, name)
        np.testing.assert_array_equal(y[flip], x[flip] * [-1, 1, -1])
        np.testing.assert_array_equal(y[~flip], x[~flip])
    for name in ("next_goal", "more_goals"):
        np.testing.assert_array_equal(getattr(out, name), getattr(batch, name))
    np.testing.assert_array_equal(out_rel[flip], rel[flip] * [1, -1, 1])
    np.testing.assert_array_equal(out_rel[~flip], rel[~flip])

    def side_agrees(images, labels):
        """Fraction of in-view frames, their target over 11 degrees aside (nearer the
        centre a close target's shape moves its pixels' centre), whose target pixels
        lie on the side of its label."""
        mask = np.asarray(images[..., 3]) > 0
        cols = np.arange(mask.shape[-1]) - (mask.shape[-1] - 1) / 2
        seen = (labels[:, 2] > 0) & (mask.sum((1, 2)) > 0) & (np.abs(labels[:, 1]) > 0.2 * labels[:, 0])
        centre = (mask * cols).sum((1, 2)) / np.maximum(mask.sum((1, 2)), 1)
        return np.mean(np.sign(centre[seen]) == -np.sign(labels[seen, 1])), seen.sum()

    idx = np.arange(rec.num_pairs)  # one-step pairs: every frame but the last of each episode
    pairs, rel = rec.pairs(idx), train.target_labels(rec, rec.pair_frame[idx][:, None] + np.arange(2))
    out, out_rel = augment.mirror_batch(make_key(4), pairs, rel)
    assert out.more_images is None and 0 < np.sum(out.action[:, 0] != pairs.action[:, 0]) < len(idx)
    for images, labels in ((pairs.image, rel[:, 0]), (out.image, out_rel[:, 0]), (out.next_image, out_rel[:, 1])):
        agree, n = side_agrees(images, np.asarray(labels))
        assert n >= 3 and agree == 1.0


def test_mirror_trains_on_reflected_windows_only_when_asked(tiny_recording, tmp_path):
    runs = {}
    for flag in ("false", "true"):
        run = str(tmp_path / flag)
        train.train(run, tiny_cfg(tiny_recording, "train.epochs=1", f"train.mirror={flag}"), progress=False)
        runs[flag] = json.load(open(os.path.join(run, "metrics.json")))["epochs"][0]["train"]
    assert np.isfinite(runs["true"]["loss"]) and runs["true"]["loss"] != runs["false"]["loss"]


def test_shift_translates_each_window_as_one(seg_recording):
    """train.shift: every image of a window (and its target mask) is the edge-padded
    original cut at one offset, found here by search; actions and labels stay."""
    rec = train.with_target_mask(train.data.load(seg_recording))
    batch = rec.pairs(rec.window_pairs(3), k=3)
    out = augment.shift_batch(make_key(5), batch, 2)
    for x, y in zip(out, augment.shift_batch(make_key(5), batch, 2)):
        np.testing.assert_array_equal(x, y)  # the key fixes the offsets
    for name in ("action", "next_goal", "more_actions", "more_goals"):
        np.testing.assert_array_equal(getattr(out, name), getattr(batch, name))
    images = ("image", "next_image", "more_images")
    offsets = set()
    for b in range(len(batch.action)):
        padded = [np.pad(getattr(batch, n)[b], [(0, 0)] * (getattr(batch, n)[b].ndim - 3) + [(2, 2), (2, 2), (0, 0)],
                         mode="edge") for n in images]
        cut = lambda p, dy, dx: p[..., dy : dy + p.shape[-3] - 4, dx : dx + p.shape[-2] - 4, :]
        found = [(dy, dx) for dy in range(5) for dx in range(5)
                 if all(np.array_equal(cut(p, dy, dx), getattr(out, n)[b]) for p, n in zip(padded, images))]
        assert found, f"window {b} is not one shift of its images"
        offsets.add(found[0])
    assert len(offsets) > 3


def test_shift_trains_on_shifted_windows_and_checks_its_range(tiny_recording, tmp_path):
    rec = train.data.load(tiny_recording)
    for bad in ("train.shift=-1", f"train.shift={rec.image_size[0] // 2}"):
        with pytest.raises((ValueError, train.TrainingError), match="train.shift must be"):
            train.prepare(tiny_cfg(tiny_recording, bad), rec)
    with pytest.raises(train.TrainingError, match="target_pos_weight"):
        train.prepare(tiny_cfg(tiny_recording, "train.shift=2", "train.target_pos_weight=1"), rec)
    losses = {}
    for n in (0, 2):
        run = str(tmp_path / str(n))
        train.train(run, tiny_cfg(tiny_recording, "train.epochs=1", f"train.shift={n}"), progress=False)
        losses[n] = json.load(open(os.path.join(run, "metrics.json")))["epochs"][0]["train"]["loss"]
    assert np.isfinite(losses[2]) and losses[2] != losses[0]


def test_hue_rotation_turns_hues_about_the_grey_axis():
    r = np.asarray(augment.hue_rotation(jnp.array([0.0, 2 * np.pi / 3, 1.1])))
    np.testing.assert_allclose(r[0], np.eye(3), atol=1e-6)
    np.testing.assert_allclose(r[1], np.eye(3)[[2, 0, 1]], atol=1e-6)  # a third of a turn: red -> green -> blue
    for m in r:
        np.testing.assert_allclose(m @ m.T, np.eye(3), atol=1e-6)
        np.testing.assert_allclose(m @ np.ones(3), np.ones(3), atol=1e-6)


def test_recolour_repaints_a_share_of_the_windows_targets_with_one_map_each():
    """train.recolour: in a repainted window the target pixels of every image go
    through one gain x hue rotation; the other pixels, the masks, the actions and the
    labels stay, and so do the windows not drawn."""
    b, k, size = 64, 3, 6
    frames = np.zeros((b, k + 1, size, size, 4), np.uint8)
    frames[..., :3] = (50, 60, 70)  # background, never a target
    for t, colour in enumerate(((160, 100, 100), (100, 160, 100), (100, 100, 160), (100, 100, 100))):
        frames[:, t, 0, 0] = (*colour, 255)  # one target pixel per image, none clipped when repainted
    batch = train.data.Batch(image=frames[:, 0], action=np.ones((b, 3), np.float32), next_image=frames[:, 1],
                             next_goal=np.zeros(b, bool), more_actions=np.ones((b, k - 1, 3), np.float32),
                             more_images=frames[:, 2:], more_goals=np.zeros((b, k - 1), bool))
    out = augment.recolour_batch(make_key(6), batch, 0.5)
    for x, y in zip(out, augment.recolour_batch(make_key(6), batch, 0.5)):
        np.testing.assert_array_equal(x, y)  # the key fixes the paint
    for name in ("action", "next_goal", "more_actions", "more_goals"):
        np.testing.assert_array_equal(getattr(out, name), getattr(batch, name))
    painted = np.concatenate([np.asarray(out.image)[:, None], np.asarray(out.next_image)[:, None],
                              np.asarray(out.more_images)], axis=1).astype(np.float64)
    np.testing.assert_array_equal(painted[..., 3], frames[..., 3])
    np.testing.assert_array_equal(painted[:, :, 1:], frames[:, :, 1:])
    np.testing.assert_array_equal(painted[:, :, 0, 1:], frames[:, :, 0, 1:])
    drawn = (painted[:, :, 0, 0] != frames[:, :, 0, 0]).any(axis=(1, 2))
    assert 16 < drawn.sum() < 48
    np.testing.assert_array_equal(painted[~drawn], frames[~drawn])
    for w in np.flatnonzero(drawn):
        grey = painted[w, 3, 0, 0, :3]
        np.testing.assert_allclose(grey, grey.mean(), atol=1)  # grey stays grey, x the gain
        gain = grey.mean() / 100
        assert 1 - augment.RECOLOUR_GAIN - 0.01 < gain < 1 + augment.RECOLOUR_GAIN + 0.01
        m = (painted[w, :3, 0, 0, :3] - grey).T / 60  # columns: where red, green and blue went
        np.testing.assert_allclose(m.T @ m, gain ** 2 * np.eye(3), atol=0.1)  # one rotation (to uint8 round-off)
        np.testing.assert_allclose(m @ np.ones(3), gain, atol=0.05)  # the grey axis of the same map


def test_recolour_saturation_scales_the_colour_off_the_grey_axis():
    """train.recolour_saturation s: a repainted pixel's offset from its grey level is
    scaled by c ~ U(1 - s, 1 + s) (grey copies near c = 0, vivid ones near 1 + s), its
    grey level only by the gain; grey stays grey; saturation 0 is the plain repainting."""
    b, s = 256, 1.0
    frames = np.zeros((b, 2, 4, 4, 4), np.uint8)
    frames[..., :3] = 100
    frames[:, :, 0, 0] = (130, 100, 100, 255)  # a dull red target pixel
    frames[:, :, 1, 1, 3] = 255  # and a grey one
    batch = train.data.Batch(image=frames[:, 0], action=np.ones((b, 3), np.float32), next_image=frames[:, 1],
                             next_goal=np.zeros(b, bool))
    plain = augment.recolour_batch(make_key(2), batch, 1.0)
    for x, y in zip(plain, augment.recolour_batch(make_key(2), batch, 1.0, 0.0)):
        np.testing.assert_array_equal(x, y)
    out = np.asarray(augment.recolour_batch(make_key(2), batch, 1.0, s).image, np.float64)
    np.testing.assert_allclose(np.ptp(out[:, 1, 1, :3], axis=1), 0, atol=1)
    px = out[:, 0, 0, :3]
    grey = px.mean(axis=1)
    np.testing.assert_allclose(grey / 110, out[:, 1, 1, :3].mean(axis=1) / 100, atol=0.02)  # one gain for both
    c = np.linalg.norm(px - grey[:, None], axis=1) / grey / (np.linalg.norm([20, -10, -10]) / 110)
    assert c.min() > -0.05 and c.max() < 1 + s + 0.05
    assert (c < 0.3).mean() > 0.05 and (c > 1.7).mean() > 0.05
    with pytest.raises(ValueError, match=r"train.recolour_saturation must be in \[0, 1\], got 1.5"):
        train.TrainConfig(recolour=0.5, recolour_saturation=1.5)
    with pytest.raises(ValueError, match="train.recolour_saturation=0.3 changes repainted targets: it needs "
                                         "train.recolour > 0"):
        train.TrainConfig(recolour_saturation=0.3)


def test_recolour_flat_paints_one_shaded_colour_per_window():
    """train.recolour_flat f: a share f of the repainted windows get one colour q per
    window, each target pixel q x its brightness over the target's mean in its image
    (clipped to FLAT_SHADE); the texture's hues are gone, the background stays; f = 0
    is the plain repainting."""
    b = 128
    frames = np.zeros((b, 2, 4, 4, 4), np.uint8)
    frames[..., :3] = (50, 60, 70)
    frames[:, :, 0, 0] = (200, 40, 40, 255)  # a red patch of the target, brightness 93.3
    frames[:, :, 0, 1] = (40, 40, 200, 255)  # a blue one, the same brightness
    frames[:, :, 1, 0] = (10, 10, 10, 255)  # a dark one: its ratio clips to 0.5
    batch = train.data.Batch(image=frames[:, 0], action=np.ones((b, 3), np.float32), next_image=frames[:, 1],
                             next_goal=np.zeros(b, bool))
    plain = augment.recolour_batch(make_key(3), batch, 1.0)
    for x, y in zip(plain, augment.recolour_batch(make_key(3), batch, 1.0, 0.0, 0.0)):
        np.testing.assert_array_equal(x, y)
    half = np.asarray(augment.recolour_batch(make_key(3), batch, 1.0, 0.0, 0.5).image, np.float64)
    flat = np.abs(half[:, 0, 0, :3] - half[:, 0, 1, :3]).max(axis=1) <= 1  # red and blue patches alike
    assert 0.3 < flat.mean() < 0.7
    out = np.asarray(augment.recolour_batch(make_key(3), batch, 1.0, 0.0, 1.0).image, np.float64)
    np.testing.assert_array_equal(out[:, 2:], frames[:, 0, 2:])
    np.testing.assert_array_equal(out[:, 1, 1:], frames[:, 0, 1, 1:])
    np.testing.assert_allclose(out[:, 0, 0, :3], out[:, 0, 1, :3], atol=1)
    mean = (2 * 280 / 3 + 10) / 3
    q = out[:, 0, 0, :3] / min(280 / 3 / mean, augment.FLAT_SHADE[1])
    unclipped = out[:, 0, 0, :3] < 255
    assert unclipped.mean() > 0.5
    np.testing.assert_allclose(out[:, 1, 0, :3][unclipped], np.round(q * augment.FLAT_SHADE[0])[unclipped], atol=1.5)
    assert q.min() > -1 and q.max() < 256 and np.ptp(q[:, 0]) > 150  # colours over the whole range
    np.testing.assert_array_equal(out[..., 3], frames[:, 0, ..., 3])
    with pytest.raises(ValueError, match="train.recolour_flat=0.5 changes repainted targets"):
        train.TrainConfig(recolour_flat=0.5)


def test_recolour_trains_on_repainted_targets_and_needs_the_masks(tiny_recording, seg_recording, tmp_path):
    with pytest.raises(ValueError, match=r"train.recolour must be in \[0, 1\], got 1.5"):
        tiny_cfg(seg_recording, "train.target_weight=5", "train.recolour=1.5")
    with pytest.raises(train.TrainingError, match="train.recolour=0.5 needs the target masks of "
                                                  "train.target_weight > 0; got train.target_weight=0"):
        train.train(str(tmp_path / "a"), tiny_cfg(seg_recording, "train.recolour=0.5"), progress=False)
    losses = {}
    for p in (0, 1):
        run = str(tmp_path / str(p))
        train.train(run, tiny_cfg(seg_recording, "train.epochs=1", "train.target_weight=5", f"train.recolour={p}"),
                    progress=False)
        losses[p] = json.load(open(os.path.join(run, "metrics.json")))["epochs"][0]["train"]["loss"]
    assert np.isfinite(losses[1]) and losses[1] != losses[0]


def test_still_weight_trains_the_transition_to_hold_the_state_under_no_motion(trained, tiny_recording):
    """train.still_weight w adds w ||f(s, 0) - s||^2 on encoded states, which trains f alone."""
    model, params, saved = train.load_run(trained)
    rec = train.data.load(tiny_recording)
    batch = rec.pairs(np.arange(6))
    named = {w: losses.joint_loss(model, dataclasses.replace(saved.train, still_weight=w), params, make_key(1),
                                 batch, 2.0)[1] for w in (0.0, 3.0)}
    assert "still" not in named[0.0] and float(named[3.0]["still"]) > 0
    np.testing.assert_allclose(named[3.0]["loss"] - named[0.0]["loss"], 3.0 * named[3.0]["still"], rtol=1e-4)

    s = model.state(params, batch.image)
    by_hand = np.mean(np.sum((np.asarray(model.step(params, s, jnp.zeros((6, 3)))) - np.asarray(s)) ** 2,
                             axis=(1, 2, 3)))
    still_tc = dataclasses.replace(saved.train, still_weight=3.0)

    def still(p):
        s = model.state(p, batch.image)
        return losses.still_loss(losses.first_steps(model, still_tc, p, s, batch)["still"], s)

    np.testing.assert_allclose(still(params), by_hand, rtol=1e-5)
    grads = jax.jit(jax.grad(still))(params)
    norm = lambda tree: float(sum(jnp.sum(x**2) for x in jax.tree_util.tree_leaves(tree)))
    assert norm(grads["transition"]) > 0 and norm(grads["encoder"]) == 0

    with pytest.raises(ValueError, match="train.still_weight must be >= 0"):
        train.prepare(tiny_cfg(tiny_recording, "train.still_weight=-1"), rec)


def test_compose_weight_trains_two_recorded_steps_taken_as_one(trained, tiny_recording):
    """train.compose_weight w adds w ||f(s_t, a_t o a_t+1) - Enc(I_t+2)||^2 for a model
    that reads the pose change; it needs such a model and the multi-step windows."""
    model, params, saved = train.load_run(trained)
    model = DreamingModel(dataclasses.replace(saved.model, action_input="pose"))  # the same parameter shapes
    rec = train.data.load(tiny_recording)
    batch = rec.pairs(rec.window_pairs(3)[:4], k=3)
    tc = dataclasses.replace(saved.train, rollout_steps=3)
    named = {w: losses.joint_loss(model, dataclasses.replace(tc, compose_weight=w), params, make_key(1), batch,
                                 2.0)[1] for w in (0.0, 4.0)}
    assert "compose" not in named[0.0]
    np.testing.assert_allclose(named[4.0]["loss"] - named[0.0]["loss"], 4.0 * named[4.0]["compose"], rtol=1e-4)

    i_t, a_t, _, _, a_more, i_more, _ = batch
    mu, log_var = model.encode(params, i_t)
    s = mu + jnp.exp(0.5 * log_var) * jax.random.normal(make_key(1), mu.shape)
    two = model.step(params, s, A.compose(a_t, a_more[:, 0]))
    by_hand = np.mean(np.sum((np.asarray(two) - np.asarray(model.state(params, i_more[:, 0]))) ** 2, axis=(1, 2, 3)))
    np.testing.assert_allclose(named[4.0]["compose"], by_hand, rtol=1e-4)
    assert not np.allclose(two, model.step(params, model.step(params, s, a_t), a_more[:, 0]))  # a term to learn

    for bad in ("train.compose_weight=-1", "train.rollout_steps=1", "model.action_input=action"):
        with pytest.raises((ValueError, train.TrainingError),
                           match="compose_weight( must be >= 0|=1 needs (multi-step windows|model.action_input=pose))"):
            train.prepare(tiny_cfg(tiny_recording, "train.compose_weight=1", "train.rollout_steps=2",
                                   "model.action_input=pose", bad), rec)


def test_transition_epochs_train_the_transition_alone_and_extend_a_trained_run(trained, tiny_recording, tmp_path):
    run = str(tmp_path / "extended")
    shutil.copytree(trained, run)
    cfg = tiny_cfg(tiny_recording, "train.epochs=2", "train.transition_epochs=2")
    train.train(run, cfg, resume=True, progress=False)
    epochs = json.load(open(os.path.join(run, "metrics.json")))["epochs"]
    assert [(e["epoch"], e["transition_only"]) for e in epochs] == [(1, False), (2, False), (3, True), (4, True)]
    assert epochs[-1]["train"]["state"] < epochs[1]["train"]["state"]
    assert json.load(open(os.path.join(run, "config.json")))["config"]["train"]["transition_epochs"] == 2
    before, after = final_params(trained), final_params(run)
    for name in before:
        same = all(np.array_equal(np.asarray(x), np.asarray(y)) for x, y in
                   zip(jax.tree_util.tree_leaves(before[name]), jax.tree_util.tree_leaves(after[name])))
        assert same == (name != "transition"), name
    # from scratch, the same config ends where the extension did
    fresh = str(tmp_path / "fresh")
    train.train(fresh, cfg, progress=False)
    for x, y in zip(jax.tree_util.tree_leaves(after), jax.tree_util.tree_leaves(final_params(fresh))):
        assert np.array_equal(np.asarray(x), np.asarray(y))
    with pytest.raises(train.TrainingError, match="only train.transition_epochs may grow"):
        train.train(run, tiny_cfg(tiny_recording, "train.epochs=2", "train.transition_epochs=1"), resume=True,
                    progress=False)
