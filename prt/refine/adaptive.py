"""Uniform and adaptive subdivision of a scene object, integrated with the PRT precompute.

Adaptive refinement (Nishimoto et al., Eq. 4; see :mod:`prt.refine.subdivide` for the red-green machinery
and :mod:`prt.refine.criteria` for eps):

1. base mesh (a grid object is rebuilt as ``base_vertices x base_vertices``; any other mesh is its
   own base), transfer of its vertices;
2. per pass: conforming mesh -> eps per triangle (edge terms cached by edge: a vertex's transfer
   never changes, so only edges with a new end are evaluated) -> select -> plan the red splits and
   the edges to split under 1-irregularity -> create the midpoints -> ray cast the new vertices only,
   in one batch -> append their rows to the transfer.

Modes:

* threshold (the seed): every triangle with ``eps > threshold`` is refined (its red parent 1-to-4,
  its neighbours closed 1-to-2 / 1-to-3); stops when no eps exceeds the threshold, or at the vertex
  budget (``vertices``, else ``max_vertices``), taking the highest eps first when the budget cuts a pass.
* budget (``threshold`` unset): refine in descending eps until exactly ``vertices`` vertices. Each
  pass adds at most ``growth`` x the current vertex count, so later passes see the eps of the
  vertices added before (a single greedy pass would spend the budget on the base mesh's ranking).
  With an area-weighted priority a pass also stops at the leaves ranked below the bound on the best
  leaf's children (:func:`in_band`, ``RefineConfig.band``): what one split at a time would take first.
  The pass that would overshoot takes the longest prefix of triangles (by eps) that fits, or, where not
  even the first fits, single edges (highest adjacent eps first) that can be split alone; where that
  leaves at most :data:`TAIL_FILL` of the budget, the same pass fills the remainder with single edges
  too. Each split edge is exactly one new vertex, so the count is exact.

The pieces, each tested alone (tests/test_refine_pieces.py): :class:`EdgeTermCache` (edge terms by
edge key, only new edges evaluated) and :func:`mesh_eps`; :class:`FaceDensityCache` (the screen priority's pixel densities by face key,
:func:`face_keys`, only new faces measured; both caches look up through :func:`held_values`; tested in
tests/test_family.py); :func:`candidates`, :func:`leaf_order`,
:func:`pass_cap` and :func:`fit_prefix` (the leaves a pass refines); :func:`fill_single_edges` (the
exact-budget fill); :func:`adaptive_stats` / :func:`uniform_stats` (the reported statistics).
:func:`refine_scene` drives them.

The RayCaster stays the one of the input scene: subdividing a planar receiver does not move its
surface, and on a curved mesh the midpoints lie on the old flat triangles, which is the very
geometry the caster holds. So no rebuild is needed during refinement (the renderer builds its own
from the refined scene).
"""
from __future__ import annotations

import dataclasses
import math
import time

import numpy as np

from prt.config import PRTConfig
from prt.errors import InputError
from prt.geometry.mesh import face_areas, normalize
from prt.refine import criteria as _crit
from prt.refine.config import PASS_BAND, SCREEN_PRIORITIES, RefineConfig, RefineResult, _check, resolved_priority
from prt.refine.edgesplit import EdgeMesh, edge_pass
from prt.refine.subdivide import (RedGreenMesh, edge_face_counts, edge_keys, face_edge_keys, faces_splittable, key_ends,
                                  midpoints, min_angle)
from prt.refine.uniform import _uniform_for, uniform_object
from prt.scene.model import Scene
from prt.transfer.context import PrecomputeContext, occluders
from prt.transfer.compact import CompactRowStore
from prt.transfer.blocks import spatial_order
from prt.transfer.matrix import Transfer
from prt.transfer.precompute import compute_transfer
from prt.transfer.store import RowStore


# ----------------------------------------------------------------------------- eps of the current mesh
def held_values(held_keys, held, keys, index: bool = False):
    """What a cache holds of ``keys (k,) int64``: ``(values (k,) float64, have (k,) bool)``, with ``values[have]``
    the entries of ``held (h,)`` at the same keys in ``held_keys (h,) int64`` (sorted; equal keys hold equal
    values) and the rest unset (to be computed); with ``index``, also ``(k,) int64`` where each held key is
    (valid where ``have``), for other arrays held beside ``held``."""
    i = np.searchsorted(held_keys, keys).clip(0, max(len(held_keys) - 1, 0))
    have = (held_keys[i] == keys) if len(held_keys) else np.zeros(len(keys), bool)
    values = np.empty(len(keys))
    values[have] = held[i[have]]
    return (values, have, i) if index else (values, have)


class EdgeTermCache:
    """Edge terms (e.g. ``||T_a - T_b||``) of a mesh's edges by sorted int64 edge key
    (:func:`prt.refine.subdivide.edge_keys`).

    A vertex's transfer never changes during a refinement, so an edge's term, once evaluated, holds;
    :meth:`terms` evaluates only the edges it does not hold and counts them (:attr:`evaluated`). It
    keeps the edges of its last call only: an edge that leaves the mesh is evaluated anew if it ever
    returns, with the same value.
    """

    def __init__(self):
        self.keys = np.zeros(0, np.int64)
        self.values = np.zeros(0)
        self.evaluated = 0
        """edges evaluated so far, all calls together"""

    def terms(self, keys, evaluate) -> np.ndarray:
        """Terms of the edges ``keys (E,) int64`` (sorted, unique): ``(E,) float64``, read-only.

        ``evaluate(a, b) -> (k,) float64`` gives the terms of the edges with ends ``a, b (k,) int64``
        (``a <= b``); it is called once, with the edges not held, or not at all."""
        keys = np.asarray(keys, np.int64)
        terms, have = held_values(self.keys, self.values, keys)
        miss = ~have
        self.evaluated += int(miss.sum())
        if miss.any():
            a, b = key_ends(keys[miss])
            terms[miss] = evaluate(a, b)
        terms.setflags(write=False)
        self.keys, self.values = keys, terms
        return terms


def mesh_eps(faces, normals, alpha: float, cache: EdgeTermCache, evaluate):
    """Eq. 4's eps of every face, its edge terms from ``cache`` (``evaluate`` as in
    :meth:`EdgeTermCache.terms`).

    faces : (m, 3) int64; normals : (n, 3) float64. Returns ``eps (m,) float64``, ``uk (E,) int64``
    the sorted unique edge keys and ``inv (3m,) int64`` the index in ``uk`` of each face edge
    (face-major, edges (v0, v1), (v1, v2), (v2, v0))."""
    keys = face_edge_keys(faces)
    uk, inv = np.unique(keys.ravel(), return_inverse=True)
    inv = inv.ravel()
    terms = cache.terms(uk, evaluate)
    eps = _crit.combine(terms[inv].reshape(-1, 3).sum(axis=1), faces, normals, alpha)
    return eps, uk, inv


