"""The examples are self-contained scripts; they run here as a user would run them."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"


def test_realtime_servo_loop_example():
    proc = subprocess.run([sys.executable, str(EXAMPLES / "realtime_servo_loop.py"),
                           "--seconds", "2.0"], capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    line = proc.stdout.strip().splitlines()[-1]
    lam = float(line.split("λ = ")[1].split(" N")[0])
    assert abs(lam - 10.0) < 0.5, line
