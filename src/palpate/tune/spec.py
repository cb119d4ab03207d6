"""A tune's arguments, validated at the edge: :class:`TuneSpec` (what ``tune.json`` pins)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from palpate.errors import InputError
from palpate.tune.space import GAIN_KEYS, STAGES, split_trials

if TYPE_CHECKING:
    from palpate.scenarios.schema import Scenario

DEFAULT_TRIALS = 50
DEFAULT_DURATION_S = 10.0
DEFAULT_SAMPLES = 4
HOLDOUT_SEED_OFFSET = 1_000_003
"""The held-out runs are the runs of a sweep with seed ``seed + HOLDOUT_SEED_OFFSET``: their
63-bit scenario seeds are not the tuning runs' (tuning uses the sweep seed ``seed``)."""
MAX_SAMPLES = 10_000


@dataclass(frozen=True)
class TuneSpec:
    """A validated tune: what ``DIR/tune.json`` pins.

    Attributes
    ----------
    scenario : str
        A built-in scenario name or an absolute scenario TOML path.
    overrides : tuple of str
        ``dotted.key=value`` applied to the scenario first (kept in ``tuned.toml``).
    trials : int
        Evaluated trials in total (:func:`split_trials` over the stages).
    duration : float
        ``task.duration`` of every tuning run [s].
    samples : int
        Runs (seeds) per trial.
    seed : int
        The seed of the sampler and of the tuning runs' sweep.
    """

    scenario: str
    overrides: tuple[str, ...]
    trials: int
    duration: float
    samples: int
    seed: int

    @property
    def split(self) -> tuple[int, ...]:
        """Trials per stage."""
        return split_trials(self.trials)

    def to_json(self) -> dict[str, Any]:
        """The content of ``tune.json`` (without the version)."""
        return {"scenario": self.scenario, "overrides": list(self.overrides),
                "trials": self.trials, "duration": self.duration, "samples": self.samples,
                "seed": self.seed, "split": dict(zip((s.name for s in STAGES), self.split,
                                                     strict=True))}


def make_spec(scenario: str, *, trials: int = DEFAULT_TRIALS,
              duration: float = DEFAULT_DURATION_S, samples: int = DEFAULT_SAMPLES,
              seed: int = 0, overrides: Sequence[str] = ()) -> tuple[TuneSpec, Scenario]:
    """Validate a tune's arguments (at the edge, before anything runs).

    Parameters
    ----------
    scenario : str
        Built-in scenario name or scenario TOML path.
    trials, duration, samples, seed, overrides
        As :class:`TuneSpec`.

    Returns
    -------
    spec : TuneSpec
    base : Scenario
        The scenario with ``overrides`` and ``task.duration = duration``: the centre of the
        search.

    Raises
    ------
    InputError
        An option out of range (named, with its range), a scenario that does not load, or
        a tuned gain that is not positive (the search is on a log scale around it).
    """
    from palpate.scenarios import builtin_names, load_scenario
    from palpate.scenarios.schema import MAX_SEED

    if isinstance(trials, bool) or not isinstance(trials, int) or trials < len(STAGES):
        raise InputError(f"--trials {trials}: allowed: an integer >= {len(STAGES)} (one "
                         f"trial at least per stage: {', '.join(s.name for s in STAGES)})")
    if isinstance(samples, bool) or not isinstance(samples, int) or not (
            1 <= samples <= MAX_SAMPLES):
        raise InputError(f"--samples {samples}: allowed: an integer from 1 to {MAX_SAMPLES}")
    if isinstance(seed, bool) or not isinstance(seed, int) or not (
            0 <= seed <= MAX_SEED - HOLDOUT_SEED_OFFSET):
        raise InputError(f"--seed {seed}: allowed: an integer from 0 to "
                         f"{MAX_SEED - HOLDOUT_SEED_OFFSET}")
    if not (isinstance(duration, int | float) and math.isfinite(duration) and duration > 0):
        raise InputError(f"--duration {duration}: allowed: a finite number of seconds > 0")
    if scenario not in builtin_names() and Path(scenario).is_file():
        scenario = str(Path(scenario).resolve())
    overrides = tuple(overrides)
    load_scenario(scenario, list(overrides))  # names the scenario's own bad values
    try:
        base = load_scenario(scenario, [*overrides, f"task.duration={float(duration)!r}"])
    except InputError as err:
        raise InputError(f"--duration {duration}: {err}") from None
    for key in GAIN_KEYS:
        values = np.atleast_1d(np.asarray(_get(base, key), dtype=float))
        if key == "observer.poles":
            if not np.all(values < 0):
                raise InputError(f"observer.poles = {_get(base, key)}: allowed for palpate "
                                 "tune: < 0 (the search scales them on a log range)")
        elif not np.all(values > 0):
            raise InputError(f"{key} = {_get(base, key)}: allowed for palpate tune: > 0 (the "
                             "search is on a log range around the scenario's value)")
    return TuneSpec(scenario, overrides, trials, float(duration), samples, seed), base


def _get(sc: Scenario, key: str) -> Any:
    """The value of a dotted key of a scenario (tuples as lists)."""
    node: Any = sc
    for part in key.split("."):
        node = getattr(node, part)
    return list(node) if isinstance(node, tuple) else node


def base_gains(base: Scenario) -> dict[str, Any]:
    """The scenario's own values of every tuned key."""
    return {key: _get(base, key) for key in GAIN_KEYS}

