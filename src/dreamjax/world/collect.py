"""Random-action recordings in the office (paper Section 6.1: 400 x 100 random actions).

Episode ``i`` is drawn from ``SeedSequence([seed, i])`` alone, so episodes can be
recorded in any order, by any number of worker processes, and an interrupted
collection rerun with the same arguments completes to exactly the recording an
uninterrupted run writes. Each episode file is written atomically; the manifest says
``complete: false`` until every episode is on disk.

Random walks rarely reach a target, yet the goal detector needs positive frames, so
a fraction ``near_fraction`` of episodes starts within a metre of the target,
roughly facing it (the manifest reports the resulting goal fraction). Random turns
also lose sight of a distant target within a step or two, so a further fraction
``far_fraction`` starts ``far_gap`` (0.5-3 m by default) from the target, facing it:
the frames from which a state must learn where a far target lies. And uniform random
actions almost never drive straight for several steps, which is what approaching a
seen target takes, so with ``straight_fraction`` > 0 a two-state Markov chain
switches the actions into runs of near-straight driving (mean run ``straight_run``
steps; see :func:`random_actions`): a dream can only keep a target in view while
driving at it if its transition was trained on such runs.

A second round (``policy``): an exported policy drives the episodes from the same
starts, each step taking the policy's action on the current frame with probability
``policy_share`` and the episode's random action otherwise, so the dream also sees the
states an approaching robot sees. The world cannot load a policy (it sits below the
learners); the caller passes ``driver``, ``image uint8 (H, W, 3) -> action (3,)``
(``python -m dreamjax collect --policy P.npz`` builds it with ``dreamjax.robot``), and
a driven collection runs in one process.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import multiprocessing as mp
import os
import time

import numpy as np
from tqdm import tqdm

from dreamjax import actions as A
from dreamjax import data
from dreamjax.world import office

# Straight driving runs (``straight_fraction``): default mean length in steps
# (``straight_run``), largest turn per rotation (deg) and the range of d_v (cm).
STRAIGHT_RUN = 5.0
STRAIGHT_TURN_DEG = 3.0
STRAIGHT_DV_CM = (15.0, 20.0)


@dataclasses.dataclass(frozen=True)
class CollectConfig:
    """Settings of one collection; all of them except ``episodes`` fix its content."""

    episodes: int = 400
    steps: int = 100
    seed: int = 0
    image_size: int = 64
    targets: tuple[str, ...] = office.SEEN_TARGETS
    obstacle: bool = False
    obstacle_share: float = 1.0  # with ``obstacle``: the share of episodes with the pipe, in [0, 1]
    actuation_noise: float = 0.0
    near_fraction: float = 0.8
    far_fraction: float = 0.0  # episodes that start far_gap from the target, facing it
    far_gap: tuple[float, float] = office.FAR_GAP  # m, (lo, hi) of the far starts' edge gap
    smooth: float = 0.0  # AR(1) correlation of successive random actions, in [0, 1)
    straight_fraction: float = 0.0  # share of the steps spent in straight driving runs, in [0, 1)
    straight_run: float = STRAIGHT_RUN  # mean length of a straight run in steps, >= 1
    segmentation: bool = False  # also record class masks (occupancy baseline, Table VIII)
    policy: str = ""  # an exported policy (.npz) that drives the episodes (a second round), "" for none
    policy_share: float = 0.7  # with ``policy``: the probability of its action at each step

    def __post_init__(self):
        if self.episodes < 1 or self.steps < 1:
            raise ValueError(f"episodes and steps must be >= 1, got {self.episodes} and {self.steps}")
        data.check_image_size(self.image_size, "--image-size")
        if not 0.0 <= self.smooth < 1.0:
            raise ValueError(f"smooth must be in [0, 1), got {self.smooth}")
        if not 0.0 <= self.straight_fraction < 1.0:
            raise ValueError(f"straight_fraction must be in [0, 1), got {self.straight_fraction}")
        if self.straight_run < 1.0:
            raise ValueError(f"straight_run must be >= 1 step, got {self.straight_run}")
        if not (0.0 <= self.near_fraction <= 1.0 and 0.0 <= self.far_fraction <= 1.0
                and self.near_fraction + self.far_fraction <= 1.0):
            raise ValueError(f"near_fraction and far_fraction must be in [0, 1] with a sum of at most 1, "
                             f"got {self.near_fraction} and {self.far_fraction}")
        if not 0.0 <= self.obstacle_share <= 1.0:
            raise ValueError(f"obstacle_share must be in [0, 1], got {self.obstacle_share}")
        if not 0.0 <= self.policy_share <= 1.0:
            raise ValueError(f"policy_share must be in [0, 1], got {self.policy_share}")
        if len(self.far_gap) != 2 or not 0.0 <= self.far_gap[0] < self.far_gap[1]:
            raise ValueError(f"far_gap must be two distances 0 <= lo < hi in metres, got {list(self.far_gap)}")

    def content_settings(self) -> dict:
        d = dataclasses.asdict(self)
        d.pop("episodes")
        d["targets"] = list(self.targets)
        d["far_gap"] = list(self.far_gap)
        return d


def random_actions(rng: np.random.Generator, steps: int, smooth: float = 0.0,
                   straight: float = 0.0, run: float = STRAIGHT_RUN) -> np.ndarray:
    """(steps, 3) float32 random actions, uniform within the bounds.

    With ``smooth`` = rho > 0, successive actions are correlated: a Gaussian AR(1)
    process z_t = rho z_t-1 + sqrt(1 - rho^2) e_t mapped through the normal CDF, so
    each action is still uniform within the bounds marginally.

    With ``straight`` = q > 0, a two-state Markov chain (leave a run with probability
    1 / ``run``, enter one with q / ((1 - q) ``run``), so a share q of the steps lies
    in runs of mean length ``run``) replaces the actions inside runs by near-straight
    driving: both turns uniform in +-STRAIGHT_TURN_DEG, d_v uniform in STRAIGHT_DV_CM. The
    first state is drawn from the chain's stationary law. With q = 0 no further
    random numbers are drawn, so earlier recordings are unchanged.
    """
    if smooth <= 0:
        u = rng.uniform(size=(steps, 3))
    else:
        z = np.empty((steps, 3))
        z[0] = rng.normal(size=3)
        e = rng.normal(size=(steps, 3))
        for t in range(1, steps):
            z[t] = smooth * z[t - 1] + np.sqrt(1 - smooth**2) * e[t]
        u = 0.5 * (1.0 + np.vectorize(math.erf)(z / np.sqrt(2.0)))
    acts = A.LOW + u * (A.HIGH - A.LOW)
    if straight > 0:
        leave, enter = 1.0 / run, straight / ((1.0 - straight) * run)
        flips, drive = rng.uniform(size=steps), rng.uniform(size=(steps, 3))
        on = np.empty(steps, dtype=bool)
        on[0] = flips[0] < straight
        for t in range(1, steps):
            on[t] = flips[t] >= leave if on[t - 1] else flips[t] < enter
        lo = np.array([-STRAIGHT_TURN_DEG, STRAIGHT_DV_CM[0], -STRAIGHT_TURN_DEG])
        hi = np.array([STRAIGHT_TURN_DEG, STRAIGHT_DV_CM[1], STRAIGHT_TURN_DEG])
        acts[on] = lo + drive[on] * (hi - lo)
    return acts.astype(np.float32)


def record_episode(world: office.OfficeWorld, cfg: CollectConfig, index: int, driver=None) -> dict:
    """Record episode ``index``: a reset then ``cfg.steps`` random actions; with
    ``driver`` (``image -> action``), each step the driver's action on the current frame
    with probability ``cfg.policy_share`` (checked: finite, within the bounds), else the
    random one. In the obstacle world a share ``cfg.obstacle_share`` of the episodes has
    the pipe, drawn from a stream of its own: the others start as they would with it."""
    seeds = np.random.SeedSequence([cfg.seed, index])
    rng = np.random.default_rng(seeds)
    u = rng.uniform()
    gap = (office.NEAR_GAP if u < cfg.near_fraction
           else cfg.far_gap if u < cfg.near_fraction + cfg.far_fraction else None)
    pipe = cfg.obstacle_share >= 1.0 or np.random.default_rng(seeds.spawn(1)[0]).uniform() < cfg.obstacle_share
    obs = world.reset(rng, gap=gap, pipe=pipe)
    acts = random_actions(rng, cfg.steps, cfg.smooth, cfg.straight_fraction, cfg.straight_run)
    driven = rng.uniform(size=cfg.steps) < cfg.policy_share if driver is not None else np.zeros(cfg.steps, bool)
    images, poses, goal, classes = [obs.image], [obs.pose], [obs.goal], [obs.classes]
    for t in range(cfg.steps):
        if driven[t]:
            acts[t] = A.check(np.asarray(driver(obs.image), np.float32), f"{cfg.policy}: the driver's action at "
                                                                         f"episode {index}, step {t}")
        obs = world.step(acts[t])
        images.append(obs.image)
        poses.append(obs.pose)
        goal.append(obs.goal)
        classes.append(obs.classes)
    extra = {"segmentation": np.stack(classes)} if cfg.segmentation else {}
    return {
        **extra,
        "images": np.stack(images),
        "actions": acts,
        "poses": np.stack(poses).astype(np.float32),
        "goal": np.array(goal, dtype=bool),
        "target_xy": obs.target_xy.astype(np.float32),
        "target_id": np.int32(obs.target_id),
    }


def _make_world(cfg: CollectConfig) -> office.OfficeWorld:
    return office.OfficeWorld(cfg.image_size, cfg.targets, cfg.obstacle, cfg.actuation_noise, cfg.segmentation)


_WORKER: dict = {}


def _worker_init(cfg: CollectConfig, root: str):
    _WORKER["world"] = _make_world(cfg)
    _WORKER["cfg"], _WORKER["root"] = cfg, root


def _worker_record(index: int) -> int:
    ep = record_episode(_WORKER["world"], _WORKER["cfg"], index)
    data.write_episode(data.episode_path(_WORKER["root"], index), ep)
    return int(ep["actions"].shape[0]) + 1


def _manifest(cfg: CollectConfig, world: office.OfficeWorld, complete: bool, **extra) -> dict:
    return {
        "schema_version": data.SCHEMA_VERSION,
        "source": "pybullet-office",
        "created_by": "dreamjax collect",
        "complete": complete,
        "episodes": cfg.episodes,
        "image_size": [cfg.image_size, cfg.image_size],
        "action_bounds": A.bounds(),
        "target_names": list(cfg.targets),
        **({"segmentation_classes": list(office.CLASSES)} if cfg.segmentation else {}),
        "settings": cfg.content_settings(),
        "world": world.layout(),
        **extra,
    }


def _sha256(path: str) -> str:
    with open(path, "rb") as f:
        return hashlib.sha256(f.read()).hexdigest()


def _check_resumable(root: str, cfg: CollectConfig):
    """Refuse to mix settings: an existing manifest must describe the same content."""
    path = os.path.join(root, data.MANIFEST)
    if not os.path.exists(path):
        if os.path.isdir(root) and any(n.startswith("episode_") for n in os.listdir(root)):
            raise data.RecordingError(f"{root} holds episode files but no manifest; use another --out")
        return
    try:
        with open(path) as f:
            old = json.load(f)["settings"]
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise data.RecordingError(f"{path}: cannot resume, unreadable manifest ({e}); use another --out") from None
    new, default = cfg.content_settings(), CollectConfig().content_settings()
    old = {k: old.get(k, default[k]) for k in new}  # settings added since keep their defaults
    diff = {k: (old[k], v) for k, v in new.items() if old[k] != v}
    if diff:
        lines = ", ".join(f"{k}: {a!r} on disk vs {b!r} now" for k, (a, b) in diff.items())
        raise data.RecordingError(f"{root} was recorded with other settings ({lines}); use another --out")


def collect(root: str, cfg: CollectConfig, workers: int | None = None, progress: bool = True,
            driver=None) -> dict:
    """Record ``cfg.episodes`` episodes into ``root``, keeping valid episodes already
    there (resume). ``driver``: the policy of ``cfg.policy`` as ``image -> action``
    (required exactly when ``cfg.policy`` is set). Returns the final manifest."""
    if bool(cfg.policy) != (driver is not None):
        raise ValueError("a driver is needed exactly when the collection names a policy "
                         f"(policy={cfg.policy!r}, driver {'given' if driver is not None else 'missing'})")
    _check_resumable(root, cfg)
    world = _make_world(cfg)  # before the folder: an unknown target leaves nothing behind
    os.makedirs(root, exist_ok=True)
    size = (cfg.image_size, cfg.image_size)
    todo = []
    for i in range(cfg.episodes):
        path = data.episode_path(root, i)
        if os.path.exists(path):
            try:
                data.validate_episode(path, size, len(cfg.targets))
                continue
            except data.RecordingError as e:
                print(f"re-recording a damaged episode: {e}")
        todo.append(i)
    driven = {"policy_sha256": _sha256(cfg.policy)} if cfg.policy else {}
    data.write_json(os.path.join(root, data.MANIFEST), _manifest(cfg, world, complete=False, **driven))
    frames_per_episode = cfg.steps + 1
    workers = 1 if driver is not None else max(1, min(workers or os.cpu_count() or 1, len(todo) or 1))
    t0 = time.perf_counter()
    bar = tqdm(total=len(todo) * frames_per_episode, unit="frame", desc=f"collect {root}", disable=not progress,
               initial=0, dynamic_ncols=True)
    if cfg.episodes - len(todo):
        bar.write(f"resuming: {cfg.episodes - len(todo)} of {cfg.episodes} episodes already recorded")
    try:
        if workers == 1:
            for i in todo:
                ep = record_episode(world, cfg, i, driver)
                data.write_episode(data.episode_path(root, i), ep)
                bar.update(frames_per_episode)
        else:
            ctx = mp.get_context("spawn")
            with ctx.Pool(workers, initializer=_worker_init, initargs=(cfg, root)) as pool:
                for n in pool.imap_unordered(_worker_record, todo):
                    bar.update(n)
    finally:
        bar.close()
    elapsed = time.perf_counter() - t0
    world.close()
    goal = [np.load(data.episode_path(root, i))["goal"] for i in range(cfg.episodes)]
    n_frames = int(sum(len(g) for g in goal))
    rate = len(todo) * frames_per_episode / elapsed if todo and elapsed > 0 else None
    stats = {
        "frames": n_frames,
        "pairs": n_frames - cfg.episodes,
        "goal_frames": int(sum(int(g.sum()) for g in goal)),
        "goal_fraction": float(sum(int(g.sum()) for g in goal) / n_frames),
        "episodes_with_goal": int(sum(bool(g.any()) for g in goal)),
        "frames_per_s_last_run": rate,
        "workers": workers,
    }
    manifest = _manifest(cfg, world, complete=True, stats=stats, **driven)
    data.write_json(os.path.join(root, data.MANIFEST), manifest)
    return manifest
