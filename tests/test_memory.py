"""Memory estimates before work (prt.memory, issue 15): the arithmetic in closed form, the constants
against tracemalloc on small cases, the sampled transfer size against the measured one on two
scenes, the limit (cgroup, MemAvailable, --max-memory) and the one-line refusal.

The factor stated for the transfer estimate (:data:`OWN_FACTOR`): a scene object's own vertices
and a uniform mesh of a grid receiver are estimated from 64 evenly spaced vertices to within 10 %
(measured: 0.98 .. 1.03 on the four suite scenes at R = 16 and 32). Non-zeros per vertex is a smooth
function over the surface (lit, penumbra, umbra), so the mean of 64 evenly spaced samples has a
sampling error of a few percent; 10 % leaves room for the float32 threshold and scene detail. An
adaptive mesh concentrates its vertices where the transfer varies; the base mesh's mean then
overestimates (measured 1.2 .. 1.8 at 5,000 vertices, R = 16): :data:`ADAPTIVE_FACTOR` bounds it on
the safe side."""
from __future__ import annotations

import tracemalloc

import numpy as np
import pytest

from prt import memory
from prt.config import PRTConfig
from prt.errors import InputError
from tests.helpers import ASSETS, REPO

#: estimate / measured transfer bytes for an object's own vertices and uniform grids
OWN_FACTOR = (0.9, 1.1)
#: estimate / measured for an adaptive refinement from the base mesh's sample (never an underestimate)
ADAPTIVE_FACTOR = (0.9, 2.0)


def _peak(f):
    tracemalloc.start()
    try:
        f()
        return tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()


# ---------------------------------------------------------------------------------------------- arithmetic


