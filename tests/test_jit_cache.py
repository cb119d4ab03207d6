"""palpate caches its own kernels in its own folder, against their whole import closure.

The subprocess tests run a fresh interpreter each, with a clean numba environment, because
what is checked is what numba does at import and at the first call.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import numba
import numpy as np
import pytest

import palpate
from palpate import _jit_cache
from palpate.control import estimators

PACKAGE = Path(palpate.__file__).resolve().parent
NUMBA_ENV = ("NUMBA_CACHE_DIR", "NUMBA_CACHE_LOCATOR_CLASSES", "NUMBA_DISABLE_JIT",
             "NUMBA_DEBUG_CACHE")

# one palpate kernel whose module imports other palpate modules (estimators imports small
# and robots.chain); it compiles, with its callees, in a second or two
RUN_KERNEL = """
import json, numpy as np, palpate
from palpate.control import estimators as e
out = np.empty(3)
e.normal_step_into(np.array([0.0, 0.0, 1.0]), np.array([0.1, 0.0, 0.0]), 0.01, out, 3)
s = e.normal_step_into.stats
print(json.dumps({"package": palpate.__file__, "path": s.cache_path, "out": out.tolist(),
                  "hits": sum(s.cache_hits.values()), "misses": sum(s.cache_misses.values())}))
"""


def _python(code: str, pythonpath: Path = PACKAGE.parent, **env: str) -> dict:
    """Run ``code`` in a fresh interpreter (palpate from ``pythonpath``, numba's settings
    unset unless given); return the JSON of its last output line."""
    full = {k: v for k, v in os.environ.items() if k not in NUMBA_ENV}
    full["PYTHONPATH"] = str(pythonpath)
    full.update(env)
    proc = subprocess.run([sys.executable, "-c", textwrap.dedent(code)], env=full,
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout.strip().splitlines()[-1])


def _copy_package(tmp_path: Path) -> Path:
    """A private copy of the package (``<tmp>/src/palpate``)."""
    copy = tmp_path / "src" / "palpate"
    shutil.copytree(PACKAGE, copy, ignore=shutil.ignore_patterns("__pycache__"))
    return copy


def _append(path: Path, text: str) -> None:
    path.write_text(path.read_text() + text)


# -- (a) other libraries' numba settings are left alone -------------------------------------


def test_import_palpate_leaves_numba_settings_and_other_caches_alone(tmp_path):
    lib = tmp_path / "otherlib"
    lib.mkdir()
    (lib / "otherlib.py").write_text(
        "from numba import njit\n\n\n@njit(cache=True)\ndef f(x):\n    return x + 1\n")
    probe = """
        import json, os, sys
        if WITH_PALPATE:
            import palpate
            numba_after_palpate = "numba" in sys.modules
            from palpate.control import estimators  # palpate kernels are defined
        else:
            numba_after_palpate = None
        import numba
        sys.path.insert(0, LIB)
        import otherlib
        otherlib.f(1)
        print(json.dumps({"numba_after_palpate": numba_after_palpate,
                          "env": os.environ.get("NUMBA_CACHE_DIR"),
                          "config": numba.config.CACHE_DIR,
                          "other": otherlib.f.stats.cache_path}))
    """.replace("LIB", repr(str(lib)))
    xdg = tmp_path / "xdg"
    without = _python(probe.replace("WITH_PALPATE", "False"), XDG_CACHE_HOME=str(xdg))
    with_ = _python(probe.replace("WITH_PALPATE", "True"), XDG_CACHE_HOME=str(xdg))
    assert with_["numba_after_palpate"] is False  # import palpate does not import numba
    assert with_["env"] is None
    assert with_["config"] == without["config"] == ""  # numba's default
    # the other library's function is cached exactly where numba puts it without palpate
    assert with_["other"] == without["other"] == str(lib / "__pycache__")
    assert list((lib / "__pycache__").glob("otherlib.f-*.nbi"))


def test_the_locator_declines_functions_outside_the_package():
    def not_palpate(x):
        return x

    assert _jit_cache.PalpateLocator.from_function(not_palpate, __file__) is None
    kernel = estimators.normal_step_into
    locator = _jit_cache.PalpateLocator.from_function(kernel.py_func,
                                                      kernel.py_func.__code__.co_filename)
    assert isinstance(locator, _jit_cache.PalpateLocator)
    assert Path(locator.get_cache_path()).parent == _jit_cache.cache_root()
    assert kernel.stats.cache_path == locator.get_cache_path()
    assert numba.config.CACHE_DIR == os.environ.get("NUMBA_CACHE_DIR", "")


# -- (b) the stamp covers the import closure ------------------------------------------------


def test_import_closure_from_the_import_statements():
    deps = {Path(p).relative_to(PACKAGE).as_posix()
            for p in _jit_cache.dependencies(PACKAGE / "control" / "estimators.py")}
    # its own file, what it imports, what they import, and the packages Python runs first
    assert {"control/estimators.py", "small.py", "robots/chain.py", "_jit.py",
            "_jit_cache.py", "__init__.py", "control/__init__.py",
            "robots/__init__.py"} <= deps
    assert not deps & {"report.py", "loop.py", "control/controller.py", "robots/urdf.py"}


def test_imported_modules_resolves_relative_and_skips_function_bodies():
    source = textwrap.dedent("""
        from typing import TYPE_CHECKING
        import numpy as np
        from . import observer
        from ..small import dot
        from palpate.robots import chain, ChainParams
        try:
            import palpate.sim.rigid as rigid
        except ImportError:
            from palpate.sim import contact
        if TYPE_CHECKING:
            from palpate.report import write_netcdf_atomic
        else:
            import palpate.errors

        def lazy():
            from palpate import loop

        class K:
            from palpate import metrics
    """)
    found = _jit_cache.imported_modules(source, "palpate.control.estimators", False)
    assert found == {"palpate", "palpate.control", "palpate.control.observer",
                     "palpate.small", "palpate.robots", "palpate.robots.chain",
                     "palpate.sim", "palpate.sim.rigid", "palpate.sim.contact",
                     "palpate.errors", "palpate.metrics"}


def test_declared_dependencies_join_the_closure():
    """A module's ``_CACHE_DEPENDS`` counts as imported: the stage hooks look their kernels
    up in the registry when numba types them, so a cached controller step is stale when a
    stage's module changes (it was not: an edit of control/friction.py kept the old code)."""
    source = ('def lazy():\n    from palpate import loop\n'
              '_CACHE_DEPENDS = ("palpate.control.registry",)\n')
    found = _jit_cache.imported_modules(source, "palpate.control.stages", False)
    assert found == {"palpate", "palpate.control", "palpate.control.registry"}
    deps = {Path(p).relative_to(PACKAGE).as_posix()
            for p in _jit_cache.dependencies(PACKAGE / "control" / "controller.py")}
    assert {"control/friction.py", "control/rest_hold.py", "control/stiffness.py",
            "control/registry.py"} <= deps


