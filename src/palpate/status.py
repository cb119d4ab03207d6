"""Run statuses: why a closed-loop run ended, with a human-readable message each.

The compiled loops return a status as a plain integer (numba code cannot return an enum),
so the values of :class:`Status` are fixed: they are the integers the kernels return, and
``Status(code)`` turns one back into its member::

    >>> Status(2).message
    'the tool left the surface (contact force < 0; on MuJoCo: no contact for 50 ms)'
"""

from __future__ import annotations

from enum import IntEnum, unique

__all__ = ["Status"]


@unique
class Status(IntEnum):
    """Why a run ended: ``OK`` when it reached its end, otherwise the reason it stopped.

    Members compare equal to the integers the compiled loops return
    (``Status.LOST_CONTACT == 2``), so they can be passed to and compared with numba code.
    """

    OK = 0
    NOT_FINITE = 1
    LOST_CONTACT = 2
    IK_FAILED = 3
    SATURATED = 4
    RUNAWAY = 5

    @property
    def message(self) -> str:
        """The human-readable text of this status.

        Returns
        -------
        str
            ``"ok"`` for :attr:`OK`, else what made the run stop.
        """
        return _MESSAGES[self]


_MESSAGES: dict[Status, str] = {
    Status.OK: "ok",
    Status.NOT_FINITE: "a state or torque became NaN/inf",
    Status.LOST_CONTACT: ("the tool left the surface (contact force < 0; on MuJoCo: no contact "
                          "for 50 ms)"),
    Status.IK_FAILED: ("inverse kinematics of the reference failed (target unreachable or "
                       "singular)"),
    Status.SATURATED: "a joint torque stayed at its limit for longer than the allowed time",
    Status.RUNAWAY: "a joint velocity exceeded 10x its limit",
}
