import dataclasses
import json
import os

import jax
import numpy as np
import pytest

from dreamjax import config as C
from dreamjax.__main__ import main
from dreamjax.learn import run
from dreamjax.learn.common import LearnConfig

from tests.conftest import fire_in_view, scalar_events, shift_goal_logit, shift_view_logit

SMALL = ["rl.iterations=4", "rl.chunk=2", "rl.batch=8", "rl.horizon=5", "hidden=4",
         "cmaes.population=4", "cmaes.generations=2", "cmaes.trajectories=4", "cmaes.horizon=4"]


def cfg(model, algo, *extra):
    return C.apply_overrides(LearnConfig(model=model, algo=algo), SMALL + list(extra))


def actor(path):
    return run.load_policy(path)[4]


@pytest.mark.parametrize("algo", ["reinforce", "actor-critic", "cmaes"])
def test_each_learner_writes_a_policy_run(tiny_run, tmp_path, algo):
    out = str(tmp_path / algo)
    last = run.learn(out, cfg(tiny_run, algo), progress=False)
    updates = json.load(open(os.path.join(out, "metrics.json")))["updates"]
    assert [u["update"] for u in updates] == ([1, 2] if algo == "cmaes" else [1, 2, 3, 4])
    assert np.isfinite(last["return"])
    assert os.path.isfile(os.path.join(out, "learning_curve.png"))
    p = actor(out)
    assert p["net"]["conv_1"]["kernel"].shape == (1, 1, 4, 3)


def test_resume_equals_an_uninterrupted_run(tiny_run, tmp_path, interrupt_after_first_checkpoint):
    whole, parts = str(tmp_path / "whole"), str(tmp_path / "parts")
    run.learn(whole, cfg(tiny_run, "actor-critic"), progress=False)
    disarm = interrupt_after_first_checkpoint()
    with pytest.raises(KeyboardInterrupt):
        run.learn(parts, cfg(tiny_run, "actor-critic"), progress=False)
    assert json.load(open(os.path.join(parts, "state.json")))["updates"] == 2
    disarm()
    with pytest.raises(run.LearnError, match="pass --resume"):
        run.learn(parts, cfg(tiny_run, "actor-critic"), progress=False)
    with pytest.raises(run.LearnError, match="different config"):
        run.learn(parts, cfg(tiny_run, "actor-critic", "rl.lr=0.5"), resume=True, progress=False)
    run.learn(parts, cfg(tiny_run, "actor-critic"), resume=True, progress=False)
    for a, b in zip(jax.tree_util.tree_leaves(actor(whole)), jax.tree_util.tree_leaves(actor(parts))):
        np.testing.assert_array_equal(a, b)


def test_same_seed_same_policy_other_seed_other_policy(tiny_run, tmp_path):
    outs = [str(tmp_path / n) for n in ("a", "b", "c")]
    for out, seed in zip(outs, (0, 0, 1)):
        run.learn(out, cfg(tiny_run, "reinforce", f"seed={seed}", "rl.iterations=2"), progress=False)
    a, b, c = (jax.tree_util.tree_leaves(actor(o)) for o in outs)
    assert all(np.array_equal(x, y) for x, y in zip(a, b))
    assert not all(np.array_equal(x, y) for x, y in zip(a, c))


@pytest.mark.parametrize("algo", ["reinforce", "cmaes"])
def test_a_seed_sweep_gives_each_seed_its_own_runs_numbers(tiny_run, tmp_path, algo):
    """Seeds in one compiled program: each seed folder holds exactly the policy and
    the metrics of that seed learned alone, and the seeds differ (under vmap, rbg
    keys would give seed 3 a block of seed 0's numbers). Separable CMA-ES, as the
    paper-size actor gets; full CMA-ES's eigendecomposition differs in round-off
    inside the program, which its samples amplify."""
    c = cfg(tiny_run, algo, "cmaes.form=sep")
    run.sweep(str(tmp_path / "sweep"), c, [0, 3], progress=False)
    assert json.load(open(tmp_path / "sweep" / "sweep.json"))["seeds"] == [0, 3]
    for seed in (0, 3):
        alone, folder = str(tmp_path / f"alone{seed}"), str(tmp_path / "sweep" / f"seed_{seed}")
        run.learn(alone, dataclasses.replace(c, seed=seed), progress=False)
        assert json.load(open(os.path.join(folder, "config.json")))["config"]["seed"] == seed
        assert json.load(open(os.path.join(folder, "metrics.json"))) == json.load(
            open(os.path.join(alone, "metrics.json")))
        for a, b in zip(jax.tree_util.tree_leaves(actor(folder)), jax.tree_util.tree_leaves(actor(alone))):
            np.testing.assert_array_equal(a, b)
    a, b = (jax.tree_util.tree_leaves(actor(str(tmp_path / "sweep" / f"seed_{s}"))) for s in (0, 3))
    assert not all(np.array_equal(x, y) for x, y in zip(a, b))


