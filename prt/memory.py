"""Memory estimates made before any work (issue 15), and the memory there is to spend.

A run's peak memory is dominated by the sparse transfer: ``vertices x non-zeros per vertex x 8 bytes``
(a float32 value and an int32 column index per non-zero, :attr:`prt.transfer.Transfer.nbytes` of the
float32 storage; 2 bytes and a row's column mask in the default float16 storage, :data:`STORAGE_BYTES`,
with its own measured layout factors). The
non-zeros per vertex depend on the scene (a shadowed vertex needs more wavelets than a lit one), so
they are measured: :func:`sample_object` runs the real precompute on :data:`SAMPLE_VERTICES` evenly
spaced vertices of the object itself (a few milliseconds at R = 32), which also gives the share of
non-zeros in sparse columns of the relight layout (whose construction costs the most). Around it, every other buffer
of size proportional to a user's flag is counted from its closed form, with constants measured by
tracemalloc (``prt-harness bench --scale`` prints the estimate beside the measured peak):

==========================  ==========================================================  =========
part                        bytes                                                       constant
==========================  ==========================================================  =========
transfer, held              vertices x (nnz x 8 + 4 + 2; 4 past 65,536 vertices)       exact
transfer, at peak           x :func:`relight_peak_factor` (csr, the relight layout     2.0 + (2.6 +
                            being built, one tile's csc copy; s = the share of         3.3 s) f
                            non-zeros in sparse columns, f = 1,024 / vertices, <= 1)   (1.8 .. 5.3)
precompute scratch          threads x chunk x 6R^2 x :data:`PRECOMPUTE_BYTES`           64
render                      width x height x spp_side^2 x :data:`RENDER_BYTES_PER_SAMPLE`  256 (196)
cube projection             24 x (R sub + 1)^2, sub = ceil(supersample W / 4R)          24 (24.0)
                            (:func:`projection_bytes`: three float64 sub-texel arrays;
                            without numba also a slab of 2^21 samples x 256 B)
procedural sky              :func:`sky_bytes`                                           see there
==========================  ==========================================================  =========

:func:`available_memory` is the smaller of the cgroup limit and ``MemAvailable``; :func:`check`
refuses, with one line giving the estimate, the memory available and the flag to change, an
estimate above the limit (``--max-memory`` on the command line, default: the available memory).

Everything here is arithmetic on sizes except :func:`sample_object` (a precompute of a few vertices),
:func:`latlong_shape` (reads an image header) and :func:`available_memory` (reads /proc and /sys).
"""
from __future__ import annotations

import math
import os
import re
from dataclasses import dataclass

import numpy as np

from prt.errors import InputError

#: vertices of an object whose transfer :func:`sample_object` computes to measure non-zeros per vertex
SAMPLE_VERTICES = 64


#: bytes per non-zero of a transfer: float32 value + int32 column index
BYTES_PER_NONZERO = 8


#: bytes per row of a transfer: int32 row pointer
BYTES_PER_ROW = 4


#: (bytes per non-zero, bytes per row besides the column mask) of each stored format held in memory
#: (:mod:`prt.transfer.compact`): float32 as above; float16: half code, int64 row pointer + float32
#: scale, plus the row's column mask of ``ceil(M / 8)`` bytes or 2 (4) bytes a non-zero of column index
#: (:func:`transfer_bytes`)
STORAGE_BYTES = {"float32": (BYTES_PER_NONZERO, BYTES_PER_ROW), "float16": (2, 12)}


