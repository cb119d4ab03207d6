"""The numba cache folder is keyed by the exact palpate source."""

import os
import shutil
import subprocess
import sys
from pathlib import Path

import numba

import palpate
from palpate import _jit_cache

PACKAGE = Path(palpate.__file__).parent


def test_any_source_edit_moves_the_cache(tmp_path):
    copy = tmp_path / "palpate"
    shutil.copytree(PACKAGE, copy, ignore=shutil.ignore_patterns("__pycache__"))
    before = _jit_cache.source_digest(copy)
    assert _jit_cache.source_digest(copy) == before  # deterministic
    chain = copy / "robots" / "chain.py"
    chain.write_text(chain.read_text() + "\n# edited\n")
    assert _jit_cache.source_digest(copy) != before


def test_cache_dir_layout(tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    d = _jit_cache.cache_dir(PACKAGE, "9.9")
    assert d.parent == tmp_path / "palpate" / "numba"
    assert d.name == f"9.9-{_jit_cache.source_digest(PACKAGE)}"


def test_palpate_sets_numba_cache_unless_the_user_did(monkeypatch, tmp_path):
    expected = str(_jit_cache.cache_dir(PACKAGE, palpate.__version__))
    assert numba.config.CACHE_DIR == os.environ.get(_jit_cache.ENV, expected)
    monkeypatch.setenv(_jit_cache.ENV, str(tmp_path))
    monkeypatch.setattr(numba.config, "CACHE_DIR", str(tmp_path))
    _jit_cache.configure("0.0")
    assert numba.config.CACHE_DIR == str(tmp_path)


def test_import_palpate_leaves_numba_unloaded_and_sets_the_environment(tmp_path):
    code = ("import os, sys, palpate; "
            "print('numba' in sys.modules, os.environ['NUMBA_CACHE_DIR'])")
    env = {k: v for k, v in os.environ.items() if k != _jit_cache.ENV}
    env["XDG_CACHE_HOME"] = str(tmp_path)
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True,
                         text=True, check=True).stdout.split()
    assert out[0] == "False"
    digest = _jit_cache.source_digest(PACKAGE)
    assert out[1] == str(tmp_path / "palpate" / "numba" / f"{palpate.__version__}-{digest}")
