"""Refinement by edge splits (``RefineConfig.split = "edge"``): a pass splits the mesh's edges with the largest
criterion term at their midpoints, each split cutting the one or two triangles beside the edge in two.

The paper's 1-to-4 splits refine a triangle in every direction at once: to halve the spacing across a shadow
boundary they quarter it along the boundary too, at three new vertices a triangle. An edge split halves only
the edge that crosses the boundary (its term, the radiance difference of its ends, is large there), so the
triangles it makes are long along the boundary and short across it: the anisotropic shape that linear
interpolation of an edge-like signal wants, at one new vertex per edge. The mesh stays conforming by
construction (every split cuts both triangles of its edge; no triangle has two edges split in one pass), so
it needs no closure. What it gives up is the angle bound of red-green refinement: the angles are not bounded
below (the stats report the smallest).

Pure functions on arrays (shapes in their docstrings), the mesh :class:`EdgeMesh` an object state holds in
place of a red-green mesh, and one pass, :func:`edge_pass`, which :func:`prt.refine.adaptive.refine_scene`
runs where ``split = "edge"``.
"""
from __future__ import annotations

import numpy as np

from prt.errors import InputError
from prt.geometry.mesh import face_areas
from prt.refine.config import SCREEN_PRIORITIES
from prt.refine.subdivide import (MIN_EDGE_RTOL, edge_keys, face_edge_keys, key_ends, midpoints, splittable,
                                  triangle_angles)


def mesh_edges(faces):
    """``(keys (E,) int64, face_edges (m, 3) int64)``: the sorted unique undirected edge keys of ``faces (m, 3)``
    (:func:`prt.refine.subdivide.edge_keys`) and the index in ``keys`` of each face's edge ``j`` = ``(f[j],
    f[j+1])``."""
    k = face_edge_keys(faces)
    keys, inv = np.unique(k.ravel(), return_inverse=True)
    return keys, inv.reshape(-1, 3).astype(np.int64)


def edge_faces(face_edges, n_edges: int) -> np.ndarray:
    """``(E, 2) int64``: the faces beside each edge, -1 in the second column for a boundary edge (in a manifold
    mesh an edge has one or two faces). Raises ValueError for an edge with more than two."""
    fe = np.asarray(face_edges, np.int64).ravel()
    fid = np.repeat(np.arange(len(face_edges), dtype=np.int64), 3)
    o = np.argsort(fe, kind="stable")
    counts = np.bincount(fe, minlength=n_edges)
    if len(counts) and counts.max() > 2:
        raise ValueError("edge_faces: an edge with more than two faces (not a manifold mesh)")
    start = np.concatenate([[0], np.cumsum(counts)[:-1]])
    out = np.full((n_edges, 2), -1, np.int64)
    has = counts > 0
    out[has, 0] = fid[o][start[has]]
    two = counts == 2
    out[two, 1] = fid[o][start[two] + 1]
    return out


def choose_edges(priority, faces_of_edge, cap: int) -> np.ndarray:
    """At most ``cap`` edges with ``priority (E,) > 0``, no two beside one face: ``(k,) int64``, sorted. A greedy
    matching in rounds: each round takes the edges that rank first among the candidates beside both their faces
    (ties by index), then drops the edges beside a taken face. Without a binding cap it is the sequential greedy
    matching; when ``cap`` cuts a round short, that round's best winners are kept, which may differ from the
    sequential order's first ``cap`` (the edge pass cuts its candidates at the cap-th priority beforehand, so
    the cap binds there only at ties)."""
    pri = np.asarray(priority, np.float64)
    fof = np.asarray(faces_of_edge, np.int64)
    E = len(pri)
    if cap <= 0 or E == 0:
        return np.zeros(0, np.int64)
    order = np.argsort(-pri, kind="stable")
    rank = np.empty(E, np.int64)
    rank[order] = np.arange(E)
    m = int(fof.max()) + 1 if fof.size else 0
    alive = pri > 0
    taken = np.zeros(m + 1, bool)  # index m: the missing face of a boundary edge, never taken
    f0, f1 = fof[:, 0], np.where(fof[:, 1] >= 0, fof[:, 1], m)
    chosen = []
    left = int(cap)
    while left > 0:
        alive &= ~(taken[f0] | taken[f1])
        cand = np.flatnonzero(alive)
        if not len(cand):
            break
        best = np.full(m + 1, E, np.int64)
        np.minimum.at(best, f0[cand], rank[cand])
        np.minimum.at(best, f1[cand], rank[cand])
        r = rank[cand]
        win = cand[(best[f0[cand]] == r) & ((f1[cand] == m) | (best[f1[cand]] == r))]
        win = win[np.argsort(rank[win], kind="stable")][:left]
        chosen.append(win)
        left -= len(win)
        taken[f0[win]] = True
        taken[f1[win]] = True
        taken[m] = False
        alive[win] = False
    return np.sort(np.concatenate(chosen)) if chosen else np.zeros(0, np.int64)


