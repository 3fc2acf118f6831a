"""Image metrics between a test image and a reference, over a mask of pixels covered by geometry.

Mask convention: every comparison with Mitsuba uses :func:`comparison_mask`, the one definition:
:func:`coverage_mask` of the PRT render, the pixels whose every sub-sample hits geometry
(``RenderResult.coverage == 1``), eroded by one pixel (``DEFAULT_ERODE``), and the reference's AOV
mask (its pixel-centre ray hits geometry). Where no PRT render is at hand (the reference's own noise,
its exposure), :func:`reference_mask` erodes the reference's AOV mask the same way. Silhouette pixels,
part geometry and part environment, are left out: there PRT's box-filtered jittered samples and
Mitsuba's differ by where each sample lands, not by shading. Environment pixels are left out
because both renderers show the same lat-long lookup there.

Every function validates its inputs early (shapes, finiteness, an empty mask) and reduces in float64.
"""
from __future__ import annotations

import numpy as np

from prt.errors import InputError


def _pair(test, ref, mask, name):
    a = np.asarray(test)
    b = np.asarray(ref)
    if a.ndim != 3 or a.shape[-1] != 3:
        raise InputError(f"{name}: test image must be (H, W, 3), got shape {a.shape}")
    if a.shape != b.shape:
        raise InputError(f"{name}: test image {a.shape} and reference {b.shape} differ in shape "
                         "(render both at the same camera resolution)")
    if not np.isfinite(a).all():
        raise InputError(f"{name}: test image has {int((~np.isfinite(a)).sum())} NaN/Inf values")
    if not np.isfinite(b).all():
        raise InputError(f"{name}: reference has {int((~np.isfinite(b)).sum())} NaN/Inf values")
    if mask is None:
        m = np.ones(a.shape[:2], bool)
    else:
        m = np.asarray(mask)
        if m.shape != a.shape[:2]:
            raise InputError(f"{name}: mask shape {m.shape} does not match the image's {a.shape[:2]}")
        m = m.astype(bool)
        if not m.any():
            raise InputError(f"{name}: the mask selects no pixel (no geometry in view?)")
    return a.astype(np.float64), b.astype(np.float64), m


#: pixels of erosion of the full-coverage mask: PRT's few jittered samples can all hit a pixel that
#: geometry covers only in part (measured: the ground plane's near and far edges showed 10-30 %
#: errors against Mitsuba's many-sample box filter); one pixel of erosion removes them
DEFAULT_ERODE = 1


def coverage_mask(render_result, full: bool = True, erode: int = DEFAULT_ERODE) -> np.ndarray:
    """``(H, W) bool`` pixels covered by geometry in a PRT :class:`prt.render.RenderResult`:
    every sub-sample hits (``coverage == 1``) when ``full``, else the pixel-centre ray hits;
    then eroded by ``erode`` pixels (3 x 3 neighbourhood), so silhouette-adjacent pixels are out."""
    if full:
        m = np.asarray(render_result.coverage) >= 1.0
    else:
        m = np.asarray(render_result.object_id) >= 0
    if erode:
        from scipy.ndimage import binary_erosion

        m = binary_erosion(m, np.ones((3, 3), bool), iterations=int(erode), border_value=0)
    return m


def reference_mask(reference, erode: int = DEFAULT_ERODE) -> np.ndarray:
    """``(H, W) bool`` the reference's own pixels covered by geometry (its AOV mask: the pixel-centre ray
    hits), eroded by ``erode`` pixels like :func:`coverage_mask`: the mask where no PRT render is at hand
    (the reference's own noise, its tone-mapping exposure)."""
    m = np.asarray(reference.mask, bool)
    if erode:
        from scipy.ndimage import binary_erosion

        m = binary_erosion(m, np.ones((3, 3), bool), iterations=int(erode), border_value=0)
    return m


def comparison_mask(render_result, reference) -> np.ndarray:
    """``(H, W) bool`` the one mask of every comparison of a PRT render with a Mitsuba reference:
    :func:`coverage_mask` of the PRT render (full coverage, eroded by ``DEFAULT_ERODE`` pixels, so
    silhouette pixels are out) AND the reference's AOV mask (its pixel-centre ray hits geometry).

    ``render_result``: a :class:`prt.render.RenderResult` (``coverage (H, W)``); ``reference``: a
    :class:`harness.mitsuba.reference.ReferenceResult` (``mask (H, W) bool``)."""
    m = coverage_mask(render_result)
    r = np.asarray(reference.mask, bool)
    if r.shape != m.shape:
        raise InputError(f"comparison_mask: PRT render {m.shape} and reference {r.shape} differ in shape "
                         "(render both at the same camera resolution)")
    return m & r


def rmse(test, ref, mask=None) -> float:
    """Root mean squared error over the masked pixels and the 3 channels."""
    a, b, m = _pair(test, ref, mask, "rmse")
    return float(np.sqrt(((a[m] - b[m]) ** 2).mean()))


