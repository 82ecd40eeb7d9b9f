import dataclasses

import pytest

from dreamjax import config as C
from dreamjax import recipes
from dreamjax.__main__ import main
from dreamjax.dream.train import DreamConfig
from dreamjax.learn.common import LearnConfig
from dreamjax.world.collect import CollectConfig

# The command lines the recipes replace, as they were given in full before recipes existed
# (reach since changed from 0.9 to 0.6, docs/learning.md).
APPROACH_COLLECT = "--episodes 250 --steps 20 --near-fraction 0.2 --far-fraction 0.5 --straight-fraction 0.4 --segmentation"
APPROACH_MODEL = ("train.goal_pos_weight=1 train.kl_weight=0.01 train.target_weight=10 train.rollout_steps=8 "
                  "train.clip_norm=1000 train.batch=16 train.epochs=16 train.lr_decay_every=12 "
                  "train.target_pos_weight=3000 model.transition_residual=true train.goal_shapes_dream=true "
                  "train.goal_weight=100 train.target_view_weight=100 model.action_input=pose train.still_weight=50 "
                  "train.compose_weight=0.5 train.transition_epochs=8").split()
APPROACH_LEARN = ("reach=0.6 rl.lr=0.001 rl.iterations=400 init_action=[0,19,0] init_std=0.1 rl.lam=1 "
                  "rl.bootstrap=false cmaes.trajectories=32").split()


def test_paper_recipe_is_the_defaults():
    assert recipes.model_config("paper", "d") == DreamConfig(data="d", recipe="paper")
    assert recipes.learn_config("paper", model="m") == LearnConfig(model="m", recipe="paper")
    assert recipes.collect_config("paper") == CollectConfig()
    assert recipes.PAPER.fields() == {}


def test_approach_recipe_is_the_command_line_it_replaces():
    by_hand = C.apply_overrides(DreamConfig(data="d"), APPROACH_MODEL + ["train.recolour=0.5"])
    assert recipes.model_config("approach", "d") == dataclasses.replace(by_hand, recipe="approach")
    given = dict(model="m", algo="actor-critic", task="approach", starts="real")
    by_hand = C.apply_overrides(LearnConfig(**given), APPROACH_LEARN + ["turn=0.5", "stop=0.5"])
    assert recipes.learn_config("approach", model="m") == dataclasses.replace(by_hand, recipe="approach")
    flags = APPROACH_COLLECT.split()
    fields = {flags[i][2:].replace("-", "_"): flags[i + 1] for i in range(0, len(flags) - 1, 2)}
    by_hand = CollectConfig(episodes=250, steps=20, near_fraction=0.2, far_fraction=0.5, straight_fraction=0.4,
                            segmentation=True)
    assert set(fields) < {f.name for f in dataclasses.fields(CollectConfig)}
    assert recipes.collect_config("approach") == by_hand


def approach_model_without_recolour():
    """The approach model as quick and obstacle were measured with (before recolouring)."""
    return C.apply_overrides(recipes.model_config("approach", "d"), ["train.recolour=0"])


def test_quick_recipe_is_approach_at_half_width_and_fewer_joint_epochs():
    quick = recipes.model_config("quick", "d")
    half = C.apply_overrides(approach_model_without_recolour(), [
        "model.encoder_channels=[16,32,64,128]", "model.decoder_channels=[128,64,32,16,3]",
        "model.state_channels=128", "model.transition_channels=[256,256,128]", "train.epochs=12",
        "train.lr_decay_every=9"])
    assert quick == dataclasses.replace(half, recipe="quick")
    assert recipes.collect_config("quick") == recipes.collect_config("approach")
    assert recipes.learn_config("quick") == dataclasses.replace(recipes.learn_config("approach"), recipe="quick",
                                                                turn=0.0, stop=0.0)


def test_avoid_recipe_is_the_approach_pipeline_learning_to_avoid_wide_with_a_margin_and_a_turn_cost():
    assert recipes.model_config("avoid", "d") == dataclasses.replace(recipes.model_config("approach", "d"),
                                                                     recipe="avoid")
    assert recipes.collect_config("avoid") == recipes.collect_config("approach")
    given = dict(model="m", algo="actor-critic", task="avoid", starts="real")
    fields = [f for f in APPROACH_LEARN if not f.startswith(("reach=", "init_std="))] + ["init_std=0.5", "margin=1.2",
                                                                                           "turn=0.5"]
    by_hand = C.apply_overrides(LearnConfig(**given), fields)
    assert recipes.learn_config("avoid", model="m") == dataclasses.replace(by_hand, recipe="avoid")


def test_obstacle_recipe_is_the_approach_pipeline_recorded_with_the_pipe_exploring_wider():
    assert recipes.collect_config("obstacle") == dataclasses.replace(recipes.collect_config("approach"), obstacle=True)
    assert recipes.model_config("obstacle", "d") == dataclasses.replace(approach_model_without_recolour(),
                                                                         recipe="obstacle")
    assert recipes.learn_config("obstacle") == dataclasses.replace(recipes.learn_config("approach"), recipe="obstacle",
                                                                   init_std=0.5, turn=0.0, stop=0.0)


def test_overrides_and_given_fields_apply_on_top_and_the_default_is_approach():
    cfg = recipes.model_config(None, "d", ["train.epochs=3", "seed=5"])
    assert cfg.recipe == "approach" and cfg.train.epochs == 3 and cfg.seed == 5 and cfg.train.rollout_steps == 8
    cfg = recipes.learn_config("approach", ["rl.lr=0.01"], algo="cmaes", model="m")
    assert cfg.algo == "cmaes" and cfg.rl.lr == 0.01 and cfg.reach == 0.6
    assert recipes.collect_config("approach", episodes=3).episodes == 3


@pytest.mark.parametrize("call, message", [
    (lambda: recipes.get("fast"), "unknown recipe 'fast'; known recipes: paper, approach, quick, avoid, obstacle"),
    (lambda: recipes.model_config("paper", "d", ["recipe=approach"]), "chosen with --recipe"),
    (lambda: recipes.model_config("paper", "d", ["train.epoch=1"]), "unknown config field 'train.epoch'"),
])
def test_bad_recipe_requests_name_what_is_wrong(call, message):
    with pytest.raises(ValueError, match=message):
        call()


def test_recipes_are_frozen():
    with pytest.raises(TypeError):
        recipes.APPROACH.model["train.epochs"] = 1
    with pytest.raises(dataclasses.FrozenInstanceError):
        recipes.APPROACH.name = "x"


def test_recipes_command_lists_each_with_its_differing_fields(capsys):
    assert main(["recipes"]) == 0
    out = capsys.readouterr().out
    lines = out.splitlines()
    heads = [l for l in lines if not l.startswith(" ")]
    assert [h.split(":")[0] for h in heads] == ["paper", "approach (default)", "quick", "avoid", "obstacle"]
    assert "no field differs" in out and "train.rollout_steps=8" in out and "model.state_channels=128" in out
    assert "init_action=[0,19,0]" in out and "segmentation=true" in out


def test_stages_refuse_an_unknown_recipe(tmp_path, capsys):
    with pytest.raises(SystemExit):
        main(["train-model", "--data", "d", "--out", str(tmp_path / "r"), "--recipe", "fast"])
    assert "invalid choice: 'fast'" in capsys.readouterr().err
