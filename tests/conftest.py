import importlib
import os
import subprocess
import sys

# submitit's import runs logging.config.dictConfig, which closes every logging handler
# made before it; absl's (made when JAX or orbax import absl) then closes the stream it
# holds, which inside a test that swapped sys.stderr (capsys) is pytest's own capture
# file, and pytest fails reading it. Imported here, before absl makes its handler.
importlib.import_module("submitit")


def _known_xla_flags(*flags: str) -> list[str]:
    """Those of ``flags`` this jaxlib knows: XLA aborts the process on an unknown flag,
    and flags come and go between releases, so each is tried in a short subprocess
    (all at once first; one by one only if that fails)."""
    def known(fs):
        env = {**os.environ, "XLA_FLAGS": " ".join([os.environ.get("XLA_FLAGS", ""), *fs])}
        return subprocess.run([sys.executable, "-c", "import jax; jax.devices()"], env=env,
                              capture_output=True).returncode == 0
    return list(flags) if known(flags) else [f for f in flags if known([f])]


# The suite's models are tiny, so XLA's compile time, not run time, dominates it:
# skip the CPU backend's LLVM optimisations and its fusion emitters (the two together
# compile a tiny model's training step about 3x faster than the first alone; the
# numbers tests compare are all computed under the same flags). Set before JAX starts
# its backend, and inherited by the test workers and the `python -m dreamjax`
# processes the tests start (so only the first process to load this file probes).
FAST_COMPILE = ("--xla_backend_optimization_level=0", "--xla_cpu_use_fusion_emitters=false")
if os.environ.get("DREAMJAX_TEST_XLA_FLAGS") is None:
    os.environ["DREAMJAX_TEST_XLA_FLAGS"] = " ".join(_known_xla_flags(*FAST_COMPILE))
    os.environ["XLA_FLAGS"] = " ".join([os.environ.get("XLA_FLAGS", ""),
                                        os.environ["DREAMJAX_TEST_XLA_FLAGS"]]).strip()

import jax  # noqa: E402
import pytest

from dreamjax.world import collect

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SAMPLE = os.path.join(REPO, "data", "sample_robot")
TINY = collect.CollectConfig(episodes=3, steps=6, seed=7, image_size=32, targets=("duck", "mug"))


def pytest_configure(config):
    # Reuse compiled programs across the many small trainings of the suite, in this
    # process and in the `python -m dreamjax` processes the tests start (JAX reads
    # these flags from the environment).
    settings = {"jax_compilation_cache_dir": os.path.join(config.rootpath, ".pytest_cache", "jax"),
                "jax_persistent_cache_min_compile_time_secs": 0.5, "jax_persistent_cache_min_entry_size_bytes": 0}
    for name, value in settings.items():
        jax.config.update(name, value)
        os.environ[name.upper()] = str(value)


@pytest.fixture(scope="session")
def tiny_recording(tmp_path_factory):
    """A 3-episode, 6-step, 32x32 recording from the office (read-only for tests)."""
    root = str(tmp_path_factory.mktemp("rec") / "office")
    collect.collect(root, TINY, workers=1, progress=False)
    return root


@pytest.fixture(scope="session")
def seg_recording(tmp_path_factory):
    """The tiny recording's settings with segmentation masks and the obstacle."""
    root = str(tmp_path_factory.mktemp("seg") / "office")
    cfg = collect.CollectConfig(**{**TINY.__dict__, "segmentation": True, "obstacle": True})
    collect.collect(root, cfg, workers=1, progress=False)
    return root


@pytest.fixture()
def interrupt_after_first_checkpoint(monkeypatch):
    """``arm()`` makes runs stop (KeyboardInterrupt) right after their first checkpoint
    and returns ``disarm()``, which lets runs go on normally again."""
    from dreamjax import runs

    real_prune = runs.prune_checkpoints

    def interrupt(*args, **kw):
        real_prune(*args, **kw)
        raise KeyboardInterrupt

    def arm():
        monkeypatch.setattr(runs, "prune_checkpoints", interrupt)
        return lambda: monkeypatch.setattr(runs, "prune_checkpoints", real_prune)

    return arm


