"""Training the dreaming model (paper Section 4, Eqs. 1, 3, 4; Appendix A training).

    L = L_VAE + lambda L_f,  lambda = 0.5                                   # Eq. (4)
    L_VAE = ||Dec(s_t) - I_t||^2 + beta KL(N(mu, sigma) || N(0, 1)),  s_t ~ N(mu, sigma)   # Eq. (1)
    L_f = ||f(s_t, a_t) - Enc(I_t+1)||^2 + ||Dec(f(s_t, a_t)) - I_t+1||^2   # Eq. (3)

Squared errors are summed over pixels / state entries and averaged over the batch;
pixels are in [0, 1]. The KL term is weighted by ``train.kl_weight`` (beta, default
0.1): with beta = 1 the summed squared error in [0, 1] units amounts to a decoder
noise of sigma = 0.71, far above the pixel spread, and measured here the state then
carried only ~25 nats and decoded to blurs (recon MSE 0.0083 after 20 epochs on 5,000
actions).
The target Enc(I_t+1) is its mean mu, without gradient by default
(``train.stop_grad_target``). The goal detector R is trained alongside on the goal
labels of I_t+1, on both Enc(I_t+1) and f(s_t, a_t) (the states it will see in a
dream), with a class-weighted logistic loss for the rare positives; its loss does
not shape the state (stop-gradient). Variant ``standard_reward`` instead trains its
CNN as the goal classifier and a transition with L2 on the frozen features;
``imagenet`` and ``occupancy`` do the same on fixed states (a user-supplied CNN's
features; an occupancy grid of segmentation masks). ``tsd`` (Fig. 8) trains on
batches with an equal share of every target, each share decoded by its target's
decoder, so every decoder learns at every step (one-target batches gave each decoder
one step in seven and, measured here, D2 0.390 against conv's 0.288).

``train.transition_epochs`` n > 0 (beyond the paper) adds n epochs after the joint
ones in which only the transition (F and G) learns, the encoder, decoder, R and P held
where the joint epochs left them (``losses.transition_only``), on the state terms alone
(``losses.state_terms``), stepping from each frame's posterior under the frozen encoder,
computed once (``losses.transition_only_loss``; in these epochs the training metrics
are those terms and ``loss`` their weighted sum). In the joint loss the decoded image's error and the heads' terms
outweigh the state's error many times over (on ``runs/fvs_gsvpsc``'s validation pairs,
weighted: 93 for the image, 103 and 74 for P's position and in-view terms, 12 for R's,
against 3.3 for the one-step state), and f matched what they read, not the encoder's
state: D1 1.09. Fitted to the frozen encodings' state error alone, f reached D1 0.79
(docs/model.md).

The loss itself, a sum of named terms, and what each optional term needs are in
``dream/losses.py``; the batch augmentations in ``dream/augment.py``.

Shell: a run folder with ``config.json``, ``metrics.json``, an Orbax checkpoint per
epoch and ``state.json`` naming the last good one; ``--resume`` continues from it
and ends with the same parameters as an uninterrupted run.
"""

from __future__ import annotations

import dataclasses
import math
import os
import time
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax
from tqdm import tqdm