def mesh_priority(eps, cache: EdgeTermCache, inv, positions, faces, name: str, *, normals=None, camera=None,
                  caster=None, densities: FaceDensityCache | None = None) -> np.ndarray:
    """The ranking of the faces (:func:`prt.refine.criteria.priority`) from :func:`mesh_eps`'s ``eps (m,)``
    and ``inv (3m,)``, the edge terms ``cache`` holds (its last call's) and the faces' areas (the screen
    priorities: their pixels in ``camera``'s image over each face, hidden parts by ``caster``, with the
    normalised sum of the vertex ``normals (n, 3)``: :func:`face_density`, the mean at :data:`DENSITY_POINTS`,
    through ``densities`` when given)."""
    if name == "eps":
        return np.asarray(eps, np.float64)
    terms = cache.values[np.asarray(inv, np.int64)].reshape(-1, 3)
    dens = None
    if name in SCREEN_PRIORITIES:
        areas, dens = (densities or FaceDensityCache()).weights(positions, faces, normals, camera, caster)
    else:
        areas = face_areas(positions, faces)
    return _crit.priority(eps, terms, areas, name, density=dens)


def subtriangle_centroids(level: int) -> np.ndarray:
    """``(4^level, 3) float64`` barycentric centroids of the ``4^level`` triangles of ``level`` regular 1-to-4
    subdivisions of a triangle (equal areas; ``level`` 0: the centroid)."""
    n = 1 << int(level)
    i, j = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    i, j = i.ravel(), j.ravel()
    up = i + j <= n - 1
    down = i + j <= n - 2
    pu = np.stack([i[up] + 1 / 3, j[up] + 1 / 3, n - 1 - i[up] - j[up] + 1 / 3], 1)
    pd = np.stack([i[down] + 2 / 3, j[down] + 2 / 3, n - 2 - i[down] - j[down] + 2 / 3], 1)
    return np.vstack([pu, pd]) / n


#: barycentric points at which :func:`face_density` samples a face, with equal weights: the centroids of the
#: four children of a 1-to-4 split, so a face an occluder hides in part counts the part the camera sees.
#: Sampled at its centroid alone, a face straddling the contact line under an object counted as wholly hidden
#: or wholly seen, and an edge split there, whose two faces' centroids were both hidden, was never ranked:
#: edge splits on potsdamer_overcast (quick, family +-45 deg / 19, 1,681 vertices, own / in-between mean over
#: uniform 41 x 41) went from 1.030 / 1.024 to 0.605 / 0.609 with these 4 points (16 points, two levels:
#: 0.601 / 0.606; the other suite scenes moved by at most 0.03 either way with 4 or 16 points).
DENSITY_POINTS = subtriangle_centroids(1)


def face_density(positions, faces, normals, camera, caster=None) -> np.ndarray:
    """Pixels per unit area of ``camera``'s image over each face, ``(m,) float64``: the mean of
    :func:`prt.refine.criteria.screen_density` at the face's :data:`DENSITY_POINTS` (points hidden by
    ``caster`` or outside the field of view count 0), with the normalised sum of its vertex ``normals (n, 3)``,
    for ``faces (m, 3)``; one camera ray per point in the field of view. The vertices are taken in increasing
    id order, so a face's density does not depend on where its loop starts or which way it winds (the bits
    :class:`FaceDensityCache` keeps). The numba backend computes the points and their densities in one kernel
    (:func:`prt.backends.edge_kernels.face_screen_density`), with the numpy code's bits."""
    f = np.sort(np.asarray(faces, np.int64), axis=1)
    p = np.ascontiguousarray(positions, np.float64)
    nv = np.ascontiguousarray(normals, np.float64)
    W = DENSITY_POINTS
    sc = _crit.screen_camera(camera)
    if len(f) and (f.min() < 0 or f.max() >= min(len(p), len(nv))):
        raise IndexError(f"face_density: a face's vertex id is outside the {min(len(p), len(nv))} vertices and normals")
    k = _crit._kernels()
    if k is not None and len(f):
        N = len(W) * len(f)
        dens, u, dist, inside = np.empty(N), np.empty((N, 3)), np.empty(N), np.empty(N, bool)
        k.face_screen_density(p, f, nv, W, sc.origin, sc.frame, sc.tx, sc.ty, sc.px, dens, u, dist, inside)
    else:
        n = normalize((nv[f[:, 0]] + nv[f[:, 1]]) + nv[f[:, 2]])
        c0, c1, c2 = p[f[:, 0]], p[f[:, 1]], p[f[:, 2]]
        pts = np.concatenate([(w[0] * c0 + w[1] * c1) + w[2] * c2 for w in W])  # (S m, 3), point-major
        dens, u, dist, inside = _crit.screen_terms(pts, np.tile(n, (len(W), 1)), sc)
    d = _crit.hide_from_camera(dens, u, dist, inside, sc, caster)
    return d.reshape(len(W), len(f)).mean(axis=0)


#: bits of each vertex id in a face key (:func:`face_keys`): meshes of at most 2^21 vertices have keys
FACE_KEY_BITS = 21


def face_keys(faces, n_vertices: int) -> np.ndarray | None:
    """``(m,) int64`` keys of ``faces (m, 3)``, the same for any order of a face's vertices (their sorted ids
    packed :data:`FACE_KEY_BITS` bits each); ``None`` when ``n_vertices`` needs more bits."""
    if n_vertices > (1 << FACE_KEY_BITS):
        return None
    f = np.sort(np.asarray(faces, np.int64), axis=1)
    return (f[:, 0] << (2 * FACE_KEY_BITS)) | (f[:, 1] << FACE_KEY_BITS) | f[:, 2]


class FaceDensityCache:
    """:func:`face_density` and :func:`~prt.geometry.mesh.face_areas` of a mesh's faces by face key
    (:func:`face_keys`).

    A vertex never moves during a refinement, so a face's density and area, once computed, hold:
    :meth:`weights` computes (and casts camera rays for) only the faces it does not hold, the faces a pass made.
    It keeps the faces of its last call only. The bits are :func:`face_density`'s and ``face_areas``' of the same
    faces with their vertices in id order (each face's values computed on its own, whatever its loop's start or
    winding). One cache serves one mesh: the same positions (appended
    to, never moved), normals, camera and caster on every call."""

    def __init__(self):
        self.keys = np.zeros(0, np.int64)
        self.values = np.zeros(0)
        self.areas = np.zeros(0)

    def weights(self, positions, faces, normals, camera, caster=None) -> tuple:
        """``(areas, densities)`` of ``faces (m, 3)``: ``(m,) float64`` each, read-only."""
        f = np.asarray(faces, np.int64)
        keys = face_keys(f, len(positions))
        if keys is None:  # too many vertices for a key: every face anew
            out = (face_areas(positions, np.sort(f, axis=1)), face_density(positions, f, normals, camera, caster))
            for x in out:
                x.setflags(write=False)
            return out
        order = np.argsort(keys)  # equal keys (a face twice) hold equal values: any order of them will do
        sk = keys[order]
        held, have, at = held_values(self.keys, self.values, sk, index=True)  # sorted queries: a faster search
        area = np.empty(len(sk))
        area[have] = self.areas[at[have]]
        if not have.all():
            new = np.sort(f[order[~have]], axis=1)  # a face's vertices in id order, as face_density takes them
            held[~have] = face_density(positions, new, normals, camera, caster)
            area[~have] = face_areas(positions, new)
        self.keys, self.values, self.areas = sk, held, area
        out = (np.empty_like(area), np.empty_like(held))
        out[0][order], out[1][order] = area, held
        for x in out:
            x.setflags(write=False)
        return out

    def density(self, positions, faces, normals, camera, caster=None) -> np.ndarray:
        """:func:`face_density` of ``faces (m, 3)``: ``(m,) float64``, read-only (:meth:`weights`)."""
        return self.weights(positions, faces, normals, camera, caster)[1]


