import jax
import jax.numpy as jnp
import numpy as np
import pytest

from dreamjax.dream import rollout as R
from dreamjax.dream import train
from dreamjax.learn import policy as P
from dreamjax.rng import make_key


class CountingModel:
    """A stand-in model: state (B, 2) = (steps taken, goal step); f adds one step; the
    goal detector fires once the count reaches the goal step; the members' spread is
    a tenth of the new count."""

    def step(self, params, s, a):
        return s + jnp.array([1.0, 0.0])

    def goal_prob(self, params, s):
        return (s[:, 0] >= s[:, 1]).astype(jnp.float32)

    def dream_step(self, params, s, a, noise=None, key=None):
        nxt = self.step(params, s, a)
        return nxt, self.goal_prob(params, nxt), 0.1 * nxt[:, 0]


def forward(_, key, s):
    a = jnp.broadcast_to(jnp.array([0.0, 10.0, 0.0]), (s.shape[0], 3))
    return a, jnp.zeros_like(a)


def test_steps_after_the_end_are_masked_and_the_state_held():
    s0 = jnp.array([[0.0, 3.0], [0.0, 0.0], [0.0, 9.0]])  # ends after step 3; at the start; never (T=5)
    d = R.rollout(CountingModel(), None, forward, None, make_key(0), s0, horizon=5, keep_states=True)
    np.testing.assert_array_equal(d.mask, [[1, 1, 1, 0, 0], [0, 0, 0, 0, 0], [1, 1, 1, 1, 1]])
    np.testing.assert_array_equal(d.rewards, [[-1, -1, 100, 0, 0], [0, 0, 0, 0, 0], [-1, -1, -1, -1, -1]])
    np.testing.assert_array_equal(d.returns, [98, 0, -5])
    np.testing.assert_array_equal(d.states[0, :, 0], [0, 1, 2, 3, 3, 3])  # held after the goal
    np.testing.assert_array_equal(d.states[1, :, 0], [0, 0, 0, 0, 0, 0])
    np.testing.assert_array_equal(d.goal[0], [0, 0, 0, 1, 1, 1])


def test_the_penalty_charges_each_taken_step_its_spread():
    """penalty lambda: r_t - lambda u_t on the steps taken, nothing after the end."""
    s0 = jnp.array([[0.0, 3.0], [0.0, 9.0]])
    d = R.rollout(CountingModel(), None, forward, None, make_key(0), s0, horizon=4, penalty=2.0)
    np.testing.assert_allclose(d.spread, [[0.1, 0.2, 0.3, 0.0], [0.1, 0.2, 0.3, 0.4]], atol=1e-6)
    np.testing.assert_allclose(d.rewards, [[-1.2, -1.4, 99.4, 0.0], [-1.2, -1.4, -1.6, -1.8]], atol=1e-5)
    plain = R.rollout(CountingModel(), None, forward, None, make_key(0), s0, horizon=4)
    np.testing.assert_array_equal(plain.rewards, [[-1, -1, 100, 0], [-1, -1, -1, -1]])


class AimingModel(CountingModel):
    """CountingModel whose state (B, 5) also carries the target's (forward, left)
    offset and its in-view logit, held fixed, read back by the target head P."""

    class cfg:
        target_view = True

    def step(self, params, s, a):
        return s + jnp.array([1.0, 0.0, 0.0, 0.0, 0.0])

    def target_read(self, params, s):
        return s[:, 2:4], s[:, 4]


def test_aim_charges_each_taken_step_the_dreamed_bearing_of_the_target():
    """aim w: r_t - w [v |atan2(left, forward)| + (1 - v) pi/2] of P(s_t+1) on the steps
    taken; v the in-view probability."""
    big = 50.0  # in view for sure (sigmoid 1), -big: out of view
    s0 = jnp.array([[0.0, 3.0, 1.0, 1.0, big], [0.0, 9.0, 2.0, 0.0, big], [0.0, 9.0, 1.0, -np.sqrt(3.0), big],
                    [0.0, 9.0, 2.0, 0.0, -big], [0.0, 9.0, 1.0, 1.0, 0.0]])
    d = R.rollout(AimingModel(), None, forward, None, make_key(0), s0, horizon=4, aim=2.0)
    q, t, h = 2.0 * np.pi / 4, 2.0 * np.pi / 3, 2.0 * np.pi / 2  # 45 and 60 degrees off either side; out of view
    mid = 0.5 * q + 0.5 * h  # v = 1/2
    np.testing.assert_allclose(d.rewards, [[-1 - q, -1 - q, 100 - q, 0], [-1] * 4, [-1 - t] * 4, [-1 - h] * 4,
                                           [-1 - mid] * 4], atol=1e-5)
    np.testing.assert_allclose(R.aim_cost(AimingModel(), None, s0), np.array([q, 0, t, h, mid]) / 2.0, atol=1e-6)
    with pytest.raises(ValueError, match="aim > 0 and reach > 0 need the approach task"):
        R.rollout(AimingModel(), None, forward, None, make_key(0), s0, horizon=4, task="avoid", aim=2.0)


