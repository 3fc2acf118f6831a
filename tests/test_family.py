"""Issue 13's criteria: the lighting-prior view (Parseval: white noise is Eq. 4), the lighting family,
the area-aware priority, and the midpoint (a-posteriori) term with its probed rows reused as vertices."""
import dataclasses

import numpy as np
import pytest
import scipy.sparse as sp

from prt.config import PRTConfig
from prt.errors import InputError
from prt.refine import criteria
from prt.refine.adaptive import refine_scene
from prt.refine.config import Family, RefineConfig, _check, resolved_priority
from prt.scene.model import Environment, default_scene, rotated, with_sun_elevation
from prt.transfer.context import PrecomputeContext, occluders
from prt.transfer.precompute import compute_transfer

#: small cube maps keep the ray casting cheap (6 x 8 x 8 = 384 directions)
PRT = PRTConfig(R=8)
#: float32 rows, family products summed in float32 (criteria.RELIT_FAMILY_DTYPE) and the rest in float64: the
#: two forms of one quantity agree to this relative tolerance (a few products per sum here)
TERM_RTOL = 1e-6


def _T(rows):
    return sp.csr_matrix(np.asarray(rows, np.float32))


def _scene():
    return default_scene(grid_vertices=11, width=24, height=24)


def test_white_noise_prior_is_eq4_parseval():
    # the RMS of (T_a - T_b) . L over the orthonormal lightings sqrt(M) e_k (unit variance per
    # coefficient) is exactly ||T_a - T_b||: Eq. 4's term is the white-noise prior's
    rng = np.random.default_rng(0)
    M = 24
    T = _T(rng.normal(size=(4, M)) * (rng.random((4, M)) < 0.5))
    a, b = np.array([0, 1, 2]), np.array([1, 2, 3])
    white = np.sqrt(M) * np.eye(M)
    np.testing.assert_allclose(criteria.family_edge_terms(T, a, b, white), criteria.paper_edge_terms(T, a, b),
                               rtol=TERM_RTOL)


def test_one_member_family_is_the_lighting_criterion():
    rng = np.random.default_rng(1)
    T = _T(rng.normal(size=(3, 12)))
    L = rng.normal(size=(12, 3))
    faces, normals = np.array([[0, 1, 2]]), np.tile([0.0, 1.0, 0.0], (3, 1))
    np.testing.assert_allclose(criteria.family(T, faces, normals, 0.0, [L]),
                               criteria.lighting(T, faces, normals, 0.0, L), rtol=TERM_RTOL)
    # two members: the RMS of the two lightings' radiance differences, by hand
    L2 = rng.normal(size=(12, 3))
    d = np.asarray(T.toarray(), np.float64)
    y1, y2 = d @ (L @ criteria.LUMINANCE), d @ (L2 @ criteria.LUMINANCE)
    want = sum(np.sqrt(((y1[i] - y1[j]) ** 2 + (y2[i] - y2[j]) ** 2) / 2) for i, j in ((0, 1), (1, 2), (2, 0)))
    assert criteria.family(T, faces, normals, 0.0, [L, L2])[0] == pytest.approx(want, rel=TERM_RTOL)


def test_family_members_angles_and_alternates():
    env = Environment(np.ones((4, 8, 3), np.float32), 10.0, "sky")
    alt = Environment(np.zeros((4, 8, 3), np.float32), 0.0, "alt")
    f = Family(rotations=5, window_deg=30.0)
    np.testing.assert_array_equal(f.angles(), [-30.0, -15.0, 0.0, 15.0, 30.0])
    m = f.members(env, [alt])
    assert [e.rotate_y for e in m] == [-20.0, -5.0, 10.0, 25.0, 40.0]
    assert m[2] is env  # the unrotated member is the scene's own lighting (same cache key)
    assert len(dataclasses.replace(f, alternates=True).members(env, [alt])) == 6
    assert Family(rotations=1).members(env) == [env]
    assert f.label() == "±30°/5" and Family(alternates=True).label() == "±45°/19+alt"
    turn = Family(rotations=72, window_deg=180.0).angles()  # a full turn: -180 and +180 are one lighting
    assert turn[0] == -180.0 and turn[-1] == 175.0 and np.allclose(np.diff(turn), 5.0)
    assert len(np.unique(np.mod(turn, 360.0))) == 72 and 0.0 in turn
    assert np.allclose(Family(rotations=3, window_deg=180.0).angles(), [-120.0, 0.0, 120.0])
    for bad, msg in ((Family(rotations=0), "family.rotations"), (Family(window_deg=200.0), "family.window_deg"),
                     (Family(sun_elevations_deg=(95.0,)), "family.sun_elevations_deg")):
        with pytest.raises(InputError, match=msg):
            _check(RefineConfig(family=bad))