#: peak / held bytes of a transfer while its relight layout (:class:`prt.transfer.blocks.TileLayout`) is built,
#: ``A + (B + C x s) x f`` by storage: ``A`` the transfer, the layout and what does not depend on the tile;
#: ``B`` per unit ``f`` = (rows of the largest tile) / (rows), for the one tile's rows and csc copy being
#: built at a time (a mesh of one tile copies its whole transfer; one of ten tiles a tenth); ``C`` per unit
#: share ``s`` of non-zeros in sparse columns (:class:`Sample`), for the slices of a tile's sparse columns.
#: Fitted to tracemalloc peaks on the default scene at R = 16 (checked by
#: tests/test_memory.py::test_sample_sparse_share_and_the_layout_peak and its float16 twin in
#: tests/test_compact.py): float32 ground (s = 0.014 .. 0.016) 3.16, 2.38, 1.85 at 1,681, 3,721 and
#: 10,201 vertices (f = 0.61, 0.28, 0.10), sphere (642 vertices, f = 1, s = 0.337) 5.31; float16 7.25, 4.62,
#: 2.94 and 13.45; rounded up so that every measurement is below the estimate and above 0.8 of it, and ``A``
#: at least :data:`TRANSFER_HELD_FACTOR` (a peak is never below what is held after it). float16's factors
#: are larger because its stored bytes are fewer (2 a non-zero against 8), not its peak
LAYOUT_PEAK_FACTORS = {"float32": (2.0, 2.6, 3.3), "float16": (2.3, 8.5, 8.6)}


#: held / transfer bytes of a transfer that has been relit: the rows and their cached tile layout (the
#: layout measured 0.54 x the stored bytes on a float32 ground and 0.81 x on the sphere; a float16 layout
#: 0.95 and 1.46 x its fewer stored bytes, so a relit float16 sphere holds about 2.5 x: under-counted here,
#: the estimate of the one being built is the larger)
TRANSFER_HELD_FACTOR = 2.0


#: bytes per (vertex x texel) of a precompute chunk in flight: ray origins, directions and texel ids
#: (28 B) or the numpy path's dense rows and temporaries (48 B), plus two chunks of CSR pieces per
#: worker (2 x 8 B)
PRECOMPUTE_BYTES = 64


#: bytes per vertex of a mesh and its ray caster: float64 positions and normals, int64 faces (two
#: per vertex), their float32 copies for Embree and its BVH
MESH_BYTES_PER_VERTEX = 256


#: bytes per renderer sample (primary rays in float64 and float32, hits, shading temporaries):
#: 188 .. 196 measured by tracemalloc at 64..128 px, 4..16 samples per pixel
RENDER_BYTES_PER_SAMPLE = 256


#: bytes per pixel of a Mitsuba reference (film, AOVs, the image copies): 232 measured (max RSS)
#: at 256 x 256; it does not grow with spp (Mitsuba loops over samples)
REFERENCE_BYTES_PER_PIXEL = 256


#: Unit suffixes of sizes (binary: 8G is 8 GiB)
_UNITS = {"": 1, "B": 1, "K": 1 << 10, "M": 1 << 20, "G": 1 << 30, "T": 1 << 40}


def parse_size(text, where: str = "--max-memory") -> int:
    """``"8G"``, ``"512M"``, ``"1.5T"``, ``"8GiB"`` or a byte count -> bytes (binary units)."""
    m = re.fullmatch(r"\s*([0-9]*\.?[0-9]+)\s*([KMGT]?)(?:i?B)?\s*", str(text), flags=re.I)
    value = float(m.group(1)) * _UNITS[m.group(2).upper()] if m else math.nan
    if not (math.isfinite(value) and value >= 1):
        raise InputError(f"{where}: expected a size such as 8G, 512M or a byte count, got {str(text)!r}")
    return int(value)


def format_size(n: float) -> str:
    """Bytes as ``"1.5 GiB"`` (binary units, as :func:`parse_size` reads them)."""
    n = float(n)
    for unit, size in (("TiB", 1 << 40), ("GiB", 1 << 30), ("MiB", 1 << 20), ("KiB", 1 << 10)):
        if n >= size:
            return f"{n / size:.1f} {unit}"
    return f"{n:.0f} B"


def _suggest(n: float) -> str:
    """A ``--max-memory`` value just above ``n`` bytes (``"12G"``)."""
    for unit, size in (("T", 1 << 40), ("G", 1 << 30), ("M", 1 << 20)):
        if n >= size:
            return f"{math.ceil(n / size * 1.1)}{unit}"
    return "1M"


# ---------------------------------------------------------------------------------------------- parts


@dataclass(frozen=True)
class Part:
    """One buffer of an estimate: ``label``, ``bytes`` and how it was counted (``detail``)."""

    label: str
    bytes: int
    detail: str = ""


