"""The map's samples: contact points, normals and forces with their covariances.

Read after the run from the log (the in-memory :class:`palpate.loop.Log` or a run's
``timeseries.nc``), never in the loop: the loop is untouched and pays nothing for the map
(docs/mapping.md). Only what the controller knew enters the samples:

* the point ``p_k = x(y_k)``, the forward kinematics of the joint *reading* ``y_k`` (not
  the true ``q``);
* the normal ``n̂_k = Ĵ_φx,k / ‖Ĵ_φx,k‖``, the estimator's (24)-(26) in 3-D;
* the force ``λ̂_k`` of (23);
* only samples of the ``contact`` phase (:mod:`palpate.control.phases`) with the planned
  force up (``λ_d > 0``) and ``λ̂`` above the detection threshold.

Uncertainty model (each a covariance in the base frame, documented in docs/mapping.md):

* point: the encoder step Δ (uniform rounding, Δ²/12) and the noise σ_w of each joint,
  through the position Jacobian, ``Σ_p = J diag(Δ²/12 + σ_w²) Jᵀ``, plus the sliding
  speed ``v`` times the reading's delay along the path, plus an isotropic floor
  ``point_floor_m`` (the contact's own extent and everything the model leaves out);
* normal: the estimator's innovation angle. By (24) ``dĴ/dt = γ/(λ̂ + ε) Q̂x f̂``, so
  ``‖dĴ/dt‖ ≈ γ sin∠(Ĵ, f̂)``: the logged rate of ``Ĵ`` (over 0.2 s, which the
  estimator's own averaging of the observer's fast errors needs) measures how far it still
  is from the force direction (the lag of a convergence or of a curved surface), and in
  which direction. Its square is the variance along that direction, with a floor
  ``normal_floor_rad`` in every tangent direction. Friction tilts the
  force by up to ``atan μ`` against the sliding direction, so that direction gets a
  variance ``μ_prior²`` (μ̂ of the friction-aware observer when it ran, which takes the
  friction out of ``f̂``, then only its residual ``(0.2 μ̂)²`` and the floor are left);
* path-consistent normals (``MapOptions.path_normals``, on by default): a sliding
  tool point moves in the surface, so the path's chord (from the readings) is a tangent;
  the normals' component along it (the lag's and friction's biased error) is taken out,
  and what is left along it is the chord's slope error (:func:`_path_consistent`);
* force: ``‖f̂‖ = λ √(1 + μ²)`` when sliding, so ``σ_λ = λ̂ (1 − 1/√(1 + μ_prior²))``.

The friction the samples themselves show (:func:`path_friction`: the normals' tilt along
the readings' own path, the lag taken out) is measured and reported; the covariance uses it
only with ``MapOptions.friction_from_path``.

The normal errors of successive samples are not independent: the estimator's time
constant is ``1/γ``, so the fit (:mod:`palpate.mapping.gpis`) correlates them as
``exp(−|t_i − t_j| γ)``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from palpate.control import phases
from palpate.errors import InputError


@dataclass(frozen=True)
class MapOptions:
    """Settings of the map (all SI).

    Attributes
    ----------
    spacing_m : float
        Arc length between kept samples (thinning along the path).
    point_floor_m : float
        Isotropic standard deviation added to every point.
    normal_floor_rad : float
        Smallest standard deviation of a normal's direction.
    friction_prior : float
        Friction coefficient assumed when the run did not estimate it.
    sliding_speed_mps : float
        Above this tool speed the contact counts as sliding.
    lag_compensation : bool
        Take the estimator's lag ``(dĴ/dt)/γ`` out of the normals.
    path_normals : bool
        Take the normals' component along the path's own chord out of the sliding
        samples (:func:`_path_consistent`; on by default).
    friction_from_path : bool
        Use the friction the map's own path shows (:func:`path_friction`) instead of
        ``friction_prior`` in the normals' covariance (off: measured worse on the rigid
        sphere, docs/mapping.md; the measure is reported either way).
    """

    spacing_m: float = 0.003
    point_floor_m: float = 1e-6
    normal_floor_rad: float = 1e-4
    friction_prior: float = 0.3
    sliding_speed_mps: float = 0.002
    lag_compensation: bool = False
    friction_from_path: bool = False
    path_normals: bool = True

    def __post_init__(self) -> None:
        for name in ("spacing_m", "point_floor_m", "normal_floor_rad", "sliding_speed_mps"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise InputError(f"mapping.{name}: must be a finite number > 0, got {value!r}")
        if not (np.isfinite(self.friction_prior) and 0 <= self.friction_prior < 2):
            raise InputError("mapping.friction_prior: must be in [0, 2), got "
                             f"{self.friction_prior!r}")


@dataclass
class ContactMap:
    """The map: one row per kept contact sample (``N`` rows).

    Attributes
    ----------
    t : (N,) sample times [s]
    points : (N, 3) tool points from the joint readings [m]
    normals : (N, 3) unit estimated normals
    force : (N,) estimated force λ̂ [N]
    phase : (N,) contact phase codes (all ``contact``)
    speed : (N,) tool speed along the path [m/s]
    point_cov : (N, 3, 3) [m²]
    normal_cov : (N, 3, 3) covariance of the unit normal (tangent plane) [1]
    force_std : (N,) [N]
    tau_s : correlation time of the normal errors, 1/γ [s]
    path : (M, 3) the points of every contact sample before thinning [m]
    friction : the friction coefficient of the normals' covariance (the prior, μ of
        :func:`path_friction`, or NaN with the friction-aware observer) [1]
    friction_measured : μ of :func:`path_friction` (NaN: too few sliding samples) [1]
    """

    t: np.ndarray
    points: np.ndarray
    normals: np.ndarray
    force: np.ndarray
    phase: np.ndarray
    speed: np.ndarray
    point_cov: np.ndarray
    normal_cov: np.ndarray
    force_std: np.ndarray
    tau_s: float
    path: np.ndarray = field(repr=False)
    friction: float = float("nan")
    friction_measured: float = float("nan")

    def __len__(self) -> int:
        return len(self.t)


@dataclass(frozen=True)
class RunSignals:
    """The controller-side series the map reads (from a Log or a timeseries.nc)."""

    t: np.ndarray
    y: np.ndarray
    J_hat: np.ndarray
    lam_hat: np.ndarray
    lam_d: np.ndarray
    phase: np.ndarray
    mu_hat: np.ndarray | None


def signals_from_log(log) -> RunSignals:
    """:class:`RunSignals` of an in-memory :class:`palpate.loop.Log`."""
    mu = log.mu_hat if np.any(np.isfinite(log.mu_hat)) else None
    return RunSignals(log.t, log.y, log.J_hat, log.lam_hat, log.lam_d, log.phase, mu)


def contact_mask(sig: RunSignals, detect_N: float) -> np.ndarray:
    """Samples in the ``contact`` phase with a planned push and λ̂ above detection."""
    with np.errstate(invalid="ignore"):
        return ((sig.phase == phases.CONTACT) & (sig.lam_d > 0.0) & (sig.lam_hat > detect_N)
                & np.all(np.isfinite(sig.y), axis=1) & np.all(np.isfinite(sig.J_hat), axis=1))


def thin_by_arc_length(points: np.ndarray, spacing: float) -> np.ndarray:
    """Indices of ``points`` kept so that successive kept points are ``spacing`` apart
    along the path (the first one always kept)."""
    if len(points) == 0:
        return np.zeros(0, dtype=np.int64)
    s = np.concatenate(([0.0], np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=1))))
    _, first = np.unique(np.floor(s / spacing), return_index=True)
    return first


def _tangent_projector(n: np.ndarray) -> np.ndarray:
    return np.eye(3)[None] - n[:, :, None] * n[:, None, :]


def position_rows(robot) -> list[int]:
    """The task rows of the tool's position coordinates: x, y, z (a spatial arm) or x, y
    (a planar arm in the xy plane, whose surface is a curve: the map embeds it at z = 0,
    the plane the arm moves in, with normals in that plane). An InputError otherwise."""
    rows = [r for r, c in enumerate(robot.params.task_rows) if c < 3]
    coords = sorted(int(robot.params.task_rows[r]) for r in rows)
    if coords not in ([0, 1, 2], [0, 1]):
        raise InputError(f"palpate map: robot {robot.name!r} has the position task "
                         f"coordinates {coords} (0 = x, 1 = y, 2 = z); the map needs x, y, z "
                         "or, for a planar arm, x, y")
    return rows


def embed_positions(robot, A: np.ndarray) -> np.ndarray:
    """The position rows of task-space rows ``A`` (K, m) as base-frame vectors (K, 3):
    a planar arm's x, y with z = 0."""
    out = np.zeros((len(A), 3))
    for r in position_rows(robot):
        out[:, int(robot.params.task_rows[r])] = A[:, r]
    return out


