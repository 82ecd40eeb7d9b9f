"""Recipes: named, frozen settings for every stage (collect, train-model, learn, evaluate).

A recipe names the fields in which it differs from the paper's settings (the config
dataclasses' defaults, Appendix A/B); ``--set field=value`` applies on top, and the
run folder's ``config.json`` records the recipe's name in ``recipe`` beside every
resolved field:

    cfg = model_config("approach", data="data/office5k", overrides=["seed=1"])

``python -m dreamjax recipes`` lists them. ``DEFAULT`` is the recommended recipe, not
the paper's; ``learn`` and ``evaluate`` default to the recipe their model was
trained with.
"""

from __future__ import annotations

import dataclasses
import types
from typing import Mapping

from dreamjax import config as C


def _frozen(d: dict) -> Mapping:
    return types.MappingProxyType(dict(d))


@dataclasses.dataclass(frozen=True)
class EvaluateConfig:
    """How many trials the evaluations run (paper Section 6.4: 500 offline); ``eval_*``
    the held-out recording the offline trials start from (its seed is the run's seed
    + ``eval_seed_offset``): every start a far-from-target random episode."""

    offline_trials: int = 500
    online_trials: int = 100
    eval_episodes: int = 100
    eval_steps: int = 20
    eval_near_fraction: float = 0.0
    eval_seed_offset: int = 1


@dataclasses.dataclass(frozen=True)
class Recipe:
    """``summary``: one line; ``doc``: what it is for and what was measured with it;
    ``collect`` CollectConfig fields, ``model`` dotted DreamConfig fields, ``learn``
    dotted LearnConfig fields (the learner the main job uses among them, ``algo``),
    ``evaluate`` EvaluateConfig fields; each only where it differs from the paper."""

    name: str
    summary: str
    doc: str
    collect: Mapping = dataclasses.field(default_factory=dict)
    model: Mapping = dataclasses.field(default_factory=dict)
    learn: Mapping = dataclasses.field(default_factory=dict)
    evaluate: Mapping = dataclasses.field(default_factory=dict)

    def __post_init__(self):
        for stage in STAGES:
            object.__setattr__(self, stage, _frozen(getattr(self, stage)))

    def fields(self) -> dict:
        """Every field the recipe sets, as ``{"stage": {"field": value}}``."""
        return {stage: dict(getattr(self, stage)) for stage in STAGES if getattr(self, stage)}


STAGES = ("collect", "model", "learn", "evaluate")

# The collection that teaches approaching (5,000 actions): far starts facing the
# target, straight-driving runs, masks for the target-weighted reconstruction.
_APPROACH_COLLECT = {"episodes": 250, "steps": 20, "near_fraction": 0.2, "far_fraction": 0.5,
                     "straight_fraction": 0.4, "segmentation": True}

# The `fvs_gsvpsc_t` model: target-weighted pixels, 8-step open-loop rollouts, the
# target head P (position and in view), goal shaping of the dream, pose-change action
# input, standing still and composed actions, then 8 transition-only epochs.
_APPROACH_MODEL = {
    "train.goal_pos_weight": 1.0, "train.kl_weight": 0.01, "train.target_weight": 10.0,
    "train.rollout_steps": 8, "train.clip_norm": 1000.0, "train.batch": 16, "train.epochs": 16,
    "train.lr_decay_every": 12, "train.target_pos_weight": 3000.0, "model.transition_residual": True,
    "train.goal_shapes_dream": True, "train.goal_weight": 100.0, "train.target_view_weight": 100.0,
    "model.action_input": "pose", "train.still_weight": 50.0, "train.compose_weight": 0.5,
    "train.transition_epochs": 8,
}

# Actor-critic with a critic baseline (lambda = 1, no bootstrap at the horizon), the
# actor starting near driving straight with a narrow sigma, goals counted only where
# P agrees within 0.6 m (the centres of robot and target are 0.6-0.66 m apart at the
# goal's 20 cm gap: the robot stops inside it; with 0.9 it stopped 21-32 cm short in
# a third of the trials, docs/learning.md), real starts; CMA-ES scores 32 dreams per
# candidate.
_APPROACH_LEARN = {
    "algo": "actor-critic", "starts": "real", "reach": 0.6, "rl.lr": 0.001, "rl.iterations": 400,
    "init_action": (0.0, 19.0, 0.0), "init_std": 0.1, "rl.lam": 1.0, "rl.bootstrap": False,
    "cmaes.trajectories": 32,
}