from dreamjax.rng import make_key
from dreamjax import config as C
from dreamjax import data, runs
from dreamjax.dream import augment, losses
from dreamjax.model import pretrained
from dreamjax.model.dreaming import TARGET_SCALE_M, DreamingModel, ModelConfig, occupancy_images
from dreamjax.sharding import split_leading
from dreamjax import geometry


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    epochs: int = 20
    batch: int = 64
    lr: float = 1e-3
    lr_decay_every: int = 10  # epochs
    lr_decay: float = 0.1
    future_weight: float = 0.5  # lambda of Eq. (4)
    kl_weight: float = 0.1  # beta on KL; 0.1 = a decoder noise sigma of ~0.22, the pixel std
    stop_grad_target: bool = True
    goal_pos_weight: float = 0.0  # 0: (1 - p) / p from the training goal fraction
    val_fraction: float = 0.1
    rollout_steps: int = 1  # k > 1: also train f and R on k-step open-loop predictions (beyond the paper)
    goal_shapes_dream: bool = False  # True: R's loss on predicted states also trains f and Enc (beyond the paper)
    goal_weight: float = 1.0  # the weight of R's losses in the total (beyond the paper, which gives none)
    target_weight: float = 0.0  # w > 0: target pixels count 1 + w times in the reconstructions (beyond the paper)
    future_trains_decoder: bool = True  # False: Dec(f)'s error trains f, G and Enc but not Dec (beyond the paper)
    future_trains_encoder: bool = True  # False: the transition's terms train f and G but not Enc (beyond the paper)
    bootstrap: bool = False  # model.ensemble > 1: each member's transition sees its own resample (beyond the paper)
    clip_norm: float = 0.0  # c > 0: clip each step's gradient to global norm c (beyond the paper)
    target_pos_weight: float = 0.0  # w > 0: train P, the target's position from encoded and dreamed states (beyond)
    target_view_weight: float = 0.0  # w > 0: P also tells whether the target is in view, on every frame (beyond)
    mirror: bool = False  # True: reflect a random half of each training batch left-right (beyond the paper)
    shift: int = 0  # n > 0: translate each training window by up to n pixels along each axis (beyond the paper)
    recolour: float = 0.0  # p > 0: repaint the target of a share p of the training windows (beyond the paper)
    recolour_saturation: float = 0.0  # s > 0: the repainting also scales the colour's saturation by U(1 - s, 1 + s)
    recolour_flat: float = 0.0  # f > 0: a share f of the repainted windows get one flat, shaded colour instead
    still_weight: float = 0.0  # w > 0: f(s, no motion) = s, w ||f(s, 0) - s||^2 on encoded states (beyond the paper)
    compose_weight: float = 0.0  # w > 0: f(s_t, a_t then a_t+1) = Enc(I_t+2), pose input (beyond the paper)
    transition_epochs: int = 0  # n > 0: n more epochs after ``epochs`` fitting f alone to the states (beyond)

    def __post_init__(self):
        for name, low in (("epochs", 1), ("batch", 1), ("lr_decay_every", 1), ("transition_epochs", 0),
                          ("rollout_steps", 1), ("shift", 0)):
            if getattr(self, name) < low:
                raise ValueError(f"train.{name} must be >= {low}, got {getattr(self, name)}")
        if not self.lr > 0 or not 0 < self.lr_decay <= 1:
            raise ValueError(f"train.lr must be > 0 and train.lr_decay in (0, 1], got {self.lr} and {self.lr_decay}")
        if not 0 <= self.recolour <= 1:
            raise ValueError(f"train.recolour must be in [0, 1], got {self.recolour}")
        for name in ("recolour_saturation", "recolour_flat"):
            if not 0 <= getattr(self, name) <= 1:
                raise ValueError(f"train.{name} must be in [0, 1], got {getattr(self, name)}")
            if getattr(self, name) and not self.recolour:
                raise ValueError(f"train.{name}={getattr(self, name)} changes repainted targets: "
                                 f"it needs train.recolour > 0")
        if not 0 <= self.val_fraction < 1:
            raise ValueError(f"train.val_fraction must be in [0, 1), got {self.val_fraction}")
        for name in ("future_weight", "kl_weight", "goal_pos_weight", "goal_weight", "target_weight", "clip_norm",
                     "target_pos_weight", "target_view_weight", "still_weight", "compose_weight"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"train.{name} must be >= 0, got {getattr(self, name)}")


@dataclasses.dataclass(frozen=True)
class DreamConfig:
    """``python -m dreamjax train-model``: the model, its training, the seed, the
    recording ``data``; ``recipe`` names the recipe the fields were resolved from
    (``dreamjax.recipes``; "" for none: the paper's defaults)."""

    model: ModelConfig = ModelConfig()
    train: TrainConfig = TrainConfig()
    seed: int = 0
    data: str = ""
    recipe: str = ""