def check_mappable(scenario) -> None:
    """Refuse ``palpate run --map`` before the run for a robot the map cannot take."""
    from palpate.scenarios.build import load_robot

    position_rows(load_robot(scenario.robot))


def build_map(built, sig: RunSignals, options: MapOptions | None = None) -> ContactMap:
    """The contact map of a run from the controller's signals.

    Parameters
    ----------
    built : palpate.scenarios.build.Built
        The run's built scenario (robot, sensor, controller gains; never its truth).
    sig : RunSignals
        The logged readings and estimates.
    options : MapOptions, optional

    Raises
    ------
    InputError
        For a robot without three position task coordinates, or a run without a contact
        sample.
    """
    opt = options or MapOptions()
    robot = built.robot
    core = built.core
    mask = contact_mask(sig, float(core.phases.detect))
    idx = np.flatnonzero(mask)
    if idx.size < 3:
        raise InputError("palpate map: the run has fewer than 3 samples in contact; "
                         "nothing to map")
    T = float(built.scenario.controller.T)
    path = _contact_path(robot, sig.y[idx], opt.spacing_m)
    # rate of Ĵ and speed per contact sample, by central differences within the contact set
    J = embed_positions(robot, sig.J_hat)
    J = J / np.linalg.norm(J, axis=1, keepdims=True)
    keep = idx[thin_by_arc_length(path, opt.spacing_m)]
    pos = np.searchsorted(idx, keep)
    before = np.maximum(pos - 1, 0)
    after = np.minimum(pos + 1, len(idx) - 1)
    dt = np.maximum(sig.t[idx[after]] - sig.t[idx[before]], T)
    velocity = (path[after] - path[before]) / dt[:, None]
    rate = _smoothed_rate(sig.t[idx], J[idx], pos, RATE_WINDOW_S)
    gamma = float(core.gamma)
    lag = rate / gamma
    normals = _lag_compensated(J[keep], lag, opt)
    points = np.array([robot.tip_position(q) for q in sig.y[keep]])
    speed = np.linalg.norm(velocity, axis=1)
    point_cov = _point_cov(built, sig.y[keep], velocity, opt)
    measured = path_friction(J[keep], lag, velocity, speed, opt)
    mu = _friction(sig, keep, opt, measured)
    normal_cov = _normal_cov(normals, velocity, speed, lag, mu, opt)
    if opt.path_normals:
        normals, normal_cov = _path_consistent(normals, normal_cov,
                                               _path_chord(path, pos, opt.spacing_m),
                                               speed, velocity, lag, point_cov, opt)
    force = sig.lam_hat[keep]
    force_std = force * (1.0 - 1.0 / np.sqrt(1.0 + mu**2))
    return ContactMap(t=sig.t[keep], points=points, normals=normals, force=force,
                      phase=sig.phase[keep].astype(np.int64), speed=speed,
                      point_cov=point_cov, normal_cov=normal_cov, force_std=force_std,
                      tau_s=1.0 / gamma, path=path,
                      friction=float(mu[0]) if sig.mu_hat is None else float("nan"),
                      friction_measured=float("nan") if measured is None else measured)


