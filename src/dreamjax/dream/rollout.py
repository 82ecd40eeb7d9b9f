"""The dream: trajectories rolled through the learned model (paper Section 5, Fig. 5).

:func:`rollout` is one pure function: B trajectories of up to T steps, ``lax.scan``
over time and batched over trajectories; it vmaps over policy parameters (a CMA-ES
population) and over keys (seeds). Each step

    a_t ~ pi(a | s_t),  s_t+1 = f(s_t, a_t),  r_t = reward(H(s_t+1), a_t),

and a trajectory ends when the goal detector fires, H(s) > 0.5 (or at T); with a
transition ensemble, when it fires on every member's prediction
(``DreamingModel.dream_step``). Steps after
the end are masked (mask 0, reward 0) and the state is held. A trajectory whose start
state already is a goal takes no step. Given ``actions`` instead of a policy it runs
open loop (real-vs-dreamed comparisons, Fig. 4; MPC's candidate sequences).

Rewards (Section 6.3): approach R = +100 when H(s_t+1) > 0.5, else -1; avoid
R = d_v (metres) per step, and -100 when H(s_t+1) > 0.5. With a transition ensemble
and ``penalty`` lambda > 0 every step also pays lambda u_t, u_t the members' spread
(MOPO's uncertainty-penalised reward r - lambda u, Yu et al. 2020), so that a policy
gains nothing from steering the dream where the members disagree.

With ``aim`` w > 0 (approach; a model whose target head P also tells whether the
target is in view, ``train.target_view_weight``), every step also pays the aiming cost

    w [v |beta| + (1 - v) pi / 2],   (beta, v) = P's bearing atan2(left, forward) and
                                     in-view probability on s_t+1,

a dense reward from the learned model for targets so far away that H rarely fires in
the dream; a target out of view costs as much as one 90 degrees aside, so turning the
target out of the picture does not pay (beyond the paper; measured in docs/learning.md).

With ``reach`` d > 0 (the same kind of model) a goal also needs P to agree: H counts
only where P puts the target in view (v > 0.5) and within d metres of the robot's
centre; elsewhere the dream's goal probability is 0 and the dream goes on. Learners
otherwise find actions under which H alone fires in the dream but the robot barely
moves (measured in docs/model.md); fooling two heads trained on different labels at once
is harder (beyond the paper, as the ensemble's every-member rule).

With ``margin`` d > 0 (avoid; the same kind of model) a collision also counts where P
puts the target in view within d metres, whether or not H fires: H fires only where the
robot faces the target at the goal's distance, so an avoider that passes a target at
its side, or closer than the goal's distance while turning away, pays nothing in the
dream for what fails online (within 20 cm). The margin widens the forbidden zone around
what P sees (beyond the paper; measured in docs/learning.md).

With ``shaping`` w > 0 (approach) every step also gets w [H(s_t+1) - H(s_t)], the
potential-based shaping of Ng et al. (1999) with the potential w H: summed over a
trajectory it adds w [H(s_end) - H(s_0)], so it leaves the goal reward in charge but
tells a trajectory that ends without a goal how close to one its last state looks.
For far targets the dream's detector rarely fires within T steps, and every such
trajectory earns the same -T without it (beyond the paper; measured in docs/learning.md).
H is the detector's own probability here, before ``reach`` asks P.

With ``turn`` w > 0 every step also pays w (|d_alpha| + |d_omega|) / 30 degrees, a
control cost on the two rotations (as the control costs of MuJoCo's locomotion
tasks). Learners otherwise settle, seed by seed, on large opposite rotations (turn 19
degrees, drive, turn back 25) that the dream scores as well as driving nearly straight
and the world does not (measured in docs/learning.md; beyond the paper).

With ``noise`` sigma (*state) each step is a sample, s_t+1 = f(s_t, a_t) + sigma eps,
eps ~ N(0, 1): a harder dream, whose policies cannot lean on the transition's exact
predictions (World Models' temperature, Ha & Schmidhuber 2018; beyond the paper).
:func:`step_error` measures the sigma of tau = 1: the RMS of the model's one-step error
on recorded pairs.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from dreamjax.model.dreaming import TARGET_SCALE_M, DreamingModel
from dreamjax.rng import make_key

TASKS = ("approach", "avoid")
STARTS = ("random", "real", "combined")
GOAL_THRESHOLD = 0.5
GOAL_REWARD = 100.0
TURN_UNIT_DEG = 30.0  # the turn cost's unit: the largest rotation (actions.HIGH)


def check_task(task: str) -> str:
    if task not in TASKS:
        raise ValueError(f"task must be one of {TASKS}, got {task!r}")
    return task


def active(weight) -> bool:
    """Whether a reward term is on: a Python number is on unless 0; an array (a
    member's value in a sweep, ``learn.common.NUMERIC``) is always on, and a weight of
    0 in it then adds nothing."""
    return not isinstance(weight, (int, float)) or weight != 0


def reward(task: str, hit, action):
    """Per-step reward (B,) from the goal hit (B,) bool and the action (B, 3)."""
    if task == "approach":
        return jnp.where(hit, GOAL_REWARD, -1.0)
    return action[..., 1] / 100.0 - GOAL_REWARD * hit


def turn_cost(action):
    """(B,) (|d_alpha| + |d_omega|) / TURN_UNIT_DEG of physical actions (B, 3)."""
    return (jnp.abs(action[..., 0]) + jnp.abs(action[..., 2])) / TURN_UNIT_DEG


def near_target(model: DreamingModel, params, s, d: float):
    """(B,) bool: P puts the target in view and within d metres in s (B, *state)."""
    p, view = model.target_read(params, s)
    return (jnp.linalg.norm(p * TARGET_SCALE_M, axis=-1) < d) & (view > 0.0)


def agreed_goal(model: DreamingModel, params, s, g, reach: float):
    """(B,) H's goal probabilities g where P puts the target in view and within
    ``reach`` metres in s (B, *state), else 0."""
    return jnp.where(near_target(model, params, s, reach), g, 0.0)


def margin_hit(model: DreamingModel, params, s, g, margin: float):
    """(B,) the avoid task's collision probabilities: 1 where P puts the target in view
    within ``margin`` metres in s (B, *state), else H's g."""
    return jnp.where(near_target(model, params, s, margin), 1.0, g)


def aim_cost(model: DreamingModel, params, s):
    """(B,) v |beta| + (1 - v) pi / 2 for states s (B, *state): P's bearing of the
    target beta (radians) and its in-view probability v."""
    p, view = model.target_read(params, s)
    v = jax.nn.sigmoid(view)
    return v * jnp.abs(jnp.arctan2(p[:, 1], p[:, 0])) + (1.0 - v) * (jnp.pi / 2)


class Dream(NamedTuple):
    """One batch of dreamed trajectories. T steps, B trajectories.

    actions (B, T, 3) physical; u (B, T, 3) the policy's pre-squash samples;
    rewards (B, T), zero where masked; mask (B, T), 1 where step t was taken;
    goal (B, T+1) H(s_t); states (B, T+1, *state) or None (``keep_states=False``);
    spread (B, T) the ensemble members' spread u_t at each step, zero where masked.
    """

    actions: jax.Array
    u: jax.Array
    rewards: jax.Array
    mask: jax.Array
    goal: jax.Array
    states: jax.Array | None
    spread: jax.Array | None = None

    @property
    def spread_per_step(self):
        """The members' mean spread over all the steps taken (0 for a single model)."""
        return self.spread.sum() / jnp.maximum(self.mask.sum(), 1.0)

    @property
    def returns(self):
        """Undiscounted return per trajectory (..., B)."""
        return self.rewards.sum(axis=-1)


def rollout(model: DreamingModel, params, policy, policy_params, key, s0, horizon: int = 30,
            task: str = "approach", actions=None, terminate: bool = True, keep_states: bool = False,
            penalty: float = 0.0, aim: float = 0.0, reach: float = 0.0, shaping: float = 0.0,
            turn: float = 0.0, margin: float = 0.0, noise=None) -> Dream:
    """Dream B trajectories from s0 (B, *state).

    ``policy(policy_params, key, s) -> (actions (B, 3) physical, u (B, 3))``; or
    ``actions`` (B, T, 3) to run open loop (then ``policy`` may be None and T is
    taken from ``actions``). ``terminate=False`` runs all T steps regardless of H;
    ``penalty`` lambda subtracts lambda u_t from every step's reward, ``aim`` w the
    aiming cost of :func:`aim_cost` (approach only); ``reach`` d > 0 counts a goal only
    where P agrees (:func:`agreed_goal`); ``margin`` d > 0 (avoid) also counts a
    collision where P puts the target within d m (:func:`margin_hit`); ``shaping`` w
    adds w [H(s_t+1) - H(s_t)] to every step's reward (approach only); ``turn`` w
    subtracts w :func:`turn_cost` of every step's action; ``noise`` sigma (*state)
    adds sigma eps to every predicted state (the module's docstring). The weights may
    be arrays (:func:`active`).
    """
    check_task(task)
    if active(shaping) and task != "approach":
        raise ValueError(f"shaping > 0 is for the approach task, got task {task!r}")
    if (active(aim) or active(reach)) and (task != "approach" or not model.cfg.target_view):
        raise ValueError("aim > 0 and reach > 0 need the approach task and a model whose target head tells whether "
                         "the target is in view (train.target_view_weight > 0)")
    if active(margin) and (task != "avoid" or not model.cfg.target_view):
        raise ValueError("margin > 0 needs the avoid task and a model whose target head tells whether the target "
                         "is in view (train.target_view_weight > 0)")
    if active(reach):
        goal_prob = lambda s, g: agreed_goal(model, params, s, g, reach)
    elif active(margin):
        goal_prob = lambda s, g: margin_hit(model, params, s, g, margin)
    else:
        goal_prob = lambda s, g: g
    b = s0.shape[0]
    if actions is not None:
        horizon = actions.shape[1]
        xs = jnp.swapaxes(actions.astype(jnp.float32), 0, 1)
    else:
        xs = None
    keys = jax.random.split(key, horizon)
    h0 = model.goal_prob(params, s0)
    g0 = goal_prob(s0, h0)
    alive0 = (g0 <= GOAL_THRESHOLD) if terminate else jnp.ones((b,), bool)

    def step(carry, inp):
        s, alive, h = carry
        k, given = inp
        k_noise = None
        if noise is not None:
            k, k_noise = jax.random.split(k)
        if given is None:
            a, u = policy(policy_params, k, s)
        else:
            a, u = given, jnp.zeros_like(given)
        s_next, h_next, u_t = model.dream_step(params, s, a, noise, k_noise)
        g = goal_prob(s_next, h_next)
        hit = g > GOAL_THRESHOLD
        m = alive.astype(jnp.float32)
        r = reward(task, hit, a) - penalty * u_t
        if active(aim):
            r = r - aim * aim_cost(model, params, s_next)
        if active(shaping):
            r = r + shaping * (h_next - h)
        if active(turn):
            r = r - turn * turn_cost(a)
        r = r * m
        alive_next = alive & ~hit if terminate else alive
        keep = alive.reshape((b,) + (1,) * (s.ndim - 1))
        s_next = jnp.where(keep, s_next, s)
        out = (a, u, r, m, g, s_next if keep_states else None, u_t * m)
        return (s_next, alive_next, jnp.where(alive, h_next, h)), out

    _, (a, u, r, m, g, states, spread) = jax.lax.scan(step, (s0, alive0, h0), (keys, xs))
    t_first = lambda x: None if x is None else jnp.swapaxes(x, 0, 1)
    goal = jnp.concatenate([g0[:, None], t_first(g)], axis=1)
    if keep_states:
        states = jnp.concatenate([s0[:, None], t_first(states)], axis=1)
    return Dream(t_first(a), t_first(u), t_first(r), t_first(m), goal, states, t_first(spread))


def open_loop(model: DreamingModel, params, s0, actions):
    """States s_0..s_T under ``actions`` (B, T, 3), ignoring the goal detector:
    (B, T+1, *state)."""
    d = rollout(model, params, None, None, make_key(0), s0, actions=actions,
                terminate=False, keep_states=True)
    return d.states


def encode_frames(model: DreamingModel, params, images, batch: int = 256):
    """Enc(I) (the mean) of uint8 images (N, S, S, C) in batches, numpy (N, *state)."""
    enc = jax.jit(model.state)
    return np.concatenate([np.asarray(enc(params, images[i : i + batch])) for i in range(0, len(images), batch)])


def step_error(model: DreamingModel, params, states, actions, next_states, batch: int = 256) -> np.ndarray:
    """The RMS over recorded pairs of the one-step error f(s_t, a_t) - s_t+1, per state
    element: states, next_states (P, *state) the encodings Enc(I_t), Enc(I_t+1); actions
    (P, 3) physical. Returns numpy (*state)."""
    step = jax.jit(model.step)
    total = np.zeros(states.shape[1:], np.float64)
    for i in range(0, len(states), batch):
        err = np.asarray(step(params, jnp.asarray(states[i : i + batch]), jnp.asarray(actions[i : i + batch])))
        total += ((err - next_states[i : i + batch]) ** 2).sum(axis=0)
    return np.sqrt(total / max(len(states), 1)).astype(np.float32)


def prior_states(model: DreamingModel, key, n: int):
    """n start states from the prior N(0, 1) (Section 5)."""
    return jax.random.normal(key, (n, *model.cfg.state_shape()))


def start_states(key, n: int, starts: str, bank, mix: float = 0.5):
    """n dream start states (n, *state): ``random`` from N(0, 1), ``real`` drawn from
    ``bank`` (N, *state), the encodings Enc(I) of recorded images, or ``combined``: a
    fraction ``mix`` random, the rest real (paper Table III)."""
    if starts not in STARTS:
        raise ValueError(f"starts must be one of {STARTS}, got {starts!r}")
    k1, k2 = jax.random.split(key)
    prior = jax.random.normal(k1, (n, *bank.shape[1:]))
    if starts == "random":
        return prior
    real = bank[jax.random.randint(k2, (n,), 0, bank.shape[0])]
    if starts == "real":
        return real
    n_random = int(round(mix * n))
    return jnp.concatenate([prior[:n_random], real[n_random:]])
