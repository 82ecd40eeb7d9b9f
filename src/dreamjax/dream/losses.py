"""The dreaming model's loss as a sum of named terms (paper Eqs. 1, 3, 4, and the
optional terms beyond the paper), and what each optional term needs.

:func:`joint_loss` returns the named terms of a batch and their weighted sum
(:func:`term_weights`); :data:`TERMS` lists every optional term with the config field
that turns it on and its :data:`NEEDS` (a decoder, multi-step windows, poses,
segmentation masks, the target head, an ensemble), checked once by
:func:`check_needs` when the config is resolved and again with the recording.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from dreamjax import actions as A
from dreamjax import needs
from dreamjax.needs import Need, Term
from dreamjax.model.dreaming import DreamingModel


def _sse(x, y, w=1.0):
    """Sum of (pixel-weighted, w broadcasting to x) squared errors over all but the batch axis, (B,)."""
    return jnp.sum(w * (x - y) ** 2, axis=tuple(range(1, x.ndim)))


def split_mask(images, target_weight: float):
    """uint8 images (..., S, S, 3 or 4) -> (float RGB in [0, 1], pixel weights (..., S, S, 1)).
    A fourth channel (from :func:`with_target_mask`) marks target pixels, which weigh
    1 + ``target_weight``; without it every weight is 1."""
    x = images[..., :3].astype(jnp.float32) / 255.0
    if images.shape[-1] == 3:
        return x, jnp.ones(x.shape[:-1] + (1,), jnp.float32)
    return x, 1.0 + target_weight * (images[..., 3:] > 0).astype(jnp.float32)


def _weighted_bce(logit, label, pos_weight, w=1.0):
    """Class-weighted logistic loss, each example weighed by ``w`` (broadcast to (B,))."""
    label = label.astype(jnp.float32)
    return jnp.mean(w * (pos_weight * label * jax.nn.softplus(-logit) + (1 - label) * jax.nn.softplus(logit)))


def open_loop_targets(model: DreamingModel, params, batch):
    """Enc(I_t+2..t+k) of a k-step window ``batch``, held fixed: (B, k-1, *state)."""
    i_more = batch.more_images
    b, k1 = i_more.shape[:2]
    x, _ = split_mask(i_more.reshape(b * k1, *i_more.shape[2:]), 0.0)
    s = jax.lax.stop_gradient(model.state(params, x))
    return s.reshape(b, k1, *s.shape[1:])


def rollout_terms(model: DreamingModel, params, f, batch, pos_weight, shape: bool = False, member_w=None,
                  rel_more=None, targets=None):
    """Multi-step terms (``train.rollout_steps`` k > 1, beyond the paper's one-step
    Eq. 3): from the first predictions f (K, B, *state) (one per ensemble member),
    keep stepping open loop with a_t+1..t+k-1 and add, for each predicted state, its
    L2 distance to Enc(I_t+j) (held fixed) and the goal loss of R on it (labels
    goal_t+j), so that dreams stay on the encoder's states and R recognises goals in
    dreamed states. Means over the k-1 steps and the members. ``shape`` and
    ``member_w``: see :func:`member_goal_loss`. With ``rel_more`` (B, k-1, 3), P's
    labels at t+2..t+k, also the means of :func:`member_target_loss` (else 0, 0).
    ``targets``: :func:`open_loop_targets`, computed here when not given."""
    a_more, g_more = batch.more_actions, batch.more_goals
    b, k1 = a_more.shape[:2]
    targets = open_loop_targets(model, params, batch) if targets is None else targets
    rel = jnp.zeros((b, k1, 3)) if rel_more is None else rel_more

    def step(f, inp):
        a, target, label, r = inp
        f = model.step_members(params, f, a)
        pos = (0.0, 0.0) if rel_more is None else member_target_loss(model, params, f, r, member_w)
        return f, (member_state_loss(f, target, member_w),
                   member_goal_loss(model, params, f, label, pos_weight, shape, member_w), pos)

    xs = tuple(jnp.swapaxes(v, 0, 1) for v in (a_more, targets, g_more, rel))
    _, (state, goal, pos) = jax.lax.scan(step, f, xs, unroll=True)  # unrolled: one gradient sum per weight
    return state.mean(), goal.mean(), jax.tree_util.tree_map(jnp.mean, pos)


def member_target_loss(model: DreamingModel, params, f, rel, member_w=None):
    """``train.target_pos_weight`` and ``target_view_weight``: (mean over members and
    batch of v ||P(f_k) - o||^2, and of P's in-view logistic loss against v, 0 without
    ``model.target_view``), f (K, B, *state), rel (B, 3) = (offset o (2,), in view v)
    (:func:`target_labels`); the gradient reaches the states, so whatever produced them
    learns to keep the target."""
    w = 1.0 if member_w is None else member_w
    if model.cfg.target_view:
        pos, logits = jax.vmap(lambda x: model.target_read(params, x))(f)
        view = _weighted_bce(logits, rel[:, 2], 1.0, w)
    else:
        pos, view = jax.vmap(lambda x: model.target_position(params, x))(f), 0.0
    return jnp.mean(w * rel[:, 2] * jnp.sum((pos - rel[:, :2]) ** 2, axis=-1)), view


def member_state_loss(f, target, member_w=None):
    """Mean over members and batch of ||f_k - target||^2: f (K, B, *state); each
    member's examples weighed by ``member_w`` (K, B) when given."""
    sse = jax.vmap(_sse, in_axes=(0, None))(f, target)
    return jnp.mean((1.0 if member_w is None else member_w) * sse)


