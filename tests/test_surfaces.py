"""Tests for palpate.surfaces: conventions, derivatives, expression VM, parser, numba use."""

from __future__ import annotations

import importlib
import inspect
import math
import pkgutil
import re
import zlib
from dataclasses import dataclass
from typing import get_args

import numpy as np
import pytest
from numba import njit

from palpate.errors import InputError
from palpate.scenarios import validate
from palpate.scenarios.schema import Scenario
from palpate.surfaces import (
    KIND_CYLINDER,
    KIND_EXPRESSION,
    KIND_PLANE,
    KIND_SINE_WAVE,
    KIND_SPHERE,
    KINDS,
    PROJECT_OK,
    SPEC_MODELS,
    SURFACE_TYPES,
    Circle,
    Cylinder,
    Ellipsoid,
    Expression,
    Plane,
    SineWave,
    Sphere,
    Surface,
    SurfaceParams,
    SurfaceSpec,
    check_params,
    from_spec,
    make_params,
    parse_spec,
    surface_eval,
    surface_eval_into,
    surface_grad_norm,
    surface_project,
)
from palpate.surfaces.base import CONTACT_FIELDS
from palpate.surfaces.vm import vm_eval_raw

FUNKY = (
    "z - 0.02*sin(20*x)*cos(15*y) - 0.01*exp(-x^2) + 1e-3*log(2 + y**2)"
    " + 0.005*sqrt(1 + x**2) + 0.001*tan(x/10) + 0.001*abs(y - 5) + 2^x/300"
    " - (1 + x**2)**1.5/50 + 0.01/(3 + y) + pi/100 - 0.1"
)


def funky_numpy(p: np.ndarray) -> float:
    """Direct numpy evaluation of FUNKY, the reference for the VM."""
    x, y, z = p
    return (
        z
        - 0.02 * np.sin(20 * x) * np.cos(15 * y)
        - 0.01 * np.exp(-(x**2))
        + 1e-3 * np.log(2 + y**2)
        + 0.005 * np.sqrt(1 + x**2)
        + 0.001 * np.tan(x / 10)
        + 0.001 * abs(y - 5)
        + 2**x / 300
        - (1 + x**2) ** 1.5 / 50
        + 0.01 / (3 + y)
        + np.pi / 100
        - 0.1
    )


@dataclass(frozen=True)
class Case:
    """A surface, anchors near it, and points known to be in free space / inside solid."""

    name: str
    surface: Surface
    anchors: tuple[tuple[float, float, float], ...]
    free: tuple[float, float, float]
    solid: tuple[float, float, float]
    exact_distance: bool  # plane/cylinder/sphere: n is the gradient of φ everywhere


K1 = (2 * math.pi / 0.2, 2 * math.pi / 0.3, 0.0)
UP_TILT = (0.0, 1.0, 1.0)
K_TILT = (30.0, 10.0, -10.0)  # perpendicular to UP_TILT

