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
  The pass that would overshoot takes the longest prefix of triangles (by eps) that fits, then
  fills the remainder with single edges (highest adjacent eps first) that can be split alone; each
  split edge is exactly one new vertex, so the count is exact.

The pieces, each tested alone (tests/test_refine_pieces.py): :class:`EdgeTermCache` (edge terms by
edge key, only new edges evaluated) and :func:`mesh_eps`; :func:`candidates`, :func:`leaf_order`,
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
from prt.refine import criteria as _crit
from prt.refine.config import RefineConfig, RefineResult, _check, resolved_priority
from prt.refine.subdivide import RedGreenMesh, edge_keys, face_edge_keys, key_ends, midpoints, min_angle
from prt.refine.uniform import _uniform_for, uniform_object
from prt.scene.model import Scene
from prt.transfer.context import PrecomputeContext, occluders
from prt.transfer.matrix import Transfer
from prt.transfer.precompute import compute_transfer
from prt.transfer.store import RowStore


# ----------------------------------------------------------------------------- eps of the current mesh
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
        ck, cv = self.keys, self.values
        i = np.searchsorted(ck, keys).clip(0, max(len(ck) - 1, 0))
        have = (ck[i] == keys) if len(ck) else np.zeros(len(keys), bool)
        terms = np.empty(len(keys))
        terms[have] = cv[i[have]]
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


def mesh_priority(eps, cache: EdgeTermCache, inv, positions, faces, name: str) -> np.ndarray:
    """The ranking of the faces (:func:`prt.refine.criteria.priority`) from :func:`mesh_eps`'s ``eps (m,)``
    and ``inv (3m,)``, the edge terms ``cache`` holds (its last call's) and the faces' areas."""
    if name == "eps":
        return np.asarray(eps, np.float64)
    terms = cache.values[np.asarray(inv, np.int64)].reshape(-1, 3)
    return _crit.priority(eps, terms, _crit.face_areas(positions, faces), name)


# ----------------------------------------------------------------------------- what a pass refines
def candidates(eps, threshold: float | None) -> np.ndarray:
    """``(m,) bool``: the faces a pass may refine, those with ``eps > threshold`` (all without one)."""
    eps = np.asarray(eps, np.float64)
    return eps > threshold if threshold is not None else np.ones(len(eps), bool)


def leaf_order(eps, cand, parent) -> np.ndarray:
    """The red leaves of the candidate faces, each once, in descending eps of its best candidate face
    (ties: face order): ``(L,) int64``. ``eps (m,)``, ``cand (m,) bool``, ``parent (m,) int64`` the
    leaf of each face (:meth:`RedGreenMesh.conforming`)."""
    eps = np.asarray(eps, np.float64)
    cf = np.flatnonzero(cand)
    order = cf[np.argsort(-eps[cf], kind="stable")]
    lo = np.asarray(parent, np.int64)[order]
    _, first = np.unique(lo, return_index=True)
    return lo[np.sort(first)]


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
    E = face_edge_keys(rg.leaves[leaves])
    miss = rg.mids.get(E) < 0
    owner = np.repeat(np.arange(len(leaves)), 3).reshape(-1, 3)[miss]
    _, fi = np.unique(E[miss], return_index=True)
    cum = np.cumsum(np.bincount(owner[fi], minlength=len(leaves)))
    K = int(np.searchsorted(cum, cap, side="right"))
    plan = None
    for _ in range(32):
        if K <= 0:
            break
        plan = rg.plan(leaves[:K])
        if len(plan[1]) <= cap:
            break
        K = min(K - 1, int(K * cap / len(plan[1])))
    return plan if K > 0 else None


