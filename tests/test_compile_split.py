"""The two compile-time mechanisms of session 7: kernels that LLVM inlines after linking
(``palpate._jit.linked``), and a cold loop compiled on two cores
(``palpate._compile_split``)."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numba
import numpy as np
import pytest

from palpate import _compile_split, small
from palpate._jit_cache import inline_after_linking


def test_a_linked_kernel_is_inlined_into_its_caller() -> None:
    """Without the attribute the callee stays a call (it is too big for LLVM's threshold
    with its 24 array arguments); with it, the caller's optimized module calls nothing."""

    def make_callee():
        def callee(a, b, c, d, e, f, g, h, i, j, k, m, n, o, p, q, r, s, t, u, v, w, x, z):
            acc = 0.0
            for arr in (a, b, c, d, e, f, g, h, i, j, k, m, n, o, p, q, r, s, t, u, v, w, x, z):
                for idx in range(arr.shape[0]):
                    acc += np.sin(arr[idx]) * np.cos(acc + idx)
            return acc

        return callee

    def make_caller(callee):
        @numba.njit
        def caller(*args):
            return callee(*args) + 1.0

        return caller

    arrays = [np.linspace(0.0, 1.0, 5) + i for i in range(24)]
    calls = {}
    for name, wrap in (("plain", lambda d: d), ("linked", inline_after_linking)):
        callee = wrap(numba.njit(make_callee()))
        caller = make_caller(callee)
        caller(*arrays)
        symbol = next(iter(callee.overloads.values())).fndesc.llvm_func_name
        ir = next(iter(caller.inspect_llvm().values()))
        calls[name] = ir.count(f"call i32 @{symbol}(") + ir.count(f"call i32 @\"{symbol}\"(")
    assert calls["plain"] >= 1
    assert calls["linked"] == 0


def test_the_linked_attribute_is_in_the_module_callers_link() -> None:
    """The attribute sits on the function in the module a caller links (and the disk cache
    stores), for a kernel compiled here or loaded from the cache alike."""
    L, x = np.eye(3), np.ones(3)
    small.ldl_solve_inplace(L, x, 3)  # a linked kernel
    for cres in small.ldl_solve_inplace.overloads.values():
        module = cres.library._get_module_for_linking()
        fn = module.get_function(cres.fndesc.llvm_func_name)
        assert any(b"alwaysinline" in bytes(a) for a in fn.attributes)


CHILD_COMPILES = """
import json, numpy as np
from palpate import _compile_split, small
args = (np.arange(4, dtype=np.int16), np.arange(4, dtype=np.int16) + 1, 4)
before = _compile_split.is_compiled_or_cached(small.dot, args)
forked = _compile_split.compile_beside([(small.dot, args)], [])
after = _compile_split.is_compiled_or_cached(small.dot, args)
value = int(small.dot(*args))
s = small.dot.stats
print(json.dumps({"before": before, "forked": forked, "after": after, "value": value,
                  "hits": sum(s.cache_hits.values()), "misses": sum(s.cache_misses.values())}))
"""


@pytest.mark.skipif(not _compile_split._can_fork(), reason="needs fork and two cores")
def test_a_kernel_compiled_beside_is_loaded_from_the_cache(tmp_path) -> None:
    """In a fresh interpreter on an empty cache, a signature compiled by the forked child
    reaches the parent through the disk cache: not cached before, cached after, and the
    parent's call is a cache hit, never a compile."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("NUMBA_")}
    env["NUMBA_CACHE_DIR"] = str(tmp_path / "cache")
    done = subprocess.run([sys.executable, "-c", CHILD_COMPILES], env=env, check=True,
                          capture_output=True, text=True)
    found = json.loads(done.stdout.strip().splitlines()[-1])
    assert found == {"before": False, "forked": True, "after": True, "value": 20,
                     "hits": 1, "misses": 0}
