"""Scenario files: typed, validated once at the edge (pydantic), every default here.

A scenario is a TOML file whose tables mirror these models; unknown keys are rejected.
Built-in scenarios live in ``palpate/scenarios/builtin/*.toml`` and only state what differs
from the defaults below.

Every value that reaches the run is bounded here, so that no scenario ends in a traceback:
numbers are finite (no NaN, no ±inf), counts that size arrays or loops have a ceiling
(:data:`MAX_SAMPLES` samples, :data:`MAX_SUBSTEPS` plant steps per sample,
:data:`MAX_OBSERVER_ORDER`, :data:`MAX_SEED`) and the metric window after ``settle_time_s``
holds at least one sample. Checks that need the robot or the surface (lengths of per-joint
values, the start pose, the planned path) are in :mod:`palpate.scenarios.build`.
"""

from __future__ import annotations

import math
from typing import Annotated, Literal

from pydantic import (
    Field,
    create_model,
    field_validator,
    model_validator,
)

from palpate import sim
from palpate.control.phases import ContactSpec
from palpate.control.supervisor import SupervisorSpec
from palpate.explore.spec import ExploreSpec
from palpate.palpation import InclusionSpec, compose_surface
from palpate.sim.faults import FaultSpec, check_windows
from palpate.specs import (  # noqa: F401 (MAX_SUBSTEPS, UNION_TAGS: part of this API)
    MAX_SUBSTEPS,
    UNION_TAGS,
    NonNegativeFloat,
    PositiveFloat,
    Strict,
)
from palpate.specs import number_or_list as _number_or_list
from palpate.surfaces.kinds.cylinder import CircleSpec
from palpate.surfaces.registry import SurfaceSpec

MAX_SAMPLES = 10**8
"""Most control samples in a run (``task.duration / controller.T``): the run allocates its
noise and log arrays for every sample up front."""

MAX_SEED = 2**63 - 1
"""Largest ``seed``: a signed 64-bit integer, as NetCDF attributes and table columns store it
(sweeps derive their run seeds below it)."""

MAX_OBSERVER_ORDER = 10
"""Highest Taylor order ``observer.p`` of the GPI observer (the paper uses 2)."""

Segment = tuple[float, float, float, float]


class RobotSpec(Strict):
    """Which robot: a built-in name, or a URDF with its tip frame and task coordinates."""

    name: str = "crs-a465-planar"
    urdf: str | None = None
    tip_frame: str = "tip"
    task: tuple[str, ...] = ()


class RowSpec(Strict):
    """How one task coordinate is planned (see :mod:`palpate.control.planner`).

    ``quintic``: piecewise rest-to-rest quintic segments ``[t0, t1, v0, v1]``; ``hold``: the
    start value; ``solved``: from eq. (28); ``normal``: turned with the estimated normal;
    ``circle_cos`` / ``circle_sin``: ``center + radius·cos/sin(angle(t))`` with ``angle`` the
    quintic segments (in rad).
    """

    type: Literal["quintic", "hold", "solved", "normal", "circle_cos", "circle_sin"] = "hold"
    segments: tuple[Segment, ...] = ()
    center: float = 0.0
    radius: float = 0.0

    @model_validator(mode="after")
    def _segments_present(self):
        needs = self.type in ("quintic", "circle_cos", "circle_sin")
        if needs and not self.segments:
            raise ValueError(f"type {self.type!r} needs at least one segment [t0, t1, v0, v1]")
        for s in self.segments:
            if not s[1] > s[0]:
                raise ValueError(f"segment {list(s)}: t1 must be > t0")
        return self


class TaskSpec(Strict):
    """The task: start pose, row profiles, desired force and initial normal guess.

    ``start`` is a pose on the surface (or projected onto it with ``project_start``);
    ``start_distance`` [m] moves the actual start off the surface along the true outward
    normal there, into free space (0: the run starts in contact).
    """

    duration: PositiveFloat = 25.0
    # what task.duration counts: "start", the run from its first sample; "touch", the task
    # clock, which starts at the touch (the path and λ_d are timed on it): the run ends when
    # its path has run task.duration, however long the approach took (robust start-up only)
    duration_from: Literal["start", "touch"] = "start"
    start: tuple[float, ...] = ()
    project_start: bool = False
    start_distance: NonNegativeFloat = 0.0
    start_hint: tuple[float, ...] | None = None
    rows: dict[str, RowSpec] = Field(default_factory=dict)
    force: tuple[Segment, ...] = ((0.0, 1.0, 10.0, 10.0),)
    initial_normal: tuple[float, ...] | None = None
    initial_normal_rotation_deg: float = 0.0
    initial_normal_plane: tuple[str, str] = ("x", "y")

    @field_validator("force")
    @classmethod
    def _force_not_negative(cls, segs):
        if not segs:
            raise ValueError("at least one segment [t0, t1, v0, v1] is needed")
        for s in segs:
            if not (s[2] >= 0 and s[3] >= 0):
                raise ValueError(
                    f"segment {list(s)}: the desired force must stay >= 0 N on its whole "
                    "profile")
            if not s[1] > s[0]:
                raise ValueError(f"segment {list(s)}: t1 must be > t0")
        return segs