FK_STRIDE = 8
RATE_WINDOW_S = 0.2
LAG_RESIDUAL = 0.25  # the fraction of the lag left after its compensation (measured)
MAX_SLIDE_TILT = 0.5  # sin 30°: a chord farther out of the tangent plane is not a slide


def _smoothed_rate(t: np.ndarray, J: np.ndarray, pos: np.ndarray, window: float
                   ) -> np.ndarray:
    """``(Ĵ(t + w/2) − Ĵ(t − w/2)) / w`` at the contact samples ``pos`` (within the contact
    samples ``t``, ``J``): the rate of the estimate over ``window``. The estimator averages
    the observer's fast errors in ``f̂`` with its time constant 1/γ, so the instantaneous
    rate overstates how far Ĵ is off; its rate over a window is the lag of a convergence
    or of a curved surface, ``γ ∠(Ĵ, n)``."""
    lo = np.searchsorted(t, t[pos] - 0.5 * window)
    hi = np.minimum(np.searchsorted(t, t[pos] + 0.5 * window), len(t) - 1)
    span = np.maximum(t[hi] - t[lo], 1e-9)
    return (J[hi] - J[lo]) / span[:, None]


def _contact_path(robot, y: np.ndarray, spacing: float) -> np.ndarray:
    """Tool points ``x(y)`` of the contact samples: the forward kinematics of every
    :data:`FK_STRIDE`-th one, linearly interpolated between (their arc length only picks
    the kept samples, whose points :func:`build_map` recomputes exactly), unless a stride
    moves more than a third of ``spacing``; then of every one."""
    picks = np.unique(np.r_[np.arange(0, len(y), FK_STRIDE), len(y) - 1])
    coarse = np.array([robot.tip_position(q) for q in y[picks]])
    if len(picks) > 1 and np.max(np.linalg.norm(np.diff(coarse, axis=0), axis=1)) > spacing / 3:
        return np.array([robot.tip_position(q) for q in y])
    k = np.arange(len(y))
    return np.stack([np.interp(k, picks, coarse[:, c]) for c in range(3)], axis=1)