def rel_rmse(test, ref, mask=None) -> float:
    """RMSE divided by the mean of the reference over the masked pixels and channels."""
    a, b, m = _pair(test, ref, mask, "rel_rmse")
    mean = float(b[m].mean())
    if not mean > 0:
        raise InputError(f"rel_rmse: the reference's masked mean is {mean}; relative error is undefined")
    return float(np.sqrt(((a[m] - b[m]) ** 2).mean()) / mean)


def mean_ratio(test, ref, mask=None) -> float:
    """Masked mean of the test image over the reference's, minus nothing: 1 is no overall bias."""
    a, b, m = _pair(test, ref, mask, "mean_ratio")
    return float(a[m].mean() / b[m].mean())


def exposure_from(ref, mask=None, percentile: float = 99.0, target: float = 0.9) -> float:
    """Tone-mapping exposure that maps the ``percentile`` of the reference's masked mean-RGB to ``target``.

    Used for both images of a comparison (PNGs and SSIM), so they are tone-mapped identically.
    """
    b = np.asarray(ref, np.float64)
    m = np.ones(b.shape[:2], bool) if mask is None else np.asarray(mask, bool)
    vals = b[m].mean(axis=-1) if m.any() else b.reshape(-1, 3).mean(axis=-1)
    p = float(np.percentile(vals, percentile)) if len(vals) else 1.0
    return target / p if p > 0 else 1.0


def ssim(test, ref, mask=None, exposure: float | None = None) -> float:
    """SSIM (scikit-image) of the two images tone-mapped identically to [0, 1] (``prt.io.tonemap`` at
    ``exposure``, default :func:`exposure_from` the reference), ``data_range=1``,
    ``channel_axis=-1``, ``full=True``; the SSIM map averaged over the mask."""
    from skimage.metrics import structural_similarity

    from prt.io import tonemap

    a, b, m = _pair(test, ref, mask, "ssim")
    if min(a.shape[:2]) < 7:
        raise InputError(f"ssim: images must be at least 7 x 7 pixels, got {a.shape[:2]}")
    e = exposure_from(b, m) if exposure is None else float(exposure)
    ta, tb = tonemap(a, e).astype(np.float64), tonemap(b, e).astype(np.float64)
    _, smap = structural_similarity(ta, tb, data_range=1.0, channel_axis=-1, full=True)
    return float(np.asarray(smap, np.float64).mean(axis=-1)[m].mean())


def flip(test, ref, mask=None) -> float | None:
    """Mean HDR-FLIP error (flip-evaluator) over the mask, or None when flip-evaluator is absent."""
    try:
        import flip_evaluator
    except ImportError:
        return None
    a, b, m = _pair(test, ref, mask, "flip")
    emap, _, _ = flip_evaluator.evaluate(np.maximum(b, 0).astype(np.float32), np.maximum(a, 0).astype(np.float32),
                                         "HDR", applyMagma=False)
    emap = np.asarray(emap, np.float64)
    if emap.ndim == 3:
        emap = emap[..., 0]
    return float(emap[m].mean())


def all_metrics(test, ref, mask=None, exposure=None) -> dict:
    """``{rmse, rel_rmse, ssim, flip}`` over the mask."""
    return {"rmse": rmse(test, ref, mask), "rel_rmse": rel_rmse(test, ref, mask),
            "ssim": ssim(test, ref, mask, exposure), "flip": flip(test, ref, mask)}


def write_heatmap(path, test, ref, mask=None, relative: bool = True, title: str | None = None,
                  vmax: float | None = None) -> None:
    """PNG heat map of the per-pixel error: ``|test - ref|`` (mean over channels), divided by the
    reference's masked mean when ``relative``; unmasked pixels are grey. Colour bar included."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from prt.io import atomic_path

    a, b, m = _pair(test, ref, mask, "write_heatmap")
    err = np.abs(a - b).mean(axis=-1)
    if relative:
        err = err / float(b[m].mean())
    shown = np.where(m, err, np.nan)
    if vmax is None:
        vmax = float(np.percentile(err[m], 99.5)) or 1e-6
    H, W = err.shape
    fig, ax = plt.subplots(figsize=(max(3.0, W / 80 + 1.2), max(2.5, H / 80)), dpi=100)
    cmap = matplotlib.colormaps["inferno"].with_extremes(bad=(0.5, 0.5, 0.5))
    im = ax.imshow(shown, cmap=cmap, vmin=0.0, vmax=vmax, interpolation="nearest")
    ax.set_axis_off()
    if title:
        ax.set_title(title, fontsize=8)
    cb = fig.colorbar(im, ax=ax, fraction=0.046, pad=0.04)
    cb.set_label("|error| / mean(reference)" if relative else "|error|", fontsize=7)
    cb.ax.tick_params(labelsize=6)
    with atomic_path(path, suffix=".png") as tmp:
        fig.savefig(tmp, format="png", bbox_inches="tight")
    plt.close(fig)