@pytest.fixture(scope="session")
def eval_recording(tmp_path_factory):
    """Starts anywhere in the room (as in the offline evaluation recordings), 32x32."""
    root = str(tmp_path_factory.mktemp("rec") / "office_eval")
    cfg = collect.CollectConfig(episodes=6, steps=3, seed=3, image_size=32, targets=("duck", "mug"), near_fraction=0.0)
    collect.collect(root, cfg, workers=1, progress=False)
    return root


def shift_goal_logit(mparams, shift: float):
    """``mparams`` with the goal detector H's last bias moved by ``shift``: +1e4 fires it
    everywhere, -1e4 nowhere."""
    last = sorted(mparams["reward"])[-1]
    layer = mparams["reward"][last]
    return {**mparams, "reward": {**mparams["reward"], last: {**layer, "bias": layer["bias"] + shift}}}


def shift_view_logit(mparams, shift: float):
    """``mparams`` with the target head P's in-view bias moved by ``shift``: +1e4 says
    "in view" everywhere, -1e4 nowhere."""
    head = mparams["target_head"]["fc"]
    return {**mparams, "target_head": {"fc": {**head, "bias": head["bias"].at[2].add(shift)}}}


def fire_in_view(mparams):
    """``mparams`` whose H fires and whose target head P says "in view" on every state."""
    return shift_view_logit(shift_goal_logit(mparams, 1e4), 1e4)


TINY_MODEL = ["model.state_channels=8", "model.encoder_channels=[4,8,8]", "model.decoder_channels=[8,8,4,3]",
              "model.transition_channels=[32,32,16]", "train.batch=4", "train.val_fraction=0.34"]


def tiny_train_cfg(data, *extra):
    from dreamjax import config as C
    from dreamjax.dream import train

    return C.apply_overrides(train.DreamConfig(data=data), TINY_MODEL + list(extra))


@pytest.fixture(scope="session")
def tiny_run(tiny_recording, tmp_path_factory):
    """Two epochs of a tiny dreaming model on the tiny recording (read-only for tests)."""
    from dreamjax.dream import train

    run = str(tmp_path_factory.mktemp("runs") / "conv")
    train.train(run, tiny_train_cfg(tiny_recording, "train.epochs=2"), progress=False)
    return run


@pytest.fixture(scope="session")
def tiny_head_run(tiny_recording, tmp_path_factory):
    """The tiny model with the target head P and its in-view output, two epochs
    (read-only for tests)."""
    from dreamjax.dream import train

    run = str(tmp_path_factory.mktemp("runs") / "tv")
    cfg = tiny_train_cfg(tiny_recording, "train.epochs=2", "train.rollout_steps=3", "train.target_pos_weight=10",
                         "train.target_view_weight=5")
    train.train(run, cfg, progress=False)
    return run


def scalar_events(folder: str) -> list:
    """``(tag, step, value)`` of every scalar in the TensorBoard event files of ``folder``
    (TFRecord frames: length, its CRC, an Event protobuf, its CRC), purged steps left out
    as TensorBoard leaves them out."""
    from tensorboardX.proto import event_pb2

    out = []
    for name in sorted(os.listdir(folder)):
        raw = open(os.path.join(folder, name), "rb").read()
        at = 0
        while at < len(raw):
            n = int.from_bytes(raw[at:at + 8], "little")
            event = event_pb2.Event.FromString(raw[at + 12:at + 12 + n])
            at += 12 + n + 4
            if event.HasField("session_log") and event.session_log.status == event.session_log.START:
                out = [e for e in out if e[1] < event.step]  # a resumed run's purge_step
            out += [(v.tag, event.step, v.simple_value) for v in event.summary.value]
    return out
