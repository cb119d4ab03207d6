"""Where and against what numba caches palpate's kernels (and nobody else's).

What is cached where
    Each palpate kernel (every function decorated by :data:`palpate._jit.inplace` or
    :data:`palpate._jit.allocating` in palpate's package folder) is cached under
    ``$XDG_CACHE_HOME/palpate/numba/`` (``~/.cache/palpate/numba/`` by default), or under
    ``numba.config.CACHE_DIR`` (``NUMBA_CACHE_DIR``) when the user set one, in numba's
    usual per-source-folder subfolder. Nothing process-wide is changed: no environment
    variable, no ``numba.config`` setting, no numba class attribute, so the ``cache=True``
    functions of other libraries (or of the user) are cached exactly where numba would put
    them without palpate. ``import palpate`` does not import this module (nor numba); it is
    imported by :mod:`palpate._jit`, that is, with the first kernel module.

What a cached kernel is checked against
    numba validates a cached function against its *own* source file only (numba 0.68
    hashes its content; older releases compared its modification time and size). A palpate
    kernel calls kernels of other modules, and numba links each callee into the caller's
    compiled code: a cached ``loop.run_samples`` holds its own copies of the ``robots.chain``
    kernels the plant calls. So the source stamp of a kernel here is a SHA-256 over the
    *contents* of its own file and of every palpate module that runs when that file is
    imported: the transitive closure of its import statements, read with :mod:`ast`
    (module-level ``import`` and ``from ... import`` statements, relative ones included,
    plus the parent packages Python executes first; imports inside function bodies and
    ``if TYPE_CHECKING:`` blocks are left out, except those a module declares in a
    module-level ``_CACHE_DEPENDS`` tuple: the stage hooks look their kernels up in the
    registry when numba types them, so the registry's closure is theirs).
    Editing ``small.py`` recompiles every kernel whose module imports it, directly or not;
    editing ``report.py`` recompiles nothing; an edit of :mod:`palpate._jit` (the decorator
    flags, which numba's index key does not see) or of this module recompiles everything.
    Stamps are content hashes, not mtimes: a ``git checkout`` or a ``touch`` that leaves the
    bytes alone keeps the cache warm, and a file replaced by different bytes with the same
    mtime and size (``cp -p``, ``rsync``, an unpacked archive) does not pass for fresh. The
    cache folder is per source folder, so each checkout or copy has its own entries and two
    checkouts never evict each other. The index key numba adds (signature, CPU, numba
    version, the function's bytecode) is unchanged.

Cost
    Each file is read, hashed and parsed once per process (memoized on its path, mtime and
    size, so a file edited while the process runs is read again); each kernel then costs one
    ``stat`` per file of its closure. Measured on the 2-core machine, importing every kernel
    module (14 modules, 139 kernels, 28 files parsed, 27 in the largest closure): 50-65 ms
    in total when the machine is otherwise idle (85-175 ms while other jobs share its
    cores), of which ``ast.parse`` is about 80 %; numba's own ``cache=True`` costs 5-10 ms
    for the same kernels, and the import itself 250-300 ms (plus 0.7 s for numba).

Why this hook
    numba has no public per-library cache hook: ``NUMBA_CACHE_DIR`` and
    ``NUMBA_CACHE_LOCATOR_CLASSES`` are process-wide settings that belong to the user, and
    ``Dispatcher.enable_caching()`` takes no argument (it always installs
    ``numba.core.caching.FunctionCache``). Caching is built from three layers that numba
    itself specializes by subclassing: a *locator* (``_CacheLocator``: where, which source
    stamp, which file-name disambiguator), a *cache implementation* that chooses the locator
    from its class attribute ``_locator_classes`` (``CacheImpl``), and a *cache*
    (``Cache``, whose subclasses set ``_impl_class``: numba's own ``make_library_cache``
    builds such subclasses, and its CUDA dispatcher's ``enable_caching`` installs one,
    ``CUDACache``). palpate does the same: :class:`PalpateLocator`, a
    ``CompileResultCacheImpl`` subclass whose only locator it is, and a ``FunctionCache``
    subclass, which :func:`enable_caching` installs in the dispatcher's cache slot — the one
    line ``Dispatcher.enable_caching`` runs, with palpate's class. The alternative,
    prepending the locator to numba's shared ``CacheImpl._locator_classes``, would work
    too (the locator declines functions outside palpate's folder) but mutates a list that
    every library's caching goes through; this way only palpate's dispatchers see palpate's
    classes.

What breaks if numba changes it
    The names used are ``_CacheLocator``, ``CompileResultCacheImpl``, ``FunctionCache`` and
    ``IndexDataCacheFile`` (its ``_load_index``) of ``numba.core.caching``, the
    ``CacheImpl._locator_classes`` and ``Cache._impl_class`` class attributes, the cache's
    ``_cache_path``, ``_impl`` and ``_cache_file`` (its ``_source_stamp``) attributes, and
    the dispatcher's
    ``_cache`` attribute (checked against numba
    0.68.1; numba's own locators were renamed between releases, ``_UserProvidedCacheLocator``
    becoming ``UserProvidedCacheLocator``, which is why none of them is subclassed). A
    renamed class fails the import of this module, hence of every kernel module, loudly. A
    renamed cache slot would be ignored by numba silently, so :func:`enable_caching` checks
    through the public ``dispatcher.stats.cache_path`` that the cache took, and otherwise
    warns and leaves the kernel uncached (compiled in every process, never stale). If the
    user sets ``NUMBA_CACHE_LOCATOR_CLASSES``, numba uses that list for palpate's kernels
    too, and their stamps then cover their own file only (palpate warns) unless the list
    names ``palpate._jit_cache.PalpateLocator``.
"""