class SoftModel(CountingModel):
    """CountingModel whose goal probability rises with the count: H = count / goal step."""

    def goal_prob(self, params, s):
        return s[:, 0] / s[:, 1]


def test_shaping_adds_w_times_the_change_of_h_on_each_taken_step():
    """shaping w: r_t + w [H(s_t+1) - H(s_t)] on the steps taken (H = 0, .25, .5, .75:
    the goal at step 3), nothing after the end; a return gains w [H(s_end) - H(s_0)]."""
    s0 = jnp.array([[0.0, 4.0], [0.0, 10.0], [1.0, 10.0]])
    d = R.rollout(SoftModel(), None, forward, None, make_key(0), s0, horizon=4, shaping=2.0)
    np.testing.assert_allclose(d.rewards, [[-0.5, -0.5, 100.5, 0.0], [-0.8] * 4, [-0.8] * 4], atol=1e-5)
    plain = R.rollout(SoftModel(), None, forward, None, make_key(0), s0, horizon=4)
    np.testing.assert_allclose(d.returns - plain.returns, [2.0 * 0.75, 2.0 * 0.4, 2.0 * 0.4], atol=1e-5)
    np.testing.assert_array_equal(d.mask, plain.mask)
    with pytest.raises(ValueError, match="shaping > 0 is for the approach task"):
        R.rollout(SoftModel(), None, forward, None, make_key(0), s0, horizon=4, task="avoid", shaping=1.0)


def test_turn_charges_each_taken_step_its_rotations_in_both_tasks():
    """turn w: r_t - w (|d_alpha| + |d_omega|) / 30 on the steps taken, nothing after
    the end; open-loop actions (one trajectory turning 30 and -15 degrees, one straight)."""
    s0 = jnp.array([[0.0, 3.0], [0.0, 9.0]])
    acts = jnp.broadcast_to(jnp.array([[[30.0, 10.0, -15.0]], [[0.0, 20.0, 0.0]]]), (2, 4, 3))
    d = R.rollout(CountingModel(), None, None, None, make_key(0), s0, actions=acts, turn=2.0)
    np.testing.assert_allclose(d.rewards, [[-4.0, -4.0, 97.0, 0.0], [-1.0] * 4], atol=1e-5)
    avoid = R.rollout(CountingModel(), None, None, None, make_key(0), s0, actions=acts, task="avoid", turn=2.0)
    plain = R.rollout(CountingModel(), None, None, None, make_key(0), s0, actions=acts, task="avoid")
    np.testing.assert_allclose(avoid.rewards - plain.rewards, [[-3.0, -3.0, -3.0, 0.0], [0.0] * 4], atol=1e-5)
    np.testing.assert_allclose(R.turn_cost(acts[:, 0]), [1.5, 0.0])


def test_reach_counts_a_goal_only_where_the_target_head_agrees():
    """reach d: H's goal counts only where P puts the target in view within d metres
    (P's unit is TARGET_SCALE_M); elsewhere the dream goes on as if H had not fired."""
    u = 1.0 / R.TARGET_SCALE_M  # one metre in P's units
    s0 = jnp.array([[0.0, 2.0, 0.5 * u, 0.0, 50.0],    # near and in view: the goal counts at step 2
                    [0.0, 2.0, 2.0 * u, 0.0, 50.0],    # H fires, but P puts the target 2 m away
                    [0.0, 2.0, 0.5 * u, 0.0, -50.0],   # near, but out of view
                    [0.0, 0.0, 2.0 * u, 0.0, 50.0]])   # H fires at the start, P disagrees: it is no goal
    d = R.rollout(AimingModel(), None, forward, None, make_key(0), s0, horizon=3, reach=1.0)
    np.testing.assert_array_equal(d.mask, [[1, 1, 0], [1, 1, 1], [1, 1, 1], [1, 1, 1]])
    np.testing.assert_array_equal(d.rewards, [[-1, 100, 0], [-1, -1, -1], [-1, -1, -1], [-1, -1, -1]])
    np.testing.assert_array_equal(d.goal, [[0, 0, 1, 1], [0, 0, 0, 0], [0, 0, 0, 0], [0, 0, 0, 0]])
    plain = R.rollout(AimingModel(), None, forward, None, make_key(0), s0, horizon=3)
    np.testing.assert_array_equal(plain.returns, [99, 99, 99, 0])


