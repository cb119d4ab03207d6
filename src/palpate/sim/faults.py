"""The fault layer: what goes wrong between the world and the controller.

Faults belong to the sensor and the world, never to the controller: the controller sees
a fault only through its readings ``y_k`` (or through the motion an external force
causes). A scenario lists them as an array of tables ``[[faults]]``
(:class:`FaultSpec`, validated once); :func:`fault_params` turns them into the frozen
arrays :class:`FaultParams` at build time, with every time converted to sample indices,
and the closed loop (:func:`palpate.loop.run_samples`) calls two kernels per sample::

    sense_into(sensor, held, truth.q, noise[k], y, n)         # y_k
    reading_faults_into(faults, fault_state, k, truth, y, n)  # y_k as the driver delivers it
    ...
    pull_into(faults, k, u.f_ext)                             # the world's force on the tool

A fault is active on the samples ``k`` with ``start ≤ k < stop``, ``t_k = k T``:
``start`` is the first sample at or after ``t_s``; ``stop`` is ``start + samples``, or the
first sample at or after ``t_s + duration_s`` (at least one sample).

Reading faults, applied in the order listed, on one joint (``joint``) or all (``None``):

* ``dropout``: the driver repeats the last reading it delivered (``samples``, default 1);
* ``nan``: the reading is NaN (``samples`` or ``duration_s``, default 1 sample);
* ``stuck``: the encoder stops counting at ``t_s``: the reading keeps the value it had at
  ``start`` (to the end of the run, or for ``samples``/``duration_s``);
* ``spike``: ``+ magnitude`` [rad] on the reading for one sample;
* ``jitter``: the reading of one sample is taken ``δ = delay_fraction · T`` late (early
  when negative): to first order ``y += δ q̇_true`` (the true velocity at ``t_k``; the
  shifted value is not re-quantized).

World fault:

* ``external_pull``: the force ``force`` [N] (world frame) on the tool point during
  ``[t_s, t_s + duration_s)``, written into the plant input ``u.f_ext``; the plant adds
  ``J_v(q)ᵀ f_ext`` to the joint torques (:mod:`palpate.sim.inputs`).

With no faults both kernels return after one comparison and leave ``y`` and ``u.f_ext``
as they were, so every number of a run without faults is unchanged. Both are fused
(:data:`palpate._jit.fused`) into the loop: called, each passed its ~15 arrays on the stack
at every sample, and the closed loop measured 0.2 µs/step slower.
"""

from __future__ import annotations

import math
from enum import IntEnum, unique
from typing import Annotated, Literal, NamedTuple

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from palpate._jit import fused
from palpate.errors import InputError
from palpate.pair import Pair


@unique
class FaultKind(IntEnum):
    """The fault types by their codes in :attr:`FaultParams.kind` (the kernels compare the
    ``int64`` codes with these members, compile-time constants); ``FaultKind(code).label``
    is the type's name in a scenario (``"external_pull"``)."""

    DROPOUT = 0
    NAN = 1
    STUCK = 2
    SPIKE = 3
    JITTER = 4
    EXTERNAL_PULL = 5

    @property
    def label(self) -> str:
        """The fault type as a scenario's ``[[faults]]`` table names it."""
        return self.name.lower()


DROPOUT, NAN, STUCK, SPIKE, JITTER, EXTERNAL_PULL = FaultKind

FAULT_TYPES = tuple(k.label for k in FaultKind)
"""The fault types, in the order of their codes."""

SAMPLE_TOL = 1e-9  # of a sample: a time within it of a sample instant is that instant

# which optional keys each type takes (``t_s`` and ``type`` always)
_ALLOWED = {
    "dropout": {"samples", "duration_s", "joint"},
    "nan": {"samples", "duration_s", "joint"},
    "stuck": {"samples", "duration_s", "joint"},
    "spike": {"magnitude", "joint"},
    "jitter": {"delay_fraction", "joint"},
    "external_pull": {"samples", "duration_s", "force"},
}
_REQUIRED = {"spike": ("magnitude",), "jitter": ("delay_fraction",),
             "external_pull": ("force",)}
_OPTIONAL_KEYS = ("samples", "duration_s", "joint", "magnitude", "delay_fraction", "force")