DIVERGED = 1000.0  # a step loss this many times the first epoch's mean stops the run, as a NaN does
INIT_STREAM = 2**31 - 1  # fold_in index of the initialisation key; epochs use 0, 1, ...
BOOTSTRAP_STREAM = 3  # SeedSequence entry of the bootstrap counts


class TrainingError(runs.RunError):
    """Training cannot go on (NaN loss, bad run folder, a need the config or recording does not meet)."""


def make_optimizer(tc: TrainConfig, steps_per_epoch: int):
    """Adam with lr x lr_decay every lr_decay_every epochs (Appendix A), after clipping
    the gradient's global norm to ``clip_norm`` when that is > 0."""
    schedule = optax.exponential_decay(tc.lr, tc.lr_decay_every * steps_per_epoch, tc.lr_decay, staircase=True)
    adam = optax.adam(schedule)
    return (optax.chain(optax.clip_by_global_norm(tc.clip_norm), adam) if tc.clip_norm > 0 else adam), schedule


class Steps(NamedTuple):
    """The jitted steps of :func:`make_steps`."""

    train: Callable  # (params, opt_state, key, batch, pos_weight, target, member_w, rel, frozen)
    eval: Callable  # (params, key, batch, pos_weight, target, rel) -> metrics
    transition: Callable  # (params, opt_state, key, states, pos_weight, member_w)
    # train and transition return (params, opt_state, metrics)


def make_steps(model: DreamingModel, tc: TrainConfig, optimizer) -> Steps:
    """Jitted steps. ``train(..., frozen=True)`` updates the transition's parameters only
    (the others get neither gradient nor Adam's update); ``transition`` does the same
    from the frozen encoder's cached posteriors (:func:`losses.transition_only_loss`),
    without the encoder and decoder passes."""

    def apply(params, opt_state, grads, frozen):
        updates, opt_state = optimizer.update(grads, opt_state, params)
        if frozen:
            updates = {k: v if k == "transition" else jax.tree_util.tree_map(jnp.zeros_like, v)
                       for k, v in updates.items()}
        return optax.apply_updates(params, updates), opt_state

    def train_step(params, opt_state, key, batch, pos_weight, target, member_w=None, rel=None, frozen=False):
        batch, rel = split_leading((batch, rel))  # the batch over all local devices
        if tc.recolour:
            batch = augment.recolour_batch(jax.random.fold_in(key, 3), batch, tc.recolour, tc.recolour_saturation,
                                           tc.recolour_flat)
        if tc.mirror:
            batch, rel = augment.mirror_batch(jax.random.fold_in(key, 1), batch, rel)
        if tc.shift:
            batch = augment.shift_batch(jax.random.fold_in(key, 2), batch, tc.shift)

        def loss(p):
            total, named = losses.joint_loss(model, tc, losses.transition_only(p, params) if frozen else p, key, batch,
                                             pos_weight, target, member_w, rel)
            return (losses.state_terms(tc, named) if frozen else total), named

        (_, metrics), grads = jax.value_and_grad(loss, has_aux=True)(params)
        return (*apply(params, opt_state, grads, frozen), metrics)

    def transition_step(params, opt_state, key, states, pos_weight, member_w=None):
        states = split_leading(states)

        def loss(p):
            return losses.transition_only_loss(model, tc, {**params, "transition": p}, key, states, pos_weight,
                                               member_w)

        (_, metrics), grad = jax.value_and_grad(loss, has_aux=True)(params["transition"])
        grads = {k: grad if k == "transition" else jax.tree_util.tree_map(jnp.zeros_like, v) for k, v in params.items()}
        return (*apply(params, opt_state, grads, True), metrics)

    def eval_step(params, key, batch, pos_weight, target, rel=None):
        return losses.joint_loss(model, tc, params, key, batch, pos_weight, target, rel=rel)[1]

    return Steps(jax.jit(train_step, static_argnames="frozen"), jax.jit(eval_step), jax.jit(transition_step))