class SpatialSpec(Strict):
    """A spatial arm's tool pose (used when the robot's task is its tool position, n ≥ 6;
    see :mod:`palpate.control.spatial` and ``docs/spatial.md``).

    ``orientation``: ``"normal"`` aligns the tool axis with ``−Ĵ_φx`` (turned with time
    constant ``turn_time_s``; the start pose is aligned with the initial guess),
    ``"hold"`` keeps the start's tool rotation. ``tool_axis`` is the axis in the tool frame.
    ``posture_gain`` [1/s] pulls a 7-joint arm toward its start posture in the null space.
    ``ik_damping`` (μ₀) and ``ik_manipulability`` (w₀) set the damped least squares: no
    damping above ``√det(J Jᵀ) = w₀``.
    """

    orientation: Literal["normal", "hold"] = "normal"
    turn_time_s: PositiveFloat = 0.1
    tool_axis: tuple[float, float, float] = (0.0, 0.0, 1.0)
    posture_gain: NonNegativeFloat = 1.0
    ik_damping: NonNegativeFloat = 0.05
    ik_manipulability: NonNegativeFloat = 1e-3

    @field_validator("tool_axis")
    @classmethod
    def _unit_axis(cls, axis):
        if not sum(a * a for a in axis) > 0:
            raise ValueError("must be a non-zero vector")
        return axis


FRICTION_WITH_ROBUST_START = False
"""Whether an unset ``observer.friction`` turns the friction-aware observer on with the
robust start-up (issue 22). Off: paper-experiment's frictionless robust run ends at 16.4°
with it against the paper estimator's 9.8°, and not every rigid frictionless scenario was
compared yet (docs/friction.md)."""


class ObserverSpec(Strict):
    """GPI observer (16)-(21): Taylor order and poles (one value = all equal).

    ``friction = true`` turns on the friction-aware observer
    (:mod:`palpate.control.friction`, ``docs/friction.md``); the ``friction_*`` and
    ``joint_*`` keys are its settings and need it: the sliding speed [m/s], the time
    constants [s] of the tool velocity's low-pass, of μ̂'s least squares and of the decay
    at rest, the time [s] from which μ̂ learns, μ̂'s bound, the joints' Coulomb [N m] and
    extra viscous [N m s/rad] friction (one value per joint, or one for all) and the speed
    [rad/s] that smooths sign(q̂2).
    """

    p: Annotated[int, Field(ge=1, le=MAX_OBSERVER_ORDER)] = 2
    poles: _number_or_list(float) = -50.0
    # None: on with the robust start-up and the paper's controller (Scenario.friction_observer)
    friction: bool | None = None
    friction_speed: PositiveFloat = 1e-3
    friction_filter_s: PositiveFloat = 0.03
    friction_memory_s: PositiveFloat = 10.0
    friction_rest_s: PositiveFloat = 5.0
    friction_after_s: NonNegativeFloat = 0.5
    friction_mu_max: Annotated[float, Field(gt=0, le=2)] = 1.0
    # the rate [1/s] at which the estimate's component along the sliding motion goes (0: off)
    friction_motion_rate: NonNegativeFloat = 10.0
    # None: the Coulomb friction of controller.model_file (palpate identify), else none
    joint_coulomb: _number_or_list(NonNegativeFloat) | None = None
    joint_viscous: _number_or_list(NonNegativeFloat) = 0.0
    joint_coulomb_speed: PositiveFloat = 0.01

    def check_settings_need_it(self, on: bool, where: str = "") -> None:
        """The ``friction_*`` and ``joint_*`` keys are an error with the observer ``on``
        false (``where`` prefixes the message)."""
        if on:
            return
        fields = type(self).model_fields
        changed = sorted(k for k in fields if k.startswith(("friction_", "joint_"))
                         and getattr(self, k) != fields[k].default)
        if changed:
            raise ValueError(f"{where}{', '.join(changed)} set with friction = false; "
                             "allowed: these keys only with observer.friction = true")

    @model_validator(mode="after")
    def _friction_keys_need_it(self):
        if self.friction is False:  # unset: decided with the start-up (Scenario)
            self.check_settings_need_it(False)
        return self


