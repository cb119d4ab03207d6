"""What every surface kind shares; nothing here knows which kinds exist.

* :class:`SurfaceParams`, the plain data the compiled kernels take, and :func:`pack_params`.
* Kernel building blocks of the kinds' evaluators (:func:`zero_outputs`, :func:`radial`,
  :func:`normalize`).
* Argument validation helpers; each raises :class:`~palpate.errors.InputError` naming the
  field and its allowed range.
* :class:`Surface`, the base class of the Python-side shapes, and :class:`SurfaceKind`,
  the record by which a kind module declares itself to :mod:`palpate.surfaces.registry`.
* :class:`SpecModel`, the base of every kind's pydantic spec model (a member of the
  discriminated union :data:`palpate.surfaces.registry.SurfaceSpec`).

The :class:`Surface` methods reach the compiled dispatch through
:mod:`palpate.surfaces.kernel`, imported when they are first called: the kernel imports
the registry, the registry every kind module, and every kind module this one.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from functools import cached_property
from typing import TYPE_CHECKING, Annotated, Any, ClassVar, Literal, NamedTuple

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, FiniteFloat, PrivateAttr, model_validator

from palpate._jit import inplace, linked
from palpate.errors import InputError

if TYPE_CHECKING:
    import mujoco

TINY = 1e-300
"""Below this a gradient or radius is treated as exactly degenerate."""

GRADIENT_EPS = 1e-9
"""``check_contact_point`` rejects points where ‖∇φ_r‖ is below this."""

Side = Literal["outside", "inside"]
SIDES: dict[str, float] = {"outside": 1.0, "inside": -1.0}
"""Where free space is, relative to a closed/curved surface, and the sign it gives φ."""

Vector = Sequence[float] | np.ndarray


# ----------------------------------------------------------------------------------------
# Kernel parameters
# ----------------------------------------------------------------------------------------


class SurfaceParams(NamedTuple):
    """Plain-data description of one surface, passable to ``@njit`` functions.

    Attributes
    ----------
    kind : int
        Surface kind: the ``code`` of a registered :class:`SurfaceKind`.
    p : numpy.ndarray
        float64 1-D parameter vector, layout per kind (``docs/surfaces.md``).
    code : numpy.ndarray
        int64 1-D VM program (expression kind only, else empty).
    consts : numpy.ndarray
        float64 1-D VM constant pool (expression kind only, else empty).

    Notes
    -----
    Build it with :func:`palpate.surfaces.make_params` (validated) or :func:`pack_params`
    so every array has the dtype and C layout of the one compiled signature; other layouts
    work but trigger a new numba compilation.
    """

    kind: int
    p: np.ndarray
    code: np.ndarray
    consts: np.ndarray


def pack_params(
    kind: int,
    p: np.ndarray | list[float] | tuple[float, ...],
    code: np.ndarray | None = None,
    consts: np.ndarray | None = None,
) -> SurfaceParams:
    """Build a :class:`SurfaceParams` with canonical dtypes and layout, unchecked.

    Parameters
    ----------
    kind : int
        Kind code.
    p : array_like
        Parameter vector.
    code, consts : numpy.ndarray, optional
        VM program and constants (expression kind).

    Returns
    -------
    SurfaceParams
        ``p``, ``code``, ``consts`` as contiguous 1-D float64 / int64 / float64 arrays.
    """
    p_arr = np.ascontiguousarray(p, dtype=np.float64).reshape(-1)
    code_arr = np.ascontiguousarray(
        np.empty(0, np.int64) if code is None else code, dtype=np.int64
    ).reshape(-1)
    consts_arr = np.ascontiguousarray(
        np.empty(0, np.float64) if consts is None else consts, dtype=np.float64
    ).reshape(-1)
    return SurfaceParams(int(kind), p_arr, code_arr, consts_arr)


# ----------------------------------------------------------------------------------------
# Kernel building blocks (write n (3,) and hess (3, 3) in place)
# ----------------------------------------------------------------------------------------


@inplace
def zero_outputs(n: np.ndarray, hess: np.ndarray) -> None:
    """Write the degenerate-point sentinel ``n = 0``, ``hess = 0``."""
    n[:] = 0.0
    hess[:, :] = 0.0


@linked
def radial(w0, w1, w2, r, side, a0, a1, a2, n, hess) -> float:
    """Signed distance ``side·(ρ − r)`` from the radial offset ``w`` (ρ = ‖w‖).

    Shared by the cylinder (unit axis ``a``) and the sphere (``a = 0``): the Hessian of the
    distance is ``side·(I − aaᵀ − uuᵀ)/ρ`` with ``u = w/ρ``.
    """
    rho = math.sqrt(w0 * w0 + w1 * w1 + w2 * w2)
    phi = side * (rho - r)
    if not rho > TINY:
        zero_outputs(n, hess)
        return phi
    n[0] = w0 / rho
    n[1] = w1 / rho
    n[2] = w2 / rho
    a = (a0, a1, a2)
    scale = side / rho
    for i in range(3):
        for j in range(3):
            delta = 1.0 if i == j else 0.0
            hess[i, j] = scale * (delta - a[i] * a[j] - n[i] * n[j])
    for i in range(3):
        n[i] *= side
    return phi


@inplace
def normalize(phi_r: float, n: np.ndarray, hess: np.ndarray) -> float:
    """Turn raw (φ_r, ∇φ_r, H_r) held in (n, hess) into (φ, n, distance Hessian) in place.

    Used by the kinds whose raw function has no unit gradient (sine wave, expression):
    φ = φ_r·g, n = ∇φ_r·g and hess = g·P·H_r·P with g = 1/‖∇φ_r‖, P = I − n nᵀ (exact on
    the surface, ``hess @ n = 0``; see ``docs/surfaces.md``). Where ∇φ_r = 0 it writes the
    sentinel and returns φ_r.
    """
    gnorm = math.sqrt(n[0] * n[0] + n[1] * n[1] + n[2] * n[2])
    if not gnorm > TINY:
        zero_outputs(n, hess)
        return phi_r
    g = 1.0 / gnorm
    for i in range(3):
        n[i] *= g
    hn0 = hess[0, 0] * n[0] + hess[0, 1] * n[1] + hess[0, 2] * n[2]
    hn1 = hess[1, 0] * n[0] + hess[1, 1] * n[1] + hess[1, 2] * n[2]
    hn2 = hess[2, 0] * n[0] + hess[2, 1] * n[1] + hess[2, 2] * n[2]
    nhn = n[0] * hn0 + n[1] * hn1 + n[2] * hn2
    hn = (hn0, hn1, hn2)
    for i in range(3):
        for j in range(3):
            # P H P expanded: H − n(Hn)ᵀ − (Hn)nᵀ + (nᵀHn) n nᵀ
            hess[i, j] = g * (hess[i, j] - n[i] * hn[j] - hn[i] * n[j] + nhn * n[i] * n[j])
    return phi_r * g


# ----------------------------------------------------------------------------------------
# Validation helpers (each names the field and the allowed range in its message)
# ----------------------------------------------------------------------------------------


def vector(name: str, value: Any, dim: int = 3) -> tuple[float, ...]:
    """Coerce ``value`` to a tuple of ``dim`` finite floats."""
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError, OverflowError):
        raise InputError(f"{name}: expected {dim} finite numbers, got {value!r}") from None
    if arr.shape != (dim,) or not np.all(np.isfinite(arr)):
        raise InputError(f"{name}: expected {dim} finite numbers, got {value!r}")
    return tuple(float(v) for v in arr)


def unit(name: str, value: Any) -> tuple[float, float, float]:
    """Coerce to a unit 3-vector; idempotent so ``spec()`` round-trips bit-exactly."""
    v = vector(name, value)
    norm = math.sqrt(sum(c * c for c in v))
    if norm == 0.0:
        raise InputError(f"{name}: must be a non-zero vector, got {value!r}")
    if abs(norm - 1.0) <= 4 * np.finfo(float).eps:
        return v  # type: ignore[return-value]
    return tuple(c / norm for c in v)  # type: ignore[return-value]


def finite(name: str, value: Any) -> float:
    """Coerce to a finite float."""
    try:
        v = float(value)
    except (TypeError, ValueError, OverflowError):
        raise InputError(f"{name}: expected a finite number, got {value!r}") from None
    if not math.isfinite(v):
        raise InputError(f"{name}: expected a finite number, got {value!r}")
    return v


def positive(name: str, value: Any) -> float:
    """Coerce to a finite float > 0."""
    v = finite(name, value)
    if v <= 0.0:
        raise InputError(f"{name}: must be > 0 (finite, metres), got {value!r}")
    return v


def side(value: Any) -> str:
    """Check a ``side`` value (a key of :data:`SIDES`)."""
    if not isinstance(value, str) or value not in SIDES:
        raise InputError(f"side: expected one of {sorted(SIDES)}, got {value!r}")
    return str(value)


def point(x: Any) -> np.ndarray:
    """Coerce a query point to a contiguous float64 (3,) array, rejecting NaN/inf.

    A query point is the caller's argument: a bad one is the caller's mistake (``InputError``).
    """
    try:
        arr = np.ascontiguousarray(x, dtype=np.float64)
    except (TypeError, ValueError, OverflowError):
        raise InputError(f"x: expected 3 finite coordinates, got {x!r}") from None
    if arr.shape != (3,):
        raise InputError(f"x: expected shape (3,), got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise InputError(f"x: coordinates must be finite, got {arr.tolist()}")
    return arr


def fmt(v: Sequence[float]) -> str:
    """``(a, b, c)`` with 6 significant digits, for :meth:`Surface.describe`."""
    return "(" + ", ".join(f"{c:.6g}" for c in v) + ")"


# ----------------------------------------------------------------------------------------
# Python-side base class
# ----------------------------------------------------------------------------------------


def _kernel():
    from palpate.surfaces import kernel

    return kernel


class Surface(ABC):
    """Common interface of all surfaces; subclasses build :class:`SurfaceParams`.

    A subclass (in its kind module) provides :attr:`type_name`, :meth:`_build_params`,
    :meth:`describe`, :meth:`spec` and, when the MuJoCo plant supports it,
    :meth:`build_mujoco_geom`.
    """

    type_name: ClassVar[str]
    """Value of ``"type"`` in :meth:`spec` dictionaries."""

    @abstractmethod
    def _build_params(self) -> SurfaceParams:
        """Return the kernel parameters (called once, then cached)."""

    @abstractmethod
    def describe(self) -> str:
        """Short human-readable description."""

    @abstractmethod
    def spec(self) -> dict[str, Any]:
        """Plain dict (JSON/TOML-able) that :func:`~palpate.surfaces.from_spec` inverts."""

    def build_mujoco_geom(
        self, spec: mujoco.MjSpec, geom: mujoco.MjsGeom, rho: float, reach: float
    ) -> None:
        """Shape ``geom`` as this surface offset inward by the tool radius ``rho``.

        Called by :func:`palpate.sim.mujoco_plant.add_surface`, which has already added
        ``geom`` (name, contact bits, colour) to ``spec``'s world body. This default is
        for kinds without MuJoCo geometry.

        Parameters
        ----------
        spec : mujoco.MjSpec
            The model being assembled (for assets such as height fields).
        geom : mujoco.MjsGeom
            The surface geom to shape (type, pos, quat, size, ...).
        rho : float
            Tool sphere radius [m].
        reach : float
            Robot reach [m]: sizes unbounded surfaces.

        Raises
        ------
        InputError
            Always here: the kind is not supported on the MuJoCo plant.
        """
        from palpate.surfaces.registry import mujoco_type_names

        raise InputError(f"surface type {self.type_name!r} is not supported on the mujoco "
                         f"plant ({', '.join(mujoco_type_names())} are)")

    @cached_property
    def params(self) -> SurfaceParams:
        """Kernel parameters for ``surface_eval`` (cached; treat arrays as read-only)."""
        return self._build_params()

    def evaluate(self, x: Vector) -> tuple[float, np.ndarray, np.ndarray]:
        """Evaluate φ, outward unit normal and signed-distance Hessian at ``x``.

        Parameters
        ----------
        x : array_like
            Point in the base frame, shape (3,), metres.

        Returns
        -------
        phi : float
            Signed distance (first-order for normalized kinds), > 0 in free space.
        n : numpy.ndarray
            Outward unit normal, shape (3,); zeros where undefined (e.g. on an axis).
        hess : numpy.ndarray
            Signed-distance Hessian, shape (3, 3), exact on the surface.

        Raises
        ------
        InputError
            If ``x`` is not 3 finite numbers or the surface is not finite at ``x``
            (e.g. outside an expression's domain).
        """
        xa = point(x)
        phi, n, hess = _kernel().surface_eval(self.params, xa)
        if not (math.isfinite(phi) and np.all(np.isfinite(n)) and np.all(np.isfinite(hess))):
            raise InputError(
                f"surface {self.describe()} is not finite at x={xa.tolist()} "
                f"(phi={phi}); the point is outside the surface function's domain"
            )
        return float(phi), n, hess

    def value(self, x: Vector) -> float:
        """Return φ(x); see :meth:`evaluate`."""
        return self.evaluate(x)[0]

    def normal(self, x: Vector) -> np.ndarray:
        """Return the outward unit normal at ``x``; see :meth:`evaluate`."""
        return self.evaluate(x)[1]

    def hessian(self, x: Vector) -> np.ndarray:
        """Return the signed-distance Hessian at ``x``; see :meth:`evaluate`."""
        return self.evaluate(x)[2]

    def gradient_norm(self, x: Vector) -> float:
        """Return ‖∇φ_r(x)‖ of the raw (un-normalized) surface function."""
        return float(_kernel().surface_grad_norm(self.params, point(x)))

    def check_contact_point(self, x: Vector) -> None:
        """Raise unless the surface normal is well defined at ``x``.

        Raises
        ------
        InputError
            "surface gradient vanishes at ..." when ‖∇φ_r(x)‖ < :data:`GRADIENT_EPS`.
        """
        xa = point(x)
        gnorm = self.gradient_norm(xa)
        if not gnorm >= GRADIENT_EPS:
            raise InputError(
                f"surface gradient vanishes at x={xa.tolist()} (|grad phi| = {gnorm:.3g} < "
                f"{GRADIENT_EPS:g}); the normal of {self.describe()} is undefined there"
            )

    def project(self, x: Vector, tol: float = 1e-13, max_iter: int = 50) -> np.ndarray:
        """Return the surface point reached from ``x`` by Newton steps along the normal.

        Exact closest point for plane, cylinder and sphere; for sine waves and expressions
        a nearby surface point (closest to first order in the distance).

        Parameters
        ----------
        x : array_like
            Start point, shape (3,).
        tol : float, default 1e-13
            Convergence threshold on |φ|, > 0.
        max_iter : int, default 50
            Maximum Newton steps, >= 1.

        Returns
        -------
        numpy.ndarray
            Point with |φ| <= tol, shape (3,).

        Raises
        ------
        InputError
            If the gradient vanishes on the way, the iteration does not converge within
            ``max_iter`` steps, or leaves the function's domain.
        """
        kernel = _kernel()
        xa = point(x)
        tol = positive("tol", tol)
        if not isinstance(max_iter, int | np.integer) or max_iter < 1:
            raise InputError(f"max_iter: must be an integer >= 1, got {max_iter!r}")
        y, iters, status = kernel.surface_project(self.params, xa, tol, int(max_iter))
        if status == kernel.PROJECT_OK:
            return y
        where = f"{self.describe()} from x={xa.tolist()}"
        if status == kernel.PROJECT_DEGENERATE:
            raise InputError(
                f"project: surface gradient vanishes at {y.tolist()} while projecting onto {where}"
            )
        if status == kernel.PROJECT_MAX_ITER:
            raise InputError(
                f"project: no convergence to |phi| <= {tol:g} in {iters} Newton steps onto "
                f"{where}; last point {y.tolist()}"
            )
        raise InputError(f"project: left the surface function's domain onto {where}")


# ----------------------------------------------------------------------------------------
# Spec models (scenario files)
# ----------------------------------------------------------------------------------------

Vec2 = tuple[FiniteFloat, FiniteFloat]
Vec3 = tuple[FiniteFloat, FiniteFloat, FiniteFloat]
Length = Annotated[float, Field(gt=0, allow_inf_nan=False)]
"""A finite length > 0 [m]."""

CONTACT_FIELDS = ("stiffness", "contact_model", "contact_exponent", "damping_ratio", "damping",
                  "restitution")
"""The contact law's keys of every kind's spec (:mod:`palpate.sim.soft_contact`), which are
no keyword of the shape."""


class SpecModel(BaseModel):
    """Base of the kinds' spec models: a ``type`` tag plus the constructor's keywords.

    A subclass sets ``type: Literal["<type_name>"] = "<type_name>"``, one field per
    constructor keyword of :attr:`surface_class` (same names, same defaults, the types and
    ranges pydantic can check) and an :attr:`example`. Validation also constructs the
    surface (so checks that need several fields, e.g. a wave vector perpendicular to
    ``up``, run at the edge), which :meth:`build` then returns.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    type: str
    # the contact law (palpate.sim.soft_contact): no stiffness is rigid, as the paper's;
    # a number [N/m] or an expression of x, y, z (the expression kind's syntax)
    stiffness: Annotated[float, Field(gt=0, allow_inf_nan=False)] | str | None = None
    contact_model: Literal["kelvin_voigt", "hunt_crossley"] | None = None
    contact_exponent: Annotated[float, Field(ge=1.0, le=3.0)] = 1.5
    damping_ratio: Annotated[float, Field(ge=0, allow_inf_nan=False)] | None = None
    damping: Annotated[float, Field(ge=0, allow_inf_nan=False)] | None = None
    restitution: Annotated[float, Field(ge=0, lt=1)] = 0.0
    surface_class: ClassVar[type[Surface]]
    """The shape class the spec's keywords construct."""
    example: ClassVar[dict[str, Any]]
    """A valid spec dictionary (tests and docs use it)."""

    _built: tuple[dict[str, Any], Surface] | None = PrivateAttr(default=None)

    @model_validator(mode="after")
    def _construct(self) -> SpecModel:
        self._check_contact()
        self.build()
        return self

    def _check_contact(self) -> None:
        """The contact keys agree: damping or its ratio, the soft keys only when soft, the
        restitution only when rigid, an expression stiffness that parses."""
        if self.damping is not None and self.damping_ratio is not None:
            raise ValueError("surface.damping and surface.damping_ratio: give one of them, "
                             "not both")
        soft_keys = [k for k in ("contact_model", "damping_ratio", "damping")
                     if getattr(self, k) is not None]
        if self.stiffness is None and soft_keys:
            raise ValueError(f"surface.{soft_keys[0]} needs surface.stiffness (a soft "
                             "surface; without it the surface is rigid)")
        if self.stiffness is not None and self.restitution > 0:
            raise ValueError("surface.restitution: allowed only on a rigid surface (no "
                             "surface.stiffness); a soft contact dissipates by its damping")
        if isinstance(self.stiffness, str):
            from palpate.sim.soft_contact import compile_stiffness

            compile_stiffness(self.stiffness)  # InputError naming the field

    def keywords(self) -> dict[str, Any]:
        """The constructor keywords.

        Returns
        -------
        dict
            Every field but ``type`` and the contact law's (:data:`CONTACT_FIELDS`), by name.
        """
        return {name: getattr(self, name) for name in type(self).model_fields
                if name != "type" and name not in CONTACT_FIELDS}

    def build(self) -> Surface:
        """The surface this spec describes.

        Constructed at validation and cached; rebuilt if the fields changed since (e.g. by
        an unvalidated ``model_copy(update=...)``).

        Returns
        -------
        Surface
            An instance of :attr:`surface_class`.
        """
        keywords = self.keywords()
        if self._built is None or self._built[0] != keywords:
            self._built = (keywords, self.surface_class(**keywords))
        return self._built[1]


# ----------------------------------------------------------------------------------------
# Kind record
# ----------------------------------------------------------------------------------------


@dataclass(frozen=True)
class SurfaceKind:
    """How a kind module declares itself to :mod:`palpate.surfaces.registry`.

    Attributes
    ----------
    code : int
        ``SurfaceParams.kind`` of its surfaces: its position in ``registry.KINDS``.
    name : str
        Kernel kind name (``KIND_NAMES``).
    p_length : int
        Required ``len(SurfaceParams.p)``.
    eval_into : numba dispatcher
        ``eval_into(S, x, n, hess) -> phi``: φ, outward unit normal and distance Hessian
        (``@inplace``, or ``@allocating`` if it must allocate).
    specs : tuple of type[SpecModel]
        Its spec models (one per ``type`` name, e.g. circle and cylinder).
    grad_norm : numba dispatcher or None
        ``grad_norm(S, x) -> ‖∇φ_r‖`` for normalized kinds; ``None`` for exact distances
        (then ‖∇φ_r‖ = ‖n‖).
    verify : callable or None
        Extra checks of a hand-built :class:`SurfaceParams` (``check_params``).
    """

    code: int
    name: str
    p_length: int
    eval_into: Any
    specs: tuple[type[SpecModel], ...]
    grad_norm: Any = None
    verify: Callable[[SurfaceParams], None] | None = None