def test_parse_and_format_sizes():
    G = 1 << 30
    cases = {"8G": 8 * G, "8g": 8 * G, "8GB": 8 * G, "8GiB": 8 * G, "512M": 512 << 20, "1.5T": int(1.5 * (1 << 40)),
             "1000": 1000, " 64K ": 64 << 10, ".5G": G // 2}
    for text, b in cases.items():
        assert memory.parse_size(text) == b, text
    for bad in ("", "lots", "8Q", "-1G", "0", "0.5", "nan", "1e3", "8 G B"):
        with pytest.raises(InputError, match=r"^--max-memory: expected a size such as 8G"):
            memory.parse_size(bad)
    assert memory.format_size(1536) == "1.5 KiB" and memory.format_size(8 * G) == "8.0 GiB"
    assert memory.format_size(100) == "100 B" and memory.format_size(3 << 40) == "3.0 TiB"


def test_closed_forms():
    assert memory.texels(32) == 6144
    assert memory.transfer_bytes(1000, 2000) == 1000 * (2000 * 8 + 4 + 2)  # + the uint16 row order
    assert memory.transfer_bytes(70_000, 10) == 70_000 * (10 * 8 + 4 + 4)  # uint32 past 65,536 rows
    assert memory.transfer_bytes(0, 2000) == 0
    assert memory.render_bytes(256, 128, 2) == 256 * 128 * 4 * memory.RENDER_BYTES_PER_SAMPLE
    assert memory.reference_bytes(256, 256) == 256 * 256 * memory.REFERENCE_BYTES_PER_PIXEL
    # sub = ceil(8 * 1024 / (4 * 32)) = 64 sub-texels per texel: (32 * 64 + 1)^2 float64 entries, 3 arrays
    cube = 48 * 6 * 32 * 32
    assert memory.projection_bytes(1024, 32, 8, numba=True) == 24 * 2049 ** 2 + cube
    assert memory.projection_bytes(64, 32, 1, numba=True) == 24 * 33 ** 2 + cube  # sub = 1 at least
    assert memory.projection_bytes(64, 32, 1, numba=False) == 24 * 33 ** 2 + cube + 32 * 32 * memory.PROJECTION_SLAB_BYTES
    assert memory.projection_bytes(1024, 32, 8, numba=False) == (24 * 2049 ** 2 + cube
                                                                 + (1 << 21) * memory.PROJECTION_SLAB_BYTES)
    assert memory.latlong_bytes(512, 1024) == 512 * 1024 * 12
    assert memory.precompute_scratch_bytes(32, 2, 64) == 2 * 64 * 6144 * memory.PRECOMPUTE_BYTES
    assert memory.sky_bytes(1024, 16) == 112 * 512 * 1024 + 96 * 1024 * 256


def test_sample_indices_even_and_bounded():
    assert list(memory.sample_indices(5)) == [0, 1, 2, 3, 4]
    idx = memory.sample_indices(1681)
    assert len(idx) == memory.SAMPLE_VERTICES and idx[0] == 0 and idx[-1] == 1680
    assert np.all(np.diff(idx) >= 26) and np.all(np.diff(idx) <= 27)  # 1680 / 63 = 26.7
    assert len(memory.sample_indices(0)) == 0


def test_estimate_sums_and_describes():
    e = memory.Estimate((memory.Part("a", 3 << 30, "why"), memory.Part("b", 1 << 20), memory.Part("c", 5 << 20),
                         memory.Part("d", 1 << 10)))
    assert e.total == (3 << 30) + (6 << 20) + (1 << 10)
    assert e.describe(2) == "a 3.0 GiB (why) + c 5.0 MiB + 2 smaller parts 1.0 MiB"
    assert (e + memory.Estimate((memory.Part("x", 1),))).total == e.total + 1


def test_run_estimate_adds_its_parts():
    from prt.scene.model import default_scene

    s = default_scene(41, 64, 48)
    cfg = PRTConfig(R=16, spp_side=3, env_supersample=4, storage="float32")  # float32 arithmetic
    e = memory.run_estimate(s, cfg, nnz=[memory.Sample(100.0, 0.1), 50.0], vertices={0: 1000}, threads=3,
                            store_index=0)
    t0, t1 = memory.transfer_bytes(1000, 100.0), memory.transfer_bytes(642, 50.0)
    parts = {p.label: p.bytes for p in e.parts}
    # the largest peak: its layout being built (one tile: 2.0 + 2.6 + 3.3 x 0.1 = 4.93, 2.93 x 806,000 B above
    # held against the sphere's 5.9 x 260,652 B); the other held with its layout (x2)
    assert abs(parts["transfer of 'ground'"] - 4.93 * t0) <= 1
    assert parts["transfer of 'sphere'"] == int(memory.TRANSFER_HELD_FACTOR * t1)
    assert parts["refinement row store"] == t0 - 2 * 1000  # the store holds no row order
    assert parts["meshes"] == 1_642 * memory.MESH_BYTES_PER_VERTEX
    assert parts["precompute scratch"] == memory.precompute_scratch_bytes(16, 3)
    assert parts["render"] == memory.render_bytes(64, 48, 3)
    assert parts["cube projection"] == memory.projection_bytes(512, 16, 4)
    assert e.total == sum(parts.values()) and e.nnz == (100.0, 50.0) and e.samples[1] == memory.Sample(50.0, 1.0)
    dense = memory.run_estimate(s, cfg, vertices={0: 10_000}, threads=3)
    assert memory.is_dense(dense, 16) and not memory.is_dense(e, 16)
    # the dense bound: every column sparse (share 1); the larger peak above held is counted at its peak factor,
    # the other held
    dparts = dict((p.label, p.bytes) for p in dense.parts)
    sizes = {"ground": (memory.transfer_bytes(10_000, 1536), memory.relight_peak_factor(1.0, vertices=10_000)),
             "sphere": (memory.transfer_bytes(642, 1536), memory.relight_peak_factor(1.0, vertices=642))}
    big = max(sizes, key=lambda k: (sizes[k][1] - memory.TRANSFER_HELD_FACTOR) * sizes[k][0])
    for name, (b, f) in sizes.items():
        want = f * b if name == big else memory.TRANSFER_HELD_FACTOR * b
        assert abs(dparts[f"transfer of {name!r}"] - want) <= 1, name


def test_relight_peak_factor():
    a, b, c = memory.LAYOUT_PEAK_FACTORS["float32"]
    assert memory.relight_peak_factor(0.0) == a + b == memory.relight_peak_factor(0.0, vertices=1024)
    assert abs(memory.relight_peak_factor(1.0) - (a + b + c)) < 1e-12
    assert abs(memory.relight_peak_factor(0.5, vertices=4096) - (a + (b + 0.5 * c) / 4)) < 1e-12
    a, b, c = memory.LAYOUT_PEAK_FACTORS["float16"]
    assert abs(memory.relight_peak_factor(0.2, "float16", 2048) - (a + (b + 0.2 * c) / 2)) < 1e-12


# ---------------------------------------------------------------------------------------------- constants


def test_render_bytes_bound_the_renderer():
    from prt.geometry.raytrace import RayCaster
    from prt.render.raster import render
    from prt.scene.model import default_scene

    s = default_scene(11, 64, 64)
    cols = [np.ones((o.n_vertices, 3), np.float32) for o in s.objects]
    caster = RayCaster(s.meshes())
    render(s, cols, spp_side=2, seed=0, caster=caster)
    measured = _peak(lambda: render(s, cols, spp_side=2, seed=0, caster=caster))
    est = memory.render_bytes(64, 64, 2)
    assert measured <= est <= 1.6 * measured, (measured, est)  # 196 B per sample measured, 256 estimated


def test_projection_bytes_bound_the_projection(backend):
    """Each backend: the numba kernel holds the three sub-texel arrays (24.0 B an entry measured),
    the numpy quadrature a slab of samples more (164 .. 220 B a sample measured, 256 estimated)."""
    from prt.lighting.envmap import procedural_sky
    from prt.lighting.projection import from_latlong

    env = procedural_sky(512)
    from_latlong(env, 8, 0.0, 8)  # compile / warm outside the measurement
    measured = _peak(lambda: from_latlong(env, 16, 0.0, 8))
    est = memory.projection_bytes(512, 16, 8)
    assert measured <= est <= 1.6 * measured, (backend, measured, est)


def test_sky_bytes_bound_the_sky():
    from prt.lighting.envmap import procedural_sky

    measured = _peak(lambda: procedural_sky(1024, supersample=16))
    est = memory.sky_bytes(1024, 16)
    assert measured <= est <= 2 * measured, (measured, est)


#: estimate / tracemalloc peak of render_prt allowed: the estimate counts the numba relight's tile layout
#: being built as if at once with every other part (2.07 measured with numba since the tile layout; the
#: column layout's build peaked higher, 1.8 .. 2.0); the plain CSR product has no layout (x1)
PIPELINE_FACTOR = {True: 2.3, False: 3.5}


def test_run_estimate_bounds_render_prt_peak(backend):
    """The whole PRT pipeline (precompute, projection, relight, render) on the default scene at
    61 x 61: tracemalloc's peak under the sampled estimate, and within :data:`PIPELINE_FACTOR`."""
    import dataclasses

    from prt.pipeline import render_prt
    from prt.scene.model import default_scene
    from prt.transfer.precompute import warmup

    s = default_scene(61, 64, 64)
    s = dataclasses.replace(s, environment=dataclasses.replace(s.environment, rotate_y=17.0))  # not memoised yet
    cfg = PRTConfig(R=16, storage="float32")  # the model counts float32 bytes (an upper bound for float16)
    warmup()
    render_prt(default_scene(5, 8, 8), cfg)  # kernels loaded outside the measurement
    est = memory.run_estimate(s, cfg, nnz=memory.sample_scene(s, cfg))
    measured = _peak(lambda: render_prt(s, cfg))
    assert measured <= est.total <= PIPELINE_FACTOR["numba" in backend] * measured, (measured, est.describe(8))


# ---------------------------------------------------------------------------------------------- the sample


def _scenes():
    from prt.scene.build import load_scene_file
    from prt.scene.model import default_scene

    out = [("default", default_scene())]
    if (ASSETS / "meshes" / "bun_zipper_res3.ply").exists():
        out.append(("bunny_rooitou", load_scene_file(REPO / "scenes" / "bunny_rooitou.toml")))
    return out


@pytest.mark.parametrize("name, scene", _scenes(), ids=[n for n, _ in _scenes()])
def test_sampled_transfer_size_within_the_stated_factor(name, scene):
    from prt.pipeline import scene_transfers
    from prt.refine.adaptive import refine_scene
    from prt.refine.config import RefineConfig
    from prt.refine.uniform import uniform_object

    cfg = PRTConfig(R=16, storage="float32")  # the model counts float32 bytes (an upper bound for float16)
    nnz = [x.nnz for x in memory.sample_scene(scene, cfg)]
    for o, x, t in zip(scene.objects, nnz, scene_transfers(scene, cfg)):  # every object's own vertices
        r = memory.transfer_bytes(o.n_vertices, x) / t.nbytes
        assert OWN_FACTOR[0] <= r <= OWN_FACTOR[1], (name, o.name, r)
    i = scene.receiver_index()
    uni = scene.replace_object(i, uniform_object(scene.objects[i], 81))
    t = scene_transfers(uni, cfg)[i]
    r = memory.transfer_bytes(81 * 81, nnz[i]) / t.nbytes
    assert OWN_FACTOR[0] <= r <= OWN_FACTOR[1], (name, "uniform 81 x 81", r)
    res = refine_scene(scene, RefineConfig(method="adaptive", criterion="paper", vertices=3000), cfg)
    r = memory.transfer_bytes(3000, nnz[i]) / res.transfer.nbytes
    assert ADAPTIVE_FACTOR[0] <= r <= ADAPTIVE_FACTOR[1], (name, "adaptive 3000", r)


# ---------------------------------------------------------------------------------------------- the limit


def test_cgroup_limits_v1_v2_and_own_group(tmp_path):
    root = tmp_path / "cg"
    (root / "memory" / "job").mkdir(parents=True)
    (root / "own").mkdir()
    (root / "memory.max").write_text("max\n")  # v2, no limit
    (root / "memory" / "memory.limit_in_bytes").write_text("9223372036854771712\n")  # v1, no limit
    (root / "memory" / "job" / "memory.limit_in_bytes").write_text(f"{6 << 30}\n")
    (root / "own" / "memory.max").write_text(f"{4 << 30}\n")
    proc = tmp_path / "cgroup"
    proc.write_text("4:memory:/job\n0::/own\n")
    assert sorted(memory._cgroup_limits(str(root), str(proc))) == [4 << 30, 6 << 30]
    proc.write_text("4:cpu:/job\n")
    assert memory._cgroup_limits(str(root), str(proc)) == []
    assert memory._cgroup_limits(str(tmp_path / "absent"), str(tmp_path / "absent")) == []


def test_mem_available(tmp_path):
    f = tmp_path / "meminfo"
    f.write_text("MemTotal:       24683584 kB\nMemFree:  100 kB\nMemAvailable:   23702736 kB\n")
    assert memory._mem_available(str(f)) == 23702736 * 1024
    f.write_text("MemTotal: 1 kB\n")
    assert memory._mem_available(str(f)) is None


def test_available_memory_is_the_smaller(monkeypatch):
    monkeypatch.setattr(memory, "_cgroup_limits", lambda: [3 << 30, 5 << 30])
    monkeypatch.setattr(memory, "_mem_available", lambda: 4 << 30)
    assert memory.available_memory() == (3 << 30, "the cgroup memory limit")
    monkeypatch.setattr(memory, "_mem_available", lambda: 2 << 30)
    assert memory.available_memory() == (2 << 30, "MemAvailable")
    monkeypatch.setattr(memory, "_cgroup_limits", lambda: [])
    assert memory.resolve_limit() == (2 << 30, "2.0 GiB available (MemAvailable)")
    assert memory.resolve_limit("8G") == (8 << 30, "--max-memory 8.0 GiB")


def test_check_refuses_with_one_line():
    e = memory.Estimate((memory.Part("transfer of 'ground'", 10 << 30, "4,000,000 vertices"),))
    memory.check(e, (10 << 30, "x"), what="render a.toml")  # equal: fine
    with pytest.raises(InputError) as err:
        memory.check(e, (8 << 30, "8.0 GiB available (MemAvailable)"), what="render a.toml", change="--vertices")
    msg = str(err.value)
    assert msg == ("render a.toml: needs about 10.0 GiB of memory, more than 8.0 GiB available (MemAvailable): "
                   "transfer of 'ground' 10.0 GiB (4,000,000 vertices); lower --vertices or raise --max-memory "
                   "(e.g. --max-memory 11G) if the machine has it")


def test_check_run_samples_only_when_the_dense_bound_is_too_big(monkeypatch):
    from prt.scene.model import default_scene

    s = default_scene(41, 16, 16)
    cfg = PRTConfig(R=16)
    calls = []
    real = memory.sample_object
    monkeypatch.setattr(memory, "sample_object", lambda *a, **k: calls.append(a[1]) or real(*a, **k))
    big = memory.check_run(s, cfg, (1 << 40, "1 TiB"), what="x")
    assert calls == [] and memory.is_dense(big, 16)
    dense = memory.run_estimate(s, cfg).total
    est = memory.check_run(s, cfg, (dense - 1, "just below the dense bound"), what="x")
    assert calls == [0, 1] and est.total < dense
    with pytest.raises(InputError, match="^x: needs about .* more than 1 KiB: "):
        memory.check_run(s, cfg, (1024, "1 KiB"), what="x")
    assert calls == [0, 1]  # refused on the parts that need no sample (render, projection, scratch)


def test_sample_sparse_share_and_the_layout_peak():
    """The sample's share of non-zeros in sparse layout columns is the full transfer's, and the peak
    factor from it bounds tracemalloc's peak of building the layout (a grid: nearly all dense; the
    paper's sphere: about a third sparse), within 1.25 x."""
    from prt.pipeline import scene_transfers
    from prt.scene.model import default_scene
    from prt.transfer.blocks import TileLayout

    s = default_scene(41)
    cfg = PRTConfig(R=16, storage="float32")
    for o, x, t in zip(s.objects, memory.sample_scene(s, cfg), scene_transfers(s, cfg)):
        held = t.nbytes
        measured = (_peak(lambda: TileLayout(t.stored, order=t.row_order)) + held) / held
        est = memory.relight_peak_factor(x.sparse, vertices=t.n)
        assert measured <= est <= 1.25 * measured, (o.name, x, measured, est)


def test_run_estimate_counts_the_refinement_store_in_the_stored_format():
    """The refinement holds its rows once, in the stored format (float16: the codes; no float32 copy beside
    them), and the midpoint criterion's probes PROBES_PER_VERTEX times that."""
    from prt.scene.model import default_scene

    s = default_scene(41, 64, 48)
    for storage in ("float32", "float16"):
        cfg = PRTConfig(R=16, storage=storage)
        e = memory.run_estimate(s, cfg, nnz=[100.0, 50.0], vertices={0: 10_000}, threads=2, store_index=0,
                                probes=True)
        parts = {p.label: p.bytes for p in e.parts}
        assert parts["refinement row store"] == memory.transfer_bytes(10_000, 100.0, storage, columns=6 * 16 * 16,
                                                                      store=True)
        assert parts["midpoint probes"] == int(memory.PROBES_PER_VERTEX * parts["refinement row store"])


def test_float16_byte_model_matches_real_rows_and_a_real_store():
    """transfer_bytes counts what float16 rows hold (masks or indices, the smaller) and what the refinement's
    CompactRowStore holds (both), to the byte, for dense-ish and sparse rows."""
    import numpy as np
    import scipy.sparse as sp

    from prt.transfer.compact import CompactRows, CompactRowStore

    rng = np.random.default_rng(3)
    M = 6 * 16 * 16
    for per_row in (300, 12):  # masks win, indices win
        n = 50
        cols = np.stack([np.sort(rng.choice(M, per_row, replace=False)) for _ in range(n)]).ravel()
        m = sp.csr_matrix((rng.random(n * per_row).astype(np.float32) + 0.5, cols, np.arange(n + 1) * per_row),
                          shape=(n, M))
        c = CompactRows.from_csr(m)
        held = sum(a.nbytes for a in (c.codes, c.indptr, c.scale)) + getattr(c, c.kind).nbytes
        # n of n + 1 row pointers, and a Transfer's uint16 row order
        assert memory.transfer_bytes(n, per_row, "float16", columns=M) == held - 8 + 2 * n, c.kind
        st = CompactRowStore(c)
        buffers = sum(a.nbytes for a in (st.codes, st.indices, st.mask, st.indptr[1:], st.scale))
        assert memory.transfer_bytes(n, per_row, "float16", columns=M, store=True) == buffers
