"""Pictures of the map: a 3-D matplotlib figure (``map.png``) and the interactive plotly
view of ``report.html`` (:func:`plotly_view`, inlined: no outside load)."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def normal_std_deg(cmap) -> np.ndarray:
    """Each sample's normal standard deviation, the root of its largest variance [deg]."""
    return np.degrees(np.sqrt(np.linalg.eigvalsh(cmap.normal_cov)[:, -1]))


def plot_map(result, folder: Path) -> Path:
    """``map.png``: the samples coloured by their normal's uncertainty, the fitted mesh,
    the true surface near the map as a wireframe outline."""
    from palpate.animate import surface_patch
    from palpate.report import _pyplot, _save

    plt = _pyplot()
    cmap = result.cmap
    fig = plt.figure(figsize=(7, 5.5))
    ax = fig.add_subplot(projection="3d")
    if len(result.faces):
        ax.plot_trisurf(*result.vertices.T, triangles=result.faces, color="#90caf9",
                        alpha=0.45, linewidth=0)
    if result.surface is not None:
        centre = cmap.points.mean(axis=0)
        size = float(np.ptp(cmap.points, axis=0).max()) or 0.05
        P = surface_patch(result.surface, centre, result.fit.n0, 0.6 * size)
        ax.plot_wireframe(P[..., 0], P[..., 1], P[..., 2], color="0.45", linewidth=0.4,
                          rstride=3, cstride=3, label="true surface")
    sc = ax.scatter(*cmap.points.T, c=normal_std_deg(cmap), cmap="viridis", s=6,
                    label="map samples")
    fig.colorbar(sc, ax=ax, shrink=0.6, label="normal std [deg]")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_zlabel("z [m]")
    ax.legend(fontsize=7)
    ax.set_title("Surface map: samples, fitted surface (blue), true surface (grey)")
    return _save(fig, Path(folder) / "map.png")


def plotly_view(folder: Path) -> str | None:
    """The interactive 3-D view of a run folder's ``map.nc`` and ``surface.ply`` as an HTML
    fragment (a ``<div>`` and its inline ``<script>``; plotly.js itself not included:
    :func:`plotly_library`), or None without a map or without plotly."""
    folder = Path(folder)
    if not (folder / "map.nc").is_file():
        return None
    try:
        import h5netcdf
        import plotly.graph_objects as go
    except ImportError:
        return None
    with h5netcdf.File(folder / "map.nc", "r") as nc:
        points = np.asarray(nc.variables["point"][...])
        cov = np.asarray(nc.variables["normal_cov"][...])
    std = np.degrees(np.sqrt(np.linalg.eigvalsh(cov)[:, -1]))
    traces = [go.Scatter3d(x=points[:, 0], y=points[:, 1], z=points[:, 2], mode="markers",
                           name="map samples",
                           marker={"size": 2, "color": std, "colorscale": "Viridis",
                                   "colorbar": {"title": "normal std [deg]"}})]
    if (folder / "surface.ply").is_file():
        import trimesh

        mesh = trimesh.load(folder / "surface.ply", process=False)
        v, f = np.asarray(mesh.vertices), np.asarray(mesh.faces)
        traces.append(go.Mesh3d(x=v[:, 0], y=v[:, 1], z=v[:, 2], i=f[:, 0], j=f[:, 1],
                                k=f[:, 2], opacity=0.5, color="#64b5f6",
                                name="fitted surface"))
    fig = go.Figure(traces)
    fig.update_layout(scene={"aspectmode": "data", "xaxis_title": "x [m]",
                             "yaxis_title": "y [m]", "zaxis_title": "z [m]"},
                      margin={"l": 0, "r": 0, "t": 30, "b": 0}, height=560,
                      title="Surface map (drag to turn)")
    return fig.to_html(full_html=False, include_plotlyjs=False, div_id="map-3d",
                       config={"displaylogo": False, "responsive": True})


def plotly_library() -> str:
    """plotly.js, the offline bundle that the plotly package ships."""
    from plotly.offline import get_plotlyjs

    return get_plotlyjs()
