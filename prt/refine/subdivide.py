"""Pure mesh operations for subdivision: uniform grids, midpoint 1-to-4 levels, red-green adaptive
refinement with 1-to-2 (green) closure, conformity checks and the minimum angle.

Red-green refinement (Bank, Sherman, Weiser 1983) is kept as two layers:

* the **red mesh**: the leaves of the 1-to-4 (red) refinement hierarchy, ``leaves (L, 3) int64``,
  plus a map ``edge -> midpoint vertex`` of every edge split so far. A leaf edge that has a midpoint
  carries a *hanging* vertex (its neighbour was refined).
* the **conforming (display) mesh**, rebuilt from the red mesh on demand by :meth:`RedGreenMesh.conforming`:
  a leaf with 0 hanging edges is itself; with 1 it is split 1-to-2 (midpoint joined to the opposite
  vertex, the green closure); with 2 it is split into 3 (corner triangle + the quad cut along its
  shorter diagonal); a leaf with 3 hanging edges is promoted to a red 1-to-4 split (no new vertex).

Closure triangles are never refined themselves: refining a closure triangle refines its red parent
(1-to-4), so slivers do not cascade and every triangle ever produced is a red descendant of a base
triangle (similar to it) or one closure pattern applied to such a descendant. On a grid of right
isosceles triangles this bounds the minimum angle below by ``atan(1/3) = 18.43`` degrees.

1-irregularity (at most one hanging vertex per leaf edge) is enforced in :meth:`RedGreenMesh.plan`:
splitting a half of a hanging edge first red-refines the coarse leaf that owns the full edge. This
is what makes the conforming mesh free of T-junctions.

Non-manifold edges (shared by three or more faces) are split consistently: the midpoint map is
keyed by the undirected edge, so every face on the edge sees the same midpoint.
"""
from __future__ import annotations

import numpy as np

from prt.errors import InputError
from prt.geometry.mesh import grid_plane, normalize

_MASK32 = (1 << 32) - 1


def edge_keys(a, b) -> np.ndarray:
    """Undirected edge keys ``min << 32 | max`` as ``int64`` (vertex ids below 2^31)."""
    a = np.asarray(a, np.int64)
    b = np.asarray(b, np.int64)
    return (np.minimum(a, b) << 32) | np.maximum(a, b)


def key_ends(keys):
    """Inverse of :func:`edge_keys`: ``(a, b)`` int64 arrays with ``a <= b``."""
    keys = np.asarray(keys, np.int64)
    return keys >> 32, keys & _MASK32


def face_edge_keys(faces) -> np.ndarray:
    """``(m, 3) int64`` keys of edges ``(v0, v1), (v1, v2), (v2, v0)`` of each face."""
    f = np.asarray(faces, np.int64)
    return edge_keys(f, np.roll(f, -1, axis=1))


#: relative slack of the edge-length floor (:func:`splittable`): an edge of exactly twice the floor, its length
#: computed from coordinates that round (a grid's 0.04 as 0.039999...), is still split
MIN_EDGE_RTOL = 1e-6


def splittable(positions, a, b, min_edge: float) -> np.ndarray:
    """Whether the edges ``(a, b)`` (``(k,) int64`` vertex ids into ``positions (n, 3)``) may be split under the
    floor ``min_edge`` (:attr:`prt.refine.config.RefineConfig.min_edge`): their halves are at least ``min_edge``
    long, ``|p_a - p_b| >= 2 min_edge (1 - MIN_EDGE_RTOL)``. ``(k,) bool``; every edge for a floor of 0."""
    a, b = np.asarray(a, np.int64), np.asarray(b, np.int64)
    if not min_edge > 0:
        return np.ones(len(a), bool)
    p = np.asarray(positions, np.float64)
    return np.linalg.norm(p[a] - p[b], axis=1) >= 2.0 * float(min_edge) * (1.0 - MIN_EDGE_RTOL)


def faces_splittable(positions, faces, min_edge: float) -> np.ndarray:
    """Whether each face of ``faces (m, 3) int64`` may be split 1-to-4 under the floor ``min_edge``
    (:func:`splittable`: all three of its edges): ``(m,) bool``."""
    f = np.asarray(faces, np.int64).reshape(-1, 3)
    ok = np.ones(len(f), bool)
    for j in range(3):
        ok &= splittable(positions, f[:, j], f[:, (j + 1) % 3], min_edge)
    return ok