class NearingModel(AimingModel):
    """AimingModel whose target comes half a metre nearer (P's forward offset) every step."""

    def step(self, params, s, a):
        return s + jnp.array([1.0, 0.0, -0.5 / R.TARGET_SCALE_M, 0.0, 0.0])


def test_margin_counts_an_avoid_collision_where_the_target_head_puts_the_target_near():
    """margin d (avoid): a collision (-100, the end) also where P puts the target in view
    within d metres, whether or not H fires; H's own collisions still count."""
    u = 1.0 / R.TARGET_SCALE_M
    s0 = jnp.array([[0.0, 9.0, 2.25 * u, 0.0, 50.0],   # 1.75, 1.25, 0.75 m: within 1 m at step 3
                    [0.0, 9.0, 2.25 * u, 0.0, -50.0],  # the same, out of view: never
                    [0.0, 2.0, 9.0 * u, 0.0, 50.0],    # far, but H fires at step 2
                    [0.0, 9.0, 0.5 * u, 0.0, 50.0]])   # within 1 m at the start: no step
    d = R.rollout(NearingModel(), None, forward, None, make_key(0), s0, horizon=4, task="avoid", margin=1.0)
    np.testing.assert_array_equal(d.mask, [[1, 1, 1, 0], [1, 1, 1, 1], [1, 1, 0, 0], [0, 0, 0, 0]])
    np.testing.assert_allclose(d.rewards, [[0.1, 0.1, 0.1 - 100, 0], [0.1] * 4, [0.1, 0.1 - 100, 0, 0], [0] * 4],
                               atol=1e-5)
    plain = R.rollout(NearingModel(), None, forward, None, make_key(0), s0, horizon=4, task="avoid")
    np.testing.assert_allclose(plain.returns, [0.4, 0.4, 0.2 - 100, 0.4], atol=1e-5)
    with pytest.raises(ValueError, match="margin > 0 needs the avoid task"):
        R.rollout(NearingModel(), None, forward, None, make_key(0), s0, horizon=4, margin=1.0)


def test_avoid_reward_is_speed_in_metres_and_minus_100_at_the_goal():
    s0 = jnp.array([[0.0, 2.0]])
    d = R.rollout(CountingModel(), None, forward, None, make_key(0), s0, horizon=4, task="avoid")
    np.testing.assert_allclose(d.rewards[0], [0.1, 0.1 - 100.0, 0.0, 0.0], atol=1e-6)


def test_without_termination_every_step_runs():
    s0 = jnp.array([[0.0, 1.0]])
    d = R.rollout(CountingModel(), None, forward, None, make_key(0), s0, horizon=4, terminate=False)
    np.testing.assert_array_equal(d.mask, [[1, 1, 1, 1]])


def test_bad_task_and_starts_are_errors():
    with pytest.raises(ValueError, match="task must be one of"):
        R.rollout(CountingModel(), None, forward, None, make_key(0), jnp.zeros((1, 2)), task="fetch")
    with pytest.raises(ValueError, match="starts must be one of"):
        R.start_states(make_key(0), 4, "dreamt", jnp.zeros((3, 2)))


@pytest.fixture(scope="module")
def tiny(tiny_run):
    model, params, _ = train.load_run(tiny_run)
    return model, params


def test_same_key_same_dream_other_key_other_dream(tiny):
    model, params = tiny
    actor = P.init_actor(make_key(1), model.cfg.state_shape())
    s0 = R.prior_states(model, make_key(2), 6)
    run = jax.jit(lambda k: R.rollout(model, params, P.sample, actor, k, s0, 7, terminate=False))
    a, b, c = run(make_key(5)), run(make_key(5)), run(make_key(6))
    np.testing.assert_array_equal(a.actions, b.actions)
    np.testing.assert_array_equal(a.rewards, b.rewards)
    assert not np.allclose(a.actions, c.actions)
    assert np.all(a.actions >= np.array([-30, 0, -30]) - 1e-4) and np.all(a.actions <= np.array([30, 20, 30]) + 1e-4)


