import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from dreamjax.rng import make_key
from dreamjax.model.dreaming import DreamingModel, ModelConfig, decoder_plan, encoder_plan
from dreamjax.runs import tree_shapes

SMALL_F = (32, 32, 16)  # F's widths in the small test models (quick to compile)

# Appendix A, by hand: (kernel shape, bias size) per layer.
APPENDIX_A = {
    "encoder/conv_0": ((4, 4, 3, 32), 32),
    "encoder/conv_1": ((4, 4, 32, 64), 64),
    "encoder/conv_2": ((4, 4, 64, 128), 128),
    "encoder/conv_3": ((4, 4, 128, 256), 256),
    "encoder/mu": ((1, 1, 256, 256), 256),
    "encoder/log_var": ((1, 1, 256, 256), 256),
    "decoder/conv_0": ((3, 3, 256, 256), 256),
    "decoder/deconv_0": ((4, 4, 256, 256), 256),
    "decoder/deconv_1": ((4, 4, 256, 128), 128),
    "decoder/deconv_2": ((4, 4, 128, 64), 64),
    "decoder/deconv_3": ((4, 4, 64, 32), 32),
    "decoder/deconv_4": ((4, 4, 32, 3), 3),
    "transition/action_fc_0": ((3, 64), 64),
    "transition/action_fc_1": ((64, 128), 128),
    "transition/action_conv_0": ((3, 3, 32, 32), 32),
    "transition/action_conv_1": ((1, 1, 32, 64), 64),
    "transition/conv_0": ((3, 3, 256 + 64, 512), 512),
    "transition/conv_1": ((1, 1, 512, 512), 512),
    "transition/conv_2": ((3, 3, 512, 256), 256),
    "transition/conv_3": ((1, 1, 256, 256), 256),
    "reward/conv_0": ((2, 2, 256, 32), 32),
    "reward/conv_1": ((1, 1, 32, 1), 1),
}


def forward(model, params, images, actions):
    """Enc's mean, Dec(mu), f(mu, a) and H(mu) in one compiled call (op-by-op dispatch
    of these models is many times slower to run and to compile)."""
    def f(p, x, a):
        mu, _ = model.encode(p, x)
        return mu, model.decode(p, mu), model.step(p, mu, a), model.goal_prob(p, mu)

    return jax.jit(f)(params, images, actions)


@pytest.fixture(scope="module")
def conv():
    m = DreamingModel(ModelConfig())
    return m, m.init(make_key(0))


def test_every_layer_shape_and_the_parameter_count(conv):
    _, params = conv
    shapes = tree_shapes(params)
    expected = {}
    for name, (k, b) in APPENDIX_A.items():
        expected[name + "/kernel"], expected[name + "/bias"] = k, (b,)
    assert shapes == expected
    assert sum(int(np.prod(s)) for s in shapes.values()) == 6_186_724


def test_encoder_sizes_and_state_shapes(conv):
    model, params = conv
    assert encoder_plan(ModelConfig()) == [(4, 2, 32), (4, 2, 64), (4, 2, 128), (4, 2, 256)]  # 64-31-14-6-2
    images = jnp.zeros((3, 64, 64, 3), jnp.uint8)
    mu, log_var = jax.jit(model.encode)(params, images)
    assert mu.shape == log_var.shape == (3, 2, 2, 256)
    assert jax.jit(model.decode)(params, mu).shape == (3, 64, 64, 3)
    s1 = jax.jit(model.step)(params, mu, jnp.zeros((3, 3)))
    assert s1.shape == (3, 2, 2, 256)
    p = jax.jit(model.goal_prob)(params, mu)
    assert p.shape == (3,) and bool(((p > 0) & (p < 1)).all())


@pytest.mark.parametrize("size, grid, enc_layers, dec_layers", [
    (32, 2, 3, 4), (64, 2, 4, 5), (128, 2, 5, 6), (256, 2, 6, 7),  # Table IX
    (64, 1, 5, 6), (64, 4, 4, 4), (64, 8, 3, 3),  # Table X
])
def test_layer_plans_for_input_and_representation_sizes(size, grid, enc_layers, dec_layers):
    cfg = ModelConfig(image_size=size, grid=grid)
    assert len(encoder_plan(cfg)) == enc_layers and len(decoder_plan(cfg)) == dec_layers


@pytest.mark.parametrize("size, grid", [(32, 2), (128, 2), (64, 1), (64, 4)])
def test_models_of_other_sizes_run(size, grid):
    cfg = ModelConfig(image_size=size, grid=grid, state_channels=8, encoder_channels=(4, 8, 8, 8),
                      decoder_channels=(8, 4, 3), transition_channels=SMALL_F)
    model = DreamingModel(cfg)
    params = model.init(make_key(0))
    mu, image, nxt, h = forward(model, params, jnp.zeros((1, size, size, 3), jnp.uint8), jnp.zeros((1, 3)))
    assert mu.shape == nxt.shape == (1, grid, grid, 8)
    assert image.shape == (1, size, size, 3)
    assert h.shape == (1,)


