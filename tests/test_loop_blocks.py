"""The closed loop's blocks: pairs made by their modules, and a plant added by registration.

A toy plant (``tests/toy_plant.py``: free joint inertias, its knob ``[plant.toy]
inertia``) enters ``palpate.sim.PLANTS`` with one entry; the scenario's ``[plant]`` then
has its table, and ``palpate.loop.simulate`` runs it (interpreted, as every Python plant).
"""

from __future__ import annotations

import ast
import inspect
from pathlib import Path

import numpy as np
import pytest
from pydantic import Field, ValidationError, create_model

import palpate
from palpate import loop, sim
from palpate.scenarios import load_scenario, schema
from palpate.scenarios.build import build

SHORT = ["task.duration=0.03", "settle_time_s=0.0"]


@pytest.fixture
def toy(monkeypatch):
    """The toy plant registered as ``"toy"``, and a scenario model whose ``[plant]`` is
    derived again from the registry (the schema is derived once, at import)."""
    monkeypatch.setitem(sim.PLANTS, "toy", "toy_plant")
    plant = schema.plant_spec()
    return create_model("ToyScenario", __base__=schema.Scenario,
                        plant=(plant, Field(default_factory=plant)))


def test_the_loop_takes_at_most_nine_named_pairs():
    params = list(inspect.signature(loop.run_samples.py_func).parameters)
    assert len(params) <= 9
    assert params == list(loop.LoopArgs._fields)


def test_a_registered_plant_gets_its_knobs_and_runs_through_simulate(toy):
    base = load_scenario("paper-simulation", SHORT)
    raw = base.model_dump()
    raw["plant"].update(type="toy", toy={"inertia": 2.5})
    sc = toy.model_validate(raw)
    assert sc.plant.toy.inertia == 2.5 and sc.plant.substeps == 1  # the rigid keys stay
    raw["plant"]["toy"] = {"inertia": -1.0}
    with pytest.raises(ValidationError) as err:
        toy.model_validate(raw)
    assert err.value.errors()[0]["loc"] == ("plant", "toy", "inertia")

    built = build(sc)
    status, log = loop.simulate(built, "toy")
    K, T, inertia = len(log.t), sc.controller.T, 2.5
    assert K >= 10, status
    # the log is the toy's physics: q̈ = τ / I with the logged command held over T
    acc = log.tau[:-1] / inertia
    np.testing.assert_allclose(log.qd[1:], log.qd[:-1] + T * acc, rtol=0, atol=1e-12)
    np.testing.assert_allclose(log.q[1:], log.q[:-1] + T * log.qd[:-1] + 0.5 * T**2 * acc,
                               rtol=0, atol=1e-12)
    assert np.abs(log.tau).max() > 0.1  # the controller acted on it
    np.testing.assert_array_equal(log.q[0], built.q0)
    # the truth is the scenario's surface at the toy's tool point: on it at the start
    assert abs(log.phi[0]) < 1e-9
    assert np.all(log.lam == 0.0)


def test_the_plant_of_a_scenario_is_built_by_its_module():
    built = build(load_scenario("paper-simulation", SHORT))
    assert not hasattr(built, "plant")
    model, _ = sim.plant_module("rigid").make(built)
    assert model.robot is built.robot.params and model.substeps == built.scenario.plant.substeps
    np.testing.assert_array_equal(loop.loop_params(built).torque_limit, model.torque_limit)


def _compares_a_plant_name(tree: ast.AST) -> list[int]:
    names = set(sim.PLANTS)
    return [node.lineno for node in ast.walk(tree) if isinstance(node, ast.Compare)
            and any(isinstance(c, ast.Constant) and c.value in names
                    for c in [node.left, *node.comparators])]


def test_no_module_outside_sim_compares_a_plant_name():
    root = Path(palpate.__file__).parent
    found = {str(p.relative_to(root)): lines for p in sorted(root.rglob("*.py"))
             if "sim" not in p.relative_to(root).parts[:1]
             and (lines := _compares_a_plant_name(ast.parse(p.read_text())))}
    assert found == {}
