"""Expression kind: a user function φ_r(x, y, z) = 0, compiled for the VM, normalized.

φ = φ_r/‖∇φ_r‖, n = ∇φ_r/‖∇φ_r‖, ``hess`` the on-surface distance Hessian
(:func:`palpate.surfaces.base.normalize`). ``SurfaceParams.p`` is empty (length 0); the
program is in ``code``/``consts`` (:mod:`palpate.surfaces.vm`). MuJoCo: no geometry (the
base class's :meth:`~palpate.surfaces.base.Surface.build_mujoco_geom` raises).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, ClassVar, Literal

import numpy as np

from palpate._jit import allocating
from palpate.surfaces.base import (
    SpecModel,
    Surface,
    SurfaceKind,
    SurfaceParams,
    normalize,
    pack_params,
)
from palpate.surfaces.vm import verify_code, vm_eval_raw, vm_grad_norm

CODE = 4
P_LENGTH = 0

DESCRIBE_TEXT_MAX = 80
"""Characters of expression text shown by :meth:`Expression.describe`."""


@allocating
def eval_into(S: SurfaceParams, x: np.ndarray, n: np.ndarray, hess: np.ndarray) -> float:
    """φ, normal and distance Hessian of the expression ``S`` at ``x``, into ``n``/``hess``.

    ``@allocating`` (the VM allocates its work array), so the compiled dispatch calls it
    out of line: the other kinds' path stays free of reference counts.
    """
    phi_r = vm_eval_raw(S.code, S.consts, x, n, hess)
    return normalize(phi_r, n, hess)


@allocating
def grad_norm(S: SurfaceParams, x: np.ndarray) -> float:
    """‖∇φ_r(x)‖ of the raw function."""
    return vm_grad_norm(S.code, S.consts, x)


def verify(S: SurfaceParams) -> None:
    """Check the VM program of a hand-built :class:`SurfaceParams` (``check_params``)."""
    verify_code(S.code, S.consts)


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
        return pack_params(CODE, [], code, consts)

    def describe(self) -> str:
        # Long user expressions are elided: describe() labels plots and log lines.
        text = " ".join(self.text.split())
        if len(text) > DESCRIBE_TEXT_MAX:
            text = text[: DESCRIBE_TEXT_MAX - 3] + "..."
        return f"expression surface {text!r} = 0"

    def spec(self) -> dict[str, Any]:
        return {"type": self.type_name, "text": self.text, "variables": list(self.variables)}


class ExpressionSpec(SpecModel):
    """``[surface] type = "expression"``: keywords of :class:`Expression`."""

    type: Literal["expression"] = "expression"
    text: str
    variables: tuple[str, str, str] = ("x", "y", "z")

    surface_class = Expression
    example: ClassVar[dict[str, Any]] = {
        "type": "expression", "text": "(x-0.15)**2 + y**2 - 0.01"}


KIND = SurfaceKind(code=CODE, name="expression", p_length=P_LENGTH, eval_into=eval_into,
                   specs=(ExpressionSpec,), grad_norm=grad_norm, verify=verify)
