"""The compact float16 transfer storage (prt/transfer/compact.py): exact encoding rules first, then the
precompute, the relight paths and the files reading it, then the error floor on a real scene."""
import zipfile

import numpy as np
import pytest

from prt import backends
from prt.config import PRTConfig, check_config
from prt.errors import InputError
from prt.lighting.coefficients import truncate
from prt.relight.product import relight, relight_columns, relight_numba, relight_simple
from prt.scene.model import default_scene
from prt.transfer.compact import HALF_TINY, SCALE_TOP, CompactRows, decode_values, encode, index_dtype
from prt.transfer.context import PrecomputeContext, scene_caster
from prt.transfer.blocks import TileLayout
from prt.transfer.layout import ColumnLayout
from prt.transfer.matrix import Transfer
from prt.transfer.precompute import compute_transfer, ray_offset

#: float16 has an 11-bit significand: round to nearest is within 2^-11 of the value (relative), exactly
HALF_REL = 2.0 ** -11

#: relight agreement between the backends over the float16 storage, relative to the largest |B|: the
#: same bound as for float32 (tests/test_fast_paths.py RELIGHT_TOLERANCE, float32 partial sums of the
#: same decoded values in other orders)
RELIGHT_TOLERANCE = 1e-5

#: the floor of issue 14: the stored format may add at most 0.1 % relative RMSE to the relit receiver
#: (all lighting terms) against float32 at the same sparsification. Measured on default_scene(21) at
#: R = 32 (this test, -s): ground 9.7e-5, sphere 1.5e-4 (the 41 x 41 ground: 9.8e-5; every suite scene:
#: harness/compact_tradeoff.py)
MAX_ADDED_REL_RMSE = 1e-3


def _small():
    scene = default_scene(13)
    g = scene.objects[0]
    return scene, g, scene_caster(scene), ray_offset(scene.scale())


def _rel_rms(a, b):
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    return float(np.sqrt(np.mean((a - b) ** 2) / np.mean(b ** 2)))


def _rel_max(a, b):
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    return float(np.abs(a - b).max() / np.abs(b).max())


# ----------------------------------------------------------------------------- the encoding, exactly
def test_encoding_rules_are_exact():
    rng = np.random.default_rng(0)
    counts = np.array([5, 0, 7, 3])
    vals = (rng.normal(size=counts.sum()) * np.repeat([1e-3, 1.0, 40.0, 1e5], counts)).astype(np.float32)
    vals[-1] = 0.0  # a row with an explicit zero beside others
    codes, scale = encode(vals, counts)
    assert codes.dtype == np.uint16 and scale.dtype == np.float32 and scale[1] == 1.0  # empty row: scale 1
    m, e = np.frexp(scale)
    assert np.all(m == 0.5)  # powers of two
    rows = np.repeat(np.arange(4), counts)
    half = codes.view(np.float16).astype(np.float64)
    for r in (0, 2, 3):  # the row's largest lies in [2^14, 2^15) after scaling
        assert 2.0 ** (SCALE_TOP - 1) <= np.abs(half[rows == r]).max() < 2.0 ** SCALE_TOP
    dec = decode_values(codes, scale[rows])
    assert np.array_equal(dec.astype(np.float64), half * scale[rows])  # decoding is exact in float32
    nz = vals != 0
    assert np.all(np.abs(dec[nz] - vals[nz]) <= HALF_REL * np.abs(vals[nz]))  # round to nearest
    again, scale2 = encode(dec, counts)  # encoding what it decodes gives the same codes (no binade bump here)
    assert np.array_equal(again, codes) and np.array_equal(scale2, scale)


