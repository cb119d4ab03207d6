"""The NumPy reference path: every compiled kernel run as plain Python, in this process.

The kernels are written once; numba compiles them. This module rebuilds any kernel from
its Python source (``py_func``) with every jitted function it calls — directly or through
a module attribute such as ``chain.mass_matrix`` — swapped for its own uncompiled twin, so
the same arithmetic runs through NumPy and the interpreter. Tests compare the two paths;
benchmarks time them against each other in the same process.
"""

from __future__ import annotations

import types
from functools import cache

from numba.core.registry import CPUDispatcher


class _PureModule(types.ModuleType):
    """A view of a module whose jitted attributes are their uncompiled twins."""

    def __init__(self, module: types.ModuleType):
        super().__init__(module.__name__)
        self._module = module

    def __getattr__(self, name):
        return _convert(getattr(self._module, name))


def _convert(obj):
    if isinstance(obj, CPUDispatcher):
        return pure(obj)
    if isinstance(obj, types.ModuleType) and obj.__name__.startswith("palpate"):
        return _pure_module(obj)
    if isinstance(obj, types.FunctionType) and obj.__module__.startswith("palpate."):
        # a Python function between kernels (a plant dispatch, say) must reach the
        # uncompiled kernels too
        return _rebuilt(obj)
    if isinstance(obj, dict) and any(isinstance(v, types.ModuleType) for v in obj.values()):
        return {k: _convert(v) for k, v in obj.items()}  # a registry of modules
    return obj


@cache
def _pure_module(module: types.ModuleType) -> _PureModule:
    return _PureModule(module)


@cache
def pure(kernel: CPUDispatcher) -> types.FunctionType:
    """The uncompiled twin of a jitted kernel (its callees uncompiled too)."""
    return _rebuilt(kernel.py_func)


def _rebuilt(func: types.FunctionType) -> types.FunctionType:
    """``func`` with globals that convert its jitted callees on first lookup."""
    namespace = _LazyGlobals(func.__globals__)
    return types.FunctionType(func.__code__, namespace, func.__name__, func.__defaults__,
                              func.__closure__)


class _LazyGlobals(dict):
    """Globals that convert jitted callees on first lookup (recursion-safe)."""

    def __init__(self, original: dict):
        super().__init__(original)
        self._done: set[str] = set()

    def __missing__(self, key):
        raise KeyError(key)

    def __getitem__(self, key):
        value = super().__getitem__(key)
        if key not in self._done:
            self._done.add(key)
            value = _convert(value)
            super().__setitem__(key, value)
        return value
