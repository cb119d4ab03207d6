"""``palpate bench``: a timing harness for the kernels, the controller and start-up.

Every number is a median over repeats after a warm-up (``time.perf_counter_ns``), and every
comparison is a ratio of two measurements made in the same process (or, for start-up, by
the same process one after the other), so that the machine's speed cancels out:

* closed-loop cost per control step of the compiled :func:`palpate.loop.run_samples` against
  the NumPy reference (the same kernels uncompiled) and against ``run_samples.py_func`` (the
  outer loop in Python calling the compiled kernels);
* the same closed loop per simulated second against MuJoCo ``mj_step`` on the exported
  MJCF of the same arm, in free motion and pressed against the paper's circle (gravity held,
  10 N along the normal, joint springs keeping the pose);
* the Panda (issue 12): ``mj_step`` of its exported MJCF (RK4, 1 ms) with the hand pressed
  on a box at μ = 0.2, per 1 ms step, and the compiled closed loop of
  :data:`PANDA_SCENARIO` against it (skipped, with a note, while that scenario does not
  exist);
* the real-time controller step ``palpate.Controller(...).step(t, q)`` called from Python
  (median and 99th percentile, and the 99th percentile as a fraction of the period);
* the real-time factor of ``paper-simulation`` (simulated s per wall s, build and metrics
  included);
* the cold start of ``palpate run paper-simulation --no-figures`` in a fresh interpreter,
  with the numba cache and without it (``NUMBA_CACHE_DIR`` set to an empty folder).

``--quick`` shortens every horizon for CI. Timings are reported, never asserted.
"""

from __future__ import annotations

import json
import math
import os
import platform
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any
from xml.etree import ElementTree

import numpy as np

from palpate.errors import InputError

__all__ = ["BenchConfig", "measure", "run_bench"]

SCENARIO = "paper-simulation"
ROBOT = "crs-a465-planar"
PUSH_FORCE_N = 10.0
HOLD_STIFFNESS = 50.0  # N m/rad, joint springs holding the pressed pose in MuJoCo
PANDA_ROBOT = "panda"
PANDA_SCENARIO = "panda-sphere"  # the Panda's closed loop in the benchmark (issue 12)
PANDA_FRICTION = 0.2  # Coulomb coefficient of the hand on the box (the arms' MuJoCo default)
PANDA_BOX_HALF_M = 0.1  # half-size of the box under the hand [m]


@dataclass(frozen=True)
class BenchConfig:
    """Horizons and repeat counts of one benchmark run.

    Attributes
    ----------
    rollout_s : float
        Horizon of the compiled closed loop [s]: the full run uses the scenario's own 25 s,
        the run ``palpate run`` makes, so that the per-run set-up (the plant's start state,
        the log) weighs on a step as it does there.
    reference_s : float
        Horizon of the uncompiled reference and of ``py_func`` [s].
    mujoco_s : float
        Simulated time per ``mj_step`` measurement [s].
    controller_calls : int
        Timed ``Controller.step`` calls.
    rtf_duration_s : float or None
        ``task.duration`` of the real-time-factor run (None: the scenario's own 25 s).
    cold_duration_s : float or None
        ``task.duration`` of the cold-start runs (None: the scenario's own).
    repeats : int
        Timed repeats of the in-process measurements.
    cold_repeats : int
        Timed repeats of each cold start.
    panda_s : float or None
        ``task.duration`` of the Panda's closed loop (None: the scenario's own).
    """

    rollout_s: float
    reference_s: float
    mujoco_s: float
    controller_calls: int
    rtf_duration_s: float | None
    cold_duration_s: float | None
    repeats: int
    cold_repeats: int
    panda_s: float | None


FULL = BenchConfig(rollout_s=25.0, reference_s=0.1, mujoco_s=5.0, controller_calls=5000,
                   rtf_duration_s=None, cold_duration_s=None, repeats=5, cold_repeats=3,
                   panda_s=None)
