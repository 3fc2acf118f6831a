"""Pictures: tone-mapped images, mesh wireframes over an image, sweep plots (matplotlib, Agg)."""
from __future__ import annotations

import numpy as np


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def project_points(camera, points) -> tuple[np.ndarray, np.ndarray]:
    """World points ``(n, 3)`` to pixel coordinates ``(n, 2) float64`` (x right, y down) through the
    Mitsuba perspective camera, and ``(n,) bool`` in front of the camera."""
    from prt.render.camera import camera_frame

    F = camera_frame(camera)
    q = (np.asarray(points, np.float64) - np.asarray(camera.origin, np.float64)) @ F.T  # (n, 3) camera coords
    z = q[:, 2]
    front = z > 1e-9
    zs = np.where(front, z, 1.0)
    tx = np.tan(np.deg2rad(camera.fov) / 2)
    aspect = camera.width / camera.height
    sx = (1 - q[:, 0] / zs / tx) / 2
    sy = (1 - q[:, 1] / zs / (tx / aspect)) / 2
    return np.stack([sx * camera.width, sy * camera.height], axis=1), front


def wireframe_png(path, camera, image01, positions, faces, *, title=None, color="#00e5ff", alpha=0.8,
                  linewidth=None, upscale=1, dpi=100, hidden_by=None) -> None:
    """The edges of ``faces (m, 3)`` over ``positions (n, 3)``, projected through ``camera``, drawn on a
    tone-mapped ``image01 (H, W, 3)``.

    Edges with an end behind the camera are left out; with ``hidden_by`` (meshes ``[(positions, faces),
    ...]``, e.g. ``scene.meshes()``) so are edges whose midpoint is hidden from the camera by any of them.
    The picture is ``upscale`` times the image's size; ``dpi`` sets how large a point is in it (``linewidth``
    and the title's font are in points): ``dpi = 100 * upscale`` scales lines with the picture, ``dpi = 100``
    keeps them as thin as on the image. ``linewidth=None``: thinner lines for denser meshes.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.collections import LineCollection
    from matplotlib.figure import Figure

    from prt.io import atomic_path
    from prt.refine.subdivide import unique_edges

    positions = np.asarray(positions)
    e = unique_edges(faces)
    xy, front = project_points(camera, positions)
    keep = front[e[:, 0]] & front[e[:, 1]]
    if hidden_by is not None:
        from prt.geometry.raytrace import RayCaster

        mid = 0.5 * (positions[e[:, 0]] + positions[e[:, 1]])
        o = np.asarray(camera.origin, np.float64)
        d = mid - o
        dist = np.linalg.norm(d, axis=1)
        hit = RayCaster(hidden_by).intersect(np.broadcast_to(o, d.shape), d / dist[:, None])
        keep &= ~((hit["geom"] >= 0) & (hit["t"] < dist * (1 - 1e-3)))
    e = e[keep]
    if linewidth is None:  # thinner lines for denser meshes, so a 10,201-vertex grid is not a solid fill
        linewidth = float(np.clip(25.0 / np.sqrt(max(len(e), 1)), 0.06, 0.5))
    H, W = image01.shape[:2]
    fig = Figure(figsize=(W * upscale / dpi, H * upscale / dpi), dpi=dpi)
    FigureCanvasAgg(fig)
    ax = fig.add_axes([0, 0, 1, 1])
    ax.imshow(np.clip(image01, 0, 1), extent=(0, W, H, 0), interpolation="nearest")
    ax.add_collection(LineCollection(xy[e], colors=color, linewidths=linewidth, alpha=alpha))
    ax.set_xlim(0, W)
    ax.set_ylim(H, 0)
    ax.set_axis_off()
    if title:
        ax.text(3, 10, title, color="white", fontsize=5, bbox=dict(facecolor="black", alpha=0.5, pad=1, lw=0))
    with atomic_path(path, suffix=".png") as tmp:
        fig.savefig(tmp, dpi=dpi, format="png")


def sweep_plot(path, series, *, xlabel, ylabel, title=None, logx=False, logy=False, hline=None) -> None:
    """Lines of ``series = {label: (x, y)}`` (markers at points); optional horizontal line
    ``hline = (y, label)``."""
    from prt.io import atomic_path

    plt = _plt()
    fig, ax = plt.subplots(figsize=(5.2, 3.6), dpi=110)
    for label, (x, y) in series.items():
        x, y = np.asarray(x, float), np.asarray(y, float)
        o = np.argsort(x)
        ax.plot(x[o], y[o], marker="o", ms=3, lw=1.2, label=label)
    if hline is not None:
        ax.axhline(hline[0], color="grey", ls="--", lw=0.8, label=hline[1])
    if logx:
        ax.set_xscale("log")
    if logy:
        ax.set_yscale("log")
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    if title:
        ax.set_title(title, fontsize=9)
    ax.grid(True, alpha=0.3, which="both")
    ax.legend(fontsize=7)
    fig.tight_layout()
    with atomic_path(path, suffix=".png") as tmp:
        fig.savefig(tmp, format="png")
    plt.close(fig)


def relighting_plot(path, series, *, windows=(), title=None, ylabel="mesh RMSE") -> None:
    """Mesh error against rotation angle: lines of ``series = {label: (angles_deg, errors)}`` (sorted by
    angle, markers at points), each family window ``(label, half-width in degrees)`` of ``windows``
    shaded as ``[-w, +w]``."""
    from prt.io import atomic_path

    plt = _plt()
    fig, ax = plt.subplots(figsize=(6.0, 3.6), dpi=110)
    for i, (label, w) in enumerate(windows):
        ax.axvspan(-float(w), float(w), color="tab:blue", alpha=0.10 + 0.05 * (i == 0), lw=0,
                   label=f"window {label}")
    for label, (x, y) in series.items():
        x, y = np.asarray(x, float), np.asarray(y, float)
        o = np.argsort(x)
        ax.plot(x[o], y[o], marker="o", ms=2.5, lw=1.1, label=label,
                color="black" if label == "uniform" else None, ls="--" if label == "uniform" else "-")
    ax.set_xlabel("rotation of the environment about +y (degrees)")
    ax.set_ylabel(ylabel)
    ax.set_xlim(-180, 180)
    ax.set_xticks(range(-180, 181, 45))
    if title:
        ax.set_title(title, fontsize=9)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=6)
    fig.tight_layout()
    with atomic_path(path, suffix=".png") as tmp:
        fig.savefig(tmp, format="png")
    plt.close(fig)
