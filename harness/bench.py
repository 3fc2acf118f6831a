"""Benchmarks against the machine's own limits (figures printed, never asserted).

Every figure is printed beside a baseline measured in the same run on the same data:

- transfer precompute rays/s against a raw embreex OCCLUDED batch over the very same rays with the
  same thread count (ratio goal >= 0.9);
- relights/s at k = 200 and k = all (goals >= 1,000/s and >= 50/s), every timed call with a
  different L (nothing reused between calls), also single-threaded and with the caches evicted before
  each call; the transfer bytes touched per relight / time against a numpy copy's bandwidth, with the
  fraction of it the goal needs and the rate that bandwidth bounds (bandwidth / bytes touched);
- the adaptive refinement's bookkeeping share of its precompute (goal <= 15 %), and the family criterion's
  with K = 1 and K = 72 lightings (goal <= 20 % at K = 72; the projections timed apart);
- Mitsuba reference time per sample per pixel for the variant in use;
- peak memory of a precompute (tracemalloc, in a subprocess) against its transfer's bytes (goal <= 3x);
- the stored formats (:mod:`harness.bench_compact`): float16 against float32 in bytes read per
  relight, GB/s and relights/s at the chosen thread count and at 1 and 2 threads, and the peak RSS of a
  10,201-vertex precompute in each against its stored bytes;
- scaling: precompute time at four sizes of vertices x texels with the fitted log-log exponent
  (goal ~1), and relight time against the number of non-zeros.

The last line is ``key=value`` pairs for scripts.

``prt-harness bench --scale`` runs instead the scale entries (:func:`bench_scale`, issue 15; about 8
minutes and 7 GiB): a 50,000-face occluder, adaptive budgets up to 200,000 vertices (time against
the linear fit of the smaller ones), an 8192 x 4096 environment map made by the code (the sky and
its cube projection) and a scene with 32 alternate environments, each in a fresh process with its
peak RSS printed against :mod:`prt.memory`'s estimate made before the work.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np


def _line(msg: str) -> None:
    print(msg, flush=True)


def _best(f, repeat: int, min_time: float = 0.0) -> float:
    """Best wall time of ``f()`` over ``repeat`` runs (and at least ``min_time`` seconds in all)."""
    f()
    best, spent, i = np.inf, 0.0, 0
    while i < repeat or spent < min_time:
        t0 = time.perf_counter()
        f()
        dt = time.perf_counter() - t0
        best, spent, i = min(best, dt), spent + dt, i + 1
    return best


def receiver_setup(grid: int):
    """Default scene with a ``grid x grid`` ground receiver, its caster and ray offset."""
    from prt.scene.model import default_scene
    from prt.transfer.context import scene_caster
    from prt.transfer.precompute import ray_offset

    scene = default_scene(grid)
    return scene, scene.objects[0], scene_caster(scene), ray_offset(scene.scale())


def _packet_runner(caster):
    """``run(o, d)`` tracing prebuilt rays in bare rtcOccluded8 packets of the caster's direct
    Embree scene (the fused precompute's own ray calls, nothing else), or None where that path is off."""
    from prt.transfer import precompute as tr_mod

    k = tr_mod._kernels()
    ds = caster.direct_scene() if k is not None and getattr(k, "FUSED", False) else None
    if ds is None:
        return None
    import threading

    local = threading.local()

    def run(o, d, query=None):
        if not hasattr(local, "buf"):
            local.buf = k.ray8_buffer()
        codes = np.empty(len(o), np.int32)
        k.trace_rays8(ds.ptr, ds.args.ctypes.data, o, d, codes, *local.buf)
        return codes

    z = np.zeros((8, 3), np.float32)
    run(z, z + np.float32(1.0))  # compile / load from the cache outside the timer
    return run


def raw_occluded_seconds(caster, positions, normals, R: int, offset: float, threads: int,
                         block: int = 1024, run=None) -> tuple[float, int]:
    """Wall time of bare embreex OCCLUDED calls over exactly the rays the precompute casts.

    Rays (upper hemisphere of each normal, origins offset along it) are generated in blocks of
    ``block`` vertices outside the timer; each block's batch is split evenly over ``threads``
    workers calling ``EmbreeScene.run`` directly (or ``run(o, d)``, e.g. :func:`_packet_runner`'s).
    Returns (seconds, rays).
    """
    from prt.basis.cubemap import texel_directions

    d = np.ascontiguousarray(texel_directions(R).reshape(-1, 3), dtype=np.float32)
    dT = np.ascontiguousarray(d.T)
    run = run or caster.scene.run
    total, rays = 0.0, 0
    with ThreadPoolExecutor(threads) as pool:
        for s in range(0, len(positions), block):
            p, n = positions[s:s + block], normals[s:s + block].astype(np.float32)
            cos = n[:, 0:1] * dT[0] + n[:, 1:2] * dT[1] + n[:, 2:3] * dT[2]
            flat = np.flatnonzero(cos > 0)
            o = np.repeat((p + offset * normals[s:s + block]).astype(np.float32),
                          np.count_nonzero(cos > 0, axis=1), axis=0)
            dd = np.take(d, flat % d.shape[0], axis=0)
            b = np.linspace(0, len(o), threads + 1).astype(int)
            t0 = time.perf_counter()
            list(pool.map(lambda i: run(o[b[i]:b[i + 1]], dd[b[i]:b[i + 1]], query="OCCLUDED"), range(threads)))
            total += time.perf_counter() - t0
            rays += len(o)
    return total, rays


def bench_transfer(grid: int, R: int) -> tuple:
    """Precompute of a ``grid x grid`` receiver against the raw-ray baselines: ``(figures, Transfer, scene)``."""
    from prt.transfer.precompute import compute_transfer, warmup
    from prt.transfer.context import PrecomputeContext

    scene, obj, caster, offset = receiver_setup(grid)
    threads = caster.threads
    caster.occluded(obj.positions[:1], np.array([[0.0, 1.0, 0.0]]))  # build the BVH outside the timers
    load = warmup()  # numba kernels: loaded once per process, like an import (0 without numba)
    cpu0 = time.process_time()
    t0 = time.perf_counter()
    tr = compute_transfer(obj.positions, obj.normals, PrecomputeContext(R=R, ray_offset=offset), caster=caster)
    wall = time.perf_counter() - t0
    cpu = time.process_time() - cpu0
    raw_s, raw_rays = raw_occluded_seconds(caster, obj.positions, obj.normals, R, offset, threads)
    out = dict(vertices=obj.n_vertices, R=R, threads=threads, rays=tr.rays, precompute_s=wall,
               cores_busy=cpu / wall, precompute_rays_per_s=tr.rays / wall, raw_s=raw_s, raw_rays=raw_rays,
               raw_rays_per_s=raw_rays / raw_s, nnz=tr.nnz, nbytes=tr.nbytes)
    out["ray_ratio"] = out["precompute_rays_per_s"] / out["raw_rays_per_s"]
    packets = _packet_runner(caster)
    if packets is not None:
        pk_s, _ = raw_occluded_seconds(caster, obj.positions, obj.normals, R, offset, threads, run=packets)
        out["packet_rays_per_s"] = raw_rays / pk_s
        out["packet_ratio"] = out["precompute_rays_per_s"] / out["packet_rays_per_s"]
    _line(f"transfer precompute: {obj.n_vertices:,} vertices x 6x{R}x{R}, {threads} threads: "
          f"{wall:.2f} s, {tr.rays:,} rays, {tr.rays / wall / 1e6:.2f} M rays/s, {cpu / wall:.2f} cores busy "
          f"(numba kernels loaded beforehand in {load:.2f} s)")
    _line(f"  raw embreex OCCLUDED, same {raw_rays:,} rays, {threads} threads: {raw_s:.2f} s, "
          f"{raw_rays / raw_s / 1e6:.2f} M rays/s -> ratio {out['ray_ratio']:.2f} (goal >= 0.9); "
          f"floor: {wall:.1f} s {'<' if wall < 60 else '>='} 60 s")
    if packets is not None:
        _line(f"  stricter baseline: bare rtcOccluded8 packets over the same rays (the precompute's own ray calls, "
              f"without its cosines, Haar and sparsification), {threads} threads: {pk_s:.2f} s, "
              f"{out['packet_rays_per_s'] / 1e6:.2f} M rays/s -> ratio {out['packet_ratio']:.2f}")
    else:
        _line("  (direct Embree packets unavailable: the precompute traced through embreex)")
    _line(f"  transfer data {tr.nbytes / 1e6:.1f} MB, {tr.nnz / max(tr.n, 1):.0f} non-zeros/vertex")
    return out, tr, scene


def copy_bandwidth(nbytes: int = 256 << 20) -> float:
    """numpy copy bandwidth in bytes/s, counting read + write."""
    a = np.ones(nbytes // 8)
    b = np.empty_like(a)
    return 2 * a.nbytes / _best(lambda: np.copyto(b, a), 5)


#: lighting variants cycled through in the relight timings: every call gets a different L (the
#: environment's coefficients times a random positive factor per coefficient, then truncated), so
#: nothing can be reused between calls and the kept columns differ from call to call
RELIGHT_VARIANTS = 8


def _lighting_variants(coeffs, k, count: int = RELIGHT_VARIANTS, seed: int = 0):
    from prt.lighting.coefficients import truncate

    rng = np.random.default_rng(seed)
    return [truncate(coeffs * (0.5 + rng.random((coeffs.shape[0], 1))), k) for _ in range(count)]


def _batch_times(f, Ls, repeat: int, min_time: float, between=None) -> np.ndarray:
    """Mean seconds per call of ``f(L)`` over batches of one call per L (timer around each call only).

    ``between()`` runs outside the timer after every call (e.g. evicting the caches).
    """
    f(Ls[0])
    out, spent = [], 0.0
    while len(out) < repeat or spent < min_time:
        t = 0.0
        for L in Ls:
            t0 = time.perf_counter()
            f(L)
            t += time.perf_counter() - t0
            if between is not None:
                between()
        out.append(t / len(Ls))
        spent += t
    return np.array(out)


def bench_relight(tr, scene, quick: bool) -> dict:
    from prt.geometry.raytrace import default_threads
    from prt.lighting.coefficients import lighting
    from prt.relight.product import numba_kernel, relight, relight_simple

    obj = scene.objects[0]
    light = lighting(scene.environment, tr.R, "all")
    threads = default_threads()
    kernel = "numba" if numba_kernel() is not None else "scipy fallback (numba not importable)"
    bw = max(copy_bandwidth(), copy_bandwidth())
    out = dict(copy_GBps=bw / 1e9)
    _line(f"relight: {tr.n:,} vertices, 6x{tr.R}x{tr.R}, nnz {tr.nnz:,} ({tr.nnz / tr.n / tr.matrix.shape[1]:.0%} "
          f"dense), transfer data {tr.nbytes / 1e6:.1f} MB; kernel {kernel}, {threads} threads; numpy copy "
          f"bandwidth {bw / 1e9:.1f} GB/s (read + write, best of two measurements in this run)")
    t0 = time.perf_counter()
    tr.columns()  # the layout for the product, built once per Transfer
    out["layout_s"] = time.perf_counter() - t0
    relight(tr, light.coeffs, obj.albedo, layout=True)  # numba compile / cache load outside the timers
    scratch = np.zeros(32 << 20, dtype=np.uint8)  # 32 MB > L3: writing it evicts the transfer

    def evict():
        scratch[::64] += 1

    rep, min_t = (3, 0.3) if quick else (10, 1.0)
    for k in (200, "all"):
        key = "200" if k == 200 else "all"
        goal = 1000 if k == 200 else 50
        Ls = _lighting_variants(light.coeffs, k)
        touched = float(np.mean([tr.touched_bytes(np.flatnonzero(np.any(L != 0, axis=1))) for L in Ls]))
        f = lambda L: relight(tr, L, obj.albedo, layout=True)  # noqa: E731
        ts = _batch_times(f, Ls, rep, min_t)
        t = float(ts.min())
        t1 = float(_batch_times(lambda L: relight(tr, L, obj.albedo, layout=True, threads=1), Ls, rep, min_t).min())
        tc = float(_batch_times(f, Ls, rep, min_t / 2, between=evict).min())
        tsim = float(_batch_times(lambda L: relight_simple(tr, L, obj.albedo), Ls[:2], 1, 0.0).min())
        fast, simple = relight(tr, Ls[1], obj.albedo, layout=True), relight_simple(tr, Ls[1], obj.albedo)
        exact = (tr.matrix.astype(np.float64) @ Ls[1]) * np.asarray(obj.albedo, np.float64)
        scale = max(np.abs(exact).max(), 1e-30)
        err = float(np.abs(fast - exact).max() / scale)
        err_s = float(np.abs(simple - exact).max() / scale)
        out[f"relight_per_s_k{key}"] = 1 / t
        out[f"relight_median_per_s_k{key}"] = 1 / float(np.median(ts))
        out[f"relight_1thread_per_s_k{key}"] = 1 / t1
        out[f"relight_cold_per_s_k{key}"] = 1 / tc
        out[f"relight_simple_per_s_k{key}"] = 1 / tsim
        out[f"relight_bw_frac_k{key}"] = touched / t / bw
        out[f"relight_cold_bw_frac_k{key}"] = touched / tc / bw
        bound = bw / touched  # a relight reads its bytes once; a copy moves bw bytes/s (read + write)
        _line(f"  k={k}: {1 / t:,.0f} relights/s ({t * 1e3:.3f} ms; median batch {1 / np.median(ts):,.0f}/s; "
              f"goal >= {goal}/s) over {len(Ls)} different L per batch; 1 thread {1 / t1:,.0f}/s; caches "
              f"evicted before each call {1 / tc:,.0f}/s; simple csr @ L {1 / tsim:,.0f}/s")
        _line(f"    bytes touched {touched / 1e6:.2f} MB/relight -> {touched / t / 1e9:.1f} GB/s = "
              f"{touched / t / bw:.2f} x copy bandwidth (cold: {touched / tc / bw:.2f} x); the goal needs "
              f"{goal * touched / 1e9:.2f} GB/s = {goal * touched / bw:.2f} x copy bandwidth; copy-bandwidth "
              f"bound {bw / 1e9:.1f} GB/s / {touched / 1e6:.2f} MB = {bound:,.0f} relights/s")
        _line(f"    max |fast - exact| / max|exact| = {err:.1e} (float32 csr @ L: {err_s:.1e}; exact = float64 product)")
    lay = tr.columns()
    _line(f"  tile layout built once in {out['layout_s']:.2f} s ({tr.layout_nbytes() / 1e6:.1f} MB: {lay.n_tiles} tiles "
          f"of {lay.block} vertices in a Morton order; {len(lay.dcol):,} dense pieces of float32, "
          f"{len(lay.scol):,} sparse entries {len(lay.sval):,} float32 + uint8 rows)")
    return out


#: refinements per mesh size in :func:`bench_refine` (the median is reported)
REFINE_RUNS = 3


def bench_refine(quick: bool) -> dict:
    from prt.config import PRTConfig
    from prt.refine.adaptive import refine_scene
    from prt.refine.config import RefineConfig
    from prt.refine.criteria import warmup
    from prt.scene.model import default_scene

    # the paper criterion, whose edge norms are the costliest bookkeeping; the paper's two mesh sizes
    # (quick: the smaller alone). Each size is refined REFINE_RUNS times: the median is reported (the
    # share moves by a few points from run to run on a busy 2-core machine), with the range.
    budgets = (1681,) if quick else (1681, 10201)
    load = warmup()  # numba kernels: loaded once per process, like an import (0 without numba)
    out = dict(refine_numba_load_s=load)
    scene = default_scene(41)
    for budget in budgets:
        runs = [refine_scene(scene, RefineConfig(method="adaptive", criterion="paper", vertices=budget),
                             PRTConfig(R=32)).stats for _ in range(REFINE_RUNS)]
        fr = np.array([r["bookkeeping_s"] / max(r["total_s"], 1e-30) for r in runs])
        s = runs[int(np.argsort(fr)[len(fr) // 2])]  # the median run
        book, total = float(s["bookkeeping_s"]), float(s["total_s"]) or 1e-30
        key = "refine_bookkeeping_frac" if budget == budgets[-1] else f"refine_bookkeeping_frac_{budget}"
        out[key] = book / total
        out[f"refine_total_s_{budget}"] = total
        _line(f"adaptive refinement (paper criterion, R=32) to {s.get('vertices')} vertices in {s.get('passes')} "
              f"passes: {total:.2f} s, bookkeeping {book:.2f} s = {100 * book / total:.1f} % (goal <= 15 %; median "
              f"of {len(runs)} runs, range {100 * fr.min():.1f}-{100 * fr.max():.1f} %), transfer "
              f"{float(s.get('transfer_s', 0.0)):.2f} s ({int(s.get('rays', 0)):,} rays), "
              f"{s.get('edges_evaluated')} edge terms; numba kernels loaded beforehand in {load:.2f} s "
              f"({100 * (book + load) / (total + load):.1f} % if counted)")
    if not quick:
        out.update(bench_family_refine(scene))
    return out


#: lighting-family sizes of the family-refinement bench: one lighting (the baseline) and a full turn of 72
FAMILY_BENCH_K = (1, 72)


def bench_family_refine(scene) -> dict:
    """The ``family`` criterion's bookkeeping share at 10,201 vertices, R = 32, with K = 1 (baseline) and
    K = 72 rotations over a full turn (issue 13's goal: <= 20 % with K = 72), the median of
    :data:`REFINE_RUNS` runs each; the K lightings' projection timed apart (not counted)."""
    from prt.config import PRTConfig
    from prt.refine.adaptive import family_lightings, refine_scene
    from prt.refine.config import Family, RefineConfig
    from prt.transfer.context import PrecomputeContext

    cfg, out = PRTConfig(R=32), {}
    for K in FAMILY_BENCH_K:
        rc = RefineConfig(criterion="family", vertices=10201,
                          family=Family(rotations=K, window_deg=0.0 if K == 1 else 180.0))
        t = time.perf_counter()
        L = family_lightings(scene, rc, PrecomputeContext.for_scene(scene, cfg))
        proj = time.perf_counter() - t
        runs = [refine_scene(scene, rc, cfg, lightings=L).stats for _ in range(REFINE_RUNS)]
        fr = np.array([r["bookkeeping_s"] / max(r["total_s"], 1e-30) for r in runs])
        s = runs[int(np.argsort(fr)[len(fr) // 2])]
        out[f"refine_family_bookkeeping_frac_k{K}"] = float(fr[np.argsort(fr)[len(fr) // 2]])
        out[f"family_projection_s_k{K}"] = proj
        _line(f"adaptive refinement (family, K = {K} lightings, R=32) to {s.get('vertices')} vertices in "
              f"{s.get('passes')} passes (vertices added {s.get('added_per_pass')}): "
              f"{s['total_s']:.2f} s, bookkeeping {s['bookkeeping_s']:.2f} s = {100 * out[f'refine_family_bookkeeping_frac_k{K}']:.1f} % "
              f"(goal <= 20 % at K = 72; median of {len(runs)}, range {100 * fr.min():.1f}-{100 * fr.max():.1f} %); "
              f"the K projections apart: {proj:.2f} s")
    return out


def bench_reference(quick: bool) -> dict:
    from prt.scene.model import default_scene

    size, spp = (64, 16) if quick else (128, 32)
    scene = default_scene(41, size, size)
    from harness.mitsuba.reference import render_reference

    render_reference(scene, 2, cache_dir=None, aov=False)  # JIT warm-up
    res = render_reference(scene, spp, cache_dir=None, aov=False)
    variant, seconds = res.variant, res.seconds
    ns = seconds / (spp * size * size) * 1e9
    _line(f"mitsuba reference ({variant}, direct, {size}x{size}, {spp} spp): {seconds:.2f} s = "
          f"{ns:.1f} ns per sample per pixel")
    return dict(mitsuba_ns_per_sample=ns)


def memory_probe(grid: int, R: int) -> dict:
    """Peak traced memory of one precompute (run in a fresh process by :func:`bench_memory`)."""
    import resource
    import tracemalloc

    from prt.transfer.precompute import compute_transfer, warmup
    from prt.transfer.context import PrecomputeContext

    scene, obj, caster, offset = receiver_setup(grid)
    caster.occluded(obj.positions[:1], np.array([[0.0, 1.0, 0.0]]))
    warmup()  # numba's import and the kernels' load are per process, not per precompute
    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    tracemalloc.start()
    tr = compute_transfer(obj.positions, obj.normals, PrecomputeContext(R=R, ray_offset=offset), caster=caster)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    rss1 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return dict(peak=peak, nbytes=tr.nbytes, rss_delta=(rss1 - rss0) * 1024, vertices=obj.n_vertices)


def bench_memory(grid: int, R: int) -> dict:
    code = f"import json; from harness.bench import memory_probe; print(json.dumps(memory_probe({grid}, {R})))"
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                       cwd=os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    m = json.loads(r.stdout.strip().splitlines()[-1])
    ratio = m["peak"] / m["nbytes"]
    _line(f"precompute memory: {m['vertices']:,} vertices x 6x{R}x{R}: peak {m['peak'] / 1e6:.1f} MB traced "
          f"(max RSS grew {m['rss_delta'] / 1e6:.1f} MB) vs transfer data {m['nbytes'] / 1e6:.1f} MB -> "
          f"{ratio:.2f}x (goal <= 3x)")
    return dict(memory_ratio=ratio)


def bench_scaling(sizes) -> dict:
    from prt.relight.product import relight
    from prt.transfer.precompute import compute_transfer, warmup
    from prt.transfer.context import PrecomputeContext

    warmup()
    xs, ts = [], []
    rel = []
    for grid, R in sizes:
        scene, obj, caster, offset = receiver_setup(grid)
        caster.occluded(obj.positions[:1], np.array([[0.0, 1.0, 0.0]]))
        t0 = time.perf_counter()
        tr = compute_transfer(obj.positions, obj.normals, PrecomputeContext(R=R, ray_offset=offset), caster=caster)
        dt = time.perf_counter() - t0
        work = obj.n_vertices * 6 * R * R
        xs.append(work)
        ts.append(dt)
        L = np.random.default_rng(0).normal(size=(6 * R * R, 3))
        relight(tr, L)
        rt = _best(lambda: relight(tr, L), 5, 0.2)
        rel.append((tr.nnz, rt))
        _line(f"  {obj.n_vertices:>6,} vertices x {6 * R * R:>5,} texels = {work / 1e6:7.1f} M: precompute "
              f"{dt:6.2f} s ({dt / work * 1e9:.1f} ns per vertex-texel); relight all terms, nnz {tr.nnz:>11,}: "
              f"{rt * 1e3:7.2f} ms ({rt / max(tr.nnz, 1) * 1e9:.2f} ns per non-zero)")
    slope = float(np.polyfit(np.log(xs), np.log(ts), 1)[0])
    rslope = float(np.polyfit(np.log([a for a, _ in rel]), np.log([b for _, b in rel]), 1)[0])
    _line(f"  fitted exponent: precompute time ~ (vertices x texels)^{slope:.2f} (goal ~1); "
          f"relight time ~ nnz^{rslope:.2f}")
    return dict(scaling_exponent=slope, relight_nnz_exponent=rslope)


def run_bench(quick: bool = False) -> dict:
    t_start = time.perf_counter()
    grid = 51 if quick else 101
    R = 32
    _line(f"prt-harness bench ({'quick' if quick else 'full'}): {os.cpu_count()} cores, "
          f"PRT_THREADS={os.environ.get('PRT_THREADS', 'unset')}")
    res, tr, scene = bench_transfer(grid, R)
    if quick:  # the relight figures are defined at 10,201 vertices: reuse a 101 x 101 transfer
        from prt.transfer.precompute import compute_transfer
        from prt.transfer.context import PrecomputeContext

        scene, obj, caster, offset = receiver_setup(101)
        tr = compute_transfer(obj.positions, obj.normals, PrecomputeContext(R=R, ray_offset=offset), caster=caster)
    res.update(bench_relight(tr, scene, quick))
    from harness.bench_compact import bench_rss, bench_storage

    res.update(bench_storage(tr, scene, quick))
    del tr
    res.update(bench_refine(quick))
    try:
        res.update(bench_reference(quick))
    except Exception as exc:  # Mitsuba missing or no working variant: say so, keep the rest
        _line(f"mitsuba reference: not available ({type(exc).__name__}: {exc})")
    res.update(bench_memory(grid, R))
    res.update(bench_rss(101, R))  # the figure is of a 10,201-vertex precompute, quick or not
    _line("scaling:")
    sizes = [(21, 16), (41, 16), (41, 32), (61, 32)] if quick else [(41, 16), (41, 32), (81, 32), (101, 32)]
    res.update(bench_scaling(sizes))
    _line(f"bench took {time.perf_counter() - t_start:.1f} s")
    keys = ["ray_ratio", "packet_ratio", "cores_busy", "precompute_s", "relight_per_s_k200", "relight_per_s_kall",
            "relight_bw_frac_k200", "relight_bw_frac_kall", "relight_cold_per_s_k200", "relight_cold_per_s_kall",
            "relight_1thread_per_s_k200", "relight_1thread_per_s_kall", "copy_GBps", "refine_bookkeeping_frac_1681", "refine_bookkeeping_frac",
            "refine_family_bookkeeping_frac_k1", "refine_family_bookkeeping_frac_k72", "family_projection_s_k72",
            "mitsuba_ns_per_sample",
            "memory_ratio", "scaling_exponent", "relight_nnz_exponent", "bytes_ratio_k200", "bytes_ratio_kall",
            "rate_ratio_k200", "rate_ratio_kall", "rate_ratio_kall_vs_baseline", "rate_ratio_kall_vs_baseline_min",
            "bytes_ratio_kall_vs_baseline", "layout_speedup_float32_kall", "float16_relight_per_s_k200_chosen", "float16_relight_per_s_k200_1",
            "float16_relight_per_s_k200_2", "float32_relight_per_s_k200_chosen", "rss_ratio_float32", "rss_ratio_float16"]
    _line(" ".join(f"{k}={res[k]:.4g}" for k in keys if k in res))
    return res
