"""Stack virtual machine that evaluates compiled user expressions inside numba code.

A user expression surface is compiled (see :mod:`palpate.surfaces.expr_compiler`) into one
``int64`` code array and one ``float64`` constant array. Keeping the program as *data* rather
than as a jitted closure is what lets a single cached kernel evaluate every surface: numba
cannot cache functions that take other jitted functions as arguments.

Code layout
-----------
``code[0]``
    Format tag, :data:`VM_FORMAT`.
``code[1]``
    Number of registers (common subexpressions shared by the ten outputs).
``code[2]``
    Maximum operand-stack depth over all programs.
``code[3 : 3 + N_PROGRAMS + 1]``
    Start offsets of the :data:`N_PROGRAMS` programs followed by the end offset
    (``== len(code)``); program ``i`` occupies ``code[off[i] : off[i + 1]]``.

Program 0 is the *preamble*: it computes every register (``... STORE r``) and leaves the
stack empty. Programs 1..10 each leave exactly one value: φ_r, ∂φ_r/∂x, ∂/∂y, ∂/∂z,
then the Hessian entries xx, xy, xz, yy, yz, zz.

Instructions are one opcode, followed by one immediate operand for ``CONST`` (index into
``consts``), ``POWI`` (integer exponent), ``LOAD`` and ``STORE`` (register index).
"""

from __future__ import annotations

import math

import numpy as np

from palpate._jit import allocating

VM_FORMAT = 1
"""Format tag stored in ``code[0]``; bump when the layout changes."""

N_PROGRAMS = 11
"""Preamble + φ_r + 3 gradient components + 6 Hessian components."""

HEADER_LEN = 3 + N_PROGRAMS + 1
"""Tag, register count, stack depth, ``N_PROGRAMS`` start offsets and the end offset."""

PROG_PREAMBLE = 0
PROG_VALUE = 1
PROG_GRAD = (2, 3, 4)
PROG_HESS = (5, 6, 7, 8, 9, 10)
"""Program indices; Hessian order is xx, xy, xz, yy, yz, zz."""

# Opcodes. Ordered roughly by frequency so the if-chain in `vm_run` exits early.
OP_CONST = 0
OP_X = 1
OP_Y = 2
OP_Z = 3
OP_LOAD = 4
OP_ADD = 5
OP_SUB = 6
OP_MUL = 7
OP_DIV = 8
OP_NEG = 9
OP_POWI = 10
OP_POW = 11
OP_SQRT = 12
OP_SIN = 13
OP_COS = 14
OP_TAN = 15
OP_EXP = 16
OP_LOG = 17
OP_ABS = 18
OP_SIGN = 19
OP_STORE = 20

OPCODE_NAMES: dict[int, str] = {
    OP_CONST: "CONST",
    OP_X: "X",
    OP_Y: "Y",
    OP_Z: "Z",
    OP_LOAD: "LOAD",
    OP_ADD: "ADD",
    OP_SUB: "SUB",
    OP_MUL: "MUL",
    OP_DIV: "DIV",
    OP_NEG: "NEG",
    OP_POWI: "POWI",
    OP_POW: "POW",
    OP_SQRT: "SQRT",
    OP_SIN: "SIN",
    OP_COS: "COS",
    OP_TAN: "TAN",
    OP_EXP: "EXP",
    OP_LOG: "LOG",
    OP_ABS: "ABS",
    OP_SIGN: "SIGN",
    OP_STORE: "STORE",
}

OPS_WITH_OPERAND = frozenset({OP_CONST, OP_POWI, OP_LOAD, OP_STORE})
BINARY_OPS = frozenset({OP_ADD, OP_SUB, OP_MUL, OP_DIV, OP_POW})
UNARY_OPS = frozenset(
    {OP_NEG, OP_POWI, OP_SQRT, OP_SIN, OP_COS, OP_TAN, OP_EXP, OP_LOG, OP_ABS, OP_SIGN}
)
PUSH_OPS = frozenset({OP_CONST, OP_X, OP_Y, OP_Z, OP_LOAD})


@allocating
def _apply_unary(op: int, a: float, operand: int) -> float:
    """Apply a unary opcode; IEEE semantics (nan/inf) outside a function's domain."""
    if op == OP_NEG:
        return -a
    if op == OP_POWI:
        return a**operand
    if op == OP_SQRT:
        return math.sqrt(a) if a >= 0.0 else math.nan
    if op == OP_SIN:
        return math.sin(a)
    if op == OP_COS:
        return math.cos(a)
    if op == OP_TAN:
        return math.tan(a)
    if op == OP_EXP:
        return math.exp(a)
    if op == OP_LOG:
        return math.log(a) if a > 0.0 else (-math.inf if a == 0.0 else math.nan)
    if op == OP_ABS:
        return abs(a)
    if op == OP_SIGN:
        # sympy's sign(0) is 0; the derivative of abs at its kink is taken as 0.
        return 1.0 if a > 0.0 else (-1.0 if a < 0.0 else 0.0)
    raise ValueError("palpate VM: unknown unary opcode")


