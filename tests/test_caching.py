"""Nothing lost, same answer twice: the transfer / refined-mesh disk cache (harness/cache.py).

* in-process (fast): a second SceneRun on the same cache casts no rays and gives bit-identical meshes
  and transfers; keys change with everything a result depends on; a corrupt entry is a miss; a write
  killed mid-way leaves no entry (atomic rename).
* through the CLI (slow, ``-m slow``): ``reproduce-paper`` killed by SIGKILL and by SIGINT during a
  precompute, then rerun on the same cache, gives the same metrics.csv as an uninterrupted run on a
  fresh cache (timing columns aside), and leaves no partial entry.
"""
from __future__ import annotations

import csv
import dataclasses
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from harness.cache import TransferCache, code_version, refined_key, transfer_key
from harness.experiments.config import ReproduceConfig
from harness.experiments.run import SceneRun
from prt.config import PRTConfig
from prt.refine.config import RefineConfig
from prt.scene.model import default_scene
from tests.helpers import REPO

#: metrics.csv columns that measure wall time (they differ between runs by nature)
TIMING_COLUMNS = ("precompute_s", "relight_ms", "render_s")
#: tiny reproduce-paper settings for the CLI runs (about 10 s a run on 2 cores)
TINY = ["reproduce-paper", "--quick", "--scene", "default", "--experiments", "fig2", "--width", "32", "--R", "8", "--spp", "16"]


def _cfg(tmp_path, **kw):
    return ReproduceConfig(quick=True, R=8, cache_dir=os.fspath(tmp_path / "cache"), **kw).resolved()


def test_second_run_reuses_everything_bit_identical(tmp_path):
    cfg = _cfg(tmp_path)
    out = []
    for _ in range(2):
        run = SceneRun(default_scene(), cfg)
        vs = [run.variant("uniform", "-", 121), run.variant("adaptive", "paper", 500),
              run.variant("adaptive", "lighting", 500)]
        out.append((run.work.copy(), vs))
    (w1, v1), (w2, v2) = out
    assert w1["rays"] > 0 and w1["variants"] == 3
    assert w2["rays"] == 0 and w2["variants"] == 0 and w2.get("cache_hits") == 4  # 3 meshes + the sphere
    for a, b in zip(v1, v2):
        ra, rb = a.receiver, b.receiver
        for k in ("positions", "faces", "normals"):
            assert getattr(ra, k).dtype == getattr(rb, k).dtype and np.array_equal(getattr(ra, k), getattr(rb, k))
        assert ra.grid == rb.grid
        for ta, tb in zip(a.transfers, b.transfers):
            assert (ta.matrix != tb.matrix).nnz == 0 and ta.matrix.shape == tb.matrix.shape
        assert {k: v for k, v in a.stats.items() if not k.endswith("_s") and k != "bookkeeping_frac"} == \
               {k: v for k, v in b.stats.items() if not k.endswith("_s") and k != "bookkeeping_frac"}


def test_keys_follow_what_results_depend_on():
    s = default_scene()
    p = PRTConfig(R=8)
    rc = RefineConfig(method="adaptive", criterion="paper", vertices=200)
    k = refined_key(s, 0, rc, p)
    assert k == refined_key(default_scene(), 0, rc, p)
    assert k != refined_key(s, 0, dataclasses.replace(rc, alpha=1.0), p)
    assert k != refined_key(s, 0, rc, dataclasses.replace(p, R=16))
    assert k != refined_key(s, 0, rc, dataclasses.replace(p, rel_threshold=1e-3))
    # the camera, k and the seed do not change a transfer
    s2 = default_scene(width=64)
    assert k == refined_key(s2, 0, rc, dataclasses.replace(p, k=20, seed=5))
    # moving the occluder changes every key (it shadows the receiver)
    s3 = default_scene()
    s3.objects[1].positions = s3.objects[1].positions + [0.0, 0.01, 0.0]
    assert k != refined_key(s3, 0, rc, p) and transfer_key(s, 1, p) != transfer_key(s3, 1, p)
    # the environment matters for the lighting criterion only
    from prt.scene.model import Environment

    env = Environment(np.ones((8, 16, 3), np.float32), 0.0, "white")
    assert k == refined_key(s, 0, rc, p, env)
    lc = dataclasses.replace(rc, criterion="lighting")
    assert refined_key(s, 0, lc, p) != refined_key(s, 0, lc, p, env)
    assert len(code_version()) == 16


