"""User-facing surface types: validated frozen dataclasses wrapping the numba kernel.

Every surface follows the project convention: φ > 0 in free space, ``normal`` is the
outward unit normal (pointing into free space), SI units, base-frame coordinates.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any, ClassVar, Literal

import numpy as np

from palpate.errors import InputError
from palpate.surfaces.kernel import (
    KIND_CYLINDER,
    KIND_EXPRESSION,
    KIND_PLANE,
    KIND_SINE_WAVE,
    KIND_SPHERE,
    PROJECT_DEGENERATE,
    PROJECT_MAX_ITER,
    PROJECT_OK,
    SurfaceParams,
    make_params,
    surface_eval,
    surface_grad_norm,
    surface_project,
)

Side = Literal["outside", "inside"]
SIDES: dict[str, float] = {"outside": 1.0, "inside": -1.0}
"""Where free space is, relative to a closed/curved surface, and the sign it gives φ."""

CIRCLE_PLANES: dict[str, tuple[int, int, int]] = {"xy": (0, 1, 2), "yz": (1, 2, 0), "xz": (0, 2, 1)}
"""Circle plane → (index of first centre coordinate, of second, of the axis)."""

GRADIENT_EPS = 1e-9
"""``check_contact_point`` rejects points where ‖∇φ_r‖ is below this."""

# Absolute tolerance on |k·û| / ‖k‖ for the sine wave vector to count as perpendicular.
_PERP_TOL = 1e-9

_DESCRIBE_TEXT_MAX = 80  # characters of expression text shown by describe()

Vector = Sequence[float] | np.ndarray


# ----------------------------------------------------------------------------------------
# Validation helpers (each names the field and the allowed range in its message)
# ----------------------------------------------------------------------------------------


def _vector(name: str, value: Any, dim: int = 3) -> tuple[float, ...]:
    """Coerce ``value`` to a tuple of ``dim`` finite floats."""
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError, OverflowError):
        raise InputError(f"{name}: expected {dim} finite numbers, got {value!r}") from None
    if arr.shape != (dim,) or not np.all(np.isfinite(arr)):
        raise InputError(f"{name}: expected {dim} finite numbers, got {value!r}")
    return tuple(float(v) for v in arr)


def _unit(name: str, value: Any) -> tuple[float, float, float]:
    """Coerce to a unit 3-vector; idempotent so ``spec()`` round-trips bit-exactly."""
    v = _vector(name, value)
    norm = math.sqrt(sum(c * c for c in v))
    if norm == 0.0:
        raise InputError(f"{name}: must be a non-zero vector, got {value!r}")
    if abs(norm - 1.0) <= 4 * np.finfo(float).eps:
        return v  # type: ignore[return-value]
    return tuple(c / norm for c in v)  # type: ignore[return-value]


def _finite(name: str, value: Any) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError, OverflowError):
        raise InputError(f"{name}: expected a finite number, got {value!r}") from None
    if not math.isfinite(v):
        raise InputError(f"{name}: expected a finite number, got {value!r}")
    return v


def _positive(name: str, value: Any) -> float:
    v = _finite(name, value)
    if v <= 0.0:
        raise InputError(f"{name}: must be > 0 (finite, metres), got {value!r}")
    return v


def _side(value: Any) -> str:
    if not isinstance(value, str) or value not in SIDES:
        raise InputError(f"side: expected one of {sorted(SIDES)}, got {value!r}")
    return str(value)


def _point(x: Any) -> np.ndarray:
    """Coerce a query point to a contiguous float64 (3,) array, rejecting NaN/inf."""
    try:
        arr = np.ascontiguousarray(x, dtype=np.float64)
    except (TypeError, ValueError, OverflowError):
        raise InputError(f"x: expected 3 finite coordinates, got {x!r}") from None
    if arr.shape != (3,):
        raise InputError(f"x: expected shape (3,), got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise InputError(f"x: coordinates must be finite, got {arr.tolist()}")
    return arr


def _fmt(v: Sequence[float]) -> str:
    return "(" + ", ".join(f"{c:.6g}" for c in v) + ")"


# ----------------------------------------------------------------------------------------
# Base class
# ----------------------------------------------------------------------------------------


class Surface(ABC):
    """Common interface of all surfaces; subclasses only build :class:`SurfaceParams`."""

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
        xa = _point(x)
        phi, n, hess = surface_eval(self.params, xa)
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
        return float(surface_grad_norm(self.params, _point(x)))

    def check_contact_point(self, x: Vector) -> None:
        """Raise unless the surface normal is well defined at ``x``.

        Raises
        ------
        InputError
            "surface gradient vanishes at ..." when ‖∇φ_r(x)‖ < :data:`GRADIENT_EPS`.
        """
        xa = _point(x)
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
        xa = _point(x)
        tol = _positive("tol", tol)
        if not isinstance(max_iter, int | np.integer) or max_iter < 1:
            raise InputError(f"max_iter: must be an integer >= 1, got {max_iter!r}")
        y, iters, status = surface_project(self.params, xa, tol, int(max_iter))
        if status == PROJECT_OK:
            return y
        where = f"{self.describe()} from x={xa.tolist()}"
        if status == PROJECT_DEGENERATE:
            raise InputError(
                f"project: surface gradient vanishes at {y.tolist()} while projecting onto {where}"
            )
        if status == PROJECT_MAX_ITER:
            raise InputError(
                f"project: no convergence to |phi| <= {tol:g} in {iters} Newton steps onto "
                f"{where}; last point {y.tolist()}"
            )
        raise InputError(f"project: left the surface function's domain onto {where}")


# ----------------------------------------------------------------------------------------
# Concrete surfaces
# ----------------------------------------------------------------------------------------


@dataclass(frozen=True, init=False)
class Plane(Surface):
    """Plane through ``point`` with outward unit normal: φ = n·(x − point).

    Parameters
    ----------
    normal : array_like, default (0, 0, 1)
        Normal pointing into free space; normalized, must be non-zero. Stored as
        :attr:`unit_normal` because ``normal`` is the evaluation method
        :meth:`Surface.normal` shared by all surfaces.
    point : array_like, default (0, 0, 0)
        Any point of the plane, metres.
    """

    unit_normal: tuple[float, float, float]
    point: tuple[float, float, float]
    type_name: ClassVar[str] = "plane"

    def __init__(self, normal: Vector = (0.0, 0.0, 1.0), point: Vector = (0.0, 0.0, 0.0)) -> None:
        object.__setattr__(self, "unit_normal", _unit("normal", normal))
        object.__setattr__(self, "point", _vector("point", point))

    def _build_params(self) -> SurfaceParams:
        d = float(np.dot(self.unit_normal, self.point))
        return make_params(KIND_PLANE, [*self.unit_normal, d])

    def describe(self) -> str:
        return f"plane normal {_fmt(self.unit_normal)} through {_fmt(self.point)}"

    def spec(self) -> dict[str, Any]:
        return {
            "type": self.type_name,
            "normal": list(self.unit_normal),
            "point": list(self.point),
        }


@dataclass(frozen=True)
class Cylinder(Surface):
    """Infinite circular cylinder: φ = side·(ρ − radius), ρ = distance to the axis.

    Parameters
    ----------
    center : array_like
        A point on the axis, metres.
    axis : array_like
        Axis direction; normalized, must be non-zero.
    radius : float
        Radius > 0, metres.
    side : {"outside", "inside"}, default "outside"
        Where free space is ("inside" e.g. for the bore of a pipe).
    """

    center: tuple[float, float, float]
    axis: tuple[float, float, float]
    radius: float
    side: Side = "outside"
    type_name: ClassVar[str] = "cylinder"

    def __post_init__(self) -> None:
        object.__setattr__(self, "center", _vector("center", self.center))
        object.__setattr__(self, "axis", _unit("axis", self.axis))
        object.__setattr__(self, "radius", _positive("radius", self.radius))
        object.__setattr__(self, "side", _side(self.side))

    def _build_params(self) -> SurfaceParams:
        return make_params(KIND_CYLINDER, [*self.center, *self.axis, self.radius, SIDES[self.side]])

    def describe(self) -> str:
        return (
            f"cylinder r={self.radius:.6g} m, axis {_fmt(self.axis)} through "
            f"{_fmt(self.center)}, free space {self.side}"
        )

    def spec(self) -> dict[str, Any]:
        return {
            "type": self.type_name,
            "center": list(self.center),
            "axis": list(self.axis),
            "radius": self.radius,
            "side": self.side,
        }


@dataclass(frozen=True)
class Circle(Surface):
    """Circle in a coordinate plane, i.e. a :class:`Cylinder` with axis normal to it.

    Parameters
    ----------
    center : array_like
        Two in-plane centre coordinates, in the order the plane names them
        (``plane="xz"``: (x, z)), metres.
    radius : float
        Radius > 0, metres.
    plane : {"xy", "yz", "xz"}, default "xy"
        Plane containing the circle; the cylinder axis is the remaining base axis.
    side : {"outside", "inside"}, default "outside"
        Where free space is.
    """

    center: tuple[float, float]
    radius: float
    plane: str = "xy"
    side: Side = "outside"
    type_name: ClassVar[str] = "circle"

    def __post_init__(self) -> None:
        object.__setattr__(self, "center", _vector("center", self.center, dim=2))
        object.__setattr__(self, "radius", _positive("radius", self.radius))
        if not isinstance(self.plane, str) or self.plane not in CIRCLE_PLANES:
            raise InputError(f"plane: expected one of {list(CIRCLE_PLANES)}, got {self.plane!r}")
        object.__setattr__(self, "side", _side(self.side))

    @cached_property
    def cylinder(self) -> Cylinder:
        """The equivalent :class:`Cylinder`."""
        i, j, k = CIRCLE_PLANES[self.plane]
        center = [0.0, 0.0, 0.0]
        center[i], center[j] = self.center
        axis = [0.0, 0.0, 0.0]
        axis[k] = 1.0
        return Cylinder(tuple(center), tuple(axis), self.radius, self.side)  # type: ignore[arg-type]

    def _build_params(self) -> SurfaceParams:
        return self.cylinder.params

    def describe(self) -> str:
        return (
            f"circle r={self.radius:.6g} m at {_fmt(self.center)} in the {self.plane} plane, "
            f"free space {self.side}"
        )

    def spec(self) -> dict[str, Any]:
        return {
            "type": self.type_name,
            "center": list(self.center),
            "radius": self.radius,
            "plane": self.plane,
            "side": self.side,
        }


@dataclass(frozen=True)
class Sphere(Surface):
    """Sphere: φ = side·(‖x − center‖ − radius).

    Parameters
    ----------
    center : array_like
        Centre, metres.
    radius : float
        Radius > 0, metres.
    side : {"outside", "inside"}, default "outside"
        Where free space is.
    """

    center: tuple[float, float, float]
    radius: float
    side: Side = "outside"
    type_name: ClassVar[str] = "sphere"

    def __post_init__(self) -> None:
        object.__setattr__(self, "center", _vector("center", self.center))
        object.__setattr__(self, "radius", _positive("radius", self.radius))
        object.__setattr__(self, "side", _side(self.side))

    def _build_params(self) -> SurfaceParams:
        return make_params(KIND_SPHERE, [*self.center, self.radius, SIDES[self.side]])

    def describe(self) -> str:
        return f"sphere r={self.radius:.6g} m at {_fmt(self.center)}, free space {self.side}"

    def spec(self) -> dict[str, Any]:
        return {
            "type": self.type_name,
            "center": list(self.center),
            "radius": self.radius,
            "side": self.side,
        }


@dataclass(frozen=True)
class SineWave(Surface):
    """Sinusoidal height field: φ_r = u·(x − o) − A·sin(k·(x − o) + phase), normalized.

    Parameters
    ----------
    origin : array_like
        Reference point o, metres.
    up : array_like
        Height direction u, pointing into free space; normalized, must be non-zero.
    wave_vector : array_like
        k (rad/m), perpendicular to ``up`` (|k·û| <= 1e-9·‖k‖); ‖k‖ = 2π/wavelength.
    amplitude : float
        A, metres (finite).
    phase : float, default 0.0
        Phase offset, radians (finite).
    """

    origin: tuple[float, float, float]
    up: tuple[float, float, float]
    wave_vector: tuple[float, float, float]
    amplitude: float
    phase: float = 0.0
    type_name: ClassVar[str] = "sine_wave"

    def __post_init__(self) -> None:
        object.__setattr__(self, "origin", _vector("origin", self.origin))
        object.__setattr__(self, "up", _unit("up", self.up))
        k = _vector("wave_vector", self.wave_vector)
        k_norm = math.hypot(*k)  # no underflow to 0 for tiny k (nor overflow for huge)
        along = abs(sum(a * b for a, b in zip(k, self.up, strict=True)))
        if along > _PERP_TOL * k_norm:
            raise InputError(
                f"wave_vector: must be perpendicular to up (|k·up|/|k| <= {_PERP_TOL:g}), "
                f"got k={k} with |k·up|/|k| = {along / k_norm:.3g}"
            )
        object.__setattr__(self, "wave_vector", k)
        object.__setattr__(self, "amplitude", _finite("amplitude", self.amplitude))
        object.__setattr__(self, "phase", _finite("phase", self.phase))

    def _build_params(self) -> SurfaceParams:
        return make_params(
            KIND_SINE_WAVE,
            [*self.origin, *self.up, *self.wave_vector, self.amplitude, self.phase],
        )

    def describe(self) -> str:
        k_norm = math.hypot(*self.wave_vector)
        wavelength = 2 * math.pi / k_norm if k_norm > 0 else math.inf
        return (
            f"sine wave A={self.amplitude:.6g} m, wavelength {wavelength:.6g} m, up "
            f"{_fmt(self.up)} from {_fmt(self.origin)}"
        )

    def spec(self) -> dict[str, Any]:
        return {
            "type": self.type_name,
            "origin": list(self.origin),
            "up": list(self.up),
            "wave_vector": list(self.wave_vector),
            "amplitude": self.amplitude,
            "phase": self.phase,
        }


@dataclass(frozen=True)
class Expression(Surface):
    """Implicit surface φ_r(x, y, z) = 0 from a user expression, normalized.

    The user chooses the sign: φ_r must be > 0 in free space. The text is parsed by a
    whitelist parser (no ``eval``); see :func:`palpate.surfaces.expr_parser.parse_expression`
    for the grammar. Gradient and Hessian are differentiated symbolically and compiled for
    the numba VM. The normal is not checked at construction: call
    :meth:`check_contact_point` where contact starts.

    Parameters
    ----------
    text : str
        Expression, e.g. ``"(x-0.15)**2 + y**2 - 0.01"``.
    variables : sequence of str, default ("x", "y", "z")
        Names used in ``text`` for the base-frame x, y, z coordinates.
    """

    text: str
    variables: tuple[str, str, str] = ("x", "y", "z")
    type_name: ClassVar[str] = "expression"
    _sympy: Any = field(default=None, init=False, repr=False, compare=False, hash=False)

    def __post_init__(self) -> None:
        # Imported lazily: SymPy costs ~0.5 s to import and only expressions need it.
        from palpate.surfaces.expr_parser import parse_expression, validate_variables

        object.__setattr__(self, "variables", validate_variables(self.variables))
        object.__setattr__(self, "_sympy", parse_expression(self.text, self.variables))

    @property
    def sympy_expr(self) -> Any:
        """The parsed SymPy expression φ_r, in real symbols named x, y, z."""
        return self._sympy

    def _build_params(self) -> SurfaceParams:
        from palpate.surfaces.expr_compiler import compile_expression

        code, consts = compile_expression(self._sympy)
        return make_params(KIND_EXPRESSION, [], code, consts)

    def describe(self) -> str:
        # Long user expressions are elided: describe() labels plots and log lines.
        text = " ".join(self.text.split())
        if len(text) > _DESCRIBE_TEXT_MAX:
            text = text[: _DESCRIBE_TEXT_MAX - 3] + "..."
        return f"expression surface {text!r} = 0"

    def spec(self) -> dict[str, Any]:
        return {"type": self.type_name, "text": self.text, "variables": list(self.variables)}