class ControllerSpec(Strict):
    """Control law (29)-(34), estimator (24) and filter (27) settings."""

    T: PositiveFloat = 1e-3
    Kp: tuple[PositiveFloat, ...] = (4000.0, 4000.0, 200.0)
    Kv: tuple[PositiveFloat, ...] = (100.0, 100.0, 10.0)
    Ki: tuple[PositiveFloat, ...] = (100.0, 100.0, 100.0)
    kFi: Annotated[float, Field(ge=0)] = 2.0
    gamma: Annotated[float, Field(ge=0)] = 0.6
    eps: PositiveFloat = 1e-4
    eta: PositiveFloat = 500.0
    estimator: Literal["projected", "lowpass"] = "projected"
    # None: the signed estimate with the robust start-up, (23) with the paper's
    signed_force: bool | None = None
    free_motion: bool = False
    # add the model's gravity torque ĝ(q1) to (29); None: on for a spatial arm (only there)
    gravity_compensation: bool | None = None
    # "paper": contact at t0, cold observer, one phase; "robust": palpate's contact phases
    startup: Literal["paper", "robust"] = "robust"
    # where the plan and the warm-up start: "reading" re-bases them on the first valid
    # joint reading (a start off the planned pose is safe), "plan" at the planned start
    # pose q0; None: "reading" with the robust start-up, "plan" with the paper's
    start_from: Literal["reading", "plan"] | None = None
    # a model file (palpate identify's model.json): the controller's model instead of the
    # robot's nominal one perturbed by model_error
    model_file: str | None = None
    # the paper's controller, or a baseline of palpate.control.baselines ([baseline] table)
    kind: Literal["paper", "oracle", "momentum", "admittance"] = "paper"
    # issue 23: the force integral (34) scheduled on the online stiffness estimate k̂
    # (palpate.control.stiffness); needs the robust start-up. Off unless asked: on by default
    # it slowed MuJoCo's soft contacts below 1e4 N/m (k̂ passes as identified at 183 N/m on
    # the CRS arm's 1e3) and delayed touch-tapping's touches past its last retreat
    stiffness_adaptation: bool = False
    # the stiffness [N/m] the scenario's k_Fi holds on; below it (34)'s rate scales down
    stiffness_reference: PositiveFloat = 3e4
    # after its learning window k̂ is "hold": held; "plane": it follows the stiffness field
    # of a flat face along the path (palpate.control.stiffness.field_estimate)
    stiffness_field: Literal["hold", "plane"] = "hold"

    @property
    def adapts_stiffness(self) -> bool:
        """Whether the stiffness stage runs (``stiffness_adaptation``)."""
        return self.stiffness_adaptation

    @property
    def rebased(self) -> bool:
        """Whether the controller re-bases its start on the first reading (``start_from``)."""
        if self.start_from is None:
            return self.startup == "robust"
        return self.start_from == "reading"

    @property
    def signed(self) -> bool:
        """Whether the force loop reads the signed estimate ``Ĵ_φx f̂`` instead of (23)."""
        return self.startup == "robust" if self.signed_force is None else self.signed_force


class BaselineSpec(Strict):
    """Settings of the baseline controllers (``controller.kind``, see
    :mod:`palpate.control.baselines` and ``docs/baselines.md``) and their extra sensors
    (:mod:`palpate.sim.ftsensor`); not read with ``controller.kind = "paper"``.

    ``ft_noise_std_N``: the wrist F/T sensor's noise per axis [N] (None: 0.05 N on the
    Geomagic Touch, 0.2 N on any other robot); ``ft_cutoff_hz``: its first-order filter.
    ``momentum_gain``: ``K_O`` of the momentum observer [1/s] (None: the magnitude of the
    slowest observer pole, the GPI observer's bandwidth). ``admittance_bandwidth``: ``ω_a``
    [rad/s], the force loop's bandwidth on a rigid surface; ``admittance_min_force_N``: the
    measured force below which its direction is held (None: 25 % of the largest desired
    force).
    """

    ft_noise_std_N: NonNegativeFloat | None = None
    ft_cutoff_hz: PositiveFloat = 100.0
    momentum_gain: PositiveFloat | None = None
    admittance_bandwidth: PositiveFloat = 10.0
    admittance_min_force_N: NonNegativeFloat | None = None