from __future__ import annotations

import ast
import functools
import hashlib
import os
import pickle
import warnings
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path
from typing import ClassVar, TypeVar

from numba.core import config
from numba.core.caching import (
    CompileResultCacheImpl,
    FunctionCache,
    IndexDataCacheFile,
    _CacheLocator,
)
from numba.core.dispatcher import Dispatcher

PACKAGE = __name__.rpartition(".")[0]
"""The package's import name (``palpate``)."""

PACKAGE_DIR = os.path.realpath(os.path.dirname(__file__))
"""The package's folder: only functions defined in files below it are palpate kernels."""

_STAMP_VERSION = b"palpate-import-closure-1"

_F = TypeVar("_F")


# -- the import graph ----------------------------------------------------------------------


@functools.cache
def in_package(path: str | os.PathLike[str]) -> bool:
    """Whether ``path`` is a ``.py`` file inside palpate's package folder.

    Parameters
    ----------
    path : str or os.PathLike
        A source file path, as ``inspect.getfile`` gives it.

    Returns
    -------
    bool
        True for palpate's own modules, False for anything else (other libraries, user
        code, ``<string>`` placeholders).
    """
    path = os.fspath(path)
    if not path.endswith(".py") or not os.path.isfile(path):
        return False
    real = os.path.realpath(path)
    return os.path.commonpath([real, PACKAGE_DIR]) == PACKAGE_DIR


def module_name(path: str) -> str:
    """The dotted module name of a file of the package (``palpate.control.estimators``).

    Parameters
    ----------
    path : str
        A real path below :data:`PACKAGE_DIR`.

    Returns
    -------
    str
        The module's import name; a package's ``__init__.py`` gives the package name.
    """
    parts = Path(os.path.relpath(path, PACKAGE_DIR)).with_suffix("").parts
    if parts and parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join((PACKAGE, *parts))


def module_file(name: str) -> str | None:
    """The source file of a palpate module or package, or None.

    Parameters
    ----------
    name : str
        A dotted module name.

    Returns
    -------
    str or None
        ``<dir>/x/y.py`` or ``<dir>/x/y/__init__.py`` for ``palpate.x.y``; None for names
        outside palpate and for names that are not modules (e.g. a function imported with
        ``from palpate.small import dot``).
    """
    parts = name.split(".")
    if parts[0] != PACKAGE:
        return None
    base = os.path.join(PACKAGE_DIR, *parts[1:])
    for candidate in (base + ".py", os.path.join(base, "__init__.py")):
        if os.path.isfile(candidate):
            return candidate
    return None


def _is_type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING")


def _import_nodes(nodes: Iterable[ast.AST]) -> Iterator[ast.Import | ast.ImportFrom]:
    """The import statements among ``nodes`` that run at import (not in function bodies)."""
    for node in nodes:
        if isinstance(node, ast.Import | ast.ImportFrom):
            yield node
        elif isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
            continue
        elif isinstance(node, ast.If) and _is_type_checking(node.test):
            yield from _import_nodes(node.orelse)
        elif isinstance(node, ast.stmt | ast.excepthandler | ast.match_case):
            yield from _import_nodes(ast.iter_child_nodes(node))