@allocating
def _apply_binary(op: int, a: float, b: float) -> float:
    """Apply a binary opcode ``a op b``."""
    if op == OP_ADD:
        return a + b
    if op == OP_SUB:
        return a - b
    if op == OP_MUL:
        return a * b
    if op == OP_DIV:
        return a / b
    if op == OP_POW:
        return a**b
    raise ValueError("palpate VM: unknown binary opcode")


@allocating
def vm_run(
    code: np.ndarray,
    consts: np.ndarray,
    prog: int,
    x: np.ndarray,
    scratch: np.ndarray,
) -> float:
    """Run program ``prog`` of a compiled expression at point ``x``.

    Parameters
    ----------
    code, consts : numpy.ndarray
        Compiled program (layout in the module docstring) and its constant pool.
    prog : int
        Program index, ``0 <= prog < N_PROGRAMS``.
    x : numpy.ndarray
        Point, float64 of shape (3,).
    scratch : numpy.ndarray
        Work array of at least ``code[1] + code[2]`` floats: registers first, then the
        operand stack. Registers must already hold the preamble's results for ``prog > 0``.

    Returns
    -------
    float
        Top of the stack when the program ends (0.0 for the preamble, which leaves none).
    """
    n_regs = code[1]
    sp = n_regs  # the stack lives right after the registers in `scratch`
    pc = code[3 + prog]
    stop = code[3 + prog + 1]
    while pc < stop:
        op = code[pc]
        pc += 1
        if op == OP_CONST:
            scratch[sp] = consts[code[pc]]
            pc += 1
            sp += 1
        elif op == OP_X:
            scratch[sp] = x[0]
            sp += 1
        elif op == OP_Y:
            scratch[sp] = x[1]
            sp += 1
        elif op == OP_Z:
            scratch[sp] = x[2]
            sp += 1
        elif op == OP_LOAD:
            scratch[sp] = scratch[code[pc]]
            pc += 1
            sp += 1
        elif op == OP_STORE:
            sp -= 1
            scratch[code[pc]] = scratch[sp]
            pc += 1
        elif OP_ADD <= op <= OP_DIV or op == OP_POW:
            sp -= 1
            scratch[sp - 1] = _apply_binary(op, scratch[sp - 1], scratch[sp])
        else:
            operand = 0
            if op == OP_POWI:
                operand = code[pc]
                pc += 1
            scratch[sp - 1] = _apply_unary(op, scratch[sp - 1], operand)
    if sp > n_regs:
        return scratch[sp - 1]
    return 0.0


@allocating
def vm_alloc_scratch(code: np.ndarray) -> np.ndarray:
    """Allocate the register + stack work array a compiled expression needs."""
    return np.empty(code[1] + code[2], dtype=np.float64)


@allocating
def vm_eval_raw(
    code: np.ndarray, consts: np.ndarray, x: np.ndarray, grad: np.ndarray, hess: np.ndarray
) -> float:
    """Evaluate the raw function, its gradient and Hessian (all 10 programs).

    Parameters
    ----------
    code, consts : numpy.ndarray
        Compiled expression.
    x : numpy.ndarray
        Point, shape (3,).
    grad : numpy.ndarray
        Output, shape (3,): ∇φ_r.
    hess : numpy.ndarray
        Output, shape (3, 3): symmetric Hessian of φ_r.

    Returns
    -------
    float
        φ_r(x).
    """
    scratch = vm_alloc_scratch(code)
    vm_run(code, consts, PROG_PREAMBLE, x, scratch)
    phi_r = vm_run(code, consts, PROG_VALUE, x, scratch)
    for i in range(3):
        grad[i] = vm_run(code, consts, PROG_GRAD[0] + i, x, scratch)
    prog = PROG_HESS[0]
    for i in range(3):
        for j in range(i, 3):
            h = vm_run(code, consts, prog, x, scratch)
            hess[i, j] = h
            hess[j, i] = h
            prog += 1
    return phi_r