def _point_cov(built, y: np.ndarray, velocity: np.ndarray, opt: MapOptions) -> np.ndarray:
    """``J Σ_y Jᵀ`` (quantization and noise) + the delay's along-path error + the floor."""
    robot = built.robot
    sc = built.scenario
    n = robot.n
    res = np.broadcast_to(np.asarray(sc.sensor.resolution, dtype=float), (n,))
    noise = np.broadcast_to(np.asarray(sc.sensor.noise_std, dtype=float), (n,))
    sigma_y = np.diag(res**2 / 12.0 + noise**2)
    cov = np.empty((len(y), 3, 3))
    for i, q in enumerate(y):
        Jp = robot.geometric_jacobian(q)[:3]  # the tool point's, in the base frame
        cov[i] = Jp @ sigma_y @ Jp.T
    lag = float(sc.sensor.delay) * float(sc.controller.T)
    cov += (lag**2) * velocity[:, :, None] * velocity[:, None, :]
    cov += opt.point_floor_m**2 * np.eye(3)[None]
    return cov


MIN_SLIDING_SAMPLES = 10


def path_friction(normals: np.ndarray, lag: np.ndarray, velocity: np.ndarray,
                  speed: np.ndarray, opt: MapOptions) -> float | None:
    """The friction coefficient the map's own samples show, or None (too few sliding).

    The tool point slides in the surface, so its velocity ``v`` (from the joint readings)
    is a tangent of the surface, and the normal estimate's component along it is its error
    along the path. Ĵ moves toward the direction of ``f̂`` by (24); ``Ĵ + (dĴ/dt)/γ`` is
    that direction, the lag taken out. Friction tilts ``f̂ = λ (n − μ v̂)`` against the
    sliding, so ``−(Ĵ + (dĴ/dt)/γ)·v̂ = μ/√(1 + μ²)``: its median over the sliding samples
    gives μ. No ground truth: the readings' path and the estimates only. Measured on the
    built-in runs: 0-0.0015 on the frictionless rigid plant, 0.199-0.204 on MuJoCo with
    its default friction 0.2 (docs/mapping.md)."""
    sliding = speed > opt.sliding_speed_mps
    if np.count_nonzero(sliding) < MIN_SLIDING_SAMPLES:
        return None
    heading = normals[sliding] + lag[sliding]
    heading /= np.linalg.norm(heading, axis=1, keepdims=True)
    v = velocity[sliding] / speed[sliding, None]
    tilt = float(np.clip(np.median(-np.einsum("ij,ij->i", heading, v)), 0.0, 0.8))
    return tilt / np.sqrt(1.0 - tilt**2)


def _friction(sig: RunSignals, keep: np.ndarray, opt: MapOptions,
              measured: float | None = None) -> np.ndarray:
    """The friction left in ``f̂`` per sample: 0.2 μ̂ when the friction-aware observer ran
    (it takes the friction out of ``f̂``), else the map's own measure
    (:func:`path_friction`, with ``friction_from_path``), else ``friction_prior``."""
    if sig.mu_hat is not None:
        return 0.2 * np.nan_to_num(sig.mu_hat[keep], nan=opt.friction_prior / 0.2)
    if opt.friction_from_path and measured is not None:
        return np.full(len(keep), measured)
    return np.full(len(keep), opt.friction_prior)


def _lag_compensated(J: np.ndarray, lag: np.ndarray, opt: MapOptions) -> np.ndarray:
    """``(Ĵ + (dĴ/dt)/γ)`` normalized: the estimate with its lag taken out (with
    ``lag_compensation`` on), since after the run the rate over a window centred on the
    sample is known."""
    if not opt.lag_compensation:
        return J
    n = J + lag
    return n / np.linalg.norm(n, axis=1, keepdims=True)