DEPENDS_NAME = "_CACHE_DEPENDS"
"""A module-level tuple of dotted module names that a module's compiled code depends on
without importing them at import time: a hook that looks its kernels up in a registry when
numba types it (``palpate.control.stages``) imports the registry inside a function, which
no import statement at module level shows."""


def _declared_depends(nodes: Iterable[ast.stmt]) -> Iterator[str]:
    """The names of a module-level ``_CACHE_DEPENDS = ("palpate.x", ...)``."""
    for node in nodes:
        if (isinstance(node, ast.Assign | ast.AnnAssign)
                and any(isinstance(t, ast.Name) and t.id == DEPENDS_NAME
                        for t in (node.targets if isinstance(node, ast.Assign)
                                  else [node.target]))
                and isinstance(node.value, ast.Tuple | ast.List)):
            for element in node.value.elts:
                if isinstance(element, ast.Constant) and isinstance(element.value, str):
                    yield from _with_parents(element.value)


def _with_parents(name: str) -> Iterator[str]:
    """``a.b.c`` and the packages Python imports first: ``a``, ``a.b``."""
    parts = name.split(".")
    for i in range(1, len(parts) + 1):
        yield ".".join(parts[:i])


def imported_modules(source: bytes | str, name: str, is_package: bool) -> set[str]:
    """The palpate modules a module's import statements import directly.

    Parameters
    ----------
    source : bytes or str
        The module's source.
    name : str
        Its dotted name (used to resolve relative imports).
    is_package : bool
        Whether it is a package's ``__init__.py``.

    Returns
    -------
    set of str
        Dotted names of the palpate modules (and their parent packages) that importing the
        module imports, as far as its module-level import statements say; ``from m import
        x`` counts ``m`` and, when ``m.x`` is a module, ``m.x``.
    """
    tree = ast.parse(source)
    package = name if is_package else name.rpartition(".")[0]
    found: set[str] = set(_declared_depends(tree.body))
    for node in _import_nodes(tree.body):
        if isinstance(node, ast.Import):
            targets = [alias.name for alias in node.names]
        else:
            if node.level:
                anchor = package.split(".")
                anchor = anchor[: len(anchor) - (node.level - 1)]
                base = ".".join([*anchor, node.module] if node.module else anchor)
            else:
                base = node.module or ""
            targets = [base] + [f"{base}.{alias.name}" for alias in node.names
                                if alias.name != "*"]
        for target in targets:
            for candidate in _with_parents(target):
                if module_file(candidate) is not None:
                    found.add(candidate)
    found.discard(name)
    return found


@functools.cache
def _file_info(path: str, mtime_ns: int, size: int) -> tuple[bytes, tuple[str, ...]]:
    """``(relative path + content hash, files imported directly)`` of a package file.

    Memoized on (path, mtime, size): each file is read, hashed and parsed once per process,
    and again only if it changes while the process runs.
    """
    source = Path(path).read_bytes()
    name = module_name(path)
    deps = imported_modules(source, name, os.path.basename(path) == "__init__.py")
    deps.update(_with_parents(name.rpartition(".")[0]))  # its packages run before it
    files = tuple(sorted(f for f in map(module_file, deps) if f is not None))
    key = os.path.relpath(path, PACKAGE_DIR).encode() + b"\0" + hashlib.sha256(source).digest()
    return key, files


def _closure(path: str | os.PathLike[str]) -> dict[str, bytes]:
    """``{file: key}`` over ``path`` and everything it imports (one ``stat`` per file)."""
    start = os.path.realpath(path)
    keys: dict[str, bytes] = {}
    todo = [start]
    while todo:
        file = todo.pop()
        if file in keys:
            continue
        st = os.stat(file)
        keys[file], deps = _file_info(file, st.st_mtime_ns, st.st_size)
        todo.extend(d for d in deps if d not in keys)
    return keys


def dependencies(path: str | os.PathLike[str]) -> list[str]:
    """A palpate module's file and the files of every palpate module it imports.

    Parameters
    ----------
    path : str or os.PathLike
        A source file of the package.

    Returns
    -------
    list of str
        Real paths, sorted: ``path`` itself and the transitive closure of its imports
        (see :func:`imported_modules`).
    """
    return sorted(_closure(path))