# ----------------------------------------------------------------------------- what a pass refines
def candidates(eps, threshold: float | None) -> np.ndarray:
    """``(m,) bool``: the faces a pass may refine, those with ``eps > threshold`` (all without one)."""
    eps = np.asarray(eps, np.float64)
    return eps > threshold if threshold is not None else np.ones(len(eps), bool)


def leaf_order(eps, cand, parent) -> np.ndarray:
    """The red leaves of the candidate faces, each once, in descending eps of its best candidate face
    (ties: face order): ``(L,) int64``. ``eps (m,)``, ``cand (m,) bool``, ``parent (m,) int64`` the
    leaf of each face (:meth:`RedGreenMesh.conforming`)."""
    return leaf_priorities(eps, cand, parent)[0]


def leaf_priorities(eps, cand, parent):
    """:func:`leaf_order`'s leaves ``(L,) int64`` and the eps of each one's best candidate face ``(L,) float64``
    (what orders the leaves of several objects together)."""
    eps = np.asarray(eps, np.float64)
    cf = np.flatnonzero(cand)
    order = cf[np.argsort(-eps[cf], kind="stable")]
    lo = np.asarray(parent, np.int64)[order]
    _, first = np.unique(lo, return_index=True)
    first = np.sort(first)
    return lo[first], eps[order][first]


def in_band(prios, band: float | None) -> list:
    """How many of each object's leaves (``prios``: each its :func:`leaf_priorities` priorities, descending) a
    budget pass may refine: those whose priority is at least ``band`` x the best of all objects (all of them
    when ``band`` is None). ``(L_i,) float64`` each -> list of counts.

    One split at a time, the sequential greedy refinement splits the best face, whose children then rank at
    most ``band`` x its priority (:data:`prt.refine.config.PASS_BAND`); every face above that bound is split
    before any of the children, so one pass may take them all together and no more: a larger pass would
    split faces the sequential order ranks below the children of the faces it splits."""
    counts = [len(p) for p in prios]
    if band is None:
        return counts
    tops = [float(p[0]) for p in prios if len(p)]
    if not tops or not np.isfinite(max(tops)) or max(tops) <= 0:
        return counts
    floor = float(band) * max(tops)
    return [int(np.count_nonzero(np.asarray(p, np.float64) >= floor)) for p in prios]


#: a budget's remainder after a red-green pass, as a fraction of the budget, at or below which the pass fills it
#: with single edges of its own view (:func:`fill_single_edges_shared`: the safe edges of the mesh as the pass
#: left it that border a candidate face of the view whose leaf the pass did not refine, the highest priority
#: first) instead of leaving it to further passes, each of which would rank the whole mesh again for a few
#: vertices (such a pass may exceed ``growth`` by these few). A budget of 10,201 for K = 72 rotations (the
#: bench) ended in passes of 3 and 1 vertices; with the fill it takes two passes fewer
TAIL_FILL = 0.01


def pass_cap(n_vertices: int, remaining: int, cfg: RefineConfig) -> int:
    """New vertices a pass may add: the ``remaining`` budget, in budget mode (no threshold) at most
    ``growth`` x the current ``n_vertices`` (at least 1)."""
    if cfg.threshold is not None:
        return remaining
    return min(remaining, max(1, math.ceil(cfg.growth * n_vertices)))


def fit_prefix(rg: RedGreenMesh, leaves, cap: int):
    """The plan ``(refine, new)`` (:meth:`RedGreenMesh.plan`) of the longest prefix of ``leaves``
    (:func:`leaf_order`) that adds at most ``cap`` vertices, or None when not even its first leaf fits.

    The prefix is first the one whose leaves' own unsplit edges fit ``cap``; it then shrinks while
    the edges the closure forces overshoot (at most 32 plans; after them the last plan is taken)."""
    leaves = np.asarray(leaves, np.int64)
    plans = fit_prefix_shared([rg], [leaves], [np.zeros(len(leaves))], cap)
    return None if plans is None else plans[0]


def _merge_order(prios) -> tuple:
    """Entries of several objects' lists in one descending order of ``prios`` (a list of ``(L_i,)``
    arrays, each already in its own order; ties: object order, then own order): ``(obj (N,), pos (N,))``."""
    obj = np.concatenate([np.full(len(p), i, np.int64) for i, p in enumerate(prios)]) if prios else np.zeros(0, np.int64)
    pos = np.concatenate([np.arange(len(p)) for p in prios]) if prios else np.zeros(0, np.int64)
    if len(prios) == 1:  # one object: its own order (bit-identical to the single-object refinement)
        return obj, pos
    pri = np.concatenate([np.asarray(p, np.float64) for p in prios])
    o = np.lexsort((pos, obj, -pri))
    return obj[o], pos[o]


def fit_prefix_shared(rgs, leaves, prios, cap: int):
    """:func:`fit_prefix` over several objects sharing one budget: the longest prefix of all objects'
    ``leaves`` (each a :func:`leaf_order` list, ``prios`` their :func:`leaf_priorities`) in one descending
    priority order that adds at most ``cap`` vertices in total. Returns one plan per object (None where
    it refines nothing), or None when not even the first leaf fits."""
    leaves = [np.asarray(lv, np.int64) for lv in leaves]
    est = []
    for rg, lv in zip(rgs, leaves):  # each leaf's own unsplit edges, each edge counted once per object
        keys, mids = rg.leaf_edges()
        E = keys[lv]
        miss = mids[lv] < 0
        owner = np.repeat(np.arange(len(lv)), 3).reshape(-1, 3)[miss]
        _, fi = np.unique(E[miss], return_index=True)
        est.append(np.bincount(owner[fi], minlength=len(lv)))
    obj, pos = _merge_order(prios)
    cum = np.cumsum(np.concatenate(est)[_flat_index(obj, pos, [len(x) for x in est])])
    K = int(np.searchsorted(cum, cap, side="right"))
    plans = None
    for _ in range(32):
        if K <= 0:
            break
        counts = np.bincount(obj[:K], minlength=len(rgs))
        plans = [rg.plan(lv[:k]) if k else None for rg, lv, k in zip(rgs, leaves, counts)]
        total = sum(len(p[1]) for p in plans if p is not None)
        if total <= cap:
            break
        K = min(K - 1, int(K * cap / total))
    return plans if K > 0 else None


