"""``prt-harness bench --scale`` (issue 15): the sizes a user would try (a 50,000-face occluder,
adaptive budgets to 200,000 vertices, an 8192 x 4096 environment map, 32 alternate environments),
each in a fresh process so its peak RSS is its own, printed against the estimate :mod:`prt.memory`
makes before the work."""
from __future__ import annotations

import json
import os
import subprocess
import sys
import time

import numpy as np

from harness.bench import _line

#: the occluder of the scale scene: a torus of 250 x 100 quads = 50,000 faces over the paper's ground
SCALE_OCCLUDER = (250, 100)


#: adaptive refinement budgets of the scale run (R = 16); the time of the largest is compared with
#: the linear fit of the others
SCALE_BUDGETS = (25_000, 50_000, 100_000, 200_000)


#: alternate environments of the scale scene (the schema's maximum)
SCALE_ALTERNATES = 32


def scale_scene_text(faces_torus=SCALE_OCCLUDER, alternates: int = 0, sky_width: int = 512) -> str:
    """The paper scene with a torus occluder (``major x minor`` quads, two faces each) and
    ``alternates`` procedural skies as alternate environments (sun azimuth stepping round)."""
    M, m = faces_torus
    text = (f'name = "scale"\n[environment]\nsky = {{ sun_elevation = 30.0, sun_azimuth = 60.0, width = {sky_width} }}\n'
            '[camera]\norigin = [0.0, 2.2, 2.6]\ntarget = [0.0, 0.0, 0.0]\nfov = 45.0\nwidth = 64\nheight = 64\n'
            '[[object]]\nname = "ground"\ngrid = { size = 2.0, vertices = 41 }\nrefine = true\n'
            f'[[object]]\nname = "torus"\ntorus = {{ major_radius = 0.4, minor_radius = 0.12, major_sections = {M}, '
            f'minor_sections = {m} }}\ntranslate = [0.0, 0.3, 0.0]\nalbedo = [0.6, 0.6, 0.6]\n')
    for i in range(alternates):
        text += (f'[[environment.alternates]]\nsky = {{ sun_elevation = {20 + (i * 7) % 50}.0, '
                 f'sun_azimuth = {(i * 360 // max(alternates, 1)) % 360}.0, width = {sky_width} }}\n')
    return text


def _rss() -> int:
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024


def scale_probe(kind: str, arg: int = 0) -> dict:
    """One scale measurement in this process (run by :func:`_probe` in a fresh one): times, peak RSS
    growth over the process's peak before the work, and prt.memory's estimate made beforehand."""
    import dataclasses

    from prt import memory
    from prt.config import PRTConfig
    from prt.scene.build import load_scene_text
    from prt.transfer.precompute import warmup

    warmup()
    out = {}
    if kind == "occluder":
        cfg = PRTConfig(R=32)
        scene = load_scene_text(scale_scene_text())
        from prt.pipeline import render_prt

        render_prt(load_scene_text(scale_scene_text((8, 4))), cfg)  # kernels, caches
        t = time.perf_counter()
        est = memory.run_estimate(scene, cfg, nnz=memory.sample_scene(scene, cfg))
        out["estimate_s"] = time.perf_counter() - t
        rss0 = _rss()
        t = time.perf_counter()
        res = render_prt(scene, cfg)
        out.update(seconds=time.perf_counter() - t, timings=res.timings, faces=int(len(scene.objects[1].faces)),
                   vertices=res.vertices, data_bytes=res.data_bytes)
    elif kind == "refine":
        from prt.pipeline import object_transfer, render_prt
        from prt.refine.adaptive import refine_scene
        from prt.refine.config import RefineConfig
        from prt.scene.model import default_scene

        cfg = PRTConfig(R=16)
        scene = default_scene(41, 64, 64)
        refine_scene(default_scene(5, 8, 8), RefineConfig(vertices=100, base_vertices=5), cfg)  # kernels
        t = time.perf_counter()
        est = memory.run_estimate(scene, cfg, nnz=memory.sample_scene(scene, cfg), vertices={0: arg}, store_index=0)
        out["estimate_s"] = time.perf_counter() - t
        rss0 = _rss()
        t = time.perf_counter()
        rr = refine_scene(scene, RefineConfig(method="adaptive", criterion="paper", vertices=arg), cfg)
        t_ref = time.perf_counter() - t
        transfers = [rr.transfer, object_transfer(rr.scene, 1, cfg)]
        res = render_prt(rr.scene, cfg, transfers=transfers)
        out.update(seconds=time.perf_counter() - t, refine_s=t_ref, transfer_s=rr.stats["transfer_s"],
                   bookkeeping_s=rr.stats["bookkeeping_s"], vertices=rr.stats["vertices"],
                   data_bytes=rr.transfer.nbytes, timings=res.timings)
    elif kind == "envmap":
        from prt.lighting.envmap import procedural_sky
        from prt.lighting.projection import from_latlong

        from_latlong(procedural_sky(64), 8, 0.0, 8)  # kernel
        W, R, ss = arg, 32, PRTConfig().env_supersample
        est = memory.Estimate((memory.Part("sky", memory.sky_bytes(W, 16)),
                               memory.Part("projection", memory.projection_bytes(W, R, ss))))
        out["estimate_sky"], out["estimate_projection"] = est.parts[0].bytes, est.parts[1].bytes
        rss0 = _rss()
        t = time.perf_counter()
        env = procedural_sky(W)
        out["sky_s"] = time.perf_counter() - t
        out["sky_rss"] = _rss() - rss0
        t = time.perf_counter()
        cube = from_latlong(env, R, 0.0, ss)
        out.update(projection_s=time.perf_counter() - t, shape=list(env.shape), cube=list(cube.shape))
    elif kind == "alternates":
        from prt.lighting.coefficients import lighting
        from prt.pipeline import render_prt, vertex_colors
        from prt.scene.build import parse_scene_text

        cfg = PRTConfig(R=32)
        text = scale_scene_text((48, 24), SCALE_ALTERNATES)
        est = memory.scene_build_estimate(parse_scene_text(text))
        rss0 = _rss()
        t = time.perf_counter()
        scene = load_scene_text(text)
        out["load_s"] = time.perf_counter() - t
        out["load_rss"] = _rss() - rss0
        res = render_prt(scene, cfg)
        t = time.perf_counter()
        envs = [scene.environment, *scene.extra_environments]
        relit = []
        for env in envs:
            light = lighting(env, cfg.R, cfg.k, weighting=cfg.weighting, supersample=cfg.env_supersample)
            relit.append(vertex_colors(dataclasses.replace(scene, environment=env), res.transfers, light.kept))
        out.update(environments=len(envs), light_relight_s=time.perf_counter() - t)
        est = est + memory.run_estimate(scene, cfg, nnz=memory.sample_scene(scene, cfg))
    else:
        raise ValueError(kind)
    out.update(rss=_rss() - rss0, estimate=est.total, describe=est.describe(4))
    return out