def test_sun_elevation_family_moves_a_procedural_sun_only():
    env = default_scene(5, 8, 8).environment
    low = with_sun_elevation(env, 10.0)
    assert dict(low.sky)["sun_elevation"] == 10.0 and low.key() != env.key()
    # the sun's pixel row moves down the lat-long (towards the horizon, the middle row)
    row = lambda e: np.unravel_index(np.argmax(e.latlong.sum(axis=2)), e.latlong.shape[:2])[0]
    h = env.latlong.shape[0]
    assert abs(row(low) - h / 2) < abs(row(env) - h / 2)
    assert with_sun_elevation(env, 30.0) is env  # its own elevation
    with pytest.raises(InputError, match="is a map, not a procedural sky"):
        with_sun_elevation(Environment(np.ones((4, 8, 3), np.float32)), 10.0)
    fam = Family(rotations=3, window_deg=20.0, sun_elevations_deg=(20.0, 40.0))
    m = fam.members(env)  # 2 elevations x 3 rotations, then the environment itself (Family.own_weight)
    assert len(m) == 7 and m[-1] is env and rotated(env, 0.0) is env
    assert len(dataclasses.replace(fam, own_weight=0.0).members(env)) == 6


def test_priority_forms_by_hand():
    eps = np.array([3.0, 3.0])
    terms = np.array([[1.0, 1.0, 1.0], [3.0, 0.0, 0.0]])
    areas = np.array([4.0, 1.0])
    np.testing.assert_array_equal(criteria.priority(eps, terms, areas, "eps"), eps)
    np.testing.assert_allclose(criteria.priority(eps, terms, areas, "sqrt_area"), [6.0, 3.0])
    np.testing.assert_allclose(criteria.priority(eps, terms, areas, "area_rms"), [2.0, np.sqrt(3.0)])
    # Eq. 4's normal-angle denominator scales area_rms as it scales eps
    np.testing.assert_allclose(criteria.priority(eps / 2, terms, areas, "area_rms"), [1.0, np.sqrt(3.0) / 2])
    assert resolved_priority(RefineConfig(criterion="paper")) == "eps"
    assert resolved_priority(RefineConfig(criterion="family")) == "screen"
    assert resolved_priority(RefineConfig(criterion="lighting")) == "screen"
    assert resolved_priority(RefineConfig(criterion="paper", priority="area_rms")) == "area_rms"
    with pytest.raises(InputError, match="^priority: unknown 'foo'"):
        _check(RefineConfig(priority="foo"))


def test_midpoint_term_by_hand():
    ra, rb = np.array([[1.0, 2.0]]), np.array([[3.0, 2.0]])
    np.testing.assert_allclose(criteria.midpoint_edge_terms(ra, rb, np.array([[2.0, 2.0]])), [0.0])  # linear
    np.testing.assert_allclose(criteria.midpoint_edge_terms(ra, rb, np.array([[0.0, 4.0]])), [2.0])


@pytest.mark.parametrize("criterion", ["family", "midpoint"])
def test_prior_refinement_rows_are_the_vertices_transfer(criterion, backend):
    s = _scene()
    cfg = RefineConfig(criterion=criterion, vertices=40, base_vertices=5, family=Family(rotations=3))
    r = refine_scene(s, cfg, PRT)
    obj = r.scene.objects[r.index]
    assert obj.n_vertices == 40 and r.transfer.n == 40
    fresh = compute_transfer(obj.positions, obj.normals, PrecomputeContext.for_scene(s, PRT),
                             caster=occluders(s))
    # every row, traced for the vertex or probed at the edge it split, is that vertex's transfer
    np.testing.assert_array_equal(r.transfer.matrix.toarray(), fresh.matrix.toarray())
    st = r.stats
    if criterion == "midpoint":
        assert st["probes_split"] == 40 - 25  # every new vertex is a probe: none traced twice
        base_rays = compute_transfer(obj.positions[:25], obj.normals[:25], PrecomputeContext.for_scene(s, PRT),
                                     caster=occluders(s)).rays
        assert st["rays"] == base_rays + st["probe_rays"]
        assert 0 < st["probe_rays_unused"] < st["probe_rays"]
    assert st["priority"] == "screen"


def test_refine_scene_family_from_the_scene_and_given_lightings_agree():
    s = _scene()
    cfg = RefineConfig(criterion="family", vertices=40, base_vertices=5, family=Family(rotations=3, window_deg=20))
    ctx = PrecomputeContext.for_scene(s, PRT)
    given = [ctx.lighting(e, k="all") for e in cfg.family.members(s.environment)]
    a = refine_scene(s, cfg, PRT)
    b = refine_scene(s, cfg, PRT, lightings=given)
    np.testing.assert_array_equal(a.scene.objects[a.index].faces, b.scene.objects[b.index].faces)
    with pytest.raises(InputError, match="lighting family is empty"):
        refine_scene(s, cfg, PRT, lightings=[])
    # the prior weighs the columns by their place among the members: another count is a one-line error, unless
    # the environment takes no weight of its own (then any lighting set of the caller's)
    with pytest.raises(InputError, match=r"^lightings: got 2, the family ±20°/3 has 3 members .*family.own_weight = 0"):
        refine_scene(s, cfg, PRT, lightings=given[:2])
    mine = dataclasses.replace(cfg, family=dataclasses.replace(cfg.family, own_weight=0.0))
    assert refine_scene(s, mine, PRT, lightings=given[:2]).stats["vertices"] == 40
    assert Family(rotations=4, window_deg=20.0).n_members() == 5 == Family(rotations=3, alternates=True).n_members(2)
    assert Family(rotations=3, sun_elevations_deg=(20.0, 40.0)).n_members() == 7
    assert Family(rotations=4, window_deg=20.0, own_weight=0.0).n_members(3) == 4