def test_linear_variant_has_a_vector_state():
    cfg = ModelConfig(variant="linear", latent_dim=32, encoder_channels=(4, 8, 8, 16), decoder_channels=(8, 4, 3))
    model = DreamingModel(cfg)
    params = model.init(make_key(0))
    mu, image, nxt, _ = forward(model, params, jnp.zeros((2, 64, 64, 3), jnp.uint8), jnp.zeros((2, 3)))
    assert mu.shape == nxt.shape == (2, 32)
    assert image.shape == (2, 64, 64, 3)
    assert tree_shapes(params)["encoder/mu/kernel"] == (2 * 2 * 16, 32)


def test_tsd_has_one_decoder_per_target():
    cfg = ModelConfig(variant="tsd", num_targets=3, state_channels=8, image_size=32, decoder_channels=(8, 8, 4, 3),
                      transition_channels=SMALL_F)
    model = DreamingModel(cfg)
    params = model.init(make_key(0))
    assert tree_shapes(params)["decoder/deconv_3/kernel"] == (3, 4, 4, 4, 3)
    s = jax.random.normal(make_key(1), (2, 2, 2, 8))
    groups = jax.random.normal(make_key(2), (2, 3, 2, 2, 8))  # group 0 -> decoder 2, group 1 -> decoder 0
    every, one, out, by_hand = jax.jit(lambda p: (
        model.decode_all_targets(p, s), model.decode(p, s, 2), model.decode_grouped(p, groups, jnp.array([2, 0])),
        (model.decode(p, groups[0], 2), model.decode(p, groups[1], 0))))(params)
    assert every.shape == (3, 2, 32, 32, 3)
    np.testing.assert_allclose(one, every[2], atol=1e-6)
    assert not np.allclose(every[0], every[1])  # the decoders differ
    with pytest.raises(ValueError, match="needs a target"):
        model.decode(params, s)
    np.testing.assert_allclose(out[0], by_hand[0], atol=1e-6)
    np.testing.assert_allclose(out[1], by_hand[1], atol=1e-6)


@pytest.mark.parametrize("rep, fc_shape", [("linear", (128, 32)), ("spatial", None), ("conv", None)])
def test_action_representation_ablation(rep, fc_shape):
    model = DreamingModel(ModelConfig(action_rep=rep, state_channels=8))
    shapes = tree_shapes(model.init(make_key(0)))
    assert ("transition/action_conv_0/kernel" in shapes) == (rep == "conv")
    assert shapes.get("transition/action_fc_2/kernel") == fc_shape
    in_ch = shapes["transition/conv_0/kernel"][2]
    assert in_ch == 8 + {"linear": 32, "spatial": 32, "conv": 64}[rep]


def test_fast_and_lax_forms_give_the_same_model_outputs():
    small = dict(state_channels=16, encoder_channels=(8, 32, 32), decoder_channels=(16, 8, 8, 3), image_size=32,
                 transition_channels=SMALL_F)
    fast, slow = DreamingModel(ModelConfig(**small)), DreamingModel(ModelConfig(fast=False, **small))
    params = fast.init(make_key(3))
    img = jax.random.randint(make_key(4), (2, 32, 32, 3), 0, 256).astype(jnp.uint8)
    a = jnp.array([[10.0, 5.0, -20.0], [-30.0, 20.0, 30.0]])
    (mu_f, *out_f), (mu_s, *out_s) = forward(fast, params, img, a), forward(slow, params, img, a)
    np.testing.assert_allclose(mu_f, mu_s, atol=1e-4, rtol=1e-4)
    for f, s in zip(out_f, out_s):  # Dec, f and H, each of (nearly) the same state
        np.testing.assert_allclose(f, s, atol=1e-4, rtol=1e-4)


def test_bad_config_values_are_rejected():
    with pytest.raises(ValueError, match="model.variant"):
        ModelConfig(variant="nope")
    with pytest.raises(ValueError, match="not grid 2 times a power of two"):
        ModelConfig(image_size=48)
    with pytest.raises(ValueError, match="model.action_rep"):
        ModelConfig(action_rep="x")
    with pytest.raises(ValueError, match="model.transition_channels"):
        ModelConfig(transition_channels=(512, 0, 256))


