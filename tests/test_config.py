import pytest

from dreamjax import config as C
from dreamjax.dream.train import DreamConfig


def test_overrides_parse_and_coerce():
    cfg = C.apply_overrides(DreamConfig(), ["model.variant=linear", "train.epochs=3", "train.lr=0.01", "seed=4",
                                            "model.decoder_channels=[64,32,3]", "train.stop_grad_target=false"])
    assert cfg.model.variant == "linear" and cfg.train.epochs == 3 and cfg.train.lr == 0.01 and cfg.seed == 4
    assert cfg.model.decoder_channels == (64, 32, 3) and cfg.train.stop_grad_target is False
    assert isinstance(C.apply_overrides(DreamConfig(), ["train.lr=1"]).train.lr, float)


def test_round_trip_through_dict():
    cfg = C.apply_overrides(DreamConfig(), ["model.grid=4", "train.batch=8"])
    assert C.from_dict(DreamConfig, C.to_dict(cfg)) == cfg


@pytest.mark.parametrize("item, message", [
    ("train.epoch=3", "unknown config field 'train.epoch'"),
    ("train.epochs=abc", "'train.epochs': 'abc' is not a valid int"),
    ("train=3", "is a group"),
    ("seed.x=1", "has no sub-fields"),
    ("model.variant=nope", "model.variant must be one of"),
    ("novalue", "must look like"),
])
def test_bad_overrides_name_the_field(item, message):
    with pytest.raises(ValueError, match=message):
        C.apply_overrides(DreamConfig(), [item])


def test_get_reads_dotted_fields_and_names_unknown_ones():
    from dreamjax.learn.common import LearnConfig

    cfg = C.apply_overrides(LearnConfig(), ["rl.lr=0.003", "turn=0.5"])
    assert C.get(cfg, "rl.lr") == 0.003 and C.get(cfg, "turn") == 0.5
    for bad in ("rl.nope", "nope", "turn.sub"):
        with pytest.raises(ValueError, match=f"unknown config field '{bad}'"):
            C.get(cfg, bad)
