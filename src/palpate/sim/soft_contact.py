"""The rigid plant's contact laws: the holonomic contact of eq. (1)-(2) or a compliant one.

The rigid plant (:mod:`palpate.sim.rigid`) takes its contact law as the type of
``Model.contact``, chosen when the scenario is built and dispatched at compile time
(an overload per kernel below), so a rigid surface compiles to exactly the code it had
before soft surfaces existed:

* :class:`RigidContact` — the constraint φ = 0 with its exact multiplier
  (:func:`palpate.sim.contact.constrained_acceleration`, the paper's eq. (63)), and the
  impact map at a re-contact with Newton's restitution ``e`` (``surface.restitution``):
  the post-impact normal velocity is ``−e`` times the pre-impact one;
* :class:`SoftContact` — the surface gives by the penetration ``δ = −φ(x) ≥ 0`` and pushes
  the tool with ``λ(δ, δ̇) ≥ 0``, zero when the tool is out (``δ ≤ 0``); the plant integrates
  the unconstrained eq. (1) with the penalty force ``J_φᵀ λ``:

  - Kelvin–Voigt: ``λ = k δ + c δ̇``;
  - Hunt–Crossley: ``λ = k δ^e (1 + α δ̇)`` (``k`` in N/m^e, ``α`` in s/m),

  clamped at ``λ ≥ 0`` (a surface pulls nothing). ``k`` is a constant or a field ``k(x, y,
  z)`` compiled for the expression VM (:mod:`palpate.surfaces.vm`, no ``eval``), evaluated
  at the tool point of every stage.

Soft, the plant's mode stays ``IN_CONTACT`` for the whole run (so that the velocity
evaluation computes ``φ̇``), nothing is projected, no separation is declared and no impact
map applies: a tool off the surface feels ``λ = 0``.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba.core.extending import overload

from palpate._jit import OVERLOAD_OPTIONS, allocating, fused
from palpate.errors import InputError
from palpate.sim import coulomb
from palpate.small import dot, ldl_solve_inplace
from palpate.surfaces.vm import PROG_PREAMBLE, PROG_VALUE, vm_alloc_scratch, vm_run

KELVIN_VOIGT = 0
HUNT_CROSSLEY = 1
CONTACT_MODELS = {"kelvin_voigt": KELVIN_VOIGT, "hunt_crossley": HUNT_CROSSLEY}

BOUNCE_MIN_SPEED = 1e-4
"""[m/s] A re-contact whose rebound ``e |v_n⁻|`` is slower than this sticks (inelastic):
without it a tool pushed onto a bouncing surface rebounds without end (Zeno)."""

BOUNCED = 2
"""The mode code :func:`palpate.sim.rigid.settle_into` returns for an impact that rebounds
(the plant is in free motion after it; the impulse still counts)."""

STEP_OMEGA_DT = 0.25
"""Soft contact: the substep ``dt`` is at most ``STEP_OMEGA_DT / ω`` with ``ω = √(k/m_eff)``
of the contact at the start pose (RK4 is stable to ``ω dt ≈ 2.8`` on an undamped
oscillator; at 0.25 its per-step amplitude error is below 1e-6)."""


class RigidContact(NamedTuple):
    """The holonomic contact of eq. (1)-(2), with Newton's restitution at its impact map."""

    restitution: float = 0.0  # e ∈ [0, 1): post-impact normal velocity = −e × pre-impact


class SoftContact(NamedTuple):
    """A compliant contact ``λ(δ, δ̇)`` (the module docstring); ``code`` empty: constant k."""

    model: int  # KELVIN_VOIGT or HUNT_CROSSLEY
    stiffness: float  # k [N/m, N/m^e] where the field is constant
    damping: float  # c [N s/m] (Kelvin–Voigt) or α [s/m] (Hunt–Crossley)
    exponent: float  # e of Hunt–Crossley (1 for Kelvin–Voigt)
    code: np.ndarray  # int64 VM program of k(x, y, z) (empty: constant)
    consts: np.ndarray  # float64 its constant pool


RIGID = RigidContact()


def is_soft(C) -> bool:
    """True for a compliant contact (a :class:`SoftContact`)."""
    return isinstance(C, SoftContact)