CASES = [
    Case(
        "plane",
        Plane((1, 2, 2), (0.1, -0.2, 0.3)),
        ((0.2, 0.1, 0.2), (-0.3, 0.4, 0.1)),
        (1.0, 1.0, 1.0),
        (-1.0, -1.0, -1.0),
        True,
    ),
    Case("plane_default", Plane(), ((0.3, -0.2, 0.05),), (0.0, 0.0, 0.1), (0.0, 0.0, -0.1), True),
    Case(
        "cylinder",
        Cylinder((0.1, 0.2, 0.3), (1, 1, 0), 0.1),
        ((0.1, 0.2, 0.41), (0.66, 0.64, 0.3), (0.0, 0.3, 0.25)),
        (0.1, 0.2, 0.5),
        (0.3, 0.4, 0.3),
        True,
    ),
    Case(
        "pipe_inside",
        Cylinder((0.0, 0.0, 0.0), (0, 0, 1), 0.2, side="inside"),
        ((0.19, 0.02, 0.5), (-0.1, -0.15, -0.3)),
        (0.05, 0.0, 1.0),
        (0.3, 0.0, 0.0),
        True,
    ),
    Case(
        "circle",
        Circle((0.15, 0.0), 0.1),
        ((0.26, 0.01, 0.0), (0.1, 0.09, 0.7)),
        (0.3, 0.0, 0.0),
        (0.15, 0.0, 0.3),
        True,
    ),
    Case(
        "circle_xz_inside",
        Circle((0.2, 0.5), 0.05, plane="xz", side="inside"),
        ((0.25, 3.0, 0.51), (0.17, -1.0, 0.46)),
        (0.2, 0.0, 0.5),
        (0.2, 0.0, 0.6),
        True,
    ),
    Case(
        "sphere",
        Sphere((0.1, -0.1, 0.4), 0.15),
        ((0.26, -0.1, 0.4), (0.1, 0.0, 0.3)),
        (0.1, -0.1, 0.6),
        (0.1, -0.1, 0.45),
        True,
    ),
    Case(
        "sphere_inside",
        Sphere((0.0, 0.0, 0.0), 0.3, side="inside"),
        ((0.0, 0.29, 0.05), (0.2, 0.2, 0.1)),
        (0.0, 0.0, 0.1),
        (0.0, 0.0, 0.5),
        True,
    ),
    Case(
        "sine_wave",
        SineWave((0.1, 0.0, 0.2), (0, 0, 1), K1, 0.01, phase=0.3),
        ((0.03, 0.05, 0.2), (-0.1, 0.2, 0.21), (0.0, 0.0, 0.19)),
        (0.0, 0.0, 0.3),
        (0.0, 0.0, 0.1),
        False,
    ),
    Case(
        "sine_wave_tilted",
        SineWave((0.0, 0.0, 0.0), UP_TILT, K_TILT, 0.02),
        ((0.05, 0.01, 0.0), (-0.02, -0.1, 0.1)),
        (0.0, 0.2, 0.2),
        (0.0, -0.2, -0.2),
        False,
    ),
    Case(
        "expr_circle",
        Expression("(x-0.15)**2 + (y)**2 - 0.01"),
        ((0.26, 0.01, 0.0), (0.1, 0.09, 0.7)),
        (0.3, 0.0, 0.0),
        (0.15, 0.0, 0.3),
        False,
    ),
    Case(
        "expr_sphere",
        Expression("(x-0.1)^2 + (y+0.1)^2 + (z-0.4)^2 - 0.15^2"),
        ((0.26, -0.1, 0.4), (0.1, 0.0, 0.3)),
        (0.1, -0.1, 0.6),
        (0.1, -0.1, 0.45),
        False,
    ),
    Case(
        "expr_funky",
        Expression(FUNKY),
        ((0.05, 0.02, 0.1), (-0.2, 0.1, 0.05)),
        (0.0, 0.0, 1.0),
        (0.0, 0.0, -1.0),
        False,
    ),
    Case(
        "expr_renamed",
        Expression("w - 0.05*cos(10*u + 3*v)", variables=("u", "v", "w")),
        ((0.02, -0.03, 0.03),),
        (0.0, 0.0, 0.2),
        (0.0, 0.0, -0.2),
        False,
    ),
]
CASES += [
    Case(
        "ellipsoid",
        Ellipsoid((0.5, 0.0, 0.3), (0.08, 0.06, 0.04), (10.0, -20.0, 30.0)),
        ((0.55, 0.02, 0.33), (0.45, -0.03, 0.28), (0.5, 0.0, 0.35)),
        (0.5, 0.0, 0.4),
        (0.5, 0.0, 0.3),
        False,
    ),
    Case(
        "ellipsoid_inside",
        Ellipsoid((0.0, 0.0, 0.0), (0.2, 0.1, 0.1), side="inside"),
        ((0.19, 0.02, 0.01), (-0.1, -0.05, 0.06)),
        (0.0, 0.0, 0.0),
        (0.0, 0.0, 0.3),
        False,
    ),
]
CASE_IDS = [c.name for c in CASES]


def surface_points(case: Case) -> list[np.ndarray]:
    """Project anchors (plus fixed small offsets) onto the surface."""
    rng = np.random.default_rng(zlib.crc32(case.name.encode()))
    points = []
    for anchor in case.anchors:
        for _ in range(2):
            start = np.asarray(anchor) + rng.normal(scale=0.005, size=3)
            points.append(case.surface.project(start))
    return points


def tangent_basis(n: np.ndarray) -> np.ndarray:
    """Return a (3, 2) orthonormal basis of the plane orthogonal to n."""
    return np.linalg.svd(n.reshape(1, 3))[2][1:].T


def fd_gradient(f, x: np.ndarray, h: float = 1e-6) -> np.ndarray:
    """Central-difference Jacobian of f (scalar or vector valued), columns = ∂/∂x_j."""
    cols = []
    for j in range(3):
        e = np.zeros(3)
        e[j] = h
        cols.append((np.asarray(f(x + e)) - np.asarray(f(x - e))) / (2 * h))
    return np.stack(cols, axis=-1)


# ----------------------------------------------------------------------------------------
# Conventions and derivatives, every surface type
# ----------------------------------------------------------------------------------------


@pytest.mark.parametrize("case", CASES, ids=CASE_IDS)
def test_projection_lands_on_surface(case: Case) -> None:
    for y in surface_points(case):
        assert abs(case.surface.value(y)) < 1e-12


