"""A first run says that it is compiling, instead of staying silent for up to a minute.

numba compiles the closed loop on its first call with a scenario's types and caches it on
disk (:mod:`palpate._jit_cache`); later runs load it in a second or two. A command that
reaches :func:`palpate.loop.simulate` passes :func:`runner` as its ``runner``: the loop's
:func:`~palpate.loop.run_samples`, compiled first, when neither this process nor the cache
holds it, between ``on_compile(True)`` and ``on_compile(False)`` (the cache is read from
its index: :func:`palpate._compile_split.is_compiled_or_cached`). What is compiled, and how
(on two cores with ``parallel_compile``), is what :func:`palpate.loop.simulate` does
without it.

:class:`StatusLine` is the commands' display of it on stderr: rich's spinner on a
terminal; elsewhere (a pipe, a log file, the tests) one plain line when the compilation
starts and nothing otherwise.
"""

from __future__ import annotations

import sys
from collections.abc import Callable
from types import ModuleType

from palpate import loop, sim
from palpate._compile_split import is_compiled_or_cached, signature_of

__all__ = ["COMPILING", "StatusLine", "runner"]

COMPILING = "compiling kernels (first run, about a minute; cached afterwards)"
"""What a first run shows while the loop compiles (measured: ``docs/design.md``)."""


def runner(plant: str, on_compile: Callable[[bool], None], parallel_compile: bool = False
           ) -> Callable | None:
    """The ``runner`` of :func:`palpate.loop.simulate` that announces a cold compilation.

    Parameters
    ----------
    plant : str
        The plant's name (:data:`palpate.sim.PLANTS`).
    on_compile : callable
        Called with True before the loop compiles, with False once it is compiled; not
        called when it is compiled or cached already.
    parallel_compile : bool
        Compile a cold loop on two cores (:func:`palpate.loop.compile_on_two_cores`).

    Returns
    -------
    callable or None
        None for a plant whose loop is not compiled (:func:`palpate.loop.simulate` then
        picks its own runner).
    """
    if not sim.is_compiled(plant):
        return None
    module = sim.plant_module(plant)

    def run(*fields):
        args = loop.LoopArgs(*fields)  # simulate unpacks them; the two-core split reads names
        if not is_compiled_or_cached(loop.run_samples, args):
            on_compile(True)
            try:
                _compile(module, args, parallel_compile)
            finally:
                on_compile(False)
        return loop.run_samples(*args)

    return run


def _compile(module: ModuleType, args: loop.LoopArgs, parallel_compile: bool) -> None:
    """Compile the loop for ``args``, as its first call would."""
    if parallel_compile:
        loop.compile_on_two_cores(module, args)
    loop.run_samples.compile(signature_of(args))


class StatusLine:
    """A command's status on stderr, told when the kernels compile.

    On a terminal, rich's spinner with ``text`` (:data:`COMPILING` while the loop
    compiles); elsewhere one line ``palpate: compiling kernels ...`` when a compilation
    starts and nothing else.

    Parameters
    ----------
    text : str
        What the command is doing (e.g. ``"running paper-simulation on the rigid plant"``).
    """

    def __init__(self, text: str) -> None:
        from rich.console import Console

        self.text = text
        self.console = Console(stderr=True)
        self._status = self.console.status(text) if self.console.is_terminal else None

    def __enter__(self) -> StatusLine:
        if self._status is not None:
            self._status.__enter__()
        return self

    def __exit__(self, *exc) -> None:
        if self._status is not None:
            self._status.__exit__(*exc)

    def update(self, text: str) -> None:
        """Show ``text`` (on a terminal)."""
        self.text = text
        if self._status is not None:
            self._status.update(text)

    def compiling(self, started: bool) -> None:
        """``on_compile`` of :func:`runner`: show :data:`COMPILING`, then the text again."""
        if self._status is not None:
            self._status.update(COMPILING if started else self.text)
        elif started:
            print(f"palpate: {COMPILING}", file=sys.stderr, flush=True)