@dataclass(frozen=True)
class Estimate:
    """Peak memory of a run as a sum of parts; ``samples``: the :class:`Sample` of each object it
    assumed (:func:`run_estimate`), None where it used none."""

    parts: tuple = ()
    samples: tuple | None = None

    @property
    def nnz(self) -> tuple | None:
        """Non-zeros per vertex of each object assumed, or None."""
        return None if self.samples is None else tuple(x.nnz for x in self.samples)

    @property
    def total(self) -> int:
        return int(sum(p.bytes for p in self.parts))

    def __add__(self, other: "Estimate") -> "Estimate":
        return Estimate(self.parts + other.parts, self.samples if self.samples is not None else other.samples)

    def describe(self, top: int = 3) -> str:
        """The largest ``top`` parts, one line: ``"transfer 5.1 GiB (...) + render 1.0 MiB + ..."``."""
        ps = sorted(self.parts, key=lambda p: -p.bytes)
        text = " + ".join(f"{p.label} {format_size(p.bytes)}" + (f" ({p.detail})" if p.detail else "")
                          for p in ps[:top])
        rest = sum(p.bytes for p in ps[top:])
        return text + (f" + {len(ps) - top} smaller parts {format_size(rest)}" if len(ps) > top else "")


def relight_peak_factor(sparse_share: float, storage: str = "float32", vertices: int | None = None) -> float:
    """Peak / held bytes of a transfer of ``vertices`` rows (None: one tile or fewer, the most) while its
    relight layout is built, for a share ``sparse_share`` of its non-zeros in sparse columns
    (:data:`LAYOUT_PEAK_FACTORS`)."""
    from prt.transfer.blocks import TILE_ROWS

    a, b, c = LAYOUT_PEAK_FACTORS[storage]
    f = 1.0 if not vertices else min(1.0, TILE_ROWS / float(vertices))
    return a + (b + c * float(sparse_share)) * f


def transfer_bytes(vertices: int, nnz_per_vertex: float, storage: str = "float32", *, columns: int | None = None,
                   store: bool = False) -> int:
    """Bytes held in memory by the transfer of ``vertices`` vertices with ``nnz_per_vertex`` non-zeros each
    in ``storage`` (:data:`STORAGE_BYTES`: values, column indices or masks, row pointers, scales).

    float16 needs ``columns`` (M): a transfer holds its columns as row masks (``ceil(M / 8)`` bytes a row)
    or as column indices (2 bytes a non-zero, 4 when M > 65536), whichever
    :func:`prt.transfer.compact.mask_is_smaller` picks for rows of this size; the refinement's
    :class:`prt.transfer.compact.CompactRowStore` (``store``) holds both. Every row of a Transfer (not of the
    store) also holds its place in the relight's row order (:func:`prt.transfer.blocks.order_dtype`). The stored size
    (:attr:`prt.transfer.Transfer.nbytes`) is the same for float32 and 8 bytes a row less (no row
    pointers) for float16 masks."""
    per_nz, per_row = STORAGE_BYTES[storage]
    if storage == "float16":
        from prt.transfer.compact import index_dtype, mask_is_smaller, mask_width

        if columns is None:
            raise ValueError("transfer_bytes: float16 storage needs columns (M) for its masks or indices")
        W, isz = mask_width(columns), np.dtype(index_dtype(columns)).itemsize
        if store:
            per_nz, per_row = per_nz + isz, per_row + W
        elif mask_is_smaller(1, int(math.ceil(nnz_per_vertex)), columns):
            per_row += W
        else:
            per_nz += isz
    from prt.transfer.blocks import order_dtype

    if not store:
        per_row += np.dtype(order_dtype(vertices)).itemsize  # a Transfer's relight row order
    return int(math.ceil(vertices * (nnz_per_vertex * per_nz + per_row)))


def texels(R: int) -> int:
    """``6 R^2``: the cube map's directions, the most non-zeros a vertex's transfer can have."""
    return 6 * int(R) * int(R)


def precompute_scratch_bytes(R: int, threads: int, chunk: int | None = None) -> int:
    """Working set of :func:`prt.transfer.precompute.compute_transfer` besides its result:
    ``threads`` workers, each with ``chunk`` vertices x 6 R^2 texels in flight."""
    from prt.transfer.precompute import VERTEX_CHUNK

    chunk = VERTEX_CHUNK if chunk is None else int(chunk)
    return int(threads) * chunk * texels(R) * PRECOMPUTE_BYTES