def fill_single_edges(rg: RedGreenMesh, eps, cand, uk, inv, cap: int):
    """The plan ``(refine, new)`` that splits up to ``cap`` single edges that can be split alone
    (:meth:`RedGreenMesh.safe_edges`), the highest adjacent candidate eps first: each adds exactly one
    vertex, so a budget is met exactly. None when no safe edge borders a candidate face.

    ``eps, cand (m,)`` of the conforming faces; ``uk, inv`` their edges as :func:`mesh_eps` gives them."""
    safe = rg.safe_edges()
    pri = np.full(len(uk), -np.inf)
    sel = np.repeat(cand, 3)
    np.maximum.at(pri, inv[sel], np.repeat(eps, 3)[sel])
    j = np.searchsorted(uk, safe).clip(0, len(uk) - 1)
    ok = uk[j] == safe
    sp_ = np.where(ok, pri[j], -np.inf)
    good = np.flatnonzero(np.isfinite(sp_))
    if len(good) == 0:
        return None
    take = good[np.argsort(-sp_[good], kind="stable")[:cap]]
    return rg.plan(np.zeros(0, np.int64), np.sort(safe[take]))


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


def _radiance(matrix, L) -> np.ndarray:
    """``T @ L`` as float64: ``(n,)`` for ``L (M,)``, ``(n, K)`` for ``L (M, K)``."""
    r = np.asarray(matrix @ L, np.float64)
    return r.ravel() if np.ndim(L) == 1 else r


class _RefinedRows:
    """The refined mesh's transfer as it grows (rows in a :class:`RowStore`, the vertex order) and what
    the criterion's edge terms read: squared row norms (paper) or the relit radiance ``T @ L``
    (``L (M,)`` luminance of one lighting, ``(M, K)`` of a family)."""

    def __init__(self, T0: Transfer, criterion: str, L, rows_hint):
        self.criterion, self.L = criterion, L
        self.store = RowStore(T0.matrix, rows_hint=rows_hint)
        self.mat = self.store.view()
        self.sq = _sqnorms(T0) if criterion == "paper" else None
        self.rad = _radiance(T0.matrix, L) if L is not None else None

    def appended(self, Tn: Transfer, rad=None) -> None:
        """Take in the rows ``Tn`` appended to :attr:`store` (``rad``: their ``T @ L`` when known)."""
        self.mat = self.store.view()
        if self.sq is not None:
            self.sq = np.concatenate([self.sq, _sqnorms(Tn)])
        if self.rad is not None:
            self.rad = np.concatenate([self.rad, _radiance(Tn.matrix, self.L) if rad is None else rad])

    def edge_terms(self, a, b) -> np.ndarray:
        """The criterion's term of the edges ``(a, b)`` on the rows so far: ``(k,) float64``
        (not midpoint: :class:`_Probes` gives its terms)."""
        if self.criterion == "paper":
            return _crit.paper_edge_terms(self.mat, a, b, sqnorms=self.sq)
        if self.criterion == "lighting":
            return _crit.lighting_edge_terms(self.mat, a, b, radiance=self.rad)
        return _crit.family_edge_terms(self.mat, a, b, radiance=self.rad)


class _Probes:
    """Transfer rows probed at edge midpoints, keyed by edge (the ``midpoint`` criterion).

    A probe is exactly the vertex a split of its edge adds (:func:`prt.refine.subdivide.midpoints`), so
    when the edge is split its row is taken from here (:meth:`take`), never traced again. ``rays`` counts
    every probe's rays; :meth:`unused_rays` those of probes whose edge was not split."""

    def __init__(self, ctx: PrecomputeContext, caster, L):
        self.ctx, self.caster, self.L = ctx, caster, L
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
                self.store = RowStore(Tp.matrix)
            self.seconds += time.perf_counter() - t
            self.rays += Tp.rays
            base = len(self.rad)
            self.rad = np.concatenate([self.rad, _radiance(Tp.matrix, self.L)])
            k_new = keys[new]
            allk = np.concatenate([self.keys, k_new])
            allr = np.concatenate([self.row, base + np.arange(len(k_new))])
            o = np.argsort(allk, kind="stable")
            self.keys, self.row = allk[o], allr[o]
            self.used = np.concatenate([self.used, np.zeros(len(k_new), bool)])
            i, have = self._find(keys)
        r = self.row[i]
        return _crit.midpoint_edge_terms(rows.rad[a], rows.rad[b], self.rad[r])

    def take(self, keys):
        """The probed rows of the edges ``keys (E,) int64`` being split (every one probed), in order:
        ``(Transfer of the E rows, their radiance (E, K))``; marks them used."""
        i, have = self._find(keys)
        if not have.all():
            raise RuntimeError("midpoint: an edge to split was never probed")
        r = self.row[i]
        self.used[r] = True
        M = self.store.csr()[r]
        return Transfer(M, self.ctx.R, self.ctx.rel_threshold, 0, 0.0), self.rad[r]

    def unused_rays(self) -> int:
        """Rays of the probes whose edge was never split (their share of :attr:`rays`, rows alike)."""
        n = len(self.used)
        return int(round(self.rays * (n - int(self.used.sum())) / n)) if n else 0