@pytest.mark.parametrize("algo, values", [("actor-critic", {"rl.lr": [0.001, 0.03], "turn": [0.0, 0.5]}),
                                           ("cmaes", {"cmaes.std_init": [0.02, 0.2]})])
def test_a_numeric_sweep_runs_its_grid_in_one_program_with_each_members_numbers(tiny_run, tmp_path, monkeypatch,
                                                                                algo, values):
    """Seeds x grid points in one compiled program (the learner's update is traced
    once for all of them and both chunks): each member folder holds, up to float32
    round-off, the policy and metrics of its config learned alone, and the values
    change the numbers."""
    c = cfg(tiny_run, algo, "cmaes.form=sep")
    traced = []
    real_make = run.MAKERS[algo]

    def make(*args, **kw):
        learner = real_make(*args, **kw)
        return learner._replace(update=lambda *a: traced.append(1) or learner.update(*a))

    monkeypatch.setitem(run.MAKERS, algo, make)
    out = str(tmp_path / "grid")
    lasts = run.sweep(out, c, [0, 3], progress=False, values=values)
    assert len(traced) == 1
    folders = [f for f, _ in run.members(out, c, [0, 3], values)]
    assert len(folders) == len(lasts) == 2 * len(run.grid(values))
    name = run.point_name(run.grid(values)[-1])
    assert folders[-1] == os.path.join(out, name, "seed_3") and all(os.path.isdir(f) for f in folders)
    monkeypatch.setitem(run.MAKERS, algo, real_make)
    for (folder, member), last in list(zip(run.members(out, c, [0, 3], values), lasts))[-3:]:
        alone = str(tmp_path / ("alone_" + os.path.basename(os.path.dirname(folder)) + f"_{member.seed}"))
        assert run.learn(alone, member, progress=False) == pytest.approx(last, rel=1e-4, abs=1e-5)
        assert C.from_dict(LearnConfig, json.load(open(os.path.join(folder, "config.json")))["config"]) == member
        for a, b in zip(jax.tree_util.tree_leaves(actor(folder)), jax.tree_util.tree_leaves(actor(alone))):
            np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-6)
    first, other = (jax.tree_util.tree_leaves(actor(folders[i])) for i in (0, 2))  # seed 0 at two grid points
    assert not all(np.allclose(x, y) for x, y in zip(first, other))
    summary = json.load(open(os.path.join(out, run.SUMMARY_FILE)))
    point = summary["points"][-1]
    assert point["folder"] == name and point["return"]["members"] == [lasts[-2]["return"], lasts[-1]["return"]]
    assert point["return"]["mean"] == pytest.approx(np.mean(point["return"]["members"]))


@pytest.mark.parametrize("algo, values, message", [
    ("actor-critic", {"hidden": [4, 8]}, "separate jobs"),
    ("cmaes", {"rl.lr": [0.01, 0.1]}, "cmaes does not read it"),
    ("reinforce", {"rl.lam": [0.5, 1.0]}, "reinforce does not read it"),
    ("actor-critic", {"rl.lr": [0.01, 0.01]}, "distinct finite values"),
    ("actor-critic", {"rl.lam": [0.5, 2.0]}, r"rl.lam=2: rl.lam must be in \[0, 1\]"),
    ("actor-critic", {"turn": [0.5, -1.0]}, "turn must be >= 0"),
])
def test_a_sweep_refuses_fields_and_values_one_program_cannot_run(tiny_run, tmp_path, algo, values, message):
    with pytest.raises(run.LearnError, match=message):
        run.sweep(str(tmp_path / "bad"), cfg(tiny_run, algo), [0], progress=False, values=values)
    assert not os.path.exists(tmp_path / "bad")


