"""The imports follow the data flow: nothing imports what sits above it."""

import ast
import os
import subprocess
import sys

import pytest

SRC = os.path.join(os.path.dirname(__file__), "..", "src", "dreamjax")

# Bottom to top; a module may import only modules of a lower rank, or of its own package.
RANKS = {
    "errors": 0, "rng": 0, "config": 0, "needs": 0, "actions": 0, "geometry": 0, "filters": 0, "memory": 0, "draw": 0,
    "sharding": 0,
    "data": 1, "runs": 1,
    "model": 2, "world": 2,
    "dream": 3,
    "learn": 4,
    "robot": 4.5,  # numpy-only inference: the evaluations and the export use it, the model does not
    "evaluate": 5,
    "diagnose": 6, "export": 6,
    "recipes": 7,
    "bench": 8, "quickstart": 8,
    "__main__": 9,
}


def _unit(path: str) -> str:
    """'learn/run.py' -> 'learn'; 'config.py' -> 'config'."""
    first = path.split(os.sep)[0]
    return first[:-3] if first.endswith(".py") else first


def import_graph() -> dict:
    """{unit: set of dreamjax units it imports}, from every module's source."""
    graph = {}
    for root, _, files in os.walk(SRC):
        for name in files:
            if not name.endswith(".py"):
                continue
            path = os.path.join(root, name)
            rel = os.path.relpath(path, SRC)
            unit = _unit(rel)
            for node in ast.walk(ast.parse(open(path).read())):
                targets = []
                if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("dreamjax"):
                    parts = node.module.split(".")
                    targets = [parts[1]] if len(parts) > 1 else [a.name for a in node.names]
                elif isinstance(node, ast.Import):
                    targets = [a.name.split(".")[1] for a in node.names
                               if a.name.startswith("dreamjax.")]
                for t in targets:
                    if t != unit:
                        graph.setdefault(unit, set()).add(t)
            graph.setdefault(unit, set())
    return graph


def test_every_module_has_a_rank():
    assert set(import_graph()) <= set(RANKS) | {"__init__"}


def violations(graph: dict) -> list:
    return [f"{unit} imports {t}" for unit, ts in sorted(graph.items()) for t in sorted(ts)
            if unit in RANKS and RANKS[t] >= RANKS[unit]]


def test_imports_point_down_the_data_flow():
    graph = import_graph()
    assert not violations(graph), violations(graph)
    assert {"geometry", "model", "rng"} <= graph["dream"] and "world" not in graph["dream"]


def test_an_upward_import_is_caught():
    assert violations({"model": {"robot", "actions"}, "dream": {"evaluate"}}) == ["dream imports evaluate",
                                                                                "model imports robot"]


@pytest.mark.parametrize("module", ["dreamjax.dream.train", "dreamjax.dream.rollout", "dreamjax.dream.metrics",
                                    "dreamjax.learn.run", "dreamjax.learn.cmaes", "dreamjax.model.dreaming"])
def test_learning_loads_no_pybullet(module):
    code = f"import sys, {module}; sys.exit(3 if 'pybullet' in sys.modules else 0)"
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr or f"importing {module} loaded pybullet"


def test_the_robot_module_loads_no_jax():
    code = ("import sys, dreamjax.robot, dreamjax.robot.__main__; "
            "sys.exit(3 if {'jax', 'flax', 'optax', 'pybullet'} & set(sys.modules) else 0)")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr or "dreamjax.robot loaded jax, flax, optax or pybullet"