def test_member_weights_closed_form():
    """``weights = "relative"``: member k's factor is sqrt(mean U / U_k), U_k the sum over faces of area x the
    mean squared edge difference; a member scaled by c gets 1/c of the others' factor (so the weighted
    columns are alike); a member with nothing to refine is taken at the floor (a bounded factor), and with
    nothing to refine for any member every factor is 1."""
    from prt.refine.adaptive import MEMBER_SCALE_FLOOR
    from types import SimpleNamespace

    from prt.refine.adaptive import member_weights

    pos = np.array([[0.0, 0, 0], [2, 0, 0], [0, 0, 1], [2, 0, 1]])
    faces = np.array([[0, 1, 2], [1, 3, 2]])  # areas 1 and 1
    r = np.array([0.0, 1.0, 3.0, 2.0])
    rad = np.stack([r, 2 * r, np.zeros(4)], axis=1)  # members: r, 2r, dark
    st = SimpleNamespace(rows=SimpleNamespace(radiance=lambda: rad), rg=SimpleNamespace(
        conforming=lambda: (faces, None), positions=pos, normals=np.tile([0.0, 1, 0], (4, 1))), caster=None, camera=None)
    d = lambda a, b: (r[a] - r[b]) ** 2  # noqa: E731
    u = (d(0, 1) + d(1, 2) + d(2, 0)) / 3 + (d(1, 3) + d(3, 2) + d(2, 1)) / 3  # both areas 1
    mean = (u + 4 * u + 0.0) / 3
    want = np.sqrt(mean / np.array([u, 4 * u, MEMBER_SCALE_FLOOR * mean]))
    assert want[2] == pytest.approx(MEMBER_SCALE_FLOOR ** -0.5)
    np.testing.assert_allclose(member_weights([st], "sqrt_area"), want, rtol=TERM_RTOL)
    np.testing.assert_allclose(member_weights([st, st], "sqrt_area"), want, rtol=TERM_RTOL)  # objects add up
    dark = SimpleNamespace(**{**vars(st), "rows": SimpleNamespace(radiance=lambda: np.zeros((4, 3)))})
    assert np.array_equal(member_weights([dark], "sqrt_area"), np.ones(3))


def test_relative_family_weighs_the_members_by_member_weights():
    """The driver applies exactly :func:`member_weights` of the base mesh: after a budget stop, ``eps_max`` is
    Eq. 4's sum of the final mesh's edge terms with every member's radiance times its weight; and the label
    names non-default weights."""
    from prt.refine.adaptive import _ObjectState, member_weights

    s = _scene()
    assert Family(rotations=5, window_deg=40.0).label() == "±40°/5"
    fam = Family(rotations=5, window_deg=40.0, own_weight=0.0)  # the members alone (the prior: the next tests)
    assert fam.weights == "relative" and fam.label() == "±40°/5 own 0"
    assert dataclasses.replace(fam, weights="equal").label() == "±40°/5 own 0 equal"
    cfg = RefineConfig(criterion="family", vertices=60, base_vertices=5, family=fam)
    ctx = PrecomputeContext.for_scene(s, PRT)
    L = criteria.family_lighting([ctx.lighting(e, k="all") for e in fam.members(s.environment)])
    st = _ObjectState(s.objects[s.receiver_index()], cfg, ctx, caster=occluders(s), L=L, rows_hint=None,
                      camera=s.camera)
    w = member_weights([st], resolved_priority(cfg))
    assert w.shape == (5,) and np.all(w > 0) and not np.allclose(w, 1.0)  # the rotations' shadows differ in view
    _assert_eps_max_weighs_members_by(s, cfg, L, {"relative": w, "equal": np.ones(5)})
    with pytest.raises(InputError, match="family.weights"):
        refine_scene(s, dataclasses.replace(cfg, family=dataclasses.replace(fam, weights="loud")), PRT)


def test_own_weight_prior_closed_form():
    """Family.prior: every member 1, the environment itself 1 + own_weight (a member) or own_weight (added last
    by members()), over their mean; all ones with no own weight; the label names a weight not the default's."""
    env = Environment(np.ones((4, 8, 3), np.float32), 10.0, "sky")
    alt = Environment(np.zeros((4, 8, 3), np.float32), 0.0, "alt")
    f = Family(rotations=19, window_deg=45.0)
    assert f.own_weight == 1.0 and f.own_index() == 9 and f.members(env)[9] is env and len(f.members(env)) == 19
    w = f.prior(19)
    assert w[9] == pytest.approx(2 * 19 / 20) and np.allclose(np.delete(w, 9), 19 / 20)
    assert w.mean() == pytest.approx(1.0) and f.label() == "±45°/19"
    none = Family(own_weight=0.0)
    assert np.array_equal(none.prior(19), np.ones(19)) and none.label() == "±45°/19 own 0"
    even = Family(rotations=4, window_deg=30.0, own_weight=2.0)  # no unrotated member: the environment added last
    m = even.members(env, [alt])
    assert even.own_index() is None and len(m) == 5 and m[-1] is env
    assert len(dataclasses.replace(even, own_weight=0.0).members(env)) == 4
    assert np.allclose(even.prior(5), np.array([1, 1, 1, 1, 2]) * 5 / 6)
    both = Family(rotations=3, window_deg=30.0, alternates=True, own_weight=2.0)  # alternates count as members
    assert len(both.members(env, [alt])) == 4 and both.own_index() == 1
    assert np.allclose(both.prior(4), np.array([1, 3, 1, 1]) * 4 / 6)
    assert Family(rotations=72, window_deg=180.0).own_index() == 36
    assert Family(rotations=1, window_deg=0.0, alternates=True).own_index() == 0
    assert Family(rotations=3, sun_elevations_deg=(20.0,)).own_index() is None
    with pytest.raises(InputError, match="family prior: 3 members"):
        f.prior(3)
    for bad in (-1.0, float("nan"), 2e6, True, "twice"):
        with pytest.raises(InputError, match=r"^family.own_weight: must be a count of members in \[0, 1e\+06\]"):
            _check(RefineConfig(family=Family(own_weight=bad)))


