"""Atomic file writes and small image helpers."""
from __future__ import annotations

import contextlib
import os
import tempfile

import numpy as np


@contextlib.contextmanager
def atomic_path(path, suffix=""):
    """Yield a temporary path next to ``path``; rename it over ``path`` only if the block succeeds.

    Readers never see a half-written file, and an interrupted write leaves the old file intact.
    """
    path = os.fspath(path)
    d = os.path.dirname(os.path.abspath(path))
    os.makedirs(d, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=".tmp-", suffix=suffix, dir=d)
    os.close(fd)
    try:
        yield tmp
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp creates 0600; give the file the usual permissions
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.remove(tmp)
        raise


def tonemap(img, exposure: float = 1.0) -> np.ndarray:
    """Linear HDR ``(H, W, 3)`` to display ``[0, 1]`` float32: exposure, Reinhard-free clamp, sRGB OETF."""
    x = np.clip(np.asarray(img, dtype=np.float32) * exposure, 0.0, 1.0)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055).astype(np.float32)


def write_png(path, img01) -> None:
    """Write a ``[0, 1]`` float ``(H, W, 3)`` or ``(H, W)`` image as 8-bit PNG, atomically."""
    import matplotlib.image as mpimg

    a = np.clip(np.asarray(img01, dtype=np.float32), 0, 1)
    with atomic_path(path, suffix=".png") as tmp:
        mpimg.imsave(tmp, a, cmap="gray" if a.ndim == 2 else None, vmin=0, vmax=1, format="png")


def save_npz_atomic(path, **arrays) -> None:
    """``np.savez`` through :func:`atomic_path`."""
    with atomic_path(path, suffix=".npz") as tmp:
        with open(tmp, "wb") as f:
            np.savez(f, **arrays)