@pytest.mark.parametrize("case", CASES, ids=CASE_IDS)
def test_free_space_side(case: Case) -> None:
    assert case.surface.value(case.free) > 0
    assert case.surface.value(case.solid) < 0


@pytest.mark.parametrize("case", CASES, ids=CASE_IDS)
def test_sign_convention_along_normal(case: Case) -> None:
    delta = 1e-3
    for y in surface_points(case):
        n = case.surface.normal(y)
        above = case.surface.value(y + delta * n)
        below = case.surface.value(y - delta * n)
        assert above > 0 > below
        # φ is a (first-order) signed distance: ±δ up to curvature terms O(δ²κ)
        assert above == pytest.approx(delta, rel=0.1)
        assert below == pytest.approx(-delta, rel=0.1)


@pytest.mark.parametrize("case", CASES, ids=CASE_IDS)
def test_unit_normal_on_surface(case: Case) -> None:
    for y in surface_points(case):
        assert np.linalg.norm(case.surface.normal(y)) == pytest.approx(1.0, abs=1e-14)


@pytest.mark.parametrize("case", CASES, ids=CASE_IDS)
def test_normal_is_gradient_of_phi(case: Case) -> None:
    for y in surface_points(case):
        grad = fd_gradient(case.surface.value, y)
        np.testing.assert_allclose(case.surface.normal(y), grad, rtol=0, atol=1e-7)


@pytest.mark.parametrize("case", CASES, ids=CASE_IDS)
def test_hessian_is_jacobian_of_normal(case: Case) -> None:
    """Tangential columns for all kinds; full matrix where φ is an exact distance.

    For normalized kinds the Jacobian of the unit-normal field along n depends on how φ_r
    is written, while hess is the (intrinsic) signed-distance Hessian with hess·n = 0.
    """
    for y in surface_points(case):
        _, n, hess = case.surface.evaluate(y)
        jac = fd_gradient(case.surface.normal, y)
        scale = max(np.linalg.norm(hess), 1.0)
        T = tangent_basis(n)
        assert np.linalg.norm((jac - hess) @ T) <= 1e-5 * scale
        np.testing.assert_allclose(hess, hess.T, rtol=0, atol=1e-12 * scale)
        assert np.linalg.norm(hess @ n) <= 1e-12 * scale
        if case.exact_distance:
            assert np.linalg.norm(jac - hess) <= 1e-5 * scale


@pytest.mark.parametrize("case", [c for c in CASES if c.exact_distance], ids=lambda c: c.name)
def test_projection_is_closest_point_for_exact_kinds(case: Case) -> None:
    rng = np.random.default_rng(7)
    for anchor in case.anchors:
        x = np.asarray(anchor) + rng.normal(scale=0.02, size=3)
        y = case.surface.project(x)
        n = case.surface.normal(y)
        offset = x - y
        # closest point: the offset is along the normal and its length is |φ(x)|
        assert np.linalg.norm(offset - (offset @ n) * n) < 1e-12
        assert offset @ n == pytest.approx(case.surface.value(x), abs=1e-12)


def test_sine_wave_crest_curvature() -> None:
    """At a crest of z = A sin(kx) (free space above) the distance Hessian is A k² e_x e_xᵀ."""
    k, amp = 2 * math.pi / 0.2, 0.01
    wave = SineWave((0, 0, 0), (0, 0, 1), (k, 0, 0), amp)
    crest = np.array([0.05, 0.3, amp])  # sin(k·0.05) = 1
    phi, n, hess = wave.evaluate(crest)
    assert phi == pytest.approx(0.0, abs=1e-15)
    np.testing.assert_allclose(n, [0, 0, 1], atol=1e-14)
    expected = np.zeros((3, 3))
    expected[0, 0] = amp * k**2
    np.testing.assert_allclose(hess, expected, atol=1e-12)


# ----------------------------------------------------------------------------------------
# Expression surfaces vs the built-in kinds
# ----------------------------------------------------------------------------------------


def assert_same_on_surface(a: Surface, b: Surface, points: list[np.ndarray]) -> None:
    for y in points:
        phi_a, n_a, h_a = a.evaluate(y)
        phi_b, n_b, h_b = b.evaluate(y)
        assert abs(phi_a - phi_b) <= 1e-10
        np.testing.assert_allclose(n_a, n_b, rtol=0, atol=1e-10)
        np.testing.assert_allclose(h_a, h_b, rtol=0, atol=1e-10)