def test_a_sweep_resumes_where_one_seed_got_a_chunk_ahead(tiny_run, tmp_path, monkeypatch):
    """Interrupted after seed 0 saved update 4 but before seed 1 did: the resumed
    sweep restarts both from update 2 and ends as an uninterrupted sweep."""
    c = cfg(tiny_run, "actor-critic")
    run.sweep(str(tmp_path / "whole"), c, [0, 1], progress=False)
    parts = str(tmp_path / "parts")
    real_write = run.data.write_json

    def write(path, obj):
        if path.endswith(os.path.join("seed_1", "state.json")) and obj["updates"] == 4:
            raise KeyboardInterrupt
        real_write(path, obj)

    monkeypatch.setattr(run.data, "write_json", write)
    with pytest.raises(KeyboardInterrupt):
        run.sweep(parts, c, [0, 1], progress=False)
    monkeypatch.setattr(run.data, "write_json", real_write)
    assert [json.load(open(os.path.join(parts, f"seed_{s}", "state.json")))["updates"] for s in (0, 1)] == [4, 2]
    with pytest.raises(run.LearnError, match="pass --resume"):
        run.sweep(parts, c, [0, 1], progress=False)
    with pytest.raises(run.LearnError, match="other seeds"):
        run.sweep(parts, c, [0, 2], resume=True, progress=False)
    run.sweep(parts, c, [0, 1], resume=True, progress=False)
    for s in (0, 1):
        whole_s, parts_s = (os.path.join(r, f"seed_{s}") for r in (str(tmp_path / "whole"), parts))
        for a, b in zip(jax.tree_util.tree_leaves(actor(whole_s)), jax.tree_util.tree_leaves(actor(parts_s))):
            np.testing.assert_array_equal(a, b)
        assert json.load(open(os.path.join(parts_s, "metrics.json"))) == json.load(
            open(os.path.join(whole_s, "metrics.json")))
        lines = [json.loads(x) for x in open(os.path.join(parts_s, "metrics.jsonl"))]
        assert lines == json.load(open(os.path.join(parts_s, "metrics.json")))["updates"]  # seed 0's extra chunk dropped
        events = scalar_events(os.path.join(parts_s, "tensorboard"))
        assert sorted(step for tag, step, _ in events if tag == "return") == [1, 2, 3, 4]
        last = {(tag, step): v for tag, step, v in events}
        assert last[("return", 4)] == pytest.approx(lines[-1]["return"], rel=1e-6)


def test_cli_seed_sweep_learns_resumes_and_names_its_runs(tiny_run, tmp_path, capsys):
    out = str(tmp_path / "sw")
    args = ["learn", "--model", tiny_run, "--algo", "cmaes", "--out", out, "--seeds", "1,2", "--set", *SMALL]
    assert main(args) == 0
    printed = capsys.readouterr().out
    assert os.path.join(out, "seed_2") in printed and "over 2 seeds" in printed
    assert main(["learn", "--out", out, "--resume"]) == 0  # already done: nothing to add
    assert json.load(open(os.path.join(out, "seed_1", "state.json")))["updates"] == 2
    capsys.readouterr()
    assert main(["evaluate", "--policy", out]) == 2
    assert "is a seed sweep; give one of its runs" in capsys.readouterr().err
    assert main(args[:-len(SMALL) - 1] + ["--seeds", "1,x"]) == 2
    assert "--seeds takes comma-separated integers" in capsys.readouterr().err
    assert main(args[:-len(SMALL) - 1] + ["--seeds", "3:1"]) == 2
    assert "or a range first:last" in capsys.readouterr().err