QUICK = BenchConfig(rollout_s=0.2, reference_s=0.02, mujoco_s=0.5, controller_calls=500,
                    rtf_duration_s=1.0, cold_duration_s=0.2, repeats=3, cold_repeats=1,
                    panda_s=0.2)


def _short(duration: float) -> list[str]:
    """Overrides for a run of ``duration`` seconds from its start (also for a scenario
    whose duration counts from the touch: every sample is timed); the metrics start at 0 s
    so that the run keeps a metric window (the scenario's ``settle_time_s`` may exceed
    it)."""
    return [f"task.duration={duration}", "task.duration_from=start", "settle_time_s=0.0"]


def measure(fn: Callable[[], Any], *, warmup: int = 1, repeats: int = 5) -> np.ndarray:
    """Wall times of ``repeats`` calls of ``fn`` after ``warmup`` untimed calls.

    Parameters
    ----------
    fn : callable
        Called without arguments.
    warmup : int
        Untimed calls first (JIT compilation, caches).
    repeats : int
        Timed calls.

    Returns
    -------
    numpy.ndarray
        Seconds per call, ``(repeats,)``.
    """
    for _ in range(warmup):
        fn()
    out = np.empty(repeats)
    for i in range(repeats):
        t0 = time.perf_counter_ns()
        fn()
        out[i] = (time.perf_counter_ns() - t0) * 1e-9
    return out


def interleaved(a: Callable[[], Any], b: Callable[[], Any], repeats: int
                ) -> tuple[np.ndarray, np.ndarray]:
    """Wall times of ``a`` and of ``b`` called in turn, ``repeats`` times each after one
    untimed call of each: a ratio of the i-th times compares two runs made moments apart,
    so that a slow spell of the machine weighs on both (a shared VM's speed drifts by
    10-30 % over seconds)."""
    a()
    b()
    times = np.array([[measure(fn, warmup=0, repeats=1)[0] for fn in (a, b)]
                      for _ in range(repeats)])
    return times[:, 0], times[:, 1]


# --- the closed loop ---------------------------------------------------------------------
def _loop_runner(built, runner: Callable | None = None) -> Callable[[], None]:
    """A call that runs the closed loop of ``built`` once on the rigid plant with ``runner``
    (default :func:`palpate.loop.run_samples`, compiled), through
    :func:`palpate.loop.simulate`, the path ``palpate run`` takes."""
    from palpate import loop

    def call():
        status, log = loop.simulate(built, "rigid", runner or loop.run_samples)
        if len(log.t) != built.n_samples:
            raise RuntimeError(f"benchmark run stopped after {len(log.t)} samples ({status})")

    return call


def _sim_seconds(built) -> float:
    """Simulated seconds of one closed-loop run of ``built``."""
    return built.n_samples * built.scenario.controller.T


def _per_step(runner: Callable, built, repeats: int) -> float:
    """Median seconds per control step of the closed loop run by ``runner`` (see
    :func:`palpate.loop.simulate`), the path ``palpate run`` takes."""
    call = _loop_runner(built, runner)
    return float(np.median(measure(call, warmup=1, repeats=repeats))) / built.n_samples


def bench_rollout(cfg: BenchConfig, results: dict, notes: dict) -> None:
    """Compiled closed loop vs the uncompiled reference and vs ``run_samples.py_func``."""
    from palpate import loop
    from palpate.scenarios import load_scenario
    from palpate.scenarios.build import build

    compiled = build(load_scenario(SCENARIO, _short(cfg.rollout_s)))
    c = _per_step(loop.run_samples, compiled, cfg.repeats)
    short = build(load_scenario(SCENARIO, _short(cfg.reference_s)))
    ref_repeats = max(1, min(3, cfg.repeats))
    py = _per_step(loop.run_samples.py_func, short, ref_repeats)

    from palpate import reference

    ref = _per_step(reference.pure(loop.run_samples), short, ref_repeats)
    notes["reference"] = ("palpate.reference.pure(loop.run_samples): the same kernels run "
                          "uncompiled (Python and NumPy) in this process")
    notes["py_func"] = ("loop.run_samples.py_func: the loop in Python, every kernel it "
                        "calls still compiled (dispatch and unboxing cost per call), the "
                        "path of a Python plant such as MuJoCo")
    T = compiled.controller.T
    results["rollout.compiled_us_per_step"] = c * 1e6
    results["rollout.compiled_wall_s_per_sim_s"] = c / T
    results["rollout.reference_us_per_step"] = ref * 1e6
    results["rollout.speedup_vs_reference"] = ref / c
    results["rollout.py_func_us_per_step"] = py * 1e6
    results["rollout.speedup_vs_py_func"] = py / c


