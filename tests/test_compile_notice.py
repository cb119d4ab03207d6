"""A first run says it is compiling (palpate.compile_notice): told around a cold loop's
compilation only, one plain line on stderr when it is not a terminal."""

from __future__ import annotations

import numpy as np

from palpate import compile_notice
from palpate.run import run_scenario
from palpate.scenarios import load_scenario

SHORT = ["task.duration=0.05", "settle_time_s=0.0"]


def test_a_cached_loop_is_not_announced_and_a_cold_one_is_around_its_compilation(
        monkeypatch):
    sc = load_scenario("paper-simulation", SHORT)
    told: list[bool] = []
    plain = run_scenario(sc)  # compiles (or loads) the loop in this process
    again = run_scenario(sc, on_compile=told.append)
    assert told == []  # compiled already: nothing to say
    np.testing.assert_array_equal(again.log.lam, plain.log.lam)
    # a loop the cache does not hold: told before and after, and the run is the same
    monkeypatch.setattr(compile_notice, "is_compiled_or_cached", lambda kernel, args: False)
    cold = run_scenario(sc, on_compile=told.append)
    assert told == [True, False]
    np.testing.assert_array_equal(cold.log.lam, plain.log.lam)
    assert cold.metrics["rms_force_error_N"] == plain.metrics["rms_force_error_N"]


def test_off_a_terminal_the_notice_is_one_line(capsys):
    with compile_notice.StatusLine("running x") as status:
        status.compiling(True)
        status.update("running y")
        status.compiling(False)
    err = capsys.readouterr().err
    assert err == f"palpate: {compile_notice.COMPILING}\n"
