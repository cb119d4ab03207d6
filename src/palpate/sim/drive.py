"""The drive layer: the controller's joint torque through the robot's torque interface.

The mirror of the sensor layer (:mod:`palpate.sim.sensor`) on the command side. The
controller always computes the total joint torque ``τ`` of eq. (1), its gravity model
included; a robot's torque interface may expect something else, and the drive adapter
converts on both ends, as the sensor's OpenHaptics adapter does for the Touch's joint
convention:

``τ_applied = from_drive(g(q), to_drive(ĝ(y), τ))``

Drive conventions (``adapter``):

* ``DIRECT``: the motors take the joint torque (the Touch, the CRS): nothing to convert.
* ``FRANKA``: Franka's FCI torque interface (the Panda) compensates gravity itself: the
  commanded torque excludes gravity and the robot adds ``g(q)`` from its own model. The
  driver on the controller's side sends the command ``c = τ − ĝ(y)`` (``to_drive``, the
  controller's model at the reading it used) and the robot applies ``c + g(q)``
  (``from_drive``, the plant's own model at its joint position), held over the sample like
  ``τ``. The round trip is ``τ`` when the two models agree at the same ``q``; with model
  error the controller's gravity error drops out of the applied torque (the robot's own
  compensation replaces it), as on the real arm. Any arm may use it: other gravity-
  compensating torque interfaces (KUKA's FRI in torque mode, say) behave the same.

In the closed loop (:func:`palpate.loop.run_samples`) :func:`drive_into` turns the
supervisor's ``u.tau`` into the applied torque before the health check and the plant; the
log's ``tau`` is the applied torque (the plant saturates it at the motors' limits). With the
brakes engaged nothing is converted (``u.tau`` stays 0). Driving a real Panda from
``palpate.Controller``, send ``to_drive(FRANKA, gravity, tau)`` with libfranka's gravity
vector (or the controller's model's) at the measured ``q``.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba.core.extending import overload

from palpate._jit import OVERLOAD_OPTIONS, linked
from palpate.pair import Pair
from palpate.robots.chain import (
    ChainParams,
    ChainWork,
    chain_work,
    gravity_into,
)

DIRECT = 0
FRANKA = 1

ADAPTERS = {"direct": DIRECT, "franka": FRANKA}  # the scenario's plant.drive


class DirectDrive(NamedTuple):
    """A drive that takes the joint torque: nothing to convert."""

    adapter: int  # DIRECT


class FrankaDrive(NamedTuple):
    """Franka's torque interface: the robot compensates gravity itself."""

    adapter: int  # FRANKA
    driver: ChainParams  # the model the driver subtracts gravity with (the controller's)
    device: ChainParams  # the model the robot adds gravity with (the plant's own)


DriveParams = DirectDrive | FrankaDrive


class DriveWork(NamedTuple):
    """Scratch of :func:`drive_into` (allocate once with :func:`drive_work`)."""

    chain: ChainWork  # frames and bodies of one gravity evaluation
    gravity: np.ndarray  # (n,) one side's gravity torques


def drive_work(n: int) -> DriveWork:
    """A zeroed :class:`DriveWork` for ``n`` joints."""
    return DriveWork(chain_work(n), np.zeros(n))


def drive_params(adapter: str, driver: ChainParams, device: ChainParams) -> DriveParams:
    """The drive parameters of a scenario's ``plant.drive``.

    Each convention is its own type, so that the compiled loop holds the code of its own
    drive only: a direct drive's :func:`drive_into` compiles to nothing (the loop of every
    scenario without a gravity-compensating interface compiles and runs as before).

    Parameters
    ----------
    adapter : str
        ``"direct"`` or ``"franka"`` (the schema's choices).
    driver : ChainParams
        The controller's model (its gravity is subtracted from the command).
    device : ChainParams
        The plant's own model (its gravity is added by the robot).
    """
    if ADAPTERS[adapter] == FRANKA:
        return FrankaDrive(FRANKA, driver, device)
    return DirectDrive(DIRECT)


def to_drive(adapter: int, gravity: np.ndarray, tau: np.ndarray) -> np.ndarray:
    """The command sent to the robot for the joint torque ``tau``.

    Parameters
    ----------
    adapter : int
        ``DIRECT`` or ``FRANKA``.
    gravity : ndarray (n,)
        ``ĝ(q)`` of eq. (1) of the driver's model at the measured ``q`` (used by ``FRANKA``).
    tau : ndarray (n,)
        The total joint torque [N m] (the controller's output).

    Returns
    -------
    ndarray (n,)
        ``τ − ĝ(q)`` for ``FRANKA``, a copy of ``τ`` for ``DIRECT``.
    """
    if adapter == FRANKA:
        return tau - gravity
    return tau.copy()


def from_drive(adapter: int, gravity: np.ndarray, command: np.ndarray) -> np.ndarray:
    """The joint torque the robot applies for a command (:func:`to_drive` inverted).

    Parameters
    ----------
    adapter : int
        ``DIRECT`` or ``FRANKA``.
    gravity : ndarray (n,)
        ``g(q)`` of eq. (1) of the robot's own model at its ``q`` (used by ``FRANKA``).
    command : ndarray (n,)
        The command received [N m].

    Returns
    -------
    ndarray (n,)
        ``c + g(q)`` for ``FRANKA``, a copy of ``c`` for ``DIRECT``.
    """
    if adapter == FRANKA:
        return command + gravity
    return command.copy()


def drive_into(D, DW, y, q, u, n):
    """The applied torque for the command ``u.tau``, in place (see the module docstring).

    ``y`` is the reading the controller used (the driver's side), ``q`` the true joint
    position (the robot's side). A direct drive, or the brakes engaged: ``u.tau`` is left
    as it is. ``FRANKA``: ``u.tau ← (u.tau − ĝ(y)) + g(q)``, in the order of
    :func:`from_drive` of :func:`to_drive`. In compiled code the overload below picks the
    drive's code by its type.
    """
    if D.adapter != FRANKA or u.brake[0] == 1:
        return
    franka_into(D, DW, y, q, u, n)


@linked
def franka_into(D, DW, y, q, u, n):
    """Franka's ``u.tau ← (u.tau − ĝ(y)) + g(q)`` (:func:`drive_into`), in place."""
    g = DW.gravity
    gravity_into(D.driver, y, DW.chain, g)
    for i in range(n):
        u.tau[i] = u.tau[i] - g[i]  # the command sent over the torque interface
    gravity_into(D.device, q, DW.chain, g)
    for i in range(n):
        u.tau[i] = u.tau[i] + g[i]  # the robot's own gravity compensation


def kernels(D, DW, y, q, u) -> list[tuple]:
    """The drive's compiled kernels with arguments of the types the closed loop passes
    (none for a direct drive), for compiling them ahead of the loop
    (:mod:`palpate._compile_split`)."""
    if isinstance(D, FrankaDrive):
        return [(franka_into, (D, DW, y, q, u, y.shape[0]))]
    return []


@overload(drive_into, inline="always", jit_options=OVERLOAD_OPTIONS)
def _drive_into_compiled(D, DW, y, q, u, n):
    if getattr(D, "instance_class", None) is DirectDrive:
        def direct(D, DW, y, q, u, n):
            return None

        return direct

    def franka(D, DW, y, q, u, n):
        if u.brake[0] == 1:
            return
        franka_into(D, DW, y, q, u, n)

    return franka


def make(built) -> Pair:
    """The torque interface of a built scenario, ``(drive params, DriveWork)``."""
    return Pair(built.drive, drive_work(built.robot.n))
