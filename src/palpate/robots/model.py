"""The robot model interface: one class over the compiled chain kernels."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from palpate.errors import InputError
from palpate.robots import chain
from palpate.robots.chain import ChainParams

TASK_CODES = {"x": 0, "y": 1, "z": 2, "rx": 3, "ry": 4, "rz": 5}
# the task of a spatial arm (n >= 6): the tool position; the planner sets the orientation
SPATIAL_TASK = ("x", "y", "z")

# Closed-form inverse kinematics: (params, x, q_hint) -> q
ClosedFormIK = Callable[[ChainParams, np.ndarray, np.ndarray], np.ndarray]


def _vector(name: str, value, n: int) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.shape != (n,):
        raise InputError(f"{name} must have shape ({n},), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise InputError(f"{name} must be finite, got {arr.tolist()}")
    return arr


@dataclass(frozen=True, eq=False)
class RobotModel:
    """A serial revolute manipulator, with task coordinates of its own dimension or none.

    A model without task coordinates (``task_names == ()``, e.g. the 6- and 7-DoF arms
    ``ur5`` and ``panda``) has the dynamics, the tool-frame kinematics, the 6×n geometric
    Jacobian and its ``J̇q̇``; the task methods (:meth:`forward_kinematics`,
    :meth:`jacobian`, :meth:`jacobian_dot_qd`, :meth:`manipulability`,
    :meth:`inverse_kinematics`) raise :class:`~palpate.errors.InputError` on it.

    Attributes
    ----------
    name : str
        Registry name (``palpate.robots.load(name)``).
    params : ChainParams
        Arrays consumed by the compiled kernels of :mod:`palpate.robots.chain`.
    joint_names, task_names : tuple of str
        Joint names and task coordinate names (``x``, ``y``, ``z``, ``rx``, ``ry``, ``rz``);
        ``task_names`` is empty for a model without task coordinates.
    position_limits : ndarray (n, 2)
        Joint position limits [rad] (reported, not enforced by the plant).
    velocity_limits, torque_limits : ndarray (n,)
        Joint speed [rad/s] and torque [N m] limits; the plant saturates the torque.
    closed_form_ik : callable or None
        Closed-form inverse kinematics with the branch taken from a hint.
    home : ndarray (n,)
        A regular configuration used as the default IK hint.
    provenance : dict
        Parameter name -> where its value comes from (shown by ``palpate robot info``).
    export_limits : ndarray (n, 2) or None
        Position limits [rad] the URDF export writes when the robot's tasks leave the
        published ``position_limits`` (MuJoCo's URDF compiler enforces what it reads);
        ``None``: the published ones.
    """

    name: str
    params: ChainParams
    joint_names: tuple[str, ...]
    task_names: tuple[str, ...]
    position_limits: np.ndarray
    velocity_limits: np.ndarray
    torque_limits: np.ndarray
    home: np.ndarray
    closed_form_ik: ClosedFormIK | None = None
    provenance: dict[str, str] = field(default_factory=dict)
    link_names: tuple[str, ...] = ()
    export_limits: np.ndarray | None = None

    def __post_init__(self) -> None:
        # the kernels its structure allows (a planar arm's: robots/planar.py)
        object.__setattr__(self, "params", chain.specialized(self.params))

    @property
    def n(self) -> int:
        """Number of joints (= task dimension)."""
        return int(self.params.mass.shape[0])

    @property
    def armature(self) -> np.ndarray:
        """Reflected rotor inertia of the joint drives [kg m^2], added to ``diag(H)``."""
        return self.params.armature

    @property
    def damping(self) -> np.ndarray:
        """Diagonal of the viscous friction matrix ``D`` of eq. (1) [N m s/rad]."""
        return self.params.damping

    @property
    def gravity_vector(self) -> np.ndarray:
        """Gravity acceleration in the base frame [m/s^2]."""
        return self.params.gravity

    def _q(self, q) -> np.ndarray:
        return _vector("q", q, self.n)

    def mass_matrix(self, q) -> np.ndarray:
        """Inertia matrix ``H(q)`` of eq. (1), armature included."""
        return chain.mass_matrix(self.params, self._q(q))

    def coriolis_matrix(self, q, qd) -> np.ndarray:
        """Christoffel-form ``C(q, q̇)`` (Property 2.2: ``Ḣ − 2C`` skew)."""
        return chain.coriolis_matrix(self.params, self._q(q), _vector("qd", qd, self.n))

    def gravity(self, q) -> np.ndarray:
        """Gravity torques ``g(q)`` of eq. (1)."""
        return chain.gravity_torque(self.params, self._q(q))

    def nonlinear_effects(self, q, qd) -> np.ndarray:
        """``N(q, q̇) = C q̇ + D q̇ + g`` of eq. (9)."""
        return chain.nonlinear_effects(self.params, self._q(q), _vector("qd", qd, self.n))

    @property
    def has_task(self) -> bool:
        """Whether the model has task coordinates (one per joint, or a spatial arm's tool
        position)."""
        return len(self.task_names) > 0

    def _need_task(self, what: str) -> None:
        if not self.has_task:
            raise InputError(
                f"{self.name}: {what} needs task coordinates, and this model has none "
                f"(use tip_position, tip_rotation, geometric_jacobian and "
                f"geometric_jacobian_dot_qd)"
            )

    def forward_kinematics(self, q) -> np.ndarray:
        """Task coordinates ``x(q)``."""
        self._need_task("forward_kinematics")
        return chain.forward_kinematics(self.params, self._q(q))

    def tip_position(self, q) -> np.ndarray:
        """World position of the tool point ``tip`` (3,)."""
        return chain.tip_position(self.params, self._q(q))

    def tip_rotation(self, q) -> np.ndarray:
        """World rotation (3, 3) of the tool frame."""
        return chain.tip_rotation(self.params, self._q(q))

    def geometric_jacobian(self, q) -> np.ndarray:
        """The 6×n geometric Jacobian of the tool frame, ``(ṗ, ω) = J q̇``.

        Linear rows first, both parts in the base frame: Pinocchio's
        ``LOCAL_WORLD_ALIGNED`` frame Jacobian at the tool frame.

        Parameters
        ----------
        q : array_like (n,)
            Joint positions [rad].

        Returns
        -------
        ndarray (6, n)
        """
        return chain.geometric_jacobian(self.params, self._q(q))

    def geometric_jacobian_dot_qd(self, q, qd) -> np.ndarray:
        """``J̇ q̇`` of :meth:`geometric_jacobian`: the tool frame's classical acceleration
        ``(p̈, ω̇)`` at ``q̈ = 0``, in the base frame.

        Parameters
        ----------
        q, qd : array_like (n,)
            Joint positions [rad] and velocities [rad/s].

        Returns
        -------
        ndarray (6,)
        """
        return chain.geometric_jacobian_dot_qd(self.params, self._q(q),
                                               _vector("qd", qd, self.n))

    def jacobian(self, q) -> np.ndarray:
        """Analytic Jacobian ``J(q)`` of eq. (4)."""
        self._need_task("jacobian")
        return chain.jacobian(self.params, self._q(q))

    def jacobian_dot_qd(self, q, qd) -> np.ndarray:
        """``J̇(q, q̇) q̇``."""
        self._need_task("jacobian_dot_qd")
        return chain.jacobian_dot_qd(self.params, self._q(q), _vector("qd", qd, self.n))

    def manipulability(self, q) -> float:
        """``|det J(q)|`` (footnote 1 of the paper: a singularity check)."""
        self._need_task("manipulability")
        return float(chain.manipulability(self.params, self._q(q)))

    def kinetic_energy(self, q, qd) -> float:
        """``½ q̇ᵀ H(q) q̇``."""
        qd = _vector("qd", qd, self.n)
        return float(0.5 * qd @ self.mass_matrix(q) @ qd)

    def potential_energy(self, q) -> float:
        """Gravitational potential energy."""
        return float(chain.potential_energy(self.params, self._q(q)))

    @property
    def m(self) -> int:
        """Number of task coordinates: ``n``, or 3 for a spatial arm (the tool point)."""
        return len(self.task_names)

    @property
    def spatial(self) -> bool:
        """Whether the task is the tool position of an arm of more joints (``m < n``): the
        spatial planner then also sets the tool's orientation (``docs/spatial.md``)."""
        return 0 < self.m < self.n

    def inverse_kinematics(self, x, q_hint=None, *, tol: float = 1e-12,
                           rotation=None) -> np.ndarray:
        """Joint position reaching the task coordinates ``x``.

        Closed form where the robot has one, with the branch (elbow up/down) chosen to be
        nearest the hint; a Newton polish to ``tol`` otherwise, started from the hint. For
        a spatial arm, the pose ``(x, rotation)`` (the hint's tool rotation by default) by
        the inverse kinematics of :mod:`palpate.robots.pose`.

        Raises
        ------
        InputError
            When ``x`` is out of reach or the solution is singular.
        """
        self._need_task("inverse_kinematics")
        x = _vector("x", x, self.m)
        hint = self.home if q_hint is None else self._q(q_hint)
        if self.spatial:
            return self._pose_inverse_kinematics(x, hint, tol, rotation)
        if self.closed_form_ik is not None:
            q = self.closed_form_ik(self.params, x, hint)
        else:
            q, res, _ = chain.inverse_kinematics_newton(self.params, x, hint, tol, 100)
            if not res < 1e-9:
                raise InputError(
                    f"inverse kinematics: target {np.round(x, 6).tolist()} not reached "
                    f"(residual {res:.2e}); it must lie inside the workspace of {self.name}"
                )
        if self.manipulability(q) < 1e-6:
            raise InputError(
                f"inverse kinematics: target {np.round(x, 6).tolist()} is singular "
                f"(manipulability {self.manipulability(q):.2e} < 1e-6)"
            )
        return q

    def _pose_inverse_kinematics(self, x, hint, tol, rotation) -> np.ndarray:
        from palpate.robots.pose import pose_ik

        R = self.tip_rotation(hint) if rotation is None else np.asarray(rotation, float)
        q, res, w = pose_ik(self.params, x, R, hint, tol)
        if not res < 1e-9:
            raise InputError(
                f"inverse kinematics: tool pose at {np.round(x, 6).tolist()} not reached "
                f"(residual {res:.2e}); it must lie inside the workspace of {self.name}"
            )
        if w < 1e-6:
            raise InputError(f"inverse kinematics: tool pose at {np.round(x, 6).tolist()} is "
                             f"singular (manipulability {w:.2e} < 1e-6)")
        return q

    def check_limits(self, q) -> list[str]:
        """Names of joints outside their published position limits at ``q``."""
        q = self._q(q)
        lo, hi = self.position_limits[:, 0], self.position_limits[:, 1]
        return [self.joint_names[i] for i in range(self.n) if not lo[i] <= q[i] <= hi[i]]

    def to_urdf(self) -> str:
        """URDF text; the armature and gravity are in extensions that most readers drop
        (see :func:`palpate.robots.export.urdf_warnings`)."""
        from palpate.robots.export import chain_to_urdf

        return chain_to_urdf(self)

    def to_mjcf(self) -> str:
        """MJCF text with the armature, damping, gravity and a ``tip`` site."""
        from palpate.robots.export import chain_to_mjcf

        return chain_to_mjcf(self)