def test_a_largest_that_rounds_up_takes_the_next_binade():
    """A row max that rounds up to 2^15 doubles the scale; decoding and encoding again then gives the same
    values, also for a code at the bottom of the normal range (no second flush)."""
    s = np.float32(2.0 ** -15)  # the scale of a row whose largest is in [0.5, 1)
    top = np.float32(32766.0) * s  # rounds up to 32768 at that scale
    vals = np.array([top, np.float32(1.5 * 2.0 ** -14) * s, 0.25], np.float32)
    codes, scale = encode(vals, [3])
    assert scale[0] == 2 * s
    dec = decode_values(codes, np.repeat(scale, 3))
    assert np.all(np.abs(codes.view(np.float16).astype(np.float64)) < 2.0 ** SCALE_TOP)
    again, scale2 = encode(dec, [3])
    assert np.array_equal(decode_values(again, np.repeat(scale2, 3)), dec)
    rng = np.random.default_rng(5)  # and on random rows whose largest sits near the top of a binade
    counts = np.full(200, 20)
    v = rng.normal(size=4000).astype(np.float32)
    v[::20] = np.float32(1.0) - rng.random(200).astype(np.float32) * np.float32(2.0 ** -12)
    c, sc = encode(v, counts)
    d = decode_values(c, np.repeat(sc, counts))
    c2, sc2 = encode(d, counts)
    assert np.array_equal(decode_values(c2, np.repeat(sc2, counts)), d)


def test_halves_below_the_smallest_normal_are_flushed_to_zero():
    vals = np.array([1.0, 2.0 ** -29, -(2.0 ** -40), 2.0 ** -27], np.float32)  # row max 1: scaled by 2^14
    codes, scale = encode(vals, [4])
    half = codes.view(np.float16)
    assert scale[0] == 2.0 ** -(SCALE_TOP - 1)
    assert half[1] == 0 and half[2] == 0 and codes[2] == 0  # below 2^-14 after scaling: +0, never subnormal
    assert half[3] == np.float16(2.0 ** -13) and abs(half[3]) >= HALF_TINY


def test_index_type_is_uint16_while_it_fits():
    assert index_dtype(6 * 32 * 32) == np.uint16 and index_dtype(6 * 104 * 104) == np.uint16
    assert index_dtype(6 * 128 * 128) == np.int32


# ----------------------------------------------------------------------------- the precompute
@pytest.mark.parametrize("chunk", [5, 64])
def test_chunked_precompute_encodes_as_the_whole_matrix(backend, chunk):
    """Encoding each chunk as it is computed gives the bits of encoding the float32 result whole, for
    any chunk size and backend; the squared norms are the decoded rows' (as row_sqnorms gives them)."""
    from prt.refine.criteria import row_sqnorms

    scene, g, caster, off = _small()
    t32 = compute_transfer(g.positions, g.normals, PrecomputeContext(R=8, ray_offset=off), caster=caster)
    t16 = compute_transfer(g.positions, g.normals, PrecomputeContext(R=8, ray_offset=off, storage="float16"),
                           caster=caster, chunk=chunk, threads=2)
    want = CompactRows.from_csr(t32.matrix)
    assert t16.storage == "float16" and t32.storage == "float32"
    assert t16.stored.kind == want.kind
    for a in want.payload_names:
        assert np.array_equal(getattr(t16.stored, a), getattr(want, a)), a
    assert t16.stored.indices_of().dtype == np.uint16
    assert np.array_equal(t16.sqnorms, row_sqnorms(t16.matrix))
    assert t16.nbytes < 0.55 * t32.nbytes  # 2 bytes a non-zero + a row's mask against 8 bytes a non-zero


def test_subset_and_vstack_keep_the_codes():
    scene, g, caster, off = _small()
    t = compute_transfer(g.positions, g.normals, PrecomputeContext(R=8, ray_offset=off, storage="float16"),
                         caster=caster)
    rows = np.array([5, 0, 17, 3])
    sub = t.subset(rows)
    assert sub.storage == "float16"
    assert (sub.matrix != t.matrix[rows]).nnz == 0
    both = Transfer.vstack([t.subset(np.arange(10)), t.subset(np.arange(10, t.n))])
    assert both.stored.kind == t.stored.kind
    for a in t.stored.payload_names:
        assert np.array_equal(getattr(both.stored, a), getattr(t.stored, a)), a