def split_faces(faces, face_edges, mid_of_edge) -> np.ndarray:
    """Faces after splitting: ``faces (m, 3)``, ``face_edges (m, 3)`` (:func:`mesh_edges`), ``mid_of_edge (E,)
    int64`` the new vertex of each split edge (-1: not split; at most one split edge a face). A face whose
    edge ``j`` = ``(v_j, v_j+1)`` is split at ``c`` becomes ``(v_j, c, v_j+2)`` and ``(c, v_j+1, v_j+2)``
    (the orientation kept); ``(m + s, 3) int64``, the unsplit faces first, in order."""
    f = np.asarray(faces, np.int64)
    mids = np.asarray(mid_of_edge, np.int64)[np.asarray(face_edges, np.int64)]  # (m, 3)
    if ((mids >= 0).sum(axis=1) > 1).any():
        raise ValueError("split_faces: a face with two split edges")
    hit = (mids >= 0).any(axis=1)
    out = [f[~hit]]
    for j in range(3):
        s = mids[:, j] >= 0
        if s.any():
            v0, v1, v2, c = f[s, j], f[s, (j + 1) % 3], f[s, (j + 2) % 3], mids[s, j]
            out.append(np.stack([np.stack([v0, c, v2], 1), np.stack([c, v1, v2], 1)], 1).reshape(-1, 3))
    return np.concatenate(out)


def split_min_angles(positions, faces, face_edges, n_edges: int) -> np.ndarray:
    """``(E,) float64`` degrees: the smallest angle of the triangles a split of each edge at its midpoint would
    make (the two halves of each face beside it)."""
    p = np.asarray(positions, np.float64)
    f = np.asarray(faces, np.int64)
    m, ids = len(f), np.arange(len(f), dtype=np.int64)
    out = np.full(n_edges, 180.0)
    for j in range(3):
        v0, v1, v2 = f[:, j], f[:, (j + 1) % 3], f[:, (j + 2) % 3]
        c = len(p) + ids  # the edge's midpoint, appended
        halves = np.concatenate([np.stack([v0, c, v2], 1), np.stack([c, v1, v2], 1)])
        ang = triangle_angles(np.vstack([p, 0.5 * (p[v0] + p[v1])]), halves).min(axis=1)
        np.minimum.at(out, np.asarray(face_edges, np.int64)[:, j], np.minimum(ang[:m], ang[m:]))
    return out


#: under an edge-length floor (``min_edge``), the new edges a split draws across the faces beside the edge must be at
#: least this fraction of the floor. Without a bound, splits on thin faces cascade into edges of 1e-4 to 1e-8 of the
#: floor (near-duplicate vertices; smallest angle 0.08 degrees on issue 13's equal-quality mesh of 3,750 vertices,
#: docs/criteria.md); with 0.5 the shortest edge is half the floor and the smallest angle 0.55 degrees. 1 would forbid
#: the splits edge splits exist for (across a thin face along a shadow boundary): that test lost to uniform on 9 of
#: 18 rotations at every count from 3,060 to 4,000 vertices. The bound costs the test's worst rotation: 1.017 of
#: uniform's error from 3,500 to 5,000 vertices, against 0.999 without one (docs/criteria.md's table)
MIN_EDGE_CROSS = 0.5