@pytest.mark.parametrize("rotations", [5, 4])
def test_own_weight_weighs_the_environment_by_the_prior(rotations):
    """The driver applies exactly sqrt(Family.prior) (times member_weights for relative weights): after a
    budget stop, eps_max is Eq. 4's sum of the final mesh's edge terms with each member's radiance times it,
    with the environment itself a member (5 rotations) or added last (4)."""
    from prt.refine.adaptive import _ObjectState, member_weights

    s = _scene()
    fam = Family(rotations=rotations, window_deg=40.0, own_weight=2.0)
    cfg = RefineConfig(criterion="family", vertices=60, base_vertices=5, family=fam)
    ctx = PrecomputeContext.for_scene(s, PRT)
    envs = fam.members(s.environment)
    assert len(envs) == 5
    L = criteria.family_lighting([ctx.lighting(e, k="all") for e in envs])
    st = _ObjectState(s.objects[s.receiver_index()], cfg, ctx, caster=occluders(s), L=L, rows_hint=None,
                      camera=s.camera)
    p = np.sqrt(fam.prior(5))
    assert p.max() > p.min()
    _assert_eps_max_weighs_members_by(s, cfg, L, {"relative": p * member_weights([st], resolved_priority(cfg)),
                                                  "equal": p})


def _assert_eps_max_weighs_members_by(s, cfg, L, scales):
    """For each ``weights`` name -> ``(K,)`` factors: refining ``s`` with ``cfg`` (its family's weights set so)
    stops at the budget with eps_max equal to Eq. 4's sum of the final mesh's edge terms under ``L (M, K)``
    with each member's radiance times its factor."""
    from prt.refine.adaptive import EdgeTermCache, mesh_eps

    for weights, scale in scales.items():
        res = refine_scene(s, dataclasses.replace(cfg, family=dataclasses.replace(cfg.family, weights=weights)), PRT)
        assert res.stats["stop"] == "budget"
        obj = res.scene.objects[res.index]
        rad = criteria.relit(res.transfer, L) * scale[None, :]
        eps, _, _ = mesh_eps(obj.faces, obj.normals, cfg.alpha, EdgeTermCache(),
                             lambda a, b: criteria.family_edge_terms(None, a, b, radiance=rad))
        assert res.stats["eps_max"] == float(eps.max()) > 0, weights


def _two_refined():
    s = _scene()
    objs = [dataclasses.replace(o, refine=True) for o in s.objects]  # the ground and the sphere
    return dataclasses.replace(s, objects=objs)


def test_refined_objects_share_one_budget():
    from prt.refine.subdivide import hanging_vertices

    s = _two_refined()
    assert s.refined_indices() == [0, 1]
    base = 25 + s.objects[1].n_vertices  # ground's 5 x 5 base grid, the sphere as given
    cfg = RefineConfig(criterion="paper", vertices=base + 60, base_vertices=5)
    r = refine_scene(s, cfg, PRT)
    assert r.indices == (0, 1) and len(r.transfers) == 2
    n = [r.scene.objects[i].n_vertices for i in r.indices]
    assert sum(n) == base + 60 and r.stats["vertices"] == base + 60 and r.stats["object_vertices"] == n
    ctx = PrecomputeContext.for_scene(s, PRT)
    for i, T in zip(r.indices, r.transfers):
        o = r.scene.objects[i]
        assert T.n == o.n_vertices and len(hanging_vertices(o.positions, o.faces)) == 0
        fresh = compute_transfer(o.positions, o.normals, ctx, caster=occluders(s))
        np.testing.assert_array_equal(T.matrix.toarray(), fresh.matrix.toarray())
    # one priority order: the budget goes where eps is largest, whichever object holds it; on its own the
    # ground takes all 60
    alone = refine_scene(s, cfg.__class__(criterion="paper", vertices=25 + 60, base_vertices=5), PRT, index=0)
    assert alone.indices == (0,) and alone.scene.objects[0].n_vertices == 85
    assert r.scene.objects[1].n_vertices > s.objects[1].n_vertices  # the sphere's edges competed and won some