class FaultSpec(BaseModel):
    """One injected fault (a table of the scenario's ``[[faults]]`` array).

    Attributes
    ----------
    type : {"dropout", "nan", "stuck", "spike", "jitter", "external_pull"}
        What goes wrong (see the module docstring).
    t_s : float
        Start time [s], ``0 ≤ t_s`` and within ``task.duration``.
    samples : int, optional
        Duration in control samples (dropout, nan, stuck, external_pull).
    duration_s : float, optional
        Duration [s] (instead of ``samples``); required, one or the other, for
        external_pull.
    joint : int, optional
        The joint whose reading is affected (0-based); ``None``: every joint.
    magnitude : float, optional
        The spike [rad], nonzero (spike only, required).
    delay_fraction : float, optional
        The sampling delay in control periods, in [-1, 1] (jitter only, required).
    force : (3,) float, optional
        The pull [N], world frame, on the tool point (external_pull only, required).
    """

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    type: Literal["dropout", "nan", "stuck", "spike", "jitter", "external_pull"]
    t_s: Annotated[float, Field(ge=0)]
    samples: Annotated[int, Field(ge=1)] | None = None
    duration_s: Annotated[float, Field(gt=0)] | None = None
    joint: Annotated[int, Field(ge=0)] | None = None
    magnitude: float | None = None
    delay_fraction: Annotated[float, Field(ge=-1, le=1)] | None = None
    force: tuple[float, float, float] | None = None

    @model_validator(mode="after")
    def _keys_of_the_type(self):
        given = {k for k in _OPTIONAL_KEYS if getattr(self, k) is not None}
        extra = sorted(given - _ALLOWED[self.type])
        if extra:
            allowed = ", ".join(sorted(_ALLOWED[self.type])) or "none"
            raise ValueError(f"{', '.join(extra)}: not a key of fault type {self.type!r} "
                             f"(its optional keys: {allowed})")
        for key in _REQUIRED.get(self.type, ()):
            if getattr(self, key) is None:
                raise ValueError(f"fault type {self.type!r} needs {key}")
        if self.samples is not None and self.duration_s is not None:
            raise ValueError("give samples or duration_s, not both")
        if self.type == "external_pull" and self.samples is None and self.duration_s is None:
            raise ValueError("fault type 'external_pull' needs duration_s (or samples)")
        if self.type == "spike" and self.magnitude == 0.0:
            raise ValueError("magnitude: a spike of 0 rad changes nothing; allowed: nonzero")
        return self

    def window(self, T: float, n_samples: int) -> tuple[int, int]:
        """The samples ``start ≤ k < stop`` on which the fault is active.

        Parameters
        ----------
        T : float
            Control period [s].
        n_samples : int
            Samples of the run (a persistent ``stuck`` lasts to the end).

        Returns
        -------
        (int, int)
            ``start``: the first sample at or after ``t_s``; ``stop``: ``start + samples``,
            the first sample at or after ``t_s + duration_s`` (at least ``start + 1``), or
            ``n_samples`` for a stuck encoder without a duration; one sample for spike and
            jitter, and one by default for dropout and nan.
        """
        start = math.ceil(self.t_s / T - SAMPLE_TOL)
        if self.samples is not None:
            return start, start + self.samples
        if self.duration_s is not None:
            stop = math.ceil((self.t_s + self.duration_s) / T - SAMPLE_TOL)
            return start, max(stop, start + 1)
        if self.type == "stuck":
            return start, max(n_samples, start + 1)
        return start, start + 1


def check_windows(faults: tuple[FaultSpec, ...], T: float, n_samples: int) -> None:
    """Every fault starts and ends within the run (``ValueError`` naming the fault).

    Parameters
    ----------
    faults : tuple of FaultSpec
        The scenario's faults.
    T : float
        Control period [s].
    n_samples : int
        Samples of the run, ``task.duration / T``.
    """
    duration = n_samples * T
    last = (n_samples - 1) * T
    for i, f in enumerate(faults):
        # in seconds first: a huge t_s or duration_s must not reach the sample arithmetic
        if not f.t_s <= last + SAMPLE_TOL * T:
            raise ValueError(f"faults.{i}.t_s = {f.t_s} s starts after the last sample; "
                             f"allowed: 0 to {last:.12g} s (task.duration = "
                             f"{duration:.12g} s at controller.T = {T:g} s)")
        too_long = (f.duration_s is not None and not f.duration_s <= duration) or (
            f.samples is not None and not f.samples <= n_samples)
        stop = 0 if too_long else f.window(T, n_samples)[1]
        if too_long or stop > n_samples:
            what = (f"samples = {f.samples}" if f.samples is not None
                    else f"duration_s = {f.duration_s} s")
            raise ValueError(f"faults.{i}: t_s = {f.t_s} s with {what} ends after "
                             f"task.duration = {duration:.12g} s; allowed: an end within "
                             "the run")


class FaultParams(NamedTuple):
    """The faults of a run as frozen arrays (``m`` faults, possibly none)."""

    kind: np.ndarray  # (m,) int64: DROPOUT ... EXTERNAL_PULL
    start: np.ndarray  # (m,) int64: first active sample
    stop: np.ndarray  # (m,) int64: first sample after the fault
    joint: np.ndarray  # (m,) int64: the joint read wrong, -1 for all
    value: np.ndarray  # (m,) spike [rad] or jitter delay δ [s] (0 otherwise)
    force: np.ndarray  # (m, 3) external pull [N], world frame (0 otherwise)