def _flat_index(obj, pos, lengths) -> np.ndarray:
    """Index into the concatenation of lists of ``lengths`` of entry ``pos`` of list ``obj``."""
    starts = np.concatenate([[0], np.cumsum(lengths)[:-1]]).astype(np.int64)
    return starts[obj] + pos


def fill_single_edges(rg: RedGreenMesh, eps, cand, uk, inv, cap: int):
    """The plan ``(refine, new)`` that splits up to ``cap`` single edges that can be split alone
    (:meth:`RedGreenMesh.safe_edges`), the highest adjacent candidate eps first: each adds exactly one
    vertex, so a budget is met exactly. None when no safe edge borders a candidate face.

    ``eps, cand (m,)`` of the conforming faces; ``uk, inv`` their edges as :func:`mesh_eps` gives them."""
    plans = fill_single_edges_shared([rg], [(eps, cand, uk, inv)], cap)
    return None if plans is None else plans[0]


def _safe_edge_priorities(rg: RedGreenMesh, eps, cand, uk, inv):
    """The edges that can be split alone and border a candidate face, in descending adjacent eps:
    ``(keys (S,) int64, their eps (S,) float64)``."""
    safe = rg.safe_edges()
    pri = np.full(len(uk), -np.inf)
    sel = np.repeat(cand, 3)
    np.maximum.at(pri, inv[sel], np.repeat(eps, 3)[sel])
    j = np.searchsorted(uk, safe).clip(0, len(uk) - 1)
    ok = uk[j] == safe
    sp_ = np.where(ok, pri[j], -np.inf)
    good = np.flatnonzero(np.isfinite(sp_))
    o = good[np.argsort(-sp_[good], kind="stable")]
    return safe[o], sp_[o]


def fill_single_edges_shared(rgs, views, cap: int):
    """:func:`fill_single_edges` over several objects sharing one budget (``views``: each object's
    ``(eps, cand, uk, inv)``): up to ``cap`` safe edges of all objects, the highest adjacent eps first.
    One plan per object (None where it splits nothing), or None when no object has a safe edge."""
    picks = [_safe_edge_priorities(rg, *v) for rg, v in zip(rgs, views)]
    obj, pos = _merge_order([p[1] for p in picks])
    if len(obj) == 0:
        return None
    obj, pos = obj[:cap], pos[:cap]
    plans = []
    for i, (rg, (keys, _)) in enumerate(zip(rgs, picks)):
        take = pos[obj == i]
        plans.append(rg.plan(np.zeros(0, np.int64), np.sort(keys[take])) if len(take) else None)
    return plans


# ----------------------------------------------------------------------------- statistics
def uniform_stats(positions, faces, *, rays: int, transfer_s: float, total_s: float) -> dict:
    """The statistics of a uniform mesh ``positions (n, 3)``, ``faces (m, 3)`` from the measured rays and
    seconds (bookkeeping: what of the total is not transfer)."""
    return dict(method="uniform", passes=0, vertices=len(positions), triangles=len(faces), rays=rays,
                transfer_s=transfer_s, bookkeeping_s=total_s - transfer_s, total_s=total_s,
                min_angle_deg=min_angle(positions, faces))


def adaptive_stats(positions, faces, eps, *, criterion: str, added: list, base_vertices: int, rays: int,
                   caster_rays: int, transfer_s: float, total_s: float, edges_evaluated: int, stop: str) -> dict:
    """The statistics of an adaptive refinement to ``positions (n, 3)``, ``faces (m, 3)`` with final
    ``eps (m,)``, from its measured quantities: ``added`` vertices per pass, rays, seconds (transfer,
    total; bookkeeping is the rest), edges evaluated and why it stopped."""
    book = total_s - transfer_s
    return dict(method="adaptive", criterion=criterion, passes=len(added), added_per_pass=list(added),
                base_vertices=base_vertices, vertices=len(positions), triangles=len(faces), rays=rays,
                caster_rays=caster_rays, transfer_s=transfer_s, bookkeeping_s=book, total_s=total_s,
                bookkeeping_frac=book / total_s if total_s > 0 else 0.0, edges_evaluated=edges_evaluated,
                min_angle_deg=min_angle(positions, faces), eps_max=float(np.max(eps, initial=0.0)), stop=stop)


# ----------------------------------------------------------------------------- the transfer as it grows
def _sqnorms(T: Transfer) -> np.ndarray:
    """Squared row norms: the precompute's own (computed as each row was written) or computed now."""
    return T.sqnorms if T.sqnorms is not None and len(T.sqnorms) == T.n else _crit.row_sqnorms(T.matrix)


def _timed_transfer(positions, normals, ctx: PrecomputeContext, *, caster, store=None):
    """:func:`compute_transfer` and the wall seconds of the call."""
    t = time.perf_counter()
    T = compute_transfer(positions, normals, ctx, caster=caster, store=store)
    return T, time.perf_counter() - t


def _row_store(T0: Transfer, rows_hint=None):
    """A growing store of rows in ``T0``'s stored format, holding ``T0``'s rows: :class:`CompactRowStore`
    (float16 codes) or :class:`RowStore` (float32). One buffer: the criteria read it as it is (their kernels
    decode float16 on use) and :func:`compute_transfer` appends to it straight from its chunks."""
    if T0.storage == "float16":
        return CompactRowStore(T0.stored, rows_hint=rows_hint)
    return RowStore(T0.stored, rows_hint=rows_hint)


class _GrowingRows:
    """Rows appended one block after another to one float64 buffer of ``(cap,) + tail`` that doubles when full
    (``cap`` the expected rows, e.g. a refinement's budget; 0: grown as needed): :meth:`view` gives the rows so far
    without the copy that joining the blocks would make each pass. A view stays valid after later appends (its
    rows are never written again; a grown buffer is a new array)."""

    def __init__(self, tail, cap: int = 0):
        self.buf = np.empty((max(int(cap), 1),) + tuple(tail))
        self.n = 0

    def append(self, rows) -> None:
        """Append ``rows (k,) + tail`` (any other shape is a ValueError, never broadcast)."""
        rows = np.asarray(rows, np.float64)
        if rows.shape[1:] != self.buf.shape[1:]:
            raise ValueError(f"_GrowingRows: rows of shape {rows.shape[1:]}, the buffer's are {self.buf.shape[1:]}")
        k = len(rows)
        if self.n + k > len(self.buf):
            grown = np.empty((max(self.n + k, 2 * len(self.buf)),) + self.buf.shape[1:])
            grown[:self.n] = self.buf[:self.n]
            self.buf = grown
        self.buf[self.n:self.n + k] = rows
        self.n += k

    def view(self) -> np.ndarray:
        """The rows so far, ``(n,) + tail``, read-only."""
        v = self.buf[:self.n]
        v.setflags(write=False)
        return v