@allocating
def vm_grad_norm(code: np.ndarray, consts: np.ndarray, x: np.ndarray) -> float:
    """Return ‖∇φ_r(x)‖ without evaluating the Hessian programs."""
    scratch = vm_alloc_scratch(code)
    vm_run(code, consts, PROG_PREAMBLE, x, scratch)
    s = 0.0
    for i in range(3):
        g = vm_run(code, consts, PROG_GRAD[0] + i, x, scratch)
        s += g * g
    return math.sqrt(s)


# ----------------------------------------------------------------------------------------
# Static checks and listing (plain Python, run once per program, never in the hot path)
# ----------------------------------------------------------------------------------------


def _iter_instructions(code: np.ndarray, start: int, stop: int):
    """Yield ``(pc, op, operand)`` for the instructions in ``code[start:stop]``."""
    pc = start
    while pc < stop:
        op = int(code[pc])
        if op not in OPCODE_NAMES:
            raise ValueError(f"VM code: unknown opcode {op} at {pc}")
        if op in OPS_WITH_OPERAND:
            if pc + 1 >= stop:
                raise ValueError(f"VM code: missing operand for {OPCODE_NAMES[op]} at {pc}")
            yield pc, op, int(code[pc + 1])
            pc += 2
        else:
            yield pc, op, 0
            pc += 1


def _stack_effect(op: int) -> tuple[int, int]:
    """Return ``(pops, pushes)`` of one opcode."""
    if op in PUSH_OPS:
        return 0, 1
    if op in UNARY_OPS:
        return 1, 1
    if op in BINARY_OPS:
        return 2, 1
    return 1, 0  # OP_STORE


def verify_code(code: np.ndarray, consts: np.ndarray) -> int:
    """Statically check a compiled expression and return its maximum stack depth.

    The numba VM does no bounds checks (for speed), so hand-built programs must pass this
    before being handed to the kernel.

    Parameters
    ----------
    code : numpy.ndarray
        int64 program, layout in :mod:`palpate.surfaces.vm`.
    consts : numpy.ndarray
        float64 constant pool.

    Returns
    -------
    int
        Maximum operand-stack depth over all programs.

    Raises
    ------
    ValueError
        On any layout, operand-range or stack-balance error.
    """
    if code.ndim != 1 or len(code) < HEADER_LEN or int(code[0]) != VM_FORMAT:
        raise ValueError(f"VM code: missing header or format tag != {VM_FORMAT}")
    n_regs = int(code[1])
    offsets = [int(v) for v in code[3:HEADER_LEN]]
    if offsets[0] != HEADER_LEN or offsets[-1] != len(code) or offsets != sorted(offsets):
        raise ValueError("VM code: program offsets must be increasing from header to end")
    max_depth = 0
    stored: set[int] = set()
    for prog in range(N_PROGRAMS):
        depth = 0
        for pc, op, operand in _iter_instructions(code, offsets[prog], offsets[prog + 1]):
            if op == OP_CONST and not 0 <= operand < len(consts):
                raise ValueError(f"VM code: constant index {operand} out of range at {pc}")
            if op in (OP_LOAD, OP_STORE) and not 0 <= operand < n_regs:
                raise ValueError(f"VM code: register {operand} out of range at {pc}")
            if op == OP_LOAD and prog == PROG_PREAMBLE and operand not in stored:
                raise ValueError(f"VM code: register {operand} read before written at {pc}")
            if op == OP_STORE:
                stored.add(operand)
            pops, pushes = _stack_effect(op)
            if depth < pops:
                raise ValueError(f"VM code: stack underflow at {pc}")
            depth += pushes - pops
            max_depth = max(max_depth, depth)
        expected = 0 if prog == PROG_PREAMBLE else 1
        if depth != expected:
            raise ValueError(f"VM code: program {prog} leaves {depth} values, not {expected}")
    if stored != set(range(n_regs)):
        raise ValueError("VM code: preamble does not write every register")
    return max_depth


def disassemble(code: np.ndarray, consts: np.ndarray) -> str:
    """Human-readable listing of a compiled expression, for debugging."""
    offsets = [int(v) for v in code[3:HEADER_LEN]]
    lines = [f"format={int(code[0])} registers={int(code[1])} max_stack={int(code[2])}"]
    for prog in range(N_PROGRAMS):
        lines.append(f"program {prog}:")
        for pc, op, operand in _iter_instructions(code, offsets[prog], offsets[prog + 1]):
            name = OPCODE_NAMES[op]
            if op == OP_CONST:
                lines.append(f"  {pc:5d} {name} {float(consts[operand])!r}")
            elif op in OPS_WITH_OPERAND:
                lines.append(f"  {pc:5d} {name} {operand}")
            else:
                lines.append(f"  {pc:5d} {name}")
    return "\n".join(lines)
