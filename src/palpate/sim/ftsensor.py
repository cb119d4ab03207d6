"""The baselines' extra sensors: a wrist force sensor, a velocity measurement and the
oracle's known normal, made from the plant's ground truth.

The paper's controller reads joint positions only (:mod:`palpate.sim.sensor`). The
baseline controllers of :mod:`palpate.control.baselines` are given what their real
counterparts would have, and this module is the one place that turns the plant's
:class:`~palpate.sim.truth.Truth` into those readings, a :class:`Readings` the loop fills
before the supervised step (the paper's controller never reads it):

* ``force`` — an ideal wrist F/T sensor: the contact force on the surface
  ``f = λ J_φxᵀ`` (task coordinates, the true normal; 0 on angle rows) plus Gaussian noise
  of standard deviation ``σ`` on each position row, through a first-order low-pass of
  cut-off ``f_c``, discretized exactly at the sample period:
  ``f_k = f_{k−1} + α (f_raw,k − f_{k−1})``, ``α = 1 − exp(−2π f_c T)``, started at the
  first raw sample (a sensor that was already running). The plants' truth holds the normal
  force only: the sensor sees no friction force (on MuJoCo a real one would also read the
  tangential friction, up to ``μ λ``).
* ``qd`` — a measured joint velocity ``q̇(t_k) + (e_k − e_{k−1}) / T``, where ``e_k`` is the
  error of the joint encoders' reading (noise and quantization, :mod:`palpate.sim.sensor`,
  without its delay): the noise that a difference of the encoders carries, without the
  half-sample lag of a finite difference. Zero noise on unquantized, noise-free encoders
  (paper-simulation).
* ``normal`` — the true ``J_φx`` at the tool point: oracle knowledge (the user gives the
  surface, and the normal is evaluated where the tool is).

The defaults of ``σ`` are the issue's: 0.05 N on the Geomagic Touch, 0.2 N on the CRS arm
(and on any other robot), with ``f_c`` = 100 Hz.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba.core.extending import overload

from palpate._jit import OVERLOAD_OPTIONS, inplace
from palpate.pair import Pair
from palpate.sim.sensor import _reading_into

FORCE_STD_N = {"geomagic-touch": 0.05, "crs-a465-planar": 0.2}
"""The F/T sensor's default noise standard deviation per robot [N]."""
DEFAULT_FORCE_STD_N = 0.2
"""... and for a robot not in :data:`FORCE_STD_N` [N]."""
CUTOFF_HZ = 100.0
"""The default cut-off of the F/T sensor's first-order filter [Hz]."""


class AuxParams(NamedTuple):
    """Frozen parameters of the extra sensors."""

    alpha: float  # filter coefficient 1 − exp(−2π f_c T)
    T: float  # sample period [s]


class NoAux(NamedTuple):
    """No extra sensors (the paper's controller): :func:`measure_into` does nothing, and
    compiled, it is no code at all (its type says so)."""

    T: float  # sample period [s]


class AuxState(NamedTuple):
    """What the extra sensors carry from one sample to the next (not a reading)."""

    err: np.ndarray  # (n,) the encoders' reading error of the last sample [rad]
    raw: np.ndarray  # (n,) scratch: this sample's undelayed reading
    started: np.ndarray  # (1,) int64: 1 once a sample was measured


class AuxData(NamedTuple):
    """The extra sensors' data in the closed loop: their state and the F/T noise."""

    state: AuxState
    noise: np.ndarray  # (K, m) the F/T sensor's noise samples ((0, m) when disabled)


class Readings(NamedTuple):
    """What a baseline controller reads besides the joint positions (in place, per sample)."""

    force: np.ndarray  # (m,) filtered contact force on the surface [N], task coordinates
    qd: np.ndarray  # (n,) measured joint velocity [rad/s]
    normal: np.ndarray  # (m,) the true unit normal J_φx at the tool point (oracle knowledge)


