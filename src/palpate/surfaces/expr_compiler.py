"""Compile a SymPy surface expression into the stack-VM program of :mod:`palpate.surfaces.vm`.

The expression, its gradient and its Hessian are differentiated symbolically, the ten
results share common subexpressions (``sympy.cse``) through VM registers, and each is then
emitted as a postfix program. The layout is documented in :mod:`palpate.surfaces.vm`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import sympy

from palpate.errors import InputError
from palpate.surfaces.expr_parser import SYMBOLS
from palpate.surfaces.vm import (
    HEADER_LEN,
    OP_ABS,
    OP_ADD,
    OP_CONST,
    OP_COS,
    OP_DIV,
    OP_EXP,
    OP_LOAD,
    OP_LOG,
    OP_MUL,
    OP_NEG,
    OP_POW,
    OP_POWI,
    OP_SIGN,
    OP_SIN,
    OP_SQRT,
    OP_STORE,
    OP_SUB,
    OP_TAN,
    OP_X,
    OP_Y,
    OP_Z,
    VM_FORMAT,
    verify_code,
)

_FUNCTION_OPS: dict[type, int] = {
    sympy.sin: OP_SIN,
    sympy.cos: OP_COS,
    sympy.tan: OP_TAN,
    sympy.exp: OP_EXP,
    sympy.log: OP_LOG,
    sympy.Abs: OP_ABS,
    sympy.sign: OP_SIGN,
}

_VARIABLE_OPS: dict[sympy.Symbol, int] = dict(zip(SYMBOLS, (OP_X, OP_Y, OP_Z), strict=True))

_HALF = sympy.Rational(1, 2)

MAX_POWI = 2**31 - 1
"""Largest integer exponent compiled to ``POWI`` (the operand is an int64 slot of the
program); larger ones, e.g. ``x**1e30``, compile to ``POW`` with a float exponent."""


def derivative_exprs(expr: sympy.Expr) -> list[sympy.Expr]:
    """Return ``[φ, φx, φy, φz, φxx, φxy, φxz, φyy, φyz, φzz]`` for ``expr``.

    ``abs`` differentiates to ``sign`` and then to a Dirac delta; the delta is replaced by 0,
    i.e. Hessians are exact away from the kinks of ``abs`` (measure-zero sets).
    """
    grad = [sympy.diff(expr, s) for s in SYMBOLS]
    hess = [sympy.diff(grad[i], SYMBOLS[j]) for i in range(3) for j in range(i, 3)]
    outputs = [expr, *grad, *hess]
    return [e.replace(sympy.DiracDelta, lambda *_: sympy.S.Zero) for e in outputs]


def _real_constant(expr: sympy.Expr) -> float:
    """Evaluate a symbol-free subexpression to a finite real float or raise InputError."""
    value = complex(expr.evalf(17))
    if not (math.isfinite(value.real) and math.isfinite(value.imag)) or abs(value.imag) > 0.0:
        shown = str(expr)
        if len(shown) > 60:
            shown = shown[:57] + "..."
        raise InputError(f"expression: constant subexpression {shown} is not a finite real number")
    return value.real


class _Emitter:
    """Turn SymPy trees into postfix instructions sharing one constant pool."""

    def __init__(self, registers: dict[sympy.Symbol, int]) -> None:
        self.registers = registers
        self.consts: list[float] = []
        self._const_index: dict[float, int] = {}

    def const(self, value: float, out: list[int]) -> None:
        idx = self._const_index.get(value)
        if idx is None:
            idx = len(self.consts)
            self.consts.append(value)
            self._const_index[value] = idx
        out += [OP_CONST, idx]

    def emit(self, expr: sympy.Expr, out: list[int]) -> None:
        """Append the instructions that push ``expr`` onto the stack."""
        if expr.is_number:
            self.const(_real_constant(expr), out)
        elif expr.is_Symbol:
            self._symbol(expr, out)
        elif expr.is_Add:
            self._add(expr, out)
        elif expr.is_Mul:
            self._mul(expr, out)
        elif expr.is_Pow:
            self._pow(expr.base, expr.exp, out)
        elif expr.func in _FUNCTION_OPS and len(expr.args) == 1:
            self.emit(expr.args[0], out)
            out.append(_FUNCTION_OPS[expr.func])
        else:
            raise InputError(
                f"expression: cannot compile {type(expr).__name__} node {expr} to the surface VM"
            )

    def _symbol(self, sym: sympy.Symbol, out: list[int]) -> None:
        if sym in _VARIABLE_OPS:
            out.append(_VARIABLE_OPS[sym])
        elif sym in self.registers:
            out += [OP_LOAD, self.registers[sym]]
        else:
            raise ValueError(f"expression: unknown symbol {sym}")

    def _add(self, expr: sympy.Expr, out: list[int]) -> None:
        # Emit negative terms with SUB (not ADD of a negated product) to save an op;
        # numeric terms keep their sign inside the constant instead.
        for k, term in enumerate(expr.args):
            coeff, _ = term.as_coeff_Mul()
            negative = bool(coeff.is_negative) and not term.is_number
            self.emit(-term if negative else term, out)
            if k == 0:
                if negative:
                    out.append(OP_NEG)
            else:
                out.append(OP_SUB if negative else OP_ADD)

    def _mul(self, expr: sympy.Expr, out: list[int]) -> None:
        coeff, rest = expr.as_coeff_Mul()
        if coeff.is_negative:
            self.emit(-coeff * rest, out)
            out.append(OP_NEG)
            return
        # Split into numerator / denominator so x/3 divides by 3 exactly rather than
        # multiplying by a rounded 1/3, and x/y is one DIV instead of POW(y, -1).
        num: list[sympy.Expr] = []
        den: list[sympy.Expr] = []
        if coeff.is_Rational:
            if coeff.p != 1:
                num.append(sympy.Integer(coeff.p))
            if coeff.q != 1:
                den.append(sympy.Integer(coeff.q))
        elif coeff != 1:
            num.append(coeff)
        for factor in sympy.Mul.make_args(rest):
            if factor.is_Pow and factor.exp.is_number and factor.exp.is_extended_negative:
                den.append(factor.base ** (-factor.exp))
            else:
                num.append(factor)
        self._product(num, out)
        if den:
            self._product(den, out)
            out.append(OP_DIV)

    def _product(self, factors: Sequence[sympy.Expr], out: list[int]) -> None:
        if not factors:
            self.const(1.0, out)
            return
        self.emit(factors[0], out)
        for f in factors[1:]:
            self.emit(f, out)
            out.append(OP_MUL)

    def _pow(self, base: sympy.Expr, exp: sympy.Expr, out: list[int]) -> None:
        if exp.is_Integer and abs(int(exp)) <= MAX_POWI:
            n = int(exp)
            if n < 0:
                self.const(1.0, out)
            self.emit(base, out)
            if abs(n) != 1:
                # Integer powers by repeated multiplication: exact for negative bases.
                out += [OP_POWI, abs(n)]
            if n < 0:
                out.append(OP_DIV)
        elif exp == _HALF or exp == -_HALF:
            if exp < 0:
                self.const(1.0, out)
            self.emit(base, out)
            out.append(OP_SQRT)
            if exp < 0:
                out.append(OP_DIV)
        else:
            self.emit(base, out)
            self.emit(exp, out)
            out.append(OP_POW)


def compile_expression(expr: sympy.Expr) -> tuple[np.ndarray, np.ndarray]:
    """Compile ``expr`` (in :data:`~palpate.surfaces.expr_parser.SYMBOLS`) for the VM.

    Parameters
    ----------
    expr : sympy.Expr
        Raw implicit function φ_r(x, y, z).

    Returns
    -------
    code : numpy.ndarray
        int64 program: header, preamble, φ_r, gradient and Hessian programs.
    consts : numpy.ndarray
        float64 constant pool.

    Raises
    ------
    InputError
        If a subexpression is not real-valued or cannot be compiled.
    """
    outputs = derivative_exprs(expr)
    replacements, reduced = sympy.cse(
        outputs, symbols=sympy.numbered_symbols("_r", real=True), order="none"
    )
    registers = {sym: i for i, (sym, _) in enumerate(replacements)}
    emitter = _Emitter(registers)
    programs: list[list[int]] = [[]]
    for sym, sub in replacements:
        emitter.emit(sub, programs[0])
        programs[0] += [OP_STORE, registers[sym]]
    for out_expr in reduced:
        prog: list[int] = []
        emitter.emit(out_expr, prog)
        programs.append(prog)
    offsets = [HEADER_LEN]
    for prog in programs:
        offsets.append(offsets[-1] + len(prog))
    body = [v for prog in programs for v in prog]
    code = np.array([VM_FORMAT, len(registers), 0, *offsets, *body], dtype=np.int64)
    consts = np.array(emitter.consts, dtype=np.float64)
    code[2] = verify_code(code, consts)
    return code, consts
