"""The compiled kernels against their NumPy reference twins (same code, uncompiled)."""

from __future__ import annotations

import numpy as np

from palpate import loop, reference
from palpate.control.controller import controller_step
from palpate.scenarios import load_scenario
from palpate.scenarios.build import build


def _rel(a, b):
    return np.max(np.abs(a - b)) / max(np.max(np.abs(b)), 1e-300)


def test_one_closed_loop_step_agrees_to_1e12():
    built = build(load_scenario("paper-simulation"))
    y = built.q0 + np.array([1e-4, -2e-4, 5e-5])
    s1, tau1, e1 = controller_step(built.controller, built.controller_state, 0.0, y)
    s2, tau2, e2 = reference.pure(controller_step)(built.controller, built.controller_state,
                                                   0.0, y)
    assert _rel(tau1, tau2) <= 1e-12
    assert _rel(s1.xhat, s2.xhat) <= 1e-12
    assert abs(e1.lam_hat - e2.lam_hat) <= 1e-12 * abs(e2.lam_hat)


def test_short_rollout_agrees_with_noise_passed_in():
    built = build(load_scenario("paper-simulation", ["sensor.noise_std=1e-6", "seed=7"]))
    logs = []
    for fn in (loop.rollout, reference.pure(loop.rollout)):
        log = loop.allocate_log(40, 3)
        status, k, _, _ = fn(built.plant, built.sensor, built.controller, built.plant_state,
                             built.sensor_state, built.controller_state, built.noise,
                             built.substeps, built.robot.velocity_limits, 0.5, log)
        assert status == loop.OK and k == 40
        logs.append(log)
    for a, b in zip(*logs, strict=True):
        assert _rel(a, b) <= 1e-12
