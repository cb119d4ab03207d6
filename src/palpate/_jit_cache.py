"""Where numba keeps palpate's compiled kernels: one folder per exact source version.

numba validates a cached kernel against the modification time of its *own* source file
only. palpate's hot path inlines kernels across modules (``inline="always"``) and
compiles the closed loop as one function, so after an upgrade or an edit of, say,
``robots/chain.py`` the cached ``loop.rollout`` would still hold the old chain code.
Keying the whole cache folder by a hash of every palpate source file makes any change
start from a fresh folder instead.

An explicit ``NUMBA_CACHE_DIR`` is respected as given (the user then owns staleness).
The setting is process-wide: other ``cache=True`` kernels of the same process (and of
its child processes, through the environment) are cached in the same folder.
"""

from __future__ import annotations

import hashlib
import os
import sys
from pathlib import Path

ENV = "NUMBA_CACHE_DIR"


def source_digest(package_dir: Path) -> str:
    """SHA-256 (first 16 hex digits) over the paths and contents of the package's ``.py``
    files."""
    h = hashlib.sha256()
    for path in sorted(package_dir.rglob("*.py")):
        h.update(path.relative_to(package_dir).as_posix().encode())
        h.update(b"\0")
        h.update(path.read_bytes())
    return h.hexdigest()[:16]


def cache_dir(package_dir: Path, version: str) -> Path:
    """The cache folder for this exact source: ``$XDG_CACHE_HOME/palpate/numba/<v>-<hash>``."""
    base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    return base / "palpate" / "numba" / f"{version}-{source_digest(package_dir)}"


def configure(version: str) -> None:
    """Point numba's cache at :func:`cache_dir` unless the user chose one.

    Must run before any palpate kernel is decorated: numba picks the cache location when
    a ``cache=True`` function is defined. If numba is not imported yet, the folder goes
    into ``NUMBA_CACHE_DIR``, which numba reads when it is imported: ``import palpate``
    stays free of numba (and worker processes inherit the same folder).
    """
    if os.environ.get(ENV):
        return
    folder = str(cache_dir(Path(__file__).parent, version))
    numba = sys.modules.get("numba")
    if numba is None:
        os.environ[ENV] = folder
    else:
        numba.config.CACHE_DIR = folder