class FaultState(NamedTuple):
    """What the fault layer remembers between samples."""

    last: np.ndarray  # (n,) the last reading delivered to the controller
    frozen: np.ndarray  # (m, n) the value each stuck encoder is frozen at


def fault_params(faults: tuple[FaultSpec, ...], T: float, n_samples: int, n: int
                 ) -> FaultParams:
    """The frozen :class:`FaultParams` of a scenario's faults (once, at build time).

    Parameters
    ----------
    faults : tuple of FaultSpec
        The scenario's ``faults``.
    T : float
        Control period [s].
    n_samples : int
        Samples of the run.
    n : int
        Number of joints.

    Returns
    -------
    FaultParams

    Raises
    ------
    InputError
        For a joint index outside ``0 .. n − 1`` or a window outside the run.
    """
    m = len(faults)
    P = FaultParams(kind=np.zeros(m, dtype=np.int64), start=np.zeros(m, dtype=np.int64),
                    stop=np.zeros(m, dtype=np.int64), joint=np.full(m, -1, dtype=np.int64),
                    value=np.zeros(m), force=np.zeros((m, 3)))
    try:
        check_windows(faults, T, n_samples)
    except ValueError as err:
        raise InputError(str(err)) from None
    for i, f in enumerate(faults):
        if f.joint is not None and not f.joint < n:
            raise InputError(f"faults.{i}.joint = {f.joint}: allowed 0 to {n - 1} (the robot "
                             f"has {n} joints), or leave it out for all joints")
        P.kind[i] = FaultKind[f.type.upper()]
        P.start[i], P.stop[i] = f.window(T, n_samples)
        P.joint[i] = -1 if f.joint is None else f.joint
        if f.type == "spike":
            P.value[i] = f.magnitude
        elif f.type == "jitter":
            P.value[i] = f.delay_fraction * T
        if f.force is not None:
            P.force[i] = f.force
    return P


def no_faults() -> FaultParams:
    """The :class:`FaultParams` of a run without faults."""
    return fault_params((), 1.0, 1, 0)


def fault_state(F: FaultParams, y0: np.ndarray) -> FaultState:
    """The fault layer's state at the start of a run: the last reading is ``y0`` (the
    controller's start reading)."""
    return FaultState(np.array(y0, dtype=float), np.zeros((F.kind.shape[0], len(y0))))


@fused
def reading_faults_into(F, FS, k, truth, y, n):
    """The reading faults active at sample ``k`` applied to ``y`` in place.

    ``y`` comes from :func:`palpate.sim.sensor.sense_into`; ``truth.qd`` (the true joint
    velocity at ``t_k``) is read by ``jitter`` only. ``FS.last`` receives the reading
    delivered (what a ``dropout`` repeats); a ``stuck`` fault stores its value in
    ``FS.frozen`` at its first sample. Without faults, ``y`` and ``FS`` are untouched.
    """
    m = F.kind.shape[0]
    if m == 0:
        return
    for i in range(m):
        kind = F.kind[i]
        if kind == EXTERNAL_PULL or k < F.start[i] or k >= F.stop[i]:
            continue
        first, end = 0, n
        if F.joint[i] >= 0:
            first, end = F.joint[i], F.joint[i] + 1
        for j in range(first, end):
            if kind == DROPOUT:
                y[j] = FS.last[j]
            elif kind == NAN:
                y[j] = np.nan
            elif kind == STUCK:
                if k == F.start[i]:
                    FS.frozen[i, j] = y[j]
                y[j] = FS.frozen[i, j]
            elif kind == SPIKE:
                y[j] = y[j] + F.value[i]
            elif kind == JITTER:
                y[j] = y[j] + F.value[i] * truth.qd[j]
    for j in range(n):
        FS.last[j] = y[j]


@fused
def pull_into(F, k, f_ext):
    """The external force on the tool at sample ``k`` into ``f_ext`` (3,): the sum of the
    active ``external_pull`` faults, 0 between them; untouched without faults."""
    m = F.kind.shape[0]
    if m == 0:
        return
    f_ext[0] = 0.0
    f_ext[1] = 0.0
    f_ext[2] = 0.0
    for i in range(m):
        if F.kind[i] == EXTERNAL_PULL and F.start[i] <= k < F.stop[i]:
            for c in range(3):
                f_ext[c] = f_ext[c] + F.force[i, c]


def make(built) -> Pair:
    """The faults of a built scenario, ``(FaultParams, FaultState)``, from its start
    reading."""
    return Pair(built.faults, fault_state(built.faults, built.sensor_state.held))