def caches_states(cfg: DreamConfig) -> bool:
    """Whether the transition-only epochs step from cached posteriors: the encoder is
    frozen then, so each frame's posterior is computed once; not where the batch's
    images change per step (``train.mirror``, ``train.shift``), for tsd's target
    batches or for e2c's loss. ``train.recolour`` repaints targets for the encoder's
    sake: the transition-only epochs fit f to the recorded colours' states."""
    return not (cfg.train.mirror or cfg.train.shift or cfg.model.variant in ("tsd", "e2c"))


# -- the shell: the run folder ------------------------------------------------------
def load_run_config(run: str) -> tuple[DreamConfig, dict]:
    """(config, state.json) of a trained run folder."""
    cfg_path, state_path = os.path.join(run, "config.json"), os.path.join(run, "state.json")
    for p in (cfg_path, state_path):
        if not os.path.isfile(p):
            raise TrainingError(f"{p} not found: is {run} a train-model output folder (and did it finish an epoch)?")
    try:
        return C.from_dict(DreamConfig, runs.read_json(cfg_path)["config"]), runs.read_json(state_path)
    except (ValueError, KeyError, TypeError) as e:
        raise TrainingError(f"{run}: unreadable run files ({e})") from None


def model_digest(run: str) -> str:
    """``runs.checkpoint_digest`` of a trained run's last good checkpoint (the one
    state.json names): the same for a byte-identical copy or a moved folder, different
    for any other training. Policies record it to find and check their model."""
    _, state = load_run_config(run)
    return runs.checkpoint_digest(os.path.join(run, state["checkpoint"]))


def load_run(run: str):
    """(model, params, config) of a trained run folder, from its last good checkpoint."""
    cfg, state = load_run_config(run)
    model = DreamingModel(cfg.model)
    params_like = jax.eval_shape(model.init, make_key(0))
    params = runs.restore_checkpoint(os.path.join(run, state["checkpoint"]), params_like)["params"]
    return model, params, cfg


def target_labels(rec: data.Recording, frames) -> np.ndarray:
    """P's labels at ``frames`` (any shape), float32 (*frames.shape, 3): the target's
    (forward, left) offset in the robot's frame in units of TARGET_SCALE_M (the
    bearing of geometry.bearing is atan2(left, forward)), and 1 where the target lies
    within the camera's field of view (geometry.FOV_DEG), else 0: where it is out of
    view a frame cannot tell where it is, and P's loss leaves that frame out."""
    frames = np.asarray(frames)
    pose, d = rec.poses[frames], rec.target_xy[frames] - rec.poses[frames][..., :2]
    c, s = np.cos(pose[..., 2]), np.sin(pose[..., 2])
    fwd, left = c * d[..., 0] + s * d[..., 1], c * d[..., 1] - s * d[..., 0]
    seen = geometry.in_view(np.arctan2(left, fwd))
    return np.stack([fwd / TARGET_SCALE_M, left / TARGET_SCALE_M, seen], -1).astype(np.float32)


def _rel(rec: data.Recording, cfg: DreamConfig, idx):
    """P's labels for the pairs ``idx`` (B,) at t..t+k, (B, k+1, 3); None
    without ``train.target_pos_weight``."""
    if not cfg.train.target_pos_weight:
        return None
    return target_labels(rec, rec.pair_frame[idx][:, None] + np.arange(cfg.train.rollout_steps + 1))


