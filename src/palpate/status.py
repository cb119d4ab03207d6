"""Run statuses: why a closed-loop run ended, with a human-readable message each.

The compiled loops return a status as a plain integer (numba code cannot return an enum),
so the values of :class:`Status` are fixed: they are the integers the kernels return, and
``Status(code)`` turns one back into its member::

    >>> Status(2).message
    'the tool left the surface (contact force < 0; on MuJoCo: no contact for 50 ms)'
"""

from __future__ import annotations

from enum import IntEnum, StrEnum, unique

__all__ = ["Outcome", "Status"]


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
    # safe stops of the supervisor (palpate.control.supervisor): the brakes engaged
    SAFE_STOP_TORQUE = 6
    SAFE_STOP_FORCE = 7
    SAFE_STOP_JOINT_LIMIT = 8
    SAFE_STOP_VELOCITY = 9
    SAFE_STOP_SENSOR = 10
    SAFE_STOP_STUCK_ENCODER = 11
    SAFE_STOP_RUNAWAY = 12

    @property
    def message(self) -> str:
        """The human-readable text of this status.

        Returns
        -------
        str
            ``"ok"`` for :attr:`OK`, else what made the run stop.
        """
        return _MESSAGES[self]

    @property
    def is_safe_stop(self) -> bool:
        """True for the supervisor's safe stops (``SAFE_STOP_*``).

        Returns
        -------
        bool
            Whether the run ended with the brakes engaged by the safety supervisor.
        """
        return self.name.startswith(_SAFE_STOP)

    @property
    def stop_reason(self) -> str | None:
        """The safe stop's reason, the member's name without ``SAFE_STOP_`` in lower case.

        Returns
        -------
        str or None
            ``"torque"``, ``"force"``, ``"joint_limit"``, ``"velocity"``, ``"sensor"``,
            ``"stuck_encoder"`` or ``"runaway"``; None for a status that is not a safe stop.
        """
        return self.name.removeprefix(_SAFE_STOP).lower() if self.is_safe_stop else None


_SAFE_STOP = "SAFE_STOP_"


_MESSAGES: dict[Status, str] = {
    Status.OK: "ok",
    Status.NOT_FINITE: "a state or torque became NaN/inf",
    Status.LOST_CONTACT: ("the tool left the surface (contact force < 0; on MuJoCo: no contact "
                          "for 50 ms)"),
    Status.IK_FAILED: ("inverse kinematics of the reference failed (target unreachable or "
                       "singular)"),
    Status.SATURATED: "a joint torque stayed at its limit for longer than the allowed time",
    Status.RUNAWAY: "a joint velocity exceeded 10x its limit",
    Status.SAFE_STOP_TORQUE: ("safe stop: the command was not finite or stayed at a torque "
                              "limit for longer than supervisor.max_saturation_s"),
    Status.SAFE_STOP_FORCE: "safe stop: the estimated contact force exceeded its limit",
    Status.SAFE_STOP_JOINT_LIMIT: "safe stop: a joint reading reached its position limit",
    Status.SAFE_STOP_VELOCITY: "safe stop: an estimated joint velocity exceeded its limit",
    Status.SAFE_STOP_SENSOR: ("safe stop: no valid joint reading (missing, NaN/inf or a "
                              "spike) for longer than supervisor.watchdog_s"),
    Status.SAFE_STOP_STUCK_ENCODER: ("safe stop: a joint's encoder stood still while its "
                                     "reference moved (stuck encoder or blocked joint)"),
    Status.SAFE_STOP_RUNAWAY: ("safe stop: the joint readings ran away, each farther past "
                               "the jump gate than the last, for longer than "
                               "supervisor.watchdog_s: the arm moves faster than the "
                               "controller's model allows (a runaway or a model mismatch, "
                               "e.g. rotor inertia missing from the model), not a sensor "
                               "fault"),
}


@unique
class Outcome(StrEnum):
    """How one run of a sweep, a comparison or a tune ended, as its record says.

    String-valued: a record (``runs/<id>.json``, ``results.parquet``, ``compare.json``)
    stores the value, ``"ok"``, ``"stopped"`` or ``"failed"``, as it always has, and a
    member compares equal to it (``Outcome.OK == "ok"``).
    """

    OK = "ok"  # the run reached its end
    STOPPED = "stopped"  # the closed loop stopped early (a Status other than OK)
    FAILED = "failed"  # the run raised or did not validate: no metrics

    @classmethod
    def of(cls, ok: bool) -> Outcome:
        """The outcome of a closed-loop run that reached its end (``ok``) or stopped."""
        return cls.OK if ok else cls.STOPPED