def split_cross_lengths(positions, faces, face_edges, n_edges: int) -> np.ndarray:
    """``(E,) float64``: the shortest new edge a split of each edge at its midpoint would draw across the faces
    beside it (from the midpoint to each face's third vertex; short across a thin face)."""
    p = np.asarray(positions, np.float64)
    f = np.asarray(faces, np.int64)
    fe = np.asarray(face_edges, np.int64)
    out = np.full(n_edges, np.inf)
    for j in range(3):
        v0, v1, v2 = f[:, j], f[:, (j + 1) % 3], f[:, (j + 2) % 3]
        np.minimum.at(out, fe[:, j], np.linalg.norm(p[v2] - 0.5 * (p[v0] + p[v1]), axis=1))
    return out


def edge_priority(terms, faces_of_edge, face_weights) -> np.ndarray:
    """``(E,) float64``: each edge's term times the square root of the summed weight of its faces (``face_weights
    (m,)``: pixels in the camera's image for the screen priority, areas for the area priorities, ones for
    ``eps``), the edge's estimate of the L2 error the triangles beside it hold (as
    :func:`prt.refine.criteria.priority` weighs a face)."""
    fof = np.asarray(faces_of_edge, np.int64)
    w = np.asarray(face_weights, np.float64)
    tot = w[fof[:, 0]] + np.where(fof[:, 1] >= 0, w[np.maximum(fof[:, 1], 0)], 0.0)
    return np.asarray(terms, np.float64) * np.sqrt(tot)


def face_weights(positions, faces, normals, prio: str, camera=None, caster=None, densities=None) -> np.ndarray:
    """``(m,) float64`` weights of :func:`edge_priority` under priority ``prio``: ones (``eps``), pixels
    (``screen``: :func:`prt.refine.adaptive.face_density` through ``densities``, a
    :class:`~prt.refine.adaptive.FaceDensityCache`, or a fresh one), areas (``sqrt_area``; ``area_rms`` too: an
    edge has one term, so the two are the same)."""
    if prio == "eps":
        return np.ones(len(faces))
    if prio in SCREEN_PRIORITIES:
        from prt.refine.adaptive import FaceDensityCache

        a, d = (densities or FaceDensityCache()).weights(positions, faces, normals, camera, caster)
        return a * d
    return face_areas(positions, faces)


def check_edge_config(cfg) -> None:
    """The settings edge splits do not take (:func:`edge_pass`), as one-line errors naming them."""
    if cfg.vertices is None or cfg.threshold is not None:
        raise InputError("split edge: needs a vertex budget (--vertices N) and no threshold (threshold mode is "
                         "red-green's)")
    if cfg.alpha != 0:
        raise InputError(f"split edge: alpha (Eq. 4's normal-angle term, {cfg.alpha}) is not used by edge splits; "
                         "set alpha 0 or split red_green")


class EdgeMesh:
    """An edge-split mesh as the refinement's object states read it (in place of a red-green mesh): ``positions
    (n, 3)``, ``normals (n, 3)`` float64 and ``faces (m, 3)`` int64, always conforming."""

    def __init__(self, positions, normals, faces):
        self.positions = np.asarray(positions, np.float64)
        self.normals = np.asarray(normals, np.float64)
        self.faces = np.asarray(faces, np.int64)

    @property
    def n_vertices(self) -> int:
        return len(self.positions)

    def conforming(self):
        """``(faces (m, 3), parent (m,))``: every face is its own leaf."""
        return self.faces, np.arange(len(self.faces), dtype=np.int64)

    def split(self, keys, face_edges, chosen) -> np.ndarray:
        """Split the edges ``keys[chosen]`` (:func:`mesh_edges`' ``keys, face_edges`` of :attr:`faces`) at their
        midpoints (:func:`prt.refine.subdivide.midpoints`): returns the new vertices' ids ``(k,) int64``."""
        a, b = key_ends(np.asarray(keys, np.int64)[chosen])
        p, nn = midpoints(self.positions, self.normals, a, b)
        ids = len(self.positions) + np.arange(len(chosen), dtype=np.int64)
        mid = np.full(len(keys), -1, np.int64)
        mid[chosen] = ids
        self.faces = split_faces(self.faces, face_edges, mid)
        self.positions = np.concatenate([self.positions, p])
        self.normals = np.concatenate([self.normals, nn])
        return ids


