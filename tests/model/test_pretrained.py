import jax
import jax.numpy as jnp
import numpy as np
import pytest

from dreamjax import config as C
from dreamjax.dream import train
from dreamjax.errors import StageError
from dreamjax.model import pretrained
from dreamjax.model.layers import conv2d_reference


def write_extractor(path, **changes):
    rng = np.random.default_rng(0)
    arrays = {
        "conv_0/kernel": rng.normal(0, 0.2, (4, 4, 3, 8)).astype(np.float32), "conv_0/bias": np.zeros(8, np.float32),
        "conv_0/stride": np.int64(2),
        "conv_1/kernel": rng.normal(0, 0.2, (3, 3, 8, 16)).astype(np.float32), "conv_1/bias": np.full(16, 0.1, np.float32),
        "conv_1/stride": np.int64(2),
        "mean": np.array([0.5, 0.5, 0.5], np.float32), "std": np.array([0.25, 0.25, 0.25], np.float32),
    }
    for k, v in changes.items():
        if v is None:
            arrays.pop(k)
        else:
            arrays[k] = v
    np.savez(path, **arrays)
    return arrays


def test_imagenet_baseline_trains_on_frozen_user_features(tiny_recording, tmp_path):
    path = str(tmp_path / "features.npz")
    arrays = write_extractor(path)
    cfg = C.apply_overrides(train.DreamConfig(data=tiny_recording), [
        "model.variant=imagenet", f"model.features={path}", "train.epochs=1", "train.batch=4",
        "train.val_fraction=0.34"])
    run = str(tmp_path / "run")
    train.train(run, cfg, progress=False)
    model, params, saved = train.load_run(run)
    assert saved.model.state_channels == 16
    np.testing.assert_array_equal(params["encoder"]["conv_1"]["kernel"], arrays["conv_1/kernel"])  # frozen
    images = np.random.default_rng(1).integers(0, 256, (2, 32, 32, 3), dtype=np.uint8)
    x = (images / 255.0 - 0.5) / 0.25
    for i in range(2):
        x = jax.nn.relu(conv2d_reference(jnp.asarray(x, jnp.float32), jnp.asarray(arrays[f"conv_{i}/kernel"]), 2)
                        + arrays[f"conv_{i}/bias"])
    want = jax.image.resize(x, (2, 2, 2, 16), "linear", antialias=True)
    np.testing.assert_allclose(model.state(params, images), want, atol=1e-4)


@pytest.mark.parametrize("change, message", [
    ({"conv_0/bias": None}, "conv_0/bias missing"),
    ({"conv_1/kernel": np.zeros((3, 3, 5, 16), np.float32)}, r"conv_1/kernel has shape \(3, 3, 5, 16\), expected"),
    ({"conv_0/kernel": np.full((4, 4, 3, 8), np.nan, np.float32)}, "NaN"),
    ({"conv_0/kernel": None, "conv_0/bias": None}, "no conv_0/kernel"),
    ({"std": np.zeros(3, np.float32)}, "std > 0"),
])
def test_bad_feature_files_name_the_array(tmp_path, change, message):
    path = str(tmp_path / "f.npz")
    write_extractor(path, **change)
    with pytest.raises(StageError, match=message):
        pretrained.load_features(path)


def test_missing_or_corrupt_feature_file(tmp_path):
    with pytest.raises(StageError, match="needs model.features"):
        pretrained.load_features("")
    with pytest.raises(StageError, match="not found"):
        pretrained.load_features(str(tmp_path / "none.npz"))
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not a zip")
    with pytest.raises(StageError, match="not a readable npz"):
        pretrained.load_features(str(bad))