def _batches(rec: data.Recording, cfg: DreamConfig, epoch: int, drop_last: bool):
    """(target, pair indices or None, batch) for one epoch. tsd: training batches
    (``drop_last``) hold an equal share of every target, each decoded by its own
    decoder in one pass; validation batches hold one target each."""
    seed = int(np.random.SeedSequence([cfg.seed, epoch]).generate_state(1)[0])
    k = cfg.train.rollout_steps
    if cfg.model.variant == "tsd" and drop_last:
        n_targets = len(np.unique(rec.target_id[rec.target_id >= 0]))
        for t, b in rec.grouped_batches(max(1, cfg.train.batch // n_targets), seed=seed, k=k):
            yield t, None, b
    elif cfg.model.variant == "tsd":
        for t, b in rec.target_batches(cfg.train.batch, seed=seed, drop_last=drop_last, k=k):
            yield t, None, b
    else:
        for idx in rec.batch_indices(cfg.train.batch, seed=seed, drop_last=drop_last, k=k):
            yield 0, idx, rec.pairs(idx, k)


def bootstrap_counts(cfg: DreamConfig, num_pairs: int) -> np.ndarray:
    """``train.bootstrap``: how often each ensemble member draws each training pair in
    its bootstrap resample (Efron 1979), (K, num_pairs) float32, Poisson(1) counts
    fixed by the seed. A member's transition and goal losses weigh a pair by its
    count, so members fit different resamples and disagree most where the data are
    thin (bootstrapped ensembles, Osband et al. 2016; Chua et al. 2018)."""
    rng = np.random.default_rng(np.random.SeedSequence([cfg.seed, BOOTSTRAP_STREAM]))
    return rng.poisson(1.0, (cfg.model.ensemble, num_pairs)).astype(np.float32)


def _mean(ms):
    return {k: float(np.mean([m[k] for m in ms])) for k in ms[0]} if ms else {}


def check_needs(cfg: DreamConfig, rec: data.Recording | None = None) -> None:
    """``losses.check_needs`` as a TrainingError: the field of the first active term
    whose need the config (or, given, the recording) does not meet."""
    try:
        losses.check_needs(cfg, rec)
    except ValueError as e:
        raise TrainingError(str(e)) from None


def prepare(cfg: DreamConfig, rec: data.Recording) -> DreamConfig:
    """Fill data-dependent fields (image size, target count) and check the recording fits."""
    size = rec.image_size
    if not 0 <= cfg.train.shift < size[0] // 2:
        raise TrainingError(f"train.shift must be in [0, {size[0] // 2}) pixels for {size[0]}x{size[0]} frames, "
                            f"got {cfg.train.shift}")
    check_needs(cfg, rec)
    if cfg.train.target_pos_weight:
        cfg = dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, target_head=True,
                                                                 target_view=cfg.train.target_view_weight > 0))
    if size[0] != size[1]:
        raise TrainingError(f"{rec.root}: images are {size[1]}x{size[0]}; the model needs square frames")
    model = cfg.model
    if model.image_size != size[0]:
        model = dataclasses.replace(model, image_size=size[0])
    if model.variant == "occupancy":
        model = dataclasses.replace(model, state_channels=3)
    if model.variant == "imagenet":
        params, _, _, _ = pretrained.load_features(model.features)
        channels = params[f"conv_{len(params) - 1}"]["kernel"].shape[-1]
        model = dataclasses.replace(model, state_channels=int(channels))
    if model.variant == "tsd":
        names = rec.manifest.get("target_names")
        if not names or (rec.target_id < 0).any():
            raise TrainingError(f"{rec.root}: the tsd model needs target ids (target_names and target_id)")
        model = dataclasses.replace(model, num_targets=len(names))
    return dataclasses.replace(cfg, model=model)


def model_inputs(rec: data.Recording, model_cfg: ModelConfig) -> data.Recording:
    """The recording as the model sees it: for ``occupancy`` the images are replaced by
    occupancy images built from the recorded segmentation masks."""
    if model_cfg.variant != "occupancy":
        return rec
    return dataclasses.replace(rec, images=occupancy_images(_segmentation(rec, "the occupancy model")))


