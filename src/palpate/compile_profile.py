"""Compile seconds per kernel of one ``palpate`` command, from numba's compile events.

Run it on an empty cache to see what a new user's first run pays::

    NUMBA_CACHE_DIR=$(mktemp -d) python -m palpate.compile_profile run paper-simulation --no-figures

It prints a Markdown table: per kernel, the seconds spent compiling it *exclusive* of the
kernels it compiled on the way (so the column adds up to the total), the inclusive seconds
and the number of compiled signatures; then the time numba held LLVM's lock (optimization
and code generation) against the whole wall time. The table in ``docs/design.md`` was made
with it.
"""

from __future__ import annotations

import collections
import sys
import time

from numba.core import event


class _CompileTimes(event.Listener):
    """Inclusive and exclusive seconds of every ``numba:compile`` event."""

    def __init__(self) -> None:
        self.stack: list[tuple[str, float, list[float]]] = []
        self.records: list[tuple[str, float, float]] = []

    def on_start(self, ev) -> None:
        func = ev.data["dispatcher"].py_func
        self.stack.append((f"{func.__module__}.{func.__qualname__}", time.perf_counter(), [0.0]))

    def on_end(self, ev) -> None:
        name, start, nested = self.stack.pop()
        inclusive = time.perf_counter() - start
        self.records.append((name, inclusive, inclusive - nested[0]))
        if self.stack:
            self.stack[-1][2][0] += inclusive


class _LockTime(event.Listener):
    """Seconds spent holding numba's LLVM lock."""

    def __init__(self) -> None:
        self.total = 0.0
        self._start = 0.0

    def on_start(self, ev) -> None:
        self._start = time.perf_counter()

    def on_end(self, ev) -> None:
        self.total += time.perf_counter() - self._start


def table(records: list[tuple[str, float, float]], rows: int = 25) -> str:
    """The Markdown table of the ``rows`` kernels with the most exclusive seconds."""
    per = collections.defaultdict(lambda: [0, 0.0, 0.0])
    for name, inclusive, exclusive in records:
        entry = per[name]
        entry[0] += 1
        entry[1] += inclusive
        entry[2] += exclusive
    lines = ["| kernel | exclusive s | inclusive s | signatures |", "| --- | --- | --- | --- |"]
    for name, (count, inclusive, exclusive) in sorted(per.items(), key=lambda kv: -kv[1][2])[:rows]:
        lines.append(f"| `{name.removeprefix('palpate.')}` | {exclusive:.2f} | {inclusive:.2f} "
                     f"| {count} |")
    rest = sum(e for _, _, e in records) - sum(v[2] for v in sorted(
        per.values(), key=lambda v: -v[2])[:rows])
    lines.append(f"| all others | {rest:.2f} | | |")
    return "\n".join(lines)


def main(argv: list[str]) -> int:
    """Run ``palpate <argv>`` with the listeners and print the table."""
    compiles, lock = _CompileTimes(), _LockTime()
    event.register("numba:compile", compiles)
    event.register("numba:llvm_lock", lock)
    start = time.perf_counter()
    from palpate.cli import main as palpate_main

    code = palpate_main(argv)
    wall = time.perf_counter() - start
    total = sum(e for _, _, e in compiles.records)
    print(table(compiles.records))
    print(f"\ncompiling: {total:.1f} s in {len(compiles.records)} compilations "
          f"(LLVM lock {lock.total:.1f} s) of {wall:.1f} s wall")
    return code


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