def test_a_shared_budgets_last_sliver_is_filled_across_the_objects(monkeypatch):
    """The tail fill (``TAIL_FILL``) over two refined objects sharing one budget: the 2-vertex sliver pass this
    budget ends in without it is folded into the pass before, the budget met exactly, each object's rows its own
    vertices' and no hanging vertex on either."""
    from prt.refine import adaptive
    from prt.refine.subdivide import hanging_vertices

    s = _two_refined()
    budget = 25 + s.objects[1].n_vertices + 300
    cfg = RefineConfig(criterion="paper", vertices=budget, base_vertices=5)
    r = refine_scene(s, cfg, PRT)
    monkeypatch.setattr(adaptive, "TAIL_FILL", 0.0)
    o = refine_scene(s, cfg, PRT).stats["added_per_pass"]
    assert 0 < o[-1] <= 0.01 * budget and r.stats["added_per_pass"] == o[:-2] + [o[-2] + o[-1]]
    assert r.stats["vertices"] == budget == sum(r.stats["object_vertices"])
    ctx = PrecomputeContext.for_scene(s, PRT)
    for i, T in zip(r.indices, r.transfers):
        ob = r.scene.objects[i]
        assert len(hanging_vertices(ob.positions, ob.faces)) == 0
        np.testing.assert_array_equal(T.matrix.toarray(),
                                      compute_transfer(ob.positions, ob.normals, ctx, caster=occluders(s)).matrix.toarray())


def test_shared_budget_below_the_bases_is_one_line():
    s = _two_refined()
    with pytest.raises(InputError, match="^vertices: 30 is below the 2 refined objects' base meshes'"):
        refine_scene(s, RefineConfig(vertices=30, base_vertices=5), PRT)


def test_rotations_projected_together_have_the_bits_of_one_each(backend):
    from prt.lighting import coefficients
    from prt.lighting.projection import from_latlong, from_latlong_rotations

    env = default_scene(5, 8, 8).environment
    angles = [0.0, 37.0, -12.5]
    many = from_latlong_rotations(env.latlong, 8, angles, supersample=2)
    for a, cube in zip(angles, many):
        np.testing.assert_array_equal(cube, from_latlong(env.latlong, 8, a, supersample=2))
    # the memo holds a whole family: asked again, nothing is projected
    fam = Family(rotations=19, window_deg=45.0).members(env)
    got = coefficients.lightings(fam, 8, supersample=2)
    calls = []
    real = coefficients.from_latlong
    coefficients.from_latlong = lambda *a, **k: calls.append(1) or real(*a, **k)
    try:
        again = [coefficients.lighting(e, 8, supersample=2) for e in fam]
    finally:
        coefficients.from_latlong = real
    assert calls == []
    for x, y in zip(got, again):
        np.testing.assert_array_equal(x.coeffs, y.coeffs)


def test_family_radiance_kernel_has_scipys_bits():
    from prt import backends
    from prt.refine import criteria
    from prt.refine.criteria import relit as _radiance

    rng = np.random.default_rng(5)
    T = sp.random(40, 96, density=0.3, format="csr", random_state=rng, dtype=np.float32)
    L = rng.normal(size=(96, 7))
    with backends.use():
        want = _radiance(T, L)
    np.testing.assert_array_equal(want, np.asarray(T @ np.float32(L), np.float64))  # L in float32, summed in float32
    if backends.available("numba"):
        with backends.use("numba"):
            np.testing.assert_array_equal(_radiance(T, L), want)


def _cam(**kw):
    from prt.scene.model import Camera

    base = dict(origin=(0.0, 0.0, 0.0), target=(0.0, 0.0, 1.0), up=(0.0, 1.0, 0.0), fov=90.0, width=20, height=20)
    return Camera(**{**base, **kw})


def test_screen_density_closed_form():
    # fov 90: tan(45) = 1, the film at unit distance is 2 x 2 for 20 x 20 pixels: 100 pixels per unit film area.
    # A point on the axis at distance d facing the camera covers 100 / d^2 pixels per unit area; one at
    # (x, 0, 1) seen along a ray at angle a (cos a = 1 / sqrt(1 + x^2)) on a plane z = 1 (cos theta = cos a) covers
    # 100 cos(a) / (d^2 cos^3 a) = 100 (the plane z = 1 is the film itself); behind the camera, outside the field
    # of view or behind an occluder: none.
    cam = _cam()
    pts = np.array([[0, 0, 1.0], [0, 0, 2.0], [0.5, 0, 1.0], [0.9, -0.9, 1.0], [0, 0, -1.0], [1.5, 0, 1.0]])
    nrm = np.tile([0, 0, -1.0], (len(pts), 1))
    np.testing.assert_allclose(criteria.screen_density(pts, nrm, cam), [100, 25, 100, 100, 0, 0], rtol=1e-12)
    # a face seen edge-on covers no pixel; either side of a face may face the camera
    np.testing.assert_allclose(criteria.screen_density(pts[:2], [[1.0, 0, 0], [0, 0, 1.0]], cam), [0, 25], atol=1e-12)
    from prt.geometry.raytrace import RayCaster

    wall = (np.array([[-1, -1, 1.5], [1, -1, 1.5], [0, 1, 1.5]], np.float64), np.array([[0, 1, 2]]))
    got = criteria.screen_density(pts[:2], nrm[:2], cam, RayCaster([wall]))
    np.testing.assert_allclose(got, [100, 0])  # the point at z = 2 is behind the wall, the one at z = 1 before it


