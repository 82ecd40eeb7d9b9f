"""CMA-ES in the dream through evosax (paper Section 6.3, Appendix B).

One update is one generation: ask for ``population`` actor networks, score each by
the mean return of the same ``trajectories`` dreamed starts (deterministic actions,
the population vmapped through one rollout), tell. evosax minimises, so the fitness
is the negated return, in :func:`fitness` and nowhere else. The full covariance of
the paper-size actor (~33k parameters) does not fit here (DESIGN.md): 'auto' uses
full CMA-ES up to ``cmaes.full_max_dims`` parameters and separable CMA-ES above.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from evosax.algorithms import CMA_ES, Sep_CMA_ES

from dreamjax.dream import rollout as R
from dreamjax.learn import policy as P
from dreamjax.learn.common import LearnConfig, Learner, rewards, settings
from dreamjax.rng import make_key
from dreamjax.sharding import split_leading


def fitness(returns):
    """evosax minimises fitness: the negated return."""
    return -returns


def strategy(c, solution):
    """The evosax strategy for a template ``solution`` pytree, and its params."""
    dims = sum(x.size for x in jax.tree_util.tree_leaves(solution))
    full = c.form == "full" or (c.form == "auto" and dims <= c.full_max_dims)
    es = (CMA_ES if full else Sep_CMA_ES)(population_size=c.population, solution=solution)
    return es, es.default_params.replace(std_init=jnp.asarray(c.std_init, jnp.float32))


def es_learner(score, template, c, init_mean) -> Learner:
    """A CMA-ES learner over pytrees shaped like ``template``: ``score(members, key,
    batch, hyper) -> returns (P,)`` for a population with a leading axis P (``hyper``
    the update's, passed on); ``init_mean(key)`` gives the first mean; a ``hyper``
    with ``cmaes.std_init`` replaces ``c.std_init``."""
    es, default = strategy(c, template)

    def es_params(hyper):
        if hyper and "cmaes.std_init" in hyper:
            return default.replace(std_init=jnp.asarray(hyper["cmaes.std_init"], jnp.float32))
        return default

    def init(key, hyper=None):
        k1, k2 = jax.random.split(key)
        state = es.init(k2, init_mean(k1), es_params(hyper))
        # evosax leaves two fields weakly typed, which update's output is not: without
        # this a compiled chunk of updates would compile again for its second call
        return jax.tree_util.tree_map(lambda x: jnp.asarray(x, x.dtype), state)

    def update(key, state, batch, hyper=None):
        params = es_params(hyper)
        k1, k2, k3 = jax.random.split(key, 3)
        members, state = es.ask(k1, state, params)
        returns = score(split_leading(members), k2, batch, hyper)  # the population over all local devices
        state, _ = es.tell(k3, members, fitness(returns), state, params)
        return state, {"return": returns.mean(), "best_return": returns.max(),
                       "mean_std": jnp.mean(state.std)}

    return Learner(init, update, es.get_mean)


def make(model, mparams, cfg: LearnConfig, noise=None) -> Learner:
    """CMA-ES over the actor's network; ``noise`` the dream's sigma (*state) or None."""
    c, shape = cfg.cmaes, model.cfg.state_shape()
    first = P.init_actor(make_key(0), shape, cfg.hidden)  # the template's shapes and the fixed log_std
    actor = lambda net: {"net": net, "log_std": first["log_std"]}

    def score(nets, key, s0, hyper):
        terms = rewards(settings(cfg, hyper))
        one = lambda net: R.rollout(model, mparams, P.deterministic, actor(net), key, s0, c.horizon,
                                    cfg.task, noise=noise, **terms).returns.mean()
        return jax.vmap(one)(nets)

    base = es_learner(score, first["net"], c, lambda k: P.init_actor(k, shape, cfg.hidden, cfg.init_action)["net"])
    return Learner(base.init, base.update, lambda state: actor(base.policy(state)))
