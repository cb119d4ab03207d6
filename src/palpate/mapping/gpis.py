"""A Gaussian-process implicit surface fitted to the map's points *and* normals.

The surface is the zero set of a function ``f`` with a Gaussian-process prior, ``f ≈`` the
signed distance (``f > 0`` in free space, ``∇f`` the outward normal, as φ in
docs/conventions.md). Instead of the usual trick of off-surface points at ``±ε`` along each
normal, the normals enter as what they are, observations of the gradient: the squared
exponential kernel ``k(x, x') = s² exp(−‖x − x'‖²/(2ℓ²))`` is differentiated analytically,
so every map sample ``i`` gives four observations,

* ``f(p_i) = 0`` with variance ``n̂_iᵀ Σ_p,i n̂_i`` (the point's error along the normal),
* ``∇f(p_i) = n̂_i`` with the normal's covariance ``Σ_n,i`` (tangent plane) and a small
  variance along ``n̂_i`` (``‖∇f‖ = 1`` holds only near the surface).

The normal errors of successive samples are correlated through the estimator's time
constant τ (:mod:`palpate.mapping.samples`): their noise covariance is
``exp(−|t_i − t_j|/τ) A_i A_jᵀ`` with ``A_i A_iᵀ = Σ_n,i``, positive semi-definite as a
product of two such kernels. The prior mean is the plane through the mean point along the
mean normal; ``ℓ`` and ``s`` maximize the marginal likelihood on a coarser thinning of
the samples, then the fit uses all samples. The predictive standard deviation of ``f`` is
the band: a point ``x`` is within 2σ of the fit when ``|μ(x)| ≤ 2 σ(x)``.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np
from scipy.linalg import cho_factor, cho_solve, solve_triangular

GRADIENT_NORM_STD = 0.05  # std of ‖∇f‖ − 1 at a sample (f is a distance only near φ = 0)
JITTER = 1e-12
LENGTH_GRID_M = (0.02, 0.05, 0.1, 0.2, 0.5)
SCALE_GRID_M = (0.003, 0.01, 0.03, 0.1)
NUGGET_GRID_M = (0.0, 3e-5, 1e-4, 3e-4)
NORMAL_NUGGET_GRID_RAD = (0.0, 0.003, 0.01, 0.03)
HYPER_SAMPLES = 60
BLOCK_M = 0.01  # arc length of a held-out block
FOLDS = 4  # samples of the marginal-likelihood fit


def _sqrt_psd(C: np.ndarray) -> np.ndarray:
    """Symmetric square roots of a stack of PSD 3x3 matrices."""
    w, V = np.linalg.eigh(C)
    return np.einsum("kij,kj,klj->kil", V, np.sqrt(np.clip(w, 0.0, None)), V)


def _blocks(X: np.ndarray, Y: np.ndarray, ell: float, s2: float):
    """Kernel ``k``, differences ``d = x − y`` and ``k/ℓ²`` between two point sets."""
    d = X[:, None, :] - Y[None, :, :]
    k = s2 * np.exp(-0.5 * np.einsum("ijc,ijc->ij", d, d) / ell**2)
    return k, d


def joint_kernel(X: np.ndarray, ell: float, s2: float) -> np.ndarray:
    """Prior covariance of ``[f(x_1..N), ∇f(x_1), ..., ∇f(x_N)]`` (4N x 4N)."""
    N = len(X)
    k, d = _blocks(X, X, ell, s2)
    K = np.empty((4 * N, 4 * N))
    K[:N, :N] = k
    fg = (k[:, :, None] * d / ell**2).reshape(N, 3 * N)  # Cov(f(x_i), ∂_b f(x_j))
    K[:N, N:] = fg
    K[N:, :N] = fg.T
    gg = k[:, :, None, None] * (np.eye(3)[None, None] / ell**2
                                - d[:, :, :, None] * d[:, :, None, :] / ell**4)
    K[N:, N:] = gg.transpose(0, 2, 1, 3).reshape(3 * N, 3 * N)
    return K


def noise_matrix(normals, point_cov, normal_cov, t, tau) -> np.ndarray:
    """Observation noise of the values and gradients (see the module docstring)."""
    N = len(normals)
    R = np.zeros((4 * N, 4 * N))
    R[:N, :N] = np.diag(np.einsum("ki,kij,kj->k", normals, point_cov, normals))
    C = normal_cov + GRADIENT_NORM_STD**2 * normals[:, :, None] * normals[:, None, :]
    A = _sqrt_psd(C)
    rho = np.exp(-np.abs(t[:, None] - t[None, :]) / tau)
    G = np.einsum("iab,jcb->iajc", A, A) * rho[:, None, :, None]
    R[N:, N:] = G.reshape(3 * N, 3 * N)
    return R


@dataclass
class ImplicitSurface:
    """The fitted implicit surface: ``μ(x)`` and ``σ(x)`` of ``f`` at any point."""

    X: np.ndarray  # (N, 3) sample points
    ell: float
    s2: float
    p0: np.ndarray  # prior mean: the plane (x − p0)·n0
    n0: np.ndarray
    alpha: np.ndarray  # (4N,) (K + R)⁻¹ (observations − prior mean)
    L: np.ndarray  # lower Cholesky factor of K + R
    nugget: float = 0.0  # white noise on the values, fitted [m]
    normal_nugget: float = 0.0  # the normals' unmodelled error, fitted [rad]
    discrepancy: float = 0.0  # the fit's RMS misfit at its own samples [m] (σ_d below)
    curvature: float = 0.0  # the path's median curvature [1/m] (σ_κ below)

    def _cross(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        k, d = _blocks(x, self.X, self.ell, self.s2)
        kg = (k[:, :, None] * d / self.ell**2).reshape(len(x), -1)  # Cov(f(x), ∇f(x_j))
        return np.hstack([k, kg]), k, d

    def mean(self, x: np.ndarray, chunk: int = 8192) -> np.ndarray:
        """μ(x) for points ``x`` (M, 3).

        Written with matrix products only: ``Σ_j k_j (x − x_j)·a_j = x·(k a) − k (x_j·a_j)``
        needs no (M, N, 3) array of differences (the mesh's grid evaluates 10⁵ points)."""
        x = np.atleast_2d(x)
        N = len(self.X)
        af = self.alpha[:N]
        ag = self.alpha[N:].reshape(N, 3)
        xa = np.einsum("jc,jc->j", self.X, ag)
        sq = np.einsum("jc,jc->j", self.X, self.X)
        out = np.empty(len(x))
        for a in range(0, len(x), chunk):
            xs = x[a:a + chunk]
            r2 = np.einsum("mc,mc->m", xs, xs)[:, None] + sq[None] - 2.0 * xs @ self.X.T
            k = self.s2 * np.exp(-0.5 * np.maximum(r2, 0.0) / self.ell**2)
            grad_part = (np.einsum("mc,mc->m", xs, k @ ag) - k @ xa) / self.ell**2
            out[a:a + chunk] = (xs - self.p0) @ self.n0 + k @ af + grad_part
        return out

    def gradient(self, x: np.ndarray) -> np.ndarray:
        """∇μ(x) (M, 3), analytic."""
        x = np.atleast_2d(x)
        _, k, d = self._cross(x)
        N = len(self.X)
        af = self.alpha[:N]
        ag = self.alpha[N:].reshape(N, 3)
        ell2 = self.ell**2
        # ∂/∂x_c of k: −k d_c/ℓ²; of k d_b/ℓ²: k (δ_bc/ℓ² − d_b d_c/ℓ⁴)
        g = -np.einsum("mj,mjc,j->mc", k, d, af) / ell2
        g += np.einsum("mj,jc->mc", k, ag) / ell2
        g -= np.einsum("mj,mjb,mjc,jb->mc", k, d, d, ag) / ell2**2
        return self.n0[None] + g

    def std(self, x: np.ndarray, chunk: int = 1024) -> np.ndarray:
        """σ(x) of ``f`` at ``x`` (M, 3): the posterior standard deviation and the model
        discrepancies in quadrature, ``√(σ_GP² + σ_d² + σ_κ(x)²)``
        (:func:`model_discrepancy`, :func:`curvature_remainder`)."""
        x = np.atleast_2d(x)
        return np.sqrt(self.posterior_std(x, chunk)**2 + self.discrepancy**2
                       + curvature_remainder(self, x)**2)

    def posterior_std(self, x: np.ndarray, chunk: int = 1024) -> np.ndarray:
        """σ_GP(x), the Gaussian process's posterior standard deviation of ``f`` alone."""
        x = np.atleast_2d(x)
        out = np.empty(len(x))
        for a in range(0, len(x), chunk):
            ks, _, _ = self._cross(x[a:a + chunk])
            v = solve_triangular(self.L, ks.T, lower=True, check_finite=False)
            out[a:a + chunk] = np.sqrt(np.clip(self.s2 - np.einsum("ij,ij->j", v, v),
                                               0.0, None))
        return out


def path_curvature(cmap) -> float:
    """Median ``‖n̂_{i+1} − n̂_i‖ / ‖p_{i+1} − p_i‖`` along the map's path [1/m]: how fast
    the estimated normals turn per metre (the median keeps the turns between passes and
    the estimator's start-up out).

    With the path-consistent normals (:mod:`palpate.mapping.samples`, the lag along the
    path taken out) this is the surface's curvature along the path: rigid panda-sphere
    6.66 /m (the true 6.67; with the lag-tilted normals it read 5.7), the planes
    0.0008-0.002 /m (with them 0.17 /m on the tilted plane, the estimator's convergence
    from 30°)."""
    dn = np.linalg.norm(np.diff(cmap.normals, axis=0), axis=1)
    ds = np.linalg.norm(np.diff(cmap.points, axis=0), axis=1)
    ok = ds > 1e-4
    return float(np.median(dn[ok] / ds[ok])) if np.any(ok) else 0.0


def curvature_remainder(fit: ImplicitSurface, x: np.ndarray) -> np.ndarray:
    """σ_κ(x) = ``κ d(x)² / 6``, ``d`` the distance to the nearest sample [m].

    Beside a pass, the samples fix the surface's value and slope but not how it bends
    across the pass; the smooth prior fills in a curvature from the one along the path
    and is too sure of it (on the rigid sphere the errors 2-5 mm beside the path were
    3.5 σ_GP). The second-order remainder ``κ d²/2`` of a surface curved across like the
    path (``κ`` = :func:`path_curvature`) is taken as a 3σ bound: the fit already holds
    part of that bend (its isotropic prior carries the curvature along the path across;
    beside the rigid sphere's pass its error was 0.8 of ``κ d²/2``). Chosen on the rigid
    sphere, the one built-in run where the term counts (``map_calibration`` 1.0 as a 2σ
    bound, 0.922 as 3σ, 0.758 as 3.5σ); the planes' κ is near 0."""
    if fit.curvature <= 0.0:
        return np.zeros(len(x))
    from scipy.spatial import cKDTree

    d = cKDTree(fit.X).query(x)[0]
    return fit.curvature * d**2 / 6.0


def model_discrepancy(fit: ImplicitSurface, points: np.ndarray) -> float:
    """σ_d: the RMS of the fit's own misfit at its samples, ``μ(p_i)/‖∇μ(p_i)‖`` [m].

    The posterior σ_GP treats the samples' errors as the error model says (independent
    values, normals correlated over 1/γ), so it shrinks like 1/√N along the path. Where
    the samples disagree with each other in a way the model does not hold (a friction
    tilt of the normals constant over a whole line, the soft contact's varying depth),
    the fit cannot pass through its own points, and what it leaves there is an error of
    the fit that more samples of the same kind do not average out: it is added to σ in
    quadrature everywhere. From the map's own samples only (no ground truth)."""
    r = fit.mean(points) / np.linalg.norm(fit.gradient(points), axis=1)
    return float(np.sqrt(np.mean(r**2)))


def _observations(cmap, idx, p0, n0) -> np.ndarray:
    """Observed values (0) and gradients (the normals), less the prior mean's."""
    X = cmap.points[idx]
    values = -(X - p0) @ n0
    grads = (cmap.normals[idx] - n0[None]).ravel()
    return np.concatenate([values, grads])


def _normal_nugget_cov(normals: np.ndarray, normal_nugget: float) -> np.ndarray:
    """``normal_nugget² (I − n̂n̂ᵀ)``: the normals' error the error model leaves out, in
    every tangent direction (time-correlated like the rest, by :func:`noise_matrix`)."""
    return normal_nugget**2 * (np.eye(3)[None] - normals[:, :, None] * normals[:, None, :])


def _noise(cmap, idx, nugget=0.0, normal_nugget=0.0) -> np.ndarray:
    """The observation noise of the samples ``idx``, with the two fitted nuggets."""
    normals = cmap.normals[idx]
    R = noise_matrix(normals, cmap.point_cov[idx],
                     cmap.normal_cov[idx] + _normal_nugget_cov(normals, normal_nugget),
                     cmap.t[idx], cmap.tau_s)
    N = len(idx)
    R[np.arange(N), np.arange(N)] += nugget**2
    return R


def _regularized(K: np.ndarray, s2: float) -> np.ndarray:
    K[np.diag_indices_from(K)] += JITTER + 1e-9 * s2
    return K


def _system(cmap, idx, ell, s2, nugget=0.0, normal_nugget=0.0):
    K = joint_kernel(cmap.points[idx], ell, s2) + _noise(cmap, idx, nugget, normal_nugget)
    return _regularized(K, s2)


def _neg_log_likelihood_of(K: np.ndarray, r: np.ndarray) -> float:
    try:
        c, low = cho_factor(K, lower=True, check_finite=False)
    except np.linalg.LinAlgError:
        return 1e30
    a = cho_solve((c, low), r, check_finite=False)
    return float(0.5 * r @ a + np.sum(np.log(np.diag(c))))


def _neg_log_likelihood(theta, cmap, idx, p0, n0) -> float:
    ell, s, nugget, *rest = theta
    K = _system(cmap, idx, ell, s * s, nugget, *rest)
    return _neg_log_likelihood_of(K, _observations(cmap, idx, p0, n0))


def prior_plane(cmap) -> tuple[np.ndarray, np.ndarray]:
    """The prior mean's plane: the mean point and the mean normal."""
    n0 = cmap.normals.mean(axis=0)
    return cmap.points.mean(axis=0), n0 / np.linalg.norm(n0)


def fit_hyperparameters(cmap, p0, n0) -> tuple[float, float, float, float]:
    """``(ℓ, s, nugget, normal nugget)`` maximizing the marginal likelihood over the grid
    :data:`LENGTH_GRID_M` x :data:`SCALE_GRID_M` x :data:`NUGGET_GRID_M` x
    :data:`NORMAL_NUGGET_GRID_RAD`, on at most :data:`HYPER_SAMPLES` evenly spread samples
    (a grid: a fixed number of small Cholesky factorizations; a gradient search with finite
    differences took ~100 larger ones; the kernel is built once per ``ℓ`` and the noise
    once per pair of nuggets).

    The nuggets are what the error model leaves out: a white noise on the points' values
    (a soft contact's varying depth: its stiffness is unknown to the controller), and an
    error of the normals in every tangent direction, correlated in time like the modelled
    ones (the observer's force error across the path: on MuJoCo, whose dynamics the
    controller's model does not hold exactly, 1.3° RMS across the path on panda-sphere,
    where the model alone says 0.74°; on the rigid plant the likelihood picks 0)."""
    idx = np.unique(np.linspace(0, len(cmap) - 1, min(len(cmap), HYPER_SAMPLES)).astype(int))
    r = _observations(cmap, idx, p0, n0)
    unit = {ell: joint_kernel(cmap.points[idx], ell, 1.0) for ell in LENGTH_GRID_M}
    scores = {}
    for nugget, normal_nugget in itertools.product(NUGGET_GRID_M, NORMAL_NUGGET_GRID_RAD):
        R = _noise(cmap, idx, nugget, normal_nugget)
        for ell, s in itertools.product(LENGTH_GRID_M, SCALE_GRID_M):
            K = _regularized(s * s * unit[ell] + R, s * s)
            scores[ell, s, nugget, normal_nugget] = _neg_log_likelihood_of(K, r)
    best = min(scores, key=scores.get)
    return tuple(float(v) for v in best)


def _fit_on(cmap, idx, ell, s, nugget, p0, n0, normal_nugget=0.0) -> ImplicitSurface:
    K = _system(cmap, idx, ell, s * s, nugget, normal_nugget)
    L = np.linalg.cholesky(K)
    r = _observations(cmap, idx, p0, n0)
    alpha = cho_solve((L, True), r, check_finite=False)
    return ImplicitSurface(X=cmap.points[idx].copy(), ell=ell, s2=s * s, p0=p0, n0=n0,
                           alpha=alpha, L=L, nugget=nugget, normal_nugget=normal_nugget)


def fit(cmap, ell: float | None = None, s: float | None = None, nugget: float = 0.0,
        normal_nugget: float = 0.0) -> ImplicitSurface:
    """Fit the implicit surface to a :class:`~palpate.mapping.samples.ContactMap`
    (``ℓ``, ``s`` and the two nuggets from the marginal likelihood unless ``ℓ`` and ``s``
    are given)."""
    p0, n0 = prior_plane(cmap)
    if ell is None or s is None:
        ell, s, nugget, normal_nugget = fit_hyperparameters(cmap, p0, n0)
    surface = _fit_on(cmap, np.arange(len(cmap)), ell, s, nugget, p0, n0, normal_nugget)
    surface.discrepancy = model_discrepancy(surface, cmap.points)
    surface.curvature = path_curvature(cmap)
    return surface
