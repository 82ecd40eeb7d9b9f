import jax
import jax.numpy as jnp
import numpy as np

from dreamjax.learn import cmaes
from dreamjax.learn.common import CMAESConfig
from dreamjax.rng import make_key


def test_fitness_is_the_negated_return_because_evosax_minimises():
    np.testing.assert_array_equal(cmaes.fitness(jnp.array([3.0, -1.0])), [-3.0, 1.0])


def toy(form, dims=5, generations=40):
    """Maximise the return -|x - 3|^2; the mean starts at 0."""
    cfg = CMAESConfig(population=16, std_init=0.5, form=form)
    template = {"x": jnp.zeros(dims)}
    score = lambda members, key, batch, hyper: -jnp.sum((members["x"] - 3.0) ** 2, axis=1)
    learner = cmaes.es_learner(score, template, cfg, lambda k: {"x": jnp.zeros(dims)})
    state = learner.init(make_key(0))
    update = jax.jit(learner.update)
    first = None
    for g in range(generations):
        state, m = update(make_key(g + 1), state, None)
        first = float(m["return"]) if first is None else first
    return first, float(m["return"]), np.asarray(learner.policy(state)["x"])


def test_cmaes_raises_the_return_on_a_toy_problem():
    for form in ("full", "sep"):
        first, last, mean = toy(form)
        assert last > first + 20, (form, first, last)
        np.testing.assert_allclose(mean, 3.0, atol=0.3)


def test_auto_form_is_full_for_small_and_separable_for_large_policies():
    cfg = CMAESConfig(population=8, full_max_dims=100)
    small, _ = cmaes.strategy(cfg, {"x": jnp.zeros(50)})
    large, _ = cmaes.strategy(cfg, {"x": jnp.zeros(500)})
    assert type(small).__name__ == "CMA_ES" and type(large).__name__ == "Sep_CMA_ES"
