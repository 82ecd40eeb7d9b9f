"""Configs, the learner protocol, and the skeleton the policy-gradient learners share.

Every learner is a :class:`Learner` built for one dreaming model and one config:
``init(key[, hyper]) -> state`` and ``update(key, state, s0[, hyper]) -> (state,
metrics)``, where the batch ``s0`` (B, *state) holds the dream's start states, and
``policy(state)`` gives the actor parameters to evaluate or export. ``update`` is
pure, so the shell scans it in chunks (DESIGN.md conventions 3-5). ``hyper`` maps
fields of :data:`NUMERIC` to arrays that replace the config's values: a sweep vmaps
the learner over them in one compiled program (``learn.run.sweep``).
"""

from __future__ import annotations

import dataclasses
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from dreamjax import config as C
from dreamjax import needs
from dreamjax.dream import rollout as R
from dreamjax.needs import Need, Term
from dreamjax.sharding import split_leading
from dreamjax.learn import policy as P

ALGOS = ("reinforce", "actor-critic", "cmaes", "mpc", "constant")
GRADIENT = ("reinforce", "actor-critic")
DREAMERS = (*GRADIENT, "cmaes")
REWARD_FIELDS = ("penalty", "aim", "reach", "shaping", "turn", "margin")

# The learner fields that change no shape, and the learners that read each: a sweep
# over them runs its members vmapped in one compiled program.
NUMERIC = {"rl.lr": GRADIENT, "rl.gamma": GRADIENT, "rl.lam": ("actor-critic",), "init_std": GRADIENT,
           "cmaes.std_init": ("cmaes",), **{name: DREAMERS for name in REWARD_FIELDS}}


@dataclasses.dataclass(frozen=True)
class RLConfig:
    """REINFORCE and actor-critic (Appendix B): ``batch`` dreamed trajectories of up to
    ``horizon`` steps per iteration, Adam ``lr``; ``chunk`` iterations per compiled
    scan (a checkpoint after each); ``lam``, actor-critic's GAE lambda (0: the paper's
    one-step advantage), and ``bootstrap``, whether its critic bootstraps V(s_T) where
    the horizon cuts a dream (False: the cut is an end, as the evaluations' horizon
    is; ``actor_critic``)."""

    iterations: int = 2000
    batch: int = 256
    horizon: int = 30
    lr: float = 0.01
    gamma: float = 0.99
    lam: float = 0.0
    bootstrap: bool = True
    chunk: int = 50


@dataclasses.dataclass(frozen=True)
class CMAESConfig:
    """CMA-ES (Appendix B): ``population`` candidates, each scored by the mean return
    of ``trajectories`` dreams; ``form`` 'sep' (diagonal covariance), 'full', or 'auto'
    (full up to ``full_max_dims`` parameters, DESIGN.md)."""

    population: int = 128
    generations: int = 50
    trajectories: int = 256
    horizon: int = 30
    std_init: float = 0.05
    form: str = "auto"
    full_max_dims: int = 2000
    chunk: int = 1


@dataclasses.dataclass(frozen=True)
class MPCConfig:
    """Random-shooting MPC in the dream (Nagabandi et al. 2017): at every step,
    ``candidates`` uniform random action sequences of ``horizon`` steps are dreamed and
    the first action of the best one is taken."""

    candidates: int = 64
    horizon: int = 8


# What each optional reward term of the learners (or start rule) needs: the task, the
# starts, and of the dreaming model (its DreamConfig, known later) an ensemble or the
# target head's in-view output (dreamjax.needs).
REWARD_NEEDS = {
    "approach": Need("the approach task (it reads the target or the goal)", lambda c, m: c.task == "approach",
                     lambda c, m: f"task={c.task}"),
    "avoid": Need("the avoid task", lambda c, m: c.task == "avoid", lambda c, m: f"task={c.task}"),
    "real starts": Need("real starts (starts real or combined)", lambda c, m: c.starts != "random",
                        lambda c, m: f"starts={c.starts}"),
    "ensemble": Need("a transition ensemble (train the model with --set model.ensemble=5)",
                     lambda c, m: m.model.ensemble >= 2, lambda c, m: f"model.ensemble={m.model.ensemble}", later=True),
    "in-view head": Need("the target head's in-view output (train the model with --set train.target_pos_weight=3000 "
                         "train.target_view_weight=100)", lambda c, m: m.model.target_view,
                         lambda c, m: "a model without it", later=True),
}
REWARD_TERMS = (
    Term("penalty", ("ensemble",)),
    Term("aim", ("approach", "in-view head")),
    Term("reach", ("approach", "in-view head")),
    Term("stop", ("approach", "in-view head")),
    Term("margin", ("avoid", "in-view head")),
    Term("shaping", ("approach",)),
    Term("view_starts", ("real starts", "in-view head")),
)


def check_reward_needs(cfg, mcfg=None) -> None:
    """Raise ValueError naming the first active reward term (a field of ``cfg`` that is
    not 0 or false) whose need is unmet; needs of the model are checked when its
    config ``mcfg`` (a DreamConfig) is given."""
    needs.check(cfg, REWARD_TERMS, REWARD_NEEDS, mcfg, cfg.model)