@pytest.mark.parametrize(
    "side, text",
    [("outside", "(x-0.15)**2 + (y)**2 - 0.01"), ("inside", "0.01 - (x-0.15)**2 - y**2")],
)
def test_expression_circle_matches_cylinder(side: str, text: str) -> None:
    circle = Circle((0.15, 0.0), 0.1, side=side)
    t = np.linspace(0, 2 * np.pi, 13)
    points = [
        np.array([0.15 + 0.1 * math.cos(a), 0.1 * math.sin(a), z])
        for a, z in zip(t, np.linspace(-1, 1, 13), strict=True)
    ]
    assert_same_on_surface(Expression(text), circle, points)
    assert_same_on_surface(Expression(text), circle.cylinder, points)


def test_expression_sphere_matches_sphere() -> None:
    sphere = Sphere((0.1, -0.1, 0.4), 0.15)
    expr = Expression("(x-0.1)^2 + (y+0.1)^2 + (z-0.4)^2 - 0.15^2")
    rng = np.random.default_rng(3)
    dirs = rng.normal(size=(10, 3))
    points = [np.array(sphere.center) + 0.15 * d / np.linalg.norm(d) for d in dirs]
    assert_same_on_surface(expr, sphere, points)


def test_expression_sine_wave_matches_sine_wave() -> None:
    wave = SineWave((0.1, 0.0, 0.2), (0, 0, 1), K1, 0.01, phase=0.3)
    text = f"(z - 0.2) - 0.01*sin({K1[0]!r}*(x - 0.1) + {K1[1]!r}*y + 0.3)"
    expr = Expression(text)
    points = surface_points(CASES[CASE_IDS.index("sine_wave")])
    assert_same_on_surface(expr, wave, points)


def test_circle_behaves_as_cylinder() -> None:
    circle = Circle((0.2, 0.5), 0.05, plane="xz", side="inside")
    cyl = Cylinder((0.2, 0.0, 0.5), (0, 1, 0), 0.05, side="inside")
    assert circle.cylinder == cyl
    np.testing.assert_array_equal(circle.params.p, cyl.params.p)
    assert circle.params.kind == KIND_CYLINDER


# ----------------------------------------------------------------------------------------
# Expression VM and parser
# ----------------------------------------------------------------------------------------


def raw_eval(expr: Expression, x) -> tuple[float, np.ndarray, np.ndarray]:
    grad = np.empty(3)
    hess = np.empty((3, 3))
    S = expr.params
    phi_r = vm_eval_raw(S.code, S.consts, np.asarray(x, dtype=float), grad, hess)
    return phi_r, grad, hess


def test_vm_matches_numpy_reference() -> None:
    expr = Expression(FUNKY)
    rng = np.random.default_rng(11)
    for x in rng.uniform(-0.5, 0.5, size=(20, 3)):
        phi_r, grad, hess = raw_eval(expr, x)
        assert phi_r == pytest.approx(funky_numpy(x), rel=1e-13, abs=1e-15)
        np.testing.assert_allclose(grad, fd_gradient(funky_numpy, x), atol=1e-7)
        np.testing.assert_allclose(
            hess, fd_gradient(lambda p: fd_gradient(funky_numpy, p, 1e-5), x, 1e-5), atol=1e-4
        )


@pytest.mark.parametrize(
    "text, point, expected",
    [
        ("2^3^2", (0, 0, 0), 512.0),  # right-associative power
        ("-x**2", (3, 0, 0), -9.0),  # power binds tighter than unary minus
        ("2**-1 + x", (0, 0, 0), 0.5),
        ("x/y/z", (8, 2, 2), 2.0),  # left-associative division
        ("x - y - z", (1, 2, 3), -4.0),
        ("1.5e-3 + .5 + 5. + 2E2", (0, 0, 0), 205.5015),
        ("2*pi*x", (1, 0, 0), 2 * math.pi),
        ("(-x)**3 + abs(y) + sqrt(z)", (2, -3, 4), -8.0 + 3.0 + 2.0),
        ("x ** 0.5 * 4", (9, 0, 0), 12.0),
        ("log(exp(y)) + +z", (0, 1.25, 2), 3.25),
    ],
)
def test_parser_semantics(text: str, point, expected: float) -> None:
    assert raw_eval(Expression(text), point)[0] == pytest.approx(expected, rel=1e-15)


@pytest.mark.parametrize(
    "text, offending",
    [
        ("__import__('os')", "__import__"),
        ("x.real", "'.'"),
        ("lambda: 1", "lambda"),
        ("(lambda x: x)(1)", "lambda"),
        ("foo(x) + 1", "foo"),
        ("q + x", "q"),
        ("(x + 1", "')'"),
        ("x + 1)", "')'"),
        ("((x)", "')'"),
        ("", "empty"),
        ("x y", "'y'"),
        ("2x", "'x'"),
        ("x +", "end of input"),
        ("sin x", "sin"),
        ("sin(x, y)", "','"),
        ("x; import os", "';'"),
        ("1e999", "1e999"),
        ("x[0]", "'['"),
        ("E + x", "'E'"),
    ],
)
def test_parser_rejects(text: str, offending: str) -> None:
    with pytest.raises(ValueError, match=re.escape(offending)):
        Expression(text)