#: ``flip``: a flip may not make a triangle angle below this (degrees), nor below ``edge_min_angle_deg``. Measured on
#: issue 13's equal-quality test (quick default scene, ±45°/91@9, 3,060 vertices, a prototype of the flips; ratio to
#: uniform 101 x 101 mean / largest): no flip 0.920 / 1.062; flips with 5 degrees 0.821 / 0.949 (docs/criteria.md)
FLIP_MIN_ANGLE_DEG = 5.0

#: ``flip``: the largest angle (degrees) between the normals of the two triangles beside an edge that a flip may
#: take: a flip moves the surface where the two are not coplanar, so on a curved mesh only the nearly flat quads flip
FLIP_MAX_DIHEDRAL_DEG = 1.0

#: ``flip``: an edge flips only when the new diagonal's term is below ``1 - FLIP_RTOL`` of the old one's, so the sum
#: of the mesh's edge terms falls with every flip and the rounds end
FLIP_RTOL = 1e-6

#: ``flip``: at most this many rounds of independent flips (each round flips edges no two beside one face)
FLIP_ROUNDS = 32


def flip_quads(positions, faces, keys, face_edges, faces_of_edge, min_angle_deg: float = FLIP_MIN_ANGLE_DEG):
    """The interior edges a flip may replace by the quad's other diagonal: ``(edges (k,) int64, a, b, c, d (k,)
    int64)``, edge ``edges[i]`` = ``(a, b)`` as its first face ``(a, b, c)`` runs, ``d`` the second face's third
    vertex, so that the flip makes the faces ``(a, d, c)`` and ``(d, b, c)`` (same orientation). Kept only where
    the two new faces turn the way the old ones do (a convex quad), the old faces' normals are within
    :data:`FLIP_MAX_DIHEDRAL_DEG`, ``c != d`` and the edge ``(c, d)`` is not in the mesh already, and the new
    faces' smallest angle is at least ``min_angle_deg``.

    positions (n, 3); faces (m, 3) int64; keys (E,), face_edges (m, 3), faces_of_edge (E, 2) as :func:`mesh_edges`
    and :func:`edge_faces` give them."""
    p = np.asarray(positions, np.float64)
    f = np.asarray(faces, np.int64)
    fe = np.asarray(face_edges, np.int64)
    fof = np.asarray(faces_of_edge, np.int64)
    inner = np.flatnonzero(fof[:, 1] >= 0)
    f1, f2 = fof[inner, 0], fof[inner, 1]
    j1 = np.argmax(fe[f1] == inner[:, None], axis=1)
    j2 = np.argmax(fe[f2] == inner[:, None], axis=1)
    a, b, c = f[f1, j1], f[f1, (j1 + 1) % 3], f[f1, (j1 + 2) % 3]
    d = f[f2, (j2 + 2) % 3]
    n1 = np.cross(p[b] - p[a], p[c] - p[a])
    n2 = np.cross(p[a] - p[b], p[d] - p[b])
    l1, l2 = np.linalg.norm(n1, axis=1), np.linalg.norm(n2, axis=1)
    ok = (c != d) & (l1 > 0) & (l2 > 0)
    cos = np.einsum("ij,ij->i", n1, n2) / np.maximum(l1 * l2, 1e-300)
    ok &= cos >= np.cos(np.radians(FLIP_MAX_DIHEDRAL_DEG))
    up = n1 / np.maximum(l1, 1e-300)[:, None] + n2 / np.maximum(l2, 1e-300)[:, None]
    m1 = np.cross(p[d] - p[a], p[c] - p[a])
    m2 = np.cross(p[b] - p[d], p[c] - p[d])
    ok &= (np.einsum("ij,ij->i", m1, up) > 0) & (np.einsum("ij,ij->i", m2, up) > 0)
    keys = np.asarray(keys, np.int64)
    new = edge_keys(c, d)
    i = np.searchsorted(keys, new).clip(0, max(len(keys) - 1, 0))
    ok &= keys[i] != new
    if ok.any():
        quads = np.concatenate([np.stack([a, d, c], 1)[ok], np.stack([d, b, c], 1)[ok]])
        ang = triangle_angles(p, quads).min(axis=1)
        k = int(ok.sum())
        ok[np.flatnonzero(ok)] = np.minimum(ang[:k], ang[k:]) >= float(min_angle_deg)
    return inner[ok], a[ok], b[ok], c[ok], d[ok]


