"""Rigid surfaces φ(x) = 0, evaluable from Python and from numba-compiled code.

Conventions: φ > 0 in free space, the normal is the outward unit normal (into free
space), SI units, base-frame Cartesian coordinates. See ``docs/surfaces.md``.

Each kind is one module of :mod:`palpate.surfaces.kinds` (kernel, shape class, spec model,
MuJoCo geometry); :mod:`palpate.surfaces.registry` lists them. Python objects
(:class:`Plane`, :class:`Circle`, :class:`Cylinder`, :class:`Sphere`, :class:`SineWave`,
:class:`Expression`) expose ``.params``, a :class:`SurfaceParams` NamedTuple that jitted
code passes to :func:`surface_eval` / :func:`surface_eval_into`.
"""

from palpate.surfaces.base import GRADIENT_EPS, SpecModel, Surface, SurfaceKind, SurfaceParams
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
    check_params,
    make_params,
    surface_eval,
    surface_eval_into,
    surface_grad_norm,
    surface_project,
)
from palpate.surfaces.kinds.cylinder import Circle, CircleSpec, Cylinder, CylinderSpec
from palpate.surfaces.kinds.ellipsoid import Ellipsoid, EllipsoidSpec
from palpate.surfaces.kinds.expression import Expression, ExpressionSpec
from palpate.surfaces.kinds.plane import Plane, PlaneSpec
from palpate.surfaces.kinds.sine_wave import SineWave, SineWaveSpec
from palpate.surfaces.kinds.sphere import Sphere, SphereSpec
from palpate.surfaces.registry import KINDS, SPEC_MODELS, SURFACE_TYPES, SurfaceSpec
from palpate.surfaces.spec import from_spec, parse_spec

__all__ = [
    "GRADIENT_EPS",
    "KINDS",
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
    "SPEC_MODELS",
    "SURFACE_TYPES",
    "Circle",
    "CircleSpec",
    "Cylinder",
    "CylinderSpec",
    "Ellipsoid",
    "EllipsoidSpec",
    "Expression",
    "ExpressionSpec",
    "Plane",
    "PlaneSpec",
    "SineWave",
    "SineWaveSpec",
    "SpecModel",
    "Sphere",
    "SphereSpec",
    "Surface",
    "SurfaceKind",
    "SurfaceParams",
    "SurfaceSpec",
    "check_params",
    "from_spec",
    "make_params",
    "parse_spec",
    "surface_eval",
    "surface_eval_into",
    "surface_grad_norm",
    "surface_project",
]