def unique_edges(faces) -> np.ndarray:
    """``(E, 2) int64`` undirected edges of a triangle mesh (each once, ``a < b``)."""
    k = np.unique(face_edge_keys(faces).ravel())
    a, b = key_ends(k)
    return np.stack([a, b], 1)


def midpoints(positions, normals, a, b):
    """The vertices a split of the edges ``(a, b) (E,) int64`` adds: ``(E, 3)`` positions (the edge's
    midpoint on the flat triangle) and ``(E, 3)`` unit normals (the normalised sum of the ends'; where
    the ends' normals are opposite, the first end's). ``positions, normals : (n, 3) float64``."""
    p = 0.5 * (positions[a] + positions[b])
    nn = normalize(normals[a] + normals[b], fallback=(0.0, 0.0, 0.0))
    bad = np.linalg.norm(nn, axis=1) < 0.5  # opposite normals: keep the first end's
    nn[bad] = normals[a[bad]]
    return p, nn


class _SortedMap:
    """int64 keys -> int64 values, sorted arrays with vectorised lookup."""

    def __init__(self):
        self.keys = np.zeros(0, np.int64)
        self.vals = np.zeros(0, np.int64)

    def get(self, keys, default=-1) -> np.ndarray:
        keys = np.asarray(keys, np.int64)
        if len(self.keys) == 0:
            return np.full(keys.shape, default, np.int64)
        i = np.searchsorted(self.keys, keys).clip(0, len(self.keys) - 1)
        return np.where(self.keys[i] == keys, self.vals[i], default)

    def insert(self, keys, vals) -> None:
        k = np.concatenate([self.keys, np.asarray(keys, np.int64)])
        v = np.concatenate([self.vals, np.asarray(vals, np.int64)])
        o = np.argsort(k, kind="stable")
        self.keys, self.vals = k[o], v[o]

    def __len__(self):
        return len(self.keys)


def isin_sorted(x, sorted_keys) -> np.ndarray:
    """``np.isin`` for an already sorted, unique ``sorted_keys`` (searchsorted, no re-sort)."""
    x = np.asarray(x, np.int64)
    if len(sorted_keys) == 0:
        return np.zeros(x.shape, bool)
    i = np.searchsorted(sorted_keys, x).clip(0, len(sorted_keys) - 1)
    return sorted_keys[i] == x


