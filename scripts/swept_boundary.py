"""Where a moving sun's shadow boundaries sweep, and what that costs an adaptive mesh (issue 13's equal-quality
goal): a diagnostic, not part of the reproduction.

For a scene and a rotation window, the receiver meshed uniformly (``--side`` x ``--side``) is relit under
the scene's environment rotated about +y every ``--step`` degrees over the window. A triangle is *swept* when
the luminance of its three vertices spans more than ``--span`` of the lit level (the 95th percentile of the
receiver's vertex luminance) under at least one rotation: a shadow boundary crosses it there. Any mesh that
is at least as fine as the uniform one wherever a boundary can lie needs about that share of the uniform
mesh's vertices in the swept region. (A sun smaller than a cube-map texel moves in steps of a texel: the
projection puts its energy on the texels its direction falls in, so under rotation its shadow cross-fades
between one boundary per texel passed; on the default scene a step of 0.5 degrees finds the same swept
triangles as 1 degree.) A grid receiver refined from a ``b x b`` base by 1-to-4 splits reaches
spacings ``1 / ((b - 1) 2^l)`` only: to be as fine as the uniform side ``N`` it needs level
``l* = ceil(log2((N - 1) / (b - 1)))``, whose density is ``((b - 1) 2^l* / (N - 1))^2`` x uniform's. The
printed estimate is ``swept share x (b - 1)^2 4^l*`` plus the base's vertices outside the region (red-green
transitions and closure come on top; a mesh may also trade a finer part of one boundary for a coarser part
of another, so it is an estimate, not a bound).

It then measures how far a mesh could stretch its triangles along the boundaries: per uniform triangle the
structure tensor ``J = sum over the rotations of g g^T`` of the gradient ``g`` of its linear luminance (over the
lit level), summed over the triangles within ``--scale`` spacings of it (the size of the triangles a refined
mesh would stretch), and ``sqrt(l1 / l2)`` of its two in-plane eigenvalues: 1 where the boundaries that cross
there run every way, large where they all run one way (a mesh aligned with them could make its triangles that
many times longer along them at uniform's spacing across). The printed estimate ``mean(1 / min(aspect, cap))``
over the swept triangles is the share of the swept region's vertices such an aligned mesh would need, with its
aspect capped at ``cap`` (an optimistic figure: it ignores where the direction turns between triangles).

It also prints how much uniform owes the orientation of its triangles (the same vertices with the other
diagonal in every quad, over uniform, under the window's in-between rotations) and where uniform's own mesh
error lies under those rotations (the in-between ones of the ``--rotations`` family): the share of the
receiver's pixels holding 90 % of its squared error, per rotation and over all of them together, and writes
``OUT/swept_boundary.png`` (the swept triangles on the receiver).

Run from the repository root, e.g.::

    python scripts/swept_boundary.py default --quick --out out/swept
"""
from __future__ import annotations

import argparse
import math
import os
import sys

sys.path.insert(0, ".")

import numpy as np  # noqa: E402

#: a triangle is swept when its vertex luminance spans more than this fraction of the lit level
SPAN = 0.25
#: the radius, in uniform spacings, over which the boundaries' directions are pooled (a stretched triangle's length)
SCALE = 3.0
#: the caps on the aspect of an aligned mesh's triangles in the printed vertex shares
ASPECT_CAPS = (2.0, 4.0)
#: the share of uniform's squared mesh error whose pixels are counted
ERROR_SHARE = 0.9


