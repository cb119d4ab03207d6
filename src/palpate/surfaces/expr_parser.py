"""Safe parser for user surface expressions (tokenizer + recursive descent → SymPy).

``sympy.sympify`` and ``parse_expr`` call :func:`eval`, so scenario files could run
arbitrary code through them. This parser only ever builds SymPy objects from a fixed
whitelist, so nothing in the text can reach Python's evaluator.

Grammar (``^`` is a synonym of ``**``; power is right-associative and binds tighter than
unary minus, so ``-x**2 == -(x**2)`` and ``2**-1`` is allowed)::

    expr   := term (("+" | "-") term)*
    term   := unary (("*" | "/") unary)*
    unary  := ("+" | "-") unary | power
    power  := atom (("**" | "^") unary)?
    atom   := NUMBER | VARIABLE | "pi" | FUNCTION "(" expr ")" | "(" expr ")"
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from fractions import Fraction

import sympy

from palpate.errors import InputError

FUNCTIONS: dict[str, Callable[[sympy.Expr], sympy.Expr]] = {
    "sin": sympy.sin,
    "cos": sympy.cos,
    "tan": sympy.tan,
    "exp": sympy.exp,
    "log": sympy.log,
    "sqrt": sympy.sqrt,
    "abs": sympy.Abs,
}
"""Whitelisted one-argument functions (``log`` is the natural logarithm)."""

CONSTANTS: dict[str, sympy.Expr] = {"pi": sympy.pi}
"""Whitelisted named constants."""

SYMBOLS: tuple[sympy.Symbol, sympy.Symbol, sympy.Symbol] = sympy.symbols("x y z", real=True)
"""Internal SymPy symbols for the three Cartesian coordinates (real, so that ``abs``
differentiates to ``sign`` instead of complex-valued expressions)."""

MAX_LENGTH = 4096
"""Longest accepted expression text, in characters."""

MAX_DEPTH = 100
"""Deepest accepted nesting (parentheses + unary signs); keeps recursion far from
Python's limit so hostile input yields an InputError, not a RecursionError."""

MAX_POWER_BITS = 4096
"""Largest accepted ``|exponent · log2(base)|`` of a power of two constants."""

_MAX_DECIMAL_EXPONENT = 400  # beyond this, Fraction() would build huge integers for no gain

_TOKEN_RE = re.compile(
    r"""
    (?P<ws>\s+)
  | (?P<number>(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?)
  | (?P<name>[A-Za-z_][A-Za-z_0-9]*)
  | (?P<op>\*\*|[-+*/^()])
    """,
    re.VERBOSE,
)


@dataclass(frozen=True)
class Token:
    """One lexical token: its kind (``number``, ``name``, ``op``, ``end``), text and offset."""

    kind: str
    text: str
    pos: int


def allowed_summary(variables: Sequence[str]) -> str:
    """Describe the accepted vocabulary, for error messages."""
    return (
        f"allowed: numbers (e.g. 2, 0.5, 1e-3), variables {', '.join(variables)}, "
        "operators + - * / ** ^, parentheses, functions "
        f"{', '.join(FUNCTIONS)}, constant {', '.join(CONSTANTS)}"
    )


def tokenize(text: str, variables: Sequence[str]) -> list[Token]:
    """Split ``text`` into tokens, rejecting any character outside the grammar.

    Parameters
    ----------
    text : str
        Expression source.
    variables : sequence of str
        Variable names, only used in the error message.

    Returns
    -------
    list of Token
        Tokens followed by one ``end`` token.

    Raises
    ------
    InputError
        On a character that starts no valid token.
    """
    tokens: list[Token] = []
    pos = 0
    while pos < len(text):
        m = _TOKEN_RE.match(text, pos)
        if m is None:
            raise InputError(
                f"expression: invalid character {text[pos]!r} at position {pos} in {text!r}; "
                + allowed_summary(variables)
            )
        kind = m.lastgroup
        assert kind is not None  # every alternative is a named group
        if kind != "ws":
            tokens.append(Token(kind, m.group(), pos))
        pos = m.end()
    tokens.append(Token("end", "", len(text)))
    return tokens


def _number(token: Token) -> sympy.Expr:
    """Convert a numeric literal exactly (as a Rational) so derivatives stay exact."""
    exponent = token.text.lower().partition("e")[2]
    if exponent and abs(int(exponent)) > _MAX_DECIMAL_EXPONENT:
        raise InputError(
            f"expression: number {token.text!r} at position {token.pos} is out of range "
            f"(decimal exponent must be within ±{_MAX_DECIMAL_EXPONENT})"
        )
    frac = Fraction(token.text)
    return sympy.Rational(frac.numerator, frac.denominator)


def _check_constant_power(base: sympy.Expr, exponent: sympy.Expr, op: Token, text: str) -> None:
    """Reject a power of two constants whose exact value would have more than
    :data:`MAX_POWER_BITS` bits: SymPy computes ``9**9**9`` exactly and would never return."""
    if not (base.is_number and exponent.is_number):
        return
    magnitude = abs(complex(base.evalf(15)))
    if magnitude == 0.0 or not math.isfinite(magnitude):
        return
    size = abs(complex(exponent.evalf(15))) * abs(math.log2(magnitude))
    if size > MAX_POWER_BITS:
        raise InputError(
            f"expression: the constant power at position {op.pos} in {text!r} is out of range "
            f"(|exponent · log2(base)| must be <= {MAX_POWER_BITS})"
        )


