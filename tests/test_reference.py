"""The compiled kernels against their NumPy reference twins (same code, uncompiled)."""

from __future__ import annotations

import numpy as np

from palpate import functional, loop, reference
from palpate.control import controller as ctl
from palpate.scenarios import load_scenario
from palpate.scenarios.build import build
from palpate.status import Status


def _rel(a, b):
    return np.max(np.abs(a - b)) / max(np.max(np.abs(b)), 1e-300)


def _step(kernel, built, y):
    """One controller step of ``kernel`` (compiled or its reference) on fresh buffers;
    returns the buffers after it."""
    state = built.controller_state
    W = ctl.controller_work(built.robot.n, state.xhat.shape[0] - 2)
    _, (_, B, _, _) = functional.pure(kernel)(built.controller, W, ctl.controller_buffers(state),
                                              0.0, y)
    return B


def test_one_closed_loop_step_agrees_to_1e12():
    built = build(load_scenario("paper-simulation"))
    y = built.q0 + np.array([1e-4, -2e-4, 5e-5])
    B1 = _step(ctl.controller_step_into, built, y)
    B2 = _step(reference.pure(ctl.controller_step_into), built, y)
    assert _rel(B1.tau, B2.tau) <= 1e-12
    assert _rel(B1.xhat, B2.xhat) <= 1e-12
    assert abs(B1.lam_hat[0] - B2.lam_hat[0]) <= 1e-12 * abs(B2.lam_hat[0])


def test_short_rollout_agrees_with_noise_passed_in():
    built = build(load_scenario("paper-simulation", ["sensor.noise_std=1e-6", "seed=7",
                                                     "task.duration=0.04",
                                                     "settle_time_s=0.0"]))
    assert built.n_samples == 40
    logs = []
    for runner in (loop.run_samples, reference.pure(loop.run_samples)):
        status, log = loop.simulate(built, "rigid", runner)
        assert status == Status.OK and len(log.t) == 40
        logs.append(log)
    for a, b in zip(*logs, strict=True):
        np.testing.assert_array_equal(np.isnan(a), np.isnan(b))  # μ̂ is NaN without friction
        assert _rel(np.nan_to_num(a), np.nan_to_num(b)) <= 1e-12