def test_stamp_is_keyed_by_the_contents_of_the_closure(tmp_path, monkeypatch):
    copy = _copy_package(tmp_path)
    monkeypatch.setattr(_jit_cache, "PACKAGE_DIR", os.path.realpath(copy))
    kernel_file = copy / "control" / "estimators.py"
    small = copy / "small.py"
    stamp = _jit_cache.source_stamp(kernel_file)
    os.utime(small, ns=(1, 1))  # an mtime alone (a checkout, a copy) changes nothing
    _append(copy / "report.py", "\n# unrelated\n")
    assert _jit_cache.source_stamp(kernel_file) == stamp
    original = small.read_text()
    _append(small, "\n# edited\n")  # a callee's file changes the caller's stamp
    assert _jit_cache.source_stamp(kernel_file) != stamp
    small.write_text(original)  # the same bytes again: the same stamp
    assert _jit_cache.source_stamp(kernel_file) == stamp


def test_a_callee_edit_recompiles_the_caller_and_an_unrelated_edit_does_not(tmp_path):
    copy = _copy_package(tmp_path)
    xdg = tmp_path / "xdg"
    unit = [0.001, 0.0, 0.9999995]  # normal_step_into's result, renormalized by small.dot

    def run(expected: list[float] = unit) -> tuple[int, int]:
        out = _python(RUN_KERNEL, pythonpath=copy.parent, XDG_CACHE_HOME=str(xdg))
        assert Path(out["package"]).resolve().parent == copy.resolve()
        assert Path(out["path"]).parent == xdg / "palpate" / "numba"
        assert list(Path(out["path"]).glob("estimators.normal_step_into-*.nbi"))
        assert out["out"] == pytest.approx(expected, abs=1e-7)
        return out["hits"], out["misses"]

    assert run() == (0, 1)  # compiled, then saved
    assert run() == (1, 0)  # loaded from the cache

    small = copy / "small.py"
    _append(small, "\n# edited\n")  # small.dot is linked into normal_step_into
    assert run() == (0, 1)
    # what numba alone would get wrong: its stamp is normal_step_into's own file, so it would
    # load the old machine code with the old dot
    source = small.read_text()
    assert source.count("        s += a[i] * b[i]\n    return s\n") == 1
    small.write_text(source.replace("        s += a[i] * b[i]\n    return s\n",
                                    "        s += a[i] * b[i]\n    return 2.0 * s\n"))
    assert run([u / np.sqrt(2.0) for u in unit]) == (0, 1)

    _append(copy / "report.py", "\n# edited\n")  # estimators does not import report
    os.utime(small)  # nor does a new mtime without a content change matter
    assert run([u / np.sqrt(2.0) for u in unit]) == (1, 0)


# -- (c) the user's NUMBA_CACHE_DIR ---------------------------------------------------------


def test_a_user_numba_cache_dir_is_honoured(tmp_path):
    user = tmp_path / "numba-cache"
    xdg = tmp_path / "xdg"
    code = """
        import json, os, numba, numpy as np
        from palpate import small
        a = np.ones(3)
        small.dot(a, a, 3)
        s = small.dot.stats
        print(json.dumps({"path": s.cache_path, "env": os.environ["NUMBA_CACHE_DIR"],
                          "config": numba.config.CACHE_DIR,
                          "hits": sum(s.cache_hits.values())}))
    """
    env = {"NUMBA_CACHE_DIR": str(user), "XDG_CACHE_HOME": str(xdg)}
    first = _python(code, **env)
    assert first["env"] == first["config"] == str(user)  # left as the user set it
    assert Path(first["path"]).parent == user
    assert list(Path(first["path"]).glob("small.dot-*.nbi"))
    assert not xdg.exists()
    assert _python(code, **env)["hits"] == 1


@pytest.mark.parametrize("body", [
    b"not a pickle",
    # an index naming a type that has moved away from where it was when it was written
    b"\x80\x04cpalpate.control.controller\nNoSuchType\n.",
])
def test_an_index_that_does_not_unpickle_reads_as_a_miss(tmp_path, body):
    import pickle

    index = _jit_cache.TolerantIndexFile(str(tmp_path), "kernel-1.py311", "stamp")
    Path(index._index_path).write_bytes(pickle.dumps(numba.__version__, protocol=-1) + body)
    assert index.load(("sig",)) is None
    index.save(("sig",), b"data")  # the index is written again, over the foreign one
    assert index.load(("sig",)) == b"data"