def test_screen_priority_ranks_by_pixels_by_hand():
    # two faces of equal area and eps: the one twice as far covers a quarter of the pixels, half the priority
    eps, terms, areas = np.array([3.0, 3.0]), np.ones((2, 3)), np.array([0.5, 0.5])
    got = criteria.priority(eps, terms, areas, "screen", density=np.array([100.0, 25.0]))
    np.testing.assert_allclose(got, [np.sqrt(50) * 3, np.sqrt(12.5) * 3])
    assert got[0] == 2 * got[1]
    with pytest.raises(InputError, match="^priority screen: needs"):
        criteria.priority(eps, terms, areas, "screen")


def test_screen_priority_refines_what_the_camera_sees():
    # a narrow camera that sees a strip of the ground (x > ~0.4) away from the sphere's shadow: sqrt_area spends
    # the budget on the shadow out of view, the screen priority on the faces in view (out of view: priority 0,
    # only the red-green closure adds vertices there). Measured: 21 and 90 of 180 vertices in view.
    s = _scene()
    cam = dataclasses.replace(s.camera, origin=(1.6, 1.2, 0.0), target=(0.7, 0.0, 0.0), fov=30.0)
    s = dataclasses.replace(s, camera=cam)
    seen = {}
    for prio in ("sqrt_area", "screen"):
        r = refine_scene(s, RefineConfig(criterion="lighting", vertices=180, priority=prio, base_vertices=9), PRT)
        rec = r.scene.objects[r.index]
        assert rec.n_vertices == 180 and r.stats["priority"] == prio
        seen[prio] = int((criteria.screen_density(rec.positions, np.tile([0, 1.0, 0], (180, 1)), cam) > 0).sum())
    base_seen = int((criteria.screen_density(refine_scene(s, RefineConfig(method="uniform", vertices=81), PRT)
                                             .scene.objects[0].positions, np.tile([0, 1.0, 0], (81, 1)), cam) > 0).sum())
    assert seen["screen"] - base_seen > 2 * (seen["sqrt_area"] - base_seen)


