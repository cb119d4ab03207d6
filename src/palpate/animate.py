"""An animated GIF of a run: the arm, the surface, the normals and the contact force.

Drawn with matplotlib only (``FuncAnimation`` and the pillow writer on an Agg canvas), so
it works without a display. The arm is the polyline of the joint origins and the tool
point from :func:`palpate.robots.chain.link_frames` at the *true* joint positions; the
surface is its ``φ = 0`` curve (planar robots, drawn in the plane of their two position
coordinates) or a patch of it around the path (spatial robots, 3-D axes). At the tool
point three arrows: the true normal, the estimated normal ``Ĵ_φx`` and the surface's
reaction ``λ n`` (length proportional to the force).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
from matplotlib.animation import FuncAnimation, PillowWriter
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from palpate.atomic import atomic_output
from palpate.robots import chain
from palpate.surfaces import surface_eval

VIDEO_SECONDS = 10.0
MAX_FPS = 15
DPI = 80
GRID = 160  # samples per side of the surface grid
ARROW_FRACTION = 0.25  # normal arrow length relative to the view size


def _position_codes(robot) -> list[int]:
    """Task rows that are tip position coordinates (codes 0, 1, 2)."""
    return [r for r, c in enumerate(robot.params.task_rows) if c < 3]


def _task_to_world(robot, v: np.ndarray) -> np.ndarray:
    """World 3-vector of the position rows of task vectors ``v`` (..., n)."""
    out = np.zeros((*v.shape[:-1], 3))
    for r, c in enumerate(robot.params.task_rows):
        if c < 3:
            out[..., c] = v[..., r]
    return out


def arm_points(robot, q: np.ndarray) -> np.ndarray:
    """Polyline of the arm at ``q``: base origin, every joint origin, tool point (m, 3)."""
    origins, _, _, tip, _ = chain.link_frames(robot.params, np.asarray(q, dtype=float))
    return np.vstack([np.zeros(3), origins, tip])


def frame_indices(n_samples: int, fps: int = MAX_FPS,
                  seconds: float = VIDEO_SECONDS) -> np.ndarray:
    """Log rows shown as frames: evenly spread, at most ``fps · seconds`` of them."""
    count = int(min(n_samples, max(1, round(fps * seconds))))
    return np.unique(np.linspace(0, n_samples - 1, count).round().astype(int))


def _view_box(points: np.ndarray, pad: float = 0.15) -> tuple[np.ndarray, np.ndarray, float]:
    lo, hi = points.min(axis=0), points.max(axis=0)
    size = float(max(np.max(hi - lo), 1e-3))
    centre = 0.5 * (lo + hi)
    half = 0.5 * size * (1.0 + 2.0 * pad)
    return centre - half, centre + half, 2.0 * half


def _phi_grid(surface, X: np.ndarray) -> np.ndarray:
    """φ at every point of ``X`` (..., 3) (NaN where it is not finite)."""
    S = surface.params
    flat = X.reshape(-1, 3)
    out = np.empty(flat.shape[0])
    for i, x in enumerate(flat):
        out[i] = surface_eval(S, np.ascontiguousarray(x))[0]
    out[~np.isfinite(out)] = np.nan
    return out.reshape(X.shape[:-1])


def surface_patch(surface, centre: np.ndarray, normal: np.ndarray, half: float):
    """Grid points of the surface near ``centre``: a tangent-plane grid projected onto it."""
    n = normal / np.linalg.norm(normal)
    a = np.eye(3)[int(np.argmin(np.abs(n)))]
    e1 = a - (a @ n) * n
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(n, e1)
    s = np.linspace(-half, half, 25)
    P = np.full((s.size, s.size, 3), np.nan)
    for i, u in enumerate(s):
        for j, v in enumerate(s):
            try:
                P[i, j] = surface.project(centre + u * e1 + v * e2)
            except ValueError:
                continue
    return P


def _draw_2d(ax, result, rows, idx):
    robot = result.built.robot
    log = result.log
    i, j = (robot.params.task_rows[r] for r in rows[:2])
    arms = np.array([arm_points(robot, log.q[k]) for k in idx])
    lo, hi, size = _view_box(arms.reshape(-1, 3))
    other = next(c for c in range(3) if c not in (i, j))
    u = np.linspace(lo[i], hi[i], GRID)
    v = np.linspace(lo[j], hi[j], GRID)
    U, V = np.meshgrid(u, v)
    X = np.zeros((*U.shape, 3))
    X[..., i], X[..., j] = U, V
    X[..., other] = float(np.mean(arms[:, -1, other]))
    phi = _phi_grid(result.built.surface, X)
    ax.contourf(U, V, phi, levels=[-np.inf, 0.0], colors=["#b8d8b8"], alpha=0.6)
    ax.contour(U, V, phi, levels=[0.0], colors=["#2e7d32"], linewidths=1.5)
    tips = np.array([arm_points(robot, q)[-1] for q in log.q[:: max(1, len(log.t) // 400)]])
    ax.plot(tips[:, i], tips[:, j], ":", color="0.5", lw=0.8, label="tool path")
    ax.set_xlim(lo[i], hi[i])
    ax.set_ylim(lo[j], hi[j])
    ax.set_aspect("equal")
    names = "xyz"
    ax.set_xlabel(f"{names[i]} [m]")
    ax.set_ylabel(f"{names[j]} [m]")
    (arm,) = ax.plot([], [], "-o", color="#455a64", lw=3, ms=4)
    scale = ARROW_FRACTION * size
    quivers = [ax.quiver([0], [0], [0], [0], color=c, angles="xy", scale_units="xy", scale=1,
                         width=0.006, label=lab)
               for c, lab in (("#1565c0", "true normal"), ("#ef6c00", "estimated normal"),
                              ("#c62828", "reaction λn"))]
    ax.legend(loc="upper right", fontsize=7)

    def update(frame, vectors):
        pts = arms[frame]
        arm.set_data(pts[:, i], pts[:, j])
        tip = pts[-1]
        for qv, vec in zip(quivers, vectors, strict=True):
            qv.set_offsets([[tip[i], tip[j]]])
            qv.set_UVC([vec[i] * scale], [vec[j] * scale])
        return [arm, *quivers]

    return update


def _draw_3d(ax, result, idx):
    robot = result.built.robot
    log = result.log
    arms = np.array([arm_points(robot, log.q[k]) for k in idx])
    lo, hi, size = _view_box(arms.reshape(-1, 3))
    tips = arms[:, -1]
    centre = tips.mean(axis=0)
    normal = _task_to_world(robot, np.nanmean(log.normal, axis=0))
    if not np.linalg.norm(normal) > 0:
        normal = np.array([0.0, 0.0, 1.0])
    P = surface_patch(result.built.surface, centre, normal, 0.5 * size)
    ax.plot_surface(P[..., 0], P[..., 1], P[..., 2], color="#81c784", alpha=0.35,
                    linewidth=0)
    ax.plot(tips[:, 0], tips[:, 1], tips[:, 2], ":", color="0.4", lw=0.8)
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_zlim(lo[2], hi[2])
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_zlabel("z [m]")
    (arm,) = ax.plot([], [], [], "-o", color="#455a64", lw=3, ms=4)
    scale = ARROW_FRACTION * size
    colors = ("#1565c0", "#ef6c00", "#c62828")
    labels = ("true normal", "estimated normal", "reaction λn")
    lines = [ax.plot([], [], [], "-", color=c, lw=2.5, label=lab)[0]
             for c, lab in zip(colors, labels, strict=True)]
    ax.legend(loc="upper right", fontsize=7)

    def update(frame, vectors):
        pts = arms[frame]
        arm.set_data(pts[:, 0], pts[:, 1])
        arm.set_3d_properties(pts[:, 2])
        tip = pts[-1]
        for line, vec in zip(lines, vectors, strict=True):
            end = tip + scale * vec
            line.set_data([tip[0], end[0]], [tip[1], end[1]])
            line.set_3d_properties([tip[2], end[2]])
        return [arm, *lines]

    return update


def animate(result, path, *, fps: int = MAX_FPS, seconds: float = VIDEO_SECONDS) -> Path:
    """Write an animated GIF of a run.

    Parameters
    ----------
    result : palpate.run.RunResult
        A finished run (any plant).
    path : str or Path
        Output file (``.gif``); written through a temporary file and an atomic rename.
    fps : int, default 15
        Frame rate (at most 15).
    seconds : float, default 10
        Video length; the log is subsampled to ``fps · seconds`` frames (fewer for short
        logs).

    Returns
    -------
    Path
        The written file.

    Raises
    ------
    ValueError
        When the log is empty.
    """
    path = Path(path)
    log = result.log
    if len(log.t) == 0:
        raise ValueError("animate: the run has no samples")
    fps = int(min(max(fps, 1), MAX_FPS))
    robot = result.built.robot
    idx = frame_indices(len(log.t), fps, seconds)
    rows = _position_codes(robot)
    fig = Figure(figsize=(6.0, 5.0), dpi=DPI)
    FigureCanvasAgg(fig)
    if len(rows) >= 3:
        ax = fig.add_subplot(projection="3d")
        update = _draw_3d(ax, result, idx)
    else:
        ax = fig.add_subplot()
        update = _draw_2d(ax, result, rows, idx)
    title = ax.set_title("")
    lam = np.nan_to_num(log.lam)
    force_scale = 1.0 / max(float(np.max(np.abs(lam))), 1e-12)
    n_true = _task_to_world(robot, log.normal)
    n_hat = _task_to_world(robot, log.J_hat)

    def step(f):
        k = idx[f]
        vectors = (n_true[k], n_hat[k], n_true[k] * lam[k] * force_scale)
        artists = update(f, vectors)
        title.set_text(f"{result.built.scenario.name}  t = {log.t[k]:.2f} s  "
                       f"λ = {lam[k]:.3g} N  λ̂ = {log.lam_hat[k]:.3g} N")
        return [*artists, title]

    anim = FuncAnimation(fig, step, frames=len(idx), interval=1000.0 / fps, blit=False)
    with atomic_output(path, suffix=".gif") as tmp:
        anim.save(tmp, writer=PillowWriter(fps=fps), dpi=DPI)
        os.chmod(tmp, 0o644)
    return path