class _RefinedRows:
    """The refined mesh's transfer as it grows (rows in their stored format in one :func:`_row_store`, the
    vertex order) and what the criterion's edge terms read: the rows, squared row norms (paper) or the relit
    radiance ``T @ L`` (``L (M,)`` luminance of one lighting, ``(M, K)`` of a family: :meth:`radiance`,
    relit when an edge term first needs the rows appended since, so rows no pass reads are never relit)."""

    def __init__(self, T0: Transfer, criterion: str, L, rows_hint):
        self.criterion, self.L = criterion, _crit.relit_operand(L) if L is not None else None
        self.store = _row_store(T0, rows_hint)
        self.mat = self.store.view()  # the stored rows: the criteria see exactly the stored values
        self.sq = _sqnorms(T0) if criterion == "paper" else None
        self._hint = int(rows_hint or 0)
        tail = () if self.L is None or self.L.values.ndim == 1 else (self.L.values.shape[1],)
        self._rad = _GrowingRows(tail, self._hint) if L is not None else None  # T @ L, the rows in order
        self.w = None  # the members' weights (reweigh), None: as given
        self._wrad = None  # radiance times w, the rows weighed so far

    def reweigh(self, w) -> None:
        """Weigh the family's members by ``w (K,)`` in the edge terms from now on (:func:`member_weights`):
        :meth:`weighted_radiance` is :meth:`radiance` times ``w``, column by column (the rows are relit once,
        with the family as given)."""
        self.w = np.asarray(w, np.float64)
        self._wrad = None

    def weighted_radiance(self):
        """:meth:`radiance` with each member's column times its weight (:meth:`reweigh`; as it is without)."""
        rad = self.radiance()
        if self.w is None:
            return rad
        if self._wrad is None:
            self._wrad = _GrowingRows(rad.shape[1:], self._hint)
        if self._wrad.n < len(rad):  # only the rows not weighed yet
            self._wrad.append(rad[self._wrad.n:] * self.w[None, :])
        return self._wrad.view()

    def appended(self, Tn: Transfer, rad=None) -> None:
        """Take in the rows ``Tn``, already appended to :attr:`store` (the last ``Tn.n`` rows; ``rad``: their
        ``T @ L`` when known, ``(Tn.n,)`` or ``(Tn.n, K)``)."""
        if rad is not None and len(rad) != Tn.n:
            raise ValueError(f"appended: {len(rad)} radiance rows for {Tn.n} transfer rows")
        self.mat = self.store.view()
        if self.sq is not None:
            self.sq = np.concatenate([self.sq, _sqnorms(Tn)])
        if self._rad is not None and rad is not None:
            self._relight(self.store.n - Tn.n)  # the rows before these first (in row order)
            self._rad.append(rad)

    def _relight(self, upto: int) -> None:
        if self._rad.n < upto:
            self._rad.append(_crit.relit(self.store.rows(self._rad.n, upto), self.L))

    def radiance(self):
        """``T @ L`` of every row so far: ``(n,)`` or ``(n, K) float64``, read-only (None for ``paper``)."""
        if self._rad is None:
            return None
        self._relight(self.store.n)
        return self._rad.view()

    def final(self):
        """The stored rows of the whole refined mesh, views of the store's buffers: float16
        (:class:`CompactRows`) or float32 (a CSR matrix)."""
        return self.store.final()

    def edge_terms(self, a, b) -> np.ndarray:
        """The criterion's term of the edges ``(a, b)`` on the rows so far: ``(k,) float64``
        (not midpoint: :class:`_Probes` gives its terms)."""
        if self.criterion == "paper":
            return _crit.paper_edge_terms(self.mat, a, b, sqnorms=self.sq)
        if self.criterion == "lighting":
            return _crit.lighting_edge_terms(self.mat, a, b, radiance=self.radiance())
        return _crit.family_edge_terms(self.mat, a, b, radiance=self.weighted_radiance())


class _Probes:
    """Transfer rows probed at edge midpoints, keyed by edge (the ``midpoint`` criterion).

    A probe is exactly the vertex a split of its edge adds (:func:`prt.refine.subdivide.midpoints`), so
    when the edge is split its row is taken from here (:meth:`take`), never traced again. ``rays`` counts
    every probe's rays; :meth:`unused_rays` those of probes whose edge was not split."""

    def __init__(self, ctx: PrecomputeContext, caster, L):
        self.ctx, self.caster, self.L = ctx, caster, _crit.relit_operand(L)
        self.keys = np.zeros(0, np.int64)  # sorted
        self.row = np.zeros(0, np.int64)  # row in the store of each key
        self.store = None
        self.rad = np.zeros((0, L.shape[1]))
        self.used = np.zeros(0, bool)
        self.rays = 0
        self.seconds = 0.0

    def _find(self, keys):
        i = np.searchsorted(self.keys, keys).clip(0, max(len(self.keys) - 1, 0))
        have = (self.keys[i] == keys) if len(self.keys) else np.zeros(len(keys), bool)
        return i, have

    def terms(self, rows: _RefinedRows, positions, normals, a, b) -> np.ndarray:
        """Midpoint terms of the edges ``(a, b) (E,) int64`` (probing the midpoints not probed yet, in one
        batch): ``(E,) float64``."""
        keys = edge_keys(a, b)
        i, have = self._find(keys)
        new = ~have
        if new.any():
            p, n = midpoints(positions, normals, a[new], b[new])
            t = time.perf_counter()
            first = self.store is None
            Tp = compute_transfer(p, n, self.ctx, caster=self.caster, store=None if first else self.store)
            if first:
                self.store = _row_store(Tp)
            self.seconds += time.perf_counter() - t
            self.rays += Tp.rays
            base = len(self.rad)
            self.rad = np.concatenate([self.rad, _crit.relit(Tp, self.L)])
            k_new = keys[new]
            allk = np.concatenate([self.keys, k_new])
            allr = np.concatenate([self.row, base + np.arange(len(k_new))])
            o = np.argsort(allk, kind="stable")
            self.keys, self.row = allk[o], allr[o]
            self.used = np.concatenate([self.used, np.zeros(len(k_new), bool)])
            i, have = self._find(keys)
        r = self.row[i]
        rad = rows.weighted_radiance()
        mid = self.rad[r] if rows.w is None else self.rad[r] * rows.w[None, :]
        return _crit.midpoint_edge_terms(rad[a], rad[b], mid)

    def take(self, keys):
        """The probed rows of the edges ``keys (E,) int64`` being split (every one probed), in order:
        ``(Transfer of the E rows, their radiance (E, K))``; marks them used."""
        i, have = self._find(keys)
        if not have.all():
            raise RuntimeError("midpoint: an edge to split was never probed")
        r = self.row[i]
        self.used[r] = True
        store = self.store
        stored = store.view().subset(r) if isinstance(store, CompactRowStore) else store.csr()[r]  # as stored
        return Transfer(stored, self.ctx.R, self.ctx.rel_threshold, 0, 0.0), self.rad[r]

    def unused_rays(self) -> int:
        """Rays of the probes whose edge was never split (their share of :attr:`rays`, rows alike)."""
        n = len(self.used)
        return int(round(self.rays * (n - int(self.used.sum())) / n)) if n else 0