def with_target_mask(rec: data.Recording) -> data.Recording:
    """The recording with a fourth image channel, 255 on the target's pixels (from
    its segmentation masks), for ``train.target_weight``: targets a few metres off
    cover a few dozen of the 4,096 pixels, so the summed squared error of Eq. (1)
    lets them vanish from the state."""
    classes = _segmentation(rec, "train.target_weight")
    names = rec.manifest.get("segmentation_classes", [])
    if "target" not in names:
        raise TrainingError(f"{rec.root}: manifest segmentation_classes {names} has no 'target' class")
    mask = (classes == names.index("target")) * np.uint8(255)
    return dataclasses.replace(rec, images=np.concatenate([rec.images, mask[..., None]], axis=-1))


def _segmentation(rec: data.Recording, who: str) -> np.ndarray:
    if rec.segmentation is None:
        raise TrainingError(f"{rec.root}: {who} needs segmentation masks; record with `collect --segmentation`")
    return rec.segmentation


def train(run: str, cfg: DreamConfig, resume: bool = False, progress: bool = True) -> dict:
    """Train the dreaming model on ``cfg.data`` into the folder ``run``; returns the
    metrics of the last epoch."""
    state_path = os.path.join(run, "state.json")
    if os.path.exists(state_path) and not resume:
        raise TrainingError(f"{run} already holds a run; pass --resume to continue it, or choose another --out")
    rec = model_inputs(data.load(cfg.data), cfg.model)
    check_needs(cfg, rec)
    if cfg.train.target_weight:
        rec = with_target_mask(rec)
    train_rec, val_rec = rec.split(cfg.train.val_fraction, seed=cfg.seed)
    if train_rec.num_pairs < cfg.train.batch:
        raise TrainingError(f"{cfg.data}: {train_rec.num_pairs} training pairs is fewer than train.batch="
                            f"{cfg.train.batch}")
    cfg = prepare(cfg, rec)
    model = DreamingModel(cfg.model)
    steps_per_epoch = sum(1 for _ in _batches(train_rec, cfg, 0, drop_last=True))
    counts = jnp.asarray(bootstrap_counts(cfg, train_rec.num_pairs)) if cfg.train.bootstrap else None
    optimizer, schedule = make_optimizer(cfg.train, steps_per_epoch)
    steps = make_steps(model, cfg.train, optimizer)
    key = make_key(cfg.seed)
    params = model.init(jax.random.fold_in(key, INIT_STREAM))
    opt_state = optimizer.init(params)
    p = float(train_rec.goal.mean())
    pos_weight = cfg.train.goal_pos_weight or float(np.clip((1 - p) / max(p, 1e-6), 1.0, 100.0))

    start, history = 0, []
    if resume and os.path.exists(state_path):
        saved_file = runs.read_json(os.path.join(run, "config.json"))
        saved = C.from_dict(DreamConfig, saved_file["config"])
        more = dataclasses.replace(saved, train=dataclasses.replace(
            saved.train, transition_epochs=cfg.train.transition_epochs))
        if more != cfg or cfg.train.transition_epochs < saved.train.transition_epochs:
            raise TrainingError(f"{run}: --resume with a different config than the run's config.json (only "
                                f"train.transition_epochs may grow, to add transition epochs to a trained run)")
        if saved != cfg:
            data.write_json(os.path.join(run, "config.json"), {**saved_file, "config": C.to_dict(cfg)})
        state = runs.read_json(state_path)
        restored = runs.restore_checkpoint(os.path.join(run, state["checkpoint"]), params, opt_state)
        params, opt_state, start = restored["params"], restored["opt_state"], state["epoch"]
        history = runs.read_json(os.path.join(run, "metrics.json"))["epochs"][:start]
    else:
        os.makedirs(run, exist_ok=True)
        data.write_json(os.path.join(run, "config.json"), {
            "config": C.to_dict(cfg), "param_shapes": {k: list(v) for k, v in runs.tree_shapes(params).items()},
            "pos_weight": pos_weight, "train_episodes": train_rec.episodes.tolist(),
            "val_episodes": val_rec.episodes.tolist()})

    total = cfg.train.epochs + cfg.train.transition_epochs
    log = runs.MetricLog(run, history, "epoch")
    cached = None  # from the first transition-only epoch on: the frozen encoder's posterior of every training frame
    for epoch in range(start, total):
        t0, ms, n_pairs = time.perf_counter(), [], 0
        frozen = epoch >= cfg.train.epochs
        if frozen and cached is None and caches_states(cfg):
            cached = dataclasses.replace(train_rec, images=losses.encode_frames(model, params, train_rec.images))
        first = history[0]["train"]["loss"] if history else math.inf  # the divergence guard's yardstick
        bar = tqdm(_batches(train_rec if cached is None else cached, cfg, epoch, drop_last=True),
                   total=steps_per_epoch, disable=not progress,
                   desc=f"epoch {epoch + 1}/{total}" + (" (transition only)" if frozen else ""), unit="batch",
                   dynamic_ncols=True)
        for step, (target, idx, batch) in enumerate(bar):
            k = jax.random.fold_in(jax.random.fold_in(key, epoch), step)
            member_w = None if counts is None else counts[:, idx]
            if cached is not None:  # batch: the windows' cached posteriors in place of their images
                out = steps.transition(params, opt_state, k, batch, pos_weight, member_w)
            else:
                out = steps.train(params, opt_state, k, batch, pos_weight, target, member_w,
                                  _rel(train_rec, cfg, idx), frozen=frozen)
            params_new, opt_state_new, m = out
            m = {name: float(v) for name, v in m.items()}
            if not math.isfinite(m["loss"]) or m["loss"] > DIVERGED * abs(first):
                bar.close()
                last = f"epoch {history[-1]['epoch']}" if history else "none yet"
                why = "" if not math.isfinite(m["loss"]) else \
                    f", over {DIVERGED:g} x the first epoch's mean {first:.4g}: the run diverged"
                raise TrainingError(
                    f"loss became {m['loss']:.4g} at epoch {epoch + 1}, step {step + 1}{why}; stopped. The last "
                    f"good checkpoint ({last}) is kept in {run}; try a lower train.lr")
            params, opt_state = params_new, opt_state_new
            ms.append(m)
            n_pairs += len(batch.action)
            bar.set_postfix({n: f"{v:.3g}" for n, v in m.items()}, refresh=False)
        train_s = time.perf_counter() - t0
        val = [steps.eval(params, jax.random.fold_in(key, 10**6 + i), b, pos_weight, t, _rel(val_rec, cfg, idx))
               for i, (t, idx, b) in enumerate(_batches(val_rec, cfg, 0, drop_last=False))] if val_rec.num_pairs else []
        entry = {"epoch": epoch + 1, "lr": float(schedule((epoch + 1) * steps_per_epoch - 1)),
                 "transition_only": frozen,
                 "train": _mean(ms), "val": _mean([{n: float(v) for n, v in m.items()} for m in val]),
                 "train_s": train_s, "pairs_per_s": n_pairs / train_s}
        history.append(entry)
        ckpt = runs.save_checkpoint(run, epoch + 1, params, opt_state)
        data.write_json(os.path.join(run, "metrics.json"), {"epochs": history})
        log.append([entry])
        data.write_json(state_path, {"epoch": epoch + 1, "checkpoint": os.path.relpath(ckpt, run)})
        runs.prune_checkpoints(run, keep=os.path.basename(ckpt))
        if progress:
            v = entry["val"].get("loss")
            tqdm.write(f"epoch {epoch + 1}: train loss {entry['train']['loss']:.4g}"
                       + (f", val loss {v:.4g}" if v is not None else "")
                       + f", {entry['pairs_per_s']:.0f} pairs/s")
    log.close()
    return history[-1] if history else {}
