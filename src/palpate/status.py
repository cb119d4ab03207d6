"""How a run ended: one enumeration with its messages (compiled kernels return its codes)."""

from __future__ import annotations

from enum import IntEnum


class Status(IntEnum):
    """The outcome of a closed-loop run (numba kernels return these as integers)."""

    OK = 0
    NOT_FINITE = 1
    LOST_CONTACT = 2
    IK_FAILED = 3
    SATURATED = 4
    RUNAWAY = 5

    @property
    def message(self) -> str:
        """What the status means, for people."""
        return _MESSAGES[self]


_MESSAGES = {
    Status.OK: "ok",
    Status.NOT_FINITE: "a state or torque became NaN/inf",
    Status.LOST_CONTACT: ("the tool left the surface (contact force < 0; on MuJoCo: no contact "
                          "for 50 ms)"),
    Status.IK_FAILED: "inverse kinematics of the reference failed (target unreachable or singular)",
    Status.SATURATED: "a joint torque stayed at its limit for longer than the allowed time",
    Status.RUNAWAY: "a joint velocity exceeded 10x its limit",
}