# ----------------------------------------------------------------------------- the driver
class _ObjectState:
    """One refined object during an adaptive refinement: its red-green mesh, its transfer as it grows,
    its edge-term cache (and probes, midpoint criterion), its faces' pixel densities (screen priorities) and its
    rays and seconds."""

    def __init__(self, obj, cfg: RefineConfig, ctx: PrecomputeContext, *, caster, L, rows_hint, camera=None):
        self.obj, self.ctx, self.caster, self.camera = obj, ctx, caster, camera
        base = uniform_object(obj, cfg.base_vertices) if obj.grid is not None else obj
        self.nb = base.n_vertices
        if cfg.split == "edge":
            _, uses = edge_face_counts(base.faces)
            if len(uses) and uses.max() > 2:
                raise InputError(f"object {obj.name!r}: split edge needs every edge in at most two faces (this mesh "
                                 f"has one in {int(uses.max())}); use split red_green")
            self.rg = EdgeMesh(base.positions, base.normals, base.faces)
        else:
            self.rg = RedGreenMesh(base.positions, base.normals, base.faces)
        T0, self.transfer_s = _timed_transfer(self.rg.positions, self.rg.normals, ctx, caster=caster)
        self.rays = T0.rays
        self.rows = _RefinedRows(T0, cfg.criterion, L, rows_hint)
        self.probes = _Probes(ctx, caster, L) if cfg.criterion == "midpoint" else None
        self.cache = EdgeTermCache()
        self.densities = FaceDensityCache()
        """the faces' pixel densities (screen priorities), kept across passes"""
        self.view_rays = 0
        """rays cast from the camera to tell the faces it sees (the screen priority), all passes together"""

    def reweigh(self, w) -> None:
        """Weigh the family's members by ``w (K,)`` in the edge terms from now on (:meth:`_RefinedRows.reweigh`;
        the midpoint probes' radiance too); edge terms already held are dropped."""
        self.rows.reweigh(w)
        self.cache = EdgeTermCache()

    def evaluate(self, a, b) -> np.ndarray:
        """The criterion's terms of the edges ``(a, b)`` (:meth:`EdgeTermCache.terms`'s ``evaluate``)."""
        if self.probes is None:
            return self.rows.edge_terms(a, b)
        return self.probes.terms(self.rows, self.rg.positions, self.rg.normals, a, b)

    def view(self, alpha: float, prio: str) -> tuple:
        """The conforming mesh and what a pass reads of it: ``(faces, parent, eps, uk, inv, priority)``."""
        faces, parent = self.rg.conforming()
        eps, uk, inv = mesh_eps(faces, self.rg.normals, alpha, self.cache, self.evaluate)
        before = self.caster.rays_cast if self.caster is not None else 0
        pri = mesh_priority(eps, self.cache, inv, self.rg.positions, faces, prio, normals=self.rg.normals,
                            camera=self.camera, caster=self.caster, densities=self.densities)
        self.view_rays += (self.caster.rays_cast - before) if self.caster is not None else 0
        return faces, parent, eps, uk, inv, pri

    def final_eps(self, alpha: float) -> np.ndarray:
        """Eq. 4's eps of the conforming mesh as it is: ``(m,) float64`` (no priority, no camera rays)."""
        faces, _ = self.rg.conforming()
        return mesh_eps(faces, self.rg.normals, alpha, self.cache, self.evaluate)[0]

    def split(self, plan) -> tuple:
        """Apply ``plan`` (:meth:`RedGreenMesh.plan`) to the mesh alone: ``(ids (k,), keys (k,)) int64``, the new
        vertices and the edges they split, in id order; their rows are not appended yet (:meth:`take_split`)."""
        keys = np.asarray(plan[1], np.int64)
        return self.rg.apply(*plan), keys

    def take_split(self, ids, keys) -> int:
        """Append the rows of the vertices ``ids (k,)`` a pass added at the midpoints of the edges ``keys (k,)``
        (in id order): traced, or (midpoint criterion) the probes of those edges; returns ``k``."""
        if self.probes is None:
            return self.trace(ids)
        Tn, rad = self.probes.take(np.asarray(keys, np.int64))
        self.rows.store.append(Tn.stored)
        self.rows.appended(Tn, rad=rad)
        return len(ids)

    def trace(self, ids) -> int:
        """Trace the new vertices ``ids (k,) int64`` of the mesh and append their rows; returns ``k``."""
        Tn, dt = _timed_transfer(self.rg.positions[ids], self.rg.normals[ids], self.ctx, caster=self.caster,
                                 store=self.rows.store)
        self.rows.appended(Tn)
        self.rays += Tn.rays
        self.transfer_s += dt
        return len(ids)

    def finish(self):
        """``(object, Transfer)`` of the refined mesh; probe rays and seconds counted in."""
        if self.probes is not None:
            self.rays += self.probes.rays
            self.transfer_s += self.probes.seconds
        faces, _ = self.rg.conforming()
        obj = dataclasses.replace(self.obj, positions=self.rg.positions, faces=faces, normals=self.rg.normals,
                                  grid=None)
        T = Transfer(self.rows.final(), self.ctx.R, self.ctx.rel_threshold, self.rays, self.transfer_s,
                     self.rows.sq, row_order=spatial_order(self.rg.positions))
        return obj, T