def source_stamp(path: str | os.PathLike[str]) -> str:
    """The freshness stamp of the kernels defined in ``path``.

    Parameters
    ----------
    path : str or os.PathLike
        A source file of the package.

    Returns
    -------
    str
        SHA-256 (hex) over the package-relative path and the content hash of every file of
        :func:`dependencies`: it changes when the bytes of any of them change (or one is
        added, removed or renamed), and only then.
    """
    h = hashlib.sha256(_STAMP_VERSION)
    for key in sorted(_closure(path).values()):
        h.update(b"\0" + key)
    return h.hexdigest()


# -- the numba hook ------------------------------------------------------------------------


def cache_root() -> Path:
    """The folder palpate's kernels are cached under.

    Returns
    -------
    pathlib.Path
        ``numba.config.CACHE_DIR`` if the user set it (``NUMBA_CACHE_DIR``), else
        ``$XDG_CACHE_HOME/palpate/numba`` (``~/.cache/palpate/numba`` when
        ``XDG_CACHE_HOME`` is unset or not absolute).
    """
    if config.CACHE_DIR:
        return Path(config.CACHE_DIR)
    xdg = os.environ.get("XDG_CACHE_HOME", "")
    base = Path(xdg) if os.path.isabs(xdg) else Path.home() / ".cache"
    return base / PACKAGE / "numba"


class PalpateLocator(_CacheLocator):
    """numba cache locator for palpate's own kernels (declines every other function).

    Parameters
    ----------
    py_func : function
        The kernel's Python function.
    py_file : str
        Its source file.

    Notes
    -----
    The cache folder is :func:`cache_root` plus numba's subfolder for the source folder
    (``<folder name>_<sha1 of its absolute path>``, so that two checkouts never share
    index files); the stamp is :func:`source_stamp`; the disambiguator is the first line
    number, as numba's own locators.
    """

    def __init__(self, py_func: Callable[..., object], py_file: str):
        self._py_file = py_file
        self._lineno = py_func.__code__.co_firstlineno
        self._cache_path = str(cache_root() / self.get_suitable_cache_subpath(py_file))

    def get_cache_path(self) -> str:
        """The folder of this kernel's index and data files."""
        return self._cache_path

    def get_source_stamp(self) -> str:
        """:func:`source_stamp` of the kernel's file (its whole import closure)."""
        return source_stamp(self._py_file)

    def get_disambiguator(self) -> str:
        """The line number of the kernel's definition."""
        return str(self._lineno)

    @classmethod
    def from_function(cls, py_func: Callable[..., object],
                      py_file: str) -> PalpateLocator | None:
        """A locator for a palpate kernel; None for a function defined elsewhere.

        Parameters
        ----------
        py_func : function
            The function to cache.
        py_file : str
            Its source file.

        Returns
        -------
        PalpateLocator or None
            None if ``py_file`` is not in palpate's package folder, or if the cache
            folder cannot be created or written.
        """
        if not in_package(py_file):
            return None
        self = cls(py_func, py_file)
        try:
            self.ensure_cache_path()
        except OSError:
            return None
        return self


class PalpateCacheImpl(CompileResultCacheImpl):
    """numba's compile-result cache with :class:`PalpateLocator` as its only locator."""

    _locator_classes: ClassVar[list[type[_CacheLocator]]] = [PalpateLocator]


class TolerantIndexFile(IndexDataCacheFile):
    """numba's index and data files, except that an index that does not unpickle reads as
    empty (a miss: the kernel is compiled and the index written again).

    numba unpickles an index before it compares its source stamp, and the index names the
    types of the signatures it holds. The file's name is the function's name and first line,
    so after an edit that moves a kernel, or an upgrade, the index found there may be
    another version's and name a type that no longer exists where it was
    (``AttributeError: Can't get attribute 'PoseBuffers' on palpate.control.controller``,
    seen after an edit of ``control/realtime.py``): numba then raises instead of compiling.
    """

    def _load_index(self) -> dict:
        try:
            return super()._load_index()
        except (AttributeError, ImportError, EOFError, TypeError, ValueError,
                pickle.UnpicklingError):
            return {}