def test_cli_grid_sweep_names_every_member_and_resumes(tiny_run, tmp_path, capsys):
    out = str(tmp_path / "grid")
    args = ["learn", "--model", tiny_run, "--algo", "reinforce", "--out", out, "--seeds", "0:1",
            "--sweep", "rl.lr=0.001,0.01", "--sweep", "turn=0.5", "--set", *SMALL]
    assert main(args) == 0
    printed = capsys.readouterr().out
    for lr in ("0.001", "0.01"):
        assert f"{os.path.join(out, f'rl.lr={lr},turn=0.5')}: mean dreamed return over 2 seeds" in printed
        for s in (0, 1):
            c = json.load(open(os.path.join(out, f"rl.lr={lr},turn=0.5", f"seed_{s}", "config.json")))["config"]
            assert (c["seed"], c["rl"]["lr"], c["turn"]) == (s, float(lr), 0.5)
    assert json.load(open(os.path.join(out, run.SWEEP_FILE)))["values"] == {"rl.lr": [0.001, 0.01], "turn": [0.5]}
    assert main(["learn", "--out", out, "--resume"]) == 0  # finished: resumes with its own seeds and values
    assert main(args[:-len(SMALL) - 1] + ["--sweep", "rl.lr=x"]) == 2
    assert "--sweep takes field=v1,v2" in capsys.readouterr().err
    with pytest.raises(run.LearnError, match="distinct seeds"):
        run.sweep(str(tmp_path / "dup"), cfg(tiny_run, "cmaes"), [1, 1], progress=False)
    assert not os.path.exists(tmp_path / "dup")


def test_nan_stops_the_run_and_keeps_the_last_good_checkpoint(tiny_run, tmp_path):
    out = str(tmp_path / "nan")
    with pytest.raises(run.LearnError, match="non-finite"):
        c = cfg(tiny_run, "reinforce")  # 1e39 overflows float32: the first update makes the parameters inf
        run.learn(out, dataclasses.replace(c, rl=dataclasses.replace(c.rl, lr=1e39)), progress=False)
    assert not os.path.exists(os.path.join(out, "checkpoints"))
    for bad in ("rl.lr=NaN", "rl.lr=0", "rl.gamma=1.5", "cmaes.std_init=-1"):
        with pytest.raises(ValueError, match=bad.split("=")[0]):
            cfg(tiny_run, "reinforce", bad)


def test_cli_learn_then_evaluate_constant_and_mpc(tiny_run, eval_recording, tmp_path, capsys):
    for algo in ("constant", "mpc"):
        out = str(tmp_path / algo)
        assert main(["learn", "--model", tiny_run, "--algo", algo, "--out", out, "--set", "mpc.candidates=4",
                     "mpc.horizon=3"]) == 0
        js = str(tmp_path / f"{algo}.json")
        assert main(["evaluate", "--policy", out, "--mode", "offline", "--trials", "6", "--data", eval_recording,
                     "--json", js]) == 0
        result = json.load(open(js))
        assert result["trials"] == 6 and len(result["per_trial"]) == 6
        assert 0.0 <= result["success_rate"] <= 1.0 and np.isfinite(result["mean_distance_m"])
        assert os.path.isfile(js[:-5] + ".png")
    assert "success" in capsys.readouterr().out


def _untrained_model(*extra):
    """A freshly initialised tiny dreaming model (32x32 frames) with ``extra`` model
    overrides, its parameters, and 8 random start states."""
    from dreamjax.model.dreaming import DreamingModel
    from dreamjax.rng import make_key
    from tests.conftest import tiny_train_cfg

    model = DreamingModel(dataclasses.replace(tiny_train_cfg("", *extra).model, image_size=32))
    return model, model.init(make_key(0)), jax.random.normal(make_key(1), (8, *model.cfg.state_shape()))


@pytest.mark.parametrize("algo", ["reinforce", "cmaes"])
def test_the_penalty_lowers_each_dreamed_return_by_lambda_times_the_spread(algo):
    """penalty lambda with an ensemble: the same dream, each return lower by lambda
    times its summed spread (mean over trajectories), for the gradient learners and
    CMA-ES alike."""
    from dreamjax.learn import cmaes, reinforce
    from dreamjax.rng import make_key

    model, mparams, s0 = _untrained_model("model.ensemble=2")
    maker = reinforce.make if algo == "reinforce" else cmaes.make
    out = {}
    for lam in (0.0, 5.0):
        learner = maker(model, mparams, cfg("unused", algo, f"penalty={lam}"))
        _, out[lam] = jax.jit(learner.update)(make_key(2), learner.init(make_key(3)), s0)
    if algo == "reinforce":
        assert out[5.0]["spread"] > 0 and out[5.0]["spread"] == out[0.0]["spread"]
        want = out[0.0]["return"] - 5.0 * out[0.0]["spread"] * out[0.0]["length"]
        np.testing.assert_allclose(out[5.0]["return"], want, rtol=1e-4)
    else:
        assert out[5.0]["return"] < out[0.0]["return"] - 0.1


