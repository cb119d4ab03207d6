"""The sensor layer: the only source of what a controller may see.

A reading is the joint position sampled at ``t_k``, passed through the device's driver
convention, corrupted by additive noise, quantized at the encoder resolution, optionally
delayed by one sample, and mapped back to palpate's joint convention:

``y_k = from_driver(quantize(to_driver(q(t_k)) + w_k))`` (delayed by ``delay`` samples).

Noise samples ``w_k`` are drawn beforehand from the scenario's seed and passed in, so the
compiled and the reference paths see the same numbers.

Driver conventions (``adapter``): ``IDENTITY``; ``OPENHAPTICS`` for the Geomagic Touch,
whose HDAPI reports the waist with the opposite sign and an absolute elbow angle:
``j1 = −q1``, ``j2 = q2``, ``j3 = q2 + q3`` (so ``q3 = j3 − j2``).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from palpate._jit import fused
from palpate.pair import Pair

IDENTITY = 0
OPENHAPTICS = 1


class SensorParams(NamedTuple):
    """Frozen sensor parameters."""

    resolution: np.ndarray  # (n,) encoder step in driver joint units [rad] (0: none)
    delay: int  # samples of delay (0 or 1)
    adapter: int  # IDENTITY or OPENHAPTICS


class SensorState(NamedTuple):
    """The reading held for the delay."""

    held: np.ndarray


class SensorData(NamedTuple):
    """The sensor's data in the closed loop: its held reading and the run's noise."""

    held: np.ndarray  # (n,) the reading held for the delay, updated in place
    noise: np.ndarray  # (K, n) the measurement noise of every sample, drawn beforehand


def to_driver(adapter, q):
    """palpate joint convention -> device driver convention."""
    if adapter == OPENHAPTICS:
        return np.array([-q[0], q[1], q[1] + q[2]])
    return q.copy()


def from_driver(adapter, raw):
    """Device driver convention -> palpate joint convention."""
    if adapter == OPENHAPTICS:
        return np.array([-raw[0], raw[1], raw[2] - raw[1]])
    return raw.copy()


def quantize(values, resolution):
    """Round each value to its encoder step (a zero step leaves it untouched)."""
    out = values.copy()
    for i in range(values.shape[0]):
        out[i] = _quantized(values[i], resolution[i])
    return out


@fused
def _reading_into(P, q_true, noise, y, n):
    """``y = from_driver(quantize(to_driver(q) + w))`` without temporaries."""
    resolution = P.resolution
    if P.adapter == OPENHAPTICS:
        j1 = -q_true[0] + noise[0]
        j2 = q_true[1] + noise[1]
        j3 = (q_true[1] + q_true[2]) + noise[2]
        j1 = _quantized(j1, resolution[0])
        j2 = _quantized(j2, resolution[1])
        j3 = _quantized(j3, resolution[2])
        y[0] = -j1
        y[1] = j2
        y[2] = j3 - j2
        return
    for i in range(n):
        y[i] = _quantized(q_true[i] + noise[i], resolution[i])


@fused
def _quantized(value, step):
    """One value rounded to its encoder step (a zero step leaves it untouched)."""
    if step > 0.0:
        return np.round(value / step) * step
    return value


@fused
def sense_into(P, held, q_true, noise, y, n):
    """:func:`sense` in place: the reading into ``y``, the held reading updated in ``held``."""
    _reading_into(P, q_true, noise, y, n)
    if P.delay > 0:  # give out the held reading, hold the new one
        for i in range(n):
            y[i], held[i] = held[i], y[i]


def sense(P, state, q_true, noise):
    """One reading from the true joint positions; returns ``(state, y)``."""
    n = q_true.shape[0]
    y = np.empty(n)
    if P.delay > 0:
        held = state.held.copy()
        sense_into(P, held, q_true, noise, y, n)
        return SensorState(held), y
    sense_into(P, state.held, q_true, noise, y, n)
    return state, y


def ideal_sensor(n: int) -> SensorParams:
    """A sensor that returns the exact joint positions."""
    return SensorParams(np.zeros(n), 0, IDENTITY)


def make(built) -> Pair:
    """The sensor of a built scenario, ``(SensorParams, SensorData)``: its held reading
    starts at the start reading."""
    return Pair(built.sensor, SensorData(built.sensor_state.held.copy(), built.noise))