def test_parser_error_lists_allowed_vocabulary() -> None:
    with pytest.raises(ValueError, match=r"allowed: .*sin, cos, tan, exp, log, sqrt, abs"):
        Expression("gamma(x)")


def test_parser_rejects_deep_nesting_cleanly() -> None:
    with pytest.raises(ValueError, match="nesting"):
        Expression("(" * 500 + "x" + ")" * 500)
    with pytest.raises(ValueError, match="nesting"):
        Expression("-" * 500 + "x")


def test_non_real_constant_rejected() -> None:
    with pytest.raises(ValueError, match="not a finite real"):
        Expression("x + sqrt(-1)").params  # noqa: B018


def test_check_contact_point() -> None:
    expr = Expression("x**2")
    with pytest.raises(ValueError, match="surface gradient vanishes at"):
        expr.check_contact_point((0.0, 0.0, 0.0))
    expr.check_contact_point((1.0, 0.0, 0.0))
    with pytest.raises(ValueError, match="surface gradient vanishes at"):
        Cylinder((0, 0, 0), (0, 0, 1), 0.1).check_contact_point((0.0, 0.0, 0.3))
    Plane().check_contact_point((1.0, 2.0, 3.0))


# ----------------------------------------------------------------------------------------
# Python API validation
# ----------------------------------------------------------------------------------------


@pytest.mark.parametrize("bad", [(np.nan, 0, 0), (0, np.inf, 0), (0, 0), "abc", (0, 0, 0, 0)])
def test_evaluate_rejects_bad_points(bad) -> None:
    with pytest.raises(ValueError, match="x: "):
        Sphere((0, 0, 0), 1.0).evaluate(bad)


def test_evaluate_outside_expression_domain() -> None:
    with pytest.raises(ValueError, match="not finite"):
        Expression("z - log(x)").evaluate((-1.0, 0.0, 0.0))


@pytest.mark.parametrize(
    "factory, field",
    [
        (lambda: Plane(normal=(0, 0, 0)), "normal"),
        (lambda: Plane(point=(0, 0)), "point"),
        (lambda: Cylinder((0, 0, 0), (0, 0, 1), 0.0), "radius"),
        (lambda: Cylinder((0, 0, 0), (0, 0, 1), 0.1, side="left"), "side"),
        (lambda: Cylinder((0, 0, np.nan), (0, 0, 1), 0.1), "center"),
        (lambda: Circle((0, 0), -1.0), "radius"),
        (lambda: Circle((0, 0, 0), 1.0), "center"),
        (lambda: Circle((0, 0), 1.0, plane="xx"), "plane"),
        (lambda: Sphere((0, 0, 0), math.inf), "radius"),
        (lambda: SineWave((0, 0, 0), (0, 0, 1), (1, 0, 1), 0.01), "wave_vector"),
        (lambda: SineWave((0, 0, 0), (0, 0, 0), (1, 0, 0), 0.01), "up"),
        (lambda: SineWave((0, 0, 0), (0, 0, 1), (1, 0, 0), "big"), "amplitude"),
        (lambda: Expression("x", variables=("x", "y")), "variables"),
        (lambda: Expression("x", variables=("x", "x", "z")), "variables"),
        (lambda: Expression("x", variables=("sin", "y", "z")), "variables"),
    ],
)
def test_constructor_validation_names_field(factory, field: str) -> None:
    with pytest.raises(ValueError, match=f"^{field}: "):
        factory()


def test_project_failures_raise() -> None:
    with pytest.raises(ValueError, match="gradient vanishes"):
        Sphere((0, 0, 0), 0.1).project((0.0, 0.0, 0.0))
    wave = SineWave((0, 0, 0), (0, 0, 1), (40, 0, 0), 0.05)
    with pytest.raises(ValueError, match="no convergence"):
        wave.project((0.01, 0.0, 0.3), max_iter=1)
    with pytest.raises(ValueError, match="tol"):
        wave.project((0.01, 0.0, 0.3), tol=0.0)


def test_degenerate_points_return_zero_normal() -> None:
    phi, n, hess = Sphere((0, 0, 0), 0.1).evaluate((0, 0, 0))
    assert phi == pytest.approx(-0.1)
    assert not n.any() and not hess.any()


# ----------------------------------------------------------------------------------------
# Specs, params layout, description
# ----------------------------------------------------------------------------------------