def _first_updates(algo, field, weights):
    """{w: the metrics of learner ``algo``'s first update with ``field=w``} on the
    untrained model: the same dream (same key, same first policy) for every w."""
    from dreamjax.learn import actor_critic, cmaes, reinforce
    from dreamjax.rng import make_key

    model, mparams, s0 = _untrained_model()
    maker = {"reinforce": reinforce.make, "actor-critic": actor_critic.make, "cmaes": cmaes.make}[algo]
    out = {}
    for w in weights:
        learner = maker(model, mparams, cfg("unused", algo, f"{field}={w}"))
        _, out[w] = jax.jit(learner.update)(make_key(2), learner.init(make_key(3)), s0)
    return out


@pytest.mark.parametrize("algo", ["reinforce", "cmaes"])
def test_shaping_reaches_each_learners_dreamed_return(algo):
    """shaping w: the same dream (same key, same first policy) with each return
    changed by w [H(s_end) - H(s_0)], for the gradient learners and CMA-ES alike; the
    untrained H is near 0.5 everywhere, so the change is small but not zero."""
    out = _first_updates(algo, "shaping", (0.0, 1e3))
    assert abs(out[1e3]["return"] - out[0.0]["return"]) > 1e-3
    if algo == "reinforce":
        assert out[1e3]["length"] == out[0.0]["length"] and out[1e3]["goal_rate"] == out[0.0]["goal_rate"]


@pytest.mark.parametrize("algo", ["reinforce", "cmaes"])
def test_turn_lowers_each_learners_dreamed_return(algo):
    """turn w: the same dream (same key, same first policy), every return lower by the
    rotations' cost, for the gradient learners and CMA-ES alike."""
    out = _first_updates(algo, "turn", (0.0, 10.0))
    assert out[10.0]["return"] < out[0.0]["return"] - 0.1
    if algo == "reinforce":
        assert out[10.0]["length"] == out[0.0]["length"] and out[10.0]["goal_rate"] == out[0.0]["goal_rate"]


@pytest.mark.parametrize("algo", ["actor-critic", "cmaes"])
def test_aim_lowers_each_dreamed_return_by_the_bearing_cost(algo):
    """aim w with a target head: the same dream (same key, same first policy), every
    return lower, for the gradient learners and CMA-ES alike."""
    from dreamjax.learn import actor_critic, cmaes
    from dreamjax.rng import make_key

    model, mparams, s0 = _untrained_model("model.target_head=true", "model.target_view=true")
    maker = actor_critic.make if algo == "actor-critic" else cmaes.make
    out = {}
    for w in (0.0, 5.0):
        learner = maker(model, mparams, cfg("unused", algo, f"aim={w}"))
        _, out[w] = jax.jit(learner.update)(make_key(2), learner.init(make_key(3)), s0)
    assert out[5.0]["return"] < out[0.0]["return"] - 0.1
    if algo == "actor-critic":
        assert out[5.0]["length"] == out[0.0]["length"] and out[5.0]["goal_rate"] == out[0.0]["goal_rate"]
    # reach: a goal needs P's agreement; the largest reach counts H's goals alone, none counts none
    fires = fire_in_view(mparams)
    horizon = 5 if algo == "actor-critic" else 4  # SMALL's rl.horizon and cmaes.horizon
    seen = {}
    for d in (1e9, 1e-9):
        learner = maker(model, fires, cfg("unused", algo, f"reach={d}"))
        _, seen[d] = jax.jit(learner.update)(make_key(2), learner.init(make_key(3)), s0)
    assert seen[1e9]["return"] == 0.0  # every start is an agreed goal: no step is taken
    assert seen[1e-9]["return"] == -horizon  # no goal is ever agreed
    if algo == "actor-critic":
        assert seen[1e-9]["length"] == horizon and seen[1e-9]["goal_rate"] == 0.0