class RedGreenMesh:
    """Red-green refinement state of a triangle mesh (see the module docstring).

    positions : (n, 3) float64; normals : (n, 3) float64 unit; faces : (m, 3) int64 (the base mesh,
    used as the first red leaves). New vertices are appended at the end (edge midpoints, normal the
    normalised mean of the edge's ends), so vertex ids are stable across passes.
    """

    def __init__(self, positions, normals, faces):
        self.positions = np.asarray(positions, np.float64).copy()
        self.normals = np.asarray(normals, np.float64).copy()
        self.leaves = np.asarray(faces, np.int64).copy()
        if len(self.positions) >= 2 ** 31:
            raise InputError("mesh: too many vertices for 32-bit edge keys")
        self.mids = _SortedMap()
        self._edges = None  # (leaves, mid keys, leaf edge keys, leaf mids) of the state they were computed for

    @property
    def n_vertices(self) -> int:
        return len(self.positions)

    # -- hanging structure
    def leaf_edges(self) -> tuple:
        """The leaves' edges: ``(keys (L, 3) int64, mids (L, 3) int64)``, each edge's key
        (:func:`face_edge_keys`) and its midpoint vertex (-1 where it is not split); read-only.

        Computed once per state: a pass reads them several times (the conforming mesh, the plans, the safe
        edges) between two changes, and :meth:`apply` replaces the leaves and the midpoint map (never
        changed in place), which is what the held copy is checked against."""
        e = self._edges
        if e is None or e[0] is not self.leaves or e[1] is not self.mids.keys:
            keys = face_edge_keys(self.leaves)
            mids = self.mids.get(keys)
            keys.setflags(write=False)
            mids.setflags(write=False)
            e = self._edges = (self.leaves, self.mids.keys, keys, mids)
        return e[2], e[3]

    def _leaf_mids(self) -> np.ndarray:
        """``(L, 3) int64`` midpoint vertex of each leaf edge, -1 where the edge is not split."""
        return self.leaf_edges()[1]

    def _hanging_halves(self, mids):
        """Keys of the two halves of every hanging leaf edge and the leaf owning it: ``(keys, leaf)``."""
        li, k = np.nonzero(mids >= 0)
        f = self.leaves
        a, b, m = f[li, k], f[li, (k + 1) % 3], mids[li, k]
        return np.concatenate([edge_keys(a, m), edge_keys(m, b)]), np.concatenate([li, li])

    def _hold_edges(self, keys, mids) -> None:
        """Hold ``keys, mids (L, 3) int64`` as :meth:`leaf_edges` of the leaves and midpoint map as they are now
        (what it would compute)."""
        keys.setflags(write=False)
        mids.setflags(write=False)
        self._edges = (self.leaves, self.mids.keys, keys, mids)

    def _replace_leaves(self, drop, children) -> None:
        """The leaves become ``leaves[~drop]`` followed by ``children (c, 3)``: the kept leaves' edges taken from the
        held :meth:`leaf_edges`, only the children's looked up in the midpoint map."""
        keys, mids = self.leaf_edges()
        ck = face_edge_keys(children)
        cm = self.mids.get(ck)
        self.leaves = np.concatenate([self.leaves[~drop], children])
        self._hold_edges(np.concatenate([keys[~drop], ck]), np.concatenate([mids[~drop], cm]))

    def _promote_full(self) -> None:
        """Leaves with all three edges split become their four red children (no new vertex)."""
        while True:
            mids = self._leaf_mids()
            full = (mids >= 0).all(axis=1)
            if not full.any():
                return
            self._replace_leaves(full, _red_children(self.leaves[full], mids[full]))

    # -- planning and applying a pass
    def plan(self, refine_leaves, extra_edges=None):
        """Close a set of leaves to refine under 1-irregularity.

        refine_leaves : (L,) bool mask or int indices of leaves to split 1-to-4.
        extra_edges : int64 keys of edges to split without refining a leaf (they must be full leaf
            edges, e.g. from :meth:`safe_edges`).
        Returns ``(refine (L,) bool, new_edge_keys (k,) int64 sorted)``: every leaf that must be
        split and every edge that gets a new midpoint vertex (so ``k`` new vertices).
        """
        L = len(self.leaves)
        refine = np.zeros(L, bool)
        refine[refine_leaves] = True
        extra = np.zeros(0, np.int64) if extra_edges is None else np.asarray(extra_edges, np.int64)
        keys, mids = self.leaf_edges()
        hk, hl = self._hanging_halves(mids)
        grown = refine.copy()  # the leaves refined in the last round (all of them in the first)
        parts = [extra]
        while True:
            # a half can only be hit for the first time by an edge this round added (the first round: by any,
            # extra ones too): the fixed point of re-checking every edge every round, in fewer operations
            parts.append(keys[grown][mids[grown] < 0])
            add = np.unique(np.concatenate(parts) if len(parts) == 2 else parts[-1])
            hit = isin_sorted(hk, add) & ~refine[hl]
            if not hit.any():
                return refine, np.unique(np.concatenate(parts))
            grown[:] = False
            grown[hl[hit]] = True
            refine[hl[hit]] = True

    def apply(self, refine, new_edge_keys) -> np.ndarray:
        """Create the midpoints of ``new_edge_keys`` and split the ``refine`` leaves 1-to-4.

        Returns the ids ``(k,) int64`` of the new vertices (appended in key order).
        """
        new_edge_keys = np.asarray(new_edge_keys, np.int64)
        a, b = key_ends(new_edge_keys)
        n0 = self.n_vertices
        ids = np.arange(n0, n0 + len(new_edge_keys), dtype=np.int64)
        if len(ids):
            p, nn = midpoints(self.positions, self.normals, a, b)
            self.positions = np.concatenate([self.positions, p])
            self.normals = np.concatenate([self.normals, nn])
            keys, mids = self.leaf_edges()  # of the map before the new midpoints
            self.mids.insert(new_edge_keys, ids)
            # the leaves' edges under the new map: an unsplit edge among the new keys gets its new midpoint (a key
            # already in the map keeps its midpoint, as a lookup returns the first of equal keys)
            added = _SortedMap()
            added.insert(new_edge_keys, ids)
            self._hold_edges(keys, np.where(mids < 0, added.get(keys), mids))
        refine = np.asarray(refine, bool)
        if refine.any():
            lv = self.leaves[refine]
            mids = self._leaf_mids()[refine]
            if (mids < 0).any():
                raise RuntimeError("apply: a refined leaf lacks a midpoint (plan() was not used)")
            self._replace_leaves(refine, _red_children(lv, mids))
        self._promote_full()
        return ids

    def refine_all(self) -> np.ndarray:
        """One uniform midpoint 1-to-4 level of every leaf; returns the new vertex ids."""
        r, new = self.plan(np.ones(len(self.leaves), bool))
        return self.apply(r, new)

    def safe_edges(self) -> np.ndarray:
        """Keys of leaf edges that can be split alone without breaking 1-irregularity (not yet split
        and not a half of a hanging edge): ``(k,) int64`` sorted."""
        keys, mids = self.leaf_edges()
        hk, _ = self._hanging_halves(mids)
        cand = np.unique(keys[mids < 0])
        return cand[~isin_sorted(cand, np.unique(hk))]

    # -- the conforming mesh
    def conforming(self):
        """The conforming triangle mesh: ``faces (m, 3) int64`` and ``parent (m,) int64`` (the red
        leaf each face belongs to; closure faces share their leaf)."""
        self._promote_full()
        f = self.leaves
        mids = self._leaf_mids()
        h = (mids >= 0).sum(axis=1)
        L = len(f)
        idx = np.arange(L)
        out_f, out_p = [f[h == 0]], [idx[h == 0]]
        # one hanging edge k: roll so it is edge 0 = (v0, v1) with midpoint m
        s1 = np.flatnonzero(h == 1)
        if len(s1):
            k = np.argmax(mids[s1] >= 0, axis=1)
            r = (k[:, None] + np.arange(3)) % 3
            v = np.take_along_axis(f[s1], r, 1)
            m = mids[s1, k]
            out_f += [np.stack([v[:, 0], m, v[:, 2]], 1), np.stack([m, v[:, 1], v[:, 2]], 1)]
            out_p += [s1, s1]
        # two hanging edges: roll so the unsplit edge is (v1, v2); hanging (v0, v1) -> m01, (v2, v0) -> m20
        s2 = np.flatnonzero(h == 2)
        if len(s2):
            k = np.argmax(mids[s2] < 0, axis=1)
            start = (k + 2) % 3
            r = (start[:, None] + np.arange(3)) % 3
            v = np.take_along_axis(f[s2], r, 1)
            mm = np.take_along_axis(mids[s2], r, 1)
            m01, m20 = mm[:, 0], mm[:, 2]
            p = self.positions
            d_a = np.linalg.norm(p[m01] - p[v[:, 2]], axis=1)  # diagonal m01-v2
            d_b = np.linalg.norm(p[v[:, 1]] - p[m20], axis=1)  # diagonal v1-m20
            use_a = d_a <= d_b
            corner = np.stack([v[:, 0], m01, m20], 1)
            q1 = np.where(use_a[:, None], np.stack([m01, v[:, 1], v[:, 2]], 1), np.stack([m01, v[:, 1], m20], 1))
            q2 = np.where(use_a[:, None], np.stack([m01, v[:, 2], m20], 1), np.stack([v[:, 1], v[:, 2], m20], 1))
            out_f += [corner, q1, q2]
            out_p += [s2, s2, s2]
        return np.concatenate(out_f).astype(np.int64), np.concatenate(out_p).astype(np.int64)