# --- MuJoCo ------------------------------------------------------------------------------
def _colliding_tip(xml: str) -> tuple[ElementTree.Element, ElementTree.Element, float]:
    """The exported MJCF's tree with the tip sphere colliding: ``(root, worldbody, radius)``."""
    root = ElementTree.fromstring(xml)
    tip_radius = 0.0
    for geom in root.iter("geom"):
        if geom.get("name") == "tip_geom":
            geom.set("contype", "1")
            geom.set("conaffinity", "1")
            tip_radius = float(geom.get("size", "0").split()[0])
    world = root.find("worldbody")
    if world is None or tip_radius == 0.0:
        raise RuntimeError("exported MJCF has no worldbody or no tip_geom")
    return root, world, tip_radius


def _contact_xml(xml: str, center: tuple[float, float], radius: float) -> tuple[str, float]:
    """The exported MJCF with the paper's circle as a cylinder and the tip sphere colliding."""
    root, world, tip_radius = _colliding_tip(xml)
    # the sphere's centre is the tool point: shrink the cylinder so that they just touch
    ElementTree.SubElement(world, "geom", {
        "name": "surface", "type": "cylinder", "pos": f"{center[0]} {center[1]} 0",
        "size": f"{radius - tip_radius} 0.05", "contype": "1", "conaffinity": "1"})
    return ElementTree.tostring(root, encoding="unicode"), tip_radius


def _box_xml(xml: str, tip: np.ndarray, friction: float) -> str:
    """The exported MJCF with a box whose top face touches the tip sphere from below
    (Coulomb ``friction`` on both geoms, MuJoCo's default contact otherwise)."""
    root, world, tip_radius = _colliding_tip(xml)
    slide = f"{friction} 0.005 0.0001"
    for geom in root.iter("geom"):
        if geom.get("name") == "tip_geom":
            geom.set("friction", slide)
    half = np.array([PANDA_BOX_HALF_M, PANDA_BOX_HALF_M, PANDA_BOX_HALF_M])
    centre = tip - np.array([0.0, 0.0, tip_radius + half[2]])
    ElementTree.SubElement(world, "geom", {
        "name": "surface", "type": "box", "pos": " ".join(f"{v:.17g}" for v in centre),
        "size": " ".join(f"{v:.17g}" for v in half), "friction": slide,
        "contype": "1", "conaffinity": "1"})
    return ElementTree.tostring(root, encoding="unicode")


def _pressed(text: str, q0: np.ndarray, outward: Callable[[np.ndarray], np.ndarray] | None):
    """MuJoCo model and data at rest at ``q0``; with ``outward`` (the surface normal at the
    tool point), gravity held and the tool pushed along ``−outward`` with PUSH_FORCE_N, a
    passive joint spring at ``q0`` keeping the pose (the contact leaves the tool angle and
    a redundant arm's null space free) so that the tip stays on the surface for the whole
    measurement."""
    import mujoco

    m = mujoco.MjModel.from_xml_string(text)
    d = mujoco.MjData(m)
    d.qpos[:] = q0
    mujoco.mj_forward(m, d)
    if outward is not None:
        site = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "tip")
        jacp = np.zeros((3, m.nv))
        mujoco.mj_jacSite(m, d, jacp, None, site)
        d.qfrc_applied[:] = d.qfrc_bias + jacp.T @ (-PUSH_FORCE_N * outward(d.site_xpos[site]))
        m.jnt_stiffness[:] = HOLD_STIFFNESS
        m.qpos_spring[:] = q0
    return m, d