# ----------------------------------------------------------------------------- the relight
def test_integer_half_decode_is_exact_for_every_code():
    """The half decode of CPUs without the hardware conversion (prt.backends.values.half_bits_to_float, used
    where numba compiles without F16C, e.g. NUMBA_CPU_NAME=generic) gives numpy's float32 of every one of the
    65,536 halves, bit for bit (signed zeros, subnormals, infinities and NaN payloads included)."""
    pytest.importorskip("numba")
    from numba import njit

    from prt.backends.values import _half_bits_to_float

    @njit
    def decode_all(codes, out):
        for i in range(codes.shape[0]):
            out[i] = _half_bits_to_float(codes[i])

    codes = np.arange(1 << 16, dtype=np.uint32).astype(np.uint16)
    got = np.empty(len(codes), np.float32)
    decode_all(codes, got)
    want = codes.view(np.float16).astype(np.float32)
    finite = np.isfinite(want)
    np.testing.assert_array_equal(got[finite].view(np.uint32), want[finite].view(np.uint32))
    nan = np.isnan(want)  # numpy's NaN conversion keeps the payload shifted into place, as the decode does
    np.testing.assert_array_equal(got[nan].view(np.uint32) & 0x7FFFFFFF, want[nan].view(np.uint32) & 0x7FFFFFFF)
    assert np.array_equal(np.isinf(got), np.isinf(want)) and np.array_equal(np.signbit(got), np.signbit(want))


_GENERIC_CPU_RELIGHT = """
import numpy as np, scipy.sparse as sp
from prt.backends.values import native_half
from prt.relight.product import numba_kernel, relight_numba
from prt.transfer.compact import CompactRows
from prt.transfer.blocks import TileLayout
from prt.transfer.layout import ColumnLayout
assert numba_kernel() is not None
m = sp.random(40, 96, density=0.4, format="csr", random_state=1, dtype=np.float32)
L = np.random.default_rng(3).normal(size=(96, 3))
np.save("OUT", relight_numba(ColumnLayout(CompactRows.from_csr(m)), L, threads=1))
print(native_half())
"""