def test_an_ensemble_steps_with_the_members_mean_and_a_unanimous_goal():
    cfg = ModelConfig(image_size=32, state_channels=8, encoder_channels=(4, 8, 8), decoder_channels=(8, 8, 4, 3),
                      transition_channels=SMALL_F, ensemble=3)
    m = DreamingModel(cfg)
    p = m.init(make_key(0))
    assert p["transition"]["conv_0"]["kernel"].shape == (3, 3, 3, 8 + 64, 32)
    assert p["transition"]["conv_3"]["kernel"].shape == (3, 1, 1, 16, 8)
    s = jax.random.normal(make_key(1), (5, 2, 2, 8))
    a = jnp.tile(jnp.array([[10.0, 5.0, -3.0]]), (5, 1))
    single = DreamingModel(dataclasses.replace(cfg, ensemble=1))
    member = lambda k: {**p, "transition": jax.tree_util.tree_map(lambda x: x[k], p["transition"])}
    each = [jax.jit(single.step)(member(k), s, a) for k in range(3)]
    np.testing.assert_allclose(jax.jit(m.step)(p, s, a), sum(each) / 3, rtol=1e-5, atol=1e-5)
    nxt, g, spread = jax.jit(m.dream_step)(p, s, a)
    np.testing.assert_allclose(nxt, sum(each) / 3, rtol=1e-5, atol=1e-5)
    want = np.min([jax.jit(single.goal_prob)(p, e) for e in each], axis=0)
    np.testing.assert_allclose(g, want, rtol=1e-5)
    dev = np.stack([np.asarray(e) - np.asarray(nxt) for e in each])  # (3, 5, 2, 2, 8)
    np.testing.assert_allclose(spread, np.sqrt((dev**2).sum(axis=(2, 3, 4)).mean(axis=0)), rtol=1e-4)
    assert (np.asarray(spread) > 0).all()
    np.testing.assert_array_equal(jax.jit(single.dream_step)(member(0), s, a)[2], np.zeros(5))
    assert not np.allclose(each[0], each[1])
    with pytest.raises(ValueError, match="model.ensemble"):
        ModelConfig(ensemble=0)
    with pytest.raises(ValueError, match="model.ensemble"):
        ModelConfig(variant="e2c", ensemble=2)


@pytest.mark.parametrize("variant", ["conv", "linear"])
def test_a_residual_transition_adds_F_to_the_state(variant):
    cfg = ModelConfig(variant=variant, image_size=32, state_channels=8, latent_dim=16, encoder_channels=(4, 8, 8),
                      decoder_channels=(8, 8, 4, 3), transition_channels=SMALL_F)
    plain, res = DreamingModel(cfg), DreamingModel(dataclasses.replace(cfg, transition_residual=True))
    p = plain.init(make_key(0))
    assert tree_shapes(res.init(make_key(0))) == tree_shapes(p)  # the same parameters
    s = jax.random.normal(make_key(1), (4, *cfg.state_shape()))
    a = jnp.array([[10.0, 5.0, -3.0], [0.0, 20.0, 0.0], [-30.0, 0.0, 30.0], [3.0, 12.0, 1.0]])
    np.testing.assert_allclose(jax.jit(res.step)(p, s, a), s + jax.jit(plain.step)(p, s, a), rtol=1e-5, atol=1e-5)
    with pytest.raises(ValueError, match="transition_residual does not apply to e2c"):
        ModelConfig(variant="e2c", transition_residual=True)


@pytest.mark.parametrize("variant", ["conv", "e2c"])
def test_a_pose_input_transition_sees_only_the_pose_change(variant):
    cfg = ModelConfig(variant=variant, image_size=32, state_channels=8, latent_dim=16, encoder_channels=(4, 8, 8),
                      decoder_channels=(8, 8, 4, 3), transition_channels=SMALL_F)
    raw, pose = DreamingModel(cfg), DreamingModel(dataclasses.replace(cfg, action_input="pose"))
    p = raw.init(make_key(0))
    assert tree_shapes(pose.init(make_key(0))) == tree_shapes(p)
    s = jax.random.normal(make_key(1), (1, *cfg.state_shape())).repeat(3, axis=0)
    still = jnp.array([[0.0, 0.0, 0.0], [30.0, 0.0, -30.0], [-12.0, 0.0, 12.0]])  # three ways of not moving
    np.testing.assert_allclose(jax.jit(pose.step)(p, s, still)[1:], jax.jit(pose.step)(p, s, still)[:1].repeat(2, 0),
                               rtol=1e-5, atol=1e-5)
    assert not np.allclose(jax.jit(raw.step)(p, s, still)[1], jax.jit(raw.step)(p, s, still)[0], atol=1e-3)
    with pytest.raises(ValueError, match="model.action_input"):
        ModelConfig(action_input="velocity")


def test_anti_alias_keeps_the_parameters_and_smooths_a_one_pixel_shift():
    small = dict(state_channels=16, encoder_channels=(8, 16, 16, 32), decoder_channels=(16, 8, 8, 8, 3),
                 transition_channels=SMALL_F)
    plain, blurred = DreamingModel(ModelConfig(**small)), DreamingModel(ModelConfig(anti_alias=True, **small))
    params = plain.init(make_key(5))
    assert tree_shapes(blurred.init(make_key(5))) == tree_shapes(params)
    # a fine random texture and the same texture one pixel to the right
    img = jax.random.randint(make_key(6), (4, 64, 65, 3), 0, 256).astype(jnp.uint8)
    a, b = img[:, :, :64], img[:, :, 1:]

    def change(model):
        mu = jax.jit(lambda x: model.encode(params, x)[0])(jnp.concatenate([a, b]))
        return float(jnp.abs(mu[:4] - mu[4:]).mean() / jnp.abs(mu).mean())

    assert change(blurred) < 0.7 * change(plain)