PAPER = Recipe(
    name="paper",
    summary="the paper's settings exactly (Appendix A/B): uniform random actions, 40,000 of them",
    doc="""The paper's recording (400 episodes of 100 uniform random actions), model
    (conv state, 20 epochs at batch 64) and learner (actor-critic from combined
    starts, Appendix B). Its model draws the rooms' walls but loses small targets
    after a step or two, and in its dream the learners do not beat driving straight
    (docs/learning.md).""",
)

# The approach recipe's model: targets repainted in half of the training windows.
_RECOLOURED_MODEL = {**_APPROACH_MODEL, "train.recolour": 0.5}

APPROACH = Recipe(
    name="approach",
    summary="the best approach pipeline: 5,000 actions with far starts and straight runs, the fvs_gsvpsc_t model with recoloured targets, a turn cost, a 0.5 m stop",
    doc="""Its learner pays ``turn=0.5`` per dreamed step for its rotations: on the model of a
    recording made with seed 1, learner seeds 0-4 (docs/learning.md), it lifted the mean
    online at seen targets from 79.6% to 83.6% (81-90%), at forty unfamiliar objects
    from 38.8% to 50.8%, and offline from 71.2% to 83.0% (76.4-88.6%) against constant
    forward's 62.6%. Without it, on the approach quickstart's model (recording seed 0),
    learner seeds 0-4: online 76.6% at seen targets (70-84%) against constant forward's
    31%, 32.0% at forty unfamiliar objects against 31%, offline 60.4% (56.0-62.8%)
    against 50.8%; on a model of a second recording (seed 1): 79.6% (61-89%) against
    36%, 38.8% against 34%, offline 71.2% (52.2-84.4%) against 62.6%. Its model's 24
    epochs took about 15 minutes alone on a 2-core AMD EPYC with AVX-512 and about 17 on
    one without (docs/performance.md), before its recolouring; with it 20.5 on the latter.

    Where it acts (evaluations, export) it stops at ``stop=0.5`` m, not at the dream's
    ``reach=0.6``: at 0.6, on recording 0's model, 16-30 of each learner seed's 100
    trials at seen targets stopped 21-37 cm from the target. Chosen on trials apart from
    the reported ones (``--seed 100``, seen targets): stop 0.6/0.5/0.4 took one policy from 67% to 77%/84% and another from 87% to
    91%/92%; 0.5 is the smallest stop at which both still end at least 80% of their trials
    by the stop rule, not by running out of steps. On the reported trials, recording 0's
    model, learner seeds 0-4: 77.2% at seen targets (72-85%) against 69.4% (64-80%) at
    0.6 and constant forward's 31%; offline 78.0% (70.8-85.2%) against 62.8%.

    Its model repaints the target in half of its training windows (``train.recolour=0.5``,
    random hue and gain): on recording 0, learner seeds 0-4, online 61.4% at forty
    unfamiliar objects (43-71%) against 23.2% without and constant forward's 33%, 81.4%
    at seen targets (80-82%) against 77.2%, offline 75.8% (72.2-79.8%) against 78.0% and
    constant forward's 61.6% (docs/learning.md); on recording 1, 64.2% at the forty
    (57-71%), 84.2% at seen targets (80-87%), offline 75.7% (58.8-86.0%) against
    63.2%. A second training of recording 1's model (on a machine with AVX-512, the
    others without): 55.0% at the forty (43-63%), 74.4% at seen targets (70-81%),
    offline 68.4% (53.4-73.8%) against 61.8%: the model's training moves the numbers
    as much as the learner's seed. A third, at training seed 0 (results/table6_data_scale.md,
    learner seeds 0-2): offline 81.6% (79.2-85.0%) against 62.6%; with learner seeds 0-4
    online 82.8% at seen targets (78-88%), 65.8% at the forty (57-73%), offline 79.9%
    (72.0-85.0%).

    Painting half of the repainted windows one flat, shaded colour
    (``train.recolour_flat=0.5``, not kept) traded seen targets for unfamiliar ones:
    over recordings 0 and 1 (training seed 0, learner seeds 0-4 each) 66.7% at the forty
    against 61.0%, 77.5% at seen targets against 80.6%, offline 78.3% against 79.9%
    (docs/learning.md).""",
    collect=_APPROACH_COLLECT,
    model=_RECOLOURED_MODEL,
    learn={**_APPROACH_LEARN, "turn": 0.5, "stop": 0.5},
)