def flip_edges(faces, faces_of_edge, edges, a, b, c, d) -> np.ndarray:
    """``(m, 3) int64``: ``faces`` with each of ``edges`` (no two beside one face; :func:`flip_quads`' arrays for
    them) replaced by its quad's other diagonal: its first face becomes ``(a, d, c)``, its second ``(d, b, c)``."""
    out = np.array(faces, np.int64, copy=True)
    fof = np.asarray(faces_of_edge, np.int64)[np.asarray(edges, np.int64)]
    out[fof[:, 0]] = np.stack([a, d, c], 1)
    out[fof[:, 1]] = np.stack([d, b, c], 1)
    return out


def flip_pass(mesh: "EdgeMesh", terms_of, min_angle_deg: float = FLIP_MIN_ANGLE_DEG) -> int:
    """Data-dependent flips (after Dyn, Levin and Rippa 1990, with the criterion's edge term as the cost): rounds of
    flips of the interior edges whose quad's other diagonal has the smaller term, the largest drops first, no two
    beside one face (:func:`choose_edges`), until none is left or :data:`FLIP_ROUNDS`. No vertex is added and none
    moves, so no ray is traced. Under a lighting family the term is the RMS of an edge's radiance difference over
    the members: the diagonal whose ends agree runs along the shadow boundaries rather than across them.
    ``terms_of(a, b) -> (k,) float64`` gives the terms of edges ``(a, b)`` with ``a <= b``. Replaces
    ``mesh.faces``; returns the number of flips."""
    total = 0
    for _ in range(FLIP_ROUNDS):
        keys, fe = mesh_edges(mesh.faces)
        fof = edge_faces(fe, len(keys))
        e, a, b, c, d = flip_quads(mesh.positions, mesh.faces, keys, fe, fof, min_angle_deg)
        if not len(e):
            break
        old = np.asarray(terms_of(*key_ends(keys[e])), np.float64)
        new = np.asarray(terms_of(np.minimum(c, d), np.maximum(c, d)), np.float64)
        gain = np.where(new < (1.0 - FLIP_RTOL) * old, old - new, 0.0)
        pri = np.zeros(len(keys))
        pri[e] = gain
        chosen = choose_edges(pri, fof, len(keys))
        if not len(chosen):
            break
        at = np.searchsorted(e, chosen)
        # two flips of one round may draw the same new edge (two quads with the same far corners, e.g. the two sides
        # of a thin sheet): keep one of them, so every edge stays in at most two faces
        _, first = np.unique(edge_keys(c[at], d[at]), return_index=True)
        keep = np.sort(first)
        chosen, at = chosen[keep], at[keep]
        mesh.faces = flip_edges(mesh.faces, fof, chosen, a[at], b[at], c[at], d[at])
        total += len(chosen)
    return total


#: a pass's band for edge splits (the red-green one is :data:`prt.refine.config.PASS_BAND`): a pass takes only
#: edges ranked at least this x the best. Splitting an edge halves the pixels beside each of its halves, so the
#: half that keeps a hard boundary's jump ranks at most ``sqrt(1/2)`` of it. The new edge from the midpoint to
#: the opposite corner keeps the whole face beside it and can rank up to the parent, so unlike red-green's the
#: band is a heuristic, not a bound; measured (quick default scene, 1,681 vertices, own lighting over uniform
#: 41 x 41): ``lighting`` 0.229 with it, 0.476 without (area and screen priorities; None for ``eps``), with the
#: screen priority's pixel density then sampled at a face's centroid (before :data:`prt.refine.adaptive.DENSITY_POINTS`)
EDGE_PASS_BAND = {"eps": None, "sqrt_area": 0.5 ** 0.5, "area_rms": 0.5 ** 0.5, "screen": 0.5 ** 0.5}