def refine_scene(scene: Scene, cfg: RefineConfig, prt_cfg: PRTConfig = PRTConfig(), *, index=None, caster=None,
                 lighting=None, lightings=None, progress=False) -> RefineResult:
    """Subdivide the scene's refined objects (``refine = true``; the receiver when none is flagged), or
    object ``index`` alone, and compute their transfer.

    Adaptive: every refined object in one priority order under one budget (``cfg.vertices`` counts the
    vertices of all of them). Uniform: the receiver (object ``index``) alone, to ``cfg.vertices``.

    caster : RayCaster over the input scene (built when None and something can occlude);
    lighting : ``prt.lighting.Lighting`` or ``(M, 3)`` coefficients, needed by ``criterion="lighting"``
        (computed from the scene's environment when None);
    lightings : the lighting family of ``criterion="family"`` / ``"midpoint"``: a list of ``Lighting`` or
        ``(M, 3)`` coefficients, or ``(M, K)`` luminance (computed from ``cfg.family`` over the scene's
        environment and its alternates when None); with ``family.own_weight`` above 0 those of
        ``cfg.family.members`` in its order (:meth:`~prt.refine.config.Family.prior` weighs them by place).
    """
    _check(cfg)
    ctx = PrecomputeContext.for_scene(scene, prt_cfg)
    if cfg.method == "adaptive" and cfg.criterion == "lighting" and lighting is None:
        lighting = ctx.lighting(scene.environment, k="all")
    if cfg.method == "adaptive" and cfg.criterion in ("family", "midpoint"):
        if lightings is None:
            lightings = family_lightings(scene, cfg, ctx)
        elif cfg.family.own_weight > 0:  # the prior weighs the columns by their place among the members
            K = _crit.family_lighting(lightings).shape[1]
            want = cfg.family.n_members(len(scene.extra_environments))
            if K != want:
                raise InputError(f"lightings: got {K}, the family {cfg.family.label()} has {want} members "
                                 f"(Family.members; its own_weight weighs them by their place): pass those, or "
                                 f"set family.own_weight = 0 for a lighting set of your own")
    t_start = time.perf_counter()
    if index is not None and not 0 <= int(index) < len(scene.objects):
        raise InputError(f"index: no object {index} in a scene of {len(scene.objects)}")
    bvh_s = 0.0  # building the ray caster is precompute work (uniform meshes need it too): counted as transfer
    if caster is None:
        t_bvh = time.perf_counter()
        caster = occluders(scene)
        bvh_s = time.perf_counter() - t_bvh
    if cfg.method == "uniform":
        i = scene.receiver_index() if index is None else int(index)
        new = _uniform_for(scene.objects[i], cfg)
        T, dt = _timed_transfer(new.positions, new.normals, ctx, caster=caster)
        stats = uniform_stats(new.positions, new.faces, rays=T.rays, transfer_s=dt + bvh_s,
                              total_s=time.perf_counter() - t_start)
        return RefineResult(scene.replace_object(i, new), i, T, stats, indices=(i,), transfers=(T,))
    if cfg.criterion == "paper":
        L = None
    elif cfg.criterion == "lighting":
        L = _crit.luminance_lighting(lighting)
    else:
        L = _crit.family_lighting(lightings)
    indices = tuple(scene.refined_indices()) if index is None else (int(index),)
    return _refine_adaptive(scene, indices, cfg, ctx, caster=caster, L=L, progress=progress,
                            t_start=t_start, bvh_s=bvh_s)


def family_lightings(scene: Scene, cfg: RefineConfig, ctx: PrecomputeContext) -> list:
    """All-terms :class:`~prt.lighting.Lighting` of every member of ``cfg.family`` over the scene's
    environment (and its alternates when the family asks for them)."""
    envs = cfg.family.members(scene.environment, scene.extra_environments)
    return ctx.lightings(envs, k="all")  # the rotations of one map in one projection pass


#: :func:`member_weights` takes a member's error scale as at least this fraction of the members' mean, so a
#: member with (nearly) nothing to refine on the base mesh, e.g. a sun below the horizon, gets a bounded
#: factor (at most ``MEMBER_SCALE_FLOOR ** -0.5`` = 100) instead of one that its rounding noise would set
MEMBER_SCALE_FLOOR = 1e-4


def member_weights(states, prio: str) -> np.ndarray:
    """``(K,) float64`` factors of a family's K members' radiance in the edge terms for ``weights = "relative"``
    (:attr:`prt.refine.config.Family.weights`): ``sqrt(mean_j U_j / max(U_k, MEMBER_SCALE_FLOOR mean_j U_j))``
    (the mean over all K members), with ``U_k`` member k's error scale on the base meshes of ``states`` (every
    refined object): the sum over their faces of the face's weight x the mean over its three edges of the
    squared radiance difference under member k. The weight is the face's pixels in the camera's image for a
    screen priority (:func:`face_density`, as :func:`mesh_priority` counts them; the camera rays are counted in
    ``view_rays``), else its area. All factors are 1 when every ``U_k`` is 0."""
    U = 0.0
    for st in states:
        rad = np.asarray(st.rows.radiance(), np.float64)  # (n, K)
        f, _ = st.rg.conforming()
        f = np.asarray(f, np.int64)
        d2 = ((rad[f[:, 0]] - rad[f[:, 1]]) ** 2 + (rad[f[:, 1]] - rad[f[:, 2]]) ** 2
              + (rad[f[:, 2]] - rad[f[:, 0]]) ** 2) / 3.0  # (F, K)
        if prio in SCREEN_PRIORITIES:
            before = st.caster.rays_cast if st.caster is not None else 0
            a, dens = st.densities.weights(st.rg.positions, f, st.rg.normals, st.camera, st.caster)
            w = a * dens
            st.view_rays += (st.caster.rays_cast - before) if st.caster is not None else 0
        else:
            w = face_areas(st.rg.positions, f)
        U = U + w @ d2
    U = np.asarray(U, np.float64)
    mean = float(U.mean()) if U.size else 0.0
    if not mean > 0:
        return np.ones(U.shape)
    return np.sqrt(mean / np.maximum(U, MEMBER_SCALE_FLOOR * mean))