class _Parser:
    """Recursive-descent parser over a token list; see the module grammar."""

    def __init__(self, text: str, variables: Sequence[str]) -> None:
        self.text = text
        self.variables = tuple(variables)
        self.names: dict[str, sympy.Expr] = dict(zip(self.variables, SYMBOLS, strict=True))
        self.names.update(CONSTANTS)
        self.tokens = tokenize(text, variables)
        self.i = 0
        self.depth = 0

    # -- token helpers -------------------------------------------------------------------
    @property
    def tok(self) -> Token:
        return self.tokens[self.i]

    def _advance(self) -> Token:
        tok = self.tokens[self.i]
        self.i += 1
        return tok

    def _accept(self, *ops: str) -> Token | None:
        if self.tok.kind == "op" and self.tok.text in ops:
            return self._advance()
        return None

    def _error(self, what: str, tok: Token) -> InputError:
        shown = repr(tok.text) if tok.kind != "end" else "end of input"
        return InputError(
            f"expression: {what} {shown} at position {tok.pos} in {self.text!r}; "
            + allowed_summary(self.variables)
        )

    def _enter(self) -> None:
        self.depth += 1
        if self.depth > MAX_DEPTH:
            raise InputError(
                f"expression: nesting deeper than {MAX_DEPTH} levels at position "
                f"{self.tok.pos} in {self.text!r}"
            )

    # -- grammar rules -------------------------------------------------------------------
    def parse(self) -> sympy.Expr:
        expr = self._expr()
        if self.tok.kind != "end":
            if self.tok.text == ")":
                raise self._error("unbalanced parenthesis: unexpected", self.tok)
            raise self._error("unexpected token", self.tok)
        return expr

    def _expr(self) -> sympy.Expr:
        self._enter()
        result = self._term()
        while (op := self._accept("+", "-")) is not None:
            rhs = self._term()
            result = result + rhs if op.text == "+" else result - rhs
        self.depth -= 1
        return result

    def _term(self) -> sympy.Expr:
        result = self._unary()
        while (op := self._accept("*", "/")) is not None:
            rhs = self._unary()
            result = result * rhs if op.text == "*" else result / rhs
        return result

    def _unary(self) -> sympy.Expr:
        if (op := self._accept("+", "-")) is not None:
            self._enter()
            operand = self._unary()
            self.depth -= 1
            return -operand if op.text == "-" else operand
        return self._power()

    def _power(self) -> sympy.Expr:
        base = self._atom()
        if (op := self._accept("**", "^")) is not None:
            exponent = self._unary()
            _check_constant_power(base, exponent, op, self.text)
            return base**exponent
        return base

    def _atom(self) -> sympy.Expr:
        tok = self.tok
        if tok.kind == "number":
            self._advance()
            return _number(tok)
        if tok.kind == "name":
            return self._name()
        if self._accept("(") is not None:
            inner = self._expr()
            if self._accept(")") is None:
                raise self._error("unbalanced parenthesis: expected ')' but found", self.tok)
            return inner
        if tok.kind == "end":
            raise self._error("incomplete expression: unexpected", tok)
        raise self._error("unexpected token", tok)

    def _name(self) -> sympy.Expr:
        tok = self._advance()
        if tok.text in FUNCTIONS:
            if self._accept("(") is None:
                raise self._error(f"function {tok.text!r} must be followed by '(', found", self.tok)
            arg = self._expr()
            if self._accept(")") is None:
                raise self._error("unbalanced parenthesis: expected ')' but found", self.tok)
            return FUNCTIONS[tok.text](arg)
        if tok.text in self.names:
            return self.names[tok.text]
        raise self._error("unknown name", tok)


def validate_variables(variables: Sequence[str]) -> tuple[str, str, str]:
    """Check the three variable names and return them as a tuple.

    Raises
    ------
    InputError
        Unless there are exactly 3 distinct identifiers that are not function or
        constant names.
    """
    try:
        names = tuple(variables)
    except TypeError:
        names = ()
    if len(names) != 3 or not all(isinstance(v, str) for v in names):
        raise InputError(
            f"variables: expected 3 names (for the x, y, z coordinates), got {variables!r}"
        )
    for v in names:
        if not re.fullmatch(r"[A-Za-z_][A-Za-z_0-9]*", v):
            raise InputError(f"variables: {v!r} is not an identifier ([A-Za-z_][A-Za-z_0-9]*)")
        if v in FUNCTIONS or v in CONSTANTS:
            raise InputError(f"variables: {v!r} is reserved (function or constant name)")
    if len(set(names)) != 3:
        raise InputError(f"variables: names must be distinct, got {names!r}")
    return names  # type: ignore[return-value]


def parse_expression(text: str, variables: Sequence[str] = ("x", "y", "z")) -> sympy.Expr:
    """Parse an implicit-surface expression into SymPy without calling ``eval``.

    Parameters
    ----------
    text : str
        Expression in the module grammar, e.g. ``"(x-0.15)**2 + y**2 - 0.01"``.
    variables : sequence of str, default ("x", "y", "z")
        Names used in ``text`` for the base-frame x, y and z coordinates.

    Returns
    -------
    sympy.Expr
        Expression in the real symbols :data:`SYMBOLS` (named x, y, z).

    Raises
    ------
    InputError
        On any token outside the grammar (message names it and lists what is allowed),
        unbalanced parentheses, over-long or over-nested input.
    """
    variables = validate_variables(variables)
    if not isinstance(text, str):
        raise InputError(f"text: expected a string, got {type(text).__name__}")
    if not text.strip():
        raise InputError("text: expression is empty")
    if len(text) > MAX_LENGTH:
        raise InputError(f"text: expression longer than {MAX_LENGTH} characters")
    return _Parser(text, variables).parse()