def test_face_density_cache_holds_the_bits_of_face_density():
    # the cache computes only faces it has not seen, and a face's density (and key) does not depend on where its
    # vertex loop starts or which way it winds: the values are face_density's, bit for bit
    from prt.geometry.mesh import face_areas
    from prt.geometry.raytrace import RayCaster
    from prt.refine.adaptive import DENSITY_POINTS, FaceDensityCache, face_density, face_keys

    s = _scene()
    rec = s.objects[0]
    caster = RayCaster([(o.positions, o.faces) for o in s.objects])
    f = np.asarray(rec.faces, np.int64)
    c = FaceDensityCache()
    first = c.density(rec.positions, f[: len(f) // 2], rec.normals, s.camera, caster)
    rays = caster.rays_cast
    rolled = np.concatenate([np.roll(f[: len(f) // 4], 1, axis=1), f[len(f) // 2:][:, ::-1]])  # seen and unseen
    got = c.density(rec.positions, rolled, rec.normals, s.camera, caster)
    fresh = RayCaster([(o.positions, o.faces) for o in s.objects])
    face_density(rec.positions, f[len(f) // 2:], rec.normals, s.camera, fresh)
    assert caster.rays_cast - rays == fresh.rays_cast > 0  # rays for the faces not held only
    want = face_density(rec.positions, rolled, rec.normals, s.camera, caster)
    assert np.array_equal(got, want) and np.array_equal(got[: len(f) // 4], first[: len(f) // 4])
    assert (got > 0).any() and not got.flags.writeable
    before = caster.rays_cast
    areas, dens = c.weights(rec.positions, rolled, rec.normals, s.camera, caster)  # all held now: no ray
    assert caster.rays_cast == before and np.array_equal(dens, want)
    # the areas are face_areas' of the faces with their vertices in id order, whatever the loop's start or winding
    assert np.array_equal(areas, face_areas(rec.positions, np.sort(rolled, axis=1)))
    np.testing.assert_allclose(areas, face_areas(rec.positions, rolled), rtol=1e-14)
    assert np.array_equal(face_keys(rolled[: len(f) // 4], rec.n_vertices), face_keys(f[: len(f) // 4], rec.n_vertices))
    assert face_keys(f, 1 << 21) is not None and face_keys(f, (1 << 21) + 1) is None  # ids beyond 21 bits: no key
    n_big = (1 << 21) + 1  # a mesh too large for keys: the cache computes every face, with the same bits
    p_big, n_big_ = np.zeros((n_big, 3)), np.zeros((n_big, 3))
    p_big[: rec.n_vertices], n_big_[: rec.n_vertices] = rec.positions, rec.normals
    c_big = FaceDensityCache()
    big = c_big.density(p_big, f, n_big_, s.camera, caster)
    assert np.array_equal(big, face_density(rec.positions, f, rec.normals, s.camera, caster))
    assert not big.flags.writeable and len(c_big.keys) == 0


@pytest.mark.parametrize("split", ["red_green", "edge"])
def test_face_density_cache_changes_no_bit_of_the_mesh(split, monkeypatch):
    # the screen priority through the cache (faces a pass kept are not measured again) gives the mesh that
    # measuring every face every pass gives, with fewer camera rays
    from prt.refine import adaptive

    s = _scene()
    rc = RefineConfig(criterion="lighting", vertices=200, priority="screen", base_vertices=9, split=split)
    a = refine_scene(s, rc, PRT)
    monkeypatch.setattr(adaptive.FaceDensityCache, "weights", lambda self, p, f, *args: (
        adaptive.face_areas(p, np.sort(f, axis=1)), adaptive.face_density(p, f, *args)))
    b = refine_scene(s, rc, PRT)
    ra, rb = a.scene.objects[a.index], b.scene.objects[b.index]
    assert np.array_equal(ra.faces, rb.faces) and np.array_equal(ra.positions, rb.positions)
    assert 0 < a.stats["view_rays"] < b.stats["view_rays"]


def test_subtriangle_centroids_closed_form():
    from prt.refine.adaptive import DENSITY_POINTS, subtriangle_centroids

    np.testing.assert_allclose(subtriangle_centroids(0), [[1 / 3, 1 / 3, 1 / 3]])
    # level 1: the centroids of the three corner children (2/3 at their corner, 1/6 elsewhere) and the middle one
    want = sorted(map(tuple, [[2 / 3, 1 / 6, 1 / 6], [1 / 6, 2 / 3, 1 / 6], [1 / 6, 1 / 6, 2 / 3],
                              [1 / 3, 1 / 3, 1 / 3]]))
    np.testing.assert_allclose(sorted(map(tuple, subtriangle_centroids(1))), want, atol=1e-15)
    np.testing.assert_array_equal(DENSITY_POINTS, subtriangle_centroids(1))
    for level in (2, 3):  # 4^level equal-area children: distinct, inside, their mean the centroid
        p = subtriangle_centroids(level)
        assert p.shape == (4 ** level, 3) and len(np.unique(p.round(12), axis=0)) == 4 ** level
        assert (p > 0).all()
        np.testing.assert_allclose(p.sum(axis=1), 1.0, atol=1e-15)
        np.testing.assert_allclose(p.mean(axis=0), [1 / 3] * 3, atol=1e-15)


def test_face_density_counts_the_part_of_a_face_the_camera_sees():
    # a face on the plane z = 1 before the fov-90 camera of test_screen_density_closed_form (100 pixels per unit
    # area everywhere on that plane); a wall at z = 0.5 hides the half-space y < 0. Of the face's four sample
    # points (its 1-to-4 children's centroids) one has y > 0 (y = 0.2; the others -0.2, -0.4, -0.4): 1/4 of
    # 100. Its centroid is hidden, so sampled there alone it would count no pixel.
    from prt.geometry.raytrace import RayCaster
    from prt.refine.adaptive import face_density

    cam = _cam()
    pos = np.array([[-0.6, -0.6, 1.0], [0.6, -0.6, 1.0], [0.0, 0.6, 1.0]])
    nrm = np.tile([0, 0, -1.0], (3, 1))
    face = np.array([[0, 1, 2]])
    np.testing.assert_allclose(face_density(pos, face, nrm, cam), [100.0], rtol=1e-12)
    wall = (np.array([[-3, -3, 0.5], [3, -3, 0.5], [3, 0, 0.5], [-3, 0, 0.5]], np.float64),
            np.array([[0, 1, 2], [0, 2, 3]]))
    caster = RayCaster([wall])
    np.testing.assert_allclose(face_density(pos, face, nrm, cam, caster), [25.0], rtol=1e-12)
    assert caster.rays_cast == 4
    assert criteria.screen_density(pos.mean(axis=0)[None], nrm[:1], cam, caster)[0] == 0.0
    # a wall hiding y < -0.5 hides none of the four points (the corners at y = -0.6 would be): all 100 pixels
    low = (np.array([[-3, -3, 0.5], [3, -3, 0.5], [3, -0.25, 0.5], [-3, -0.25, 0.5]], np.float64), wall[1])
    np.testing.assert_allclose(face_density(pos, face, nrm, cam, RayCaster([low])), [100.0], rtol=1e-12)


def normalize_rows(v):
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def test_face_density_is_the_mean_at_each_faces_own_points_and_normal():
    # several faces at different depths and tilts, their vertices in any order: each face's density is the mean
    # of screen_density at its own DENSITY_POINTS (of its vertices in id order) with its own normal
    from prt.refine.adaptive import DENSITY_POINTS, face_density

    rng = np.random.default_rng(3)
    cam = _cam()
    pos = rng.uniform([-0.6, -0.6, 1.0], [0.6, 0.6, 3.0], (30, 3))
    nrm = normalize_rows(rng.normal(size=(30, 3)) + [0, 0, -2.0])
    faces = np.array([rng.permutation(30)[:3] for _ in range(12)])
    got = face_density(pos, faces, nrm, cam)
    for i, f in enumerate(np.sort(faces, axis=1)):
        n = nrm[f].sum(axis=0)
        n = n / np.linalg.norm(n)
        want = criteria.screen_density(DENSITY_POINTS @ pos[f], np.tile(n, (len(DENSITY_POINTS), 1)), cam).mean()
        assert got[i] == pytest.approx(want, rel=1e-12)
    assert len(np.unique(got.round(9))) == len(faces)  # faces that differ: no face took another's normal


def test_face_density_has_the_same_bits_on_every_backend(backend):
    # the numba kernel of the face points and their densities against the numpy code (the reference backend),
    # bit for bit: tilted faces at many depths, some outside the field of view, some behind a wall, a zero
    # normal sum (its normal +y, as normalize's fallback)
    from prt import backends
    from prt.geometry.raytrace import RayCaster
    from prt.refine.adaptive import face_density

    rng = np.random.default_rng(11)
    cam = _cam()
    pos = rng.uniform([-2.0, -2.0, 0.8], [2.0, 2.0, 4.0], (60, 3))
    pos[4:7] = [[0.0, 0.0, 1e-200], [1e-201, 0.0, 1e-200], [0.0, 1e-201, 1e-200]]  # a face at the camera: a zero
    # divisor (its distance squared underflows), inf on both backends
    nrm = normalize_rows(rng.normal(size=(60, 3)) + [0, 0, -1.0])
    nrm[1], nrm[2], nrm[3] = [1.0, 0, 0], [-1.0, 0, 0], [0.0, 0, 0]  # face (1, 2, 3): a zero normal sum
    faces = np.vstack([[[1, 2, 3], [4, 5, 6]], [rng.permutation(60)[:3] for _ in range(200)]])
    wall = (np.array([[-3, -3, 2.0], [3, -3, 2.0], [3, 0, 2.0], [-3, 0, 2.0]], np.float64), np.array([[0, 1, 2], [0, 2, 3]]))
    caster = RayCaster([wall])
    with np.errstate(all="ignore"):
        got = face_density(pos, faces, nrm, cam, caster)
        with backends.use():
            want = face_density(pos, faces, nrm, cam, caster)
    assert np.array_equal(got, want)
    assert got[1] == np.inf and (got == 0).any() and (got > 0).sum() > 50  # some faces unseen, most seen
    with pytest.raises(IndexError, match="outside the 60 vertices"):
        face_density(pos, [[0, 1, 60]], nrm, cam)


def test_hidden_points_are_those_behind_the_first_hit_whatever_the_rays_end():
    # hide_from_camera's rays end just short of each point: the points it hides are those an endless ray finds a
    # hit nearer than SCREEN_HIDDEN_REL short of (a box between the camera and a field of points)
    from prt.geometry.raytrace import RayCaster
    from prt.geometry.shapes import box_mesh

    rng = np.random.default_rng(5)
    cam = _cam()
    bp, bf, _ = box_mesh((0.6, 0.6, 0.6), segments=3)
    bp = bp + [0.0, 0.0, 1.5]
    pts = rng.uniform([-1.0, -1.0, 1.0], [1.0, 1.0, 3.0], (4000, 3))
    # and points on the box's front face (their rays hit their own surface) and just behind it (1.5e-4 of their
    # distance: the first hit lies just inside the deciding distance, which a ray ending short of it would miss)
    front = np.column_stack([rng.uniform(-0.25, 0.25, (2, 1000)).T, np.full(1000, 1.2)])
    pts = np.vstack([pts, front, front * (1 + 1.5e-4)])
    nrm = np.tile([0, 0, -1.0], (len(pts), 1))
    caster = RayCaster([(bp, bf)])
    dens, u, dist, inside = criteria.screen_terms(pts, nrm, cam)
    got = criteria.hide_from_camera(dens, u, dist, inside, cam, caster)
    hit = caster.intersect(np.broadcast_to(np.asarray(cam.origin, float), (len(pts), 3)), u)
    hidden = inside & (hit["geom"] >= 0) & (hit["t"].astype(np.float64) < dist * (1 - criteria.SCREEN_HIDDEN_REL))
    assert hidden.sum() > 100 and (inside & ~hidden).sum() > 100
    assert hidden[-1000:].all() and not hidden[-2000:-1000].any()  # behind the face: hidden; on it: seen
    np.testing.assert_array_equal(got, np.where(hidden, 0.0, dens))


def test_ray_caster_intersect_stops_each_ray_at_its_tfar():
    # one triangle on z = 0, rays from z = -1 along +z (hit at t = 1): a ray ending beyond it hits, one ending
    # before it misses with t its end; the caller's tfar array is not written
    from prt.geometry.raytrace import RayCaster

    tri = (np.array([[-1.0, -1.0, 0.0], [1.0, -1.0, 0.0], [0.0, 1.0, 0.0]]), np.array([[0, 1, 2]]))
    caster = RayCaster([tri])
    o = np.array([[0.0, 0.0, -1.0], [5.0, 5.0, -1.0], [0.0, 0.0, -1.0]])
    d = np.tile([0.0, 0.0, 1.0], (3, 1))
    tfar = np.array([2.0, 2.0, 0.5], np.float32)
    hit = caster.intersect(o, d, tfar=tfar)
    np.testing.assert_array_equal(hit["geom"], [0, -1, -1])
    np.testing.assert_allclose(hit["t"], [1.0, 2.0, 0.5], rtol=1e-6)
    np.testing.assert_array_equal(tfar, np.array([2.0, 2.0, 0.5], np.float32))
    endless = caster.intersect(o, d)
    np.testing.assert_array_equal(endless["geom"], [0, -1, 0])
    with pytest.raises(ValueError, match="tfar of shape"):
        caster.intersect(o, d, tfar=np.ones(2))
    empty = RayCaster([])  # nothing to hit: every ray misses, t its end (or MISS_T without one)
    np.testing.assert_array_equal(empty.intersect(o, d, tfar=tfar)["t"], tfar)
    np.testing.assert_array_equal(empty.intersect(o, d)["geom"], [-1, -1, -1])
    with pytest.raises(ValueError, match="tfar of shape"):
        empty.intersect(o, d, tfar=np.ones(2))