def _is_soft_type(C) -> bool:
    return getattr(C, "instance_class", None) is SoftContact


# ----------------------------------------------------------------------------------------
# Kernels
# ----------------------------------------------------------------------------------------


@allocating
def stiffness_field(code, consts, x):
    """``k(x)`` of a compiled stiffness expression (its value program only)."""
    scratch = vm_alloc_scratch(code)
    vm_run(code, consts, PROG_PREAMBLE, x, scratch)
    return vm_run(code, consts, PROG_VALUE, x, scratch)


@allocating
def stiffness_at(C, x):
    """The stiffness of ``C`` at the point ``x`` (3,): the constant or the field."""
    if C.code.shape[0] == 0:
        return C.stiffness
    return stiffness_field(C.code, C.consts, x)


@allocating
def soft_force(C, phi, phidot, x):
    """``λ(δ, δ̇) ≥ 0`` with ``δ = −φ``, ``δ̇ = −φ̇`` at the tool point ``x`` (0 when out)."""
    delta = -phi
    if not delta > 0.0:
        return 0.0
    k = stiffness_at(C, x)
    rate = -phidot
    if C.model == HUNT_CROSSLEY:
        lam = k * delta**C.exponent * (1.0 + C.damping * rate)
    else:
        lam = k * delta + C.damping * rate
    return lam if lam > 0.0 else 0.0


def contact_acceleration(C, P, D, qdd, n):
    """``q̈`` of eq. (1) into ``qdd`` and the contact force λ, in contact, from the terms in
    ``D`` (:class:`palpate.sim.rigid.Data`) of the plant ``P``: the constrained acceleration
    and multiplier, with the tool's Coulomb friction if any (:class:`RigidContact`,
    :func:`palpate.sim.coulomb.contact_acceleration`) or the penalty force ``J_φᵀ λ(δ, δ̇)``
    (:class:`SoftContact`, ``q̈ = H⁻¹(τ − N) + H⁻¹J_φᵀ λ``)."""
    if is_soft(C):
        return _soft_acceleration(C, D, qdd, n)
    return coulomb.contact_acceleration(D.friction, P, D, qdd, n)


@fused
def _soft_acceleration(C, D, qdd, n):
    lam = soft_force(C, D.phi[0], D.phidot[0], D.chain.tip)
    for i in range(n):
        qdd[i] = D.tau[i] - D.h[i]
    ldl_solve_inplace(D.M, qdd, n)  # H⁻¹(τ − h)
    for i in range(n):
        qdd[i] = qdd[i] + D.g[i] * lam
    return lam


@overload(contact_acceleration, inline="always", jit_options=OVERLOAD_OPTIONS)
def _contact_acceleration_compiled(C, P, D, qdd, n):
    if _is_soft_type(C):
        def impl(C, P, D, qdd, n):
            return _soft_acceleration(C, D, qdd, n)
    else:
        def impl(C, P, D, qdd, n):
            return coulomb.contact_acceleration(D.friction, P, D, qdd, n)
    return impl


def restitution(C) -> float:
    """Newton's restitution of the contact's impact map (0 for a soft contact: it has none)."""
    return 0.0 if is_soft(C) else C.restitution


@overload(restitution, inline="always", jit_options=OVERLOAD_OPTIONS)
def _restitution_compiled(C):
    if _is_soft_type(C):
        def impl(C):
            return 0.0
    else:
        def impl(C):
            return C.restitution
    return impl