def _mj_runner(m, d, seconds: float) -> tuple[Callable[[], None], int, list]:
    """A call that runs ``mj_step`` for ``seconds`` from the state of ``d`` (its applied
    forces held), its step count, and the list that each call appends its final
    ``(contacts, normal force)`` to."""
    import mujoco

    steps = max(1, round(seconds / m.opt.timestep))
    qpos0 = d.qpos.copy()
    qfrc = d.qfrc_applied.copy()
    contacts: list = []

    def run():
        mujoco.mj_resetData(m, d)
        d.qpos[:] = qpos0
        d.qfrc_applied[:] = qfrc
        mujoco.mj_step(m, d, nstep=steps)
        force = np.zeros(6)
        if d.ncon:
            mujoco.mj_contactForce(m, d, 0, force)
        contacts.append((d.ncon, force[0]))

    return run, steps, contacts


def _mj_note(m, steps: int, contacts: list) -> str:
    integrator = {0: "Euler", 1: "RK4", 2: "implicit", 3: "implicitfast"}.get(
        int(m.opt.integrator), str(m.opt.integrator))
    return (f"{integrator}, timestep {m.opt.timestep:g} s, {steps} steps per repeat; at the "
            f"end {contacts[-1][0]} contacts, normal force {contacts[-1][1]:.3g} N")


def bench_mujoco(cfg: BenchConfig, results: dict, notes: dict) -> None:
    """``mj_step`` per simulated second, free and pressed on the circle, and the closed loop
    of the rollout against each, timed in turn (:func:`interleaved`)."""
    from palpate.robots import load
    from palpate.scenarios import load_scenario
    from palpate.scenarios.build import build

    robot = load(ROBOT)
    xml = robot.to_mjcf()
    built = build(load_scenario(SCENARIO, _short(0.01)))
    surface = built.scenario.surface
    center = np.array([float(surface.center[0]), float(surface.center[1])])
    contact_xml, _ = _contact_xml(xml, (center[0], center[1]), float(surface.radius))
    rollout = build(load_scenario(SCENARIO, _short(cfg.rollout_s)))

    def radial(tip: np.ndarray) -> np.ndarray:
        n = tip[:2] - center
        return np.append(n / np.linalg.norm(n), 0.0)

    for name, text, outward in (("free", xml, None), ("contact", contact_xml, radial)):
        m, d = _pressed(text, built.q0, outward)
        run, steps, contacts = _mj_runner(m, d, cfg.mujoco_s)
        loop_s, mj_s = interleaved(_loop_runner(rollout), run, cfg.repeats)
        loop_s, mj_s = loop_s / _sim_seconds(rollout), mj_s / (steps * m.opt.timestep)
        notes[f"mujoco_{name}"] = _mj_note(m, steps, contacts)
        results[f"mujoco.{name}_wall_s_per_sim_s"] = float(np.median(mj_s))
        results[f"rollout_over_mujoco.{name}"] = float(np.median(loop_s / mj_s))
    notes["rollout_over_mujoco"] = ("wall time of the palpate closed loop (controller, rigid "
                                    "plant, log) per simulated second over MuJoCo's plant "
                                    "alone (mj_step, constant torque), the median of the "
                                    f"ratios of {cfg.repeats} pairs of runs made in turn")


