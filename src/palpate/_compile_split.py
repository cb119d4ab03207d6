"""A cold closed loop compiled on two cores: the plant in a forked child, the controller here.

numba compiles one function at a time in a process (a global lock), so a new user's first
run compiles the plant's sample step, the controller's step and the loop that links them
one after the other on one core. The plant and the controller do not call each other: on
a cold cache :func:`compile_beside` forks a child that compiles the plant's kernels into
the on-disk cache while this process compiles the controller's; the loop's own compilation
then loads the plant from the cache instead of compiling it. Measured figures are in
``docs/design.md`` ("Compiling on two cores").

Nothing here changes what is compiled or how: the child runs the same ``compile`` of the
same dispatchers, its result reaches this process only through the cache, and when
anything fails (no ``fork``, one core, an uncached kernel, a child that crashes) the loop
compiles whatever is missing itself, as it would without this module.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Sequence

from numba import typeof
from numba.core.dispatcher import Dispatcher

from palpate._jit_cache import PalpateFunctionCache

Job = tuple[Dispatcher, Sequence[object]]  # a kernel and arguments of the types to compile


def signature_of(args: Sequence[object]) -> tuple:
    """The numba argument types of ``args``."""
    return tuple(typeof(a) for a in args)


def is_compiled_or_cached(kernel: Dispatcher, args: Sequence[object]) -> bool:
    """True when ``kernel`` has a compiled version for ``args`` in this process or in its
    on-disk cache (read from the cache's index, without loading the code)."""
    sig = signature_of(args)
    if sig in kernel.overloads:
        return True
    cache = getattr(kernel, "_cache", None)
    if not isinstance(cache, PalpateFunctionCache):
        return False
    try:  # numba's private cache index (0.68); without it, assume cold
        key = cache._index_key(sig, kernel.targetctx.codegen())
        return key in cache._cache_file._load_index()
    except AttributeError:
        return False


def _can_fork() -> bool:
    return sys.platform.startswith("linux") and (os.cpu_count() or 1) >= 2


def compile_beside(child: Sequence[Job], here: Sequence[Job]) -> bool:
    """Compile the ``child`` jobs in a forked process and the ``here`` jobs in this one, at
    the same time; return once both are done.

    The child's results reach this process through the on-disk cache (a later
    ``compile`` of the same signature loads them). Returns False, compiling nothing, where
    forking is not available or only one core is.
    """
    if not _can_fork() or not all(isinstance(k, Dispatcher) for k, _ in (*child, *here)):
        return False
    sys.stdout.flush()
    sys.stderr.flush()
    pid = os.fork()
    if pid == 0:  # the child: compile, write the cache, leave without any cleanup
        code = 0
        try:
            for kernel, args in child:
                kernel.compile(signature_of(args))
        except BaseException:  # the parent compiles whatever is missing
            code = 1
        finally:
            os._exit(code)
    try:
        for kernel, args in here:
            kernel.compile(signature_of(args))
    finally:
        os.waitpid(pid, 0)
    return True
