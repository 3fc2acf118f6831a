"""The ``reproduce-paper --viewer`` hook: each scene's viewer built into ``DIR/<scene>/viewer/`` and linked
from the report; never into ``reports/published`` (the published report carries no viewer data)."""
from __future__ import annotations

import sys
import time
from pathlib import Path

from prt.errors import InputError

#: the published report's folder (relative to the repository root): no viewer data goes there
PUBLISHED = Path(__file__).resolve().parents[2] / "reports" / "published"


def check_viewer_out(out) -> None:
    """Refuse ``--viewer`` with an output folder inside ``reports/published`` (before any work)."""
    o = Path(out).resolve()
    if o == PUBLISHED or PUBLISHED in o.parents:
        raise InputError(f"--viewer: {out} is the published report; its viewer data stay out of the repository "
                         f"(build the viewer into another --out, e.g. reports/latest)")


def build_scene_viewer(scene, cfg, out) -> dict | None:
    """Build ``scene``'s viewer at the run's R and width (k = :class:`prt.config.PRTConfig`'s 200: the page
    relights with a few hundred terms, not the run's ``all``) into ``out/<scene>/viewer``; returns the
    report's link ``{"href", "mb", "seconds", "screenshot"}`` (the page's screenshot when a Chromium is
    found, else None), or None (with a line on stderr) when it cannot be built
    (over the size cap, say)."""
    import dataclasses

    from harness.paths import output_path, relative_name
    from harness.viewer.export import MB, ViewerConfig, build_viewer
    from prt.config import PRTConfig

    t0 = time.perf_counter()
    s = dataclasses.replace(scene, camera=scene.camera.resized(cfg.width))
    try:
        man = build_viewer(s, output_path(out, scene.name, "viewer"), ViewerConfig(), prt_cfg=PRTConfig(R=cfg.R))
    except InputError as exc:
        print(f"viewer of {scene.name} skipped: {exc}", file=sys.stderr)
        return None
    from harness.viewer.check import page_screenshot

    seconds = time.perf_counter() - t0
    shot = page_screenshot(output_path(out, scene.name, "viewer"), output_path(out, scene.name, "viewer", "screenshot.png"))
    return {"href": relative_name(scene.name) + "/viewer/index.html", "mb": man["bytes_total"] / MB,
            "seconds": seconds, "screenshot": relative_name(scene.name) + "/viewer/screenshot.png" if shot else None}
