"""The examples are self-contained scripts; they run here as a user would run them."""

from __future__ import annotations

import json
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


def test_outside_mujoco_loop_example():
    """The user's own MuJoCo UR5 (example-robot-data's URDF), started 0.3 rad off the start
    pose on its last joint: warm-up, approach, touch, and 15 N held by the time the
    zig-zag starts, in λ̂ and in MuJoCo's own contact force."""
    proc = subprocess.run([sys.executable, str(EXAMPLES / "outside_mujoco_loop.py"),
                           "--duration", "3.0", "--offset", "0.3"], capture_output=True,
                          text=True, timeout=900)
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.strip().splitlines()
    assert [line.split(": ")[-1] for line in lines[:2]] == ["approach", "contact"], lines
    last = lines[-1]
    assert "(OK)" in last, last
    lam_hat = float(last.split("λ̂ = ")[1].split(" N")[0])
    pushed = float(last.split("contact force = ")[1].split(" N")[0])
    assert abs(lam_hat - 15.0) < 1.5 and abs(pushed - 15.0) < 1.5, last


def test_contact_robustness_study_reduced(tmp_path):
    """CI's reduced form of the committed contact sweep: the first value of every grid, 2 s
    runs. That cell (−60° guess, λ_d = 2 N, the circle, in contact) is one the paper's
    start-up loses and the robust one keeps."""
    proc = subprocess.run([sys.executable, str(EXAMPLES / "contact_robustness_study.py"),
                           "--values", "1", "--duration", "2", "--workers", "1",
                           "--out", str(tmp_path)], capture_output=True, text=True,
                          timeout=600)
    assert proc.returncode == 0, proc.stderr
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert set(summary) == {"crs-robust", "crs-paper", "touch-robust", "touch-paper"}
    assert summary["crs-robust"]["kept_contact"] == 1
    assert summary["crs-paper"]["kept_contact"] == 0 and summary["crs-paper"]["stopped"] == 1
    assert (tmp_path / "contact_robustness.png").stat().st_size > 10_000


def test_identification_study_reduced(tmp_path):
    """CI's reduced form of docs/identification.md's seed study: one seed, a 3 s
    excitation, 1 s runs; identification already lowers both force errors."""
    proc = subprocess.run([sys.executable, str(EXAMPLES / "identification_study.py"),
                           "--seeds", "1", "--duration", "3", "--task-duration", "1",
                           "--out", str(tmp_path)], capture_output=True, text=True,
                          timeout=600)
    assert proc.returncode == 0, proc.stderr
    row = json.loads((tmp_path / "summary.json").read_text())["rows"][0]
    for key in ("rms_force_error_N", "rms_force_estimation_error_N"):
        assert row[f"{key}_identified"] < 0.6 * row[f"{key}_nominal"]
    assert (tmp_path / "seed-0" / "model.json").is_file()
