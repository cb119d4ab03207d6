"""How palpate compiles its kernels: three decorators, one rule (see ``docs/design.md``).

* :data:`inplace` — the hot path. The kernel writes into caller-owned buffers and returns
  scalars (or nothing); it allocates nothing and returns no array. It is compiled without
  numba's reference counting (``_nrt=False``), so a call passes its arrays as borrowed
  pointers at no cost, and an allocation inside it is a typing error: the rule is checked
  by the compiler, not by review.
* :data:`fused` — an ``inplace`` kernel typed inside its caller (numba's IR-level inlining),
  for the few pieces of the hot path whose call was measured to cost more than their
  arithmetic (the tool Jacobian inside one position evaluation, the plant's evaluations and
  accelerations inside a sample, the controller's small blocks inside its step; the chain's
  frames, bodies, inertia matrix and Newton-Euler are :func:`linked` since they are chosen
  by the chain's structure). Each has as few fused call sites as the code
  allows: every site types the kernel again, which is what made the closed loop take
  minutes to compile when everything was inlined everywhere.
* :data:`allocating` — everything else (wrappers that return fresh arrays, build-time
  helpers). Compiled with reference counting, explicitly, so that it never inherits the
  ``inplace`` setting from the first caller that happens to compile it.

Every other kernel is typed and compiled once, and LLVM inlines the small ones after
linking. All decorators cache on disk, in palpate's own cache folder and against the
kernel's whole import closure (:mod:`palpate._jit_cache`), instead of numba's
``cache=True``, which would check the kernel's own file only.
"""

from __future__ import annotations

from numba import njit

from palpate._jit_cache import cached, inline_after_linking

inplace = cached(njit(error_model="numpy", _nrt=False, no_cfunc_wrapper=True))
fused = cached(njit(error_model="numpy", _nrt=False, inline="always", no_cfunc_wrapper=True))
allocating = cached(njit(error_model="numpy", _nrt=True, no_cfunc_wrapper=True))


def linked(func):
    """An :data:`inplace` kernel that LLVM inlines into its callers after linking
    (:func:`palpate._jit_cache.inline_after_linking`): typed once, like ``inplace``, and
    called at no argument cost, like ``fused``."""
    return inline_after_linking(inplace(func))

OVERLOAD_OPTIONS = {"no_cpython_wrapper": True, "no_cfunc_wrapper": True}
"""``jit_options`` of palpate's ``@overload`` implementations: numba compiles each one as a
function of its own to type it, even when it is inlined, and they are never called from
Python: without the CPython wrapper (which boxes and unboxes every field of the step's
parameter, work and state tuples) each costs less to compile."""