def _probe(kind: str, arg: int = 0) -> dict:
    code = f"import json; from harness.bench_scale import scale_probe; print(json.dumps(scale_probe({kind!r}, {arg})))"
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                       cwd=os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    return json.loads(r.stdout.strip().splitlines()[-1])


def _mb(b) -> str:
    return f"{b / 2 ** 20:,.0f} MiB"


def bench_scale() -> dict:
    """The scale entries: a 50,000-face occluder, adaptive budgets up to 200,000 vertices, an
    8192 x 4096 environment map made by the code, a scene with 32 alternate environments."""
    res = {}
    m = _probe("occluder")
    _line(f"occluder: torus of {m['faces']:,} faces over a 41 x 41 ground, R=32: render_prt {m['seconds']:.2f} s "
          f"(precompute {m['timings']['precompute_s']:.2f} s for {m['vertices']:,} vertices, "
          f"{m['data_bytes'] / 2 ** 20:,.0f} MiB of transfer); peak RSS grew {_mb(m['rss'])}, estimated "
          f"{_mb(m['estimate'])} (ratio {m['rss'] / m['estimate']:.2f}; estimate took {m['estimate_s']:.2f} s)")
    res.update(occluder_s=m["seconds"], occluder_rss_over_estimate=m["rss"] / m["estimate"])
    rows = []
    for n in SCALE_BUDGETS:
        m = _probe("refine", n)
        rows.append(m)
        _line(f"refine: adaptive (paper) to {m['vertices']:,} vertices, R=16: refine {m['refine_s']:.2f} s (transfer "
              f"{m['transfer_s']:.2f} s, bookkeeping {m['bookkeeping_s']:.2f} s), with relight and render "
              f"{m['seconds']:.2f} s; transfer {_mb(m['data_bytes'])}; peak RSS grew {_mb(m['rss'])}, estimated "
              f"{_mb(m['estimate'])} (ratio {m['rss'] / m['estimate']:.2f})")
    n = np.array([r["vertices"] for r in rows], float)
    t = np.array([r["refine_s"] for r in rows])
    b, a = np.polyfit(n[:-1], t[:-1], 1)
    slope = float(np.polyfit(np.log(n), np.log(t), 1)[0])
    _line(f"  linear fit of the first {len(n) - 1} (t = {a:.2f} s + {1e6 * b:.1f} us x vertices) predicts "
          f"{a + b * n[-1]:.1f} s at {n[-1]:,.0f}: measured {t[-1]:.1f} s (ratio {t[-1] / (a + b * n[-1]):.2f}); "
          f"log-log exponent over all {slope:.2f}")
    res.update(refine_200k_s=float(t[-1]), refine_fit_ratio=float(t[-1] / (a + b * n[-1])), refine_exponent=slope,
               refine_rss_over_estimate=rows[-1]["rss"] / rows[-1]["estimate"])
    m = _probe("envmap", 8192)
    _line(f"environment map: procedural_sky(8192) -> {m['shape'][1]} x {m['shape'][0]} in {m['sky_s']:.2f} s "
          f"(peak RSS grew {_mb(m['sky_rss'])}, estimated {_mb(m['estimate_sky'])}); cube projection at R=32, "
          f"supersample 8: {m['projection_s']:.1f} s, peak RSS grew {_mb(m['rss'])} in all, projection estimated "
          f"{_mb(m['estimate_projection'])}")
    res.update(envmap_projection_s=m["projection_s"], envmap_rss_MiB=m["rss"] / 2 ** 20)
    m = _probe("alternates")
    _line(f"alternates: a scene with {m['environments'] - 1} alternate skies: loaded in {m['load_s']:.2f} s (RSS grew "
          f"{_mb(m['load_rss'])}); lighting and relight under all {m['environments']} environments "
          f"{m['light_relight_s']:.2f} s; peak RSS grew {_mb(m['rss'])}, estimated {_mb(m['estimate'])}")
    res.update(alternates_s=m["light_relight_s"], alternates_rss_over_estimate=m["rss"] / m["estimate"])
    _line(" ".join(f"{k}={v:.4g}" for k, v in res.items()))
    return res