@pytest.mark.parametrize("algo", ["actor-critic", "cmaes"])
def test_margin_reaches_each_learners_avoid_dream(algo):
    """margin d, avoid, with P saying "in view" on every state: the widest margin makes
    every start a collision (no step taken), the narrowest leaves the plain dream."""
    from dreamjax.learn import actor_critic, cmaes
    from dreamjax.rng import make_key

    model, mparams, s0 = _untrained_model("model.target_head=true", "model.target_view=true")
    in_view = shift_view_logit(mparams, 1e4)
    maker = actor_critic.make if algo == "actor-critic" else cmaes.make
    out = {}
    for d in (0.0, 1e-9, 1e9):
        learner = maker(model, in_view, cfg("unused", algo, "task=avoid", f"margin={d}"))
        _, out[d] = jax.jit(learner.update)(make_key(2), learner.init(make_key(3)), s0)
    assert out[1e9]["return"] == 0.0
    assert out[1e-9]["return"] == out[0.0]["return"] != 0.0
    if algo == "actor-critic":
        assert out[1e9]["length"] == 0.0 and out[0.0]["length"] > 0.0


@pytest.mark.parametrize("algo", ["actor-critic", "cmaes"])
def test_init_action_starts_the_actor_at_that_constant_action(algo):
    """init_action: the first actor of the gradient learners and CMA-ES's first mean
    act (nearly) that action from every state; without it they act state-dependently
    around the midpoint."""
    from dreamjax.learn import actor_critic, cmaes
    from dreamjax.learn import policy as P
    from dreamjax.rng import make_key

    model, mparams, s0 = _untrained_model()
    maker = actor_critic.make if algo == "actor-critic" else cmaes.make
    acts = {}
    for extra in ([], ["init_action=[5,18,-5]"]):
        learner = maker(model, mparams, cfg("unused", algo, *extra))
        acts[len(extra)] = np.asarray(P.deterministic(learner.policy(learner.init(make_key(3))), None, s0)[0])
    np.testing.assert_allclose(acts[1], np.tile([5.0, 18.0, -5.0], (len(s0), 1)), atol=1.0)
    assert np.abs(acts[0] - [5.0, 18.0, -5.0]).max() > 3.0


def test_init_std_sets_the_first_sampling_sigma():
    """init_std: the gradient learners' first actor samples with that sigma (pre-squash)."""
    from dreamjax.learn import reinforce
    from dreamjax.learn import policy as P
    from dreamjax.rng import make_key

    model, mparams, s0 = _untrained_model()
    for std in (0.5, 0.1):
        learner = reinforce.make(model, mparams, cfg("unused", "reinforce", f"init_std={std}"))
        state = learner.init(make_key(3))
        np.testing.assert_allclose(np.exp(np.asarray(state["params"]["actor"]["log_std"])), [std] * 3, rtol=1e-6)
        mu = P.mean(state["params"]["actor"], s0)
        u = P.sample(state["params"]["actor"], make_key(4), np.tile(s0[:1], (4000, 1, 1, 1)))[1]
        np.testing.assert_allclose(np.asarray(u - mu[:1]).std(0), [std] * 3, rtol=0.06)


@pytest.mark.parametrize("field, value", [("rl.lam", 0.9), ("rl.bootstrap", "false")])
def test_rl_fields_reach_the_actor_critic_update(field, value):
    """rl.lam and rl.bootstrap: the same dream (same key, same first actor and critic),
    another gradient (Adam's first moment; its first step is the gradient's sign, which
    may agree)."""
    from dreamjax.learn import actor_critic
    from dreamjax.rng import make_key

    model, mparams, s0 = _untrained_model()
    mparams = shift_goal_logit(mparams, -1e4)  # H never fires: every dream runs all 5 steps
    out = []
    for extra in ([], [f"{field}={value}"]):
        learner = actor_critic.make(model, mparams, cfg("unused", "actor-critic", *extra))
        out.append(jax.jit(learner.update)(make_key(2), learner.init(make_key(3)), s0))
    (a, ma), (b, mb) = out
    assert ma["return"] == mb["return"] and ma["length"] == mb["length"] == 5
    grad = lambda state: np.asarray(state["opt_state"][0].mu["actor"]["net"]["conv_1"]["bias"])
    assert not np.allclose(grad(a), grad(b))