def test_relight_without_hardware_half_conversion(tmp_path):
    """With numba compiling for a CPU without F16C (NUMBA_CPU_NAME=generic: LLVM's half conversion would call a
    routine the JIT lacks and crash the process) the relight kernel takes the integer decode and gives the float64
    product of the decoded rows within the tolerance (not this machine's bits: without FMA the kernel rounds its
    products apart). In a fresh process with its own numba cache."""
    pytest.importorskip("numba")
    import os
    import subprocess
    import sys

    import scipy.sparse as sp

    out = tmp_path / "generic.npy"
    env = dict(os.environ, NUMBA_CPU_NAME="generic", NUMBA_CACHE_DIR=str(tmp_path / "numba"), PRT_BACKENDS="numba")
    env.pop("NUMBA_CPU_FEATURES", None)
    r = subprocess.run([sys.executable, "-c", _GENERIC_CPU_RELIGHT.replace("OUT", str(out))], env=env,
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    assert r.stdout.strip().splitlines()[-1] == "False"  # the generic target has no hardware conversion
    m = sp.random(40, 96, density=0.4, format="csr", random_state=1, dtype=np.float32)
    L = np.random.default_rng(3).normal(size=(96, 3))
    ref = CompactRows.from_csr(m).decoded().astype(np.float64) @ L
    assert _rel_max(np.load(out), ref) < RELIGHT_TOLERANCE


def test_relight_paths_read_the_codes(backend):
    """Every relight path over the float16 storage gives the float64 product of the decoded rows within
    the tolerance; the numba kernel the same bits run to run and for 1 and 2 threads and any block."""
    scene, g, caster, off = _small()
    t = compute_transfer(g.positions, g.normals, PrecomputeContext(R=8, ray_offset=off, storage="float16"),
                         caster=caster)
    dense = t.matrix.toarray().astype(np.float64)
    L = np.random.default_rng(2).normal(size=(t.stored.shape[1], 3))
    alb = np.array([0.8, 0.5, 0.3])
    for k in (1, 7, 60, len(L)):
        Lk = truncate(L, k)
        ref = dense @ Lk
        for block, lay in [(b, ColumnLayout(t.stored, block=b)) for b in (1024, 16)] + \
                [(b, TileLayout(t.stored, block=b, order=t.row_order)) for b in (1024, 300, 16)]:
            assert lay.dense.dtype == np.uint16 and lay.sval.dtype == np.uint16
            assert np.array_equal(lay.scale, t.stored.scale[getattr(lay, "order", slice(None))])
            assert _rel_max(relight_columns(lay, Lk, use_numba=False), ref) < RELIGHT_TOLERANCE, (k, block)
            if "numba" in backend:
                one = relight_numba(lay, Lk, alb, threads=1)
                assert _rel_max(one, ref * alb) < RELIGHT_TOLERANCE, (k, block)
                assert np.array_equal(one, relight_numba(lay, Lk, alb, threads=2))
                assert np.array_equal(one, relight_numba(lay, Lk, alb, threads=1))
        assert _rel_max(relight_simple(t, Lk, alb), ref * alb) < RELIGHT_TOLERANCE, k
        assert _rel_max(relight(t, Lk, alb), ref * alb) < RELIGHT_TOLERANCE, k


def test_float16_layout_reads_fewer_bytes():
    """All terms read the whole tile layout, in closed form: 4 (float32) or 2 (float16) bytes a dense value and 2
    a dense piece's column id; a sparse non-zero its value and a one-byte row; a sparse entry its id (2) and an
    offset (4) for each part of the tile; the tiles' two int64 pointers, the row order and (float16) the
    scales. One column reads its values, its T lookups, its sparse entries' offsets and each tile's four pointers. float16 reads fewer
    than 0.55 of float32's bytes."""
    scene, g, caster, off = _small()
    ctx = PrecomputeContext(R=8, ray_offset=off)
    t32 = compute_transfer(g.positions, g.normals, ctx, caster=caster)
    t16 = Transfer(CompactRows.from_csr(t32.matrix), 8, row_order=t32.row_order)
    M = t32.stored.shape[1]
    for t, vb in ((t32, 4), (t16, 2)):
        lay = t.columns()
        T = lay.n_tiles
        m_of = np.array([lay.tile_rows(i)[1] for i in range(T)])
        dense = int((np.diff(lay.dptr) * m_of).sum())
        nnz, E = len(lay.sval), len(lay.scol)
        assert lay.srow.dtype == np.uint8 and lay.soff.dtype == np.int32 and lay.dcol.dtype == np.uint16
        want = (vb * dense + 2 * len(lay.dcol) + (vb + 1) * nnz + (2 + 4 * lay.parts) * E + 4
                + 2 * 8 * (T + 1) + lay.order.nbytes + (0 if lay.scale is None else 4 * t.n))
        assert t.touched_bytes(np.arange(M)) == lay.nbytes == want
        c = int(lay.scol[0])  # a column with a sparse entry: its values, lookups and offsets
        tiles_d = np.repeat(np.arange(T), np.diff(lay.dptr))[lay.dcol == c]
        tiles_s = np.repeat(np.arange(T), np.diff(lay.sptr))
        ents = np.flatnonzero(lay.scol == c)
        vals = int(m_of[tiles_d].sum()) * vb + int(sum(lay.soff[(e + 1) * lay.parts] - lay.soff[e * lay.parts]
                                                        for e in ents)) * (vb + 1)
        assert len(set(tiles_s[ents])) == len(ents)
        assert t.touched_bytes([c]) == vals + T * 2 + len(ents) * (lay.parts + 1) * 4 + 2 * T * 16 + \
            lay.order.nbytes + (0 if lay.scale is None else 4 * t.n)
    assert t16.touched_bytes(np.arange(M)) < 0.55 * t32.touched_bytes(np.arange(M))


# ----------------------------------------------------------------------------- files
def test_saved_file_holds_exactly_data_bytes(tmp_path):
    """``Transfer.nbytes`` (the data_bytes of metrics.csv) is the saved file's payload, in both formats."""
    scene, g, caster, off = _small()
    for storage in ("float16", "float32"):
        t = compute_transfer(g.positions, g.normals, PrecomputeContext(R=8, ray_offset=off, storage=storage),
                             caster=caster)
        p = tmp_path / f"{storage}.npz"
        t.save(p)
        names = list(t.stored.payload_names) if storage == "float16" else ["data", "indices", "indptr"]
        names.append("row_order")  # the relight's row order, 2 bytes a vertex here
        assert t.row_order.dtype == np.uint16 and t.payload()["row_order"] is t.row_order
        with np.load(p) as z:
            assert sum(z[a].nbytes for a in names) == t.nbytes
        with zipfile.ZipFile(p) as zf:  # stored uncompressed: the payload is in the file as counted
            assert sum(zf.getinfo(f"{a}.npy").file_size for a in names) >= t.nbytes
        back = Transfer.load(p)
        assert back.storage == storage and back.R == 8 and back.rays == t.rays
        for a, v in t.payload().items():
            assert np.array_equal(back.payload()[a], v) and back.payload()[a].dtype == v.dtype, a


def test_truncated_foreign_and_old_files_are_one_line_errors(tmp_path):
    scene, g, caster, off = _small()
    t = compute_transfer(g.positions, g.normals, PrecomputeContext(R=8, ray_offset=off, storage="float16"),
                         caster=caster)
    good = tmp_path / "t.npz"
    t.save(good)
    cut = tmp_path / "cut.npz"
    cut.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    foreign = tmp_path / "foreign.npz"
    np.savez(foreign, x=np.arange(3))
    old = tmp_path / "old.npz"
    np.savez(old, **{**t.to_arrays(), "version": np.array(1)})
    bad = tmp_path / "bad.npz"
    np.savez(bad, **{**t.to_arrays(), "codes": t.stored.codes[:-1]})  # one code fewer than the mask has bits
    text = tmp_path / "text.npz"
    text.write_text("hello")
    for p in (cut, foreign, old, bad, text):
        with pytest.raises(InputError) as e:
            Transfer.load(p)
        msg = str(e.value)
        assert msg.startswith(str(p)) and "\n" not in msg, msg


def test_cache_keys_and_entries_keep_the_format(tmp_path):
    from harness.cache import TransferCache, transfer_key

    scene, g, caster, off = _small()
    assert transfer_key(scene, 0, PRTConfig(R=8)) != transfer_key(scene, 0, PRTConfig(R=8, storage="float32"))
    t = compute_transfer(g.positions, g.normals, PrecomputeContext(R=8, ray_offset=off, storage="float16"),
                         caster=caster)
    c = TransferCache(tmp_path)
    c.put_transfer("k", t)
    c.put_refined("r", positions=g.positions, faces=g.faces, normals=g.normals, transfer=t, stats={"a": 1})
    for back in (c.get_transfer("k"), c.get_refined("r")[3]):
        assert back.storage == "float16"
        for a, v in t.payload().items():
            assert np.array_equal(back.payload()[a], v), a


def test_storage_is_checked():
    with pytest.raises(InputError, match="^--storage: unknown 'int8'"):
        check_config(PRTConfig(storage="int8"))
    with pytest.raises(InputError, match="^storage: unknown"):
        PrecomputeContext(R=8, storage="bf16")
    assert PRTConfig().storage == "float16"


# ----------------------------------------------------------------------------- refinement
def test_refinement_stores_what_its_criteria_read():
    """An adaptive refinement in float16: the final transfer is float16 and decodes to the rows its
    criteria read (its store), with the same squared norms; the mesh is reported against float32."""
    from prt.refine import RefineConfig, refine_scene
    from prt.refine.criteria import row_sqnorms

    scene = default_scene(9)
    cfg = RefineConfig(method="adaptive", vertices=140, base_vertices=9)
    r16 = refine_scene(scene, cfg, PRTConfig(R=8, storage="float16"))
    r32 = refine_scene(scene, cfg, PRTConfig(R=8, storage="float32"))
    T = r16.transfer
    assert T.storage == "float16" and T.n == r16.scene.objects[r16.index].n_vertices
    assert np.array_equal(T.sqnorms, row_sqnorms(T.matrix))
    fresh = compute_transfer(r16.scene.objects[r16.index].positions, r16.scene.objects[r16.index].normals,
                             PrecomputeContext.for_scene(scene, PRTConfig(R=8, storage="float16")),
                             caster=scene_caster(scene))
    assert T.stored.kind == fresh.stored.kind
    for a in fresh.stored.payload_names:  # the refinement's rows are the precompute's of its vertices, bit for bit
        assert np.array_equal(getattr(T.stored, a), getattr(fresh.stored, a)), a
    print(f"float16 vs float32 refinement: {T.n} vs {r32.transfer.n} vertices, same positions: "
          f"{T.n == r32.transfer.n and np.array_equal(r16.scene.objects[0].positions, r32.scene.objects[0].positions)}")


# ----------------------------------------------------------------------------- the error floor
def test_float16_meets_the_error_floor():
    """float16 adds < 0.1 % relative RMSE to the relit default scene (all lighting terms) against float32."""
    from prt.pipeline import scene_transfers

    scene = default_scene(21)
    L = PrecomputeContext.for_scene(scene, PRTConfig(R=32)).lighting(scene.environment, k="all").coeffs
    t32 = scene_transfers(scene, PRTConfig(R=32, storage="float32"))
    t16 = scene_transfers(scene, PRTConfig(R=32, storage="float16"))
    for a, b, o in zip(t32, t16, scene.objects):
        err = _rel_rms(relight(b, L, o.albedo), relight(a, L, o.albedo))
        print(f"{o.name}: float16 adds {err:.2e} relative RMSE, {b.nbytes / b.n:.0f} against {a.nbytes / a.n:.0f} "
              f"bytes per vertex")
        assert err < MAX_ADDED_REL_RMSE, o.name
        assert b.nbytes < 0.55 * a.nbytes


def test_wide_index_above_65536_columns(backend, tmp_path):
    """R = 128 (98,304 columns): int32 indices, and every path reads them."""
    import scipy.sparse as sp

    M = 6 * 128 * 128
    m = sp.random(6, M, density=0.01, format="csr", dtype=np.float32, random_state=1)
    m.data -= np.float32(0.5)
    t = Transfer(CompactRows.from_csr(m), 128, 0.0)
    assert t.stored.indices_of().dtype == np.int32 and int(t.stored.indices_of().max()) > 65535
    t.save(tmp_path / "w.npz")
    back = Transfer.load(tmp_path / "w.npz")
    L = np.random.default_rng(4).normal(size=(M, 3))
    ref = t.matrix.astype(np.float64) @ L
    for got in (relight(back, L), relight_simple(back, L), relight_columns(back.columns(), L, use_numba=False)):
        assert _rel_max(got, ref) < RELIGHT_TOLERANCE


def test_float16_layout_peak_factor():
    """The memory model's float16 layout factor bounds tracemalloc's peak of building the layout within
    1.25 x (as tests/test_memory.py checks the float32 one), and stays under the float32 model's bytes."""
    import tracemalloc

    from prt import memory
    from prt.pipeline import scene_transfers

    s = default_scene(41)
    cfg = PRTConfig(R=16, storage="float16")
    for o, x, t in zip(s.objects, memory.sample_scene(s, cfg), scene_transfers(s, cfg)):
        held = t.nbytes
        # held in memory: the stored bytes plus n + 1 int64 row pointers
        assert abs(held + 8 * (t.n + 1) - memory.transfer_bytes(t.n, t.nnz / t.n, "float16", columns=t.stored.shape[1])) <= 8
        tracemalloc.start()
        try:
            TileLayout(t.stored, order=t.row_order)
            peak = tracemalloc.get_traced_memory()[1]
        finally:
            tracemalloc.stop()
        measured = (peak + held) / held
        est = memory.relight_peak_factor(x.sparse, "float16", t.n)
        assert measured <= est <= 1.25 * measured, (o.name, x, measured, est)
        assert est * held < memory.relight_peak_factor(x.sparse, vertices=t.n) * memory.transfer_bytes(t.n, t.nnz / t.n)


#: estimate / tracemalloc peak of the float16 pipeline below, by backend (numba?): the estimate adds its
#: parts' peaks as if simultaneous, which the halved transfer no longer dominates; measured 2.26 with
#: numba and 2.63 with numba and Embree (whose ray scratch tracemalloc does not see) since the tile layout
#: (its build peaks lower than the column layout's: tests/test_memory.py), so 2.8; without numba as
#: float32 (3.5)
F16_PIPELINE_FACTOR = {True: 2.8, False: 3.5}


def test_run_estimate_bounds_a_float16_pipeline(backend):
    """The whole PRT pipeline in float16 on the default scene at 61 x 61: tracemalloc's peak under the
    sampled estimate, and within :data:`F16_PIPELINE_FACTOR` of it."""
    import dataclasses
    import tracemalloc

    from prt import memory
    from prt.pipeline import render_prt
    from prt.transfer.precompute import warmup

    s = default_scene(61, 64, 64)
    s = dataclasses.replace(s, environment=dataclasses.replace(s.environment, rotate_y=23.0))  # not memoised yet
    cfg = PRTConfig(R=16, storage="float16")
    warmup()
    render_prt(default_scene(5, 8, 8), cfg)  # kernels loaded outside the measurement
    est = memory.run_estimate(s, cfg, nnz=memory.sample_scene(s, cfg))
    tracemalloc.start()
    try:
        render_prt(s, cfg)
        measured = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert measured <= est.total <= F16_PIPELINE_FACTOR["numba" in backend] * measured, (measured, est.describe(8))


def test_column_kind_is_the_smaller_and_both_round_trip(tmp_path):
    """The stored columns are a mask (2 bytes a non-zero + ceil(M/8) a row) or indices (uint16 + row
    pointers), whichever is fewer bytes: a near-lossless transfer takes the mask, a lossy one (Ng-style
    0.01) the indices; both save, load and decode to the same rows, and subset/vstack re-choose."""
    from harness.experiments.datasize import resparsify
    from prt.transfer.compact import mask_is_smaller, mask_width

    scene, g, caster, off = _small()
    t = compute_transfer(g.positions, g.normals, PrecomputeContext(R=8, ray_offset=off), caster=caster)
    n, M = t.stored.shape
    dense = CompactRows.from_csr(t.matrix)
    lossy = CompactRows.from_csr(resparsify(t.matrix, 0.3))
    assert dense.kind == "mask" and lossy.kind == "indices", (dense.nnz / n, lossy.nnz / n)
    assert dense.nbytes == 2 * dense.nnz + n * (mask_width(M) + 4)
    assert lossy.nbytes == 4 * lossy.nnz + 8 * (n + 1) + 4 * n
    for c in (dense, lossy):
        other = c.in_kind("indices" if c.kind == "mask" else "mask")
        assert other.nbytes > c.nbytes and np.array_equal(other.indices_of(), c.indices_of())
        assert (other.decoded() != c.decoded()).nnz == 0
        assert mask_is_smaller(n, c.nnz, M) == (c.kind == "mask")
        p = tmp_path / f"{c.kind}.npz"
        Transfer(c, 8).save(p)
        back = Transfer.load(p).stored
        assert back.kind == c.kind and (back.decoded() != c.decoded()).nnz == 0
        assert np.array_equal(back.indptr, c.indptr)
        few = c.subset(np.arange(3))  # 3 rows: chosen anew
        assert few.kind == ("mask" if mask_is_smaller(3, few.nnz, M) else "indices")
        both = CompactRows.vstack([c.subset(np.arange(3)), c.subset(np.arange(3, n))])
        assert both.kind == c.kind and np.array_equal(both.codes, c.codes)
    bad = dict(dense.to_arrays())
    bad["mask"] = bad["mask"].copy()
    bad["mask"][0] = 0  # the first row's bits cleared: fewer bits than codes
    with pytest.raises(ValueError, match="mask: .* bits set for"):
        CompactRows.from_arrays(bad, (n, M))
    row = int(np.argmax(np.diff(lossy.indptr) >= 2))  # a row with two indices or more
    a0 = int(lossy.indptr[row])
    swapped = dict(lossy.to_arrays(), indices=lossy.indices.copy())
    swapped["indices"][[a0, a0 + 1]] = swapped["indices"][[a0 + 1, a0]]
    inf = dict(lossy.to_arrays(), codes=lossy.codes.copy())
    inf["codes"][0] = 0x7c00
    for z, msg in ((swapped, "indices: not strictly increasing"), (inf, "codes: an infinite or NaN"),
                   (dict(lossy.to_arrays(), scale=lossy.scale.astype(np.float64)), "scale: expected float32")):
        with pytest.raises(ValueError, match=msg):
            CompactRows.from_arrays(z, (n, M))
    with pytest.raises(ValueError, match="repeats a column"):
        CompactRows.from_parts(np.zeros(2, np.uint16), np.array([3, 3]), [2], np.ones(1, np.float32), 64)


@pytest.mark.parametrize("M", [8, 13, 64, 6144, 70000])
def test_masks_and_indices_convert_both_ways_with_every_backend(backend, M):
    """Column masks made from indices (``mask_rows``) give those indices back (``indices_of``), whole and for
    a range of rows, with the numba kernels and with the numpy path: rows empty, full and random, M a
    multiple of 8 or not (the pad bits past M stay 0), uint16 and int32 indices; a row whose set bits are
    more or fewer than its row pointers say is an error naming it, not indices shifted between rows."""
    from prt.transfer.compact import index_dtype, mask_rows

    rng = np.random.default_rng(M)
    rows = [np.zeros(0, np.int64), np.arange(M)] + [np.flatnonzero(rng.random(M) < p) for p in (0.01, 0.3, 0.9)]
    counts = np.array([len(r) for r in rows])
    idx = np.concatenate(rows).astype(index_dtype(M))
    mask = mask_rows(idx, counts, M)
    if M % 8:
        assert not np.any(mask[:, -1] & np.uint8((1 << (8 - M % 8)) - 1))
    c = CompactRows(np.ones(len(idx), np.uint16), np.concatenate([[0], np.cumsum(counts)]),
                    np.ones(len(rows), np.float32), (len(rows), M), mask=mask)
    np.testing.assert_array_equal(c.indices_of(), idx)
    assert c.indices_of().dtype == idx.dtype
    np.testing.assert_array_equal(c.indices_of(2, 4), idx[counts[:2].sum():counts[:4].sum()])
    # a bit more than row 0 holds; a bit fewer than the full row 1 holds; a bit moved from row 1 to row 0 (the
    # total unchanged): each names the first row whose count is wrong
    for flips, row in (([(0, 0)], 0), ([(1, 0)], 1), ([(0, 0), (1, 0)], 0)):
        bad = mask.copy()
        for f in flips:
            bad[f] ^= np.uint8(128)
        with pytest.raises(ValueError, match=f"^CompactRows: row {row}'s mask holds a different number"):
            CompactRows(c.codes, c.indptr, c.scale, c.shape, mask=bad).indices_of()
    bad = mask.copy()
    bad[1] = 0  # the full row emptied: named by its own number when a range from row 1 is asked for
    with pytest.raises(ValueError, match="row 1's mask"):
        CompactRows(c.codes, c.indptr, c.scale, c.shape, mask=bad).indices_of(1, 4)
