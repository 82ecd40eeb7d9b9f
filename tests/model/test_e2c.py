import jax
import jax.numpy as jnp
import numpy as np

from dreamjax import actions as A
from dreamjax.dream import losses, train
from dreamjax.model.dreaming import DreamingModel, ModelConfig
from dreamjax.rng import make_key


def small_e2c():
    cfg = ModelConfig(variant="e2c", latent_dim=6, image_size=32, encoder_channels=(4, 8, 8), decoder_channels=(8, 4, 3))
    model = DreamingModel(cfg)
    return model, model.init(make_key(0))


def test_locally_linear_step_is_a_z_plus_b_u_plus_o():
    model, params = small_e2c()
    z = jax.random.normal(make_key(1), (2, 6))
    a = jnp.array([[10.0, 5.0, -20.0], [0.0, 20.0, 30.0]])
    nxt, (v, r) = model.step_e2c(params, z, a)
    _, _, b, o = model.transition.apply({"params": params["transition"]}, z, method="parts")
    u = A.to_unit(a)
    for i in range(2):
        mat = np.eye(6) + np.outer(v[i], r[i])
        np.testing.assert_allclose(nxt[i], mat @ z[i] + b[i] @ u[i] + o[i], atol=1e-5)
    np.testing.assert_allclose(model.step(params, z, a), nxt, atol=1e-6)


def test_e2c_transition_kl_matches_the_dense_formula(tiny_recording):
    model, params = small_e2c()
    from dreamjax import data

    rec = data.load(tiny_recording)
    batch = rec.pairs(np.arange(3))
    x_t, x_t1 = (jnp.asarray(b, jnp.float32) / 255.0 for b in (batch.image, batch.next_image))
    mu, log_var = model.encode(params, x_t)
    z = mu + 0.1
    _, m = jax.jit(lambda p: losses.e2c_loss(model, train.TrainConfig(), p, batch, (x_t, x_t1), (mu, log_var, z),
                                            1.0))(params)
    z_hat, (v, r) = model.step_e2c(params, z, batch.action)
    mu1, log_var1 = model.encode(params, x_t1)
    kls = []
    for i in range(3):
        a_mat = np.eye(6) + np.outer(v[i], r[i])
        c = a_mat @ np.diag(np.exp(log_var[i])) @ a_mat.T
        s1 = np.diag(np.exp(log_var1[i]))
        d = np.asarray(mu1[i] - z_hat[i], np.float64)
        kls.append(0.5 * (np.trace(np.linalg.solve(s1, c)) + d @ np.linalg.solve(s1, d) - 6
                          + np.linalg.slogdet(s1)[1] - np.linalg.slogdet(c)[1]))
    np.testing.assert_allclose(float(m["state"]), np.mean(kls), rtol=1e-3, atol=1e-3)


def test_e2c_trains_and_evaluates(tiny_recording, tmp_path):
    from dreamjax import data
    from dreamjax.dream import metrics
    from tests.conftest import tiny_train_cfg

    run = str(tmp_path / "e2c")
    train.train(run, tiny_train_cfg(tiny_recording, "model.variant=e2c", "model.latent_dim=8", "train.epochs=1"),
                progress=False)
    model, params, _ = train.load_run(run)
    m = metrics.evaluate(model, params, data.load(tiny_recording))
    assert np.isfinite(m["D2"]) and m["recon_mse"] is not None