# ----------------------------------------------------------------------------- the driver
def refine_scene(scene: Scene, cfg: RefineConfig, prt_cfg: PRTConfig = PRTConfig(), *, index=None, caster=None,
                 lighting=None, lightings=None, progress=False) -> RefineResult:
    """Subdivide object ``index`` (default: the scene's receiver) and compute its transfer.

    caster : RayCaster over the input scene (built when None and something can occlude);
    lighting : ``prt.lighting.Lighting`` or ``(M, 3)`` coefficients, needed by ``criterion="lighting"``
        (computed from the scene's environment when None);
    lightings : the lighting family of ``criterion="family"`` / ``"midpoint"``: a list of ``Lighting`` or
        ``(M, 3)`` coefficients, or ``(M, K)`` luminance (computed from ``cfg.family`` over the scene's
        environment and its alternates when None).
    """
    _check(cfg)
    ctx = PrecomputeContext.for_scene(scene, prt_cfg)
    if cfg.method == "adaptive" and cfg.criterion == "lighting" and lighting is None:
        lighting = ctx.lighting(scene.environment, k="all")
    if cfg.method == "adaptive" and cfg.criterion in ("family", "midpoint") and lightings is None:
        lightings = family_lightings(scene, cfg, ctx)
    t_start = time.perf_counter()
    index = scene.receiver_index() if index is None else int(index)
    if not 0 <= index < len(scene.objects):
        raise InputError(f"index: no object {index} in a scene of {len(scene.objects)}")
    bvh_s = 0.0  # building the ray caster is precompute work (uniform meshes need it too): counted as transfer
    if caster is None:
        t_bvh = time.perf_counter()
        caster = occluders(scene)
        bvh_s = time.perf_counter() - t_bvh
    if cfg.method == "uniform":
        new = _uniform_for(scene.objects[index], cfg)
        T, dt = _timed_transfer(new.positions, new.normals, ctx, caster=caster)
        stats = uniform_stats(new.positions, new.faces, rays=T.rays, transfer_s=dt + bvh_s,
                              total_s=time.perf_counter() - t_start)
        return RefineResult(scene.replace_object(index, new), index, T, stats)
    if cfg.criterion == "paper":
        L = None
    elif cfg.criterion == "lighting":
        L = _crit.luminance_lighting(lighting)
    else:
        L = _crit.family_lighting(lightings)
    return _refine_adaptive(scene, index, cfg, ctx, caster=caster, L=L, progress=progress,
                            t_start=t_start, bvh_s=bvh_s)


def family_lightings(scene: Scene, cfg: RefineConfig, ctx: PrecomputeContext) -> list:
    """All-terms :class:`~prt.lighting.Lighting` of every member of ``cfg.family`` over the scene's
    environment (and its alternates when the family asks for them)."""
    envs = cfg.family.members(scene.environment, scene.extra_environments)
    return [ctx.lighting(e, k="all") for e in envs]


