"""The pure version of any in-place kernel, for tests and the reference path.

palpate's kernels are in place, in the form of MuJoCo's ``mj_step(m, d)``: the first
argument holds frozen parameters, the others the state and buffers the kernel updates.
:func:`pure` turns such a kernel into a function of fresh copies, so that a test can
compare two steps from the same state without hand-kept twins of every kernel.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np


def copy_tree(value: Any) -> Any:
    """A deep copy of arrays and of (named) tuples of them; anything else as it is."""
    if isinstance(value, np.ndarray):
        return value.copy()
    if isinstance(value, tuple) and hasattr(value, "_fields"):
        return type(value)(*(copy_tree(v) for v in value))
    if isinstance(value, tuple):
        return tuple(copy_tree(v) for v in value)
    return value


def pure(kernel: Callable) -> Callable:
    """``kernel(params, *data)`` run on copies of ``data``.

    Returns a function ``f(params, *data) -> (result, data_after)`` that leaves its
    arguments untouched: ``data_after`` is the tuple of the copied arguments after the
    kernel updated them, ``result`` what the kernel returned.
    """

    def run(params, *data):
        copies = tuple(copy_tree(d) for d in data)
        return kernel(params, *copies), copies

    run.__name__ = f"pure_{getattr(kernel, '__name__', 'kernel')}"
    run.__doc__ = f"Pure version of ``{run.__name__[5:]}`` (see :func:`palpate.functional.pure`)."
    return run
