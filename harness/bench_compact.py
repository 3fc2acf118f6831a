"""Benchmarks of the stored transfer formats (issue 14), each beside the float32 reference measured in
the same run on the same vertices:

- relights/s at k = 200 and all terms for float32 and float16, at the thread count the relight
  chooses (by work size: :data:`prt.relight.product.MIN_WORK_PER_THREAD`, the filing's layout by
  :data:`~prt.relight.product.BASELINE_MIN_WORK_PER_THREAD`) and at 1 and 2 threads;
  bytes read per relight and GB/s; float16 / float32 ratios of bytes and rate;
- peak resident memory (``VmHWM`` of ``/proc/self/status``, in a fresh process: numba and Embree
  allocate outside tracemalloc) of a uniform precompute in each format against its stored bytes
  plus the process's resident memory just before it.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import time

import numpy as np

from harness.bench import _batch_times, _lighting_variants, _line, receiver_setup


def _layout_for(tr):
    t0 = time.perf_counter()
    tr.columns()
    return time.perf_counter() - t0


#: pairs (float16, float32 baseline) behind the headline rate ratio (:func:`bench_storage`): its median is reported
PAIRED_ROUNDS = 3


def bench_storage(tr32, scene, quick: bool) -> dict:
    """Relight figures of ``tr32`` (a float32 :class:`prt.transfer.Transfer`) and of its float16 encoding
    (the bits the float16 precompute gives: tests/test_compact.py)."""
    from prt.geometry.raytrace import default_threads
    from prt.lighting.coefficients import lighting
    from prt.relight.product import BASELINE_MIN_WORK_PER_THREAD, auto_threads, numba_kernel, relight
    from prt.transfer.compact import CompactRows
    from prt.transfer.layout import ColumnLayout
    from prt.transfer.matrix import Transfer

    obj = scene.objects[0]
    light = lighting(scene.environment, tr32.R, "all")
    tr16 = Transfer(CompactRows.from_csr(tr32.matrix), tr32.R, tr32.rel_threshold, row_order=tr32.row_order)
    # the baseline: float32 in the layout the relight had when issue 14 was filed (whole columns dense or sparse,
    # dense columns end to end, four a pass: ColumnLayout(baseline=True))
    base = Transfer(tr32.stored, tr32.R, tr32.rel_threshold)
    t0 = time.perf_counter()
    base._layout = ColumnLayout(tr32.stored, baseline=True)
    base_s = time.perf_counter() - t0
    trs = {"float32": tr32, "float16": tr16, "float32_baseline": base}
    kernel = "numba" if numba_kernel() is not None else "numpy/scipy (numba not importable)"
    out = {}
    _line(f"stored formats: {tr32.n:,} vertices, 6x{tr32.R}x{tr32.R}, {tr32.nnz / tr32.n:.0f} non-zeros/vertex; "
          f"stored {tr32.nbytes / tr32.n / 1e3:.2f} KB/vertex float32, {tr16.nbytes / tr16.n / 1e3:.2f} KB/vertex "
          f"float16 ({tr16.nbytes / tr32.nbytes:.3f} x); kernel {kernel}; {default_threads()} cores usable")
    for name, tr in trs.items():
        s = _layout_for(tr) if name != "float32_baseline" else base_s
        kind = "column layout (the filing's)" if name == "float32_baseline" else "tile layout"
        _line(f"  {name} {kind} {tr.layout_nbytes() / 1e6:.1f} MB, built once in {s:.2f} s")
        relight(tr, light.coeffs, obj.albedo, layout=True)  # compile / cache load outside the timers
    rep, min_t = (3, 0.3) if quick else (10, 1.0)
    for k in (200, "all"):
        key = "200" if k == 200 else "all"
        Ls = _lighting_variants(light.coeffs, k)
        cols = [np.flatnonzero(np.any(L != 0, axis=1)) for L in Ls]
        work = int(tr32.columns().col_elems[cols[0]].sum())
        row = {}
        for name, tr in trs.items():
            chosen = (auto_threads(work, BASELINE_MIN_WORK_PER_THREAD) if name == "float32_baseline"
                      else auto_threads(work))
            touched = float(np.mean([tr.touched_bytes(c) for c in cols]))
            rates = {}
            for label, th in (("chosen", None), ("1", 1), ("2", 2)):
                t = float(_batch_times(lambda L: relight(tr, L, obj.albedo, layout=True, threads=th), Ls, rep,
                                       min_t).min())
                rates[label] = 1 / t
            row[name] = (touched, rates)
            out[f"{name}_bytes_k{key}"] = touched
            for label, r in rates.items():
                out[f"{name}_relight_per_s_k{key}_{label}"] = r
            _line(f"  k={k} {name}: reads {touched / 1e6:.2f} MB/relight; {rates['chosen']:,.0f} relights/s at the "
                  f"chosen {chosen} thread(s) = {touched * rates['chosen'] / 1e9:.1f} GB/s; 1 thread "
                  f"{rates['1']:,.0f}/s, 2 threads {rates['2']:,.0f}/s")
        (b32, r32), (b16, r16), (b0, r0) = row["float32"], row["float16"], row["float32_baseline"]
        out[f"bytes_ratio_k{key}"] = b16 / b32
        out[f"bytes_ratio_k{key}_vs_baseline"] = b16 / b0
        out[f"rate_ratio_k{key}"] = r16["chosen"] / r32["chosen"]
        # the headline ratio: the median over PAIRED_ROUNDS pairs (float16, then the baseline, each measured as
        # above), the first pair the figures above; the formats' measurements lie seconds apart, and a shared
        # host's load moves between them (one pair's ratio moved from 1.57 to 2.10 between runs)
        pairs = [r16["chosen"] / r0["chosen"]]
        for _ in range(1 if quick else PAIRED_ROUNDS - 1):
            t16 = float(_batch_times(lambda L: relight(tr16, L, obj.albedo, layout=True), Ls, rep, min_t).min())
            tb = float(_batch_times(lambda L: relight(base, L, obj.albedo, layout=True), Ls, rep, min_t).min())
            pairs.append(tb / t16)
        pairs = np.array(pairs)
        out[f"rate_ratio_k{key}_vs_baseline"] = float(np.median(pairs))
        out[f"rate_ratio_k{key}_vs_baseline_min"] = float(pairs.min())
        out[f"layout_speedup_float32_k{key}"] = r32["chosen"] / r0["chosen"]
        _line(f"  k={k}: float16 / float32 (same run, same layout): bytes read {b16 / b32:.3f} x, rate "
              f"{r16['chosen'] / r32['chosen']:.2f} x at the chosen threads, {r16['1'] / r32['1']:.2f} x at 1 thread; "
              f"against float32 in the filing's layout (issue 14's goals at all terms: bytes <= 0.5, rate >= 1.8): "
              f"bytes read {b16 / b0:.3f} x, rate {np.median(pairs):.2f} x (median of {len(pairs)} pairs, range "
              f"{pairs.min():.2f}-{pairs.max():.2f}; the tile layout alone: float32 {r32['chosen'] / r0['chosen']:.2f} x)")
    return out


def _status_kb(field: str) -> int:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith(field + ":"):
                return int(line.split()[1])
    raise RuntimeError(f"/proc/self/status has no {field}")


def rss_probe(grid: int, R: int, storage: str) -> dict:
    """Resident memory around one uniform precompute (run in a fresh process by :func:`bench_rss`):
    ``VmRSS`` just before (caster built, kernels loaded), ``VmHWM`` after, the stored bytes."""
    from prt.transfer.context import PrecomputeContext
    from prt.transfer.precompute import compute_transfer, warmup

    scene, obj, caster, offset = receiver_setup(grid)
    caster.occluded(obj.positions[:1], np.array([[0.0, 1.0, 0.0]]))
    warmup()
    base, hwm0 = _status_kb("VmRSS") * 1024, _status_kb("VmHWM") * 1024
    tr = compute_transfer(obj.positions, obj.normals, PrecomputeContext(R=R, ray_offset=offset, storage=storage),
                          caster=caster)
    return dict(base=base, hwm0=hwm0, hwm=_status_kb("VmHWM") * 1024, nbytes=tr.nbytes, vertices=obj.n_vertices)


def bench_rss(grid: int, R: int) -> dict:
    """Peak RSS of a ``grid x grid`` precompute per format: ``(VmHWM - VmRSS before) / stored bytes``."""
    if not os.path.exists("/proc/self/status"):
        _line("peak RSS: /proc/self/status not available here")
        return {}
    out = {}
    for storage in ("float32", "float16"):
        code = (f"import json; from harness.bench_compact import rss_probe; "
                f"print(json.dumps(rss_probe({grid}, {R}, {storage!r})))")
        r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                           cwd=os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
        m = json.loads(r.stdout.strip().splitlines()[-1])
        ratio = (m["hwm"] - m["base"]) / m["nbytes"]
        out[f"rss_ratio_{storage}"] = ratio
        _line(f"peak RSS of a {m['vertices']:,}-vertex precompute, {storage}: {m['hwm'] / 1e6:.1f} MB peak, "
              f"{m['base'] / 1e6:.1f} MB resident before (peak before {m['hwm0'] / 1e6:.1f} MB), stored "
              f"{m['nbytes'] / 1e6:.1f} MB -> (peak - before) / stored = {ratio:.2f} (goal <= 1.5)")
    return out
