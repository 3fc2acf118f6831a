"""Uniform and adaptive subdivision of a scene object, integrated with the PRT precompute.

Adaptive refinement (Nishimoto et al., Eq. 4; see :mod:`prt.subdivide` for the red-green machinery
and :mod:`prt.criteria` for eps):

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
from prt.refine.config import RefineConfig, RefineResult, _check
from prt.refine.subdivide import RedGreenMesh, face_edge_keys, min_angle
from prt.refine.uniform import _uniform_for, uniform_object
from prt.scene.model import Scene
from prt.transfer.context import can_occlude, scene_caster
from prt.transfer.matrix import Transfer
from prt.transfer.precompute import compute_transfer, ray_offset
from prt.transfer.store import RowStore


def _sqnorms(T: Transfer) -> np.ndarray:
    """Squared row norms: the precompute's own (computed as each row was written) or computed now."""
    return T.sqnorms if T.sqnorms is not None and len(T.sqnorms) == T.n else _crit.row_sqnorms(T.matrix)


def _transfer(positions, normals, prt_cfg, caster, offset, store=None):
    return compute_transfer(positions, normals, prt_cfg.R, caster, offset, prt_cfg.rel_threshold, store=store)


def refine_scene(scene: Scene, cfg: RefineConfig, prt_cfg: PRTConfig = PRTConfig(), index=None, caster=None,
                 lighting=None, progress=False) -> RefineResult:
    """Subdivide object ``index`` (default: the scene's receiver) and compute its transfer.

    caster : RayCaster over the input scene (built when None and something can occlude);
    lighting : ``prt.pipeline.Lighting`` or ``(M, 3)`` coefficients, needed by ``criterion="lighting"``
        (computed from the scene's environment when None).
    """
    _check(cfg)
    if cfg.method == "adaptive" and cfg.criterion == "lighting" and lighting is None:
        from prt.lighting.coefficients import lighting as _lighting

        lighting = _lighting(scene.environment, prt_cfg.R, "all", prt_cfg.weighting, prt_cfg.env_supersample)
    t_start = time.perf_counter()
    index = scene.receiver_index() if index is None else int(index)
    if not 0 <= index < len(scene.objects):
        raise InputError(f"index: no object {index} in a scene of {len(scene.objects)}")
    obj = scene.objects[index]
    bvh_s = 0.0  # building the ray caster is precompute work (uniform meshes need it too): counted as transfer
    if caster is None and can_occlude(scene):
        t_bvh = time.perf_counter()
        caster = scene_caster(scene)
        bvh_s = time.perf_counter() - t_bvh
    rays0 = caster.rays_cast if caster is not None else 0
    offset = ray_offset(scene.scale())

    if cfg.method == "uniform":
        new = _uniform_for(obj, cfg)
        T = _transfer(new.positions, new.normals, prt_cfg, caster, offset)
        total = time.perf_counter() - t_start
        stats = dict(method="uniform", passes=0, vertices=new.n_vertices, triangles=len(new.faces), rays=T.rays,
                     transfer_s=T.seconds + bvh_s,
                     bookkeeping_s=total - T.seconds - bvh_s, total_s=total,
                     min_angle_deg=min_angle(new.positions, new.faces))
        return RefineResult(scene.replace_object(index, new), index, T, stats)

    # ----- adaptive
    base = uniform_object(obj, cfg.base_vertices) if obj.grid is not None else obj
    nb = base.n_vertices
    if cfg.vertices is None and cfg.threshold is None:
        raise InputError("adaptive: give a vertex budget (--vertices N) or a threshold (--threshold T)")
    if cfg.vertices is not None and int(cfg.vertices) < nb:
        raise InputError(f"vertices: {cfg.vertices} is below the base mesh's {nb} vertices; raise --vertices "
                         f"or lower --base-vertices (grid objects)")
    cap_total = int(cfg.vertices) if cfg.vertices is not None else int(cfg.max_vertices)
    L_Y = None
    if cfg.criterion == "lighting":
        L_Y = _crit.luminance_lighting(lighting)

    rg = RedGreenMesh(base.positions, base.normals, base.faces)
    T0 = _transfer(rg.positions, rg.normals, prt_cfg, caster, offset)
    rays_total = T0.rays
    store = RowStore(T0.matrix, rows_hint=int(cfg.vertices) if cfg.vertices is not None else None)
    mat = store.view()
    transfer_s = T0.seconds + bvh_s
    sq = _sqnorms(T0) if L_Y is None else None
    rad = np.asarray(T0.matrix @ L_Y, np.float64).ravel() if L_Y is not None else None
    cache_k, cache_v = np.zeros(0, np.int64), np.zeros(0)
    passes, added, stop, n_eval = 0, [], "max_passes", 0

    def eps_of(faces):
        nonlocal cache_k, cache_v, n_eval
        keys = face_edge_keys(faces)
        uk, inv = np.unique(keys.ravel(), return_inverse=True)
        i = np.searchsorted(cache_k, uk).clip(0, max(len(cache_k) - 1, 0))
        have = (cache_k[i] == uk) if len(cache_k) else np.zeros(len(uk), bool)
        terms = np.empty(len(uk))
        terms[have] = cache_v[i[have]]
        miss = ~have
        n_eval += int(miss.sum())
        if miss.any():
            a, b = uk[miss] >> 32, uk[miss] & ((1 << 32) - 1)
            if cfg.criterion == "paper":
                terms[miss] = _crit.paper_edge_terms(mat, a, b, sqnorms=sq)
            else:
                terms[miss] = _crit.lighting_edge_terms(mat, a, b, radiance=rad)
        # the cache keeps the current mesh's edges (uk is sorted): an edge that leaves the mesh is
        # computed anew if it ever returns, with the same value
        cache_k, cache_v = uk, terms
        eps = _crit.combine(terms[inv.ravel()].reshape(-1, 3).sum(axis=1), faces, rg.normals, cfg.alpha)
        return eps, uk, inv.ravel()

    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=cap_total if cfg.vertices is not None else None, initial=nb, unit="vertex",
                   desc=progress if isinstance(progress, str) else "refine", leave=False)
    while passes < cfg.max_passes:
        faces, parent = rg.conforming()
        eps, uk, inv = eps_of(faces)
        nv = rg.n_vertices
        remaining = cap_total - nv
        if remaining <= 0:
            stop = "budget" if cfg.vertices is not None else "max_vertices"
            break
        cand = eps > cfg.threshold if cfg.threshold is not None else np.ones(len(faces), bool)
        if not cand.any():
            stop = "threshold"
            break
        cf = np.flatnonzero(cand)
        order = cf[np.argsort(-eps[cf], kind="stable")]
        lo = parent[order]
        _, first = np.unique(lo, return_index=True)
        leaves_ord = lo[np.sort(first)]
        cap = remaining if cfg.threshold is not None else min(remaining, max(1, math.ceil(cfg.growth * nv)))
        # prefix of leaves whose own new edges fit the cap, then shrink while forced splits overshoot
        E = face_edge_keys(rg.leaves[leaves_ord])
        miss = rg.mids.get(E) < 0
        owner = np.repeat(np.arange(len(leaves_ord)), 3).reshape(-1, 3)[miss]
        _, fi = np.unique(E[miss], return_index=True)
        cum = np.cumsum(np.bincount(owner[fi], minlength=len(leaves_ord)))
        K = int(np.searchsorted(cum, cap, side="right"))
        refine = new = None
        for _ in range(32):
            if K <= 0:
                break
            refine, new = rg.plan(leaves_ord[:K])
            if len(new) <= cap:
                break
            K = min(K - 1, int(K * cap / len(new)))
        if K <= 0:
            # fill the remainder with single edges that can be split alone, highest adjacent eps first
            safe = rg.safe_edges()
            pri = np.full(len(uk), -np.inf)
            sel = np.repeat(cand, 3)
            np.maximum.at(pri, inv[sel], np.repeat(eps, 3)[sel])
            j = np.searchsorted(uk, safe).clip(0, len(uk) - 1)
            ok = uk[j] == safe
            sp_ = np.where(ok, pri[j], -np.inf)
            good = np.flatnonzero(np.isfinite(sp_))
            if len(good) == 0:
                stop = "stalled"
                break
            take = good[np.argsort(-sp_[good], kind="stable")[:cap]]
            refine, new = rg.plan(np.zeros(0, np.int64), np.sort(safe[take]))
        ids = rg.apply(refine, new)
        Tn = _transfer(rg.positions[ids], rg.normals[ids], prt_cfg, caster, offset, store)  # rows into the store
        rays_total += Tn.rays
        transfer_s += Tn.seconds
        mat = store.view()
        if sq is not None:
            sq = np.concatenate([sq, _sqnorms(Tn)])
        if rad is not None:
            rad = np.concatenate([rad, np.asarray(Tn.matrix @ L_Y, np.float64).ravel()])
        passes += 1
        added.append(len(ids))
        if bar is not None:
            bar.update(len(ids))
    if bar is not None:
        bar.close()
    faces, _ = rg.conforming()
    eps, _, _ = eps_of(faces)
    new_obj = dataclasses.replace(obj, positions=rg.positions, faces=faces, normals=rg.normals, grid=None)
    T = Transfer(store.final(), prt_cfg.R, prt_cfg.rel_threshold, rays_total, transfer_s, sq)
    total = time.perf_counter() - t_start  # the statistics below are reporting, not refinement work
    stats = dict(method="adaptive", criterion=cfg.criterion, passes=passes, added_per_pass=added,
                 base_vertices=nb, vertices=rg.n_vertices, triangles=len(faces), rays=T.rays,
                 caster_rays=(caster.rays_cast - rays0) if caster is not None else 0,
                 transfer_s=transfer_s,
                 bookkeeping_s=total - transfer_s, total_s=total,
                 bookkeeping_frac=(total - transfer_s) / total if total > 0 else 0.0,
                 edges_evaluated=n_eval, min_angle_deg=min_angle(rg.positions, faces), eps_max=float(eps.max(initial=0.0)), stop=stop)
    return RefineResult(scene.replace_object(index, new_obj), index, T, stats)