def test_corrupt_entry_is_a_miss_and_is_rewritten(tmp_path):
    cfg = _cfg(tmp_path)
    run = SceneRun(default_scene(), cfg)
    run.variant("adaptive", "paper", 500)
    cache = TransferCache(tmp_path / "cache" / "transfer")
    entries = cache.entries()
    assert len(entries) == 2  # the sphere's transfer and the refined ground
    for e in entries:
        e.write_bytes(e.read_bytes()[:100])  # truncated, as a foreign tool might leave it
    run2 = SceneRun(default_scene(), cfg)
    v = run2.variant("adaptive", "paper", 500)
    assert run2.work["variants"] == 1 and run2.work["rays"] > 0 and v.receiver.n_vertices == 500
    run3 = SceneRun(default_scene(), cfg)
    run3.variant("adaptive", "paper", 500)
    assert run3.work["rays"] == 0


def test_failed_write_leaves_no_entry(tmp_path, monkeypatch):
    """An exception (as KeyboardInterrupt) in the middle of a write leaves neither the entry nor a .tmp file."""
    import prt.io

    cache = TransferCache(tmp_path)
    from prt.transfer.context import PrecomputeContext
    from prt.transfer.precompute import compute_transfer

    t = compute_transfer(np.zeros((3, 3)), np.tile([0.0, 1.0, 0.0], (3, 1)), PrecomputeContext(R=4))

    def boom(f, **arrays):
        f.write(b"PK\x03\x04 half")
        raise KeyboardInterrupt

    monkeypatch.setattr(prt.io.np, "savez", boom)
    with pytest.raises(KeyboardInterrupt):
        cache.put_transfer("k", t)
    assert list(tmp_path.iterdir()) == []
    monkeypatch.undo()
    cache.put_transfer("k", t)
    got = cache.get_transfer("k")
    assert (got.matrix != t.matrix).nnz == 0


# ------------------------------------------------------------------------------------------------
# through the command line


def _default_sigint():
    # A job started in the background by a non-interactive shell (CI runners, nohup ... &) inherits
    # SIGINT as ignored, and Python then keeps ignoring it: give the child the default disposition so
    # that Python installs its KeyboardInterrupt handler, as in a terminal.
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _cli(args, cwd, **kw):
    env = {**os.environ, "PYTHONPATH": os.fspath(REPO)}
    return subprocess.Popen([sys.executable, "-m", "harness.cli", *args], cwd=cwd, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=_default_sigint, **kw)


def _rows(path):
    with open(path) as f:
        return [{k: v for k, v in r.items() if k not in TIMING_COLUMNS} for r in csv.DictReader(f)]


def _interrupt_during_precompute(cwd, cache, out, sig):
    """Start a run, wait until its first transfer entry exists (a later precompute is then running) and
    send ``sig``. Returns the process's exit code."""
    p = _cli([*TINY, "--cache-dir", os.fspath(cache), "--out", os.fspath(out)], cwd)
    d = cache / "transfer"
    t0 = time.monotonic()
    while time.monotonic() - t0 < 120 and p.poll() is None:
        if d.is_dir() and any(not x.name.startswith(".tmp-") for x in d.iterdir()):
            break
        time.sleep(0.05)
    assert p.poll() is None, "the run finished before it could be interrupted"
    p.send_signal(sig)
    p.communicate(timeout=60)
    return p.returncode


@pytest.mark.slow
def test_interrupted_runs_resume_with_the_same_numbers(tmp_path):
    base = _cli([*TINY, "--cache-dir", os.fspath(tmp_path / "fresh"), "--out", os.fspath(tmp_path / "base")], tmp_path)
    _, err = base.communicate(timeout=300)
    assert base.returncode == 0, err
    expected = _rows(tmp_path / "base" / "metrics.csv")
    assert len(expected) == 3

    for name, sig, codes in [("kill", signal.SIGKILL, (-9,)), ("int", signal.SIGINT, (130,))]:
        cache, out = tmp_path / f"cache-{name}", tmp_path / f"out-{name}"
        rc = _interrupt_during_precompute(tmp_path, cache, out, sig)
        assert rc in codes, rc
        assert not (out / "metrics.csv").exists()
        # every complete entry left behind is readable (no half-written entry under a final name)
        for e in TransferCache(cache / "transfer").entries():
            with np.load(e) as z:
                z.files  # noqa: B018
        again = _cli([*TINY, "--cache-dir", os.fspath(cache), "--out", os.fspath(out)], tmp_path)
        _, err = again.communicate(timeout=300)
        assert again.returncode == 0, err
        assert _rows(out / "metrics.csv") == expected, name
        if sig == signal.SIGINT:  # a clean interrupt removes its temporary file
            assert not list((cache / "transfer").glob(".tmp-*"))

    # and a fully cached rerun of the baseline: same numbers again
    again = _cli([*TINY, "--cache-dir", os.fspath(tmp_path / "fresh"), "--out", os.fspath(tmp_path / "base2")],
                 tmp_path)
    _, err = again.communicate(timeout=300)
    assert again.returncode == 0, err
    assert _rows(tmp_path / "base2" / "metrics.csv") == expected