# --- the Panda (issue 12) ----------------------------------------------------------------
def bench_panda(cfg: BenchConfig, results: dict, notes: dict) -> None:
    """The Panda: ``mj_step`` of its exported MJCF (RK4, 1 ms) with the hand pressed on a
    box (μ = PANDA_FRICTION), and the closed loop of :data:`PANDA_SCENARIO` on the rigid
    plant per step, when that scenario exists (its rows are skipped, with the reason in
    ``notes["panda_rollout"]``, otherwise; all of them without example-robot-data)."""
    from palpate.errors import InputError
    from palpate.robots import load

    try:
        robot = load(PANDA_ROBOT)
    except InputError as err:  # the optional example-robot-data (palpate[robots])
        notes["panda_mujoco"] = notes["panda_rollout"] = f"skipped: {err}"
        return
    q0 = robot.home
    xml = _box_xml(robot.to_mjcf(), robot.tip_position(q0), PANDA_FRICTION)
    m, d = _pressed(xml, q0, lambda tip: np.array([0.0, 0.0, 1.0]))
    run, steps, contacts = _mj_runner(m, d, cfg.mujoco_s)
    built = _panda_rollout(cfg, notes)
    if built is None:
        mj_s = measure(run, warmup=1, repeats=cfg.repeats)
    else:
        loop_s, mj_s = interleaved(_loop_runner(built), run, cfg.repeats)
        loop_s = loop_s / _sim_seconds(built)
    mj_s = mj_s / (steps * m.opt.timestep)
    notes["panda_mujoco"] = (f"exported panda MJCF at its home pose, the hand pushed "
                             f"{PUSH_FORCE_N:g} N down on a box, μ = {PANDA_FRICTION:g}: "
                             f"{_mj_note(m, steps, contacts)}")
    results["panda.mujoco_contact_us_per_step"] = float(np.median(mj_s)) * 1e-3 * 1e6
    if built is not None:
        results["panda.rollout_us_per_step"] = float(np.median(loop_s)) * 1e-3 * 1e6
        results["rollout_over_mujoco.panda_contact"] = float(np.median(loop_s / mj_s))


def _panda_rollout(cfg: BenchConfig, notes: dict):
    """:data:`PANDA_SCENARIO` built for the benchmark's horizon (None, with the reason in
    the notes, while the scenario does not exist)."""
    from palpate.scenarios import builtin_names, load_scenario
    from palpate.scenarios.build import build

    if PANDA_SCENARIO not in builtin_names():
        notes["panda_rollout"] = f"skipped: no built-in scenario {PANDA_SCENARIO!r} yet"
        return None
    sc = load_scenario(PANDA_SCENARIO)
    horizon = sc.task.duration if cfg.panda_s is None else min(cfg.panda_s, sc.task.duration)
    built = build(load_scenario(PANDA_SCENARIO, _short(horizon)))
    T = built.scenario.controller.T
    notes["panda_rollout"] = (f"{PANDA_SCENARIO} on the rigid plant, task.duration "
                              f"{horizon:g} s, controller.T {T:g} s, median of {cfg.repeats}, "
                              "timed in turn with mj_step")
    return built