def test_view_starts_draw_the_real_starts_where_the_target_head_sees_the_target(tiny_head_run, tmp_path,
                                                                              monkeypatch):
    """view_starts: the bank keeps exactly the frames whose in-view logit is > 0, in
    their order; none in view is a clear error, before a learn run writes anything;
    a learn run with some in view learns."""
    from dreamjax.dream import train

    model, mparams, mcfg = train.load_run(tiny_head_run)
    every = run.real_bank(model, mparams, mcfg, tiny_head_run)
    logits = np.asarray(model.target_view_logit(mparams, every))

    half = shift_view_logit(mparams, -float(np.median(logits)) + 1e-4)  # about half the frames in view
    kept = run.real_bank(model, half, mcfg, tiny_head_run, batch=3, in_view=True)
    assert 0 < len(kept) < len(every)
    np.testing.assert_allclose(kept, every[logits - np.median(logits) + 1e-4 > 0], atol=1e-5)
    assert len(run.real_bank(model, shift_view_logit(mparams, 1e4), mcfg, tiny_head_run, in_view=True)) == len(every)
    with pytest.raises(run.LearnError, match="puts the target in view in none of the"):
        run.real_bank(model, shift_view_logit(mparams, -1e4), mcfg, tiny_head_run, in_view=True)
    learn_cfg = cfg(tiny_head_run, "reinforce", "starts=real", "view_starts=true")
    monkeypatch.setattr(train, "load_run", lambda _: (model, shift_view_logit(mparams, -1e4), mcfg))
    with pytest.raises(run.LearnError, match="puts the target in view in none of the"):
        run.learn(str(tmp_path / "none"), learn_cfg, progress=False)
    assert not os.path.exists(tmp_path / "none")
    monkeypatch.setattr(train, "load_run", lambda _: (model, half, mcfg))
    last = run.learn(str(tmp_path / "half"), learn_cfg, progress=False)
    assert np.isfinite(last["return"])


def test_bad_inputs_are_clear_errors(tiny_run, tmp_path, capsys):
    with pytest.raises(ValueError, match="algo must be one of"):
        LearnConfig(algo="dqn")
    with pytest.raises(ValueError, match="penalty must be >= 0"):
        cfg(tiny_run, "reinforce", "penalty=-1")
    with pytest.raises(run.LearnError, match="model.ensemble=1"):
        run.learn(str(tmp_path / "pen"), cfg(tiny_run, "reinforce", "penalty=1"), progress=False)
    assert not os.path.exists(tmp_path / "pen")
    with pytest.raises(ValueError, match="margin=1 needs the avoid task; got task=approach"):
        cfg(tiny_run, "reinforce", "margin=1")
    with pytest.raises(run.LearnError, match="margin=1 needs the target head's in-view output"):
        run.learn(str(tmp_path / "margin"), cfg(tiny_run, "reinforce", "task=avoid", "margin=1"), progress=False)
    assert not os.path.exists(tmp_path / "margin")
    for name in ("aim", "reach", "stop", "shaping"):
        with pytest.raises(ValueError, match=f"{name}=1 needs the approach task .*; got task=avoid"):
            cfg(tiny_run, "reinforce", "task=avoid", f"{name}=1")
        with pytest.raises(ValueError, match=f"{name} must be >= 0"):
            cfg(tiny_run, "reinforce", f"{name}=-1")
        if name == "shaping":
            continue
        with pytest.raises(run.LearnError, match=f"{name}=1 needs the target head's in-view output \\(train the model with --set train.target_pos"):
            run.learn(str(tmp_path / name), cfg(tiny_run, "reinforce", f"{name}=1"), progress=False)
        assert not os.path.exists(tmp_path / name)
    with pytest.raises(ValueError, match="turn must be >= 0"):
        cfg(tiny_run, "reinforce", "turn=-0.5")
    with pytest.raises(ValueError, match="view_starts=true needs real starts .*; got starts=random"):
        cfg(tiny_run, "reinforce", "starts=random", "view_starts=true")
    with pytest.raises(run.LearnError, match="view_starts=true needs the target head's in-view output"):
        run.learn(str(tmp_path / "vs"), cfg(tiny_run, "reinforce", "view_starts=true"), progress=False)
    assert not os.path.exists(tmp_path / "vs")
    with pytest.raises(ValueError, match=r"init_action: d_v_cm=20 must lie strictly inside \(0, 20\)"):
        cfg(tiny_run, "reinforce", "init_action=[0,20,0]")
    with pytest.raises(ValueError, match=r"rl.lam must be in \[0, 1\], got 1.5"):
        cfg(tiny_run, "actor-critic", "rl.lam=1.5")
    with pytest.raises(ValueError, match="init_action must be 3 finite values"):
        cfg(tiny_run, "cmaes", "init_action=[0,10]")
    for bad in ("0", "-0.1"):
        with pytest.raises(ValueError, match="init_std must be a finite value > 0"):
            cfg(tiny_run, "reinforce", f"init_std={bad}")
    for bad in ("nan", "inf"):
        with pytest.raises(ValueError, match=f"config field 'init_std': '{bad}' is not a valid float"):
            cfg(tiny_run, "reinforce", f"init_std={bad}")
    with pytest.raises(ValueError, match="rl.batch must be >= 1"):
        cfg(tiny_run, "reinforce", "rl.batch=0")
    assert main(["learn", "--model", str(tmp_path / "nope"), "--algo", "reinforce", "--out", str(tmp_path / "x")]) == 2
    assert "config.json not found" in capsys.readouterr().err
    assert main(["evaluate", "--policy", str(tmp_path / "nothing")]) == 2
    assert "a `learn` output folder" in capsys.readouterr().err