class PlantBase(Strict):
    """The keys of ``[plant]`` that every plant reads (with the loop and the drive)."""

    # a name of the plant registry (palpate.sim.PLANTS), checked when the scenario is built
    type: str = "rigid"
    # "free": the tool may leave the surface and come back (palpate's default; the paper's
    # scenarios set "stop": the paper assumes contact throughout)
    on_separation: Literal["stop", "free"] = "free"
    saturate: bool = True
    max_saturation_s: PositiveFloat = 0.5
    # the robot's torque interface (palpate.sim.drive): "franka" compensates gravity itself
    drive: Literal["direct", "franka"] = "direct"
    # the plant starts this far from the planned start pose q0 [rad], one value per joint
    # or one for all; the controller is not told (controller.start_from)
    start_offset_rad: _number_or_list(float) = 0.0
    # Coulomb friction μ at the tool (sim/coulomb.py on the rigid plant, the contact's μ on
    # MuJoCo); None: the plant's own default (0 on the rigid plant, plant.mujoco.friction)
    friction: Annotated[float, Field(ge=0, le=10.0)] | None = None

    @model_validator(mode="after")
    def _one_friction_key(self):
        mujoco = getattr(self, "mujoco", None)
        if self.friction is not None and mujoco is not None \
                and "friction" in mujoco.model_fields_set:
            raise ValueError("plant.friction and plant.mujoco.friction both set; allowed: "
                             "one of them (plant.friction sets MuJoCo's too)")
        return self

    def coulomb(self) -> float:
        """The tool's Coulomb μ on this plant (``friction``, else the plant's default:
        :func:`palpate.sim.contact_friction`)."""
        return sim.contact_friction(self)


def plant_spec() -> type[PlantBase]:
    """The model of ``[plant]``: the shared keys of :class:`PlantBase` and the knobs of
    every plant registered in :data:`palpate.sim.PLANTS` (:func:`palpate.sim.knob_fields`),
    as :data:`palpate.surfaces.registry.SurfaceSpec` is derived from the surface kinds."""
    return create_model("PlantSpec", __base__=PlantBase, __module__=__name__,
                        __doc__="The simulated plant (see :func:`plant_spec`).",
                        **sim.knob_fields())


PlantSpec = plant_spec()


class SensorSpec(Strict):
    """Encoder resolution [rad, driver units], noise std [rad], delay [samples], adapter."""

    resolution: _number_or_list(NonNegativeFloat) = 0.0
    noise_std: _number_or_list(NonNegativeFloat) = 0.0
    delay: Annotated[int, Field(ge=0, le=1)] = 0
    adapter: Literal["identity", "openhaptics"] = "identity"


class ModelErrorSpec(Strict):
    """Controller model error: inertial and friction parameters scaled by ``1 + U(−e, e)``."""

    scale: Annotated[float, Field(ge=0, lt=1)] = 0.0


def _line_s(length: float, speed: float, accel_time: float) -> float:
    """How long a rest-to-rest line of the contact phases takes
    (:func:`palpate.control.phases.line_progress`) [s]."""
    if accel_time <= 0.0:
        return length / speed
    return length / min(speed, length / accel_time) + accel_time


def approach_budget_s(k: ContactSpec) -> float:
    """The longest a start in free space takes to its touch [s]: the warm-up, the first
    approach line to its end (``approach_max_distance``) and, per search angle, the return
    and the next line. A run with ``task.duration_from = "touch"`` is allocated that much
    beyond ``task.duration``; a lift-off's re-approach is not counted (the task clock stops
    during it, and the run ends at the allocation)."""
    back = 3.0 * k.approach_speed if k.search_return_speed is None else k.search_return_speed
    line = _line_s(k.approach_max_distance, k.approach_speed, k.accel_time_s)
    search = _line_s(k.approach_max_distance, back, k.accel_time_s) + line
    return k.warmup_s + line + len(k.search_angles_deg) * search


