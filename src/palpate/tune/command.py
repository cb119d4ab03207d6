"""``palpate tune``: the command (the parser is :func:`palpate.cli.parser`)."""

from __future__ import annotations

import argparse

from palpate.tune.driver import tune


def cmd_tune(args: argparse.Namespace) -> int:
    """``palpate tune``: tune (or resume), print the summary; 130 after Ctrl-C.

    Parameters
    ----------
    args : argparse.Namespace
        ``scenario``, ``trials``, ``duration``, ``samples``, ``seed``, ``set``, ``out``,
        ``workers``, ``holdout`` and ``no_figures`` (see :func:`palpate.cli.parser`).

    Returns
    -------
    int
        0, or 130 after Ctrl-C (the finished trials are kept).
    """
    import sys

    def report(line: str) -> None:
        print(line, file=sys.stderr, flush=True)

    try:
        result = tune(args.scenario, trials=args.trials, duration=args.duration,
                      samples=args.samples, seed=args.seed, overrides=args.set or (),
                      out=args.out, workers=args.workers, holdout_seeds=args.holdout,
                      figures=not args.no_figures, report=report)
    except KeyboardInterrupt:
        report("interrupted: finished trials are kept; rerun the same command to resume")
        return 130
    for line in result.lines():
        print(line)
    from palpate.html_report import write_report

    print(f"wrote {write_report(result.out)}")
    return 0