def allocate_readings(n: int, m: int) -> Readings:
    """Zero :class:`Readings` for ``n`` joints and ``m`` task coordinates."""
    return Readings(np.zeros(m), np.zeros(n), np.zeros(m))


def aux_state(n: int) -> AuxState:
    """A fresh :class:`AuxState` (nothing measured yet)."""
    return AuxState(np.zeros(n), np.zeros(n), np.zeros(1, dtype=np.int64))


def disabled(T: float) -> NoAux:
    """No extra sensors (the paper's controller), at sample period ``T`` [s]."""
    return NoAux(float(T))


def aux_params(T: float, cutoff_hz: float) -> AuxParams:
    """The extra sensors at sample period ``T`` [s], the F/T filter's cut-off [Hz]."""
    return AuxParams(float(1.0 - np.exp(-2.0 * np.pi * cutoff_hz * T)), float(T))


def enabled(A) -> bool:
    """True for extra sensors that measure (an :class:`AuxParams`)."""
    return isinstance(A, AuxParams)


def force_noise(rng: np.random.Generator, n_samples: int, std: float,
                position_rows: np.ndarray) -> np.ndarray:
    """The F/T sensor's noise ``(n_samples, m)``: ``N(0, std²)`` on the position rows
    (``position_rows`` 1.0, else 0.0), drawn beforehand like the encoders' noise."""
    return rng.normal(size=(n_samples, position_rows.shape[0])) * (std * position_rows)


@inplace
def readings_into(A, S, sensor, truth, q_noise, f_noise, r, n):
    """One sample of the extra sensors (see the module docstring) into ``r``, from the
    truth at ``t_k``, the encoders' noise ``q_noise`` of the sample (the same numbers as
    the joint reading) and the F/T sensor's noise ``f_noise``."""
    _reading_into(sensor, truth.q, q_noise, S.raw, n)
    started = S.started[0] == 1
    for i in range(n):
        err = S.raw[i] - truth.q[i]
        r.qd[i] = truth.qd[i] + ((err - S.err[i]) / A.T if started else 0.0)
        S.err[i] = err
    lam = truth.lam[0]
    for i in range(truth.normal.shape[0]):
        raw = lam * truth.normal[i] + f_noise[i]
        r.force[i] = r.force[i] + A.alpha * (raw - r.force[i]) if started else raw
        r.normal[i] = truth.normal[i]
    S.started[0] = 1


def measure_into(A, S, sensor, truth, q_noise, f_noise, k, r, n):
    """:func:`readings_into` of sample ``k`` (its F/T noise ``f_noise[k]``) for extra
    sensors that measure (``A`` an :class:`AuxParams`), nothing for :class:`NoAux`: the
    loop calls it every sample.

    Compiled, the choice is made by the type of ``A`` (an overload inlined into the loop):
    the paper's loop holds no call site at all. A call site that is never taken, behind a
    run-time flag, was measured to make paper-simulation's closed loop 0.8 µs/step slower
    (5.2 against 4.4 µs, interleaved runs; its arguments change the loop's stack layout).
    """
    if isinstance(A, AuxParams):
        readings_into(A, S, sensor, truth, q_noise, f_noise[k], r, n)


@overload(measure_into, inline="always", jit_options=OVERLOAD_OPTIONS)
def _measure_compiled(A, S, sensor, truth, q_noise, f_noise, k, r, n):
    if getattr(A, "instance_class", None) is AuxParams:
        def impl(A, S, sensor, truth, q_noise, f_noise, k, r, n):
            readings_into(A, S, sensor, truth, q_noise, f_noise[k], r, n)
    else:
        def impl(A, S, sensor, truth, q_noise, f_noise, k, r, n):
            pass

    return impl


def make(built) -> Pair:
    """The extra sensors of a built scenario, ``(AuxParams | NoAux, AuxData)``."""
    return Pair(built.aux, AuxData(aux_state(built.robot.n), built.aux_noise))