@dataclasses.dataclass(frozen=True)
class LearnConfig:
    """``python -m dreamjax learn``: ``model`` is a train-model run folder; ``starts``
    random / real / combined (a fraction ``mix`` of random starts; Table III);
    ``hidden`` the actor's and critic's hidden width (the paper does not give it);
    ``penalty`` lambda, with an ensemble model, the uncertainty penalty of the dreamed
    rewards of REINFORCE, actor-critic and CMA-ES (``dream.rollout``; beyond the paper);
    ``aim`` w, with a model whose target head P tells whether the target is in view,
    the dense aiming cost per dreamed approach step of REINFORCE, actor-critic and
    CMA-ES (``dream.rollout.aim_cost``; beyond the paper); ``reach`` d > 0 metres, with
    the same kind of model, counts a dreamed goal of those learners only where P puts
    the target in view within d m (``dream.rollout.agreed_goal``; beyond the paper);
    ``stop`` d > 0 metres replaces ``reach``'s d where the policy acts (evaluate, the
    export, the robot) and not in its dreams: it stops only where P puts the target
    within d m (0: ``reach``'s d; :attr:`stop_reach`; beyond the paper); ``margin``
    d > 0 metres, avoid, with the same kind of model, also counts a dreamed collision
    where P puts the target in view within d m (``dream.rollout.margin_hit``; beyond
    the paper);
    ``shaping`` w, approach, the potential-based shaping w [H(s_t+1) - H(s_t)] of
    every dreamed step of those learners (``dream.rollout``; beyond the paper);
    ``turn`` w, the control cost w (|d_alpha| + |d_omega|) / 30 degrees of every
    dreamed step of those learners (``dream.rollout.turn_cost``; beyond the paper);
    ``init_action`` (d_alpha, d_v, d_omega), the mean action the actor of REINFORCE,
    actor-critic and CMA-ES starts from (``policy.init_actor``; empty: the bounds'
    midpoint, (0, 10, 0); beyond the paper); ``view_starts``, with a model whose target
    head P tells whether the target is in view, draws the real starts only from the
    recorded frames where P puts the target in view, as the approach trials start
    (``learn.run.real_bank``; beyond the paper); ``noise`` tau >= 0, the dream's
    temperature: every dreamed step of REINFORCE, actor-critic and CMA-ES adds
    tau sigma eps, eps ~ N(0, 1), sigma per state element the RMS of the model's one-step
    error on its held-out recorded pairs (``learn.run.dream_noise``; World Models'
    temperature; beyond the paper); ``init_std``, the sampling sigma
    (pre-squash) the actor of REINFORCE and actor-critic starts from; it is learned
    from there (``policy.init_actor``; the paper does not give it); ``recipe`` names
    the recipe the fields were resolved from (``dreamjax.recipes``; "" for none)."""

    model: str = ""
    algo: str = "actor-critic"
    task: str = "approach"
    starts: str = "combined"
    mix: float = 0.5
    seed: int = 0
    hidden: int = 32
    penalty: float = 0.0
    aim: float = 0.0
    reach: float = 0.0
    stop: float = 0.0
    margin: float = 0.0
    shaping: float = 0.0
    turn: float = 0.0
    init_action: tuple[float, ...] = ()
    init_std: float = P.INIT_STD
    view_starts: bool = False
    noise: float = 0.0
    rl: RLConfig = RLConfig()
    cmaes: CMAESConfig = CMAESConfig()
    mpc: MPCConfig = MPCConfig()
    recipe: str = ""

    def __post_init__(self):
        if self.algo not in ALGOS:
            raise ValueError(f"algo must be one of {ALGOS}, got {self.algo!r}")
        R.check_task(self.task)
        if self.starts not in R.STARTS:
            raise ValueError(f"starts must be one of {R.STARTS}, got {self.starts!r}")
        for name in ("penalty", "aim", "reach", "stop", "margin", "shaping", "turn", "noise"):
            if not getattr(self, name) >= 0.0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        check_reward_needs(self)
        if not 0.0 <= self.rl.lam <= 1.0:
            raise ValueError(f"rl.lam must be in [0, 1], got {self.rl.lam}")
        if not 0.0 < self.rl.gamma <= 1.0:
            raise ValueError(f"rl.gamma must be in (0, 1], got {self.rl.gamma}")
        for name, v in (("rl.lr", self.rl.lr), ("cmaes.std_init", self.cmaes.std_init)):
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a finite value > 0, got {v}")
        if self.init_action:
            P.check_init_action(self.init_action)
        P.check_init_std(self.init_std)
        if not 0.0 <= self.mix <= 1.0:
            raise ValueError(f"mix must be in [0, 1], got {self.mix}")
        if self.cmaes.form not in ("auto", "sep", "full"):
            raise ValueError(f"cmaes.form must be auto, sep or full, got {self.cmaes.form!r}")
        for name, v in (("rl.iterations", self.rl.iterations), ("rl.batch", self.rl.batch),
                        ("rl.horizon", self.rl.horizon), ("rl.chunk", self.rl.chunk),
                        ("cmaes.population", self.cmaes.population), ("cmaes.generations", self.cmaes.generations),
                        ("cmaes.trajectories", self.cmaes.trajectories), ("cmaes.chunk", self.cmaes.chunk),
                        ("mpc.candidates", self.mpc.candidates), ("mpc.horizon", self.mpc.horizon),
                        ("hidden", self.hidden)):
            if v < 1:
                raise ValueError(f"{name} must be >= 1, got {v}")

    @property
    def stop_reach(self) -> float:
        """The d of the stop rule where the policy acts: ``stop``, else ``reach`` (0: the
        goal detector alone)."""
        return self.stop or self.reach

    @property
    def updates(self) -> int:
        return self.cmaes.generations if self.algo == "cmaes" else self.rl.iterations

    @property
    def chunk(self) -> int:
        return self.cmaes.chunk if self.algo == "cmaes" else self.rl.chunk

    @property
    def batch(self) -> int:
        return self.cmaes.trajectories if self.algo == "cmaes" else self.rl.batch


