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


def wireframe_png(path, camera, image01, positions, faces, title=None, color="#00e5ff", linewidth=None) -> None:
    """The edges of ``faces (m, 3)`` over ``positions (n, 3)`` drawn on a tone-mapped ``image01 (H, W, 3)``."""
    from matplotlib.collections import LineCollection

    from prt.io import atomic_path

    plt = _plt()
    f = np.asarray(faces)
    e = np.unique(np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1), axis=0)
    xy, front = project_points(camera, positions)
    e = e[front[e[:, 0]] & front[e[:, 1]]]
    if linewidth is None:  # thinner lines for denser meshes, so a 10,201-vertex grid is not a solid fill
        linewidth = float(np.clip(25.0 / np.sqrt(max(len(e), 1)), 0.06, 0.5))
    H, W = image01.shape[:2]
    fig = plt.figure(figsize=(W / 100, H / 100), dpi=100 * max(1, 300 // max(W, H)))
    ax = fig.add_axes([0, 0, 1, 1])
    ax.imshow(np.clip(image01, 0, 1), extent=(0, W, H, 0), interpolation="nearest")
    ax.add_collection(LineCollection(xy[e], colors=color, linewidths=linewidth, alpha=0.8))
    ax.set_xlim(0, W)
    ax.set_ylim(H, 0)
    ax.set_axis_off()
    if title:
        ax.text(3, 10, title, color="white", fontsize=5, bbox=dict(facecolor="black", alpha=0.5, pad=1, lw=0))
    with atomic_path(path, suffix=".png") as tmp:
        fig.savefig(tmp, format="png")
    plt.close(fig)


def sweep_plot(path, series, xlabel, ylabel, title=None, logx=False, logy=False, hline=None, invert=False) -> None:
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