def _refine_adaptive(scene, indices, cfg, ctx, *, caster, L, progress, t_start, bvh_s) -> RefineResult:
    rays0 = caster.rays_cast if caster is not None else 0
    if cfg.vertices is None and cfg.threshold is None:
        raise InputError("adaptive: give a vertex budget (--vertices N) or a threshold (--threshold T)")
    objs = [scene.objects[i] for i in indices]
    nb = sum((uniform_object(o, cfg.base_vertices) if o.grid is not None else o).n_vertices for o in objs)
    if cfg.vertices is not None and int(cfg.vertices) < nb:
        what = "base mesh's" if len(objs) == 1 else f"{len(objs)} refined objects' base meshes'"
        raise InputError(f"vertices: {cfg.vertices} is below the {what} {nb} vertices; raise --vertices "
                         f"or lower --base-vertices (grid objects)")
    cap_total = int(cfg.vertices) if cfg.vertices is not None else int(cfg.max_vertices)
    prio = resolved_priority(cfg)
    hint = int(cfg.vertices) if cfg.vertices is not None and len(objs) == 1 else None
    states = [_ObjectState(o, cfg, ctx, caster=caster, L=L, rows_hint=hint, camera=scene.camera) for o in objs]
    states[0].transfer_s += bvh_s
    if L is not None and np.ndim(L) == 2:  # a family: its prior (Family.prior), times the relative weights
        w = np.sqrt(cfg.family.prior(np.shape(L)[1]))
        if cfg.family.weights == "relative":
            w = w * member_weights(states, prio)
        if np.any(w != 1.0):  # weights of 1 leave the radiance as it is
            for st in states:
                st.reweigh(w)
    rgs = [st.rg for st in states]
    added, stop = [], "max_passes"
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=cap_total if cfg.vertices is not None else None, initial=nb, unit="vertex",
                   desc=progress if isinstance(progress, str) else "refine", leave=False)
    views = None  # the views of the meshes as they are now (None once a pass has changed them)
    while len(added) < cfg.max_passes:
        n_now = sum(rg.n_vertices for rg in rgs)
        remaining = cap_total - n_now
        if remaining <= 0:  # decided without a look at the final meshes (their eps are reporting)
            stop = "budget" if cfg.vertices is not None else "max_vertices"
            break
        cap = pass_cap(n_now, remaining, cfg)
        if cfg.split == "edge":  # the ranked edges split (prt.refine.edgesplit), no views kept
            split = edge_pass(states, prio, cap, band=cfg.band, min_angle_deg=cfg.edge_min_angle_deg,
                              min_edge=cfg.min_edge)
            if not split:
                stop = "min_edge" if cfg.min_edge > 0 and cfg.edge_min_angle_deg == 0 else "stalled"
                break
            added.append(sum(st.take_split(ids, keys) for st, ids, keys in split))
            if bar is not None:
                bar.update(added[-1])
            continue
        views = [st.view(cfg.alpha, prio) for st in states]
        cands = [candidates(v[5], cfg.threshold) for v in views]
        if cfg.min_edge > 0 and any(c.any() for c in cands):  # the floor: a face is a candidate only where its
            cands = [c & faces_splittable(st.rg.positions, st.rg.leaves, cfg.min_edge)[v[1]]  # leaf may split
                     for c, st, v in zip(cands, states, views)]
            if not any(c.any() for c in cands):
                stop = "min_edge"
                break
        if not any(c.any() for c in cands):
            stop = "threshold"
            break
        lp = [leaf_priorities(v[5], c, v[1]) for v, c in zip(views, cands)]
        if cfg.threshold is None and cfg.band:
            keep = in_band([x[1] for x in lp], PASS_BAND[prio])
            lp = [(lv[:k], pr[:k]) for (lv, pr), k in zip(lp, keep)]
        plans = fit_prefix_shared(rgs, [x[0] for x in lp], [x[1] for x in lp], cap)
        if plans is None:
            plans = fill_single_edges_shared(rgs, [(v[5], c, v[3], v[4]) for v, c in zip(views, cands)], cap)
        if plans is None:
            stop = "stalled"
            break
        new = [st.split(pl) if pl is not None else None for st, pl in zip(states, plans)]
        left = cap_total - sum(rg.n_vertices for rg in rgs)
        if cfg.vertices is not None and 0 < left <= TAIL_FILL * cap_total:
            # a budget's last few vertices (TAIL_FILL) in this pass, rather than in passes of a few vertices that
            # each rank the whole mesh: single edges that can be split alone now, ranked by the faces of the view
            # whose leaf this pass did not refine (a refined leaf's faces are gone, and the halves of its hanging
            # edges, safe only now, would rank by an error just dealt with)
            still = [c if pl is None else c & ~np.asarray(pl[0], bool)[v[1]] for v, c, pl in zip(views, cands, plans)]
            fill = fill_single_edges_shared(rgs, [(v[5], c, v[3], v[4]) for v, c in zip(views, still)], left)
            for i, (st, f) in enumerate(zip(states, fill or [])):
                if f is not None:
                    more = st.split(f)
                    new[i] = more if new[i] is None else tuple(np.concatenate(x) for x in zip(new[i], more))
        n_added = sum(st.take_split(*nw) for st, nw in zip(states, new) if nw is not None)  # rows traced together
        views = None
        added.append(n_added)
        if bar is not None:
            bar.update(n_added)
    if bar is not None:
        bar.close()
    flips = 0
    if cfg.split == "edge" and cfg.flip:  # a data-dependent triangulation of the refined vertices (no ray)
        from prt.refine.edgesplit import FLIP_MIN_ANGLE_DEG, flip_pass

        floor = max(FLIP_MIN_ANGLE_DEG, float(cfg.edge_min_angle_deg))
        flips = sum(flip_pass(st.rg, st.rows.edge_terms, floor) for st in states)  # the difference terms (no probe)
    probes = [st.probes for st in states if st.probes is not None]
    # the final meshes' eps (eps_max): a pass that stopped (threshold, stalled) saw them; after a budget,
    # max_vertices or max_passes stop they are evaluated after the clock (their edge terms relight the last
    # pass's rows, which no pass read; no face is ranked), the midpoint criterion's now (they probe new
    # midpoints: rays, counted)
    eps_final = [v[2] for v in views] if views else [st.final_eps(cfg.alpha) for st in states] if probes else None
    extra = {}
    if probes:
        extra = dict(probe_rays=sum(p.rays for p in probes), probes=sum(len(p.used) for p in probes),
                     probes_split=sum(int(p.used.sum()) for p in probes),
                     probe_rays_unused=sum(p.unused_rays() for p in probes))
    done = [st.finish() for st in states]
    new_scene = scene
    for i, (o, _) in zip(indices, done):
        new_scene = new_scene.replace_object(i, o)
    transfers = tuple(T for _, T in done)
    rays = sum(T.rays for T in transfers)
    transfer_s = sum(T.seconds for T in transfers)
    total = time.perf_counter() - t_start  # the statistics below are reporting, not refinement work
    eps_all = np.concatenate(eps_final if eps_final is not None else [st.final_eps(cfg.alpha) for st in states])
    pos = np.concatenate([o.positions for o, _ in done])
    offs = np.cumsum([0] + [o.n_vertices for o, _ in done])[:-1]
    faces = np.concatenate([o.faces + k for (o, _), k in zip(done, offs)])
    stats = adaptive_stats(pos, faces, eps_all, criterion=cfg.criterion, added=added, base_vertices=nb,
                           rays=rays, caster_rays=(caster.rays_cast - rays0) if caster is not None else 0,
                           transfer_s=transfer_s, total_s=total,
                           edges_evaluated=sum(st.cache.evaluated for st in states), stop=stop)
    stats.update(priority=prio, split=cfg.split, view_rays=sum(st.view_rays for st in states), **extra)
    if cfg.split == "edge" and cfg.flip:
        stats.update(flips=int(flips))
    if len(indices) > 1:
        stats.update(objects=[scene.objects[i].name for i in indices],
                     object_vertices=[o.n_vertices for o, _ in done])
    return RefineResult(new_scene, indices[0], transfers[0], stats, indices=tuple(indices), transfers=transfers)
