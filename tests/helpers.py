"""Helpers shared by the test modules (imported as ``helpers``: pytest puts this folder on
``sys.path``)."""

from __future__ import annotations

import importlib.metadata

import pytest


def installed(dist: str) -> bool:
    """Whether the distribution ``dist`` is installed (example-robot-data >= 5 ships data
    only, no importable module, so ``pytest.importorskip`` cannot see it)."""
    try:
        importlib.metadata.distribution(dist)
    except importlib.metadata.PackageNotFoundError:
        return False
    return True


needs_arms = pytest.mark.skipif(
    not installed("example-robot-data"),
    reason="example-robot-data is not installed (pip install palpate[robots])")