# Half the widths of every network (Appendix A's encoder, decoder, state and F): the
# step costs about half as much, and the learners' dreams too.
_HALF_WIDTH = {"model.encoder_channels": (16, 32, 64, 128), "model.decoder_channels": (128, 64, 32, 16, 3),
               "model.state_channels": 128, "model.transition_channels": (256, 256, 128)}

QUICK = Recipe(
    name="quick",
    summary="the approach pipeline at half the network widths and 12 of its 16 joint epochs, for the quickstart",
    doc="""The approach recipe's recording and learner (without its turn cost, stop and
    recolouring, not measured on this model); every network at half its width
    (encoder 16-128 channels, state 2x2x128, F 256-256-128) and 12 joint epochs (learning
    rate x0.1 after 9) before the 8 transition-only epochs. Measured in docs/learning.md
    (the quickstart): what it costs and what it keeps against the approach recipe.""",
    collect=_APPROACH_COLLECT,
    model={**_APPROACH_MODEL, **_HALF_WIDTH, "train.epochs": 12, "train.lr_decay_every": 9},
    learn=_APPROACH_LEARN,
)

AVOID = Recipe(
    name="avoid",
    summary="avoiding the target with the approach recipe's recording and model: +d_v per step, -100 at a collision, exploring wide, a 1.2 m margin, a turn cost",
    doc="""The approach recipe's recording and model (the goal detector that ends an
    approach is the collision an avoider must not reach) and its actor-critic learner
    for the avoid task (paper Section 6.3), without ``reach`` and ``stop`` (approach
    terms), with ``init_std=0.5`` in place of 0.1, ``margin=1.2`` (a dreamed collision
    also where the target head puts the target in view within 1.2 m) and the approach
    learner's turn cost ``turn=0.5``. A dream cannot charge for touching a target the
    camera no longer sees, and nearly every failure online was one: the turn cost keeps
    the robot from turning back towards it, and the wider margin makes it turn away
    while the target is still far enough ahead to leave the view out of reach (a target
    that leaves the view at 30 degrees and more than about 1.2 m away is passed).
    Learner seeds 0-4 (docs/learning.md, "Avoid"), online at seen targets never within
    20 cm: 92.4% (88-97%) on the approach recipe's model of recording 0 and 92.0%
    (89-94%) on recording 1's, against 90.8% and 88.2% with ``margin=0.8`` on the same
    models and constant forward's 48%; 2-4% of the trials start where no action can
    pass (95.3% of the others passed). At forty unfamiliar objects 77.4% and 72.6%
    against 71.6% and 70.2%; offline on recording 1, 89.2% against 21.4%. Short of the
    95% aimed at.""",
    collect=_APPROACH_COLLECT,
    model=_RECOLOURED_MODEL,
    learn={**{k: v for k, v in _APPROACH_LEARN.items() if k != "reach"}, "task": "avoid", "init_std": 0.5,
           "margin": 1.2, "turn": 0.5},
)