def _red_children(lv, mids) -> np.ndarray:
    """1-to-4 split of leaves ``lv (k, 3)`` with edge midpoints ``mids (k, 3)`` (edge order
    (v0,v1), (v1,v2), (v2,v0)); orientation preserved. Returns ``(4k, 3) int64``."""
    v0, v1, v2 = lv[:, 0], lv[:, 1], lv[:, 2]
    m01, m12, m20 = mids[:, 0], mids[:, 1], mids[:, 2]
    return np.concatenate([np.stack([v0, m01, m20], 1), np.stack([m01, v1, m12], 1),
                           np.stack([m20, m12, v2], 1), np.stack([m01, m12, m20], 1)]).astype(np.int64)


def resample_grid(positions, n_side: int, n: int):
    """A grid object's ``n_side x n_side`` vertices (row-major over z then x, as
    :func:`prt.geometry.mesh.grid_plane`) resampled to ``n x n``, exact for any affine image of the plane.

    Returns ``positions (n*n, 3) float64`` and ``faces (2(n-1)^2, 3) int64`` (grid_plane's topology).
    """
    n = int(n)
    p = np.asarray(positions, np.float64)
    if len(p) != n_side * n_side:
        raise InputError(f"grid: object has {len(p)} vertices, not {n_side} x {n_side}")
    _, faces = grid_plane(1.0, n)  # validates n >= 2
    g = p.reshape(n_side, n_side, 3)
    p00, p01, p10, p11 = g[0, 0], g[0, -1], g[-1, 0], g[-1, -1]
    t = np.linspace(0.0, 1.0, n)
    v, u = np.meshgrid(t, t, indexing="ij")
    u, v = u.ravel()[:, None], v.ravel()[:, None]
    out = (1 - v) * ((1 - u) * p00 + u * p01) + v * ((1 - u) * p10 + u * p11)
    return out, faces