class PalpateFunctionCache(FunctionCache):
    """numba's per-function cache, with :class:`PalpateCacheImpl` and
    :class:`TolerantIndexFile`."""

    _impl_class = PalpateCacheImpl

    def __init__(self, py_func: Callable[..., object]):
        super().__init__(py_func)
        # numba's own file object holds the stamp it just computed (a stat per file of the
        # kernel's import closure): taken over, not computed again
        self._cache_file = TolerantIndexFile(
            cache_path=self._cache_path, filename_base=self._impl.filename_base,
            source_stamp=self._cache_file._source_stamp)


_warned: set[str] = set()


def _warn_once(message: str) -> None:
    if message not in _warned:  # once per process, not once per kernel
        _warned.add(message)
        warnings.warn(message, RuntimeWarning, stacklevel=4)


def _uncached(reason: str) -> None:
    _warn_once(f"palpate's kernels are not cached on disk ({reason}); they are compiled "
               "again in every process")


def enable_caching(dispatcher: _F) -> _F:
    """Give a freshly decorated kernel palpate's on-disk cache, in place.

    Parameters
    ----------
    dispatcher : numba.core.dispatcher.Dispatcher
        A dispatcher created without ``cache=True``. Anything else (the plain function
        that ``NUMBA_DISABLE_JIT=1`` leaves) is returned untouched.

    Returns
    -------
    numba.core.dispatcher.Dispatcher
        The same dispatcher. For a function outside palpate's package (a test's, say) this
        is numba's own ``enable_caching()``.

    Warns
    -----
    RuntimeWarning
        If the cache folder is not writable or numba no longer takes the cache (the kernel
        then stays uncached: slower to start, never stale).
    """
    if not isinstance(dispatcher, Dispatcher):
        return dispatcher
    if not in_package(dispatcher.py_func.__code__.co_filename):
        dispatcher.enable_caching()
        return dispatcher
    try:
        cache = PalpateFunctionCache(dispatcher.py_func)
    except RuntimeError:  # numba found no locator: the folder is not writable
        _uncached(f"{cache_root()} is not writable")
        return dispatcher
    dispatcher._cache = cache
    if dispatcher.stats.cache_path != cache.cache_path:
        _uncached("this numba version keeps a dispatcher's cache elsewhere")
        return dispatcher
    user_locators = getattr(config, "CACHE_LOCATOR_CLASSES", "")
    if user_locators and "PalpateLocator" not in user_locators:
        _warn_once(f"NUMBA_CACHE_LOCATOR_CLASSES={user_locators!r} overrides palpate's cache "
                   "locator: a cached kernel is checked against its own file only and can "
                   "hold stale copies of the kernels it calls (add "
                   "palpate._jit_cache.PalpateLocator to the list to avoid this)")
    return dispatcher


def cached(decorator: Callable[[Callable[..., object]], _F]) -> Callable[
        [Callable[..., object]], _F]:
    """A jit decorator (``numba.njit(...)`` without ``cache``) that also caches on disk.

    Parameters
    ----------
    decorator : callable
        ``numba.njit(**options)``.

    Returns
    -------
    callable
        ``func -> enable_caching(decorator(func))``.
    """

    def jit(func: Callable[..., object]) -> _F:
        return enable_caching(decorator(func))

    return jit


def inline_after_linking(dispatcher: _F) -> _F:
    """Mark every compiled version of ``dispatcher`` ``alwaysinline`` for LLVM, in place.

    numba links a callee's LLVM module into each caller's and optimizes the result; the
    attribute makes LLVM inline it there, after typing, instead of calling it with every
    field of its arguments spelled out (a NamedTuple of arrays is passed as seven words
    per array). The attribute is set on the module a caller links (and that the disk cache
    stores), so a cached kernel keeps it.
    """
    if not isinstance(dispatcher, Dispatcher):
        return dispatcher
    add_overload = dispatcher.add_overload

    def add_marked_overload(cres):
        library = cres.library
        name = cres.fndesc.llvm_func_name
        # numba's private library modules (0.68): a release without them leaves the kernel
        # a plain call, slower and otherwise the same
        for module in (getattr(library, "_final_module", None),
                       getattr(library, "_shared_module", None)):
            if module is None:
                continue
            try:
                module.get_function(name).add_function_attribute("alwaysinline")
            except NameError:  # a cached library keeps only its shared module
                pass
        add_overload(cres)

    dispatcher.add_overload = add_marked_overload
    return dispatcher