class Scenario(Strict):
    """A complete, reproducible run (the seed is part of it).

    ``surface`` is one of the registered kinds' spec models, chosen by its ``type``
    (:data:`palpate.surfaces.registry.SurfaceSpec`). ``faults`` is the array of tables
    ``[[faults]]`` of injected sensor and world faults (:class:`palpate.sim.faults.FaultSpec`);
    ``supervisor`` is the safety supervisor's table
    (:class:`palpate.control.supervisor.SupervisorSpec`); ``contact`` the robust start-up's
    contact phases (:class:`palpate.control.phases.ContactSpec`); ``baseline`` the baseline
    controllers' settings (:class:`BaselineSpec`).
    """

    name: str = "custom"
    description: str = ""
    seed: Annotated[int, Field(ge=0, le=MAX_SEED)] = 0
    settle_time_s: Annotated[float, Field(ge=0)] = 2.0
    robot: RobotSpec = Field(default_factory=RobotSpec)
    surface: SurfaceSpec = Field(
        default_factory=lambda: CircleSpec(center=(0.15, 0.0), radius=0.1))
    task: TaskSpec = Field(default_factory=TaskSpec)
    observer: ObserverSpec = Field(default_factory=ObserverSpec)
    controller: ControllerSpec = Field(default_factory=ControllerSpec)
    plant: PlantSpec = Field(default_factory=PlantSpec)
    sensor: SensorSpec = Field(default_factory=SensorSpec)
    supervisor: SupervisorSpec = Field(default_factory=SupervisorSpec)
    model_error: ModelErrorSpec = Field(default_factory=ModelErrorSpec)
    contact: ContactSpec = Field(default_factory=ContactSpec)
    spatial: SpatialSpec = Field(default_factory=SpatialSpec)
    baseline: BaselineSpec = Field(default_factory=BaselineSpec)
    faults: tuple[FaultSpec, ...] = ()
    # a stiffer inclusion in a flat face's stiffness field (palpate.palpation); it sets
    # surface.stiffness from the seed
    inclusion: InclusionSpec | None = None

    @model_validator(mode="before")
    @classmethod
    def _inclusion_stiffness(cls, raw):
        return compose_surface(raw)

    # palpate explore's knowledge and probes (palpate.explore.spec); None: not explorable
    explore: ExploreSpec | None = None

    @property
    def friction_observer(self) -> bool:
        """Whether the friction-aware observer runs: ``observer.friction``; unset, on with
        the robust start-up and the paper's controller when
        :data:`FRICTION_WITH_ROBUST_START` (``docs/friction.md``)."""
        if self.observer.friction is not None:
            return self.observer.friction
        return (FRICTION_WITH_ROBUST_START and self.controller.startup == "robust"
                and self.controller.kind == "paper")

    @model_validator(mode="after")
    def _friction_settings(self):
        if self.observer.friction is None:
            self.observer.check_settings_need_it(self.friction_observer, "observer: ")
        return self

    @property
    def n_samples(self) -> int:
        """Control samples allocated for the run, ``task.duration / controller.T``
        (validated whole); with ``task.duration_from = "touch"`` plus those of the longest
        approach (:func:`approach_budget_s`), after which the run ends wherever its task
        clock is."""
        extra = approach_budget_s(self.contact) if self.task.duration_from == "touch" else 0.0
        return round(self.task.duration / self.controller.T) + math.ceil(
            extra / self.controller.T)

    @property
    def task_samples(self) -> int:
        """Samples of task clock after which the run ends (``task.duration_from =
        "touch"``), 0: the run ends at its last sample only."""
        if self.task.duration_from != "touch":
            return 0
        return round(self.task.duration / self.controller.T)

    @model_validator(mode="after")
    def _sample_counts(self):
        duration, T = self.task.duration, self.controller.T
        ratio = duration / T
        if not ratio <= MAX_SAMPLES:
            raise ValueError(
                f"task.duration / controller.T = {duration:g} s / {T:g} s = {ratio:.4g} "
                f"samples; allowed: 1 to {MAX_SAMPLES:.0e} samples")
        n = round(ratio)
        if n < 1 or abs(n * T - duration) > 1e-9 * duration:
            raise ValueError(
                f"task.duration = {duration} s must be a whole number (>= 1) of samples of "
                f"controller.T = {T} s")
        last = (n - 1) * T  # the time of the last sample, as the loop computes it
        if not self.settle_time_s <= last:
            raise ValueError(
                f"settle_time_s = {self.settle_time_s} s leaves no sample to compute the "
                f"metrics on; allowed: 0 to {last:.12g} s (the last sample of task.duration = "
                f"{duration} s at controller.T = {T} s)")
        if self.task.duration_from == "touch" and self.controller.startup != "robust":
            raise ValueError("task.duration_from = 'touch' needs controller.startup = "
                             "'robust' (the paper's start-up has no touch to count from)")
        if not self.n_samples <= MAX_SAMPLES:
            raise ValueError(f"task.duration plus the longest approach, {self.n_samples:.4g} "
                             f"samples; allowed: 1 to {MAX_SAMPLES:.0e} samples")
        if self.controller.startup == "paper":
            for seg in self.task.force:
                if not (seg[2] > 0 and seg[3] > 0):
                    raise ValueError(
                        f"task.force: segment {list(seg)} reaches 0 N; allowed with "
                        "controller.startup = 'paper': > 0 N on the whole profile (the paper "
                        "assumes contact throughout; 'robust' plans contact phases from λ_d)")
        sim.check_period(self.plant, T)
        check_windows(self.faults, T, n)
        return self
