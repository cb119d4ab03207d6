"""A toy Python plant for tests/test_loop_blocks.py: every joint a free inertia.

``q̈_i = τ_i / inertia`` per joint, no gravity, no coupling, no contact; integrated exactly
over the sample with the torque held (``q̇ += T τ/I``, ``q += T q̇ + T²/2 τ/I``); the brakes
stop every joint. The surface is evaluated at the tool point for the logged truth only. Its
one knob is ``[plant.toy] inertia``. It is the whole of what a new plant needs: this module
and one entry in ``palpate.sim.PLANTS``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pydantic import Field

from palpate.robots import chain
from palpate.sim.contact import surface_terms
from palpate.specs import Strict
from palpate.status import Status


class Knobs(Strict):
    """``[plant.toy]``."""

    inertia: float = Field(default=1.0, gt=0)  # [kg m²] of every joint


KNOBS_TABLE = "toy"
IMPULSIVE = False


@dataclass(frozen=True)
class Model:
    robot: chain.ChainParams
    surface: object
    T: float
    inertia: float


@dataclass
class Data:
    q: np.ndarray
    qd: np.ndarray


def make(built) -> tuple[Model, Data]:
    sc = built.scenario
    model = Model(built.robot.params, built.surface.params, float(sc.controller.T),
                  float(sc.plant.toy.inertia))
    return model, Data(built.q0.copy(), np.zeros(built.robot.n))


def truth_into(model: Model, data: Data, truth) -> None:
    truth.q[:] = data.q
    truth.qd[:] = data.qd
    phi, normal3, _, _, _ = surface_terms(model.robot, model.surface, data.q, data.qd)
    truth.phi[0] = phi
    truth.normal[:] = [normal3[c] if c < 3 else 0.0 for c in model.robot.task_rows]
    truth.x[:] = chain.forward_kinematics(model.robot, data.q)
    truth.lam[0] = 0.0
    truth.impulse[0] = 0.0


def advance(model: Model, data: Data, u, truth) -> Status:
    if u.brake[0] == 1:
        data.qd[:] = 0.0
        return Status.OK
    acc = u.tau / model.inertia
    data.q += model.T * data.qd + 0.5 * model.T**2 * acc
    data.qd += model.T * acc
    return Status.OK


def true_dynamics(built):
    return built.robot.params, np.zeros(built.robot.n)