def _path_chord(path: np.ndarray, pos: np.ndarray, length: float) -> np.ndarray:
    """Unit chords of the contact path over ``length`` of arc centred on the samples
    ``pos`` (a tangent of the surface less noisy than the velocity over one sample); zero
    where the path turns back within it (the chord shorter than 0.9 of the arc)."""
    s = np.concatenate(([0.0], np.cumsum(np.linalg.norm(np.diff(path, axis=0), axis=1))))
    lo = np.searchsorted(s, s[pos] - 0.5 * length)
    hi = np.minimum(np.searchsorted(s, s[pos] + 0.5 * length), len(path) - 1)
    c = path[hi] - path[lo]
    norm = np.linalg.norm(c, axis=1)
    ok = norm >= 0.9 * np.maximum(s[hi] - s[lo], 1e-12)
    return np.where(ok[:, None], c / np.where(norm > 0, norm, 1.0)[:, None], 0.0)


def _path_consistent(normals, normal_cov, chord, speed, velocity, lag, point_cov,
                     opt: MapOptions) -> tuple[np.ndarray, np.ndarray]:
    """Normals and covariances of the sliding samples made consistent with the path.

    The tool point slides in the surface, so the path's chord ``ĉ`` (from the joint
    readings) is a tangent of it, and a normal's component along ``ĉ`` is all error:
    the estimator's lag on a curved surface and friction's tilt of ``f̂``, both along the
    path, and both biased (on the rigid sphere the lag tilted every normal 10° backward;
    modelled as zero-mean noise, that bias leaked into the fit's curvature across the
    pass). It is taken out, ``n̂ ← (n̂ − (n̂·ĉ)ĉ)/‖·‖``; what is left along ``ĉ`` is the
    chord's own slope error, two points' errors along the normal over the spacing, and
    the lag's part across the path stays in the covariance. Samples at rest, at a
    turnaround (no chord), or moving more than 30° out of their normal's tangent plane
    (``|n̂·ĉ| > sin 30°``: a press or a lift, not a slide; the biased tilts removed here
    were up to 19°) keep their normal and covariance."""
    along = np.abs(np.einsum("ij,ij->i", normals, chord))
    sliding = ((speed > opt.sliding_speed_mps) & np.any(chord != 0.0, axis=1)
               & (along <= MAX_SLIDE_TILT))
    c = np.where(sliding[:, None], chord, 0.0)
    n = normals - np.einsum("ij,ij->i", normals, c)[:, None] * c
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    lag_across = lag - np.einsum("ij,ij->i", lag, c)[:, None] * c
    cov = _normal_cov(n, velocity, speed, lag_across, np.zeros(len(n)), opt)
    slope = 2.0 * np.einsum("ki,kij,kj->k", n, point_cov, n) / opt.spacing_m**2
    cov += slope[:, None, None] * c[:, :, None] * c[:, None, :]
    return (np.where(sliding[:, None], n, normals),
            np.where(sliding[:, None, None], cov, normal_cov))


def _normal_cov(normals, velocity, speed, rate_over_gamma, mu, opt: MapOptions
                ) -> np.ndarray:
    """Tangent-plane covariance of the unit normals (see the module docstring): the floor
    in every tangent direction, the lag ``(dĴ/dt)/γ`` along the direction Ĵ moves in (it
    moves toward the true normal: the error lies along it), friction along the path."""
    P = _tangent_projector(normals)
    lag = np.einsum("kij,kj->ki", P, rate_over_gamma)
    if opt.lag_compensation:  # what is left of the lag once compensated (docs/mapping.md)
        lag = LAG_RESIDUAL * lag
    cov = opt.normal_floor_rad**2 * P + lag[:, :, None] * lag[:, None, :]
    tangent = np.einsum("kij,kj->ki", P, velocity)
    norm = np.linalg.norm(tangent, axis=1)
    sliding = (speed > opt.sliding_speed_mps) & (norm > 0)
    s = np.where(sliding[:, None], tangent / np.where(norm > 0, norm, 1.0)[:, None], 0.0)
    # sliding: friction along the path; at rest: static friction in any tangent direction
    along = np.where(sliding[:, None, None], s[:, :, None] * s[:, None, :], 0.5 * P)
    return cov + (mu**2)[:, None, None] * along
