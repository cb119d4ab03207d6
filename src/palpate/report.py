"""Figures (equivalents of the paper's Figs. 3-7 and 9-14) and the NetCDF time series."""

from __future__ import annotations

from pathlib import Path

import numpy as np

import palpate
from palpate.atomic import atomic_output
from palpate.metrics import angle_between_deg


def _pyplot():
    """matplotlib's pyplot on the file backend, imported only when a figure is drawn (it
    is a third of the start-up of a run without figures)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


UNITS = {"x": "m", "y": "m", "z": "m", "rx": "rad", "ry": "rad", "rz": "rad"}


def _contents(result):
    """The time series of a run as ``(coords, data, attrs)``: per name ``(dims, values,
    attributes)``, in the form of ``xarray.Dataset``'s arguments."""
    log = result.log
    robot = result.built.robot
    coords = {"time": ("time", log.t, {"units": "s"}),
              "joint": ("joint", list(robot.joint_names), {}),
              "task": ("task", list(robot.task_names), {})}
    jv = ("time", "joint")
    tv = ("time", "task")
    data = {
        "q": (jv, log.q, {"units": "rad", "long_name": "true joint position"}),
        "qd": (jv, log.qd, {"units": "rad/s", "long_name": "true joint velocity"}),
        "y": (jv, log.y, {"units": "rad", "long_name": "joint reading seen by the controller"}),
        "qd_hat": (jv, log.qd_hat, {"units": "rad/s", "long_name": "observer velocity"}),
        "q_d": (jv, log.q_d, {"units": "rad", "long_name": "joint reference"}),
        "tau": (jv, log.tau, {"units": "N m", "long_name": "joint torque command"}),
        "x": (tv, log.x, {"units": "m or rad", "long_name": "true task coordinates"}),
        "x_d": (tv, log.x_d, {"units": "m or rad", "long_name": "planned task coordinates"}),
        "normal": (tv, log.normal, {"units": "1", "long_name": "true surface normal J_phi_x"}),
        "J_hat": (tv, log.J_hat, {"units": "1", "long_name": "estimated normal"}),
        "lam": ("time", log.lam, {"units": "N", "long_name": "true contact force"}),
        "lam_hat": ("time", log.lam_hat, {"units": "N", "long_name": "estimated force (23)"}),
        "lam_d": ("time", log.lam_d, {"units": "N", "long_name": "desired force"}),
        "phi": ("time", log.phi, {"units": "m", "long_name": "constraint value"}),
        "impulse": ("time", log.impulse, {"units": "N s",
                                          "long_name": "contact impulse of the sample"}),
        "phase": ("time", log.phase, {"units": "1", "long_name": "the controller's contact "
                                      "phase (palpate.control.phases.PHASE_NAMES index)"}),
        "stop": ("time", log.stop, {"units": "1", "long_name": "safe-stop reason of the "
                                    "supervisor (palpate.status.Status code, 0: none)"}),
        "brake": ("time", log.brake, {"units": "1", "long_name": "brakes engaged (1)"}),
        "held": ("time", log.held, {"units": "1", "long_name": "reading replaced by the last "
                                    "valid one (1)"}),
    }
    sc = result.built.scenario
    if sc.friction_observer:
        data["mu_hat"] = ("time", log.mu_hat, {"units": "1", "long_name": "estimated contact "
                                              "friction coefficient (observer.friction)"})
    if sc.controller.adapts_stiffness:
        data["k_hat"] = ("time", log.k_hat, {"units": "N/m", "long_name": "estimated surface "
                                            "stiffness (controller.stiffness_adaptation)"})
    attrs = {
        "scenario_json": sc.model_dump_json(),
        "palpate_version": palpate.__version__,
        "seed": sc.seed,
        "status": result.message,
    }
    return coords, data, attrs


def to_dataset(result):
    """``xarray.Dataset`` of the log; units and the resolved scenario in the attributes."""
    import xarray as xr

    coords, data, attrs = _contents(result)
    return xr.Dataset(data, coords=coords, attrs=attrs)