def midpoint_levels(positions, normals, faces, levels: int):
    """``levels`` uniform midpoint 1-to-4 subdivisions of any triangle mesh (new vertices at edge
    midpoints, normal the normalised mean of the edge's ends; existing vertices keep their ids).

    Returns ``positions (n', 3) float64, normals (n', 3) float64, faces (4^levels m, 3) int64``.
    """
    levels = int(levels)
    if levels < 0:
        raise InputError(f"levels: must be >= 0, got {levels}")
    rg = RedGreenMesh(positions, normals, faces)
    for _ in range(levels):
        rg.refine_all()
    f, _ = rg.conforming()
    return rg.positions, rg.normals, f


def midpoint_vertex_counts(faces, n_vertices: int, levels: int = 6) -> list:
    """Vertex counts after 0..levels midpoint levels: ``n + E_0 + E_1 + ...`` (E_l = edges at level l;
    each level turns E edges and F faces into 2E + 3F edges and 4F faces)."""
    E = len(unique_edges(faces))
    F = len(faces)
    out, n = [int(n_vertices)], int(n_vertices)
    for _ in range(levels):
        n += E
        E, F = 2 * E + 3 * F, 4 * F
        out.append(n)
    return out


def edge_face_counts(faces):
    """``(edges (E, 2) int64, count (E,) int64)``: how many faces use each undirected edge."""
    k, c = np.unique(face_edge_keys(faces).ravel(), return_counts=True)
    a, b = key_ends(k)
    return np.stack([a, b], 1), c


def hanging_vertices(positions, faces, rel_tol: float = 1e-9, work: int = 1 << 21) -> np.ndarray:
    """Vertices lying strictly inside another face's edge (T-junctions): ``(k, 2) int64`` rows of
    ``(vertex, edge index into unique_edges(faces))``. Brute force O(n E) in chunks (for tests)."""
    p = np.asarray(positions, np.float64)
    used = np.unique(np.asarray(faces))
    e = unique_edges(faces)
    a, b = p[e[:, 0]], p[e[:, 1]]
    d = b - a
    L2 = np.einsum("ij,ij->i", d, d)
    scale = np.sqrt(L2.max(initial=0.0)) or 1.0
    hits = []
    chunk = max(1, work // max(len(e), 1))  # vertices per chunk: about `work` vertex-edge pairs at a time
    for s in range(0, len(used), chunk):
        v = used[s:s + chunk]
        x = p[v][:, None, :] - a[None]                     # (c, E, 3)
        t = np.einsum("cej,ej->ce", x, d) / np.where(L2 > 0, L2, 1.0)
        dist = np.linalg.norm(x - t[..., None] * d[None], axis=-1)
        tol = rel_tol * scale
        inside = (t > 1e-9) & (t < 1 - 1e-9) & (dist < tol) & (L2[None] > 0)
        inside &= (v[:, None] != e[None, :, 0]) & (v[:, None] != e[None, :, 1])
        ci, ei = np.nonzero(inside)
        hits.append(np.stack([v[ci], ei], 1))
    return np.concatenate(hits) if hits else np.zeros((0, 2), np.int64)


def triangle_angles(positions, faces) -> np.ndarray:
    """``(m, 3) float64`` interior angles in degrees at v0, v1, v2."""
    p = np.asarray(positions, np.float64)
    f = np.asarray(faces, np.int64)
    out = np.empty((len(f), 3))
    for k in range(3):
        u = p[f[:, (k + 1) % 3]] - p[f[:, k]]
        w = p[f[:, (k + 2) % 3]] - p[f[:, k]]
        out[:, k] = np.degrees(np.arctan2(np.linalg.norm(np.cross(u, w), axis=1), np.einsum("ij,ij->i", u, w)))
    return out


def min_angle(positions, faces) -> float:
    """Smallest interior angle of the mesh in degrees (degenerate faces count as 0)."""
    if len(faces) == 0:
        return float("nan")
    return float(triangle_angles(positions, faces).min())