class Learner(NamedTuple):
    init: Callable  # (key, hyper=None) -> state
    update: Callable  # (key, state, s0 (B, *state), hyper=None) -> (state, metrics)
    policy: Callable  # state -> actor params


def settings(cfg: LearnConfig, hyper=None) -> dict:
    """The value of every :data:`NUMERIC` field for one learner: ``hyper``'s (a sweep
    member's arrays) where it names the field, else ``cfg``'s (Python numbers, so that
    a reward term at 0 stays out of the compiled program, ``dream.rollout.active``)."""
    hyper = hyper or {}
    return {name: hyper[name] if name in hyper else C.get(cfg, name) for name in NUMERIC}


def rewards(values: dict) -> dict:
    """The reward terms beyond the paper's among :func:`settings`' values, as
    ``dream.rollout``'s keywords."""
    return {name: values[name] for name in REWARD_FIELDS}


def dream_metrics(d: R.Dream) -> dict:
    """Mean return, goal rate (fraction of trajectories that reach H > 0.5), length and
    the ensemble members' mean spread per step taken (0 for a single model)."""
    hit = (d.goal[:, 1:] > R.GOAL_THRESHOLD) & (d.mask > 0)
    return {"return": d.returns.mean(), "goal_rate": hit.any(axis=1).mean(), "length": d.mask.sum(axis=1).mean(),
            "spread": d.spread_per_step}


def returns_to_go(rewards, gamma: float):
    """G_t = sum_k>=t gamma^(k-t) r_k for rewards (B, T) -> (B, T)."""
    t = jnp.arange(rewards.shape[1])
    disc = jnp.where(t[:, None] >= t[None, :], gamma ** (t[:, None] - t[None, :]).astype(jnp.float32), 0.0)
    return rewards @ disc


def gradient_learner(model, mparams, cfg: LearnConfig, loss_fn, critic: bool, noise=None) -> Learner:
    """A learner that dreams ``rl.batch`` trajectories with the sampling policy, then
    takes one Adam step on ``loss_fn(params, dream, values) -> (loss, metrics)``, with
    ``values`` the learner's :func:`settings`; ``params`` is ``{"actor"[, "critic"]}``;
    ``noise`` the dream's sigma (*state) or None (``dream.rollout``). The dream is
    data: no gradient flows through the model."""
    rl, shape = cfg.rl, model.cfg.state_shape()
    opt = optax.adam(1.0)  # Adam's direction; its step is scaled by rl.lr in update, a member's own in a sweep

    def init(key, hyper=None):
        ka, kc = jax.random.split(key)
        std = settings(cfg, hyper)["init_std"]
        params = {"actor": P.init_actor(ka, shape, cfg.hidden, cfg.init_action, std)}
        if critic:
            params["critic"] = P.init_critic(kc, shape, cfg.hidden)
        return {"params": params, "opt_state": opt.init(params)}

    def update(key, state, s0, hyper=None):
        values = settings(cfg, hyper)
        s0 = split_leading(s0)  # the B dreams over all local devices
        d = R.rollout(model, mparams, P.sample, state["params"]["actor"], key, s0, rl.horizon, cfg.task,
                      keep_states=True, noise=noise, **rewards(values))
        (_, metrics), grads = jax.value_and_grad(loss_fn, has_aux=True)(state["params"], d, values)
        direction, opt_state = opt.update(grads, state["opt_state"], state["params"])
        updates = jax.tree_util.tree_map(lambda x: values["rl.lr"] * x, direction)
        params = optax.apply_updates(state["params"], updates)
        metrics = {**metrics, **dream_metrics(d), "action_std": jnp.exp(params["actor"]["log_std"]).mean()}
        return {"params": params, "opt_state": opt_state}, metrics

    return Learner(init, update, lambda state: state["params"]["actor"])


def flat_steps(d: R.Dream):
    """s_t (B*T, *state) and u_t (B*T, 3) of a dream kept with its states."""
    b, t = d.mask.shape
    s = d.states[:, :-1].reshape(b * t, *d.states.shape[2:])
    return s, d.u.reshape(b * t, 3)