def edge_pass(states, prio: str, cap: int, band: bool = True, min_angle_deg: float = 0.0, min_edge: float = 0.0):
    """One pass over every object's :class:`EdgeMesh` (``states``: the refinement's object states, each with
    ``rg`` an EdgeMesh, ``cache`` and ``evaluate`` its edge terms, ``densities`` its faces' pixel densities,
    ``caster``, ``camera``, ``view_rays``):
    the edges in one priority order (:func:`edge_priority`), cut at the ``cap``-th and, with ``band``, at
    :data:`EDGE_PASS_BAND` x the best, each object's above the cut matched (:func:`choose_edges`) and split;
    an edge whose split would make an angle below ``min_angle_deg`` (:func:`split_min_angles`), halves shorter
    than ``min_edge`` (:func:`prt.refine.subdivide.splittable`) or new edges across its faces shorter than
    :data:`MIN_EDGE_CROSS` x ``min_edge`` (:func:`split_cross_lengths`), is left.
    Returns ``[(state, new ids, their edges' keys), ...]`` (the caller traces the new vertices, or takes their
    probed rows: the midpoint criterion probed exactly these points). When no edge has a positive priority
    (a flat field, only faces no pixel sees, or only edges the floors leave), the longest edges the floors allow are
    split instead, so that a budget is met;
    empty only when the angle and length floors leave no edge at all."""
    views = []
    for st in states:
        keys, fe = mesh_edges(st.rg.faces)
        fof = edge_faces(fe, len(keys))
        terms = st.cache.terms(keys, st.evaluate)
        before = st.caster.rays_cast if st.caster is not None else 0
        w = face_weights(st.rg.positions, st.rg.faces, st.rg.normals, prio, st.camera, st.caster, st.densities)
        st.view_rays += (st.caster.rays_cast - before) if st.caster is not None else 0
        ok = (split_min_angles(st.rg.positions, st.rg.faces, fe, len(keys)) >= min_angle_deg
              if min_angle_deg > 0 else np.ones(len(keys), bool))  # a split making a sharper angle is left
        if min_edge > 0:  # and one whose halves would be shorter than the floor
            ok &= splittable(st.rg.positions, *key_ends(keys), min_edge)
            cross = split_cross_lengths(st.rg.positions, st.rg.faces, fe, len(keys))
            ok &= cross >= MIN_EDGE_CROSS * min_edge * (1.0 - MIN_EDGE_RTOL)
        views.append([keys, fe, fof, np.where(ok, edge_priority(terms, fof, w), 0.0), ok, st])
    allp = np.concatenate([v[3] for v in views]) if views else np.zeros(0)
    ranked = bool((allp > 0).any())
    if not ranked:  # nothing the criterion ranks (a flat field, faces no pixel sees): the longest edges,
        for v in views:  # so that a budget is met, as red-green meets it
            a, b = key_ends(v[0])
            v[3] = np.where(v[4], np.linalg.norm(v[5].rg.positions[a] - v[5].rg.positions[b], axis=1), 0.0)
        allp = np.concatenate([v[3] for v in views]) if views else np.zeros(0)
        if not (allp > 0).any():
            return []
    cut = np.partition(allp, len(allp) - cap)[len(allp) - cap] if len(allp) > cap else 0.0
    if ranked and band and EDGE_PASS_BAND.get(prio) is not None:
        cut = max(cut, EDGE_PASS_BAND[prio] * float(allp.max()))
    out, left = [], int(cap)
    for keys, fe, fof, pri, _, st in views:
        chosen = choose_edges(np.where(pri >= cut, pri, 0.0), fof, left)
        if len(chosen):
            out.append((st, st.rg.split(keys, fe, chosen), keys[chosen]))
            left -= len(chosen)
    return out