def first_steps(model: DreamingModel, tc, params, s_f, batch) -> dict:
    """The transition's predictions from the states s_f (B, *state), in one pass over
    their stacked batch: ``first`` f_k(s_f, a_t) always, ``still`` f_k(s_f, 0) with
    ``train.still_weight`` (from s_f held fixed) and ``compose`` f_k(s_f, a_t o a_t+1)
    with ``train.compose_weight``; each (K, B, *state). At batch 16 the transition's
    matmuls are bound by reading its weights, so one pass costs little more than one term."""
    inputs = {"first": (s_f, batch.action)}
    if tc.still_weight:
        inputs["still"] = (jax.lax.stop_gradient(s_f), jnp.zeros_like(batch.action))
    if tc.compose_weight:  # check_needs ensures the multi-step windows
        inputs["compose"] = (s_f, A.compose(batch.action, batch.more_actions[:, 0], jnp))
    states, acts = (jnp.concatenate(x) for x in zip(*inputs.values()))
    f = model.step_members(params, model.tile(states), acts)
    return dict(zip(inputs, jnp.split(f, len(inputs), axis=1)))


def still_loss(f, s, member_w=None):
    """``train.still_weight``: mean over members and batch of ||f_k(s, 0) - s||^2, the
    predictions f (K, B, *state) of :func:`first_steps` from states s (B, *state), held
    fixed. The office is static, so the action (0, 0, 0), which does not move the
    robot, leaves the next view as it is; random actions seldom come near it, and an
    unconstrained f moves the state as far under it as under full speed ahead
    (measured in docs/model.md)."""
    return member_state_loss(f, jax.lax.stop_gradient(s), member_w)


def compose_loss(f, target, member_w=None):
    """``train.compose_weight``: mean over members and batch of ||f_k(s_t, a_t o a_t+1)
    - Enc(I_t+2)||^2, the two recorded steps taken as one (``actions.compose``): f
    (K, B, *state) from :func:`first_steps`, the target Enc(I_t+2) (B, *state) held
    fixed (:func:`open_loop_targets`). For a model that reads the pose change
    (``model.action_input=pose``) this covers turns and moves up to twice one action's,
    where single random steps are rare: learners otherwise find, e.g., turning near 60
    degrees every step, under which the dream hallucinates goals (measured in
    docs/model.md)."""
    return member_state_loss(f, target, member_w)


