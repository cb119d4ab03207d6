"""The output-feedback controller: one pure step composing the paper's blocks.

::

    y_k (sampled, quantized joint positions) ──┐      τ_{k−1} (own past command)
                                               v          v
                           ┌─────────── observer (16)-(21) ───────────┐
                           │ q̂2 (velocity)          ẑ1 (contact term) │
                           │                           v              │
                           │              force estimate (23) -> λ̂    │
                           │                           v              │
                           │        normal estimator (24)-(26) -> Ĵ_φx│
                           v                           v              │
                  control law (29)-(34) <── planner (27), (28), IK ───┘
                           │                 (x_d, q_d, q̇_d, λ_d)
                           v
                          τ_k

The step sees only a :class:`~palpate.sim.sensor.Measurement` (time and joint positions)
and its own state, which holds its past command: no plant state type reaches it.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit

from palpate.control import estimators, law, observer, planner
from palpate.control.planner import PlannerParams
from palpate.robots import chain
from palpate.robots.chain import ChainParams


class ControllerParams(NamedTuple):
    """Frozen controller parameters (validated once by the scenario layer)."""

    robot: ChainParams  # the controller's model (may differ from the plant's)
    T: float  # sample period [s]
    obs_gains: np.ndarray  # (p + 2,) λ_0 .. λ_{p+1}
    Kp: np.ndarray  # (n,)
    Kv: np.ndarray  # (n,)
    Ki: np.ndarray  # (n,)
    kFi: float
    gamma: float
    eps: float
    estimator_variant: int  # estimators.PROJECTED or LOWPASS
    signed_force: bool
    free_motion: bool
    planner: PlannerParams


class ControllerState(NamedTuple):
    """Everything the controller carries from one sample to the next."""

    xhat: np.ndarray  # (p + 2, n) observer state
    J_hat: np.ndarray  # (n,) unit normal estimate Ĵ_φxᵀ
    x_a: np.ndarray  # (n,) filter (27)
    int_e1: np.ndarray  # (n,) ∫ e1
    dF: float  # ΔF̄ of (34)
    tau: np.ndarray  # (n,) last command
    q_d: np.ndarray  # (n,) last joint reference (IK hint)


class Estimates(NamedTuple):
    """The controller's internal signals at one sample (for logging)."""

    lam_hat: float
    J_hat: np.ndarray
    x: np.ndarray
    reference: planner.Reference


@njit(cache=True)
def controller_step(P, state, t, y):
    """One control sample at time ``t`` from the reading ``y``; returns (state, τ, Estimates)."""
    xhat = observer.observer_step(P.robot, P.obs_gains, P.T, state.xhat, y, state.tau)
    f_hat = estimators.force_vector(P.robot, y, xhat[2])
    lam_hat = estimators.force_estimate(f_hat, state.J_hat, P.signed_force)
    rate = estimators.normal_rate(f_hat, lam_hat, state.J_hat, P.gamma, P.eps,
                                  P.estimator_variant)
    J_hat = estimators.normal_step(state.J_hat, rate, P.T)
    x = chain.forward_kinematics(P.robot, y)
    ref, xa_rate = planner.plan(P.planner, P.robot, t, x, state.x_a, J_hat, rate, state.q_d)
    e1 = y - ref.q_d
    J = chain.jacobian(P.robot, y)
    lam_d = ref.lam_d
    kFi = P.kFi
    if P.free_motion:
        lam_d = 0.0
        kFi = 0.0
    tau = law.hybrid_torque(J, J_hat, e1, xhat[1], ref.qd_d, state.int_e1, lam_d, state.dF,
                            P.Kp, P.Kv, P.Ki, kFi, P.free_motion)
    new_state = ControllerState(
        xhat,
        J_hat,
        state.x_a + P.T * xa_rate,
        state.int_e1 + P.T * e1,
        state.dF + P.T * (lam_hat - lam_d),
        tau,
        ref.q_d,
    )
    return new_state, tau, Estimates(lam_hat, J_hat, x, ref)


def initial_state(P: ControllerParams, q0: np.ndarray, J_hat0: np.ndarray) -> ControllerState:
    """Cold start at rest at the reading ``q0`` with the initial normal guess ``J_hat0``."""
    p = P.obs_gains.shape[0] - 2
    n = q0.shape[0]
    x0 = chain.forward_kinematics(P.robot, q0)
    return ControllerState(
        xhat=observer.initial_observer_state(q0, p),
        J_hat=np.asarray(J_hat0, dtype=float) / np.linalg.norm(J_hat0),
        x_a=x0.copy(),
        int_e1=np.zeros(n),
        dF=0.0,
        tau=np.zeros(n),
        q_d=q0.copy(),
    )


class Controller:
    """Real-time API for a user's own servo loop: ``tau = controller.step(t, q_measured)``.

    A thin wrapper over :func:`controller_step` that keeps the state between calls and
    writes the torque into a preallocated buffer (the returned array is that buffer).

    Parameters
    ----------
    config : Scenario or str
        A scenario (or a built-in name / TOML path) whose controller, robot model, task and
        initial normal guess are used; the state starts at the scenario's start pose.
    """

    def __init__(self, config):
        from palpate.scenarios import Scenario, load_scenario
        from palpate.scenarios.build import build

        scenario = config if isinstance(config, Scenario) else load_scenario(str(config))
        built = build(scenario)
        self._init(built.controller, built.controller_state)

    @classmethod
    def from_params(cls, params: ControllerParams, state: ControllerState) -> Controller:
        """A controller from already-built parameters and state."""
        self = cls.__new__(cls)
        self._init(params, state)
        return self

    def _init(self, params: ControllerParams, state: ControllerState) -> None:
        self.params = params
        self.state = state
        self.tau = np.zeros(state.tau.shape[0])
        self.estimates: Estimates | None = None

    def step(self, t: float, q_measured: np.ndarray) -> np.ndarray:
        """Advance one sample with the joint positions read at ``t``; returns ``τ``."""
        self.state, tau, self.estimates = controller_step(
            self.params, self.state, float(t), np.asarray(q_measured, dtype=float))
        self.tau[:] = tau
        return self.tau