def render_bytes(width: int, height: int, spp_side: int) -> int:
    """Buffers of :func:`prt.render.raster.render`: ``width x height x spp_side^2`` samples."""
    return int(width) * int(height) * int(spp_side) ** 2 * RENDER_BYTES_PER_SAMPLE


def reference_bytes(width: int, height: int) -> int:
    """A Mitsuba reference render of ``width x height`` pixels (independent of spp)."""
    return int(width) * int(height) * REFERENCE_BYTES_PER_PIXEL


#: bytes per sub-texel sample of the numpy projection's slab (directions, radiance, lookup
#: temporaries; 164 .. 220 measured), at most :data:`PROJECTION_SLAB` samples at a time
PROJECTION_SLAB_BYTES = 256


#: sub-texel samples per slab of the numpy projection (``from_latlong``'s ``max_samples``)
PROJECTION_SLAB = 1 << 21


def projection_bytes(env_width: int, R: int, supersample: int, *, numba: bool | None = None) -> int:
    """Peak of :func:`prt.lighting.projection.from_latlong` for a lat-long ``env_width`` pixels wide:
    the sub-texel corner terms, solid angles and a temporary, ``(R sub + 1)^2`` float64 each, with
    ``sub = ceil(supersample (pi/2/R) / (2 pi/W))`` as there (24.0 bytes per entry measured), plus,
    without the numba kernel (``numba``: default whether the backend is enabled), one slab of samples."""
    from prt import backends

    R = int(R)
    sub = max(1, int(np.ceil(supersample * (np.pi / 2 / R) / (2 * np.pi / int(env_width)))))
    n = R * sub
    numba = backends.enabled("numba") if numba is None else numba
    cube = 48 * texels(R)  # the float64 accumulator and its float32 result
    return 24 * (n + 1) ** 2 + cube + (0 if numba else min(PROJECTION_SLAB, n * n) * PROJECTION_SLAB_BYTES)