@pytest.mark.parametrize("case", CASES, ids=CASE_IDS)
def test_spec_round_trip(case: Case) -> None:
    spec = case.surface.spec()
    assert spec["type"] in SURFACE_TYPES
    rebuilt = from_spec(spec)
    assert rebuilt == case.surface
    np.testing.assert_array_equal(rebuilt.params.p, case.surface.params.p)
    np.testing.assert_array_equal(rebuilt.params.code, case.surface.params.code)


def test_spec_example_from_scenario_files() -> None:
    surface = from_spec({"type": "circle", "center": [0.15, 0.0], "radius": 0.1})
    assert surface == Circle((0.15, 0.0), 0.1)
    assert surface.value((0.3, 0.0, 0.0)) == pytest.approx(0.05)


@pytest.mark.parametrize(
    "spec, match",
    [
        ({"type": "torus"}, "'type' must be one of"),
        ({"radius": 1.0}, "'type' must be one of"),
        ({"type": "sphere", "radius": 1.0}, r"missing required key\(s\) \['center'\]"),
        ({"type": "plane", "normal": [0, 0, 1], "offset": 1.0}, r"unknown key\(s\) \['offset'\]"),
        ({"type": "sphere", "center": [0, 0, 0], "radius": -1.0}, "^radius: "),
        ([("type", "plane")], "expected a mapping"),
    ],
)
def test_from_spec_errors(spec, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        from_spec(spec)


def test_params_layout() -> None:
    plane = Plane((0, 0, 2), (0, 0, 0.5)).params
    assert plane.kind == KIND_PLANE
    np.testing.assert_array_equal(plane.p, [0, 0, 1, 0.5])
    cyl = Cylinder((1, 2, 3), (0, 0, 5), 0.25, side="inside").params
    assert cyl.kind == KIND_CYLINDER
    np.testing.assert_array_equal(cyl.p, [1, 2, 3, 0, 0, 1, 0.25, -1])
    sph = Sphere((1, 2, 3), 0.5).params
    assert sph.kind == KIND_SPHERE
    np.testing.assert_array_equal(sph.p, [1, 2, 3, 0.5, 1])
    wave = SineWave((1, 2, 3), (0, 0, 1), (4, 5, 0), 0.1, 0.2).params
    assert wave.kind == KIND_SINE_WAVE
    np.testing.assert_array_equal(wave.p, [1, 2, 3, 0, 0, 1, 4, 5, 0, 0.1, 0.2])
    expr = Expression("z").params
    assert expr.kind == KIND_EXPRESSION and expr.p.size == 0 and expr.code.size > 0
    for case in CASES:
        S = case.surface.params
        assert isinstance(S, SurfaceParams)
        assert (S.p.dtype, S.code.dtype, S.consts.dtype) == (np.float64, np.int64, np.float64)
        check_params(S)


def test_check_params_rejects_corrupt_programs() -> None:
    S = Expression("x + y").params
    bad_code = S.code.copy()
    bad_code[-1] = 99
    with pytest.raises(ValueError, match="VM code"):
        check_params(SurfaceParams(S.kind, S.p, bad_code, S.consts))
    with pytest.raises(ValueError, match="p: "):
        make_params(KIND_SPHERE, [0, 0, 0])


@pytest.mark.parametrize("case", CASES, ids=CASE_IDS)
def test_describe(case: Case) -> None:
    text = case.surface.describe()
    assert isinstance(text, str) and 0 < len(text) < 200


# ----------------------------------------------------------------------------------------
# Calling the kernel from other numba code
# ----------------------------------------------------------------------------------------


@njit(cache=True)
def _jit_eval(S: SurfaceParams, x: np.ndarray):
    return surface_eval(S, x)


@njit(cache=True)
def _jit_eval_into_and_project(S: SurfaceParams, x: np.ndarray):
    n = np.empty(3)
    hess = np.empty((3, 3))
    y, _, status = surface_project(S, x, 1e-13, 50)
    phi = surface_eval_into(S, y, n, hess)
    return phi, status


@pytest.mark.parametrize("case", CASES, ids=CASE_IDS)
def test_surface_eval_from_njit(case: Case) -> None:
    x = np.asarray(case.anchors[0], dtype=float)
    phi, n, hess = _jit_eval(case.surface.params, x)
    phi_ref, n_ref, hess_ref = case.surface.evaluate(x)
    assert phi == phi_ref
    np.testing.assert_array_equal(n, n_ref)
    np.testing.assert_array_equal(hess, hess_ref)
    phi_proj, status = _jit_eval_into_and_project(case.surface.params, x)
    assert status == PROJECT_OK and abs(phi_proj) < 1e-12


def test_all_kinds_share_one_compiled_signature() -> None:
    """One specialization serves every kind, so a single cached kernel covers them all."""
    kinds = set()
    for case in CASES:
        kinds.add(case.surface.params.kind)
        _jit_eval(case.surface.params, np.asarray(case.anchors[0], dtype=float))
    assert kinds == {kind.code for kind in KINDS}  # every registered kind has a case
    assert len(_jit_eval.signatures) == 1
    assert len(surface_eval.signatures) == 1


# ----------------------------------------------------------------------------------------
# Registry: kinds, spec union, dispatch
# ----------------------------------------------------------------------------------------


def _union_members() -> dict[str, type]:
    """Tag -> spec model of the discriminated union ``SurfaceSpec``."""
    union = get_args(SurfaceSpec)[0]
    members = {}
    for member in get_args(union):
        model, tag = get_args(member)
        members[tag.tag] = model
    return members


def test_registry_kinds_and_spec_union_agree() -> None:
    assert [kind.code for kind in KINDS] == list(range(len(KINDS)))
    assert {kind.code for kind in KINDS} >= {
        KIND_PLANE, KIND_CYLINDER, KIND_SPHERE, KIND_SINE_WAVE, KIND_EXPRESSION}
    # every kind module is registered
    package = importlib.import_module("palpate.surfaces.kinds")
    for info in pkgutil.iter_modules(package.__path__):
        if not info.name.startswith("_"):
            module = importlib.import_module(f"{package.__name__}.{info.name}")
            assert module.KIND in KINDS, f"kinds/{info.name}.py is not in registry.KINDS"
    by_kind = {spec.model_fields["type"].default: spec for kind in KINDS for spec in kind.specs}
    assert _union_members() == SPEC_MODELS == by_kind
    assert set(SURFACE_TYPES) == set(SPEC_MODELS)
    assert {name: spec.surface_class for name, spec in SPEC_MODELS.items()} == SURFACE_TYPES
    # the scenario's surface is the union, and its default is the paper's circle
    assert isinstance(Scenario().surface, SPEC_MODELS["circle"])
    assert Scenario().surface.build() == Circle((0.15, 0.0), 0.1)
    # an unregistered kind code: NaN and the zero sentinel, no crash
    n, hess = np.ones(3), np.ones((3, 3))
    S = make_params(KIND_PLANE, [0.0, 0.0, 1.0, 0.0])
    phi = surface_eval_into(SurfaceParams(len(KINDS), S.p, S.code, S.consts), np.zeros(3), n,
                            hess)
    assert math.isnan(phi) and not n.any() and not hess.any()


REGISTRY_POINT = np.array([0.23, 0.11, 0.17])


@pytest.mark.parametrize("name", list(SPEC_MODELS))
def test_every_registered_type_parses_round_trips_and_evaluates(name: str) -> None:
    model = SPEC_MODELS[name]
    kind = next(k for k in KINDS if model in k.specs)
    example = model.example
    assert example["type"] == name
    # parses: through the scenario's discriminated union and through from_spec
    spec = validate({"surface": example}).surface
    assert type(spec) is model
    surface = from_spec(example)
    assert type(surface) is model.surface_class and surface.type_name == name
    assert surface == spec.build() == from_spec(spec)
    # round-trips: the model, the scenario's JSON, the surface's own spec()
    assert model.model_validate(spec.model_dump()) == spec
    scenario = Scenario(surface=spec)
    assert Scenario.model_validate_json(scenario.model_dump_json()).surface == spec
    assert type(parse_spec(surface.spec())) is model
    assert from_spec(surface.spec()) == surface
    # the spec's keys are the constructor's keywords, with the same defaults (and the
    # contact law's keys, which every kind shares: palpate.sim.soft_contact)
    parameters = inspect.signature(model.surface_class).parameters
    fields = {k: f for k, f in model.model_fields.items()
              if k != "type" and k not in CONTACT_FIELDS}
    assert list(fields) == list(parameters)
    for key, field in fields.items():
        default = parameters[key].default
        if field.is_required():
            assert default is inspect.Parameter.empty, key
        else:
            assert field.default == default, key
    # evaluates: this kind's parameters; the dispatch gives the kind's kernel, bit for bit
    S = surface.params
    check_params(S)
    assert S.kind == kind.code and len(S.p) == kind.p_length
    n, hess = np.empty(3), np.empty((3, 3))
    n_kind, hess_kind = np.empty(3), np.empty((3, 3))
    phi = surface_eval_into(S, REGISTRY_POINT, n, hess)
    phi_kind = kind.eval_into(S, REGISTRY_POINT, n_kind, hess_kind)
    assert math.isfinite(phi) and phi == phi_kind
    assert n.tobytes() == n_kind.tobytes() and hess.tobytes() == hess_kind.tobytes()
    assert np.linalg.norm(n) == pytest.approx(1.0, abs=1e-14)
    grad_norm = surface_grad_norm(S, REGISTRY_POINT)
    if kind.grad_norm is None:
        assert grad_norm == math.sqrt(n[0] ** 2 + n[1] ** 2 + n[2] ** 2)
    else:
        assert grad_norm == kind.grad_norm(S, REGISTRY_POINT)
    y = surface.project(REGISTRY_POINT)
    assert abs(surface.value(y)) < 1e-12


@pytest.mark.parametrize(
    "spec, match",
    [
        ({"type": "sphere", "center": [0, 0, 0], "radius": -1.0},
         r"^radius: Input should be greater than 0, got -1\.0$"),
        ({"type": "circle", "center": [0, 0], "radius": 0.1, "plane": "xx"},
         r"^plane: Input should be 'xy', 'yz' or 'xz', got 'xx'$"),
        ({"type": "cylinder", "center": [0, 0, 0], "axis": [0, 0, 0], "radius": 0.1},
         r"^axis: must be a non-zero vector"),
        ({"type": "sine_wave", "origin": [0, 0, 0], "up": [0, 0, 1], "wave_vector": [1, 0, 1],
          "amplitude": 0.01}, r"^wave_vector: must be perpendicular to up"),
        ({"type": "sphere", "center": [0, 0, float("nan")], "radius": 1.0},
         r"^center\.2: Input should be a finite number"),
        ({"type": "expression", "text": "foo(x)"}, r"unknown name 'foo'.*allowed: "),
    ],
)
def test_surface_spec_mistakes_are_input_errors(spec, match: str) -> None:
    with pytest.raises(InputError, match=match):
        from_spec(spec)
    with pytest.raises(InputError, match="surface"):
        validate({"surface": spec})


@pytest.mark.parametrize(
    "surface, match",
    [
        ({"type": "sphere", "center": [0, 0, 0], "radius": -1.0},
         r"scenario: surface\.radius: Input should be greater than 0 \(surface type 'sphere'\)"),
        ({"type": "torus"}, "scenario: surface: 'type' must be one of plane, circle, cylinder, "
                            "sphere, sine_wave, expression"),
        ({"radius": 1.0}, "scenario: surface: 'type' must be one of"),
        ({"type": "plane", "offset": 1.0},
         r"scenario: surface\.offset: unknown key for surface type 'plane' \(allowed: .*normal, "
         r"point\)"),
        ({"type": "sine_wave", "origin": [0, 0, 0], "up": [0, 0, 1], "wave_vector": [1, 0, 1],
          "amplitude": 0.01}, r"scenario: surface: wave_vector: must be perpendicular to up"),
    ],
)
def test_scenario_surface_errors_name_the_key(surface, match: str) -> None:
    with pytest.raises(InputError, match=match):
        validate({"surface": surface})


def test_ellipsoid_is_the_sphere_with_equal_axes_and_has_its_analytic_normal() -> None:
    from palpate.surfaces.kinds.ellipsoid import rotation_rpy

    for x in ((0.3, 0.1, 0.2), (0.52, -0.01, 0.44), (0.1, 0.0, 0.0)):
        e = Ellipsoid((0.2, 0.0, 0.1), (0.1, 0.1, 0.1), (12.0, 34.0, 56.0))
        s = Sphere((0.2, 0.0, 0.1), 0.1)
        assert e.value(x) == pytest.approx(s.value(x), rel=1e-12, abs=1e-15)
        assert np.allclose(e.normal(x), s.normal(x), atol=1e-12)
        assert np.allclose(e.hessian(x), s.hessian(x), atol=1e-10)
    # a rotated ellipsoid: on its surface the normal is R A⁻² Rᵀ (x − c), normalized
    c = np.array([0.5, 0.0, 0.3])
    axes = np.array([0.08, 0.06, 0.04])
    e = Ellipsoid(tuple(c), tuple(axes), (0.0, 0.0, 30.0))
    R = rotation_rpy((0.0, 0.0, 30.0))
    for t, p in ((0.3, 1.1), (2.0, -0.4), (4.0, 0.9)):
        local = axes * np.array([np.cos(t) * np.cos(p), np.sin(t) * np.cos(p), np.sin(p)])
        x = c + R @ local
        assert abs(e.value(x)) < 1e-14
        g = R @ (local / axes**2)
        assert np.allclose(e.normal(x), g / np.linalg.norm(g), atol=1e-12)
    # the top of the yawed ellipsoid is where its smallest semi-axis points
    assert e.project(c + np.array([0.0, 0.0, 0.1]))[2] == pytest.approx(0.34, abs=1e-12)
    with pytest.raises(InputError, match="semi_axes"):
        Ellipsoid((0, 0, 0), (0.1, 0.0, 0.1))