def write_netcdf_atomic(result, path: Path) -> None:
    """Write the time series (:func:`to_dataset`'s content) to ``path`` as netCDF-4
    through a temporary file and an atomic rename.

    Written with h5netcdf directly: the file is the one xarray writes, and importing
    xarray (with pandas) cost a run 0.45 s.
    """
    import h5netcdf
    import h5py

    coords, data, attrs = _contents(result)
    with atomic_output(path) as tmp, h5netcdf.File(tmp, "w") as nc:
        nc.dimensions = {name: len(values) for name, (_, values, _) in coords.items()}
        for name, (dims, values, var_attrs) in (*coords.items(), *data.items()):
            strings = isinstance(values, list)
            var = nc.create_variable(name, dims if isinstance(dims, tuple) else (dims,),
                                     dtype=h5py.string_dtype() if strings
                                     else np.asarray(values).dtype)
            var[...] = np.array(values, dtype=object) if strings else values
            var.attrs.update(var_attrs)
        nc.attrs.update(attrs)


def _save(fig, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    _pyplot().close(fig)
    return path


def _position_rows(result):
    return [r for r, c in enumerate(result.built.robot.params.task_rows) if c < 3]


def plot_path(result, out: Path) -> Path:
    """Fig. 3 / 9: path in the plane of the first two position coordinates."""
    plt = _pyplot()
    log = result.log
    names = result.built.robot.task_names
    i, j = _position_rows(result)[:2]
    fig, ax = plt.subplots(figsize=(5, 4.5))
    ax.plot(log.x[:, i], log.x[:, j], "-", label="real")
    ax.plot(log.x_d[:, i], log.x_d[:, j], "--", label="desired")
    ax.set_xlabel(f"{names[i]} [m]")
    ax.set_ylabel(f"{names[j]} [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.legend()
    ax.set_title("Position tracking in the plane")
    return _save(fig, out / "path.png")


def plot_path_3d(result, out: Path, count: int = 8) -> Path:
    """A spatial arm's path on the surface in 3-D: real and desired tool point, the true and
    estimated normals and the tool axis at ``count`` times."""
    from palpate.animate import surface_patch
    from palpate.metrics import tool_axes

    plt = _pyplot()
    log = result.log
    fig = plt.figure(figsize=(6, 5))
    ax = fig.add_subplot(projection="3d")
    size = float(np.ptp(log.x, axis=0).max()) or 0.05
    centre = np.nanmean(log.x, axis=0)
    normal = np.nanmean(log.normal, axis=0)
    if np.linalg.norm(normal) > 0:
        P = surface_patch(result.built.surface, centre, normal, 0.6 * size)
        ax.plot_surface(P[..., 0], P[..., 1], P[..., 2], color="#81c784", alpha=0.3,
                        linewidth=0)
    ax.plot(*log.x.T, "-", label="real")
    ax.plot(*log.x_d.T, "--", label="desired")
    picks = np.linspace(0, len(log.t) - 1, count).astype(int)
    axes = tool_axes(result.built, log.q[picks])
    arrow = 0.25 * size
    for label, vectors, color in (("true normal", log.normal[picks], "#1565c0"),
                                  ("estimated normal", log.J_hat[picks], "#ef6c00"),
                                  ("tool axis (reversed)", -axes, "#6a1b9a")):
        ax.quiver(*log.x[picks].T, *(arrow * vectors).T, color=color, label=label)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_zlabel("z [m]")
    ax.legend(fontsize=7)
    ax.set_title("Tool path on the surface")
    return _save(fig, out / "path.png")


def plot_tool_axis(result, out: Path) -> Path:
    """A spatial arm's ``tool_axis_angle_error_deg`` over time."""
    from palpate.metrics import tool_axis_angle_deg

    plt = _pyplot()
    log = result.log
    fig, ax = plt.subplots(figsize=(7, 3))
    ax.plot(log.t, tool_axis_angle_deg(result.built, log))
    ax.set_xlabel("t [s]")
    ax.set_ylabel("angle [deg]")
    ax.set_title("Angle between the tool axis and the true normal")
    return _save(fig, out / "tool_axis.png")


def plot_tracking(result, out: Path) -> tuple[Path, Path]:
    """Fig. 4-5 / 10-11: task coordinates against their references, and the errors."""
    plt = _pyplot()
    log = result.log
    names = result.built.robot.task_names
    n = len(names)
    fig, axes = plt.subplots(n, 1, figsize=(7, 2.2 * n), sharex=True)
    fig_e, axes_e = plt.subplots(n, 1, figsize=(7, 2.2 * n), sharex=True)
    for r in range(n):
        unit = UNITS[names[r]]
        axes[r].plot(log.t, log.x[:, r], "-", label="real")
        axes[r].plot(log.t, log.x_d[:, r], "--", label="desired")
        axes[r].set_ylabel(f"{names[r]} [{unit}]")
        scale = 1e3 if unit == "m" else 180.0 / np.pi
        axes_e[r].plot(log.t, (log.x[:, r] - log.x_d[:, r]) * scale)
        axes_e[r].set_ylabel(f"e_{names[r]} [{'mm' if unit == 'm' else 'deg'}]")
    axes[0].legend()
    axes[-1].set_xlabel("t [s]")
    axes_e[-1].set_xlabel("t [s]")
    axes[0].set_title("Task-space tracking")
    axes_e[0].set_title("Task-space tracking errors")
    return _save(fig, out / "tracking.png"), _save(fig_e, out / "tracking_errors.png")


def plot_force(result, out: Path) -> Path:
    """Fig. 6 / 12: desired, real and estimated force; tracking and estimation errors."""
    plt = _pyplot()
    log = result.log
    fig, axes = plt.subplots(3, 1, figsize=(7, 7), sharex=True)
    axes[0].plot(log.t, log.lam, "-", label="real λ")
    axes[0].plot(log.t, log.lam_d, "--", label="desired λ_d")
    axes[0].plot(log.t, log.lam_hat, ":", label="estimated λ̂")
    axes[0].set_ylabel("force [N]")
    axes[0].legend()
    axes[1].plot(log.t, log.lam - log.lam_d)
    axes[1].set_ylabel("λ − λ_d [N]")
    axes[2].plot(log.t, log.lam_hat - log.lam)
    axes[2].set_ylabel("λ̂ − λ [N]")
    axes[2].set_xlabel("t [s]")
    axes[0].set_title("Normal contact force")
    return _save(fig, out / "force.png")


def plot_normal(result, out: Path) -> tuple[Path, Path]:
    """Fig. 7 / 13: components of J_φx, real against estimated; and the angle error."""
    plt = _pyplot()
    log = result.log
    names = result.built.robot.task_names
    n = len(names)
    fig, axes = plt.subplots(n, 1, figsize=(7, 2.0 * n), sharex=True)
    for r in range(n):
        axes[r].plot(log.t, log.normal[:, r], "-", label="real")
        axes[r].plot(log.t, log.J_hat[:, r], "--", label="estimated")
        axes[r].set_ylabel(f"J_φx[{names[r]}]")
    axes[0].legend()
    axes[-1].set_xlabel("t [s]")
    axes[0].set_title("Surface normal estimate")
    fig_a, ax = plt.subplots(figsize=(7, 3))
    ax.plot(log.t, angle_between_deg(log.J_hat, log.normal))
    ax.set_xlabel("t [s]")
    ax.set_ylabel("angle [deg]")
    ax.set_title("Angle between estimated and true normal")
    return _save(fig, out / "normal.png"), _save(fig_a, out / "normal_angle.png")


def plot_normal_snapshots(result, out: Path, count: int = 6) -> Path:
    """Fig. 14: the estimated unit normal drawn at several times against the true one."""
    plt = _pyplot()
    log = result.log
    rows = _position_rows(result)
    fig = plt.figure(figsize=(5, 5))
    if len(rows) >= 3:
        ax = fig.add_subplot(projection="3d")
    else:
        ax = fig.add_subplot()
    picks = np.linspace(0, len(log.t) - 1, count).astype(int)
    cmap = plt.get_cmap("viridis")
    for c, k in enumerate(picks):
        v = log.J_hat[k, rows]
        color = cmap(c / max(1, count - 1))
        if len(rows) >= 3:
            ax.quiver(0, 0, 0, *v[:3], color=color, label=f"t = {log.t[k]:.1f} s")
        else:
            ax.arrow(0, 0, v[0], v[1], color=color, head_width=0.03, label=f"t = {log.t[k]:.1f} s")
    truth = log.normal[-1, rows]
    if len(rows) >= 3:
        ax.quiver(0, 0, 0, *truth[:3], color="red", linestyle="--", label="true (end)")
        ax.set_zlim(-1, 1)
    else:
        ax.arrow(0, 0, truth[0], truth[1], color="red", linestyle="--", label="true (end)")
        ax.set_aspect("equal")
    ax.set_xlim(-1, 1)
    ax.set_ylim(-1, 1)
    ax.legend(fontsize=7)
    ax.set_title("Estimated normal at several times")
    return _save(fig, out / "normal_snapshots.png")


def plot_stiffness_map(result, out: Path) -> Path:
    """The path coloured by the stiffness stage's k̂ (the contact samples; log colour
    scale). With an ``[inclusion]`` a second panel shows the k̂ map of
    :mod:`palpate.palpation` with its fitted peak and the true centre."""
    from matplotlib.colors import LogNorm

    from palpate import palpation

    plt = _pyplot()
    log, built = result.log, result.built
    i, j = _position_rows(result)[:2]
    names = built.robot.task_names
    ok = np.isfinite(log.k_hat) & (log.k_hat > 0)
    found = (palpation.run_map(built, log) if built.scenario.inclusion is not None
             else None)
    panels = 2 if found is not None else 1
    fig, axes = plt.subplots(1, panels, figsize=(5.2 * panels, 4.5), squeeze=False)
    k = log.k_hat[ok]
    series = [("stage's k̂ along the path", log.x[ok, i], log.x[ok, j], k)]
    if found is not None:
        m, fit = found
        pts = palpation.map_points(m)
        series.append(("k̂ map (plane-referenced) and its bump fit", pts[:, i], pts[:, j],
                       m.k))
    values = np.concatenate([s[3] for s in series])
    norm = LogNorm(vmin=max(np.nanpercentile(values, 1), 1e-9),
                   vmax=max(np.nanpercentile(values, 99.9), 2e-9))
    for ax, (title, a, b, c) in zip(axes[0], series, strict=True):
        art = ax.scatter(a, b, c=c, s=2, cmap="viridis", norm=norm, rasterized=True)
        ax.set_xlabel(f"{names[i]} [m]")
        ax.set_ylabel(f"{names[j]} [m]")
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_title(title, fontsize=9)
        fig.colorbar(art, ax=ax, label="k̂ [N/m]")
    if found is not None:
        spec, sc = built.scenario.inclusion, built.scenario
        true = palpation.center_point(spec, sc.seed)
        peak = palpation.peak_point(m, fit)
        ax = axes[0][1]
        ax.plot(true[i], true[j], "x", color="red", ms=10, label="true centre")
        ax.plot(peak[i], peak[j], "+", color="black", ms=12, mew=2, zorder=5,
                label=f"fitted peak (ratio {fit.ratio:.2f})")
        ax.legend(fontsize=7, loc="upper right")
    return _save(fig, out / "stiffness_map.png")


def plot_all(result, out: Path) -> list[Path]:
    """Every figure of a run, written into ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    if len(result.log.t) < 2:
        return []
    spatial = result.built.robot.spatial
    paths = [plot_path_3d(result, out) if spatial else plot_path(result, out)]
    if spatial:
        paths.append(plot_tool_axis(result, out))
    paths += plot_tracking(result, out)
    paths.append(plot_force(result, out))
    paths += plot_normal(result, out)
    paths.append(plot_normal_snapshots(result, out))
    if np.any(np.isfinite(result.log.k_hat)):  # the stiffness stage ran
        paths.append(plot_stiffness_map(result, out))
    return paths