def sky_bytes(width: int, supersample: int) -> int:
    """Peak of :func:`prt.lighting.envmap.procedural_sky`: four float64 images (``112 H W``, 105 .. 130
    B per pixel measured) and a sun row's sub-samples (``96 W s^2``: directions, weights, masks)."""
    width, s = int(width), int(supersample)
    return 112 * (width // 2) * width + 96 * width * s * s


def latlong_bytes(height: int, width: int) -> int:
    """A float32 RGB lat-long map held in memory."""
    return 12 * int(height) * int(width)


# ---------------------------------------------------------------------------------------------- sampling


def sample_indices(n: int, sample: int = SAMPLE_VERTICES) -> np.ndarray:
    """``min(n, sample)`` evenly spaced indices in ``[0, n)``, first and last included: ``(k,) int64``."""
    if n <= 0:
        return np.zeros(0, np.int64)
    return np.unique(np.round(np.linspace(0, n - 1, min(int(n), int(sample)))).astype(np.int64))


@dataclass(frozen=True)
class Sample:
    """What :func:`sample_object` measured: mean non-zeros per vertex and the share of them in the
    relight layout's sparse columns (columns filled below :data:`prt.transfer.blocks.DENSE_FILL` over the
    sample)."""

    nnz: float
    sparse: float = 1.0


def sample_object(scene, index: int, R: int, rel_threshold: float, *, sample: int = SAMPLE_VERTICES,
                  caster=None) -> Sample:
    """:class:`Sample` of object ``index``'s transfer, measured by the real precompute on
    :func:`sample_indices` of its vertices (one thread, chunks of 8 vertices, so the sample's own
    memory is ``8 x 6 R^2 x 64`` bytes). ``caster``: the scene's ray caster (built when None)."""
    from prt.transfer.context import PrecomputeContext, occluders
    from prt.transfer.blocks import DENSE_FILL
    from prt.transfer.precompute import compute_transfer, ray_offset

    obj = scene.objects[index]
    idx = sample_indices(obj.n_vertices, sample)
    if len(idx) == 0:
        return Sample(0.0, 0.0)
    if caster is None:
        caster = occluders(scene)
    ctx = PrecomputeContext(R=R, rel_threshold=rel_threshold, ray_offset=ray_offset(scene.scale()))
    T = compute_transfer(obj.positions[idx], obj.normals[idx], ctx, caster=caster, chunk=8, threads=1)
    counts = np.bincount(T.matrix.indices, minlength=T.matrix.shape[1])
    sparse = counts < DENSE_FILL * len(idx)
    return Sample(T.nnz / len(idx), float(counts[sparse].sum() / max(T.nnz, 1)))


# ---------------------------------------------------------------------------------------------- a run


#: probed rows per vertex of the ``midpoint`` criterion: a triangle mesh has about 3 edges per vertex, and
#: the probes of all edges ever in the mesh are kept (measured on the default scene at 1,681 vertices, R = 16:
#: 5,237 probes, 3.1 per vertex); 4 bounds it
PROBES_PER_VERTEX = 4.0


def run_estimate(scene, cfg, *, nnz=None, vertices: dict | None = None, threads: int | None = None,
                 store_index: int | None = None, probes: bool = False) -> Estimate:
    """Peak memory that precomputing, relighting and rendering ``scene`` with ``cfg``
    (:class:`prt.config.PRTConfig`) will allocate beyond what is held now (the scene is loaded).

    nnz : a :class:`Sample` (or non-zeros per vertex, then every column counted sparse) per object
        (:func:`sample_scene`), or None for the dense bound ``6 R^2`` non-zeros, all sparse (no
        work; an upper bound for a first, free check);
    vertices : ``{object index: vertex count}`` for objects that will be re-meshed (a refinement
        budget), default: each object's own count;
    store_index : the object refined adaptively, whose rows grow in the stored format in a
        :class:`prt.transfer.store.RowStore` or :class:`prt.transfer.compact.CompactRowStore` (doubling: up
        to twice its final size, once);
    probes : the ``midpoint`` criterion's side store of probed rows, one per edge of the mesh
        (:data:`PROBES_PER_VERTEX` per vertex).
    """
    from prt.geometry.raytrace import default_threads

    R = int(cfg.R)
    vertices = dict(vertices or {})
    threads = threads or default_threads()
    parts, sizes, verts = [], [], 0
    samples = tuple(Sample(float(texels(R))) if nnz is None else (x if isinstance(x, Sample) else Sample(float(x)))
                    for x in (nnz if nnz is not None else [None] * len(scene.objects)))
    storage = getattr(cfg, "storage", "float32")
    for i, o in enumerate(scene.objects):
        sizes.append(transfer_bytes(int(vertices.get(i, o.n_vertices)), samples[i].nnz, storage, columns=texels(R)))
    # every transfer gets its tile layout when relit; the largest peak while one is being built counts
    peak = [max(0.0, relight_peak_factor(samples[i].sparse, storage, int(vertices.get(i, o.n_vertices)))
                - TRANSFER_HELD_FACTOR) * b for i, (o, b) in enumerate(zip(scene.objects, sizes))]
    big = int(np.argmax(peak)) if sizes else -1
    for i, o in enumerate(scene.objects):
        f = TRANSFER_HELD_FACTOR + (peak[i] / sizes[i] if i == big and sizes[i] else 0.0)
        n = int(vertices.get(i, o.n_vertices))
        verts += n
        parts.append(Part(f"transfer of {o.name!r}", int(f * sizes[i]),
                          f"{n:,} vertices x {samples[i].nnz:,.0f} non-zeros x {STORAGE_BYTES[storage][0]} B"
                          f"{' + row masks or indices' if storage == 'float16' else ''} = "
                          f"{format_size(sizes[i])}{', dense bound' if nnz is None else ''}, x{f:.2g} while relit"))
    if store_index is not None:  # the rows in the stored format while the refinement runs (one buffer)
        i = store_index
        parts.append(Part("refinement row store", transfer_bytes(int(vertices.get(i, scene.objects[i].n_vertices)),
                                                                 samples[i].nnz, storage, columns=texels(R), store=True),
                          f"doubling buffers, {storage}"))
        if probes:
            parts.append(Part("midpoint probes", int(PROBES_PER_VERTEX * parts[-1].bytes),
                              f"{PROBES_PER_VERTEX:g} probed rows per vertex (one per edge), {storage}"))
    parts.append(Part("meshes", verts * MESH_BYTES_PER_VERTEX, f"{verts:,} vertices"))
    parts.append(Part("precompute scratch", precompute_scratch_bytes(R, threads), f"{threads} threads"))
    cam = scene.camera
    parts.append(Part("render", render_bytes(cam.width, cam.height, cfg.spp_side),
                      f"{cam.width} x {cam.height} x {int(cfg.spp_side) ** 2} samples"))
    W = scene.environment.latlong.shape[1]
    parts.append(Part("cube projection", projection_bytes(W, R, cfg.env_supersample),
                      f"{W}-wide map, R = {R}, supersample {cfg.env_supersample}"))
    return Estimate(tuple(parts), samples)


def sample_scene(scene, cfg) -> list:
    """:func:`sample_object` of every object of ``scene`` at ``cfg.R``, ``cfg.rel_threshold`` (one caster)."""
    from prt.transfer.context import can_occlude, scene_caster

    caster = scene_caster(scene) if can_occlude(scene) else None
    return [sample_object(scene, i, cfg.R, cfg.rel_threshold, caster=caster) for i in range(len(scene.objects))]


def is_dense(estimate: Estimate, R: int) -> bool:
    """Whether ``estimate`` assumed the dense bound (no sample was taken)."""
    return estimate.nnz is not None and all(x == texels(R) for x in estimate.nnz)


def check_run(scene, cfg, limit, *, what: str, change: str = "", vertices: dict | None = None,
              store_index: int | None = None, probes: bool = False, extra: Estimate = Estimate()) -> Estimate:
    """:func:`check` the peak of a run (:func:`run_estimate` plus ``extra``) against ``limit``, with
    as little work as possible: the dense bound (``6 R^2`` non-zeros per vertex) first, free; when
    it is above the limit, the run without any transfer (render, projection, scratch), free; only
    then :func:`sample_object` of every object (a precompute of 64 vertices each). Returns the
    estimate it decided on."""
    kw = dict(vertices=vertices, store_index=store_index, probes=probes)
    est = run_estimate(scene, cfg, **kw) + extra
    if est.total <= limit[0]:
        return est
    check(run_estimate(scene, cfg, nnz=[0.0] * len(scene.objects), **kw) + extra, limit, what=what, change=change)
    est = run_estimate(scene, cfg, nnz=sample_scene(scene, cfg), **kw) + extra
    check(est, limit, what=what, change=change)
    return est


# ---------------------------------------------------------------------------------------------- a scene file


def latlong_shape(path) -> tuple[int, int] | None:
    """``(height, width)`` of an .exr or .hdr lat-long from its header alone, or None when it cannot
    be read (the full reader then reports the problem)."""
    path = os.fspath(path)
    try:
        if path.lower().endswith(".hdr"):
            with open(path, "rb") as f:
                head = f.read(4096)
            m = re.search(rb"\n\n[-+]Y (\d+) [-+]X (\d+)\n", head)
            return (int(m.group(1)), int(m.group(2))) if m else None
        import OpenEXR

        with OpenEXR.File(path, header_only=True) as f:
            lo, hi = f.header()["dataWindow"]
        return int(hi[1] - lo[1] + 1), int(hi[0] - lo[0] + 1)
    except Exception:  # noqa: BLE001 - unreadable: the reader says why, with the field
        return None


def _shape_vertices(o) -> int:
    """Vertices of a procedural object of a validated :class:`prt.scene.schema.ObjectSpec` (0 for a file)."""
    if o.grid is not None:
        return o.grid.vertices ** 2
    if o.icosphere is not None:
        return 10 * 4 ** o.icosphere.subdivisions + 2
    if o.box is not None:
        return 6 * (o.box.segments + 1) ** 2
    if o.torus is not None:
        return o.torus.major_sections * o.torus.minor_sections
    return 0


def scene_build_estimate(spec, env_files=()) -> Estimate:
    """Memory that building a validated scene spec (:class:`prt.scene.schema.SceneSpec`) takes:
    every environment held twice (the scene's and the loader's cache), the largest procedural
    sky's transient peak, the procedural meshes. ``env_files``: ``[(field, path)]`` of the
    environment files (sizes from their headers; a header that cannot be read counts nothing)."""
    parts, skies = [], []
    srcs = [("environment", spec.environment)] + [(f"environment.alternates[{i}]", a)
                                                  for i, a in enumerate(spec.environment.alternates)]
    for field, src in srcs:
        if src.sky is not None:
            w = src.sky.width
            parts.append(Part(f"{field}.sky", 2 * latlong_bytes(w // 2, w), f"{w // 2} x {w}"))
            skies.append(sky_bytes(w, src.sky.supersample))
    for field, path in env_files:
        hw = latlong_shape(path)
        if hw is not None:
            parts.append(Part(f"{field}", 2 * latlong_bytes(*hw), f"{hw[0]} x {hw[1]}"))
    if skies:
        parts.append(Part("procedural sky", max(skies), "the largest, while it is made"))
    n = sum(_shape_vertices(o) for o in spec.object)
    if n:
        parts.append(Part("procedural meshes", n * MESH_BYTES_PER_VERTEX, f"{n:,} vertices"))
    return Estimate(tuple(parts))


# ---------------------------------------------------------------------------------------------- the limit


#: cgroup files holding a memory limit (v2, v1), relative to a cgroup folder
_CGROUP_FILES = ("memory.max", "memory.limit_in_bytes")


def _cgroup_limits(root: str = "/sys/fs/cgroup", proc_cgroup: str = "/proc/self/cgroup") -> list:
    """Memory limits (bytes) of this process's cgroup: the mount's own files and the process's own
    group (v2 ``0::/path``, v1 ``N:memory:/path``); "max" and values >= 2^60 mean none."""
    dirs = [root, os.path.join(root, "memory")]
    try:
        with open(proc_cgroup) as f:
            for line in f:
                _, ctrl, path = line.rstrip("\n").split(":", 2)
                if ctrl == "":
                    dirs.append(os.path.join(root, path.lstrip("/")))
                elif "memory" in ctrl.split(","):
                    dirs.append(os.path.join(root, "memory", path.lstrip("/")))
    except (OSError, ValueError):
        pass
    out = []
    for d in dirs:
        for name in _CGROUP_FILES:
            try:
                with open(os.path.join(d, name)) as f:
                    v = f.read().strip()
            except OSError:
                continue
            if v.isdigit() and int(v) < 1 << 60:
                out.append(int(v))
    return out


def _mem_available(meminfo: str = "/proc/meminfo") -> int | None:
    try:
        with open(meminfo) as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    return None


def available_memory() -> tuple[int, str]:
    """``(bytes, where from)``: the smaller of this process's cgroup limit and the kernel's
    ``MemAvailable`` (else the physical memory, where neither can be read)."""
    cands = []
    cg = _cgroup_limits()
    if cg:
        cands.append((min(cg), "the cgroup memory limit"))
    ma = _mem_available()
    if ma is not None:
        cands.append((ma, "MemAvailable"))
    if not cands:
        try:
            cands.append((os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"), "the physical memory"))
        except (ValueError, OSError, AttributeError):
            cands.append((1 << 62, "no limit found"))
    return min(cands)


def resolve_limit(max_memory=None) -> tuple[int, str]:
    """``(bytes, description)`` of the limit: ``max_memory`` (bytes or a size string, from
    ``--max-memory``) when given, else :func:`available_memory`."""
    if max_memory is not None and max_memory != "":
        b = max_memory if isinstance(max_memory, int) else parse_size(max_memory)
        return int(b), f"--max-memory {format_size(b)}"
    b, src = available_memory()
    return b, f"{format_size(b)} available ({src})"


def check(estimate: Estimate, limit: tuple[int, str], *, what: str, change: str = "") -> None:
    """Raise :class:`InputError` (one line: the estimate, the limit and the flags to change) when
    ``estimate.total`` exceeds ``limit = (bytes, description)`` (:func:`resolve_limit`)."""
    b, desc = limit
    if estimate.total <= b:
        return
    lower = f"lower {change} or " if change else ""
    raise InputError(f"{what}: needs about {format_size(estimate.total)} of memory, more than {desc}: "
                     f"{estimate.describe()}; {lower}raise --max-memory (e.g. --max-memory "
                     f"{_suggest(estimate.total)}) if the machine has it")