def face_gradients(positions, faces, values) -> np.ndarray:
    """``(m, 3) float64``: the gradient, in each triangle's plane, of the linear interpolant of ``values (n,)``
    over ``faces (m, 3)`` of ``positions (n, 3)`` (0 on a degenerate triangle)."""
    p = np.asarray(positions, np.float64)
    f = np.asarray(faces)
    v = np.asarray(values, np.float64)
    e1, e2 = p[f[:, 1]] - p[f[:, 0]], p[f[:, 2]] - p[f[:, 0]]
    d1, d2 = v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]
    a11, a12, a22 = (e1 * e1).sum(1), (e1 * e2).sum(1), (e2 * e2).sum(1)
    det = a11 * a22 - a12 * a12
    ok = det > 1e-30 * np.maximum(a11 * a22, 1e-300)
    det = np.where(ok, det, 1.0)
    x = np.where(ok, (a22 * d1 - a12 * d2) / det, 0.0)  # g = x e1 + y e2 with g.e1 = d1, g.e2 = d2
    y = np.where(ok, (a11 * d2 - a12 * d1) / det, 0.0)
    return x[:, None] * e1 + y[:, None] * e2


def pooled_aspect(positions, faces, tensors, radius: float) -> np.ndarray:
    """``(m,) float64``: ``sqrt(l1 / l2)`` of the two largest eigenvalues of ``tensors (m, 3, 3)`` (symmetric,
    positive semi-definite, in each triangle's plane) summed over the triangles whose centroids lie within
    ``radius`` of each triangle's centroid (itself included); inf where only one direction is seen, 1 where
    none (no gradient)."""
    import scipy.sparse as sps
    from scipy.spatial import cKDTree

    c = np.asarray(positions, np.float64)[np.asarray(faces)].mean(axis=1)
    tree = cKDTree(c)
    pairs = tree.sparse_distance_matrix(tree, float(radius), output_type="coo_matrix")
    near = sps.csr_matrix((np.ones(pairs.nnz), (pairs.row, pairs.col)), shape=(len(c), len(c)))
    near = near + sps.identity(len(c), format="csr")  # sparse_distance_matrix drops the zero distances
    near.data[:] = 1.0
    pooled = (near @ np.asarray(tensors, np.float64).reshape(len(c), 9)).reshape(-1, 3, 3)
    w = np.linalg.eigvalsh(pooled)
    top, second = w[:, 2], np.maximum(w[:, 1], 0.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        r = np.sqrt(top / second)
    return np.where(top > 0, r, 1.0)


def swept_faces(run, u, angles, span: float = SPAN) -> tuple:
    """``(swept (m,) bool, J (m, 3, 3) float64)`` of the receiver of the variant ``u`` of ``run`` (a
    :class:`harness.experiments.run.SceneRun`), relit under the scene's environment rotated by each of ``angles``
    (degrees about +y): a triangle is swept when its vertices' luminance spans more than ``span`` of the lit level
    (the 95th percentile of the vertex luminance) under some rotation; ``J`` sums, over the rotations, ``g g^T`` of
    the gradient ``g`` of its linear luminance over the lit level (:func:`face_gradients`)."""
    from prt.refine.criteria import LUMINANCE
    from prt.relight.product import relight
    from prt.scene.model import rotated

    rec = u.receiver
    T = u.transfers[run.index]
    F, P = rec.faces, rec.positions
    swept = np.zeros(len(F), bool)
    J = np.zeros((len(F), 3, 3))
    for light in run.lightings_of([rotated(run.scene.environment, float(t)) for t in angles]):
        lum = relight(T, light.kept, rec.albedo) @ np.asarray(LUMINANCE)
        lit = max(float(np.percentile(lum, 95)), 1e-30)
        swept |= lum[F].max(axis=1) - lum[F].min(axis=1) > span * lit
        g = face_gradients(P, F, lum / lit)
        J += g[:, :, None] * g[:, None, :]
    return swept, J


def other_diagonals(u, index: int):
    """The variant ``u`` with every interior edge of its receiver (object ``index``) that :func:`prt.refine.edgesplit.
    flip_quads` may flip and that is longer than the shortest edge by a fifth (a grid's quad diagonals) replaced by
    its quad's other diagonal: the same vertices and transfer, the other triangulation."""
    import dataclasses

    from prt.refine.edgesplit import edge_faces, flip_edges, flip_quads, mesh_edges
    from prt.refine.subdivide import key_ends

    rec = u.receiver
    P, F = rec.positions, rec.faces
    keys, fe = mesh_edges(F)
    fof = edge_faces(fe, len(keys))
    e, a, b, c, d = flip_quads(P, F, keys, fe, fof, 0.0)
    ea, eb = key_ends(keys)
    length = np.linalg.norm(P[ea] - P[eb], axis=1)
    diag = length[e] > 1.2 * length.min()
    faces = flip_edges(F, fof, e[diag], a[diag], b[diag], c[diag], d[diag])
    objs = list(u.scene.objects)
    objs[index] = dataclasses.replace(rec, faces=faces)
    return dataclasses.replace(u, scene=dataclasses.replace(u.scene, objects=objs), key=u.key + ("other diagonals",))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("scene", help="scene spec: default, or a scene file")
    ap.add_argument("--quick", action="store_true", help="the reproduction's quick settings (96 x 96, R = 16)")
    ap.add_argument("--window", type=float, default=45.0, help="half-width of the rotation window, degrees")
    ap.add_argument("--rotations", type=int, default=19, help="family size whose in-between rotations are tested")
    ap.add_argument("--step", type=float, default=1.0, help="rotation step of the sweep, degrees")
    ap.add_argument("--side", type=int, default=101, help="the uniform mesh's side (N x N vertices)")
    ap.add_argument("--span", type=float, default=SPAN, help="luminance span of a swept triangle, x the lit level")
    ap.add_argument("--scale", type=float, default=SCALE,
                    help="radius in uniform spacings over which the boundaries' directions are pooled")
    ap.add_argument("--out", default="out/swept", help="folder for swept_boundary.png")
    a = ap.parse_args(argv)

    from harness.cli.scenes import load_scene
    from harness.experiments import relighting as rl
    from harness.experiments.config import ReproduceConfig
    from harness.experiments.run import SceneRun
    from prt.geometry.mesh import face_areas
    from prt.refine.config import Family, RefineConfig
    from prt.relight.product import relight

    cfg = ReproduceConfig(quick=a.quick).resolved()
    scene = load_scene(a.scene, cfg.width, cfg.width)
    run = SceneRun(scene, cfg)
    u = run.variant("uniform", "-", a.side * a.side)
    rec = u.receiver
    T = u.transfers[run.index]
    F, P = rec.faces, rec.positions
    angles = np.arange(-a.window, a.window + 1e-9, a.step)
    swept, J = swept_faces(run, u, angles, a.span)
    area = face_areas(P, F)
    share = float(area[swept].sum() / area.sum())
    print(f"{scene.name}: {len(angles)} rotations over ±{a.window:g}° every {a.step:g}°; {swept.mean():.1%} of uniform "
          f"{a.side}x{a.side}'s triangles ({share:.1%} of its area) are crossed by a shadow boundary under some rotation")
    if rec.grid is not None:
        b = RefineConfig().base_vertices
        aligned = {1 + (a.side - 1) // 2 ** k for k in range(1, 8) if (a.side - 1) % 2 ** k == 0 and (a.side - 1) // 2 ** k >= 2}
        for base in sorted({b} | aligned):  # the default base and those whose levels meet the uniform spacing
            if base < 2:
                continue
            lev = max(0, math.ceil(math.log2((a.side - 1) / (base - 1)) - 1e-12))
            inside = share * ((base - 1) * 2 ** lev) ** 2
            est = inside + (1 - share) * base * base
            print(f"  from a {base}x{base} base (level {lev}: spacing {1 / ((base - 1) * 2 ** lev):.4g} of the side "
                  f"against uniform's {1 / (a.side - 1):.4g}): about {est:,.0f} vertices = {est / a.side ** 2:.0%} of "
                  f"uniform's {a.side ** 2:,} to be as fine wherever a boundary can lie"
                  + (" (the default base)" if base == b else ""))
    spacing = float(np.median(np.linalg.norm(P[F[:, 1]] - P[F[:, 0]], axis=1)))
    if rec.grid is not None:
        spacing = float(rec.grid[0]) / (a.side - 1)
    aspect = pooled_aspect(P, F, J, a.scale * spacing)[swept]
    if len(aspect):
        q = np.percentile(aspect, [25, 50, 75])
        shares = ", ".join(f"{np.mean(1 / np.minimum(aspect, c)):.2f} at aspect <= {c:g}" for c in ASPECT_CAPS)
        print(f"  the boundaries' directions pooled over {a.scale:g} spacings ({a.scale * spacing:.3g}): sqrt(l1/l2) "
              f"on the swept triangles {q[0]:.2f} / {q[1]:.2f} / {q[2]:.2f} (quartiles); a mesh aligned with them "
              f"would need about {shares} of the swept region's vertices")
    fam = Family(rotations=a.rotations, window_deg=a.window)
    tests = [t for t in rl.lighting_set(scene, [fam]) if rl.held_out_kind(t, fam) == "inside"]
    run.lightings_of([t.environment for t in tests])
    union, per = None, []
    for t in tests:
        light = run.lighting_of(t.environment)
        colors = [np.zeros((o.n_vertices, 3), np.float32) for o in u.scene.objects]
        colors[run.index] = relight(T, light.kept, rec.albedo)
        _, mine, full, both = run._mesh_rmse(u, colors, t.environment)
        d2 = ((mine - full) ** 2).mean(axis=1)
        idx = np.flatnonzero(both)
        order = idx[np.argsort(-d2[idx])]
        k = int(np.searchsorted(np.cumsum(d2[order]) / max(d2[order].sum(), 1e-300), ERROR_SHARE)) + 1
        sel = np.zeros(len(d2), bool)
        sel[order[:k]] = True
        per.append(k / len(idx))
        union = sel if union is None else union | sel
    if tests:
        print(f"  uniform {a.side}x{a.side} under the {len(tests)} in-between rotations of ±{a.window:g}°/{a.rotations}: "
              f"{ERROR_SHARE:.0%} of its squared mesh error lies on {np.mean(per):.1%} of the receiver's pixels per "
              f"rotation (at most {np.max(per):.1%}), on {union[both].mean():.1%} over all of them together")
    if tests:  # the same vertices with the other diagonal in every quad: how much uniform owes its orientation
        flipped = other_diagonals(u, run.index)
        r = np.array([run.mesh_rmse_under(flipped, t.environment)["mesh_rmse"] /
                      run.mesh_rmse_under(u, t.environment)["mesh_rmse"] for t in tests])
        print(f"  uniform {a.side}x{a.side} with the other diagonal in every quad, over uniform, under the same "
              f"rotations: mean {r.mean():.3f}, min {r.min():.3f}, max {r.max():.3f}, worse on {int((r > 1).sum())} "
              f"of {len(r)}")
    os.makedirs(a.out, exist_ok=True)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.collections import PolyCollection

    # the receiver seen from above (+y), swept triangles dark
    fig, ax = plt.subplots(figsize=(6, 6))
    ax.add_collection(PolyCollection(P[F][:, :, [0, 2]], facecolors=np.where(swept[:, None], [[0.15, 0.2, 0.5, 1]],
                                                                          [[0.92, 0.92, 0.9, 1]]), edgecolors="none"))
    ax.set_xlim(P[:, 0].min(), P[:, 0].max())
    ax.set_ylim(P[:, 2].max(), P[:, 2].min())
    ax.set_aspect("equal")
    ax.set_title(f"{scene.name}: swept by a shadow boundary over ±{a.window:g}° ({swept.mean():.1%} of the triangles)",
                 fontsize=9)
    path = os.path.join(a.out, "swept_boundary.png")
    fig.savefig(path, dpi=100, bbox_inches="tight")
    print(f"  wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