@fused
def bounce_into(e, g, inertia, J_phi, qd_before, qdd_free, dt, qd, n):
    """Newton's restitution after the inelastic impact map: ``qd`` (``J_φ q̇ = 0``) receives
    ``q̇⁺ = q̇ − e H⁻¹J_φᵀ (J_φ q̇⁻)/(J_φ H⁻¹ J_φᵀ)``, so ``J_φ q̇⁺ = −e J_φ q̇⁻``.

    Returns True when the tool rebounds (``qd`` changed), False when the impact sticks
    (``qd`` kept): when the rebound ``e |J_φ q̇⁻|`` is below :data:`BOUNCE_MIN_SPEED`, or
    below ``a dt`` with ``a = −J_φ q̈_free`` the free normal acceleration toward the surface
    (``qdd_free``, the substep's first stage): its flight, ``2 e |J_φ q̇⁻| / a``, would end
    within two substeps, which the integrator (re-contact seen at a substep's end) does not
    resolve; a tool pressed on the surface then chatters at the substep instead of coming
    to rest in the finite time of the real (Zeno) sequence of bounces.
    """
    vn = dot(J_phi, qd_before, n)  # < 0: arriving
    push = -dot(J_phi, qdd_free, n)
    rebound = -e * vn
    if not (rebound >= BOUNCE_MIN_SPEED and rebound >= push * dt):
        return False
    scale = e * vn / inertia
    for i in range(n):
        qd[i] = qd[i] - g[i] * scale
    return True


# ----------------------------------------------------------------------------------------
# Build time
# ----------------------------------------------------------------------------------------


def effective_mass(robot, surface, q) -> float:
    """The arm's effective mass along the surface normal at ``q``: ``1/(J_φ H⁻¹ J_φᵀ)`` [kg]."""
    from palpate.robots import chain
    from palpate.sim.contact import surface_terms

    J_phi = surface_terms(robot, surface, q, np.zeros(len(q)))[2]
    H = chain.mass_matrix(robot, q)
    return float(1.0 / (J_phi @ np.linalg.solve(H, J_phi)))


def compile_stiffness(value) -> tuple[float, np.ndarray, np.ndarray]:
    """``(k, code, consts)`` of ``surface.stiffness``: a number (empty program) or an
    expression of x, y, z (compiled for the VM; ``k`` is then NaN until evaluated)."""
    if not isinstance(value, str):
        return float(value), np.empty(0, np.int64), np.empty(0, np.float64)
    from palpate.surfaces.expr_compiler import compile_expression
    from palpate.surfaces.expr_parser import parse_expression

    try:
        expr = parse_expression(value)
    except InputError as exc:
        raise InputError(f"surface.stiffness: {exc}") from None
    code, consts = compile_expression(expr)
    return float("nan"), np.ascontiguousarray(code, np.int64), np.ascontiguousarray(
        consts, np.float64)


def soft_contact(spec, k_start: float, m_eff: float, force_ref: float) -> SoftContact:
    """The :class:`SoftContact` of a surface spec with ``stiffness`` set.

    ``k_start`` is the stiffness where the tool starts (the damping ratio refers to it),
    ``m_eff`` the arm's effective mass along the normal there [kg], ``force_ref`` the
    largest desired force [N] (Hunt–Crossley's damping ratio is that of its linearization
    at the static penetration under it, ``δ* = (force_ref/k)^{1/e}``).
    """
    model = CONTACT_MODELS[spec.contact_model or "kelvin_voigt"]
    exponent = float(spec.contact_exponent) if model == HUNT_CROSSLEY else 1.0
    k, code, consts = compile_stiffness(spec.stiffness)
    if spec.damping is not None:
        damping = float(spec.damping)
    else:
        zeta = 0.5 if spec.damping_ratio is None else float(spec.damping_ratio)
        damping = damping_for_ratio(model, zeta, k_start, exponent, m_eff, force_ref)
    return SoftContact(model, k, damping, exponent, code, consts)


def damping_for_ratio(model: int, zeta: float, k: float, exponent: float, m_eff: float,
                      force_ref: float) -> float:
    """``c = 2 ζ √(k m)`` (Kelvin–Voigt), or Hunt–Crossley's ``α`` whose linearization at
    ``δ* = (force_ref/k)^{1/e}`` has that damping: stiffness ``e k δ*^{e−1}``, damping
    ``α k δ*^e = α force_ref``."""
    if model == KELVIN_VOIGT:
        return 2.0 * zeta * math.sqrt(k * m_eff)
    delta = (force_ref / k) ** (1.0 / exponent)
    k_lin = exponent * k * delta ** (exponent - 1.0)
    return 2.0 * zeta * math.sqrt(k_lin * m_eff) / force_ref