def member_goal_loss(model: DreamingModel, params, f, label, pos_weight, shape: bool = False, member_w=None):
    """R's loss on every member's prediction f (K, B, *state), averaged (member k's
    examples weighed by ``member_w`` (K, B) when given, :func:`bootstrap_counts`). The
    predictions are held fixed unless ``shape`` (``train.goal_shapes_dream``): then
    the loss also trains the transition and the encoder to keep in the dream what
    tells goals apart, as reward heads shape the latent in PlaNet and Dreamer."""
    logits = jax.vmap(lambda x: model.goal_logit(params, x))(f if shape else jax.lax.stop_gradient(f))
    return _weighted_bce(logits, label, pos_weight, 1.0 if member_w is None else member_w)  # (K, B), label (B,)


def decode_batch(model: DreamingModel, params, s, target=None):
    """Dec of states s (n, B, *state) -> images (n, B, S, S, 3) in one decoder pass.
    For a tsd batch grouped by target (``target`` (G,), B = G * m, group g's rows
    decoded by decoder ``target[g]``) each group's rows of all n are decoded together."""
    n, b = s.shape[:2]
    if model.cfg.variant == "tsd" and jnp.ndim(target) == 1:
        g = target.shape[0]
        grouped = s.reshape(n, g, b // g, *s.shape[2:]).swapaxes(0, 1)  # (G, n, m, *state)
        out = model.decode_grouped(params, grouped.reshape(g, n * (b // g), *s.shape[2:]), target)
        return out.reshape(g, n, b // g, *out.shape[2:]).swapaxes(0, 1).reshape(n, b, *out.shape[2:])
    out = model.decode(params, s.reshape(n * b, *s.shape[2:]), target)
    return out.reshape(n, b, *out.shape[1:])


def joint_loss(model: DreamingModel, tc, params, key, batch, pos_weight, target=None, member_w=None,
               rel=None):
    """Eq. (4) plus the goal detector's loss, ``tc`` the TrainConfig. ``batch``: a :class:`data.Batch` with uint8
    images (B, S, S, 3 or 4); ``member_w`` (K, B) weighs each transition
    member's examples (``train.bootstrap``); ``rel`` (B, k+1, 3), P's labels at t..t+k
    (:func:`target_labels`), adds ``train.target_pos_weight`` times P's loss on Enc(I_t) and on
    every predicted state (and ``train.target_view_weight`` times its in-view loss).
    The loss is the weighted sum of the named terms that are active (:func:`weighted_sum`).
    Returns (loss, named losses)."""
    params = model.with_dense_transition(params)  # built once for the rollout's steps
    i_t, i_t1, g_t1 = batch.image, batch.next_image, batch.next_goal
    (x_t, w_t), (x_t1, w_t1) = split_mask(i_t, tc.target_weight), split_mask(i_t1, tc.target_weight)
    sg = jax.lax.stop_gradient
    mu, log_var = model.encode(params, x_t)
    mu1 = model.state(params, x_t1)
    if tc.stop_grad_target:
        mu1 = sg(mu1)
    if model.cfg.variant == "e2c":
        posterior = (mu, log_var, sample(mu, log_var, key))
        return e2c_loss(model, tc, params, batch, (x_t, x_t1), posterior, pos_weight)
    if not model.cfg.has_decoder:  # standard_reward, imagenet, occupancy
        s_f = sg(mu)
        first = first_steps(model, tc, params, s_f, batch)
        fk = first["first"]
        state = member_state_loss(fk, sg(mu1), member_w)
        goal = _weighted_bce(model.goal_logit(params, mu1), g_t1, pos_weight) + \
            member_goal_loss(model, params, fk, g_t1, pos_weight, tc.goal_shapes_dream, member_w)
        named = {"state": state, "goal": goal}
    else:
        s = sample(mu, log_var, key)
        s_f = s if tc.future_trains_encoder else sg(s)  # the state the transition's terms start from
        first = first_steps(model, tc, params, s_f, batch)
        fk = first["first"]
        f = fk.mean(axis=0)  # the ensemble's prediction (the single f for ensemble 1)
        if tc.future_trains_decoder:
            now, nxt = decode_batch(model, params, jnp.stack([s, f]), target)  # one decoder pass for both
        else:
            held = {**params, "decoder": sg(params["decoder"])}
            now, nxt = (decode_batch(model, p, x[None], target)[0] for p, x in ((params, s), (held, f)))
        recon = jnp.mean(_sse(now, x_t, w_t))
        future_recon = jnp.mean(_sse(nxt, x_t1, w_t1))
        kl = jnp.mean(0.5 * jnp.sum(mu**2 + jnp.exp(log_var) - 1.0 - log_var, axis=tuple(range(1, mu.ndim))))  # Eq. 1
        state = member_state_loss(fk, mu1, member_w)
        goal = _weighted_bce(model.goal_logit(params, sg(mu1)), g_t1, pos_weight) + \
            member_goal_loss(model, params, fk, g_t1, pos_weight, tc.goal_shapes_dream, member_w)
        named = {"recon": recon, "kl": kl, "state": state, "future_recon": future_recon, "goal": goal}
    targets = open_loop_targets(model, params, batch) if batch.more_images is not None else None
    more, rollout_pos = further_terms(model, tc, params, s_f, first, targets, batch, pos_weight, member_w,
                                      None if rel is None else rel[:, 2:])
    named.update(more)
    if rel is not None:
        parts = (member_target_loss(model, params, mu[None], rel[:, 0]),
                 member_target_loss(model, params, fk, rel[:, 1], member_w), rollout_pos)
        named["target_pos"] = sum(p[0] for p in parts)
        if model.cfg.target_view:
            named["target_view"] = sum(p[1] for p in parts)
    loss = weighted_sum(tc, named)
    return loss, {"loss": loss, **named}


def sample(mu, log_var, key):
    """s = mu + sigma * eps, eps ~ N(0, I), sigma = exp(log_var / 2): the state sampled from
    the encoder's posterior (Eq. 1, the reparameterisation trick)."""
    return mu + jnp.exp(0.5 * log_var) * jax.random.normal(key, mu.shape)


def further_terms(model: DreamingModel, tc, params, s_f, first, targets, batch, pos_weight, member_w=None,
                  rel_more=None):
    """The terms of the transition's predictions beyond the first step's: ``still``
    and ``compose`` from the predictions ``first`` of :func:`first_steps` from s_f, and
    with k-step windows the open-loop ``rollout_state`` and ``rollout_goal`` from the
    first predictions. ``targets``: Enc(I_t+2..t+k) (B, k-1, *state) or None. Returns
    (named terms, the rollout's target-head losses (:func:`rollout_terms`))."""
    named = {}
    if "still" in first:
        named["still"] = still_loss(first["still"], s_f, member_w)
    if "compose" in first:
        named["compose"] = compose_loss(first["compose"], targets[:, 0], member_w)
    rollout_pos = (0.0, 0.0)
    if targets is not None:
        named["rollout_state"], named["rollout_goal"], rollout_pos = rollout_terms(
            model, params, first["first"], batch, pos_weight, tc.goal_shapes_dream, member_w, rel_more, targets)
    return named, rollout_pos


def split_cached(states):
    """Cached encodings (..., 2C) ([mu | log_var], :func:`encode_frames`) -> (mu, log_var)."""
    c = states.shape[-1] // 2
    return states[..., :c], states[..., c:]


def encode_frames(model: DreamingModel, params, images, chunk: int = 256):
    """Every frame's posterior, for the transition-only epochs, whose encoder is frozen:
    uint8 images (N, S, S, 3 or 4) -> float32 [mu | log_var] (N, *state[:-1], 2C), as
    numpy, encoded ``chunk`` frames at a time."""
    enc = jax.jit(lambda p, x: jnp.concatenate(model.encode(p, split_mask(x, 0.0)[0]), axis=-1))
    return np.concatenate([np.asarray(enc(params, images[i : i + chunk])) for i in range(0, len(images), chunk)])


def transition_only_loss(model: DreamingModel, tc, params, key, states, pos_weight, member_w=None):
    """The loss of the transition-only epochs (:func:`state_terms`) from the frozen
    encoder's cached posteriors: ``states`` a :class:`data.Batch` whose image fields hold
    [mu | log_var] of each frame (:func:`encode_frames`) in place of the images. The same
    terms, with the same sampled state, as :func:`joint_loss` on the images, without its
    encoder and decoder passes. Returns (loss, named terms)."""
    params = model.with_dense_transition(params)
    mu, log_var = split_cached(states.image)
    s = sample(mu, log_var, key) if model.cfg.has_decoder else mu
    first = first_steps(model, tc, params, s, states)
    targets = None if states.more_images is None else split_cached(states.more_images)[0]
    named = {"state": member_state_loss(first["first"], split_cached(states.next_image)[0], member_w)}
    named.update(further_terms(model, tc, params, s, first, targets, states, pos_weight, member_w)[0])
    loss = state_terms(tc, named)
    return loss, {"loss": loss, **named}


def e2c_loss(model, tc, params, batch, images, posterior, pos_weight):
    """E2C's bound (Watter et al. 2015, Eq. 12): reconstructions of I_t from z_t and
    of I_t+1 from the predicted z^_t+1, KL(q(z_t) || N(0, 1)), and
    KL(Q^(z^_t+1) || q(z_t+1 | I_t+1)) with Q^ = N(A z_t + B u + o, A Sigma_t A^T),
    A, B, o computed at the sample z_t ~ q(z_t | I_t)."""
    a_t, g_t1 = batch.action, batch.next_goal
    x_t, x_t1 = images
    mu, log_var, z = posterior
    sg = jax.lax.stop_gradient
    z_hat, (v, r) = model.step_e2c(params, z, a_t)
    mu1, log_var1 = model.encode(params, x_t1)
    b = x_t.shape[0]
    both = model.decode(params, jnp.concatenate([z, z_hat]))
    recon, future_recon = jnp.mean(_sse(both[:b], x_t)), jnp.mean(_sse(both[b:], x_t1))
    kl = jnp.mean(0.5 * jnp.sum(mu**2 + jnp.exp(log_var) - 1.0 - log_var, axis=-1))
    # Predicted covariance C = A diag(s2) A^T, A = I + v r^T; only diag(C) and log det C are needed.
    s2, inv1 = jnp.exp(log_var), jnp.exp(-log_var1)
    rs2 = jnp.sum(r * s2 * r, axis=-1, keepdims=True)
    diag_c = s2 + 2.0 * v * r * s2 + v**2 * rs2
    logdet_c = jnp.sum(log_var, -1) + 2.0 * jnp.log(jnp.abs(1.0 + jnp.sum(r * v, -1)) + 1e-6)
    kl_t = 0.5 * (jnp.sum(diag_c * inv1 + (mu1 - z_hat) ** 2 * inv1 - 1.0 + log_var1, -1) - logdet_c)
    state = jnp.mean(kl_t)
    goal = _weighted_bce(model.goal_logit(params, sg(mu1)), g_t1, pos_weight) + \
        _weighted_bce(model.goal_logit(params, sg(z_hat)), g_t1, pos_weight)
    loss = recon + tc.kl_weight * kl + future_recon + tc.future_weight * state + tc.goal_weight * goal
    return loss, {"loss": loss, "recon": recon, "kl": kl, "state": state, "future_recon": future_recon,
                  "goal": goal}


def term_weights(tc) -> dict:
    """The weight of each named term of :func:`joint_loss` in the total (Eq. 4: lambda on
    the transition's terms; the rest beyond the paper)."""
    return {"recon": 1.0, "kl": tc.kl_weight, "state": tc.future_weight, "future_recon": tc.future_weight,
            "goal": tc.goal_weight, "still": tc.still_weight, "compose": tc.compose_weight,
            "rollout_state": tc.future_weight, "rollout_goal": tc.goal_weight,
            "target_pos": tc.target_pos_weight, "target_view": tc.target_view_weight}


STATE_TERMS = ("state", "rollout_state", "compose", "still")  # those comparing f's predictions with Enc


def weighted_sum(tc, named: dict, names=None):
    """sum_k w_k L_k over the named terms present (those of ``names`` only, when given)."""
    w = term_weights(tc)
    return sum(w[k] * v for k, v in named.items() if names is None or k in names)


def state_terms(tc, named: dict):
    """The loss of the transition-only epochs: of the named terms of :func:`joint_loss`
    only those that compare f's predictions with the encoder's states, each with its
    weight, lambda (state + rollout_state) + compose + still, without the decoded image
    and the heads' terms."""
    return weighted_sum(tc, named, STATE_TERMS)


def transition_only(params, trained):
    """``params`` with every subtree but ``"transition"`` from ``trained`` without
    gradient: the loss then reaches the transition alone (``train.transition_epochs``)."""
    return {k: v if k == "transition" else jax.lax.stop_gradient(trained[k]) for k, v in params.items()}


# -- what each optional term needs, checked in one place (dreamjax.needs) ---------------
def _has_segmentation(rec) -> bool:
    return "segmentation_classes" in rec.manifest and rec.segmentation is not None


def _variant(c, r) -> str:
    return f"model.variant={c.model.variant}"


NEEDS = {
    "decoder": Need("a model with a decoder trained by Eq. 4 (model.variant conv, linear or tsd)",
                    lambda c, r: c.model.has_decoder and c.model.variant != "e2c", _variant),
    "not e2c": Need("a variant other than e2c (its loss is E2C's bound)", lambda c, r: c.model.variant != "e2c",
                    _variant),
    "not tsd": Need("a variant other than tsd", lambda c, r: c.model.variant != "tsd", _variant),
    "windows": Need("multi-step windows (train.rollout_steps >= 2)", lambda c, r: c.train.rollout_steps >= 2,
                    lambda c, r: f"train.rollout_steps={c.train.rollout_steps}"),
    "pose input": Need("model.action_input=pose", lambda c, r: c.model.action_input == "pose",
                       lambda c, r: f"model.action_input={c.model.action_input}"),
    "target head": Need("the target head (train.target_pos_weight > 0)", lambda c, r: c.train.target_pos_weight > 0,
                        lambda c, r: f"train.target_pos_weight={c.train.target_pos_weight:g}"),
    "ensemble": Need("a transition ensemble (model.ensemble >= 2)", lambda c, r: c.model.ensemble >= 2,
                     lambda c, r: f"model.ensemble={c.model.ensemble}"),
    "fixed view": Need("no target head (train.shift moves the view but not P's target positions)",
                       lambda c, r: c.train.target_pos_weight == 0,
                       lambda c, r: f"train.target_pos_weight={c.train.target_pos_weight:g}"),
    "target masks": Need("the target masks of train.target_weight > 0", lambda c, r: c.train.target_weight > 0,
                         lambda c, r: f"train.target_weight={c.train.target_weight:g}"),
    "poses": Need("every frame's pose and target position (the recording's fields 'poses' and 'target_xy')",
                  lambda c, r: r.has_target_positions, later=True),
    "segmentation": Need("segmentation masks (record with `collect --segmentation`)",
                         lambda c, r: _has_segmentation(r), later=True),
}

TERMS = (
    Term("train.target_weight", ("decoder", "segmentation")),
    Term("train.future_trains_decoder", ("decoder",), on=lambda v: v is False),
    Term("train.future_trains_encoder", ("decoder",), on=lambda v: v is False),
    Term("train.rollout_steps", ("not e2c",), on=lambda k: k > 1),
    Term("train.still_weight", ("not e2c",)),
    Term("train.compose_weight", ("not e2c", "windows", "pose input")),
    Term("train.target_pos_weight", ("not e2c", "not tsd", "poses")),
    Term("train.target_view_weight", ("target head",)),
    Term("train.shift", ("fixed view",)),
    Term("train.recolour", ("target masks",)),
    Term("train.bootstrap", ("ensemble", "not tsd")),
)


def check_needs(cfg, rec=None) -> None:
    """Raise ``ValueError`` naming the first active term's field and the need it lacks.
    ``cfg`` a DreamConfig; ``rec`` the recording (None: the config's own needs only)."""
    needs.check(cfg, TERMS, NEEDS, rec, rec.root if rec is not None else "")