OBSTACLE = Recipe(
    name="obstacle",
    summary="approaching the target past a standing pipe (paper Table VIII): the approach recipe, recorded and evaluated with the pipe, its learner exploring wider",
    doc="""The approach recipe's collection with ``obstacle`` (every episode places a
    standing pipe on the robot-target segment, partly hiding the target), its model
    (without recolouring, measured before it) and its learner with ``init_std=0.5`` in
    place of 0.1 and without the turn cost and stop (the way past the pipe is a slide of
    opposite turns); the quickstart evaluates it online
    in the same world. Offline success dead-reckons from the held-out recording's frames
    and does not see the pipe. Measured on the recipe's model at recording seed 0
    (docs/learning.md, "The obstacle world"), learner seeds 0-4: online 24.8% at seen
    targets with the pipe (15-35%) against constant forward's 4%; with the approach
    recipe's ``init_std=0.1`` (seed 0) the actor drove straight into the pipe (6%) and
    its dream found a goal in 2% of its trajectories. The full Table VIII run
    (results/table8_obstacle.md, a fresh recording of seed 1, learner seeds 0-2): 24.7%
    online (17/40/17), the occupancy-state baseline 0.7%. Far from the paper's 75%.
    A second round (3,000 random actions, then 2,000 driven by a policy learned on them)
    did worse: 14.4% online (4-47%, learner seeds 0-4; docs/learning.md).""",
    collect={**_APPROACH_COLLECT, "obstacle": True},
    model=_APPROACH_MODEL,
    learn={**_APPROACH_LEARN, "init_std": 0.5},
)

RECIPES = {r.name: r for r in (PAPER, APPROACH, QUICK, AVOID, OBSTACLE)}
DEFAULT = "approach"


def get(name: str | None) -> Recipe:
    """The recipe called ``name`` (``DEFAULT`` for None), with an error naming the known ones."""
    name = DEFAULT if name is None else name
    if name not in RECIPES:
        raise ValueError(f"unknown recipe {name!r}; known recipes: {', '.join(RECIPES)}")
    return RECIPES[name]


def _resolve(cfg, recipe: Recipe, stage: str, overrides, given=None):
    """``cfg`` with the recipe's fields of ``stage``, then ``given`` (field -> value), then
    the ``--set`` overrides; ``recipe`` records the recipe's name where the config has it."""
    for item in overrides or ():
        if item.partition("=")[0].strip() == "recipe":
            raise ValueError("the recipe is chosen with --recipe NAME, not --set recipe=...")
    for path, value in {**getattr(recipe, stage), **(given or {})}.items():
        cfg = C.replace(cfg, path, value)
    cfg = C.apply_overrides(cfg, overrides)
    return C.replace(cfg, "recipe", recipe.name) if hasattr(cfg, "recipe") else cfg


def model_config(name: str | None, data: str, overrides=()):
    """The train-model config of recipe ``name`` for recording ``data``, ``--set`` on top."""
    from dreamjax.dream import train

    cfg = _resolve(train.DreamConfig(data=data), get(name), "model", overrides)
    train.check_needs(cfg)  # what the recording must hold is checked when it is loaded
    return cfg


def learn_config(name: str | None, overrides=(), **given):
    """The learn config of recipe ``name``; ``given`` (model, algo, task, starts) replaces
    the recipe's fields of those names, and ``overrides`` apply last."""
    from dreamjax.learn.common import LearnConfig

    return _resolve(LearnConfig(), get(name), "learn", overrides, given)


def collect_config(name: str | None, **given):
    """The collect config of recipe ``name``; ``given`` (the command line's options)
    replaces the recipe's fields of those names."""
    from dreamjax.world.collect import CollectConfig

    return CollectConfig(**{**get(name).collect, **given})


def evaluate_config(name: str | None, overrides=()) -> EvaluateConfig:
    return _resolve(EvaluateConfig(), get(name), "evaluate", overrides)


def describe() -> list[dict]:
    """One entry per recipe: its name, one line, and the fields in which it differs from the paper."""
    return [{"name": r.name, "summary": r.summary, "default": r.name == DEFAULT, "fields": r.fields()}
            for r in RECIPES.values()]


def format_list(entries: list[dict]) -> str:
    """The text of ``python -m dreamjax recipes``."""
    lines = []
    for e in entries:
        lines.append(f"{e['name']}{' (default)' if e['default'] else ''}: {e['summary']}")
        if not e["fields"]:
            lines.append("    (the paper's settings: no field differs)")
        for stage, fields in e["fields"].items():
            body = " ".join(f"{k}={_text(v)}" for k, v in fields.items())
            lines.append(f"    {stage}: {body}")
    return "\n".join(lines)


def _text(v) -> str:
    if isinstance(v, bool):
        return str(v).lower()
    if isinstance(v, tuple):
        return "[" + ",".join(_text(x) for x in v) + "]"
    return f"{v:g}" if isinstance(v, float) else str(v)