def _refine_adaptive(scene, index, cfg, ctx, *, caster, L, progress, t_start, bvh_s) -> RefineResult:
    obj = scene.objects[index]
    rays0 = caster.rays_cast if caster is not None else 0
    base = uniform_object(obj, cfg.base_vertices) if obj.grid is not None else obj
    nb = base.n_vertices
    if cfg.vertices is None and cfg.threshold is None:
        raise InputError("adaptive: give a vertex budget (--vertices N) or a threshold (--threshold T)")
    if cfg.vertices is not None and int(cfg.vertices) < nb:
        raise InputError(f"vertices: {cfg.vertices} is below the base mesh's {nb} vertices; raise --vertices "
                         f"or lower --base-vertices (grid objects)")
    cap_total = int(cfg.vertices) if cfg.vertices is not None else int(cfg.max_vertices)
    prio = resolved_priority(cfg)

    rg = RedGreenMesh(base.positions, base.normals, base.faces)
    T0, transfer_s = _timed_transfer(rg.positions, rg.normals, ctx, caster=caster)
    transfer_s += bvh_s
    rays_total = T0.rays
    rows = _RefinedRows(T0, cfg.criterion, L, int(cfg.vertices) if cfg.vertices is not None else None)
    probes = _Probes(ctx, caster, L) if cfg.criterion == "midpoint" else None
    if probes is None:
        evaluate = rows.edge_terms
    else:
        def evaluate(a, b):
            return probes.terms(rows, rg.positions, rg.normals, a, b)
    cache = EdgeTermCache()
    added, stop = [], "max_passes"
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=cap_total if cfg.vertices is not None else None, initial=nb, unit="vertex",
                   desc=progress if isinstance(progress, str) else "refine", leave=False)
    while len(added) < cfg.max_passes:
        faces, parent = rg.conforming()
        eps, uk, inv = mesh_eps(faces, rg.normals, cfg.alpha, cache, evaluate)
        remaining = cap_total - rg.n_vertices
        if remaining <= 0:
            stop = "budget" if cfg.vertices is not None else "max_vertices"
            break
        pri = mesh_priority(eps, cache, inv, rg.positions, faces, prio)
        cand = candidates(pri, cfg.threshold)
        if not cand.any():
            stop = "threshold"
            break
        cap = pass_cap(rg.n_vertices, remaining, cfg)
        plan = fit_prefix(rg, leaf_order(pri, cand, parent), cap)
        if plan is None:
            plan = fill_single_edges(rg, pri, cand, uk, inv, cap)
        if plan is None:
            stop = "stalled"
            break
        new_keys = np.asarray(plan[1], np.int64)
        ids = rg.apply(*plan)
        if probes is None:
            Tn, dt = _timed_transfer(rg.positions[ids], rg.normals[ids], ctx, caster=caster, store=rows.store)
            rows.appended(Tn)
            rays_total += Tn.rays
            transfer_s += dt
        else:  # every split edge was probed: its row is the new vertex's (keys in id order)
            Tn, rad = probes.take(new_keys)
            rows.store.append(Tn.matrix)
            rows.appended(Tn, rad=rad)
        added.append(len(ids))
        if bar is not None:
            bar.update(len(ids))
    if bar is not None:
        bar.close()
    faces, _ = rg.conforming()
    eps, _, _ = mesh_eps(faces, rg.normals, cfg.alpha, cache, evaluate)
    extra = {}
    if probes is not None:
        rays_total += probes.rays
        transfer_s += probes.seconds
        extra = dict(probe_rays=probes.rays, probes=len(probes.used), probes_split=int(probes.used.sum()),
                     probe_rays_unused=probes.unused_rays())
    new_obj = dataclasses.replace(obj, positions=rg.positions, faces=faces, normals=rg.normals, grid=None)
    T = Transfer(rows.store.final(), ctx.R, ctx.rel_threshold, rays_total, transfer_s, rows.sq)
    total = time.perf_counter() - t_start  # the statistics below are reporting, not refinement work
    stats = adaptive_stats(rg.positions, faces, eps, criterion=cfg.criterion, added=added, base_vertices=nb,
                           rays=T.rays, caster_rays=(caster.rays_cast - rays0) if caster is not None else 0,
                           transfer_s=transfer_s, total_s=total, edges_evaluated=cache.evaluated, stop=stop)
    stats.update(priority=prio, **extra)
    return RefineResult(scene.replace_object(index, new_obj), index, T, stats)
