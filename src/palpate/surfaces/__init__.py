"""Rigid surfaces φ(x) = 0, evaluable from Python and from numba-compiled code.

Conventions: φ > 0 in free space, the normal is the outward unit normal (into free
space), SI units, base-frame Cartesian coordinates. See ``docs/surfaces.md``.

Python objects (:class:`Plane`, :class:`Circle`, :class:`Cylinder`, :class:`Sphere`,
:class:`SineWave`, :class:`Expression`) expose ``.params``, a :class:`SurfaceParams`
NamedTuple that jitted code passes to :func:`surface_eval`.
"""

from palpate.surfaces.kernel import (
    KIND_CYLINDER,
    KIND_EXPRESSION,
    KIND_NAMES,
    KIND_PLANE,
    KIND_SINE_WAVE,
    KIND_SPHERE,
    PROJECT_DEGENERATE,
    PROJECT_MAX_ITER,
    PROJECT_NONFINITE,
    PROJECT_OK,
    SurfaceParams,
    check_params,
    make_params,
    surface_eval,
    surface_eval_into,
    surface_grad_norm,
    surface_project,
)
from palpate.surfaces.shapes import (
    GRADIENT_EPS,
    Circle,
    Cylinder,
    Expression,
    Plane,
    SineWave,
    Sphere,
    Surface,
)
from palpate.surfaces.spec import SURFACE_TYPES, from_spec

__all__ = [
    "GRADIENT_EPS",
    "KIND_CYLINDER",
    "KIND_EXPRESSION",
    "KIND_NAMES",
    "KIND_PLANE",
    "KIND_SINE_WAVE",
    "KIND_SPHERE",
    "PROJECT_DEGENERATE",
    "PROJECT_MAX_ITER",
    "PROJECT_NONFINITE",
    "PROJECT_OK",
    "SURFACE_TYPES",
    "Circle",
    "Cylinder",
    "Expression",
    "Plane",
    "SineWave",
    "Sphere",
    "Surface",
    "SurfaceParams",
    "check_params",
    "from_spec",
    "make_params",
    "surface_eval",
    "surface_eval_into",
    "surface_grad_norm",
    "surface_project",
]