def test_vmap_over_a_population_equals_a_loop(tiny):
    model, params = tiny
    pop = [P.init_actor(make_key(10 + i), model.cfg.state_shape()) for i in range(3)]
    stacked = jax.tree_util.tree_map(lambda *x: jnp.stack(x), *pop)
    s0 = R.prior_states(model, make_key(3), 5)
    one = lambda p: R.rollout(model, params, P.deterministic, p, make_key(4), s0, 6)
    batched = jax.jit(jax.vmap(one))(stacked)
    for i, p in enumerate(pop):
        d = one(p)
        np.testing.assert_allclose(batched.actions[i], d.actions, rtol=1e-5, atol=1e-4)
        np.testing.assert_allclose(batched.returns[i], d.returns, rtol=1e-5, atol=1e-4)


def test_open_loop_replays_the_given_actions(tiny):
    model, params = tiny
    s0 = R.prior_states(model, make_key(3), 2)
    acts = jnp.array([[[10.0, 5.0, 0.0], [-20.0, 15.0, 5.0]]] * 2)
    states = R.open_loop(model, params, s0, acts)
    s1 = model.step(params, s0, acts[:, 0])
    s2 = model.step(params, s1, acts[:, 1])
    np.testing.assert_allclose(states[:, 1], s1, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(states[:, 2], s2, rtol=1e-5, atol=1e-5)


def test_start_states_mix_prior_and_real():
    bank = jnp.full((4, 2, 2, 3), 7.0)
    real = R.start_states(make_key(0), 6, "real", bank)
    np.testing.assert_array_equal(real, 7.0)
    mixed = R.start_states(make_key(0), 6, "combined", bank, mix=0.5)
    assert mixed.shape == (6, 2, 2, 3)
    assert not np.any(np.asarray(mixed[:3]) == 7.0) and np.all(np.asarray(mixed[3:]) == 7.0)
    prior = R.start_states(make_key(0), 500, "random", bank)
    assert abs(float(prior.std()) - 1.0) < 0.05


def test_noise_samples_each_step_around_the_prediction(tiny):
    """noise sigma: s_1 - f(s_0, a_0) has mean 0 and std sigma per state element; the
    same key gives the same sample, no noise the prediction itself."""
    model, params = tiny
    shape = model.cfg.state_shape()
    sigma = jnp.linspace(0.1, 2.0, int(np.prod(shape))).reshape(shape)
    s0 = jnp.broadcast_to(R.prior_states(model, make_key(3), 1), (4000, *shape))
    acts = jnp.broadcast_to(jnp.array([5.0, 10.0, -5.0]), (4000, 1, 3))
    dream = jax.jit(lambda k, noise: R.rollout(model, params, None, None, k, s0, actions=acts, terminate=False,
                                               keep_states=True, noise=noise).states[:, 1])
    want = model.step(params, s0[:1], acts[:1, 0])
    err = np.asarray(dream(make_key(4), sigma) - want)
    np.testing.assert_allclose(err.mean(axis=0), 0.0, atol=0.1)
    np.testing.assert_allclose(err.std(axis=0), sigma, rtol=0.1)
    np.testing.assert_array_equal(dream(make_key(4), sigma), dream(make_key(4), sigma))
    plain = R.rollout(model, params, None, None, make_key(4), s0[:2], actions=acts[:2], terminate=False,
                      keep_states=True).states[:, 1]
    np.testing.assert_allclose(plain, np.broadcast_to(want, plain.shape), rtol=1e-5, atol=1e-5)


def test_step_error_is_the_rms_of_the_one_step_error_per_element(tiny):
    """Next states off the prediction by a fixed c per element: the RMS is |c|, over
    batches that do not divide the pairs."""
    model, params = tiny
    shape = model.cfg.state_shape()
    s = np.asarray(R.prior_states(model, make_key(5), 7))
    a = np.asarray(jax.random.uniform(make_key(6), (7, 3), minval=-10.0, maxval=10.0))
    c = np.asarray(jax.random.normal(make_key(7), shape))
    nxt = np.asarray(model.step(params, jnp.asarray(s), jnp.asarray(a))) - c
    np.testing.assert_allclose(R.step_error(model, params, s, a, nxt, batch=3), np.abs(c), rtol=1e-4, atol=1e-4)
