import numpy as np
import pytest

from dreamjax import data
from dreamjax.dream import metrics, train
from dreamjax.model.dreaming import occupancy_images
from tests.conftest import tiny_train_cfg


def test_segmentation_is_recorded_and_validated(seg_recording, tmp_path):
    rec = data.load(seg_recording)
    assert rec.segmentation.shape == rec.images.shape[:3] and rec.segmentation.dtype == np.uint8
    assert rec.manifest["segmentation_classes"] == ["room", "furniture", "target", "obstacle"]
    counts = np.bincount(rec.segmentation.ravel(), minlength=4)
    assert counts[0] > 0 and counts[2] > 0  # room and target are seen
    import shutil

    bad = str(tmp_path / "bad")
    shutil.copytree(seg_recording, bad)
    path = data.episode_path(bad, 0)
    ep = dict(np.load(path))
    ep["segmentation"] = np.full_like(ep["segmentation"], 9)
    data.write_episode(path, ep)
    with pytest.raises(data.RecordingError, match="'segmentation' has class 9, but the manifest names 4"):
        data.load(bad)


def test_occupancy_images_by_hand():
    classes = np.array([[[0, 1], [2, 3]]], np.uint8)
    occ = occupancy_images(classes)
    assert occ.shape == (1, 2, 2, 3)
    assert occ[0, 0, 1].tolist() == [255, 0, 0] and occ[0, 1, 0].tolist() == [0, 255, 0]
    assert occ[0, 1, 1].tolist() == [0, 0, 255] and occ[0, 0, 0].tolist() == [0, 0, 0]


def test_occupancy_baseline_trains_on_masks(seg_recording, tiny_recording, tmp_path):
    run = str(tmp_path / "occ")
    train.train(run, tiny_train_cfg(seg_recording, "model.variant=occupancy", "train.epochs=1"), progress=False)
    model, params, cfg = train.load_run(run)
    assert params["encoder"] == {} and cfg.model.state_channels == 3
    rec = train.model_inputs(data.load(seg_recording), cfg.model)
    s = np.asarray(model.state(params, rec.images[:4]))
    assert s.shape == (4, 2, 2, 3) and 0.0 <= s.min() and s.max() <= 1.0
    # A cell's value is the fraction of its pixels of that class (antialiased resize).
    frac = (rec.segmentation[:4] == 2).mean(axis=(1, 2))
    np.testing.assert_allclose(s[..., 1].mean(axis=(1, 2)), frac, atol=0.05)
    assert np.isfinite(metrics.evaluate(model, params, rec)["D2"])
    with pytest.raises(train.TrainingError, match="needs segmentation masks"):
        train.train(str(tmp_path / "x"), tiny_train_cfg(tiny_recording, "model.variant=occupancy"), progress=False)
