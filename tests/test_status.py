"""The run-status enum: stable integer values (the compiled loops return ints) and texts."""

from __future__ import annotations

import doctest

import pytest
from numba import njit

from palpate import status
from palpate.status import Status

EXPECTED = {"OK": 0, "NOT_FINITE": 1, "LOST_CONTACT": 2, "IK_FAILED": 3, "SATURATED": 4,
            "RUNAWAY": 5, "SAFE_STOP_TORQUE": 6, "SAFE_STOP_FORCE": 7,
            "SAFE_STOP_JOINT_LIMIT": 8, "SAFE_STOP_VELOCITY": 9, "SAFE_STOP_SENSOR": 10,
            "SAFE_STOP_STUCK_ENCODER": 11, "SAFE_STOP_RUNAWAY": 12}


def test_members_and_values_are_fixed():
    assert {m.name: m.value for m in Status} == EXPECTED


@njit
def _compiled_status(code):
    # what the compiled loop does: return a member chosen at run time
    for member in (Status.OK, Status.NOT_FINITE, Status.LOST_CONTACT, Status.IK_FAILED,
                   Status.SATURATED, Status.RUNAWAY, Status.SAFE_STOP_TORQUE,
                   Status.SAFE_STOP_FORCE, Status.SAFE_STOP_JOINT_LIMIT,
                   Status.SAFE_STOP_VELOCITY, Status.SAFE_STOP_SENSOR,
                   Status.SAFE_STOP_STUCK_ENCODER, Status.SAFE_STOP_RUNAWAY):
        if member == code:
            return member
    return Status.OK


@pytest.mark.parametrize("member", list(Status), ids=lambda m: m.name)
def test_members_cross_compiled_code_as_themselves(member):
    code = _compiled_status(int(member))
    assert code == member and Status(code) is member
    assert isinstance(member, int) and int(member) == member.value


@pytest.mark.parametrize("member", list(Status), ids=lambda m: m.name)
def test_every_member_has_a_message(member):
    assert isinstance(member.message, str) and member.message


def test_messages_are_distinct_and_ok_is_ok():
    assert Status.OK.message == "ok"
    assert len({m.message for m in Status}) == len(Status)


def test_safe_stops_and_their_reasons():
    stops = [m for m in Status if m.is_safe_stop]
    assert [m.stop_reason for m in stops] == ["torque", "force", "joint_limit", "velocity",
                                              "sensor", "stuck_encoder", "runaway"]
    assert all(m.message.startswith("safe stop: ") for m in stops)
    assert all(m.stop_reason is None and not m.message.startswith("safe stop")
               for m in Status if m not in stops)


def test_unknown_code_is_rejected():
    with pytest.raises(ValueError, match="13"):
        Status(13)


def test_module_doctest():
    result = doctest.testmod(status, raise_on_error=False, verbose=False)
    assert result.attempted >= 1 and result.failed == 0
