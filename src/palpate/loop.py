"""The one closed loop: plant -> sensor -> supervisor and controller -> plant, per sample.

::

        ┌──────── ground truth (q, q̇, λ, φ, n, x, impulse): log and metrics only ──────┐
        │                                                                            v
   u_k ─┴─> [plant.advance: u held over T] ─q(t_k+1)─> [sensor, faults] ─y_k+1─> [supervisor
    ^                                                                         + controller]
    └──────────── u.tau, u.brake ← the supervisor, u.f_ext ← faults ─────────────────┘

``t_k = k · T``. The plant's input is one :class:`~palpate.sim.inputs.PlantInput` ``u``,
updated in place every sample: the command ``u.tau`` (a copy of the controller's
``τ_k``), the brakes ``u.brake`` and the world's force on the tool ``u.f_ext`` (the
``external_pull`` faults, :func:`palpate.sim.faults.pull_into`). Reading faults
(:func:`palpate.sim.faults.reading_faults_into`) act on ``y_k`` between the sensor and
the controller. :func:`run_samples` is written once for every plant: the plant is reached
through :func:`palpate.sim.advance` and :func:`palpate.sim.truth_into`, which dispatch on
the plant model's type. For a compiled plant (the rigid one) the loop is compiled with it
into one kernel; for a Python plant (MuJoCo, stepped from Python) the same source runs
interpreted (``run_samples.py_func``) and calls the same compiled sensor, controller, log
and health kernels. :func:`simulate` picks which; ``palpate run``, ``sweep`` and ``bench``
all go through it.

The controller's step receives the time and the reading ``y`` only, through the safety
supervisor (:func:`palpate.control.supervisor.supervised_step_into`), which writes the
plant's input ``u`` (:class:`~palpate.sim.inputs.PlantInput`); the plant's
:class:`~palpate.sim.truth.Truth` goes to :func:`record` and the health check alone. A
baseline controller (:mod:`palpate.control.baselines`) also reads the extra sensors'
:class:`~palpate.sim.ftsensor.Readings` (a wrist F/T sensor, a measured velocity, the
oracle's known normal), which :func:`palpate.sim.ftsensor.measure_into` makes from the
truth before the supervised step, for those runs only (``aux`` an ``AuxParams``; for the
others it compiles to nothing).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from palpate import sim
from palpate._jit import fused, inplace
from palpate.control import registry, supervisor
from palpate.control.friction import mu_estimate
from palpate.control.stiffness import k_estimate
from palpate.control.supervisor import stop_status, supervised_step_into
from palpate.pair import Pair
from palpate.sim import drive, faults, ftsensor, sensor
from palpate.sim.drive import drive_into
from palpate.sim.faults import pull_into, reading_faults_into
from palpate.sim.ftsensor import Readings, allocate_readings, measure_into
from palpate.sim.inputs import PlantInput, allocate_input, torque_limits
from palpate.sim.sensor import sense_into
from palpate.sim.truth import Truth, allocate_truth
from palpate.status import Status

IK_FAIL_RESIDUAL = 1e-6


class LoopParams(NamedTuple):
    """What the loop itself needs: the sample period and the health limits."""

    T: float  # sample period [s]
    torque_limit: np.ndarray  # (n,) [N m]: a command at it counts as saturated
    velocity_limit: np.ndarray  # (n,) [rad/s]: 10x is a runaway
    max_saturation_s: float  # longest time at a torque limit [s]
    # the run ends once the controller's task clock has run this many samples
    # (task.duration_from = "touch"); 0: at the log's last sample only
    task_samples: int


class Log(NamedTuple):
    """Preallocated time series, one row per control sample."""

    t: np.ndarray  # (K,)
    q: np.ndarray  # (K, n) true
    qd: np.ndarray  # (K, n) true
    y: np.ndarray  # (K, n) reading (after the reading faults: what the controller saw)
    tau: np.ndarray  # (K, n) torque command that reached the plant (u.tau)
    lam: np.ndarray  # (K,) true contact force of the sample (see the plant's advance)
    phi: np.ndarray  # (K,) constraint value
    normal: np.ndarray  # (K, m) true J_φx in task coordinates (m = n, or 3: a spatial arm)
    lam_hat: np.ndarray  # (K,)
    lam_d: np.ndarray  # (K,)
    J_hat: np.ndarray  # (K, m)
    qd_hat: np.ndarray  # (K, n)
    x: np.ndarray  # (K, m) true task coordinates
    x_d: np.ndarray  # (K, m)
    q_d: np.ndarray  # (K, n)
    phase: np.ndarray  # (K,) the controller's contact phase (palpate.control.phases)
    impulse: np.ndarray  # (K,) contact impulse of the sample [N s] (see the plant's advance)
    stop: np.ndarray  # (K,) int64: the supervisor's safe-stop reason (a Status code), 0: none
    brake: np.ndarray  # (K,) int64: 1 when the brakes were engaged over the sample
    held: np.ndarray  # (K,) int64: 1 when the supervisor replaced the reading by the last valid
    mu_hat: np.ndarray  # (K,) μ̂ of the friction-aware observer (NaN without it)
    k_hat: np.ndarray  # (K,) k̂ of the stiffness stage [N/m] (NaN without it, or out of contact)


def allocate_log(n_samples: int, n: int, m: int | None = None) -> Log:
    """NaN-filled log arrays for ``n`` joints and ``m`` task coordinates (``n`` by default),
    −1 in the integer series (unreached samples stand out)."""
    m = n if m is None else m
    vec = lambda: np.full(n_samples, np.nan)  # noqa: E731
    mat = lambda: np.full((n_samples, n), np.nan)  # noqa: E731
    task = lambda: np.full((n_samples, m), np.nan)  # noqa: E731
    code = lambda: np.full(n_samples, -1, dtype=np.int64)  # noqa: E731
    return Log(vec(), mat(), mat(), mat(), mat(), vec(), vec(), task(), vec(), vec(), task(),
               mat(), task(), task(), mat(), vec(), vec(), code(), code(), code(), vec(), vec())


def truncate(log: Log, k: int) -> Log:
    """The first ``k`` samples of every series."""
    return Log(*(a[:k] for a in log))


@fused
def record(log, k, t, truth, y, B, SB, u, n):
    """Write sample ``k`` into the log (the controller's signals from its buffers ``B``, the
    supervisor's from ``SB`` and the plant input ``u``)."""
    log.t[k] = t
    log.stop[k] = SB.reason[0]
    log.brake[k] = u.brake[0]
    log.held[k] = SB.held[0]
    log.lam[k] = truth.lam[0]
    log.phi[k] = truth.phi[0]
    log.impulse[k] = truth.impulse[0]
    log.lam_hat[k] = B.lam_hat[0]
    log.lam_d[k] = B.lam_d[0]
    log.phase[k] = B.phase.phase[0]
    log.mu_hat[k] = mu_estimate(B.friction)  # NaN without the friction stage
    log.k_hat[k] = k_estimate(B.stiffness)  # NaN without the stiffness stage
    for i in range(n):
        log.q[k, i] = truth.q[i]
        log.qd[k, i] = truth.qd[i]
        log.y[k, i] = y[i]
        log.tau[k, i] = u.tau[i]
        log.qd_hat[k, i] = B.xhat[1, i]
        log.q_d[k, i] = B.q_d[i]
    for i in range(truth.x.shape[0]):
        log.normal[k, i] = truth.normal[i]
        log.J_hat[k, i] = B.J_hat[i]
        log.x[k, i] = truth.x[i]
        log.x_d[k, i] = B.x_d[i]


@fused
def _all_finite(v, n):
    """``np.all(np.isfinite(v[:n]))`` without the temporary."""
    for i in range(n):
        if not np.isfinite(v[i]):
            return False
    return True


@fused
def health(L, tau, qd, ik_residual, saturated_for, n):
    """Status of one sample and the updated time spent at the torque limit."""
    if not (_all_finite(tau, n) and _all_finite(qd, n)):
        return Status.NOT_FINITE, saturated_for
    for i in range(n):
        if abs(qd[i]) > 10.0 * L.velocity_limit[i]:
            return Status.RUNAWAY, saturated_for
    if not ik_residual < IK_FAIL_RESIDUAL:
        return Status.IK_FAILED, saturated_for
    at_limit = False
    for i in range(n):
        if abs(tau[i]) >= L.torque_limit[i]:
            at_limit = True
    if at_limit:
        saturated_for += L.T
        if saturated_for > L.max_saturation_s:
            return Status.SATURATED, saturated_for
    else:
        saturated_for = 0.0
    return Status.OK, saturated_for


class Signals(NamedTuple):
    """The wires between the blocks, one sample's worth, written in place."""

    truth: Truth  # the plant's ground truth at t_k (log, metrics and the extra sensors)
    y: np.ndarray  # (n,) the reading y_k the controller gets (after the reading faults)
    u: PlantInput  # the plant's input u_k
    r: Readings  # the extra sensors' readings (a baseline's F/T, velocity, normal)


class LoopArgs(NamedTuple):
    """The arguments of :func:`run_samples`: the loop's own pair ``(LoopParams,
    Signals)``, then one :class:`~palpate.pair.Pair` per block, then the log."""

    L: Pair
    plant: Pair
    sensor: Pair
    ctrl: Pair
    sup: Pair
    drive: Pair
    faults: Pair
    aux: Pair
    log: Log


@inplace
def run_samples(L, plant, sensor, ctrl, sup, drive, faults, aux, log):
    """The closed loop for ``len(log.t)`` samples; returns ``(status, samples_done)``.

    Each block is a :class:`~palpate.pair.Pair` ``(params, data)`` made by its module
    (:func:`loop_arguments`); ``L`` is the loop's own, its parameters and the
    :class:`Signals` between the blocks.

    Per sample: the plant's truth at ``t_k``, the reading ``y_k`` (sensor, then the reading
    faults), the supervised controller's plant input ``u_k`` (``u.tau``, ``u.brake``; then
    ``u.f_ext`` from the external-pull faults; then ``u.tau`` through the robot's torque
    interface, :func:`palpate.sim.drive.drive_into`, at the reading the controller used),
    the health check, the plant's advance to ``t_{k+1}`` with ``u_k`` held, the log row.
    For a baseline controller with extra sensors (``aux.params`` an ``AuxParams``) their
    readings ``r`` are made from the truth at ``t_k`` after the joint reading
    (:mod:`palpate.sim.ftsensor`, noise ``aux.data.noise[k]``).
    The first status other than OK ends the run (its sample is logged), and so does the
    sample where the supervisor's safe stop engaged the brakes. Once a safe stop began, the
    run ends with its reason (:func:`stop_status`). With ``L.params.task_samples`` (a
    scenario's ``task.duration_from = "touch"``) the run also ends at the sample where the
    controller's task clock has run that many samples: its path is over.

    The blocks' kernels are inlined (:data:`palpate._jit.linked`), so unpacking the pairs
    costs nothing: the compiled loop reads the same fields as when each was an argument.
    """
    P = L.params
    truth, y, u, r = L.data.truth, L.data.y, L.data.u, L.data.r
    model, plant_data = plant.params, plant.data
    held, noise = sensor.data.held, sensor.data.noise
    W, B = ctrl.data.work, ctrl.data.buffers
    SB = sup.data
    n = y.shape[0]
    faulty = faults.params.kind.shape[0] > 0  # (interpreted, for MuJoCo: no kernel calls)
    saturated_for = 0.0
    for k in range(log.t.shape[0]):
        t = k * P.T
        sim.truth_into(model, plant_data, truth)
        sense_into(sensor.params, held, truth.q, noise[k], y, n)
        measure_into(aux.params, aux.data.state, sensor.params, truth, noise[k],
                     aux.data.noise, k, r, n)
        if faulty:
            reading_faults_into(faults.params, faults.data, k, truth, y, n)
        braked = supervised_step_into(ctrl.params, W, B, sup.params, SB, t, y, u, r)
        if faulty:
            pull_into(faults.params, k, u.f_ext)
        drive_into(drive.params, drive.data, SB.y_valid, truth.q, u, n)  # nothing if direct
        status, saturated_for = health(P, u.tau, truth.qd, B.ik_residual[0], saturated_for, n)
        if status == Status.OK:
            status = sim.advance(model, plant_data, u, truth)
        record(log, k, t, truth, y, B, SB, u, n)
        if status != Status.OK or braked != Status.OK:
            return stop_status(SB, status), k + 1
        if P.task_samples > 0 and B.phase.task_k[0] >= P.task_samples:  # the path has run
            return stop_status(SB, Status.OK), k + 1
    return stop_status(SB, Status.OK), log.t.shape[0]


def loop_params(built) -> LoopParams:
    """The :class:`LoopParams` of a built scenario."""
    sc = built.scenario
    return LoopParams(T=float(sc.controller.T),
                      torque_limit=torque_limits(built.robot, sc.plant.saturate),
                      velocity_limit=built.robot.velocity_limits,
                      max_saturation_s=float(sc.plant.max_saturation_s),
                      task_samples=sc.task_samples)


def simulate(built, plant: str, runner=None, parallel_compile: bool = False
             ) -> tuple[Status, Log]:
    """Run the closed loop of a built scenario on the named plant.

    ``runner`` is :func:`run_samples` compiled (default for a compiled plant), its
    ``py_func`` (default otherwise) or its uncompiled reference
    (``palpate.reference.pure(run_samples)``, for the benchmarks). With
    ``parallel_compile`` (``palpate run``), a compiled loop that is not in the cache yet
    has its plant compiled in a forked process beside its controller
    (:func:`compile_on_two_cores`). Returns the status and the log truncated to the
    samples that were run.
    """
    module = sim.plant_module(plant)
    model, data = module.make(built)
    if runner is None:
        runner = run_samples if sim.is_compiled(plant) else run_samples.py_func
    log = allocate_log(built.n_samples, built.robot.n, built.robot.m)
    args = loop_arguments(built, model, data, log)
    if parallel_compile and runner is run_samples:
        compile_on_two_cores(module, args)
    status, done = runner(*args)
    return Status(status), truncate(log, done)


def compile_on_two_cores(plant_module, args: LoopArgs) -> bool:
    """On a cold cache, compile the plant's, the drive's and the supervisor's kernels in a
    forked child while this process compiles the controller's step
    (:func:`palpate._compile_split.compile_beside`), so that :func:`run_samples` then
    finds them in the cache. ``args`` are the loop's
    (:func:`loop_arguments`). Returns False when there was nothing to do or no second
    core."""
    from palpate._compile_split import compile_beside, is_compiled_or_cached
    from palpate.control import registry, supervisor
    from palpate.sim import drive

    if is_compiled_or_cached(run_samples, args):
        return False
    (truth, y, u, r), (model, data) = args.L.data, args.plant
    ctrl, (work, B) = args.ctrl
    entry = registry.CONTROLLERS[type(ctrl)]
    step_args = (ctrl, work, B, 0.0, y, r) if entry.readings else (ctrl, work, B, 0.0, y)
    # the child's share: about as long as the controller's step (measured, docs/design.md)
    beside = [(plant_module.truth_into, (model, data, truth)),
              (plant_module.advance, (model, data, u, truth)),
              *drive.kernels(*args.drive, y, truth.q, u),
              *supervisor.kernels(*args.sup, B, registry.core(work).N, y, u)]
    return compile_beside(beside, [(entry.step, step_args)])


def loop_arguments(built, model, data, log: Log) -> LoopArgs:
    """The arguments of :func:`run_samples` for a built scenario on a plant's ``(model,
    data)``, every buffer fresh: the loop's parameters with a fresh truth, reading, zero
    plant input (brakes released, no external force) and readings, then each block's pair
    as its module makes it, and the log."""
    n, m = built.robot.n, built.robot.m
    signals = Signals(allocate_truth(n, m), np.empty(n), allocate_input(n),
                      allocate_readings(n, m))
    return LoopArgs(Pair(loop_params(built), signals), Pair(model, data), sensor.make(built),
                    registry.make(built), supervisor.make(built), drive.make(built),
                    faults.make(built), ftsensor.make(built), log)