# --- controller, real-time factor --------------------------------------------------------
def bench_controller(cfg: BenchConfig, results: dict, notes: dict) -> None:
    """``Controller.step`` from Python, fed the readings of a closed-loop run."""
    import palpate
    from palpate import loop
    from palpate.scenarios import load_scenario
    from palpate.scenarios.build import build

    T_run = cfg.controller_calls * 1e-3
    built = build(load_scenario(SCENARIO, _short(T_run)))
    _, log = loop.simulate(built, "rigid")
    ctrl = palpate.Controller(SCENARIO)
    warm = min(100, len(log.t) // 10)
    for k in range(warm):
        ctrl.step(log.t[k], log.y[k])
    ctrl = palpate.Controller(SCENARIO)
    times = np.empty(len(log.t))
    clock = time.perf_counter_ns
    for k in range(len(log.t)):
        t, y = float(log.t[k]), log.y[k]
        t0 = clock()
        ctrl.step(t, y)
        times[k] = clock() - t0
    times *= 1e-3  # µs
    period_us = built.core.T * 1e6
    results["controller.step_median_us"] = float(np.median(times))
    results["controller.step_p99_us"] = float(np.percentile(times, 99))
    results["controller.p99_fraction_of_period"] = float(np.percentile(times, 99)) / period_us
    notes["controller"] = (f"{len(times)} calls along the readings of a closed-loop run, "
                           f"period {period_us:g} µs")


def bench_real_time_factor(cfg: BenchConfig, results: dict, notes: dict) -> None:
    """Simulated seconds per wall second of ``run_scenario`` (build and metrics included)."""
    from palpate.run import run_scenario
    from palpate.scenarios import load_scenario

    overrides = [] if cfg.rtf_duration_s is None else _short(cfg.rtf_duration_s)
    sc = load_scenario(SCENARIO, overrides)
    run_scenario(load_scenario(SCENARIO, _short(0.05)))  # warm-up
    repeats = max(1, min(3, cfg.repeats))
    wall = float(np.median(measure(lambda: run_scenario(sc), warmup=0, repeats=repeats)))
    results["paper_simulation.wall_s"] = wall
    results["paper_simulation.real_time_factor"] = sc.task.duration / wall
    notes["paper_simulation"] = f"task.duration = {sc.task.duration:g} s, median of {repeats}"


# --- cold start --------------------------------------------------------------------------
def _cold_start(duration: float | None, env: dict[str, str], workdir: Path, tag: str) -> float:
    cmd = [sys.executable, "-m", "palpate.cli", "run", SCENARIO, "--no-figures",
           "--out", str(workdir / tag)]
    if duration is not None:
        cmd += [arg for item in _short(duration) for arg in ("--set", item)]
    t0 = time.perf_counter_ns()
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, check=False)
    wall = (time.perf_counter_ns() - t0) * 1e-9
    if proc.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} exited with {proc.returncode}:\n{proc.stderr}")
    return wall


def bench_cold_start(cfg: BenchConfig, results: dict, notes: dict) -> None:
    """``palpate run`` in a fresh interpreter, with the numba cache and with an empty one."""
    with tempfile.TemporaryDirectory(prefix="palpate-bench-") as tmp:
        work = Path(tmp)
        env = dict(os.environ)
        _cold_start(cfg.cold_duration_s, env, work, "warm-cache")  # make sure it is filled
        warm = [_cold_start(cfg.cold_duration_s, env, work, f"warm{i}")
                for i in range(cfg.cold_repeats)]
        cold = []
        for i in range(cfg.cold_repeats):
            cache = work / f"numba-cache-{i}"
            cache.mkdir()
            cold.append(_cold_start(cfg.cold_duration_s, {**env, "NUMBA_CACHE_DIR": str(cache)},
                                    work, f"cold{i}"))
    results["cold_start.with_cache_s"] = float(np.median(warm))
    results["cold_start.without_cache_s"] = float(np.median(cold))
    results["cold_start.without_over_with"] = float(np.median(cold) / np.median(warm))
    duration = "the scenario's" if cfg.cold_duration_s is None else f"{cfg.cold_duration_s:g} s"
    notes["cold_start"] = (f"palpate run {SCENARIO} --no-figures, task.duration {duration}, "
                           f"median of {cfg.cold_repeats}")


# --- the machine ---------------------------------------------------------------------------
REFERENCE_MJCF = """<mujoco model="palpate-bench-reference">
  <option timestep="0.001"/>
  <worldbody>
    <geom type="plane" size="1 1 0.1"/>
    <body pos="0 0 0.5">
      <joint type="hinge" axis="0 0 1"/>
      <geom type="capsule" fromto="0 0 0 0.2 0 0" size="0.03"/>
      <body pos="0.2 0 0">
        <joint type="hinge" axis="0 1 0"/>
        <geom type="capsule" fromto="0 0 0 0.2 0 0" size="0.03"/>
        <body pos="0.2 0 0">
          <joint type="hinge" axis="0 1 0"/>
          <geom type="capsule" fromto="0 0 0 0.2 0 0" size="0.03"/>
          <body pos="0.2 0 0">
            <joint type="hinge" axis="1 0 0"/>
            <geom type="sphere" size="0.05"/>
          </body>
        </body>
      </body>
    </body>
    <body pos="0.3 0.3 0.3">
      <freejoint/>
      <geom type="box" size="0.05 0.05 0.05"/>
    </body>
  </worldbody>
</mujoco>"""
"""The machine-speed reference: a fixed 4-joint arm and a falling box (contacts with the
plane), whose ``mj_step`` time scales with the machine and its load as palpate's kernels
do, so that two reports' numbers compare through it."""


