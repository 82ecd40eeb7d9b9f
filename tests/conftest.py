import os

import pytest

from dreamjax.world import collect

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SAMPLE = os.path.join(REPO, "data", "sample_robot")
TINY = collect.CollectConfig(episodes=3, steps=6, seed=7, image_size=32, targets=("duck", "mug"))


@pytest.fixture(scope="session")
def tiny_recording(tmp_path_factory):
    """A 3-episode, 6-step, 32x32 recording from the office (read-only for tests)."""
    root = str(tmp_path_factory.mktemp("rec") / "office")
    collect.collect(root, TINY, workers=1, progress=False)
    return root