def substeps_for(C: SoftContact, k_start: float, m_eff: float, force_ref: float, T: float,
                 at_least: int) -> int:
    """RK4 substeps per control sample ``T`` for the contact's frequency at the start pose
    (``ω dt ≤`` :data:`STEP_OMEGA_DT`, with the damping's rate ``c/m`` counted too), at
    least ``at_least`` (``plant.substeps``)."""
    if C.model == HUNT_CROSSLEY:
        delta = (force_ref / k_start) ** (1.0 / C.exponent)
        k_lin = C.exponent * k_start * delta ** (C.exponent - 1.0)
        c_lin = C.damping * force_ref
    else:
        k_lin, c_lin = k_start, C.damping
    rate = math.sqrt(k_lin / m_eff) + c_lin / m_eff
    return max(int(at_least), math.ceil(rate * T / STEP_OMEGA_DT))


def contact_law(spec, robot, surface, q0: np.ndarray, T: float, substeps: int,
                force_ref: float) -> tuple[RigidContact | SoftContact, int]:
    """The contact law of a surface spec for the rigid plant, and its substeps per sample.

    Rigid (no ``stiffness``): :class:`RigidContact` with the spec's restitution and
    ``substeps`` as given. Soft: :class:`SoftContact` with its damping from the damping
    ratio at ``q0`` (:func:`effective_mass`, the stiffness at the tool point there) and
    the substeps that its frequency needs (:func:`substeps_for`).
    """
    if spec.stiffness is None:
        return RigidContact(float(spec.restitution)), int(substeps)
    from palpate.robots import chain

    force_ref = force_ref if force_ref > 0.0 else 1.0  # a profile at 0 N: refer to 1 N
    m_eff = effective_mass(robot, surface, q0)
    draft = soft_contact(spec, 1.0, m_eff, force_ref)  # the stiffness field, compiled
    k_start = float(stiffness_at(draft, chain.tip_position(robot, q0)))
    if not (np.isfinite(k_start) and k_start > 0.0):
        raise InputError(f"surface.stiffness: {spec.stiffness!r} is {k_start:g} at the start "
                         "pose's tool point; allowed: > 0 N/m")
    C = soft_contact(spec, k_start, m_eff, force_ref)
    return C, substeps_for(C, k_start, m_eff, force_ref, T, substeps)


def mujoco_knobs(surface_spec, knobs):
    """``plant.mujoco`` with a numeric ``surface.stiffness`` (and its damping ratio, 0.5 by
    default) in place of ``plant.mujoco.stiffness`` (and ``damping_ratio``), so that both
    plants press on the same surface; the knobs as given on a rigid surface.

    Raises
    ------
    InputError
        Both stiffnesses set, an expression stiffness, Hunt–Crossley, an absolute damping
        or a restitution (MuJoCo's soft contact has none of these).
    """
    spec = surface_spec
    if spec.stiffness is None:
        if spec.restitution > 0:
            raise InputError("surface.restitution: not on plant.type = 'mujoco' (its contact "
                             "is soft: plant.mujoco.stiffness, damping_ratio); allowed: 0")
        return knobs
    if "stiffness" in knobs.model_fields_set:
        raise InputError("surface.stiffness and plant.mujoco.stiffness: set one of them (on "
                         "MuJoCo the surface's stiffness replaces the plant's)")
    if isinstance(spec.stiffness, str):
        raise InputError(f"surface.stiffness: {spec.stiffness!r} is an expression; allowed on "
                         "plant.type = 'mujoco': a number [N/m] (its contact has one stiffness)")
    if spec.contact_model == "hunt_crossley" or spec.damping is not None:
        key = "damping" if spec.damping is not None else "contact_model"
        raise InputError(f"surface.{key}: not on plant.type = 'mujoco' (a spring–damper "
                         "contact set by its damping ratio); allowed: surface.damping_ratio "
                         "with contact_model 'kelvin_voigt'")
    if spec.damping_ratio is not None and "damping_ratio" in knobs.model_fields_set:
        raise InputError("surface.damping_ratio and plant.mujoco.damping_ratio: set one of "
                         "them")
    zeta = 0.5 if spec.damping_ratio is None else float(spec.damping_ratio)
    return knobs.model_copy(update={"stiffness": float(spec.stiffness),
                                    "damping_ratio": zeta})