def mj_step_reference_us(steps: int = 2000, repeats: int = 5) -> float:
    """Median time of one ``mj_step`` of :data:`REFERENCE_MJCF` [µs] (``steps`` from rest,
    ``repeats`` times)."""
    import mujoco

    m = mujoco.MjModel.from_xml_string(REFERENCE_MJCF)
    d = mujoco.MjData(m)

    def run():
        mujoco.mj_resetData(m, d)
        mujoco.mj_step(m, d, nstep=steps)

    return float(np.median(measure(run, warmup=1, repeats=repeats))) / steps * 1e6


def machine() -> dict[str, Any]:
    """The CPU model and the cores this process may use."""
    model = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    usable = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None
    return {"cpu_model": model, "cores": os.cpu_count(), "usable_cores": usable}


def _load() -> list[float] | None:
    """The 1, 5 and 15 minute load averages (None where the OS has none)."""
    try:
        return [round(x, 2) for x in os.getloadavg()]
    except (AttributeError, OSError):
        return None


def machine_line(meta: dict[str, Any]) -> str:
    """The machine, its load and the speed reference, in one printed line."""
    m = meta["host"]
    return (f"machine: {m['cpu_model']}, {m['cores']} cores ({m['usable_cores']} usable); "
            f"load (1, 5, 15 min) {meta['load_before']} before, {meta['load_after']} after; "
            f"reference mj_step {meta['mj_step_us_before']:.3g} µs before, "
            f"{meta['mj_step_us_after']:.3g} µs after")


# --- driver ------------------------------------------------------------------------------
UNITS = {
    "machine.mj_step_us": "µs",
    "rollout.compiled_us_per_step": "µs",
    "rollout.compiled_wall_s_per_sim_s": "s/s",
    "rollout.reference_us_per_step": "µs",
    "rollout.speedup_vs_reference": "×",
    "rollout.py_func_us_per_step": "µs",
    "rollout.speedup_vs_py_func": "×",
    "mujoco.free_wall_s_per_sim_s": "s/s",
    "mujoco.contact_wall_s_per_sim_s": "s/s",
    "rollout_over_mujoco.free": "×",
    "rollout_over_mujoco.contact": "×",
    "panda.mujoco_contact_us_per_step": "µs",
    "panda.rollout_us_per_step": "µs",
    "rollout_over_mujoco.panda_contact": "×",
    "controller.step_median_us": "µs",
    "controller.step_p99_us": "µs",
    "controller.p99_fraction_of_period": "1",
    "paper_simulation.wall_s": "s",
    "paper_simulation.real_time_factor": "sim s / wall s",
    "cold_start.with_cache_s": "s",
    "cold_start.without_cache_s": "s",
    "cold_start.without_over_with": "×",
}
SECTIONS = (bench_rollout, bench_mujoco, bench_panda, bench_controller,
            bench_real_time_factor, bench_cold_start)


def section_name(section: Callable) -> str:
    """A section's name, as ``--only`` takes it and the report's meta lists it
    (``bench_real_time_factor``: ``real-time-factor``)."""
    return section.__name__.removeprefix("bench_").replace("_", "-")


SECTION_NAMES = tuple(section_name(f) for f in SECTIONS)
"""``--only``'s names of :data:`SECTIONS` (``rollout``, ..., ``cold-start``)."""


def sections_named(names: str | None) -> tuple[Callable, ...]:
    """The sections of ``--only`` (comma-separated :data:`SECTION_NAMES`; None: all), in
    their usual order.

    Raises
    ------
    InputError
        For a name that is not a section.
    """
    if names is None:
        return SECTIONS
    chosen = {name.strip() for name in names.split(",") if name.strip()}
    unknown = sorted(chosen - set(SECTION_NAMES))
    if unknown or not chosen:
        raise InputError(f"--only: unknown section {', '.join(unknown) or repr(names)}; "
                         f"allowed: comma-separated {', '.join(SECTION_NAMES)}")
    return tuple(f for f, name in zip(SECTIONS, SECTION_NAMES, strict=True) if name in chosen)