@pytest.mark.parametrize("algo", ["reinforce", "cmaes"])
def test_noise_reaches_each_learners_dream(algo):
    """The dream's sigma changes the dreamed returns of the gradient learners and
    CMA-ES alike; the same sigma and key give the same numbers."""
    from dreamjax.learn import cmaes, reinforce
    from dreamjax.rng import make_key

    model, mparams, s0 = _untrained_model()
    maker = reinforce.make if algo == "reinforce" else cmaes.make
    c = cfg("unused", algo)
    sigma = 3.0 * jax.numpy.ones(model.cfg.state_shape())
    out = {}
    for name, noise in (("none", None), ("a", sigma), ("b", sigma)):
        learner = maker(model, mparams, c, noise=noise)
        _, out[name] = jax.jit(learner.update)(make_key(2), learner.init(make_key(3)), s0)
    assert out["a"]["return"] == out["b"]["return"]
    assert out["a"]["return"] != out["none"]["return"]


def test_dream_noise_is_tau_times_the_held_out_one_step_error(tiny_run, tmp_path):
    """noise tau: sigma = tau x the RMS one-step error over the model's held-out pairs;
    a run with it learns, deterministically, and differently from one without."""
    from dreamjax import data
    from dreamjax.dream import rollout as R
    from dreamjax.dream import train

    model, mparams, mcfg = train.load_run(tiny_run)
    held = json.load(open(os.path.join(tiny_run, "config.json")))["val_episodes"]
    rec = train.model_inputs(data.load(mcfg.data), mcfg.model).subset(held)
    states = R.encode_frames(model, mparams, rec.images)
    want = R.step_error(model, mparams, states[rec.pair_frame], rec.actions, states[rec.pair_frame + 1])
    np.testing.assert_allclose(run.dream_noise(model, mparams, mcfg, tiny_run, 2.0), 2.0 * want, rtol=1e-6)
    assert np.all(want > 0)
    outs = [str(tmp_path / n) for n in ("a", "b", "plain")]
    for out, tau in zip(outs, (1.0, 1.0, 0.0)):
        run.learn(out, cfg(tiny_run, "reinforce", f"noise={tau}", "rl.iterations=2"), progress=False)
    a, b, plain = (jax.tree_util.tree_leaves(actor(o)) for o in outs)
    assert all(np.array_equal(x, y) for x, y in zip(a, b))
    assert not all(np.array_equal(x, y) for x, y in zip(a, plain))
    with pytest.raises(ValueError, match="noise must be >= 0"):
        cfg(tiny_run, "reinforce", "noise=-1")
