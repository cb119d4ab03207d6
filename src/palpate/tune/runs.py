"""One gain set evaluated through the sweep engine: its runs, summarized."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from palpate.tune.objective import Evaluation, summarize
from palpate.tune.spec import TuneSpec

if TYPE_CHECKING:
    from palpate.sweep import LocalPool


def _override_dict(overrides: Sequence[str]) -> dict[str, Any]:
    """``["a.b=1"]`` -> ``{"a.b": 1}`` (the sweep engine's ``[overrides]`` form)."""
    from palpate.scenarios import parse_override

    out = {}
    for item in overrides:
        keys, value = parse_override(item)
        out[".".join(keys)] = value
    return out


def evaluate(spec: TuneSpec, gains: dict[str, Any], out: Path, *, samples: int,
             sweep_seed: int, pool: LocalPool | None = None, name: str = "tune"
             ) -> Evaluation:
    """Run the scenario with ``gains`` on ``samples`` seeds (one sweep) and summarize.

    Parameters
    ----------
    spec : TuneSpec
        The tune (scenario, overrides, duration).
    gains : dict
        Dotted key -> value for the tuned keys (missing keys keep the scenario's values).
    out : Path
        The sweep's directory; an interrupted evaluation resumes from its records.
    samples : int
        Runs (seeds).
    sweep_seed : int
        The sweep seed (the runs' scenario seeds derive from it, see ``docs/sweeps.md``).
    pool : LocalPool, optional
        The warmed process pool to run on (default: a pool of every core for this sweep).
    name : str
        The sweep's name.

    Returns
    -------
    Evaluation
    """
    from palpate.sweep import SweepSpec, read_records, run_sweep

    overrides = {**_override_dict(spec.overrides), "task.duration": spec.duration, **gains}
    sweep = SweepSpec(base=spec.scenario, samples=samples, seed=sweep_seed, name=name,
                      overrides=overrides)
    run_sweep(sweep, out, progress=False, figures=False, pool=pool)
    return summarize(read_records(out, samples))