def run_bench(quick: bool = False, *, status: Callable[[str], None] | None = None,
              sections: tuple[Callable, ...] = SECTIONS) -> dict[str, Any]:
    """Run the benchmarks (every one by default).

    Parameters
    ----------
    quick : bool
        Short horizons and single cold starts (CI).
    status : callable, optional
        Called with the name of each section as it starts.
    sections : tuple of callable
        The sections to run (:data:`SECTIONS`, :func:`sections_named`).

    Returns
    -------
    dict
        ``{"results": {name: number}, "units": {...}, "notes": {...}, "skipped": [...],
        "meta": {...}}``; every result is a positive finite number, and ``skipped`` names
        the measurements of :data:`UNITS` not made (their reason is in the notes).
    """
    import numba

    import palpate

    cfg = QUICK if quick else FULL
    results: dict[str, float] = {}
    notes: dict[str, str] = {}
    t0 = time.perf_counter()
    load_before, mj_before = _load(), mj_step_reference_us()
    for section in sections:
        if status is not None:
            status(section_name(section).replace("-", " "))
        section(cfg, results, notes)
    load_after, mj_after = _load(), mj_step_reference_us()
    results["machine.mj_step_us"] = float(np.median([mj_before, mj_after]))
    notes["machine"] = ("mj_step of bench.REFERENCE_MJCF (a 4-joint arm and a falling box), "
                        "the mean of its times before and after the measurements: the "
                        "machine-speed reference of this report's numbers")
    bad = {k: v for k, v in results.items() if not (math.isfinite(v) and v > 0)}
    if bad:
        raise RuntimeError(f"benchmark produced non-positive or non-finite values: {bad}")
    meta = {
        "palpate_version": palpate.__version__,
        "python": platform.python_version(),
        "numba": numba.__version__,
        "numpy": np.__version__,
        "machine": platform.machine(),
        "processor": platform.processor() or platform.machine(),
        "cpus": os.cpu_count(),
        "host": machine(),
        "load_before": load_before,
        "load_after": load_after,
        "mj_step_us_before": mj_before,
        "mj_step_us_after": mj_after,
        "quick": quick,
        "sections": [section_name(f) for f in sections],
        "config": cfg.__dict__,
        "total_s": time.perf_counter() - t0,
        "date": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
    }
    return {"results": results, "units": {k: UNITS.get(k, "") for k in results},
            "notes": notes, "skipped": [k for k in UNITS if k not in results], "meta": meta}


def cmd_bench(args) -> int:
    """``palpate bench [--json FILE] [--quick] [--only SECTIONS]``: print a table, optionally
    write JSON."""
    from rich.console import Console
    from rich.table import Table

    from palpate.commands import check_file

    sections = sections_named(args.only)
    if args.json:  # before the minutes of benchmarking, not after
        check_file(args.json, "--json")
    console = Console(stderr=True)
    with console.status("benchmarking") as spinner:
        report = run_bench(args.quick, status=lambda s: spinner.update(f"benchmarking: {s}"),
                           sections=sections)
    table = Table(title=f"palpate bench{' --quick' if args.quick else ''}")
    table.add_column("measurement")
    table.add_column("value", justify="right")
    table.add_column("unit")
    for key, value in report["results"].items():
        table.add_row(key, f"{value:.4g}", report["units"][key])
    Console().print(table)
    for key, text in report["notes"].items():
        print(f"  {key}: {text}")
    print(machine_line(report["meta"]))
    if args.json:
        from palpate.run import write_json_atomic

        write_json_atomic(Path(args.json), report)
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":  # pragma: no cover
    print(json.dumps(run_bench("--quick" in sys.argv)["results"], indent=2))
